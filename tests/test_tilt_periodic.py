"""Tilted views of plain periodic targets (SPEC sections 6 and 7): the relative 6-DoF
pose, rotations modulo a quarter turn about the normal and positions modulo a period."""

import json
import math

import numpy as np
import pytest

from phasepose import Detector, Pose
from phasepose.camera import Camera, TiltedPose, rotation_from_rvec
from phasepose.cli import main
from phasepose.io import write_image
from phasepose.periodic import PeriodicTarget
from phasepose.simulator import Degradations, render

PERIOD = 9.0
GRID = PeriodicTarget(PERIOD, n_rows=400, n_cols=400)
SHAPE = (256, 288)


def _rz(k):
    c, s = round(math.cos(k * math.pi / 2)), round(math.sin(k * math.pi / 2))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _angle(rot_a, rot_b):
    return math.acos(max(-1.0, min(1.0, (np.trace(rot_a.T @ rot_b) - 1) / 2)))


def lattice_rotation_error(rvec, rot):
    """Rotation error modulo the lattice's quarter turns, and those turns ``k``."""
    errs = [_angle(rotation_from_rvec(rvec), rot @ _rz(k)) for k in range(4)]
    k = int(np.argmin(errs))
    return errs[k], k


def node_error(tvec, pose, cam, keep=slice(0, 3)):
    """tvec against the lattice node nearest to it: the relative error."""
    rot, t = pose.rotation, pose.translation(cam)
    n, *_ = np.linalg.lstsq(rot[keep, :2], (np.array(tvec) - t)[keep], rcond=None)
    node = t + rot[:, :2] @ (np.rint(n / PERIOD) * PERIOD)
    return np.linalg.norm((np.array(tvec) - node)[keep]) / np.linalg.norm(node[keep])


def check_position(m, pose, k, tol):
    """x, y in [0, period) and, in the measurement's axes, the truth modulo a period."""
    assert 0.0 <= m.x < PERIOD and 0.0 <= m.y < PERIOD
    truth = _rz(k)[:2, :2].T @ [pose.x, pose.y]
    assert abs(math.remainder(m.x - truth[0], PERIOD)) < tol
    assert abs(math.remainder(m.y - truth[1], PERIOD)) < tol


@pytest.mark.parametrize("focal, a, b, theta, mirrored", [
    (1500.0, 0.45, -0.25, 0.6, False),
    (3000.0, -0.2, 0.5, 2.0, True),
])
def test_tilted_periodic_view_measured_back(focal, a, b, theta, mirrored):
    cam = Camera(focal)
    pose = TiltedPose(800.3, 700.9, theta, 0.9, a, b, mirrored)
    m = Detector(GRID, mirrored=mirrored, camera=cam).measure(render(GRID, pose, SHAPE,
                                                                     camera=cam))
    assert m.valid, m.reason
    assert m.absolute is False and not m.ambiguous
    err, k = lattice_rotation_error(m.rvec, pose.rotation)
    assert err < 1e-3
    assert lattice_rotation_error(m.rvec_alt, pose.rotation)[0] > 0.3
    # tvec is the camera-frame position of the lattice node at (x, y) = (0, 0) of the
    # measurement: a node of the true lattice.
    assert node_error(m.tvec, pose, cam) < 1e-3
    check_position(m, pose, k, 0.05 * PERIOD)
    assert abs(m.tilt - pose.tilt) < 1e-3
    # theta is the angle of the measurement's x axis at the principal point: the
    # true one, turned by k quarter turns, and in (-pi/4, pi/4] up to the skew.
    turned = TiltedPose.from_rt(pose.rotation @ _rz(k), pose.translation(cam), cam)
    assert abs(m.theta - turned.spec_pose(cam)[0]) < 1e-4
    assert abs(m.theta) < math.pi / 4 + 0.1
    assert all(u > 0 for u in m.u_rvec + m.u_tvec)
    d = m.to_dict()
    assert d["absolute"] is False and d["tvec"][2] == pytest.approx(m.tvec[2])


def test_telecentric_periodic_view_is_ambiguous_with_one_solution_right():
    cam = Camera(math.inf)
    pose = TiltedPose(800.3, 700.9, -2.2, 0.9, 0.3, 0.35)
    m = Detector(GRID, camera=cam).measure(render(GRID, pose, SHAPE, camera=cam))
    assert m.valid, m.reason
    assert m.ambiguous and math.isnan(m.tvec[2])
    assert abs(m.tilt - pose.tilt) < 3e-3
    errors = sorted(lattice_rotation_error(r, pose.rotation)[0] for r in (m.rvec, m.rvec_alt))
    assert errors[0] < 1e-3 < 0.3 < errors[1]
    assert node_error(m.tvec if lattice_rotation_error(m.rvec, pose.rotation)[0] < 1e-3
                      else m.tvec_alt, pose, cam, keep=slice(0, 2)) < 1e-3


