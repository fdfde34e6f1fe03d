"""The loop's numerical form: discrete state space in delta form, one section per plant part.

    x(k+1) = x(k) + delta x(k) + b u(k),    y(k) = c x(k) + d u(k)

``delta = A_d - I`` is stored, not ``A_d``: at high sample rates ``A_d`` is the identity plus
terms of order ``p Ts`` (1e-4 for a 1 Hz pole at 10 kHz), and ``A_d`` rounded to double keeps
only the leading digits of those terms, while ``delta`` keeps them all.  Every quantity of the
loop is computed from this form: the kernel's plant and controller states, the frequency
response (``(z - 1) I - delta`` with ``z - 1 = expm1(j omega Ts)``), the closed-loop poles
(``1 + eig(delta_cl)``) and the theory's impulse responses.  Polynomials in ``q^-1`` (``lti``)
remain the description stored in the files; near ``z = 1`` they lose digits (docs/theory.md §1b).

Sections:

* a rigid body ``1/(m s^2)`` sampled behind a ZOH in closed form (:func:`rigid_body`);
* any continuous ``(A, B, C, D)``, sampled by ZOH (:func:`zoh`, from one matrix exponential of
  an augmented matrix whose top-right block is ``phi_1(A Ts) = (e^{A Ts} - I)/(A Ts)``, so
  ``delta = A Ts phi_1(A Ts)`` is accurate relative to ``A Ts``) or by Tustin (:func:`tustin`,
  ``delta = (I - A Ts/2)^-1 A Ts``);
* continuous transfer functions as a balanced companion form (:func:`companion`), the parts of
  a sum (rigid body plus modes, eq. 36) side by side (:func:`parallel`), never multiplied out.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np


@dataclass(frozen=True)
class DeltaStateSpace:
    """A discrete SISO system in delta form (module docstring); ``delta`` (n, n), ``b``, ``c``
    (n,), ``d`` scalar.  ``n = 0`` is the zero system with gain ``d``."""

    delta: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: float
    sample_time: float

    @property
    def order(self) -> int:
        return int(self.b.size)

    @property
    def strictly_proper(self) -> bool:
        return self.d == 0.0

    @property
    def is_zero(self) -> bool:
        """True when the system's output is identically zero (``C_fb = 0``)."""
        return self.d == 0.0 and not (np.any(self.b) and np.any(self.c))

    @cached_property
    def blocks(self) -> list[np.ndarray]:
        """The groups of states that couple (:func:`_diagonal_blocks`)."""
        return _diagonal_blocks(self.delta)

    def frequency_response(self, omega) -> np.ndarray:
        """``c ((z - 1) I - delta)^-1 b + d`` at ``z = exp(j omega Ts)`` [rad/s]."""
        omega = np.asarray(omega, dtype=float)
        if self.order == 0:
            return np.full(omega.shape, complex(self.d))
        zm1 = _z_minus_one(omega.ravel() * self.sample_time)
        response = np.full(zm1.size, complex(self.d))
        for section in self._sections:  # the parts side by side (modes): each alone
            response += _solved_section(section, zm1)
        return response.reshape(omega.shape)

    def scan_response(self, omega) -> np.ndarray:
        """:meth:`frequency_response` on a grid, for locating where a response crosses a
        level: blocks of one and two states solved in closed form over the whole grid
        (Cramer's rule, forward stable for two unknowns: Higham, *Accuracy and Stability of
        Numerical Algorithms*, 2002, §1.10.1), larger ones as there.  The paper's loop on the
        margins' 20,000 frequencies: 4 ms, against 17 ms with one LAPACK solve per frequency;
        equal to that to within rounding times the block's condition number (tested).  The
        margins refine every crossing found on such a grid with :meth:`frequency_response`."""
        omega = np.asarray(omega, dtype=float)
        zm1 = _z_minus_one(omega.ravel() * self.sample_time)
        response = np.full(zm1.size, complex(self.d))
        for section in self._sections:
            delta, b, c, _ = section
            if b.size == 1:  # c b / (z - 1 - delta)
                response += c[0] * b[0] / (zm1 - delta[0, 0])
            elif b.size == 2:  # ((z - 1) I - delta) x = b, by Cramer's rule
                m00, m11 = zm1 - delta[0, 0], zm1 - delta[1, 1]
                m01, m10 = -delta[0, 1], -delta[1, 0]
                det = m00 * m11 - m01 * m10
                x0 = (b[0] * m11 - m01 * b[1]) / det
                x1 = (m00 * b[1] - m10 * b[0]) / det
                response += c[0] * x0 + c[1] * x1
            else:
                response += _solved_section(section, zm1)
        return response.reshape(omega.shape)

    @cached_property
    def _sections(self) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
        """Per coupled block (:attr:`blocks`): its ``delta``, ``b`` (complex), ``c`` and
        identity, taken out once (the margins' root finding evaluates single frequencies)."""
        return [(self.delta[np.ix_(block, block)], self.b[block].astype(complex),
                 self.c[block], np.eye(block.size)) for block in self.blocks]  # fmt: skip

    def simulate(self, u: np.ndarray) -> np.ndarray:
        """The response to ``u`` (N,) from rest (plain reference, O(N n^2) Python-free)."""
        return simulate_delta(self.delta, self.b[:, None], self.c, np.array([self.d]),
                              np.asarray(u, dtype=float)[:, None])  # fmt: skip


