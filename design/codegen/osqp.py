"""Embedded C of an OSQP problem (OSQP 1.x code generation), built and verified.

Constrained MPC solved by OSQP has no CasADi law; :func:`export_osqp` uses OSQP's own
embedded code generation (vector updates of ``q``, ``l``, ``u``; ``P`` and ``A`` fixed),
adds a small flat C driver and a CMake project, :func:`compile_osqp` builds it into a
shared library and :func:`verify_osqp` compares the embedded solver with Python OSQP at
random vectors. Another QP route (e.g. a dense active-set solver) belongs in a sibling
module of the same shape: ``export_*``, ``compile_*``, ``load_*``, ``verify_*``.
"""

from __future__ import annotations

import ctypes
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp

from ehas.design.codegen._common import (
    ALLOC_SYMBOLS,
    check_identifier,
    render,
    undefined_symbols,
)
from ehas.design.codegen.build import copy_verified
from ehas.design.codegen.folders import prepare_export_dir, write_file
from ehas.errors import CodegenError, ParameterError
from ehas.solvers.compile import build_library, library_symbol, open_library

__all__ = ["OSQPExport", "CompiledOSQP", "OSQPVerificationReport", "export_osqp",
           "compile_osqp", "load_osqp", "verify_osqp"]


@dataclass(frozen=True)
class OSQPExport:
    """What :func:`export_osqp` wrote."""

    prefix: str
    """Prefix of the generated files and symbols (``PREFIX_workspace.c``, ``PREFIX_solve``)."""
    out_dir: Path
    """Export folder (OSQP sources, workspace, driver, CMakeLists.txt)."""
    n: int
    """Number of decision variables."""
    m: int
    """Number of constraints."""
    settings: dict[str, Any] = field(repr=False)
    """OSQP settings used for the embedded solver and its Python twin."""
    problem: dict[str, Any] = field(repr=False)
    """The problem data (P upper triangle, q, A, l, u)."""
    library: Path
    """Where :func:`compile_osqp` puts the shared library."""


def _vec(data: dict[str, Any], key: str, size: int, allow_inf: bool) -> np.ndarray:
    v = np.asarray(data[key], dtype=float).ravel()
    if v.size != size:
        raise ParameterError(f"problem_data['{key}'] has {v.size} elements; expected {size}")
    if np.any(np.isnan(v)) or (not allow_inf and not np.all(np.isfinite(v))):
        raise ParameterError(
            f"problem_data['{key}'] contains NaN{'' if allow_inf else ' or inf'}; "
            f"only {'numbers or +-inf' if allow_inf else 'finite numbers'} are allowed"
        )
    return v


def _check_problem(problem_data: dict[str, Any]) -> dict[str, Any]:
    if not isinstance(problem_data, dict):
        raise ParameterError("problem_data must be a dict with keys P, q, A, l, u")
    missing = [k for k in ("P", "q", "A", "l", "u") if k not in problem_data]
    if missing:
        raise ParameterError(f"problem_data lacks {missing}; expected keys P, q, A, l, u")
    P = sp.csc_matrix(problem_data["P"], dtype=float)
    A = sp.csc_matrix(problem_data["A"], dtype=float)
    n = P.shape[0]
    if P.shape != (n, n):
        raise ParameterError(f"problem_data['P'] has shape {P.shape}; expected square")
    if A.shape[1] != n:
        raise ParameterError(f"problem_data['A'] has shape {A.shape}; expected (m, {n})")
    for key, M in (("P", P), ("A", A)):
        if not np.all(np.isfinite(M.data)):
            raise ParameterError(f"problem_data['{key}'] contains NaN or inf")
    m = A.shape[0]
    q = _vec(problem_data, "q", n, False)
    lo = _vec(problem_data, "l", m, True)
    up = _vec(problem_data, "u", m, True)
    if np.any(lo > up):
        i = int(np.argmax(lo > up))
        raise ParameterError(f"problem_data l[{i}] = {lo[i]} > u[{i}] = {up[i]}; need l <= u")
    return {"P": sp.triu(P, format="csc"), "q": q, "A": A, "l": lo, "u": up}


