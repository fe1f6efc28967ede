"""Files that survive a kill at any moment and a second writer: every file the package writes
goes through here.

* Atomic writes (:func:`atomic_path`, :func:`atomic_write_bytes`, :func:`atomic_write_text`,
  :func:`write_json`): a reader sees the old file or the new one, never a half-written one.
  Each write goes to a temporary file in the destination's folder, is flushed and fsynced, and
  replaces the destination with :func:`os.replace` (atomic on POSIX and Windows for the same
  file system); the folder is then fsynced where the platform allows it, so the rename survives
  a power cut. A failed write removes its temporary file and leaves the destination untouched.
* :func:`append_text`: appends in one write, first adding the newline a crashed writer may have
  left out, then fsyncs.
* :class:`FolderLock`: an exclusive ``fcntl.flock`` on ``FOLDER/.nsmooth.lock``; a second writer
  is refused at once with :class:`FolderBusyError` (the kernel drops the lock when its holder
  dies, also on ``kill -9``: a stale lock file blocks no one). The lock file is never opened
  through a symbolic link nor written unless it is a regular file of the folder's own
  (:class:`LockFileError` otherwise).
* :func:`ensure_writable_dir`: create an output folder and prove it writable before any work;
  :func:`check_writable_dir`: the same proof, making nothing (a run that checks several folders
  before it starts).
* Strict JSON (:func:`dumps_json`, :func:`to_jsonable`, used by :func:`write_json`): NumPy
  values as Python ones and every NaN or infinity as ``null``, never the ``NaN`` / ``Infinity``
  literals strict parsers refuse; :func:`json_default` for ``json.dumps(default=...)``.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import secrets
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "atomic_path",
    "atomic_write_bytes",
    "atomic_write_text",
    "write_json",
    "fsync_dir",
    "append_text",
    "FolderLock",
    "FolderBusyError",
    "LockFileError",
    "ensure_writable_dir",
    "check_writable_dir",
    "json_default",
    "json_float",
    "to_jsonable",
    "dumps_json",
    "LOCK_NAME",
]

LOCK_NAME = ".nsmooth.lock"


def fsync_dir(folder: str | os.PathLike) -> None:
    """Flush a folder's entries (a rename into it) to disk; a no-op where folders cannot be opened."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # pragma: no cover - Windows
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover - file systems without directory fsync
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary path beside ``path`` to write by any means (a library's ``save(path)``); on a
    clean exit it is fsynced and renamed onto ``path``, on an exception it is removed.

    The temporary name ends in ``.tmp``, so libraries that add a missing suffix leave it alone;
    it is created with the mode ``open`` would give (0o666 less the umask), unlike ``mkstemp``.
    """
    path = Path(path)
    while True:
        tmp_path = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
        try:
            os.close(os.open(tmp_path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666))
            break
        except FileExistsError:  # pragma: no cover - a 32-bit name collision
            continue
    try:
        yield tmp_path
        with tmp_path.open("rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp_path, path)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temporary file, flush, fsync, :func:`os.replace`)."""
    with atomic_path(path) as tmp, tmp.open("wb") as f:
        f.write(data)
        f.flush()


def atomic_write_text(path: str | os.PathLike, text: str, encoding: str = "utf-8") -> None:
    """Write ``text`` to ``path`` atomically."""
    atomic_write_bytes(path, text.encode(encoding))


def write_json(path: str | os.PathLike, obj: Any, indent: int | None = 1) -> None:
    """:func:`dumps_json` of ``obj`` (strict JSON: every NaN or infinity, such as the metrics of a
    failed episode, written as ``null``) to ``path`` atomically, with a final newline."""
    atomic_write_text(path, dumps_json(obj, indent=indent) + "\n")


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


class LockFileError(OSError):
    """The folder's lock file is not a plain file of its own (a symbolic link, a hard link to
    another file, a folder, a FIFO, ...): it is refused untouched, since writing the holder's pid
    into it would overwrite whatever it points to."""


class FolderLock:
    """``with FolderLock(folder):`` an exclusive lock on ``folder`` (created if missing); a second
    holder, in this process or another, gets :class:`FolderBusyError` at once, never a wait.

    The lock file ``FOLDER/.nsmooth.lock`` is opened relative to the folder (``dir_fd``) without
    following a symbolic link (``O_NOFOLLOW``) and without truncation; it must then be a regular
    file with one link, else :class:`LockFileError` is raised and nothing has been written. Only
    once the lock is held is the file emptied and the holder's pid written into it.
    """

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        self._fd: int | None = None

    def acquire(self) -> FolderLock:
        """Take the lock or raise :class:`FolderBusyError` naming the holder's pid (``with`` a
        lock already taken keeps it and releases it at the end).

        :raises LockFileError: ``.nsmooth.lock`` is a symbolic link, a hard link, a folder or
            anything but a regular file (left as it is, and so is what it points to)
        """
        self.folder.mkdir(parents=True, exist_ok=True)
        import fcntl  # POSIX; imported here so that the rest of the module serves everywhere

        fd = self._open_lock_file()
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise FolderBusyError(
                f"{self.folder} is being written by another nsmooth run (pid {holder}); "
                "wait for it to finish or use another --out"
            ) from None
        pid = f"{os.getpid()}\n".encode()
        os.pwrite(fd, pid, 0)
        os.ftruncate(fd, len(pid))  # held, and our own regular file: safe to shorten
        self._fd = fd
        return self

    def _open_lock_file(self) -> int:
        """A descriptor of the folder's own lock file, created if missing, never through a link."""
        path = self.folder / LOCK_NAME
        folder_fd = os.open(self.folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
        flags = os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0)
        try:
            fd = os.open(LOCK_NAME, flags, 0o644, dir_fd=folder_fd)
        except OSError as exc:
            if os.path.islink(path):
                raise LockFileError(
                    f"{path} is a symbolic link (to {os.readlink(path)!r}), not a lock "
                    "file: refusing to write through it; remove it and start again"
                ) from None
            if os.path.isdir(path):
                raise LockFileError(
                    f"{path} is a folder, not a lock file; remove it and start again"
                ) from None
            raise LockFileError(f"cannot open the lock file {path}: {exc.strerror or exc}") from None
        finally:
            os.close(folder_fd)
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode) or info.st_nlink != 1:
            os.close(fd)
            what = "a hard link to another file" if stat.S_ISREG(info.st_mode) else "not a regular file"
            raise LockFileError(f"{path} is {what}: refusing to write into it; remove it and start again")
        return fd

    def release(self) -> None:
        """Drop the lock (the lock file stays: it is only a handle)."""
        if self._fd is not None:
            import fcntl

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


