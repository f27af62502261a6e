"""The plant: the full car with its four actuators, as one CasADi ODE ẋ = f(x, u, q).

State: the 14 body states (docs/conventions.md), then the actuator states block by block (for the
load-pressure cylinder ``[U_1..U_4, x_v1..x_v4]``: 22 states in all).  Input ``u``: the
actuator commands (forces in N for the ideal actuator, valve commands otherwise).  ``q``: the
road heights under the four wheels [m].

This is the one place where the ODE is written; the simulator, the linearisations, the
design engines and the generated C all derive from it.

Runtime parameters
------------------
The physical parameters a Monte Carlo box varies (:data:`PARAMETER_NAMES`: sprung mass,
pitch and roll inertias, wheel masses, springs, dampers, tyres, valve flow coefficient γ,
supply pressure P_s, compliance α) also exist as a symbolic vector ``p``:
:meth:`Plant.parametric_dynamics` is ``f(x, u, q, p)`` and
:meth:`Plant.parametric_signal_function` the signals with ``p``; :meth:`Plant.parameter_values`
gives the plant's own numbers (the default of ``p``).  The same equations are evaluated on
the parameter set with those fields replaced by the entries of ``p``, so nothing is
written twice, and ``f(x, u, q, parameter_values())`` equals :meth:`Plant.dynamics` bit for
bit (``tests/models/test_plant.py``).  The simulator compiles the loop with ``p`` as an input
(:mod:`ehas.solvers.integrate`): one compiled loop serves every car of a sweep.
:meth:`Plant.dynamics`, the linearisations and the equilibrium keep the numbers as
constants.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import casadi as ca
import numpy as np

from ehas.errors import ParameterError
from ehas.models.hydraulics import ActuatorFaults, make_actuator
from ehas.models.params import HydraulicParams, SuspensionParams, VehicleParams
from ehas.models.vehicle import (
    BODY_STATE_NAMES,
    BODY_STATE_SCALES,
    BODY_STATE_UNITS,
    FullCar,
    LinearModel,
)
from ehas.solvers.block import Signal
from ehas.solvers.plant import newton_equilibrium

__all__ = ["Plant", "PlantSignals", "SIGNAL_NAMES", "SIGNAL_UNITS", "PARAMETER_FIELDS",
           "PARAMETER_NAMES", "PARAMETER_UNITS", "parameter_vector"]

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


PARAMETER_FIELDS: tuple[tuple[str, str], ...] = (
    ("vehicle", "sprung_mass"), ("vehicle", "pitch_inertia"), ("vehicle", "roll_inertia"),
    ("vehicle", "unsprung_mass"), ("vehicle", "spring_stiffness"), ("vehicle", "damping"),
    ("vehicle", "tyre_stiffness"), ("hydraulics", "gamma"), ("hydraulics", "supply_pressure"),
    ("hydraulics", "alpha"))
"""The fields of :class:`~ehas.models.params.SuspensionParams` in the runtime parameter
vector ``p``, in order, as (group, field); a per-corner field takes four entries (FL, FR,
RL, RR).  Every parameter the Monte Carlo box (:mod:`ehas.sweep.space`) can vary."""


def _is_corner_field(group: str, name: str) -> bool:
    cls = VehicleParams if group == "vehicle" else HydraulicParams
    return bool(next(f for f in fields(cls) if f.name == name).metadata.get("corners"))


def _field_unit(group: str, name: str) -> str:
    cls = VehicleParams if group == "vehicle" else HydraulicParams
    return str(next(f for f in fields(cls) if f.name == name).metadata["unit"])


def _expand(group: str, name: str) -> tuple[str, ...]:
    return tuple(f"{name}_{i}" for i in range(1, 5)) if _is_corner_field(group, name) \
        else (name,)


PARAMETER_NAMES: tuple[str, ...] = tuple(n for g, f in PARAMETER_FIELDS for n in _expand(g, f))
"""Names of the entries of ``p`` (per-corner fields as ``spring_stiffness_1`` ... ``_4``)."""

PARAMETER_UNITS: tuple[str, ...] = tuple(_field_unit(g, f) for g, f in PARAMETER_FIELDS
                                         for _ in _expand(g, f))
"""SI units of the entries of ``p``."""


def parameter_vector(params: SuspensionParams) -> np.ndarray:
    """The values of ``p`` for ``params``, in the order of :data:`PARAMETER_NAMES` [SI]."""
    values: list[float] = []
    for group, name in PARAMETER_FIELDS:
        value = getattr(getattr(params, group), name)
        values.extend(value if _is_corner_field(group, name) else (value,))
    return np.array(values, dtype=float)


class _SymbolicGroup:
    """A parameter group whose fields in ``p`` read as CasADi symbols, every other field as
    its number.  Only the equations read it: a property of the group (``wheelbase``,
    ``max_force``) still gives the numbers."""

    def __init__(self, numbers: VehicleParams | HydraulicParams,
                 symbols: Mapping[str, ca.SX]) -> None:
        self.__dict__["_numbers"] = numbers
        self.__dict__["_symbols"] = dict(symbols)

    def __getattr__(self, name: str) -> Any:
        symbols = self.__dict__["_symbols"]
        if name in symbols:
            return symbols[name]
        return getattr(self.__dict__["_numbers"], name)


class _SymbolicParams:
    """``params`` with the :data:`PARAMETER_FIELDS` replaced by the entries of ``p``."""

    def __init__(self, params: SuspensionParams, p: ca.SX) -> None:
        groups: dict[str, dict[str, ca.SX]] = {"vehicle": {}, "hydraulics": {}}
        k = 0
        for group, name in PARAMETER_FIELDS:
            n = 4 if _is_corner_field(group, name) else 1
            groups[group][name] = p[k:k + n] if n == 4 else p[k]
            k += n
        self.name = params.name
        self.vehicle = _SymbolicGroup(params.vehicle, groups["vehicle"])
        self.hydraulics = _SymbolicGroup(params.hydraulics, groups["hydraulics"])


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

    Attributes
    ----------
    parameter_names : tuple of str
        Names of the runtime parameter vector ``p`` (:data:`PARAMETER_NAMES`).
    """

    def __init__(self, params: SuspensionParams, actuator: str = "eh", *,
                 small_angle: bool = True) -> None:
        self.params = params
        self.small_angle = small_angle
        self.parameter_names = PARAMETER_NAMES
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

    # -- runtime parameters -----------------------------------------------------------------
    def parameter_values(self) -> np.ndarray:
        """This plant's values of ``p`` (:func:`parameter_vector` of its parameters) [SI]."""
        return parameter_vector(self.params)

    @functools.cached_property
    def _parametric(self) -> tuple[Plant, ca.SX]:
        """The same plant on the parameter set whose :data:`PARAMETER_FIELDS` are the
        symbols ``p`` (built on first use), and ``p``."""
        p = ca.SX.sym("p", len(PARAMETER_NAMES))
        twin = Plant(_SymbolicParams(self.params, p), self.kind,  # type: ignore[arg-type]
                     small_angle=self.small_angle)
        return twin, p

    def parametric_dynamics(self) -> ca.Function:
        """casadi.Function ``plant(x, u, q, p) -> xdot``: :meth:`dynamics` with the
        parameters as an input (module docstring)."""
        twin, p = self._parametric
        return ca.Function("plant", [twin.x, twin.u, twin.q, p], [twin._xdot],
                           ["x", "u", "q", "p"], ["xdot"])

    def parametric_signal_function(self) -> ca.Function:
        """casadi.Function ``plant_signals(x, u, q, p) -> (body_acc, strokes, ...)``."""
        twin, p = self._parametric
        return ca.Function("plant_signals", [twin.x, twin.u, twin.q, p],
                           twin.signals(twin.x, twin.u, twin.q), ["x", "u", "q", "p"],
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
