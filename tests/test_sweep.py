"""ffopt sweep noise: Monte Carlo against the bias theory, reproducibility and crash safety."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from ffopt.cli import app
from ffopt.config import build_experiment, dump_config, load_config
from ffopt.errors import InputError
from ffopt.simulation import prepare
from ffopt.sweep import make_plan, parse_levels, run_sweep
from ffopt.sweep.executors import run_local
from ffopt.theory import predict_batch_ls
from tests.conftest import PAPER, kill_mid_sweep_then_resume, paper_experiment

runner = CliRunner()
ROOT = Path(__file__).resolve().parents[1]
OPEN_LOOP = ("feedback={kind: none}", "feedforward.theta_init=[1.5]")


def sweep(tmp_path, levels, realizations, *overrides, name="s.h5", **kwargs):
    cfg = load_config(PAPER, ["estimator.mode=batch", "tasks=3", *overrides])
    exp = build_experiment(cfg)
    loop = prepare(exp)
    plan = make_plan(exp, dump_config(cfg), np.asarray(levels), realizations, loop.n_samples,
                     kwargs.pop("shard_size", None))  # fmt: skip
    return run_sweep(plan, tmp_path / name, **kwargs)


@pytest.mark.parametrize("loop_kind", ["closed loop", "open loop"])
def test_monte_carlo_mean_agrees_with_theory_where_bias_is_visible(tmp_path, loop_kind):
    # three levels where the bias is 1 % to 15 %; 400 realizations each
    overrides = OPEN_LOOP if loop_kind == "open loop" else ()
    levels = [1e-14, 1e-13, 3e-13]
    out = sweep(tmp_path, levels, 400, *overrides)
    stats = out.statistics
    theta0 = out.loop.feedforward.theta_true.theta[0]
    bias = out.theory[..., 0] / theta0 - 1
    assert np.all(bias < -0.005)  # clearly visible: more than 0.5 % below theta0
    # |MC mean - theory| within the 99.7 % interval of the mean (2.97 standard errors)
    z = (stats.mean[..., 0] - out.theory[..., 0]) / stats.standard_error[..., 0]
    assert np.all(np.abs(z) < 2.97), z
    assert np.all(stats.count == 400)


def test_theory_is_theta0_without_noise_and_tends_to_errors_in_variables_at_low_noise():
    # reference: the errors-in-variables closed form of docs/theory.md §3,
    # theta0 sum phi0^2 / (sum phi0^2 + 6 N sigma^2 / Ts^4), phi0 from the noise-free run of
    # the task; the closed-loop terms add to the bias, relatively more as the noise grows
    from ffopt.simulation import simulate

    cfg = load_config(PAPER, ["estimator.mode=batch", "tasks=3", "feedforward.theta_init=[2.0]"])
    loop = prepare(build_experiment(cfg))
    np.testing.assert_allclose(predict_batch_ls(loop, 0.0).theta, 2.0, rtol=1e-10)
    clean = simulate(loop)
    task = clean.task_index == 2
    energy, n = np.sum(clean.phi[task, 0] ** 2), int(task.sum())
    for level, closeness in ((1e-15, 0.002), (1e-14, 0.01), (1e-13, 0.06), (1e-12, 0.12)):
        eiv = 2.0 * energy / (energy + 6 * n * level / 1e-3**4)
        ratio = (predict_batch_ls(loop, level).theta[-1, 0] - 2.0) / (eiv - 2.0)
        assert 1.0 <= ratio < 1.0 + closeness, (level, ratio)


def test_open_loop_theory_matches_the_errors_in_variables_closed_form():
    # docs/theory.md §3: in open loop the noise adds 6 sigma^2 / Ts^4 per sample to the variance
    # of phi = (1 - 2q^-1 + q^-2)/Ts^2 y_m; with y0 independent of v,
    # theta_bar = theta0 sum(phi0^2) / (sum(phi0^2) + N 6 sigma^2 / Ts^4)   (Corollary 2)
    cfg = load_config(PAPER, ["estimator.mode=batch", "tasks=3", *OPEN_LOOP])
    loop = prepare(build_experiment(cfg))
    from ffopt.simulation import simulate

    variance = 1e-13
    clean = simulate(loop, noise=np.zeros(loop.n_samples))
    theory = predict_batch_ls(loop, variance).theta[0, 0]
    # first task only: the feedforward in use is theta_init in the clean run and the theory
    task = clean.task_index == 0
    n = int(task.sum())
    # sum_k E[(psi v)(k)^2] Ts^4 / sigma^2: 6 per sample, but 1 at k = 0 and 5 at k = 1
    # (the record starts at rest, the taps reach before it)
    taps = 6 * n - 5 - 1
    s_phi2 = np.sum(clean.phi[task, 0] ** 2)
    s_phi_ubar = np.sum(clean.phi[task, 0] * clean.ubar[task])
    expected = s_phi_ubar / (s_phi2 + taps * variance / 1e-3**4)
    assert theory == pytest.approx(expected, rel=1e-10)
    assert s_phi_ubar / s_phi2 == pytest.approx(2.0, rel=1e-12)  # noise free: theta0


def test_results_do_not_depend_on_jobs_or_shard_size(tmp_path, pooled):
    a = sweep(tmp_path, [1e-13, 2e-13], 40, name="a.h5", jobs=1, shard_size=16)
    b = sweep(tmp_path, [1e-13, 2e-13], 40, name="b.h5", jobs=2, shard_size=7)
    np.testing.assert_array_equal(a.theta, b.theta)
    np.testing.assert_array_equal(a.rms_error, b.rms_error)


def test_streams_are_keyed_by_level_not_by_position(tmp_path):
    a = sweep(tmp_path, [1e-13, 2e-13], 20, name="a.h5")
    b = sweep(tmp_path, [2e-13], 20, name="b.h5")
    np.testing.assert_array_equal(a.theta[1], b.theta[0])


def test_dask_local_cluster_gives_identical_results(tmp_path):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:  # fmt: skip
        d = sweep(tmp_path, [1e-13], 48, name="d.h5", executor="dask",
                  scheduler=cluster.scheduler_address, shard_size=16)  # fmt: skip
    local = sweep(tmp_path, [1e-13], 48, name="l.h5", jobs=1)
    np.testing.assert_array_equal(d.theta, local.theta)


def _dies_once(experiment, spec):
    marker = Path(os.environ["FFOPT_TEST_MARKER"]) / f"{spec.name}"
    if spec.start == 0 and not marker.exists():
        marker.write_text("died")
        os._exit(1)  # a worker that dies without a word
    return spec.name


def test_a_dying_worker_is_retried_and_never_hangs(tmp_path, monkeypatch):
    from ffopt.sweep.plan import ShardSpec

    monkeypatch.setenv("FFOPT_TEST_MARKER", str(tmp_path))
    specs = [ShardSpec(0, 1e-13, s, s + 1) for s in range(6)]
    done, retries = [], []
    run_local(_dies_once, None, specs, 2, done.append, lambda s, n: retries.append(s))
    assert sorted(done) == sorted(s.name for s in specs)
    assert retries  # the unfinished shards were resubmitted after the pool broke


def test_the_pool_holds_a_few_shards_per_worker_and_a_crash_charges_only_those(
    tmp_path, monkeypatch
):
    # concurrent.futures.wait visits every future it is given: with all of a sweep's shards
    # submitted at once, waiting was quadratic in the shards (1.9 ms a call at 4000)
    import ffopt.sweep.executors as executors
    from ffopt.sweep.plan import ShardSpec

    sizes = []
    wait = executors.wait
    monkeypatch.setattr(executors, "wait", lambda fs, **kw: sizes.append(len(fs)) or wait(fs, **kw))
    monkeypatch.setenv("FFOPT_TEST_MARKER", str(tmp_path))
    specs = [ShardSpec(0, 1e-13, s, s + 1) for s in range(200)]
    done, retries = [], []
    run_local(_dies_once, None, specs, 2, done.append, lambda s, n: retries.append(s))
    window = executors.IN_FLIGHT_PER_WORKER * 2
    assert sorted(done) == sorted(s.name for s in specs)
    assert max(sizes) == window
    # the first pool broke with at most a window of shards in it, the one that killed its
    # worker among them: only those were charged, not the ones still to be submitted
    assert 0 in {s.start for s in retries} and len(retries) <= window


def test_a_pool_that_broke_after_a_shard_finished_takes_no_more_and_charges_none():
    # a worker can die after the shard just collected finished: the next submit then raises;
    # the spec it took stays unsubmitted (run by the next pool, not charged as lost)
    from concurrent.futures.process import BrokenProcessPool

    import ffopt.sweep.executors as executors

    class Broken:
        def submit(self, *args):
            raise BrokenProcessPool("a child process terminated abruptly")

    futures, submitted = {}, set()
    queued = iter(["a", "b"])
    assert not executors._submit(Broken(), None, None, queued, futures, submitted, 2)
    assert futures == {} and submitted == set() and list(queued) == ["b"]


def _timed_shard(experiment, spec):
    time.sleep(0.2)
    return time.monotonic()


@pytest.mark.parametrize("jobs", [1, 2])
def test_work_alongside_the_workers_runs_once_and_its_error_reaches_the_caller(jobs):
    from ffopt.sweep.plan import ShardSpec

    specs = [ShardSpec(0, 1e-13, s, s + 1) for s in range(4)]
    finished, side = [], []
    run_local(_timed_shard, None, specs, jobs, finished.append,
              alongside=lambda: side.append(time.monotonic()))  # fmt: skip
    assert len(side) == 1 and len(finished) == 4
    if jobs == 2:  # done while the shards ran, not after them
        assert side[0] < max(finished)
    else:
        assert side[0] >= max(finished)

    def fails():
        raise ArithmeticError("from the theory")

    with pytest.raises(ArithmeticError, match="from the theory"):
        run_local(_timed_shard, None, specs, jobs, finished.append, alongside=fails)


def test_mismatched_shards_are_refused_and_force_starts_afresh(tmp_path):
    from ffopt import store

    out = tmp_path / "m.h5"
    store.write_manifest(store.shard_dir(out), "another-sweep", {})
    with pytest.raises(InputError, match="refusing to mix"):
        sweep(tmp_path, [1e-13], 8, name="m.h5")
    res = sweep(tmp_path, [1e-13], 8, name="m.h5", force=True)
    assert res.theta.shape == (1, 8, 3, 1)
    assert not store.shard_dir(out).exists()  # shards removed once the result is written


def test_existing_result_is_not_overwritten(tmp_path):
    sweep(tmp_path, [1e-13], 4, name="x.h5")
    res = _cli("--levels", "1e-13", "--realizations", "4", "-o", tmp_path / "x.h5", "-q")
    assert res.exit_code == 2 and "already exists" in res.output


def _cli(*args):
    return runner.invoke(app, ["sweep", "noise", str(PAPER), *map(str, args)])


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("--levels", "abc", "--realizations", "10"), "--levels: 'abc' is not a number"),
        (("--levels", "1e-13:1e-12", "--realizations", "10"), "expected start:stop:count"),
        (("--levels", "-1e-13", "--realizations", "10"), "must be a finite variance >= 0"),
        (("--levels", "0:1e-12:3", "--realizations", "10"), "need start > 0"),
        (("--levels", "1e-13", "--realizations", "1"), "--realizations: must be at least 2"),
        (("--levels", "1e-13", "--realizations", "4", "--jobs", "0"), "--jobs: must be at least 1"),
        (("--levels", "1e-13", "--realizations", "4", "--set", "noise.variance=-1"),
         "--set noise.variance"),
    ],
)  # fmt: skip
def test_bad_sweep_input_exits_2(tmp_path, args, message):
    res = _cli(*args, "-o", tmp_path / "bad.h5")
    assert res.exit_code == 2, res.output
    assert message in res.output and "Traceback" not in res.output


def test_parse_levels():
    np.testing.assert_allclose(parse_levels("1e-15:1e-11:5"), [1e-15, 1e-14, 1e-13, 1e-12, 1e-11])
    np.testing.assert_array_equal(parse_levels("0,1e-13"), [0.0, 1e-13])


def test_diverging_realizations_are_listed_excluded_and_exit_1(tmp_path):
    # at variance 1e300 the online regressor overflows (phi^2 = inf): every realization of
    # that level diverges, the 1e-13 level is unaffected
    out = tmp_path / "div.h5"
    res = _cli("--levels", "1e-13,1e300", "--realizations", "3", "--set", "tasks=1",
               "-o", out, "--jobs", "1")  # fmt: skip
    assert res.exit_code == 1, res.output
    assert (
        "3 realization(s) diverged" in res.output
        and "noise variance 1e+300, realization 0" in res.output
    )
    with h5py.File(out) as f:
        assert f.attrs["kind"] == "sweep" and f.attrs["diverged"] == 3
        assert np.all(f["sweep/failed_at"][1] >= 0) and np.all(f["sweep/failed_at"][0] == -1)
        assert list(f["sweep/count"][()]) == [3, 0]
        assert np.all(np.isfinite(f["sweep/theta_mean"][0]))


def test_output_layout(tmp_path):
    out = tmp_path / "o.h5"
    res = _cli("--levels", "1e-14:1e-13:2", "--realizations", "5", "--set", "tasks=2",
               "--set", "estimator.mode=batch", "-o", out)  # fmt: skip
    assert res.exit_code == 0, res.output
    # by default one table: a row per level after the last task; --verbose: a table per level
    assert "estimate after task 2" in res.output and "noise variance" in res.output
    assert "1e-14" in res.output and "theory" in res.output
    assert "noise variance 1e-14: 5 realizations" not in res.output
    verbose = _cli("--levels", "1e-14:1e-13:2", "--realizations", "5", "--set", "tasks=2",
                   "--set", "estimator.mode=batch", "-o", out, "--force", "--verbose")  # fmt: skip
    assert verbose.exit_code == 0 and "noise variance 1e-14: 5 realizations" in verbose.output
    with h5py.File(out) as f:
        for attr in ("config", "ffopt_version", "numpy_version", "bit_generator", "root_seed"):
            assert attr in f.attrs
        assert f.attrs["bit_generator"] == "PCG64"
        assert f.attrs["normals"] == "ziggurat-512-2x32"
        s = f["sweep"]
        assert s["noise_variance"].shape == (2,)
        assert s["theta"].shape == (2, 5, 2, 1)
        assert s["rms_error"].shape == (2, 5, 2)
        assert s["theory"].shape == (2, 2, 1)
        assert s["theta_mean"].shape == s["theta_std"].shape == (2, 2, 1)
        assert s["theta_interval"].shape == s["theta_mean_interval"].shape == (2, 2, 1, 2)
    online = tmp_path / "on.h5"
    assert _cli("--levels", "1e-13", "--realizations", "3", "--set", "tasks=1", "-o",
                online, "-q").exit_code == 0  # fmt: skip
    with h5py.File(online) as f:
        assert np.all(np.isnan(f["sweep/theory"][()]))  # no prediction for online RLS


def test_resume_after_sigkill_is_bit_identical(tmp_path):
    # 40 shards of 16 x 39,200 samples: ~0.5 s of work left when the third shard lands
    args = ["sweep", "noise", str(PAPER), "--levels", "1e-13,2e-13", "--realizations", "320",
            "--set", "tasks=40", "--shard-size", "16", "--jobs", "2", "-q"]  # fmt: skip
    killed, whole = kill_mid_sweep_then_resume(args, tmp_path, total=40)
    with h5py.File(killed) as a, h5py.File(whole) as b:
        for name in ("theta", "rms_error", "failed_at", "theta_mean", "theory"):
            np.testing.assert_array_equal(a[f"sweep/{name}"][()], b[f"sweep/{name}"][()])


def test_zero_true_parameters_get_absolute_biases_not_relative_round_off(tmp_path):
    # mass-damper 1/(2 s^2 + 5 s) with [velocity, acceleration, jerk, snap]: theta0 = [5, ~2, 0,
    # 0]; the projection used to give jerk/snap 2e-18 and 4e-22, and biases of +2.4e5
    damper = ("plant={kind: transfer_function, num: [1.0], den: [2.0, 5.0, 0.0]}",
              "feedforward.basis=[velocity, acceleration, jerk, snap]",
              "feedforward.theta_init=[0.0, 0.0, 0.0, 0.0]")  # fmt: skip
    out = sweep(tmp_path, [1e-13], 4, *damper)
    theta0 = out.loop.feedforward.theta_true.theta
    assert theta0[2] == 0.0 and theta0[3] == 0.0 and theta0[0] == pytest.approx(5.0, rel=1e-9)
    with h5py.File(tmp_path / "s.h5") as f:
        rel = f["sweep/relative_bias"][()]
        absolute = f["sweep/bias"][()]
    assert np.all(np.isnan(rel[..., 2:])) and np.all(np.isfinite(rel[..., :2]))
    np.testing.assert_allclose(absolute, out.statistics.mean - theta0, rtol=0, atol=0)
    sets = [a for o in (*damper, "estimator.mode=batch", "tasks=3") for a in ("--set", o)]
    res = _cli("--levels", "1e-13", "--realizations", "4", "-o", tmp_path / "t.h5", *sets)
    assert res.exit_code == 0, res.output
    assert " abs" in res.output and "e+05" not in res.output
    assert "-0.000000 " not in res.output  # small parameters in significant digits


def test_the_configs_noise_variance_does_not_decide_resumption(tmp_path):
    # sweep noise replaces noise.variance by each level: editing it must not discard shards
    out = tmp_path / "v.h5"
    args = ("--levels", "1e-13", "--realizations", "4", "--set", "tasks=2", "-q", "-o", out)
    assert _cli(*args, "--set", "noise.variance=0.0").exit_code == 0
    with h5py.File(out) as f:
        key, theta = f.attrs["sweep_key"], f["sweep/theta"][()]
        assert yaml_variance(f.attrs["config"]) == 0.0
    out.unlink()
    assert _cli(*args, "--set", "noise.variance=5e-13").exit_code == 0
    with h5py.File(out) as f:
        assert f.attrs["sweep_key"] == key
        np.testing.assert_array_equal(f["sweep/theta"][()], theta)


def test_shards_of_another_noise_generator_are_never_resumed(monkeypatch):
    # the sweep's key (which shards a rerun takes) holds how normals are made from the words:
    # ffopt 0.1's shards (one normal per word) do not enter a sweep of two normals per word
    from ffopt.sweep import plan as plan_module

    experiment = paper_experiment("tasks=2")
    now = plan_module.make_plan(experiment, "c: 1", [1e-13], 4, 1960).key
    assert plan_module.make_plan(experiment, "c: 1", [1e-13], 4, 1960).key == now
    monkeypatch.setattr(plan_module, "NORMALS", "ziggurat-256-1x64")
    assert plan_module.make_plan(experiment, "c: 1", [1e-13], 4, 1960).key != now


def yaml_variance(text: str) -> float:
    import yaml

    return float(yaml.safe_load(text)["noise"]["variance"])


def test_ctrl_c_exits_130_and_keeps_the_committed_shards(tmp_path):
    # the terminal sends SIGINT to the whole process group: the sweep and its workers
    args = ["sweep", "noise", str(PAPER), "--levels", "1e-13,2e-13", "--realizations", "640",
            "--set", "tasks=40", "--shard-size", "16", "--jobs", "2", "-q"]  # fmt: skip
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = tmp_path / "int.h5"
    parts = Path(str(out) + ".parts")
    proc = subprocess.Popen([sys.executable, "-m", "ffopt", *args, "-o", str(out)], env=env,
                            cwd=tmp_path, start_new_session=True, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            preexec_fn=_interruptible)  # fmt: skip
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(list(parts.glob("*.npz"))) < 2:
        if proc.poll() is not None:
            break
        time.sleep(0.005)
    assert proc.poll() is None, "the sweep finished before it could be interrupted"
    os.killpg(proc.pid, signal.SIGINT)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr
    assert not out.exists() and len(list(parts.glob("*.npz"))) >= 2  # shards kept to resume


def _interruptible() -> None:
    """In the child: Ctrl-C as a terminal delivers it (a shell running the suite in the
    background hands its children SIGINT ignored, and Python keeps it so)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_ctrl_c_in_long_shards_ends_within_two_seconds_and_a_second_one_quietly(tmp_path):
    """Shards of 2560 realizations x 200 tasks take about 10 s each: Ctrl-C still ends the
    sweep within 2 s (the workers in flight are terminated, not waited for), and a second
    Ctrl-C right after it neither prints a traceback nor hangs; no worker is left."""
    args = ["sweep", "noise", str(PAPER), "--levels", "1e-13,2e-13", "--realizations", "5120",
            "--set", "tasks=200", "--shard-size", "2560", "--jobs", "2", "-q"]  # fmt: skip
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = tmp_path / "long.h5"
    for second in (False, True):
        proc = subprocess.Popen([sys.executable, "-m", "ffopt", *args, "-o", str(out)], env=env,
                                cwd=tmp_path, start_new_session=True, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True,
                                preexec_fn=_interruptible)  # fmt: skip
        workers = []
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and len(workers) < 2 and proc.poll() is None:
            workers = _children(proc.pid)
            time.sleep(0.05)
        assert proc.poll() is None and len(workers) == 2, "no workers started"
        time.sleep(1.0)  # the workers are inside their first shard
        start = time.monotonic()
        os.killpg(proc.pid, signal.SIGINT)
        if second:
            time.sleep(0.02)
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGINT)
        _, stderr = proc.communicate(timeout=60)
        took = time.monotonic() - start
        assert proc.returncode == 130 and took < 2.0, (took, stderr)
        assert "Traceback" not in stderr and "Exception ignored" not in stderr, stderr
        assert not any(_alive(pid) for pid in workers)
        assert not out.exists()


