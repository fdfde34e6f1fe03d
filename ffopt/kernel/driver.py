"""The driver: the compiled loop of Fig. 1, written once, with five hooks per estimator.

:func:`drive` is the loop every estimator runs: plant and measurement, feedback, the
estimator's own stage 3, feedforward and error, the task's end.  What differs between
estimators is five ``inline="always"`` functions that the template calls by name:

* ``start(n_params, n_lanes, settings) -> work``: the estimator's state, a tuple of arrays
  (``()`` for none), allocated inside the driver;
* ``estimate(n_lanes, n_params, n_taps, k, m, c, d, s, theta, work, settings) -> bool``:
  stage 3 at sample k: its regressors, instrument and update of ``theta`` (or of its sums);
  True when its ``occasional`` step is due;
* ``occasional(n_lanes, k, theta, work, settings)``: a rare step (RLS: the initial window);
* ``record(n_params, n_lanes, traces, k, work)``: its per-sample traces (runs only);
* ``close(theta, work, flags, task, settings)``: after the task's last sample, before the
  task's summaries: the batch solve, a flag.

What the benchmark taught (``benchmarks/bench_kernel.py``): the state must be allocated
inside the driver (``start``): made in Python and passed in as an argument, the compiler can no
longer prove the arrays distinct and stops vectorising over lanes (RLS at 64 lanes 15.9
against 3.7 ns per sample-step); and a call inside ``estimate`` (the initial window's step,
with its copies) left the state unpacked from ``work`` reference-counted every sample (RLS at
one lane 154 against 52 ns, about ten atomic increments and decrements) until it moved behind
the template's own branch (``occasional``).

:func:`instantiate` makes an estimator's driver from this template: the same code object,
named after the estimator's driver and filed under its module (so numba caches one driver
per estimator beside its module, keyed by that module's name), with the five hooks bound as
its globals: compile-time constants, inlined as if written there.  Functions passed as
arguments would defeat numba's cache, and a closure over them is not cached at all (measured:
a cache miss in every process); branches per estimator would grow one long function.  Stage
1's forms (``move_controller``, ``plant_and_measure``: :mod:`ffopt.kernel.plant`) are bound the
same way, per loop, by :class:`Driver`: each compiled function holds only the forms it runs.
For the sweeps' blocks of two-state loops an estimator may also give its stage 3 as source
lines (``lane_step``): :class:`Driver` then runs the loop in one pass over the lanes instead
(:mod:`ffopt.kernel.fused`).

"""

from __future__ import annotations

import types
from dataclasses import dataclass, field

import numba as nb
import numpy as np

from ffopt.kernel.fused import LaneStep, Orders, fusable, fused_driver
from ffopt.kernel.plant import CONTROLLER_FORMS, PLANT_FORMS, keeps_feedback_error, stage_forms
from ffopt.kernel.prefetch import prefetch_noise
from ffopt.kernel.stages import (
    feedback,
    feedforward_and_error,
    lane_theta,
    mark_failures,
    next_task,
    record_theta,
)

#: The hook names the template calls; each estimator binds all five.
HOOKS = ("start", "estimate", "occasional", "record", "close")


