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

import numpy as np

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
    return _compiled(name, src.read_bytes(), str(src))


def _compiled(name: str, code: bytes, label: str) -> Path:
    """The shared library of C source ``code``, named ``<name>-<hash of code and flags>.so``,
    compiled into :func:`library_dir` if it is not there yet (``label`` names the source in
    errors)."""
    cc = _compiler()
    digest = hashlib.sha256(code + " ".join((cc,) + CFLAGS).encode()).hexdigest()[:16]
    out_dir = library_dir()
    out_dir.mkdir(parents=True, exist_ok=True)
    lib = out_dir / f"{name}-{digest}.so"
    if lib.is_file():
        return lib
    fd, tmp = tempfile.mkstemp(prefix=f".{name}-", suffix=".so", dir=out_dir)
    os.close(fd)
    src_fd, src_tmp = tempfile.mkstemp(prefix=f".{name}-", suffix=".c", dir=out_dir)
    try:
        with os.fdopen(src_fd, "wb") as f:
            f.write(code)
        res = subprocess.run([cc, *CFLAGS, "-o", tmp, src_tmp, "-lm"], capture_output=True, text=True)
        if res.returncode != 0:
            raise NativeBuildError(f"{label}: {cc} failed ({res.returncode}):\n{res.stderr.strip()}")
        os.replace(tmp, lib)
    finally:
        for path in (tmp, src_tmp):
            if os.path.exists(path):
                os.unlink(path)
    return lib


class CompiledFunction:
    """A CasADi Function generated as C, compiled (:func:`compile_casadi`) and called through
    ctypes on buffers allocated once: write the inputs into :attr:`inputs`, call, read
    :attr:`outputs`. Every input and output is dense; a (rows, cols) CasADi matrix is held
    column-major, i.e. as a C-ordered numpy array of shape (cols, rows)."""

    def __init__(self, lib: ctypes.CDLL, f) -> None:
        name = f.name()
        self.name = name
        self._fn = getattr(lib, name)
        self._fn.restype = ctypes.c_int
        self._fn.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]
        sz = [ctypes.c_longlong() for _ in range(4)]
        work = getattr(lib, f"{name}_work")
        work.restype = ctypes.c_int
        work(*(ctypes.byref(v) for v in sz))
        n_arg, n_res, n_iw, n_w = (int(v.value) for v in sz)
        self.inputs = [np.zeros((f.size2_in(i), f.size1_in(i))) for i in range(f.n_in())]
        self.outputs = [np.zeros((f.size2_out(i), f.size1_out(i))) for i in range(f.n_out())]
        self._arg = (ctypes.c_void_p * max(n_arg, 1))(*[a.ctypes.data for a in self.inputs])
        self._res = (ctypes.c_void_p * max(n_res, 1))(*[a.ctypes.data for a in self.outputs])
        self._iw = np.zeros(max(n_iw, 1), dtype=np.int64)
        self._w = np.zeros(max(n_w, 1))
        self._call = (self._arg, self._res, self._iw.ctypes.data, self._w.ctypes.data)

    def __call__(self) -> None:
        code = self._fn(*self._call, 0)
        if code != 0:
            raise RuntimeError(f"{self.name}: the generated function returned {code}")


def compile_casadi(name: str, functions) -> dict[str, CompiledFunction]:
    """Generate C for the CasADi ``functions`` (dense inputs and outputs), compile it once per
    distinct code (cached as a kernel is) and return {function name: CompiledFunction}."""
    import casadi as ca

    for f in functions:
        for i in range(f.n_in()):
            if not f.sparsity_in(i).is_dense():
                raise ValueError(f"{f.name()}: input {i} is not dense")
        for i in range(f.n_out()):
            if not f.sparsity_out(i).is_dense():
                raise ValueError(f"{f.name()}: output {i} is not dense")
    gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
    for f in functions:
        gen.add(f)
    lib = ctypes.CDLL(str(_compiled(name, gen.dump().encode(), f"generated {name}.c")))
    return {f.name(): CompiledFunction(lib, f) for f in functions}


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
