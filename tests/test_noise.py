"""The compiled ziggurat noise generator against scipy.stats (independent reference)."""

from __future__ import annotations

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
    fill_standard_normal,
    keyed_bit_generator,
    noise_signal,
    standard_normal,
)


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
    # the tail beyond R comes from a separate branch: its frequency matches 2 (1 - Phi(R))
    p_tail = 2 * stats.norm.sf(R)
    assert abs(np.mean(np.abs(z) > R) - p_tail) < 4 * np.sqrt(p_tail / n)
    # and the far tail keeps the normal shape (conditional mean beyond R)
    tail = np.abs(z[np.abs(z) > R])
    expected = stats.norm.expect(lambda x: x, loc=0, scale=1, lb=R) / stats.norm.sf(R)
    assert abs(tail.mean() - expected) < 4 * tail.std() / np.sqrt(tail.size)


def test_layer_tables_cover_equal_areas():
    # each layer i >= 1 has area x[i] (f(x[i+1]) - f(x[i])) = V (Marsaglia & Tsang)
    x, f = X_TABLE, F_TABLE
    areas = x[1:256] * (f[2:257] - f[1:256])
    np.testing.assert_allclose(areas[:-1], areas[0], rtol=1e-9)
    assert RATIO_TABLE.shape == (256,) and np.all(RATIO_TABLE < 1)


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
