"""Verification of the RMPC designs with the simulator, through the EH actuators.

For each preset (default ``alleyne-hedrick`` and ``seed-consistent``) and each design (the
force-rate design on the paper's outputs, :func:`~ehas.design.fullcar.rmpc_paper.paper_design`
(``paper``: the shipped force-lag tuning; ``paper-ideal-forces``: the ideal-force tuning),
and the displacement design, :func:`~ehas.design.fullcar.rmpc_paper.displacement_design`):
``rmpc`` and ``rmpc-nominal`` on ``bump``, ``bump-paper`` (20 km/h, 3 s) and ISO-C
(72 km/h, 20 s, seed 0), road unknown to the law; reductions against passive, the limits of
``ehas check`` (strokes ≤ 0.08 m, bump tyre unloading ≤ 1.1 × passive, ISO-C RMS tyre
load ≤ 1/3) and the robust-vs-nominal tracking error with +30 % sprung mass and γ × 0.8 in
the plant only (ISO-C 72 km/h, 8 s): ∫ Σ_i Q_i e_i² dt over the channels the robust terms
act on, e evaluated from the measured body state and the delivered forces.

Usage: ``python benchmarks/verify_rmpc_paper.py [--preset NAME ...] [--design NAME ...]``;
prints JSON (about 1 min per preset and design on 2 loaded cores).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings

from ehas.design.fullcar.force_fopid import default_force_fopid
from ehas.design.fullcar.force_loop import for_plant
from ehas.design.fullcar.rmpc import DesignWarning
from ehas.design.fullcar.rmpc_paper import (
    displacement_design,
    paper_design,
    rmpc_controller,
    tracking_error,
)
from ehas.models.params import load_preset
from ehas.models.plant import Plant
from ehas.models.road import iso8608_road
from ehas.solvers.integrate import SimulationSettings, simulate
from ehas.studies import StudyConfig, run_one

__all__ = ["verify", "main"]

KEYS = ("peak_heave_acc", "peak_pitch_acc", "peak_roll_acc")
DESIGNS = {"paper": paper_design, "paper-ideal-forces": lambda: paper_design("ideal-forces"),
           "displacement": displacement_design}


def _mismatch(params, design, duration: float = 8.0) -> dict[str, float]:  # noqa: ANN001
    perturbed = params.replace(vehicle={"sprung_mass": 1.3 * params.vehicle.sprung_mass},
                               hydraulics={"gamma": 0.8 * params.hydraulics.gamma})
    road = iso8608_road("C", 20.0, duration + 0.01, 1e-4, params.vehicle.wheelbase, seed=0)
    out = {}
    for robust in (False, True):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DesignWarning)
            ctrl = rmpc_controller(params, robust=robust, design=design)
        cascade = for_plant(ctrl, Plant(params, "eh"), default_force_fopid(params))
        res = simulate(Plant(perturbed, "eh"), cascade, road, SimulationSettings(),
                       duration=duration)
        out[ctrl.name] = tracking_error(res, ctrl)
    out["reduction_percent"] = 100.0 * (1.0 - out["rmpc"] / out["rmpc-nominal"])
    return out


def verify(preset: str, design_name: str) -> dict[str, object]:
    params = load_preset(preset)
    config = StudyConfig(params=params)
    design = DESIGNS[design_name]()
    rows: dict[str, object] = {}
    for scen in ("bump", "bump-paper", "iso-C"):
        ref = run_one("passive", scen, config).metrics
        rows[f"{scen}.passive"] = {k: ref[k] for k in KEYS + ("rms_heave_acc",
                                                              "max_tyre_unload_ratio",
                                                              "rms_tyre_load_ratio")}
        for robust in (True, False):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DesignWarning)
                ctrl = rmpc_controller(params, robust=robust, design=design)
            m = run_one(ctrl.name, scen, config, outer=ctrl).metrics
            row = {"reduction_percent": {k: 100.0 * (1.0 - m[k] / ref[k]) for k in
                                         KEYS + ("rms_heave_acc",)},
                   "max_stroke": m["max_stroke"],
                   "tyre_unload_vs_passive": m["max_tyre_unload_ratio"]
                   / ref["max_tyre_unload_ratio"],
                   "rms_tyre_load_ratio": m["rms_tyre_load_ratio"],
                   "max_actuator_force": m["max_actuator_force"]}
            limits = {"stroke": m["max_stroke"] <= 0.08}
            if scen.startswith("bump"):
                limits["tyre_unloading"] = row["tyre_unload_vs_passive"] <= 1.1
            else:
                limits["tyre_rms"] = m["rms_tyre_load_ratio"] <= 1.0 / 3.0
            row["limits_ok"] = all(limits.values())
            row["broken_limits"] = [k for k, ok in limits.items() if not ok]
            rows[f"{scen}.{ctrl.name}"] = row
    rows["mismatch_tracking_error"] = _mismatch(params, design)
    modes = rmpc_controller(params, robust=False, design=design).modes
    rows["worst_mode"] = {"hz": modes.worst_mode[0], "zeta": modes.worst_mode[1]}
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", nargs="+", default=["alleyne-hedrick", "seed-consistent"])
    ap.add_argument("--design", nargs="+", default=list(DESIGNS), choices=list(DESIGNS))
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    out: dict[str, object] = {}
    for preset in args.preset:
        for name in args.design:
            out[f"{preset}.{name}"] = verify(preset, name)
            print(f"{preset} {name} done at {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    out["loadavg"] = os.getloadavg()
    json.dump(out, sys.stdout, indent=1, default=float)
    print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
