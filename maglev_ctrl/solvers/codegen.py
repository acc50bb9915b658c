"""Compile CasADi Functions to machine code once, and reuse the result across processes.

:func:`compiled` generates C for a Function (CasADi's code generator), compiles it with the
system C compiler (``cc``/``gcc``, ``-O2``) into a shared library kept in a cache folder
keyed by a hash of the generated source, and loads it back with ``casadi.external``. The
compiled Function computes the same numbers as the virtual machine (checked by
``tests/test_codegen.py``), about twice as fast for the Newmark step. Processes that need
the same library at the same time (a study's compile-ahead child and its sweep's workers)
compile it once: the others wait on a lock file beside it, then load it.

Environment: ``MAGLEV_CTRL_COMPILE=0`` turns compilation off (the virtual machine is used);
``MAGLEV_CTRL_CACHE`` sets the cache folder (default ``~/.cache/maglev_ctrl``). When no
compiler is found or compilation fails, a warning is issued once and the Function is used
as it is: slower, never different.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from contextlib import contextmanager
from pathlib import Path

import casadi as ca

__all__ = ["compiled", "compiled_library", "generated_source", "library", "load_library",
           "cache_dir", "enabled", "compiler"]

_loaded: dict[str, ca.Function] = {}
_warned = False


def cache_dir() -> Path:
    return Path(os.environ.get("MAGLEV_CTRL_CACHE", Path.home() / ".cache" / "maglev_ctrl"))


def enabled() -> bool:
    """Compilation is on (``MAGLEV_CTRL_COMPILE`` is not ``0``)."""
    return os.environ.get("MAGLEV_CTRL_COMPILE", "1") != "0"


def compiler() -> str | None:
    """The C compiler compilation uses (``$CC``, ``cc`` or ``gcc``), or None."""
    for cc in (os.environ.get("CC"), "cc", "gcc"):
        if cc and shutil.which(cc):
            return cc
    return None


def compiled(fun: ca.Function) -> ca.Function:
    """``fun`` as a compiled external Function (same name, inputs and outputs)."""
    return compiled_library(fun)[0]


def compiled_library(fun: ca.Function) -> tuple[ca.Function, Path | None]:
    """:func:`compiled` and the library it loaded (None where ``fun`` itself is returned:
    compilation off, no compiler, or it failed)."""
    if not enabled():
        return fun, None
    lib = library(fun.name(), generated_source(fun))
    if lib is None:
        return fun, None
    return load_library(fun.name(), lib), lib


def generated_source(fun: ca.Function) -> str:
    """The C source CasADi's code generator writes for ``fun`` (no header file)."""
    with tempfile.TemporaryDirectory() as tmp:
        gen = ca.CodeGenerator(f"{fun.name()}.c", {"with_header": False})
        gen.add(fun)
        cwd = os.getcwd()
        try:
            os.chdir(tmp)
            gen.generate()
        finally:
            os.chdir(cwd)
        return (Path(tmp) / f"{fun.name()}.c").read_text()


def library(name: str, code: str) -> Path | None:
    """The shared library compiled from the C source ``code`` (``-O2``), in the cache folder
    under ``name`` and a hash of the source and the compiler: compiled once per machine
    (processes that need it at the same time wait on a lock file), found again after.
    None, with a warning once, when compilation is off, no compiler is found or it
    fails."""
    global _warned
    if not enabled():
        return None
    cc = compiler()
    if cc is None:
        if not _warned:
            warnings.warn("no C compiler found: CasADi Functions run in the virtual machine",
                          stacklevel=3)
            _warned = True
        return None
    key = hashlib.sha256((code + cc).encode()).hexdigest()[:20]
    folder = cache_dir()
    lib = folder / f"{name}_{key}.so"
    if str(lib) in _loaded or lib.exists():
        return lib
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with _build_lock(folder / f".{lib.name}.lock"):
            if not lib.exists():         # another process may have built it meanwhile
                with tempfile.TemporaryDirectory() as tmp:
                    src = Path(tmp) / f"{name}.c"
                    src.write_text(code)
                    _build(cc, src, Path(tmp) / "lib.so", lib)
    except (OSError, subprocess.SubprocessError) as exc:
        if not _warned:
            warnings.warn(f"compiling {name} failed ({exc}); using the CasADi virtual "
                          "machine", stacklevel=3)
            _warned = True
        return None
    return lib


def load_library(name: str, lib: Path) -> ca.Function:
    """The Function ``name`` of the compiled library ``lib``, loaded once per process."""
    ext = _loaded.get(str(lib))
    if ext is None:
        ext = _loaded[str(lib)] = ca.external(name, str(lib))
    return ext


def _build(cc: str, src: Path, out: Path, lib: Path) -> None:
    """Compile ``src`` into ``out`` and move it to ``lib`` atomically."""
    subprocess.run([cc, "-O2", "-shared", "-fPIC", "-o", str(out), str(src), "-lm"],
                   check=True, capture_output=True, timeout=600)
    part = lib.parent / f".{lib.name}.{os.getpid()}.tmp"
    shutil.copyfile(out, part)
    os.replace(part, lib)                    # atomic: a reader sees all of it or nothing


@contextmanager
def _build_lock(path: Path):
    """An exclusive lock on ``path`` while one process compiles a library: the others that
    need it at the same time (a study's compile-ahead child, a sweep's workers) wait for it
    instead of running gcc on the same source again. The kernel releases it when its holder
    exits, killed or not. No lock where ``fcntl`` is missing (each process compiles; the
    atomic move keeps the result consistent)."""
    try:
        import fcntl
    except ImportError:
        yield
        return
    with open(path, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)

