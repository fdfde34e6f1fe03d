"""The kernel's argument groups: one array convention, written down once (the trace names
come from the result schema, :mod:`ffopt.schema`).

Lanes are realizations simulated in lockstep (R of them).  Every per-lane array is
*lane-minor* (lanes last, contiguous), so each stage is a branch-free loop over lanes that the
compiler vectorises.  Signals are (L, R): sample k of lane r lives in row ``(history + k) &
mask``; full records have ``L = history + N`` and ``mask = -1``, ring buffers (sweeps) have
``L`` a power of two above ``history`` and ``mask = L - 1``.  The first ``history`` rows are
zero: the loop starts at rest.
"""

from __future__ import annotations

from collections import namedtuple
from typing import NamedTuple

import numpy as np

from ffopt.schema import TRACES


class LoopCoefficients(NamedTuple):
    """The loop's fixed parts as tuples of floats (one compiled specialisation per set of
    orders, every filter loop of fixed length).

    Plant and feedback controller are delta state spaces (:mod:`ffopt.statespace`,
    ``x(k+1) = x(k) + delta x(k) + b u(k)``, ``y = c x + d u``): ``*_input`` is ``b`` and
    ``*_output`` is ``c``, their ``delta`` is an array of :class:`Drive` (as the basis is);
    the plant is strictly proper (``d = 0``).  A plant that changes during
    the run adds the drivers' ``changes`` argument (:mod:`ffopt.kernel.plant`).
    """

    plant_input: tuple
    plant_output: tuple
    feedback_input: tuple
    feedback_output: tuple
    feedback_direct: float
    shaper: tuple  # C_r = B, eq. (39)
    basis: tuple  # n_a rows of equal length: psi_i(q), eq. (6)
    theta_init: tuple  # n_a


class Drive(NamedTuple):
    """What drives the loop: the reference (shared by all lanes) and each lane's noise."""

    r_shaped: np.ndarray  # (N,) C_r r
    r_basis: np.ndarray  # (N, n_a) Psi(q) r
    basis: np.ndarray  # (n_a, n_taps) the basis coefficients again, as an array (regressors)
    noise: np.ndarray  # (N, R) standard noise; y_m = y0 + noise_scale * noise
    noise_scale: float
    task_starts: np.ndarray  # (n_tasks + 1,) int64, first sample of each task, then N
    history: int  # leading zero rows of every signal
    mask: int  # -1 for full records, L - 1 for ring buffers
    plant_delta: np.ndarray  # (n_p, n_p) delta of the plant's state space (ffopt.statespace)
    feedback_delta: np.ndarray  # (n_c, n_c) the controller's


class Signals(NamedTuple):
    """The loop's signals that feed back, each (L, R) (see the module docstring), and the
    states of plant and controller."""

    u: np.ndarray
    u_ff: np.ndarray
    u_fb: np.ndarray
    e_fb: np.ndarray
    y0: np.ndarray
    y_m: np.ndarray
    #: the plant's and the controller's states (n_x, R) and one work array for both; here, not
    #: allocated in the driver: arrays outside a named tuple were reference-counted every
    #: sample (29 against 217 ns per sample at one lane)
    plant_state: np.ndarray
    feedback_state: np.ndarray
    increment: np.ndarray


#: Per-sample traces: ``theta`` (T, R, n_a), the parameter in use at sample k, then every
#: estimator trace of the result schema (:data:`ffopt.schema.TRACES`: ``phi``, ``ubar``,
#: ``covariance_diagonal``, ``instrument``), each (T, R) or (T, R, n_a) as its dimensions say.
#: T = N rows for runs (recorded), T = 1 for sweeps (left untouched).
Traces = namedtuple("Traces", ["theta", *(d.name for d in TRACES)], module=__name__)


def trace_shape(name: str, rows: int, n_lanes: int, n_params: int) -> tuple[int, ...]:
    """The shape of trace ``name`` in :class:`Traces`: (T, R) or (T, R, n_a)."""
    dims = next((d.dims for d in TRACES if d.name == name), ("time", "parameter"))
    return (rows, n_lanes, n_params) if "parameter" in dims else (rows, n_lanes)


class TaskRecord(NamedTuple):
    """Per-task outputs of every lane."""

    theta: np.ndarray  # (R, n_tasks, n_a) estimate at the task's end
    sse: np.ndarray  # (R, n_tasks) sum of squared positioning errors
    max_error: np.ndarray  # (R, n_tasks)
    flags: np.ndarray  # (R, n_tasks) int64, FLAG_* bits
    failed_at: np.ndarray  # (R,) int64, first non-finite sample or -1


#: Per-task flags.
FLAG_SINGULAR = 1  # batch: the normal (or IV) matrix is singular, previous estimate kept
FLAG_WINDOW_OPEN = 2  # online: the initial window has not closed by the task's end
FLAG_NOT_CONVERGED = 4  # output error: the iterations did not converge (best point kept)
