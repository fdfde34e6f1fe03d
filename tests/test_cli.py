"""The command line through typer's CliRunner: outputs, overwrites, and every bad input."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from ffopt.cli import app
from tests.conftest import PAPER

runner = CliRunner()


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def write_config(tmp_path: Path, text: str, name="c.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def paper_text(**replace) -> str:
    text = PAPER.read_text()
    for old, new in replace.items():
        assert old in text
        text = text.replace(old, new)
    return text


def test_run_writes_the_contract_layout(tmp_path):
    out = tmp_path / "paper.h5"
    # the paper's P0 = p0 I: its noise-free estimate is within 2e-6 after one task
    res = invoke("run", PAPER, "--out", out, "--set", "estimator.prior=identity")
    assert res.exit_code == 0, res.output
    assert "crossover 5.199 Hz" in res.output and "per task" in res.output
    with h5py.File(out) as f:
        assert f.attrs["kind"] == "run"
        assert yaml.safe_load(f.attrs["config"])["name"] == "paper"
        assert "ffopt_version" in f.attrs
        assert f.attrs["normals"] == "ziggurat-512-2x32"  # how the noise was made
        sig = f["signals"]
        n = sig["t"].shape[0]
        for name in ("t", "r", "r_shaped", "u", "u_ff", "u_fb", "y0", "y_m", "v", "error",
                     "task", "covariance_diagonal"):  # fmt: skip
            assert sig[name].shape[0] == n
        assert sig["theta"].shape == (n, 1)
        np.testing.assert_allclose(sig["error"][()], sig["r_shaped"][()] - sig["y0"][()])
        np.testing.assert_allclose(sig["u"][()], sig["u_ff"][()] + sig["u_fb"][()])
        model = f["model"]
        for name in ("plant_num", "plant_den", "feedback_num", "feedback_den", "shaper"):
            assert model[name].ndim == 1
        assert model["basis"].shape == (1, 3)
        np.testing.assert_allclose(model["theta_true"][()], [2.0])
        np.testing.assert_allclose(model["shaper"][()], [0, 0.5, 0.5])
        tasks = f["tasks"]
        assert tasks["theta"].shape == (8, 1)
        assert tasks["rms_error"].shape == tasks["max_error"].shape == (8,)
        assert abs(tasks["theta"][0, 0] - 2.0) < 2e-6


def test_resolved_config_reproduces_the_run(tmp_path):
    a, b = tmp_path / "a.h5", tmp_path / "b.h5"
    assert invoke("run", PAPER, "-o", a, "--set", "noise.variance=1e-13", "-q").exit_code == 0
    with h5py.File(a) as f:
        resolved = write_config(tmp_path, f.attrs["config"], "resolved.yaml")
        y_a = f["signals/y_m"][()]
    assert invoke("run", resolved, "-o", b, "-q").exit_code == 0
    with h5py.File(b) as f:
        np.testing.assert_array_equal(f["signals/y_m"][()], y_a)


def test_existing_output_is_not_overwritten_without_force(tmp_path):
    out = tmp_path / "x.h5"
    out.write_bytes(b"precious")
    res = invoke("run", PAPER, "-o", out, "-q")
    assert res.exit_code == 2
    assert "already exists" in res.output and "--force" in res.output
    assert out.read_bytes() == b"precious"
    assert invoke("run", PAPER, "-o", out, "-q", "--force").exit_code == 0
    with h5py.File(out) as f:
        assert f.attrs["kind"] == "run"
    assert not list(tmp_path.glob(".*tmp"))  # no temporary file left behind


def test_set_overrides_any_key(tmp_path):
    out = tmp_path / "b.h5"
    overrides = ["noise.variance=0", "estimator.mode=batch", "feedforward.theta_init=[2.0]"]
    res = invoke("run", PAPER, "-o", out, "-q", *(x for o in overrides for x in ("--set", o)))
    assert res.exit_code == 0, res.output
    with h5py.File(out) as f:
        cfg = yaml.safe_load(f.attrs["config"])
        assert cfg["estimator"]["mode"] == "batch"
        assert f["signals/theta"][0, 0] == 2.0
        assert np.max(np.abs(f["signals/error"][()])) < 1e-12  # exact feedforward from the start


def test_default_output_goes_under_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = invoke("run", PAPER, "-q")
    assert res.exit_code == 0
    files = list((tmp_path / "runs").glob("paper-*.h5"))
    assert len(files) == 1
    assert invoke("run", PAPER, "-q").exit_code == 0  # a second run never overwrites the first
    assert len(list((tmp_path / "runs").glob("paper-*.h5"))) == 2


BAD = {
    "unknown key": (dict(replace={"  mass: 2.0": "  mass: 2.0\n  colour: red"}),
                    r"c.yaml:12: plant.colour: is not a setting of kind 'mass'"),
    "wrong type": (dict(replace={"tasks: 8": "tasks: eight"}),
                   "c.yaml:8: tasks: Input should be a valid integer"),
    "negative variance": (dict(replace={"variance: 0.0": "variance: -1.0e-13"}),
                          "noise.variance: Input should be greater than or equal to 0"),
    "forgetting above one": (dict(replace={"  mode: online ": "  mode: online\n  forgetting: 1.5"}),
                             "estimator.forgetting: Input should be less than or equal to 1"),
    "basis and theta_init lengths": (dict(replace={"theta_init: [0.0]": "theta_init: [0.0, 1.0]"}),
                                     "feedforward.theta_init: has 2 values but"),
    # PyYAML notices the unclosed flow sequence on the next line
    "yaml syntax": (dict(replace={"tasks: 8": "tasks: [8"}), "c.yaml:9: (yaml)"),
    "bad estimator mode": (dict(replace={"mode: online": "mode: sometimes"}),
                           "estimator: Input tag 'sometimes' found using 'mode'"),
    "forgetting in batch mode": (dict(replace={"mode: online": "mode: batch\n  forgetting: 0.9"}),
                                 "estimator.forgetting: is not a setting of mode 'batch'"),
    "covariance limit without forgetting": (
        dict(replace={"  mode: online ": "  mode: online\n  covariance_limit: 10.0"}),
        "estimator.covariance_limit: has no effect with forgetting = 1"),
    "tustin plant": (dict(replace={"kind: mass\n  mass: 2.0": "kind: transfer_function\n  "
                                   "num: [1.0]\n  den: [2.0, 0.0, 0.0]\n  discretization: tustin"}),
                     "plant.discretization: tustin cannot sample a plant"),
    "distance with moves": (dict(replace={"  dwell: 0.7": "  dwell: 0.7\n  moves: "
                                          "[{distance: 0.05}]"}),
                            "reference.distance: is not used when moves is given"),
    "limits unused": (dict(replace={"  dwell: 0.7": "  dwell: 0.7\n  moves: [{distance: 0.05, "
                                    "limits: {velocity: 1, acceleration: 1, jerk: 1, snap: 1}}]",
                                    "  distance: 0.1 ": "  "}),
                      "reference.limits: is not used: every move sets its own limits"),
    "bad plant kind": (dict(replace={"kind: mass": "kind: spring"}), "plant: Input tag 'spring'"),
    "improper plant": (dict(replace={"kind: mass\n  mass: 2.0":
                                     "kind: discrete\n  num: [1.0, 1.0]\n  den: [1.0, -1.0]"}),
                       "plant.num: the discrete plant must be strictly proper"),
    "bad basis name": (dict(replace={"basis: [acceleration]": "basis: [accel]"}),
                       "feedforward.basis.0: must be one of position"),
    # a missing key is reported at the mapping that lacks it (the document starts on line 5)
    "missing key": (dict(replace={"sample_time: 0.001          # Ts [s]\n": ""}),
                    "c.yaml:5: sample_time: Field required: give Ts [s]"),
    "misspelt key": (dict(replace={"sample_time:": "sampletime:"}),
                     "sampletime: unknown key; did you mean sample_time?"),
}  # fmt: skip


@pytest.mark.parametrize("case", list(BAD))
def test_bad_config_exits_2_with_file_line_path_message(tmp_path, case):
    spec, expected = BAD[case]
    path = write_config(tmp_path, paper_text(**spec["replace"]))
    for command in ("run", "validate"):
        res = (
            invoke(command, path, "-o", tmp_path / "o.h5")
            if command == "run"
            else invoke(command, path)
        )
        assert res.exit_code == 2, res.output
        assert expected in res.output, res.output
        assert "Traceback" not in res.output
    assert not (tmp_path / "o.h5").exists()


def test_every_problem_gets_its_own_line(tmp_path):
    text = paper_text(**{"variance: 0.0": "variance: -1.0",
                         "  mode: online ": "  mode: online\n  forgetting: 2"})  # fmt: skip
    res = invoke("validate", write_config(tmp_path, text))
    assert res.exit_code == 2
    lines = res.output.splitlines()
    assert len(lines) == 2
    # exactly file:line: dotted.path: message
    assert (
        lines[0]
        == f"{tmp_path / 'c.yaml'}:31: noise.variance: Input should be greater than or equal to 0"
    )
    assert lines[1].startswith(f"{tmp_path / 'c.yaml'}:34: estimator.forgetting: ")


def test_missing_file_and_bad_override_exit_2(tmp_path):
    res = invoke("run", tmp_path / "nope.yaml")
    assert res.exit_code == 2 and "nope.yaml: file not found" in res.output
    res = invoke("validate", PAPER, "--set", "estimator.forgetting=0")
    assert res.exit_code == 2
    assert "--set estimator.forgetting: Input should be greater than 0" in res.output
    res = invoke("validate", PAPER, "--set", "novalue")
    assert res.exit_code == 2 and "expected dotted.key=value" in res.output


def test_unstable_loop_exits_1(tmp_path):
    text = paper_text(**{"num: [1.9e8, 2.9849e9]": "num: [-1.9e8, -2.9849e9]"})
    res = invoke("run", write_config(tmp_path, text), "-o", tmp_path / "u.h5")
    assert res.exit_code == 1
    assert "closed loop is unstable" in res.output and "Traceback" not in res.output
    assert not (tmp_path / "u.h5").exists()


def test_diverging_run_exits_1_and_keeps_the_signals(tmp_path):
    out = tmp_path / "d.h5"
    res = invoke("run", PAPER, "-o", out, "-q", "--set", "feedforward.theta_init=[1.0e308]",
                 "--set", "estimator.mode=none")  # fmt: skip
    assert res.exit_code == 1
    assert "diverged" in res.output and "at sample" in res.output
    with h5py.File(out) as f:
        assert f.attrs["status"] == "diverged" and f.attrs["failed_at"] > 0


def test_singular_batch_says_so(tmp_path):
    res = invoke("run", PAPER, "-o", tmp_path / "s.h5", "--set", "estimator.mode=batch",
                 "--set", "reference.distance=0")  # fmt: skip
    assert res.exit_code == 0
    assert "singular" in res.output and "previous estimate kept" in res.output


def test_schema_and_validate():
    res = invoke("schema")
    assert res.exit_code == 0
    schema = json.loads(res.output)
    assert "plant" in schema["properties"] and schema["additionalProperties"] is False
    res = invoke("validate", PAPER)
    assert res.exit_code == 0 and "valid" in res.output


def test_unwritable_output_exits_2_without_traceback(tmp_path):
    blocker = tmp_path / "afile"
    blocker.write_text("a file where a folder would have to be")
    res = invoke("run", PAPER, "-q", "-o", blocker / "x.h5")
    assert res.exit_code == 2, res.output
    assert "afile is a file, not a folder" in res.output and "Traceback" not in res.output


@pytest.mark.parametrize("umask", [0o022, 0o077])
def test_outputs_respect_the_umask(tmp_path, umask):
    # mkstemp creates 0600 files; the rename used to keep that mode whatever the umask
    old = os.umask(umask)
    try:
        out = tmp_path / "u.h5"
        assert invoke("run", PAPER, "-q", "-o", out, "--set", "tasks=1").exit_code == 0
        rep = tmp_path / "rep"
        res = invoke("report", out, "--out", rep)
        assert res.exit_code == 0, res.output
    finally:
        os.umask(old)
    expected = 0o666 & ~umask
    for path in [out, rep / "report.html", *rep.glob("*.png")]:
        assert (path.stat().st_mode & 0o777) == expected, path


def test_shell_completion_script_is_printed_for_the_installed_command():
    # typer's completion (--install-completion / --show-completion), keyed on the program name
    exe = Path(sys.executable).with_name("ffopt")
    if not exe.exists():
        pytest.skip("the ffopt entry point is not installed beside this interpreter")
    # typer names the shell it finds among the command's parents: run it from bash ("; exit"
    # keeps bash from replacing itself with the command), not from whatever started pytest
    script = f"'{exe}' --show-completion; exit $?"
    out = subprocess.run(["bash", "-c", script], capture_output=True, text=True)
    assert out.returncode == 0 and "_FFOPT_COMPLETE=complete_bash" in out.stdout


def test_an_input_error_says_every_problem_in_str(tmp_path):
    import ffopt
    from ffopt.errors import InputError

    with pytest.raises(InputError) as caught:
        ffopt.load_config(PAPER, {"tasks": 0, "sample_time": -1.0, "estimator.forgeting": 0.9})
    text = str(caught.value)
    assert len(caught.value.lines) == 3 and text == "\n".join(caught.value.lines)
    assert "sample_time" in text and "tasks" in text and "did you mean forgetting?" in text


def test_seed_is_optional_and_the_resolved_config_names_it(tmp_path):
    import ffopt

    path = write_config(tmp_path, paper_text(**{"seed: 20190701\n": ""}))
    cfg = ffopt.load_config(path)
    assert cfg.seed == 0 and "seed: 0" in ffopt.simulate(cfg, {"tasks": 1}).config_yaml


def test_report_quiet_prints_only_the_page(tmp_path):
    out = tmp_path / "r.h5"
    assert invoke("run", PAPER, "-q", "--set", "tasks=1", "--out", out).exit_code == 0
    res = invoke("report", out, "-q", "--out", tmp_path / "rep")
    assert res.exit_code == 0 and res.output.strip() == str(tmp_path / "rep" / "report.html")


def test_table_headers_carry_their_units(tmp_path):
    # "[m]" and "[kg]" are units, not rich markup: before, rich swallowed them silently
    res = invoke("run", PAPER, "-o", tmp_path / "u.h5", "--set", "tasks=1")
    assert res.exit_code == 0, res.output
    for header in ("theta [kg]", "theta0 [kg]", "RMS error [m]", "max error [m]"):
        assert header in res.output


def test_tables_fit_an_80_column_terminal_and_keep_every_digit(tmp_path):
    """COLUMNS=80 (a narrow terminal): no line is longer, and a number too wide for its column
    is folded onto the next line, not cut off with an ellipsis."""
    import subprocess
    import sys

    from tests.conftest import ROOT

    env = {**os.environ, "COLUMNS": "80"}
    res = subprocess.run([sys.executable, "-m", "ffopt", "run", str(ROOT / "configs/flexible.yaml"),
                          "--set", "tasks=2", "-o", str(tmp_path / "f.h5")], env=env,
                         capture_output=True, text=True, timeout=300)  # fmt: skip
    assert res.returncode == 0, res.stderr
    lines = res.stdout.splitlines()
    assert max(len(line) for line in lines) <= 80, max(lines, key=len)
    assert "…" not in res.stdout
    table = "".join(line.split("│")[2].strip() for line in lines if line.startswith("│"))
    assert "1.5684762e-05" in table  # task 1's snap estimate, folded but whole


def test_a_conditionally_stable_loop_is_said_so_in_run_validate_and_the_report(tmp_path):
    """The wafer stage's loop has a lower gain margin of -18.7 dB at 18.5 Hz (from its every
    phase crossover): run, validate and the report's findings each say it is conditionally
    stable; the paper's loop is not."""
    from tests.conftest import ROOT

    wafer = ROOT / "configs/wafer_stage.yaml"
    text = "conditionally stable: lowering the gain by 18.7 dB (at 18.5 Hz) destabilises it"
    res = runner.invoke(app, ["validate", str(wafer)])
    assert res.exit_code == 0 and f"# note: the loop is {text}" in res.output
    out = tmp_path / "w.h5"
    res = runner.invoke(app, ["run", str(wafer), "--set", "tasks=1", "-o", str(out)])
    assert res.exit_code == 0 and f"note: the loop is {text}" in res.output
    import ffopt

    finding = ffopt.report(out, tmp_path / "rep").findings[0]
    assert f"The loop is {text}." in finding.sentences
    model = ffopt.read(out).model
    assert model.margins["gain_margin_db"] == pytest.approx(10.8, abs=0.05)  # the worst
    # every phase crossover is stored in ascending frequency with its margin in dB, the one
    # below 0 dB at 18.5 Hz among them; the worst is one of the list
    hz, db = np.asarray(model.phase_crossovers_hz), np.asarray(model.gain_margins_db)
    assert np.all(np.diff(hz) > 0) and hz.size == db.size
    below = db < 0
    assert hz[below] == pytest.approx([18.5], abs=0.05) and db[below] == pytest.approx(
        [-18.7], abs=0.05
    )
    assert np.min(np.abs(db)) == pytest.approx(model.margins["gain_margin_db"], rel=1e-12)
    res = runner.invoke(app, ["validate", str(ROOT / "configs/paper.yaml")])
    assert res.exit_code == 0 and "conditionally" not in res.output


