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
from typing import Any, ClassVar

import numpy as np

from ffopt.errors import InputError
from ffopt.result_tables import relative_bias
from ffopt.schema import GROUPS, MARGINS, SWEEP, SWEEP_ALIASES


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


#: numpy dtype kinds each schema kind (:attr:`ffopt.schema.Dataset.kind`) accepts.
_KINDS = {"integer": "iu", "real": "f", "text": "OSU", "text or number": "OSUfiu"}


#: What a run's ``status`` attribute says (``failed_at`` >= 0 exactly where it diverged).
RUN_STATUSES = ("ok", "diverged")

#: Root attributes that hold text wherever they are stored.
TEXT_ATTRIBUTES = ("kind", "name", "status", "estimator", "config", "estimator_description",
                   "procedure", "method_label", "bias_reference", "parameter", "experiment_key",
                   "sweep_key", "ffopt_version", "label")  # fmt: skip


def check_attributes(groups: dict) -> None:
    """The root attributes that are text are text (an array there would reach the tables and
    findings).  ValueError naming the first that is not."""
    attrs = groups.get("attrs", {})
    for key in TEXT_ATTRIBUTES:
        if key in attrs and not isinstance(attrs[key], str):
            raise ValueError(
                f"attribute {key} holds {type(attrs[key]).__name__} where text belongs"
            )
    if attrs.get("kind") == "run" and "status" in attrs:  # what the findings read it as
        status, failed = attrs["status"], attrs.get("failed_at", -1)
        if status not in RUN_STATUSES:
            raise ValueError(
                f"attribute status is {status!r}, not one of {', '.join(RUN_STATUSES)}"
            )
        if (status == "diverged") != (np.ndim(failed) == 0 and int(failed) >= 0):
            raise ValueError(f"attribute status is {status!r} but failed_at is {failed!r}")


def check_shapes(groups: dict) -> None:
    """The stored datasets against the result schema: each has at most the schema's dimensions
    (a constant leading one may be left out), numbers where numbers belong, and every named
    dimension (time, parameter, task, level, realization, ...) the same size throughout the
    file.  ValueError naming the first dataset that disagrees."""
    sizes: dict[str, tuple[int, str]] = {}
    for group, declared in GROUPS.items():
        content = groups
        for part in group.split("/"):
            content = content.get(part) if isinstance(content, dict) else None
        if not isinstance(content, dict):
            continue
        for d in declared:
            if d.name not in content:
                continue
            value = np.asarray(content[d.name])
            allowed = _KINDS[d.kind]
            if value.dtype.kind not in allowed:
                what = "text" if value.dtype.kind in "OSU" else f"{value.dtype} values"
                belong = {"integer": "whole numbers", "real": "real numbers"}.get(d.kind, d.kind)
                raise ValueError(f"{d.path} holds {what} where {belong} belong")
            # a constant leading dimension (of a sweep's levels) may be left out, nothing else
            fewest = len(d.dims) - (d.dims[:1] == ("level",) and len(d.dims) > 1)
            if not fewest <= value.ndim <= len(d.dims):
                raise ValueError(f"{d.path} has {value.ndim} dimensions, the schema "
                                 f"{len(d.dims)} ({', '.join(d.dims) or 'a scalar'})")  # fmt: skip
            for dim, size in zip(d.dims[len(d.dims) - value.ndim :], value.shape, strict=True):
                if dim == "coefficient":
                    continue
                seen = sizes.setdefault(dim, (size, d.path))
                if seen[0] != size:
                    raise ValueError(f"{d.path} has {size} along {dim}, {seen[1]} "
                                     f"{seen[0]}")  # fmt: skip


def _dataset(record, declared, name: str):
    """``record.arrays[name]``; None for a declared dataset the file does not hold; else
    AttributeError (``__getattr__`` of the records that expose their datasets)."""
    arrays = record.__dict__.get("arrays")
    if arrays is not None and name in arrays:
        return arrays[name]
    if any(d.name == name for d in declared):
        return None
    raise AttributeError(f"{type(record).__name__!r} object has no attribute {name!r}")


