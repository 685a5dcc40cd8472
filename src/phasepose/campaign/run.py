"""The campaign itself: frames in, rows out, tables kept, counts summed.

:func:`run_campaign` ties the parts together: the frames
(:mod:`.sources`), the work of one frame (:mod:`.frames`), a runner
(:mod:`phasepose.runners`: this process, local worker processes or a Dask
cluster), the optional tracking (:mod:`phasepose.tracking`) and the tables
(:mod:`phasepose.tables`).
"""

from __future__ import annotations

import contextlib
import json
import signal
import threading
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Callable, Iterator

from .._files import atomic_write
from ..runners import (DaskRunner, InlineRunner, ProcessRunner, WorkerDied, check_jobs,
                       progress_bar)
from ..stack import ContinuityRule
from ..tables import (ERROR, UNREADABLE_STATUS, VALID, WORKER_DIED, TableError, fault_row,
                      row_status)
from .chunks import ChunkWork, FileBlock, FrameChunk, chunked, measure_chunk
from .frames import FrameWork, detector_measure, measure_frame
from .sources import FrameSource, expand_inputs

__all__ = ["settings_record", "claim_table", "CampaignSummary", "run_campaign"]


def settings_record(detector, *, track: bool = False, continuity: bool = False,
                    rule: ContinuityRule | None = None) -> dict:
    """What a table's rows are measured with: the target's descriptor, the
    detector's whole configuration, whether sequences are tracked through
    occlusions (``track``) and measured with continuity (``continuity``).

    A continuity ``rule`` other than the default :class:`ContinuityRule` is
    recorded too, as ``continuity_rule`` (its fields); the default one is
    not, so that tables written before the rule was recorded resume."""
    record = {"target": detector.target.to_descriptor(), "detector": detector.config.to_dict(),
              "track": bool(track), "continuity": bool(continuity)}
    if continuity and rule is not None and rule != ContinuityRule():
        record["continuity_rule"] = asdict(rule)
    return record


