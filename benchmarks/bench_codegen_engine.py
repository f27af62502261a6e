"""Benchmark of the C export engine (ehas.design.codegen); prints JSON to stdout.

Measures, for a test law of a few hundred operations (a 14 -> 8 -> 4 tanh network
with a sqrt/sin input stage, fixed weights from ``numpy.random.default_rng(seed)``):

- export + compile wall time (double and float builds);
- nanoseconds per call in a C loop at -O2 (a generated timing ``main``, double and float);
- the same law called from Python through CasADi (``Function.__call__`` on numpy arrays)
  and through the compiled library (``casadi.external``).

Usage: ``python benchmarks/bench_codegen_engine.py [--calls N] [--seed S] [--out DIR]``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np

from ehas.design import codegen as cg
from ehas.errors import ParameterError

__all__ = ["make_law", "timing_main", "c_loop_ns", "python_ns", "main"]


def make_law(seed: int = 0) -> ca.Function:
    """The benchmark law: (plant_state[14], road[4]) -> (command[4], hidden[8])."""
    rng = np.random.default_rng(seed)
    x = ca.SX.sym("plant_state", 14)
    q = ca.SX.sym("road", 4)
    z = ca.vertcat(ca.sin(x[:7]), ca.sqrt(1.0 + x[7:] ** 2))
    z = z + ca.mtimes(ca.DM(rng.standard_normal((14, 4)) * 0.1), q)
    sizes = [14, 8]
    for a, b in zip(sizes[:-1], sizes[1:], strict=True):
        z = ca.tanh(ca.mtimes(ca.DM(rng.standard_normal((b, a)) / np.sqrt(a)), z)
                    + ca.DM(rng.standard_normal(b) * 0.1))
    hidden = z
    command = 1000.0 * ca.mtimes(ca.DM(rng.standard_normal((4, 8)) / np.sqrt(8)), z)
    return ca.Function("bench_law", [x, q], [command, hidden], ["plant_state", "road"],
                       ["command", "hidden"])


def timing_main(name: str, n_in_total: int, in_sizes: list[int], out_sizes: list[int],
                inputs: np.ndarray | None = None) -> str:
    """C source of a timing loop around the law ``name`` (static arrays, no allocation).

    The inputs are ``inputs`` (all input elements concatenated) if given, else the ramp
    ``0.01 k - 0.05``; inside the loop ``in[0]`` moves by up to 0.1 (``1e-4 (i & 1023)``)
    around its initial value, so that the compiler cannot hoist the call out.
    """
    if inputs is None:
        init = f"for (k = 0; k < {n_in_total}; ++k) in[k] = (casadi_real)(0.01 * k - 0.05);"
        base = 0.0
    else:
        values = np.asarray(inputs, dtype=float).ravel()
        if values.size != n_in_total or not np.all(np.isfinite(values)):
            raise ParameterError(f"inputs: received {values.size} values (finite: "
                             f"{bool(np.all(np.isfinite(values)))}); need {n_in_total} finite")
        table = ", ".join(repr(float(v)) for v in values)
        init = (f"static const double init[{n_in_total}] = {{{table}}};\n  "
                f"for (k = 0; k < {n_in_total}; ++k) in[k] = (casadi_real)init[k];")
        base = float(values[0])
    in_off = np.concatenate(([0], np.cumsum(in_sizes)[:-1])).astype(int).tolist()
    out_off = np.concatenate(([0], np.cumsum(out_sizes)[:-1])).astype(int).tolist()
    set_arg = "\n  ".join(f"arg[{i}] = in + {o};" for i, o in enumerate(in_off))
    set_res = "\n  ".join(f"res[{i}] = out + {o};" for i, o in enumerate(out_off))
    return f"""#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "{name}.h"

static casadi_real in[{n_in_total}];
static casadi_real out[{sum(out_sizes)}];
static const casadi_real* arg[{name}_SZ_ARG];
static casadi_real* res[{name}_SZ_RES];
static casadi_int iw[{name}_SZ_IW > 0 ? {name}_SZ_IW : 1];
static casadi_real w[{name}_SZ_W > 0 ? {name}_SZ_W : 1];

