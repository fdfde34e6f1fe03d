"""The public Python API: one code path with the CLI, results that round-trip through their
files, labelled arrays equal to the HDF5 datasets, and the example script.

References: the HDF5 files themselves, read here with plain h5py (the layout the README
documents), and the CLI's own output files; no value in this file is hard-coded beyond the
paper's m0 = 2 kg (configs/paper.yaml).
"""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

import ffopt
import ffopt.api
from ffopt._version import NORMALS
from ffopt.api.results import Run, Sweep
from ffopt.cli import app
from ffopt.errors import InputError
from tests.conftest import PAPER, ROOT

runner = CliRunner()
SMALL = {"tasks": 2, "noise.variance": 1e-13}
CONFIGS = ROOT / "configs"


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


# ------------------------------------------------------------------ one code path
def test_every_api_function_is_what_the_cli_calls(tmp_path, monkeypatch):
    calls: dict[str, int] = {}
    for name in ("load_config", "simulate", "sweep_noise", "sweep_param", "read", "report"):
        original = getattr(ffopt.api, name)

        def spy(*args, __name=name, __original=original, **kwargs):
            calls[__name] = calls.get(__name, 0) + 1
            return __original(*args, **kwargs)

        monkeypatch.setattr(ffopt.api, name, spy)
    run = tmp_path / "run.h5"
    assert invoke("run", PAPER, "-q", "-o", run, "--set", "tasks=2").exit_code == 0
    assert calls.get("simulate") == 1 and calls.get("load_config", 0) >= 1
    noise = tmp_path / "noise.h5"
    res = invoke("sweep", "noise", PAPER, "--levels", "1e-14,1e-13", "--realizations", "2",
                 "--jobs", "1", "--set", "tasks=2", "-q", "-o", noise)  # fmt: skip
    assert res.exit_code == 0, res.output
    assert calls.get("sweep_noise") == 1
    param = tmp_path / "param.h5"
    res = invoke("sweep", "param", "estimator.forgetting", PAPER, "--values", "0.99,1",
                 "--realizations", "2", "--jobs", "1", "--set", "tasks=2", "-q",
                 "-o", param)  # fmt: skip
    assert res.exit_code == 0, res.output
    assert calls.get("sweep_param") == 1
    res = invoke("report", run, noise, param, "--out", tmp_path / "rep")
    assert res.exit_code == 0, res.output
    assert calls.get("report") == 1 and calls.get("read", 0) >= 3
    before = calls["load_config"]
    assert invoke("validate", PAPER).exit_code == 0 and calls["load_config"] == before + 1
    unstable = invoke("validate", PAPER, "--set", "feedback.num=[1.9e12, 2.9849e13]")
    assert unstable.exit_code == 1 and "unstable" in unstable.output
    assert "Final estimate after task 2" in res.output  # the findings, printed first
    assert res.output.index("Final estimate") < res.output.index("┏")  # before the tables


def test_the_cli_and_the_api_write_the_same_run(tmp_path):
    cli = tmp_path / "cli.h5"
    assert invoke("run", PAPER, "-q", "-o", cli, "--set", "tasks=2",
                  "--set", "noise.variance=1e-13").exit_code == 0  # fmt: skip
    api = ffopt.simulate(PAPER, SMALL)
    assert ffopt.read(cli) == dataclasses.replace(api, path=cli)


# ------------------------------------------------------------------ load_config
def test_check_loop_refuses_an_unstable_loop():
    from ffopt.errors import RunFailure

    unstable = {"feedback.num": [1.9e12, 2.9849e13]}
    assert ffopt.load_config(PAPER, unstable).name == "paper"  # valid as a config
    with pytest.raises(RunFailure, match="closed loop is unstable"):
        ffopt.load_config(PAPER, unstable, check_loop=True)


