"""The NMPC's SQP solver on compiled code (``NMPCConfig(compiled=True)``, what ``nsmooth benchmark``
runs): the same solver, bitwise, about twice as fast.

CasADi evaluates the problem's functions (cost, constraints, their Jacobian and the Lagrangian's
Hessian, four fifths of a solve's time) in its expression interpreter. :func:`compiled_nlpsol`
has CasADi write them as C (``generate_dependencies``), builds the C into a shared library with
the system's C compiler, once, and gives the SQP method that library instead: the same operations
in the same order on IEEE doubles (no ``-ffast-math``, no FMA contraction: :data:`FLAGS`), so
the same iterates and the same plans, bit for bit (``tests/test_nmpc.py``). Measured on the
pendulum, two 3 s episodes: 8.7 s interpreted, 4.9 s compiled at ``-O0`` (:data:`FLAGS`) after a
build of ~25 s (13 MB of C); ``-O1`` runs in 2.8 s after a build of ~100 s.

The library is kept in :func:`cache_dir`, named by the SHA-256 of its C source, the compiler (its
version), the flags, the machine and CasADi's version, so each problem (plant, nominal parameters,
period, settings) is built once per machine and found again by every later process; it is written
to a temporary name and renamed, so two processes building it at once leave one whole file.
Without a C compiler, or when the build or the load fails, the solver stays interpreted (the same
plans, slower) and a warning says why.
"""

from __future__ import annotations

import hashlib
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path
from typing import Any

import casadi as ca

__all__ = ["FLAGS", "cache_dir", "compiled_nlpsol"]

FLAGS = ("-O0", "-ffp-contract=off", "-fPIC", "-shared")
"""The C compiler's flags: unoptimised (its build pays for itself cold, ``-O1``'s does not; the module
docstring's numbers) and with no contraction of a multiply and an add into one FMA (whatever the
compiler's or the target's default), so that the plans are the interpreted solver's, bitwise."""
BUILD_TIMEOUT = 1800.0
"""Seconds a build may take before it is given up (the solver then runs interpreted)."""
_GENERATE = (
    "import sys, casadi; casadi.Function.deserialize(sys.stdin.read()).generate_dependencies(sys.argv[1])"
)
"""CasADi writes the generated C into the working directory: done in a child process started in a
temporary folder, so this process's working directory never changes."""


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


def _compiler_identity(compiler: str) -> bytes:
    """What the library's bits depend on besides its source: the compiler's version line, the
    flags, the machine and CasADi's version."""
    try:
        version = subprocess.run([compiler, "--version"], capture_output=True, text=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        version = ""
    parts = (
        compiler,
        version.splitlines()[0] if version else "",
        " ".join(FLAGS),
        platform.machine(),
        ca.__version__,
    )
    return "\0".join(parts).encode()


def _build(compiler: str, source: Path, library: Path) -> None:
    """Compile ``source`` into ``library``: into a temporary file beside it, then renamed (two
    processes building it at once leave one whole file; a failed build leaves none)."""
    handle, partial = tempfile.mkstemp(prefix=f".{library.name}.", suffix=".tmp", dir=library.parent)
    os.close(handle)
    try:
        subprocess.run(
            [compiler, *FLAGS, str(source), "-o", partial],
            check=True,
            capture_output=True,
            text=True,
            timeout=BUILD_TIMEOUT,
        )
        os.replace(partial, library)
    finally:
        Path(partial).unlink(missing_ok=True)


def compiled_nlpsol(solver: Any, plugin: str, options: dict[str, Any]) -> Any | None:
    """``solver`` (an ``nlpsol`` of ``plugin`` with ``options``: the SQP method, or IPOPT with
    ``solver="ipopt"``) on compiled code, its name kept; ``None`` (with a warning) when it cannot
    be built or loaded here. A cache folder that cannot be written: built for this process alone
    (with a warning). A cached library that does not load: removed and built again, once."""
    compiler = _compiler()
    if compiler is None:
        warnings.warn(
            "NMPC: no C compiler found (cc, gcc, clang or $CC): the solver runs interpreted", stacklevel=3
        )
        return None
    name = solver.name()
    try:
        with tempfile.TemporaryDirectory(prefix="nsmooth-nmpc-") as tmp:
            subprocess.run(
                [sys.executable, "-c", _GENERATE, f"{name}.c"],
                input=solver.serialize(),
                cwd=tmp,
                check=True,
                capture_output=True,
                text=True,
                timeout=BUILD_TIMEOUT,
            )
            source = Path(tmp) / f"{name}.c"
            digest = hashlib.sha256(source.read_bytes() + b"\0" + _compiler_identity(compiler)).hexdigest()
            folder = cache_dir()
            try:
                folder.mkdir(parents=True, exist_ok=True)
                writable = os.access(folder, os.W_OK)
            except OSError:
                writable = False
            if not writable:
                warnings.warn(
                    f"NMPC: {folder} cannot be written: the compiled solver is built for this process alone",
                    stacklevel=3,
                )
                folder = Path(tmp)
            library = folder / f"{name}-{digest[:20]}.so"
            for attempt in range(2):
                if not library.is_file():
                    _build(compiler, source, library)
                try:
                    return ca.nlpsol(name, plugin, str(library), options)
                except RuntimeError:
                    if attempt:
                        raise
                    library.unlink(missing_ok=True)  # a damaged or foreign file: built again
    except (OSError, RuntimeError, subprocess.SubprocessError) as exc:
        detail = (
            exc.stderr.strip()[-300:]
            if isinstance(exc, subprocess.CalledProcessError) and exc.stderr
            else exc
        )
        warnings.warn(
            f"NMPC: the compiled solver could not be built ({detail}); it runs interpreted", stacklevel=3
        )
    return None
