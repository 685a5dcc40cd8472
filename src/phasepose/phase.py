"""The linear phase step: lattice peaks, band-pass lobes and phase planes.

Paper Section III-A.  The image spectrum holds two fundamental lobes ``f1``,
``f2`` of the dot lattice; each, band-pass filtered and brought back to the
image, is a complex field whose angle is the wrapped lattice phase.  Because
the lattice is regular, the unwrapped phase is a plane
``Phi(u, v) = a (u - cu) + b (v - cv) + c`` (paper Fig. 2.d), fitted here by
weighted least squares over the whole image.

Two departures from the paper, both for speed and robustness:

* a lobe is narrow-band, so it is brought back to the image on a coarse grid
  (a small inverse FFT of the lobe alone, shifted to base band) instead of a
  full-size inverse transform; the fit needs no more than that, and the
  decoding step takes its per-pixel phases from the fitted planes;
* each sample of the fit is weighted by the squared lobe amplitude, the
  inverse of its phase-noise variance, so that occluded, dark or blurred parts
  of the image count little, and samples whose phase disagrees with the plane
  by far more than their noise (occlusion edges, dust) are down-weighted by a
  biweight (iteratively reweighted least squares).

References
----------
A. N. André, P. Sandoz, B. Mauzé, M. Jacquot, G. J. Laurent, "Robust
phase-based decoding for absolute (X, Y, Θ) positioning by vision", IEEE Trans.
Instrum. Meas. 70 (2021), Section III-A, doi:10.1109/TIM.2020.3009353.

Examples
--------
The whole step on an image of a 9 µm lattice seen at 1.5 µm per pixel:

>>> import numpy as np
>>> import phasepose
>>> from phasepose import phase
>>> target = phasepose.Target(bits=6, period=9.0)
>>> truth = phasepose.Pose(x=300.0, y=200.0, theta=0.3, pixel_size=1.5)
>>> image = phasepose.render(target, truth, (128, 128))
>>> spec = phase.spectrum(phase.prepare(image)[0])
>>> peaks = phase.find_lattice_peaks(spec, image.shape)
>>> lobes = [phase.lobe(spec, image.shape, f, float(np.hypot(*f)) / 3)
...          for f in (peaks.f1, peaks.f2)]
>>> planes = phase.fit_phase_planes(lobes)
>>> [round(p.period, 2) for p in planes]                   # pixels: 9 / 1.5
[6.0, 6.0]
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.fft as sfft
from scipy import ndimage

__all__ = [
    "PhasePlane",
    "LatticePeaks",
    "prepare",
    "spectrum",
    "find_lattice_peaks",
    "lobe",
    "LobeBox",
    "lobe_box",
    "lobe_from_values",
    "start_gradient",
    "fit_phase_planes",
    "PHASE_MODELS",
    "EDGE_FRACTION",
    "EDGE_REACH",
    "EDGE_KEEP",
    "JACKKNIFE_BLOCKS",
]


PHASE_MODELS = ("plane", "radial", "cubic")

#: A lobe sample counts as outside the lattice (a hole) where its amplitude is
#: below this fraction of the largest within three filter widths: the dips of
#: the code's missing lines stay above 0.2 of it, the lattice's ends and
#: occluders fall to 0.  See :func:`fit_phase_planes`.
EDGE_FRACTION = 0.1
#: Samples within this many filter widths ``sigma_x`` of a hole are left out
#: of the fit when :func:`fit_phase_planes` is asked to (``edges``).  A hole
#: begins about 1.3 of them outside a straight edge, so that is 2.7 inside
#: it, where the lobe's phase is off by less than 1e-5 rad; with 3, a grid's
#: position 3 units from its corner erred by 0.017 px, with 4 by 0.010.
EDGE_REACH = 4.0
#: ... unless that leaves less than this fraction of the lobe's weight: then
#: every sample is kept, and only the covariance is raised (jackknife).
EDGE_KEEP = 0.5
#: Blocks per side of the image of the jackknife of :func:`fit_phase_planes`.
JACKKNIFE_BLOCKS = 4

#: Least number of coarse samples per side that :func:`fit_phase_planes`
#: keeps when it takes every other one.
MIN_FIT_SIDE = 64

# The peak search's thresholds (:func:`find_lattice_peaks`).
#: A comb point of the code counts as present once it stands this many times
#: above the clutter at its radius: the code's random bits spread a continuous
#: spectrum, and a Rayleigh-distributed clutter bin exceeds four times its
#: median by chance with a probability of about 1.5e-5.
COMB_OVER_CLUTTER = 4.0
#: ... and above this fraction of the fundamental pair: a clean, blurred
#: image has almost no clutter, and the pair's own side lobes must not pass.
COMB_OVER_PAIR = 0.05
#: A candidate fundamental whose half-sum and half-difference points hold more
#: than this fraction of its amplitude is a diagonal harmonic ``f1 +- f2``: a
#: true fundamental sees nothing there (amplitudes there can swap near 6 px
#: per period, where harmonics alias onto the lattice).
DIAGONAL_HARMONIC = 0.25
#: The searched band reaches this much beyond ``1 / min_period`` and this
#: fraction of ``1 / (3 max_period)`` (the code's sub-harmonics): a peak at
#: the very end of the range is refined from bins on both sides of it.
BAND_SLACK = (0.8, 1.05)
#: Least fraction of its central value by which the dot-and-pixel transfer
#: divides a lobe (:func:`lobe`): far from the band centre the transfer may
#: cross zero, and dividing by it there would only amplify noise.
MIN_TRANSFER = 0.1


@dataclass(frozen=True)
class PhasePlane:
    """A fitted lattice phase ``Phi(u, v) = a du + b dv + c + D(du, dv)``.

    ``du = u - cu`` and ``dv = v - cv`` are pixel offsets from the image
    centre.  ``D`` is the departure from the paper's plane that a real lens
    adds (distortion) and which would otherwise bias the pixel size and turn
    the line orders at the image corners:

    * ``radial``: ``k (a du + b dv) (du^2 + dv^2) / R^2``, the third-order
      radial distortion of the optics, one coefficient shared by both
      lattice axes, ``R`` the half diagonal of the image;
    * ``higher``: a free polynomial of degree 2 and 3 in
      ``(x, y) = (du / su, dv / sv)`` (``su``, ``sv`` the half sizes), for
      optics or tilts the radial term does not describe.

    Attributes
    ----------
    a, b : float
        Phase gradient (rad / pixel) at the image centre along ``u`` and ``v``.
    c : float
        Phase (rad) at the image centre; not wrapped.
    cov : ndarray (3, 3)
        Covariance of ``(a, b, c)``.
    rms : float
        Weighted RMS of the phase residuals (rad).
    amplitude : float
        Weighted mean lobe amplitude (image grey levels).
    samples : int
        Number of coarse-grid samples that carried weight.
    radial : float
        ``k`` (dimensionless).
    higher : tuple of float
        Coefficients (rad) of ``x^2, x y, y^2, x^3, x^2 y, x y^2, y^3``.
    half_size : tuple of float
        ``(su, sv)`` in pixels.
    boundary : float
        Fraction of the lobe's weight within :data:`EDGE_REACH` filter
        widths of a boundary between lattice and no lattice (0: none in
        the image; :func:`fit_phase_planes`).
    weights : ndarray or None
        The weights of the fit's last solve, one per coarse sample it used
        (row-major), or None; read by the bias refinement
        (:mod:`phasepose.bias`), which solves with them once on the model.

    References
    ----------
    A. N. André et al., IEEE Trans. Instrum. Meas. 70 (2021), Section III-A
    and Fig. 2.d, doi:10.1109/TIM.2020.3009353.

    Examples
    --------
    A plane of period 6 pixels along ``u``:

    >>> plane = PhasePlane(a=2 * math.pi / 6, b=0.0, c=0.5, cov=np.zeros((3, 3)), rms=0.0,
    ...                    amplitude=1.0, samples=100)
    >>> plane.period, float(plane(3.0, 0.0) - plane(0.0, 0.0)) == math.pi
    (6.0, True)
    >>> plane.frequency.round(4)
    array([0.1667, 0.    ])
    """

    a: float
    b: float
    c: float
    cov: np.ndarray
    rms: float
    amplitude: float
    samples: int
    radial: float = 0.0
    higher: tuple = ()
    half_size: tuple = (1.0, 1.0)
    boundary: float = 0.0
    weights: np.ndarray | None = field(default=None, repr=False, compare=False)

    @property
    def frequency(self) -> np.ndarray:
        """Spatial frequency ``(fu, fv)`` at the centre, in cycles per pixel."""
        return np.array([self.a, self.b]) / (2 * np.pi)

    @property
    def period(self) -> float:
        """Lattice period along the gradient at the centre, in pixels."""
        return 2 * np.pi / math.hypot(self.a, self.b)

    def __call__(self, du, dv):
        """The unwrapped phase (rad) at pixel offsets ``(du, dv)`` from the image centre."""
        lin = self.a * du + self.b * dv
        out = lin + self.c
        if self.radial:
            su, sv = self.half_size
            out = out + (self.radial / (su * su + sv * sv)) * lin * (du * du + dv * dv)
        if self.higher:
            x = du / self.half_size[0]
            y = dv / self.half_size[1]
            for coef, (i, j) in zip(self.higher, _HIGHER_TERMS, strict=False):
                out = out + coef * (x**i) * (y**j)
        return out

    def distortion_bound(self) -> float:
        """Bound of ``|D|``, the departure from the plane, over the image.

        Returns
        -------
        float
            An upper bound (rad) of ``|D(du, dv)|`` over the image.

        Examples
        --------
        >>> plane = PhasePlane(a=1.0, b=0.0, c=0.0, cov=np.zeros((3, 3)), rms=0.0,
        ...                    amplitude=1.0, samples=100, half_size=(64.0, 64.0))
        >>> plane.distortion_bound(), replace(plane, radial=1e-3).distortion_bound()
        (0.0, 0.064)
        """
        su, sv = self.half_size
        return abs(self.radial) * (abs(self.a) * su + abs(self.b) * sv) \
            + float(sum(abs(h) for h in self.higher))

    def distortion_slope(self) -> float:
        """Bound of the gradient of ``D`` over the image.

        Returns
        -------
        float
            An upper bound (rad / pixel) of the gradient's norm.

        Notes
        -----
        Radial: ``k (g r^2 + 2 (g . d) d) / R^2``, at most ``3 |k| |(a, b)|``;
        each higher term: ``(i + j) |h| / min(su, sv)``.

        Examples
        --------
        >>> plane = PhasePlane(a=1.0, b=0.0, c=0.0, cov=np.zeros((3, 3)), rms=0.0,
        ...                    amplitude=1.0, samples=100, radial=1e-3)
        >>> round(plane.distortion_slope(), 12)
        0.003
        """
        su, sv = self.half_size
        higher = sum((i + j) * abs(h) for h, (i, j) in zip(self.higher, _HIGHER_TERMS,
                                                           strict=False))
        return 3 * abs(self.radial) * math.hypot(self.a, self.b) + higher / min(su, sv)

    def mean_gradient(self, fraction: float = 0.5) -> np.ndarray:
        """Mean phase gradient over the central part of the image.

        Parameters
        ----------
        fraction : float
            Side of the central region, as a fraction of each image side.

        Returns
        -------
        ndarray (2,)
            The mean of the local gradient, rad / pixel, along ``u`` and ``v``.

        Notes
        -----
        For a plane it is ``(a, b)``.  With distortion terms it is the mean
        local gradient over the central region, which is how the published
        reference implementation defines the pixel size and angle (it fits
        a plane to the central half of the image only); here all the image
        took part in the fit.

        Examples
        --------
        >>> plane = PhasePlane(a=1.0, b=0.5, c=0.0, cov=np.zeros((3, 3)), rms=0.0,
        ...                    amplitude=1.0, samples=100)
        >>> plane.mean_gradient()
        array([1. , 0.5])
        >>> bent = replace(plane, radial=0.01, half_size=(64.0, 64.0))
        >>> bool(bent.mean_gradient()[0] > 1.0)        # barrel or pincushion
        True
        """
        su, sv = self.half_size
        ga, gb = self.a, self.b

        def mom(k):  # mean of t^k over t in [-fraction, fraction]
            return 0.0 if k % 2 else fraction**k / (k + 1)

        if self.radial:
            r2 = su * su + sv * sv
            mu2, mv2 = mom(2) * su * su, mom(2) * sv * sv
            ga += self.radial * self.a * (3 * mu2 + mv2) / r2
            gb += self.radial * self.b * (mu2 + 3 * mv2) / r2
        for coef, (i, j) in zip(self.higher, _HIGHER_TERMS, strict=False):
            if i:
                ga += coef * i * mom(i - 1) * mom(j) / su
            if j:
                gb += coef * j * mom(i) * mom(j - 1) / sv
        return np.array([ga, gb])


_HIGHER_TERMS = ((2, 0), (1, 1), (0, 2), (3, 0), (2, 1), (1, 2), (0, 3))


@dataclass(frozen=True)
class LatticePeaks:
    """The two fundamental peaks of the lattice, in cycles per pixel ``(fu, fv)``.

    Attributes
    ----------
    f1, f2 : ndarray (2,)
        The two fundamental frequencies, cycles per pixel; ``f2`` is ``f1``
        turned by about 90 degrees, both taken with ``fu >= 0``.
    strength : float
        The mean amplitude of the two peaks over the median spectral
        amplitude around them, a signal-to-clutter ratio.

    Examples
    --------
    >>> import phasepose
    >>> target = phasepose.Target(bits=6, period=9.0)
    >>> truth = phasepose.Pose(x=300.0, y=200.0, theta=0.3, pixel_size=1.5)  # 6 px per period
    >>> image = phasepose.render(target, truth, (128, 128))
    >>> peaks = find_lattice_peaks(spectrum(prepare(image)[0]), image.shape)
    >>> [round(1 / float(np.hypot(*f)), 1) for f in (peaks.f1, peaks.f2)]  # periods, pixels
    [6.0, 6.0]
    >>> bool(peaks.strength > 10)
    True
    """

    f1: np.ndarray
    f2: np.ndarray
    strength: float


#: Fraction of each side of the image over which :func:`prepare` tapers it.
TAPER = 0.05


def prepare(image: np.ndarray, taper: float = TAPER) -> tuple[np.ndarray, float]:
    """Centre the image on its mean and taper its borders.

    Parameters
    ----------
    image : ndarray (H, W)
        Grey levels, of any integer or float type.
    taper : float
        Fraction of each side over which the image is tapered.

    Returns
    -------
    prepared : ndarray of float32 (H, W)
        ``image - mean``, times a Tukey window over ``taper`` of each side.
    mean : float
        The mean grey level.

    Notes
    -----
    The taper removes the border discontinuity that a circular FFT would
    otherwise spread along the axes and wrap into the lobes.  Integer grey
    levels are read as they are: one pass converts and centres, after the
    mean (:func:`_image_mean`).

    Examples
    --------
    >>> prepared, mean = prepare(np.full((64, 64), 7, dtype=np.uint16))
    >>> prepared.dtype, mean, float(abs(prepared).max())
    (dtype('float32'), 7.0, 0.0)
    """
    img = np.asarray(image)
    if img.dtype.kind not in "iu":
        img = img.astype(np.float32, copy=False)
    mean = _image_mean(img)
    out = np.subtract(img, np.float32(mean), dtype=np.float32, casting="unsafe")
    _taper_borders(out, taper)
    return out, mean


def _image_mean(img: np.ndarray) -> float:
    """The mean grey level of an image (or of the last two axes' every element),
    as :func:`prepare` takes it.

    Integer images of up to 16 bits are summed exactly, by rows in 32-bit
    integers (half the time of a float32 mean); others by numpy's pairwise
    float32 sum, which keeps the mean to about 1e-7 (the DC term only).
    Either is rounded to float32, the value :func:`prepare` subtracts.
    """
    if img.dtype.kind in "iu" and img.dtype.itemsize <= 2 and img.shape[-1] <= 1 << 16:
        rows = img.sum(axis=-1, dtype=np.uint32 if img.dtype.kind == "u" else np.int32)
        return float(np.float32(float(rows.sum(dtype=np.int64)) / img.size))
    return float(img.mean(dtype=np.float32))


def _taper_borders(out: np.ndarray, taper: float = TAPER) -> None:
    """Multiply the border strips of ``out`` (float32, ``(..., H, W)``) in place
    by :func:`prepare`'s Tukey window; the window is 1 inside."""
    h, w = out.shape[-2:]
    tv, tu = _taper(h, taper), _taper(w, taper)
    mv, mu = max(1, int(round(taper * h))), max(1, int(round(taper * w)))
    out[..., :mv, :] *= tv[:mv, None]
    out[..., h - mv:, :] *= tv[h - mv:, None]
    if 2 * mu > w or out.ndim != 2:
        out[..., :mu] *= tu[None, :mu]
        out[..., w - mu:] *= tu[None, w - mu:]
        return
    # The right strip of each row and the left strip of the next are
    # adjacent in memory: one product over both (a fifth less time).
    flat = out.reshape(-1)
    flat[w - mu:w - mu + (h - 1) * w].reshape(h - 1, w)[:, :2 * mu] *= _taper_seam(w, taper)
    out[0, :mu] *= tu[:mu]
    out[h - 1, w - mu:] *= tu[w - mu:]


@functools.lru_cache(maxsize=16)
def _taper_seam(n: int, fraction: float) -> np.ndarray:
    """The window's last ``m`` values then its first ``m``, across a row's end."""
    m = max(1, int(round(fraction * n)))
    win = _taper(n, fraction)
    seam = np.concatenate([win[n - m:], win[:m]])
    seam.flags.writeable = False
    return seam


@functools.lru_cache(maxsize=16)
def _taper(n: int, fraction: float) -> np.ndarray:
    m = max(1, int(round(fraction * n)))
    win = np.ones(n, dtype=np.float32)
    ramp = 0.5 - 0.5 * np.cos(np.pi * (np.arange(m, dtype=np.float32) + 0.5) / m)
    win[:m] = ramp
    win[n - m:] = ramp[::-1]
    win.flags.writeable = False  # cached: one per size
    return win


def spectrum(prepared: np.ndarray, workers: int | None = None) -> np.ndarray:
    """Real FFT of a prepared image.

    Parameters
    ----------
    prepared : ndarray (H, W)
        The output of :func:`prepare`.
    workers : int, optional
        Threads of :func:`scipy.fft.rfft2`.

    Returns
    -------
    ndarray of complex, shape (H, W // 2 + 1)
        Rows: every frequency ``fv``; columns: ``fu >= 0``.

    Examples
    --------
    >>> spectrum(prepare(np.zeros((128, 100)))[0]).shape
    (128, 51)
    """
    return sfft.rfft2(prepared, workers=workers)


def find_lattice_peaks(spec: np.ndarray, shape, *, min_period: float = 4.0,
                       max_period: float = 40.0, candidates: int = 16,
                       coded: bool = True) -> LatticePeaks | None:
    """Find the two fundamental peaks of the dot lattice.

    Parameters
    ----------
    spec : ndarray
        Real FFT of the prepared image (:func:`spectrum`).
    shape : tuple
        Image shape ``(H, W)``.
    min_period, max_period : float
        Range of lattice periods (pixels) to search.
    candidates : int
        Number of spectral maxima tried as a fundamental or a sub-harmonic.
    coded : bool
        The lattice carries the code's three-period cells (an encoded
        target), whose comb of sub-harmonics each hypothesis must show; a
        plain lattice (a periodic target, SPEC section 7) has none, and its
        maxima are tried as the fundamental only.

    Returns
    -------
    LatticePeaks or None
        None when no lattice is found.  A found pair may still be clutter:
        its ``strength`` tells (the detector sets the threshold).

    Notes
    -----
    The spectrum of the target has peaks on a reciprocal lattice of spacing
    ``f0 / 3`` (the code's three-period cells), of which the fundamental
    ``f0`` is usually but not always the strongest: defocus attenuates it
    faster than the sub-harmonics.  Each strong maximum ``g`` is therefore
    tried as ``f0 = g``, ``3 g / 2`` and ``3 g``, and each hypothesis is
    scored by the amplitude at ``f0`` and at ``f0`` turned by 90 degrees,
    provided that eight points of the code's comb (``f0 / 3``, ``2 f0 / 3``,
    turned, and the mixed ``(i f0 + j f0') / 3``) stand above the clutter:
    under blur the comb is dense and strong, and any strong point has some
    neighbours on it by chance, but only the true fundamental, and the
    diagonal harmonics ``f1 +- f2`` have all of them, and those are told
    apart by the true fundamentals at half their sum and difference.  The
    DC term, illumination gradients (below ``1/(3 max_period)``) and a speck
    of dust (broadband, no peak) do not score.
    The search runs on the amplitude spectrum reduced to its maxima over
    blocks of ``b x b`` bins (``b = min(H, W) // 256``): a lobe is a few
    bins wide, so none is lost, and the peak is then refined at full
    resolution.

    References
    ----------
    A. N. André et al., IEEE Trans. Instrum. Meas. 70 (2021), Section III-A,
    doi:10.1109/TIM.2020.3009353.

    Examples
    --------
    >>> import phasepose
    >>> target = phasepose.Target(bits=6, period=9.0)
    >>> truth = phasepose.Pose(x=300.0, y=200.0, theta=0.3, pixel_size=1.5)  # 6 px per period
    >>> image = phasepose.render(target, truth, (128, 128))
    >>> peaks = find_lattice_peaks(spectrum(prepare(image)[0]), image.shape)
    >>> round(1 / float(np.hypot(*peaks.f1)), 1)              # the period, pixels
    6.0
    >>> round(float(np.arctan2(peaks.f1[1], peaks.f1[0])), 1)  # the angle, rad
    0.3
    """
    h, w = shape
    grid = _search_grid(h, w, spec.shape[1], min_period, max_period)
    if grid is None:
        return None
    blk, kept, r_half, n_cols = grid.blk, grid.kept, grid.r_half, grid.n_cols
    if 2 * r_half < h:  # two slices, rather than a gathered copy of the rows
        amp = np.empty((kept.size, n_cols), dtype=spec.real.dtype)
        np.abs(spec[:r_half, :n_cols], out=amp[:r_half])
        np.abs(spec[h - r_half:, :n_cols], out=amp[r_half:])
    else:
        amp = np.abs(spec[:kept.size, :n_cols])
    # Block maxima: over each block's rows (contiguous), then its columns.
    rows_max = amp.reshape(kept.size // blk, blk, n_cols).max(axis=1)
    bamp = rows_max[:, 0::blk].copy()
    for j in range(1, blk):
        np.maximum(bamp, rows_max[:, j::blk], out=bamp)
    allowed, ring_edges = grid.allowed, grid.ring_edges
    # 3 x 3 maxima, wrapping round: by slices of a padded copy, a quarter of
    # the cost of ndimage.maximum_filter on these few thousand blocks (and
    # the copy by two concatenations, a fifth of the cost of np.pad).
    padded = np.concatenate([bamp[-1:], bamp, bamp[:1]], axis=0)
    padded = np.concatenate([padded[:, -1:], padded, padded[:, :1]], axis=1)
    across = np.maximum(np.maximum(padded[:-2], padded[1:-1]), padded[2:])
    neighbourhood = np.maximum(np.maximum(across[:, :-2], across[:, 1:-1]), across[:, 2:])
    peaks = (bamp == neighbourhood) & allowed
    iv, iu = np.nonzero(peaks)
    if iv.size == 0:
        return None
    order = np.argsort(bamp[iv, iu])[::-1][:candidates]
    clutter = median(bamp[allowed]) + 1e-30
    # The clutter at each radius: the code's random bits spread a continuous
    # spectrum that falls with frequency (the faster, the stronger the
    # blur), so a comb point must stand above what surrounds it at its own
    # radius, not above the median of the whole annulus.
    ring_level = _medians(bamp.ravel(), grid.ring, 32, clutter) + 1e-30

    def clutter_at(f):  # (np.digitize's bin, by its searchsorted)
        r = np.hypot(f[..., 0], f[..., 1])
        return ring_level[np.clip(np.searchsorted(ring_edges, r, side="right") - 1, 0, 31)]

    def amplitude_at(f):  # f: (..., 2) frequencies; the largest |spec| within a bin of it
        f = np.where((f[..., :1] < 0), -f, f)
        ku = np.rint(f[..., 0] * w).astype(int)[..., None]
        kv = np.rint(f[..., 1] * h).astype(int)[..., None]
        return _abs_at(spec, h, ku + _NEAR_U, kv + _NEAR_V).max(axis=-1)

    # The candidates' exact bins: the largest of their block.
    bv, bu = iv[order], iu[order]
    blocks = amp.reshape(kept.size // blk, blk, n_cols // blk, blk)[bv, :, bu, :]
    r, c = np.divmod(blocks.reshape(bv.size, -1).argmax(axis=1), blk)
    row, col = kept[bv * blk + r], bu * blk + c
    g = np.stack([col / w, np.where(row < h / 2.0, row, row - h) / h], axis=1)
    mults = np.array([1.0, 1.5, 3.0] if coded else [1.0])
    f0 = g[:, None, :] * mults[None, :, None]  # (cand, mult, 2)
    perp = np.stack([-f0[..., 1], f0[..., 0]], axis=-1)
    pts = np.stack([f0, perp, f0 / 3, perp / 3, 2 * f0 / 3, 2 * perp / 3,
                    (f0 + perp) / 2, (f0 - perp) / 2,
                    (f0 + perp) / 3, (f0 - perp) / 3, (2 * f0 + perp) / 3,
                    (f0 + 2 * perp) / 3], axis=2)
    vals = amplitude_at(pts)  # (cand, mult, 6)
    r0 = np.hypot(f0[..., 0], f0[..., 1])
    in_range = (r0 >= 1.0 / max_period) & (r0 <= 1.0 / min_period)
    # Score: the fundamental pair's strength, times the presence of the four
    # sub-harmonics at thirds (each counts fully once it stands well above
    # the clutter).  Not a plain mean over all six: the lattice's diagonal
    # harmonics f1 +- f2 have sub-harmonics at thirds too, only a weaker
    # fundamental pair.
    pair = np.sqrt(vals[..., 0] * vals[..., 1])
    # A sub-harmonic is there when it stands above the clutter and is not a
    # mere side lobe of the pair (a clean, blurred image has almost no
    # clutter, so leakage alone would pass the first test).
    comb_pts = np.concatenate([pts[..., 2:6, :], pts[..., 8:12, :]], axis=2)
    comb = np.concatenate([vals[..., 2:6], vals[..., 8:12]], axis=2)
    floor = np.maximum(COMB_OVER_CLUTTER * clutter_at(comb_pts), COMB_OVER_PAIR * pair[..., None])
    presence = np.prod(np.minimum(1.0, comb / floor), axis=2) if coded else 1.0
    # A diagonal harmonic taken for the fundamental sees the true
    # fundamentals at (f0 +- perp) / 2, where a true fundamental sees nothing
    # (amplitudes there can swap near 6 px per period, where harmonics
    # alias onto the lattice).
    finer = np.minimum(vals[..., 6], vals[..., 7]) > DIAGONAL_HARMONIC * pair
    score = np.where(finer, 0.0, pair * presence)
    score = np.where(in_range, score, -np.inf)
    j, m = np.unravel_index(int(np.argmax(score)), score.shape)
    # No hypothesis in range, or none with any amplitude (a blank image).
    if not (np.isfinite(score[j, m]) and score[j, m] > 0):
        return None
    f1 = _refine_peak(spec, shape, f0[j, m], blk)
    f2 = _refine_peak(spec, shape, perp[j, m], blk)
    if f2[0] < 0 or (f2[0] == 0 and f2[1] < 0):
        f2 = -f2
    strength = 0.5 * float(vals[j, m, 0] + vals[j, m, 1]) / clutter
    return LatticePeaks(f1, f2, strength)


@dataclass(frozen=True)
class _SearchGrid:
    """Where :func:`find_lattice_peaks` looks, for one image shape.

    ``kept``: the spectrum rows searched (``r_half`` at each end, or all);
    ``n_cols``: the columns; ``blk``: the side of the blocks of bins reduced
    to their maximum; ``allowed``: the blocks within the searched band;
    ``ring``: each block's ring of radius (32 rings, edges ``ring_edges``).
    """

    blk: int
    kept: np.ndarray
    r_half: int
    n_cols: int
    allowed: np.ndarray
    ring_edges: np.ndarray
    ring: np.ndarray


@functools.lru_cache(maxsize=8)
def _search_grid(h: int, w: int, n_spec_cols: int, min_period: float,
                 max_period: float) -> _SearchGrid | None:
    """The peak search's grid for an ``h`` x ``w`` image (None: nothing to search).

    It depends on the shape and the period range only, so a stream of
    images of one size computes it once.
    """
    hi = min(0.5, 1.0 / min_period * BAND_SLACK[1])
    blk = max(1, min(h, w) // 256)
    # Only frequencies up to ``hi`` matter: |spec| of those rows and columns
    # alone (a quarter of the spectrum for a 4-pixel period), in blocks of
    # blk x blk bins that never straddle the positive and negative rows.
    r_half = min(h // 2, blk * int(math.ceil((hi * h + 2) / blk)))
    r_half -= r_half % blk
    if 2 * r_half < h:
        kept = np.r_[0:r_half, h - r_half:h]
    else:
        kept = np.arange((h // blk) * blk)
    n_cols = min((n_spec_cols // blk) * blk, blk * int(math.ceil((hi * w + 2) / blk)))
    # Frequencies of the block centres.
    rows = kept[::blk][:, None] + (blk - 1) / 2.0
    cols = np.arange(n_cols // blk)[None, :] * blk + (blk - 1) / 2.0
    fv, fu = np.broadcast_arrays(np.where(rows < h / 2.0, rows, rows - h) / h, cols / w)
    radius = np.hypot(fu, fv)
    lo = 1.0 / (3.0 * max_period) * BAND_SLACK[0]
    allowed = (radius >= lo) & (radius <= hi)
    if not np.any(allowed):
        return None
    ring_edges = np.linspace(0.0, float(radius.max()) + 1e-9, 33)
    ring = np.clip(np.digitize(radius, ring_edges) - 1, 0, 31).ravel()
    for a in (kept, allowed, ring_edges, ring):
        a.flags.writeable = False
    return _SearchGrid(blk, kept, r_half, n_cols, allowed, ring_edges, ring)


def median(values: np.ndarray) -> float:
    """The median of a non-empty 1-D array, as ``np.median`` gives it.

    By one partition about the middle: ``np.median`` partitions about both
    middle elements, which costs several times more on the few thousand
    values of a fit.
    """
    n = values.size
    half = n // 2
    part = np.partition(values, half)
    if n % 2:
        return float(part[half])
    return 0.5 * (float(part[:half].max()) + float(part[half]))


def _medians(values: np.ndarray, labels: np.ndarray, n: int, empty: float) -> np.ndarray:
    """Median of ``values`` (>= 0) for each label ``0 .. n - 1``, ``empty`` where none.

    One sort for all labels, not a loop of ``np.median`` calls (the time it
    saves in the peak search is in ``docs/BENCHMARKS.md``, "What was tried").
    """
    # One float sort of the label plus the value scaled into [0, 1), from
    # which the sorted values are read back (a sort, not an argsort: three
    # times faster).
    top = float(values.max()) if values.size else 0.0
    unit = top * (1 + 1e-9) if top > 0 else 1.0
    key = np.sort(labels + values / unit)
    counts = np.bincount(labels, minlength=n)[:n]
    start = np.cumsum(counts) - counts
    lo = np.minimum(start + (counts - 1) // 2, values.size - 1)
    hi = np.minimum(start + counts // 2, values.size - 1)
    middle = key[np.concatenate([np.maximum(lo, 0), hi])]  # the two middle keys of each label
    ordered = (middle - np.floor(middle)) * unit
    return np.where(counts > 0, 0.5 * (ordered[:n] + ordered[n:]), empty)


# The bins within one of a bin, (du, dv) by rows.
_NEAR_U = np.tile([-1, 0, 1], 3)
_NEAR_V = np.repeat([-1, 0, 1], 3)


def _abs_at(spec: np.ndarray, h: int, uu: np.ndarray, vv: np.ndarray) -> np.ndarray:
    """``|spec|`` at integer bins ``(uu, vv)`` of the full plane (``uu < 0``: the
    conjugate half), 0 beyond the half-spectrum's last column."""
    neg = uu < 0
    cu, cv = np.abs(uu), np.where(neg, -vv, vv)
    n = spec.shape[1]
    ok = cu < n
    if not spec.flags.c_contiguous:
        return np.where(ok, np.abs(spec[cv % h, np.minimum(cu, n - 1)]), 0.0)
    # One gather at flat indices: a third of the time of the 2-D one.
    flat = (cv % h) * n + np.minimum(cu, n - 1)
    return np.where(ok, np.abs(spec.ravel().take(flat)), 0.0)


# A bin and its four neighbours, (du, dv).
_CROSS_U = np.array([0, -1, 1, 0, 0])
_CROSS_V = np.array([0, 0, 0, -1, 1])


@functools.lru_cache(maxsize=4)
def _square(reach: int) -> tuple[np.ndarray, np.ndarray]:
    """The offsets ``(du, dv)``, by rows, of a square of ``2 reach + 1`` bins."""
    side = 2 * reach + 1
    out = np.tile(np.arange(side), side), np.repeat(np.arange(side), side)
    for a in out:
        a.flags.writeable = False
    return out


def _refine_peak(spec: np.ndarray, shape, f: np.ndarray, reach: int = 1) -> np.ndarray:
    """Sub-bin peak position near ``f``: the largest bin within ``reach``
    bins, then a parabola through log-amplitudes."""
    h, w = shape
    sign = 1.0
    if f[0] < 0:
        f, sign = -f, -1.0

    def amp(uu, vv):
        return _abs_at(spec, h, np.asarray(uu), np.asarray(vv))

    ku, kv = int(round(f[0] * w)), int(round(f[1] * h))
    side = 2 * reach + 1
    near_u, near_v = _square(reach)
    j = int(np.argmax(amp(ku - reach + near_u, kv - reach + near_v)))
    ku, kv = ku - reach + j % side, kv - reach + j // side
    around = amp(ku + _CROSS_U, kv + _CROSS_V)
    c = math.log(around[0] + 1e-30)

    def offset(m, p):
        lm, lp = math.log(m + 1e-30), math.log(p + 1e-30)
        den = lm - 2 * c + lp
        return 0.0 if den >= 0 else max(-0.5, min(0.5, 0.5 * (lm - lp) / den))

    du = offset(around[1], around[2])
    dv = offset(around[3], around[4])
    return sign * np.array([(ku + du) / w, (kv + dv) / h])


@dataclass(frozen=True)
class Lobe:
    """A band-pass lobe brought back to the image on a coarse grid.

    ``field`` is the band-passed complex image at pixels ``(u, v)`` of
    ``u_grid`` x ``v_grid``, demodulated by the integer carrier ``(ku, kv)``
    (bins); the lattice phase there is the angle of :meth:`with_carrier`.
    """

    field: np.ndarray
    u_grid: np.ndarray
    v_grid: np.ndarray
    ku: int
    kv: int
    shape: tuple[int, int]
    sigma_f: float

    def with_carrier(self) -> np.ndarray:
        """The band-passed image with its carrier put back: its angle is the lattice phase."""
        h, w = self.shape
        # The carrier is separable: two 1-D complex exponentials.
        out = self.field * np.exp(2j * np.pi * self.kv * self.v_grid / h)[:, None]
        out *= np.exp(2j * np.pi * self.ku * self.u_grid / w)[None, :]
        return out


def lobe(spec: np.ndarray, shape, f: np.ndarray, sigma_f: float, *,
         dot_fraction: float | None = 0.5, cut: float = 3.5) -> Lobe:
    """Gaussian band-pass of the lobe at ``f`` (cycles/pixel), on a coarse grid.

    Parameters
    ----------
    spec : ndarray
        Real FFT of the prepared image (:func:`spectrum`).
    shape : tuple of int
        Image shape ``(H, W)``.
    f : array_like (2,)
        Centre of the band, ``(fu, fv)`` in cycles per pixel.
    sigma_f : float
        Standard deviation of the Gaussian filter, cycles per pixel.
    dot_fraction : float or None
        Dot side over period, to divide by a dot's transfer (see Notes);
        None for the plain Gaussian.
    cut : float
        Where the filter is cut, in ``sigma_f``.

    Returns
    -------
    Lobe
        The band-passed image, demodulated by the integer carrier nearest
        ``f``, on a grid of about ``2 cut sigma_f`` times the image size.

    Notes
    -----
    The filter ``exp(-|k - f|^2 / (2 sigma_f^2))`` is cut at ``cut`` sigma;
    the cut box is shifted to base band and inverse-transformed at its own
    size, which samples the band-passed image on a grid of step ``W / Mu``
    by ``H / Mv`` pixels.

    With ``dot_fraction`` (dot side over period), the filter is divided by
    the transfer function of one dot and of the pixel across the band,
    normalised at ``f``.  Why: a dot's band-passed response is then a real
    envelope on the lattice carrier, so the missing dots of the code change
    the lobe's amplitude but not its phase, and the phase is linear to
    within the unknown blur's tilt of the band; without it the code biases
    the fitted phase by up to about 1e-3 pixel.

    References
    ----------
    A. N. André et al., IEEE Trans. Instrum. Meas. 70 (2021), Section III-A
    (the band-pass of each fundamental lobe), doi:10.1109/TIM.2020.3009353.

    Examples
    --------
    >>> import phasepose
    >>> target = phasepose.Target(bits=6, period=9.0)
    >>> truth = phasepose.Pose(x=300.0, y=200.0, theta=0.3, pixel_size=1.5)  # 6 px per period
    >>> image = phasepose.render(target, truth, (128, 128))
    >>> spec = spectrum(prepare(image)[0])
    >>> peaks = find_lattice_peaks(spec, image.shape)
    >>> lb = lobe(spec, image.shape, peaks.f1, float(np.hypot(*peaks.f1)) / 3)
    >>> lb.field.shape, lb.with_carrier().shape             # a coarse grid
    ((54, 54), (54, 54))
    """
    box = lobe_box(shape, f, sigma_f, cut)
    return lobe_from_values(box, _box_values(spec, box, widen=False), dot_fraction)


@dataclass(frozen=True)
class LobeBox:
    """The spectral bins a lobe filter reads: columns ``us``, rows ``vs``.

    ``us`` and ``vs`` are frequencies in bins, not wrapped (``vs`` may be
    negative, and ``us`` too when the box crosses ``fu = 0``); ``f`` is the
    filter centre taken with ``fu >= 0``, ``(ku0, kv0)`` its nearest bin.

    Examples
    --------
    >>> import numpy as np
    >>> box = lobe_box((256, 256), np.array([0.1, 0.02]), 0.01)
    >>> box.ku0, box.kv0, box.us.size, box.vs.size
    (26, 5, 19, 19)
    """

    shape: tuple[int, int]
    f: np.ndarray
    sigma_f: float
    ku0: int
    kv0: int
    us: np.ndarray
    vs: np.ndarray


def lobe_box(shape, f: np.ndarray, sigma_f: float, cut: float = 3.5) -> LobeBox:
    """The box of bins of the lobe filter at ``f``, cut at ``cut`` sigma (:func:`lobe`).

    Parameters
    ----------
    shape : tuple of 2 int
        Image size ``(H, W)``.
    f : ndarray (2,)
        Filter centre, cycles per pixel ``(fu, fv)``.
    sigma_f : float
        The Gaussian filter's standard deviation, cycles per pixel.
    cut : float
        Where the filter is cut, in standard deviations.

    Returns
    -------
    LobeBox

    Examples
    --------
    >>> import numpy as np
    >>> lobe_box((256, 256), np.array([-0.1, -0.02]), 0.01).f   # taken with fu >= 0
    array([0.1 , 0.02])
    """
    h, w = shape
    f = np.asarray(f, dtype=float)
    if f[0] < 0:  # the half-spectrum holds fu >= 0; the lobe at -f is the same
        f = -f
    ku0, kv0 = int(round(f[0] * w)), int(round(f[1] * h))
    hu = int(math.ceil(cut * sigma_f * w))
    hv = int(math.ceil(cut * sigma_f * h))
    return LobeBox((h, w), f, sigma_f, ku0, kv0, ku0 + np.arange(-hu, hu + 1),
                   kv0 + np.arange(-hv, hv + 1))


def _box_values(spec: np.ndarray, box: LobeBox, widen: bool = True) -> np.ndarray:
    """The spectrum at the box's bins (complex128), from the half-spectrum ``spec``;
    without ``widen``, in the spectrum's own precision where the box lies in it
    (:func:`lobe` filters them into complex128: the same values, one copy less)."""
    h = box.shape[0]
    us, vs = box.us, box.vs
    rows = vs % h
    if us[0] >= 0 and us[-1] < spec.shape[1]:
        vals = spec[rows, us[0]:us[-1] + 1]
        return vals.astype(np.complex128) if widen else vals
    # The box crosses fu = 0 (or Nyquist): take the conjugate half.
    uu, vv = np.meshgrid(us, vs)
    neg = uu < 0
    cu = np.where(neg, -uu, uu)
    cv = np.where(neg, -vv, vv)
    ok = cu < spec.shape[1]
    vals = np.zeros(uu.shape, dtype=np.complex128)
    src = spec[cv[ok] % h, cu[ok]]
    vals[ok] = np.where(neg[ok], np.conj(src), src)
    return vals


def lobe_from_values(box: LobeBox, vals: np.ndarray,
                     dot_fraction: float | None = 0.5) -> Lobe:
    """The lobe of :func:`lobe` from the spectrum's values ``vals`` at the box's bins.

    Parameters
    ----------
    box : LobeBox
        The bins (:func:`lobe_box`).
    vals : ndarray of complex, shape (box.vs.size, box.us.size)
        The spectrum there; not modified.  The bias refinement
        (:mod:`phasepose.bias`) gives here the exact model's spectrum,
        computed at these bins only.
    dot_fraction : float or None
        As for :func:`lobe`.

    Returns
    -------
    Lobe
        The same lobe as :func:`lobe` filters from the whole spectrum.

    Examples
    --------
    >>> import numpy as np
    >>> u, v = np.meshgrid(np.arange(256), np.arange(256))
    >>> image = np.cos(2 * np.pi * (0.1 * u + 0.02 * v)).astype(np.float32)
    >>> spec = spectrum(prepare(image)[0])
    >>> box = lobe_box(image.shape, np.array([0.1, 0.02]), 0.01)
    >>> lb = lobe_from_values(box, _box_values(spec, box), dot_fraction=None)
    >>> same = lobe(spec, image.shape, np.array([0.1, 0.02]), 0.01, dot_fraction=None)
    >>> bool(np.allclose(lb.field, same.field))
    True
    """
    h, w = box.shape
    us, vs = box.us, box.vs
    du, dv = us - box.ku0, vs - box.kv0
    mu = sfft.next_fast_len(us.size)
    mv = sfft.next_fast_len(vs.size)
    weights = _box_weights(box, dot_fraction)
    grid = np.zeros((mv, mu), dtype=np.complex128)
    if du[0] <= 0 <= du[-1] and dv[0] <= 0 <= dv[-1]:
        # The box's bins wrap round the grid: four blocks (quadrants about
        # the centre bin), each filtered into its place, not a scattered copy.
        ju, jv = -int(du[0]), -int(dv[0])  # the centre bin's index in the box
        for src_v, dst_v in ((slice(jv, None), slice(0, dv[-1] + 1)),
                             (slice(0, jv), slice(mv - jv, mv))):
            for src_u, dst_u in ((slice(ju, None), slice(0, du[-1] + 1)),
                                 (slice(0, ju), slice(mu - ju, mu))):
                np.multiply(vals[src_v, src_u], weights[src_v, src_u],
                            out=grid[dst_v, dst_u])
    else:
        grid[np.ix_(dv % mv, du % mu)] = vals * weights
    field = sfft.ifft2(grid) * (mu * mv / (w * h))
    return Lobe(field, np.arange(mu) * (w / mu), np.arange(mv) * (h / mv), box.ku0, box.kv0,
                (h, w), box.sigma_f)


def _box_weights(box: LobeBox, dot_fraction: float | None) -> np.ndarray:
    """The weights (read-only, the box's shape) by which :func:`lobe_from_values`
    multiplies a box's spectrum values: the Gaussian band-pass divided by the
    dot's transfer (none when ``dot_fraction`` is None).  Cached."""
    h, w = box.shape
    return _box_filter(h, w, float(box.f[0]), float(box.f[1]), box.sigma_f,
                       int(box.us[0]), box.us.size, int(box.vs[0]), box.vs.size, dot_fraction)


@functools.lru_cache(maxsize=8)
def _box_filter(h: int, w: int, fu: float, fv: float, sigma_f: float, u0: int, nu: int,
                v0: int, nv: int, dot_fraction: float | None) -> np.ndarray:
    """The weights :func:`lobe_from_values` multiplies a box's values by: the
    Gaussian, divided by the dot's transfer.  Cached: the bias refinement
    filters its model's lobes with the image's own filters."""
    f = np.array([fu, fv])
    us, vs = np.arange(u0, u0 + nu), np.arange(v0, v0 + nv)
    gv = np.exp(-((vs / h - f[1]) ** 2) / (2 * sigma_f**2))
    gu = np.exp(-((us / w - f[0]) ** 2) / (2 * sigma_f**2))
    if dot_fraction is None:
        weights = gv[:, None] * gu[None, :]
    else:
        weights = np.multiply.outer(gv, gu)
        weights /= _transfer(us / w, vs / h, f, dot_fraction)
    weights.flags.writeable = False
    return weights


def _sinc(x: float) -> float:
    """``np.sinc`` of one number."""
    if x == 0.0:
        return 1.0
    y = math.pi * x
    return math.sin(y) / y


def _transfer(fu: np.ndarray, fv: np.ndarray, f, dot_fraction: float) -> np.ndarray:
    """Transfer of one square dot (sides along the lattice axes) and one
    pixel at frequencies ``(fu, fv)`` (a box's columns and rows: the result
    is ``(fv.size, fu.size)``), relative to its value at ``f``, and never
    below :data:`MIN_TRANSFER` of it in magnitude.

    The dot's sinc arguments are linear in ``(fu, fv)``, so their sines are
    sums of products of a column's and a row's sines and cosines, and the
    pixel's sincs ride on the first of them: no sine over the whole box
    (the time saved is in ``docs/BENCHMARKS.md``, "What was tried").
    """
    radius = math.hypot(*f)
    d = dot_fraction / radius  # dot side in pixels
    ex = f / radius
    pu, pv = np.sinc(fu), np.sinc(fv)
    t = None
    for cu, cv in ((ex[0], ex[1]), (-ex[1], ex[0])):  # along, then across the axis
        arg_u, arg_v = np.pi * d * cu * fu, np.pi * d * cv * fv
        su, cos_u, sv, cos_v = np.sin(arg_u), np.cos(arg_u), np.sin(arg_v), np.cos(arg_v)
        if t is None:  # the pixel's sincs with the first sine
            su, cos_u, sv, cos_v = su * pu, cos_u * pu, sv * pv, cos_v * pv
        sine = np.multiply.outer(cos_v, su)
        sine += np.multiply.outer(sv, cos_u)
        arg = np.add.outer(arg_v, arg_u)
        with np.errstate(divide="ignore", invalid="ignore"):
            sine /= arg
        # Near a zero of the argument the sine has lost its relative
        # precision (the across-axis argument crosses zero at the lobe's
        # centre line): there, the series.
        small = np.abs(arg) < 1e-4
        if small.any():
            a = arg[small]
            scale = 1.0 if t is not None else (pv[:, None] * pu[None, :])[small]
            sine[small] = scale * (1 - a * a / 6)
        if t is None:
            t = sine
        else:
            t *= sine
    t0 = _sinc(d * radius) * _sinc(f[0]) * _sinc(f[1])
    t *= 1.0 / t0
    # Far from the band centre the transfer may cross zero: never divide by
    # less than MIN_TRANSFER of its central value.
    return np.copysign(np.maximum(np.abs(t), MIN_TRANSFER), t, out=t)


def start_gradient(lb: Lobe, reach: float | None = None) -> tuple[float, float]:
    """Phase gradient (rad/pixel) of a lobe from its neighbouring samples.

    Parameters
    ----------
    lb : Lobe
        A lobe of :func:`lobe`.
    reach : float, optional
        Use only the samples within this fraction of the half diagonal of
        the image centre (default: all of them).

    Returns
    -------
    (float, float)
        The mean phase gradient ``(a, b)`` along ``u`` and ``v``, rad per
        pixel.

    Notes
    -----
    Why: the residuals of the fit are wrapped, so its starting plane must be
    within a fraction of a cycle of the truth across the whole image; a
    spectral peak interpolated to 0.1 bin is not (1 bin is one cycle across
    the image).  The lobe's field is demodulated by its integer carrier, so
    the phase step between neighbouring coarse samples, averaged as
    ``angle(sum z[i+1] conj(z[i]))``, is the small remainder of the
    frequency, unambiguous up to half a coarse-grid sample per cycle.

    Examples
    --------
    >>> import phasepose
    >>> target = phasepose.Target(bits=6, period=9.0)
    >>> truth = phasepose.Pose(x=300.0, y=200.0, theta=0.3, pixel_size=1.5)  # 6 px per period
    >>> image = phasepose.render(target, truth, (128, 128))
    >>> spec = spectrum(prepare(image)[0])
    >>> peaks = find_lattice_peaks(spec, image.shape)
    >>> a, b = start_gradient(lobe(spec, image.shape, peaks.f1, float(np.hypot(*peaks.f1)) / 3))
    >>> round(2 * math.pi / math.hypot(a, b), 1)             # the period, pixels
    6.0
    """
    z = lb.field
    h, w = lb.shape
    mag = np.abs(z)
    if reach is not None:
        du = lb.u_grid - (w - 1) / 2.0
        dv = lb.v_grid - (h - 1) / 2.0
        mag = mag * ((du[None, :] ** 2 + dv[:, None] ** 2) <= reach**2 * (w * w + h * h) / 4.0)
    # Each product weighted by sqrt(|z1| |z0|): the sums of y1 conj(y0) with
    # y = z sqrt(|z|), two dot products over the rows (the pairs across a
    # row's end, in the first, taken off again).
    y = z * np.sqrt(mag)
    flat = y.ravel()
    su = np.vdot(flat[:-1], flat[1:]) - np.vdot(y[:-1, -1], y[1:, 0])
    sv = np.vdot(y[:-1], y[1:])
    a = 2 * np.pi * lb.ku / w
    b = 2 * np.pi * lb.kv / h
    if lb.u_grid.size > 1 and abs(su) > 0:
        a += float(np.angle(su)) / (lb.u_grid[1] - lb.u_grid[0])
    if lb.v_grid.size > 1 and abs(sv) > 0:
        b += float(np.angle(sv)) / (lb.v_grid[1] - lb.v_grid[0])
    return a, b


def _add_normal_equations(normal, rhs, basis, weights, res, i: int, n_free: int,
                         radial: bool) -> None:
    """Add the weighted normal equations of lobe ``i`` (rows of ``basis``: its
    ``n_free`` own terms, then the shared radial term when ``radial``) to the
    joint system ``normal @ x = rhs`` of :func:`fit_phase_planes`, in place."""
    wc = basis * weights
    nn = wc @ basis.T
    nr = wc @ res
    sl = slice(i * n_free, (i + 1) * n_free)
    normal[sl, sl] += nn[:n_free, :n_free]
    rhs[sl] += nr[:n_free]
    if radial:
        normal[sl, -1] += nn[:n_free, -1]
        normal[-1, sl] += nn[-1, :n_free]
        normal[-1, -1] += nn[-1, -1]
        rhs[-1] += nr[-1]


def _solve_scaled(normal, rhs):
    """The solution of ``normal @ x = rhs``, the columns scaled for conditioning
    (coordinates are in pixels); None when the system is singular."""
    scale = np.sqrt(np.maximum(np.diag(normal), 1e-300))
    try:
        return np.linalg.solve(normal / np.outer(scale, scale), rhs / scale) / scale
    except np.linalg.LinAlgError:
        return None


def fit_phase_planes(lobes, *, model: str = "radial", iterations: int = 3,
                     edges: bool = False) -> tuple[PhasePlane, PhasePlane] | None:
    """Fit the lattice phase of both lobes by weighted least squares.

    Parameters
    ----------
    lobes : pair of Lobe
        The band-passed lobes of the two lattice axes (:func:`lobe`).  Each
        fit starts from its lobe's own phase steps (:func:`start_gradient`),
        not from the frequency the lobe was filtered at: near ``fu = 0`` a
        lobe is filtered at ``-f``, and a start taken from ``f`` would have
        the opposite gradient.
    model : {"plane", "radial", "cubic"}
        The paper's planes; planes with one shared third-order radial
        distortion term; or planes with a free degree-3 polynomial each.
    iterations : int
        Reweighting iterations.
    edges : bool
        Leave out of the fit the samples within :data:`EDGE_REACH` filter
        widths of a boundary between lattice and no lattice (see Notes),
        unless that would leave less than :data:`EDGE_KEEP` of the weight.

    Returns
    -------
    (PhasePlane, PhasePlane) or None
        None when a lobe has no usable signal.

    Raises
    ------
    ValueError
        If ``model`` is not one of :data:`PHASE_MODELS`.

    Notes
    -----
    Weights are ``|field|^2`` (the inverse of the phase-noise variance) times
    a Tukey biweight of the amplitude-scaled residual ``|field| dPhi``, whose
    scale is re-estimated (MAD) at each iteration: occluded, dark or blurred
    parts of the image count little, and samples whose phase departs from
    the model by far more than their noise (occlusion edges, dust) not at
    all.  The residual phase is taken against the current model, so no
    unwrapping is needed.  The radial term is odd, so on a centred image it
    is uncorrelated with the phase at the centre, and being shared by both
    axes it costs one parameter; the free polynomial costs seven per axis and
    follows the code's own small phase ripples on images of few periods.

    A lobe's coarse samples are 0.9 ``sigma_x`` apart, and its noise is
    correlated over about 15 of them; every other sample (1.8 ``sigma_x``)
    carries almost all the same information (the same spread on noisy
    images), at a quarter of the cost.  But fewer samples also alias the
    code's three-period amplitude pattern into the fit, a bias that only
    many cells average out (on 1024-pixel images it doubled the fast mode's
    error, to 2e-4 pixel; on 2048-pixel images no change).  So the fit takes
    every other sample only where at least :data:`MIN_FIT_SIDE` remain on
    each side: on lobes of images of about 1500 pixels and more.

    Where the lattice ends inside the image (the edge of a finite grid, an
    occluder), the band-passed lobe is distorted over the filter's support:
    on a grid's straight edge its phase was off by up to 1e-2 rad where its
    amplitude is half the full one, up to 4e-3 one filter width ``sigma_x``
    further in, 1e-3 at 1.7, below 1e-5 at 2.5 (``docs/DECODER.md``, "Edges
    and occluders").  Such an error is shared by every sample along the
    boundary, which the residual scale does not see: along a straight edge
    the stated uncertainty was 100 times too small.  So where the lobe's
    amplitude falls below :data:`EDGE_FRACTION` of its largest within
    ``3 sigma_x`` (a hole; the code's missing lines never fall below 0.2),
    the covariance of each parameter is raised to its delete-one-block
    jackknife's (:data:`JACKKNIFE_BLOCKS` squared blocks of the image), and
    with ``edges`` the samples near the hole are left out.

    References
    ----------
    A. N. André et al., IEEE Trans. Instrum. Meas. 70 (2021), Section III-A
    and Fig. 2.d (the phase plane), doi:10.1109/TIM.2020.3009353.

    Examples
    --------
    >>> import phasepose
    >>> target = phasepose.Target(bits=6, period=9.0)
    >>> truth = phasepose.Pose(x=300.0, y=200.0, theta=0.3, pixel_size=1.5)  # 6 px per period
    >>> image = phasepose.render(target, truth, (128, 128))
    >>> spec = spectrum(prepare(image)[0])
    >>> peaks = find_lattice_peaks(spec, image.shape)
    >>> lobes = [lobe(spec, image.shape, f, float(np.hypot(*f)) / 3) for f in (peaks.f1, peaks.f2)]
    >>> planes = fit_phase_planes(lobes, model="plane")
    >>> [round(p.period, 3) for p in planes]
    [6.0, 6.0]
    >>> theta = math.atan2(planes[0].b, planes[0].a)         # the lattice's angle, rad
    >>> round(theta, 3)
    0.3
    """
    if model not in PHASE_MODELS:
        raise ValueError(f"phase model must be one of {PHASE_MODELS}, got {model!r}")
    h, w = lobes[0].shape
    cu, cv = (w - 1) / 2.0, (h - 1) / 2.0
    su, sv = w / 2.0, h / 2.0
    r2 = su * su + sv * sv
    n_free = 10 if model == "cubic" else 3
    radial = model == "radial"
    # Rows of each axis's basis: du, dv, 1, the higher terms, then (radial
    # model) the radial term, which depends on the current gradient and is
    # rewritten before each use.  One array with a contiguous row per term,
    # so that the model phase and the normal equations are one product each.
    n_cols = n_free + radial
    per_axis = []
    for lb in lobes:
        if min(lb.field.shape) >= 2 * MIN_FIT_SIDE:
            lb = replace(lb, field=lb.field[::2, ::2], u_grid=lb.u_grid[::2],
                         v_grid=lb.v_grid[::2])
        mv, mu = lb.field.shape
        basis = np.empty((n_cols, mv * mu))
        du, dv = basis[0], basis[1]  # the offsets of every sample, by rows
        du.reshape(mv, mu)[:] = lb.u_grid - cu
        dv.reshape(mv, mu)[:] = (lb.v_grid - cv)[:, None]
        basis[2] = 1.0
        z = lb.with_carrier()
        mag = np.abs(z).ravel()
        if not np.isfinite(mag).all() or mag.sum() <= 0:
            return None
        # Samples near a boundary between lattice and no lattice: kept out
        # of the fit (``edges``), and the covariance raised to the
        # jackknife's (always).
        near = _near_boundary(lb, np.abs(lb.field))
        boundary = 0.0
        if near is not None:
            kept = np.where(near.ravel(), 0.0, mag)
            boundary = 1.0 - float(np.dot(kept, kept) / np.dot(mag, mag))
            if edges and boundary <= 1.0 - EDGE_KEEP:
                mag = kept
        a, b = start_gradient(lb)
        # The phase at the centre, demodulated by the start gradient
        # (separable: one exponential per row and one per column).
        demod = (z * np.exp(-1j * b * (lb.v_grid - cv))[:, None]
                 * np.exp(-1j * a * (lb.u_grid - cu))[None, :])
        c = float(np.angle(np.sum(demod.ravel() * mag)))
        if model == "cubic":
            x, y = du / su, dv / sv
            for row, (i, j) in enumerate(_HIGHER_TERMS, start=3):
                basis[row] = x**i * y**j
        coef = np.zeros(n_cols)
        coef[:3] = a, b, c
        per_axis.append(dict(mag=mag, mag2=mag * mag, basis=basis, boundary=boundary,
                             blocks=_blocks(lb, h, w) if near is not None else None,
                             coef=coef, robust=np.ones(du.size), lb=lb,
                             angle=np.angle(z).ravel(), rho=(du * du + dv * dv) / r2))
    k = 0.0

    def residual(ax):
        """The wrapped phase of z against the current model, without a
        complex exponential; the radial column brought up to date first."""
        co, basis = ax["coef"], ax["basis"]
        if radial:
            np.multiply(co[0] * basis[0] + co[1] * basis[1], ax["rho"], out=basis[-1])
            co[-1] = k
        res = ax["angle"] - co @ basis
        turns = np.multiply(res, 0.5 / np.pi)
        np.rint(turns, out=turns)
        turns *= 2 * np.pi
        res -= turns
        return res

    size = 2 * n_free + radial
    for it in range(iterations):
        normal = np.zeros((size, size))
        rhs_vec = np.zeros(size)
        for i, ax in enumerate(per_axis):
            res = residual(ax)
            if it > 0:
                scaled = np.abs(res)  # |res mag|: the biweight is even
                scaled *= ax["mag"]
                used = ax["robust"] > 0
                scale = 1.4826 * median(scaled[used]) if np.any(used) else 0.0
                if scale > 0:
                    # (1 - xr^2)^2 where |xr| < 1, else 0.
                    scaled *= 1.0 / (4.685 * scale)
                    np.multiply(scaled, scaled, out=scaled)
                    np.subtract(1.0, scaled, out=scaled)
                    np.maximum(scaled, 0.0, out=scaled)
                    ax["robust"] = np.multiply(scaled, scaled, out=scaled)
            # Weighted normal equations, solved directly: small and well posed
            # (coordinates are in pixels, so scale the columns for conditioning).
            _add_normal_equations(normal, rhs_vec, ax["basis"],
                                 ax["mag2"] * ax["robust"] if it > 0 else ax["mag2"],
                                 res, i, n_free, radial)
        sol = _solve_scaled(normal, rhs_vec)
        if sol is None:
            return None
        for i, ax in enumerate(per_axis):
            ax["coef"][:n_free] += sol[i * n_free:(i + 1) * n_free]
        if radial:
            k += float(sol[-1])

    planes = []
    for ax in per_axis:
        res = residual(ax)
        wt = ax["mag2"] * ax["robust"]
        sw_sum = wt.sum()
        if sw_sum <= 0:
            return None
        basis = ax["basis"]
        # Covariance: residual scale from the data, inflated by the
        # correlation of neighbouring coarse samples (the band-pass
        # correlates the noise over an area 4 pi sigma_x^2 with
        # sigma_x = 1 / (2 pi sigma_f)).
        normal = (basis * wt) @ basis.T
        n_used = int(np.count_nonzero(wt > 1e-12 * wt.max()))
        dof = max(n_used - basis.shape[0], 1)
        wres2 = float(np.dot(wt, res * res))
        s2 = wres2 / dof
        lb = ax["lb"]
        sigma_x = 1.0 / (2 * np.pi * lb.sigma_f)
        cell = (w / lb.u_grid.size) * (h / lb.v_grid.size)
        inflation = max(1.0, 4 * np.pi * sigma_x**2 / cell)
        try:
            cov = np.linalg.inv(normal)[:3, :3] * s2 * inflation
        except np.linalg.LinAlgError:
            return None
        if ax["blocks"] is not None:  # the lobe has a hole
            cov = _with_jackknife(cov, basis, wt, res, ax["blocks"], normal)
        co = ax["coef"]
        planes.append(PhasePlane(
            float(co[0]), float(co[1]), float(co[2]), cov,
            float(np.sqrt(wres2 / sw_sum)),
            float(np.dot(wt, ax["mag"]) / sw_sum), n_used,
            radial=k if radial else 0.0,
            higher=tuple(float(v) for v in co[3:n_free]), half_size=(su, sv),
            boundary=ax["boundary"], weights=wt))
    return planes[0], planes[1]


def _near_boundary(lb: Lobe, mag: np.ndarray) -> np.ndarray | None:
    """The samples of a lobe within :data:`EDGE_REACH` filter widths of a hole
    (boolean, the field's shape), or None where the lobe has no hole.

    ``mag`` is the lobe's amplitude.  It is compared, taper compensated, with
    its largest within three filter widths; samples in the border's taper
    (where :func:`prepare`'s window is below one half) are not tested.  The
    lobe is circular, so a hole at one border is near the samples at the other.
    """
    h, w = lb.shape
    if lb.u_grid.size < 2 or lb.v_grid.size < 2:
        return None
    inside, floor = _taper_grid(h, w, lb.u_grid.tobytes(), lb.v_grid.tobytes())
    comp = mag / floor
    comp *= inside
    if not inside.any() or comp[inside].min() >= EDGE_FRACTION * comp.max():
        # No hole anywhere: most images.
        return None
    sigma_x = 1.0 / (2 * np.pi * lb.sigma_f)
    sv, su = lb.v_grid[1] - lb.v_grid[0], lb.u_grid[1] - lb.u_grid[0]
    size = (2 * max(1, round(3 * sigma_x / sv)) + 1, 2 * max(1, round(3 * sigma_x / su)) + 1)
    hole = inside & (comp < EDGE_FRACTION * ndimage.maximum_filter(comp, size=size, mode="wrap"))
    if not hole.any():
        return None
    reach = EDGE_REACH * sigma_x
    pv = min(hole.shape[0], math.ceil(reach / sv) + 1)
    pu = min(hole.shape[1], math.ceil(reach / su) + 1)
    padded = np.pad(hole, ((pv, pv), (pu, pu)), mode="wrap")
    dist = ndimage.distance_transform_edt(~padded, sampling=(sv, su))[pv:-pv, pu:-pu]
    return dist <= reach


@functools.lru_cache(maxsize=8)
def _taper_grid(h: int, w: int, u_grid: bytes, v_grid: bytes):
    """Where :func:`prepare`'s window is over one half at a lobe's samples
    (``u_grid`` and ``v_grid``, float64 bytes), and the window there, at least
    one half.  Cached: one per image size and lobe grid."""
    u, v = np.frombuffer(u_grid), np.frombuffer(v_grid)
    t = (np.interp(v, np.arange(h), _taper(h, TAPER))[:, None]
         * np.interp(u, np.arange(w), _taper(w, TAPER))[None, :])
    inside, floor = t > 0.5, np.maximum(t, 0.5)
    inside.flags.writeable = False
    floor.flags.writeable = False
    return inside, floor


def _blocks(lb: Lobe, h: int, w: int) -> np.ndarray:
    """The block (0 to ``JACKKNIFE_BLOCKS**2 - 1``) of the image of each coarse sample."""
    n = JACKKNIFE_BLOCKS
    bu = np.minimum((lb.u_grid * (n / w)).astype(int), n - 1)
    bv = np.minimum((lb.v_grid * (n / h)).astype(int), n - 1)
    return (bv[:, None] * n + bu[None, :]).ravel()


def _with_jackknife(cov: np.ndarray, basis: np.ndarray, wt: np.ndarray, res: np.ndarray,
                    blocks: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """``cov`` (of ``a, b, c``) with each variance raised to its delete-one-block
    jackknife's, the correlations kept.

    Why: an error shared by the samples along a boundary (a lattice's end, an
    occluder) moves the fit by far more than the residual scale says; the fit
    without the block that holds it moves by as much.
    """
    wc = basis * wt
    rhs = wc @ res
    try:
        full = np.linalg.solve(normal, rhs)[:3]
    except np.linalg.LinAlgError:
        return cov
    deltas = []
    for g in np.unique(blocks[wt > 0]):
        sel = blocks == g
        try:
            sol = np.linalg.solve(normal - wc[:, sel] @ basis[:, sel].T,
                                  rhs - wc[:, sel] @ res[sel])
        except np.linalg.LinAlgError:
            continue
        deltas.append(sol[:3] - full)
    n = len(deltas)
    if n < 2:
        return cov
    d = np.array(deltas)
    jack = np.diag((n - 1) / n * (d.T @ d))
    sd = np.sqrt(np.maximum(np.diag(cov), 1e-300))
    scale = np.sqrt(np.maximum(jack, sd * sd)) / sd
    return cov * np.outer(scale, scale)
