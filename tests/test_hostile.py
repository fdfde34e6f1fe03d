"""Faults and hostile input: nothing destroyed or left behind, bounded resources, one clear line
and a documented exit status instead of a traceback."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from ffopt import store
from ffopt.cli import app
from tests.conftest import PAPER, ROOT

runner = CliRunner()
SMALL = ("--set", "tasks=1")


def run_cli(*args):
    res = runner.invoke(app, [str(a) for a in args])
    assert "Traceback" not in res.output
    return res


def test_reading_a_fifo_device_or_folder_as_a_result_is_refused_at_once(tmp_path):
    # a FIFO would block h5py (and a notebook calling ffopt.read) forever
    import ffopt
    from ffopt.errors import InputError

    fifo = tmp_path / "pipe.h5"
    os.mkfifo(fifo)
    for path, message in ((fifo, "is not a regular file"), ("/dev/null", "is not a regular file"),
                          (tmp_path, "is a folder")):  # fmt: skip
        with pytest.raises(InputError, match=message):
            ffopt.read(path)
        res = run_cli("report", path, "--out", tmp_path / "rep")
        assert res.exit_code == 2 and message in res.output


# ---------------------------------------------------------------- never destroy a target
@pytest.mark.parametrize("writer", ["none", "stalls", "writes late", "writes at once"])
def test_a_config_that_is_a_pipe_is_read_or_refused_in_bounded_time(tmp_path, monkeypatch, writer):
    # `ffopt run <(make-config)` reads a pipe; a named FIFO nobody writes to blocked for ever
    import threading

    import ffopt.config

    monkeypatch.setattr(ffopt.config, "PIPE_WAIT", 1.5)
    fifo = tmp_path / "config.yaml"
    os.mkfifo(fifo)
    text = Path(PAPER).read_bytes()

    def write() -> None:
        with open(fifo, "wb") as fh:  # blocks until the reader has opened it
            if writer == "writes late":
                time.sleep(0.5)
            fh.write(text if writer != "stalls" else text[:100])
            fh.flush()
            if writer == "stalls":
                time.sleep(3.0)  # holds the pipe open, never finishes the config

    thread = threading.Thread(target=write, daemon=True)
    if writer != "none":
        thread.start()
    start = time.monotonic()
    res = run_cli("validate", fifo)
    assert time.monotonic() - start < 3.0
    if writer in ("none", "stalls"):
        assert res.exit_code == 2
        assert f"{fifo}: a pipe that delivered no complete config within 1.5 s" in res.output
    else:
        assert res.exit_code == 0, res.output
        assert "valid" in res.output


@pytest.mark.parametrize("args", [["--help"], ["schema"], ["version"], ["example", "paper"],
                                  ["validate", str(PAPER)]])  # fmt: skip
def test_output_into_a_full_disk_is_one_line_and_exit_2(args):
    # `ffopt --help` (typer's own output) and `schema` printed a traceback into a full disk
    with open("/dev/full", "w") as full:
        res = subprocess.run([sys.executable, "-m", "ffopt", *args], stdout=full,
                             stderr=subprocess.PIPE, text=True, timeout=120, cwd=ROOT)  # fmt: skip
    assert res.returncode == 2, res.stderr
    assert res.stderr.strip().endswith("No space left on device"), res.stderr
    assert "Traceback" not in res.stderr


def test_closed_standard_streams_are_plugged_not_fatal(tmp_path):
    # with stdout closed, Python's sys.stdout is None (every print failed: a traceback), and
    # the next file opened takes descriptor 1, so that stray writes would land in it
    out = tmp_path / "closed.h5"
    command = (f"exec {sys.executable} -m ffopt run {PAPER} --set tasks=1 -o {out} "
               ">&- 2>&-")  # fmt: skip
    res = subprocess.run(["sh", "-c", command], timeout=300, cwd=ROOT)
    assert res.returncode == 0 and store.file_kind(out) == "run"
    res = subprocess.run(["sh", "-c", f"exec {sys.executable} -m ffopt version >&-"],
                         stderr=subprocess.PIPE, text=True, timeout=120, cwd=ROOT)  # fmt: skip
    assert res.returncode == 0 and res.stderr == ""


def test_a_fifo_or_device_at_the_target_is_refused_even_with_force(tmp_path):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    for extra in ((), ("--force",)):
        res = run_cli("run", PAPER, "-q", *SMALL, "-o", fifo, *extra)
        assert res.exit_code == 2 and "is not a regular file" in res.output
        assert Path(fifo).is_fifo()
    res = run_cli("run", PAPER, "-q", *SMALL, "-o", "/dev/null", "--force")
    assert res.exit_code == 2 and "is not a regular file" in res.output
    assert Path("/dev/null").is_char_device()


def test_symbolic_links_and_folder_names_are_refused(tmp_path):
    dangling = tmp_path / "link.h5"
    dangling.symlink_to(tmp_path / "nowhere.h5")
    res = run_cli("run", PAPER, "-q", *SMALL, "-o", dangling)
    assert res.exit_code == 2 and "symbolic link" in res.output and dangling.is_symlink()
    res = run_cli("run", PAPER, "-q", *SMALL, "-o", f"{tmp_path}/newdir/")
    assert res.exit_code == 2 and "names a folder" in res.output
    assert not (tmp_path / "newdir").exists()


def test_report_does_not_overwrite_existing_figures_without_force(tmp_path):
    out = tmp_path / "r.h5"
    assert run_cli("run", PAPER, "-q", *SMALL, "-o", out).exit_code == 0
    folder = tmp_path / "rep"
    folder.mkdir()
    figure = folder / "parameter.png"
    figure.write_bytes(b"mine")
    res = run_cli("report", out, "--out", folder)
    assert res.exit_code == 2 and "already exists" in res.output
    assert figure.read_bytes() == b"mine" and not (folder / "report.html").exists()
    assert run_cli("report", out, "--out", folder, "--force").exit_code == 0


def test_a_full_disk_is_a_clear_error_and_leaves_no_temporary(tmp_path, monkeypatch):
    # the final write hits ENOSPC (simulated at os.write: a full filesystem cannot be made here)
    import errno

    real_write = os.write

    def full(fd, data):
        if len(data) > 1000:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real_write(fd, data)

    monkeypatch.setattr(os, "write", full)
    out = tmp_path / "full.h5"
    res = run_cli("run", PAPER, "-q", *SMALL, "-o", out)
    assert res.exit_code == 2 and f"no space left on device: {out}" in res.output
    assert list(tmp_path.iterdir()) == []  # no file, no temporary


def test_ctrl_c_during_the_write_exits_130_and_leaves_the_previous_file(tmp_path, monkeypatch):
    out = tmp_path / "keep.h5"
    assert run_cli("run", PAPER, "-q", *SMALL, "-o", out).exit_code == 0
    before = out.read_bytes()

    def interrupted(fd, data):
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "write", interrupted)
    res = run_cli("run", PAPER, "-q", *SMALL, "-o", out, "--force")
    assert res.exit_code == 130
    assert out.read_bytes() == before and [p.name for p in tmp_path.iterdir()] == ["keep.h5"]


def test_temporaries_of_killed_writers_are_removed_and_live_ones_kept(tmp_path):
    out = tmp_path / "x.h5"
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    alive = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        stale = tmp_path / f".x.h5.{dead.pid}.abc.tmp"
        live = tmp_path / f".x.h5.{alive.pid}.def.tmp"
        stale.write_bytes(b"left by a SIGKILL")
        live.write_bytes(b"being written")
        assert run_cli("run", PAPER, "-q", *SMALL, "-o", out).exit_code == 0
        assert not stale.exists() and live.exists() and out.exists()
    finally:
        alive.kill()


def test_a_sweep_clears_killed_writers_temporaries_from_its_shard_folder_once(
    tmp_path, monkeypatch
):
    # a sweep killed while committing leaves a shard's temporary: the resumed sweep removes
    # it before its first commit (one listing of the folder; the commits do not list it each)
    # and keeps one of a writer that still runs
    import ffopt

    out = tmp_path / "s.h5"
    folder = store.shard_dir(out)
    store.own_shard_dir(folder, "a key")
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    alive = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    stale = folder / f".L0000-R00000000.npz.{dead.pid}.abc.tmp"
    live = folder / f".L0000-R00000002.npz.{alive.pid}.def.tmp"
    other = folder / ".L0000-R00000004.npz.notapid.ghi.tmp"  # not of the form: kept
    for path in (stale, live, other):
        path.write_bytes(b"partial")
    seen, listed = [], []
    glob = Path.glob
    monkeypatch.setattr(
        Path, "glob", lambda self, pattern: listed.append(pattern) or glob(self, pattern)
    )
    try:
        ffopt.sweep_noise(PAPER, [1e-13], 6, {"tasks": 1}, out=out, shard_size=2, jobs=1,
                          on_progress=lambda done: seen.append(
                              (stale.exists(), live.exists(), other.exists())))  # fmt: skip
    finally:
        alive.kill()
    assert seen == [(False, True, True)] * 3
    assert listed.count(".*.tmp") == 1 and not any(".npz." in p for p in listed)
    assert out.exists() and not folder.exists()  # the sweep's folder, temporaries and all


def test_sigkill_of_a_run_leaves_at_most_a_temporary_that_the_next_write_removes(tmp_path):
    # results are built in memory and reach the disk only in the final write: a run killed
    # then leaves a temporary named with its pid, which the next writer of that target removes
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = tmp_path / "k.h5"
    cmd = [sys.executable, "-m", "ffopt", "run", str(PAPER), "-q", "-o", str(out)]
    proc = subprocess.Popen([*cmd, "--set", "tasks=1500"], env=env, cwd=tmp_path)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not list(tmp_path.glob(".k.h5.*.tmp")):
        assert proc.poll() is None, "the run finished before it could be killed"
        time.sleep(0.01)
    proc.kill()
    proc.wait()
    left = list(tmp_path.glob(".k.h5.*.tmp"))
    assert len(left) == 1 and f".{proc.pid}." in left[0].name and not out.exists()
    subprocess.run([*cmd, "--set", "tasks=1"], env=env, cwd=tmp_path, check=True)
    assert [p.name for p in tmp_path.iterdir()] == ["k.h5"]


def test_atomic_write_refuses_a_folder_at_the_target(tmp_path):
    target = tmp_path / "f"
    target.mkdir()
    with pytest.raises(store.InputError, match="is a folder"):
        store.atomic_write_bytes(target, lambda fh: fh.write(b"x"))


def test_workers_exit_when_the_sweep_process_is_killed(tmp_path):
    import psutil

    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = tmp_path / "orphans.h5"
    parts = Path(str(out) + ".parts")
    proc = subprocess.Popen([sys.executable, "-m", "ffopt", "sweep", "noise", str(PAPER),
                             "--levels", "1e-13", "--realizations", "2000", "--set", "tasks=40",
                             "--shard-size", "16", "--jobs", "2", "-q", "-o", str(out)],
                            env=env, cwd=tmp_path, start_new_session=True)  # fmt: skip
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(list(parts.glob("*.npz"))) < 2:
        assert proc.poll() is None
        time.sleep(0.01)
    workers = psutil.Process(proc.pid).children(recursive=True)
    assert len(workers) >= 2
    proc.kill()  # the parent only, as the OOM killer or `kill -9 PID` would
    proc.wait()
    _, alive = psutil.wait_procs(workers, timeout=10)
    assert not alive, [p.pid for p in alive]
    assert len(list(parts.glob("*.npz"))) >= 2  # committed shards stay for a resume


# ---------------------------------------------------------------- bounded resources
@pytest.mark.parametrize(
    "sets",
    [
        ("sample_time=1e-6", "tasks=100000"),
        ("reference.distance=1e6",),
        ("reference.dwell=1e12",),
    ],
)
def test_runs_too_large_for_memory_are_refused_up_front_with_the_numbers(sets, tmp_path):
    args = [a for s in sets for a in ("--set", s)]
    start = time.monotonic()
    res = run_cli("run", PAPER, "-q", *args, "-o", tmp_path / "big.h5")
    assert res.exit_code == 2 and "samples, about" in res.output and "GiB" in res.output
    assert "FFOPT_MEMORY_LIMIT" in res.output and time.monotonic() - start < 10
    assert not (tmp_path / "big.h5").exists()


def test_the_memory_limit_can_be_raised(tmp_path, monkeypatch):
    monkeypatch.setenv("FFOPT_MEMORY_LIMIT", "1K")
    res = run_cli("validate", PAPER)
    assert res.exit_code == 2 and "FFOPT_MEMORY_LIMIT" in res.output
    monkeypatch.setenv("FFOPT_MEMORY_LIMIT", "64G")
    assert run_cli("validate", PAPER, "--set", "tasks=2000").exit_code == 0


def test_degenerate_distances_do_not_explode_the_sample_count():
    from ffopt.reference import Limits, fourth_order_profile

    # a 1e-300 m move took t2 = 1.6e12 s (a bisection over a bracket of 1e72 s)
    p = fourth_order_profile(1e-300, Limits(0.5, 10.0, 500.0, 5e4))
    assert p.duration < 1e-70 and p.t2 == 0.0
    assert run_cli("validate", PAPER, "--set", "reference.distance=1e-300").exit_code == 0


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("--levels", "1e-13:1e-12:100000000", "--realizations", "4"), "at most 100000"),
        (("--levels", "1e-13", "--realizations", "1000000000000"), "GiB of memory"),
    ],
)
def test_sweeps_too_large_are_refused_before_any_work(tmp_path, args, message):
    out = tmp_path / "huge.h5"
    start = time.monotonic()
    res = run_cli("sweep", "noise", PAPER, *args, "-o", out)
    assert res.exit_code == 2 and message in res.output and time.monotonic() - start < 10
    assert list(tmp_path.iterdir()) == []  # no manifest, no shards


def test_alias_bombs_deep_nesting_and_endless_files_are_refused_quickly(tmp_path):
    levels = ["a: &a [lol, lol, lol, lol, lol, lol, lol, lol, lol]"]
    for i, name in enumerate("bcdefghi"):
        prev = "abcdefghi"[i]
        levels.append(f"{name}: &{name} [" + ", ".join([f"*{prev}"] * 9) + "]")
    bomb = tmp_path / "bomb.yaml"
    bomb.write_text("\n".join(levels) + "\nfeedforward: {basis: *i}\n")
    deep = tmp_path / "deep.yaml"
    deep.write_text("a: " + "[" * 5000 + "]" * 5000 + "\n")
    cases = [(bomb, "aliases"), (deep, "nested"), (Path("/dev/zero"), "larger than")]
    for path, message in cases:
        start = time.monotonic()
        res = run_cli("validate", path)
        assert res.exit_code == 2 and message in res.output, res.output
        assert time.monotonic() - start < 5


def test_duplicate_keys_are_refused_with_both_lines(tmp_path):
    path = tmp_path / "dup.yaml"
    path.write_text(PAPER.read_text() + "tasks: 3\n")
    res = run_cli("validate", path)
    assert res.exit_code == 2 and "duplicate key 'tasks' (first on line 8)" in res.output


# ---------------------------------------------------------------- degenerate numbers
@pytest.mark.parametrize(
    ("sets", "status", "message"),
    [
        (("feedback.num=[1e308, 1.0]",), 2, "above 1e100 in magnitude overflows"),
        (("reference.distance=1e308",), 2, "motion profile cannot be computed"),
        (("reference.limits.snap=1e308",), 2, "motion profile cannot be computed"),
        (("feedforward.basis=[[0.0]]",), 2, "all coefficients are zero"),
        (("estimator.initial_window=1e30",), 2, "estimator.initial_window"),
        (("plant.mass=1e308",), 2, "numerically zero or not finite"),
        (("tasks=true",), 2, "tasks: Input should be a valid integer"),
        (('reference.alternate="yes"',), 2, "Input should be a valid boolean"),
        (("feedforward.shaper=[0.0, 0.0]",), 2, "C_r = 0"),
        (("name=" + "n" * 300,), 2, "at most 100 characters"),
        (("feedforward.theta_init.5=2",), 2, "index 5 is out of range"),
    ],
)
def test_degenerate_values_get_one_clear_line(tmp_path, sets, status, message):
    args = [a for s in sets for a in ("--set", s)]
    res = run_cli("run", PAPER, "-q", *SMALL, *args, "-o", tmp_path / "d.h5")
    assert res.exit_code == status, res.output
    assert message in res.output
    assert len([ln for ln in res.output.splitlines() if not ln.startswith("note:")]) == 1


@pytest.mark.parametrize("key", ["=1", ".noise=1"])
def test_empty_set_keys_are_named(key):
    res = run_cli("validate", PAPER, "--set", key)
    assert res.exit_code == 2 and "empty key" in res.output


def test_a_singular_theory_still_writes_the_sweep_with_a_note(tmp_path):
    out = tmp_path / "sing.h5"
    res = run_cli("sweep", "noise", PAPER, "--levels", "1e-13", "--realizations", "4",
                  "--set", "tasks=2", "--set", "estimator.mode=batch",
                  "--set", "feedforward.basis=[acceleration, acceleration]",
                  "--set", "feedforward.theta_init=[0.0, 0.0]", "-q", "-o", out)  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "no prediction" in res.output and out.exists()


def test_scheduler_without_dask_is_refused_and_dask_without_one_leaves_nothing(tmp_path):
    out = tmp_path / "d.h5"
    res = run_cli("sweep", "noise", PAPER, "--levels", "1e-13", "--realizations", "4",
                  "--scheduler", "tcp://127.0.0.1:9", "-o", out)  # fmt: skip
    assert res.exit_code == 2 and "only used with --executor dask" in res.output
    res = run_cli("sweep", "noise", PAPER, "--levels", "1e-13", "--realizations", "4",
                  "--executor", "dask", "-o", out)  # fmt: skip
    assert res.exit_code == 2 and "needs --scheduler" in res.output
    assert list(tmp_path.iterdir()) == []


def test_an_unreachable_dask_scheduler_is_a_message_not_a_hang(tmp_path, monkeypatch):
    import socket

    from ffopt.sweep import executors

    monkeypatch.setattr(executors, "CONNECT_TIMEOUT", 2)
    server = socket.socket()  # accepts TCP, speaks nothing
    server.bind(("127.0.0.1", 0))
    server.listen()
    port = server.getsockname()[1]
    try:
        start = time.monotonic()
        res = run_cli("sweep", "noise", PAPER, "--levels", "1e-13", "--realizations", "4",
                      "--set", "tasks=1", "--executor", "dask", "--scheduler",
                      f"tcp://127.0.0.1:{port}", "-o", tmp_path / "t.h5")  # fmt: skip
        assert res.exit_code == 2 and "no dask scheduler answered" in res.output
        assert time.monotonic() - start < 30
        res = run_cli("sweep", "noise", PAPER, "--levels", "1e-13", "--realizations", "4",
                      "--executor", "dask", "--scheduler", "not a url", "-o",
                      tmp_path / "u.h5")  # fmt: skip
        assert res.exit_code == 2 and "--scheduler not a url" in res.output
    finally:
        server.close()


@pytest.mark.parametrize("damage", [b"", b"garbage", "truncate", "one row", "nan",
                                    "twice the rows", "flipped bit"])  # fmt: skip
def test_damaged_shards_are_recomputed_with_a_note(tmp_path, damage):
    out = tmp_path / "c.h5"
    args = ("sweep", "noise", PAPER, "--levels", "1e-13,2e-13", "--realizations", "4",
            "--set", "tasks=1", "-q", "-o", out)  # fmt: skip
    assert run_cli(*args).exit_code == 0
    import h5py

    with h5py.File(out) as f:
        theta = f["sweep/theta"][()]
    out.unlink()
    # commit the shards of the same sweep as an interrupted run would have, then damage one
    import numpy as np

    from ffopt import store as st

    folder = st.shard_dir(out)

    from ffopt.config import build_experiment, dump_config, for_noise_sweep, load_config
    from ffopt.simulation import prepare
    from ffopt.sweep import make_plan
    from ffopt.sweep.worker import run_shard

    cfg = for_noise_sweep(load_config(PAPER, ["tasks=1"]))
    exp = build_experiment(cfg)
    plan = make_plan(exp, dump_config(cfg), np.array([1e-13, 2e-13]), 4,
                     prepare(exp).n_samples)  # fmt: skip
    from ffopt.sweep.runner import _check_shards

    _check_shards(plan, folder, False)
    specs = plan.shards()
    for spec in specs:
        r = run_shard(plan.experiments, spec)
        arrays = {"theta": r.theta, "rms_error": r.rms_error, "failed_at": r.failed_at}
        st.write_shard(folder, spec.name, plan.key, arrays)
    victim = folder / f"{specs[0].name}.npz"
    if damage == "truncate":
        victim.write_bytes(victim.read_bytes()[:50])
    elif isinstance(damage, bytes):
        victim.write_bytes(damage)
    else:  # the sweep's key, a valid file, wrong arrays: shapes, finiteness, digest
        with np.load(victim) as data:
            arrays = {k: data[k] for k in ("theta", "rms_error", "failed_at")}
        if damage == "one row":  # would broadcast to every realization
            arrays = {k: v[:1] for k, v in arrays.items()}
        elif damage == "nan":
            arrays["theta"] = np.full_like(arrays["theta"], np.nan)
        elif damage == "twice the rows":
            arrays = {k: np.concatenate([v, v]) for k, v in arrays.items()}
        if damage == "flipped bit":  # the arrays changed after the digest was taken
            with np.load(victim) as data:
                stored = {k: data[k] for k in data.files}
            stored["theta"] = np.nextafter(stored["theta"], np.inf)  # one ulp: a bit
            np.savez(victim, **stored)
        else:
            st.write_shard(folder, specs[0].name, plan.key, arrays)
    res = run_cli(*args[:-1], out)
    assert res.exit_code == 0, res.output
    assert "discarded a damaged shard" in res.output
    with h5py.File(out) as f:
        np.testing.assert_array_equal(f["sweep/theta"][()], theta)


def test_a_manifest_that_is_not_an_object_is_refused(tmp_path):
    out = tmp_path / "m.h5"
    folder = store.shard_dir(out)
    folder.mkdir()
    (folder / "manifest.json").write_text("[1, 2, 3]")
    res = run_cli("sweep", "noise", PAPER, "--levels", "1e-13", "--realizations", "4", "-q",
                  "-o", out)  # fmt: skip
    assert res.exit_code == 2 and "not an ffopt sweep manifest" in res.output


def test_a_shard_that_declares_other_arrays_is_discarded_before_its_data_are_read(
    tmp_path, monkeypatch
):
    # a compressed member may declare any size: a few KB of zeros that inflate to 80 MB here
    # (to more memory than the machine has, with a larger shape); refused by its header
    import zipfile

    folder = tmp_path / "parts"
    folder.mkdir()
    expected = {"theta": ((4, 1, 1), "f"), "rms_error": ((4, 1), "f"), "failed_at": ((4,), "iu")}
    path = folder / "L0000-R00000000.npz"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        for name, value in (("key", np.array("k" * 64)), ("digest", np.array("d" * 64)),
                            ("theta", np.zeros((10**7, 1, 1))), ("rms_error", np.zeros((4, 1))),
                            ("failed_at", np.zeros(4, dtype=np.int64))):  # fmt: skip
            with z.open(name + ".npy", "w", force_zip64=True) as fp:
                np.lib.format.write_array(fp, value)
    assert path.stat().st_size < 200_000
    read = []
    real = np.lib.format.read_array
    monkeypatch.setattr(np.lib.format, "read_array",
                        lambda fp, *a, **k: read.append(1) or real(fp, *a, **k))  # fmt: skip
    damaged = []
    assert store.read_shard(folder, "L0000-R00000000", "k" * 64, damaged, expected) is None
    assert damaged == [path] and not path.exists() and read == []
    # a key or digest that is not a short text is refused the same way
    np.savez(path, key=np.array(["k" * 64] * 3), digest=np.array("d" * 64),
             theta=np.zeros((4, 1, 1)), rms_error=np.zeros((4, 1)),
             failed_at=np.zeros(4, int))  # fmt: skip
    assert store.read_shard(folder, "L0000-R00000000", "k" * 64, None, expected) is None
    assert read == []


@pytest.mark.parametrize("name", ["L0000-R00000000.npz", "manifest.json"])
@pytest.mark.parametrize("kind", ["fifo", "link to /dev/zero"])
def test_a_fifo_or_link_under_a_shard_folders_names_is_refused_unread(tmp_path, name, kind):
    # a FIFO would block the sweep forever, /dev/zero feed it for ever; neither is removed
    out = tmp_path / "f.h5"
    args = [sys.executable, "-m", "ffopt", "sweep", "noise", PAPER, "--set", "tasks=1",
            "--levels", "1e-13", "--realizations", "4", "--shard-size", "2", "-q", "--jobs",
            "1", "-o", str(out)]  # fmt: skip
    folder = store.shard_dir(out)
    store.own_shard_dir(folder, "key")
    if name != "manifest.json":  # a manifest of this very sweep, so that its shards are read
        from ffopt.config import build_experiment, dump_config, load_config
        from ffopt.simulation import prepare
        from ffopt.sweep.plan import make_plan
        from ffopt.sweep.runner import _check_shards

        cfg = load_config(PAPER, ["tasks=1"])
        exp = build_experiment(cfg)
        plan = make_plan(exp, dump_config(cfg), np.array([1e-13]), 4, prepare(exp).n_samples,
                         shard_size=2)  # fmt: skip
        _check_shards(plan, folder, False)
    target = folder / name
    if kind == "fifo":
        os.mkfifo(target)
    else:
        target.symlink_to("/dev/zero")
    res = subprocess.run(args, capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert res.returncode == 2, res.stderr
    assert f"{target}: is not a regular file" in res.stderr
    assert os.path.lexists(target) and not out.exists()


@pytest.mark.parametrize("storage", ["external FIFO", "external /dev/zero", "virtual"])
def test_a_result_whose_data_lie_in_other_files_is_refused_unread(tmp_path, storage):
    # HDF5 can keep a dataset's bytes in other files (external storage, virtual datasets):
    # a FIFO there blocked the report forever, /dev/zero was read as the results
    import h5py

    out = tmp_path / "r.h5"
    assert run_cli("run", PAPER, "-q", *SMALL, "-o", out).exit_code == 0
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    name = "signals/y_m"
    with h5py.File(out, "a") as f:
        shape, dtype = f[name].shape, f[name].dtype
        del f[name]
        if storage == "virtual":
            layout = h5py.VirtualLayout(shape=shape, dtype=dtype)
            layout[...] = h5py.VirtualSource(str(fifo), "x", shape=shape)
            f.create_virtual_dataset(name, layout)
        else:
            source = str(fifo) if "FIFO" in storage else "/dev/zero"
            f.create_dataset(name, shape=shape, dtype=dtype,
                             external=[(source, 0, h5py.h5f.UNLIMITED)])  # fmt: skip
    res = subprocess.run([sys.executable, "-m", "ffopt", "report", str(out), "-o",
                          str(tmp_path / "rep")], capture_output=True, text=True, timeout=120,
                         cwd=ROOT)  # fmt: skip
    assert res.returncode == 2, res.stderr
    what = "a virtual dataset (its data in other files)" if storage == "virtual" else (
        "stored in external files")  # fmt: skip
    assert f"{out}: {name} is {what}; an ffopt result holds its own data" in res.stderr


def test_report_on_damaged_results_names_the_file_and_what_is_missing(tmp_path):
    import h5py

    good = tmp_path / "g.h5"
    assert run_cli("run", PAPER, "-q", *SMALL, "-o", good).exit_code == 0
    no_config = tmp_path / "nc.h5"
    no_config.write_bytes(good.read_bytes())
    with h5py.File(no_config, "a") as f:
        del f.attrs["config"]
    no_signal = tmp_path / "ns.h5"
    no_signal.write_bytes(good.read_bytes())
    with h5py.File(no_signal, "a") as f:
        del f["signals/theta"]
    bad_config = tmp_path / "bc.h5"
    bad_config.write_bytes(good.read_bytes())
    with h5py.File(bad_config, "a") as f:
        f.attrs["config"] = "[unclosed"
    scribbled = tmp_path / "sc.h5"
    data = bytearray(good.read_bytes())
    data[0:64] = b"\xff" * 64
    scribbled.write_bytes(bytes(data))
    for path, message in ((no_config, "'config' is missing"),
                          (no_signal, "'signals/theta' is missing"),
                          (bad_config, "stored config"), (scribbled, "HDF5")):  # fmt: skip
        res = run_cli("report", path, "--out", tmp_path / f"r-{path.stem}")
        assert res.exit_code == 2, (path, res.output)
        assert str(path) in res.output and message in res.output, res.output


# ---------------------------------------------------------------- random mutations
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

CONFIGS = sorted((ROOT / "configs").glob("*.yaml"))
NASTY = st.one_of(
    st.sampled_from([0, -1, 1e-300, 1e308, -1e308, float("nan"), float("inf"), "", [], {},
                     True, "x" * 300, [[[[1.0]]]], {"kind": "mass"}, None, 2**70, "1e-13"]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(2**40), 2**40),
)  # fmt: skip


def _leaves(data, path=()):
    if isinstance(data, dict):
        for key, value in data.items():
            yield from _leaves(value, (*path, key))
    elif isinstance(data, list) and data:
        for i, value in enumerate(data):
            yield from _leaves(value, (*path, i))
    yield path


@settings(
    max_examples=int(os.environ.get("FFOPT_FUZZ_EXAMPLES", "60")),
    deadline=None,
    suppress_health_check=list(HealthCheck),
)
@given(config=st.sampled_from(CONFIGS), choice=st.integers(0, 10**6), value=NASTY,
       second=st.none() | st.tuples(st.integers(0, 10**6), NASTY))  # fmt: skip
def test_random_mutations_of_the_shipped_configs_never_crash(tmp_path_factory, config, choice,
                                                            value, second):  # fmt: skip
    # one key, or two (interactions: a sample time and a basis order, say), set to a nasty value
    import json

    from ffopt.config.yaml_source import parse_yaml

    data = parse_yaml(config.read_text())
    paths = [p for p in _leaves(data) if p]
    mutations = [(choice, value)] + ([second] if second is not None else [])
    sets = []
    for index, nasty in mutations:
        path = paths[index % len(paths)]
        sets += ["--set", ".".join(map(str, path)) + "=" + json.dumps(nasty)]
    override = " ".join(sets)
    out = tmp_path_factory.mktemp("m") / "m.h5"
    old = os.environ.get("FFOPT_MEMORY_LIMIT")
    os.environ["FFOPT_MEMORY_LIMIT"] = "300M"  # keeps every accepted run small
    try:
        run = ["run", config, "-q", *sets, "--set", "tasks=1", "-o", out]
        for args in (["validate", config, *sets], run):
            start = time.monotonic()
            res = runner.invoke(app, [str(a) for a in args])
            assert res.exit_code in (0, 1, 2), (override, res.output)
            assert "Traceback" not in res.output, (override, res.output)
            assert "internal error" not in res.output, (override, res.output)  # a bug of ours
            assert res.exception is None or isinstance(res.exception, SystemExit), override
            assert time.monotonic() - start < 30, override
            if res.exit_code != 0:
                break
    finally:
        if old is None:
            os.environ.pop("FFOPT_MEMORY_LIMIT", None)
        else:
            os.environ["FFOPT_MEMORY_LIMIT"] = old


def test_report_skips_figures_it_cannot_draw_with_a_note(tmp_path):
    out = tmp_path / "ov.h5"
    res = run_cli("sweep", "noise", PAPER, "--levels", "1e308,1e307", "--realizations", "2",
                  "--set", "tasks=1", "--set", "estimator.mode=batch", "-q", "-o", out)  # fmt: skip
    assert res.exit_code in (0, 1) and out.exists()
    res = run_cli("report", out, "--out", tmp_path / "rep")
    assert res.exit_code == 0, res.output
    assert "not drawn" in res.output and (tmp_path / "rep" / "report.html").exists()


def test_numerical_warnings_become_one_line_notes(tmp_path):
    # a feedback gain that makes the loop marginal overflows inside numpy: a note, not a warning
    res = run_cli("sweep", "noise", PAPER, "--levels", "1e300", "--realizations", "2",
                  "--set", "tasks=1", "--set", "estimator.mode=batch", "-q",
                  "-o", tmp_path / "w.h5")  # fmt: skip
    assert "Warning" not in res.output and "warn(" not in res.output
    assert all(len(line) < 300 for line in res.output.splitlines())


# ------------------------------------------------------------------ concurrent writers
def _ffopt(*args, cwd):
    exe = Path(sys.executable).with_name("ffopt")
    return subprocess.Popen([str(exe), *map(str, args)], cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)  # fmt: skip


#: Why a writer that lost stopped: the winner was still writing, or (a loser that started
#: late, after a short winner had finished) its file already existed.  Either is exit 2 before
#: computing; the first is checked on its own, deterministically, by
#: test_a_sweep_into_a_file_another_process_is_writing_stops_before_computing.
LOST = ("is being written by another ffopt process", "already exists; pass --force")


def test_of_concurrent_writers_to_one_output_exactly_one_wins(tmp_path):
    """Four `ffopt run -o same.h5` started together: one writes, the other three stop at once
    with exit 2 naming the writer; the file is the winner's, complete."""
    import ffopt

    procs = [_ffopt("run", PAPER, "-q", *SMALL, "-o", "same.h5", cwd=tmp_path) for _ in range(4)]
    results = [(p.wait(timeout=120), p.stdout.read()) for p in procs]
    codes = sorted(code for code, _ in results)
    assert codes == [0, 2, 2, 2], results
    for code, output in results:
        if code == 2:
            assert any(f"same.h5: {why}" in output for why in LOST), output
    assert ffopt.read(tmp_path / "same.h5").tasks.count == 1
    assert not list(tmp_path.glob(".same.h5*"))  # no lock or temporary left


