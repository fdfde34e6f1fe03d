"""Noise levels from the command line: ``a,b,c`` or ``start:stop:count`` (log-spaced)."""

from __future__ import annotations

import math

import numpy as np

from ffopt.errors import InputError

#: More levels than this is a typo, not a sweep (the manifest lists every level).
MAX_LEVELS = 100_000


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise InputError(f"--levels: {text!r} is not a number") from None
    if not math.isfinite(value) or value < 0:
        raise InputError(f"--levels: {text!r} must be a finite variance >= 0")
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
    if np.unique(levels).size != levels.size:
        raise InputError("--levels: levels must be distinct")
    return levels
