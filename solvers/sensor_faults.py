"""A controller that reads corrupted measurements: sensor errors and delay between the plant
and the controller, as one block.

The wrapped controller keeps its ports (``plant_state``, ``road`` [, ``road_ahead``] ->
``command``), but the ``road`` it is given is a wider exogenous input ``q_ext`` whose first
``n_road`` entries are the road and which carries, further on, the sensor errors (one per
plant state) and the gate of a delay (see ``ehas.faults``).  Per tick::

    measured = g · r_oldest + (1 − g) · x  +  e        (on the delayed states; x + e elsewhere)

with ``e = q_ext[error_offset : error_offset + n_x] / scale`` (noise and bias, scheduled in
time), ``g = q_ext[gate_index] / scale`` and ``r`` a shift register of the last
``delay_samples`` true values of the delayed states (its oldest entry is the value
``delay_samples`` ticks ago).  The controller then sees ``measured`` as its
``plant_state`` and ``q_ext[:n_road]`` as its ``road``.

A CasADi controller gives a CasADi block (the wrapper's operations inlined with the law's,
so the run stays one compiled loop); a Python controller gives a Python block that calls it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ehas.errors import ParameterError
from ehas.solvers.block import (
    STATE_IN,
    STATE_OUT,
    Block,
    CasadiBlock,
    Signal,
    WrappedPythonBlock,
)

__all__ = ["SensorChannels", "with_sensor_faults"]


@dataclass(frozen=True)
class SensorChannels:
    """Where the sensor errors sit on the exogenous input, and the delay."""

    n_road: int
    """Road entries at the front of the exogenous input."""
    n_exogenous: int
    """Size of the whole exogenous input."""
    error_offset: int
    """Index of the first of the ``n_x`` sensor errors."""
    gate_index: int
    """Index of the delay's gate."""
    scale: float
    """The channels carry ``value · scale`` (an exact power of two)."""
    delay_samples: int = 0
    """Length of the delay [controller ticks]; 0: no delay."""
    delay_indices: tuple[int, ...] = ()
    """Plant states read through the delay."""

    def __post_init__(self) -> None:
        for name in ("n_road", "n_exogenous", "error_offset", "gate_index", "delay_samples"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ParameterError(f"SensorChannels.{name} got {value!r}; allowed: an "
                                     "integer >= 0")
        if not (self.scale > 0 and np.isfinite(self.scale)):
            raise ParameterError(f"SensorChannels.scale got {self.scale!r}; allowed: > 0")
        if self.delay_samples and not self.delay_indices:
            raise ParameterError("SensorChannels: a delay needs delay_indices")


def _measured(x: Any, q: Any, r: Any, ch: SensorChannels, n_x: int) -> Any:
    """The measured plant state (SX, MX or numpy)."""
    errors = q[ch.error_offset:ch.error_offset + n_x] / ch.scale
    if not ch.delay_samples:
        return x + errors
    gate = q[ch.gate_index] / ch.scale
    n_d = len(ch.delay_indices)
    oldest = r[:n_d]
    idx = list(ch.delay_indices)
    if isinstance(x, np.ndarray):
        seen = x.copy()
        seen[idx] = gate * oldest + (1.0 - gate) * x[idx]
        return seen + errors
    parts = [x[i] for i in range(n_x)]
    for k, i in enumerate(idx):
        parts[i] = gate * oldest[k] + (1 - gate) * x[i]
    return ca.vertcat(*parts) + errors


def _shifted(x: Any, r: Any, ch: SensorChannels) -> Any:
    """The register after this tick: drop the oldest, append the current true values."""
    n_d = len(ch.delay_indices)
    idx = list(ch.delay_indices)
    if isinstance(x, np.ndarray):
        return np.concatenate([r[n_d:], x[idx]])
    return ca.vertcat(r[n_d:], *[x[i] for i in idx])


def with_sensor_faults(controller: Block, channels: SensorChannels, *, n_states: int,
                       x_initial: np.ndarray, sample_time: float,
                       name: str | None = None) -> Block:
    """``controller`` reading corrupted measurements (module docstring).

    Parameters
    ----------
    controller : Block
        Inputs ``plant_state`` (``n_states``), ``road`` (``channels.n_road``) and, for a
        Python block, optionally ``road_ahead``; output ``command``.
    channels : SensorChannels
    n_states : int
        Plant states.
    x_initial : ndarray
        The plant state the delay register starts filled with (the run's initial state).
    sample_time : float
        The controller tick [s] (used when ``controller`` is static).
    name : str, optional
        Default: the controller's name.

    Returns
    -------
    Block
        Inputs ``plant_state`` (``n_states``), ``road`` (``channels.n_exogenous``)
        [, ``road_ahead``]; output ``command``; state: the controller's, then the register.
    """
    for port in ("plant_state", "road"):
        controller.input(port)
    controller.output("command")
    if controller.input("plant_state").size != n_states:
        raise ParameterError(f"with_sensor_faults: controller {controller.name!r} reads "
                             f"{controller.input('plant_state').size} plant states; the plant "
                             f"has {n_states}")
    x_initial = np.asarray(x_initial, float).reshape(-1)
    if x_initial.shape != (n_states,):
        raise ParameterError(f"with_sensor_faults: x_initial has {x_initial.size} entries; "
                             f"allowed: {n_states}")
    register0 = np.tile(x_initial[list(channels.delay_indices)], channels.delay_samples)
    state_port = controller.input("plant_state")
    road_port = Signal("road", channels.n_exogenous, "mixed",
                       units=("m",) * channels.n_road
                       + ("-",) * (channels.n_exogenous - channels.n_road))
    inputs = [state_port if s.name == "plant_state" else road_port if s.name == "road" else s
              for s in controller.inputs]
    command = controller.output("command")
    dt = controller.sample_time if controller.sample_time is not None else sample_time
    label = name or controller.name
    x0 = np.concatenate([controller.initial_state(), register0])
    if isinstance(controller, CasadiBlock):
        return _casadi(controller, channels, n_states, inputs, command, dt, x0, label)
    return _SensorFaultedBlock(controller, channels, n_states, inputs, command, dt, x0, label)


def _casadi(controller: CasadiBlock, ch: SensorChannels, n_x: int, inputs: Sequence[Signal],
            command: Signal, dt: float, x0: np.ndarray, label: str) -> CasadiBlock:
    law = controller.step_function()
    sym = ca.SX if law.is_a("SXFunction") else ca.MX
    n_c = controller.n_states
    n_r = ch.delay_samples * len(ch.delay_indices)
    state = sym.sym(STATE_IN, n_c + n_r)
    args = {s.name: sym.sym(s.name, s.size) for s in inputs}
    c, r = state[:n_c], state[n_c:]
    x, q = args["plant_state"], args["road"]
    seen = _measured(x, q, r, ch, n_x)
    feeds = {"plant_state": seen, "road": q[:ch.n_road]}
    outs = law(c, *(feeds[n] for n in controller.input_names))
    outs = outs if isinstance(outs, tuple | list) else (outs,)
    k = controller.output_names.index("command")
    nxt = [outs[0]] + ([_shifted(x, r, ch)] if n_r else [])
    fun = ca.Function(f"sensor_faulted_{law.name()}", [state, *args.values()],
                      [ca.vertcat(*nxt), outs[1 + k]],
                      [STATE_IN, *args.keys()], [STATE_OUT, "command"])
    return CasadiBlock(fun, inputs, [command], dt, x0=x0, name=label)


class _SensorFaultedBlock(WrappedPythonBlock):
    """A Python controller reading corrupted measurements."""

    def __init__(self, inner: Block, ch: SensorChannels, n_x: int, inputs: Sequence[Signal],
                 command: Signal, dt: float, x0: np.ndarray, label: str) -> None:
        super().__init__(inner, label, dt, inputs, command, x0)
        self.channels = ch
        self._n_x = n_x

    def step(self, x: np.ndarray, *u: Any) -> tuple[np.ndarray, ...]:
        ch = self.channels
        state = np.asarray(x, float).reshape(-1)
        c, r = state[:self._n_c], state[self._n_c:]
        feeds = dict(zip(self.input_names, u, strict=True))
        plant_state = np.asarray(feeds["plant_state"], float).reshape(-1)
        q = np.asarray(feeds["road"], float).reshape(-1)
        feeds["plant_state"] = _measured(plant_state, q, r, ch, self._n_x)
        feeds["road"] = q[:ch.n_road]
        if "road_ahead" in feeds:
            feeds["road_ahead"] = _road_only(feeds["road_ahead"], ch.n_road)
        out = self.inner.step(c, *(feeds[n] for n in self.inner.input_names))
        r_next = _shifted(plant_state, r, ch) if ch.delay_samples else np.zeros(0)
        return np.concatenate([np.asarray(out[0], float).reshape(-1), r_next]), out[self._k]


def _road_only(ahead: Callable[[np.ndarray], np.ndarray], n_road: int
               ) -> Callable[[np.ndarray], np.ndarray]:
    """A preview ``road_ahead(times)`` cut to the road entries of the exogenous input."""
    return lambda ts: np.asarray(ahead(ts), float)[:, :n_road]
