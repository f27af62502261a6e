"""Tuning of the paper's force-rate RMPC (ehas.design.fullcar.rmpc_paper) on a linear model.

What is tuned: the horizon T, Q = diag(1, q_θ, q_φ, q_df, q_df, q_dr, q_dr, q_U × 4) on the
outputs [z̈, θ̈, φ̈, z_i − z_ui] and the held forces U_i (their weight penalises the predicted
force over the horizon, as R on U does at the force level) and R = r·I on the force rate U̇,
of the force-rate design (:func:`~ehas.design.fullcar.rmpc_paper.paper_design`).

How: with ideal actuators, the small-angle car and p = 0 (road unknown) the law is linear,
U̇ = K_x x + K_U U, and its force integrator U⁺ = U + Δt U̇ (applied over the next period) is
exact, so the closed loop is simulated exactly as a linear sampled-data system on the model of
``benchmarks/tune_rmpc_defaults.py`` (the plant discretised exactly at the simulator's 0.1 ms,
the law at 1 kHz; that model equals the simulator to 1e-10, ``tests/test_tuning_model.py``).
The roads: ``bump`` and ``bump-paper`` at 20 km/h (3 s) and ISO-C at 72 km/h (20 s, seed 0).

Objective (one criterion, the same as the baselines' in ``benchmarks/tune_baselines.py``):
3 × the sum of the relative shortfalls ``max(0, target − reduction)/target`` of the
reductions against passive (bump and bump-paper peak heave, pitch and roll: 32.5, 31.8,
45.4 %; ISO-C RMS heave: 30 %), minus 0.01 × their mean in %.  Constraints (steep penalties,
the limits of ``ehas check`` less a margin): every sampled closed-loop mode ζ ≥ 0.105,
bump and bump-paper tyre unloading ≤ 1.06 × passive's, ISO-C RMS tyre load ≤ 0.31 of
static, strokes ≤ 0.07 m.  Nelder–Mead in log-parameters from a few starts.

``--force-lag TAU GAIN`` (repeatable) tunes through a first-order force-loop model instead
of ideal forces (:class:`LagRateEvaluator`, ``docs/design/rmpc-paper.md`` §3b), starting
first from the ideal-force design.  The shipped default (``paper_design()``, tuning
``"force-lag"``) is the result of ``--maxfev 120 --force-lag 0.00291 1.015 --force-lag
0.00051 0.977``; ``paper_design("ideal-forces")`` that of the default arguments.

Usage: ``python benchmarks/tune_rmpc_paper.py [--maxfev N] [--force-lag TAU GAIN]``;
prints JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import scipy.linalg as sla
from scipy.optimize import minimize

sys.path.insert(0, str(Path(__file__).resolve().parent))

import tune_rmpc_defaults as base  # noqa: E402

from ehas.design.fullcar.rmpc import DesignWarning, FullCarDesign  # noqa: E402
from ehas.design.fullcar.rmpc_paper import paper_design, rmpc_paper  # noqa: E402
from ehas.models.params import DEFAULT_PRESET, SuspensionParams, load_preset  # noqa: E402
from ehas.studies import StudyConfig, make_road  # noqa: E402

__all__ = ["RateEvaluator", "LagRateEvaluator", "TARGETS", "law_gains", "design_from", "main"]

TARGETS = (32.5, 31.8, 45.4, 30.0)
"""Reductions against passive [%]: the paper's bump peaks (heave, pitch, roll) and 30 % RMS
heave on ISO-C at 72 km/h (issue targets)."""

MIN_DAMPING = 0.105
TYRE_RATIO_LIMIT = 1.06
STROKE_LIMIT = 0.07
ISO_TYRE_RMS_LIMIT = 0.31
BUMPS = ("bump", "bump-paper")
T_MIN = 3e-3
"""Shortest horizon searched [s]: the acceleration channels' error pole 3/(2T) stays below
half the controller rate's Euler limit 2/Δt."""


