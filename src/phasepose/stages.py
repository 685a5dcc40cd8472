"""The stages of a measurement, each a function with its own frozen result.

:meth:`phasepose.Detector.measure` composes them in this order:

1. :func:`find_lattice`: the image's spectrum and its two lattice peaks;
2. :func:`fit_phase`: the band-passed lobes and the phase model fitted to
   them (paper Section III-A), then :func:`lattice_check`;
3. :func:`synchronise`: site samples, thumbnails and the 3 x 3 global cell
   (Section III-B, eqs. 4-15), then :func:`cell_check`;
4. :func:`read_codes`: the coding lines of both axes and the place of each
   axis's run in the code (eqs. 16-17 and the maximum-likelihood placement);
5. :func:`estimate_pose`: the pose of SPEC section 2 and its uncertainty;
6. refinements, after a valid decoding: :func:`profile_planes` (the dot
   profile fit, optional) and :func:`bias_correction` (the estimator's own
   bias, measured on the exact model image).

:meth:`~phasepose.Detector.track`, :func:`phasepose.explain.explain` and the
stage benchmark reuse them.  Every function is pure: nothing of one image is
kept for the next.

References
----------
A. N. André, P. Sandoz, B. Mauzé, M. Jacquot, G. J. Laurent, "Robust
phase-based decoding for absolute (X, Y, Θ) positioning by vision", IEEE Trans.
Instrum. Meas. 70 (2021), doi:10.1109/TIM.2020.3009353.

Examples
--------
The stages one by one, as :meth:`~phasepose.Detector.measure` composes them:

>>> import phasepose
>>> from phasepose import stages
>>> target = phasepose.Target(bits=12, period=9.0)
>>> pose = phasepose.Pose(x=20013.7, y=30007.2, theta=0.41, pixel_size=9.0 / 11.0)
>>> image = phasepose.render(target, pose, (512, 512))
>>> cfg = phasepose.DetectorConfig()
>>> lattice = stages.find_lattice(image, cfg.period_range)
>>> fit = stages.fit_phase(lattice, stages.LobeFilters(cfg.bandwidth, 0.5), cfg.phase_model)
>>> stages.lattice_check(fit, cfg.policy) is None, round(fit.period_px, 3)
(True, 11.0)
>>> sync = stages.synchronise(image, fit, cfg.polarity)
>>> codes = stages.read_codes(sync, fit, target, cfg.mirrored, cfg.policy)
>>> est = stages.estimate_pose(fit.planes, codes.frame, target.period, codes.offsets)
>>> codes.reasons, round(est.x, 2), round(est.y, 2)
((), 20013.7, 30007.2)
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, replace

import numpy as np
from scipy import ndimage

from . import decoding, dotprofile, phase, projective
from .config import DetectorConfig, IntegrityPolicy
from .measurement import AxisCode, Uncertainty
from .pose import Pose, wrap_angle
from .sequence import code_bits, window_distances
from .target import Target

__all__ = ["Lattice", "LobeFilters", "PhaseFit", "Synchronisation", "AxisFrame", "Codes",
           "PoseEstimate", "TrackState", "Stages", "find_lattice", "fit_phase", "lattice_check",
           "synchronise", "cell_check", "read_codes", "estimate_pose", "periodic_frame",
           "periodic_pose", "profile_planes",
           "bias_correction", "MAX_BIAS_CORRECTION", "ANALYTIC_MIN_PIXELS",
           "find_tilted_lattice", "fit_projective", "projective_check", "estimate_pose_3d",
           "periodic_pose_3d", "ProjectiveTrackState", "track_projective"]

#: Least number of pixels of an image whose bias refinement computes the
#: model's spectrum at the lobes' bins (:mod:`phasepose.bias`) rather than
#: rendering the model: that one costs about the same for every image (the
#: dots in view, and the fixed cost of its transforms), rendering grows
#: with the pixels.  Measured, CPU time per correction, rendered against
#: analytic: 8.6 against 10.3 ms at 256 x 256 pixels, 14.4 against 15.8 at
#: 384, 15.3 against 13.3 at 512, 66 against 32 at 1024.
ANALYTIC_MIN_PIXELS = 512 * 512

#: Largest bias correction, as a fraction of a pixel, that :func:`bias_correction`
#: applies.  The bias is a few thousandths of a pixel; a correction of more than
#: a twentieth means the model's measurement went wrong, and the unrefined pose
#: is kept rather than moved by that much.
MAX_BIAS_CORRECTION = 0.05

#: Largest weighted RMS (rad) of the projective phase model's residual
#: (:func:`projective_check`), below :attr:`IntegrityPolicy.max_fit_rms`: a
#: projective fit that went astray under a strong perspective left 0.5 to
#: 0.6 rad and still decoded, 0.03 rad off in rotation; the fits of the
#: tilt benchmark's views leave 0.01 to 0.05 (``docs/TILT.md``).
MAX_PROJECTIVE_RMS = 0.35

# Fraction of a dot's contrast under which the profile step counts a drawn dot
# as hidden (occlusion, dust), and how far (cells) around a hidden dot the
# dots are left out as likely cut by the same object's edge: with a margin of
# one cell instead of two, the profile step's median error under 20 to 60 %
# occlusion was 1.4 to 2.4 times larger; with three, larger too.
_HIDDEN_CONTRAST = 0.25
_HIDDEN_MARGIN_CELLS = 2


# -- 0. the image -------------------------------------------------------------
def as_image(image) -> np.ndarray:
    """Validate an image array: integer grey levels are returned as they are
    (every step reads them in float32 itself, without a converted copy),
    floating ones as float32."""
    if image is None:
        raise ValueError("image is None")
    arr = np.asarray(image)
    if arr.dtype == bool or not (np.issubdtype(arr.dtype, np.integer)
                                 or np.issubdtype(arr.dtype, np.floating)):
        raise ValueError(f"image must hold integer or float grey levels, not {arr.dtype}")
    if arr.ndim != 2:
        raise ValueError(f"image must be a 2-D array, got {arr.ndim} dimension(s) "
                         f"of shape {arr.shape}")
    if arr.size == 0:
        raise ValueError("image is empty")
    if arr.dtype.kind != "f":
        return arr  # integers are always finite
    img = arr.astype(np.float32, copy=False)
    # A float image is checked on its sum (one pass: NaN or inf anywhere
    # makes it non-finite, overflow cannot in float64).
    if not np.isfinite(img.sum(dtype=np.float64)):
        raise ValueError("image contains NaN or infinite values")
    return img


# -- 1. the lattice -----------------------------------------------------------
@dataclass(frozen=True)
class Lattice:
    """The spectrum of an image and its two lattice peaks (None: no lattice);
    ``coded`` False for a plain lattice (SPEC section 7)."""

    shape: tuple[int, int]
    spectrum: np.ndarray
    peaks: phase.LatticePeaks | None
    coded: bool = True


def find_lattice(image: np.ndarray, period_range: tuple[float, float], *,
                 workers: int | None = None, coded: bool = True,
                 spectrum: np.ndarray | None = None) -> Lattice:
    """Prepare the image, take its spectrum and find the two lattice peaks (paper eq. 2).

    Parameters
    ----------
    image : ndarray (H, W)
        Grey levels, integer or float32.
    period_range : (float, float)
        Lattice periods searched, pixels.
    workers : int, optional
        FFT threads.
    coded : bool
        The lattice of an encoded target (with the code's comb of
        sub-harmonics), or a plain one (:func:`phasepose.phase.find_lattice_peaks`).
    spectrum : ndarray, optional
        The spectrum of the prepared image, when already taken
        (:mod:`phasepose.stack` takes a batch of frames' at once).

    Returns
    -------
    Lattice
        Its ``peaks`` are None when no lattice was found.

    See the module's Examples.
    """
    if spectrum is None:
        prepared, _ = phase.prepare(image)
        spectrum = phase.spectrum(prepared, workers=workers)
    spec = spectrum
    lo, hi = period_range
    return Lattice(image.shape, spec,
                   phase.find_lattice_peaks(spec, image.shape, min_period=lo, max_period=hi,
                                            coded=coded), coded)


# -- 2. the phase model -------------------------------------------------------
@dataclass(frozen=True)
class LobeFilters:
    """The band-pass filters of a detector: width relative to ``f0 / 3``, dot size."""

    bandwidth: float
    dot_fraction: float

    def lobe(self, spec, shape, f, **options) -> phase.Lobe:
        """The band-pass lobe at ``f`` (cycles/pixel)."""
        options.setdefault("dot_fraction", self.dot_fraction)
        return phase.lobe(spec, shape, f, self.bandwidth * math.hypot(*f) / 3.0, **options)


@dataclass(frozen=True)
class PhaseFit:
    """The two lobes and the phase model fitted to them (planes None: the fit failed).

    ``centres``: the frequencies (cycles/pixel) the two lobes were filtered at;
    ``edges``: the samples near the lattice's ends were left out of the fit
    (:func:`fit_phase`).
    """

    lobes: tuple
    planes: tuple | None
    centres: tuple = ()
    edges: bool = False

    @property
    def period_px(self) -> float:
        """Mean lattice period (pixels) over the central half of the field, both axes."""
        return float(sum(np.pi / np.linalg.norm(pl.mean_gradient()) for pl in self.planes))

    @property
    def axis_skew(self) -> float:
        """Departure (rad) of the two lattice axes from a right angle."""
        g1, g2 = (pl.mean_gradient() for pl in self.planes)
        cosang = abs(float(g1 @ g2)) / (np.linalg.norm(g1) * np.linalg.norm(g2))
        return math.asin(min(1.0, cosang))

    @property
    def fit_rms(self) -> float:
        """The larger of the two lobes' weighted phase residuals (rad RMS)."""
        return max(pl.rms for pl in self.planes)


def fit_phase(lattice: Lattice, filters: LobeFilters, model: str) -> PhaseFit:
    """Filter both lobes and fit the phase model to them (paper eq. 3).

    Parameters
    ----------
    lattice : Lattice
        The spectrum and its peaks (not None).
    filters : LobeFilters
        The band-pass filters.
    model : {"radial", "plane", "cubic"}
        The phase model (:func:`phasepose.phase.fit_phase_planes`).

    Returns
    -------
    PhaseFit
        Its ``planes`` are None when the fit failed.

    Notes
    -----
    The filter must be centred on the lattice frequency itself.  Off centre
    by ``df``, each dot's band-passed response turns by ``2 pi df`` per pixel
    from the dot, and where the code has removed dots on one side that no
    longer averages out: a bias of about 1e-3 pixel with the peak
    interpolated from the spectrum (0.05 bin).  So a first lobe only
    measures the frequency (phase steps between its samples,
    :func:`phasepose.phase.start_gradient`), and the lobe that is fitted is
    filtered there.

    A plain lattice (``lattice.coded`` False) is fitted without the samples
    near its ends in the image (``edges`` of
    :func:`~phasepose.phase.fit_phase_planes`): a grid whose edge crossed the
    field was measured 0.04 pixel off, 100 times its stated uncertainty
    (``docs/DECODER.md``, "Edges and occluders").  An encoded target is not:
    under occlusion its fit without them erred by up to 0.04 pixel instead of
    0.005.
    """
    lobes, centres = [], []
    for f in (lattice.peaks.f1, lattice.peaks.f2):
        first = filters.lobe(lattice.spectrum, lattice.shape, f, dot_fraction=None, cut=2.0)
        f = np.array(phase.start_gradient(first)) / (2 * np.pi)
        lobes.append(filters.lobe(lattice.spectrum, lattice.shape, f))
        centres.append(f)
    planes = phase.fit_phase_planes(lobes, model=model, edges=not lattice.coded)
    return PhaseFit(tuple(lobes), planes, tuple(centres), not lattice.coded)


def lattice_check(fit: PhaseFit, policy: IntegrityPolicy) -> str | None:
    """Why the fitted phases are not one square lattice, or None.

    Parameters
    ----------
    fit : PhaseFit
    policy : IntegrityPolicy
        ``max_axis_skew``, ``max_period_ratio`` and ``max_fit_rms`` are read.

    Returns
    -------
    str or None

    Notes
    -----
    A plain lattice fitted without its ends (``fit.edges``) is refused
    where more than half of a lobe's weight lies near them: the fit would
    take biased samples (a grid seen in one corner of the field was
    measured 0.4 period off, 127 times its stated uncertainty).
    """
    if fit.planes is None:
        return "no lattice found in the image"
    p1, p2 = fit.planes
    skew = fit.axis_skew
    if skew > policy.max_axis_skew or abs(p1.period / p2.period - 1) > policy.max_period_ratio:
        return ("the two spectral peaks do not form a square lattice (axes "
                f"{math.degrees(math.pi / 2 - skew):.1f} deg apart)")
    if not fit.fit_rms <= policy.max_fit_rms:
        return (f"the phase planes do not fit the lobes (residual {fit.fit_rms:.2f} rad RMS, "
                f"at most {policy.max_fit_rms:g})")
    near = max(pl.boundary for pl in fit.planes)
    if fit.edges and near > 1.0 - phase.EDGE_KEEP:
        return (f"too little of the lattice lies away from its edges in the image: "
                f"{100 * near:.0f} % of its weight is within {phase.EDGE_REACH:g} filter "
                "widths of them")
    return None


# -- 3. synchronisation -------------------------------------------------------
@dataclass(frozen=True)
class Synchronisation:
    """Site samples, thumbnails and the global cell of the polarity kept.

    ``cell`` is None when the global cell could not be formed.
    """

    samples: decoding.SiteSamples
    polarity: int
    thumbnails: decoding.Thumbnails
    cell: decoding.GlobalCell | None
    #: The image the sites were sampled from: :func:`read_codes` reads the
    #: references' rims in it (:func:`phasepose.decoding.sample_rims`).
    image: np.ndarray | None = field(default=None, repr=False, compare=False)


_POLARITIES = {"bright": (1,), "dark": (-1,), "auto": (1, -1)}


def synchronise(image: np.ndarray, fit: PhaseFit, polarity: str) -> Synchronisation:
    """Sample the sites, form the thumbnails and synchronise them (eqs. 4-15).

    Parameters
    ----------
    image : ndarray (H, W)
    fit : PhaseFit
        A fit that passed :func:`lattice_check`.
    polarity : {"bright", "dark", "auto"}
        With ``"auto"`` both polarities are tried and the one whose global
        cell correlates better with its pattern is kept.

    Returns
    -------
    Synchronisation
    """
    p1, p2 = fit.planes
    samples = decoding.sample_sites(image, p1, p2, fit.period_px)
    best = None
    for pol in _POLARITIES[polarity]:
        th = decoding.thumbnails(samples, pol)
        sync = decoding.global_cell(th)
        if best is None or (sync is not None and (best.cell is None
                                                  or sync.score > best.cell.score)):
            best = Synchronisation(samples, pol, th, sync, image)
    return best


def cell_check(sync: Synchronisation, policy: IntegrityPolicy) -> str | None:
    """Why the synchronisation cannot be trusted, or None.

    The global cell must match its pattern clearly, and the always-missing
    corners must not read brighter than their background
    (:func:`phasepose.decoding.reversed_contrast`: a reversed contrast, as
    beyond the disc blur's first transfer zero, is read consistently wrong).
    A cell whose corner is clear but one axis's direction is not (its coding
    lines in view mostly 1s, :meth:`~phasepose.decoding.GlobalCell.open_directions`)
    passes: :func:`read_codes` decides that direction by the code.

    Parameters
    ----------
    sync : Synchronisation
    policy : IntegrityPolicy
        ``min_cell_score`` and ``min_cell_margin`` are read.

    Returns
    -------
    str or None
    """
    cell = sync.cell
    if cell is None:
        return "the global cell could not be formed"
    if cell.score < policy.min_cell_score or not _directions_only(cell, policy):
        return f"the global cell is ambiguous (score {cell.score:.2f}, margin {cell.margin:.2f})"
    return decoding.reversed_contrast(sync.thumbnails, cell)


def _directions_only(cell: decoding.GlobalCell, policy: IntegrityPolicy) -> bool:
    """Whether the cell's margin is enough, or only its directions are in doubt."""
    return cell.open_directions(policy.min_cell_margin) is not None


# -- 4. the codes -------------------------------------------------------------
@dataclass(frozen=True)
class AxisFrame:
    """How the two phase planes map to the target axes, from the global cell.

    ``x_axis`` and ``y_axis`` are the indices of the planes of the target's
    x (columns) and y (rows); along axis ``i`` the target line index is
    ``sign[i] (Phi_i / 2 pi - shift - corner[i]) + 3 offset`` where
    ``offset`` is the code index of group 0, known once the code is placed.
    """

    x_axis: int
    y_axis: int
    sign: tuple[int, int]
    corner: tuple[int, int]
    polarity: int
    mirrored: bool

    @classmethod
    def from_sync(cls, planes, cell: decoding.GlobalCell, polarity: int,
                  mirrored: bool) -> "AxisFrame":
        d = [cell.sign[i] * planes[i].mean_gradient() for i in (0, 1)]
        cross = d[0][0] * d[1][1] - d[0][1] * d[1][0]
        # Not mirrored, the target's y axis is its x axis turned by +90
        # degrees in the image (v points down); mirrored, by -90 degrees.
        x_axis = 0 if (cross > 0) != mirrored else 1
        return cls(x_axis, 1 - x_axis, cell.sign, cell.corner, polarity, mirrored)

    @property
    def shift(self) -> float:
        """Phase constant (turns) of a dot centre: 0 for bright dots, 1/2 for dark ones."""
        return 0.0 if self.polarity > 0 else 0.5

    def axes(self):
        """``("x", plane index), ("y", plane index)``."""
        return (("x", self.x_axis), ("y", self.y_axis))


@dataclass(frozen=True)
class Codes:
    """The coding lines of both planes and the place of each axis's run in the code.

    ``offsets[name]`` is the code index of group 0 of axis ``name``, None
    where the placement was not conclusive; ``reasons`` say why.  ``cell``
    is the synchronisation the lines were read with: the global cell's
    best, or the directions the code decided (:func:`read_codes`);
    ``direction_odds[i]`` the log-odds (nats) of plane ``i``'s direction in
    ``cell`` over the other one, where the cell left it to the code (None
    where it left none).
    """

    frame: AxisFrame
    lines: tuple
    references: dict
    x: AxisCode
    y: AxisCode
    offsets: dict
    reasons: tuple[str, ...]
    cell: decoding.GlobalCell | None = None
    direction_odds: dict | None = None


def read_codes(sync: Synchronisation, fit: PhaseFit, target: Target, mirrored: bool,
               policy: IntegrityPolicy) -> Codes:
    """Read every coding line and place each axis's run in the code (eqs. 16-17).

    Parameters
    ----------
    sync : Synchronisation
        A synchronisation that passed :func:`cell_check`.
    fit : PhaseFit
    target : Target
        Its code depth is read.
    mirrored : bool
        The handedness the axes are assigned with.
    policy : IntegrityPolicy
        ``min_extra_bits`` and ``min_margin`` are read.

    Returns
    -------
    Codes
        Its ``reasons`` are empty when both axes were placed conclusively.

    Notes
    -----
    Where the global cell leaves an axis's direction open (its corner is
    clear; :meth:`~phasepose.decoding.GlobalCell.open_directions`), the lines
    are read in both directions and placed, and the direction is the one
    whose reading the code explains better by at least ``min_margin`` nats
    (:func:`~phasepose.decoding.direction_log_odds`); else the axis is not
    placed.
    """
    cell = sync.cell
    rims = None if sync.image is None else decoding.RimSource(
        sync.image, *fit.planes, fit.period_px, sync.polarity)
    lines1, lines2, refs = decoding.coding_lines(sync.thumbnails, cell, rims)
    lines = (lines1, lines2)
    ev = refs["evidence"]
    open_axes = () if ev.noisy else cell.open_directions(policy.min_cell_margin) or ()
    odds, undecided = {}, []
    if open_axes:
        # The readings by the cell's signs, so that a direction flipped alone
        # is not read a second time.
        readings = {cell.sign: (lines1, lines2, refs)}
        sign = list(cell.sign)
        for ax in open_axes:
            other = list(cell.sign)
            other[ax] = -other[ax]
            other = tuple(other)
            readings[other] = decoding.coding_lines(sync.thumbnails, cell.with_sign(other), rims)
            odds[ax] = decoding.direction_log_odds(lines[ax], readings[other][ax], target.bits)
            if odds[ax] <= -policy.min_margin:
                sign[ax] = -sign[ax]
            elif odds[ax] < policy.min_margin:
                undecided.append(ax)
        if tuple(sign) != cell.sign:
            cell = cell.with_sign(tuple(sign))
            if cell.sign not in readings:
                readings[cell.sign] = decoding.coding_lines(sync.thumbnails, cell, rims)
            lines1, lines2, refs = readings[cell.sign]
            lines = (lines1, lines2)
            ev = refs["evidence"]
    frame = AxisFrame.from_sync(fit.planes, cell, sync.polarity, mirrored)
    axes, offsets, reasons = {}, {}, []
    if ev.noisy:
        # The dots hardly stand out of the noise (or of a pattern taken for
        # it): the lines' LLRs are no log-odds, no run is placed.
        why = (f"the dots' contrast is hardly above the noise (noise "
               f"{ev.sigma / ev.lit_image if ev.lit_image > 0 else math.inf:.2f} of the lit "
               f"level, at most {decoding.MAX_NOISE_TO_LIT:g})")
        for name, ax in frame.axes():
            code = _locate(name, lines[ax], target.bits, policy)[0]
            axes[name], offsets[name] = AxisCode(name, code.bits, code.coding_ratios,
                                                 code.llr), None
        return Codes(frame, lines, refs, axes["x"], axes["y"], offsets, (why,), cell)
    for name, ax in frame.axes():
        axes[name], why, offsets[name] = _locate(name, lines[ax], target.bits, policy)
        if ax in undecided:
            offsets[name] = None
            why = (f"{name}: direction of the coding lines not conclusive (log-odds "
                   f"{abs(odds[ax]):.1f} < {policy.min_margin:g})") + (f"; {why}" if why else "")
        if why:
            reasons.append(why)
    # The log-odds of the direction kept over the other one (negative only
    # where neither won by min_margin and the other read better).
    kept = {ax: v if cell.sign[ax] == sync.cell.sign[ax] else -v for ax, v in odds.items()}
    return Codes(frame, lines, refs, axes["x"], axes["y"], offsets, tuple(reasons), cell,
                 kept or None)


def _locate(name: str, ln: decoding.CodingLines, depth: int, policy: IntegrityPolicy):
    """Place one axis's run in the code; return its AxisCode, a reason if
    it is not conclusive, and the code index of the run's first group."""
    span = int(ln.groups[-1] - ln.groups[0]) + 1 if ln.groups.size else 0
    bits = np.full(span, -1, dtype=int)
    ratios = np.full(span, np.nan)
    llr = np.zeros(span)
    if span:
        idx = ln.groups - ln.groups[0]
        decided = ln.decided
        bits[idx[decided]] = ln.bits[decided]
        ratios[idx] = ln.ratio
        llr[idx] = ln.llr
    n_decided = int(np.count_nonzero(bits >= 0))
    need = depth + policy.min_extra_bits
    empty = AxisCode(name, tuple(bits.tolist()), tuple(ratios.tolist()), tuple(llr.tolist()))
    if n_decided < need:
        return empty, (f"{name}: {n_decided} code bits read, {need} needed "
                       f"(image too small or too degraded)"), None
    if span > code_bits(depth).size:
        return empty, f"{name}: more code lines than the {depth}-bit code has", None
    match = ln.locate(depth)
    margin = 0.5 * match.margin
    code = AxisCode(name, empty.bits, empty.coding_ratios, empty.llr, match.start,
                    match.disagreements, margin)
    if margin < policy.min_margin:
        return code, (f"{name}: code position not conclusive (log-odds {margin:.1f} "
                      f"< {policy.min_margin:g})"), None
    radius = _correction_radius(depth, match.start, bits)
    if match.disagreements > radius:
        return code, (f"{name}: {match.disagreements} decoded bits disagree with the "
                      f"code, more than the {radius} it can correct"), None
    return code, None, match.start - int(ln.groups[0])


def _correction_radius(depth: int, start: int, bits: np.ndarray) -> int:
    """Errors the code corrects for sure at ``start``, on the decided positions.

    ``(D - 1) // 2`` with ``D`` the least Hamming distance, on the decided
    positions of the run, between the code at ``start`` and at any other place.
    """
    dist = window_distances(depth, start, bits >= 0).astype(float)
    dist[start] = np.inf
    return int((dist.min() - 1) // 2)


# -- 5. the pose --------------------------------------------------------------
@dataclass(frozen=True)
class PoseEstimate:
    """The pose of SPEC section 2 from the planes, in the target's unit.

    ``x`` and ``y`` are NaN where the axis's code was not placed; ``fine``
    is the position modulo one code cell (three periods), known whenever the
    planes and their synchronisation are; ``u_x`` and ``u_y`` are the
    standard uncertainties of x and y, ``uncertainty`` all of them.
    """

    x: float
    y: float
    theta: float
    pixel_size: float
    fine: tuple[float, float]
    uncertainty: Uncertainty

    def corrected(self, corr: "dict", period: float) -> "PoseEstimate":
        """This pose less a bias correction (x, y, pixel size, theta)."""
        x, y = self.x - corr["x"], self.y - corr["y"]
        return replace(self, x=x, y=y, pixel_size=self.pixel_size - corr["pixel_size"],
                       theta=wrap_angle(self.theta - corr["theta"]),
                       fine=tuple(v % (3 * period) for v in (x, y)))


def estimate_pose(planes, frame: AxisFrame, period: float, offsets: dict, *,
                  pixel_size_uncertainty: float | None = None) -> PoseEstimate:
    """Angle, pixel size, fine and absolute position, with their uncertainties.

    Parameters
    ----------
    planes : tuple of 2 PhasePlane
    frame : AxisFrame
    period : float
        The target's period (its unit).
    offsets : dict
        ``{"x": k, "y": k}``: code index of each axis's group 0, None where unknown.
    pixel_size_uncertainty : float, optional
        Overrides the one computed from the planes' gradients (tracking keeps
        the cold measurement's).

    Returns
    -------
    PoseEstimate

    Notes
    -----
    The angle and pixel size are the mean over the central half of the
    field (for planes, the same everywhere), both axes averaged.
    """
    d = {name: frame.sign[ax] * planes[ax].mean_gradient() for name, ax in frame.axes()}
    theta_x = math.atan2(d["x"][1], d["x"][0])
    turn = math.pi / 2 if frame.mirrored else -math.pi / 2
    theta_y = math.atan2(d["y"][1], d["y"][0]) + turn
    theta = wrap_angle(theta_x + 0.5 * wrap_angle(theta_y - theta_x))
    period_px = np.pi / np.linalg.norm(d["x"]) + np.pi / np.linalg.norm(d["y"])
    pixel_size = period / period_px
    fine, pos, unc = [], {}, {}
    for name, ax in frame.axes():
        pl = planes[ax]
        t_centre = frame.sign[ax] * (pl.c / (2 * np.pi) - frame.shift - frame.corner[ax])
        fine.append(period * (t_centre % 3.0))
        off = offsets.get(name)
        pos[name] = math.nan if off is None else period * (t_centre + 3 * off)
        unc[name] = period / (2 * np.pi) * math.sqrt(max(pl.cov[2, 2], 0.0))
    if pixel_size_uncertainty is None:
        pixel_size_uncertainty = pixel_size * 0.5 * math.hypot(
            *(math.sqrt(max(pl.cov[0, 0] + pl.cov[1, 1], 0.0)) / math.hypot(pl.a, pl.b)
              for pl in planes))
    return PoseEstimate(pos["x"], pos["y"], theta, pixel_size, tuple(fine),
                        Uncertainty(x=unc["x"], y=unc["y"], theta=_theta_uncertainty(planes),
                                    pixel_size=pixel_size_uncertainty))


def periodic_frame(planes, polarity: int, mirrored: bool, period: float, *,
                   at: tuple[float, float] | None = None) -> AxisFrame:
    """The axes of a plain lattice (SPEC section 7), which no code synchronises.

    The target's x axis is taken as the lattice axis (a plane and its sign)
    whose direction in the image makes θ fall in ``(-π/4, π/4]``, and its y
    axis as the one a quarter turn from it (clockwise in the image when
    mirrored).

    With ``at``, the offsets ``(du, dv)`` of the principal point from the
    image centre (a camera, SPEC section 6), θ is the angle in the image of
    the target's x axis at that point, the one a measurement reports.  A
    tilt makes the two axes other than a quarter turn apart in the image,
    so that zero or two of the four candidates may fall in the range: the
    one nearest 0 is taken (θ then exceeds π/4 by at most half the axes'
    departure from a right angle).
    """
    turn = math.pi / 2 if mirrored else -math.pi / 2
    if at is None:
        grads = [np.array([pl.a, pl.b]) for pl in planes]
    else:
        grads = [_phase_gradient(pl, *at) for pl in planes]
        to_image = np.linalg.inv(np.array(grads))  # columns: d(u, v) / d(Phi_i)
    angles = [math.atan2(g[1], g[0]) for g in grads]
    best = None
    for x_axis in (0, 1):
        for sx in (1, -1):
            y_axis = 1 - x_axis
            tx = angles[x_axis] + (0.0 if sx > 0 else math.pi)
            # The y plane's sign: its direction a quarter turn from x's.
            sy = 1 if abs(math.remainder(angles[y_axis] + turn - tx, 2 * math.pi)) \
                < math.pi / 2 else -1
            sign = (sx, sy) if x_axis == 0 else (sy, sx)
            frame = AxisFrame(x_axis, y_axis, sign, (0, 0), polarity, mirrored)
            if at is None:
                theta = estimate_pose(planes, frame, period, _LATTICE_MIDDLE).theta
            else:
                d = sx * to_image[:, x_axis]
                theta = math.atan2(d[1], d[0])
            # Exactly one candidate falls in the range, but for round-off at
            # its ends (or a tilt, above): then the one nearest its middle.
            key = (-math.pi / 4 < theta <= math.pi / 4, -abs(theta))
            if best is None or key > best[0]:
                best = (key, frame)
    return best[1]


def _phase_gradient(plane, du: float, dv: float, step: float = 0.5) -> np.ndarray:
    """The gradient (rad / pixel) of a phase model at offsets ``(du, dv)`` (central
    differences: the models are smooth on the scale of a pixel)."""
    return np.array([plane(du + step, dv) - plane(du - step, dv),
                     plane(du, dv + step) - plane(du, dv - step)], dtype=float) / (2 * step)


#: Lines of the unbounded lattice that stands for a periodic target in its model
#: image: the measured pose is put this many code cells (three periods) from its
#: first line, so that the image falls well inside it.
_MIDDLE_CELLS = 100_000
_LATTICE_MIDDLE = {"x": _MIDDLE_CELLS, "y": _MIDDLE_CELLS}


def periodic_pose(fit: PhaseFit, lattice: Lattice, target, config: DetectorConfig,
                  filters: LobeFilters, *, workers: int | None = None):
    """The pose of a plain lattice: x, y modulo one period, θ modulo π/2, and its bias
    correction (None unless ``config.refine``).

    The bias is measured as for an encoded target (:func:`bias_correction`),
    on the model image of a lattice that extends far beyond the field.
    """
    polarity = 1 if config.polarity == "bright" else -1
    frame = periodic_frame(fit.planes, polarity, config.mirrored, target.period)
    pose = estimate_pose(fit.planes, frame, target.period, _LATTICE_MIDDLE)
    corr = None
    if config.refine:
        model = replace(target, n_rows=6 * _MIDDLE_CELLS, n_cols=6 * _MIDDLE_CELLS)
        corr = bias_correction(model, config, filters, pose, fit.planes, lattice, frame,
                               _LATTICE_MIDDLE, workers=workers, centres=fit.centres)
        if corr is not None:
            pose = pose.corrected(corr, target.period)
    x, y = pose.x % target.period, pose.y % target.period
    return replace(pose, x=x, y=y, fine=(x, y)), corr


def periodic_pose_3d(image: np.ndarray, fit: PhaseFit, target, config: DetectorConfig):
    """The 6-DoF pose of a plain lattice seen through ``config.camera``, relative
    (SPEC sections 6 and 7): ``(PoseEstimate, Pose3D)``.

    As for an encoded target (:func:`estimate_pose_3d`), but the target's
    origin is the lattice node nearest below the target point at the
    principal point, so that ``x, y`` fall in ``[0, period)``, and the axes
    are those of :func:`periodic_frame` (θ modulo a quarter turn): ``tvec``
    is the position of that node in the camera frame, ``rvec`` the rotation
    of the lattice's axes so chosen.  Both are known modulo the lattice's
    symmetries: a translation by a period along either axis, a quarter turn
    about its normal.
    """
    from .camera import rotation_from_rvec

    cam = config.camera
    h, w = image.shape
    cu, cv = cam.principal_point(image.shape)
    polarity = 1 if config.polarity == "bright" else -1
    frame = periodic_frame(fit.planes, polarity, config.mirrored, target.period,
                           at=(cu - (w - 1) / 2.0, cv - (h - 1) / 2.0))
    zero = {"x": 0, "y": 0}
    x, y = projective.target_point(fit.planes, frame, zero, target.period, cam, image.shape)
    # A node k periods along an axis is the origin when that axis's corner is
    # sign * k (AxisFrame: the line index is sign (Phi / 2 pi - shift - corner)).
    node = {"x": math.floor(x / target.period), "y": math.floor(y / target.period)}
    corner = [0, 0]
    for name, ax in frame.axes():
        corner[ax] = frame.sign[ax] * node[name]
    frame = replace(frame, corner=tuple(corner))
    # The model image: an unbounded lattice stands in for the target, the
    # node far inside it.
    model = replace(target, n_rows=6 * _MIDDLE_CELLS, n_cols=6 * _MIDDLE_CELLS)
    pose, p3 = estimate_pose_3d(image, fit, frame, model, zero, cam,
                                model_shift=3 * _MIDDLE_CELLS * target.period)
    # The fitted pose's point may fall just outside the period (round-off, or
    # the fit moving it): then the neighbouring node is the origin.
    period = target.period
    step = np.array([math.floor(pose.x / period), math.floor(pose.y / period)]) * period
    if step.any():
        alt = rotation_from_rvec(p3.rvec_alt)
        p3 = replace(p3, x=p3.x - step[0], y=p3.y - step[1],
                     tvec=p3.tvec + p3.rotation[:, :2] @ step,
                     tvec_alt=p3.tvec_alt + alt[:, :2] @ step)
        pose = replace(pose, x=pose.x - step[0], y=pose.y - step[1])
    px, py = min(max(pose.x, 0.0), math.nextafter(period, 0.0)), \
        min(max(pose.y, 0.0), math.nextafter(period, 0.0))
    return replace(pose, x=px, y=py, fine=(px, py)), p3


def _theta_uncertainty(planes) -> float:
    """Standard uncertainty of theta from both planes' gradient covariances."""
    variances = []
    for pl in planes:
        g2 = pl.a**2 + pl.b**2
        jac = np.array([-pl.b, pl.a]) / g2
        variances.append(float(jac @ pl.cov[:2, :2] @ jac))
    return 0.5 * math.sqrt(sum(variances))


# -- 6. refinements -----------------------------------------------------------
def profile_planes(image: np.ndarray, planes, frame: AxisFrame, offsets: dict, target: Target,
                   *, radial: bool, samples: decoding.SiteSamples | None = None, **options):
    """The planes refined by the dot profile fit, and the fit (None: kept as they were).

    ``samples``: the image's site samples at these planes, when the
    decoding step already read them.  ``options`` go to
    :func:`phasepose.dotprofile.fit_profile`.
    """
    def drawn(n1, n2):
        n = (n1, n2)
        cols = frame.sign[frame.x_axis] * (n[frame.x_axis] - frame.corner[frame.x_axis]) \
            + 3 * offsets["x"]
        rows = frame.sign[frame.y_axis] * (n[frame.y_axis] - frame.corner[frame.y_axis]) \
            + 3 * offsets["y"]
        return target.dot_present(rows, cols)

    if samples is None:
        samples = decoding.sample_sites(image, planes[0], planes[1],
                                        PhaseFit((), planes).period_px)
    present = _usable_dots(samples, frame.polarity, frame.shift, drawn)
    fit = dotprofile.fit_profile(image, planes, present, shift=frame.shift, radial=radial,
                                 **options)
    return (planes, None) if fit is None else (fit.planes, fit)


def _usable_dots(samples: decoding.SiteSamples, polarity: int, shift: float, drawn):
    """``usable(n1, n2)``: the drawn dots at lattice indices ``(n1, n2)`` fit to use.

    ``drawn(n1, n2)`` says which dots the code puts there.  A dot hidden by an
    occluding object or dust reads, at its centre, no brighter than the four
    cell corners around it (:func:`decoding.sample_sites`); a dot within
    :data:`_HIDDEN_MARGIN_CELLS` cells of a hidden one is likely cut by the
    same object's edge.  Their pixels would only bias the profile step, which
    takes the code's dots as they are drawn, so both are left out.  A dot
    counts as hidden when its contrast over its corners is under
    :data:`_HIDDEN_CONTRAST` of the typical dot's; dots too near the border to
    be sampled count as seen.
    """
    v = samples.values
    corners = 0.25 * (v[:-2, :-2] + v[2:, :-2] + v[:-2, 2:] + v[2:, 2:])
    contrast = np.full(v.shape, np.nan)
    contrast[1:-1, 1:-1] = polarity * (v[1:-1, 1:-1] - corners)
    # Dot centres sit at half-grid index 2 (n + shift - t_lo): one grid of dots.
    off1 = int(round(2 * (shift - samples.t1_lo)))
    off2 = int(round(2 * (shift - samples.t2_lo)))
    dots = contrast[off1 % 2::2, off2 % 2::2]
    n1_0, n2_0 = (off1 % 2 - off1) // 2, (off2 % 2 - off2) // 2
    there = np.asarray(drawn(n1_0 + np.arange(dots.shape[0])[:, None],
                             n2_0 + np.arange(dots.shape[1])[None, :]), dtype=bool)
    finite = np.isfinite(dots)
    typical = float(np.median(dots[finite & there])) if np.any(finite & there) else 0.0
    if typical > 0:
        hidden = there & finite & (dots < _HIDDEN_CONTRAST * typical)
        side = 2 * _HIDDEN_MARGIN_CELLS + 1
        near = ndimage.binary_dilation(hidden, structure=np.ones((side, side), bool))
        grid = there & ~near
    else:
        grid = there

    def usable(n1, n2):
        a = np.asarray(n1) - n1_0
        b = np.asarray(n2) - n2_0
        inside = (a >= 0) & (a < grid.shape[0]) & (b >= 0) & (b < grid.shape[1])
        held = grid[np.clip(a, 0, grid.shape[0] - 1), np.clip(b, 0, grid.shape[1] - 1)]
        return np.where(inside, held, drawn(n1, n2))

    return usable


def bias_correction(target: Target, config: DetectorConfig, filters: LobeFilters,
                    pose: PoseEstimate, planes, lattice: Lattice, frame: AxisFrame,
                    offsets: dict, profile_fit=None, *, workers: int | None = None,
                    centres: tuple = (), analytic: bool | None = None) -> dict | None:
    """The estimator's own bias at this pose: ``{"x", "y", "pixel_size", "theta"}`` or None.

    The phase step is biased by what the Fourier model leaves out: the
    code's missing dots seen through a finite image, and harmonics aliased
    into the band at small periods (up to about 2e-3 pixel at 40 periods in
    view).  The bias is a smooth function of the pose, so measuring an exact
    rendering of the target at the measured pose (:func:`phasepose.model.coverage`)
    and subtracting what that measurement gets wrong leaves a second-order
    error.  The model knows neither blur nor illumination, so on real images
    the correction is partial.  None when the model's measurement failed or
    its correction exceeds :data:`MAX_BIAS_CORRECTION` of a pixel.

    With ``centres``, the frequencies the image's lobes were filtered at
    (:attr:`PhaseFit.centres`), and no profile fit, the model's lobes are
    filtered there from its spectrum computed at the lobes' own bins only
    (:func:`phasepose.bias.model_lobes`), not from a rendered image: a
    fraction of the cost.  The profile step needs the model's pixels, and
    renders it, and so do images of fewer than :data:`ANALYTIC_MIN_PIXELS`
    pixels, where rendering costs less; ``analytic`` True or False forces
    one way or the other (``centres`` needed for the analytic one).

    On the analytic path, planes that carry their fit's weights
    (:attr:`phasepose.phase.PhasePlane.weights`) make the model's planes one
    weighted solve with those weights (:func:`phasepose.bias.refit_planes`),
    not the model's own reweighted fit: the image fit's error to first
    order in the bias, at a fraction of the cost.  The rendered model keeps
    its own fit: linearised about the image's planes, a forward model off
    by a scale of 1e-3 was no longer blind to itself in a round trip
    (``tests/test_oracle_accuracy.py``, 6.6e-6 against a bound of 5e-6).
    """
    model_pose = Pose(pose.x, pose.y, pose.theta, pose.pixel_size, config.mirrored)
    if analytic is None:
        analytic = (lattice.shape[0] * lattice.shape[1] >= ANALYTIC_MIN_PIXELS
                    and _nufft_available())
    if analytic and centres and profile_fit is None:
        from .bias import model_lobes, refit_planes

        sigmas = [filters.bandwidth * math.hypot(*f) / 3.0 for f in centres]
        corr = None
        for _ in range(2):
            lobes = model_lobes(target, model_pose, lattice.shape, centres, sigmas,
                                filters.dot_fraction, polarity=frame.polarity)
            m_planes = refit_planes(lobes, planes, config.phase_model)
            if m_planes is None:
                m_planes = phase.fit_phase_planes(lobes, model=config.phase_model)
            if m_planes is None:
                return None
            corr = _pose_bias(target, pose, model_pose, m_planes, planes, frame, offsets)
            if corr is None or _shift_px(corr, pose, lattice.shape) < _SECOND_PASS_PX:
                return corr
            # A large bias, measured at a pose off by that bias: measured again
            # at the pose less it, the error of second order is gone.
            model_pose = Pose(pose.x - corr["x"], pose.y - corr["y"],
                              pose.theta - corr["theta"], pose.pixel_size - corr["pixel_size"],
                              config.mirrored)
        return corr
    from .model import coverage

    model = coverage(target, model_pose, lattice.shape).astype(np.float32)
    if frame.polarity < 0:
        model = 1.0 - model
    spec = phase.spectrum(phase.prepare(model)[0], workers=workers)
    m_planes = fit_phase(replace(lattice, spectrum=spec), filters, config.phase_model).planes
    if m_planes is None:
        return None
    if profile_fit is not None:
        # The model at the image's grey levels, weighted as the image was,
        # so that the profile step errs on both alike.
        _, _, low, high = profile_fit.noise
        if high > low:
            model = low + (high - low) * model
        m_planes, m_fit = profile_planes(model, m_planes, frame, offsets, target,
                                         radial=config.phase_model == "radial",
                                         bins=profile_fit.bins, tiles=profile_fit.tiles,
                                         noise=profile_fit.noise)
        if m_fit is None:
            return None
    return _pose_bias(target, pose, model_pose, m_planes, planes, frame, offsets)


#: A bias correction that moves some pixel of the image by more than this
#: (pixels) is measured a second time, at the corrected pose.  Measured at a
#: pose off by the bias itself, the correction errs by about 1 % of that
#: move: 8e-5 pixel for a correction moving the corners of a 256-pixel image
#: by 1e-2 pixel (6 pixels per period), where the rule's 1e-4 was missed.
_SECOND_PASS_PX = 2e-3


def _shift_px(corr: dict, pose: PoseEstimate, shape) -> float:
    """Largest move (pixels) over the image of the translation and rotation of
    ``corr``.  Its change of scale, about 1e-6, is left out: measured at a
    scale off by 3e-6, the correction changed by less than 6e-7 pixel."""
    radius = 0.5 * math.hypot(*shape)
    return max(abs(corr["x"]), abs(corr["y"])) / pose.pixel_size + radius * abs(corr["theta"])


def _pose_bias(target, pose, model_pose, m_planes, planes, frame, offsets) -> dict | None:
    """The model's measured pose less the pose it was made at (None: too large)."""
    # The model's phases are only known modulo 2 pi: take each the turn
    # nearest the measured one, which the model was rendered from.
    m_planes = tuple(replace(m, c=pl.c + math.remainder(m.c - pl.c, 2 * math.pi))
                     for m, pl in zip(m_planes, planes, strict=True))
    m_pose = estimate_pose(m_planes, frame, target.period, offsets)
    corr = {"x": m_pose.x - model_pose.x, "y": m_pose.y - model_pose.y,
            "pixel_size": m_pose.pixel_size - model_pose.pixel_size,
            "theta": math.remainder(m_pose.theta - model_pose.theta, 2 * math.pi)}
    if max(abs(corr["x"]), abs(corr["y"])) > MAX_BIAS_CORRECTION * pose.pixel_size:
        return None
    return corr


# -- tilted views (SPEC section 6) ----------------------------------------------
def find_tilted_lattice(image: np.ndarray, period_range: tuple[float, float], *,
                        workers: int | None = None, coded: bool = True,
                        spectrum: np.ndarray | None = None) -> Lattice:
    """:func:`find_lattice` for a lattice that a tilt makes non-square in the image
    (:func:`phasepose.projective.find_tilted_peaks`; ``coded`` False: a plain one)."""
    if spectrum is None:
        spectrum = phase.spectrum(phase.prepare(image)[0], workers=workers)
    spec = spectrum
    lo, hi = period_range
    return Lattice(image.shape, spec,
                   projective.find_tilted_peaks(spec, image.shape, min_period=lo, max_period=hi,
                                                coded=coded))


def fit_projective(image: np.ndarray, lattice: Lattice, fit: PhaseFit, filters: LobeFilters,
                   camera) -> PhaseFit:
    """The projective phase model, fitted from the planes (:mod:`phasepose.projective`).

    A telecentric camera sees no perspective: the model is then the planes
    refitted with their joint covariance.  ``planes`` is None when the fit failed.

    Under a strong perspective the lattice frequency varies over the field
    by tens of percent, and the lobes that :func:`fit_phase` filtered at the
    field's mean frequency miss the centre's by up to a filter width, where
    the code's comb leaks into them (their central phase gradient was 4 %
    off on a 640 x 480 view at f = 1600 px, 33 degrees): so each lobe is
    filtered again, twice, at the frequency of its centre.
    """
    if fit.planes is None:
        return fit
    lobes = fit.lobes
    if not camera.telecentric:
        lobes = list(lobes)
        for i, lb in enumerate(lobes):
            for _ in range(2):
                f = np.array(projective.central_gradient(lb)) / (2 * np.pi)
                lb = filters.lobe(lattice.spectrum, lattice.shape, f)
            lobes[i] = lb
        lobes = tuple(lobes)
    pair = projective.fit_projective(lobes, fit.planes,
                                     perspective=not camera.telecentric,
                                     image=phase.prepare(image)[0])
    return PhaseFit(lobes, pair)


def projective_check(fit: PhaseFit, policy: IntegrityPolicy) -> str | None:
    """Why the projective phases do not describe one lattice, or None.

    A tilt makes the lattice non-square in the image, so the plane check's
    skew and period ratio do not apply; the residual check does.
    """
    if fit.planes is None:
        return "no lattice found in the image"
    limit = min(policy.max_fit_rms, MAX_PROJECTIVE_RMS)
    if not fit.fit_rms <= limit:
        return (f"the projective phase model does not fit the lobes (residual "
                f"{fit.fit_rms:.2f} rad RMS, at most {limit:g})")
    return None


def estimate_pose_3d(image: np.ndarray, fit: PhaseFit, frame: AxisFrame, target: Target,
                     offsets: dict, camera, *, model_shift: float = 0.0,
                     sigma_f=None) -> tuple[PoseEstimate, projective.Pose3D]:
    """The 6-DoF pose (SPEC section 6) and the pose of the measurement at the principal point.

    ``x, y`` are the target point at the principal point, ``theta`` the
    angle of the target's x axis there and ``pixel_size`` ``1 / sqrt(|det J|)``.

    The exact image of the target at the measured pose
    (:func:`phasepose.model.coverage`) serves twice.  The ambiguity is
    decided on the fit's residual less the residual that the same fit
    leaves on it, which repeats from frame to frame, keeping a tenth of the
    residual at least (:meth:`phasepose.projective.FitStatistics.covariance`):
    the model's own errors must not pass for a perspective.  The stated
    uncertainties are those of the pixel noise, measured as the spread of the
    image about the model image, blurred and scaled to fit it
    (:func:`phasepose.projective.pixel_noise`,
    :meth:`~phasepose.projective.FitStatistics.noise_covariance`).  From the
    residual alone they overstated the scatter of rvec and tvec 15 to 30
    times at 0.5 % noise, and 7 to 10 times with the model's residual taken
    out (``docs/TILT.md``).

    ``model_shift`` (target unit): the model image is rendered with the
    measured target coordinates moved by it along both axes (a periodic
    target's model lattice, :func:`periodic_pose_3d`).  ``sigma_f``: the
    lobes' band-pass widths, when ``fit`` has no lobes (a tracked frame).
    """
    from .camera import TiltedPose
    from .model import coverage

    period = target.period
    shape = image.shape
    p3 = projective.pose_from_phases(fit.planes, frame, offsets, period, camera, shape)
    try:
        tvec = p3.tvec - p3.rotation[:, :2] @ np.array([model_shift, model_shift])
        at = TiltedPose.from_rt(p3.rotation, tvec, camera, pixel_size=1.0 / p3.scale)
        model = coverage(target, at, shape, camera).astype(np.float32)
    except ValueError:  # a pose that cannot be rendered (horizon in view): keep the fit's
        model = None
    floor = noise_var = None
    if model is not None:
        if frame.polarity < 0:
            model = 1.0 - model
        if sigma_f is None:
            sigma_f = [lb.sigma_f for lb in fit.lobes]
        floor = projective.model_residual(phase.prepare(model)[0], fit.planes, sigma_f)
        noise = projective.pixel_noise(image, model)
        noise_var = None if noise is None else noise * noise
        p3 = _pose_3d(fit.planes, frame, offsets, period, camera, shape, floor, noise_var)
    return _pose_estimate(p3, period), replace(p3, floor=floor, noise_var=noise_var)


def _pose_3d(pair, frame, offsets, period, camera, shape, floor, noise_var):
    """The Pose3D of ``pair`` deciding its ambiguity with the model's residual ``floor``
    taken out of the covariance, and stating the uncertainties of pixel noise of
    variance ``noise_var`` (either None: the fit's own covariance)."""
    decide = pair if floor is None else projective.with_residual_floor(pair, floor)
    report = None
    if noise_var is not None and noise_var > 0:
        report = projective.with_noise(pair, noise_var)[0].params_cov
    return projective.pose_from_phases(decide, frame, offsets, period, camera, shape,
                                       report_cov=report)


def _pose_estimate(p3: projective.Pose3D, period: float) -> PoseEstimate:
    """The pose of SPEC section 6 at the principal point, with its uncertainties."""
    ux, uy, ut, us = (float(v) for v in p3.u_xy_theta_size)
    fine = (p3.x % (3 * period), p3.y % (3 * period))
    return PoseEstimate(p3.x, p3.y, wrap_angle(p3.theta), p3.pixel_size, fine,
                        Uncertainty(x=ux, y=uy, theta=ut, pixel_size=us))


@functools.lru_cache(maxsize=1)
def _nufft_available() -> bool:
    """finufft, the optional ``fast`` extra, is installed (else the rendered model)."""
    import importlib.util

    return importlib.util.find_spec("finufft") is not None


# -- what a measurement keeps -------------------------------------------------
@dataclass(frozen=True)
class TrackState:
    """What :meth:`phasepose.Detector.track` reuses from a valid measurement."""

    shape: tuple[int, int]
    freqs: tuple
    c: tuple
    frame: AxisFrame
    offsets: dict
    correction: dict | None
    amplitude: tuple

    @classmethod
    def of(cls, shape, planes, frame, offsets, correction, amplitude=None) -> "TrackState":
        """The state of planes ``planes``; ``amplitude`` defaults to theirs."""
        if amplitude is None:
            amplitude = tuple(pl.amplitude for pl in planes)
        return cls(shape, tuple(pl.frequency for pl in planes), tuple(pl.c for pl in planes),
                   frame, offsets, correction, tuple(amplitude))


@dataclass(frozen=True)
class ProjectiveTrackState(TrackState):
    """What :meth:`phasepose.Detector.track` reuses from a valid measurement with a
    camera: :class:`TrackState` (its planes' frequencies and phases at the
    image centre, for the stream's continuity rule), the projective pair
    itself with its lobes' band-pass widths ``sigma_f``, and what the last
    full measurement read off its model image (:func:`estimate_pose_3d`):
    the model's own residual ``floor`` and the pixel noise's variance."""

    pair: tuple = ()
    sigma_f: tuple = ()
    floor: tuple | None = None
    noise_var: float | None = None

    @classmethod
    def of_pair(cls, shape, pair, frame, offsets, sigma_f, p3) -> "ProjectiveTrackState":
        """The state of ``pair``, carrying the model residual and pixel noise of ``p3``."""
        return cls(shape, tuple(pl.frequency for pl in pair), tuple(pl.c for pl in pair),
                   frame, offsets, None, tuple(pl.amplitude for pl in pair), tuple(pair),
                   tuple(float(v) for v in sigma_f), p3.floor, p3.noise_var)


def track_projective(image: np.ndarray, state: ProjectiveTrackState, camera, target,
                     policy: IntegrityPolicy, max_step: float, max_drift: float,
                     min_amplitude: float, *, filters: LobeFilters,
                     spectrum: np.ndarray | None = None):
    """The next frame of a tilted view from the previous one's projective model.

    Returns ``(PhaseFit, PoseEstimate, Pose3D)``, or None when the frame must
    be measured cold: the refit failed or left more than
    :func:`projective_check` allows, or some axis's phase at the image centre
    stepped by more than ``max_step`` of a period, its frequency there
    changed by more than ``max_drift`` (relative), or its amplitude fell
    under ``min_amplitude`` of the previous one (the bounds of the planes'
    tracking).  The model is refitted along the previous one
    (:func:`phasepose.projective.refit_along`, four passes: within about
    1e-5 rad of phase of where the cold fit ends), so the phases keep their
    turns and the decoded frame and code offsets hold.  The pose is that of
    :func:`estimate_pose_3d` without its model image: the model's residual
    and the pixel noise are those of the last full measurement, which
    change slowly along a stream (rendering the model and reading the noise
    off it are most of the cost of a tilted view).  A telecentric view has
    no perspective to follow, and its cold fit is that of the lobes: so its
    lobes are filtered as :func:`fit_phase` does, from the previous frame's
    frequencies rather than the spectral peaks (in ``spectrum``, the
    prepared image's, when given), and fitted as the cold fit does, each
    phase taken on the turn nearest the previous one.
    """
    if camera.telecentric:
        if spectrum is None:
            spectrum = phase.spectrum(phase.prepare(image)[0])
        lobes = []
        for pl in state.pair:
            # As fit_phase filters them: a first lobe measures the frequency, the
            # second is filtered there (off centre, a lobe is biased).
            first = filters.lobe(spectrum, image.shape, pl.mean_gradient() / (2 * np.pi),
                                 dot_fraction=None, cut=2.0)
            f = np.array(phase.start_gradient(first)) / (2 * np.pi)
            lobes.append(filters.lobe(spectrum, image.shape, f))
        pair = projective.fit_projective(lobes, state.pair, perspective=False)
        if pair is not None:
            pair = projective.nearest_turns(pair, state.pair)
    else:
        pair = projective.refit_along(phase.prepare(image)[0], state.pair, state.sigma_f,
                                      passes=4)
    if pair is None:
        return None
    fit = PhaseFit((), pair)
    if projective_check(fit, policy) is not None:
        return None
    for pl, prev in zip(pair, state.pair, strict=True):
        g, g0 = pl.mean_gradient(), prev.mean_gradient()
        if (abs(pl.c - prev.c) > 2 * math.pi * max_step
                or np.linalg.norm(g - g0) > max_drift * np.linalg.norm(g0)
                or pl.amplitude < min_amplitude * prev.amplitude):
            return None
    p3 = _pose_3d(pair, state.frame, state.offsets, target.period, camera, image.shape,
                  state.floor, state.noise_var)
    p3 = replace(p3, floor=state.floor, noise_var=state.noise_var)
    return fit, _pose_estimate(p3, target.period), p3


@dataclass(frozen=True)
class Stages:
    """The result of every stage a measurement reached (None: not reached).

    Kept on a :class:`~phasepose.Measurement` by ``measure(image,
    keep_steps=True)``, for :func:`phasepose.explain.explain`.
    ``profile_fit`` is the dot profile fit, ``correction`` the bias
    correction subtracted.
    """

    lattice: Lattice | None = None
    phase: PhaseFit | None = None
    sync: Synchronisation | None = None
    codes: Codes | None = None
    pose: PoseEstimate | None = None
    profile_fit: object = None
    correction: dict | None = None
    pose_3d: projective.Pose3D | None = None