def test_concurrent_runs_without_out_each_get_their_own_file(tmp_path):
    procs = [_ffopt("run", PAPER, "-q", *SMALL, cwd=tmp_path) for _ in range(4)]
    assert [p.wait(timeout=120) for p in procs] == [0, 0, 0, 0]
    files = sorted((tmp_path / "runs").glob("paper-*.h5"))
    assert len(files) == 4, files  # distinct names, even within one second


def test_a_reservation_of_a_live_writer_is_respected_and_a_dead_ones_taken_over(tmp_path):
    from ffopt.errors import OutputBusy

    target = tmp_path / "r.h5"
    lock = tmp_path / ".r.h5.lock"
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        lock.write_text(str(sleeper.pid))
        res = run_cli("run", PAPER, "-q", *SMALL, "-o", target)
        assert res.exit_code == 2 and f"pid {sleeper.pid}" in res.output, res.output
        with pytest.raises(OutputBusy), store.reserved(target):
            pass
        assert not target.exists() and lock.read_text() == str(sleeper.pid)
    finally:
        sleeper.kill()
        sleeper.wait()
    # the writer is gone (killed): its reservation is taken over
    assert run_cli("run", PAPER, "-q", *SMALL, "-o", target).exit_code == 0
    assert target.exists() and not lock.exists()