def _children(pid: int) -> list[int]:
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except OSError:
        return []
    return [int(c) for c in text.split()]


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _always_dies(experiment, spec):
    os._exit(9)


def test_a_worker_that_keeps_dying_exits_1(tmp_path, monkeypatch, pooled):
    # every worker process dies at once: after MAX_RETRIES rebuilds the sweep gives up
    import ffopt.sweep.runner

    monkeypatch.setattr(ffopt.sweep.runner, "run_shard", _always_dies)
    res = _cli("--levels", "1e-13", "--realizations", "8", "--set", "tasks=1", "--jobs", "2",
               "-q", "-o", tmp_path / "dead.h5")  # fmt: skip
    assert res.exit_code == 1, res.output
    assert "Traceback" not in res.output and not (tmp_path / "dead.h5").exists()


def test_shards_of_another_sweep_exit_2_through_the_cli(tmp_path):
    from ffopt import store

    out = tmp_path / "other.h5"
    store.write_manifest(store.shard_dir(out), "another-sweep", {})
    res = _cli("--levels", "1e-13", "--realizations", "4", "--set", "tasks=1", "-q", "-o", out)
    assert res.exit_code == 2 and "refusing to mix" in res.output
    assert "Traceback" not in res.output


def _slow_shard(shared, spec):
    time.sleep(0.2)
    return spec


