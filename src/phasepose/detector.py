"""The detector: one image in, one :class:`~phasepose.measurement.Measurement` out.

:meth:`Detector.measure` composes the stages of :mod:`phasepose.stages`: the
lattice, the phase model, the synchronisation, the codes, the pose, and the
refinements, with the integrity checks of :class:`~phasepose.config.IntegrityPolicy`
between them.  The detector holds only its target and its
:class:`~phasepose.config.DetectorConfig`.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from . import phase, stages
from .config import DetectorConfig, IntegrityPolicy
from .measurement import Measurement
from .periodic import PeriodicTarget
from .target import Target

__all__ = ["Detector"]

#: Largest relative change of a lobe's frequency between frames that
#: :meth:`Detector.track` follows (a lattice whose scale or angle moved more
#: is measured cold: its lobes would be filtered off their centre).
TRACK_MAX_DRIFT = 0.01
#: Least fraction of the previous frame's lobe amplitude that
#: :meth:`Detector.track` follows (below it, the lattice may be lost or
#: occluded: measured cold).
TRACK_MIN_AMPLITUDE = 0.3


class Detector:
    """Measure the absolute pose of a target in images.

    Parameters
    ----------
    target : Target
        The target seen.
    config : DetectorConfig, optional
        Every other option (:class:`~phasepose.config.DetectorConfig`: the
        side seen, polarity, band-pass width, periods searched, phase model,
        profile and bias refinements, tracking step, integrity policy).
    workers : int, optional
        Threads for the FFT (scipy.fft); default 1.
    **options
        Fields of :class:`~phasepose.config.DetectorConfig` given one by one
        (``mirrored=True``, ``refine=False``, ``policy=IntegrityPolicy(...)``);
        they override those of ``config``.

    Raises
    ------
    ValueError
        If ``target`` is not a :class:`~phasepose.Target`, an option is
        unknown or out of its range, or ``profile`` is asked with a camera
        (the dot-profile fit models a fronto-parallel image; the bias
        refinement, on by default, is not applied with a camera).

    Notes
    -----
    A detector holds only settings; nothing of one image is kept for the
    next, so one detector may serve many threads, and it pickles to worker
    processes.  :meth:`measure` implements Section III of [1]_, with the
    departures of ``docs/DECODER.md``.

    References
    ----------
    .. [1] A. N. André, P. Sandoz, B. Mauzé, M. Jacquot, G. J. Laurent, "Robust
       phase-based decoding for absolute (X, Y, Θ) positioning by vision", IEEE
       Trans. Instrum. Meas. 70 (2021), doi:10.1109/TIM.2020.3009353.

    Examples
    --------
    >>> import phasepose
    >>> target = phasepose.Target(bits=12, period=9.0)
    >>> pose = phasepose.Pose(x=20013.7, y=30007.2, theta=0.41, pixel_size=9.0 / 11.0)
    >>> image = phasepose.render(target, pose, (512, 512))
    >>> m = phasepose.Detector(target).measure(image)
    >>> m.valid, round(m.x, 4), round(m.y, 4), round(m.theta, 6)
    (True, 20013.7, 30007.2, 0.41)
    """

    def __init__(self, target: Target, config: DetectorConfig | None = None, *,
                 workers: int | None = None, **options):
        if not isinstance(target, (Target, PeriodicTarget)):
            raise ValueError(f"target must be a phasepose.Target or a PeriodicTarget, got "
                             f"{type(target).__name__}")
        if config is None:
            config = DetectorConfig()
        elif not isinstance(config, DetectorConfig):
            raise ValueError(f"config must be a DetectorConfig, got {type(config).__name__}")
        if options:
            try:
                config = replace(config, **options)
            except TypeError:
                names = {f for f in DetectorConfig.__dataclass_fields__}
                unknown = sorted(set(options) - names)
                raise ValueError(f"unknown detector option(s): {', '.join(unknown)}") from None
        if isinstance(target, PeriodicTarget) and config.polarity == "auto":
            raise ValueError("a periodic target has no global cell to tell its polarity: "
                             "give polarity 'bright' or 'dark'")
        if config.camera is not None and config.profile:
            raise ValueError("the dot-profile fit (profile) models a fronto-parallel image: "
                             "it is not available with a camera (focal length)")
        self.target = target
        self.config = config
        self.workers = workers
        self._filters = stages.LobeFilters(config.bandwidth, target.dot_size / target.period)

    def __repr__(self) -> str:
        return f"Detector({self.target!r}, {self.config!r})"

    @property
    def mirrored(self) -> bool:
        """The handedness images are measured with (``config.mirrored``)."""
        return self.config.mirrored

    @property
    def policy(self) -> IntegrityPolicy:
        """The integrity thresholds (``config.policy``)."""
        return self.config.policy

    # ------------------------------------------------------------------
    def measure(self, image, *, keep_steps: bool = False) -> Measurement:
        """Measure one image.

        Parameters
        ----------
        image : array_like (H, W)
            Grey levels, any integer or float dtype.
        keep_steps : bool
            Keep every stage's result in ``Measurement.stages``
            (:class:`phasepose.stages.Stages`), for :func:`phasepose.explain.explain`.

        Returns
        -------
        Measurement
            Always a measurement: an image that cannot be decoded gives
            ``valid = False`` and a ``reason``.

        Raises
        ------
        ValueError
            If ``image`` is not a non-empty 2-D array of finite numbers.

        Examples
        --------
        >>> import numpy as np, phasepose
        >>> detector = phasepose.Detector(phasepose.Target(bits=12, period=9.0))
        >>> m = detector.measure(np.zeros((256, 256)))
        >>> m.valid, m.reason
        (False, 'no lattice found in the image')
        """
        return self._measure(stages.as_image(image), keep_steps=keep_steps)

    def _measure(self, img: np.ndarray, *, keep_steps: bool = False,
                 spectrum: np.ndarray | None = None) -> Measurement:
        """:meth:`measure` of a validated image; ``spectrum``: its prepared spectrum."""
        cfg, policy, target = self.config, self.config.policy, self.target
        done: dict = {}

        def result(reason):
            return self._result(img.shape, done, reason, keep_steps)

        if min(img.shape) < 3 * cfg.period_range[0]:
            return result(f"image {img.shape[1]}x{img.shape[0]} is too small to hold a lattice")
        coded, cam = not isinstance(target, PeriodicTarget), cfg.camera
        done["lattice"] = lattice = self._find_lattice(img, coded, spectrum)
        if lattice.peaks is None:
            return result("no lattice found in the image")
        done["phase"] = fit = self._fit_phase(img, lattice)
        check = stages.lattice_check if cam is None else stages.projective_check
        if why := check(fit, policy):
            return result(why)
        if not coded and cam is not None:
            done["pose"], done["pose_3d"] = stages.periodic_pose_3d(img, fit, target, cfg)
            return result(None)
        if not coded:
            done["pose"], done["correction"] = stages.periodic_pose(
                fit, lattice, target, cfg, self._filters, workers=self.workers)
            return result(None)
        done["sync"] = sync = stages.synchronise(img, fit, cfg.polarity)
        if why := stages.cell_check(sync, policy):
            return result(why)
        done["codes"] = codes = stages.read_codes(sync, fit, target, cfg.mirrored, policy)
        if codes.cell is not sync.cell:  # the code decided a direction the cell left open
            done["sync"] = sync = replace(sync, cell=codes.cell)
        if cam is not None:
            return self._measure_3d(img, done, fit, codes, result)
        planes = fit.planes
        if cfg.profile and not codes.reasons:
            planes, done["profile_fit"] = stages.profile_planes(
                img, planes, codes.frame, codes.offsets, target,
                radial=cfg.phase_model == "radial", samples=sync.samples)
        done["pose"] = pose = stages.estimate_pose(planes, codes.frame, target.period,
                                                   codes.offsets)
        if codes.reasons:
            return result("; ".join(codes.reasons))
        if cfg.refine:
            done["correction"] = corr = stages.bias_correction(
                target, cfg, self._filters, pose, planes, lattice, codes.frame, codes.offsets,
                done.get("profile_fit"), workers=self.workers, centres=fit.centres)
            if corr is not None:
                done["pose"] = pose.corrected(corr, target.period)
        done["track"] = stages.TrackState.of(img.shape, planes, codes.frame, codes.offsets,
                                             done.get("correction"),
                                             tuple(pl.amplitude for pl in fit.planes))
        return result(None)

    def _find_lattice(self, img, coded: bool, spectrum) -> stages.Lattice:
        """The lattice stage: of a plain or encoded lattice, or a tilted one with a camera."""
        cfg = self.config
        if cfg.camera is None:
            return stages.find_lattice(img, cfg.period_range, workers=self.workers,
                                       coded=coded, spectrum=spectrum)
        return stages.find_tilted_lattice(img, cfg.period_range, workers=self.workers,
                                          coded=coded, spectrum=spectrum)

    def _fit_phase(self, img, lattice: stages.Lattice) -> stages.PhaseFit:
        """The phase-model stage: planes, then the projective model with a camera."""
        fit = stages.fit_phase(lattice, self._filters, self.config.phase_model)
        if self.config.camera is not None:
            fit = stages.fit_projective(img, lattice, fit, self._filters, self.config.camera)
        return fit

    def _measure_3d(self, img, done: dict, fit, codes, result) -> Measurement:
        """The end of :meth:`measure` with a camera: the 6-DoF pose (SPEC section 6).

        The profile and bias refinements model a fronto-parallel image, so
        they are not applied.
        """
        target = self.target
        if codes.reasons:
            done["pose"] = stages.estimate_pose(fit.planes, codes.frame, target.period,
                                                codes.offsets)
            return result("; ".join(codes.reasons))
        done["pose"], done["pose_3d"] = stages.estimate_pose_3d(
            img, fit, codes.frame, target, codes.offsets, self.config.camera)
        done["track"] = stages.ProjectiveTrackState.of_pair(
            img.shape, fit.planes, codes.frame, codes.offsets, [lb.sigma_f for lb in fit.lobes],
            done["pose_3d"])
        return result(None)

    def measure_stack(self, frames, *, track: bool = True, batch: int | None = None,
                      rule=None):
        """Measure every frame of a stack or stream: :func:`phasepose.stack.measure_stack`.

        Yields one :class:`~phasepose.Measurement` per frame, in order; with
        ``track`` (default) consecutive frames use continuity, the code read
        again every ``rule.reread_every`` frames and at any doubt.
        """
        from .stack import measure_stack

        return measure_stack(self, frames, track=track, batch=batch, rule=rule)

    def _result(self, shape, done: dict, reason: str | None, keep_steps: bool) -> Measurement:
        """The measurement of the stages ``done`` reached; valid when ``reason`` is None."""
        fit, sync, codes, pose = (done.get(k) for k in ("phase", "sync", "codes", "pose"))
        periodic = isinstance(self.target, PeriodicTarget)
        out = dict(unit=self.target.unit, mirrored=self.config.mirrored, image_shape=shape,
                   reason=reason, found=sync is not None or (periodic and pose is not None),
                   valid=reason is None, absolute=not periodic, camera=self.config.camera)
        diag: dict = {}
        if fit is not None and fit.planes is not None:
            p1, p2 = fit.planes
            out["period_px"] = fit.period_px
            diag.update(peak_strength=done["lattice"].peaks.strength, fit_rms=(p1.rms, p2.rms),
                        periods_px=(p1.period, p2.period), axis_skew=fit.axis_skew)
            if sync is not None:
                out["pixel_size"] = self.target.period / fit.period_px
        if sync is not None and sync.cell is not None:
            diag.update(polarity=sync.polarity, cell=sync.cell.cell, cell_score=sync.cell.score,
                        cell_margin=sync.cell.margin)
        if codes is not None:
            diag["noise_sigma"] = codes.references["sigma"]
        if pose is not None:
            out.update(theta=pose.theta, pixel_size=pose.pixel_size, fine=pose.fine,
                       uncertainty=pose.uncertainty,
                       bits=() if codes is None else (codes.x, codes.y))
            if reason is None:
                out.update(x=pose.x, y=pose.y)
        if "profile_fit" in done:
            pf = done["profile_fit"]
            diag["profile"] = None if pf is None else {
                "bins": pf.bins, "tiles": pf.tiles, "chi2": pf.chi2, "noise": pf.noise,
                "correction_px": tuple(float(v) * fit.period_px for v in pf.correction[[0, 3]])}
        if "correction" in done:
            diag["refine_correction"] = done["correction"]
        if done.get("pose_3d") is not None:
            out.update(_pose_3d_fields(done["pose_3d"]))
            diag.update(perspective_z=done["pose_3d"].z, perspective_chi2=done["pose_3d"].chi2)
        kept = stages.Stages(**{k: v for k, v in done.items() if k != "track"}) \
            if keep_steps else None
        return Measurement(diagnostics=diag, track_state=done.get("track"), stages=kept, **out)

    def track(self, image, previous: Measurement | None) -> Measurement:
        """Measure the next frame of a stream, reusing the previous measurement.

        When ``previous`` is a valid measurement of an image of the same
        size, the peak search and the decoding are skipped: the lobes are
        filtered at the previous frame's lattice frequencies, the phases
        fitted, and the absolute position carried over by phase continuity
        (``tracked = True``).  The result is the same as :meth:`measure`
        to within 1e-4 pixel as long as the target moved by less than
        ``config.max_step`` of a period between the frames (default a
        quarter).  A larger phase step, a relative change of lattice
        frequency over :data:`TRACK_MAX_DRIFT`, a lobe that has lost most of
        its amplitude (:data:`TRACK_MIN_AMPLITUDE`), or a fit that failed
        (:attr:`IntegrityPolicy.max_fit_rms`) falls back to a full
        :meth:`measure`.

        Parameters
        ----------
        image : array_like (H, W)
            The next frame.
        previous : Measurement or None
            The measurement of the frame before (None: measure cold).

        Returns
        -------
        Measurement
            ``tracked = True`` when carried over, else that of :meth:`measure`.

        Raises
        ------
        ValueError
            If ``image`` is not a non-empty 2-D array of finite numbers.

        Notes
        -----
        Continuity cannot tell a step of ``d`` from ``d + 1`` period: the
        caller vouches that frames are close enough in time, and every frame
        measured cold re-anchors the absolute position to the code.

        With a camera (a tilted view, SPEC section 6) the previous frame's
        projective phase model is refitted on the new frame instead
        (:func:`phasepose.stages.track_projective`), with the same bounds;
        the model residual and pixel noise of the last full measurement are
        kept.  A tracked tilted view agrees with a full measurement to a
        fraction of its stated uncertainty (``docs/TILT.md``).  A periodic
        target (SPEC section 7) has no code to carry over and is always
        measured in full.

        Examples
        --------
        >>> import phasepose
        >>> target = phasepose.Target(bits=12, period=9.0)
        >>> detector = phasepose.Detector(target)
        >>> pose = phasepose.Pose(x=20013.7, y=30007.2, theta=0.41, pixel_size=9.0 / 11.0)
        >>> first = detector.measure(phasepose.render(target, pose, (512, 512)))
        >>> moved = phasepose.Pose(x=20014.2, y=30007.0, theta=0.41, pixel_size=9.0 / 11.0)
        >>> m = detector.track(phasepose.render(target, moved, (512, 512)), first)
        >>> m.tracked, round(m.x, 4), round(m.y, 4)
        (True, 20014.2, 30007.0)
        """
        return self._track(stages.as_image(image), previous)

    def _track(self, img: np.ndarray, previous: Measurement | None, *,
               spectrum: np.ndarray | None = None, freqs=None) -> Measurement:
        """:meth:`track` of a validated image; ``spectrum``: its prepared spectrum;
        ``freqs``: the lattice frequencies to filter at and to bound the drift by
        (default the previous frame's; a stream gives its last decoded frame's;
        not used with a camera, whose projective model is refitted)."""
        if self.config.camera is not None:
            return self._track_3d(img, previous, spectrum=spectrum)
        state = previous.track_state if previous is not None and previous.valid else None
        if state is None or state.shape != img.shape:
            return self._measure(img, spectrum=spectrum)
        cfg = self.config
        if spectrum is None:
            prepared, _ = phase.prepare(img)
            spectrum = phase.spectrum(prepared, workers=self.workers)
        spec = spectrum
        freqs = state.freqs if freqs is None else freqs
        lobes = [self._filters.lobe(spec, img.shape, f) for f in freqs]
        planes = phase.fit_phase_planes(lobes, model=cfg.phase_model)
        if planes is None:
            return self._measure(img, spectrum=spec)
        moved = []
        for pl, f_prev, c_prev, amp_prev in zip(planes, freqs, state.c,
                                                    state.amplitude, strict=True):
            step = math.remainder(pl.c - c_prev, 2 * math.pi)
            drift = np.linalg.norm(pl.frequency - f_prev) / np.linalg.norm(f_prev)
            if (abs(step) > 2 * math.pi * cfg.max_step or drift > TRACK_MAX_DRIFT
                    or pl.amplitude < TRACK_MIN_AMPLITUDE * amp_prev
                    or not pl.rms <= cfg.policy.max_fit_rms):
                return self._measure(img, spectrum=spec)
            moved.append(replace(pl, c=c_prev + step))
        return self._tracked(img, previous, tuple(moved))

    def _tracked(self, img: np.ndarray, previous: Measurement,
                 planes: tuple) -> Measurement:
        """The tracked measurement of ``img`` from its phase ``planes``, unwrapped along
        ``previous``'s (valid, with a planar tracking state): refined by the dot profile
        when configured, posed in ``previous``'s frame and code, with its bias correction.
        Shared by :meth:`_track` and the one-by-one path of :mod:`phasepose.stack`."""
        cfg, target, state = self.config, self.target, previous.track_state
        if cfg.profile:
            planes, _ = stages.profile_planes(img, planes, state.frame, state.offsets, target,
                                              radial=cfg.phase_model == "radial")
        pose = stages.estimate_pose(planes, state.frame, target.period, state.offsets,
                                    pixel_size_uncertainty=previous.uncertainty.pixel_size)
        if state.correction:
            pose = pose.corrected(state.correction, target.period)
        diag = {"fit_rms": (planes[0].rms, planes[1].rms), "refine_correction": state.correction}
        return Measurement(True, True, x=pose.x, y=pose.y, theta=pose.theta,
                           pixel_size=pose.pixel_size, unit=target.unit,
                           mirrored=cfg.mirrored, uncertainty=pose.uncertainty,
                           bits=previous.bits, fine=pose.fine,
                           period_px=stages.PhaseFit((), planes).period_px,
                           image_shape=img.shape, tracked=True, diagnostics=diag,
                           track_state=stages.TrackState.of(img.shape, planes, state.frame,
                                                            state.offsets, state.correction))


    def _track_3d(self, img: np.ndarray, previous: Measurement | None, *,
                  spectrum: np.ndarray | None = None) -> Measurement:
        """:meth:`track` with a camera: the projective model refitted along the previous
        frame's (:func:`phasepose.stages.track_projective`), with the bounds of
        the planes' tracking; else a full :meth:`measure`.  A periodic target
        keeps no state to track (it is measured cold, as without a camera)."""
        state = previous.track_state if previous is not None and previous.valid else None
        if not isinstance(state, stages.ProjectiveTrackState) or state.shape != img.shape:
            return self._measure(img, spectrum=spectrum)
        cfg, target = self.config, self.target
        step = stages.track_projective(img, state, cfg.camera, target, cfg.policy,
                                       cfg.max_step, TRACK_MAX_DRIFT, TRACK_MIN_AMPLITUDE,
                                       filters=self._filters, spectrum=spectrum)
        if step is None:
            return self._measure(img, spectrum=spectrum)
        fit, pose, p3 = step
        diag = {"fit_rms": tuple(pl.rms for pl in fit.planes), "perspective_z": p3.z,
                "perspective_chi2": p3.chi2}
        return Measurement(True, True, x=pose.x, y=pose.y, theta=pose.theta,
                           pixel_size=pose.pixel_size, unit=target.unit,
                           mirrored=cfg.mirrored, uncertainty=pose.uncertainty,
                           bits=previous.bits, fine=pose.fine, period_px=fit.period_px,
                           image_shape=img.shape, tracked=True, diagnostics=diag,
                           camera=cfg.camera, **_pose_3d_fields(p3),
                           track_state=stages.ProjectiveTrackState.of_pair(
                               img.shape, fit.planes, state.frame, state.offsets,
                               state.sigma_f, p3))


def _pose_3d_fields(p3) -> dict:
    """The Measurement's 6-DoF fields of a :class:`phasepose.projective.Pose3D`."""
    def vec(v):
        return tuple(float(x) for x in v)

    return dict(rvec=vec(p3.rvec), tvec=vec(p3.tvec), tilt=float(p3.tilt),
                ambiguous=bool(p3.ambiguous), rvec_alt=vec(p3.rvec_alt),
                tvec_alt=vec(p3.tvec_alt), u_rvec=vec(p3.u_rvec), u_tvec=vec(p3.u_tvec),
                u_tilt=float(p3.u_tilt))

