"""The camera simulator: exact images of a target at a pose, and their degradations.

:func:`coverage` integrates the target's dots exactly over every pixel (SPEC
sections 1 and 2); :func:`render` turns that coverage into a camera image with
the degradations studied in Section IV of the paper (low light dynamics,
defocus, noise, non-uniform illumination, dust and occlusion), described by a
:class:`Degradations`.

The image model, in the order light meets it:

1. coverage ``c`` in [0, 1]: the fraction of each pixel covered by dots;
2. radiance ``black + (white - black) c`` in grey levels, times ``1 - dust``
   (opaque dark specks lying on the target);
3. blur by the point-spread function (Gaussian and/or uniform disc);
4. times the illumination field ``1 - illumination B``;
5. occluded pixels set to 0 (black discs in front of the target);
6. shot noise (Poisson in electrons), read noise (Gaussian in grey levels);
7. rounding and clipping to ``[0, 2**bit_depth - 1]``.

References
----------
A. N. André, P. Sandoz, B. Mauzé, M. Jacquot, G. J. Laurent, "Robust
phase-based decoding for absolute (X, Y, Θ) positioning by vision", IEEE Trans.
Instrum. Meas. 70 (2021), Section IV, doi:10.1109/TIM.2020.3009353.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import fft as sfft

from .frames import Pose
from .target import Target

__all__ = [
    "BIT_DEPTHS",
    "DEFAULT_FULL_WELL",
    "Degradations",
    "RenderMasks",
    "coverage",
    "occlusion_mask",
    "render",
]

#: Bit depths a rendered image may have.
BIT_DEPTHS = (8, 10, 12, 16)
#: Full-well capacity (electrons at full scale) used when ``shot_noise=True``;
#: that of the camera of the paper's experiments (Sony IMX264 sensor, ~10 ke-).
DEFAULT_FULL_WELL = 10_000.0

# Largest side (pixels) of the patch of one dot evaluated at once; bigger dots
# (tiny pixel sizes) are cut into tiles of this side so that memory stays bounded.
_TILE = 64
# Corner evaluations per chunk: every temporary holds at most this many float64
# (1 MB: faster than bigger chunks, which fall out of the cache).
_CHUNK = 1 << 17
# Size of the illumination bump, as a fraction of the image's larger side.
_BUMP_SIGMA = (0.5, 1.0)
# Sub-samples per pixel side of the disc point-spread function.
_DISC_SUBSAMPLES = 16


# -- argument checks -----------------------------------------------------------
def _check_shape(shape) -> tuple[int, int]:
    message = f"image size must be two positive integers (height, width), got {shape!r}"
    try:
        h, w = shape
    except (TypeError, ValueError):
        raise ValueError(message) from None
    for n in (h, w):
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n <= 0:
            raise ValueError(message)
    return int(h), int(w)


def _check_target_pose(target, pose) -> None:
    if not isinstance(target, Target):
        raise ValueError(f"target must be a phasepose.Target, got {type(target).__name__}")
    if not isinstance(pose, Pose):
        raise ValueError(f"pose must be a phasepose.Pose, got {type(pose).__name__}")


def _non_negative(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v) or v < 0:
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    return v


def _fraction(name: str, value) -> float:
    v = _non_negative(name, value)
    if v > 1:
        raise ValueError(f"{name} must be between 0 and 1, got {value!r}")
    return v


def _radius_range(name: str, value) -> tuple[float, float]:
    message = f"{name} must be two numbers 0 < min <= max, got {value!r}"
    try:
        lo, hi = (float(r) for r in value)
    except (TypeError, ValueError):
        raise ValueError(message) from None
    if not (math.isfinite(hi) and 0 < lo <= hi):
        raise ValueError(message)
    return lo, hi


def _seed_sequence(seed) -> np.random.SeedSequence:
    if isinstance(seed, np.random.SeedSequence):
        return seed
    if seed is None:
        return np.random.SeedSequence()
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError("seed must be a non-negative integer, a SeedSequence or None, "
                         f"got {seed!r}")
    return np.random.SeedSequence(int(seed))


# -- exact coverage --------------------------------------------------------------
def coverage(target: Target, pose: Pose, shape) -> np.ndarray:
    """Fraction of every pixel covered by the target's dots, integrated exactly.

    Parameters
    ----------
    target : Target
        The encoded target; only its present dots are drawn.
    pose : Pose
        Pose of the target in the image (SPEC section 2).
    shape : tuple of 2 int
        Image size ``(H, W)``.

    Returns
    -------
    ndarray of float64, shape (H, W)
        ``area(dots ∩ [u - 1/2, u + 1/2] x [v - 1/2, v + 1/2])`` for pixel
        ``(u, v)`` (column ``u``, row ``v``): 1 inside a dot, 0 on the
        background, the exact covered fraction on a dot's edge.

    Notes
    -----
    A dot is the square of side ``target.dot_size`` centred at ``(c p, r p)``
    in the target frame, so a rotated (and, for a mirrored pose, reflected)
    square ``P`` in the image.  Dots do not overlap, so a pixel's coverage is
    the sum over dots of ``area(P ∩ pixel)``.  With the first pixel corner of
    a dot's patch put at the origin, ``A(u, v) = area(P ∩ (-inf, u] x [0, v])``
    is, by Green's theorem applied to ``F(x, y) = min(x, u) 1[0 <= y <= v]``
    (whose x derivative is the indicator of that quadrant strip),

        A(u, v) = sum over the edges of P, oriented counter-clockwise, of
                  the integral along the edge of min(x, u) dy, y in [0, v],

    up to a function of ``v`` alone (from the part of ``P`` left of 0, if
    any) that cancels below.  On an edge, where ``x`` is linear in ``y``, the
    integral of ``min(x, u)`` over a y interval of length ``dy`` on which
    ``x`` runs over ``[x_min, x_max]`` is ``dy (m - w**2 / (2 (x_max - x_min)))``
    with ``m = min(u, x_max)`` and ``w = max(m - x_min, 0) <= x_max - x_min``:
    only clamps, 0 for horizontal edges, and no division by a vanishing width
    (``w = 0`` for vertical ones).  The coverage of the patch's pixels is the
    2-D finite difference of ``A`` at the pixel corners; the patches of all
    dots are evaluated in vectorised chunks and summed into the image with
    :func:`numpy.bincount`.  ``A`` is at most the dot's area, so the coverage
    is exact to a few ulps of it (about 1e-15 for dots of 5 to 40 pixels).
    Dots much larger than a pixel are cut into tiles; there the error grows
    like the ulp of the dot's corner coordinates (about 1e-11 for a dot of
    10 000 pixels).
    """
    _check_target_pose(target, pose)
    h, w = _check_shape(shape)
    image = np.zeros((h, w))
    for items in _dot_items(target, pose, (h, w)):
        _add_patches(image, *items)
    # Sums of non-overlapping dots can exceed 1 or fall below 0 by an ulp.
    np.clip(image, 0.0, 1.0, out=image)
    return image


def _dot_polygon(target: Target, pose: Pose) -> np.ndarray:
    """Image offsets (2, 4) of a dot's corners from its centre, counter-clockwise in (u, v)."""
    half = target.dot_size / 2
    square = np.array([[-half, half, half, -half], [-half, -half, half, half]])
    matrix = pose.matrix
    offsets = matrix @ square
    if np.linalg.det(matrix) < 0:  # a mirrored pose reverses the orientation
        offsets = offsets[:, ::-1]
    return offsets


