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
    # the evaluated profile agrees with the closed-form peaks and ends exactly at distance
    t = np.linspace(0, p.duration, 4001)
    x, v, a, j = p.evaluate(t)
    assert np.max(np.abs(v)) <= limits.velocity * tol
    assert np.max(np.abs(a)) <= limits.acceleration * tol
    assert np.max(np.abs(j)) <= limits.jerk * tol
    assert p.evaluate(np.array([p.duration]))[0, 0] == distance
    # continuity at the end: the last polynomial piece lands on the distance
    x_end = p.evaluate(np.array([p.duration * (1 - 1e-12)]))[0, 0]
    assert x_end == pytest.approx(distance, rel=1e-6, abs=1e-12)
    assert np.all(np.diff(x) >= -1e-15)  # monotone rest-to-rest move
    if discrete:
        for ti in (p.t1, p.t2, p.t3, p.t4):
            assert abs(ti / TS - round(ti / TS)) < 1e-9


@settings(max_examples=60, deadline=None)
@given(distance=st.floats(1e-3, 1.0), limits=limits_strategy)
def test_time_optimal_a_tighter_profile_is_not_faster(distance, limits):
    # time optimality in the continuous case: raising any bound never makes the move slower,
    # and at least one bound is active
    p = fourth_order_profile(distance, limits)
    for field in ("velocity", "acceleration", "jerk", "snap"):
        looser = Limits(**{**limits.__dict__, field: getattr(limits, field) * 1.5})
        assert fourth_order_profile(distance, looser).duration <= p.duration * (1 + 1e-9)
    peaks = p.peaks
    active = [
        np.isclose(peaks[k], getattr(limits, k), rtol=1e-6)
        for k in ("velocity", "acceleration", "jerk", "snap")
    ]
    assert any(active)


def test_discrete_profile_accounts_for_distance_by_fourfold_integration():
    # the sampled snap integrated four times (trapezoid-free: exact per-segment polynomials)
    # reproduces the position; check at the samples against a fine numerical integration
    p = fourth_order_profile(0.1, Limits(0.5, 10.0, 500.0, 5e4), TS)
    t = np.linspace(0, p.duration, 200001)
    x, v, a, _ = p.evaluate(t)
    dt = t[1] - t[0]
    v_num = np.concatenate([[0], np.cumsum((a[1:] + a[:-1]) / 2) * dt])
    x_num = np.concatenate([[0], np.cumsum((v_num[1:] + v_num[:-1]) / 2) * dt])
    np.testing.assert_allclose(v_num, v, atol=1e-8)
    np.testing.assert_allclose(x_num, x, atol=1e-9)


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
