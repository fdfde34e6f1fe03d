"""``--set dotted.key=value`` overrides, applied to the parsed YAML before validation."""

from __future__ import annotations

from typing import Any

import yaml

from ffopt.config.yaml_source import parse_yaml
from ffopt.errors import InputError


def dotted(path: tuple) -> str:
    return ".".join(str(p) for p in path) if path else "(top level)"


def apply_overrides(data: Any, overrides: list[str]) -> tuple[dict, set[tuple]]:
    """Apply ``dotted.key=value`` overrides (value parsed as YAML); returns the paths set."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise InputError("the config must be a mapping of keys to values")
    touched: set[tuple] = set()
    for item in overrides:
        key, sep, raw = item.partition("=")
        if not sep:
            raise InputError(f"--set {item}: expected dotted.key=value")
        if not key.strip():
            raise InputError(f"--set {item}: empty key (expected dotted.key=value)")
        parts = key.strip().split(".")
        if any(not part for part in parts):
            raise InputError(f"--set {item}: empty key segment in {key.strip()!r}")
        try:
            value = parse_yaml(raw)
        except yaml.MarkedYAMLError as exc:
            raise InputError(f"--set {key}: value is not valid YAML ({exc.problem})") from None
        except (yaml.YAMLError, ValueError, RecursionError) as exc:
            message = str(exc).splitlines()[0] if str(exc) else exc.__class__.__name__
            raise InputError(f"--set {key}: value is not valid YAML ({message})") from None
        cur: Any = data
        path: list = []
        for part in parts[:-1]:
            index: Any = int(part) if isinstance(cur, list) and part.isdigit() else part
            path.append(index)
            if isinstance(cur, dict):
                cur = cur.setdefault(index, {})
            elif isinstance(cur, list) and isinstance(index, int) and index < len(cur):
                cur = cur[index]
            else:
                raise InputError(f"--set {key}: {dotted(tuple(path))} is not a mapping")
            if cur is None:
                raise InputError(f"--set {key}: {dotted(tuple(path))} is empty")
        last: Any = parts[-1]
        if isinstance(cur, list) and last.isdigit():
            if int(last) >= len(cur):
                where = dotted(tuple(path))
                raise InputError(f"--set {key}: index {last} is out of range ({where} "
                                 f"has {len(cur)} item{'s' if len(cur) != 1 else ''})")  # fmt: skip
            cur[int(last)] = value
            last = int(last)
        elif isinstance(cur, dict):
            cur[last] = value
        else:
            raise InputError(f"--set {key}: {dotted(tuple(path))} is not a mapping")
        touched.add((*path, last))
    return data, touched
