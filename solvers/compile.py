"""Compile C through the system compiler into a cache of shared libraries you can trust.

:func:`build_library` compiles a set of C files with given flags into a shared library in
the user cache directory (``$EHAS_CACHE_DIR``, else ``$XDG_CACHE_HOME/ehas``, else
``~/.cache/ehas``); :func:`compile_function` generates C for a CasADi function and builds
it that way.  A rerun with the same sources, compiler and flags finds the library and skips
the compiler.  Both the simulator (:func:`compile_native`) and the C export
(:func:`ehas.design.codegen.compile_shared`) build through this one path.

Trust rules of the cache
------------------------
- An entry is keyed by the SHA-256 of the sources (names and bytes), the compiler (its
  resolved path and the output of ``--version``), the flags and the CasADi version.
- The compiler writes to a temporary name in the cache folder, which is then renamed
  atomically; the library's own SHA-256 goes into a manifest (``NAME_KEY.json``), written
  (atomically, too) after the rename.
- Before every ``dlopen`` the library's SHA-256 is recomputed and compared with the
  manifest.  A missing, empty, truncated, replaced or garbage entry is never loaded: it is
  removed and rebuilt, and one line on stderr says so.
- A process holds an exclusive lock on an entry (``NAME_KEY.lock``) while it checks,
  builds, renames and records it, so concurrent processes never see half an entry.
- The cache folder must be a directory owned by the current user and writable by nobody
  else (no group or world write bit); otherwise :class:`~ehas.errors.ParameterError`
  names ``EHAS_CACHE_DIR``.

Where no compiler exists, or it fails, :func:`compile_function` falls back to the CasADi
virtual machine and reports the reason: compiling is an optimisation there, never a
requirement.  :func:`build_library` (used by the C export, which must fail loudly) raises
:class:`~ehas.errors.CodegenError` instead.
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import os
import shlex
import shutil
import stat
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from ehas.errors import CodegenError, ParameterError

try:  # POSIX; elsewhere entries are built without a lock
    import fcntl
except ImportError:  # pragma: no cover
    fcntl = None  # type: ignore[assignment]

__all__ = ["CompileInfo", "LibraryBuild", "compile_function", "compile_native",
           "build_library", "build_objects", "cache_directory", "compiler_identity",
           "verify_library", "NativeFunction", "open_library", "library_symbol",
           "library_build_info"]

_CACHE_ENV = "EHAS_CACHE_DIR"
_COMPILE_TIMEOUT_S = 600.0
_KEY_CHARS = 24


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


@dataclass(frozen=True)
class LibraryBuild:
    """A verified shared library of the cache, from :func:`build_library`.

    Attributes
    ----------
    path : pathlib.Path
        The library in the cache folder.
    sha256 : str
        Its SHA-256 (hex), as recorded in the manifest and checked before loading.
    mode : {"compiled", "cached"}
        Built now, or found (and verified) in the cache.
    seconds : float
        Wall time of the compilation [s] (0 for a cache hit).
    """

    path: Path
    sha256: str
    mode: str
    seconds: float


def cache_directory() -> Path:
    """The user cache folder of compiled libraries, created (mode 0700) on demand.

    Raises
    ------
    ParameterError
        The folder (``$EHAS_CACHE_DIR`` or the default) is a file, cannot be created, is
        not owned by the current user, or is group- or world-writable.
    """
    root = os.environ.get(_CACHE_ENV)
    if root:
        path = Path(root)
        origin = f"{_CACHE_ENV} = {root!r}"
    else:
        base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
        path = Path(base) / "ehas"
        origin = f"the cache folder '{path}' ({_CACHE_ENV} is not set)"
    if path.exists() and not path.is_dir():
        raise ParameterError(f"{origin} is not a directory; set {_CACHE_ENV} to a folder "
                             "owned by you and writable only by you")
    try:
        path.mkdir(mode=0o700, parents=True, exist_ok=True)
        info = path.stat()
    except OSError as exc:
        raise ParameterError(f"{origin} cannot be created or read ({exc.strerror}); set "
                             f"{_CACHE_ENV} to a folder owned by you") from exc
    if hasattr(os, "geteuid") and info.st_uid != os.geteuid():
        raise ParameterError(f"{origin} is owned by uid {info.st_uid}, not by you (uid "
                             f"{os.geteuid()}); a library there could run code in ehas. Set "
                             f"{_CACHE_ENV} to a folder owned by you")
    if info.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        raise ParameterError(f"{origin} is group- or world-writable (mode "
                             f"{stat.S_IMODE(info.st_mode):o}); a library there could run "
                             f"code in ehas. Use chmod go-w, or set {_CACHE_ENV} to a private "
                             "folder")
    return path


def compiler_identity(compiler: str | None = None) -> tuple[list[str], str]:
    """The compiler command (resolved path first) and its ``--version`` text.

    Parameters
    ----------
    compiler : str, optional
        Command, possibly with words (``"gcc -m64"``); default ``$CC`` or ``gcc``.

    Raises
    ------
    CodegenError
        The compiler is not found or does not answer ``--version``.
    """
    command = compiler or os.environ.get("CC") or "gcc"
    words = shlex.split(command)
    exe = shutil.which(words[0]) if words else None
    if exe is None:
        raise CodegenError(f"C compiler '{command}' not found; set CC or install gcc")
    try:
        proc = subprocess.run([exe, *words[1:], "--version"], capture_output=True, text=True,
                              timeout=60, check=False)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise CodegenError(f"C compiler '{command}' does not answer --version: {exc}") \
            from exc
    return [str(Path(exe).resolve()), *words[1:]], proc.stdout + proc.stderr


def _sha256_file(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _manifest_path(library: Path) -> Path:
    return library.with_suffix(".json")


def _read_manifest(library: Path) -> dict[str, Any] | None:
    try:
        doc = json.loads(_manifest_path(library).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict) or not isinstance(doc.get("sha256"), str):
        return None
    return doc


def verify_library(library: str | os.PathLike[str]) -> str | None:
    """Why a cached library must not be loaded, or ``None`` when it matches its manifest.

    The library's SHA-256 is recomputed and compared with the one its manifest
    (``NAME_KEY.json`` beside it) recorded after the build.
    """
    path = Path(library)
    if path.is_symlink() or not path.is_file():
        return "the library is missing or not a regular file"
    doc = _read_manifest(path)
    if doc is None:
        return "its manifest is missing or unreadable"
    size = path.stat().st_size
    if size != doc.get("size"):
        return f"its size is {size} bytes, the manifest says {doc.get('size')}"
    if _sha256_file(path) != doc["sha256"]:
        return "its SHA-256 differs from the manifest"
    return None


def _discard(library: Path, reason: str) -> None:
    print(f"ehas: cache entry '{library.name}' is not trusted ({reason}); recompiling",
          file=sys.stderr)
    for p in (library, _manifest_path(library)):
        try:
            p.unlink()
        except FileNotFoundError:
            pass
        except OSError as exc:
            raise ParameterError(f"cannot remove the untrusted cache entry '{p}' "
                                 f"({exc.strerror}); check {_CACHE_ENV}") from exc


def _write_atomic(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _build_key(sources: Sequence[Path], headers: Sequence[Path], compiler: list[str],
               version: str, flags: Sequence[str], link: Sequence[str]) -> str:
    digest = hashlib.sha256()
    for part in (*compiler, version, "\0flags", *flags, "\0link", *link, ca.__version__):
        digest.update(part.encode() + b"\0")
    for group in (sources, headers):
        digest.update(b"\0files")
        for src in group:
            digest.update(src.name.encode() + b"\0")
            digest.update(hashlib.sha256(src.read_bytes()).digest())
    return digest.hexdigest()[:_KEY_CHARS]


def build_library(sources: Sequence[str | os.PathLike[str]], *, name: str,
                  flags: Sequence[str] = ("-O2",), compiler: str | None = None,
                  link_flags: Sequence[str] = ("-lm",), use_cache: bool = True,
                  build_dir: str | os.PathLike[str] | None = None,
                  headers: Sequence[str | os.PathLike[str]] = ()) -> LibraryBuild:
    """Compile C files with flags into a shared library, through the trusted cache.

    Parameters
    ----------
    sources : sequence of path-like
        The C files (compiled in this order; headers they include must lie beside them).
    name : str
        Stem of the library file, ``NAME_KEY.so``.
    flags : sequence of str
        Compiler flags; ``-shared -fPIC`` are added.
    compiler : str, optional
        Default ``$CC`` or ``gcc``.
    link_flags : sequence of str
        Placed after the sources (libraries such as ``-lm``).
    use_cache : bool
        False builds into ``build_dir`` (required then) without cache look-up.
    build_dir : path-like, optional
        Folder of an uncached build.
    headers : sequence of path-like
        Local headers the sources include (their bytes enter the key, so that a changed
        header is a new entry).

    Returns
    -------
    LibraryBuild
        The verified library.

    Raises
    ------
    CodegenError
        The compiler is missing or fails (its stderr is in the message).
    ParameterError
        The cache folder is unsafe (see :func:`cache_directory`).
    """
    paths = [Path(s) for s in sources]
    header_paths = [Path(h) for h in headers]
    if not paths:
        raise ParameterError("sources is empty; give at least one C file")
    for p in (*paths, *header_paths):
        if not p.is_file():
            raise CodegenError(f"C file '{p}' does not exist")
    command, version = compiler_identity(compiler)
    key = _build_key(paths, header_paths, command, version, flags, link_flags)
    if use_cache:
        folder = cache_directory()
    elif build_dir is None:
        raise ParameterError("build_dir is required when use_cache is False")
    else:
        folder = Path(build_dir)
    target = folder / f"{name}_{key}.so"
    with _entry_lock(target, use_cache):
        if use_cache and (target.exists() or target.is_symlink()
                          or _manifest_path(target).exists()):
            reason = verify_library(target)
            if reason is None:
                doc = _read_manifest(target)
                return LibraryBuild(target, str(doc["sha256"]) if doc else "", "cached", 0.0)
            _discard(target, reason)
        return _compile_entry(target, paths, command, flags, link_flags)


@contextmanager
def _entry_lock(target: Path, enabled: bool) -> Iterator[None]:
    """Hold an exclusive lock on a cache entry (``NAME_KEY.lock``) while it is checked,
    built, renamed and given its manifest, so that a concurrent process never sees a
    library without its manifest (and takes it for an untrusted one)."""
    if not enabled or fcntl is None:
        yield
        return
    fd = os.open(target.with_suffix(".lock"), os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o600)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


def build_objects(sources: Sequence[str | os.PathLike[str]], *, prefix: str,
                  flags: Sequence[str] = ("-O2",), compiler: str | None = None,
                  headers: Sequence[str | os.PathLike[str]] = ()) -> list[LibraryBuild]:
    """Compile C files one by one (``-c -fPIC``) into object files of the trusted cache.

    The same rules as :func:`build_library` (key, lock, atomic rename, SHA-256 manifest),
    one entry ``PREFIX_STEM_KEY.o`` per file: objects of sources that never change (a
    vendored solver) are compiled once, then linked into every library that needs them
    (give their paths among the ``sources`` of :func:`build_library`, which hashes their
    bytes into the library's key).

    Parameters
    ----------
    sources : sequence of path-like
        The C files (each compiled in its own folder: headers it includes lie beside it or
        on an ``-I`` of ``flags`` relative to that folder).
    prefix : str
        Stem prefix of the object files.
    flags : sequence of str
        Compiler flags; ``-c -fPIC`` are added.
    compiler : str, optional
        Default ``$CC`` or ``gcc``.
    headers : sequence of path-like
        Headers they include (their bytes enter every key).

    Returns
    -------
    list of LibraryBuild
        The verified object files, in the order of ``sources``.

    Raises
    ------
    CodegenError
        The compiler is missing or fails.
    ParameterError
        The cache folder is unsafe (see :func:`cache_directory`).
    """
    paths = [Path(s) for s in sources]
    header_paths = [Path(h) for h in headers]
    for p in (*paths, *header_paths):
        if not p.is_file():
            raise CodegenError(f"C file '{p}' does not exist")
    command, version = compiler_identity(compiler)
    folder = cache_directory()
    built = []
    for src in paths:
        key = _build_key([src], header_paths, command, version, flags, ("-c", "-fPIC"))
        target = folder / f"{prefix}_{src.stem}_{key}.o"
        with _entry_lock(target, True):
            if target.exists() or target.is_symlink() or _manifest_path(target).exists():
                reason = verify_library(target)
                if reason is None:
                    doc = _read_manifest(target)
                    built.append(LibraryBuild(target, str(doc["sha256"]) if doc else "",
                                              "cached", 0.0))
                    continue
                _discard(target, reason)
            built.append(_compile_entry(target, [src], command, flags, (), object_only=True))
    return built


def _compile_entry(target: Path, paths: Sequence[Path], command: list[str],
                   flags: Sequence[str], link_flags: Sequence[str], *,
                   object_only: bool = False) -> LibraryBuild:
    start = time.perf_counter()
    fd, partial = tempfile.mkstemp(dir=target.parent, prefix=f".{target.stem}.",
                                   suffix=f"{target.suffix}.tmp")
    os.close(fd)
    try:
        cmd = [*command, "-c" if object_only else "-shared", "-fPIC", *flags, "-o", partial,
               *[str(p.resolve()) for p in paths], *link_flags]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, check=False,
                                  timeout=_COMPILE_TIMEOUT_S, cwd=paths[0].parent)
        except (OSError, subprocess.TimeoutExpired) as exc:
            raise CodegenError(f"compiling {', '.join(p.name for p in paths)} could not run "
                               f"{shlex.join(cmd)}: {exc}") from exc
        if proc.returncode != 0:
            raise CodegenError(
                f"compiling {', '.join(p.name for p in paths)} failed (exit "
                f"{proc.returncode}): {shlex.join(cmd)}\n--- stderr ---\n"
                f"{proc.stderr.strip()}")
        digest = _sha256_file(Path(partial))
        size = Path(partial).stat().st_size
        os.chmod(partial, 0o755)
        os.replace(partial, target)
    finally:
        Path(partial).unlink(missing_ok=True)
    manifest = {"sha256": digest, "size": size, "sources": [p.name for p in paths],
                "compiler": command, "flags": list(flags), "link_flags": list(link_flags),
                "casadi": ca.__version__}
    _write_atomic(_manifest_path(target), json.dumps(manifest, indent=1).encode())
    return LibraryBuild(target, digest, "compiled", time.perf_counter() - start)


def _checked(library: Path) -> str:
    """The path to dlopen, after its SHA-256 was checked against the manifest."""
    reason = verify_library(library)
    if reason is not None:
        raise CodegenError(f"refusing to load '{library}': {reason}")
    return str(library)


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
        Look up and store the library in :func:`cache_directory` (trust rules in the
        module docstring).

    Returns
    -------
    (casadi.Function, CompileInfo)
        The compiled function (same name and signature), or ``function`` itself with
        ``mode="vm"``.

    Raises
    ------
    ParameterError
        The cache folder is unsafe (see :func:`cache_directory`).
    """
    start = time.perf_counter()
    name = function.name()
    with tempfile.TemporaryDirectory(prefix="ehas-cg-") as tmp:
        try:
            cg = ca.CodeGenerator(f"{name}.c", {"with_header": False})
            cg.add(function)
            source_path = Path(cg.generate(tmp + os.sep))
        except RuntimeError as exc:  # e.g. a function that is itself an external library
            return function, CompileInfo("vm", time.perf_counter() - start, None,
                                         f"code generation failed: {str(exc)[-300:]}")
        # --no-undefined: a function that calls an external library (casadi.external)
        # would otherwise build, then kill the process at its first call with a symbol
        # lookup error; this way it fails to link and falls back to the VM.
        try:
            built = build_library([source_path], name=name, flags=flags, compiler=compiler,
                                  link_flags=("-lm", "-Wl,--no-undefined"),
                                  use_cache=use_cache, build_dir=tmp)
        except CodegenError as exc:
            return function, CompileInfo("vm", time.perf_counter() - start, None,
                                         str(exc).replace("\n", " ")[:400])
        try:
            compiled = ca.external(name, _checked(built.path))
        except CodegenError as exc:
            return function, CompileInfo("vm", time.perf_counter() - start, None, str(exc))
        except RuntimeError as exc:
            return function, CompileInfo("vm", time.perf_counter() - start, None,
                                         f"loading the library failed: {str(exc)[-300:]}")
    seconds = 0.0 if built.mode == "cached" else time.perf_counter() - start
    return compiled, CompileInfo(built.mode, seconds, str(built.path))


def open_library(path: str | os.PathLike[str], *, verified: bool = False) -> ctypes.CDLL:
    """``dlopen`` a shared library through ``ctypes``.

    Parameters
    ----------
    path : path-like
        The library.
    verified : bool
        True for a library of the cache: its SHA-256 is checked against its manifest first
        and a mismatch raises :class:`~ehas.errors.CodegenError` without loading it.
    """
    p = Path(path)
    if not p.exists():
        raise CodegenError(f"shared library '{p}' does not exist")
    target = _checked(p) if verified else str(p.resolve())
    try:
        return ctypes.CDLL(target)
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
    ``verified=True`` (a library of the cache) checks its SHA-256 against the manifest
    before loading it.
    """

    def __init__(self, path: str | os.PathLike[str], name: str, *,
                 verified: bool = False) -> None:
        self.path = Path(path)
        self.name = name
        self._lib = open_library(path, verified=verified)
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
    return NativeFunction(info.library, function.name(), verified=True), info
