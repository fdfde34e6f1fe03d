"""First-order theory of the batch estimates under measurement noise (paper Section III,
docs/theory.md §3-§4): the corrected bias theorem for LS, the IV mean, and their spread.

``responses`` (what they share) <- ``spread`` (spread, IV) <- ``bias`` (LS) <- ``predict``
(the estimator's own theory, where one applies)."""

from ffopt.theory.bias import predict_batch_ls, predicted_estimate
from ffopt.theory.predict import applies, predict
from ffopt.theory.responses import BiasPrediction
from ffopt.theory.spread import predict_batch_iv

__all__ = [
    "BiasPrediction",
    "applies",
    "predict",
    "predict_batch_iv",
    "predict_batch_ls",
    "predicted_estimate",
]
