"""The campaign table: its columns, its rows, and resumable CSV and Parquet files.

One row per frame, keyed by ``(file, frame)``.  :class:`CsvTable` appends
rows and makes them durable in batches (written, then fsynced), under a file
lock that refuses a second writer; reopened, it says which frames it holds,
cuts off a last row that a crash left half written and drops (and names)
damaged rows.  :class:`ParquetTable` journals its rows in such a CSV and
merges them into the Parquet file when closed.  :func:`read_table` reads
either back with typed values.

:func:`read_csv` is the package's one validating CSV reader: every field of
every row is parsed; a damaged row is dropped and named, and the rows after
it are kept.  The experiments' tables (:mod:`phasepose.experiments.runner`)
are read with it too.
"""

from __future__ import annotations

import collections
import csv
import io
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ._files import atomic_write, fsync_dir, temporary_beside
from .measurement import POSE_3D_FIELDS as POSE_KEYS  # the 6-DoF keys of a row

__all__ = [
    "COLUMNS",
    "POSE_COLUMNS",
    "measurement_row",
    "fault_row",
    "row_status",
    "CsvTable",
    "ParquetTable",
    "open_table",
    "read_table",
    "read_csv",
    "TableError",
]

#: Columns of a campaign table, in order.  ``file`` is the source (an image
#: file, a TIFF stack or a video) and ``frame`` the frame's index in it (0
#: for a single image); ``time`` is in seconds: the file's modification time
#: (since the epoch) for single images, the time from the first frame for a
#: stack or a video (empty when the file does not say).  ``u_*`` are the
#: standard uncertainties, ``bit_errors_*`` the decoded bits that disagree
#: with the code at the decoded place, ``margin_*`` that place's log-odds
#: (nats) over the second best.  ``tracked`` says that the position was
#: carried over from the previous frames by phase continuity (``measure
#: --track``, :mod:`phasepose.tracking`), not decoded from the frame's code:
#: its ``bit_errors_*`` and ``margin_*`` are then empty.
COLUMNS = ("file", "found", "valid", "x", "y", "theta", "pixel_size", "unit",
           "u_x", "u_y", "u_theta", "frame", "time", "bit_errors_x", "bit_errors_y",
           "margin_x", "margin_y", "tracked", "absolute", "unwrapped", "reason")

_KINDS = {"file": "str", "unit": "str", "reason": "str", "found": "bool", "valid": "bool",
          "tracked": "bool", "absolute": "bool", "unwrapped": "bool", "frame": "int",
          "bit_errors_x": "int", "bit_errors_y": "int"}

# -- the 6-DoF columns (SPEC section 6) ---------------------------------------------
#: The 6-DoF keys of SPEC section 6 (and of ``measure --json``) whose value is a
#: vector, flattened in a table into one column per component: ``rvec`` is
#: ``rvec_x, rvec_y, rvec_z``.
_POSE_VECTORS = ("rvec", "tvec", "rvec_alt", "tvec_alt", "u_rvec", "u_tvec")
#: Where each 6-DoF column comes from: (key of the row, component or None).
_POSE_SOURCES = {f"{k}_{a}": (k, i) for k in _POSE_VECTORS[:4] for i, a in enumerate("xyz")}
_POSE_SOURCES.update({"tilt": ("tilt", None), "ambiguous": ("ambiguous", None)})
_POSE_SOURCES.update({f"{k}_{a}": (k, i) for k in _POSE_VECTORS[4:] for i, a in enumerate("xyz")})
_POSE_SOURCES["u_tilt"] = ("u_tilt", None)
#: Columns a table measured with a camera (``measure --focal-px``) has after
#: :data:`COLUMNS`: the 6-DoF keys of SPEC section 6 with their vectors
#: flattened (``rvec_x, rvec_y, rvec_z`` for ``rvec``).  ``rvec*`` and
#: ``u_rvec_*`` are in rad, ``tvec*`` and ``u_tvec_*`` in the table's unit
#: (``tvec_z``, ``tvec_alt_z`` and ``u_tvec_z`` empty for a telecentric camera),
#: ``tilt`` and ``u_tilt`` in rad; all empty where the frame is not valid.  A
#: table measured without a camera has none of these columns: it is the table
#: of :data:`COLUMNS` alone, as before.
POSE_COLUMNS = tuple(_POSE_SOURCES)
_POSE_TABLE = COLUMNS + POSE_COLUMNS
_KIND = {c: _KINDS.get(c, "float") for c in _POSE_TABLE}
_KIND["ambiguous"] = "bool"

