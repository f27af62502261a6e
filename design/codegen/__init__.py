"""C code export of CasADi control laws, compiled and verified against Python.

A control law is any :class:`casadi.Function` with dense numeric inputs and outputs, for
instance ``(controller_state, plant_state, road) -> (controller_state_next, command)``, or
an exportable Block (its ``step_function()``). The workflow keeps generating and building
apart, as acados does:

1. :func:`export_c` (:mod:`.export`) writes a self-contained C99 folder from the templates
   in ``templates/``: the law, an example program, a Makefile with ``make check``, a
   CMake project and a README (files, signature, order and units of every signal, initial
   law state, work sizes, check tolerance), into a safe folder (:mod:`.folders`).
2. :func:`compile_shared` (:mod:`.build`) builds ``libNAME.so`` through the simulator's
   trusted compile cache (:func:`ehas.solvers.compile.build_library`);
   :func:`build_example` runs ``make``.
3. :func:`load_compiled` (double builds, through :func:`casadi.external`) or
   :func:`load_ctypes` (any build) load the library, and :func:`verify` (:mod:`.verify`)
   compares it with the Python reference at random or recorded inputs to a stated
   tolerance.

Constrained MPC has no CasADi law.  :mod:`.daqp` exports the QP-MPC's shipped route
(DAQP, dense, warm-started; the vendored DAQP sources and the controller's QP data):
:func:`export_daqp`, :func:`compile_daqp`, :func:`load_daqp`, :func:`verify_daqp` (against
the controller's Python route on a state sequence); :mod:`.daqp_runtime` makes that C step
the controller's runtime route (:func:`attach_runtime`, ``runtime="auto" | "c" |
"python"``).  :mod:`.osqp` exports OSQP's own
embedded code of a given QP (:func:`export_osqp`, :func:`compile_osqp`,
:func:`verify_osqp`).
"""

from ehas.design.codegen._common import EPS_DOUBLE, EPS_FLOAT, undefined_symbols
from ehas.design.codegen.build import (
    CompiledLaw,
    build_example,
    compile_shared,
    load_compiled,
    load_ctypes,
    run_example,
)
from ehas.design.codegen.daqp import (
    DAQP_FLAGS,
    DAQP_VERSION,
    FIRST_MOVE_TOL_N,
    TIMING_STEPS_ALLOWED,
    WARNING_FLAGS,
    CompiledDAQP,
    DAQPExport,
    DAQPStep,
    DAQPVerificationReport,
    compile_daqp,
    export_daqp,
    load_daqp,
    verify_daqp,
)
from ehas.design.codegen.daqp_runtime import (
    RUNTIME_ENV,
    RUNTIMES,
    CompiledStep,
    attach_runtime,
    compiled_runtime,
    resolve_runtime,
)
from ehas.design.codegen.export import (
    ExportResult,
    ExportSettings,
    SignalDoc,
    export_c,
    law_function,
    silence_unused_parameters,
)
from ehas.design.codegen.folders import prepare_export_dir
from ehas.design.codegen.osqp import (
    CompiledOSQP,
    OSQPExport,
    OSQPVerificationReport,
    compile_osqp,
    export_osqp,
    load_osqp,
    verify_osqp,
)
from ehas.design.codegen.verify import (
    DOUBLE_RTOL,
    OutputError,
    VerificationReport,
    float_rtol,
    verify,
)

__all__ = [
    "RUNTIMES",
    "RUNTIME_ENV",
    "CompiledStep",
    "attach_runtime",
    "compiled_runtime",
    "resolve_runtime",
    "EPS_DOUBLE",
    "EPS_FLOAT",
    "DOUBLE_RTOL",
    "ExportSettings",
    "SignalDoc",
    "ExportResult",
    "CompiledLaw",
    "OutputError",
    "VerificationReport",
    "OSQPExport",
    "CompiledOSQP",
    "OSQPVerificationReport",
    "DAQP_FLAGS",
    "DAQP_VERSION",
    "FIRST_MOVE_TOL_N",
    "TIMING_STEPS_ALLOWED",
    "WARNING_FLAGS",
    "DAQPExport",
    "CompiledDAQP",
    "DAQPStep",
    "DAQPVerificationReport",
    "float_rtol",
    "undefined_symbols",
    "export_c",
    "law_function",
    "silence_unused_parameters",
    "prepare_export_dir",
    "compile_shared",
    "load_compiled",
    "load_ctypes",
    "verify",
    "build_example",
    "run_example",
    "export_osqp",
    "compile_osqp",
    "load_osqp",
    "verify_osqp",
    "export_daqp",
    "compile_daqp",
    "load_daqp",
    "verify_daqp",
]
