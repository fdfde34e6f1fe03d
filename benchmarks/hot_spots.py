"""Where the compiled kernel spends its time: ``perf`` samples mapped onto its machine code.

numba's JIT code has no symbols, so ``perf report`` shows it as anonymous addresses.  This
script runs one estimator's driver (the paper case, noise 1e-13) at a given number of lanes
under ``perf record`` (software clock, so it works inside a VM without hardware counters),
reads the driver's machine code from memory, disassembles it with ``objdump`` and prints the
64-byte windows with the most samples, then the hottest instructions with their
neighbours.  That is how the masked store of the peak error (``vmaskmovpd``, slow on AMD's
cores: 15 % of the RLS driver at 64 lanes) was found (``ffopt/kernel/stages.py``).

A sample lands on the instruction *after* the one that stalls (skid): read the line above
the hot one.  Compilation is excluded (a fresh cache in a temporary folder, so the code is
compiled in the profiled process, and only samples inside the driver are counted).

Usage: ``.venv/bin/python benchmarks/hot_spots.py [--mode online] [--lanes 64]
[--seconds 6] [--top 12]``; ``--mode noise`` profiles the keyed noise generator
(``lane_normals``) instead of a driver.  Needs ``perf`` and ``objdump`` (binutils).
"""

from __future__ import annotations

import argparse
import collections
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: The profiled child: compiles the driver, writes its code and address, then runs it.
_CHILD = r"""
import ctypes, gc, sys, time
import numpy as np
from numba.core.registry import CPUDispatcher
from ffopt.simulation import prepare
from ffopt.simulation.run import kernel_inputs, run_lanes
from tests.conftest import paper_experiment
mode, lanes, seconds, folder = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), sys.argv[4]
kind, _, method = mode.partition("-")  # none, batch, online, batch-iv, online-oe, ...
sets = f"estimator={{mode: {kind}, method: {method}}}" if method else f"estimator={{mode: {kind}}}"
loop = prepare(paper_experiment(sets if kind != "noise" else "estimator={mode: online}",
                                "noise.variance=1e-13", "tasks=24"))
inputs = kernel_inputs(loop)
z = np.random.default_rng(0).standard_normal((loop.n_samples, lanes))
if kind == "noise":  # the keyed noise of one kernel call (lane_normals), not a driver
    from ffopt.simulation import noise
    def work():
        noise.keyed_normals(1, (7,), 0, z)
    prefix = "lane_normals"
else:
    def work():
        run_lanes(loop, z, 3e-7, inputs=inputs)
    prefix = "drive_"
work()
for obj in gc.get_objects():
    if isinstance(obj, CPUDispatcher) and obj.py_func.__name__.startswith(prefix):
        for cres in obj.overloads.values():
            addr = cres.library.get_pointer_to_function(cres.fndesc.llvm_func_name)
            open(f"{folder}/code.bin", "wb").write(ctypes.string_at(addr, 1 << 18))
            open(f"{folder}/address.txt", "w").write(f"{addr} {obj.py_func.__name__}")
start, calls = time.perf_counter(), 0
while time.perf_counter() - start < seconds:
    work()
    calls += 1
elapsed = (time.perf_counter() - start) / calls / (loop.n_samples * lanes) * 1e9
print(f"{elapsed:.2f} ns per sample-step")
"""


def main() -> None:
    parser = argparse.ArgumentParser()
    what = "none, batch, online, batch-iv, ..., or noise (the keyed noise)"
    parser.add_argument("--mode", default="online", help=what)
    parser.add_argument("--lanes", type=int, default=64)
    parser.add_argument("--seconds", type=float, default=6.0)
    parser.add_argument("--top", type=int, default=12, help="windows and instructions shown")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        env = dict(os.environ, PYTHONPATH=str(ROOT), NUMBA_CACHE_DIR=f"{folder}/cache")
        data = f"{folder}/perf.data"
        run = subprocess.run(["perf", "record", "-F", "5000", "-o", data, sys.executable, "-c",
                              _CHILD, args.mode, str(args.lanes), str(args.seconds), folder],
                             cwd=ROOT, env=env, capture_output=True, text=True)  # fmt: skip
        if run.returncode != 0:
            sys.exit(f"perf record failed ({run.returncode}):\n{run.stdout}\n{run.stderr[-3000:]}")
        print(run.stdout.strip())
        address, name = Path(f"{folder}/address.txt").read_text().split()
        base = int(address)
        script = subprocess.run(["perf", "script", "-i", data, "-F", "ip"], check=True,
                                capture_output=True, text=True).stdout  # fmt: skip
        offsets = collections.Counter(
            ip - base
            for ip in (int(word, 16) for word in script.split())
            if 0 <= ip - base < 1 << 18
        )
        listing = subprocess.run(["objdump", "-D", "-b", "binary", "-mi386:x86-64",
                                  f"{folder}/code.bin"], check=True, capture_output=True,
                                 text=True).stdout  # fmt: skip
    code = {int(m[1], 16): m[2] for m in re.finditer(r"^\s+([0-9a-f]+):\s+(.*)$", listing, re.M)}
    total = sum(offsets.values())
    print(f"{name}: {total} samples inside it")
    windows = collections.Counter()
    for offset, count in offsets.items():
        windows[offset // 64 * 64] += count
    print("hottest 64-byte windows (offset, share):")
    for window, count in windows.most_common(args.top):
        print(f"  {window:#7x}  {100 * count / total:5.1f} %")
    masked = [
        o for o, text in code.items() if re.search(r"vmaskmovp[sd]\s+%[xy]mm\d+,%[xy]mm\d+,", text)
    ]
    print(f"masked stores (vmaskmov to memory, slow on AMD): {len(masked)}"
          + "".join(f"\n  {o:#7x} {code[o][:60]}" for o in masked))  # fmt: skip
    print("hottest instructions, with the one before (skid):")
    starts = sorted(code)
    for offset, count in offsets.most_common(args.top):
        if offset not in code:
            continue
        before = starts[max(0, starts.index(offset) - 1)]
        print(f"  {100 * count / total:5.1f} %  {before:#7x} {code[before][:60]}")
        print(f"           {offset:#7x} {code[offset][:60]}")


if __name__ == "__main__":
    main()
