"""The valve fault monitor (ehas.design.fullcar.fault_monitor) and the plant's safe-state input.

Expectations are independent of the implementation: the spool lag's closed-form step
response x_v(k) = k_v i (1 − e^{−kΔt/τ}), the trip tick computed from it by hand, and the
bypass-open fault of the plant (models/faults.py) as the reference of the safe state.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from ehas.design.fullcar.fault_monitor import (
    LVDT_NOISE,
    N_MONITOR_STATES,
    FaultMonitorSettings,
    monitored,
    trip_times,
)
from ehas.errors import ParameterError
from ehas.models.faults import CHANNEL_SCALE, FaultedPlant
from ehas.models.params import load_preset
from ehas.models.plant import Plant
from ehas.solvers.block import PythonBlock, Signal, static_block
from ehas.solvers.plant import state_signal

PARAMS = load_preset("alleyne-hedrick")
H = PARAMS.hydraulics
EH = Plant(PARAMS, "eh")
DT = 1e-3
ROAD = Signal("road", 4, "m")
COMMAND = Signal("command", 4, "A")
SPOOLS = slice(18, 22)          # x_v1..x_v4 in the EH plant state


def _constant(command: float, *, python: bool = False):
    if python:
        return PythonBlock("constant_py", DT, [state_signal(EH), ROAD], [COMMAND],
                           lambda c, x, q: (np.zeros(0), np.full(4, command)))
    return static_block("constant", [state_signal(EH), ROAD], [COMMAND],
                        lambda x, q: ca.DM(np.full(4, command)) + 0 * q, sample_time=DT)


def _run(block, spools: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Step ``block`` with the measured spool positions ``spools`` (ticks x 4); returns the
    commands (ticks x 8) and the monitor states (ticks x 12, after each tick)."""
    x = block.initial_state()
    commands, states = [], []
    for row in spools:
        plant_state = np.zeros(EH.n_states)
        plant_state[SPOOLS] = row
        x, u = block.step(x, plant_state, np.zeros(4))
        commands.append(np.asarray(u, float).reshape(-1))
        states.append(np.asarray(x, float).reshape(-1)[-N_MONITOR_STATES:])
    return np.array(commands), np.array(states)


@pytest.mark.parametrize("python", [False, True])
def test_a_spool_that_follows_its_lag_never_trips(python: bool) -> None:
    i = 0.6
    block = monitored(_constant(i, python=python), EH, FaultMonitorSettings(), np.zeros(22), DT)
    k = np.arange(1, 401)
    # the closed-form spool of the plant's lag under a held command (ticks 0..399)
    exact = H.valve_gain * i * (1.0 - np.exp(-(k - 1) * DT / H.spool_time_constant))
    commands, states = _run(block, np.tile(exact[:, None], (1, 4)))
    # the model matches the closed form to rounding (1e-15 m against a 6 mm swing)
    model_after = states[:, 0:4]
    np.testing.assert_allclose(model_after[:-1, 0], exact[1:], atol=1e-15)
    assert np.all(commands[:, 4:] == 0.0) and np.all(commands[:, :4] == i)


@pytest.mark.parametrize("python", [False, True])
def test_a_frozen_spool_trips_its_corner_after_the_confirmation_time(python: bool) -> None:
    i, settings = 0.6, FaultMonitorSettings(threshold=5e-4, confirm_time=0.005)
    block = monitored(_constant(i, python=python), EH, settings, np.zeros(22), DT)
    n = 200
    spools = np.zeros((n, 4))
    k = np.arange(n)
    a = math.exp(-DT / H.spool_time_constant)
    # corners 2-4 follow the lag; corner 1 is frozen at 0
    spools[:, 1:] = (H.valve_gain * i * (1.0 - a ** k))[:, None]
    commands, _ = _run(block, spools)
    # by hand: the residual at tick k is k_v i (1 − a^k); the first tick beyond 0.5 mm,
    # then 5 consecutive ticks beyond it (that one included) trip the corner
    first = int(np.argmax(H.valve_gain * i * (1.0 - a ** k) > settings.threshold))
    trip = first + settings.confirm_ticks(DT) - 1
    assert first == 3                       # 0.6 mm after three ticks of a 33 ms lag
    assert np.all(commands[:trip, 4] == 0.0) and np.all(commands[trip:, 4] == 1.0)
    assert np.all(commands[:trip, 0] == i) and np.all(commands[trip:, 0] == 0.0)
    # latched although the model, fed with zero command, decays back toward the spool
    assert commands[-1, 4] == 1.0
    # the healthy corners are untouched
    assert np.all(commands[:, 5:] == 0.0) and np.all(commands[:, 1:4] == i)
    times = trip_times(k * DT, commands)
    assert times[0] == pytest.approx(trip * DT) and times[1:] == [None, None, None]


