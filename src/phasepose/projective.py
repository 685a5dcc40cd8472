"""The projective phase model: the lattice phases of a tilted target seen by a pinhole.

A target plane seen through a pinhole is a homography of the image: the
target coordinates are ``(X, Y) = H^-1 (u, v)``, and both lattice phases
``2 pi X / p`` (up to the axes' order, signs and origins) are ratios of
affine functions of the pixel offsets with one shared denominator,

    Phi_i(du, dv) = (a_i du' + b_i dv' + c_i) / (1 + g du' + h dv'),

``(du, dv)`` the offsets from the image centre and ``(du', dv') = (du, dv)
(1 + k r^2 / R^2)`` the lens's third-order radial term (optional, the one
of :class:`phasepose.phase.PhasePlane`).  With ``g = h = 0`` it is the
paper's pair of phase planes (with their radial term); the perspective
terms ``g, h`` are what a tilt through a finite focal length adds.

:func:`find_tilted_peaks` finds the two fundamentals of a lattice that is
not square in the image (a tilt foreshortens and shears it);
:func:`fit_projective` fits the model to the lobes' samples by weighted
Gauss-Newton from the planes; :func:`pose_from_phases` turns it, with the
camera and the decoded frame, into the 6-DoF pose of SPEC section 6.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from . import phase
from .camera import Camera, rotation_from_rvec, rvec_from_rotation, tilt_of
from .phase import Lobe, PhasePlane, median, start_gradient

__all__ = ["ProjectivePhase", "find_tilted_peaks", "fit_projective", "refit_along", "Pose3D",
           "pose_from_phases", "MAX_TILT", "AMBIGUITY_Z"]

#: Largest tilt (rad) the peak search allows for: the two fundamentals may
#: differ in length by ``cos(MAX_TILT)`` and in angle from a right angle by
#: :data:`MAX_SKEW`.  Beyond 65 degrees a dot of 10 pixels is under 2 pixels
#: across the tilt, too thin for the decoding's site boxes anyway.
MAX_TILT = math.radians(65.0)
#: Largest departure (rad) of the two fundamentals from a right angle the
#: peak search allows: a square lattice tilted by 60 degrees about an axis at
#: 45 degrees to its lines shows 37 degrees.
MAX_SKEW = math.radians(42.0)
#: The perspective terms settle the two-fold ambiguity of the tilt when the
#: measured terms project onto the predicted ones by at least this many
#: standard deviations: a Gaussian error of that size on the wrong side has
#: odds of about 3.5 million to 1.
AMBIGUITY_Z = 5.0


# -- the phase model ---------------------------------------------------------------
@dataclass(frozen=True)
class ProjectivePhase(PhasePlane):
    """One lattice phase of the projective model; called like a :class:`PhasePlane`.

    ``a``, ``b``, ``c`` are the numerator's coefficients (so the gradient at
    the image centre is ``(a - c g, b - c h)``), ``radial`` the shared
    ``k``, ``g`` and ``h`` the shared perspective terms (1 / pixel).
    ``params`` holds the joint parameter vector ``(a1, b1, c1, a2, b2, c2,
    g, h[, k])`` of both phases and ``params_cov`` its covariance; ``axis``
    says which of the two this one is.  ``cov`` is the covariance of this
    phase's ``(a, b, c)`` as for a plane.
    """

    g: float = 0.0
    h: float = 0.0
    axis: int = 0
    params: tuple = ()
    params_cov: np.ndarray | None = None
    stats: "FitStatistics | None" = None

    def _undistort(self, du, dv):
        if not self.radial:
            return du, dv
        su, sv = self.half_size
        scale = 1.0 + (self.radial / (su * su + sv * sv)) * (du * du + dv * dv)
        return du * scale, dv * scale

    def __call__(self, du, dv):
        """The unwrapped phase at offsets ``(du, dv)`` from the image centre."""
        x, y = self._undistort(du, dv)
        return (self.a * x + self.b * y + self.c) / (1.0 + self.g * x + self.h * y)

    def mean_gradient(self, fraction: float = 0.5) -> np.ndarray:
        """The phase gradient (rad / pixel) at the image centre."""
        return np.array([self.a - self.c * self.g, self.b - self.c * self.h])

    def distortion_bound(self) -> float:
        su, sv = self.half_size
        reach = abs(self.g) * su + abs(self.h) * sv
        return reach * (abs(self.a) * su + abs(self.b) * sv + abs(self.c)) \
            + abs(self.radial) * (abs(self.a) * su + abs(self.b) * sv)

    def distortion_slope(self) -> float:
        return 3 * abs(self.radial) * math.hypot(self.a, self.b) \
            + 2 * math.hypot(self.g, self.h) * math.hypot(self.a, self.b)

    def solve_pair(self, other: "ProjectivePhase", t1, t2):
        """Pixel offsets ``(du, dv)`` where this phase is ``2 pi t1`` and ``other`` ``2 pi t2``.

        The projective part is inverted exactly (a 2 x 2 linear system per
        point), the radial term by fixed-point steps (it moves a point by
        under a pixel, and each step divides what is left by ``1 / (3 |k|)``).
        """
        p1 = 2 * np.pi * np.asarray(t1, dtype=float)
        p2 = 2 * np.pi * np.asarray(t2, dtype=float)
        m11, m12, r1 = self.a - p1 * self.g, self.b - p1 * self.h, p1 - self.c
        m21, m22, r2 = other.a - p2 * other.g, other.b - p2 * other.h, p2 - other.c
        det = m11 * m22 - m12 * m21
        x = (m22 * r1 - m12 * r2) / det
        y = (m11 * r2 - m21 * r1) / det
        if not self.radial:
            return x, y
        su, sv = self.half_size
        k = self.radial / (su * su + sv * sv)
        du, dv = x, y
        for _ in range(4):
            scale = 1.0 + k * (du * du + dv * dv)
            du, dv = x / scale, y / scale
        return du, dv


@dataclass(frozen=True)
class FitStatistics:
    """What the covariance of a projective fit is made of, per axis.

    ``normals[i]`` is the axis's weighted normal matrix ``J W J^T`` (weights
    ``|field|^2`` times the biweight), ``mean_sq[i]`` its weighted mean
    squared residual (rad^2), ``dof_scale[i]`` the sum of weights over the
    degrees of freedom and ``inflation[i]`` the noise correlation factor.
    """

    normals: tuple
    mean_sq: tuple
    dof_scale: tuple
    inflation: tuple
    free: np.ndarray
    sigma_x: tuple = (1.0, 1.0)
    normals_sq: tuple = ()

    def noise_covariance(self, noise_var: float) -> np.ndarray | None:
        """The parameters' covariance for white pixel noise of variance ``noise_var``.

        A sample of a band-passed field ``z`` (Gaussian low-pass of spatial
        width ``sigma_x``, unit gain) carries a phase noise of variance
        ``s = noise_var / (8 pi sigma_x^2 |z|^2)``, times the correlation
        factor of :attr:`inflation` (so that the information is that of the
        continuous field, ``2 / noise_var`` times the integral of
        ``|z|^2 J J^T``).  The fit weighs the samples by ``|z|^2`` times the
        biweight ``b``, so its covariance is the sandwich
        ``A^-1 (sum_i s_i N2_i) A^-1``, ``A`` the fit's normal matrix and
        ``N2_i`` that of the weights ``|z|^2 b^2``: the biweight's
        down-weighting of samples with a large residual costs less precision
        than the inverse of ``A`` alone says (that overstated the scatter of
        rvec by about 1.3 to 1.5).
        """
        idx = np.flatnonzero(self.free)
        a = sum(self.normals)[np.ix_(idx, idx)]
        b = np.zeros_like(a)
        for nn2, sx, infl in zip(self.normals_sq, self.sigma_x, self.inflation, strict=True):
            b += nn2[np.ix_(idx, idx)] * (noise_var / (8 * np.pi * sx * sx) * infl)
        try:
            a_inv = np.linalg.inv(a)
        except np.linalg.LinAlgError:
            return None
        cov = np.zeros_like(self.normals[0])
        cov[np.ix_(idx, idx)] = a_inv @ b @ a_inv
        return cov

    def covariance(self, floor=(0.0, 0.0)) -> np.ndarray | None:
        """The parameters' covariance, the part ``floor`` (rad^2, per axis) of the mean
        squared residual that the exact model image shows too taken out.

        The residual of a noise-free image (the code's missing dots, the
        band-pass's own response to the perspective) repeats from frame to
        frame: it biases, it does not scatter.  At least
        :data:`KEPT_RESIDUAL` of the residual is kept, so that a noise-free
        image still states the size of what the model leaves.
        """
        normal = np.zeros_like(self.normals[0])
        for nn, ms, scale, infl, fl in zip(self.normals, self.mean_sq, self.dof_scale,
                                           self.inflation, floor, strict=True):
            noise = max(ms - fl, KEPT_RESIDUAL * ms)
            normal += nn / max(noise * scale * infl, 1e-300)
        return _inverse_free(normal, self.free)


def _inverse_free(normal: np.ndarray, free: np.ndarray) -> np.ndarray | None:
    """The inverse of the normal matrix over the free parameters (0 elsewhere)."""
    idx = np.flatnonzero(free)
    cov = np.zeros_like(normal)
    try:
        cov[np.ix_(idx, idx)] = np.linalg.inv(normal[np.ix_(idx, idx)])
    except np.linalg.LinAlgError:
        return None
    return cov


#: Gaussian blurs (pixels) tried on the model image by :func:`pixel_noise`,
#: before a golden-section search between the neighbours of the best.
NOISE_BLURS = (0.0, 0.4, 0.7, 1.0, 1.5, 2.2, 3.0)


def pixel_noise(image: np.ndarray, model: np.ndarray, *, margin: int = 8) -> float | None:
    """Standard deviation (grey levels) of an image's noise about its model image.

    ``model`` is the exact image of the target at the measured pose
    (coverage, 0 to 1).  It is blurred by a Gaussian (its exact transfer
    function, by FFT), scaled and offset to the image by least squares, and
    the robust spread (1.4826 MAD) of what is left, ``margin`` pixels in
    from the borders, is the noise.  The blur is the one whose fit leaves
    the least squares: the best of :data:`NOISE_BLURS`, then a golden-section
    search to 0.005 pixel (a blur 0.05 pixel off left a spread 26 % above the
    noise at 0.5 % of the contrast).  A blur that is not Gaussian,
    illumination or dust leave more than noise: the estimate is then high,
    the uncertainties conservative.  None when the image is too small.
    """
    import scipy.fft as sfft

    h, w = model.shape
    if min(h, w) <= 2 * margin + 8:
        return None
    img = np.asarray(image, dtype=np.float64)[margin:-margin, margin:-margin].ravel()
    spec = sfft.rfft2(np.asarray(model, dtype=np.float64), workers=1)
    f2 = sfft.fftfreq(h)[:, None] ** 2 + sfft.rfftfreq(w)[None, :] ** 2

    def residual(sigma: float) -> np.ndarray:
        m = sfft.irfft2(spec * np.exp(-2 * (np.pi * sigma) ** 2 * f2), s=(h, w), workers=1)
        m = m[margin:-margin, margin:-margin].ravel()
        design = np.column_stack([m, np.ones_like(m)])
        coef, *_ = np.linalg.lstsq(design, img, rcond=None)
        return img - design @ coef

    def cost(sigma: float) -> float:
        r = residual(sigma)
        return float(r @ r)

    costs = [cost(sg) for sg in NOISE_BLURS]
    k = int(np.argmin(costs))
    lo = NOISE_BLURS[max(k - 1, 0)]
    hi = NOISE_BLURS[min(k + 1, len(NOISE_BLURS) - 1)]
    ratio = (math.sqrt(5) - 1) / 2
    a, b = hi - ratio * (hi - lo), lo + ratio * (hi - lo)
    ca, cb = cost(a), cost(b)
    while hi - lo > 0.005:
        if ca < cb:
            hi, b, cb = b, a, ca
            a = hi - ratio * (hi - lo)
            ca = cost(a)
        else:
            lo, a, ca = a, b, cb
            b = lo + ratio * (hi - lo)
            cb = cost(b)
    r = residual(0.5 * (lo + hi))
    return float(1.4826 * median(np.abs(r - median(r))))


def with_noise(pair, noise_var: float):
    """The pair with the covariance of white pixel noise of variance ``noise_var``."""
    cov = pair[0].stats.noise_covariance(noise_var)
    if cov is None:
        return pair
    return tuple(replace(pl, params_cov=cov, cov=np.array(cov[3 * i:3 * i + 3, 3 * i:3 * i + 3]))
                 for i, pl in enumerate(pair))


#: Least fraction of a fit's mean squared residual counted as noise, whatever the
#: model image explains of it (:meth:`FitStatistics.covariance`).
KEPT_RESIDUAL = 0.1


def with_residual_floor(pair, floor):
    """The pair with its covariance recomputed without the model's own residual ``floor``."""
    cov = pair[0].stats.covariance(floor)
    if cov is None:
        return pair
    return tuple(replace(pl, params_cov=cov, cov=np.array(cov[3 * i:3 * i + 3, 3 * i:3 * i + 3]))
                 for i, pl in enumerate(pair))


def model_residual(model_image: np.ndarray, pair, sigma_f) -> tuple[float, float]:
    """The weighted mean squared residual (rad^2, per axis) of the model fitted to an
    exact image of the target at the measured pose (a prepared image).

    The fit starts from the measured pair, on samples dechirped along it.
    """
    h, w = model_image.shape
    r2 = (w * w + h * h) / 4.0
    params = np.asarray(pair[0].params, dtype=float)
    radial = params.size > 8
    free = pair[0].stats.free
    axes = [dechirped_samples(model_image, pl, sf) for pl, sf in zip(pair, sigma_f,
                                                                     strict=True)]
    _unit_weights(axes, r2)
    fitted = _gauss_newton(params, axes, free, r2, radial, (1.0,), 2)
    if fitted is None:
        return (0.0, 0.0)
    out = []
    for i, ax in enumerate(axes):
        phi, _ = _model(fitted, ax["du"], ax["dv"], i, r2, radial)
        res = ax["angle"] - phi
        res -= 2 * np.pi * np.rint(res / (2 * np.pi))
        wt = ax["mag2"] * ax["robust"]
        out.append(float(wt @ (res * res)) / max(float(wt.sum()), 1e-300))
    return out[0], out[1]


def pair_from_params(params, cov, planes, *, rms=(0.0, 0.0), amplitude=None, samples=None,
                     stats=None):
    """The two :class:`ProjectivePhase` of a joint parameter vector."""
    p = np.asarray(params, dtype=float)
    k = float(p[8]) if p.size > 8 else 0.0
    out = []
    for i, pl in enumerate(planes):
        sl = slice(3 * i, 3 * i + 3)
        out.append(ProjectivePhase(
            float(p[3 * i]), float(p[3 * i + 1]), float(p[3 * i + 2]),
            np.array(cov[sl, sl]) if cov is not None else pl.cov,
            float(rms[i]), pl.amplitude if amplitude is None else float(amplitude[i]),
            pl.samples if samples is None else int(samples[i]), radial=k,
            half_size=pl.half_size, g=float(p[6]), h=float(p[7]), axis=i,
            params=tuple(float(v) for v in p), params_cov=cov, stats=stats))
    return out[0], out[1]


# -- the peak search ---------------------------------------------------------------
def find_tilted_peaks(spec: np.ndarray, shape, *, min_period: float = 4.0,
                      max_period: float = 40.0, candidates: int = 20,
                      coded: bool = True) -> phase.LatticePeaks | None:
    """The two fundamental peaks of a lattice seen tilted (not square in the image).

    As :func:`phasepose.phase.find_lattice_peaks`, whose grid and helpers it
    uses, but the second fundamental is searched among the spectral maxima
    rather than at the first turned by 90 degrees: every pair of the
    ``candidates`` strongest maxima (and their multiples by 3/2 and 3, the
    code's sub-harmonics) whose lengths differ by at most ``cos``
    :data:`MAX_TILT` and whose angle is within :data:`MAX_SKEW` of a right
    angle is scored by the pair's amplitude times the presence of the
    code's comb ``(i f1 + j f2) / 3``; a pair of diagonal harmonics sees the
    true fundamentals at its half sum and difference and scores nothing.
    The winner is reduced (Lagrange) to the shortest basis of its lattice.
    A plain lattice (``coded`` False, a periodic target of SPEC section 7)
    has no comb: its maxima are tried as fundamentals only, and a pair is
    scored by its amplitude.
    """
    h, w = shape
    grid = phase._search_grid(h, w, spec.shape[1], min_period, max_period)
    if grid is None:
        return None
    blk, kept, n_cols = grid.blk, grid.kept, grid.n_cols
    amp = np.abs(spec[kept][:, :n_cols])
    rows_max = amp.reshape(kept.size // blk, blk, n_cols).max(axis=1)
    bamp = rows_max[:, 0::blk].copy()
    for j in range(1, blk):
        np.maximum(bamp, rows_max[:, j::blk], out=bamp)
    padded = np.pad(bamp, 1, mode="wrap")
    neigh = np.max([padded[1 + di:padded.shape[0] - 1 + di, 1 + dj:padded.shape[1] - 1 + dj]
                    for di in (-1, 0, 1) for dj in (-1, 0, 1)], axis=0)
    peaks = (bamp == neigh) & grid.allowed
    iv, iu = np.nonzero(peaks)
    if iv.size < 2:
        return None
    order = np.argsort(bamp[iv, iu])[::-1][:candidates]
    clutter = median(bamp[grid.allowed]) + 1e-30
    ring_level = phase._medians(bamp.ravel(), grid.ring, 32, clutter) + 1e-30
    bv, bu = iv[order], iu[order]
    blocks = amp.reshape(kept.size // blk, blk, n_cols // blk, blk)[bv, :, bu, :]
    r, c = np.divmod(blocks.reshape(bv.size, -1).argmax(axis=1), blk)
    row, col = kept[bv * blk + r], bu * blk + c
    g = np.stack([col / w, np.where(row < h / 2.0, row, row - h) / h], axis=1)

    def amplitude_at(f):
        f = np.where(f[..., :1] < 0, -f, f)
        ku = np.rint(f[..., 0] * w).astype(int)[..., None]
        kv = np.rint(f[..., 1] * h).astype(int)[..., None]
        return phase._abs_at(spec, h, ku + phase._NEAR_U, kv + phase._NEAR_V).max(axis=-1)

    def clutter_at(f):
        rad = np.hypot(f[..., 0], f[..., 1])
        return ring_level[np.clip(np.digitize(rad, grid.ring_edges) - 1, 0, 31)]

    n = g.shape[0]
    i, j, s, m = np.meshgrid(np.arange(n), np.arange(n), [1.0, -1.0],
                             [1.0, 1.5, 3.0] if coded else [1.0], indexing="ij")
    i, j, s, m = i.ravel(), j.ravel(), s.ravel(), m.ravel()
    f1 = g[i] * m[:, None]
    f2 = g[j] * (s * m)[:, None]
    r1, r2 = np.hypot(*f1.T), np.hypot(*f2.T)
    cross = f1[:, 0] * f2[:, 1] - f1[:, 1] * f2[:, 0]
    sin_angle = cross / np.maximum(r1 * r2, 1e-30)
    ok = (i != j) & (cross > 0) & (sin_angle >= math.cos(MAX_SKEW))
    ok &= (np.minimum(r1, r2) >= 1.0 / max_period) & (np.maximum(r1, r2) <= 1.0 / min_period)
    ok &= np.minimum(r1, r2) >= math.cos(MAX_TILT) * np.maximum(r1, r2)
    if not ok.any():
        return None
    f1, f2 = f1[ok], f2[ok]
    pts = np.stack([f1, f2, f1 / 3, f2 / 3, 2 * f1 / 3, 2 * f2 / 3, (f1 + f2) / 2,
                    (f1 - f2) / 2, (f1 + f2) / 3, (f1 - f2) / 3, (2 * f1 + f2) / 3,
                    (f1 + 2 * f2) / 3], axis=1)
    vals = amplitude_at(pts)
    pair = np.sqrt(vals[:, 0] * vals[:, 1])
    comb_pts = np.concatenate([pts[:, 2:6], pts[:, 8:12]], axis=1)
    comb = np.concatenate([vals[:, 2:6], vals[:, 8:12]], axis=1)
    floor = np.maximum(phase.COMB_OVER_CLUTTER * clutter_at(comb_pts),
                       phase.COMB_OVER_PAIR * pair[:, None])
    presence = np.prod(np.minimum(1.0, comb / floor), axis=1) if coded else 1.0
    finer = np.minimum(vals[:, 6], vals[:, 7]) > phase.DIAGONAL_HARMONIC * pair
    score = np.where(finer, 0.0, pair * presence)
    best = int(np.argmax(score))
    if not score[best] > 0:
        return None
    a, b = _reduce(f1[best], f2[best])
    a = phase._refine_peak(spec, shape, a, blk)
    b = phase._refine_peak(spec, shape, b, blk)
    a, b = (-v if v[0] < 0 or (v[0] == 0 and v[1] < 0) else v for v in (a, b))
    strength = 0.5 * float(vals[best, 0] + vals[best, 1]) / clutter
    return phase.LatticePeaks(a, b, strength)


def _reduce(a: np.ndarray, b: np.ndarray):
    """The shortest basis (Lagrange reduction) of the lattice of ``a`` and ``b``."""
    a, b = np.array(a, float), np.array(b, float)
    for _ in range(16):
        if a @ a > b @ b:
            a, b = b, a
        mu = round(float(a @ b) / float(a @ a))
        if mu == 0:
            break
        b = b - mu * a
    return a, b


# -- the fit -------------------------------------------------------------------------
def _samples(lb: Lobe, cu: float, cv: float) -> dict:
    """The coarse samples of a lobe the plane fit uses (every other one on large lobes,
    as :func:`phasepose.phase.fit_phase_planes` takes them)."""
    if min(lb.field.shape) >= 2 * phase.MIN_FIT_SIDE:
        lb = replace(lb, field=lb.field[::2, ::2], u_grid=lb.u_grid[::2], v_grid=lb.v_grid[::2])
    mv, mu = lb.field.shape
    z = lb.with_carrier()
    mag = np.abs(z).ravel()
    h, w = lb.shape
    return dict(du=np.tile(lb.u_grid - cu, mv), dv=np.repeat(lb.v_grid - cv, mu),
                angle=np.angle(z).ravel(), mag=mag, mag2=mag * mag, sigma_f=lb.sigma_f,
                cell=(w / mu) * (h / mv))


def central_gradient(lb: Lobe, reach: float = 0.25) -> tuple[float, float]:
    """:func:`phasepose.phase.start_gradient` over the samples within ``reach`` of the
    half diagonal: under a strong perspective the frequency of the whole
    field's lobe is not that of its centre."""
    return start_gradient(lb, reach)


def _unit_weights(axes, r2: float) -> None:
    """Start each axis's samples (:func:`dechirped_samples`, ``_samples``) with
    unit robust weights and their radius from the centre in units of ``sqrt(r2)``."""
    for ax in axes:
        ax["robust"] = np.ones(ax["du"].size)
        ax["radius"] = np.sqrt((ax["du"] ** 2 + ax["dv"] ** 2) / r2)


def dechirped_samples(image: np.ndarray, model: ProjectivePhase, sigma_f: float) -> dict:
    """Samples of one lattice phase taken along a fitted model (a band-pass that follows it).

    The prepared image is demodulated by the model's phase at every pixel,
    ``z = image exp(-i Phi)``, low-passed by the lobe's Gaussian (the same
    ``sigma_f``, so the same noise and the same rejection of the code's
    comb at ``f0 / 3``) and read on a grid of about ``sigma_x`` pixels:
    the angle of the result is the model's residual, so the sample's phase
    is ``Phi + angle(z)``.  Unlike the fixed band-pass of
    :func:`phasepose.phase.lobe`, it keeps its full amplitude wherever the
    model is right, however the lattice frequency varies over the field.
    The dot transfer is not divided out: the code's missing dots bias the
    phase by about 1e-3 pixel, far below what a pose from a tilt needs.
    """
    import scipy.fft as sfft

    h, w = image.shape
    cu, cv = (w - 1) / 2.0, (h - 1) / 2.0
    phi = model((np.arange(w) - cu)[None, :], (np.arange(h) - cv)[:, None])
    # In float32 (a phase of a few hundred rad to 2e-5 rad): twice as fast.
    phi32 = phi.astype(np.float32)
    z = np.empty(phi.shape, np.complex64)
    z.real = image * np.cos(phi32)
    z.imag = image * -np.sin(phi32)
    spec = sfft.fft2(z, workers=1)
    # The Gaussian low-pass cut at 3.5 sigma, inverse-transformed at the
    # box's own size, as phase.lobe does with its carrier at 0.
    hu = int(math.ceil(3.5 * sigma_f * w))
    hv = int(math.ceil(3.5 * sigma_f * h))
    mu = sfft.next_fast_len(2 * hu + 1)
    mv = sfft.next_fast_len(2 * hv + 1)
    ku = np.arange(-hu, hu + 1)
    kv = np.arange(-hv, hv + 1)
    vals = spec[np.ix_(kv % h, ku % w)].astype(np.complex128)
    vals *= np.exp(-((kv / h) ** 2) / (2 * sigma_f**2))[:, None]
    vals *= np.exp(-((ku / w) ** 2) / (2 * sigma_f**2))[None, :]
    box = np.zeros((mv, mu), dtype=np.complex128)
    box[np.ix_(kv % mv, ku % mu)] = vals
    field = sfft.ifft2(box) * (mu * mv / (w * h))
    gu, gv = np.arange(mu) * (w / mu) - cu, np.arange(mv) * (h / mv) - cv
    grid_phi = model(gu[None, :], gv[:, None])
    zz = field.ravel()
    mag = np.abs(zz)
    return dict(du=np.tile(gu, mv), dv=np.repeat(gv, mu),
                angle=(grid_phi + np.angle(field)).ravel(), mag=mag, mag2=mag * mag,
                sigma_f=sigma_f, cell=(w / mu) * (h / mv))


def _model(params, du, dv, i, r2, radial):
    """Phase of axis ``i`` and its Jacobian rows (n_params, N) at the samples."""
    a, b, c = params[3 * i:3 * i + 3]
    g, h = params[6], params[7]
    k = params[8] if radial else 0.0
    rho = (du * du + dv * dv) / r2
    scale = 1.0 + k * rho
    x, y = du * scale, dv * scale
    den = 1.0 / (1.0 + g * x + h * y)
    phi = (a * x + b * y + c) * den
    jac = np.zeros((params.size, du.size))
    jac[3 * i] = x * den
    jac[3 * i + 1] = y * den
    jac[3 * i + 2] = den
    jac[6] = -phi * x * den
    jac[7] = -phi * y * den
    if radial:
        jac[8] = ((a - phi * g) * du + (b - phi * h) * dv) * rho * den
    return phi, jac


#: Fractions of the half diagonal within which the first Gauss-Newton
#: iterations take their samples: a plane fitted over the whole field can be
#: turns off at its edges under a strong perspective, and the model grows
#: out from the centre, where it is right, on the right turn of the phase.
REACH = (0.25, 0.4, 0.55, 0.7, 0.85, 1.0)
#: The reaches of the passes on dechirped samples (:func:`dechirped_samples`).
DECHIRP_REACH = (0.6, 0.85, 1.0, 1.0)


def fit_projective(lobes, planes, *, perspective: bool = True, iterations: int = 9,
                   reach=REACH, image=None):
    """Fit the projective phase model to both lobes, from the fitted planes.

    Parameters
    ----------
    lobes : pair of Lobe
        The band-passed lobes (:func:`phasepose.phase.lobe`).
    planes : pair of PhasePlane
        The planes fitted to them (:func:`phasepose.phase.fit_phase_planes`):
        with a radial term, the model has one too, free.  The start is taken
        from the lobes' central samples (:func:`central_gradient`).
    perspective : bool
        Fit the perspective terms ``g, h`` (a pinhole); False keeps them at 0
        (a telecentric lens: the model is then the planes', refitted).
    iterations : int
        Gauss-Newton iterations on the lobes' samples (without ``image``);
        the first ones use the samples within the fractions ``reach`` of the
        half diagonal only, so that the wrapped residuals far from the
        centre are taken on the right turn.
    reach : sequence of float
        Those fractions (:data:`REACH`).
    image : ndarray, optional
        The prepared image (:func:`phasepose.phase.prepare`).  With it and a
        perspective, the samples are then taken along the fitted model
        (:func:`dechirped_samples`) and the model refitted:
        a band-pass fixed at the centre's frequency loses the edges of a
        strongly foreshortened field, where the lattice frequency has moved
        by tens of percent.  The lobes then serve only the centre (the
        first two ``reach``), and the dechirped samples the growing reaches
        of :data:`DECHIRP_REACH`.

    Returns
    -------
    (ProjectivePhase, ProjectivePhase) or None
        None when the normal equations are singular.

    Notes
    -----
    Weights and robustness are those of the plane fit: ``|field|^2`` (the
    inverse phase-noise variance) times a Tukey biweight of the
    amplitude-scaled residual (scale by the MAD, re-estimated at each
    iteration); residuals are wrapped against the current model.  The
    covariance is the inverse of the weighted normal matrix, each axis's
    rows scaled by its residual variance and the whole inflated, as for the
    planes, by the area over which the band-pass correlates the noise.
    """
    h, w = lobes[0].shape
    cu, cv = (w - 1) / 2.0, (h - 1) / 2.0
    su, sv = w / 2.0, h / 2.0
    r2 = su * su + sv * sv
    radial = bool(planes[0].radial)
    axes = [_samples(lb, cu, cv) for lb in lobes]
    params = np.array([planes[0].a, planes[0].b, planes[0].c, planes[1].a, planes[1].b,
                       planes[1].c, 0.0, 0.0] + ([planes[0].radial] if radial else []))
    free = np.ones(params.size, bool)
    if not perspective:
        free[6:8] = False
    _unit_weights(axes, r2)
    for i, ax in enumerate(axes):
        # The gradient and phase at the centre from the central samples alone.
        params[3 * i:3 * i + 2] = central_gradient(lobes[i], reach[0])
        near = ax["radius"] <= reach[0]
        lin = params[3 * i] * ax["du"] + params[3 * i + 1] * ax["dv"]
        z = ax["mag"] * np.exp(1j * (ax["angle"] - lin))
        if near.any():
            params[3 * i + 2] = float(np.angle(np.sum(z[near])))
    dechirp = image is not None and perspective
    if dechirp:
        # The lobes only near the centre, where their band-pass fits the
        # lattice; then samples dechirped along the model, over growing reaches.
        # The radial term starts at 0 and is left free only over the whole
        # field: the planes' own (fitted to a perspective they cannot follow)
        # and a term fitted near the centre, where it is weak, both sent the
        # growth astray.
        growing = free.copy()
        if radial:
            params[8] = 0.0
            growing[8] = False
        params = _gauss_newton(params, axes, growing, r2, radial, reach[:2], 4)
        for frac in DECHIRP_REACH:
            if params is None:
                return None
            pair = pair_from_params(params, None, planes)
            axes = [dechirped_samples(image, pl, lb.sigma_f)
                    for pl, lb in zip(pair, lobes, strict=True)]
            _unit_weights(axes, r2)
            params = _gauss_newton(params, axes, free if frac >= 1.0 else growing, r2, radial,
                                   (frac,), 2)
    else:
        params = _gauss_newton(params, axes, free, r2, radial, reach, iterations)
    if params is None:
        return None
    return _finish(params, axes, free, r2, radial, planes, (h, w))


def refit_along(image: np.ndarray, pair, sigma_f, *, passes: int = 2):
    """The projective model refitted on samples dechirped along ``pair`` (a model
    fitted before: the previous frame's, when tracking a stream).

    ``image`` is prepared (:func:`phasepose.phase.prepare`), ``sigma_f`` the
    lobes' band-pass widths (cycles / pixel, per axis).  Each pass samples
    the image along the current model (:func:`dechirped_samples`) and takes
    two Gauss-Newton steps over the whole field, with the free parameters
    of ``pair``'s fit: the last passes of :func:`fit_projective`.  The
    phases' turns are those of ``pair``'s, so a target that moved by less
    than half a period keeps its phase by continuity.  None when the normal
    equations are singular.
    """
    h, w = image.shape
    r2 = (w * w + h * h) / 4.0
    params = np.asarray(pair[0].params, dtype=float)
    free = pair[0].stats.free
    radial = params.size > 8
    axes = None
    for _ in range(passes):
        current = pair_from_params(params, None, pair)
        axes = [dechirped_samples(image, pl, sf) for pl, sf in zip(current, sigma_f,
                                                                   strict=True)]
        _unit_weights(axes, r2)
        params = _gauss_newton(params, axes, free, r2, radial, (1.0,), 2)
        if params is None:
            return None
    return _finish(params, axes, free, r2, radial, pair, (h, w))


def nearest_turns(pair, previous):
    """``pair`` with each phase moved by whole turns to lie nearest ``previous``'s
    at the image centre (its constant ``c``)."""
    params = np.asarray(pair[0].params, dtype=float).copy()
    for i, (pl, prev) in enumerate(zip(pair, previous, strict=True)):
        params[3 * i + 2] += 2 * np.pi * round((prev.c - pl.c) / (2 * np.pi))
    kept = tuple(float(v) for v in params)
    return tuple(replace(pl, c=kept[3 * i + 2], params=kept) for i, pl in enumerate(pair))


def _gauss_newton(params, axes, free, r2, radial, reach, iterations):
    """Robust weighted Gauss-Newton iterations over growing reaches (None: singular)."""
    schedule = list(reach) + [reach[-1]] * max(0, iterations - len(reach))
    for it, frac in enumerate(schedule):
        normal = np.zeros((params.size, params.size))
        rhs = np.zeros(params.size)
        for i, ax in enumerate(axes):
            phi, jac = _model(params, ax["du"], ax["dv"], i, r2, radial)
            res = ax["angle"] - phi
            res -= 2 * np.pi * np.rint(res / (2 * np.pi))
            inside = ax["radius"] <= frac
            if it > 0:
                scaled = res * ax["mag"]
                used = (ax["robust"] > 0) & inside
                scale = 1.4826 * median(np.abs(scaled[used])) if used.any() else 0.0
                if scale > 0:
                    xr = scaled / (4.685 * scale)
                    ax["robust"] = np.where(np.abs(xr) < 1, (1 - xr * xr) ** 2, 0.0)
            wt = ax["mag2"] * ax["robust"] * inside
            wj = jac * wt
            normal += wj @ jac.T
            rhs += wj @ res
        step = _solve(normal, rhs, free)
        if step is None:
            return None
        params = params + step
    return params


def _finish(params, axes, free, r2, radial, planes, shape):
    """The fitted pair at ``params``, with residuals, weights and covariance."""
    h, w = shape
    rms, amp, used_n = [], [], []
    normals, normals_sq, mean_sq, dof_scale, inflations = [], [], [], [], []
    for i, ax in enumerate(axes):
        phi, jac = _model(params, ax["du"], ax["dv"], i, r2, radial)
        res = ax["angle"] - phi
        res -= 2 * np.pi * np.rint(res / (2 * np.pi))
        wt = ax["mag2"] * ax["robust"]
        total = wt.sum()
        if not total > 0:
            return None
        n_used = int(np.count_nonzero(wt > 1e-12 * wt.max()))
        wres2 = float(wt @ (res * res))
        sigma_x = 1.0 / (2 * np.pi * ax["sigma_f"])
        normals.append((jac * wt) @ jac.T)
        normals_sq.append((jac * (wt * ax["robust"])) @ jac.T)
        mean_sq.append(wres2 / total)
        dof_scale.append(total / max(n_used - (free.sum() + 1) // 2, 1))
        inflations.append(max(1.0, 4 * np.pi * sigma_x**2 / ax["cell"]))
        rms.append(math.sqrt(wres2 / total))
        amp.append(float(wt @ ax["mag"]) / total)
        used_n.append(n_used)
    stats = FitStatistics(tuple(normals), tuple(mean_sq), tuple(dof_scale), tuple(inflations),
                          free, tuple(1.0 / (2 * np.pi * ax["sigma_f"]) for ax in axes),
                          tuple(normals_sq))
    cov = stats.covariance()
    if cov is None:
        return None
    return pair_from_params(params, cov, planes, rms=rms, amplitude=amp, samples=used_n,
                            stats=stats)


def _solve(normal, rhs, free):
    """The Gauss-Newton step for the free parameters (column-scaled), None if singular."""
    idx = np.flatnonzero(free)
    nn = normal[np.ix_(idx, idx)]
    scale = np.sqrt(np.maximum(np.diag(nn), 1e-300))
    try:
        sol = np.linalg.solve(nn / np.outer(scale, scale), rhs[idx] / scale) / scale
    except np.linalg.LinAlgError:
        return None
    step = np.zeros(normal.shape[0])
    step[idx] = sol
    return step if np.all(np.isfinite(step)) else None


# -- the pose ------------------------------------------------------------------------
@dataclass(frozen=True)
class Pose3D:
    """The 6-DoF pose of SPEC section 6 from the projective phases.

    Attributes
    ----------
    rvec, tvec : ndarray (3,)
        Rodrigues vector (rad) and translation (target unit) of the most
        likely solution; ``tvec[2]`` is NaN for a telecentric camera.
    rvec_alt, tvec_alt : ndarray (3,)
        The other solution of the tilt's two-fold ambiguity (the tilt's
        mirror image about the optical axis).
    tilt : float
        Angle (rad) between the optical axis and the target's normal, ``[0, pi/2)``.
    ambiguous : bool
        The image cannot tell the two solutions apart: telecentric, or a
        perspective too weak against its uncertainty (``z <``
        :data:`AMBIGUITY_Z`), while the two solutions differ by more than 3
        standard deviations.
    z : float
        How far the measurement lies from midway between the two solutions'
        predictions towards this one, in standard deviations (0 telecentric).
    chi2 : float
        The pose fit's chi-square (8 phase homography parameters, 6 pose
        parameters: 2 degrees of freedom; large when the focal length does
        not fit the image or the model leaves more than noise); NaN telecentric.
    x, y, theta, pixel_size : float
        The target point at the principal point, the angle of the target's
        x axis there and ``1 / sqrt(|det J|)`` (SPEC section 6).
    cov : ndarray (11, 11)
        Covariance of ``(rvec, tvec, x, y, theta, pixel_size, tilt)``.
    rotation : ndarray (3, 3)
        ``R`` of ``rvec``.
    scale : float
        ``sigma_1(J)``: ``f / d``, or ``1 / s`` telecentric (pixels per unit).
    floor : (float, float) or None
        The residual (rad^2, per axis) that the fit leaves on the exact
        model image, taken out of the covariance that decides the ambiguity
        (:func:`phasepose.stages.estimate_pose_3d`); None: not measured.
    noise_var : float or None
        The pixel noise's variance (grey levels^2) that the stated
        uncertainties propagate; None: they are the fit's own.
    """

    rvec: np.ndarray
    tvec: np.ndarray
    rvec_alt: np.ndarray
    tvec_alt: np.ndarray
    tilt: float
    ambiguous: bool
    z: float
    chi2: float
    x: float
    y: float
    theta: float
    pixel_size: float
    cov: np.ndarray
    rotation: np.ndarray
    scale: float
    floor: tuple | None = None
    noise_var: float | None = None

    def _std(self, sl) -> np.ndarray:
        return np.sqrt(np.maximum(np.diag(self.cov)[sl], 0.0))

    @property
    def u_rvec(self) -> np.ndarray:
        """Standard uncertainties of the rvec components (rad)."""
        return self._std(slice(0, 3))

    @property
    def u_tvec(self) -> np.ndarray:
        """Standard uncertainties of the tvec components (target unit; z NaN telecentric)."""
        return self._std(slice(3, 6))

    @property
    def u_xy_theta_size(self) -> np.ndarray:
        """Standard uncertainties of x, y, theta, pixel size."""
        return self._std(slice(6, 10))

    @property
    def u_tilt(self) -> float:
        return float(self._std(slice(10, 11))[0])


def _frame_matrix(frame, offsets, period: float) -> np.ndarray:
    """The affine map (3x3) from the two phases ``(Phi_1, Phi_2, 1)`` to ``(X, Y, 1)``.

    Along target axis ``n`` read by plane ``i``, the line index is
    ``sign (Phi_i / 2 pi - shift - corner) + 3 offset`` (:class:`phasepose.stages.AxisFrame`).
    """
    out = np.zeros((3, 3))
    out[2, 2] = 1.0
    for row, (name, ax) in enumerate(frame.axes()):
        sgn = frame.sign[ax]
        out[row, ax] = period * sgn / (2 * np.pi)
        out[row, 2] = period * (3 * offsets[name] - sgn * (frame.shift + frame.corner[ax]))
    return out


def _geometry(params, shape, principal, frame_m):
    """Pixel-to-target homography ``G``, the point ``(x, y)`` at the principal point,
    the Jacobian ``J = d(u, v) / d(X, Y)`` there and the measured perspective ``m``."""
    h, w = shape
    cu0, cv0 = (w - 1) / 2.0, (h - 1) / 2.0
    p = params
    phases = np.array([[p[0], p[1], p[2]], [p[3], p[4], p[5]], [p[6], p[7], 1.0]])
    shift = np.array([[1.0, 0.0, -cu0], [0.0, 1.0, -cv0], [0.0, 0.0, 1.0]])
    g = frame_m @ phases @ shift
    pp = np.array([principal[0], principal[1], 1.0])
    gw = float(g[2] @ pp)
    x, y = float(g[0] @ pp) / gw, float(g[1] @ pp) / gw
    hom = np.linalg.inv(g)
    hw = float(hom[2] @ np.array([x, y, 1.0]))
    jac = (hom[:2, :2] - np.outer(pp[:2], hom[2, :2])) / hw
    return x, y, jac, np.array([g[2, 0], g[2, 1]]) / gw


def target_point(pair, frame, offsets: dict, period: float, camera: Camera,
                 shape) -> tuple[float, float]:
    """``(x, y)``: the target point (unit) at the principal point, of the fitted phases
    read in ``frame`` with ``offsets`` (as :func:`pose_from_phases` takes them)."""
    params = np.asarray(pair[0].params, dtype=float)
    x, y, _, _ = _geometry(params, shape, camera.principal_point(shape),
                           _frame_matrix(frame, offsets, period))
    return x, y


def _rotations(jac):
    """The two rotations whose 2 x 2 block is ``J / sigma_1(J)``, and ``sigma_1``.

    ``B = U diag(1, c) V^T`` with ``U, V`` rotations and ``c`` signed; the
    rotations are ``U3 Rx(+- acos c) V3^T``.
    """
    u, sv, vt = np.linalg.svd(jac)
    c = sv[1] / sv[0]
    if np.linalg.det(u) < 0:
        u[:, 1] *= -1
        c = -c
    if np.linalg.det(vt) < 0:
        vt[1] *= -1
        c = -c
    alpha = math.acos(max(-1.0, min(1.0, c)))
    u3 = np.eye(3)
    u3[:2, :2] = u
    v3t = np.eye(3)
    v3t[:2, :2] = vt
    out = []
    for a in (alpha, -alpha):
        ca, sa = math.cos(a), math.sin(a)
        rx = np.array([[1.0, 0.0, 0.0], [0.0, ca, -sa], [0.0, sa, ca]])
        out.append(u3 @ rx @ v3t)
    return out, float(sv[0])


def _pose_vector(params, shape, principal, frame_m, camera: Camera, branch: int):
    """``(rvec, tvec, x, y, theta, pixel_size, tilt)`` (11,) of one branch, and the
    measured and predicted perspective terms."""
    x, y, jac, m = _geometry(params, shape, principal, frame_m)
    rots, sigma = _rotations(jac)
    rot = rots[branch]
    t = -(rot[:, 0] * x + rot[:, 1] * y)
    if camera.telecentric:
        t[2] = math.nan
        q = np.zeros(2)
    else:
        t[2] += camera.focal_px / sigma
        q = rot[:2, 2] / (camera.focal_px * rot[2, 2])
    theta = math.atan2(jac[1, 0], jac[0, 0])
    size = 1.0 / math.sqrt(abs(float(np.linalg.det(jac))))
    vec = np.concatenate([rvec_from_rotation(rot), t, [x, y, theta, size, tilt_of(rot)]])
    return vec, m, q, rot


def _predicted_params(pose6, shape, principal, frame_inv, focal: float) -> np.ndarray:
    """The phase homography's 8 parameters ``(a1, b1, c1, a2, b2, c2, g, h)`` that the
    pose ``(rvec, t)`` predicts through a pinhole of focal length ``focal``."""
    h, w = shape
    rot = rotation_from_rvec(pose6[:3])
    cu, cv = principal
    k = np.array([[focal, 0.0, cu], [0.0, focal, cv], [0.0, 0.0, 1.0]])
    hom = k @ np.column_stack([rot[:, 0], rot[:, 1], pose6[3:6]])
    back = np.array([[1.0, 0.0, (w - 1) / 2.0], [0.0, 1.0, (h - 1) / 2.0], [0.0, 0.0, 1.0]])
    ph = frame_inv @ np.linalg.inv(hom) @ back
    ph = ph / ph[2, 2]
    return np.array([ph[0, 0], ph[0, 1], ph[0, 2], ph[1, 0], ph[1, 1], ph[1, 2], ph[2, 0],
                     ph[2, 1]])


def _pose_jacobian(fun, x: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """Central-difference Jacobian of ``fun`` at ``x``."""
    cols = []
    for j in range(x.size):
        dx = np.zeros(x.size)
        dx[j] = steps[j]
        cols.append((fun(x + dx) - fun(x - dx)) / (2 * steps[j]))
    return np.column_stack(cols)


def _fit_pose(measured, cov8, start, predict, iterations: int = 8):
    """Weighted Gauss-Newton of the pose ``(rvec, t)`` to the measured phase homography.

    Returns ``(pose6, chi2, cov6, predicted)``: the minimum of
    ``(measured - predict(pose))^T cov8^-1 (measured - predict(pose))``
    from ``start``, its value, the pose's covariance and the prediction.
    """
    # Whitening by the eigen-decomposition of the covariance (its scales span
    # many decades: gradients in rad / pixel, phases in rad, perspective in 1 / pixel).
    vals, vecs = np.linalg.eigh(cov8)
    keep = vals > vals.max() * 1e-18
    white = (vecs[:, keep] / np.sqrt(vals[keep])).T
    x = np.array(start, dtype=float)
    scale = np.maximum(np.abs(x), 1.0) * 1e-7
    for _ in range(iterations):
        pred = predict(x)
        jac = white @ _pose_jacobian(predict, x, scale)
        res = white @ (measured - pred)
        step, *_ = np.linalg.lstsq(jac, res, rcond=None)
        x = x + step
        if np.all(np.abs(step) <= 1e-12 * np.maximum(np.abs(x), 1.0)):
            break
    pred = predict(x)
    res = white @ (measured - pred)
    jac = white @ _pose_jacobian(predict, x, scale)
    try:
        cov6 = np.linalg.inv(jac.T @ jac)
    except np.linalg.LinAlgError:
        cov6 = np.full((6, 6), math.nan)
    return x, float(res @ res), cov6, pred, white


def _pose_covariance(cov8: np.ndarray, predict, pose6: np.ndarray) -> np.ndarray:
    """The covariance of a pose ``(rvec, t)`` fitted to parameters of covariance ``cov8``."""
    vals, vecs = np.linalg.eigh(cov8)
    keep = vals > vals.max() * 1e-18
    white = (vecs[:, keep] / np.sqrt(vals[keep])).T
    jac = white @ _pose_jacobian(predict, pose6, np.maximum(np.abs(pose6), 1.0) * 1e-7)
    try:
        return np.linalg.inv(jac.T @ jac)
    except np.linalg.LinAlgError:
        return np.full((6, 6), math.nan)


def _derived(pose6, focal: float) -> np.ndarray:
    """``(rvec, t, x, y, theta, pixel_size, tilt)`` (11,) of a pinhole pose ``(rvec, t)``."""
    rot = rotation_from_rvec(pose6[:3])
    t = pose6[3:6]
    x, y = np.linalg.solve(rot[:2, :2], -t[:2])
    depth = float(rot[2, :2] @ [x, y]) + t[2]
    jac = (focal / depth) * rot[:2, :2]
    return np.concatenate([pose6, [x, y, math.atan2(jac[1, 0], jac[0, 0]),
                                   1.0 / math.sqrt(abs(float(np.linalg.det(jac)))),
                                   tilt_of(rot)]])


def pose_from_phases(pair, frame, offsets: dict, period: float, camera: Camera,
                     shape, *, report_cov: np.ndarray | None = None) -> Pose3D:
    """The 6-DoF pose (SPEC section 6) of the fitted projective phases.

    Parameters
    ----------
    pair : (ProjectivePhase, ProjectivePhase)
        The fitted phases (:func:`fit_projective`), with their joint covariance.
    frame : phasepose.stages.AxisFrame
        How the phases map to the target axes (the global cell).
    offsets : dict
        The code index of group 0 of each axis (``"x"``, ``"y"``): the
        decoded absolute position.
    period : float
        The target's period (unit).
    camera : Camera
        The camera (focal length, principal point).
    shape : (int, int)
        The image's ``(H, W)``.
    report_cov : ndarray, optional
        The covariance of the parameters that the stated uncertainties
        (:attr:`Pose3D.cov`) propagate, when it is not the pair's own, which
        decides the ambiguity (:func:`phasepose.stages.estimate_pose_3d`:
        the noise's alone, and noise and model residual).

    Notes
    -----
    The phases give the homography from pixels to the target plane.  At the
    principal point its Jacobian is ``J = (f / d) R[:2, :2]`` (``1 / s R[:2, :2]``
    telecentric), and a rotation's 2 x 2 block has 1 for its largest
    singular value: so ``f / d = sigma_1(J)`` and ``R`` is one of the two
    completions of ``J / sigma_1(J)`` to a rotation, the tilt and its mirror
    image about the optical axis.  Telecentric, that is all the image says:
    both are given, ``ambiguous``.  With a finite focal length each is the
    start of a weighted Gauss-Newton fit of ``(R, t)`` to all eight
    parameters of the phase homography (its perspective terms, ``+- (r13,
    r23) / (f r33)`` at the principal point, carry the sign of the tilt,
    and, at small tilts, more of its size than the foreshortening does).
    The better fit is the solution; the difference of the two fits'
    chi-squares over twice their Mahalanobis distance is how far the
    measurement lies towards it from midway, in standard deviations: the
    solution is unambiguous from :data:`AMBIGUITY_Z`.  Uncertainties come
    from the fit's covariance.
    """
    params = np.asarray(pair[0].params, dtype=float)
    cov = pair[0].params_cov
    principal = camera.principal_point(shape)
    frame_m = _frame_matrix(frame, offsets, period)
    args = (shape, principal, frame_m, camera)
    vec0, _, _, _ = _pose_vector(params, *args, 0)
    alt0, _, _, _ = _pose_vector(params, *args, 1)
    scale = _rotations(_geometry(params, shape, principal, frame_m)[2])[1]
    if camera.telecentric:
        return _telecentric_pose(params, cov if report_cov is None else report_cov, args, vec0,
                                 alt0, scale)
    f = camera.focal_px
    frame_inv = np.linalg.inv(frame_m)

    def predict(x):
        return _predicted_params(x, shape, principal, frame_inv, f)

    measured, cov8 = params[:8], cov[:8, :8]
    fits = [_fit_pose(measured, cov8, v[:6], predict) for v in (vec0, alt0)]
    fits.sort(key=lambda r: r[1])
    (best, chi2, cov6, pred, white), (other, chi2_alt, _, pred_alt, _) = fits
    vec = _derived(best, f)
    if report_cov is not None:
        cov6 = _pose_covariance(report_cov[:8, :8], predict, best)
    jac = _pose_jacobian(lambda x: _derived(x, f), best, np.maximum(np.abs(best), 1.0) * 1e-7)
    cov_out = jac @ cov6 @ jac.T
    rot = rotation_from_rvec(vec[:3])
    u_rot = math.sqrt(max(float(np.trace(cov_out[:3, :3])), 0.0))

    def apart(rv):
        rel = rot.T @ rotation_from_rvec(rv[:3])
        return math.acos(max(-1.0, min(1.0, (np.trace(rel) - 1) / 2)))

    sols, _ = _rotations(_geometry(params, shape, principal, frame_m)[2])
    near = [apart(rvec_from_rotation(r)) for r in sols]
    if apart(other) <= max(3 * u_rot, 0.5 * max(near)):
        # Both starts fell into one minimum (or the mirror's fit slid most of
        # the way to it): the mirror solution is not a minimum.  It is reported
        # as the mirror image of this one's tilt, unrefined.
        mirror = (alt0 if near[0] <= near[1] else vec0)[:6]
        other, pred_alt = mirror, predict(mirror)
        res_alt = white @ (measured - pred_alt)
        chi2_alt = float(res_alt @ res_alt)
    dist = float(np.linalg.norm(white @ (pred - pred_alt)))
    z = (chi2_alt - chi2) / (2 * dist) if dist > 0 else 0.0
    alt = _derived(other, f)
    ambiguous = bool(apart(other) > 3 * u_rot and z < AMBIGUITY_Z)
    return Pose3D(vec[:3], vec[3:6], alt[:3], alt[3:6], float(vec[10]), ambiguous, float(z),
                  chi2, float(vec[6]), float(vec[7]), float(vec[8]), float(vec[9]), cov_out,
                  rot, scale)


def _telecentric_pose(params, cov, args, vec, alt, scale) -> Pose3D:
    """The pose of a telecentric view: the two completions of ``J``, ambiguous."""
    steps = np.sqrt(np.maximum(np.diag(cov), 0.0)) * 1e-2
    jac = np.zeros((vec.size, params.size))
    for j in np.flatnonzero(steps > 0):
        dp = np.zeros(params.size)
        dp[j] = steps[j]
        hi = _pose_vector(params + dp, *args, 0)[0]
        lo = _pose_vector(params - dp, *args, 0)[0]
        jac[:, j] = (hi - lo) / (2 * steps[j])
    jac = np.nan_to_num(jac, nan=0.0)
    cov_out = jac @ cov @ jac.T
    cov_out[5, :] = cov_out[:, 5] = math.nan
    rot = rotation_from_rvec(vec[:3])
    rot_alt = rotation_from_rvec(alt[:3])
    apart = math.acos(max(-1.0, min(1.0, (np.trace(rot.T @ rot_alt) - 1) / 2)))
    u_rot = math.sqrt(max(float(np.trace(cov_out[:3, :3])), 0.0))
    return Pose3D(vec[:3], vec[3:6], alt[:3], alt[3:6], float(vec[10]), bool(apart > 3 * u_rot),
                  0.0, math.nan, float(vec[6]), float(vec[7]), float(vec[8]), float(vec[9]),
                  cov_out, rot, scale)
