"""A dependency-free bracketing root finder (keeps scipy off the start-up path)."""

from __future__ import annotations

from collections.abc import Callable


def bisect(f: Callable[[float], float], lo: float, hi: float, iterations: int = 200) -> float:
    """Root of ``f`` in ``[lo, hi]`` where ``f(lo)`` and ``f(hi)`` differ in sign.

    Plain bisection to the last representable digit: robust, and at ~60 halvings for a double
    interval fast enough for the handful of roots a run needs.
    """
    f_lo = f(lo)
    if f_lo == 0.0:
        return lo
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            break
        f_mid = f(mid)
        if f_mid == 0.0:
            return mid
        if (f_mid < 0.0) == (f_lo < 0.0):
            lo, f_lo = mid, f_mid
        else:
            hi = mid
    return 0.5 * (lo + hi)
