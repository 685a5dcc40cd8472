"""The detector: one image in, one :class:`~phasepose.measurement.Measurement` out.

It chains the linear phase step (:mod:`phasepose.phase`) and the decoding
step (:mod:`phasepose.decoding`), then turns phase constants into the pose of
SPEC section 2 and checks that the absolute position deserves ``valid``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import decoding, phase
from .frames import wrap_angle
from .measurement import AxisCode, Measurement, Uncertainty
from .sequence import code_bits
from .target import Target

__all__ = ["Detector", "DecodingPolicy"]


@dataclass(frozen=True)
class DecodingPolicy:
    """When an absolute position is reported ``valid``.

    Attributes
    ----------
    min_margin : float
        Least log-odds (nats) of the best place of each axis's run in the
        code over the second best.  12 nats is odds of 160 000 to 1.
    min_extra_bits : int
        Decided bits needed beyond the code depth on each axis.  Each extra
        bit is one parity check of the code: with ``e`` of them, a run read
        from a foreign target (another depth) fits by chance with
        probability about ``2**-e`` per axis.
    min_cell_score : float
        Least correlation of the global cell with its expected pattern.
    min_cell_margin : float
        Least excess of that correlation over the second-best synchronisation.
    max_axis_skew : float
        Largest departure (rad) of the two lattice axes from a right angle.
    """

    min_margin: float = 12.0
    min_extra_bits: int = 1
    min_cell_score: float = 0.75
    min_cell_margin: float = 0.15
    max_axis_skew: float = 0.05


class Detector:
    """Measure the absolute pose of a target in images.

    Parameters
    ----------
    target : Target
        The target seen.
    mirrored : bool
        The target is seen from its back (through its glass).
    polarity : {"auto", "bright", "dark"}
        Bright dots on a dark background, dark dots on a bright one, or
        decide from each image (the polarity whose global cell is clearer).
    bandwidth : float
        Standard deviation of the Gaussian band-pass filters, as a fraction
        of the code's sub-harmonic spacing ``f0 / 3``.  Narrower filters
        reject more of an occluded image's spurious spectrum; wider ones
        follow a less regular lattice.
    period_range : tuple of float
        Lattice periods (pixels) searched.
    distortion : bool
        Fit, beside each phase plane, the degree 2 and 3 terms that lens
        distortion and a slight tilt of the target add to the lattice phase
        (:class:`~phasepose.phase.PhasePlane`).  Position stays that of the
        image centre; angle and pixel size are then the mean over the
        central half of the field, the region on which the published
        reference implementation defines them.  False fits planes only, as
        the paper, with slightly smaller noise on a distortion-free image.
    policy : DecodingPolicy, optional
        Integrity thresholds for ``valid``.
    workers : int, optional
        Threads for the FFT (scipy.fft); default 1.

    Notes
    -----
    A detector holds only settings; nothing of one image is kept for the
    next, so one detector may serve many threads.
    """

    def __init__(self, target: Target, *, mirrored: bool = False, polarity: str = "auto",
                 bandwidth: float = 0.25, period_range: tuple[float, float] = (4.0, 40.0),
                 distortion: bool = True,
                 policy: DecodingPolicy | None = None, workers: int | None = None):
        if not isinstance(target, Target):
            raise ValueError(f"target must be a phasepose.Target, got {type(target).__name__}")
        if polarity not in ("auto", "bright", "dark"):
            raise ValueError(f"polarity must be 'auto', 'bright' or 'dark', got {polarity!r}")
        if not (isinstance(bandwidth, (int, float)) and 0.05 <= bandwidth <= 0.5):
            raise ValueError(f"bandwidth must be between 0.05 and 0.5, got {bandwidth!r}")
        lo, hi = (float(v) for v in period_range)
        if not (2.5 <= lo < hi <= 1000):
            raise ValueError(f"period range must satisfy 2.5 <= min < max <= 1000 pixels, "
                             f"got {period_range!r}")
        self.target = target
        self.mirrored = bool(mirrored)
        self.polarity = polarity
        self.bandwidth = float(bandwidth)
        self.period_range = (lo, hi)
        self.policy = policy or DecodingPolicy()
        self.workers = workers
        self.order = 3 if distortion else 1

    # ------------------------------------------------------------------
    def measure(self, image) -> Measurement:
        """Measure one image.

        Parameters
        ----------
        image : array_like (H, W)
            Grey levels, any integer or float dtype.

        Returns
        -------
        Measurement
            Always a measurement: an image that cannot be decoded gives
            ``valid = False`` and a ``reason``.

        Raises
        ------
        ValueError
            If ``image`` is not a non-empty 2-D array of finite numbers.
        """
        img = _as_image(image)
        shape = img.shape
        base = dict(unit=self.target.unit, mirrored=self.mirrored, image_shape=shape)
        lo, hi = self.period_range
        if min(shape) < 3 * lo:
            return Measurement(False, False, reason=f"image {shape[1]}x{shape[0]} is too small "
                               f"to hold a lattice", **base)

        # -- linear phase step ------------------------------------------------
        prepared, _ = phase.prepare(img)
        spec = phase.spectrum(prepared, workers=self.workers)
        peaks = phase.find_lattice_peaks(spec, shape, min_period=lo, max_period=hi)
        if peaks is None:
            return Measurement(False, False, reason="no lattice found in the image", **base)
        planes = []
        for f in (peaks.f1, peaks.f2):
            sigma_f = self.bandwidth * math.hypot(*f) / 3.0
            pl = phase.fit_phase_plane(phase.lobe(spec, shape, f, sigma_f), f, order=self.order)
            if pl is None:
                return Measurement(False, False, reason="no lattice found in the image", **base)
            planes.append(pl)
        p1, p2 = planes
        g1, g2 = p1.mean_gradient(), p2.mean_gradient()
        cosang = abs(float(g1 @ g2)) / (np.linalg.norm(g1) * np.linalg.norm(g2))
        skew = math.asin(min(1.0, cosang))
        diag = {"peak_strength": peaks.strength, "fit_rms": (p1.rms, p2.rms),
                "periods_px": (p1.period, p2.period), "axis_skew": skew}
        period_px = float(np.pi / np.linalg.norm(g1) + np.pi / np.linalg.norm(g2))
        if skew > self.policy.max_axis_skew or abs(p1.period / p2.period - 1) > 0.1:
            return Measurement(False, False, reason="the two spectral peaks do not form a "
                               f"square lattice (axes {math.degrees(math.pi / 2 - skew):.1f} "
                               "deg apart)", period_px=period_px, diagnostics=diag, **base)
        pixel_size = self.target.period / period_px

        # -- decoding step: thumbnails and synchronisation --------------------
        polarities = {"bright": (1,), "dark": (-1,), "auto": (1, -1)}[self.polarity]
        best = None
        for pol in polarities:
            th = decoding.thumbnails(img, p1, p2, pol)
            sync = decoding.global_cell(th)
            if sync is not None and (best is None or sync.score > best[2].score):
                best = (pol, th, sync)
        found_base = dict(found=True, pixel_size=pixel_size, period_px=period_px,
                          diagnostics=diag, **base)
        if best is None:
            return Measurement(valid=False, reason="the global cell could not be formed",
                               **found_base)
        pol, th, sync = best
        diag.update(polarity=pol, cell=sync.cell, cell_score=sync.score,
                    cell_margin=sync.margin)
        if sync.score < self.policy.min_cell_score or sync.margin < self.policy.min_cell_margin:
            return Measurement(valid=False, reason=f"the global cell is ambiguous (score "
                               f"{sync.score:.2f}, margin {sync.margin:.2f})", **found_base)

        # -- axes: which phase plane is x, which is y -------------------------
        d = [sync.sign[0] * g1, sync.sign[1] * g2]
        cross = d[0][0] * d[1][1] - d[0][1] * d[1][0]
        x_axis = 0 if (cross > 0) != self.mirrored else 1
        y_axis = 1 - x_axis
        theta_x = math.atan2(d[x_axis][1], d[x_axis][0])
        turn = -math.pi / 2 if not self.mirrored else math.pi / 2
        theta_y = math.atan2(d[y_axis][1], d[y_axis][0]) + turn
        theta = wrap_angle(theta_x + 0.5 * wrap_angle(theta_y - theta_x))

        lines1, lines2, dec_diag = decoding.coding_lines(th, sync)
        diag["noise_sigma"] = dec_diag["sigma"]
        lines = (lines1, lines2)
        shift = 0.0 if pol > 0 else 0.5

        fine, unc_xy, codes, reasons = [], [], {}, []
        for name, ax in (("x", x_axis), ("y", y_axis)):
            pl, ln = planes[ax], lines[ax]
            # Continuous line index at the image centre, up to 3 * offset.
            t_centre = sync.sign[ax] * (pl.c / (2 * np.pi) - shift - sync.corner[ax])
            fine.append(self.target.period * (t_centre % 3.0))
            unc_xy.append(self.target.period / (2 * np.pi) * math.sqrt(max(pl.cov[2, 2], 0.0)))
            code, why, position = self._locate(name, ln, t_centre)
            codes[name] = (code, position)
            if why:
                reasons.append(why)

        unc = Uncertainty(x=unc_xy[0], y=unc_xy[1], theta=_theta_uncertainty(planes),
                          pixel_size=pixel_size * 0.5 * math.hypot(
                              *(math.sqrt(max(pl.cov[0, 0] + pl.cov[1, 1], 0.0))
                                / math.hypot(pl.a, pl.b) for pl in planes)))
        found_base.update(theta=theta, uncertainty=unc, fine=tuple(fine),
                          bits=(codes["x"][0], codes["y"][0]))
        if reasons:
            return Measurement(valid=False, reason="; ".join(reasons), **found_base)
        return Measurement(valid=True, x=codes["x"][1], y=codes["y"][1], **found_base)

    # ------------------------------------------------------------------
    def _locate(self, name: str, ln: decoding.CodingLines, t_centre: float):
        """Place one axis's run in the code; return its AxisCode, a reason if
        it is not conclusive, and the absolute coordinate of the centre."""
        n = self.target.bits
        span = int(ln.groups[-1] - ln.groups[0]) + 1 if ln.groups.size else 0
        bits = np.full(span, -1, dtype=int)
        ratios = np.full(span, np.nan)
        llr = np.zeros(span)
        if span:
            idx = ln.groups - ln.groups[0]
            decided = np.abs(ln.llr) > 0
            bits[idx[decided]] = ln.bits[decided]
            ratios[idx] = ln.ratio
            llr[idx] = ln.llr
        n_decided = int(np.count_nonzero(bits >= 0))
        need = n + self.policy.min_extra_bits
        empty = AxisCode(name, tuple(int(b) for b in bits), tuple(float(r) for r in ratios),
                         tuple(float(v) for v in llr))
        if n_decided < need:
            return empty, (f"{name}: {n_decided} code bits read, {need} needed "
                           f"(image too small or too degraded)"), math.nan
        if span > code_bits(n).size:
            return empty, f"{name}: more code lines than the {n}-bit code has", math.nan
        match = ln.locate(n)
        margin = 0.5 * match.margin
        code = AxisCode(name, empty.bits, empty.coding_ratios, empty.llr, match.start,
                        match.disagreements, margin)
        if margin < self.policy.min_margin:
            return code, (f"{name}: code position not conclusive (log-odds {margin:.1f} "
                          f"< {self.policy.min_margin:g})"), math.nan
        radius = _correction_radius(n, match.start, bits)
        if match.disagreements > radius:
            return code, (f"{name}: {match.disagreements} decoded bits disagree with the "
                          f"code, more than the {radius} it can correct"), math.nan
        offset = match.start - int(ln.groups[0])
        return code, None, self.target.period * (t_centre + 3 * offset)


def _correction_radius(depth: int, start: int, bits: np.ndarray) -> int:
    """Errors the code corrects for sure at ``start``, on the decided positions.

    ``(D - 1) // 2`` with ``D`` the least Hamming distance, on the decided
    positions of the run, between the code at ``start`` and at any other place.
    """
    code = code_bits(depth).astype(np.int8)
    used = (bits >= 0).astype(float)
    windows = np.lib.stride_tricks.sliding_window_view(code, bits.size)
    ref = windows[start]
    dist = (windows != ref) @ used
    dist[start] = np.inf
    return int((dist.min() - 1) // 2)


def _theta_uncertainty(planes) -> float:
    """Standard uncertainty of theta from both planes' gradient covariances."""
    variances = []
    for pl in planes:
        g2 = pl.a**2 + pl.b**2
        jac = np.array([-pl.b, pl.a]) / g2
        variances.append(float(jac @ pl.cov[:2, :2] @ jac))
    return 0.5 * math.sqrt(sum(variances))


def _as_image(image) -> np.ndarray:
    """Validate an image array and return it as float32."""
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
    img = arr.astype(np.float32, copy=False)
    if not np.all(np.isfinite(img)):
        raise ValueError("image contains NaN or infinite values")
    return img
