"""Tests of ehas.solvers.integrate: the compiled closed-loop simulator."""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np
import pytest
import scipy.linalg as sla

from ehas.design.fullcar.baselines import Passive, Skyhook
from ehas.design.fullcar.force_loop import for_plant
from ehas.errors import ParameterError, SimulationError
from ehas.models.params import load_preset
from ehas.models.plant import SIGNAL_NAMES, Plant
from ehas.models.road import bump_road
from ehas.solvers.block import Block, PythonBlock, Signal, static_block
from ehas.solvers.integrate import (
    SimulationResult,
    SimulationSettings,
    controller_law,
    rk4_step_function,
    simulate,
    state_scales,
)
from ehas.solvers.plant import CasadiPlant

SEED = load_preset("seed")
WHEELBASE = SEED.vehicle.wheelbase


def python_only(inner: Block) -> PythonBlock:
    """The same controller as a Python block (numeric steps): forces the Python loop."""
    return PythonBlock(inner.name, inner.sample_time, inner.inputs, inner.outputs,
                       step=inner.step, n_states=inner.n_states, x0=inner.initial_state())


def law_block(name: str, n_states: int, fn) -> Block:
    """A memoryless law ``command = fn(plant_state)`` built from an SX expression."""
    return static_block(name, [Signal("plant_state", n_states, "-"), Signal("road", 4, "m")],
                        [Signal("command", 4, "N")], lambda x, q: fn(x))


class NanCommand(PythonBlock):
    """A Python controller block that returns NaN from its third sample on."""

    def __init__(self, n_states: int) -> None:
        super().__init__("nan-maker", 1e-3,
                         [Signal("plant_state", n_states, "-"), Signal("road", 4, "m")],
                         [Signal("command", 4, "-")])
        self.calls = 0

    def reset(self) -> None:
        self.calls = 0

    def step(self, x: np.ndarray, *u: np.ndarray) -> tuple[np.ndarray, ...]:
        self.calls += 1
        return x, np.full(4, np.nan) if self.calls >= 3 else np.zeros(4)


def test_compiled_and_python_loops_agree() -> None:
    plant = Plant(SEED, "eh")
    road = bump_road(20 / 3.6, 1.5, 1e-4, WHEELBASE)
    ctrl = for_plant(Skyhook(SEED), plant)
    assert ctrl.exportable and not python_only(ctrl).exportable
    fast = simulate(plant, ctrl, road)
    slow = simulate(plant, python_only(for_plant(Skyhook(SEED), plant)), road)
    assert fast.meta["loop"] == "compiled" and slow.meta["loop"] == "python"
    assert fast.states.shape == slow.states.shape == (1500, 22)
    scale = state_scales(plant)
    # Same expressions, same order of operations; only the law runs in the VM on one path
    # and in C on the other, so differences are rounding: 1e-12 of the state scales
    # (measured: bit-identical).  A one-tick shift of the hold would show as ~1e-2.
    np.testing.assert_allclose(fast.states / scale, slow.states / scale, atol=1e-12)
    np.testing.assert_allclose(fast.commands, slow.commands, atol=1e-9)
    for name in SIGNAL_NAMES:
        np.testing.assert_allclose(fast.signals[name], slow.signals[name],
                                   rtol=1e-9, atol=1e-9 * max(1.0, np.max(np.abs(
                                       slow.signals[name][np.isfinite(slow.signals[name])]))))
    assert np.max(np.abs(fast.signals["forces"])) > 100.0   # the law acted
    assert slow.step_times.size == 1500 and fast.step_times.size > 0


