"""Measurement noise: keyed PCG64 streams turned into standard normals by a compiled ziggurat.

Streams are keyed, not counted (docs/theory.md §6): realization ``key`` of root ``seed`` draws
from ``PCG64(SeedSequence(seed, spawn_key=key))``, whatever else runs, in whatever order.

The raw 64-bit words (``PCG64.random_raw``, ~5 ns each here) become normals with the 256-layer
ziggurat of Marsaglia & Tsang (2000) in Doornik's (2005) form (ZIGNOR): one word gives the layer
(low 8 bits) and a uniform in (-1, 1) (top 53 bits); about 99 % of draws take that fast path,
the rest test a wedge or sample the tail beyond ``R`` with Marsaglia's exponential method.  It
runs at about half the cost of ``Generator.standard_normal`` on this machine, which matters
because noise generation is a third of a sweep's work.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from ffopt.kernel.cache import ensure_fresh
from ffopt.simulation.streams import (
    entropy_prefix,
    entropy_with,
    pcg64_output,
    pcg64_state,
    pcg64_step,
)

#: Ziggurat constants for 256 layers (Marsaglia & Tsang 2000): tail start and layer area.
R = 3.6541528853610088
V = 0.00492867323399
_TO_UNIT = 2.0**-53
_B11 = np.uint64(11)
_LAYER = np.uint64(255)


def _tables() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Layer edges x[0..256] (x[0] the base strip's virtual width, x[256] = 0), ratios, f(x)."""
    x = np.empty(257)
    f = math.exp(-0.5 * R * R)
    x[0] = V / f
    x[1] = R
    for i in range(2, 256):
        x[i] = math.sqrt(-2.0 * math.log(V / x[i - 1] + f))
        f = math.exp(-0.5 * x[i] * x[i])
    x[256] = 0.0
    ratio = x[1:] / x[:-1]  # |u| below this: inside the layer's rectangle, accept at once
    fx = np.exp(-0.5 * x * x)
    return x, ratio, fx


X_TABLE, RATIO_TABLE, F_TABLE = _tables()


@nb.njit(cache=True, error_model="numpy")
def fill_standard_normal(raw, used, out, filled, x, ratio, fx):
    """Fill ``out[filled:]`` from ``raw[used:]``; returns ``(filled, used)`` reached.

    Stops early (returning ``filled < out.size``) only when ``raw`` runs out mid-draw; the
    caller then supplies more words and calls again with the returned positions, which keeps
    the stream-to-sample map independent of buffer sizes.
    """
    n_raw = raw.size
    n = out.size
    while filled < n:
        start = used
        while True:
            if used >= n_raw:
                return filled, start  # not enough words: redo this draw with more
            w = raw[used]
            used += 1
            i = w & np.uint64(255)
            u = 2.0 * ((w >> np.uint64(11)) * _TO_UNIT) - 1.0
            if abs(u) < ratio[i]:
                out[filled] = u * x[i]
                break
            if i == 0:  # the tail beyond R, Marsaglia's method
                tail = 0.0
                ok = False
                while used + 1 < n_raw:
                    a = ((raw[used] >> np.uint64(11)) + 1) * _TO_UNIT  # (0, 1]
                    b = ((raw[used + 1] >> np.uint64(11)) + 1) * _TO_UNIT
                    used += 2
                    xt = -math.log(a) / R
                    yt = -math.log(b)
                    if yt + yt > xt * xt:
                        tail = R + xt
                        ok = True
                        break
                if not ok:
                    return filled, start
                out[filled] = tail if u > 0 else -tail
                break
            xu = u * x[i]
            if used >= n_raw:
                return filled, start
            c = (raw[used] >> np.uint64(11)) * _TO_UNIT
            used += 1
            if fx[i + 1] + c * (fx[i] - fx[i + 1]) < math.exp(-0.5 * xu * xu):
                out[filled] = xu
                break
        filled += 1
    return filled, used


@nb.njit(cache=True, inline="always")
def _unit(word):
    """The top 53 bits of ``word`` as a double in [0, 1) (through int64: exact, and one
    scalar conversion where uint64 takes several)."""
    return np.int64(word >> _B11) * _TO_UNIT


@nb.njit(cache=True, inline="always")
def _next_word(streams, lane):
    """The next word of lane ``lane``'s stream (``streams`` rows: state hi, lo, inc hi, lo)."""
    s_hi, s_lo = pcg64_step(streams[0, lane], streams[1, lane], streams[2, lane],
                            streams[3, lane])  # fmt: skip
    streams[0, lane] = s_hi
    streams[1, lane] = s_lo
    return pcg64_output(s_hi, s_lo)


@nb.njit(cache=True, error_model="numpy")
def _slow_draw(word, streams, lane, x, ratio, fx):
    """Finish a draw whose first word ``word`` missed the fast path, taking further words
    from lane ``lane``'s stream exactly as :func:`fill_standard_normal` takes them from its
    buffer: a wedge test (one word), the tail (pairs of words), or a fresh draw."""
    while True:
        i = np.intp(word & _LAYER)
        u = 2.0 * _unit(word) - 1.0
        if abs(u) < ratio[i]:
            return u * x[i]
        if i == 0:  # the tail beyond R, Marsaglia's method
            while True:
                a = (np.int64(_next_word(streams, lane) >> _B11) + 1) * _TO_UNIT  # (0, 1]
                b = (np.int64(_next_word(streams, lane) >> _B11) + 1) * _TO_UNIT
                xt = -math.log(a) / R
                yt = -math.log(b)
                if yt + yt > xt * xt:
                    return R + xt if u > 0 else -(R + xt)
        xu = u * x[i]
        c = _unit(_next_word(streams, lane))
        if fx[i + 1] + c * (fx[i] - fx[i + 1]) < math.exp(-0.5 * xu * xu):
            return xu
        word = _next_word(streams, lane)


