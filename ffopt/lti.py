"""Discrete SISO transfer functions in the backward shift operator, and loop analysis.

Convention: ``num[i]`` and ``den[i]`` multiply ``q^-i``; ``den[0] != 0``.  All functions are
plain and side-effect free.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from math import comb

import numpy as np

from ffopt.rootfind import bisect


def _as_poly(c) -> np.ndarray:
    arr = np.atleast_1d(np.asarray(c, dtype=float))
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError("a polynomial must be a non-empty 1-D coefficient list")
    return arr


def poly_mul(a, b) -> np.ndarray:
    """Product of two polynomials in q^-1."""
    return np.convolve(_as_poly(a), _as_poly(b))


def poly_add(a, b) -> np.ndarray:
    """Sum of two polynomials in q^-1 (padded to the longer one)."""
    a, b = _as_poly(a), _as_poly(b)
    n = max(a.size, b.size)
    return np.pad(a, (0, n - a.size)) + np.pad(b, (0, n - b.size))


def padded_rows(polys) -> np.ndarray:
    """Polynomials as the rows of one array, zero-padded to the longest (n_polys, max length)."""
    out = np.zeros((len(polys), max(np.size(p) for p in polys)))
    for i, p in enumerate(polys):
        out[i, : np.size(p)] = p
    return out


@dataclass(frozen=True)
class DiscreteTF:
    """``num(q^-1) / den(q^-1)`` with ``den[0] == 1`` after normalisation."""

    num: np.ndarray
    den: np.ndarray
    sample_time: float

    def __post_init__(self) -> None:
        num, den = _as_poly(self.num), _as_poly(self.den)
        if den[0] == 0.0:
            raise ValueError("den[0] must be non-zero (the system must be causal)")
        object.__setattr__(self, "num", num / den[0])
        object.__setattr__(self, "den", den / den[0])

    @property
    def strictly_proper(self) -> bool:
        """True when ``num[0] == 0``: the output at k depends on inputs up to k-1 only."""
        return bool(self.num[0] == 0.0)

    def frequency_response(self, omega) -> np.ndarray:
        """Complex response at angular frequencies ``omega`` [rad/s], ``z = exp(j omega Ts)``."""
        zinv = np.exp(-1j * np.asarray(omega, dtype=float) * self.sample_time)
        return np.polyval(self.num[::-1], zinv) / np.polyval(self.den[::-1], zinv)


def _binomial_power(sign: float, power: int) -> np.ndarray:
    """Coefficients of ``(1 + sign q^-1)^power``."""
    return np.array([comb(power, j) * sign**j for j in range(power + 1)])


def _tustin(num: np.ndarray, den: np.ndarray, sample_time: float) -> tuple[np.ndarray, ...]:
    """Substitute ``s = (2/Ts) (1 - q^-1)/(1 + q^-1)`` and clear ``(1 + q^-1)^n``, exactly."""
    n = den.size - 1
    c = 2.0 / sample_time

    def substitute(p):
        p = np.pad(p, (n + 1 - p.size, 0))  # descending powers of s, degree n
        out = np.zeros(n + 1)
        for i, coef in enumerate(p):
            power = n - i  # coef * s^power
            out += coef * c**power * np.convolve(_binomial_power(-1.0, power),
                                                 _binomial_power(1.0, n - power))  # fmt: skip
        return out

    return substitute(num), substitute(den)


def _zoh(num: np.ndarray, den: np.ndarray, sample_time: float) -> tuple[np.ndarray, ...]:
    """Exact sampling behind a zero-order hold, via the controllable canonical state space."""
    from scipy.linalg import expm  # only here: keeps scipy off the start-up path

    lead = den[0]
    den = den / lead
    num = np.pad(num / lead, (den.size - num.size, 0))
    n = den.size - 1
    if n == 0:
        return num.copy(), den.copy()
    d = num[0]
    c = (num[1:] - d * den[1:])[::-1]  # C for the companion form below
    a = np.zeros((n, n))
    a[-1, :] = -den[1:][::-1]
    a[:-1, 1:] = np.eye(n - 1)
    b = np.zeros(n)
    b[-1] = 1.0
    aug = np.zeros((n + 1, n + 1))
    aug[:n, :n] = a * sample_time
    aug[:n, n] = b * sample_time
    phi = expm(aug)
    ad, bd = phi[:n, :n], phi[:n, n]
    # den = det(zI - Ad); num from the Markov parameters h[0] = D, h[k] = C Ad^(k-1) Bd as
    # num[k] = sum_j den[j] h[k-j].  Unlike poly(A - B C) + (D - 1) poly(A) this does not
    # cancel O(1) terms to get coefficients of O(Ts^2).
    # den = prod (1 - e^{p_i Ts} q^-1) from the continuous poles: the eigenvalues of Ad (a
    # matrix exponential of a companion matrix) lose ~7 digits of 1 - e^{p Ts} for slow poles,
    # which the low-frequency response divides by
    den_z = np.real(np.poly(np.exp(np.roots(den) * sample_time)))
    h = np.empty(n + 1)
    h[0] = d
    x = bd.copy()
    for k in range(1, n + 1):
        h[k] = c @ x
        x = ad @ x
    num_z = np.array([den_z[: k + 1] @ h[k::-1] for k in range(n + 1)])
    return num_z, den_z


def continuous_to_discrete(num, den, sample_time: float, method: str) -> DiscreteTF:
    """Discretise a continuous ``num(s)/den(s)`` (descending powers of s).

    ``method`` is ``"zoh"`` (exact for piecewise-constant inputs) or ``"tustin"`` (bilinear,
    no pre-warping).  Both give ``len(num) == len(den)`` coefficients in descending powers of
    z, which read as coefficients of ``q^-i`` after dividing by ``z^n``.
    """
    num, den = _as_poly(num), _as_poly(den)
    num = np.trim_zeros(num, "f") if np.any(num) else np.array([0.0])
    den = np.trim_zeros(den, "f")
    if den.size == 0:
        raise ValueError("den must have a non-zero coefficient")
    if num.size > den.size:
        raise ValueError("the transfer function must be proper (deg num <= deg den)")
    if method == "tustin":
        numd, dend = _tustin(num, den, sample_time)
    elif method == "zoh":
        numd, dend = _zoh(num, den, sample_time)
    else:
        raise ValueError(f"unknown discretization {method!r}")
    # round-off of ~1e-17 where the exact coefficient is zero (ZOH's strict properness)
    scale = max(np.max(np.abs(numd)), 1e-300)
    numd = np.where(np.abs(numd) < 1e-13 * scale, 0.0, numd)
    return DiscreteTF(numd, dend, sample_time)


def closed_loop_characteristic(plant: DiscreteTF, controller: DiscreteTF) -> np.ndarray:
    """``A_p D_c + B_p N_c``: the denominator of S = 1 / (1 + P C_fb)."""
    return poly_add(poly_mul(plant.den, controller.den), poly_mul(plant.num, controller.num))


def closed_loop_poles(plant: DiscreteTF, controller: DiscreteTF) -> np.ndarray:
    """Closed-loop poles in z from the discrete polynomials."""
    char = np.trim_zeros(closed_loop_characteristic(plant, controller), "b")
    return np.roots(char) if char.size > 1 else np.array([])


@dataclass(frozen=True)
class LoopMargins:
    """Classical margins of the loop gain ``L = P C_fb`` (discrete, up to Nyquist).

    Every gain crossover (``|L| = 1``) with its phase margin ``180 + arg L``, and every phase
    crossover (``arg L = -180`` mod 360) with its gain margin ``1/|L|`` (below 1 where lowering
    the gain destabilises: a conditionally stable loop), in ascending frequency.  The scalars
    are the worst of them, as python-control's ``stability_margins`` picks them: the phase
    margin smallest in magnitude (at ``crossover_hz``) and the gain margin closest to 0 dB
    (at ``phase_crossover_hz``; ``inf`` when the phase never reaches -180 degrees).
    """

    crossover_hz: float
    phase_margin_deg: float
    gain_margin: float
    phase_crossover_hz: float
    closed_loop_stable: bool
    max_pole_magnitude: float
    crossovers_hz: tuple[float, ...] = ()
    phase_margins_deg: tuple[float, ...] = ()
    phase_crossovers_hz: tuple[float, ...] = ()
    gain_margins: tuple[float, ...] = ()

    @property
    def gain_margin_db(self) -> float:
        return decibels(self.gain_margin)

    @property
    def gain_margins_db(self) -> tuple[float, ...]:
        return tuple(decibels(g) for g in self.gain_margins)

    @property
    def lower_gain_margins(self) -> tuple[tuple[float, float], ...]:
        """``(frequency [Hz], gain margin [dB])`` of every phase crossover whose gain margin
        is below 0 dB: lowering the gain that much destabilises the loop."""
        return lower_gain_margins(self.phase_crossovers_hz, self.gain_margins_db)

    @property
    def conditionally_stable(self) -> bool:
        """Stable, but unstable for a lower gain (a gain margin below 0 dB)."""
        return self.closed_loop_stable and bool(self.lower_gain_margins)


def lower_gain_margins(frequencies, gains_db) -> tuple[tuple[float, float], ...]:
    """``(frequency [Hz], gain margin [dB])`` of the phase crossovers whose gain margin is
    below 0 dB: the loop's, or as stored in a result file (``/model/gain_margins_db``)."""
    pairs = zip(np.atleast_1d(frequencies), np.atleast_1d(gains_db), strict=True)
    return tuple((float(f), float(db)) for f, db in pairs if -math.inf < db < 0)


