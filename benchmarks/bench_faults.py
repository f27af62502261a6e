"""Every shipped controller under each single fault of ``ehas check``: which survive.

Prints JSON only (stdout); progress to stderr.  For each controller (through the EH
actuators, the study's force loop) the ``fault.*`` rows of :func:`ehas.checks.fault_checks`
on the 3 s bump: PASS/FAIL, the largest stroke, the settling figure and the degradation
against the fault-free run, and the wall time of each faulted run beside the fault-free one
(compile included: the first faulted run of a controller compiles the faulted loop, the
later ones reuse it unless they change its shape, as a delay does).  The machine is shared:
``os.getloadavg()`` is recorded.

Usage::

    python benchmarks/bench_faults.py [--controllers rmpc lqr ...] [--force-loop fopid|pi]
                                      [--no-monitor]

``--no-monitor`` runs without the valve fault monitor (``[faults] monitor = false``), as
before it existed.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

from ehas.checks import FAULT_CHECK_DURATION, FAULT_CHECK_SCENARIO, fault_check_row
from ehas.config import CheckSettings, StudyConfig
from ehas.design.fullcar.fault_monitor import FaultMonitorSettings
from ehas.faults import DEFAULT_CHECK_FAULTS, parse_fault
from ehas.studies import run_fault_case, run_one

SHIPPED = ("skyhook", "lqr", "rmpc", "rmpc-nominal", "qp-mpc", "qp-mpc-preview")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--controllers", nargs="+", default=list(SHIPPED))
    parser.add_argument("--faults", nargs="+", default=[f.text for f in DEFAULT_CHECK_FAULTS])
    parser.add_argument("--force-loop", default="auto", choices=("auto", "fopid", "pi"))
    parser.add_argument("--no-monitor", action="store_true")
    args = parser.parse_args()
    study = StudyConfig(force_loop=args.force_loop, processes=1,
                        fault_monitor=FaultMonitorSettings(enabled=not args.no_monitor))
    settings = CheckSettings()
    faults = [parse_fault(t, field="--faults") for t in args.faults]
    out: dict[str, object] = {"load_before": os.getloadavg(), "force_loop": args.force_loop,
                              "monitor": str(study.fault_monitor),
                              "scenario": FAULT_CHECK_SCENARIO,
                              "duration_s": FAULT_CHECK_DURATION, "controllers": {}}
    for name in args.controllers:
        t0 = time.perf_counter()
        reference = run_one(name, FAULT_CHECK_SCENARIO, study, duration=FAULT_CHECK_DURATION,
                            plant="eh", label=name)
        rows = {"fault_free": {"max_stroke": reference.metrics["max_stroke"],
                               "peak_heave_acc": reference.metrics["peak_heave_acc"],
                               "wall_s": time.perf_counter() - t0}}
        for fault in faults:
            t1 = time.perf_counter()
            case = run_fault_case(name, FAULT_CHECK_SCENARIO, study, fault, label=name,
                                  plant="eh", duration=FAULT_CHECK_DURATION)
            wall = time.perf_counter() - t1
            if case.not_applicable is not None:
                rows[fault.text] = {"not_applicable": case.not_applicable}
                continue
            row = fault_check_row(case, reference, settings)
            rows[fault.text] = {"passed": row.passed, "figure": row.figure,
                                "detail": row.detail, "wall_s": wall,
                                "monitor_trips": None if case.outcome is None
                                else case.outcome.result.meta.get("monitor_trips"),
                                "loop": None if case.outcome is None
                                else case.outcome.result.meta.get("loop")}
            print(f"{name} {fault.text}: {'PASS' if row.passed else 'FAIL'} {row.figure} "
                  f"({wall:.1f} s)", file=sys.stderr)
        out["controllers"][name] = rows  # type: ignore[index]
    out["load_after"] = os.getloadavg()
    print(json.dumps(out, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