def test_the_final_rename_never_replaces_a_file_that_appeared_meanwhile(tmp_path, monkeypatch):
    """Without --force the result is published with a hard link, which fails if the target
    exists: a file created after the first check (another writer's) is kept."""
    from ffopt.errors import InputError

    target = tmp_path / "late.h5"
    target.write_bytes(b"someone else's result")
    monkeypatch.setattr(store, "check_writable", lambda path, force: None)  # passed before
    with pytest.raises(InputError, match="already exists; pass --force"):
        store.atomic_write_bytes(target, lambda fh: fh.write(b"ours"), force=False)
    assert target.read_bytes() == b"someone else's result"
    assert not list(tmp_path.glob(".late.h5.*"))  # the temporary is removed
    store.atomic_write_bytes(target, lambda fh: fh.write(b"ours"), force=True)
    assert target.read_bytes() == b"ours"


def test_of_two_sweeps_into_one_file_the_second_stops_before_computing(tmp_path):
    import ffopt

    args = ("sweep", "noise", PAPER, "--levels", "1e-14,1e-13", "--realizations", "40", "-q",
            *SMALL, "-o", "s.h5")  # fmt: skip
    procs = [_ffopt(*args, cwd=tmp_path) for _ in range(3)]
    results = [(p.wait(timeout=300), p.stdout.read()) for p in procs]
    assert sorted(code for code, _ in results) == [0, 2, 2], results
    assert all(any(why in out for why in LOST) for code, out in results if code == 2), results
    assert ffopt.read(tmp_path / "s.h5").theta.shape[:2] == (2, 40)
    assert not (tmp_path / "s.h5.parts").exists()  # the winner's shards, removed when done


