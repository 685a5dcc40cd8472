"""The profile step: every pixel of every present dot against one symmetric dot.

The phase planes of :mod:`phasepose.phase` come from the two fundamental
lobes of the spectrum.  That leaves most of the information of a sharp image
unused: the harmonics of the dots, the knowledge of which dots the code has
removed (42 % of them, whose pixels only add noise to a lobe), and the noise
level of each pixel (with shot noise, the dark pixels beside a dot edge are
the precise ones).  Once the image is decoded all of that is known, and this
step uses it, in the spirit of the paper's conclusion (weight by the local
signal-to-noise ratio):

1. every pixel of a present dot's cell is given its lattice coordinates from
   the planes, its offset ``f = t - round(t)`` (periods) from its dot centre,
   and one of 2 x 2 tiles of the image;
2. the pixels are accumulated, per tile, into ``B x B`` bins of ``f``
   (sums, squares, counts and the mean offset from the bin centre, to which
   each bin's mean is moved to first order), a few ``bincount`` passes;
3. the binned tiles are fitted by weighted least squares (Gauss-Newton) with
   one dot profile ``D``, the same for every tile and centro-symmetric
   (``D(f) = D(-f)``: a dot, the pixel and any symmetric blur are), scaled
   and offset per tile and shifted by ``eps(tile)``, the phase planes' error
   at the tile, affine in the tile's position.  The weights are the counts
   over the noise variance of the model level, the variance being
   ``gain * level + offset`` fitted on the bins where the profile is flat;
4. from there, one Gauss-Newton step on the pixels themselves, with the
   profile interpolated at each pixel's exact offset, gives the corrections
   of ``c``, ``a`` and ``b`` of both planes (and of their shared radial
   term), their covariance and a chi-square.

The symmetry is what ties the dot centre, hence the absolute position, to
the data: the profile itself is estimated from the image, so its blur and
dot size need not be known.  Shifts between bins are done by Fourier phase
ramps over the bin torus.  Step 4 is there because binning alone is biased
by up to a few 1e-4 pixel: the pixels of a bin and those of its mirror bin
do not sit alike within them.

This is a maximum-likelihood fit of the image model; on the simulator's
images its standard deviations come close to the Cramér-Rao bound
(:mod:`phasepose.crb`), several times below those of the planes of the lobes
alone: the measured figures are in ``docs/ROBUSTNESS.md``.

References
----------
A. N. André, P. Sandoz, B. Mauzé, M. Jacquot, G. J. Laurent, "Robust
phase-based decoding for absolute (X, Y, Θ) positioning by vision", IEEE Trans.
Instrum. Meas. 70 (2021), Section V (weighting by the local signal-to-noise
ratio), doi:10.1109/TIM.2020.3009353.  This step is not in the paper.

Examples
--------
The detector runs it after the code is read when asked to:

>>> import phasepose
>>> detector = phasepose.Detector(phasepose.Target(bits=12, period=9.0), profile=True)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .phase import _HIGHER_TERMS

__all__ = ["ProfileFit", "fit_profile"]

#: Largest error (periods) of the planes that the step corrects, 50 times the
#: lobes' noise in low light; more means the planes, the decoding or the fit
#: went wrong, and the step declines.
MAX_CORRECTION = 0.02
#: Least mean number of pixels in a bin.
MIN_PER_BIN = 8


@dataclass(frozen=True)
class ProfileFit:
    """The planes refined by the profile step.

    Attributes
    ----------
    planes : (PhasePlane, PhasePlane)
        The input planes with ``c``, ``a`` and ``b`` corrected and their
        covariance replaced by that of the fit.
    correction : ndarray (7,) or (21,)
        What was subtracted from the planes: ``(c1, a1, b1, c2, a2, b2) / 2 pi``
        in periods and periods per pixel, then the radial coefficient's
        change (0 unless refitted), then, for planes with a free polynomial
        (the ``cubic`` model), the change of its 7 terms for each plane
        (periods).
    bins, tiles : int
        ``B`` (bins per period and axis) and ``T`` (tiles per image side).
    chi2 : float
        Reduced chi-square of the fit (about 1 when the noise model holds).
    noise : (float, float, float, float)
        ``(gain, offset, low, high)`` of the fitted noise variance
        ``gain * clip(level, low, high) + offset`` (grey levels squared).

    Examples
    --------
    :func:`fit_profile` makes one; its fields are:

    >>> from dataclasses import fields
    >>> [f.name for f in fields(ProfileFit)]
    ['planes', 'correction', 'bins', 'tiles', 'chi2', 'noise']
    """

    planes: tuple
    correction: np.ndarray
    bins: int
    tiles: int
    chi2: float
    noise: tuple


def fit_profile(image: np.ndarray, planes, present, *, shift: float = 0.0,
                radial: bool = False, bins: int | None = None, tiles: int = 2,
                noise: tuple | None = None, iterations: int = 3) -> ProfileFit | None:
    """Refine two phase planes by a fit of the symmetric dot profile.

    Parameters
    ----------
    image : ndarray (H, W)
        The image (grey levels, not prepared).
    planes : (PhasePlane, PhasePlane)
        The planes of the lobes, right to a small fraction of a period.
    present : callable
        ``present(n1, n2)`` is True where the dot at integer lattice
        indices ``(n1, n2)`` (``n_i = round(Phi_i / 2 pi - shift)``) is on
        the target; broadcasting arrays.
    shift : float
        Where the dot centres are in the planes' phases, in periods: 0 for
        bright dots (centres at integer phases), 0.5 for dark ones.
    radial : bool
        Refit the planes' shared radial distortion coefficient too (the
        ``radial`` phase model).  The free polynomial terms of the ``cubic``
        model, when the planes have them, are always refitted.
    bins, tiles : int, optional
        ``B`` (64 when every bin then holds :data:`MIN_PER_BIN` pixels on
        average, else 32) and ``T``, the tiles per side of the binned fit.
    noise : tuple, optional
        The noise model (:attr:`ProfileFit.noise`) to weight by instead of
        the one fitted on this image: to measure a model image exactly as
        the image it stands for.
    iterations : int
        Gauss-Newton iterations of the binned fit; the pixel fit that
        follows takes one more step from it.

    Returns
    -------
    ProfileFit or None
        None when the image holds too few present dots, or when its
        sampling of the dot profile leaves bins of a tile empty or lies on a
        few lines of the cell (a lattice nearly aligned with the pixels at a
        near-integer period, or turned by an angle of small rational slope), or when
        the fit would move the planes by more than :data:`MAX_CORRECTION`,
        or the phase at the centre by more than six standard deviations (of
        both estimates) and 2e-3 pixel from the lobes' planes.

    Notes
    -----
    The binned fit gives the profile and a start; the result is one
    Gauss-Newton step on the pixels themselves, with the profile
    interpolated (bilinearly, which keeps it symmetric) at each pixel's
    exact lattice offset.  Binning alone leaves a bias of up to a few 1e-4
    pixel, because the pixels of a bin and of its mirror bin do not sit
    alike; the pixel step leaves only what the profile's own small,
    symmetric error makes of an uneven sampling.

    Raises
    ------
    ValueError
        If ``bins``, ``tiles`` or ``iterations`` is out of its range.

    Examples
    --------
    The planes of the phase step on a noisy image, and the dots the code says
    are present (here taken from the true pose, as the decoding step would
    have read them):

    >>> import phasepose
    >>> from phasepose import phase
    >>> target = phasepose.Target(bits=6, period=9.0)
    >>> truth = phasepose.Pose(x=300.0, y=200.0, theta=0.3, pixel_size=1.5)
    >>> camera = phasepose.Degradations(blur_sigma=1.0, black=200, white=3500, bit_depth=12,
    ...                                 shot_noise=True, read_noise=2.0)
    >>> image = phasepose.render(target, truth, (128, 128), camera, seed=1)
    >>> spec = phase.spectrum(phase.prepare(image)[0])
    >>> peaks = phase.find_lattice_peaks(spec, image.shape)
    >>> lobes = [phase.lobe(spec, image.shape, f, float(np.hypot(*f)) / 3)
    ...          for f in (peaks.f1, peaks.f2)]
    >>> planes = phase.fit_phase_planes(lobes, model="plane")
    >>> to_pixels = np.linalg.inv([[p.a, p.b] for p in planes])
    >>> def present(n1, n2):  # the node where both phases are whole turns, and its dot
    ...     turns = np.stack(np.broadcast_arrays(2 * np.pi * n1 - planes[0].c,
    ...                                          2 * np.pi * n2 - planes[1].c), axis=-1)
    ...     du, dv = np.moveaxis(turns @ to_pixels.T, -1, 0)
    ...     X, Y = truth.to_target(du + 63.5, dv + 63.5, image.shape)
    ...     return target.dot_present(np.rint(Y / 9.0).astype(int), np.rint(X / 9.0).astype(int))
    >>> fit = fit_profile(image, planes, present, tiles=1)

    The phase at the centre is closer to the truth (the centre is a third of
    a period past column 33, so ``2 pi / 3``), and its standard deviation
    smaller:

    >>> bool(abs(fit.planes[0].c - 2 * np.pi / 3) < abs(planes[0].c - 2 * np.pi / 3))
    True
    >>> bool(fit.planes[0].cov[2, 2] < planes[0].cov[2, 2] / 4)
    True
    >>> fit.bins, fit.tiles
    (32, 1)
    """
    if bins is not None and not (isinstance(bins, int) and 8 <= bins <= 256 and bins % 2 == 0):
        raise ValueError(f"bins must be an even integer from 8 to 256, got {bins!r}")
    if not (isinstance(tiles, int) and 1 <= tiles <= 16):
        raise ValueError(f"tiles must be an integer from 1 to 16, got {tiles!r}")
    if not (isinstance(iterations, int) and iterations >= 1):
        raise ValueError(f"iterations must be a positive integer, got {iterations!r}")
    h, w = image.shape
    du = np.arange(w, dtype=np.float64) - (w - 1) / 2.0
    dv = np.arange(h, dtype=np.float64) - (h - 1) / 2.0
    t1, t2 = _lattice_coordinates(planes, du, dv, shift)
    n1 = np.floor(t1 + 0.5)
    n2 = np.floor(t2 + 0.5)
    lo1, lo2 = int(n1.min()), int(n2.min())
    table = np.asarray(present(np.arange(lo1, int(n1.max()) + 1)[:, None],
                               np.arange(lo2, int(n2.max()) + 1)[None, :]), dtype=bool)
    mask = np.take(table.ravel(), ((n1 - lo1) * table.shape[1] + (n2 - lo2)).astype(np.intp))
    n_present = int(np.count_nonzero(mask))
    if bins is None:
        bins = 64 if n_present >= MIN_PER_BIN * tiles * tiles * 64 * 64 else 32
    if n_present < MIN_PER_BIN * bins * bins * tiles * tiles:
        return None
    # The present dots' pixels only, as flat arrays.
    px = _Pixels(
        f1=(t1 - n1)[mask], f2=(t2 - n2)[mask],
        du=np.broadcast_to(du[None, :], (h, w))[mask],
        dv=np.broadcast_to(dv[:, None], (h, w))[mask],
        value=np.asarray(image)[mask].astype(np.float64),
        tile=(((np.arange(h) * tiles) // h)[:, None] * tiles
              + ((np.arange(w) * tiles) // w)[None, :])[mask])
    del t1, t2, n1, n2
    nt = tiles * tiles
    while True:
        binned = _bin(px, nt, bins)
        # Every tile must sample the whole profile: a lattice nearly aligned
        # with the pixels at a near-integer period fills the bins over the
        # image but not within a tile.
        held = binned.counts.sum(axis=(1, 2)) > 0
        empty = np.mean(binned.counts[held] == 0, axis=(1, 2)).max()
        if empty <= 0.01 and not _on_few_lines(px, nt, bins, held):
            break
        if bins <= 32:
            # Fewer bins would each hold several of the few phases a lattice
            # nearly aligned with the pixels is sampled at, which the
            # first-order move to the bin centre cannot undo.
            return None
        bins //= 2
    used = binned.counts.sum(axis=(1, 2))
    tu = np.bincount(px.tile, px.du, minlength=nt) / np.maximum(used, 1)
    tv = np.bincount(px.tile, px.dv, minlength=nt) / np.maximum(used, 1)
    if noise is None:
        noise = _noise_model(binned)
    fit = _fit(binned, tu, tv, noise, iterations)
    if fit is None:
        return None
    params, profile, scale, level = fit
    step = _pixel_step(px, params, profile, scale, level, noise, planes, radial, (h, w))
    if step is None:
        return None
    params, cov, chi2 = step
    eps = np.concatenate([params[0] + params[1] * tu + params[2] * tv,
                          params[3] + params[4] * tu + params[5] * tv])
    if not np.all(np.isfinite(eps)) or np.max(np.abs(eps[np.r_[used, used] > 0])) > MAX_CORRECTION:
        return None
    # The lobes' planes are right to their noise and a small bias (up to
    # about 2e-3 pixel): a fit that disagrees by more went wrong.
    for i, pl in enumerate(planes):
        period_px = 2 * np.pi / math.hypot(pl.a, pl.b)
        sigma = math.sqrt(max(pl.cov[2, 2], 0.0) / (2 * np.pi) ** 2 + max(cov[3 * i, 3 * i], 0.0))
        if abs(params[3 * i]) > 6 * sigma + 2e-3 / period_px:
            return None
    refined = []
    for i, pl in enumerate(planes):
        p = params[3 * i:3 * i + 3]
        # Plane covariance order is (a, b, c); the fit's is (c, a, b), in periods.
        order = 3 * i + np.array([1, 2, 0])
        refined.append(replace(pl, c=pl.c - 2 * np.pi * p[0], a=pl.a - 2 * np.pi * p[1],
                               b=pl.b - 2 * np.pi * p[2],
                               radial=pl.radial - params[6] if radial else pl.radial,
                               higher=_less(pl.higher, params, i),
                               cov=(2 * np.pi) ** 2 * cov[np.ix_(order, order)]))
    return ProfileFit(tuple(refined), params, bins, tiles, chi2, noise)


def _lattice_coordinates(planes, du, dv, shift):
    """``Phi_i / 2 pi - shift`` at every pixel, for both planes.

    The same as calling the planes, in fewer passes over the image: the
    affine part as one broadcast sum, the radial term with the squared
    radius shared by both axes.
    """
    r2 = None
    out = []
    for pl in planes:
        if pl.higher:  # the free polynomial: the plane's own evaluation
            out.append(pl(du[None, :], dv[:, None]) / (2 * np.pi) - shift)
            continue
        t = (pl.a / (2 * np.pi)) * du[None, :] + ((pl.b * dv + pl.c) / (2 * np.pi) - shift)[:, None]
        if pl.radial:
            if r2 is None:
                r2 = (du * du)[None, :] + (dv * dv)[:, None]
            su, sv = pl.half_size
            k = pl.radial / ((su * su + sv * sv) * 2 * np.pi)
            t += ((k * pl.a) * du[None, :] + ((k * pl.b) * dv)[:, None]) * r2
        out.append(t)
    return out


def _on_few_lines(px, nt: int, bins: int, held) -> bool:
    """Do the pixels' offsets lie on a few lines of the cell rather than fill it?

    A lattice turned by an angle of small rational slope (or nearly aligned
    with the pixels) samples the profile along a few lines only: the bins
    are all hit, but half their area never is, and the binned profile is
    then biased by up to 1e-3 pixel.  Seen as bins of half the size left
    empty far more often than for pixels spread at random (a quarter of the
    mean count each, so ``exp(-mean / 4)`` of them).
    """
    fine = 2 * bins
    i1 = np.minimum(((px.f1 + 0.5) * fine).astype(np.intp), fine - 1)
    i2 = np.minimum(((px.f2 + 0.5) * fine).astype(np.intp), fine - 1)
    counts = np.bincount((px.tile * fine + i1) * fine + i2,
                         minlength=nt * fine * fine).reshape(nt, fine, fine)[held]
    empty = np.mean(counts == 0, axis=(1, 2))
    chance = np.exp(-counts.mean(axis=(1, 2)))
    return bool(np.any((empty > 0.25) & (empty > 4 * chance)))


def _less(higher: tuple, params: np.ndarray, axis: int) -> tuple:
    """A plane's free polynomial terms less their fitted corrections (periods to rad)."""
    n = len(higher)
    if not n or params.size < 7 + 2 * n:
        return higher
    delta = params[7 + axis * n:7 + (axis + 1) * n]
    return tuple(float(h - 2 * np.pi * d) for h, d in zip(higher, delta, strict=True))


