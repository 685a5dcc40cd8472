"""Tests of the camera simulator: exact coverage, geometry, degradations, arguments."""

import math
from fractions import Fraction
from dataclasses import replace

import numpy as np
import pytest

from phasepose import Pose, Target
from phasepose import model, simulator
from phasepose.model import coverage
from phasepose.simulator import Degradations, occlusion_mask, render

# A target whose dots are far apart: a 32 x 32 image around one dot sees no other.
SPARSE = Target(bits=4, period=100.0, dot_size=5.3)
PRESENT = (4, 5)  # a present dot of SPARSE
assert SPARSE.dot_present(*PRESENT)
HALF = Fraction(1, 2)


# -- independent references ------------------------------------------------------------
def _clip(poly, keep, cross):
    out = []
    for a, b in zip(poly, poly[1:] + poly[:1], strict=True):
        if keep(a) and keep(b):
            out.append(b)
        elif keep(a):
            out.append(cross(a, b))
        elif keep(b):
            out += [cross(a, b), b]
    return out


def clipped_area(poly, u0, u1, v0, v1):
    """Exact area of a convex polygon inside a rectangle (Sutherland-Hodgman, shoelace)."""
    def at_u(c):
        return lambda a, b: (c, a[1] + (c - a[0]) * (b[1] - a[1]) / (b[0] - a[0]))

    def at_v(c):
        return lambda a, b: (a[0] + (c - a[1]) * (b[0] - a[0]) / (b[1] - a[1]), c)

    for keep, cross in ((lambda p: p[0] >= u0, at_u(u0)), (lambda p: p[0] <= u1, at_u(u1)),
                        (lambda p: p[1] >= v0, at_v(v0)), (lambda p: p[1] <= v1, at_v(v1))):
        poly = _clip(poly, keep, cross)
        if len(poly) < 3:
            return 0.0
    edges = zip(poly, poly[1:] + poly[:1], strict=True)
    return abs(sum(a[0] * b[1] - b[0] * a[1] for a, b in edges)) / 2


def dot_polygon(target, pose, shape, r, c):
    """Image corners of dot (r, c), through Pose.to_image."""
    h = target.dot_size / 2
    corners = [(-h, -h), (h, -h), (h, h), (-h, h)]
    return [tuple(float(t) for t in pose.to_image(c * target.period + dx, r * target.period + dy,
                                                  shape)) for dx, dy in corners]


def brute_coverage(target, pose, shape):
    """Coverage by clipping every present dot against every pixel it may touch.

    In exact rational arithmetic: the only rounding is that of the dots'
    corners by Pose.to_image.
    """
    H, W = shape
    X, Y = pose.to_target(np.array([-1.0, W, W, -1.0]), np.array([-1.0, -1.0, H, H]), shape)
    c0, c1 = target.line_range(X.min(), X.max())
    r0, r1 = target.line_range(Y.min(), Y.max())
    image = np.zeros(shape)
    for r in range(r0, r1 + 1):
        for c in range(c0, c1 + 1):
            if not target.dot_present(r, c):
                continue
            poly = [(Fraction(a), Fraction(b)) for a, b in dot_polygon(target, pose, shape, r, c)]
            us, vs = [p[0] for p in poly], [p[1] for p in poly]
            for v in range(max(0, math.floor(min(vs))), min(H, math.ceil(max(vs)) + 1)):
                for u in range(max(0, math.floor(min(us))), min(W, math.ceil(max(us)) + 1)):
                    area = clipped_area(poly, u - HALF, u + HALF, v - HALF, v + HALF)
                    image[v, u] += float(area)
    return image


def isolated_pose(rng, shape, pixel_size=1.0, mirrored=False):
    """A random pose putting the dot PRESENT of SPARSE near the image centre."""
    r, c = PRESENT
    return Pose(x=c * SPARSE.period + rng.uniform(-2, 2) * pixel_size,
                y=r * SPARSE.period + rng.uniform(-2, 2) * pixel_size,
                theta=rng.uniform(-np.pi, np.pi), pixel_size=pixel_size, mirrored=mirrored)


def centroid(image):
    v, u = np.indices(image.shape)
    total = image.sum()
    return (u * image).sum() / total, (v * image).sum() / total


