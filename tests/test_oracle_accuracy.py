"""The default mode's accuracy against an oracle that does not share the forward model.

The detector's default mode refines its pose with an exact rendering of the
target (``phasepose.model.coverage``), and the simulator renders test images
with the same function: a round trip through both cannot see an error of the
model itself (a model shifted by 0.05 px, turned by 2e-4 rad or scaled by
1e-3 still passes it).  Here images come from ``tests/oracle.py``, a
brute-force supersampled renderer written from the SPEC alone.

Measured (``python -m pytest -q tests/test_oracle_accuracy.py``, 16 x 16 points
per pixel, 12-bit target, 6 to 7.5 pixels per period, 256 to 320 pixels):

* oracle against ``coverage``, per pixel: RMS 5.6e-4 to 2.2e-3, worst 0.017
  (the midpoint rule's error; largest where the dot edges run near 45
  degrees); a model shifted by 0.05 px differs from the oracle by an RMS of
  0.010 to 0.015;
* default-mode error on the oracle images of ``POSES``: worst 4.0e-5 px in
  x and y, 4.8e-7 rad, 8.8e-7 in relative pixel size (7.8e-5 px, 6.8e-7 rad,
  4.3e-7 at 32 x 32 points: the oracle's error beats with the lattice and
  does not fall with the points, see ``oracle.oracle_image``); on ``coverage``
  images of the same poses 5.7e-6 px, 1.9e-7 rad, 3.4e-7; the fast mode
  (``refine=False``) errs by up to 5.9e-4 px, 3.0e-5 rad and 2.1e-5.

Hence the bounds below, 2.5 to 10 times the oracle's worst, and 40 to 250
times below the model errors the tests must catch.
"""

import dataclasses
import math
import sys

import numpy as np
import pytest

import phasepose.model
import phasepose.simulator
from phasepose import Detector, Pose, Target
from phasepose.model import coverage

from oracle import oracle_image

TARGET = Target(bits=12, period=9.0, unit="µm")
SAMPLES = 16

#: Bounds of the default mode's error on oracle images (see the module docstring).
XY_PX = 2e-4
THETA_RAD = 5e-6
SCALE_REL = 5e-6

#: The model errors that a test of the default mode must not let through.
MODEL_SHIFT_PX = 0.05
MODEL_TURN_RAD = 2e-4
MODEL_SCALE = 1e-3

# Poses: both handednesses, square and non-square images, 40 to 45 periods
# across the smaller side (the most bias for the refinement to remove).
POSES = [
    ((256, 256), Pose(48213.37, 70152.81, 2.2461, 9.0 / 6.94, False)),
    ((256, 320), Pose(91020.55, 13876.02, -0.8137, 9.0 / 6.45, True)),
    ((288, 256), Pose(23567.91, 55549.26, 0.3120, 9.0 / 6.32, True)),
    ((256, 256), Pose(64480.13, 38001.77, -2.9710, 9.0 / 6.05, False)),
]


def render_oracle(pose: Pose, shape, samples: int = SAMPLES) -> np.ndarray:
    return oracle_image(TARGET.bits, TARGET.period, TARGET.dot_size, x=pose.x, y=pose.y,
                        theta=pose.theta, s=pose.pixel_size, mirrored=pose.mirrored,
                        shape=shape, samples=samples)


def pose_errors(m, pose: Pose):
    """Errors of a measurement: x, y in pixels, theta in rad, pixel size relative."""
    assert m.valid, m.reason
    s = pose.pixel_size
    return ((m.x - pose.x) / s, (m.y - pose.y) / s,
            math.remainder(m.theta - pose.theta, 2 * math.pi), m.pixel_size / s - 1)


def within_bounds(errors) -> bool:
    ex, ey, et, es = errors
    return abs(ex) < XY_PX and abs(ey) < XY_PX and abs(et) < THETA_RAD and abs(es) < SCALE_REL


