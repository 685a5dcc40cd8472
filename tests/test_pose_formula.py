"""``Pose`` against SPEC section 2 written out with explicit matrices:

    (u, v) = centre + R(theta) . M . ((X, Y) - (x, y)) / s,   centre = ((W - 1) / 2, (H - 1) / 2)
"""

import math

import numpy as np
import pytest

from phasepose import Pose

SHAPES = [(480, 640), (640, 480), (257, 1000), (1, 7), (1024, 1024)]


def spec_matrices(theta, mirrored):
    rot = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
    mirror = np.diag([1.0, -1.0]) if mirrored else np.eye(2)
    return rot, mirror


def spec_image_point(pose_tuple, shape, X, Y):
    x, y, theta, s, mirrored = pose_tuple
    h, w = shape
    rot, mirror = spec_matrices(theta, mirrored)
    centre = np.array([(w - 1) / 2, (h - 1) / 2])
    pts = np.stack([np.asarray(X, float) - x, np.asarray(Y, float) - y])
    return centre[:, None] + rot @ mirror @ pts / s


def random_poses(seed, n=40):
    rng = np.random.default_rng(seed)
    for k in range(n):
        yield (rng.uniform(-1e5, 1e5), rng.uniform(-1e5, 1e5), rng.uniform(-math.pi, math.pi),
               10 ** rng.uniform(-3, 2), bool(k % 2))


@pytest.mark.parametrize("shape", SHAPES)
def test_to_image_is_the_spec_formula(shape):
    rng = np.random.default_rng(shape[0] * 31 + shape[1])
    for pt in random_poses(shape[1]):
        pose = Pose(*pt)
        X = pt[0] + rng.uniform(-500, 500, 50) * pt[3]
        Y = pt[1] + rng.uniform(-500, 500, 50) * pt[3]
        u, v = pose.to_image(X, Y, shape)
        expected = spec_image_point(pt, shape, X, Y)
        np.testing.assert_allclose(u, expected[0], rtol=0, atol=1e-7)
        np.testing.assert_allclose(v, expected[1], rtol=0, atol=1e-7)


@pytest.mark.parametrize("shape", SHAPES)
def test_to_target_inverts_the_spec_formula(shape):
    rng = np.random.default_rng(shape[0] + 7 * shape[1])
    for pt in random_poses(shape[0]):
        pose = Pose(*pt)
        X = pt[0] + rng.uniform(-500, 500, 50) * pt[3]
        Y = pt[1] + rng.uniform(-500, 500, 50) * pt[3]
        u, v = spec_image_point(pt, shape, X, Y)
        gx, gy = pose.to_target(u, v, shape)
        # A few ulps of the coordinates (500 pixels from the centre at most).
        tol = 1e-14 * (abs(pt[0]) + abs(pt[1]) + 1000 * pt[3])
        np.testing.assert_allclose(gx, X, rtol=0, atol=tol)
        np.testing.assert_allclose(gy, Y, rtol=0, atol=tol)


def test_matrix_is_rotation_times_mirror_over_pixel_size():
    for pt in random_poses(3):
        rot, mirror = spec_matrices(pt[2], pt[4])
        np.testing.assert_allclose(Pose(*pt).matrix, rot @ mirror / pt[3], rtol=1e-13, atol=0)
        assert np.sign(np.linalg.det(Pose(*pt).matrix)) == (-1 if pt[4] else 1)


@pytest.mark.parametrize("mirrored", [False, True])
def test_the_words_of_section_2(mirrored):
    """(x, y) is imaged at the centre; the target's x axis points along theta from +u
    towards +v; its y axis is x turned by +90 degrees (v down), -90 mirrored."""
    theta, s, shape = 0.3, 2.5, (480, 640)
    pose = Pose(100.0, 200.0, theta, s, mirrored)
    assert pose.to_image(100.0, 200.0, shape) == pytest.approx((319.5, 239.5), abs=1e-12)
    u, v = pose.to_image(100.0 + s, 200.0, shape)
    assert (u - 319.5, v - 239.5) == pytest.approx((math.cos(theta), math.sin(theta)), abs=1e-12)
    u, v = pose.to_image(100.0, 200.0 + s, shape)
    turn = -1 if mirrored else 1
    assert (u - 319.5, v - 239.5) == pytest.approx(
        (-turn * math.sin(theta), turn * math.cos(theta)), abs=1e-12)


def test_angles_are_wrapped_into_the_half_open_turn():
    shape = (100, 200)
    for theta in (math.pi, -math.pi, 3 * math.pi / 2, -7.0, 12.5, 2 * math.pi):
        pose = Pose(1.0, 2.0, theta, 0.5)
        assert -math.pi < pose.theta <= math.pi
        assert math.remainder(pose.theta - theta, 2 * math.pi) == pytest.approx(0, abs=1e-12)
        expected = spec_image_point((1.0, 2.0, theta, 0.5, False), shape, [5.0], [-3.0])
        assert pose.to_image(5.0, -3.0, shape) == pytest.approx(tuple(expected[:, 0]), abs=1e-9)
    assert Pose(0, 0, -math.pi, 1).theta == math.pi


@pytest.mark.parametrize("bad", [dict(pixel_size=0.0), dict(pixel_size=-1.0),
                                 dict(x=math.nan), dict(theta=math.inf), dict(y="1")])
def test_bad_poses_are_rejected(bad):
    args = dict(x=0.0, y=0.0, theta=0.0, pixel_size=1.0) | bad
    with pytest.raises(ValueError):
        Pose(**args)
