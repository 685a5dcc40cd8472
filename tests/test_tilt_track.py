"""Tracking a tilted view (SPEC section 6): ``Detector.track`` with a camera refits the
previous frame's projective model, within the bounds of the planes' tracking."""

import math

import numpy as np
import pytest

from phasepose import Detector, Target
from phasepose.camera import Camera, TiltedPose, rotation_from_rvec
from phasepose.periodic import PeriodicTarget
from phasepose.simulator import Degradations, render

TARGET = Target(bits=6, period=9.0)
SHAPE = (256, 288)
NOISY = Degradations(blur_sigma=0.5, black=200.0, white=3800.0, bit_depth=12,
                     read_noise=18.0)  # 0.5 % of the contrast


def _angle(rv1, rv2):
    rel = rotation_from_rvec(rv1).T @ rotation_from_rvec(rv2)
    return math.acos(max(-1.0, min(1.0, (np.trace(rel) - 1) / 2)))


def _pose(k):
    """Frame ``k`` of a slow sequence: 0.09 period and 2 mrad of tilt a frame."""
    return TiltedPose(800.0 + 0.8 * k, 700.0 - 0.5 * k, 0.6 + 0.002 * k, 0.9,
                      0.35 + 0.002 * k, -0.3 - 0.001 * k)


# Tolerances (unit, rad, of the distance) between a tracked frame and its full measurement,
# at 0.5 % noise.  Measured: pinhole up to 4e-5 unit, 2e-6 rad and 3e-6 of the
# distance; telecentric (whose lobes are filtered from the previous frame's frequencies,
# not the spectral peaks) up to 2e-4 unit, 0.7 of the stated u(x), and 1.4e-5 rad.
@pytest.mark.parametrize("focal, tol_xy, tol_rot", [(2000.0, 1e-4, 1e-5),
                                                    (math.inf, 5e-4, 3e-5)])
def test_slow_tilted_sequence_tracked_as_measured(focal, tol_xy, tol_rot):
    cam = Camera(focal)
    det = Detector(TARGET, camera=cam)
    prev = None
    for k in range(5):
        pose = _pose(k)
        image = render(TARGET, pose, SHAPE, NOISY, seed=k, camera=cam)
        m = det.track(image, prev)
        full = det.measure(image)
        assert m.valid and full.valid, (m.reason, full.reason)
        assert m.tracked == (k > 0)
        assert abs(m.x - full.x) < tol_xy and abs(m.y - full.y) < tol_xy
        assert _angle(m.rvec, full.rvec) < tol_rot
        assert abs(m.tilt - full.tilt) < tol_rot
        assert m.ambiguous == full.ambiguous == (not math.isfinite(focal))
        if math.isfinite(focal):
            dist = np.linalg.norm(full.tvec)
            assert np.linalg.norm(np.subtract(m.tvec, full.tvec)) < 1e-5 * dist
        else:  # both completions of the same fit
            assert _angle(m.rvec_alt, full.rvec_alt) < tol_rot
        np.testing.assert_allclose(m.u_rvec, full.u_rvec, rtol=0.1)
        assert abs(m.x - pose.x) < 0.01 and abs(m.y - pose.y) < 0.01
        prev = m


def test_a_jump_is_not_carried_over():
    cam = Camera(2000.0)
    det = Detector(TARGET, camera=cam)
    first = det.measure(render(TARGET, _pose(0), SHAPE, camera=cam))
    # 0.4 period along x: more than the quarter-period bound, measured in full, right.
    moved = TiltedPose(800.0 + 0.4 * 9.0, 700.0, 0.6, 0.9, 0.35, -0.3)
    m = det.track(render(TARGET, moved, SHAPE, camera=cam), first)
    assert m.valid and not m.tracked
    assert abs(m.x - moved.x) < 0.01 and abs(m.y - moved.y) < 0.01
    # A rotation of 0.03 rad: the lattice frequency moves by more than its bound.
    turned = TiltedPose(800.0, 700.0, 0.63, 0.9, 0.35, -0.3)
    m = det.track(render(TARGET, turned, SHAPE, camera=cam), first)
    assert m.valid and not m.tracked
    assert _angle(m.rvec, turned.rvec) < 1e-3
    # A small step is carried.
    small = TiltedPose(800.5, 700.2, 0.6, 0.9, 0.35, -0.3)
    m = det.track(render(TARGET, small, SHAPE, camera=cam), first)
    assert m.valid and m.tracked and abs(m.x - 800.5) < 0.01


def test_tracking_falls_back_without_a_usable_previous_frame():
    cam = Camera(2000.0)
    det = Detector(TARGET, camera=cam)
    image = render(TARGET, _pose(0), SHAPE, camera=cam)
    assert not det.track(image, None).tracked
    other = det.measure(render(TARGET, _pose(0), (240, 288), camera=cam))
    assert other.valid and not det.track(image, other).tracked  # another size
    blank = det.measure(np.zeros(SHAPE))
    assert not blank.valid and not det.track(image, blank).tracked
    # A measurement without a camera gives no projective state: measured in full.
    flat = Detector(TARGET).measure(image)
    m = det.track(image, flat)
    assert m.valid and not m.tracked and m.rvec is not None
    # A periodic target keeps no code to carry: always measured in full.
    grid = PeriodicTarget(9.0, n_rows=400, n_cols=400)
    gdet = Detector(grid, camera=cam)
    gimage = render(grid, _pose(0), SHAPE, camera=cam)
    g0 = gdet.measure(gimage)
    assert g0.valid and not gdet.track(gimage, g0).tracked


def test_stack_with_a_camera_tracks_and_agrees():
    cam = Camera(2000.0)
    det = Detector(TARGET, camera=cam)
    frames = [render(TARGET, _pose(k), SHAPE, camera=cam) for k in range(4)]
    stacked = list(det.measure_stack(frames))
    assert all(m.valid for m in stacked)
    for m, image in zip(stacked, frames, strict=True):
        full = det.measure(image)
        assert abs(m.x - full.x) < 1e-4 and _angle(m.rvec, full.rvec) < 1e-5


def test_a_pickled_tilted_measurement_is_tracked_from():
    # Campaign workers send measurements back pickled; the tracker tracks from them.
    import pickle

    cam = Camera(2000.0)
    det = Detector(TARGET, camera=cam)
    first = pickle.loads(pickle.dumps(det.measure(render(TARGET, _pose(0), SHAPE, camera=cam))))
    m = det.track(render(TARGET, _pose(1), SHAPE, camera=cam), first)
    assert m.valid and m.tracked
    assert abs(m.x - _pose(1).x) < 0.01 and _angle(m.rvec, _pose(1).rvec) < 1e-3
