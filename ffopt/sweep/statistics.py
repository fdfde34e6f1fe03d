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
    # with no NaN to leave out (every realization finite, the usual case) the plain mean and
    # std are the nan-functions' results bit for bit (tests/test_sweep.py) without their
    # masked copies: 40-50 ms less of a 1e9-step sweep's serial end
    plain = bool(ok.all()) and not np.isnan(theta).any() and not np.isnan(rms_error).any()
    masked = theta if plain else np.where(ok[:, :, None, None], theta, np.nan)
    count = ok.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-diverged levels give NaN
        if not masked.size:
            mean = masked.sum(axis=1)
        else:
            mean = masked.mean(axis=1) if plain else np.nanmean(masked, axis=1)
        std = masked.std(axis=1, ddof=1) if plain else np.nanstd(masked, axis=1, ddof=1)
        se = std / np.sqrt(count)[:, None, None]
        lo_q, hi_q = (1 - COVERAGE) / 2, 1 - (1 - COVERAGE) / 2
        interval = np.stack(nan_quantiles(masked, (lo_q, hi_q)), axis=-1)
        if plain:
            rms = rms_error.mean(axis=1)
        else:
            rms = np.nanmean(np.where(ok[:, :, None], rms_error, np.nan), axis=1)
    mean_interval = np.stack([mean - Z_997 * se, mean + Z_997 * se], axis=-1)
    return LevelStatistics(mean, std, se, mean_interval, interval, rms, count)


def nan_quantiles(values: np.ndarray, qs: tuple[float, ...]) -> list[np.ndarray]:
    """``[np.nanquantile(values, q, axis=1) for q in qs]`` (numpy's default, linear method),
    bit for bit (tested), from one sort in whole-array operations.

    numpy computes each slice by slice (``apply_along_axis``) and, through ``np.unique``,
    imports ``numpy.ma`` (35-50 ms, a sweep's only use of it).  Per slice, as numpy: the
    ``m`` values that are not NaN, sorted; the virtual index ``(m - 1) q``, its floor ``j``
    and fraction ``t``; ``a + (b - a) t``, or ``b - (b - a)(1 - t)`` for ``t >= 0.5``, of
    the order statistics ``a = x_(j)``, ``b = x_(j+1)``; the largest where the index reaches
    ``m - 1``, NaN where ``m = 0``.
    """
    if values.shape[1] == 0:
        return [np.full(values.shape[:1] + values.shape[2:], np.nan) for _ in qs]
    ordered = np.sort(values, axis=1)  # NaN last
    m = np.count_nonzero(~np.isnan(ordered), axis=1)
    empty = m == 0
    out = []
    for q in qs:
        virtual = (m - 1) * q
        below = np.floor(virtual)
        t = virtual - below
        last = virtual >= m - 1
        lo = np.where(last, m - 1, below).astype(np.intp)
        hi = np.where(last, m - 1, below + 1).astype(np.intp)
        lo[empty] = hi[empty] = 0
        a = np.take_along_axis(ordered, lo[:, None], axis=1)[:, 0]
        b = np.take_along_axis(ordered, hi[:, None], axis=1)[:, 0]
        with np.errstate(invalid="ignore"):  # inf - inf: NaN, as numpy gives
            diff = b - a
            found = np.where(t >= 0.5, b - diff * (1 - t), a + diff * t)
        found[empty] = np.nan
        out.append(found)
    return out
