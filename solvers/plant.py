"""The plant contract: what the simulator, the mode analysis and the checks need of a plant.

A plant is a continuous ODE ``xdot = f(x, u, q)`` with the state x, the input u (the
controller's command, held over a tick) and the road (or any exogenous input) q, given as a
``casadi.Function``, plus:

- sizes and the state's names, units and typical magnitudes;
- recorded signals ``(x, u, q) -> (signal_1, ...)`` with names and units (the simulator
  records exactly these at every tick);
- a rest state and a static equilibrium on a given road height;
- the indices of the states whose size shows a runaway (displacements).

:class:`ODEPlant` is the protocol; the full car (``ehas.models.plant.Plant``) is one plant.
:class:`CasadiPlant` builds one from a CasADi function (a quarter car, a seat model, ...).

A :class:`ParametricPlant` also gives its dynamics and signals with a parameter vector
``p`` as a fourth input, and its own values of ``p``: the simulator then compiles one
closed loop that takes ``p`` at run time, so plants that differ only in the values of
``p`` share the compiled code (:mod:`ehas.solvers.integrate`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import casadi as ca
import numpy as np

from ehas.errors import ParameterError
from ehas.solvers.block import Signal

__all__ = ["ODEPlant", "ParametricPlant", "CasadiPlant", "Road", "state_signal",
           "newton_equilibrium", "check_plant", "as_parametric", "UNIT_SCALES"]

UNIT_SCALES: dict[str, float] = {"m": 1e-2, "rad": 1e-2, "m/s": 1e-1, "rad/s": 1e-1,
                                 "N": 1e3, "Pa": 1e6, "A": 1e-2, "-": 1.0}
"""Default typical magnitude of a state by its SI unit (for absolute tolerances)."""


@runtime_checkable
class Road(Protocol):
    """An exogenous input known over time (a :class:`~ehas.models.road.RoadProfile`)."""

    @property
    def duration(self) -> float: ...

    def at(self, t: np.ndarray) -> np.ndarray:
        """Values at the times ``t`` [s], shape ``(len(t), n_road)``."""
        ...


@runtime_checkable
class ODEPlant(Protocol):
    """A continuous plant ``xdot = f(x, u, q)`` (see the module docstring)."""

    name: str
    n_states: int
    n_inputs: int
    n_road: int
    state_names: tuple[str, ...]
    state_units: tuple[str, ...]
    recorded_signals: tuple[Signal, ...]
    """The recorded signals (names, sizes, units), in the order of :meth:`signal_function`."""
    runaway_indices: tuple[int, ...]
    """States whose magnitude above the simulator's ``runaway_limit`` stops a run."""

    def dynamics(self) -> ca.Function:
        """``f(x, u, q) -> xdot``."""
        ...

    def signal_function(self) -> ca.Function:
        """``(x, u, q) -> (signal_1, ...)``, output names = the signal names."""
        ...

    def state_scales(self) -> np.ndarray:
        """Typical magnitudes of the states (absolute tolerances, relative comparisons)."""
        ...

    def rest_state(self) -> np.ndarray:
        """The state at rest with zero input on a zero road."""
        ...

    def equilibrium(self, q0: np.ndarray | None = None,
                    u0: np.ndarray | None = None) -> np.ndarray:
        """A static equilibrium ``f(x, u0, q0) = 0``."""
        ...


@runtime_checkable
class ParametricPlant(ODEPlant, Protocol):
    """An :class:`ODEPlant` whose parameters are also an input ``p`` of its functions."""

    parameter_names: tuple[str, ...]
    """Names of the entries of ``p``."""

    def parameter_values(self) -> np.ndarray:
        """This plant's values of ``p``: ``parametric_dynamics()(x, u, q,
        parameter_values())`` equals ``dynamics()(x, u, q)``."""
        ...

    def parametric_dynamics(self) -> ca.Function:
        """``f(x, u, q, p) -> xdot``."""
        ...

    def parametric_signal_function(self) -> ca.Function:
        """``(x, u, q, p) -> (signal_1, ...)``, in the order of :meth:`signal_function`."""
        ...