# Why a frame has no measurement: the first word(s) of its reason.
UNREADABLE = "unreadable"
WRONG_SIZE = "wrong size"
WORKER_DIED = "worker died"
ERROR = "error"

# Status of a frame for the exit status: valid, not valid, unreadable.
VALID, NOT_VALID, UNREADABLE_STATUS = 0, 1, 2


# -- rows ------------------------------------------------------------------------
def _num(v):
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _time(t):
    """A frame time, to the nanosecond: ``3 * 0.05`` is written ``0.15``, not
    ``0.15000000000000002`` (a file time since the epoch keeps its every digit)."""
    t = _num(t)
    return None if t is None else round(t, 9)


def measurement_row(file: str, frame: int, time_s: float | None, m) -> dict:
    """The table row of one :class:`~phasepose.measurement.Measurement`.

    A tracked measurement (:meth:`~phasepose.Detector.track`) has no bits of
    its own: its ``bit_errors_*`` and ``margin_*`` are empty.
    """
    codes = {} if m.tracked else {c.axis: c for c in m.bits}
    row = {"file": file, "found": bool(m.found), "valid": bool(m.valid), "x": _num(m.x),
           "y": _num(m.y), "theta": _num(m.theta), "pixel_size": _num(m.pixel_size),
           "unit": m.unit, "u_x": _num(m.uncertainty.x), "u_y": _num(m.uncertainty.y),
           "u_theta": _num(m.uncertainty.theta), "frame": int(frame), "time": _time(time_s)}
    for axis in ("x", "y"):
        c = codes.get(axis)
        row["bit_errors_" + axis] = None if c is None or c.disagreements is None \
            else int(c.disagreements)
        row["margin_" + axis] = None if c is None else _num(c.margin)
    row["tracked"] = bool(m.tracked)
    # A periodic target's x and y are known modulo a period (SPEC section 7);
    # a campaign unwraps its sequences (phasepose.unwrap) and flags those rows.
    row["absolute"] = bool(m.absolute)
    row["unwrapped"] = False
    row["reason"] = None if m.reason is None else _one_line(m.reason)
    if getattr(m, "camera", None) is not None:  # the 6-DoF keys of SPEC section 6
        row.update(_pose_3d_keys(m))
    return row


def _pose_3d_keys(m) -> dict:
    """``rvec``, ``tvec`` (z None telecentric), ``tilt``, ``ambiguous``, ``rvec_alt`` and
    their uncertainties; None where the measurement has none (not valid)."""
    def vec(v):
        return None if v is None else [_num(x) for x in v]

    return {"rvec": vec(m.rvec), "tvec": vec(m.tvec), "tilt": _num(m.tilt),
            "ambiguous": None if m.ambiguous is None else bool(m.ambiguous),
            "rvec_alt": vec(m.rvec_alt), "tvec_alt": vec(m.tvec_alt),
            "u_rvec": vec(m.u_rvec), "u_tvec": vec(m.u_tvec), "u_tilt": _num(m.u_tilt)}


