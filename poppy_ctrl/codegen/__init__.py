"""CasADi functions compiled to C once per machine, cached on disk; CasADi's virtual machine when that fails.

:func:`compiled` generates a function's C source with CasADi's code generator, compiles it with the system's
C compiler (``$CC``, else ``cc``) into a shared library named by the SHA-256 of a key that identifies the
graph (the caller's: e.g. the source of the module that builds it and the model's numbers), the compiler, its
flags and CasADi's version, and loads it with ``casadi.external``. The library is kept in
``$POPPY_CTRL_CACHE`` (default: ``$XDG_CACHE_HOME/poppy_ctrl``, else ``~/.cache/poppy_ctrl``), written under a
temporary name and renamed into place, so concurrent processes never load a half-written file; later
processes load it at once.

Nothing depends on it for correctness: if there is no compiler, the compilation fails or times out, or the
cache folder cannot be written, the function itself is returned (the same graph, evaluated by CasADi's
virtual machine, several times slower). ``POPPY_CTRL_CODEGEN=0`` asks for that directly (the tests use it to
check both evaluations give the same results). :func:`last_outcome` says which one a name got, and why.

The package's modules build the graphs that are compiled this way from a model passed in (CasADi stays in this
package and ``trajopt``): :mod:`poppy_ctrl.codegen.ik`, the QP IK's iteration; :mod:`poppy_ctrl.codegen.whole_body`,
the floating lower body's Gauss-Newton iteration (the walk tracker's and the control tick's).

:class:`Evaluator` calls a served function on preallocated NumPy buffers: through ``ctypes`` straight into
the compiled library (about 1 us of overhead instead of CasADi's ~15 us per Python call, which dominates
small functions), or through the CasADi function when it was not compiled.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from collections.abc import Callable
from pathlib import Path

import casadi as ca
import numpy as np

FLAGS = ("-O1", "-fPIC", "-shared")  # -O2 compiles ~2x longer for ~5 % faster code
COMPILE_TIMEOUT = 120.0  # [s]
_loaded: dict[tuple[str, bool], ca.Function] = {}
_served: dict[tuple[str, bool], str] = {}  # how each of them was served
_outcome: dict[str, str] = {}
_library: dict[int, Path] = {}  # id of a served compiled function -> its library


def cache_dir() -> Path:
    if os.environ.get("POPPY_CTRL_CACHE"):
        return Path(os.environ["POPPY_CTRL_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "poppy_ctrl"


def last_outcome(name: str) -> str | None:
    """How :func:`compiled` last served ``name``: "compiled: <library>" or "virtual machine: <why>"."""
    return _outcome.get(name)


def _source(f: ca.Function) -> str:
    cg = ca.CodeGenerator(f"{f.name()}.c", {"with_header": False})
    cg.add(f)
    return cg.dump()


def compiled(name: str, key: str, build: Callable[[], ca.Function]) -> ca.Function:
    """The function ``build()`` returns (named ``name``), compiled; ``key`` must identify its graph exactly.

    A library cached under ``key`` (with the compiler, its flags and CasADi's version) is loaded without
    calling ``build``; else ``build()`` is compiled and cached. If compiling or loading fails, ``build()``
    itself is returned (CasADi's virtual machine). Served functions are kept for the process's lifetime.
    """
    compiler = os.environ.get("CC") or "cc"
    use_compiler = os.environ.get("POPPY_CTRL_CODEGEN", "1") != "0"
    digest = hashlib.sha256("\0".join([name, key, compiler, *FLAGS, ca.__version__]).encode()).hexdigest()[:20]
    memo = (digest, use_compiler)
    if memo in _loaded:
        _outcome[name] = _served[memo]
        return _loaded[memo]
    if not use_compiler:
        _outcome[name] = _served[memo] = "virtual machine: POPPY_CTRL_CODEGEN=0"
        f = _loaded[memo] = build()
        return f
    library = cache_dir() / f"{name}_{digest}.so"
    f = None
    try:
        if library.is_file():
            try:
                g = ca.external(name, str(library))
            except RuntimeError:  # a library that does not load (a damaged cache): built again below
                library.unlink(missing_ok=True)  # another process may have removed it first
        if not library.is_file():
            f = build()
            if f.name() != name:
                raise ValueError(f"build() made {f.name()!r}, not {name!r}")
            _build(_source(f), name, compiler, library)
            g = ca.external(name, str(library))
    except (OSError, RuntimeError, subprocess.SubprocessError) as e:
        why = str(e).strip().splitlines()
        _outcome[name] = f"virtual machine: {type(e).__name__}: {why[-1] if why else ''}"
        g = build() if f is None else f
    else:
        _outcome[name] = f"compiled: {library}"
        _library[id(g)] = library
    _loaded[memo], _served[memo] = g, _outcome[name]
    return g


def _build(source: str, name: str, compiler: str, library: Path) -> None:
    if shutil.which(compiler) is None:
        raise OSError(f"no C compiler {compiler!r} on PATH")
    library.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="poppy_ctrl_codegen_") as tmp:
        c_file = Path(tmp) / f"{name}.c"
        c_file.write_text(source)
        built = Path(tmp) / f"{name}.so"
        p = subprocess.run(
            [compiler, *FLAGS, "-o", str(built), str(c_file), "-lm"],
            capture_output=True,
            text=True,
            timeout=COMPILE_TIMEOUT,
            check=False,
        )
        if p.returncode != 0:
            raise RuntimeError(f"{compiler} failed ({p.returncode}): {p.stderr.strip()[-500:]}")
        staged = library.with_name(f".{library.name}.{os.getpid()}.tmp")
        try:
            shutil.copyfile(built, staged)
            os.replace(staged, library)
        finally:
            staged.unlink(missing_ok=True)


def cholesky_solve(A, b):
    """x = A^-1 b for a symmetric positive-definite SX matrix ``A`` (n, n) (an L L^T factorisation written out)."""
    n = A.shape[0]
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s = s - L[j][k] * L[j][k]
        L[j][j] = ca.sqrt(s)
        inv = 1.0 / L[j][j]
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s = s - L[i][k] * L[j][k]
            L[i][j] = s * inv
    y = [None] * n
    for i in range(n):
        s = b[i]
        for k in range(i):
            s = s - L[i][k] * y[k]
        y[i] = s / L[i][i]
    x = [None] * n
    for i in reversed(range(n)):
        s = y[i]
        for k in range(i + 1, n):
            s = s - L[k][i] * x[k]
        x[i] = s / L[i][i]
    return ca.vertcat(*x)


class Evaluator:
    """Calls a function :func:`compiled` served on fixed buffers: fill ``inputs[i]``, call, read ``outputs[i]``.

    Every input and output is dense float64 in CasADi's (column-major) order: ``inputs[i]`` has the shape of
    input ``i`` (a column vector as shape (rows,)) in Fortran order. ``native`` says whether calls go
    through ``ctypes`` into the compiled library (else through the CasADi function, the same numbers).
    """

    def __init__(self, f: ca.Function):
        self.f = f
        self.inputs = [_buffer(f.size_in(i)) for i in range(f.n_in())]
        self.outputs = [_buffer(f.size_out(i)) for i in range(f.n_out())]
        for i in range(f.n_in()):
            if not f.sparsity_in(i).is_dense():
                raise ValueError(f"{f.name()}: input {i} is sparse; an Evaluator needs dense inputs")
        library = _library.get(id(f))
        self.native = False
        if library is not None:
            try:
                self._bind(ctypes.CDLL(str(library)), f)
                self.native = True
            except (OSError, AttributeError, ValueError, ctypes.ArgumentError):
                self.native = False

    def _bind(self, lib, f: ca.Function) -> None:
        name = f.name()
        if getattr(lib, f"{name}_casadi_int_size")() != 8:
            raise ValueError("casadi_int is not 64-bit")
        sizes = [ctypes.c_longlong() for _ in range(4)]
        work = getattr(lib, f"{name}_work")
        if work(*[ctypes.byref(v) for v in sizes]) != 0:
            raise ValueError("work sizes")
        sz_arg, sz_res, sz_iw, sz_w = (int(v.value) for v in sizes)
        self._arg = (ctypes.c_void_p * max(sz_arg, 1))()
        self._res = (ctypes.c_void_p * max(sz_res, 1))()
        for i, a in enumerate(self.inputs):
            self._arg[i] = a.ctypes.data
        for i, r in enumerate(self.outputs):
            self._res[i] = r.ctypes.data
        self._iw = np.zeros(max(sz_iw, 1), dtype=np.int64)
        self._w = np.zeros(max(sz_w, 1))
        fn = getattr(lib, name)
        fn.argtypes = [ctypes.c_void_p] * 4 + [ctypes.c_int]
        fn.restype = ctypes.c_int
        self._lib = lib  # keeps the library loaded
        arg, res, iw, w = self._arg, self._res, self._iw.ctypes.data, self._w.ctypes.data
        self._call = lambda: fn(arg, res, iw, w, 0)

    def __call__(self) -> list[np.ndarray]:
        """Evaluate on ``inputs``; returns ``outputs`` (overwritten by the next call)."""
        if self.native:
            if self._call() != 0:
                raise RuntimeError(f"{self.f.name()}: the compiled function failed")
        else:
            for buf, value in zip(self.outputs, self.f(*self.inputs) if self.f.n_out() > 1 else [self.f(*self.inputs)]):
                buf[...] = value.full().reshape(buf.shape, order="F")
        return self.outputs


def _buffer(shape: tuple[int, int]) -> np.ndarray:
    rows, cols = shape
    return np.zeros(rows, order="F") if cols == 1 else np.zeros((rows, cols), order="F")