def claim_table(table, detector, *, track: bool = False, continuity: bool = False,
                rule: ContinuityRule | None = None) -> None:
    """Record beside a table the settings it is measured with, or check them on resume.

    The settings (:func:`settings_record`: the target descriptor, every
    detector option, tracking, continuity) go to ``TABLE.settings.json``.  Resuming a
    table that holds rows measured with other settings would mix two kinds
    of measurement in one table: it is refused with a :class:`TableError`
    naming what differs.  A table that holds no row yet (new, or opened
    with ``overwrite``) takes the settings as they are, and so does one
    without the file (written before it existed).
    """
    side = Path(str(table.path) + ".settings.json")
    # Through JSON, so that tuples compare equal to the lists read back.
    record = json.loads(json.dumps(settings_record(detector, track=track, continuity=continuity,
                                                   rule=rule), ensure_ascii=False))
    old = None
    if table.rows_written and side.exists():
        try:
            old = json.loads(side.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            old = None
    if isinstance(old, dict) and old != record:
        names = _differing(old, record)
        if "detector" in names and isinstance(old.get("detector"), dict) \
                and isinstance(record.get("detector"), dict):
            names.remove("detector")
            names += _differing(old["detector"], record["detector"])
        names = names or ["format"]
        raise TableError(f"{table.path} holds measurements made with other settings "
                         f"({', '.join(names)} differ, see {side.name}): give the same "
                         "options, another table, or --overwrite")
    if old == record:
        return  # nothing to write (and nothing to fail on a full disk)
    try:
        atomic_write(side, json.dumps(record, indent=1, sort_keys=True,
                                      ensure_ascii=False) + "\n")
    except OSError as exc:
        raise TableError(f"cannot write {side}: {exc.strerror or exc}") from None


def _differing(old: dict, new: dict) -> list[str]:
    """The keys whose values differ between two settings records, those present in only
    one of them included (a camera recorded on one side only, say)."""
    keys = list(new) + [k for k in old if k not in new]
    return [k for k in keys if old.get(k) != new.get(k)]


@dataclass
class CampaignSummary:
    """Counts of a campaign run.

    ``measured`` frames were measured by this run, ``skipped`` were already in
    the tables; ``valid``, ``not_valid`` and ``unreadable`` count both;
    ``tracked`` counts the valid frames of this run whose position was
    tracked (``track=True``); ``dropped`` lists what the tables' readers
    dropped as damaged when they were opened (their frames are measured
    again).
    """

    measured: int = 0
    skipped: int = 0
    valid: int = 0
    not_valid: int = 0
    unreadable: int = 0
    tracked: int = 0
    seconds: float = 0.0
    dropped: tuple = ()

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


@contextlib.contextmanager
def _interrupts_deferred():
    """Let the tables be closed (their last rows written, a journal merged) whole: a
    Ctrl-C or SIGTERM meanwhile is held back, and raised as KeyboardInterrupt after."""
    hit: list = []
    if threading.current_thread() is not threading.main_thread():
        yield hit
        return
    old = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    for sig in old:
        signal.signal(sig, lambda signum, frame: hit.append(signum))
    try:
        yield hit
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


class _Done:
    """Frames held by every table (those need not be measured again)."""

    def __init__(self, tables):
        self.tables = tables

    def __contains__(self, key) -> bool:
        return bool(self.tables) and all(key in t.done for t in self.tables)

    def status(self, key) -> int:
        return self.tables[0].done[key]


def _runner(work, source: FrameSource, jobs, dask):
    fn = measure_chunk if isinstance(work, ChunkWork) else measure_frame
    if dask is not None:
        return DaskRunner(fn, work, dask)
    if check_jobs(jobs) == 1 or source.total < 3:
        return InlineRunner(fn, work)
    # Chunks are large: in flight, the one each worker measures, the next, and one more.
    window = 3 * check_jobs(jobs) if fn is measure_chunk else None
    return ProcessRunner(fn, work, jobs, narrow_floats=True, window=window)


def _pairs(source) -> Iterator[tuple]:
    """Tasks as the runners take them: the pixels beside the task, not in it."""
    for task in source:
        if task.image is None:
            yield task, None
        else:
            yield replace(task, image=None), task.image


def _frames(outcomes) -> Iterator[tuple]:
    """``(task, array, value, error, chunk)`` per frame, the outcomes of chunks taken
    apart (``chunk``: the frame's chunk, or None)."""
    for o in outcomes:
        if not isinstance(o.item, FrameChunk):
            yield o.item, o.array, o.value, o.error, None
            continue
        # A FileBlock's frames were read by the worker: none here.
        images = iter(() if o.array is None or isinstance(o.array, FileBlock) else o.array)
        values = o.value if o.error is None else [None] * len(o.item)
        for task, has_image, value in zip(o.item.tasks, o.item.has_image, values, strict=True):
            yield task, next(images, None) if has_image else None, value, o.error, o.item


def _triples(outcomes, unit: str) -> Iterator[tuple]:
    """``(task, row, measurement)`` per frame, in order, from the runner's outcomes."""
    for item, array, value, error, chunk in _frames(outcomes):
        task = item if array is None else replace(item, image=array)
        if error is None:
            row, m = value
        elif isinstance(error, WorkerDied):
            what = "frame" if chunk is None or len(chunk) == 1 else \
                f"frame's chunk ({len(chunk)} frames from {_label(chunk.tasks[0])})"
            what = f"the process measuring this {what}" if error.where == "process" \
                else f"the Dask workers measuring this {what}"
            detail = f" (exit status {error.exitcode})" if error.exitcode is not None \
                else ""
            verb = "ended abruptly" if error.where == "process" else "died"
            row, m = fault_row(task.file, task.frame, task.time,
                               f"{WORKER_DIED}: {what} {verb}{detail}", unit), None
        else:
            row, m = fault_row(task.file, task.frame, task.time,
                               f"{ERROR}: {type(error).__name__}: {error}", unit), None
        yield task, row, m


def _label(task) -> str:
    return f"{task.file} frame {task.frame}" if task.sequence == task.file else task.file


def run_campaign(inputs, detector, *, tables=(), jobs: int | None = None,
                 dask=None, track=False, continuity: bool = True,
                 on_row: Callable[[dict], None] | None = None,
                 progress: bool = False, sync_interval: float = 1.0,
                 sync_rows: int = 1000, measure: Callable = detector_measure,
                 rule=None) -> CampaignSummary:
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
    continuity : bool
        Measure the consecutive frames of each sequence together, in chunks
        (:mod:`.chunks`), each chunk one stream of
        :meth:`~phasepose.Detector.measure_stack`: a frame that follows a
        valid one is measured from its lattice and code (``tracked`` rows),
        the code read again as :class:`~phasepose.stack.ContinuityRule`
        says (default, as in ``phasepose measure``); False: every frame is
        measured on its own.
    rule : ContinuityRule, optional
        The continuity rule (default: ``ContinuityRule()``).
    on_row : callable, optional
        Called with each row, in frame order, as soon as it is known (with
        ``track``, the rows of a run of tracked frames once the run is kept
        or refused).  Print from it with ``tqdm.write`` when ``progress``.
    progress : bool
        Draw a progress bar (tqdm) on standard error, when it is a terminal.
    sync_interval, sync_rows : float, int
        Rows are made durable at least this often (seconds) and every this
        many rows.
    measure : callable, optional
        ``measure(detector, task, image) -> Measurement``, at module level,
        run in the workers (default: :func:`~.frames.detector_measure`).
        Given, every frame is measured by it, on its own (with continuity,
        in chunks of one frame): a test device, to make frames slow or a
        worker die.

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
    WorkerStartupError
        The worker processes could not start; nothing was measured.
    KeyboardInterrupt
        Passed on after the rows already measured are written.
    """
    start = time.monotonic()
    tables = list(tables)
    summary = CampaignSummary(dropped=tuple(d for t in tables for d in t.dropped))
    bar = None
    try:
        continuity = bool(continuity)
        for t in tables:
            claim_table(t, detector, track=bool(track), continuity=continuity, rule=rule)
        done = _Done(tables)

        def on_skip(key):
            summary.skipped += 1
            summary._count(done.status(key))

        # The workers read a whole TIFF stack's frames from its block of pixels
        # themselves, when they measure it in chunks on this machine (the tracker
        # needs the pixels here).
        blocks = continuity and dask is None and not track and measure is detector_measure
        source = FrameSource(expand_inputs(inputs), done, load_files=dask is not None,
                             on_skip=on_skip, blocks=blocks)
        work = FrameWork(detector, measure, keep=bool(track))
        if continuity:
            work = ChunkWork(work, rule)
        bar = progress_bar(source.total, desc="phasepose", unit="frame", enabled=progress)
        with _runner(work, source, jobs, dask) as runner:
            _drive(runner, source, work, tables, summary, bar, track, on_row,
                   sync_interval, sync_rows)
    finally:
        if bar is not None:
            bar.close()
        errors = []
        with _interrupts_deferred() as interrupted:
            for t in tables:
                try:
                    t.close()
                except TableError as exc:
                    errors.append(exc)
        if interrupted:
            raise KeyboardInterrupt
    if errors:
        raise errors[0]
    summary.seconds = time.monotonic() - start
    return summary


def _drive(runner, source, work, tables, summary, bar, track, on_row, sync_interval,
           sync_rows) -> None:
    """Run the frames through ``runner`` (and the tracker) into the tables."""
    pairs = _pairs(source)
    if isinstance(work, ChunkWork):
        # A measure function of its own measures each frame on its own: chunks of one.
        pairs = chunked(pairs, single=work.work.measure is not detector_measure)
        work = work.work
    triples = _triples(runner.map(pairs), work.detector.target.unit)
    target = work.detector.target
    if not getattr(target, "absolute", True):
        from ..unwrap import unwrap_rows

        # A periodic target: each sequence unwrapped by continuity instead of tracked.
        rows = unwrap_rows(((task.sequence, task.position, row) for task, row, _ in triples),
                           target.period, work.detector.mirrored)
    elif track:
        from ..tracking import SequenceTracker, TrackingPolicy

        policy = track if isinstance(track, TrackingPolicy) else None
        rows = SequenceTracker(work.detector, policy).run(triples)
    else:
        rows = (row for _, row, _ in triples)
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
            if bar.total is not None and bar.total < source.total:
                bar.total = source.total
            if summary.not_valid or summary.unreadable:
                bar.set_postfix_str(f"{summary.not_valid + summary.unreadable} not valid",
                                    refresh=False)
            bar.update(summary.frames - bar.n)
    except BaseException:
        runner.terminate()  # frames in flight are measured again on resume
        raise
    finally:
        rows.close()
