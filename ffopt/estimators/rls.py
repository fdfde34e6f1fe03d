"""Recursive least squares with exponential forgetting, paper eqs. (21)-(24), Procedure 2.

Our form (state it whenever comparing with other libraries, whose defaults differ)::

    K     = P phi / (lambda + phi' P phi)            (eqs. 22, 24)
    theta = theta + K (ubar - phi' theta)            (eq. 21)
    P     = (P - K phi' P) / lambda                  (eq. 23 with forgetting)

With ``lambda = 1`` and ``P0 = p0 I`` the estimate after N samples equals ridge least squares
``solve(Phi'Phi + I/p0, Phi'Ubar + theta_init/p0)``.  With ``lambda < 1`` it is exponentially
weighted least squares.  ``P`` is re-symmetrised every step; to bound covariance wind-up under
poor excitation the division by lambda is skipped whenever it would push ``trace(P)`` above
``covariance_limit`` (default: ``trace(P0)``).

The step exists twice with the same arithmetic: :func:`rls_step`, compiled, for every lane of
the kernel, and :func:`rls_update`, plain numpy, state in and state out (with the thin
:class:`RLSFilter` on top); a test holds them equal to 1e-12.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import numba as nb
import numpy as np

from ffopt.estimators.base import EstimatorDefaults
from ffopt.kernel.layout import FLAG_WINDOW_OPEN
from ffopt.kernel.linalg import inverse_normal_matrix, solve_normal_equations
from ffopt.kernel.stages import (
    feedback,
    feedforward_and_error,
    lane_theta,
    mark_failures,
    next_task,
    plant_and_measure,
    record_covariance,
    record_regressors,
    record_theta,
    regressors,
    stage,
)


class RLSSettings(NamedTuple):
    """The numbers :func:`drive_rls` needs."""

    P0: np.ndarray  # (n_a, n_a)
    forgetting: float
    covariance_limit: float
    initial_window: int
    gate: np.ndarray | None = None  # (N,) 1.0 where updates run, 0.0 where they are held


def excitation_gate(r_basis: np.ndarray, update: str) -> np.ndarray:
    """``1.0`` at the samples where the estimator updates, ``0.0`` where it holds: ``always``
    updates everywhere (the paper); ``moving`` only where the reference excites the regressor,
    ``Psi(q) r != 0`` (above 1e-9 of its peak), so that a dwell, where ``phi`` is pure noise
    and ``ubar`` nearly zero, neither drags theta to zero nor winds up P (Astrom &
    Wittenmark, Adaptive Control, 2nd ed., sec. 11.2: conditional updating)."""
    if update == "always":
        return np.ones(r_basis.shape[0])
    peak = np.max(np.abs(r_basis), axis=0)
    moving = np.any(np.abs(r_basis) > 1e-9 * np.where(peak > 0, peak, np.inf), axis=1)
    return moving.astype(float)


@dataclass(frozen=True)
class RecursiveLeastSquares(EstimatorDefaults):
    """Settings of online RLS.

    ``initial_window > 0`` starts like the paper: ``theta`` stays at ``theta_init`` while
    ``Phi^T Phi`` accumulates over the first ``initial_window`` samples (longer if it is still
    singular then), after which ``theta(t0)`` is the least-squares estimate of that window and
    ``P(t0) = (Phi(t0)^T Phi(t0))^-1``.  Otherwise ``P0 = initial_covariance * I``.
    """

    forgetting: float = 1.0
    initial_covariance: float = 1e3
    initial_window: int = 0
    covariance_limit: float | None = None
    update: str = "always"  # or "moving": see excitation_gate

    mode: ClassVar[str] = "online"
    method: ClassVar[str] = "ls"
    label: ClassVar[str] = "online recursive least squares (Procedure 2)"
    records: ClassVar[frozenset[str]] = frozenset({"phi", "ubar", "covariance_diagonal"})
    estimates: ClassVar[bool] = True

    def driver(self):
        return drive_rls

    def kernel_settings(self, loop) -> RLSSettings:
        return self.settings(loop.n_params)._replace(
            gate=excitation_gate(loop.r_basis, self.update)
        )

    def settings(self, n_params: int) -> RLSSettings:
        """The driver's numbers for ``n_params`` parameters."""
        p0 = self.initial_covariance * np.eye(n_params)
        limit = self.covariance_limit
        if limit is None:
            limit = np.inf if self.forgetting == 1.0 else float(np.trace(p0))
        return RLSSettings(p0, float(self.forgetting), float(limit), int(self.initial_window),
                           np.ones(1))  # fmt: skip


