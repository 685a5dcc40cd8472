"""An oracle of the target's image, written from SPEC sections 1 and 2 alone.

Nothing here imports phasepose: the line sequence is built from the SPEC's
register taps, the pixel-to-target map is the SPEC's pose formula inverted by
hand, and a pixel's coverage is the fraction of an ``N x N`` grid of points
inside it (each point at the centre of its sub-square) that fall on a present
dot.  So it shares no code, and no derivation, with the exact coverage of
``phasepose.model`` (polygons integrated by Green's theorem); what it shares
with it is only the SPEC.

Its own error is that of the midpoint rule on a step function: a dot edge
that crosses a pixel moves the count by at most one point per row (or
column) of the grid, so at most about ``1 / N`` of the pixel per edge; across
an image those errors are nearly independent from pixel to pixel and average
out in any measure that sums many pixels.
"""

from __future__ import annotations

import math

import numpy as np

#: Register taps of SPEC section 1, copied from its table.
SPEC_TAPS = {4: (0, 3), 5: (1, 4), 6: (0, 5), 7: (2, 6), 8: (0, 1, 6, 7), 9: (3, 8),
             10: (6, 9), 11: (1, 10), 12: (0, 1, 7, 11)}

# Samples (pixel points) evaluated at once: bounds the temporaries to a few MB each.
_CHUNK = 1 << 20


def spec_code_bits(n: int) -> list[int]:
    """The code bits of depth ``n``, as SPEC section 1 defines them.

    ``n - 1`` ones, a one, the register's bits from the all-ones state, and a
    final one: ``2**n + n - 2`` bits in all.  (The SPEC's sentence, read
    literally, lists ``n - 1 + 1 + (2**n - 2) + 1`` bits, one more than the
    count it states; the register's ``(2**n - 2)``-th bit is always 1, so
    "the first ``2**n - 3`` bits, then a final 1" and "the first ``2**n - 2``
    bits" are the same sequence.  ``golden-line-sequences.txt`` settles it.)
    """
    taps = SPEC_TAPS[n]
    mask = (1 << n) - 1
    state = mask
    produced = []
    for _ in range(2**n - 3):
        nxt = 0
        for t in taps:
            nxt ^= (state >> t) & 1
        state = ((state << 1) & mask) | nxt
        produced.append(nxt)
    bits = [1] * (n - 1) + [1] + produced + [1]
    assert len(bits) == 2**n + n - 2
    return bits


def spec_line_sequence(n: int) -> np.ndarray:
    """``s`` of SPEC section 1: ``s[3k] = s[3k + 2] = 1``, ``s[3k + 1] = bit k``."""
    seq = []
    for bit in spec_code_bits(n):
        seq += [1, bit, 1]
    return np.array(seq, dtype=np.int8)


def spec_dot_present(seq: np.ndarray, r, c) -> np.ndarray:
    """SPEC section 1's rule: ``s[r] == 1 and s[c] == 1 and not (r % 3 == 0 and c % 3 == 0)``,
    and no dot outside the ``L x L`` lattice."""
    r = np.asarray(r, dtype=np.int64)
    c = np.asarray(c, dtype=np.int64)
    n_lines = seq.size
    inside = (r >= 0) & (r < n_lines) & (c >= 0) & (c < n_lines)
    rs = seq[np.clip(r, 0, n_lines - 1)] == 1
    cs = seq[np.clip(c, 0, n_lines - 1)] == 1
    return inside & rs & cs & ~((r % 3 == 0) & (c % 3 == 0))


def spec_to_image(X, Y, *, x, y, theta, s, mirrored, shape):
    """SPEC section 2 written out: ``(u, v) = centre + R(theta) M ((X, Y) - (x, y)) / s``."""
    h, w = shape
    m = -1.0 if mirrored else 1.0
    dx = (np.asarray(X, float) - x) / s
    dy = m * (np.asarray(Y, float) - y) / s          # M = diag(1, m)
    ct, st = math.cos(theta), math.sin(theta)
    return (w - 1) / 2 + ct * dx - st * dy, (h - 1) / 2 + st * dx + ct * dy