def state_signal(plant: ODEPlant, name: str = "plant_state") -> Signal:
    """The plant state as a block port (per-element units and labels)."""
    return Signal(name, plant.n_states, "mixed", units=tuple(plant.state_units),
                  labels=tuple(plant.state_names))


def newton_equilibrium(f: ca.Function, x_start: np.ndarray, u0: np.ndarray, q0: np.ndarray,
                       *, tol: float = 1e-10, max_iter: int = 50, what: str = "plant"
                       ) -> np.ndarray:
    """Newton's method on ``f(x, u0, q0) = 0`` from ``x_start`` (least-squares steps).

    Converged when ``max |f| / max(|x_start|, 1) < tol`` (element-wise scale).
    """
    x, u, q = (ca.SX.sym(n, f.size1_in(i)) for i, n in enumerate(("x", "u", "q")))
    xdot = f(x, u, q)
    jac = ca.Function("plant_jac", [x, u, q], [xdot, ca.jacobian(xdot, x)])
    z = np.asarray(x_start, float).copy()
    scale = np.maximum(np.abs(z), 1.0)
    r = np.full(z.shape, np.inf)
    for _ in range(max_iter):
        r, j = (np.array(v) for v in jac(z, u0, q0))
        r = r.reshape(-1)
        if np.max(np.abs(r) / scale) < tol:
            return z
        z = z - np.linalg.lstsq(j, r, rcond=None)[0]
    raise ParameterError(f"{what}: equilibrium: Newton did not converge for q0={q0}, u0={u0} "
                         f"(residual {np.max(np.abs(r)):.3g})")


