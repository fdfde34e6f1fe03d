"""The output-error estimator and the Cramer-Rao bound (docs/theory.md §8): the bound against
finite differences of a plain simulation written here, the compiled fit against its plain
twin, known truth at 1-50 kHz, and Monte Carlo against the bound."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.signal import lfilter, lfiltic

import ffopt
from ffopt.estimators import output_error_fit
from ffopt.kernel.output_error import fit_lanes
from ffopt.simulation import prepare, simulate
from ffopt.theory import cramer_rao_std, in_use_after
from tests.conftest import paper_experiment

BATCH_OE = "estimator={mode: batch, method: oe}"
MASS_DAMPER = (
    "plant={kind: transfer_function, num: [1.0], den: [2.0, 5.0, 0.0]}",
    "feedforward.basis=[velocity, acceleration]",
    "feedforward.theta_init=[0.0, 0.0]",
)
CASES = [(), MASS_DAMPER]
IDS = ["paper", "mass-damper"]


def _plain_model_output(theta, past, x, basis):
    """``A(q) y = x`` by scipy's lfilter in q^-1 (A = basis^T theta), from the outputs before
    the task ``past`` = y(-n) .. y(-1): an implementation independent of ffopt's."""
    a = basis.T @ theta
    b, a = [1.0 / a[0]], a / a[0]  # as lfilter normalises (scipy 1.11's lfiltic did not)
    zi = lfiltic(b, a, y=past[::-1])
    return lfilter(b, a, x, zi=zi)[0]


RICH_BASIS = (
    "feedforward.basis=[velocity, acceleration, jerk, snap]",
    "feedforward.theta_init=[0.0, 0.0, 0.0, 0.0]",
)  # a model order the data do not fix


MOVES = (
    "reference={kind: point_to_point, dwell: 0.7, limits: {velocity: 0.5, acceleration: "
    "10.0, jerk: 500.0, snap: 5.0e4}, moves: [{distance: 0.1}, {distance: -0.1, dwell: "
    "0.3}, {distance: 0.05}]}",
)  # three task lengths: solved in three stacks


@pytest.mark.parametrize("case", [*CASES, RICH_BASIS, ("sample_time=1e-4",), MOVES],
                         ids=[*IDS, "basis-richer-than-the-plant", "10-kHz", "moves"])  # fmt: skip
def test_the_bound_of_tasks_solved_together_equals_task_by_task_bit_for_bit(case):
    from ffopt.theory.bound import task_jacobians, theta_information_inverse

    loop = prepare(paper_experiment("estimator={mode: batch}", *case, "tasks=6"))
    in_use = in_use_after(loop, np.tile(loop.feedforward.theta_true.theta, (6, 1)))
    bound = cramer_rao_std(loop, 1e-13, in_use)
    one_by_one = np.empty_like(bound)
    for j, jac in enumerate(task_jacobians(loop, in_use)):  # the plain per-task twin
        with np.errstate(all="ignore"):
            one_by_one[j] = np.sqrt(1e-13 * np.diag(theta_information_inverse(jac, loop.n_params)))
    np.testing.assert_array_equal(bound, one_by_one)
    assert np.all(np.isfinite(bound))


