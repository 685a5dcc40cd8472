"""Durable file writes: the one atomic write of the package.

Every file phasepose writes whole (a descriptor, an image, an export, a
summary, a settings record, a rewritten table) goes through
:func:`atomic_write` or :func:`temporary_beside`: the bytes go to a temporary
file in the same folder, are fsynced, and the file is renamed over its
destination, whose folder is then fsynced.  A crash or a full disk leaves
either the old file or the new one, never half of one, and no temporary
behind.  Tables that grow row by row (:mod:`phasepose.tables`) append and
fsync on their own.
"""

from __future__ import annotations

import os
import stat
import uuid
from contextlib import contextmanager
from pathlib import Path

__all__ = ["atomic_write", "temporary_beside", "fsync_dir", "open_regular_file"]


def fsync_dir(folder) -> None:
    """Make a rename or a new file in ``folder`` durable (where the system allows)."""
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


def _temporary_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")


@contextmanager
def temporary_beside(path):
    """Yield a temporary path beside ``path`` for a writer that needs a file name.

    On success the file written there is fsynced and renamed to ``path``;
    on any error it is removed and the error passed on.
    """
    path = Path(path)
    tmp = _temporary_name(path)
    try:
        yield tmp
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)


def atomic_write(path, data: bytes | str) -> None:
    """Write ``data`` to ``path`` atomically and durably.

    The bytes go to a temporary file beside ``path``, are fsynced, and the
    file is renamed over ``path``; the folder is then fsynced.

    Parameters
    ----------
    path : str or path-like
        The file to write; its folder must exist.
    data : bytes or str
        The whole content (a str is written as UTF-8).

    Raises
    ------
    OSError
        When the folder cannot be written or the disk is full; ``path`` is
        then as it was, and no temporary file is left.

    Examples
    --------
    >>> atomic_write("note.txt", "written whole or not at all")
    >>> open("note.txt").read()
    'written whole or not at all'
    """
    if isinstance(data, str):
        data = data.encode("utf-8")
    with temporary_beside(path) as tmp, open(tmp, "wb") as fh:
        fh.write(data)


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def open_regular_file(path, what: str = "an image file", *, error=ValueError,
                      cannot: str = "{path}: cannot be read ({why})"):
    """Open ``path`` for binary reading if it is a regular file, else raise ``error``.

    A FIFO would block the reader until something writes into it, and a
    device such as ``/dev/zero`` never ends: both are refused (symbolic links
    are followed) before any byte is read.  ``cannot`` is the message when
    the file cannot be opened, with ``{path}`` and ``{why}``.

    Returns
    -------
    (file, int)
        The open file and its size in bytes.
    """
    path = Path(path)
    try:
        mode = os.stat(path).st_mode
        if stat.S_ISREG(mode):
            # O_NONBLOCK: a file swapped for a FIFO after the stat must not block the open.
            fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0)
                         | getattr(os, "O_BINARY", 0))
            st = os.fstat(fd)
            if stat.S_ISREG(st.st_mode):
                return os.fdopen(fd, "rb"), st.st_size
            os.close(fd)
            mode = st.st_mode
    except OSError as exc:
        raise error(cannot.format(path=path, why=exc.strerror or exc)) from None
    if stat.S_ISDIR(mode):
        raise error(f"{path}: is a folder, not {what}")
    raise error(f"{path}: is {_kind(mode)}, not {what}: not read")
