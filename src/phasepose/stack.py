"""Stacks and streams of frames: one call, one measurement per frame.

:func:`measure_stack` takes a 3-D array ``(frames, H, W)`` or any iterable of
2-D frames and yields one :class:`~phasepose.Measurement` per frame, in order.
With ``track=False``, frames are prepared and transformed in batches (one
``scipy.fft.rfft2`` over a 3-D batch); each frame is then measured from its
own spectrum by the detector's stages, so that every result is that of
:meth:`phasepose.Detector.measure` on the frame alone.

With ``track=True`` (continuity), a frame that follows a valid one is
measured from the last decoded frame's lattice and code by the phase-only
path of :meth:`phasepose.Detector.track` (same bounds: a phase step from the
previous frame of at most ``config.max_step`` of a period, the lattice's
frequency within ``TRACK_MAX_DRIFT`` of the decoded frame's, its amplitude
above ``TRACK_MIN_AMPLITUDE`` of the previous frame's); its lobes are
filtered at the decoded frame's lattice frequencies, so that the frames
tracked from one decoded frame share their filters, and are tracked
together: one batch of lobes, one batched least-squares fit (the same design
matrix, each frame's own weights), one batched code check and their poses in
whole arrays, with the results of tracking them one by one (to rounding;
``tests/test_stack.py``).  A tracked frame's spectrum is only computed at the
columns its lobes read (the rows' real transform, frame by frame, then the
complex transform of those columns: the whole spectrum's, bit for bit); a
frame measured in full gets its whole spectrum.
The code is read again (a full measurement) when:

* :attr:`ContinuityRule.reread_every` frames have passed since the last
  decoded one;
* the phase step is over :attr:`ContinuityRule.step_doubt` of the bound;
* the fit residual exceeds :attr:`ContinuityRule.residual_doubt` times that
  of the last decoded frame;
* the code the tracked position predicts does not agree with the image
  (:func:`code_agreement` under :attr:`ContinuityRule.min_agreement` of the
  last decoded frame's): this is what catches a jump by a whole number of
  periods, which phase continuity cannot see.

Every tracked frame has ``tracked = True`` and ``diagnostics["code_agreement"]``.
The rule and its failure modes are in ``docs/CAMPAIGNS.md`` (continuity), its
cost in ``docs/BENCHMARKS.md`` (stacks and streams).
"""

from __future__ import annotations

import math
import sys
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import scipy.fft as sfft

from . import phase, stages
from .stages import as_image

if TYPE_CHECKING:  # the detector calls this module: no import at run time
    from .detector import Detector
from .measurement import Measurement, Uncertainty
from .pose import wrap_angle

__all__ = ["ContinuityRule", "MIN_SEPARATION", "BATCH_BYTES", "measure_stack",
           "prepare_batch", "code_agreement"]


#: Least separation (:func:`code_agreement`) of a tracked frame's coding lines.
#: Measured: 0.99 to 1.0 at the right position on the slow stacks of
#: ``benchmarks/bench_stack.py`` (12-bit camera noise, 256 and 1024 pixels);
#: negative one or more lines off (``tests/test_stack.py``).
MIN_SEPARATION = 0.2


@dataclass(frozen=True)
class ContinuityRule:
    """When a stream's frame is tracked, and when its code is read again.

    Attributes
    ----------
    reread_every : int
        A full measurement (the code read) at least every this many frames.
    step_doubt : float
        A phase step over this fraction of ``config.max_step`` is a doubt:
        the frame is measured in full.  Why: a step near the bound may be one
        past it, aliased.
    residual_doubt : float
        A fit residual over this many times the last decoded frame's is a
        doubt (a lattice half lost, an occlusion coming in).
    min_agreement : float
        The coding lines the tracked position predicts must be told apart in
        the image (:func:`code_agreement`) by at least this fraction of the
        last decoded frame's separation, and by at least
        :data:`MIN_SEPARATION`, with as many coding lines in view on each axis
        as a decoding needs (the code's depth plus the policy's
        ``min_extra_bits``): the code is then checked at the tracked place
        as thoroughly as a decoding reads it.
    """

    reread_every: int = 128
    step_doubt: float = 0.6
    residual_doubt: float = 2.0
    min_agreement: float = 0.5

    def __post_init__(self):
        if isinstance(self.reread_every, bool) or not isinstance(self.reread_every, int) \
                or self.reread_every < 1:
            raise ValueError(f"reread_every must be a positive integer, got "
                             f"{self.reread_every!r}")
        for name in ("step_doubt", "min_agreement"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0 < v <= 1):
                raise ValueError(f"{name} must be in (0, 1], got {v!r}")
        if not (isinstance(self.residual_doubt, (int, float)) and self.residual_doubt >= 1):
            raise ValueError(f"residual_doubt must be at least 1, got {self.residual_doubt!r}")


def prepare_batch(frames: np.ndarray) -> np.ndarray:
    """:func:`phasepose.phase.prepare` of each frame of ``frames`` (B, H, W), as
    one float32 array; each frame's values are exactly those of its own
    :func:`~phasepose.phase.prepare`."""
    b, h, w = frames.shape
    out = np.empty((b, h, w), dtype=np.float32)
    if frames.dtype.kind not in "iu":
        frames = frames.astype(np.float32, copy=False)
    # Each frame's mean as its own prepare takes it, then one subtraction and
    # one taper for the batch.
    means = np.array([phase._image_mean(f) for f in frames], dtype=np.float32)
    np.subtract(frames, means[:, None, None], out=out, dtype=np.float32, casting="unsafe")
    phase._taper_borders(out)
    return out