def test_rk4_loop_matches_the_exact_discretisation_of_the_linear_car() -> None:
    # The ideal passive car is linear.  With the road held at the midpoint of each plant
    # step, the exact sampled solution is x⁺ = Φ x + Γ q_mid with Φ = e^{Ah},
    # Γ = ∫₀ʰ e^{As} ds E (Van Loan).  RK4's local error is (|λ| h)^5/120 ≈ 2e-13 here.
    plant = Plant(SEED, "ideal")
    settings = SimulationSettings()
    road = bump_road(20 / 3.6, 2.0, 1e-4, WHEELBASE)
    res = simulate(plant, for_plant(Passive(), plant), road, settings)
    lin = plant.linear()
    h = settings.plant_dt
    big = np.zeros((18, 18))
    big[:14, :14], big[:14, 14:] = lin.A, lin.E
    ex = sla.expm(big * h)
    phi, gam = ex[:14, :14], ex[:14, 14:]
    n_steps = res.time.size * settings.substeps
    q_mid = road.at((np.arange(n_steps) + 0.5) * h)
    x = np.zeros(14)
    exact = [x]
    for k in range(n_steps):
        x = phi @ x + gam @ q_mid[k]
        if (k + 1) % settings.substeps == 0:
            exact.append(x)
    exact = np.array(exact[: res.time.size])
    peak = np.max(np.abs(exact), axis=0)
    assert peak[0] > 1e-3                                 # the bump moved the body
    # 1e-8 of each state's peak: 2e4 steps of ~2e-13 local error in a stable system.
    np.testing.assert_allclose(res.states, exact, atol=1e-8 * peak.max(), rtol=0)


def test_vm_and_native_compilation_agree() -> None:
    plant = Plant(SEED, "ideal")
    road = bump_road(20 / 3.6, 0.3, 1e-4, WHEELBASE, start_distance=0.0)
    ctrl = for_plant(Skyhook(SEED), plant)
    native = simulate(plant, ctrl, road, SimulationSettings(chunk=100))
    vm = simulate(plant, ctrl, road, SimulationSettings(chunk=100, compile="vm"))
    assert vm.meta["compile"] == "vm"
    assert np.max(np.abs(vm.states[:, 0])) > 1e-4                  # the bump reached the car
    # Rounding only (C and VM evaluate the same operations): 1e-12 of the peak state.
    np.testing.assert_allclose(native.states, vm.states, atol=1e-12 * np.max(np.abs(vm.states)))


def test_nan_from_a_law_stops_with_time_state_index_and_name() -> None:
    plant = Plant(SEED, "ideal")
    road = bump_road(20 / 3.6, 1.0, 1e-4, WHEELBASE)
    # sqrt of a negative number is NaN: the law fails at the very first tick.  The RK4
    # stages carry the NaN force into every state of the first step, the first of which is
    # state 0 at t = control_dt.
    law = law_block("nan-law", plant.n_states, lambda x: ca.sqrt(-1.0 - x[0:4] ** 2))
    with pytest.raises(SimulationError) as info:
        simulate(plant, law, road)
    msg = str(info.value)
    assert "'nan-law'" in msg and "t = 0.0010 s" in msg
    assert "non-finite" in msg and "state index 0" in msg


def test_nan_command_from_a_python_controller_stops() -> None:
    plant = Plant(SEED, "ideal")
    road = bump_road(20 / 3.6, 1.0, 1e-4, WHEELBASE)
    with pytest.raises(SimulationError) as info:
        simulate(plant, NanCommand(plant.n_states), road)
    msg = str(info.value)
    # The third sample is at t = 2 ms.
    assert "'nan-maker'" in msg and "t = 0.0020 s" in msg and "nan" in msg


