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

from ffopt.estimators.base import EstimatorDefaults, setting
from ffopt.estimators.batch_iv import InstrumentDefaults, instrument_settings, iv_accumulate
from ffopt.estimators.rls import excitation_gate
from ffopt.instruments import Instrument, ReferenceRegressor
from ffopt.kernel.driver import instantiate
from ffopt.kernel.layout import FLAG_WINDOW_OPEN
from ffopt.kernel.linalg import solve_general
from ffopt.kernel.output_error import fit_lanes, window_end
from ffopt.kernel.stages import (
    instrument,
    record_covariance,
    record_regressors,
    regressors,
    stage,
)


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
        out = super().problems(basis_length)
        if self.covariance_limit is not None and self.forgetting == 1.0:
            out.append((("covariance_limit",), "has no effect with forgetting = 1 (P only "
                        "shrinks): remove it or set forgetting < 1"))  # fmt: skip
        return out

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
    alpha_sum = float(np.sum(alpha))
    tail = np.cumsum(x[::-1])[::-1] if n else np.zeros(0)  # tail_j = sum_{i >= j} x_i
    g = (ubar - float(alpha[:n] @ tail)) / alpha_sum
    x_pred = g + tail
    psi = gw[:, :n] @ x_pred + gw[:, n] * g  # psi_i(q) y(k)
    F = np.eye(n_p)
    prefix = np.cumsum(alpha[:n]) if n else np.zeros(0)
    for j in range(n):
        F[n_a + j, :n_a] = -psi / alpha_sum  # d x-_j / d theta
        F[n_a + j, n_a:] = (np.arange(n) >= j) - prefix / alpha_sum  # d x-_j / d x_m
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
def oe_rpem_step(n_lanes, theta, x, P, ubar, y_m, now, gw, gate, forgetting, inv_forgetting,
                 covariance_limit, F, P_pred, gain, active):  # fmt: skip
    """:func:`recursive_oe_update` for every lane whose window has closed (``active``), in
    place (``y_m`` the signal buffer, row ``now``; ``covariance_limit`` per lane); work
    arrays ``F``, ``P_pred`` (n_p, n_p, R) and ``gain`` (n_p, R)."""
    n_a = theta.shape[0]
    n = x.shape[0]
    n_p = n_a + n
    for r in range(n_lanes):
        if not active[r]:
            continue
        alpha_sum = 0.0
        for j in range(n + 1):
            a = 0.0
            for i in range(n_a):
                a += gw[i, j] * theta[i, r]
            alpha_sum += a
        acc = ubar[r]
        tail = 0.0
        prefix = 0.0
        for j in range(n - 1, -1, -1):
            tail += x[j, r]
            a = 0.0
            for i in range(n_a):
                a += gw[i, j] * theta[i, r]
            acc -= a * tail
            x[j, r] = tail  # tail_j for now
        g = acc / alpha_sum
        for j in range(n):
            x[j, r] += g  # x-_j = g + tail_j
        for i in range(n_a):  # d x-_j / d theta_i, the same for every j
            psi = gw[i, n] * g
            for j in range(n):
                psi += gw[i, j] * x[j, r]
            for j in range(n):
                F[n_a + j, i, r] = -psi / alpha_sum
        for m in range(n):  # d x-_j / d x_m = [m >= j] - sum_{l <= m} alpha_l / alpha_sum
            a = 0.0
            for i in range(n_a):
                a += gw[i, m] * theta[i, r]
            prefix += a
            for j in range(n):
                F[n_a + j, n_a + m, r] = (1.0 if m >= j else 0.0) - prefix / alpha_sum
        for i in range(n_a):
            for j in range(n_p):
                F[i, j, r] = 1.0 if i == j else 0.0
        for i in range(n_p):  # F P into P_pred, then P- = (F P) F' into P
            for k in range(n_p):
                acc = 0.0
                for m in range(n_p):
                    acc += F[i, m, r] * P[m, k, r]
                P_pred[i, k, r] = acc
        for i in range(n_p):
            for j in range(n_p):
                acc = 0.0
                for k in range(n_p):
                    acc += P_pred[i, k, r] * F[j, k, r]
                P[i, j, r] = acc
        h = n_a
        y_pred = x[0, r] if n > 0 else g
        s = forgetting + P[h, h, r]
        error = y_m[now, r] - y_pred
        for i in range(n_p):
            gain[i, r] = P[i, h, r] / s * gate
            P_pred[0, i, r] = P[h, i, r]  # row h of P-, kept: the downdate overwrites it
        for i in range(n_a):
            theta[i, r] += gain[i, r] * error
        for j in range(n):
            x[j, r] += gain[n_a + j, r] * error
        trace = 0.0
        for i in range(n_p):
            for j in range(n_p):
                P[i, j, r] -= gain[i, r] * P_pred[0, j, r]  # P- - K h' P-
        for i in range(n_a):
            trace += P[i, i, r]
        inflate = gate > 0.0 and trace * inv_forgetting <= covariance_limit[r]
        inflation = inv_forgetting if inflate else 1.0
        for i in range(n_p):
            for j in range(i, n_p):
                value = 0.5 * (P[i, j, r] + P[j, i, r]) * inflation
                P[i, j, r] = value
                P[j, i, r] = value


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
            np.zeros((n_p, n_p, n_lanes)), np.zeros((n_p, n_lanes)),
            np.zeros((n_params, n_lanes)), np.zeros((n_params, n_params, n_lanes)),
            np.zeros((n_params, n_lanes)), np.zeros((rows, n_lanes)),
            np.zeros((rows, n_lanes)), np.zeros(1, dtype=np.int64),
            np.zeros(n_lanes, dtype=np.bool_), np.full(n_lanes, settings.covariance_limit))  # fmt: skip


