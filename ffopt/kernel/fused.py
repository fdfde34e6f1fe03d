"""The loop of Fig. 1 in one pass over the lanes, for sweeps' wide blocks of low-order loops.

The staged driver (:mod:`ffopt.kernel.driver`) runs each stage as its own pass over the
lanes and stores every intermediate (``u_fb``, ``phi``, ``ubar``, the gain, ...) in a lane
array that the next pass loads again.  One pass per sample that keeps them in registers is
20-30 % cheaper for the paper's online RLS at 128 lanes (``benchmarks/fused_lanes.py``), but
LLVM vectorises such a pass over the lanes only when it holds no loop of its own: a loop over
the taps, the states or the parameters inside it, even ``range(3)``, leaves it scalar, and so
does a stage written as an inlined function that takes its arrays (their reference counts
are then updated in the loop; docs/performance.md, twelfth run).

So this pass is written out per order.  Each stage below is a *line writer*: a plain Python
function that returns the source lines of its stage for lane ``r``, with its loops over taps,
states and parameters unrolled, in exactly the order of operations of the staged stage it
names (so the two agree bit for bit: tests/test_fused.py).  :func:`fused_driver` joins them,
in the order of Fig. 1, into one compiled function per estimator, forms and orders, with the
staged driver's signature and filed under the estimator's module (numba caches it there, as
it caches the staged drivers).

Every value a lane carries from one sample to the next (the states, the delayed ``y_m`` and
``u`` that the staged driver keeps in ring buffers, ``theta``, the estimator's state, the
task's sums) is a row of one flat array allocated in the pass, at an offset written into the
code as a number (:func:`_lane_rows`).  LLVM then sees that no two rows overlap and checks
nothing at run time.  Measured on the way (docs/performance.md, thirteenth run: the paper's
loop with one to three parameters): separate arrays were vectorised only while few enough
("too many memory checks needed": LLVM checks the overlap of each pair at run time, up to
8), and rows of a two-dimensional array of run-time width only for one parameter ("unsafe
dependent memory operations": the distance between two rows is not known).

Which loops take this form (:func:`fusable`): the sweeps' wide blocks (``e_fb`` unstored:
:func:`ffopt.kernel.plant.keeps_feedback_error`) of a fixed plant of two states (forms
``rigid``, ``two``) and a controller of two states (``two``), for the estimators whose module
writes its stage 3 as lines (:class:`LaneStep`: online RLS without an initial window, batch
least squares, and no estimator).  Everything else runs the staged driver.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass, field

import numba as nb
import numpy as np

from ffopt.kernel.prefetch import prefetch_noise

#: The widest block the pass takes: every lane array is a row of this many entries in one flat
#: array, at offsets written into the code as numbers, so LLVM sees that no two rows overlap
#: and checks nothing at run time (a sweep's blocks are ``ffopt.sweep.plan.LANES`` wide).
FUSED_LANES = 128
#: The stage-1 forms (controller, plant) this pass is written for.
FUSED_FORMS = frozenset({("two", "rigid"), ("two", "two")})


@dataclass(frozen=True)
class Orders:
    """What the unrolled lines depend on: parameters, taps of the basis, taps of the shaper."""

    params: int
    taps: int
    shaper: int

    @classmethod
    def of(cls, coefficients) -> Orders:
        """The orders of a loop's :class:`~ffopt.kernel.layout.LoopCoefficients`."""
        return cls(len(coefficients.theta_init), len(coefficients.basis[0]),
                   len(coefficients.shaper))  # fmt: skip

    @property
    def tag(self) -> str:
        return f"a{self.params}_t{self.taps}_s{self.shaper}"


def no_lines(orders: Orders) -> list:
    """A hook of :class:`LaneStep` with nothing to do (no estimator)."""
    return []


