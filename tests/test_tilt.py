"""Tilted views (SPEC section 6): the pinhole forward model, the projective phase
model, the 6-DoF pose, and the bad input they reject."""

import json
import math

import numpy as np
import pytest

from phasepose import Pose, Target
from phasepose.camera import Camera, TiltedPose, rotation_from_rvec, rvec_from_rotation
from phasepose.cli import main
from phasepose.model import coverage
from phasepose.simulator import Degradations, render

from test_simulator import clipped_area

TARGET = Target(bits=8, period=9.0)
SPARSE = Target(bits=4, period=100.0, dot_size=5.3)


# -- the forward model -------------------------------------------------------------
@pytest.mark.parametrize("mirrored", [False, True])
@pytest.mark.parametrize("focal", [1500.0, math.inf])
def test_fronto_parallel_is_todays_image_bit_for_bit(mirrored, focal):
    pose = TiltedPose(3000.0, 2500.0, 0.4, 0.9, mirrored=mirrored)
    a = coverage(TARGET, pose, (90, 130), Camera(focal))
    b = coverage(TARGET, pose.planar, (90, 130))
    assert np.array_equal(a, b)
    deg = Degradations(blur_sigma=0.7, read_noise=3.0, bit_depth=12)
    assert np.array_equal(render(TARGET, pose, (64, 80), deg, seed=3, camera=Camera(focal)),
                          render(TARGET, pose.planar, (64, 80), deg, seed=3))


def test_a_vanishing_tilt_converges_to_the_planar_image():
    pose = TiltedPose(3000.0, 2500.0, -2.0, 0.8, 1e-9, -1e-9, mirrored=True)
    ref = coverage(TARGET, pose.planar, (70, 60))
    for cam in (Camera(math.inf), Camera(1e12)):
        assert abs(coverage(TARGET, pose, (70, 60), cam) - ref).max() < 1e-9


@pytest.mark.parametrize("mirrored", [False, True])
def test_tilted_dot_is_its_projected_quadrilateral_integrated_exactly(mirrored):
    # One dot of a sparse target seen strongly tilted through a short focal length:
    # every pixel against an independent polygon clipping of the projected corners.
    cam = Camera(60.0, principal=(14.3, 17.9))
    pose = TiltedPose(500.0, 400.0, 0.7, 0.15, 0.6, -0.45, mirrored=mirrored)
    shape = (32, 30)
    img = coverage(SPARSE, pose, shape, cam)
    h = SPARSE.dot_size / 2
    corners = [(500.0 - h, 400.0 - h), (500.0 + h, 400.0 - h), (500.0 + h, 400.0 + h),
               (500.0 - h, 400.0 + h)]
    assert SPARSE.dot_present(4, 5)
    poly = [tuple(float(v) for v in pose.to_image(X, Y, shape, cam)) for X, Y in corners]
    ref = np.array([[clipped_area(poly, u - 0.5, u + 0.5, v - 0.5, v + 0.5)
                     for u in range(shape[1])] for v in range(shape[0])])
    assert ref.sum() > 20  # the dot is many pixels, all in view
    np.testing.assert_allclose(img, ref, atol=1e-12)


