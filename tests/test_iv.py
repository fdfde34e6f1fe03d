"""Instrumental variables (docs/theory.md §4): known truth, independent implementations,
Monte Carlo against the first-order theory, and bad input."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from ffopt.cli import app
from ffopt.config import build_experiment, dump_config, load_config
from ffopt.estimators import recursive_iv_update
from ffopt.estimators.recursive_iv import recursive_iv_step
from ffopt.simulation import prepare, simulate
from ffopt.sweep import make_plan, run_sweep
from tests.conftest import PAPER, paper_experiment

runner = CliRunner()
BATCH_IV = "estimator={mode: batch, method: iv}"
#: with the paper's prior P0 = p0 I, which the oracles below are written for (the default prior
#: "scaled" is P0 = p0 diag(1/rms^2): docs/theory.md §1b)
ONLINE_IV = "estimator={mode: online, method: iv, prior: identity}"
DELAYED = "instrument: {kind: delayed, delay: 3}"
OPEN_LOOP = ("feedback={kind: none}", "feedforward.theta_init=[1.5]")
MASS_DAMPER = (
    "plant={kind: transfer_function, num: [1.0], den: [2.0, 5.0, 0.0]}",
    "feedforward.basis=[velocity, acceleration]",
    "feedforward.theta_init=[0.0, 0.0]",
)


def _filtered(x, coefficients):
    """FIR in q^-1 with zero initial conditions, written here (not the kernel's)."""
    return np.convolve(x, coefficients)[: x.size]


def _regression_data(loop, res):
    """phi = Psi(q) y_m, ubar = B(q) u, z = Psi(q) r_s, built from the stored signals."""
    g = loop.feedforward.basis
    phi = np.stack([_filtered(res.y_m, row) for row in g], axis=1)
    ubar = _filtered(res.u, loop.feedforward.shaper)
    z = np.stack([_filtered(loop.r_shaped, row) for row in g], axis=1)
    return phi, ubar, z


# ---------------------------------------------------------------- known truth
@pytest.mark.parametrize("case", [(), MASS_DAMPER], ids=["paper", "mass-damper"])
def test_noise_free_iv_recovers_theta0(case):
    # online with p0 = 1e8: the prior I/p0 of P0 = p0 I pulls the damping parameter (a small
    # regressor column) towards theta_init by ~2e-5 with the default p0 = 1e3, RLS alike
    online = "estimator={mode: online, method: iv, initial_covariance: 1.0e8}"
    for est in (BATCH_IV, online):
        loop = prepare(paper_experiment(est, *case, "tasks=3"))
        theta0 = loop.feedforward.theta_true.theta
        assert loop.feedforward.theta_true.exact
        res = simulate(loop)
        if est == BATCH_IV:  # exact after task 1 (Procedure 1 on noise-free data)
            scale = np.max(np.abs(theta0))
            assert np.max(np.abs(res.tasks.theta - theta0)) < 1e-9 * scale
        else:  # online: within the first task, to 1e-6 relative
            first = res.task_index == 0
            err = np.abs(res.theta[first] - theta0) / np.max(np.abs(theta0))
            assert np.max(err[-1]) < 1e-6
        # the positioning error vanishes (eq. 4): below 1 nm RMS in the last task (0.1 m moves)
        assert res.tasks.rms_error[-1] < 1e-9


# ---------------------------------------------------------------- independent implementations
@pytest.mark.parametrize("case", [(), MASS_DAMPER], ids=["paper", "mass-damper"])
def test_batch_iv_equals_a_plain_solve_on_the_tasks_data(case):
    # oracle: numpy.linalg.solve(Z^T Phi, Z^T Ubar) on regressors rebuilt here from y_m and u
    loop = prepare(paper_experiment(BATCH_IV, *case, "tasks=3", "noise.variance=1e-13"))
    res = simulate(loop)
    phi, ubar, z = _regression_data(loop, res)
    np.testing.assert_allclose(res.instrument, z, rtol=1e-12, atol=1e-12 * np.abs(z).max())
    for j, (lo, hi) in enumerate(zip(loop.reference.task_starts[:-1],
                                     loop.reference.task_starts[1:], strict=True)):  # fmt: skip
        oracle = np.linalg.solve(z[lo:hi].T @ phi[lo:hi], z[lo:hi].T @ ubar[lo:hi])
        np.testing.assert_allclose(res.tasks.theta[j], oracle, rtol=1e-10,
                                   atol=1e-10 * np.abs(oracle).max())  # fmt: skip


def test_recursive_iv_equals_the_prior_regularised_iv_estimate():
    # lambda = 1, P0 = p0 I:  theta(k) = (I/p0 + sum z phi')^-1 (theta_init/p0 + sum z ubar)
    p0 = 1e3
    loop = prepare(paper_experiment(ONLINE_IV, *MASS_DAMPER, "tasks=2", "noise.variance=1e-13",
                                    "feedforward.theta_init=[0.5, 1.0]"))  # fmt: skip
    res = simulate(loop)
    phi, ubar, z = _regression_data(loop, res)
    theta_init = loop.feedforward.theta_init
    n_a = theta_init.size
    for k in (50, 400, 1000, loop.n_samples - 1):
        A = np.eye(n_a) / p0 + z[: k + 1].T @ phi[: k + 1]
        b = theta_init / p0 + z[: k + 1].T @ ubar[: k + 1]
        oracle = np.linalg.solve(A, b)
        np.testing.assert_allclose(res.theta[k], oracle, rtol=1e-10,
                                   atol=1e-10 * np.abs(oracle).max())  # fmt: skip


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n_a=st.integers(1, 4), lanes=st.integers(1, 4),
       forgetting=st.sampled_from([1.0, 0.99]))  # fmt: skip