def moved(pose: Pose, *, shift_px=0.0, turn=0.0, scale=0.0) -> Pose:
    """The pose moved by ``shift_px`` pixels along the image diagonal, turned, scaled."""
    d = shift_px * pose.pixel_size / math.sqrt(2)
    return Pose(pose.x + d, pose.y + d, pose.theta + turn, pose.pixel_size * (1 + scale),
                pose.mirrored)


@pytest.fixture(scope="module")
def oracle_images():
    return [render_oracle(pose, shape) for shape, pose in POSES]


# -- the oracle itself ------------------------------------------------------------------
def check_against_coverage(got, pose, shape):
    err = got - coverage(TARGET, pose, shape)
    rms = np.sqrt(np.mean(err**2))
    # The midpoint rule at 16 x 16: measured RMS 5.6e-4 to 2.2e-3, worst 0.017.
    assert rms < 3e-3 and np.abs(err).max() < 0.03, (rms, np.abs(err).max())
    # Both see the same dots: a model off by the smallest error the accuracy
    # tests must catch differs from the oracle by far more (6 to 16 times).
    off = coverage(TARGET, moved(pose, shift_px=MODEL_SHIFT_PX), shape) - got
    assert np.sqrt(np.mean(off**2)) > 4 * rms


@pytest.mark.parametrize("shape, pose", [
    ((96, 128), Pose(31000.3, 42000.7, 0.7, 9.0 / 6.3, False)),
    ((128, 96), Pose(31000.3, 42000.7, 0.7, 9.0 / 6.3, True)),
    ((64, 80), Pose(5.0, 3.0, -1.3, 9.0 / 8.0, False)),     # the target's top-left corner
])
def test_oracle_agrees_with_the_exact_coverage(shape, pose):
    check_against_coverage(render_oracle(pose, shape), pose, shape)


def test_oracle_images_of_the_accuracy_poses_agree_with_the_coverage(oracle_images):
    for (shape, pose), image in zip(POSES, oracle_images, strict=True):
        check_against_coverage(image, pose, shape)


def test_oracle_converges_to_the_exact_coverage():
    """From 8 x 8 to 32 x 32 points the error falls by more than 5 (measured 6.3 to 13
    on three poses; an error of the first order in 1 / N would fall by 4, a model
    error not at all): the oracle converges to the exact coverage, not near it."""
    shape, pose = (48, 64), Pose(77777.7, 12345.6, 1.9, 9.0 / 7.1, True)
    exact = coverage(TARGET, pose, shape)
    rms = [np.sqrt(np.mean((render_oracle(pose, shape, n) - exact) ** 2)) for n in (8, 16, 32)]
    assert rms[0] > rms[1] > rms[2] and rms[2] < rms[0] / 5, rms


# -- the default mode against the oracle ------------------------------------------------
@pytest.mark.parametrize("k", range(len(POSES)))
def test_default_mode_is_accurate_on_oracle_images(k, oracle_images):
    shape, pose = POSES[k]
    m = Detector(TARGET, mirrored=pose.mirrored).measure(oracle_images[k])
    errors = pose_errors(m, pose)
    assert within_bounds(errors), f"{pose}: errors {errors}"


def test_the_bounds_need_the_refinement(oracle_images):
    """The fast mode misses the bounds on some of these poses: they check the
    default mode's bias correction, not only the phase step."""
    outside = 0
    for (_, pose), image in zip(POSES, oracle_images, strict=True):
        m = Detector(TARGET, mirrored=pose.mirrored, refine=False).measure(image)
        outside += not within_bounds(pose_errors(m, pose))
    assert outside >= len(POSES) // 2


@pytest.mark.parametrize("error", [dict(shift_px=MODEL_SHIFT_PX), dict(turn=MODEL_TURN_RAD),
                                   dict(scale=MODEL_SCALE)])