def test_label_on_the_command_line_names_runs_sweeps_and_report_inputs(tmp_path):
    from tests.conftest import PAPER

    run = tmp_path / "r.h5"
    assert runner.invoke(app, ["run", str(PAPER), "-q", "--set", "tasks=1", "--label",
                               "stage A", "-o", str(run)]).exit_code == 0  # fmt: skip
    sweep = tmp_path / "s.h5"
    res = runner.invoke(app, ["sweep", "noise", str(PAPER), "--levels", "1e-13",
                              "--realizations", "2", "--set", "tasks=1", "-q", "--label",
                              "LS sweep", "-o", str(sweep)])  # fmt: skip
    assert res.exit_code == 0, res.output
    import ffopt

    assert ffopt.read(run).label == "stage A" and ffopt.read(sweep).label == "LS sweep"
    res = runner.invoke(app, ["report", str(run), str(run), "--label", "first", "--label",
                              "second", "--out", str(tmp_path / "rep")])  # fmt: skip
    assert res.exit_code == 0 and "first (run)" in res.output and "second (run)" in res.output


def test_the_command_ends_at_once_with_its_output_flushed_and_its_exit_status(tmp_path):
    """``ffopt`` ends its process without the interpreter's teardown (0.2-0.3 s): what it
    printed to a pipe arrives whole, the file it wrote is complete, and the exit statuses stay
    0 and 2."""
    cmd = [sys.executable, "-m", "ffopt", "run", str(PAPER), "--set", "tasks=1", "-o", "r.h5"]
    done = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.rstrip().endswith("; wrote r.h5"), done.stdout  # the last line too
    assert "loop: crossover" in done.stdout
    with h5py.File(tmp_path / "r.h5") as f:
        assert f["tasks/theta"].shape == (1, 1)
    again = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True)
    assert again.returncode == 2 and "already exists; pass --force" in again.stderr