def test_lvdt_noise_at_the_fault_rows_level_does_not_trip() -> None:
    # 3 s of Gaussian LVDT noise at LVDT_NOISE on a spool that otherwise follows its
    # model exactly: the threshold is 200 sigma, so no tick comes near it
    rng = np.random.default_rng(7)
    settings = FaultMonitorSettings()
    assert settings.threshold == pytest.approx(200 * LVDT_NOISE)
    block = monitored(_constant(0.0), EH, settings, np.zeros(22), DT)
    commands, _ = _run(block, LVDT_NOISE * rng.standard_normal((3000, 4)))
    assert np.all(commands[:, 4:] == 0.0)
    # and noise with the threshold as its std does trip: the test can fail
    block = monitored(_constant(0.0), EH, settings, np.zeros(22), DT)
    commands, _ = _run(block, settings.threshold * rng.standard_normal((1000, 4)))
    assert np.any(commands[:, 4:] == 1.0)


def test_safe_state_request_closes_the_valve_and_opens_the_bypass_as_the_faults_do() -> None:
    plant = FaultedPlant(EH, safe_state_inputs=True)
    reference = FaultedPlant(EH)
    f, g = plant.dynamics(), reference.dynamics()
    rng = np.random.default_rng(3)
    x = np.concatenate([rng.normal(0, 0.01, 14), rng.normal(0, 800.0, 4),
                        rng.normal(0, 2e-3, 4)])
    cmd = rng.uniform(-0.8, 0.8, 4)
    road = rng.normal(0, 0.01, 4)
    healthy = np.concatenate([road, np.zeros(12), np.ones(4)]) * np.r_[np.ones(4),
                                                                        np.full(16, CHANNEL_SCALE)]
    request = np.array([1.0, 0.0, 0.0, 1.0])
    got = np.asarray(f(x, np.r_[cmd, request], healthy)).ravel()
    gate = healthy.copy()
    gate[4 + 4:4 + 8] = request * CHANNEL_SCALE           # the valve-closed channels
    gate[4 + 8:4 + 12] = request * CHANNEL_SCALE          # the bypass channels
    want = np.asarray(g(x, cmd, gate)).ravel()
    np.testing.assert_array_equal(got, want)
    # no request: the valve commands alone, as the fault-free plant
    got = np.asarray(f(x, np.r_[cmd, np.zeros(4)], healthy)).ravel()
    np.testing.assert_array_equal(got, np.asarray(EH.dynamics()(x, cmd, road)).ravel())
    # a request on an already closed valve and open bypass is the same (a logical or)
    both = np.asarray(f(x, np.r_[cmd, request], gate)).ravel()
    np.testing.assert_array_equal(both, want)


def test_settings_and_misuse_are_refused() -> None:
    with pytest.raises(ParameterError, match="threshold"):
        FaultMonitorSettings(threshold=0.0)
    with pytest.raises(ParameterError, match="confirm_time"):
        FaultMonitorSettings(confirm_time=-1e-3)
    with pytest.raises(ParameterError, match="enabled"):
        FaultMonitorSettings(enabled=1)  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="ideal"):
        monitored(_constant(0.0), Plant(PARAMS, "ideal"), FaultMonitorSettings(),
                  np.zeros(14), DT)
    with pytest.raises(ParameterError, match="ideal"):
        FaultedPlant(Plant(PARAMS, "ideal"), safe_state_inputs=True)
    assert FaultMonitorSettings(confirm_time=0.0).confirm_ticks(DT) == 1
    assert FaultMonitorSettings(confirm_time=0.005).confirm_ticks(DT) == 5
