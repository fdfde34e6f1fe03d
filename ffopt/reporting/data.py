"""Results as the report draws them: thin views of :class:`ffopt.Run` and :class:`ffopt.Sweep`
(read only: the report never rebuilds the core or runs the theory)."""

from __future__ import annotations

import functools

import numpy as np

from ffopt.schema import Z_997

#: Magnitudes at or above this are shown as gaps (only a diverged run gets there).
PLOT_LIMIT = 1e150


def name_results(views: list, labels: list[str | None] | None = None) -> None:
    """Give every view the name the report shows: ``labels[i]`` where given, else the
    result's own label; names that several results share are told apart by the first of
    what differs between them that does (the estimator, the noise variance, the file name),
    else numbered."""
    names = [(labels[i] if labels and labels[i] else None) or getattr(v.result, "label", "")
             or v.result.name for i, v in enumerate(views)]  # fmt: skip
    for name in set(names):
        group = [i for i, n in enumerate(names) if n == name]
        if len(group) < 2:
            continue
        for detail in (_estimator_detail, _noise_detail, _file_detail):
            details = [detail(views[i]) for i in group]
            if len(set(details)) == len(group):
                for i, d in zip(group, details, strict=True):
                    names[i] = f"{name} ({d})"
                break
        else:
            for k, i in enumerate(group, start=1):
                names[i] = f"{name} #{k}"
    for view, name in zip(views, names, strict=True):
        view.__dict__["name"] = name  # read before the result's own (``_View.__getattr__``)


def _estimator_detail(view) -> str:
    return view.result.how


def _noise_detail(view) -> str:
    variance = view.result.config.get("noise", {}).get("variance")
    return f"noise {variance:g}" if isinstance(variance, int | float) else "noise ?"


def _file_detail(view) -> str:
    path = view.result.path
    return path.name if path is not None else "in memory"


class _View:
    """The report's view of a result: every attribute of the :class:`ffopt.Run` or
    :class:`ffopt.Sweep` (``result``), and what the report derives from it for drawing.
    Nothing here rebuilds the core: what the estimator and the model are is read as stored."""

    def __init__(self, result) -> None:
        self.result = result

    def __getattr__(self, name: str):
        if name == "result":
            raise AttributeError(name)
        return getattr(self.result, name)

    @property
    def method(self) -> str:
        """``LS``, ``IV (reference)``, ``none``, ... (stored with the result)."""
        return self.result.method_label

    @property
    def basis_names(self) -> list[str]:
        return list(self.result.model.basis_names)


class _Plottable:
    """A signal of the run as drawn: the stored signal with diverged samples as gaps
    (:func:`_plottable`), computed on first use and kept."""

    def __set_name__(self, owner, name: str) -> None:
        self.name = name

    def __get__(self, view, owner=None):
        if view is None:
            return self
        value = _plottable(getattr(view.result.signals, self.name))
        view.__dict__[self.name] = value  # later reads find it there
        return value


class RunData(_View):
    """A run as drawn: its signals with diverged samples as gaps, task start times, the RLS
    covariance band where the estimator's ``P`` is one."""

    @property
    def t(self) -> np.ndarray:
        return self.result.signals.t

    r = _Plottable()
    error = _Plottable()
    u = _Plottable()
    u_ff = _Plottable()
    u_fb = _Plottable()
    theta = _Plottable()

    @property
    def theta_true(self) -> np.ndarray | None:
        """theta0, only where the basis spans the plant."""
        return self.result.model.theta_true

    @property
    def theta_noise_free(self) -> np.ndarray | None:
        """(n_tasks, n_a), where there is no theta0."""
        return self.result.tasks.theta_noise_free

    @property
    def tasks(self) -> dict[str, np.ndarray]:
        """Every stored ``/tasks`` dataset by name."""
        return self.result.tasks.arrays

    @property
    def task_start_times(self) -> np.ndarray:
        return self.result.tasks.start * self.result.model.sample_time

    @functools.cached_property
    def interval(self) -> np.ndarray | None:
        """(N, n_a, 2): the 99.7 % band from the RLS covariance (estimators whose ``P`` is the
        inverse information: ``covariance_band``)."""
        if not self.result.description.get("covariance_band"):
            return None
        return _covariance_band(self.result.signals)

    @property
    def changes(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Where the plant changes: (times of the changes [s], theta0 after each)."""
        model = self.result.model
        if model.changes is None:
            return None
        return model.changes["start"] * model.sample_time, model.changes["theta_true"]

    @property
    def theta_true_tasks(self) -> np.ndarray | None:
        """(n_tasks, n_a) theta0 of the plant in force at each task's end, where the plant
        changes during the run (``/tasks/theta_true``); None otherwise."""
        return self.result.tasks.theta_true

    @property
    def reference(self) -> tuple[np.ndarray | None, str]:
        """The bias reference per task (n_tasks, n_a) and the name of its column (the run's
        own, :attr:`ffopt.Run.reference`)."""
        return self.result.reference, self.result.reference_column


class SweepData(_View):
    """A sweep as drawn: where each point goes, its labels, the stored theory curve."""

    @property
    def reference_label(self) -> str:
        return "θ0 (true)" if self.result.reference_name == "theta0" else "noise-free estimate"

    @property
    def theory_curve(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(M,), (M, n_tasks, n_a): the theory's mean on a dense grid, as the sweep stored it."""
        grid, curve = self.result.theory_curve_variance, self.result.theory_curve
        return None if grid is None or curve is None else (grid, curve)

    @property
    def numeric(self) -> bool:
        """The swept values are numbers (else words, drawn as categories)."""
        return self.values.dtype.kind == "f"

    @property
    def x(self) -> np.ndarray:
        """Where each point is drawn: its value, or its index for words."""
        return self.values if self.numeric else np.arange(self.values.size, dtype=float)

    @property
    def x_label(self) -> str:
        return "noise variance σ_v² [m²]" if self.noise_sweep else self.parameter


def _covariance_band(sig) -> np.ndarray | None:
    """theta +- z sqrt(s2 diag P): P scaled by the residual variance of ubar - phi' theta.

    RLS's P is the inverse information without the noise scale; the equation-error variance
    ``s2`` is estimated from the a-priori residuals after the first task (where the estimate
    has settled).  Online mode only.
    """
    if sig.covariance_diagonal is None or sig.phi is None or sig.ubar is None:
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


def from_result(result) -> RunData | SweepData:
    """The report's view of a :class:`ffopt.Run` or :class:`ffopt.Sweep`."""
    return RunData(result) if hasattr(result, "signals") else SweepData(result)
