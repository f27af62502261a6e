"""Benchmark of the FOPID force loop; prints JSON to stdout.

Measures:

- the cost of one 4-channel step of the default force FOPID: the Python ``FOPID.step``,
  the CasADi ``casadi_step`` in the VM and compiled to native code
  (``ehas.solvers.compile.compile_function``), each the median of ``--calls`` calls;
- the wall time of a reduced tuning (the one of the tests: PID, 12 evaluations on short
  steps; FOPID, 8 evaluations on short steps and a 0.5 s random demand);
- the force-step comparison of the tuned FOPID and PID on the full nonlinear EH car
  (±2 kN staggered steps): mean 10–90 % rise time, largest overshoot, mean normalised
  ITAE, saturated fraction, wall time of the run.

Usage: ``python benchmarks/bench_fopid.py [--calls N] [--preset seed]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time

import casadi as ca
import numpy as np

from ehas.design.fullcar.fopid_tuning import (
    ForceTrackingRig,
    RandomDemand,
    StepDemand,
    TuningCriterion,
    step_figures,
    tune_fopid,
    tune_pid,
)
from ehas.design.fullcar.force_fopid import default_force_fopid, default_force_pid
from ehas.models.params import load_preset
from ehas.solvers.compile import compile_function

__all__ = ["step_costs", "tuning_times", "step_comparison", "main"]


def _median_call(fn, calls: int) -> float:
    out = np.empty(calls)
    for i in range(calls):
        t = time.perf_counter()
        fn()
        out[i] = time.perf_counter() - t
    return float(np.median(out))


def step_costs(params, calls: int) -> dict:
    """Median wall time of one 4-channel FOPID step [s], Python / VM / compiled."""
    fopid = default_force_fopid(params)
    rng = np.random.default_rng(0)
    err = rng.standard_normal(4) * 100.0
    vm = fopid.casadi_step("bench_fopid_step")
    compiled, info = compile_function(vm)
    state = fopid.initial_state()
    dm_state, dm_err = ca.DM(state), ca.DM(err)
    return {
        "python_step_s": _median_call(lambda: fopid.step(err), calls),
        "casadi_vm_step_s": _median_call(lambda: vm(dm_state, dm_err), calls),
        "compiled_step_s": _median_call(lambda: compiled(dm_state, dm_err), calls),
        "compile_mode": info.mode,
        "compile_seconds": info.seconds,
        "n_states": fopid.n_states,
        "operations": int(vm.n_instructions()),
    }


def tuning_times(params) -> dict:
    """Wall time and outcome of the reduced tunings of the tests."""
    small = TuningCriterion(steps=StepDemand(stagger=0.05, hold=0.15), random=None)
    t = time.perf_counter()
    pid = tune_pid(params, criterion=small, starts=[(0.4, 3e-3, 0.1)], max_evaluations=12)
    pid_wall = time.perf_counter() - t
    crit = dataclasses.replace(small, random=RandomDemand(duration=0.5))
    t = time.perf_counter()
    fo = tune_fopid(params, criterion=crit, starts=[(0.4, 3e-3, 0.1, 0.9, 0.8)],
                    max_evaluations=8, seed=1)
    fo_wall = time.perf_counter() - t
    return {
        "pid": {"wall_time_s": pid_wall, "evaluations": pid.evaluations,
                "start": pid.start_values[0], "final": pid.criterion.value},
        "fopid": {"wall_time_s": fo_wall, "evaluations": fo.evaluations,
                  "start": fo.start_values[0], "final": fo.criterion.value},
    }


def step_comparison(params) -> dict:
    """Force-step figures of the tuned FOPID and PID."""
    demand = StepDemand()
    rig = ForceTrackingRig(params, demand)
    out = {}
    for fb in (default_force_fopid(params), default_force_pid(params)):
        t = time.perf_counter()
        run = rig.run(fb)
        wall = time.perf_counter() - t
        f = step_figures(run, demand)
        out[fb.name] = {"rise_time_s": f.rise_time, "overshoot_percent": f.overshoot,
                        "itae_normalised": f.itae,
                        "saturation_fraction": run.saturation_fraction,
                        "clip_count": run.result.clip_count, "run_wall_time_s": wall}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=2000)
    ap.add_argument("--preset", default="seed")
    args = ap.parse_args(argv)
    params = load_preset(args.preset)
    print("step costs ...", file=sys.stderr)
    costs = step_costs(params, args.calls)
    print("reduced tunings ...", file=sys.stderr)
    tuning = tuning_times(params)
    print("step comparison ...", file=sys.stderr)
    comparison = step_comparison(params)
    print(json.dumps({"preset": args.preset, "step_cost": costs, "reduced_tuning": tuning,
                      "step_comparison": comparison}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
