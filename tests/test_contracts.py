"""Contract tests, parametrised over every implementation of each pluggable part (pysindy style)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ffopt.estimators import BatchLeastSquares, Estimator, NoEstimator, RecursiveLeastSquares
from ffopt.feedforward import BasisFunction, DifferenceBasis, PolynomialBasis
from ffopt.lti import DiscreteTF
from ffopt.reference import Limits, Move, PointToPointSequence, Reference
from ffopt.systems import (
    ContinuousTransferFunction,
    DiscreteTransferFunction,
    LinearSystem,
    NoFeedback,
    RigidBodyMass,
)

TS = 1e-3
ESTIMATORS = [NoEstimator(), BatchLeastSquares(), RecursiveLeastSquares(),
              RecursiveLeastSquares(forgetting=0.99, initial_window=20)]  # fmt: skip
SYSTEMS = [
    RigidBodyMass(2.0),
    ContinuousTransferFunction((1.0,), (1.0, 3.0, 0.0), "zoh"),
    ContinuousTransferFunction((2.0, 1.0), (1.0, 4.0, 5.0), "tustin"),
    DiscreteTransferFunction((0.0, 0.1), (1.0, -0.9)),
    NoFeedback(),
]
BASES = [DifferenceBasis("acceleration", 2), DifferenceBasis("jerk", 3),
         PolynomialBasis("custom", (0.0, 1.0, -1.0))]  # fmt: skip


@pytest.mark.parametrize("estimator", ESTIMATORS, ids=lambda e: type(e).__name__)
def test_estimator_contract(estimator):
    assert isinstance(estimator, Estimator)
    from types import SimpleNamespace

    for n_a in (1, 3):
        loop = SimpleNamespace(n_params=n_a, r_shaped=np.ones(20), r_basis=np.ones((20, n_a)),
                               feedforward=SimpleNamespace(basis=np.ones((n_a, 3))))  # fmt: skip
        settings = estimator.kernel_settings(loop)
        assert isinstance(settings, tuple)
        for value in settings:
            if isinstance(value, np.ndarray):
                assert value.shape in ((n_a, n_a), (20, n_a), (20,), (1,))
    assert estimator.label and estimator.mode in ("none", "batch", "online")
    assert estimator.records <= {"phi", "ubar", "covariance_diagonal", "instrument"}
    assert estimator.estimates == (estimator.mode != "none")
    assert estimator.problems(3) == [] or estimator.method == "iv"
    assert hasattr(estimator.driver(), "py_func")  # a compiled (numba) driver
    assert hash(estimator) == hash(type(estimator)(**estimator.__dict__))  # frozen, hashable


def test_estimators_pick_distinct_drivers():
    assert len({e.driver() for e in ESTIMATORS[:3]}) == 3


@pytest.mark.parametrize("system", SYSTEMS, ids=lambda s: type(s).__name__)
def test_linear_system_contract(system):
    assert isinstance(system, LinearSystem)
    tf = system.discretize(TS)
    assert isinstance(tf, DiscreteTF) and tf.den[0] == 1.0 and tf.sample_time == TS
    assert np.all(np.isfinite(tf.frequency_response(np.array([1.0, 100.0]))))


@pytest.mark.parametrize("basis", BASES, ids=lambda b: b.name)
def test_basis_contract(basis):
    assert isinstance(basis, BasisFunction)
    c = basis.coefficients(TS)
    assert c.ndim == 1 and c.size >= 1 and np.all(np.isfinite(c))


def test_difference_bases_annihilate_lower_order_polynomials():
    # (1 - q^-1)^n / Ts^n applied to t^n gives n! exactly (a discrete n-th derivative)
    t = np.arange(50) * TS
    for order in range(5):
        c = DifferenceBasis("d", order).coefficients(TS)
        out = np.convolve(t**order, c)[order:50]
        # cancellation: t^4 ~ 6e-6 differenced down to 2.4e-11 costs ~5 digits of 16
        np.testing.assert_allclose(out, math.factorial(order), rtol=1e-8)


def test_reference_contract():
    ref = PointToPointSequence((Move(0.1, Limits(0.5, 10, 500, 5e4), 0.1),), 3)
    assert isinstance(ref, Reference)
    sig = ref.sample(TS)
    assert sig.task_starts[0] == 0 and sig.task_starts[-1] == sig.r.size
    assert np.all(np.diff(sig.task_starts) > 0)
