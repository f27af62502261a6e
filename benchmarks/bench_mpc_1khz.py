"""Can the full-car QP-MPC run at the force loop's 1 kHz?  Move blocking, measured.

Prints JSON only (stdout); progress on stderr.  ``qp-mpc`` through the EH actuators on the
bump test (3 s) and the ISO-C road (``--iso-duration``, 72 km/h, seed 0), each run with:

- ``5ms``: the shipped MPC (5 ms step, N = 20, one input per step);
- ``1khz_blocked``: 1 ms step, the same 100 ms horizon (N = 100) with the input held over
  ``--blocks`` (default 20 blocks, short ones first), soft limits every
  ``--stride`` steps and at k = N; the force lag identified at 1 ms;
- ``1khz_blocked_model_force``: the same, the force state the MPC's own prediction
  (``force_state="model"``) instead of the measured force;
- ``1khz_full`` (``--full``): 1 ms, N = 100, one input per step, every soft row.

Per variant: the MPC solve's CPU time (``thread_time`` around ``QPMPC.solve``, the whole
step: vectors, DAQP, plan; median, p99, max), its wall time, iterations, fallbacks, the QP
size, and the closed-loop metrics (bump peaks, ISO-C RMS, limits) beside passive.  The
step runs on ``--runtime`` (default ``auto``: the exported C step when a compiler is
found; ``python``: DAQP's Python package); ``runtime`` in each variant says which.  The time
budget is set out of the way (``--budget``, default 10 s) so that every solve is timed, not
cut off.  The machine is shared: the load average is recorded.

Usage: ``python benchmarks/bench_mpc_1khz.py [--iso-duration 5] [--full] [--runtime auto]``
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

from ehas.design.fullcar.mpc import QPMPCController, closed_loop_modes
from ehas.models.plant import Plant
from ehas.solvers.qp_mpc import MPCSettings
from ehas.studies import StudyConfig, _force_feedback, run_one

__all__ = ["DEFAULT_BLOCKS", "timed_controller", "main"]

DEFAULT_BLOCKS = (1, 1, 1, 1, 1, 2, 2, 2, 3, 3, 4, 4, 5, 6, 7, 8, 9, 10, 12, 18)
"""20 input blocks over 100 steps of 1 ms: one input per step for the first 5 ms, then
longer holds (80 QP variables, as at 5 ms)."""


def timed_controller(config: StudyConfig, settings: MPCSettings,
                     force_state: str = "measured", runtime: str = "auto"
                     ) -> tuple[QPMPCController, list[float]]:
    """``qp-mpc`` through EH with ``settings``; its MPC's solves record their CPU time."""
    plant = Plant(config.params, "eh")
    ctrl = QPMPCController(config.params, plant, feedback=_force_feedback(config, plant),
                           settings=settings, force_state=force_state, runtime=runtime)
    cpu: list[float] = []
    solve = ctrl.mpc.solve

    def timed(*a, **k):  # noqa: ANN002, ANN003
        c0 = time.thread_time()
        out = solve(*a, **k)
        cpu.append(time.thread_time() - c0)
        return out

    ctrl.mpc.solve = timed  # type: ignore[method-assign]
    return ctrl, cpu


def _stats(x: list[float] | np.ndarray) -> dict[str, float]:
    a = np.asarray(x)
    return {"median_s": float(np.median(a)), "p99_s": float(np.percentile(a, 99)),
            "max_s": float(a.max()), "n": int(a.size)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iso-duration", type=float, default=5.0)
    ap.add_argument("--blocks", type=str, default=",".join(map(str, DEFAULT_BLOCKS)))
    ap.add_argument("--stride", type=int, default=5)
    ap.add_argument("--budget", type=float, default=10.0)
    ap.add_argument("--full", action="store_true")
    ap.add_argument("--runtime", choices=("auto", "c", "python"), default="auto")
    ap.add_argument("--variants", type=str, default=None,
                    help="comma-separated subset of the variants (default: all)")
    args = ap.parse_args(argv)
    config = StudyConfig()
    blocks = tuple(int(b) for b in args.blocks.split(","))
    blocked = MPCSettings(dt=0.001, horizon=sum(blocks), input_blocks=blocks,
                          constraint_stride=args.stride, max_iter=200, time_budget=args.budget)
    variants = {
        "5ms": (MPCSettings(max_iter=200, time_budget=args.budget), "measured"),
        "1khz_blocked": (blocked, "measured"),
        "1khz_blocked_model_force": (blocked, "model"),
    }
    if args.full:
        variants["1khz_full"] = (MPCSettings(dt=0.001, horizon=100, max_iter=200,
                                             time_budget=args.budget), "measured")
    if args.variants:
        variants = {k: v for k, v in variants.items() if k in args.variants.split(",")}
    out: dict[str, object] = {"meta": {"loadavg_start": list(os.getloadavg()),
                                       "blocks": blocks, "stride": args.stride}}
    runs = {"bump": None, "iso-C": args.iso_duration}
    out["passive"] = {s: run_one("passive", s, config, duration=d).metrics
                      for s, d in runs.items()}
    for name, (settings, force_state) in variants.items():
        print(f"{name} ...", file=sys.stderr, flush=True)
        res: dict[str, object] = {}
        cpu_all: list[float] = []
        wall_all: list[float] = []
        for scen, dur in runs.items():
            ctrl, cpu = timed_controller(config, settings, force_state, args.runtime)
            run = run_one("qp-mpc", scen, config, duration=dur, outer=ctrl)
            res[scen] = {**run.metrics, "fallbacks": ctrl.fallback_count,
                         "iterations_max": ctrl.mpc.iterations_max}
            cpu_all += cpu
            wall_all += list(ctrl.evaluation_times())
        mpc = ctrl.mpc
        res["solve_cpu"] = _stats(cpu_all)
        res["solve_wall"] = _stats(wall_all)
        res["runtime"] = ctrl.runtime
        res["period_s"] = settings.dt
        res["cpu_p99_over_period"] = res["solve_cpu"]["p99_s"] / settings.dt
        res["qp"] = {"variables": int(mpc._H_daqp.shape[0]),
                     "soft_rows": int(mpc._A_daqp.shape[0]), "horizon": mpc.N}
        res["force_lag_s"] = ctrl.force_lag.time_constant
        modes = closed_loop_modes(ctrl, ctrl.plant, ctrl.feedback)
        res["eh_modes"] = {"worst_damping": modes.worst_damping,
                           "worst_mode_hz": modes.worst_mode[0], "stable": modes.stable}
        out[name] = res
    out["meta"]["loadavg_end"] = list(os.getloadavg())
    json.dump(out, sys.stdout, indent=1, default=float)
    print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