class RateEvaluator(base.LinearEvaluator):
    """The exact sampled-data closed loop of the car and a linear force-rate law."""

    def __init__(self, params: SuspensionParams, config: StudyConfig) -> None:
        super().__init__(params, config)
        # bump-paper as well (the parent builds bump and iso-C)
        scen, dur = "bump-paper", config.bump_duration
        road = make_road(scen, params, speed_kmh=config.bump_speed_kmh, duration=dur + 0.01,
                         seed=config.seed, dt=base.PLANT_DT)
        n_ticks = int(math.floor(dur / base.CONTROL_DT + 1e-9))
        mid = (np.arange(n_ticks * base.SUB) + 0.5) * base.PLANT_DT
        grid = np.asarray(road.at(mid)).reshape(n_ticks, base.SUB, 4)
        drive = sum(grid[:, j, :] @ self.road_maps[j].T for j in range(base.SUB))
        lin = self.lin
        x0 = -np.linalg.solve(lin.A, lin.E @ np.asarray(road.at(np.array([0.0]))).ravel())
        ticks = np.asarray(road.at(np.arange(n_ticks) * base.CONTROL_DT)).reshape(n_ticks, 4)
        self.roads[scen] = (ticks, drive, x0)

    def closed_loop(self, kx: np.ndarray, ku: np.ndarray) -> np.ndarray:
        """Tick map of [x (14); U (4)]: U⁺ = U + Δt(K_x x + K_U U), x⁺ = Φx + ΓU⁺ + road."""
        dt = base.CONTROL_DT
        au = np.eye(4) + dt * ku
        top = np.hstack([self.phi + self.gam @ (dt * kx), self.gam @ au])
        bot = np.hstack([dt * kx, au])
        return np.vstack([top, bot])

    def run_rate(self, kx: np.ndarray, ku: np.ndarray, scenario: str) -> np.ndarray:
        """Rows [body acc (3), strokes (4), tyre-load ratios (4), forces (4)] per tick."""
        q_now, drive, x0 = self.roads[scenario]
        big = self.closed_loop(kx, ku)
        s = np.concatenate([x0, np.zeros(4)])
        n = q_now.shape[0]
        xs = np.empty((n, 14))
        us = np.empty((n, 4))
        dt = base.CONTROL_DT
        with np.errstate(all="ignore"):
            for k in range(n):
                xs[k] = s[:14]
                us[k] = s[14:] + dt * (kx @ s[:14] + ku @ s[14:])  # the force applied now
                s = big @ s
                s[:14] += drive[k]
            y = xs @ self.lin.C.T + us @ self.lin.D_u.T
            tyre = self.kt * (q_now - xs[:, 3:7]) / self.static
        return np.hstack([y, tyre, us])

    def rate_metrics(self, kx: np.ndarray, ku: np.ndarray) -> dict[str, float]:
        out: dict[str, float] = {}
        with np.errstate(all="ignore"):
            for scen in BUMPS:
                b = self.run_rate(kx, ku, scen)
                out[f"{scen}.peak_heave_acc"] = float(np.max(np.abs(b[:, 0])))
                out[f"{scen}.peak_pitch_acc"] = float(np.max(np.abs(b[:, 1])))
                out[f"{scen}.peak_roll_acc"] = float(np.max(np.abs(b[:, 2])))
                out[f"{scen}.unload"] = float(np.max(-b[:, 7:11]))
                out[f"{scen}.stroke"] = float(np.max(np.abs(b[:, 3:7])))
            r = self.run_rate(kx, ku, "iso-C")
            out["iso.rms_heave_acc"] = float(np.sqrt(np.mean(r[:, 0] ** 2)))
            out["iso.tyre_rms"] = float(np.max(np.sqrt(np.mean(r[:, 7:11] ** 2, axis=0))))
            out["iso.stroke"] = float(np.max(np.abs(r[:, 3:7])))
            out["max_force"] = float(np.max(np.abs(r[:, 11:])))
        return out

    def worst_damping(self, kx: np.ndarray, ku: np.ndarray) -> float:
        z = np.linalg.eigvals(self.closed_loop(kx, ku)).astype(complex)
        lam = (np.log(np.maximum(np.abs(z), 1e-300)) + 1j * np.angle(z)) / base.CONTROL_DT
        mag = np.abs(lam)
        return float(np.min(np.where(mag < 1e-12, 0.0, -lam.real / np.maximum(mag, 1e-300))))


