"""The paper's online RLS loop in one pass over the lanes: hand-written, generated, and staged.

The staged driver runs each stage of Fig. 1 as its own pass over the lanes
(``ffopt/kernel/driver.py``), every intermediate (``u_fb``, ``phi``, ``ubar``, the gain, ...)
stored to a lane array and loaded again by the next pass.  :func:`fused_paper_online` is the
same sample for the paper's case only (rigid-body plant, second-order controller, one
acceleration parameter, online RLS, ``e_fb`` unstored as in a sweep's blocks), written by
hand: one loop over the lanes per sample, with the kernel's arithmetic operation for
operation, its ring buffers and its noise block.  It was the yardstick for the fused pass
that sweeps now run (``ffopt/kernel/fused.py``, generated per order), which the script times
beside it and the staged driver, after checking that the per-task estimates, errors and peaks
of all of them agree bit for bit.  (Hand-written with and without the driver's noise
prefetch, :mod:`ffopt.kernel.prefetch`.)

The last candidate shows why an earlier attempt at fusing (docs/performance.md) was slower:
the same pass with its state and intermediates in the staged driver's own lane arrays
(``Signals``, the estimator's work arrays) is bit-identical too but not vectorised ("too many
memory checks needed"; ``vdivpd`` in the machine code, which the script counts, says whether
a pass is), about 3x slower than the staged driver.

Usage: ``.venv/bin/python benchmarks/fused_lanes.py [--lanes N] [--rounds N]``.
"""

from __future__ import annotations

import argparse
import time

import numba as nb
import numpy as np

from ffopt.config import build_experiment, load_config
from ffopt.kernel.layout import Drive, Signals, TaskRecord, Traces, trace_shape
from ffopt.kernel.plant import stage_forms
from ffopt.kernel.prefetch import prefetch_noise
from ffopt.simulation import prepare
from ffopt.simulation.noise import keyed_normals
from ffopt.simulation.run import _deltas, kernel_inputs


