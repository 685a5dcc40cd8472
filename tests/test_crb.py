"""The Cramér-Rao bound of the simulator's image model (phasepose.crb)."""

import math

import numpy as np
import pytest

from phasepose import Pose, Target
from phasepose.crb import pose_crb
from phasepose.detector import Detector
from phasepose.model import coverage
from phasepose.simulator import Degradations, render

TARGET = Target(bits=12, period=9.0, unit="µm")
GENERIC = Pose(3001.3, 2702.9, 0.61, 9.0 / 8.3)


def test_fisher_of_translation_has_the_closed_form():
    """Dots of 4 px with their vertical edges through pixel centres and their
    horizontal edges on pixel boundaries: moving by dx px changes the two edge
    columns of every row of a dot by -+dx, so sum (dc/du)^2 is 8 per dot."""
    s = TARGET.period / 8.0
    pose = Pose(300 * TARGET.period + 4 * s, 300 * TARGET.period + 4.5 * s, 0.0, s)
    shape = (65, 65)
    c = coverage(TARGET, pose, shape)
    dots = c.sum() / 16.0
    assert dots == pytest.approx(round(dots), abs=1e-9) and dots > 20
    d = Degradations(black=10, white=1010, bit_depth=12, read_noise=5.0)
    b = pose_crb(TARGET, pose, shape, d, nuisance=())
    expected = 1000.0**2 / (5.0**2 + 1 / 12) * 8 * dots / s**2
    assert b.fisher[0, 0] == pytest.approx(expected, rel=1e-9)
    assert b.parameters == ("x", "y", "theta")


def test_bound_does_not_depend_on_the_step():
    d = Degradations(black=0, white=3754, bit_depth=12, shot_noise=True, read_noise=1.0)
    a = pose_crb(TARGET, GENERIC, (96, 128), d)
    b = pose_crb(TARGET, GENERIC, (96, 128), d, step_px=2.5e-4)
    for name in ("x_px", "y_px", "theta"):
        assert getattr(b, name) == pytest.approx(getattr(a, name), rel=1e-4)


def test_bound_scales_with_the_noise_and_grows_with_nuisances():
    lo = Degradations(black=0, white=1000, bit_depth=16, read_noise=10.0)
    hi = Degradations(black=0, white=1000, bit_depth=16, read_noise=20.0)
    a = pose_crb(TARGET, GENERIC, (80, 80), lo)
    b = pose_crb(TARGET, GENERIC, (80, 80), hi)
    assert b.x_px / a.x_px == pytest.approx(2.0, rel=1e-3)
    known = pose_crb(TARGET, GENERIC, (80, 80), lo, nuisance=())
    assert known.x_px <= a.x_px and known.theta <= a.theta
    assert a.bound("pixel_size") > 0 and a.x == pytest.approx(a.x_px * GENERIC.pixel_size)
    with pytest.raises(ValueError, match="not one of"):
        known.bound("white")


def test_shot_noise_makes_low_light_worse_than_its_contrast_alone():
    nominal = Degradations(black=0, white=3754, bit_depth=12, shot_noise=True, read_noise=1.0)
    low = Degradations(black=70, white=90, bit_depth=12, shot_noise=True, read_noise=1.0)
    a = pose_crb(TARGET, GENERIC, (96, 96), nominal)
    b = pose_crb(TARGET, GENERIC, (96, 96), low)
    # Contrast 188 times lower, noise ~5 times lower: the bound is tens of times worse.
    assert 20 < b.x_px / a.x_px < 100


def test_the_detector_does_not_beat_the_bound():
    """The bound is a floor: over repeated noisy frames the detector's spread is
    not (much, given 20 frames) below it."""
    pose = Pose(20001.1, 30002.7, -0.4, 9.0 / 7.0)
    d = Degradations(black=100, white=600, bit_depth=12, read_noise=60.0)
    det = Detector(TARGET)
    xs, ts = [], []
    for seed in range(20):
        m = det.measure(render(TARGET, pose, (256, 256), d, seed=seed))
        assert m.valid
        xs.append((m.x - pose.x) / pose.pixel_size)
        ts.append(m.theta)
    b = pose_crb(TARGET, pose, (256, 256), d)
    assert np.std(xs, ddof=1) > 0.6 * b.x_px
    assert np.std(ts, ddof=1) > 0.6 * b.theta


@pytest.mark.parametrize("kwargs, match", [
    (dict(blur_sigma=1.0), "blur_sigma"),
    (dict(occlusion=0.2), "occlusion"),
    (dict(illumination=0.3), "illumination"),
])
def test_degradations_outside_the_model_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        pose_crb(TARGET, GENERIC, (64, 64), Degradations(read_noise=1.0, **kwargs))


def test_bad_arguments():
    d = Degradations(read_noise=1.0)
    with pytest.raises(ValueError, match="nuisance"):
        pose_crb(TARGET, GENERIC, (64, 64), d, nuisance=("gain",))
    with pytest.raises(ValueError, match="step_px"):
        pose_crb(TARGET, GENERIC, (64, 64), d, step_px=0.0)
    with pytest.raises(ValueError, match="Degradations"):
        pose_crb(TARGET, GENERIC, (64, 64), None)
    assert math.isfinite(pose_crb(TARGET, GENERIC, (64, 64), d).x_px)
