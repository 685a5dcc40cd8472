"""Stacks and streams of frames: one call, one measurement per frame.

:func:`measure_stack` takes a 3-D array ``(frames, H, W)`` or any iterable of
2-D frames and yields one :class:`~phasepose.Measurement` per frame, in order.
Frames are prepared and transformed in batches (one ``scipy.fft.rfft2`` over
a 3-D batch); each frame is then measured from its own spectrum by the
detector's stages, so that with ``track=False`` every result is that of
:meth:`phasepose.Detector.measure` on the frame alone.

With ``track=True`` (continuity), a frame that follows a valid one is
measured from the previous frame's lattice and code by the phase-only path
of :meth:`phasepose.Detector.track` (same bounds: a phase step of at most
``config.max_step`` of a period, the lattice's frequency within
``TRACK_MAX_DRIFT``, its amplitude above ``TRACK_MIN_AMPLITUDE``), and the
code is read again (a full measurement) when:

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
The rule and its failure modes are in ``docs/BENCHMARKS.md``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import scipy.fft as sfft

from . import phase
from .stages import as_image

if TYPE_CHECKING:  # the detector calls this module: no import at run time
    from .detector import Detector
from .measurement import Measurement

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

    reread_every: int = 16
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
    for i in range(b):
        img = frames[i]
        if img.dtype.kind not in "iu":
            img = img.astype(np.float32, copy=False)
        mean = float(img.mean(dtype=np.float32))
        np.subtract(img, np.float32(mean), out=out[i], dtype=np.float32, casting="unsafe")
    tv, tu = phase._taper(h, phase.TAPER), phase._taper(w, phase.TAPER)
    mv, mu = max(1, int(round(phase.TAPER * h))), max(1, int(round(phase.TAPER * w)))
    out[:, :mv] *= tv[:mv, None]
    out[:, h - mv:] *= tv[h - mv:, None]
    out[:, :, :mu] *= tu[None, :mu]
    out[:, :, w - mu:] *= tu[None, w - mu:]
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


#: Bytes of float32 frames that a batch holds when its size is not given:
#: small frames are transformed many at once (the per-call costs paid once),
#: large ones a few at a time (one 1024 x 1024 frame is 4 MiB).
BATCH_BYTES = 16 << 20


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
        Frames prepared and transformed together; default: as many as hold
        :data:`BATCH_BYTES` in float32 (64 frames of 256 x 256, 4 of 1024 x
        1024).  The batch's memory is about twice its frames in float32
        (prepared frames and spectra).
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
        spectra = sfft.rfft2(prepare_batch(chunk), axes=(-2, -1), workers=detector.workers)
        for img, spec in zip(chunk, spectra, strict=True):
            if stream is None:
                yield detector._measure(img, spectrum=spec)
            else:
                yield stream.next(img, spec)


class _Stream:
    """The continuity state of one stream: the last measurement and the last decoded one."""

    def __init__(self, detector: "Detector", rule: ContinuityRule):
        self.detector = detector
        self.rule = rule
        self.previous: Measurement | None = None
        self.since_decoded = 0
        self.agreement = math.nan      # of the last decoded frame
        self.residual = math.nan
        self.min_lines = detector.target.bits + detector.config.policy.min_extra_bits

    def next(self, img: np.ndarray, spec: np.ndarray) -> Measurement:
        det, rule = self.detector, self.rule
        prev = self.previous
        m = None
        if prev is not None and prev.valid and self.since_decoded + 1 < rule.reread_every:
            m = det._track(img, prev, spectrum=spec)
            if m.tracked and self._doubt(img, prev, m):
                m = None
            elif not m.tracked:
                self._decoded(img, m)
                return m
        if m is None:
            m = det._measure(img, spectrum=spec)
            self._decoded(img, m)
            return m
        self.since_decoded += 1
        self.previous = m
        return m

    def _decoded(self, img, m: Measurement) -> None:
        self.previous = m
        self.since_decoded = 0
        if m.valid:
            self.agreement = code_agreement(img, m, self.detector.target,
                                            min_lines=self.min_lines)
            self.residual = max(m.diagnostics.get("fit_rms", (math.nan,)))
            m.diagnostics["code_agreement"] = self.agreement

    def _doubt(self, img, prev: Measurement, m: Measurement) -> bool:
        """Whether the tracked ``m`` must be measured in full (module docstring)."""
        bound = 2 * math.pi * self.detector.config.max_step
        steps = [abs(math.remainder(c - c0, 2 * math.pi))
                 for c, c0 in zip(m.track_state.c, prev.track_state.c, strict=True)]
        if max(steps) > self.rule.step_doubt * bound:
            return True
        # A noise-free fit's residual is tiny and varies: not under a tenth
        # of the policy's bound.
        floor = 0.1 * self.detector.config.policy.max_fit_rms
        if max(m.diagnostics["fit_rms"]) > self.rule.residual_doubt * max(self.residual, floor):
            return True
        agreement = code_agreement(img, m, self.detector.target, min_lines=self.min_lines)
        m.diagnostics["code_agreement"] = agreement
        return not agreement >= max(MIN_SEPARATION, self.rule.min_agreement * self.agreement)
