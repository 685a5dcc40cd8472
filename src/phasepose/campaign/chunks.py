"""Frames in chunks: the consecutive frames of a sequence measured together, with continuity.

With continuity (``run_campaign(..., continuity=True)``, the default of
``phasepose measure``), the frames of a campaign do not travel to the
workers one by one: :func:`chunked` groups the consecutive frames of each
sequence (a TIFF stack, a video, the images of a folder) into a
:class:`FrameChunk`, whose pixels travel as one 3-D array (those of a TIFF
stack stored as one block of pixels do not travel: the worker reads them from
the file, :class:`FileBlock`), and
:func:`measure_chunk`, in the worker, measures them with one call of
:meth:`phasepose.Detector.measure_stack` (one stream per chunk, its
continuity state kept from frame to frame; :mod:`phasepose.stack`).

A chunk's frames are those of one sequence whose positions fall in one
block of :func:`chunk_length` positions (frame indices for a stack or a
video, places in the list of files for a folder): where a chunk starts
depends on the sequence only, not on the workers, so that a run on one
process, on several or on a Dask cluster gives the same table.  A resumed
run starts a new chunk at its first frame left to measure (a full
measurement there, as at every chunk's first frame).  A frame that cannot
be read, or that has another size than its stack, gets its row as it would
frame by frame, and the frames after it start a new stream.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Iterator

import numpy as np

from ..io import ImageReadError, read_image
from ..runners import Frames
from ..stages import as_image
from ..tables import ERROR, UNREADABLE, fault_row, measurement_row
from .frames import FrameWork, detector_measure

__all__ = ["FrameChunk", "ChunkWork", "FileBlock", "CHUNK_BYTES", "chunk_length",
           "chunked", "measure_chunk"]

#: Pixels a chunk holds (the frames' own dtype), between :data:`MIN_CHUNK` and
#: :data:`MAX_CHUNK` frames: 128 frames of 256 x 256 in 16 bits, 16 of 1024 x 1024.
CHUNK_BYTES = 16 << 20
MIN_CHUNK = 16
MAX_CHUNK = 256
#: Frames of a chunk of image files (their size is not known before they are read).
FILE_CHUNK = 64


def chunk_length(frame_bytes: int | None) -> int:
    """The frames of a chunk of frames of ``frame_bytes`` bytes (None: image files)."""
    if not frame_bytes:
        return FILE_CHUNK
    return int(min(MAX_CHUNK, max(MIN_CHUNK, CHUNK_BYTES // frame_bytes)))


@dataclass(frozen=True)
class FrameChunk:
    """Consecutive frames of one sequence, measured as one stream.

    ``tasks`` are the frames' :class:`~phasepose.campaign.FrameTask` without
    their pixels; those travel beside the chunk as one 3-D array holding, in
    order, the images of the tasks that have one (``has_image``).
    """

    tasks: tuple
    has_image: tuple

    @property
    def key(self) -> tuple[str, int]:
        return self.tasks[0].key

    def __len__(self) -> int:
        return len(self.tasks)


@dataclass(frozen=True)
class FileBlock:
    """Consecutive frames of a TIFF stack's one block of pixels, as the worker reads them:
    the file, the first frame's offset, the frames, their dtype and shape.  It travels
    to the worker in place of the pixels (no read and copy in the campaign's process)."""

    path: str
    offset: int
    count: int
    dtype: str
    shape: tuple

    def __len__(self) -> int:
        return self.count

    def load(self) -> np.ndarray:
        """The frames (count, H, W), in native byte order; ImageReadError if cut short."""
        dtype = np.dtype(self.dtype)
        out = np.empty((self.count, *self.shape), dtype=dtype)
        try:
            with open(self.path, "rb") as fh:
                fh.seek(self.offset)
                got = fh.readinto(memoryview(out).cast("B"))
        except OSError as exc:
            raise ImageReadError(f"{self.path}: {exc.strerror or exc}") from None
        if got != out.nbytes:
            raise ImageReadError(f"{self.path}: truncated (the file ends inside frames "
                                 f"of this chunk)")
        return out if dtype.isnative else out.astype(dtype.newbyteorder("="))


@dataclass(frozen=True)
class ChunkWork:
    """What each worker holds when it measures chunks: the frame work, the continuity rule
    (None: the default :class:`~phasepose.stack.ContinuityRule`)."""

    work: FrameWork
    rule: object = None


def _key_of(task, length: int):
    return (task.sequence, task.position // length)


def chunked(pairs, *, single: bool = False) -> Iterator[tuple]:
    """``(FrameChunk, array)`` pairs from ``(FrameTask, image)`` pairs (:func:`run._pairs`).

    Consecutive tasks of one sequence whose positions follow on and fall in
    one block of :func:`chunk_length` positions go into one chunk; a task
    with no sequence is a chunk of its own.  The images of a chunk are of one
    shape and dtype (a frame of another is a fault task, from the source).
    ``single``: every task a chunk of its own.
    """
    tasks: list = []
    images: list = []
    flags: list = []
    length = FILE_CHUNK
    block = None

    def flush():
        # Not stacked here: a worker process receives them stacked in its slot, or reads
        # them from the file (frames of one block of pixels).
        if tasks[0].block is not None:
            path, offset, dtype, shape = tasks[0].block
            array = FileBlock(path, offset, len(tasks), dtype, shape)
        else:
            array = Frames(images) if images else None
        out = (FrameChunk(tuple(tasks), tuple(flags)), array)
        tasks.clear()
        images.clear()
        flags.clear()
        return out

    for task, image in pairs:
        if tasks:
            follows = (not single and task.sequence is not None
                       and task.sequence == tasks[-1].sequence
                       and task.position == tasks[-1].position + 1
                       and _key_of(task, length) == block
                       and (task.block is None) == (tasks[-1].block is None)
                       and (image is None or not images
                            or (image.shape == images[0].shape
                                and image.dtype == images[0].dtype)))
            if not follows:
                yield flush()
        if not tasks:
            if task.block is not None:
                frame_bytes = np.dtype(task.block[2]).itemsize * math.prod(task.block[3])
                length = chunk_length(frame_bytes)
            else:
                length = FILE_CHUNK if image is None else chunk_length(image.nbytes)
            block = _key_of(task, length) if task.sequence is not None else None
        tasks.append(task)
        flags.append(image is not None or task.block is not None)
        if image is not None:
            images.append(image)
    if tasks:
        yield flush()


def measure_chunk(state: ChunkWork, chunk: FrameChunk, array=None) -> list:
    """The ``(row, measurement)`` of each frame of ``chunk``, as :func:`measure_frame` gives
    them, the readable frames measured by ``detector.measure_stack`` (continuity).

    ``array``: the images of the chunk's tasks that have one, in order (a 3-D
    array, or a :class:`~phasepose.runners.Frames` list of them).
    With a ``measure`` function of the work's own
    (``run_campaign(..., measure=)``), each frame is measured by it instead.
    """
    work = state.work
    detector = work.detector
    unit = detector.target.unit
    if isinstance(array, FileBlock):
        try:
            array = array.load()
        except ImageReadError as exc:
            return [(fault_row(t.file, t.frame, t.time, f"{UNREADABLE}: {exc}", unit), None)
                    for t in chunk.tasks]
    rows_of = iter(range(0 if array is None else len(array)))
    out: list = [None] * len(chunk.tasks)
    run: list = []  # (index, task, image, row of array or None) of consecutive readable frames

    def measure_run():
        if not run:
            return
        done = 0
        first, last = run[0][3], run[-1][3]
        if first is not None and last is not None and last - first == len(run) - 1:
            frames = array[first:last + 1]  # rows of the chunk's array: no copy
        else:
            frames = (img for _, _, img, _ in run)
        try:
            if work.measure is detector_measure:
                stream = detector.measure_stack(frames, rule=state.rule)
            else:  # a measure function of its own: each frame on its own
                stream = (work.measure(detector, task, img) for _, task, img, _ in run)
            for (i, task, _, _), m in zip(run, stream, strict=True):
                row = measurement_row(task.file, task.frame, task.time, m)
                keep = replace(m, diagnostics={}, stages=None) if work.keep and m.valid \
                    else None
                out[i] = (row, keep)
                done += 1
        except Exception as exc:  # a bug must not stop a campaign: the rows say what happened
            for i, task, _, _ in run[done:]:
                out[i] = (fault_row(task.file, task.frame, task.time,
                                    f"{ERROR}: {type(exc).__name__}: {exc}", unit), None)
        run.clear()

    for i, (task, has_image) in enumerate(zip(chunk.tasks, chunk.has_image, strict=True)):
        row = next(rows_of) if has_image else None
        image = array[row] if has_image else None
        fault = task.fault
        if fault is None and image is None:
            image = task.image
            if image is None:
                try:
                    image = read_image(task.path)
                except ImageReadError as exc:
                    fault = f"{UNREADABLE}: {exc}"
        if fault is None:
            try:
                image = as_image(image)
            except ValueError as exc:  # not an image of finite grey levels
                fault = f"{UNREADABLE}: {task.file}: {exc}"
        if fault is not None:
            measure_run()  # the frames before it: one stream; those after it: another
            out[i] = (fault_row(task.file, task.frame, task.time, fault, unit), None)
            continue
        run.append((i, task, image, row))
    measure_run()
    return out