#: A child running one command, then saying on stderr (at exit) which rich modules it imported.
#: (Older typer, 0.15 among them, imports rich's console itself: those do not count.)
_RICH_AT_EXIT = """
import atexit, sys
import typer
RICH = ("rich.console", "rich.progress", "rich.table")
BY_TYPER = {m for m in RICH if m in sys.modules}
atexit.register(lambda: print("rich:", sorted(m for m in sys.modules
                                              if m in RICH and m not in BY_TYPER),
                              file=sys.stderr))
sys.argv = ["ffopt", *sys.argv[1:]]
from ffopt.cli import main
main()
"""


@pytest.mark.parametrize("command", ["run", "sweep"])
def test_a_quiet_command_never_imports_richs_console(tmp_path, command):
    """``-q`` prints through no rich console, so it does not import one (25-30 ms of start-up);
    the output path is still printed by ``run -q``."""
    out = tmp_path / "q.h5"
    args = ["run", str(PAPER), "-q", "--set", "tasks=1", "-o", str(out)]
    if command == "sweep":
        args = ["sweep", "noise", str(PAPER), "--levels", "1e-14", "--realizations", "2",
                "--jobs", "1", "-q", "--set", "tasks=1", "-o", str(out)]  # fmt: skip
    done = subprocess.run([sys.executable, "-c", _RICH_AT_EXIT, *args], capture_output=True,
                          text=True, timeout=600)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "rich: []" in done.stderr, done.stderr
    assert done.stdout.strip() == (str(out) if command == "run" else "")
    assert out.exists()