def code_agreement(image: np.ndarray, m: Measurement, target, *,
                   min_lines: int = 0) -> float:
    """How well the code lines the measurement ``m`` predicts match the image.

    The image is sampled at the lattice sites (nearest pixel, turned by the
    polarity, half a period from the border) that ``m``'s planes put in view,
    and each site is given its target line indices at ``m``'s absolute
    position.  Only the coding lines (index ``3 k + 1``, drawn where bit
    ``k`` is 1) tell one place of the code from another (the other lines are
    drawn at every place, the corner dots missing at every place), so for
    each axis the mean grey level of each of its coding lines in view is
    taken, over the sites that lie on drawn lines of the other axis.  At the
    right position, the lines the code draws are all brighter than those it
    leaves out; at a wrong one, the bits predicted are those of other lines,
    and some drawn line is darker than some missing one.

    Returns the smaller over the two axes of the separation ``(min drawn -
    max missing) / (mean drawn - mean missing)`` of the line means: at most
    1 (0.99 to 1.0 measured at the right position with camera noise),
    negative when a single line contradicts the code.  NaN when ``m`` carries no tracking
    state, or an axis has fewer than ``min_lines`` coding lines in view or
    its predicted lines are all drawn or all missing.
    """
    state = m.track_state
    if state is None:
        return math.nan
    img = np.asarray(image)
    h, w = img.shape
    cu, cv = (w - 1) / 2.0, (h - 1) / 2.0
    freqs = np.array(state.freqs)                     # (2 planes, (fu, fv))
    frame = state.frame
    turns = np.array(state.c) / (2 * np.pi) - frame.shift
    # Phase (turns) of each plane at the image corners: the range of indices.
    corners = np.array([[-cu, -cv], [cu, -cv], [-cu, cv], [cu, cv]])
    span = corners @ freqs.T + turns                  # (4, 2)
    lo = np.floor(span.min(axis=0)).astype(int)
    hi = np.ceil(span.max(axis=0)).astype(int)
    n1, n2 = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1),
                         indexing="ij")
    n = np.stack([n1.ravel(), n2.ravel()])            # (2, sites)
    try:
        d = np.linalg.solve(freqs, n - turns[:, None])  # (du, dv) of each site
    except np.linalg.LinAlgError:
        return math.nan
    u, v = d[0] + cu, d[1] + cv
    margin = 0.5 * m.period_px
    inside = (u >= margin) & (u <= w - 1 - margin) & (v >= margin) & (v <= h - 1 - margin)
    n, u, v = n[:, inside], u[inside], v[inside]
    values = img[np.rint(v).astype(int), np.rint(u).astype(int)].astype(np.float64)
    values *= frame.polarity
    index = {}
    for name, ax in frame.axes():
        index[name] = frame.sign[ax] * (n[ax] - frame.corner[ax]) + 3 * state.offsets[name]
    seq = target.line_sequence
    worst = math.inf
    for name, other in (("x", "y"), ("y", "x")):
        sites = (index[name] % 3 == 1) & (index[other] % 3 != 1) \
            & (index[other] >= 0) & (index[other] < seq.size)
        idx = index[name][sites]
        if idx.size == 0:
            return math.nan
        first = int(idx.min())
        counts = np.bincount(idx - first)
        seen = counts > 0
        lines = np.flatnonzero(seen) + first
        if lines.size < max(min_lines, 2):
            return math.nan
        means = np.bincount(idx - first, weights=values[sites])[seen] / counts[seen]
        inside_code = (lines >= 0) & (lines < seq.size)
        drawn = np.zeros(lines.size, dtype=bool)
        drawn[inside_code] = seq[lines[inside_code]] == 1
        if drawn.all() or not drawn.any():
            return math.nan
        spread = means[drawn].mean() - means[~drawn].mean()
        if not spread > 0:
            return -math.inf
        worst = min(worst, float((means[drawn].min() - means[~drawn].max()) / spread))
    return worst


#: Lobe samples (both lobes) of the frames tracked together at most (lobes, fit, code
#: check), so that their arrays stay in the processor's caches: 13 frames of 256 x 256
#: pixels, 4 of 1024 x 1024.  Measured at 256 x 256: the fit costs 1.5 rfft2 a frame
#: for 16 or 32 frames at once, 2.2 for 64 and 6.2 for 128.
TRACK_SAMPLES = 1 << 15

#: Bytes of float32 frames that a batch holds when its size is not given:
#: small frames are transformed many at once (the per-call costs paid once),
#: large ones a few at a time (one 1024 x 1024 frame is 4 MiB).
BATCH_BYTES = 16 << 20


def _spectra(frames: np.ndarray, workers) -> np.ndarray:
    """The prepared spectra of ``frames`` (B, H, W): :func:`prepare_batch`, one ``rfft2``."""
    return sfft.rfft2(prepare_batch(frames), axes=(-2, -1), workers=workers)


