"""Per-step time of the full-car controllers: OSQP QP-MPC, its cvxpy twin, the RMPC law.

Prints JSON only (on stdout); progress goes to stderr.  System: the FULL CAR of the seed
preset, ``build_qp_mpc(params, settings=MPCSettings(horizon=N))`` (14 states, 4 forces,
11 performance outputs, 8 soft limits, 5 ms step), at N = 20 and N = 50.

State sequence (realistic closed loop): ``ehas.studies.run_one("lqr@ideal", ...)`` on the
bump test and on an ISO-C road; the 14 body states and the 4 road heights are taken every
MPC step (5 ms).  Every set-up then runs that same sequence, side by side in one run, and
the wall time of each step is recorded:

- ``osqp_direct``: :meth:`QPMPC.solve` (condensed QP, warm start);
- ``cvxpy_clarabel``: the same QP through the cvxpy Parameter route,
  :class:`~ehas.solvers.cvx.CvxMPC` built from the same matrices, weights, constraints and
  settings;
- ``rmpc_python`` / ``rmpc_compiled``: the full-car robust RMPC force law
  ``RMPCController(params, robust=True).force_law()`` called from Python on the same
  states (carrying its own adaptive law state), as a CasADi VM function and compiled by
  :func:`ehas.solvers.compile.compile_function`; it does not depend on N;
- ``casadi_<plugin>``: for reference, ``casadi.conic`` plugins on the same condensed QP
  (``bench_mpc_qp.run_casadi``), solver call only, on ``--casadi-steps`` steps from step
  ``--casadi-start`` (by default the bump crossing), each warm-started from its previous.

OSQP's ``eps_abs = eps_rel`` is ``--eps`` (default that of ``MPCSettings``, 1e-4; the
``qp-mpc`` controller, ``QPMPCController``, runs at 1e-3).

Each result carries its ratio of medians to ``osqp_direct``.  Usage::

    python benchmarks/bench_mpc.py [--bump-duration 2] [--iso-duration 1] [--horizons 20 50]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings

import casadi as ca
import numpy as np
from bench_mpc_qp import run_casadi, run_cvx, run_osqp, stats, stdout_to_stderr, versions

from ehas.design.fullcar.mpc import build_qp_mpc
from ehas.design.fullcar.rmpc import DesignWarning, RMPCController
from ehas.models.params import SuspensionParams
from ehas.models.vehicle import N_BODY_STATES, FullCar
from ehas.solvers.compile import compile_function
from ehas.solvers.cvx import CvxMPC
from ehas.solvers.qp_mpc import QPMPC, MPCSettings
from ehas.studies import StudyConfig, run_one

__all__ = ["closed_loop_sequence", "cvx_twin", "run_law", "measure", "main"]

Sequence = list[tuple[np.ndarray, np.ndarray, None]]


def _log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def closed_loop_sequence(config: StudyConfig, dt: float, bump_duration: float,
                         iso_duration: float) -> Sequence:
    """Step data ``(x0 (14), q0 (4), None)`` every ``dt`` seconds of two ``lqr@ideal`` runs:
    the bump test, then the ISO-C road (``config.seed``)."""
    period = int(round(dt / config.control_dt))
    seq: Sequence = []
    for scenario, duration in (("bump", bump_duration), ("iso-C", iso_duration)):
        res = run_one("lqr@ideal", scenario, config, duration=duration).result
        for k in range(0, res.time.size, period):
            seq.append((res.states[k, :N_BODY_STATES].copy(), res.road[k].copy(), None))
    return seq


def cvx_twin(params: SuspensionParams, mpc: QPMPC) -> CvxMPC:
    """:class:`CvxMPC` with the model, outputs, weights, constraints and settings of
    ``mpc`` (a :func:`build_qp_mpc` result)."""
    lin = FullCar(params.vehicle).linear()
    return CvxMPC(lin.A, lin.B, lin.E, mpc.C_z, mpc.D_zu, mpc.D_zq, mpc.weights,
                  mpc.constraints, mpc.settings)


def run_law(fun: ca.Function, c0: np.ndarray, seq: Sequence) -> tuple[list[float], np.ndarray]:
    """Call the force law ``(law_state, body_state, road) -> (law_state_next, force)`` once
    per step of ``seq``, carrying the law state; return the step times and the forces."""
    c = np.asarray(c0, dtype=float)
    times, forces = [], []
    for x0, q0, _ in seq:
        t0 = time.perf_counter()
        c_next, force = fun(c, x0, q0)
        c = np.asarray(c_next).ravel()
        f = np.asarray(force).ravel()
        times.append(time.perf_counter() - t0)
        forces.append(f)
    return times, np.array(forces)


def measure(args: argparse.Namespace) -> dict:
    """Run every set-up on the recorded sequence; return the JSON document."""
    config = StudyConfig(seed=args.seed)
    params = config.params
    dt = MPCSettings().dt
    start = time.perf_counter()
    seq = closed_loop_sequence(config, dt, args.bump_duration, args.iso_duration)
    _log(f"state sequence: {len(seq)} steps in {time.perf_counter() - start:.1f} s")
    out: dict = {
        "meta": {
            "system": "full car (seed preset), build_qp_mpc: 14 states, 4 forces, "
            "11 outputs, 8 soft limits",
            "sequence": f"lqr@ideal closed loop: bump {args.bump_duration} s + iso-C "
            f"{args.iso_duration} s, sampled every {dt} s",
            "steps": len(seq),
            "seed": args.seed,
            "dt_s": dt,
            "osqp_eps": args.eps,
            **versions(),
            "casadi_steps": args.casadi_steps,
            "casadi_start": args.casadi_start,
            "note": "times are per controller evaluation; osqp_direct and cvxpy include "
            "building the step vectors, casadi plugins time the solver call only",
        },
        "results": {},
    }
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DesignWarning)
        rmpc = RMPCController(params, robust=True, sample_time=config.control_dt)
    law = rmpc.force_law()
    compiled, info = compile_function(law)
    c0 = rmpc.initial_law_state()
    t_py, f_py = run_law(law, c0, seq)
    t_c, f_c = run_law(compiled, c0, seq)
    rmpc_entries = {
        "rmpc_python": {**stats(t_py), "n_operations": int(law.n_instructions())},
        "rmpc_compiled": {
            **stats(t_c),
            "compile_mode": info.mode,
            "compile_s": info.seconds,
            # the same floating-point operations in VM and C: equal to rounding
            "max_abs_force_difference_vs_python_N": float(np.max(np.abs(f_c - f_py))),
        },
    }
    _log("rmpc law done")
    for N in args.horizons:
        settings = MPCSettings(horizon=N, eps_abs=args.eps, eps_rel=args.eps)
        res: dict = {}
        mpc = build_qp_mpc(params, settings=settings)
        t, u_ref, extra = run_osqp(mpc, seq)
        res["osqp_direct"] = {**stats(t), **extra,
                              "max_abs_u0_N": float(np.max(np.abs(u_ref)))}
        _log(f"N={N}: osqp direct done")
        t, u, extra = run_cvx(cvx_twin(params, mpc), seq)
        res["cvxpy_clarabel"] = {
            **stats(t), **extra,
            "max_abs_du0_vs_osqp_N": float(np.max(np.abs(u - u_ref))),
        }
        _log(f"N={N}: cvxpy done")
        res.update({key: dict(val) for key, val in rmpc_entries.items()})
        if not args.no_casadi:
            mc = build_qp_mpc(params, settings=settings)
            lo = min(args.casadi_start, len(seq) - 1)
            window = seq[lo: lo + args.casadi_steps]
            u_window = u_ref[lo: lo + len(window)]
            for plugin in ("osqp", "qpoases", "daqp"):
                key = f"casadi_{plugin}"
                if not ca.has_conic(plugin):
                    res[key] = {"skipped": f"casadi {ca.__version__} has no '{plugin}' plugin"}
                    continue
                try:
                    t, u, extra = run_casadi(mc, plugin, window)
                except Exception as exc:  # report any plugin failure instead of aborting
                    res[key] = {"skipped": f"{type(exc).__name__}: {exc}"[:300]}
                    continue
                res[key] = {
                    **stats(t), **extra,
                    "max_abs_du0_vs_osqp_N": float(np.nanmax(np.abs(u - u_window))),
                    # a failed solve returns early: its time says nothing about the solver
                    "all_steps_solved": extra["failures"] == 0,
                }
                _log(f"N={N}: casadi {plugin} done")
        base = res["osqp_direct"]["median_s"]
        for val in res.values():
            if "median_s" in val:
                val["median_ratio_to_osqp_direct"] = val["median_s"] / base
        cvx_ratio = res["cvxpy_clarabel"]["median_s"] / base
        res["targets"] = {
            "osqp_direct_median_le_1ms": bool(base <= 1e-3) if N == 20 else None,
            "cvxpy_over_osqp_direct_median": cvx_ratio,
            "osqp_direct_ge_10x_faster_than_cvxpy": bool(cvx_ratio >= 10.0),
        }
        out["results"][f"N={N}"] = res
    return out


def main(argv: list[str] | None = None) -> int:
    """Parse the command line, measure, print the JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bump-duration", type=float, default=2.0, help="bump run [s]")
    ap.add_argument("--iso-duration", type=float, default=1.0, help="ISO-C run [s]")
    ap.add_argument("--seed", type=int, default=0, help="seed of the ISO road")
    ap.add_argument("--horizons", type=int, nargs="+", default=[20, 50])
    ap.add_argument("--eps", type=float, default=MPCSettings().eps_abs,
                    help="OSQP eps_abs = eps_rel (default MPCSettings'; QPMPCController "
                    "uses 1e-3)")
    ap.add_argument("--casadi-steps", type=int, default=60, help="steps run by casadi")
    ap.add_argument("--casadi-start", type=int, default=60,
                    help="first step run by casadi (60: 0.3 s, the front wheels near the bump)")
    ap.add_argument("--no-casadi", action="store_true")
    args = ap.parse_args(argv)
    with stdout_to_stderr():
        out = measure(args)
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
