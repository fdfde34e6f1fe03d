"""Normalised plant ``P = B/A`` with ``B(1) = 1``, and the true parameter theta0 (paper eq. 5).

With ``C_r = B`` and ``C_ff = A(theta)`` the reference-induced error (eq. 8) vanishes at
``A(theta) = A``; ``theta0`` solves ``sum_i psi_i theta0_i = A`` when ``A`` lies in the span of
the basis, and is otherwise its least-squares projection (flagged ``exact = False``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ffopt.lti import DiscreteTF


def normalized_plant(plant: DiscreteTF) -> tuple[np.ndarray, np.ndarray]:
    """``(B, A)`` with ``P = B/A`` and ``B(1) = sum(B) = 1`` (unit DC gain of the shaper)."""
    if not np.any(plant.num) or not np.all(np.isfinite(plant.num)):
        raise ValueError(
            "the sampled plant is numerically zero or not finite (under- or overflow of its "
            "coefficients): use physical values (e.g. the mass or gains)"
        )
    dc = float(np.sum(plant.num))
    if abs(dc) <= 1e-14 * float(np.sum(np.abs(plant.num))):
        raise ValueError(
            "the plant numerator has a zero at z = 1 (B(1) = 0), so it cannot be normalised "
            "to B(1) = 1; give the shaper coefficients explicitly"
        )
    return plant.num / dc, plant.den / dc


@dataclass(frozen=True)
class TrueParameter:
    """theta0 and how well the basis spans the plant denominator."""

    theta: np.ndarray
    relative_residual: float

    @property
    def exact(self) -> bool:
        return self.relative_residual < 1e-9


def true_parameter(denominator: np.ndarray, basis: np.ndarray) -> TrueParameter:
    """Least-squares ``theta0`` with ``basis.T @ theta0 ~= denominator`` (both zero-padded)."""
    length = max(denominator.size, basis.shape[1])
    a = np.pad(denominator, (0, length - denominator.size))
    g = np.pad(basis, ((0, 0), (0, length - basis.shape[1])))
    # Column scaling keeps the solve accurate when basis rows differ by orders of magnitude.
    scale = np.linalg.norm(g, axis=1)
    theta_scaled, *_ = np.linalg.lstsq((g / scale[:, None]).T, a, rcond=None)
    theta = theta_scaled / scale  # no cut-off: only the structure says a term is zero
    residual = np.linalg.norm(g.T @ theta - a) / max(np.linalg.norm(a), 1e-300)
    return TrueParameter(theta=theta, relative_residual=float(residual))


def structural_parameter(form, basis_functions, scale: float = 1.0) -> TrueParameter | None:
    """theta0 from the plant's difference form (:mod:`ffopt.feedforward.structure`) when every
    basis function is a difference ``(1 - q^-1)^n / Ts^n`` of its own order and together they
    cover every non-zero term of the plant: exact, with zeros only where the structure has
    them.  ``scale`` is ``c`` of a shaper ``c B``.  None otherwise (then
    :func:`true_parameter` fits the coefficients)."""
    orders = [getattr(b, "order", None) for b in basis_functions]
    if form is None or None in orders or len(set(orders)) != len(orders):
        return None
    terms = form.theta
    if any(t != 0.0 and n not in orders for n, t in enumerate(terms)):
        return None  # not in the span: the projection is a fit, not a structure
    theta = np.array([terms[n] if n < terms.size else 0.0 for n in orders]) * scale
    return TrueParameter(theta=theta, relative_residual=0.0)


@dataclass(frozen=True)
class FeedforwardDesign:
    """Everything the loop needs of the feedforward: shaper, basis matrix, start value."""

    shaper: np.ndarray  # C_r = B in q^-1, eq. (39)
    basis: np.ndarray  # (n_a, L) rows psi_i, eq. (40)
    basis_names: tuple[str, ...]
    theta_init: np.ndarray  # (n_a,)
    #: theta0, where the basis spans the plant denominator (else None: no true parameter)
    theta_true: TrueParameter | None
    #: the least-squares fit of the basis to A's coefficients (None without a plant shaper);
    #: equal to theta0 where that exists, otherwise only a coefficient-space projection
    theta_projection: TrueParameter | None = None
    #: ``a``: A normalised to the shaper (``ubar = a(q) y0`` exactly), None when unknown
    denominator: np.ndarray | None = None
    #: the basis in powers of ``w = 1 - q^-1``, (n_a, L) like ``basis`` (the output-error
    #: model's form, ffopt.kernel.output_error)
    difference_basis: np.ndarray | None = None