def _schema_doc(group: str) -> str:
    """The datasets of ``group`` as a numpydoc attribute list, from the result schema."""
    rows = []
    for d in GROUPS[group]:
        unit = f" [{d.unit}]" if d.unit and d.unit != "theta" else ""
        shape = ", ".join(d.dims)
        rows.append(
            f"{d.name} : ({shape}){unit}\n    {d.meaning}"
            + ("" if d.required else " (None where not stored)")
        )
    return "\n".join(rows)


@dataclass(frozen=True, eq=False)
class _Datasets(_Record):
    """The datasets of one group of a result file (:mod:`ffopt.schema`), each an attribute
    under its HDF5 name; an optional one that is not stored reads as None."""

    arrays: dict[str, np.ndarray]

    group: ClassVar[str] = ""

    @classmethod
    def from_group(cls, content: dict):
        """Read the group's datasets (KeyError naming a missing required one)."""
        arrays = {}
        for d in GROUPS[cls.group]:
            if d.name in content:
                arrays[d.name] = np.asarray(content[d.name])
            elif d.required:
                raise KeyError(d.path)
        return cls(arrays)

    def __getattr__(self, name: str):
        return _dataset(self, GROUPS[type(self).group], name)

    def __dir__(self) -> list[str]:
        return sorted({*super().__dir__(), *(d.name for d in GROUPS[type(self).group])})

    def __repr__(self) -> str:
        return f"{type(self).__name__}({', '.join(self.arrays)})"


@dataclass(frozen=True, eq=False)
class Signals(_Datasets):
    """Every per-sample signal of a run (``/signals``), names as in docs/theory.md."""

    group: ClassVar[str] = "signals"


@dataclass(frozen=True, eq=False)
class Tasks(_Datasets):
    """Per-task results (``/tasks``), arrays over tasks."""

    group: ClassVar[str] = "tasks"

    @property
    def count(self) -> int:
        return int(self.arrays["theta"].shape[0])


Signals.__doc__ += "\n\nAttributes\n----------\n" + _schema_doc("signals")
Tasks.__doc__ += "\n\nAttributes\n----------\n" + _schema_doc("tasks")

#: What each part of the experiment says of itself (attributes of ``/model``).
MODEL_DESCRIPTIONS = ("plant_description", "feedback_description", "reference_description")


@dataclass(frozen=True, eq=False)
class Model(_Datasets):
    """The loop actually simulated (``/model``): discrete coefficients in the backward shift
    operator (``c[i]`` multiplies ``x(k - i)``), the feedforward basis and the loop analysis.

    ``margins`` crossover [Hz], phase margin [deg], gain margin (``gain_margin``, a factor,
    and ``gain_margin_db`` in dB, as the CLI prints it), phase crossover [Hz] and the largest
    closed-loop pole magnitude (None in open loop); ``changes`` the plants after each
    change (datasets of ``/model/changes``), None for a fixed plant; ``descriptions`` what the
    plant, the feedback and the reference say of themselves (one line each).
    """

    sample_time: float = 0.0
    basis_names: tuple[str, ...] = ()
    open_loop: bool = False
    margins: dict[str, float] | None = None
    changes: dict[str, np.ndarray] | None = None
    descriptions: dict[str, str] = field(default_factory=dict)

    group: ClassVar[str] = "model"

    @classmethod
    def from_group(cls, content: dict, descriptions: dict | None = None) -> Model:
        attrs = content["attrs"]
        margins = {m: float(attrs[m]) for m in MARGINS if m in attrs}
        if "gain_margin" in margins:  # the factor, and in dB (the CLI's and report's unit)
            gm = margins["gain_margin"]
            margins["gain_margin_db"] = float(20.0 * np.log10(gm)) if gm > 0 else -np.inf
        changes = content.get("changes")
        described = {k: str(attrs[k]) for k in MODEL_DESCRIPTIONS if k in attrs}
        return cls(
            arrays=super().from_group(content).arrays,
            sample_time=float(attrs["sample_time"]),
            basis_names=tuple(str(n) for n in attrs.get("basis_names", [])),
            open_loop=bool(attrs["open_loop"]),
            margins=margins or None,
            changes=None if changes is None else {k: np.asarray(v) for k, v in changes.items()
                                                  if k != "attrs"},
            descriptions=described or dict(descriptions or {}),
        )  # fmt: skip


