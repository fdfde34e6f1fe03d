"""Discretisation and loop analysis against docs/theory.md §5 and python-control."""

from __future__ import annotations

import math

import control as ct
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal

from ffopt.lti import DiscreteTF, closed_loop_poles, continuous_to_discrete, loop_margins
from ffopt.systems import ContinuousTransferFunction, RigidBodyMass

TS = 1e-3
# paper eq. (38)
C38_NUM = (1.9e8, 1.9e8 * 15.71)
C38_DEN = (1.0, 1.3e4, 3.2e6)


def test_tustin_of_eq38_matches_notes():
    # reference values: docs/theory.md §5 ("Tustin of (38)")
    c = ContinuousTransferFunction(C38_NUM, C38_DEN, "tustin").discretize(TS)
    np.testing.assert_allclose(c.num, [11535.69, 179.81, -11355.88], rtol=0, atol=0.006)
    np.testing.assert_allclose(c.den, [1, -0.048193, -0.566265], rtol=0, atol=6e-7)


def test_mass_is_eq37_and_matches_zoh_of_continuous_mass():
    # reference: paper eq. (37), Ts^2/2 (q^-1 + q^-2) / (m (1 - 2 q^-1 + q^-2)) with m = 2
    p = RigidBodyMass(2.0).discretize(TS)
    np.testing.assert_allclose(p.num, [0, TS**2 / 4, TS**2 / 4], rtol=1e-15)
    np.testing.assert_allclose(p.den, [1, -2, 1], rtol=1e-15)
    z = continuous_to_discrete([1.0], [2.0, 0.0, 0.0], TS, "zoh")
    np.testing.assert_allclose(z.num, p.num, rtol=1e-12, atol=1e-20)
    np.testing.assert_allclose(z.den, p.den, rtol=1e-12)
    assert z.num[0] == 0.0


def test_paper_loop_margins_match_notes_and_python_control():
    # docs/theory.md §5: about 5.2 Hz crossover and 56 degrees phase margin (not the paper's 10 Hz)
    p = RigidBodyMass(2.0).discretize(TS)
    c = ContinuousTransferFunction(C38_NUM, C38_DEN, "tustin").discretize(TS)
    m = loop_margins(p, c)
    assert m.crossover_hz == pytest.approx(5.2, abs=0.05)
    assert m.phase_margin_deg == pytest.approx(56, abs=0.5)
    assert m.closed_loop_stable
    # independent: python-control's stability_margins on the same discrete loop
    loop = ct.tf(p.num, p.den, TS) * ct.tf(c.num, c.den, TS)
    gm, pm, _, wpc, wgc, _ = ct.stability_margins(loop)
    assert m.crossover_hz == pytest.approx(wgc / (2 * np.pi), rel=1e-6)
    assert m.phase_margin_deg == pytest.approx(pm, rel=1e-6)
    assert m.gain_margin == pytest.approx(gm, rel=1e-5)
    assert m.phase_crossover_hz == pytest.approx(wpc / (2 * np.pi), rel=1e-5)


def test_mass_with_unit_mass_crosses_near_9_5_hz():
    # docs/theory.md §5: "with m = 1 it would be about 9.5 Hz"
    p = RigidBodyMass(1.0).discretize(TS)
    c = ContinuousTransferFunction(C38_NUM, C38_DEN, "tustin").discretize(TS)
    assert loop_margins(p, c).crossover_hz == pytest.approx(9.5, abs=0.15)


def test_closed_loop_poles_agree_with_python_control():
    p = continuous_to_discrete([1.0], [1.0, 2.0, 0.0], TS, "zoh")
    c = DiscreteTF([2000.0, -1900.0], [1.0, -0.5], TS)
    ours = np.sort_complex(closed_loop_poles(p, c))
    cl = ct.feedback(ct.tf(p.num, p.den, TS) * ct.tf(c.num, c.den, TS), 1)
    theirs = np.sort_complex(ct.poles(cl))
    np.testing.assert_allclose(ours, theirs, rtol=1e-9, atol=1e-12)


