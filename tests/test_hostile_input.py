"""Hostile input, third round: the environment (memory limit, debug switch, numba's thread
count, a deleted working folder), YAML that is not a config, values that overflow the loop,
messages that name what is wrong, and API arguments of every wrong type.  Each case: the
documented exit status, one clear line, no traceback, nothing written."""

from __future__ import annotations

import os
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from ffopt.cli import app
from tests.conftest import PAPER

runner = CliRunner()
SMALL = ("--set", "tasks=1")


def run_cli(*args):
    res = runner.invoke(app, [str(a) for a in args])
    assert "Traceback" not in res.output, res.output
    assert res.exception is None or isinstance(res.exception, SystemExit), res.exception
    return res


def ffopt_process(*args, cwd=None, env=None, timeout=300):
    """The CLI in a fresh process (what numba reads at import is read again)."""
    return subprocess.run([sys.executable, "-m", "ffopt", *map(str, args)], cwd=cwd,
                          env={**os.environ, **(env or {})}, capture_output=True, text=True,
                          timeout=timeout)  # fmt: skip


# ------------------------------------------------------------------ the environment
@pytest.mark.parametrize(
    "text", ["inf", "1e999", "1GB", "1Gi", "-1", "abc", "0", "nan", "1e3", "0.1"]
)
def test_a_memory_limit_that_is_not_a_byte_count_is_refused_by_name(monkeypatch, tmp_path, text):
    monkeypatch.setenv("FFOPT_MEMORY_LIMIT", text)
    res = run_cli("run", PAPER, "-q", *SMALL, "-o", tmp_path / "m.h5")
    assert res.exit_code == 2, res.output
    assert res.output.strip().splitlines() == [
        f"FFOPT_MEMORY_LIMIT: {text!r} is not a memory limit; give bytes or a number with K, M, "
        "G or T (binary: 16G, 512M, 1.5G)"
    ]
    assert not (tmp_path / "m.h5").exists()


@pytest.mark.parametrize(("text", "limit"), [("16G", 16 * 2**30), ("512m", 512 * 2**20),
                                             ("1.5G", 3 * 2**29), ("123456789", 123456789),
                                             (" 2T ", 2 * 2**40)])  # fmt: skip
def test_memory_limits_in_bytes_or_with_a_binary_suffix_are_read_exactly(monkeypatch, text, limit):
    from ffopt.budget import memory_limit

    monkeypatch.setenv("FFOPT_MEMORY_LIMIT", text)
    assert memory_limit() == (limit, "FFOPT_MEMORY_LIMIT")


@pytest.mark.parametrize(("value", "traceback"), [("0", False), ("false", False), ("no", False),
                                                  ("", False), ("1", True), ("yes", True),
                                                  ("TRUE", True)])  # fmt: skip
def test_ffopt_debug_shows_tracebacks_only_when_it_says_yes(monkeypatch, value, traceback):
    from ffopt.cli import debugging

    monkeypatch.setenv("FFOPT_DEBUG", value)
    assert debugging() is traceback


@pytest.mark.parametrize("threads", ["0", "-3", "two"])
def test_numba_thread_counts_below_one_are_refused_by_name(tmp_path, threads):
    res = ffopt_process("run", PAPER, "-q", *SMALL, "-o", tmp_path / "t.h5",
                        env={"NUMBA_NUM_THREADS": threads})  # fmt: skip
    assert res.returncode == 2, res.stderr
    assert res.stderr.strip() == (f"NUMBA_NUM_THREADS: {threads!r} is not a thread count; give 1 "
                                  "or more, or unset it")  # fmt: skip
    assert not (tmp_path / "t.h5").exists()


