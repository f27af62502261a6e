"""Compile CasADi functions through the system C compiler, with an on-disk cache.

:func:`compile_function` generates C for a function (CasADi's code generator), hashes the
source together with the compiler and its flags, and builds a shared library in the user
cache directory (``$EHAS_CACHE_DIR``, else ``$XDG_CACHE_HOME/ehas``, else
``~/.cache/ehas``).  A rerun with the same model and options finds the library and skips the
compiler.  Where no compiler exists, or it fails, the CasADi virtual machine is used and the
reason is reported: compiling is an optimisation here, never a requirement (generated-C
export proper, which must fail loudly, is :mod:`ehas.design.codegen`).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import casadi as ca

__all__ = ["CompileInfo", "compile_function", "cache_directory"]


@dataclass(frozen=True)
class CompileInfo:
    """How a function was made fast.

    Attributes
    ----------
    mode : {"compiled", "cached", "vm"}
        ``compiled``: built now; ``cached``: library found in the cache; ``vm``: CasADi
        virtual machine (no compiler, or compiling failed).
    seconds : float
        Wall time of code generation and compilation [s] (0 for a cache hit).
    library : str or None
        Path of the shared library.
    reason : str
        Why the VM was used, empty otherwise.
    """

    mode: str
    seconds: float
    library: str | None = None
    reason: str = ""


def cache_directory() -> Path:
    """The user cache directory of compiled artifacts (created on demand)."""
    root = os.environ.get("EHAS_CACHE_DIR")
    if root:
        path = Path(root)
    else:
        base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
        path = Path(base) / "ehas"
    path.mkdir(parents=True, exist_ok=True)
    return path


def compile_function(function: ca.Function, *, compiler: str | None = None,
                     flags: tuple[str, ...] = ("-O2",), use_cache: bool = True
                     ) -> tuple[ca.Function, CompileInfo]:
    """Compile ``function`` to native code, or fall back to the VM.

    Parameters
    ----------
    function : casadi.Function
        Any CasADi function (SX or MX, with calls).
    compiler : str, optional
        C compiler; default ``$CC`` or ``gcc``.
    flags : tuple of str
        Optimisation flags.  ``-O2`` is the default: measured on the 22-state EH
        closed-loop chunk, it runs 20 % faster than ``-O1`` (193× against 161× real time
        per core) and ``-O3`` is slower (137×); it compiles in about 1 s, once, since the
        library is cached.  No ``-ffast-math``: results stay bitwise those of the VM.
    use_cache : bool
        Look up and store the library in :func:`cache_directory`.

    Returns
    -------
    (casadi.Function, CompileInfo)
        The compiled function (same name and signature), or ``function`` itself with
        ``mode="vm"``.
    """
    import time

    compiler = compiler or os.environ.get("CC") or "gcc"
    exe = shutil.which(compiler)
    if exe is None:
        return function, CompileInfo("vm", 0.0, None, f"C compiler {compiler!r} not found")
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="ehas-cg-") as tmp:
        name = function.name()
        try:
            cg = ca.CodeGenerator(f"{name}.c", {"with_header": False})
            cg.add(function)
            source_path = Path(cg.generate(tmp + os.sep))
        except RuntimeError as exc:  # e.g. a function that is itself an external library
            return function, CompileInfo("vm", time.perf_counter() - start, None,
                                         f"code generation failed: {str(exc)[-300:]}")
        source = source_path.read_bytes()
        key = hashlib.sha256(source + exe.encode() + " ".join(flags).encode()
                             + ca.__version__.encode()).hexdigest()[:20]
        target = (cache_directory() if use_cache else Path(tmp)) / f"{name}_{key}.so"
        if use_cache and target.exists():
            return ca.external(name, str(target)), CompileInfo("cached", 0.0, str(target))
        partial = target.with_suffix(f".{os.getpid()}.tmp")
        # --no-undefined: a function that calls an external library (casadi.external)
        # would otherwise build, then kill the process at its first call with a symbol
        # lookup error; this way it fails to link and falls back to the VM.
        cmd = [exe, "-shared", "-fPIC", *flags, "-o", str(partial), str(source_path), "-lm",
               "-Wl,--no-undefined"]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            return function, CompileInfo("vm", time.perf_counter() - start, None,
                                         f"compiler failed: {proc.stderr.strip()[:400]}")
        os.replace(partial, target)
        compiled = ca.external(name, str(target))
    return compiled, CompileInfo("compiled", time.perf_counter() - start, str(target))
