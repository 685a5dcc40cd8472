"""Measuring one frame of a campaign: always a row, never an exception.

:func:`measure_frame` is the work every runner of a campaign runs
(:mod:`phasepose.runners`), in this process, in a worker process or on a
Dask worker; its state is a :class:`FrameWork`: the detector, the function
that measures one image with it, and whether the tracking state comes back.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable

from ..io import ImageReadError, read_image
from ..tables import ERROR, UNREADABLE, fault_row, measurement_row

__all__ = ["FrameWork", "measure_frame", "detector_measure"]


def detector_measure(detector, task, image):
    """The default way of measuring a frame: ``detector.measure(image)``.

    A campaign can be given another (``run_campaign(..., measure=fn)``) with
    the same signature, at module level so that worker processes can import
    it: to measure with a wrapper, or, in the tests, to make a frame slow or
    make its worker die.
    """
    return detector.measure(image)


@dataclass(frozen=True)
class FrameWork:
    """What each worker of a campaign holds: sent once per worker process."""

    detector: object
    measure: Callable = detector_measure
    keep: bool = False


def measure_frame(work: FrameWork, task, image=None) -> tuple:
    """The row of one frame and, with ``keep`` and when it is valid, what
    :meth:`~phasepose.Detector.track` needs of its measurement (else None).

    ``image`` is the frame's pixels when they travel beside the task (out of
    its ``image`` field, through shared memory); else the task's own, or
    its file's.
    """
    detector = work.detector
    unit = detector.target.unit
    # With a camera every row has the 6-DoF keys (SPEC section 6), empty when the
    # frame was not measured: the table's columns are those of the campaign.
    pose_3d = getattr(getattr(detector, "config", None), "camera", None) is not None
    if task.fault is not None:
        return fault_row(task.file, task.frame, task.time, task.fault, unit,
                         pose_3d=pose_3d), None
    if image is None:
        image = task.image
    if image is None:
        try:
            image = read_image(task.path)
        except ImageReadError as exc:
            return fault_row(task.file, task.frame, task.time, f"{UNREADABLE}: {exc}",
                             unit, pose_3d=pose_3d), None
    try:
        m = work.measure(detector, task, image)
    except ValueError as exc:  # not an image of finite grey levels
        return fault_row(task.file, task.frame, task.time, f"{UNREADABLE}: {task.file}: {exc}",
                         unit, pose_3d=pose_3d), None
    except Exception as exc:  # a bug must not stop a campaign: the row says what happened
        return fault_row(task.file, task.frame, task.time,
                         f"{ERROR}: {type(exc).__name__}: {exc}", unit, pose_3d=pose_3d), None
    row = measurement_row(task.file, task.frame, task.time, m)
    if not (work.keep and m.valid):
        return row, None
    # Only the tracking state travels back from a worker, not every diagnostic.
    return row, replace(m, diagnostics={}, stages=None)