@dataclass(frozen=True)
class _Pixels:
    """The pixels of the present dots: lattice offsets (periods), position
    (pixels from the centre), grey level and tile."""

    f1: np.ndarray
    f2: np.ndarray
    du: np.ndarray
    dv: np.ndarray
    value: np.ndarray
    tile: np.ndarray


@dataclass(frozen=True)
class _Binned:
    """Per tile and bin: count, mean (moved to the bin centre) and raw variance."""

    counts: np.ndarray
    mean: np.ndarray
    variance: np.ndarray
    slope: np.ndarray


def _bin(px: _Pixels, nt: int, bins: int) -> _Binned:
    size = nt * bins * bins
    x1 = (px.f1 + 0.5) * bins
    x2 = (px.f2 + 0.5) * bins
    b1 = np.minimum(x1.astype(np.intp), bins - 1)
    b2 = np.minimum(x2.astype(np.intp), bins - 1)
    idx = (px.tile * bins + b1) * bins + b2
    shape = (nt, bins, bins)

    def acc(weights=None):
        return np.bincount(idx, weights, minlength=size).reshape(shape)

    counts = acc()
    sums = acc(px.value)
    squares = acc(px.value * px.value)
    o1 = acc(x1 - b1 - 0.5) / bins  # offsets from the bin centre, periods
    o2 = acc(x2 - b2 - 0.5) / bins
    inv = 1.0 / np.maximum(counts, 1)
    mean = sums * inv
    var = np.maximum(squares * inv - mean * mean, 0.0) * counts / np.maximum(counts - 1, 1)
    # Empty bins: the tile's mean, until the fit puts its model there.
    tile_mean = sums.sum(axis=(1, 2)) / np.maximum(counts.sum(axis=(1, 2)), 1)
    mean = np.where(counts > 0, mean, tile_mean[:, None, None])
    # Move each bin's mean from its pixels' mean offset to the bin centre
    # (first order, with the slope from the neighbouring bins).
    g1 = (np.roll(mean, -1, axis=1) - np.roll(mean, 1, axis=1)) * (bins / 2.0)
    g2 = (np.roll(mean, -1, axis=2) - np.roll(mean, 1, axis=2)) * (bins / 2.0)
    mean = mean - g1 * o1 * inv - g2 * o2 * inv
    return _Binned(counts, mean, var, np.hypot(g1, g2))