def test_a_deleted_working_folder_is_named_not_a_bare_file_not_found(tmp_path):
    gone = tmp_path / "gone"
    gone.mkdir()
    script = (f"import os, sys; os.chdir({str(gone)!r}); os.rmdir({str(gone)!r}); "
              f"sys.argv = ['ffopt', 'run', {str(PAPER)!r}, '-q', '--set', 'tasks=1', '-o', "
              f"{str(tmp_path / 'g.h5')!r}]; from ffopt.cli import main; main()")  # fmt: skip
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=300)  # fmt: skip
    assert res.returncode == 2, res.stderr
    assert res.stderr.strip() == ("the working folder no longer exists (it was deleted or moved); "
                                  "change to an existing folder")  # fmt: skip


def test_developer_warnings_are_not_printed_as_notes(monkeypatch, tmp_path):
    import ffopt.api

    real = ffopt.api.simulate

    def leaky(*args, **kwargs):
        warnings.warn("unclosed file <_io.BufferedReader name='x'>", ResourceWarning, stacklevel=1)
        warnings.warn("old API", DeprecationWarning, stacklevel=1)
        return real(*args, **kwargs)

    monkeypatch.setattr(ffopt.api, "simulate", leaky)
    res = run_cli("run", PAPER, "-q", *SMALL, "-o", tmp_path / "w.h5")
    assert res.exit_code == 0 and res.output.strip() == str(tmp_path / "w.h5"), res.output


# ------------------------------------------------------------------ YAML that is not a config
@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("? [a, b]\n: 1\n", "c.yaml:1: (yaml): a key must be a name, not a list"),
        ("name: x\nplant:\n  ? {m: 1}\n  : 2\n",
         "c.yaml:3: (yaml): a key must be a name, not a mapping"),
        ("- 1\n- 2\n", "c.yaml: the config is a list, not a mapping of keys to values"),
        ("just text\n", "c.yaml: the config is a str, not a mapping of keys to values"),
        ("", "c.yaml: the config is empty"),
        ("# only a comment\n", "c.yaml: the config is empty"),
    ],
)  # fmt: skip
def test_yaml_that_is_not_a_mapping_is_refused_with_file_and_line(tmp_path, monkeypatch, text,
                                                                  message):  # fmt: skip
    monkeypatch.chdir(tmp_path)
    (tmp_path / "c.yaml").write_text(text)
    res = run_cli("validate", "c.yaml")
    assert res.exit_code == 2 and res.output.strip().splitlines()[0] == message, res.output


# ------------------------------------------------------------------ values the loop cannot hold
def test_a_plant_that_overflows_double_precision_is_blamed_on_the_plant(tmp_path):
    res = run_cli("validate", PAPER, "--set", "plant.mass=1e308")
    assert res.exit_code == 2
    assert res.output.startswith(
        "--set plant.mass: the sampled plant is numerically zero or not "
        "finite (its coefficients under- or overflow double precision)"
    )
    res = run_cli("validate", PAPER, "--set", "plant.mass=1e-308")  # the loop's response overflows
    assert (
        res.exit_code == 2
        and "plant, feedback: the loop's frequency response is not finite" in res.output
    )


def test_a_sample_time_whose_sampling_overflows_is_bad_input_not_an_internal_error():
    # Python's float power raises OverflowError where numpy's gives inf: Ts^2 at Ts = 1e300
    res = run_cli("validate", PAPER, "--set", "sample_time=1e300")
    assert res.exit_code == 2 and "internal error" not in res.output
    assert "sample_time: 1e+300 s: sampling the loop overflows double precision" in res.output


def test_a_pole_on_the_unit_circle_is_called_marginal_not_1_ge_1(tmp_path):
    res = run_cli("run", PAPER, "-q", *SMALL, "--set", "plant.mass=1e300", "-o", tmp_path / "u.h5")
    assert res.exit_code == 1
    assert "marginally stable at best: a closed-loop pole on the unit circle" in res.output
    assert ">= 1" not in res.output and not (tmp_path / "u.h5").exists()


def test_the_instability_message_keeps_the_digits_that_matter():
    from ffopt.simulation.experiment import _instability

    assert _instability(1 + 3e-12).endswith("1 + 3e-12, on the unit circle to within rounding")
    assert _instability(1.25) == "unstable: largest closed-loop pole magnitude 1.25 > 1"
    assert "not finite" in _instability(float("inf"))