def test_load_config_takes_a_path_a_mapping_or_a_config_with_overrides():
    from_path = ffopt.load_config(PAPER, {"estimator.forgetting": 0.99, "tasks": 3})
    from_list = ffopt.load_config(str(PAPER), ["estimator.forgetting=0.99", "tasks=3"])
    from_mapping = ffopt.load_config(from_path.model_dump(mode="json", exclude_none=True))
    from_config = ffopt.load_config(from_path)
    assert from_path == from_list == from_mapping == from_config
    assert from_path.estimator.forgetting == 0.99 and from_path.tasks == 3
    # a notebook's numpy numbers are plain numbers; a string stays a string (not YAML's "yes")
    assert ffopt.load_config(PAPER, {"tasks": np.int64(3)}).tasks == 3
    assert ffopt.load_config(PAPER, {"name": "yes"}).name == "yes"
    with pytest.raises(InputError, match="--set name"):  # as a --set text it is YAML: true
        ffopt.load_config(PAPER, ["name=yes"])
    run = ffopt.simulate(PAPER, {"tasks": 2})
    assert ffopt.load_config(run.config) == ffopt.load_config(PAPER, {"tasks": 2})


def _cyclic() -> dict:
    data: dict = {"name": "x"}
    data["self"] = data  # a mapping containing itself
    return data


@pytest.mark.parametrize(
    ("config", "overrides", "message"),
    [
        ({"name": "x"}, None, "<mapping>: sample_time: Field required: give Ts [s]"),
        (PAPER, {"estimator.forgetting": 1.5}, "--set estimator.forgetting"),
        (ROOT / "nowhere.yaml", None, "nowhere.yaml: file not found"),
        ([1, 2], None, "config: expected a file path, a mapping or a Config"),
        ({"name": object()}, None, "<mapping>: not plain data"),
        (_cyclic(), None, "<mapping>: not plain data"),
        (PAPER, {"tasks": object()}, "override value"),
    ],
)
def test_bad_configs_raise_input_error_naming_the_key(config, overrides, message):
    with pytest.raises(InputError) as info:
        ffopt.load_config(config, overrides)
    assert message in "\n".join(info.value.lines)


# ------------------------------------------------------------------ round trips
RUN_KINDS = {
    "online RLS": ("paper.yaml", SMALL),
    "batch LS": ("paper_batch_noisy.yaml", {"tasks": 2}),
    "no estimation": ("paper.yaml", {"tasks": 2, "estimator": {"mode": "none"}}),
    "online IV": ("paper_online_iv.yaml", {"tasks": 2}),
    "flexible (no theta0)": ("flexible.yaml", {"tasks": 2}),
    "plant change": ("paper_mass_change.yaml", {"tasks": 6}),
    "diverged": (
        "paper.yaml",
        {"tasks": 1, "feedforward.theta_init": [1.0e308], "estimator.mode": "none"},
    ),
}


@pytest.mark.parametrize("kind", list(RUN_KINDS))
def test_read_round_trips_every_run_kind(tmp_path, kind):
    name, overrides = RUN_KINDS[kind]
    path = tmp_path / "run.h5"
    run = ffopt.simulate(CONFIGS / name, overrides, out=path)
    again = ffopt.read(path)
    assert isinstance(again, Run) and again == run and again.path == path
    assert again.loop is None and run.loop is not None  # the loop lives in memory only
    assert again.normals == run.normals == NORMALS  # the noise generator, as stored
    if kind == "diverged":
        assert run.status == "diverged" and run.failed_at is not None
    # save() of a run read back writes the same datasets
    copy = again.save(tmp_path / "copy.h5")
    assert ffopt.read(copy.path) == dataclasses.replace(run, path=copy.path)
    with pytest.raises(InputError, match="already exists"):
        run.save(path)


@pytest.mark.parametrize("kind", ["online RLS", "plant change", "flexible (no theta0)"])
def test_a_runs_resolved_config_reproduces_it_bit_for_bit(kind):
    name, overrides = RUN_KINDS[kind]
    run = ffopt.simulate(CONFIGS / name, overrides)
    assert ffopt.simulate(run.config) == run  # noise keyed by the seed in the config