def _osqp_settings(settings: dict[str, Any]) -> dict[str, Any]:
    if not isinstance(settings, dict):
        raise ParameterError(f"settings = {settings!r} must be a dict of OSQP settings")
    s = dict(settings)
    if s.get("adaptive_rho", False):
        raise ParameterError(
            f"settings['adaptive_rho'] = {s['adaptive_rho']!r} is not allowed; embedded "
            "OSQP with vector updates cannot refactor the KKT matrix, so it must be False"
        )
    s["adaptive_rho"] = False
    s["verbose"] = False
    return s


def _new_solver(problem: dict[str, Any], settings: dict[str, Any]) -> Any:
    import osqp

    solver = osqp.OSQP()
    try:
        solver.setup(problem["P"], problem["q"], problem["A"], problem["l"], problem["u"],
                     **settings)
    except (ValueError, TypeError) as exc:
        raise ParameterError(f"OSQP rejected the problem or settings: {exc}") from exc
    return solver


def export_osqp(
    problem_data: dict[str, Any],
    settings: dict[str, Any],
    out_dir: str | os.PathLike[str],
    *,
    prefix: str = "ehas_mpc",
    force: bool = False,
) -> OSQPExport:
    """Generate embedded C code of an OSQP problem with OSQP 1.x's codegen.

    The generated solver (``parameters='vectors'``: ``q``, ``l`` and ``u`` may change at
    run time, ``P`` and ``A`` are fixed) gets a flat C driver ``PREFIX_solve`` and a
    ``CMakeLists.txt`` building ``libPREFIX.so``. OSQP's Python wrapper is not used: its
    build downloads pybind11 at configure time.

    Parameters
    ----------
    problem_data : dict
        ``P`` (n x n, only its upper triangle is used), ``q`` (n), ``A`` (m x n), ``l``,
        ``u`` (m; ``+-inf`` allowed), as scipy sparse matrices or arrays.
    settings : dict
        OSQP settings (``eps_abs``, ``max_iter``, ...). ``adaptive_rho`` must be False
        (forced), ``verbose`` is forced False.
    out_dir : path-like
        Folder to write (rules of :mod:`ehas.design.codegen.folders`: new, empty, or
        created by an earlier export; ``""``, ``/`` and the repository root refused).
    prefix : str
        C identifier prefixing files and symbols.
    force : bool
        Write into an existing non-empty folder the export did not create.
    """
    check_identifier("prefix", prefix)
    problem = _check_problem(problem_data)
    s = _osqp_settings(settings)
    solver = _new_solver(problem, s)
    out = prepare_export_dir(out_dir, force=force)
    # OSQP writes into a private folder; every file then reaches the export folder
    # through write_file (no symbolic link followed, each file renamed into place)
    with tempfile.TemporaryDirectory(prefix="ehas-osqp-") as tmp:
        try:
            solver.codegen(tmp, parameters="vectors", extension_name=None,
                           force_rewrite=True, prefix=f"{prefix}_")
        except (AssertionError, RuntimeError, OSError) as exc:
            raise CodegenError(f"OSQP codegen for '{out}' failed: {exc}") from exc
        for path in sorted(Path(tmp).rglob("*")):
            if path.is_file() and not path.is_symlink():
                folder = out
                for part in path.relative_to(tmp).parent.parts:
                    folder = folder / part
                    if folder.is_symlink() or (folder.exists() and not folder.is_dir()):
                        raise ParameterError(f"out_dir: '{folder}' is a symbolic link or a "
                                             "file; the export never writes through links")
                    folder.mkdir(exist_ok=True)
                write_file(folder, path.name, path.read_bytes())
    n, m = problem["A"].shape[1], problem["A"].shape[0]
    write_file(out, f"{prefix}_driver.c",
               render("osqp_driver.c", prefix=prefix, PREFIX=prefix.upper(), n=n, m=m))
    write_file(out, "CMakeLists.txt", render("osqp_CMakeLists.txt", prefix=prefix))
    return OSQPExport(prefix=prefix, out_dir=out, n=n, m=m, settings=s, problem=problem,
                      library=out / f"lib{prefix}.so")


