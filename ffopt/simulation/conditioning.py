"""How many digits each task's estimate can keep: the condition number of its normal (LS) or
IV matrix, in the coordinates the kernel solves in (docs/theory.md §1b).

Batch LS solves ``Phi^T Phi theta = Phi^T Ubar`` per task, IV ``Z^T Phi theta = Z^T Ubar``;
the recursive estimators carry the same matrices in ``P^-1``.  Their 2-norm condition number
``kappa`` bounds the relative error round-off can cause to about ``kappa * 1e-16``, so an
estimate keeps about ``16 - log10(kappa)`` significant digits.  The regressors are those of the
kernel (each divided by its power-of-two scale): the condition the solves actually see.
"""

from __future__ import annotations

import numpy as np

from ffopt.schema import DIGITS_LIMIT as DIGITS_LIMIT  # fewer than ~6 digits above it
from ffopt.simulation.coordinates import kernel_coordinates
from ffopt.simulation.experiment import PreparedLoop


def _regressors(loop: PreparedLoop, y_m: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """``(Z, Phi)`` (N, n_a) each of the whole run in the kernel's coordinates (``Z = Phi``
    for LS); None for an estimator that does not estimate."""
    estimator = loop.experiment.estimator
    if not estimator.estimates:
        return None
    kernel = kernel_coordinates(loop)
    n = y_m.size
    phi = np.stack([np.convolve(y_m, row)[:n] for row in kernel.feedforward.basis], axis=1)
    instrument = getattr(estimator, "instrument", None)
    z = phi
    if instrument is not None:
        from ffopt.estimators.batch_iv import instrument_settings

        z_det, delay, weight = instrument_settings(instrument, kernel)
        delayed = np.zeros_like(phi)
        if weight:
            delayed[delay:] = phi[: n - delay]
        z = z_det + weight * delayed
    return z, phi


def task_conditions(loop: PreparedLoop, y_m: np.ndarray) -> np.ndarray | None:
    """(n_tasks,) condition numbers of each task's normal or IV matrix, from the measured
    output ``y_m`` (N,) of a run (relative to the rest position); None for an estimator
    that does not estimate.  ``loop`` may already be in the kernel's coordinates
    (``KernelInputs.loop``): then they are not made again.  Tasks of one length are done in
    stacked BLAS and LAPACK calls: the same routine on each matrix, so the same numbers as
    :func:`task_conditions_one_by_one` (tested), at a fraction of numpy's per-call cost."""
    regressors = _regressors(loop, y_m)
    if regressors is None:
        return None
    z, phi = regressors
    starts = np.asarray(loop.reference.task_starts)
    out = np.full(starts.size - 1, np.nan)
    lengths = np.diff(starts)
    for length in sorted(set(lengths.tolist())):  # (np.unique would import numpy.ma: 40 ms)
        tasks = np.flatnonzero(lengths == length)
        rows = starts[tasks][:, None] + np.arange(length)
        phis = phi[rows]
        zs = phis if z is phi else z[rows]  # one buffer for LS: numpy then takes syrk, as
        matrices = np.swapaxes(zs, 1, 2) @ phis  # Z^T Phi of each task  (task by task does)
        finite = np.all(np.isfinite(matrices), axis=(1, 2))
        if np.any(finite):
            out[tasks[finite]] = np.linalg.cond(matrices[finite])
    return out


def task_conditions_one_by_one(loop: PreparedLoop, y_m: np.ndarray) -> np.ndarray | None:
    """Plain twin of :func:`task_conditions`: each task's matrix and condition on its own."""
    regressors = _regressors(loop, y_m)
    if regressors is None:
        return None
    z, phi = regressors
    starts = loop.reference.task_starts
    out = np.full(starts.size - 1, np.nan)
    for j in range(out.size):
        part = slice(starts[j], starts[j + 1])
        matrix = z[part].T @ phi[part]
        if np.all(np.isfinite(matrix)):
            out[j] = np.linalg.cond(matrix)
    return out
