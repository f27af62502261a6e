"""Faults as scenarios: their specification, and a faulted run's plant, controller and road.

A fault is written ``KIND[:TARGET]@START[..END][=VALUE]`` (``docs/howto/faults.md``)::

    stuck-spool:fl@0.4              the front-left spool freezes at its position at 0.4 s
    lost-actuator:rr@0.5=closed     the rear-right valve is lost closed (no valve flow)
    lost-actuator:rr@0.5=bypass     ... or its chambers are connected (the force collapses)
    supply-drop@0.5=0.6             the supply pressure falls to 0.6 P_s (all corners;
                                    supply-drop:fl@... for one corner's line)
    sensor-bias:z@0=0.005           the heave measurement reads 5 mm too high [SI unit]
    sensor-noise:velocities@0=0.01  white noise, std 0.01 m/s (rad/s), on every velocity
    sensor-delay:all@0=0.005        every measurement arrives 5 ms late [s]
    qp-fail@0.5=0.1                 every QP-MPC solve fails for 0.1 s [s]

``START`` and ``END`` are times [s] (``..END``: the fault ends there; without it, it lasts to
the end of the run).  Corners: ``fl``, ``fr``, ``rl``, ``rr`` (or ``1`` … ``4``) or
``all``.  A sensor target is a plant state name (``z``, ``theta_dot``, ``U_1``, ``x_v3``,
``P1_2``, …) or a group: ``displacements``, ``velocities``, ``forces``, ``spools``,
``pressures`` or (delay only) ``all``.

How a fault acts (one compiled loop, no plant rebuilt mid-run):

* the **physics faults** (stuck spool, lost actuator, supply drop) are terms of the actuator
  equations, fed by gates scheduled in time on extra exogenous channels
  (:class:`~ehas.models.faults.FaultedPlant`);
* the **sensor faults** corrupt what the controller reads between the plant and the
  controller (:func:`~ehas.solvers.sensor_faults.with_sensor_faults`): the errors (bias,
  noise drawn from ``numpy.random.default_rng(seed)``, one draw per controller tick) ride
  on the same exogenous input, a delay is a shift register in the controller's state;
* ``qp-fail`` makes the QP-MPC's solver report failure over the window, so its counted
  fallback acts (``qp_fallbacks`` in the run's meta).

A fault that does not apply to a run (a physics fault on ideal actuators, ``qp-fail`` on a
controller without a QP, any fault on the passive car, which has no actuator and no
controller) is reported as not applicable by :func:`not_applicable`.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ehas.design.fullcar.fault_monitor import FaultMonitorSettings, monitored
from ehas.design.fullcar.mpc import QPMPCController
from ehas.errors import ParameterError
from ehas.models.faults import CHANNEL_SCALE, N_ACTUATOR_CHANNELS, N_ROAD, FaultedPlant
from ehas.models.hydraulics import BYPASS_DECAY_RATE
from ehas.models.plant import Plant
from ehas.solvers.block import Block
from ehas.solvers.plant import Road
from ehas.solvers.sensor_faults import SensorChannels, with_sensor_faults

__all__ = ["FaultSpec", "FAULT_KINDS", "PHYSICS_KINDS", "SENSOR_KINDS", "CORNER_NAMES",
           "SIGNAL_GROUPS", "MAX_DELAY", "DEFAULT_CHECK_FAULTS", "parse_fault",
           "parse_faults", "not_applicable", "FaultedSetup", "prepare_faulted_run",
           "GRAMMAR"]

PHYSICS_KINDS = ("stuck-spool", "lost-actuator", "supply-drop")
"""Faults of the actuators (they need EH actuators)."""
SENSOR_KINDS = ("sensor-bias", "sensor-noise", "sensor-delay")
"""Faults of the measurements a controller reads."""
FAULT_KINDS = (*PHYSICS_KINDS, *SENSOR_KINDS, "qp-fail")
"""Every fault kind."""
CORNER_NAMES = ("fl", "fr", "rl", "rr")
"""Corner names, in the corner order 1..4 (docs/conventions.md)."""
LOST_MODES = ("closed", "bypass")
"""The two ways an actuator is lost."""
MAX_DELAY = 0.1
"""Longest sensor delay [s] (100 ticks at 1 kHz: the register grows with it)."""
MAX_TIME = 3600.0
"""Latest fault time [s] (the longest run)."""

SIGNAL_GROUPS: Mapping[str, str] = {
    "displacements": "the body and wheel displacements z, theta, phi, z_u1..z_u4 [m, rad]",
    "velocities": "their rates z_dot ... z_u4_dot [m/s, rad/s]",
    "forces": "the cylinder forces U_1..U_4 [N] (load-pressure actuator)",
    "spools": "the spool positions x_v1..x_v4 [m]",
    "pressures": "the chamber pressures P1_i, P2_i [Pa] (two-chamber actuator)",
    "motion": "displacements and velocities: the body motion the ECU's force law reads "
              "(sensor-delay only: the units differ)",
    "all": "every plant state (sensor-delay only: the units differ)",
}
"""Named groups of measured signals."""

_BODY = ("z", "theta", "phi", "z_u1", "z_u2", "z_u3", "z_u4",
         "z_dot", "theta_dot", "phi_dot", "z_u1_dot", "z_u2_dot", "z_u3_dot", "z_u4_dot")
_ACTUATOR = (tuple(f"U_{i}" for i in range(1, 5)) + tuple(f"x_v{i}" for i in range(1, 5))
             + tuple(f"P1_{i}" for i in range(1, 5)) + tuple(f"P2_{i}" for i in range(1, 5)))
_STATE_NAMES = _BODY + _ACTUATOR

GRAMMAR = "KIND[:TARGET]@START[..END][=VALUE]"
"""The fault grammar (module docstring)."""

_NUMBER = re.compile(r"^[+-]?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?$")


@dataclass(frozen=True)
class FaultSpec:
    """One fault: kind, where, when and how much (SI units).

    Attributes
    ----------
    kind : str
        One of :data:`FAULT_KINDS`.
    start : float
        Time the fault starts [s], >= 0.
    end : float
        Time it ends [s] (``inf``: the end of the run).
    corners : tuple of int
        Corners 0..3 (physics faults).
    signal : str or None
        A plant state name or a group of :data:`SIGNAL_GROUPS` (sensor faults).
    value : float or None
        Supply ratio [-] (supply-drop), bias and noise std [SI unit of the signal], delay
        [s]; None where the kind takes none.
    mode : str or None
        ``"closed"`` or ``"bypass"`` (lost-actuator).
    """

    kind: str
    start: float
    end: float = math.inf
    corners: tuple[int, ...] = ()
    signal: str | None = None
    value: float | None = None
    mode: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ParameterError(f"fault kind {self.kind!r}; allowed: {', '.join(FAULT_KINDS)}")
        if not (isinstance(self.start, int | float) and not isinstance(self.start, bool)
                and 0.0 <= self.start <= MAX_TIME):
            raise ParameterError(f"fault {self.kind}: start {self.start!r}; allowed: a time "
                                 f"in [0, {MAX_TIME:g}] s")
        if not (isinstance(self.end, int | float) and not isinstance(self.end, bool)
                and self.end > self.start):
            raise ParameterError(f"fault {self.kind}: end {self.end!r}; allowed: a time > "
                                 f"start {self.start:g} s")
        object.__setattr__(self, "start", float(self.start))
        object.__setattr__(self, "end", float(self.end))
        object.__setattr__(self, "corners", tuple(int(c) for c in self.corners))
        if any(c not in range(4) for c in self.corners):
            raise ParameterError(f"fault {self.kind}: corners {self.corners!r}; allowed: "
                                 "indices 0..3")

    @property
    def text(self) -> str:
        """The fault in the grammar (:data:`GRAMMAR`), canonical: what tables and JSON
        keys show."""
        target = ""
        if self.kind in ("stuck-spool", "lost-actuator") or (
                self.kind == "supply-drop" and len(self.corners) < 4):
            target = ":" + _corner_text(self.corners)
        elif self.signal is not None:
            target = ":" + self.signal
        if self.kind == "qp-fail":  # the grammar's own form: start and length
            return f"qp-fail@{self.start:g}={self.end - self.start:g}"
        when = f"@{self.start:g}" + ("" if math.isinf(self.end) else f"..{self.end:g}")
        value = ""
        if self.mode is not None:
            value = f"={self.mode}"
        elif self.value is not None:
            value = f"={self.value:g}"
        return f"{self.kind}{target}{when}{value}"

    def describe(self) -> str:
        """The fault in words (kind, corner or signal, time)."""
        where = ""
        if self.corners:
            where = (" at every corner" if len(self.corners) == 4 else
                     " at corner " + ", ".join(CORNER_NAMES[c].upper() for c in self.corners))
        lost = "valve closed" if self.mode == "closed" else "bypass open"
        value = f"{self.value:g}" if self.value is not None else ""
        what = {
            "stuck-spool": "spool stuck at its position",
            "lost-actuator": f"actuator lost ({lost})",
            "supply-drop": f"supply pressure at {value} P_s",
            "sensor-bias": f"bias {value} (SI) on {self.signal}",
            "sensor-noise": f"noise, std {value} (SI), on {self.signal}",
            "sensor-delay": f"delay {value} s on {self.signal}",
            "qp-fail": "every QP solve fails",
        }[self.kind]
        until = "" if math.isinf(self.end) else f" to {self.end:g} s"
        return f"{what}{where} from t = {self.start:g} s{until}"

    def window(self) -> tuple[float, float]:
        """``(start, end)`` [s]."""
        return self.start, self.end


def _corner_text(corners: tuple[int, ...]) -> str:
    return "all" if len(corners) == 4 else ",".join(CORNER_NAMES[c] for c in corners)


def _refuse(field: str, text: str, what: str, value: object, allowed: str) -> ParameterError:
    return ParameterError(f"{field} = {text!r}: {what} {value!r}; allowed: {allowed}")


def _number(field: str, text: str, what: str, raw: str, allowed: str) -> float:
    if not _NUMBER.match(raw.strip()):
        raise _refuse(field, text, what, raw, allowed)
    return float(raw)


def _corners(field: str, text: str, raw: str | None, *, default_all: bool) -> tuple[int, ...]:
    allowed = "fl, fr, rl, rr (or 1..4) or all"
    if raw is None:
        if default_all:
            return (0, 1, 2, 3)
        raise _refuse(field, text, "corner", None, allowed + " after ':'")
    key = raw.strip().lower()
    if key == "all":
        return (0, 1, 2, 3)
    if key in CORNER_NAMES:
        return (CORNER_NAMES.index(key),)
    if key in ("1", "2", "3", "4"):
        return (int(key) - 1,)
    raise _refuse(field, text, "corner", raw, allowed)


def parse_fault(text: object, *, field: str = "--fault") -> FaultSpec:
    """Parse one fault (:data:`GRAMMAR`, module docstring).

    Raises
    ------
    ParameterError
        Naming ``field``, the part of the text that is wrong and what is allowed.
    """
    if not isinstance(text, str) or not text.strip():
        raise ParameterError(f"{field} = {text!r}: allowed: a fault {GRAMMAR}, e.g. "
                             "'stuck-spool:fl@0.4'")
    text = text.strip()
    head, eq, value_raw = text.partition("=")
    if "@" not in head:
        raise ParameterError(f"{field} = {text!r}: no start time; allowed: {GRAMMAR}, e.g. "
                             "'supply-drop@0.5=0.6'")
    what, _, when = head.partition("@")
    kind, colon, target = what.partition(":")
    kind = kind.strip().lower()
    if kind not in FAULT_KINDS:
        raise _refuse(field, text, "kind", kind, ", ".join(FAULT_KINDS))
    target_raw = target if colon else None
    start_raw, dots, end_raw = when.partition("..")
    times = f"a time in [0, {MAX_TIME:g}] s"
    start = _number(field, text, "start time", start_raw, times)
    if not 0.0 <= start <= MAX_TIME:
        raise _refuse(field, text, "start time", start_raw, times)
    end = math.inf
    if dots:
        end = _number(field, text, "end time", end_raw, f"a time > start {start:g} s")
        if not start < end <= MAX_TIME:
            raise _refuse(field, text, "end time", end_raw, f"a time in ({start:g}, "
                          f"{MAX_TIME:g}] s")
    value = value_raw.strip() if eq else None
    if kind == "qp-fail":
        if target_raw is not None:
            raise _refuse(field, text, "target", target_raw, "none (qp-fail acts on the "
                          "controller's QP)")
        if value is None and not dots:
            raise ParameterError(f"{field} = {text!r}: qp-fail needs its length, '=SECONDS' "
                                 "or '..END'; e.g. 'qp-fail@0.5=0.1'")
        if value is not None and dots:
            raise ParameterError(f"{field} = {text!r}: qp-fail takes '=SECONDS' or '..END', "
                                 "not both")
        if value is not None:
            length = _number(field, text, "failure length", value, "a time > 0 s")
            if not 0.0 < length <= MAX_TIME:
                raise _refuse(field, text, "failure length", value, "a time in (0, 3600] s")
            end = start + length
        return FaultSpec(kind, start, end, value=end - start)
    if kind in PHYSICS_KINDS:
        corners = _corners(field, text, target_raw, default_all=kind == "supply-drop")
        if kind == "stuck-spool":
            if value is not None:
                raise _refuse(field, text, "value", value, "none (the spool freezes at its "
                              "position at the fault time)")
            return FaultSpec(kind, start, end, corners)
        if kind == "lost-actuator":
            if value not in LOST_MODES:
                raise _refuse(field, text, "mode", value, "'=closed' (valve flow zero) or "
                              "'=bypass' (chambers connected)")
            return FaultSpec(kind, start, end, corners, mode=value)
        if value is None:
            raise _refuse(field, text, "supply ratio", value, "'=RATIO' with 0 <= RATIO < 1 "
                          "(the new supply pressure over P_s)")
        ratio = _number(field, text, "supply ratio", value, "a number in [0, 1)")
        if not 0.0 <= ratio < 1.0:
            raise _refuse(field, text, "supply ratio", value, "a number in [0, 1) (the new "
                          "supply pressure over P_s)")
        return FaultSpec(kind, start, end, corners, value=ratio)
    # sensor faults
    signals = "a plant state name (z, theta_dot, U_1, x_v3, ...) or " + ", ".join(SIGNAL_GROUPS)
    if target_raw is None or not target_raw.strip():
        raise _refuse(field, text, "signal", target_raw, signals + " after ':'")
    signal = target_raw.strip()
    if signal not in _STATE_NAMES and signal not in SIGNAL_GROUPS:
        raise _refuse(field, text, "signal", signal, signals)
    if signal in ("all", "motion") and kind != "sensor-delay":
        raise _refuse(field, text, "signal", signal, "one quantity for a bias or noise "
                      f"(the units differ across {signal!r}): a state name or "
                      + ", ".join(g for g in SIGNAL_GROUPS if g not in ("all", "motion")))
    if value is None:
        raise _refuse(field, text, "value", value, {
            "sensor-bias": "'=BIAS' in the signal's SI unit",
            "sensor-noise": "'=STD' (> 0) in the signal's SI unit",
            "sensor-delay": f"'=SECONDS' in (0, {MAX_DELAY:g}]"}[kind])
    if kind == "sensor-delay":
        delay = _number(field, text, "delay", value, f"a time in (0, {MAX_DELAY:g}] s")
        if not 0.0 < delay <= MAX_DELAY:
            raise _refuse(field, text, "delay", value, f"a time in (0, {MAX_DELAY:g}] s")
        return FaultSpec(kind, start, end, signal=signal, value=delay)
    amount = _number(field, text, "bias" if kind == "sensor-bias" else "noise std", value,
                     "a finite number" if kind == "sensor-bias" else "a number > 0")
    if kind == "sensor-bias" and (amount == 0.0 or not math.isfinite(amount)):
        raise _refuse(field, text, "bias", value, "a finite number other than 0")
    if kind == "sensor-noise" and not (amount > 0.0 and math.isfinite(amount)):
        raise _refuse(field, text, "noise std", value, "a finite number > 0")
    return FaultSpec(kind, start, end, signal=signal, value=amount)


def parse_faults(values: object, *, field: str) -> tuple[FaultSpec, ...]:
    """A list of faults (strings of :data:`GRAMMAR` or :class:`FaultSpec`), each parsed;
    the field of the i-th is ``field[i]``."""
    if isinstance(values, str | FaultSpec) or not isinstance(values, Sequence):
        raise ParameterError(f"{field} = {values!r}: allowed: a list of faults {GRAMMAR}")
    out = []
    for i, item in enumerate(values):
        out.append(item if isinstance(item, FaultSpec) else parse_fault(item,
                                                                        field=f"{field}[{i}]"))
    return tuple(out)


DEFAULT_CHECK_FAULTS: tuple[FaultSpec, ...] = tuple(parse_fault(t, field="DEFAULT_CHECK_FAULTS")
                                                    for t in (
    "stuck-spool:fl@0.4",
    "lost-actuator:fl@0.3=closed",
    "lost-actuator:fl@0.3=bypass",
    "supply-drop@0.3=0.5",
    "sensor-bias:U_1@0=200",
    "sensor-noise:velocities@0=0.01",
    "sensor-noise:forces@0=20",
    "sensor-noise:spools@0=1e-05",
    "sensor-delay:motion@0=0.005",
    "qp-fail@0.3=0.1",
))
"""The single faults of ``ehas check`` (``[faults] check`` replaces them).  On the bump
at 20 km/h the front-left wheel reaches the bump at 0.36 s: the actuator faults start just
before it (the stuck spool in the middle of the front-left crossing, where the spool is
open); a bias of 200 N on the front-left force sensor (0.6 MPa of load pressure on the
alleyne-hedrick piston), noise of 1 cm/s (1 crad/s) on every velocity, of 20 N on every
force and of 0.01 mm on every spool position (the LVDT noise the valve fault monitor's
threshold is set against), a 5 ms delay of the body motion the ECU reads (its sensor path:
the displacements and velocities; the force loop's own force and spool sensors are read at
the corner, so their delays are faults of the corner's electronics, not of the ECU's sensor
path: ``sensor-delay:forces``, ``spools`` and ``all`` are run on demand and FAIL from 5, 1
and 1 ms), and 0.1 s of failed QP solves (20 MPC steps).  ``docs/howto/faults.md`` gives
the physical delay model and the measured curves."""


# --------------------------------------------------------------------------------------------
# Applying faults to a run
# --------------------------------------------------------------------------------------------


def _signal_indices(signal: str, state_names: Sequence[str]) -> list[int]:
    names = list(state_names)
    groups = {
        "displacements": names[:7], "velocities": names[7:14],
        "forces": [n for n in names if n.startswith("U_")],
        "spools": [n for n in names if n.startswith("x_v")],
        "pressures": [n for n in names if n.startswith(("P1_", "P2_"))],
        "motion": names[:14],
        "all": names,
    }
    chosen = groups.get(signal, [signal] if signal in names else [])
    return [names.index(n) for n in chosen]


def not_applicable(fault: FaultSpec, plant: Plant, controller: Block, *,
                   passive: bool = False) -> str | None:
    """Why ``fault`` does not apply to a run of ``controller`` on ``plant`` (None: it
    applies).  ``passive``: the run is the passive car (no actuator, no controller)."""
    if passive:
        return "the passive car has no actuator and no controller"
    if fault.kind in PHYSICS_KINDS and plant.actuator.n_states == 0:
        return "ideal force actuators (no valve, no cylinder)"
    if fault.kind == "qp-fail" and not isinstance(controller, QPMPCController):
        return "the controller solves no QP"
    if fault.kind in SENSOR_KINDS and not _signal_indices(fault.signal or "",
                                                          plant.state_names):
        return f"the plant has no measured signal {fault.signal!r}"
    return None


@dataclass
class FaultedSetup:
    """A faulted run's pieces: give them to :func:`~ehas.solvers.integrate.simulate`."""

    plant: Any
    """The plant (a :class:`~ehas.models.faults.FaultedPlant`, or the plant itself when no
    channel is needed)."""
    controller: Block
    """The controller, reading corrupted measurements where a sensor fault says so."""
    road: Road
    """The road with the fault channels appended (or the road itself)."""
    x0: np.ndarray
    """The initial state (the fault-free plant's equilibrium on the road at t = 0)."""
    faults: tuple[FaultSpec, ...]
    """The faults of the run."""
    qp_controller: QPMPCController | None = None
    """The QP-MPC whose solves a ``qp-fail`` fault makes fail (its meta has the counts)."""
    monitored: bool = False
    """The valve fault monitor runs in the loop (the controller gives 8 commands: the
    valve commands, then the bypass requests; :mod:`ehas.design.fullcar.fault_monitor`)."""