@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_bound_equals_finite_differences_of_a_plain_simulation(case):
    """Fisher information from central differences of lfilter's output with respect to theta
    and the outputs before each task (another parameterisation of the initial state: the
    bound on theta does not depend on it) along the noise-free loop."""
    loop = prepare(paper_experiment("estimator={mode: batch, method: ls}", *case, "tasks=3"))
    clean = simulate(loop)  # noise-free: LS recovers theta0 after the first task
    variance = 1e-13
    bound = cramer_rao_std(loop, variance, in_use_after(loop, clean.tasks.theta))
    ff = loop.feedforward
    theta0, basis = ff.theta_true.theta, ff.basis
    n = basis.shape[1] - 1
    x = lfilter(ff.shaper, [1.0], clean.u)  # B(q) u, from the run's own input
    y0 = np.concatenate([np.zeros(n), clean.y0])
    starts = loop.reference.task_starts
    for j in range(loop.reference.n_tasks):
        lo, hi = int(starts[j]), int(starts[j + 1])
        past = y0[lo : lo + n]  # y(lo - n) .. y(lo - 1)
        params = np.concatenate([theta0, past])

        def output(p, lo=lo, hi=hi):
            return _plain_model_output(p[: theta0.size], p[theta0.size :], x[lo:hi], basis)

        # the plain model reproduces the loop's output: to 1e-10 m of 0.1 m, lfilter's q^-1
        # recursion rounding with poles at z = 1 (ffopt's difference form holds 3e-16)
        np.testing.assert_allclose(output(params), clean.y0[lo:hi], rtol=0, atol=1e-10)
        jac = np.empty((hi - lo, params.size))
        for i in range(params.size):
            # the output is linear in the past outputs (any step is exact there: a large one
            # keeps lfilter's rounding out), smooth in theta: a relative step of 1e-4 leaves
            # truncation (h^2) and lfilter's rounding (1e-12 / h) both near 1e-8
            h = 1e-4 * abs(params[i]) if i < theta0.size else 1e-2
            up, down = params.copy(), params.copy()
            up[i] += h
            down[i] -= h
            jac[:, i] = (output(up) - output(down)) / (2 * h)
        # (J^T J)^-1 through the SVD of the column-scaled J: the columns (theta, outputs) differ
        # by orders of magnitude and J^T J would square that
        scale = np.linalg.norm(jac, axis=0)
        _, sv, vt = np.linalg.svd(jac / scale, full_matrices=False)
        cov = variance * ((vt.T / sv**2) @ vt) / np.outer(scale, scale)
        np.testing.assert_allclose(bound[j], np.sqrt(np.diag(cov)[: theta0.size]), rtol=1e-6)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_compiled_fit_equals_its_plain_twin(seed):
    """fit_lanes (every lane at once) and output_error_fit (numpy, one record) on three lanes
    of one task's data with different noise, from a start 1 % off."""
    loop = prepare(paper_experiment(BATCH_OE, *MASS_DAMPER, "tasks=2", "noise.variance=1e-12"))
    res = simulate(loop)
    ff = loop.feedforward
    gw, theta0 = ff.difference_basis, ff.theta_true.theta
    n = gw.shape[1] - 1
    lo, hi = (int(v) for v in loop.reference.task_starts[1:3])
    x = lfilter(ff.shaper, [1.0], res.u)[lo:hi]
    rng = np.random.default_rng(seed)
    lanes = 3
    y_m = res.y0[lo - n : hi, None] + 1e-6 * rng.standard_normal((hi - lo + n, lanes))
    start = theta0 * (1 + 0.01 * rng.standard_normal((lanes, theta0.size)))
    theta = np.ascontiguousarray(start.T)
    converged = np.zeros(lanes, dtype=np.bool_)
    x_lanes = np.zeros((hi - lo + n, lanes))
    x_lanes[n:] = x[:, None]
    fit_lanes(gw, theta, x_lanes, np.ascontiguousarray(y_m), n, hi - lo, 20, converged)
    assert converged.all()
    for r in range(lanes):
        twin, ok = output_error_fit(gw, start[r], x, y_m[n:, r], y_m[:n, r])
        assert ok
        np.testing.assert_allclose(theta[:, r], twin, rtol=1e-10)
        assert np.max(np.abs(twin / theta0 - 1)) < 1e-4  # within the noise of the truth


@pytest.mark.parametrize("sample_time", [1e-3, 1e-4, 2e-5], ids=["1kHz", "10kHz", "50kHz"])
@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_noise_free_output_error_recovers_theta0(case, sample_time):
    """Known truth: without noise every task's OE estimate is theta0 (the first from
    theta_init 0, with no feedforward) at the sample rates users run."""
    loop = prepare(paper_experiment(BATCH_OE, *case, "tasks=2", f"sample_time={sample_time}"))
    res = simulate(loop)
    theta0 = loop.feedforward.theta_true.theta
    assert not res.tasks.flags.any()
    np.testing.assert_allclose(res.tasks.theta, np.tile(theta0, (2, 1)), rtol=1e-9)


def _monte_carlo(tmp_path, mode: str, case: tuple):
    """300 realizations of OE (``mode``) on the paper case or the mass-damper, 3 tasks, at
    1e-15, 1e-13, 1e-12."""
    overrides = {"tasks": 3, "estimator": {"mode": mode, "method": "oe"}}
    if case:
        overrides.update({"plant": {"kind": "transfer_function", "num": [1.0],
                                    "den": [2.0, 5.0, 0.0]},
                          "feedforward.basis": ["velocity", "acceleration"],
                          "feedforward.theta_init": [0.0, 0.0]})  # fmt: skip
    return ffopt.sweep_noise(ffopt.example("paper"), [1e-15, 1e-13, 1e-12], realizations=300,
                             overrides=overrides, out=tmp_path / f"{mode}.h5")  # fmt: skip


