"""The bias refinement from the model's spectrum at the lobes' bins (phasepose.bias)."""

import math

import numpy as np
import pytest

from phasepose import Detector, Pose, Target, phase, stages
from phasepose.bias import model_box
from phasepose.model import coverage
from phasepose.simulator import render

TARGET = Target(bits=12, period=9.0)


def _weighted_error(pose, shape, polarity=1):
    """Largest error of model_box against the rendered model's spectrum over a
    lobe's box, weighted by the lobe's Gaussian filter, relative to the box's peak."""
    cov = coverage(TARGET, pose, shape)
    if polarity < 0:
        cov = 1.0 - cov
    spec = np.fft.rfft2(phase.prepare(cov)[0].astype(np.float64))
    ppp = TARGET.period / pose.pixel_size
    turn = math.pi / 2 if pose.mirrored else 0.0
    f = np.array([math.cos(pose.theta + turn), math.sin(pose.theta + turn)]) / ppp
    sigma = 0.35 * math.hypot(*f) / 3
    box = phase.lobe_box(shape, f, sigma, 3.5)
    ref = phase._box_values(spec, box)
    got = model_box(TARGET, pose, box, polarity=polarity)
    h, w = shape
    gauss = np.exp(-((box.vs / h - box.f[1]) ** 2) / (2 * sigma**2))[:, None] \
        * np.exp(-((box.us / w - box.f[0]) ** 2) / (2 * sigma**2))[None, :]
    return float((np.abs(got - ref) * gauss).max() / np.abs(ref).max())


@pytest.mark.parametrize("shape, ppp, theta, mirrored, polarity", [
    ((256, 256), 6.0, 0.3, False, 1),
    ((300, 512), 7.3, -2.0, True, 1),
    ((512, 512), 11.0, 1.2, False, -1),
    ((1024, 768), 9.4, 0.02, False, 1),
])
def test_model_box_matches_the_rendered_model(shape, ppp, theta, mirrored, polarity):
    # Measured: 3e-5 to 1.3e-4 (the taper's third order across a dot, at
    # 256 pixels); without the aliases or the taper terms, 2e-3 to 2e-2.
    pose = Pose(2000.0, 2500.0, theta, TARGET.period / ppp, mirrored)
    assert _weighted_error(pose, shape, polarity) < 3e-4


def _corrections(image, mirrored=False):
    det = Detector(TARGET, mirrored=mirrored)
    st = det.measure(image, keep_steps=True).stages
    args = (TARGET, det.config, det._filters, st.pose, st.phase.planes, st.lattice,
            st.codes.frame, st.codes.offsets)
    rendered = stages.bias_correction(*args, analytic=False)
    analytic = stages.bias_correction(*args, centres=st.phase.centres, analytic=True)
    return rendered, analytic


@pytest.mark.parametrize("size, ppp, seed", [(256, 6.0, 1), (512, 8.0, 2), (1024, 13.0, 3)])
def test_analytic_correction_agrees_with_the_rendered_one(size, ppp, seed):
    rng = np.random.default_rng(seed)
    s = TARGET.period / ppp
    margin = 0.75 * size * math.sqrt(2) * s + 2 * TARGET.period
    pose = Pose(*rng.uniform(margin, TARGET.size - margin, 2), rng.uniform(-math.pi, math.pi),
                s, bool(seed % 2))
    rendered, analytic = _corrections(render(TARGET, pose, (size, size)), pose.mirrored)
    assert rendered is not None and analytic is not None
    for key in ("x", "y"):
        # In pixels: the two agree to 1e-5 (measured 1e-6 to 1.4e-5 pixel).
        assert abs(rendered[key] - analytic[key]) / s < 3e-5
    assert abs(rendered["theta"] - analytic["theta"]) < 1e-6


def test_default_mode_is_as_accurate_as_before_on_noise_free_images():
    rng = np.random.default_rng(7)
    errors, fast_errors = [], []
    for size, ppp in ((512, 6.1), (512, 7.0), (768, 12.0), (1024, 9.0)):
        s = TARGET.period / ppp
        margin = 0.75 * size * math.sqrt(2) * s + 2 * TARGET.period
        pose = Pose(*rng.uniform(margin, TARGET.size - margin, 2),
                    rng.uniform(-math.pi, math.pi), s)
        image = render(TARGET, pose, (size, size))
        for det, out in ((Detector(TARGET), errors), (Detector(TARGET, refine=False),
                                                       fast_errors)):
            m = det.measure(image)
            assert m.valid
            out.append(max(abs(m.x - pose.x), abs(m.y - pose.y)) / s)
    # The bound is 1e-4 pixel; measured here at most 4e-6, against
    # up to 1.8e-4 in the fast mode.
    assert max(errors) < 2e-5
    assert max(errors) < max(fast_errors)


def test_the_profile_refinement_keeps_the_rendered_model():
    pose = Pose(2200.0, 2400.0, 0.7, TARGET.period / 7.0)
    m = Detector(TARGET, profile=True).measure(render(TARGET, pose, (384, 384)))
    assert m.valid
    assert m.diagnostics["refine_correction"] is not None
    assert max(abs(m.x - pose.x), abs(m.y - pose.y)) / pose.pixel_size < 1e-3


def test_without_finufft_the_rendered_model_serves(monkeypatch):
    # finufft is the optional "fast" extra: without it the default mode refines
    # with the rendered model, to the same accuracy.
    pose = Pose(x=30011.3, y=41007.9, theta=0.7, pixel_size=TARGET.period / 10.0)
    image = render(TARGET, pose, (512, 512))
    fast = Detector(TARGET).measure(image)
    monkeypatch.setattr(stages, "_nufft_available", lambda: False)
    rendered = Detector(TARGET).measure(image)
    for m in (fast, rendered):
        assert m.valid and m.diagnostics["refine_correction"] is not None
        assert max(abs(m.x - pose.x), abs(m.y - pose.y)) / pose.pixel_size < 1e-4
