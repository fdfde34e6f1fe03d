"""HDF5 result files: the only module that touches h5py.

Every file is written atomically (docs/theory.md §6): built in memory, written into a temporary
file in the same folder (``.NAME.PID.RANDOM.tmp``), fsync'ed and renamed over the target with
:func:`os.replace`.  A killed process leaves
either the old file or the new one, never a broken one, and an existing file is replaced only
with ``force``.
"""

from __future__ import annotations

import contextlib
import errno
import io
import json
import os
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import h5py
import numpy as np

from ffopt._version import NORMALS, __version__
from ffopt.errors import InputError, OutputBusy
from ffopt.lti import padded_rows
from ffopt.result_tables import relative_bias
from ffopt.schema import CHANGES, MARGINS, MODEL, SIGNALS, SWEEP, TASKS

if TYPE_CHECKING:  # reading a file needs none of the simulation
    from ffopt.simulation.results import RunResult


def check_writable(path: Path | str, force: bool) -> None:
    """Refuse, with exit status 2, to write ``path`` unless it is absent or (with ``force``) an
    existing regular file: never a folder, device, FIFO, socket or symbolic link, whatever
    ``force`` says, and never into a folder that is a file."""
    text = str(path)
    path = Path(path)
    if text.endswith(os.sep):
        raise InputError(f"{text}: names a folder; give a file name")
    if os.path.islink(path):
        raise InputError(f"{path}: is a symbolic link; refusing to replace it")
    if path.exists():
        mode = os.stat(path).st_mode
        if stat.S_ISDIR(mode):
            raise InputError(f"{path}: is a folder")
        if not stat.S_ISREG(mode):
            raise InputError(f"{path}: is not a regular file (a device, FIFO or socket); "
                             "refusing to replace it")  # fmt: skip
        if not force:
            raise InputError(f"{path}: already exists; pass --force to overwrite it")
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise InputError(f"{path}: {parent} is a file, not a folder")
            break


def _lock_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.lock")


def _lock_owner(lock: Path) -> int | None:
    """The pid in a reservation's lock file; -1 if it holds none yet (being created this
    instant, or garbage); None if there is no lock."""
    try:
        return int(lock.read_text().strip() or -1)
    except FileNotFoundError:
        return None
    except (OSError, ValueError):
        return -1


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # someone else's live process
    return True


@contextlib.contextmanager
def reserved(path: Path | str, force: bool = False) -> Iterator[Path]:
    """Hold ``path`` for this process while its result is computed and written, so that of two
    writers started together exactly one goes ahead and the other stops at once, before
    computing (exit status 2), whatever ``force`` says.

    The reservation is a lock file beside the target (``.NAME.lock``, created exclusively,
    holding the writer's pid); one left by a killed writer (its pid gone) is taken over.  A
    reservation this process already holds is re-entered.  Without ``force`` an existing target
    is refused here too, and the final rename will not replace a file that appeared meanwhile
    (:func:`atomic_write_bytes`).
    """
    check_writable(path, force)  # the name as given: "dir/" is refused before Path drops "/"
    path = Path(path)
    _check_name_length(path)
    lock = _lock_name(path)
    lock.parent.mkdir(parents=True, exist_ok=True)
    for _ in range(3):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            owner = _lock_owner(lock)
            if owner is None:  # released meanwhile: try again
                continue
            if owner == os.getpid():
                yield path  # re-entered: the outer reservation releases it
                return
            if owner > 0 and _pid_alive(owner):
                raise OutputBusy(
                    f"{path}: is being written by another ffopt process (pid "
                    f"{owner}); wait for it or choose another --out"
                ) from None
            if owner > 0 or _older_than(lock, 5.0):  # its writer was killed: take it over
                with contextlib.suppress(FileNotFoundError):
                    lock.unlink()
            else:  # created this instant, its pid not yet written: look again
                import time

                time.sleep(0.05)
            continue
        except OSError as exc:
            raise InputError(f"{path}: cannot reserve the output ({exc.strerror})") from None
        try:
            os.write(fd, str(os.getpid()).encode())
        except BaseException:  # Ctrl-C or a full disk between creating and writing: no lock left
            os.close(fd)
            with contextlib.suppress(FileNotFoundError):
                lock.unlink()
            raise
        os.close(fd)
        break
    else:
        raise OutputBusy(f"{path}: is being written by another ffopt process; wait for it or "
                         "choose another --out")  # fmt: skip
    try:
        yield path
    finally:
        with contextlib.suppress(FileNotFoundError):
            lock.unlink()


#: What ffopt adds to an output's name for its temporaries (``.NAME.PID.RANDOM.tmp``), its lock
#: and a sweep's shard folder: at most this many bytes.
NAME_OVERHEAD = 32