def test_unstable_loop_detected():
    p = RigidBodyMass(2.0).discretize(TS)
    c = ContinuousTransferFunction(tuple(-x for x in C38_NUM), C38_DEN, "tustin").discretize(TS)
    assert not loop_margins(p, c).closed_loop_stable


@settings(max_examples=60, deadline=None)
@given(
    coeffs=st.lists(st.floats(0.1, 100.0), min_size=2, max_size=5),
    extra=st.lists(st.floats(-50.0, 50.0), min_size=1, max_size=5),
    method=st.sampled_from(["zoh", "tustin"]),
    ts=st.sampled_from([1e-3, 1e-2]),
)
def test_discretisation_matches_scipy_cont2discrete(coeffs, extra, method, ts):
    # independent reference: scipy.signal.cont2discrete (bilinear = Tustin without pre-warp)
    den = np.poly(-np.asarray(coeffs))  # stable poles at -coeffs
    num = np.asarray(extra[: den.size])
    ours = continuous_to_discrete(num, den, ts, method)
    numd, dend, _ = signal.cont2discrete((num, den), ts, method="bilinear" if method == "tustin"
                                         else "zoh")  # fmt: skip
    numd = np.atleast_1d(np.squeeze(numd))
    numd = np.pad(numd, (dend.size - numd.size, 0)) / dend[0]
    np.testing.assert_allclose(ours.den, dend / dend[0], rtol=1e-9, atol=1e-12)
    # scipy's ss2tf forms num as poly(A - BC) - poly(A): O(1) terms cancel to O(Ts^k) ones, so
    # the reference itself is only good to ~eps * sum|den| absolute; we compare at that level.
    np.testing.assert_allclose(ours.num, numd, rtol=1e-7, atol=1e-13 * np.sum(np.abs(dend)))


@pytest.mark.parametrize("a", [0.5, 20.0, 3000.0])
def test_zoh_of_first_order_lag_is_exact(a):
    # textbook closed form: ZOH of 1/(s + a) is (1 - e^{-a Ts})/a q^-1 / (1 - e^{-a Ts} q^-1)
    z = continuous_to_discrete([1.0], [1.0, a], TS, "zoh")
    pole = np.exp(-a * TS)
    np.testing.assert_allclose(z.num, [0.0, (1 - pole) / a], rtol=1e-12)
    np.testing.assert_allclose(z.den, [1.0, -pole], rtol=1e-12)  # expm (Pade) is ~5e-14 here


LOOPS = {
    # (plant num, den in s; controller num, den in s) -- reference: python-control
    "paper (double integrator, lead-lag)": ((1.0,), (2.0, 0.0, 0.0), C38_NUM, C38_DEN),
    "PID on a mass (three integrators)": ((1.0,), (2.0, 0.0, 0.0),
                                          (1.9e8, 3.9349e9, 1.49245e10),
                                          (1.0, 1.3e4, 3.2e6, 0.0)),
    "unstable PID on a mass": ((1.0,), (2.0, 0.0, 0.0), (1.9e8, 2.9849e9),
                               (1.0, 1.3e4, 3.2e6, 0.0)),
    "PI on a mass-damper (two integrators)": ((1.0,), (2.0, 5.0, 0.0), (3000.0, 30000.0),
                                              (1.0, 0.0)),
    "lead-lag with a notch": ((1.0,), (2.0, 0.0, 0.0),
                              tuple(np.polymul(C38_NUM, (1.0, 40.0, 4e6))),
                              tuple(np.polymul(C38_DEN, (1.0, 2000.0, 4e6)))),
    "resonant plant": ((1.0, 0.0, 4e5), (2.0, 8.0, 1.6e6, 0.0, 0.0), C38_NUM, C38_DEN),
}  # fmt: skip


def test_pid_on_a_mass_has_the_phase_margin_python_control_gives():
    # three integrators: the low-frequency loop phase is -270 deg, where an unwrap started
    # from np.angle (+90 deg) put the margin 360 deg off (407.3 instead of 47.3)
    p = RigidBodyMass(2.0).discretize(TS)
    c = ContinuousTransferFunction((1.9e8, 3.9349e9, 1.49245e10), (1.0, 1.3e4, 3.2e6, 0.0),
                                   "tustin").discretize(TS)  # fmt: skip
    m = loop_margins(p, c)
    assert m.closed_loop_stable
    # reference: ct.stability_margins on the same discrete loop gives 47.3302 deg
    assert m.phase_margin_deg == pytest.approx(47.3302, abs=1e-3)