def rls_update(
    theta: np.ndarray,
    P: np.ndarray,
    phi: np.ndarray,
    ubar: float,
    forgetting: float = 1.0,
    covariance_limit: float = np.inf,
) -> tuple[np.ndarray, np.ndarray]:
    """One RLS step, state in and state out (new arrays; inputs untouched).

    The operations are those of :func:`rls_step`, in the same order (sums accumulated from
    the first index up), so the two agree to the last bit; the downdate ``P - K phi' P``
    cancels heavily under strong excitation, which would amplify any difference in order.
    """
    n = phi.size
    p_phi = np.zeros(n)
    for j in range(n):
        p_phi = p_phi + P[:, j] * phi[j]  # P phi
    q = 0.0
    pred = 0.0
    for i in range(n):
        q += phi[i] * p_phi[i]  # phi' P phi
        pred += phi[i] * theta[i]  # phi' theta
    gain = 1.0 / (forgetting + q)  # K = P phi * gain, eqs. (22), (24)
    theta = theta + p_phi * gain * (ubar - pred)  # eq. (21)
    P_next = P - np.outer(p_phi, p_phi) * gain  # P - K phi' P  (P symmetric)
    trace = 0.0
    for i in range(n):
        trace += P_next[i, i]
    inv_forgetting = 1.0 / forgetting
    inflation = inv_forgetting if trace * inv_forgetting <= covariance_limit else 1.0
    return theta, 0.5 * (P_next + P_next.T) * inflation  # eq. (23), symmetric


class RLSFilter:
    """A thin stateful wrapper around :func:`rls_update` (filterpy style)."""

    def __init__(
        self,
        theta_init: np.ndarray,
        P0: np.ndarray,
        forgetting: float = 1.0,
        covariance_limit: float = np.inf,
    ) -> None:
        self.theta = np.array(theta_init, dtype=float)
        self.P = np.array(P0, dtype=float)
        self.forgetting = forgetting
        self.covariance_limit = covariance_limit

    def update(self, phi: np.ndarray, ubar: float) -> np.ndarray:
        self.theta, self.P = rls_update(
            self.theta,
            self.P,
            np.asarray(phi, float),
            ubar,
            self.forgetting,
            self.covariance_limit,
        )
        return self.theta


@stage
def rls_step(n_lanes, theta, P, phi, ubar, active, gate, forgetting, inv_forgetting,
             covariance_limit, p_phi, gain, error, inflation):  # fmt: skip
    """The step of :func:`rls_update` for every lane, in place; work arrays ``p_phi``
    (n_a, R), ``gain``, ``error``, ``inflation`` (R,); ``inv_forgetting = 1 / forgetting``.

    ``active[r]`` is 1.0, or 0.0 while lane r's initial window is open, and ``gate`` is this
    sample's 1.0 or 0.0 from :func:`excitation_gate`: x * 1.0 is exact and x * 0.0 leaves theta
    and P as they are (no inflation either), so no lane needs a branch of its own.
    """
    n_params = phi.shape[0]
    for i in range(n_params):
        for r in range(n_lanes):
            acc = 0.0
            for j in range(n_params):
                acc += P[i, j, r] * phi[j, r]
            p_phi[i, r] = acc  # P phi
    for r in range(n_lanes):
        q = 0.0
        pred = 0.0
        for i in range(n_params):
            q += phi[i, r] * p_phi[i, r]  # phi' P phi
            pred += phi[i, r] * theta[i, r]  # phi' theta
        gain[r] = 1.0 / (forgetting + q) * active[r] * gate  # K = P phi * gain, eqs. (22), (24)
        error[r] = ubar[r] - pred
    for i in range(n_params):
        for r in range(n_lanes):
            theta[i, r] += p_phi[i, r] * gain[r] * error[r]  # eq. (21)
    for r in range(n_lanes):
        trace = 0.0
        for i in range(n_params):
            for j in range(n_params):
                P[i, j, r] -= p_phi[i, r] * p_phi[j, r] * gain[r]  # P - K phi' P
            trace += P[i, i, r]
        inflate = active[r] * gate > 0.0 and trace * inv_forgetting <= covariance_limit
        inflation[r] = inv_forgetting if inflate else 1.0
    for i in range(n_params):
        for j in range(i, n_params):
            for r in range(n_lanes):
                value = 0.5 * (P[i, j, r] + P[j, i, r]) * inflation[r]  # eq. (23), symmetric
                P[i, j, r] = value
                P[j, i, r] = value