@pytest.mark.parametrize("command", [[], ["run"], ["sweep", "noise"], ["sweep", "param"],
                                     ["report"], ["example"]])  # fmt: skip
def test_help_paragraphs_are_wrapped_by_the_terminal_not_by_the_docstring(command):
    # typer 0.2x keeps a docstring's single line breaks in its "rich" mode: every help
    # paragraph came out cut at the source's line ends ("... keyed by" / "the noise ...")
    res = subprocess.run([sys.executable, "-m", "ffopt", *command, "--help"], text=True,
                         capture_output=True, env={**os.environ, "COLUMNS": "200"})  # fmt: skip
    assert res.returncode == 0, res.stderr
    text = res.stdout.split("╭")[0]  # the description, before the first box
    paragraphs, lines = [], []
    for line in [*text.splitlines(), ""]:
        if line.strip():
            lines.append(line.rstrip())
        elif lines:
            paragraphs, lines = [*paragraphs, lines], []
    for body in paragraphs[1:]:  # after the usage line; a docstring's lines are < 100 long
        assert all(len(line) > 150 for line in body[:-1]), body
    usage = res.stdout.split("╭")[-1]
    if command in (["run"], ["sweep", "noise"]):  # what each option takes, by name
        assert "KEY=VALUE" in usage and "PATH" in usage


