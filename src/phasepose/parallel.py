"""Measuring many images on all the cores of one machine.

A pool of processes, because the measurement is a chain of many short numpy
steps of which only the FFTs release the interpreter lock: threads would
mostly wait for each other.  Each worker holds its own copy of the detector.

Images reach the workers through shared memory, not through a pipe: a
1024 x 1024 image pickled, piped and unpickled is four copies of it, and on
two cores, both busy measuring, those copies took a fifth of the pool's
throughput (1.3 to 1.4 times one process, where two independent processes
reach 1.7 to 1.8).  Each worker has two slots: while it measures the image
in one, the next is copied into the other (one copy), and only its name and
shape go down the pipe.
"""

from __future__ import annotations

import multiprocessing
import os
from collections import deque
from multiprocessing import shared_memory
from typing import Iterable, Iterator

import numpy as np

from .detector import Detector
from .measurement import Measurement

__all__ = ["MeasurementPool", "measure_many", "default_jobs"]

#: Images in flight per worker: the one measured and the next.
SLOTS = 2


def default_jobs() -> int:
    """The cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def _attach(name: str) -> shared_memory.SharedMemory:
    """Open a slot the parent created, without taking over its cleanup.

    The parent unlinks its slots.  Before Python 3.13 attaching registers the
    segment with the resource tracker all the processes share as well, which
    then complains when the parent unlinks it: so registration is skipped.
    """
    try:
        return shared_memory.SharedMemory(name=name, track=False)
    except TypeError:  # Python < 3.13: no track argument
        from multiprocessing import resource_tracker

        register = resource_tracker.register
        resource_tracker.register = lambda *args, **kwargs: None
        try:
            return shared_memory.SharedMemory(name=name)
        finally:
            resource_tracker.register = register


def _serve(conn, detector: Detector) -> None:
    """A worker: measure what the parent sends until it sends None."""
    # One core per worker: the pool is the parallelism.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    slots: dict[str, shared_memory.SharedMemory] = {}
    try:
        while True:
            message = conn.recv()
            if message is None:
                return
            kind, payload = message
            try:
                if kind == "slot":
                    name, shape, dtype = payload
                    if name not in slots:
                        slots[name] = _attach(name)
                    image = np.ndarray(shape, dtype=dtype, buffer=slots[name].buf)
                    try:
                        reply = (True, detector.measure(image))
                    finally:
                        del image  # no view may outlive the slot
                else:  # not an array a slot can hold: the detector says why
                    reply = (True, detector.measure(payload))
            except Exception as exc:  # noqa: BLE001 - sent back and raised there
                reply = (False, exc)
            conn.send(reply)
    except (EOFError, KeyboardInterrupt):
        return
    finally:
        for shm in slots.values():
            shm.close()


def _slot_dtype(image) -> np.dtype | None:
    """The dtype a slot holds ``image`` in, or None to send it as it is.

    The detector measures in float32 (``detector._as_image``), so a float64
    image is held as float32: the same result, half the bytes, converted as
    it is copied into the slot.
    """
    if not isinstance(image, np.ndarray) or image.ndim != 2 or image.size == 0 \
            or image.dtype.kind not in "uif":
        return None
    if image.dtype.kind == "f" and image.dtype.itemsize > 4:
        return np.dtype(np.float32)
    return image.dtype


class MeasurementPool:
    """A pool of worker processes, each holding a copy of one detector.

    Use as a context manager; :meth:`map` measures images in order.  Images
    are dealt to the workers in turn, two in flight each.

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
        context = multiprocessing.get_context("spawn")
        self._conns, self._procs = [], []
        self._slots = [[None] * SLOTS for _ in range(self.jobs)]
        self._broken: str | None = None
        try:
            for _ in range(self.jobs):
                parent, child = context.Pipe()
                proc = context.Process(target=_serve, args=(child, detector), daemon=True)
                proc.start()
                child.close()
                self._conns.append(parent)
                self._procs.append(proc)
        except BaseException:
            self.close()
            raise

    def _died(self, worker: int) -> RuntimeError:
        self._broken = f"measurement worker {worker} died"
        return RuntimeError(self._broken)

    def _send(self, worker: int, slot: int, image) -> None:
        dtype = _slot_dtype(image)
        if dtype is None:
            message = ("object", image)
        else:
            message = ("slot", self._fill(worker, slot, image, dtype))
        try:
            self._conns[worker].send(message)
        except OSError:
            raise self._died(worker) from None

    def _fill(self, worker: int, slot: int, image: np.ndarray, dtype: np.dtype) -> tuple:
        """Copy ``image`` into a worker's slot as ``dtype``; return what the worker
        needs to read it."""
        nbytes = image.size * dtype.itemsize
        shm = self._slots[worker][slot]
        if shm is None or shm.size < nbytes:
            if shm is not None:
                shm.close()
                shm.unlink()
            shm = self._slots[worker][slot] = shared_memory.SharedMemory(create=True, size=nbytes)
        np.ndarray(image.shape, dtype, buffer=shm.buf)[...] = image
        return shm.name, image.shape, dtype.str

    def _receive(self, worker: int) -> Measurement:
        try:
            ok, value = self._conns[worker].recv()
        except (EOFError, OSError):
            raise self._died(worker) from None
        if not ok:
            raise value
        return value

    def map(self, images: Iterable[np.ndarray]) -> Iterator[Measurement]:
        """Measure images in parallel, yielding their measurements in order.

        An image the detector rejects raises its error here, as
        :meth:`Detector.measure` would; the pool stays usable.
        """
        if self._broken:
            raise RuntimeError(self._broken)
        n = self.jobs
        images = iter(images)
        pending: deque[int] = deque()  # workers of the images in flight, in order
        sent = 0
        exhausted = False
        try:
            while True:
                # Image i goes to worker i % n, in its slot (i // n) % SLOTS:
                # with at most SLOTS * n in flight, the image that last used
                # that slot has been received.
                while not exhausted and len(pending) < SLOTS * n:
                    try:
                        image = next(images)
                    except StopIteration:
                        exhausted = True
                        break
                    self._send(sent % n, (sent // n) % SLOTS, image)
                    pending.append(sent % n)
                    sent += 1
                if not pending:
                    return
                worker = pending.popleft()
                yield self._receive(worker)
        finally:
            # Abandoned or failed part-way: collect what is still in flight,
            # so that the next map starts clean.  An image's error (of any
            # type) is dropped; a worker's death sets _broken and ends it.
            while pending and not self._broken:
                try:
                    self._receive(pending.popleft())
                except Exception:  # noqa: BLE001 - not this map's to report
                    pass

    def close(self) -> None:
        """Stop the workers and free the shared memory."""
        for conn in self._conns:
            try:
                conn.send(None)
            except OSError:
                pass
        for proc in self._procs:
            proc.join(timeout=10)
            if proc.is_alive():
                proc.terminate()
                proc.join()
        for conn in self._conns:
            conn.close()
        self._conns, self._procs = [], []
        for row in self._slots:
            for k, shm in enumerate(row):
                if shm is not None:
                    shm.close()
                    shm.unlink()
                    row[k] = None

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
