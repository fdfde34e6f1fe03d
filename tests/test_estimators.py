"""RLS and batch LS against least-squares oracles (docs/theory.md §2, §5)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ffopt.estimators import RLSFilter, least_squares, rls_update
from ffopt.kernel.linalg import solve_normal_equations


def _data(seed, n, n_a, noise=0.1):
    rng = np.random.default_rng(seed)
    scales = 10.0 ** rng.uniform(-1, 1, n_a)
    phi = rng.standard_normal((n, n_a)) * scales
    theta_true = rng.uniform(-3, 3, n_a)
    ubar = phi @ theta_true + noise * rng.standard_normal(n)
    return phi, ubar, theta_true


def _run_rls(phi, ubar, theta0, p0, lam, limit=np.inf):
    theta, P = np.array(theta0, float), p0 * np.eye(phi.shape[1])
    for k in range(phi.shape[0]):
        theta, P = rls_update(theta, P, phi[k], ubar[k], lam, limit)
    return theta, P


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 80),
    n_a=st.integers(1, 4),
    p0=st.sampled_from([1e-2, 1.0, 1e2, 1e4]),
)
def test_rls_lambda_one_equals_ridge_least_squares(seed, n, n_a, p0):
    # oracle (docs/theory.md §2): RLS with P0 = p0 I from theta_init equals ridge LS with prior
    # I/p0 centred on theta_init: solve(Phi'Phi + I/p0, Phi'Ubar + theta_init/p0)
    phi, ubar, _ = _data(seed, n, n_a)
    theta_init = np.random.default_rng(seed + 1).uniform(-1, 1, n_a)
    theta, P = _run_rls(phi, ubar, theta_init, p0, 1.0)
    # the oracle solved as the augmented least-squares problem [Phi; I/sqrt(p0)] theta =
    # [Ubar; theta_init/sqrt(p0)] by SVD: forming the normal matrix would square its condition
    # number (1e7 for one sample of four parameters at p0 = 1e4) and cost the oracle 1e-9
    aug = np.vstack([phi, np.eye(n_a) / np.sqrt(p0)])
    rhs = np.concatenate([ubar, theta_init / np.sqrt(p0)])
    oracle = np.linalg.lstsq(aug, rhs, rcond=None)[0]
    scale = max(1.0, np.max(np.abs(oracle)))
    np.testing.assert_allclose(theta, oracle, rtol=0, atol=1e-10 * scale)
    _, sv, vt = np.linalg.svd(aug, full_matrices=False)
    P_oracle = (vt.T / sv**2) @ vt  # (Phi'Phi + I/p0)^-1
    np.testing.assert_allclose(P, P_oracle, rtol=1e-8, atol=1e-12 * p0)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 120),
    n_a=st.integers(1, 3),
    lam=st.floats(0.9, 0.999),
)
def test_rls_with_forgetting_equals_exponentially_weighted_ls(seed, n, n_a, lam):
    # oracle: minimise sum_k lam^(n-1-k) e_k^2 + lam^n |theta - theta_init|^2 / p0
    phi, ubar, _ = _data(seed, n, n_a)
    p0 = 10.0
    theta_init = np.zeros(n_a)
    theta, P = _run_rls(phi, ubar, theta_init, p0, lam)
    w = lam ** np.arange(n - 1, -1, -1)
    normal = (phi * w[:, None]).T @ phi + lam**n * np.eye(n_a) / p0
    oracle = np.linalg.solve(normal, (phi * w[:, None]).T @ ubar)
    np.testing.assert_allclose(theta, oracle, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(P, np.linalg.inv(normal), rtol=1e-7, atol=1e-10)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 200), n_a=st.integers(1, 4),
       lam=st.sampled_from([1.0, 0.99, 0.95]))  # fmt: skip
def test_covariance_stays_symmetric_positive_definite(seed, n, n_a, lam):
    phi, ubar, _ = _data(seed, n, n_a)
    phi[n // 2 :] *= 0.0  # a stretch without excitation: wind-up territory for lam < 1
    theta, P = np.zeros(n_a), 100.0 * np.eye(n_a)
    limit = np.trace(P)
    for k in range(n):
        theta, P = rls_update(theta, P, phi[k], ubar[k], lam, limit)
        assert np.array_equal(P, P.T)
        assert np.all(np.linalg.eigvalsh(P) > 0)
        assert np.trace(P) <= limit * (1 + 1e-12)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 100), n_a=st.integers(1, 4),
       lam=st.sampled_from([1.0, 0.98]))  # fmt: skip
def test_filter_class_agrees_with_plain_function(seed, n, n_a, lam):
    phi, ubar, _ = _data(seed, n, n_a)
    theta_a, P_a = np.zeros(n_a), 50.0 * np.eye(n_a)
    filt = RLSFilter(theta_a, P_a, lam, 1e3)
    for k in range(n):
        theta_a, P_a = rls_update(theta_a, P_a, phi[k], ubar[k], lam, 1e3)
        filt.update(phi[k], ubar[k])
    np.testing.assert_array_equal(filt.theta, theta_a)
    np.testing.assert_array_equal(filt.P, P_a)


def test_noise_free_rls_recovers_the_true_parameter():
    phi, ubar, theta_true = _data(3, 400, 3, noise=0.0)
    theta, _ = _run_rls(phi, ubar, np.zeros(3), 1e8, 1.0)
    np.testing.assert_allclose(theta, theta_true, rtol=1e-6)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(5, 200), n_a=st.integers(1, 4))
def test_batch_least_squares_matches_lstsq_and_normal_equations(seed, n, n_a):
    # oracle: numpy.linalg.lstsq on the unscaled problem (eq. 20)
    phi, ubar, _ = _data(seed, n, n_a)
    if n < n_a:
        return
    ours = least_squares(phi, ubar)
    oracle = np.linalg.lstsq(phi, ubar, rcond=None)[0]
    np.testing.assert_allclose(ours, oracle, rtol=1e-9, atol=1e-10)
    kernel = np.zeros(n_a)
    assert solve_normal_equations(phi.T @ phi, phi.T @ ubar, kernel)
    np.testing.assert_allclose(kernel, oracle, rtol=1e-7, atol=1e-8)


def test_batch_least_squares_flags_singular_problems():
    phi = np.zeros((10, 2))
    assert least_squares(phi, np.ones(10)) is None
    theta = np.array([1.5, -2.0])
    assert not solve_normal_equations(phi.T @ phi, np.zeros(2), theta)
    np.testing.assert_array_equal(theta, [1.5, -2.0])  # untouched: previous estimate kept
    collinear = np.column_stack([np.arange(10.0), 2 * np.arange(10.0)])
    assert least_squares(collinear, np.ones(10)) is None
    assert not solve_normal_equations(collinear.T @ collinear, collinear.T @ np.ones(10), theta)


def test_scaled_columns_do_not_break_batch_least_squares():
    # acceleration / jerk / snap columns at Ts = 1 ms differ by ~1e3 each (docs/theory.md §5)
    rng = np.random.default_rng(0)
    phi = rng.standard_normal((500, 3)) * np.array([1.0, 1e3, 1e6])
    theta_true = np.array([2.0, 1e-3, 1e-6])
    ubar = phi @ theta_true
    np.testing.assert_allclose(least_squares(phi, ubar), theta_true, rtol=1e-9)
    kernel = np.zeros(3)
    assert solve_normal_equations(phi.T @ phi, phi.T @ ubar, kernel)
    np.testing.assert_allclose(kernel, theta_true, rtol=1e-6)


@pytest.mark.parametrize("p0", [1.0, 1e3])
def test_one_rls_step_by_hand(p0):
    # by hand: K = p0 phi/(1 + p0 phi^2), theta = K ubar (theta_init = 0), P = p0/(1 + p0 phi^2)
    theta, P = rls_update(np.zeros(1), p0 * np.eye(1), np.array([2.0]), 3.0)
    assert theta[0] == pytest.approx(p0 * 2 * 3 / (1 + 4 * p0), rel=1e-15)
    assert P[0, 0] == pytest.approx(p0 / (1 + 4 * p0), rel=1e-15)