@stage
def initial_window_step(theta, P, phi, ubar, normal, rhs, window_open, active, k, window,
                        n_open):  # fmt: skip
    """The paper's start ``P(t0) = (Phi^T Phi)^-1``: accumulate the window's LS sums of the
    lanes still open; once ``k + 1 >= window`` and the sums are regular, set theta to the
    window's LS estimate and P to the inverse, and open the lane for RLS.  Returns the number
    of lanes still open."""
    n_params = phi.shape[0]
    for r in range(phi.shape[1]):
        if not window_open[r]:
            continue
        for i in range(n_params):
            rhs[i, r] += phi[i, r] * ubar[r]
            for j in range(n_params):
                normal[i, j, r] += phi[i, r] * phi[j, r]
        if k + 1 >= window:
            estimate = theta[:, r].copy()
            if solve_normal_equations(normal[:, :, r].copy(), rhs[:, r].copy(), estimate):
                theta[:, r] = estimate
                inverse = np.empty((n_params, n_params))
                inverse_normal_matrix(normal[:, :, r].copy(), inverse)
                P[:, :, r] = inverse
                window_open[r] = False
                active[r] = 1.0
                n_open -= 1
    return n_open


@nb.njit(cache=True, error_model="numpy")
def drive_rls(c, d, s, traces, tasks, settings, changes):
    """Procedure 2: the loop of Fig. 1 with an RLS step at every sample."""
    n_samples, n_lanes = d.noise.shape
    n_params = len(c.theta_init)
    record = traces.theta.shape[0] == n_samples
    n_taps = len(c.basis[0])
    theta = lane_theta(c.theta_init, n_lanes)
    P = np.empty((n_params, n_params, n_lanes))
    for i in range(n_params):
        for j in range(n_params):
            P[i, j, :] = settings.P0[i, j]
    phi = np.zeros((n_params, n_lanes))
    p_phi = np.zeros((n_params, n_lanes))
    ubar = np.zeros(n_lanes)
    gain = np.zeros(n_lanes)
    error = np.zeros(n_lanes)
    window = settings.initial_window
    normal = np.zeros((n_params, n_params, n_lanes))  # Phi^T Phi of the initial window
    rhs = np.zeros((n_params, n_lanes))
    window_open = np.full(n_lanes, window > 0)
    n_open = n_lanes if window > 0 else 0
    active = np.full(n_lanes, 0.0 if window > 0 else 1.0)  # 1.0 where RLS updates run
    sse = np.zeros(n_lanes)
    emax = np.zeros(n_lanes)
    inflation = np.zeros(n_lanes)
    inv_forgetting = 1.0 / settings.forgetting
    tasks.failed_at[:] = -1
    n_failed = 0
    task = 0
    task_end = d.task_starts[1]
    for k in range(n_samples):
        m = d.history + k
        now = m & d.mask
        plant_and_measure(n_lanes, c, d, s, k, m, now, changes)
        feedback(n_lanes, c, s, m, now, d.mask)
        regressors(n_lanes, n_params, n_taps, d.basis, c.shaper, s.y_m, s.u, m, d.mask, phi, ubar)
        rls_step(n_lanes, theta, P, phi, ubar, active, settings.gate[k], settings.forgetting,
                 inv_forgetting, settings.covariance_limit, p_phi, gain, error,
                 inflation)  # fmt: skip
        if n_open:
            n_open = initial_window_step(theta, P, phi, ubar, normal, rhs, window_open, active,
                                         k, window, n_open)  # fmt: skip
        if record:
            record_regressors(n_params, n_lanes, traces, k, phi, ubar)
            record_covariance(n_params, n_lanes, traces, k, P)
        bad = feedforward_and_error(n_params, n_lanes, theta, d, s, k, now, sse, emax)
        if record:
            record_theta(n_params, n_lanes, traces, k, theta)
        if bad:
            n_failed = mark_failures(n_lanes, s, now, k, tasks.failed_at, n_failed)
            if n_failed == n_lanes:
                return n_failed
        if k + 1 == task_end:
            for r in range(n_lanes):
                if window_open[r]:
                    tasks.flags[r, task] |= FLAG_WINDOW_OPEN
            task, task_end = next_task(n_params, n_lanes, tasks, task, theta, sse, emax,
                                       d.task_starts, task_end)  # fmt: skip
    return n_failed
