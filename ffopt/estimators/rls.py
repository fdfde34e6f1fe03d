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

The compiled loop carries the same step written out in :mod:`ffopt.simulation.kernel` (a call
with array arguments costs ~60 ns of reference counting per sample there, more than the step
itself); a test replays the kernel's phi and ubar through :func:`rls_update` and agrees to 1e-12.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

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
    inv_denom = 1.0 / (forgetting + phi @ p_phi)
    gain = p_phi * inv_denom  # K, eqs. (22), (24)
    theta = theta + gain * (ubar - phi @ theta)  # eq. (21)
    P_next = P - np.outer(p_phi, p_phi) * inv_denom  # P - K phi' P  (P symmetric)
    if np.trace(P_next) / forgetting <= covariance_limit:
        P_next = P_next * (1.0 / forgetting)  # eq. (23) with forgetting
    return theta, 0.5 * (P_next + P_next.T)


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
