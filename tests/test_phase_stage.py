"""Unit tests of the linear phase step (``phasepose.phase``) on inputs with known answers.

Two kinds of input:

* two cosines of known frequencies and phases (no code, no dots): the lobes
  and the fitted planes must give back their gradients and constants;
* the exact image of the coded target at a known pose: the spectral peaks
  must sit at the lattice frequencies of SPEC section 2 and the planes'
  constants at the phase of the point imaged at the centre.

Tolerances are a few times what was measured (``python -m pytest -q
tests/test_phase_stage.py``); each test says so.
"""

import math

import numpy as np
import pytest

from phasepose import Detector, Pose, Target, phase
from phasepose.model import coverage

SHAPE = (200, 256)
H, W = SHAPE
DV, DU = np.mgrid[0:H, 0:W].astype(float)
DU -= (W - 1) / 2
DV -= (H - 1) / 2
# Two lattice axes 90 degrees apart, off the spectral bins, and their phases at the centre.
F1, F2 = np.array([0.12, 0.05]), np.array([0.05, -0.12])
C1, C2 = 0.7, -2.1
BANDWIDTH = 0.35  # the detector's default, as a fraction of f0 / 3
TARGET = Target(bits=12, period=9.0)


def sigma_f(f):
    return BANDWIDTH * math.hypot(*f) / 3


def cosines(*, radial=0.0, noise=0.0, seed=0):
    """2 + cos(Phi_1) + cos(Phi_2), Phi_i = g_i . d + c_i (+ the radial distortion k)."""
    r2 = (W / 2) ** 2 + (H / 2) ** 2
    out = np.full(SHAPE, 2.0)
    for f, c in ((F1, C1), (F2, C2)):
        lin = 2 * np.pi * (f[0] * DU + f[1] * DV)
        out += np.cos(lin + c + radial * lin * (DU**2 + DV**2) / r2)
    return out + np.random.default_rng(seed).normal(0.0, noise, SHAPE)


def lobes_at(image, freqs=(F1, F2), **options):
    spec = phase.spectrum(phase.prepare(image)[0])
    options.setdefault("dot_fraction", None)  # no dots: no dot transfer to undo
    return [phase.lobe(spec, image.shape, f, sigma_f(f), **options) for f in freqs]


def phase_error(got, want):
    return abs(math.remainder(got - want, 2 * math.pi))


