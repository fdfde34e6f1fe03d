"""Output error against least squares, per sample-step of a sweep (issue: batch OE at most 10x
batch LS, online OE at most 3x online RLS).

Each figure comes from the wall time of whole ``ffopt sweep noise configs/paper.yaml``
commands (the paper case, 8 tasks of 980 samples, three noise levels, ``--jobs 2``, compiled
code cached by a warm-up run first; the estimator set with ``--set``): the whole command per
sample-step, and the marginal cost per sample-step between ``R/10`` and ``R`` realizations,
which leaves out what does not grow with the realizations (start-up, the theory: LS's with its
inherited term is the dearest).  The kernel alone (no noise generation, no statistics, no
theory) is timed by ``benchmarks/bench_kernel.py`` (rows ``batch-oe`` and ``online-oe``).

Usage: ``.venv/bin/python benchmarks/bench_oe.py [--realizations R] [--repeats K]``
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FFOPT = str(Path(sys.executable).with_name("ffopt"))
LEVELS = "1e-14,1e-13,1e-12"
SAMPLES = 7840  # per realization of configs/paper.yaml
ESTIMATORS = {
    "batch LS": "{mode: batch}",
    "batch OE": "{mode: batch, method: oe}",
    "online RLS": "{mode: online}",
    "online OE": "{mode: online, method: oe}",
}


def wall(estimator: str, realizations: int, tmp: str) -> float:
    out = Path(tmp) / "s.h5"
    cmd = [FFOPT, "sweep", "noise", "configs/paper.yaml", "--levels", LEVELS, "--realizations",
           str(realizations), "--jobs", "2", "-q", "--force", "-o", str(out), "--set",
           f"estimator={estimator}"]  # fmt: skip
    start = time.perf_counter()
    subprocess.run(cmd, cwd=ROOT, check=True)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--realizations", type=int, default=4000)
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    small = max(args.realizations // 10, 1)
    steps, small_steps = (3 * r * SAMPLES for r in (args.realizations, small))
    whole, marginal = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, estimator in ESTIMATORS.items():
            wall(estimator, 8, tmp)  # compile or load the driver
            big = min(wall(estimator, args.realizations, tmp) for _ in range(args.repeats))
            little = min(wall(estimator, small, tmp) for _ in range(args.repeats))
            whole[name] = big / steps * 1e9
            marginal[name] = (big - little) / (steps - small_steps) * 1e9
            print(f"{name:11} {big:7.2f} s  whole {whole[name]:6.2f} ns/sample-step  "
                  f"marginal {marginal[name]:6.2f} ns/sample-step", flush=True)  # fmt: skip
    for word, table in (("whole command", whole), ("marginal", marginal)):
        print(
            f"{word}: batch OE / batch LS {table['batch OE'] / table['batch LS']:.2f}x, "
            f"online OE / online RLS {table['online OE'] / table['online RLS']:.2f}x"
        )
    print(f"({steps:.2e} and {small_steps:.2e} sample-steps)")


if __name__ == "__main__":
    main()
