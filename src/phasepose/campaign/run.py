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
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable, Iterator

from .._files import atomic_write
from ..runners import (DaskRunner, InlineRunner, ProcessRunner, WorkerDied, check_jobs,
                       progress_bar)
from ..tables import (ERROR, UNREADABLE_STATUS, VALID, WORKER_DIED, TableError, fault_row,
                      row_status)
from .frames import FrameWork, detector_measure, measure_frame
from .sources import FrameSource, expand_inputs

__all__ = ["settings_record", "claim_table", "CampaignSummary", "run_campaign"]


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
    naming what differs.  A table that holds no row yet (new, or opened
    with ``overwrite``) takes the settings as they are, and so does one
    without the file (written before it existed).
    """
    side = Path(str(table.path) + ".settings.json")
    # Through JSON, so that tuples compare equal to the lists read back.
    record = json.loads(json.dumps(settings_record(detector, track=track), ensure_ascii=False))
    old = None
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
    if old == record:
        return  # nothing to write (and nothing to fail on a full disk)
    try:
        atomic_write(side, json.dumps(record, indent=1, sort_keys=True,
                                      ensure_ascii=False) + "\n")
    except OSError as exc:
        raise TableError(f"cannot write {side}: {exc.strerror or exc}") from None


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


def _runner(work: FrameWork, source: FrameSource, jobs, dask):
    if dask is not None:
        return DaskRunner(measure_frame, work, dask)
    if check_jobs(jobs) == 1 or source.total < 3:
        return InlineRunner(measure_frame, work)
    return ProcessRunner(measure_frame, work, jobs, narrow_floats=True)


def _pairs(source) -> Iterator[tuple]:
    """Tasks as the runners take them: the pixels beside the task, not in it."""
    for task in source:
        if task.image is None:
            yield task, None
        else:
            yield replace(task, image=None), task.image


def _triples(outcomes, unit: str) -> Iterator[tuple]:
    """``(task, row, measurement)`` per frame, in order, from the runner's outcomes."""
    for o in outcomes:
        task = o.item if o.array is None else replace(o.item, image=o.array)
        if o.error is None:
            row, m = o.value
        elif isinstance(o.error, WorkerDied):
            what = "the process measuring this frame" if o.error.where == "process" \
                else "the Dask workers measuring this frame"
            detail = f" (exit status {o.error.exitcode})" if o.error.exitcode is not None \
                else ""
            verb = "ended abruptly" if o.error.where == "process" else "died"
            row, m = fault_row(task.file, task.frame, task.time,
                               f"{WORKER_DIED}: {what} {verb}{detail}", unit), None
        else:
            row, m = fault_row(task.file, task.frame, task.time,
                               f"{ERROR}: {type(o.error).__name__}: {o.error}", unit), None
        yield task, row, m


def run_campaign(inputs, detector, *, tables=(), jobs: int | None = None,
                 dask=None, track=False, on_row: Callable[[dict], None] | None = None,
                 progress: bool = False, sync_interval: float = 1.0,
                 sync_rows: int = 1000, measure: Callable = detector_measure
                 ) -> CampaignSummary:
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
        or refused).  Print from it with ``tqdm.write`` when ``progress``.
    progress : bool
        Draw a progress bar (tqdm) on standard error, when it is a terminal.
    sync_interval, sync_rows : float, int
        Rows are made durable at least this often (seconds) and every this
        many rows.
    measure : callable, optional
        ``measure(detector, task, image) -> Measurement``, at module level,
        run in the workers (default: :func:`~.frames.detector_measure`).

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
        for t in tables:
            claim_table(t, detector, track=bool(track))
        done = _Done(tables)

        def on_skip(key):
            summary.skipped += 1
            summary._count(done.status(key))

        source = FrameSource(expand_inputs(inputs), done, load_files=dask is not None,
                             on_skip=on_skip)
        work = FrameWork(detector, measure, keep=bool(track))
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
    triples = _triples(runner.map(_pairs(source)), work.detector.target.unit)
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