def drive(c, d, s, traces, tasks, settings, changes):
    """Procedures 1 and 2: the loop of Fig. 1 over every sample, R lanes in lockstep; returns
    the number of lanes that diverged.  ``start``, ``estimate``, ``occasional``, ``record`` and
    ``close`` are the estimator's (module docstring)."""
    n_samples, n_lanes = d.noise.shape
    n_params = len(c.theta_init)
    n_taps = len(c.basis[0])
    record_all = traces.theta.shape[0] == n_samples
    theta = lane_theta(c.theta_init, n_lanes)
    work = start(n_params, n_lanes, settings)  # noqa: F821  (a hook: the estimator's state)
    sse = np.zeros(n_lanes)
    emax = np.zeros(n_lanes)
    tasks.failed_at[:] = -1
    n_failed = 0
    task = 0
    task_end = d.task_starts[1]
    keep_error = KEEP_ERROR  # noqa: F821  (bound by Driver: whether e_fb is stored)
    noise_start, noise_row = d.noise.ctypes.data, d.noise.strides[0]
    for k in range(n_samples):
        m = d.history + k
        now = m & d.mask
        if not keep_error:  # wide blocks (ffopt.kernel.prefetch says why only those)
            prefetch_noise(noise_start, k, n_samples, noise_row)  # 0: v(k + AHEAD) on its way
        move_controller(n_lanes, c, d, s, k, m, keep_error)  # noqa: F821  x_c moves on with e_fb(k-1)
        plant_and_measure(n_lanes, c, d, s, k, m, now, changes, keep_error)  # noqa: F821  1: y0, y_m, e_fb
        feedback(n_lanes, c, d, s, k, now, keep_error)  # 2: u_fb = C_fb e_fb
        if estimate(n_lanes, n_params, n_taps, k, m, c, d, s, theta, work, settings):  # noqa: F821  3
            occasional(n_lanes, k, theta, work, settings)  # noqa: F821
        if record_all:
            record(n_params, n_lanes, traces, k, work)  # noqa: F821
        bad = feedforward_and_error(n_params, n_lanes, theta, d, s, k, now, sse, emax)  # 4
        if record_all:
            record_theta(n_params, n_lanes, traces, k, theta)
        if bad:
            n_failed = mark_failures(n_lanes, s, now, k, tasks.failed_at, n_failed)
            if n_failed == n_lanes:
                return n_failed
        if k + 1 == task_end:  # 5: the estimator's end of task, then the task's summaries
            close(theta, work, tasks.flags, task, settings)  # noqa: F821
            task, task_end = next_task(n_params, n_lanes, tasks, task, theta, sse, emax,
                                       d.task_starts, task_end)  # fmt: skip
    return n_failed


def instantiate(name: str, module: dict, *, unkept_error: bool = True,
                lane_step: LaneStep | None = None, **hooks) -> Driver:  # fmt: skip
    """The driver ``name`` of the estimator module whose ``globals()`` is ``module``:
    :func:`drive` with ``hooks`` (all of :data:`HOOKS`) bound, cached beside that module;
    ``unkept_error=False`` keeps ``e_fb`` stored at every lane count (:class:`Driver`);
    ``lane_step``, the estimator's stage 3 as lines, gives it the fused pass where a loop
    allows (:mod:`ffopt.kernel.fused`)."""
    missing = set(HOOKS) - set(hooks)
    if missing:
        raise TypeError(f"{name}: hooks {sorted(missing)} missing")
    return Driver(drive, name, module, hooks, unkept_error, lane_step)


def bind(template, name: str, module: dict, **names):
    """The compiled function ``name``: ``template``'s code with ``names`` bound as globals
    (compile-time constants), filed and cached under the module whose ``globals()`` is
    ``module``."""
    code = template.__code__.replace(co_name=name, co_qualname=name,
                                     co_filename=module["__file__"])  # fmt: skip
    function = types.FunctionType(code, {**template.__globals__, **names}, name)
    function.__module__ = module["__name__"]
    function.__qualname__ = name
    function.__doc__ = template.__doc__
    return nb.njit(cache=True, error_model="numpy")(function)


