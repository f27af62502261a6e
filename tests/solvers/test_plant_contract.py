"""The plant contract and the simulator on plants other than the full car."""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import pytest

from ehas.errors import ParameterError, SimulationError
from ehas.models.params import load_preset
from ehas.models.plant import Plant
from ehas.solvers.block import CasadiBlock, PythonBlock, Signal, static_block
from ehas.solvers.integrate import SimulationSettings, simulate
from ehas.solvers.plant import CasadiPlant, ODEPlant, state_signal

DT = 1e-3


@dataclass(frozen=True)
class Ramp:
    """Road q(t) = slope · t [m]."""

    slope: float
    length: float

    @property
    def duration(self) -> float:
        return self.length

    def at(self, t: np.ndarray) -> np.ndarray:
        return self.slope * np.asarray(t, float)[:, None]


def integrator_plant() -> CasadiPlant:
    """x' = u [m/s]: one state in metres, the road not acting."""
    x, u, q = ca.SX.sym("x", 1), ca.SX.sym("u", 1), ca.SX.sym("q", 1)
    f = ca.Function("integrator", [x, u, q], [u + 0 * q])
    return CasadiPlant("integrator", f, ("x",), ("m",))


def test_the_full_car_and_a_casadi_plant_satisfy_the_contract():
    full = Plant(load_preset("seed"), "eh")
    assert isinstance(full, ODEPlant) and isinstance(integrator_plant(), ODEPlant)
    assert full.state_units[:3] == ("m", "rad", "rad") and full.state_units[14:18] == ("N",) * 4
    assert [s.name for s in full.recorded_signals][:2] == ["body_acc", "strokes"]
    assert integrator_plant().runaway_indices == (0,)      # its one state is in metres
    with pytest.raises(ParameterError, match="state_units has 2 entries"):
        CasadiPlant("bad", integrator_plant().dynamics(), ("x",), ("m", "m"))


def test_python_block_with_preview_and_the_exact_sampled_loop():
    plant, k, x0 = integrator_plant(), 20.0, 0.3
    road = Ramp(0.5, 0.2)
    seen: list[tuple[float, float]] = []

    def step(x, xs, q, ahead):
        # the preview is the road at times relative to now: ahead(0) is the road now
        later = ahead(np.array([0.0, 0.05]))
        seen.append((float(later[0, 0] - q[0]), float(later[1, 0] - later[0, 0])))
        return x, -k * np.asarray(xs)

    ctrl = PythonBlock("preview", DT, [state_signal(plant), Signal("road", 1, "m"),
                                       Signal("road_ahead", 0, "m")],
                       [Signal("command", 1, "m/s")], step=step)
    res = simulate(plant, ctrl, road, SimulationSettings(), x0=np.array([x0]))
    assert res.meta["loop"] == "python" and res.time.size == 200
    # a held command on x' = u: RK4 is exact, x_k = x0 (1 − k dt)^k
    np.testing.assert_allclose(res.states[:, 0], x0 * (1.0 - k * DT) ** np.arange(200),
                               rtol=1e-12)
    assert max(abs(a) for a, _ in seen) < 1e-15
    np.testing.assert_allclose([b for _, b in seen], 0.5 * 0.05, rtol=1e-12)


def test_controller_states_are_recorded_on_both_loops():
    plant = integrator_plant()
    c, xs, q = ca.SX.sym("x", 1), ca.SX.sym("plant_state", 1), ca.SX.sym("road", 1)
    counter = CasadiBlock(ca.Function("count", [c, xs, q], [c + 1, ca.DM.zeros(1)]),
                          [state_signal(plant), Signal("road", 1, "m")],
                          [Signal("command", 1, "m/s")], DT, x0=[5.0], name="counter")
    py = PythonBlock("counter", DT, counter.inputs, counter.outputs, step=counter.step,
                     n_states=1, x0=[5.0])
    for block in (counter, py):
        res = simulate(plant, block, Ramp(0.0, 0.05), x0=np.zeros(1))
        np.testing.assert_array_equal(res.controller_states[:, 0], 5.0 + np.arange(50))


def test_bad_controller_ports_and_a_runaway_are_named():
    plant = integrator_plant()
    wrong = static_block("wrong", [Signal("plant_state", 1, "m")],
                         [Signal("command", 1, "m/s")], lambda x: -x)
    with pytest.raises(ParameterError, match="allowed: inputs 'plant_state' and 'road'"):
        simulate(plant, wrong, Ramp(0.0, 0.1))
    sized = static_block("sized", [Signal("plant_state", 2, "m"), Signal("road", 1, "m")],
                         [Signal("command", 1, "m/s")], lambda x, q: -x[0])
    with pytest.raises(ParameterError, match="'plant_state' has size 2, plant 'integrator'"):
        simulate(plant, sized, Ramp(0.0, 0.1))
    push = static_block("push", [Signal("plant_state", 1, "m"), Signal("road", 1, "m")],
                        [Signal("command", 1, "m/s")], lambda x, q: ca.DM([50.0]))
    with pytest.raises(SimulationError, match="'push'.*runaway"):
        simulate(plant, push, Ramp(0.0, 0.5), x0=np.zeros(1))