def test_pose_conventions():
    cam = Camera(2500.0)
    shape = (480, 640)
    pose = TiltedPose(3000.0, 2500.0, 0.3, 0.9, 0.4, -0.2)
    rot = pose.rotation
    a, b, t = 0.4, -0.2, 0.3
    rx = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    ry = np.array([[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]])
    rz = np.array([[math.cos(t), -math.sin(t), 0], [math.sin(t), math.cos(t), 0], [0, 0, 1]])
    np.testing.assert_allclose(rot, rx @ ry @ rz, atol=1e-15)
    np.testing.assert_allclose(rotation_from_rvec(rvec_from_rotation(rot)), rot, atol=1e-14)
    tvec = pose.translation(cam)
    # (x, y) is on the optical axis at distance f s, imaged at the principal point.
    np.testing.assert_allclose(rot @ [3000.0, 2500.0, 0.0] + tvec, [0, 0, 2500 * 0.9],
                               atol=1e-9)
    u, v = pose.to_image(3000.0, 2500.0, shape, cam)
    assert abs(u - 319.5) < 1e-9 and abs(v - 239.5) < 1e-9
    X, Y = pose.to_target(np.array([0.0, 600.0]), np.array([10.0, 470.0]), shape, cam)
    u, v = pose.to_image(X, Y, shape, cam)
    np.testing.assert_allclose([u, v], [[0.0, 600.0], [10.0, 470.0]], atol=1e-9)
    # A pinhole point by the SPEC's formula.
    pc = rot @ [3100.0, 2400.0, 0.0] + tvec
    u, v = pose.to_image(3100.0, 2400.0, shape, cam)
    assert abs(u - (319.5 + 2500 * pc[0] / pc[2])) < 1e-9
    assert abs(v - (239.5 + 2500 * pc[1] / pc[2])) < 1e-9
    # Mirrored: R gets diag(1, -1, -1) on the right; fronto-parallel is SPEC section 2.
    m = TiltedPose(3000.0, 2500.0, 0.3, 0.9, mirrored=True)
    np.testing.assert_allclose(m.rotation, rz @ np.diag([1.0, -1.0, -1.0]), atol=1e-15)
    flat = Pose(3000.0, 2500.0, 0.3, 0.9, True)
    np.testing.assert_allclose(m.to_image(3100.0, 2400.0, shape, cam),
                               flat.to_image(3100.0, 2400.0, shape), atol=1e-9)
    # SPEC section 6's pixel size at the principal point is s / sqrt(cos tilt).
    theta, size = pose.spec_pose(cam)
    assert abs(size - 0.9 / math.sqrt(math.cos(pose.tilt))) < 1e-12
    assert math.isnan(pose.translation(Camera())[2])


@pytest.mark.parametrize("bad", [0, -1500.0, math.nan, "1500", None, True])
def test_bad_focal_length_is_rejected(bad):
    with pytest.raises(ValueError, match="focal length"):
        Camera(bad)


def test_bad_principal_point_and_tilts_are_rejected():
    with pytest.raises(ValueError, match="principal point"):
        Camera(1000.0, principal=(1.0,))
    with pytest.raises(ValueError, match="principal point"):
        Camera(1000.0, principal=(1.0, math.nan))
    with pytest.raises(ValueError, match="tilt_x"):
        TiltedPose(0.0, 0.0, 0.0, 1.0, math.pi / 2, 0.0)
    with pytest.raises(ValueError, match="camera"):
        coverage(TARGET, TiltedPose(0.0, 0.0, 0.0, 1.0), (10, 10), camera=1000.0)
    # A tilt that puts the horizon in view: a clear error, not a garbage image.
    with pytest.raises(ValueError, match="horizon"):
        coverage(TARGET, TiltedPose(3000.0, 3000.0, 0.0, 1.0, 1.4, 0.0), (200, 200),
                 Camera(300.0))


def test_render_command_writes_the_6dof_truth(tmp_path, capsys):
    out = tmp_path / "t.png"
    code = main(["render", "--bits", "8", "--period", "9", "--x", "3000", "--y", "2500",
                 "--theta", "0.3", "--pixel-size", "0.9", "--size", "96x80", "--focal-px",
                 "2000", "--tilt-x", "0.4", "--tilt-y", "-0.2", "-o", str(out)])
    assert code == 0
    truth = json.loads(out.with_suffix(".json").read_text())
    pose = TiltedPose(3000.0, 2500.0, 0.3, 0.9, 0.4, -0.2)
    np.testing.assert_allclose(truth["rvec"], pose.rvec, atol=1e-12)
    np.testing.assert_allclose(truth["tvec"], pose.translation(Camera(2000.0)), atol=1e-9)
    assert truth["focal_px"] == 2000.0
    code = main(["render", "--bits", "8", "--period", "9", "--x", "3000", "--y", "2500",
                 "--theta", "0.3", "--pixel-size", "0.9", "--size", "96x80", "--tilt-x", "0.4",
                 "-o", str(tmp_path / "tele.png")])
    assert code == 0
    assert json.loads((tmp_path / "tele.json").read_text())["tvec"][2] is None
    capsys.readouterr()
    for bad in ("0", "-3", "nan"):
        code = main(["render", "--bits", "8", "--period", "9", "--x", "0", "--y", "0",
                     "--theta", "0", "--pixel-size", "1", "--size", "64x64", "--focal-px", bad,
                     "-o", str(tmp_path / "b.png")])
        err = capsys.readouterr().err
        assert code == 2 and err.count("\n") == 1 and "focal length" in err