#: Memory for the batch of resolvent matrices of one frequency-response chunk.
FREQUENCY_BYTES = 1 << 26


def _z_minus_one(theta: np.ndarray) -> np.ndarray:
    """``z - 1`` at ``z = exp(j theta)`` without cancellation: ``cos(theta) - 1 = -2
    sin^2(theta / 2)``."""
    return -2.0 * np.sin(theta / 2) ** 2 + 1j * np.sin(theta)


def _solved_section(section, zm1: np.ndarray) -> np.ndarray:
    """``c ((z - 1) I - delta)^-1 b`` of one section (``DeltaStateSpace._sections``) at every
    ``z - 1`` in ``zm1``: one LAPACK solve per frequency, a few frequencies at a time (bounded
    memory)."""
    delta, b, c, eye = section
    out = np.empty(zm1.size, dtype=complex)
    step = max(1, FREQUENCY_BYTES // (16 * b.size * b.size))
    for lo in range(0, zm1.size, step):
        z = zm1[lo : lo + step]
        mats = z[:, None, None] * eye - delta[None, :, :]
        rhs = np.broadcast_to(b, (z.size, b.size))[..., None]
        out[lo : lo + step] = np.linalg.solve(mats, rhs)[..., 0] @ c
    return out


def _diagonal_blocks(delta: np.ndarray) -> list[np.ndarray]:
    """The states that couple (``delta_ij != 0`` either way), as groups: a block-diagonal
    ``delta`` (a flexible plant's rigid body and modes) gives one group per part, so its
    frequency response costs O(n) per frequency instead of O(n^3) (100 modes: 202 states)."""
    n = delta.shape[0]
    linked = (delta != 0) | (delta.T != 0)
    group = np.full(n, -1)
    blocks = []
    for first in range(n):
        if group[first] >= 0:
            continue
        members, frontier = [first], [first]
        group[first] = len(blocks)
        while frontier:
            nxt = np.flatnonzero(linked[frontier].any(axis=0) & (group < 0))
            group[nxt] = len(blocks)
            members.extend(nxt.tolist())
            frontier = nxt.tolist()
        blocks.append(np.sort(np.array(members)))
    return blocks


def _augmented_expm(a: np.ndarray, b: np.ndarray, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """``(delta, b_d)`` of the ZOH sampling of ``x' = A x + B u``: the exponential of
    ``[[A Ts, I, B Ts], [0, 0, 0], [0, 0, 0]]`` holds ``phi_1(A Ts)`` and ``phi_1(A Ts) B Ts``."""
    from scipy.linalg import expm  # only here: keeps scipy off the start-up path

    n = a.shape[0]
    aug = np.zeros((2 * n + 1, 2 * n + 1))
    aug[:n, :n] = a * ts
    aug[:n, n : 2 * n] = np.eye(n)
    aug[:n, 2 * n] = b * ts
    e = expm(aug)
    phi1 = e[:n, n : 2 * n]
    return (a * ts) @ phi1, e[:n, 2 * n]


def zoh(a, b, c, d: float, sample_time: float) -> DeltaStateSpace:
    """Exact sampling of a continuous ``(A, B, C, D)`` behind a zero-order hold."""
    a, b, c = (np.atleast_2d(np.asarray(a, float)), np.asarray(b, float).ravel(),
               np.asarray(c, float).ravel())  # fmt: skip
    if b.size == 0:
        return DeltaStateSpace(np.zeros((0, 0)), b, c, float(d), sample_time)
    delta, bd = _augmented_expm(a, b, sample_time)
    return DeltaStateSpace(delta, bd, c.copy(), float(d), sample_time)


def tustin(a, b, c, d: float, sample_time: float) -> DeltaStateSpace:
    """Bilinear (Tustin) sampling, no pre-warping: ``s = (2/Ts)(z - 1)/(z + 1)``."""
    a, b, c = (np.atleast_2d(np.asarray(a, float)), np.asarray(b, float).ravel(),
               np.asarray(c, float).ravel())  # fmt: skip
    n = b.size
    if n == 0:
        return DeltaStateSpace(np.zeros((0, 0)), b, c, float(d), sample_time)
    ima = np.eye(n) - a * (sample_time / 2)
    delta = np.linalg.solve(ima, a * sample_time)  # A_d - I = (I - A Ts/2)^-1 A Ts
    bd = np.linalg.solve(ima, b * sample_time)
    cd = np.linalg.solve(ima.T, c)
    return DeltaStateSpace(delta, bd, cd, float(d + 0.5 * c @ bd), sample_time)


#: LAPACK's balancing constants (dgebal): the radix of the scalings, the improvement a
#: scaling must bring, and the safe range of the scalings (``dlamch('S') / dlamch('P')``).
_RADIX = 2.0
_FACTOR = 0.95
_SAFE_MIN1 = np.finfo(float).tiny / (np.finfo(float).eps / 2)
_SAFE_MAX1 = 1.0 / _SAFE_MIN1
_SAFE_MIN2 = _SAFE_MIN1 * _RADIX
_SAFE_MAX2 = 1.0 / _SAFE_MIN2


def balance_scaling(a: np.ndarray) -> np.ndarray:
    """The diagonal scaling ``t`` (powers of two) that balances ``a``: ``T^-1 A T`` with
    ``T = diag(t)`` has rows and columns of comparable 2-norms.

    LAPACK's ``dgebal`` with ``job = 'S'`` (scaling, no permutation; Parlett & Reinsch), step
    for step, so that it returns what ``scipy.linalg.matrix_balance(a, permute=False)`` does
    (tested) without importing ``scipy.linalg`` on the run path (a quarter of a second).
    """
    a = np.array(a, dtype=float)
    n = a.shape[0]
    scale = np.ones(n)
    converged = False
    while not converged:
        converged = True
        for i in range(n):
            c = float(np.linalg.norm(a[:, i]))
            r = float(np.linalg.norm(a[i, :]))
            ca = float(np.max(np.abs(a[:, i])))
            ra = float(np.max(np.abs(a[i, :])))
            if c == 0.0 or r == 0.0:
                continue
            if not np.isfinite(c + ca + r + ra):
                raise FloatingPointError("balancing: the matrix is not finite")
            g, f, total = r / _RADIX, 1.0, c + r
            while c < g and max(f, c, ca) < _SAFE_MAX2 and min(r, g, ra) > _SAFE_MIN2:
                f, c, ca, r, g, ra = (f * _RADIX, c * _RADIX, ca * _RADIX, r / _RADIX,
                                      g / _RADIX, ra / _RADIX)  # fmt: skip
            g = c / _RADIX
            while g >= r and max(r, ra) < _SAFE_MAX2 and min(f, c, g, ca) > _SAFE_MIN2:
                f, c, g, ca, r, ra = (f / _RADIX, c / _RADIX, g / _RADIX, ca / _RADIX,
                                      r * _RADIX, ra * _RADIX)  # fmt: skip
            if c + r >= _FACTOR * total:
                continue
            if f < 1.0 and scale[i] < 1.0 and f * scale[i] <= _SAFE_MIN1:
                continue
            if f > 1.0 and scale[i] > 1.0 and scale[i] >= _SAFE_MAX1 / f:
                continue
            scale[i] *= f
            converged = False
            a[i, :] *= 1.0 / f
            a[:, i] *= f
    return scale


def companion(num, den) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """A continuous ``num(s)/den(s)`` (descending powers) as a controllable companion form,
    balanced by a diagonal similarity of powers of two (exact, :func:`balance_scaling`):
    ``(A, B, C, D)``."""
    num = np.trim_zeros(np.asarray(num, float), "f")
    den = np.trim_zeros(np.asarray(den, float), "f")
    num = num if num.size else np.zeros(1)
    lead = den[0]
    den, num = den / lead, num / lead
    n = den.size - 1
    num = np.pad(num, (n + 1 - num.size, 0))
    d = float(num[0])
    if n == 0:
        return np.zeros((0, 0)), np.zeros(0), np.zeros(0), d
    c = (num[1:] - d * den[1:])[::-1]  # C of x1' = x2, ..., xn' = -sum den_i x + u
    a = np.zeros((n, n))
    a[-1, :] = -den[1:][::-1]
    a[:-1, 1:] = np.eye(n - 1)
    b = np.zeros(n)
    b[-1] = 1.0
    scale = balance_scaling(a)
    a = a * scale[None, :] / scale[:, None]  # T^-1 A T with T = diag(scale)
    return a, b / scale, c * scale, d


def rigid_body(mass: float, sample_time: float) -> DeltaStateSpace:
    """``1/(m s^2)`` behind a ZOH, exactly (eq. 37): state (position, velocity)."""
    ts = sample_time
    delta = np.array([[0.0, ts], [0.0, 0.0]])
    return DeltaStateSpace(delta, np.array([ts * ts / (2.0 * mass), ts / mass]),
                           np.array([1.0, 0.0]), 0.0, ts)  # fmt: skip


def parallel(*parts: DeltaStateSpace) -> DeltaStateSpace:
    """The sum of ``parts`` (same input, outputs added): block-diagonal ``delta``."""
    n = sum(p.order for p in parts)
    delta = np.zeros((n, n))
    i = 0
    for p in parts:
        delta[i : i + p.order, i : i + p.order] = p.delta
        i += p.order
    return DeltaStateSpace(delta, np.concatenate([p.b for p in parts]),
                           np.concatenate([p.c for p in parts]), float(sum(p.d for p in parts)),
                           parts[0].sample_time)  # fmt: skip


def from_polynomials(num, den, sample_time: float) -> DeltaStateSpace:
    """A discrete ``num(q^-1)/den(q^-1)`` as given (observable companion form): the user's own
    coefficients, so this is the difference equation itself, digit for digit in its poles."""
    num = np.asarray(num, float)
    den = np.asarray(den, float)
    num, den = num / den[0], den / den[0]
    n = max(num.size, den.size) - 1
    num, den = np.pad(num, (0, n + 1 - num.size)), np.pad(den, (0, n + 1 - den.size))
    d = float(num[0])
    if n == 0:
        return DeltaStateSpace(np.zeros((0, 0)), np.zeros(0), np.zeros(0), d, sample_time)
    # x_i(k+1) = x_{i+1}(k) - den_i y(k) + num_i u(k), y = x_1 + d u  (observer form)
    ad = np.zeros((n, n))
    ad[:, 0] = -den[1:]
    ad[:-1, 1:] = np.eye(n - 1)
    return DeltaStateSpace(ad - np.eye(n), num[1:] - den[1:] * d,
                           np.eye(n)[0], d, sample_time)  # fmt: skip


@dataclass(frozen=True)
class ClosedLoop:
    """The loop of Fig. 1 as one delta state space ``X = [x_p; x_c]`` with inputs
    ``w = [r_s, u_ff, v]`` and output ``y0`` (docs/theory.md §1b)."""

    delta: np.ndarray  # (n, n)
    b: np.ndarray  # (n, 3)
    c: np.ndarray  # (n,)

    @cached_property
    def _mu(self) -> np.ndarray:
        """``eig(delta)``: the poles less one, computed once."""
        return np.linalg.eigvals(self.delta) if self.c.size else np.zeros(0, complex)

    def poles(self) -> np.ndarray:
        """Closed-loop poles ``1 + eig(delta)`` in z."""
        return 1.0 + self._mu

    def max_pole_magnitude(self) -> float:
        """``max |1 + mu|`` over ``mu = eig(delta)``, from ``sqrt(1 + 2 Re mu + |mu|^2)`` so that
        a pole at ``1 - 1e-6`` is not rounded onto the unit circle."""
        mu = self._mu
        if not mu.size:
            return 0.0
        return float(np.max(np.sqrt(np.maximum(1.0 + (2 * mu.real + np.abs(mu) ** 2), 0.0))))

    def stable(self) -> bool:
        """Every pole inside the unit circle by more than the eigenvalues' rounding:
        ``|1 + mu|^2 - 1 = 2 Re mu + |mu|^2`` below ``-8 n eps max(1, max |mu|)``.

        LAPACK balances ``delta`` (its entries mix the loop's units: gains of 1e8 beside
        steps of 1e-6) and returns eigenvalues exact for a matrix within about ``n eps`` of
        the balanced one, whose size is that of its eigenvalues (``|mu| < 2`` for every pole
        inside the circle).  A pole closer to the circle than that is inside or on it as the
        rounding falls: a rigid body under a feedback 1e-300 times too weak has its double
        pole at z = 1 moved by 1e-150, and builds of LAPACK put it on either side of the
        circle.  Such a loop is called marginal, not stable.  The margin is about 1e-14 for
        the paper's loop, far below any slow pole a loop is built with (1 - 1e-9 is a time
        constant of 1e9 samples)."""
        mu = self._mu
        if not mu.size:
            return True
        rounding = 8 * mu.size * np.finfo(float).eps * max(1.0, float(np.max(np.abs(mu))))
        return bool(np.all(2 * mu.real + np.abs(mu) ** 2 < -rounding))

    def response(self, r_shaped, u_ff, v) -> np.ndarray:
        """``y0`` driven by the three inputs (each (N,)), from rest."""
        w = np.ascontiguousarray(np.stack([r_shaped, u_ff, v], axis=1), dtype=float)
        return simulate_delta(self.delta, self.b, self.c, np.zeros(3), w)


def closed_loop(plant: DeltaStateSpace, controller: DeltaStateSpace) -> ClosedLoop:
    """``y0 = c_p x_p``, ``e = r_s - y0 - v``, ``u = c_c x_c + d_c e + u_ff`` (the kernel's
    order of operations, docs/theory.md §1); the plant must be strictly proper."""
    cp, bp, bc, cc, dc = plant.c, plant.b, controller.b, controller.c, controller.d
    n_p, n_c = plant.order, controller.order
    n = n_p + n_c
    delta = np.zeros((n, n))
    delta[:n_p, :n_p] = plant.delta - dc * np.outer(bp, cp)
    delta[:n_p, n_p:] = np.outer(bp, cc)
    delta[n_p:, :n_p] = -np.outer(bc, cp)
    delta[n_p:, n_p:] = controller.delta
    b = np.zeros((n, 3))
    b[:n_p, 0], b[:n_p, 1], b[:n_p, 2] = bp * dc, bp, -bp * dc
    b[n_p:, 0], b[n_p:, 2] = bc, -bc
    return ClosedLoop(delta, b, np.concatenate([cp, np.zeros(n_c)]))


def simulate_delta(delta, b, c, d, w) -> np.ndarray:
    """``y`` (N,) of ``x(k+1) = x + delta x + b w(k)``, ``y = c x + d w(k)`` from rest; ``b``
    (n, m), ``w`` (N, m).  Compiled (a recursion over samples)."""
    from ffopt.kernel.simulate import delta_response

    return delta_response(np.ascontiguousarray(delta, dtype=float),
                          np.ascontiguousarray(b, dtype=float),
                          np.ascontiguousarray(c, dtype=float),
                          np.ascontiguousarray(d, dtype=float),
                          np.ascontiguousarray(w, dtype=float))  # fmt: skip
