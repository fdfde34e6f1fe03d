"""The closed loop against python-control (docs/theory.md §5) and the paper's claims."""

from __future__ import annotations

import control as ct
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ffopt.estimators import BatchLeastSquares, NoEstimator, RecursiveLeastSquares, least_squares
from ffopt.feedforward import DifferenceBasis, PolynomialBasis
from ffopt.reference import Limits, Move, PointToPointSequence
from ffopt.simulation import Experiment, noise_signal, prepare, simulate
from ffopt.systems import (
    ContinuousTransferFunction,
    DiscreteTransferFunction,
    NoFeedback,
    RigidBodyMass,
)
from tests.conftest import paper_experiment

TS = 1e-3
C38 = ContinuousTransferFunction((1.9e8, 1.9e8 * 15.71), (1.0, 1.3e4, 3.2e6), "tustin")
LIMITS = Limits(0.5, 10.0, 500.0, 5e4)

#: the paper's prior P0 = p0 I, which the ridge oracles below are written for (the default
#: prior "scaled" is P0 = p0 diag(1/rms^2): docs/theory.md §1b)
PAPER_PRIOR = "estimator.prior=identity"


def experiment(plant, feedback, basis, theta, estimator=None, variance=0.0, tasks=3, shaper=None):
    return Experiment(
        name="t",
        seed=7,
        sample_time=TS,
        plant=plant,
        feedback=feedback,
        basis=tuple(basis),
        shaper=shaper or "plant_numerator",
        theta_init=tuple(theta),
        reference=PointToPointSequence((Move(0.1, LIMITS, 0.2),), tasks),
        noise_variance=variance,
        estimator=estimator or NoEstimator(),
    )


def python_control_loop(loop, noise, u_ff):
    """Independent simulation: ct.interconnect + ct.forced_response (docs/theory.md §5)."""
    p, c = loop.discrete_plant, loop.discrete_feedback
    n = max(p.num.size, p.den.size)
    plant = ct.tf(np.pad(p.num, (0, n - p.num.size)), np.pad(p.den, (0, n - p.den.size)), TS,
                  inputs="u", outputs="y0")  # fmt: skip
    m = max(c.num.size, c.den.size)
    ctrl = ct.tf(np.pad(c.num, (0, m - c.num.size)), np.pad(c.den, (0, m - c.den.size)), TS,
                 inputs="e", outputs="ufb")  # fmt: skip
    sum_e = ct.summing_junction(inputs=["rs", "-y0", "-v"], output="e")
    sum_u = ct.summing_junction(inputs=["ufb", "uff"], output="u")
    cl = ct.interconnect(
        [ct.tf2ss(plant), ct.tf2ss(ctrl), sum_e, sum_u],
        inplist=["rs", "v", "uff"],
        outlist=["y0", "u"],
    )
    t = np.arange(loop.n_samples) * TS
    resp = ct.forced_response(cl, T=t, U=np.vstack([loop.r_shaped, noise, u_ff]))
    return resp.outputs[0], resp.outputs[1]


CASES = {
    "paper loop": (RigidBodyMass(2.0), C38, [DifferenceBasis("acceleration", 2)], [1.7]),
    "mass-damper, zoh": (
        ContinuousTransferFunction((1.0,), (1.5, 20.0, 0.0), "zoh"),
        C38,
        [DifferenceBasis("acceleration", 2), DifferenceBasis("velocity", 1)],
        [1.2, 15.0],
    ),
    "discrete plant, lead-lag controller": (
        DiscreteTransferFunction((0.0, 2e-7, 1.8e-7), (1.0, -1.9, 0.9)),
        DiscreteTransferFunction((3000.0, -2900.0), (1.0, -0.6)),
        [DifferenceBasis("acceleration", 2), PolynomialBasis("custom", (0.0, 1.0, -1.0))],
        [0.5, 3.0],
    ),
}


