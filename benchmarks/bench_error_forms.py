"""The two forms of the feedback error, kept (stored by stage 1) or not (recomputed by its
readers), by number of lanes: where :data:`ffopt.kernel.plant.UNKEPT_LANES` comes from.

For the paper's loop with estimators none, batch LS and online RLS (n_a = 1, noise variance
1e-13), each form's driver is timed at 1, 2, 3, 4, 8, 16 and 64 lanes in ``--processes``
fresh processes (the forms alternating within each), best of ``--repeats`` calls, in ns per
sample-step.  Both forms give the same bits (``tests/test_kernel.py``).

Run with ``.venv/bin/python benchmarks/bench_error_forms.py [--repeats N] [--processes P]``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
LANES = (1, 2, 3, 4, 8, 16, 64)
MODES = {"none": "estimator={mode: none}", "batch": "estimator={mode: batch}",
         "online": "estimator={mode: online}"}  # fmt: skip


def measure(repeats: int) -> dict[str, list[float]]:
    """{"mode/lanes/kept|unkept": ns per sample-step} in this process."""
    import ffopt.kernel.driver as driver_module
    from ffopt.simulation import prepare
    from ffopt.simulation.run import kernel_inputs, run_lanes
    from tests.conftest import paper_experiment

    table = {}
    for mode, estimator in MODES.items():
        loop = prepare(paper_experiment(estimator, "noise.variance=1e-13", "tasks=24"))
        inputs = kernel_inputs(loop)
        for lanes in LANES:
            z = np.random.default_rng(0).standard_normal((loop.n_samples, lanes))
            best = {True: np.inf, False: np.inf}
            for _ in range(repeats):
                for keep in (True, False):
                    driver_module.keeps_feedback_error = lambda *args, keep=keep: keep
                    run_lanes(loop, z, 3e-7, inputs=inputs)  # loaded (or compiled) once
                    start = time.perf_counter()
                    run_lanes(loop, z, 3e-7, inputs=inputs)
                    best[keep] = min(best[keep], time.perf_counter() - start)
            for keep, name in ((True, "kept"), (False, "unkept")):
                table[f"{mode}/{lanes}/{name}"] = best[keep] / (loop.n_samples * lanes) * 1e9
    return table


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--processes", type=int, default=4)
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        sys.path.insert(0, str(ROOT))
        print(json.dumps(measure(args.repeats)))
        return
    runs = []
    for _ in range(args.processes):
        cmd = [sys.executable, __file__, "--child", "--repeats", str(args.repeats)]
        runs.append(json.loads(subprocess.run(cmd, check=True, capture_output=True,
                                              text=True).stdout))  # fmt: skip
    best = {key: min(run[key] for run in runs) for key in runs[0]}
    print(f"{'estimator':10} {'lanes':>5} {'kept':>8} {'unkept':>8} {'unkept/kept':>12}")
    for mode in MODES:
        for lanes in LANES:
            kept, unkept = best[f"{mode}/{lanes}/kept"], best[f"{mode}/{lanes}/unkept"]
            print(f"{mode:10} {lanes:5d} {kept:8.2f} {unkept:8.2f} {unkept / kept - 1:+11.1%}")


if __name__ == "__main__":
    main()