def spec_to_target(u, v, *, x, y, theta, s, mirrored, shape):
    """The inverse of :func:`spec_to_image`: ``(X, Y) = (x, y) + s M R(-theta) ((u, v) - centre)``
    (``R`` is orthogonal and ``M`` its own inverse)."""
    h, w = shape
    m = -1.0 if mirrored else 1.0
    du = np.asarray(u, float) - (w - 1) / 2
    dv = np.asarray(v, float) - (h - 1) / 2
    ct, st = math.cos(theta), math.sin(theta)
    return x + s * (ct * du + st * dv), y + m * s * (-st * du + ct * dv)


def oracle_image(bits: int, period: float, dot_size: float | None, *, x, y, theta, s,
                 mirrored=False, shape, samples: int = 16) -> np.ndarray:
    """Fraction of each pixel on a present dot, from ``samples x samples`` points per pixel.

    Pixel ``(u, v)`` (column ``u``, row ``v``) is the square
    ``[u - 1/2, u + 1/2] x [v - 1/2, v + 1/2]``; its points are the centres of
    its ``samples**2`` sub-squares.  Each point is mapped to the target frame
    by :func:`spec_to_target` and is on a dot when it lies within ``d / 2``
    of the nearest lattice site ``(round(Y / p), round(X / p))`` on both
    axes (``d <= p``: only the nearest site can hold it) and that dot is
    present (:func:`spec_dot_present`).

    The same grid in every pixel errs, on a dot, by a function of where its
    edges fall modulo the grid step; that beats slowly along the lattice, so
    the error image has some power at the lattice's own frequencies and the
    measured position inherits up to about 1e-4 pixel of it, whatever
    ``samples`` (measured: 4e-5 at 16 x 16, 8e-5 at 32 x 32, on the poses of
    ``test_oracle_accuracy.py``).  A grid shifted at random in each pixel
    was tried and is worse: the midpoint rule's cancellation is lost
    (RMS 7e-3 per pixel at 16 x 16), and so are positions, by up to 5e-4 pixel.
    """
    h, w = shape
    d = period / 2 if dot_size is None else dot_size
    assert d <= period
    seq = spec_line_sequence(bits)
    offsets = (np.arange(samples) + 0.5) / samples - 0.5
    sub_u = np.tile(offsets, samples)                 # (N*N,)
    sub_v = np.repeat(offsets, samples)
    # The map is affine: a point's target coordinates are its pixel centre's
    # plus those of its offset, mapped by the linear part alone.
    zero = dict(x=0.0, y=0.0, theta=theta, s=s, mirrored=mirrored, shape=(1, 1))
    off_x, off_y = spec_to_target(sub_u, sub_v, **zero)
    image = np.empty((h, w))
    rows_per_chunk = max(1, _CHUNK // (w * samples * samples))
    uu = np.arange(w, dtype=float)
    half = d / (2 * period)
    for v0 in range(0, h, rows_per_chunk):
        vv = np.arange(v0, min(h, v0 + rows_per_chunk), dtype=float)
        cx, cy = spec_to_target(uu[None, :], vv[:, None], x=x, y=y, theta=theta, s=s,
                                mirrored=mirrored, shape=shape)
        # Target coordinates in periods, (rows, W, N*N): the nearest site is
        # their rounding, and a point is on its dot within d / 2 of it on both axes.
        X = (cx / period)[..., None] + off_x / period
        Y = (cy / period)[..., None] + off_y / period
        c = np.rint(X)
        r = np.rint(Y)
        X -= c
        Y -= r
        on = np.abs(X) < half
        on &= np.abs(Y) < half
        hit = np.zeros(on.shape, dtype=bool)
        hit[on] = spec_dot_present(seq, r[on], c[on])
        image[v0:v0 + vv.size] = hit.mean(axis=-1)
    return image