def test_runs_carry_what_their_kind_records():
    online = ffopt.simulate(CONFIGS / "paper_online_iv.yaml", {"tasks": 2})
    assert online.signals.instrument is not None and online.signals.covariance_diagonal is not None
    batch = ffopt.simulate(CONFIGS / "paper_batch_noisy.yaml", {"tasks": 2})
    assert batch.signals.covariance_diagonal is None and batch.signals.phi is not None
    flexible = ffopt.simulate(CONFIGS / "flexible.yaml", {"tasks": 2})
    assert flexible.model.theta_true is None and flexible.reference_name == "noise-free"
    np.testing.assert_array_equal(flexible.reference, flexible.tasks.theta_noise_free)
    change = ffopt.simulate(CONFIGS / "paper_mass_change.yaml", {"tasks": 6})
    assert change.model.changes is not None and change.tasks.theta_true is not None
    np.testing.assert_array_equal(change.reference, change.tasks.theta_true)


def _small_noise_sweep(tmp_path, **kwargs):
    return ffopt.sweep_noise(PAPER, [1e-14, 1e-13], 3, {"tasks": 2}, jobs=1,
                             out=tmp_path / "noise.h5", **kwargs)  # fmt: skip


def test_read_round_trips_noise_and_param_sweeps(tmp_path):
    noise = _small_noise_sweep(tmp_path)
    assert isinstance(noise, Sweep) and ffopt.read(noise.path) == noise
    assert ffopt.read(noise.path).normals == NORMALS
    assert noise.n_samples == ffopt.simulate(PAPER, {"tasks": 2}).signals.t.size
    numbers = ffopt.sweep_param(PAPER, "estimator.forgetting", [0.99, 1.0], 3, {"tasks": 2},
                                jobs=1, out=tmp_path / "numbers.h5")  # fmt: skip
    assert ffopt.read(numbers.path) == numbers and numbers.values.tolist() == [0.99, 1.0]
    words = ffopt.sweep_param(PAPER, "estimator.update", "always,moving", 3,
                              {"tasks": 2, "noise.variance": 1e-13, "estimator.forgetting": 0.99},
                              jobs=1, out=tmp_path / "words.h5")  # fmt: skip
    assert ffopt.read(words.path) == words and words.values.tolist() == ["always", "moving"]
    stored = [v.decode() for v in _h5(words.path, "sweep/values")]
    assert list(words.to_xarray()["level"].values) == stored == ["always", "moving"]
    assert list(words.to_dataframe().index.get_level_values(0).unique()) == stored
    # without out, the same sweep is computed in a temporary folder: equal but for the path
    unsaved = ffopt.sweep_noise(PAPER, "1e-14,1e-13", 3, {"tasks": 2}, jobs=1)
    assert unsaved.path is None and unsaved == dataclasses.replace(noise, path=None)


def test_the_api_sweep_equals_the_cli_sweep_bit_for_bit(tmp_path):
    api = _small_noise_sweep(tmp_path)
    cli = tmp_path / "cli.h5"
    res = invoke("sweep", "noise", PAPER, "--levels", "1e-14,1e-13", "--realizations", "3",
                 "--jobs", "1", "--set", "tasks=2", "-q", "-o", cli)  # fmt: skip
    assert res.exit_code == 0, res.output
    assert ffopt.read(cli) == dataclasses.replace(api, path=cli)


def test_read_refuses_what_is_not_a_result(tmp_path):
    text = tmp_path / "x.h5"
    text.write_text("not hdf5")
    with pytest.raises(InputError, match="not a readable HDF5 file"):
        ffopt.read(text)
    with pytest.raises(InputError, match="file not found"):
        ffopt.read(tmp_path / "none.h5")


