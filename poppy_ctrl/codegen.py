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
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from collections.abc import Callable
from pathlib import Path

import casadi as ca

FLAGS = ("-O1", "-fPIC", "-shared")  # -O2 compiles ~2x longer for ~5 % faster code
COMPILE_TIMEOUT = 120.0  # [s]
_loaded: dict[tuple[str, bool], ca.Function] = {}
_served: dict[tuple[str, bool], str] = {}  # how each of them was served
_outcome: dict[str, str] = {}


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
                library.unlink()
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
