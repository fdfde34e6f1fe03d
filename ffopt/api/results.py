"""Results of the public API: a :class:`Run` and a :class:`Sweep`, small frozen objects with
named fields, built from the content of a result file (the nested groups of
:func:`ffopt.store.run_groups` / :func:`ffopt.store.sweep_groups`, or of
:func:`ffopt.store.read_groups` for a file on disk), so that an object in memory and the same
object read back from its file are equal field by field.

Array convention (as everywhere in ffopt): signals are indexed by sample ``k = 0 .. N-1`` with
``t = k Ts``; per-parameter arrays have the parameter last (``(N, n_a)``, ``(n_tasks, n_a)``);
sweep arrays are ``(L points, R realizations, n_tasks, n_a)``; tasks are numbered from 1 in
tables and coordinates, indexed from 0 in arrays.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from ffopt.feedforward.basis import PARAMETER_UNITS
from ffopt.result_tables import relative_bias

#: Units of the stored signals (the paper's: position in m, force in N, time in s).
SIGNAL_UNITS = {"t": "s", "r": "m", "r_shaped": "m", "u": "N", "u_ff": "N", "u_fb": "N",
                "y0": "m", "y_m": "m", "v": "m", "error": "m"}  # fmt: skip


def parameter_unit(name: str) -> str:
    """The unit of the parameter of a named derivative basis, e.g. ``kg`` for acceleration
    (:data:`ffopt.feedforward.basis.PARAMETER_UNITS`); empty for an explicit polynomial."""
    return PARAMETER_UNITS.get(name, "")


def equal(a: Any, b: Any) -> bool:
    """Equality of results: arrays element by element (NaN equal to NaN, same shape and
    kind), mappings and records field by field."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        if a.shape != b.shape or (a.dtype.kind in "OUS") != (b.dtype.kind in "OUS"):
            return False
        if a.dtype.kind in "fc":
            return bool(np.array_equal(a, b, equal_nan=True))
        return bool(np.array_equal(a, b))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(equal(a[k], b[k]) for k in a)
    if isinstance(a, _Record) and type(a) is type(b):
        return all(equal(getattr(a, f.name), getattr(b, f.name))
                   for f in fields(a) if f.compare)  # fmt: skip
    return a == b


class _Record:
    """Records compare with :func:`equal` (a dataclass's ``==`` cannot compare arrays)."""

    def __eq__(self, other: object) -> bool:
        return type(self) is type(other) and equal(self, other)

    __hash__ = None  # holds arrays: not hashable


def _optional(group: dict, name: str) -> np.ndarray | None:
    value = group.get(name)
    return None if value is None else np.asarray(value)


@dataclass(frozen=True, eq=False)
class Signals(_Record):
    """Every per-sample signal of a run (``/signals``), names as in docs/theory.md.

    ``t`` [s]; ``r`` reference and ``r_shaped`` its shaped version ``C_r r`` [m]; ``u`` = ``u_ff``
    + ``u_fb`` [N]; ``y0`` the noise-free output, ``y_m = y0 + v`` the measured one, ``v`` the
    noise [m]; ``error = r_shaped - y0`` (paper eq. 3) [m]; ``theta`` (N, n_a) the parameter in
    use at each sample; ``task`` (N,) the 0-based task of each sample.  The estimator traces
    ``phi`` (eq. 27), ``ubar`` (eq. 13), ``covariance_diagonal`` (diag P of recursive
    estimators) and ``instrument`` (z of IV estimators) are None where not recorded.
    """

    t: np.ndarray
    r: np.ndarray
    r_shaped: np.ndarray
    u: np.ndarray
    u_ff: np.ndarray
    u_fb: np.ndarray
    y0: np.ndarray
    y_m: np.ndarray
    v: np.ndarray
    error: np.ndarray
    theta: np.ndarray
    task: np.ndarray
    phi: np.ndarray | None = None
    ubar: np.ndarray | None = None
    covariance_diagonal: np.ndarray | None = None
    instrument: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class Tasks(_Record):
    """Per-task results (``/tasks``), arrays over tasks.

    ``start`` first sample of each task; ``theta`` (n_tasks, n_a): online, theta at the task's
    last sample; batch, the estimate from that task's data (used during the next task);
    ``rms_error``, ``max_error`` of ``error`` over the task [m]; ``flags`` bit 1 a singular
    batch update (previous estimate kept), bit 2 the online initial window still open;
    ``theta_noise_free`` the same experiment's estimates without noise (where no theta0
    exists); ``theta_true`` theta0 of the plant in force at each task's end (plants that
    change during the run).
    """

    start: np.ndarray
    theta: np.ndarray
    rms_error: np.ndarray
    max_error: np.ndarray
    flags: np.ndarray
    theta_noise_free: np.ndarray | None = None
    theta_true: np.ndarray | None = None

    @property
    def count(self) -> int:
        return int(self.theta.shape[0])


