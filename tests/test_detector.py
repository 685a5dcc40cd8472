"""Known poses rendered and measured back; failure images never give a wrong valid position."""

import math

import numpy as np
import pytest

from phasepose import Pose, Target
from phasepose import Detector, IntegrityPolicy
from phasepose.simulator import Degradations, render

TARGET = Target(bits=12, period=9.0, unit="µm")


def angle_error(a, b):
    return abs(math.remainder(a - b, 2 * math.pi))


def random_pose(rng, target, size, ppp, mirrored=None):
    s = target.period / ppp
    margin = 0.75 * math.hypot(*size) * s + 2 * target.period
    x, y = rng.uniform(margin, target.size - margin, 2)
    mirrored = bool(rng.integers(2)) if mirrored is None else mirrored
    return Pose(x, y, rng.uniform(-math.pi, math.pi), s, mirrored)


def check_round_trip(rng, target, w, h, ppp, *, fine_px=1e-3, theta_rad=1e-5, pixel_rel=1e-5,
                     **det_kw):
    """Render a random pose, measure it; return whether it was valid.

    Valid means right: the absolute position within ``fine_px`` pixels."""
    pose = random_pose(rng, target, (w, h), ppp)
    image = render(target, pose, (h, w))
    m = Detector(target, mirrored=pose.mirrored, **det_kw).measure(image)
    ctx = f"{w}x{h} ppp={ppp:.2f} pose={pose}"
    assert m.found, ctx
    if m.valid:
        # The absolute position must be right: far below one period.
        ex = (m.x - pose.x) / pose.pixel_size
        ey = (m.y - pose.y) / pose.pixel_size
        assert abs(ex) < fine_px and abs(ey) < fine_px, f"{ctx}: error {ex:.2e}, {ey:.2e} px"
        assert angle_error(m.theta, pose.theta) < theta_rad, ctx
        assert m.pixel_size == pytest.approx(pose.pixel_size, rel=pixel_rel), ctx
        assert m.reason is None
    else:
        assert m.reason and math.isnan(m.x)
    return m.valid


# Sizes and periods: a 12-bit code needs 13 coding lines, so about 40
# periods across the smaller side.
SIZES = [(256, 256), (512, 512), (1024, 1024), (768, 512), (512, 1024), (1024, 300),
         (1280, 960)]


@pytest.mark.parametrize("w, h", SIZES)
def test_round_trip_random_poses(w, h):
    rng = np.random.default_rng(w * 7919 + h)
    valid = 0
    trials = 30
    for _ in range(trials):
        ppp = rng.uniform(6.0, max(6.0, min(30.0, min(w, h) / 42.0)))
        valid += check_round_trip(rng, TARGET, w, h, ppp)
    # Almost every image holds enough code; those that do must all be valid.
    assert valid >= trials - 2, f"only {valid}/{trials} valid"


def test_round_trip_large_image():
    rng = np.random.default_rng(2048)
    for ppp in (12.0, 30.0):
        assert check_round_trip(rng, TARGET, 2048, 2048, ppp)


@pytest.mark.parametrize("bits", [8, 10])
def test_round_trip_other_depths(bits):
    target = Target(bits=bits, period=5.0, unit="mm")
    rng = np.random.default_rng(bits)
    for _ in range(5):
        assert check_round_trip(rng, target, 512, 512, rng.uniform(7, 10))


@pytest.mark.parametrize("model", ["plane", "cubic"])
def test_other_phase_models_round_trip(model):
    rng = np.random.default_rng(5)
    for _ in range(4):
        assert check_round_trip(rng, TARGET, 512, 512, 10.0, phase_model=model)


def test_fast_mode_without_refinement():
    """Without the model-based bias correction the fine position is still
    within a few thousandths of a pixel (40 periods in view, the worst case)."""
    rng = np.random.default_rng(6)
    valid = 0
    for w, ppp in ((256, 6.05), (512, 12.0), (1024, 24.0), (1024, 10.0)):
        for _ in range(3):
            valid += check_round_trip(rng, TARGET, w, w, ppp, fine_px=3e-3, theta_rad=6e-5,
                                      pixel_rel=1e-4, refine=False)
    assert valid >= 10


