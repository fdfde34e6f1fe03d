"""Time-optimal fourth-order (snap-limited) point-to-point profiles.

Reimplemented from the closed form of Lambrechts, Boerlage & Steinbuch (2005), ref. [1] of the
paper: a symmetric profile of piecewise-constant snap with phase durations ``t1`` (constant
snap), ``t2`` (constant jerk), ``t3`` (constant acceleration) and ``t4`` (constant velocity),
total duration ``8 t1 + 4 t2 + 2 t3 + t4``.  With the peak values

    j = s t1,   a = j (t1 + t2),   v = a (2 t1 + t2 + t3),   x = v (4 t1 + 2 t2 + t3 + t4)

each duration is the largest one that respects every bound, found in the order t1, t2, t3, t4.

For discrete time the move must last a whole number of samples.  When every phase already
does (to 1e-9 of a sample) it is kept as it is; otherwise the whole profile is stretched in
time by ``c = ceil(T / Ts) Ts / T`` (``T`` the continuous duration), which keeps the distance
and divides the peak velocity, acceleration, jerk and snap by ``c, c^2, c^3, c^4``: the move
ends within one sample of the continuous optimum with every limit kept.  The limits hold for
the finite differences of the sampled position too: the k-th backward difference over
``Ts^k`` is the k-th derivative averaged by a non-negative B-spline kernel of unit mass, so it
never exceeds the derivative's peak.  (Rounding every phase up on its own instead, as
Lambrechts et al. do for piecewise-constant discrete snap, can cost up to 15 samples: eight
``t1`` phases when ``t1 < Ts``.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ffopt.rootfind import bisect


@dataclass(frozen=True)
class Limits:
    """Bounds on |velocity| [m/s], |acceleration| [m/s^2], |jerk| [m/s^3], |snap| [m/s^4]."""

    velocity: float
    acceleration: float
    jerk: float
    snap: float


@dataclass(frozen=True)
class FourthOrderProfile:
    """A rest-to-rest move over ``distance`` (sign gives direction), described by its phases."""

    distance: float
    t1: float
    t2: float
    t3: float
    t4: float
    snap: float  # peak |snap| actually used (after discrete rounding)

    @property
    def duration(self) -> float:
        return 8 * self.t1 + 4 * self.t2 + 2 * self.t3 + self.t4

    @property
    def peaks(self) -> dict[str, float]:
        """Peak |jerk|, |acceleration|, |velocity| reached."""
        j = self.snap * self.t1
        a = j * (self.t1 + self.t2)
        v = a * (2 * self.t1 + self.t2 + self.t3)
        return {"snap": self.snap, "jerk": j, "acceleration": a, "velocity": v}

    def _segments(self) -> tuple[np.ndarray, np.ndarray]:
        """Durations and snap values of the 15 constant-snap segments."""
        t1, t2, t3, t4 = self.t1, self.t2, self.t3, self.t4
        half_d = [t1, t2, t1, t3, t1, t2, t1]
        half_s = [1, 0, -1, 0, -1, 0, 1]
        durations = np.array([*half_d, t4, *half_d])
        snaps = np.array([*half_s, 0, *(-s for s in half_s)], dtype=float)
        return durations, snaps * self.snap * math.copysign(1.0, self.distance)

    def evaluate(self, t: np.ndarray) -> np.ndarray:
        """``[position, velocity, acceleration, jerk]`` at times ``t`` (shape (4, len(t))).

        Exact piecewise-polynomial integration of the snap; before 0 the move is at rest at
        0, after ``duration`` at rest at ``distance``.
        """
        t = np.asarray(t, dtype=float)
        durations, snaps = self._segments()
        starts = np.concatenate([[0.0], np.cumsum(durations)])
        # state [x, v, a, j] at the start of each segment
        state = np.zeros((starts.size, 4))
        for i, (d, s) in enumerate(zip(durations, snaps, strict=True)):
            x, v, a, j = state[i]
            state[i + 1] = [
                x + v * d + a * d**2 / 2 + j * d**3 / 6 + s * d**4 / 24,
                v + a * d + j * d**2 / 2 + s * d**3 / 6,
                a + j * d + s * d**2 / 2,
                j + s * d,
            ]
        seg = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, durations.size - 1)
        tau = np.clip(t - starts[seg], 0.0, durations[seg])
        x0, v0, a0, j0 = state[seg].T
        s = snaps[seg]
        out = np.array(
            [
                x0 + v0 * tau + a0 * tau**2 / 2 + j0 * tau**3 / 6 + s * tau**4 / 24,
                v0 + a0 * tau + j0 * tau**2 / 2 + s * tau**3 / 6,
                a0 + j0 * tau + s * tau**2 / 2,
                j0 + s * tau,
            ]
        )
        out[:, t <= 0.0] = np.array([0.0, 0.0, 0.0, 0.0])[:, None]
        out[:, t >= self.duration] = np.array([self.distance, 0.0, 0.0, 0.0])[:, None]
        return out


def _continuous_timing(x: float, lim: Limits) -> tuple[float, float, float, float]:
    s, jm, am, vm = lim.snap, lim.jerk, lim.acceleration, lim.velocity
    # t1: constant-snap phase, limited by jerk, acceleration, velocity and distance (t2=t3=t4=0)
    t1 = min(jm / s, math.sqrt(am / s), (vm / (2 * s)) ** (1 / 3), (x / (8 * s)) ** 0.25)
    j = s * t1
    # t2: constant jerk; acceleration bound, velocity bound (t3 = 0), distance bound (t3 = t4 = 0)
    t2_acc = am / j - t1
    t2_vel = (-3 * t1 + math.sqrt(t1**2 + 4 * vm / j)) / 2

    # x = 2 j (t1 + t2) (2 t1 + t2)^2 is increasing in t2 and <= x at t2 = 0 by the t1 choice
    def dist2(t2):
        return 2 * j * (t1 + t2) * (2 * t1 + t2) ** 2 - x

    # x >= 2 j t2^3 bounds the distance-limited t2: keeps the bisection's bracket (and with it
    # its resolution) in scale when j is tiny (short moves: t1 = (x / 8 s)^(1/4))
    hi = min(max(t2_acc, t2_vel, 0.0), (x / (2 * j)) ** (1 / 3))
    if dist2(0.0) >= -1e-12 * x:  # t1 was already distance-limited (up to round-off)
        t2_dist = 0.0
    elif dist2(hi) <= 0.0:  # the distance bound is not active before the others
        t2_dist = hi
    else:
        t2_dist = bisect(dist2, 0.0, hi)
    t2 = max(0.0, min(t2_acc, t2_vel, t2_dist))
    a = j * (t1 + t2)
    # t3: constant acceleration; velocity bound, distance bound (t4 = 0)
    c1 = 2 * t1 + t2
    t3_vel = vm / a - c1
    t3_dist = (-3 * c1 + math.sqrt(c1**2 + 4 * x / a)) / 2
    t3 = max(0.0, min(t3_vel, t3_dist))
    v = a * (c1 + t3)
    # t4: constant velocity covers the rest of the distance
    t4 = max(0.0, x / v - (4 * t1 + 2 * t2 + t3))
    return t1, t2, t3, t4


def fourth_order_profile(
    distance: float, limits: Limits, sample_time: float | None = None
) -> FourthOrderProfile:
    """The time-optimal profile for ``distance`` within ``limits``.

    With ``sample_time`` the move lasts a whole number of samples, within one sample of the
    continuous optimum, with the distance met exactly and every limit kept (module docstring).
    """
    x = abs(float(distance))
    if x == 0.0:
        return FourthOrderProfile(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    t1, t2, t3, t4 = _continuous_timing(x, limits)
    snap = limits.snap
    if sample_time is not None:
        samples = [ti / sample_time for ti in (t1, t2, t3, t4)]
        if all(abs(n - round(n)) < 1e-9 for n in samples) and round(samples[0]) >= 1:
            # whole samples already (up to round-off): snap them there
            t1, t2, t3, t4 = (round(n) * sample_time for n in samples)
        else:  # stretch the whole profile in time to the next whole number of samples
            total = 8 * t1 + 4 * t2 + 2 * t3 + t4
            samples = max(1, math.ceil(total / sample_time - 1e-9))  # at least one sample
            stretch = samples * sample_time / total
            t1, t2, t3, t4 = (ti * stretch for ti in (t1, t2, t3, t4))
        snap = x / (t1 * (t1 + t2) * (2 * t1 + t2 + t3) * (4 * t1 + 2 * t2 + t3 + t4))
    return FourthOrderProfile(float(distance), t1, t2, t3, t4, snap)
