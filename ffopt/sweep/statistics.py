"""Per-level statistics of the Monte Carlo estimates (diverged realizations excluded)."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from ffopt.schema import COVERAGE, Z_997  # the stored intervals' coverage, declared once


@dataclass(frozen=True)
class LevelStatistics:
    """Arrays over (levels, tasks, n_a) unless noted.

    ``mean_interval`` is the 99.7 % confidence interval of the Monte Carlo mean
    (``mean +- z sd / sqrt(n)``); ``interval`` the central 99.7 % of the estimates themselves
    (empirical quantiles).  ``count`` (levels,) realizations that stayed finite.
    """

    mean: np.ndarray
    std: np.ndarray
    standard_error: np.ndarray
    mean_interval: np.ndarray  # (..., 2)
    interval: np.ndarray  # (..., 2)
    rms_error_mean: np.ndarray  # (levels, tasks)
    count: np.ndarray


def level_statistics(theta: np.ndarray, rms_error: np.ndarray, ok: np.ndarray) -> LevelStatistics:
    """``theta`` (L, R, tasks, n_a), ``rms_error`` (L, R, tasks), ``ok`` (L, R) bool."""
    masked = np.where(ok[:, :, None, None], theta, np.nan)
    count = ok.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-diverged levels give NaN
        mean = np.nanmean(masked, axis=1) if masked.size else masked.sum(axis=1)
        std = np.nanstd(masked, axis=1, ddof=1)
        se = std / np.sqrt(count)[:, None, None]
        lo_q, hi_q = (1 - COVERAGE) / 2, 1 - (1 - COVERAGE) / 2
        interval = np.stack(
            [np.nanquantile(masked, lo_q, axis=1), np.nanquantile(masked, hi_q, axis=1)], axis=-1
        )
        rms = np.nanmean(np.where(ok[:, :, None], rms_error, np.nan), axis=1)
    mean_interval = np.stack([mean - Z_997 * se, mean + Z_997 * se], axis=-1)
    return LevelStatistics(mean, std, se, mean_interval, interval, rms, count)