@pytest.mark.parametrize("quarter", [0, 1, 2, 3])
def test_lattice_axes_along_the_pixel_axes(quarter):
    """Angles within a fraction of a spectral bin of the pixel axes: one
    lobe's frequency then has ``fu`` near 0, of either sign, and the lobe is
    filtered at ``-f`` when it is negative; the fit must start with the
    lobe's own orientation (a start taken from ``f`` once ended 0.3 period off)."""
    camera = Degradations(black=150, white=3600, bit_depth=12, shot_noise=20000, read_noise=2.0)
    s = TARGET.period / 6.5
    valid = 0
    for k, delta in enumerate((0.0, 1e-4, -1e-4, 4e-4, -4e-4, 1.5e-3, -1.5e-3)):
        pose = Pose(30000.0 + 101.3 * k, 41000.0 - 57.1 * k, quarter * math.pi / 2 + delta, s)
        image = render(TARGET, pose, (256, 256), camera, seed=k)
        m = Detector(TARGET, refine=False).measure(image)
        ctx = f"theta = {pose.theta}: {m.reason}"
        # 39 periods across: aligned, a border line may be lost and the
        # code left one bit short; the fine position must be right anyway.
        cell = 3 * TARGET.period
        for got, true in zip(m.fine, (pose.x, pose.y), strict=True):
            assert abs(math.remainder(got - true, cell)) < 0.01 * s, ctx
        valid += m.valid
        if m.valid:
            assert abs(m.x - pose.x) < 0.01 * s and abs(m.y - pose.y) < 0.01 * s, ctx
    assert valid >= 4


def test_a_failed_phase_fit_is_never_valid(monkeypatch):
    """Residuals spread over the turn (a fit started on the wrong branch of
    the phase) make the measurement invalid, whatever the code then reads."""
    from dataclasses import replace

    from phasepose import phase

    pose = Pose(30000.0, 41000.0, 0.3, TARGET.period / 10)
    image = render(TARGET, pose, (512, 512))
    det = Detector(TARGET, refine=False)
    good = det.measure(image)
    assert good.valid and max(good.diagnostics["fit_rms"]) < 0.05
    fit = phase.fit_phase_planes

    def failed(*args, **kwargs):
        p1, p2 = fit(*args, **kwargs)
        return p1, replace(p2, rms=1.6)

    monkeypatch.setattr(phase, "fit_phase_planes", failed)
    m = det.measure(image)
    assert not m.valid and not m.found and "do not fit the lobes (residual 1.60 rad" in m.reason
    # Tracking from a good frame falls back to a cold measurement, which says so.
    assert not det.track(image, good).valid
    lenient = Detector(TARGET, refine=False, policy=IntegrityPolicy(max_fit_rms=2.0))
    assert lenient.measure(image).valid


def test_real_image(real_image):
    image, truth = real_image
    m = Detector(TARGET).measure(image)
    assert m.valid, m.reason
    assert abs(m.x - truth["x"]) < 0.3
    assert abs(m.y - truth["y"]) < 0.3
    assert angle_error(m.theta, truth["theta"]) < 2e-3
    assert m.pixel_size == pytest.approx(truth["pixel_size"], rel=1e-3)
    assert 0 < m.uncertainty.x < 0.3 and 0 < m.uncertainty.y < 0.3
    assert all(b.disagreements == 0 for b in m.bits)


def test_dark_dots_detected_automatically_or_told():
    rng = np.random.default_rng(11)
    pose = random_pose(rng, TARGET, (512, 512), 9.0, mirrored=False)
    image = 1.0 - render(TARGET, pose, (512, 512))
    m = Detector(TARGET, polarity="auto").measure(image)
    assert m.valid and m.diagnostics["polarity"] == -1
    assert abs(m.x - pose.x) < 1e-3 * pose.pixel_size
    m = Detector(TARGET, polarity="dark").measure(image)
    assert m.valid and abs(m.y - pose.y) < 1e-3 * pose.pixel_size
    # Told the wrong polarity, it must not return a wrong position.
    m = Detector(TARGET, polarity="bright").measure(image)
    assert not m.valid or abs(m.x - pose.x) < 1e-3 * pose.pixel_size


def test_wrong_handedness_is_not_a_silent_swap():
    """A mirrored image measured as not mirrored is a different, equally
    consistent pose (the target is symmetric in its diagonal): the
    measurement must not claim the true pose, and telling the truth fixes it."""
    rng = np.random.default_rng(3)
    pose = random_pose(rng, TARGET, (512, 512), 8.0, mirrored=True)
    image = render(TARGET, pose, (512, 512))
    m = Detector(TARGET, mirrored=True).measure(image)
    assert m.valid and abs(m.x - pose.x) < 1e-3 * pose.pixel_size
    m2 = Detector(TARGET, mirrored=False).measure(image)
    if m2.valid:  # the transposed reading: x and y swapped
        assert abs(m2.x - pose.y) < 1e-3 * pose.pixel_size
        assert abs(m2.y - pose.x) < 1e-3 * pose.pixel_size


# -- failure images: never a wrong valid position ---------------------------
def _never_wrong(m, pose, what):
    if m.valid:
        assert abs(m.x - pose.x) < 0.25 * TARGET.period, what
        assert abs(m.y - pose.y) < 0.25 * TARGET.period, what


