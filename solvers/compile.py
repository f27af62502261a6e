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

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from ehas.errors import CodegenError, ParameterError

__all__ = ["CompileInfo", "compile_function", "compile_native", "cache_directory",
           "NativeFunction", "open_library", "library_symbol", "library_build_info"]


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


def open_library(path: str | os.PathLike[str]) -> ctypes.CDLL:
    p = Path(path)
    if not p.exists():
        raise CodegenError(f"shared library '{p}' does not exist")
    try:
        return ctypes.CDLL(str(p.resolve()))
    except OSError as exc:
        raise CodegenError(f"cannot load shared library '{p}': {exc}") from exc


def library_symbol(lib: ctypes.CDLL, sym: str, path: object) -> Any:
    try:
        return getattr(lib, sym)
    except AttributeError as exc:
        raise CodegenError(f"library '{path}' has no symbol '{sym}'") from exc


def library_build_info(lib: ctypes.CDLL, name: str, path: object) -> tuple[int, int]:
    real = library_symbol(lib, f"{name}_casadi_real_size", path)
    real.restype = ctypes.c_int
    isz = library_symbol(lib, f"{name}_casadi_int_size", path)
    isz.restype = ctypes.c_int
    return int(real()), int(isz())


class NativeFunction:
    """A compiled law called through ``ctypes``; works for double, float and int builds.

    Calling it with one array per input returns a list of dense output arrays (float64),
    the way ``casadi.Function`` returns DMs. The library's ``NAME_work`` and
    ``NAME_sparsity_*`` give the work sizes and shapes; work arrays are allocated once.
    """

    def __init__(self, path: str | os.PathLike[str], name: str) -> None:
        self.path = Path(path)
        self.name = name
        self._lib = open_library(path)
        real_size, int_size = library_build_info(self._lib, name, path)
        if real_size not in (4, 8) or int_size not in (4, 8):
            raise CodegenError(
                f"library '{path}' has sizeof(casadi_real) = {real_size}, sizeof(casadi_int) "
                f"= {int_size}; supported are 4 or 8"
            )
        self.precision = "double" if real_size == 8 else "float"
        self._real = ctypes.c_double if real_size == 8 else ctypes.c_float
        self._np_real = np.float64 if real_size == 8 else np.float32
        self._int = ctypes.c_longlong if int_size == 8 else ctypes.c_int
        lib = self._lib
        for sym in ("n_in", "n_out"):
            library_symbol(lib, f"{name}_{sym}", path).restype = self._int
        self._n_in = int(getattr(lib, f"{name}_n_in")())
        self._n_out = int(getattr(lib, f"{name}_n_out")())
        sizes = [self._int() for _ in range(4)]
        work = library_symbol(lib, f"{name}_work", path)
        work.restype = ctypes.c_int
        work(*[ctypes.byref(s) for s in sizes])
        self.sz_arg, self.sz_res, self.sz_iw, self.sz_w = (int(s.value) for s in sizes)
        self._shape_in = [self._sparsity(f"{name}_sparsity_in", i) for i in range(self._n_in)]
        self._shape_out = [self._sparsity(f"{name}_sparsity_out", i)
                           for i in range(self._n_out)]
        self._iw = (self._int * max(self.sz_iw, 1))()
        self._w = (self._real * max(self.sz_w, 1))()
        self._fun = library_symbol(lib, name, path)
        self._fun.restype = ctypes.c_int
        ptr = ctypes.POINTER(self._real)
        self._arg = (ptr * max(self.sz_arg, 1))()
        self._res = (ptr * max(self.sz_res, 1))()
        self._out = [np.zeros(r * c, dtype=self._np_real) for r, c in self._shape_out]

    def _sparsity(self, sym: str, i: int) -> tuple[int, int]:
        f = library_symbol(self._lib, sym, self.path)
        f.restype = ctypes.POINTER(self._int)
        p = f(self._int(i))
        nrow, ncol = int(p[0]), int(p[1])
        dense = int(p[2]) == 1 or (
            int(p[2 + ncol]) == nrow * ncol
        )
        if not dense:
            raise CodegenError(f"signal {i} of '{self.name}' is sparse; export_c writes dense")
        return nrow, ncol

    def n_in(self) -> int:
        """Number of inputs."""
        return self._n_in

    def n_out(self) -> int:
        """Number of outputs."""
        return self._n_out

    def size_in(self, i: int) -> tuple[int, int]:
        """Shape of input ``i``."""
        return self._shape_in[i]

    def size_out(self, i: int) -> tuple[int, int]:
        """Shape of output ``i``."""
        return self._shape_out[i]

    def __call__(self, *args: Any) -> list[np.ndarray]:
        if len(args) != self._n_in:
            raise ParameterError(f"{self.name} takes {self._n_in} inputs; got {len(args)}")
        bufs = []
        ptr = ctypes.POINTER(self._real)
        for i, (a, (r, c)) in enumerate(zip(args, self._shape_in, strict=True)):
            v = np.asarray(a, dtype=float)
            if v.size != r * c:
                raise ParameterError(
                    f"input {i} of {self.name} has {v.size} elements; expected {r}x{c}"
                )
            b = np.ascontiguousarray(v.reshape((r, c), order="F").ravel(order="F"),
                                     dtype=self._np_real)
            bufs.append(b)
            self._arg[i] = b.ctypes.data_as(ptr)
        for i, o in enumerate(self._out):
            self._res[i] = o.ctypes.data_as(ptr)
        flag = self._fun(self._arg, self._res, self._iw, self._w, ctypes.c_int(0))
        if flag != 0:
            raise CodegenError(f"compiled law '{self.name}' returned error flag {flag}")
        return [o.astype(np.float64).reshape((r, c), order="F")
                for o, (r, c) in zip(self._out, self._shape_out, strict=True)]


def compile_native(function: ca.Function, **options: Any) -> tuple[Any, CompileInfo]:
    """Like :func:`compile_function`, but the result is called through ``ctypes``.

    Inputs are numpy arrays and outputs come back as dense numpy arrays, with no DM
    conversions: for the simulator's chunk calls this saves about a third of the per-run
    overhead.  Falls back to the CasADi function (VM) with the same calling convention.
    """
    if not all(function.sparsity_in(i).is_dense() for i in range(function.n_in())) or \
            not all(function.sparsity_out(i).is_dense() for i in range(function.n_out())):
        dense_in = [ca.MX.sym(function.name_in(i), *function.size_in(i))
                    for i in range(function.n_in())]
        function = ca.Function(function.name(), dense_in,
                               [ca.densify(o) for o in function.call(dense_in)])
    compiled, info = compile_function(function, **options)
    if info.library is None:
        def vm(*args: Any) -> list[np.ndarray]:
            return [np.array(r) for r in compiled.call(list(args))]
        return vm, info
    return NativeFunction(info.library, function.name()), info