def fault_row(file: str, frame: int, time_s: float | None, reason: str, unit: str, *,
              pose_3d: bool = False) -> dict:
    """The row of a frame that was not measured, and why (with ``pose_3d``, a frame of
    a measurement with a camera: its 6-DoF keys are there, empty)."""
    row = dict.fromkeys(COLUMNS + (POSE_KEYS if pose_3d else ()))
    row.update(file=file, frame=int(frame), time=_time(time_s), found=False, valid=False,
               unit=unit, tracked=False, reason=_one_line(reason))
    return row


def has_pose_3d(row: dict) -> bool:
    """The row is of a measurement with a camera: it has the 6-DoF keys (nested, as
    :func:`measurement_row` makes them, or flattened, as a table holds them)."""
    return "tilt" in row


def _cell(row: dict, column: str):
    """The value of ``column`` in ``row``: its own, or a 6-DoF column's component of
    the row's vector (``rvec_x`` of ``rvec``)."""
    if column in row or column not in _POSE_SOURCES:
        return row.get(column)
    key, i = _POSE_SOURCES[column]
    value = row.get(key)
    return value if i is None or value is None else value[i]


def row_status(row: dict) -> int:
    """VALID, NOT_VALID or UNREADABLE_STATUS (what the exit status is made of)."""
    if row.get("valid"):
        return VALID
    reason = row.get("reason") or ""
    return UNREADABLE_STATUS if reason.startswith(UNREADABLE + ":") else NOT_VALID


# -- tables ---------------------------------------------------------------------------
class TableError(ValueError):
    """A table cannot be opened or written; the message says which and why."""


def _format(value) -> str:
    if value is None:
        return ""
    if isinstance(value, (bool, np.bool_)):
        return str(bool(value))
    if isinstance(value, float):
        return repr(float(value))  # the shortest text that reads back the same float
    return str(value)


def _parse(kind: str, text: str):
    """A cell as its kind: str, bool, int, float (finite only, as written), or auto
    (the experiments' columns: a bool, an int, a float, else the text)."""
    if text == "":
        return None
    if kind == "str":
        return text
    if kind == "bool":
        if text in ("True", "true", "1"):
            return True
        if text in ("False", "false", "0"):
            return False
        raise ValueError("not True or False")
    if kind == "int":
        return int(text)
    if kind == "auto":
        return _guess(text)
    v = float(text)
    if not math.isfinite(v):
        raise ValueError("not a finite number")
    return v


def _guess(text: str):
    if text in ("True", "False"):
        return text == "True"
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


_KIND_WORDS = {"bool": "True or False", "int": "an integer", "float": "a finite number"}


@dataclass
class _Scan:
    """What a validating read of a CSV found."""

    rows: list = field(default_factory=list)  # (row dict, raw bytes of its record)
    dropped: list = field(default_factory=list)  # "line N: why"
    end: int = 0  # where the complete records end
    unfinished: bool = False  # a last record cut short (what a crash leaves)


def _record_end(data: bytes, pos: int) -> int | None:
    """Where the record at ``pos`` ends (after its line break), or None if it is not
    finished.  A quoted field may hold line breaks (a file name with a newline): a
    record ends at the first line break outside quotes."""
    end = data.find(b"\n", pos)
    while end >= 0 and data.count(b'"', pos, end) % 2:
        end = data.find(b"\n", end + 1)
    return None if end < 0 else end + 1


def _parse_record(raw: bytes, columns, kinds) -> dict:
    """One record, every field parsed and checked; ValueError says what is wrong."""
    if b"\x00" in raw:
        raise ValueError("a NUL byte")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ValueError("not UTF-8 text") from None
    try:
        records = list(csv.reader(io.StringIO(text, newline=""), strict=True))
    except csv.Error as exc:
        raise ValueError(f"not CSV ({exc})") from None
    if len(records) != 1:
        raise ValueError("not one record")
    cells = records[0]
    if len(cells) != len(columns):
        raise ValueError(f"{len(cells)} fields, not {len(columns)}")
    row = {}
    for c, v in zip(columns, cells, strict=True):
        kind = kinds.get(c, "auto")
        try:
            row[c] = _parse(kind, v)
        except ValueError:
            raise ValueError(f"{c} is not {_KIND_WORDS.get(kind, kind)}: {v[:30]!r}") from None
    return row