def test_a_sweep_into_a_file_another_process_is_writing_stops_before_computing(tmp_path):
    """While the output is reserved by a live writer (this test's process), sweeps into it stop
    with exit 2 naming the writer and leave no shard folder; once it is released one runs."""
    import ffopt

    args = ("sweep", "noise", PAPER, "--levels", "1e-14,1e-13", "--realizations", "4", "-q",
            *SMALL, "-o", "s.h5")  # fmt: skip
    with store.reserved(tmp_path / "s.h5"):
        procs = [_ffopt(*args, cwd=tmp_path) for _ in range(2)]
        results = [(p.wait(timeout=300), p.stdout.read()) for p in procs]
        assert [code for code, _ in results] == [2, 2], results
        for _, out in results:
            assert f"is being written by another ffopt process (pid {os.getpid()}" in out, out
        assert not (tmp_path / "s.h5.parts").exists() and not (tmp_path / "s.h5").exists()
    assert _ffopt(*args, cwd=tmp_path).wait(timeout=300) == 0
    assert ffopt.read(tmp_path / "s.h5").theta.shape[:2] == (2, 4)


def test_a_shard_folder_ffopt_did_not_make_is_refused_and_left_alone(tmp_path):
    out = tmp_path / "p.h5"
    args = ("sweep", "noise", PAPER, "--levels", "1e-13", "--realizations", "4", "-q",
            *SMALL, "-o", out)  # fmt: skip
    folder = store.shard_dir(out)
    folder.mkdir()
    (folder / "notes.txt").write_text("mine")
    res = run_cli(*args)
    assert res.exit_code == 2 and "is a folder ffopt did not make" in res.output
    assert (folder / "notes.txt").read_text() == "mine" and not out.exists()
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "data.bin").write_text("keep")
    (folder / "notes.txt").unlink()
    folder.rmdir()
    folder.symlink_to(elsewhere)
    res = run_cli(*args)
    assert res.exit_code == 2 and "is a symbolic link" in res.output
    assert sorted(p.name for p in elsewhere.iterdir()) == ["data.bin"] and not out.exists()


