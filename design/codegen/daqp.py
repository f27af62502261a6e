"""Embedded C of the shipped QP-MPC route (DAQP, dense, warm-started), built and verified.

The shipped route of :class:`~ehas.solvers.qp_mpc.QPMPC` (``MPCSettings(solver="daqp")``)
solves the condensed, reduced QP with DAQP's dual active-set method.  :func:`export_daqp`
writes a self-contained C99 folder that does the same step on a target:

- DAQP's own C sources, vendored in ``ehas/design/codegen/vendor/daqp`` (MIT licence,
  the version the Python package ``daqp`` of the dependency is built from; see the README
  there), copied into ``daqp/``;
- ``PREFIX_data.c``: every array of the controller's QP as its DAQP workspace holds it
  (:meth:`QPMPC.daqp_data`: the scaled Hessian, the linear term and the bounds as affine
  maps of the parameter θ = (measured state, road, previous command), the soft rows and
  their weights, the DAQP settings in force, the input scale, the fallback's LQR gain and
  the force limits), printed with 17 significant digits (exact round trip of a double);
- ``PREFIX.c``: the step ``PREFIX_step``: θ → linear term and bounds (dense products),
  DAQP's vector update and warm-started solve (the working set of the previous step), the
  first move; the fallback of the Python route when the solve fails (DAQP exit flag ≤ 0,
  the time budget exceeded, a non-finite solution): the previous plan shifted by one
  step while one is left, else the saturated LQR ``clip(−K x_0)``, counted;
- ``PREFIX.h``, ``CMakeLists.txt`` and a ``README.md``.

:func:`compile_daqp` builds ``libPREFIX.so`` through the trusted compile cache
(:func:`ehas.solvers.compile.build_library`) with ``-std=c99 -Wall -Wextra -Werror
-pedantic``; :func:`load_daqp` loads it through ``ctypes`` and :func:`verify_daqp` runs it
beside the controller's own Python route on a closed-loop state sequence: first move,
fallback, iteration count and active set of every step.

Memory: DAQP's setup allocates its workspace (``malloc``) once, in ``PREFIX_init`` and
``PREFIX_reset`` (the cold start rebuilds it, as the Python route does); ``PREFIX_step``
allocates nothing.

Time budget: the C is built with DAQP's ``PROFILING`` timer (``clock_gettime``,
monotonic), so DAQP's ``time_limit`` acts as in the Python package, and a solve whose CPU
time (``CLOCK_THREAD_CPUTIME_ID``, as the Python route's ``time.thread_time``) exceeds the
budget takes the fallback (decided on the monotonic clock when the solve is within the
budget there, since a thread's CPU time never exceeds its wall time; the CPU clock is read
a second time only otherwise).  On a real-time target CPU and wall time agree.
"""

from __future__ import annotations

import ctypes
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import daqp
import numpy as np

from ehas.design.codegen._common import check_identifier, render
from ehas.design.codegen.build import copy_verified
from ehas.design.codegen.folders import prepare_export_dir, write_file
from ehas.errors import CodegenError, ParameterError
from ehas.solvers.compile import build_library, build_objects, library_symbol, open_library
from ehas.solvers.qp_mpc import QPMPC, DAQPData

__all__ = ["DAQP_VERSION", "DAQP_FLAGS", "WARNING_FLAGS", "FIRST_MOVE_TOL_N",
           "TIMING_STEPS_ALLOWED",
           "DAQPExport", "CompiledDAQP", "DAQPStep", "DAQPVerificationReport",
           "export_daqp", "compile_daqp", "load_daqp", "verify_daqp", "vendored_sources"]

DAQP_VERSION = "0.11.0"
"""Version of the vendored DAQP sources (the PyPI sdist of ``daqp``)."""

DAQP_FLAGS = ("-DPROFILING", "-fassociative-math", "-fno-signed-zeros",
              "-fno-trapping-math", "-D_POSIX_C_SOURCE=199309L")
"""Flags of the build: DAQP's timer (``PROFILING``, which its ``time_limit`` needs) and the
floating-point flags of the Python package's own build (its ``setup.py``), so both run the
same arithmetic; the POSIX level declares ``clock_gettime`` under ``-std=c99``.  DAQP
0.11 has its per-constraint soft weights on by default (``DAQP_SOFT_WEIGHTS``)."""

WARNING_FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic")
"""Warnings are errors, for DAQP's sources as for the generated ones."""

FIRST_MOVE_TOL_N = 1e-6
"""Tolerance of :func:`verify_daqp` on the first move [N].  Both sides run DAQP's C code
(the Python package's build and this one) from the same data and working set, so they end
on the same active set and solve the same linear system: they differ by round-off, of the
order of 1e-12 of the 3.5 kN force limit (measured: below 1e-9 N).  1e-6 N is far below
the 1 N to which the shipped route is checked against a tight Clarabel solve, so a wrong
array, a wrong warm start or another active set fails."""