# -- (a) total area --------------------------------------------------------------------
@pytest.mark.parametrize("pixel_size", [1.0, 0.87, 0.3])
def test_isolated_dot_total_coverage_is_its_area(pixel_size):
    rng = np.random.default_rng(1)
    shape = (48, 40)
    for _ in range(10):
        for mirrored in (False, True):
            pose = isolated_pose(rng, shape, pixel_size, mirrored)
            total = coverage(SPARSE, pose, shape).sum()
            assert total == pytest.approx((SPARSE.dot_size / pixel_size) ** 2, rel=1e-12, abs=0)


# -- (b) exact sub-pixel shifts --------------------------------------------------------
def test_centroid_follows_subpixel_shift_exactly_for_integer_dot_side():
    target = Target(bits=4, period=10.0)          # dot side 5
    r, c = 4, 5
    assert target.dot_present(r, c)
    shape = (41, 41)
    window = (slice(14, 27), slice(14, 27))      # this dot only: neighbours are 10 px away

    def dot_centroid(du, dv):
        pose = Pose(x=c * 10.0 - du, y=r * 10.0 - dv, theta=0.0, pixel_size=1.0)
        return np.array(centroid(coverage(target, pose, shape)[window]))

    base = dot_centroid(0.0, 0.0)
    for du, dv in [(0.1234, 0.0), (0.0, 0.3711), (0.4999, -0.2718), (-0.0007, 0.25)]:
        moved = dot_centroid(du, dv) - base
        np.testing.assert_allclose(moved, (du, dv), rtol=0, atol=1e-9)
    # Control: point sampling at the pixel centres misses a 0.1234 px shift entirely.
    v, u = np.indices(shape)[(slice(None),) + window]
    sampled = ((np.abs(u - 20.1234) < 2.5) & (np.abs(v - 20) < 2.5)).astype(float)
    assert abs(centroid(sampled)[0] - 14 - 20.1234) > 0.05


# -- (c) first moment at a generic rotation --------------------------------------------
def pixel_centroid_bias(u0, theta, side, terms=200_000):
    """Centroid of the pixel-integrated image of a square minus its true centre, along u.

    Every point x of pixel column round(x) counts as at round(x), so the image's
    first moment is the integral of p(x) round(x), p the square's projection on
    u.  With round(x) - x = sum_k (-1)^k sin(2 pi k x) / (pi k) and p symmetric
    about u0 with Fourier transform side^2 sinc(k a) sinc(k b) at frequency k
    (a, b = side |cos theta|, side |sin theta|, the trapezoid's two box widths):
    bias = sum_k (-1)^k sin(2 pi k u0) sinc(k a) sinc(k b) / (pi k).
    """
    k = np.arange(1, terms + 1, dtype=float)
    a, b = side * abs(math.cos(theta)), side * abs(math.sin(theta))
    terms_ = (-1.0) ** k * np.sin(2 * np.pi * k * u0) * np.sinc(k * a) * np.sinc(k * b)
    return (terms_ / (np.pi * k))[::-1].sum()


def test_centroid_at_generic_rotation_matches_its_exact_first_moment():
    """At a generic rotation the centroid of an exact area integral is biased.

    The bias is a property of the pixel grid (not of the rendering), of order
    1e-3 px for a 5 px dot: the centroid is not the true position to 1e-4 px.
    What an exact renderer must give is the first moment above (to 1e-12 here).
    """
    rng = np.random.default_rng(2)
    shape = (32, 32)
    biases = []
    for _ in range(6):
        pose = isolated_pose(rng, shape)
        r, c = PRESENT
        true_u, true_v = pose.to_image(c * SPARSE.period, r * SPARSE.period, shape)
        got_u, got_v = centroid(coverage(SPARSE, pose, shape))
        # Rotating by theta for v: the projection on v has the same two box widths.
        bias_u = pixel_centroid_bias(true_u, pose.theta, SPARSE.dot_size)
        bias_v = pixel_centroid_bias(true_v, pose.theta, SPARSE.dot_size)
        assert got_u - true_u == pytest.approx(bias_u, abs=1e-12)
        assert got_v - true_v == pytest.approx(bias_v, abs=1e-12)
        biases += [abs(bias_u), abs(bias_v)]
    assert 1e-5 < max(biases) < 1e-2


