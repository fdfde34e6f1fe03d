"""Recursive instrumental variables with forgetting (online, docs/theory.md §4)::

    K     = P z / (lambda + phi' P z)
    theta = theta + K (ubar - phi' theta)
    P     = (P - K phi' P) / lambda

``P`` is not symmetric and is not symmetrised.  With ``lambda = 1`` and ``P0 = p0 I`` the
estimate equals the prior-regularised IV estimate ``(I/p0 + sum z phi')^-1 (theta_init/p0 +
sum z ubar)``.  As for RLS, the division by lambda is skipped whenever it would push
``trace(P)`` above ``covariance_limit`` (default ``trace(P0)`` when lambda < 1).

The step exists twice with the same arithmetic: :func:`recursive_iv_step`, compiled, for every lane,
and :func:`recursive_iv_update`, plain numpy, state in and state out; a test holds them equal.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Literal, NamedTuple

import numpy as np

from ffopt.estimators.base import RecursiveDefaults, setting
from ffopt.estimators.batch_iv import InstrumentDefaults, instrument_settings
from ffopt.estimators.rls import _lane_sums, excitation_gate, flag_open_windows, window_step
from ffopt.instruments import Instrument, ReferenceRegressor
from ffopt.kernel.driver import Driver, bind
from ffopt.kernel.linalg import solve_general
from ffopt.kernel.prefetch import prefetch_noise
from ffopt.kernel.stages import (
    feedback,
    feedforward_and_error,
    instrument,
    lane_theta,
    mark_failures,
    next_task,
    record_covariance,
    record_instrument,
    record_regressors,
    record_theta,
    regressors,
    stage,
)


class RecursiveIVSettings(NamedTuple):
    P0: np.ndarray  # (n_a, n_a)
    forgetting: float
    covariance_limit: float
    z_det: np.ndarray  # (N, n_a)
    delay: int
    weight: float  # 1.0 with a delayed part, 0.0 without
    gate: np.ndarray  # (N,) 1.0 where updates run (ffopt.estimators.rls.excitation_gate)
    initial_window: int = 0  # samples of the IV window that sets theta(t0), P(t0); 0: none


@dataclass(frozen=True)
class RecursiveInstrumentalVariables(InstrumentDefaults, RecursiveDefaults):
    """Settings of online recursive IV (``P0 = initial_covariance * I``).  Recursive, not
    *refined* IV (Young's iterative prefiltered IV): the instrument is a fixed one of
    :mod:`ffopt.instruments`."""

    forgetting: float = setting(1.0, description="lambda", gt=0, le=1)
    initial_covariance: float = setting(1e3, description="p0 of the prior P0 (see prior)", gt=0)
    prior: Literal["scaled", "identity"] = setting(
        "scaled",
        description="P0 = p0 diag(1/rms(Psi_j r)^2), invariant to each basis "
        "function's units; identity: P0 = p0 I (the paper)",
    )
    covariance_limit: float | None = setting(
        None, description="bound on trace(P) (default trace(P0)); needs forgetting < 1", gt=0
    )
    instrument: Instrument = setting(default_factory=ReferenceRegressor,
                                     description="iv: default reference")  # fmt: skip
    update: Literal["always", "moving"] = setting(
        "always", description="update always, or only where Psi(q) r != 0 (not in dwells)"
    )  # ffopt.estimators.rls.excitation_gate
    initial_window: int = setting(
        0,
        description="iv: samples for theta(t0) = (Z^T Phi)^-1 Z^T Ubar and P(t0) = "
        "(Z^T Phi)^-1; 0 uses P0",
        ge=0,
        le=10**9,
    )

    mode: ClassVar[str] = "online"
    method: ClassVar[str] = "iv"
    label: ClassVar[str] = "online recursive instrumental variables"
    records: ClassVar[frozenset[str]] = frozenset(
        {"phi", "ubar", "covariance_diagonal", "instrument"}
    )

    def driver(self):
        return drive_recursive_iv_windowed if self.initial_window > 0 else drive_recursive_iv

    def kernel_settings(self, loop) -> RecursiveIVSettings:
        p0, limit = self.kernel_covariance(loop)
        return RecursiveIVSettings(p0, float(self.forgetting), limit,
                                   *instrument_settings(self.instrument, loop),
                                   excitation_gate(loop.r_basis, self.update),
                                   int(self.initial_window))  # fmt: skip


def recursive_iv_update(
    theta: np.ndarray,
    P: np.ndarray,
    phi: np.ndarray,
    z: np.ndarray,
    ubar: float,
    forgetting: float = 1.0,
    covariance_limit: float = np.inf,
) -> tuple[np.ndarray, np.ndarray]:
    """One recursive IV step, state in and state out (new arrays), in the order of
    :func:`recursive_iv_step`."""
    n = phi.size
    p_z = np.zeros(n)
    phi_p = np.zeros(n)
    for j in range(n):
        p_z = p_z + P[:, j] * z[j]  # P z
    for i in range(n):
        phi_p = phi_p + phi[i] * P[i, :]  # phi' P
    q = 0.0
    pred = 0.0
    for i in range(n):
        q += phi[i] * p_z[i]  # phi' P z
        pred += phi[i] * theta[i]  # phi' theta
    gain = 1.0 / (forgetting + q)  # K = P z * gain
    theta = theta + p_z * gain * (ubar - pred)
    P_next = P - np.outer(p_z, phi_p) * gain  # P - K phi' P
    trace = 0.0
    for i in range(n):
        trace += P_next[i, i]
    inv_forgetting = 1.0 / forgetting
    inflation = inv_forgetting if trace * inv_forgetting <= covariance_limit else 1.0
    return theta, P_next * inflation


@stage
def recursive_iv_step(n_lanes, theta, P, phi, z, ubar, active, gate, forgetting, inv_forgetting,
                      covariance_limit, p_z, phi_p, gain, error, inflation):  # fmt: skip
    """The step of :func:`recursive_iv_update` for every lane, in place; work arrays ``p_z``,
    ``phi_p`` (n_a, R), ``gain``, ``error``, ``inflation`` (R,); ``active[r]`` is 0.0 while
    lane r's initial window is open (x * 1.0 is exact: without a window the step is the
    twin's)."""
    n_params = phi.shape[0]
    for i in range(n_params):
        for r in range(n_lanes):
            acc = 0.0
            for j in range(n_params):
                acc += P[i, j, r] * z[j, r]
            p_z[i, r] = acc  # P z
    for j in range(n_params):
        for r in range(n_lanes):
            acc = 0.0
            for i in range(n_params):
                acc += phi[i, r] * P[i, j, r]
            phi_p[j, r] = acc  # phi' P
    for r in range(n_lanes):
        q = 0.0
        pred = 0.0
        for i in range(n_params):
            q += phi[i, r] * p_z[i, r]  # phi' P z
            pred += phi[i, r] * theta[i, r]  # phi' theta
        gain[r] = 1.0 / (forgetting + q) * active[r] * gate  # 0.0: theta and P held (rls.py)
        error[r] = ubar[r] - pred
    for i in range(n_params):
        for r in range(n_lanes):
            theta[i, r] += p_z[i, r] * gain[r] * error[r]
    for r in range(n_lanes):
        trace = 0.0
        for i in range(n_params):
            for j in range(n_params):
                P[i, j, r] -= p_z[i, r] * phi_p[j, r] * gain[r]  # P - K phi' P
            trace += P[i, i, r]
        inflate = gate * active[r] > 0.0 and trace * inv_forgetting <= covariance_limit
        inflation[r] = inv_forgetting if inflate else 1.0
    for i in range(n_params):
        for j in range(n_params):
            for r in range(n_lanes):
                P[i, j, r] *= inflation[r]  # / lambda; not symmetrised


@stage
def general_window_solve(normal, rhs, r, matrix, vector, estimate, inverse):
    """Recursive IV's window: ``Z^T Phi`` is not symmetric; a general solve into ``estimate``
    and its inverse column by column into ``inverse``; False when it is singular."""
    n_params = vector.size
    _lane_sums(normal, rhs, r, matrix, vector)
    regular = solve_general(matrix, vector, estimate)
    column = np.empty(n_params)
    for j in range(n_params):  # (Z^T Phi)^-1, column by column
        _lane_sums(normal, rhs, r, matrix, vector)
        for i in range(n_params):
            vector[i] = 1.0 if i == j else 0.0
        regular = regular and solve_general(matrix, vector, column)
        for i in range(n_params):
            inverse[i, j] = column[i]
    return regular


#: Recursive IV's initial window: :func:`ffopt.estimators.rls.window_step` with a general solve.
initial_window_step_iv = bind(window_step, "initial_window_step_iv", globals(),
                              window_solve=general_window_solve)  # fmt: skip


@stage
def no_window_step(theta, P, z, phi, ubar, normal, rhs, window_open, active, k, window, n_open):
    """``window_step`` of the driver without an initial window: no lane is ever open."""
    return n_open


# Recursive IV keeps a driver of its own: the template of ffopt.kernel.driver, with the same
# stages as hooks, ran it at 150 against 58 ns per sample at one lane and 5.6 against 4.5 ns per
# sample-step at 64 (benchmarks/bench_kernel.py, n_a = 1): about ten reference-count increments
# and decrements per sample of the state unpacked from the hook's tuple, which numba did not
# prune for this step (it did for the other estimators).  Reordering the stages, indexing the
# tuple in place, moving 1/lambda into the settings or the state into an argument (which stops
# the vectorisation over lanes) did not help.
def _drive_recursive_iv(c, d, s, traces, tasks, settings, changes):
    """Online recursive IV: the loop of Fig. 1 with an IV step at every sample (``window_step``
    bound by :func:`~ffopt.kernel.driver.bind`)."""
    n_samples, n_lanes = d.noise.shape
    n_params = len(c.theta_init)
    n_taps = len(c.basis[0])
    record = traces.theta.shape[0] == n_samples
    theta = lane_theta(c.theta_init, n_lanes)
    P = np.zeros((n_params, n_params, n_lanes))
    for i in range(n_params):
        for j in range(n_params):
            P[i, j, :] = settings.P0[i, j]
    phi = np.zeros((n_params, n_lanes))
    ubar = np.zeros(n_lanes)
    z = np.zeros((n_params, n_lanes))
    p_z = np.zeros((n_params, n_lanes))
    phi_p = np.zeros((n_params, n_lanes))
    gain = np.zeros(n_lanes)
    error = np.zeros(n_lanes)
    inflation = np.zeros(n_lanes)
    inv_forgetting = 1.0 / settings.forgetting
    window = settings.initial_window
    normal = np.zeros((n_params, n_params, n_lanes))
    rhs = np.zeros((n_params, n_lanes))
    window_open = np.full(n_lanes, 1.0 if window > 0 else 0.0)  # float, as RLS's (one np.full)
    active = np.full(n_lanes, 0.0 if window > 0 else 1.0)
    n_open = n_lanes if window > 0 else 0
    sse = np.zeros(n_lanes)
    emax = np.zeros(n_lanes)
    tasks.failed_at[:] = -1
    n_failed = 0
    task = 0
    task_end = d.task_starts[1]
    keep_error = KEEP_ERROR  # noqa: F821  (bound by Driver: whether e_fb is stored)
    noise_start, noise_row = d.noise.ctypes.data, d.noise.strides[0]
    for k in range(n_samples):
        m = d.history + k
        now = m & d.mask
        if not keep_error:  # wide blocks (ffopt.kernel.prefetch)
            prefetch_noise(noise_start, k, n_samples, noise_row)  # v(k + AHEAD) on its way
        move_controller(n_lanes, c, d, s, k, m, keep_error)  # noqa: F821  (bound by Driver: its form)
        plant_and_measure(n_lanes, c, d, s, k, m, now, changes, keep_error)  # noqa: F821
        feedback(n_lanes, c, d, s, k, now, keep_error)
        regressors(n_lanes, n_params, n_taps, d.basis, c.shaper, s, m, d.mask, phi,
                   ubar)  # fmt: skip
        instrument(n_lanes, n_taps, k, settings.z_det, settings.delay, settings.weight,
                   d.basis, s.y_m, m, d.mask, z)  # fmt: skip
        recursive_iv_step(n_lanes, theta, P, phi, z, ubar, active, settings.gate[k],
                 settings.forgetting,
                 inv_forgetting,
                 settings.covariance_limit, p_z, phi_p, gain, error, inflation)  # fmt: skip
        if n_open > 0:  # the initial window (after the held step, as in RLS)
            n_open = window_step(theta, P, z, phi, ubar, normal, rhs, window_open,
                                 active, k, window, n_open)  # fmt: skip
        if record:
            record_regressors(n_params, n_lanes, traces, k, phi, ubar)
            record_instrument(n_params, n_lanes, traces, k, z)
            record_covariance(n_params, n_lanes, traces, k, P)
        bad = feedforward_and_error(n_params, n_lanes, theta, d, s, k, now, sse, emax)
        if record:
            record_theta(n_params, n_lanes, traces, k, theta)
        if bad:
            n_failed = mark_failures(n_lanes, s, now, k, tasks.failed_at, n_failed)
            if n_failed == n_lanes:
                return n_failed
        if k + 1 == task_end:
            flag_open_windows(window_open, tasks.flags, task)
            task, task_end = next_task(n_params, n_lanes, tasks, task, theta, sse, emax,
                                       d.task_starts, task_end)  # fmt: skip
    return n_failed


drive_recursive_iv = Driver(_drive_recursive_iv, "drive_recursive_iv", globals(),
                            {"window_step": no_window_step})  # fmt: skip
#: With the initial window: its solves compiled only where a config asks for it.
drive_recursive_iv_windowed = Driver(_drive_recursive_iv, "drive_recursive_iv_windowed",
                                     globals(),
                                     {"window_step": initial_window_step_iv})  # fmt: skip
