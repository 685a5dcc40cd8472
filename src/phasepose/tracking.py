"""Tracking through a sequence: frames whose code cannot be read, measured by continuity.

In a campaign of frames (a TIFF stack, a video, the images of a folder), a
frame whose code is hidden (a passing occlusion, dust, a blurred instant)
still shows the lattice, so its fine phase is known.  When the target moves
slowly, that phase is continuous with the previous frame's, and
:meth:`phasepose.Detector.track` carries the previous frame's absolute
position over to it.  Continuity cannot tell a motion of ``d`` from
``d + 1`` period, so :class:`SequenceTracker` only asks for it when the
history makes a large motion implausible, checks the answer against the
motion's extrapolation, and (by default) keeps a run of tracked frames only
when the next frame whose code is read agrees with it.  The rule is stated in
:class:`TrackingPolicy` and in ``docs/CAMPAIGNS.md``.

Every frame is first measured cold (:meth:`~phasepose.Detector.measure`),
wherever the campaign's runner measures it; only the frames that are not
valid but whose lattice was found are tracked, here, in frame order.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator

from .io import ImageReadError, read_image
from .tables import measurement_row

__all__ = ["TrackingPolicy", "SequenceTracker"]


@dataclass(frozen=True)
class TrackingPolicy:
    """When a frame whose code cannot be read is given a tracked position.

    A frame ``i`` of a sequence that is not valid, but whose lattice was
    found, is tracked from frame ``i - 1`` when frames ``i - 2`` and
    ``i - 1`` are both valid (measured or tracked) and moved slowly
    between them; the tracked position is kept when it lies near the
    linear extrapolation of those two, and, with ``confirm``, when the run
    of tracked frames ends on a frame whose code is read and that agrees
    with the run's extrapolation.

    Attributes
    ----------
    max_speed : float
        Largest motion along x and along y (periods) between frames
        ``i - 2`` and ``i - 1``, below which a large motion at frame ``i``
        is deemed implausible.
    max_turn : float
        Largest change of angle (rad) between frames ``i - 2`` and ``i - 1``.
    max_deviation : float
        Largest distance along x and along y (periods) of the tracked
        position from ``2 p[i-1] - p[i-2]``; also that of the frame that
        confirms a run from the run's own extrapolation.
    max_run : int
        Most consecutive tracked frames: a longer blind run stops (and with
        ``confirm``, is not kept).
    confirm : bool
        Hold a run of tracked frames back until the next frame whose code
        is read: keep it if that frame's decoded position agrees with the
        run's extrapolation (within ``max_deviation``), else give its frames
        their cold rows back.  A run that ends otherwise (a frame that
        cannot be tracked, the end of the sequence, ``max_run``) is not kept.
        Without it, a motion of a whole period during the occlusion goes
        unseen (see Notes).

    Notes
    -----
    Let ``v = p[i-1] - p[i-2]`` and ``d`` the true motion from ``i - 1``
    to ``i``.  :meth:`~phasepose.Detector.track` measures ``d`` modulo one
    period, in ``[-max_step, max_step]`` (else it falls back to a cold
    measurement, which is refused here): a true ``|d|`` between
    ``max_step`` and ``1 - max_step`` (0.25 to 0.75 period by default) is
    always refused.  A tracked position is one period (or more) wrong only
    if ``|d - v| >= 1 - max_deviation``: the motion changed by three
    quarters of a period or more from one frame interval to the next after
    two frames that moved less than ``max_speed``.  The rule assumes this
    does not happen (bounded acceleration).  With ``confirm``, a run built
    on such a jump is also refused unless a second jump undoes it before
    the code is read again.
    """

    max_speed: float = 0.1
    max_turn: float = 1e-3
    max_deviation: float = 0.25
    max_run: int = 50
    confirm: bool = True

    def __post_init__(self):
        for name, lo, hi in (("max_speed", 0.0, 0.5), ("max_turn", 0.0, math.pi),
                             ("max_deviation", 0.0, 0.5)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and lo < v < hi):
                raise ValueError(f"{name} must be between {lo:g} and {hi:g}, got {v!r}")
        if not (isinstance(self.max_run, int) and self.max_run >= 1):
            raise ValueError(f"max_run must be a whole number of frames, at least 1, "
                             f"got {self.max_run!r}")


@dataclass(frozen=True)
class _Anchor:
    """A valid frame that the next frames may be tracked from."""

    position: int
    x: float
    y: float
    theta: float
    measurement: object  # what Detector.track needs of it; None if not available


class SequenceTracker:
    """Turn the cold rows of a campaign, in frame order, into rows with tracking.

    Parameters
    ----------
    detector : Detector
        Its :meth:`~phasepose.Detector.track` measures the tracked frames
        (its ``max_step`` bounds their phase step).
    policy : TrackingPolicy, optional

    Notes
    -----
    :meth:`run` takes ``(task, row, measurement)`` triples: the frame (its
    ``sequence`` and ``position`` say which frames follow on from which;
    its ``image`` or ``path`` give its pixels again when it is tracked), its
    cold row, and for a valid frame what :meth:`~phasepose.Detector.track`
    needs of its measurement.  Frames follow on from each other when they
    have the same ``sequence`` and consecutive ``position``; any gap (a
    frame already in the table on resume, another file) starts cold.
    """

    def __init__(self, detector, policy: TrackingPolicy | None = None):
        self.detector = detector
        self.policy = policy or TrackingPolicy()
        self.period = float(detector.target.period)
        self._sequence = None
        self._last = None
        self._history: list[_Anchor] = []  # the last two valid frames, consecutive
        self._run: list[tuple[dict, dict]] = []  # held (tracked row, cold row)
        self._run_length = 0

    def run(self, results: Iterable) -> Iterator[dict]:
        """Yield the rows, in frame order, tracked where the rule allows."""
        try:
            for task, row, measurement in results:
                yield from self.feed(task, row, measurement)
            yield from self.finish()
        finally:
            close = getattr(results, "close", None)
            if close is not None:
                close()

    def feed(self, task, row: dict, measurement) -> list[dict]:
        """The rows that are final once this frame is known (held ones included)."""
        out: list[dict] = []
        follows = (task.sequence is not None and task.sequence == self._sequence
                   and task.position == self._last + 1)
        if not follows:
            out += self._end_run(None, "a run of {n} tracked frames was cut by a gap in the "
                                 "sequence before the code was read again")
            self._history.clear()
        self._sequence, self._last = task.sequence, task.position
        if row["valid"]:
            out += self._end_run(row, _label(task))
            self._push(_Anchor(task.position, row["x"], row["y"], row["theta"], measurement))
            out.append(row)
            return out
        tracked, why = self._track(task, row)
        if tracked is not None:
            self._run_length += 1
            if self.policy.confirm:
                self._run.append((tracked, row))
            else:
                out.append(tracked)
            return out
        out += self._end_run(None, "a run of {n} tracked frames ended on "
                             f"{_label(task)}, which could not be tracked, before the code "
                             "was read again")
        self._history.clear()
        out.append(_refused(row, why) if why else row)
        return out

    def finish(self) -> list[dict]:
        """The rows still held at the end of the frames."""
        return self._end_run(None, "a run of {n} tracked frames ended with the frames, "
                             "before the code was read again")

    # -- steps ---------------------------------------------------------------------
    def _push(self, anchor: _Anchor) -> None:
        self._history = (self._history + [anchor])[-2:]

    def _track(self, task, row):
        """A tracked row for this frame, or None and why not (None if not worth saying)."""
        if not row["found"] or not self._history:
            return None, None
        pol, p = self.policy, self.period
        if len(self._history) < 2:
            return None, "one valid frame before it, two are needed"
        h0, h1 = self._history
        if self._run_length >= pol.max_run:
            return None, f"{self._run_length} frames tracked in a row already, the most allowed"
        speed = max(abs(h1.x - h0.x), abs(h1.y - h0.y)) / p
        if not speed < pol.max_speed:
            return None, (f"the target moved {speed:.2f} period between the two frames before "
                          f"it (less than {pol.max_speed:g} needed)")
        turn = abs(math.remainder(h1.theta - h0.theta, 2 * math.pi))
        if not turn < pol.max_turn:
            return None, (f"the target turned {turn:.1e} rad between the two frames before it "
                          f"(less than {pol.max_turn:g} needed)")
        if h1.measurement is None:
            return None, "the frame before it was not kept for tracking"
        image = task.image
        if image is None:
            try:
                image = read_image(task.path)
            except ImageReadError as exc:
                return None, f"its image could not be read again ({exc})"
        try:
            m = self.detector.track(image, h1.measurement)
        except Exception as exc:  # a frame that cannot be tracked keeps its cold row
            return None, f"{type(exc).__name__}: {exc}"
        if not (m.tracked and m.valid):
            return None, (f"its lattice phase does not follow on from the frame before's (a "
                          f"step above {self.detector.config.max_step:g} period, a change of scale "
                          "or a lost lobe)")
        deviation = max(abs(m.x - (2 * h1.x - h0.x)), abs(m.y - (2 * h1.y - h0.y))) / p
        if not deviation <= pol.max_deviation:
            return None, (f"its tracked position is {deviation:.2f} period from the motion's "
                          f"extrapolation ({pol.max_deviation:g} at most)")
        self._push(_Anchor(task.position, m.x, m.y, m.theta, m))
        return measurement_row(row["file"], row["frame"], row["time"], m), None

    def _end_run(self, row: dict | None, why: str) -> list[dict]:
        """Release the held run: kept if ``row`` (read from its code) agrees with
        it, else given back its cold rows, saying ``why`` (``{n}``: its length;
        with ``row``, ``why`` names its frame)."""
        self._run_length = 0
        run, self._run = self._run, []
        if not run:
            return []
        if row is not None:
            h0, h1 = self._history
            deviation = max(abs(row["x"] - (2 * h1.x - h0.x)),
                            abs(row["y"] - (2 * h1.y - h0.y))) / self.period
            if deviation <= self.policy.max_deviation:
                return [tracked for tracked, _ in run]
            why = (f"the code read again on {why} is {deviation:.2f} period from the "
                   "extrapolation of the run of {n} tracked frames before it")
        why = why.replace("{n}", str(len(run)))  # not format(): file names may hold braces
        return [_refused(cold, why) for _, cold in run]


def _label(task) -> str:
    """How a reason names a frame: its index in a stack or a video, else its file."""
    return f"frame {task.frame}" if task.sequence == task.file else Path(task.file).name


def _refused(row: dict, why: str) -> dict:
    """The cold row, its reason saying why it was not tracked."""
    return {**row, "reason": f"{row['reason']}; not tracked: {why}"}