def compile_osqp(export: OSQPExport, *, cc: str | None = None) -> Path:
    """Build the embedded solver into ``libPREFIX.so`` in the export folder.

    The build goes through :func:`ehas.solvers.compile.build_library` (the trusted cache:
    keyed by the sources, headers, compiler and flags; verified by SHA-256), with the flags
    of the shipped ``CMakeLists.txt`` in Release mode (``-O3 -DNDEBUG``), and the library is
    copied into the export folder. The shipped CMake project builds the same sources on a
    target.

    Parameters
    ----------
    export : OSQPExport
    cc : str, optional
        C compiler (default ``CC`` or ``gcc``).

    Raises
    ------
    CodegenError
        The compiler is missing or fails (its output is in the message), or the library
        imports an allocator.
    """
    out = export.out_dir
    sources = [*sorted((out / "src").glob("*.c")), out / f"{export.prefix}_workspace.c",
               out / f"{export.prefix}_driver.c"]
    headers = [*sorted((out / "inc").rglob("*.h")), *sorted(out.glob("*.h"))]
    includes = [f"-I{out / 'inc' / 'public'}", f"-I{out / 'inc' / 'private'}", f"-I{out}"]
    built = build_library(sources, name=f"lib{export.prefix}", headers=headers,
                          flags=("-O3", "-DNDEBUG", *includes), compiler=cc,
                          link_flags=("-lm",))
    copy_verified(built, out, export.library.name)
    alloc = [s for s in undefined_symbols(export.library) if s in ALLOC_SYMBOLS]
    if alloc:
        raise CodegenError(
            f"embedded OSQP library '{export.library}' links {alloc}; expected no dynamic "
            "allocation in embedded mode"
        )
    return export.library


class CompiledOSQP:
    """The embedded OSQP solver loaded through ``ctypes``; state persists across solves
    (warm start), exactly like the solver on the ECU."""

    def __init__(self, export: OSQPExport) -> None:
        self.export = export
        p = export.prefix
        self._lib = open_library(export.library)
        for sym in ("n", "m", "float_size", "int_size"):
            library_symbol(self._lib, f"{p}_{sym}", export.library).restype = ctypes.c_int
        self.n = int(getattr(self._lib, f"{p}_n")())
        self.m = int(getattr(self._lib, f"{p}_m")())
        fsize = int(getattr(self._lib, f"{p}_float_size")())
        isize = int(getattr(self._lib, f"{p}_int_size")())
        if fsize != 8:
            raise CodegenError(f"embedded OSQP uses {fsize}-byte floats; expected double")
        self._int = ctypes.c_longlong if isize == 8 else ctypes.c_int
        self._solve = library_symbol(self._lib, f"{p}_solve", export.library)
        self._solve.restype = ctypes.c_int
        self._cold = library_symbol(self._lib, f"{p}_cold_start", export.library)
        self._cold.restype = None

    def cold_start(self) -> None:
        """Reset the iterates to zero, the state of a freshly set-up solver."""
        self._cold()

    def solve(self, q: np.ndarray, lo: np.ndarray, up: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, int, int]:
        """Update the vectors and solve; return ``(x, y, iterations, status_val)``."""
        dp = ctypes.POINTER(ctypes.c_double)
        # OSQP stores infinite bounds as +-OSQP_INFTY (1e30) after setup; do the same.
        vecs = [np.ascontiguousarray(np.clip(np.asarray(v, dtype=float), -1e30, 1e30))
                for v in (q, lo, up)]
        x, y = np.zeros(self.n), np.zeros(self.m)
        it, st = self._int(0), self._int(0)
        flag = self._solve(*[v.ctypes.data_as(dp) for v in vecs], x.ctypes.data_as(dp),
                           y.ctypes.data_as(dp), ctypes.byref(it), ctypes.byref(st))
        if flag != 0:
            raise CodegenError(f"embedded OSQP returned error flag {flag}")
        return x, y, int(it.value), int(st.value)


def load_osqp(export: OSQPExport) -> CompiledOSQP:
    """Load a built embedded solver; see :class:`CompiledOSQP`."""
    return CompiledOSQP(export)


