"""Online output error: a recursive prediction-error method for ``y_m = B/A(theta) u + v``
(Procedure 2; docs/theory.md §8).

The output-error model's own state ``x = d(k - 1)`` (its output's differences,
:mod:`ffopt.kernel.output_error`) is estimated with theta, as one vector ``p = (theta, x)``
with ``P`` its (scaled) covariance: the extended Kalman filter of the model, which for
parameters is the recursive Gauss-Newton (prediction-error) method with the predictor's
initial state estimated (Ljung 1999, §11.4 and §11.6; Ljung 1979 on the EKF as a parameter
estimator).  Per sample::

    x-    = f(x, theta; B(q) u),   F = d(theta, x-) / d(theta, x)      (the model's step)
    P-    = F P F'
    e     = y_m - x-_0,            K = P- h / (lambda + h' P- h)       (h picks y = x-_0)
    p     = p- + K e
    P     = (P- - K h' P-) / lambda

The recursion is a linearisation, so it starts where it holds: like the paper's RLS with its
initial window, theta stays at ``theta_init`` over a first window (the first task by default;
``theta_init = 0`` has no model ``B/A`` at all), whose data are fitted in batch (IV start,
Levenberg-Marquardt, :func:`ffopt.kernel.output_error.fit_lanes`); ``theta``, the model's
state at the window's end and ``P = T (J^T J)^-1 T^T`` (``T`` the Jacobian from the window's
initial state to its final one) start the recursion.  Started at theta_init instead, the
recursion settles on a wrong value (paper case from 1 kg: 1.2-1.3 kg after two tasks, noise
free).  Integrators of ``1/A`` (the mass) are handled by the state being estimated, never run
open loop: the cross-covariance of theta and x carries how the state depends on theta, and
each correction of theta corrects the state with it.  Forgetting, the covariance limit (on
theta's block; default its trace at the window's end) and ``update: moving`` are those of
RLS.  The step exists twice with the same
arithmetic: :func:`oe_rpem_step`, compiled, for every lane, and :func:`recursive_oe_update`,
plain numpy; a test holds them equal.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Literal, NamedTuple

import numpy as np

from ffopt.estimators.base import EstimatorDefaults, covariance_limit_problems, setting
from ffopt.estimators.batch_iv import InstrumentDefaults, instrument_settings, instrument_sums
from ffopt.estimators.batch_oe import buffer_sample
from ffopt.estimators.rls import excitation_gate, record  # record: RLS's traces (phi, diag P)
from ffopt.instruments import Instrument, ReferenceRegressor
from ffopt.kernel.driver import instantiate
from ffopt.kernel.layout import FLAG_WINDOW_OPEN
from ffopt.kernel.linalg import solve_general
from ffopt.kernel.output_error import fit_lanes, window_end
from ffopt.kernel.stages import regressors, stage


class OnlineOESettings(NamedTuple):
    forgetting: float
    covariance_limit: float  # on trace(P_theta); negative: its trace at the window's end
    gate: np.ndarray  # (N,) 1.0 where updates run (ffopt.estimators.rls.excitation_gate)
    difference_basis: np.ndarray  # (n_a, n + 1), the kernel's coordinates
    z_det: np.ndarray  # (N, n_a) the window's IV start
    delay: int
    weight: float
    window: int  # samples of the initial window
    rows: int  # n + window
    max_iterations: int


@dataclass(frozen=True)
class RecursiveOutputError(InstrumentDefaults, EstimatorDefaults):
    """Settings of online output error (recursive prediction error with the model's state,
    started from a batch fit of an initial window)."""

    forgetting: float = setting(1.0, description="lambda", gt=0, le=1)
    initial_window: int = setting(
        0, description="samples fitted in batch before the recursion starts; 0: the first task",
        ge=0, le=10**9,
    )  # fmt: skip
    covariance_limit: float | None = setting(
        None, description="bound on trace(P) of theta (default: its trace when the window "
        "closes); needs forgetting < 1", gt=0,
    )  # fmt: skip
    update: Literal["always", "moving"] = setting(
        "always", description="update always, or only where Psi(q) r != 0 (not in dwells)"
    )
    instrument: Instrument = setting(default_factory=ReferenceRegressor,
                                     description="the IV estimate that starts the window's fit "
                                     "(default reference)")  # fmt: skip

    mode: ClassVar[str] = "online"
    method: ClassVar[str] = "oe"
    label: ClassVar[str] = "online output error (Procedure 2, recursive prediction error)"
    records: ClassVar[frozenset[str]] = frozenset({"phi", "ubar", "covariance_diagonal"})
    recursive: ClassVar[bool] = True

    @property
    def short_label(self) -> str:
        return "OE"

    def describe(self) -> str:
        window = self.initial_window or "the first task"
        return f"online OE, lambda {self.forgetting}, window {window}"

    def problems(self, basis_length: int) -> list[tuple[tuple, str]]:
        return super().problems(basis_length) + covariance_limit_problems(self)

    def driver(self):
        return drive_online_oe

    def kernel_settings(self, loop) -> OnlineOESettings:
        gw = np.ascontiguousarray(loop.feedforward.difference_basis, dtype=float)
        window = int(self.initial_window) or int(loop.reference.task_starts[1])
        limit = -1.0 if self.covariance_limit is None else float(self.covariance_limit)
        if self.forgetting == 1.0:
            limit = np.inf
        return OnlineOESettings(float(self.forgetting), limit,
                                excitation_gate(loop.r_basis, self.update), gw,
                                *instrument_settings(self.instrument, loop), window,
                                gw.shape[1] - 1 + window, 20)  # fmt: skip


def recursive_oe_update(theta, x, P, ubar, y_m, gw, forgetting=1.0, covariance_limit=np.inf,
                        gate=1.0):  # fmt: skip
    """One step of the module docstring, state in and state out (new arrays): the plain twin
    of :func:`oe_rpem_step`, the same arithmetic in the same order."""
    n_a, n = gw.shape[0], gw.shape[1] - 1
    n_p = n_a + n
    alpha = gw.T @ theta
    inv = 1.0 / float(np.sum(alpha))  # 1 / A(0)
    tail = np.cumsum(x[::-1])[::-1] if n else np.zeros(0)  # tail_j = sum_{i >= j} x_i
    g = (ubar - float(alpha[:n] @ tail)) * inv
    x_pred = g + tail
    psi = gw[:, :n] @ x_pred + gw[:, n] * g  # psi_i(q) y(k)
    F = np.eye(n_p)
    prefix = np.cumsum(alpha[:n]) if n else np.zeros(0)
    for j in range(n):
        F[n_a + j, :n_a] = -psi * inv  # d x-_j / d theta
        F[n_a + j, n_a:] = (np.arange(n) >= j) - prefix * inv  # d x-_j / d x_m
    P_pred = F @ P @ F.T
    y_pred = x_pred[0] if n else g
    h = n_a  # the row of y = x-_0
    s = forgetting + P_pred[h, h]
    gain = P_pred[:, h] / s * gate
    error = y_m - y_pred
    p_new = np.concatenate([theta, x_pred]) + gain * error
    P_new = P_pred - np.outer(gain, P_pred[h, :])
    trace = float(np.trace(P_new[:n_a, :n_a]))
    inflate = gate > 0.0 and trace / forgetting <= covariance_limit
    P_new = 0.5 * (P_new + P_new.T) * (1.0 / forgetting if inflate else 1.0)
    return p_new[:n_a], p_new[n_a:], P_new


@stage
def oe_rpem_step(n_lanes, n_a, n, theta, x, P, ubar, y_m, now, gw, gate, forgetting,
                 inv_forgetting, covariance_limit, FP, alpha, grad, scratch, active):  # fmt: skip
    """:func:`recursive_oe_update` for every lane, lanes innermost, in place (``y_m`` the signal
    buffer, row ``now``; ``covariance_limit`` per lane).  Lanes whose window has not closed
    (``active`` False) keep theta and P (their model is zero: state at rest, gain zero).

    ``F = [[I, 0], [1 g', U - 1 c']]`` (``U`` the upper triangle of ones: ``d x-_j / d x_m =
    [m >= j] - c_m``, ``c_m = sum_{l <= m} alpha_l / A(0)``; ``g_i = -psi_i(q) y / A(0)``) is
    never formed: ``(F P)_{x_j, k} = t_k + sum_{m >= j} P_{x_m, k}`` with ``t_k = g' P_{theta,
    k} - c' P_{x, k}``, and ``(F P) F'`` the same on the other side.  Work arrays: ``FP``
    (n_p, n_p, R), ``alpha`` (n + 1, R), ``grad`` (n_p, R: g, then c), ``scratch`` (4, R)."""
    n_p = n_a + n
    inv, step, tail, acc = 0, 1, 2, 3  # rows of scratch
    for j in range(n + 1):  # alpha = G_w' theta, and 1 / A(0); zero where the lane is idle
        for r in range(n_lanes):
            alpha[j, r] = 0.0
        for i in range(n_a):
            for r in range(n_lanes):
                alpha[j, r] += gw[i, j] * theta[i, r] * (1.0 if active[r] else 0.0)
    for r in range(n_lanes):
        scratch[acc, r] = 0.0
    for j in range(n + 1):
        for r in range(n_lanes):
            scratch[acc, r] += alpha[j, r]
    for r in range(n_lanes):  # an idle lane's state stays at rest and its P at zero
        scratch[inv, r] = 1.0 / scratch[acc, r] if active[r] else 0.0
        scratch[step, r] = ubar[r]
        scratch[tail, r] = 0.0
    for j in range(n - 1, -1, -1):  # the model's step (oe_step): x- = g + tails
        for r in range(n_lanes):
            scratch[tail, r] += x[j, r]
            scratch[step, r] -= alpha[j, r] * scratch[tail, r]
            x[j, r] = scratch[tail, r]
    for r in range(n_lanes):
        scratch[step, r] *= scratch[inv, r]
    for j in range(n):
        for r in range(n_lanes):
            x[j, r] += scratch[step, r]
    for i in range(n_a):  # g_i = -psi_i(q) y(k) / A(0)
        for r in range(n_lanes):
            grad[i, r] = gw[i, n] * scratch[step, r]
        for j in range(n):
            for r in range(n_lanes):
                grad[i, r] += gw[i, j] * x[j, r]
        for r in range(n_lanes):
            grad[i, r] *= -scratch[inv, r]
    for r in range(n_lanes):
        scratch[acc, r] = 0.0
    for m in range(n):  # c_m = sum_{l <= m} alpha_l / A(0)
        for r in range(n_lanes):
            scratch[acc, r] += alpha[m, r]
            grad[n_a + m, r] = scratch[acc, r] * scratch[inv, r]
    _left(n_lanes, n_a, n, n_p, P, FP, grad, scratch)  # FP = F P
    _right(n_lanes, n_a, n, n_p, FP, P, grad, scratch)  # P- = (F P) F', into P
    h = n_a  # the row of y = x-_0
    for r in range(n_lanes):
        y_pred = x[0, r] if n > 0 else scratch[step, r]
        scratch[tail, r] = (y_m[now, r] - y_pred) * gate  # the error, zero where held
        scratch[acc, r] = (1.0 if active[r] else 0.0) / (forgetting + P[h, h, r])
    for i in range(n_p):
        for r in range(n_lanes):
            FP[0, i, r] = P[h, i, r]  # row h of P-, kept: the downdate overwrites it
    for i in range(n_a):
        for r in range(n_lanes):
            theta[i, r] += P[i, h, r] * scratch[acc, r] * scratch[tail, r]
    for j in range(n):
        for r in range(n_lanes):
            x[j, r] += P[n_a + j, h, r] * scratch[acc, r] * scratch[tail, r]
    for i in range(n_p):  # K = P- h / (lambda + h' P- h), gated, into grad
        for r in range(n_lanes):
            grad[i, r] = FP[0, i, r] * scratch[acc, r] * gate
    for r in range(n_lanes):  # trace(P_theta) after the downdate decides the inflation
        scratch[step, r] = 0.0
    for i in range(n_a):
        for r in range(n_lanes):
            scratch[step, r] += P[i, i, r] - grad[i, r] * FP[0, i, r]
    for r in range(n_lanes):
        inflate = gate > 0.0 and scratch[step, r] * inv_forgetting <= covariance_limit[r]
        scratch[step, r] = inv_forgetting if inflate else 1.0
    for i in range(n_p):  # P = (P- - K h' P-) / lambda, its symmetric part, once per pair
        for j in range(i, n_p):
            for r in range(n_lanes):
                value = (
                    P[i, j, r] - 0.5 * (grad[i, r] * FP[0, j, r] + grad[j, r] * FP[0, i, r])
                ) * scratch[step, r]
                P[i, j, r] = value
                P[j, i, r] = value


@stage
def _left(n_lanes, n_a, n, n_p, P, FP, grad, scratch):
    """``FP = F P`` (:func:`oe_rpem_step`): theta's rows as they are, the state's rows
    ``t_k + sum_{m >= j} P_{x_m, k}``."""
    for k in range(n_p):
        for r in range(n_lanes):
            scratch[3, r] = 0.0
        for i in range(n_a):
            for r in range(n_lanes):
                scratch[3, r] += grad[i, r] * P[i, k, r]
        for m in range(n):
            for r in range(n_lanes):
                scratch[3, r] -= grad[n_a + m, r] * P[n_a + m, k, r]
        for i in range(n_a):
            for r in range(n_lanes):
                FP[i, k, r] = P[i, k, r]
        for r in range(n_lanes):
            scratch[2, r] = scratch[3, r]
        for j in range(n - 1, -1, -1):
            for r in range(n_lanes):
                scratch[2, r] += P[n_a + j, k, r]
                FP[n_a + j, k, r] = scratch[2, r]


@stage
def _right(n_lanes, n_a, n, n_p, FP, out, grad, scratch):
    """``out = (F P) F'``: theta's columns as they are, the state's ``u_i + sum_{m >= j}
    (FP)_{i, x_m}`` with ``u_i = (FP)_{i, theta} g - (FP)_{i, x} c``."""
    for i in range(n_p):
        for r in range(n_lanes):
            scratch[3, r] = 0.0
        for k in range(n_a):
            for r in range(n_lanes):
                scratch[3, r] += FP[i, k, r] * grad[k, r]
        for m in range(n):
            for r in range(n_lanes):
                scratch[3, r] -= FP[i, n_a + m, r] * grad[n_a + m, r]
        for k in range(n_a):
            for r in range(n_lanes):
                out[i, k, r] = FP[i, k, r]
        for r in range(n_lanes):
            scratch[2, r] = scratch[3, r]
        for j in range(n - 1, -1, -1):
            for r in range(n_lanes):
                scratch[2, r] += FP[i, n_a + j, r]
                out[i, n_a + j, r] = scratch[2, r]


@stage
def start(n_params, n_lanes, settings):
    """``phi``, ``ubar``, ``P``, the model's state ``x``, the step's work arrays; the window's
    instrument, IV sums and buffers, its sample count, the lanes whose recursion runs and
    their covariance limits."""
    n = settings.difference_basis.shape[1] - 1
    n_p = n_params + n
    rows = settings.rows
    return (np.zeros((n_params, n_lanes)), np.zeros(n_lanes), np.zeros((n_p, n_p, n_lanes)),
            np.zeros((n, n_lanes)), np.zeros((n_p, n_p, n_lanes)),
            np.zeros((n + 1, n_lanes)), np.zeros((n_p, n_lanes)), np.zeros((4, n_lanes)),
            np.zeros((n_params, n_lanes)), np.zeros((n_params, n_params, n_lanes)),
            np.zeros((n_params, n_lanes)), np.zeros((rows, n_lanes)),
            np.zeros((rows, n_lanes)), np.zeros(1, dtype=np.int64),
            np.zeros(n_lanes, dtype=np.bool_),
            np.full(n_lanes, settings.covariance_limit))  # fmt: skip


@stage
def estimate(n_lanes, n_params, n_taps, k, m, c, d, s, theta, work, settings):
    """Stage 3: the regressors (recorded); in the window its IV sums and buffers (True at its
    last sample: the fit is due), after it the prediction-error step."""
    (phi, ubar, P, x, FP, alpha, grad, scratch, z, cross, rhs, x_buf, y_buf, count, active,
     limit) = work  # fmt: skip
    regressors(n_lanes, n_params, n_taps, d.basis, c.shaper, s, m, d.mask, phi, ubar)
    if count[0] < settings.window:
        instrument_sums(n_lanes, n_taps, k, m, d, s, settings, phi, ubar, z, cross, rhs)
        buffer_sample(n_lanes, x.shape[0] + count[0], m & d.mask, s, ubar, x_buf, y_buf)
        count[0] += 1
        return count[0] == settings.window
    oe_rpem_step(n_lanes, n_params, n_taps - 1, theta, x, P, ubar, s.y_m, m & d.mask,
                 settings.difference_basis,
                 settings.gate[k], settings.forgetting, 1.0 / settings.forgetting, limit, FP,
                 alpha, grad, scratch, active)  # fmt: skip
    return False


@stage
def occasional(n_lanes, k, theta, work, settings):
    """The window's end: IV, the batch fit from it, then theta, the model's state and P
    (:func:`ffopt.kernel.output_error.window_end`) start the recursion."""
    (_phi, _ubar, P, x, _FP, _alpha, _grad, _scratch, _z, cross, rhs, x_buf, y_buf, count,
     active, limit) = work  # fmt: skip
    gw = settings.difference_basis
    n_params = theta.shape[0]
    n = x.shape[0]
    for r in range(n_lanes):
        estimate = theta[:, r].copy()
        if solve_general(cross[:, :, r].copy(), rhs[:, r].copy(), estimate):
            for i in range(n_params):  # loops, not slices: see rls._lane_sums
                theta[i, r] = estimate[i]
    converged = np.zeros(n_lanes, dtype=np.bool_)
    params, _ = fit_lanes(gw, theta, x_buf, y_buf, n, count[0], settings.max_iterations,
                          converged)  # fmt: skip
    ok = window_end(gw, params, x_buf, y_buf, n, count[0], x, P)
    for r in range(n_lanes):
        active[r] = ok[r]
        if limit[r] < 0.0:
            trace = 0.0
            for i in range(n_params):
                trace += P[i, i, r]
            limit[r] = trace


@stage
def close(theta, work, flags, task, settings):
    """Flag the lanes whose window has not closed (or whose fit was singular)."""
    active = work[14]
    for r in range(active.size):
        if not active[r]:
            flags[r, task] |= FLAG_WINDOW_OPEN


#: Procedure 2 with output error: the loop of Fig. 1, an initial window fitted in batch, then a
#: prediction-error step per sample.
# e_fb stored at every lane count: its own step hides the store (ffopt.kernel.driver.Driver)
drive_online_oe = instantiate("drive_online_oe", globals(), start=start, estimate=estimate,
                              occasional=occasional, record=record, close=close,
                              unkept_error=False)  # fmt: skip
