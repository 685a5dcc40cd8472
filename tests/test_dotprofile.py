"""The profile step: known poses measured back, finer resolution on noisy frames, honest
uncertainty, and declining when the planes it is given are far off."""

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from phasepose import Pose, Target
from phasepose import dotprofile, stages
from phasepose.cli import main
from phasepose.detector import Detector
from phasepose.io import write_image
from phasepose.simulator import Degradations, render

TARGET = Target(bits=12, period=9.0, unit="µm")
#: The paper's nominal camera (experiments.common.NOMINAL).
NOMINAL = Degradations(black=0.0, white=3754.0, bit_depth=12, shot_noise=True, read_noise=1.0)


def error_px(m, pose):
    return max(abs(m.x - pose.x), abs(m.y - pose.y)) / pose.pixel_size


@pytest.mark.parametrize("size, ppp, theta, mirrored", [
    ((1024, 1024), 14.7, -0.62, True),
    ((768, 512), 8.9, 2.2, False),
    ((512, 512), 10.0, 0.0, False),   # aligned with the pixels at an integer period
    ((512, 512), 10.02, 0.0005, False),  # nearly so
    ((256, 256), 6.5, 0.9, False),
])
def test_noise_free_poses_measured_back(size, ppp, theta, mirrored):
    w, h = size
    pose = Pose(41234.5, 38765.25, theta, TARGET.period / ppp, mirrored)
    image = render(TARGET, pose, (h, w))
    m = Detector(TARGET, mirrored=mirrored, profile=True).measure(image)
    fast = Detector(TARGET, mirrored=mirrored, profile=True, refine=False).measure(image)
    assert m.valid and fast.valid
    fit = m.diagnostics["profile"]
    if abs(theta) < 1e-3 and abs(ppp - 10) < 0.1:
        # Ten phases a period: declined, the lobes' planes (and their
        # accuracy) kept.
        assert fit is None and fast.diagnostics["profile"] is None
        # (the lobes alone err by 3.9e-3 px on the aligned lattice)
        assert error_px(m, pose) < 3e-4 and error_px(fast, pose) < 1e-2
        return
    assert fit["bins"] in (32, 64) and fit["tiles"] == 2
    # Measured over 24 random poses: 2e-6 px at most, and 5e-5 px without
    # the model-based refinement (docs/ROBUSTNESS.md).
    assert error_px(m, pose) < 2e-5
    assert error_px(fast, pose) < 1e-4
    assert abs(math.remainder(m.theta - pose.theta, 2 * math.pi)) < 1e-6


def test_finer_resolution_and_honest_uncertainty_on_noisy_frames():
    pose = Pose(52345.6, 61234.5, 0.37, TARGET.period / 7.35, False)
    lobes, profile, u = [], [], []
    for seed in range(8):
        image = render(TARGET, pose, (512, 512), NOMINAL, seed=seed)
        a = Detector(TARGET, refine=False).measure(image)
        b = Detector(TARGET, refine=False, profile=True).measure(image)
        assert a.valid and b.valid
        lobes.append(((a.x - pose.x) / pose.pixel_size, (a.y - pose.y) / pose.pixel_size))
        profile.append(((b.x - pose.x) / pose.pixel_size, (b.y - pose.y) / pose.pixel_size))
        u.append(b.uncertainty.x / pose.pixel_size)
    sd_lobes = np.std(lobes, axis=0, ddof=1)
    sd_profile = np.std(profile, axis=0, ddof=1)
    # About 2.5 times finer (docs/ROBUSTNESS.md); 8 frames leave a wide margin.
    assert np.all(sd_profile < 0.75 * sd_lobes)
    # The stated uncertainty is the scatter, within what 8 frames can tell.
    assert 0.4 < np.median(u) / sd_profile.mean() < 2.5
    assert np.all(np.abs(np.mean(profile, axis=0)) < 5 * sd_profile + 2e-4)


def test_dark_dots():
    pose = Pose(33333.3, 44444.4, -1.1, TARGET.period / 12.0, False)
    image = 1.0 - render(TARGET, pose, (512, 512))
    m = Detector(TARGET, polarity="dark", profile=True).measure(image)
    assert m.valid and m.diagnostics["profile"] is not None
    assert error_px(m, pose) < 2e-5