class _FaultChannels:
    """The road with the fault channels appended (a :class:`~ehas.solvers.plant.Road`)."""

    def __init__(self, road: Road, n_extra: int, gates: Sequence[tuple[int, FaultSpec, float]],
                 supply: Sequence[tuple[int, FaultSpec, float]],
                 errors: Sequence[tuple[int, FaultSpec, float, np.ndarray | None]],
                 delay_gate: tuple[int, FaultSpec] | None, control_dt: float) -> None:
        self._road = road
        self._n_extra = n_extra
        self._gates = tuple(gates)
        self._supply = tuple(supply)
        self._errors = tuple(errors)
        self._delay_gate = delay_gate
        self._dt = control_dt

    @property
    def duration(self) -> float:
        return float(self._road.duration)

    def at(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, float).reshape(-1)
        base = np.asarray(self._road.at(t), float).reshape(t.size, -1)
        extra = np.zeros((t.size, self._n_extra))

        def active(f: FaultSpec) -> np.ndarray:
            return ((t >= f.start) & (t < f.end)).astype(float)

        for column, fault, level in self._gates:
            extra[:, column] = np.maximum(extra[:, column], level * active(fault))
        scale = np.ones((t.size, 4))
        for corner, fault, ratio in self._supply:
            scale[:, corner] *= 1.0 - (1.0 - ratio) * active(fault)
        extra[:, 12:16] = scale
        ticks = np.floor(t / self._dt + 1e-6).astype(int)
        for column, fault, amount, noise in self._errors:
            if noise is None:
                extra[:, column] += amount * active(fault)
            else:
                k = np.clip(ticks, 0, noise.size - 1)
                extra[:, column] += amount * noise[k] * active(fault)
        if self._delay_gate is not None:
            column, fault = self._delay_gate
            extra[:, column] = active(fault)
        return np.hstack([base, CHANNEL_SCALE * extra])


