"""Per-step time of the constrained MPC QP: OSQP, DAQP, cvxpy route, casadi qpsol plugins.

Prints JSON only (on stdout).  The test system is full-car sized and built here by hand:
a rigid body (heave, pitch, roll) on four quarter cars, 14 states and 4 force inputs, with
11 performance outputs (3 body accelerations, 4 strokes, 4 tyre deflections) and 8 soft
constraints (strokes ≤ 8 cm, dynamic tyre loads ≤ static loads).

Method: one closed loop (OSQP condensed in the loop, exact ZOH plant) on a seeded random
road plus a bump records the sequence of step data (x0, q0, u_prev).  Every route then
solves that same sequence, side by side in one run, each warm-starting from its own
previous solution; the wall time of each call is recorded.  Usage::

    python benchmarks/bench_mpc_qp.py [--steps 200] [--seed 0] [--horizons 20 50]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import sys
import time
from collections.abc import Iterator

import casadi as ca
import cvxpy
import numpy as np
import osqp
import scipy.sparse as sp

from ehas.solvers.cvx import CvxMPC
from ehas.solvers.qp_mpc import QPMPC, MPCConstraints, MPCSettings, MPCWeights

G = 9.81


def full_car_test_system() -> dict[str, np.ndarray]:
    """14-state force-input full car (state order of docs/conventions.md), built by hand."""
    m, I_th, I_ph, a, b, tw = 1200.0, 2100.0, 460.0, 1.2, 1.4, 1.5
    mu, k, c, kt = 45.0, 20.0e3, 1.5e3, 200.0e3
    T = np.array([[1, -a, tw / 2], [1, -a, -tw / 2], [1, b, tw / 2], [1, b, -tw / 2]])
    Mi = np.linalg.inv(np.diag([m, I_th, I_ph]))
    Kf = np.hstack([k * T, -k * np.eye(4)])  # F = Kf p + Cf v − U
    Cf = np.hstack([c * T, -c * np.eye(4)])
    A = np.zeros((14, 14))
    A[:7, 7:] = np.eye(7)
    A[7:10, :7] = -Mi @ T.T @ Kf
    A[7:10, 7:] = -Mi @ T.T @ Cf
    A[10:, :7] = Kf / mu
    A[10:, 7:] = Cf / mu
    A[10:, 3:7] -= kt / mu * np.eye(4)
    B = np.zeros((14, 4))
    B[7:10] = Mi @ T.T
    B[10:] = -np.eye(4) / mu
    E = np.zeros((14, 4))
    E[10:] = kt / mu * np.eye(4)
    stroke = np.hstack([T, -np.eye(4), np.zeros((4, 7))])
    tyre = np.hstack([np.zeros((4, 3)), np.eye(4), np.zeros((4, 7))])
    C_z = np.vstack([A[7:10], stroke, tyre])
    D_zu = np.vstack([B[7:10], np.zeros((8, 4))])
    D_zq = np.vstack([np.zeros((7, 4)), -np.eye(4)])
    C_c = np.vstack([stroke, kt * tyre])
    D_cq = np.vstack([np.zeros((4, 4)), -kt * np.eye(4)])
    static = G * (m * np.array([b, b, a, a]) / (a + b) / 2 + mu)
    c_max = np.concatenate([np.full(4, 0.08), static])
    return dict(A=A, B=B, E=E, C_z=C_z, D_zu=D_zu, D_zq=D_zq, C_c=C_c, D_cq=D_cq, c_max=c_max)


def road(n: int, dt: float, seed: int) -> np.ndarray:
    """Four wheel tracks: smooth random road (first-order filtered noise) plus a bump."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    q = np.zeros((n, 4))
    alpha = np.exp(-2 * np.pi * 2.0 * dt)  # 2 Hz corner
    for k in range(1, n):
        q[k] = alpha * q[k - 1] + (1 - alpha) * 0.02 * rng.standard_normal(4)
    bump = np.where((t > 0.2) & (t < 0.3), 0.04 * (1 - np.cos(2 * np.pi * (t - 0.2) / 0.1)), 0)
    lag = int(round(0.1 / dt))  # rear axle 0.1 s later
    q[:, :2] += bump[:, None]
    q[lag:, 2:] += bump[: n - lag, None]
    return q


def versions() -> dict[str, str]:
    """Versions of the solvers and of Python, and the machine, for a benchmark's meta."""
    return {
        "osqp": osqp.__version__,
        "cvxpy": cvxpy.__version__,
        "casadi": ca.__version__,
        "python": platform.python_version(),
        "machine": platform.machine(),
    }


def stats(times: list[float]) -> dict[str, float]:
    a = np.asarray(times)
    return {
        "median_s": float(np.median(a)),
        "p99_s": float(np.percentile(a, 99)),
        "mean_s": float(np.mean(a)),
    }