def test_a_parameter_sweep_names_the_value_whose_loop_is_unstable(tmp_path):
    res = run_cli("sweep", "param", "plant.mass", PAPER, "--values", "2,1e300", "--realizations",
                  "2", "-q", *SMALL, "-o", tmp_path / "s.h5")  # fmt: skip
    assert res.exit_code == 1, res.output
    assert res.output.startswith("plant.mass = 1e300 (--values): the closed loop is marginally")
    assert not (tmp_path / "s.h5").exists() and not (tmp_path / "s.h5.parts").exists()


def test_no_bias_because_every_realization_diverged_says_so():
    from types import SimpleNamespace

    from ffopt.reporting.findings import _why_no_bias

    nan = np.full((2, 1, 1), np.nan)
    diverged = SimpleNamespace(count=np.zeros(2, int), mean=nan)
    assert _why_no_bias(diverged, 0, 0) == "every realization diverged"
    zero = SimpleNamespace(count=np.full(2, 5), mean=np.ones((2, 1, 1)))
    assert _why_no_bias(zero, 0, 0) == "the reference is zero"


# ------------------------------------------------------------------ the Python API
def _api_calls(tmp):
    """(the argument the message must name, the call) for every wrong type of every argument."""
    out = str(tmp / "x.h5")
    nasty = [5, 1.5, True, b"x", object(), np.array([1.0, 2.0]), float("nan"), -1]
    for bad in nasty:
        yield "out", lambda f, b=bad: f.simulate(PAPER, {"tasks": 1}, out=b)
        yield "overrides", lambda f, b=bad: f.simulate(PAPER, b, out=out)
        yield "path", lambda f, b=bad: f.read(b)
        yield "key", lambda f, b=bad: f.sweep_param(PAPER, b, "1,2", 2, out=out)
        if not isinstance(bad, np.ndarray):  # an array of values is a list of values
            yield "values", lambda f, b=bad: f.sweep_param(PAPER, "plant.mass", b, 2, out=out)
        yield (
            "on_progress",
            lambda f, b=bad: f.sweep_noise(PAPER, "1e-13", 2, {"tasks": 1}, out=out, on_progress=b),
        )
        yield "overrides", lambda f, b=bad: f.load_config(PAPER, b)
        yield "out", lambda f, b=bad: f.report(str(PAPER), b)
        yield "config", lambda f, b=bad: f.simulate(b)
        if not isinstance(bad, bool):
            yield (
                "--executor",
                lambda f, b=bad: f.sweep_noise(PAPER, "1e-13", 2, out=out, executor=b),
            )
            yield (
                "log",
                lambda f, b=bad: f.sweep_param(PAPER, "plant.mass", "1:2:2", 2, log=b, out=out),
            )
            yield "check_loop", lambda f, b=bad: f.load_config(PAPER, check_loop=b)
    yield "overrides", lambda f: f.load_config(PAPER, {5: 1})
    yield "config", lambda f: f.simulate(str(PAPER).encode())


def test_api_arguments_of_every_wrong_type_are_input_errors_that_name_them(tmp_path, monkeypatch):
    """Every call with a wrong type (about 100) raises InputError naming the argument, never
    TypeError, AttributeError or ValueError from inside, and writes nothing."""
    import ffopt
    from ffopt.errors import InputError

    monkeypatch.chdir(tmp_path)
    calls = list(_api_calls(tmp_path))
    assert len(calls) > 90
    for argument, call in calls:
        with pytest.raises(InputError) as caught:
            call(ffopt)
        assert str(caught.value).startswith(f"{argument}: "), (argument, str(caught.value))
        assert list(tmp_path.iterdir()) == [], argument


