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
from typing import ClassVar, Literal, NamedTuple

import numpy as np

from ffopt.estimators.base import RecursiveDefaults, setting
from ffopt.kernel.driver import bind, instantiate, no_occasional
from ffopt.kernel.fused import LaneStep, regressor_lines
from ffopt.kernel.layout import FLAG_WINDOW_OPEN
from ffopt.kernel.linalg import inverse_normal_matrix, solve_normal_equations
from ffopt.kernel.stages import record_covariance, record_regressors, regressors, stage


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
class RecursiveLeastSquares(RecursiveDefaults):
    """Settings of online RLS.

    ``initial_window > 0`` starts like the paper: ``theta`` stays at ``theta_init`` while
    ``Phi^T Phi`` accumulates over the first ``initial_window`` samples (longer if it is still
    singular then), after which ``theta(t0)`` is the least-squares estimate of that window and
    ``P(t0) = (Phi(t0)^T Phi(t0))^-1``.  Otherwise ``P0 = initial_covariance * I``.
    """

    forgetting: float = setting(1.0, description="lambda", gt=0, le=1)
    initial_covariance: float = setting(1e3, description="p0 of the prior P0 (see prior)", gt=0)
    prior: Literal["scaled", "identity"] = setting(
        "scaled",
        description="P0 = p0 diag(1/rms(Psi_j r)^2), invariant to each basis "
        "function's units; identity: P0 = p0 I (the paper)",
    )
    initial_window: int = setting(
        0, description="ls: samples for P(t0) = (Phi^T Phi)^-1; 0 uses P0 = p0 I", ge=0, le=10**9
    )
    covariance_limit: float | None = setting(
        None, description="bound on trace(P) (default trace(P0)); needs forgetting < 1", gt=0
    )
    update: Literal["always", "moving"] = setting(
        "always", description="update always, or only where Psi(q) r != 0 (not in dwells)"
    )  # see excitation_gate

    mode: ClassVar[str] = "online"
    method: ClassVar[str] = "ls"
    label: ClassVar[str] = "online recursive least squares (Procedure 2)"
    records: ClassVar[frozenset[str]] = frozenset({"phi", "ubar", "covariance_diagonal"})
    covariance_band: ClassVar[bool] = True

    def driver(self):
        return drive_rls_windowed if self.initial_window > 0 else drive_rls

    def kernel_settings(self, loop) -> RLSSettings:
        p0, limit = self.kernel_covariance(loop)
        return RLSSettings(p0, float(self.forgetting), limit, int(self.initial_window),
                           excitation_gate(loop.r_basis, self.update))  # fmt: skip

    def settings(self, n_params: int, regressor_rms=None) -> RLSSettings:
        """The driver's numbers for ``n_params`` parameters in the basis' own units."""
        p0, limit = self.covariance_bound(n_params, regressor_rms)
        return RLSSettings(p0, float(self.forgetting), limit, int(self.initial_window),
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


def fused_state(orders) -> list[tuple[str, str]]:
    """:func:`start` as lane arrays of the fused pass (:mod:`ffopt.kernel.fused`): ``P = P0``
    in every lane, an array per entry."""
    n = orders.params
    return [(f"P{i}_{j}", f"settings.P0[{i}, {j}]") for i in range(n) for j in range(n)]


def fused_start(orders) -> list[str]:
    """The step's constants (``inv_forgetting`` is the same double as the one :func:`estimate`
    computes every sample)."""
    return ["forgetting = settings.forgetting", "inv_forgetting = 1.0 / forgetting",
            "limit = settings.covariance_limit"]  # fmt: skip


def fused_sample(orders) -> list[str]:
    """This sample's gate (:func:`excitation_gate`), once for all lanes."""
    return ["gate = settings.gate[k]"]


def fused_lane(orders) -> list[str]:
    """:func:`estimate` for lane ``r`` as lines of the fused pass: the regressors, then
    :func:`rls_step`'s arithmetic in its order, its loops unrolled (``active`` is 1.0: no
    initial window), ``phi``, ``P phi`` and the gain in registers, each entry of ``P`` a
    lane array of its own (``P{i}_{j}``)."""
    n = orders.params
    lines = regressor_lines(orders)
    for i in range(n):
        lines.append(f"p_phi{i} = 0.0")
        lines += [f"p_phi{i} += P{i}_{j}[r] * phi{j}" for j in range(n)]  # P phi
    lines += ["q = 0.0", "pred = 0.0"]
    for i in range(n):
        lines += [f"q += phi{i} * p_phi{i}", f"pred += phi{i} * theta{i}[r]"]
    lines += ["gain = 1.0 / (forgetting + q) * 1.0 * gate",  # K = P phi gain, eqs. (22), (24)
              "error = ubar - pred"]  # fmt: skip
    lines += [f"theta{i}[r] += p_phi{i} * gain * error" for i in range(n)]  # eq. (21)
    lines.append("trace = 0.0")
    for i in range(n):
        lines += [f"P{i}_{j}[r] -= p_phi{i} * p_phi{j} * gain" for j in range(n)]
        lines.append(f"trace += P{i}_{i}[r]")
    lines += ["inflate = 1.0 * gate > 0.0 and trace * inv_forgetting <= limit",
              "inflation = inv_forgetting if inflate else 1.0"]  # fmt: skip
    for i in range(n):
        for j in range(i, n):  # eq. (23), symmetric
            lines += [f"v = 0.5 * (P{i}_{j}[r] + P{j}_{i}[r]) * inflation",
                      f"P{i}_{j}[r] = v", f"P{j}_{i}[r] = v"]  # fmt: skip
    return lines


@stage
def _lane_sums(normal, rhs, r, matrix, vector):
    """Lane r of the window's sums into ``matrix`` (n_a, n_a) and ``vector`` (n_a,)."""
    for i in range(vector.size):
        vector[i] = rhs[i, r]
        for j in range(vector.size):
            matrix[i, j] = normal[i, j, r]


@stage
def accumulate_window(z, phi, ubar, normal, rhs, r):
    """Lane r's window sums: ``Z^T Phi`` into ``normal``, ``Z^T Ubar`` into ``rhs``."""
    for i in range(phi.shape[0]):
        rhs[i, r] += z[i, r] * ubar[r]
        for j in range(phi.shape[0]):
            normal[i, j, r] += z[i, r] * phi[j, r]


@stage
def open_lane(theta, P, estimate, inverse, r, window_open, active):
    """Start lane r's recursion from the window: theta, P, and the lane opened."""
    for i in range(estimate.size):
        theta[i, r] = estimate[i]
        for j in range(estimate.size):
            P[i, j, r] = inverse[i, j]
    window_open[r] = 0.0
    active[r] = 1.0


def window_step(theta, P, z, phi, ubar, normal, rhs, window_open, active, k, window, n_open):
    """The paper's start ``theta(t0) = (Z^T Phi)^-1 Z^T Ubar``, ``P(t0) = (Z^T Phi)^-1``
    (RLS: ``z = phi``): accumulate the window's sums of the lanes still open; once ``k + 1 >=
    window`` and ``window_solve`` (bound per estimator by :func:`~ffopt.kernel.driver.bind`)
    finds them regular, set theta to the window's estimate and P to the inverse (the
    recursion's exact state after those samples without a prior), and open the lane for the
    recursion.  Returns the number of lanes still open.

    Lane r's sums are copied out by loops: a slice assignment or copy costs the driver's first
    compile seconds (numba compiles its shape-mismatch message, string formatting included).
    """
    n_params = phi.shape[0]
    matrix = np.empty((n_params, n_params))
    vector = np.empty(n_params)
    estimate = np.empty(n_params)
    inverse = np.empty((n_params, n_params))
    for r in range(phi.shape[1]):
        if not window_open[r]:
            continue
        accumulate_window(z, phi, ubar, normal, rhs, r)
        if k + 1 < window:
            continue
        for i in range(n_params):
            estimate[i] = theta[i, r]
        if window_solve(normal, rhs, r, matrix, vector, estimate, inverse):  # noqa: F821
            open_lane(theta, P, estimate, inverse, r, window_open, active)
            n_open -= 1
    return n_open


@stage
def cholesky_window_solve(normal, rhs, r, matrix, vector, estimate, inverse):
    """RLS's window: ``Phi^T Phi`` is symmetric, solved by Cholesky into ``estimate`` and
    inverted into ``inverse``; False (both untouched) when it is singular."""
    _lane_sums(normal, rhs, r, matrix, vector)
    if not solve_normal_equations(matrix, vector, estimate):
        return False
    _lane_sums(normal, rhs, r, matrix, vector)
    inverse_normal_matrix(matrix, inverse)
    return True


#: RLS's initial window (a compiled function of its own: only the windowed driver calls it).
initial_window_step = bind(window_step, "initial_window_step", globals(),
                           window_solve=cholesky_window_solve)  # fmt: skip


@stage
def flag_open_windows(window_open, flags, task):
    """Flag the lanes whose initial window is still open at the task's end."""
    for r in range(window_open.size):
        if window_open[r]:
            flags[r, task] |= FLAG_WINDOW_OPEN


@stage
def start(n_params, n_lanes, settings):
    """``phi``, ``ubar``, ``P = P0`` every lane, the step's work arrays, and the initial
    window's sums, open flags, ``active`` (1.0 where RLS updates run) and open count."""
    P = np.zeros((n_params, n_params, n_lanes))
    for i in range(n_params):
        for j in range(n_params):
            P[i, j, :] = settings.P0[i, j]
    window = settings.initial_window
    # np.full, not arrays filled by loops here: those made the state reference-counted every
    # sample (one lane: 210 against 73 ns per sample; benchmarks/bench_kernel.py).  Every
    # array is float and made by np.zeros or np.full(n, float) (the open flags 1.0/0.0, the
    # open count a float): each other signature of np.empty, np.zeros or np.full is one more
    # function compiled in every first run (0.07 s each; benchmarks/bench_cold.py)
    return (np.zeros((n_params, n_lanes)), np.zeros(n_lanes), P,
            np.zeros((n_params, n_lanes)), np.zeros(n_lanes), np.zeros(n_lanes),
            np.zeros(n_lanes), np.zeros((n_params, n_params, n_lanes)),
            np.zeros((n_params, n_lanes)), np.full(n_lanes, 1.0 if window > 0 else 0.0),
            np.full(n_lanes, 0.0 if window > 0 else 1.0),
            np.full(1, float(n_lanes) if window > 0 else 0.0))  # fmt: skip


@stage
def estimate(n_lanes, n_params, n_taps, k, m, c, d, s, theta, work, settings):
    """Stage 3: the regressors, the RLS step (eqs. 21-24), the initial window while open."""
    (phi, ubar, P, p_phi, gain, error, inflation, _normal, _rhs, _window_open,
     active, open_count) = work  # fmt: skip
    inv_forgetting = 1.0 / settings.forgetting  # the same double as computed once
    regressors(n_lanes, n_params, n_taps, d.basis, c.shaper, s, m, d.mask, phi, ubar)
    rls_step(n_lanes, theta, P, phi, ubar, active, settings.gate[k], settings.forgetting,
             inv_forgetting, settings.covariance_limit, p_phi, gain, error,
             inflation)  # fmt: skip
    return open_count[0] > 0  # the initial window's step is due (occasional)


@stage
def occasional(n_lanes, k, theta, work, settings):
    """The initial window's step while a lane's window is open (:func:`initial_window_step`)."""
    (phi, ubar, P, _p_phi, _gain, _error, _inflation, normal, rhs, window_open,
     active, open_count) = work  # fmt: skip
    open_count[0] = initial_window_step(theta, P, phi, phi, ubar, normal, rhs, window_open,
                                        active, k, settings.initial_window,
                                        open_count[0])  # fmt: skip


@stage
def record(n_params, n_lanes, traces, k, work):
    record_regressors(n_params, n_lanes, traces, k, work[0], work[1])
    record_covariance(n_params, n_lanes, traces, k, work[2])


@stage
def close(theta, work, flags, task, settings):
    """Flag the lanes whose initial window is still open at the task's end."""
    flag_open_windows(work[9], flags, task)


#: Procedure 2: the loop of Fig. 1 with an RLS step at every sample, from ``P0``.
drive_rls = instantiate("drive_rls", globals(), start=start, estimate=estimate,
                        occasional=no_occasional, record=record, close=close,
                        lane_step=LaneStep(fused_state, fused_start, fused_sample,
                                           fused_lane))  # fmt: skip
#: The same with the paper's initial window (a driver of its own, so that the window's solves
#: are compiled only where a config asks for the window).
drive_rls_windowed = instantiate("drive_rls_windowed", globals(), start=start,
                                 estimate=estimate, occasional=occasional, record=record,
                                 close=close)  # fmt: skip
