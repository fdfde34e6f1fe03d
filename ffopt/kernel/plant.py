"""Stage 1 for a fixed plant and for a plant that changes during the run.

A fixed plant reaches the kernel as tuples (``LoopCoefficients.plant_num``/``plant_den``,
``plant_starts == ()``): every filter loop has a compile-time length, as before plants could
change.  A plant with changes reaches it as arrays: ``plant_num`` (n_plants, n_b) and
``plant_den`` (n_plants, n_a), zero-padded, and ``plant_starts`` (n_plants,) int64, the first
sample of each plant (``plant_starts[0] == 0``).  :func:`plant_and_measure` is one name with two
implementations chosen by these types when the driver is compiled, so a run without changes
compiles to exactly the code it had before, and no driver needs a branch.

The switching plant is the difference equation with switching coefficients: from sample
``plant_starts[p]`` on, ``y0(k) = sum_i b_p[i] u(k - i) - sum_i a_p[i] y0(k - i)``, over the
same past inputs and outputs.  The plant's memory (its past inputs and outputs, hence the
position and its recent history) carries over unchanged: the position does not jump
(docs/theory.md §1).  :func:`switching_plant_response` is the plain reference twin.
"""

from __future__ import annotations

import numpy as np
from numba import types
from numba.extending import overload


def plant_and_measure(n_lanes, c, d, s, k, m, now):
    """Stage 1: plant output, measurement (eq. 25) and feedback error, every lane.

    Compiled into the drivers only; :func:`_plant_and_measure` picks the implementation from
    the type of ``c.plant_num`` (tuple: fixed plant, array: switching plant).
    """
    raise NotImplementedError("plant_and_measure is compiled into the kernel's drivers only")


def _field_type(named_tuple, name):
    return named_tuple.types[named_tuple.fields.index(name)]


@overload(plant_and_measure)
def _plant_and_measure(n_lanes, c, d, s, k, m, now):
    if isinstance(_field_type(c, "plant_num"), types.BaseTuple):

        def fixed(n_lanes, c, d, s, k, m, now):
            mask = d.mask
            rs = d.r_shaped[k]
            scale = d.noise_scale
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

        return fixed

    def switching(n_lanes, c, d, s, k, m, now):
        mask = d.mask
        rs = d.r_shaped[k]
        scale = d.noise_scale
        starts = c.plant_starts
        p = 0  # the plant in force at sample k: the last start at or before k
        while p + 1 < starts.size and starts[p + 1] <= k:
            p += 1
        num = c.plant_num
        den = c.plant_den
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

    return switching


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
