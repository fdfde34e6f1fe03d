"""Result files loaded for reporting: small objects with named fields."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ffopt.sweep.statistics import Z_997

#: Magnitudes at or above this are shown as gaps (only a diverged run gets there).
PLOT_LIMIT = 1e150


class _Estimated:
    """What both views say of their estimator, from the resolved config."""

    config: dict

    @property
    def mode(self) -> str:
        return self.config["estimator"]["mode"]

    @property
    def method(self) -> str:
        return method_label(self.config)


@dataclass(frozen=True)
class RunData(_Estimated):
    path: Path | None  # None: not saved
    name: str
    config: dict
    t: np.ndarray
    r: np.ndarray
    error: np.ndarray
    u: np.ndarray
    u_ff: np.ndarray
    u_fb: np.ndarray
    theta: np.ndarray  # (N, n_a)
    theta_true: np.ndarray | None  # theta0, only where the basis spans the plant
    theta_noise_free: np.ndarray | None  # (n_tasks, n_a), where there is no theta0
    task_start_times: np.ndarray
    tasks: dict[str, np.ndarray]
    interval: np.ndarray | None  # (N, n_a, 2): 99.7 % band from the RLS covariance
    basis_names: list[str]
    #: where the plant changes: (times of the changes [s], theta0 after each (n_changes, n_a))
    changes: tuple[np.ndarray, np.ndarray] | None = None
    #: the :class:`ffopt.Run` drawn
    result: object = None

    @property
    def theta_true_tasks(self) -> np.ndarray | None:
        """(n_tasks, n_a) theta0 of the plant in force at each task's end, where the plant
        changes during the run (``/tasks/theta_true``); None otherwise."""
        return self.tasks.get("theta_true")

    @property
    def reference(self) -> tuple[np.ndarray | None, str]:
        """The bias reference per task (n_tasks, n_a) and the name of its column (the run's
        own, :attr:`ffopt.Run.reference`)."""
        return self.result.reference, self.result.reference_column

    @property
    def noise_variance(self) -> float:
        return float(self.config["noise"]["variance"])


@dataclass(frozen=True)
class SweepData(_Estimated):
    path: Path | None  # None: not saved
    name: str
    config: dict
    noise_variance: np.ndarray
    theta: np.ndarray  # (L, R, n_tasks, n_a)
    mean: np.ndarray  # (L, n_tasks, n_a)
    mean_interval: np.ndarray  # (L, n_tasks, n_a, 2)
    interval: np.ndarray
    theory: np.ndarray
    theory_std: np.ndarray  # (L, n_tasks, n_a), NaN where no prediction applies
    std: np.ndarray  # (L, n_tasks, n_a) Monte Carlo standard deviation
    reference: np.ndarray  # (L, n_tasks, n_a): theta0, or the noise-free estimate of each task
    reference_label: str  # "θ0 (true)" or "noise-free estimate"
    rms_error_mean: np.ndarray  # (L, n_tasks)
    count: np.ndarray
    basis_names: list[str]
    theory_curve: tuple[np.ndarray, np.ndarray] | None = None  # (M,), (M, n_tasks, n_a)
    parameter: str = "noise.variance"  # the swept config key
    values: np.ndarray | None = None  # (L,) its values: floats, or strings (default: variances)
    log_values: bool = True  # the values were log-spaced (drawn on a log axis)
    result: object = None  # the ffopt.Sweep drawn

    @property
    def noise_sweep(self) -> bool:
        return self.parameter == "noise.variance"

    @property
    def numeric(self) -> bool:
        """The swept values are numbers (else words, drawn as categories)."""
        return self.values is None or self.values.dtype.kind == "f"

    @property
    def x(self) -> np.ndarray:
        """Where each point is drawn: its value, or its index for words."""
        if self.values is None:
            return self.noise_variance
        return self.values if self.numeric else np.arange(self.values.size, dtype=float)

    @property
    def labels(self) -> list[str]:
        """The swept values as text (table rows, category ticks)."""
        if self.values is None or self.numeric:
            return [f"{v:.6g}" for v in self.x]
        return [str(v) for v in self.values]

    @property
    def x_label(self) -> str:
        return "noise variance σ_v² [m²]" if self.noise_sweep else self.parameter

    def experiment_key(self) -> str:
        """The config without name and estimation method: sweeps with equal keys ran the same
        experiment with different estimators (compared side by side in the report)."""
        config = dict(self.config, name=None, swept=(self.parameter, self.labels))
        est = dict(config["estimator"])
        est.pop("method", None)
        est.pop("instrument", None)
        config["estimator"] = est
        return repr(sorted(config.items()))


def method_label(config: dict) -> str:
    """``LS``, ``IV (reference)``, ``IV (delayed, d = 3)`` or ``none`` from a config."""
    est = config["estimator"]
    if est["mode"] == "none":
        return "none"
    if est.get("method", "ls") == "ls":
        return "LS"
    instrument = est.get("instrument") or {"kind": "reference"}
    if instrument["kind"] == "delayed":
        return f"IV (delayed, d = {instrument['delay']})"
    return f"IV ({instrument['kind']})"


def _theory_curve(text: str, source: str, levels: np.ndarray, points: int = 25):
    """The prediction on a dense log grid over the swept levels, rebuilt from the stored
    config (batch mode only; None where no prediction applies)."""
    from ffopt.config import build_experiment, config_from_text
    from ffopt.simulation import prepare
    from ffopt.theory import predict

    positive = levels[levels > 0]
    if positive.size < 2:
        return None
    experiment = build_experiment(config_from_text(text, source))
    if experiment.estimator.mode != "batch":
        return None
    loop = prepare(experiment)
    if loop.feedforward.denominator is None:
        return None
    grid = np.geomspace(positive.min(), positive.max(), points)
    try:
        return grid, np.stack([predict(loop, float(v)).theta for v in grid])
    except (np.linalg.LinAlgError, ArithmeticError):  # singular or overflowing: no curve
        return None


def _covariance_band(sig) -> np.ndarray | None:
    """theta +- z sqrt(s2 diag P): P scaled by the residual variance of ubar - phi' theta.

    RLS's P is the inverse information without the noise scale; the equation-error variance
    ``s2`` is estimated from the a-priori residuals after the first task (where the estimate
    has settled).  Online mode only.
    """
    if sig.covariance_diagonal is None or sig.phi is None:
        return None
    theta, phi, ubar = sig.theta, sig.phi, sig.ubar
    prior = np.vstack([theta[:1], theta[:-1]])
    resid = ubar - np.einsum("kj,kj->k", phi, prior)
    later = sig.task >= min(1, int(sig.task.max()))
    s2 = float(np.mean(resid[later] ** 2))
    half = Z_997 * np.sqrt(np.maximum(s2 * sig.covariance_diagonal, 0.0))
    return np.stack([theta - half, theta + half], axis=-1)


def _plottable(value: np.ndarray) -> np.ndarray:
    """A diverged run ends in inf or values near the float limit, on which matplotlib cannot
    place ticks: those samples are drawn as gaps."""
    return np.where(np.abs(value) < PLOT_LIMIT, value, np.nan)


def load(path: Path) -> RunData | SweepData:
    """Load a result file; :class:`InputError` (exit 2) for a missing, foreign or damaged file,
    naming what is missing."""
    from ffopt.api import read

    return from_result(read(path))


def from_result(result) -> RunData | SweepData:
    """The report's view of a :class:`ffopt.Run` or :class:`ffopt.Sweep`."""
    from ffopt.api import Run

    return _run_data(result) if isinstance(result, Run) else _sweep_data(result)