def test_too_small_images_are_not_valid():
    rng = np.random.default_rng(21)
    for size in (64, 96, 128, 160, 200):
        for ppp in (6.0, 10.0):
            pose = random_pose(rng, TARGET, (size, size), ppp)
            m = Detector(TARGET, mirrored=pose.mirrored).measure(render(TARGET, pose, (size, size)))
            _never_wrong(m, pose, f"{size}px {ppp}")
            if size * 1.0 / ppp < 30:
                assert not m.valid


def _right(m, pose) -> bool:
    return bool(m.valid and abs(m.x - pose.x) < 0.25 * TARGET.period
                and abs(m.y - pose.y) < 0.25 * TARGET.period)


def test_blurred_noisy_images_never_lie():
    rng = np.random.default_rng(22)
    right = []
    for sigma_periods in (0.3, 0.45, 0.6, 0.8, 1.2):
        ppp = 10.0
        pose = random_pose(rng, TARGET, (512, 512), ppp)
        deg = Degradations(blur_sigma=sigma_periods * ppp, black=100, white=1100,
                           bit_depth=12, read_noise=20.0)
        m = Detector(TARGET, mirrored=pose.mirrored).measure(
            render(TARGET, pose, (512, 512), deg, seed=int(rng.integers(1 << 30))))
        _never_wrong(m, pose, f"blur {sigma_periods}")
        right.append(_right(m, pose))
    # Not by refusing everything: up to 0.45 period of blur they decode.
    assert right[:2] == [True, True], right


def test_occluded_images_never_lie():
    """Occluders (0) darker than the background (50): up to 85 % covered the
    image decodes right (70 % before the local evidence model); at 95 % the
    dark-occluder edges once gave a wrong best place at 11 nats."""
    rng = np.random.default_rng(23)
    right = []
    for fraction in (0.3, 0.5, 0.7, 0.85, 0.95):
        pose = random_pose(rng, TARGET, (512, 512), 8.0)
        deg = Degradations(occlusion=fraction, black=50, white=900, bit_depth=12,
                           read_noise=5.0)
        m = Detector(TARGET, mirrored=pose.mirrored).measure(
            render(TARGET, pose, (512, 512), deg, seed=int(rng.integers(1 << 30))))
        _never_wrong(m, pose, f"occlusion {fraction}")
        right.append(_right(m, pose))
    assert right[:4] == [True] * 4, right


@pytest.mark.parametrize("bits", [10, 11, 13])
def test_other_depth_target_is_never_valid(bits):
    """An image of a target of another depth read as 12 bits: no position is right."""
    other = Target(bits=bits, period=9.0)
    rng = np.random.default_rng(bits * 31)
    for _ in range(4):
        pose = random_pose(rng, other, (1024, 1024), 10.0)
        m = Detector(TARGET, mirrored=pose.mirrored).measure(render(other, pose, (1024, 1024)))
        assert m.found
        assert not m.valid, f"{bits}-bit target read as valid 12-bit at {m.x}, {m.y}"


def test_no_lattice_in_noise_or_flat_images():
    rng = np.random.default_rng(0)
    for image in (rng.normal(100, 10, (256, 256)), np.full((128, 200), 7.0),
                  np.zeros((300, 300), np.uint8)):
        m = Detector(TARGET).measure(image)
        assert not m.valid and m.reason


# -- bad input ---------------------------------------------------------------
@pytest.mark.parametrize("image, match", [
    (np.zeros((0, 5)), "empty"),
    (np.zeros(100), "2-D"),
    (np.zeros((4, 4, 4, 4)), "2-D"),
    (np.array([["a", "b"]]), "grey levels"),
    (np.zeros((64, 64), bool), "grey levels"),
    (np.full((64, 64), np.nan), "NaN"),
    (None, "None"),
])
def test_bad_images_raise_clear_errors(image, match):
    with pytest.raises(ValueError, match=match):
        Detector(TARGET).measure(image)


def test_tiny_image_is_an_invalid_measurement_not_an_error():
    m = Detector(TARGET).measure(np.ones((5, 5)))
    assert not m.found and not m.valid and "too small" in m.reason


