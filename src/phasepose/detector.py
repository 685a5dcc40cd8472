"""The detector: one image in, one :class:`~phasepose.measurement.Measurement` out.

It chains the linear phase step (:mod:`phasepose.phase`) and the decoding
step (:mod:`phasepose.decoding`), then turns phase constants into the pose of
SPEC section 2 and checks that the absolute position deserves ``valid``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy import ndimage

from . import decoding, dotprofile, phase
from .pose import wrap_angle
from .measurement import AxisCode, Measurement, Uncertainty
from .sequence import code_bits, window_distances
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
    max_fit_rms : float
        Largest weighted RMS (rad) of a lobe's phase about its fitted plane.
        A fit that has failed (started on the wrong branch of the phase)
        leaves residuals spread over the whole turn, about 1.6 rad RMS.  The
        phase noise of the decodable images tried left at most 0.21 (very low
        light: a contrast of 6 grey levels), and the distortion of the real
        image of ``../shared/data`` 0.33 with the plane model.  Without this
        check such a fit once gave a valid position 0.3 pixel off.
    """

    min_margin: float = 12.0
    min_extra_bits: int = 1
    min_cell_score: float = 0.75
    min_cell_margin: float = 0.15
    max_axis_skew: float = 0.05
    max_fit_rms: float = 1.0


