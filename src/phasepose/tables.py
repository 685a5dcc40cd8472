"""The campaign table: its columns, its rows, and resumable CSV and Parquet files.

One row per frame, keyed by ``(file, frame)``.  :class:`CsvTable` appends
rows and makes them durable in batches (written, then fsynced); reopened, it
says which frames it holds and cuts off a last row that a crash left half
written.  :class:`ParquetTable` journals its rows in such a CSV and merges
them into the Parquet file when closed.  :func:`read_table` reads either back
with typed values.
"""

from __future__ import annotations

import collections
import csv
import io
import math
import os
from pathlib import Path

import numpy as np

__all__ = [
    "COLUMNS",
    "measurement_row",
    "fault_row",
    "row_status",
    "CsvTable",
    "ParquetTable",
    "open_table",
    "read_table",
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
           "margin_x", "margin_y", "tracked", "reason")

_KINDS = {"file": "str", "unit": "str", "reason": "str", "found": "bool", "valid": "bool",
          "tracked": "bool", "frame": "int", "bit_errors_x": "int", "bit_errors_y": "int"}
_KIND = {c: _KINDS.get(c, "float") for c in COLUMNS}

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


def measurement_row(file: str, frame: int, time_s: float | None, m) -> dict:
    """The table row of one :class:`~phasepose.measurement.Measurement`.

    A tracked measurement (:meth:`~phasepose.Detector.track`) has no bits of
    its own: its ``bit_errors_*`` and ``margin_*`` are empty.
    """
    codes = {} if m.tracked else {c.axis: c for c in m.bits}
    row = {"file": file, "found": bool(m.found), "valid": bool(m.valid), "x": _num(m.x),
           "y": _num(m.y), "theta": _num(m.theta), "pixel_size": _num(m.pixel_size),
           "unit": m.unit, "u_x": _num(m.uncertainty.x), "u_y": _num(m.uncertainty.y),
           "u_theta": _num(m.uncertainty.theta), "frame": int(frame), "time": _num(time_s)}
    for axis in ("x", "y"):
        c = codes.get(axis)
        row["bit_errors_" + axis] = None if c is None or c.disagreements is None \
            else int(c.disagreements)
        row["margin_" + axis] = None if c is None else _num(c.margin)
    row["tracked"] = bool(m.tracked)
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


def fault_row(file: str, frame: int, time_s: float | None, reason: str, unit: str) -> dict:
    """The row of a frame that was not measured, and why."""
    row = dict.fromkeys(COLUMNS)
    row.update(file=file, frame=int(frame), time=_num(time_s), found=False, valid=False,
               unit=unit, tracked=False, reason=_one_line(reason))
    return row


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
    if text == "":
        return None
    if kind == "str":
        return text
    if kind == "bool":
        if text in ("True", "true", "1"):
            return True
        if text in ("False", "false", "0"):
            return False
        raise ValueError(text)
    if kind == "int":
        return int(text)
    return float(text)


def _encode_rows(rows: list[dict]) -> bytes:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    for row in rows:
        w.writerow([_format(row.get(c)) for c in COLUMNS])
    return buf.getvalue().encode("utf-8")


_HEADER = (",".join(COLUMNS) + "\n").encode()


class CsvTable:
    """A campaign table in a CSV file, appended and resumable.

    Opening an existing table reads which frames it holds (:attr:`done`).
    A last line left unfinished by a crash (or any line after the first one
    that does not parse) is cut off the file, so that its frame is measured
    again.  Rows are written by :meth:`append` and made durable (written,
    then fsynced) by :meth:`sync`; a write that fails (a full disk) is undone
    to the last complete row, so the file is never left with half a row.

    Parameters
    ----------
    path : path-like
    overwrite : bool
        Start a new table even if the file exists.
    """

    def __init__(self, path, *, overwrite: bool = False):
        self.path = Path(path)
        self.done: dict[tuple[str, int], int] = {}
        self._pending: list[dict] = []
        self._broken: OSError | None = None
        self.rows_written = 0
        if not self.path.parent.is_dir():
            raise TableError(f"cannot write {self.path}: folder {self.path.parent} does "
                             "not exist")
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
            raise

    def _recover(self) -> int:
        """Read the keys of the rows already written; cut off a damaged tail."""
        with open(self._fd, "rb", closefd=False) as fh:
            fh.seek(0)
            data = fh.read()
        if _HEADER.startswith(data):  # a crash while the header was being written
            os.ftruncate(self._fd, 0)
            os.lseek(self._fd, 0, os.SEEK_SET)
            self._write_all(_HEADER)
            os.fsync(self._fd)
            return len(_HEADER)
        if not data.startswith(_HEADER):
            raise TableError(f"{self.path} exists but is not a phasepose campaign table "
                             "with these columns; give another file, or --overwrite")
        good = len(_HEADER)
        intern: dict[str, str] = {}
        i_file, i_frame = COLUMNS.index("file"), COLUMNS.index("frame")
        i_valid, i_reason = COLUMNS.index("valid"), COLUMNS.index("reason")
        pos = good
        while pos < len(data):
            end = data.find(b"\n", pos)
            if end < 0:
                break  # an unfinished last line
            line = data[pos:end]
            try:
                if b"\x00" in line:
                    raise ValueError("NUL")
                cells = next(csv.reader([line.decode("utf-8")]))
                if len(cells) != len(COLUMNS):
                    raise ValueError("columns")
                file = intern.setdefault(cells[i_file], cells[i_file])
                frame = int(cells[i_frame])
                valid = _parse("bool", cells[i_valid])
            except (ValueError, UnicodeDecodeError, StopIteration, csv.Error):
                break  # damage: keep what is before it, measure the rest again
            self.done[(file, frame)] = row_status({"valid": valid, "reason": cells[i_reason]})
            pos = good = end + 1
        if good < len(data):
            os.ftruncate(self._fd, good)
            os.fsync(self._fd)
        self.rows_written = len(self.done)
        return good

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
        data = _encode_rows(self._pending)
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
        """Sync (unless a write already failed) and close."""
        if self._fd is None:
            return
        try:
            if self._broken is None:
                self.sync()
        finally:
            os.close(self._fd)
            self._fd = None


