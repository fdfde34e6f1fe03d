"""Benchmark of `ffopt report` on a sweep: the report only reads (no theory, no `prepare`).

A 4-level x 20-realization noise sweep (default: batch LS on the paper case, ``configs/
paper_bias_sweep.yaml``; ``--config`` another, e.g. ``configs/flexible.yaml``; levels
1e-15 .. 1e-12) is computed once per checkout with that
checkout's own ``ffopt``; then ``ffopt report SWEEP --out DIR --force`` is timed as a whole
command (best of ``--repeats``), and so is the report of one run, beside ``python -c pass``.
``--root DIR`` times another checkout (e.g. the commit before a change) with the same script,
so that both are measured on this machine in one session.

Run with ``.venv/bin/python benchmarks/bench_report.py [--root OTHER] [--repeats N]``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def best_wall(cmd: list[str], cwd: Path, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        subprocess.run(cmd, check=True, cwd=cwd, capture_output=True)
        best = min(best, time.perf_counter() - start)
    return best


def measure(root: Path, repeats: int, config: str, sets: list[str]) -> dict[str, float]:
    ffopt = str(root / ".venv" / "bin" / "ffopt")
    python = str(root / ".venv" / "bin" / "python")
    with tempfile.TemporaryDirectory() as tmp:
        sweep, run = Path(tmp) / "sweep.h5", Path(tmp) / "run.h5"
        subprocess.run([ffopt, "sweep", "noise", config, "--levels",
                        "1e-15:1e-12:4", "--realizations", "20", "-q", "-o", str(sweep),
                        *(a for x in sets for a in ("--set", x))],
                       check=True, cwd=root, capture_output=True)  # fmt: skip
        subprocess.run([ffopt, "run", "configs/paper_online_noisy.yaml", "-q", "-o", str(run)],
                       check=True, cwd=root, capture_output=True)  # fmt: skip
        return {
            "python -c pass": best_wall([python, "-c", "pass"], root, repeats),
            "report of the 4 x 20 sweep": best_wall(
                [ffopt, "report", str(sweep), "--out", f"{tmp}/rs", "--force"], root, repeats
            ),
            "report of one run": best_wall(
                [ffopt, "report", str(run), "--out", f"{tmp}/rr", "--force"], root, repeats
            ),
        }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, default=None, help="another checkout to time too")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--config", default="configs/paper_bias_sweep.yaml",
                        help="the swept config (a path inside each checkout)")  # fmt: skip
    parser.add_argument("--set", action="append", default=[], help="an override, as ffopt's")
    args = parser.parse_args()
    roots = [ROOT] + ([args.root.resolve()] if args.root else [])
    results = {root: measure(root, args.repeats, args.config, args.set) for root in roots}
    print(f"sweep: {args.config} {' '.join(args.set)}, 4 levels 1e-15 .. 1e-12, 20 realizations")
    names = list(results[ROOT])
    header = f"{'':32s}" + "".join(f"{str(r)[-28:]:>30s}" for r in roots)
    print(header)
    for name in names:
        print(f"{name:32s}" + "".join(f"{results[r][name]:>28.2f} s" for r in roots))
    if args.root:
        key = "report of the 4 x 20 sweep"
        print(f"speed-up of the sweep report: {results[roots[1]][key] / results[ROOT][key]:.1f}x")


if __name__ == "__main__":
    sys.exit(main())
