"""Measurement campaigns: many frames in, one resumable table out.

A stage calibration or a stability study is thousands to millions of frames,
recorded as folders of images, multi-page TIFF stacks or videos.  This module
turns them into a table with one row per frame, in three separable parts:

* **frames** (:class:`FrameSource`): files, folders, globs, TIFF stacks and
  videos become a stream of :class:`FrameTask` with a ``(file, frame)`` key
  and a timestamp; a frame that cannot be read, or that has another size than
  its stack, becomes a task that says why;
* **runners** (:class:`InlineRunner`, :class:`LocalRunner`,
  :class:`DaskRunner`): measure the tasks in this process, in a pool of worker
  processes, or on an existing Dask cluster, each worker building its
  :class:`~phasepose.detector.Detector` once, and give the rows back in frame
  order; a worker that dies gives its frame a row that says so;
* **tables** (:mod:`phasepose.tables`, whose names are re-exported here):
  append rows, flushed and fsynced in batches; reopened, they tell which
  frames are done, after dropping a last row that a crash left half written.

:func:`run_campaign` ties them together: rerunning the same campaign skips
what the tables hold, so an interrupted run loses at most the frames that
were in flight; with ``track``, the rows pass through a
:class:`~phasepose.tracking.SequenceTracker`, which gives the frames whose
code cannot be read a position tracked from the frames before, where its
rule allows.  The ``phasepose measure`` command is a thin layer over it.
"""

from __future__ import annotations

import collections
import glob
import json
import os
import re
import shutil
import signal
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Iterable, Iterator

import numpy as np

from .io import IMAGE_SUFFIXES, VIDEO_SUFFIXES, ImageReadError, open_sequence, read_image
from .parallel import default_jobs
from .tables import (
    COLUMNS,
    ERROR,
    UNREADABLE,
    UNREADABLE_STATUS,
    VALID,
    WORKER_DIED,
    WRONG_SIZE,
    CsvTable,
    ParquetTable,
    TableError,
    fault_row,
    measurement_row,
    open_table,
    read_table,
    row_status,
)

__all__ = [
    "COLUMNS",
    "settings_record",
    "claim_table",
    "FrameTask",
    "FrameSource",
    "expand_inputs",
    "measurement_row",
    "fault_row",
    "measure_task",
    "InlineRunner",
    "LocalRunner",
    "DaskRunner",
    "CsvTable",
    "ParquetTable",
    "open_table",
    "read_table",
    "TableError",
    "Progress",
    "CampaignSummary",
    "run_campaign",
]

# Used by the test suite only: "NAME:FRAME" makes the worker process that
# measures frame FRAME of the file named NAME end abruptly, as a crash would;
# a number of seconds makes every worker wait that long before each frame, so
# that a test can interrupt a run in its middle however fast the detector is.
_KILL_ENV = "PHASEPOSE_TEST_KILL_WORKER"
_DELAY_ENV = "PHASEPOSE_TEST_WORKER_DELAY"

def settings_record(detector, *, track: bool = False) -> dict:
    """What a table's rows are measured with: the target's descriptor, the
    detector's whole configuration and whether sequences are tracked."""
    return {"target": detector.target.to_descriptor(), "detector": detector.config.to_dict(),
            "track": bool(track)}


