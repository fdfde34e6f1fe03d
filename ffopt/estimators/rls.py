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
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numba as nb
import numpy as np

from ffopt.estimators.base import EstimatorCode


@dataclass(frozen=True)
class RecursiveLeastSquares:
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

    code: ClassVar[EstimatorCode] = EstimatorCode.ONLINE_RLS
    label: ClassVar[str] = "online recursive least squares (Procedure 2)"

    def kernel_arguments(self, n_params: int) -> tuple[np.ndarray, float, float, int]:
        p0 = self.initial_covariance * np.eye(n_params)
        limit = self.covariance_limit
        if limit is None:
            limit = np.inf if self.forgetting == 1.0 else float(np.trace(p0))
        return p0, float(self.forgetting), float(limit), int(self.initial_window)


def rls_update(
    theta: np.ndarray,
    P: np.ndarray,
    phi: np.ndarray,
    ubar: float,
    forgetting: float = 1.0,
    covariance_limit: float = np.inf,
) -> tuple[np.ndarray, np.ndarray]:
    """One RLS step, state in and state out (new arrays; inputs untouched)."""
    p_phi = P @ phi
    gain = p_phi / (forgetting + phi @ p_phi)  # K, eqs. (22), (24)
    theta = theta + gain * (ubar - phi @ theta)  # eq. (21)
    P_next = P - np.outer(gain, p_phi)  # P - K phi' P  (P symmetric)
    if np.trace(P_next) / forgetting <= covariance_limit:
        P_next = P_next / forgetting  # eq. (23) with forgetting
    return theta, 0.5 * (P_next + P_next.T)


@nb.njit(cache=True)
def rls_update_inplace(
    theta: np.ndarray,
    P: np.ndarray,
    phi: np.ndarray,
    ubar: float,
    forgetting: float,
    covariance_limit: float,
    p_phi: np.ndarray,
) -> None:
    """The same step as :func:`rls_update`, in place and allocation-free (``p_phi`` is scratch)."""
    n = theta.size
    denom = forgetting
    residual = ubar
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += P[i, j] * phi[j]
        p_phi[i] = acc
        denom += phi[i] * acc
        residual -= phi[i] * theta[i]
    for i in range(n):
        theta[i] += p_phi[i] / denom * residual  # eq. (21), K = P phi / denom
    trace = 0.0
    for i in range(n):
        for j in range(n):
            P[i, j] -= p_phi[i] * p_phi[j] / denom  # P - K phi' P
        trace += P[i, i]
    scale = 1.0 / forgetting if trace / forgetting <= covariance_limit else 1.0
    for i in range(n):
        for j in range(i, n):
            value = 0.5 * (P[i, j] + P[j, i]) * scale  # eq. (23), symmetrised
            P[i, j] = value
            P[j, i] = value


class RLSFilter:
    """A thin stateful wrapper around :func:`rls_update` (filterpy style)."""

    def __init__(
        self,
        theta0: np.ndarray,
        P0: np.ndarray,
        forgetting: float = 1.0,
        covariance_limit: float = np.inf,
    ) -> None:
        self.theta = np.array(theta0, dtype=float)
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