Model.__doc__ += "\n\nAttributes\n----------\n" + _schema_doc("model")

#: What the estimator says of itself (root attributes of every result file).
ESTIMATOR_DESCRIPTION = ("estimator_description", "procedure", "method_label", "estimates",
                         "recursive", "covariance_band")  # fmt: skip


def _description(attrs: dict, config_yaml: str) -> tuple[dict, dict]:
    """The estimator's and the model's descriptions as stored; for files written before they
    were, from the stored config (the core objects describe themselves; nothing is run)."""
    stored = {k: attrs[k] for k in ESTIMATOR_DESCRIPTION if k in attrs}
    if len(stored) == len(ESTIMATOR_DESCRIPTION):
        estimator = {k: (bool(v) if isinstance(v, np.bool_ | bool) else str(v))
                     for k, v in stored.items()}  # fmt: skip
        return estimator, {}
    from ffopt.config import build_experiment, config_from_text

    try:
        described = build_experiment(config_from_text(config_yaml, "config")).describe()
    except InputError as exc:  # a file's own config: damaged, not the user's input
        raise ValueError(f"its stored config is not valid: {exc.lines[0]}") from None
    return ({k: described[k] for k in ESTIMATOR_DESCRIPTION},
            {k: described[k] for k in MODEL_DESCRIPTIONS})  # fmt: skip


class _Described:
    """What runs and sweeps say of their estimator (stored in the file at write time)."""

    description: dict

    @property
    def procedure(self) -> str:
        """``none``, ``batch`` or ``online``: the estimator's mode (for text only)."""
        return str(self.description["procedure"])

    @property
    def method_label(self) -> str:
        """``LS``, ``IV (reference)``, ``IV (delayed, d = 3)``, ``none``."""
        return str(self.description["method_label"])

    @property
    def estimates(self) -> bool:
        """Whether theta is estimated (else it stays at theta_init)."""
        return bool(self.description["estimates"])

    @property
    def recursive(self) -> bool:
        """Whether theta changes within a task (online estimation)."""
        return bool(self.description["recursive"])

    @property
    def how(self) -> str:
        """``online LS``, ``batch IV (reference)``, or ``no estimation``: titles and findings."""
        return f"{self.procedure} {self.method_label}" if self.estimates else "no estimation"