TIMING_STEPS_ALLOWED = 0.05
"""Fraction of the steps of :func:`verify_daqp` that a time limit may take out of the
comparison (at least one step): a preemption on a loaded host (measured: 2 of 120 steps
at load 10 on 2 cores, an -O0 build).  More fails the verification: the budget is then
too tight to verify the export on that machine."""

_TIMING = ("time budget exceeded", "time limit reached")
"""Statuses of a time limit (the Python route's, and the C's reason 2)."""

_STATUS = {0: "solved", 1: "solver exit flag", 2: "time budget exceeded",
           3: "non-finite solution", 4: "injected failure"}
"""Fallback reasons of ``PREFIX_step`` (its ``reason`` output)."""


@dataclass(frozen=True)
class DAQPExport:
    """What :func:`export_daqp` wrote."""

    prefix: str
    """Prefix of the generated files and symbols (``PREFIX_step``, ``PREFIX_data.c``)."""
    out_dir: Path
    """Export folder."""
    data: DAQPData = field(repr=False)
    """The controller's QP as exported (the arrays in ``PREFIX_data.c``)."""
    n_theta: int
    """Length of θ = (x_0, road, u_prev)."""
    files: tuple[str, ...]
    """Files written, relative to ``out_dir``."""
    library: Path
    """Where :func:`compile_daqp` puts the shared library."""

    @property
    def n(self) -> int:
        """Number of QP variables (the scaled inputs over the horizon)."""
        return int(self.data.H.shape[0])

    @property
    def m(self) -> int:
        """Number of DAQP constraints (simple bounds, then general rows)."""
        return int(self.data.sense.size)

    @property
    def n_road(self) -> int:
        """Length of the road input: nq, or (N+1)·nq with preview."""
        d = self.data
        return d.nq * (d.horizon + 1) if d.preview else d.nq


def vendored_sources() -> Path:
    """Folder of the vendored DAQP sources (``src/``, ``include/``, ``LICENSE``)."""
    root = Path(str(resources.files("ehas.design.codegen").joinpath("vendor", "daqp")))
    if not (root / "LICENSE").is_file():
        raise CodegenError(f"the vendored DAQP sources are missing at '{root}'; reinstall "
                           "ehas (they are package data of ehas.design.codegen)")
    return root


def _c_array(ctype: str, name: str, values: np.ndarray) -> str:
    flat = np.asarray(values).ravel()
    if flat.size == 0:
        return f"const {ctype} {name}[1] = {{0}};\n"
    if ctype == "int":
        items = [str(int(v)) for v in flat]
    else:
        values = flat.astype(float)
        if not np.isfinite(values).all():
            bad = values[~np.isfinite(values)][0]
            raise ParameterError(f"a QP array ({name}) holds {bad!r}; only finite numbers can "
                                 "be exported")
        # repr of a finite Python float is its shortest round-trip text and always holds a
        # "." or an "e", so it is a C double literal as it is (_c_double, vectorised)
        items = list(map(repr, values.tolist()))
    lines = [", ".join(items[i:i + 6]) for i in range(0, len(items), 6)]
    return f"const {ctype} {name}[{flat.size}] = {{\n  " + ",\n  ".join(lines) + "\n};\n"


def _c_double(v: float) -> str:
    if not math.isfinite(v):
        raise ParameterError(f"a QP array holds {v!r}; only finite numbers can be exported")
    text = repr(v)
    return text if any(c in text for c in ".en") else text + ".0"


def _check_data(data: DAQPData) -> int:
    n = data.H.shape[0]
    m = data.sense.size
    n_theta = data.f_theta.shape[1]
    shapes = {"H": (data.H, (n, n)), "f_const": (data.f_const, (n,)),
              "f_theta": (data.f_theta, (n, n_theta)), "A": (data.A, (m - n, n)),
              "lower_const": (data.lower_const, (m,)), "upper_const": (data.upper_const, (m,)),
              "lower_theta": (data.lower_theta, (m, n_theta)),
              "upper_theta": (data.upper_theta, (m, n_theta)),
              "input_scale": (data.input_scale, (n,)),
              "lqr_gain": (data.lqr_gain, (data.nu, data.nx)), "u_max": (data.u_max, (data.nu,))}
    for key in ("rho_l", "rho_u", "w_l", "w_u"):
        shapes[f"soft.{key}"] = (data.soft[key], (m,))
    for name, (arr, shape) in shapes.items():
        if np.shape(arr) != shape:
            raise ParameterError(f"DAQPData.{name}: shape {np.shape(arr)}, expected {shape}")
        if not np.all(np.isfinite(arr)):
            raise ParameterError(f"DAQPData.{name}: holds NaN or inf; must be finite")
    blocks = data.input_blocks or (1,) * data.horizon
    if sum(blocks) != data.horizon or min(blocks) < 1:
        raise ParameterError(f"DAQPData.input_blocks: {data.input_blocks!r}, expected None or "
                             f"lengths >= 1 summing to the horizon {data.horizon}")
    if n != len(blocks) * data.nu:
        raise ParameterError(f"DAQPData.H: {n} variables, expected blocks·nu = "
                             f"{len(blocks) * data.nu}")
    road = data.nq * (data.horizon + 1) if data.preview else data.nq
    if n_theta != data.nx + road + data.nu:
        raise ParameterError(f"DAQPData.f_theta: {n_theta} columns, expected nx + road + nu "
                             f"= {data.nx + road + data.nu}")
    if data.rate_rows and data.du_max is None:
        raise ParameterError("DAQPData.rate_rows: rate rows without du_max")
    return n_theta


