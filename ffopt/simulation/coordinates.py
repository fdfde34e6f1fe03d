"""The coordinates the kernel runs in: each regressor scaled by a power of two
(docs/theory.md §1b), and back to the user's units."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ffopt.kernel.layout import TaskRecord, Traces
from ffopt.simulation.experiment import PreparedLoop


def kernel_coordinates(loop: PreparedLoop) -> PreparedLoop:
    """The loop as the kernel runs it: each basis function ``psi_j`` divided by ``sigma_j``,
    the power of two nearest the RMS of its noise-free regressor ``Psi_j(q) r``, and
    ``theta_j`` multiplied by it (``u_ff`` unchanged).  The regressors then have RMS in [0.7,
    1.4] whatever the units of the basis (acceleration, snap at 10 kHz: 1e1 against 1e13), so
    ``P`` and the normal matrices stay well-conditioned; powers of two make the scaling exact,
    and :func:`to_user_units` undoes it on every output (ffopt.simulation.run.run_lanes)."""
    if loop.regressor_scale is not None:
        return loop
    from ffopt.estimators.base import regressor_rms

    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        sigma = np.exp2(np.round(np.log2(regressor_rms(loop.r_basis))))
        ff = loop.feedforward
        sigma = np.where(np.isfinite(sigma) & (sigma > 0), sigma, 1.0)
        if not (
            np.all(np.isfinite(ff.theta_init * sigma))
            and np.all(np.isfinite(ff.basis / sigma[:, None]))
        ):
            sigma = np.ones_like(sigma)  # extreme values: run in the user's units, as given
    difference = None if ff.difference_basis is None else ff.difference_basis / sigma[:, None]
    design = replace(
        ff,
        basis=ff.basis / sigma[:, None],
        theta_init=ff.theta_init * sigma,
        difference_basis=difference,
    )
    return replace(loop, feedforward=design, r_basis=np.ascontiguousarray(loop.r_basis / sigma),
                   regressor_scale=sigma)  # fmt: skip


def to_user_units(out_traces: Traces, out_tasks: TaskRecord, sigma: np.ndarray) -> None:
    """Undo :func:`kernel_coordinates` on the kernel's outputs, in place (exact)."""
    out_traces.theta[...] /= sigma
    out_tasks.theta[...] /= sigma
    for name in out_traces._fields:
        array = getattr(out_traces, name)
        if name == "theta" or array.ndim != 3:
            continue
        # regressors and instruments are divided by sigma, P is D P D
        array[...] = array / sigma**2 if name == "covariance_diagonal" else array * sigma
