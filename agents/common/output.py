"""Output folders and figures, the same for every application: numbered run folders with a
``latest`` pointer, the CPUs a run may use, and PNG figures written atomically (a reader never
sees half a figure)."""

from __future__ import annotations

import io
import os
import sys
import time
from pathlib import Path
from typing import Any

from nsmooth_envs.files import atomic_write_bytes

__all__ = [
    "RUN_PREFIX",
    "cpu_count",
    "new_run_dir",
    "newest_run_dir",
    "missing_folders",
    "remove_folders",
    "point_latest",
    "plt_agg",
    "save_png",
    "png_bytes",
    "ProgressBar",
]


RUN_PREFIX = "run-"


def cpu_count() -> int:
    """CPUs this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _run_numbers(root: Path) -> dict[int, Path]:
    """The numbered run folders in ``root``, by number."""
    return {
        int(p.name[len(RUN_PREFIX) :]): p
        for p in root.glob(f"{RUN_PREFIX}*")
        if p.name[len(RUN_PREFIX) :].isdigit() and p.is_dir()
    }


def new_run_dir(root: Path) -> Path:
    """A new, empty ``root/run-NNNN`` numbered one past the highest there (``root`` created)."""
    root.mkdir(parents=True, exist_ok=True)
    k = max(_run_numbers(root), default=0) + 1
    while True:
        run = root / f"{RUN_PREFIX}{k:04d}"
        try:
            run.mkdir()
            return run
        except FileExistsError:  # another run took it meanwhile
            k += 1


def newest_run_dir(root: Path) -> Path | None:
    """The highest-numbered ``root/run-NNNN``, finished or not (what an interrupted run left);
    ``None`` if there is none."""
    runs = _run_numbers(root) if root.is_dir() else {}
    return runs[max(runs)] if runs else None


def missing_folders(path: str | Path) -> list[Path]:
    """The folders ``Path(path).mkdir(parents=True)`` would make, innermost first (``[]``: it
    exists), so that a run refused after making them can remove them again."""
    missing, folder = [], Path(os.path.abspath(path))
    while not (folder.exists() or folder.is_symlink()) and folder != folder.parent:
        missing.append(folder)
        folder = folder.parent
    return missing


def remove_folders(folders: list[Path]) -> None:
    """Remove ``folders`` (:func:`missing_folders`' list, innermost first) while they are empty."""
    for folder in folders:
        try:
            folder.rmdir()
        except OSError:  # not empty (something else was written there), or gone
            return


def point_latest(root: Path, run: Path) -> Path:
    """Point ``root/latest`` at ``run`` (relative symlink, replaced atomically), or write its name
    to ``root/LATEST`` where symlinks cannot be made. Returns the pointer's path."""
    link = root / "latest"
    tmp = root / f".latest-{os.getpid()}"
    try:
        tmp.unlink(missing_ok=True)
        os.symlink(run.name, tmp, target_is_directory=True)
        os.replace(tmp, link)
        return link
    except OSError:
        tmp.unlink(missing_ok=True)
        from nsmooth_envs.files import atomic_write_text

        atomic_write_text(root / "LATEST", run.name + "\n")
        return root / "LATEST"


def plt_agg():
    """``matplotlib.pyplot`` on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def png_bytes(fig: Any, dpi: float = 100) -> bytes:
    """The figure as PNG bytes; the figure is closed."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    return buf.getvalue()


def save_png(fig: Any, path: Path, dpi: float = 100) -> Path:
    """Save the figure as PNG atomically (a reader never sees half a figure), close it."""
    atomic_write_bytes(path, png_bytes(fig, dpi))
    return path


def stage(message: str, start: float | None = None) -> None:
    """One line on stderr, flushed, terminal or log alike: a stage of a run (what it starts now),
    with the seconds since ``start`` (a ``time.perf_counter()``) when given."""
    elapsed = "" if start is None else f" ({time.perf_counter() - start:.1f} s)"
    sys.stderr.write(f"{message}{elapsed}\n")
    sys.stderr.flush()


class ProgressBar:
    """Progress on stderr, dependency-free: a bar on a terminal (or when ``enabled`` forces it);
    without a terminal (CI, ``nohup``, ``| tee``), one line when the work ends, with its elapsed
    time; nothing with ``enabled=False``."""

    def __init__(self, total: int, label: str = "", enabled: bool | None = None) -> None:
        self.total, self.label, self.done = max(int(total), 1), label, 0
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self.lines = enabled is None and not self.enabled  # a log, not a terminal: a line at the end
        self._start = time.perf_counter()

    def update(self, done: int) -> None:
        """Show ``done`` of ``total`` finished (with the elapsed time)."""
        self.done = done
        if not self.enabled:
            return
        frac = min(done / self.total, 1.0)
        bar = "#" * int(30 * frac)
        elapsed = time.perf_counter() - self._start
        sys.stderr.write(f"\r{self.label:28.28s} [{bar:30s}] {100 * frac:5.1f}% {elapsed:5.1f}s")
        sys.stderr.flush()

    def close(self) -> None:
        """End the bar's line (without a terminal: write the one line, ``label: done/total in t s``,
        if any work was done: a run refused before its first step leaves only its error)."""
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()
        elif self.lines and self.done > 0:
            elapsed = time.perf_counter() - self._start
            sys.stderr.write(f"{self.label}: {self.done}/{self.total} in {elapsed:.1f} s\n")
            sys.stderr.flush()