def _pixel_step(px: _Pixels, params, profile, scale, level, noise, planes, radial, shape):
    """One Gauss-Newton step of the profile fit on the pixels themselves.

    Starts from the binned fit's plane corrections ``params`` and its
    profile, scales and levels (kept).  Returns the corrections, laid out as
    :attr:`ProfileFit.correction` (six for the planes, the radial
    coefficient's, 0 unless ``radial``, then the free polynomial terms' when
    the planes have them), the covariance of the fitted ones (the six plane
    corrections first) and the reduced chi-square.
    """
    h, w = shape
    bins = profile.shape[0]
    k = np.fft.fftfreq(bins, 1.0 / bins)
    k[bins // 2] = 0.0
    spec = np.fft.fft2(profile)
    # Profile and gradient tables in float32 (the step is a small
    # correction), with the first row and column repeated after the last so
    # that the four corners of a cell need no wrapping: (3, (B+1)^2).
    tables = np.stack([profile, np.fft.ifft2(spec * (2j * np.pi * k[:, None])).real,
                       np.fft.ifft2(spec * (2j * np.pi * k[None, :])).real]).astype(np.float32)
    tables = np.concatenate([tables, tables[:, :1]], axis=1)
    tables = np.concatenate([tables, tables[:, :, :1]], axis=2).reshape(3, -1)
    f32 = np.float32
    e1 = params[0] + params[1] * px.du + params[2] * px.dv
    e2 = params[3] + params[4] * px.du + params[5] * px.dv
    # Bin centres are at (j + 0.5) / B - 0.5: grid coordinate of an offset.
    x1 = ((px.f1 - e1 + 0.5) * bins - 0.5).astype(f32)
    x2 = ((px.f2 - e2 + 0.5) * bins - 0.5).astype(f32)
    j1 = np.floor(x1)
    j2 = np.floor(x2)
    a1 = x1 - j1
    a2 = x2 - j2
    base = (j1.astype(np.int32) % bins) * (bins + 1) + j2.astype(np.int32) % bins
    n = px.f1.size
    radial = bool(radial)
    n_higher = len(planes[0].higher) if planes[0].higher and planes[1].higher else 0
    # One row a fitted parameter (contiguous): the six plane corrections, the
    # radial coefficient if refitted, then each plane's free polynomial terms.
    first_higher = 7 if radial else 6
    jac = np.empty((first_higher + 2 * n_higher, n), dtype=f32)
    b1 = 1 - a1
    val = np.take(tables, base, axis=1) * (b1 * (1 - a2))
    val += np.take(tables, base + 1, axis=1) * (b1 * a2)
    base += bins + 1
    val += np.take(tables, base, axis=1) * (a1 * (1 - a2))
    val += np.take(tables, base + 1, axis=1) * (a1 * a2)
    d, g1, g2 = val
    s = scale.astype(f32)[px.tile]
    model = s * d + level.astype(f32)[px.tile]
    resid = px.value.astype(f32) - model
    gain, offset, low, high = noise
    wt = 1.0 / (f32(gain) * np.clip(model, low, high) + f32(offset))
    du, dv = px.du.astype(f32), px.dv.astype(f32)
    sg1, sg2 = -s * g1, -s * g2
    for row, sg in ((0, sg1), (3, sg2)):
        jac[row] = sg
        np.multiply(sg, du, out=jac[row + 1])
        np.multiply(sg, dv, out=jac[row + 2])
    if radial:
        su, sv = w / 2.0, h / 2.0
        rho = (du * du + dv * dv) * f32(1.0 / ((su * su + sv * sv) * 2 * np.pi))
        jac[6] = rho * (sg1 * (f32(planes[0].a) * du + f32(planes[0].b) * dv)
                        + sg2 * (f32(planes[1].a) * du + f32(planes[1].b) * dv))
    if n_higher:
        su, sv = planes[0].half_size
        x, y = du * f32(1.0 / su), dv * f32(1.0 / sv)
        for axis, sg in ((0, sg1), (1, sg2)):
            for term, (i, j) in enumerate(_HIGHER_TERMS[:n_higher]):
                jac[first_higher + axis * n_higher + term] = sg * (x**i) * (y**j)
    weighted = jac * wt
    normal = (weighted @ jac.T).astype(np.float64)
    rhs = (weighted @ resid).astype(np.float64)
    norm = np.sqrt(np.maximum(np.diag(normal), 1e-300))
    try:
        inv = np.linalg.inv(normal / np.outer(norm, norm)) / np.outer(norm, norm)
    except np.linalg.LinAlgError:
        return None
    step = inv @ rhs
    out = np.zeros(7 + 2 * n_higher)
    out[:6] = params + step[:6]
    if radial:
        out[6] = step[6]
    out[7:] = step[first_higher:]
    dof = max(n - jac.shape[0], 1)
    after = resid - step.astype(f32) @ jac
    chi2 = float(np.dot(wt * after, after)) / dof
    return out, inv, chi2


def _noise_model(b: _Binned) -> tuple[float, float, float, float]:
    """``(gain, offset, low, high)``: the pixel noise variance against the grey level.

    The variance is ``gain * clip(level, low, high) + offset``, fitted on the
    bins where the profile is flat enough that the spread of the pixels'
    positions in the bin adds less than a quarter of the noise variance to
    their scatter; ``low`` and ``high`` are the range of levels of those
    bins, beyond which the line is not extrapolated.
    """
    bins = b.counts.shape[1]
    spread = (b.slope / (bins * math.sqrt(12.0))) ** 2
    flat = (b.counts >= 4) & (spread < 0.25 * b.variance)
    ok = b.counts >= 2
    span = float(np.ptp(b.mean[ok])) if np.any(ok) else 0.0
    # No variance below (1e-4 of the signal range)^2: on a noise-free image
    # the flat bins' scatter is nil (or float rounding) and only the
    # binning's own error is left, the same in every bin.
    least = max((1e-4 * span) ** 2, 1e-30)
    if np.count_nonzero(flat) < 10:
        level = float(np.median(b.variance[ok])) if np.any(ok) else 1.0
        return 0.0, max(level, least), 0.0, 0.0
    x, y, wt = b.mean[flat], b.variance[flat], b.counts[flat]
    low, high = float(x.min()), float(x.max())
    gain = -1.0
    if high - low > 0.5 * span:  # a line needs levels across the range
        a = np.stack([x, np.ones_like(x)], axis=1)
        gain, offset = np.linalg.lstsq(a * np.sqrt(wt)[:, None], y * np.sqrt(wt), rcond=None)[0]
    if gain < 0 or gain * low + offset < least:
        # No rising line fits: one variance for all levels.
        gain, offset = 0.0, float(np.average(y, weights=wt))
    return float(gain), float(max(offset, least - gain * low)), low, high


def _fit(b: _Binned, tu, tv, noise, iterations):
    """Gauss-Newton fit of one symmetric profile to all tiles; see the module notes.

    Parameters: the six plane corrections (periods, periods/pixel) and a
    scale and an offset per tile.  Returns ``(params, profile, scale,
    level)``, the profile on the bin centres.
    """
    nt, bins, _ = b.mean.shape
    k = np.fft.fftfreq(bins, 1.0 / bins)
    k[bins // 2] = 0.0  # the Nyquist term is neither shifted nor differentiated
    k1, k2 = k[None, :, None], k[None, None, :]
    counts = b.counts
    data = b.mean.copy()
    empty = counts == 0
    weight_tile = counts.sum(axis=(1, 2))
    weight_tile = weight_tile / weight_tile.sum()
    design = np.stack([np.ones(nt), tu, tv], axis=1)  # eps of a tile from the params
    params = np.zeros(6)
    scale = np.ones(nt)
    level = data.mean(axis=(1, 2))
    gain, offset, low, high = noise
    for _ in range(iterations):
        e1 = design @ params[:3]
        e2 = design @ params[3:]
        ramp = np.exp(2j * np.pi * (k1 * e1[:, None, None] + k2 * e2[:, None, None]))
        aligned = np.fft.ifft2(np.fft.fft2(data) * ramp).real
        profile = np.tensordot(weight_tile * scale, aligned - level[:, None, None], axes=1) \
            / np.sum(weight_tile * scale**2)
        profile = 0.5 * (profile + profile[::-1, ::-1])
        spec = np.fft.fft2(profile)[None] * np.conj(ramp)
        shifted = np.fft.ifft2(spec).real
        g1 = np.fft.ifft2(spec * (2j * np.pi * k1)).real
        g2 = np.fft.ifft2(spec * (2j * np.pi * k2)).real
        model = scale[:, None, None] * shifted + level[:, None, None]
        data = np.where(empty, model, b.mean)  # empty bins: no data, the model
        resid = data - model
        # The Fourier-shifted profile rings beyond the data's range at sharp
        # edges: the variance is that of the nearest level it was fitted on.
        wt = counts / (gain * np.clip(model, low, high) + offset)
        normal, rhs = _normal_equations(g1, g2, shifted, scale, design, wt, resid)
        if nt == 1:
            # One tile: no gradient from the bins (the pixel step fits it).
            for j in (1, 2, 4, 5):
                normal[j, :] = 0.0
                normal[:, j] = 0.0
                normal[j, j] = 1.0
                rhs[j] = 0.0
        norm = np.sqrt(np.maximum(np.diag(normal), 1e-300))
        try:
            step = np.linalg.solve(normal / np.outer(norm, norm), rhs / norm) / norm
        except np.linalg.LinAlgError:
            return None
        params = params + step[:6]
        scale = scale + step[6:6 + nt]
        level = level + step[6 + nt:]
    # The profile of the tiles aligned by the final corrections.
    ramp = np.exp(2j * np.pi * (k1 * (design @ params[:3])[:, None, None]
                                + k2 * (design @ params[3:])[:, None, None]))
    aligned = np.fft.ifft2(np.fft.fft2(data) * ramp).real
    profile = np.tensordot(weight_tile * scale, aligned - level[:, None, None], axes=1) \
        / np.sum(weight_tile * scale**2)
    profile = 0.5 * (profile + profile[::-1, ::-1])
    if not (np.all(np.isfinite(params)) and np.all(np.isfinite(profile))):
        return None
    return params, profile, scale, level


def _normal_equations(g1, g2, shifted, scale, design, wt, resid):
    """Weighted normal equations of :func:`_fit`, from sums over each tile's bins.

    Parameters are the six plane corrections (the Jacobian of tile ``t`` is
    ``-scale_t * grad D * design_t``), then a scale per tile (``D`` shifted)
    and a level per tile (1).
    """
    nt = scale.size
    cols = [-scale[:, None, None] * g1, -scale[:, None, None] * g2, shifted, np.ones_like(shifted)]

    def tsum(x, y):  # sum over bins, per tile, of wt x y
        return np.einsum("tij,tij->t", wt * x, y)

    m = np.zeros((4, 4, nt))
    for i in range(4):
        for j in range(i, 4):
            m[i, j] = m[j, i] = tsum(cols[i], cols[j])
    r = np.array([tsum(c, resid) for c in cols])  # (4, nt)
    npar = 6 + 2 * nt
    normal = np.zeros((npar, npar))
    rhs = np.zeros(npar)
    dd = design[:, :, None] * design[:, None, :]  # (nt, 3, 3)
    for a in range(2):
        for b in range(2):
            normal[3 * a:3 * a + 3, 3 * b:3 * b + 3] = np.einsum("t,tjk->jk", m[a, b], dd)
        rhs[3 * a:3 * a + 3] = design.T @ r[a]
        for c in range(2):  # plane corrections against the tiles' scale and level
            block = design * m[a, 2 + c][:, None]  # (nt, 3)
            normal[3 * a:3 * a + 3, 6 + c * nt:6 + (c + 1) * nt] = block.T
            normal[6 + c * nt:6 + (c + 1) * nt, 3 * a:3 * a + 3] = block
    t = np.arange(nt)
    for c in range(2):
        for d in range(2):
            normal[6 + c * nt + t, 6 + d * nt + t] = m[2 + c, 2 + d]
        rhs[6 + c * nt:6 + (c + 1) * nt] = r[2 + c]
    return normal, rhs
