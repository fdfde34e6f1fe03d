"""What a sweep computes, split into shards, and the key that identifies it."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass

import numpy as np

from ffopt._version import NORMALS, __version__
from ffopt.simulation.experiment import Experiment

#: Bit generator of every noise stream (stored with the results).
BIT_GENERATOR = "PCG64"
#: Realizations simulated side by side in one kernel call (shards are sized in multiples).
#: Each sample costs the kernel a fixed ~120 ns besides its cost per lane, so wider calls are
#: cheaper per sample-step: a 1e9-step paper sweep's shards took 7-10 % less time at 128 than
#: at 64 (benchmarks/bench_sweep.py); the noise block (N, LANES) of a worker doubles with it.
LANES = 128


@dataclass(frozen=True)
class ShardSpec:
    """Realizations ``[start, stop)`` of noise level ``level_index``."""

    level_index: int
    level: float
    start: int
    stop: int

    @property
    def name(self) -> str:
        return f"L{self.level_index:04d}-R{self.start:08d}"


@dataclass(frozen=True)
class SweepPlan:
    """What a sweep computes: one experiment and one noise variance per point.

    A noise sweep has the same experiment at every point and the variances as its values; a
    parameter sweep (``sweep param``) has one experiment per value of ``parameter`` and the
    config's variance at every point.  Realization r of a point sees the noise stream keyed
    by (its variance, r), whatever is swept: common random numbers across the values.
    """

    experiments: tuple[Experiment, ...]
    config_yaml: str
    levels: np.ndarray  # (points,) the noise variance of each point
    realizations: int
    shard_size: int
    n_samples: int  # the longest point's
    parameter: str = "noise.variance"
    values: tuple = ()  # the swept values as given (numbers or strings); default: the levels
    log_values: bool = True  # drawn on a log axis (noise levels; sweep param with --log)
    label: str = ""  # what reports call the sweep (not part of its key: a resume may rename)

    @property
    def experiment(self) -> Experiment:
        """The first point's experiment (name, seed and estimator are those of every point
        unless they are what is swept)."""
        return self.experiments[0]

    @property
    def noise_sweep(self) -> bool:
        """The noise variance is what is swept (``sweep noise``, or ``sweep param
        noise.variance``): one experiment at every point, stored as ``sweep noise`` stores it."""
        return self.parameter == "noise.variance"

    @property
    def swept_values(self) -> np.ndarray:
        """The values of ``parameter``: floats where every value is a number, else strings."""
        values = self.values or tuple(float(x) for x in self.levels)
        if all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
            return np.asarray(values, dtype=float)
        return np.asarray([str(v) for v in values], dtype=object)

    @property
    def key(self) -> str:
        """Hash of everything the results depend on (config, points, counts, versions)."""
        payload = {
            "config": self.config_yaml,
            "levels": [float(x).hex() for x in self.levels],
            "realizations": self.realizations,
            "shard_size": self.shard_size,
            "ffopt": __version__,
            "numpy": np.__version__,
            "bit_generator": BIT_GENERATOR,
            "normals": NORMALS,
        }
        if self.parameter != "noise.variance" or self.values:
            payload["parameter"] = self.parameter
            payload["values"] = [repr(v) for v in self.values]
        return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()

    @property
    def experiment_key(self) -> str:
        """Equal for sweeps of the same experiment by different methods of one procedure (LS
        and IV, batch or online), which the report compares side by side: a hash of the
        points' experiments without their names and with each estimator reduced to
        :meth:`~ffopt.estimators.base.EstimatorDefaults.procedure_settings`, the swept key and
        the points."""
        import dataclasses

        points = [repr(dataclasses.replace(e, name="", estimator=e.estimator.procedure_settings()))
                  for e in self.experiments]  # fmt: skip
        payload = {
            "points": points,
            "levels": [float(x).hex() for x in self.levels],
            "parameter": self.parameter,
            "values": [repr(v) for v in self.values],
        }
        return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()

    @property
    def bit_generator(self) -> str:
        return BIT_GENERATOR

    @property
    def n_shards(self) -> int:
        """``len(self.shards())``, without listing them (a refused sweep may ask for 1e12)."""
        return self.levels.size * -(-self.realizations // self.shard_size)

    def shards(self) -> list[ShardSpec]:
        return [
            ShardSpec(i, float(level), start, min(start + self.shard_size, self.realizations))
            for i, level in enumerate(self.levels)
            for start in range(0, self.realizations, self.shard_size)
        ]


def default_shard_size(n_samples: int, realizations: int) -> int:
    """About 2^24 sample-steps per shard (0.1-0.2 s of one core), in whole kernel calls: few
    enough commits (each two fsyncs) that writing never holds the workers up, small enough
    that a killed sweep loses little and the last shards keep both cores busy."""
    size = max(LANES, (1 << 24) // max(n_samples, 1) // LANES * LANES)
    return min(size, max(realizations, 1))


def make_plan(
    experiment: Experiment | tuple[Experiment, ...],
    config_yaml: str,
    levels: np.ndarray,
    realizations: int,
    n_samples: int,
    shard_size: int | None = None,
    parameter: str = "noise.variance",
    values: tuple = (),
    log_values: bool = True,
) -> SweepPlan:
    """A plan; ``experiment`` is one experiment for every level (noise sweep) or one per
    level (parameter sweep)."""
    levels = np.asarray(levels, float)
    experiments = experiment if isinstance(experiment, tuple) else (experiment,) * levels.size
    if len(experiments) != levels.size:
        raise ValueError("one experiment per level")
    size = shard_size or default_shard_size(n_samples, realizations)
    return SweepPlan(experiments, config_yaml, levels, realizations, size, n_samples,
                     parameter, tuple(values), log_values)  # fmt: skip