def test_a_failed_commit_or_ctrl_c_stops_the_workers_at_once():
    """Whatever raises while shards are committed (Ctrl-C landing there, a full disk) ends
    the pool at once: the queued shards are not computed first (40 x 0.2 s on 2 workers would
    take 4 s)."""
    from ffopt.sweep.executors import run_local

    for error in (KeyboardInterrupt, OSError):
        seen = []

        def commit(result, error=error, seen=seen):
            seen.append(result)
            if len(seen) == 2:
                raise error("stop")

        start = time.monotonic()
        with pytest.raises(error):
            run_local(_slow_shard, None, list(range(40)), 2, commit)
        assert time.monotonic() - start < 1.5 and len(seen) == 2


@settings(max_examples=300, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    shape=st.tuples(st.integers(1, 3), st.integers(0, 40), st.integers(1, 3), st.integers(1, 2)),
    missing=st.floats(0.0, 1.0),
    ties=st.booleans(),
    infinite=st.booleans(),
    q=st.one_of(st.sampled_from([0.0, 0.0015, 0.5, 0.9985, 1.0]), st.floats(0.0, 1.0)),
)
def test_the_interval_quantiles_equal_numpys_nanquantile(seed, shape, missing, ties, infinite,
                                                         q):  # fmt: skip
    """``nan_quantiles`` equals ``np.nanquantile(axis=1)`` to the bit, with NaN (diverged or
    missing), repeated and infinite values and empty slices; values are kept away from zero,
    where the sort and numpy's partition may order -0.0 and 0.0 differently (equal values
    either way)."""
    import warnings

    from ffopt.sweep.statistics import nan_quantiles

    rng = np.random.default_rng(seed)
    values = rng.standard_normal(shape) * 10.0 ** rng.integers(-15, 15)
    if ties:
        values = np.round(values, 1)
    values[values == 0] = 1.0
    values[rng.random(shape) < missing] = np.nan
    if infinite:
        values[rng.random(shape) < 0.1] = np.inf
        values[rng.random(shape) < 0.1] = -np.inf
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN slices
        expected = np.nanquantile(values, q, axis=1)
        median = np.nanquantile(values, 0.5, axis=1)
    got, got_median = nan_quantiles(values, (q, 0.5))
    assert np.array_equal(got_median, median, equal_nan=True)
    assert got.shape == expected.shape
    assert np.array_equal(np.isnan(got), np.isnan(expected))
    finite = ~np.isnan(expected)
    assert np.array_equal(got[finite].view(np.uint64), expected[finite].view(np.uint64))


