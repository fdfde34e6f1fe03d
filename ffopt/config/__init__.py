"""The config: YAML in, validated pydantic models, the core :class:`Experiment` out.

The only package that touches pydantic and yaml.  Every problem is reported as one line
``file:line: dotted.path: message`` (``--set dotted.path: message`` for command-line
overrides) and raised as a single :class:`~ffopt.errors.InputError` (exit status 2).

* :mod:`ffopt.config.models` -- the models; each maps itself to the core (``to_core``)
* :mod:`ffopt.config.yaml_source` -- the YAML loader and the path-to-line map
* :mod:`ffopt.config.overrides` -- ``--set dotted.key=value``
* here -- loading, locating every problem at its line, dumping the resolved config

Reading a stored config (:func:`parse_resolved`, :func:`format_yaml`) needs only yaml: the
models load on the first validation.
"""

from __future__ import annotations

import os
import stat
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml
from pydantic import ValidationError

from ffopt.config.overrides import apply_overrides, dotted
from ffopt.config.yaml_source import (
    MAX_BYTES,
    ConfigTooLarge,
    format_yaml,
    parse_document,
    parse_yaml,
)
from ffopt.errors import InputError

if TYPE_CHECKING:
    from ffopt.config.models import Config
    from ffopt.simulation.experiment import Experiment

__all__ = [
    "Config",
    "build_experiment",
    "config_from_mapping",
    "config_from_text",
    "configs_for_values",
    "dump_config",
    "for_noise_sweep",
    "format_yaml",
    "json_schema",
    "load_config",
    "parse_resolved",
]

#: Keys that select the member of a discriminated union.
_TAGS = ("kind", "mode")


def _data_path(data: Any, loc: tuple) -> tuple:
    """Turn a pydantic error location into a path in the data.

    A discriminated union puts the tag (the ``kind`` or ``mode`` value) into the location
    right after the union's own key; it is dropped here.
    """
    path: list = []
    cur = data
    for item in loc:
        tag = next((t for t in _TAGS if isinstance(cur, dict) and cur.get(t) == item), None)
        if tag is not None and isinstance(item, str):
            cur = dict(cur, **{tag: None})  # the tag, once
            continue
        if isinstance(cur, dict):
            path.append(item)
            cur = cur.get(item)
        elif isinstance(cur, list) and isinstance(item, int) and 0 <= item < len(cur):
            path.append(item)
            cur = cur[item]
        elif cur is None and not path:
            path.append(item)
    return tuple(path)


def _model_at(data: Any, path: tuple):
    """The config model that validates the mapping at ``path`` of ``data`` (a union resolved
    by the tag the data gives), or None."""
    import typing

    from ffopt.config.models import config_model

    model: Any = config_model()
    cur: Any = data
    for item in path:
        if isinstance(item, int):  # a list's entry: the list's item model
            cur = cur[item] if isinstance(cur, list) and item < len(cur) else None
            continue
        field = getattr(model, "model_fields", {}).get(item)
        if field is None:
            return None
        cur = cur.get(item) if isinstance(cur, dict) else None
        model = _member(field.annotation, cur, typing)
        if model is None:
            return None
    return model


def _member(annotation: Any, value: Any, typing) -> Any:
    """The model an annotation validates ``value`` with: the model itself, the item model of a
    list, or the union member whose tag the value names."""
    args = [a for a in typing.get_args(annotation) if a is not type(None)]
    if typing.get_origin(annotation) is typing.Annotated:
        return _member(args[0], value, typing)
    if hasattr(annotation, "model_fields"):
        return annotation
    if typing.get_origin(annotation) is list and args:
        return _member(args[0], value[0] if isinstance(value, list) and value else None, typing)
    for arg in args:  # a union: the member whose tag matches, else the only model in it
        model = _member(arg, value, typing)
        if model is None:
            continue
        tags = [t for t in _TAGS if t in model.model_fields]
        if not tags or not isinstance(value, dict):
            return model if len(args) == 1 else None
        literal = typing.get_args(model.model_fields[tags[0]].annotation)
        if value.get(tags[0]) in literal:
            return model
    return None


def _message(data: Any, path: tuple, err: dict) -> str:
    """Pydantic's message, made specific where it is generic: an unknown key says which it may
    have meant, a missing one what to give."""
    if err["type"] == "extra_forbidden" and len(path) >= 1:
        import difflib

        parent: Any = data
        for item in path[:-1]:
            parent = parent[item] if isinstance(parent, dict | list) else None
        model = _model_at(data, path[:-1])
        allowed = list(getattr(model, "model_fields", {}))
        close = difflib.get_close_matches(str(path[-1]), allowed, n=1, cutoff=0.75)
        hint = f"; did you mean {close[0]}?" if close else ""
        if isinstance(parent, dict):
            tag = next((t for t in _TAGS if isinstance(parent.get(t), str)), None)
            if tag is not None:
                return f"is not a setting of {tag} {parent[tag]!r}{hint}"
        return f"unknown key{hint}"
    if err["type"] == "missing" and path:
        model = _model_at(data, path[:-1])
        field = getattr(model, "model_fields", {}).get(path[-1])
        if field is not None and field.description:
            return f"Field required: give {field.description}"
    return err["msg"].removeprefix("Value error, ")