def test_a_file_left_in_the_sweeps_own_folder_is_kept_with_a_note(tmp_path, monkeypatch):
    from ffopt.sweep import runner

    out = tmp_path / "k.h5"
    original = store.write_sweep

    def write_then_drop_a_file(path, outcome, force=False):
        (store.shard_dir(path) / "mine.txt").write_text("keep")  # the user's, mid-sweep
        return original(path, outcome, force=force)

    monkeypatch.setattr(runner.store, "write_sweep", write_then_drop_a_file)
    res = run_cli("sweep", "noise", PAPER, "--levels", "1e-13", "--realizations", "4", "-q",
                  *SMALL, "-o", out)  # fmt: skip
    assert res.exit_code == 0 and out.exists(), res.output
    assert "holds files ffopt did not write: mine.txt" in res.output
    assert (store.shard_dir(out) / "mine.txt").read_text() == "keep"
    assert [p.name for p in store.shard_dir(out).iterdir()] == ["mine.txt"]


def test_force_starts_afresh_over_a_garbage_manifest(tmp_path):
    out = tmp_path / "g.h5"
    folder = store.shard_dir(out)
    folder.mkdir()
    (folder / "manifest.json").write_text("{garbage")
    args = ("sweep", "noise", PAPER, "--levels", "1e-13", "--realizations", "4", "-q",
            *SMALL, "-o", out)  # fmt: skip
    assert run_cli(*args).exit_code == 2
    res = run_cli(*args, "--force")
    assert res.exit_code == 0 and out.exists() and not folder.exists(), res.output


