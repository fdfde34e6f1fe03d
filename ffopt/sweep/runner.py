"""Run a sweep plan: resume from committed shards, run the rest, gather, compare with theory."""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ffopt import store
from ffopt.errors import InputError
from ffopt.schema import THEORY_SHARE_LIMIT
from ffopt.simulation.experiment import PreparedLoop
from ffopt.simulation.run import run_lanes
from ffopt.sweep.executors import run_dask, run_local
from ffopt.sweep.plan import SweepPlan
from ffopt.sweep.statistics import LevelStatistics, level_statistics
from ffopt.sweep.worker import (
    ShardResult,
    block_lanes,
    compile_ahead,
    prepared,
    run_shard,
    warm_up,
)
from ffopt.theory import BiasPrediction, applies, cramer_rao_std, in_use_after, predict
from ffopt.theory.predict import TheoryTooCostly


@dataclass(frozen=True)
class SweepOutcome:
    """Everything a sweep produced; arrays as stored under ``/sweep`` (L points)."""

    plan: SweepPlan
    loops: tuple[PreparedLoop, ...]  # the prepared loop of each point
    theta: np.ndarray  # (L, R, n_tasks, n_a)
    rms_error: np.ndarray  # (L, R, n_tasks)
    failed_at: np.ndarray  # (L, R), -1 where finite
    statistics: LevelStatistics
    theory: np.ndarray  # (L, n_tasks, n_a), NaN where no prediction applies
    theory_std: np.ndarray  # (L, n_tasks, n_a) first-order standard deviation, NaN likewise
    theta_noise_free: np.ndarray  # (L, n_tasks, n_a) the estimates of one noise-free run
    notes: tuple[str, ...]  # what the user should know (no prediction at some levels, ...)
    resumed_shards: int
    computed_shards: int
    output: Path
    #: the theory's mean on a dense log grid over the swept variances, ``(grid (M,), mean (M,
    #: n_tasks, n_a))``, stored for the report's figures; None where no theory applies
    theory_curve: tuple[np.ndarray, np.ndarray] | None = None
    #: (L, n_tasks, n_a) the Cramer-Rao bound of each task (docs/theory.md §8), NaN where the
    #: basis does not span the plant; None for an estimator that does not estimate
    crb_std: np.ndarray | None = None
    #: (L, n_tasks) the noise's share of the matrix the theory linearises around
    #: (ffopt.theory.spread.noise_share); None where no theory computes it
    theory_noise_share: np.ndarray | None = None
    #: (L, n_tasks) 1 where the theory's mean, and its spread, apply by the theory's own
    #: measure (:func:`applicability`), 0 where not; None where no theory computes a share
    theory_mean_applies: np.ndarray | None = None
    theory_std_applies: np.ndarray | None = None
    #: what was written to ``output`` (:func:`ffopt.store.sweep_groups`), once it is
    groups: dict | None = None

    @property
    def loop(self) -> PreparedLoop:
        """The first point's loop (every point's, in a noise sweep)."""
        return self.loops[0]

    @functools.cached_property
    def truths(self) -> list[np.ndarray | None]:
        """Per point: theta0 of the plant in force at each task's end (n_tasks, n_a), or None
        where the basis does not span some plant of the run."""
        return [loop.theta_true_per_task() for loop in self.loops]

    @property
    def reference_name(self) -> str:
        """``theta0`` where the basis spans the plant at every point, else ``noise-free``."""
        return "theta0" if all(t is not None for t in self.truths) else "noise-free"

    @functools.cached_property
    def reference(self) -> np.ndarray:
        """What biases are measured against, (L, n_tasks, n_a): theta0 where it exists at every
        point, else the noise-free estimate of each task (the basis does not span the plant)."""
        truths = self.truths
        if any(t is None for t in truths):
            return self.theta_noise_free
        return np.stack(truths)


def _check_shards(plan: SweepPlan, folder: Path, force: bool) -> None:
    """Resume from the shards of this very sweep, refuse those of another (``force``: start
    afresh, a garbage manifest included), and write the manifest of a new one."""
    try:
        manifest = store.read_manifest(folder)
    except InputError:
        if not force:
            raise
        manifest = {"key": None}  # garbage: with force, discarded like another sweep's
    if manifest is not None and (force or manifest.get("key") != plan.key):
        if not force:
            raise InputError(
                f"{folder}: holds shards of a sweep with a different config, levels, "
                "realizations, shard size or ffopt/numpy version; refusing to mix them (pass "
                "--force to start afresh)"
            )
        store.remove_shards(folder)
        store.own_shard_dir(folder, plan.key)
        manifest = None
    if manifest is None:
        store.write_manifest(
            folder,
            plan.key,
            {
                "levels": [float(x) for x in plan.levels],
                "realizations": plan.realizations,
                "shard_size": plan.shard_size,
                "config": plan.config_yaml,
            },
        )