@dataclass(frozen=True, eq=False)
class Model(_Record):
    """The loop actually simulated (``/model``): discrete coefficients in the backward shift
    operator (``c[i]`` multiplies ``x(k - i)``), the feedforward basis and the loop analysis.

    ``theta_true`` is theta0 (Corollary 1), only where the basis spans the plant;
    ``theta_projection`` the least-squares fit of the plant denominator by the basis;
    ``margins`` crossover [Hz], phase margin [deg], gain margin, phase crossover [Hz] and the
    largest closed-loop pole magnitude (None in open loop); ``changes`` the plants after each
    change (datasets of ``/model/changes``), None for a fixed plant.
    """

    sample_time: float
    basis_names: tuple[str, ...]
    plant_num: np.ndarray
    plant_den: np.ndarray
    feedback_num: np.ndarray
    feedback_den: np.ndarray
    shaper: np.ndarray
    basis: np.ndarray
    open_loop: bool
    theta_true: np.ndarray | None = None
    theta_projection: np.ndarray | None = None
    margins: dict[str, float] | None = None
    changes: dict[str, np.ndarray] | None = None

    @classmethod
    def from_group(cls, group: dict) -> Model:
        from ffopt.store import MARGINS

        attrs = group["attrs"]
        margins = {m: float(attrs[m]) for m in MARGINS if m in attrs}
        changes = group.get("changes")
        return cls(
            sample_time=float(attrs["sample_time"]),
            basis_names=tuple(str(n) for n in attrs.get("basis_names", [])),
            **{n: np.asarray(group[n]) for n in ("plant_num", "plant_den", "feedback_num",
                                                  "feedback_den", "shaper", "basis")},
            open_loop=bool(attrs["open_loop"]),
            theta_true=_optional(group, "theta_true"),
            theta_projection=_optional(group, "theta_projection"),
            margins=margins or None,
            changes=None if changes is None else {k: np.asarray(v) for k, v in changes.items()
                                                  if k != "attrs"},
        )  # fmt: skip