@dataclass(frozen=True, eq=False)
class Driver:
    """An estimator's driver: ``template`` with ``names`` (its hooks) bound, compiled once per
    form of stage 1 a loop needs (:func:`ffopt.kernel.plant.stage_forms`), on first use.

    Called as the compiled function is, ``driver(c, d, s, traces, tasks, settings,
    changes)``.  One template gives several drivers, each compiling only what it calls: RLS
    without an initial window never compiles the window's solves (4 s of a first run), a
    fixed plant never the switching one.  ``unkept_error`` False: the driver stores ``e_fb``
    at every lane count, one compiled form fewer, for estimators whose own step is so much
    of a sample-step that leaving the store out does not show (output error: batch +1.1 %,
    online -2.4 % at 64 lanes, ``benchmarks/bench_kernel.py --vs``) while its second driver
    would cost a first sweep 10-20 s of compiling.  ``lane_step`` given, the wide unrecorded
    blocks of two-state loops run the fused pass instead (:meth:`form`,
    :mod:`ffopt.kernel.fused`), compiled once per order."""

    template: types.FunctionType
    name: str
    module: dict = field(repr=False)
    names: dict = field(repr=False)
    unkept_error: bool = True
    lane_step: LaneStep | None = field(default=None, repr=False)
    _compiled: dict = field(default_factory=dict, init=False, repr=False)

    def compiled(self, controller: str, plant: str, keep_error: bool = True):
        """The numba dispatcher for these forms of stage 1, keeping ``e_fb`` or not
        (:func:`~ffopt.kernel.plant.keeps_feedback_error`; made on first use)."""
        key = (controller, plant, keep_error)
        if key not in self._compiled:
            suffix = "" if keep_error else "_unkept"
            self._compiled[key] = bind(self.template, f"{self.name}_{controller}_{plant}{suffix}",
                                       self.module, **self.names,
                                       move_controller=CONTROLLER_FORMS[controller],
                                       plant_and_measure=PLANT_FORMS[plant],
                                       KEEP_ERROR=keep_error)  # fmt: skip
        return self._compiled[key]

    def keeps_error(self, n_lanes: int, recorded: bool) -> bool:
        """Whether a call of ``n_lanes`` lanes (its signals ``recorded`` or not) runs the
        form that stores ``e_fb`` (:func:`~ffopt.kernel.plant.keeps_feedback_error`, unless
        this driver always stores it)."""
        return not self.unkept_error or keeps_feedback_error(n_lanes, recorded)

    def fused(self, plant: str, orders: Orders):
        """The fused pass for this plant form and these orders (:mod:`ffopt.kernel.fused`;
        made on first use)."""
        key = ("fused", plant, orders)
        if key not in self._compiled:
            name = f"{self.name}_lanes_{plant}_{orders.tag}"
            self._compiled[key] = fused_driver(name, self.module, plant, orders, self.lane_step)
        return self._compiled[key]

    def form(self, c, d, changes, recorded: bool):
        """The compiled driver a call with these arguments runs: the fused pass where the
        estimator has one and the loop allows it, else the staged driver's form."""
        keep = self.keeps_error(d.noise.shape[1], recorded)
        forms = stage_forms(c, d.plant_delta, changes)
        if self.lane_step is not None and fusable(forms, changes, keep, d.noise.shape[1]):
            return self.fused(forms[1], Orders.of(c))
        return self.compiled(*forms, keep)

    def __call__(self, c, d, s, traces, tasks, settings, changes):
        recorded = traces.theta.shape[0] == d.noise.shape[0]
        driver = self.form(c, d, changes, recorded)
        return driver(c, d, s, traces, tasks, settings, changes)

    @property
    def cache_counts(self) -> tuple[int, int]:
        """(cache hits, cache misses) of numba's on-disk cache over every form compiled or
        loaded in this process."""
        hits = sum(sum(d.stats.cache_hits.values()) for d in self._compiled.values())
        misses = sum(sum(d.stats.cache_misses.values()) for d in self._compiled.values())
        return hits, misses


_hook = nb.njit(cache=True, error_model="numpy", inline="always")


@_hook
def no_work(n_params, n_lanes, settings):
    """``start`` of an estimator without state."""
    return ()


@_hook
def no_estimate(n_lanes, n_params, n_taps, k, m, c, d, s, theta, work, settings):
    """``estimate`` of an estimator that does not estimate."""
    return False


@_hook
def no_occasional(n_lanes, k, theta, work, settings):
    """``occasional`` of an estimator whose ``estimate`` never asks for it."""
    return None


@_hook
def no_record(n_params, n_lanes, traces, k, work):
    """``record`` of an estimator without traces."""
    return None


@_hook
def no_close(theta, work, flags, task, settings):
    """``close`` of an estimator with nothing to do at a task's end."""
    return None