@dataclass(frozen=True, eq=False)
class Run(_Described, _Record):
    """One simulated closed-loop experiment: what ``ffopt run`` writes, in memory.

    Build one with :func:`ffopt.simulate` or :func:`ffopt.read`.  ``config`` is the resolved
    config as plain data (``config_yaml`` as stored; both reproduce the run), ``status`` is
    ``"ok"`` or ``"diverged"`` (then ``failed_at`` is the first non-finite sample), ``path``
    the file it was read from or saved to (None if not saved); ``description`` what the
    estimator says of itself (``estimator_description``, ``procedure``, ``method_label``, the
    flags ``estimates``, ``recursive``, ``covariance_band``), as stored.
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
    #: how the noise's normals were made from its PCG64 words (``ffopt._version.NORMALS``;
    #: empty for files written before ffopt 0.2, which made them by ``ziggurat-256-1x64``)
    normals: str = ""
    description: dict = field(default_factory=dict, repr=False)
    #: what the run is called in reports and findings (``label=``; the config's name if none)
    label: str = ""
    #: the file's content, for :meth:`save`; not compared
    groups: dict = field(default=None, repr=False, compare=False)
    #: the prepared loop, for runs simulated in this process (None when read from a file)
    loop: Any = field(default=None, repr=False, compare=False)

    @classmethod
    def from_groups(cls, groups: dict, path: Path | None = None, loop: Any = None) -> Run:
        """A run from the content of a run file (:func:`ffopt.store.read_groups`)."""
        from ffopt.config import parse_resolved

        attrs = groups["attrs"]
        failed = int(attrs["failed_at"])
        signals = Signals.from_group(groups["signals"])
        if failed >= signals.t.size:  # the first non-finite sample is one of the run's
            raise ValueError(f"attribute failed_at is {failed}, beyond the run's "
                             f"{signals.t.size} samples")  # fmt: skip
        estimator, model = _description(attrs, str(attrs["config"]))
        return cls(
            name=str(attrs["name"]),
            estimator=str(attrs["estimator"]),
            status=str(attrs["status"]),
            failed_at=None if failed < 0 else failed,
            config=parse_resolved(str(attrs["config"])),
            config_yaml=str(attrs["config"]),
            signals=signals,
            tasks=Tasks.from_group(groups["tasks"]),
            model=Model.from_group(groups["model"], model),
            path=None if path is None else Path(path),
            ffopt_version=str(attrs.get("ffopt_version", "")),
            normals=str(attrs.get("normals", "")),
            label=str(attrs.get("label") or attrs["name"]),
            description=estimator,
            groups=groups,
            loop=loop,
        )

    def _repr_html_(self) -> str:
        """A notebook's view: the per-task table, as ``ffopt run`` prints it."""
        from ffopt.result_tables import html_table, task_table

        t = self.tasks
        return html_table(task_table(f"{self.name}: {self.how}", t.theta, self.reference,
                                     t.rms_error, t.max_error, t.flags, self.reference_column,
                                     getattr(t, "condition", None),
                                     self.model.basis_names))  # fmt: skip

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
        0 if it always was, NaN if it is not at the end (a warning then says how far it is, or
        that theta is not finite).  None without a reference."""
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
        reasons = []
        for p in np.flatnonzero(np.isnan(out)):
            name = self.model.basis_names[p] if p < len(self.model.basis_names) else str(p)
            last = float(theta[-1, p])
            if not np.isfinite(last):
                reasons.append(f"{name}: theta is not finite at the end (status {self.status})")
            else:
                off = abs(last - final[p]) / scale[p]
                kind = "relative" if final[p] != 0.0 else "absolute"
                reasons.append(f"{name}: at the end it is {off:.3g} ({kind}) from the reference "
                               f"{final[p]:.8g}, outside the tolerance {tolerance:g}")  # fmt: skip
        if reasons:
            import warnings

            warnings.warn("convergence_time is NaN: " + "; ".join(reasons), stacklevel=2)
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


def _experiment_key(config: dict, parameter: str, values: np.ndarray) -> str:
    """For files written before the key was stored: the config without its name and with the
    estimator reduced to its mode, and what was swept (sweeps of one experiment by different
    methods compare)."""
    reduced = dict(config, name=None, estimator={"mode": config["estimator"].get("mode")},
                   swept=(parameter, [str(v) for v in values]))  # fmt: skip
    return repr(sorted(reduced.items()))


def _with_path(result, path: Path):
    import dataclasses

    return dataclasses.replace(result, path=path)


def _sweep_arrays(s: dict) -> dict[str, np.ndarray]:
    """Every ``/sweep`` dataset of the schema that is stored (KeyError naming a missing
    required one).  Files written before a dataset existed read as they were: ``values`` the
    variances, ``parameter`` noise.variance, ``theory_std`` NaN, ``reference`` theta0 where
    stored, else the noise-free estimates."""
    s = dict(s)
    s.setdefault("values", s.get("noise_variance"))
    s.setdefault("parameter", "noise.variance")
    if "theory_std" not in s and "theory" in s:
        s["theory_std"] = np.full(np.shape(s["theory"]), np.nan)
    if "reference" not in s and "theta_mean" in s:
        shape = np.shape(s["theta_mean"])
        if "theta_true" in s and np.all(np.isfinite(s["theta_true"])):
            s["reference"] = np.broadcast_to(s["theta_true"], shape).copy()
        else:
            s["reference"] = np.broadcast_to(s.get("theta_noise_free", np.nan), shape).copy()
    arrays = {}
    for d in SWEEP:
        if d.name in s:
            arrays[d.name] = np.asarray(s[d.name])
        elif d.required:
            raise KeyError(d.path)
    return arrays


@dataclass(frozen=True, eq=False)
class Sweep(_Described, _Record):
    """A Monte Carlo sweep: what ``ffopt sweep noise`` / ``sweep param`` write, in memory.

    L points (noise levels, or the values of ``parameter``), R realizations each.  Every
    ``/sweep`` dataset of the result schema is an attribute under its HDF5 name (below; the
    statistics also under short names: ``mean`` is ``theta_mean``, ``std``, ``standard_error``,
    ``mean_interval``, ``interval``), ``arrays`` holds them all.  ``values`` the swept values
    (floats, or text); ``reference_name`` what biases are measured against (``theta0`` or
    ``noise-free``); ``notes`` what the sweep noted (no prediction at some point, a damaged
    shard recomputed); ``experiment_key`` equal for sweeps of one experiment by different
    methods; ``description`` what the estimator says of itself.
    """

    name: str
    estimator: str
    config: dict
    config_yaml: str
    parameter: str
    values: np.ndarray
    log_values: bool
    realizations: int
    root_seed: int
    n_samples: int  # samples of each realization (the longest, in sweep param); 0 if unknown
    reference_name: str
    arrays: dict[str, np.ndarray]
    model: Model
    notes: tuple[str, ...] = ()
    experiment_key: str = ""
    path: Path | None = None
    ffopt_version: str = ""
    #: how the noise's normals were made from its PCG64 words (``ffopt._version.NORMALS``;
    #: empty for files written before ffopt 0.2, which made them by ``ziggurat-256-1x64``)
    normals: str = ""
    description: dict = field(default_factory=dict, repr=False)
    groups: dict = field(default=None, repr=False, compare=False)
    #: what the sweep is called in reports and findings (``label=``; the config's name if none)
    label: str = ""

    def __getattr__(self, name: str):
        return _dataset(self, SWEEP, SWEEP_ALIASES.get(name, name))

    def __dir__(self) -> list[str]:
        return sorted({*super().__dir__(), *(d.name for d in SWEEP), *SWEEP_ALIASES})

    @classmethod
    def from_groups(cls, groups: dict, path: Path | None = None) -> Sweep:
        """A sweep from the content of a sweep file (:func:`ffopt.store.read_groups`)."""
        from ffopt.config import parse_resolved

        attrs = groups["attrs"]
        arrays = _sweep_arrays(groups["sweep"])
        parameter = str(arrays["parameter"])
        values = arrays["values"]
        if values.dtype.kind in "OSU":
            values = np.array([str(v) for v in values], dtype=object)
        else:
            values = values.astype(float)
        config_yaml = str(attrs["config"])
        estimator, model = _description(attrs, config_yaml)
        config = parse_resolved(config_yaml)
        return cls(
            name=str(attrs["name"]),
            estimator=str(attrs["estimator"]),
            config=config,
            config_yaml=config_yaml,
            parameter=parameter,
            values=values,
            log_values=bool(attrs.get("log_values", parameter == "noise.variance")),
            realizations=int(attrs["realizations"]),
            root_seed=int(attrs["root_seed"]),
            n_samples=int(attrs.get("n_samples", 0)),  # files before it was stored: 0
            reference_name=str(attrs.get("bias_reference", "theta0")),
            arrays=arrays,
            model=Model.from_group(groups["model"], model),
            notes=tuple(line for line in str(attrs.get("notes", "")).split("\n") if line),
            experiment_key=str(attrs.get("experiment_key", ""))
            or _experiment_key(config, parameter, values),
            path=None if path is None else Path(path),
            ffopt_version=str(attrs.get("ffopt_version", "")),
            normals=str(attrs.get("normals", "")),
            label=str(attrs.get("label") or attrs["name"]),
            description=estimator,
            groups=groups,
        )

    def _repr_html_(self) -> str:
        """A notebook's view: the summary table, as ``ffopt sweep`` prints it."""
        from ffopt.result_tables import html_table, sweep_summary

        return html_table(sweep_summary(self))

    def __repr__(self) -> str:  # a notebook shows this, not every array
        n_points, n_real, n_tasks, _ = self.theta.shape
        return (f"Sweep(name={self.name!r}, estimator={self.estimator!r}, "
                f"parameter={self.parameter!r}, points={n_points}, realizations={n_real}, "
                f"tasks={n_tasks}, parameters={self.model.basis_names}, "
                f"path={self.path})")  # fmt: skip

    @property
    def labels(self) -> list[str]:
        """The swept values as text: numbers to 6 significant digits, words as they are."""
        if self.values.dtype.kind == "f":
            return [f"{v:.6g}" for v in self.values]
        return [str(v) for v in self.values]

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