@dataclass(frozen=True, eq=False)
class Run(_Record):
    """One simulated closed-loop experiment: what ``ffopt run`` writes, in memory.

    Build one with :func:`ffopt.simulate` or :func:`ffopt.read`.  ``config`` is the resolved
    config as plain data (``config_yaml`` as stored; both reproduce the run), ``status`` is
    ``"ok"`` or ``"diverged"`` (then ``failed_at`` is the first non-finite sample), ``path``
    the file it was read from or saved to (None if not saved).
    """

    name: str
    estimator: str
    status: str
    failed_at: int | None
    config: dict
    config_yaml: str
    signals: Signals
    tasks: Tasks
    model: Model
    path: Path | None = None
    ffopt_version: str = ""
    #: the file's content, for :meth:`save`; not compared
    groups: dict = field(default=None, repr=False, compare=False)
    #: the prepared loop, for runs simulated in this process (None when read from a file)
    loop: Any = field(default=None, repr=False, compare=False)

    @classmethod
    def from_groups(cls, groups: dict, path: Path | None = None, loop: Any = None) -> Run:
        """A run from the content of a run file (:func:`ffopt.store.read_groups`)."""
        from ffopt.config import parse_resolved

        attrs, tasks = groups["attrs"], groups["tasks"]
        failed = int(attrs["failed_at"])
        per_task = {n: np.asarray(tasks[n]) for n in ("start", "theta", "rms_error",
                                                      "max_error", "flags")}  # fmt: skip
        return cls(
            name=str(attrs["name"]),
            estimator=str(attrs["estimator"]),
            status=str(attrs["status"]),
            failed_at=None if failed < 0 else failed,
            config=parse_resolved(str(attrs["config"])),
            config_yaml=str(attrs["config"]),
            signals=_signals(groups["signals"]),
            tasks=Tasks(
                **per_task,
                theta_noise_free=_optional(tasks, "theta_noise_free"),
                theta_true=_optional(tasks, "theta_true"),
            ),
            model=Model.from_group(groups["model"]),
            path=None if path is None else Path(path),
            ffopt_version=str(attrs.get("ffopt_version", "")),
            groups=groups,
            loop=loop,
        )

    def __repr__(self) -> str:  # a notebook shows this, not every array
        return (f"Run(name={self.name!r}, estimator={self.estimator!r}, status={self.status!r}, "
                f"tasks={self.tasks.count}, samples={self.signals.t.size}, "
                f"parameters={self.model.basis_names}, path={self.path})")  # fmt: skip

    # ------------------------------------------------------------ derived results
    @property
    def noise_variance(self) -> float:
        return float(self.config["noise"]["variance"])

    @property
    def reference(self) -> np.ndarray | None:
        """(n_tasks, n_a) what biases are measured against: theta0 of the plant in force at
        each task's end, else (the basis does not span the plant) the noise-free estimates."""
        if self.tasks.theta_true is not None:
            return self.tasks.theta_true
        if self.model.theta_true is not None:
            return np.broadcast_to(self.model.theta_true, self.tasks.theta.shape)
        return self.tasks.theta_noise_free

    @property
    def reference_name(self) -> str:
        """``theta0`` or ``noise-free`` (the name of :attr:`reference`)."""
        if self.tasks.theta_true is None and self.model.theta_true is None:
            return "noise-free" if self.tasks.theta_noise_free is not None else "none"
        return "theta0"

    @property
    def reference_column(self) -> str:
        """The heading of :attr:`reference` in the per-task tables: ``theta0`` or
        ``theta (noise-free)``."""
        return "theta (noise-free)" if self.reference_name == "noise-free" else "theta0"

    @property
    def relative_bias(self) -> np.ndarray | None:
        """(n_tasks, n_a) ``theta / reference - 1`` per task, NaN where the reference is 0."""
        ref = self.reference
        return None if ref is None else relative_bias(self.tasks.theta, ref)

    def convergence_time(self, tolerance: float = 0.01) -> np.ndarray | None:
        """(n_a,) the time [s] from which the parameter in use stays within ``tolerance``
        (relative; absolute for a parameter whose reference is exactly 0) of the final
        reference (the last task's theta0, or noise-free estimate) until the end of the run;
        0 if it always was, NaN if it is not at the end.  None without a reference."""
        ref = self.reference
        if ref is None:
            return None
        final = ref[-1]
        theta = self.signals.theta
        scale = np.where(final != 0.0, np.abs(final), 1.0)
        outside = ~(np.abs(theta - final) <= tolerance * scale)  # NaN counts as outside
        out = np.empty(final.shape)
        for p in range(final.size):
            bad = np.flatnonzero(outside[:, p])
            if bad.size == 0:
                out[p] = 0.0
            elif bad[-1] == theta.shape[0] - 1:
                out[p] = np.nan
            else:
                out[p] = self.signals.t[bad[-1] + 1]
        return out

    # ------------------------------------------------------------ output
    def save(self, path: str | Path, force: bool = False) -> Run:
        """Write this run's file (atomically; an existing file only with ``force``); returns
        the run with its ``path``."""
        from ffopt.store import write_groups

        write_groups(Path(path), self.groups, force)
        return _with_path(self, Path(path))

    def to_xarray(self):
        """An :class:`xarray.Dataset`: per-sample signals over ``time`` (coordinate t [s],
        with ``sample`` its index), per-parameter ones over (``time``, ``parameter``), per-task
        results over ``task`` (1-based), theta0 over ``parameter``, the plant changes over
        ``change``; units in each variable's ``attrs``.  Needs the
        ``analysis`` extra (``pip install ffopt[analysis]``)."""
        from ffopt.api.labelled import run_dataset

        return run_dataset(self)

    def to_dataframe(self):
        """The per-task table as a :class:`pandas.DataFrame` (index ``task``, 1-based; one
        column per parameter for theta, reference and relative bias; RMS and max error)."""
        from ffopt.api.labelled import run_frame

        return run_frame(self)


