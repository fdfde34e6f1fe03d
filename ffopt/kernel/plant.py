"""Stage 1 for a fixed plant and for a plant that changes during the run.

A fixed plant reaches the kernel as its delta state space, tuples in ``LoopCoefficients``
(``plant_input``, ``plant_output``; ``delta`` as ``Drive.plant_delta``): every loop has a
compile-time length.
A plant with changes reaches it as the driver argument ``changes = (delta, b, c, starts)``:
``delta`` (n_plants, n, n), ``b`` and ``c`` (n_plants, n), zero-padded to the largest order,
and ``starts`` (n_plants,) int64, the first sample of each plant (``starts[0] == 0``); without
changes the argument is None.  Which form of stage 1 a loop runs (fixed plant in one fused
pass or row by row, the rigid body without its structural zeros, or switching; the
controller's update likewise) is decided in Python before compiling (:func:`stage_forms`),
and the driver is compiled with those forms bound in
(:class:`ffopt.kernel.driver.Driver`): branches between forms inside one stage were typed and
compiled in every driver, about 30 % of its first compile, even where the compiler pruned
them later.  Two things that do not work, for the next person: a
``numba.extending.overload`` chosen by type and inlined miscompiled the stage inlined after it
(numba 0.6x: ``u_fb`` stayed zero), while the same overload not inlined doubled the one-lane
time per sample.

The switching plant is the state space with switching matrices: from sample ``starts[p]`` on,
``x(k) = x(k-1) + delta_p x(k-1) + b_p u(k-1)`` and ``y0(k) = c_p x(k)``.  The state carries
over unchanged (position and velocity of a rigid body, each mode's coordinates of a flexible
plant): the position does not jump, and the force applied before the change acted on the old
plant (docs/theory.md §1).  Up to the first change the arithmetic is that of the fixed plant,
bit for bit.  :func:`switching_plant_response` is the plain reference twin.

Every form either stores the feedback error ``e_fb = r_s - y_m`` for its two readers (the
feedback at this sample, the controller's update at the next) or leaves it to them to compute
the same difference again from ``y_m`` (:func:`store_feedback_error`,
:func:`feedback_error`; the driver's ``KEEP_ERROR``, a compile-time constant chosen by
:func:`keeps_feedback_error`).  At many lanes the store is what stage 1 waits for (it writes
five vectors per four lanes where the difference equations wrote three); at one lane the
subtraction sits on the chain from one sample's output to the next sample's feedback, where
the stored error is a forwarded load.  So recorded runs and kernel calls of fewer than
:data:`UNKEPT_LANES` lanes keep it, sweeps' blocks do not: the same bits either way (tested),
and a sweep loads the second driver only (``ffopt.sweep.worker.warm_up``).
"""

from __future__ import annotations

import numba as nb
import numpy as np

#: Up to this order a state update is one pass over the lanes with its rows unrolled inside
#: (fastest for the paper's 2 + 2 states); above it, one pass per row, which the compiler
#: vectorises over the lanes (the wafer stage's 6 + 6 states at 64 lanes: 17 against 39 ns per
#: sample-step).  The choice is made per loop (:func:`stage_forms`), before compiling.
#: At exactly two states the "two" forms keep the increments in registers instead of the
#: ``increment`` array (the same arithmetic, bit for bit): against the fused forms, in
#: alternating process pairs, "none" 3.57 -> 2.82 and batch LS 4.56 -> 4.08 ns per sample-step
#: at 64 lanes (best of 7-8), the paper's online RLS 5.73 -> 5.01.
FUSED_ORDER = 2

#: From this many lanes on, a driver does not store ``e_fb`` unless the signals are recorded
#: (:func:`keeps_feedback_error`): where leaving it out is faster for every estimator measured
#: (``benchmarks/bench_error_forms.py``: at one lane the store is faster by up to 8 %, at 2-8
#: lanes either is within about 3 % but for RLS, from 16 lanes on leaving it out is faster by
#: 4-9 %).  Narrower blocks (small sweeps, a sweep's last block) keep the run's driver: one
#: compiled driver fewer where it would not pay.
UNKEPT_LANES = 16