def test_declines_planes_far_off():
    pose = Pose(41234.5, 38765.25, 0.3, TARGET.period / 11.0, False)
    image = render(TARGET, pose, (512, 512))
    det = Detector(TARGET, refine=False)
    m = det.measure(image, keep_steps=True)
    state = m.track_state
    planes = m.stages.phase.planes

    def profiled(planes):
        return stages.profile_planes(image, planes, state.frame, state.offsets, TARGET,
                                     radial=True)

    fine, fit = profiled(planes)
    assert fit is not None and np.max(np.abs(fit.correction[[0, 3]])) < 1e-3
    # A twentieth of a period off: far more than the lobes ever err, not a
    # correction the step makes.
    off = (replace(planes[0], c=planes[0].c + 2 * np.pi * 0.05), planes[1])
    assert profiled(off)[1] is None
    # Too few present dots (a corner of the image): declined.
    def present(n1, n2):
        return np.zeros(np.broadcast(n1, n2).shape, dtype=bool)
    assert dotprofile.fit_profile(image, planes, present) is None


def test_cli_measure_with_profile(tmp_path, capsys):
    pose = Pose(5000.0, 7000.0, 0.3, TARGET.period / 10.0, False)
    path = tmp_path / "a.tif"
    write_image(path, render(TARGET, pose, (512, 512), NOMINAL, seed=1).astype(np.uint16))
    code = main(["measure", str(path), "--bits", "12", "--period", "9", "--json", "--profile"])
    out = capsys.readouterr().out
    assert code == 0
    row = json.loads(out.strip())
    assert row["valid"] and abs(row["x"] - 5000) < 0.01 and abs(row["y"] - 7000) < 0.01


def test_occluded_dots_left_out_and_error_bounded():
    """Dots hidden by black discs (no brighter than their cell corners), and the
    dots within two cells of them, are left out of the profile."""
    camera = Degradations(black=0.0, white=3754.0, bit_depth=12, shot_noise=True,
                          read_noise=1.0, occlusion=0.3)
    pose = Pose(45678.9, 34567.8, 2.1, TARGET.period / 14.7, False)
    image = render(TARGET, pose, (1024, 1024), camera, seed=4)
    lobes = Detector(TARGET, refine=False).measure(image)
    m = Detector(TARGET, refine=False, profile=True).measure(image)
    assert lobes.valid and m.valid
    # 9.4e-5 px here, against 6.4e-4 for the lobes; on 16 poses at 20 to 40 %
    # occlusion, 2.4e-3 px at most (docs/ROBUSTNESS.md).
    assert m.diagnostics["profile"] is not None
    assert error_px(m, pose) < 1e-3
    assert abs(m.x - lobes.x) / pose.pixel_size < 0.02 * 14.7  # never beyond 0.02 period


@pytest.mark.parametrize("options, message", [
    ({"bins": 7}, "bins must be an even integer"),
    ({"tiles": 0}, "tiles must be an integer"),
    ({"iterations": 0}, "iterations must be a positive integer"),
])
def test_absurd_parameters_rejected(options, message):
    pose = Pose(41234.5, 38765.25, 0.3, TARGET.period / 11.0, False)
    image = render(TARGET, pose, (256, 256))
    m = Detector(TARGET, refine=False).measure(image, keep_steps=True)
    planes = m.stages.phase.planes
    with pytest.raises(ValueError, match=message):
        dotprofile.fit_profile(image, planes, lambda n1, n2: np.ones(np.broadcast(n1, n2).shape,
                                                                     dtype=bool), **options)


def test_real_image_with_the_cubic_model(real_image):
    """On the real image the free cubic polynomial fits the lens distortion (lobe phase
    residuals 0.025 rad against 0.24 with the radial term); the profile step then agrees
    with the lobes, and its chi-square says its noise model holds."""
    image, truth = real_image
    lobes = Detector(TARGET, refine=False, phase_model="cubic").measure(image)
    m = Detector(TARGET, refine=False, phase_model="cubic", profile=True).measure(image)
    assert lobes.valid and m.valid
    fit = m.diagnostics["profile"]
    assert fit is not None and 0.8 < fit["chi2"] < 1.3
    assert abs(m.x - lobes.x) < 0.05 and abs(m.y - lobes.y) < 0.05  # µm
    assert abs(m.x - truth["x"]) < 0.3 and abs(m.y - truth["y"]) < 0.3
    assert 0 < m.uncertainty.x < 0.01
