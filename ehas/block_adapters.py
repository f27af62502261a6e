"""Blocks (:mod:`ehas.solvers.block`) as controllers of the studies and the checks.

A user's design enters :func:`ehas.studies.compare`, :func:`~ehas.studies.run_one` and
``ehas check`` as a :class:`~ehas.solvers.block.Block` of one of two shapes:

* a **force law** of the full car: inputs ``body_state`` (14) and ``road`` (4), output
  ``force`` (4) [N], a :class:`~ehas.solvers.block.CasadiBlock`.  It runs through the force
  loop on the EH plant, or alone on the ideal plant, like the built-in force laws; it can
  be linearised and exported;
* a **controller** of the plant: inputs ``plant_state`` and ``road`` (and, for a Python
  block, optionally ``road_ahead``), output ``command``.  A CasADi one is compiled into
  the simulation loop; a Python one is stepped from the Python loop.

:func:`as_controller` turns such a block into the object the simulator drives; any other
shape raises :class:`~ehas.errors.ParameterError` naming the ports it found.
"""

from __future__ import annotations

from collections.abc import Callable

import casadi as ca
import numpy as np

from ehas.errors import ParameterError
from ehas.models.vehicle import N_BODY_STATES
from ehas.solvers.block import STATE_OUT, Block, CasadiBlock
from ehas.solvers.protocol import CasadiLawController, Measurement

__all__ = ["BlockForceLaw", "BlockLawController", "BlockStepController", "as_controller",
           "FORCE_LAW_INPUTS", "CONTROLLER_INPUTS"]

FORCE_LAW_INPUTS = frozenset({"body_state", "road"})
"""Inputs of a full-car force-law block (output ``force``)."""
CONTROLLER_INPUTS = frozenset({"plant_state", "road"})
"""Inputs of a plant controller block (output ``command``; a Python block may add
``road_ahead``)."""


def _sample_time(block: Block, default: float) -> float:
    return default if block.sample_time is None else float(block.sample_time)


def _call(block: CasadiBlock, x: ca.SX, inputs: dict[str, ca.SX]) -> dict[str, ca.SX]:
    """The block's step function evaluated on symbols, by signal name."""
    return block.step_function().call({"x": x, **inputs})


class BlockForceLaw:
    """A force-law CasADi block as a force controller (``force_law()``)."""

    def __init__(self, block: CasadiBlock, sample_time: float) -> None:
        self.block = block
        self.name = block.name
        self.sample_time = _sample_time(block, sample_time)

    def initial_law_state(self) -> np.ndarray:
        """The block's initial state."""
        return self.block.initial_state()

    def force_law(self) -> ca.Function:
        """``(law_state, body_state (14), road (4)) -> (law_state_next, force (4))``."""
        c = ca.SX.sym("law_state", self.block.n_states)
        xb = ca.SX.sym("body_state", N_BODY_STATES)
        q = ca.SX.sym("road", 4)
        out = _call(self.block, c, {"body_state": xb, "road": q})
        return ca.Function(f"force_{_cname(self.name)}", [c, xb, q],
                           [out[STATE_OUT], out["force"]],
                           ["law_state", "body_state", "road"], ["law_state_next", "force"])


class BlockLawController(CasadiLawController):
    """A plant controller CasADi block as a law controller (compiled loop, C export)."""

    def __init__(self, block: CasadiBlock, sample_time: float, n_plant_states: int) -> None:
        self.block = block
        self.name = block.name
        self.sample_time = _sample_time(block, sample_time)
        self._n = int(n_plant_states)
        self._law: ca.Function | None = None

    def initial_law_state(self) -> np.ndarray:
        return self.block.initial_state()

    def casadi_law(self) -> ca.Function:
        c = ca.SX.sym("law_state", self.block.n_states)
        x = ca.SX.sym("plant_state", self._n)
        q = ca.SX.sym("road", 4)
        out = _call(self.block, c, {"plant_state": x, "road": q})
        return ca.Function(f"law_{_cname(self.name)}", [c, x, q],
                           [out[STATE_OUT], out["command"]],
                           ["law_state", "plant_state", "road"], ["law_state_next", "command"])


class BlockStepController:
    """A plant controller Python block, stepped from the simulator's Python loop."""

    def __init__(self, block: Block, sample_time: float) -> None:
        self.block = block
        self.name = block.name
        self.sample_time = _sample_time(block, sample_time)
        self._x = block.initial_state()

    def reset(self, plant_state0: np.ndarray) -> None:
        self.block.reset()
        self._x = self.block.initial_state()

    def step(self, t: float, measurement: Measurement) -> np.ndarray:
        ahead = measurement.road_ahead
        values: dict[str, object] = {"plant_state": measurement.state,
                                     "road": measurement.road}
        if ahead is not None:
            values["road_ahead"] = _relative(ahead, t)
        args = [values[name] for name in self.block.input_names]
        out = self.block.step(self._x, *args)
        self._x = np.asarray(out[0], dtype=float).reshape(-1)
        return np.asarray(out[1 + self.block.output_names.index("command")],
                          dtype=float).reshape(-1)


def _relative(road_ahead: Callable[[np.ndarray], np.ndarray], t: float
              ) -> Callable[[np.ndarray], np.ndarray]:
    """The block convention: road heights at times relative to now [s]."""
    return lambda times: road_ahead(t + np.asarray(times, dtype=float))


def _cname(name: str) -> str:
    return "".join(ch if ch.isalnum() else "_" for ch in name)


def as_controller(block: Block, *, sample_time: float, n_plant_states: int,
                  field: str = "controller") -> BlockForceLaw | BlockLawController | \
        BlockStepController:
    """The simulator-side controller of a force-law or plant-controller block.

    Parameters
    ----------
    block : Block
    sample_time : float
        Period [s] used for a block without its own (a static block).
    n_plant_states : int
        State size of the plant a CasADi controller block will drive.
    field : str
        Names the argument in error messages.
    """
    ins, outs = set(block.input_names), block.output_names
    if outs == ("force",) and ins == FORCE_LAW_INPUTS:
        if not isinstance(block, CasadiBlock):
            raise ParameterError(f"{field}: force-law block {block.name!r} is a Python block; "
                                 "allowed: a CasadiBlock force law, or a Python block from "
                                 "plant_state and road to command")
        return BlockForceLaw(block, sample_time)
    if outs == ("command",) and CONTROLLER_INPUTS <= ins <= CONTROLLER_INPUTS | {"road_ahead"}:
        if isinstance(block, CasadiBlock) and "road_ahead" not in ins:
            return BlockLawController(block, sample_time, n_plant_states)
        return BlockStepController(block, sample_time)
    raise ParameterError(f"{field}: block {block.name!r} has inputs {sorted(ins)} and outputs "
                         f"{list(outs)}; allowed: (body_state, road) -> force, or "
                         "(plant_state, road[, road_ahead]) -> command")
