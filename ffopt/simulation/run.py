"""Running a prepared loop: noise generation and the call into the compiled kernel."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ffopt.simulation.experiment import PreparedLoop
from ffopt.simulation.kernel import STATUS_OK, simulate_kernel
from ffopt.simulation.results import RunResult, TaskSummary


def noise_signal(
    variance: float, n_samples: int, seed: int, key: tuple[int, ...] = ()
) -> np.ndarray:
    """White Gaussian measurement noise ``v`` with ``variance`` (eq. 25, Assumption 3).

    The stream is ``PCG64(SeedSequence(seed, spawn_key=key))``: keyed, not counted, so that a
    realization is the same whatever else runs.
    """
    if variance == 0.0:
        return np.zeros(n_samples)
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=key)))
    return np.sqrt(variance) * rng.standard_normal(n_samples)


@dataclass(frozen=True)
class KernelInputs:
    """The loop's coefficients as tuples (one compiled specialisation per set of orders)."""

    coefficients: tuple
    history: int


def kernel_inputs(loop: PreparedLoop) -> KernelInputs:
    ff = loop.feedforward
    polys = (loop.plant.num, loop.plant.den, loop.feedback.num, loop.feedback.den, ff.shaper)
    basis = tuple(tuple(float(c) for c in row) for row in ff.basis)
    coefficients = (*(tuple(float(c) for c in p) for p in polys), basis)
    history = max(max(p.size for p in polys), ff.basis.shape[1])
    return KernelInputs(coefficients, history)


def simulate(loop: PreparedLoop, noise: np.ndarray | None = None, record: bool = True) -> RunResult:
    """Simulate the closed loop over all tasks.

    ``noise`` defaults to the experiment's own stream (root seed, empty key).  With
    ``record=False`` the per-sample traces of theta, P, phi and ubar hold only the last sample.
    """
    exp = loop.experiment
    n, n_a = loop.n_samples, loop.n_params
    n_tasks = loop.reference.n_tasks
    if noise is None:
        noise = noise_signal(exp.noise_variance, n, exp.seed)
    P0, forgetting, cov_limit, window = exp.estimator.kernel_arguments(n_a)
    args = kernel_inputs(loop)
    history = args.history
    rows = n if record else 1
    u, u_fb, e_fb, y0, y_m = (np.zeros(history + n) for _ in range(5))
    u_ff = np.zeros(n)
    theta = np.zeros((rows, n_a))
    cov = np.zeros((rows, n_a))
    phi = np.zeros((rows, n_a))
    ubar = np.zeros(rows)
    task_theta = np.full((n_tasks, n_a), np.nan)
    task_sse = np.full(n_tasks, np.nan)
    task_max = np.full(n_tasks, np.nan)
    task_flags = np.zeros(n_tasks, dtype=np.int64)
    status, index = simulate_kernel(
        *args.coefficients,
        loop.r_shaped, loop.r_basis, noise, 1.0, loop.reference.task_starts,
        int(exp.estimator.code), forgetting, cov_limit, window,
        loop.feedforward.theta_init.astype(float), P0,
        history, u, u_ff, u_fb, e_fb, y0, y_m, theta, cov, phi, ubar,
        task_theta, task_sse, task_max, task_flags,
    )  # fmt: skip
    u, u_fb, y0, y_m = u[history:], u_fb[history:], y0[history:], y_m[history:]
    lengths = np.diff(loop.reference.task_starts)
    tasks = TaskSummary(
        theta=task_theta,
        rms_error=np.sqrt(task_sse / lengths),
        max_error=task_max,
        flags=task_flags,
    )
    return RunResult(
        loop=loop,
        t=np.arange(n) * exp.sample_time,
        r=loop.reference.r,
        r_shaped=loop.r_shaped,
        u=u,
        u_ff=u_ff,
        u_fb=u_fb,
        y0=y0,
        y_m=y_m,
        v=noise,
        theta=theta,
        covariance_diagonal=cov,
        phi=phi,
        ubar=ubar,
        task=loop.reference.task_index(),
        tasks=tasks,
        failed_at=None if status == STATUS_OK else int(index),
    )
