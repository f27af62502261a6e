"""The force-rate RMPC handed to the EH force loop with a lead for its lag (issue #12).

The dynamic extension's rate U̇ is realised by the force loop.  If the loop is
``Ḟ = (g U_d − F)/τ``, the demand ``U_d = (F + τ U̇)/g`` delivers the law's rate
(:class:`~ehas.design.fullcar.rmpc_paper.ForceLead`).  τ and g are identified by
:func:`~ehas.design.fullcar.mpc.identify_force_lag` at the law's rate (1 kHz); the
variants:

* ``period`` (shipped): the law demands its integrated force U + Δt U̇;
* ``lead-model``: F = the law's own integrated force, lead τ;
* ``lead-model-zoh``: the same with the lead Δt/(1 − a) of the identified discrete pole a
  (the demand puts the one-step model's force on U + Δt U̇);
* ``lead-measured``: F = the measured cylinder forces (the rate decided from them too);
* ``lead-model-x2``: lead 2τ (the loop is not first order at 1 kHz: a bracket);
* ``ideal-actuators``: ``period`` on ideal actuators (the bound any lag compensation can
  approach; no EH modes);
* ``--leads MS ...``: extra ``lead-model`` runs with the given lead times [ms];
* ``lag-design`` (variant c): the lag in the design model itself, the extended car's force
  state following ``Ḟ = (g U_d − F)/τ`` with the demand U_d as the Lie design's input
  (:func:`lag_system`, the dynamic extension's rate replaced by ``(g U_d − F)/τ`` in CasADi,
  no hand derivative), R scaled by (g/τ)² so that it weights the same rate; the law's force
  state is the exact one-step lag ``F⁺ = a F + b U_d``.  Nominal law (the FLS and robust
  terms of the shipped design change the figures by 0.0 %, docs/design/rmpc-paper.md §3).

For each preset (``alleyne-hedrick``, ``seed-consistent``) and variant: ``rmpc`` through
EH, road unknown, on ``bump``, ``bump-paper`` (20 km/h, 3 s) and ISO-C (72 km/h, 20 s,
seed 0): peak reductions against passive, ISO-C RMS heave reduction and RMS tyre load,
bump unloading against passive, strokes, the RMS of the delivered force minus the law's
force state (how well the force loop realises the law's rate), and the worst ζ of the
linearised EH loop (as ``ehas check``'s ``internal_dynamics.eh`` row: EH plant, force
loop, nominal law).

Usage: ``python benchmarks/aware_rmpc_paper.py [--preset NAME ...] [--variant NAME ...]
[--tuning NAME] [--design-json FILE]`` (the variants' figures of
``docs/design/rmpc-paper.md`` §3b: ``--tuning ideal-forces``);
prints JSON (about 1.5 min per preset and variant on 2 loaded cores).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
import warnings

import casadi as ca
import numpy as np

from ehas.design.fullcar.force_fopid import default_force_fopid
from ehas.design.fullcar.force_loop import for_plant, force_block, force_law_function
from ehas.design.fullcar.mpc import identify_force_lag
from ehas.design.fullcar.rmpc import (
    DesignWarning,
    FullCarDesign,
    closed_loop_modes,
    fullcar_system,
)
from ehas.design.fullcar.rmpc_paper import (
    TUNINGS,
    ForceLead,
    PaperRMPCController,
    paper_design,
)
from ehas.design.lie import ControlAffineSystem
from ehas.design.rmpc import derive_rmpc
from ehas.models.params import SuspensionParams, load_preset
from ehas.models.plant import Plant
from ehas.studies import StudyConfig, run_one

__all__ = ["VARIANTS", "LagDesignLaw", "lag_system", "measure", "main"]

KEYS = ("peak_heave_acc", "peak_pitch_acc", "peak_roll_acc")
VARIANTS = ("period", "ideal-actuators", "lead-model", "lead-model-zoh", "lead-measured",
            "lead-model-x2", "lag-design")
CONTROL_DT = 1e-3


def lag_system(params: SuspensionParams, tau: float, gain: float) -> ControlAffineSystem:
    """The force-rate design system with its rate v replaced by (g U_d − F)/τ."""
    ext = fullcar_system(params, paper_design().outputs, "force-rate")
    demand = ca.SX.sym("force_demand", 4)
    force = ext.x[14:]
    rate = (gain * demand - force) / tau
    f = ext.f + ca.mtimes(ext.g, -force / tau)
    g = ext.g * (gain / tau)
    h = ca.substitute(ext.h, ext.u, rate)
    return ControlAffineSystem(x=ext.x, u=demand, p=ext.p, f=f, g=g, h=h)


class LagDesignLaw:
    """Variant c as a force controller: law state F (the model's lagged force)."""

    name = "rmpc-nominal"
    sample_time = CONTROL_DT

    def __init__(self, params: SuspensionParams, tau: float, gain: float,
                 design: FullCarDesign | None = None) -> None:
        d = paper_design() if design is None else design
        system = lag_system(params, tau, gain)
        law = derive_rmpc(system, d.horizon, d.control_order, Q=np.asarray(d.output_weights),
                          R=d.input_weight * (gain / tau) ** 2)
        limit = d.force_fraction * params.hydraulics.max_force
        a = float(np.exp(-CONTROL_DT / tau))
        b = gain * (1.0 - a)

        def body(c: ca.SX, xb: ca.SX, q: ca.SX) -> tuple[ca.SX, ca.SX]:
            demand = law.law(ca.vertcat(xb, c), ca.SX.zeros(law.n_w), ca.SX.zeros(4))
            demand = ca.fmin(ca.fmax(demand, -limit), limit)
            return a * c + b * demand, demand

        self.law = law
        self._fun = force_law_function("force_rmpc_lag_design", 4, body, {"cse": True})

    def force_law(self) -> ca.Function:
        return self._fun

    def initial_law_state(self) -> np.ndarray:
        return np.zeros(4)

    def controller_block(self, plant: Plant, inner: object, *, nominal: bool = False
                         ) -> object:
        return for_plant(force_block(self), plant, inner)  # type: ignore[arg-type]


def _lead(variant: str, tau: float, gain: float) -> ForceLead | None:
    if variant in ("period", "ideal-actuators"):
        return None
    if variant.startswith("lead-ms="):
        return ForceLead(1e-3 * float(variant.split("=")[1]), gain, "model")
    if variant == "lead-model":
        return ForceLead(tau, gain, "model")
    if variant == "lead-model-zoh":
        return ForceLead(CONTROL_DT / (1.0 - math.exp(-CONTROL_DT / tau)), gain, "model")
    if variant == "lead-measured":
        return ForceLead(tau, gain, "measured")
    if variant == "lead-model-x2":
        return ForceLead(2.0 * tau, gain, "model")
    raise ValueError(variant)


def measure(preset: str, variants: list[str],
            design: FullCarDesign | None = None) -> dict[str, object]:
    """Figures of each variant on ``preset`` (see the module docstring); ``design``
    replaces :func:`~ehas.design.fullcar.rmpc_paper.paper_design` (for ``lag-design`` its
    horizon, order and weights)."""
    params = load_preset(preset)
    config = StudyConfig(params=params)
    plant = Plant(params, "eh")
    feedback = default_force_fopid(params, dt=CONTROL_DT)
    lag = identify_force_lag(params, feedback, control_dt=CONTROL_DT, sample_time=CONTROL_DT)
    out: dict[str, object] = {"force_lag": {
        "time_constant": lag.time_constant, "gain": lag.gain,
        "residual_of_rms": lag.fit_rms_error / lag.force_rms}}
    passive = {s: run_one("passive", s, config).metrics for s in ("bump", "bump-paper",
                                                                  "iso-C")}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DesignWarning)
        base = PaperRMPCController(params, robust=True, sample_time=CONTROL_DT,
                                   design=design)
    for variant in variants:
        if variant == "lag-design":
            lead = None
            ctrl = LagDesignLaw(params, lag.time_constant, lag.gain, design)
        else:
            lead = _lead(variant, lag.time_constant, lag.gain)
            ctrl = base.with_force_lead(lead)
        row: dict[str, object] = {"lead_time": None if lead is None else lead.lead_time}
        run_plant = Plant(params, "ideal") if variant == "ideal-actuators" else plant
        for scen, ref in passive.items():
            block = ctrl.controller_block(run_plant, default_force_fopid(params, dt=CONTROL_DT))
            name = "rmpc@ideal" if variant == "ideal-actuators" else "rmpc"
            run = run_one(name, scen, config, outer=block)
            m = run.metrics
            fig = {"reduction_percent": {k: 100.0 * (1.0 - m[k] / ref[k])
                                         for k in KEYS + ("rms_heave_acc",)},
                   "max_stroke": m["max_stroke"],
                   "tyre_unload_vs_passive": m["max_tyre_unload_ratio"]
                   / ref["max_tyre_unload_ratio"],
                   "rms_tyre_load_ratio": m["rms_tyre_load_ratio"],
                   "max_actuator_force": m["max_actuator_force"],
                   "force_tracking_rms": _force_tracking(run.result)}
            row[scen] = fig
        if variant == "ideal-actuators":
            row["eh_worst_mode"] = None
        else:
            row["eh_worst_mode"] = _eh_modes(ctrl, plant, feedback)
        out[variant] = row
        print(f"{preset} {variant}: {json.dumps(row, default=float)}", file=sys.stderr,
              flush=True)
    return out


