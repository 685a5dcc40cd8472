"""The exact forward model: the coverage of a pixel grid by the target's dots at a pose.

:func:`coverage` integrates the target's dots exactly over every pixel (SPEC
sections 1 and 2).  It is core code: the detector's bias refinement measures
it, and the camera simulator (:mod:`phasepose.simulator`) adds the camera's
degradations to it.

Examples
--------
>>> from phasepose import Pose, Target
>>> from phasepose.model import coverage
>>> c = coverage(Target(bits=6, period=9.0), Pose(x=300, y=200, theta=0.3, pixel_size=1.5),
...              (64, 64))
>>> c.shape, c.dtype, bool(c.min() >= 0 and c.max() <= 1)
((64, 64), dtype('float64'), True)
"""

from __future__ import annotations

import math

import numpy as np

from .camera import Camera, TiltedPose
from .pose import Pose, image_centre
from .target import Target

__all__ = ["coverage", "check_shape"]

# Largest side (pixels) of the patch of one dot evaluated at once; bigger dots
# (tiny pixel sizes) are cut into tiles of this side so that memory stays bounded.
_TILE = 64
# Corner evaluations per chunk: every temporary holds at most this many float64
# (1 MB: faster than bigger chunks, which fall out of the cache).
_CHUNK = 1 << 17

def check_shape(shape) -> tuple[int, int]:
    """Check an image size.

    Parameters
    ----------
    shape : tuple of 2 int
        ``(H, W)``, in pixels.

    Returns
    -------
    (int, int)
        ``(H, W)`` as Python ints.

    Raises
    ------
    ValueError
        If ``shape`` is not two positive integers; the message names it.

    Examples
    --------
    >>> check_shape((480, 640))
    (480, 640)
    >>> check_shape((0, 3))
    Traceback (most recent call last):
    ...
    ValueError: image size must be two positive integers (height, width), got (0, 3)
    """
    message = f"image size must be two positive integers (height, width), got {shape!r}"
    try:
        h, w = shape
    except (TypeError, ValueError):
        raise ValueError(message) from None
    for n in (h, w):
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n <= 0:
            raise ValueError(message)
    return int(h), int(w)


def check_target_pose(target, pose, camera=None) -> None:
    """Raise a ValueError unless ``target`` is a (periodic) Target, ``pose`` a Pose or
    a TiltedPose and ``camera`` None or a Camera."""
    from .periodic import PeriodicTarget

    if not isinstance(target, (Target, PeriodicTarget)):
        raise ValueError(f"target must be a phasepose.Target, got {type(target).__name__}")
    if not isinstance(pose, (Pose, TiltedPose)):
        raise ValueError("pose must be a phasepose.Pose or a phasepose.camera.TiltedPose, "
                         f"got {type(pose).__name__}")
    if camera is not None and not isinstance(camera, Camera):
        raise ValueError(f"camera must be a phasepose.camera.Camera or None, "
                         f"got {type(camera).__name__}")