def test_the_progress_bar_is_redrawn_at_most_ten_times_a_second_and_at_the_end(tmp_path):
    # each redraw is about 0.5 ms of the sweep's process, which also commits every shard
    from ffopt import cli

    progress, callbacks = cli._sweep_callbacks(tmp_path / "s.h5", quiet=False)
    redraws = []
    progress.refresh = lambda: redraws.append(progress.tasks[0].completed)
    with progress:
        callbacks["on_start"](0, 2000)
        start = time.monotonic()
        for done in range(1, 2001):
            callbacks["on_progress"](done)
        elapsed = time.monotonic() - start
    assert redraws[-1] == 2000  # the last state is drawn
    assert len(redraws) <= 3 + elapsed * cli.REDRAWS_PER_SECOND + 1
    assert progress.tasks[0].completed == 2000


def test_a_noise_sweeps_header_names_the_swept_variances_not_the_configs(tmp_path):
    res = invoke("sweep", "noise", PAPER, "--levels", "1e-14,1e-13", "--realizations", "2",
                 "--set", "tasks=1", "-o", tmp_path / "s.h5")  # fmt: skip
    assert res.exit_code == 0, res.output
    lines = res.output.splitlines()
    end = next(i for i, line in enumerate(lines) if line.startswith("loop:"))
    header = " ".join(" ".join(lines[:end]).split())  # the terminal wraps it
    assert "1 task, " in header and "swept noise variances 1e-14,1e-13" in header
    assert "noise variance 0" not in res.output  # the config's, which the sweep replaces
