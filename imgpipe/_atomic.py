"""Atomic, durable file writes: a temporary file in the folder, fsynced, renamed over the target; errors that name
the path and what to do (:class:`OutputError`). Re-exported by :mod:`imgpipe.imageio`, the module callers use."""

from __future__ import annotations

import errno
import os
import stat
import tempfile
import threading
from pathlib import Path

from imgpipe.errors import ImgpipeError

__all__ = ["OutputError", "atomic_write_bytes", "fsync_dir", "FLUSH_BEHIND_BYTES"]


class OutputError(ImgpipeError, OSError):
    """An output file cannot be written (folder not writable, disk full, ...).

    The message is one line naming the output path and what to do; ``errno``
    is the underlying error number (``errno.ENOSPC`` for a full disk).
    """

    code = "output"

    def __init__(self, message: str, errno_: int | None = None) -> None:
        super().__init__(message)
        self.errno = errno_

    def __reduce__(self):  # survive pickling across process pools
        return (type(self), (str(self), self.errno))


def _output_error(path: Path, e: OSError) -> OutputError:
    if e.errno in (errno.ENOSPC, errno.EDQUOT):
        what = "disk full (or quota exceeded); free space or write elsewhere"
    elif e.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        what = f"folder {path.parent} is not writable ({e.strerror}); check its permissions or write elsewhere"
    elif e.errno in (errno.ENOTDIR, errno.EEXIST) or (path.parent.exists() and not path.parent.is_dir()):
        what = f"{path.parent} is not a folder; remove that file or write elsewhere"
    elif e.errno == errno.EISDIR:
        what = "is a folder; remove it or choose another output name"
    else:
        what = f"cannot write ({e.strerror or type(e).__name__}); check the disk and the folder"
    return OutputError(f"{path}: {what}", e.errno)


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        n = os.write(fd, view)
        view = view[n:]


#: Files at least this big are flushed behind the writer (see :func:`_write_flush_behind`).
FLUSH_BEHIND_BYTES = 8 << 20


_FLUSH_CHUNK = 1 << 20


def _write_flush_behind(fd: int, data: bytes | memoryview) -> None:
    """Write ``data`` in 1 MiB chunks while a second thread fdatasyncs what is already written.

    One fsync of 25 MB of dirty pages waits for the whole writeback after the
    copy; flushing behind overlaps the two (measured here: 30 ms instead of
    30-110 ms for a 25 MB file). The caller still fsyncs at the end.
    """
    view = memoryview(data).cast("B")
    more = threading.Event()
    done = False
    errors: list[OSError] = []

    def flusher() -> None:
        while True:
            more.wait()
            more.clear()
            if done:
                return
            try:
                os.fdatasync(fd)
            except OSError as e:  # the final fsync reports it again; keep the first
                errors.append(e)
                return

    t = threading.Thread(target=flusher, name="flush-behind", daemon=True)
    t.start()
    try:
        for off in range(0, len(view), _FLUSH_CHUNK):
            _write_all(fd, view[off : off + _FLUSH_CHUNK])
            more.set()
    finally:
        done = True
        more.set()
        t.join()
    if errors:
        raise errors[0]


def atomic_write_bytes(path: Path | str, data: bytes, *, fsync: bool = True, mode: int | None = None) -> None:
    """Write ``data`` to ``path`` via a temporary file in the same folder and a rename.

    A reader never sees a half-written file: on any failure the old file (if
    any) is left as it was and the temporary file is removed. A replaced file
    keeps its permission bits; a new one gets the usual ``0o666 & ~umask``
    (not mkstemp's 0o600); ``mode`` (e.g. 0o600 for secrets) overrides both.
    With ``fsync`` the data and the folder entry are flushed to disk before
    returning.

    Raises
    ------
    OutputError : the folder cannot be created or written, the disk is full,
        ... One line naming ``path`` and what to do.
    """
    path = Path(path)
    tmp: str | None = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        if mode is None:
            try:
                mode = stat.S_IMODE(os.stat(path).st_mode)
            except FileNotFoundError:
                mode = 0o666 & ~_UMASK
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        try:
            if fsync and len(data) >= FLUSH_BEHIND_BYTES:
                _write_flush_behind(fd, data)
            else:
                _write_all(fd, data)
            os.fchmod(fd, mode)
            if fsync:
                os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
        tmp = None
        if fsync:
            fsync_dir(path.parent)
    except OSError as e:
        if isinstance(e, OutputError):
            raise
        raise _output_error(path, e) from e
    finally:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass


def _read_umask() -> int:
    try:  # Linux >= 4.7 shows it without changing it
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    m = os.umask(0o022)  # elsewhere it can only be read by setting it
    os.umask(m)
    return m


#: The process umask, read once at import (reading it later could race with other threads).
_UMASK = _read_umask()


def fsync_dir(folder: Path) -> None:
    """Flush a folder's entries (a new or renamed file in it) to disk; a no-op where the file system cannot."""
    try:
        dfd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dfd)
    except OSError:
        pass  # some file systems cannot fsync a folder; the data itself is synced
    finally:
        os.close(dfd)