def claim_table(table, detector, *, track: bool = False) -> None:
    """Record beside a table the settings it is measured with, or check them on resume.

    The settings (:func:`settings_record`: the target descriptor, every
    detector option, tracking) go to ``TABLE.settings.json``.  Resuming a
    table that holds rows measured with other settings would mix two kinds
    of measurement in one table: it is refused with a :class:`TableError`
    naming what differs.  A table that
    holds no row yet (new, or opened with ``overwrite``) takes the settings
    as they are, and so does one without the file (written before it
    existed).
    """
    from .target import atomic_write

    side = Path(str(table.path) + ".settings.json")
    # Through JSON, so that tuples compare equal to the lists read back.
    record = json.loads(json.dumps(settings_record(detector, track=track), ensure_ascii=False))
    if table.rows_written and side.exists():
        try:
            old = json.loads(side.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            old = None
        if isinstance(old, dict) and old != record:
            names = [k for k in record if old.get(k) != record[k]] or ["format"]
            if "detector" in names and isinstance(old.get("detector"), dict):
                names.remove("detector")
                names += [k for k in record["detector"]
                          if old["detector"].get(k) != record["detector"][k]]
            raise TableError(f"{table.path} holds measurements made with other settings "
                             f"({', '.join(names)} differ, see {side.name}): give the same "
                             "options, another table, or --overwrite")
    atomic_write(side, json.dumps(record, indent=1, sort_keys=True, ensure_ascii=False) + "\n")


# -- frames ------------------------------------------------------------------------
@dataclass(frozen=True)
class FrameTask:
    """One frame to measure.

    Exactly one of ``image`` (pixels already read), ``path`` (an image file
    for the worker to read) or ``fault`` (why there is nothing to measure)
    is set.  ``sequence`` and ``position`` place the frame in its sequence,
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

    @property
    def key(self) -> tuple[str, int]:
        return (self.file, self.frame)


_GLOB_CHARS = re.compile(r"[*?\[]")


def _natural_key(name: str):
    """Sort frame2 before frame10."""
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", name)]


def _is_frame_file(p: Path) -> bool:
    s = p.suffix.lower()
    return not p.name.startswith(".") and (s in IMAGE_SUFFIXES or s in VIDEO_SUFFIXES)


def expand_inputs(inputs: Iterable) -> list[str]:
    """Expand files, folders and glob patterns into a list of files, once each.

    A folder gives its image and video files (not its sub-folders), in
    natural order; a pattern (``*``, ``?``, ``[``, ``**``) that names no
    existing path is expanded, and gives its matches in natural order.  A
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
                 on_skip: Callable | None = None):
        self.paths = list(paths)
        self.done = done
        self.load_files = load_files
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


# -- measuring one frame -----------------------------------------------------------------
def measure_task(detector, task: FrameTask, *, in_worker: bool = False) -> dict:
    """Measure one frame and return its row: always a row, never an exception."""
    return _measure(detector, task, in_worker=in_worker)[0]


def _measure(detector, task: FrameTask, *, in_worker: bool = False, keep: bool = False):
    """The row of one frame and, with ``keep`` and when it is valid, what
    :meth:`~phasepose.Detector.track` needs of its measurement (else None)."""
    unit = detector.target.unit
    if task.fault is not None:
        return fault_row(task.file, task.frame, task.time, task.fault, unit), None
    if in_worker:
        _maybe_die(task)
    image = task.image
    if image is None:
        try:
            image = read_image(task.path)
        except ImageReadError as exc:
            return fault_row(task.file, task.frame, task.time, f"{UNREADABLE}: {exc}",
                             unit), None
    try:
        m = detector.measure(image)
    except ValueError as exc:  # not an image of finite grey levels
        return fault_row(task.file, task.frame, task.time, f"{UNREADABLE}: {task.file}: {exc}",
                         unit), None
    except Exception as exc:  # a bug must not stop a campaign: the row says what happened
        return fault_row(task.file, task.frame, task.time,
                         f"{ERROR}: {type(exc).__name__}: {exc}", unit), None
    row = measurement_row(task.file, task.frame, task.time, m)
    if not (keep and m.valid):
        return row, None
    # Only the tracking state travels back from a worker, not every diagnostic.
    return row, replace(m, diagnostics={}, stages=None)


def _maybe_die(task: FrameTask) -> None:
    spec = os.environ.get(_KILL_ENV)
    if spec and spec == f"{Path(task.file).name}:{task.frame}":
        os._exit(70)
    delay = os.environ.get(_DELAY_ENV)
    if delay:
        time.sleep(float(delay))


_WORKER_DETECTOR = None


def _init_worker(detector) -> None:
    global _WORKER_DETECTOR
    # Ctrl-C reaches the whole process group: the main process decides what
    # to do; a worker must not die with a traceback on the terminal.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _WORKER_DETECTOR = detector


def _worker_measure(task: FrameTask, keep: bool = False) -> tuple:
    return _measure(_WORKER_DETECTOR, task, in_worker=True, keep=keep)


def _dask_measure(detector, task: FrameTask, keep: bool = False) -> tuple:
    """Run on a Dask worker, with the detector sent along."""
    return _measure(detector, task, in_worker=True, keep=keep)


# -- runners -------------------------------------------------------------------------
class InlineRunner:
    """Measure every frame in this process, one after the other.

    Every runner's ``run(tasks)`` yields the rows in frame order; with
    ``measurements=True``, ``(task, row, measurement)`` triples instead,
    ``measurement`` being what :meth:`~phasepose.Detector.track` needs of a
    valid frame's measurement (None for the others), for tracking.
    """

    def __init__(self, detector):
        self.detector = detector

    def run(self, tasks: Iterable[FrameTask], *, measurements: bool = False) -> Iterator:
        detector = self.detector
        for task in tasks:
            row, m = _measure(detector, task, keep=measurements)
            yield (task, row, m) if measurements else row


class _Window:
    """The frames in flight of a runner, at most ``size``, oldest first.

    Each entry is ``[task, job, tries]``: ``job`` is what ``submit(task)``
    returned (a future), or ``(row, None)`` already for a frame that could
    not be read.  The runners resolve ``pending[0]`` and pop it, so rows
    come out in frame order whatever order the workers finish in.
    """

    def __init__(self, tasks: Iterable[FrameTask], size: int, submit, unit: str):
        self.pending: collections.deque = collections.deque()
        self._tasks = iter(tasks)
        self._size = size
        self._submit = submit
        self._unit = unit
        self._exhausted = False

    def fill(self) -> bool:
        """Submit frames until the window is full; False when nothing is left."""
        while not self._exhausted and len(self.pending) < self._size:
            task = next(self._tasks, None)
            if task is None:
                self._exhausted = True
            elif task.fault is not None:
                self.pending.append([task, (fault_row(task.file, task.frame, task.time,
                                                      task.fault, self._unit), None), 0])
            else:
                self.pending.append([task, self._submit(task), 0])
        return bool(self.pending)


class LocalRunner:
    """Measure frames in a pool of worker processes on this machine.

    Each worker (started with ``spawn``, safe whatever threads the main
    process runs) builds its detector once.  At most ``4 jobs`` frames are in
    flight; rows come back in frame order.  When a worker dies, the pool is
    rebuilt and the frames that were in flight are measured again one at a
    time: the frame that kills a worker on its own gets a ``worker died``
    row, the others their measurement.
    """

    def __init__(self, detector, jobs: int | None = None):
        self.detector = detector
        self.jobs = default_jobs() if jobs is None else int(jobs)
        if self.jobs < 1:
            raise ValueError(f"the number of jobs must be at least 1, got {jobs}")

    def _pool(self, workers: int):
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        return ProcessPoolExecutor(max_workers=workers,
                                   mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_init_worker, initargs=(self.detector,))

    def run(self, tasks: Iterable[FrameTask], *, measurements: bool = False) -> Iterator:
        from concurrent.futures.process import BrokenProcessPool

        unit = self.detector.target.unit
        pool = self._pool(self.jobs)
        keep = measurements
        # The pool is rebuilt when a worker dies: submit to the current one.
        window = _Window(tasks, 4 * self.jobs, lambda task: _submit(pool, task, keep), unit)
        pending = window.pending
        clean = False
        try:
            while window.fill():
                task, job, _ = pending[0]
                if not isinstance(job, tuple):
                    try:
                        job = job.result()
                    except BrokenProcessPool:
                        codes = _exit_codes(pool)
                        pool.shutdown(wait=True)
                        pool = self._pool(self.jobs)
                        self._isolate(pending, codes, unit, keep)
                        continue
                pending.popleft()
                row, m = job
                yield (task, row, m) if measurements else row
            clean = True
        finally:
            if clean:
                pool.shutdown(wait=True)
            else:
                _terminate(pool)

    def _isolate(self, pending, codes, unit, keep) -> None:
        """Measure again, one at a time, the frames a dead worker took with it."""
        from concurrent.futures.process import BrokenProcessPool

        pool = None
        try:
            for entry in pending:
                job = entry[1]
                if isinstance(job, tuple):
                    continue
                if job.exception() is None:
                    entry[1] = job.result()
                    continue
                task = entry[0]
                pool = pool or self._pool(1)
                try:
                    entry[1] = pool.submit(_worker_measure, task, keep).result()
                except BrokenProcessPool:
                    code = _exit_codes(pool) or codes
                    pool.shutdown(wait=True)
                    pool = None
                    detail = f" (exit status {code[0]})" if code else ""
                    entry[1] = (fault_row(task.file, task.frame, task.time,
                                          f"{WORKER_DIED}: the process measuring this frame "
                                          f"ended abruptly{detail}", unit), None)
        except BaseException:
            if pool is not None:
                _terminate(pool)
            raise
        if pool is not None:
            pool.shutdown(wait=True)


def _submit(pool, task: FrameTask, keep: bool):
    """Submit a frame; a pool that a worker's death already broke gives a
    future that says so, which the runner handles like any other."""
    from concurrent.futures import Future
    from concurrent.futures.process import BrokenProcessPool

    try:
        return pool.submit(_worker_measure, task, keep)
    except BrokenProcessPool as exc:
        future = Future()
        future.set_exception(exc)
        return future


def _exit_codes(pool) -> list[int]:
    procs = getattr(pool, "_processes", None) or {}
    return [p.exitcode for p in list(procs.values()) if p.exitcode not in (None, 0)]


def _terminate(pool) -> None:
    """Stop a pool now, frames in flight and all (they will be measured on resume)."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    terminate = getattr(pool, "terminate_workers", None)  # Python 3.14
    try:
        if terminate is not None:
            terminate()
        else:
            for p in procs:
                if p.is_alive():
                    p.terminate()
        pool.shutdown(wait=True, cancel_futures=True)
    except Exception:
        pass


class DaskRunner:
    """Measure frames on an existing Dask distributed cluster.

    Parameters
    ----------
    detector : Detector
    address : str or distributed.Client
        The scheduler's address (``tcp://host:8786``), or a client.

    Notes
    -----
    The pixels are sent with each frame (the workers need not see this
    file system); each worker process builds its detector once.  phasepose
    must be installed on the workers.  A frame whose worker died gets the
    Dask scheduler's retries; if it still fails (``KilledWorker``) it is
    tried once more on its own, so that a frame merely in flight beside the
    culprit is measured, and the culprit gets a ``worker died`` row.
    """

    def __init__(self, detector, address):
        try:
            import distributed  # noqa: F401
        except ImportError:
            raise ValueError("--dask needs the optional 'dask' extra "
                             "(pip install 'phasepose[dask]')") from None
        self.detector = detector
        self.address = address

    def run(self, tasks: Iterable[FrameTask], *, measurements: bool = False) -> Iterator:
        from distributed import Client

        own = not isinstance(self.address, Client)
        try:
            client = Client(self.address, set_as_default=False) if own else self.address
        except (OSError, TimeoutError) as exc:
            raise ValueError(f"cannot reach the Dask scheduler at {self.address} "
                             f"({exc})") from None
        unit = self.detector.target.unit
        threads = sum(client.nthreads().values()) or 1
        window = _Window(tasks, 4 * threads,
                         lambda task: self._submit(client, task, measurements), unit)
        pending = window.pending
        try:
            while window.fill():
                entry = pending[0]
                task, job, tries = entry
                if isinstance(job, tuple):
                    row, m = job
                else:
                    m = None
                    try:
                        row, m = job.result()
                    except Exception as exc:
                        if type(exc).__name__ == "KilledWorker":
                            if tries == 0:
                                # Try it again on its own: let the other frames in flight
                                # settle first (none is submitted meanwhile, the window
                                # being full), so that if this frame is the culprit it
                                # takes no innocent one with it a second time.
                                for other in pending:
                                    if other is not entry and not isinstance(other[1], tuple):
                                        try:
                                            other[1].result()  # read again when its turn comes
                                        except Exception:
                                            pass
                                entry[1], entry[2] = self._submit(client, task, measurements), 1
                                continue
                            row = fault_row(task.file, task.frame, task.time,
                                            f"{WORKER_DIED}: the Dask workers measuring this "
                                            "frame died", unit)
                        elif isinstance(exc, (OSError, TimeoutError)) or \
                                type(exc).__name__ in ("CancelledError", "CommClosedError"):
                            raise ValueError(f"lost the Dask cluster at {self.address} "
                                             f"({type(exc).__name__}: {exc})") from None
                        else:
                            row = fault_row(task.file, task.frame, task.time,
                                            f"{ERROR}: {type(exc).__name__}: {exc}", unit)
                pending.popleft()
                yield (task, row, m) if measurements else row
        finally:
            futures = [e[1] for e in pending if not isinstance(e[1], tuple)]
            if futures:
                try:
                    client.cancel(futures)
                except Exception:
                    pass
            if own:
                client.close()

    def _submit(self, client, task, keep):
        return client.submit(_dask_measure, self.detector, task, keep, pure=False)


# -- progress ----------------------------------------------------------------------------
class Progress:
    """A one-line progress bar with frames per second and an ETA, on a terminal.

    Parameters
    ----------
    stream : text stream
        Where to draw (standard error); nothing is drawn unless it is a
        terminal.
    """

    def __init__(self, stream=None, *, min_interval: float = 0.1):
        self.stream = sys.stderr if stream is None else stream
        self.enabled = bool(getattr(self.stream, "isatty", lambda: False)())
        self.min_interval = min_interval
        self._last_draw = 0.0
        self._history: collections.deque = collections.deque()
        self._drawn = False

    def update(self, summary: "CampaignSummary", total: int, *, force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        self._history.append((now, summary.measured))
        while len(self._history) > 2 and now - self._history[0][0] > 10.0:
            self._history.popleft()
        if not force and now - self._last_draw < self.min_interval:
            return
        self._last_draw = now
        self._draw(self._line(summary, total, now))

    def _line(self, summary, total, now) -> str:
        done = summary.measured + summary.skipped
        total = max(total, done)
        t0, n0 = self._history[0]
        rate = (summary.measured - n0) / (now - t0) if now > t0 else 0.0
        left = total - done
        eta = _clock(left / rate) if rate > 0 else "--:--"
        frac = done / total if total else 1.0
        width = shutil.get_terminal_size((80, 24)).columns
        tail = f" {rate:6.1f} frames/s  ETA {eta}"
        if summary.not_valid or summary.unreadable:
            tail += f"  {summary.not_valid + summary.unreadable} not valid"
        head = f"{done}/{total} {100 * frac:5.1f}% "
        bar_w = max(5, min(40, width - len(head) - len(tail) - 3))
        fill = int(round(frac * bar_w))
        return (head + "|" + "█" * fill + "·" * (bar_w - fill) + "|" + tail)[:width - 1]

    def _draw(self, line: str) -> None:
        self.stream.write("\r" + line + "\x1b[K")
        self.stream.flush()
        self._drawn = True

    def clear(self) -> None:
        """Erase the bar (before printing a message)."""
        if self.enabled and self._drawn:
            self.stream.write("\r\x1b[K")
            self.stream.flush()
            self._drawn = False

    def close(self, summary: "CampaignSummary | None" = None) -> None:
        if not self.enabled:
            return
        self.clear()
        if summary is not None:
            rate = summary.measured / summary.seconds if summary.seconds > 0 else 0.0
            tracked = f" ({summary.tracked} tracked)" if summary.tracked else ""
            self.stream.write(f"phasepose: {summary.measured} frames measured in "
                              f"{_clock(summary.seconds)} ({rate:.1f} frames/s), "
                              f"{summary.skipped} already done; {summary.valid} valid{tracked}, "
                              f"{summary.not_valid} not valid, {summary.unreadable} "
                              "unreadable\n")
            self.stream.flush()


def _clock(seconds: float) -> str:
    s = int(round(seconds))
    h, rem = divmod(s, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m:02d}:{s:02d}"


# -- the campaign ----------------------------------------------------------------------------
@dataclass
class CampaignSummary:
    """Counts of a campaign run.

    ``measured`` frames were measured by this run, ``skipped`` were already in
    the tables; ``valid``, ``not_valid`` and ``unreadable`` count both;
    ``tracked`` counts the valid frames of this run whose position was
    tracked (``track=True``).
    """

    measured: int = 0
    skipped: int = 0
    valid: int = 0
    not_valid: int = 0
    unreadable: int = 0
    tracked: int = 0
    seconds: float = 0.0

    @property
    def frames(self) -> int:
        return self.measured + self.skipped

    @property
    def exit_status(self) -> int:
        """SPEC section 4: 0 all valid, 1 some not valid, 2 some unreadable."""
        if self.unreadable:
            return 2
        return 1 if self.not_valid else 0

    def _count(self, status: int) -> None:
        if status == VALID:
            self.valid += 1
        elif status == UNREADABLE_STATUS:
            self.unreadable += 1
        else:
            self.not_valid += 1


def run_campaign(inputs, detector, *, tables=(), jobs: int | None = None,
                 dask=None, track=False, on_row: Callable[[dict], None] | None = None,
                 progress: Progress | None = None, sync_interval: float = 1.0,
                 sync_rows: int = 1000) -> CampaignSummary:
    """Measure every frame of ``inputs`` that the tables do not hold yet.

    Parameters
    ----------
    inputs : iterable of path-like
        Files, folders, glob patterns, TIFF stacks, videos (:func:`expand_inputs`).
    detector : Detector
        The detector every worker measures with (sent to each worker).
    tables : sequence of CsvTable or ParquetTable
        Where rows go; a frame is measured unless every table holds it, and
        each table receives the rows it lacks.  They are closed on return.
    jobs : int, optional
        Worker processes on this machine (default: all cores); 1 measures in
        this process.  Ignored with ``dask``.
    dask : str or distributed.Client, optional
        Send the frames to this Dask cluster instead.
    track : bool or TrackingPolicy
        Track, through each sequence (a stack, a video, the images of a
        folder), the frames whose code cannot be read but whose lattice
        phase follows on from the previous frames' (:mod:`phasepose.tracking`,
        with this policy, or the default one for True).  Frames are still
        measured in parallel; the tracking itself runs here, in frame order.
        After a resume, tracking starts cold at the first frame measured.
    on_row : callable, optional
        Called with each row, in frame order, as soon as it is known (with
        ``track``, the rows of a run of tracked frames once the run is kept
        or refused).
    progress : Progress, optional
    sync_interval, sync_rows : float, int
        Rows are made durable at least this often (seconds) and every this
        many rows.

    Returns
    -------
    CampaignSummary

    Raises
    ------
    ValueError
        Bad inputs (an empty folder, a pattern that matches nothing), a
        Dask cluster that cannot be reached.
    TableError
        A table cannot be written (a full disk), or it holds rows measured
        with other settings (:func:`claim_table`); what was written is kept.
    KeyboardInterrupt
        Passed on after the rows already measured are written.
    """
    start = time.monotonic()
    tables = list(tables)
    try:
        for t in tables:
            claim_table(t, detector, track=bool(track))
        paths = expand_inputs(inputs)
        summary = CampaignSummary()
        if tables:
            done = _Done(tables)
        else:
            done = ()

        def on_skip(key):
            summary.skipped += 1
            summary._count(done.status(key))

        source = FrameSource(paths, done, load_files=dask is not None, on_skip=on_skip)
        if dask is not None:
            runner = DaskRunner(detector, dask)
        elif (jobs or default_jobs()) == 1 or source.total < 3:
            runner = InlineRunner(detector)
        else:
            runner = LocalRunner(detector, jobs)
        if track:
            from .tracking import SequenceTracker, TrackingPolicy

            policy = track if isinstance(track, TrackingPolicy) else None
            tracker = SequenceTracker(detector, policy)
            rows = tracker.run(runner.run(source, measurements=True))
        else:
            rows = runner.run(source)
        last_sync = time.monotonic()
        try:
            for row in rows:
                for t in tables:
                    t.append(row)
                summary.measured += 1
                summary._count(row_status(row))
                summary.tracked += bool(row["tracked"])
                if on_row is not None:
                    on_row(row)
                now = time.monotonic()
                if tables and (now - last_sync >= sync_interval
                               or any(t.pending >= sync_rows for t in tables)):
                    for t in tables:
                        t.sync()
                    last_sync = now
                if progress is not None:
                    summary.seconds = now - start
                    progress.update(summary, source.total)
        finally:
            rows.close()
    finally:
        errors = []
        for t in tables:
            try:
                t.close()
            except TableError as exc:
                errors.append(exc)
        if progress is not None:
            progress.clear()
    if errors:
        raise errors[0]
    summary.seconds = time.monotonic() - start
    return summary


class _Done:
    """Frames held by every table (those need not be measured again)."""

    def __init__(self, tables):
        self.tables = tables

    def __contains__(self, key) -> bool:
        return all(key in t.done for t in self.tables)

    def status(self, key) -> int:
        return self.tables[0].done[key]