@dataclass(eq=False)
class CasadiPlant:
    """A plant from a CasADi ODE ``f(x, u, q) -> xdot`` (the :class:`ODEPlant` contract).

    Parameters
    ----------
    name : str
    dynamics_function : casadi.Function
        ``(x, u, q) -> xdot``.
    state_names, state_units : sequence of str
        One per state (SI units, e.g. ``"m"``, ``"m/s"``).
    signals : casadi.Function, optional
        ``(x, u, q) -> (signal_1, ...)`` with named outputs; default the state itself as
        the one signal ``"states"``.
    signal_units : sequence of str, optional
        One unit per signal output (``"mixed"`` is not allowed here; split the signal).
    runaway_indices : sequence of int, optional
        Default: the states in ``m`` or ``rad``.
    scales : sequence of float, optional
        Typical state magnitudes; default from :data:`UNIT_SCALES` (1 for unknown units).
    x_rest : array_like, optional
        Rest state; default zeros.
    """

    name: str
    dynamics_function: ca.Function
    state_names: tuple[str, ...]
    state_units: tuple[str, ...]
    signals: ca.Function | None = None
    signal_units: tuple[str, ...] | None = None
    runaway_indices: tuple[int, ...] | None = None
    scales: tuple[float, ...] | None = None
    x_rest: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        f = self.dynamics_function
        if not isinstance(f, ca.Function) or f.n_in() != 3 or f.n_out() != 1:
            raise ParameterError(f"CasadiPlant {self.name!r}: dynamics_function must be a "
                                 "casadi.Function (x, u, q) -> xdot")
        self.n_states = int(f.size1_in(0))
        self.n_inputs = int(f.size1_in(1))
        self.n_road = int(f.size1_in(2))
        if f.size1_out(0) != self.n_states:
            raise ParameterError(f"CasadiPlant {self.name!r}: xdot has {f.size1_out(0)} "
                                 f"entries, the state {self.n_states}")
        self.state_names = tuple(self.state_names)
        self.state_units = tuple(self.state_units)
        for what, seq in (("state_names", self.state_names),
                          ("state_units", self.state_units)):
            if len(seq) != self.n_states:
                raise ParameterError(f"CasadiPlant {self.name!r}: {what} has {len(seq)} "
                                     f"entries; allowed: {self.n_states}")
        if self.signals is None:
            x, u, q = (ca.SX.sym(n, f.size1_in(i)) for i, n in enumerate("xuq"))
            self.signals = ca.Function("plant_states", [x, u, q], [x],
                                       ["x", "u", "q"], ["states"])
            self.signal_units = ("mixed",)
        units = (tuple(self.signal_units) if self.signal_units is not None
                 else ("-",) * self.signals.n_out())
        if len(units) != self.signals.n_out():
            raise ParameterError(f"CasadiPlant {self.name!r}: signal_units has {len(units)} "
                                 f"entries for {self.signals.n_out()} signals")
        sigs = []
        for i, unit in enumerate(units):
            n = self.signals.numel_out(i)
            if unit == "mixed" and n == self.n_states and self.signals.name_out(i) == "states":
                sigs.append(Signal("states", n, "mixed", units=self.state_units,
                                   labels=self.state_names))
            else:
                sigs.append(Signal(self.signals.name_out(i), n, unit))
        self.recorded_signals = tuple(sigs)
        if self.runaway_indices is None:
            self.runaway_indices = tuple(i for i, u in enumerate(self.state_units)
                                         if u in ("m", "rad"))
        self.runaway_indices = tuple(int(i) for i in self.runaway_indices)
        if self.x_rest is None:
            self.x_rest = np.zeros(self.n_states)
        self.x_rest = np.asarray(self.x_rest, float).reshape(-1)
        if self.x_rest.shape != (self.n_states,):
            raise ParameterError(f"CasadiPlant {self.name!r}: x_rest has shape "
                                 f"{self.x_rest.shape}; allowed: ({self.n_states},)")

    def dynamics(self) -> ca.Function:
        return self.dynamics_function

    def signal_function(self) -> ca.Function:
        return self.signals  # type: ignore[return-value]

    def state_scales(self) -> np.ndarray:
        if self.scales is not None:
            return np.asarray(self.scales, float)
        return np.array([UNIT_SCALES.get(u, 1.0) for u in self.state_units])

    def rest_state(self) -> np.ndarray:
        return self.x_rest.copy()  # type: ignore[union-attr]

    def equilibrium(self, q0: np.ndarray | None = None,
                    u0: np.ndarray | None = None) -> np.ndarray:
        q0 = np.zeros(self.n_road) if q0 is None else np.asarray(q0, float).reshape(-1)
        u0 = np.zeros(self.n_inputs) if u0 is None else np.asarray(u0, float).reshape(-1)
        if q0.shape != (self.n_road,) or u0.shape != (self.n_inputs,):
            raise ParameterError(f"{self.name}: equilibrium: q0 and u0 need {self.n_road} and "
                                 f"{self.n_inputs} entries, got {q0.shape} and {u0.shape}")
        return newton_equilibrium(self.dynamics_function, self.rest_state(), u0, q0,
                                  what=self.name)


def check_plant(plant: object, where: str) -> ODEPlant:
    """``plant`` if it satisfies :class:`ODEPlant`, else a ParameterError naming ``where``."""
    if not isinstance(plant, ODEPlant):
        raise ParameterError(f"{where}: plant got {type(plant).__name__}; allowed: an ODEPlant "
                             "(dynamics(), signal_function(), sizes, state names and units), "
                             "e.g. ehas.models.plant.Plant or ehas.solvers.plant.CasadiPlant")
    return plant



def as_parametric(plant: ODEPlant, where: str) -> ParametricPlant:
    """``plant`` if it is a :class:`ParametricPlant`, else a ParameterError naming ``where``."""
    if not isinstance(plant, ParametricPlant):
        raise ParameterError(f"{where}: plant {plant.name!r} has no parameter input; allowed "
                             "with parametric=True: a ParametricPlant (parameter_names, "
                             "parameter_values(), parametric_dynamics(), "
                             "parametric_signal_function()), e.g. ehas.models.plant.Plant")
    return plant
