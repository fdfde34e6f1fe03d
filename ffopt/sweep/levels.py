"""Swept values from the command line: noise levels (``a,b,c`` or ``start:stop:count``,
log-spaced) and the values of any config key (``a,b,c`` or ``lo:hi:n``, ``--log``)."""

from __future__ import annotations

import math

import numpy as np

from ffopt.errors import InputError

#: More levels than this is a typo, not a sweep (the manifest lists every level).
MAX_LEVELS = 100_000
#: A parameter sweep prepares (discretises, analyses) one loop per value: at most this many.
MAX_VALUES = 1000


def _number(text: str, option: str = "--levels", variance: bool = True) -> float:
    """A finite number from ``option`` (a variance: also >= 0); InputError naming it."""
    try:
        value = float(text)
    except ValueError:
        raise InputError(f"{option}: {text!r} is not a number") from None
    if not math.isfinite(value) or (variance and value < 0):
        raise InputError(f"{option}: {text!r} must be " +
                         ("a finite variance >= 0" if variance else "finite"))  # fmt: skip
    return value


def parse_levels(spec: str) -> np.ndarray:
    """``1e-15,1e-14`` (a list) or ``1e-15:1e-11:9`` (9 log-spaced values, ends included)."""
    spec = spec.strip()
    if not spec:
        raise InputError("--levels: empty")
    if ":" in spec:
        parts = spec.split(":")
        if len(parts) != 3:
            raise InputError(f"--levels: {spec!r}: expected start:stop:count")
        start, stop = _number(parts[0]), _number(parts[1])
        try:
            count = int(parts[2])
        except ValueError:
            raise InputError(f"--levels: count {parts[2]!r} is not an integer") from None
        if count < 1:
            raise InputError("--levels: count must be at least 1")
        if count > MAX_LEVELS:
            raise InputError(f"--levels: {count} levels; at most {MAX_LEVELS} in one sweep")
        if start <= 0 or stop <= 0:
            raise InputError("--levels: log-spaced levels need start > 0 and stop > 0")
        levels = np.geomspace(start, stop, count)
    else:
        items = spec.split(",")
        if len(items) > MAX_LEVELS:
            raise InputError(f"--levels: {len(items)} levels; at most {MAX_LEVELS} in one sweep")
        levels = np.array([_number(p) for p in items])
    if len(set(levels.tolist())) != levels.size:  # (np.unique would import numpy.ma: 40 ms)
        raise InputError("--levels: levels must be distinct")
    return levels


def _items(spec: str) -> list[str]:
    """The items of ``--values``: a YAML flow sequence (``[{mode: online}, {mode: batch,
    method: iv}]``, items may be mappings or lists), or items separated by the commas that are
    not inside brackets or braces (``{mode: online},{mode: batch, method: iv}``), each item's
    text as written."""
    body = (
        spec[1:-1] if spec.startswith("[") and spec.endswith("]") and _is_sequence(spec) else spec
    )
    items, depth, start = [], 0, 0
    for i, ch in enumerate(body):
        if ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
            if depth < 0:
                raise InputError(f"--values: {spec!r}: a closing {ch!r} without its opening one")
        elif ch == "," and depth == 0:
            items.append(body[start:i].strip())
            start = i + 1
    if depth != 0:
        raise InputError(f"--values: {spec!r}: a bracket or brace is not closed")
    items.append(body[start:].strip())
    return items


def _is_sequence(spec: str) -> bool:
    """Whether ``[...]`` is one sequence of values (``[1, 2]``), not a first list item
    followed by more (``[1, 2],[3, 4]``: the bracket closes before the end)."""
    depth = 0
    for i, ch in enumerate(spec):
        depth += ch in "[{"
        depth -= ch in "]}"
        if depth == 0:
            return i == len(spec) - 1
    return False


def parse_values(spec: str, log: bool = False) -> list[str]:
    """The values of a parameter sweep as YAML texts, one per point: ``0.99,0.995,1`` (each
    item as written: numbers, or words such as ``always,moving``) or ``lo:hi:n`` (n values
    from lo to hi, ends included, evenly spaced or with ``log`` log-spaced; integers where
    lo and hi are written as integers and every value is whole); a YAML flow sequence
    ``[a, {b: 1}, [c, d]]`` whose items may be mappings or lists (:func:`_items`)."""
    spec = spec.strip()
    if not spec:
        raise InputError("--values: empty")
    if ":" in spec and "," not in spec and not spec.startswith(("{", "[")):
        parts = spec.split(":")
        if len(parts) != 3:
            raise InputError(f"--values: {spec!r}: expected lo:hi:n or a list a,b,c")
        lo, hi = (_number(p, "--values", variance=False) for p in parts[:2])
        try:
            count = int(parts[2])
        except ValueError:
            raise InputError(f"--values: count {parts[2]!r} is not an integer") from None
        if not 1 <= count <= MAX_VALUES:
            raise InputError(f"--values: count must be between 1 and {MAX_VALUES}")
        if log and (lo <= 0 or hi <= 0):
            raise InputError("--values: --log needs lo > 0 and hi > 0")
        values = np.geomspace(lo, hi, count) if log else np.linspace(lo, hi, count)
        whole = all(p.strip().lstrip("+-").isdigit() for p in parts[:2])
        if whole and np.all(values == np.round(values)):
            texts = [str(int(v)) for v in values]
        else:
            texts = [repr(float(v)) for v in values]
    else:
        if log:
            raise InputError("--log: only with a range lo:hi:n")
        texts = _items(spec)
        if len(texts) > MAX_VALUES:
            raise InputError(f"--values: {len(texts)} values; at most {MAX_VALUES} in one sweep "
                             "(each value is a loop of its own)")  # fmt: skip
        if any(not t for t in texts):
            raise InputError(f"--values: {spec!r} has an empty item")
    if len(set(texts)) != len(texts):
        raise InputError("--values: values must be distinct")
    return texts
