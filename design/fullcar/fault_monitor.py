"""The valve fault monitor of the EH force loop and its safe-state reaction, as one block.

A servo valve's spool follows its command through the first-order lag of the actuator
model (``docs/theory/equations.md`` §2), ``τ ẋ_v = −x_v + k_v sat(i)``.  Over one
controller tick ``Δt`` with the command held this is exactly

.. math::

    \\hat x_v^+ = a \\hat x_v + (1 - a) k_v \\mathrm{sat}(i), \\quad a = e^{-\\Delta t/\\tau},

which the monitor runs, per corner, as a parallel model fed with the command it applies.
The **residual** is the measured spool position (the valve's LVDT) minus the model's,
``r = x_v − x̂_v`` [m].  A residual beyond ``threshold`` for ``confirm_time`` (consecutive
ticks) trips the corner, latched: from that tick on its valve command is zero, the
blocking valves between its servo valve and its cylinder are closed and its bypass valve is
open (the chambers connected: the force collapses and the corner is a passive damper, as
under ``lost-actuator:...=bypass`` with the valve cut off; ``docs/howto/faults.md``).  The
blocking valves matter: a spool stuck open keeps feeding the bypass from the supply, which
on the seed-consistent cylinder (A_p P_s = 27 kN) still holds kilonewtons.  A stuck spool,
which freezes while the command moves on, is caught; a closed valve, a supply drop and the
sensor faults of the ECU's measurements leave the spool following its command and are not
(they do not need the safe state).  A delayed or corrupted LVDT signal can trip it.

The residual reads only the command and the LVDT, so it is blind by construction to the
noise and bias of the force, displacement and velocity sensors, and a fault-free spool
gives a residual of the plant integrator's error alone (below 1e-14 m).  What it must not
trip on is the LVDT's own noise and the model's error: the default threshold, 2 mm, is 200
times the spool-noise level of the ``sensor-noise:spools`` fault row, :data:`LVDT_NOISE`,
and twice the largest residual that a spool time constant wrong by ±20 % leaves on the
fault-free bump, bump-paper and ISO-C runs (0.99 mm held over 5 ticks; ±10 %: 0.46 mm;
``docs/howto/faults.md``).

Block ports: inputs ``plant_state`` (the measured plant state) and ``road`` (and
``road_ahead`` for a Python controller), as the wrapped controller's; output ``command``
(8): the four valve commands after the reaction, then the four bypass requests (0 or 1)
that :class:`~ehas.models.faults.FaultedPlant` takes with ``safe_state_inputs=True``.  The
state is the controller's, then per corner ``[x̂_v (4), counter (4), tripped (4)]``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ehas.errors import ParameterError
from ehas.models.plant import Plant
from ehas.models.vehicle import N_BODY_STATES
from ehas.solvers.block import (
    STATE_IN,
    STATE_OUT,
    Block,
    CasadiBlock,
    Signal,
    WrappedPythonBlock,
)
from ehas.validation import in_range, positive

__all__ = ["FaultMonitorSettings", "LVDT_NOISE", "monitored", "trip_times",
           "N_MONITOR_STATES"]

LVDT_NOISE = 1e-5
"""The spool-position noise of the ``sensor-noise:spools`` fault row [m] (std, 0.1 % of
the 10 mm spool travel of the shipped presets): the noise level the threshold is set
against."""
N_MONITOR_STATES = 12
"""Monitor states after the controller's: model spool (4), counter (4), tripped (4)."""


@dataclass(frozen=True)
class FaultMonitorSettings:
    """The valve fault monitor (module docstring): on/off, threshold, confirmation time."""

    enabled: bool = True
    """Run the monitor in the closed loop of every actuated controller through EH (False:
    no monitor, no safe state)."""
    threshold: float = 2e-3
    """Spool residual beyond which a tick counts as faulty [m]: 2 mm, 20 % of the 10 mm
    spool travel; 200 σ of the LVDT noise :data:`LVDT_NOISE` (a Gaussian never reaches it)
    and twice the residual of a spool time constant wrong by 20 % on fault-free runs
    (module docstring)."""
    confirm_time: float = 0.005
    """Consecutive time beyond the threshold before the corner trips [s] (5 ticks at
    1 kHz).  On the default bump a spool stuck at 0.4 s trips the corner 17 ms later; 5 ms
    keeps one corrupted LVDT sample from tripping, and the stroke within its limit
    (``docs/howto/faults.md`` gives the measured trade-off)."""

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool):
            raise ParameterError(f"FaultMonitorSettings.enabled = {self.enabled!r}; allowed: "
                                 "true or false")
        positive("FaultMonitorSettings", "threshold", self.threshold, unit="m")
        in_range("FaultMonitorSettings", "confirm_time", self.confirm_time, 0.0, 10.0,
                 unit="s")

    def confirm_ticks(self, sample_time: float) -> int:
        """The confirmation time in controller ticks (at least 1)."""
        return max(1, int(math.floor(self.confirm_time / sample_time + 1e-9)))


