"""The staged kernel: compiled steps against their plain twins, the extension point for a new
estimator, and numba's on-disk cache."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from dataclasses import dataclass
from typing import ClassVar

import numba as nb
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from ffopt.estimators import Estimator, accumulate, rls_update
from ffopt.estimators.batch_ls import batch_accumulate
from ffopt.estimators.rls import rls_step
from ffopt.kernel.stages import (
    feedback,
    feedforward_and_error,
    lane_theta,
    mark_failures,
    next_task,
    plant_and_measure,
    record_regressors,
    record_theta,
    regressors,
)
from ffopt.simulation import prepare, simulate
from tests.conftest import ROOT, paper_experiment


def _lane_rls(theta, P, phi, ubar, forgetting, limit):
    """Run the compiled rls_step on R lanes given lane-major inputs."""
    n_lanes, n_a = theta.shape
    th = np.ascontiguousarray(theta.T)
    PP = np.ascontiguousarray(np.moveaxis(P, 0, -1))
    ph = np.ascontiguousarray(phi.T)
    work = [np.zeros((n_a, n_lanes)), np.zeros(n_lanes), np.zeros(n_lanes), np.zeros(n_lanes)]
    rls_step(n_lanes, th, PP, ph, np.asarray(ubar, float), np.ones(n_lanes), 1.0, forgetting,
             1.0 / forgetting, limit, *work)  # fmt: skip
    return th.T, np.moveaxis(PP, -1, 0)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n_a=st.integers(1, 4),
    lanes=st.integers(1, 5),
    forgetting=st.sampled_from([1.0, 0.999, 0.95]),
    limit=st.sampled_from([np.inf, 50.0]),
)
def test_compiled_rls_step_equals_its_plain_twin(seed, n_a, lanes, forgetting, limit):
    # twin: ffopt.estimators.rls.rls_update, 200 steps on random data, every lane on its own.
    # The twin does the same operations in the same order, so the two agree bit for bit (the
    # issue asks for 1e-12; the downdate's cancellation would amplify any reordering).
    rng = np.random.default_rng(seed)
    theta = rng.standard_normal((lanes, n_a))
    P = np.stack([10.0 * np.eye(n_a)] * lanes)
    ref_theta, ref_P = theta.copy(), P.copy()
    for _ in range(200):
        phi = rng.standard_normal((lanes, n_a)) * 10.0 ** rng.integers(-2, 3, n_a)
        ubar = rng.standard_normal(lanes)
        theta, P = _lane_rls(theta, P, phi, ubar, forgetting, limit)
        for r in range(lanes):
            ref_theta[r], ref_P[r] = rls_update(ref_theta[r], ref_P[r], phi[r], ubar[r],
                                                forgetting, limit)  # fmt: skip
    np.testing.assert_array_equal(theta, ref_theta)
    np.testing.assert_array_equal(P, ref_P)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n_a=st.integers(1, 4), lanes=st.integers(1, 4))
def test_compiled_batch_accumulate_equals_its_plain_twin(seed, n_a, lanes):
    # twin: ffopt.estimators.batch_ls.accumulate; same operations, so equal bit for bit
    rng = np.random.default_rng(seed)
    normal = np.zeros((n_a, n_a, lanes))
    rhs = np.zeros((n_a, lanes))
    ref = [(np.zeros((n_a, n_a)), np.zeros(n_a)) for _ in range(lanes)]
    for _ in range(50):
        phi = rng.standard_normal((n_a, lanes))
        ubar = rng.standard_normal(lanes)
        batch_accumulate(lanes, normal, rhs, phi, ubar)
        ref = [accumulate(*ref[r], phi[:, r], ubar[r]) for r in range(lanes)]
    for r in range(lanes):
        np.testing.assert_array_equal(normal[:, :, r], ref[r][0])
        np.testing.assert_array_equal(rhs[:, r], ref[r][1])


# ---------------------------------------------------------------- a new estimator, in one place
@nb.njit(error_model="numpy", inline="always")
def nlms_step(n_lanes, theta, phi, ubar, step_size):
    """Normalised LMS: theta += mu phi (ubar - phi' theta) / (1 + phi' phi)."""
    n_params = phi.shape[0]
    for r in range(n_lanes):
        err = ubar[r]
        norm = 1.0
        for i in range(n_params):
            err -= phi[i, r] * theta[i, r]
            norm += phi[i, r] * phi[i, r]
        for i in range(n_params):
            theta[i, r] += step_size * phi[i, r] * err / norm


@nb.njit(error_model="numpy")
def drive_nlms(c, d, s, traces, tasks, settings, changes):
    n_samples, n_lanes = d.noise.shape
    n_params = len(c.theta_init)
    n_taps = len(c.basis[0])
    record = traces.theta.shape[0] == n_samples
    theta = lane_theta(c.theta_init, n_lanes)
    phi = np.zeros((n_params, n_lanes))
    ubar = np.zeros(n_lanes)
    sse = np.zeros(n_lanes)
    emax = np.zeros(n_lanes)
    tasks.failed_at[:] = -1
    n_failed = 0
    task = 0
    task_end = d.task_starts[1]
    for k in range(n_samples):
        m = d.history + k
        now = m & d.mask
        plant_and_measure(n_lanes, c, d, s, k, m, now, changes)
        feedback(n_lanes, c, s, m, now, d.mask)
        regressors(n_lanes, n_params, n_taps, d.basis, c.shaper, s.y_m, s.u, m, d.mask, phi,
                   ubar)  # fmt: skip
        nlms_step(n_lanes, theta, phi, ubar, settings[0])
        if record:
            record_regressors(n_params, n_lanes, traces, k, phi, ubar)
        bad = feedforward_and_error(n_params, n_lanes, theta, d, s, k, now, sse, emax)
        if record:
            record_theta(n_params, n_lanes, traces, k, theta)
        if bad:
            n_failed = mark_failures(n_lanes, s, now, k, tasks.failed_at, n_failed)
        if k + 1 == task_end:
            task, task_end = next_task(n_params, n_lanes, tasks, task, theta, sse, emax,
                                       d.task_starts, task_end)  # fmt: skip
    return n_failed


@dataclass(frozen=True)
class NormalisedLMS:
    """A dummy estimator defined entirely in this file: settings, step, driver."""

    step_size: float = 0.5
    mode: ClassVar[str] = "online"
    method: ClassVar[str] = "nlms"
    label: ClassVar[str] = "normalised LMS (test)"
    records: ClassVar[frozenset[str]] = frozenset({"phi", "ubar"})
    estimates: ClassVar[bool] = True

    def driver(self):
        return drive_nlms

    def kernel_settings(self, loop) -> tuple:
        return (self.step_size,)

    def problems(self, basis_length: int) -> list[tuple[tuple, str]]:
        return []

    def signal_history(self, n_taps: int) -> int:
        return n_taps


def test_a_new_estimator_is_one_class_one_step_one_driver(tmp_path):
    from dataclasses import replace

    from ffopt import store

    estimator = NormalisedLMS()
    assert isinstance(estimator, Estimator)
    loop = prepare(replace(paper_experiment("tasks=3"), estimator=estimator))
    res = simulate(loop)
    # noise-free NLMS on the paper case converges to theta0 = m = 2 (eq. 37) ...
    np.testing.assert_allclose(res.tasks.theta[-1], [2.0], rtol=1e-9)
    # ... and the positioning error shrinks once it has
    assert res.tasks.rms_error[-1] < 1e-3 * res.tasks.rms_error[0]
    # the run layer took what the estimator records, nothing more
    assert res.phi is not None and res.covariance_diagonal is None
    # its regressor is Psi(q) y_m, built here from y_m independently of the kernel
    phi = np.convolve(res.y_m, loop.feedforward.basis[0])[: res.y_m.size]
    np.testing.assert_allclose(res.phi[:, 0], phi, rtol=1e-12, atol=1e-12 * np.abs(phi).max())
    store.write_run(tmp_path / "nlms.h5", res, "name: nlms\n")
    groups = store.read_groups(tmp_path / "nlms.h5")
    assert {"phi", "ubar"} <= set(groups["signals"]) and "covariance_diagonal" not in groups[
        "signals"
    ]


# ---------------------------------------------------------------- numba's on-disk cache
def test_a_second_process_loads_every_driver_from_the_cache():
    script = textwrap.dedent(
        """
        import json
        from ffopt.simulation import prepare, simulate
        from tests.conftest import paper_experiment
        out = {}
        for mode in ("none", "batch", "online"):
            loop = prepare(paper_experiment("tasks=1", f"estimator={{mode: {mode}}}"))
            simulate(loop)
            stats = loop.experiment.estimator.driver().stats
            out[mode] = [sum(stats.cache_hits.values()), sum(stats.cache_misses.values())]
        print(json.dumps(out))
        """
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    run = [sys.executable, "-c", script]
    subprocess.run(run, check=True, cwd=ROOT, env=env, capture_output=True)  # fill the cache
    second = subprocess.run(run, check=True, cwd=ROOT, env=env, capture_output=True, text=True)
    import json

    stats = json.loads(second.stdout)
    for mode, (hits, misses) in stats.items():
        assert misses == 0 and hits >= 1, (mode, hits, misses)
