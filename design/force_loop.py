"""Force controllers and the cascade that runs them through the actuators.

Every active controller of ehas decides *forces*: a :class:`ForceController` offers
``force_law() -> casadi.Function`` with the signature
``(law_state, body_state (14), road (4)) -> (law_state_next, force (4))``.
:func:`for_plant` turns it into a controller of a given plant:

- ideal actuators: the force is the command;
- EH actuators: an inner force loop per corner turns the desired force into a valve
  command, from the measured actuator force and the measured stroke rate.

The inner loop is any :class:`InnerLoop`: a function
``(inner_state, force_error (4), stroke_rate (4), force (4)) -> (inner_state_next,
valve_command (4))``.  :class:`PIForceLoop` is the plain force-tracking PI with the
inverse-valve flow feed-forward; the fractional-order PID of :mod:`ehas.design.fopid`
closes the same loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import casadi as ca
import numpy as np

from ehas.errors import ParameterError
from ehas.models.hydraulics import LoadPressureCylinder
from ehas.models.params import HydraulicParams
from ehas.models.plant import Plant
from ehas.models.vehicle import N_BODY_STATES
from ehas.solvers.protocol import CasadiLawController

__all__ = ["ForceController", "InnerLoop", "PIForceLoop", "PIForceLoopSettings",
           "CascadeController", "for_plant", "flow_feedforward"]


class ForceController(Protocol):
    """A controller that decides the four actuator forces."""

    name: str
    sample_time: float

    def force_law(self) -> ca.Function: ...

    def initial_law_state(self) -> np.ndarray: ...


class InnerLoop(Protocol):
    """A per-corner force loop: desired force error → valve command."""

    name: str

    def casadi_step(self) -> ca.Function: ...

    def initial_state(self) -> np.ndarray: ...


def flow_feedforward(hydraulics: HydraulicParams, stroke_rate: ca.SX, force: ca.SX) -> ca.SX:
    """Valve command whose flow follows the stroke rate (see
    :meth:`~ehas.models.hydraulics.LoadPressureCylinder.flow_command`)."""
    return LoadPressureCylinder(hydraulics).flow_command(stroke_rate, force)


@dataclass(frozen=True)
class PIForceLoopSettings:
    """Gains of the plain force-tracking PI.

    The command-to-force path is ``U/i ≈ K_f / (s (τ s + 1))`` with the flow gain
    ``K_f = k_v γ A_p √P_s``.  The default proportional gain places the crossover at
    ``crossover`` rad/s (below the spool corner 1/τ), the integral corner a fifth of it.
    """

    crossover: float = 15.0
    """Target loop crossover [rad/s]."""
    integral_ratio: float = 0.2
    """Integral corner as a fraction of the crossover [-]."""
    feedforward: bool = True
    """Add the inverse-valve flow feed-forward of the measured stroke rate."""
    dt: float = 1e-3
    """Sample time [s]."""

    def __post_init__(self) -> None:
        for name in ("crossover", "dt"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ParameterError(f"PIForceLoopSettings.{name} must be > 0, got {v!r}")
        if not (0 <= self.integral_ratio < 1):
            raise ParameterError("PIForceLoopSettings.integral_ratio must be in [0, 1), got "
                                 f"{self.integral_ratio!r}")


class PIForceLoop:
    """Force-tracking PI per corner, with flow feed-forward and clamping anti-windup.

    ``i = k_p e + ∫ k_i e dt + i_ff``; the integrator holds while the command saturates
    in the direction of the error.
    """

    name = "pi"

    def __init__(self, hydraulics: HydraulicParams,
                 settings: PIForceLoopSettings | None = None) -> None:
        self.hydraulics = hydraulics
        self.settings = settings or PIForceLoopSettings()
        h = hydraulics
        flow_gain = h.valve_gain * h.gamma * h.piston_area * math.sqrt(h.supply_pressure)
        self.kp = self.settings.crossover / flow_gain
        self.ki = self.kp * self.settings.crossover * self.settings.integral_ratio

    def initial_state(self) -> np.ndarray:
        return np.zeros(4)

    def casadi_step(self) -> ca.Function:
        s = ca.SX.sym("integral", 4)
        err = ca.SX.sym("force_error", 4)
        rate = ca.SX.sym("stroke_rate", 4)
        force = ca.SX.sym("force", 4)
        limit = self.hydraulics.command_limit
        ff = flow_feedforward(self.hydraulics, rate, force) if self.settings.feedforward \
            else ca.SX.zeros(4)
        raw = self.kp * err + s + ff
        cmd = ca.fmin(ca.fmax(raw, -limit), limit)
        winding = ca.logic_or(ca.logic_and(raw > limit, err > 0),
                              ca.logic_and(raw < -limit, err < 0))
        s_next = ca.if_else(winding, s, s + self.ki * self.settings.dt * err)
        return ca.Function("pi_force_loop", [s, err, rate, force], [s_next, cmd],
                           ["inner_state", "force_error", "stroke_rate", "force"],
                           ["inner_state_next", "command"])


class CascadeController(CasadiLawController):
    """A force controller composed with a plant (and its inner force loop).

    The law state is ``[outer state, inner state]``.
    """

    def __init__(self, outer: ForceController, plant: Plant,
                 inner: InnerLoop | None = None) -> None:
        self.outer = outer
        self.plant = plant
        if plant.kind == "ideal":
            inner = None
        elif inner is None:
            inner = PIForceLoop(plant.params.hydraulics)
        self.inner = inner
        suffix = "@ideal" if plant.kind == "ideal" else ""
        self.name = f"{outer.name}{suffix}"
        self.sample_time = outer.sample_time
        self._law_cache: ca.Function | None = None

    def initial_law_state(self) -> np.ndarray:
        parts = [np.asarray(self.outer.initial_law_state(), float).reshape(-1)]
        if self.inner is not None:
            parts.append(np.asarray(self.inner.initial_state(), float).reshape(-1))
        return np.concatenate(parts)

    def casadi_law(self) -> ca.Function:
        if self._law_cache is not None:
            return self._law_cache
        outer = self.outer.force_law()
        n_outer = outer.size1_in(0)
        x = ca.SX.sym("plant_state", self.plant.n_states)
        q = ca.SX.sym("road", 4)
        xb = x[:N_BODY_STATES]
        if self.inner is None:
            c = ca.SX.sym("law_state", n_outer)
            c_next, force = outer(c, xb, q)
            law = ca.Function(f"law_{_cname(self.name)}", [c, x, q], [c_next, force],
                              ["law_state", "plant_state", "road"],
                              ["law_state_next", "command"])
        else:
            inner = self.inner.casadi_step()
            n_inner = inner.size1_in(0)
            c = ca.SX.sym("law_state", n_outer + n_inner)
            c_outer_next, desired = outer(c[:n_outer], xb, q)
            measured = self.plant.force(x, ca.SX.zeros(4))
            rate = self.plant.car.deflection_rates(xb)
            c_inner_next, command = inner(c[n_outer:], desired - measured, rate, measured)
            law = ca.Function(f"law_{_cname(self.name)}", [c, x, q],
                              [ca.vertcat(c_outer_next, c_inner_next), command],
                              ["law_state", "plant_state", "road"],
                              ["law_state_next", "command"])
        self._law_cache = law
        return law


def _cname(name: str) -> str:
    return "".join(ch if ch.isalnum() else "_" for ch in name)


def for_plant(outer: ForceController, plant: Plant,
              inner: InnerLoop | None = None) -> CascadeController:
    """The controller that runs ``outer`` on ``plant`` (through ``inner`` for EH plants)."""
    return CascadeController(outer, plant, inner)