#: Seconds a config that is a pipe gets to deliver all of itself: ``ffopt run <(make-config)``
#: delivers at once, a named FIFO nobody writes to (or a writer that stalls) would block the
#: command for ever.
PIPE_WAIT = 10.0


def _read_pipe(path: Path) -> bytes:
    """At most ``MAX_BYTES + 1`` bytes of the FIFO ``path``, all within :data:`PIPE_WAIT`."""
    import select
    import time

    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)  # opens at once, writer or not
    try:
        deadline = time.monotonic() + PIPE_WAIT
        chunks, size = [], 0
        while size <= MAX_BYTES:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([fd], [], [], left)[0]:
                raise InputError(f"{path}: a pipe that delivered no complete config within "
                                 f"{PIPE_WAIT:g} s (nothing writes to it, or the writer "
                                 "stalled)")  # fmt: skip
            try:
                chunk = os.read(fd, MAX_BYTES + 1 - size)
            except BlockingIOError:  # woken without data: wait again
                continue
            if not chunk:  # the writer closed it
                break
            chunks.append(chunk)
            size += len(chunk)
        return b"".join(chunks)
    finally:
        os.close(fd)


def load_config(path: str | Path, overrides: list[str] | None = None) -> Config:
    """Read, override and validate a config file; all problems in one :class:`InputError`.

    A pipe is read too (``ffopt run <(make-config)``), within :data:`PIPE_WAIT` seconds."""
    path = Path(path)
    try:
        if stat.S_ISFIFO(os.stat(path).st_mode):
            raw = _read_pipe(path)
        else:
            with open(path, "rb") as fh:  # at most one byte past the bound: /dev/zero ends here
                raw = fh.read(MAX_BYTES + 1)
    except FileNotFoundError:
        raise InputError(f"{path}: file not found") from None
    except (IsADirectoryError, PermissionError, OSError) as exc:
        raise InputError(f"{path}: cannot read ({exc.__class__.__name__})") from None
    if len(raw) > MAX_BYTES:
        raise InputError(f"{path}: larger than {MAX_BYTES // 1024} KiB; a config is a page of "
                         "YAML")  # fmt: skip
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a UTF-8 text file") from None
    return config_from_text(text, str(path), overrides or [])


def config_from_text(text: str, source: str, overrides: list[str] | None = None) -> Config:
    """Validate YAML ``text`` (``source`` names it in messages)."""
    data, lines = _parsed(text, source)
    return _validated(data, lines, source, overrides or [])


def _parsed(text: str, source: str) -> tuple[Any, dict]:
    try:
        return parse_document(text)
    except ConfigTooLarge as exc:
        raise InputError(f"{source}: {exc}") from None
    except RecursionError:
        raise InputError(f"{source}: nested too deeply") from None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = mark.line + 1 if mark else 0
        raise InputError(f"{source}:{line}: (yaml): {exc.problem or exc}") from None
    except yaml.YAMLError as exc:
        raise InputError(f"{source}: (yaml): {exc}") from None


