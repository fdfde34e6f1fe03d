"""Stage 1 for a fixed plant and for a plant that changes during the run.

A fixed plant reaches the kernel as its delta state space, tuples in ``LoopCoefficients``
(``plant_input``, ``plant_output``; ``delta`` as ``Drive.plant_delta``): every loop has a
compile-time length.
A plant with changes reaches it as the driver argument ``changes = (delta, b, c, starts)``:
``delta`` (n_plants, n, n), ``b`` and ``c`` (n_plants, n), zero-padded to the largest order,
and ``starts`` (n_plants,) int64, the first sample of each plant (``starts[0] == 0``); without
changes the argument is None, and the compiler drops the switching branch (it prunes branches
on an argument that is None).  Two things that do not work, for the next person: the data as a
field of a named tuple is not pruned, and a ``numba.extending.overload`` chosen by type and
inlined miscompiled the stage inlined after it (numba 0.6x: ``u_fb`` stayed zero), while the
same overload not inlined doubled the one-lane time per sample.

The switching plant is the state space with switching matrices: from sample ``starts[p]`` on,
``x(k) = x(k-1) + delta_p x(k-1) + b_p u(k-1)`` and ``y0(k) = c_p x(k)``.  The state carries
over unchanged (position and velocity of a rigid body, each mode's coordinates of a flexible
plant): the position does not jump, and the force applied before the change acted on the old
plant (docs/theory.md §1).  Up to the first change the arithmetic is that of the fixed plant,
bit for bit.  :func:`switching_plant_response` is the plain reference twin.
"""

from __future__ import annotations

import numba as nb
import numpy as np

#: Up to this order a state update is one pass over the lanes with its rows unrolled inside
#: (fastest for the paper's 2 + 2 states); above it, one pass per row, which the compiler
#: vectorises over the lanes (the wafer stage's 6 + 6 states at 64 lanes: 17 against 39 ns per
#: sample-step).  The choice is a compile-time constant (the tuples' lengths).
FUSED_ORDER = 2


