"""The script that produced FORCE_FOPID_GAINS and FORCE_PID_GAINS of ehas.design.fopid.

Procedure (ehas.design.fullcar.fopid_tuning): the default TuningCriterion (±2 kN staggered force
steps and a 1 kN RMS, 0.5–5 Hz random demand, seed 0) on the "seed" preset at dt = 1 ms;

1. ``tune_pid`` from PID_STARTS (λ = μ = 1);
2. ``tune_fopid`` from FOPID_STARTS plus one more start: the tuned PID itself, λ = μ = 1
   (the FOPID family contains the PID exactly at integer orders, and Nelder–Mead never
   returns a point worse than its start, so the tuned FOPID is at least as good as the
   tuned PID on the criterion);
3. both results re-evaluated with the plain FOPID / PID classes (not the parametric twin
   used during the search) to confirm the criterion.

Prints JSON (gains, criterion values, evaluation counts, wall times) to stdout; the
``constants`` entry is what goes into ehas/design/fopid.py.

Usage: ``python benchmarks/tune_fopid_defaults.py [--preset seed] [--seed 0]
[--pid-evals 80] [--fopid-evals 120]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import sys
import time

from ehas.design.fopid import PID
from ehas.design.fullcar.fopid_tuning import (
    FOPID_STARTS,
    TuningCriterion,
    TuningResult,
    evaluate_criterion,
    tune_fopid,
    tune_pid,
)
from ehas.design.fullcar.force_fopid import force_fopid
from ehas.models.params import load_preset

__all__ = ["main"]


def _summary(result: TuningResult, confirmed: float) -> dict:
    return {
        "normalised": dataclasses.asdict(result.normalised),
        "criterion": result.criterion.value,
        "criterion_confirmed": confirmed,
        "parts": dataclasses.asdict(result.criterion),
        "start_values": list(result.start_values),
        "final_values": list(result.final_values),
        "evaluations": result.evaluations,
        "wall_time_s": result.wall_time,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="seed")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--pid-evals", type=int, default=80)
    ap.add_argument("--fopid-evals", type=int, default=120)
    args = ap.parse_args(argv)
    params = load_preset(args.preset)
    crit = TuningCriterion()
    t0 = time.perf_counter()
    print("tuning PID ...", file=sys.stderr)
    pid = tune_pid(params, criterion=crit, seed=args.seed, max_evaluations=args.pid_evals)
    print(f"  PID J = {pid.criterion.value:.4f} in {pid.wall_time:.1f} s", file=sys.stderr)
    n = pid.normalised
    starts = (*FOPID_STARTS, (n.kp, n.ki, n.kd, 1.0, 1.0))
    print("tuning FOPID ...", file=sys.stderr)
    fopid = tune_fopid(params, criterion=crit, starts=starts, seed=args.seed,
                       max_evaluations=args.fopid_evals)
    print(f"  FOPID J = {fopid.criterion.value:.4f} in {fopid.wall_time:.1f} s",
          file=sys.stderr)
    seeded = dataclasses.replace(crit, random=dataclasses.replace(crit.random, seed=args.seed))
    g = force_fopid(params, pid.normalised)
    j_pid = evaluate_criterion(params, PID(g.gains.kp, g.gains.ki, g.gains.kd, g.settings, 4),
                               seeded).value
    j_fopid = evaluate_criterion(params, force_fopid(params, fopid.normalised), seeded).value
    out = {
        "preset": args.preset,
        "seed": args.seed,
        "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d"),
        "pid": _summary(pid, j_pid),
        "fopid": _summary(fopid, j_fopid),
        "servo": dataclasses.asdict(crit.servo),
        "total_wall_time_s": time.perf_counter() - t0,
        "constants": {
            "FORCE_PID_GAINS": (f"FOPIDGains(kp={n.kp!r}, ki={n.ki!r}, kd={n.kd!r}, "
                                "lam=1.0, mu=1.0)"),
            "FORCE_FOPID_GAINS": (f"FOPIDGains(kp={fopid.normalised.kp!r}, "
                                  f"ki={fopid.normalised.ki!r}, kd={fopid.normalised.kd!r}, "
                                  f"lam={fopid.normalised.lam!r}, mu={fopid.normalised.mu!r})"),
        },
    }
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
