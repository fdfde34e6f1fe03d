"""Monte Carlo sweeps over noise levels or any config key: plan, shard workers, executors,
statistics.

The numerics (``worker``, ``statistics``) are plain functions; ``runner`` orchestrates shards
through :mod:`ffopt.store` and an executor (local processes or dask.distributed).
"""

from ffopt.sweep.levels import parse_levels, parse_values
from ffopt.sweep.plan import ShardSpec, SweepPlan, make_plan
from ffopt.sweep.runner import SweepOutcome, run_sweep

__all__ = [
    "ShardSpec",
    "SweepOutcome",
    "SweepPlan",
    "make_plan",
    "parse_levels",
    "parse_values",
    "run_sweep",
]