@dataclass(frozen=True)
class LaneStep:
    """An estimator's stage 3 as lines: ``state(orders)``, its lane arrays as (name, initial
    value) pairs, read and written as ``name[r]``; ``start(orders)``, lines before the sample
    loop; ``sample(orders)``, once per sample before the lanes; ``lane(orders)``, lane ``r``,
    which may read ``ym`` (this sample's measurement), ``ym{i}[r]`` and ``u{i}[r]`` (``y_m``
    and ``u`` i samples back) and update the lanes' parameters ``theta{j}[r]``;
    ``close(orders)``, after a task's last sample and before its summaries (the estimator's
    ``close`` hook: a batch solve), with ``task`` the task's index; ``names``, the compiled
    functions and constants those lines call."""

    state: Callable[[Orders], list[tuple[str, str]]]
    start: Callable[[Orders], list[str]]
    sample: Callable[[Orders], list[str]]
    lane: Callable[[Orders], list[str]]
    close: Callable[[Orders], list[str]] = no_lines
    names: dict = field(default_factory=dict)


def _lane_rows(lines: list[str], names: list[str]) -> list[str]:
    """``name[r]`` of each lane array in ``names`` as ``lanes[offset + r]``, ``offset`` its
    row's first entry in the pass's one flat array (module docstring)."""
    pattern = re.compile(r"\b(" + "|".join(map(re.escape, names)) + r")\[r\]")
    rows = {name: i for i, name in enumerate(names)}
    return [pattern.sub(lambda m: f"lanes[{rows[m.group(1)] * FUSED_LANES} + r]", line)
            for line in lines]  # fmt: skip


def fusable(forms: tuple[str, str], changes, keep_error: bool, n_lanes: int) -> bool:
    """Whether a call of ``n_lanes`` lanes of a loop of these stage-1 ``forms`` runs the fused
    pass (module docstring)."""
    return not keep_error and changes is None and forms in FUSED_FORMS and n_lanes <= FUSED_LANES


# ----------------------------------------------------------------------------- line writers
def _controller_two() -> list[str]:
    """``controller_two``: ``x_c += delta_c x_c + b_c e_fb(k-1)``, ``e_fb(k-1)`` computed again
    from ``y_m(k-1)`` (unstored)."""
    return [
        "e = rs_prev - ym1[r]",
        "x0 = fs0[r]",
        "x1 = fs1[r]",
        "xc0 = x0 + (cb0 * e + cd00 * x0 + cd01 * x1)",
        "xc1 = x1 + (cb1 * e + cd10 * x0 + cd11 * x1)",
        "fs0[r] = xc0",
        "fs1[r] = xc1",
    ]


def _plant_rigid() -> list[str]:
    """``fixed_plant_rigid``: the rigid body's state moves on with ``u(k-1)``, ``y0 = x_0``."""
    return [
        "u_prev = u1[r]",
        "q0 = ps0[r]",
        "q1 = ps1[r]",
        "y0 = q0 + (pb0 * u_prev + p_step * q1)",
        "ps0[r] = y0",
        "ps1[r] = q1 + pb1 * u_prev",
    ]


def _plant_two() -> list[str]:
    """``fixed_plant_two``, then ``measure``: ``x_p += delta_p x_p + b_p u(k-1)``, then
    ``y0 = c_p x_p``."""
    return [
        "u_prev = u1[r]",
        "q0 = ps0[r]",
        "q1 = ps1[r]",
        "qn0 = q0 + (pb0 * u_prev + pd00 * q0 + pd01 * q1)",
        "qn1 = q1 + (pb1 * u_prev + pd10 * q0 + pd11 * q1)",
        "ps0[r] = qn0",
        "ps1[r] = qn1",
        "y0 = 0.0",
        "y0 += pc0 * qn0",
        "y0 += pc1 * qn1",
    ]


PLANT_LINES = {"rigid": _plant_rigid, "two": _plant_two}