def _force_tracking(result: object) -> dict[str, float]:
    """RMS of the delivered force minus the law's force state [N], and the RMS delivered
    force [N], on ISO-C.

    The law's force state (its first 4 states; with ``lead-measured`` F_m + Δt U̇) is
    taken one control tick later: the force the law means to hold over the period.  On
    ideal actuators the difference is then zero up to rounding (the forces applied are that
    state), which the ``ideal-actuators`` row shows.
    """
    delivered = result.signals["forces"]
    law_force = result.controller_states[:, :4]
    shift = int(round(result.meta["control_dt"] / float(result.time[1] - result.time[0])))
    err = delivered[:-shift] - law_force[shift:]
    return {"error": float(np.sqrt(np.mean(err ** 2))),
            "force": float(np.sqrt(np.mean(delivered ** 2)))}


def _eh_modes(ctrl: object, plant: Plant, feedback: object) -> dict[str, object]:
    """Worst mode of the linearised EH loop with the nominal law (``ehas check``'s row)."""
    try:
        modes = closed_loop_modes(ctrl.controller_block(plant, feedback, nominal=True),
                                  plant, sample_time=CONTROL_DT, warn=False)
    except Exception as exc:  # noqa: BLE001 -- a benchmark reports, never stops
        return {"error": str(exc)}
    return {"hz": modes.worst_mode[0], "zeta": modes.worst_damping, "stable": modes.stable}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", nargs="+", default=["alleyne-hedrick", "seed-consistent"])
    ap.add_argument("--variant", nargs="*", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--leads", nargs="*", type=float, default=[], help="lead times [ms]")
    ap.add_argument("--design-json", default=None,
                    help="the JSON of tune_rmpc_paper.py: its best design replaces the shipped")
    ap.add_argument("--tuning", default="force-lag", choices=list(TUNINGS),
                    help="the paper_design tuning (docs/design/rmpc-paper.md §3b's variants: "
                    "ideal-forces)")
    args = ap.parse_args(argv)
    design = paper_design(args.tuning)
    if args.design_json:
        with open(args.design_json, encoding="utf-8") as fh:
            best = json.load(fh)["best"]
        design = paper_design(horizon=best["horizon"],
                              output_weights=tuple(best["output_weights"]),
                              input_weight=best["input_weight"])
    variants = list(args.variant) + [f"lead-ms={x:g}" for x in args.leads]
    t0 = time.perf_counter()
    out: dict[str, object] = {p: measure(p, variants, design) for p in args.preset}
    out["seconds"] = time.perf_counter() - t0
    out["loadavg"] = os.getloadavg()
    json.dump(out, sys.stdout, indent=1, default=float)
    print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
