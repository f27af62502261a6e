"""The one rule for what a study accepts as a controller (issue #11): a Block, or a
:class:`~ehas.solvers.protocol.ControllerDesign` (``name``, ``sample_time``, ``block()``).
Objects of the removed ``step(t, measurement)`` protocol are refused with a typed error."""

from __future__ import annotations

import numpy as np
import pytest

from ehas.design.fullcar.baselines import LQR, Passive, Skyhook
from ehas.design.fullcar.force_loop import for_plant
from ehas.errors import ParameterError
from ehas.models.params import load_preset
from ehas.models.plant import Plant
from ehas.models.road import bump_road
from ehas.solvers.block import Block
from ehas.solvers.integrate import simulate
from ehas.solvers.protocol import ControllerDesign
from ehas.studies import (
    StudyConfig,
    _force_feedback,
    _law_state_names,
    build_controller,
    resolve_controller,
)

SEED = load_preset("seed")


class OldStepController:
    """The removed protocol: reset(x0) and step(t, measurement)."""

    name = "old"
    sample_time = 1e-3

    def reset(self, plant_state0: np.ndarray) -> None:
        pass

    def step(self, t: float, measurement: object) -> np.ndarray:
        return np.zeros(4)


def test_built_in_designs_are_controller_designs_and_blocks_are_not() -> None:
    for design in (Passive(), Skyhook(SEED), LQR(SEED)):
        assert isinstance(design, ControllerDesign)
        assert isinstance(design.block(), Block)
        assert not isinstance(design.block(), ControllerDesign)  # the rule is unambiguous
    assert not isinstance(OldStepController(), ControllerDesign)


def test_a_design_and_its_block_build_the_same_closed_loop() -> None:
    # the design is turned into its block, then into the same force-loop composition
    config = StudyConfig()
    from_design, plant = build_controller(Skyhook(config.params), config)
    from_block, _ = build_controller(Skyhook(config.params).block(), config)
    assert from_design.name == from_block.name == "skyhook"
    x = np.linspace(-1.0, 1.0, from_design.n_states)
    args = [x, np.linspace(0.0, 0.1, plant.n_states), np.full(4, 0.01)]
    for a, b in zip(from_design.step(*args), from_block.step(*args), strict=True):
        np.testing.assert_array_equal(a, b)  # same expressions: bit-identical


def test_old_step_protocol_is_refused_with_a_typed_error() -> None:
    plant = Plant(SEED, "ideal")
    road = bump_road(20 / 3.6, 1.0, 1e-4, SEED.vehicle.wheelbase)
    with pytest.raises(ParameterError, match="allowed: a Block"):
        simulate(plant, OldStepController(), road)
    with pytest.raises(ParameterError, match="allowed"):
        build_controller(OldStepController(), StudyConfig())
    # a Block still runs
    assert simulate(plant, for_plant(Passive(), plant), road, duration=0.01).states.size > 0


@pytest.mark.parametrize("name, held, adaptive", [("rmpc-nominal", 4, 0), ("skyhook", 0, 0)])
def test_law_state_names_know_the_design_and_the_force_loop(name: str, held: int,
                                                            adaptive: int) -> None:
    # The exported README names every law state: the force-rate RMPC's four held forces,
    # then the FOPID force loop, per corner 2·(len(sos_i) + len(sos_d)) + 1 states (integral
    # and derivative filters, anti-windup memory); recognised by isinstance, not probing.
    config = StudyConfig()
    outer, plant, _ = resolve_controller(name, config)
    inner = _force_feedback(config, plant)
    ctrl, _ = build_controller(name, config, outer=outer, plant=plant)
    names = _law_state_names(outer, inner, ctrl.initial_state().size)
    per_corner = 2 * (len(inner.sos_i) + len(inner.sos_d)) + 1
    assert [n for n in names if n.startswith("held_force.")] == [
        f"held_force.{c}" for c in ("FL", "FR", "RL", "RR")][:held]
    assert sum(n.startswith("force_loop.") for n in names) == 4 * per_corner
    assert len(names) == held + adaptive + 4 * per_corner == ctrl.initial_state().size