def _bound_rows(data: DAQPData) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The bounds' θ maps as the C step evaluates them: the distinct nonzero rows
    (NBOUND x NTHETA), and for each constraint the row of its lower and of its upper bound
    (−1: a zero row, the bound is its constant).  The simple bounds' rows are zero and a
    soft or rate row's two bounds move together (the same row), so the step takes one dot
    product per soft row instead of three, and the same sums: the same doubles."""
    rows: list[np.ndarray] = []
    lower = np.full(data.sense.size, -1, dtype=np.int32)
    upper = np.full(data.sense.size, -1, dtype=np.int32)
    for i, (lo, up) in enumerate(zip(data.lower_theta, data.upper_theta, strict=True)):
        if np.any(lo != 0.0):
            lower[i] = len(rows)
            rows.append(lo)
        if np.any(up != 0.0):
            if lower[i] >= 0 and np.array_equal(up, lo):
                upper[i] = lower[i]
            else:
                upper[i] = len(rows)
                rows.append(up)
    n_theta = data.f_theta.shape[1]
    return (np.array(rows, dtype=float).reshape(len(rows), n_theta), lower, upper)


def _data_source(prefix: str, data: DAQPData,
                 bound_rows: tuple[np.ndarray, np.ndarray, np.ndarray]) -> str:
    s = data.settings
    du = np.zeros(data.nu) if data.du_max is None else data.du_max
    bound_theta, lower_row, upper_row = bound_rows
    parts = [f"/* The QP of the controller, as its DAQP workspace holds it (ehas "
             f"QPMPC.daqp_data), generated by ehas. */\n#include \"{prefix}_data.h\"\n\n"]
    for ctype, name, arr in (
            ("double", "H", data.H), ("double", "f_const", data.f_const),
            ("double", "f_theta", data.f_theta), ("double", "A", data.A),
            ("double", "lower_const", data.lower_const),
            ("double", "upper_const", data.upper_const),
            ("double", "bound_theta", bound_theta), ("int", "lower_row", lower_row),
            ("int", "upper_row", upper_row), ("int", "sense", data.sense),
            ("double", "rho_l", data.soft["rho_l"]), ("double", "rho_u", data.soft["rho_u"]),
            ("double", "w_l", data.soft["w_l"]), ("double", "w_u", data.soft["w_u"]),
            ("double", "input_scale", data.input_scale), ("int", "block_of", _block_of(data)),
            ("double", "lqr_gain", data.lqr_gain),
            ("double", "u_max", data.u_max), ("double", "du_max", du)):
        parts.append(_c_array(ctype, f"{prefix}_{name}", arr))
    settings = ", ".join(f"{_c_double(float(s[k]))} /* {k} */" for k in _SETTING_FIELDS)
    parts.append(f"const double {prefix}_settings[{len(_SETTING_FIELDS)}] = {{\n  "
                 f"{settings}\n}};\n")
    parts.append(f"const double {prefix}_time_budget = {_c_double(data.time_budget)};\n")
    return "".join(parts)


_SETTING_FIELDS: tuple[str, ...] = (
    "primal_tol", "dual_tol", "zero_tol", "pivot_tol", "progress_tol", "cycle_tol",
    "iter_limit", "fval_bound", "eps_prox", "eta_prox", "rho_soft", "w_soft", "rel_subopt",
    "abs_subopt", "sing_tol", "refactor_tol", "time_limit", "eq_reduction", "presolve")
"""DAQP settings copied into the C workspace, in the order of ``PREFIX_settings``."""


def _block_of(data: DAQPData) -> np.ndarray:
    """The input block of each step k = 0..N-1 (k itself without move blocking)."""
    blocks = data.input_blocks or (1,) * data.horizon
    return np.repeat(np.arange(len(blocks)), blocks).astype(np.int32)


def _sizes(data: DAQPData, n_theta: int, n_bound: int) -> dict[str, int]:
    return {"n": int(data.H.shape[0]), "m": int(data.sense.size),
            "n_blocks": len(data.input_blocks or (1,) * data.horizon),
            "n_plan": data.horizon * data.nu,
            "ms": int(data.H.shape[0]), "n_theta": n_theta, "nx": data.nx, "nu": data.nu,
            "nq": data.nq, "horizon": data.horizon,
            "n_road": data.nq * (data.horizon + 1) if data.preview else data.nq,
            "rate_rows": data.rate_rows, "has_du_max": int(data.du_max is not None),
            "n_bound": n_bound,
            "n_settings": len(_SETTING_FIELDS)}


def export_daqp(mpc: QPMPC, out_dir: str | os.PathLike[str], *, prefix: str = "ehas_qp_mpc",
                force: bool = False) -> DAQPExport:
    """Generate the embedded C of ``mpc``'s shipped DAQP route (module docstring).

    Parameters
    ----------
    mpc : QPMPC
        The controller's MPC (``controller.mpc`` of a
        :class:`~ehas.design.fullcar.mpc.QPMPCController`), on the ``"daqp"`` route.  Its
        QP is read, never rebuilt: the export follows whatever horizon, weights and
        settings it holds.
    out_dir : path-like
        Folder to write (rules of :mod:`ehas.design.codegen.folders`).
    prefix : str
        C identifier prefixing files and symbols.
    force : bool
        Write into an existing non-empty folder the export did not create.

    Raises
    ------
    ParameterError
        ``mpc`` is not a QPMPC on the DAQP route, a bad prefix or folder.  A prefix without
        a lower-case letter is refused: the headers' macros are named by its upper case
        (``PREFIX_H``, ``PREFIX_N``) and would replace the arrays ``prefix_H``, ``prefix_N``.
    """
    check_identifier("prefix", prefix)
    if prefix == prefix.upper():
        raise ParameterError(f"prefix = {prefix!r} is not allowed; expected a C identifier "
                             "with a lower-case letter (the macros of the export are named "
                             f"by its upper case, {prefix.upper()}_H, {prefix.upper()}_N, ..., "
                             "and would replace its arrays of the same names)")
    if not isinstance(mpc, QPMPC):
        raise ParameterError(f"mpc: received {type(mpc).__name__}, need a QPMPC (the "
                             "controller's .mpc)")
    data = mpc.daqp_data()
    n_theta = _check_data(data)
    missing = [k for k in _SETTING_FIELDS if k not in data.settings]
    if missing:
        raise CodegenError(f"the DAQP settings of the controller lack {missing}; the "
                           f"vendored DAQP {DAQP_VERSION} needs them")
    vendor = vendored_sources()
    out = prepare_export_dir(out_dir, force=force)
    sub = out / "daqp"
    if sub.is_symlink() or (sub.exists() and not sub.is_dir()):
        raise ParameterError(f"out_dir: '{sub}' is a symbolic link or a file; the export "
                             "never writes through links")
    sub.mkdir(exist_ok=True)
    files: list[str] = []
    for path in [*sorted((vendor / "src").glob("*.c")), *sorted((vendor / "include").glob("*.h")),
                 vendor / "LICENSE"]:
        write_file(sub, path.name, path.read_bytes())
        files.append(f"daqp/{path.name}")
    bound_rows = _bound_rows(data)
    sizes = _sizes(data, n_theta, int(bound_rows[0].shape[0]))
    values = {"prefix": prefix, "PREFIX": prefix.upper(), "daqp_version": DAQP_VERSION,
              **{k: str(v) for k, v in sizes.items()}}
    write_file(out, f"{prefix}_data.h", render("daqp_data.h", **values))
    write_file(out, f"{prefix}_data.c", _data_source(prefix, data, bound_rows))
    write_file(out, f"{prefix}.h", render("daqp_mpc.h", **values))
    write_file(out, f"{prefix}.c", render("daqp_mpc.c", **values))
    write_file(out, "CMakeLists.txt", render("daqp_CMakeLists.txt", **values,
                                             defines=" ".join(DAQP_FLAGS)))
    write_file(out, "README.md", render("daqp_README.md", **values,
                                        defines=" ".join(DAQP_FLAGS),
                                        budget_ms=f"{1e3 * data.time_budget:g}",
                                        iter_limit=str(int(data.settings["iter_limit"]))))
    files += [f"{prefix}_data.h", f"{prefix}_data.c", f"{prefix}.h", f"{prefix}.c",
              "CMakeLists.txt", "README.md"]
    return DAQPExport(prefix=prefix, out_dir=out, data=data, n_theta=n_theta,
                      files=tuple(files), library=out / f"lib{prefix}.so")


def _sources(export: DAQPExport) -> tuple[list[Path], list[Path]]:
    out = export.out_dir
    sources = [*sorted((out / "daqp").glob("*.c")), out / f"{export.prefix}_data.c",
               out / f"{export.prefix}.c"]
    headers = [*sorted((out / "daqp").glob("*.h")), out / f"{export.prefix}_data.h",
               out / f"{export.prefix}.h"]
    return sources, headers


def compile_daqp(export: DAQPExport, *, cc: str | None = None,
                 optimisation: str = "-O3") -> Path:
    """Build ``libPREFIX.so`` in the export folder (double precision).

    Through the trusted cache (:func:`ehas.solvers.compile.build_library`: keyed by the
    sources, headers, compiler and flags; verified by SHA-256), with
    :data:`WARNING_FLAGS`, :data:`DAQP_FLAGS` and ``optimisation`` (``-O3``, as the
    Python package).  DAQP's own sources never change with the controller: each is
    compiled once into a cached object (:func:`ehas.solvers.compile.build_objects`, the
    same flags) and linked with the controller's two files, so a new QP compiles only
    ``PREFIX.c`` and ``PREFIX_data.c`` (about 0.5 s instead of about 8 s of CPU; every
    translation unit is compiled exactly as in one call of the compiler).

    Raises
    ------
    CodegenError
        The compiler is missing (``"C compiler 'xyz' not found; set CC or install
        gcc"``) or fails (its output is in the message).
    """
    _, headers = _sources(export)
    out, prefix = export.out_dir, export.prefix
    flags = (optimisation, *WARNING_FLAGS, *DAQP_FLAGS)
    vendor_headers = sorted((out / "daqp").glob("*.h"))
    # the compiler runs in each first source's folder: relative include paths keep the
    # cache keys free of the export folder's name, so a re-export hits the cache
    objects = [b.path for b in build_objects(sorted((out / "daqp").glob("*.c")), prefix="daqp",
                                             flags=(*flags, "-I."), compiler=cc,
                                             headers=vendor_headers)]
    own = [out / f"{prefix}_data.c", out / f"{prefix}.c"]
    built = build_library([*own, *objects], name=f"lib{prefix}", headers=headers,
                          flags=(*flags, "-I.", "-Idaqp"), compiler=cc, link_flags=("-lm",))
    copy_verified(built, export.out_dir, export.library.name)
    return export.library


@dataclass(frozen=True)
class DAQPStep:
    """One step of the compiled route (:meth:`CompiledDAQP.step`)."""

    u0: np.ndarray
    """First move [N] (nu,)."""
    exitflag: int
    """DAQP's exit flag (1, 2: solved)."""
    iterations: int
    """DAQP iterations."""
    fallback: str | None
    """None, or why the fallback applied: "solver exit flag", "time budget exceeded",
    "non-finite solution"."""
    active_set: tuple[int, ...]
    """Signed active constraints: +(i+1) at the upper bound, −(i+1) at the lower."""
    solve_time: float
    """CPU time of the solve [s] (the thread's CPU clock; the budget is checked on it)."""
    step_time: float
    """Wall time of the whole step in C [s] (θ maps, update, solve, fallback)."""
    step_cpu_time: float
    """CPU time of the whole step in C [s]."""


class CompiledDAQP:
    """The exported step loaded through ``ctypes``; the workspace persists across steps
    (warm start), as on the ECU.  :meth:`reset` is the cold start.

    The C holds its state in static variables: one loaded library is one controller.
    ``dlopen`` of a path already loaded returns the loaded copy, so two controllers need
    two copies of the library file (:func:`ehas.design.codegen.compiled_runtime` loads a
    private copy for each).  The step's arguments are buffers allocated once, handed to
    the C by address (no conversion per call)."""

    def __init__(self, export: DAQPExport) -> None:
        self.export = export
        p = export.prefix
        self._lib = open_library(export.library)
        for sym in ("n", "m", "n_theta", "nu", "init", "reset", "fallback_count"):
            library_symbol(self._lib, f"{p}_{sym}", export.library).restype = ctypes.c_int
        self.n = int(getattr(self._lib, f"{p}_n")())
        self.m = int(getattr(self._lib, f"{p}_m")())
        self.nu = int(getattr(self._lib, f"{p}_nu")())
        if (self.n, self.m, int(getattr(self._lib, f"{p}_n_theta")())) != \
                (export.n, export.m, export.n_theta):
            raise CodegenError(f"library '{export.library}' has other sizes than its export "
                               "(rebuild it with compile_daqp)")
        vp = ctypes.c_void_p
        self._step = library_symbol(self._lib, f"{p}_step", export.library)
        self._step.restype = ctypes.c_int
        self._step.argtypes = [vp] * 7
        self._plan = library_symbol(self._lib, f"{p}_plan", export.library)
        self._plan.restype = None
        self._plan.argtypes = [vp]
        self._inject = library_symbol(self._lib, f"{p}_inject_failure", export.library)
        self._inject.restype = None
        self._inject.argtypes = [ctypes.c_int]
        self._fallbacks = getattr(self._lib, f"{p}_fallback_count")
        flag = int(getattr(self._lib, f"{p}_init")())
        if flag < 0:
            raise CodegenError(f"DAQP setup in '{export.library}' failed with exit flag {flag}")
        d = export.data
        self._x = np.zeros(d.nx)
        self._road = np.zeros(export.n_road)
        self._road_shapes = ((export.n_road,),) + (((d.horizon + 1, d.nq),) if d.preview
                                                   else ())
        self._up = np.zeros(d.nu)
        self._u0 = np.zeros(self.nu)
        self._lam = np.zeros(self.m)
        self._times = np.zeros(3)
        self._ints = np.zeros(3, dtype=np.intc)
        self._u_plan = np.zeros((d.horizon, d.nu))
        # the addresses as ctypes pointers made once: a call converts none of its arguments
        # (about 0.15 µs an argument for a Python int)
        self._args = tuple(ctypes.c_void_p(a.ctypes.data) for a in (
            self._x, self._road, self._up, self._u0, self._lam, self._times, self._ints))
        self._plan_address = ctypes.c_void_p(self._u_plan.ctypes.data)

    def reset(self) -> None:
        """Cold start: DAQP's workspace set up anew (empty working set), no plan, no
        previous command, the fallback count zero (an injected failure stays on)."""
        flag = int(getattr(self._lib, f"{self.export.prefix}_reset")())
        if flag < 0:
            raise CodegenError(f"DAQP setup failed with exit flag {flag}")

    @property
    def fallback_count(self) -> int:
        """Fallbacks since the last reset."""
        return int(self._fallbacks())

    def inject_failure(self, on: bool) -> None:
        """Make every following step's solve fail (``PREFIX_inject_failure``, the fault
        hook; return value 4, "injected failure"), or stop doing so."""
        self._inject(1 if on else 0)

    def plan(self) -> np.ndarray:
        """The plan of the last step, (N, nu) [N] (``PREFIX_plan``; a new array)."""
        self._plan(self._plan_address)
        return self._u_plan.copy()

    def run(self, x0: np.ndarray, road: np.ndarray, u_prev: np.ndarray | None, *,
            timed: bool = True) -> int:
        """One step into the buffers; returns the C's reason (0: the QP's move applied).

        ``x0`` (nx,), ``road`` ((nq,), or (N+1, nq) with preview) and ``u_prev`` ((nu,) or
        None) are float arrays of exactly these shapes (:meth:`step` converts any input);
        they are copied into the buffers.  The outputs are :attr:`u0`, :attr:`exitflag`,
        :attr:`iterations` until the next step.  ``timed=False`` leaves the multipliers
        and the whole step's clocks out (``lam``, ``times`` NULL: two reads of the thread
        CPU clock less, measured 3.9 µs each on the development VM); the solve's own CPU
        time, on which the budget is checked, is always read.

        Raises
        ------
        ParameterError
            An argument of another shape.
        """
        try:
            if x0.shape != self._x.shape or road.shape not in self._road_shapes or (
                    u_prev is not None and u_prev.shape != self._up.shape):
                raise ValueError
            self._x[:] = x0
            if road.ndim == 1:
                self._road[:] = road
            else:
                self._road.reshape(road.shape)[:] = road
            if u_prev is not None:
                self._up[:] = u_prev
        except (AttributeError, ValueError) as exc:
            e = self.export
            raise ParameterError(
                f"x0, road, u_prev: received shapes {np.shape(x0)}, {np.shape(road)}, "
                f"{None if u_prev is None else np.shape(u_prev)}; expected ({e.data.nx},), "
                f"one of {self._road_shapes}, ({e.data.nu},) or None") from exc
        a = self._args
        return int(self._step(a[0], a[1], None if u_prev is None else a[2], a[3],
                              a[4] if timed else None, a[5] if timed else None, a[6]))

    @property
    def u0(self) -> np.ndarray:
        """First move of the last step [N] (nu,) (the buffer itself: copy to keep it)."""
        return self._u0

    @property
    def exitflag(self) -> int:
        """DAQP's exit flag of the last step."""
        return int(self._ints[0])

    @property
    def iterations(self) -> int:
        """DAQP's iterations of the last step."""
        return int(self._ints[1])

    def counts(self) -> list[int]:
        """DAQP's exit flag, iterations and working-set size of the last step (one
        conversion for the three)."""
        return self._ints.tolist()

    def step(self, x0: np.ndarray, road: np.ndarray,
             u_prev: np.ndarray | None = None) -> DAQPStep:
        """One MPC step: measured state ``x0`` (nx), ``road`` (nq, or (N+1, nq) with
        preview), optional previous command (None: the last step's first move)."""
        x = np.asarray(x0, dtype=float).reshape(-1)
        q = np.asarray(road, dtype=float).reshape(-1)
        up = None if u_prev is None else np.asarray(u_prev, dtype=float).reshape(-1)
        reason = self.run(x, q, up)
        lam = self._lam
        active = tuple(int(i + 1) if lam[i] > 0 else -int(i + 1) for i in np.flatnonzero(lam))
        return DAQPStep(u0=self._u0.copy(), exitflag=int(self._ints[0]),
                        iterations=int(self._ints[1]),
                        fallback=None if reason == 0 else _STATUS.get(reason, "unknown"),
                        active_set=active, solve_time=float(self._times[0]),
                        step_time=float(self._times[1]), step_cpu_time=float(self._times[2]))


def load_daqp(export: DAQPExport) -> CompiledDAQP:
    """Load a built export; see :class:`CompiledDAQP`."""
    return CompiledDAQP(export)


@dataclass(frozen=True)
class DAQPVerificationReport:
    """Result of :func:`verify_daqp`: the compiled route beside the controller's Python
    route on one state sequence."""

    n_steps: int
    """Steps compared."""
    max_first_move_error: float
    """max |u0_C − u0_Python| over steps and inputs [N]."""
    active_set_mismatches: int
    """Steps whose active set (signed, from DAQP's multipliers) differs."""
    fallback_mismatches: int
    """Steps where one side took the fallback and the other did not."""
    fallbacks: int
    """Fallbacks of the Python route."""
    timing_steps: int
    """Steps left out of the comparison because a time limit acted on either side (DAQP's
    ``time_limit``, exit flag −7, or the CPU-time budget): what a time limit does depends
    on the machine's load, not on the export.  At most :data:`TIMING_STEPS_ALLOWED` of
    the steps may be left out."""
    iterations_equal: bool
    """Whether both took the same number of DAQP iterations on every step."""
    iterations_max: tuple[int, int]
    """Largest iteration count (C, Python)."""
    soft_active_steps: int
    """Steps with a soft row in the active set (the soft limits were exercised)."""
    solve_times: tuple[float, ...] = field(repr=False)
    """DAQP's measure of each C solve [s]."""
    step_times: tuple[float, ...] = field(repr=False)
    """Wall time of each whole C step, measured in C [s]."""
    step_cpu_times: tuple[float, ...] = field(repr=False)
    """CPU time of each whole C step, measured in C [s]."""
    tol: float = FIRST_MOVE_TOL_N
    """Tolerance on the first move [N]."""
    passed: bool = False
    """First move within ``tol`` on every compared step, the active sets and fallbacks
    equal, and at most :data:`TIMING_STEPS_ALLOWED` of the steps left out."""


def _twin(data: DAQPData) -> Any:
    """A Python DAQP workspace set up as :class:`QPMPC` sets up its own (a cold start)."""
    n_theta = data.f_theta.shape[1]
    f, lo, up = _vectors(data, np.zeros(n_theta), rate_active=False)
    model = daqp.Model()
    flag, _ = model.setup(data.H, f, data.A, up, lo, data.sense.copy())
    if flag < 0:
        raise CodegenError(f"DAQP setup of the Python twin failed with exit flag {flag}")
    model.soft_weights(**{k: v.copy() for k, v in data.soft.items()})
    settings = model.settings
    settings.update(data.settings)
    model.settings = settings
    return model


def _vectors(data: DAQPData, theta: np.ndarray, rate_active: bool
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    f = data.f_const + data.f_theta @ theta
    lo = data.lower_const + data.lower_theta @ theta
    up = data.upper_const + data.upper_theta @ theta
    if data.rate_rows and not rate_active:
        n = data.H.shape[0]
        lo[n:n + data.nu] = -1e30
        up[n:n + data.nu] = 1e30
    return f, lo, up


def _signed_active(lam: np.ndarray) -> tuple[int, ...]:
    return tuple(int(i + 1) if lam[i] > 0 else -int(i + 1) for i in np.flatnonzero(lam))


def verify_daqp(export: DAQPExport, mpc: QPMPC, states: np.ndarray, roads: np.ndarray, *,
                previews: Sequence[np.ndarray] | None = None, tol: float = FIRST_MOVE_TOL_N,
                raise_on_fail: bool = True) -> DAQPVerificationReport:
    """Run the compiled route and ``mpc``'s Python route side by side on a state sequence.

    Both start cold (``mpc.reset()``, :meth:`CompiledDAQP.reset`) and see the same steps
    in order, each warm-starting from its own previous working set, with the previous
    command of its own last step (the controller's rate-limit reference).  Per step: the
    first move (:data:`FIRST_MOVE_TOL_N`), whether the fallback applied, DAQP's iteration
    count, and the signed active set.  The Python active set comes from a twin DAQP
    workspace set up from ``mpc.daqp_data()`` as the controller sets up its own (the
    controller's solve does not return its multipliers); the first move, the fallback and
    the iterations are the controller's own.  The reference is always the Python route: a
    step backend attached to ``mpc`` (its C runtime route, :func:`attach_runtime`) is
    detached for the run and attached again afterwards (``mpc`` is reset both times).

    A step on which a time limit acted on either side (the Python route's status "time
    budget exceeded" or "time limit reached", the C's reason 2 or DAQP exit flag −7) is
    left out of the comparison and counted (``timing_steps``): whether a solve of 30 µs
    is preempted past the budget depends on the machine's load.  The QP is strictly
    convex, so the next steps' optima (and first moves) are the same on both sides
    whatever working set either starts from.  More than :data:`TIMING_STEPS_ALLOWED` of
    the steps left out fails.

    Parameters
    ----------
    export : DAQPExport
        A compiled export (:func:`compile_daqp`).
    mpc : QPMPC
        The controller's MPC, the reference (its arrays are read anew, not taken from the
        export, so an export that differs from the controller fails).
    states : (steps, nx) array
        Measured states of a closed-loop run.
    roads : (steps, nq) array
        Road heights under the wheels [m].
    previews : sequence of (N+1, nq) arrays, optional
        Road previews (with ``MPCSettings(preview=True)``).
    tol : float
        Tolerance on the first move [N], > 0.
    raise_on_fail : bool
        Raise :class:`CodegenError` on a FAIL (else return the report).
    """
    if not (isinstance(tol, int | float) and math.isfinite(tol) and tol > 0):
        raise ParameterError(f"tol = {tol!r} is not allowed; expected a number > 0")
    X = np.asarray(states, dtype=float)
    Q = np.asarray(roads, dtype=float)
    if X.ndim != 2 or Q.ndim != 2 or X.shape[0] != Q.shape[0] or X.shape[0] < 1:
        raise ParameterError(f"states, roads: received shapes {X.shape}, {Q.shape}; expected "
                             "(steps, nx) and (steps, nq) with steps >= 1")
    if previews is not None and len(previews) != X.shape[0]:
        raise ParameterError(f"previews: received {len(previews)}, expected one per step "
                             f"({X.shape[0]})")
    compiled = load_daqp(export)
    compiled.reset()
    attached = mpc.step_backend
    mpc.attach_step(None)  # the reference is the Python route, whatever mpc runs on
    try:
        report = _compare_routes(compiled, mpc, X, Q, previews, tol)
    finally:
        mpc.attach_step(attached)
    if raise_on_fail and not report.passed:
        raise CodegenError(
            f"embedded DAQP route '{export.prefix}' disagrees with the Python route over "
            f"{report.n_steps} steps: first move error {report.max_first_move_error:.3e} N "
            f"(tol {tol:.1e} N), {report.active_set_mismatches} active-set and "
            f"{report.fallback_mismatches} fallback mismatches, {report.timing_steps} steps "
            f"taken out by a time limit (allowed "
            f"{max(1, int(TIMING_STEPS_ALLOWED * X.shape[0]))})")
    return report


def _compare_routes(compiled: CompiledDAQP, mpc: QPMPC, X: np.ndarray, Q: np.ndarray,
                    previews: Sequence[np.ndarray] | None, tol: float
                    ) -> DAQPVerificationReport:
    """The loop of :func:`verify_daqp` (``mpc`` on its Python route, reset)."""
    data = mpc.daqp_data()
    twin = _twin(data)
    err = 0.0
    set_miss = fb_miss = soft_steps = timing = 0
    same_iter = True
    it_c = it_py = 0
    solve_t: list[float] = []
    step_t: list[float] = []
    step_cpu: list[float] = []
    soft_rows = np.flatnonzero(data.sense & 8)
    for k in range(X.shape[0]):
        preview = None if previews is None else np.asarray(previews[k], dtype=float)
        theta, rate_active = mpc.theta(X[k], Q[k], preview)
        f, lo, up = _vectors(data, theta, rate_active)
        twin.update(f=f, bupper=up, blower=lo)
        *_, info = twin.solve()
        ref = mpc.solve(X[k], Q[k], q_preview=preview)
        got = compiled.step(X[k], Q[k] if preview is None else preview)
        solve_t.append(got.solve_time)
        step_t.append(got.step_time)
        step_cpu.append(got.step_cpu_time)
        if ref.status in _TIMING or got.fallback in _TIMING or got.exitflag == -7:
            timing += 1
            continue
        err = max(err, float(np.max(np.abs(got.u0 - ref.u0))))
        fb_miss += int((got.fallback is not None) != ref.used_fallback)
        py_set = _signed_active(np.asarray(info["lam"], dtype=float))
        set_miss += int(py_set != got.active_set)
        soft_steps += int(any(abs(i) - 1 in soft_rows for i in got.active_set))
        same_iter &= got.iterations == ref.iterations
        it_c, it_py = max(it_c, got.iterations), max(it_py, ref.iterations)
    allowed = max(1, int(TIMING_STEPS_ALLOWED * X.shape[0]))
    passed = err <= tol and set_miss == 0 and fb_miss == 0 and timing <= allowed
    report = DAQPVerificationReport(
        n_steps=int(X.shape[0]), max_first_move_error=err, active_set_mismatches=set_miss,
        fallback_mismatches=fb_miss, fallbacks=int(mpc.fallback_count), timing_steps=timing,
        iterations_equal=bool(same_iter), iterations_max=(it_c, it_py),
        soft_active_steps=soft_steps, solve_times=tuple(solve_t), step_times=tuple(step_t),
        step_cpu_times=tuple(step_cpu), tol=float(tol), passed=bool(passed))
    return report