def test_a_name_too_long_for_the_temporaries_is_refused_before_computing(tmp_path):
    out = tmp_path / ("n" * 237 + ".h5")  # 240 bytes: legal, but not with ".NAME.PID.X.tmp"
    start = time.monotonic()
    res = run_cli("sweep", "noise", PAPER, "--levels", "1e-13", "--realizations", "4", "-q",
                  *SMALL, "-o", out)  # fmt: skip
    assert res.exit_code == 2 and "the name is 240 bytes" in res.output, res.output
    assert time.monotonic() - start < 5 and list(tmp_path.iterdir()) == []
    res = run_cli("run", PAPER, "-q", *SMALL, "-o", tmp_path / ("m" * 220 + ".h5"))
    assert res.exit_code == 0, res.output  # 223 bytes + 32 fit in 255


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda f: f.sweep_noise(PAPER, [1e-13], np.int64(3), jobs=1), None),
        (lambda f: f.sweep_noise(PAPER, 1e-13, 3, jobs=1), None),  # one level, as a number
        (lambda f: f.sweep_noise(PAPER, [1e-13], 2.5), "--realizations: expected a whole"),
        (lambda f: f.sweep_noise(PAPER, [1e-13], "3"), "--realizations: expected a whole"),
        (lambda f: f.sweep_noise(PAPER, object(), 3), "levels: expected numbers"),
        (lambda f: f.sweep_noise(PAPER, ["a"], 3), "levels: expected numbers"),
        (lambda f: f.sweep_noise(PAPER, [1e-13], 3, jobs=0), "--jobs: must be at least 1"),
        (lambda f: f.simulate(PAPER, out="x.h5", force="no"), "force: expected True or False"),
        (lambda f: f.report(5, "r"), "results: expected runs, sweeps"),
        (lambda f: f.report([5], "r"), "results: 5 is not a run"),
    ],
)
def test_api_arguments_of_the_wrong_type_are_input_errors(tmp_path, monkeypatch, call, message):
    import ffopt
    from ffopt.errors import InputError

    monkeypatch.chdir(tmp_path)
    if message is None:
        sweep = call(ffopt)  # accepted: numpy integers, a single level
        assert sweep.theta.shape[:2] == (1, 3)
        return
    with pytest.raises(InputError, match=message):
        call(ffopt)
    assert not (tmp_path / "x.h5").exists()


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda f: _replace(f, "signals/u", f["signals/u"][:-3]),
         "signals/u has 977 along time, signals/t 980"),
        (lambda f: _replace(f, "tasks/theta", np.zeros((1, 2))),
         "tasks/theta has 2 along parameter"),
        (lambda f: _replace(f, "signals/theta", np.zeros((980, 1, 1))),
         "signals/theta has 3 dimensions, the schema 2 (time, parameter)"),
        (lambda f: _replace(f, "signals/y0", np.array(["a"] * 980, dtype="S1")),
         "signals/y0 holds text where real numbers belong"),
        (lambda f: _replace(f, "model/basis", np.zeros((3, 3))),
         "model/basis has 3 along parameter"),
    ],
)  # fmt: skip
def test_result_files_that_contradict_the_schema_are_input_errors(tmp_path, edit, message):
    import h5py

    path = tmp_path / "d.h5"
    assert run_cli("run", PAPER, "-q", *SMALL, "-o", path).exit_code == 0
    with h5py.File(path, "a") as f:
        edit(f)
    res = run_cli("report", path, "--out", tmp_path / "r")
    assert res.exit_code == 2 and f"{path}: damaged ffopt result" in res.output, res.output
    assert message in res.output, res.output
    assert not (tmp_path / "r").exists()


