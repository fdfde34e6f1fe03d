"""Contract tests, parametrised over every implementation of each pluggable part (pysindy style)."""

from __future__ import annotations

import dataclasses
import math
import typing

import numpy as np
import pytest

from ffopt.api import load_config
from ffopt.config import Config
from ffopt.config.estimators import instrument_config
from ffopt.estimators import (
    ESTIMATORS as ESTIMATOR_KINDS,
)
from ffopt.estimators import (
    BatchInstrumentalVariables,
    Estimator,
    RecursiveInstrumentalVariables,
    RecursiveLeastSquares,
)
from ffopt.feedforward import BasisFunction, DifferenceBasis, PolynomialBasis
from ffopt.instruments import INSTRUMENTS as INSTRUMENT_KINDS
from ffopt.instruments import DelayedRegressor, Instrument
from ffopt.kernel.driver import Driver
from ffopt.lti import DiscreteTF
from ffopt.reference import Limits, Move, PointToPointSequence, Reference
from ffopt.schema import TRACES
from ffopt.simulation import prepare, simulate
from ffopt.systems import (
    ContinuousTransferFunction,
    DiscreteTransferFunction,
    FlexibleMode,
    FlexiblePlant,
    LinearSystem,
    NoFeedback,
    RigidBodyMass,
)
from tests.conftest import ROOT, paper_experiment

TS = 1e-3


def _example(cls):
    """An instance of a registered settings class: defaults, and for a field without one its
    lower bound (``ge``) from the field's own declaration (ffopt.fields.setting)."""
    values = {}
    for field in dataclasses.fields(cls):
        if field.default is dataclasses.MISSING and field.default_factory is dataclasses.MISSING:
            values[field.name] = field.metadata["bounds"]["ge"]
    return cls(**values)


#: Every registered estimator with its defaults, and variants that change which code runs.
ESTIMATORS = [_example(cls) for cls in ESTIMATOR_KINDS] + [
    RecursiveLeastSquares(forgetting=0.99, initial_window=20),
    BatchInstrumentalVariables(DelayedRegressor(3)),
    RecursiveInstrumentalVariables(forgetting=0.999, instrument=DelayedRegressor(3)),
]
SYSTEMS = [
    RigidBodyMass(2.0),
    FlexiblePlant(2.0, (FlexibleMode(60.0, 0.02, 0.1), FlexibleMode(180.0, 0.05, -0.02, 1e-3))),
    ContinuousTransferFunction((1.0,), (1.0, 3.0, 0.0), "zoh"),
    ContinuousTransferFunction((2.0, 1.0), (1.0, 4.0, 5.0), "tustin"),
    DiscreteTransferFunction((0.0, 0.1), (1.0, -0.9)),
    NoFeedback(),
]
BASES = [DifferenceBasis("acceleration", 2), DifferenceBasis("jerk", 3),
         PolynomialBasis("custom", (0.0, 1.0, -1.0))]  # fmt: skip


def _name(part) -> str:
    fields = ", ".join(f"{k}={v}" for k, v in vars(part).items())
    return f"{type(part).__name__}({fields})"


def test_every_registered_kind_is_under_contract():
    """A kind added to a registry or a config union without a contract case fails here."""
    assert {type(e) for e in ESTIMATORS} >= set(ESTIMATOR_KINDS)
    assert {type(i) for i in INSTRUMENTS} >= set(INSTRUMENT_KINDS)
    union = typing.get_args(typing.get_type_hints(Config)["plant"])[0]
    feedback = typing.get_args(typing.get_type_hints(Config)["feedback"])[0]
    cores = {typing.get_type_hints(model.to_core)["return"]
             for model in (*typing.get_args(union), *typing.get_args(feedback))}  # fmt: skip
    assert cores <= {type(s) for s in SYSTEMS}, cores - {type(s) for s in SYSTEMS}


