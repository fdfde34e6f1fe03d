"""Running a prepared loop: noise generation and the call into the compiled kernel."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ffopt.simulation.experiment import PreparedLoop
from ffopt.simulation.kernel import simulate_kernel
from ffopt.simulation.noise import noise_signal
from ffopt.simulation.results import RunResult, TaskSummary


@dataclass(frozen=True)
class KernelInputs:
    """The loop's coefficients as tuples (one compiled specialisation per set of orders)."""

    coefficients: tuple
    history: int


def kernel_inputs(loop: PreparedLoop) -> KernelInputs:
    ff = loop.feedforward
    polys = (loop.plant.num, loop.plant.den, loop.feedback.num, loop.feedback.den, ff.shaper)
    basis = tuple(tuple(float(c) for c in row) for row in ff.basis)
    theta = tuple(float(t) for t in ff.theta_init)
    coefficients = (*(tuple(float(c) for c in p) for p in polys), basis, theta)
    history = max(max(p.size for p in polys), ff.basis.shape[1])
    return KernelInputs(coefficients, history)


@dataclass(frozen=True)
class LaneOutput:
    """Raw kernel output for R lanes; signal arrays are (L, R) (full records or rings)."""

    signals: dict[str, np.ndarray]
    traces: dict[str, np.ndarray]
    task_theta: np.ndarray  # (R, n_tasks, n_a)
    task_sse: np.ndarray  # (R, n_tasks)
    task_max: np.ndarray  # (R, n_tasks)
    task_flags: np.ndarray  # (R, n_tasks)
    failed_at: np.ndarray  # (R,), -1 where the lane stayed finite
    history: int


def run_lanes(
    loop: PreparedLoop,
    noise: np.ndarray,
    noise_scale: float = 1.0,
    record: bool = False,
    inputs: KernelInputs | None = None,
) -> LaneOutput:
    """Simulate R realizations side by side; ``noise`` is (N, R), scaled by ``noise_scale``.

    With ``record`` every signal and trace is kept in full; otherwise signals live in ring
    buffers of a few samples and traces are not kept, so memory does not grow
    with the record length.
    """
    exp = loop.experiment
    n, n_a = loop.n_samples, loop.n_params
    n_lanes = noise.shape[1]
    n_tasks = loop.reference.n_tasks
    inputs = inputs or kernel_inputs(loop)
    history = inputs.history
    if record:
        length, mask = history + n, -1
    else:
        length = 1 << int(np.ceil(np.log2(history + 1)))
        mask = length - 1
    P0, forgetting, cov_limit, window = exp.estimator.kernel_arguments(n_a)
    names = ("u", "u_ff", "u_fb", "e_fb", "y0", "y_m")
    signals = {name: np.zeros((length, n_lanes)) for name in names}
    rows = n if record else 1
    traces = {
        "theta": np.zeros((rows, n_lanes, n_a)),
        "covariance_diagonal": np.zeros((rows, n_lanes, n_a)),
        "phi": np.zeros((rows, n_lanes, n_a)),
        "ubar": np.zeros((rows, n_lanes)),
    }
    task_theta = np.full((n_lanes, n_tasks, n_a), np.nan)
    task_sse = np.full((n_lanes, n_tasks), np.nan)
    task_max = np.full((n_lanes, n_tasks), np.nan)
    task_flags = np.zeros((n_lanes, n_tasks), dtype=np.int64)
    failed_at = np.full(n_lanes, -1, dtype=np.int64)
    simulate_kernel(
        *inputs.coefficients,
        loop.r_shaped, loop.r_basis, np.ascontiguousarray(noise), float(noise_scale),
        loop.reference.task_starts,
        int(exp.estimator.code), forgetting, cov_limit, window, P0,
        history, mask, *(signals[name] for name in names),
        *traces.values(),
        task_theta, task_sse, task_max, task_flags, failed_at,
    )  # fmt: skip
    return LaneOutput(signals, traces, task_theta, task_sse, task_max, task_flags, failed_at,
                      history)  # fmt: skip


def simulate(loop: PreparedLoop, noise: np.ndarray | None = None) -> RunResult:
    """Simulate the closed loop over all tasks, one realization, every signal kept.

    ``noise`` defaults to the experiment's own stream (root seed, empty key).
    """
    exp = loop.experiment
    n = loop.n_samples
    if noise is None:
        noise = noise_signal(exp.noise_variance, n, exp.seed)
    out = run_lanes(loop, noise[:, None], 1.0, record=True)
    h = out.history
    sig = {name: a[h:, 0] for name, a in out.signals.items()}
    lengths = np.diff(loop.reference.task_starts)
    tasks = TaskSummary(
        theta=out.task_theta[0],
        rms_error=np.sqrt(out.task_sse[0] / lengths),
        max_error=out.task_max[0],
        flags=out.task_flags[0],
    )
    failed = int(out.failed_at[0])
    return RunResult(
        loop=loop,
        t=np.arange(n) * exp.sample_time,
        r=loop.reference.r,
        r_shaped=loop.r_shaped,
        u=sig["u"],
        u_ff=sig["u_ff"],
        u_fb=sig["u_fb"],
        y0=sig["y0"],
        y_m=sig["y_m"],
        v=noise,
        theta=out.traces["theta"][:, 0],
        covariance_diagonal=out.traces["covariance_diagonal"][:, 0],
        phi=out.traces["phi"][:, 0],
        ubar=out.traces["ubar"][:, 0],
        task=loop.reference.task_index(),
        tasks=tasks,
        failed_at=None if failed < 0 else failed,
    )