def _plain_data(value: Any) -> Any:
    """numpy scalars and arrays (as a notebook hands them over) as plain numbers and lists."""
    if isinstance(value, np.generic | np.ndarray):
        return value.tolist()
    if isinstance(value, dict):
        return {k: _plain_data(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain_data(v) for v in value]
    return value


def config_from_mapping(data: Any, source: str = "<mapping>",
                        overrides: list[str] | None = None) -> Config:  # fmt: skip
    """Validate a config given as plain data (a dict as YAML would load it, e.g. a notebook's
    own or ``Config.model_dump()``); problems are named ``source: dotted.path: message``."""
    if not isinstance(data, dict):
        raise InputError(f"{source}: a config is a mapping, not {type(data).__name__}")
    try:  # a mapping nested too deeply or containing itself ends in RecursionError
        text = yaml.safe_dump(_plain_data(data), sort_keys=False)
    except (yaml.YAMLError, RecursionError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else exc.__class__.__name__
        raise InputError(f"{source}: not plain data (numbers, text, lists, mappings): "
                         f"{first}") from None  # fmt: skip
    data, _ = _parsed(text, source)  # the same bounds as a file (size, depth)
    return _validated(data, {}, source, overrides or [])


def _validated(data: Any, lines: dict, source: str, overrides: list[str]) -> Config:
    """Apply ``overrides``, validate; every problem located at its line (or ``--set``)."""
    if not isinstance(data, dict):
        what = (
            "empty" if data is None else f"a {type(data).__name__}, not a mapping of keys to values"
        )
        raise InputError(f"{source}: the config is {what}")
    data, touched = apply_overrides(data, overrides)

    def where(path: tuple, message: str) -> str:
        below = [t for t in touched if t[: len(path)] == path] if path else []
        if len(below) == 1:  # the one --set key under the part that is wrong
            return f"--set {dotted(below[0])}: {message}"
        if below or any(path[:n] in touched for n in range(1, len(path) + 1)):
            return f"--set {dotted(path)}: {message}"
        for n in range(len(path), -1, -1):
            if path[:n] in lines:
                return f"{source}:{lines[path[:n]]}: {dotted(path)}: {message}"
        return f"{source}: {dotted(path)}: {message}"

    def fail(messages: list[str]):
        raise InputError(messages[0], lines=messages)

    from ffopt.config.models import config_model
    from ffopt.simulation.experiment import input_problems

    try:
        cfg = config_model().model_validate(data)
    except ValidationError as exc:
        messages = []
        for err in exc.errors():
            p = _data_path(data, tuple(err["loc"]))
            messages.append(where(p, _message(data, p, err)))
        fail(messages)
    problems = cfg.problems()
    if problems:
        fail([where(p, m) for p, m in problems])
    problems = input_problems(cfg.to_core())
    if problems:
        fail([where(p, m) for p, m in problems])
    return cfg


def _value_at(cfg: Config, key: str, text: str):
    """The validated value at dotted ``key`` of ``cfg`` (as dumped), else ``text`` parsed."""
    cur: Any = cfg.model_dump(mode="json")
    for part in key.split("."):
        if isinstance(cur, list) and part.isdigit() and int(part) < len(cur):
            cur = cur[int(part)]
        elif isinstance(cur, dict) and part in cur:
            cur = cur[part]
        else:
            return parse_yaml(text)
    return cur


def configs_for_values(
    load: Callable[[list[str]], Config], key: str, texts: list[str]
) -> list[tuple[Config, Any]]:
    """The config of each point of a parameter sweep: ``load([f"{key}={text}"])``, i.e. the
    base config with its overrides and then ``key=text``; returns (config, the validated value
    at ``key``) per text.

    Every problem names the key and the value (exit status 2); values that validate to the
    same setting (``1`` and ``1.0``) are refused.
    """
    key = key.strip()
    if not key or any(not part for part in key.split(".")):
        raise InputError(f"KEY: {key!r} is not a dotted config key (e.g. estimator.forgetting)")
    out = []
    for text in texts:
        try:
            cfg = load([f"{key}={text}"])
        except InputError as exc:
            here = f"{key} = {text} (--values)"
            lines = [line.replace(f"--set {key}", here) for line in exc.lines]
            raise InputError(lines[0], lines=lines) from None
        out.append((cfg, _value_at(cfg, key, text)))
    seen = [repr(value) for _, value in out]
    if len(set(seen)) != len(seen):
        raise InputError(f"--values: two values of {key} are the same setting ({', '.join(texts)})")
    return out


def build_experiment(cfg: Config) -> Experiment:
    """The core experiment described by a validated config."""
    return cfg.to_core()


def for_noise_sweep(cfg: Config) -> Config:
    """The config a noise sweep runs and stores: ``noise.variance`` is replaced by each level,
    so it is set to 0 (and no longer decides whether committed shards can be resumed)."""
    return cfg.model_copy(update={"noise": cfg.noise.model_copy(update={"variance": 0.0})})


def dump_config(cfg: Config) -> str:
    """The resolved config as YAML: loading it back reproduces the same run."""
    data = cfg.model_dump(mode="json", exclude_none=True)
    plant = data["plant"]
    if "changes" in plant:  # after the plant's own fields, as written
        plant["changes"] = plant.pop("changes")
    return yaml.safe_dump(data, sort_keys=False)


def parse_resolved(text: str) -> dict:
    """A resolved config stored in a result file, as plain data (no validation); ValueError if
    it is not a mapping or not YAML at all."""
    try:
        data = parse_yaml(text)
    except (yaml.YAMLError, ConfigTooLarge, RecursionError) as exc:
        raise ValueError(
            f"the stored config is not readable YAML ({exc.__class__.__name__})"
        ) from None
    if not isinstance(data, dict):
        raise ValueError("the stored config is not a mapping")
    missing = [key for key in RESOLVED_KEYS if key not in data]
    if missing:
        raise ValueError(f"the stored config lacks {', '.join(missing)}")
    noise = data["noise"]
    if not isinstance(noise, dict) or not isinstance(noise.get("variance"), int | float):
        raise ValueError("the stored config's noise.variance is not a number")
    return data


#: Keys every resolved config holds (each part of the loop is always written out).
RESOLVED_KEYS = ("name", "sample_time", "tasks", "plant", "feedback", "feedforward",
                 "reference", "noise", "estimator")  # fmt: skip


def json_schema() -> dict:
    from ffopt.config.models import config_model

    return config_model().model_json_schema()


def __getattr__(name: str):
    """``Config`` on first use: the models (pydantic, the estimator registry and its compiled
    drivers) load only when a config is validated, not when a stored one is read."""
    if name == "Config":
        from ffopt.config.models import Config

        return Config
    raise AttributeError(f"module 'ffopt.config' has no attribute {name!r}")
