"""First-order theory of the batch estimates under measurement noise (paper Section III,
docs/theory.md §3-§4, §8): the corrected bias theorem for LS, the IV mean, their spread, and
the Cramer-Rao bound every estimator is measured against (the output-error estimate's theory).

``responses`` (what they share) <- ``spread`` (spread, IV) <- ``bias`` (LS); ``bound``
(Cramer-Rao, OE); ``predict`` (the estimator's own theory, where one applies)."""

from ffopt.theory.bias import predict_batch_ls, predicted_estimate
from ffopt.theory.bound import bound_applies, cramer_rao_std, in_use_after, predict_batch_oe
from ffopt.theory.predict import applies, predict
from ffopt.theory.responses import BiasPrediction
from ffopt.theory.spread import predict_batch_iv

__all__ = [
    "BiasPrediction",
    "applies",
    "bound_applies",
    "cramer_rao_std",
    "in_use_after",
    "predict",
    "predict_batch_iv",
    "predict_batch_ls",
    "predict_batch_oe",
    "predicted_estimate",
]