def _check_name_length(path: Path) -> None:
    """Refuse, before anything is computed, a name that the temporaries beside it would make
    too long for the file system (a legal 240-byte name fails only at the final write)."""
    try:
        limit = os.pathconf(path.parent if path.parent.exists() else ".", "PC_NAME_MAX")
    except (OSError, ValueError):
        limit = 255
    length = len(os.fsencode(path.name))
    if length + NAME_OVERHEAD > limit:
        raise InputError(f"{path}: the name is {length} bytes; ffopt needs {NAME_OVERHEAD} more "
                         f"beside it for its temporaries ({limit} at most here): use a "
                         f"name of at most {limit - NAME_OVERHEAD} bytes")  # fmt: skip


def _older_than(path: Path, seconds: float) -> bool:
    """A lock without a pid (its writer killed between creating and writing it) is stale once
    it is a few seconds old."""
    import time

    try:
        return time.time() - path.stat().st_mtime > seconds
    except FileNotFoundError:
        return False


def unique_path(candidates) -> Path:
    """The first of ``candidates`` (paths) that neither exists nor is reserved by a live
    writer: a default output name that two writers started in the same second do not share
    (each takes its reservation with :func:`reserved` right after)."""
    for candidate in candidates:
        candidate = Path(candidate)
        if candidate.exists() or os.path.islink(candidate):
            continue
        lock = _lock_name(candidate)
        owner = _lock_owner(lock)
        fresh = owner == -1 and not _older_than(lock, 5.0)  # being created this instant
        if owner is not None and (fresh or (owner > 0 and _pid_alive(owner))):
            continue
        return candidate
    raise InputError("no free output name; give --out")


def _temporary_name(path: Path) -> str:
    """``.NAME.PID.RANDOM.tmp`` beside ``path``: the writer's pid lets a later writer remove
    the temporaries of writers that were killed."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{os.getpid()}.", suffix=".tmp",
                               dir=path.parent)  # fmt: skip
    os.close(fd)
    return tmp


def remove_stale_temporaries(path: Path) -> list[Path]:
    """Remove the temporaries of ``path`` left by writers that no longer run (SIGKILL, power
    loss); those of live processes are kept.  Returns what was removed."""
    path = Path(path)
    return _remove_dead_writers(path.parent.glob(f".{path.name}.*.tmp"), path.name)


def remove_stale_temporaries_in(folder: Path) -> list[Path]:
    """:func:`remove_stale_temporaries` for every file of ``folder`` at once, in one listing:
    what a sweep does for its shard folder before committing shards, which then skip their
    own listing each (a folder of N shards would otherwise be listed N times)."""
    return _remove_dead_writers(Path(folder).glob(".*.tmp"), None)


def _remove_dead_writers(temporaries, name: str | None) -> list[Path]:
    """Remove those of ``temporaries`` (``.NAME.PID.RANDOM.tmp``, of ``name`` or of any name
    if None) whose writer's pid no longer runs."""
    removed = []
    for tmp in temporaries:
        if name is not None:
            pid = tmp.name[len(name) + 2 :].split(".")[0]
        else:  # NAME may hold dots, mkstemp's RANDOM holds none
            parts = tmp.name[1 : -len(".tmp")].rsplit(".", 2)
            pid = parts[1] if len(parts) == 3 else ""
        if not pid.isdigit():
            continue
        try:
            os.kill(int(pid), 0)
            continue  # alive (or not ours to judge): keep
        except ProcessLookupError:
            pass
        except (PermissionError, OverflowError):
            continue
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
            removed.append(tmp)
    return removed


def _write_fully(fd: int, data: bytes, path: Path) -> None:
    view = memoryview(data)
    while view:
        try:
            written = os.write(fd, view)
        except OSError as exc:
            if exc.errno in (errno.ENOSPC, errno.EDQUOT):
                raise InputError(f"no space left on device: {path}") from None
            raise InputError(f"{path}: cannot write ({exc.strerror})") from None
        view = view[written:]


def _as_user_file(path: str) -> None:
    """Give a temporary file the mode of any file the user creates (``0o666`` less the umask):
    mkstemp makes it ``0o600``, which the rename would keep, hiding results from colleagues."""
    mask = os.umask(0)
    os.umask(mask)
    os.chmod(path, 0o666 & ~mask)


@contextlib.contextmanager
def atomic_h5(path: Path, force: bool = False) -> Iterator[h5py.File]:
    """Yield an HDF5 file, built in memory, that appears at ``path`` only when the block
    succeeds: the bytes are then written to a temporary file beside it, fsynced and renamed
    (so a full disk is a clear error, never a broken HDF5 library state)."""
    path = Path(path)
    check_writable(path, force)
    buffer = io.BytesIO()
    with h5py.File(buffer, "w") as f:
        yield f
    atomic_write_bytes(path, None, force=force, data=buffer.getbuffer())


