"""The exported C step of the QP-MPC as its runtime route (the code a user flashes).

:func:`attach_runtime` chooses where :meth:`QPMPC.solve <ehas.solvers.qp_mpc.QPMPC.solve>`
runs the shipped DAQP route's step:

- ``"c"``: the step of :func:`~ehas.design.codegen.export_daqp` (the same C files, flags
  and data as the export), built through the trusted compile cache
  (:func:`~ehas.design.codegen.compile_daqp`) and called through ``ctypes``
  (:class:`CompiledStep`, attached by :meth:`QPMPC.attach_step
  <ehas.solvers.qp_mpc.QPMPC.attach_step>`).  The C does the whole step: θ's affine maps,
  DAQP's warm-started solve, the iteration cap and the CPU-time budget, the fallback (the
  shifted plan, then the saturated LQR); :class:`~ehas.solvers.qp_mpc.QPMPC` keeps the
  input checks, the fallback counts and reasons, and the diagnostics of
  :class:`~ehas.solvers.qp_mpc.MPCSolution` (``x_plan``, ``slack``, ``slack_max``,
  computed from the C's plan when a caller asks).
- ``"python"``: DAQP's Python package (the route of :mod:`ehas.solvers.qp_mpc`).
- ``"auto"`` (the default): ``"c"`` when a C compiler is found and the build succeeds,
  else ``"python"`` with a warning (:class:`RuntimeWarning`, once per process under
  Python's default warning filter) that says why.  The OSQP route (``solver="osqp"``) has
  no C step and stays in Python without a warning.

``runtime=None`` reads the environment variable ``EHAS_QP_RUNTIME`` (one of
:data:`RUNTIMES`), else ``"auto"``: ``EHAS_QP_RUNTIME=python ehas compare`` forces the
Python route without touching code.

The first build of DAQP's sources takes about 8 s of CPU (once per cache folder); a new QP
(other weights, horizon, preview) compiles its two files, about 0.5 s; the same QP again
is a cache hit.  Each controller loads a private copy of its library (the C holds its state
in static variables, and ``dlopen`` shares a path loaded twice), so two controllers never
share a warm start.
"""

from __future__ import annotations

import os
import tempfile
import warnings
from pathlib import Path

import numpy as np

from ehas.design.codegen.daqp import CompiledDAQP, compile_daqp, export_daqp, load_daqp
from ehas.errors import CodegenError, ParameterError
from ehas.solvers.qp_mpc import QPMPC, BackendStep

__all__ = ["RUNTIMES", "RUNTIME_ENV", "CompiledStep", "compiled_runtime", "resolve_runtime",
           "attach_runtime"]

RUNTIMES = ("auto", "c", "python")
"""Runtime routes of the QP-MPC's step (module docstring)."""

RUNTIME_ENV = "EHAS_QP_RUNTIME"
"""Environment variable read when ``runtime`` is None."""

_OUTCOMES = {0: "solved", 1: "solver exit flag", 2: "time budget exceeded",
             3: "non-finite solution", 4: "injected failure", -1: "solver exit flag"}
"""``PREFIX_step``'s return value → :data:`~ehas.solvers.qp_mpc.BACKEND_OUTCOMES`."""


class CompiledStep:
    """The exported step as a :class:`~ehas.solvers.qp_mpc.StepBackend` (``name = "c"``).

    Parameters
    ----------
    compiled : CompiledDAQP
        A loaded export of the controller's QP, used by this backend alone.
    """

    name = "c"

    def __init__(self, compiled: CompiledDAQP) -> None:
        self.compiled = compiled
        self._injected = False

    def reset(self) -> None:
        """The C's cold start (``PREFIX_reset``)."""
        self.compiled.reset()

    def step(self, x0: np.ndarray, road: np.ndarray, u_prev: np.ndarray | None,
             injected: bool) -> BackendStep:
        """One ``PREFIX_step`` (see :class:`~ehas.solvers.qp_mpc.StepBackend`)."""
        c = self.compiled
        if injected != self._injected:
            c.inject_failure(injected)
            self._injected = injected
        reason = c.run(x0, road, u_prev, timed=False)
        plan = c.plan()  # its first row is the move applied (PREFIX_plan), bit for bit
        exitflag, iterations, _ = c.counts()
        # positional: a NamedTuple's keywords cost a microsecond a step
        return BackendStep(plan[0].copy(), plan, _OUTCOMES.get(reason, "solver exit flag"),
                           exitflag, iterations)


