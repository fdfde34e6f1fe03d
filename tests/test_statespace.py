"""The loop's numerical form at real sample rates (docs/theory.md §1b): audit cases, an
independent modal simulation, theta0 from the structure and units-invariant estimators."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from scipy.linalg import expm

from ffopt.config import build_experiment, load_config
from ffopt.errors import ConditioningWarning, RunFailure
from ffopt.simulation import prepare, simulate
from ffopt.systems import (
    ContinuousTransferFunction,
    FlexibleMode,
    FlexiblePlant,
    RigidBodyMass,
)

CONTROLLER = ContinuousTransferFunction((1.9e8, 2.9849e9), (1.0, 1.3e4, 3.2e6), "tustin")
TWO_MODES = (
    "[{frequency: 60.0, damping: 0.02, gain: 0.1}, {frequency: 180.0, damping: 0.02, gain: 0.05}]"
)


def _flexible(*overrides: str):
    return build_experiment(load_config("configs/flexible.yaml", overrides=list(overrides)))


def _shift_form_modal(plant: FlexiblePlant, ts: float):
    """Independent: each part's shift-form (A_d, B_d) by scipy's expm, written here."""
    blocks = [(np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([0.0, 1.0 / plant.mass]),
               np.array([1.0, 0.0]))]  # fmt: skip
    for m in plant.modes:
        w = 2 * np.pi * m.frequency
        blocks.append((np.array([[0.0, 1.0], [-w * w, -2 * m.damping * w]]), np.array([0.0, 1.0]),
                       np.array([m.gain, m.velocity_gain])))  # fmt: skip
    out = []
    for a, b, c in blocks:
        aug = np.zeros((3, 3))
        aug[:2, :2], aug[:2, 2] = a * ts, b * ts
        e = expm(aug)
        out.append((e[:2, :2], e[:2, 2], c))
    return out


def test_two_mode_loop_at_20_and_50_khz_is_stable_with_the_poles_of_the_state_space():
    # the audit: np.roots of the expanded polynomials put the largest pole at 1.00047 (20 kHz)
    # and 1.00504 (50 kHz); the state-space truth is 0.99958 and 0.99983
    plant = FlexiblePlant(2.5, (FlexibleMode(60.0, 0.02, 0.1), FlexibleMode(180.0, 0.02, 0.05)))
    for rate, truth in ((2e4, 0.99958), (5e4, 0.99983)):
        ts = 1 / rate
        loop = prepare(_flexible(f"sample_time={ts}", f"plant.modes={TWO_MODES}", "tasks=1",
                                 "feedforward.shaper=rigid_body"))  # fmt: skip
        assert loop.margins.closed_loop_stable
        assert loop.margins.max_pole_magnitude == pytest.approx(truth, abs=1e-5)
        # independent: eigenvalues of the shift-form closed loop built here from scipy's expm
        parts = _shift_form_modal(plant, ts)
        ctrl = CONTROLLER.state_space(ts)
        n = 2 * len(parts)
        ad = np.zeros((n, n))
        bd, cd = np.zeros(n), np.zeros(n)
        for i, (a, b, c) in enumerate(parts):
            ad[2 * i : 2 * i + 2, 2 * i : 2 * i + 2], bd[2 * i : 2 * i + 2] = a, b
            cd[2 * i : 2 * i + 2] = c
        ac = np.eye(ctrl.order) + ctrl.delta
        big = np.block([[ad - ctrl.d * np.outer(bd, cd), np.outer(bd, ctrl.c)],
                        [-np.outer(ctrl.b, cd), ac]])  # fmt: skip
        exact = np.max(np.abs(np.linalg.eigvals(big)))
        assert loop.margins.max_pole_magnitude == pytest.approx(exact, abs=1e-9)


def test_slow_poles_keep_their_dc_gain_and_stay_inside_the_unit_circle():
    # (s + 0.1)^4 at 1 kHz: the expanded q^-1 polynomials give |z| = 1.0000312 and DC 1501
    slow = ContinuousTransferFunction((1.0,), (1.0, 0.4, 0.06, 0.004, 1e-4), "zoh")
    for ts in (1e-3, 1e-4, 2e-5):
        ss = slow.state_space(ts)
        dc = ss.frequency_response(np.array([0.0]))[0]
        assert dc.real == pytest.approx(1e4, rel=1e-9) and abs(dc.imag) < 1e-9
        poles = 1 + np.linalg.eigvals(ss.delta)
        assert np.all(np.abs(poles) < 1)
        # every pole is e^{-0.1 Ts}, to the accuracy a quadruple pole allows (eps^(1/4))
        np.testing.assert_allclose(np.abs(poles), np.exp(-0.1 * ts), rtol=0, atol=1e-7 * ts / 1e-3)


@pytest.mark.parametrize("ts", [1e-3, 1e-4, 5e-5, 2e-5])
def test_theta0_is_exact_for_mass_spring_and_mass_damper_at_every_rate(ts):
    mass = RigidBodyMass(2.0).difference_form(ts).theta
    np.testing.assert_array_equal(mass, [0.0, 0.0, 2.0])  # exactly m, zeros by structure
    spring = ContinuousTransferFunction((1.0,), (2.0, 5.0, 1e-4), "zoh").difference_form(ts)
    assert spring.theta[0] == 1e-4  # A(1)/B(1) = the stiffness, exactly (the audit found 0)
    damper = ContinuousTransferFunction((1.0,), (2.0, 5.0, 0.0), "zoh").difference_form(ts)
    assert damper.theta[0] == 0.0 and damper.theta[1] == 5.0  # no spring; the damping exactly
    # through the loop: theta0 of the spring with [position, velocity, acceleration]
    exp = _flexible(f"sample_time={ts}", "plant={kind: transfer_function, num: [1.0], "
                    "den: [2.0, 5.0, 1.0e-4]}", "feedforward.basis=[position, velocity, "
                    "acceleration]", "feedforward.theta_init=[0.0, 0.0, 0.0]",
                    "tasks=1")  # fmt: skip
    loop = prepare(exp)
    theta0 = loop.feedforward.theta_true.theta
    assert theta0[0] == 1e-4
    # against the coefficients: the basis times theta0 is A/B(1) (relative to |A|)
    a = loop.feedforward.denominator
    fit = theta0 @ loop.feedforward.basis
    assert np.max(np.abs(fit - a)) < 1e-9 * np.max(np.abs(a))


def test_plant_numerator_shaper_of_a_two_mode_plant_at_10_khz_is_flagged():
    common = (f"plant.modes={TWO_MODES}", "sample_time=1e-4", "tasks=3")
    with pytest.warns(ConditioningWarning, match="rigid_body"):
        prepare(_flexible(*common))
    with warnings.catch_warnings():
        warnings.simplefilter("error", ConditioningWarning)
        res = simulate(prepare(_flexible(*common, "feedforward.shaper=rigid_body")))
    # the rigid body's shaper learns the rigid-body mass (the plant numerator's: 2.13 kg)
    assert res.tasks.theta[-1, 0] == pytest.approx(2.5, rel=0.01)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(rate=st.floats(1e3, 5e4), mass=st.floats(0.5, 50.0),
       f1=st.floats(0.02, 0.15), f2=st.floats(0.2, 0.4),
       zeta=st.floats(0.005, 0.2), gain=st.floats(-0.1, 0.1))  # fmt: skip
def test_flexible_plant_in_the_kernel_equals_an_independent_modal_simulation(
    rate, mass, f1, f2, zeta, gain
):
    ts = 1.0 / rate
    nyquist = rate / 2
    modes = [FlexibleMode(f1 * nyquist, zeta, gain), FlexibleMode(f2 * nyquist, zeta, -gain / 2)]
    text = ", ".join(f"{{frequency: {m.frequency!r}, damping: {m.damping!r}, gain: {m.gain!r}}}"
                     for m in modes)  # fmt: skip
    exp = _flexible(f"sample_time={ts!r}", f"plant={{kind: flexible, mass: {mass!r}, "
                    f"modes: [{text}]}}", "feedback={kind: none}", "estimator={mode: none}",
                    "tasks=1", f"feedforward.theta_init=[{mass!r}, 0.0]",
                    "feedforward.shaper=rigid_body", "reference.dwell=0.05")  # fmt: skip
    loop = prepare(exp)
    res = simulate(loop)
    parts = _shift_form_modal(FlexiblePlant(mass, tuple(modes)), ts)
    u = res.u
    y = np.zeros(u.size)
    states = [np.zeros(2) for _ in parts]
    for k in range(u.size):
        y[k] = sum(c @ x for (_, _, c), x in zip(parts, states, strict=True))
        states = [a @ x + b * u[k] for (a, b, _), x in zip(parts, states, strict=True)]
    scale = np.max(np.abs(y))
    assert np.max(np.abs(res.y0 - y)) <= 1e-9 * scale


FLEXIBLE_18KG = (
    "plant={kind: flexible, mass: 18.0, modes: [{frequency: 400.0, damping: 0.02, gain: 0.01}]}",
    "noise.variance=1e-18",
    "feedforward.shaper=rigid_body",
)
MASS_DAMPER = (
    "plant={kind: transfer_function, num: [1.0], den: [2.0, 5.0, 0.0]}",
    "noise.variance=0.0",
)


@pytest.mark.parametrize(("case", "order", "factor"), [
    (FLEXIBLE_18KG, 4, 1e-12),  # the audit: snap x 1e-12 on an 18 kg stage, 1 nm noise
    (MASS_DAMPER, 1, 1e-6),  # noise-free: velocity in other units
])  # fmt: skip
def test_scaling_a_basis_function_divides_its_online_estimate_and_leaves_the_others(
    case, order, factor
):
    # the audit: snap of an 18 kg stage at 10 kHz written x 1e-12 moved the online snap
    # estimate by 96 % and the mass by 0.2 % (P0 = p0 I is not invariant).  Recursive IV is
    # not held to this yet: its recursion from a weak prior amplifies the round-off of the two
    # (exactly equivalent) scalings to 1e-4 in the mass even without noise; it needs the
    # initial window RLS has (the remaining item)
    ts = 1e-4
    row = np.array([(-1.0) ** j * math.comb(order, j) for j in range(order + 1)]) / ts**order

    def run(c):
        text = ", ".join(f"{x:.17e}" for x in row * c)
        cfg = load_config("configs/flexible.yaml", overrides=[
            f"sample_time={ts}", "tasks=2", *case, "estimator={mode: online}",
            f"feedforward.basis=[acceleration, [{text}]]"])  # fmt: skip
        return simulate(prepare(build_experiment(cfg))).tasks.theta

    plain, scaled = run(1.0), run(factor)
    np.testing.assert_allclose(scaled[:, 0], plain[:, 0], rtol=1e-9)
    np.testing.assert_allclose(scaled[:, 1] * factor, plain[:, 1], rtol=1e-9)


def test_task_condition_numbers_are_those_of_the_kernels_normal_matrices():
    exp = _flexible("sample_time=1e-4", "tasks=2", "feedforward.shaper=rigid_body",
                    "estimator={mode: online}", "noise.variance=1e-18")  # fmt: skip
    loop = prepare(exp)
    res = simulate(loop)
    # independent: the recorded regressors, scaled by the powers of two written here
    rms = np.sqrt(np.mean(loop.r_basis**2, axis=0))
    phi = res.phi / np.exp2(np.round(np.log2(rms)))
    starts = loop.reference.task_starts
    for j in range(2):
        part = phi[starts[j] : starts[j + 1]]
        assert res.tasks.condition[j] == pytest.approx(np.linalg.cond(part.T @ part), rel=1e-6)


@pytest.mark.parametrize("sets", [("estimator={mode: batch}",),
                                  ("estimator={mode: online, method: iv}",),
                                  ("feedforward.basis=[velocity, acceleration, jerk]",
                                   "feedforward.theta_init=[0.0, 0.0, 0.0]"),
                                  ("estimator={mode: batch, method: iv}",
                                   "feedforward.basis=[velocity, acceleration]",
                                   "feedforward.theta_init=[0.0, 0.0]"),
                                  ("tasks=7", "reference={kind: point_to_point, dwell: 0.7, "
                                   "limits: {velocity: 0.5, acceleration: 10.0, jerk: 500.0, "
                                   "snap: 5.0e4}, moves: [{distance: 0.1}, {distance: -0.1, "
                                   "dwell: 0.3}, {distance: 0.05}]}")])  # fmt: skip
def test_task_conditions_of_tasks_stacked_equal_those_task_by_task_bit_for_bit(sets):
    from ffopt.simulation.conditioning import task_conditions, task_conditions_one_by_one
    from tests.conftest import paper_experiment

    loop = prepare(paper_experiment("noise.variance=1e-13", "tasks=5", *sets))
    y_m = simulate(loop).y_m
    stacked = task_conditions(loop, y_m)
    np.testing.assert_array_equal(stacked, task_conditions_one_by_one(loop, y_m))
    if "tasks=7" in sets:  # three task lengths: stacked in groups
        assert np.unique(np.diff(loop.reference.task_starts)).size == 3
    assert np.all(np.isfinite(stacked))


def test_an_ill_conditioned_basis_is_noted_with_the_digits_it_keeps(tmp_path):
    from typer.testing import CliRunner

    from ffopt.cli import app

    ts = 1e-3
    near = ", ".join(f"{x:.17e}" for x in np.array([1.0, -2.0, 1.0 + 1e-9]) / ts**2)
    sets = [
        f"feedforward.basis=[acceleration, [{near}]]",
        "feedforward.theta_init=[0.0, 0.0]",
        "estimator={mode: batch}",
        "tasks=2",
    ]
    args = ["run", "configs/paper.yaml", "-o", str(tmp_path / "c.h5")]
    res = CliRunner().invoke(app, args + [a for s in sets for a in ("--set", s)])
    assert res.exit_code == 0, res.output
    assert "significant digits" in res.output and "condition" in res.output


@pytest.mark.parametrize("n_modes", [20, 100])
def test_many_modes_are_stable_and_equal_an_independent_modal_simulation(n_modes):
    """20-100 lightly damped modes (100-450 Hz) in closed loop at 1 kHz: the loop is stable
    (expanded polynomials called 40-100 of them unstable), the margins are computed per part
    in bounded memory (a dense batch of resolvents took 12 GiB at 100 modes), and the kernel's
    y0 equals the independent shift-form modal simulation to 1e-9."""
    modes = tuple(FlexibleMode(float(f), 0.02, 0.001 * (-1) ** i)
                  for i, f in enumerate(np.geomspace(100.0, 450.0, n_modes)))  # fmt: skip
    text = ", ".join(f"{{frequency: {m.frequency!r}, damping: {m.damping!r}, gain: {m.gain!r}}}"
                     for m in modes)  # fmt: skip
    exp = _flexible(f"plant={{kind: flexible, mass: 2.5, modes: [{text}]}}", "tasks=1",
                    "feedforward.shaper=rigid_body", "estimator={mode: none}",
                    "feedforward.theta_init=[2.5, 0.0]")  # fmt: skip
    loop = prepare(exp)
    assert loop.margins.closed_loop_stable and loop.margins.max_pole_magnitude < 1
    res = simulate(loop)
    parts = _shift_form_modal(FlexiblePlant(2.5, modes), 1e-3)
    a = np.array([p[0] for p in parts])
    b = np.array([p[1] for p in parts])
    c = np.array([p[2] for p in parts])
    x = np.zeros((len(parts), 2))
    y = np.empty(res.u.size)
    for k in range(res.u.size):  # the parts stacked: one matrix product per part and sample
        y[k] = np.sum(c * x)
        x = np.einsum("pij,pj->pi", a, x) + b * res.u[k]
    assert np.max(np.abs(res.y0 - y)) <= 1e-9 * np.max(np.abs(y))


@settings(max_examples=300, deadline=None)
@given(
    exponents=st.lists(st.floats(-12, 12), min_size=1, max_size=8),
    signs=st.lists(st.sampled_from([-1.0, 1.0]), min_size=8, max_size=8),
    zero=st.integers(0, 8),
    general=st.booleans(),
)
def test_balance_scaling_is_lapacks(exponents, signs, zero, general):
    """ffopt's balancing (written out so that a run never imports scipy.linalg) returns
    exactly LAPACK dgebal's scaling, as scipy.linalg.matrix_balance(permute=False) gives it,
    for companion matrices of denominators over 24 decades (some coefficients zero) and for
    general matrices whose entries span 16 decades."""
    from scipy.linalg import matrix_balance

    from ffopt.statespace import balance_scaling

    n = len(exponents)
    coefficients = np.array(signs[:n]) * 10.0 ** np.array(exponents)
    if zero < n:
        coefficients[zero] = 0.0
    if general:  # a dense matrix from the same numbers
        a = np.outer(coefficients, coefficients[::-1]) + np.diag(coefficients)
    else:
        a = np.zeros((n, n))
        a[-1, :] = -coefficients[::-1]
        a[:-1, 1:] = np.eye(n - 1)
    expected = matrix_balance(a, permute=False, separate=True)[1][0]
    np.testing.assert_array_equal(balance_scaling(a), expected)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(rate=st.floats(1e3, 5e4), mass=st.floats(0.5, 50.0),
       f1=st.floats(0.01, 0.15), f2=st.floats(0.2, 0.45),
       zeta=st.floats(0.001, 0.2), gain=st.floats(-0.1, 0.1))  # fmt: skip
@pytest.mark.filterwarnings("ignore::ffopt.errors.ConditioningWarning")
def test_the_margins_scan_equals_the_exact_response_and_finds_the_same_margins(
    rate, mass, f1, f2, zeta, gain
):
    """The margins' grid (``scan_response``: two-state blocks by Cramer's rule) agrees with
    the LAPACK solve per frequency to 1e-9 of the response below 0.99 Nyquist (at Nyquist
    the ZOH's zero leaves both with only the digits of ``z + 1``), and the margins found
    from it are those found from an exact grid, to the bit: flexible plants with lightly
    damped modes at 1-50 kHz, under the flexible example's PID."""
    from ffopt.lti import loop_margins
    from ffopt.statespace import DeltaStateSpace

    nyquist = rate / 2
    parts = [f"{{frequency: {f * nyquist!r}, damping: {zeta!r}, gain: {g!r}}}"
             for f, g in ((f1, gain), (f2, -gain / 2))]  # fmt: skip
    plant_text = f"plant={{kind: flexible, mass: {mass!r}, modes: [{', '.join(parts)}]}}"
    try:
        loop = prepare(_flexible(f"sample_time={1.0 / rate!r}", plant_text))
    except RunFailure:  # unstable under this PID: margins are asked of stable loops
        assume(False)
    plant, controller = loop.plant_state_space, loop.feedback_state_space
    omega = np.geomspace(1e-5, 0.99, 4001) * np.pi * rate
    for system in (plant, controller):
        exact = system.frequency_response(omega)
        assert np.all(np.abs(system.scan_response(omega) - exact) <= 1e-9 * np.abs(exact))
    found = loop_margins(plant, controller)
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(DeltaStateSpace, "scan_response", DeltaStateSpace.frequency_response)
        assert loop_margins(plant, controller) == found


@pytest.mark.parametrize(
    ("mu", "stable"),
    [(-1e-10, True), (-1e-13, True), (-1e-17, False), (0.0, False), (1e-17, False), (1e-10, False)],
)
def test_a_pole_closer_to_the_unit_circle_than_the_eigenvalues_rounding_is_not_called_stable(
    mu, stable
):
    # known truth: delta = diag(mu, -0.5) has the poles 1 + mu and 0.5; 2 mu + mu^2 against
    # the rounding 8 n eps max(1, max |mu|) = 16 eps ~ 3.6e-15: -1e-13 is resolved, -1e-17 not
    from ffopt.statespace import ClosedLoop

    loop = ClosedLoop(np.diag([mu, -0.5]), np.zeros((2, 3)), np.array([1.0, 0.0]))
    assert loop.stable() is stable
    assert loop.max_pole_magnitude() == pytest.approx(1.0 + mu, abs=1e-15)


def test_a_rigid_body_under_a_vanishing_feedback_is_marginal_on_every_lapack():
    # a mass of 1e20 kg under the paper's controller moves its double pole at z = 1 by about
    # 3e-12 with a damping of 3e-22: below double precision's resolution of the eigenvalues,
    # whichever side of the circle LAPACK's rounding puts them (it differs between builds)
    from ffopt.statespace import closed_loop

    for mass, stable in (("1e12", True), ("1e20", False), ("1e300", False)):
        exp = build_experiment(load_config("configs/paper.yaml", [f"plant.mass={mass}"]))
        ts = exp.sample_time
        loop = closed_loop(exp.plant.state_space(ts), exp.feedback.state_space(ts))
        assert loop.stable() is stable, mass
