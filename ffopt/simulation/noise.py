"""Measurement noise: keyed PCG64 streams turned into standard normals by a compiled ziggurat.

Streams are keyed, not counted (docs/theory.md §6): realization ``key`` of root ``seed`` draws
from ``PCG64(SeedSequence(seed, spawn_key=key))``, whatever else runs, in whatever order.

The raw 64-bit words (``PCG64.random_raw``) become normals with a 512-layer ziggurat in the
form of Marsaglia & Tsang (2000) and Doornik (2005) (ZIGNOR), two draws per word (the
generator ``ffopt._version.NORMALS``): the low 32 bits give the first draw, the high 32 bits
the second, each its layer (low 9 bits) and a uniform in (-1, 1) (the 23 above: the centres
of 2^23 equal cells).  About 99.2 % of draws take the fast path, ``u x[i]`` inside the
layer's rectangle; the rest test a wedge or sample the tail beyond ``R`` (Marsaglia's
exponential method) with 53-bit uniforms from the words that follow, and a rejected draw
starts again from one whole word (the layer from its low 9 bits, a 53-bit uniform from its
top bits).  On the fast path a normal thus lies on a grid of spacing ``2^-22 x[i]`` (at
most 9.8e-7): its variance is off by about 1e-14 relative, far below what a Monte Carlo
study resolves (tests/test_noise.py tests the stream against scipy.stats).  The generator
steps once per two normals and misses the fast path half as often as with 256 layers; up to
ffopt 0.1 one word made one normal with 256 layers (``ziggurat-256-1x64``).  The noise now
costs about 28 % less, and every noisy result changed with it (docs/theory.md §6).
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

#: Layers of the ziggurat, and the bits of a 32-bit draw that choose one; the other 23 bits
#: are its uniform.  512 layers, not Marsaglia & Tsang's 256: a draw misses the fast path
#: half as often (0.80 % against 1.49 %), and a miss (a call, an exp, a scalar PCG64 step,
#: branches the processor cannot predict) cost about 50 ns, 0.75 ns of every normal at 256
#: (1024 layers were only 4 % faster again, with 22-bit uniforms and 24 KB of tables).
LAYERS = 512
LAYER_BITS = 9
UNIFORM_BITS = 32 - LAYER_BITS
#: Tail start and layer area of the 512-layer ziggurat of exp(-x^2 / 2): the R for which the
#: layers of area V = R f(R) + int_R^inf f tile the curve exactly (the top layer's top at
#: f(0) = 1), solved with mpmath at 40 digits (tests/test_noise.py does it again; the same
#: solve for 256 layers gives Marsaglia & Tsang's R = 3.6541528853610088, V = 0.00492867323399).
R = 3.8520461503683912
V = 0.0024567663515413557
_TO_UNIT = 2.0**-53
_TO_HALF_UNIT = 2.0**-UNIFORM_BITS
_ODD_SHIFT = 1 - 2**UNIFORM_BITS
_B_LAYER = np.uint64(LAYER_BITS)
_B11 = np.uint64(11)
_S32 = np.uint64(32)
_M_UNIFORM = np.uint64(2**UNIFORM_BITS - 1)
_M32 = np.uint64(0xFFFFFFFF)
_LAYER = np.uint64(LAYERS - 1)


def _tables() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Layer edges ``x[0..LAYERS]`` (x[0] the base strip's virtual width ``V / f(R)``, x[1] =
    R, ``x[LAYERS] = 0``), the ratios ``x[i+1] / x[i]`` and ``f(x) = exp(-x^2 / 2)``."""
    x = np.empty(LAYERS + 1)
    f = math.exp(-0.5 * R * R)
    x[0] = V / f
    x[1] = R
    for i in range(2, LAYERS):
        x[i] = math.sqrt(-2.0 * math.log(V / x[i - 1] + f))
        f = math.exp(-0.5 * x[i] * x[i])
    x[LAYERS] = 0.0
    ratio = x[1:] / x[:-1]  # |u| below this: inside the layer's rectangle, accept at once
    fx = np.exp(-0.5 * x * x)
    return x, ratio, fx


X_TABLE, RATIO_TABLE, F_TABLE = _tables()


@nb.njit(cache=True, inline="always")
def _unit(word):
    """The top 53 bits of ``word`` as a double in [0, 1) (through int64: exact, and one
    scalar conversion where uint64 takes several)."""
    return np.int64(word >> _B11) * _TO_UNIT


@nb.njit(cache=True, inline="always")
def _positive_unit(word):
    """The top 53 bits of ``word`` plus one, as a double in (0, 1]: the tail's logarithms."""
    return (np.int64(word >> _B11) + 1) * _TO_UNIT