def _run_data(run) -> RunData:
    sig, tasks, model = run.signals, run.tasks, run.model
    dt = model.sample_time
    task_arrays = {name: getattr(tasks, name) for name in ("theta", "rms_error", "max_error",
                                                           "flags", "start", "theta_noise_free",
                                                           "theta_true")}  # fmt: skip
    return RunData(
        path=run.path,
        name=run.name,
        config=run.config,
        t=sig.t,
        r=_plottable(sig.r),
        error=_plottable(sig.error),
        u=_plottable(sig.u),
        u_ff=_plottable(sig.u_ff),
        u_fb=_plottable(sig.u_fb),
        theta=_plottable(sig.theta),
        theta_true=model.theta_true,
        theta_noise_free=tasks.theta_noise_free,
        task_start_times=tasks.start * dt,
        tasks={k: v for k, v in task_arrays.items() if v is not None},
        # RLS only: recursive IV's P is not a covariance (not even symmetric)
        interval=_covariance_band(sig) if method_label(run.config) == "LS" else None,
        basis_names=list(model.basis_names),
        changes=(model.changes["start"] * dt, model.changes["theta_true"])
        if model.changes is not None
        else None,
        result=run,
    )


def _sweep_data(sweep) -> SweepData:
    return SweepData(
        path=sweep.path,
        name=sweep.name,
        config=sweep.config,
        noise_variance=sweep.noise_variance,
        theta=sweep.theta,
        mean=sweep.mean,
        mean_interval=sweep.mean_interval,
        interval=sweep.interval,
        theory=sweep.theory,
        theory_std=sweep.theory_std,
        std=sweep.std,
        reference=sweep.reference,
        reference_label="θ0 (true)" if sweep.reference_name == "theta0" else "noise-free estimate",
        rms_error_mean=sweep.rms_error_mean,
        count=sweep.count,
        basis_names=list(sweep.basis_names),
        theory_curve=_theory_curve(sweep.config_yaml, str(sweep.path), sweep.noise_variance)
        if sweep.noise_sweep
        else None,
        parameter=sweep.parameter,
        values=sweep.values,
        log_values=sweep.log_values,
        result=sweep,
    )