# -- prepare and spectrum ---------------------------------------------------------------
@pytest.mark.parametrize("dtype", [np.uint16, np.float64])
def test_prepare_centres_and_tapers_the_borders_only(dtype):
    rng = np.random.default_rng(1)
    image = rng.integers(100, 4000, SHAPE).astype(dtype)
    out, mean = phase.prepare(image)
    assert out.dtype == np.float32
    assert mean == pytest.approx(float(image.mean()), rel=1e-6)
    centred = image.astype(np.float64) - mean
    gain = out / centred
    mv, mu = round(phase.TAPER * H), round(phase.TAPER * W)
    inner = (slice(mv, H - mv), slice(mu, W - mu))
    np.testing.assert_allclose(out[inner], centred[inner], rtol=1e-5, atol=1e-3)
    # Separable, within [0, 1], rising from the edge, symmetric.
    col, row = gain[:, W // 2], gain[H // 2, :]
    np.testing.assert_allclose(gain, np.outer(col, row), rtol=1e-4, atol=1e-4)
    for ramp, m in ((col, mv), (row, mu)):
        assert 0 < ramp[0] < 0.1 and np.all(np.diff(ramp[:m + 1]) > 0)
        np.testing.assert_allclose(ramp, ramp[::-1], rtol=1e-4)
        assert np.all((ramp > 0) & (ramp <= 1 + 1e-5))


def test_spectrum_is_the_real_fft():
    prepared = phase.prepare(cosines())[0]
    np.testing.assert_allclose(phase.spectrum(prepared), np.fft.rfft2(prepared),
                               rtol=0, atol=1e-6 * np.abs(np.fft.rfft2(prepared)).max())


# -- lobes and their start ------------------------------------------------------------
@pytest.mark.parametrize("off_bins", [0.0, 0.3, 0.5])
def test_start_gradient_recovers_the_frequency_off_the_filter_centre(off_bins):
    """A lobe filtered up to half a bin off the frequency gives the frequency
    itself to 0.1 bin (measured within 0.05 bin): the fit's start is then
    within a twentieth of a cycle across the image."""
    off = np.array([off_bins / W, -off_bins / H])
    for cut in (2.0, 3.5):
        for lb, f in zip(lobes_at(cosines(), (F1 + off, F2 - off), cut=cut), (F1, F2),
                         strict=True):
            a, b = phase.start_gradient(lb)
            assert abs(a - 2 * np.pi * f[0]) * W / (2 * np.pi) < 0.1
            assert abs(b - 2 * np.pi * f[1]) * H / (2 * np.pi) < 0.1


def test_lobe_phase_is_the_cosine_phase():
    lb = lobes_at(cosines())[0]
    z = lb.with_carrier()
    assert z.shape == (lb.v_grid.size, lb.u_grid.size)
    dv = lb.v_grid - (H - 1) / 2
    du = lb.u_grid - (W - 1) / 2
    truth = 2 * np.pi * (F1[0] * du[None, :] + F1[1] * dv[:, None]) + C1
    # Away from the tapered borders the band-passed phase is the cosine's.
    inner = (np.abs(dv) < 0.35 * H)[:, None] & (np.abs(du) < 0.35 * W)[None, :]
    err = np.angle(z * np.exp(-1j * truth))[inner]
    assert np.abs(err).max() < 0.01


# -- the fit ---------------------------------------------------------------------------
@pytest.mark.parametrize("model", phase.PHASE_MODELS)
def test_planes_give_back_the_gradients_and_constants(model):
    """Measured: gradients within 8e-5 rad/pixel, constants within 4.2e-4 rad."""
    planes = phase.fit_phase_planes(lobes_at(cosines()), model=model)
    for pl, f, c in zip(planes, (F1, F2), (C1, C2), strict=True):
        assert abs(pl.a - 2 * np.pi * f[0]) < 3e-4 and abs(pl.b - 2 * np.pi * f[1]) < 3e-4
        assert phase_error(pl.c, c) < 2e-3
        assert pl.rms < 0.02
        assert pl.period == pytest.approx(1 / math.hypot(*f), rel=1e-3)
        np.testing.assert_allclose(pl.frequency, f, atol=5e-5)
        # Undistorted input: the distortion terms stay near zero (measured
        # bounds 0.03 to 0.04 rad; the distorted input below gives 1.2 rad).
        assert pl.distortion_bound() < 0.1
        if model == "plane":
            assert pl.radial == 0 and pl.higher == ()
        assert (len(pl.higher) == 7) == (model == "cubic")


def test_radial_model_measures_a_radial_distortion():
    """k = 0.01 bends the phase by 1.2 rad at the corners: the radial model
    finds k (measured 0.0093) and the plane model is left with residuals 6
    to 11 times larger."""
    lobes = lobes_at(cosines(radial=0.01))
    radial = phase.fit_phase_planes(lobes, model="radial")
    plane = phase.fit_phase_planes(lobes, model="plane")
    assert radial[0].radial == radial[1].radial == pytest.approx(0.01, rel=0.15)
    assert radial[0].distortion_bound() > 0.8
    for r, p, f, c in zip(radial, plane, (F1, F2), (C1, C2), strict=True):
        assert p.rms > 5 * r.rms
        assert abs(r.a - 2 * np.pi * f[0]) < 1e-3 and phase_error(r.c, c) < 2e-3
        # The model's phase at the image corners is the distorted truth.
        du, dv = np.array([-100.0, 100.0]), np.array([80.0, -80.0])
        lin = 2 * np.pi * (f[0] * du + f[1] * dv)
        truth = lin + c + 0.01 * lin * (du**2 + dv**2) / ((W / 2) ** 2 + (H / 2) ** 2)
        assert np.abs(np.angle(np.exp(1j * (r(du, dv) - truth)))).max() < 0.05


def test_covariance_scales_with_the_noise():
    """Doubling the noise doubles the stated standard deviations (measured
    1.98 to 2.01), and they are the scatter over 12 noise draws to within a
    factor of 2 (measured 0.85 to 1.42)."""
    stated, values = {}, {}
    for noise in (0.5, 1.0):
        fits = [phase.fit_phase_planes(lobes_at(cosines(noise=noise, seed=s)), model="plane")[0]
                for s in range(12)]
        stated[noise] = np.mean([np.sqrt(np.diag(pl.cov)) for pl in fits], axis=0)
        values[noise] = np.array([[pl.a, pl.b, pl.c] for pl in fits])
    ratio = stated[1.0] / stated[0.5]
    assert np.all((ratio > 1.7) & (ratio < 2.3)), ratio
    for noise in (0.5, 1.0):
        scatter = values[noise].std(axis=0, ddof=1)
        assert np.all((scatter / stated[noise] > 0.5) & (scatter / stated[noise] < 2.0))


def test_fit_rejects_an_unknown_model():
    with pytest.raises(ValueError, match="phase model"):
        phase.fit_phase_planes(lobes_at(cosines()), model="spline")


# -- PhasePlane ------------------------------------------------------------------------
def test_phase_plane_is_a_plane_and_its_distortion_is_bounded():
    cov = np.eye(3)
    plain = phase.PhasePlane(0.8, -0.3, 1.5, cov, 0.0, 1.0, 10)
    du, dv = np.meshgrid(np.linspace(-128, 128, 65), np.linspace(-100, 100, 51))
    np.testing.assert_allclose(plain(du, dv), 0.8 * du - 0.3 * dv + 1.5, rtol=0, atol=1e-12)
    np.testing.assert_allclose(plain.mean_gradient(), [0.8, -0.3])
    assert plain.distortion_bound() == plain.distortion_slope() == 0
    half = (128.0, 100.0)
    for plane in (phase.PhasePlane(0.8, -0.3, 1.5, cov, 0.0, 1.0, 10, radial=0.02,
                                   half_size=half),
                  phase.PhasePlane(0.8, -0.3, 1.5, cov, 0.0, 1.0, 10,
                                   higher=(0.1, -0.2, 0.05, 0.03, -0.04, 0.02, 0.01),
                                   half_size=half)):
        dist = plane(du, dv) - plain(du, dv)
        assert np.abs(dist).max() <= plane.distortion_bound() + 1e-12
        gv, gu = np.gradient(dist, dv[:, 0], du[0])
        assert np.hypot(gu, gv).max() <= plane.distortion_slope() * 1.01
        # The mean gradient over the central half, by finite differences of the phase.
        inner = (np.abs(du) <= 0.5 * half[0]) & (np.abs(dv) <= 0.5 * half[1])
        gv, gu = np.gradient(plane(du, dv), dv[:, 0], du[0])
        np.testing.assert_allclose(plane.mean_gradient(), [gu[inner].mean(), gv[inner].mean()],
                                   rtol=0, atol=2e-4)


# -- the coded target at a known pose --------------------------------------------------
POSES = [((256, 320), Pose(40123.4, 60321.9, 0.4, 9.0 / 7.0, False)),
         ((320, 256), Pose(70001.2, 20444.4, -2.6, 9.0 / 6.5, True)),
         ((300, 300), Pose(50000.0, 50000.0, 0.003, 9.0 / 7.3, False))]


def lattice_frequencies(pose: Pose):
    """Frequencies (cycles/pixel) of the target's x and y lattice lines, from SPEC section 2:
    the phase 2 pi X / p has gradient 2 pi s / p (cos theta, sin theta), and 2 pi Y / p has
    2 pi m s / p (-sin theta, cos theta)."""
    k = pose.pixel_size / TARGET.period
    m = -1.0 if pose.mirrored else 1.0
    t = pose.theta
    return (k * np.array([math.cos(t), math.sin(t)]),
            m * k * np.array([-math.sin(t), math.cos(t)]))


def match(f, pose):
    """Which axis ``f`` is (0: x, 1: y), with which sign; and its offset in bins."""
    h, w = pose[0]
    best = None
    for axis, k in enumerate(lattice_frequencies(pose[1])):
        for sign in (1, -1):
            off = max(abs(f[0] - sign * k[0]) * w, abs(f[1] - sign * k[1]) * h)
            if best is None or off < best[2]:
                best = (axis, sign, off)
    return best


@pytest.mark.parametrize("k", range(len(POSES)))
def test_peaks_sit_at_the_lattice_frequencies(k):
    """One peak per lattice axis (measured within 0.14 bin), the second the first
    turned by 90 degrees."""
    shape, pose = POSES[k]
    spec = phase.spectrum(phase.prepare(coverage(TARGET, pose, shape))[0])
    peaks = phase.find_lattice_peaks(spec, shape)
    m1, m2 = match(peaks.f1, POSES[k]), match(peaks.f2, POSES[k])
    assert m1[2] < 0.25 and m2[2] < 0.25 and {m1[0], m2[0]} == {0, 1}
    assert peaks.f2[0] >= 0
    turned = np.array([-peaks.f1[1], peaks.f1[0]])
    assert min(np.abs(peaks.f2 - turned).max(), np.abs(peaks.f2 + turned).max()) < 1e-3
    assert peaks.strength > 50  # measured 166 to 314


@pytest.mark.parametrize("model", phase.PHASE_MODELS)
@pytest.mark.parametrize("k", range(len(POSES)))
def test_plane_constants_are_the_phase_of_the_centre(k, model):
    """The dots of line ``c`` are at phase 2 pi c, so the plane of the x lines has,
    at the image centre, the phase 2 pi x / p (and the y lines 2 pi y / p), up to
    the sign of the lobe.  Measured: gradients within 2.2e-4 rad/pixel, constants
    within 1.4e-3 rad (0.0016 pixel)."""
    shape, pose = POSES[k]
    spec = phase.spectrum(phase.prepare(coverage(TARGET, pose, shape))[0])
    peaks = phase.find_lattice_peaks(spec, shape)
    lobes = []
    for f in (peaks.f1, peaks.f2):
        first = phase.lobe(spec, shape, f, sigma_f(f), dot_fraction=None, cut=2.0)
        g = np.array(phase.start_gradient(first)) / (2 * np.pi)
        assert match(g, POSES[k])[2] < 0.1  # measured within 0.06 bin
        lobes.append(phase.lobe(spec, shape, g, sigma_f(g)))
    freqs = lattice_frequencies(pose)
    for pl in phase.fit_phase_planes(lobes, model=model):
        axis, sign, off = match(pl.frequency, POSES[k])
        np.testing.assert_allclose([pl.a, pl.b], 2 * np.pi * sign * freqs[axis], rtol=0,
                                   atol=5e-4)
        centre = (pose.x, pose.y)[axis]
        assert phase_error(pl.c, sign * 2 * np.pi * centre / TARGET.period) < 4e-3
        assert pl.rms < 0.05 and pl.distortion_bound() < 0.2


# -- no lattice ------------------------------------------------------------------------
def test_a_blank_image_gives_no_planes():
    lobes = lobes_at(np.full(SHAPE, 7.0))
    assert phase.fit_phase_planes(lobes) is None


def test_a_blank_image_has_no_lattice_peaks():
    """Regression: a zero spectrum once gave peaks of strength 0."""
    spec = phase.spectrum(phase.prepare(np.full(SHAPE, 7.0))[0])
    assert phase.find_lattice_peaks(spec, SHAPE) is None


def test_noise_and_a_grating_are_not_a_lattice():
    """White noise: its 'peaks' fit no plane (on these 8 images, residuals of 0.86
    to 1.39 rad RMS, against under 0.05 on a lattice; on others down to 0.55, see
    test_white_noise_is_never_found).  A one-direction grating: no pair of peaks
    90 degrees apart at its period (measured: 85 degrees apart, at half the
    grating's frequency)."""
    for seed in range(8):
        image = np.random.default_rng(100 + seed).normal(0.0, 1.0, SHAPE)
        spec = phase.spectrum(phase.prepare(image)[0])
        peaks = phase.find_lattice_peaks(spec, SHAPE)
        if peaks is None:
            continue
        planes = phase.fit_phase_planes(lobes_at(image, (peaks.f1, peaks.f2), dot_fraction=0.5))
        assert planes is None or max(pl.rms for pl in planes) > 0.5
    grating = np.cos(2 * np.pi * (F1[0] * DU + F1[1] * DV))
    peaks = phase.find_lattice_peaks(phase.spectrum(phase.prepare(grating)[0]), SHAPE)
    if peaks is not None:
        r1, r2 = math.hypot(*peaks.f1), math.hypot(*peaks.f2)
        skew = math.asin(abs(float(peaks.f1 @ peaks.f2)) / (r1 * r2))
        assert skew > 0.05 or abs(r1 / r2 - 1) > 0.1 or abs(r1 - math.hypot(*F1)) > 0.01


def test_white_noise_is_never_found():
    """Regression: 6 of these 60 images once passed the phase step's checks (the
    worse lobe's residual 0.55 to 0.97 rad RMS, under the policy's largest fit
    RMS of 1.0), and were reported found: 'the periodic lattice was found'
    (SPEC section 3)."""
    det = Detector(TARGET)
    found = [seed for seed in range(60)
             if det.measure(np.random.default_rng(100 + seed).normal(0.0, 1.0, SHAPE)).found]
    assert found == []


@pytest.mark.xfail(strict=True, reason="a one-direction grating with noise (amplitude 1, "
                   "noise 0.3) is reported found on 3 of 40 images of 200 x 256 pixels: the "
                   "peak search takes a noise bin for the perpendicular lattice axis and its "
                   "lobe's residual stays under the policy's largest fit RMS; on one image 11 "
                   "and 10 code bits are then read from the noise (never valid)")
def test_a_noisy_grating_is_never_found():
    det = Detector(TARGET)
    grating = np.cos(2 * np.pi * (F1[0] * DU + F1[1] * DV))
    found = [seed for seed in range(40)
             if det.measure(grating + np.random.default_rng(seed).normal(0.0, 0.3, SHAPE)).found]
    assert found == []