@nb.njit(cache=True, error_model="numpy")
def lane_normals(streams, out, x, ratio, fx):
    """Fill ``out`` (N, R), column r from the PCG64 stream of lane r (``streams`` (4, R):
    state hi, lo, increment hi, lo; advanced in place).

    Each column equals :func:`standard_normal` on that stream, word for word.  Per sample, the
    R generators step side by side (a loop the compiler vectorises: 1.3-1.7 ns a word here
    against ~5 ns for one stream, whose 128-bit multiply is a chain), then each word takes the
    ziggurat's fast path; the ~1 % that miss it finish in :func:`_slow_draw` from their own
    stream, so every lane consumes its words in the order of a single stream.
    """
    n, lanes = out.shape
    s_hi = np.empty(lanes, dtype=np.uint64)
    s_lo = np.empty(lanes, dtype=np.uint64)
    i_hi = np.empty(lanes, dtype=np.uint64)
    i_lo = np.empty(lanes, dtype=np.uint64)
    words = np.empty(lanes, dtype=np.uint64)
    missed = np.empty(lanes, dtype=np.intp)
    for r in range(lanes):
        s_hi[r], s_lo[r], i_hi[r], i_lo[r] = (
            streams[0, r],
            streams[1, r],
            streams[2, r],
            streams[3, r],
        )
    for k in range(n):
        for r in range(lanes):  # every lane's generator one step (vectorised over lanes)
            h, lo = pcg64_step(s_hi[r], s_lo[r], i_hi[r], i_lo[r])
            s_hi[r] = h
            s_lo[r] = lo
            words[r] = pcg64_output(h, lo)
        n_missed = 0
        for r in range(lanes):  # the fast path: inside the layer's rectangle (~99 %)
            w = words[r]
            i = np.intp(w & _LAYER)
            u = 2.0 * _unit(w) - 1.0
            out[k, r] = u * x[i]
            missed[n_missed] = r
            n_missed += abs(u) >= ratio[i]
        for j in range(n_missed):
            r = missed[j]
            streams[0, r], streams[1, r] = s_hi[r], s_lo[r]
            out[k, r] = _slow_draw(words[r], streams, r, x, ratio, fx)
            s_hi[r], s_lo[r] = streams[0, r], streams[1, r]
    for r in range(lanes):
        streams[0, r], streams[1, r] = s_hi[r], s_lo[r]


@nb.njit(cache=True)
def keyed_lane_block(prefix, first, out, x, ratio, fx):
    """Column i of ``out`` (N, R) gets the normals of ``SeedSequence`` entropy ``prefix +
    words(first + i)``: the realizations of one noise level side by side, bit-identical to
    :func:`standard_normal` on ``keyed_bit_generator(seed, key + (first + i,))``."""
    lanes = out.shape[1]
    streams = np.empty((4, lanes), dtype=np.uint64)
    for r in range(lanes):
        state = pcg64_state(entropy_with(prefix, first + r))
        for j in range(4):
            streams[j, r] = state[j]
    lane_normals(streams, out, x, ratio, fx)


def keyed_normals(seed: int, key_prefix: tuple[int, ...], first: int, out: np.ndarray) -> None:
    """Fill the columns of ``out`` (N, R; C-contiguous, the kernel's lane-minor layout) with
    realizations ``first .. first + R - 1`` of the stream family ``SeedSequence(seed,
    spawn_key=key_prefix + (realization,))``."""
    ensure_fresh()
    prefix = entropy_prefix(seed, key_prefix, more_key=True)
    keyed_lane_block(prefix, int(first), out, X_TABLE, RATIO_TABLE, F_TABLE)


def standard_normal(bit_generator: np.random.PCG64, out: np.ndarray) -> np.ndarray:
    """Fill ``out`` (float64, contiguous) with standard normals from ``bit_generator``: the
    ziggurat on numpy's own words, one draw after another (:func:`fill_standard_normal`), the
    plain reference twin of :func:`lane_normals`, which every simulation uses."""
    ensure_fresh()
    n = out.size
    raw = bit_generator.random_raw(n + n // 16 + 64)
    filled, used = fill_standard_normal(raw, 0, out, 0, X_TABLE, RATIO_TABLE, F_TABLE)
    while filled < n:  # rare: the buffer ran out; append words and redo the unfinished draw
        raw = np.concatenate([raw[used:], bit_generator.random_raw(n // 8 + 64)])
        filled, used = fill_standard_normal(raw, 0, out, filled, X_TABLE, RATIO_TABLE, F_TABLE)
    return out


def keyed_bit_generator(seed: int, key: tuple[int, ...] = ()) -> np.random.PCG64:
    """``PCG64(SeedSequence(seed, spawn_key=key))``."""
    return np.random.PCG64(np.random.SeedSequence(seed, spawn_key=key))


def noise_signal(
    variance: float, n_samples: int, seed: int, key: tuple[int, ...] = ()
) -> np.ndarray:
    """White Gaussian measurement noise ``v`` with ``variance`` (eq. 25, Assumption 3).

    The sweeps' compiled path (:func:`lane_normals`) with one lane; equal to
    ``standard_normal(keyed_bit_generator(seed, key), ...)`` scaled (tested).
    """
    ensure_fresh()
    if variance == 0.0:
        return np.zeros(n_samples)
    z = np.empty((n_samples, 1))
    stream = pcg64_state(entropy_prefix(seed, key, more_key=False)).reshape(4, 1).copy()
    lane_normals(stream, z, X_TABLE, RATIO_TABLE, F_TABLE)
    return math.sqrt(variance) * z[:, 0]
