"""Batch-to-batch instrumental variables: Procedure 1 with ``theta^{j+1} = (Z^T Phi)^-1 Z^T
Ubar`` from task j's data (docs/theory.md §4).

Consistent where least squares is biased by the noise: the instrument ``z`` is correlated with
the regressor but not with the equation error.  Per sample the estimator accumulates ``Z^T
Phi`` and ``Z^T Ubar`` (:func:`iv_accumulate`, twin :func:`accumulate_iv`); the solve runs
once per task, and a singular or badly conditioned ``Z^T Phi`` keeps the previous estimate
and flags the task.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import numpy as np

from ffopt.estimators.base import EstimatorDefaults, setting
from ffopt.instruments import Instrument, ReferenceRegressor
from ffopt.kernel.driver import instantiate, no_occasional
from ffopt.kernel.layout import FLAG_SINGULAR
from ffopt.kernel.linalg import solve_general
from ffopt.kernel.stages import instrument, record_instrument, record_regressors, regressors, stage


class IVSettings(NamedTuple):
    """The instrument in the kernel's form: ``z(k) = z_det[k] + weight * phi(k - delay)``."""

    z_det: np.ndarray  # (N, n_a)
    delay: int
    weight: float  # 1.0 with a delayed part, 0.0 without


def instrument_settings(instr: Instrument, loop) -> tuple[np.ndarray, int, float]:
    """``(z_det, delay, weight)`` from :class:`ffopt.instruments.KernelInstrument`."""
    kernel = instr.for_kernel(loop.r_shaped, loop.feedforward.basis)
    delay, weight = (kernel.delay, 1.0) if kernel.delay >= 0 else (0, 0.0)
    return kernel.deterministic, delay, weight


class InstrumentDefaults:
    """What every IV estimator takes from its instrument: its problems (under
    ``estimator.instrument``), how far back it reads the measured output and its label."""

    instrument: Instrument

    @property
    def short_label(self) -> str:
        return f"IV ({self.instrument.describe()})"

    def problems(self, basis_length: int) -> list[tuple[tuple, str]]:
        out = super().problems(basis_length)
        return out + [(("instrument", *p), m) for p, m in self.instrument.problems(basis_length)]

    def signal_history(self, n_taps: int) -> int:
        return n_taps + self.instrument.lookback

    def model_problems(self, spans_plant: bool) -> list[tuple[tuple, str]]:
        out = super().model_problems(spans_plant)
        inner = self.instrument.model_problems(spans_plant)
        return out + [(("instrument", *p), m) for p, m in inner]


@dataclass(frozen=True)
class BatchInstrumentalVariables(InstrumentDefaults, EstimatorDefaults):
    """Batch-to-batch instrumental variables: Procedure 1, each task's IV estimate used in the
    next."""

    instrument: Instrument = setting(default_factory=ReferenceRegressor,
                                     description="iv: default reference")  # fmt: skip

    mode: ClassVar[str] = "batch"
    method: ClassVar[str] = "iv"
    label: ClassVar[str] = "batch-to-batch instrumental variables (Procedure 1 with IV)"
    records: ClassVar[frozenset[str]] = frozenset({"phi", "ubar", "instrument"})
    theory: ClassVar[str] = "ffopt.theory.spread:predict_batch_iv"

    def driver(self):
        return drive_batch_iv

    def kernel_settings(self, loop) -> IVSettings:
        return IVSettings(*instrument_settings(self.instrument, loop))


def instrumental_variables(z: np.ndarray, phi: np.ndarray, ubar: np.ndarray) -> np.ndarray:
    """``(Z^T Phi)^-1 Z^T Ubar`` by a plain dense solve (``z``, ``phi``: (N, n_a))."""
    return np.linalg.solve(z.T @ phi, z.T @ ubar)


def accumulate_iv(
    cross: np.ndarray, rhs: np.ndarray, z: np.ndarray, phi: np.ndarray, ubar: float
) -> tuple[np.ndarray, np.ndarray]:
    """One sample into ``Z^T Phi`` and ``Z^T Ubar`` (state in, state out): the plain twin of
    :func:`iv_accumulate`, same arithmetic."""
    return cross + np.outer(z, phi), rhs + z * ubar


@stage
def iv_accumulate(n_lanes, cross, rhs, z, phi, ubar):
    """``Z^T Phi += z phi^T``, ``Z^T Ubar += z ubar`` for every lane ((n_a, n_a, R), (n_a, R))."""
    n_params = phi.shape[0]
    for i in range(n_params):
        for r in range(n_lanes):
            rhs[i, r] += z[i, r] * ubar[r]
        for j in range(n_params):
            for r in range(n_lanes):
                cross[i, j, r] += z[i, r] * phi[j, r]


@stage
def instrument_sums(n_lanes, n_taps, k, m, d, s, settings, phi, ubar, z, cross, rhs):
    """After the regressors: the instrument ``z(k)`` (``settings.z_det``, ``delay``,
    ``weight``: :class:`IVSettings`' fields, which every IV-started estimator carries) and the
    task's IV sums."""
    instrument(n_lanes, n_taps, k, settings.z_det, settings.delay, settings.weight, d.basis,
               s.y_m, m, d.mask, z)  # fmt: skip
    iv_accumulate(n_lanes, cross, rhs, z, phi, ubar)


@stage
def iv_solve(theta, cross, rhs, flags, task):
    """The IV estimate for every lane after its task; singular lanes keep theta and are
    flagged.  Resets the sums for the next task."""
    for r in range(theta.shape[1]):
        estimate = theta[:, r].copy()
        if solve_general(cross[:, :, r].copy(), rhs[:, r].copy(), estimate):
            for i in range(estimate.size):  # loops, not slices: see rls._lane_sums
                theta[i, r] = estimate[i]
        else:
            flags[r, task] |= FLAG_SINGULAR
        cross[:, :, r] = 0.0
        rhs[:, r] = 0.0


@stage
def start(n_params, n_lanes, settings):
    """``phi``, ``ubar``, the instrument ``z`` and the task's sums ``Z^T Phi``,
    ``Z^T Ubar``."""
    return (np.zeros((n_params, n_lanes)), np.zeros(n_lanes), np.zeros((n_params, n_lanes)),
            np.zeros((n_params, n_params, n_lanes)), np.zeros((n_params, n_lanes)))  # fmt: skip


@stage
def estimate(n_lanes, n_params, n_taps, k, m, c, d, s, theta, work, settings):
    """Stage 3: the regressors, the instrument, then the IV sums of the task."""
    phi, ubar, z, cross, rhs = work
    regressors(n_lanes, n_params, n_taps, d.basis, c.shaper, s, m, d.mask, phi, ubar)
    instrument_sums(n_lanes, n_taps, k, m, d, s, settings, phi, ubar, z, cross, rhs)
    return False


@stage
def record(n_params, n_lanes, traces, k, work):
    record_regressors(n_params, n_lanes, traces, k, work[0], work[1])
    record_instrument(n_params, n_lanes, traces, k, work[2])


@stage
def close(theta, work, flags, task, settings):
    """The IV estimate from the task's sums (:func:`iv_solve`)."""
    iv_solve(theta, work[3], work[4], flags, task)


#: Procedure 1 with IV: the loop of Fig. 1, IV sums per sample, a solve after each task.
drive_batch_iv = instantiate("drive_batch_iv", globals(), start=start, estimate=estimate,
                             occasional=no_occasional, record=record, close=close)  # fmt: skip