# ------------------------------------------------------------------ damaged result files
@pytest.fixture(scope="module")
def result_files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("results")
    run, sweep = folder / "run.h5", folder / "sweep.h5"
    assert run_cli("run", PAPER, "-q", "--set", "tasks=2", "-o", run).exit_code == 0
    assert run_cli("sweep", "noise", PAPER, "--levels", "1e-14,1e-13", "--realizations", "2",
                   "--set", "tasks=2", "--set", "estimator.mode=batch", "-q",
                   "-o", sweep).exit_code == 0  # fmt: skip
    return {"run": run, "sweep": sweep}


def _link(kind):
    import h5py

    def edit(f, name):
        del f[name]
        f[name] = h5py.ExternalLink("/nonexistent.h5", "/x") if kind == "external" else \
            h5py.SoftLink("/nowhere")  # fmt: skip

    return edit


def _as(value):
    def edit(f, name):
        shape = f[name].shape
        del f[name]
        f[name] = value(shape)

    return edit


OWN_DATA = "an ffopt result holds its own data"
DAMAGES = {
    "external link": (_link("external"), "{name} is an external link; " + OWN_DATA),
    "soft link": (_link("soft"), "{name} is a soft link; " + OWN_DATA),
    "group": (lambda f, n: (f.__delitem__(n), f.create_group(n)),
              "{name} is a group where a dataset belongs"),
    "scalar": (_as(lambda shape: 1.0), "{name} has 0 dimensions, the schema"),
    "complex": (_as(lambda shape: np.ones(shape, complex)), "{name} holds complex128 values where"),
    "int8": (_as(lambda shape: np.ones(shape, np.int8)),
             "{name} holds int8 values where real numbers belong"),
}  # fmt: skip


@pytest.mark.parametrize("damage", sorted(DAMAGES))
@pytest.mark.parametrize(("kind", "name"), [("run", "tasks/theta"), ("run", "signals/u"),
                                            ("sweep", "sweep/theta_mean"),
                                            ("sweep", "sweep/theta")])  # fmt: skip
def test_damaged_datasets_are_exit_2_naming_file_and_dataset(result_files, tmp_path, damage,
                                                            kind, name):  # fmt: skip
    import shutil

    import h5py

    edit, message = DAMAGES[damage]
    path = tmp_path / f"{kind}.h5"
    shutil.copy(result_files[kind], path)
    with h5py.File(path, "a") as f:
        edit(f, name)
    res = run_cli("report", path, "--out", tmp_path / "r")
    assert res.exit_code == 2, res.output
    assert res.output.startswith(f"{path}: ") and message.format(name=name) in res.output
    assert not (tmp_path / "r").exists()


def test_unknown_datasets_are_not_read_and_oversized_ones_refused_before_loading(
        result_files, tmp_path, monkeypatch):  # fmt: skip
    """A compressed 2 GiB dataset ffopt does not know (a few kB on disk) is left unread; a
    declared one of that size is refused from its shape, before any memory is taken."""
    import resource
    import shutil

    import h5py

    import ffopt

    path = tmp_path / "bomb.h5"
    shutil.copy(result_files["run"], path)
    with h5py.File(path, "a") as f:
        f.create_dataset("signals/unknown", shape=(2**28,), dtype="f8", chunks=(2**20,),
                         compression="gzip", fillvalue=0.0)  # fmt: skip
    assert path.stat().st_size < 10**6
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    run = ffopt.read(path)
    assert "unknown" not in run.signals.arrays
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before < 500_000  # kB: < 0.5 GB
    with h5py.File(path, "a") as f:
        del f["signals/unknown"]
        del f["signals/u"]
        f.create_dataset("signals/u", shape=(2**28,), dtype="f8", chunks=(2**20,),
                         compression="gzip", fillvalue=0.0)  # fmt: skip
    monkeypatch.setenv("FFOPT_MEMORY_LIMIT", "1G")
    from ffopt.errors import InputError

    with pytest.raises(InputError, match="its datasets would take 2 GiB in memory, above the"):
        ffopt.read(path)
    monkeypatch.setenv("FFOPT_MEMORY_LIMIT", "64G")  # allowed, but its length contradicts t
    with pytest.raises(InputError, match="signals/u has 268435456 along time, signals/t 1960"):
        ffopt.read(path)
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before < 500_000