_ARROW_TYPES = {"str": "string", "bool": "bool_", "int": "int64", "float": "float64"}


def _arrow_schema():
    import pyarrow as pa

    return pa.schema([(c, getattr(pa, _ARROW_TYPES[_KIND[c]])()) for c in COLUMNS])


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
    temporary file, fsynced, then renamed over it) and removes the journal.
    After a crash the journal is still there and the next run carries on
    from both; a frame found in both is kept once.
    """

    def __init__(self, path, *, overwrite: bool = False):
        _require_pyarrow()
        import pyarrow.parquet as pq

        self.path = Path(path)
        self.journal_path = self.path.with_name(self.path.name + ".partial.csv")
        if not self.path.parent.is_dir():
            raise TableError(f"cannot write {self.path}: folder {self.path.parent} does "
                             "not exist")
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
        # What the table holds: the Parquet file's rows, then the journal's,
        # read through (the journal keeps its own keys as it appends or
        # undoes a failed write).
        self.done = collections.ChainMap(self._stored, self.journal.done)

    @property
    def rows_written(self) -> int:
        return len(self._stored) + self.journal.rows_written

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
        self.journal.close()
        if self.journal._broken is not None:
            return
        import pyarrow as pa
        import pyarrow.parquet as pq

        new = [r for r in _read_csv_rows(self.journal_path) if (r["file"], r["frame"])
               not in self._stored]
        if not new and self.path.exists():
            self.journal_path.unlink(missing_ok=True)
            return
        schema = _arrow_schema()
        parts = []
        if self.path.exists():
            parts.append(pq.read_table(self.path).cast(schema))
        parts.append(pa.Table.from_pylist(new, schema=schema))
        table = pa.concat_tables(parts)
        tmp = self.path.with_name(self.path.name + ".tmp")
        try:
            pq.write_table(table, tmp)
            with open(tmp, "rb") as fh:
                os.fsync(fh.fileno())
            os.replace(tmp, self.path)
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            raise TableError(f"cannot write {self.path}: {exc.strerror or exc}; the rows "
                             f"are kept in {self.journal_path}: make room and rerun the same "
                             "command to finish") from None
        _fsync_dir(self.path.parent)
        self.journal_path.unlink(missing_ok=True)
        self._stored.update((k, self.done[k]) for k in ((r["file"], r["frame"]) for r in new))


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def open_table(path, *, overwrite: bool = False):
    """A :class:`ParquetTable` for ``.parquet``, else a :class:`CsvTable`."""
    if Path(path).suffix.lower() in (".parquet", ".pq"):
        return ParquetTable(path, overwrite=overwrite)
    return CsvTable(path, overwrite=overwrite)


def _read_csv_rows(path) -> list[dict]:
    rows = []
    with open(path, encoding="utf-8", newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if header is None:
            return rows
        if tuple(header) != COLUMNS:
            raise TableError(f"{path} is not a phasepose campaign table (its columns differ)")
        for cells in reader:
            if len(cells) != len(COLUMNS):
                break  # a last line cut short by a crash
            try:
                rows.append({c: _parse(_KIND[c], v) for c, v in zip(COLUMNS, cells, strict=True)})
            except ValueError:
                break
    return rows


def read_table(path) -> list[dict]:
    """The rows of a campaign table (CSV or Parquet, with its journal), typed.

    Floats are ``float`` (None where empty), ``found``/``valid``/``tracked``
    ``bool``, ``frame`` and ``bit_errors_*`` ``int``.
    """
    path = Path(path)
    if not path.exists():
        raise TableError(f"{path}: no such table")
    if path.suffix.lower() in (".parquet", ".pq"):
        _require_pyarrow()
        import pyarrow.parquet as pq

        try:
            rows = pq.read_table(path).to_pylist()
        except Exception as exc:
            raise TableError(f"{path}: not a readable Parquet table ({exc})") from None
        journal = path.with_name(path.name + ".partial.csv")
        if journal.exists():
            keys = {(r["file"], r["frame"]) for r in rows}
            rows += [r for r in _read_csv_rows(journal) if (r["file"], r["frame"]) not in keys]
        return rows
    try:
        return _read_csv_rows(path)
    except UnicodeDecodeError:
        raise TableError(f"{path} is not a phasepose campaign table (not UTF-8 text)") from None
