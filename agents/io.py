"""Files that survive a crash and a second writer: atomic writes, appends, folder locks, JSON.

* :func:`write_atomic`: a temp file in the same folder, flushed and fsynced, then
  :func:`os.replace` over the target (a reader sees the old file or the new one, never half).
* :func:`append_text`: appends in one write, first adding the newline a crashed writer may have
  left out, then fsyncs.
* :class:`FolderLock`: an exclusive ``fcntl.flock`` on ``FOLDER/.nsmooth.lock``; a second writer
  is refused at once with :class:`FolderBusyError` (the kernel drops the lock when its holder
  dies, also on ``kill -9``: a stale lock file blocks no one).
* :func:`ensure_writable_dir`: create the output folder and prove it writable before any work.
* :func:`json_default`: NumPy scalars and arrays for ``json.dumps(default=...)``.
"""

from __future__ import annotations

import fcntl
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["write_atomic", "append_text", "FolderLock", "FolderBusyError", "ensure_writable_dir",
           "json_default", "LOCK_NAME"]  # fmt: skip

LOCK_NAME = ".nsmooth.lock"


def _fsync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_atomic(path: str | Path, data: str | bytes) -> Path:
    """Replace ``path`` by ``data`` atomically (temp file beside it, fsync, :func:`os.replace`)."""
    path = Path(path)
    raw = data.encode() if isinstance(data, str) else data
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(raw)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)
    return path


def append_text(path: str | Path, text: str) -> None:
    """Append ``text`` to ``path`` in one write and fsync it; if the file does not end in a
    newline (a writer died mid-line), one is written first so that ``text`` starts a line."""
    path = Path(path)
    with path.open("ab") as f:
        if f.tell() > 0:
            with path.open("rb") as r:
                r.seek(-1, os.SEEK_END)
                if r.read(1) != b"\n":
                    text = "\n" + text
        f.write(text.encode())
        f.flush()
        os.fsync(f.fileno())


class FolderBusyError(RuntimeError):
    """Another process holds the folder's lock."""


class FolderLock:
    """``with FolderLock(folder):`` an exclusive lock on ``folder`` (created if missing); a second
    holder, in this process or another, gets :class:`FolderBusyError` at once, never a wait."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        self._fd: int | None = None

    def acquire(self) -> FolderLock:
        """Take the lock or raise :class:`FolderBusyError` naming the holder's pid (``with`` a
        lock already taken keeps it and releases it at the end)."""
        self.folder.mkdir(parents=True, exist_ok=True)
        path = self.folder / LOCK_NAME
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise FolderBusyError(f"{self.folder} is being written by another nsmooth run (pid {holder}); "
                                  "wait for it to finish or use another --out") from None  # fmt: skip
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._fd = fd
        return self

    def release(self) -> None:
        """Drop the lock (the lock file stays: it is only a handle)."""
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> FolderLock:
        return self if self._fd is not None else self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


def ensure_writable_dir(path: str | Path, what: str = "--out") -> Path:
    """Create ``path`` (and its parents) and prove it writable by creating and removing a file
    in it; :class:`NotADirectoryError` / :class:`PermissionError` with a clear message if not."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise NotADirectoryError(f"{what} {path} is a file, not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as exc:
        raise PermissionError(f"{what} {path} is not a writable folder: {exc.strerror or exc}") from None
    return path


def json_default(value: Any) -> Any:
    """``json.dumps(..., default=json_default)``: NumPy scalars and arrays as Python values."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"cannot write {type(value).__name__} to JSON")
