"""The target of every code depth 4 to 12 against the line sequences the reference
implementation writes (``../shared/data/golden-line-sequences.txt``), not against a
re-implementation of the SPEC's rules."""

import numpy as np
import pytest

from phasepose import Target
from phasepose.sequence import code_bits, line_sequence

from oracle import spec_line_sequence

DEPTHS = range(4, 13)


@pytest.fixture(scope="module")
def golden(data_dir):
    path = data_dir / "golden-line-sequences.txt"
    if not path.exists():
        pytest.skip(f"{path} is not there (../shared/data beside the checkout)")
    out = {}
    for line in path.read_text(encoding="ascii").splitlines():
        if line.strip():
            depth, seq = line.split()
            assert set(seq) <= {"0", "1"}, f"depth {depth}: not a 0/1 sequence"
            out[int(depth)] = np.frombuffer(seq.encode(), dtype=np.uint8) - ord("0")
    return out


def test_the_file_holds_every_depth(golden):
    assert sorted(golden) == list(DEPTHS)
    for n, seq in golden.items():
        assert seq.size == 3 * (2**n + n - 2), n


@pytest.mark.parametrize("n", DEPTHS)
def test_line_sequence_matches_the_reference(golden, n):
    ref = golden[n]
    got = line_sequence(n)
    wrong = np.flatnonzero(got != ref)
    assert got.shape == ref.shape and wrong.size == 0, f"depth {n}: lines {wrong[:10]} differ"
    assert np.array_equal(code_bits(n), ref[1::3])
    assert np.array_equal(Target(bits=n, period=1.0).line_sequence, ref)


@pytest.mark.parametrize("n", DEPTHS)
def test_dot_presence_matches_the_reference(golden, n):
    """Every dot for depths up to 9, whole lines and 200 000 random dots above."""
    ref = golden[n].astype(bool)
    L = ref.size
    target = Target(bits=n, period=9.0)
    assert target.n_lines == L
    rng = np.random.default_rng(n)
    if L <= 1600:
        r, c = np.meshgrid(np.arange(L), np.arange(L), indexing="ij")
    else:
        lines = np.r_[0:9, L - 9:L, rng.integers(0, L, 6)]
        full = np.arange(L)
        r = np.concatenate([np.repeat(lines, L), np.tile(full, lines.size),
                            rng.integers(0, L, 200_000)])
        c = np.concatenate([np.tile(full, lines.size), np.repeat(lines, L),
                            rng.integers(0, L, 200_000)])
    expected = ref[r] & ref[c] & ~((r % 3 == 0) & (c % 3 == 0))
    got = target.dot_present(r, c)
    assert np.array_equal(got, expected), f"depth {n}: {np.count_nonzero(got != expected)} dots"
    # No dot beyond the lattice.
    edge = np.array([-1, L, -3, L + 2])
    assert not target.dot_present(edge, np.full(4, 1)).any()
    assert not target.dot_present(np.full(4, 2), edge).any()


@pytest.mark.parametrize("n", DEPTHS)
def test_the_test_oracle_matches_the_reference(golden, n):
    """The SPEC's register as ``tests/oracle.py`` writes it: the oracle renders this target."""
    assert np.array_equal(spec_line_sequence(n), golden[n])
