"""``ffopt sweep param KEY CONFIG --values ...``: sweeps over any config key.

References: ``ffopt sweep noise`` at the config's noise variance (each value's entry must
equal it bit for bit: common random numbers), the same sweep on one and two processes, and an
interrupted-then-resumed sweep against an uninterrupted one.
"""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from ffopt.api import report as build_report
from ffopt.cli import app
from ffopt.sweep import parse_values
from tests.conftest import PAPER, ROOT, kill_mid_sweep_then_resume

runner = CliRunner()
SMALL = ["--set", "tasks=2", "--set", "noise.variance=1e-13"]


def _sweep(tmp_path, name, *args):
    out = tmp_path / f"{name}.h5"
    res = runner.invoke(app, ["sweep", *args, "-o", str(out), "-q"])
    assert res.exit_code == 0, res.output
    return h5py.File(out)


def test_each_value_equals_sweep_noise_at_the_configs_variance_bit_for_bit(tmp_path):
    online = ["--set", "estimator={mode: online, forgetting: 0.999}"]
    param = _sweep(tmp_path, "param", "param", "estimator.forgetting", str(PAPER), "--values",
                   "0.99,0.999,1.0", "--realizations", "6", *SMALL, *online,
                   "--jobs", "1")  # fmt: skip
    for i, lam in enumerate([0.99, 0.999, 1.0]):
        noise = _sweep(tmp_path, f"noise{i}", "noise", str(PAPER), "--levels", "1e-13",
                       "--realizations", "6", *SMALL, *online,
                       "--set", f"estimator.forgetting={lam}", "--jobs", "1")  # fmt: skip
        for name in ("theta", "rms_error", "failed_at"):
            np.testing.assert_array_equal(param[f"sweep/{name}"][i], noise[f"sweep/{name}"][0])
    assert param["sweep/parameter"][()].decode() == "estimator.forgetting"
    np.testing.assert_array_equal(param["sweep/values"][()], [0.99, 0.999, 1.0])
    np.testing.assert_array_equal(param["sweep/noise_variance"][()], [1e-13] * 3)


def test_sweeping_the_noise_variance_is_sweep_noise_bit_for_bit(tmp_path):
    param = _sweep(tmp_path, "p", "param", "noise.variance", str(PAPER), "--values",
                   "1e-14:1e-12:3", "--log", "--realizations", "5", *SMALL,
                   "--set", "estimator={mode: batch}")  # fmt: skip
    noise = _sweep(tmp_path, "n", "noise", str(PAPER), "--levels", "1e-14:1e-12:3",
                   "--realizations", "5", *SMALL, "--set", "estimator={mode: batch}")  # fmt: skip
    for name in ("theta", "rms_error", "theory", "theory_std", "theta_mean"):
        np.testing.assert_array_equal(param[f"sweep/{name}"][()], noise[f"sweep/{name}"][()])
    np.testing.assert_allclose(param["sweep/values"][()], [1e-14, 1e-13, 1e-12], rtol=1e-15)


def test_param_sweeps_do_not_depend_on_jobs_or_shard_size(tmp_path, pooled):
    args = ["param", "plant.mass", str(PAPER), "--values", "1.5:2.5:3", "--realizations", "70",
            *SMALL, "--set", "estimator={mode: batch}"]  # fmt: skip
    one = _sweep(tmp_path, "one", *args, "--jobs", "1")
    two = _sweep(tmp_path, "two", *args, "--jobs", "2", "--shard-size", "64")
    for name in ("theta", "rms_error", "theta_mean", "theory"):
        np.testing.assert_array_equal(one[f"sweep/{name}"][()], two[f"sweep/{name}"][()])
    # theta0 moves with the swept mass (eq. 40 with C_r = B of each plant: theta0 = m)
    np.testing.assert_allclose(one["sweep/theta_true"][:, 0], [1.5, 2.0, 2.5], rtol=1e-12)
    np.testing.assert_allclose(one["sweep/reference"][:, -1, 0], [1.5, 2.0, 2.5], rtol=1e-12)
    # and the batch theory applies at every value: Monte Carlo within its 99.7 % interval
    mean, theory = one["sweep/theta_mean"][:, -1, 0], one["sweep/theory"][:, -1, 0]
    se = one["sweep/theta_standard_error"][:, -1, 0]
    assert np.all(np.abs(mean - theory) <= 3.0 * se + 1e-3 * np.abs(theory))