@stage
def estimate(n_lanes, n_params, n_taps, k, m, c, d, s, theta, work, settings):
    """Stage 3: the regressors (recorded); in the window its IV sums and buffers (True at its
    last sample: the fit is due), after it the prediction-error step."""
    (phi, ubar, P, x, F, P_pred, gain, z, cross, rhs, x_buf, y_buf, count, active,
     limit) = work  # fmt: skip
    regressors(n_lanes, n_params, n_taps, d.basis, c.shaper, s, m, d.mask, phi, ubar)
    if count[0] < settings.window:
        instrument(n_lanes, n_taps, k, settings.z_det, settings.delay, settings.weight,
                   d.basis, s.y_m, m, d.mask, z)  # fmt: skip
        iv_accumulate(n_lanes, cross, rhs, z, phi, ubar)
        row = x.shape[0] + count[0]
        now = m & d.mask
        for r in range(n_lanes):
            x_buf[row, r] = ubar[r]
            y_buf[row, r] = s.y_m[now, r]
        count[0] += 1
        return count[0] == settings.window
    oe_rpem_step(n_lanes, theta, x, P, ubar, s.y_m, m & d.mask, settings.difference_basis,
                 settings.gate[k], settings.forgetting, 1.0 / settings.forgetting, limit, F,
                 P_pred, gain, active)  # fmt: skip
    return False


@stage
def occasional(n_lanes, k, theta, work, settings):
    """The window's end: IV, the batch fit from it, then theta, the model's state and P
    (:func:`ffopt.kernel.output_error.window_end`) start the recursion."""
    (_phi, _ubar, P, x, _F, _P_pred, _gain, _z, cross, rhs, x_buf, y_buf, count, active,
     limit) = work  # fmt: skip
    gw = settings.difference_basis
    n_params = theta.shape[0]
    n = x.shape[0]
    for r in range(n_lanes):
        estimate = theta[:, r].copy()
        if solve_general(cross[:, :, r].copy(), rhs[:, r].copy(), estimate):
            theta[:, r] = estimate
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
def record(n_params, n_lanes, traces, k, work):
    record_regressors(n_params, n_lanes, traces, k, work[0], work[1])
    record_covariance(n_params, n_lanes, traces, k, work[2])


@stage
def close(theta, work, flags, task, settings):
    """Flag the lanes whose window has not closed (or whose fit was singular)."""
    active = work[13]
    for r in range(active.size):
        if not active[r]:
            flags[r, task] |= FLAG_WINDOW_OPEN


#: Procedure 2 with output error: the loop of Fig. 1, an initial window fitted in batch, then a
#: prediction-error step per sample.
drive_online_oe = instantiate("drive_online_oe", globals(), start=start, estimate=estimate,
                              occasional=occasional, record=record, close=close)  # fmt: skip