@settings(max_examples=150, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    shape=st.tuples(st.integers(1, 3), st.integers(0, 600), st.integers(1, 3), st.integers(1, 2)),
    diverged=st.sampled_from([0.0, 0.0, 0.1, 1.0]),
    nan_kept=st.booleans(),
    scale=st.integers(-12, 12),
)
def test_level_statistics_equal_the_nan_functions_bit_for_bit(seed, shape, diverged, nan_kept,
                                                             scale):  # fmt: skip
    """Independent: the statistics written out with numpy's nan-functions on the masked
    estimates, as defined (mean, std with ddof 1, its standard error, the quantiles, the mean
    RMS), equal ``level_statistics`` to the bit (NaN where they give NaN), whether every
    realization is finite (the plain path) or some diverged or kept a NaN (the masked one)."""
    import warnings

    from ffopt.schema import COVERAGE
    from ffopt.sweep.statistics import level_statistics, nan_quantiles

    rng = np.random.default_rng(seed)
    theta = rng.standard_normal(shape) * 10.0**scale
    rms = np.abs(rng.standard_normal(shape[:3])) * 10.0**scale
    ok = rng.random(shape[:2]) >= diverged
    if nan_kept and theta.size:
        theta.flat[rng.integers(theta.size)] = np.nan
    stats = level_statistics(theta, rms, ok)
    masked = np.where(ok[:, :, None, None], theta, np.nan)
    tail = (1 - COVERAGE) / 2
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        mean = np.nanmean(masked, axis=1) if masked.size else masked.sum(axis=1)
        std = np.nanstd(masked, axis=1, ddof=1)
        expected = {
            "mean": mean,
            "std": std,
            "standard_error": std / np.sqrt(ok.sum(axis=1))[:, None, None],
            "interval": np.stack(nan_quantiles(masked, (tail, 1 - tail)), axis=-1),
            "rms_error_mean": np.nanmean(np.where(ok[:, :, None], rms, np.nan), axis=1),
        }
    for name, value in expected.items():
        got = getattr(stats, name)
        assert got.shape == value.shape, name
        assert np.array_equal(np.isnan(got), np.isnan(value)), name  # (a NaN's sign may differ)
        number = ~np.isnan(value)
        assert np.array_equal(got[number].view(np.uint64), value[number].view(np.uint64)), name


