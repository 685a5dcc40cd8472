"""Tracking a stream of frames, and measuring many images in parallel."""

import math

import numpy as np
import pytest

from phasepose import Detector, Pose, Target
from phasepose.parallel import MeasurementPool, measure_many
from phasepose.simulator import Degradations, render

TARGET = Target(bits=12, period=9.0)
CAMERA = Degradations(black=200, white=3000, bit_depth=12, read_noise=5.0)


def moving(n, step_periods, size=512, start=(40000.0, 30000.0, 0.5)):
    x0, y0, t0 = start
    poses = [Pose(x0 + step_periods * 9.0 * i, y0 - 0.6 * step_periods * 9.0 * i,
                  t0 + 2e-4 * i, 0.9) for i in range(n)]
    return poses, [render(TARGET, p, (size, size), CAMERA, seed=i) for i, p in enumerate(poses)]


@pytest.mark.parametrize("refine, profile", [(False, False), (True, False), (False, True)])
def test_track_matches_cold_measurements(refine, profile):
    det = Detector(TARGET, refine=refine, profile=profile)
    poses, frames = moving(8, 0.11)
    prev = None
    for i, (p, img) in enumerate(zip(poses, frames)):
        m = det.track(img, prev)
        cold = det.measure(img)
        assert m.valid and cold.valid
        assert m.tracked == (i > 0)
        # Same result as a cold measurement to 1e-4 pixel.
        assert abs(m.x - cold.x) / p.pixel_size < 1e-4
        assert abs(m.y - cold.y) / p.pixel_size < 1e-4
        # theta: within 5e-6 rad (the bias correction is carried from the previous frame)
        assert abs(math.remainder(m.theta - cold.theta, 2 * math.pi)) < 5e-6
        # And right.
        assert abs(m.x - p.x) < 0.01 and abs(m.y - p.y) < 0.01
        prev = m


def test_track_falls_back_on_a_large_step():
    det = Detector(TARGET, refine=False)
    poses, frames = moving(2, 0.4)  # 0.4 period between frames: beyond max_step
    first = det.measure(frames[0])
    m = det.track(frames[1], first)
    assert m.valid and not m.tracked
    assert abs(m.x - poses[1].x) < 0.01


def test_track_needs_a_valid_previous_frame():
    det = Detector(TARGET, refine=False)
    _, frames = moving(1, 0.0)
    blank = det.measure(np.zeros((512, 512)))
    m = det.track(frames[0], blank)
    assert m.valid and not m.tracked
    with pytest.raises(ValueError, match="max_step"):
        Detector(TARGET, max_step=0.7)


def test_measure_many_in_two_processes_matches_one():
    det = Detector(TARGET, refine=False)
    _, frames = moving(4, 0.3, size=384)
    serial = measure_many(det, frames, jobs=1)
    with MeasurementPool(det, jobs=2) as pool:
        parallel = list(pool.map(frames))
    assert [m.x for m in serial] == [m.x for m in parallel]
    assert all(m.valid for m in parallel)
    with pytest.raises(ValueError, match="jobs"):
        MeasurementPool(det, jobs=0)
