"""Keyed PCG64 streams made in compiled code, bit-identical to numpy's.

``PCG64(SeedSequence(seed, spawn_key=key)).random_raw(n)`` costs ~37 us of set-up per
realization in numpy (SeedSequence 23 us, PCG64 14 us), as much as a third of a sweep's work.
This module reimplements the three steps in numba and is tested word for word against numpy:

1. ``SeedSequence``: the entropy words (little-endian 32-bit words of the seed, padded to the
   pool size when a spawn key follows, then the words of every spawn-key element) are hashed
   into a 4-word pool (O'Neill's seed_seq mixing as numpy implements it), and
   ``generate_state(4, uint64)`` hashes the pool again;
2. ``PCG64``: ``inc = (s[2:4] << 1) | 1``, ``state = ((0 * M + inc) + s[0:2]) * M + inc`` in
   128-bit arithmetic (``M`` the PCG 128-bit multiplier);
3. each output word steps the LCG and returns the XSL-RR permutation of the new state.

128-bit products are done on 32-bit limbs (numba has no 128-bit integers).
"""

from __future__ import annotations

import numba as nb
import numpy as np

_M32 = np.uint64(0xFFFFFFFF)
_INIT_A = np.uint64(0x43B0D7E5)
_MULT_A = np.uint64(0x931E8875)
_INIT_B = np.uint64(0x8B51F9DD)
_MULT_B = np.uint64(0x58F38DED)
_MIX_L = np.uint64(0xCA01F9DD)
_MIX_R = np.uint64(0x4973F715)
_X16 = np.uint64(16)
_S32 = np.uint64(32)
_S58 = np.uint64(58)
_S63 = np.uint64(63)
_ONE = np.uint64(1)
_MUL_HI = np.uint64(2549297995355413924)
_MUL_LO = np.uint64(4865540595714422341)
_MUL_LO0 = _MUL_LO & _M32
_MUL_LO1 = _MUL_LO >> _S32
POOL_SIZE = 4


def int_words(value: int) -> list[int]:
    """Little-endian 32-bit words of a non-negative integer (``[0]`` for zero), as numpy."""
    if value < 0:
        raise ValueError("seeds and spawn keys must be non-negative")
    if value == 0:
        return [0]
    words = []
    while value:
        words.append(value & 0xFFFFFFFF)
        value >>= 32
    return words


def entropy_prefix(seed: int, key_prefix: tuple[int, ...], more_key: bool) -> np.ndarray:
    """Entropy words of ``SeedSequence(seed, spawn_key=key_prefix + ...)`` before the last
    key elements; ``more_key`` says whether spawn-key words follow (then the seed's words are
    padded to the pool size, as numpy does whenever the spawn key is not empty)."""
    run = int_words(seed)
    if (key_prefix or more_key) and len(run) < POOL_SIZE:
        run = run + [0] * (POOL_SIZE - len(run))
    words = run + [w for v in key_prefix for w in int_words(v)]
    return np.asarray(words, dtype=np.uint32)


@nb.njit(cache=True, inline="always")
def _hashmix(value, hash_const):
    value = (value ^ hash_const) & _M32
    hash_const = (hash_const * _MULT_A) & _M32
    value = (value * hash_const) & _M32
    return value ^ (value >> _X16), hash_const


@nb.njit(cache=True, inline="always")
def _mix(x, y):
    result = (_MIX_L * x - _MIX_R * y) & _M32
    return result ^ (result >> _X16)


@nb.njit(cache=True)
def seed_pool(entropy):
    """The 4-word pool of a SeedSequence from its assembled entropy words (uint32 array)."""
    pool = np.zeros(POOL_SIZE, dtype=np.uint64)
    h = _INIT_A
    for i in range(POOL_SIZE):
        word = np.uint64(entropy[i]) if i < entropy.size else np.uint64(0)
        pool[i], h = _hashmix(word, h)
    for src in range(POOL_SIZE):
        for dst in range(POOL_SIZE):
            if src != dst:
                value, h = _hashmix(pool[src], h)
                pool[dst] = _mix(pool[dst], value)
    for src in range(POOL_SIZE, entropy.size):
        for dst in range(POOL_SIZE):
            value, h = _hashmix(np.uint64(entropy[src]), h)
            pool[dst] = _mix(pool[dst], value)
    return pool


