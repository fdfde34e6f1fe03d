"""Stage 1 for a fixed plant and for a plant that changes during the run.

A fixed plant reaches the kernel as tuples (``LoopCoefficients.plant_num``/``plant_den``):
every filter loop has a compile-time length.  A plant with changes reaches it as the driver
argument ``changes = (num, den, starts)``: ``num`` (n_plants, n_b) and ``den`` (n_plants, n_a),
zero-padded, and ``starts`` (n_plants,) int64, the first sample of each plant
(``starts[0] == 0``); without changes the argument is None, and the compiler drops the
switching branch (it prunes branches on an argument that is None).  Two things that do not
work, for the next person: the data as a field of a named tuple is not pruned, and a
``numba.extending.overload`` chosen by type and inlined miscompiled the stage inlined after it
(numba 0.6x: ``u_fb`` stayed zero), while the same overload not inlined doubled the one-lane
time per sample.

The switching plant is the difference equation with switching coefficients: from sample
``plant_starts[p]`` on, ``y0(k) = sum_i b_p[i] u(k - i) - sum_i a_p[i] y0(k - i)``, over the
same past inputs and outputs.  The plant's memory (its past inputs and outputs, hence the
position and its recent history) carries over unchanged: the position does not jump
(docs/theory.md §1).  :func:`switching_plant_response` is the plain reference twin.
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True, error_model="numpy", inline="always")
def plant_and_measure(n_lanes, c, d, s, k, m, now, changes):
    """Stage 1: plant output, measurement (eq. 25) and feedback error, every lane.

    ``changes`` is None for a fixed plant (``c.plant_num``/``c.plant_den``), else the tuple
    ``(num, den, starts)`` of :mod:`ffopt.kernel.plant`.  It is a driver argument, so the test
    ``changes is None`` is decided when the driver is compiled and the branch not taken is
    removed: a run without changes compiles to the code it had before changes existed.
    """
    mask = d.mask
    rs = d.r_shaped[k]
    scale = d.noise_scale
    if changes is None:
        for r in range(n_lanes):
            acc = 0.0
            for i in range(1, len(c.plant_num)):  # strictly proper: u(k) is not used
                acc += c.plant_num[i] * s.u[(m - i) & mask, r]
            for i in range(1, len(c.plant_den)):
                acc -= c.plant_den[i] * s.y0[(m - i) & mask, r]
            s.y0[now, r] = acc
            ym = acc + scale * d.noise[k, r]
            s.y_m[now, r] = ym
            s.e_fb[now, r] = rs - ym
    else:
        num, den, starts = changes
        p = 0  # the plant in force at sample k: the last start at or before k
        while p + 1 < starts.size and starts[p + 1] <= k:
            p += 1
        for r in range(n_lanes):
            acc = 0.0
            for i in range(1, num.shape[1]):
                acc += num[p, i] * s.u[(m - i) & mask, r]
            for i in range(1, den.shape[1]):
                acc -= den[p, i] * s.y0[(m - i) & mask, r]
            s.y0[now, r] = acc
            ym = acc + scale * d.noise[k, r]
            s.y_m[now, r] = ym
            s.e_fb[now, r] = rs - ym


def switching_plant_response(
    num: np.ndarray, den: np.ndarray, starts: np.ndarray, u: np.ndarray
) -> np.ndarray:
    """Plain twin: the output of the switching plant driven by ``u`` (N,) from rest.

    ``num`` (n_plants, n_b), ``den`` (n_plants, n_a) with ``den[:, 0] == 1`` and
    ``num[:, 0] == 0``; ``starts`` (n_plants,) the first sample of each plant.  Sums run from
    the first index up, as in the kernel, so the two agree to the last bit.
    """
    n = u.size
    y0 = np.zeros(n)
    for k in range(n):
        p = int(np.searchsorted(starts, k, side="right")) - 1
        acc = 0.0
        for i in range(1, num.shape[1]):
            acc += num[p, i] * (u[k - i] if k >= i else 0.0)
        for i in range(1, den.shape[1]):
            acc -= den[p, i] * (y0[k - i] if k >= i else 0.0)
        y0[k] = acc
    return y0