class LagRateEvaluator(RateEvaluator):
    """:class:`RateEvaluator` with the force delivered through a first-order lag.

    The plant's force F follows ``Ḟ = (g U_d − F)/τ`` (the force-loop model of
    :func:`~ehas.design.fullcar.mpc.identify_force_lag`), discretised exactly with the car at
    the plant step; the law's demand is its integrated force U⁺ (``lead=None``) or
    ``(U + lead·U̇)/g`` (:class:`~ehas.design.fullcar.rmpc_paper.ForceLead`).  State per
    tick ``[x (14); F (4); U (4)]``; the outputs use the delivered F.
    """

    def __init__(self, params: SuspensionParams, config: StudyConfig, tau: float,
                 gain: float = 1.0, lead: float | None = None) -> None:
        super().__init__(params, config)
        lin = self.lin
        n = 14
        big = np.zeros((n + 12, n + 12))
        big[:n, :n], big[:n, n:n + 4], big[:n, n + 8:] = lin.A, lin.B, lin.E
        big[n:n + 4, n:n + 4] = -np.eye(4) / tau
        big[n:n + 4, n + 4:n + 8] = gain * np.eye(4) / tau
        e = sla.expm(big * base.PLANT_DT)
        ad, bd, ed = e[:n + 4, :n + 4], e[:n + 4, n + 4:n + 8], e[:n + 4, n + 8:]
        sub = base.SUB
        self.phi_f = np.linalg.matrix_power(ad, sub)
        self.gam_f = sum(np.linalg.matrix_power(ad, j) @ bd for j in range(sub))
        maps = [np.linalg.matrix_power(ad, sub - 1 - j) @ ed for j in range(sub)]
        self.lead, self.gain = lead, gain
        # the road drive of the 18-state plant, per scenario (x rows as the parent's)
        self.drive_f = {}
        for scen, (ticks, _, _x0) in self.roads.items():
            n_ticks = ticks.shape[0]
            road = make_road(scen, params, speed_kmh=(config.iso_speed_kmh if scen == "iso-C"
                                                      else config.bump_speed_kmh),
                             duration=(config.iso_duration if scen == "iso-C"
                                       else config.bump_duration) + 0.01,
                             seed=config.seed, dt=base.PLANT_DT)
            mid = (np.arange(n_ticks * sub) + 0.5) * base.PLANT_DT
            grid = np.asarray(road.at(mid)).reshape(n_ticks, sub, 4)
            self.drive_f[scen] = sum(grid[:, j, :] @ maps[j].T for j in range(sub))

    def closed_loop(self, kx: np.ndarray, ku: np.ndarray) -> np.ndarray:
        """Tick map of [x (14); F (4); U (4)]."""
        dt = base.CONTROL_DT
        au = np.eye(4) + dt * ku
        # demand d = D_x x + D_U U
        if self.lead is None:
            dx, du = dt * kx, au
        else:
            dx, du = self.lead * kx / self.gain, (np.eye(4) + self.lead * ku) / self.gain
        top = np.hstack([self.phi_f, self.gam_f @ du])
        top[:, :14] += self.gam_f @ dx
        bot = np.hstack([dt * kx, np.zeros((4, 4)), au])
        return np.vstack([top, bot])

    def run_rate(self, kx: np.ndarray, ku: np.ndarray, scenario: str) -> np.ndarray:
        """Rows [body acc (3), strokes (4), tyre-load ratios (4), delivered F (4)]."""
        q_now, _, x0 = self.roads[scenario]
        drive = self.drive_f[scenario]
        big = self.closed_loop(kx, ku)
        s = np.concatenate([x0, np.zeros(8)])
        n = q_now.shape[0]
        xs = np.empty((n, 18))
        with np.errstate(all="ignore"):
            for k in range(n):
                xs[k] = s[:18]
                s = big @ s
                s[:18] += drive[k]
            y = xs[:, :14] @ self.lin.C.T + xs[:, 14:18] @ self.lin.D_u.T
            tyre = self.kt * (q_now - xs[:, 3:7]) / self.static
        return np.hstack([y, tyre, xs[:, 14:18]])


