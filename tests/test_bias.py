"""The bias refinement from the model's spectrum at the lobes' bins (phasepose.bias)."""

import math
from dataclasses import replace

import numpy as np
import pytest

from phasepose import Detector, Pose, Target, phase, stages
from phasepose.bias import model_box, refit_planes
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


@pytest.mark.parametrize("size, ppp, model", [(512, 7.0, "radial"), (768, 11.0, "plane"),
                                              (1600, 9.0, "cubic")])
def test_refit_with_the_fits_own_weights_gives_its_planes_back(size, ppp, model):
    # The image fit's last step is one weighted solve with the weights it keeps:
    # solved again on the same lobes from its result, it moves by nothing (to
    # rounding and the radial column).  With other weights it moves: uniform
    # weights move the planes by far more.
    rng = np.random.default_rng(size)
    s = TARGET.period / ppp
    margin = 0.75 * size * math.sqrt(2) * s + 2 * TARGET.period
    pose = Pose(*rng.uniform(margin, TARGET.size - margin, 2), rng.uniform(-math.pi, math.pi),
                s)
    image = render(TARGET, pose, (size, size))
    det = Detector(TARGET, phase_model=model)
    fit = det.measure(image, keep_steps=True).stages.phase
    again = refit_planes(fit.lobes, fit.planes, model)
    assert again is not None

    def moved_by(planes):  # rad, at worst over the image (the radial and higher terms aside)
        return max(abs(m.c - pl.c) + (abs(m.a - pl.a) + abs(m.b - pl.b)) * size / 2
                   for m, pl in zip(planes, fit.planes, strict=True))

    # Measured: 1.3e-8 rad with the radial term (its column is the last
    # iterate's), 1e-13 without; 0.08 to 0.14 rad with uniform weights.
    assert moved_by(again) < 1e-7
    flat = tuple(replace(pl, weights=np.ones_like(pl.weights)) for pl in fit.planes)
    assert moved_by(refit_planes(fit.lobes, flat, model)) > 10 * moved_by(again)
    # Planes without the fit's weights: no refit (the model is fitted anew).
    assert refit_planes(fit.lobes, tuple(replace(pl, weights=None) for pl in fit.planes),
                        model) is None
