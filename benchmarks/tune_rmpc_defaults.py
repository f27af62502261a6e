"""The documented tuning run of the full-car RMPC defaults (ehas.design.rmpc_fullcar).

What is tuned: the horizon T, the output weights Q = diag(1, q_θ, q_φ, q_d, q_d, q_d, q_d)
(heave weight fixed at 1: only ratios matter besides R) and the input weight R = r·I of the
force-level design with outputs z, θ, φ and the four deflections.

How: with ideal actuators, the small-angle car and p = 0 (road unknown) the law is linear and
the force never reaches the saturation, so the closed loop is simulated exactly as a linear
sampled-data system: the plant discretised exactly (matrix exponential) at the simulator's
0.1 ms step with the road held at the midpoint of each step, the law sampled and held at
1 kHz, as in :func:`ehas.solvers.integrate.simulate`.  The roads are those of
:func:`ehas.studies.make_road`: the bump at 20 km/h (3 s) and ISO-C at 72 km/h (20 s,
seed 0).  The objective is the mean of four ratios to passive (peak heave, pitch and roll
accelerations on the bump, RMS heave acceleration on ISO-C), with penalties for a closed-loop
mode with ζ < 0.1, a tyre-load ratio above 1.1 × passive (either road) and a stroke above
0.07 m.  Nelder–Mead in log-parameters from several starts.

The best point is then checked with the real simulator (:func:`verify`) on the ideal and EH
plants, for ``rmpc-nominal`` and ``rmpc``.

Usage: ``python benchmarks/tune_rmpc_defaults.py [--maxfev N] [--no-verify]``; prints JSON
(progress on stderr).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import warnings

import casadi as ca
import numpy as np
import scipy.linalg as sla
from scipy.optimize import minimize

from ehas.design.force_loop import for_plant
from ehas.design.rmpc_fullcar import (
    DesignWarning,
    FullCarDesign,
    RMPCController,
    closed_loop_modes,
    rmpc_fullcar,
)
from ehas.models.params import SuspensionParams, load_preset
from ehas.models.plant import Plant
from ehas.models.vehicle import FullCar
from ehas.solvers.integrate import simulate
from ehas.studies import StudyConfig, make_road, metrics_of, run_one

__all__ = ["LinearEvaluator", "design_from", "main"]

PLANT_DT = 1e-4
CONTROL_DT = 1e-3
SUB = int(round(CONTROL_DT / PLANT_DT))


class LinearEvaluator:
    """Exact sampled-data simulation of the linear car under a linear force law."""

    def __init__(self, params: SuspensionParams, config: StudyConfig) -> None:
        self.params = params
        self.car = FullCar(params.vehicle)
        lin = self.car.linear()
        self.lin = lin
        n = 14
        big = np.zeros((n + 8, n + 8))
        big[:n, :n], big[:n, n:n + 4], big[:n, n + 4:] = lin.A, lin.B, lin.E
        e = sla.expm(big * PLANT_DT)
        ad, bd, ed = e[:n, :n], e[:n, n:n + 4], e[:n, n + 4:]
        self.phi = np.linalg.matrix_power(ad, SUB)
        self.gam = sum(np.linalg.matrix_power(ad, j) @ bd for j in range(SUB))
        self.road_maps = [np.linalg.matrix_power(ad, SUB - 1 - j) @ ed for j in range(SUB)]
        self.kt = np.asarray(params.vehicle.tyre_stiffness)
        self.static = np.asarray(params.vehicle.static_tyre_loads())
        self.roads = {}
        for scen, dur in (("bump", config.bump_duration), ("iso-C", config.iso_duration)):
            speed = config.bump_speed_kmh if scen == "bump" else config.iso_speed_kmh
            road = make_road(scen, params, speed_kmh=speed, duration=dur + 0.01,
                             seed=config.seed, dt=PLANT_DT)
            n_ticks = int(math.floor(dur / CONTROL_DT + 1e-9))
            mid = (np.arange(n_ticks * SUB) + 0.5) * PLANT_DT
            grid = np.asarray(road.at(mid)).reshape(n_ticks, SUB, 4)
            drive = sum(grid[:, j, :] @ self.road_maps[j].T for j in range(SUB))
            # The simulator starts at the passive static equilibrium on the road at t = 0.
            x0 = -np.linalg.solve(lin.A, lin.E @ np.asarray(road.at(np.array([0.0]))).ravel())
            self.roads[scen] = (grid[:, 0, :], drive, x0)

    def run(self, gain: np.ndarray, scenario: str) -> np.ndarray:
        """Rows [body acc (3), strokes (4), tyre-load ratios (4), forces (4)] per tick."""
        q_now, drive, x0 = self.roads[scenario]
        acl = self.phi + self.gam @ gain
        x = x0.copy()
        xs = np.empty((q_now.shape[0], 14))
        for k in range(q_now.shape[0]):
            xs[k] = x
            x = acl @ x + drive[k]
        u = xs @ gain.T
        y = xs @ self.lin.C.T + u @ self.lin.D_u.T
        tyre = self.kt * (q_now - xs[:, 3:7]) / self.static
        return np.hstack([y, tyre, u])

    def metrics(self, gain: np.ndarray) -> dict[str, float]:
        b = self.run(gain, "bump")
        r = self.run(gain, "iso-C")
        return {"peak_heave_acc": float(np.max(np.abs(b[:, 0]))),
                "peak_pitch_acc": float(np.max(np.abs(b[:, 1]))),
                "peak_roll_acc": float(np.max(np.abs(b[:, 2]))),
                "max_stroke": float(max(np.max(np.abs(b[:, 3:7])), np.max(np.abs(r[:, 3:7])))),
                "tyre_bump": float(np.max(np.abs(b[:, 7:11]))),
                "tyre_iso": float(np.max(np.abs(r[:, 7:11]))),
                "rms_heave_acc_iso": float(np.sqrt(np.mean(r[:, 0] ** 2))),
                "max_force": float(max(np.max(np.abs(b[:, 11:])), np.max(np.abs(r[:, 11:]))))}


def design_from(v: np.ndarray) -> FullCarDesign:
    """Design of the log-parameter vector [ln T, ln q_θ, ln q_φ, ln q_d, ln r]."""
    t, qt, qp, qd, r = (float(np.exp(a)) for a in v)
    return FullCarDesign(horizon=t, output_weights=(1.0, qt, qp, qd, qd, qd, qd),
                         input_weight=r)


def _gain(params: SuspensionParams, design: FullCarDesign) -> tuple[np.ndarray, float]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DesignWarning)
        res = rmpc_fullcar(params, design, check_modes=False)
    law = res.law
    x = ca.SX.sym("x", 14)
    jac = ca.Function("k", [x], [ca.jacobian(law.law_unsaturated(x, ca.DM.zeros(law.n_w),
                                                                 ca.DM.zeros(4)), x)])
    gain = np.asarray(jac(np.zeros(14)))
    modes = closed_loop_modes(law, FullCar(params.vehicle), sample_time=CONTROL_DT,
                              warn=False)
    return gain, modes.worst_damping


def verify(params: SuspensionParams, config: StudyConfig, design: FullCarDesign
           ) -> dict[str, object]:
    """Metrics of a design with the real simulator, ideal and EH plants, bump and ISO-C.

    The EH runs use the plain PI force loop with the valve servo (``for_plant`` default).
    Percentages are reductions against passive (positive is better).
    """
    results: dict[str, object] = {"force_loop": "pi"}
    for scen in ("bump", "iso-C"):
        is_bump = scen == "bump"
        dur = config.bump_duration if is_bump else config.iso_duration
        speed = config.bump_speed_kmh if is_bump else config.iso_speed_kmh
        road = make_road(scen, params, speed_kmh=speed, duration=dur + 0.01,
                         seed=config.seed, dt=config.plant_dt)
        ref = run_one("passive", scen, config).metrics
        rows: dict[str, object] = {"passive": ref}
        for kind in ("ideal", "eh"):
            plant = Plant(params, kind)
            for robust in (False, True):
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", DesignWarning)
                    ctrl = RMPCController(params, robust=robust, design=design)
                res = simulate(plant, for_plant(ctrl, plant), road, config.simulation,
                               duration=dur)
                m = metrics_of(res, params, plant)
                m["reduction_percent"] = {
                    k: 100.0 * (1.0 - m[k] / ref[k])
                    for k in ("peak_heave_acc", "peak_pitch_acc", "peak_roll_acc",
                              "rms_heave_acc")}
                m["tyre_load_vs_passive"] = m["max_tyre_load_ratio"] / ref["max_tyre_load_ratio"]
                m["saturated_fraction"] = float(np.mean(
                    np.abs(res.signals["forces"]) >= ctrl.force_limit * (1 - 1e-9)))
                suffix = "@ideal" if kind == "ideal" else ""
                rows[f"{ctrl.name}{suffix}"] = m
        results[scen] = rows
    return results


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--maxfev", type=int, default=250, help="evaluations per start")
    ap.add_argument("--no-verify", action="store_true", help="skip the simulator check")
    args = ap.parse_args(argv)
    params = load_preset("seed")
    config = StudyConfig(params=params, force_loop="pi")
    ev = LinearEvaluator(params, config)
    ref = ev.metrics(np.zeros((4, 14)))
    best: dict[str, object] = {"J": math.inf}
    t0 = time.perf_counter()

    def objective(v: np.ndarray) -> float:
        if not (math.log(0.02) < v[0] < math.log(2.0)) or np.any(np.abs(v[1:]) > 40):
            return 1e3
        design = design_from(v)
        gain, zeta = _gain(params, design)
        m = ev.metrics(gain)
        ratios = [m["peak_heave_acc"] / ref["peak_heave_acc"],
                  m["peak_pitch_acc"] / ref["peak_pitch_acc"],
                  m["peak_roll_acc"] / ref["peak_roll_acc"],
                  m["rms_heave_acc_iso"] / ref["rms_heave_acc_iso"]]
        pen = (10 * max(0.0, 0.1 - zeta)
               + 5 * max(0.0, m["tyre_bump"] / ref["tyre_bump"] - 1.1)
               + 5 * max(0.0, m["tyre_iso"] / ref["tyre_iso"] - 1.1)
               + 10 * max(0.0, m["max_stroke"] - 0.07))
        j = float(np.mean(ratios) + pen)
        if j < best["J"]:  # type: ignore[operator]
            best.update(J=j, v=v.copy(), zeta=zeta, metrics=m, ratios=ratios)
            print(f"J {j:.4f}  T {design.horizon:.3f}  Q {design.output_weights[1:4]}  "
                  f"R {design.input_weight:.3g}  zeta {zeta:.3f}  reductions "
                  f"{[round(1 - r, 3) for r in ratios]}", file=sys.stderr, flush=True)
        return j

    starts = [np.log([0.72, 1.1, 0.4, 9e-8, 7e-8]), np.log([0.3, 0.3, 0.3, 2e-6, 4e-9]),
              np.log([0.2, 1.0, 1.0, 1e-4, 1e-9]), np.log([1.5, 1.0, 1.0, 1e-8, 1e-6])]
    for x0 in starts:
        simplex = np.vstack([x0] + [x0 + np.eye(5)[i] * math.log(3.0) for i in range(5)])
        minimize(objective, x0, method="Nelder-Mead",
                 options={"maxfev": args.maxfev, "initial_simplex": simplex,
                          "xatol": 1e-3, "fatol": 1e-4})
    design = design_from(best["v"])  # type: ignore[arg-type]
    out: dict[str, object] = {
        "search_seconds": time.perf_counter() - t0,
        "best": {"horizon": design.horizon, "output_weights": design.output_weights,
                 "input_weight": design.input_weight, "worst_damping": best["zeta"],
                 "objective": best["J"],
                 "linear_reductions_vs_passive": dict(zip(
                     ["peak_heave_acc", "peak_pitch_acc", "peak_roll_acc", "rms_heave_acc_iso"],
                     [1 - r for r in best["ratios"]], strict=True)),  # type: ignore[union-attr]
                 "linear_metrics": best["metrics"], "linear_passive": ref},
    }
    if not args.no_verify:
        # The shipped defaults (the optimum rounded, see ehas.design.rmpc_fullcar) and the
        # optimum itself, through the real simulator.
        out["simulator_check_defaults"] = verify(params, config, FullCarDesign())
        out["simulator_check_optimum"] = verify(params, config, design)
    json.dump(out, sys.stdout, indent=1, default=float)
    print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
