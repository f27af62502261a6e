"""The full car with actuator faults as exogenous inputs: one ODE ``ẋ = f(x, u, q_ext)``.

The fault terms are written once, in the actuator equations
(:class:`~ehas.models.hydraulics.ActuatorFaults`): a stuck spool, a valve lost closed, an
open bypass and the supply-pressure scale, per corner.  :class:`FaultedPlant` feeds them
from extra exogenous channels appended to the road, so that a fault scheduled in time is an
input like the road itself and a faulted run stays one compiled loop (no rebuilding of the
plant at the fault time).  Exogenous layout::

    q_ext = [road (4); stuck (4); closed (4); bypass (4); supply scale (4);
             passthrough (n)]

The ``passthrough`` channels are not used by the plant: they carry what the controller side
reads from the same input (the sensor errors of ``ehas.faults``).

Every fault channel rides on the road input multiplied by :data:`CHANNEL_SCALE`, an exact
power of two, and the plant multiplies it back: the product is exact in floating point,
and the simulator's runaway limit (``runaway_limit`` plus the largest exogenous value) stays
that of the road alone.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ehas.errors import ParameterError
from ehas.models.hydraulics import ActuatorFaults
from ehas.models.plant import Plant

__all__ = ["FaultedPlant", "CHANNEL_SCALE", "N_ROAD", "N_ACTUATOR_CHANNELS"]

CHANNEL_SCALE = 2.0 ** -40
"""Factor of every fault channel on the exogenous input (exact: a power of two)."""
N_ROAD = 4
"""Road heights at the front of the exogenous input."""
N_ACTUATOR_CHANNELS = ActuatorFaults.N_CHANNELS
"""Actuator fault channels: stuck, closed, bypass, supply scale (4 each)."""


class FaultedPlant:
    """A :class:`~ehas.models.plant.Plant` whose actuators take fault inputs (an
    :class:`~ehas.solvers.plant.ODEPlant`).

    Parameters
    ----------
    plant : Plant
        The fault-free plant.  The actuator channels act on ``"eh"`` and ``"two-chamber"``
        actuators; ideal force actuators have no valve or cylinder for them to act on (the
        passthrough channels still serve the sensor faults).
    n_passthrough : int
        Further exogenous channels that the plant ignores (>= 0).
    safe_state_inputs : bool
        The plant takes four more inputs after the valve commands: the bypass requests of
        the fault monitor's safe state (``ehas.design.fullcar.fault_monitor``), 0 or 1 per
        corner.  A request closes that corner's blocking valves between the servo valve and
        the cylinder, as the ``closed`` fault does, and opens its bypass, as the ``bypass``
        fault does (each a logical or with its fault gate): the corner becomes a passive
        damper whatever its spool does.  All 0 leaves the dynamics those of the valve
        commands alone.  EH actuators only.

    Notes
    -----
    With every gate 0 and the supply scale 1 the dynamics are the fault-free plant's
    (``tests/models/test_actuator_faults.py`` checks it).  State, signals, scales and the rest state
    are the plant's; :meth:`equilibrium` takes the road part of ``q0``.
    """

    def __init__(self, plant: Plant, n_passthrough: int = 0, *,
                 safe_state_inputs: bool = False) -> None:
        if not isinstance(plant, Plant):
            raise ParameterError(f"FaultedPlant: plant got {type(plant).__name__}; allowed: "
                                 "ehas.models.plant.Plant")
        if isinstance(n_passthrough, bool) or not isinstance(n_passthrough, int) \
                or n_passthrough < 0:
            raise ParameterError(f"FaultedPlant: n_passthrough got {n_passthrough!r}; "
                                 "allowed: an integer >= 0")
        if safe_state_inputs and plant.kind == "ideal":
            raise ParameterError("FaultedPlant: safe_state_inputs on ideal actuators; "
                                 "allowed: an EH plant (the request opens a bypass valve)")
        self.base = plant
        self.safe_state_inputs = bool(safe_state_inputs)
        self.params = plant.params
        self.kind = plant.kind
        self.n_passthrough = n_passthrough
        self.n_states = plant.n_states
        self.n_inputs = plant.n_inputs + (4 if safe_state_inputs else 0)
        self.n_road = N_ROAD + N_ACTUATOR_CHANNELS + n_passthrough
        self.state_names = plant.state_names
        self.state_units = plant.state_units
        self.recorded_signals = plant.recorded_signals
        self.runaway_indices = plant.runaway_indices
        self.x = ca.SX.sym("x", self.n_states)
        self.u = ca.SX.sym("u", self.n_inputs)
        self.q = ca.SX.sym("q", self.n_road)
        road, faults = self.split(self.q)
        command = self.u[:plant.n_inputs]
        if safe_state_inputs:
            request = self.u[plant.n_inputs:]
            faults = ActuatorFaults(faults.stuck,
                                    faults.closed + request - faults.closed * request,
                                    faults.bypass + request - faults.bypass * request,
                                    faults.supply_scale)
        self._xdot = plant.rhs(self.x, command, road, faults)
        self._signals = plant.signals(self.x, command, road, faults)

    @property
    def name(self) -> str:
        return f"{self.base.name}+faults"

    def split(self, q: ca.SX) -> tuple[ca.SX, ActuatorFaults]:
        """The road heights and the actuator faults of an exogenous input ``q``."""
        channels = q[N_ROAD:N_ROAD + N_ACTUATOR_CHANNELS] / CHANNEL_SCALE
        return q[:N_ROAD], ActuatorFaults.from_vector(channels)

    def dynamics(self) -> ca.Function:
        """casadi.Function ``plant(x, u, q) -> xdot`` (``q``: the exogenous layout)."""
        return ca.Function("plant_faulted", [self.x, self.u, self.q], [self._xdot],
                           ["x", "u", "q"], ["xdot"])

    def signal_function(self) -> ca.Function:
        """The plant's recorded signals at the faulted supply pressure."""
        names = [s.name for s in self.recorded_signals]
        return ca.Function("plant_faulted_signals", [self.x, self.u, self.q], self._signals,
                           ["x", "u", "q"], names)

    def state_scales(self) -> np.ndarray:
        return self.base.state_scales()

    def rest_state(self) -> np.ndarray:
        return self.base.rest_state()

    def equilibrium(self, q0: np.ndarray | None = None,
                    u0: np.ndarray | None = None) -> np.ndarray:
        """The fault-free plant's equilibrium on the road part of ``q0`` (a fault acts from
        its start time on, after the run has started at rest)."""
        road = None if q0 is None else np.asarray(q0, float).reshape(-1)[:N_ROAD]
        return self.base.equilibrium(road, u0)
