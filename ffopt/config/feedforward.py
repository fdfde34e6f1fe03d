"""The config's feedforward model (``feedforward``): basis functions, input shaper, initial
parameter (Definition 2)."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, ValidationError, WrapValidator

from ffopt.config.base import Coefficients, Context, FiniteFloat, Problems, _Model
from ffopt.feedforward.basis import DERIVATIVE_ORDERS, DifferenceBasis, PolynomialBasis
from ffopt.simulation.experiment import PLANT_NUMERATOR


def _one_message(message: str):
    """Collapse a union's per-member errors into one readable message."""

    def validate(value, handler):
        try:
            return handler(value)
        except ValidationError:
            raise ValueError(message) from None

    return WrapValidator(validate)


BasisName = Literal["position", "velocity", "acceleration", "jerk", "snap"]
BasisEntry = Annotated[
    BasisName | Coefficients,
    _one_message(f"must be one of {', '.join(DERIVATIVE_ORDERS)} or a list of q^-1 coefficients"),
]
Shaper = Annotated[
    Literal["plant_numerator", "rigid_body"] | Coefficients,
    _one_message("must be 'plant_numerator', 'rigid_body' or a list of q^-1 coefficients"),
]


class FeedforwardConfig(_Model):
    """``C_r = B`` (shaper) and ``C_ff = Psi^T theta`` (Definition 2)."""

    basis: list[BasisEntry] = Field(min_length=1, description="basis functions psi_i (eq. 6)")
    shaper: Shaper = Field(PLANT_NUMERATOR, description="input shaper C_r (eq. 39)")
    theta_init: list[FiniteFloat] = Field(
        description="initial parameter, one value per basis function"
    )

    def problems(self, context: Context | None = None) -> Problems:
        out: Problems = []
        for i, entry in enumerate(self.basis):
            if not isinstance(entry, str) and not any(entry):
                out.append((("basis", i), "all coefficients are zero: not a basis function"))
        if not isinstance(self.shaper, str) and not any(self.shaper):
            out.append((("shaper",), "all coefficients are zero: C_r = 0 gives no reference"))
        return out

    def basis_functions(self) -> tuple:
        return tuple(
            DifferenceBasis(entry, DERIVATIVE_ORDERS[entry])
            if isinstance(entry, str)
            else PolynomialBasis(f"psi{i + 1}", tuple(entry))
            for i, entry in enumerate(self.basis)
        )