def test_compiled_recursive_iv_step_equals_its_plain_twin(seed, n_a, lanes, forgetting):
    # twin: ffopt.estimators.recursive_iv.recursive_iv_update (same operations, same order:
    # equal bit for bit)
    rng = np.random.default_rng(seed)
    theta = rng.standard_normal((n_a, lanes))
    P = np.repeat((10.0 * np.eye(n_a))[:, :, None], lanes, axis=2)
    ref = [(theta[:, r].copy(), P[:, :, r].copy()) for r in range(lanes)]
    work = [np.zeros((n_a, lanes)), np.zeros((n_a, lanes))]
    for _ in range(100):
        phi = rng.standard_normal((n_a, lanes))
        z = phi + 0.3 * rng.standard_normal((n_a, lanes))
        ubar = rng.standard_normal(lanes)
        recursive_iv_step(lanes, theta, P, phi, z, ubar, np.ones(lanes), 1.0, forgetting,
                          1.0 / forgetting,
                          50.0, *work, np.zeros(lanes), np.zeros(lanes),
                          np.zeros(lanes))  # fmt: skip
        ref = [recursive_iv_update(*ref[r], phi[:, r], z[:, r], ubar[r], forgetting, 50.0)
               for r in range(lanes)]  # fmt: skip
    for r in range(lanes):
        np.testing.assert_array_equal(theta[:, r], ref[r][0])
        np.testing.assert_array_equal(P[:, :, r], ref[r][1])