@pytest.mark.parametrize("kwargs, match", [
    (dict(polarity="grey"), "polarity"),
    (dict(bandwidth=3.0), "bandwidth"),
    (dict(period_range=(40, 4)), "period range"),
])
def test_bad_detector_settings(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Detector(TARGET, **kwargs)


def test_detector_needs_a_target():
    with pytest.raises(ValueError, match="Target"):
        Detector("12 bits")


def test_integer_dtypes_give_the_same_pose():
    rng = np.random.default_rng(8)
    pose = random_pose(rng, TARGET, (512, 512), 9.0)
    base = render(TARGET, pose, (512, 512))
    det = Detector(TARGET, mirrored=pose.mirrored)
    results = [det.measure((base * scale).astype(dtype))
               for dtype, scale in ((np.uint8, 255), (np.uint16, 4095), (np.int32, 4095),
                                    (np.float64, 1.0))]
    assert all(m.valid for m in results)
    xs = [m.x for m in results]
    assert max(xs) - min(xs) < 2e-3 * pose.pixel_size


def test_uncertainty_matches_scatter_over_noise():
    """The per-image uncertainty predicts the spread of repeated noisy images."""
    rng = np.random.default_rng(9)
    pose = random_pose(rng, TARGET, (512, 512), 10.0, mirrored=False)
    deg = Degradations(black=200, white=1200, bit_depth=12, read_noise=40.0)
    det = Detector(TARGET)
    ms = [det.measure(render(TARGET, pose, (512, 512), deg, seed=s)) for s in range(24)]
    assert all(m.valid for m in ms)
    xs = np.array([m.x for m in ms])
    predicted = np.median([m.uncertainty.x for m in ms])
    observed = xs.std(ddof=1)
    assert 0.5 < observed / predicted < 2.0, (observed, predicted)


def test_refinement_never_moves_the_position_by_a_period():
    """Regression: the model image's phase came out one turn (2 pi) away from
    the measured one, and the 'correction' moved a valid position by exactly
    one period (found by the 2000-frame campaign)."""
    p = Pose(5000 + 23 * 0.37, 7000 + 23 * 0.21, 0.3 + 23e-4, 9 / 6.5)
    image = render(TARGET, p, (320, 320), Degradations(blur_sigma=1.0, black=200, white=3500,
                                                     bit_depth=12, read_noise=3), seed=23)
    m = Detector(TARGET).measure(image)
    assert m.valid
    assert abs(m.x - p.x) < 0.01 * p.pixel_size and abs(m.y - p.y) < 0.01 * p.pixel_size
    corr = m.diagnostics["refine_correction"]
    assert abs(corr["x"]) < 0.01 and abs(corr["y"]) < 0.01


def test_refined_and_fast_modes_agree_on_a_blurred_sequence():
    """The refinement only ever moves a position by its small bias."""
    fast, full = Detector(TARGET, refine=False), Detector(TARGET)
    deg = Degradations(blur_sigma=1.0, black=200, white=3500, bit_depth=12, read_noise=3)
    for i in range(0, 40, 3):
        p = Pose(5000 + i * 0.37, 7000 + i * 0.21, 0.3 + i * 1e-4, 9 / 6.5)
        image = render(TARGET, p, (320, 320), deg, seed=i)
        a, b = fast.measure(image), full.measure(image)
        assert a.valid == b.valid
        if b.valid:
            assert abs(a.x - b.x) < 0.02 * p.pixel_size and abs(a.y - b.y) < 0.02 * p.pixel_size
            assert abs(b.x - p.x) < 0.05 * p.pixel_size


def test_strong_defocus_does_not_flip_the_polarity():
    """Regression (defocus experiment): a disc blur of 1.55 periods makes a
    bright-dot image read as dark dots 1.5 periods away; told the polarity
    (the default, bright), the detector never returns that position."""
    p = Pose(56723.1181540612, 104750.72374463493, -2.2358110930610913, 9 / 14.7, True)
    deg = Degradations(black=0, white=3754, bit_depth=12, read_noise=37.5,
                       blur_radius=1.55 * 14.7)
    image = render(TARGET, p, (1024, 1024), deg, seed=267789403)
    m = Detector(TARGET, mirrored=True).measure(image)
    _never_wrong(m, p, "disc 1.55 period")


@pytest.mark.parametrize("sigma_periods", [0.3, 0.4])
def test_defocused_images_decode(sigma_periods):
    """Gaussian defocus of 0.3 and 0.4 period at 1 % noise (issue 5's target):
    the lattice search must not take a code sub-harmonic for the lattice."""
    rng = np.random.default_rng(int(sigma_periods * 100))
    for i in range(2):
        p = random_pose(rng, TARGET, (1024, 1024), 14.7)
        deg = Degradations(black=0, white=3754, bit_depth=12, read_noise=37.5,
                           blur_sigma=sigma_periods * 14.7)
        m = Detector(TARGET, mirrored=p.mirrored, refine=False).measure(
            render(TARGET, p, (1024, 1024), deg, seed=i))
        assert m.valid, m.reason
        assert abs(m.x - p.x) < 0.05 * p.pixel_size and abs(m.y - p.y) < 0.05 * p.pixel_size
