"""ffopt report: figures carry the plotted data; HTML; bad inputs exit 2."""

from __future__ import annotations

import h5py
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from matplotlib.collections import PathCollection, PolyCollection
from typer.testing import CliRunner

from ffopt.api import report as build_report
from ffopt.cli import app
from ffopt.reporting.figures import ENVELOPE_BUCKETS, MAX_POINTS, envelope
from tests.conftest import PAPER

runner = CliRunner()


def _run(out, *overrides):
    args = ["run", str(PAPER), "-q", "-o", str(out), "--set", "tasks=2"]
    for o in overrides:
        args += ["--set", o]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    return out


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("results")
    clean = _run(d / "clean.h5", "name=online-noise-free")
    noisy = _run(d / "noisy.h5", "name=online-noisy", "noise.variance=1e-13")
    batch = _run(d / "batch.h5", "name=batch-noisy", "noise.variance=1e-13", "estimator.mode=batch")
    sweep = d / "sweep.h5"
    res = runner.invoke(app, ["sweep", "noise", str(PAPER), "--levels", "1e-14,1e-13",
                              "--realizations", "6", "--set", "tasks=2", "--set",
                              "estimator.mode=batch", "-q", "-o", str(sweep)])  # fmt: skip
    assert res.exit_code == 0, res.output
    return {"clean": clean, "noisy": noisy, "batch": batch, "sweep": sweep}


def test_single_run_figures_carry_the_data(files, tmp_path):
    result = build_report([files["clean"]], tmp_path / "r")
    assert set(result.figures) == {"parameter", "error", "control"}
    with h5py.File(files["clean"]) as f:
        t, theta = f["signals/t"][()], f["signals/theta"][:, 0]
        error, u = f["signals/error"][()], f["signals/u"][()]
    ax = result.figures["parameter"].axes[0]
    line = ax.lines[0]
    np.testing.assert_array_equal(line.get_xdata(), t)
    np.testing.assert_array_equal(line.get_ydata(), theta)
    assert line.get_label() == "online-noise-free"
    assert ax.get_xlabel() == "time [s]" and "[kg]" in ax.get_ylabel()
    truth = next(ln for ln in ax.lines if ln.get_label() == "θ0 (true)")
    assert truth.get_linestyle() == "--"
    np.testing.assert_allclose(truth.get_ydata(), 2.0, rtol=1e-14)  # theta0 = m0 (eq. 37)
    zoom = result.figures["parameter"].axes[1]  # the zoom on convergence (Fig. 4's inset)
    assert zoom.get_title().startswith("convergence") and not ax.child_axes
    assert ax.get_position().x1 <= zoom.get_position().x0  # beside the traces, not over them
    lo, hi = zoom.get_xlim()
    assert hi - lo <= 0.16 and lo < t[np.argmax(theta != 0)] < hi  # from the first change
    err_ax = result.figures["error"].axes[0]
    np.testing.assert_array_equal(err_ax.lines[1].get_ydata(), error)
    assert err_ax.lines[0].get_label().startswith("reference ×")
    assert err_ax.get_ylabel() == "positioning error [m]"
    control = result.figures["control"].axes
    np.testing.assert_array_equal(control[0].lines[0].get_ydata(), u)
    assert [a.get_ylabel() for a in control] == ["u [N]", "u_ff [N]", "u_fb [N]"]
    page = result.html.read_text()
    assert "data:image/png;base64" in page and "online-noise-free" in page and "<table>" in page
    assert all(p.exists() for p in result.files)