def check_writable_dir(path: str | Path, what: str = "--out") -> Path:
    """Check that :func:`ensure_writable_dir` would succeed on ``path``, making nothing: ``path`` is
    a folder, or missing below a writable folder (proved by an anonymous temporary file there).

    :raises NotADirectoryError: ``path`` is a file
    :raises PermissionError: what is in the way otherwise (a file above it, a dangling symbolic
        link, a folder that cannot be written), with a clear message
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise NotADirectoryError(f"{what} {path} is a file, not a folder")
    folder = Path(os.path.abspath(path))
    while not folder.exists():
        if folder.is_symlink():
            raise PermissionError(f"{what} {path} is not a writable folder: {folder} is a dangling link")
        folder = folder.parent
    if not folder.is_dir():
        raise PermissionError(f"{what} {path} is not a writable folder: {folder} is a file")
    try:
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as exc:
        raise PermissionError(f"{what} {path} is not a writable folder: {exc.strerror or exc}") from None
    return path


def to_jsonable(obj: Any) -> Any:
    """``obj`` as values strict JSON can hold: NumPy scalars and arrays as Python values, tuples
    as lists, and every non-finite float (``nan``, ``inf``, ``-inf``; Python floats, NumPy
    scalars and array entries alike) as ``None``, recursively through dicts, lists and tuples.

    Strict JSON (RFC 8259) has no NaN or infinity: Python's ``json`` writes the literals ``NaN`` /
    ``Infinity``, which strict parsers and JavaScript's ``JSON.parse`` refuse. A missing value
    (``null``) is what such a number means in the package's files (a failed episode's metric),
    so a reader sees ``None`` where the writer had a non-finite float. Integers (also larger
    than 64 bits: generator states), bools and strings are kept exactly; other objects are
    returned as they are (``json`` then calls its ``default`` on them).
    """
    if obj is None or isinstance(obj, (str, bool, int)):
        return obj
    if isinstance(obj, float):  # also np.float64, a float subclass
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {(k.item() if isinstance(k, np.generic) else k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, (np.ndarray, np.generic)) and obj.dtype.kind in "biuf":
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.ndarray) and obj.dtype.kind == "O":
        return [to_jsonable(v) for v in obj.tolist()]
    return obj


def dumps_json(obj: Any, indent: int | None = None, *, sort_keys: bool = False) -> str:
    """``obj`` as strict JSON text: :func:`to_jsonable` (non-finite floats as ``null``), then
    ``json.dumps(..., allow_nan=False)``, so that no ``NaN`` / ``Infinity`` literal can be
    written. What the package's modules call instead of ``json.dumps``.

    :raises TypeError: an object JSON cannot hold (a set, a complex number, a dataclass)
    """
    return json.dumps(
        to_jsonable(obj), indent=indent, sort_keys=sort_keys, allow_nan=False, default=json_default
    )


def json_float(value: Any) -> float:
    """A number read back from the package's JSON as a float: ``null`` (what :func:`to_jsonable`
    writes for a non-finite float, e.g. a failed episode's metric) as ``nan``.

    :raises TypeError: a value that is neither a number nor ``null``
    """
    if value is None:
        return math.nan
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TypeError(f"not a number: {value!r}")
    return float(value)


def json_default(value: Any) -> Any:
    """``json.dumps(..., default=json_default)``: NumPy scalars and arrays as Python values, their
    non-finite entries as ``None`` (:func:`to_jsonable`).

    ``json`` writes Python floats (and ``np.float64``, a float subclass) itself, without calling
    ``default``: a NaN among them is still written as ``NaN`` unless ``allow_nan=False``. Use
    :func:`dumps_json` for strict JSON.
    """
    if isinstance(value, (np.generic, np.ndarray)):
        plain = to_jsonable(value)
        if plain is not value:
            return plain
    raise TypeError(f"cannot write {type(value).__name__} to JSON")
