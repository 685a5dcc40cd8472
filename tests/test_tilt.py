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


# -- the projective phase model ----------------------------------------------------
def _pair(g=2e-4, h=-1e-4, k=0.01):
    from phasepose.projective import ProjectivePhase

    kw = dict(cov=np.eye(3), rms=0.0, amplitude=1.0, samples=1, radial=k,
              half_size=(160.0, 128.0), g=g, h=h)
    return (ProjectivePhase(0.6, 0.1, 0.3, axis=0, **kw),
            ProjectivePhase(-0.12, 0.55, -1.1, axis=1, **kw))


def test_projective_model_without_perspective_is_the_plane():
    from phasepose.phase import PhasePlane

    p1, _ = _pair(0.0, 0.0)
    plane = PhasePlane(0.6, 0.1, 0.3, np.eye(3), 0.0, 1.0, 1, radial=0.01,
                       half_size=(160.0, 128.0))
    du, dv = np.meshgrid(np.linspace(-160, 160, 7), np.linspace(-128, 128, 5))
    np.testing.assert_allclose(p1(du, dv), plane(du, dv), rtol=0, atol=1e-12)


def test_projective_inverse_solves_both_phases():
    p1, p2 = _pair()
    t1, t2 = np.meshgrid(np.linspace(-12, 14, 9), np.linspace(-9, 11, 8))
    du, dv = p1.solve_pair(p2, t1, t2)
    assert np.abs(du).max() > 50
    np.testing.assert_allclose(p1(du, dv), 2 * np.pi * t1, atol=1e-6)
    np.testing.assert_allclose(p2(du, dv), 2 * np.pi * t2, atol=1e-6)


# -- measured back -------------------------------------------------------------------
SMALL = Target(bits=6, period=9.0)
SHAPE = (256, 288)


def _rotation_error(rvec, rot) -> float:
    rel = rotation_from_rvec(rvec) @ rot.T
    return math.acos(max(-1.0, min(1.0, (np.trace(rel) - 1) / 2)))


@pytest.mark.parametrize("focal, a, b, mirrored", [(1500.0, 0.45, -0.25, False),
                                                   (3000.0, -0.2, 0.5, True)])
def test_tilted_pinhole_view_measured_back(focal, a, b, mirrored):
    from phasepose import Detector

    cam = Camera(focal)
    pose = TiltedPose(800.0, 700.0, 0.6, 0.9, a, b, mirrored)
    m = Detector(SMALL, mirrored=mirrored, camera=cam).measure(render(SMALL, pose, SHAPE,
                                                                      camera=cam))
    assert m.valid, m.reason
    assert not m.ambiguous  # strong perspective: the tilt's sign is read
    assert _rotation_error(m.rvec, pose.rotation) < 1e-3
    assert _rotation_error(m.rvec_alt, pose.rotation) > 0.3
    t = pose.translation(cam)
    assert np.linalg.norm(np.array(m.tvec) - t) < 1e-3 * np.linalg.norm(t)
    assert max(abs(m.x - 800.0), abs(m.y - 700.0)) < 0.05 * SMALL.period
    assert abs(m.tilt - pose.tilt) < 1e-3
    theta, size = pose.spec_pose(cam)
    assert abs(m.theta - theta) < 1e-4 and abs(m.pixel_size / size - 1) < 1e-4
    assert all(u > 0 for u in m.u_rvec + m.u_tvec)
    d = m.to_dict()
    assert d["tvec"][2] == pytest.approx(t[2], rel=1e-3) and d["ambiguous"] is False


def test_telecentric_view_gives_the_tilt_and_both_solutions():
    from phasepose import Detector

    cam = Camera(math.inf)
    pose = TiltedPose(800.0, 700.0, -2.2, 0.9, 0.3, 0.35)
    m = Detector(SMALL, camera=cam).measure(render(SMALL, pose, SHAPE, camera=cam))
    assert m.valid, m.reason
    assert m.ambiguous
    assert abs(m.tilt - pose.tilt) < 3e-3
    errors = sorted(_rotation_error(r, pose.rotation) for r in (m.rvec, m.rvec_alt))
    assert errors[0] < 1e-3 < 0.3 < errors[1]
    assert math.isnan(m.tvec[2]) and m.to_dict()["tvec"][2] is None


def test_fronto_parallel_view_with_a_camera_is_the_planar_pose():
    from phasepose import Detector

    pose = Pose(800.0, 700.0, 0.6, 0.9)
    image = render(SMALL, pose, SHAPE)
    plain = Detector(SMALL).measure(image)
    assert plain.valid and plain.rvec is None
    assert not set(plain.to_dict()) & {"rvec", "tvec", "tilt", "ambiguous", "rvec_alt"}
    m = Detector(SMALL, camera=Camera(2000.0)).measure(image)
    assert m.valid, m.reason
    assert m.tilt < 3e-3 and not m.ambiguous  # the two solutions are one
    assert _rotation_error(m.rvec, np.array([[math.cos(0.6), -math.sin(0.6), 0],
                                             [math.sin(0.6), math.cos(0.6), 0],
                                             [0, 0, 1.0]])) < 3e-3
    assert abs(m.x - plain.x) < 0.01 and abs(m.y - plain.y) < 0.01
    assert abs(m.theta - plain.theta) < 1e-4


