"""Result files loaded for reporting: small objects with named fields."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ffopt import store
from ffopt.config import parse_resolved
from ffopt.errors import InputError
from ffopt.sweep.statistics import Z_997

#: Magnitudes at or above this are shown as gaps (only a diverged run gets there).
PLOT_LIMIT = 1e150


@dataclass(frozen=True)
class RunData:
    path: Path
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

    @property
    def mode(self) -> str:
        return self.config["estimator"]["mode"]

    @property
    def method(self) -> str:
        return method_label(self.config)

    @property
    def theta_true_tasks(self) -> np.ndarray | None:
        """(n_tasks, n_a) theta0 of the plant in force at each task's end, where the plant
        changes during the run (``/tasks/theta_true``); None otherwise."""
        return self.tasks.get("theta_true")

    @property
    def reference(self) -> tuple[np.ndarray | None, str]:
        """The bias reference per task (n_tasks, n_a) and the name of its column."""
        n_tasks = self.tasks["theta"].shape
        if self.theta_true_tasks is not None:
            return self.theta_true_tasks, "theta0"
        if self.theta_true is not None:
            return np.broadcast_to(self.theta_true, n_tasks), "theta0"
        return self.theta_noise_free, "theta (noise-free)"

    @property
    def noise_variance(self) -> float:
        return float(self.config["noise"]["variance"])


@dataclass(frozen=True)
class SweepData:
    path: Path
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

    @property
    def mode(self) -> str:
        return self.config["estimator"]["mode"]

    @property
    def method(self) -> str:
        return method_label(self.config)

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


def _covariance_band(g: dict) -> np.ndarray | None:
    """theta +- z sqrt(s2 diag P): P scaled by the residual variance of ubar - phi' theta.

    RLS's P is the inverse information without the noise scale; the equation-error variance
    ``s2`` is estimated from the a-priori residuals after the first task (where the estimate
    has settled).  Online mode only.
    """
    sig = g["signals"]
    if "covariance_diagonal" not in sig or "phi" not in sig:
        return None
    theta, phi, ubar = sig["theta"], sig["phi"], sig["ubar"]
    prior = np.vstack([theta[:1], theta[:-1]])
    resid = ubar - np.einsum("kj,kj->k", phi, prior)
    later = sig["task"] >= min(1, int(sig["task"].max()))
    s2 = float(np.mean(resid[later] ** 2))
    half = Z_997 * np.sqrt(np.maximum(s2 * sig["covariance_diagonal"], 0.0))
    return np.stack([theta - half, theta + half], axis=-1)


def _sweep_reference(s: dict, attrs: dict) -> dict:
    """(L, n_tasks, n_a): what the sweep measured biases against (``/sweep/reference``), in
    files without it theta0 where stored, else the noise-free estimates."""
    shape = s["theta_mean"].shape
    theta0 = attrs.get("bias_reference", "theta0") == "theta0"
    label = "θ0 (true)" if theta0 else "noise-free estimate"
    if "reference" in s:
        return {"reference": s["reference"], "reference_label": label}
    if "theta_true" in s and np.all(np.isfinite(s["theta_true"])):
        return {"reference": np.broadcast_to(s["theta_true"], shape),
                "reference_label": "θ0 (true)"}  # fmt: skip
    free = s.get("theta_noise_free", np.full(shape[1:], np.nan))
    return {"reference": np.broadcast_to(free, shape), "reference_label": "noise-free estimate"}


def _swept(s: dict, attrs: dict) -> dict:
    """The swept key and its values (files of noise sweeps before ``sweep param``: none)."""
    if "parameter" not in s:
        return {}
    parameter = s["parameter"]
    parameter = parameter.decode() if isinstance(parameter, bytes) else str(parameter)
    values = np.asarray(s["values"])
    if values.dtype.kind in "OSU":
        values = np.array([v.decode() if isinstance(v, bytes) else str(v) for v in values],
                          dtype=object)  # fmt: skip
    else:
        values = values.astype(float)
    log = bool(attrs.get("log_values", parameter == "noise.variance"))
    return {"parameter": parameter, "values": values, "log_values": log}


def load(path: Path) -> RunData | SweepData:
    """Load a result file; :class:`InputError` (exit 2) for a missing, foreign or damaged file,
    naming what is missing."""
    try:
        return _load(path)
    except KeyError as exc:
        raise InputError(
            f"{path}: not a complete ffopt result: {exc.args[0]!r} is missing"
        ) from None
    except (TypeError, AttributeError, ValueError, IndexError) as exc:
        raise InputError(f"{path}: damaged ffopt result ({exc.__class__.__name__}: "
                         f"{str(exc).splitlines()[0] if str(exc) else ''})") from None  # fmt: skip


def _load(path: Path) -> RunData | SweepData:
    path = Path(path)
    kind = store.file_kind(path)
    if kind not in ("run", "sweep"):
        raise InputError(f"{path}: unsupported result kind {kind!r} (expected run or sweep)")
    g = store.read_groups(path)
    attrs = g["attrs"]
    config = parse_resolved(attrs["config"])
    model = g["model"]
    names = list(model["attrs"].get("basis_names", []))
    theta_true = model.get("theta_true")
    if kind == "run":
        sig, tasks = g["signals"], g["tasks"]
        for name, value in sig.items():
            # a diverged run ends in inf or values near the float limit, on which matplotlib
            # cannot place ticks: plot those samples as gaps
            if isinstance(value, np.ndarray) and value.dtype.kind == "f":
                sig[name] = np.where(np.abs(value) < PLOT_LIMIT, value, np.nan)
        dt = float(model["attrs"]["sample_time"])
        return RunData(
            path=path,
            name=str(attrs["name"]),
            config=config,
            t=sig["t"],
            r=sig["r"],
            error=sig["error"],
            u=sig["u"],
            u_ff=sig["u_ff"],
            u_fb=sig["u_fb"],
            theta=sig["theta"],
            theta_true=theta_true,
            theta_noise_free=tasks.get("theta_noise_free"),
            task_start_times=tasks["start"] * dt,
            tasks={k: v for k, v in tasks.items() if k != "attrs"},
            # RLS only: recursive IV's P is not a covariance (not even symmetric)
            interval=_covariance_band(g) if method_label(config) == "LS" else None,
            basis_names=names,
            changes=(model["changes"]["start"] * dt, model["changes"]["theta_true"])
            if "changes" in model
            else None,
        )
    s = g["sweep"]
    swept = _swept(s, attrs)
    return SweepData(
        path=path,
        name=str(attrs["name"]),
        config=config,
        noise_variance=s["noise_variance"],
        theta=s["theta"],
        mean=s["theta_mean"],
        mean_interval=s["theta_mean_interval"],
        interval=s["theta_interval"],
        theory=s["theory"],
        theory_std=s.get("theory_std", np.full(s["theory"].shape, np.nan)),
        std=s["theta_std"],
        **_sweep_reference(s, attrs),
        rms_error_mean=s["rms_error_mean"],
        count=s["count"],
        basis_names=names,
        theory_curve=_theory_curve(attrs["config"], str(path), s["noise_variance"])
        if swept.get("parameter", "noise.variance") == "noise.variance"
        else None,
        **swept,
    )