# -- (d) range and total over a region inside the target -------------------------------
@pytest.mark.parametrize("theta", [0.0, np.pi / 2, -np.pi / 2, np.pi])
def test_values_in_unit_range_and_sum_is_area_of_whole_cells(theta):
    target = Target(bits=8, period=9.0)
    s, n = 0.9, 30                                # 10 px per period, 30 x 30 whole periods
    r0, c0 = 101, 57
    shape = (10 * n, 10 * n)
    # The image spans [(c0 - 1/2) p, (c0 + n - 1/2) p] on both axes: whole lattice cells.
    pose = Pose(x=(c0 - 0.5 + n / 2) * 9.0, y=(r0 - 0.5 + n / 2) * 9.0, theta=theta, pixel_size=s)
    image = coverage(target, pose, shape)
    assert image.dtype == np.float64 and image.shape == shape
    assert image.min() >= 0 and image.max() <= 1
    rr, cc = np.meshgrid(np.arange(r0, r0 + n), np.arange(c0, c0 + n), indexing="ij")
    dots = np.count_nonzero(target.dot_present(rr, cc))
    assert image.sum() == pytest.approx(dots * (target.dot_size / s) ** 2, rel=1e-12)
    assert np.count_nonzero(image == 1.0) > 0 and np.count_nonzero(image == 0.0) > 0


# -- (e) independent brute force -------------------------------------------------------
@pytest.mark.parametrize("seed", range(4))
def test_coverage_matches_exact_polygon_clipping(seed):
    rng = np.random.default_rng(seed)
    target = Target(bits=6, period=9.0, dot_size=rng.uniform(2.0, 8.9))
    shape = (23, 31)
    pose = Pose(x=rng.uniform(50, 1000), y=rng.uniform(50, 1000), theta=rng.uniform(-np.pi, np.pi),
                pixel_size=rng.uniform(0.4, 2.0), mirrored=bool(seed % 2))
    # The simulator rounds the corners differently (centre + offsets): a few ulps of 50 px.
    np.testing.assert_allclose(coverage(target, pose, shape), brute_coverage(target, pose, shape),
                               rtol=0, atol=1e-13)


def test_coverage_matches_fine_point_sampling():
    rng = np.random.default_rng(5)
    shape = (32, 32)
    pose = isolated_pose(rng, shape)
    image = coverage(SPARSE, pose, shape)
    poly = np.array(dot_polygon(SPARSE, pose, shape, *PRESENT))
    edges = np.roll(poly, -1, axis=0) - poly
    n = 2000
    sub = (np.arange(n) + 0.5) / n - 0.5
    checked = 0
    for v, u in zip(*np.nonzero((image > 0.05) & (image < 0.95)), strict=True):
        pu, pv = np.meshgrid(u + sub, v + sub)
        # Inside a convex counter-clockwise (or clockwise) polygon: same side of every edge.
        side = [(edges[e, 0] * (pv - poly[e, 1]) - edges[e, 1] * (pu - poly[e, 0])) > 0
                for e in range(4)]
        inside = np.logical_and.reduce(side) | np.logical_and.reduce([~s for s in side])
        assert inside.mean() == pytest.approx(image[v, u], abs=2e-3)
        checked += 1
        if checked == 3:
            break
    assert checked == 3


# -- chunking and tiling ---------------------------------------------------------------
def test_chunks_and_tiles_do_not_change_the_image(monkeypatch):
    target = Target(bits=6, period=9.0)
    shape = (60, 70)
    pose = Pose(x=300.0, y=420.0, theta=0.7, pixel_size=0.25)   # 36 px per period: tiled below
    reference = coverage(target, pose, shape)
    monkeypatch.setattr(model, "_TILE", 5)
    monkeypatch.setattr(model, "_CHUNK", 40)
    np.testing.assert_allclose(coverage(target, pose, shape), reference, rtol=0, atol=1e-12)


def test_huge_dots_inside_and_at_an_edge():
    target = Target(bits=4, period=9.0)
    r, c = 4, 5
    assert target.dot_present(r, c)
    s = 0.004                                     # a dot of 1125 px: many tiles
    inside = coverage(target, Pose(x=c * 9.0 + 0.1, y=r * 9.0 - 0.3, theta=0.4, pixel_size=s),
                      (200, 300))
    np.testing.assert_allclose(inside, 1.0, rtol=0, atol=1e-10)
    pose = Pose(x=c * 9.0 + 2.25, y=r * 9.0, theta=0.0, pixel_size=s)   # the dot's right edge
    edge = coverage(target, pose, (20, 41))
    np.testing.assert_allclose(edge[:, :20], 1.0, rtol=0, atol=1e-10)
    np.testing.assert_allclose(edge[:, 20], 0.5, rtol=0, atol=1e-10)
    np.testing.assert_allclose(edge[:, 21:], 0.0, rtol=0, atol=1e-10)


