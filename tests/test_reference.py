"""Fourth-order point-to-point profiles (Lambrechts et al. 2005, docs/theory.md §5)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ffopt.reference import Limits, Move, PointToPointSequence, fourth_order_profile

TS = 1e-3


def test_large_snap_limit_is_the_jerk_limited_duration():
    # docs/theory.md §5: distance 0.1, v 1, a 10, j 1000 -> 0.210250 s (third-order closed form)
    p = fourth_order_profile(0.1, Limits(1.0, 10.0, 1000.0, 1e12))
    assert p.duration == pytest.approx(0.210250, abs=1e-6)


def test_third_order_closed_form_independently():
    # third-order profile with the acceleration bound reached and no cruise:
    # T = 2 (a/j) + 2 t_a + ... solve x = v (T - v/a ... ) directly: with t_j = a/j,
    # v_peak = a (t_j + t_a), x = v_peak (2 t_j + t_a)  (symmetric, no constant-velocity phase)
    a, j, x = 10.0, 1000.0, 0.1
    tj = a / j
    ta = (-3 * tj + np.sqrt(tj**2 + 4 * x / a)) / 2
    expected = 4 * tj + 2 * ta
    p = fourth_order_profile(x, Limits(10.0, a, j, 1e13))
    assert p.duration == pytest.approx(expected, abs=1e-6)


limits_strategy = st.builds(
    Limits,
    velocity=st.floats(0.05, 3.0),
    acceleration=st.floats(0.5, 50.0),
    jerk=st.floats(10.0, 5e4),
    snap=st.floats(1e3, 1e7),
)


def _exact_difference(p, order: int, first: int) -> float:
    """The backward difference of ``order`` ending at sample ``first + order`` of the sampled
    position, divided by Ts^order, in 50-digit arithmetic on the profile's own pieces
    (durations and snaps as stored): the reference where double precision is in doubt."""
    import mpmath as mp

    with mp.workdps(50):
        durations, snaps = p._segments()
        lengths = [mp.mpf(float(d)) for d in durations]
        values = [mp.mpf(float(s)) for s in snaps]
        starts, states = [mp.mpf(0)], [(mp.mpf(0),) * 4]
        for d, s in zip(lengths, values, strict=True):
            x, v, a, j = states[-1]
            states.append((x + v * d + a * d**2 / 2 + j * d**3 / 6 + s * d**4 / 24,
                           v + a * d + j * d**2 / 2 + s * d**3 / 6, a + j * d + s * d**2 / 2,
                           j + s * d))  # fmt: skip
            starts.append(starts[-1] + d)

        def position(t):
            if t <= 0:
                return mp.mpf(0)
            if t >= starts[-1]:
                return mp.mpf(float(p.distance))
            i = max(m for m in range(len(lengths)) if starts[m] <= t)
            tau, (x, v, a, j), s = t - starts[i], states[i], values[i]
            return x + v * tau + a * tau**2 / 2 + j * tau**3 / 6 + s * tau**4 / 24

        ts = mp.mpf(TS)
        xs = [position((first + m) * ts) for m in range(order + 1)]
        total = sum((-1) ** (order - m) * mp.binomial(order, m) * xs[m] for m in range(order + 1))
        return float(total / ts**order)


@settings(max_examples=150, deadline=None)
@given(distance=st.floats(1e-4, 1.0), limits=limits_strategy, discrete=st.booleans())
def test_profile_respects_limits_and_reaches_distance(distance, limits, discrete):
    p = fourth_order_profile(distance, limits, TS if discrete else None)
    peaks = p.peaks
    tol = 1 + 1e-9
    assert peaks["velocity"] <= limits.velocity * tol
    assert peaks["acceleration"] <= limits.acceleration * tol
    assert peaks["jerk"] <= limits.jerk * tol
    assert peaks["snap"] <= limits.snap * tol
    # the evaluated profile agrees with the closed-form peaks
    t = np.linspace(0, p.duration, 4001)
    x, v, a, j = p.evaluate(t)
    assert np.max(np.abs(v)) <= limits.velocity * tol
    assert np.max(np.abs(a)) <= limits.acceleration * tol
    assert np.max(np.abs(j)) <= limits.jerk * tol
    # the chain of polynomial pieces (not the clamp after the end) lands on the distance
    x_end = p.evaluate(np.array([p.duration * (1 - 1e-13)]))[0, 0]
    assert x_end == pytest.approx(distance, rel=1e-9, abs=1e-15)
    assert np.all(np.diff(x) >= -1e-15)  # monotone rest-to-rest move
    if discrete:
        # a whole number of samples, within one sample of the continuous optimum
        n = p.duration / TS
        assert abs(n - round(n)) < 1e-9
        optimum = fourth_order_profile(distance, limits).duration
        assert optimum - 1e-9 * TS - 1e-12 <= p.duration < optimum + TS
        # every limit holds for the finite differences of the sampled position too; where the
        # double-precision differences exceed a bound (the profile's evaluation error, ~10 eps
        # of |x| at 20 s, is 1e12 times larger in a 4th difference at 1 kHz), 50-digit
        # arithmetic on the same pieces decides
        bounds = (limits.velocity, limits.acceleration, limits.jerk, limits.snap)
        n = round(p.duration / TS)
        x = p.evaluate(np.arange(-4, n + 5) * TS)[0]
        for k, bound in enumerate(bounds, start=1):
            diff = np.abs(np.diff(x, k)) / TS**k
            for i in np.flatnonzero(diff > bound * (1 + 1e-9)):
                exact = _exact_difference(p, k, i - 4)
                assert abs(exact) <= bound * (1 + 1e-9), (k, i, exact, diff[i])
                assert abs(diff[i] - abs(exact)) <= 2**k * 64 * 2.3e-16 * distance / TS**k


def test_the_issue_case_is_within_one_sample_of_the_optimum():
    # 0.1 m at 0.5 m/s, 10 m/s^2, 500 m/s^3, snap 1e9: continuous 0.2700005 s; rounding every
    # phase up on its own gave 0.278 s (eight t1 phases of a whole sample); 0.271 s is possible
    lim = Limits(0.5, 10.0, 500.0, 1e9)
    assert fourth_order_profile(0.1, lim).duration == pytest.approx(0.2700005, abs=1e-9)
    assert fourth_order_profile(0.1, lim, TS).duration == pytest.approx(0.271, abs=1e-12)


def test_fourth_order_branches_by_hand():
    # every bound active (the paper's limits): t1 = j/s = 0.01, t2 = a/j - t1 = 0.01,
    # t3 = v/a - (2 t1 + t2) = 0.02, t4 = x/v - (4 t1 + 2 t2 + t3) = 0.12: T = 0.28 s
    p = fourth_order_profile(0.1, Limits(0.5, 10.0, 500.0, 5e4))
    np.testing.assert_allclose([p.t1, p.t2, p.t3, p.t4], [0.01, 0.01, 0.02, 0.12], rtol=1e-12)
    # distance-limited: a short move never reaches the other bounds, t2 = t3 = t4 = 0 and
    # x = 8 s t1^4 (j = s t1, a = j t1, v = 2 a t1, x = 4 v t1)
    x, s = 1e-4, 1e3
    p = fourth_order_profile(x, Limits(10.0, 100.0, 1e4, s))
    np.testing.assert_allclose([p.t2, p.t3, p.t4], 0.0, atol=1e-15)
    assert p.duration == pytest.approx(8 * (x / (8 * s)) ** 0.25, rel=1e-12)
    # snap- and jerk-limited, then distance-limited in t2: x = 2 j (t1 + t2)(2 t1 + t2)^2
    # with t1 = J/S = 0.01, j = 500: solve the cubic for t2 by numpy.roots
    p = fourth_order_profile(0.01, Limits(10.0, 100.0, 500.0, 5e4))
    t1, j = 0.01, 500.0
    coefficients = np.polymul(np.polymul([1.0, t1], [1.0, 2 * t1]), [2 * j, 4 * j * t1])
    coefficients[-1] -= 0.01
    t2 = max(r.real for r in np.roots(coefficients) if abs(r.imag) < 1e-12)
    assert p.t1 == pytest.approx(t1, rel=1e-12) and p.t2 == pytest.approx(t2, rel=1e-9)
    np.testing.assert_allclose([p.t3, p.t4], 0.0, atol=1e-15)


def _ruckig_duration(distance: float, limits: Limits) -> float:
    """The time-optimal jerk-limited rest-to-rest duration by ruckig (test-only, independent)."""
    from ruckig import InputParameter, Result, Ruckig, Trajectory

    inp = InputParameter(1)
    inp.current_position, inp.current_velocity, inp.current_acceleration = [0.0], [0.0], [0.0]
    inp.target_position, inp.target_velocity, inp.target_acceleration = [distance], [0.0], [0.0]
    inp.max_velocity = [limits.velocity]
    inp.max_acceleration = [limits.acceleration]
    inp.max_jerk = [limits.jerk]
    trajectory = Trajectory(1)
    assert Ruckig(1).calculate(inp, trajectory) in (Result.Working, Result.Finished)
    return trajectory.duration


@settings(max_examples=60, deadline=None)
@given(distance=st.floats(1e-3, 1.0), limits=limits_strategy)
def test_in_the_jerk_limited_limit_the_profile_is_ruckigs_optimum(distance, limits):
    # snap bound far above jerk^2 / acceleration: the fourth-order optimum tends to the
    # third-order one, which ruckig computes (its duration exceeds it by O(jerk / snap))
    fast = Limits(limits.velocity, limits.acceleration, limits.jerk, 1e13)
    ours = fourth_order_profile(distance, fast).duration
    assert ours == pytest.approx(_ruckig_duration(distance, fast), abs=8 * limits.jerk / 1e13
                                 + 1e-9)  # fmt: skip
    # and within one sample of it in discrete time
    discrete = fourth_order_profile(distance, fast, TS).duration
    # (phases within 1e-9 of a whole sample are snapped there, so up to 1e-9 samples shorter)
    assert ours - 1e-9 * TS - 1e-12 <= discrete < ours + TS


def test_profile_positions_follow_from_integrating_the_snap_independently():
    # the snap segments (the profile's definition) integrated four times on a fine grid by
    # cumulative sums here; the closed-form evaluation must agree
    p = fourth_order_profile(0.1, Limits(0.5, 10.0, 500.0, 5e4), TS)
    durations, snaps = p._segments()
    edges = np.concatenate([[0.0], np.cumsum(durations)])
    dt = 1e-6
    t = np.arange(0.0, p.duration, dt) + dt / 2  # midpoints
    s = snaps[np.clip(np.searchsorted(edges, t, side="right") - 1, 0, snaps.size - 1)]
    j = np.cumsum(s) * dt
    a = np.cumsum(j) * dt
    v = np.cumsum(a) * dt
    x = np.cumsum(v) * dt
    _, v_ref, a_ref, _ = p.evaluate(t + dt / 2)
    np.testing.assert_allclose(a, a_ref, atol=1e-4 * 10.0)
    np.testing.assert_allclose(v, v_ref, atol=1e-4 * 0.5)
    assert x[-1] == pytest.approx(0.1, rel=1e-4)


def test_sequence_alternates_and_returns():
    lim = Limits(0.5, 10.0, 500.0, 5e4)
    seq = PointToPointSequence((Move(0.1, lim, 0.2),), tasks=4)
    sig = seq.sample(TS)
    assert sig.n_tasks == 4
    ends = sig.r[sig.task_starts[1:] - 1]
    np.testing.assert_array_equal(ends, [0.1, 0.0, 0.1, 0.0])
    assert np.all(np.diff(sig.task_starts) == np.diff(sig.task_starts)[0])
    varying = PointToPointSequence(
        (Move(0.1, lim, 0.2), Move(0.05, Limits(0.2, 5.0, 200.0, 1e4), 0.1)),
        tasks=3,
        alternate=False,
    ).sample(TS)
    np.testing.assert_allclose(varying.r[varying.task_starts[1:] - 1], [0.1, 0.15, 0.25])
    assert varying.task_index()[-1] == 2


@settings(max_examples=30, deadline=None)
@given(
    distances=st.lists(st.floats(1e-4, 0.5), min_size=1, max_size=3),
    limits=limits_strategy,
    dwell=st.floats(0.0, 0.05),
    tasks=st.integers(1, 5),
    sample_time=st.sampled_from([1e-3, 3.7e-4, 2.5e-4]),
)
def test_task_starts_without_sampling_equal_those_of_the_sampled_signal(
    distances, limits, dwell, tasks, sample_time
):
    seq = PointToPointSequence(tuple(Move(d, limits, dwell) for d in distances), tasks)
    np.testing.assert_array_equal(seq.task_starts(sample_time),
                                  seq.sample(sample_time).task_starts)  # fmt: skip


@given(
    distances=st.lists(st.floats(1e-4, 0.5), min_size=1, max_size=3),
    limits=limits_strategy,
    dwell=st.floats(0.0, 0.05),
    tasks=st.integers(1, 7),
    alternate=st.booleans(),
    sample_time=st.sampled_from([1e-3, 3.7e-4]),
)
def test_the_sampled_sequence_is_each_task_evaluated_on_its_own_bit_for_bit(
    distances, limits, dwell, tasks, alternate, sample_time
):
    # sample() evaluates each distinct move once and reuses it; the reference here evaluates
    # every task's profile afresh, offset by the distance travelled so far
    moves = tuple(Move(d, limits, dwell) for d in distances)
    seq = PointToPointSequence(moves, tasks, alternate)
    pieces, position = [], 0.0
    for j in range(tasks):
        move = moves[j % len(moves)]
        distance = -move.distance if alternate and j % 2 else move.distance
        profile = fourth_order_profile(distance, limits, sample_time)
        n = max(round(profile.duration / sample_time) + round(dwell / sample_time), 1)
        pieces.append(position + profile.evaluate(np.arange(n) * sample_time)[0])
        position += distance
    np.testing.assert_array_equal(seq.sample(sample_time).r, np.concatenate(pieces))
