"""A compiled linear recursion for the theory and the tests: a delta state space driven by
known inputs (:func:`ffopt.statespace.simulate_delta`)."""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True, error_model="numpy")
def delta_response(delta, b, c, d, w):
    """``y(k) = c x(k) + d w(k)``, ``x(k+1) = x(k) + (delta x(k) + b w(k))`` from ``x(0) = 0``;
    ``delta`` (n, n), ``b`` (n, m), ``c`` (n,), ``d`` (m,), ``w`` (N, m).  The increment is
    summed first and added to the state last (the delta form's accuracy, docs/theory.md §1b)."""
    n = c.size
    n_samples, n_inputs = w.shape
    x = np.zeros(n)
    inc = np.zeros(n)
    y = np.empty(n_samples)
    for k in range(n_samples):
        acc = 0.0
        for i in range(n):
            acc += c[i] * x[i]
        for j in range(n_inputs):
            acc += d[j] * w[k, j]
        y[k] = acc
        for i in range(n):
            s = 0.0
            for j in range(n):
                s += delta[i, j] * x[j]
            for j in range(n_inputs):
                s += b[i, j] * w[k, j]
            inc[i] = s
        for i in range(n):
            x[i] += inc[i]
    return y
