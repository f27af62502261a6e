"""Force laws as blocks, and the cascade that runs them through the actuators.

Every active controller of ehas decides *forces*: a **force law** is a
:class:`~ehas.solvers.block.Block` with the inputs ``body_state`` (14) and ``road`` (4) [m]
and the output ``force`` (4) [N] (:func:`force_law_block`).  :func:`for_plant` composes it
with a plant's actuators into a controller block (inputs ``plant_state``, ``road``; output
``command``), by :func:`~ehas.solvers.block.connect`:

- ideal actuators: the force is the command;
- EH actuators: per corner, the **force loop** block (:func:`force_loop_block`: desired
  force, plant state and road in, valve command out) turns the desired force into a valve
  command.

The force loop is the composition of three blocks:

1. the force error ``force − U(x)`` (the measured actuator forces);
2. **feedback** on the force error (:func:`feedback_block` of any :class:`ForceFeedback`,
   a CasADi function ``(state, force_error (4)) -> (state_next, command (4))`` in
   valve-command units): the fractional-order PID of :mod:`ehas.design.fopid` or the plain
   :class:`PIForceLoop`;
3. the **valve servo** (:class:`ValveServo`, model-based, derived from the plant by CasADi):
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
from typing import Protocol, runtime_checkable

import casadi as ca
import numpy as np

from ehas.design.fullcar.force_fopid import default_force_fopid
from ehas.errors import ParameterError
from ehas.models.hydraulics import LoadPressureCylinder, flow_gain
from ehas.models.params import HydraulicParams
from ehas.models.plant import Plant
from ehas.models.vehicle import BODY_STATE_NAMES, BODY_STATE_UNITS, N_BODY_STATES
from ehas.solvers.block import Block, CasadiBlock, Signal, connect, static_block
from ehas.solvers.plant import state_signal
from ehas.validation import non_negative, positive

__all__ = ["ForceController", "ForceLawDesign", "ForceFeedback", "PIForceLoop",
           "PIForceLoopSettings", "ValveServo", "for_plant",
           "force_law_function", "force_law_block", "force_block", "feedback_block",
           "force_loop_block", "body_state_block", "BODY_STATE", "ROAD", "FORCE"]

BODY_STATE = Signal("body_state", N_BODY_STATES, "mixed", units=BODY_STATE_UNITS,
                    labels=BODY_STATE_NAMES)
"""Input port of a force law: the 14 body states."""
ROAD = Signal("road", 4, "m")
"""Road heights under the four wheels [m]."""
FORCE = Signal("force", 4, "N")
"""Output port of a force law (input of the force loop): the four actuator forces [N]."""


@runtime_checkable
class ForceController(Protocol):
    """A force law as a bare function (``force_law()``) and its initial state; its block
    is :func:`force_block`."""

    name: str
    sample_time: float

    def force_law(self) -> ca.Function: ...

    def initial_law_state(self) -> np.ndarray: ...


class ForceLawDesign(Protocol):
    """A designed force law that gives its block (Passive, Skyhook, LQR, RMPCController)."""

    name: str
    sample_time: float

    def block(self) -> Block: ...


def force_law_block(name: str, n_state: int,
                    body: Callable[[ca.SX, ca.SX, ca.SX], tuple[ca.SX, ca.SX]],
                    sample_time: float, *, x0: np.ndarray | None = None,
                    options: dict | None = None) -> CasadiBlock:
    """A force-law block from ``body(law_state, body_state, road) -> (law_state_next,
    force)`` (see :func:`force_law_function`)."""
    fun = force_law_function(f"force_{_cname(name)}", n_state, body, options)
    return CasadiBlock(fun, [BODY_STATE, ROAD], [FORCE], sample_time, x0=x0, name=name)


def force_block(law: ForceController) -> CasadiBlock:
    """The block of a :class:`ForceController` (its ``force_law()`` and initial state)."""
    return CasadiBlock(law.force_law(), [BODY_STATE, ROAD], [FORCE], law.sample_time,
                       x0=np.asarray(law.initial_law_state(), float), name=law.name)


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


def _cname(name: str) -> str:
    return "".join(ch if ch.isalnum() else "_" for ch in name)


def body_state_block(plant: Plant) -> CasadiBlock:
    """Static block ``plant_state -> body_state`` (the first 14 states)."""
    return static_block("body_state_of_plant", [state_signal(plant)], [BODY_STATE],
                        lambda x: x[:N_BODY_STATES])


def feedback_block(feedback: ForceFeedback, sample_time: float, unit: str = "A"
                   ) -> CasadiBlock:
    """The force feedback as a block: ``force_error`` (4) [N] -> ``feedback`` (4) [unit]."""
    return CasadiBlock(feedback.casadi_step(), [Signal("force_error", 4, "N")],
                       [Signal("feedback", 4, unit)], sample_time,
                       x0=np.asarray(feedback.initial_state(), float), name=feedback.name)


def force_loop_block(plant: Plant, feedback: ForceFeedback, sample_time: float,
                     servo: ValveServo | None = None) -> Block:
    """The EH force loop: ``force`` (desired, N), ``plant_state``, ``road`` -> ``command``.

    The composition (:func:`~ehas.solvers.block.connect`) of the force error, the feedback
    (:func:`feedback_block`) and the valve servo; its state is the feedback's.
    """
    if plant.kind == "ideal":
        raise ParameterError("force_loop_block: plant has ideal actuators; allowed: an EH "
                             "plant ('eh' or 'two-chamber')")
    servo = servo or ValveServo()
    x_port = state_signal(plant)
    unit = plant.actuator.command_unit
    error = static_block("force_error", [FORCE, x_port], [Signal("force_error", 4, "N")],
                         lambda f, x: f - plant.force(x, ca.SX.zeros(4)))
    valve = static_block("valve_servo", [x_port, ROAD, Signal("feedback", 4, unit)],
                         [Signal("command", 4, unit)],
                         lambda x, q, fb: servo.command(plant, x, q, fb))
    return connect([error, feedback_block(feedback, sample_time, unit), valve],
                   inputs=["force", "plant_state", "road"], outputs=["command"],
                   name="force_loop")


def for_plant(outer: Block | ForceLawDesign, plant: Plant,
              inner: ForceFeedback | None = None, servo: ValveServo | None = None) -> Block:
    """The controller block that runs the force law ``outer`` on ``plant``.

    ``outer`` is a force-law block or a design that gives one (``outer.block()``).  For EH
    plants the force loop is ``inner`` with the valve servo ``servo`` (default
    :class:`ValveServo`), composed by :func:`force_loop_block`.  The default ``inner`` is
    the tuned fractional-order PID of
    :func:`ehas.design.fullcar.force_fopid.default_force_fopid`, discretised at the law's
    sample time; the plain :class:`PIForceLoop` must be asked for by name (on the seed set
    it leaves ~9 Hz loop modes at ζ ≈ 0.06–0.09, and ζ ≈ 0.008 at ~5 Hz with 20 % less
    flow gain).

    Returns a new block named ``outer.name`` (plus ``"@ideal"`` on ideal actuators), state
    ``[law state, force-loop state]``, inputs ``plant_state``, ``road``, output
    ``command``.
    """
    law = outer if isinstance(outer, Block) else outer.block()
    dt = law.sample_time
    if dt is None:
        raise ParameterError(f"for_plant: force law {law.name!r} has no sample time")
    select = body_state_block(plant)
    if plant.kind == "ideal":
        unit = static_block("force_command", [FORCE], [Signal("command", 4, "N")],
                            lambda f: f)
        return connect([select, law, unit], inputs=["plant_state", "road"],
                       outputs=["command"], name=f"{law.name}@ideal")
    if inner is None:
        inner = default_force_fopid(plant.params, dt=dt)
    loop = force_loop_block(plant, inner, dt, servo)
    return connect([select, law, loop], inputs=["plant_state", "road"], outputs=["command"],
                   name=law.name)
