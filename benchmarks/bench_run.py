"""Benchmark of `ffopt run configs/paper.yaml` (issue: "about a second beyond Python start-up").

Measures, on this machine:
* wall time of the whole command (subprocess, compiled kernel already cached), best of N,
  against a bare ``python -c pass``;
* the kernel alone, ns per sample, for each estimator mode, one realization (a run) and
  64 realizations in lockstep (a sweep);
* the hand-written paper-only loop of ``benchmarks/handwritten.py`` as the yardstick.

Run with ``make bench`` or ``.venv/bin/python benchmarks/bench_run.py``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))


def best_wall(cmd: list[str], repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        subprocess.run(cmd, check=True, cwd=ROOT, capture_output=True)
        best = min(best, time.perf_counter() - start)
    return best


def kernel_ns_per_sample(loop, lanes: int, repeats: int = 5) -> float:
    from ffopt.simulation.run import kernel_inputs, run_lanes

    inputs = kernel_inputs(loop)
    z = np.random.default_rng(0).standard_normal((loop.n_samples, lanes))
    run_lanes(loop, z, 3e-7, inputs=inputs)  # compile / load from cache
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        run_lanes(loop, z, 3e-7, inputs=inputs)
        best = min(best, time.perf_counter() - start)
    return best / (loop.n_samples * lanes) * 1e9


def _polynomials(loop) -> tuple[np.ndarray, ...]:
    """The hand-written loop's q^-1 polynomials (plant, controller, shaper): the paper's own
    form, which ffopt keeps as the stored description (docs/theory.md §1b)."""
    return (loop.discrete_plant.num, loop.discrete_plant.den, loop.discrete_feedback.num,
            loop.discrete_feedback.den, loop.feedforward.shaper)  # fmt: skip


def main() -> None:
    from handwritten import paper_online_loop

    from ffopt.simulation import prepare
    from tests.conftest import paper_experiment

    python = sys.executable
    ffopt = str(Path(python).with_name("ffopt"))
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "paper.h5")
        cmd = [ffopt, "run", "configs/paper.yaml", "-q", "--force", "-o", out]
        subprocess.run(cmd, check=True, cwd=ROOT, capture_output=True)  # warm the cache
        run_wall = best_wall(cmd, 5)
    bare = best_wall([python, "-c", "pass"], 5)
    print(f"ffopt run configs/paper.yaml : {run_wall:.3f} s wall (best of 5)")
    print(f"python -c pass               : {bare:.3f} s")
    print(f"beyond Python start-up       : {run_wall - bare:.3f} s")
    print()
    print(f"{'mode':8} {'1 lane [ns/sample]':>20} {'64 lanes [ns/sample-step]':>27}")
    for mode in ("none", "batch", "online"):
        loop = prepare(paper_experiment(f"estimator.mode={mode}", "noise.variance=1e-13"))
        one, many = kernel_ns_per_sample(loop, 1), kernel_ns_per_sample(loop, 64)
        print(f"{mode:8} {one:20.1f} {many:27.1f}")
    loop = prepare(paper_experiment("noise.variance=1e-13"))
    args = (*_polynomials(loop), np.array(loop.feedforward.basis[0]), loop.r_shaped,
            loop.r_basis[:, 0].copy(), 3e-7 * np.random.default_rng(0).standard_normal(
                loop.n_samples), loop.reference.task_starts, 1e3)  # fmt: skip
    paper_online_loop(*args)
    best = np.inf
    for _ in range(5):
        start = time.perf_counter()
        paper_online_loop(*args)
        best = min(best, time.perf_counter() - start)
    print(f"hand-written paper loop (online, 1 lane): {best / loop.n_samples * 1e9:.1f} ns/sample")


if __name__ == "__main__":
    main()