@settings(max_examples=60, deadline=None)
@given(
    integrators=st.integers(0, 2),
    resonance=st.tuples(st.floats(5.0, 500.0), st.floats(1e-3, 0.5)),
    real=st.lists(st.floats(0.1, 100.0), min_size=0, max_size=2),
    gain=st.floats(0.1, 10.0),
    ts=st.sampled_from([1e-3, 1e-2]),
)
def test_zoh_with_integrators_and_resonances_matches_scipy(integrators, resonance, real, gain,
                                                           ts):  # fmt: skip
    # plants as ffopt meets them: rigid-body integrators, a lightly damped mode, real poles;
    # reference: scipy.signal.cont2discrete (ZOH) on the state-space form, its frequency
    # response C (zI - Ad)^-1 Bd evaluated by a linear solve (scipy's transfer-function
    # numerator cancels ~4 digits with two integrators and a mode near z = 1)
    omega, zeta = resonance
    mode = np.polymul([1.0, 2 * zeta * omega, omega**2], [1.0] + [0.0] * integrators)
    den = np.polymul(np.poly(-np.asarray(real)) if real else [1.0], mode)
    num = np.array([gain * omega**2])
    ours = continuous_to_discrete(num, den, ts, "zoh")
    A, B, C, D = signal.tf2ss(num, den)
    Ad, Bd, Cd, Dd, _ = signal.cont2discrete((A, B, C, D), ts, method="zoh")
    # up to 0.3 Nyquist: towards Nyquist |G| falls by many decades onto the sampling zeros and
    # every method (this one, scipy's, partial fractions) keeps only ~5 digits there
    w = np.geomspace(1e-3, 0.3, 30) * np.pi / ts
    eye = np.eye(Ad.shape[0])
    theirs = np.array([(Cd @ np.linalg.solve(np.exp(1j * wk * ts) * eye - Ad, Bd))[0, 0]
                       + Dd[0, 0] for wk in w])  # fmt: skip
    mine = ours.frequency_response(w)
    # a coefficient list in q^-1 holds G only to its conditioning: each coefficient's rounding
    # moves den(z) by eps |den_i| (large near z = 1, the slow poles) and num(z) by eps |num_i|
    # (large near z = -1, the sampling zeros): allow 256 eps of both
    zinv = np.exp(-1j * w * ts)
    den_value = np.abs(np.polyval(ours.den[::-1], zinv))
    num_value = np.abs(np.polyval(ours.num[::-1], zinv))
    eps = np.finfo(float).eps
    tolerance = 256 * eps * (np.sum(np.abs(ours.den)) / den_value
                             + np.sum(np.abs(ours.num)) / num_value)  # fmt: skip
    # plus 1e-9 of the peak response (|G| falls by ~9 decades over this range)
    error = np.abs(mine - theirs)
    assert np.all(error <= tolerance * np.abs(theirs) + 1e-9 * np.max(np.abs(theirs)))
    assert ours.num[0] == 0.0  # strictly proper, as the loop needs


def _loop_at(loop, hz):
    """python-control's value of the discrete loop at ``hz``."""
    return complex(loop(np.exp(2j * np.pi * hz * TS)))


def _assert_phase_crossing(loop, hz, gain_margin, wpc, gm):
    """``hz`` is one of python-control's phase crossovers with its gain margin, or, where its
    frd fallback misses one (a lightly damped resonance), a crossing checked here: arg L on
    either side straddles -180 deg and 1/|L| there is ``gain_margin``."""
    if np.size(wpc):  # (its frd fallback can find none at all)
        j = int(np.argmin(np.abs(np.asarray(wpc) / (2 * np.pi) - hz)))
        if abs(wpc[j] / (2 * np.pi) / hz - 1) < 1e-5:
            assert gain_margin == pytest.approx(gm[j], rel=1e-4)
            return
    below, above = (np.angle(_loop_at(loop, hz * f)) for f in (1 - 1e-4, 1 + 1e-4))
    assert np.cos(below) < 0 and np.cos(above) < 0 and np.sign(np.sin(below)) != np.sign(
        np.sin(above))  # fmt: skip
    assert gain_margin == pytest.approx(1 / abs(_loop_at(loop, hz)), rel=1e-4)


