"""Monte Carlo noise sweeps: plan, shard workers, executors, statistics (issue: sweep noise).

The numerics (``worker``, ``statistics``) are plain functions; ``runner`` orchestrates shards
through :mod:`ffopt.store` and an executor (local processes or dask.distributed).
"""

from ffopt.sweep.levels import parse_levels
from ffopt.sweep.plan import ShardSpec, SweepPlan, make_plan
from ffopt.sweep.runner import SweepOutcome, run_sweep

__all__ = ["ShardSpec", "SweepOutcome", "SweepPlan", "make_plan", "parse_levels", "run_sweep"]