@pytest.mark.parametrize("case", list(CASES))
def test_closed_loop_agrees_with_python_control(case):
    plant, feedback, basis, theta = CASES[case]
    loop = prepare(experiment(plant, feedback, basis, theta))
    noise = noise_signal(1e-12, loop.n_samples, 3)
    ours = simulate(loop, noise=noise)
    y0, u = python_control_loop(loop, noise, ours.u_ff)
    np.testing.assert_allclose(ours.u_ff, loop.r_basis @ np.asarray(theta), rtol=1e-14)
    scale_y, scale_u = np.max(np.abs(y0)), np.max(np.abs(u))
    np.testing.assert_allclose(ours.y0, y0, rtol=0, atol=1e-10 * scale_y)
    np.testing.assert_allclose(ours.u, u, rtol=0, atol=1e-10 * scale_u)


def test_open_loop_is_the_plant_driven_by_feedforward():
    loop = prepare(experiment(RigidBodyMass(2.0), NoFeedback(), [DifferenceBasis("a", 2)], [2.0]))
    res = simulate(loop)
    assert loop.margins is None
    np.testing.assert_array_equal(res.u_fb, 0.0)
    # exact feedforward in open loop: y0 follows the shaped reference (eq. 4)
    np.testing.assert_allclose(res.y0, res.r_shaped, atol=1e-13)


@settings(max_examples=25, deadline=None)
@given(
    mass=st.floats(0.2, 20.0),
    damping=st.floats(0.0, 50.0),
    gain=st.floats(0.3, 3.0),
    theta_scale=st.floats(0.0, 2.0),
)
def test_loop_agrees_with_python_control_over_random_plants(mass, damping, gain, theta_scale):
    plant = ContinuousTransferFunction((1.0,), (mass, damping, 0.0), "zoh")
    num = (gain * mass * 1e8, gain * mass * 1e8 * 15.71)
    fb = ContinuousTransferFunction(num, (1.0, 1.3e4, 3.2e6), "tustin")
    basis = [DifferenceBasis("acceleration", 2), DifferenceBasis("velocity", 1)]
    try:
        loop = prepare(experiment(plant, fb, basis, [theta_scale * mass, damping], tasks=1))
    except Exception as exc:  # an unstable random loop is rejected before simulation
        assert "unstable" in str(exc)
        return
    noise = noise_signal(1e-12, loop.n_samples, 5)
    ours = simulate(loop, noise=noise)
    y0, _ = python_control_loop(loop, noise, ours.u_ff)
    np.testing.assert_allclose(ours.y0, y0, rtol=0, atol=1e-9 * np.max(np.abs(y0)))


# ------------------------------------------------------------------ paper claims (Section IV)
def test_noise_free_online_reaches_theta0_within_first_task_and_error_vanishes():
    loop = prepare(paper_experiment(PAPER_PRIOR))
    res = simulate(loop)
    theta0 = loop.feedforward.theta_true.theta
    assert loop.feedforward.theta_true.exact
    np.testing.assert_allclose(theta0, [2.0], rtol=1e-14)  # m0 = 2 (eq. 37)
    first = res.task_index == 0
    rel = np.abs(res.theta[first, 0] - 2.0) / 2.0
    k = int(np.argmax(rel < 1e-6))
    assert rel[k] < 1e-6 and k < first.sum() // 2  # within a fraction of the first task
    assert np.all(rel[k:] < 1e-6)  # and stays there
    # Corollary 1 / eq. (4): the positioning error vanishes once theta = theta0
    peak_first = np.max(np.abs(res.error[first]))
    later = np.max(np.abs(res.error[res.task_index >= 1]))
    # what is left is proportional to theta - theta0 (~1e-8 relative with the ridge prior of
    # p0 = 1e3): 1e-9 m against the 7.6e-5 m of the first task
    assert later < 2e-5 * peak_first
    assert np.all(np.diff(res.tasks.rms_error) < 0)  # keeps shrinking


def test_noise_free_batch_is_exact_after_the_first_task():
    loop = prepare(paper_experiment("estimator.mode=batch"))
    res = simulate(loop)
    np.testing.assert_allclose(res.tasks.theta[:, 0], 2.0, rtol=1e-10)
    # during task 1 the feedforward is theta_init = 0; from task 2 on it is exact
    assert np.all(res.theta[res.task_index == 0, 0] == 0.0)
    assert res.tasks.rms_error[0] > 1e-3
    assert np.all(res.tasks.rms_error[2:] < 1e-12)
    # the kernel's normal equations agree with an lstsq oracle on the stored phi, ubar
    first = res.task_index == 0
    np.testing.assert_allclose(
        least_squares(res.phi[first], res.ubar[first]), res.tasks.theta[0], rtol=1e-9
    )


