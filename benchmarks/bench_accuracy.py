"""Accuracy of the loop's numerical form against a 50-digit reference (docs/theory.md §1b).

For each plant and sample rate this prints the largest relative error of

* the discrete frequency response ``P(e^{j omega Ts})`` on 60 frequencies from 0.1 Hz to 0.95
  of Nyquist (and at each mode),
* the step response over the first 2000 samples (against its largest value),
* the closed-loop poles with the paper's controller (eq. 38, Tustin; for (s + 0.1)^4 the
  plant's own poles),

once for ffopt's delta state space (``statespace``, what the kernel, the margins and the
theory use) and once for the expanded q^-1 polynomials stored in the files (``polynomials``).

The reference is computed independently with mpmath at 50 digits from the same continuous
model: ``A_d = expm(A Ts)`` and ``B_d = int_0^Ts e^{A t} dt B`` from one exponential of the
augmented matrix (shift form, not delta form), ``C (zI - A_d)^-1 B_d`` by LU in 50 digits, the
step response by the recursion in 50 digits and the poles by mpmath's eig.  Run:
``python benchmarks/bench_accuracy.py`` (about a minute).
"""

from __future__ import annotations

import math

import mpmath as mp
import numpy as np

from ffopt.lti import closed_loop_poles
from ffopt.statespace import closed_loop
from ffopt.systems import ContinuousTransferFunction, FlexibleMode, FlexiblePlant

mp.mp.dps = 50
RATES = (1e3, 1e4, 2e4, 5e4)
CONTROLLER = ContinuousTransferFunction((1.9e8, 2.9849e9), (1.0, 1.3e4, 3.2e6), "tustin")


def continuous_modal(plant: FlexiblePlant):
    """The flexible plant as a continuous (A, B, C) in mpmath: rigid body and each mode."""
    blocks = [([[0, 1], [0, 0]], [0, mp.mpf(1) / plant.mass], [1, 0])]
    for mode in plant.modes:
        w = 2 * mp.pi * mp.mpf(mode.frequency)
        blocks.append(([[0, 1], [-w * w, -2 * mp.mpf(mode.damping) * w]], [0, 1],
                       [mp.mpf(mode.gain), mp.mpf(mode.velocity_gain)]))  # fmt: skip
    return _block_diagonal(blocks)


def continuous_companion(num, den):
    """``num(s)/den(s)`` (strictly proper) as a controllable companion form in mpmath."""
    den = [mp.mpf(x) for x in den]
    num = [mp.mpf(x) for x in num]
    lead = den[0]
    den = [x / lead for x in den]
    num = [x / lead for x in num]
    n = len(den) - 1
    num = [mp.mpf(0)] * (n - len(num)) + num
    a = [[mp.mpf(0)] * n for _ in range(n)]
    for i in range(n - 1):
        a[i][i + 1] = mp.mpf(1)
    a[n - 1] = [-den[n - j] for j in range(n)]
    b = [mp.mpf(0)] * (n - 1) + [mp.mpf(1)]
    c = [num[n - 1 - j] for j in range(n)]
    return mp.matrix(a), mp.matrix(b), mp.matrix([c])


def _block_diagonal(blocks):
    n = sum(len(b) for _, b, _ in blocks)
    a = mp.zeros(n, n)
    b = mp.zeros(n, 1)
    c = mp.zeros(1, n)
    i = 0
    for ab, bb, cb in blocks:
        m = len(bb)
        for r in range(m):
            for s in range(m):
                a[i + r, i + s] = ab[r][s]
            b[i + r] = bb[r]
            c[0, i + r] = cb[r]
        i += m
    return a, b, c


def zoh_reference(a, b, ts):
    n = a.rows
    aug = mp.zeros(n + 1, n + 1)
    for i in range(n):
        for j in range(n):
            aug[i, j] = a[i, j] * ts
        aug[i, n] = b[i] * ts
    e = mp.expm(aug)
    return e[:n, :n], e[:n, n]


def tustin_reference(num, den, ts):
    """The controller sampled by Tustin in 50 digits; it is proper, so D is split off first."""
    den_m = [mp.mpf(x) for x in den]
    num_m = [mp.mpf(x) for x in num]
    num_m = [mp.mpf(0)] * (len(den_m) - len(num_m)) + num_m
    d = num_m[0] / den_m[0]
    strictly = [num_m[i] - d * den_m[i] for i in range(1, len(den_m))]
    a, b, c = continuous_companion(strictly, den_m)
    n = a.rows
    ima = mp.eye(n) - a * (ts / 2)
    inv = mp.inverse(ima)
    ad = inv * (mp.eye(n) + a * (ts / 2))
    bd = inv * (b * ts)
    cd = c * inv
    dd = d + (c * bd)[0] / 2
    return ad, bd, cd, dd


