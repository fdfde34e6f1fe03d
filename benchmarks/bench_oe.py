"""Output error against least squares, per sample-step of a sweep (issue: batch OE at most 10x
batch LS, online OE at most 3x online RLS).

Each figure is the wall time of a whole ``ffopt sweep noise configs/paper.yaml`` command (the
paper case, 8 tasks of 980 samples, three noise levels, ``--jobs 2``, compiled code cached by
a warm-up run first), divided by its sample-steps; the estimator is set with ``--set``.  The
kernel alone (no noise generation, no statistics, no theory) is timed by
``benchmarks/bench_kernel.py`` (rows ``batch-oe`` and ``online-oe``).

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
    steps = 3 * args.realizations * SAMPLES
    rates = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, estimator in ESTIMATORS.items():
            wall(estimator, 8, tmp)  # compile or load the driver
            best = min(wall(estimator, args.realizations, tmp) for _ in range(args.repeats))
            rates[name] = best / steps * 1e9
            print(f"{name:11} {best:7.2f} s  {rates[name]:6.2f} ns/sample-step  "
                  f"({steps / best / 1e6:.1f} M/s)", flush=True)  # fmt: skip
    print(f"\nbatch OE / batch LS: {rates['batch OE'] / rates['batch LS']:.2f}x; "
          f"online OE / online RLS: {rates['online OE'] / rates['online RLS']:.2f}x "
          f"({steps:.2e} sample-steps each)")  # fmt: skip


if __name__ == "__main__":
    main()
