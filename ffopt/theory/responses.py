"""What the first-order theory shares (docs/theory.md §3-§4): the loop's responses during a
task, the noise-free output with a given feedforward in use, the finite-record noise sums, and
the prediction's result.  Used by :mod:`ffopt.theory.bias` (LS) and :mod:`ffopt.theory.spread`
(spread, IV)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ffopt.simulation.experiment import PreparedLoop
from ffopt.statespace import ClosedLoop, closed_loop


def lagged(y: np.ndarray, taps: int) -> np.ndarray:
    """``(N, taps)`` with column a holding ``y(k - a)`` (zero before the record)."""
    out = np.zeros((y.size, taps))
    for a in range(taps):
        out[a:, a] = y[: y.size - a]
    return out


@dataclass(frozen=True)
class LoopResponses:
    """Impulse response of S, and the loop in its numerical form (ffopt.statespace) for the
    noise-free response."""

    s: np.ndarray  # impulse response of S over the record (s = delta in open loop)
    loop: ClosedLoop  # inputs [r_s, u_ff, v], output y0

    @property
    def s_support(self) -> np.ndarray:
        """``s`` up to its last non-zero sample (:func:`loop_responses` zeroes the tail below
        double precision): the filters built from it, and each task's cost, then grow with
        the loop's settling time, not with the record."""
        nonzero = np.flatnonzero(self.s)
        return self.s[: nonzero[-1] + 1 if nonzero.size else 1]


#: Relative energy of the tail of S's impulse response that is dropped: far below what double
#: precision keeps of any sum the theory forms from it (each term is below 1e-20 relative).
TAIL_ENERGY = 1e-40


def settled(s: np.ndarray) -> np.ndarray:
    """``s`` with the tail whose energy is below :data:`TAIL_ENERGY` of the total set to zero
    (a stable loop's response decays geometrically; a slow one keeps its whole record)."""
    energy = np.cumsum((s * s)[::-1])[::-1]  # energy[k] = sum_{j >= k} s_j^2
    total = energy[0]
    if not np.isfinite(total) or total == 0.0:
        return s
    tail = np.flatnonzero(energy <= TAIL_ENERGY * total)
    if tail.size == 0:
        return s
    out = s.copy()
    out[tail[0] :] = 0.0
    return out


def loop_responses(loop: PreparedLoop) -> LoopResponses:
    cl = closed_loop(loop.plant_state_space, loop.feedback_state_space)
    impulse = np.zeros(loop.n_samples)
    impulse[0] = 1.0
    zero = np.zeros(loop.n_samples)
    s = impulse + cl.response(zero, zero, impulse)  # y_m = y0 + v = S v
    return LoopResponses(s=settled(s), loop=cl)


def noise_sums(s: np.ndarray, taps: int, start: int, stop: int) -> tuple[np.ndarray, ...]:
    """``sum_{k=start}^{stop-1} C_SS(k)`` and ``sum C_ST(k)`` (each taps x taps).

    ``s`` may end before the record (its samples beyond are zero, :attr:`LoopResponses.
    s_support`): ``c_d(n) = sum_{j<=n} s_j s_{j+d}`` is then constant after its end, and its sum
    over the task is taken in closed form, so a task costs O(len(s)), not O(record).
    """
    n = s.size
    c_ss = np.zeros((taps, taps))
    c_st = np.zeros((taps, taps))
    # cumulative c_d(n) = sum_{j<=n} s_j s_{j+d}; sum over k of c_d(k - m) for m = max(a, b)
    for d in range(taps):
        prod = s[: max(n - d, 0)] * s[d:]
        c = np.cumsum(prod)  # c[i] = c_d(i); c_d(i) = c[-1] beyond
        cc = np.concatenate([[0.0], np.cumsum(c)])  # cc[i] = sum_{n' < i} c_d(n')
        last = c[-1] if c.size else 0.0
        for a in range(taps):
            b = a + d
            if b >= taps:
                break
            lo, hi = max(start - b, 0), max(stop - b, 0)
            inside = cc[min(hi, c.size)] - cc[min(lo, c.size)] if hi > lo else 0.0
            beyond = max(0, hi - max(lo, c.size)) * last  # n' >= len(c): c_d(n') = c[-1]
            c_ss[a, b] = c_ss[b, a] = inside + beyond
    for a in range(taps):
        for b in range(a, taps):
            count = max(0, stop - max(start, b))  # samples with k - b >= 0
            c_st[a, b] = (s[b - a] if b - a < n else 0.0) * count
    return c_ss, c_st - c_ss


@dataclass(frozen=True)
class BiasPrediction:
    """First-order prediction after each task, (n_tasks, n_a): the mean estimate ``theta`` and
    its standard deviation ``std``; NaN where no prediction applies."""

    theta: np.ndarray
    std: np.ndarray
    theta_true: np.ndarray
    #: per task, the noise's share of the normal (IV) matrix the theory linearises around
    #: (ffopt.theory.spread.noise_share); None where not computed
    noise_share: np.ndarray | None = None
    #: why there is no prediction where the theory applies but cannot predict (a sweep note)
    note: str | None = None
    #: whether the mean is a series in the noise, valid only where ``noise_share`` is small
    #: (IV's second-order mean), or not (LS's ratio of expectations, docs/theory.md §3: it
    #: holds at any share, as the spread does not)
    mean_expansion: bool = True


def deterministic_response(
    loop: PreparedLoop, theta_in_use: np.ndarray, responses: LoopResponses
) -> tuple[np.ndarray, np.ndarray]:
    """The noise-free output ``y_det`` with ``theta_in_use[task]`` in the feedforward, and the
    impulse response ``s`` of S (a unit impulse in open loop)."""
    task = loop.reference.task_index()
    u_ff = np.einsum("kj,kj->k", loop.r_basis, theta_in_use[task])
    y_det = responses.loop.response(loop.r_shaped, u_ff, np.zeros(loop.n_samples))
    return y_det, responses.s


def regression_target(loop: PreparedLoop) -> tuple[np.ndarray, np.ndarray, int]:
    """``(G, a, L)``: the basis matrix and the plant denominator ``a`` (``ubar = a(q) y0``
    exactly, whatever the basis; docs/theory.md §3), both zero-padded to ``L`` taps."""
    g = loop.feedforward.basis
    a = loop.feedforward.denominator
    taps = max(g.shape[1], a.size)
    return np.pad(g, ((0, 0), (0, taps - g.shape[1]))), np.pad(a, (0, taps - a.size)), taps