def _scan(data: bytes, start: int, columns, kinds, check=None) -> _Scan:
    scan = _Scan(end=start)
    pos, line = start, data.count(b"\n", 0, start) + 1
    while pos < len(data):
        end = _record_end(data, pos)
        first = data.find(b"\n", pos) + 1 or None  # the end of the record's first line
        try:
            if end is None:
                raise ValueError("unfinished")
            row = _parse_record(data[pos:end], columns, kinds)
            if check is not None:
                check(row)
        except ValueError as exc:
            if first is None:  # a last line cut short: what a crash leaves
                scan.unfinished = True
                break
            # Damage: that line only (a stray quote must not swallow the lines after it).
            scan.dropped.append(f"line {line}: {exc if end == first else 'not CSV'}")
            pos, line, scan.end = first, line + 1, first
            continue
        scan.rows.append((row, data[pos:end]))
        line += data.count(b"\n", pos, end)
        pos = scan.end = end
    return scan


def _check_campaign_row(row: dict) -> None:
    for c in ("file", "frame", "found", "valid", "tracked", "unit"):
        if row[c] is None:
            raise ValueError(f"{c} is empty")
    if row["frame"] < 0:
        raise ValueError(f"frame is negative: {row['frame']}")


def _dropped_message(path, dropped: list, what: str) -> str:
    n = len(dropped)
    more = f"; and {n - 1} more" if n > 1 else ""
    return (f"{path}: {n} damaged row{'s' if n > 1 else ''} dropped ({dropped[0]}{more})"
            f"{what}")