def _monitor_step(plant: Plant, settings: FaultMonitorSettings, sample_time: float, x: Any,
                  command: Any, m: Any) -> tuple[Any, Any]:
    """One tick: ``(plant state, controller command (4), monitor state (12))`` ->
    ``(monitor state next, command (8))``, CasADi or numpy."""
    h = plant.params.hydraulics
    a = math.exp(-sample_time / h.spool_time_constant)
    n_confirm = float(settings.confirm_ticks(sample_time))
    numpy = isinstance(x, np.ndarray)
    lib: Any = np if numpy else ca
    spool = plant.actuator.spool_position(x[N_BODY_STATES:])  # a slice: numpy or CasADi
    model, counter, tripped = m[0:4], m[4:8], m[8:12]
    beyond = lib.fabs(spool - model) > settings.threshold
    if numpy:
        counter_next = np.where(beyond, counter + 1.0, 0.0)
        tripped_next = np.where(counter_next >= n_confirm, 1.0, tripped)
    else:
        counter_next = ca.if_else(beyond, counter + 1.0, 0.0)
        tripped_next = ca.fmax(tripped, ca.if_else(counter_next >= n_confirm, 1.0, 0.0))
    applied = (1.0 - tripped_next) * command
    saturated = lib.fmin(lib.fmax(applied, -h.command_limit), h.command_limit)
    model_next = a * model + (1.0 - a) * h.valve_gain * saturated
    if numpy:
        return (np.concatenate([model_next, counter_next, tripped_next]),
                np.concatenate([applied, tripped_next]))
    return ca.vertcat(model_next, counter_next, tripped_next), ca.vertcat(applied, tripped_next)


def monitored(controller: Block, plant: Plant, settings: FaultMonitorSettings,
              x_initial: np.ndarray, sample_time: float) -> Block:
    """``controller`` with the valve fault monitor after it (module docstring).

    Parameters
    ----------
    controller : Block
        Simulator-ready: inputs ``plant_state``, ``road`` [, ``road_ahead``], output
        ``command`` (4 valve commands).
    plant : Plant
        An EH plant (``"eh"`` or ``"two-chamber"``).
    settings : FaultMonitorSettings
    x_initial : ndarray
        The run's initial plant state (the model spool starts at its spool positions).
    sample_time : float
        The controller tick [s] (used when ``controller`` is static).

    Returns
    -------
    Block
        The same inputs; output ``command`` (8): valve commands, then bypass requests.
    """
    if plant.kind == "ideal":
        raise ParameterError("monitored: plant has ideal actuators; allowed: an EH plant "
                             "('eh' or 'two-chamber': the monitor watches the spools)")
    if controller.output("command").size != 4:
        raise ParameterError(f"monitored: controller {controller.name!r} gives "
                             f"{controller.output('command').size} commands; allowed: 4")
    dt = controller.sample_time if controller.sample_time is not None else sample_time
    positive("monitored", "sample_time", dt, unit="s")
    x_initial = np.asarray(x_initial, float).reshape(-1)
    spool0 = np.asarray(plant.actuator.spool_position(x_initial[N_BODY_STATES:]), float)
    x0 = np.concatenate([controller.initial_state(), spool0, np.zeros(8)])
    unit = controller.output("command").unit
    command = Signal("command", 8, "mixed", units=(unit,) * 4 + ("-",) * 4)
    inputs = list(controller.inputs)
    if isinstance(controller, CasadiBlock):
        return _casadi(controller, plant, settings, inputs, command, dt, x0)
    return _MonitoredBlock(controller, plant, settings, inputs, command, dt, x0)


def _casadi(controller: CasadiBlock, plant: Plant, settings: FaultMonitorSettings,
            inputs: Sequence[Signal], command: Signal, dt: float, x0: np.ndarray
            ) -> CasadiBlock:
    law = controller.step_function()
    sym = ca.SX if law.is_a("SXFunction") else ca.MX
    n_c = controller.n_states
    state = sym.sym(STATE_IN, n_c + N_MONITOR_STATES)
    args = {s.name: sym.sym(s.name, s.size) for s in inputs}
    outs = law(state[:n_c], *(args[n] for n in controller.input_names))
    outs = outs if isinstance(outs, tuple | list) else (outs,)
    k = controller.output_names.index("command")
    m_next, out = _monitor_step(plant, settings, dt, args["plant_state"], outs[1 + k],
                                state[n_c:])
    fun = ca.Function(f"monitored_{law.name()}", [state, *args.values()],
                      [ca.vertcat(outs[0], m_next), out], [STATE_IN, *args.keys()],
                      [STATE_OUT, "command"])
    return CasadiBlock(fun, inputs, [command], dt, x0=x0, name=controller.name)


class _MonitoredBlock(WrappedPythonBlock):
    """A Python controller with the fault monitor after it."""

    def __init__(self, inner: Block, plant: Plant, settings: FaultMonitorSettings,
                 inputs: Sequence[Signal], command: Signal, dt: float,
                 x0: np.ndarray) -> None:
        super().__init__(inner, inner.name, dt, inputs, command, x0)
        self._plant = plant
        self._settings = settings

    def step(self, x: np.ndarray, *u: Any) -> tuple[np.ndarray, ...]:
        state = np.asarray(x, float).reshape(-1)
        out = self.inner.step(state[:self._n_c], *u)
        feeds = dict(zip(self.input_names, u, strict=True))
        plant_state = np.asarray(feeds["plant_state"], float).reshape(-1)
        cmd = np.asarray(out[self._k], float).reshape(-1)
        m_next, applied = _monitor_step(self._plant, self._settings, self.sample_time or 0.0,
                                        plant_state, cmd, state[self._n_c:])
        return np.concatenate([np.asarray(out[0], float).reshape(-1), m_next]), applied


def trip_times(time: np.ndarray, commands: np.ndarray) -> list[float | None]:
    """When each corner tripped [s] (None: never), from a monitored run's applied commands
    (``commands[:, 4:8]`` are the bypass requests)."""
    commands = np.asarray(commands, float)
    if commands.ndim != 2 or commands.shape[1] != 8:
        raise ParameterError(f"trip_times: commands of shape {commands.shape}; allowed: "
                             "(n, 8) from a monitored run")
    out: list[float | None] = []
    for corner in range(4):
        hit = np.flatnonzero(commands[:, 4 + corner] > 0.5)
        out.append(float(time[hit[0]]) if hit.size else None)
    return out