def _signals(group: dict) -> Signals:
    """Required signals read (KeyError naming a missing one), traces where stored."""
    import dataclasses

    values = {}
    for f in dataclasses.fields(Signals):
        if f.default is dataclasses.MISSING or f.name in group:
            values[f.name] = np.asarray(group[f.name])
    return Signals(**values)


def _with_path(result, path: Path):
    import dataclasses

    return dataclasses.replace(result, path=path)


#: The Monte Carlo statistics stored per sweep (``/sweep`` dataset names).
SWEEP_ARRAYS = ("noise_variance", "theta", "rms_error", "failed_at", "theory", "theory_std",
                "reference", "theta_mean", "theta_std", "theta_standard_error",
                "theta_mean_interval", "theta_interval", "relative_bias",
                "theory_relative_bias", "bias", "theory_bias", "rms_error_mean",
                "count")  # fmt: skip


def _sweep_reference(s: dict) -> np.ndarray:
    """(L, n_tasks, n_a) what the sweep measured biases against (``/sweep/reference``); in
    files written before it was stored, theta0 where stored, else the noise-free estimates."""
    if "reference" in s:
        return np.asarray(s["reference"])
    shape = np.shape(s["theta_mean"])
    if "theta_true" in s and np.all(np.isfinite(s["theta_true"])):
        return np.broadcast_to(s["theta_true"], shape).copy()
    return np.broadcast_to(s.get("theta_noise_free", np.nan), shape).copy()