def coverage(target: Target, pose, shape, camera: Camera | None = None) -> np.ndarray:
    """Fraction of every pixel covered by the target's dots, integrated exactly.

    Parameters
    ----------
    target : Target
        The encoded target; only its present dots are drawn.
    pose : Pose or TiltedPose
        Pose of the target in the image: in-plane (SPEC section 2) or 6-DoF
        (section 6, :class:`phasepose.camera.TiltedPose`).
    shape : tuple of 2 int
        Image size ``(H, W)``.
    camera : Camera, optional
        The camera of a :class:`~phasepose.camera.TiltedPose` (default: a
        telecentric one); a fronto-parallel view through a camera whose
        principal point is the image centre is the image of SPEC section 2
        whatever the focal length.

    Returns
    -------
    ndarray of float64, shape (H, W)
        ``area(dots ∩ [u - 1/2, u + 1/2] x [v - 1/2, v + 1/2])`` for pixel
        ``(u, v)`` (column ``u``, row ``v``): 1 inside a dot, 0 on the
        background, the exact covered fraction on a dot's edge.

    Raises
    ------
    ValueError
        If ``target`` is not a :class:`~phasepose.Target`, ``pose`` not a
        :class:`~phasepose.Pose`, or ``shape`` not two positive integers.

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

    A tilted view (a :class:`~phasepose.camera.TiltedPose` with a tilt, or a
    principal point off the image centre) is the same integration over
    each dot's own polygon: its four corners projected through the camera
    (a homography of the target plane, so the square's image is the
    quadrilateral of its projected corners, exactly).  Fronto-parallel
    views take the shared-offset path above and give the same image bit
    for bit as a :class:`~phasepose.Pose`.

    Examples
    --------
    Dot ``(1, 1)`` of a 9 µm lattice, 4.5 µm wide, at the centre of a 5 x 5
    image of 1 µm pixels: its edges cut the outer pixels at a quarter, so
    they are three quarters covered, and the corners nine sixteenths:

    >>> target = Target(bits=6, period=9.0)
    >>> coverage(target, Pose(x=9.0, y=9.0, theta=0.0, pixel_size=1.0), (5, 5))
    array([[0.5625, 0.75  , 0.75  , 0.75  , 0.5625],
           [0.75  , 1.    , 1.    , 1.    , 0.75  ],
           [0.75  , 1.    , 1.    , 1.    , 0.75  ],
           [0.75  , 1.    , 1.    , 1.    , 0.75  ],
           [0.5625, 0.75  , 0.75  , 0.75  , 0.5625]])

    The covered area is the dot's, ``4.5 ** 2``, wherever the dot falls:

    >>> c = coverage(target, Pose(x=9.3, y=8.9, theta=0.4, pixel_size=1.0), (9, 9))
    >>> round(float(c.sum()), 12)
    20.25
    """
    check_target_pose(target, pose, camera)
    h, w = check_shape(shape)
    image = np.zeros((h, w))
    if isinstance(pose, TiltedPose):
        camera = Camera() if camera is None else camera
        centred = camera.principal is None or camera.principal == image_centre((h, w))
        if pose.fronto_parallel and centred:
            pose = pose.planar
        else:
            items = _projected_items(target, pose.homography(camera, (h, w)), (h, w))
            for item in items:
                _add_patches(image, *item)
            np.clip(image, 0.0, 1.0, out=image)
            return image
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


