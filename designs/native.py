"""The C kernels of the designs (``designs/csrc/*.c``), compiled once with the system C compiler.

A kernel is compiled at its first use into a shared library named by the hash of its source
and of the compiler flags, so an edited source is rebuilt and an unchanged one is loaded as
it is. The library goes to ``$CARTPOLE_NATIVE_DIR`` if set, else ``build/native`` of the
source tree when it is writable, else the user's cache directory. Concurrent first uses (the
batch runs workers in parallel) are safe: each compiles into a temporary file and renames it.
``python -m designs.native`` builds every kernel (``make`` does so before the tests).
"""

from __future__ import annotations

import ctypes
import hashlib
import io
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

SOURCE_DIR = Path(__file__).resolve().parent / "csrc"

#: Flags of every kernel: optimized for this machine (the library is built where it runs).
CFLAGS = ("-O3", "-march=native", "-fPIC", "-shared", "-std=c99")

_LOADED: dict[str, ctypes.CDLL] = {}


class NativeBuildError(RuntimeError):
    """A C kernel could not be compiled (no C compiler, or the compiler failed)."""


def _compiler() -> str:
    for cc in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if cc and shutil.which(cc):
            return cc
    raise NativeBuildError("no C compiler found (set CC, or install gcc): the MPC kernels are C")


def library_dir() -> Path:
    """Where compiled kernels are kept (see the module docstring)."""
    env = os.environ.get("CARTPOLE_NATIVE_DIR")
    if env:
        return Path(env)
    tree = SOURCE_DIR.parents[1] / "build" / "native"
    try:
        tree.mkdir(parents=True, exist_ok=True)
        if os.access(tree, os.W_OK):
            return tree
    except OSError:
        pass
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "cartpole-cosim" / "native"


def library_path(name: str) -> Path:
    """Path of the compiled kernel ``name`` (``designs/csrc/<name>.c``), built if missing."""
    src = SOURCE_DIR / f"{name}.c"
    if not src.is_file():
        raise NativeBuildError(f"{src}: no such kernel source")
    cc = _compiler()
    digest = hashlib.sha256(src.read_bytes() + " ".join((cc,) + CFLAGS).encode()).hexdigest()[:16]
    out_dir = library_dir()
    out_dir.mkdir(parents=True, exist_ok=True)
    lib = out_dir / f"{name}-{digest}.so"
    if lib.is_file():
        return lib
    fd, tmp = tempfile.mkstemp(prefix=f".{name}-", suffix=".so", dir=out_dir)
    os.close(fd)
    try:
        res = subprocess.run([cc, *CFLAGS, "-o", tmp, str(src), "-lm"], capture_output=True, text=True)
        if res.returncode != 0:
            raise NativeBuildError(f"{src}: {cc} failed ({res.returncode}):\n{res.stderr.strip()}")
        os.replace(tmp, lib)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return lib


def load(name: str) -> ctypes.CDLL:
    """The kernel ``name`` as a ctypes library (compiled on first use, loaded once per process)."""
    if name not in _LOADED:
        _LOADED[name] = ctypes.CDLL(str(library_path(name)))
    return _LOADED[name]


def main() -> int:
    for src in sorted(SOURCE_DIR.glob("*.c")):
        print(library_path(src.stem))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


class quiet_c_output:
    """Context manager: whatever solver code writes to stdout and stderr inside it is
    discarded — CasADi's dump of a failing QP's matrices (CasADi's Python module sends its
    output streams to ``sys.stdout``/``sys.stderr``), OSQP's or HPIPM's own C error lines
    (file descriptors 1 and 2). The C stdio buffers are flushed before the descriptors are
    restored, so nothing leaks out later. Process-wide: meant around one solver call of a
    single-threaded controller."""

    _libc = None

    def __enter__(self):
        if quiet_c_output._libc is None:
            quiet_c_output._libc = ctypes.CDLL(None)
        self._saved = [os.dup(1), os.dup(2)]
        self._null = os.open(os.devnull, os.O_WRONLY)
        self._libc.fflush(None)
        os.dup2(self._null, 1)
        os.dup2(self._null, 2)
        self._py = sys.stdout, sys.stderr
        sys.stdout = sys.stderr = io.StringIO()
        return self

    def __exit__(self, *exc) -> None:
        sys.stdout, sys.stderr = self._py
        self._libc.fflush(None)
        for fd, saved in zip((1, 2), self._saved):
            os.dup2(saved, fd)
            os.close(saved)
        os.close(self._null)