def response(ad, bd, c, omega, ts):
    n = ad.rows
    out = []
    for w in omega:
        z = mp.exp(1j * mp.mpf(w) * ts)
        x = mp.lu_solve(z * mp.eye(n) - ad, bd)
        out.append(complex((c * x)[0]))
    return np.array(out)


def step(ad, bd, c, samples):
    x = mp.zeros(ad.rows, 1)
    y = []
    for _ in range(samples):
        y.append(float((c * x)[0]))
        x = ad * x + bd
    return np.array(y)


def closed_poles_reference(ad, bd, cp, controller):
    acd, bcd, ccd, dcd = controller
    n_p, n_c = ad.rows, acd.rows
    m = mp.zeros(n_p + n_c, n_p + n_c)
    for i in range(n_p):
        for j in range(n_p):
            m[i, j] = ad[i, j] - bd[i] * dcd * cp[0, j]
        for j in range(n_c):
            m[i, n_p + j] = bd[i] * ccd[0, j]
    for i in range(n_c):
        for j in range(n_p):
            m[n_p + i, j] = -bcd[i] * cp[0, j]
        for j in range(n_c):
            m[n_p + i, n_p + j] = acd[i, j]
    ev = mp.eig(m, left=False, right=False)
    return np.array([complex(v) for v in ev])


def matched_error(ours, exact) -> float:
    """Largest relative error after pairing each exact pole with the nearest computed one."""
    ours = list(ours)
    worst = 0.0
    for p in exact:
        i = int(np.argmin([abs(q - p) for q in ours]))
        worst = max(worst, abs(ours.pop(i) - p) / abs(p))
    return worst


def cases():
    flexible = FlexiblePlant(2.5, (FlexibleMode(60.0, 0.02, 0.1),))
    two_modes = FlexiblePlant(2.5, (FlexibleMode(60.0, 0.02, 0.1), FlexibleMode(180.0, 0.02, 0.05)))
    slow = ContinuousTransferFunction((1.0,), (1.0, 0.4, 0.06, 0.004, 1e-4), "zoh")
    return [
        ("configs/flexible.yaml plant", flexible, continuous_modal(flexible), True),
        ("rigid body + 60 and 180 Hz modes", two_modes, continuous_modal(two_modes), True),
        ("(s + 0.1)^4", slow, continuous_companion(slow.num, slow.den), False),
    ]


def main() -> None:
    print("| plant | rate | form | frequency response | step response | poles |")
    print("|---|---|---|---|---|---|")
    for name, plant, (a, b, c), with_loop in cases():
        for rate in RATES:
            ts = 1.0 / rate
            tsm = mp.mpf(ts)
            ad, bd = zoh_reference(a, b, tsm)
            hz = list(np.geomspace(0.1, 0.95 * rate / 2, 60))
            hz += [m.frequency for m in getattr(plant, "modes", ())]
            omega = 2 * math.pi * np.array(hz)
            exact = response(ad, bd, c, omega, tsm)
            y_exact = step(ad, bd, c, 2000)
            if with_loop:
                ctrl = tustin_reference(CONTROLLER.num, CONTROLLER.den, tsm)
                poles_exact = closed_poles_reference(ad, bd, c, ctrl)
            else:
                poles_exact = np.array([complex(v) for v in mp.eig(ad, left=False, right=False)])
            ss = plant.state_space(ts)
            tf = plant.discretize(ts)
            if with_loop:
                ours_poles = closed_loop(ss, CONTROLLER.state_space(ts)).poles()
                tf_poles = closed_loop_poles(tf, CONTROLLER.discretize(ts))
            else:
                ours_poles = 1.0 + np.linalg.eigvals(ss.delta)
                tf_poles = np.roots(tf.den)
            from scipy.signal import lfilter

            forms = {
                "statespace": (ss.frequency_response(omega), ss.simulate(np.ones(2000)),
                               ours_poles),
                "polynomials": (tf.frequency_response(omega),
                                lfilter(tf.num, tf.den, np.ones(2000)), tf_poles),
            }  # fmt: skip
            scale = np.max(np.abs(y_exact))
            for form, (h, y, poles) in forms.items():
                fr = np.max(np.abs(h - exact) / np.abs(exact))
                st = np.max(np.abs(y - y_exact)) / scale
                pe = matched_error(poles, poles_exact)
                print(f"| {name} | {rate / 1e3:g} kHz | {form} | {fr:.1e} | {st:.1e} | {pe:.1e} |")


if __name__ == "__main__":
    main()