def _make_fused(prefetch: bool):
    @nb.njit(error_model="numpy")
    def fused_paper_online(c, d, tasks, settings, rows):
        """Procedure 2 for the paper's case, all stages in one pass over the lanes per sample
        (the stage each line reproduces is named beside it)."""
        n_samples, n_lanes = d.noise.shape
        mask = d.mask
        y_m = np.zeros((rows, n_lanes))
        u = np.zeros((rows, n_lanes))
        plant0, plant1 = np.zeros(n_lanes), np.zeros(n_lanes)
        ctrl0, ctrl1 = np.zeros(n_lanes), np.zeros(n_lanes)
        theta = np.full(n_lanes, c.theta_init[0])
        P = np.full(n_lanes, settings.P0[0, 0])
        sse, emax = np.zeros(n_lanes), np.zeros(n_lanes)
        gain_c, out_c, direct = c.feedback_input, c.feedback_output, c.feedback_direct
        gain_p, step = c.plant_input, d.plant_delta[0, 1]
        c00, c01 = d.feedback_delta[0, 0], d.feedback_delta[0, 1]
        c10, c11 = d.feedback_delta[1, 0], d.feedback_delta[1, 1]
        b0, b1, b2 = d.basis[0, 0], d.basis[0, 1], d.basis[0, 2]
        s1, s2 = c.shaper[1], c.shaper[2]
        forgetting, limit = settings.forgetting, settings.covariance_limit
        inv_forgetting = 1.0 / forgetting
        scale = d.noise_scale
        task, task_end = 0, d.task_starts[1]
        noise_start, noise_row = d.noise.ctypes.data, d.noise.strides[0]
        for k in range(n_samples):
            m = d.history + k
            now, p1, p2 = m & mask, (m - 1) & mask, (m - 2) & mask
            if prefetch:
                prefetch_noise(noise_start, k, n_samples, noise_row)
            rs_prev = d.r_shaped[k - 1] if k > 0 else 0.0
            rs, rb, gate = d.r_shaped[k], d.r_basis[k, 0], settings.gate[k]
            for r in range(n_lanes):
                e = rs_prev - y_m[p1, r]  # controller_two: x_c moves on with e_fb(k-1)
                x0, x1 = ctrl0[r], ctrl1[r]
                x0, x1 = (
                    x0 + (gain_c[0] * e + c00 * x0 + c01 * x1),
                    x1 + (gain_c[1] * e + c10 * x0 + c11 * x1),
                )
                ctrl0[r], ctrl1[r] = x0, x1
                u_prev, q0, q1 = u[p1, r], plant0[r], plant1[r]  # fixed_plant_rigid
                y0 = q0 + (gain_p[0] * u_prev + step * q1)
                plant0[r], plant1[r] = y0, q1 + gain_p[1] * u_prev
                ym = y0 + scale * d.noise[k, r]
                y_m[now, r] = ym
                u_fb = direct * (rs - ym)  # feedback
                u_fb += out_c[0] * x0
                u_fb += out_c[1] * x1
                phi = 0.0  # regressors
                phi += b0 * ym
                phi += b1 * y_m[p1, r]
                phi += b2 * y_m[p2, r]
                ubar = 0.0
                ubar += s1 * u_prev
                ubar += s2 * u[p2, r]
                p_phi = 0.0 + P[r] * phi  # rls_step
                q = 0.0 + phi * p_phi
                th = theta[r]
                pred = 0.0 + phi * th
                gain = 1.0 / (forgetting + q) * 1.0 * gate
                th += p_phi * gain * (ubar - pred)
                theta[r] = th
                p_next = P[r] - p_phi * p_phi * gain
                trace = 0.0 + p_next
                inflate = 1.0 * gate > 0.0 and trace * inv_forgetting <= limit
                P[r] = 0.5 * (p_next + p_next) * (inv_forgetting if inflate else 1.0)
                u_ff = 0.0 + th * rb  # feedforward_and_error
                u[now, r] = u_fb + u_ff
                err = rs - y0
                sse[r] += err * err
                emax[r] = max(emax[r], abs(err)) + 0.0
            if k + 1 == task_end:  # close_task
                for r in range(n_lanes):
                    tasks.sse[r, task], tasks.max_error[r, task] = sse[r], emax[r]
                    tasks.theta[r, task, 0] = theta[r]
                    sse[r], emax[r] = 0.0, 0.0
                task += 1
                if task < d.task_starts.size - 1:
                    task_end = d.task_starts[task + 1]
        return 0

    return fused_paper_online