@nb.njit(cache=True, inline="always")
def _word_draw(word):
    """Layer and uniform of a draw from one whole word (a rejected draw's fresh start): the
    low 9 bits give the layer, the top 53 bits a uniform in [-1, 1)."""
    return np.intp(word & _LAYER), 2.0 * _unit(word) - 1.0


@nb.njit(cache=True, inline="always")
def _half_draw(half):
    """Layer and uniform of a 32-bit draw (``half`` < 2^32): the low 9 bits give the layer,
    the 23 above an odd multiple of 2^-23 in (-1, 1), ``(2 m + 1 - 2^23) 2^-23`` (exact):
    the centres of 2^23 equal cells, so the uniform is symmetric with mean exactly 0 and
    variance ``(1 - 2^-46) / 3`` (the cells' left edges would bias its mean by 2^-23)."""
    i = np.intp(half & _LAYER)
    m = np.int64((half >> _B_LAYER) & _M_UNIFORM)
    return i, (m + m + _ODD_SHIFT) * _TO_HALF_UNIT


@nb.njit(cache=True, inline="always")
def _wedge_accepts(i, xu, c, fx):
    """Marsaglia & Tsang's wedge test of ``xu`` in layer ``i`` with the uniform ``c``."""
    return fx[i + 1] + c * (fx[i] - fx[i + 1]) < math.exp(-0.5 * xu * xu)


@nb.njit(cache=True, inline="always")
def _tail(a, b):
    """Marsaglia's tail beyond R from two uniforms in (0, 1]: ``R + x`` or, if rejected, 0."""
    xt = -math.log(a) / R
    yt = -math.log(b)
    return R + xt if yt + yt > xt * xt else 0.0


@nb.njit(cache=True, error_model="numpy")
def _finish_from_buffer(i, u, raw, used, x, ratio, fx):
    """Finish a draw (layer ``i``, uniform ``u``) that missed the fast path, with words from
    ``raw[used:]``: the tail (pairs of words), a wedge test (one word), else fresh draws of
    one whole word each (53-bit uniforms).  Returns ``(value, used, ok)``; ``ok`` is False
    when ``raw`` ran out."""
    n_raw = raw.size
    while True:
        if i == 0:  # the tail beyond R, Marsaglia's method
            while used + 1 < n_raw:
                tail = _tail(_positive_unit(raw[used]), _positive_unit(raw[used + 1]))
                used += 2
                if tail > 0.0:
                    return (tail if u > 0 else -tail), used, True
            return 0.0, used, False
        xu = u * x[i]
        if used >= n_raw:
            return 0.0, used, False
        c = _unit(raw[used])
        used += 1
        if _wedge_accepts(i, xu, c, fx):
            return xu, used, True
        if used >= n_raw:  # rejected: a fresh draw from one whole word
            return 0.0, used, False
        i, u = _word_draw(raw[used])
        used += 1
        if abs(u) < ratio[i]:
            return u * x[i], used, True


@nb.njit(cache=True, error_model="numpy")
def fill_standard_normal(raw, used, out, filled, x, ratio, fx):
    """Fill ``out[filled:]`` from the words ``raw[used:]``; returns ``(filled, used)`` reached.

    The plain reference twin of :func:`lane_normals`, one draw after another: word ``w``
    gives the next two normals, from its low 32 bits and then its high 32 bits
    (:func:`_half_draw`); a draw that misses the fast path takes the words after ``w``
    (:func:`_finish_from_buffer`) before the next draw starts.  An odd ``out`` leaves its
    last word's high half unused.  Stops early (``filled < out.size``) only when ``raw``
    runs out within a word's two draws; the caller then supplies more words and calls again
    with the returned positions (those of that word), which keeps the stream-to-sample map
    independent of buffer sizes.
    """
    n = out.size
    while filled < n:
        start = used
        if used >= raw.size:
            return filled, start
        w = raw[used]
        used += 1
        pair = min(2, n - filled)
        for j in range(pair):
            i, u = _half_draw(w & _M32 if j == 0 else w >> _S32)
            if abs(u) < ratio[i]:
                out[filled + j] = u * x[i]
                continue
            value, used, ok = _finish_from_buffer(i, u, raw, used, x, ratio, fx)
            if not ok:
                return filled, start  # not enough words: redo this word's draws with more
            out[filled + j] = value
        filled += pair
    return filled, used


@nb.njit(cache=True, inline="always")
def _next_word(streams, lane):
    """The next word of lane ``lane``'s stream (``streams`` rows: state hi, lo, inc hi, lo)."""
    s_hi, s_lo = pcg64_step(streams[0, lane], streams[1, lane], streams[2, lane],
                            streams[3, lane])  # fmt: skip
    streams[0, lane] = s_hi
    streams[1, lane] = s_lo
    return pcg64_output(s_hi, s_lo)