def _replace(f, name, value):
    del f[name]
    f[name] = value


_YAML_CASES = [
    "a: 1e-13\nb: [1, 2.5, .5, -3e4, .inf, -.Inf, .nan]\nc: {d: null, e: ~, f: yes, g: 'x'}\n",
    "list:\n  - {mode: online, forgetting: 0.999}\n  - &anchor {x: 1}\n  - *anchor\n",
    "multi: |\n  line one\n  line two\nfolded: >\n  a\n  b\nkey with spaces: 0x1F\n",
    "when: 2024-01-01\nempty:\nnested:\n  deeper:\n    - - 1\n      - 2\n",
]


@pytest.mark.parametrize("case", range(len(_YAML_CASES) + 1))
def test_libyamls_parser_gives_the_data_and_lines_of_pyyamls_own(case, monkeypatch):
    """Where PyYAML has libyaml, configs are parsed with it; data and the line of every
    dotted path are those of PyYAML's pure-Python parser (every shipped config, and
    documents with anchors, block scalars, flow collections and YAML 1.1 scalars)."""
    import yaml

    from ffopt.config import yaml_source

    if not hasattr(yaml, "CSafeLoader"):
        pytest.skip("PyYAML without libyaml: only its own parser is used")
    texts = ([p.read_text() for p in sorted((ROOT / "configs").glob("*.yaml"))]
             if case == len(_YAML_CASES) else [_YAML_CASES[case]])  # fmt: skip
    for text in texts:
        fast = yaml_source.parse_document(text)

        resolvers = {
            first: list(found)
            for first, found in yaml_source._Loader.yaml_implicit_resolvers.items()
        }
        pure_loader = type("Pure", (yaml.SafeLoader,), {"yaml_implicit_resolvers": resolvers})
        monkeypatch.setattr(yaml_source, "_Loader", pure_loader)
        pure = yaml_source.parse_document(text)
        monkeypatch.undo()
        assert fast == pure
    assert isinstance(yaml_source.parse_yaml("1e-13"), float)