_stage = nb.njit(cache=True, error_model="numpy", inline="always")


# Each form reads r_s(k-1) in its own line: the same line as an inlined helper taking ``d``
# made every driver 2.6-5x slower at one lane (online RLS 58 -> 212 ns per sample, batch LS
# 31 -> 161; 1.5-1.7x at 64 lanes): ``d``'s arrays were then reference-counted every sample.
@_stage
def controller_fused(n_lanes, c, d, s, k, m, keep_error):
    """The controller's state ``x_c(k) = x_c(k-1) + delta_c x_c(k-1) + b_c e_fb(k-1)`` (stage
    2's, moved on at the start of sample k) in one pass over the lanes, rows unrolled inside
    (orders up to :data:`FUSED_ORDER`)."""
    prev = (m - 1) & d.mask
    rs = d.r_shaped[k - 1] if k > 0 else 0.0  # r_s(k-1); before the record, at rest
    gain = c.feedback_input
    for r in range(n_lanes):
        e = feedback_error(s, prev, r, rs, keep_error)
        for i in range(len(gain)):
            acc = gain[i] * e
            for j in range(len(gain)):
                acc += d.feedback_delta[i, j] * s.feedback_state[j, r]
            s.increment[i, r] = acc
        for i in range(len(gain)):
            s.feedback_state[i, r] += s.increment[i, r]


@_stage
def controller_rows(n_lanes, c, d, s, k, m, keep_error):
    """:func:`controller_fused`'s arithmetic, one pass per row (vectorised over the lanes:
    faster above :data:`FUSED_ORDER`)."""
    prev = (m - 1) & d.mask
    rs = d.r_shaped[k - 1] if k > 0 else 0.0  # r_s(k-1); before the record, at rest
    gain = c.feedback_input
    for i in range(len(gain)):
        bi = gain[i]
        for r in range(n_lanes):
            acc = bi * feedback_error(s, prev, r, rs, keep_error)
            for j in range(len(gain)):
                acc += d.feedback_delta[i, j] * s.feedback_state[j, r]
            s.increment[i, r] = acc
    for i in range(len(gain)):
        for r in range(n_lanes):
            s.feedback_state[i, r] += s.increment[i, r]


@_stage
def controller_two(n_lanes, c, d, s, k, m, keep_error):
    """:func:`controller_fused` for exactly two states, the increments in registers."""
    prev = (m - 1) & d.mask
    rs = d.r_shaped[k - 1] if k > 0 else 0.0  # r_s(k-1); before the record, at rest
    gain = c.feedback_input
    delta = d.feedback_delta
    for r in range(n_lanes):
        e = feedback_error(s, prev, r, rs, keep_error)
        x0 = s.feedback_state[0, r]
        x1 = s.feedback_state[1, r]
        s.feedback_state[0, r] = x0 + (gain[0] * e + delta[0, 0] * x0 + delta[0, 1] * x1)
        s.feedback_state[1, r] = x1 + (gain[1] * e + delta[1, 0] * x0 + delta[1, 1] * x1)


@_stage
def store_feedback_error(s, row, r, error, keep_error):
    """``e_fb`` of lane ``r`` into its row, where the driver keeps it (``keep_error``, a
    compile-time constant: :func:`keeps_feedback_error`)."""
    if keep_error:
        s.e_fb[row, r] = error


@_stage
def feedback_error(s, row, r, rs, keep_error):
    """``e_fb = r_s - y_m`` of lane ``r`` in row ``row`` (``rs`` its sample's ``r_s``): the
    stored value, or the same difference again where the driver does not keep it, which is
    the same double."""
    return s.e_fb[row, r] if keep_error else rs - s.y_m[row, r]