def law_gains(params: SuspensionParams, design: FullCarDesign) -> tuple[np.ndarray, np.ndarray]:
    """(K_x 4×14, K_U 4×4) of the linearised force-rate law at rest, road unknown."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DesignWarning)
        law = rmpc_paper(params, design, check_modes=False).law
    xe = ca.SX.sym("xe", 18)
    jac = ca.Function("k", [xe], [ca.jacobian(law.law_unsaturated(xe, ca.DM.zeros(law.n_w),
                                                                  ca.DM.zeros(4)), xe)])
    k = np.asarray(jac(np.zeros(18)))
    return k[:, :14], k[:, 14:]


def design_from(v: np.ndarray, control_order: int = 1) -> FullCarDesign:
    """Design of [ln T, ln q_θ, ln q_φ, ln q_df, ln q_dr, ln q_U, ln r] and control order."""
    t, qt, qp, qf, qr, qu, r = (float(np.exp(a)) for a in v)
    return paper_design(horizon=t, output_weights=(1.0, qt, qp, qf, qf, qr, qr) + (qu,) * 4,
                        input_weight=r, control_order=control_order)


def reductions(m: dict[str, float], ref: dict[str, float]) -> dict[str, float]:
    """Reductions [%] against passive."""
    out = {}
    for scen in BUMPS:
        for k in ("peak_heave_acc", "peak_pitch_acc", "peak_roll_acc"):
            out[f"{scen}.{k}"] = 100.0 * (1.0 - m[f"{scen}.{k}"] / ref[f"{scen}.{k}"])
    out["iso.rms_heave_acc"] = 100.0 * (1.0 - m["iso.rms_heave_acc"] / ref["iso.rms_heave_acc"])
    return out


def objective(m: dict[str, float], ref: dict[str, float], zeta: float) -> tuple[float, dict]:
    red = reductions(m, ref)
    short = 0.0
    for scen in BUMPS:
        for t, k in zip(TARGETS[:3], ("peak_heave_acc", "peak_pitch_acc", "peak_roll_acc"),
                        strict=True):
            short += max(0.0, t - red[f"{scen}.{k}"]) / t
    short += max(0.0, TARGETS[3] - red["iso.rms_heave_acc"]) / TARGETS[3]
    j = 3.0 * short - 0.01 * float(np.mean(list(red.values())))
    pen = 300 * max(0.0, MIN_DAMPING - zeta) + 300 * max(0.0, m["iso.tyre_rms"]
                                                         - ISO_TYRE_RMS_LIMIT)
    for scen in BUMPS:
        pen += 300 * max(0.0, m[f"{scen}.unload"] / ref[f"{scen}.unload"] - TYRE_RATIO_LIMIT)
        pen += 100 * max(0.0, m[f"{scen}.stroke"] - STROKE_LIMIT)
    pen += 100 * max(0.0, m["iso.stroke"] - STROKE_LIMIT)
    return j + pen, red


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--maxfev", type=int, default=150, help="evaluations per start")
    ap.add_argument("--preset", default=DEFAULT_PRESET)
    ap.add_argument("--control-order", type=int, default=1,
                    help="r (0: the rate held over the horizon; 1 and 2 measured better)")
    ap.add_argument("--force-lag", nargs=2, type=float, metavar=("TAU", "GAIN"),
                    action="append",
                    help="tune through a first-order force loop (τ [s], gain): "
                    "LagRateEvaluator; the passive reference stays the ideal car's; given "
                    "more than once, the objective is the sum over the loops (the JSON metrics are "
                    "the last loop's)")
    ap.add_argument("--lead", type=float, default=None,
                    help="with --force-lag: demand (U + lead·U̇)/g [s] (default U⁺)")
    args = ap.parse_args(argv)
    params = load_preset(args.preset)
    config = StudyConfig(params=params)
    ref = RateEvaluator(params, config).rate_metrics(np.zeros((4, 14)), -1e3 * np.eye(4))
    # (U decays to 0 in ~1 ms: the passive car)
    evs = ([RateEvaluator(params, config)] if args.force_lag is None else
           [LagRateEvaluator(params, config, tau, g, args.lead) for tau, g in args.force_lag])
    best: dict[str, object] = {"J": math.inf}
    t0 = time.perf_counter()

    def fun(v: np.ndarray) -> float:
        if np.any(np.abs(v) > 45) or not (math.log(T_MIN) < v[0] < math.log(0.2)):
            return 1e3
        kx, ku = law_gains(params, design_from(v, args.control_order))
        j = 0.0
        for ev in evs:
            zeta = ev.worst_damping(kx, ku)
            m = ev.rate_metrics(kx, ku)
            if not all(math.isfinite(x) for x in m.values()) or not math.isfinite(zeta):
                return 1e3
            j_ev, red = objective(m, ref, zeta)
            j += j_ev
        if j < best["J"]:  # type: ignore[operator]
            best.update(J=j, v=v.copy(), zeta=zeta, metrics=m, reductions=red)
            print(f"J {j:.4f} v {[float(f'{a:.3g}') for a in np.exp(v)]} zeta {zeta:.3f} "
                  f"red {[round(x, 1) for x in red.values()]} "
                  f"unl {m['bump.unload'] / ref['bump.unload']:.3f}/"
                  f"{m['bump-paper.unload'] / ref['bump-paper.unload']:.3f} "
                  f"iso {m['iso.tyre_rms']:.3f}", file=sys.stderr, flush=True)
        return j

    # Starts: the acceleration design of the force level carried over (T 9.3 ms, its Q;
    # q_U near its R), at T 5 ms, and with a larger force weight (better damped, less
    # isolation).  Nelder-Mead is local; the constraints cut the landscape up.
    starts = [np.log([0.005, 0.555, 0.164, 1.49e4, 4.05e4, 1.3e-6, 1e-14]),
              np.log([0.0093, 0.555, 0.164, 1.49e4, 4.05e4, 1.3e-6, 1e-14]),
              np.log([0.005, 0.555, 0.164, 1.49e4, 4.05e4, 2.5e-6, 1e-14])]
    if args.force_lag is not None:  # from the ideal-force design first
        d0 = paper_design("ideal-forces")
        w = d0.output_weights
        starts.insert(0, np.log([d0.horizon, w[1], w[2], w[3], w[5], w[7],
                                 d0.input_weight]))
    for x0 in starts:
        simplex = np.vstack([x0] + [x0 + np.eye(7)[i] * math.log(4.0) for i in range(7)])
        minimize(fun, x0, method="Nelder-Mead",
                 options={"maxfev": args.maxfev, "initial_simplex": simplex, "xatol": 1e-3,
                          "fatol": 1e-5})
    d = design_from(best["v"], args.control_order)  # type: ignore[arg-type]
    out = {"preset": args.preset, "control_order": args.control_order,
           "force_lag": args.force_lag, "lead": args.lead,
           "search_seconds": time.perf_counter() - t0,
           "loadavg": os.getloadavg(),
           "best": {"horizon": d.horizon, "output_weights": d.output_weights,
                    "input_weight": d.input_weight, "objective": best["J"],
                    "worst_damping": best["zeta"], "linear_reductions": best["reductions"],
                    "linear_metrics": best["metrics"], "linear_passive": ref}}
    json.dump(out, sys.stdout, indent=1, default=float)
    print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
