"""Start-up and throughput of whole commands, per-stage costs, for one or more checkouts.

What it measures, each as the best and the median of ``--repeats`` fresh processes, the
checkouts taking turns round by round (this VM's speed drifts by up to 2x within minutes:
compare numbers of one run of this script, never across runs; the ratios to the import floor
are of best to best and of median to median; the median CPU time, user + system with the
workers, is printed too, as it moves less with the VM's steal):

* start-up: the import floor (``import numpy, h5py, numba, typer, pydantic, rich, yaml``),
  numba's own initialisation (the target context's registries, loaded the first time any
  compiled function is called or loaded from the cache), ``ffopt --help``, ``ffopt run
  configs/paper.yaml`` and a sweep of 2 realizations x 2 levels, with ffopt's bytecode
  compiled first (as ``pip install`` compiles an installed package's);
* sweeps of the paper case (online RLS, 7840 samples, 3 levels, ``--jobs 2``) at 1e8 and
  1e9 sample-steps: M sample-steps/s of the whole command;
* per stage, on one core: ns per sample-step of making the keyed noise of one kernel call and
  of the kernel itself (paper case, online RLS) at the checkout's lanes per call.

Usage: ``.venv/bin/python benchmarks/bench_throughput.py [--root DIR ...] [--repeats N]
[--skip-large]``; each ``--root`` is a checkout of ffopt (default: this one), run with its own
``NUMBA_CACHE_DIR`` (warmed first, so compiling is excluded).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PYTHON = sys.executable
FLOOR = "import numpy, h5py, numba, typer, pydantic, rich, yaml"
NUMBA_INIT = (
    FLOOR + "; from numba.core.registry import cpu_target; cpu_target.target_context.refresh()"
)
LEVELS = "1e-14,1e-13,1e-12"

STAGES = r"""
import json, sys, time
import numpy as np
from ffopt.config import build_experiment, load_config
from ffopt.simulation import prepare
from ffopt.simulation import noise as noise_module
from ffopt.simulation.run import kernel_inputs, run_lanes
from ffopt.sweep import plan
lanes = plan.LANES
loop = prepare(build_experiment(load_config("configs/paper.yaml", ["noise.variance=1e-13"])))
inputs = kernel_inputs(loop)
n = loop.n_samples
if hasattr(noise_module, "keyed_lane_block"):  # the block made in the kernel's layout
    block = np.empty((n, lanes))
    def make():
        noise_module.keyed_normals(1, (7,), 0, block)
        return block
else:  # rows, then transposed (the worker's way before)
    rows = np.empty((lanes, n))
    def make():
        noise_module.keyed_normals(1, (7,), 0, rows)
        return np.ascontiguousarray(rows.T)
z = make()
run_lanes(loop, z, 3e-7, inputs=inputs)
def best(f, reps=7):
    b = 1e9
    for _ in range(reps):
        t = time.perf_counter(); f(); b = min(b, time.perf_counter() - t)
    return b * 1e9 / (n * lanes)
print(json.dumps({"lanes": lanes, "noise": best(make),
                  "kernel": best(lambda: run_lanes(loop, z, 3e-7, inputs=inputs))}))
"""


def env_for(root: Path) -> dict[str, str]:
    tag = hashlib.sha256(str(root.resolve()).encode()).hexdigest()[:10]
    cache = Path(tempfile.gettempdir()) / f"ffopt-bench-cache-{tag}"
    return dict(os.environ, PYTHONPATH=str(root), NUMBA_CACHE_DIR=str(cache))


def timed(cmd: list[str], root: Path) -> tuple[float, float]:
    """Wall time and CPU time (user + system of the command and the workers it waited for):
    the CPU time moves less with this VM's steal than the wall time does."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=root, env=env_for(root), capture_output=True)
    elapsed = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime
    return elapsed, cpu