@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_output_error_is_unbiased_and_reaches_the_bound(tmp_path, case):
    """Monte Carlo, closed loop, 1e-15 .. 1e-12, tasks 2 and 3: the mean within 3.5 standard
    errors of theta0 and the spread within [0.85, 1.2] x the Cramer-Rao bound (the sample
    standard deviation of 300 realizations is itself uncertain by about 4 %)."""
    sweep = _monte_carlo(tmp_path, "batch", case)
    theta0 = sweep.theta_true
    later = slice(1, None)
    error = np.abs(sweep.mean[:, later] - theta0)
    assert np.all(error <= 3.5 * sweep.standard_error[:, later])
    ratio = sweep.std[:, later] / sweep.crb_std[:, later]
    assert np.all((ratio > 0.85) & (ratio < 1.2)), ratio
    np.testing.assert_allclose(sweep.efficiency, sweep.std / sweep.crb_std, rtol=1e-12)
    again = ffopt.read(sweep.path)  # stored, and read back as written
    np.testing.assert_array_equal(again.crb_std, sweep.crb_std)


def test_a_run_stores_the_bound_of_each_task(tmp_path):
    run = ffopt.simulate(ffopt.example("paper"), {"tasks": 2, "noise.variance": 1e-13,
                         "estimator": {"mode": "batch", "method": "oe"}},
                         out=tmp_path / "run.h5")  # fmt: skip
    stored = ffopt.read(tmp_path / "run.h5")
    assert stored.tasks.crb_std.shape == (2, 1)
    # task 2 with theta in use near theta0: the bound of the paper's case at 1e-13
    # (9.49e-7 kg, independent finite differences above)
    np.testing.assert_allclose(stored.tasks.crb_std[1], 9.486e-7, rtol=1e-3)
    assert run.tasks.crb_std is not None


# ---------------------------------------------------------------- online output error
ONLINE_OE = "estimator={mode: online, method: oe}"


@pytest.mark.parametrize("forgetting", [1.0, 0.999])
def test_compiled_online_step_equals_its_plain_twin(forgetting):
    """oe_rpem_step (every lane, in place) and recursive_oe_update (numpy) over 500 samples of
    the mass-damper's data on two lanes with different noise, from a state and covariance
    near the truth."""
    from ffopt.estimators import recursive_oe_update
    from ffopt.estimators.recursive_oe import oe_rpem_step

    loop = prepare(paper_experiment("estimator={mode: none}", *MASS_DAMPER, "tasks=1",
                                    "feedforward.theta_init=[5.0, 2.0]"))  # fmt: skip
    res = simulate(loop)
    ff = loop.feedforward
    gw, theta0 = ff.difference_basis, ff.theta_true.theta
    n_a, n = gw.shape[0], gw.shape[1] - 1
    x_in = lfilter(ff.shaper, [1.0], res.u)
    rng = np.random.default_rng(7)
    lanes, steps = 2, 500
    y_m = res.y0[:steps, None] + 1e-6 * rng.standard_normal((steps, lanes))
    P0 = np.diag([1e-2, 1e-4, 1e-12, 1e-14])
    theta = np.tile((theta0 * 1.001)[:, None], (1, lanes))
    x = np.zeros((n, lanes))
    P = np.repeat(P0[:, :, None], lanes, axis=2)
    twins = [(theta[:, r].copy(), x[:, r].copy(), P0.copy()) for r in range(lanes)]
    work = [np.zeros((n_a + n, n_a + n, lanes)), np.zeros((n + 1, lanes)),
            np.zeros((n_a + n, lanes)), np.zeros((4, lanes))]  # fmt: skip
    limit = np.full(lanes, np.inf)
    for k in range(steps):
        ubar = np.full(lanes, x_in[k])
        oe_rpem_step(lanes, n_a, n, theta, x, P, ubar, y_m, k, gw, 1.0, forgetting,
                     1.0 / forgetting, limit, *work, np.ones(lanes, dtype=np.bool_))  # fmt: skip
        twins = [recursive_oe_update(*twins[r], x_in[k], y_m[k, r], gw, forgetting)
                 for r in range(lanes)]  # fmt: skip
    for r in range(lanes):
        np.testing.assert_allclose(theta[:, r], twins[r][0], rtol=1e-12)
        np.testing.assert_allclose(x[:, r], twins[r][1], rtol=1e-10, atol=1e-15)
        np.testing.assert_allclose(P[:, :, r], twins[r][2], rtol=1e-8, atol=1e-20)