def test_fronto_parallel_periodic_view_with_a_camera_is_the_planar_pose():
    pose = Pose(800.3, 700.9, 0.3, 0.9)
    image = render(GRID, pose, SHAPE)
    plain = Detector(GRID).measure(image)
    m = Detector(GRID, camera=Camera(2500.0)).measure(image)
    assert plain.valid and m.valid, m.reason
    assert plain.rvec is None and m.tilt < 3e-3
    assert abs(math.remainder(m.x - plain.x, PERIOD)) < 0.01
    assert abs(math.remainder(m.y - plain.y, PERIOD)) < 0.01
    assert abs(m.theta - plain.theta) < 1e-4


@pytest.mark.parametrize("coded", [False, True])
def test_noisy_tilted_frames_scatter_as_their_uncertainty(coded):
    # 12 noisy frames of one tilted pose: the stated uncertainties of rvec and tvec
    # against the scatter, per component.  The benchmark's 50 frames hold them within
    # 30 % (docs/TILT.md); with 12 a standard deviation is itself known to about 21 %,
    # so the band is wider here.
    from phasepose import Target

    target = Target(bits=6, period=PERIOD) if coded else GRID
    cam = Camera(2500.0)
    pose = TiltedPose(800.3, 700.9, 0.4, 0.9, 0.3, -0.25)
    deg = Degradations(blur_sigma=0.5, black=200.0, white=3800.0, bit_depth=12,
                       read_noise=72.0)  # 2 % of the contrast
    det = Detector(target, camera=cam)
    rows = []
    for seed in range(12):
        m = det.measure(render(target, pose, SHAPE, deg, seed=seed, camera=cam))
        assert m.valid, m.reason
        rows.append((m.rvec, m.tvec, m.u_rvec, m.u_tvec))
    rv, tv, urv, utv = (np.array(c) for c in zip(*rows, strict=True))
    ratio = np.concatenate([np.sqrt(np.mean(urv**2, 0)) / np.std(rv, 0, ddof=1),
                            np.sqrt(np.mean(utv**2, 0)) / np.std(tv, 0, ddof=1)])
    assert np.all((ratio > 0.5) & (ratio < 2.0)), ratio


def test_measure_command_periodic_with_a_focal_length(tmp_path, capsys):
    out = tmp_path / "p.png"
    args = ["--periodic", "--period", "9", "--rows", "400", "--cols", "400"]
    assert main(["render", *args, "--x", "800.3", "--y", "700.9", "--theta", "0.6",
                 "--pixel-size", "0.9", "--size", "288x256", "--focal-px", "2000",
                 "--tilt-x", "0.35", "--tilt-y", "-0.3", "-o", str(out)]) == 0
    truth = json.loads(out.with_suffix(".json").read_text(encoding="utf-8"))
    assert "PeriodicPattern" in truth["target"] and truth["tilt"] > 0.4
    capsys.readouterr()
    assert main(["measure", str(out), "--periodic", "--period", "9", "--focal-px", "2000",
                 "--json"]) == 0
    row = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert row["valid"] and row["absolute"] is False
    pose = TiltedPose(800.3, 700.9, 0.6, 0.9, 0.35, -0.3)
    assert lattice_rotation_error(row["rvec"], pose.rotation)[0] < 1e-3
    assert abs(row["tilt"] - pose.tilt) < 1e-3 and row["ambiguous"] is False
    # Bad input, with a camera too: one line on stderr, exit 2.
    grid, coded = tmp_path / "g.json", tmp_path / "c.json"
    assert main(["generate", "--periodic", "--period", "9", "-o", str(grid)]) == 0
    assert main(["generate", "--bits", "5", "--period", "9", "-o", str(coded)]) == 0
    capsys.readouterr()
    for argv, message in (
            (["--periodic", "--period", "9", "--focal-px", "0"], "focal length"),
            (["--periodic", "--period", "9", "--focal-px", "-2000"], "focal length"),
            (["--periodic", "--period", "9", "--focal-px", "nan"], "focal length"),
            (["--target", str(grid), "--focal-px", "2000"], "add --periodic"),
            (["--target", str(coded), "--periodic", "--focal-px", "2000"], "drop --periodic"),
            (["--periodic", "--bits", "6", "--period", "9", "--focal-px", "2000"], "no code"),
            (["--periodic", "--period", "9", "--focal-px", "2000", "--profile"], "profile")):
        assert main(["measure", str(out), *argv]) == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err, (argv, err)


def test_a_camera_refuses_the_profile_fit():
    for target in (GRID, PeriodicTarget(PERIOD)):
        with pytest.raises(ValueError, match="profile"):
            Detector(target, camera=Camera(2000.0), profile=True)
    from phasepose import Target

    with pytest.raises(ValueError, match="profile"):
        Detector(Target(bits=6, period=9.0), camera=Camera(math.inf), profile=True)


def test_written_tilted_periodic_frame_measures(tmp_path):
    cam = Camera(2200.0)
    pose = TiltedPose(512.5, 377.25, -0.5, 0.9, -0.3, 0.2, True)
    write_image(tmp_path / "f.png", render(GRID, pose, SHAPE, Degradations(bit_depth=16),
                                           camera=cam))
    from phasepose import read_image

    m = Detector(GRID, mirrored=True, camera=cam).measure(read_image(tmp_path / "f.png"))
    assert m.valid, m.reason
    err, k = lattice_rotation_error(m.rvec, pose.rotation)
    assert err < 1e-3
    check_position(m, pose, k, 0.01 * PERIOD)