# -- (f) mirrored pose -----------------------------------------------------------------
def test_mirrored_image_is_the_flipped_geometry():
    target = Target(bits=6, period=10.0)          # 10 px per period, dots of 5 px
    shape = (64, 80)
    rng = np.random.default_rng(7)
    for _ in range(3):
        x, y, theta = rng.uniform(100, 1500), rng.uniform(100, 1500), rng.uniform(-np.pi, np.pi)
        mirrored = coverage(target, Pose(x, y, theta, 1.0, mirrored=True), shape)
        direct = coverage(target, Pose(x, y, -theta, 1.0), shape)
        # R(theta) M = M R(-theta): the mirrored image is the image at -theta, upside down.
        np.testing.assert_allclose(mirrored, direct[::-1], rtol=0, atol=1e-12)
        assert np.abs(mirrored - coverage(target, Pose(x, y, theta, 1.0), shape)).max() > 0.5
        # Every site in view: its centre pixel is lit iff the dot is present.
        pose = Pose(x, y, theta, 1.0, mirrored=True)
        rr, cc = np.meshgrid(np.arange(target.n_lines), np.arange(target.n_lines), indexing="ij")
        u, v = pose.to_image(cc * 10.0, rr * 10.0, shape)
        seen = (u > 2) & (u < shape[1] - 3) & (v > 2) & (v < shape[0] - 3)
        lit = mirrored[np.rint(v[seen]).astype(int), np.rint(u[seen]).astype(int)]
        present = target.dot_present(rr[seen], cc[seen])
        assert seen.sum() > 30 and present.any() and (~present).any()
        np.testing.assert_allclose(lit, np.where(present, 1.0, 0.0), rtol=0, atol=1e-12)


# -- (g) off the target ----------------------------------------------------------------
@pytest.mark.parametrize("x, y", [(-500.0, 100.0), (100.0, -500.0), (2000.0, 100.0), (-1e6, 3e6)])
def test_pose_off_the_target_gives_a_blank_image(x, y):
    target = Target(bits=4, period=9.0)          # 126 lines: 1125 units wide
    image = coverage(target, Pose(x=x, y=y, theta=0.3, pixel_size=1.0), (100, 120))
    assert image.shape == (100, 120) and not image.any()
    grey = render(target, Pose(x=x, y=y, theta=0.3, pixel_size=1.0), (100, 120),
                  Degradations(black=70, white=90, bit_depth=12, blur_sigma=1.0))
    assert (grey == 70).all()


# -- (h) degradations ------------------------------------------------------------------
ALL = Degradations(blur_sigma=1.2, blur_radius=1.5, dust=40, illumination=0.4, occlusion=0.2,
                   black=70, white=900, bit_depth=12, shot_noise=True, read_noise=2.0)
TARGET12 = Target(bits=12, period=9.0)
POSE = Pose(x=31234.5, y=20456.7, theta=0.6, pixel_size=0.9)


def test_render_is_reproducible_per_seed():
    shape = (128, 160)
    a = render(TARGET12, POSE, shape, ALL, seed=3)
    b = render(TARGET12, POSE, shape, ALL, seed=3)
    c = render(TARGET12, POSE, shape, ALL, seed=4)
    np.testing.assert_array_equal(a, b)
    assert (a != c).mean() > 0.1
    assert a.dtype == np.uint16 and a.shape == shape


def test_render_without_degradations_is_the_coverage():
    shape = (50, 60)
    image, masks = render(TARGET12, POSE, shape, return_masks=True)
    np.testing.assert_array_equal(image, coverage(TARGET12, POSE, shape))
    assert masks.occluded_fraction == 0 and (masks.illumination == 1).all()


@pytest.mark.parametrize("fraction", [0.05, 0.3, 0.65, 1.0])
def test_occlusion_reaches_its_fraction_within_one_disc(fraction):
    shape = (256, 200)
    d = Degradations(occlusion=fraction, bit_depth=8)
    image, masks = render(TARGET12, POSE, shape, d, seed=11, return_masks=True)
    largest_disc = math.pi * (75 * 256 / 1024) ** 2 / (256 * 200)
    assert fraction <= masks.occluded_fraction < fraction + largest_disc
    assert masks.occlusion.shape == shape and masks.occlusion.dtype == bool
    assert (image[masks.occlusion] == 0).all()
    assert image[~masks.occlusion].max(initial=255) == 255   # dots keep their level elsewhere


