"""Benchmark of the generic RMPC engine (ehas.design.rmpc.derive_rmpc).

Test system: a 7-DOF body-and-wheels mechanical model (14 states: heave, pitch, roll, four
wheel heights and their rates), four force inputs between body and wheels, four road heights
as exogenous inputs, mildly nonlinear (cubic) suspension springs, and seven outputs (heave,
pitch, roll, four suspension deflections, all of relative degree 2), so G is 7x4 and the law
is the weighted least-squares solution. This is a stand-in written for the benchmark, not
the workbench's FullCar model.

Prints one JSON object: derivation time [s], n_operations, and the median wall time of one
evaluation from Python over 10^4 calls, for the plain casadi.Function and for a jit-compiled
twin (``{"jit": True, "compiler": "shell", "jit_options": {"flags": ["-O2"]}}``).

Usage: ``python benchmarks/bench_rmpc_engine.py [--calls N] [--seed S]``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import casadi as ca
import numpy as np

from ehas.design.lie import ControlAffineSystem
from ehas.design.rmpc import DerivationSettings, derive_rmpc

__all__ = ["benchmark_system", "main"]


def benchmark_system() -> ControlAffineSystem:
    """The 14-state, 4-input, 4-road-input, 7-output benchmark system (SI units)."""
    ms, ix, iy = 1500.0, 460.0, 2160.0  # body mass [kg], roll / pitch inertia [kg m^2]
    mu = np.array([40.0, 40.0, 45.0, 45.0])  # wheel masses [kg]
    ks, ks3 = 2.0e4, 2.0e6  # spring [N/m], cubic term [N/m^3]
    cs, kt = 1.5e3, 2.0e5  # damper [N s/m], tyre [N/m]
    a, b, tw = 1.2, 1.4, 0.75  # CG to front / rear axle, half track [m]
    lx = np.array([a, a, -b, -b])
    ly = np.array([tw, -tw, tw, -tw])
    x = ca.SX.sym("x", 14)
    u = ca.SX.sym("u", 4)
    p = ca.SX.sym("p", 4)
    z, th, ph = x[0], x[1], x[2]
    zu = x[3:7]
    dz, dth, dph = x[7], x[8], x[9]
    dzu = x[10:14]
    corner = [z - lx[i] * th + ly[i] * ph for i in range(4)]
    dcorner = [dz - lx[i] * dth + ly[i] * dph for i in range(4)]
    fs = []
    for i in range(4):
        d = corner[i] - zu[i]
        fs.append(-ks * d - ks3 * d**3 - cs * (dcorner[i] - dzu[i]) + u[i])
    acc_z = sum(fs) / ms
    acc_th = sum(-lx[i] * fs[i] for i in range(4)) / iy
    acc_ph = sum(ly[i] * fs[i] for i in range(4)) / ix
    acc_u = [(-fs[i] - kt * (zu[i] - p[i])) / mu[i] for i in range(4)]
    F = ca.vertcat(x[7:14], acc_z, acc_th, acc_ph, *acc_u)
    h = ca.vertcat(z, th, ph, *[corner[i] - zu[i] for i in range(4)])
    return ControlAffineSystem.from_dynamics(x, u, F, h, p)


def _median_call_time(fun: ca.Function, args: list[np.ndarray], calls: int) -> float:
    fun(*args)  # warm-up
    times = np.empty(calls)
    for k in range(calls):
        t0 = time.perf_counter()
        fun(*args)
        times[k] = time.perf_counter() - t0
    return float(np.median(times))


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print JSON to stdout."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=10_000, help="evaluations timed (default 1e4)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the random evaluation point")
    args = ap.parse_args(argv)
    if args.calls < 1:
        print("bench_rmpc_engine: --calls must be >= 1", file=sys.stderr)
        return 2

    sys_ = benchmark_system()
    box_lo = np.r_[-0.05 * np.ones(7), -0.5 * np.ones(7), -0.05 * np.ones(4)]
    settings = DerivationSettings(sample_box=(tuple(box_lo), tuple(-box_lo)), seed=args.seed)
    Q = np.diag([1e4, 5e3, 5e3, 1e3, 1e3, 1e3, 1e3])
    R = 1e-6 * np.eye(4)
    t0 = time.perf_counter()
    law = derive_rmpc(sys_, 0.02, 0, Q=Q, R=R, settings=settings)
    t_derive = time.perf_counter() - t0

    rng = np.random.default_rng(args.seed)
    xk = rng.uniform(box_lo[:14], -box_lo[:14])
    wk = np.zeros(law.n_w)
    pk = rng.uniform(-0.05, 0.05, 4)
    t_py = _median_call_time(law.law, [xk, wk, pk], args.calls)

    result = {
        "system": {"n_x": law.n_x, "n_u": law.n_u, "n_p": law.n_p, "n_outputs": law.n_outputs,
                   "relative_degrees": list(law.relative_degrees)},
        "horizon_s": law.horizon,
        "derivation_time_s": t_derive,
        "n_operations": law.n_operations,
        "eval_median_s": t_py,
        "calls": args.calls,
    }
    try:
        t0 = time.perf_counter()
        x = ca.SX.sym("x", law.n_x)
        w = ca.SX.sym("w", law.n_w)
        p = ca.SX.sym("p", law.n_p)
        jit = ca.Function("rmpc_law_jit", [x, w, p], [law.law(x, w, p)],
                          {"jit": True, "compiler": "shell",
                           "jit_options": {"flags": ["-O2"]}})
        u_ref = np.asarray(law.law(xk, wk, pk)).ravel()
        u_jit = np.asarray(jit(xk, wk, pk)).ravel()
        result["jit_compile_time_s"] = time.perf_counter() - t0
        result["jit_eval_median_s"] = _median_call_time(jit, [xk, wk, pk], args.calls)
        scale = max(float(np.max(np.abs(u_ref))), 1e-300)
        result["jit_max_rel_diff"] = float(np.max(np.abs(u_jit - u_ref)) / scale)
    except RuntimeError as exc:  # no working C compiler
        result["jit_error"] = str(exc).splitlines()[0]
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
