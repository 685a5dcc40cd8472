"""The LFSR code, written here again from SPEC section 1 and checked against the package."""

import numpy as np
import pytest

from phasepose import sequence
from phasepose.sequence import (TAPS, code_bits, code_position, is_primitive, line_sequence,
                                locate_run, window_distances)

SPEC_TAPS = {4: (0, 3), 5: (1, 4), 6: (0, 5), 7: (2, 6), 8: (0, 1, 6, 7), 9: (3, 8),
             10: (6, 9), 11: (1, 10), 12: (0, 1, 7, 11)}


def spec_code(n):
    """SPEC: n-1 ones, then 1, then the first 2^n - 2 register bits (the last is 1)."""
    state, mask = (1 << n) - 1, (1 << n) - 1
    bits = [1] * (n - 1) + [1]
    for _ in range(2**n - 2):
        nxt = 0
        for t in SPEC_TAPS[n]:
            nxt ^= (state >> t) & 1
        state = ((state << 1) & mask) | nxt
        bits.append(nxt)
    return bits


@pytest.mark.parametrize("n", range(4, 13))
def test_code_matches_spec(n):
    expected = spec_code(n)
    assert len(expected) == 2**n + n - 2
    assert expected[-1] == 1
    assert code_bits(n).tolist() == expected
    s = line_sequence(n)
    assert s.size == 3 * (2**n + n - 2)
    assert s[0::3].tolist() == [1] * len(expected)
    assert s[2::3].tolist() == [1] * len(expected)
    assert s[1::3].tolist() == expected


def test_reference_taps_unchanged():
    for n, taps in SPEC_TAPS.items():
        assert TAPS[n] == taps


@pytest.mark.parametrize("n", range(4, 21))
def test_every_window_is_unique(n):
    bits = code_bits(n).astype(np.int64)
    assert bits.size == 2**n + n - 2
    windows = np.lib.stride_tricks.sliding_window_view(bits, n) @ (1 << np.arange(n)[::-1])
    assert np.unique(windows).size == windows.size == 2**n - 1
    assert is_primitive(n, TAPS[n])


def test_is_primitive_rejects_non_maximal_taps():
    assert not is_primitive(4, (1, 3))  # x^4 + x^2 + 1 = (x^2 + x + 1)^2
    assert not is_primitive(12, (0, 11))


@pytest.mark.parametrize("n", [4, 7, 12, 16])
def test_code_position_finds_every_window(n):
    bits = code_bits(n)
    rng = np.random.default_rng(n)
    starts = range(bits.size - n + 1) if n <= 12 else rng.integers(0, bits.size - n + 1, 500)
    for k in starts:
        assert code_position(bits[k:k + n], n) == k


def test_code_position_of_absent_window():
    assert code_position([0] * 8, 8) is None


def test_locate_run_finds_every_position_of_a_clean_run():
    n = 10
    bits = code_bits(n)
    for k in range(0, bits.size - 14, 7):
        m = locate_run(bits[k:k + 14], n)
        assert m.start == k and m.disagreements == 0 and m.margin > 0


def _min_distance(n, length):
    """Least Hamming distance between two length-windows of the code (brute force)."""
    w = np.lib.stride_tricks.sliding_window_view(code_bits(n), length)
    best = length
    for shift in range(1, w.shape[0]):
        best = min(best, int((w[:-shift] != w[shift:]).sum(axis=1).min()))
    return best


@pytest.mark.parametrize("k", [1, 2, 3])
def test_runs_correct_flipped_bits_within_the_code_distance(k):
    """k flipped bits are always corrected in a run whose windows are 2k+1 apart.

    The issue asked for n + 2k bits; for an m-sequence that is not enough
    (two windows of n + 2 bits can differ in one bit), so the run length is
    the shortest with distance 2k + 1, found by brute force here.
    """
    n = 8
    length = next(L for L in range(n, 60) if _min_distance(n, L) >= 2 * k + 1)
    bits = code_bits(n)
    rng = np.random.default_rng(k)
    for start in range(0, bits.size - length + 1, 3):
        run = bits[start:start + length].copy()
        flips = rng.choice(length, size=k, replace=False)
        run[flips] ^= 1
        m = locate_run(run, n)
        assert m.start == start
        assert m.disagreements == k


def test_n_plus_2k_bits_are_not_enough_for_hard_decisions():
    """Why the test above uses longer runs: the bound the issue quoted is false."""
    assert _min_distance(8, 8 + 2) == 1


def test_soft_weights_outvote_a_weak_wrong_bit():
    n = 12
    bits = code_bits(n)
    run = bits[1000:1020].copy()
    run[5] ^= 1
    w = np.full(run.size, 10.0)
    w[5] = 0.5
    m = locate_run(run, n, w)
    assert m.start == 1000 and m.disagreements == 1
    assert m.margin > 10


def test_missing_bits_have_zero_weight():
    n = 12
    bits = code_bits(n)
    run = bits[200:225].copy()
    w = np.ones(run.size)
    run[3:8] = 0
    w[3:8] = 0.0
    m = locate_run(run, n, w)
    assert m.start == 200 and m.disagreements == 0


@pytest.mark.parametrize("bad", [3, 21, 0, -1, 12.5, "12", True])
def test_unsupported_depths_are_rejected(bad):
    with pytest.raises(ValueError, match="depth"):
        code_bits(bad)


def test_locate_run_rejects_bad_input():
    with pytest.raises(ValueError, match="empty"):
        locate_run([], 8)
    with pytest.raises(ValueError, match="0 and 1"):
        locate_run([0, 2, 1], 8)
    with pytest.raises(ValueError, match="weights"):
        locate_run([0, 1, 1], 8, [1, -1, 1])
    with pytest.raises(ValueError, match="longer"):
        locate_run(np.ones(300, dtype=int), 8)
    with pytest.raises(ValueError, match="window"):
        sequence.code_position([1, 0], 8)


@pytest.mark.parametrize("n, length", [(4, 5), (8, 20), (12, 64), (12, 65), (10, 150)])
def test_window_distances_count_differing_used_bits(n, length):
    """Against a direct comparison of every window, across 64-bit word boundaries."""
    bits = code_bits(n)
    rng = np.random.default_rng(length)
    used = rng.random(length) < 0.8
    start = int(rng.integers(bits.size - length + 1))
    windows = np.lib.stride_tricks.sliding_window_view(bits, length)
    expected = ((windows != windows[start]) & used).sum(axis=1)
    assert np.array_equal(window_distances(n, start, used), expected)


def test_window_distances_reject_a_window_outside_the_code():
    with pytest.raises(ValueError, match="not in the"):
        window_distances(4, 15, np.ones(4, bool))
    with pytest.raises(ValueError, match="not in the"):
        window_distances(4, 0, np.ones(19, bool))


def test_window_distances_without_numpy_bitwise_count(monkeypatch):
    """The byte-table population count that numpy before 2.0 falls back on."""
    bits = code_bits(12)
    used = np.random.default_rng(3).random(70) < 0.7
    expected = window_distances(12, 100, used)
    windows = np.lib.stride_tricks.sliding_window_view(bits, 70)
    assert np.array_equal(expected, ((windows != windows[100]) & used).sum(axis=1))
    monkeypatch.delattr(np, "bitwise_count", raising=False)
    assert np.array_equal(window_distances(12, 100, used), expected)