def test_occlusion_grows_progressively_with_the_fraction():
    shape = (300, 300)
    masks = [occlusion_mask(shape, f, seed=5) for f in (0.1, 0.3, 0.6)]
    assert (masks[0] <= masks[1]).all() and (masks[1] <= masks[2]).all()
    # And render keeps the rest of the image when only the occlusion changes.
    d1 = Degradations(occlusion=0.1, shot_noise=True, bit_depth=12)
    d2 = Degradations(occlusion=0.3, shot_noise=True, bit_depth=12)
    a, ma = render(TARGET12, POSE, shape, d1, seed=9, return_masks=True)
    b, mb = render(TARGET12, POSE, shape, d2, seed=9, return_masks=True)
    assert (ma.occlusion <= mb.occlusion).all()
    np.testing.assert_array_equal(a[~mb.occlusion], b[~mb.occlusion])


@pytest.mark.parametrize("bits, dtype", [(8, np.uint8), (10, np.uint16), (12, np.uint16),
                                         (16, np.uint16)])
def test_bit_depth_sets_range_and_dtype(bits, dtype):
    full = 2**bits - 1
    image = render(TARGET12, POSE, (64, 64), Degradations(bit_depth=bits, read_noise=full / 2),
                   seed=1)
    assert image.dtype == dtype
    assert image.min() == 0 and image.max() == full       # clipped on both sides
    clean = render(TARGET12, POSE, (64, 64), Degradations(bit_depth=bits))
    np.testing.assert_array_equal(clean, np.rint(coverage(TARGET12, POSE, (64, 64)) * full))


def test_black_and_white_levels_are_honoured():
    shape = (200, 200)
    cover = coverage(TARGET12, POSE, shape)
    dots, background = cover > 1 - 1e-12, cover == 0.0
    clean = render(TARGET12, POSE, shape, Degradations(black=70, white=90, bit_depth=12))
    assert (clean[dots] == 90).all() and (clean[background] == 70).all()
    noisy = render(TARGET12, POSE, shape,
                   Degradations(black=70, white=90, bit_depth=12, shot_noise=True, read_noise=1.0),
                   seed=2)
    # Shot noise variance: gain * g with gain = 4095 / 10000 grey levels per electron.
    sd = math.sqrt(90 * 4095 / 10000 + 1.0)
    assert noisy[dots].mean() == pytest.approx(90, abs=4 * sd / math.sqrt(dots.sum()))
    assert noisy[dots].std() == pytest.approx(sd, rel=0.1)
    assert noisy[background].mean() == pytest.approx(70, abs=0.5)


def test_illumination_spans_its_amplitude():
    shape = (120, 100)
    image, masks = render(TARGET12, POSE, shape, Degradations(illumination=0.6, bit_depth=16),
                          seed=4, return_masks=True)
    assert masks.illumination.max() == pytest.approx(1.0)
    assert masks.illumination.min() == pytest.approx(0.4)
    expected = np.rint(coverage(TARGET12, POSE, shape) * 65535 * masks.illumination)
    np.testing.assert_array_equal(image, expected)


def test_dust_darkens_the_target():
    shape = (128, 128)
    d = Degradations(dust=30, black=100, white=1000, bit_depth=12)
    image, masks = render(TARGET12, POSE, shape, d, seed=8, return_masks=True)
    specks = masks.dust == 1.0
    assert specks.any() and (image[specks] == 0).all()
    assert 0 < masks.dust.mean() < 30 * math.pi * 3.5**2 / 128**2
    # The same specks, in the same place, when a blur makes the render use a margin.
    blurred, blurred_masks = render(TARGET12, POSE, shape, replace(d, blur_sigma=2.0), seed=8,
                                    return_masks=True)
    np.testing.assert_array_equal(blurred_masks.dust, masks.dust)
    clean = render(TARGET12, POSE, shape, replace(d, blur_sigma=2.0, dust=0))
    assert blurred[specks].mean() < 0.7 * clean[specks].mean()


def test_blur_preserves_total_intensity():
    shape = (64, 64)
    pose = isolated_pose(np.random.default_rng(3), shape)
    cover = coverage(SPARSE, pose, shape)
    for sigma, radius in [(0.3, 0.0), (2.0, 0.0), (0.0, 2.5), (0.7, 1.5)]:
        blurred = simulator._blur(cover, sigma, radius)
        assert blurred.sum() == pytest.approx(cover.sum(), rel=1e-12)
        assert np.abs(blurred - cover).max() > 0.01
        # A background above 0, so that the slight ringing of a blur below 1 px is not clipped.
        d = Degradations(blur_sigma=sigma, blur_radius=radius, black=1000, white=61000)
        image = render(SPARSE, pose, shape, d).astype(float) - 1000
        # Within the rounding of 64 x 64 pixels to integers.
        assert image.sum() / 60000 == pytest.approx(cover.sum(), abs=64 * 64 / 60000)