def model_group(loop) -> dict:
    """``/model`` (:data:`ffopt.schema.MODEL`): the discrete coefficients actually simulated,
    the loop analysis, and what each part of the experiment says of itself."""
    ff = loop.feedforward
    values = {
        "plant_num": loop.discrete_plant.num,
        "plant_den": loop.discrete_plant.den,
        "feedback_num": loop.discrete_feedback.num,
        "feedback_den": loop.discrete_feedback.den,
        "shaper": ff.shaper,
        "basis": ff.basis,
        "theta_true": None if ff.theta_true is None else ff.theta_true.theta,
        # never called theta0 when the basis does not span A
        "theta_projection": None if ff.theta_projection is None else ff.theta_projection.theta,
    }
    margins = loop.margins
    for name in ("crossovers_hz", "phase_margins_deg", "phase_crossovers_hz", "gain_margins_db"):
        values[name] = None if margins is None else np.asarray(getattr(margins, name), float)
    group: dict = _by_schema(MODEL, values)
    attrs: dict = {
        "basis_names": list(ff.basis_names),
        "sample_time": loop.experiment.sample_time,
        "open_loop": loop.open_loop,
    }
    if ff.theta_projection is not None:
        attrs["basis_spans_plant"] = ff.theta_projection.exact
        attrs["projection_relative_residual"] = ff.theta_projection.relative_residual
    if loop.margins is not None:
        for name in MARGINS:
            attrs[name] = getattr(loop.margins, name)
    described = loop.experiment.describe()
    attrs.update({k: v for k, v in described.items() if k.endswith("_description")
                  and k != "estimator_description"})  # fmt: skip
    if loop.changes:
        group["changes"] = _changes_group(loop)
    group["attrs"] = attrs
    return group


def _by_schema(declared, values: dict) -> dict:
    """The datasets of one group in the schema's order; an optional one only where it has a
    value, a required one always (KeyError naming it if missing)."""
    out = {}
    for d in declared:
        value = values.get(d.name)
        if value is not None:
            out[d.name] = value
        elif d.required:
            raise KeyError(f"{d.path}: required by the result schema")
    return out


def _changes_group(loop) -> dict:
    """The plants after each change: first sample, task, coefficients (zero-padded rows),
    theta0 (NaN where the basis does not span that plant) and the loop's margins with it."""
    changes = loop.changes
    nan = np.full(loop.n_params, np.nan)
    values = {
        "start": np.array([c.start for c in changes], dtype=np.int64),
        "task": np.array([c.task for c in changes], dtype=np.int64),
        "plant_num": padded_rows([c.plant.num for c in changes]),
        "plant_den": padded_rows([c.plant.den for c in changes]),
        "theta_true": np.stack([nan if c.theta_true is None else c.theta_true for c in changes]),
    }
    if not loop.open_loop:
        for name in MARGINS:
            values[name] = np.array([getattr(c.margins, name) for c in changes], dtype=float)
    return _by_schema(CHANGES, values)


def _described(experiment) -> dict:
    """The estimator's description and procedure flags (root attributes of every file)."""
    return {k: v for k, v in experiment.describe().items()
            if not k.endswith("_description") or k == "estimator_description"}  # fmt: skip


def run_groups(result: RunResult, config_yaml: str, label: str | None = None) -> dict:
    """Everything a run file holds, as nested dicts (``"attrs"`` the attributes of each group):
    the same structure :func:`read_groups` returns, and :func:`write_groups` writes.  Datasets
    in the order of the result schema (:mod:`ffopt.schema`)."""
    loop = result.loop
    truth = loop.theta_true_per_task()
    tasks = {
        "start": loop.reference.task_starts[:-1],
        "theta": result.tasks.theta,
        "rms_error": result.tasks.rms_error,
        "max_error": result.tasks.max_error,
        "flags": result.tasks.flags,
        "theta_noise_free": result.theta_noise_free,
        # theta0 of the plant at each task's end, where the plant changes
        "theta_true": truth if truth is not None and loop.changes else None,
        "condition": result.tasks.condition,
        "crb_std": result.tasks.crb_std,
    }
    experiment = loop.experiment
    attrs = {
        "kind": "run",
        "config": config_yaml,
        "ffopt_version": __version__,
        "numpy_version": np.__version__,
        "normals": NORMALS,
        "name": experiment.name,
        "label": label or experiment.name,
        "estimator": experiment.estimator.label,
        "status": "ok" if result.failed_at is None else "diverged",
        "failed_at": -1 if result.failed_at is None else result.failed_at,
        **_described(experiment),
    }
    return {"attrs": attrs, "signals": _by_schema(SIGNALS, result.signals),
            "model": model_group(loop), "tasks": _by_schema(TASKS, tasks)}  # fmt: skip


