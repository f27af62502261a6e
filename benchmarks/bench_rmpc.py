"""Benchmark of the full-car RMPC laws (ehas.design.fullcar.rmpc).

For the nominal law (``rmpc-nominal``) and the composite robust law (``rmpc``) it measures:

- the derivation time: symbolic derivation of the full-car law plus construction of the
  CasADi Functions (target <= 2 s), median of ``--repeat`` runs;
- the operation count (``casadi.Function.n_instructions`` of the force law);
- the evaluation time of one call from Python, median of ``--calls`` calls (default 10^4),
  of the CasADi VM function and of the same function compiled to native code by
  ``ehas.solvers.compile.compile_function`` (cached; the compile time is reported too).

The force law is ``(law_state, body_state (14), road (4)) -> (law_state_next, force (4))``,
evaluated at a random body state (``numpy.random.default_rng(--seed)``).

Usage: ``python benchmarks/bench_rmpc.py [--calls N] [--repeat R] [--seed S]``; prints JSON.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
import warnings

import casadi as ca
import numpy as np

from ehas.design.fullcar.rmpc import DesignWarning, RMPCController
from ehas.models.params import load_preset
from ehas.solvers.compile import compile_function

__all__ = ["time_calls", "main"]


def time_calls(fun: ca.Function, args: list[np.ndarray], calls: int) -> float:
    """Median wall time [s] of one call of ``fun(*args)`` over ``calls`` calls."""
    out = np.empty(calls)
    for i in range(calls):
        t = time.perf_counter()
        fun(*args)
        out[i] = time.perf_counter() - t
    return float(np.median(out))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=10_000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    params = load_preset("seed")
    rng = np.random.default_rng(args.seed)
    xb = rng.uniform(-0.02, 0.02, 14)
    q = np.zeros(4)
    report: dict[str, object] = {"calls": args.calls, "repeat": args.repeat, "seed": args.seed,
                                 "casadi": ca.__version__, "laws": {}}
    for robust in (False, True):
        times = []
        ctrl = None
        for _ in range(args.repeat):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DesignWarning)
                t = time.perf_counter()
                ctrl = RMPCController(params, robust=robust, check_modes=False)
                fun = ctrl.force_law()
                times.append(time.perf_counter() - t)
        assert ctrl is not None
        c0 = ctrl.initial_law_state()
        t = time.perf_counter()
        compiled, info = compile_function(fun)
        compile_s = time.perf_counter() - t
        vm = time_calls(fun, [c0, xb, q], args.calls)
        native = time_calls(compiled, [c0, xb, q], args.calls)
        same = float(np.max(np.abs(np.asarray(fun(c0, xb, q)[1]) -
                                   np.asarray(compiled(c0, xb, q)[1]))))
        report["laws"][ctrl.name] = {  # type: ignore[index]
            "derivation_seconds_median": statistics.median(times),
            "derivation_seconds_all": times,
            "derivation_target_seconds": 2.0,
            "n_operations": int(fun.n_instructions()),
            "n_law_states": int(c0.size),
            "eval_seconds_median_vm": vm,
            "eval_seconds_median_compiled": native,
            "compile_mode": info.mode,
            "compile_seconds": compile_s,
            "compiled_vs_vm_max_abs_force_difference_N": same,
        }
    json.dump(report, sys.stdout, indent=1)
    print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
