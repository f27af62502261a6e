"""The transitional controller protocol ``step(t, Measurement)``, and its one adapter.

Controllers are :class:`~ehas.solvers.block.Block` s now.  This module keeps the older
protocol working while its last users migrate (the QP-MPC of
:mod:`ehas.design.fullcar.mpc`): :func:`legacy_block` turns such a controller into a
block, and the simulator calls it for anything that is not a Block.  It is the only place
that probes a controller for methods.

The older protocol:

A controller has a ``name``, a ``sample_time`` [s] and two methods:

- ``reset(plant_state0)``: called once before a run;
- ``step(t, measurement) -> command``: one sample; the command is held (zero-order hold)
  until the next sample.

A controller may also offer ``casadi_law() -> casadi.Function`` with the signature
``(law_state, plant_state, road) -> (law_state_next, command)`` and
``initial_law_state() -> ndarray``.  Such a controller is compiled into the simulation
loop and can be exported to C; one that does not (OSQP) is called from a Python loop
around the compiled plant.  :class:`CasadiLawController` gives the Python ``step`` of a
law-based controller from its law, so both paths run the very same expressions.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import casadi as ca
import numpy as np

from ehas.errors import ParameterError
from ehas.solvers.block import Block, CasadiBlock, PythonBlock, Signal

__all__ = ["Measurement", "Controller", "LawController", "CasadiLawController",
           "offers_law", "LAW_INPUTS", "LAW_OUTPUTS", "legacy_block"]

LAW_INPUTS = ("law_state", "plant_state", "road")
LAW_OUTPUTS = ("law_state_next", "command")


@dataclass(frozen=True)
class Measurement:
    """What a controller sees at one sample.

    Attributes
    ----------
    state : ndarray
        The full plant state (body states, then actuator states) [SI].
    road : ndarray (4,)
        Road heights under the four wheels now [m].
    road_ahead : callable or None
        ``road_ahead(times) -> (len(times), 4)`` heights at future times.  Only a preview
        controller may use it, and only for the rear wheels, whose road the front wheels
        have already measured (their input is the front track delayed by wheelbase/speed).
    """

    state: np.ndarray
    road: np.ndarray
    road_ahead: Callable[[np.ndarray], np.ndarray] | None = field(default=None, repr=False)


@runtime_checkable
class Controller(Protocol):
    """A sampled controller."""

    name: str
    sample_time: float

    def reset(self, plant_state0: np.ndarray) -> None: ...

    def step(self, t: float, measurement: Measurement) -> np.ndarray: ...


@runtime_checkable
class LawController(Controller, Protocol):
    """A controller whose law is one CasADi function (compiled loop, C export)."""

    def casadi_law(self) -> ca.Function: ...

    def initial_law_state(self) -> np.ndarray: ...


def offers_law(controller: object) -> bool:
    """True when ``controller`` offers a CasADi law."""
    return callable(getattr(controller, "casadi_law", None)) and callable(
        getattr(controller, "initial_law_state", None))


class CasadiLawController:
    """Base class of controllers defined by a CasADi law.

    Subclasses set ``name`` and ``sample_time`` and implement :meth:`casadi_law`
    (and :meth:`initial_law_state` when the law has states).  The Python :meth:`step`
    evaluates the same law numerically.
    """

    name = "law"
    sample_time = 1e-3

    def casadi_law(self) -> ca.Function:  # pragma: no cover - abstract
        raise TypeError(f"{type(self).__name__} must implement casadi_law()")

    def initial_law_state(self) -> np.ndarray:
        return np.zeros(self.casadi_law().size1_in(0))

    def reset(self, plant_state0: np.ndarray) -> None:
        self._law = self.casadi_law()
        self._state = np.asarray(self.initial_law_state(), dtype=float).reshape(-1)

    def step(self, t: float, measurement: Measurement) -> np.ndarray:
        if not hasattr(self, "_law"):
            self.reset(measurement.state)
        nxt, command = self._law(self._state, measurement.state, measurement.road)
        self._state = np.array(nxt, dtype=float).reshape(-1)
        return np.array(command, dtype=float).reshape(-1)


def _ports(n_x: int, n_road: int, n_u: int) -> tuple[list[Signal], list[Signal]]:
    return ([Signal("plant_state", n_x, "-"), Signal("road", n_road, "m")],
            [Signal("command", n_u, "-")])


class _LegacyPythonBlock(PythonBlock):
    """A ``step(t, Measurement)`` controller as a Python block (transitional)."""

    def __init__(self, controller: Controller, n_x: int, n_road: int, n_u: int) -> None:
        ins, outs = _ports(n_x, n_road, n_u)
        ins.append(Signal("road_ahead", 0, "m"))
        super().__init__(str(controller.name), float(controller.sample_time), ins, outs)
        self.controller = controller
        self._calls = 0

    def reset(self) -> None:
        self._calls = 0
        self.controller.reset(np.zeros(0))

    def step(self, x: np.ndarray, *u: Any) -> tuple[np.ndarray, ...]:
        state, road, ahead = u
        t = self._calls * float(self.sample_time)  # type: ignore[arg-type]
        self._calls += 1
        cmd = self.controller.step(t, Measurement(state=np.asarray(state, float),
                                                  road=np.asarray(road, float),
                                                  road_ahead=ahead))
        return x, np.asarray(cmd, dtype=float).reshape(-1)

    def evaluation_times(self) -> np.ndarray | None:
        own = getattr(self.controller, "evaluation_times", None)
        return np.asarray(own()) if callable(own) else None


def legacy_block(controller: Any, *, n_states: int, n_road: int = 4,
                 n_commands: int = 4) -> Block:
    """A Block for a controller of the transitional ``step(t, Measurement)`` protocol.

    A :class:`LawController` (``casadi_law`` and ``initial_law_state``) becomes a
    :class:`~ehas.solvers.block.CasadiBlock` of its law; any other :class:`Controller` a
    Python block with the inputs ``plant_state`` (``n_states``), ``road`` (``n_road``) and
    ``road_ahead``, and the output ``command`` (``n_commands``).

    Raises
    ------
    ParameterError
        If ``controller`` follows neither protocol.
    """
    if isinstance(controller, Block):
        return controller
    if offers_law(controller):
        law = controller.casadi_law()
        ins, outs = _ports(law.size1_in(1), law.size1_in(2), law.size1_out(1))
        return CasadiBlock(law, ins, outs, float(controller.sample_time),
                           x0=np.asarray(controller.initial_law_state(), float),
                           name=str(controller.name))
    if isinstance(controller, Controller):
        return _LegacyPythonBlock(controller, n_states, n_road, n_commands)
    raise ParameterError(f"controller: got {type(controller).__name__}; allowed: a Block "
                         "(ehas.solvers.block) or, transitionally, a controller with "
                         "step(t, Measurement)")