def _measure_and_feedback() -> list[str]:
    """``y_m = y0 + v`` (eq. 25), then stage 2 ``u_fb = c_c x_c + d_c e_fb``."""
    return [
        "ym = y0 + noise_scale * d.noise[k, r]",
        "u_fb = direct * (rs - ym)",
        "u_fb += cc0 * xc0",
        "u_fb += cc1 * xc1",
    ]


def _feedforward_and_error(orders: Orders) -> list[str]:
    """Stage 4, ``feedforward_and_error``: ``u_ff = theta^T Psi(q) r``, ``u = u_fb + u_ff``, the
    task's error sums and the count of lanes not finite."""
    lines = ["u_ff = 0.0"]
    lines += [f"u_ff += theta{j}[r] * rb{j}" for j in range(orders.params)]
    return [
        *lines,
        "uk = u_fb + u_ff",
        "y0_now[r] = y0",
        "err = rs - y0",
        "sse[r] += err * err",
        "emax[r] = max(emax[r], abs(err)) + 0.0",
        "bad += 0 if (abs(uk) < np.inf and abs(y0) < np.inf) else 1",
    ]


def _shift(history: int) -> list[str]:
    """The delayed signals move on: ``ym{i}`` is ``y_m(k-i)`` and ``u{i}`` is ``u(k-i)`` at the
    next sample (the staged driver's ring buffers, as registers of each lane)."""
    lines = []
    for name, now in (("ym", "ym"), ("u", "uk")):
        lines += [f"{name}{i}[r] = {name}{i - 1}[r]" for i in range(history - 1, 1, -1)]
        lines.append(f"{name}1[r] = {now}")
    return lines


def regressor_lines(orders: Orders) -> list[str]:
    """``regressors``: ``phi_j = Psi_j(q) y_m`` (eq. 27) and ``ubar = B(q) u`` (eq. 13, past
    inputs only), sums from the first tap up (tap 0 of ``y_m`` is this sample's ``ym``)."""
    lines = []
    for j in range(orders.params):
        lines += [f"phi{j} = 0.0", f"phi{j} += b{j}_0 * ym"]
        lines += [f"phi{j} += b{j}_{i} * ym{i}[r]" for i in range(1, orders.taps)]
    lines.append("ubar = 0.0")
    lines += [f"ubar += sh{i} * u{i}[r]" for i in range(1, orders.shaper)]
    return lines


# ------------------------------------------------------------------------------- the driver
def _constants(orders: Orders, plant: str) -> list[str]:
    """The loop's coefficients as local scalars, read once before the samples."""
    lines = [
        "cb0, cb1 = c.feedback_input[0], c.feedback_input[1]",
        "cc0, cc1 = c.feedback_output[0], c.feedback_output[1]",
        "direct = c.feedback_direct",
        "cd00, cd01 = d.feedback_delta[0, 0], d.feedback_delta[0, 1]",
        "cd10, cd11 = d.feedback_delta[1, 0], d.feedback_delta[1, 1]",
        "pb0, pb1 = c.plant_input[0], c.plant_input[1]",
        "noise_scale = d.noise_scale",
    ]
    if plant == "rigid":
        lines.append("p_step = d.plant_delta[0, 1]")
    else:
        lines += ["pc0, pc1 = c.plant_output[0], c.plant_output[1]",
                  "pd00, pd01 = d.plant_delta[0, 0], d.plant_delta[0, 1]",
                  "pd10, pd11 = d.plant_delta[1, 0], d.plant_delta[1, 1]"]  # fmt: skip
    for j in range(orders.params):
        lines += [f"b{j}_{i} = d.basis[{j}, {i}]" for i in range(orders.taps)]
    lines += [f"sh{i} = c.shaper[{i}]" for i in range(1, orders.shaper)]
    return lines


def _indent(lines: list[str], depth: int) -> list[str]:
    return ["    " * depth + line for line in lines]