def test_sweep_notes_are_warnings_and_stored(tmp_path):
    # two identical basis functions: the theory's matrix is singular at every level
    with pytest.warns(ffopt.api.SweepNote, match="no prediction"):
        twice = {"tasks": 2, "feedforward.basis": ["acceleration", "acceleration"],
                 "feedforward.theta_init": [0, 0]}  # fmt: skip
        sweep = ffopt.sweep_noise(CONFIGS / "paper_bias_sweep.yaml", [1e-14], 2, twice, jobs=1,
                                  out=tmp_path / "s.h5")  # fmt: skip
    assert any("no prediction" in n for n in sweep.notes)
    assert ffopt.read(sweep.path).notes == sweep.notes


# ------------------------------------------------------------------ labelled arrays
def _h5(path, name):
    with h5py.File(path, "r") as f:
        return f[name][()]


#: Datasets that are coordinates of the labelled form, not variables.
COORDINATES = {"signals/t": "time", "sweep/values": "level", "sweep/noise_variance":
               "noise_variance", "sweep/theory_curve_variance": "curve"}  # fmt: skip


def _stored_datasets(path) -> dict[str, np.ndarray]:
    """Every dataset of a result file by its HDF5 path, read with plain h5py."""
    out = {}
    with h5py.File(path, "r") as f:
        f.visititems(lambda name, obj: out.__setitem__(name, obj[()])
                     if isinstance(obj, h5py.Dataset) else None)  # fmt: skip
    return out


def _assert_every_dataset_labelled(ds, path, main: str) -> int:
    """Each dataset of the file is in ``ds`` under its HDF5 name (its own name in the main
    group, its path elsewhere or where the name is a dimension), equal element by element.
    Returns how many were compared."""
    from ffopt.api.labelled import DIMENSIONS

    stored = _stored_datasets(path)
    for name, value in stored.items():
        if np.ndim(value) == 0 and isinstance(value, bytes | str):  # text: an attribute
            assert name == "sweep/parameter" and ds.attrs["parameter"] == value.decode()
            continue
        group, _, short = name.rpartition("/")
        var = COORDINATES.get(name) or (short if group == main and short not in DIMENSIONS
                                        else name)  # fmt: skip
        assert var in ds.variables, f"{name} is not in to_xarray() (as {var})"
        got = ds[var].values
        if value.dtype.kind in "OS":
            value = np.array([v.decode() if isinstance(v, bytes) else v for v in value])
            got = got.astype(str)
        np.testing.assert_array_equal(got, value, name)
        assert ds[var].attrs.get("long_name") or var in COORDINATES.values(), var
    return len(stored)


@pytest.mark.parametrize("config", ["paper_online_iv.yaml", "paper_mass_change.yaml",
                                    "flexible.yaml", "paper_batch_noisy.yaml"])  # fmt: skip
def test_run_to_xarray_holds_every_hdf5_dataset_under_its_name(tmp_path, config):
    path = tmp_path / "run.h5"
    run = ffopt.simulate(CONFIGS / config, {"tasks": 6}, out=path)
    ds = run.to_xarray()
    compared = _assert_every_dataset_labelled(ds, path, "signals")
    assert compared >= 22  # 12 signals + 5 task datasets + 6 model coefficient arrays, at least
    assert ds["time"].attrs["units"] == "s" and ds["y0"].attrs["units"] == "m"
    assert ds["u"].attrs["units"] == "N"
    units = list(ds["parameter_units"].values)  # one per parameter, beside the variable's
    assert units[0] == "kg"
    names = ds["parameter"].values
    each = ", ".join(f"{n}: {u}" for n, u in zip(names, units, strict=True))
    assert ds["theta"].attrs["units"] == ("kg" if len(units) == 1 else each)
    np.testing.assert_array_equal(ds["sample"].values, np.arange(run.signals.t.size))
    np.testing.assert_array_equal(ds["task"].values, np.arange(1, 7))
    reference = np.asarray(run.reference)  # derived, beside the datasets
    np.testing.assert_array_equal(ds["reference"].values, reference)
    np.testing.assert_array_equal(ds["relative_bias"].values,
                                  _h5(path, "tasks/theta") / reference - 1)  # fmt: skip