@pytest.mark.parametrize("sample_time", [1e-3, 1e-4], ids=["1kHz", "10kHz"])
@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_noise_free_online_output_error_recovers_theta0(case, sample_time):
    """Known truth: from theta_init 0 (no model at all), after the first task's window the
    recursion holds theta0 at every sample."""
    loop = prepare(paper_experiment(ONLINE_OE, *case, "tasks=3", f"sample_time={sample_time}"))
    res = simulate(loop)
    theta0 = loop.feedforward.theta_true.theta
    assert not res.tasks.flags.any()
    np.testing.assert_allclose(res.tasks.theta, np.tile(theta0, (3, 1)), rtol=1e-9)
    after = res.signals["theta"][loop.reference.task_starts[1] + 1 :]
    np.testing.assert_allclose(after, np.broadcast_to(theta0, after.shape), rtol=1e-9)


@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_online_output_error_is_unbiased(tmp_path, case):
    """Monte Carlo, closed loop, 1e-15 .. 1e-12: the online estimate at the end of tasks 2 and
    3 within 3.5 standard errors of theta0, and its spread below the first task's bound (it
    has used more than one task's data)."""
    sweep = _monte_carlo(tmp_path, "online", case)
    later = slice(1, None)
    error = np.abs(sweep.mean[:, later] - sweep.theta_true)
    assert np.all(error <= 3.5 * sweep.standard_error[:, later])
    assert np.all(sweep.std[:, later] < sweep.crb_std[:, :1])


@settings(max_examples=8, deadline=None)
@given(mass=st.floats(0.5, 20.0), damping=st.one_of(st.just(0.0), st.floats(0.01, 50.0)),
       sample_time=st.sampled_from([1e-3, 2e-4, 1e-4, 2e-5]), online=st.booleans())  # fmt: skip
def test_noise_free_output_error_recovers_any_mass_damper(mass, damping, sample_time, online):
    """Property: for any mass-damper 1/(m s^2 + c s) with the basis [velocity, acceleration]
    at 1-50 kHz, batch and online OE recover theta0 without noise."""
    mode = "online" if online else "batch"
    loop = prepare(paper_experiment(f"estimator={{mode: {mode}, method: oe}}", *MASS_DAMPER,
                                    f"plant.den=[{mass!r}, {damping!r}, 0.0]", "tasks=2",
                                    f"sample_time={sample_time!r}"))  # fmt: skip
    res = simulate(loop)
    theta0 = loop.feedforward.theta_true.theta
    scale = np.abs(theta0).max()  # the damping may be 0: compare on the parameters' scale
    np.testing.assert_allclose(res.tasks.theta[-1], theta0, rtol=0, atol=1e-9 * scale)


def test_where_the_basis_does_not_span_the_plant_the_sandwich_spread_holds_and_is_no_bound(
    tmp_path,
):
    """A mass-damper with the acceleration basis alone (no velocity term): the output-error
    model is wrong, so no bound is stored (NaN) and a note says the theory is a sandwich
    spread around the noise-free best fit (1.565 / 1.501 kg, the damping's share absorbed;
    the mass is 2 kg).  Monte Carlo, 300 realizations, 1e-14 .. 1e-12, tasks 1-3: the mean
    within 3.5 standard errors of that fit, the spread within [0.85, 1.2] x the sandwich."""
    overrides = {
        "tasks": 3,
        "estimator": {"mode": "batch", "method": "oe"},
        "plant": {"kind": "transfer_function", "num": [1.0], "den": [2.0, 5.0, 0.0]},
    }
    with pytest.warns(UserWarning, match="not a bound"):
        sweep = ffopt.sweep_noise(ffopt.example("paper"), [1e-14, 1e-13, 1e-12],
                                  realizations=300, overrides=overrides,
                                  out=tmp_path / "f.h5")  # fmt: skip
    assert np.all(np.isnan(sweep.crb_std))
    # the theory's fit and the noise-free run's are the same best fit, each converged to
    # far below the spread (1e-8 against 3e-7 kg at 1e-14)
    assert np.all(np.abs(sweep.theory - sweep.theta_noise_free) < 0.1 * sweep.theory_std)
    assert np.all(np.abs(sweep.mean - sweep.theory) <= 3.5 * sweep.standard_error)
    ratio = sweep.std / sweep.theory_std
    assert np.all((ratio > 0.85) & (ratio < 1.2)), ratio