class Detector:
    """Measure the absolute pose of a target in images.

    Parameters
    ----------
    target : Target
        The target seen.
    mirrored : bool
        The target is seen from its back (through its glass).
    polarity : {"bright", "dark", "auto"}
        Bright dots on a dark background (default), dark dots on a bright
        one, or decide from each image (the polarity whose global cell is
        clearer).  The polarity is fixed by the target and its lighting, so
        say it: under a defocus disc of about 1.5 periods a bright-dot image
        is, at the frequencies the decoder reads, that of a dark-dot target
        1.5 periods away, and "auto" can pick that reading.
    bandwidth : float
        Standard deviation of the Gaussian band-pass filters, as a fraction
        of the code's sub-harmonic spacing ``f0 / 3``.  Narrower filters
        reject more of an occluded image's spurious spectrum; wider ones
        follow a less regular lattice.
    period_range : tuple of float
        Lattice periods (pixels) searched.
    phase_model : {"radial", "plane", "cubic"}
        What is fitted to the lattice phase (:func:`phasepose.phase.fit_phase_planes`):
        planes plus the third-order radial distortion of the optics, shared
        by both axes (default); the paper's planes; or planes plus a free
        degree-3 polynomial each, for strongly distorted or tilted views.
        Position is always that of the image centre; angle and pixel size are
        the mean over the central half of the field, the region on which the
        published reference implementation defines them (for planes, the
        same everywhere).
    profile : bool
        After a valid decoding, refine the phase planes by a fit of the
        symmetric dot profile to every pixel of every present dot, weighted
        by its noise (:func:`phasepose.dotprofile.fit_profile`): the
        resolution step.  On noise-limited images its standard deviations
        are 1.05 to 1.12 times the Cramér-Rao bound, 3 to 3.5 times smaller
        than those of the lobes' planes, and its stated uncertainty is the
        scatter (``docs/ROBUSTNESS.md``).  Noise-free, its median error is
        1e-7 pixel with ``refine`` and 1e-5 without (worst 1.4e-4 and 7e-4,
        on 256-pixel images at 6 pixels per period).  Off by default
        because it weighs the whole field by its signal: where the
        optics distort more than the phase model describes (the real image
        of ``../shared/data``), the position it gives differs from the
        lobes' by a fraction of a pixel (0.2 px there; with
        ``phase_model="cubic"``, which fits that lens, the two agree to
        0.02 µm), and it costs about 0.17 s at 1024 x 1024 (twice with
        ``refine``).
    refine : bool
        After a valid decoding, measure an exact rendering of the target at
        the measured pose and subtract the bias this reveals (see
        :meth:`_refine`): under 1e-4 pixel instead of up to about 2e-3 pixel
        on noise-free images with few periods in view, at the cost of one
        rendering and one more phase step.
    max_step : float
        Largest motion between frames, in periods, that :meth:`track` carries
        the absolute position over (at most 0.5).
    policy : DecodingPolicy, optional
        Integrity thresholds for ``valid``.
    workers : int, optional
        Threads for the FFT (scipy.fft); default 1.

    Notes
    -----
    A detector holds only settings; nothing of one image is kept for the
    next, so one detector may serve many threads.
    """

    def __init__(self, target: Target, *, mirrored: bool = False, polarity: str = "bright",
                 bandwidth: float = 0.35, period_range: tuple[float, float] = (4.0, 40.0),
                 phase_model: str = "radial", profile: bool = False, refine: bool = True,
                 max_step: float = 0.25,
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
        if phase_model not in phase.PHASE_MODELS:
            raise ValueError(f"phase model must be one of {', '.join(phase.PHASE_MODELS)}, "
                             f"got {phase_model!r}")
        self.phase_model = phase_model
        self.profile = bool(profile)
        self.refine = bool(refine)
        if not (isinstance(max_step, (int, float)) and 0 < max_step < 0.5):
            raise ValueError(f"max_step must be between 0 and 0.5 period, got {max_step!r}")
        self.max_step = float(max_step)

    # ------------------------------------------------------------------
    def measure(self, image, *, keep_steps: bool = False) -> Measurement:
        """Measure one image.

        Parameters
        ----------
        image : array_like (H, W)
            Grey levels, any integer or float dtype.
        keep_steps : bool
            Keep every intermediate result in ``diagnostics["steps"]``
            (spectrum, peaks, lobes, planes, thumbnails, global cell, coding
            lines, references), for :func:`phasepose.explain.explain`.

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
        steps: dict = {}
        base = dict(unit=self.target.unit, mirrored=self.mirrored, image_shape=shape,
                    diagnostics={"steps": steps} if keep_steps else {})
        lo, hi = self.period_range
        if min(shape) < 3 * lo:
            return Measurement(False, False, reason=f"image {shape[1]}x{shape[0]} is too small "
                               f"to hold a lattice", **base)

        # -- linear phase step ------------------------------------------------
        prepared, _ = phase.prepare(img)
        spec = phase.spectrum(prepared, workers=self.workers)
        peaks = phase.find_lattice_peaks(spec, shape, min_period=lo, max_period=hi)
        steps.update(spectrum=spec, peaks=peaks)
        if peaks is None:
            return Measurement(False, False, reason="no lattice found in the image", **base)
        lobes, planes = self._phase_planes(spec, shape, peaks)
        steps.update(lobes=lobes, planes=planes)
        if planes is None:
            return Measurement(False, False, reason="no lattice found in the image", **base)
        p1, p2 = planes
        g1, g2 = p1.mean_gradient(), p2.mean_gradient()
        cosang = abs(float(g1 @ g2)) / (np.linalg.norm(g1) * np.linalg.norm(g2))
        skew = math.asin(min(1.0, cosang))
        diag = base.pop("diagnostics")
        diag.update({"peak_strength": peaks.strength, "fit_rms": (p1.rms, p2.rms),
                     "periods_px": (p1.period, p2.period), "axis_skew": skew})
        period_px = _period_px(planes)
        if skew > self.policy.max_axis_skew or abs(p1.period / p2.period - 1) > 0.1:
            return Measurement(False, False, reason="the two spectral peaks do not form a "
                               f"square lattice (axes {math.degrees(math.pi / 2 - skew):.1f} "
                               "deg apart)", period_px=period_px, diagnostics=diag, **base)
        fit_rms = max(p1.rms, p2.rms)
        if not fit_rms <= self.policy.max_fit_rms:
            return Measurement(False, False, reason=f"the phase planes do not fit the lobes "
                               f"(residual {fit_rms:.2f} rad RMS, at most "
                               f"{self.policy.max_fit_rms:g})", period_px=period_px,
                               diagnostics=diag, **base)
        pixel_size = self.target.period / period_px

        # -- decoding step: thumbnails and synchronisation --------------------
        polarities = {"bright": (1,), "dark": (-1,), "auto": (1, -1)}[self.polarity]
        samples = decoding.sample_sites(img, p1, p2, period_px)
        best = None
        for pol in polarities:
            th = decoding.thumbnails(samples, pol)
            sync = decoding.global_cell(th)
            if best is None or (sync is not None and (best[2] is None
                                                      or sync.score > best[2].score)):
                best = (pol, th, sync)
        steps.update(polarity=best[0], thumbnails=best[1], cell=best[2])
        found_base = dict(found=True, pixel_size=pixel_size, period_px=period_px,
                          diagnostics=diag, **base)
        pol, th, sync = best
        if sync is None:
            return Measurement(valid=False, reason="the global cell could not be formed",
                               **found_base)
        diag.update(polarity=pol, cell=sync.cell, cell_score=sync.score,
                    cell_margin=sync.margin)
        if sync.score < self.policy.min_cell_score or sync.margin < self.policy.min_cell_margin:
            return Measurement(valid=False, reason=f"the global cell is ambiguous (score "
                               f"{sync.score:.2f}, margin {sync.margin:.2f})", **found_base)

        # -- axes: which phase plane is x, which is y -------------------------
        frame = _AxisFrame.from_sync(planes, sync, pol, self.mirrored)
        lines1, lines2, dec_diag = decoding.coding_lines(th, sync)
        diag["noise_sigma"] = dec_diag["sigma"]
        lines = (lines1, lines2)
        steps.update(lines=lines, cell_references=dec_diag, x_plane=frame.x_axis)

        codes, reasons, offsets = {}, [], {}
        for name, ax in (("x", frame.x_axis), ("y", frame.y_axis)):
            code, why, offset = self._locate(name, lines[ax])
            codes[name] = code
            offsets[name] = offset
            if why:
                reasons.append(why)
        fit = None
        if not reasons and self.profile:
            planes, fit = self._profiled(img, planes, frame, offsets, samples=samples)
            diag["profile"] = None if fit is None else {
                "bins": fit.bins, "tiles": fit.tiles, "chi2": fit.chi2, "noise": fit.noise,
                "correction_px": tuple(float(v) * period_px for v in fit.correction[[0, 3]])}
        pose = frame.pose(planes, self.target.period, offsets)
        unc = Uncertainty(x=pose["u_x"], y=pose["u_y"], theta=_theta_uncertainty(planes),
                          pixel_size=pose["pixel_size"] * 0.5 * math.hypot(
                              *(math.sqrt(max(pl.cov[0, 0] + pl.cov[1, 1], 0.0))
                                / math.hypot(pl.a, pl.b) for pl in planes)))
        found_base.update(theta=pose["theta"], pixel_size=pose["pixel_size"], uncertainty=unc,
                          fine=pose["fine"], bits=(codes["x"], codes["y"]))
        if reasons:
            return Measurement(valid=False, reason="; ".join(reasons), **found_base)
        correction = None
        if self.refine:
            pose = self._refine(pose, planes, peaks, frame, offsets, shape, fit)
            found_base.update(theta=pose["theta"], pixel_size=pose["pixel_size"],
                              fine=pose["fine"])
            correction = diag["refine_correction"] = pose["correction"]
        diag["track_state"] = _TrackState(shape, tuple(pl.frequency for pl in planes),
                                          tuple(pl.c for pl in planes), frame, offsets,
                                          correction, (p1.amplitude, p2.amplitude))
        return Measurement(valid=True, x=pose["x"], y=pose["y"], **found_base)

    def track(self, image, previous: Measurement | None) -> Measurement:
        """Measure the next frame of a stream, reusing the previous measurement.

        When ``previous`` is a valid measurement of an image of the same
        size, the peak search and the decoding are skipped: the lobes are
        filtered at the previous frame's lattice frequencies, the phases
        fitted, and the absolute position carried over by phase continuity
        (``tracked = True``).  The result is the same as :meth:`measure`
        to within 1e-4 pixel as long as the target moved by less than
        ``max_step`` of a period between the frames (default a quarter).  A
        larger phase step, a change of lattice frequency, a lobe that has
        lost most of its amplitude, or a fit that failed
        (:attr:`DecodingPolicy.max_fit_rms`) falls back to a full :meth:`measure`.

        Notes
        -----
        Continuity cannot tell a step of ``d`` from ``d + 1`` period: the
        caller vouches that frames are close enough in time, and every frame
        measured cold re-anchors the absolute position to the code.
        """
        state = previous.diagnostics.get("track_state") if (
            previous is not None and previous.valid) else None
        img = _as_image(image)
        if state is None or state.shape != img.shape:
            return self.measure(img)
        shape = img.shape
        prepared, _ = phase.prepare(img)
        spec = phase.spectrum(prepared, workers=self.workers)
        lobes = [self._lobe(spec, shape, f) for f in state.freqs]
        planes = phase.fit_phase_planes(lobes, model=self.phase_model)
        if planes is None:
            return self.measure(img)
        moved = []
        for pl, f_prev, c_prev, amp_prev in zip(planes, state.freqs, state.c,
                                                    state.amplitude, strict=True):
            step = math.remainder(pl.c - c_prev, 2 * math.pi)
            drift = np.linalg.norm(pl.frequency - f_prev) / np.linalg.norm(f_prev)
            if (abs(step) > 2 * math.pi * self.max_step or drift > 0.01
                    or pl.amplitude < 0.3 * amp_prev or not pl.rms <= self.policy.max_fit_rms):
                return self.measure(img)
            moved.append(replace(pl, c=c_prev + step))
        planes = tuple(moved)
        if self.profile:
            planes, _ = self._profiled(img, planes, state.frame, state.offsets)
        pose = state.frame.pose(planes, self.target.period, state.offsets)
        if state.correction:
            pose = _corrected(pose, state.correction, self.target.period)
        unc = Uncertainty(x=pose["u_x"], y=pose["u_y"], theta=_theta_uncertainty(planes),
                          pixel_size=previous.uncertainty.pixel_size)
        diag = {"fit_rms": (planes[0].rms, planes[1].rms), "refine_correction": state.correction,
                "track_state": replace(state, freqs=tuple(pl.frequency for pl in planes),
                                       c=tuple(pl.c for pl in planes),
                                       amplitude=tuple(pl.amplitude for pl in planes))}
        period_px = _period_px(planes)
        return Measurement(True, True, x=pose["x"], y=pose["y"], theta=pose["theta"],
                           pixel_size=pose["pixel_size"], unit=self.target.unit,
                           mirrored=self.mirrored, uncertainty=unc, bits=previous.bits,
                           fine=pose["fine"], period_px=period_px, image_shape=shape,
                           tracked=True, diagnostics=diag)

    def _refine(self, pose, planes, peaks, frame, offsets, shape, fit=None):
        """Remove the estimator's own bias, computed on the model image.

        The phase step is biased by what the Fourier model leaves out: the
        code's missing dots seen through a finite image, and harmonics
        aliased into the band at small periods (up to about 2e-3 pixel at 40
        periods in view).  The bias is a smooth function of the pose, so
        measuring an exact rendering of the target at the measured pose and
        subtracting what that measurement gets wrong leaves a second-order
        error.  The model knows neither blur nor illumination, so on real
        images the correction is partial.
        """
        from .pose import Pose
        from .model import coverage

        model_pose = Pose(pose["x"], pose["y"], pose["theta"], pose["pixel_size"], self.mirrored)
        model = coverage(self.target, model_pose, shape).astype(np.float32)
        if frame.polarity < 0:
            model = 1.0 - model
        spec = phase.spectrum(phase.prepare(model)[0], workers=self.workers)
        _, m_planes = self._phase_planes(spec, shape, peaks)
        if m_planes is None:
            return {**pose, "correction": None}
        if fit is not None:
            # The model at the image's grey levels, weighted as the image was,
            # so that the profile step errs on both alike.
            _, _, low, high = fit.noise
            if high > low:
                model = low + (high - low) * model
            m_planes, m_fit = self._profiled(model, m_planes, frame, offsets, bins=fit.bins,
                                             tiles=fit.tiles, noise=fit.noise)
            if m_fit is None:
                return {**pose, "correction": None}
        # The model's phases are only known modulo 2 pi: take each the turn
        # nearest the measured one, which the model was rendered from.
        m_planes = tuple(replace(m, c=pl.c + math.remainder(m.c - pl.c, 2 * math.pi))
                         for m, pl in zip(m_planes, planes, strict=True))
        m_pose = frame.pose(m_planes, self.target.period, offsets)
        corr = {"x": m_pose["x"] - model_pose.x, "y": m_pose["y"] - model_pose.y,
                "pixel_size": m_pose["pixel_size"] - model_pose.pixel_size,
                "theta": math.remainder(m_pose["theta"] - model_pose.theta, 2 * math.pi)}
        # The bias is a few thousandths of a pixel; a correction of more than
        # a twentieth means the model measurement went wrong: keep the
        # unrefined pose rather than move it by that much.
        if max(abs(corr["x"]), abs(corr["y"])) > 0.05 * pose["pixel_size"]:
            return {**pose, "correction": None}
        return {**_corrected(pose, corr, self.target.period), "correction": corr}

    # ------------------------------------------------------------------
    def _phase_planes(self, spec, shape, peaks):
        """Filter both lobes and fit their phases; return the lobes and the planes.

        The filter must be centred on the lattice frequency itself.  Off
        centre by ``df``, each dot's band-passed response turns by
        ``2 pi df`` per pixel from the dot, and where the code has removed
        dots on one side that no longer averages out: a bias of about 1e-3
        pixel with the peak interpolated from the spectrum (0.05 bin).  So a
        first lobe only measures the frequency (phase steps between its
        samples, :func:`phasepose.phase.start_gradient`), and the lobe that
        is fitted is filtered there.
        """
        lobes = []
        for f in (peaks.f1, peaks.f2):
            first = self._lobe(spec, shape, f, dot_fraction=None, cut=2.0)
            f = np.array(phase.start_gradient(first)) / (2 * np.pi)
            lobes.append(self._lobe(spec, shape, f))
        return tuple(lobes), phase.fit_phase_planes(lobes, model=self.phase_model)

    def _profiled(self, image, planes, frame, offsets, samples=None, **options):
        """The planes refined by the profile step, and its fit (None: kept as they were).

        ``samples``: the image's site samples at these planes, when the
        decoding step already read them.
        """
        shift = 0.0 if frame.polarity > 0 else 0.5

        def drawn(n1, n2):
            n = (n1, n2)
            cols = frame.sign[frame.x_axis] * (n[frame.x_axis] - frame.corner[frame.x_axis]) \
                + 3 * offsets["x"]
            rows = frame.sign[frame.y_axis] * (n[frame.y_axis] - frame.corner[frame.y_axis]) \
                + 3 * offsets["y"]
            return self.target.dot_present(rows, cols)

        if samples is None:
            samples = decoding.sample_sites(image, planes[0], planes[1], _period_px(planes))
        present = _usable_dots(samples, frame.polarity, shift, drawn)
        fit = dotprofile.fit_profile(image, planes, present, shift=shift,
                                     radial=self.phase_model == "radial", **options)
        return (planes, None) if fit is None else (fit.planes, fit)

    def _lobe(self, spec, shape, f, **options):
        """The band-pass lobe at ``f`` with this detector's bandwidth and dot size."""
        options.setdefault("dot_fraction", self.target.dot_size / self.target.period)
        return phase.lobe(spec, shape, f, self.bandwidth * math.hypot(*f) / 3.0, **options)

    def _locate(self, name: str, ln: decoding.CodingLines):
        """Place one axis's run in the code; return its AxisCode, a reason if
        it is not conclusive, and the code index of the run's first group."""
        n = self.target.bits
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
        need = n + self.policy.min_extra_bits
        empty = AxisCode(name, tuple(bits.tolist()), tuple(ratios.tolist()), tuple(llr.tolist()))
        if n_decided < need:
            return empty, (f"{name}: {n_decided} code bits read, {need} needed "
                           f"(image too small or too degraded)"), None
        if span > code_bits(n).size:
            return empty, f"{name}: more code lines than the {n}-bit code has", None
        match = ln.locate(n)
        margin = 0.5 * match.margin
        code = AxisCode(name, empty.bits, empty.coding_ratios, empty.llr, match.start,
                        match.disagreements, margin)
        if margin < self.policy.min_margin:
            return code, (f"{name}: code position not conclusive (log-odds {margin:.1f} "
                          f"< {self.policy.min_margin:g})"), None
        radius = _correction_radius(n, match.start, bits)
        if match.disagreements > radius:
            return code, (f"{name}: {match.disagreements} decoded bits disagree with the "
                          f"code, more than the {radius} it can correct"), None
        return code, None, match.start - int(ln.groups[0])


def _usable_dots(samples: decoding.SiteSamples, polarity: int, shift: float, drawn):
    """``usable(n1, n2)``: the drawn dots at lattice indices ``(n1, n2)`` fit to use.

    ``drawn(n1, n2)`` says which dots the code puts there.  A dot hidden by an
    occluding object or dust reads, at its centre, no brighter than the four
    cell corners around it (:func:`decoding.sample_sites`); a dot within two
    cells of a hidden one is likely cut by the same object's edge.  Their
    pixels would only bias the profile step, which takes the code's dots as
    they are drawn, so both are left out.  A dot counts as hidden when its
    contrast over its corners is under a quarter of the typical dot's; dots
    too near the border to be sampled count as seen.  (With a margin of one
    cell instead of two, the profile step's median error under 20 to 60 %
    occlusion was 1.4 to 2.4 times larger; with three, larger too.)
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
        hidden = there & finite & (dots < 0.25 * typical)
        near = ndimage.binary_dilation(hidden, structure=np.ones((5, 5), bool))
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


def _corrected(pose: dict, corr: dict, period: float) -> dict:
    """The pose less a bias correction (x, y, pixel size, theta), fine part recomputed."""
    out = dict(pose)
    for key in ("x", "y", "pixel_size"):
        out[key] = pose[key] - corr[key]
    out["theta"] = wrap_angle(pose["theta"] - corr["theta"])
    out["fine"] = tuple(v % (3 * period) for v in (out["x"], out["y"]))
    return out


def _period_px(planes) -> float:
    """Mean lattice period (pixels) over the central half of the field, both axes."""
    return float(sum(np.pi / np.linalg.norm(pl.mean_gradient()) for pl in planes))


@dataclass(frozen=True)
class _TrackState:
    """What :meth:`Detector.track` reuses from a valid measurement."""

    shape: tuple[int, int]
    freqs: tuple
    c: tuple
    frame: "_AxisFrame"
    offsets: dict
    correction: dict | None
    amplitude: tuple


@dataclass(frozen=True)
class _AxisFrame:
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
    def from_sync(cls, planes, sync, polarity, mirrored):
        d = [sync.sign[i] * planes[i].mean_gradient() for i in (0, 1)]
        cross = d[0][0] * d[1][1] - d[0][1] * d[1][0]
        # Not mirrored, the target's y axis is its x axis turned by +90
        # degrees in the image (v points down); mirrored, by -90 degrees.
        x_axis = 0 if (cross > 0) != mirrored else 1
        return cls(x_axis, 1 - x_axis, sync.sign, sync.corner, polarity, mirrored)

    def pose(self, planes, period, offsets) -> dict:
        """Angle, pixel size, fine and absolute position from the planes."""
        shift = 0.0 if self.polarity > 0 else 0.5
        d = {name: self.sign[ax] * planes[ax].mean_gradient()
             for name, ax in (("x", self.x_axis), ("y", self.y_axis))}
        theta_x = math.atan2(d["x"][1], d["x"][0])
        turn = math.pi / 2 if self.mirrored else -math.pi / 2
        theta_y = math.atan2(d["y"][1], d["y"][0]) + turn
        out = {"theta": wrap_angle(theta_x + 0.5 * wrap_angle(theta_y - theta_x))}
        period_px = np.pi / np.linalg.norm(d["x"]) + np.pi / np.linalg.norm(d["y"])
        out["pixel_size"] = period / period_px
        fine = []
        for name, ax in (("x", self.x_axis), ("y", self.y_axis)):
            pl = planes[ax]
            t_centre = self.sign[ax] * (pl.c / (2 * np.pi) - shift - self.corner[ax])
            fine.append(period * (t_centre % 3.0))
            off = offsets.get(name)
            out[name] = math.nan if off is None else period * (t_centre + 3 * off)
            out["u_" + name] = period / (2 * np.pi) * math.sqrt(max(pl.cov[2, 2], 0.0))
        out["fine"] = tuple(fine)
        return out


def _correction_radius(depth: int, start: int, bits: np.ndarray) -> int:
    """Errors the code corrects for sure at ``start``, on the decided positions.

    ``(D - 1) // 2`` with ``D`` the least Hamming distance, on the decided
    positions of the run, between the code at ``start`` and at any other place.
    """
    dist = window_distances(depth, start, bits >= 0).astype(float)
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
