"""The camera simulator: exact images of a target at a pose, and their degradations.

:func:`render` turns the exact coverage of the target's dots
(:func:`phasepose.model.coverage`, SPEC sections 1 and 2) into a camera image with
the degradations studied in Section IV of the paper (low light dynamics,
defocus, noise, non-uniform illumination, dust and occlusion), described by a
:class:`Degradations`.

The image model, in the order light meets it:

1. coverage ``c`` in [0, 1]: the fraction of each pixel covered by dots;
2. radiance ``black + (white - black) c`` in grey levels, times ``1 - dust``
   (opaque dark specks lying on the target);
3. blur by the point-spread function (Gaussian and/or uniform disc);
4. times the illumination field ``1 - illumination B``;
5. occluded pixels set to 0 (black discs in front of the target);
6. shot noise (Poisson in electrons), read noise (Gaussian in grey levels);
7. rounding and clipping to ``[0, 2**bit_depth - 1]``.

References
----------
A. N. André, P. Sandoz, B. Mauzé, M. Jacquot, G. J. Laurent, "Robust
phase-based decoding for absolute (X, Y, Θ) positioning by vision", IEEE Trans.
Instrum. Meas. 70 (2021), Section IV, doi:10.1109/TIM.2020.3009353.

Examples
--------
>>> from phasepose import Degradations, Pose, Target, render
>>> camera = Degradations(blur_sigma=1.0, black=200, white=3500, bit_depth=12,
...                       shot_noise=True, read_noise=2.0)
>>> image = render(Target(bits=6, period=9.0), Pose(300, 200, 0.3, 1.5), (128, 128), camera,
...                seed=1)
>>> image.dtype, image.shape
(dtype('uint16'), (128, 128))
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import fft as sfft

from .model import check_shape, check_target_pose, coverage
from .pose import Pose
from .target import Target

__all__ = [
    "BIT_DEPTHS",
    "DEFAULT_FULL_WELL",
    "Degradations",
    "RenderMasks",
    "occlusion_mask",
    "render",
]

#: Bit depths a rendered image may have.
BIT_DEPTHS = (8, 10, 12, 16)
#: Full-well capacity (electrons at full scale) used when ``shot_noise=True``;
#: that of the camera of the paper's experiments (Sony IMX264 sensor, ~10 ke-).
DEFAULT_FULL_WELL = 10_000.0

# Size of the illumination bump, as a fraction of the image's larger side.
_BUMP_SIGMA = (0.5, 1.0)
# Sub-samples per pixel side of the disc point-spread function.
_DISC_SUBSAMPLES = 16


def _non_negative(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v) or v < 0:
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    return v


def _fraction(name: str, value) -> float:
    v = _non_negative(name, value)
    if v > 1:
        raise ValueError(f"{name} must be between 0 and 1, got {value!r}")
    return v


def _radius_range(name: str, value) -> tuple[float, float]:
    message = f"{name} must be two numbers 0 < min <= max, got {value!r}"
    try:
        lo, hi = (float(r) for r in value)
    except (TypeError, ValueError):
        raise ValueError(message) from None
    if not (math.isfinite(hi) and 0 < lo <= hi):
        raise ValueError(message)
    return lo, hi


def _seed_sequence(seed) -> np.random.SeedSequence:
    if isinstance(seed, np.random.SeedSequence):
        return seed
    if seed is None:
        return np.random.SeedSequence()
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError("seed must be a non-negative integer, a SeedSequence or None, "
                         f"got {seed!r}")
    return np.random.SeedSequence(int(seed))


# -- degradations ----------------------------------------------------------------
@dataclass(frozen=True)
class Degradations:
    """The image degradations of the paper's Section IV; every default means "none".

    Parameters
    ----------
    blur_sigma : float
        Standard deviation (pixels) of a Gaussian point-spread function.
    blur_radius : float
        Radius (pixels) of a uniform disc point-spread function (defocus);
        combined with ``blur_sigma`` when both are set.
    dust : int
        Number of opaque dark specks lying on the target, centred uniformly in
        the field of view, drawn before the blur.
    dust_radius : (float, float)
        Range (pixels) of the specks' radii, drawn uniformly.
    illumination : float
        Relative amplitude, 0 to 1, of a smooth non-uniform illumination: the
        image is multiplied by ``1 - illumination B`` where
        ``B = (g_max - g) / (g_max - g_min)`` is normalised to [0, 1] over the
        image and ``g`` is a Gaussian bump of random centre (uniform in the
        image) and random standard deviation (uniform in 0.5 to 1 times the
        image's larger side).  The brightest pixel gets 1, the darkest
        ``1 - illumination``.
    occlusion : float
        Fraction, 0 to 1, of the image's pixels covered by black discs (pixel
        value 0 before noise), placed as in the paper: radius uniform in
        ``occlusion_radius``, centre uniform in the image, discs added one by
        one until the covered fraction reaches ``occlusion``.  See
        :func:`occlusion_mask`.
    occlusion_radius : (float, float)
        Range of the occluding discs' radii, in pixels per 1024 pixels of the
        image's larger side (the paper's 20 to 75 pixels in 1024 x 1024 images).
    black, white : float
        Grey levels of the background and of a dot under full illumination: the
        image dynamics (0 - 3754 and 70 - 90 of 12 bits in the paper's Table I).
        ``white=None`` means full scale, ``2**bit_depth - 1``.
    bit_depth : int
        8, 10, 12 or 16: the output holds integers in ``[0, 2**bit_depth - 1]``.
    shot_noise : bool or float
        Poisson (photon) noise.  A number is the full-well capacity: the number
        of electrons at the full-scale grey level ``2**bit_depth - 1``, so the
        gain is ``(2**bit_depth - 1) / full_well`` grey levels per electron and
        the noise variance of a pixel of grey level ``g`` is ``gain * g``
        (grey levels squared).  ``True`` means :data:`DEFAULT_FULL_WELL`.
        Being fixed by the camera, the gain makes low-light images noisier.
    read_noise : float
        Standard deviation (grey levels) of an additive Gaussian noise.

    Raises
    ------
    ValueError
        If a parameter is out of its range; the message names it.

    References
    ----------
    A. N. André et al., IEEE Trans. Instrum. Meas. 70 (2021), Section IV
    (B: low light, C: defocus, D: noise and illumination, E: occlusion),
    doi:10.1109/TIM.2020.3009353.

    Examples
    --------
    The camera of the paper's Table I, and the same with a third of the image
    hidden:

    >>> nominal = Degradations(black=0, white=3754, bit_depth=12, shot_noise=True,
    ...                        read_noise=1.0)
    >>> nominal.white_level, nominal.full_well
    (3754.0, 10000.0)
    >>> from dataclasses import replace
    >>> replace(nominal, occlusion=0.3).occlusion
    0.3
    >>> Degradations(bit_depth=9)
    Traceback (most recent call last):
    ...
    ValueError: bit_depth must be one of 8, 10, 12, 16, got 9
    """

    blur_sigma: float = 0.0
    blur_radius: float = 0.0
    dust: int = 0
    dust_radius: tuple[float, float] = (1.0, 3.0)
    illumination: float = 0.0
    occlusion: float = 0.0
    occlusion_radius: tuple[float, float] = (20.0, 75.0)
    black: float = 0.0
    white: float | None = None
    bit_depth: int = 16
    shot_noise: bool | float = False
    read_noise: float = 0.0

    def __post_init__(self):
        set_ = object.__setattr__
        set_(self, "blur_sigma", _non_negative("blur_sigma", self.blur_sigma))
        set_(self, "blur_radius", _non_negative("blur_radius", self.blur_radius))
        dust = self.dust
        if isinstance(dust, bool) or not isinstance(dust, (int, np.integer)) or dust < 0:
            raise ValueError(f"dust must be a number of specks, an integer >= 0, got {dust!r}")
        set_(self, "dust", int(self.dust))
        set_(self, "dust_radius", _radius_range("dust_radius", self.dust_radius))
        set_(self, "illumination", _fraction("illumination", self.illumination))
        set_(self, "occlusion", _fraction("occlusion", self.occlusion))
        set_(self, "occlusion_radius", _radius_range("occlusion_radius", self.occlusion_radius))
        if isinstance(self.bit_depth, bool) or self.bit_depth not in BIT_DEPTHS:
            raise ValueError(f"bit_depth must be one of {', '.join(map(str, BIT_DEPTHS))}, "
                             f"got {self.bit_depth!r}")
        set_(self, "bit_depth", int(self.bit_depth))
        full = 2**self.bit_depth - 1
        set_(self, "black", _non_negative("black", self.black))
        if self.white is not None:
            set_(self, "white", _non_negative("white", self.white))
        if self.white_level > full:
            raise ValueError(f"white must be at most {full} for {self.bit_depth} bits, "
                             f"got {self.white}")
        if self.black >= self.white_level:
            raise ValueError(f"black ({self.black}) must be below white ({self.white_level})")
        if not isinstance(self.shot_noise, (bool, np.bool_)):
            well = _non_negative("shot_noise", self.shot_noise)
            if well == 0:
                raise ValueError("shot_noise must be True, False or a positive full-well "
                                 "electron count, got 0")
            set_(self, "shot_noise", well)
        else:
            set_(self, "shot_noise", bool(self.shot_noise))
        set_(self, "read_noise", _non_negative("read_noise", self.read_noise))

    @property
    def white_level(self) -> float:
        """Grey level of a dot: ``white``, or full scale when ``white`` is None."""
        return float(2**self.bit_depth - 1) if self.white is None else self.white

    @property
    def full_well(self) -> float | None:
        """Electrons at full scale, or None without shot noise."""
        if self.shot_noise is True:
            return DEFAULT_FULL_WELL
        return None if self.shot_noise is False else float(self.shot_noise)


@dataclass(frozen=True, eq=False)
class RenderMasks:
    """What :func:`render` did to an image besides drawing the target.

    Attributes
    ----------
    occlusion : ndarray of bool, shape (H, W)
        Pixels covered by the occluding discs.
    dust : ndarray of float, shape (H, W)
        Fraction of each pixel covered by dust specks (before the blur).
    illumination : ndarray of float, shape (H, W)
        The illumination field, 1 where uniform.

    Examples
    --------
    >>> from phasepose import Pose, Target
    >>> _, masks = render(Target(bits=6, period=9.0), Pose(300, 200, 0.3, 1.5), (128, 128),
    ...                   Degradations(occlusion=0.2), seed=1, return_masks=True)
    >>> 0.2 <= masks.occluded_fraction < 0.25     # at least what was asked
    True
    """

    occlusion: np.ndarray
    dust: np.ndarray
    illumination: np.ndarray

    @property
    def occluded_fraction(self) -> float:
        """Achieved fraction of the image covered by the occluding discs."""
        return float(self.occlusion.mean())


def occlusion_mask(shape, fraction: float, *, radius=(20.0, 75.0), seed=None) -> np.ndarray:
    """Black discs covering a given fraction of an image, as in the paper's Section IV-E.

    Parameters
    ----------
    shape : tuple of 2 int
        Image size ``(H, W)``.
    fraction : float
        Fraction of the pixels to cover, 0 to 1.
    radius : (float, float)
        Range of the discs' radii, in pixels per 1024 pixels of the image's
        larger side, drawn uniformly.
    seed : int, numpy Generator or SeedSequence, optional
        Random source (see :func:`numpy.random.default_rng`).

    Returns
    -------
    ndarray of bool, shape (H, W)
        True on the pixels whose centre lies in a disc.

    Raises
    ------
    ValueError
        If ``shape`` is not two positive integers, ``fraction`` not in
        ``[0, 1]``, or ``radius`` not two numbers ``0 < min <= max``.

    Notes
    -----
    Discs of random radius and centre (uniform over the image) are added one
    by one until at least ``fraction`` of the pixels are covered, so the
    achieved fraction exceeds the request by less than one disc's area.  For a
    given seed the discs come in the same order whatever ``fraction``: a
    larger fraction extends the mask of a smaller one, which gives the
    paper's progressive occlusion.

    References
    ----------
    A. N. André et al., IEEE Trans. Instrum. Meas. 70 (2021), Section IV-E,
    doi:10.1109/TIM.2020.3009353.

    Examples
    --------
    >>> small = occlusion_mask((100, 100), 0.3, seed=0)
    >>> large = occlusion_mask((100, 100), 0.5, seed=0)
    >>> bool(small.mean() >= 0.3), bool((small & ~large).any())   # nested masks
    (True, False)
    """
    h, w = check_shape(shape)
    fraction = _fraction("occlusion fraction", fraction)
    lo, hi = _radius_range("occlusion radius", radius)
    rng = np.random.default_rng(seed)
    mask = np.zeros((h, w), dtype=bool)
    goal = fraction * h * w
    scale = max(h, w) / 1024.0
    covered = 0
    while covered < goal:
        r = rng.uniform(lo, hi) * scale
        cu = rng.uniform(-0.5, w - 0.5)
        cv = rng.uniform(-0.5, h - 0.5)
        i0, i1 = max(0, math.ceil(cv - r)), min(h - 1, math.floor(cv + r))
        j0, j1 = max(0, math.ceil(cu - r)), min(w - 1, math.floor(cu + r))
        if i0 > i1 or j0 > j1:
            continue
        dv = np.arange(i0, i1 + 1)[:, None] - cv
        du = np.arange(j0, j1 + 1)[None, :] - cu
        disc = dv * dv + du * du <= r * r
        box = mask[i0 : i1 + 1, j0 : j1 + 1]
        covered += int(np.count_nonzero(disc & ~box))
        box |= disc
    return mask


def _blur_margin(d: Degradations) -> int:
    """Pixels rendered around the image so that the blur sees the target beyond its edges.

    The Gaussian is negligible (< 1e-8 of its peak) beyond 6 sigma; the disc
    kernel reaches ``radius + 1`` pixels.
    """
    if d.blur_sigma == 0 and d.blur_radius == 0:
        return 0
    return int(math.ceil(6 * d.blur_sigma + d.blur_radius)) + 2


def _dust_cover(shape, offset: int, n: int, radius, rng) -> np.ndarray:
    """Fraction of each pixel of a canvas covered by ``n`` dark specks.

    The specks' centres are uniform over the image, which starts at pixel
    ``(offset, offset)`` of the canvas.  A pixel's coverage is approximated by
    ``clip(r + 1/2 - distance, 0, 1)``, its distance to the speck's centre.
    """
    hc, wc = shape
    cover = np.zeros(hc * wc)
    if n == 0:
        return cover.reshape(hc, wc)
    lo, hi = radius
    r = rng.uniform(lo, hi, n)
    h, w = hc - 2 * offset, wc - 2 * offset
    cu = rng.uniform(-0.5, w - 0.5, n) + offset
    cv = rng.uniform(-0.5, h - 0.5, n) + offset
    reach = int(math.ceil(hi + 0.5))
    steps = np.arange(-reach, reach + 1)
    ii = np.rint(cv).astype(np.int64)[:, None] + steps                # (n, k)
    jj = np.rint(cu).astype(np.int64)[:, None] + steps
    dist = np.hypot((ii - cv[:, None])[:, :, None], (jj - cu[:, None])[:, None, :])
    value = np.clip(r[:, None, None] + 0.5 - dist, 0.0, 1.0)
    inside = ((ii >= 0) & (ii < hc))[:, :, None] & ((jj >= 0) & (jj < wc))[:, None, :]
    index = ii[:, :, None] * wc + jj[:, None, :]
    np.maximum.at(cover, index[inside], value[inside])
    return cover.reshape(hc, wc)


def _illumination_field(shape, amplitude: float, rng) -> np.ndarray:
    """``1 - amplitude B``: ``B`` the complement of a Gaussian bump, normalised to [0, 1].

    See :class:`Degradations`.
    """
    h, w = shape
    cu = rng.uniform(-0.5, w - 0.5)
    cv = rng.uniform(-0.5, h - 0.5)
    sigma = rng.uniform(*_BUMP_SIGMA) * max(h, w)
    if amplitude == 0:
        return np.ones((h, w))
    gu = np.exp(-0.5 * ((np.arange(w) - cu) / sigma) ** 2)
    gv = np.exp(-0.5 * ((np.arange(h) - cv) / sigma) ** 2)
    # The bump is separable and positive: its extremes are those of its factors.
    g_min, g_max = gv.min() * gu.min(), gv.max() * gu.max()
    if g_max == g_min:
        return np.ones((h, w))
    scale = amplitude / (g_max - g_min)
    field = np.multiply.outer(gv * scale, gu)
    field += 1.0 - amplitude * g_max / (g_max - g_min)
    return field


def _disc_kernel(radius: float) -> np.ndarray:
    """The uniform disc PSF averaged over each pixel (sub-sampled), summing to 1."""
    reach = int(math.ceil(radius + 0.5))
    n = _DISC_SUBSAMPLES
    sub = (np.arange(n) + 0.5) / n - 0.5
    pos = (np.arange(-reach, reach + 1)[:, None] + sub).ravel()
    inside = (pos[:, None] ** 2 + pos[None, :] ** 2) <= radius * radius
    size = 2 * reach + 1
    kernel = inside.reshape(size, n, size, n).mean(axis=(1, 3))
    total = kernel.sum()
    if total == 0:  # a disc far smaller than a pixel: no blur
        kernel[reach, reach] = 1.0
        total = 1.0
    return kernel / total


def _blur(image: np.ndarray, sigma: float, radius: float) -> np.ndarray:
    """Convolve ``image`` with the Gaussian and disc PSFs (periodic, by FFT).

    The Gaussian enters by its analytic transfer function
    ``exp(-2 pi**2 sigma**2 f**2)`` (f in cycles per pixel): exact at every
    frequency of the sampled image, for any ``sigma`` including below one
    pixel, where a sampled kernel is nearly a Dirac.  Cut at the Nyquist
    frequency, it rings slightly for ``sigma`` of 0.1 to 0.7 pixel (negative
    lobes down to -1.5 % of its sum).  Both kernels sum to 1, so the total
    intensity is kept.  Callers pad the image so that the periodic wrap never
    reaches the pixels they keep.
    """
    if sigma == 0 and radius == 0:
        return image
    h, w = image.shape
    nh, nw = sfft.next_fast_len(h, real=True), sfft.next_fast_len(w, real=True)
    spectrum = sfft.rfft2(image, s=(nh, nw), workers=1)
    if sigma > 0:
        fy = sfft.fftfreq(nh)
        fx = sfft.rfftfreq(nw)
        spectrum *= np.exp(-2 * (np.pi * sigma * fy) ** 2)[:, None]
        spectrum *= np.exp(-2 * (np.pi * sigma * fx) ** 2)[None, :]
    if radius > 0:
        # The kernel is even in each axis: its transfer function is the real
        # cosine sum Cy k Cx^T, far cheaper than a third full-size FFT.
        kernel = _disc_kernel(radius)
        reach = kernel.shape[0] // 2
        taps = np.arange(-reach, reach + 1)
        cy = np.cos(2 * np.pi * np.outer(sfft.fftfreq(nh), taps))
        cx = np.cos(2 * np.pi * np.outer(sfft.rfftfreq(nw), taps))
        spectrum *= (cy @ kernel) @ cx.T
    return sfft.irfft2(spectrum, s=(nh, nw), workers=1)[:h, :w]


def _check_render_size(shape) -> None:
    """Refuse, before anything is allocated, an image larger than the readers read back
    (:data:`phasepose.io.MAX_PIXELS`): its float64 planes alone would take 8 bytes a pixel."""
    from . import io as image_io

    h, w = check_shape(shape)
    if h * w > image_io.MAX_PIXELS:
        raise ValueError(f"an image of {w} x {h} = {h * w / 1e6:.1f} Mpx is above the limit of "
                         f"{image_io.MAX_PIXELS / 1e6:.1f} Mpx (phasepose.io.MAX_PIXELS, the "
                         "largest image read back): not rendered")


def render(target: Target, pose: Pose, shape, degradations: Degradations | None = None, *,
           seed=None, return_masks: bool = False, camera=None):
    """Image of a target at a pose, optionally degraded as in the paper's Section IV.

    Parameters
    ----------
    target : Target
        The encoded target.
    pose : Pose or TiltedPose
        Its pose (SPEC section 2, or section 6 for a
        :class:`~phasepose.camera.TiltedPose`): a measurement of the image
        must return it.
    shape : tuple of 2 int
        Image size ``(H, W)``.
    degradations : Degradations, optional
        The degradations to apply; None gives the exact coverage.
    seed : int or SeedSequence, optional
        Random seed: the same seed gives the same image.  Each degradation
        draws from its own stream, so changing one (say the occlusion
        fraction) leaves the others' random draws unchanged.
    return_masks : bool
        Also return a :class:`RenderMasks` with the occlusion mask, the dust
        and the illumination field.
    camera : Camera, optional
        The pinhole (or telecentric) camera of a tilted pose
        (:func:`phasepose.model.coverage`).

    Returns
    -------
    image : ndarray
        Without degradations, the float64 :func:`coverage` (dots 1, background
        0).  With degradations, integer grey levels in
        ``[0, 2**bit_depth - 1]``: uint8 for 8 bits, uint16 otherwise.
    masks : RenderMasks
        Only when ``return_masks`` is true.

    Raises
    ------
    ValueError
        If ``target``, ``pose`` or ``degradations`` is not of its type,
        ``shape`` is not two positive integers or holds more than
        :data:`phasepose.io.MAX_PIXELS` pixels (checked before any
        allocation), or ``seed`` is not a non-negative integer, a
        SeedSequence or None.

    Notes
    -----
    With degradations, the grey level of a pixel before noise is

        g = L * (PSF ** ((black + (white - black) c) (1 - dust)))   (0 if occluded)

    (``**`` the convolution): the radiance of the target, of coverage ``c``
    and dust fraction ``dust`` (opaque dark specks), is blurred by the PSF and
    multiplied by the illumination field ``L``; occluded pixels are 0 (opaque
    unlit discs in front of the target, so sharp and unblurred).  Then
    come shot noise (``Poisson(g / gain) gain``, gain as in
    :class:`Degradations`), read noise (Gaussian, grey levels), rounding and
    clipping.  With a blur, the coverage is rendered with a margin around the
    image, so that the blur near the image edges sees the target beyond them.

    References
    ----------
    A. N. André et al., IEEE Trans. Instrum. Meas. 70 (2021), Section IV,
    doi:10.1109/TIM.2020.3009353.

    Examples
    --------
    Render a known pose and measure it back:

    >>> from phasepose import Detector, Pose, Target
    >>> target = Target(bits=6, period=9.0)
    >>> truth = Pose(x=300.0, y=200.0, theta=0.3, pixel_size=1.5)
    >>> camera = Degradations(blur_sigma=1.0, black=200, white=3500, bit_depth=12,
    ...                       shot_noise=True, read_noise=2.0)
    >>> image = render(target, truth, (128, 128), camera, seed=1)
    >>> image.dtype, int(image.max()) <= 4095
    (dtype('uint16'), True)
    >>> m = Detector(target).measure(image)
    >>> m.valid, abs(m.x - truth.x) < 0.05, abs(m.y - truth.y) < 0.05
    (True, True, True)

    The same seed gives the same image:

    >>> bool((render(target, truth, (128, 128), camera, seed=1) == image).all())
    True
    """
    _check_render_size(shape)
    # Without a camera, the in-plane model's own call (tests stand in for it).
    exact = coverage if camera is None else (lambda t, p, sh: coverage(t, p, sh, camera))
    if degradations is None:
        image = exact(target, pose, shape)
        if return_masks:
            h, w = image.shape
            return image, RenderMasks(np.zeros((h, w), bool), np.zeros((h, w)), np.ones((h, w)))
        return image
    if not isinstance(degradations, Degradations):
        raise ValueError("degradations must be a phasepose.simulator.Degradations or None, "
                         f"got {type(degradations).__name__}")
    check_target_pose(target, pose, camera)
    h, w = check_shape(shape)
    d = degradations
    streams = [np.random.default_rng(s) for s in _seed_sequence(seed).spawn(5)]
    dust_rng, light_rng, occlusion_rng, shot_rng, read_rng = streams

    m = _blur_margin(d)
    canvas = (h + 2 * m, w + 2 * m)   # same pose: the canvas centre is the image centre
    grey = coverage(target, pose, canvas) if camera is None \
        else coverage(target, pose, canvas, camera.shifted(m))
    black, white = d.black, d.white_level
    grey *= white - black
    grey += black
    dust = _dust_cover(canvas, m, d.dust, d.dust_radius, dust_rng)
    if d.dust:
        grey *= 1.0 - dust
    grey = _blur(grey, d.blur_sigma, d.blur_radius)[m : m + h, m : m + w]
    dust = dust[m : m + h, m : m + w]
    light = _illumination_field((h, w), d.illumination, light_rng)
    if d.illumination:
        grey *= light
    full = 2**d.bit_depth - 1
    if d.full_well is not None:
        # Drawn before the occlusion zeroes its pixels (whose shot noise is then 0):
        # the same distribution, and the noise elsewhere does not depend on the occlusion.
        gain = full / d.full_well
        np.maximum(grey, 0.0, out=grey)
        grey = shot_rng.poisson(grey / gain).astype(float)
        grey *= gain
    occluded = occlusion_mask((h, w), d.occlusion, radius=d.occlusion_radius, seed=occlusion_rng)
    grey[occluded] = 0.0
    if d.read_noise:
        grey += read_rng.normal(0.0, d.read_noise, grey.shape)
    np.rint(grey, out=grey)
    np.clip(grey, 0, full, out=grey)
    image = grey.astype(np.uint8 if d.bit_depth == 8 else np.uint16)
    if return_masks:
        return image, RenderMasks(occluded, dust, light)
    return image
