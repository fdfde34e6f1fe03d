"""The compiled ziggurat noise generator against scipy.stats and a plain-Python reference.

References: scipy.stats (the normal's moments, KS, Anderson-Darling, chi-square on its
quantiles, its tail beyond R), numpy's own SeedSequence and PCG64 (the words), and
:func:`_python_normals` below, the generator written again from its definition in plain
Python integers and floats (ffopt.simulation.noise's docstring), word by word.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from ffopt.simulation.noise import (
    F_TABLE,
    RATIO_TABLE,
    X_TABLE,
    R,
    V,
    fill_standard_normal,
    keyed_bit_generator,
    noise_signal,
    standard_normal,
)


def _python_normals(words: list[int], n: int) -> list[float]:
    """``n`` normals from the 64-bit ``words`` by the definition: two 32-bit draws per word
    (low half first), each the layer ``h % 512`` and ``u = (2 (h >> 9) + 1 - 2^23) / 2^23``;
    off the fast path the tail (pairs of words), the wedge (one word), else a fresh draw of
    one whole word (layer from its low 9 bits, ``u = 2 (w >> 11) / 2^53 - 1``)."""
    x, ratio, fx = X_TABLE.tolist(), RATIO_TABLE.tolist(), F_TABLE.tolist()
    it = iter(words)
    out: list[float] = []

    def finish(i: int, u: float) -> float:
        while True:
            if abs(u) < ratio[i]:
                return u * x[i]
            if i == 0:
                while True:
                    a = ((next(it) >> 11) + 1) / 2.0**53
                    b = ((next(it) >> 11) + 1) / 2.0**53
                    xt, yt = -math.log(a) / R, -math.log(b)
                    if yt + yt > xt * xt:
                        return R + xt if u > 0 else -(R + xt)
            xu = u * x[i]
            c = (next(it) >> 11) / 2.0**53
            if fx[i + 1] + c * (fx[i] - fx[i + 1]) < math.exp(-0.5 * xu * xu):
                return xu
            w = next(it)
            i, u = w & 511, 2.0 * ((w >> 11) / 2.0**53) - 1.0

    while len(out) < n:
        w = next(it)
        for half in (w & 0xFFFFFFFF, w >> 32)[: n - len(out)]:
            out.append(finish(half & 511, (2 * (half >> 9) + 1 - 2**23) / 2.0**23))
    return out


@pytest.mark.parametrize("seed", [1, 2024, 77])
def test_normals_follow_their_definition_word_for_word(seed):
    # 60,001 normals (odd: the last word's high half unused): ~480 draws off the fast path,
    # wedges, ~8 tail draws and fresh whole-word draws among them
    n = 60_001
    words = [int(w) for w in keyed_bit_generator(seed).random_raw(n)]
    expected = _python_normals(words, n)
    got = standard_normal(keyed_bit_generator(seed), np.empty(n))
    np.testing.assert_array_equal(got, expected)
    assert np.sum(np.abs(got) > R) > 3  # the tail was drawn


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**64 - 1), n=st.integers(1, 400), lanes=st.integers(1, 9))
def test_fewer_samples_are_a_prefix_of_more(seed, n, lanes):
    # an odd count leaves its last word's high half unused and takes no word for it
    longer = np.empty((n + 1, lanes))
    shorter = np.empty((n, lanes))
    from ffopt.simulation.noise import keyed_normals

    keyed_normals(seed, (3,), 5, longer)
    keyed_normals(seed, (3,), 5, shorter)
    np.testing.assert_array_equal(shorter, longer[:n])


def test_the_two_draws_of_a_word_are_independent():
    # pairs (z[2p], z[2p+1]) come from one word's two halves: their joint distribution over
    # a 10 x 10 grid of the normal's deciles is the product's (chi-square, 99 degrees of
    # freedom), and neighbours are uncorrelated within 4 standard errors
    z = standard_normal(keyed_bit_generator(99), np.empty(2_000_000))
    n = z.size
    edges = stats.norm.ppf(np.linspace(0, 1, 11))
    cells = np.histogram2d(z[0::2], z[1::2], bins=[edges, edges])[0]
    assert stats.chisquare(cells.ravel()).pvalue > 1e-4
    for lag in (1, 2, 3):
        assert abs(np.mean(z[:-lag] * z[lag:])) < 4 / np.sqrt(n - lag)


def test_fast_path_uniforms_are_cell_centres():
    from ffopt.simulation.noise import _half_draw

    rng = np.random.default_rng(4)
    for h in [0, 511, 512, 2**32 - 1, 2**31, *rng.integers(0, 2**32, 1000).tolist()]:
        i, u = _half_draw(np.uint64(h))
        assert i == h % 512
        assert u == (2 * (h >> 9) + 1 - 2**23) / 2**23 and -1 < u < 1
        # the 23 bits' complement gives -u: symmetric about 0
        assert _half_draw(np.uint64(h ^ 0xFFFFFE00))[1] == -u


def test_ziggurat_samples_are_standard_normal():
    z = standard_normal(keyed_bit_generator(2024), np.empty(2_000_000))
    n = z.size
    # moments with their sampling standard errors (normal: var(mean) = 1/n, var(s2) = 2/n,
    # var(skew) = 6/n, var(excess kurtosis) = 24/n): all within 4 standard errors
    assert abs(z.mean()) < 4 / np.sqrt(n)
    assert abs(z.var() - 1) < 4 * np.sqrt(2 / n)
    assert abs(stats.skew(z)) < 4 * np.sqrt(6 / n)
    assert abs(stats.kurtosis(z)) < 4 * np.sqrt(24 / n)
    assert stats.kstest(z, "norm").pvalue > 1e-3
    # Anderson-Darling weighs the tails more than KS does (its p-value interpolated from
    # scipy's tables, which span 1-15 %: above 1 % means not rejected at 1 %)
    try:
        assert stats.anderson(z, "norm", method="interpolate").pvalue > 0.01
    except TypeError:  # scipy before 1.17: the statistic against its 1 % critical value
        ad = stats.anderson(z, "norm")
        assert ad.statistic < ad.critical_values[list(ad.significance_level).index(1.0)]
    # chi-square on 1,000 equiprobable bins of the normal's quantiles
    counts = np.bincount(np.searchsorted(stats.norm.ppf(np.linspace(0, 1, 1001)[1:-1]), z),
                         minlength=1000)  # fmt: skip
    assert stats.chisquare(counts).pvalue > 1e-4
    # the tail beyond R comes from a separate branch: its frequency matches 2 (1 - Phi(R))
    p_tail = 2 * stats.norm.sf(R)
    assert abs(np.mean(np.abs(z) > R) - p_tail) < 4 * np.sqrt(p_tail / n)
    # and the far tail keeps the normal shape (conditional mean beyond R)
    tail = np.abs(z[np.abs(z) > R])
    expected = stats.norm.expect(lambda x: x, loc=0, scale=1, lb=R) / stats.norm.sf(R)
    assert abs(tail.mean() - expected) < 4 * tail.std() / np.sqrt(tail.size)


def test_layer_tables_cover_equal_areas():
    # each layer i >= 1 has area x[i] (f(x[i+1]) - f(x[i])) = V (Marsaglia & Tsang), the top
    # one (up to f(0) = 1) included, and the base strip R f(R) + the tail's area too
    x, f = X_TABLE, F_TABLE
    areas = x[1:512] * (f[2:513] - f[1:512])
    np.testing.assert_allclose(areas, V, rtol=1e-9)
    base = R * math.exp(-R * R / 2) + math.sqrt(math.pi / 2) * math.erfc(R / math.sqrt(2))
    assert base == pytest.approx(V, rel=1e-15)
    assert RATIO_TABLE.shape == (512,) and np.all(RATIO_TABLE < 1)


@pytest.mark.parametrize(("layers", "expected_r"), [(256, 3.6541528853610088), (512, R)])
def test_tail_start_is_the_root_that_tiles_the_curve(layers, expected_r):
    # high-precision reference (mpmath, 40 digits): R is where the layers' recurrence
    # x[i+1] = f^-1(V / x[i] + f(x[i])) ends with the top layer at f(0) = 1; for 256 layers
    # it is Marsaglia & Tsang's published R (the check of the method)
    import mpmath as mp

    with mp.workdps(40):

        def f(t):
            return mp.exp(-t * t / 2)

        def top(r):
            v = r * f(r) + mp.sqrt(mp.pi / 2) * mp.erfc(r / mp.sqrt(2))
            t = r
            for _ in range(layers - 2):
                t = mp.sqrt(-2 * mp.log(v / t + f(t)))
            return v / t + f(t) - 1

        root = mp.findroot(top, (expected_r - 1e-6, expected_r + 1e-6), solver="anderson")
        assert float(root) == expected_r


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), chunk=st.integers(1, 300))
def test_stream_to_sample_map_does_not_depend_on_buffer_size(seed, chunk):
    n = 2000
    reference = standard_normal(keyed_bit_generator(seed), np.empty(n))
    bg = keyed_bit_generator(seed)
    raw = np.empty(0, np.uint64)
    out = np.empty(n)
    filled, used = 0, 0
    while filled < n:
        raw = np.concatenate([raw[used:], bg.random_raw(chunk)])
        filled, used = fill_standard_normal(raw, 0, out, filled, X_TABLE, RATIO_TABLE, F_TABLE)
    np.testing.assert_array_equal(out, reference)


def test_run_noise_is_the_numpy_fed_stream_scaled():
    n = 50_000  # ~500 draws off the fast path, a few in the tail
    expected = 2e-7 * standard_normal(keyed_bit_generator(9, (4, 1)), np.empty(n))
    np.testing.assert_array_equal(noise_signal(4e-14, n, 9, (4, 1)), expected)
    expected = 2e-7 * standard_normal(keyed_bit_generator(9), np.empty(n))
    np.testing.assert_array_equal(noise_signal(4e-14, n, 9), expected)


def test_noise_is_keyed_and_scaled():
    a = noise_signal(4e-14, 1000, 5, (1, 2))
    np.testing.assert_array_equal(a, noise_signal(4e-14, 1000, 5, (1, 2)))
    assert not np.array_equal(a, noise_signal(4e-14, 1000, 5, (1, 3)))
    assert np.std(a) == pytest.approx(2e-7, rel=0.1)
    np.testing.assert_array_equal(noise_signal(0.0, 10, 5), 0.0)


key_strategy = st.one_of(
    st.just(()),
    st.tuples(st.integers(0, 2**64 - 1), st.integers(0, 2**40)),
    st.tuples(st.integers(0, 2**31)),
)


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2**70), key=key_strategy)
def test_compiled_streams_are_numpys_word_for_word(seed, key):
    # independent reference: numpy's own SeedSequence and PCG64
    from ffopt.simulation.streams import entropy_prefix, pcg64_fill, pcg64_state, seed_pool

    ss = np.random.SeedSequence(seed, spawn_key=key)
    entropy = entropy_prefix(seed, key, more_key=False)
    np.testing.assert_array_equal(seed_pool(entropy).astype(np.uint32), ss.pool)
    state = pcg64_state(entropy)
    expected = np.random.PCG64(ss).state["state"]
    assert (int(state[0]) << 64 | int(state[1])) == expected["state"]
    assert (int(state[2]) << 64 | int(state[3])) == expected["inc"]
    words = np.empty(300, np.uint64)
    pcg64_fill(state, words)
    np.testing.assert_array_equal(words, np.random.PCG64(ss).random_raw(300))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**63), level_bits=st.integers(0, 2**64 - 1),
       first=st.sampled_from([0, 17, 2**32 - 1, 2**33]), n=st.integers(1, 3000))  # fmt: skip
def test_keyed_normal_blocks_equal_the_numpy_streams(seed, level_bits, first, n):
    from ffopt.simulation.noise import keyed_normals

    out = np.empty((n, 3))
    keyed_normals(seed, (level_bits,), first, out)
    for i in range(3):
        bg = keyed_bit_generator(seed, (level_bits, first + i))
        np.testing.assert_array_equal(out[:, i], standard_normal(bg, np.empty(n)))


def test_64_lanes_side_by_side_take_every_path_of_a_single_stream():
    # 64 streams of 20,000 draws: about 3,000 wedge tests and 300 tail draws, in every lane
    from ffopt.simulation.noise import R, keyed_normals

    n, lanes = 20_000, 64
    out = np.empty((n, lanes))
    keyed_normals(5, (123,), 40, out)
    assert np.sum(np.abs(out) > R) > 100  # the tail was sampled
    for i in range(lanes):
        bg = keyed_bit_generator(5, (123, 40 + i))
        np.testing.assert_array_equal(out[:, i], standard_normal(bg, np.empty(n)))