def test_noise_biases_the_estimate_towards_zero():
    # paper Section IV.C: with sigma_v^2 = 1e-13 the estimate does not converge to theta0 but
    # to a value biased towards zero.  Expected: the errors-in-variables estimate of
    # docs/theory.md §3, 1 - 6 sigma^2 N / (Ts^4 sum phi0^2) relative, with phi0 from the
    # noise-free run (the closed-loop correction is small here); an estimator stuck at
    # theta_init = 0, or one ignoring the noise, fails it
    clean = simulate(prepare(paper_experiment()))
    res = simulate(prepare(paper_experiment("noise.variance=1e-13")))
    n = res.t.size
    attenuation = 1 - 6 * 1e-13 * n / (1e-3**4 * np.sum(clean.phi[:, 0] ** 2))
    assert attenuation == pytest.approx(0.93, abs=0.01)
    np.testing.assert_allclose(res.tasks.theta[-1, 0], 2.0 * attenuation, rtol=0.01)
    assert np.all(res.tasks.theta[1:, 0] > 1.5)  # it learned: far from theta_init = 0


def test_online_initial_window_starts_from_the_window_least_squares():
    loop = prepare(paper_experiment("estimator.initial_window=50"))
    res = simulate(loop)
    # phi is zero until the reference starts to bend the output: the window closes once
    # Phi^T Phi is non-singular, and from there on theta is the least-squares estimate
    moving = np.nonzero(res.theta[:, 0] != 0.0)[0][0]
    assert moving >= 49
    np.testing.assert_allclose(res.theta[moving:, 0], 2.0, rtol=1e-9)
    assert res.covariance_diagonal[moving, 0] == pytest.approx(
        1 / np.sum(res.phi[: moving + 1, 0] ** 2), rel=1e-9
    )


def _regressors_from_signals(loop, res):
    """phi = Psi(q) y_m and ubar = B(q) u built here from the measured output and the input
    (not the kernel's own traces: a regressor built from y0 would fail against these)."""
    g, shaper = loop.feedforward.basis, loop.feedforward.shaper
    phi = np.stack([np.convolve(res.y_m, row)[: res.y_m.size] for row in g], axis=1)
    ubar = np.convolve(res.u, shaper)[: res.u.size]
    return phi, ubar


def _assert_same_regressors(loop, res, phi):
    """The kernel's phi equals ours up to the rounding of the filter sums: 8 eps sum_i
    |g_i y_m(k - i)| (differences of nearly equal positions cancel many digits)."""
    g = loop.feedforward.basis
    bound = np.stack([np.convolve(np.abs(res.y_m), np.abs(row))[: res.y_m.size] for row in g],
                     axis=1) * 8 * np.finfo(float).eps  # fmt: skip
    assert np.all(np.abs(res.phi - phi) <= bound + 1e-300)


def test_online_rls_in_loop_equals_recursive_oracle_on_the_recorded_data():
    loop = prepare(paper_experiment("noise.variance=1e-13", PAPER_PRIOR))
    res = simulate(loop)
    from ffopt.estimators import rls_update

    phi, ubar = _regressors_from_signals(loop, res)
    _assert_same_regressors(loop, res, phi)
    theta, P = np.zeros(1), 1e3 * np.eye(1)
    for k in range(phi.shape[0]):
        theta, P = rls_update(theta, P, phi[k], ubar[k])
    np.testing.assert_allclose(theta, res.theta[-1], rtol=1e-9)


