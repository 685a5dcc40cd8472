"""Measuring many images on all the cores of one machine.

A process pool, because the measurement is a chain of many short numpy
steps of which only the FFTs release the interpreter lock: threads would
mostly wait for each other.  Each worker builds its detector once.
"""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from typing import Iterable, Iterator

import numpy as np

from .detector import Detector
from .measurement import Measurement

__all__ = ["MeasurementPool", "measure_many", "default_jobs"]

_WORKER_DETECTOR: Detector | None = None


def default_jobs() -> int:
    """The cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def _init_worker(detector: Detector) -> None:
    global _WORKER_DETECTOR
    _WORKER_DETECTOR = detector
    # One core per worker: the pool is the parallelism.
    os.environ.setdefault("OMP_NUM_THREADS", "1")


def _measure_in_worker(image: np.ndarray) -> Measurement:
    return _WORKER_DETECTOR.measure(image)


def _compact(image):
    """The image as the detector will read it, in as few bytes.

    The detector measures in float32 (``detector._as_image``), so a float64
    image is sent as float32: the same result, half the bytes to pickle and
    pipe, which the parent process otherwise spends most of its time on.
    """
    if isinstance(image, np.ndarray) and image.dtype.kind == "f" and image.dtype.itemsize > 4:
        return image.astype(np.float32)
    return image


class MeasurementPool:
    """A pool of worker processes, each holding a copy of one detector.

    Use as a context manager; :meth:`map` measures images in order.

    Parameters
    ----------
    detector : Detector
        The detector every worker copies.
    jobs : int, optional
        Number of worker processes; default all the cores.
    """

    def __init__(self, detector: Detector, jobs: int | None = None):
        if jobs is not None and (not isinstance(jobs, int) or jobs < 1):
            raise ValueError(f"jobs must be a positive integer, got {jobs!r}")
        self.jobs = jobs or default_jobs()
        self._executor = ProcessPoolExecutor(
            max_workers=self.jobs, mp_context=multiprocessing.get_context("spawn"),
            initializer=_init_worker, initargs=(detector,))

    def map(self, images: Iterable[np.ndarray], chunksize: int = 1) -> Iterator[Measurement]:
        """Measure images in parallel, yielding their measurements in order."""
        return self._executor.map(_measure_in_worker, map(_compact, images),
                                  chunksize=chunksize)

    def close(self) -> None:
        self._executor.shutdown(wait=True, cancel_futures=True)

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