#: A local sweep of at most this many sample-steps to compute runs its shards in this process,
#: whatever ``jobs`` asks for: forking the workers, with the theory's thread beside them,
#: costs more than such a sweep's work (a sweep of 2 realizations x 2 levels of the paper's
#: case, about 31,000 sample-steps: 0.82-0.88 s in one process against 0.90-1.06 s with two
#: workers); at most about 50 ms of one core.  The results are the same bits either way.
IN_PROCESS_STEPS = 1 << 20


def worker_count(jobs: int, shards: int, steps: float) -> int:
    """The workers a sweep forks for ``shards`` shards of ``steps`` sample-steps in all when
    ``jobs`` are asked for: none beyond one per shard (a fork pool starts every worker at once:
    ``--jobs 100000`` would fork that many for a few shards), but two at least where two or
    more are asked for, so that a single shard still runs in a worker whose crash is retried;
    1 (this process) for a sweep of at most :data:`IN_PROCESS_STEPS`."""
    if steps <= IN_PROCESS_STEPS or jobs <= 1:
        return 1
    return min(jobs, max(shards, 2))


def run_sweep(
    plan: SweepPlan,
    output: Path,
    *,
    jobs: int = 1,
    executor: str = "local",
    scheduler: str | object | None = None,
    force: bool = False,
    on_start: Callable[[int, int], None] | None = None,
    on_progress: Callable[[int], None] | None = None,
) -> SweepOutcome:
    """Compute the sweep into ``output``; ``on_start(done, total)`` and ``on_progress(done)``.

    Shards are committed one by one beside ``output`` (``OUTPUT.parts/``); an interrupted sweep
    resumes from them when the same command is run again.
    """
    output = Path(output)
    store.check_writable(output, force)
    if executor == "dask" and scheduler is None:  # before any file is written
        raise InputError("--executor dask needs --scheduler ADDRESS")
    folder = store.shard_dir(output)
    store.own_shard_dir(folder, plan.key)  # a folder or link not made by ffopt is refused
    _check_shards(plan, folder, force)
    store.remove_stale_temporaries_in(folder)  # once: the commits below skip their own look
    specs = plan.shards()
    results: dict[str, ShardResult | dict] = {}
    damaged: list[Path] = []  # shards found broken: removed, recomputed, noted
    for spec in specs:
        arrays = store.read_shard(folder, spec.name, plan.key, damaged, _expected(plan, spec))
        if arrays is not None:
            results[spec.name] = arrays
    resumed = len(results)
    if on_start is not None:
        on_start(resumed, len(specs))
    missing = [spec for spec in specs if spec.name not in results]

    def commit(result: ShardResult) -> None:
        arrays = {"theta": result.theta, "rms_error": result.rms_error,
                  "failed_at": result.failed_at}  # fmt: skip
        store.write_shard(folder, result.spec.name, plan.key, arrays)
        results[result.spec.name] = arrays
        if on_progress is not None:
            on_progress(len(results))

    steps = sum(spec.stop - spec.start for spec in missing) * plan.n_samples
    workers = worker_count(jobs, len(missing), steps)
    if missing and executor == "local":
        ahead = compile_ahead(plan.experiments[0])  # a cold cache: in a child, meanwhile
        lanes = {n for spec in missing for n in block_lanes(spec.stop - spec.start)}
        for experiment in dict.fromkeys(plan.experiments[:WARM_UP_POINTS]):
            warm_up(experiment, ahead, lanes)  # forked workers inherit the loops and kernels
    analysis: list[SweepAnalyses] = []

    def analyse() -> None:  # what needs no Monte Carlo result: done while the workers run
        analysis.append(analyses_of(plan))

    if executor == "dask":
        run_dask(run_shard, plan.experiments, missing, scheduler, commit)
        analyse()
    else:
        run_local(run_shard, plan.experiments, missing, workers, commit, alongside=analyse)

    found = analysis[0]
    loops = found.loops
    n_levels, n_real = plan.levels.size, plan.realizations
    n_tasks, n_a = loops[0].reference.n_tasks, loops[0].n_params
    theta = np.empty((n_levels, n_real, n_tasks, n_a))
    rms = np.empty((n_levels, n_real, n_tasks))
    failed = np.empty((n_levels, n_real), dtype=np.int64)
    for spec in specs:
        arrays = results[spec.name]
        theta[spec.level_index, spec.start : spec.stop] = arrays["theta"]
        rms[spec.level_index, spec.start : spec.stop] = arrays["rms_error"]
        failed[spec.level_index, spec.start : spec.stop] = arrays["failed_at"]
    ok = failed < 0
    stats = level_statistics(theta, rms, ok)
    notes = [f"discarded a damaged shard (recomputed): {p}" for p in damaged]
    notes.extend(found.notes)
    outcome = SweepOutcome(plan, loops, theta, rms, failed, stats, found.theory,
                           found.theory_std, found.theta_noise_free, tuple(notes), resumed,
                           len(missing), output, found.curve, found.crb_std, found.shares,
                           *found.applies)  # fmt: skip
    outcome = dataclasses.replace(outcome, groups=store.write_sweep(outcome.output, outcome,
                                                                    force=force))  # fmt: skip
    left = store.remove_shards(folder)  # the result is written: cleaning up cannot fail it
    if left:
        import warnings

        warnings.warn(f"{folder}: kept, it holds files ffopt did not write: "
                      f"{', '.join(p.name for p in left[:5])}", stacklevel=2)  # fmt: skip
    return outcome


