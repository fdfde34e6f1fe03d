"""The public Python API: what the command line does, as functions for scripts and notebooks.

The CLI is a thin layer over exactly these functions (``ffopt run`` is :func:`simulate`,
``ffopt sweep noise`` :func:`sweep_noise`, ``ffopt sweep param`` :func:`sweep_param`,
``ffopt report`` :func:`report`), so both give the same numbers and write the same files.

>>> import ffopt
>>> cfg = ffopt.load_config(ffopt.example("paper"), overrides={"tasks": 3})
>>> run = ffopt.simulate(cfg)
>>> run
Run(name='paper', estimator='online recursive least squares (Procedure 2)', status='ok',
    tasks=3, samples=2940, parameters=('acceleration',), path=None)
>>> run.tasks.count, run.model.basis_names
(3, ('acceleration',))
>>> round(float(run.tasks.theta[-1, 0]), 6)   # the paper's m0 = 2 kg, noise-free
2.0
>>> run.signals.theta.shape == (run.signals.t.size, 1)
True

Errors are :class:`ffopt.errors.InputError` (bad input; the CLI's exit status 2) and
:class:`ffopt.errors.RunFailure` (a run that fails, exit status 1); both carry every problem in
``.lines``, each naming the file, line and key.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import tempfile
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from ffopt.api.examples import example, example_text, examples
from ffopt.api.results import Model, Run, Signals, Sweep, Tasks, check_attributes, check_shapes
from ffopt.errors import InputError

__all__ = ["Model", "Run", "Signals", "Sweep", "SweepNote", "Tasks", "example", "example_text",
           "examples", "load_config", "read", "report", "simulate", "sweep_noise",
           "sweep_param"]  # fmt: skip


class SweepNote(UserWarning):
    """Something a sweep's user should know (no prediction at some point, a damaged shard
    recomputed); also stored in the file (``Sweep.notes``)."""


Overrides = Mapping[str, Any] | Sequence[str] | None


def _override_texts(overrides: Overrides) -> list[str]:
    """``{"estimator.forgetting": 0.99}`` or ``["estimator.forgetting=0.99"]`` as ``--set``
    texts.  Values of a mapping are Python values, written as JSON (which is YAML), so a
    string stays a string (``{"name": "yes"}`` is not the YAML boolean); ``--set`` texts are
    YAML as on the command line."""
    if overrides is None:
        return []
    if isinstance(overrides, Mapping):
        if not all(isinstance(key, str) for key in overrides):
            raise InputError("overrides: the keys of a mapping are dotted config keys (text)")
        return [f"{key}={_yaml_text(value)}" for key, value in overrides.items()]
    if isinstance(overrides, str):
        return [overrides]
    if not isinstance(overrides, Sequence) or not all(isinstance(i, str) for i in overrides):
        raise InputError("overrides: expected a mapping of dotted keys to values or a list of "
                         f"'key=value' texts, not {_kind(overrides)}")  # fmt: skip
    return list(overrides)


def _kind(value: Any) -> str:
    """A value as a message names it: its type, and the value when it is short."""
    text = repr(value)
    return f"{type(value).__name__} {text}" if len(text) <= 40 else type(value).__name__


def _path(option: str, value, *, optional: bool = False):
    """A file path (text or ``os.PathLike``) as given (a trailing ``/`` still says "folder"),
    or :class:`InputError` naming ``option``."""
    if value is None and optional:
        return None
    if isinstance(value, str | os.PathLike) and isinstance(os.fspath(value), str):
        if os.fspath(value) in ("", "."):
            raise InputError(f"{option}: an empty path")
        return value
    raise InputError(f"{option}: expected a file path, not {_kind(value)}")


#: The longest label (a legend entry and a heading, not a description).
MAX_LABEL = 100


def _label(value) -> str | None:
    """A result's label: None (the config's name), or one line of text."""
    if value is None:
        return None
    if not isinstance(value, str) or not value.strip() or "\n" in value:
        raise InputError(f"label: expected one line of text, not {_kind(value)}")
    if len(value) > MAX_LABEL:
        raise InputError(f"label: at most {MAX_LABEL} characters, not {len(value)}")
    return value.strip()


def _check_sweep_outputs(out, label, callbacks: dict[str, Callable | None]) -> tuple:
    """``(out, label, *callbacks)`` of a sweep, each checked before any work."""
    for name, value in callbacks.items():
        if value is not None and not callable(value):
            raise InputError(f"{name}: expected a function (or None), not {_kind(value)}")
    return (_path("out", out, optional=True), _label(label) or "", *callbacks.values())


def _yaml_text(value: Any) -> str:
    """A Python value as YAML text that reads back as the same value."""
    if hasattr(value, "tolist"):  # numpy scalars and arrays
        value = value.tolist()
    try:
        return json.dumps(value)
    except (TypeError, ValueError):
        raise InputError(f"override value {value!r}: not a number, text or list") from None


def _loader(config, overrides: Overrides) -> Callable[[list[str]], Any]:
    """A function of extra ``--set`` texts that validates ``config`` with ``overrides`` and
    them: the file read again (messages keep its lines), or the mapping validated."""
    from ffopt.config import Config, config_from_mapping
    from ffopt.config import load_config as load_file

    texts = _override_texts(overrides)
    if isinstance(config, Config):  # what its user wrote: defaults follow the overrides

        def load(extra: list[str]):
            if not texts and not extra:  # validated when it was made, and frozen
                return config
            data = config.model_dump(mode="json", exclude_none=True, exclude_unset=True)
            return config_from_mapping(data, f"<config {config.name}>", [*texts, *extra])

        return load
    if isinstance(config, Mapping):
        return lambda extra: config_from_mapping(dict(config), "<mapping>", [*texts, *extra])
    if isinstance(config, str | os.PathLike) and not isinstance(config, bytes):
        return lambda extra: load_file(Path(config), [*texts, *extra])
    raise InputError(f"config: expected a file path, a mapping or a Config, not "
                     f"{type(config).__name__}")  # fmt: skip


def load_config(config, overrides: Overrides = None, *, check_loop: bool = False):
    """Read and validate a config (``ffopt validate``).

    Parameters
    ----------
    config : str, os.PathLike, Mapping or Config
        A YAML file, the same content as a mapping (e.g. ``run.config`` of an earlier run), or
        a validated config.
    overrides : Mapping or sequence of str, optional
        Dotted keys and values, as ``--set`` on the command line:
        ``{"estimator.forgetting": 0.99, "feedforward.basis": ["acceleration"]}`` (Python
        values) or ``["estimator.forgetting=0.99"]`` (YAML texts).
    check_loop : bool
        Also discretise the loop and check that it is stable with every plant (what a run
        checks before simulating).

    Returns
    -------
    ffopt.config.Config
        The validated config (a pydantic model; ``cfg.model_dump()`` gives plain data).

    Raises
    ------
    ffopt.errors.InputError
        Every problem, one per line in ``.lines``, naming file, line and key.
    ffopt.errors.RunFailure
        With ``check_loop``: the closed loop is unstable.

    Examples
    --------
    >>> import ffopt
    >>> cfg = ffopt.load_config(ffopt.example("paper"), overrides={"noise.variance": 1e-13})
    >>> cfg.name, cfg.noise.variance, cfg.estimator.mode
    ('paper', 1e-13, 'online')
    >>> try:
    ...     ffopt.load_config({"name": "x", "sample_time": -1})
    ... except ffopt.errors.InputError as exc:
    ...     print(exc.lines[0])
    <mapping>: sample_time: Input should be greater than 0
    """
    check_loop = _flag("check_loop", check_loop)
    cfg = _loader(config, overrides)([])
    if check_loop:
        from ffopt.config import build_experiment
        from ffopt.simulation import prepare

        prepare(build_experiment(cfg))  # RunFailure for an unstable loop
    return cfg


def simulate(config, overrides: Overrides = None, *, out: str | os.PathLike | None = None,
             force: bool = False, label: str | None = None) -> Run:  # fmt: skip
    """Simulate the closed loop of a config (paper Figs. 1-2): what ``ffopt run`` does.

    Parameters
    ----------
    config : str, os.PathLike, Mapping or Config
        As for :func:`load_config`.
    overrides : Mapping or sequence of str, optional
        As for :func:`load_config`.
    out : str or os.PathLike, optional
        Also write the run's HDF5 file there (atomically; checked before simulating).
    force : bool
        Replace an existing ``out`` (never a folder, device or link).
    label : str, optional
        What reports call the run (stored in the file; default: the config's name).

    Returns
    -------
    Run
        Every signal (``run.signals``), the per-task results (``run.tasks``), the simulated
        model (``run.model``) and the resolved config.  A run whose signals became non-finite
        is returned with ``status == "diverged"`` and ``failed_at`` set (its signals up to
        there are kept); check it.

    Raises
    ------
    ffopt.errors.InputError
        A bad config or output path.
    ffopt.errors.RunFailure
        An unstable closed loop (refused before simulating).

    Examples
    --------
    >>> import ffopt
    >>> run = ffopt.simulate(ffopt.example("paper"), {"tasks": 2, "noise.variance": 1e-13})
    >>> run.status, run.tasks.theta.shape, run.reference_name
    ('ok', (2, 1), 'theta0')
    >>> bool(run.relative_bias[-1, 0] < -0.01)   # noise biases least squares low (eq. 33)
    True
    """
    from ffopt.config import build_experiment, dump_config
    from ffopt.simulation import prepare
    from ffopt.simulation import simulate as simulate_loop
    from ffopt.store import reserved, run_groups, write_groups
    from ffopt.theory.bound import compile_bound_ahead, run_bound

    force = _flag("force", force)
    out = _path("out", out, optional=True)
    label = _label(label)
    cfg = load_config(config, overrides)
    with contextlib.ExitStack() as stack:
        if out is not None:  # held from before computing to the rename: one writer wins
            stack.enter_context(reserved(out, force))
        loop = prepare(build_experiment(cfg))
        bound_compiled = compile_bound_ahead(loop)  # a cold cache: in a child, meanwhile
        result = simulate_loop(loop)
        bound_compiled()
        bound = run_bound(result)  # the theory's, beside the run
        result = dataclasses.replace(result, tasks=dataclasses.replace(result.tasks, crb_std=bound))
        groups = run_groups(result, dump_config(cfg), label)
        if out is not None:
            write_groups(Path(out), groups, force)
    return Run.from_groups(groups, path=None if out is None else Path(out), loop=loop)


def read(path: str | os.PathLike) -> Run | Sweep:
    """Read a run or sweep file written by ffopt (any version with this layout).

    Examples
    --------
    >>> import ffopt, tempfile, pathlib
    >>> with tempfile.TemporaryDirectory() as folder:
    ...     out = pathlib.Path(folder) / "paper.h5"
    ...     run = ffopt.simulate(ffopt.example("paper"), {"tasks": 2}, out=out)
    ...     again = ffopt.read(out)
    >>> again == run   # every field, array by array
    True
    """
    from ffopt import store

    path = Path(_path("path", path))
    kind = store.file_kind(path)
    if kind not in ("run", "sweep"):
        raise InputError(f"{path}: unsupported result kind {kind!r} (expected run or sweep)")
    from ffopt.budget import memory_limit

    # the schema's shape check runs there, on the stored shapes, before anything is loaded
    groups = store.read_groups(path, limit=memory_limit()[0], check=check_shapes)
    try:
        check_attributes(groups)
        if kind == "run":
            return Run.from_groups(groups, path=path)
        return Sweep.from_groups(groups, path=path)
    except KeyError as exc:
        raise InputError(f"{path}: not a complete ffopt result: {exc.args[0]!r} is "
                         "missing") from None  # fmt: skip
    except (TypeError, AttributeError, ValueError, IndexError, ArithmeticError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else ""
        raise InputError(f"{path}: damaged ffopt result ({exc.__class__.__name__}: "
                         f"{first})") from None  # fmt: skip


def _count(option: str, value, minimum: int, why: str = "") -> int:
    """A whole number of at least ``minimum`` (numpy integers too), or :class:`InputError`
    naming the option."""
    import numbers

    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise InputError(f"{option}: expected a whole number, not {type(value).__name__} "
                         f"{value!r}")  # fmt: skip
    if value < minimum:
        raise InputError(f"{option}: must be at least {minimum}{why}")
    return int(value)


def _flag(option: str, value) -> bool:
    """True or False (numpy booleans too); anything else, e.g. the string "no", is refused
    rather than read as true."""
    import numpy as np

    if not isinstance(value, bool | np.bool_):
        raise InputError(f"{option}: expected True or False, not {value!r}")
    return bool(value)


def _check_sweep_options(realizations, jobs, shard_size, executor, scheduler) -> tuple:
    """The counts as ints (``(realizations, jobs, shard_size)``), every option checked."""
    realizations = _count("--realizations", realizations, 2, " (for a standard deviation)")
    if jobs is not None:
        jobs = _count("--jobs", jobs, 1)
    if shard_size is not None:
        shard_size = _count("--shard-size", shard_size, 1)
    if not isinstance(executor, str) or executor not in ("local", "dask"):
        raise InputError(f"--executor: {executor!r} is not one of local, dask")
    if scheduler is not None and not isinstance(scheduler, str):
        raise InputError(f"--scheduler: expected an address (text), not {_kind(scheduler)}")
    if scheduler is not None and executor != "dask":
        raise InputError("--scheduler: only used with --executor dask")
    return realizations, jobs, shard_size


def _check_sweep_budget(loop, plan, jobs: int) -> None:
    """Refuse, before any work, a sweep whose results or workers would not fit in memory."""
    from ffopt.budget import gib, memory_limit, sweep_bytes
    from ffopt.sweep.plan import LANES
    from ffopt.sweep.runner import worker_count

    steps = float(plan.levels.size) * plan.realizations * plan.n_samples
    workers = worker_count(jobs, plan.n_shards, steps)
    need = sweep_bytes(plan.n_samples, loop.n_params, plan.levels.size, plan.realizations,
                       loop.reference.n_tasks, workers, LANES)  # fmt: skip
    results = sweep_bytes(plan.n_samples, loop.n_params, plan.levels.size, plan.realizations,
                          loop.reference.n_tasks, 0, LANES)  # fmt: skip
    limit, source = memory_limit()
    if need > limit and results <= limit:  # the workers' blocks do not fit: fewer workers do
        raise InputError(
            f"--jobs: {workers} workers need about {gib(need - results)} of memory for their "
            f"noise blocks ({plan.n_samples} samples each), above the limit of {gib(limit)} "
            f"with the results ({source}; set FFOPT_MEMORY_LIMIT to change it, or ask for "
            "fewer workers)"
        )
    if need > limit:
        raise InputError(
            f"--realizations: {plan.levels.size} points x {plan.realizations} realizations x "
            f"{plan.n_samples} samples ({steps:.3g} sample-steps) need about {gib(need)} of "
            f"memory (and about as much disk for the result), above the limit of {gib(limit)} "
            f"({source}; set FFOPT_MEMORY_LIMIT to change it)"
        )


def _run_plan(plan, out, jobs, executor, scheduler, force, on_loop, on_start,
              on_progress) -> Sweep:  # fmt: skip
    """Budget, the sweep into ``out`` (a temporary file if None), read back."""
    from ffopt.processes import usable_cores
    from ffopt.store import check_writable, reserved
    from ffopt.sweep import run_sweep
    from ffopt.sweep.worker import prepared

    loop, _ = prepared(plan.experiment)  # cached: the runner and forked workers reuse it
    n_jobs = jobs or usable_cores()
    _check_sweep_budget(loop, plan, n_jobs)
    if out is not None:
        check_writable(out, True)  # a folder, device or link is refused even before force
    if on_loop is not None:
        on_loop(loop)
    kwargs = {"jobs": n_jobs, "executor": executor, "scheduler": scheduler,
              "on_start": on_start, "on_progress": on_progress}  # fmt: skip
    # the Sweep is made from what was written, as a run's is (not read back: the file's
    # checks guard against other writers; tests/test_api.py holds the two equal)
    if out is not None:
        with reserved(out, force):  # of two sweeps into one file, the second stops here
            outcome = run_sweep(plan, Path(out), force=force, **kwargs)
        sweep = Sweep.from_groups(outcome.groups, path=Path(out))
    else:
        with tempfile.TemporaryDirectory(prefix="ffopt-sweep-") as folder:
            outcome = run_sweep(plan, Path(folder) / "sweep.h5", **kwargs)
        sweep = Sweep.from_groups(outcome.groups, path=None)
    for note in sweep.notes:  # the CLI prints each as "note: ..."
        warnings.warn(note, SweepNote, stacklevel=3)
    return sweep


def _levels(levels) -> Any:
    import numbers

    from ffopt.sweep import parse_levels

    if isinstance(levels, str):
        return parse_levels(levels)
    if isinstance(levels, numbers.Real):  # one level
        levels = [levels]
    what = "numbers or a text such as 1e-15:1e-12:4"
    items = _listed("levels", levels, what)
    if not all(isinstance(v, numbers.Real) and not isinstance(v, bool) for v in items):
        raise InputError(f"levels: expected {what}, not {items!r}")
    return parse_levels(",".join(repr(float(v)) for v in items) if items else "")


def _listed(option: str, value, what: str) -> list:
    """``value`` as a list, or :class:`InputError` naming ``option`` and what it takes."""
    if isinstance(value, bytes | bytearray | Mapping):  # iterable, but not a list of items
        raise InputError(f"{option}: expected {what}, not {type(value).__name__}")
    try:
        return list(value)
    except TypeError:
        raise InputError(f"{option}: expected {what}, not {type(value).__name__}") from None


def sweep_noise(config, levels: str | Iterable[float], realizations: int,
                overrides: Overrides = None, *, out: str | os.PathLike | None = None,
                jobs: int | None = None, force: bool = False, executor: str = "local",
                scheduler: str | None = None, shard_size: int | None = None,
                on_loop: Callable | None = None, on_start: Callable | None = None,
                on_progress: Callable | None = None,
                label: str | None = None) -> Sweep:  # fmt: skip
    """Monte Carlo sweep over noise variances, against the bias theory (``ffopt sweep noise``).

    Realization r at level s gets its own noise stream keyed by (s, r) from the config's seed,
    so a sweep is reproducible bit for bit whatever ``jobs`` and ``shard_size``.

    Parameters
    ----------
    config, overrides
        As for :func:`load_config`; ``noise.variance`` is replaced by each level.
    levels : str or iterable of float
        Noise variances [m^2]: ``[1e-15, 1e-13]``, ``"1e-15,1e-13"`` or ``"1e-15:1e-12:7"``
        (7 log-spaced values, ends included).
    realizations : int
        Noise realizations per level (at least 2).
    out : path, optional
        Write the sweep there; committed shards beside it (``OUT.parts/``) let an interrupted
        sweep resume when called again.  Without it the sweep is computed in a temporary
        folder and returned (``path`` None).
    jobs : int, optional
        Worker processes (default: all cores).
    force : bool
        Replace an existing ``out`` and discard old shards.
    executor, scheduler
        ``"local"`` processes, or ``"dask"`` with the address of a dask.distributed scheduler.
    shard_size : int, optional
        Realizations per committed shard (default: automatic).
    on_loop, on_start, on_progress : callable, optional
        ``on_loop(prepared_loop)`` before any work; ``on_start(done, total)`` with the shards
        already committed; ``on_progress(done)`` after each shard.
    label : str, optional
        What reports call the sweep (stored in the file; default: the config's name).

    Returns
    -------
    Sweep

    Examples
    --------
    >>> import ffopt
    >>> cfg = ffopt.load_config(ffopt.example("paper_bias_sweep"), {"tasks": 2})
    >>> sweep = ffopt.sweep_noise(cfg, [1e-14, 1e-12], realizations=4, jobs=1)
    >>> sweep.theta.shape, sweep.parameter
    ((2, 4, 2, 1), 'noise.variance')
    >>> bool(sweep.relative_bias[1, -1, 0] < sweep.relative_bias[0, -1, 0] < 0)   # eq. (33)
    True
    """
    from ffopt.config import build_experiment, dump_config, for_noise_sweep
    from ffopt.sweep import make_plan
    from ffopt.sweep.worker import prepared

    level_values = _levels(levels)
    realizations, jobs, shard_size = _check_sweep_options(realizations, jobs, shard_size,
                                                          executor, scheduler)  # fmt: skip
    force = _flag("force", force)
    out, label, on_loop, on_start, on_progress = _check_sweep_outputs(out, label, {
        "on_loop": on_loop, "on_start": on_start, "on_progress": on_progress})  # fmt: skip
    cfg = for_noise_sweep(load_config(config, overrides))
    experiment = build_experiment(cfg)
    loop, _ = prepared(experiment)
    plan = make_plan(experiment, dump_config(cfg), level_values, realizations, loop.n_samples,
                     shard_size)  # fmt: skip
    plan = dataclasses.replace(plan, label=label)
    return _run_plan(plan, out, jobs, executor, scheduler, force, on_loop, on_start,
                     on_progress)  # fmt: skip


def _value_texts(values, log: bool) -> list[str]:
    """The swept values as YAML texts: parsed from a string as on the command line, or each
    item of a sequence (numbers, words, lists) written as YAML."""
    from ffopt.sweep.levels import MAX_VALUES, parse_values

    if isinstance(values, str):
        return parse_values(values, log)
    if log:
        raise InputError("log: only with a range 'lo:hi:n'")
    texts = [
        _yaml_text(v) for v in _listed("values", values, "a text such as 1,2,3 or a list of values")
    ]
    if not texts or len(texts) > MAX_VALUES:
        raise InputError(f"values: between 1 and {MAX_VALUES} values, not {len(texts)}")
    if len(set(texts)) != len(texts):
        raise InputError("values: values must be distinct")
    return texts


def _value_labels(key: str, points, texts: list[str], experiments) -> tuple:
    """The swept values as stored and drawn: numbers and words as validated; a mapping or a
    list as the user wrote it (``{mode: batch, method: iv}``), and swept estimators by what
    they are (``online LS``, ``batch IV``) where that tells every value apart."""
    values = [value for _, value in points]
    if not any(isinstance(v, dict | list) for v in values):
        return tuple(values)
    if key.strip() == "estimator":
        names = [f"{e.estimator.mode} {e.estimator.short_label}" for e in experiments]
        if len(set(names)) == len(names):
            return tuple(names)
    return tuple(" ".join(t.split()) for t in texts)


def _prepared_value(experiment, key: str, text: str):
    """One value's prepared loop; a loop that fails (unstable) is named by its value."""
    from ffopt.errors import FfoptError
    from ffopt.sweep.worker import prepared

    try:
        return prepared(experiment)[0]
    except FfoptError as exc:
        lines = [f"{key.strip()} = {text} (--values): {line}" for line in exc.lines]
        raise type(exc)(lines[0], lines=lines) from None


def sweep_param(config, key: str, values: str | Iterable, realizations: int,
                overrides: Overrides = None, *, log: bool = False,
                out: str | os.PathLike | None = None, jobs: int | None = None,
                force: bool = False, executor: str = "local", scheduler: str | None = None,
                shard_size: int | None = None, on_loop: Callable | None = None,
                on_start: Callable | None = None, on_progress: Callable | None = None,
                label: str | None = None) -> Sweep:  # fmt: skip
    """Monte Carlo sweep over the values of any config key (``ffopt sweep param``).

    Each value is set as ``overrides`` would set it; realization r sees the same noise at every
    value (common random numbers), so differences between values are not noise.

    Parameters
    ----------
    config, overrides
        As for :func:`load_config`.
    key : str
        A dotted config key, e.g. ``"estimator.forgetting"``.
    values : str or iterable
        ``[0.98, 0.99, 0.995]``, ``"0.98,0.99"``, ``"lo:hi:n"`` (evenly spaced; log-spaced
        with ``log``), words (``["always", "moving"]``), or mappings (``"[{mode: online},
        {mode: batch, method: iv}]"``: estimators, labelled ``online LS``, ``batch IV``).
    realizations, out, jobs, force, executor, scheduler, shard_size, on_loop, on_start, \
on_progress, label
        As for :func:`sweep_noise`.

    Returns
    -------
    Sweep
        ``sweep.values`` the validated values, ``sweep.parameter`` the key.

    Examples
    --------
    >>> import ffopt
    >>> sweep = ffopt.sweep_param(ffopt.example("paper_online_noisy"), "estimator.forgetting",
    ...                           [0.99, 1.0], realizations=3, overrides={"tasks": 2}, jobs=1)
    >>> sweep.parameter, sweep.values.tolist(), sweep.theta.shape
    ('estimator.forgetting', [0.99, 1.0], (2, 3, 2, 1))
    """
    from ffopt.budget import gib, memory_limit, prepared_bytes
    from ffopt.config import build_experiment, configs_for_values, dump_config
    from ffopt.sweep import make_plan
    from ffopt.sweep.worker import prepared

    if not isinstance(key, str):
        raise InputError(f"key: expected a dotted config key (text), not {_kind(key)}")
    texts = _value_texts(values, _flag("log", log))
    realizations, jobs, shard_size = _check_sweep_options(realizations, jobs, shard_size,
                                                          executor, scheduler)  # fmt: skip
    force = _flag("force", force)
    out, label, on_loop, on_start, on_progress = _check_sweep_outputs(out, label, {
        "on_loop": on_loop, "on_start": on_start, "on_progress": on_progress})  # fmt: skip
    load = _loader(config, overrides)
    base = load([])
    first = prepared(build_experiment(base))[0]  # refuse what cannot fit before preparing all
    need = prepared_bytes(first.n_samples, first.n_params, len(texts))
    limit, source = memory_limit()
    if need > limit:
        raise InputError(f"--values: {len(texts)} values of {first.n_samples} samples each need "
                         f"about {gib(need)} of memory, above the limit of {gib(limit)} "
                         f"({source}); sweep fewer values")  # fmt: skip
    points = configs_for_values(load, key, texts)
    experiments = tuple(build_experiment(cfg) for cfg, _ in points)
    loops = [_prepared_value(e, key, text) for e, text in zip(experiments, texts, strict=True)]
    if len({(lp.reference.n_tasks, lp.n_params) for lp in loops}) > 1:
        raise InputError(f"{key}: its values give runs with different numbers of tasks or "
                         "parameters, which one sweep cannot hold side by side")  # fmt: skip
    plan = make_plan(experiments, dump_config(base), [e.noise_variance for e in experiments],
                     realizations, max(lp.n_samples for lp in loops), shard_size,
                     parameter=key.strip(), values=_value_labels(key, points, texts, experiments),
                     log_values=log)  # fmt: skip
    plan = dataclasses.replace(plan, label=label)
    return _run_plan(plan, out, jobs, executor, scheduler, force, on_loop, on_start,
                     on_progress)  # fmt: skip


def report(results: Run | Sweep | str | os.PathLike | Iterable, out: str | os.PathLike, *,
           fmt: str = "png", force: bool = False, labels: Sequence[str] | None = None):  # fmt: skip
    """Draw the figures of runs and sweeps and write a readable ``report.html`` into ``out``
    (``ffopt report``): findings first, then figures, tables and the inputs.

    Parameters
    ----------
    results : Run, Sweep, path, or an iterable of them
        What to report; objects need not have been saved.
    out : path
        The report's folder (created).
    fmt : {"png", "svg", "pdf"}
        Figure format.
    force : bool
        Replace an existing report and figures.
    labels : sequence of str, optional
        What to call each result (one per result, in order); else each one's own label.
        Results that would share a label are told apart by what differs between them (the
        estimator, the noise variance, the file name).

    Returns
    -------
    ffopt.reporting.ReportResult
        ``figures`` (matplotlib figures by name), ``files`` written, ``html``, ``tables``,
        ``findings`` (the opening sentences).

    Examples
    --------
    >>> import ffopt, tempfile
    >>> run = ffopt.simulate(ffopt.example("paper"), {"tasks": 2})
    >>> with tempfile.TemporaryDirectory() as folder:
    ...     result = ffopt.report(run, folder)
    >>> result.html.name, sorted(result.figures)
    ('report.html', ['control', 'error', 'parameter'])
    """
    from ffopt.reporting import build_report

    force = _flag("force", force)
    if isinstance(results, Run | Sweep | str | os.PathLike):
        results = [results]
    results = _listed("results", results, "runs, sweeps or result file paths")
    for item in results:
        if not isinstance(item, Run | Sweep | str | os.PathLike):
            raise InputError(f"results: {item!r} is not a run, a sweep or a result file path")
    if not isinstance(fmt, str):
        raise InputError(f"fmt: expected a figure format such as 'png', not {_kind(fmt)}")
    if labels is not None:
        labels = [_label(v) for v in _listed("labels", labels, "one label per result")]
        if len(labels) != len(results):
            raise InputError(f"labels: {len(labels)} labels for {len(results)} results")
    return build_report(results, _path("out", out), fmt, force, read=read,
                        labels=labels)  # paths read there  # fmt: skip
