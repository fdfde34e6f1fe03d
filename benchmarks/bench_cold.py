"""Cold against warm: the first run after installation, when numba compiles the drivers.

Measures, on this machine, with a fresh ``NUMBA_CACHE_DIR`` (no compiled code at all):

* ``ffopt run configs/paper.yaml`` cold (compiling), then warm (loading the cache just
  written), best of ``--repeats``; the ratio is the target of "a first run in seconds"
  (at most 4x warm);
* where the cold run's time goes: every function numba compiles, with its own time (its
  callees' compiles subtracted), from numba's compile events in a child process;
* with ``--wheel``: the same first run from ffopt's wheel as ``make wheel`` builds it (with
  the machine code of the examples, ``ffopt/kernel/shipped.py``), installed into a temporary
  folder and run from an empty one, each cold run with a fresh ``NUMBA_CACHE_DIR``, in turns
  with the checkout's cold run (``--rounds`` of each);
* with ``--paper``: ``make paper`` cold and warm (minutes).

Run with ``.venv/bin/python benchmarks/bench_cold.py [--repeats N] [--wheel [--rounds N]]
[--paper]``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FFOPT = [sys.executable, "-m", "ffopt"]

#: The child that reports numba's compile events of one paper run (seconds, own and total).
_PROFILE = """
import sys, time
from numba.core import event
listener = event.RecordingListener()
event.register("numba:compile", listener)
import ffopt
start = time.perf_counter()
ffopt.simulate(sys.argv[1])
print(f"run {time.perf_counter() - start:.2f}")
stack = []
for ts, ev in listener.buffer:
    name = ev.data["dispatcher"].py_func.__qualname__
    if ev.is_start:
        stack.append([name, ts, 0.0])
    else:
        name, t0, inner = stack.pop()
        if stack:
            stack[-1][2] += ts - t0
        print(f"{ts - t0:.2f} {ts - t0 - inner:.2f} {name}")
"""


def _timed(cmd: list[str], env: dict, cwd: Path) -> float:
    start = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=cwd, env=env, capture_output=True)
    return time.perf_counter() - start


def run_cold_warm(repeats: int, site: Path | None = None) -> tuple[float, float]:
    """Seconds of ``ffopt run`` of the paper case with an empty cache, then the best warm;
    ffopt installed in ``site`` where given (else this checkout's)."""
    with tempfile.TemporaryDirectory() as cache, tempfile.TemporaryDirectory() as out:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        if site is not None:
            env["PYTHONPATH"] = str(site)
        cmd = [*FFOPT, "run", str(ROOT / "configs/paper.yaml"), "-q", "--force", "-o",
               str(Path(out) / "paper.h5")]  # fmt: skip
        cold = _timed(cmd, env, Path(out))
        warm = min(_timed(cmd, env, Path(out)) for _ in range(repeats))
    return cold, warm


def install_wheel(folder: Path) -> Path:
    """ffopt's wheel (``make wheel``) installed into ``folder/site``; returns that folder."""
    sys.path.insert(0, str(ROOT))
    from ffopt.kernel import shipped

    wheel = shipped.wheel(folder / "dist", [])
    site = folder / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target",
                    str(site), str(wheel)], check=True, capture_output=True)  # fmt: skip
    return site


def compile_breakdown() -> list[tuple[float, float, str]]:
    """(total, own, name) of every function compiled by a cold paper run, largest own first."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        done = subprocess.run([sys.executable, "-c", _PROFILE, str(ROOT / "configs/paper.yaml")],
                              check=True, cwd=ROOT, env=env, capture_output=True,
                              text=True)  # fmt: skip
    rows = []
    for line in done.stdout.splitlines():
        parts = line.split()
        if parts[0] == "run":
            print(f"  the cold simulation call: {parts[1]} s")
            continue
        rows.append((float(parts[0]), float(parts[1]), parts[2]))
    return sorted(rows, key=lambda r: -r[1])


def paper_cold_warm() -> tuple[float, float]:
    """Seconds of ``make paper`` with an empty cache, then again with it warm."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        cmd = ["make", "-s", "paper"]
        return _timed(cmd, env, ROOT), _timed(cmd, env, ROOT)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--paper", action="store_true", help="also make paper (minutes)")
    parser.add_argument("--wheel", action="store_true", help="also from the built wheel")
    parser.add_argument("--rounds", type=int, default=2, help="cold runs of each, in turns")
    args = parser.parse_args()
    if args.wheel:
        with tempfile.TemporaryDirectory() as tmp:
            start = time.perf_counter()
            site = install_wheel(Path(tmp))
            print(f"make wheel and install: {time.perf_counter() - start:.0f} s")
            for _ in range(args.rounds):
                for name, where in (("checkout", None), ("wheel", site)):
                    cold, warm = run_cold_warm(args.repeats, where)
                    print(f"{name:8s} ffopt run configs/paper.yaml: cold {cold:.2f} s, "
                          f"warm {warm:.2f} s ({cold / warm:.1f}x)")  # fmt: skip
    cold, warm = run_cold_warm(args.repeats)
    print(f"ffopt run configs/paper.yaml: cold {cold:.2f} s, warm {warm:.2f} s "
          f"({cold / warm:.1f}x)")  # fmt: skip
    print("where a cold run compiles (seconds: own, total; own excludes callees' compiles):")
    rows = compile_breakdown()
    for total, own, name in rows[:12]:
        print(f"  {own:6.2f} {total:6.2f}  {name}")
    print(f"  {sum(r[1] for r in rows):6.2f}         all {len(rows)} compiled functions")
    if args.paper:
        cold, warm = paper_cold_warm()
        print(f"make paper: cold {cold:.0f} s, warm {warm:.0f} s ({cold / warm:.1f}x)")


if __name__ == "__main__":
    main()