def compiled_runtime(mpc: QPMPC, *, compiler: str | None = None) -> CompiledStep:
    """Export ``mpc``'s DAQP route, build it (trusted cache), load a private copy.

    The export folder is temporary: the library stays loaded after it is removed.

    Raises
    ------
    CodegenError
        No C compiler, or the build fails.
    ParameterError
        ``mpc`` is not on the DAQP route.
    """
    with tempfile.TemporaryDirectory(prefix="ehas-qp-runtime-") as tmp:
        export = export_daqp(mpc, Path(tmp) / "c", prefix="ehas_qp_runtime")
        compile_daqp(export, cc=compiler)
        compiled = load_daqp(export)
    return CompiledStep(compiled)


def resolve_runtime(runtime: str | None) -> str:
    """``runtime``, or with None ``$EHAS_QP_RUNTIME`` (else ``"auto"``), checked.

    Raises
    ------
    ParameterError
        Not one of :data:`RUNTIMES`.
    """
    origin = "runtime"
    if runtime is None:
        env = os.environ.get(RUNTIME_ENV)
        runtime = env if env else "auto"
        origin = f"runtime (from {RUNTIME_ENV})" if env else origin
    if not isinstance(runtime, str) or runtime not in RUNTIMES:
        raise ParameterError(f"{origin}: received {runtime!r}, allowed {RUNTIMES}")
    return runtime


def attach_runtime(mpc: QPMPC, runtime: str | None = "auto", *,
                   compiler: str | None = None) -> str:
    """Attach the chosen runtime route to ``mpc`` (module docstring); return the route in
    use, ``"c"`` or ``"python"``.  ``mpc`` is reset.

    Parameters
    ----------
    mpc : QPMPC
    runtime : {"auto", "c", "python"} or None
        None: ``$EHAS_QP_RUNTIME``, else ``"auto"``.
    compiler : str, optional
        C compiler; default ``$CC`` or ``gcc``.

    Raises
    ------
    ParameterError
        A bad ``runtime``; ``"c"`` for the OSQP route (no C step).
    CodegenError
        ``"c"`` and no compiler, or the build fails (``"c"`` with an unsafe compile cache
        folder: its ParameterError, with a temporary folder that cannot be written: the
        OSError).
    """
    choice = resolve_runtime(runtime)
    if not isinstance(mpc, QPMPC):
        raise ParameterError(f"mpc: received {type(mpc).__name__}, need a QPMPC")
    if choice == "python":
        mpc.attach_step(None)
        return "python"
    if mpc.settings.solver != "daqp":
        if choice == "c":
            raise ParameterError(
                f"runtime: received 'c' for solver={mpc.settings.solver!r}; the C step is "
                "the 'daqp' route's (use runtime='python' or 'auto')")
        mpc.attach_step(None)
        return "python"
    try:
        backend = compiled_runtime(mpc, compiler=compiler)
    except (CodegenError, ParameterError, OSError) as exc:
        # no compiler, a failed build, an unsafe cache folder, a temporary folder that
        # cannot be written: "auto" runs Python, "c" says why it cannot
        if choice == "c":
            raise
        reason = str(exc).splitlines()[0]
        warnings.warn(f"ehas QP-MPC: the compiled C step is not available ({reason}); the "
                      f"step runs in Python (DAQP package, the same QP). Install a C "
                      f"compiler or set {RUNTIME_ENV}=python to silence this",
                      RuntimeWarning, stacklevel=3)
        mpc.attach_step(None)
        return "python"
    mpc.attach_step(backend)
    return "c"