RK4_REAL_LIMIT = 2.785
"""RK4's stability limit on the negative real axis, |λ| h ≤ 2.785."""


def prepare_faulted_run(faults: Sequence[FaultSpec], plant: Plant, controller: Block,
                        road: Road, *, control_dt: float, duration: float, seed: int,
                        plant_dt: float | None = None, field: str = "faults",
                        monitor: FaultMonitorSettings | None = None) -> FaultedSetup:
    """The plant, controller and road of a run with ``faults`` acting together.

    Parameters
    ----------
    faults : sequence of FaultSpec
        The faults of the run (at most one ``sensor-delay``).
    plant : Plant
        The fault-free plant.
    controller : Block
        The simulator-ready controller (``plant_state``, ``road`` -> ``command``).
    road : Road
    control_dt : float
        The controller tick [s] (noise is drawn once per tick; a delay is a whole number
        of ticks).
    duration : float
        The run length [s]; a fault must start within it.
    seed : int
        Seed of ``numpy.random.default_rng`` for the sensor noise (the faults draw in
        their order, one stream).
    plant_dt : float, optional
        The plant's RK4 step [s]: an open bypass adds the decay rate
        :data:`~ehas.models.hydraulics.BYPASS_DECAY_RATE`, which RK4 must resolve.
    field : str
        Names the faults in error messages.
    monitor : FaultMonitorSettings, optional
        The valve fault monitor of an EH plant (None or ``enabled = False``: none).  It
        sits between the controller and the plant, reading the same measured state as the
        controller (:func:`~ehas.design.fullcar.fault_monitor.monitored`), and the plant
        takes its bypass requests.

    Raises
    ------
    ParameterError
        A fault that does not apply (:func:`not_applicable`), starts after the run, two
        delays, or a delay that is not a whole number of ticks.
    """
    faults = tuple(faults)
    for f in faults:
        reason = not_applicable(f, plant, controller)
        if reason is not None:
            raise ParameterError(f"{field}: {f.text} does not apply to {controller.name!r}: "
                                 f"{reason}")
        if f.start >= duration:
            raise ParameterError(f"{field}: {f.text} starts at {f.start:g} s, after the end of "
                                 f"the run ({duration:g} s); allowed: a start < {duration:g} s")
    bypass = [f for f in faults if f.kind == "lost-actuator" and f.mode == "bypass"]
    if bypass and plant_dt is not None and BYPASS_DECAY_RATE * plant_dt > RK4_REAL_LIMIT:
        raise ParameterError(
            f"{field}: {bypass[0].text}: the open bypass decays at {BYPASS_DECAY_RATE:g} 1/s, "
            f"which RK4 at study.plant_dt = {plant_dt:g} s cannot resolve; allowed: plant_dt "
            f"<= {RK4_REAL_LIMIT / BYPASS_DECAY_RATE:.3g} s for this fault")
    delays = [f for f in faults if f.kind == "sensor-delay"]
    if len(delays) > 1:
        raise ParameterError(f"{field}: {len(delays)} sensor-delay faults in one run; allowed: "
                             "one")
    x0 = plant.equilibrium(q0=np.asarray(road.at(np.array([0.0])), float).reshape(-1))
    qp = controller if isinstance(controller, QPMPCController) else None
    windows = tuple(f.window() for f in faults if f.kind == "qp-fail")
    if qp is not None:
        qp.inject_failures(windows)
    channel_faults = [f for f in faults if f.kind != "qp-fail"]
    watch = monitor is not None and monitor.enabled and plant.kind != "ideal"
    if not channel_faults and not watch:
        return FaultedSetup(plant, controller, road, x0, faults, qp)
    if watch:
        controller = monitored(controller, plant, monitor, x0,  # type: ignore[arg-type]
                               control_dt)
    n_x = plant.n_states
    # the exogenous layout after the road: actuator channels, sensor errors, delay gate
    error_offset = N_ACTUATOR_CHANNELS
    gate_column = error_offset + n_x
    n_extra = gate_column + 1
    gates: list[tuple[int, FaultSpec, float]] = []
    supply: list[tuple[int, FaultSpec, float]] = []
    errors: list[tuple[int, FaultSpec, float, np.ndarray | None]] = []
    rng = np.random.default_rng(seed)
    n_ticks = int(math.floor(duration / control_dt + 1e-9)) + 2
    delay_samples, delay_indices, delay_gate = 0, (), None
    for f in channel_faults:
        if f.kind == "stuck-spool":
            gates += [(c, f, 1.0) for c in f.corners]
        elif f.kind == "lost-actuator":
            base = 4 if f.mode == "closed" else 8
            gates += [(base + c, f, 1.0) for c in f.corners]
        elif f.kind == "supply-drop":
            supply += [(c, f, float(f.value)) for c in f.corners]  # type: ignore[arg-type]
        elif f.kind == "sensor-delay":
            samples = float(f.value) / control_dt  # type: ignore[arg-type]
            if abs(samples - round(samples)) > 1e-6 * max(samples, 1.0) or round(samples) < 1:
                raise ParameterError(f"{field}: {f.text}: delay {f.value:g} s is not a whole "
                                     f"number of controller ticks ({control_dt:g} s); allowed: "
                                     f"a multiple of {control_dt:g} s")
            delay_samples = int(round(samples))
            delay_indices = tuple(_signal_indices(f.signal or "", plant.state_names))
            delay_gate = (gate_column, f)
        else:
            for j in _signal_indices(f.signal or "", plant.state_names):
                noise = rng.standard_normal(n_ticks) if f.kind == "sensor-noise" else None
                errors.append((error_offset + j, f, float(f.value), noise))  # type: ignore[arg-type]
    faulted_plant = FaultedPlant(plant, n_passthrough=n_x + 1, safe_state_inputs=watch)
    channels = SensorChannels(n_road=N_ROAD, n_exogenous=faulted_plant.n_road,
                              error_offset=N_ROAD + error_offset,
                              gate_index=N_ROAD + gate_column, scale=CHANNEL_SCALE,
                              delay_samples=delay_samples, delay_indices=delay_indices)
    wrapped = with_sensor_faults(controller, channels, n_states=n_x, x_initial=x0,
                                 sample_time=control_dt, name=controller.name)
    faulted_road = _FaultChannels(road, n_extra, gates, supply, errors, delay_gate, control_dt)
    return FaultedSetup(faulted_plant, wrapped, faulted_road, x0, faults, qp, watch)