def _ratio(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a / b``, NaN where ``b`` is 0 or not finite."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where((b > 0) & np.isfinite(b), a / np.where(b > 0, b, 1.0), np.nan)


def sweep_groups(outcome) -> dict:
    """Everything a sweep file holds (:data:`ffopt.schema.SWEEP`), as :func:`run_groups` does
    for a run, from a :class:`ffopt.sweep.runner.SweepOutcome`: every estimate, the Monte
    Carlo statistics against the bias reference, the theory (and its curve) beside them."""
    plan, stats = outcome.plan, outcome.statistics
    reference = np.asarray(outcome.reference)  # (L, tasks, n_a) theta0, or noise-free estimates
    noise_sweep = plan.noise_sweep
    truths = [loop.feedforward.theta_true for loop in outcome.loops]
    theta_true = None
    if all(t is not None for t in truths) and not any(loop.changes for loop in outcome.loops):
        # theta0 only where Corollary 1 applies; per value in a parameter sweep
        theta_true = truths[0].theta if noise_sweep else np.stack([t.theta for t in truths])
    curve = outcome.theory_curve
    values = {
        "noise_variance": plan.levels,
        "parameter": plan.parameter,
        "values": plan.swept_values,
        "theta": outcome.theta,
        "rms_error": outcome.rms_error,
        "failed_at": outcome.failed_at,
        # a noise sweep has one noise-free run; a parameter sweep one per value
        "theta_noise_free": outcome.theta_noise_free[0] if noise_sweep
        else outcome.theta_noise_free,
        "reference": reference,
        "theta_mean": stats.mean,
        "theta_std": stats.std,
        "theta_standard_error": stats.standard_error,
        "theta_mean_interval": stats.mean_interval,
        "theta_interval": stats.interval,
        "theory": outcome.theory,
        "theory_std": outcome.theory_std,
        "relative_bias": relative_bias(stats.mean, reference),  # NaN where the reference is 0
        "theory_relative_bias": relative_bias(outcome.theory, reference),
        "bias": stats.mean - reference,
        "theory_bias": outcome.theory - reference,
        "rms_error_mean": stats.rms_error_mean,
        "count": stats.count,
        "theta_true": theta_true,
        "theory_curve_variance": None if curve is None else curve[0],
        "theory_curve": None if curve is None else curve[1],
        "crb_std": outcome.crb_std,
        "theory_noise_share": outcome.theory_noise_share,
        "theory_mean_applies": outcome.theory_mean_applies,
        "theory_std_applies": outcome.theory_std_applies,
        "efficiency": None if outcome.crb_std is None else _ratio(stats.std, outcome.crb_std),
    }  # fmt: skip
    experiment = plan.experiment
    attrs = {
        "kind": "sweep",
        "ffopt_version": __version__,
        "numpy_version": np.__version__,
        "config": plan.config_yaml,
        "name": experiment.name,
        "label": plan.label or experiment.name,
        "estimator": experiment.estimator.label,
        "bit_generator": plan.bit_generator,
        "normals": NORMALS,
        "root_seed": experiment.seed,
        "realizations": plan.realizations,
        "shard_size": plan.shard_size,
        "sweep_key": plan.key,
        "diverged": int(np.count_nonzero(outcome.failed_at >= 0)),  # realizations
        "bias_reference": outcome.reference_name,
        "parameter": plan.parameter,
        "log_values": plan.log_values,
        "n_samples": plan.n_samples,  # of each realization (the longest, in sweep param)
        "notes": "\n".join(outcome.notes),  # what the user should know, one per line
        "experiment_key": plan.experiment_key,  # equal: one experiment, other estimators
        **_described(experiment),
    }
    return {"attrs": attrs, "sweep": _by_schema(SWEEP, values),
            "model": model_group(outcome.loop)}  # fmt: skip


def _stored(value):
    """Object arrays (of text) as HDF5 variable-length strings; anything else as it is."""
    if isinstance(value, np.ndarray) and value.dtype == object:
        return np.array(value, dtype=h5py.string_dtype())
    return value


def _write_group(group: h5py.Group, content: dict) -> None:
    for name, value in content.get("attrs", {}).items():
        group.attrs[name] = _stored(value)
    for name, value in content.items():
        if name == "attrs":
            continue
        if isinstance(value, dict):
            _write_group(group.create_group(name), value)
        else:
            group[name] = _stored(value)


def write_groups(path: Path, groups: dict, force: bool = False) -> None:
    """Write :func:`run_groups` or :func:`sweep_groups` content atomically (layout in the
    README)."""
    with atomic_h5(path, force) as f:
        _write_group(f, groups)


def write_run(path: Path, result: RunResult, config_yaml: str, force: bool = False) -> None:
    """Write every signal of a run (layout in the README)."""
    write_groups(path, run_groups(result, config_yaml), force)


def file_kind(path: Path) -> str:
    """The ``kind`` attribute of a result file; :class:`InputError` if it is not one."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: file not found")
    mode = os.stat(path).st_mode
    if stat.S_ISDIR(mode):
        raise InputError(f"{path}: is a folder, not a result file")
    if not stat.S_ISREG(mode):  # a FIFO would block the reader forever, a device is no file
        raise InputError(f"{path}: is not a regular file (a device, FIFO or socket)")
    try:
        with h5py.File(path, "r") as f:
            kind = f.attrs.get("kind")
    except (OSError, KeyError, RuntimeError, ValueError):
        raise InputError(f"{path}: not a readable HDF5 file") from None
    if kind is None:
        raise InputError(f"{path}: not an ffopt result file (no 'kind' attribute)")
    return str(kind)


#: Every dataset the schema declares, by path: all that :func:`read_groups` reads.
DECLARED = {d.path: d for group in (SIGNALS, TASKS, MODEL, CHANGES, SWEEP) for d in group}
#: Largest attribute read (the resolved config is a page of YAML, a note a line).
MAX_ATTRIBUTE_BYTES = 1 << 22
#: Largest text dataset read (the swept values as words, the swept key).
MAX_TEXT_ITEMS = 100_000


def read_groups(path: Path, limit: float | None = None, check=None) -> dict:
    """A result file as nested dicts of numpy arrays and attributes, read defensively.

    Only what the schema declares is read; before any dataset is loaded:

    * soft and external links are refused (an ffopt result holds its own data; an external
      link would read another file, a dangling one reads as nothing), and so are datasets
      whose data lie in other files (HDF5's external storage and virtual datasets: a FIFO
      there would block the reader forever, ``/dev/zero`` or a private file be read as
      results);
    * a group where a dataset belongs is refused; datasets ffopt does not know are left
      unread (compressed, one could be any size);
    * the declared datasets' total size, from their shapes, must stay below ``limit`` bytes,
      attributes below :data:`MAX_ATTRIBUTE_BYTES` each;
    * ``check`` (e.g. the schema's shape check) sees every dataset as a zero-memory array of
      its stored shape and dtype, so a shape that contradicts the rest is refused unread.

    :class:`InputError` names the file and the dataset.
    """

    def walk(group, prefix: str) -> dict:
        out = {"attrs": attributes(group, prefix)}
        for key in group:
            name = prefix + key
            link = group.get(key, getlink=True)
            if isinstance(link, h5py.SoftLink | h5py.ExternalLink):
                kind = "an external" if isinstance(link, h5py.ExternalLink) else "a soft"
                raise InputError(f"{path}: {name} is {kind} link; an ffopt result holds its "
                                 "own data")  # fmt: skip
            item = group.get(key)
            if isinstance(item, h5py.Group):
                if name in DECLARED:
                    raise InputError(f"{path}: {name} is a group where a dataset belongs")
                out[key] = walk(item, name + "/")
            elif isinstance(item, h5py.Dataset) and name in DECLARED:
                if item.is_virtual or item.external:  # reading would open other files
                    where = ("a virtual dataset (its data in other files)" if item.is_virtual
                             else "stored in external files")  # fmt: skip
                    raise InputError(f"{path}: {name} is {where}; an ffopt result holds its "
                                     "own data")  # fmt: skip
                out[key] = item
        return out

    def attributes(group, prefix: str) -> dict:
        out = {}
        for key in group.attrs:
            info = group.attrs.get_id(key)
            if info.get_storage_size() > MAX_ATTRIBUTE_BYTES:
                raise InputError(f"{path}: attribute {prefix}{key} is larger than "
                                 f"{MAX_ATTRIBUTE_BYTES >> 20} MiB")  # fmt: skip
            out[key] = _text(group.attrs[key])
        return out

    def datasets(tree: dict, prefix: str = "") -> Iterator[tuple[dict, str, h5py.Dataset]]:
        for key, value in tree.items():
            if isinstance(value, dict) and key != "attrs":
                yield from datasets(value, prefix + key + "/")
            elif isinstance(value, h5py.Dataset):
                yield tree, prefix + key, value

    try:
        with h5py.File(path, "r") as f:
            tree = walk(f, "")
            found = list(datasets(tree))
            total = sum(float(d.size) * d.dtype.itemsize for _, _, d in found)
            if limit is not None and total > limit:
                raise InputError(f"{path}: its datasets would take {total / 2**30:.3g} GiB in "
                                 f"memory, above the limit of {limit / 2**30:.3g} GiB (set "
                                 "FFOPT_MEMORY_LIMIT to change it)")  # fmt: skip
            for _, name, d in found:
                if d.dtype.kind in "OSU" and d.size > MAX_TEXT_ITEMS:
                    raise InputError(f"{path}: {name} holds {d.size} texts, more than "
                                     f"{MAX_TEXT_ITEMS}")  # fmt: skip
            if check is not None:
                placeholders = _placeholders(tree)
                try:
                    check(placeholders)
                except ValueError as exc:
                    raise InputError(f"{path}: damaged ffopt result ({exc})") from None
            for parent, name, d in found:
                parent[name.rsplit("/", 1)[-1]] = _text(d[()])
            return tree
    except (OSError, KeyError, RuntimeError, ValueError, TypeError) as exc:
        message = str(exc).splitlines()[0] if str(exc) else exc.__class__.__name__
        raise InputError(f"{path}: damaged HDF5 file ({message})") from None


def _placeholders(tree: dict) -> dict:
    """``tree`` with each dataset as an array of its shape and dtype that takes no memory
    (every element the same zero), text datasets read (they are small)."""
    out = {}
    for key, value in tree.items():
        if isinstance(value, dict) and key != "attrs":
            out[key] = _placeholders(value)
        elif isinstance(value, h5py.Dataset):
            if value.dtype.kind in "OSU" or value.dtype.fields is not None:
                out[key] = _text(value[()])
            else:
                zero = np.zeros(1, dtype=value.dtype)
                out[key] = np.lib.stride_tricks.as_strided(zero, value.shape, (0,) * value.ndim)
        else:
            out[key] = value
    return out


def _text(value):
    """Text (datasets and attributes) read back as ``str`` (scalars) or object arrays of
    ``str``, which :func:`write_groups` writes back as it was stored."""
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.ndarray) and value.dtype.kind in "OS":
        return np.array([v.decode() if isinstance(v, bytes) else v for v in value.ravel()],
                        dtype=object).reshape(value.shape)  # fmt: skip
    return value


# ---------------------------------------------------------------- sweeps
def atomic_write_bytes(path: Path, write, force: bool = True, data=None,
                       clean: bool = True) -> None:  # fmt: skip
    """Write through ``write(file)`` (or the bytes ``data``) into a temporary file, fsync, rename
    over ``path``.

    ``write`` gets a binary buffer; its bytes reach the disk in one loop that turns a full disk
    into :class:`InputError` ("no space left on device").  The temporary is removed on any
    failure, Ctrl-C included; temporaries of killed writers are removed first (``clean``;
    False where the caller has done so for the whole folder,
    :func:`remove_stale_temporaries_in`).
    """
    path = Path(path)
    check_writable(path, force)
    path.parent.mkdir(parents=True, exist_ok=True)
    if data is None:
        buffer = io.BytesIO()
        write(buffer)
        data = buffer.getbuffer()
    tmp = _written_temporary(path, data, clean)
    try:
        _place(tmp, path, force)
        _sync_folder(path.parent)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_files_together(folder: Path, contents: dict[str, bytes], force: bool) -> list[Path]:
    """Write every file of ``contents`` (name -> bytes) into ``folder``, all or none: each is
    written and synced as a temporary beside its target first, and only when all are on disk
    are they renamed into place (renames need no space).  A full disk, a name that cannot be
    written or Ctrl-C leaves none of them (and no temporary) behind."""
    folder = Path(folder)
    targets = [folder / name for name in contents]
    for target in targets:
        check_writable(target, force)
    folder.mkdir(parents=True, exist_ok=True)
    temporaries: list[str] = []
    try:
        for target, data in zip(targets, contents.values(), strict=True):
            temporaries.append(_written_temporary(target, data))
        for tmp, target in zip(temporaries, targets, strict=True):
            _place(tmp, target, force)
        _sync_folder(folder)
    finally:
        for tmp in temporaries:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
    return targets


def _written_temporary(path: Path, data, clean: bool = True) -> str:
    """``data`` in a new temporary beside ``path``, written fully and synced (removed again on
    any failure); temporaries of killed writers are removed first (``clean``)."""
    if clean:
        remove_stale_temporaries(path)
    tmp = _temporary_name(path)
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_TRUNC)
        try:
            _write_fully(fd, data, path)
            os.fsync(fd)
        finally:
            os.close(fd)
        _as_user_file(tmp)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return tmp


def _place(tmp: str, path: Path, force: bool) -> None:
    """Rename the temporary ``tmp`` to ``path``; without ``force`` never over a file that
    appeared since the check (a hard link fails if it exists)."""
    if force:
        os.replace(tmp, path)
        return
    try:
        os.link(tmp, path)
    except FileExistsError:
        raise InputError(f"{path}: already exists; pass --force to overwrite it") from None
    except OSError:  # a file system without hard links: the check before must do
        if path.exists():
            raise InputError(f"{path}: already exists; pass --force to overwrite it") from None
        os.replace(tmp, path)
    with contextlib.suppress(FileNotFoundError):
        os.unlink(tmp)


def _sync_folder(folder: Path) -> None:
    dir_fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def shard_dir(output: Path) -> Path:
    """The folder of committed shards beside a sweep's output file."""
    return output.with_name(output.name + ".parts")


#: The file that marks a shard folder as made by ffopt (it holds the sweep's key).
PARTS_MARKER = ".ffopt-parts"


def own_shard_dir(folder: Path, key: str) -> None:
    """Make ``folder`` the sweep's own shard folder, or check that it is: created exclusively
    with a marker; an existing one must be ffopt's (the marker, or a manifest of an earlier
    release) and a real folder.  A symbolic link, a file, or a folder of the user's is refused
    (exit 2) and left as it is."""
    if os.path.islink(folder):
        raise InputError(f"{folder}: is a symbolic link; the sweep keeps its shards in a folder "
                         "of its own: remove the link or choose another --out")  # fmt: skip
    try:
        folder.mkdir()
    except FileExistsError:
        if not folder.is_dir():
            raise InputError(
                f"{folder}: exists and is not a folder; the sweep keeps its shards "
                "there: move it away or choose another --out"
            ) from None
        if not ((folder / PARTS_MARKER).exists() or (folder / "manifest.json").exists()):
            raise InputError(f"{folder}: is a folder ffopt did not make (no {PARTS_MARKER}); "
                             "the sweep keeps its shards there: move it away or choose "
                             "another --out") from None  # fmt: skip
    except OSError as exc:
        raise InputError(f"{folder}: cannot create the shard folder ({exc.strerror})") from None
    marker = folder / PARTS_MARKER
    if not marker.exists():
        atomic_write_bytes(marker, lambda fh: fh.write(key.encode()))


def write_manifest(folder: Path, key: str, description: dict) -> None:
    body = json.dumps({"key": key, **description}, indent=2).encode()
    atomic_write_bytes(folder / "manifest.json", lambda fh: fh.write(body))


def _not_regular(path: Path, what: str) -> InputError:
    return InputError(f"{path}: is not a regular file (a link, FIFO, device or folder) where "
                      f"the sweep keeps {what}; remove it, or choose another --out")  # fmt: skip


def _regular(path: Path) -> bool | None:
    """None where nothing is at ``path``, else whether it is a regular file (not a link to
    one): what a shard folder may hold under ffopt's names.  A FIFO would block its reader
    forever, a link to /dev/zero feed it for ever."""
    try:
        return stat.S_ISREG(os.lstat(path).st_mode)
    except FileNotFoundError:
        return None


#: Largest manifest read: the sweep's config (at most 1 MiB of YAML) and a few numbers.
MAX_MANIFEST_BYTES = 1 << 22


def read_manifest(folder: Path) -> dict | None:
    path = folder / "manifest.json"
    regular = _regular(path)
    if regular is None:
        return None
    if not regular:
        raise _not_regular(path, "its manifest")
    try:
        with open(path, "rb") as fh:
            raw = fh.read(MAX_MANIFEST_BYTES + 1)
        manifest = json.loads(raw) if len(raw) <= MAX_MANIFEST_BYTES else None
    except (json.JSONDecodeError, UnicodeDecodeError, OSError):
        manifest = None
    if not isinstance(manifest, dict) or not isinstance(manifest.get("key"), str):
        raise InputError(f"{path}: not an ffopt sweep manifest; pass --force to start afresh")
    return manifest


def _digest(arrays: dict[str, np.ndarray]) -> str:
    import hashlib

    digest = hashlib.sha256()
    for name in sorted(arrays):
        value = np.ascontiguousarray(arrays[name])
        digest.update(f"{name}:{value.dtype.str}:{value.shape}".encode())
        digest.update(value.tobytes())
    return digest.hexdigest()


def write_shard(folder: Path, name: str, key: str, arrays: dict[str, np.ndarray]) -> None:
    """Commit one shard atomically (``.npz``): its key guards against mixing sweeps, its
    digest (SHA-256 of the arrays) against damage.  Killed writers' temporaries are not
    looked for here: the sweep removes them from the whole folder before its first commit
    (:func:`remove_stale_temporaries_in`)."""
    digest = np.array(_digest(arrays))
    atomic_write_bytes(folder / f"{name}.npz", lambda fh: np.savez(
        fh, key=np.array(key), digest=digest, **arrays), clean=False)  # fmt: skip


def read_shard(
    folder: Path, name: str, key: str, damaged: list[Path] | None = None,
    expected: dict[str, tuple[tuple, str]] | None = None,
) -> dict[str, np.ndarray] | None:  # fmt: skip
    """A committed shard with this key, or None when absent.  A damaged one (truncated,
    garbage, empty, a digest that does not match, arrays not of the ``expected`` shapes and
    dtype kinds, or not finite where the realization stayed finite) is removed, appended to
    ``damaged`` and reads as absent (recomputed)."""
    path = folder / f"{name}.npz"
    regular = _regular(path)
    if regular is None:
        return None
    if not regular:
        raise _not_regular(path, "a shard")
    try:
        with np.load(path, allow_pickle=False) as data:
            if not _headers_ok(data, expected):  # refused before a byte of data is read
                raise ValueError("not the arrays of this shard")
            stored = str(data["key"])
            digest = str(data["digest"]) if "digest" in data.files else None
            arrays = {k: data[k] for k in data.files if k not in ("key", "digest")}
    except Exception:  # truncated, garbage, empty: not a shard we can use
        arrays, stored, digest = None, key, None
    if arrays is not None and stored != key:
        raise InputError(f"{path}: belongs to a different sweep; pass --force to start afresh")
    if arrays is None or not _shard_ok(arrays, digest, expected):
        if damaged is not None:
            damaged.append(path)
        path.unlink(missing_ok=True)
        return None
    return arrays


#: Longest text a shard holds (its sweep's key and its digest: 64 hexadecimal digits each).
MAX_SHARD_TEXT = 256


def _headers_ok(data, expected: dict | None) -> bool:
    """Whether the arrays of the ``.npz`` ``data`` are, by their headers alone, what a shard
    holds: its key and digest short texts, and (``expected``) arrays of exactly these shapes
    and dtype kinds.  A compressed member may declare any size (a few KB of zeros can
    inflate to more memory than the machine has); the headers are read before any data."""
    headers = {}
    for member in data.zip.namelist():
        if not member.endswith(".npy"):
            return False
        with data.zip.open(member) as fp:
            version = np.lib.format.read_magic(fp)
            if version == (1, 0):
                shape, _, dtype = np.lib.format.read_array_header_1_0(fp)
            elif version == (2, 0):
                shape, _, dtype = np.lib.format.read_array_header_2_0(fp)
            else:
                return False
        headers[member[: -len(".npy")]] = (shape, dtype)
    for text in ("key", "digest"):
        shape, dtype = headers.pop(text, ((), np.dtype("U1")))
        if shape != () or dtype.kind != "U" or dtype.itemsize > 4 * MAX_SHARD_TEXT:
            return False
    if expected is None:
        return True
    return set(headers) == set(expected) and all(
        headers[name][0] == shape and headers[name][1].kind in kinds
        for name, (shape, kinds) in expected.items()
    )


def _shard_ok(arrays: dict, digest: str | None, expected: dict | None) -> bool:
    if digest is not None and digest != _digest(arrays):
        return False
    if expected is None:
        return True
    if set(arrays) != set(expected):
        return False
    for name, (shape, kinds) in expected.items():
        if arrays[name].shape != shape or arrays[name].dtype.kind not in kinds:
            return False
    ok = arrays["failed_at"] < 0  # what must be finite: the realizations that stayed finite
    return bool(np.all(np.isfinite(arrays["theta"][ok])) and
                np.all(np.isfinite(arrays["rms_error"][ok])))  # fmt: skip


def remove_shards(folder: Path) -> list[Path]:
    """Remove what the sweep put in its shard folder (shards, manifest, marker, temporaries)
    and the folder once empty; anything else is left, and returned (never deleted)."""
    if os.path.islink(folder) or not folder.is_dir():
        return []
    left = []
    for item in folder.iterdir():
        ours = item.name in ("manifest.json", PARTS_MARKER) or (
            item.suffix in (".npz", ".tmp") and item.is_file() and not item.is_symlink()
        )
        if ours:
            with contextlib.suppress(FileNotFoundError):
                item.unlink()
        else:
            left.append(item)
    if not left:
        with contextlib.suppress(OSError):
            folder.rmdir()
    return left


def write_sweep(path: Path, outcome, force: bool = False) -> dict:
    """Write a sweep result (:func:`sweep_groups`) atomically; returns what it wrote (the
    content :func:`read_groups` reads back, for ``Sweep.from_groups``)."""
    groups = sweep_groups(outcome)
    write_groups(path, groups, force)
    return groups