def test_several_runs_overlay_with_a_legend(files, tmp_path):
    result = build_report([files["clean"], files["noisy"], files["batch"]], tmp_path / "r")
    figure = result.figures["parameter"]
    ax = figure.axes[0]
    assert ax.get_legend() is None and len(figure.legends) == 1  # below the figure, not on data
    labels = [t.get_text() for t in figure.legends[0].get_texts()]
    for name in ("online-noise-free", "online-noisy", "batch-noisy"):
        assert name in labels
    # the noisy online run carries its 99.7 % band from the RLS covariance
    bands = [c for c in ax.collections if isinstance(c, PolyCollection)]
    assert len(bands) == 1 and "online-noisy" in bands[0].get_label()
    # batch: the per-task steps (constant within a task)
    with h5py.File(files["batch"]) as f:
        task = f["signals/task"][()]
    batch_line = next(ln for ln in ax.lines if ln.get_label() == "batch-noisy")
    y = np.asarray(batch_line.get_ydata())
    assert np.all(y[task == 0] == 0.0) and np.ptp(y[task == 1]) == 0.0
    assert len(result.figures["error"].axes[0].lines) == 4  # reference + 3 runs
    assert len(result.tables) == 3


def test_sweep_figures_carry_the_data(files, tmp_path):
    result = build_report([files["sweep"]], tmp_path / "s", fmt="svg")
    assert set(result.figures) == {"sweep_mean", "sweep_bias", "sweep_spread", "sweep_rms"}
    with h5py.File(files["sweep"]) as f:
        levels = f["sweep/noise_variance"][()]
        mean = f["sweep/theta_mean"][:, -1, 0]
        theory = f["sweep/theory"][:, -1, 0]
        theta = f["sweep/theta"][()]
        rms = f["sweep/rms_error_mean"][:, -1]
    ax = result.figures["sweep_mean"].axes[0]
    assert ax.get_xscale() == "log" and "noise variance" in ax.get_xlabel()
    data_line = ax.containers[0].lines[0]
    np.testing.assert_array_equal(data_line.get_xdata(), levels)
    np.testing.assert_array_equal(data_line.get_ydata(), mean)
    at_levels = next(ln for ln in ax.lines if "theory at the levels" in ln.get_label())
    np.testing.assert_array_equal(at_levels.get_xdata(), levels)
    np.testing.assert_array_equal(at_levels.get_ydata(), theory)
    # the dense curve is the one the sweep stored, and runs through the stored predictions
    curve = next(ln for ln in ax.lines if ln.get_label().endswith("theory (first order)"))
    x, y = np.asarray(curve.get_xdata()), np.asarray(curve.get_ydata())
    with h5py.File(files["sweep"]) as f:
        np.testing.assert_array_equal(x, f["sweep/theory_curve_variance"][()])
        np.testing.assert_array_equal(y, f["sweep/theory_curve"][:, -1, 0])
    assert x[0] == levels.min() and x[-1] == levels.max() and x.size > 10
    np.testing.assert_allclose(y[[0, -1]], theory[np.argsort(levels)][[0, -1]], rtol=1e-12)
    bias_ax = result.figures["sweep_bias"].axes[0]
    np.testing.assert_allclose(bias_ax.lines[0].get_ydata(), mean / 2.0 - 1)
    spread = next(c for c in result.figures["sweep_spread"].axes[0].collections
              if isinstance(c, PathCollection))  # fmt: skip
    assert spread.get_offsets().shape == (theta.shape[0] * theta.shape[1], 2)
    rms_ax = result.figures["sweep_rms"].axes[0]
    assert rms_ax.get_yscale() == "log"
    np.testing.assert_array_equal(rms_ax.lines[0].get_ydata(), rms)
    page = result.html.read_text()
    assert "<svg" in page and "theory" in page


def test_reporting_reads_results_only(files, tmp_path):
    """Reading and reporting runs and sweeps loads nothing of the simulation, the theory, the
    sweep runner, the config models or the compiled kernel (in a fresh process): the report
    draws what the files hold."""
    import subprocess
    import sys

    script = (
        "import sys, ffopt\n"
        f"paths = {[str(files[k]) for k in ('clean', 'batch', 'sweep')]!r}\n"
        f"ffopt.report([ffopt.read(p) for p in paths], {str(tmp_path / 'r')!r})\n"
        "core = ('ffopt.theory', 'ffopt.simulation', 'ffopt.sweep', 'ffopt.config.models',"
        " 'ffopt.kernel', 'ffopt.estimators', 'numba', 'scipy')\n"
        "print(sorted(m for m in core if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", script], check=True, capture_output=True,
                         text=True, cwd=tmp_path)  # fmt: skip
    assert out.stdout.strip() == "[]", out.stdout
    assert (tmp_path / "r" / "report.html").exists()


