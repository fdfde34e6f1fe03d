"""A test-only estimator, normalised LMS, in one module: what adding an estimator takes.

Settings (a frozen dataclass whose fields carry their description and bounds: the config's
model is generated from them), the compiled per-sample step beside its plain twin, the four
hooks of the driver template, and the driver.  Registered for a test with
``ffopt.estimators.registered(NormalisedLMS)``; nothing else in ffopt changes (the config,
store, API and report learn of it from the registry).  ``tests/test_kernel.py`` runs it from
YAML to the report.

    theta = theta + mu phi (ubar - phi' theta) / (1 + phi' phi)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import numpy as np

from ffopt.estimators.base import EstimatorDefaults, setting
from ffopt.kernel.driver import instantiate, no_close, no_occasional
from ffopt.kernel.stages import record_regressors, regressors, stage


class NLMSSettings(NamedTuple):
    step_size: float


@dataclass(frozen=True)
class NormalisedLMS(EstimatorDefaults):
    """Online normalised LMS (test only)."""

    step_size: float = setting(0.5, description="mu, the normalised step", gt=0, lt=2)

    mode: ClassVar[str] = "online"
    method: ClassVar[str] = "nlms"
    label: ClassVar[str] = "normalised LMS (test)"
    records: ClassVar[frozenset[str]] = frozenset({"phi", "ubar"})
    recursive: ClassVar[bool] = True

    def describe(self) -> str:
        return f"online NLMS, step {self.step_size}"

    def driver(self):
        return drive_nlms

    def kernel_settings(self, loop) -> NLMSSettings:
        return NLMSSettings(float(self.step_size))


def nlms_update(theta: np.ndarray, phi: np.ndarray, ubar: float, step_size: float) -> np.ndarray:
    """One NLMS step, state in and state out (the plain twin of :func:`nlms_step`)."""
    err, norm = ubar, 1.0
    for i in range(phi.size):
        err -= phi[i] * theta[i]
        norm += phi[i] * phi[i]
    return theta + step_size * phi * err / norm


@stage
def nlms_step(n_lanes, theta, phi, ubar, step_size):
    """:func:`nlms_update` for every lane, in place."""
    n_params = phi.shape[0]
    for r in range(n_lanes):
        err = ubar[r]
        norm = 1.0
        for i in range(n_params):
            err -= phi[i, r] * theta[i, r]
            norm += phi[i, r] * phi[i, r]
        for i in range(n_params):
            theta[i, r] += step_size * phi[i, r] * err / norm


@stage
def start(n_params, n_lanes, settings):
    return np.zeros((n_params, n_lanes)), np.zeros(n_lanes)  # phi, ubar


@stage
def estimate(n_lanes, n_params, n_taps, k, m, c, d, s, theta, work, settings):
    phi, ubar = work
    regressors(n_lanes, n_params, n_taps, d.basis, c.shaper, s, m, d.mask, phi, ubar)
    nlms_step(n_lanes, theta, phi, ubar, settings.step_size)
    return False


@stage
def record(n_params, n_lanes, traces, k, work):
    record_regressors(n_params, n_lanes, traces, k, work[0], work[1])


drive_nlms = instantiate("drive_nlms", globals(), start=start, estimate=estimate,
                         occasional=no_occasional, record=record, close=no_close)  # fmt: skip
