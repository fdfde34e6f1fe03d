"""What a sweep computes, split into shards, and the key that identifies it."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass

import numpy as np

from ffopt import __version__
from ffopt.simulation.experiment import Experiment

#: Bit generator of every noise stream (stored with the results).
BIT_GENERATOR = "PCG64"
#: Realizations simulated side by side in one kernel call (shards are sized in multiples).
LANES = 64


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
    experiment: Experiment
    config_yaml: str
    levels: np.ndarray
    realizations: int
    shard_size: int
    n_samples: int

    @property
    def key(self) -> str:
        """Hash of everything the results depend on (config, levels, counts, versions)."""
        payload = {
            "config": self.config_yaml,
            "levels": [float(x).hex() for x in self.levels],
            "realizations": self.realizations,
            "shard_size": self.shard_size,
            "ffopt": __version__,
            "numpy": np.__version__,
            "bit_generator": BIT_GENERATOR,
        }
        return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()

    def shards(self) -> list[ShardSpec]:
        return [
            ShardSpec(i, float(level), start, min(start + self.shard_size, self.realizations))
            for i, level in enumerate(self.levels)
            for start in range(0, self.realizations, self.shard_size)
        ]


def default_shard_size(n_samples: int, realizations: int) -> int:
    """About 2^22 sample-steps per shard (a fraction of a second), in whole kernel calls."""
    size = max(LANES, (1 << 22) // max(n_samples, 1) // LANES * LANES)
    return min(size, max(realizations, 1))


def make_plan(
    experiment: Experiment,
    config_yaml: str,
    levels: np.ndarray,
    realizations: int,
    n_samples: int,
    shard_size: int | None = None,
) -> SweepPlan:
    size = shard_size or default_shard_size(n_samples, realizations)
    return SweepPlan(experiment, config_yaml, np.asarray(levels, float), realizations, size,
                     n_samples)  # fmt: skip