def _batch_size(batch: int | None, shape) -> int:
    if batch is not None:
        return batch
    return max(1, min(64, BATCH_BYTES // (4 * shape[0] * shape[1])))


def _batches(frames, batch: int | None) -> Iterator[np.ndarray]:
    """Validated frames in 3-D batches of at most ``batch`` of one shape."""
    if isinstance(frames, np.ndarray) and frames.ndim == 3:
        if frames.shape[0] == 0:
            return
        batch = _batch_size(batch, frames.shape[1:])
        if frames.dtype.kind in "iu" and frames.shape[1] and frames.shape[2]:
            # Integers are always finite: the frames as they are, no copy.
            for i in range(0, frames.shape[0], batch):
                yield frames[i:i + batch]
            return
        for i in range(0, frames.shape[0], batch):
            chunk = frames[i:i + batch]
            # One frame at a time through the image checks (dtype, finite values).
            yield np.stack([as_image(f) for f in chunk])
        return
    if isinstance(frames, np.ndarray):
        raise ValueError(f"a stack must be a 3-D array (frames, height, width) or an "
                         f"iterable of 2-D frames, got an array of {frames.ndim} dimension(s)")
    if not isinstance(frames, Iterable):
        raise ValueError(f"a stack must be a 3-D array or an iterable of 2-D frames, "
                         f"got {type(frames).__name__}")
    pending: list = []
    size = None
    for f in frames:
        img = as_image(f)
        if pending and (img.shape != pending[0].shape or img.dtype != pending[0].dtype):
            yield np.stack(pending)
            pending = []
        if not pending:
            size = _batch_size(batch, img.shape)
        pending.append(img)
        if len(pending) == size:
            yield np.stack(pending)
            pending = []
    if pending:
        yield np.stack(pending)


def measure_stack(detector: "Detector", frames, *, track: bool = True, batch: int | None = None,
                  rule: ContinuityRule | None = None) -> Iterator[Measurement]:
    """Measure every frame of a stack or stream, in order.

    Parameters
    ----------
    detector : Detector
        The detector (its target and configuration).
    frames : ndarray (N, H, W) or iterable of ndarray (H, W)
        The frames.  An iterable is read lazily, ``batch`` frames at a time.
    track : bool
        Use continuity between frames (module docstring); False: every frame
        is measured on its own, as :meth:`Detector.measure` would.
    batch : int, optional
        Frames prepared, transformed and tracked together; default: as many
        as hold :data:`BATCH_BYTES` in float32 (64 frames of 256 x 256, 4 of
        1024 x 1024).  The batch's memory is a few times its frames in
        float32 (prepared frames, spectra, the lobes of the tracked frames).
    rule : ContinuityRule, optional
        When to track and when to read the code again.

    Yields
    ------
    Measurement
        One per frame; tracked frames have ``tracked = True``.

    Raises
    ------
    ValueError
        If ``frames`` is not a 3-D array or an iterable of 2-D frames, a frame
        is not a valid image, or ``batch`` is not a positive integer.
    """
    if not callable(getattr(detector, "_measure", None)):  # a Detector (no import: no cycle)
        raise ValueError(f"detector must be a phasepose.Detector, got {type(detector).__name__}")
    if batch is not None and (isinstance(batch, bool) or not isinstance(batch, int)
                              or batch < 1):
        raise ValueError(f"batch must be a positive integer, got {batch!r}")
    rule = ContinuityRule() if rule is None else rule
    if not isinstance(rule, ContinuityRule):
        raise ValueError(f"rule must be a ContinuityRule, got {type(rule).__name__}")
    stream = _Stream(detector, rule) if track else None
    for chunk in _batches(frames, batch):
        if stream is None:
            for img, spec in zip(chunk, _spectra(chunk, detector.workers), strict=True):
                yield detector._measure(img, spectrum=spec)
        else:
            # Spectra as the frames need them: the lobes' columns only for the tracked
            # ones (_Anchor.fit_frames), the whole spectrum for those measured in full.
            yield from stream.run(chunk)


class _Stream:
    """The continuity state of one stream: the last measurement and the last decoded one
    (the anchor, whose lattice frequencies the tracked frames are filtered at)."""

    #: Track the frames of a batch together (False: one by one, through
    #: ``Detector._track``: the reference the tests compare with).
    vectorised = True

    def __init__(self, detector: "Detector", rule: ContinuityRule):
        self.detector = detector
        self.rule = rule
        self.previous: Measurement | None = None
        self.anchor: _Anchor | None = None
        self.since_decoded = 0
        self.agreement = math.nan      # of the last decoded frame
        self.residual = math.nan
        self.min_lines = getattr(detector.target, "bits", 0) + detector.config.policy.min_extra_bits

    # -- the frames of a batch --------------------------------------------------------
    def run(self, imgs: np.ndarray, specs: np.ndarray | None = None) -> Iterator[Measurement]:
        """The measurements of ``imgs`` (B, H, W); ``specs``: their prepared spectra
        (None: each computed where needed, and for a tracked frame only at its lobes)."""
        i, n = 0, len(imgs)
        while i < n:
            room = self.rule.reread_every - 1 - self.since_decoded
            if self._can_track(imgs[i]) and room > 0:
                todo = min(n - i, room, self.anchor.batch)
                part = imgs[i:i + todo]
                if self.vectorised:
                    done = self._track_batch(part, None if specs is None else specs[i:i + todo])
                else:
                    done = self._track_each(part, self._spectra(part) if specs is None
                                            else specs[i:i + todo])
                for m in done:
                    self.since_decoded += 1
                    self.previous = m
                    yield m
                i += len(done)
                if len(done) == todo:
                    continue
            # The frame to read in full: due, after a doubt, or with nothing to track from.
            spec = self._spectra(imgs[i:i + 1])[0] if specs is None else specs[i]
            m = self.detector._measure(imgs[i], spectrum=spec)
            self._decoded(imgs[i], m)
            yield m
            i += 1

    def next(self, img: np.ndarray, spec: np.ndarray) -> Measurement:
        """The measurement of one more frame (its image and prepared spectrum)."""
        return next(iter(self.run(img[None], spec[None])))

    def _spectra(self, imgs: np.ndarray) -> np.ndarray:
        return _spectra(imgs, self.detector.workers)

    def _can_track(self, img) -> bool:
        prev = self.previous
        return (prev is not None and prev.valid and prev.track_state is not None
                and self.anchor is not None and prev.track_state.shape == img.shape
                and self.detector.config.camera is None)

    def _decoded(self, img, m: Measurement) -> None:
        self.previous = m
        self.since_decoded = 0
        self.anchor = None
        if m.valid:
            self.agreement = code_agreement(img, m, self.detector.target,
                                            min_lines=self.min_lines)
            self.residual = max(m.diagnostics.get("fit_rms", (math.nan,)))
            m.diagnostics["code_agreement"] = self.agreement
            if m.track_state is not None:
                self.anchor = _Anchor(self.detector, m)

    def _threshold(self) -> float:
        return max(MIN_SEPARATION, self.rule.min_agreement * self.agreement)

    def _residual_bound(self) -> float:
        # A noise-free fit's residual is tiny and varies: not under a tenth
        # of the policy's bound.
        floor = 0.1 * self.detector.config.policy.max_fit_rms
        return self.rule.residual_doubt * max(self.residual, floor)

    def _step_doubt(self, prev: Measurement, m: Measurement) -> bool:
        bound = 2 * math.pi * self.detector.config.max_step
        steps = [abs(math.remainder(c - c0, 2 * math.pi))
                 for c, c0 in zip(m.track_state.c, prev.track_state.c, strict=True)]
        return max(steps) > self.rule.step_doubt * bound

    # -- one by one (the reference) ------------------------------------------------------
    def _track_each(self, imgs, specs) -> list[Measurement]:
        """The frames tracked one after the other, up to the first that is not."""
        det, out, prev = self.detector, [], self.previous
        for img, spec in zip(imgs, specs, strict=True):
            m = det._track(img, prev, spectrum=spec, freqs=self.anchor.freqs)
            if not m.tracked:
                return out  # measured in full again by run(), which keeps it
            if self._step_doubt(prev, m) or max(m.diagnostics["fit_rms"]) > \
                    self._residual_bound():
                return out
            agreement = code_agreement(img, m, det.target, min_lines=self.min_lines)
            m.diagnostics["code_agreement"] = agreement
            if not agreement >= self._threshold():
                return out
            out.append(m)
            prev = m
        return out

    # -- together ----------------------------------------------------------------------
    def _track_batch(self, imgs, specs) -> list[Measurement]:
        """:meth:`_track_each`, the lobes, fits and code checks of the frames at once."""
        det, anchor, cfg = self.detector, self.anchor, self.detector.config
        fit = anchor.fit_frames(imgs, cfg.phase_model, det.workers) if specs is None \
            else anchor.fit(specs, cfg.phase_model)
        bound = 2 * math.pi * cfg.max_step
        doubt = self.rule.step_doubt * bound
        res_bound = self._residual_bound()
        max_drift, min_amplitude = _track_bounds()
        f_anchor = np.array(anchor.freqs)
        # Each frame's phase step from the frame before (the first: from the previous
        # measurement), and its phases unwrapped by them, frame after frame.
        raw = np.concatenate([np.array(self.previous.track_state.c)[None], fit.c])
        steps = np.remainder(np.diff(raw, axis=0) + np.pi, 2 * np.pi) - np.pi
        cs = raw[0] + np.cumsum(steps, axis=0)
        amps = np.concatenate([np.array(self.previous.track_state.amplitude)[None],
                               fit.amplitude])
        drift = np.linalg.norm(fit.grad / (2 * np.pi) - f_anchor, axis=2) \
            / np.linalg.norm(f_anchor, axis=1)
        with np.errstate(invalid="ignore"):
            # Detector.track's bounds, then the doubts (a step near the bound, a residual).
            stop = (~fit.ok | np.any(np.abs(steps) > bound, axis=1)
                    | np.any(drift > max_drift, axis=1)
                    | np.any(amps[1:] < min_amplitude * amps[:-1], axis=1)
                    | ~np.all(fit.rms <= cfg.policy.max_fit_rms, axis=1)
                    | (np.max(np.abs(steps), axis=1) > doubt)
                    | (np.max(fit.rms, axis=1) > res_bound))
        n = int(np.argmax(stop)) if stop.any() else len(imgs)
        if n == 0:
            return []
        period_px = fit.period_px[:n]
        agreement = _agreements(imgs[:n], fit.grad[:n] / (2 * np.pi), cs[:n], anchor.state,
                                det.target, period_px, self.min_lines)
        threshold = self._threshold()
        passed = ~(agreement >= threshold)
        n = int(np.argmax(passed)) if passed.any() else n
        if n == 0:
            return []
        if det.config.profile:  # each frame's planes refined on its image: one by one
            out = []
            for j in range(n):
                m = anchor.measurement(det, self.previous if j == 0 else out[-1], fit, j,
                                       cs[j], imgs[j])
                m.diagnostics["code_agreement"] = float(agreement[j])
                out.append(m)
            return out
        return anchor.measurements(det, self.previous, fit, n, cs, imgs.shape[1:], agreement)


def _track_bounds() -> tuple[float, float]:
    """``TRACK_MAX_DRIFT`` and ``TRACK_MIN_AMPLITUDE`` of :mod:`phasepose.detector`, read
    without importing it (it imports this module; it is loaded: a detector exists)."""
    mod = sys.modules[f"{__package__}.detector"]
    return mod.TRACK_MAX_DRIFT, mod.TRACK_MIN_AMPLITUDE


class _Anchor:
    """The last decoded frame of a stream, as its tracked frames use it: its lattice
    frequencies, and the lobe filters there (bins, weights and carriers, the same for
    every frame tracked from it), its axis frame, code offsets and bias correction."""

    def __init__(self, detector: "Detector", m: Measurement):
        self.state = state = m.track_state
        self.freqs = state.freqs
        self.pixel_size_uncertainty = m.uncertainty.pixel_size
        self.bits = m.bits
        h, w = self.shape = state.shape
        filters = detector._filters
        self.lobes = []
        for f in state.freqs:
            box = phase.lobe_box((h, w), f, filters.bandwidth * math.hypot(*f) / 3.0)
            self.lobes.append(_LobeFilter(box, filters.dot_fraction))
        samples = sum(lf.mu * lf.mv for lf in self.lobes)
        #: Frames tracked together (:data:`TRACK_SAMPLES`).
        self.batch = max(4, TRACK_SAMPLES // samples)
        #: The spectrum's columns that the lobes read (sorted), and where each column
        #: is among them (-1: not read).
        self.columns = np.unique(np.concatenate([lf.columns() for lf in self.lobes]))
        self.where = np.full(w // 2 + 1, -1)
        self.where[self.columns] = np.arange(self.columns.size)

    def fit(self, specs: np.ndarray, model: str) -> "_BatchFit":
        return _fit_batch([lf.fields(specs) for lf in self.lobes], self.lobes, self.shape,
                          model)

    def fit_frames(self, imgs: np.ndarray, model: str, workers=None) -> "_BatchFit":
        """:meth:`fit` of frames ``imgs``, their spectra computed at the lobes' columns
        only: ``rfft2`` is a real transform of the rows, then a complex one of each
        column, so the columns kept are those of the whole spectrum, bit for bit."""
        # Frame by frame, the rows' transform in the caches (measured at 256 x 256: 1.5
        # rfft2 a frame, against 2.8 to 5 for the rows of 13 frames at once).
        h, w = self.shape
        cols = np.empty((len(imgs), h, self.columns.size), dtype=np.complex64)
        for j in range(len(imgs)):
            rows = sfft.rfft(prepare_batch(imgs[j:j + 1])[0], axis=-1, workers=workers)
            cols[j] = rows[:, self.columns]
        cols = sfft.fft(cols, axis=-2, workers=workers, overwrite_x=True)
        return _fit_batch([lf.fields(cols, self.where) for lf in self.lobes], self.lobes,
                          self.shape, model)

    def measurements(self, det: "Detector", prev: Measurement, fit: "_BatchFit", n: int,
                     cs: np.ndarray, shape, agreement: np.ndarray) -> list[Measurement]:
        """:meth:`measurement` of the first ``n`` frames of ``fit`` (no profile fit),
        their poses computed in whole arrays (:func:`phasepose.stages.estimate_pose`
        and the bias correction of each, to rounding)."""
        cfg, target, state = det.config, det.target, self.state
        frame, offsets, corr = state.frame, state.offsets, state.correction
        period = target.period
        g = fit.mean_gradients()[:n]                               # (n, 2, 2)
        ax_x, ax_y = frame.x_axis, frame.y_axis
        dx = frame.sign[ax_x] * g[:, ax_x]
        dy = frame.sign[ax_y] * g[:, ax_y]
        theta_x = np.arctan2(dx[:, 1], dx[:, 0])
        turn = math.pi / 2 if frame.mirrored else -math.pi / 2
        theta_y = np.arctan2(dy[:, 1], dy[:, 0]) + turn
        theta = wrap_angle(theta_x + 0.5 * wrap_angle(theta_y - theta_x))
        period_px = np.pi / np.linalg.norm(dx, axis=1) + np.pi / np.linalg.norm(dy, axis=1)
        pixel_size = period / period_px
        cov = fit.cov[:n]
        c = cs[:n]
        pos, unc = {}, {}
        for name, ax in frame.axes():
            t_centre = frame.sign[ax] * (c[:, ax] / (2 * np.pi) - frame.shift - frame.corner[ax])
            off = offsets.get(name)
            pos[name] = np.full(n, math.nan) if off is None else period * (t_centre + 3 * off)
            unc[name] = period / (2 * np.pi) * np.sqrt(np.maximum(cov[:, ax, 2, 2], 0.0))
        # stages._theta_uncertainty, of each frame
        a, b = fit.coef[:n, :, 0], fit.coef[:n, :, 1]                  # (n, 2)
        g2 = a * a + b * b
        ja, jb = -b / g2, a / g2
        var = (ja * (cov[:, :, 0, 0] * ja + cov[:, :, 0, 1] * jb)
               + jb * (cov[:, :, 1, 0] * ja + cov[:, :, 1, 1] * jb))
        u_theta = 0.5 * np.sqrt(var.sum(axis=1))
        x, y = pos["x"], pos["y"]
        if corr:
            x, y = x - corr["x"], y - corr["y"]
            pixel_size = pixel_size - corr["pixel_size"]
            theta = wrap_angle(theta - corr["theta"])
            fine_x, fine_y = x % (3 * period), y % (3 * period)
        else:
            fine_x = period * ((frame.sign[ax_x] * (c[:, ax_x] / (2 * np.pi) - frame.shift
                                                    - frame.corner[ax_x])) % 3.0)
            fine_y = period * ((frame.sign[ax_y] * (c[:, ax_y] / (2 * np.pi) - frame.shift
                                                    - frame.corner[ax_y])) % 3.0)
        u_pixel = prev.uncertainty.pixel_size
        freqs = fit.coef[:n, :, :2] / (2 * np.pi)
        rows = zip(x.tolist(), y.tolist(), theta.tolist(), pixel_size.tolist(),
                   fine_x.tolist(), fine_y.tolist(), unc["x"].tolist(), unc["y"].tolist(),
                   u_theta.tolist(), fit.period_px[:n].tolist(), c.tolist(),
                   fit.rms[:n].tolist(), fit.amplitude[:n].tolist(),
                   np.asarray(agreement[:n], dtype=float).tolist(), strict=True)
        unit, mirrored, bits = target.unit, cfg.mirrored, prev.bits
        out = []
        for j, (xj, yj, tj, pj, fxj, fyj, uxj, uyj, utj, ppj, cj, rmsj, ampj, agj) \
                in enumerate(rows):
            ts = stages.TrackState(shape, (freqs[j, 0], freqs[j, 1]), tuple(cj), frame,
                                   offsets, corr, tuple(ampj))
            out.append(Measurement(
                True, True, x=xj, y=yj, theta=tj, pixel_size=pj, unit=unit,
                mirrored=mirrored,
                uncertainty=Uncertainty(x=uxj, y=uyj, theta=utj, pixel_size=u_pixel),
                bits=bits, fine=(fxj, fyj), period_px=ppj, image_shape=shape, tracked=True,
                diagnostics={"fit_rms": tuple(rmsj), "refine_correction": corr,
                             "code_agreement": agj},
                track_state=ts))
        return out

    def measurement(self, det: "Detector", prev: Measurement, fit: "_BatchFit", j: int,
                    c, img) -> Measurement:
        """The tracked measurement of frame ``j`` of ``fit``, its phases unwrapped to ``c``
        (:meth:`Detector._tracked`, as one-by-one tracking makes it)."""
        planes = tuple(fit.plane(j, ax, float(c[ax])) for ax in range(2))
        return det._tracked(img, prev, planes)


class _LobeFilter:
    """:func:`phasepose.phase.lobe_from_values` for a batch of spectra at one box."""

    def __init__(self, box, dot_fraction):
        h, w = box.shape
        sigma_f, us, vs = box.sigma_f, box.us, box.vs
        self.box, self.h, self.w = box, h, w
        self.mu, self.mv = sfft.next_fast_len(us.size), sfft.next_fast_len(vs.size)
        self.weights = phase._box_weights(box, dot_fraction)  # lobe_from_values' own
        self.rows = ((vs - box.kv0) % self.mv)[:, None]
        self.cols = ((us - box.ku0) % self.mu)[None, :]
        self.u_grid = np.arange(self.mu) * (w / self.mu)
        self.v_grid = np.arange(self.mv) * (h / self.mv)
        self.ku, self.kv, self.sigma_f = box.ku0, box.kv0, sigma_f
        self._designs: dict = {}

    def design(self, grid_shape, model: str) -> dict:
        """What the fit of lobes of this filter shares (:func:`_fit_batch`), computed once:
        the grids (every other sample when ``grid_shape`` is half the lobe's), the
        carriers, the design rows shared by every frame and their products, the radial
        term's ``rho``."""
        key = (tuple(grid_shape), model)
        if key not in self._designs:
            h, w = self.h, self.w
            u_grid, v_grid = self.u_grid, self.v_grid
            if tuple(grid_shape) != (v_grid.size, u_grid.size):
                u_grid, v_grid = u_grid[::2], v_grid[::2]
            cu, cv = (w - 1) / 2.0, (h - 1) / 2.0
            su, sv = w / 2.0, h / 2.0
            du = np.tile(u_grid - cu, v_grid.size)
            dv = np.repeat(v_grid - cv, u_grid.size)
            n_free = 10 if model == "cubic" else 3
            basis = np.empty((n_free, du.size))  # the rows shared by every frame
            basis[0], basis[1], basis[2] = du, dv, 1.0
            if model == "cubic":
                x, y = du / su, dv / sv
                for row, (i, j) in enumerate(phase._HIGHER_TERMS, start=3):
                    basis[row] = x**i * y**j
            products = (basis[:, None, :] * basis[None, :, :]).reshape(n_free * n_free, -1).T
            self._designs[key] = dict(
                u_grid=u_grid, v_grid=v_grid, basis=basis, products=products.copy(),
                rho=(du * du + dv * dv) / (su * su + sv * sv),
                carrier_v=np.exp(2j * np.pi * self.kv * v_grid / h),
                carrier_u=np.exp(2j * np.pi * self.ku * u_grid / w))
        return self._designs[key]

    def columns(self) -> np.ndarray:
        """The columns of the half spectrum that :meth:`values` reads."""
        us, w = self.box.us, self.w
        if us[0] >= 0 and us[-1] <= w // 2:
            return np.arange(us[0], us[-1] + 1)
        cu = np.unique(np.abs(us))
        return cu[cu <= w // 2]

    def values(self, specs: np.ndarray, where: np.ndarray | None = None) -> np.ndarray:
        """The spectra at the box's bins (complex128), as ``phase._box_values``.

        ``where``: ``specs`` holds only some columns of the half spectrum, column
        ``u`` at ``where[u]`` (:meth:`_Anchor.fit_frames`)."""
        box, h, half = self.box, self.h, self.w // 2 + 1
        us, vs = box.us, box.vs
        rows = vs % h
        if us[0] >= 0 and us[-1] < half:
            u0 = us[0] if where is None else where[us[0]]
            return specs[:, rows, u0:u0 + us.size].astype(np.complex128)
        uu, vv = np.meshgrid(us, vs)
        neg = uu < 0
        cu = np.where(neg, -uu, uu)
        cv = np.where(neg, -vv, vv)
        ok = cu < half
        vals = np.zeros((len(specs), *uu.shape), dtype=np.complex128)
        src = specs[:, cv[ok] % h, cu[ok] if where is None else where[cu[ok]]]
        vals[:, ok] = np.where(neg[ok], np.conj(src), src)
        return vals

    def fields(self, specs: np.ndarray, where: np.ndarray | None = None) -> np.ndarray:
        """The lobes' fields (B, mv, mu), as ``phase.lobe_from_values`` gives each
        (``where``: :meth:`values`)."""
        vals = self.values(specs, where) * self.weights
        grid = np.zeros((len(specs), self.mv, self.mu), dtype=np.complex128)
        grid[:, self.rows, self.cols] = vals
        return sfft.ifft2(grid, axes=(-2, -1)) * (self.mu * self.mv / (self.w * self.h))


@dataclass
class _BatchFit:
    """The phase planes of a batch of frames (``phase.fit_phase_planes`` of each)."""

    ok: np.ndarray          # (B,) the fit succeeded
    coef: np.ndarray        # (B, 2, n_free): a, b, c, higher terms
    k: np.ndarray           # (B,) the shared radial term
    cov: np.ndarray         # (B, 2, 3, 3)
    rms: np.ndarray         # (B, 2)
    amplitude: np.ndarray   # (B, 2)
    samples: np.ndarray     # (B, 2)
    radial: bool
    half_size: tuple

    @property
    def c(self) -> np.ndarray:
        return self.coef[:, :, 2]

    @property
    def grad(self) -> np.ndarray:
        """(B, 2 planes, (a, b)) rad / pixel."""
        return self.coef[:, :, :2]

    def mean_gradients(self) -> np.ndarray:
        """(B, 2 planes, 2): :meth:`phasepose.phase.PhasePlane.mean_gradient` of each
        frame's planes (the central half), in whole arrays."""
        g = self.coef[:, :, :2].copy()
        su, sv = self.half_size
        mom2 = 0.5**2 / 3  # the mean of t^2 over [-1/2, 1/2]
        if self.radial:
            r2 = su * su + sv * sv
            mu2, mv2 = mom2 * su * su, mom2 * sv * sv
            kk = self.k[:, None]
            g[:, :, 0] += kk * self.coef[:, :, 0] * ((3 * mu2 + mv2) / r2)
            g[:, :, 1] += kk * self.coef[:, :, 1] * ((mu2 + 3 * mv2) / r2)
        higher = self.coef[:, :, 3:]
        if higher.shape[2]:
            def mom(k):
                return 0.0 if k % 2 else 0.5**k / (k + 1)
            for col, (i, j) in enumerate(phase._HIGHER_TERMS):
                if i:
                    g[:, :, 0] += higher[:, :, col] * (i * mom(i - 1) * mom(j) / su)
                if j:
                    g[:, :, 1] += higher[:, :, col] * (j * mom(i) * mom(j - 1) / sv)
        return g

    @property
    def period_px(self) -> np.ndarray:
        """:attr:`phasepose.stages.PhaseFit.period_px` of each frame, for planes: the
        mean gradient of a radial model is the planes' over the central half."""
        out = (np.pi / np.linalg.norm(self.mean_gradients(), axis=2)).sum(axis=1)
        return np.where(self.ok, out, math.nan)

    def plane(self, j: int, ax: int, c: float) -> phase.PhasePlane:
        co = self.coef[j, ax]
        return phase.PhasePlane(float(co[0]), float(co[1]), c, self.cov[j, ax],
                                float(self.rms[j, ax]), float(self.amplitude[j, ax]),
                                int(self.samples[j, ax]),
                                radial=float(self.k[j]) if self.radial else 0.0,
                                higher=tuple(float(v) for v in co[3:]),
                                half_size=self.half_size)


def _masked_medians(values: np.ndarray, used: np.ndarray) -> np.ndarray:
    """The median (as ``np.median``) of each row's ``values`` where ``used``; 0 where none."""
    if used.all():  # one partition about the two middle elements, not a sort
        m = values.shape[1]
        part = np.partition(values, [(m - 1) // 2, m // 2], axis=1)
        return 0.5 * (part[:, (m - 1) // 2] + part[:, m // 2])
    n = used.sum(axis=1)
    s = np.sort(np.where(used, values, np.inf), axis=1)
    half = n // 2
    rows = np.arange(len(values))
    hi = s[rows, np.minimum(half, values.shape[1] - 1)]
    lo = s[rows, np.maximum(half - 1, 0)]
    med = np.where(n % 2 == 1, hi, 0.5 * (lo + hi))
    return np.where(n > 0, med, 0.0)


def _fit_batch(fields, lobes, shape, model: str, iterations: int = 3) -> _BatchFit:
    """:func:`phasepose.phase.fit_phase_planes` of each frame of a batch, at once.

    ``fields``: the two lobes' fields, (B, mv, mu) each, on the grids of
    ``lobes``.  The design matrix (the coarse grid's offsets, and their
    products for the normal equations) is the same for every frame: each
    sum of the fit is one matrix product over the batch.  The weights, the
    robust reweighting and the radial column are each frame's, so that each
    frame's planes are those of its own fit (to rounding).  See that function
    for the model and the weights.
    """
    if model not in phase.PHASE_MODELS:
        raise ValueError(f"phase model must be one of {phase.PHASE_MODELS}, got {model!r}")
    h, w = shape
    cu, cv = (w - 1) / 2.0, (h - 1) / 2.0
    su, sv = w / 2.0, h / 2.0
    n_free = 10 if model == "cubic" else 3
    radial = model == "radial"
    n_cols = n_free + radial
    b_count = fields[0].shape[0]
    ok = np.ones(b_count, dtype=bool)
    axes = []
    for field, lf in zip(fields, lobes, strict=True):
        if min(field.shape[1:]) >= 2 * phase.MIN_FIT_SIDE:
            field = field[:, ::2, ::2]
        design = lf.design(field.shape[1:], model)
        u_grid, v_grid, basis = design["u_grid"], design["v_grid"], design["basis"]
        z = field * design["carrier_v"][:, None] * design["carrier_u"][None, :]
        fm = np.abs(z)  # |field|, to rounding
        mag = fm.reshape(b_count, -1)
        ok &= np.isfinite(mag).all(axis=1) & (mag.sum(axis=1) > 0)
        # phase.start_gradient, of each frame
        sum_u = np.sum(field[:, :, 1:] * np.conj(field[:, :, :-1])
                       * np.sqrt(fm[:, :, 1:] * fm[:, :, :-1]), axis=(1, 2))
        sum_v = np.sum(field[:, 1:, :] * np.conj(field[:, :-1, :])
                       * np.sqrt(fm[:, 1:, :] * fm[:, :-1, :]), axis=(1, 2))
        a = np.full(b_count, 2 * np.pi * lf.ku / w)
        b = np.full(b_count, 2 * np.pi * lf.kv / h)
        if u_grid.size > 1:
            a += np.where(np.abs(sum_u) > 0, np.angle(sum_u), 0.0) / (u_grid[1] - u_grid[0])
        if v_grid.size > 1:
            b += np.where(np.abs(sum_v) > 0, np.angle(sum_v), 0.0) / (v_grid[1] - v_grid[0])
        # The phase at the centre, demodulated by the start gradient: separable sums.
        # (one matrix product per frame, then a dot: no contraction path to plan)
        along_u = np.matmul(z * fm, np.exp(-1j * a[:, None] * (u_grid - cu)[None, :])[:, :, None])
        c = np.angle(np.einsum("bv,bv->b", along_u[:, :, 0],
                               np.exp(-1j * b[:, None] * (v_grid - cv)[None, :])))
        coef = np.zeros((b_count, n_free))
        coef[:, 0], coef[:, 1], coef[:, 2] = a, b, c
        axes.append(dict(mag=mag, mag2=mag * mag, basis=basis, products=design["products"],
                         coef=coef, robust=np.ones_like(mag),
                         angle=np.angle(z).reshape(b_count, -1),
                         rho=design["rho"], lf=lf, grid=(u_grid.size, v_grid.size)))
    k = np.zeros(b_count)

    def radial_row(ax):
        return (ax["coef"][:, :2] @ ax["basis"][:2]) * ax["rho"]

    def residual(ax, rad):
        res = ax["angle"] - ax["coef"] @ ax["basis"]
        if radial:
            res -= k[:, None] * rad
        res -= (2 * np.pi) * np.rint(res * (0.5 / np.pi))
        return res

    def normal_equations(ax, wt, res, rad):
        """Each frame's ``basis wt basis^T`` and ``basis wt res``, radial column last."""
        nn = np.empty((b_count, n_cols, n_cols))
        nn[:, :n_free, :n_free] = (wt @ ax["products"]).reshape(b_count, n_free, n_free)
        nr = np.empty((b_count, n_cols))
        nr[:, :n_free] = (wt * res) @ ax["basis"].T
        if radial:
            wr = wt * rad
            nn[:, :n_free, -1] = nn[:, -1, :n_free] = wr @ ax["basis"].T
            nn[:, -1, -1] = np.einsum("bn,bn->b", wr, rad)
            nr[:, -1] = np.einsum("bn,bn->b", wr, res)
        return nn, nr

    size = 2 * n_free + radial
    for it in range(iterations):
        normal = np.zeros((b_count, size, size))
        rhs = np.zeros((b_count, size))
        for i, ax in enumerate(axes):
            rad = radial_row(ax) if radial else None
            res = residual(ax, rad)
            if it > 0:
                scaled = res * ax["mag"]
                scale = 1.4826 * _masked_medians(np.abs(scaled), ax["robust"] > 0)
                pos = scale > 0
                xr = scaled * (1.0 / (4.685 * np.where(pos, scale, 1.0)))[:, None]
                ax["robust"] = np.where(pos[:, None],
                                        np.where(np.abs(xr) < 1, (1 - xr**2) ** 2, 0.0),
                                        ax["robust"])
            nn, nr = normal_equations(ax, ax["mag2"] * ax["robust"], res, rad)
            sl = slice(i * n_free, (i + 1) * n_free)
            normal[:, sl, sl] += nn[:, :n_free, :n_free]
            rhs[:, sl] += nr[:, :n_free]
            if radial:
                normal[:, sl, -1] += nn[:, :n_free, -1]
                normal[:, -1, sl] += nn[:, -1, :n_free]
                normal[:, -1, -1] += nn[:, -1, -1]
                rhs[:, -1] += nr[:, -1]
        scale = np.sqrt(np.maximum(np.diagonal(normal, axis1=1, axis2=2), 1e-300))
        sol = _solve(normal / (scale[:, :, None] * scale[:, None, :]), rhs / scale, ok) / scale
        for i, ax in enumerate(axes):
            ax["coef"] += sol[:, i * n_free:(i + 1) * n_free]
        if radial:
            k = k + sol[:, -1]

    cov = np.zeros((b_count, 2, 3, 3))
    rms, amp, samples = (np.zeros((b_count, 2)) for _ in range(3))
    for i, ax in enumerate(axes):
        rad = radial_row(ax) if radial else None
        res = residual(ax, rad)
        wt = ax["mag2"] * ax["robust"]
        sw = wt.sum(axis=1)
        ok &= sw > 0
        sw = np.where(sw > 0, sw, 1.0)
        normal, _ = normal_equations(ax, wt, res, rad)
        n_used = np.count_nonzero(wt > 1e-12 * wt.max(axis=1, keepdims=True), axis=1)
        dof = np.maximum(n_used - n_cols, 1)
        wres2 = np.einsum("bn,bn->b", wt, res * res)
        s2 = wres2 / dof
        lf = ax["lf"]
        sigma_x = 1.0 / (2 * np.pi * lf.sigma_f)
        nu, nv = ax["grid"]
        cell = (w / nu) * (h / nv)
        inflation = max(1.0, 4 * np.pi * sigma_x**2 / cell)
        cov[:, i] = _inverse(normal, ok)[:, :3, :3] * (s2 * inflation)[:, None, None]
        rms[:, i] = np.sqrt(wres2 / sw)
        amp[:, i] = np.einsum("bn,bn->b", wt, ax["mag"]) / sw
        samples[:, i] = n_used
    coef = np.stack([ax["coef"] for ax in axes], axis=1)
    ok &= np.isfinite(coef).all(axis=(1, 2))
    return _BatchFit(ok, coef, k, cov, rms, amp, samples, radial, (su, sv))


def _solve(a: np.ndarray, b: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """Batched ``solve``; a frame whose system is singular is marked not ``ok``."""
    try:
        return np.linalg.solve(a, b[:, :, None])[:, :, 0]
    except np.linalg.LinAlgError:
        out = np.zeros_like(b)
        for j in range(len(a)):
            try:
                out[j] = np.linalg.solve(a[j], b[j])
            except np.linalg.LinAlgError:
                ok[j] = False
        return out


def _inverse(a: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """Batched ``inv``; a frame whose matrix is singular is marked not ``ok``."""
    try:
        return np.linalg.inv(a)
    except np.linalg.LinAlgError:
        out = np.zeros_like(a)
        for j in range(len(a)):
            try:
                out[j] = np.linalg.inv(a[j])
            except np.linalg.LinAlgError:
                ok[j] = False
        return out


def _agreements(imgs, freqs, cs, state, target, period_px, min_lines) -> np.ndarray:
    """:func:`code_agreement` of each frame of a batch tracked from one decoded frame.

    ``freqs`` (B, 2, 2) and ``cs`` (B, 2): each frame's plane frequencies and
    unwrapped phases; ``state``: the anchor's tracking state (axis frame and
    code offsets, the same for all).  The sites are those of a grid of
    lattice indices covering every frame; each frame keeps those in its view.
    """
    b_count, h, w = imgs.shape
    cu, cv = (w - 1) / 2.0, (h - 1) / 2.0
    frame = state.frame
    turns = cs / (2 * np.pi) - frame.shift                         # (B, 2)
    corners = np.array([[-cu, -cv], [cu, -cv], [-cu, cv], [cu, cv]])
    span = np.einsum("cj,bpj->bcp", corners, freqs) + turns[:, None, :]  # (B, 4, 2)
    lo = np.floor(span.min(axis=(0, 1))).astype(int)
    hi = np.ceil(span.max(axis=(0, 1))).astype(int)
    n1, n2 = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1),
                         indexing="ij")
    ni = np.stack([n1.ravel(), n2.ravel()])                        # (2, S)
    index = {}
    for name, ax in frame.axes():
        index[name] = frame.sign[ax] * (ni[ax] - frame.corner[ax]) + 3 * state.offsets[name]
    seq = target.line_sequence
    # The sites on a coding line of one axis and a drawn line of the other: only those
    # are read.
    wanted = {name: (index[name] % 3 == 1) & (index[other] % 3 != 1)
              & (index[other] >= 0) & (index[other] < seq.size)
              for name, other in (("x", "y"), ("y", "x"))}
    read = wanted["x"] | wanted["y"]
    n = ni[:, read].astype(float)
    index = {name: idx[read] for name, idx in index.items()}
    wanted = {name: sel[read] for name, sel in wanted.items()}
    # (du, dv) of each site: the planes' 2 x 2 systems solved by their inverses.
    det = freqs[:, 0, 0] * freqs[:, 1, 1] - freqs[:, 0, 1] * freqs[:, 1, 0]
    if not np.all(np.abs(det) > 0):
        return np.full(b_count, math.nan)
    r1 = n[0][None, :] - turns[:, 0, None]
    r2 = n[1][None, :] - turns[:, 1, None]
    u = (freqs[:, 1, 1, None] * r1 - freqs[:, 0, 1, None] * r2) / det[:, None] + cu
    v = (freqs[:, 0, 0, None] * r2 - freqs[:, 1, 0, None] * r1) / det[:, None] + cv
    margin = 0.5 * np.asarray(period_px)[:, None]
    inside = (u >= margin) & (u <= w - 1 - margin) & (v >= margin) & (v <= h - 1 - margin)
    ui = np.where(inside, np.rint(u), 0).astype(int)
    vi = np.where(inside, np.rint(v), 0).astype(int)
    values = imgs[np.arange(b_count)[:, None], vi, ui].astype(np.float64) * frame.polarity
    worst = np.full(b_count, math.inf)
    for name in ("x", "y"):
        sites = wanted[name]
        idx = index[name][sites]
        if idx.size == 0:
            return np.full(b_count, math.nan)
        first = int(idx.min())
        n_lines = int(idx.max()) - first + 1
        keep = inside[:, sites]                                   # (B, s)
        flat = (np.arange(b_count)[:, None] * n_lines + (idx - first)[None, :])[keep]
        counts = np.bincount(flat, minlength=b_count * n_lines).reshape(b_count, n_lines)
        sums = np.bincount(flat, weights=values[:, sites][keep],
                           minlength=b_count * n_lines).reshape(b_count, n_lines)
        seen = counts > 0
        lines = np.arange(n_lines) + first
        in_code = (lines >= 0) & (lines < seq.size)
        drawn = np.zeros(n_lines, dtype=bool)
        drawn[in_code] = seq[lines[in_code]] == 1
        means = sums / np.maximum(counts, 1)
        d_seen, m_seen = seen & drawn, seen & ~drawn
        n_d, n_m = d_seen.sum(axis=1), m_seen.sum(axis=1)
        enough = (seen.sum(axis=1) >= max(min_lines, 2)) & (n_d > 0) & (n_m > 0)
        spread = (np.where(d_seen, means, 0).sum(axis=1) / np.maximum(n_d, 1)
                  - np.where(m_seen, means, 0).sum(axis=1) / np.maximum(n_m, 1))
        sep = ((np.where(d_seen, means, np.inf).min(axis=1)
                - np.where(m_seen, means, -np.inf).max(axis=1))
               / np.where(spread > 0, spread, 1.0))
        sep = np.where(spread > 0, sep, -math.inf)
        worst = np.where(enough, np.minimum(worst, sep), math.nan)
    return worst
