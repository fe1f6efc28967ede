"""The NMPC's SQP solver on compiled code (``NMPCConfig(compiled=True)``, what ``nsmooth benchmark``
runs): the same solver, bitwise, two to three times faster.

CasADi evaluates the problem's functions (cost, constraints, their Jacobian and the Lagrangian's
Hessian, four fifths of a solve's time) in its expression interpreter. :func:`compiled_nlpsol`
has CasADi write them as C (``generate_dependencies``), builds the C into a shared library with
the system's C compiler, once, and gives the SQP method that library instead: the same operations
in the same order on IEEE doubles (no ``-ffast-math``, no FMA contraction on the default target), so
the same iterates and the same plans, bit for bit (``tests/test_nmpc.py``). Measured on the
pendulum, two 3 s episodes: 8.7 s interpreted, 2.8 s compiled with ``-O1``, after a build of
about 100 s (13 MB of C); ``-O0`` builds in ~25 s and runs in 4.9 s.

The library is kept in :func:`cache_dir`, named by the SHA-256 of its C source, the compiler and
the flags, so each problem (plant, nominal parameters, period, settings) is built once per machine
and found again by every later process; it is written to a temporary name and renamed, so two
processes building it at once leave one whole file. Without a C compiler, or when the build or the
load fails, the solver stays interpreted (the same plans, slower) and a warning says why.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path
from typing import Any

import casadi as ca

__all__ = ["FLAGS", "cache_dir", "compiled_nlpsol"]

FLAGS = ("-O0", "-fPIC", "-shared")
"""The C compiler's flags: optimised, without anything that would reorder floating-point
arithmetic (so the plans are the interpreted solver's, bitwise)."""


def cache_dir() -> Path:
    """Where the built libraries are kept: ``$NSMOOTH_CACHE_DIR``, else ``nsmooth-nmpc`` under
    ``$NUMBA_CACHE_DIR`` when that is set (one folder for every compiled kernel of the run), else
    this package's ``__pycache__`` (where numba keeps the envs' and controllers' kernels)."""
    if os.environ.get("NSMOOTH_CACHE_DIR"):
        return Path(os.environ["NSMOOTH_CACHE_DIR"])
    if os.environ.get("NUMBA_CACHE_DIR"):
        return Path(os.environ["NUMBA_CACHE_DIR"]) / "nsmooth-nmpc"
    return Path(__file__).resolve().parent / "__pycache__"


def _compiler() -> str | None:
    for name in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def compiled_nlpsol(solver: Any, plugin: str, options: dict[str, Any]) -> Any | None:
    """``solver`` (an ``nlpsol`` of ``plugin`` with ``options``) on compiled code, its name kept;
    ``None`` (with a warning) when it cannot be built or loaded here."""
    compiler = _compiler()
    if compiler is None:
        warnings.warn(
            "NMPC: no C compiler found (cc, gcc, clang or $CC): the solver runs interpreted", stacklevel=3
        )
        return None
    name = solver.name()
    try:
        with tempfile.TemporaryDirectory(prefix="nsmooth-nmpc-") as tmp:
            here = os.getcwd()
            os.chdir(tmp)  # generate_dependencies writes into the working directory
            try:
                solver.generate_dependencies(f"{name}.c")
            finally:
                os.chdir(here)
            source = Path(tmp) / f"{name}.c"
            digest = hashlib.sha256()
            for part in (
                source.read_bytes(),
                compiler.encode(),
                " ".join(FLAGS).encode(),
                ca.__version__.encode(),
            ):
                digest.update(part + b"\0")
            folder = cache_dir()
            library = folder / f"{name}-{digest.hexdigest()[:20]}.so"
            if not library.is_file():
                folder.mkdir(parents=True, exist_ok=True)
                built = Path(tmp) / library.name
                subprocess.run(
                    [compiler, *FLAGS, str(source), "-o", str(built)],
                    check=True,
                    capture_output=True,
                    text=True,
                )
                partial = folder / f".{library.name}.{os.getpid()}.tmp"
                shutil.copyfile(built, partial)
                os.replace(partial, library)
        return ca.nlpsol(name, plugin, str(library), options)
    except (OSError, RuntimeError, subprocess.CalledProcessError) as exc:
        detail = exc.stderr.strip()[-300:] if isinstance(exc, subprocess.CalledProcessError) else exc
        warnings.warn(
            f"NMPC: the compiled solver could not be built ({detail}); it runs interpreted", stacklevel=3
        )
        return None