@pytest.mark.parametrize("python_loop", [False, True])
def test_destabilising_law_stops_as_runaway(python_loop: bool) -> None:
    # Negative skyhook (U = +c ż_c at 10× critical) is negative damping on the body and,
    # through the reaction on the wheels, on wheel hop: a displacement grows past
    # runaway_limit (measured: wheel 4, state index 6, at 0.42 s) and the run stops
    # naming the time, the state index and the controller.
    plant = Plant(SEED, "ideal")
    road = bump_road(20 / 3.6, 20.0, 1e-3, WHEELBASE)
    gain = 46e3
    law = law_block("anti-skyhook", plant.n_states,
              lambda x: gain * plant.car.corner_velocities(x[:14]))
    ctrl = python_only(law) if python_loop else law
    with pytest.raises(SimulationError) as info:
        simulate(plant, ctrl, road, SimulationSettings(runaway_limit=0.5))
    msg = str(info.value)
    assert "'anti-skyhook'" in msg and "runaway" in msg and "state index" in msg
    assert "np.float64" not in msg and "z_u" in msg   # plain numbers and the state's name
    t_stop = float(msg.split("t = ")[1].split(" s")[0])
    assert 0.0 < t_stop < 20.0


def test_road_higher_than_runaway_limit_is_not_a_runaway() -> None:
    # A road 1.5 m above the reference (higher than runaway_limit = 1 m) carries the car up
    # with it: the static equilibrium on it puts every displacement near 1.5 m, which is
    # not a runaway (the limit is relative to the road's own scale, as on an ISO-H road).
    from ehas.models.road import RoadProfile

    plant = Plant(SEED, "ideal")
    t = np.linspace(0.0, 0.3, 31)
    road = RoadProfile(t, np.full((t.size, 4), 1.5), 20 / 3.6)
    res = simulate(plant, for_plant(Passive(), plant), road)
    # at rest on a level road: the wheels sit on it (tyre deflection only, < 0.1 m)
    assert np.all(np.abs(res.states[:, 3:7] - 1.5) < 0.1)


def test_save_load_round_trip(tmp_path: Path) -> None:
    plant = Plant(SEED, "eh")
    road = bump_road(20 / 3.6, 0.2, 1e-4, WHEELBASE, start_distance=0.0)
    res = simulate(plant, for_plant(Skyhook(SEED), plant), road)
    assert np.max(np.abs(res.states[:, 0])) > 0                    # a non-trivial record
    path = res.save(tmp_path / "run")
    assert path.exists() and path.suffix == ".npz"
    back = SimulationResult.load(path)
    for name in ("time", "states", "commands", "road", "step_times"):
        np.testing.assert_array_equal(getattr(back, name), getattr(res, name))
    assert set(back.signals) == set(SIGNAL_NAMES)
    for name in SIGNAL_NAMES:
        np.testing.assert_array_equal(back.signals[name], res.signals[name])
    assert back.controller == res.controller == "skyhook"
    assert back.plant == res.plant == "full-car/eh"
    assert back.clip_count == res.clip_count
    assert "clip_count" in back.meta["saved"]
    other = res.save(tmp_path / "run.dat")
    assert other.name == "run.dat.npz" and other.exists()


def test_result_records_settings_and_shapes() -> None:
    plant = Plant(SEED, "ideal")
    settings = SimulationSettings(plant_dt=2e-4, control_dt=2e-3, chunk=37)
    road = bump_road(20 / 3.6, 0.5, 1e-4, WHEELBASE)
    res = simulate(plant, for_plant(Passive(), plant), road, settings, duration=0.3)
    assert res.time.size == 150 and res.states.shape == (150, 14)   # 0.3 s / 2 ms
    np.testing.assert_allclose(np.diff(res.time), 2e-3, rtol=1e-12)
    assert settings.substeps == 10
    assert res.meta["plant_dt"] == 2e-4 and res.meta["control_dt"] == 2e-3
    assert res.meta["duration"] == pytest.approx(0.3, rel=1e-12)
    assert np.all(np.isinf(res.signals["pressure_margin"]))         # ideal actuators
    x0 = np.zeros(14)
    x0[0] = 0.01
    res0 = simulate(plant, for_plant(Passive(), plant), road, settings, duration=0.01, x0=x0)
    assert res0.states[0, 0] == 0.01