def test_plant_changes_are_labelled_by_change(tmp_path):
    path = tmp_path / "change.h5"
    run = ffopt.simulate(CONFIGS / "paper_mass_change.yaml", {"tasks": 6}, out=path)
    ds = run.to_xarray()
    with h5py.File(path, "r") as f:
        starts = f["model/changes/start"][()]
    assert starts.size and ds.sizes["change"] == starts.size
    assert ds["model/changes/theta_true"].dims == ("change", "parameter")
    np.testing.assert_array_equal(ds["reference"].values, _h5(path, "tasks/theta_true"))


def test_run_to_dataframe_is_the_task_table(tmp_path):
    path = tmp_path / "run.h5"
    run = ffopt.simulate(PAPER, SMALL, out=path)
    df = run.to_dataframe()
    assert list(df.index) == [1, 2] and df.index.name == "task"
    np.testing.assert_array_equal(df["theta[acceleration]"], _h5(path, "tasks/theta")[:, 0])
    np.testing.assert_array_equal(df["rms_error"], _h5(path, "tasks/rms_error"))
    theta0 = _h5(path, "model/theta_true")
    np.testing.assert_array_equal(df["theta0[acceleration]"], np.repeat(theta0, 2))
    np.testing.assert_allclose(theta0, [2.0], rtol=1e-12)  # m0 of paper.yaml (Corollary 1)


def test_sweep_to_xarray_holds_every_hdf5_dataset_under_its_name(tmp_path):
    sweep = ffopt.sweep_param(PAPER, "estimator.forgetting", [0.98, 0.99, 1.0], 4, SMALL,
                              jobs=1, out=tmp_path / "s.h5")  # fmt: skip
    path = sweep.path
    ds = sweep.to_xarray()
    assert {"level": 3, "realization": 4, "task": 2, "parameter": 1, "bound": 2}.items() <= \
        ds.sizes.items()  # fmt: skip
    assert _assert_every_dataset_labelled(ds, path, "sweep") >= 25
    assert ds["level"].attrs["long_name"] == "estimator.forgetting"
    np.testing.assert_array_equal(ds["realization"].values, np.arange(4))
    # selecting by label gives the realizations of that value
    np.testing.assert_array_equal(ds["theta"].sel(level=0.99).values,
                                  _h5(path, "sweep/theta")[1])  # fmt: skip


def test_noise_sweep_to_xarray_holds_the_theory_curve(tmp_path):
    sweep = ffopt.sweep_noise(CONFIGS / "paper_bias_sweep.yaml", "1e-14:1e-12:3", 4, SMALL,
                              out=tmp_path / "b.h5")  # fmt: skip
    ds = sweep.to_xarray()
    _assert_every_dataset_labelled(ds, sweep.path, "sweep")
    assert ds["theory_curve"].dims == ("curve", "task", "parameter")
    assert ds.sizes["curve"] == 25 and ds["curve"].values[0] == 1e-14
    # its ends are the first and last level: the curve is the theory compared at the points
    np.testing.assert_array_equal(ds["theory_curve"].values[[0, -1]], sweep.theory[[0, -1]])


def test_sweep_to_dataframe_is_the_level_table(tmp_path):
    sweep = _small_noise_sweep(tmp_path)
    df = sweep.to_dataframe()
    assert df.index.names == ["noise.variance", "task", "parameter"] and len(df) == 2 * 2 * 1
    row = df.loc[(1e-13, 2, "acceleration")]
    assert row["mean"] == sweep.mean[1, 1, 0] and row["count"] == sweep.count[1]
    assert row["mean_lower"] == _h5(sweep.path, "sweep/theta_mean_interval")[1, 1, 0, 0]
    assert row["rms_error_mean"] == _h5(sweep.path, "sweep/rms_error_mean")[1, 1]


