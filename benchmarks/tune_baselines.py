"""Tuning of the baselines (skyhook, LQR) by the RMPC's criterion, within the same limits.

One criterion for every controller: the objective of ``benchmarks/tune_rmpc_paper.py``
(3 × the sum of the relative shortfalls of the reductions against passive from the issue
targets, bump and bump-paper peaks 32.5 / 31.8 / 45.4 % and ISO-C RMS heave 30 %, minus
0.01 × their mean), with the same constraint penalties (limits of ``ehas check`` less a
margin: sampled closed-loop ζ ≥ 0.105, bump tyre unloading ≤ 1.06 × passive, ISO-C RMS
tyre load ≤ 0.31 of static, strokes ≤ 0.07 m), on the same exact linear sampled-data model
(ideal actuators, road unknown; a static law U = K x is the force-rate loop with
K_U = −I/Δt, K_x = K/Δt).

* skyhook: c_sky [N·s/m] (U_i = −c_sky ż_i, the passive damper in parallel), a bounded
  scalar search;
* LQR: the scales of :class:`~ehas.design.fullcar.baselines.RideWeights` (pitch and roll
  acceleration, stroke, tyre deflection, force; heave fixed at 1 m/s²), Nelder–Mead in
  log-scales from the shipped defaults;
* QP-MPC: not tuned here (its weights belong to the QP-MPC engineer's module; see the
  report of the paper-RMPC issue).

Usage: ``python benchmarks/tune_baselines.py [--maxfev N]``; prints JSON (~2 min).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import casadi as ca
import numpy as np
from scipy.optimize import minimize, minimize_scalar

sys.path.insert(0, str(Path(__file__).resolve().parent))

import tune_rmpc_paper as paper  # noqa: E402

from ehas.design.fullcar.baselines import LQR, RideWeights, Skyhook  # noqa: E402
from ehas.models.params import DEFAULT_PRESET, load_preset  # noqa: E402
from ehas.models.vehicle import FullCar  # noqa: E402
from ehas.studies import StudyConfig  # noqa: E402

__all__ = ["static_score", "main"]


def static_score(ev: paper.RateEvaluator, ref: dict[str, float], gain: np.ndarray
                 ) -> tuple[float, dict[str, float], dict[str, float], float]:
    """(objective, reductions, metrics, worst ζ) of the static law U = gain · x."""
    dt = paper.base.CONTROL_DT
    kx, ku = gain / dt, -np.eye(4) / dt
    zeta = ev.worst_damping(kx, ku)
    m = ev.rate_metrics(kx, ku)
    j, red = paper.objective(m, ref, zeta)
    return j, red, m, zeta


def _skyhook_gain(params, c: float) -> np.ndarray:  # noqa: ANN001
    car = FullCar(params.vehicle)
    xb = ca.SX.sym("x", 14)
    jac = ca.Function("j", [xb], [ca.jacobian(-c * car.corner_velocities(xb), xb)])
    return np.asarray(jac(np.zeros(14)))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--maxfev", type=int, default=120)
    ap.add_argument("--preset", default=DEFAULT_PRESET)
    args = ap.parse_args(argv)
    params = load_preset(args.preset)
    ev = paper.RateEvaluator(params, StudyConfig(params=params))
    ref = ev.rate_metrics(np.zeros((4, 14)), -np.eye(4) / paper.base.CONTROL_DT)
    t0 = time.perf_counter()
    out: dict[str, object] = {"preset": args.preset}

    # skyhook
    def sky(logc: float) -> float:
        return static_score(ev, ref, _skyhook_gain(params, math.exp(logc)))[0]

    res = minimize_scalar(sky, bounds=(math.log(50.0), math.log(2e4)), method="bounded",
                          options={"xatol": 1e-3})
    c_best = math.exp(res.x)
    default_c = Skyhook(params).gain
    for label, c in (("skyhook_default", default_c), ("skyhook_tuned", c_best)):
        j, red, m, z = static_score(ev, ref, _skyhook_gain(params, c))
        out[label] = {"gain": c, "objective": j, "reductions": red, "metrics": m, "zeta": z}

    # LQR
    def weights_from(v: np.ndarray) -> RideWeights:
        p, r, s, t, f = (float(x) for x in np.exp(v))
        return RideWeights(heave_acc=1.0, pitch_acc=p, roll_acc=r, stroke=s,
                           tyre_deflection=t, force=f)

    def lqr(v: np.ndarray) -> float:
        if np.any(np.abs(v) > 20):
            return 1e3
        try:
            gain = -LQR(params, weights_from(v)).gain
        except Exception:  # noqa: BLE001 - a failed Riccati solve is a rejected point
            return 1e3
        j = static_score(ev, ref, gain)[0]
        return j if math.isfinite(j) else 1e3

    d = RideWeights()
    x0 = np.log([d.pitch_acc, d.roll_acc, d.stroke, d.tyre_deflection, d.force])
    simplex = np.vstack([x0] + [x0 + np.eye(5)[i] * math.log(3.0) for i in range(5)])
    res = minimize(lqr, x0, method="Nelder-Mead",
                   options={"maxfev": args.maxfev, "initial_simplex": simplex, "xatol": 1e-3,
                            "fatol": 1e-5})
    for label, w in (("lqr_default", d), ("lqr_tuned", weights_from(res.x))):
        j, red, m, z = static_score(ev, ref, -LQR(params, w).gain)
        out[label] = {"weights": w.__dict__, "objective": j, "reductions": red, "metrics": m,
                      "zeta": z}
    out["search_seconds"] = time.perf_counter() - t0
    out["loadavg"] = os.getloadavg()
    json.dump(out, sys.stdout, indent=1, default=float)
    print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