def test_rk4_step_function_is_fourth_order() -> None:
    # Second method: the error against the matrix exponential falls 2^4 per halving.
    plant = Plant(SEED, "ideal")
    lin = plant.linear()
    x0 = np.linspace(-0.02, 0.02, 14)
    errs = []
    for h in (4e-3, 2e-3):
        n = int(round(0.08 / h))
        x = np.array(rk4_step_function(plant, h).mapaccum("r", n)(
            x0, np.zeros((4, n)), np.zeros((4, n))))[:, -1]
        errs.append(np.linalg.norm(x - sla.expm(lin.A * 0.08) @ x0))
    # Global order 4: ratio 16; 25 % slack for the pre-asymptotic (|λ|h ≈ 0.3) regime.
    assert errs[0] / errs[1] == pytest.approx(16.0, rel=0.25)


def test_state_scales() -> None:
    scales = state_scales(Plant(SEED, "eh"))
    assert scales.shape == (22,)
    np.testing.assert_array_equal(scales[:7], 1e-2)
    np.testing.assert_array_equal(scales[7:14], 1e-1)
    np.testing.assert_array_equal(scales[14:18], 1e3)
    np.testing.assert_array_equal(scales[18:], 1e-3)
    two = state_scales(Plant(SEED, "two-chamber"))
    np.testing.assert_array_equal(two[14:22], 1e6)


@pytest.mark.parametrize(("kwargs", "fragment"), [
    (dict(control_dt=1.5e-4), "whole multiple"),
    (dict(plant_dt=3e-4), "whole multiple"),
    (dict(plant_dt=5e-3, control_dt=1e-2), "plant_dt = 0.005"),
    (dict(plant_dt=-1e-4), "plant_dt = -0.0001: allowed a finite number > 0"),
    (dict(control_dt=float("nan")), "control_dt = nan: allowed a finite number > 0"),
    (dict(runaway_limit=0.0), "runaway_limit"),
    (dict(compile="fast"), "'fast'"),
    (dict(chunk=0), "chunk"),
    (dict(chunk=2.5), "chunk"),
])
def test_settings_validation(kwargs: dict, fragment: str) -> None:
    with pytest.raises(ParameterError) as info:
        SimulationSettings(**kwargs)
    assert fragment in str(info.value)


def test_simulate_rejects_bad_arguments() -> None:
    plant = Plant(SEED, "ideal")
    road = bump_road(20 / 3.6, 0.5, 1e-4, WHEELBASE)
    ctrl = for_plant(Passive(), plant)
    with pytest.raises(ParameterError, match="duration"):
        simulate(plant, ctrl, road, duration=-1.0)
    with pytest.raises(ParameterError, match="shorter than one"):
        simulate(plant, ctrl, road, duration=1e-4)
    with pytest.raises(ParameterError, match="x0 has 3 entries"):
        simulate(plant, ctrl, road, x0=np.zeros(3))


# -- the plant's parameters as a runtime input of the compiled loop ------------------------

BUILT = SEED.replace(
    vehicle={"sprung_mass": 1890.0, "pitch_inertia": 2450.0, "roll_inertia": 410.0,
             "spring_stiffness": (15100.0, 13900.0, 16000.0, 12500.0),
             "damping": (1700.0, 1500.0, 1650.0, 1400.0),
             "tyre_stiffness": (231000.0, 249000.0, 240500.0, 226000.0)},
    hydraulics={"gamma": 1.3e9, "supply_pressure": 1.8e7})
"""A sampled car: every parameter of the default Monte Carlo box changed."""


def constants_plant(plant: Plant) -> CasadiPlant:
    """``plant`` with its numbers as constants of its functions (not parametric): the loop
    the simulator compiled before the parameters became an input."""
    return CasadiPlant(f"{plant.name}/constants", plant.dynamics(), plant.state_names,
                       plant.state_units, signals=plant.signal_function(),
                       signal_units=("-",) * len(SIGNAL_NAMES),
                       runaway_indices=plant.runaway_indices, x_rest=plant.rest_state())