@nb.njit(cache=True, error_model="numpy", inline="always")
def _slow_draw(half, streams, lane, x, ratio, fx):
    """Finish a 32-bit draw ``half`` that missed the fast path, taking further words from
    lane ``lane``'s stream exactly as :func:`_finish_from_buffer` takes them from its
    buffer: the tail (pairs of words), a wedge test (one word), else fresh whole-word draws.
    Inlined where it is called (4 % of the noise's time against a call)."""
    i, u = _half_draw(half)
    while True:
        if i == 0:  # the tail beyond R, Marsaglia's method
            while True:
                a = _positive_unit(_next_word(streams, lane))
                tail = _tail(a, _positive_unit(_next_word(streams, lane)))
                if tail > 0.0:
                    return tail if u > 0 else -tail
        xu = u * x[i]
        if _wedge_accepts(i, xu, _unit(_next_word(streams, lane)), fx):
            return xu
        i, u = _word_draw(_next_word(streams, lane))  # rejected: a fresh whole-word draw
        if abs(u) < ratio[i]:
            return u * x[i]


@nb.njit(cache=True, error_model="numpy")
def lane_normals(streams, out, x, ratio, fx):
    """Fill ``out`` (N, R), column r from the PCG64 stream of lane r (``streams`` (4, R):
    state hi, lo, increment hi, lo; advanced in place).

    Each column equals :func:`standard_normal` on that stream, word for word.  Per pair of
    samples, the R generators step side by side (a loop the compiler vectorises), then each
    word's two 32-bit halves take the ziggurat's fast path, the low half for the first sample
    and the high half for the second; the ~0.8 % that miss finish in :func:`_slow_draw` from
    their own stream, a lane's first sample before its second, so every lane consumes its
    words in the order of a single stream.
    """
    n, lanes = out.shape
    s_hi = np.empty(lanes, dtype=np.uint64)
    s_lo = np.empty(lanes, dtype=np.uint64)
    i_hi = np.empty(lanes, dtype=np.uint64)
    i_lo = np.empty(lanes, dtype=np.uint64)
    words = np.empty(lanes, dtype=np.uint64)
    missed_first = np.empty(lanes, dtype=np.intp)
    missed_second = np.empty(lanes, dtype=np.intp)
    for r in range(lanes):
        s_hi[r], s_lo[r], i_hi[r], i_lo[r] = (
            streams[0, r],
            streams[1, r],
            streams[2, r],
            streams[3, r],
        )
    for k in range(0, n, 2):
        for r in range(lanes):  # every lane's generator one step (vectorised over lanes)
            h, lo = pcg64_step(s_hi[r], s_lo[r], i_hi[r], i_lo[r])
            s_hi[r] = h
            s_lo[r] = lo
            words[r] = pcg64_output(h, lo)
        n_first = 0
        for r in range(lanes):  # the fast path of the low halves (~99.2 %)
            i, u = _half_draw(words[r] & _M32)
            out[k, r] = u * x[i]
            missed_first[n_first] = r
            n_first += abs(u) >= ratio[i]
        n_second = 0
        if k + 1 < n:  # (the last of an odd count takes the low halves only)
            for r in range(lanes):  # the high halves, in a pass of their own (7-13 % faster)
                i, u = _half_draw(words[r] >> _S32)
                out[k + 1, r] = u * x[i]
                missed_second[n_second] = r
                n_second += abs(u) >= ratio[i]
        for j in range(n_first):  # the misses, a lane's first sample before its second
            r = missed_first[j]
            streams[0, r], streams[1, r] = s_hi[r], s_lo[r]
            out[k, r] = _slow_draw(words[r] & _M32, streams, r, x, ratio, fx)
            s_hi[r], s_lo[r] = streams[0, r], streams[1, r]
        for j in range(n_second):  # (one loop for both was 3 % slower: its branches)
            r = missed_second[j]
            streams[0, r], streams[1, r] = s_hi[r], s_lo[r]
            out[k + 1, r] = _slow_draw(words[r] >> _S32, streams, r, x, ratio, fx)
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
    raw = bit_generator.random_raw(n // 2 + n // 32 + 64)
    filled, used = fill_standard_normal(raw, 0, out, 0, X_TABLE, RATIO_TABLE, F_TABLE)
    while filled < n:  # rare: the buffer ran out; append words and redo the unfinished word
        raw = np.concatenate([raw[used:], bit_generator.random_raw(n // 16 + 64)])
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