def test_the_warm_up_loads_the_driver_forms_the_shards_will_call():
    """Before forking, the parent loads each form of the driver its shards' kernel calls take
    (blocks of ``LANES``, the last one shorter; ``e_fb`` kept below ``UNKEPT_LANES`` lanes), so
    that no worker compiles one on a cold cache: a 2-realization sweep only the run's form,
    129 realizations both (the wide blocks of the paper's loop: the fused pass)."""
    from ffopt.kernel.plant import UNKEPT_LANES
    from ffopt.sweep.plan import LANES
    from ffopt.sweep.worker import block_lanes, warm_up

    assert block_lanes(2) == [2] and block_lanes(LANES + 1) == [LANES, 1]
    assert block_lanes(3 * LANES) == [LANES] * 3 and block_lanes(0) == []
    from ffopt.simulation.run import run_lanes
    from ffopt.sweep.worker import prepared

    experiment = build_experiment(load_config(PAPER, ["tasks=2", "noise.variance=1e-14"]))
    driver = experiment.estimator.driver()
    loop, inputs = prepared(experiment)
    driver._compiled.clear()  # the forms this process has loaded, from here on

    def forms_after(*lanes):  # the forms loaded once blocks of these widths have run
        for n in lanes:
            run_lanes(loop, np.zeros((loop.n_samples, n)), 0.0, inputs=inputs)
        return set(driver._compiled)

    warm_up(experiment, lanes=block_lanes(2))
    assert len(driver._compiled) == 1 and forms_after(2, 1) == set(driver._compiled)
    warm_up(experiment, lanes=block_lanes(UNKEPT_LANES) + block_lanes(LANES + 1))
    loaded = set(driver._compiled)  # the run's form and the wide blocks' (the fused pass)
    assert len(loaded) == 2 and ("fused", "rigid") in {key[:2] for key in loaded}
    assert forms_after(UNKEPT_LANES, LANES, 1, 2) == loaded