def test_batch_singular_task_keeps_previous_estimate():
    exp = experiment(RigidBodyMass(2.0), C38, [DifferenceBasis("a", 2)], [1.0],
                     estimator=BatchLeastSquares())  # fmt: skip
    exp = Experiment(**{**exp.__dict__, "reference": PointToPointSequence(
        (Move(0.0, LIMITS, 0.2),), 2)})  # fmt: skip
    res = simulate(prepare(exp))
    np.testing.assert_array_equal(res.tasks.theta[:, 0], [1.0, 1.0])
    assert np.all(res.tasks.flags & 1)


def test_forgetting_converges_and_bounds_the_covariance():
    # beyond the paper: with lambda < 1 the estimate still converges and trace(P) <= trace(P0)
    exp = paper_experiment("estimator.forgetting=0.995")
    res = simulate(prepare(exp))
    np.testing.assert_allclose(res.tasks.theta[:, 0], 2.0, rtol=1e-6)
    assert np.all(res.covariance_diagonal <= 1e3 * (1 + 1e-12))


def test_forgetting_acts_in_the_loop():
    # with noise, lambda < 1 weights recent samples: P stays larger and the estimate moves
    # more; checked against the exponentially weighted LS oracle on regressors built here
    # (a kernel ignoring lambda would equal the lambda = 1 run and fail both)
    lam = 0.995
    one = simulate(prepare(paper_experiment("noise.variance=1e-13", "tasks=2", PAPER_PRIOR)))
    loop = prepare(paper_experiment("noise.variance=1e-13", "tasks=2", PAPER_PRIOR,
                                    f"estimator.forgetting={lam}"))  # fmt: skip
    res = simulate(loop)
    assert res.covariance_diagonal[-1, 0] > 10 * one.covariance_diagonal[-1, 0]
    phi, ubar = _regressors_from_signals(loop, res)
    # EWLS with prior: theta_k solves (lam^k / p0 + sum lam^(k-i) phi_i^2) theta =
    # lam^k theta_init / p0 + sum lam^(k-i) phi_i ubar_i, while trace(P) stays below its bound
    k = 300  # inside the first move, where P is far below its bound (inflation applies)
    assert np.all(res.covariance_diagonal[: k + 1, 0] * (1 / lam) <= 1e3)
    w = lam ** np.arange(k, -1, -1)
    oracle = np.sum(w * phi[: k + 1, 0] * ubar[: k + 1]) / (
        lam ** (k + 1) / 1e3 + np.sum(w * phi[: k + 1, 0] ** 2)
    )
    assert res.theta[k, 0] == pytest.approx(oracle, rel=1e-9)


def test_divergence_is_reported_with_sample_index():
    exp = experiment(RigidBodyMass(2.0), C38, [DifferenceBasis("a", 2)], [1e308])
    res = simulate(prepare(exp))
    assert res.failed_at is not None and 0 < res.failed_at < res.t.size


def test_rls_estimator_defaults():
    est = RecursiveLeastSquares()
    p0, lam, limit, window, _ = est.settings(2)
    np.testing.assert_array_equal(p0, 1e3 * np.eye(2))
    assert (lam, limit, window) == (1.0, np.inf, 0)
    assert RecursiveLeastSquares(forgetting=0.99).settings(2).covariance_limit == 2e3


@pytest.mark.parametrize(
    "overrides",
    [
        ("noise.variance=1e-13",),
        ("noise.variance=1e-13", "feedforward.basis=[acceleration, jerk]",
         "feedforward.theta_init=[1.0, 0.0]", "estimator.forgetting=0.999"),
    ],
)  # fmt: skip
def test_kernel_rls_equals_plain_function_replayed_on_its_data(overrides):
    # the kernel's written-out RLS step against ffopt.estimators.rls.rls_update (to 1e-12)
    from ffopt.estimators import rls_update

    loop = prepare(paper_experiment(*overrides))
    res = simulate(loop)
    from ffopt.estimators.base import regressor_rms

    p0, lam, limit, _, _ = loop.experiment.estimator.settings(
        loop.n_params, regressor_rms(loop.r_basis)
    )
    theta, P = loop.feedforward.theta_init.copy(), p0
    replay = np.empty_like(res.theta)
    phi, _ = _regressors_from_signals(loop, res)  # from y_m, not the kernel's traces
    _assert_same_regressors(loop, res, phi)
    for k in range(res.phi.shape[0]):
        theta, P = rls_update(theta, P, res.phi[k], res.ubar[k], lam, limit)
        replay[k] = theta
    # per component, relative to that component's scale over the run (the jerk parameter
    # converges to theta0 = 0, where a pointwise relative error means nothing).  The first
    # update of the two-parameter case is a near-singular downdate (cancellation ~1e6), so the
    # agreement rests on both doing the same arithmetic in the same order.
    scale = np.max(np.abs(replay), axis=0)
    assert np.max(np.abs(replay - res.theta) / scale) < 1e-12
    np.testing.assert_allclose(np.diag(P), res.covariance_diagonal[-1], rtol=1e-12)


