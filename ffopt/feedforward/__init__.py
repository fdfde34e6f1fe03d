"""Feedforward parameterisation (Definition 2): input shaper C_r = B, C_ff = Psi^T theta."""

from ffopt.feedforward.basis import (
    BasisFunction,
    DifferenceBasis,
    PolynomialBasis,
    basis_matrix,
    difference_matrix,
)
from ffopt.feedforward.parameterization import (
    FeedforwardDesign,
    TrueParameter,
    normalized_plant,
    structural_parameter,
    true_parameter,
)

__all__ = [
    "BasisFunction",
    "DifferenceBasis",
    "FeedforwardDesign",
    "PolynomialBasis",
    "TrueParameter",
    "basis_matrix",
    "difference_matrix",
    "normalized_plant",
    "structural_parameter",
    "true_parameter",
]
