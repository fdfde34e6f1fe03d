"""The theory of a loop's estimator: the function its estimator names (``Estimator.theory``,
``"module:function"``), where it applies."""

from __future__ import annotations

import importlib

import numpy as np

from ffopt.simulation.experiment import PreparedLoop
from ffopt.theory.responses import BiasPrediction

#: The batch theories re-simulate the record up to each task, once more per parameter for the
#: inherited spread: their cost grows as tasks x samples (quadratically in the number of
#: tasks).  Above this product no theory is computed and the sweep says so; at the limit it
#: takes about 25 s on a 2-core machine (300 tasks of the paper's 980 samples: 8.8e7, 22 s).
MAX_THEORY_WORK = 1e8


class TheoryTooCostly(Exception):
    """The theory of this loop would exceed :data:`MAX_THEORY_WORK` (message says by how much)."""


def theory_work(loop: PreparedLoop) -> float:
    """The theory's cost measure: tasks x samples of the record."""
    return float(loop.reference.n_tasks) * float(loop.n_samples)


def applies(loop: PreparedLoop) -> bool:
    """Whether a first-order prediction exists for the loop: its estimator has a theory (batch
    LS and batch IV; not online estimation, where the controller changes every sample), the
    plant denominator is known (the shaper is a multiple of the plant numerator) and the plant
    does not change during the run (the theory is for a time-invariant loop)."""
    return (loop.experiment.estimator.theory is not None
            and loop.feedforward.denominator is not None and not loop.changes)  # fmt: skip


def predict(loop: PreparedLoop, variance: float, spread: bool = True) -> BiasPrediction:
    """The first-order prediction (mean and, with ``spread``, standard deviation after each
    task) for the loop's estimator; NaN where none :func:`applies`."""
    tt = loop.feedforward.theta_true
    theta_true = tt.theta if tt is not None else np.full(loop.n_params, np.nan)
    if not applies(loop):
        nan = np.full((loop.reference.n_tasks, loop.n_params), np.nan)
        return BiasPrediction(nan, nan, theta_true)
    work = theory_work(loop)
    if work > MAX_THEORY_WORK:
        raise TheoryTooCostly(
            f"no theory: {loop.reference.n_tasks} tasks x {loop.n_samples} samples ({work:.2g}) "
            f"is above the theory's limit of {MAX_THEORY_WORK:.0e} (its cost grows as tasks x "
            "samples); sweep fewer or shorter tasks for a prediction"
        )
    module, name = loop.experiment.estimator.theory.split(":")
    return getattr(importlib.import_module(module), name)(loop, variance, spread=spread)