@pytest.mark.parametrize("mode", ["online", "batch", "none"])
def test_lanes_are_independent_realizations_bit_for_bit(mode):
    from ffopt.simulation.run import run_lanes

    loop = prepare(paper_experiment(f"estimator.mode={mode}", "tasks=3"))
    n = loop.n_samples
    z = np.random.default_rng(11).standard_normal((n, 5))
    sigma = np.sqrt(1e-13)
    lanes = run_lanes(loop, z, sigma, record=False)  # ring buffers, no traces
    for r in range(5):
        single = simulate(loop, noise=sigma * z[:, r])
        np.testing.assert_array_equal(lanes.tasks.theta[r], single.tasks.theta)
        np.testing.assert_array_equal(lanes.tasks.max_error[r], single.tasks.max_error)
        np.testing.assert_allclose(
            np.sqrt(lanes.tasks.sse[r] / np.diff(loop.reference.task_starts)),
            single.tasks.rms_error,
            rtol=0,
        )
    assert np.all(lanes.tasks.failed_at == -1)


def test_a_diverging_lane_does_not_stop_the_others():
    from ffopt.simulation.run import run_lanes

    loop = prepare(paper_experiment("tasks=2"))
    z = np.zeros((loop.n_samples, 3))
    z[100, 1] = np.inf  # lane 1 gets a non-finite measurement at sample 100
    out = run_lanes(loop, z, 1.0)
    assert list(out.tasks.failed_at) == [-1, 100, -1]
    assert np.all(np.isfinite(out.tasks.theta[[0, 2]]))


def test_lanes_whose_initial_windows_close_at_different_samples_stay_independent():
    # lane 0 is noisy (Phi^T Phi non-singular from the first sample), lane 1 noise-free (its
    # window stays open until the move starts): meanwhile lane 0 updates (active = 1.0) while
    # lane 1 is masked (active = 0.0) in the same RLS step
    from ffopt.simulation.run import run_lanes

    loop = prepare(paper_experiment("estimator.initial_window=1", "tasks=2"))
    z = np.zeros((loop.n_samples, 2))
    z[:, 0] = np.random.default_rng(3).standard_normal(loop.n_samples)
    sigma = np.sqrt(1e-13)
    lanes = run_lanes(loop, z, sigma)
    for r in range(2):
        single = simulate(loop, noise=sigma * z[:, r])
        np.testing.assert_array_equal(lanes.tasks.theta[r], single.tasks.theta)
        np.testing.assert_array_equal(lanes.tasks.max_error[r], single.tasks.max_error)


def test_open_loop_is_detected_from_the_controller_not_its_kind():
    # a zero controller written as a discrete transfer function is the open loop, exactly as
    # kind none: same signals, no margins, no "unstable closed loop" failure
    zero = prepare(paper_experiment("feedback={kind: discrete, num: [0.0], den: [1.0]}",
                                    "estimator.mode=batch", "tasks=2"))  # fmt: skip
    none = prepare(paper_experiment("feedback={kind: none}", "estimator.mode=batch", "tasks=2"))
    assert zero.open_loop and none.open_loop and zero.margins is None
    a, b = simulate(zero), simulate(none)
    np.testing.assert_array_equal(a.u, b.u)
    np.testing.assert_array_equal(a.tasks.theta, b.tasks.theta)


