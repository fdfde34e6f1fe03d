"""Basis functions psi_i(q^-1) of the feedforward controller (paper eqs. 2, 6, 29, 40)."""

from __future__ import annotations

from dataclasses import dataclass
from math import comb
from typing import Protocol, runtime_checkable

import numpy as np

#: Longest q^-1 filter (basis function or shaper) ffopt runs.  The compiled kernel unrolls the
#: filters, specialised on each length: a new length of 256 taps compiles in about 9 s, 1000
#: taps in about 20 s, 5000 in minutes and over a gigabyte.
MAX_FILTER_TAPS = 256
#: Named derivative bases: order of the backward difference that approximates d^n/dt^n.
DERIVATIVE_ORDERS = {"position": 0, "velocity": 1, "acceleration": 2, "jerk": 3, "snap": 4}
#: The unit of each named basis's parameter: u [N] = theta * d^n y / dt^n, y in m.
PARAMETER_UNITS = {"position": "N/m", "velocity": "N s/m", "acceleration": "kg", "jerk": "kg s",
                   "snap": "kg s^2"}  # fmt: skip


@runtime_checkable
class BasisFunction(Protocol):
    """One basis function: an FIR filter in q^-1 and a readable name."""

    name: str

    def coefficients(self, sample_time: float) -> np.ndarray:
        """Coefficients ``a_n^j`` of eq. (29): ``psi_n = sum_j a_n^j q^-j``."""
        ...

    def difference_coefficients(self, sample_time: float) -> np.ndarray:
        """The same filter in powers of ``w = 1 - q^-1`` (as many coefficients): what the
        output-error model simulates (ffopt.kernel.output_error)."""
        ...


@dataclass(frozen=True)
class DifferenceBasis:
    """``(1 - q^-1)^order / Ts^order``; order 2 is the paper's acceleration basis (eq. 40)."""

    name: str
    order: int

    def coefficients(self, sample_time: float) -> np.ndarray:
        n = self.order
        c = np.array([(-1.0) ** j * comb(n, j) for j in range(n + 1)])
        return c / sample_time**n

    def difference_coefficients(self, sample_time: float) -> np.ndarray:
        out = np.zeros(self.order + 1)
        out[self.order] = 1.0 / sample_time**self.order  # exactly w^n / Ts^n
        return out


@dataclass(frozen=True)
class PolynomialBasis:
    """An explicit coefficient list in q^-1, used as given."""

    name: str
    values: tuple[float, ...]

    def coefficients(self, sample_time: float) -> np.ndarray:
        return np.asarray(self.values, dtype=float)

    def difference_coefficients(self, sample_time: float) -> np.ndarray:
        return to_difference(self.coefficients(sample_time))


def to_difference(coefficients: np.ndarray) -> np.ndarray:
    """q^-1 coefficients ``c_l`` in powers of ``w = 1 - q^-1``: ``q^-l = (1 - w)^l``, so the
    coefficient of ``w^n`` is ``(-1)^n sum_l C(l, n) c_l``."""
    c = np.asarray(coefficients, dtype=float)
    return np.array([(-1.0) ** n * sum(comb(lag, n) * c[lag] for lag in range(n, c.size))
                     for n in range(c.size)])  # fmt: skip


def basis_matrix(basis: tuple[BasisFunction, ...], sample_time: float) -> np.ndarray:
    """Stack the basis coefficients into ``(n_a, L)``, zero-padded: row n is ``Gamma_a[:, n]^T``.

    This is the transpose of the paper's Gamma_a (eq. 31): ``phi(k) = G @ [y(k) .. y(k-L+1)]``.
    """
    rows = [np.asarray(b.coefficients(sample_time), dtype=float) for b in basis]
    length = max(r.size for r in rows)
    return np.array([np.pad(r, (0, length - r.size)) for r in rows])


def difference_matrix(basis: tuple[BasisFunction, ...], sample_time: float) -> np.ndarray:
    """:func:`basis_matrix` in powers of ``w = 1 - q^-1``, ``(n_a, L)`` zero-padded alike."""
    rows = [np.asarray(b.difference_coefficients(sample_time), dtype=float) for b in basis]
    length = max(max(r.size for r in rows), basis_matrix(basis, sample_time).shape[1])
    return np.array([np.pad(r, (0, length - r.size)) for r in rows])
