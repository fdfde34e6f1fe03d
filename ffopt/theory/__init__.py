"""First-order theory of the batch estimates under measurement noise (paper Section III,
docs/theory.md §3-§4): the corrected bias theorem for LS, the IV mean, and their spread."""

from ffopt.theory.bias import BiasPrediction, predict_batch_ls, predicted_estimate
from ffopt.theory.spread import predict, predict_batch_iv

__all__ = [
    "BiasPrediction",
    "predict",
    "predict_batch_iv",
    "predict_batch_ls",
    "predicted_estimate",
]