# ------------------------------------------------------------------ report and example
def test_report_takes_unsaved_results_and_paths(tmp_path):
    run = ffopt.simulate(PAPER, SMALL)
    saved = ffopt.simulate(PAPER, {"tasks": 2}, out=tmp_path / "saved.h5")
    result = ffopt.report([run, saved.path], tmp_path / "rep")
    assert result.html.exists() and {"parameter", "error", "control"} <= set(result.figures)
    # one config, two noise levels: the report tells the two apart by what differs
    assert [f.subject for f in result.findings] == ["paper (noise 1e-13)", "paper (noise 0)"]
    with pytest.raises(InputError, match="already exists"):
        ffopt.report(run, tmp_path / "rep")


def test_the_example_runs_and_draws_its_figure(tmp_path):
    script = ROOT / "examples" / "paper_study.py"
    source = script.read_text()
    assert "from ffopt." not in source and "import ffopt." not in source  # the public API only
    res = subprocess.run([sys.executable, str(script), "--out", str(tmp_path), "--realizations",
                          "4"], cwd=ROOT, capture_output=True, text=True)  # fmt: skip
    assert res.returncode == 0, res.stderr
    from matplotlib.image import imread

    image = imread(tmp_path / "paper_study.png")
    assert image.shape[0] > 100 and image.shape[1] > 100 and image.std() > 0
    assert (tmp_path / "report" / "report.html").exists()
    assert "relative_bias" in res.stdout  # the pandas tables it prints
    before = (tmp_path / "paper_study.png").read_bytes()
    again = subprocess.run([sys.executable, str(script), "--out", str(tmp_path)], cwd=ROOT,
                           capture_output=True, text=True)  # fmt: skip
    assert again.returncode != 0 and "--force" in again.stderr  # nothing overwritten silently
    assert (tmp_path / "paper_study.png").read_bytes() == before


def test_sweep_files_from_before_the_stored_reference_and_theory_std_still_read(tmp_path):
    sweep = _small_noise_sweep(tmp_path)
    old = tmp_path / "old.h5"
    import shutil

    shutil.copy(sweep.path, old)
    with h5py.File(old, "a") as f:  # what files of the first releases lacked
        del f["sweep/reference"], f["sweep/theory_std"]
    again = ffopt.read(old)
    np.testing.assert_array_equal(again.reference, sweep.reference)  # theta0, broadcast
    assert np.all(np.isnan(again.theory_std))
    np.testing.assert_array_equal(again.mean, sweep.mean)


def test_api_sweeps_do_not_depend_on_jobs_or_shard_size(pooled):
    # keyed noise streams: two worker processes and other shards give the same numbers
    one = ffopt.sweep_noise(PAPER, [1e-14, 1e-13], 6, {"tasks": 2}, jobs=1, shard_size=2)
    two = ffopt.sweep_noise(PAPER, [1e-14, 1e-13], 6, {"tasks": 2}, jobs=2)
    assert one == two