def test_gaussian_blur_is_exact_below_one_pixel():
    # A smooth blob (band-limited to 1e-13) blurred by sigma = 0.3 px is the blob of
    # variance s0^2 + 0.09: a sampled 0.3 px kernel would be almost a Dirac.
    v, u = np.indices((64, 64)) - 31.7
    s0, sigma = 2.5, 0.3

    def blob(s):
        return np.exp(-(u * u + v * v) / (2 * s * s)) / (2 * np.pi * s * s)

    blurred = simulator._blur(blob(s0), sigma, 0.0)
    np.testing.assert_allclose(blurred, blob(math.hypot(s0, sigma)), rtol=0, atol=1e-12)


def test_blur_near_the_edges_sees_the_target_beyond_them():
    # Rendering with a margin: the crop of a bigger blurred render is the same image.
    d = Degradations(blur_sigma=1.5, blur_radius=1.0, bit_depth=16)
    small = render(TARGET12, POSE, (40, 50), d)
    big = render(TARGET12, POSE, (60, 70), d)
    np.testing.assert_array_equal(small, big[10:50, 10:60])


# -- (i) bad arguments -----------------------------------------------------------------
@pytest.mark.parametrize("shape", [(0, 10), (10,), (10, 10, 3), (10.0, 10), (-1, 5), "10x10",
                                   (True, 4), None])
def test_bad_image_size(shape):
    with pytest.raises(ValueError, match="image size must be"):
        coverage(TARGET12, POSE, shape)
    with pytest.raises(ValueError, match="image size must be"):
        render(TARGET12, POSE, shape, Degradations())


@pytest.mark.parametrize("kwargs, name", [
    ({"blur_sigma": -1.0}, "blur_sigma"),
    ({"blur_sigma": float("nan")}, "blur_sigma"),
    ({"blur_radius": -0.5}, "blur_radius"),
    ({"dust": -1}, "dust"),
    ({"dust": 2.5}, "dust"),
    ({"dust_radius": (3.0, 1.0)}, "dust_radius"),
    ({"dust_radius": (0.0, 1.0)}, "dust_radius"),
    ({"illumination": 1.5}, "illumination"),
    ({"occlusion": 1.01}, "occlusion"),
    ({"occlusion": -0.1}, "occlusion"),
    ({"occlusion_radius": (20.0,)}, "occlusion_radius"),
    ({"bit_depth": 14}, "bit_depth"),
    ({"bit_depth": True}, "bit_depth"),
    ({"black": 90, "white": 70, "bit_depth": 12}, "black"),
    ({"black": 50, "white": 50}, "black"),
    ({"black": -1.0}, "black"),
    ({"white": 300, "bit_depth": 8}, "white"),
    ({"shot_noise": -10.0}, "shot_noise"),
    ({"shot_noise": 0}, "shot_noise"),
    ({"read_noise": -1.0}, "read_noise"),
    ({"read_noise": "1"}, "read_noise"),
])
def test_bad_degradations_name_the_parameter(kwargs, name):
    with pytest.raises(ValueError, match=name):
        Degradations(**kwargs)


def test_bad_render_arguments():
    with pytest.raises(ValueError, match="target"):
        coverage("target", POSE, (10, 10))
    with pytest.raises(ValueError, match="pose"):
        coverage(TARGET12, (0, 0, 0, 1), (10, 10))
    with pytest.raises(ValueError, match="degradations"):
        render(TARGET12, POSE, (10, 10), {"blur_sigma": 1.0})
    with pytest.raises(ValueError, match="seed"):
        render(TARGET12, POSE, (10, 10), Degradations(), seed=-3)
    with pytest.raises(ValueError, match="occlusion fraction"):
        occlusion_mask((10, 10), 2.0)
    with pytest.raises(ValueError, match="occlusion radius"):
        occlusion_mask((10, 10), 0.5, radius=(5.0, 1.0))


def test_degradations_defaults_mean_none():
    d = Degradations()
    assert d.white_level == 65535 and d.black == 0 and d.full_well is None
    assert Degradations(bit_depth=12).white_level == 4095
    assert Degradations(shot_noise=True).full_well == simulator.DEFAULT_FULL_WELL
    assert Degradations(shot_noise=5000).full_well == 5000.0
