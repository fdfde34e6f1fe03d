"""Where a sweep's wall time goes: its phases in the sweep's own process, and each worker's shards.

Runs one ``ffopt sweep`` command in this process (the arguments after the script's name; by
default the 1e9 sample-step paper sweep of ``bench_throughput.py``) with a few of the sweep's
functions wrapped to record when they start and end, and the process's CPU time then:

* the imports, the config, plan and loop analysis up to the warm-up, the warm-up (the drivers
  loaded before forking), the workers' span, the statistics, the write and the clean-up;
* per worker: its shards, the time it spent in them and the gaps between them (a worker
  waiting for its next shard);
* the commits of the shards in the sweep's process (wall and CPU each: they compete with the
  workers for the two cores).

Numbers are of one run: this VM's speed drifts, so run it a few times.  The workers' rate,
the last column, is the one to compare with ``bench_throughput.py``'s per-stage nanoseconds
(noise + kernel on one core): equal, nothing of the sweep holds the workers back.

Usage: ``.venv/bin/python benchmarks/sweep_timeline.py [sweep noise ARGS...]`` (compile the
bytecode first, ``python -m compileall ffopt``, as ``pip install`` does; a cold numba cache
puts the compiling into the warm-up).
"""

from __future__ import annotations

import collections
import itertools
import json
import os
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
START = time.perf_counter()
LOG = Path(tempfile.mkdtemp(prefix="ffopt-timeline-")) / "events.jsonl"
DEFAULT = ["sweep", "noise", str(ROOT / "configs" / "paper.yaml"), "--jobs", "2", "-q",
           "--force", "--levels", "1e-14,1e-13,1e-12", "--realizations", "43000"]  # fmt: skip


def cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def log(event: str, began: float, cpu_began: float, **more) -> None:
    """One event (this process's or a forked worker's: each appends its own lines)."""
    line = {"event": event, "pid": os.getpid(), "start": began - START,
            "end": time.perf_counter() - START, "cpu": cpu() - cpu_began, **more}  # fmt: skip
    with open(LOG, "a") as f:
        f.write(json.dumps(line) + "\n")


def traced(module, name: str, event: str | None = None):
    """Wrap ``module.name`` so that each call is logged as ``event``."""
    original = getattr(module, name)

    def wrapper(*args, **kwargs):
        began, cpu_began = time.perf_counter(), cpu()
        try:
            return original(*args, **kwargs)
        finally:
            log(event or name, began, cpu_began)

    wrapper.__module__ = "__main__"  # forked workers find it here (pickled by name)
    wrapper.__qualname__ = wrapper.__name__ = f"traced_{name}"
    globals()[wrapper.__name__] = wrapper
    setattr(module, name, wrapper)


def report(out: Path) -> None:
    events = [json.loads(line) for line in LOG.read_text().splitlines()]
    own = [e for e in events if e["pid"] == os.getpid()]
    shards = collections.defaultdict(list)
    for e in events:
        if e["event"] == "shard":
            shards[e["pid"]].append(e)
    print(f"{'phase':34s} {'from':>7s} {'to':>7s} {'wall':>7s} {'CPU':>7s}   [s]")
    first = {}
    for e in own:
        if e["event"] == "commit":
            continue
        first.setdefault(e["event"], e)
    for name in ("imports", "warm_up", "run_local", "level_statistics", "write_sweep",
                 "remove_shards", "command"):  # fmt: skip
        e = first.get(name)
        if e is not None:
            print(f"{name:34s} {e['start']:7.3f} {e['end']:7.3f} {e['end'] - e['start']:7.3f} "
                  f"{e['cpu']:7.3f}")  # fmt: skip
    commits = [e for e in own if e["event"] == "commit"]
    if commits:
        wall = sum(e["end"] - e["start"] for e in commits)
        print(f"{len(commits)} commits in this process: {wall:.3f} s wall, "
              f"{sum(e['cpu'] for e in commits):.3f} s CPU")  # fmt: skip
    steps = None
    try:
        import h5py

        with h5py.File(out) as f:
            theta = f["sweep/theta"]
            steps = theta.shape[0] * theta.shape[1] * int(f.attrs["n_samples"])
    except Exception:  # a file of another layout: no rate
        pass
    for pid, items in sorted(shards.items()):
        items.sort(key=lambda e: e["start"])
        busy = sum(e["end"] - e["start"] for e in items)
        gaps = [b["start"] - a["end"] for a, b in itertools.pairwise(items)]
        print(f"worker {pid}: {len(items)} shards from {items[0]['start']:.3f} to "
              f"{items[-1]['end']:.3f} s, busy {busy:.3f} s, gaps {sum(gaps):.3f} s "
              f"(largest {max(gaps, default=0.0):.4f})")  # fmt: skip
    if steps and shards:
        busy = sum(e["end"] - e["start"] for items in shards.values() for e in items)
        print(
            f"the workers: {busy * 1e9 / steps:.2f} ns of a worker per sample-step "
            f"({steps:.3g} sample-steps)"
        )


def main() -> None:
    args = sys.argv[1:] or DEFAULT
    scratch = Path(tempfile.mkdtemp(prefix="ffopt-timeline-"))  # removed at the end
    out = scratch / "sweep.h5"
    if "-o" not in args and "--out" not in args:
        args = [*args, "-o", str(out)]
    else:
        out = Path(args[(args.index("-o") if "-o" in args else args.index("--out")) + 1])
    began, cpu_began = time.perf_counter(), cpu()
    import ffopt.store as store
    import ffopt.sweep.runner as runner
    from ffopt.cli import app

    log("imports", began, cpu_began)
    traced(runner, "run_shard", "shard")
    traced(runner, "warm_up")
    traced(runner, "run_local")
    traced(runner, "level_statistics")
    traced(store, "write_shard", "commit")
    traced(store, "write_sweep")
    traced(store, "remove_shards")
    began, cpu_began = time.perf_counter(), cpu()
    try:
        app(args)
    except SystemExit as exc:
        if exc.code not in (0, None):
            raise
    finally:
        log("command", began, cpu_began)
    try:
        report(out)
    finally:  # the events and a default output (17 MB for the 1e9 sweep) are not left behind
        shutil.rmtree(LOG.parent, ignore_errors=True)
        shutil.rmtree(scratch, ignore_errors=True)


if __name__ == "__main__":
    main()
