"""Tuning of the baselines (skyhook, LQR, QP-MPC) by the RMPC's criterion, same limits.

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
* QP-MPC (``qp-mpc`` and ``qp-mpc-preview``): the scales of
  :class:`~ehas.design.fullcar.mpc.MPCRideWeights` (pitch and roll acceleration, stroke,
  tyre deflection, force and wheel velocity; heave fixed at 1 m/s²), Nelder–Mead in
  log-scales from the shipped defaults.  The model is the MPC's own: the linear car with
  the identified first-order force lag (:func:`~ehas.design.fullcar.mpc.identify_force_lag`,
  the prediction model of ``qp-mpc`` through EH), discretised exactly at 0.1 ms, driven by
  the same roads; the law is the MPC's unconstrained first move
  (:meth:`~ehas.solvers.qp_mpc.QPMPC.first_move_map`: the discrete LQR of its weights and
  the held-road, or previewed-road, feedforward) computed every 5 ms and held.  The ζ of
  the criterion is that of the MPC's design model (:func:`~ehas.design.fullcar.mpc.
  design_model_modes`), which is this loop's; the EH closed loop's ζ is checked after
  the search (:func:`~ehas.design.fullcar.mpc.closed_loop_modes`).

Usage: ``python benchmarks/tune_baselines.py [--maxfev N] [--only qp-mpc]``; prints JSON
(~2 min for skyhook and LQR; ~6 min per QP-MPC at load average 8–12).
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
import scipy.linalg as sla
from scipy.optimize import minimize, minimize_scalar

sys.path.insert(0, str(Path(__file__).resolve().parent))

import tune_rmpc_paper as paper  # noqa: E402

from ehas.design.fullcar.baselines import LQR, RideWeights, Skyhook  # noqa: E402
from ehas.design.fullcar.mpc import (  # noqa: E402
    MPC_RIDE_WEIGHTS,
    PREVIEW_RIDE_WEIGHTS,
    ForceLag,
    MPCRideWeights,
    build_qp_mpc,
    design_model_modes,
    identify_force_lag,
)
from ehas.models.params import DEFAULT_PRESET, load_preset  # noqa: E402
from ehas.models.plant import Plant  # noqa: E402
from ehas.models.vehicle import FullCar  # noqa: E402
from ehas.solvers.qp_mpc import QPMPC, MPCSettings  # noqa: E402
from ehas.studies import StudyConfig, _force_feedback  # noqa: E402

__all__ = ["static_score", "MPCLawEvaluator", "mpc_weights_from", "mpc_score", "main"]



def static_score(ev: paper.RateEvaluator, ref: dict[str, float], gain: np.ndarray
                 ) -> tuple[float, dict[str, float], dict[str, float], float]:
    """(objective, reductions, metrics, worst ζ) of the static law U = gain · x."""
    dt = paper.base.CONTROL_DT
    kx, ku = gain / dt, -np.eye(4) / dt
    zeta = ev.worst_damping(kx, ku)
    m = ev.rate_metrics(kx, ku)
    j, red = paper.objective(m, ref, zeta)
    return j, red, m, zeta


class MPCLawEvaluator:
    """The exact sampled-data loop of the linear car, with the first-order force lag
    ``lag`` (None: ideal actuators), under the QP-MPC's unconstrained first move, computed
    every ``period`` ticks of 1 ms and held.  The roads, their drive maps and the recorded
    signals are those of ``ev`` (:class:`tune_rmpc_paper.RateEvaluator`)."""

    def __init__(self, ev: paper.RateEvaluator, lag: ForceLag | None, period: int) -> None:
        self.ev, self.lag, self.period = ev, lag, period
        lin = ev.lin
        n = 14 + (4 if lag is not None else 0)
        a = np.zeros((n, n))
        b = np.zeros((n, 4))
        a[:14, :14] = lin.A
        if lag is None:
            b[:14] = lin.B
        else:
            a[:14, 14:] = lin.B
            a[14:, 14:] = -np.eye(4) / lag.time_constant
            b[14:] = lag.gain * np.eye(4) / lag.time_constant
        big = np.zeros((n + 4, n + 4))
        big[:n, :n], big[:n, n:] = a, b
        e = sla.expm(big * paper.base.PLANT_DT)
        ad, bd = e[:n, :n], e[:n, n:]
        sub = paper.base.SUB
        self.phi = np.linalg.matrix_power(ad, sub)
        self.gam = sum(np.linalg.matrix_power(ad, j) @ bd for j in range(sub))
        self.n = n
        # the road enters the body states only, so its map over a tick is the body's
        # (the upper-left block of the exponential is exp(A h)): ev's drive, padded

    def run(self, mpc: QPMPC, scenario: str) -> np.ndarray:
        """Rows [body acc (3), strokes (4), tyre-load ratios (4), forces (4)] per tick."""
        q_now, drive, x0 = self.ev.roads[scenario]
        g, g0 = mpc.first_move_map()
        n_ticks = q_now.shape[0]
        x = np.zeros(self.n)
        x[:14] = x0
        xs = np.empty((n_ticks, 14))
        us = np.empty((n_ticks, 4))
        u = np.zeros(4)
        steps = np.arange(mpc.N + 1) * self.period
        with np.errstate(all="ignore"):
            for k in range(n_ticks):
                if k % self.period == 0:
                    if mpc.settings.preview:  # rear wheels from the road ahead
                        rows = np.repeat(q_now[k][None, :], mpc.N + 1, axis=0)
                        rows[:, 2:] = q_now[np.minimum(k + steps, n_ticks - 1), 2:]
                        road = rows.ravel()
                    else:
                        road = q_now[k]
                    u = g @ np.concatenate([x, road, np.zeros(4)]) + g0
                    u = np.clip(u, -mpc.u_max, mpc.u_max)
                xs[k] = x[:14]
                us[k] = x[14:] if self.lag is not None else u
                x = self.phi @ x + self.gam @ u
                x[:14] += drive[k]
            lin = self.ev.lin
            y = xs @ lin.C.T + us @ lin.D_u.T
            tyre = self.ev.kt * (q_now - xs[:, 3:7]) / self.ev.static
        return np.hstack([y, tyre, us])

    def metrics(self, mpc: QPMPC) -> dict[str, float]:
        """The metrics of :meth:`tune_rmpc_paper.RateEvaluator.rate_metrics`."""
        out: dict[str, float] = {}
        with np.errstate(all="ignore"):
            for scen in paper.BUMPS:
                b = self.run(mpc, scen)
                out[f"{scen}.peak_heave_acc"] = float(np.max(np.abs(b[:, 0])))
                out[f"{scen}.peak_pitch_acc"] = float(np.max(np.abs(b[:, 1])))
                out[f"{scen}.peak_roll_acc"] = float(np.max(np.abs(b[:, 2])))
                out[f"{scen}.unload"] = float(np.max(-b[:, 7:11]))
                out[f"{scen}.stroke"] = float(np.max(np.abs(b[:, 3:7])))
            r = self.run(mpc, "iso-C")
            out["iso.rms_heave_acc"] = float(np.sqrt(np.mean(r[:, 0] ** 2)))
            out["iso.rms_pitch_acc"] = float(np.sqrt(np.mean(r[:, 1] ** 2)))
            out["iso.rms_roll_acc"] = float(np.sqrt(np.mean(r[:, 2] ** 2)))
            out["iso.tyre_rms"] = float(np.max(np.sqrt(np.mean(r[:, 7:11] ** 2, axis=0))))
            out["iso.stroke"] = float(np.max(np.abs(r[:, 3:7])))
            out["max_force"] = float(np.max(np.abs(r[:, 11:])))
        return out


_MPC_KNOBS = ("pitch_acc", "roll_acc", "stroke", "tyre_deflection", "force", "wheel_velocity")


def mpc_weights_from(v: np.ndarray) -> MPCRideWeights:
    """Weights of the log-scales ``v`` of :data:`_MPC_KNOBS` (heave fixed at 1 m/s²)."""
    return MPCRideWeights(heave_acc=1.0, **{k: float(np.exp(x))
                                            for k, x in zip(_MPC_KNOBS, v, strict=True)})


def mpc_score(ev: paper.RateEvaluator, mev: MPCLawEvaluator, ref: dict[str, float],
              params, weights: RideWeights, preview: bool  # noqa: ANN001
              ) -> tuple[float, dict[str, float], dict[str, float], float]:
    """(objective, reductions, metrics, design-model ζ) of the QP-MPC with ``weights``: the
    criterion's objective plus a steep penalty on any bump peak or ISO-C RMS (heave, pitch,
    roll) less than 1 % below passive's (``ref`` holds passive's ISO-C pitch and roll)."""
    mpc = build_qp_mpc(params, weights=weights, force_lag=mev.lag,
                       settings=MPCSettings(preview=preview))
    zeta = design_model_modes(mpc).worst_damping
    m = mev.metrics(mpc)
    j, red = paper.objective(m, ref, zeta)
    # issue #13's floor: better than passive on every bump peak and on ISO-C RMS heave,
    # pitch and roll (a steep penalty on each percent above passive)
    for key in ("bump.peak_heave_acc", "bump.peak_pitch_acc", "bump.peak_roll_acc",
                "iso.rms_heave_acc", "iso.rms_pitch_acc", "iso.rms_roll_acc"):
        j += 3.0 * max(0.0, 100.0 * (m[key] / ref[key] - 1.0) + 1.0)
    return j, red, m, zeta


def _tune_mpc(ev: paper.RateEvaluator, mev: MPCLawEvaluator, ref: dict[str, float],
              params, start: RideWeights, preview: bool, maxfev: int  # noqa: ANN001
              ) -> dict[str, object]:
    best = [math.inf]

    def fun(v: np.ndarray) -> float:
        if np.any(np.abs(v) > 20):
            return 1e3
        try:
            j, red, m, z = mpc_score(ev, mev, ref, params, mpc_weights_from(v), preview)
        except Exception:  # noqa: BLE001 - a failed Riccati solve is a rejected point
            return 1e3
        if j < best[0]:
            best[0] = j
            print(f"J {j:.3f} scales {[float(f'{a:.3g}') for a in np.exp(v)]} zeta {z:.3f} "
                  f"red {[round(x, 1) for x in red.values()]} "
                  f"iso tyre {m['iso.tyre_rms']:.3f}", file=sys.stderr, flush=True)
        return j if math.isfinite(j) else 1e3

    wv = getattr(start, "wheel_velocity", None) or 1.0
    x0 = np.log([start.pitch_acc, start.roll_acc, start.stroke, start.tyre_deflection,
                 start.force, wv])
    k = len(_MPC_KNOBS)
    simplex = np.vstack([x0] + [x0 + np.eye(k)[i] * math.log(2.0) for i in range(k)])
    res = minimize(fun, x0, method="Nelder-Mead",
                   options={"maxfev": maxfev, "initial_simplex": simplex, "xatol": 1e-3,
                            "fatol": 1e-5})
    out: dict[str, object] = {}
    for label, w in (("default", start), ("tuned", mpc_weights_from(res.x))):
        j, red, m, z = mpc_score(ev, mev, ref, params, w, preview)
        out[label] = {"weights": w.__dict__, "objective": j, "reductions": red,
                      "metrics": m, "zeta_design_model": z}
    return out


def _skyhook_gain(params, c: float) -> np.ndarray:  # noqa: ANN001
    car = FullCar(params.vehicle)
    xb = ca.SX.sym("x", 14)
    jac = ca.Function("j", [xb], [ca.jacobian(-c * car.corner_velocities(xb), xb)])
    return np.asarray(jac(np.zeros(14)))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--maxfev", type=int, default=120)
    ap.add_argument("--preset", default=DEFAULT_PRESET)
    ap.add_argument("--only", choices=("baselines", "qp-mpc", "qp-mpc-preview"),
                    default=None, help="tune one family only")
    args = ap.parse_args(argv)
    params = load_preset(args.preset)
    config = StudyConfig(params=params)
    ev = paper.RateEvaluator(params, config)
    ref = ev.rate_metrics(np.zeros((4, 14)), -np.eye(4) / paper.base.CONTROL_DT)
    t0 = time.perf_counter()
    out: dict[str, object] = {"preset": args.preset}
    if args.only in (None, "qp-mpc", "qp-mpc-preview"):
        iso = ev.run_rate(np.zeros((4, 14)), -np.eye(4) / paper.base.CONTROL_DT, "iso-C")
        mpc_ref = {**ref, "iso.rms_pitch_acc": float(np.sqrt(np.mean(iso[:, 1] ** 2))),
                   "iso.rms_roll_acc": float(np.sqrt(np.mean(iso[:, 2] ** 2)))}
        plant = Plant(params, "eh")
        lag = identify_force_lag(params, _force_feedback(config, plant))
        mev = MPCLawEvaluator(ev, lag, int(round(MPCSettings().dt / paper.base.CONTROL_DT)))
        out["force_lag_s"] = lag.time_constant
        for name, start, preview in (("qp-mpc", MPC_RIDE_WEIGHTS, False),
                                     ("qp-mpc-preview", PREVIEW_RIDE_WEIGHTS, True)):
            if args.only in (None, name):
                out[name] = _tune_mpc(ev, mev, mpc_ref, params, start, preview, args.maxfev)
    if args.only not in (None, "baselines"):
        out["search_seconds"] = time.perf_counter() - t0
        out["loadavg"] = os.getloadavg()
        json.dump(out, sys.stdout, indent=1, default=float)
        print()
        return 0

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