def test_cli_report_prints_tables_and_writes_pdf(files, tmp_path):
    out = tmp_path / "p"
    res = runner.invoke(app, ["report", str(files["batch"]), str(files["sweep"]), "-o", str(out),
                              "--format", "pdf"])  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "batch-noisy" in res.output and "noise variance" in res.output
    assert (out / "parameter.pdf").exists() and (out / "sweep_mean.pdf").exists()
    assert "parameter.pdf" in (out / "report.html").read_text()
    again = runner.invoke(app, ["report", str(files["batch"]), "-o", str(out)])
    assert again.exit_code == 2 and "already exists" in again.output


def test_bad_report_inputs_exit_2(files, tmp_path):
    missing = runner.invoke(app, ["report", str(tmp_path / "none.h5"), "-o", str(tmp_path)])
    assert missing.exit_code == 2 and "file not found" in missing.output
    text = tmp_path / "x.h5"
    text.write_text("not hdf5")
    res = runner.invoke(app, ["report", str(text), "-o", str(tmp_path / "a")])
    assert res.exit_code == 2 and "not a readable HDF5 file" in res.output
    foreign = tmp_path / "f.h5"
    with h5py.File(foreign, "w") as f:
        f["x"] = 1
    res = runner.invoke(app, ["report", str(foreign), "-o", str(tmp_path / "b")])
    assert res.exit_code == 2 and "not an ffopt result file" in res.output
    other = tmp_path / "o.h5"
    with h5py.File(other, "w") as f:
        f.attrs["kind"] = "spectrum"
    res = runner.invoke(app, ["report", str(other), "-o", str(tmp_path / "c")])
    assert res.exit_code == 2 and "unsupported result kind" in res.output
    res = runner.invoke(app, ["report", str(files["clean"]), "--format", "gif", "-o",
                              str(tmp_path / "d")])  # fmt: skip
    assert res.exit_code == 2 and "--format" in res.output
    assert "Traceback" not in res.output


def test_report_of_a_diverged_run(tmp_path):
    out = tmp_path / "d.h5"
    res = runner.invoke(app, ["run", str(PAPER), "-q", "-o", str(out), "--set", "tasks=1",
                              "--set", "feedforward.theta_init=[1.0e308]", "--set",
                              "estimator.mode=none"])  # fmt: skip
    assert res.exit_code == 1
    result = build_report([out], tmp_path / "r")
    assert np.isnan(result.figures["control"].axes[0].lines[0].get_ydata()).any()


def test_config_summary_of_a_run_with_moves(tmp_path):
    # per-task moves: the reference has no distance of its own; the summary lists the moves
    from ffopt.api import read
    from ffopt.reporting.data import from_result
    from ffopt.reporting.summaries import config_summary

    out = _run(tmp_path / "moves.h5",
               "reference={kind: point_to_point, dwell: 0.1, limits: {velocity: 0.5, "
               "acceleration: 10, jerk: 500, snap: 5.0e4}, moves: [{distance: 0.1}, "
               "{distance: 0.02, dwell: 0.3}]}")  # fmt: skip
    summary = dict(config_summary(from_result(read(out))))
    assert summary["reference"].startswith("moves 0.1 m, v 0.5")
    assert "0.02 m" in summary["reference"] and "dwell 0.3 s" in summary["reference"]