def test_the_loop_with_recursive_iv_agrees_with_an_independent_simulation():
    # the whole loop re-simulated here sample by sample (difference equations written out,
    # regressors from y_m, instrument from r_s, the RIV step by its plain twin)
    loop = prepare(paper_experiment(ONLINE_IV, "tasks=1", "noise.variance=1e-13",
                                    "estimator.forgetting=0.999"))  # fmt: skip
    res = simulate(loop)
    p, c = loop.discrete_plant, loop.discrete_feedback
    g, shaper = loop.feedforward.basis, loop.feedforward.shaper
    n, n_a = loop.n_samples, loop.n_params
    pad = 8
    u, y0, ym, e, ufb = (np.zeros(n + pad) for _ in range(5))
    theta, P = np.zeros(n_a), 1e3 * np.eye(n_a)
    limit = np.trace(P)
    rs, rb = loop.r_shaped, loop.r_basis
    z = np.stack([_filtered(rs, row) for row in g], axis=1)
    thetas = np.empty((n, n_a))
    for k in range(n):
        m = k + pad
        y0[m] = sum(p.num[i] * u[m - i] for i in range(1, p.num.size)) - sum(
            p.den[i] * y0[m - i] for i in range(1, p.den.size))  # fmt: skip
        ym[m] = y0[m] + res.v[k]
        e[m] = rs[k] - ym[m]
        ufb[m] = sum(c.num[i] * e[m - i] for i in range(c.num.size)) - sum(
            c.den[i] * ufb[m - i] for i in range(1, c.den.size))  # fmt: skip
        phi = np.array([sum(row[i] * ym[m - i] for i in range(row.size)) for row in g])
        ubar = sum(shaper[i] * u[m - i] for i in range(1, shaper.size))
        theta, P = recursive_iv_update(theta, P, phi, z[k], ubar, 0.999, limit)
        thetas[k] = theta
        u[m] = ufb[m] + theta @ rb[k]
    np.testing.assert_allclose(thetas, res.theta, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(u[pad:], res.u, rtol=1e-9, atol=1e-9 * np.abs(res.u).max())


# ---------------------------------------------------------------- Monte Carlo against theory
def _sweep(tmp_path, name, levels, realizations, *overrides):
    cfg = load_config(PAPER, ["tasks=2", *overrides])
    exp = build_experiment(cfg)
    loop = prepare(exp)
    plan = make_plan(exp, dump_config(cfg), np.asarray(levels), realizations, loop.n_samples,
                     None)  # fmt: skip
    return run_sweep(plan, tmp_path / f"{name}.h5")


@pytest.mark.parametrize("loop_kind", ["closed loop", "open loop"])
@pytest.mark.parametrize("mode", ["batch", "online"])
def test_iv_is_unbiased_where_least_squares_is_not(tmp_path, mode, loop_kind):
    extra = OPEN_LOOP if loop_kind == "open loop" else ()
    levels = [3e-13, 1e-12]
    R = 128
    ls = _sweep(tmp_path, "ls", levels, R, f"estimator={{mode: {mode}}}", *extra)
    iv = _sweep(tmp_path, "iv", levels, R, f"estimator={{mode: {mode}, method: iv}}", *extra)
    theta0 = iv.loop.feedforward.theta_true.theta[0]
    ls_bias = ls.statistics.mean[..., 0] / theta0 - 1
    print(f"{mode}, {loop_kind}: LS relative bias {ls_bias.ravel()}")
    assert np.all(ls_bias < -0.05)  # least squares visibly biased (more than 5 %)
    # the IV mean lies within the 99.7 % interval of the mean around theta0 (2.968 SE)
    z = (iv.statistics.mean[..., 0] - theta0) / iv.statistics.standard_error[..., 0]
    print(f"IV mean {iv.statistics.mean[..., 0].ravel()}, z {z.ravel()}")
    assert np.all(np.abs(z) < 2.968), z


@pytest.mark.parametrize("instrument", ["reference", "delayed"])
def test_batch_iv_spread_agrees_with_its_first_order_theory(tmp_path, instrument):
    est = "{mode: batch, method: iv" + (", " + DELAYED if instrument == "delayed" else "") + "}"
    R = 200
    out = _sweep(tmp_path, instrument, [1e-13, 1e-12], R, f"estimator={est}")
    sd, theory = out.statistics.std[..., 0], out.theory_std[..., 0]
    # sampling error of a standard deviation: sd / sqrt(2 (R - 1)); allow three of them
    tolerance = 3.0 * theory / np.sqrt(2 * (R - 1))
    print(f"{instrument}: MC sd {sd.ravel()}, theory {theory.ravel()}")
    assert np.all(np.abs(sd - theory) < tolerance), (sd, theory)
    z = (out.statistics.mean[..., 0] - 2.0) / out.statistics.standard_error[..., 0]
    assert np.all(np.abs(z) < 2.968), z  # and unbiased, the delayed instrument too


def test_batch_ls_spread_agrees_with_its_theory(tmp_path):
    # second-order (errors-in-variables) term dominates: docs/theory.md §4
    R = 200
    out = _sweep(tmp_path, "ls", [1e-14, 1e-13], R, "estimator={mode: batch}")
    sd, theory = out.statistics.std[..., 0], out.theory_std[..., 0]
    tolerance = 3.0 * theory / np.sqrt(2 * (R - 1))
    print(f"LS: MC sd {sd.ravel()}, theory {theory.ravel()}")
    assert np.all(np.abs(sd - theory) < tolerance), (sd, theory)


# ---------------------------------------------------------------- bad input, through the CLI
@pytest.mark.parametrize(
    ("estimator", "message"),
    [
        ("{mode: batch, method: iv, instrument: {kind: delayed, delay: 2}}",
         "estimator.instrument.delay: must be at least 3"),
        ("{mode: online, method: iv, instrument: {kind: delayed, delay: 0}}",
         "estimator.instrument.delay: Input should be greater than or equal to 1"),
        ("{mode: batch, method: iv, instrument: {kind: oracle}}",
         "estimator.instrument: Input tag 'oracle'"),
        ("{mode: batch, instrument: {kind: reference}}",
         "estimator.instrument: is only used with method iv"),
        ("{mode: online, method: iv, initial_window: -1}",
         "estimator.initial_window: Input should be greater than or equal to 0"),
        ("{mode: none, method: iv}", "estimator.method: is not a setting of mode 'none'"),
        ("{mode: batch, method: ivs}", "estimator.method: Input should be 'ls', 'iv' or 'oe'"),
    ],
)  # fmt: skip
def test_bad_iv_input_exits_2(tmp_path, estimator, message):
    for command in (["run", str(PAPER), "-o", str(tmp_path / "o.h5")],
                    ["sweep", "noise", str(PAPER), "--levels", "1e-13", "--realizations", "4",
                     "-o", str(tmp_path / "s.h5")]):  # fmt: skip
        res = runner.invoke(app, [*command, "--set", f"estimator={estimator}"])
        assert res.exit_code == 2, res.output
        assert message in res.output, res.output
        assert "Traceback" not in res.output
    assert not (tmp_path / "o.h5").exists()


def test_delay_refusal_names_the_smallest_valid_delay(tmp_path):
    res = runner.invoke(app, ["validate", str(PAPER), "--set", "feedforward.basis=[snap]",
                              "--set", "estimator={mode: batch, method: iv, instrument: "
                              "{kind: delayed, delay: 4}}"])  # fmt: skip
    assert res.exit_code == 2
    assert "the smallest valid delay is 5" in res.output


def test_run_stores_the_instrument_and_the_method(tmp_path):
    import h5py
    import yaml

    out = tmp_path / "iv.h5"
    res = runner.invoke(app, ["run", str(PAPER), "-o", str(out), "--set", "tasks=2",
                              "--set", ONLINE_IV, "--set", "noise.variance=1e-13"])  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "instrumental variables" in res.output  # the terminal table names the method
    with h5py.File(out) as f:
        assert f["signals/instrument"].shape == (f["signals/t"].size, 1)
        cfg = yaml.safe_load(f.attrs["config"])
        assert cfg["estimator"]["method"] == "iv"
        assert cfg["estimator"]["instrument"] == {"kind": "reference"}


def test_recursive_iv_can_hold_through_dwells_too():
    # estimator.update: moving gates the RIV step like the RLS one (theta and P held where
    # Psi(q) r = 0); with lambda = 0.99 both variants stay unbiased, the held one in dwells
    loop = prepare(paper_experiment("estimator={mode: online, method: iv, update: moving}",
                                    "noise.variance=1e-13", "tasks=3",
                                    "estimator.forgetting=0.99"))  # fmt: skip
    res = simulate(loop)
    np.testing.assert_allclose(res.tasks.theta[:, 0], 2.0, rtol=1e-3)
    still = ~np.any(loop.r_basis != 0.0, axis=1)
    still[0] = False
    held = np.nonzero(still)[0]
    np.testing.assert_array_equal(res.theta[held], res.theta[held - 1])


def test_recursive_iv_initial_window_starts_from_the_windows_iv_estimate():
    # without a window the paper's online IV swings to ~1900 kg in its first 20 ms (P0 = p0 I
    # from theta_init = 0); with one, theta is held for the window and then starts from the
    # window's own IV estimate (Z^T Phi)^-1 Z^T Ubar with P = (Z^T Phi)^-1, like RLS's
    window = 200
    loop = prepare(paper_experiment(ONLINE_IV, "tasks=1", "noise.variance=1e-13",
                                    f"estimator.initial_window={window}"))  # fmt: skip
    res = simulate(loop)
    np.testing.assert_array_equal(res.theta[: window - 1, 0], 0.0)  # held at theta_init
    z, phi, ubar = res.instrument[:window], res.phi[:window], res.ubar[:window]
    oracle = np.linalg.solve(z.T @ phi, z.T @ ubar)  # independent: numpy's LAPACK solve
    np.testing.assert_allclose(res.theta[window - 1], oracle, rtol=1e-9)
    np.testing.assert_allclose(res.covariance_diagonal[window - 1],
                               np.diag(np.linalg.inv(z.T @ phi)), rtol=1e-9)  # fmt: skip
    assert abs(res.tasks.theta[0, 0] - 2.0) < 1e-3