@pytest.mark.parametrize("edit", ["missing keys", "not yaml", "a list"])
def test_a_stored_config_that_is_damaged_is_exit_2(result_files, tmp_path, edit):
    import shutil

    import h5py

    path = tmp_path / "c.h5"
    shutil.copy(result_files["sweep"], path)
    with h5py.File(path, "a") as f:
        f.attrs["config"] = {"missing keys": "name: x\nseed: 1\n", "not yaml": "{{{",
                             "a list": "- 1\n"}[edit]  # fmt: skip
        for key in ("experiment_key", "estimator_description"):  # force the fallback
            f.attrs.pop(key, None)
    res = run_cli("report", path, "--out", tmp_path / "r")
    assert res.exit_code == 2 and res.output.startswith(f"{path}: "), res.output
    assert not (tmp_path / "r").exists()


def test_a_report_that_cannot_be_written_whole_leaves_nothing(result_files, tmp_path,
                                                             monkeypatch):  # fmt: skip
    """The disk fills while the third file is written: no figure and no page is left (each
    waits as a synced temporary until all are written), and no temporary either."""
    import errno

    import ffopt.store

    real = ffopt.store._write_fully
    calls = []

    def fills(fd, data, path):
        calls.append(path)
        if len(calls) == 3:
            raise ffopt.store.InputError(f"no space left on device: {path}")
        return real(fd, data, path)

    monkeypatch.setattr(ffopt.store, "_write_fully", fills)
    out = tmp_path / "r"
    res = run_cli("report", result_files["run"], "--out", out)
    assert res.exit_code == 2 and "no space left on device" in res.output
    assert not out.exists() or list(out.iterdir()) == []
    assert errno.ENOSPC  # the message is the one a real ENOSPC gives (test_hostile)


def test_a_report_folder_whose_name_is_not_utf8_gets_its_page(result_files, tmp_path):
    out = Path(os.fsdecode(bytes(tmp_path) + b"/rep\xff"))
    res = run_cli("report", result_files["run"], "--out", out)
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in out.iterdir()) == ["control.png", "error.png",
                                                     "parameter.png", "report.html"]  # fmt: skip


# ------------------------------------------------------------------ bounded costs
@pytest.mark.parametrize("where", ["feedforward.basis", "feedforward.shaper"])
def test_filters_longer_than_the_documented_limit_are_refused_before_compiling(tmp_path, where):
    from ffopt.feedforward.basis import MAX_FILTER_TAPS

    taps = [0.0, 1.0, -2.0, 1.0] + [0.0] * (MAX_FILTER_TAPS - 3)  # one more than allowed
    value = f"[{taps}]" if where.endswith("basis") else f"{taps}"
    start = time.monotonic()
    res = run_cli("run", PAPER, "-q", *SMALL, "--set", f"{where}={value}", "-o", tmp_path / "f.h5")
    assert res.exit_code == 2 and time.monotonic() - start < 10, res.output
    assert f"{MAX_FILTER_TAPS + 1} coefficients, more than {MAX_FILTER_TAPS}" in res.output
    assert res.output.startswith(f"--set {where}: ") and not (tmp_path / "f.h5").exists()


def test_a_theory_above_its_cost_limit_is_skipped_with_a_note(tmp_path, monkeypatch):
    """The batch theory's cost grows as tasks x samples: above the documented limit the sweep
    stores NaN theory and says why, instead of computing for minutes."""
    import importlib

    import ffopt

    module = importlib.import_module("ffopt.theory.predict")  # the package names the function
    monkeypatch.setattr(module, "MAX_THEORY_WORK", 2 * 1960 - 1)
    start = time.monotonic()
    with pytest.warns(UserWarning, match="no theory: 2 tasks x 1960 samples") as caught:
        sweep = ffopt.sweep_noise(PAPER, [1e-13], 2, {"tasks": 2, "estimator.mode": "batch"},
                                  jobs=1)  # fmt: skip
    assert time.monotonic() - start < 30 and len(caught) >= 1
    assert np.all(np.isnan(sweep.theory)) and any("above the theory's limit" in n
                                                  for n in sweep.notes)  # fmt: skip