@nb.njit(cache=True, inline="always")
def pcg64_step(s_hi, s_lo, i_hi, i_lo):
    """state = state * M + inc (mod 2^128)."""
    # the 128-bit product s_lo * MUL_LO from four 32-bit partial products, its low half
    # from the same ones as its high half (a separate 64-bit multiply took three more, which
    # is what the vectorised lanes pay most for: AVX2 multiplies 32 x 32 bits)
    x0, x1 = s_lo & _M32, s_lo >> _S32
    p00, p01, p10, p11 = x0 * _MUL_LO0, x0 * _MUL_LO1, x1 * _MUL_LO0, x1 * _MUL_LO1
    mid = (p00 >> _S32) + (p01 & _M32) + (p10 & _M32)
    lo = (p00 & _M32) | (mid << _S32)
    hi = ((p11 + (p01 >> _S32) + (p10 >> _S32) + (mid >> _S32))
          + s_hi * _MUL_LO + s_lo * _MUL_HI)  # fmt: skip
    new_lo = lo + i_lo
    carry = _ONE if new_lo < lo else np.uint64(0)
    return hi + i_hi + carry, new_lo


@nb.njit(cache=True, inline="always")
def pcg64_output(s_hi, s_lo):
    """The output word of a stepped state: XSL-RR (the halves' xor rotated by the top 6 bits)."""
    x = s_hi ^ s_lo
    rot = s_hi >> _S58
    return (x >> rot) | (x << ((np.uint64(64) - rot) & _S63))


@nb.njit(cache=True)
def pcg64_state(entropy):
    """``[state_hi, state_lo, inc_hi, inc_lo]`` of ``PCG64(SeedSequence(...))``."""
    pool = seed_pool(entropy)
    words = np.empty(8, dtype=np.uint64)
    h = _INIT_B
    for i in range(8):  # generate_state(4, uint64) = 8 uint32 words, little-endian pairs
        value = pool[i % POOL_SIZE] ^ h
        h = (h * _MULT_B) & _M32
        value = (value * h) & _M32
        words[i] = value ^ (value >> _X16)
    seed = np.empty(4, dtype=np.uint64)
    for i in range(4):
        seed[i] = words[2 * i] | (words[2 * i + 1] << _S32)
    # inc = (seed[2:4] << 1) | 1 as a 128-bit number with seed[2] the high word
    i_hi = (seed[2] << _ONE) | (seed[3] >> _S63)
    i_lo = (seed[3] << _ONE) | _ONE
    s_hi, s_lo = pcg64_step(np.uint64(0), np.uint64(0), i_hi, i_lo)
    s_lo2 = s_lo + seed[1]
    carry = _ONE if s_lo2 < s_lo else np.uint64(0)
    s_hi, s_lo = pcg64_step(s_hi + seed[0] + carry, s_lo2, i_hi, i_lo)
    out = np.empty(4, dtype=np.uint64)
    out[0], out[1], out[2], out[3] = s_hi, s_lo, i_hi, i_lo
    return out


@nb.njit(cache=True)
def pcg64_fill(state, out):
    """Fill ``out`` (uint64) with the next words of the stream; advances ``state`` in place."""
    s_hi, s_lo, i_hi, i_lo = state[0], state[1], state[2], state[3]
    for k in range(out.size):
        s_hi, s_lo = pcg64_step(s_hi, s_lo, i_hi, i_lo)
        out[k] = pcg64_output(s_hi, s_lo)
    state[0], state[1] = s_hi, s_lo


@nb.njit(cache=True)
def entropy_with(prefix, index):
    """``prefix`` followed by the 32-bit words of ``index`` (``[0]`` for zero), as numpy.

    The prefix is copied by a loop: a slice assignment from an array made numba compile its
    shape-mismatch message (string formatting), 2-3 s of a sweep's first compile."""
    n_extra = 1 if index < 2**32 else 2
    out = np.empty(prefix.size + n_extra, dtype=np.uint32)
    for i in range(prefix.size):
        out[i] = prefix[i]
    out[prefix.size] = np.uint32(index & 0xFFFFFFFF)
    if n_extra == 2:
        out[prefix.size + 1] = np.uint32(index >> 32)
    return out
