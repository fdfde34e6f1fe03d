"""One shard of a sweep: its realizations in blocks of ``LANES`` (one kernel call each), summaries
only."""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from ffopt.kernel.ahead import compile_in_child
from ffopt.simulation.experiment import Experiment, PreparedLoop, prepare
from ffopt.simulation.noise import keyed_lane_block, keyed_normals
from ffopt.simulation.run import KernelInputs, kernel_inputs, run_lanes
from ffopt.sweep.plan import LANES, ShardSpec
from ffopt.theory.bound import BOUND_FUNCTIONS, compile_bound


@dataclass(frozen=True)
class ShardResult:
    spec: ShardSpec
    theta: np.ndarray  # (B, n_tasks, n_a) estimate after each task
    rms_error: np.ndarray  # (B, n_tasks)
    failed_at: np.ndarray  # (B,) first non-finite sample, -1 if none


def realization_key(level: float, realization: int) -> tuple[int, int]:
    """Spawn key of a realization: the level's IEEE-754 bits and the realization index, so a
    level's streams do not depend on which other levels are swept (docs/theory.md §6)."""
    return int(np.float64(level).view(np.uint64)), int(realization)


@functools.lru_cache(maxsize=64)
def prepared(experiment: Experiment) -> tuple[PreparedLoop, KernelInputs]:
    """The prepared loop and kernel inputs, once per experiment in this process (forked
    workers inherit the parent's)."""
    loop = prepare(experiment)
    return loop, kernel_inputs(loop)


def _load_noise(experiment: Experiment) -> None:
    """Compile or load the keyed noise's code: a few draws of one lane."""
    keyed_normals(experiment.seed, (0,), 0, np.empty((8, 1)))


def block_lanes(count: int) -> list[int]:
    """The lanes of each kernel call of a shard of ``count`` realizations (blocks of
    :data:`LANES`, the last one shorter)."""
    return [min(LANES, count - first) for first in range(0, count, LANES)]


def warm_up(
    experiment: Experiment, ahead: Callable[[], None] = lambda: None, lanes: Iterable[int] = (1,)
) -> None:
    """Prepare the loop and load the compiled kernel in this process (before forking), in
    each form that kernel calls of these ``lanes`` take (``Driver.keeps_error``); the noise's
    code once ``ahead()`` (:func:`compile_ahead`'s wait) has returned."""
    loop, inputs = prepared(experiment)
    keeps = getattr(experiment.estimator.driver(), "keeps_error", None)  # a Driver's, or one form
    forms = {keeps and keeps(n, False): n for n in sorted(set(lanes), reverse=True)}
    for n in sorted(forms.values()):  # the fewest lanes of each form: a few samples' work
        run_lanes(loop, np.zeros((loop.n_samples, n)), 0.0, inputs=inputs)
    ahead()
    _load_noise(experiment)


def compile_ahead(experiment: Experiment) -> Callable[[], None]:
    """On a cold cache, the keyed noise and the Cramer-Rao bound compiled in a child process
    while this one compiles the driver (:mod:`ffopt.kernel.ahead`); returns the wait (which
    may be called more than once)."""
    loop, _ = prepared(experiment)

    def work() -> None:
        _load_noise(experiment)
        compile_bound(loop)

    return compile_in_child(work, (keyed_lane_block, *BOUND_FUNCTIONS))


def run_shard(experiments: tuple[Experiment, ...], spec: ShardSpec) -> ShardResult:
    """Simulate realizations ``spec.start .. spec.stop - 1`` of point ``spec.level_index``
    (its experiment, at noise variance ``spec.level``)."""
    experiment = experiments[spec.level_index]
    loop, inputs = prepared(experiment)
    n, n_tasks, n_a = loop.n_samples, loop.reference.n_tasks, loop.n_params
    count = spec.stop - spec.start
    theta = np.empty((count, n_tasks, n_a))
    sse = np.empty((count, n_tasks))
    failed = np.empty(count, dtype=np.int64)
    sigma = float(np.sqrt(spec.level))
    block = np.empty((n, min(LANES, count)))  # the kernel's layout: sample-major, lanes last
    level_bits = realization_key(spec.level, 0)[0]
    for first, lanes in zip(range(0, count, LANES), block_lanes(count), strict=True):
        if lanes < block.shape[1]:
            block = np.empty((n, lanes))
        # column i: realization spec.start + first + i, keyed (level bits, realization)
        keyed_normals(experiment.seed, (level_bits,), spec.start + first, block)
        out = run_lanes(loop, block, sigma, inputs=inputs)
        theta[first : first + lanes] = out.tasks.theta
        sse[first : first + lanes] = out.tasks.sse
        failed[first : first + lanes] = out.tasks.failed_at
    lengths = np.diff(loop.reference.task_starts)
    return ShardResult(spec, theta, np.sqrt(sse / lengths), failed)
