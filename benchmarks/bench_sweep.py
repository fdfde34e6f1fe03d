"""Benchmark of `ffopt sweep noise` (issue: >= 50 M sample-steps/s, memory < 1 GiB).

Measures on this machine, each as the wall time of a whole command (start-up included):

1. the paper case (online RLS, 7840 samples per realization) at ~1e8 and ~1e9 sample-steps,
   ``--jobs 2``: sample-steps per second;
2. a hand-written compiled loop doing the same work (the same keyed noise streams and the
   paper-only loop of ``benchmarks/handwritten.py``, the same two processes);
3. a naive per-sample Python loop (one realization, extrapolated);
4. peak resident memory of the whole process tree for 10,000 realizations of 99,960 samples.

Usage: ``.venv/bin/python benchmarks/bench_sweep.py [--skip-memory] [--skip-large]``
"""

from __future__ import annotations

import argparse
import multiprocessing
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))
FFOPT = str(Path(sys.executable).with_name("ffopt"))
LEVELS = "1e-14,1e-13,1e-12"


def sweep_wall(realizations: int, extra: list[str], tmp: str) -> tuple[float, int | None]:
    out = Path(tmp) / f"s{realizations}.h5"
    cmd = [FFOPT, "sweep", "noise", "configs/paper.yaml", "--levels", LEVELS,
           "--realizations", str(realizations), "--jobs", "2", "-q", "--force", "-o", str(out),
           *extra]  # fmt: skip
    start = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=ROOT)
    peak = track_rss(proc)
    assert proc.returncode == 0
    return time.perf_counter() - start, peak


def track_rss(proc: subprocess.Popen) -> int | None:
    """Peak summed RSS [bytes] of ``proc`` and its children, polled every 20 ms."""
    try:
        import psutil
    except ImportError:  # pragma: no cover
        proc.wait()
        return None
    root = psutil.Process(proc.pid)
    peak = 0
    while proc.poll() is None:
        try:
            procs = [root, *root.children(recursive=True)]
            peak = max(peak, sum(p.memory_info().rss for p in procs))
        except psutil.Error:
            pass
        time.sleep(0.02)
    return peak


def _hand_worker(args):
    from handwritten import paper_online_loop

    from ffopt.simulation import prepare
    from ffopt.simulation.noise import keyed_normals
    from ffopt.sweep.worker import realization_key
    from tests.conftest import paper_experiment

    jobs = args
    loop = prepare(paper_experiment())
    fixed = [
        np.array(p)
        for p in (
            loop.discrete_plant.num,
            loop.discrete_plant.den,
            loop.discrete_feedback.num,
            loop.discrete_feedback.den,
            loop.feedforward.shaper,
        )
    ]
    fixed.append(np.array(loop.feedforward.basis[0]))  # the paper's own q^-1 form
    r_basis = loop.r_basis[:, 0].copy()
    z = np.empty((loop.n_samples, 1))
    for level, realization in jobs:
        bits = realization_key(level, realization)[0]
        keyed_normals(loop.experiment.seed, (bits,), realization, z)  # the same streams
        paper_online_loop(*fixed, loop.r_shaped, r_basis, np.sqrt(level) * z[:, 0],
                          loop.reference.task_starts, 1e3)  # fmt: skip
    return len(jobs)


def hand_written_wall(realizations: int) -> float:
    """The same work with the hand-written loop: 2 forked processes, start-up included."""
    levels = [float(x) for x in LEVELS.split(",")]
    work = [(lv, r) for lv in levels for r in range(realizations)]
    start = time.perf_counter()
    ctx = multiprocessing.get_context("spawn")  # fresh interpreters, like the CLI's start-up
    with ctx.Pool(2) as pool:
        pool.map(_hand_worker, [work[0::2], work[1::2]])
    return time.perf_counter() - start


def naive_python_ns_per_sample() -> float:
    """The paper loop as plain per-sample Python with numpy scalars, one realization."""
    from ffopt.simulation import prepare
    from tests.conftest import paper_experiment

    loop = prepare(paper_experiment())
    pn, pd, cn, cd, sh = (tuple(float(x) for x in c) for c in (
        loop.discrete_plant.num, loop.discrete_plant.den, loop.discrete_feedback.num,
        loop.discrete_feedback.den, loop.feedforward.shaper))  # fmt: skip
    g = np.array(loop.feedforward.basis[0])
    v = np.sqrt(1e-13) * np.random.default_rng(0).standard_normal(loop.n_samples)
    n = loop.n_samples
    u, y, ym, e, f = (np.zeros(n + 2) for _ in range(5))
    theta, P = np.zeros(1), 1e3 * np.eye(1)
    start = time.perf_counter()
    for k in range(n):
        m = k + 2
        y[m] = pn[1] * u[m - 1] + pn[2] * u[m - 2] - pd[1] * y[m - 1] - pd[2] * y[m - 2]
        ym[m] = y[m] + v[k]
        e[m] = loop.r_shaped[k] - ym[m]
        f[m] = (
            cn[0] * e[m] + cn[1] * e[m - 1] + cn[2] * e[m - 2] - cd[1] * f[m - 1] - cd[2] * f[m - 2]
        )
        phi = np.array([g @ ym[m - 2 : m + 1][::-1]])
        ubar = sh[1] * u[m - 1] + sh[2] * u[m - 2]
        p_phi = P @ phi
        gain = p_phi / (1.0 + phi @ p_phi)
        theta = theta + gain * (ubar - phi @ theta)
        P = P - np.outer(gain, p_phi)
        u[m] = f[m] + theta @ loop.r_basis[k]
    return (time.perf_counter() - start) / n * 1e9


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--skip-memory", action="store_true")
    parser.add_argument("--skip-large", action="store_true")
    args = parser.parse_args()
    n = 7840
    with tempfile.TemporaryDirectory() as tmp:
        sweep_wall(16, [], tmp)  # compile / warm the cache
        print(f"{'sample-steps':>14} {'ffopt sweep':>13} {'hand-written':>13} {'ratio':>6}")
        for realizations in [4300] + ([] if args.skip_large else [43000]):
            steps = 3 * realizations * n
            wall, _ = sweep_wall(realizations, [], tmp)
            hand = hand_written_wall(realizations)
            print(f"{steps:14.3g} {steps / wall / 1e6:9.1f} M/s {steps / hand / 1e6:9.1f} M/s "
                  f"{wall / hand:6.2f}   ({wall:.2f} s vs {hand:.2f} s)")  # fmt: skip
        naive = naive_python_ns_per_sample()
        print(f"naive per-sample Python loop: {naive:.0f} ns/sample "
              f"= {1e3 / naive:.2f} M sample-steps/s on one core")  # fmt: skip
        if not args.skip_memory:
            # 10,000 realizations of 99,960 samples (102 tasks of 980 samples): 1e9 steps
            cmd_extra = ["--set", "tasks=102"]
            out = Path(tmp) / "mem.h5"
            cmd = [FFOPT, "sweep", "noise", "configs/paper.yaml", "--levels", "1e-13",
                   "--realizations", "10000", "--jobs", "2", "-q", "--force", "-o", str(out),
                   *cmd_extra]  # fmt: skip
            start = time.perf_counter()
            proc = subprocess.Popen(cmd, cwd=ROOT)
            peak = track_rss(proc)
            wall = time.perf_counter() - start
            print(f"10,000 x 99,960 samples: {wall:.1f} s, {1e4 * 99960 / wall / 1e6:.1f} M/s, "
                  f"peak RSS of the process tree {peak / 2**20:.0f} MiB")  # fmt: skip


if __name__ == "__main__":
    main()
