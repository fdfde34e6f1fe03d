"""theta0 from the plant's structure, exact at every sample rate (docs/theory.md §2).

A plant sampled behind a ZOH has ``A(q) = prod_i (1 - e^{p_i Ts} q^-1)`` over its continuous
poles ``p_i``.  Written in powers of ``w = 1 - q^-1`` (the difference basis, ``psi_n = w^n /
Ts^n``), each factor is ``-expm1(p_i Ts) + e^{p_i Ts} w``: no cancellation, so the coefficients
keep every digit, where the expanded q^-1 coefficients (about ``2^n / Ts^n`` each, summing to
``A(1) ~ p Ts``) lose them.  A pole at ``s = 0`` gives the factor ``w`` exactly: the terms below
the number of integrators ``r`` are zero by structure.  With ``B(1)`` from the continuous gain
(``lim (1 - z^-1)^r P(z) = Ts^r lim s^r P(s)`` for a ZOH), theta0 in the difference basis is

    theta_n = (c_n / c_r) Ts^(n - r) / K,    K = lim_{s -> 0} s^r P(s)

with ``theta_r = 1/K`` exactly (the mass for a rigid body, the stiffness for a spring).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class DifferenceForm:
    """theta in the difference basis: ``A/B(1) = sum_n theta[n] (1 - q^-1)^n / Ts^n``;
    ``theta[n]`` is zero by structure below the integrators and above the plant's order."""

    theta: np.ndarray  # (order + 1,)


def polished_roots(den: np.ndarray) -> np.ndarray:
    """Roots of ``den`` (descending powers), each simple root refined by two Newton steps on
    the polynomial itself (a small root of a stiff polynomial then keeps its relative digits)."""
    roots = np.roots(den).astype(complex)
    deriv = np.polyder(den)
    for i, z in enumerate(roots):
        others = np.delete(roots, i)
        if others.size and np.min(np.abs(others - z)) < 1e-6 * max(abs(z), 1e-300):
            continue  # a multiple root: Newton would not converge quadratically
        for _ in range(2):
            slope = np.polyval(deriv, z)
            if slope == 0:
                break
            z = z - np.polyval(den, z) / slope
        roots[i] = z
    return roots


def difference_form(poles, integrators: int, inverse_gain: float,
                    sample_time: float) -> DifferenceForm:  # fmt: skip
    """The difference form of a ZOH-sampled plant with non-zero continuous ``poles``, ``r =
    integrators`` poles at zero and ``1/K = inverse_gain`` (module docstring)."""
    ts = sample_time
    c = np.array([1.0 + 0j])
    for p in np.asarray(poles, dtype=complex):
        # 1 - e^{p Ts} q^-1 = -expm1(p Ts) + e^{p Ts} w
        c = np.convolve(c, [-np.expm1(p * ts), np.exp(p * ts)])
    c = c.real
    n_total = integrators + c.size - 1
    theta = np.zeros(n_total + 1)
    for n in range(c.size):
        theta[integrators + n] = (c[n] / c[0]) * ts**n * inverse_gain
    theta[integrators] = inverse_gain
    return DifferenceForm(theta)