@dataclass(frozen=True)
class OSQPVerificationReport:
    """Result of :func:`verify_osqp`."""

    n_samples: int
    """Number of random vector sets solved."""
    max_x_error: float
    """max |x_embedded - x_python| / max(1, |x_python|_inf) over samples."""
    max_y_error: float
    """The same for the dual y."""
    iterations_equal: bool
    """Whether both solvers took the same number of ADMM iterations every time."""
    all_solved: bool
    """Whether every solve returned status 'solved' in both."""
    tol: float
    """Tolerance used on the scaled errors."""
    passed: bool
    """Whether every figure is within tolerance."""


def verify_osqp(
    export: OSQPExport,
    *,
    n: int = 50,
    seed: int = 0,
    sigma: float = 0.1,
    tol: float = 1e-9,
    raise_on_fail: bool = True,
) -> OSQPVerificationReport:
    """Compare the embedded solver with Python OSQP at random ``q``, ``l``, ``u``.

    Both solvers are set up with the same data and settings (``adaptive_rho`` False), the
    embedded one is cold-started, and both see the same sequence of updates, so they run
    the same ADMM iterations with the same warm starts. Each sample shifts ``q`` by
    Gaussian noise of standard deviation ``sigma * max(1, |q|_inf)`` and shifts ``l`` and
    ``u`` together by one draw scaled by ``max(1, |finite bounds|_inf)`` (widths,
    equality rows and infinite bounds kept).

    The default ``tol = 1e-9`` on ``|x_c - x_py|_inf / max(1, |x_py|_inf)`` (and the same
    for ``y``): the two builds execute the same C code compiled twice, so they can differ
    only by round-off (measured: bit-identical on x86-64 gcc). ADMM is non-expansive, so
    round-off does not grow beyond roughly ``k * eps * cond(KKT)`` over ``k`` iterations.
    1e-9 is far below the accuracy ``eps_abs`` of 1e-3..1e-6 used in practice, so an
    embedded solver that stops at another iterate, or solves another problem, fails.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ParameterError(f"n = {n!r} is not allowed; expected an integer >= 1")
    for qname, val in (("sigma", sigma), ("tol", tol)):
        if not (isinstance(val, int | float) and math.isfinite(val) and val > 0):
            raise ParameterError(f"{qname} = {val!r} is not allowed; expected a number > 0")
    compiled = load_osqp(export)
    compiled.cold_start()  # the library is shared per process: start like a fresh setup
    ref = _new_solver(export.problem, export.settings)
    q0, l0, u0 = export.problem["q"], export.problem["l"], export.problem["u"]
    qs = sigma * max(1.0, float(np.max(np.abs(q0), initial=0.0)))
    fin = np.concatenate([l0[np.isfinite(l0)], u0[np.isfinite(u0)]])
    bs = sigma * max(1.0, float(np.max(np.abs(fin), initial=0.0)))
    rng = np.random.default_rng(seed)
    ex = ey = 0.0
    same_iter = solved = True
    for _ in range(n):
        q = q0 + qs * rng.standard_normal(q0.size)
        shift = bs * rng.standard_normal(l0.size)
        lo, up = l0 + shift, u0 + shift
        ref.update(q=q, l=lo, u=up)
        r = ref.solve(raise_error=False)
        x, y, it, st = compiled.solve(q, lo, up)
        ex = max(ex, float(np.max(np.abs(x - r.x), initial=0.0)
                           / max(1.0, float(np.max(np.abs(r.x), initial=0.0)))))
        ey = max(ey, float(np.max(np.abs(y - r.y), initial=0.0)
                           / max(1.0, float(np.max(np.abs(r.y), initial=0.0)))))
        same_iter &= it == int(r.info.iter)
        solved &= st == 1 and int(r.info.status_val) == 1
    passed = ex <= tol and ey <= tol and solved
    report = OSQPVerificationReport(n_samples=n, max_x_error=ex, max_y_error=ey,
                                    iterations_equal=same_iter, all_solved=solved, tol=tol,
                                    passed=passed)
    if raise_on_fail and not passed:
        raise CodegenError(
            f"embedded OSQP '{export.prefix}' disagrees with Python OSQP over {n} samples: "
            f"x error {ex:.3e}, y error {ey:.3e} (tol {tol:.1e}), all solved {solved}, "
            f"same iterations {same_iter}"
        )
    return report

