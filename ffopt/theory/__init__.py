"""Bias theory of the least-squares feedforward estimate (paper Section III, NOTES section 2)."""

from ffopt.theory.bias import BiasPrediction, predict_batch_bias, predicted_estimate

__all__ = ["BiasPrediction", "predict_batch_bias", "predicted_estimate"]