@dataclass(frozen=True)
class SweepAnalyses:
    """Everything of a sweep that needs no Monte Carlo result (:func:`analyses_of`); the
    fields of :class:`SweepOutcome` of the same names, as stored."""

    loops: tuple[PreparedLoop, ...]
    theta_noise_free: np.ndarray  # (L, n_tasks, n_a)
    notes: tuple[str, ...]
    theory: np.ndarray  # (L, n_tasks, n_a)
    theory_std: np.ndarray  # (L, n_tasks, n_a)
    shares: np.ndarray | None  # (L, n_tasks), SweepOutcome.theory_noise_share
    applies: tuple[np.ndarray | None, np.ndarray | None]  # SweepOutcome.theory_*_applies
    curve: tuple[np.ndarray, np.ndarray] | None
    crb_std: np.ndarray | None  # (L, n_tasks, n_a)


def analyses_of(plan: SweepPlan) -> SweepAnalyses:
    """Each point's loop, noise-free estimates, theory (mean, spread, where it applies),
    theory curve, Cramer-Rao bound, and the notes they give."""
    loops = tuple(prepared(e)[0] for e in plan.experiments)
    n_tasks = loops[0].reference.n_tasks
    theta_noise_free = np.stack([_noise_free(e) for e in plan.experiments])
    notes: list[str] = []
    predictions = [_prediction(loop, float(v), notes) for loop, v in zip(loops, plan.levels,
                                                                        strict=True)]  # fmt: skip
    if any(loop.changes for loop in loops) and loops[0].experiment.estimator.theory:
        notes.append("no theory: the plant changes during the run (the theory is for a "
                     "time-invariant loop)")  # fmt: skip
    notes.extend(dict.fromkeys(p.note for p in predictions if p.note))
    shares = _shares(predictions, plan.levels, n_tasks, notes)
    return SweepAnalyses(
        loops=loops,
        theta_noise_free=theta_noise_free,
        notes=tuple(notes),
        theory=np.stack([p.theta for p in predictions]),
        theory_std=np.stack([p.std for p in predictions]),
        shares=shares,
        applies=applicability(predictions, shares),
        curve=theory_curve(loops[0], plan.levels) if plan.noise_sweep else None,
        crb_std=bounds(loops, plan.levels, theta_noise_free),
    )


def _expected(plan: SweepPlan, spec) -> dict[str, tuple[tuple, str]]:
    """The arrays a committed shard must hold: shapes and dtype kinds."""
    loop = prepared(plan.experiments[spec.level_index])[0]
    n, n_tasks, n_a = spec.stop - spec.start, loop.reference.n_tasks, loop.n_params
    return {"theta": ((n, n_tasks, n_a), "f"), "rms_error": ((n, n_tasks), "f"),
            "failed_at": ((n,), "iu")}  # fmt: skip


#: Points whose loops are prepared and kernels loaded before forking (the rest in the workers).
WARM_UP_POINTS = 64


@functools.lru_cache(maxsize=64)
def _noise_free(experiment) -> np.ndarray:
    """(n_tasks, n_a): the per-task estimates of the experiment without noise."""
    loop, inputs = prepared(experiment)
    return run_lanes(loop, np.zeros((loop.n_samples, 1)), 0.0, inputs=inputs).tasks.theta[0]