def test_camera_config_round_trip_and_rejection():
    from phasepose import Detector
    from phasepose.config import DetectorConfig

    cfg = DetectorConfig(camera=Camera(2500.0, (100.0, 90.0)))
    assert DetectorConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    tele = DetectorConfig(camera=Camera())
    assert DetectorConfig.from_dict(json.loads(json.dumps(tele.to_dict()))) == tele
    assert "camera" not in DetectorConfig().to_dict()  # as before there was one
    with pytest.raises(ValueError, match="camera must be"):
        DetectorConfig(camera=2500.0)
    with pytest.raises(ValueError, match="unknown camera key"):
        DetectorConfig.from_dict({"camera": {"focal": 2500.0}})
    with pytest.raises(ValueError, match="focal length"):
        Detector(SMALL, camera=Camera(-1.0))


def test_measure_command_with_a_focal_length(tmp_path, capsys):
    cam = Camera(2000.0)
    pose = TiltedPose(800.0, 700.0, 0.6, 0.9, 0.35, -0.3)
    from phasepose.io import write_image

    image = render(SMALL, pose, SHAPE, camera=cam)
    path = tmp_path / "tilted.png"
    write_image(path, np.rint(image * 65535).astype(np.uint16), bit_depth=16)
    code = main(["measure", str(path), "--bits", "6", "--period", "9", "--focal-px", "2000",
                 "--json", "--jobs", "1"])
    row = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert code == 0 and row["valid"]
    assert _rotation_error(row["rvec"], pose.rotation) < 1e-3
    for key in ("tvec", "tilt", "ambiguous", "rvec_alt", "u_rvec", "u_tvec"):
        assert row[key] is not None
    code = main(["measure", str(path), "--bits", "6", "--period", "9", "--json", "--jobs", "1"])
    row = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert "rvec" not in row
    for bad in (["--focal-px", "0"], ["--focal-px", "nan"], ["--focal-px", "-5"],
                ["--principal", "1", "2"]):
        code = main(["measure", str(path), "--bits", "6", "--period", "9", *bad])
        err = capsys.readouterr().err
        assert code == 2 and err.count("\n") == 1, (bad, err)


@pytest.mark.parametrize("mirrored", [False, True])
def test_pose_from_rotation_and_translation_round_trip(mirrored):
    cam = Camera(2500.0)
    pose = TiltedPose(812.0, -33.0, 2.5, 0.7, -0.4, 0.3, mirrored)
    back = TiltedPose.from_rt(pose.rotation, pose.translation(cam), cam)
    for name in ("x", "y", "theta", "pixel_size", "tilt_x", "tilt_y"):
        assert getattr(back, name) == pytest.approx(getattr(pose, name), abs=1e-9)
    assert back.mirrored == mirrored
    tele = TiltedPose.from_rt(pose.rotation, pose.translation(Camera()), Camera(),
                              pixel_size=0.7)
    assert tele.x == pytest.approx(812.0) and tele.pixel_size == 0.7


def test_tilted_peaks_are_the_two_fundamentals():
    from phasepose import phase
    from phasepose.projective import find_tilted_peaks

    cam = Camera(2000.0)
    pose = TiltedPose(3000.0, 2500.0, 0.4, 0.9, 0.6, 0.2)
    shape = (256, 256)
    image = render(TARGET, pose, shape, camera=cam)
    peaks = find_tilted_peaks(phase.spectrum(phase.prepare(image)[0]), shape)
    # The lattice frequencies at the image centre: the rows of d(X, Y)/d(u, v) / period.
    c = 127.5
    x0, y0 = pose.to_target(c, c, shape, cam)
    xu, yu = pose.to_target(c + 1e-3, c, shape, cam)
    xv, yv = pose.to_target(c, c + 1e-3, shape, cam)
    truth = np.array([[xu - x0, xv - x0], [yu - y0, yv - y0]]) / 1e-3 / TARGET.period
    for f in (peaks.f1, peaks.f2):
        # Within a few bins: the perspective spreads each peak over the field's frequencies.
        assert min(np.linalg.norm(f - s * t) for t in truth for s in (1, -1)) < 4 / 256
    cross = peaks.f1[0] * peaks.f2[1] - peaks.f1[1] * peaks.f2[0]
    assert abs(cross) > 0.5 * np.linalg.norm(peaks.f1) ** 2  # two axes, not one twice


def test_pixel_noise_is_read_off_the_model_image():
    from phasepose.projective import pixel_noise

    cam = Camera(2000.0)
    pose = TiltedPose(800.0, 700.0, 0.6, 0.9, 0.35, -0.3)
    model = coverage(SMALL, pose, SHAPE, cam)
    for blur, noise in ((0.7, 30.0), (1.2, 5.0)):
        deg = Degradations(blur_sigma=blur, black=300.0, white=3500.0, bit_depth=12,
                           read_noise=noise)
        image = render(SMALL, pose, SHAPE, deg, seed=2, camera=cam)
        assert pixel_noise(image, model) == pytest.approx(noise, rel=0.08)
