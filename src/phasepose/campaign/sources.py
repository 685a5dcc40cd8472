"""The frames of a campaign: inputs expanded into files, files into frames to measure.

:func:`expand_inputs` turns files, folders and glob patterns into a list of
files; :class:`FrameSource` turns that list into a stream of
:class:`FrameTask`, one per frame (of an image, a TIFF stack or a video),
each with its ``(file, frame)`` key and a time, skipping the frames a table
already holds.  A frame that cannot be read, or that has another size than
its stack, becomes a task that says why.
"""

from __future__ import annotations

import glob
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Iterator

import numpy as np

from ..io import IMAGE_SUFFIXES, VIDEO_SUFFIXES, ImageReadError, open_sequence, read_image
from ..tables import UNREADABLE, WRONG_SIZE

__all__ = ["FrameTask", "FrameSource", "expand_inputs", "INSPECT_SUFFIXES"]

#: What ``phasepose inspect`` writes beside a frame (``f-inspect.png``): not a frame, so a
#: folder or a pattern does not give it (a file named on its own still is).
INSPECT_SUFFIXES = ("-inspect.png", "-inspect.svg", "-inspect.pdf")


# -- frames ------------------------------------------------------------------------
@dataclass(frozen=True)
class FrameTask:
    """One frame to measure.

    Exactly one of ``image`` (pixels already read), ``path`` (an image file
    for the worker to read), ``block`` (where the frame's pixels lie in a
    TIFF stack's one block of pixels, for the worker to read:
    ``(path, offset, dtype, shape)``) or ``fault`` (why there is nothing to
    measure) is set.  ``sequence`` and ``position`` place the frame in its sequence,
    for tracking: the frames of a stack or a video follow on from each
    other by frame index; single images, by their place in the list of
    files, when they lie in the same folder.
    """

    file: str
    frame: int
    time: float | None = None
    image: np.ndarray | None = field(default=None, repr=False)
    path: str | None = None
    fault: str | None = None
    sequence: str | None = None
    position: int = 0
    block: tuple | None = None

    @property
    def key(self) -> tuple[str, int]:
        return (self.file, self.frame)


_GLOB_CHARS = re.compile(r"[*?\[]")


def _natural_key(name: str):
    """Sort frame2 before frame10."""
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", name)]


def _is_frame_file(p: Path) -> bool:
    s = p.suffix.lower()
    return not p.name.startswith(".") and (s in IMAGE_SUFFIXES or s in VIDEO_SUFFIXES) \
        and not p.name.lower().endswith(INSPECT_SUFFIXES)


def expand_inputs(inputs: Iterable) -> list[str]:
    """Expand files, folders and glob patterns into a list of files, once each.

    A folder gives its image and video files (not its sub-folders), in
    natural order; a pattern (``*``, ``?``, ``[``, ``**``) that names no
    existing path is expanded, and gives its matches in natural order.
    Neither gives the pictures ``phasepose inspect`` writes beside frames
    (names ending in ``-inspect.png``, ``.svg`` or ``.pdf``).  A
    plain path is kept even if it does not exist: its row will say it is
    unreadable.

    Raises
    ------
    ValueError
        If a folder holds no image or video, or a pattern matches nothing.
    """
    out, seen = [], set()

    def add(p: str):
        p = os.path.normpath(p)
        if p not in seen:
            seen.add(p)
            out.append(p)

    for item in inputs:
        item = os.fspath(item)
        path = Path(item)
        if path.is_dir():
            names = sorted((e.name for e in os.scandir(path) if _is_frame_file(Path(e.name))
                            and e.is_file()), key=_natural_key)
            if not names:
                raise ValueError(f"{item}: the folder holds no image or video file")
            for name in names:
                add(str(path / name))
        elif not path.exists() and _GLOB_CHARS.search(item):
            matches = sorted((m for m in glob.glob(item, recursive=True)
                              if Path(m).is_file() and _is_frame_file(Path(m))),
                             key=_natural_key)
            if not matches:
                raise ValueError(f"{item}: no image or video file matches")
            for m in matches:
                add(m)
        else:
            add(item)
    return out


def _is_sequence_file(path: str) -> bool:
    s = Path(path).suffix.lower()
    return s in VIDEO_SUFFIXES or s in (".tif", ".tiff")


def _file_time(path: str) -> float | None:
    try:
        return os.stat(path).st_mtime
    except OSError:
        return None