def test_words_are_swept_too_and_the_report_draws_every_statistic_against_the_value(tmp_path):
    f = _sweep(tmp_path, "u", "param", "estimator.update", str(PAPER), "--values",
               "always,moving", "--realizations", "4", *SMALL,
               "--set", "estimator.forgetting=0.99")  # fmt: skip
    assert [v.decode() for v in f["sweep/values"][()]] == ["always", "moving"]
    mean = f["sweep/theta_mean"][:, -1, 0]
    assert mean[0] < 0.5 * mean[1]  # updating in dwells collapses the estimate (-95 %)
    result = build_report([Path(f.filename)], tmp_path / "r", fmt="png")
    names = set(result.figures)
    prefix = "sweep_estimator_update"
    assert {f"{prefix}_{k}" for k in ("mean", "bias", "spread", "std", "rms")} <= names
    ax = result.figures[f"{prefix}_mean"].axes[0]
    assert [t.get_text() for t in ax.get_xticklabels()] == ["always", "moving"]
    np.testing.assert_array_equal(ax.containers[0].lines[0].get_ydata(), mean)
    assert ax.get_xlabel() == "estimator.update"
    table = next(t for t in result.tables if t.columns[0] == "estimator.update")
    assert [row[0] for row in table.rows] == ["always", "moving"]


def test_a_lambda_sweep_on_the_mass_change_shows_tracking_against_spread(tmp_path):
    f = _sweep(tmp_path, "lam", "param", "estimator.forgetting",
               str(ROOT / "configs" / "paper_mass_change.yaml"), "--values", "0.95,0.995",
               "--realizations", "8", "--set", "tasks=6")  # fmt: skip
    np.testing.assert_allclose(f["sweep/reference"][0, :, 0], [2, 2, 2, 2, 2.5, 2.5])
    bias_after = np.abs(f["sweep/bias"][:, 4, 0])  # the task of the change
    sd = f["sweep/theta_std"][:, -1, 0]
    assert bias_after[0] < bias_after[1]  # short memory tracks the change faster ...
    assert sd[0] > sd[1]  # ... and pays with a larger noise-induced spread
    assert np.all(np.isnan(f["sweep/theory"][()]))  # online: no theory


@pytest.mark.parametrize(
    "args, message",
    [
        (["estimator.forgeting", "--values", "0.9,1"], "estimator.forgeting = 0.9 (--values): "),
        (
            ["estimator.forgetting", "--values", "0.9,1.5"],
            "estimator.forgetting = 1.5 (--values): Input should be less than or equal to 1",
        ),
        (["estimator.forgetting", "--values", "0.9:x:3"], "--values: 'x' is not a number"),
        (["estimator.forgetting", "--values", "0.9,0.9"], "--values: values must be distinct"),
        (["estimator.forgetting", "--values", "1,1.0"], "are the same setting"),
        (["estimator.forgetting", "--values", "-1:1:3", "--log"], "--log needs lo > 0"),
        (["tasks", "--values", "2,3"], "tasks: its values give runs with different numbers"),
        (["plant..mass", "--values", "2"], "is not a dotted config key"),
        (["plant.mass", "--values", "1:2:100000"], "--values: count must be between 1 and 1000"),
    ],
)
def test_bad_keys_and_values_exit_2_naming_the_key(tmp_path, args, message):
    key, *rest = args
    res = runner.invoke(app, ["sweep", "param", key, str(PAPER), *rest, "--realizations", "2",
                              "-o", str(tmp_path / "x.h5"), "-q"])  # fmt: skip
    assert res.exit_code == 2, res.output
    assert message in res.output
    assert not (tmp_path / "x.h5").exists()


def test_values_beyond_the_memory_limit_are_refused_before_any_loop_is_prepared(tmp_path):
    res = runner.invoke(app, ["sweep", "param", "plant.mass", str(PAPER), "--values", "1:2:1000",
                              "--realizations", "2", "-o", str(tmp_path / "x.h5"), "-q"],
                        env={"FFOPT_MEMORY_LIMIT": "100000000"})  # fmt: skip
    assert res.exit_code == 2 and "1000 values of 7840 samples" in res.output, res.output


