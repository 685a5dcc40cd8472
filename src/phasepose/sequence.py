"""The LFSR code of the target: code bits, line sequence and code-position lookup.

The code of depth ``n`` is a window of a maximal-length linear feedback shift
register sequence in which every run of ``n`` consecutive bits is distinct
(SPEC section 1; paper Section II-C).  Each code bit is drawn as three lattice
lines, the middle one present when the bit is 1, so a code of ``2**n + n - 2``
bits gives ``L = 3 (2**n + n - 2)`` lattice lines.

Depths 4 to 12 use the taps of the published reference implementation, bit for
bit.  Depths 13 to 20 use taps of our choice; each is checked to give a
primitive characteristic polynomial (see :func:`is_primitive`), so the register
has the maximal period ``2**n - 1``.

References
----------
A. N. André, P. Sandoz, B. Mauzé, M. Jacquot, G. J. Laurent, "Robust
phase-based decoding for absolute (X, Y, Θ) positioning by vision", IEEE Trans.
Instrum. Meas. 70 (2021), Section II-C, doi:10.1109/TIM.2020.3009353.

Examples
--------
>>> from phasepose.sequence import code_bits, code_position
>>> bits = code_bits(12)
>>> code_position(bits[1000:1012], 12)    # any 12 consecutive bits say where they are
1000
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

__all__ = [
    "TAPS",
    "MIN_DEPTH",
    "MAX_DEPTH",
    "code_bits",
    "line_sequence",
    "code_length",
    "check_depth",
    "is_primitive",
    "CodeMatch",
    "code_position",
    "locate_run",
    "window_distances",
]

#: Tap positions of the register for each depth: the next bit is the XOR of the
#: state bits at these positions, bit 0 being the newest.  4 to 12 are fixed by
#: the SPEC (the reference "Megarena" targets); 13 to 20 are ours, chosen as the
#: first primitive two-tap set, else the first primitive four-tap set, in
#: lexicographic order.
TAPS: dict[int, tuple[int, ...]] = {
    4: (0, 3),
    5: (1, 4),
    6: (0, 5),
    7: (2, 6),
    8: (0, 1, 6, 7),
    9: (3, 8),
    10: (6, 9),
    11: (1, 10),
    12: (0, 1, 7, 11),
    13: (0, 1, 4, 12),
    14: (0, 1, 11, 13),
    15: (0, 14),
    16: (0, 2, 11, 15),
    17: (2, 16),
    18: (6, 17),
    19: (0, 1, 4, 18),
    20: (2, 19),
}
MIN_DEPTH = min(TAPS)
MAX_DEPTH = max(TAPS)


def check_depth(bits) -> int:
    """Check a code depth.

    Parameters
    ----------
    bits : int
        The code depth to check.

    Returns
    -------
    int
        ``bits`` as a Python int.

    Raises
    ------
    ValueError
        If ``bits`` is not an integer from :data:`MIN_DEPTH` to :data:`MAX_DEPTH`.

    Examples
    --------
    >>> check_depth(12)
    12
    >>> check_depth(3)
    Traceback (most recent call last):
    ...
    ValueError: code depth 3 is not supported: use 4 to 20 bits
    """
    if isinstance(bits, bool) or not isinstance(bits, (int, np.integer)):
        raise ValueError(f"code depth must be an integer, got {bits!r}")
    if not MIN_DEPTH <= int(bits) <= MAX_DEPTH:
        raise ValueError(
            f"code depth {bits} is not supported: use {MIN_DEPTH} to {MAX_DEPTH} bits"
        )
    return int(bits)


def code_length(bits: int) -> int:
    """Number of code bits of depth ``bits``.

    Parameters
    ----------
    bits : int
        Code depth ``n``, 4 to 20.

    Returns
    -------
    int
        ``2**n + n - 2``: every window of ``n`` bits of the register's period,
        without wrapping around.

    Raises
    ------
    ValueError
        If ``bits`` is not a supported depth.

    Examples
    --------
    >>> code_length(12)
    4106
    """
    bits = check_depth(bits)
    return 2**bits + bits - 2


@lru_cache(maxsize=None)
def _code_bits(bits: int) -> np.ndarray:
    taps = TAPS[bits]
    mask = (1 << bits) - 1
    state = mask
    produced = np.empty(2**bits - 2, dtype=np.uint8)
    for i in range(produced.size):
        nxt = 0
        for t in taps:
            nxt ^= (state >> t) & 1
        state = ((state << 1) & mask) | nxt
        produced[i] = nxt
    out = np.concatenate([np.ones(bits, dtype=np.uint8), produced])
    out.setflags(write=False)
    return out


def code_bits(bits: int) -> np.ndarray:
    """The code bits of depth ``bits``.

    Parameters
    ----------
    bits : int
        Code depth ``n``, 4 to 20.

    Returns
    -------
    ndarray of uint8, shape (2**n + n - 2,)
        Read-only array of 0 and 1: the ``n`` ones of the register's all-ones
        start state, then the first ``2**n - 2`` bits the register produces
        from it (the last of those is always 1).

    Raises
    ------
    ValueError
        If ``bits`` is not a supported depth.

    References
    ----------
    A. N. André et al., IEEE Trans. Instrum. Meas. 70 (2021), Section II-C,
    doi:10.1109/TIM.2020.3009353.

    Examples
    --------
    >>> code_bits(4)
    array([1, 1, 1, 1, 0, 1, 0, 1, 1, 0, 0, 1, 0, 0, 0, 1, 1, 1], dtype=uint8)
    """
    return _code_bits(check_depth(bits))


@lru_cache(maxsize=None)
def _line_sequence(bits: int) -> np.ndarray:
    code = _code_bits(bits)
    seq = np.ones(3 * code.size, dtype=np.uint8)
    seq[1::3] = code
    seq.setflags(write=False)
    return seq


def line_sequence(bits: int) -> np.ndarray:
    """The line sequence ``s`` of the target.

    Parameters
    ----------
    bits : int
        Code depth ``n``, 4 to 20.

    Returns
    -------
    ndarray of uint8, shape (3 (2**n + n - 2),)
        Read-only: ``s[3k] = s[3k + 2] = 1`` and ``s[3k + 1]`` is code bit
        ``k``; a lattice line holds dots iff ``s`` is 1 there (SPEC section 1).

    Raises
    ------
    ValueError
        If ``bits`` is not a supported depth.

    Examples
    --------
    >>> line_sequence(4)[9:18]            # code bits 3, 4 and 5: 1, 0, 1
    array([1, 1, 1, 1, 0, 1, 1, 1, 1], dtype=uint8)
    """
    return _line_sequence(check_depth(bits))


def is_primitive(bits: int, taps: tuple[int, ...]) -> bool:
    """Whether the register of ``taps`` has the maximal period ``2**bits - 1``.

    Parameters
    ----------
    bits : int
        Register length ``n``.
    taps : tuple of int
        Tap positions, as in :data:`TAPS` (bit 0 the newest).

    Returns
    -------
    bool
        True when the characteristic polynomial is primitive.

    Notes
    -----
    The output obeys ``b[t] = XOR_tap b[t - 1 - tap]``, whose characteristic
    polynomial is ``x**bits + sum_tap x**(bits - 1 - tap)`` over GF(2); the
    period is maximal iff ``x`` has order ``2**bits - 1`` modulo it.

    Examples
    --------
    >>> is_primitive(4, TAPS[4])
    True
    >>> is_primitive(4, (0, 1, 2, 3))     # x^4 + x^3 + x^2 + x + 1 has order 5
    False
    """
    poly = 1 << bits
    for t in taps:
        poly |= 1 << (bits - 1 - t)

    def mulmod(a: int, b: int) -> int:
        r = 0
        while b:
            if b & 1:
                r ^= a
            b >>= 1
            a <<= 1
            if (a >> bits) & 1:
                a ^= poly
        return r

    def x_power(e: int) -> int:
        r, a = 1, 2
        while e:
            if e & 1:
                r = mulmod(r, a)
            a = mulmod(a, a)
            e >>= 1
        return r

    order = (1 << bits) - 1
    if x_power(order) != 1:
        return False
    m, d, primes = order, 2, set()
    while d * d <= m:
        while m % d == 0:
            primes.add(d)
            m //= d
        d += 1
    if m > 1:
        primes.add(m)
    return all(x_power(order // q) != 1 for q in primes)


@lru_cache(maxsize=None)
def _window_table(bits: int) -> np.ndarray:
    """Start index of every ``bits``-bit window, indexed by its value (MSB first); -1 if absent."""
    code = _code_bits(bits).astype(np.int64)
    weights = 1 << np.arange(bits - 1, -1, -1, dtype=np.int64)
    values = np.lib.stride_tricks.sliding_window_view(code, bits) @ weights
    table = np.full(1 << bits, -1, dtype=np.int64)
    table[values] = np.arange(values.size)
    table.setflags(write=False)
    return table


def code_position(window, bits: int) -> int | None:
    """Where a window of ``bits`` consecutive code bits is in the code.

    Parameters
    ----------
    window : array_like of int
        ``bits`` values, 0 or 1, in code order.
    bits : int
        Code depth.

    Returns
    -------
    int or None
        Code index of the window's first bit, or None if no place of the code
        holds that window.

    Raises
    ------
    ValueError
        If ``bits`` is not a supported depth, or ``window`` is not ``bits``
        values of 0 and 1.

    Notes
    -----
    O(1): a table of ``2**bits`` entries is built once per depth.  This is
    the exact look-up; :func:`locate_run` places a longer, possibly wrong,
    run by maximum likelihood.

    Examples
    --------
    >>> code_position([1, 0, 0, 1], 4)
    8
    >>> code_position([0, 0, 0, 0], 4) is None     # never in a maximal-length code
    True
    """
    bits = check_depth(bits)
    window = np.asarray(window, dtype=np.int64).ravel()
    if window.size != bits or np.any((window != 0) & (window != 1)):
        raise ValueError(f"a code window must be {bits} bits of 0 and 1")
    value = int(window @ (1 << np.arange(bits - 1, -1, -1, dtype=np.int64)))
    start = int(_window_table(bits)[value])
    return None if start < 0 else start


@lru_cache(maxsize=None)
def _code_words(bits: int) -> np.ndarray:
    """Word ``k`` packs code bits ``k`` to ``k + 63``, bit ``i`` being code bit
    ``k + i`` (zeros past the end of the code): 64 places compared per operation."""
    code = np.concatenate([_code_bits(bits), np.zeros(63, dtype=np.uint8)])
    windows = np.lib.stride_tricks.sliding_window_view(code, 64)
    words = np.packbits(windows, axis=1, bitorder="little").view("<u8").ravel()
    words.setflags(write=False)
    return words


def window_distances(bits: int, start: int, used) -> np.ndarray:
    """Hamming distance between the code at ``start`` and at every place, on ``used`` positions.

    Parameters
    ----------
    bits : int
        Code depth.
    start : int
        Code index of the first bit of the reference window.
    used : array_like of bool
        The positions of the window that count; its length is the window's.

    Returns
    -------
    ndarray of int
        ``d[k]``: the number of used positions ``i`` where code bits
        ``start + i`` and ``k + i`` differ, for every place ``k`` a window of
        that length fits in (``d[start] = 0``).

    Raises
    ------
    ValueError
        If the window does not fit in the code at ``start``.

    Notes
    -----
    The code is packed 64 bits to a word (one word per place, built once
    per depth), so each 64 positions of the window cost one XOR, AND and
    population count over all places.

    Examples
    --------
    >>> d = window_distances(12, 100, [True] * 13)
    >>> int(d[100]), int(d.min(initial=99, where=np.arange(d.size) != 100))
    (0, 1)
    """
    bits = check_depth(bits)
    used = np.asarray(used, dtype=bool).ravel()
    words = _code_words(bits)
    places = words.size - used.size + 1
    if used.size == 0 or places < 1 or not 0 <= start < places:
        raise ValueError(f"a window of {used.size} bits at {start} is not in the "
                         f"{words.size}-bit code")
    dist = np.zeros(places, dtype=np.int64)
    for j in range(0, used.size, 64):
        mask = np.zeros(64, dtype=bool)
        mask[:used.size - j] = used[j:j + 64]
        mask = np.packbits(mask, bitorder="little").view("<u8")[0]
        dist += _popcount((words[j:j + places] ^ words[start + j]) & mask)
    return dist


_BYTE_BITS = np.array([bin(i).count("1") for i in range(256)], dtype=np.int64)


def _popcount(words: np.ndarray) -> np.ndarray:
    """Number of set bits of each 64-bit word (``np.bitwise_count`` from numpy 2)."""
    if hasattr(np, "bitwise_count"):
        return np.bitwise_count(words)
    return _BYTE_BITS[words.view(np.uint8)].reshape(-1, 8).sum(axis=1)


@dataclass(frozen=True)
class CodeMatch:
    """Best place of a run of (soft) bits in the code.

    Attributes
    ----------
    start : int
        Code index of the first bit of the run at the best place.
    disagreements : int
        Number of the run's hard decisions (non-zero weights only) that differ
        from the code at ``start``.
    score : float
        Weighted agreement at ``start``: ``sum w_i (2 c_i - 1)(2 b_i - 1)``.
    margin : float
        ``score`` minus the score of the second-best place (inf if there is none).

    Examples
    --------
    >>> m = locate_run(code_bits(8)[40:52], 8)
    >>> m.start, m.disagreements, m.score
    (40, 0, 12.0)
    """

    start: int
    disagreements: int
    score: float
    margin: float


@lru_cache(maxsize=256)
def _signed_windows(bits: int, size: int) -> np.ndarray:
    """Every ``size``-bit window of the code as +1 / -1, one row per place (a view)."""
    code_pm = 2.0 * _code_bits(bits) - 1.0
    code_pm.setflags(write=False)
    return np.lib.stride_tricks.sliding_window_view(code_pm, size)


def locate_run(run, bits: int, weights=None) -> CodeMatch:
    """Locate a run of decoded bits in the code by maximum likelihood.

    Parameters
    ----------
    run : array_like of int
        Hard decisions (0 or 1), in code order (increasing code index).
    bits : int
        Code depth.
    weights : array_like of float, optional
        Non-negative confidence of each decision (a log-likelihood ratio
        magnitude); 0 marks a missing bit.  Default: all 1 (Hamming distance).

    Returns
    -------
    CodeMatch
        The best place, its disagreements, and the margin over the second best.

    Raises
    ------
    ValueError
        If the run is empty, holds values other than 0 and 1, is longer than
        the code, or its weights are not one finite non-negative value per bit.

    Notes
    -----
    With independent decisions of log-likelihood ratio ``w_i``, the
    log-likelihood of the run at place ``k`` is, up to a constant,
    ``1/2 sum_i w_i s_i(k)`` with ``s_i(k) = +1`` where the code agrees and
    ``-1`` where it does not; every place the run fits in is scored by one
    correlation.  The margin of the best place over the second best is then
    twice their log-likelihood ratio.  The paper places hard decisions in the
    code (Section III-B); these soft decisions are this library's departure
    from it (``docs/DECODER.md``).

    References
    ----------
    A. N. André et al., IEEE Trans. Instrum. Meas. 70 (2021), Section III-B,
    doi:10.1109/TIM.2020.3009353.

    Examples
    --------
    A run of 12 bits read at code index 40, one of them wrong but given a low
    confidence, is still placed there:

    >>> run = code_bits(8)[40:52].copy()
    >>> run[3] ^= 1
    >>> weights = np.ones(12)
    >>> weights[3] = 0.1
    >>> m = locate_run(run, 8, weights)
    >>> m.start, m.disagreements, round(m.margin, 3)
    (40, 1, 1.8)
    """
    bits = check_depth(bits)
    run = np.asarray(run).ravel()
    if run.size == 0:
        raise ValueError("cannot locate an empty run of bits")
    if np.any((run != 0) & (run != 1)):
        raise ValueError("a run of bits must hold only 0 and 1")
    if weights is None:
        weights = np.ones(run.size)
    weights = np.asarray(weights, dtype=float).ravel()
    if weights.shape != run.shape or np.any(~np.isfinite(weights)) or np.any(weights < 0):
        raise ValueError("weights must be finite, non-negative and one per bit")
    code = _code_bits(bits)
    if run.size > code.size:
        raise ValueError(f"a run of {run.size} bits is longer than the {code.size}-bit code")
    signed = weights * (2.0 * run - 1.0)
    scores = _signed_windows(bits, run.size) @ signed
    best = int(np.argmax(scores))
    used = weights > 0
    hard = run.astype(np.uint8)

    def disagreements(start: int) -> int:
        return int(np.count_nonzero((code[start : start + run.size] != hard) & used))

    if scores.size > 1:
        rest = scores.copy()
        rest[best] = -np.inf
        second = int(np.argmax(rest))
        margin = float(scores[best] - scores[second])
        return CodeMatch(best, disagreements(best), float(scores[best]), margin)
    return CodeMatch(best, disagreements(best), float(scores[best]), float("inf"))