def driver_source(name: str, plant: str, orders: Orders, step: LaneStep) -> str:
    """The source of the fused driver ``name``: :func:`ffopt.kernel.driver.drive`'s loop, its
    stages' lines in one pass over the lanes (module docstring)."""
    history = max(orders.taps, orders.shaper, 2)  # y_m and u are read up to history - 1 back
    state = [(row, "0.0") for row in ("fs0", "fs1", "ps0", "ps1", "sse", "emax", "y0_now")]
    state += [(f"{signal}{i}", "0.0") for signal in ("ym", "u") for i in range(1, history)]
    state += [(f"theta{j}", f"c.theta_init[{j}]") for j in range(orders.params)]
    state += step.state(orders)
    head = [
        "n_samples, n_lanes = d.noise.shape",
        f"lanes = np.zeros({len(state) * FUSED_LANES})",
        *(
            f"lanes[{i * FUSED_LANES}:{(i + 1) * FUSED_LANES}] = {value}"
            for i, (_, value) in enumerate(state)
            if value != "0.0"
        ),
        *_constants(orders, plant),
        *step.start(orders),
        "tasks.failed_at[:] = -1",
        "n_failed = 0",
        "task = 0",
        "task_end = d.task_starts[1]",
        "noise_start, noise_row = d.noise.ctypes.data, d.noise.strides[0]",
        "for k in range(n_samples):",
    ]
    sample = [
        "prefetch_noise(noise_start, k, n_samples, noise_row)",
        "rs_prev = d.r_shaped[k - 1] if k > 0 else 0.0",
        "rs = d.r_shaped[k]",
        *(f"rb{j} = d.r_basis[k, {j}]" for j in range(orders.params)),
        *step.sample(orders),
        "bad = 0",
        "for r in range(n_lanes):",
    ]
    lane = [*_controller_two(), *PLANT_LINES[plant](), *_measure_and_feedback(),
            *step.lane(orders), *_feedforward_and_error(orders), *_shift(history)]  # fmt: skip
    after = [
        "if bad:  # mark_failures",
        "    for r in range(n_lanes):",
        "        finite = abs(u1[r]) < np.inf and abs(y0_now[r]) < np.inf",
        "        if not finite and tasks.failed_at[r] < 0:",
        "            tasks.failed_at[r] = k",
        "            n_failed += 1",
        "    if n_failed == n_lanes:",
        "        return n_failed",
        "if k + 1 == task_end:  # the estimator's close, then next_task (close_task)",
        *_indent(step.close(orders), 1),
        "    for r in range(n_lanes):",
        "        tasks.sse[r, task] = sse[r]",
        "        tasks.max_error[r, task] = emax[r]",
        *(f"        tasks.theta[r, task, {j}] = theta{j}[r]" for j in range(orders.params)),
        "        sse[r] = 0.0",
        "        emax[r] = 0.0",
        "    task += 1",
        "    if task < d.task_starts.size - 1:",
        "        task_end = d.task_starts[task + 1]",
    ]
    body = [*_indent(head, 1), *_indent(sample, 2), *_indent(lane, 3), *_indent(after, 2),
            "    return n_failed"]  # fmt: skip
    body = _lane_rows(body, [row for row, _ in state])
    return "\n".join([f"def {name}(c, d, s, traces, tasks, settings, changes):", *body, ""])


def fused_driver(name: str, module: dict, plant: str, orders: Orders, step: LaneStep):
    """The compiled fused driver for these forms and orders, filed and cached under the
    estimator module whose ``globals()`` is ``module`` (as :func:`ffopt.kernel.driver.bind`
    files the staged ones)."""
    source = driver_source(name, plant, orders, step)
    namespace = {"np": np, "prefetch_noise": prefetch_noise, **step.names}
    exec(compile(source, module["__file__"], "exec"), namespace)
    function = namespace[name]
    function.__module__ = module["__name__"]
    function.__qualname__ = name
    return nb.njit(cache=True, error_model="numpy")(function)