def _shares(predictions, levels, n_tasks: int, notes: list[str]) -> np.ndarray | None:
    """(L, n_tasks) noise shares of the theory, with a note naming the levels where it is too
    large for the first-order theory; None where no prediction computes them."""
    if all(p.noise_share is None for p in predictions):
        return None
    shares = np.stack([np.full(n_tasks, np.nan) if p.noise_share is None else p.noise_share
                       for p in predictions])  # fmt: skip
    with np.errstate(invalid="ignore"):
        over = np.nanmax(np.where(np.isfinite(shares), shares, np.nan), axis=1,
                         initial=0.0) > THEORY_SHARE_LIMIT  # fmt: skip
    if np.any(over):
        worst = [f"{v:g} ({100 * np.nanmax(row):.0f} %)" for v, row, bad
                 in zip(levels, shares, over, strict=True) if bad]  # fmt: skip
        what = ("first-order theory" if any(p.mean_expansion for p in predictions)
                else "first-order theory of the spread (its mean holds)")  # fmt: skip
        notes.append(f"{what} does not apply at noise variance "
                     f"{', '.join(worst)}: the noise is more than "
                     f"{100 * THEORY_SHARE_LIMIT:.0f} % of the normal (IV) matrix it linearises "
                     "around (/sweep/theory_noise_share)")  # fmt: skip
    return shares


def applicability(predictions, shares) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(L, n_tasks) int8 each, 1 where the theory's mean and its spread apply: the spread where
    the noise's share (``shares``) is at most :data:`~ffopt.schema.THEORY_SHARE_LIMIT` (or
    unknown), the mean likewise where it is an expansion in the noise
    (``BiasPrediction.mean_expansion``) and everywhere where it is not.  The theory says
    this, so that readers (the report's figures) need not know which theory is which."""
    if shares is None:
        return None, None
    with np.errstate(invalid="ignore"):
        std = ~(shares > THEORY_SHARE_LIMIT)
    mean = np.stack([row | (not p.mean_expansion) for row, p in zip(std, predictions,
                                                                   strict=True)])  # fmt: skip
    return mean.astype(np.int8), std.astype(np.int8)


def bounds(loops, levels, theta_noise_free) -> np.ndarray | None:
    """(L, n_tasks, n_a): each point's Cramer-Rao bound, with the feedforward the noise-free
    run had in use in each task (the data the estimator sees, to first order); None for an
    estimator that does not estimate."""
    if not loops[0].experiment.estimator.estimates:
        return None
    points = zip(loops, levels, theta_noise_free, strict=True)
    return np.stack([cramer_rao_std(loop, float(v), in_use_after(loop, clean))
                     for loop, v, clean in points])  # fmt: skip


#: Points of the stored theory curve (a noise sweep's figures draw it as a line).
CURVE_POINTS = 25


def theory_curve(loop: PreparedLoop, levels: np.ndarray,
                 points: int = CURVE_POINTS) -> tuple[np.ndarray, np.ndarray] | None:  # fmt: skip
    """The theory's mean on ``points`` log-spaced variances over the positive swept levels, or
    None where no theory applies (or it is singular or overflows somewhere on the grid)."""
    positive = levels[levels > 0]
    if positive.size < 2 or not applies(loop):
        return None
    grid = np.geomspace(positive.min(), positive.max(), points)
    try:
        return grid, np.stack([predict(loop, float(v), spread=False).theta for v in grid])
    except (np.linalg.LinAlgError, ArithmeticError, TheoryTooCostly):  # no curve
        return None


def _prediction(loop: PreparedLoop, variance: float, notes: list[str]) -> BiasPrediction:
    """The theory at one point, or NaN with a note where it is singular or overflows."""
    try:
        return predict(loop, variance)
    except TheoryTooCostly as exc:
        if str(exc) not in notes:
            notes.append(str(exc))
        nan = np.full((loop.reference.n_tasks, loop.n_params), np.nan)
        return BiasPrediction(nan, nan, nan[0])
    except (np.linalg.LinAlgError, ArithmeticError) as exc:  # no prediction there
        nan = np.full((loop.reference.n_tasks, loop.n_params), np.nan)
        why = ("the theory's matrix is singular (a basis function repeated, or no "
               "excitation)" if isinstance(exc, np.linalg.LinAlgError)
               else "the theory overflows at this variance")  # fmt: skip
        notes.append(f"no prediction at noise variance {variance:g}: {why}")
        return BiasPrediction(nan, nan, nan[0])
