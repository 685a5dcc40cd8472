"""Measuring many images on all the cores of one machine.

A pool of processes, because the measurement is a chain of many short numpy
steps of which only the FFTs release the interpreter lock: threads would
mostly wait for each other.  Each worker holds its own copy of the detector.

The pool is a :class:`~phasepose.runners.ProcessRunner`, the package's one
process runner: its workers' lifetime is tied to this process, their BLAS
pools hold one thread each, and images reach them through shared memory, not
through a pipe.  A 1024 x 1024 image pickled, piped and unpickled is four
copies of it, and on two cores, both busy measuring, those copies took a
fifth of the pool's throughput (1.3 to 1.4 times one process, where two
independent processes reach 1.7 to 1.8).  Each worker has two slots: while
it measures the image in one, the next is copied into the other (one copy,
as float32 for a float64 image, which the detector measures in float32
anyway), and only its name and shape go down the pipe.
"""

from __future__ import annotations

from typing import Iterable, Iterator

import numpy as np

from .detector import Detector
from .measurement import Measurement
from .runners import SLOTS, ProcessRunner, WorkerDied, check_jobs, default_jobs

__all__ = ["MeasurementPool", "measure_many", "default_jobs", "SLOTS"]


def _measure_image(detector: Detector, item, array) -> Measurement:
    """The work of a pool's worker: ``array`` from a slot, else ``item`` as sent."""
    return detector.measure(item if array is None else array)


def _pair(image):
    """An image as the runner sends it: an array through shared memory, anything
    else (which the detector will refuse, saying why) through the pipe."""
    if isinstance(image, np.ndarray) and image.ndim == 2 and image.size \
            and image.dtype.kind in "uif":
        return None, image
    return image, None


class MeasurementPool:
    """A pool of worker processes, each holding a copy of one detector.

    Use as a context manager; :meth:`map` measures images in order.  Images
    are dealt to the workers as they become free, two in flight each.

    Parameters
    ----------
    detector : Detector
        The detector every worker copies.
    jobs : int, optional
        Number of worker processes; default all the cores.
    """

    def __init__(self, detector: Detector, jobs: int | None = None):
        self.jobs = check_jobs(jobs)
        self._runner = ProcessRunner(_measure_image, detector, self.jobs, restart=False,
                                     narrow_floats=True)

    def map(self, images: Iterable[np.ndarray]) -> Iterator[Measurement]:
        """Measure images in parallel, yielding their measurements in order.

        An image the detector rejects raises its error here, as
        :meth:`Detector.measure` would; the pool stays usable.  A worker that
        dies raises RuntimeError, and the pool is unusable from then on.
        """
        outcomes = self._runner.map(_pair(im) for im in images)
        try:
            for o in outcomes:
                if isinstance(o.error, WorkerDied):
                    raise RuntimeError(f"measurement worker {o.error.worker} died") from None
                if o.error is not None:
                    raise o.error
                yield o.value
        finally:
            outcomes.close()

    def close(self) -> None:
        """Stop the workers and free the shared memory."""
        self._runner.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def measure_many(detector: Detector, images: Iterable[np.ndarray], *,
                 jobs: int | None = None) -> list[Measurement]:
    """Measure a list of images with ``jobs`` processes (default: all cores)."""
    if jobs == 1:
        return [detector.measure(im) for im in images]
    with MeasurementPool(detector, jobs) as pool:
        return list(pool.map(images))