def test_least_squares_and_iv_sweeps_of_one_experiment_are_compared(files, tmp_path):
    iv = tmp_path / "iv.h5"
    res = runner.invoke(app, ["sweep", "noise", str(PAPER), "--levels", "1e-14,1e-13",
                              "--realizations", "6", "--set", "tasks=2", "--set",
                              "estimator={mode: batch, method: iv}", "--set", "name=iv", "-q",
                              "-o", str(iv)])  # fmt: skip
    assert res.exit_code == 0, res.output
    result = build_report([files["sweep"], iv], tmp_path / "r")
    fig = result.figures["methods_1"]
    bias_ax, sd_ax, efficiency_ax, rms_ax = fig.axes  # sd / Cramer-Rao bound third
    labels = [ln.get_label() for ln in bias_ax.lines]
    assert labels == ["LS", "IV (reference)"]
    with h5py.File(iv) as f:
        mean, truth = f["sweep/theta_mean"][:, -1, 0], f["sweep/theta_true"][0]
        theory_sd = f["sweep/theory_std"][:, -1, 0]
        rms = f["sweep/rms_error_mean"][:, -1]
        efficiency = f["sweep/efficiency"][:, -1, 0]
    np.testing.assert_allclose(bias_ax.lines[1].get_ydata(), np.abs(mean / truth - 1))
    np.testing.assert_allclose(efficiency_ax.lines[1].get_ydata(), efficiency)
    iv_theory = next(ln for ln in sd_ax.lines if ln.get_label() == "IV (reference): theory")
    np.testing.assert_allclose(iv_theory.get_ydata(), theory_sd)
    np.testing.assert_allclose(rms_ax.lines[1].get_ydata(), rms)
    table = next(t for t in result.tables if t.title.startswith("LS vs IV (reference)"))
    assert [row[1] for row in table.rows] == ["IV (reference)", "LS"] * 2
    # the report says which method each input used
    assert "batch IV (reference)" in result.html.read_text()


