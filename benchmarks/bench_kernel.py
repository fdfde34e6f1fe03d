"""Kernel time per sample-step: estimator x number of parameters x lanes.

For each estimator (none, batch LS, online RLS, batch IV, online RIV, batch OE, online OE; IV
with the reference instrument) and basis size n_a = 1, 2, 4 on the paper's
plant and controller (noise variance 1e-13), the best of ``REPEATS`` calls of the compiled
kernel for one realization and for 64 realizations in lockstep, in ns per sample-step.
Compilation (or loading the cache) is excluded.  Bases: ``[acceleration]``,
``[acceleration, velocity]``, ``[velocity, acceleration, jerk, snap]``.  Then
``configs/wafer_stage.yaml`` (10 kHz, a rigid body and two modes, a sixth-order controller,
[acceleration, snap]) with batch LS and batch IV, where the checkout has it.

Single-lane timings are bimodal between processes on this VM (the same code runs at ~75 or
~150 ns/sample for n_a = 4, depending on where the allocator puts the lane state), so every
case is timed in ``--processes`` fresh processes and the best is reported.

Run with ``.venv/bin/python benchmarks/bench_kernel.py [--repeats N] [--processes P]
[--json FILE]``; ``--root DIR`` times another checkout of ffopt (e.g. the commit before a
refactor) with the same script.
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

BASES = {
    1: ("[acceleration]", "[0.0]"),
    2: ("[acceleration, velocity]", "[0.0, 0.0]"),
    4: ("[velocity, acceleration, jerk, snap]", "[0.0, 0.0, 0.0, 0.0]"),
}
MODES = {
    "none": ("estimator={mode: none}",),
    "batch": ("estimator={mode: batch}",),
    "online": ("estimator={mode: online}",),
    "batch-iv": ("estimator={mode: batch, method: iv}",),
    "online-iv": ("estimator={mode: online, method: iv}",),
    "batch-oe": ("estimator={mode: batch, method: oe}",),
    "online-oe": ("estimator={mode: online, method: oe}",),
}


def ns_per_step(loop, lanes: int, repeats: int, scale: float = 3e-7) -> float:
    """Best time per sample-step of ``lanes`` realizations with noise of standard deviation
    ``scale`` (the paper's 1e-13 m^2 by default)."""
    from ffopt.simulation.run import kernel_inputs, run_lanes

    inputs = kernel_inputs(loop)
    z = np.random.default_rng(0).standard_normal((loop.n_samples, lanes))
    run_lanes(loop, z, scale, inputs=inputs)  # compile or load from the cache
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        run_lanes(loop, z, scale, inputs=inputs)
        best = min(best, time.perf_counter() - start)
    return best / (loop.n_samples * lanes) * 1e9


def _available(sets) -> bool:
    """False for estimators an older checkout (``--root``) does not know."""
    from ffopt.errors import InputError
    from tests.conftest import paper_experiment

    try:
        paper_experiment(*sets)
    except InputError:
        return False
    return True


def measure(repeats: int, only: list[str] | None = None) -> dict[str, tuple[float, float]]:
    """Every case in this process (or those named in ``only``): {"mode/n_a": (1 lane, 64
    lanes)} in ns per sample-step."""
    from ffopt.simulation import prepare
    from tests.conftest import paper_experiment

    table = {}
    for mode, sets in MODES.items():
        if not _available(sets):
            continue
        for n_a, (basis, theta) in BASES.items():
            if only and f"{mode}/{n_a}" not in only:
                continue
            exp = paper_experiment(
                *sets, f"feedforward.basis={basis}", f"feedforward.theta_init={theta}",
                "noise.variance=1e-13", "tasks=24",
            )  # fmt: skip
            loop = prepare(exp)
            table[f"{mode}/{n_a}"] = (ns_per_step(loop, 1, repeats),
                                          ns_per_step(loop, 64, max(3, repeats // 2)))  # fmt: skip
    wafer = Path(sys.path[0]) / "configs" / "wafer_stage.yaml"
    if wafer.exists() and not only:  # the 10 kHz wafer stage: two modes, a sixth-order controller
        from ffopt.config import build_experiment, load_config

        for method in ("ls", "iv"):
            cfg = load_config(wafer, overrides=[f"estimator.method={method}"])
            loop = prepare(build_experiment(cfg))
            scale = float(np.sqrt(loop.experiment.noise_variance))  # its own 1 nm, not the paper's
            table[f"wafer-{method}/2"] = (ns_per_step(loop, 1, repeats, scale),
                                          ns_per_step(loop, 64, 3, scale))  # fmt: skip
    return table


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--processes", type=int, default=4)
    parser.add_argument("--root", type=Path, default=ROOT)
    parser.add_argument("--json", type=Path)
    parser.add_argument(
        "--vs",
        type=Path,
        help="a checkout to compare with: the processes "
        "of the two alternate, and each case prints before -> after",
    )
    parser.add_argument(
        "--only",
        nargs="+",
        metavar="MODE/N_A",
        help="time only these cases, e.g. online/1 (the paper's)",
    )
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        sys.path.insert(0, str(args.root))
        print(json.dumps(measure(args.repeats, args.only)))
        return
    roots = [args.root.resolve()] + ([args.vs.resolve()] if args.vs else [])
    runs: dict[Path, list[dict]] = {root: [] for root in roots}
    for _ in range(args.processes):  # alternating: this VM's speed drifts within minutes
        for root in roots:
            cmd = [sys.executable, __file__, "--child", "--root", str(root),
                   "--repeats", str(args.repeats),
                   *(["--only", *args.only] if args.only else [])]  # fmt: skip
            out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
            runs[root].append(json.loads(out))
    tables = [{key: tuple(min(run[key][i] for run in found) for i in range(2))
               for key in found[0]} for found in runs.values()]  # fmt: skip
    if args.vs:
        before, after = tables[1], tables[0]
        print(f"before: {roots[1]}\nafter:  {roots[0]}")
        print(f"{'estimator':10} {'n_a':>3} {'1 lane [ns/sample]':>30} {'64 lanes [ns/step]':>30}")
        for key in (k for k in after if k in before):
            mode, n_a = key.split("/")
            cells = [f"{b:.2f} -> {a:.2f} ({100 * (a / b - 1):+.1f} %)"
                     for b, a in zip(before[key], after[key], strict=True)]  # fmt: skip
            print(f"{mode:10} {n_a:>3} {cells[0]:>30} {cells[1]:>30}")
        return
    table = tables[0]
    print(f"{'estimator':10} {'n_a':>3} {'1 lane [ns/sample]':>19} {'64 lanes [ns/step]':>19}")
    for key, (one, many) in table.items():
        mode, n_a = key.split("/")
        print(f"{mode:10} {n_a:>3} {one:19.2f} {many:19.2f}")
    if "online-iv/1" in table:
        print("\nrecursive IV / RLS, time per sample-step:")
        for n_a in BASES:
            iv, ls = table[f"online-iv/{n_a}"], table[f"online/{n_a}"]
            print(f"  n_a = {n_a}: {iv[0] / ls[0]:.2f}x at 1 lane, {iv[1] / ls[1]:.2f}x at 64")
    for name, base, word in (
        ("batch-oe", "batch", "batch OE / batch LS"),
        ("online-oe", "online", "online OE / online RLS"),
    ):
        if f"{name}/1" in table:
            print(f"\n{word}, time per sample-step:")
            for n_a in BASES:
                oe, ls = table[f"{name}/{n_a}"], table[f"{base}/{n_a}"]
                print(f"  n_a = {n_a}: {oe[0] / ls[0]:.2f}x at 1 lane, {oe[1] / ls[1]:.2f}x at 64")
    if args.json:
        args.json.write_text(json.dumps(table, indent=1))


if __name__ == "__main__":
    main()
