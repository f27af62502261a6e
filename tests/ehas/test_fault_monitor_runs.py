"""The valve fault monitor in closed loop: it saves the default design from a stuck spool in
time, the row fails without it or when it is too slow, and it never trips fault-free.

Independent expectations: without the monitor a spool stuck open drives the cylinder to its
stall force (stroke beyond 0.21 m, docs/howto/faults.md); a fault-free run with a monitor
that never trips is the run without it, to rounding.
"""

from __future__ import annotations

import numpy as np
import pytest

from ehas.checks import fault_check_row
from ehas.config import CheckSettings, StudyConfig
from ehas.design.fullcar.fault_monitor import FaultMonitorSettings
from ehas.faults import parse_fault
from ehas.studies import run_fault_case, run_monitored, run_one

STUCK = parse_fault("stuck-spool:fl@0.4")
VM = dict(compile="vm", processes=1)


def _row(monitor: FaultMonitorSettings):
    case = run_fault_case("rmpc", "bump", StudyConfig(fault_monitor=monitor, **VM), STUCK,
                          plant="eh", duration=3.0)
    return case, fault_check_row(case, None, CheckSettings())


def test_the_monitor_saves_the_default_design_from_a_stuck_spool_in_time() -> None:
    case, row = _row(FaultMonitorSettings())
    trips = case.outcome.result.meta["monitor_trips"]
    # the front-left corner trips within 30 ms (measured 17 ms), no other corner does
    assert trips[0] is not None and 0.4 < trips[0] < 0.43 and trips[1:] == [None] * 3
    assert row.passed, row.detail
    assert row.figure < 0.08
    assert "FL to its safe state" in row.detail and "ms after the fault" in row.detail


@pytest.mark.parametrize("monitor, why", [
    (FaultMonitorSettings(enabled=False), "no monitor"),
    # 100 ms of confirmation: the cylinder has pushed the corner beyond 0.08 m by then
    # (50 ms still passes at 0.073 m, docs/howto/faults.md)
    (FaultMonitorSettings(confirm_time=0.1), "too slow"),
])
def test_the_stuck_spool_row_fails_without_the_monitor_or_with_a_slow_one(monitor, why
                                                                           ) -> None:
    case, row = _row(monitor)
    assert not row.passed, why
    assert row.figure > 0.08 and "stroke beyond the limit" in row.detail
    if monitor.enabled:
        assert case.outcome.result.meta["monitor_trips"][0] == pytest.approx(0.51, abs=0.02)
    else:
        assert "monitor_trips" not in case.outcome.result.meta
        assert row.figure > 0.2                           # the stall force's stroke


@pytest.mark.parametrize("controller", ["rmpc", "lqr"])
def test_the_monitor_never_trips_fault_free_and_changes_nothing(controller: str) -> None:
    config = StudyConfig(**VM)
    watched = run_monitored(controller, "bump", config, duration=3.0)
    free = run_one(controller, "bump", config, duration=3.0, plant="eh")
    assert watched.result.meta["monitor_trips"] == [None] * 4
    # the same loop to rounding: the states of the run without the monitor within 1e-9
    # of each state's range (the two loops are different CasADi functions)
    states = free.result.states
    scale = np.maximum(np.ptp(states, axis=0), 1e-12)
    assert np.max(np.abs(watched.result.states - states) / scale) < 1e-9
    for key in ("peak_heave_acc", "peak_pitch_acc", "peak_roll_acc", "max_stroke"):
        assert watched.metrics[key] == pytest.approx(free.metrics[key], rel=1e-9)


def test_sensor_noise_and_bias_of_the_default_rows_do_not_trip_it() -> None:
    # the default rows' bias and noise levels, all at once on the default design (a harder
    # case than each alone); the residual reads the command and the LVDT only, so only the
    # spool noise reaches it, at 1/50 of the threshold
    faults = tuple(parse_fault(t) for t in ("sensor-bias:U_1@0=200",
                                            "sensor-noise:velocities@0=0.01",
                                            "sensor-noise:forces@0=20",
                                            "sensor-noise:spools@0=1e-05"))
    run = run_one("rmpc", "bump", StudyConfig(**VM), duration=3.0, plant="eh", faults=faults)
    assert run.result.meta["monitor_trips"] == [None] * 4
    assert run.metrics["max_stroke"] < 0.08