@_stage
def measure(n_lanes, c, d, s, k, now, keep_error):
    """``y0(k) = c_p x(k)`` (strictly proper), ``y_m = y0 + v`` (eq. 25), ``e_fb = r_s - y_m``."""
    rs = d.r_shaped[k]
    scale = d.noise_scale
    out = c.plant_output
    for r in range(n_lanes):
        acc = 0.0
        for i in range(len(out)):
            acc += out[i] * s.plant_state[i, r]
        s.y0[now, r] = acc
        ym = acc + scale * d.noise[k, r]
        s.y_m[now, r] = ym
        store_feedback_error(s, now, r, rs - ym, keep_error)


# The fixed plant: x_p += delta_p x_p + b_p u(k-1), the increment summed first and added to
# the state last (the delta form keeps the digits of A_d - I: ffopt.statespace).  The arrays
# are read as fields of s at every use: bound to local names, they left the whole Signals
# tuple reference-counted every sample (NRT_incref/decref were 62 % of the time: 217 against
# 29 ns per sample, one lane).  That is also why the controller's forms above and the plant's
# here are written apart with the same shape, not one update taking the state, its input and
# delta as arrays: passing them is what made them reference-counted.
@_stage
def fixed_plant_fused(n_lanes, c, d, s, k, m, now, changes, keep_error):
    """Stage 1 for a fixed plant of order up to :data:`FUSED_ORDER`: its state moves on with
    ``u(k-1)`` in one pass over the lanes, then :func:`measure`."""
    prev = (m - 1) & d.mask
    gain = c.plant_input
    for r in range(n_lanes):
        u = s.u[prev, r]
        for i in range(len(gain)):
            acc = gain[i] * u
            for j in range(len(gain)):
                acc += d.plant_delta[i, j] * s.plant_state[j, r]
            s.increment[i, r] = acc
        for i in range(len(gain)):
            s.plant_state[i, r] += s.increment[i, r]
    measure(n_lanes, c, d, s, k, now, keep_error)


@_stage
def fixed_plant_two(n_lanes, c, d, s, k, m, now, changes, keep_error):
    """:func:`fixed_plant_fused` for exactly two states, the increments in registers.
    (:func:`measure` fused into the same pass over the lanes measured the same, within this
    VM's noise: online RLS -1.7/-4.9 %, none +3.0/+0.7 % at 1/64 lanes; so it stays apart.)"""
    prev = (m - 1) & d.mask
    gain = c.plant_input
    delta = d.plant_delta
    for r in range(n_lanes):
        u = s.u[prev, r]
        x0 = s.plant_state[0, r]
        x1 = s.plant_state[1, r]
        s.plant_state[0, r] = x0 + (gain[0] * u + delta[0, 0] * x0 + delta[0, 1] * x1)
        s.plant_state[1, r] = x1 + (gain[1] * u + delta[1, 0] * x0 + delta[1, 1] * x1)
    measure(n_lanes, c, d, s, k, now, keep_error)


@_stage
def fixed_plant_rigid(n_lanes, c, d, s, k, m, now, changes, keep_error):
    """:func:`fixed_plant_two` for the rigid body ``1/(m s^2)`` of
    :func:`ffopt.statespace.rigid_body`: state (position, velocity), ``delta = [[0, Ts], [0,
    0]]`` and ``c_p = [1, 0]``, so ``y0 = x_0``.  The terms with a structural zero are left
    out: for every finite state this is :func:`fixed_plant_two`'s arithmetic bit for bit
    (``x + 0.0 * z`` is ``x``); only where a state has overflowed to inf can the sample of the
    failure differ by one (``0.0 * inf`` is NaN there).  Chosen by :func:`stage_forms` from the
    coefficients' zeros (:func:`is_rigid_body`)."""
    prev = (m - 1) & d.mask
    rs = d.r_shaped[k]
    scale = d.noise_scale
    gain = c.plant_input
    step = d.plant_delta[0, 1]
    for r in range(n_lanes):
        u = s.u[prev, r]
        x0 = s.plant_state[0, r]
        x1 = s.plant_state[1, r]
        y0 = x0 + (gain[0] * u + step * x1)
        s.plant_state[0, r] = y0
        s.plant_state[1, r] = x1 + gain[1] * u
        s.y0[now, r] = y0
        ym = y0 + scale * d.noise[k, r]
        s.y_m[now, r] = ym
        store_feedback_error(s, now, r, rs - ym, keep_error)