def commands(root: Path, tmp: str, large: bool) -> dict[str, tuple[list[str], float]]:
    """name -> (command, sample-steps or 0)."""
    ffopt = [PYTHON, "-m", "ffopt"]
    out = str(Path(tmp) / f"{hashlib.sha256(str(root).encode()).hexdigest()[:6]}")
    sweep = [*ffopt, "sweep", "noise", "configs/paper.yaml", "--jobs", "2", "-q", "--force"]
    cases = {
        "import floor": ([PYTHON, "-c", FLOOR], 0),
        "floor + numba's initialisation": ([PYTHON, "-c", NUMBA_INIT], 0),
        "ffopt --help": ([*ffopt, "--help"], 0),
        "ffopt run configs/paper.yaml": (
            [*ffopt, "run", "configs/paper.yaml", "-q", "--force", "-o", out + "run.h5"],
            0,
        ),
        "sweep, 2 realizations x 2 levels": (
            [*sweep, "--levels", "1e-14,1e-13", "--realizations", "2", "-o", out + "t.h5"],
            0,
        ),
        "sweep, 1e8 sample-steps": (
            [*sweep, "--levels", LEVELS, "--realizations", "4300", "-o", out + "s8.h5"],
            3 * 4300 * 7840,
        ),
    }
    if large:
        cases["sweep, 1e9 sample-steps"] = (
            [*sweep, "--levels", LEVELS, "--realizations", "43000", "-o", out + "s9.h5"],
            3 * 43000 * 7840,
        )
    return cases


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--root", type=Path, action="append")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--skip-large", action="store_true")
    args = parser.parse_args()
    roots = [r.resolve() for r in (args.root or [ROOT])]
    times: dict[tuple[Path, str], list[float]] = {}
    cpus: dict[tuple[Path, str], list[float]] = {}
    stages: dict[Path, dict] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for root in roots:  # warm each checkout's caches: compiling is not measured
            # ffopt's bytecode compiled, as pip does when it installs a wheel: where
            # PYTHONDONTWRITEBYTECODE is set (this VM sets it), every module edited since its
            # .pyc was written would otherwise be compiled from source in every process
            subprocess.run([PYTHON, "-m", "compileall", "-q", "ffopt"], check=True, cwd=root,
                           capture_output=True)  # fmt: skip
            for cmd, _ in list(commands(root, tmp, False).values())[3:5]:
                timed(cmd, root)
        for _ in range(args.repeats):
            for root in roots:
                for name, (cmd, _) in commands(root, tmp, not args.skip_large).items():
                    elapsed, cpu = timed(cmd, root)
                    times.setdefault((root, name), []).append(elapsed)
                    cpus.setdefault((root, name), []).append(cpu)
                proc = subprocess.run(
                    [PYTHON, "-c", STAGES],
                    check=True,
                    cwd=root,
                    env=env_for(root),
                    capture_output=True,
                    text=True,
                )
                got = json.loads(proc.stdout.strip().splitlines()[-1])
                old = stages.get(root)
                stages[root] = (
                    got
                    if old is None
                    else {k: min(v, got[k]) if k != "lanes" else v for k, v in old.items()}
                )
    for root in roots:
        print(f"\n{root}                                best / median")
        floor = times[root, "import floor"]
        for name, (_, steps) in commands(root, "", not args.skip_large).items():
            got = times[root, name]
            t, mid = min(got), statistics.median(got)
            extra = (
                f"{steps / t / 1e6:6.1f} / {steps / mid / 1e6:6.1f} M sample-steps/s"
                if steps
                else f"{t / min(floor):5.2f} / {mid / statistics.median(floor):5.2f}x floor"
            )
            cpu = statistics.median(cpus[root, name])
            print(f"  {name:36s} {t:6.2f} / {mid:6.2f} s  {extra}  (CPU median {cpu:.2f} s)")
        s = stages[root]
        print(
            f"  per sample-step, one core, {s['lanes']} lanes: noise {s['noise']:.2f} ns, "
            f"kernel (online RLS) {s['kernel']:.2f} ns"
        )


if __name__ == "__main__":
    main()