def build(sys_: dict, N: int, form: str) -> tuple:
    W = MPCWeights(np.diag([1.0, 1.0, 1.0] + [1e2] * 4 + [1e4] * 4), 1e-7 * np.eye(4), 1e3, 10.0)
    cons = MPCConstraints(3000.0, None, sys_["C_c"], None, sys_["D_cq"], sys_["c_max"])
    st = (MPCSettings(horizon=N, solver="daqp") if form == "daqp"
          else MPCSettings(horizon=N, form=form, solver="osqp", time_budget=10.0))
    args = (sys_["A"], sys_["B"], sys_["E"], sys_["C_z"], sys_["D_zu"], sys_["D_zq"], W, cons, st)
    return args


def run_osqp(m: QPMPC, seq: list) -> tuple[list[float], np.ndarray, dict]:
    times, u0 = [], []
    iters = []
    for x0, q0, up in seq:
        t0 = time.perf_counter()
        s = m.solve(x0, q0, u_prev=up)
        times.append(time.perf_counter() - t0)
        u0.append(s.u0)
        iters.append(s.iterations)
    extra = {
        "iterations_median": float(np.median(iters)),
        "iterations_max": int(np.max(iters)),
        "fallbacks": m.fallback_count,
        "n_variables": m.n_variables,
        "n_constraints": m.n_constraints,
    }
    return times, np.array(u0), extra


def run_cvx(c: CvxMPC, seq: list) -> tuple[list[float], np.ndarray, dict]:
    times, u0 = [], []
    for x0, q0, up in seq:
        t0 = time.perf_counter()
        s = c.solve(x0, q0, u_prev=up)
        times.append(time.perf_counter() - t0)
        u0.append(s.u0)
    return times, np.array(u0), {"fallbacks": c.fallback_count}


def _dm(M: sp.spmatrix) -> ca.DM:
    """scipy sparse -> casadi DM through sorted triplets (casadi needs sorted CCS)."""
    M = sp.coo_matrix(M)
    keep = M.data != 0
    sps = ca.Sparsity.triplet(M.shape[0], M.shape[1], M.row[keep].tolist(), M.col[keep].tolist())
    out = ca.DM(sps, 0.0)
    dense = sp.csr_matrix(M).toarray()
    rows, cols = sps.get_triplet()
    out.nz[:] = dense[rows, cols].tolist()
    return out


def qp_scaling(m: QPMPC) -> np.ndarray:
    """Variable scaling of the condensed QP, as OSQP gets it inside QPMPC: inputs by
    u_max, slacks by 1/ρ₁ (physical variables = scaling * scaled variables)."""
    n_s = m.n_variables - m.N * m.nu  # (N+1)·nc per-step slacks, fewer in the reduced QP
    return np.concatenate([np.tile(m.u_max, m.N), np.full(n_s, 1.0 / m.weights.slack_l1)])


def scaled_qp(m: QPMPC, x0: np.ndarray, q0: np.ndarray, u_prev: np.ndarray | None = None
              ) -> tuple[sp.csc_matrix, np.ndarray, sp.csc_matrix, np.ndarray, np.ndarray]:
    """``(P, q, A, l, u)`` of the condensed QP at one step, in the scaled variables of
    :func:`qp_scaling` (P full symmetric)."""
    dsc = qp_scaling(m)
    D = sp.diags(dsc)
    d = m.qp_matrices(x0, q0, u_prev=u_prev)
    return (D @ d.P @ D).tocsc(), dsc * d.q, sp.csc_matrix(d.A @ D), d.l, d.u