@_stage
def fixed_plant_rows(n_lanes, c, d, s, k, m, now, changes, keep_error):
    """:func:`fixed_plant_fused`'s arithmetic one row at a time (higher orders)."""
    prev = (m - 1) & d.mask
    gain = c.plant_input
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
    measure(n_lanes, c, d, s, k, now, keep_error)


@_stage
def switching_plant(n_lanes, c, d, s, k, m, now, changes, keep_error):
    """Stage 1 for a plant whose matrices switch at given samples (``changes``, the module
    docstring): the state moves on with the plant in force at k-1, the output is read with the
    one in force at k."""
    prev = (m - 1) & d.mask
    rs = d.r_shaped[k]
    scale = d.noise_scale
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
        store_feedback_error(s, now, r, rs - ym, keep_error)


#: Stage 1's forms, by name: the controller's state update and the plant with its
#: measurement.  A driver is compiled for the forms its loop needs (``ffopt.kernel.driver``):
#: each form's code is typed and compiled only where it runs (both forms in one function,
#: chosen by a branch, cost every first compile about 30 %).
CONTROLLER_FORMS = {"two": controller_two, "fused": controller_fused, "rows": controller_rows}
PLANT_FORMS = {"rigid": fixed_plant_rigid, "two": fixed_plant_two, "fused": fixed_plant_fused,
               "rows": fixed_plant_rows, "switching": switching_plant}  # fmt: skip


def _form(order: int) -> str:
    """The form of a state update of this order (:data:`FUSED_ORDER`)."""
    return "two" if order == 2 else "fused" if order <= FUSED_ORDER else "rows"


def is_rigid_body(coefficients, plant_delta: np.ndarray) -> bool:
    """Whether the plant is the rigid body of :func:`ffopt.statespace.rigid_body`: two states,
    ``delta = [[0, Ts], [0, 0]]``, ``c_p = [1, 0]`` (what :func:`fixed_plant_rigid` needs)."""
    return (len(coefficients.plant_input) == 2 and coefficients.plant_output == (1.0, 0.0)
            and plant_delta[0, 0] == 0.0 and not plant_delta[1].any())  # fmt: skip


def stage_forms(coefficients, plant_delta: np.ndarray, changes) -> tuple[str, str]:
    """The names of the controller's and the plant's forms for a loop's coefficients
    (:class:`~ffopt.kernel.layout.LoopCoefficients`), its plant's ``delta``
    (:class:`~ffopt.kernel.layout.Drive`) and its ``changes`` (None: fixed)."""
    controller = _form(len(coefficients.feedback_input))
    if changes is not None:
        return controller, "switching"
    if is_rigid_body(coefficients, plant_delta):
        return controller, "rigid"
    return controller, _form(len(coefficients.plant_input))


def keeps_feedback_error(n_lanes: int, recorded: bool) -> bool:
    """Whether a driver stores ``e_fb`` (which stage 1 computes and the controller reads at
    this sample and the next) or has each reader compute ``r_s - y_m`` again: kept where the
    signals are recorded (a run returns ``e_fb``) and below :data:`UNKEPT_LANES` lanes, where
    the store costs less than the subtraction; not kept from there on, where the store is
    what stage 1 waits for (module docstring)."""
    return recorded or n_lanes < UNKEPT_LANES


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
