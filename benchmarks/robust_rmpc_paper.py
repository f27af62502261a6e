"""Robust vs nominal force-rate RMPC: the measured trade-off over the FLS adaptation gain.

The robust terms of the shipped ``rmpc`` (default fuzzy settings on the seven channels of
eq. 7) change nothing measurable.  This script measures why and what a stronger law of the
same family buys and costs, through the EH actuators, road unknown to the law:

* ``tracking``: ∫ Σ_i Q_i e_i² dt over the seven channels of eq. 7 (the metric of
  :func:`~ehas.design.fullcar.rmpc_paper.tracking_error`: e_i = y_i, the reference is
  0) with +30 % sprung mass and γ × 0.8 in the plant only (ISO-C 72 km/h, 8 s, seed 0),
  robust against ``rmpc-nominal``; the same on the nominal plant
  (``tracking_nominal_plant``), and per channel from the *measured* outputs (body
  accelerations, strokes);
* the figures the law must keep, on the nominal plant: bump, bump-paper and ISO-C peak /
  RMS reductions against passive, bump tyre unloading over passive's, ISO-C RMS tyre load,
  largest stroke.

The family: the FLS and adaptive law on the three acceleration channels only
(σ-modification with the leak Γσ = ``LEAK_RATE``, no robust tanh term), the adaptation
gain Γ over ``GAINS``; ``worst_zeta`` is the worst closed-loop mode of the robust law with
its adaptive states, linearised at rest on the ideal-force car.  On
those channels φ = P_L e with P_L = Q_i/(2 K) ≈ 2e-4 s, so the default Γ = 0.5 moves the
weights by ~1e-4 m/s³ per s, where the residual is of order 1e3 m/s³: Γ must be ~1e8 before
the FLS output is comparable with the nominal rate command.

Written: ``docs/design/rmpc-paper-robust.csv`` (one row per preset and gain) and
``docs/design/rmpc-paper-robust.png`` (tracking-error reduction against the figures it
costs).  Usage: ``python benchmarks/robust_rmpc_paper.py [--preset NAME ...] [--tuning
NAME]`` (the figures of ``docs/design/rmpc-paper.md`` §3a: the default, the shipped
``force-lag`` tuning; about 10 s per point and preset on 2 loaded cores); prints JSON.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from ehas.design.fullcar.force_fopid import default_force_fopid
from ehas.design.fullcar.force_loop import for_plant, force_block
from ehas.design.fullcar.rmpc import (
    DesignWarning,
    closed_loop_modes,
    default_fuzzy_settings,
)
from ehas.design.fullcar.rmpc_paper import (
    TUNINGS,
    PaperRMPCController,
    paper_design,
    tracking_error,
)
from ehas.models.params import load_preset
from ehas.models.plant import Plant
from ehas.models.road import iso8608_road
from ehas.models.vehicle import FullCar
from ehas.solvers.integrate import SimulationSettings, simulate
from ehas.studies import StudyConfig, run_one

__all__ = ["GAINS", "ACCELERATIONS", "controller", "measure", "main"]

OUT = Path(__file__).resolve().parents[1] / "docs" / "design"
ACCELERATIONS = ("heave_acc", "pitch_acc", "roll_acc")
GAINS = (5e7, 1e8, 1.5e8, 1.75e8, 2e8, 3e8, 4e8, 6e8)
"""Adaptation gains Γ of the family [(m/s³) per unit φ per s]."""
LEAK_RATE = 0.5
"""σ-modification leak Γσ [1/s] of the family's weights: without it every FLS weight that
the basis at rest does not see is a pure integrator, a closed-loop mode at 0 Hz with ζ = 0
(measured: the linearised loop then reports ζ = 0); with it those modes decay at Γσ."""
KEYS = ("peak_heave_acc", "peak_pitch_acc", "peak_roll_acc", "rms_heave_acc")


def controller(params, gain: float | None, tuning: str = "force-lag"):  # noqa: ANN001, ANN201
    """``rmpc-nominal`` (gain None, ``"nominal"``), the shipped ``rmpc`` (gain 0,
    ``"default"``) or the family member of adaptation gain ``gain``, on the design
    ``paper_design(tuning)``."""
    design = paper_design(tuning)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DesignWarning)
        if gain is None:
            return PaperRMPCController(params, robust=False, check_modes=False, design=design)
        if gain == 0:
            return PaperRMPCController(params, robust=True, check_modes=False, design=design)
        fz = dataclasses.replace(default_fuzzy_settings(), weight_gain=gain,
                                 weight_mode="sigma", weight_sigma=LEAK_RATE / gain)
        return PaperRMPCController(params, robust=True, fuzzy=fz, check_modes=False,
                                   channels=ACCELERATIONS, use_robust=False, design=design)


def _iso_run(params, plant_params, ctrl, duration: float = 8.0):  # noqa: ANN001, ANN202
    road = iso8608_road("C", 20.0, duration + 0.01, 1e-4, params.vehicle.wheelbase, seed=0)
    cascade = for_plant(ctrl, Plant(params, "eh"), default_force_fopid(params))
    return simulate(Plant(plant_params, "eh"), cascade, road, SimulationSettings(),
                    duration=duration)


def _per_channel(res, ctrl) -> list[float]:  # noqa: ANN001
    """∫ Q_i y_i² dt of the measured outputs (accelerations, strokes)."""
    meas = np.hstack([res.signals["body_acc"], res.signals["strokes"]])
    q = np.asarray(ctrl.rmpc.law.Q).diagonal()[:7]
    return list(np.sum(meas**2, axis=0) * q * res.meta["control_dt"])


def measure(preset: str, gains: tuple[float | None, ...],
            tuning: str = "force-lag") -> list[dict[str, object]]:
    """One row per gain (None: the nominal law, 0: the shipped default)."""
    params = load_preset(preset)
    pert = params.replace(vehicle={"sprung_mass": 1.3 * params.vehicle.sprung_mass},
                          hydraulics={"gamma": 0.8 * params.hydraulics.gamma})
    config = StudyConfig(params=params)
    ref = {s: run_one("passive", s, config).metrics for s in ("bump", "bump-paper", "iso-C")}
    rows: list[dict[str, object]] = []
    base: dict[str, float] = {}
    for gain in gains:
        ctrl = controller(params, gain, tuning)
        row: dict[str, object] = {"preset": preset,
                                  "law": {None: "nominal", 0: "default"}.get(gain, "fls-acc"),
                                  "gain": 0.0 if gain is None else float(gain)}
        for plant_name, pp in (("mismatch", pert), ("nominal_plant", params)):
            res = _iso_run(params, pp, ctrl)
            te = tracking_error(res, ctrl)
            if gain is None:
                base[plant_name] = te
                base[plant_name + "_ch"] = _per_channel(res, ctrl)  # type: ignore[assignment]
            row[f"tracking_{plant_name}"] = te
            row[f"tracking_reduction_{plant_name}"] = 100.0 * (1.0 - te / base[plant_name])
            if plant_name == "mismatch":
                ch = _per_channel(res, ctrl)
                for name, a, b in zip(("z_acc", "theta_acc", "phi_acc", "d1", "d2", "d3", "d4"),
                                      ch, base["mismatch_ch"], strict=True):  # type: ignore[arg-type]
                    row[f"reduction_{name}"] = 100.0 * (1.0 - a / b)
        for scen in ("bump", "bump-paper", "iso-C"):
            m = run_one("rmpc", scen, config, outer=ctrl).metrics
            for k in KEYS:
                row[f"{scen}.{k}"] = 100.0 * (1.0 - m[k] / ref[scen][k])
            row[f"{scen}.unload_vs_passive"] = (m["max_tyre_unload_ratio"]
                                               / ref[scen]["max_tyre_unload_ratio"])
            row[f"{scen}.tyre_rms"] = m["rms_tyre_load_ratio"]
            row[f"{scen}.stroke"] = m["max_stroke"]
        modes = closed_loop_modes(force_block(ctrl), FullCar(params.vehicle),
                                  sample_time=ctrl.sample_time, warn=False)
        row["worst_zeta"] = float(modes.worst_mode[1]) if modes.stable else 0.0
        row["worst_zeta_hz"] = float(modes.worst_mode[0])
        broken = [name for name, ok in (
            ("bump unloading", row["bump.unload_vs_passive"] <= 1.1),  # type: ignore[operator]
            ("bump-paper unloading",
             row["bump-paper.unload_vs_passive"] <= 1.1),  # type: ignore[operator]
            ("ISO-C tyre load", row["iso-C.tyre_rms"] <= 1 / 3),  # type: ignore[operator]
            ("stroke", max(float(row[f"{s}.stroke"])  # type: ignore[arg-type]
                           for s in ("bump", "bump-paper", "iso-C")) <= 0.08),
            ("zeta", row["worst_zeta"] >= 0.1)) if not ok]  # type: ignore[operator]
        row["broken_limits"] = "; ".join(broken)
        rows.append(row)
        print(f"{preset} {row['law']} {row['gain']:.3g}: "
              f"{row['tracking_reduction_mismatch']:.1f} %", file=sys.stderr, flush=True)
    return rows


def _number(text: str) -> object:
    try:
        return float(text)
    except ValueError:
        return text


def _plot(rows: list[dict[str, object]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = (("bump.peak_heave_acc", "bump peak heave reduction [%]", 32.5),
              ("bump.peak_pitch_acc", "bump peak pitch reduction [%]", 31.8),
              ("iso-C.rms_heave_acc", "ISO-C RMS heave reduction [%]", 30.0),
              ("bump-paper.unload_vs_passive", "bump-paper tyre unloading / passive", 1.1),
              ("iso-C.tyre_rms", "ISO-C RMS tyre load / static", 1 / 3))
    fig, axes = plt.subplots(1, 5, figsize=(18, 3.8))
    for ax, (key, label, target) in zip(axes, panels, strict=True):
        for preset, marker in (("alleyne-hedrick", "o"), ("seed-consistent", "s")):
            sel = [r for r in rows if r["preset"] == preset]
            if not sel:
                continue
            xs = [r["tracking_reduction_mismatch"] for r in sel]
            ys = [r[key] for r in sel]
            ax.plot(xs, ys, marker + "-", label=preset)
            for r, x, y in zip(sel, xs, ys, strict=True):
                if r["law"] == "fls-acc":
                    ax.annotate(f"{r['gain']:.3g}", (x, y), fontsize=6)
        ax.axvline(20.0, color="r", ls=":", lw=1.2, label="target: 20 % lower")
        ax.axhline(target, color="k", ls="--", lw=1, label="target / limit")
        ax.set_xlabel("tracking error, % lower than rmpc-nominal")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle("Robust terms of the force-rate RMPC: FLS on the accelerations, adaptation "
                 "gain Γ (labels); tracking error with +30 % sprung mass and γ × 0.8 in the "
                 "plant; figures on the nominal plant; through the EH actuators", fontsize=9)
    fig.tight_layout()
    fig.savefig(OUT / "rmpc-paper-robust.png", dpi=110)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", nargs="+", default=["alleyne-hedrick", "seed-consistent"])
    ap.add_argument("--tuning", default="force-lag", choices=list(TUNINGS),
                    help="the paper_design tuning (docs/design/rmpc-paper.md §3a: the default)")
    ap.add_argument("--plot-only", action="store_true",
                    help="redraw the PNG from the CSV written by an earlier run")
    args = ap.parse_args(argv)
    if args.plot_only:
        with open(OUT / "rmpc-paper-robust.csv", newline="") as fh:
            _plot([{k: _number(v) for k, v in r.items()} for r in csv.DictReader(fh)])
        return 0
    t0 = time.perf_counter()
    rows: list[dict[str, object]] = []
    for preset in args.preset:
        rows += measure(preset, (None, 0) + GAINS, args.tuning)
    OUT.mkdir(parents=True, exist_ok=True)
    with open(OUT / "rmpc-paper-robust.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    _plot(rows)
    json.dump({"rows": rows, "seconds": time.perf_counter() - t0,
               "loadavg": os.getloadavg()}, sys.stdout, indent=1, default=float)
    print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