@given(
    mode=st.sampled_from(["online", "batch", "none"]),
    method=st.sampled_from(["ls", "iv"]),
    tasks=st.integers(1, 3),
    variance=st.sampled_from([0.0, 1e-15, 1e-13]),
    theta_init=st.floats(0.0, 3.0),
)
@settings(
    max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
def test_any_run_round_trips_and_labels_its_arrays(tmp_path, mode, method, tasks, variance,
                                                   theta_init):  # fmt: skip
    estimator = {"mode": mode} if mode == "none" else {"mode": mode, "method": method}
    overrides = {"tasks": tasks, "noise.variance": variance, "estimator": estimator,
                 "feedforward.theta_init": [theta_init]}  # fmt: skip
    path = tmp_path / f"{mode}-{method}-{tasks}.h5"
    run = ffopt.simulate(PAPER, overrides, out=path, force=True)
    assert ffopt.read(path) == run
    ds = run.to_xarray()
    np.testing.assert_array_equal(ds["theta"].values, _h5(path, "signals/theta"))
    np.testing.assert_array_equal(ds["tasks/theta"].values, _h5(path, "tasks/theta"))
    frame = run.to_dataframe()
    assert list(frame.index) == list(range(1, tasks + 1))
    np.testing.assert_array_equal(frame["rms_error"].values, _h5(path, "tasks/rms_error"))


def test_the_readmes_api_example_runs(tmp_path, monkeypatch):
    # the code block of the README's "Python API" section, with 3 realizations instead of 200
    text = (ROOT / "README.md").read_text()
    block = text.split("## Python API (scripts and notebooks)")[1].split("```python")[1]
    block = block.split("```")[0].replace("realizations=200", "realizations=3")
    (tmp_path / "configs").symlink_to(CONFIGS)
    (tmp_path / "runs").mkdir()
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    exec(compile(block, "README.md", "exec"), namespace)
    assert namespace["run"].path.exists() and isinstance(namespace["sweep"], Sweep)
    assert (tmp_path / "runs" / "my-report" / "report.html").exists()


def test_an_interrupted_api_sweep_resumes_from_its_shards(tmp_path):
    # Ctrl-C in a notebook: the shards committed so far are kept and the same call resumes
    out = tmp_path / "s.h5"
    args = (PAPER, [1e-14, 1e-13], 8, {"tasks": 2})

    def interrupt(done):
        if done == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        ffopt.sweep_noise(*args, out=out, jobs=1, shard_size=2, on_progress=interrupt)
    assert not out.exists() and len(list(Path(f"{out}.parts").glob("*.npz"))) == 2
    seen = []

    def start(done, total):
        seen.append((done, total))

    resumed = ffopt.sweep_noise(*args, out=out, jobs=1, shard_size=2, on_start=start)
    assert seen == [(2, 8)]
    whole = ffopt.sweep_noise(*args, out=tmp_path / "whole.h5", jobs=1, shard_size=2)
    assert resumed == dataclasses.replace(whole, path=out)


def test_parameter_units_follow_from_u_in_newton_and_y_in_metre():
    # u [N] = theta * d^n y / dt^n with y in m: theta in N s^n / m = kg s^(n-2)
    run = ffopt.simulate(PAPER, {"tasks": 1, "feedforward.theta_init": [0, 0, 0, 0],
                                 "feedforward.basis": ["velocity", "acceleration", "jerk",
                                                       "snap"]})  # fmt: skip
    ds = run.to_xarray()
    assert (
        ds["theta"].attrs["units"] == "velocity: N s/m, acceleration: kg, jerk: kg s, snap: kg s^2"
    )
    assert list(ds["parameter_units"].values) == ["N s/m", "kg", "kg s", "kg s^2"]
    one = ffopt.simulate(PAPER, {"tasks": 1}).to_xarray()  # one unit: the variable's own
    assert one["theta"].attrs["units"] == "kg" and one["tasks/theta"].attrs["units"] == "kg"


def test_overrides_on_a_loaded_config_apply_to_what_its_user_wrote():
    """Switching the mode of a loaded online config to batch does not trip over the online
    defaults the user never wrote (forgetting, initial_covariance, ...)."""
    cfg = ffopt.load_config(PAPER)
    batch = ffopt.load_config(cfg, {"estimator.mode": "batch"})
    assert batch.estimator.mode == "batch" and batch.estimator.method == "ls"
    assert ffopt.load_config(cfg) == cfg  # nothing lost either
    sweep = ffopt.sweep_noise(cfg, [1e-13], 2, {"estimator.mode": "batch", "tasks": 2})
    assert sweep.procedure == "batch" and sweep.theta.shape[:2] == (1, 2)


def test_notebook_views_and_margins_with_units(tmp_path):
    cfg = ffopt.load_config(PAPER, {"tasks": 2})
    text = repr(cfg)
    assert text.startswith("Config(name='paper'") and "online ls" in text and len(text) < 120
    assert "<pre>" in cfg._repr_html_() and "sample_time: 0.001" in cfg._repr_html_()
    run = ffopt.simulate(cfg, out=tmp_path / "r.h5")
    html = run._repr_html_()
    assert html.count("<tr>") == 1 + 2 and "RMS error [m]" in html  # header + two tasks
    margins = run.model.margins
    assert margins["gain_margin_db"] == pytest.approx(20 * np.log10(margins["gain_margin"]))
    assert margins["gain_margin_db"] == pytest.approx(34.8, abs=0.05)  # the CLI's "34.8 dB"
    sweep = ffopt.sweep_noise(ffopt.load_config(PAPER, {"tasks": 2, "estimator.mode": "batch"}),
                              [1e-13], 4)  # fmt: skip
    assert "<table>" in sweep._repr_html_() and "1e-13" in sweep._repr_html_()


def test_convergence_time_says_why_it_is_nan(tmp_path):
    run = ffopt.simulate(ffopt.load_config(PAPER, {"tasks": 2}))
    with pytest.warns(UserWarning, match=r"acceleration: at the end it is .* from the reference 2"):
        assert np.isnan(run.convergence_time(1e-12)[0])
    assert run.convergence_time(1e-3)[0] < 0.1  # converged: no warning needed


def test_labels_are_stored_and_reports_tell_equal_names_apart(tmp_path):
    """``label=`` names a result in the file and in reports; results of one config (one name)
    are told apart by what differs: the noise variance here, the file name for two runs that
    differ in nothing else, a number for the same file twice; ``labels=`` overrides."""
    clean = ffopt.simulate(PAPER, {"tasks": 2}, out=tmp_path / "a.h5")
    noisy = ffopt.simulate(PAPER, {"tasks": 2, "noise.variance": 1e-13}, out=tmp_path / "b.h5")
    mine = ffopt.simulate(PAPER, {"tasks": 2}, out=tmp_path / "c.h5", label="stage A")
    assert clean.label == "paper" and mine.label == "stage A"
    assert ffopt.read(tmp_path / "c.h5").label == "stage A"
    subjects = [f.subject for f in ffopt.report([clean, noisy], tmp_path / "r1").findings]
    assert subjects == ["paper (noise 0)", "paper (noise 1e-13)"]
    subjects = [f.subject for f in ffopt.report([tmp_path / "a.h5", tmp_path / "c.h5",
                                                  ffopt.simulate(PAPER, {"tasks": 2},
                                                                 out=tmp_path / "d.h5")],
                                                 tmp_path / "r2").findings]  # fmt: skip
    assert subjects == ["paper (a.h5)", "stage A", "paper (d.h5)"]
    subjects = [f.subject for f in ffopt.report([clean, clean], tmp_path / "r3").findings]
    assert subjects == ["paper #1", "paper #2"]
    result = ffopt.report([clean, noisy], tmp_path / "r4", labels=["LS clean", "LS noisy"])
    assert [f.subject for f in result.findings] == ["LS clean", "LS noisy"]
    with pytest.raises(ffopt.errors.InputError, match="labels: 1 labels for 2 results"):
        ffopt.report([clean, noisy], tmp_path / "r5", labels=["one"])
    with pytest.raises(ffopt.errors.InputError, match="label: expected one line of text"):
        ffopt.simulate(PAPER, {"tasks": 1}, label="")
    sweep = ffopt.sweep_noise(PAPER, [1e-13], 2, {"tasks": 1}, label="LS sweep",
                              out=tmp_path / "s.h5")  # fmt: skip
    assert sweep.label == "LS sweep" and ffopt.read(tmp_path / "s.h5").label == "LS sweep"