@dataclass(frozen=True, eq=False)
class Sweep(_Record):
    """A Monte Carlo sweep: what ``ffopt sweep noise`` / ``sweep param`` write, in memory.

    L points (noise levels, or the values of ``parameter``), R realizations each.  Arrays:
    ``theta`` (L, R, n_tasks, n_a) every estimate; ``rms_error`` (L, R, n_tasks);
    ``failed_at`` (L, R), -1 where the realization stayed finite; ``mean``, ``std``,
    ``standard_error`` (L, n_tasks, n_a) over the finite realizations, ``mean_interval`` the
    99.7 % interval of the mean and ``interval`` the central 99.7 % of the estimates
    (L, n_tasks, n_a, 2); ``theory`` and ``theory_std`` the bias theory's mean and standard
    deviation (NaN where no prediction applies); ``reference`` theta0 or the noise-free
    estimate (``reference_name``); ``relative_bias`` = mean / reference - 1 and
    ``theory_relative_bias`` likewise; ``rms_error_mean`` (L, n_tasks); ``count`` (L,) the
    finite realizations.  ``values`` the swept values (floats, or text), ``noise_variance``
    (L,) the variance at each point; ``notes`` what the sweep noted (no prediction at some
    point, a damaged shard recomputed).
    """

    name: str
    estimator: str
    config: dict
    config_yaml: str
    parameter: str
    values: np.ndarray
    log_values: bool
    noise_variance: np.ndarray
    realizations: int
    root_seed: int
    n_samples: int  # samples of each realization (the longest, in sweep param); 0 if unknown
    theta: np.ndarray
    rms_error: np.ndarray
    failed_at: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    standard_error: np.ndarray
    mean_interval: np.ndarray
    interval: np.ndarray
    theory: np.ndarray
    theory_std: np.ndarray
    reference: np.ndarray
    reference_name: str
    relative_bias: np.ndarray
    theory_relative_bias: np.ndarray
    rms_error_mean: np.ndarray
    count: np.ndarray
    theta_noise_free: np.ndarray | None
    theta_true: np.ndarray | None
    model: Model
    notes: tuple[str, ...] = ()
    path: Path | None = None
    ffopt_version: str = ""
    groups: dict = field(default=None, repr=False, compare=False)

    @classmethod
    def from_groups(cls, groups: dict, path: Path | None = None) -> Sweep:
        """A sweep from the content of a sweep file (:func:`ffopt.store.read_groups`)."""
        from ffopt.config import parse_resolved

        attrs, s = groups["attrs"], groups["sweep"]
        parameter = str(s.get("parameter", "noise.variance"))  # files before sweep param
        values = np.asarray(s["values"]) if "values" in s else np.asarray(s["noise_variance"])
        if values.dtype.kind in "OSU":
            values = np.array([str(v) for v in values], dtype=object)
        else:
            values = values.astype(float)
        return cls(
            name=str(attrs["name"]),
            estimator=str(attrs["estimator"]),
            config=parse_resolved(str(attrs["config"])),
            config_yaml=str(attrs["config"]),
            parameter=parameter,
            values=values,
            log_values=bool(attrs.get("log_values", parameter == "noise.variance")),
            noise_variance=np.asarray(s["noise_variance"], dtype=float),
            realizations=int(attrs["realizations"]),
            root_seed=int(attrs["root_seed"]),
            n_samples=int(attrs.get("n_samples", 0)),  # files before it was stored: 0
            theta=np.asarray(s["theta"]),
            rms_error=np.asarray(s["rms_error"]),
            failed_at=np.asarray(s["failed_at"]),
            mean=np.asarray(s["theta_mean"]),
            std=np.asarray(s["theta_std"]),
            standard_error=np.asarray(s["theta_standard_error"]),
            mean_interval=np.asarray(s["theta_mean_interval"]),
            interval=np.asarray(s["theta_interval"]),
            theory=np.asarray(s["theory"]),
            theory_std=np.asarray(s.get("theory_std", np.full(np.shape(s["theory"]), np.nan))),
            reference=_sweep_reference(s),
            reference_name=str(attrs.get("bias_reference", "theta0")),
            relative_bias=np.asarray(s["relative_bias"]),
            theory_relative_bias=np.asarray(s["theory_relative_bias"]),
            rms_error_mean=np.asarray(s["rms_error_mean"]),
            count=np.asarray(s["count"]),
            theta_noise_free=_optional(s, "theta_noise_free"),
            theta_true=_optional(s, "theta_true"),
            model=Model.from_group(groups["model"]),
            notes=tuple(line for line in str(attrs.get("notes", "")).split("\n") if line),
            path=None if path is None else Path(path),
            ffopt_version=str(attrs.get("ffopt_version", "")),
            groups=groups,
        )

    def __repr__(self) -> str:  # a notebook shows this, not every array
        n_points, n_real, n_tasks, _ = self.theta.shape
        return (f"Sweep(name={self.name!r}, estimator={self.estimator!r}, "
                f"parameter={self.parameter!r}, points={n_points}, realizations={n_real}, "
                f"tasks={n_tasks}, parameters={self.model.basis_names}, "
                f"path={self.path})")  # fmt: skip

    @property
    def noise_sweep(self) -> bool:
        """Swept over the noise variance (``sweep noise``)."""
        return self.parameter == "noise.variance"

    @property
    def basis_names(self) -> tuple[str, ...]:
        return self.model.basis_names

    @property
    def diverged(self) -> list[tuple[int, int, int]]:
        """(point index, realization, sample index) of every diverged realization."""
        rows = np.argwhere(self.failed_at >= 0)
        return [(int(i), int(r), int(self.failed_at[i, r])) for i, r in rows]

    @property
    def theory_outside(self) -> np.ndarray:
        """(L, n_tasks, n_a) True where the theory lies outside the 99.7 % interval of the
        Monte Carlo mean (where there is a theory): where the two disagree."""
        lo, hi = self.mean_interval[..., 0], self.mean_interval[..., 1]
        finite = np.isfinite(self.theory)
        return finite & ((self.theory < lo) | (self.theory > hi))

    def save(self, path: str | Path, force: bool = False) -> Sweep:
        """Write this sweep's file (atomically; an existing file only with ``force``)."""
        from ffopt.store import write_groups

        write_groups(Path(path), self.groups, force)
        return _with_path(self, Path(path))

    def to_xarray(self):
        """An :class:`xarray.Dataset` over ``level`` (the swept points: coordinate ``level``
        the swept values, ``noise_variance`` beside it), ``realization``, ``task`` (1-based) and
        ``parameter`` (the basis names), ``bound`` (lower, upper) for intervals.  Needs the
        ``analysis`` extra."""
        from ffopt.api.labelled import sweep_dataset

        return sweep_dataset(self)

    def to_dataframe(self):
        """The per-level table as a :class:`pandas.DataFrame`, one row per (level, task,
        parameter): MC mean, its 99.7 % interval, sd, theory, theory sd, reference and both
        relative biases, RMS error, count."""
        from ffopt.api.labelled import sweep_frame

        return sweep_frame(self)