@nb.njit(cache=True, error_model="numpy", inline="always")
def plant_and_measure(n_lanes, c, d, s, k, m, now, changes):
    """Stage 1: plant output, measurement (eq. 25) and feedback error, every lane.

    A fixed plant is the delta state space of ``c`` and ``d.plant_delta`` with state
    ``s.plant_state`` (n_x, R): first the state moves on with ``u(k-1)``, then
    ``y0(k) = c_p x(k)`` (strictly proper).  The controller's state moves on here too, with
    ``e_fb(k-1)``.  ``changes`` is
    None for a fixed plant, else the tuple ``(num, den, starts)`` of
    :mod:`ffopt.kernel.plant`.  It is a driver argument, so the test ``changes is None`` is
    decided when the driver is compiled and the branch not taken is removed.
    """
    mask = d.mask
    rs = d.r_shaped[k]
    scale = d.noise_scale
    prev = (m - 1) & mask
    # the controller's state: x_c(k) = x_c(k-1) + delta_c x_c(k-1) + b_c e_fb(k-1)  (stage 2's)
    gain = c.feedback_input
    if len(gain) <= FUSED_ORDER:  # one pass over the lanes, the rows unrolled inside
        for r in range(n_lanes):
            e = s.e_fb[prev, r]
            for i in range(len(gain)):
                acc = gain[i] * e
                for j in range(len(gain)):
                    acc += d.feedback_delta[i, j] * s.feedback_state[j, r]
                s.increment[i, r] = acc
            for i in range(len(gain)):
                s.feedback_state[i, r] += s.increment[i, r]
    else:  # one pass per row: vectorised over the lanes
        for i in range(len(gain)):
            bi = gain[i]
            for r in range(n_lanes):
                acc = bi * s.e_fb[prev, r]
                for j in range(len(gain)):
                    acc += d.feedback_delta[i, j] * s.feedback_state[j, r]
                s.increment[i, r] = acc
        for i in range(len(gain)):
            for r in range(n_lanes):
                s.feedback_state[i, r] += s.increment[i, r]
    if changes is None:
        # x_p += delta_p x_p + b_p u(k-1), the increment summed first and added to the state
        # last (the delta form keeps the digits of A_d - I: ffopt.statespace).  Written here and
        # read as fields of s at every use: a helper stage called in this branch (or the arrays
        # bound to local names) left the whole Signals tuple reference-counted every sample
        # (NRT_incref/decref were 62 % of the time: 217 against 29 ns per sample, one lane)
        gain = c.plant_input
        if len(gain) <= FUSED_ORDER:
            for r in range(n_lanes):
                u = s.u[prev, r]
                for i in range(len(gain)):
                    acc = gain[i] * u
                    for j in range(len(gain)):
                        acc += d.plant_delta[i, j] * s.plant_state[j, r]
                    s.increment[i, r] = acc
                for i in range(len(gain)):
                    s.plant_state[i, r] += s.increment[i, r]
        else:
            for i in range(len(gain)):
                bi = gain[i]
                for r in range(n_lanes):
                    acc = bi * s.u[prev, r]
                    for j in range(len(gain)):
                        acc += d.plant_delta[i, j] * s.plant_state[j, r]
                    s.increment[i, r] = acc
            for i in range(len(gain)):
                for r in range(n_lanes):
                    s.plant_state[i, r] += s.increment[i, r]
        out = c.plant_output
        for r in range(n_lanes):
            acc = 0.0
            for i in range(len(out)):
                acc += out[i] * s.plant_state[i, r]
            s.y0[now, r] = acc
            ym = acc + scale * d.noise[k, r]
            s.y_m[now, r] = ym
            s.e_fb[now, r] = rs - ym
    else:
        delta, b_p, out, starts = changes
        p = 0  # the plant in force at sample k: the last start at or before k (u(k-1) acts on it)
        while p + 1 < starts.size and starts[p + 1] <= k - 1:
            p += 1
        n = b_p.shape[1]
        for i in range(n):
            for r in range(n_lanes):
                s.increment[i, r] = b_p[p, i] * s.u[prev, r]
            for j in range(n):
                for r in range(n_lanes):
                    s.increment[i, r] += delta[p, i, j] * s.plant_state[j, r]
        for i in range(n):
            for r in range(n_lanes):
                s.plant_state[i, r] += s.increment[i, r]
        q = p if p + 1 >= starts.size or starts[p + 1] > k else p + 1  # output map at k
        for r in range(n_lanes):
            acc = 0.0
            for i in range(n):
                acc += out[q, i] * s.plant_state[i, r]
            s.y0[now, r] = acc
            ym = acc + scale * d.noise[k, r]
            s.y_m[now, r] = ym
            s.e_fb[now, r] = rs - ym


def switching_plant_response(
    delta: np.ndarray, b: np.ndarray, c: np.ndarray, starts: np.ndarray, u: np.ndarray
) -> np.ndarray:
    """Plain twin: the output of the switching plant driven by ``u`` (N,) from rest.

    ``delta`` (n_plants, n, n), ``b`` and ``c`` (n_plants, n); ``starts`` (n_plants,) the first
    sample of each plant.  The input ``u(k-1)`` moves the state of the plant in force at k-1,
    the output at k is read with the plant in force at k.  Sums run from the first index up,
    as in the kernel, so the two agree to the last bit.
    """
    n = b.shape[1]
    x = np.zeros(n)
    y0 = np.zeros(u.size)
    for k in range(u.size):
        if k > 0:
            p = int(np.searchsorted(starts, k - 1, side="right")) - 1
            inc = b[p] * u[k - 1]
            for i in range(n):
                for j in range(n):
                    inc[i] += delta[p, i, j] * x[j]
            x = x + inc
        q = int(np.searchsorted(starts, k, side="right")) - 1
        acc = 0.0
        for i in range(n):
            acc += c[q, i] * x[i]
        y0[k] = acc
    return y0