def test_the_settled_impulse_response_changes_no_theory_digit():
    """Zeroing the tail of S's impulse response below 1e-40 of its energy (what makes each
    task's theory cost the loop's settling time, not the record) leaves the LS theory's mean
    and the first task's spread unchanged to 1e-12 (against the whole record's response)."""
    import dataclasses

    from ffopt.config import build_experiment, load_config
    from ffopt.simulation import prepare
    from ffopt.theory import predict
    from ffopt.theory import responses as responses_module

    loop = prepare(build_experiment(load_config(PAPER, ["tasks=8", "estimator.mode=batch"])))
    settled = responses_module.loop_responses(loop)
    assert settled.s_support.size < loop.n_samples / 2  # it does settle within the record
    whole = responses_module.settled  # the un-truncated response, for the reference
    try:
        responses_module.settled = lambda s: s
        reference = predict(loop, 1e-12)
    finally:
        responses_module.settled = whole
    truncated = predict(loop, 1e-12)
    np.testing.assert_allclose(truncated.theta, reference.theta, rtol=1e-12)
    np.testing.assert_allclose(truncated.std[0], reference.std[0], rtol=1e-12)  # its own
    # later tasks add the inherited term, whose sensitivities are central differences: they
    # amplify the FFTs' rounding, which differs with the transform length (2e-12 seen)
    np.testing.assert_allclose(truncated.std, reference.std, rtol=1e-10)
    assert dataclasses.is_dataclass(truncated)


def test_a_run_of_many_tasks_prints_a_bounded_table(tmp_path):
    from ffopt.result_tables import MAX_TABLE_TASKS, TABLE_ENDS, task_table

    n = 5000
    theta = np.full((n, 1), 2.0)
    flags = np.zeros(n, dtype=np.int64)
    flags[[3, 4000]] = 1
    flags[10:100] |= 2
    table = task_table("t", theta, np.array([2.0]), np.ones(n), np.ones(n), flags)
    assert len(table.rows) == 2 * TABLE_ENDS + 1 and table.rows[TABLE_ENDS][0] == "..."
    assert [r[0] for r in table.rows[-2:]] == ["4999", "5000"]
    assert table.notes[0].startswith(f"{n} tasks: the first and last {TABLE_ENDS} shown")
    assert "task 4: Phi'Phi" in table.notes[1] and "task 4001: Phi'Phi" in table.notes[2]
    assert table.notes[3].startswith("tasks 11, 12, 13, 14, 15, 16, 17, 18, 19, 20 and 80 more:")
    small = task_table("t", theta[:MAX_TABLE_TASKS], np.array([2.0]), np.ones(MAX_TABLE_TASKS),
                       np.ones(MAX_TABLE_TASKS))  # fmt: skip
    assert len(small.rows) == MAX_TABLE_TASKS and not small.notes


# ------------------------------------------------------------------ concurrent writers
def _reserve_and_write(target: str, barrier, results) -> None:
    """One writer: wait for the others, then reserve the target, hold it briefly, publish."""
    from ffopt import store
    from ffopt.errors import OutputBusy

    barrier.wait()
    try:
        with store.reserved(target):
            time.sleep(0.05)  # computing
            store.atomic_write_bytes(Path(target), lambda fh: fh.write(str(os.getpid()).encode()),
                                     force=False)  # fmt: skip
        results.put(("won", os.getpid()))
    except OutputBusy:
        results.put(("busy", os.getpid()))
    except Exception as exc:  # "already exists": a writer that came after the winner finished
        results.put((type(exc).__name__, str(exc)))