def _dot_items(target: Target, pose: Pose, shape):
    """Yield ``(u, v, i0, j0, tile)`` for the dots in view, in chunks.

    ``(u, v)`` (each of shape (N, 4)) are the corners of each dot's polygon in
    the local frame of a tile of ``tile x tile`` pixels whose first pixel is
    ``(row i0, column j0)``: a tile corner ``(a, b)`` is the local point
    ``(b, a)``.  A dot bigger than a tile is cut into several items.
    """
    h, w = shape
    corners_u = np.array([-0.5, w - 0.5, w - 0.5, -0.5])
    corners_v = np.array([-0.5, -0.5, h - 0.5, h - 0.5])
    X, Y = pose.to_target(corners_u, corners_v, shape)
    c0, c1 = target.line_range(float(X.min()), float(X.max()))
    r0, r1 = target.line_range(float(Y.min()), float(Y.max()))
    if c0 > c1 or r0 > r1:
        return
    offsets = _dot_polygon(target, pose)
    half_u, half_v = np.abs(offsets).max(axis=1)
    # Pixels a dot can touch: from the one holding its leftmost point, at most
    # floor(2 half) + 2 of them.
    patch_u = int(math.floor(2 * half_u)) + 2
    patch_v = int(math.floor(2 * half_v)) + 2
    tile = min(max(patch_u, patch_v), _TILE)
    tiles_u = -(-patch_u // tile)
    tiles_v = -(-patch_v // tile)
    tile_i, tile_j = np.divmod(np.arange(tiles_u * tiles_v), tiles_u)
    tile_i *= tile
    tile_j *= tile
    per_chunk = max(1, _CHUNK // (tile + 1) ** 2)
    # Square blocks of lattice sites: a chunk covers a compact part of the image.
    side = max(1, math.isqrt(per_chunk // tile_i.size))
    p = target.period
    for rb in range(r0, r1 + 1, side):
        for cb in range(c0, c1 + 1, side):
            rr, cc = np.meshgrid(np.arange(rb, min(rb + side, r1 + 1)),
                                 np.arange(cb, min(cb + side, c1 + 1)), indexing="ij")
            present = target.dot_present(rr, cc)
            uc, vc = pose.to_image(cc[present] * p, rr[present] * p, shape)
            j0 = np.floor(uc - half_u + 0.5).astype(np.int64)
            i0 = np.floor(vc - half_v + 0.5).astype(np.int64)
            seen = (j0 < w) & (j0 + patch_u > 0) & (i0 < h) & (i0 + patch_v > 0)
            uc, vc, i0, j0 = uc[seen], vc[seen], i0[seen], j0[seen]
            if tile_i.size > 1:
                i0 = (i0[:, None] + tile_i).ravel()
                j0 = (j0[:, None] + tile_j).ravel()
                uc = np.repeat(uc, tile_i.size)
                vc = np.repeat(vc, tile_i.size)
                seen = (j0 < w) & (j0 + tile > 0) & (i0 < h) & (i0 + tile > 0)
                uc, vc, i0, j0 = uc[seen], vc[seen], i0[seen], j0[seen]
            for s in range(0, uc.size, per_chunk):
                sl = slice(s, s + per_chunk)
                # Local frame: the tile's first pixel corner (j0 - 1/2, i0 - 1/2) at 0.
                lu = (uc[sl] - (j0[sl] - 0.5))[:, None] + offsets[0]
                lv = (vc[sl] - (i0[sl] - 0.5))[:, None] + offsets[1]
                yield lu, lv, i0[sl], j0[sl], tile


def _cumulative_area(x: np.ndarray, y: np.ndarray, n: int) -> np.ndarray:
    """``A[a, b, k] = area(P_k ∩ (-inf, b] x [0, a]) + g_k(a)`` at the corners ``a, b = 0..n``.

    ``x``, ``y`` (N, E) are the polygons' vertices, counter-clockwise.  The
    function ``g_k`` of the row alone vanishes when ``P_k`` lies in
    ``x >= 0`` and cancels in the 2-D finite difference anyway.
    See the Notes of :func:`coverage`.  The polygons are the last axis of
    every array: numpy's inner loops then run over the N polygons of a chunk,
    not over the few corners of a patch (the coverage takes a quarter less
    time, ``docs/SIMULATOR.md``).
    """
    x, y = np.ascontiguousarray(x.T), np.ascontiguousarray(y.T)  # (E, N)
    x1 = np.roll(x, -1, axis=0)
    y1 = np.roll(y, -1, axis=0)
    up = y1 >= y
    sign = np.sign(y1 - y)
    ya, yb = np.minimum(y, y1), np.maximum(y, y1)
    xa, xb = np.where(up, x, x1), np.where(up, x1, x)
    height = yb - ya
    slope = np.where(height > 0, (xb - xa) / np.where(height > 0, height, 1.0), 0.0)
    grid = np.arange(n + 1, dtype=float)
    y_lo = np.clip(0.0, ya, yb)                                   # (E, N)
    x_lo = xa + (y_lo - ya) * slope
    # (E, n+1, N): edge, corner row a, polygon.
    y_hi = np.clip(grid[None, :, None], ya[:, None, :], yb[:, None, :])
    x_hi = xa[:, None, :] + (y_hi - ya[:, None, :]) * slope[:, None, :]
    signed_dy = sign[:, None, :] * (y_hi - y_lo[:, None, :])
    x_min = np.minimum(x_hi, x_lo[:, None, :])
    x_max = np.maximum(x_hi, x_lo[:, None, :])
    span = x_max - x_min
    # w <= span, so w * w * half_inverse <= span / 2 even when span is tiny; w = 0 when span = 0.
    half_inverse = np.where(span > 0, 0.5 / np.where(span > 0, span, 1.0), 0.0)

    columns = grid[None, :, None]                                 # corner column b
    area = np.zeros((n + 1, n + 1, x.shape[1]))
    for e in range(x.shape[0]):
        # dy times the mean of min(u, x) over the sub-edge, for every u of the grid.
        m = np.minimum(columns, x_max[e, :, None, :])
        wpart = m - x_min[e, :, None, :]
        np.maximum(wpart, 0.0, out=wpart)
        wpart *= wpart
        wpart *= half_inverse[e, :, None, :]
        m -= wpart
        m *= signed_dy[e, :, None, :]
        area += m
    return area


def _add_patches(image, u, v, i0, j0, tile) -> None:
    """Add the exact coverage of the tiles of polygons ``(u, v)`` into ``image``."""
    h, w = image.shape
    area = _cumulative_area(u, v, tile)
    patch = area[1:, 1:] - area[:-1, 1:]                          # (tile, tile, N)
    patch -= area[1:, :-1]
    patch += area[:-1, :-1]
    steps = np.arange(tile)[:, None]
    ii = i0[None, :] + steps                                      # (tile, N)
    jj = j0[None, :] + steps
    # Accumulate over the chunk's bounding box in the image only.
    top, bottom = max(int(i0.min()), 0), min(int(i0.max()) + tile, h)
    left, right = max(int(j0.min()), 0), min(int(j0.max()) + tile, w)
    width = right - left
    index = (ii - top)[:, None, :] * width + (jj - left)[None, :, :]
    inside = ((ii >= 0) & (ii < h))[:, None, :] & ((jj >= 0) & (jj < w))[None, :, :]
    if inside.all():
        index, patch = index.ravel(), patch.ravel()
    else:
        index, patch = index[inside], patch[inside]
    summed = np.bincount(index, weights=patch, minlength=(bottom - top) * width)
    image[top:bottom, left:right] += summed.reshape(bottom - top, width)


# -- degradations ----------------------------------------------------------------
@dataclass(frozen=True)
class Degradations:
    """The image degradations of the paper's Section IV; every default means "none".

    Parameters
    ----------
    blur_sigma : float
        Standard deviation (pixels) of a Gaussian point-spread function.
    blur_radius : float
        Radius (pixels) of a uniform disc point-spread function (defocus);
        combined with ``blur_sigma`` when both are set.
    dust : int
        Number of opaque dark specks lying on the target, centred uniformly in
        the field of view, drawn before the blur.
    dust_radius : (float, float)
        Range (pixels) of the specks' radii, drawn uniformly.
    illumination : float
        Relative amplitude, 0 to 1, of a smooth non-uniform illumination: the
        image is multiplied by ``1 - illumination B`` where
        ``B = (g_max - g) / (g_max - g_min)`` is normalised to [0, 1] over the
        image and ``g`` is a Gaussian bump of random centre (uniform in the
        image) and random standard deviation (uniform in 0.5 to 1 times the
        image's larger side).  The brightest pixel gets 1, the darkest
        ``1 - illumination``.
    occlusion : float
        Fraction, 0 to 1, of the image's pixels covered by black discs (pixel
        value 0 before noise), placed as in the paper: radius uniform in
        ``occlusion_radius``, centre uniform in the image, discs added one by
        one until the covered fraction reaches ``occlusion``.  See
        :func:`occlusion_mask`.
    occlusion_radius : (float, float)
        Range of the occluding discs' radii, in pixels per 1024 pixels of the
        image's larger side (the paper's 20 to 75 pixels in 1024 x 1024 images).
    black, white : float
        Grey levels of the background and of a dot under full illumination: the
        image dynamics (0 - 3754 and 70 - 90 of 12 bits in the paper's Table I).
        ``white=None`` means full scale, ``2**bit_depth - 1``.
    bit_depth : int
        8, 10, 12 or 16: the output holds integers in ``[0, 2**bit_depth - 1]``.
    shot_noise : bool or float
        Poisson (photon) noise.  A number is the full-well capacity: the number
        of electrons at the full-scale grey level ``2**bit_depth - 1``, so the
        gain is ``(2**bit_depth - 1) / full_well`` grey levels per electron and
        the noise variance of a pixel of grey level ``g`` is ``gain * g``
        (grey levels squared).  ``True`` means :data:`DEFAULT_FULL_WELL`.
        Being fixed by the camera, the gain makes low-light images noisier.
    read_noise : float
        Standard deviation (grey levels) of an additive Gaussian noise.

    Raises
    ------
    ValueError
        If a parameter is out of its range; the message names it.
    """

    blur_sigma: float = 0.0
    blur_radius: float = 0.0
    dust: int = 0
    dust_radius: tuple[float, float] = (1.0, 3.0)
    illumination: float = 0.0
    occlusion: float = 0.0
    occlusion_radius: tuple[float, float] = (20.0, 75.0)
    black: float = 0.0
    white: float | None = None
    bit_depth: int = 16
    shot_noise: bool | float = False
    read_noise: float = 0.0

    def __post_init__(self):
        set_ = object.__setattr__
        set_(self, "blur_sigma", _non_negative("blur_sigma", self.blur_sigma))
        set_(self, "blur_radius", _non_negative("blur_radius", self.blur_radius))
        dust = self.dust
        if isinstance(dust, bool) or not isinstance(dust, (int, np.integer)) or dust < 0:
            raise ValueError(f"dust must be a number of specks, an integer >= 0, got {dust!r}")
        set_(self, "dust", int(self.dust))
        set_(self, "dust_radius", _radius_range("dust_radius", self.dust_radius))
        set_(self, "illumination", _fraction("illumination", self.illumination))
        set_(self, "occlusion", _fraction("occlusion", self.occlusion))
        set_(self, "occlusion_radius", _radius_range("occlusion_radius", self.occlusion_radius))
        if isinstance(self.bit_depth, bool) or self.bit_depth not in BIT_DEPTHS:
            raise ValueError(f"bit_depth must be one of {', '.join(map(str, BIT_DEPTHS))}, "
                             f"got {self.bit_depth!r}")
        set_(self, "bit_depth", int(self.bit_depth))
        full = 2**self.bit_depth - 1
        set_(self, "black", _non_negative("black", self.black))
        if self.white is not None:
            set_(self, "white", _non_negative("white", self.white))
        if self.white_level > full:
            raise ValueError(f"white must be at most {full} for {self.bit_depth} bits, "
                             f"got {self.white}")
        if self.black >= self.white_level:
            raise ValueError(f"black ({self.black}) must be below white ({self.white_level})")
        if not isinstance(self.shot_noise, (bool, np.bool_)):
            well = _non_negative("shot_noise", self.shot_noise)
            if well == 0:
                raise ValueError("shot_noise must be True, False or a positive full-well "
                                 "electron count, got 0")
            set_(self, "shot_noise", well)
        else:
            set_(self, "shot_noise", bool(self.shot_noise))
        set_(self, "read_noise", _non_negative("read_noise", self.read_noise))

    @property
    def white_level(self) -> float:
        """Grey level of a dot: ``white``, or full scale when ``white`` is None."""
        return float(2**self.bit_depth - 1) if self.white is None else self.white

    @property
    def full_well(self) -> float | None:
        """Electrons at full scale, or None without shot noise."""
        if self.shot_noise is True:
            return DEFAULT_FULL_WELL
        return None if self.shot_noise is False else float(self.shot_noise)


@dataclass(frozen=True, eq=False)
class RenderMasks:
    """What :func:`render` did to an image besides drawing the target.

    Attributes
    ----------
    occlusion : ndarray of bool, shape (H, W)
        Pixels covered by the occluding discs.
    dust : ndarray of float, shape (H, W)
        Fraction of each pixel covered by dust specks (before the blur).
    illumination : ndarray of float, shape (H, W)
        The illumination field, 1 where uniform.
    """

    occlusion: np.ndarray
    dust: np.ndarray
    illumination: np.ndarray

    @property
    def occluded_fraction(self) -> float:
        """Achieved fraction of the image covered by the occluding discs."""
        return float(self.occlusion.mean())


def occlusion_mask(shape, fraction: float, *, radius=(20.0, 75.0), seed=None) -> np.ndarray:
    """Black discs covering a given fraction of an image, as in the paper's Section IV-E.

    Parameters
    ----------
    shape : tuple of 2 int
        Image size ``(H, W)``.
    fraction : float
        Fraction of the pixels to cover, 0 to 1.
    radius : (float, float)
        Range of the discs' radii, in pixels per 1024 pixels of the image's
        larger side, drawn uniformly.
    seed : int, numpy Generator or SeedSequence, optional
        Random source (see :func:`numpy.random.default_rng`).

    Returns
    -------
    ndarray of bool, shape (H, W)
        True on the pixels whose centre lies in a disc.

    Notes
    -----
    Discs of random radius and centre (uniform over the image) are added one
    by one until at least ``fraction`` of the pixels are covered, so the
    achieved fraction exceeds the request by less than one disc's area.  For a
    given seed the discs come in the same order whatever ``fraction``: a
    larger fraction extends the mask of a smaller one, which gives the
    paper's progressive occlusion.
    """
    h, w = _check_shape(shape)
    fraction = _fraction("occlusion fraction", fraction)
    lo, hi = _radius_range("occlusion radius", radius)
    rng = np.random.default_rng(seed)
    mask = np.zeros((h, w), dtype=bool)
    goal = fraction * h * w
    scale = max(h, w) / 1024.0
    covered = 0
    while covered < goal:
        r = rng.uniform(lo, hi) * scale
        cu = rng.uniform(-0.5, w - 0.5)
        cv = rng.uniform(-0.5, h - 0.5)
        i0, i1 = max(0, math.ceil(cv - r)), min(h - 1, math.floor(cv + r))
        j0, j1 = max(0, math.ceil(cu - r)), min(w - 1, math.floor(cu + r))
        if i0 > i1 or j0 > j1:
            continue
        dv = np.arange(i0, i1 + 1)[:, None] - cv
        du = np.arange(j0, j1 + 1)[None, :] - cu
        disc = dv * dv + du * du <= r * r
        box = mask[i0 : i1 + 1, j0 : j1 + 1]
        covered += int(np.count_nonzero(disc & ~box))
        box |= disc
    return mask


def _blur_margin(d: Degradations) -> int:
    """Pixels rendered around the image so that the blur sees the target beyond its edges.

    The Gaussian is negligible (< 1e-8 of its peak) beyond 6 sigma; the disc
    kernel reaches ``radius + 1`` pixels.
    """
    if d.blur_sigma == 0 and d.blur_radius == 0:
        return 0
    return int(math.ceil(6 * d.blur_sigma + d.blur_radius)) + 2


def _dust_cover(shape, offset: int, n: int, radius, rng) -> np.ndarray:
    """Fraction of each pixel of a canvas covered by ``n`` dark specks.

    The specks' centres are uniform over the image, which starts at pixel
    ``(offset, offset)`` of the canvas.  A pixel's coverage is approximated by
    ``clip(r + 1/2 - distance, 0, 1)``, its distance to the speck's centre.
    """
    hc, wc = shape
    cover = np.zeros(hc * wc)
    if n == 0:
        return cover.reshape(hc, wc)
    lo, hi = radius
    r = rng.uniform(lo, hi, n)
    h, w = hc - 2 * offset, wc - 2 * offset
    cu = rng.uniform(-0.5, w - 0.5, n) + offset
    cv = rng.uniform(-0.5, h - 0.5, n) + offset
    reach = int(math.ceil(hi + 0.5))
    steps = np.arange(-reach, reach + 1)
    ii = np.rint(cv).astype(np.int64)[:, None] + steps                # (n, k)
    jj = np.rint(cu).astype(np.int64)[:, None] + steps
    dist = np.hypot((ii - cv[:, None])[:, :, None], (jj - cu[:, None])[:, None, :])
    value = np.clip(r[:, None, None] + 0.5 - dist, 0.0, 1.0)
    inside = ((ii >= 0) & (ii < hc))[:, :, None] & ((jj >= 0) & (jj < wc))[:, None, :]
    index = ii[:, :, None] * wc + jj[:, None, :]
    np.maximum.at(cover, index[inside], value[inside])
    return cover.reshape(hc, wc)


def _illumination_field(shape, amplitude: float, rng) -> np.ndarray:
    """``1 - amplitude B``: ``B`` the complement of a Gaussian bump, normalised to [0, 1].

    See :class:`Degradations`.
    """
    h, w = shape
    cu = rng.uniform(-0.5, w - 0.5)
    cv = rng.uniform(-0.5, h - 0.5)
    sigma = rng.uniform(*_BUMP_SIGMA) * max(h, w)
    if amplitude == 0:
        return np.ones((h, w))
    gu = np.exp(-0.5 * ((np.arange(w) - cu) / sigma) ** 2)
    gv = np.exp(-0.5 * ((np.arange(h) - cv) / sigma) ** 2)
    # The bump is separable and positive: its extremes are those of its factors.
    g_min, g_max = gv.min() * gu.min(), gv.max() * gu.max()
    if g_max == g_min:
        return np.ones((h, w))
    scale = amplitude / (g_max - g_min)
    field = np.multiply.outer(gv * scale, gu)
    field += 1.0 - amplitude * g_max / (g_max - g_min)
    return field


def _disc_kernel(radius: float) -> np.ndarray:
    """The uniform disc PSF averaged over each pixel (sub-sampled), summing to 1."""
    reach = int(math.ceil(radius + 0.5))
    n = _DISC_SUBSAMPLES
    sub = (np.arange(n) + 0.5) / n - 0.5
    pos = (np.arange(-reach, reach + 1)[:, None] + sub).ravel()
    inside = (pos[:, None] ** 2 + pos[None, :] ** 2) <= radius * radius
    size = 2 * reach + 1
    kernel = inside.reshape(size, n, size, n).mean(axis=(1, 3))
    total = kernel.sum()
    if total == 0:  # a disc far smaller than a pixel: no blur
        kernel[reach, reach] = 1.0
        total = 1.0
    return kernel / total


def _blur(image: np.ndarray, sigma: float, radius: float) -> np.ndarray:
    """Convolve ``image`` with the Gaussian and disc PSFs (periodic, by FFT).

    The Gaussian enters by its analytic transfer function
    ``exp(-2 pi**2 sigma**2 f**2)`` (f in cycles per pixel): exact at every
    frequency of the sampled image, for any ``sigma`` including below one
    pixel, where a sampled kernel is nearly a Dirac.  Cut at the Nyquist
    frequency, it rings slightly for ``sigma`` of 0.1 to 0.7 pixel (negative
    lobes down to -1.5 % of its sum).  Both kernels sum to 1, so the total
    intensity is kept.  Callers pad the image so that the periodic wrap never
    reaches the pixels they keep.
    """
    if sigma == 0 and radius == 0:
        return image
    h, w = image.shape
    nh, nw = sfft.next_fast_len(h, real=True), sfft.next_fast_len(w, real=True)
    spectrum = sfft.rfft2(image, s=(nh, nw), workers=1)
    if sigma > 0:
        fy = sfft.fftfreq(nh)
        fx = sfft.rfftfreq(nw)
        spectrum *= np.exp(-2 * (np.pi * sigma * fy) ** 2)[:, None]
        spectrum *= np.exp(-2 * (np.pi * sigma * fx) ** 2)[None, :]
    if radius > 0:
        # The kernel is even in each axis: its transfer function is the real
        # cosine sum Cy k Cx^T, far cheaper than a third full-size FFT.
        kernel = _disc_kernel(radius)
        reach = kernel.shape[0] // 2
        taps = np.arange(-reach, reach + 1)
        cy = np.cos(2 * np.pi * np.outer(sfft.fftfreq(nh), taps))
        cx = np.cos(2 * np.pi * np.outer(sfft.rfftfreq(nw), taps))
        spectrum *= (cy @ kernel) @ cx.T
    return sfft.irfft2(spectrum, s=(nh, nw), workers=1)[:h, :w]


def render(target: Target, pose: Pose, shape, degradations: Degradations | None = None, *,
           seed=None, return_masks: bool = False):
    """Image of a target at a pose, optionally degraded as in the paper's Section IV.

    Parameters
    ----------
    target : Target
        The encoded target.
    pose : Pose
        Its pose (SPEC section 2): a measurement of the image must return it.
    shape : tuple of 2 int
        Image size ``(H, W)``.
    degradations : Degradations, optional
        The degradations to apply; None gives the exact coverage.
    seed : int or SeedSequence, optional
        Random seed: the same seed gives the same image.  Each degradation
        draws from its own stream, so changing one (say the occlusion
        fraction) leaves the others' random draws unchanged.
    return_masks : bool
        Also return a :class:`RenderMasks` with the occlusion mask, the dust
        and the illumination field.

    Returns
    -------
    image : ndarray
        Without degradations, the float64 :func:`coverage` (dots 1, background
        0).  With degradations, integer grey levels in
        ``[0, 2**bit_depth - 1]``: uint8 for 8 bits, uint16 otherwise.
    masks : RenderMasks
        Only when ``return_masks`` is true.

    Notes
    -----
    With degradations, the grey level of a pixel before noise is

        g = L * (PSF ** ((black + (white - black) c) (1 - dust)))   (0 if occluded)

    (``**`` the convolution): the radiance of the target, of coverage ``c``
    and dust fraction ``dust`` (opaque dark specks), is blurred by the PSF and
    multiplied by the illumination field ``L``; occluded pixels are 0 (opaque
    unlit discs in front of the target, so sharp and unblurred).  Then
    come shot noise (``Poisson(g / gain) gain``, gain as in
    :class:`Degradations`), read noise (Gaussian, grey levels), rounding and
    clipping.  With a blur, the coverage is rendered with a margin around the
    image, so that the blur near the image edges sees the target beyond them.
    """
    if degradations is None:
        image = coverage(target, pose, shape)
        if return_masks:
            h, w = image.shape
            return image, RenderMasks(np.zeros((h, w), bool), np.zeros((h, w)), np.ones((h, w)))
        return image
    if not isinstance(degradations, Degradations):
        raise ValueError("degradations must be a phasepose.simulator.Degradations or None, "
                         f"got {type(degradations).__name__}")
    _check_target_pose(target, pose)
    h, w = _check_shape(shape)
    d = degradations
    streams = [np.random.default_rng(s) for s in _seed_sequence(seed).spawn(5)]
    dust_rng, light_rng, occlusion_rng, shot_rng, read_rng = streams

    m = _blur_margin(d)
    canvas = (h + 2 * m, w + 2 * m)   # same pose: the canvas centre is the image centre
    grey = coverage(target, pose, canvas)
    black, white = d.black, d.white_level
    grey *= white - black
    grey += black
    dust = _dust_cover(canvas, m, d.dust, d.dust_radius, dust_rng)
    if d.dust:
        grey *= 1.0 - dust
    grey = _blur(grey, d.blur_sigma, d.blur_radius)[m : m + h, m : m + w]
    dust = dust[m : m + h, m : m + w]
    light = _illumination_field((h, w), d.illumination, light_rng)
    if d.illumination:
        grey *= light
    full = 2**d.bit_depth - 1
    if d.full_well is not None:
        # Drawn before the occlusion zeroes its pixels (whose shot noise is then 0):
        # the same distribution, and the noise elsewhere does not depend on the occlusion.
        gain = full / d.full_well
        np.maximum(grey, 0.0, out=grey)
        grey = shot_rng.poisson(grey / gain).astype(float)
        grey *= gain
    occluded = occlusion_mask((h, w), d.occlusion, radius=d.occlusion_radius, seed=occlusion_rng)
    grey[occluded] = 0.0
    if d.read_noise:
        grey += read_rng.normal(0.0, d.read_noise, grey.shape)
    np.rint(grey, out=grey)
    np.clip(grey, 0, full, out=grey)
    image = grey.astype(np.uint8 if d.bit_depth == 8 else np.uint16)
    if return_masks:
        return image, RenderMasks(occluded, dust, light)
    return image