def test_the_bounds_catch_a_pose_error_of_that_size(error):
    """An oracle image of a pose off by a model error's size measures outside the bounds."""
    shape, pose = POSES[0]
    image = render_oracle(moved(pose, **error), shape)
    m = Detector(TARGET, mirrored=pose.mirrored).measure(image)
    assert not within_bounds(pose_errors(m, pose))


def _patch_forward_model(monkeypatch, wrong):
    """Make ``phasepose.model.coverage`` be ``wrong(exact, target, pose, shape)``,
    wherever phasepose holds it (the simulator and the detector alike)."""
    exact = coverage

    def patched(target, pose, shape):
        return wrong(exact, target, pose, shape)

    held = 0
    for name, module in list(sys.modules.items()):
        if name == "phasepose" or name.startswith("phasepose."):
            for attr, value in list(vars(module).items()):
                if value is exact:  # under any name
                    monkeypatch.setattr(module, attr, patched)
                    held += 1
    assert phasepose.model.coverage is patched and held >= 2


@pytest.mark.parametrize("error", [dict(shift_px=MODEL_SHIFT_PX), dict(turn=MODEL_TURN_RAD),
                                   dict(scale=MODEL_SCALE)])
def test_a_wrong_forward_model_fails_the_oracle_test(error, oracle_images, monkeypatch):
    """With the forward model off by a model error, a round trip through the
    simulator stays within the bounds, blind to it, while the oracle's image
    measures outside them: the accuracy test above would fail."""
    shape, pose = POSES[0]
    _patch_forward_model(monkeypatch, lambda exact, t, p, sh: exact(t, moved(p, **error), sh))
    det = Detector(TARGET, mirrored=pose.mirrored)
    simulated = phasepose.simulator.render(TARGET, pose, shape)
    assert within_bounds(pose_errors(det.measure(simulated), pose))
    assert not within_bounds(pose_errors(det.measure(oracle_images[0]), pose))


# -- other targets: depth, period and dot size ----------------------------------------
# Measured on these: worst 1.8e-5 px, 4.5e-7 rad, 1.3e-6 (dot sides 2 to 3 mm, 10 bits).
OTHER = [(Target(bits=10, period=5.0, unit="mm", dot_size=2.0),
          Pose(3001.7, 2422.9, 1.1, 5.0 / 6.6, False), 2.25),
         (Target(bits=10, period=5.0, unit="mm", dot_size=3.0),
          Pose(1234.5, 4321.2, -0.5, 5.0 / 7.0, True), 2.75)]
OTHER_SHAPE = (256, 240)


@pytest.fixture(scope="module")
def other_images():
    return [oracle_image(t.bits, t.period, t.dot_size, x=p.x, y=p.y, theta=p.theta,
                         s=p.pixel_size, mirrored=p.mirrored, shape=OTHER_SHAPE, samples=SAMPLES)
            for t, p, _ in OTHER]


@pytest.mark.parametrize("k", range(len(OTHER)))
def test_default_mode_is_accurate_for_other_dot_sizes(k, other_images):
    target, pose, _ = OTHER[k]
    m = Detector(target, mirrored=pose.mirrored).measure(other_images[k])
    errors = pose_errors(m, pose)
    assert within_bounds(errors), f"{target.dot_size} mm dots: errors {errors}"


@pytest.mark.parametrize("k", range(len(OTHER)))
def test_a_forward_model_with_the_wrong_dot_size_fails_the_oracle_test(k, other_images,
                                                                      monkeypatch):
    """Dots drawn 8 to 12 % too large or too small by the model: the oracle's
    image measures outside the bounds (measured 3.3e-4 to 4.9e-4 px)."""
    target, pose, wrong_side = OTHER[k]
    _patch_forward_model(monkeypatch, lambda exact, t, p, sh: exact(
        dataclasses.replace(t, dot_size=wrong_side), p, sh))
    m = Detector(target, mirrored=pose.mirrored).measure(other_images[k])
    assert not within_bounds(pose_errors(m, pose))