@nb.njit(error_model="numpy")
def through_lane_arrays(c, d, s, tasks, settings):
    """:func:`fused_paper_online`'s pass written as a fused driver for any estimator would be:
    the state and every intermediate in the driver's own lane arrays (``Signals``, the
    estimator's work arrays), the loops over parameters and taps of tuple length."""
    n_samples, n_lanes = d.noise.shape
    n_params = len(c.theta_init)
    n_taps = len(c.basis[0])
    mask = d.mask
    theta = np.zeros((n_params, n_lanes))
    theta[:] = c.theta_init[0]
    P = np.zeros((n_params, n_params, n_lanes))
    P[:] = settings.P0[0, 0]
    phi = np.zeros((n_params, n_lanes))
    ubar = np.zeros(n_lanes)
    p_phi = np.zeros((n_params, n_lanes))
    gain = np.zeros(n_lanes)
    error = np.zeros(n_lanes)
    inflation = np.zeros(n_lanes)
    sse = np.zeros(n_lanes)
    emax = np.zeros(n_lanes)
    forgetting, limit = settings.forgetting, settings.covariance_limit
    inv_f = 1.0 / forgetting
    task, task_end = 0, d.task_starts[1]
    ns, nr = d.noise.ctypes.data, d.noise.strides[0]
    for k in range(n_samples):
        m = d.history + k
        now = m & mask
        prev = (m - 1) & mask
        prefetch_noise(ns, k, n_samples, nr)
        rsp = d.r_shaped[k - 1] if k > 0 else 0.0
        rs = d.r_shaped[k]
        gate = settings.gate[k]
        gc = c.feedback_input
        delta = d.feedback_delta
        gp = c.plant_input
        step = d.plant_delta[0, 1]
        for r in range(n_lanes):
            e = rsp - s.y_m[prev, r]
            x0 = s.feedback_state[0, r]
            x1 = s.feedback_state[1, r]
            s.feedback_state[0, r] = x0 + (gc[0] * e + delta[0, 0] * x0 + delta[0, 1] * x1)
            s.feedback_state[1, r] = x1 + (gc[1] * e + delta[1, 0] * x0 + delta[1, 1] * x1)
            u = s.u[prev, r]
            q0 = s.plant_state[0, r]
            q1 = s.plant_state[1, r]
            y0 = q0 + (gp[0] * u + step * q1)
            s.plant_state[0, r] = y0
            s.plant_state[1, r] = q1 + gp[1] * u
            s.y0[now, r] = y0
            ym = y0 + d.noise_scale * d.noise[k, r]
            s.y_m[now, r] = ym
            acc = c.feedback_direct * (rs - s.y_m[now, r])
            for i in range(len(c.feedback_output)):
                acc += c.feedback_output[i] * s.feedback_state[i, r]
            s.u_fb[now, r] = acc
            for j in range(n_params):
                a = 0.0
                for i in range(n_taps):
                    a += d.basis[j, i] * s.y_m[(m - i) & mask, r]
                phi[j, r] = a
            a = 0.0
            for i in range(1, len(c.shaper)):
                a += c.shaper[i] * s.u[(m - i) & mask, r]
            ubar[r] = a
            for i in range(n_params):
                a = 0.0
                for j in range(n_params):
                    a += P[i, j, r] * phi[j, r]
                p_phi[i, r] = a
            q = 0.0
            pred = 0.0
            for i in range(n_params):
                q += phi[i, r] * p_phi[i, r]
                pred += phi[i, r] * theta[i, r]
            gain[r] = 1.0 / (forgetting + q) * 1.0 * gate
            error[r] = ubar[r] - pred
            for i in range(n_params):
                theta[i, r] += p_phi[i, r] * gain[r] * error[r]
            trace = 0.0
            for i in range(n_params):
                for j in range(n_params):
                    P[i, j, r] -= p_phi[i, r] * p_phi[j, r] * gain[r]
                trace += P[i, i, r]
            inflation[r] = inv_f if (1.0 * gate > 0.0 and trace * inv_f <= limit) else 1.0
            for i in range(n_params):
                for j in range(i, n_params):
                    v = 0.5 * (P[i, j, r] + P[j, i, r]) * inflation[r]
                    P[i, j, r] = v
                    P[j, i, r] = v
            a = 0.0
            for j in range(n_params):
                a += theta[j, r] * d.r_basis[k, j]
            s.u_ff[now, r] = a
            uk = s.u_fb[now, r] + a
            s.u[now, r] = uk
            yk = s.y0[now, r]
            err = rs - yk
            sse[r] += err * err
            emax[r] = max(emax[r], abs(err)) + 0.0
        if k + 1 == task_end:
            for r in range(n_lanes):
                tasks.sse[r, task] = sse[r]
                tasks.max_error[r, task] = emax[r]
                for j in range(n_params):
                    tasks.theta[r, task, j] = theta[j, r]
                sse[r] = 0.0
                emax[r] = 0.0
            task += 1
            if task < d.task_starts.size - 1:
                task_end = d.task_starts[task + 1]
    return 0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lanes", type=int, default=128)
    parser.add_argument("--rounds", type=int, default=11)
    args = parser.parse_args()
    config = load_config("configs/paper.yaml", ["noise.variance=1e-13"])
    inputs = kernel_inputs(prepare(build_experiment(config)))
    loop, coefficients, n_lanes = inputs.loop, inputs.coefficients, args.lanes
    n, n_tasks = loop.n_samples, loop.reference.n_tasks
    noise = np.empty((n, n_lanes))
    keyed_normals(1, (7,), 0, noise)
    rows = 1 << int(np.ceil(np.log2(inputs.history + 1)))  # run_lanes' ring buffers
    deltas = _deltas(loop, coefficients)
    basis = np.ascontiguousarray(loop.feedforward.basis, dtype=float)
    drive = Drive(loop.r_shaped, loop.r_basis, basis, noise, 3e-7, loop.reference.task_starts,
                  inputs.history, rows - 1, *deltas)  # fmt: skip
    if stage_forms(coefficients, drive.plant_delta, None) != ("two", "rigid"):
        raise SystemExit("configs/paper.yaml no longer has the forms this loop reproduces")

    def new_tasks() -> TaskRecord:
        shape = (n_lanes, n_tasks)
        nan = np.nan
        return TaskRecord(np.full((*shape, 1), nan), np.full(shape, nan), np.full(shape, nan),
                          np.zeros(shape, np.int64), np.full(n_lanes, -1, np.int64))  # fmt: skip

    staged_driver = loop.experiment.estimator.driver()
    staged = staged_driver.compiled("two", "rigid", False)  # the staged form of these blocks
    generated = staged_driver.form(coefficients, drive, None, False)  # what a sweep runs

    def calling(compiled):
        def call() -> TaskRecord:
            sizes = {"plant_state": 2, "feedback_state": 2, "increment": 2}
            signals = Signals(*(np.zeros((sizes.get(f, rows), n_lanes)) for f in Signals._fields))
            traces = Traces(*(np.zeros(trace_shape(f, 1, n_lanes, 1)) for f in Traces._fields))
            tasks = new_tasks()
            compiled(coefficients, drive, signals, traces, tasks, inputs.settings, None)
            return tasks

        return call

    candidates = {"the staged driver (a pass per stage)": calling(staged)}
    compiled = {}  # name -> the compiled function whose machine code is inspected
    if generated is not staged:  # (loaded from numba's cache: its code is not inspected)
        candidates["the fused pass (ffopt/kernel/fused.py)"] = calling(generated)
        compiled["the fused pass (ffopt/kernel/fused.py)"] = None
    for prefetch in (False, True):
        fused = _make_fused(prefetch)

        def run(fused=fused) -> TaskRecord:
            tasks = new_tasks()
            fused(coefficients, drive, tasks, inputs.settings, rows)
            return tasks

        name = f"by hand, {'with' if prefetch else 'without'} the noise prefetch"
        candidates[name], compiled[name] = run, fused

    def arrays() -> TaskRecord:
        sizes = {"plant_state": 2, "feedback_state": 2, "increment": 2}
        signals = Signals(*(np.zeros((sizes.get(f, rows), n_lanes)) for f in Signals._fields))
        tasks = new_tasks()
        through_lane_arrays(coefficients, drive, signals, tasks, inputs.settings)
        return tasks

    name = "by hand, through the staged lane arrays"
    candidates[name], compiled[name] = arrays, through_lane_arrays
    reference = candidates["the staged driver (a pass per stage)"]()
    for name, function in compiled.items():
        result = candidates[name]()
        for field in ("theta", "sse", "max_error"):
            a, b = getattr(reference, field), getattr(result, field)
            if not np.array_equal(a.view(np.uint64), b.view(np.uint64)):
                raise SystemExit(f"{name}: {field} differs from the staged driver's")
        code = "".join(function.inspect_asm().values()) if function is not None else None
        vector = f"; vdivpd {code.count('vdivpd')} in its code" if code is not None else ""
        print(f"{name}: bit-identical to the staged driver{vector}")
    times = {name: [] for name in candidates}
    for _ in range(args.rounds):  # in turns: this VM's speed drifts
        for name, f in candidates.items():
            start = time.perf_counter()
            f()
            times[name].append(time.perf_counter() - start)
    per_step = 1e9 / (n * n_lanes)
    print(f"ns per sample-step, {n_lanes} lanes, best / median of {args.rounds} in turns:")
    for name, t in times.items():
        print(f"  {name:40s} {min(t) * per_step:5.2f} / {np.median(t) * per_step:5.2f}")


if __name__ == "__main__":
    main()
