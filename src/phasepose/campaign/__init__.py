"""Measurement campaigns: many frames in, one resumable table out.

A stage calibration or a stability study is thousands to millions of frames,
recorded as folders of images, multi-page TIFF stacks or videos.  This
package turns them into a table with one row per frame, in separable parts:

* **sources** (:mod:`.sources`): files, folders, globs, TIFF stacks and
  videos become a stream of :class:`FrameTask` with a ``(file, frame)`` key
  and a timestamp; a frame that cannot be read, or that has another size
  than its stack, becomes a task that says why;
* **the work of one frame** (:mod:`.frames`): a row, never an exception;
* **runners** (:mod:`phasepose.runners`, the package's one execution layer):
  this process, worker processes of this machine or an existing Dask
  cluster, each worker building its detector once, rows given back in frame
  order; a worker that dies gives its frame a row that says so;
* **tables** (:mod:`phasepose.tables`, whose names are re-exported here):
  append rows, flushed and fsynced in batches, under a lock; reopened, they
  tell which frames are done, after dropping (and naming) damaged rows;
* **chunks** (:mod:`.chunks`): with continuity (the default), the consecutive
  frames of a sequence go to a worker together, measured as one stream of
  :meth:`~phasepose.Detector.measure_stack`;
* **orchestration** (:mod:`.run`): :func:`run_campaign` ties them together:
  rerunning the same campaign skips what the tables hold, so an interrupted
  run loses at most the frames that were in flight; with ``track``, the rows
  pass through a :class:`~phasepose.tracking.SequenceTracker`.

The ``phasepose measure`` command is a thin layer over it.
"""

from ..runners import (DaskRunner, InlineRunner, ProcessRunner, WorkerStartupError,
                       default_jobs)
from ..tables import (COLUMNS, ERROR, UNREADABLE, UNREADABLE_STATUS, VALID, WORKER_DIED,
                      WRONG_SIZE, CsvTable, ParquetTable, TableError, fault_row,
                      measurement_row, open_table, read_table, row_status)
from .frames import FrameWork, detector_measure, measure_frame
from .run import CampaignSummary, claim_table, run_campaign, settings_record
from .sources import INSPECT_SUFFIXES, FrameSource, FrameTask, expand_inputs

__all__ = [
    "COLUMNS",
    "settings_record",
    "claim_table",
    "FrameTask",
    "FrameSource",
    "expand_inputs",
    "INSPECT_SUFFIXES",
    "measurement_row",
    "fault_row",
    "FrameWork",
    "measure_frame",
    "detector_measure",
    "InlineRunner",
    "ProcessRunner",
    "DaskRunner",
    "WorkerStartupError",
    "default_jobs",
    "CsvTable",
    "ParquetTable",
    "open_table",
    "read_table",
    "TableError",
    "CampaignSummary",
    "run_campaign",
    "ERROR",
    "UNREADABLE",
    "UNREADABLE_STATUS",
    "VALID",
    "WORKER_DIED",
    "WRONG_SIZE",
    "row_status",
]