def test_the_default_worker_count_is_the_cores_this_process_may_run_on(monkeypatch):
    """``--jobs`` left out: as many workers as the process's CPU affinity allows (``taskset
    -c 0`` leaves one core, where two workers would share it), not the machine's count."""
    from ffopt import processes

    monkeypatch.delattr(os, "process_cpu_count", raising=False)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0}, raising=False)
    monkeypatch.setattr(os, "cpu_count", lambda: 64)
    assert processes.usable_cores() == 1
    monkeypatch.delattr(os, "sched_getaffinity")  # a platform without affinity: the machine's
    assert processes.usable_cores() == 64
    monkeypatch.setattr(os, "cpu_count", lambda: None)
    assert processes.usable_cores() == 1


def test_a_sweep_without_jobs_starts_as_many_workers_as_usable_cores(monkeypatch):
    import ffopt
    import ffopt.processes
    import ffopt.sweep

    real = ffopt.sweep.run_sweep
    asked = []

    def spy(plan, output, **kwargs):
        asked.append(kwargs["jobs"])
        return real(plan, output, **{**kwargs, "jobs": 1})

    monkeypatch.setattr(ffopt.processes, "usable_cores", lambda: 3)
    monkeypatch.setattr(ffopt.sweep, "run_sweep", spy)
    ffopt.sweep_noise(ffopt.example("paper"), [1e-14], 2, {"tasks": 1})
    assert asked == [3]


def test_more_jobs_than_shards_fork_one_worker_per_shard_and_too_many_are_named(
    tmp_path, monkeypatch
):
    """``--jobs 100000``: a fork pool starts every worker at once, so a sweep forks no more
    than one per shard (and none for a sweep small enough for this process); where the
    workers' noise blocks alone overflow the memory limit, ``--jobs`` is named, not
    ``--realizations``."""
    from ffopt.sweep.runner import IN_PROCESS_STEPS, worker_count

    assert worker_count(100000, 63, 1e9) == 63
    assert worker_count(2, 63, 1e9) == 2
    assert worker_count(100000, 1, 1e9) == 2  # one shard: still in a worker (crash-tolerant)
    assert worker_count(1, 63, 1e9) == 1
    assert worker_count(100000, 1, IN_PROCESS_STEPS) == 1
    big = ("--levels", "1e-14,1e-13,1e-12", "--realizations", "43000", "--jobs", "63")
    monkeypatch.setenv("FFOPT_MEMORY_LIMIT", "200M")
    res = run_cli("sweep", "noise", PAPER, *big, "-q", "-o", tmp_path / "never.h5")
    assert res.exit_code == 2 and not (tmp_path / "never.h5").exists()
    assert res.output.startswith("--jobs: 63 workers need about 0.489 GiB"), res.output
    res = run_cli("sweep", "noise", PAPER, "--levels", "1e-14", "--realizations", "2", "--jobs",
                  "100000", "-q", "--set", "tasks=1", "-o", tmp_path / "small.h5")  # fmt: skip
    assert res.exit_code == 0, res.output  # one shard, in this process: no 100000 workers