@settings(max_examples=25, deadline=None)
@given(
    n=st.integers(MAX_POINTS + 1, 3 * MAX_POINTS),
    seed=st.integers(0, 2**32 - 1),
    gap=st.booleans(),
)
def test_long_signals_are_drawn_as_an_envelope_of_their_own_samples(n, seed, gap):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 1e-3
    y = np.cumsum(rng.normal(size=n)) + 50.0 * (rng.random(n) < 1e-4)  # walk with spikes
    if gap:
        y[n // 3 : n // 3 + 5 * (n // ENVELOPE_BUCKETS)] = np.nan  # a diverged stretch
    td, yd = envelope(t, y)
    assert td.size == 2 * ENVELOPE_BUCKETS + n % ENVELOPE_BUCKETS and np.all(np.diff(td) >= 0)
    index = np.rint(td / 1e-3).astype(int)
    drawn = np.isfinite(yd)
    np.testing.assert_array_equal(yd[drawn], y[index[drawn]])  # every point is a sample
    assert np.nanmax(yd) == np.nanmax(y) and np.nanmin(yd) == np.nanmin(y)  # extremes kept
    if gap:
        assert np.isnan(yd).any()  # the stretch stays a gap
    short_t, short_y = t[:MAX_POINTS], y[:MAX_POINTS]
    same_t, same_y = envelope(short_t, short_y)
    assert same_t is short_t and same_y is short_y  # short signals are drawn as they are


def test_a_long_runs_figures_keep_its_extremes(tmp_path):
    out = _run(tmp_path / "long.h5", "tasks=25", "noise.variance=1e-13")
    result = build_report([out], tmp_path / "r")
    with h5py.File(out, "r") as f:
        error, theta = f["signals/error"][()], f["signals/theta"][()][:, 0]
    assert error.size > MAX_POINTS
    line = result.figures["error"].axes[0].lines[1]  # after the scaled reference
    assert line.get_ydata().size < error.size
    assert line.get_ydata().max() == error.max() and line.get_ydata().min() == error.min()
    main = result.figures["parameter"].axes[0].lines[0]
    assert main.get_ydata().max() == theta.max() and main.get_ydata().min() == theta.min()


def test_sweep_figures_draw_every_parameter_with_theory_in_its_monte_carlo_colour(tmp_path):
    """[acceleration, snap] on the flexible plant: every sweep figure has a panel per
    parameter, each drawing that parameter's data (checked from the axes' data, not pixels);
    the theory is in its Monte Carlo's colour; IV's theory, which disowns itself there (noise
    share far above 0.1), is not drawn, LS's mean (a ratio of expectations) is."""
    import ffopt
    from ffopt.reporting.data import from_result
    from ffopt.reporting.figures import sweep_bias_figure, sweep_mean_figure, sweep_spread_figure
    from tests.conftest import ROOT

    flexible = ROOT / "configs/flexible.yaml"
    ls = from_result(ffopt.sweep_noise(flexible, [1e-14, 1e-12], 4, {"tasks": 2}))
    iv = from_result(
        ffopt.sweep_noise(flexible, [1e-14, 1e-12], 4, {"tasks": 2, "estimator.method": "iv"})
    )
    assert np.all(iv.result.theory_noise_share > 0.1)  # the data: IV's theory disowns itself
    for make in (sweep_mean_figure, sweep_bias_figure, sweep_spread_figure):
        figure = make([ls, iv])
        axes = figure.axes
        assert len(axes) == 2, make.__name__
        assert figure.legends and all(ax.get_legend() is None for ax in axes)  # below, outside
        assert "snap" in axes[1].get_ylabel() and "acceleration" in axes[0].get_ylabel()
    axes = sweep_mean_figure([ls, iv]).axes
    for p, ax in enumerate(axes):
        markers = [line for line in ax.lines if line.get_marker() == "o"]
        np.testing.assert_array_equal(markers[0].get_ydata(), ls.mean[:, -1, p])
        np.testing.assert_array_equal(markers[1].get_ydata(), iv.mean[:, -1, p])
        theory = [line for line in ax.lines if line.get_label().endswith("theory (first order)")]
        assert [line.get_label() for line in theory] == [f"{ls.name}: theory (first order)"]
        assert theory[0].get_color() == markers[0].get_color()  # the MC's colour
        crosses = [line for line in ax.lines if line.get_marker() == "x"]
        assert len(crosses) == 1  # LS's theory at the levels; none for IV
        np.testing.assert_allclose(crosses[0].get_ydata(), ls.theory[:, -1, p])
        # two results over one axis: their markers set apart (a small fraction of a decade),
        # each theory's crosses at its own Monte Carlo's points
        x_ls, x_iv = (np.asarray(m.get_xdata()) for m in markers[:2])
        assert np.all(x_ls < ls.x) and np.all(x_iv > iv.x)
        np.testing.assert_allclose(np.log10(x_iv / x_ls), 0.03, rtol=1e-9)  # one step apart
        np.testing.assert_array_equal(crosses[0].get_xdata(), x_ls)
    # the theory says where it applies, stored beside its share: LS's mean (a ratio of
    # expectations) everywhere, its spread and all of IV's only where the share is <= 0.1
    for sweep in (ls, iv):
        share = sweep.result.theory_noise_share
        np.testing.assert_array_equal(sweep.result.theory_std_applies, share <= 0.1)
    np.testing.assert_array_equal(ls.result.theory_mean_applies, 1)
    np.testing.assert_array_equal(iv.result.theory_mean_applies, 0)


def test_the_error_is_also_drawn_on_a_log_scale_and_a_start_up_swing_does_not_set_the_range():
    """Batch LS, online LS and recursive IV of the paper case (noise 1e-13): the error
    figure's log panel holds each run's largest |e| per bucket (their peaks 1e-2, 1e-3, 8e-2 m
    and the IV floor near 1e-7 m are all visible); recursive IV's start-up swing is left
    outside the parameter axis, which then shows LS's bias (1.85 against 2 kg), and is named in
    an annotation.  The swing is made by starting IV at theta = -1900 kg (it swings to -2100
    and 68 kg and is within 1 kg of 2 after 10 samples): such a swing from the noise alone
    is a rare realization (ffopt 0.1's stream of this seed had one, to -1900 kg)."""
    import ffopt
    from ffopt.reporting.data import from_result
    from ffopt.reporting.figures import error_figure, parameter_figure

    noisy = {"noise.variance": 1e-13, "tasks": 4}
    runs = [from_result(ffopt.simulate(PAPER, {**noisy, "estimator.mode": mode, **extra}))
            for mode, extra in (("batch", {}), ("online", {}),
                                ("online", {"estimator.method": "iv",
                                            "feedforward.theta_init": [-1900.0]}))]  # fmt: skip
    linear, log_axis = error_figure(runs).axes
    assert log_axis.get_yscale() == "log" and linear.get_yscale() == "linear"
    for run, line in zip(runs, log_axis.lines, strict=True):
        assert np.nanmax(line.get_ydata()) == pytest.approx(np.max(np.abs(run.error)))
    ax = parameter_figure(runs).axes[0]
    lo, hi = ax.get_ylim()
    swing = runs[2].theta[runs[2].t < 0.02]
    assert np.max(swing) > hi + 5 * (hi - lo)  # the data: IV's swing, far outside the axis
    assert lo > 1.0 and hi < 2.2  # the rest's range: LS's bias and theta0 are visible
    assert any(t.get_text().startswith("start-up outside the range") for t in ax.texts)


def test_each_method_has_one_colour_in_every_figure_whatever_the_order():
    """LS, IV and OE keep their colours (and batch/online their line style) across figures
    and reports, in any order of the inputs; several runs of one method take the cycle."""
    import ffopt
    from ffopt.reporting.data import from_result
    from ffopt.reporting.figures import (
        METHOD_COLOURS,
        method_comparison_figure,
        parameter_figure,  # fmt: skip
    )

    base = {"noise.variance": 1e-13, "tasks": 2, "estimator.mode": "batch"}
    ls = from_result(
        ffopt.sweep_noise(PAPER, [1e-14, 1e-13], 2, {"tasks": 2, "estimator.mode": "batch"})
    )
    iv = from_result(ffopt.sweep_noise(PAPER, [1e-14, 1e-13], 2, {
        "tasks": 2, "estimator.mode": "batch", "estimator.method": "iv"}))  # fmt: skip
    for group in ([ls, iv], [iv, ls]):
        lines = method_comparison_figure(group).axes[0].lines
        colours = {line.get_label(): line.get_color() for line in lines}
        assert (
            colours["LS"] == METHOD_COLOURS["LS"]
            and colours["IV (reference)"] == METHOD_COLOURS["IV"]
        )
    batch = from_result(ffopt.simulate(PAPER, base))
    online = from_result(ffopt.simulate(PAPER, {**base, "estimator.mode": "online"}))
    lines = parameter_figure([batch, online]).axes[0].lines[:2]
    assert [line.get_color() for line in lines] == [METHOD_COLOURS["LS"]] * 2
    assert [line.get_linestyle() for line in lines] == ["-", "--"]  # batch, online
    clean = from_result(ffopt.simulate(PAPER, {**base, "noise.variance": 0.0}))
    lines = parameter_figure([batch, clean]).axes[0].lines[:2]
    assert lines[0].get_color() != lines[1].get_color()  # one method twice: the cycle


def test_a_single_level_sweep_is_a_point_with_its_interval_and_theory(tmp_path):
    import warnings

    import ffopt
    from ffopt.reporting.data import from_result
    from ffopt.reporting.figures import sweep_mean_figure

    one = from_result(ffopt.sweep_noise(PAPER, [1e-13], 8, {"tasks": 2, "estimator.mode": "batch"}))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "identical low and high xlims"
        ax = sweep_mean_figure([one]).axes[0]
    lo, hi = ax.get_xlim()
    assert lo == pytest.approx(1e-14) and hi == pytest.approx(1e-12)
    crosses = [line for line in ax.lines if line.get_marker() == "x"]
    np.testing.assert_allclose(crosses[0].get_ydata(), one.theory[:, -1, 0])
    assert ax.containers and ax.containers[0].has_yerr  # the interval of the mean
