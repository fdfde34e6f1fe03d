"""Running a prepared loop: the kernel's argument groups, the estimator's driver, results."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ffopt.kernel.cache import ensure_fresh
from ffopt.kernel.layout import Drive, LoopCoefficients, Signals, TaskRecord, Traces, trace_shape
from ffopt.schema import SIGNALS
from ffopt.simulation.conditioning import task_conditions
from ffopt.simulation.coordinates import kernel_coordinates, to_user_units
from ffopt.simulation.experiment import PreparedLoop
from ffopt.simulation.noise import noise_signal
from ffopt.simulation.results import RunResult, TaskSummary


@dataclass(frozen=True)
class KernelInputs:
    """What a loop gives every kernel call: coefficients as tuples, the history length, the
    estimator's settings and the plant's changes (None, or ``(num, den, starts)`` arrays:
    :mod:`ffopt.kernel.plant`)."""

    coefficients: LoopCoefficients
    history: int
    settings: tuple
    changes: tuple | None = None
    #: the loop in the kernel's coordinates (:func:`kernel_coordinates`), made once
    loop: PreparedLoop | None = None


def _state_space_tuples(system) -> tuple[tuple, tuple]:
    """``(b, c)`` of a delta state space as tuples; a system without states gets one zero state
    (the kernel's loops need at least one)."""
    if system.order == 0:
        return (0.0,), (0.0,)
    return tuple(float(v) for v in system.b), tuple(float(v) for v in system.c)


def _deltas(loop: PreparedLoop, coefficients: LoopCoefficients) -> tuple[np.ndarray, ...]:
    """``delta`` of plant and controller as (n, n) arrays, zero-padded to the orders of
    ``coefficients`` (a system without states gets one zero state)."""
    out = []
    sizes = (len(coefficients.plant_input), len(coefficients.feedback_input))
    for system, size in zip((loop.plant_state_space, loop.feedback_state_space), sizes,
                            strict=True):  # fmt: skip
        delta = np.zeros((size, size))
        delta[: system.order, : system.order] = system.delta
        out.append(np.ascontiguousarray(delta))
    return tuple(out)


def kernel_inputs(loop: PreparedLoop) -> KernelInputs:
    loop = kernel_coordinates(loop)
    ff = loop.feedforward
    polys = (loop.discrete_plant.num, loop.discrete_plant.den, loop.discrete_feedback.num,
             loop.discrete_feedback.den, ff.shaper)  # fmt: skip
    coefficients = LoopCoefficients(
        *_state_space_tuples(loop.plant_state_space),
        *_state_space_tuples(loop.feedback_state_space),
        feedback_direct=float(loop.feedback_state_space.d),
        shaper=tuple(float(c) for c in ff.shaper),
        basis=tuple(tuple(float(c) for c in row) for row in ff.basis),
        theta_init=tuple(float(t) for t in ff.theta_init),
    )
    changes = None
    if loop.changes:  # switching state spaces (ffopt.kernel.plant)
        systems = [seg.state_space for seg in loop.segments]
        n = max(ss.order for ss in systems)
        delta = np.zeros((len(systems), n, n))
        b, c = np.zeros((len(systems), n)), np.zeros((len(systems), n))
        for i, ss in enumerate(systems):
            delta[i, : ss.order, : ss.order] = ss.delta
            b[i, : ss.order], c[i, : ss.order] = ss.b, ss.c
        changes = (delta, b, c, np.array([seg.start for seg in loop.segments], dtype=np.int64))
        plants = [seg.plant for seg in loop.segments]
        polys = (*polys, *(p.num for p in plants), *(p.den for p in plants))
        # the fixed-plant tuples size the state: as large as the largest plant of the run
        coefficients = coefficients._replace(plant_input=(0.0,) * n, plant_output=(0.0,) * n)
    estimator = loop.experiment.estimator
    history = max(max(p.size for p in polys), estimator.signal_history(ff.basis.shape[1]))
    settings = estimator.kernel_settings(loop)
    return KernelInputs(coefficients, history, settings, changes, loop)


@dataclass(frozen=True)
class LaneOutput:
    """Raw kernel output for R lanes; signal arrays are (L, R) (full records or rings)."""

    signals: Signals
    traces: Traces
    tasks: TaskRecord
    history: int


def run_lanes(
    loop: PreparedLoop,
    noise: np.ndarray,
    noise_scale: float = 1.0,
    record: bool = False,
    inputs: KernelInputs | None = None,
) -> LaneOutput:
    """Simulate R realizations side by side; ``noise`` is (N, R), scaled by ``noise_scale``.

    With ``record`` every signal and trace is kept in full; otherwise only the task records
    are the call's result (signals live in ring buffers of a few samples, or not at all where
    the fused pass runs: :mod:`ffopt.kernel.fused`, and traces are not kept), so memory does
    not grow with the record length.
    """
    inputs = inputs or kernel_inputs(loop)
    loop = inputs.loop
    n, n_a = loop.n_samples, loop.n_params
    n_lanes = noise.shape[1]
    n_tasks = loop.reference.n_tasks
    history = inputs.history
    if record:
        length, mask = history + n, -1
    else:
        length = 1 << int(np.ceil(np.log2(history + 1)))
        mask = length - 1
    drive = Drive(loop.r_shaped, loop.r_basis, np.ascontiguousarray(loop.feedforward.basis,
                  dtype=float), np.ascontiguousarray(noise), float(noise_scale),
                  loop.reference.task_starts, history, mask,
                  *_deltas(loop, inputs.coefficients))  # fmt: skip
    n_p, n_c = len(inputs.coefficients.plant_input), len(inputs.coefficients.feedback_input)
    states = {"plant_state": n_p, "feedback_state": n_c, "increment": max(n_p, n_c)}
    signals = Signals(*(np.zeros((states.get(name, length), n_lanes)) for name in Signals._fields))
    rows = n if record else 1
    traces = Traces(*(np.zeros(trace_shape(name, rows, n_lanes, n_a)) for name in Traces._fields))
    tasks = TaskRecord(
        theta=np.full((n_lanes, n_tasks, n_a), np.nan),
        sse=np.full((n_lanes, n_tasks), np.nan),
        max_error=np.full((n_lanes, n_tasks), np.nan),
        flags=np.zeros((n_lanes, n_tasks), dtype=np.int64),
        failed_at=np.full(n_lanes, -1, dtype=np.int64),
    )
    ensure_fresh()  # no stale inlined stage is loaded from numba's cache
    driver = loop.experiment.estimator.driver()
    driver(inputs.coefficients, drive, signals, traces, tasks, inputs.settings, inputs.changes)
    to_user_units(traces, tasks, loop.regressor_scale)
    return LaneOutput(signals, traces, tasks, history)


def simulate(loop: PreparedLoop, noise: np.ndarray | None = None) -> RunResult:
    """Simulate the closed loop over all tasks, one realization, every signal kept.

    ``noise`` defaults to the experiment's own stream (root seed, empty key).
    """
    exp = loop.experiment
    n = loop.n_samples
    if noise is None:
        noise = noise_signal(exp.noise_variance, n, exp.seed)
    inputs = kernel_inputs(loop)  # once, for the run and its noise-free twin
    out = run_lanes(loop, noise[:, None], 1.0, record=True, inputs=inputs)
    h = out.history
    start = loop.reference.start  # simulated relative to the rest position: add it back
    kernel = {d.name: getattr(out.signals, d.name)[h:, 0] for d in SIGNALS
              if d.name in Signals._fields}  # the loop's signals, not the states  # fmt: skip
    for name in ("y0", "y_m"):
        kernel[name] = kernel[name] + start
    kernel["r_shaped"] = loop.r_shaped + start  # the shaper has unit DC gain when start != 0
    kernel["t"] = np.arange(n) * exp.sample_time
    kernel["r"] = loop.reference.absolute
    kernel["v"] = noise
    kernel["error"] = kernel["r_shaped"] - kernel["y0"]  # eq. (3)
    kernel["theta"] = out.traces.theta[:, 0]
    kernel["task"] = loop.reference.task_index()
    records = exp.estimator.records
    for name in records:
        kernel[name] = getattr(out.traces, name)[:, 0]
    signals = {d.name: kernel[d.name] for d in SIGNALS if d.name in kernel}  # schema order
    lengths = np.diff(loop.reference.task_starts)
    tasks = TaskSummary(
        theta=out.tasks.theta[0],
        rms_error=np.sqrt(out.tasks.sse[0] / lengths),
        max_error=out.tasks.max_error[0],
        flags=out.tasks.flags[0],
        condition=task_conditions(inputs.loop, kernel["y_m"] - start),
    )
    failed = int(out.tasks.failed_at[0])
    theta_noise_free = None
    if loop.theta_true_per_task() is None:  # no theta0: the noise-free run is the reference
        if np.any(noise):
            clean = run_lanes(loop, np.zeros((n, 1)), 0.0, inputs=inputs)
            theta_noise_free = clean.tasks.theta[0]
        else:
            theta_noise_free = tasks.theta.copy()
    return RunResult(loop=loop, signals=signals, tasks=tasks,
                     failed_at=None if failed < 0 else failed,
                     theta_noise_free=theta_noise_free)  # fmt: skip
