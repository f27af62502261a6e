"""Building and loading an export: the shared library, the example program, ``ctypes``.

:func:`compile_shared` builds ``libNAME.so`` through the simulator's compile path
(:func:`ehas.solvers.compile.build_library`: the trusted, SHA-256-verified cache) and
places a copy in the export folder; :func:`build_example` runs ``make`` there.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import casadi as ca
import numpy as np

from ehas.design.codegen._common import (
    check_identifier,
    csv_text,
    resolve_tool,
    run_tool,
)
from ehas.design.codegen.export import ExportResult, ExportSettings
from ehas.design.codegen.folders import write_file
from ehas.errors import CodegenError, ParameterError
from ehas.solvers.compile import (
    LibraryBuild,
    NativeFunction,
    build_library,
    library_build_info,
    open_library,
)

__all__ = ["CompiledLaw", "compile_shared", "copy_verified", "build_example", "run_example",
           "load_compiled", "load_ctypes"]

CompiledLaw = NativeFunction
"""A compiled law called through ``ctypes`` (double, float and int builds); it lives in
:mod:`ehas.solvers.compile`, where the simulator uses it too."""


def compile_shared(export: ExportResult, *, settings: ExportSettings | None = None) -> Path:
    """Build ``libNAME.so`` from an export with the system C compiler.

    The build goes through :func:`ehas.solvers.compile.build_library` (keyed by the
    source, the compiler and its ``--version``, and the flags; verified by SHA-256 before
    use) and the library is copied into the export folder (temporary file and rename).

    Parameters
    ----------
    export : ExportResult
        What :func:`~ehas.design.codegen.export_c` returned.
    settings : ExportSettings, optional
        Compiler and flags to use (precision and name are fixed by the export); defaults
        to the export's settings.

    Returns
    -------
    pathlib.Path
        The shared library in the export folder.

    Raises
    ------
    CodegenError
        The compiler is not found (``"C compiler 'xyz' not found; set CC or install
        gcc"``) or fails; the message contains its stderr.
    """
    settings = export.settings if settings is None else settings
    built = build_library([export.c_file], name=f"lib{export.name}", flags=settings.cflags,
                          compiler=settings.compiler, link_flags=("-lm",))
    copy_verified(built, export.out_dir, export.library.name)
    return export.library


def copy_verified(built: LibraryBuild, folder: Path, name: str) -> Path:
    """Copy a verified cache library into an export folder and check the copy's SHA-256.

    Raises
    ------
    CodegenError
        The bytes read from the cache, or the copy, differ from the manifest's SHA-256.
    """
    data = built.path.read_bytes()
    if hashlib.sha256(data).hexdigest() != built.sha256:
        raise CodegenError(f"cache library '{built.path}' changed after it was verified; "
                           "rerun to rebuild it")
    target = write_file(folder, name, data, mode=0o755)
    if hashlib.sha256(target.read_bytes()).hexdigest() != built.sha256:
        raise CodegenError(f"the copy '{target}' of '{built.path}' differs from it")
    return target


def build_example(export: ExportResult) -> Path:
    """Run ``make`` in the export folder; return the path of the example program ``main``.

    Raises
    ------
    CodegenError
        ``make`` is not installed or fails; the message contains make's output.
    """
    mk = resolve_tool("make", "build tool", "install make")
    resolve_tool(export.settings.compiler, "C compiler", "set CC or install gcc")
    run_tool([*mk, "main", export.library.name], export.out_dir, "make")
    return export.example_binary


def run_example(export: ExportResult, inputs: np.ndarray) -> np.ndarray:
    """Replay inputs through the compiled example program and parse its output.

    Parameters
    ----------
    export : ExportResult
        An export whose ``main`` was built by :func:`build_example`.
    inputs : numpy.ndarray
        ``(n_calls, n_inputs_total)`` inputs, columns in the documented order.

    Returns
    -------
    numpy.ndarray
        ``(n_calls, n_outputs_total)`` outputs.
    """
    x = np.asarray(inputs, dtype=float)
    if x.ndim == 1:
        x = x.reshape(1, -1)
    if x.ndim != 2 or x.shape[1] != export.n_inputs_total:
        raise ParameterError(
            f"inputs has shape {np.shape(inputs)}; expected (n_calls, {export.n_inputs_total})"
        )
    if not np.all(np.isfinite(x)):
        raise ParameterError("inputs contains NaN or inf; only finite values are allowed")
    if not export.example_binary.exists():
        raise CodegenError(f"example program '{export.example_binary}' not built; "
                           "call build_example first")
    csv_in = write_file(export.out_dir, "run_inputs.csv", csv_text(export.input_columns, x))
    proc = run_tool([str(export.example_binary.resolve()), csv_in.name], export.out_dir,
                    "running the example program")
    lines = proc.stdout.strip().splitlines()
    if not lines or lines[0].split(",") != list(export.output_columns):
        raise CodegenError(f"example program printed an unexpected header: {lines[:1]!r}")
    if export.n_outputs_total == 0:
        return np.zeros((len(lines) - 1, 0))
    out = np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]], dtype=float)
    if out.shape != (x.shape[0], export.n_outputs_total):
        raise CodegenError(
            f"example program returned {out.shape} values; expected "
            f"({x.shape[0]}, {export.n_outputs_total})"
        )
    return out


def load_compiled(path: str | os.PathLike[str], name: str) -> ca.Function:
    """Load a compiled double-precision law as a CasADi Function (``casadi.external``).

    Raises
    ------
    CodegenError
        The library is missing, lacks the symbol, or is a float / ``int`` build, which
        ``casadi.external`` would misread silently (use :func:`load_ctypes` for those).
    """
    check_identifier("name", name)
    lib = open_library(path)
    real_size, int_size = library_build_info(lib, name, path)
    if real_size != 8 or int_size != 8:
        raise CodegenError(
            f"library '{path}' has sizeof(casadi_real) = {real_size} and sizeof(casadi_int) "
            f"= {int_size}; casadi.external needs 8 and 8 (double, long long). Use "
            "load_ctypes for float or int builds"
        )
    try:
        return ca.external(name, str(Path(path).resolve()))
    except RuntimeError as exc:
        raise CodegenError(f"casadi.external could not load '{name}' from '{path}': {exc}") \
            from exc


def load_ctypes(path: str | os.PathLike[str], name: str) -> CompiledLaw:
    """Load a compiled law (any precision) through ``ctypes``; see :class:`CompiledLaw`."""
    check_identifier("name", name)
    return CompiledLaw(path, name)