def test_of_writers_started_together_exactly_one_wins_in_each_of_20_trials(tmp_path):
    """Four processes released by one barrier reserve the same target, 20 times over: each
    time exactly one publishes and the file is that one's; no lock or temporary is left."""
    import multiprocessing

    context = multiprocessing.get_context("fork")
    for trial in range(20):
        target = tmp_path / f"t{trial}.h5"
        barrier, results = context.Barrier(4), context.Queue()
        procs = [context.Process(target=_reserve_and_write, args=(str(target), barrier, results))
                 for _ in range(4)]  # fmt: skip
        for p in procs:
            p.start()
        outcomes = [results.get(timeout=30) for _ in procs]
        for p in procs:
            p.join(timeout=30)
        winners = [pid for kind, pid in outcomes if kind == "won"]
        assert len(winners) == 1, outcomes
        assert all(kind in ("won", "busy", "InputError") for kind, _ in outcomes), outcomes
        assert target.read_text() == str(winners[0])
        assert sorted(p.name for p in tmp_path.glob(f".t{trial}.h5*")) == []


@pytest.mark.parametrize(("key", "value", "message"), [
    ("status", np.arange(3), "attribute status holds ndarray where text belongs"),
    ("name", 5, "attribute name holds int64 where text belongs"),
])  # fmt: skip
def test_root_attributes_of_the_wrong_kind_are_exit_2(result_files, tmp_path, key, value,
                                                     message):  # fmt: skip
    import shutil

    import h5py

    path = tmp_path / "a.h5"
    shutil.copy(result_files["run"], path)
    with h5py.File(path, "a") as f:
        f.attrs[key] = value
    res = run_cli("report", path, "--out", tmp_path / "r")
    assert res.exit_code == 2 and res.output.startswith(f"{path}: ") and message in res.output
    assert not (tmp_path / "r").exists()


NASTY_VALUES = [np.nan, np.inf, -np.inf, 0.0, -1.0, 1e308, 5e-324, "x", "", 2**62, True,
                np.zeros(0), np.zeros((0, 3)), np.full(3, np.nan), np.ones((2, 2, 2, 2)),
                np.array([b"a", b"b"]), np.int8(1), np.complex128(1j), "1e-13",
                "é" * 1000]  # fmt: skip


@settings(max_examples=int(os.environ.get("FFOPT_FUZZ_EXAMPLES", "6")), deadline=None,
          suppress_health_check=list(HealthCheck))  # fmt: skip
@given(kind=st.sampled_from(["run", "sweep"]), choice=st.integers(0, 10**6),
       value=st.sampled_from(NASTY_VALUES), in_place=st.booleans())  # fmt: skip
def test_random_damage_to_a_result_file_is_read_or_refused_never_an_internal_error(
    result_files, tmp_path_factory, kind, choice, value, in_place
):
    # one dataset or attribute of a valid run or sweep file replaced by a nasty value, or one
    # element of a real dataset (in_place); `report` draws it or refuses it, exit 0 or 2
    import shutil

    import h5py

    folder = tmp_path_factory.mktemp("damaged")
    path = folder / f"{kind}.h5"
    shutil.copy(result_files[kind], path)
    with h5py.File(path, "a") as f:
        items = []
        f.visititems(lambda n, o: items.append(("dataset", n)) if isinstance(o, h5py.Dataset)
                     else items.extend(("attribute", n, k) for k in o.attrs))  # fmt: skip
        items += [("attribute", "", k) for k in f.attrs]
        item = items[choice % len(items)]
        if item[0] == "attribute":
            (f[item[1]] if item[1] else f).attrs[item[2]] = value
        elif in_place and np.ndim(value) == 0 and f[item[1]].dtype.kind == "f" \
                and f[item[1]].size and not isinstance(value, str):  # fmt: skip
            data = f[item[1]][()]
            data.reshape(-1)[choice % data.size] = value
            f[item[1]][...] = data
        else:
            del f[item[1]]
            f[item[1]] = value
    res = run_cli("report", path, "--out", folder / "r", "-q")
    assert res.exit_code in (0, 2), (item, value, res.output)
    assert "internal error" not in res.output and "Traceback" not in res.output, (item, value)