def _margins_and_loop(case):
    """Our margins of case ``case`` of :data:`LOOPS` (the plant by ZOH, the controller by
    Tustin), and python-control's transfer function of the same discrete loop."""
    pn, pd, cn, cd = LOOPS[case]
    p = ContinuousTransferFunction(pn, pd, "zoh").discretize(TS)
    c = ContinuousTransferFunction(cn, cd, "tustin").discretize(TS)
    return loop_margins(p, c), ct.tf(p.num, p.den, TS) * ct.tf(c.num, c.den, TS)


@pytest.mark.parametrize("case", LOOPS)
def test_every_listed_phase_crossover_lies_on_minus_180_degrees(case):
    # independent: python-control's own evaluation of the same discrete loop at each phase
    # crossover listed: arg L is -180 deg (mod 360) there to 1e-6 rad, never a step of the
    # phase through a zero of L on the unit circle (a ZOH'd double integrator and a Tustin
    # controller both have one at z = -1, where |L| is at its rounding level near Nyquist)
    m, loop = _margins_and_loop(case)
    for hz, margin in zip(m.phase_crossovers_hz, m.gain_margins, strict=True):
        value = _loop_at(loop, hz)
        assert abs(math.remainder(np.angle(value) + np.pi, 2 * np.pi)) < 1e-6, hz
        assert margin == pytest.approx(1 / abs(value), rel=1e-6)
        assert hz < 0.5 / TS * (1 - 1e-9)


@pytest.mark.parametrize("case", LOOPS)
def test_every_crossover_and_the_worst_margins_are_python_controls(case):
    # independent: python-control's stability_margins on the same discrete loop, every
    # crossing (returnall=True) and its worst-case pick (the default).  Two conventions differ:
    # python-control lists a crossing at an undamped zero of L (|L| ~ 0, where the phase
    # jumps by 180 deg), and its frd fallback misses the crossing at a lightly damped
    # resonance, which is checked directly instead
    m, loop = _margins_and_loop(case)
    gm, pm, _, wpc, wgc, _ = ct.stability_margins(loop, returnall=True)
    band = (1e-5 * np.pi / TS, np.pi / TS * (1 - 1e-9))  # our grid: python-control may add 0
    inside = (np.asarray(wgc) > band[0]) & (np.asarray(wgc) < band[1])
    order = np.argsort(np.asarray(wgc)[inside])
    np.testing.assert_allclose(m.crossovers_hz, np.asarray(wgc)[inside][order] / (2 * np.pi),
                               rtol=1e-5)  # fmt: skip
    np.testing.assert_allclose(m.phase_margins_deg, np.asarray(pm)[inside][order], atol=1e-3)
    assert all(-180.0 < margin <= 180.0 for margin in m.phase_margins_deg)
    worst = int(np.argmin(np.abs(m.phase_margins_deg)))
    assert (m.crossover_hz, m.phase_margin_deg) == (
        m.crossovers_hz[worst],
        m.phase_margins_deg[worst],
    )
    for hz, margin in zip(m.phase_crossovers_hz, m.gain_margins, strict=True):
        _assert_phase_crossing(loop, hz, margin, wpc, gm)
    theirs = [w / (2 * np.pi) for w, g in zip(wpc, gm, strict=True)
              if band[0] < w < band[1] and g < 1e3]  # not at a zero of L  # fmt: skip
    for hz in theirs:
        assert np.min(np.abs(np.asarray(m.phase_crossovers_hz) / hz - 1)) < 1e-5
    assert m.phase_margin_deg == pytest.approx(pm[inside][order][np.argmin(np.abs(
        m.phase_margins_deg))], abs=1e-3)  # fmt: skip
    ours = np.abs(np.log(m.gain_margins)) if m.gain_margins else np.array([np.inf])
    assert np.isinf(m.gain_margin) or abs(np.log(m.gain_margin)) == np.min(ours)