def test_a_nonzero_start_is_the_same_run_shifted_to_rest_there():
    # reference.start = 0.3: the loop rests at 0.3 before the first task (no step at k = 0):
    # inputs and positioning errors are those of start = 0, positions shifted by 0.3
    base = simulate(prepare(paper_experiment("tasks=2", "noise.variance=1e-13")))
    moved = simulate(prepare(paper_experiment("tasks=2", "noise.variance=1e-13",
                                              "reference.start=0.3")))  # fmt: skip
    np.testing.assert_array_equal(moved.u, base.u)
    np.testing.assert_array_equal(moved.tasks.theta, base.tasks.theta)
    np.testing.assert_array_equal(moved.tasks.rms_error, base.tasks.rms_error)
    np.testing.assert_allclose(moved.y0, base.y0 + 0.3, rtol=0, atol=1e-15)
    np.testing.assert_allclose(moved.r, base.r + 0.3, rtol=0, atol=1e-15)
    assert moved.r[0] == pytest.approx(0.3, abs=1e-15) and abs(moved.u_ff[0]) < 1e-9


def test_a_nonzero_start_is_refused_where_resting_there_needs_an_input():
    from ffopt.errors import InputError

    with pytest.raises(InputError, match=r"reference\.start: must be 0 for a plant without"):
        paper_experiment("plant={kind: transfer_function, num: [1.0], den: [2.0, 5.0, 100.0]}",
                         "reference.start=0.3")  # fmt: skip


def test_updating_only_while_moving_keeps_forgetting_from_collapsing_in_dwells():
    # lambda = 0.99, sigma^2 = 1e-13: in a dwell phi is pure noise and ubar ~ 0, so RLS that
    # updates everywhere drags theta to ~0.1 (-95 %); updating only where Psi(q) r != 0
    # (estimator.update: moving) keeps it near theta0 and holds P through the dwells
    sets = ("noise.variance=1e-13", "tasks=4", "estimator.forgetting=0.99")
    always = simulate(prepare(paper_experiment(*sets)))
    loop = prepare(paper_experiment(*sets, "estimator.update=moving"))
    moving = simulate(loop)
    assert np.all(always.tasks.theta[:, 0] < 0.3)
    np.testing.assert_allclose(moving.tasks.theta[:, 0], 2.0, rtol=0.03)
    assert moving.tasks.rms_error[-1] < 0.2 * always.tasks.rms_error[-1]
    # held where the reference does not excite the regressor: theta and P frozen there
    still = ~np.any(loop.r_basis != 0.0, axis=1)
    still[0] = False  # the sample before which nothing is held
    held = np.nonzero(still)[0]
    np.testing.assert_array_equal(moving.theta[held], moving.theta[held - 1])
    np.testing.assert_array_equal(moving.covariance_diagonal[held],
                                  moving.covariance_diagonal[held - 1])  # fmt: skip


def test_a_tight_covariance_bound_keeps_forgetting_from_collapsing_in_dwells():
    # the bounded-covariance remedy (estimator.covariance_limit): with lambda = 0.99 at 1e-13
    # and updates everywhere, trace(P) <= 1e-4 (about P while moving) stops the wind-up that
    # lets the dwell's noise-only samples drag theta to ~0.1; the loose default does not
    sets = ("noise.variance=1e-13", "tasks=4", "estimator.forgetting=0.99")
    loose = simulate(prepare(paper_experiment(*sets)))
    bounded = simulate(prepare(paper_experiment(*sets, "estimator.covariance_limit=1e-4")))
    assert np.all(loose.tasks.theta[:, 0] < 0.3)
    np.testing.assert_allclose(bounded.tasks.theta[:, 0], 2.0, rtol=0.12)
    # P starts at P0 = 1e3 I and only shrinks to the bound (in this stream early in the
    # second task); once there, the skipped division keeps it there: n_a = 1, so the diagonal
    # is the trace
    trace = bounded.covariance_diagonal[:, 0]
    reached = np.flatnonzero(trace <= 1e-4)
    assert reached.size and bounded.task_index[reached[0]] <= 1
    assert np.all(trace[reached[0] :] <= 1e-4 * (1 + 1e-12))
    assert np.all(np.diff(trace[: reached[0]]) <= 0)
