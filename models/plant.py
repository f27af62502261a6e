"""The plant: the full car with its four actuators, as one CasADi ODE ẋ = f(x, u, q).

State: the 14 body states (docs/conventions.md), then the actuator states block by block (for the
load-pressure cylinder ``[U_1..U_4, x_v1..x_v4]``: 22 states in all).  Input ``u``: the
actuator commands (forces in N for the ideal actuator, valve commands otherwise).  ``q``: the
road heights under the four wheels [m].

This is the one place where the ODE is written; the simulator, the linearisations, the
design engines and the generated C all derive from it.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ehas.errors import ParameterError
from ehas.models.hydraulics import ActuatorFaults, make_actuator
from ehas.models.params import SuspensionParams
from ehas.models.vehicle import (
    BODY_STATE_NAMES,
    BODY_STATE_SCALES,
    BODY_STATE_UNITS,
    FullCar,
    LinearModel,
)
from ehas.solvers.block import Signal
from ehas.solvers.plant import newton_equilibrium

__all__ = ["Plant", "PlantSignals", "SIGNAL_NAMES", "SIGNAL_UNITS"]

SIGNAL_NAMES: tuple[str, ...] = ("body_acc", "strokes", "tyre_loads", "forces",
                                 "pressure_margin", "clip_active")
"""Signals recorded by the simulator at every controller sample, in this order:
body accelerations [z̈ m/s², θ̈ rad/s², φ̈ rad/s²], strokes z_i − z_ui [m], dynamic tyre
loads [N], actuator forces [N], pressure margins [Pa] (``+inf`` for an ideal actuator) and
clip activity (1 where the orifice-drop clip is active)."""

SIGNAL_UNITS: tuple[tuple[str, ...], ...] = (
    ("m/s^2", "rad/s^2", "rad/s^2"), ("m",) * 4, ("N",) * 4, ("N",) * 4, ("Pa",) * 4,
    ("-",) * 4)
"""Per-element SI units of the :data:`SIGNAL_NAMES` signals."""


@dataclass(frozen=True)
class PlantSignals:
    """Sizes of the recorded signals (see :data:`SIGNAL_NAMES`)."""

    body_acc: int = 3
    strokes: int = 4
    tyre_loads: int = 4
    forces: int = 4
    pressure_margin: int = 4
    clip_active: int = 4


class Plant:
    """The full car composed with four actuators (an :class:`~ehas.solvers.plant.ODEPlant`).

    Parameters
    ----------
    params : SuspensionParams
        Vehicle and hydraulic parameters.
    actuator : {"ideal", "eh", "two-chamber"}
        ``"ideal"``: force inputs; ``"eh"``: load-pressure cylinders with servo valves
        (the design model); ``"two-chamber"``: asymmetric two-chamber cylinders (the
        high-fidelity plant).
    small_angle : bool
        Passed to :class:`~ehas.models.vehicle.FullCar`.
    """

    def __init__(self, params: SuspensionParams, actuator: str = "eh", *,
                 small_angle: bool = True) -> None:
        self.params = params
        self.car = FullCar(params.vehicle, small_angle=small_angle)
        self.actuator = make_actuator(actuator, params.hydraulics)
        self.kind = actuator
        self.n_body = self.car.n_states
        self.n_states = self.n_body + self.actuator.n_states
        self.n_inputs = 4
        self.n_road = 4
        self.state_names = BODY_STATE_NAMES + self.actuator.state_names
        self.state_units = BODY_STATE_UNITS + tuple(self.actuator.state_units)
        self.runaway_indices = tuple(range(7))
        """The body and wheel displacements [m, rad]: a runaway shows here first."""
        self.recorded_signals = tuple(
            Signal(name, len(units), units[0] if len(set(units)) == 1 else "mixed",
                   units=units) for name, units in zip(SIGNAL_NAMES, SIGNAL_UNITS, strict=True))
        self.x = ca.SX.sym("x", self.n_states)
        self.u = ca.SX.sym("u", self.n_inputs)
        self.q = ca.SX.sym("q", 4)
        self._xdot = self.rhs(self.x, self.u, self.q)

    @property
    def name(self) -> str:
        return f"full-car/{self.kind}"

    # -- expressions ------------------------------------------------------------------------
    def body_state(self, x: ca.SX) -> ca.SX:
        return x[: self.n_body]

    def actuator_state(self, x: ca.SX) -> ca.SX:
        return x[self.n_body:]

    def force(self, x: ca.SX, u: ca.SX) -> ca.SX:
        """Actuator forces U_i [N]."""
        return self.actuator.force(self.actuator_state(x), u)

    def rhs(self, x: ca.SX, u: ca.SX, q: ca.SX, faults: ActuatorFaults | None = None
            ) -> ca.SX:
        """ẋ = f(x, u, q); ``faults`` (EH actuators only) adds the actuator fault terms
        (:class:`~ehas.models.hydraulics.ActuatorFaults`, ``ehas.models.faults``)."""
        xb = self.body_state(x)
        xa = self.actuator_state(x)
        body = self.car.rhs(xb, self.force(x, u), q)
        if self.actuator.n_states == 0:
            return body
        extra = {} if faults is None else {"faults": faults}
        act = self.actuator.rhs(xa, self.car.deflections(xb), self.car.deflection_rates(xb), u,
                                **extra)
        return ca.vertcat(body, act)

    def signals(self, x: ca.SX, u: ca.SX, q: ca.SX, faults: ActuatorFaults | None = None
                ) -> list[ca.SX]:
        """The recorded signals, in the order of :data:`SIGNAL_NAMES` (the pressure margin
        and the clip at the faulted supply pressure when ``faults`` is given)."""
        xb = self.body_state(x)
        xa = self.actuator_state(x)
        force = self.force(x, u)
        body_acc = self.car.rhs(xb, force, q)[7:10]
        extra = {} if faults is None else {"faults": faults}
        margin = self.actuator.pressure_margin(xa, **extra)
        if margin is None:
            margin = ca.SX(np.full(4, np.inf))
        return [body_acc, self.car.deflections(xb), self.car.tyre_loads(xb, q), force, margin,
                self.actuator.clip_active(xa, **extra)]

    # -- functions --------------------------------------------------------------------------
    def dynamics(self) -> ca.Function:
        """casadi.Function ``plant(x, u, q) -> xdot``."""
        return ca.Function("plant", [self.x, self.u, self.q], [self._xdot],
                           ["x", "u", "q"], ["xdot"])

    def signal_function(self) -> ca.Function:
        """casadi.Function ``plant_signals(x, u, q) -> (body_acc, strokes, ...)``."""
        return ca.Function("plant_signals", [self.x, self.u, self.q],
                           self.signals(self.x, self.u, self.q), ["x", "u", "q"],
                           list(SIGNAL_NAMES))

    def state_scales(self) -> np.ndarray:
        """Typical magnitudes of the states (body displacements 1e-2 m (rad), velocities
        1e-1 m/s (rad/s), forces 1e3 N, pressures 1e6 Pa, spool positions 1e-3 m)."""
        return np.array(BODY_STATE_SCALES + tuple(self.actuator.state_scales))

    def rest_state(self) -> np.ndarray:
        """The plant at rest on a flat road (body and wheels at zero, actuators at rest)."""
        return np.concatenate([np.zeros(self.n_body), self.actuator.rest_state()])

    def equilibrium(self, q0: np.ndarray | None = None, u0: np.ndarray | None = None, *,
                    tol: float = 1e-10, max_iter: int = 50) -> np.ndarray:
        """Static equilibrium f(x, u0, q0) = 0, so that a run starts at rest on the springs.

        Newton's method on the CasADi Jacobian, started from :meth:`rest_state`.  All
        velocities are zero at the result.

        Raises
        ------
        ParameterError
            If q0 or u0 has the wrong size, or Newton's method does not converge.
        """
        q0 = np.zeros(4) if q0 is None else np.asarray(q0, dtype=float).reshape(-1)
        u0 = np.zeros(4) if u0 is None else np.asarray(u0, dtype=float).reshape(-1)
        if q0.shape != (4,) or u0.shape != (4,):
            raise ParameterError(f"equilibrium: q0 and u0 need 4 entries, got {q0.shape} and "
                                 f"{u0.shape}")
        return newton_equilibrium(self.dynamics(), self.rest_state(), u0, q0, tol=tol,
                                  max_iter=max_iter, what="Plant")

    def linear(self, x0: np.ndarray | None = None, u0: np.ndarray | None = None,
               q0: np.ndarray | None = None) -> LinearModel:
        """Linearisation of the whole plant at (x0, u0, q0); C, D are the eq.-(7) outputs."""
        x0 = self.rest_state() if x0 is None else np.asarray(x0, float)
        u0 = np.zeros(4) if u0 is None else np.asarray(u0, float)
        q0 = np.zeros(4) if q0 is None else np.asarray(q0, float)
        y = ca.vertcat(self.signals(self.x, self.u, self.q)[0],
                       self.car.deflections(self.body_state(self.x)))
        jac = ca.Function("plant_lin", [self.x, self.u, self.q], [
            ca.jacobian(self._xdot, self.x), ca.jacobian(self._xdot, self.u),
            ca.jacobian(self._xdot, self.q), ca.jacobian(y, self.x), ca.jacobian(y, self.u),
            ca.jacobian(y, self.q)])
        return LinearModel(*[np.array(m) for m in jac(x0, u0, q0)])