def run_casadi(m: QPMPC, plugin: str, seq: list) -> tuple[list[float], np.ndarray, dict]:
    """The same QP through casadi.conic(plugin): the condensed QP of ``qp_matrices``, with
    the same variable scaling OSQP gets inside QPMPC (u by u_max, slacks by 1/ρ₁)."""
    nU = m.N * m.nu
    n_s = m.n_variables - nU
    dsc = qp_scaling(m)
    P0, _, A0, _, _ = scaled_qp(m, *seq[0])
    H = _dm(P0)
    Am = _dm(A0)
    opts: dict = {"error_on_fail": False}
    if plugin == "osqp":
        opts["osqp"] = {"eps_abs": 1e-4, "eps_rel": 1e-4, "verbose": False}
        opts["warm_start_primal"] = True
    elif plugin == "qpoases":
        opts["printLevel"] = "none"
        opts["nWSR"] = 100000
    elif plugin == "hpipm":
        raise RuntimeError(
            "casadi's hpipm interface needs the OCP stage structure (N, nx, nu, ng per stage); "
            "it does not accept a flat condensed QP"
        )
    solver = ca.conic("S", plugin, {"h": H.sparsity(), "a": Am.sparsity()}, opts)
    times, u0 = [], []
    failures = 0
    first_failure = None
    w_prev = np.zeros(nU + n_s)
    for x0, q0, up in seq:
        d = m.qp_matrices(x0, q0, u_prev=up)
        g = dsc * d.q
        t1 = time.perf_counter()
        r = solver(h=H, g=g, a=Am, lba=d.l, uba=d.u, x0=w_prev)
        times.append(time.perf_counter() - t1)
        st = solver.stats()
        if not st.get("success", False):
            failures += 1
            if first_failure is None:
                first_failure = str(st.get("return_status"))
        w = np.asarray(r["x"]).ravel()
        w_prev = w if np.all(np.isfinite(w)) else np.zeros(nU + n_s)
        u0.append(w[: m.nu] * m.u_max)
    return times, np.array(u0), {
        "failures": failures,
        "steps": len(seq),
        "first_failure_status": first_failure,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--horizons", type=int, nargs="+", default=[20, 50])
    ap.add_argument("--casadi-steps", type=int, default=60, help="first steps for casadi")
    ap.add_argument("--no-casadi", action="store_true")
    args = ap.parse_args()
    with stdout_to_stderr():
        out = measure(args)
    print(json.dumps(out, indent=2))


@contextlib.contextmanager
def stdout_to_stderr() -> Iterator[None]:
    """Send file descriptor 1 to stderr inside the block.

    C libraries (qpOASES) print banners on fd 1; with this around the measurement, stdout
    carries only the JSON printed after it.
    """
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(2, 1)
    try:
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def measure(args: argparse.Namespace) -> dict:
    sys_ = full_car_test_system()
    dt = MPCSettings().dt
    out: dict = {
        "meta": {
            "system": "hand-built full car, 14 states, 4 inputs, 11 outputs, 8 soft limits",
            "steps": args.steps,
            "seed": args.seed,
            "dt_s": dt,
            **versions(),
            "eps": 1e-4,
            "casadi_steps": args.casadi_steps,
            "note": "casadi plugins time the solver call only, on the condensed QP's data "
            "(scaled as inside QPMPC), on the first casadi_steps steps",
        },
        "results": {},
    }
    for N in args.horizons:
        q = road(args.steps + 1, dt, args.seed)
        drv = QPMPC(*build(sys_, N, "condensed"))
        x = np.zeros(14)
        seq = []
        up = None
        for k in range(args.steps):
            seq.append((x.copy(), q[k].copy(), None if up is None else up.copy()))
            s = drv.solve(x, q[k], u_prev=up)
            up = s.u0
            x = drv.Ad @ x + drv.Bd @ s.u0 + drv.Ed @ q[k]
        res: dict = {}
        ref_u = None
        for form in ("sparse", "condensed", "daqp"):
            m = QPMPC(*build(sys_, N, form))
            t, u, extra = run_osqp(m, seq)
            res[form if form == "daqp" else f"osqp_{form}"] = {**stats(t), **extra}
            if form == "condensed":
                ref_u = u
                base = res["osqp_condensed"]["median_s"]
        c = CvxMPC(*build(sys_, N, "condensed"))
        t, u, extra = run_cvx(c, seq)
        res["cvxpy_clarabel"] = {
            **stats(t),
            **extra,
            "max_abs_du0_vs_osqp_N": float(np.max(np.abs(u - ref_u))),
        }
        if not args.no_casadi:
            mc = QPMPC(*build(sys_, N, "condensed"))
            for plugin in ("osqp", "qpoases", "daqp", "hpipm"):
                key = f"casadi_{plugin}"
                if not ca.has_conic(plugin):
                    res[key] = {"skipped": f"casadi {ca.__version__} has no '{plugin}' plugin"}
                    continue
                try:
                    t, u, extra = run_casadi(mc, plugin, seq[: args.casadi_steps])
                except Exception as exc:  # report any plugin failure instead of aborting
                    res[key] = {"skipped": f"{type(exc).__name__}: {exc}"[:300]}
                    continue
                res[key] = {
                    **stats(t),
                    **extra,
                    "max_abs_du0_vs_osqp_N": float(np.nanmax(np.abs(u - ref_u[: len(u)]))),
                }
        for val in res.values():
            if "median_s" in val:
                val["median_ratio_to_osqp_condensed"] = val["median_s"] / base
        best = min(res["osqp_sparse"]["median_s"], res["osqp_condensed"]["median_s"])
        res["targets"] = {
            "osqp_median_le_1ms": bool(best <= 1e-3) if N == 20 else None,
            "cvxpy_over_osqp_best_median": res["cvxpy_clarabel"]["median_s"] / best,
            "osqp_ge_10x_faster_than_cvxpy": bool(res["cvxpy_clarabel"]["median_s"] >= 10 * best),
        }
        out["results"][f"N={N}"] = res
    return out


if __name__ == "__main__":
    main()