@pytest.mark.parametrize("estimator", ESTIMATORS, ids=_name)
def test_estimator_contract(estimator):
    assert isinstance(estimator, Estimator)
    from types import SimpleNamespace

    for n_a in (1, 3):
        design = SimpleNamespace(basis=np.ones((n_a, 3)), difference_basis=np.ones((n_a, 3)))
        tasks = SimpleNamespace(task_starts=np.array([0, 10, 20]))
        loop = SimpleNamespace(n_params=n_a, r_shaped=np.ones(20), r_basis=np.ones((20, n_a)),
                               feedforward=design, reference=tasks)  # fmt: skip
        settings = estimator.kernel_settings(loop)
        assert isinstance(settings, tuple)
        for value in settings:
            if isinstance(value, np.ndarray):  # per parameter, per sample, or the basis's form
                assert value.shape in ((n_a, n_a), (20, n_a), (20,), (1,), (n_a, 3))
    modes = {c.mode for c in ESTIMATOR_KINDS}
    assert estimator.label and estimator.mode in modes and estimator.short_label
    assert estimator.describe().startswith(estimator.mode) or not estimator.estimates
    assert estimator.records <= {d.name for d in TRACES}
    assert estimator.estimates == (estimator.mode != "none")
    assert not estimator.covariance_band or "covariance_diagonal" in estimator.records
    assert estimator.problems(3) == []  # every example is valid for a 3-tap basis
    assert estimator.signal_history(3) >= 3
    assert isinstance(estimator.driver(), Driver)  # the compiled loop, ffopt.kernel.driver
    assert hash(estimator) == hash(dataclasses.replace(estimator))  # frozen, hashable


@pytest.mark.parametrize("estimator", ESTIMATORS, ids=_name)
def test_estimator_runs_and_round_trips_its_config(estimator):
    """Noise-free on the paper case (m = 2 kg, Corollary 1) every estimating kind learns
    theta0; the run records exactly what the estimator says; its config, generated from the
    registry, validates back to the same settings."""
    loop = prepare(dataclasses.replace(paper_experiment("tasks=3"), estimator=estimator))
    result = simulate(loop)
    if estimator.estimates:
        np.testing.assert_allclose(result.tasks.theta[-1], [2.0], rtol=1e-6)
    else:
        assert np.all(result.tasks.theta == 0.0)
    recorded = {d.name for d in TRACES if result.signals.get(d.name) is not None}
    assert recorded == estimator.records
    data = {"mode": estimator.mode, **({"method": estimator.method} if estimator.method else {})}
    for field in dataclasses.fields(estimator):
        value = getattr(estimator, field.name)
        data[field.name] = instrument_config(value) if field.name == "instrument" else value
    cfg = load_config(ROOT / "configs/paper.yaml", {"estimator": data})
    assert cfg.to_core().estimator == estimator


def test_estimators_pick_distinct_drivers():
    assert len({type(e).driver for e in ESTIMATORS}) == len(ESTIMATOR_KINDS)
    assert len({e.driver() for e in map(_example, ESTIMATOR_KINDS)}) == len(ESTIMATOR_KINDS)


INSTRUMENTS = [_example(cls) for cls in INSTRUMENT_KINDS] + [DelayedRegressor(5)]


@pytest.mark.parametrize("instrument", INSTRUMENTS, ids=_name)
def test_instrument_contract(instrument):
    assert isinstance(instrument, Instrument) and instrument.describe()
    r_shaped, basis = np.linspace(0.0, 1.0, 40), np.array([[1.0, -2.0, 1.0], [0.5, 0.5, 0.0]])
    kernel = instrument.for_kernel(r_shaped, basis)
    assert kernel.deterministic.shape == (40, 2) and kernel.delay >= -1
    assert instrument.lookback >= 0 and isinstance(instrument.problems(3), list)
    assert (kernel.delay >= 0) == (instrument.lookback > 0)  # a delayed part reads further back


@pytest.mark.parametrize("system", SYSTEMS, ids=lambda s: type(s).__name__)
def test_linear_system_contract(system):
    assert isinstance(system, LinearSystem) and system.describe()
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