def test_a_small_sweep_runs_in_its_own_process_with_the_same_bits(tmp_path, monkeypatch):
    """Up to ``IN_PROCESS_STEPS`` sample-steps to compute, a sweep asked for two jobs runs its
    shards in its own process (forking costs more than the work), and gives the same bits as
    on two workers; above it, the workers."""
    import ffopt.sweep.runner

    calls = []
    real = ffopt.sweep.runner.run_local
    monkeypatch.setattr(ffopt.sweep.runner, "run_local",
                        lambda fn, shared, specs, jobs, *a, **k: calls.append(jobs)
                        or real(fn, shared, specs, jobs, *a, **k))  # fmt: skip
    small = sweep(tmp_path, [1e-13, 2e-13], 8, name="small.h5", jobs=2, shard_size=4)
    steps = 2 * 8 * small.loops[0].n_samples
    assert steps <= ffopt.sweep.runner.IN_PROCESS_STEPS and calls == [1]
    monkeypatch.setattr(ffopt.sweep.runner, "IN_PROCESS_STEPS", steps - 1)
    pooled = sweep(tmp_path, [1e-13, 2e-13], 8, name="pooled.h5", jobs=2, shard_size=4)
    assert calls == [1, 2]
    np.testing.assert_array_equal(small.theta, pooled.theta)
    np.testing.assert_array_equal(small.rms_error, pooled.rms_error)


