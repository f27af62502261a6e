"""The documented tuning run of the full-car RMPC defaults (ehas.design.fullcar.rmpc).

What is tuned: the horizon T, the output weights
Q = diag(1, q_θ, q_φ, q_df, q_df, q_dr, q_dr) (heave weight fixed at 1: only ratios matter
besides R; one weight for the two front and one for the two rear deflections) and the input
weight R = r·I of the force-level design with outputs z, θ, φ and the four deflections
(all of relative degree 2).

How: with ideal actuators, the small-angle car and p = 0 (road unknown) the law is linear and
the force never reaches the saturation, so the closed loop is simulated exactly as a linear
sampled-data system: the plant discretised exactly (matrix exponential) at the simulator's
0.1 ms step with the road held at the midpoint of each step, the law sampled and held at
1 kHz, as in :func:`ehas.solvers.integrate.simulate`.  The roads are those of
:func:`ehas.studies.make_road`: the bump at 20 km/h (3 s) and ISO-C at 72 km/h (20 s,
seed 0).

Objective: the distance to the seed paper's bump figures and to the ISO-C goal, i.e. 3 × the
sum of the relative shortfalls ``max(0, target − reduction)/target`` of the four reductions
against passive (peak heave, pitch and roll accelerations on the bump: 32.5, 31.8, 45.4 %;
RMS heave acceleration on ISO-C: 25 %), minus 0.01 × their mean in % (a tie-break towards
larger reductions).  Constraints, as steep penalties, each a limit of ``ehas check`` less a
margin: every closed-loop mode (continuous and sampled) with ζ ≥ 0.105 (check: 0.1); on the
bump the largest tyre unloading −F_dyn/F_static ≤ 1.06 × passive's (check: 1.1 ×, on the
robust law through the EH actuators, which add ~2 % to the nominal law with ideal
actuators that this search simulates); on ISO-C the RMS dynamic tyre load ≤ 0.31 of the static
load at every wheel (check: 1/3); stroke ≤ 0.07 m on both roads (check: 0.08 m).  The
robust-stability margin of the check (``lmi.robust_margin``, ~40 s) is too slow for the
search; :func:`verify` reports it for the shipped defaults.
Nelder–Mead in log-parameters from five starts.

The shipped defaults (the optimum, rounded) are then checked with the real simulator
(:func:`verify`, through :func:`ehas.studies.run_one`) on the ideal and EH plants of the
default parameter set (the EH runs use the study's default force loop), for
``rmpc-nominal`` and ``rmpc``, together with the closed-loop modes of the design
(:func:`~ehas.design.fullcar.rmpc.closed_loop_modes`) and the ``lmi.robust_margin`` check.

Usage: ``python benchmarks/tune_rmpc_defaults.py [--maxfev N] [--no-verify]``; prints JSON
(progress on stderr).  About 2 min of search (five starts) and 2 min of verification on 2
cores.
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

from ehas.design.fullcar.rmpc import (
    DEFAULT_OUTPUTS,
    DesignWarning,
    FullCarDesign,
    RMPCController,
    closed_loop_modes,
    rmpc_fullcar,
)
from ehas.models.params import DEFAULT_PRESET, SuspensionParams, load_preset
from ehas.models.vehicle import FullCar
from ehas.studies import StudyConfig, make_road, run_one

__all__ = ["LinearEvaluator", "TARGETS", "design_from", "objective_terms",
           "verify", "main"]

PLANT_DT = 1e-4
CONTROL_DT = 1e-3
SUB = int(round(CONTROL_DT / PLANT_DT))

TARGETS = (32.5, 31.8, 45.4, 25.0)
"""Reductions against passive [%] aimed at: the seed paper's bump peaks (heave, pitch, roll)
and 25 % RMS heave acceleration on ISO-C at 72 km/h."""

MIN_DAMPING = 0.105
TYRE_RATIO_LIMIT = 1.06
STROKE_LIMIT = 0.07
HORIZON_RANGE = (0.05, 10.0)
ISO_TYRE_RMS_LIMIT = 0.31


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
            # the tyre load is measured at the tick time, as the simulator records it (the
            # road at the first sub-step's midpoint differs by up to ~0.03 of the static
            # load on ISO-C: the OU road is rough on the 0.05 ms scale)
            ticks = np.asarray(road.at(np.arange(n_ticks) * CONTROL_DT)).reshape(n_ticks, 4)
            self.roads[scen] = (ticks, drive, x0)

    def run(self, gain: np.ndarray, scenario: str) -> np.ndarray:
        """Rows [body acc (3), strokes (4), tyre-load ratios (4), forces (4)] per tick."""
        q_now, drive, x0 = self.roads[scenario]
        acl = self.phi + self.gam @ gain
        x = x0.copy()
        xs = np.empty((q_now.shape[0], 14))
        with np.errstate(all="ignore"):  # an unstable candidate overflows; J rejects it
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
        with np.errstate(all="ignore"):
            return {
                "peak_heave_acc": float(np.max(np.abs(b[:, 0]))),
                "peak_pitch_acc": float(np.max(np.abs(b[:, 1]))),
                "peak_roll_acc": float(np.max(np.abs(b[:, 2]))),
                "max_stroke": float(max(np.max(np.abs(b[:, 3:7])), np.max(np.abs(r[:, 3:7])))),
                "unload_bump": float(np.max(-b[:, 7:11])),
                "tyre_rms_iso": float(np.max(np.sqrt(np.mean(r[:, 7:11] ** 2, axis=0)))),
                "rms_heave_acc_iso": float(np.sqrt(np.mean(r[:, 0] ** 2))),
                "max_force": float(max(np.max(np.abs(b[:, 11:])), np.max(np.abs(r[:, 11:]))))}


def design_from(v: np.ndarray) -> FullCarDesign:
    """Design of the log-parameter vector [ln T, ln q_θ, ln q_φ, ln q_df, ln q_dr, ln r]."""
    t, qt, qp, qf, qr, r = (float(np.exp(a)) for a in v)
    return FullCarDesign(outputs=DEFAULT_OUTPUTS, horizon=t,
                         output_weights=(1.0, qt, qp, qf, qf, qr, qr), input_weight=r)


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


def objective_terms(m: dict[str, float], ref: dict[str, float]) -> tuple[list[float], float]:
    """Reductions [%] against passive (bump heave, pitch, roll peaks; ISO-C RMS heave) and the
    target part of the objective (3 × the sum of relative shortfalls, minus 0.01 × the mean
    reduction in %)."""
    red = [100.0 * (1.0 - m[k] / ref[k]) for k in
           ("peak_heave_acc", "peak_pitch_acc", "peak_roll_acc", "rms_heave_acc_iso")]
    short = sum(max(0.0, t - r) / t for t, r in zip(TARGETS, red, strict=True))
    return red, 3.0 * short - 0.01 * float(np.mean(red))


def verify(params: SuspensionParams, config: StudyConfig, design: FullCarDesign
           ) -> dict[str, object]:
    """Metrics of a design with the real simulator, ideal and EH plants, bump and ISO-C.

    The EH runs use the study's force loop (``config.force_loop``; default FOPID).
    Percentages are reductions against passive (positive is better).
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DesignWarning)
        fc = rmpc_fullcar(params, design, sample_time=config.control_dt)
    worst_f, worst_z = fc.modes.worst_mode
    from ehas.checks import CheckConfig, robust_margin_check

    lmi = robust_margin_check(CheckConfig(config, design))
    results: dict[str, object] = {
        "lmi_robust_margin": {"scale": lmi.figure, "passed": lmi.passed,
                              "detail": lmi.detail},
        "force_loop": config.force_loop,
        "modes": {"worst_damping": fc.modes.worst_damping, "worst_mode_hz": worst_f,
                  "worst_mode_zeta": worst_z, "error_damping": fc.error_damping}}
    keys = ("peak_heave_acc", "peak_pitch_acc", "peak_roll_acc", "rms_heave_acc")
    for scen in ("bump", "iso-C"):
        ref = run_one("passive", scen, config).metrics
        ref_ideal = run_one("passive@ideal", scen, config).metrics
        rows: dict[str, object] = {"passive": ref, "passive@ideal": ref_ideal}
        for suffix in ("@ideal", ""):
            base = ref_ideal if suffix else ref
            for robust in (False, True):
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", DesignWarning)
                    ctrl = RMPCController(params, robust=robust, design=design,
                                          sample_time=config.control_dt)
                run = run_one(f"{ctrl.name}{suffix}", scen, config, outer=ctrl)
                m = dict(run.metrics)
                m["reduction_percent"] = {k: 100.0 * (1.0 - m[k] / base[k]) for k in keys}
                m["tyre_load_vs_passive"] = (m["max_tyre_load_ratio"]
                                             / base["max_tyre_load_ratio"])
                rows[f"{ctrl.name}{suffix}"] = m
        results[scen] = rows
    return results


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--maxfev", type=int, default=200, help="evaluations per start")
    ap.add_argument("--no-verify", action="store_true", help="skip the simulator check")
    args = ap.parse_args(argv)
    params = load_preset(DEFAULT_PRESET)  # the seed car; the search uses its vehicle only
    config = StudyConfig(params=params)
    ev = LinearEvaluator(params, config)
    ref = ev.metrics(np.zeros((4, 14)))
    best: dict[str, object] = {"J": math.inf}
    t0 = time.perf_counter()
    lo, hi = (math.log(h) for h in HORIZON_RANGE)

    def objective(v: np.ndarray) -> float:
        if not (lo < v[0] < hi) or np.any(np.abs(v[1:]) > 40):
            return 1e3
        design = design_from(v)
        gain, zeta = _gain(params, design)
        m = ev.metrics(gain)
        if not all(math.isfinite(val) for val in m.values()) or not math.isfinite(zeta):
            return 1e3
        red, j_target = objective_terms(m, ref)
        pen = (300 * max(0.0, MIN_DAMPING - zeta)
               + 300 * max(0.0, m["unload_bump"] / ref["unload_bump"] - TYRE_RATIO_LIMIT)
               + 300 * max(0.0, m["tyre_rms_iso"] - ISO_TYRE_RMS_LIMIT)
               + 100 * max(0.0, m["max_stroke"] - STROKE_LIMIT))
        j = float(j_target + pen)
        if j < best["J"]:  # type: ignore[operator]
            best.update(J=j, v=v.copy(), zeta=zeta, metrics=m, reductions=red)
            print(f"J {j:.4f}  T {design.horizon:.3f}  Q {design.output_weights[1:]}  "
                  f"R {design.input_weight:.3g}  zeta {zeta:.3f}  reductions "
                  f"{[round(r, 1) for r in red]}  "
                  f"unload x{m['unload_bump'] / ref['unload_bump']:.3f} "
                  f"iso rms {m['tyre_rms_iso']:.3f}",
                  file=sys.stderr, flush=True)
        return j

    # Starts: the defaults of the tuning without the random-road tyre-load constraint, the
    # best point of the exploratory runs that led to those, a short-horizon point with
    # strong deflection weights, and the optimum with the bump limit at 1.07 (as it is and
    # with a larger R).  Nelder-Mead is local and the landscape has several basins (the
    # constraints cut it up), so the starts matter.
    starts = [np.log([2.78, 0.63, 0.075, 1.9e-5, 8.6e-8, 5.5e-6]),  # the previous defaults
              np.log([2.65, 0.473, 0.0904, 2.2e-5, 2.5e-7, 4.3e-6]),
              np.log([1.2, 0.1, 0.1, 1.6e-5, 1.6e-5, 1.5e-7]),
              np.log([4.45, 0.42, 0.0087, 9.3e-5, 3.4e-6, 3.7e-5]),  # optimum at 1.07
              np.log([4.45, 0.42, 0.0087, 9.3e-5, 3.4e-6, 5.0e-5])]
    for x0 in starts:
        simplex = np.vstack([x0] + [x0 + np.eye(6)[i] * math.log(3.0) for i in range(6)])
        minimize(objective, x0, method="Nelder-Mead",
                 options={"maxfev": args.maxfev, "initial_simplex": simplex,
                          "xatol": 1e-3, "fatol": 1e-5})
    design = design_from(best["v"])  # type: ignore[arg-type]
    out: dict[str, object] = {
        "search_seconds": time.perf_counter() - t0,
        "best": {"horizon": design.horizon, "output_weights": design.output_weights,
                 "input_weight": design.input_weight, "worst_damping": best["zeta"],
                 "objective": best["J"],
                 "linear_reductions_vs_passive": dict(zip(
                     ["peak_heave_acc", "peak_pitch_acc", "peak_roll_acc", "rms_heave_acc_iso"],
                     best["reductions"], strict=True)),  # type: ignore[arg-type]
                 "linear_metrics": best["metrics"], "linear_passive": ref},
    }
    if not args.no_verify:
        # The shipped defaults (the optimum rounded, see ehas.design.fullcar.rmpc), through
        # the real simulator.
        out["simulator_check_defaults"] = verify(params, config, FullCarDesign())
    json.dump(out, sys.stdout, indent=1, default=float)
    print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
