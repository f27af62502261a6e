"""The valve fault monitor: false trips, its detection trade-off, and the sensor delays.

Prints JSON only (stdout); progress to stderr.  Three parts (``--parts``):

``fault-free``
    Every shipped controller through the EH actuators, fault-free, on bump, bump-paper and
    ISO-C with the monitor in the loop (:func:`ehas.studies.run_monitored`): whether a
    corner trips, the largest spool residual |x_v − x̂_v| of the run (recomputed here from
    the recorded spool positions and commands, by the closed-form lag), its margin to the
    threshold, and the largest change of a headline metric against the run without the
    monitor.
``tradeoff``
    ``rmpc`` under ``stuck-spool:fl@0.4`` on the 3 s bump of the fault rows: the detection
    time, the largest stroke and the row's verdict over the confirmation time and the
    threshold, with the monitor off as the reference.
``delay``
    ``rmpc`` (and the other controllers at 5 ms) under a sensor delay of the body motion,
    the forces, the spool positions and every state, monitor on and off: the delay against
    the largest stroke and the settling figures of the row.

The machine is shared: ``os.getloadavg()`` is recorded (it changes the wall times, not a
figure).

Usage::

    python benchmarks/bench_fault_monitor.py [--parts fault-free tradeoff delay]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np

from ehas.checks import (
    FAULT_CHECK_DURATION,
    FAULT_CHECK_SCENARIO,
    decay_ratio,
    fault_check_row,
    rest_ratio,
)
from ehas.config import CheckSettings, StudyConfig
from ehas.design.fullcar.fault_monitor import FaultMonitorSettings
from ehas.faults import FaultSpec, parse_fault
from ehas.models.params import DEFAULT_PRESET, load_preset
from ehas.studies import run_fault_case, run_monitored, run_one

SHIPPED = ("skyhook", "lqr", "rmpc", "rmpc-nominal", "qp-mpc", "qp-mpc-preview")
HEADLINE = ("peak_heave_acc", "peak_pitch_acc", "peak_roll_acc", "max_stroke",
            "rms_heave_acc", "max_tyre_load_ratio")


def _residual(result, study: StudyConfig, tau_scale: float = 1.0) -> float:
    """Largest |x_v − x̂_v| of a run, x̂ the spool lag driven by the applied commands, with
    the model's time constant ``tau_scale`` times the plant's (a model error)."""
    h = study.params.hydraulics
    a = math.exp(-study.control_dt / (tau_scale * h.spool_time_constant))
    spool = np.asarray(result.states, float)[:, 18:22]
    cmd = np.clip(np.asarray(result.commands, float)[:, :4], -h.command_limit,
                  h.command_limit)
    model = np.empty_like(spool)
    model[0] = spool[0]
    for k in range(1, spool.shape[0]):
        model[k] = a * model[k - 1] + (1.0 - a) * h.valve_gain * cmd[k - 1]
    return float(np.max(np.abs(spool - model)))


def fault_free(study: StudyConfig, controllers: list[str], scenarios: list[str]) -> dict:
    out: dict[str, dict] = {}
    threshold = study.fault_monitor.threshold
    for name in controllers:
        rows = {}
        for scenario in scenarios:
            t0 = time.perf_counter()
            watched = run_monitored(name, scenario, study)
            free = run_one(name, scenario, study, plant="eh")
            change = max(abs(watched.metrics[k] - free.metrics[k]) / abs(free.metrics[k])
                         for k in HEADLINE if free.metrics.get(k))
            residual = _residual(watched.result, study)
            rows[scenario] = {"trips": watched.result.meta["monitor_trips"],
                              "max_residual_m": residual,
                              "max_residual_m_tau_model_x0.8": _residual(watched.result,
                                                                         study, 0.8),
                              "max_residual_m_tau_model_x1.25": _residual(watched.result,
                                                                          study, 1.25),
                              "threshold_over_residual": threshold / residual,
                              "max_relative_metric_change": change,
                              # a QP solve over its CPU-time budget falls back: under load
                              # the two runs may differ by that, not by the monitor
                              "qp_fallbacks": [watched.result.meta.get("qp_fallbacks"),
                                               free.result.meta.get("qp_fallbacks")],
                              "wall_s": time.perf_counter() - t0}
            print(f"{name} {scenario}: trips {rows[scenario]['trips']} residual "
                  f"{residual:.3g} m, metric change {change:.2g}", file=sys.stderr)
        out[name] = rows
    return out


def _row(study: StudyConfig, name: str, fault: FaultSpec) -> dict:
    t0 = time.perf_counter()
    case = run_fault_case(name, FAULT_CHECK_SCENARIO, study, fault, label=name, plant="eh",
                          duration=FAULT_CHECK_DURATION)
    row = fault_check_row(case, None, CheckSettings())
    out = {"passed": row.passed, "max_stroke": row.figure,
           "wall_s": time.perf_counter() - t0}
    if case.outcome is not None:
        r = case.outcome.result
        acc = r.signals["body_acc"]
        trips = r.meta.get("monitor_trips")
        out.update(rest=rest_ratio(acc, r.time, r.road), decay=decay_ratio(acc, r.time),
                   peak_heave_acc=case.outcome.metrics["peak_heave_acc"], trips=trips,
                   detection_ms=None if not trips or trips[0] is None
                   else 1e3 * (trips[0] - fault.start))
    print(f"{name} {fault.text} {study.fault_monitor}: {out}", file=sys.stderr)
    return out


def tradeoff(study: StudyConfig) -> dict:
    stuck = parse_fault("stuck-spool:fl@0.4")
    rows = {"off": _row(study.replace(fault_monitor=FaultMonitorSettings(enabled=False)),
                        "rmpc", stuck)}
    for confirm in (0.001, 0.005, 0.01, 0.02, 0.05, 0.1):
        monitor = FaultMonitorSettings(threshold=5e-4, confirm_time=confirm)
        rows[f"threshold 0.5 mm, confirm {confirm:g} s"] = _row(
            study.replace(fault_monitor=monitor), "rmpc", stuck)
    for threshold in (2.5e-4, 1e-3, 2e-3, 4e-3):
        monitor = FaultMonitorSettings(threshold=threshold, confirm_time=0.005)
        rows[f"threshold {threshold:g} m, confirm 5 ms"] = _row(
            study.replace(fault_monitor=monitor), "rmpc", stuck)
    return rows


def delay(study: StudyConfig, controllers: list[str]) -> dict:
    off = study.replace(fault_monitor=FaultMonitorSettings(enabled=False))
    rows: dict[str, dict] = {}
    for signal, delays in (("motion", (0.001, 0.002, 0.003, 0.005, 0.01)),
                           ("forces", (0.001, 0.002, 0.003, 0.005)),
                           ("spools", (0.001, 0.002)),
                           ("all", (0.001, 0.005))):
        for d in delays:
            fault = parse_fault(f"sensor-delay:{signal}@0={d:g}")
            rows[f"rmpc {fault.text}"] = {"monitor on": _row(study, "rmpc", fault),
                                          "monitor off": _row(off, "rmpc", fault)}
    for name in controllers:
        if name == "rmpc":
            continue
        for text in ("sensor-delay:motion@0=0.005", "sensor-delay:all@0=0.005"):
            rows[f"{name} {text}"] = {"monitor on": _row(study, name, parse_fault(text))}
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--parts", nargs="+", default=["fault-free", "tradeoff", "delay"],
                        choices=("fault-free", "tradeoff", "delay"))
    parser.add_argument("--controllers", nargs="+", default=list(SHIPPED))
    parser.add_argument("--preset", default=DEFAULT_PRESET)
    parser.add_argument("--scenarios", nargs="+", default=["bump", "bump-paper", "iso-C"])
    args = parser.parse_args()
    study = StudyConfig(params=load_preset(args.preset), processes=1)
    out: dict[str, object] = {"load_before": os.getloadavg(), "preset": args.preset,
                              "monitor": str(study.fault_monitor)}
    if "fault-free" in args.parts:
        out["fault_free"] = fault_free(study, args.controllers, args.scenarios)
    if "tradeoff" in args.parts:
        out["tradeoff"] = tradeoff(study)
    if "delay" in args.parts:
        out["delay"] = delay(study, args.controllers)
    out["load_after"] = os.getloadavg()
    print(json.dumps(out, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