class FrameSource:
    """The frames of a campaign, as :class:`FrameTask`, skipping those done.

    Parameters
    ----------
    paths : list of str
        Files (:func:`expand_inputs`).
    done : container of (file, frame), optional
        Frames already in the tables: not read again.
    load_files : bool
        Read single image files here (for a cluster whose workers may not
        see this file system) instead of leaving them to the workers.
    blocks : bool
        The frames of a whole TIFF stack stored as one block of pixels are
        not read here: their tasks say where their pixels lie (``block``),
        and the workers read them (:class:`~.chunks.FileBlock`).
    on_skip : callable, optional
        Called with the key of every frame skipped.

    Attributes
    ----------
    total : int
        Frames in the campaign as far as known: stacks and videos are
        counted when opened (up front when there are at most 256 of them),
        other files as one frame.
    """

    _COUNT_UP_FRONT = 256

    def __init__(self, paths: list[str], done=(), *, load_files: bool = False,
                 on_skip: Callable | None = None, blocks: bool = False):
        self.paths = list(paths)
        self.done = done
        self.load_files = load_files
        self.blocks = blocks
        self.on_skip = on_skip
        self._counts: dict[str, int] = {}
        seqs = [p for p in self.paths if _is_sequence_file(p)]
        if len(seqs) <= self._COUNT_UP_FRONT:
            for p in seqs:
                try:
                    with open_sequence(p) as s:
                        if s.n_frames:
                            self._counts[p] = s.n_frames
                except ImageReadError:
                    pass
        self.total = sum(self._counts.get(p, 1) for p in self.paths)

    def _count(self, path: str, n: int | None) -> None:
        if n and self._counts.get(path, 1) != n:
            self.total += n - self._counts.get(path, 1)
            self._counts[path] = n

    def _skip(self, key) -> bool:
        if key in self.done:
            if self.on_skip is not None:
                self.on_skip(key)
            return True
        return False

    def __iter__(self) -> Iterator[FrameTask]:
        for place, path in enumerate(self.paths):
            if _is_sequence_file(path):
                yield from self._sequence(path, place)
            elif not self._skip((path, 0)):
                yield self._single(path, place)

    def _block(self, seq):
        """``(offset, frame bytes, dtype, shape, frame interval)`` of a whole TIFF stack
        whose frames lie in one block of pixels (as its reader reads them), or None."""
        block = getattr(seq, "_contiguous", None)
        if not self.blocks or block is None or getattr(seq, "_lost", None) \
                or not seq.n_frames:
            return None
        offset, nbytes, dtype, shape = block
        if len(shape) != 2 or np.dtype(dtype).kind not in "iu":
            return None
        return int(offset), int(nbytes), np.dtype(dtype).str, tuple(shape), \
            getattr(seq, "_interval", None)

    def _single(self, path: str, place: int) -> FrameTask:
        t = _file_time(path)
        where = dict(sequence=os.path.dirname(path) or ".", position=place)
        if not self.load_files:
            return FrameTask(path, 0, t, path=path, **where)
        try:
            return FrameTask(path, 0, t, image=read_image(path), **where)
        except ImageReadError as exc:
            return FrameTask(path, 0, t, fault=f"{UNREADABLE}: {exc}", **where)

    def _sequence(self, path: str, place: int) -> Iterator[FrameTask]:
        n = self._counts.get(path)
        if n and all((path, i) in self.done for i in range(n)):
            for i in range(n):
                self._skip((path, i))
            return
        try:
            seq = open_sequence(path)
        except ImageReadError as exc:
            if not self._skip((path, 0)):
                yield FrameTask(path, 0, _file_time(path), fault=f"{UNREADABLE}: {exc}")
            return
        with seq:
            self._count(path, seq.n_frames)
            if seq.n_frames == 1 and Path(path).suffix.lower() in (".tif", ".tiff"):
                # A single-page TIFF is an image like any other: its file time.
                if not self._skip((path, 0)):
                    yield self._single(path, place)
                return
            h, w = seq.shape
            block = self._block(seq)
            if block is not None:
                offset, nbytes, dtype, shape, interval = block
                for index in range(seq.n_frames):
                    if not self._skip((path, index)):
                        yield FrameTask(path, index, None if interval is None
                                        else index * interval, sequence=path, position=index,
                                        block=(path, offset + index * nbytes, dtype, shape))
                return
            seen = 0
            for index, t, image in seq.frames():
                seen = index + 1
                if self._skip((path, index)):
                    continue
                where = dict(sequence=path, position=index)
                if isinstance(image, ImageReadError):
                    yield FrameTask(path, index, t, fault=f"{UNREADABLE}: {image}", **where)
                    continue
                if image.shape != (h, w):
                    yield FrameTask(path, index, t, fault=(
                        f"{WRONG_SIZE}: frame {index} is {image.shape[1]}x{image.shape[0]} "
                        f"pixels, the first frame of {Path(path).name} is {w}x{h}"), **where)
                    continue
                yield FrameTask(path, index, t, image=image, **where)
            if seq.n_frames is None:
                self._count(path, seen)