int main(int argc, char** argv) {{
  long n = argc > 1 ? atol(argv[1]) : 1000000L, i;
  int k;
  double acc = 0.0, ns;
  struct timespec t0, t1;
  {set_arg}
  {set_res}
  {init}
  for (i = 0; i < n / 10; ++i) {{ {name}(arg, res, iw, w, 0); acc += out[0]; }}
  clock_gettime(CLOCK_MONOTONIC, &t0);
  for (i = 0; i < n; ++i) {{
    in[0] = (casadi_real)({base!r} + 1e-4 * (double)(i & 1023));
    {name}(arg, res, iw, w, 0);
    acc += out[0];
  }}
  clock_gettime(CLOCK_MONOTONIC, &t1);
  ns = ((double)(t1.tv_sec - t0.tv_sec) * 1e9 + (double)(t1.tv_nsec - t0.tv_nsec)) / n;
  printf("%.6f %.17g\\n", ns, acc);
  return 0;
}}
"""


def c_loop_ns(export: cg.ExportResult, calls: int, inputs: np.ndarray | None = None) -> float:
    """Nanoseconds per call of the exported law in a C loop of ``calls`` calls, built with
    the export's compiler and flags (best of 3 runs); ``inputs`` as for
    :func:`timing_main`."""
    law = export.function
    in_sizes = [law.numel_in(i) for i in range(law.n_in())]
    out_sizes = [law.numel_out(i) for i in range(law.n_out())]
    src = export.out_dir / "timing_main.c"
    src.write_text(timing_main(export.name, sum(in_sizes), in_sizes, out_sizes, inputs))
    exe = export.out_dir / "timing_main"
    cmd = [export.settings.compiler, *export.settings.cflags, "-o", str(exe), str(src),
           str(export.c_file), "-lm"]
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    best = float("inf")
    for _ in range(3):  # best of 3 runs: the least disturbed by other processes
        proc = subprocess.run([str(exe), str(calls)], check=True, capture_output=True,
                              text=True)
        best = min(best, float(proc.stdout.split()[0]))
    return best


def python_ns(fun, args: list[np.ndarray], calls: int) -> float:
    """Nanoseconds per call of ``fun(*args)`` from Python (median of 5 loops of ``calls``,
    after ``calls / 10`` warm-up calls)."""
    for _ in range(calls // 10):
        fun(*args)
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(calls):
            fun(*args)
        times.append((time.perf_counter() - t0) / calls * 1e9)
    return float(np.median(times))


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=1_000_000, help="C loop length")
    parser.add_argument("--py-calls", type=int, default=2000, help="Python loop length")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="keep the build here")
    opts = parser.parse_args(argv)
    law = make_law(opts.seed)
    rng = np.random.default_rng(opts.seed)
    args = [rng.uniform(-1, 1, 14), rng.uniform(-0.05, 0.05, 4)]
    with tempfile.TemporaryDirectory() as tmp:
        root = opts.out or Path(tmp)
        # a fresh compile cache: compile times are cold builds, never cache hits
        os.environ["EHAS_CACHE_DIR"] = str(Path(tmp) / "compile-cache")
        result: dict[str, object] = {
            "law": {"name": law.name(), "n_instructions_input": int(law.n_instructions())},
            "machine": {"python": sys.version.split()[0], "casadi": ca.__version__},
        }
        for precision in ("double", "float"):
            t0 = time.perf_counter()
            export = cg.export_c(law, root / precision, settings=cg.ExportSettings(
                name=f"bench_{precision}", precision=precision))
            t1 = time.perf_counter()
            lib = cg.compile_shared(export)
            t2 = time.perf_counter()
            compiled = (cg.load_compiled(lib, export.name) if precision == "double"
                        else cg.load_ctypes(lib, export.name))
            report = cg.verify(export.function, compiled,
                               lambda r: [r.uniform(-1, 1, 14), r.uniform(-0.05, 0.05, 4)],
                               n=1000, seed=opts.seed)
            entry = {
                "n_instructions": export.n_instructions,
                "c_size_bytes": export.c_size_bytes,
                "work": {"sz_arg": export.sz_arg, "sz_res": export.sz_res,
                         "sz_iw": export.sz_iw, "sz_w": export.sz_w},
                "export_s": t1 - t0,
                "compile_s": t2 - t1,
                "export_compile_s": t2 - t0,
                "c_loop_ns_per_call_O2": c_loop_ns(export, opts.calls),
                "verify_rtol": report.rtol,
                "verify_max_rel_error": report.max_rel_error,
                "verify_passed": report.passed,
                "verify_worst_error_over_allowed": max(o.worst_ratio for o in report.outputs),
            }
            if precision == "double":
                entry["python_casadi_external_ns_per_call"] = python_ns(
                    compiled, args, opts.py_calls)
            else:
                entry["python_ctypes_ns_per_call"] = python_ns(compiled, args, opts.py_calls)
            result[precision] = entry
        result["python_casadi_function_ns_per_call"] = python_ns(law, args, opts.py_calls)
        result["python_casadi_function_cse_ns_per_call"] = python_ns(
            cg.export_c(law, root / "py", settings=cg.ExportSettings(name="bench_py")).function,
            args, opts.py_calls)
    json.dump(result, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