def _projected_items(target: Target, hom: np.ndarray, shape):
    """:func:`_dot_items` for dots projected through a homography ``hom``.

    Each dot's four corners are mapped on their own (``(u, v)`` of shape
    (N, 4)); the tile is the largest patch of the chunk's dots.
    """
    h, w = shape
    inv = np.linalg.inv(hom)
    corners_u = np.array([-0.5, w - 0.5, w - 0.5, -0.5])
    corners_v = np.array([-0.5, -0.5, h - 0.5, h - 0.5])
    depth = inv[2, 0] * corners_u + inv[2, 1] * corners_v + inv[2, 2]
    if not np.all(depth > 0):
        raise ValueError("the target plane's horizon is in view: some pixels see no "
                         "point of the target (tilt too large for this focal length)")
    X = (inv[0, 0] * corners_u + inv[0, 1] * corners_v + inv[0, 2]) / depth
    Y = (inv[1, 0] * corners_u + inv[1, 1] * corners_v + inv[1, 2]) / depth
    c0, c1 = target.line_range(float(X.min()), float(X.max()))
    r0, r1 = target.line_range(float(Y.min()), float(Y.max()))
    if c0 > c1 or r0 > r1:
        return
    half = target.dot_size / 2
    sq_x = np.array([-half, half, half, -half])
    sq_y = np.array([-half, -half, half, half])
    if np.linalg.det(hom) < 0:  # the map reverses the orientation (w > 0 in view)
        sq_x, sq_y = sq_x[::-1], sq_y[::-1]
    p = target.period
    # Blocks of lattice sites sized for the largest dot seen (the image's
    # corners bound the scale of a homography over the convex region).
    jac = _scale_at(hom, X, Y) * target.dot_size
    side = max(1, math.isqrt(max(1, _CHUNK // (min(int(jac) + 3, _TILE) + 1) ** 2)))
    for rb in range(r0, r1 + 1, side):
        for cb in range(c0, c1 + 1, side):
            rr, cc = np.meshgrid(np.arange(rb, min(rb + side, r1 + 1)),
                                 np.arange(cb, min(cb + side, c1 + 1)), indexing="ij")
            present = target.dot_present(rr, cc)
            xs = (cc[present] * p)[:, None] + sq_x
            ys = (rr[present] * p)[:, None] + sq_y
            wq = hom[2, 0] * xs + hom[2, 1] * ys + hom[2, 2]
            uq = (hom[0, 0] * xs + hom[0, 1] * ys + hom[0, 2]) / wq
            vq = (hom[1, 0] * xs + hom[1, 1] * ys + hom[1, 2]) / wq
            j0 = np.floor(uq.min(axis=1) + 0.5).astype(np.int64)
            i0 = np.floor(vq.min(axis=1) + 0.5).astype(np.int64)
            pu = np.floor(uq.max(axis=1) + 0.5).astype(np.int64) - j0 + 1
            pv = np.floor(vq.max(axis=1) + 0.5).astype(np.int64) - i0 + 1
            seen = (j0 < w) & (j0 + pu > 0) & (i0 < h) & (i0 + pv > 0)
            if not seen.any():
                continue
            uq, vq, i0, j0 = uq[seen], vq[seen], i0[seen], j0[seen]
            patch_u, patch_v = int(pu[seen].max()), int(pv[seen].max())
            tile = min(max(patch_u, patch_v), _TILE)
            tiles_u, tiles_v = -(-patch_u // tile), -(-patch_v // tile)
            if tiles_u * tiles_v > 1:
                tile_i, tile_j = np.divmod(np.arange(tiles_u * tiles_v), tiles_u)
                i0 = (i0[:, None] + tile_i * tile).ravel()
                j0 = (j0[:, None] + tile_j * tile).ravel()
                uq = np.repeat(uq, tile_i.size, axis=0)
                vq = np.repeat(vq, tile_i.size, axis=0)
                keep = (j0 < w) & (j0 + tile > 0) & (i0 < h) & (i0 + tile > 0)
                uq, vq, i0, j0 = uq[keep], vq[keep], i0[keep], j0[keep]
            per_chunk = max(1, _CHUNK // (tile + 1) ** 2)
            for s in range(0, i0.size, per_chunk):
                sl = slice(s, s + per_chunk)
                yield (uq[sl] - (j0[sl] - 0.5)[:, None], vq[sl] - (i0[sl] - 0.5)[:, None],
                       i0[sl], j0[sl], tile)


def _scale_at(hom: np.ndarray, X: np.ndarray, Y: np.ndarray) -> float:
    """Largest magnification (pixels per target unit) of ``hom`` at points ``(X, Y)``."""
    wq = hom[2, 0] * X + hom[2, 1] * Y + hom[2, 2]
    best = 0.0
    for x, y, wv in zip(X, Y, wq, strict=True):
        u = (hom[0, 0] * x + hom[0, 1] * y + hom[0, 2]) / wv
        v = (hom[1, 0] * x + hom[1, 1] * y + hom[1, 2]) / wv
        jac = np.array([[hom[0, 0] - u * hom[2, 0], hom[0, 1] - u * hom[2, 1]],
                        [hom[1, 0] - v * hom[2, 0], hom[1, 1] - v * hom[2, 1]]]) / wv
        best = max(best, float(np.linalg.norm(jac, 2)))
    return best


def _cumulative_area(x: np.ndarray, y: np.ndarray, n: int) -> np.ndarray:
    """``A[a, b, k] = area(P_k ∩ (-inf, b] x [0, a]) + g_k(a)`` at the corners ``a, b = 0..n``.

    ``x``, ``y`` (N, E) are the polygons' vertices, counter-clockwise.  The
    function ``g_k`` of the row alone vanishes when ``P_k`` lies in
    ``x >= 0`` and cancels in the 2-D finite difference anyway.
    See the Notes of :func:`coverage`.  The polygons are the last axis of
    every array: numpy's inner loops then run over the N polygons of a chunk,
    not over the few corners of a patch, which is faster (measured in
    ``docs/SIMULATOR.md``, section Speed).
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