def test_parse_values():
    assert parse_values("0.9,0.99, 1") == ["0.9", "0.99", "1"]
    assert parse_values("0:100:3") == ["0", "50", "100"]
    assert parse_values("1:2:3") == ["1.0", "1.5", "2.0"]
    assert parse_values("1e-3:1e-1:3", log=True) == [repr(1e-3), repr(0.01), repr(0.1)]
    assert parse_values("always,moving") == ["always", "moving"]


def test_config_and_key_in_either_order(tmp_path):
    out = tmp_path / "o.h5"
    res = runner.invoke(app, ["sweep", "param", str(PAPER), "plant.mass", "--values", "2,3",
                              "--realizations", "2", *SMALL, "-o", str(out), "-q"])  # fmt: skip
    assert res.exit_code == 0, res.output
    with h5py.File(out) as f:
        assert f["sweep/parameter"][()].decode() == "plant.mass"


def test_param_sweep_resumes_after_sigkill_bit_identically(tmp_path):
    args = ["sweep", "param", "plant.mass", str(PAPER), "--values", "1.8,2.0,2.2",
            "--realizations", "256", "--set", "tasks=30", "--set", "noise.variance=1e-13",
            "--set", "estimator={mode: batch}", "--shard-size", "16", "--jobs", "2",
            "-q"]  # fmt: skip
    killed, whole = kill_mid_sweep_then_resume(args, tmp_path, total=48)
    with h5py.File(killed) as a, h5py.File(whole) as b:
        for name in ("theta", "rms_error", "failed_at", "theta_mean", "theory", "values"):
            np.testing.assert_array_equal(a[f"sweep/{name}"][()], b[f"sweep/{name}"][()])


@pytest.mark.parametrize(("spec", "items"), [
    ("[{mode: online}, {mode: batch, method: iv}]",
     ["{mode: online}", "{mode: batch, method: iv}"]),
    ("{mode: online},{mode: batch, method: iv},{mode: batch}",
     ["{mode: online}", "{mode: batch, method: iv}", "{mode: batch}"]),
    ("[0, 1, -2],[0, 2, -1]", ["[0, 1, -2]", "[0, 2, -1]"]),
    ("[[0, 1, -2], [0, 2, -1]]", ["[0, 1, -2]", "[0, 2, -1]"]),
    ("[0.99, 0.995]", ["0.99", "0.995"]),
    ("always,moving", ["always", "moving"]),
])  # fmt: skip
def test_values_are_a_yaml_flow_sequence_or_top_level_comma_items(spec, items):
    from ffopt.sweep.levels import parse_values

    assert parse_values(spec) == items


@pytest.mark.parametrize("spec", ["[{mode: online}", "{mode: online}}", "[1, 2]]"])
def test_unbalanced_values_name_what_is_wrong(spec):
    from ffopt.errors import InputError
    from ffopt.sweep.levels import parse_values

    with pytest.raises(InputError, match=r"--values: .*(not closed|without its opening)"):
        parse_values(spec)


def test_a_sweep_over_estimators_labels_them_by_what_they_are(tmp_path):
    """Online LS, batch LS and batch IV in one sweep: the values read "online LS", "batch LS",
    "batch IV (reference)" in the file, the table and the findings, not as dict reprs; other
    mapping values keep the text as written."""
    import ffopt

    sweep = ffopt.sweep_param(PAPER, "estimator", "[{mode: online}, {mode: batch}, "
                              "{mode: batch, method: iv}]", 2, {"tasks": 2},
                              out=tmp_path / "e.h5")  # fmt: skip
    assert sweep.labels == ["online LS", "batch LS", "batch IV (reference)"]
    assert list(ffopt.read(tmp_path / "e.h5").labels) == sweep.labels
    result = ffopt.report(sweep, tmp_path / "rep")
    text = " ".join(" ".join(f.sentences) for f in result.findings)
    assert "estimator = batch IV (reference)" in text and "{'" not in text
    other = ffopt.sweep_param(PAPER, "estimator", "[{mode: online}, {mode: online, "
                              "forgetting: 0.999}]", 2, {"tasks": 2})  # fmt: skip
    assert other.labels == ["{mode: online}", "{mode: online, forgetting: 0.999}"]