@pytest.mark.parametrize("mode", ["batch", "online"])
def test_output_errors_drivers_store_the_feedback_error_at_every_lane_count(mode):
    """Output error's own step hides the store (``Driver.unkept_error``): its sweeps' wide
    blocks run the run's driver, no second one is compiled."""
    from ffopt.sweep.plan import LANES
    from ffopt.sweep.worker import block_lanes, warm_up

    overrides = ["tasks=2", "noise.variance=1e-14", f"estimator={{mode: {mode}, method: oe}}"]
    experiment = build_experiment(load_config(PAPER, overrides))
    driver = experiment.estimator.driver()
    assert not driver.unkept_error
    warm_up(experiment, lanes=block_lanes(LANES))
    assert {key[2] for key in driver._compiled} == {True}


@pytest.mark.parametrize(
    ("realizations", "shard_size"), [(1, 128), (128, 128), (129, 128), (43000, 2048), (5, 2)]
)
def test_a_plans_shard_count_is_its_shards_listed(realizations, shard_size):
    from ffopt.sweep.plan import make_plan

    plan = make_plan(paper_experiment("tasks=1"), "c: 1", np.array([1e-14, 1e-13, 1e-12]),
                     realizations, 980, shard_size=shard_size)  # fmt: skip
    assert plan.n_shards == len(plan.shards())