def conditional_stability_text(lower: tuple[tuple[float, float], ...]) -> str:
    """``conditionally stable: lowering the gain by 18.7 dB (at 18.5 Hz) destabilises it``."""
    f, db = max(lower, key=lambda item: item[1])  # the smallest reduction that destabilises
    return (f"conditionally stable: lowering the gain by {-db:.1f} dB (at {f:.1f} Hz) "
            "destabilises it")  # fmt: skip


def decibels(gain: float) -> float:
    """``20 log10(gain)``; -inf for a gain of 0."""
    return 20.0 * math.log10(gain) if gain > 0 else -math.inf


#: Radians by which a refined phase crossover may miss -180 deg (mod 360): a true crossing is
#: refined to the last digit (about 1e-12 rad off), a step of the phase through a zero of the
#: loop on the unit circle stays about 90 deg off.
PHASE_RESIDUAL = 1e-6


def loop_margins(plant, controller, points: int = 20000) -> LoopMargins:
    """Crossover frequency, phase and gain margin, and closed-loop stability.

    ``plant`` and ``controller`` are :class:`~ffopt.statespace.DeltaStateSpace` (the loop's
    numerical form): frequency responses and closed-loop poles come from it, never from the
    roots of expanded polynomials (which put a stable 20 kHz loop's pole at 1.00047).  A
    :class:`DiscreteTF` is taken as the difference equation it describes.

    The frequency grid is log-spaced from ``1e-5`` of Nyquist to just below Nyquist and
    scanned with :meth:`~ffopt.statespace.DeltaStateSpace.scan_response`; each crossing
    found on it is refined by bisection to the last digit, on the response from
    :meth:`~ffopt.statespace.DeltaStateSpace.frequency_response` (one LAPACK solve per
    frequency), so the grid decides only where to look.
    """
    from ffopt.statespace import closed_loop, from_polynomials

    if isinstance(plant, DiscreteTF):  # a description given as polynomials: used as given
        plant = from_polynomials(plant.num, plant.den, plant.sample_time)
    if isinstance(controller, DiscreteTF):
        controller = from_polynomials(controller.num, controller.den, controller.sample_time)
    ts = plant.sample_time
    nyquist = math.pi / ts
    omega = np.geomspace(1e-5 * nyquist, nyquist * (1 - 1e-9), points)

    def loop(w):
        return plant.frequency_response(w) * controller.frequency_response(w)

    response = plant.scan_response(omega) * controller.scan_response(omega)  # brackets only
    if not np.all(np.isfinite(response)):
        raise OverflowError(
            "the loop's frequency response is not finite: plant and feedback gains over- or "
            "underflow double precision; use physical values (mass, gains, frequencies)"
        )
    magnitude = np.abs(response)
    phase = np.unwrap(np.angle(response))

    def refine(values, level):
        idx = np.nonzero(np.diff(np.sign(values - level)) != 0)[0]
        return idx

    def phase_at(w):
        """The exact phase at ``w``, on the branch of the unwrapped grid."""
        exact = np.angle(loop(w))
        ref = np.interp(w, omega, phase)
        return exact + 2 * math.pi * round((ref - exact) / (2 * math.pi))

    # every gain crossover |L| = 1, each refined, with its phase margin: 180 deg plus the phase
    # taken modulo 360 into (-180, 180] (the unwrapped phase starts from np.angle at the lowest
    # frequency, 360 deg off whenever the low-frequency phase is below -180 deg: PID on a mass)
    crossovers, phase_margins = [], []
    for i in refine(np.log(np.maximum(magnitude, 1e-300)), 0.0):
        w = bisect(lambda w: np.log(abs(loop(w))), omega[i], omega[i + 1])
        crossovers.append(float(w / (2 * math.pi)))
        phase_margins.append(float(180.0 - ((180.0 - (math.degrees(phase_at(w)) + 180.0)) % 360.0)))
    # every phase crossover of -180 deg (mod 360), with its gain margin 1/|L| (below 1: a lower
    # gain margin, a conditionally stable loop)
    shifted = (phase + math.pi) / (2 * math.pi)
    phase_crossovers, gain_margins = [], []
    for i in np.nonzero(np.diff(np.floor(shifted)) != 0)[0]:
        up = shifted[i + 1] > shifted[i]
        level = math.floor(shifted[i + 1]) if up else math.floor(shifted[i])
        target = 2 * math.pi * level - math.pi
        w = bisect(lambda w, t=target: phase_at(w) - t, omega[i], omega[i + 1])
        value = loop(w)
        if abs(math.remainder(np.angle(value) - target, 2 * math.pi)) > PHASE_RESIDUAL:
            # no crossing: the grid's phase stepped by about 180 deg through a zero of L on
            # the unit circle (a ZOH'd rigid body's or a Tustin controller's zero at z = -1,
            # where |L| is at its rounding level), and the bisection closed in on that step
            continue
        phase_crossovers.append(float(w / (2 * math.pi)))
        gain_margins.append(float(1.0 / abs(value)))
    # the worst of each, as python-control's stability_margins: the phase margin smallest in
    # magnitude, the gain margin closest to 0 dB
    pm_i = int(np.argmin(np.abs(phase_margins))) if phase_margins else None
    gm_i = int(np.argmin(np.abs(np.log(gain_margins)))) if gain_margins else None

    loop_matrix = closed_loop(plant, controller)
    max_pole = loop_matrix.max_pole_magnitude()
    return LoopMargins(
        crossover_hz=math.nan if pm_i is None else crossovers[pm_i],
        phase_margin_deg=math.nan if pm_i is None else phase_margins[pm_i],
        gain_margin=math.inf if gm_i is None else gain_margins[gm_i],
        phase_crossover_hz=math.nan if gm_i is None else phase_crossovers[gm_i],
        closed_loop_stable=loop_matrix.stable(),
        max_pole_magnitude=max_pole,
        crossovers_hz=tuple(crossovers),
        phase_margins_deg=tuple(phase_margins),
        phase_crossovers_hz=tuple(phase_crossovers),
        gain_margins=tuple(gain_margins),
    )