def assert_same_run(a: SimulationResult, b: SimulationResult) -> None:
    for name in ("states", "commands", "road", "controller_states"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    for name in SIGNAL_NAMES:
        np.testing.assert_array_equal(a.signals[name], b.signals[name])


@pytest.mark.parametrize("python_loop", [False, True])
def test_parameter_input_equals_the_car_built_with_constants(python_loop: bool) -> None:
    # The nominal skyhook on a sampled car: the loop with the car's p as an input against
    # the loop with the car's numbers compiled in as constants.  Both on the VM, both the
    # same operations: equal bit for bit (no tolerance).  The compiled loop runs 300 ticks
    # in two chunks (the last one padded), the Python loop steps the plant tick.
    nominal = Plant(SEED, "eh")
    car = Plant(BUILT, "eh")
    road = bump_road(20 / 3.6, 0.3, 1e-4, WHEELBASE, start_distance=0.0)
    make = (lambda: python_only(for_plant(Skyhook(SEED), nominal))) if python_loop else \
        (lambda: for_plant(Skyhook(SEED), nominal))
    settings = SimulationSettings(compile="vm")
    with_p = simulate(car, make(), road, settings)
    constants = simulate(constants_plant(car), make(), road, settings)
    assert with_p.meta["loop"] == ("python" if python_loop else "compiled")
    assert_same_run(with_p, constants)
    assert np.max(np.abs(with_p.signals["forces"])) > 100.0   # the actuators worked
    # and the car is not the nominal one: the same controller on it runs differently
    on_nominal = simulate(nominal, make(), road, settings)
    assert np.max(np.abs(on_nominal.states[:, 0] - with_p.states[:, 0])) > 1e-5


def test_native_loop_with_parameters_equals_the_constants_loop() -> None:
    # What ehas compare runs: native code.  The compiled loop with p equals the one with
    # the numbers as constants, bit for bit: gcc -O2 without -ffast-math keeps the order
    # of the operations, and both loops do the same ones.
    plant = Plant(SEED, "eh")
    road = bump_road(20 / 3.6, 0.3, 1e-4, WHEELBASE, start_distance=0.0)
    settings = SimulationSettings(compile="native")
    with_p = simulate(plant, for_plant(Skyhook(SEED), plant), road, settings)
    constants = simulate(constants_plant(plant), for_plant(Skyhook(SEED), plant), road,
                         settings)
    assert with_p.meta["compile"] in ("compiled", "cached")
    assert_same_run(with_p, constants)


def test_one_compile_serves_every_car(tmp_path: Path, monkeypatch) -> None:
    # A fresh cache folder: three cars, one controller design.  The generated C does not
    # contain the cars' numbers, so the first run compiles (the loop chunk and the law that
    # times control_step_time: two libraries) and the others load the same libraries.
    cache = tmp_path / "cache"
    cache.mkdir(mode=0o700)
    monkeypatch.setenv("EHAS_CACHE_DIR", str(cache))
    nominal = Plant(SEED, "eh")
    controller = for_plant(Skyhook(SEED), nominal)
    road = bump_road(20 / 3.6, 0.3, 1e-4, WHEELBASE, start_distance=0.0)
    cars = [SEED, BUILT, BUILT.replace(vehicle={"sprung_mass": 1200.0})]
    runs = [simulate(Plant(c, "eh"), controller, road, SimulationSettings(compile="native"))
            for c in cars]
    assert [r.meta["compile"] for r in runs] == ["compiled", "cached", "cached"]
    libraries = sorted(p.name.rsplit("_", 1)[0] for p in cache.glob("*.so"))
    assert libraries == ["closed_loop_chunk", controller_law(controller).name()]
    # every car ran with its own parameters (heave histories differ pairwise)
    for a in range(3):
        for b in range(a + 1, 3):
            assert np.max(np.abs(runs[a].states[:, 0] - runs[b].states[:, 0])) > 1e-5
