"""Force controllers and the cascade that runs them through the actuators.

Every active controller of ehas decides *forces*: a :class:`ForceController` offers
``force_law() -> casadi.Function`` with the signature
``(law_state, body_state (14), road (4)) -> (law_state_next, force (4))``.
:func:`for_plant` turns it into a controller of a given plant:

- ideal actuators: the force is the command;
- EH actuators: per corner, a force loop turns the desired force into a valve command.

The force loop has two parts:

1. **Feedback** on the force error, any :class:`ForceFeedback`: a CasADi function
   ``(state, force_error (4)) -> (state_next, command (4))`` in valve-command units; the
   fractional-order PID of :mod:`ehas.design.fopid` or the plain :class:`PIForceLoop`.
2. **Valve servo** (:class:`ValveServo`, model-based, derived from the plant by CasADi):
   the spool opening whose flow follows the measured stroke rate (the inverse valve
   model), its rate through the spool lag (phase lead that inverts the first-order spool
   lag, with the stroke acceleration from the model), and optional spool-position
   feedback.  The hydraulic stiffness α A_p² is 7.6e7 N/m for the seed set: without the
   flow feed-forward the closed cylinder is a rigid strut, and the feedback alone cannot
   make it soft through a 33 ms spool lag.

The spool demand is ``x_vd = x_flow(ṡ, U) + k_v · feedback``; the command is
``i = (x_vd + τ ẋ_flow + τ g_s (x_vd − x_v)) / k_v``, saturated at the valve limit.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import casadi as ca
import numpy as np

from ehas.design.fullcar.force_fopid import default_force_fopid
from ehas.errors import ParameterError
from ehas.models.hydraulics import LoadPressureCylinder, flow_gain
from ehas.models.params import HydraulicParams
from ehas.models.plant import Plant
from ehas.models.vehicle import N_BODY_STATES
from ehas.solvers.protocol import CasadiLawController
from ehas.validation import non_negative, positive

__all__ = ["ForceController", "ForceFeedback", "PIForceLoop", "PIForceLoopSettings",
           "ValveServo", "CascadeController", "for_plant", "force_law_function"]


class ForceController(Protocol):
    """A controller that decides the four actuator forces."""

    name: str
    sample_time: float

    def force_law(self) -> ca.Function: ...

    def initial_law_state(self) -> np.ndarray: ...


def force_law_function(name: str, n_state: int,
                       body: Callable[[ca.SX, ca.SX, ca.SX], tuple[ca.SX, ca.SX]],
                       options: dict | None = None) -> ca.Function:
    """A :class:`ForceController` law from ``body(law_state, body_state, road)``.

    ``body`` returns ``(law_state_next, force)``; the result has the protocol's signature
    ``(law_state (n_state), body_state (14), road (4)) -> (law_state_next, force (4))``.
    """
    c = ca.SX.sym("law_state", n_state)
    xb = ca.SX.sym("body_state", N_BODY_STATES)
    q = ca.SX.sym("road", 4)
    c_next, force = body(c, xb, q)
    return ca.Function(name, [c, xb, q], [c_next, force], ["law_state", "body_state", "road"],
                       ["law_state_next", "force"], options or {})


class ForceFeedback(Protocol):
    """Feedback on the force error, ``(state, error) -> (state_next, command)``."""

    name: str

    def casadi_step(self) -> ca.Function: ...

    def initial_state(self) -> np.ndarray: ...


@dataclass(frozen=True)
class PIForceLoopSettings:
    """Gains of the plain force-tracking PI.

    The command-to-force path is ``U/i ≈ K_f / (s (τ s + 1))`` with the flow gain
    K_f (:func:`flow_gain`).  The proportional gain places the crossover at ``crossover``
    rad/s, the integral corner at ``integral_ratio`` times it.
    """

    crossover: float = 60.0
    """Target loop crossover [rad/s]."""
    integral_ratio: float = 0.2
    """Integral corner as a fraction of the crossover [-]."""
    dt: float = 1e-3
    """Sample time [s]."""

    def __post_init__(self) -> None:
        for name in ("crossover", "dt"):
            positive("PIForceLoopSettings", name, getattr(self, name))
        if not (0 <= self.integral_ratio < 1):
            raise ParameterError("PIForceLoopSettings.integral_ratio must be in [0, 1), got "
                                 f"{self.integral_ratio!r}")


class PIForceLoop:
    """Plain force-tracking PI per corner (the baseline feedback, before the FOPID).

    ``i = k_p e + ∫ k_i e dt``, with clamping anti-windup at the valve command limit.
    """

    name = "pi"

    def __init__(self, hydraulics: HydraulicParams,
                 settings: PIForceLoopSettings | None = None) -> None:
        self.hydraulics = hydraulics
        self.settings = settings or PIForceLoopSettings()
        self.kp = self.settings.crossover / flow_gain(hydraulics)
        self.ki = self.kp * self.settings.crossover * self.settings.integral_ratio

    def initial_state(self) -> np.ndarray:
        return np.zeros(4)

    def casadi_step(self) -> ca.Function:
        s = ca.SX.sym("integral", 4)
        err = ca.SX.sym("force_error", 4)
        limit = self.hydraulics.command_limit
        raw = self.kp * err + s
        cmd = ca.fmin(ca.fmax(raw, -limit), limit)
        winding = ca.logic_or(ca.logic_and(raw > limit, err > 0),
                              ca.logic_and(raw < -limit, err < 0))
        s_next = ca.if_else(winding, s, s + self.ki * self.settings.dt * err)
        return ca.Function("pi_force_loop", [s, err], [s_next, cmd],
                           ["state", "force_error"], ["state_next", "command"])


@dataclass(frozen=True)
class ValveServo:
    """Model-based valve servo of the force loop (see the module docstring)."""

    lead: bool = True
    """Invert the spool lag: add τ ẋ_flow, with the stroke acceleration from the model."""
    spool_gain: float = 1000.0
    """Spool-position feedback g_s [1/s] (0: none).  Needs the spool position (the LVDT of
    a servo valve).  The default was chosen by measurement: on the seed set with zero force
    demand on ISO-C at 72 km/h, the RMS heave acceleration through the EH actuators is
    2.03 m/s² without it, 1.20 with 300 1/s and 0.76 with 1000 1/s (passive car 0.60);
    the spool loop pole −(1/τ + g_s) stays within the 1 kHz sampling limit."""

    def __post_init__(self) -> None:
        non_negative("ValveServo", "spool_gain", self.spool_gain, unit="1/s")

    def command(self, plant: Plant, x: ca.SX, q: ca.SX, feedback: ca.SX) -> ca.SX:
        """Valve command from the plant state, the road and the feedback command."""
        h = plant.params.hydraulics
        xb = x[:N_BODY_STATES]
        xa = x[N_BODY_STATES:]
        force = plant.force(x, ca.SX.zeros(4))
        rate = plant.car.deflection_rates(xb)
        rate_sym = ca.SX.sym("stroke_rate", 4)
        force_sym = ca.SX.sym("force", 4)
        flow = LoadPressureCylinder(h).flow_spool(rate_sym, force_sym)
        flow_fn = ca.Function("flow_spool", [rate_sym, force_sym],
                              [flow, ca.jacobian(flow, rate_sym)])
        x_flow, d_flow = flow_fn(rate, force)
        demand = x_flow + h.valve_gain * feedback
        lead = ca.SX.zeros(4)
        if self.lead:
            acc = plant.car.rhs(xb, force, q)
            rate_dot = ca.mtimes(plant.car.corner_map(xb[0:3]), acc[7:10]) - acc[10:14]
            lead = h.spool_time_constant * ca.mtimes(d_flow, rate_dot)
        servo = h.spool_time_constant * self.spool_gain * (
            demand - plant.actuator.spool_position(xa))
        raw = (demand + lead + servo) / h.valve_gain
        return ca.fmin(ca.fmax(raw, -h.command_limit), h.command_limit)


class CascadeController(CasadiLawController):
    """A force controller composed with a plant (and its inner force loop).

    The law state is ``[outer state, inner state]``.  ``inner`` defaults as in
    :func:`for_plant`.
    """

    def __init__(self, outer: ForceController, plant: Plant,
                 inner: ForceFeedback | None = None, servo: ValveServo | None = None) -> None:
        self.outer = outer
        self.plant = plant
        if plant.kind == "ideal":
            inner = None
        elif inner is None:
            inner = default_force_fopid(plant.params, dt=outer.sample_time)
        self.inner = inner
        self.servo = servo or ValveServo()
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
            c_inner_next, feedback = inner(c[n_outer:], desired - measured)
            command = self.servo.command(self.plant, x, q, feedback)
            law = ca.Function(f"law_{_cname(self.name)}", [c, x, q],
                              [ca.vertcat(c_outer_next, c_inner_next), command],
                              ["law_state", "plant_state", "road"],
                              ["law_state_next", "command"])
        self._law_cache = law
        return law


def _cname(name: str) -> str:
    return "".join(ch if ch.isalnum() else "_" for ch in name)


def for_plant(outer: ForceController, plant: Plant, inner: ForceFeedback | None = None,
              servo: ValveServo | None = None) -> CascadeController:
    """The controller that runs ``outer`` on ``plant``.

    For EH plants the force loop is ``inner`` with the valve servo ``servo`` (default
    :class:`ValveServo`).  The default ``inner`` is the tuned fractional-order PID of
    :func:`ehas.design.fullcar.force_fopid.default_force_fopid`, discretised at
    ``outer.sample_time``; the plain :class:`PIForceLoop` must be asked for by name (on the
    seed set it leaves ~9 Hz loop modes at ζ ≈ 0.06–0.09, and ζ ≈ 0.008 at ~5 Hz with 20 %
    less flow gain).
    """
    return CascadeController(outer, plant, inner, servo)