def read_csv(path, columns, kinds: dict, *, check=None,
             on_drop: Callable[[str], None] | None = None) -> list[dict]:
    """The rows of a CSV table with these columns, every field parsed (``kinds``:
    column -> str, bool, int, float or auto).

    A damaged row (a field of the wrong kind, a wrong number of fields, bytes
    that are not UTF-8 text, a NUL) is dropped and the rows after it are kept;
    ``on_drop`` is then called with one line naming how many and the first.
    An unfinished last line (a crash while it was written) is left out.

    Raises
    ------
    TableError
        If the header is not ``columns``.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise TableError(f"cannot read {path}: {exc.strerror or exc}") from None
    header = (",".join(columns) + "\n").encode()
    header_crlf = (",".join(columns) + "\r\n").encode()
    if not data or header.startswith(data) or header_crlf.startswith(data):
        return []
    if data.startswith(header_crlf):
        start = len(header_crlf)
    elif data.startswith(header):
        start = len(header)
    else:
        raise TableError(f"{path} is not a table with the columns expected "
                         f"({', '.join(columns[:3])}, ...)")
    scan = _scan(data, start, columns, kinds, check)
    if scan.dropped and on_drop is not None:
        on_drop(_dropped_message(path, scan.dropped, ""))
    return [r for r, _ in scan.rows]


def _encode_rows(rows: list[dict], columns=COLUMNS) -> bytes:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    for row in rows:
        w.writerow([_format(_cell(row, c)) for c in columns])
    return buf.getvalue().encode("utf-8")


def _header(columns) -> bytes:
    return (",".join(columns) + "\n").encode()


_HEADER = _header(COLUMNS)
_POSE_HEADER = _header(_POSE_TABLE)


def _columns_of(data: bytes):
    """The columns of a table file whose bytes start with ``data``: with the 6-DoF
    columns when its header has them, else :data:`COLUMNS` (whose header check
    then says what is wrong, if anything)."""
    if data.startswith(_POSE_HEADER) or data.startswith(_POSE_HEADER[:-1] + b"\r\n"):
        return _POSE_TABLE
    return COLUMNS


def _lock(path: Path):
    """Hold ``PATH.lock`` for as long as the table is open: a second writer is refused."""
    from filelock import FileLock, Timeout

    from .runners import refuse_in_bootstrap

    refuse_in_bootstrap(f"the table {path}")

    lock = FileLock(str(path) + ".lock", timeout=0, thread_local=False)
    try:
        lock.acquire()
    except Timeout:
        raise TableError(f"{path} is being written by another phasepose run (it holds "
                         f"{path.name}.lock): wait for it to end, or give another "
                         "table") from None
    except OSError as exc:
        raise TableError(f"cannot lock {path}: {exc.strerror or exc}") from None
    return lock


class CsvTable:
    """A campaign table in a CSV file, appended and resumable.

    Opening a table takes its lock (``TABLE.lock`` beside it, held until
    :meth:`close`): a second writer, in this process or another, is refused
    with a :class:`TableError`.  Opening an existing table reads which
    frames it holds (:attr:`done`), every field of every row checked.  A
    last line left unfinished by a crash is cut off the file, so that its
    frame is measured again.  A damaged row (a field that does not parse, a
    wrong number of fields, bytes that are not text, a frame held twice) is
    dropped and named in :attr:`dropped`; the rows after it are kept, and the
    file is rewritten without it (atomically), so that its frame is measured
    again.  Rows are written by :meth:`append` and made durable (written,
    then fsynced) by :meth:`sync`; a write that fails (a full disk) is undone
    to the last complete row, so the file is never left with half a row.

    Parameters
    ----------
    path : path-like
    overwrite : bool
        Start a new table even if the file exists.

    A table has the columns :data:`COLUMNS`, and :data:`POSE_COLUMNS` after
    them once it holds a row of a measurement with a camera (SPEC section 6):
    a table without them (new, or written before, or by a run without a
    camera) gains them, rewritten atomically with its rows' 6-DoF cells
    empty, when the first such row is synced.  Tables without a camera keep
    the columns they always had.

    Attributes
    ----------
    done : dict
        ``(file, frame)`` -> status of the rows held.
    dropped : list of str
        One line per kind of damage found on opening (empty when none).
    columns : tuple of str
        The table's columns.
    """

    def __init__(self, path, *, overwrite: bool = False):
        self.path = Path(path)
        self.columns = COLUMNS
        self.done: dict[tuple[str, int], int] = {}
        self.dropped: list[str] = []
        self._pending: list[dict] = []
        self._broken: OSError | None = None
        self._fd = None
        self.rows_written = 0
        if not self.path.parent.is_dir():
            raise TableError(f"cannot write {self.path}: folder {self.path.parent} does "
                             "not exist")
        self._lock = _lock(self.path)
        try:
            self._open(overwrite)
        except BaseException:
            self._lock.release()
            raise

    def _open(self, overwrite: bool) -> None:
        exists = self.path.exists() and self.path.stat().st_size > 0 and not overwrite
        try:
            self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT | (0 if exists else os.O_TRUNC),
                               0o666)
        except OSError as exc:
            raise TableError(f"cannot write {self.path}: {exc.strerror or exc}") from None
        try:
            if exists:
                self._size = self._recover()
            else:
                self._size = 0
                self._write_all(_HEADER)
                os.fsync(self._fd)
                self._size = len(_HEADER)
        except BaseException:
            os.close(self._fd)
            self._fd = None
            raise

    def _recover(self) -> int:
        """Read the keys of the rows already written; cut off an unfinished tail,
        drop damaged rows."""
        with open(self._fd, "rb", closefd=False) as fh:
            fh.seek(0)
            data = fh.read()
        self.columns = _columns_of(data)
        header = _header(self.columns)
        if _HEADER.startswith(data) or _POSE_HEADER.startswith(data):
            # A crash while the header was being written.
            self.columns = COLUMNS
            os.ftruncate(self._fd, 0)
            os.lseek(self._fd, 0, os.SEEK_SET)
            self._write_all(_HEADER)
            os.fsync(self._fd)
            return len(_HEADER)
        if not data.startswith(header):
            raise TableError(f"{self.path} exists but is not a phasepose campaign table "
                             "with these columns; give another file, or --overwrite")
        scan = _scan(data, len(header), self.columns, _KIND, _check_campaign_row)
        kept = []
        for row, raw in scan.rows:
            key = (row["file"], row["frame"])
            if key in self.done:
                scan.dropped.append(f"frame {row['frame']} of {row['file']!r} held twice")
                continue
            self.done[key] = row_status(row)
            kept.append(raw)
        self.rows_written = len(self.done)
        if scan.dropped:
            self.dropped.append(_dropped_message(self.path, scan.dropped,
                                                 "; their frames are measured again"))
            return self._rewrite(kept)
        if scan.end < len(data):
            os.ftruncate(self._fd, scan.end)
            os.fsync(self._fd)
        return scan.end

    def _rewrite(self, records: list) -> int:
        """The table again, with only ``records`` (atomically: a crash leaves the old one)."""
        data = _header(self.columns) + b"".join(records)
        try:
            atomic_write(self.path, data)
            fd = os.open(self.path, os.O_RDWR)
        except OSError as exc:
            raise TableError(f"cannot write {self.path}: {exc.strerror or exc}") from None
        os.close(self._fd)
        self._fd = fd
        return len(data)

    def append(self, row: dict) -> None:
        """Queue a row (not durable until :meth:`sync`); skip a frame already held."""
        key = (row["file"], row["frame"])
        if key in self.done:
            return
        self.done[key] = row_status(row)
        self._pending.append(row)

    @property
    def pending(self) -> int:
        return len(self._pending)

    def _write(self, data: bytes) -> int:
        return os.write(self._fd, data)

    def _write_all(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            n = self._write(view)
            view = view[n:]

    def sync(self) -> None:
        """Write the queued rows and fsync them.

        Raises
        ------
        TableError
            If writing fails (a full disk): the file is cut back to its last
            complete row, which stays; the rows of this batch are lost and
            their frames will be measured again on resume.
        """
        if self._broken is not None:
            raise TableError(self._broken_message())
        if not self._pending:
            return
        if self.columns is COLUMNS and any(has_pose_3d(r) for r in self._pending):
            self._widen()
        data = _encode_rows(self._pending, self.columns)
        try:
            os.lseek(self._fd, self._size, os.SEEK_SET)
            self._write_all(data)
            os.fsync(self._fd)
        except BaseException as exc:
            self._undo()
            if isinstance(exc, OSError):
                self._broken = exc
                for row in self._pending:
                    self.done.pop((row["file"], row["frame"]), None)
                self._pending.clear()
                raise TableError(self._broken_message()) from None
            raise
        self._size += len(data)
        self.rows_written += len(self._pending)
        self._pending.clear()

    def _widen(self) -> None:
        """Give the table the 6-DoF columns (:data:`POSE_COLUMNS`), its rows' cells
        empty there: rewritten atomically, so that a crash leaves the old table."""
        with open(self._fd, "rb", closefd=False) as fh:
            fh.seek(0)
            data = fh.read(self._size)
        rows = [r for r, _ in _scan(data, len(_HEADER), COLUMNS, _KIND).rows]
        self.columns = _POSE_TABLE
        try:
            self._size = self._rewrite([_encode_rows(rows, self.columns)])
        except TableError:
            self.columns = COLUMNS
            raise

    def _undo(self) -> None:
        try:
            os.ftruncate(self._fd, self._size)
            os.fsync(self._fd)
        except OSError:
            pass

    def _broken_message(self) -> str:
        exc = self._broken
        return (f"cannot write {self.path}: {exc.strerror or exc}; the {self.rows_written} "
                "rows written are kept: make room and rerun the same command to continue")

    def close(self) -> None:
        """Sync (unless a write already failed), close and release the lock."""
        if self._fd is None:
            return
        try:
            if self._broken is None:
                self.sync()
        finally:
            os.close(self._fd)
            self._fd = None
            self._lock.release()


_ARROW_TYPES = {"str": "string", "bool": "bool_", "int": "int64", "float": "float64"}


def _arrow_schema(columns=COLUMNS):
    import pyarrow as pa

    return pa.schema([(c, getattr(pa, _ARROW_TYPES[_KIND[c]])()) for c in columns])


def _with_columns(table, schema):
    """A Parquet table with the columns of ``schema``: those it lacks (the 6-DoF
    columns of a table written without a camera) added, empty."""
    import pyarrow as pa

    for f in schema:
        if f.name not in table.column_names:
            table = table.append_column(f.name, pa.nulls(len(table), f.type))
    return table.select(schema.names).cast(schema)


def _require_pyarrow():
    try:
        import pyarrow  # noqa: F401
        import pyarrow.parquet  # noqa: F401
    except ImportError:
        raise TableError("Parquet tables need the optional 'parquet' extra "
                         "(pip install 'phasepose[parquet]')") from None


class ParquetTable:
    """A campaign table in a Parquet file, resumable.

    A Parquet file cannot be appended to, so rows go first to a CSV journal
    beside it (``TABLE.parquet.partial.csv``, a :class:`CsvTable`); closing
    the table merges the journal into the Parquet file (written to a
    temporary file, fsynced, then renamed over it) and removes the journal,
    unless some of its rows could not be read: it is then kept, and the next
    run resumes from it.  After a crash the journal is still there and the
    next run carries on from both; a frame found in both is kept once.  The
    table is locked as a :class:`CsvTable` is, and has the 6-DoF columns
    (:data:`POSE_COLUMNS`) when the file or its journal has them.
    """

    def __init__(self, path, *, overwrite: bool = False):
        _require_pyarrow()
        self.path = Path(path)
        self.journal_path = self.path.with_name(self.path.name + ".partial.csv")
        if not self.path.parent.is_dir():
            raise TableError(f"cannot write {self.path}: folder {self.path.parent} does "
                             "not exist")
        self._lock = _lock(self.path)
        try:
            self._open(overwrite)
        except BaseException:
            self._lock.release()
            raise

    def _open(self, overwrite: bool) -> None:
        import pyarrow.parquet as pq

        if overwrite:
            self.path.unlink(missing_ok=True)
            self.journal_path.unlink(missing_ok=True)
        self._stored: dict[tuple[str, int], int] = {}
        if self.path.exists():
            try:
                t = pq.read_table(self.path, columns=["file", "frame", "valid", "reason"])
            except Exception as exc:
                raise TableError(f"{self.path} exists but is not a readable Parquet table "
                                 f"({exc}); give another file, or --overwrite") from None
            cols = t.to_pydict()
            for f, i, v, r in zip(cols["file"], cols["frame"], cols["valid"], cols["reason"],
                                  strict=True):
                self._stored[(f, i)] = row_status({"valid": v, "reason": r})
        self.journal = CsvTable(self.journal_path)
        self.dropped = self.journal.dropped
        # What the table holds: the Parquet file's rows, then the journal's,
        # read through (the journal keeps its own keys as it appends or
        # undoes a failed write).
        self.done = collections.ChainMap(self._stored, self.journal.done)

    @property
    def rows_written(self) -> int:
        """Frames the table holds (each counted once, merged or still in the journal)."""
        return len(self.done)

    @property
    def pending(self) -> int:
        return self.journal.pending

    def append(self, row: dict) -> None:
        """Queue a row in the journal; skip a frame already held."""
        if (row["file"], row["frame"]) not in self._stored:
            self.journal.append(row)

    def sync(self) -> None:
        self.journal.sync()

    def close(self) -> None:
        """Sync the journal, merge it into the Parquet file, remove it."""
        if self.journal._fd is None:
            return
        try:
            self.journal.close()
            if self.journal._broken is None:
                self._merge()
        finally:
            self._lock.release()

    def _merge(self) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        lost: list[str] = []
        new = [r for r in read_csv(self.journal_path, _journal_columns(self.journal_path),
                                   _KIND, check=_check_campaign_row, on_drop=lost.append)
               if (r["file"], r["frame"]) not in self._stored]
        if new or not self.path.exists():
            old = pq.read_table(self.path) if self.path.exists() else None
            wide = any(has_pose_3d(r) for r in new) or (
                old is not None and "tilt" in old.column_names)
            schema = _arrow_schema(_POSE_TABLE if wide else COLUMNS)
            parts = [] if old is None else [_with_columns(old, schema)]
            parts.append(pa.Table.from_pylist(new, schema=schema))
            table = pa.concat_tables(parts)
            try:
                with temporary_beside(self.path) as tmp:
                    pq.write_table(table, tmp)
            except OSError as exc:
                raise TableError(f"cannot write {self.path}: {exc.strerror or exc}; the rows "
                                 f"are kept in {self.journal_path}: make room and rerun the "
                                 "same command to finish") from None
            self._stored.update((k, self.done[k]) for k in ((r["file"], r["frame"])
                                                            for r in new))
        if lost:  # rows the merge could not read stay in the journal, for the next run
            self.dropped.append(lost[0] + f"; {self.journal_path.name} is kept: rerun the "
                                "same command to measure their frames again")
            return
        self.journal_path.unlink(missing_ok=True)
        fsync_dir(self.path.parent)


def _journal_columns(path) -> tuple:
    """The columns of a CSV table file, from its header (see :func:`_columns_of`)."""
    try:
        with open(path, "rb") as fh:
            return _columns_of(fh.readline())
    except OSError:
        return COLUMNS


def open_table(path, *, overwrite: bool = False):
    """A :class:`ParquetTable` for ``.parquet``, else a :class:`CsvTable`."""
    if Path(path).suffix.lower() in (".parquet", ".pq"):
        return ParquetTable(path, overwrite=overwrite)
    return CsvTable(path, overwrite=overwrite)


def read_table(path, *, on_drop: Callable[[str], None] | None = None) -> list[dict]:
    """The rows of a campaign table (CSV or Parquet, with its journal), typed.

    Floats are ``float`` (None where empty), ``found``/``valid``/``tracked``
    (and ``ambiguous``) ``bool``, ``frame`` and ``bit_errors_*`` ``int``.  A
    table measured with a camera has the 6-DoF columns (:data:`POSE_COLUMNS`)
    too, one without has none of them.  Every field is
    checked: a damaged row is left out (``on_drop`` is called with one line
    saying so) and the rows after it are kept.  A Parquet table whose run
    crashed before its first merge is read from its journal alone.
    """
    path = Path(path)
    parquet = path.suffix.lower() in (".parquet", ".pq")
    journal = path.with_name(path.name + ".partial.csv")
    if not path.exists() and not (parquet and journal.exists()):
        raise TableError(f"{path}: no such table")
    if path.is_dir():
        raise TableError(f"{path} is a folder, not a table")

    def csv_rows(p):
        try:
            return read_csv(p, _journal_columns(p), _KIND, check=_check_campaign_row,
                            on_drop=on_drop)
        except TableError as exc:
            raise TableError(f"{exc}: not a phasepose campaign table") from None

    if not parquet:
        return csv_rows(path)
    rows = []
    if path.exists():
        _require_pyarrow()
        import pyarrow.parquet as pq

        try:
            rows = pq.read_table(path).to_pylist()
        except Exception as exc:
            raise TableError(f"{path}: not a readable Parquet table ({exc})") from None
    if journal.exists():
        keys = {(r["file"], r["frame"]) for r in rows}
        rows += [r for r in csv_rows(journal) if (r["file"], r["frame"]) not in keys]
    return rows
