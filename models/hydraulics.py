"""Actuator models: ideal force, load-pressure EH cylinder, two-chamber asymmetric cylinder.

All three share one small interface (vectorised over the four corners, CasADi SX):

- ``n_states``: states of all four actuators together, laid out block by block
  (e.g. ``[U_1..U_4, x_v1..x_v4]`` for the load-pressure cylinder, docs/conventions.md);
- ``rhs(a, stroke, stroke_rate, command)``: the actuator state derivative;
- ``force(a, command)``: the force U_i that pushes the body up and the wheel down [N];
- ``pressure_margin(a)``: the smallest orifice/chamber pressure margin [Pa];
- ``clip_active(a)``: 1 where the physical clip of the orifice pressure drop is active.

The valve command is saturated at ``command_limit`` inside the model: that is the valve's
own limit, so that a controller can never drive the spool past ``k_v · command_limit``.

The square root of the orifice pressure drop (docs/theory/corrections.md) is taken of a smooth
clip at zero, ``½(Δp + √(Δp² + ε²))`` with ε = ``clip_smoothing``: flow stays physical and
differentiable when an aggressive command asks for more force than ``A_p P_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import casadi as ca
import numpy as np

from ehas.errors import ParameterError
from ehas.models.params import HydraulicParams

__all__ = ["IdealActuator", "LoadPressureCylinder", "TwoChamberCylinder", "smooth_positive",
           "make_actuator", "flow_gain", "ACTUATOR_KINDS", "ActuatorFaults",
           "BYPASS_DECAY_RATE"]

ACTUATOR_KINDS = ("ideal", "eh", "two-chamber")

BYPASS_DECAY_RATE = 1.0e4
"""Decay rate α·C_b of the load pressure through an open bypass [1/s] (C_b: the bypass's
laminar conductance, m⁵/(N·s)).  With the chambers connected the force decays as
exp(−α C_b t), τ = 0.1 ms, and a moving piston sees a residual damping
α A_p²/(α C_b) = A_p²/C_b (507 N·s/m on the alleyne-hedrick actuator against the car's
1600 N·s/m dampers).  A larger rate is a stiffer bypass: RK4 at the default plant step
0.1 ms is stable up to α C_b ≈ 2.8e4 1/s, so 1e4 keeps one compiled step size
(docs/howto/faults.md)."""


@dataclass(frozen=True)
class ActuatorFaults:
    """Fault inputs of the four actuators (CasADi expressions, one entry per corner).

    Each is an exogenous input scheduled in time (``docs/howto/faults.md``), so the plant
    stays one function ``f(x, u, q)``.  With every gate 0 and ``supply_scale`` 1 the
    equations are the fault-free ones.

    Attributes
    ----------
    stuck : SX (4)
        1 where the spool is stuck: ``ẋ_v = 0``, the spool keeps its position.
    closed : SX (4)
        1 where the valve is lost closed: no valve flow, the pressures follow the piston.
    bypass : SX (4)
        1 where the bypass is open: the chambers are connected through the conductance
        ``C_b`` (:data:`BYPASS_DECAY_RATE` = α C_b) and the force collapses.
    supply_scale : SX (4)
        The supply pressure is ``supply_scale · P_s`` (1: nominal).
    """

    stuck: ca.SX
    closed: ca.SX
    bypass: ca.SX
    supply_scale: ca.SX

    N_CHANNELS: ClassVar[int] = 16
    """Entries of :meth:`from_vector`'s vector: stuck, closed, bypass, supply scale."""

    @classmethod
    def from_vector(cls, v: ca.SX) -> ActuatorFaults:
        """The faults from one 16-vector ``[stuck (4); closed (4); bypass (4); scale (4)]``."""
        return cls(v[0:4], v[4:8], v[8:12], v[12:16])

    def supply(self, supply_pressure: float) -> ca.SX:
        """The supply pressure of each corner [Pa]."""
        return supply_pressure * self.supply_scale


def _supply(p: HydraulicParams, faults: ActuatorFaults | None) -> ca.SX | float:
    return p.supply_pressure if faults is None else faults.supply(p.supply_pressure)


def smooth_positive(value: ca.SX, width: float) -> ca.SX:
    """Smooth clip at zero, ½(v + √(v² + w²)); exact max(v, 0) for ``width = 0``."""
    if width == 0.0:
        return ca.fmax(value, 0.0)
    return 0.5 * (value + ca.sqrt(value * value + width * width))


def _saturate(value: ca.SX, limit: float) -> ca.SX:
    return ca.fmin(ca.fmax(value, -limit), limit)


class IdealActuator:
    """An ideal force source: U_i equals the command [N], with no dynamics."""

    kind = "ideal"
    n_states = 0
    state_names: tuple[str, ...] = ()
    state_units: tuple[str, ...] = ()
    state_scales: tuple[float, ...] = ()
    command_unit = "N"

    def __init__(self, force_limit: float | None = None) -> None:
        self.force_limit = force_limit

    def rhs(self, a: ca.SX, stroke: ca.SX, stroke_rate: ca.SX, command: ca.SX) -> ca.SX:
        return ca.SX(0, 1)

    def force(self, a: ca.SX, command: ca.SX) -> ca.SX:
        return command if self.force_limit is None else _saturate(command, self.force_limit)

    def pressure_margin(self, a: ca.SX, faults: ActuatorFaults | None = None) -> ca.SX | None:
        """None: an ideal actuator has no pressure (``faults`` has nothing to act on)."""
        return None

    def clip_active(self, a: ca.SX, faults: ActuatorFaults | None = None) -> ca.SX:
        return ca.SX.zeros(4)

    def rest_state(self) -> np.ndarray:
        return np.zeros(0)


class LoadPressureCylinder:
    """Valve-controlled cylinder in load-pressure form (paper eqs. 8–10, corrected).

    .. math::

        \\dot U = -\\beta U - \\alpha A_p^2 \\dot s
                  + \\gamma A_p x_v \\sqrt{\\max_\\varepsilon(P_s - \\mathrm{sgn}(x_v) U/A_p)},
        \\qquad \\dot x_v = (-x_v + k_v\\, \\mathrm{sat}(i_v)) / \\tau

    with the stroke rate ``ṡ = ż_i − ż_ui``.  States ``[U_1..U_4, x_v1..x_v4]`` in N and m.
    The pressure margin is ``P_s − |U|/A_p`` [Pa] (docs/conventions.md).

    State scaling: fixed-step RK4 is invariant under a constant linear change of state
    variables, so scaling U to kN (docs/theory/equations.md §2) would not change a single
    digit of the fixed-step results.  It matters for error-controlled integrators; those get
    per-state absolute tolerances instead (see :func:`ehas.solvers.integrate.state_scales`).
    """

    kind = "eh"
    n_states = 8
    state_names = tuple(f"U_{i}" for i in range(1, 5)) + tuple(f"x_v{i}" for i in range(1, 5))
    state_units = ("N",) * 4 + ("m",) * 4
    state_scales = (1e3,) * 4 + (1e-3,) * 4
    """Typical magnitudes: forces 1e3 N, spool positions 1e-3 m."""
    command_unit = "A"

    def __init__(self, params: HydraulicParams) -> None:
        self.params = params

    def orifice_drop(self, a: ca.SX, faults: ActuatorFaults | None = None) -> ca.SX:
        """P_s − sgn(x_v) U / A_p [Pa], before the clip."""
        p = self.params
        return _supply(p, faults) - ca.sign(a[4:8]) * a[0:4] / p.piston_area

    def rhs(self, a: ca.SX, stroke: ca.SX, stroke_rate: ca.SX, command: ca.SX,
            faults: ActuatorFaults | None = None) -> ca.SX:
        """The state derivative; ``faults`` adds the fault terms (:class:`ActuatorFaults`):
        the valve flow times (1 − closed), the bypass leak −bypass·α C_b U, the spool rate
        times (1 − stuck) and the supply ``supply_scale · P_s``."""
        p = self.params
        force, spool = a[0:4], a[4:8]
        drop = smooth_positive(self.orifice_drop(a, faults), p.clip_smoothing)
        valve_flow_term = p.gamma * p.piston_area * spool * ca.sqrt(drop)
        force_rate = -p.beta * force - p.alpha * p.piston_area**2 * stroke_rate
        spool_rate = (-spool + p.valve_gain * _saturate(command, p.command_limit)) \
            / p.spool_time_constant
        if faults is None:
            return ca.vertcat(force_rate + valve_flow_term, spool_rate)
        force_rate = (force_rate + (1 - faults.closed) * valve_flow_term
                      - faults.bypass * BYPASS_DECAY_RATE * force)
        return ca.vertcat(force_rate, (1 - faults.stuck) * spool_rate)

    def force(self, a: ca.SX, command: ca.SX) -> ca.SX:
        return a[0:4]

    def spool_position(self, a: ca.SX) -> ca.SX:
        """Spool positions x_v [m]."""
        return a[4:8]

    def pressure_margin(self, a: ca.SX, faults: ActuatorFaults | None = None) -> ca.SX:
        p = self.params
        return _supply(p, faults) - ca.fabs(a[0:4]) / p.piston_area

    def clip_active(self, a: ca.SX, faults: ActuatorFaults | None = None) -> ca.SX:
        return ca.if_else(self.orifice_drop(a, faults) < 0, 1.0, 0.0)

    def rest_state(self) -> np.ndarray:
        return np.zeros(self.n_states)

    def flow_spool(self, stroke_rate: ca.SX, force: ca.SX) -> ca.SX:
        """Spool position whose flow matches the stroke rate (inverse valve model) [m].

        ``x_v = α A_p ṡ / (γ √(P_s − sgn(ṡ) U/A_p))``: the opening that passes the flow the
        moving piston displaces, so that the force does not change.  The pressure drop is
        floored at 1e-3 P_s, so that the inverse stays finite at the stall force.
        """
        p = self.params
        drop = ca.fmax(p.supply_pressure - ca.sign(stroke_rate) * force / p.piston_area,
                       1e-3 * p.supply_pressure)
        return p.alpha * p.piston_area * stroke_rate / (p.gamma * ca.sqrt(drop))


class TwoChamberCylinder:
    """Asymmetric cylinder with two chambers and a critically lapped 4-way valve.

    Head area A_1 = A_p, rod-side area A_2 = A_1/r.  States ``[P1_1..4, P2_1..4, x_v1..4]``.
    For a positive spool, supply feeds chamber 1 and chamber 2 drains to tank (P_r = 0):

    .. math::

        Q_1 = k\\, x_v \\sqrt{P_s - P_1},\\quad Q_2 = k\\, x_v \\sqrt{P_2}\\quad (x_v \\ge 0)

        Q_1 = k\\, x_v \\sqrt{P_1},\\quad Q_2 = k\\, x_v \\sqrt{P_s - P_2}\\quad (x_v < 0)

        \\dot P_1 = \\tfrac{\\alpha}{2} (Q_1 - A_1 \\dot s - Q_{lk}),\\quad
        \\dot P_2 = \\tfrac{\\alpha}{2} (-Q_2 + A_2 \\dot s + Q_{lk}),\\quad U = A_1P_1 - A_2P_2

    with k = √2 γ/α (so that a symmetric cylinder reduces exactly to the load-pressure form),
    β_e/V_i = α/2 (each chamber half of V_t) and a piston leakage Q_lk = (β/α) U/A_1 that
    reduces to the load-pressure leakage.  [choice] The chamber volumes are held constant: the
    seed's α = 4.515e13 N/m⁵ implies V_t/2 ≈ 33 cm³ (with β_e = 750 MPa), which a ±8 cm
    stroke of a 13 cm² piston would empty, so a stroke-dependent volume would not be
    physical with these numbers.  At rest both chambers sit at pressures with zero force,
    P_10 = 2P_m/(1+r), P_20 = r P_10 (P_m = ``mean_pressure``).
    """

    kind = "two-chamber"
    n_states = 12
    state_names = (tuple(f"P1_{i}" for i in range(1, 5)) + tuple(f"P2_{i}" for i in range(1, 5))
                   + tuple(f"x_v{i}" for i in range(1, 5)))
    state_units = ("Pa",) * 8 + ("m",) * 4
    state_scales = (1e6,) * 8 + (1e-3,) * 4
    """Typical magnitudes: pressures 1e6 Pa, spool positions 1e-3 m."""
    command_unit = "A"

    def __init__(self, params: HydraulicParams) -> None:
        self.params = params
        self.head_area = params.piston_area
        self.rod_area = params.piston_area / params.area_ratio

    def _drops(self, a: ca.SX, faults: ActuatorFaults | None = None
               ) -> tuple[ca.SX, ca.SX]:
        p = self.params
        p1, p2, spool = a[0:4], a[4:8], a[8:12]
        supply = _supply(p, faults)
        positive = spool >= 0
        drop1 = ca.if_else(positive, supply - p1, p1)
        drop2 = ca.if_else(positive, p2, supply - p2)
        return drop1, drop2

    def rhs(self, a: ca.SX, stroke: ca.SX, stroke_rate: ca.SX, command: ca.SX,
            faults: ActuatorFaults | None = None) -> ca.SX:
        """The state derivative; ``faults`` (:class:`ActuatorFaults`) adds the fault terms:
        both valve flows times (1 − closed), a bypass flow
        bypass · C_b (P_1 − P_2) from chamber 1 to chamber 2 (C_b = α C_b / α with
        α C_b = :data:`BYPASS_DECAY_RATE`: P_1 − P_2 decays at that rate), the spool rate
        times (1 − stuck) and the supply ``supply_scale · P_s``."""
        p = self.params
        spool = a[8:12]
        k = math.sqrt(2.0) * p.gamma / p.alpha
        drop1, drop2 = self._drops(a, faults)
        flow1 = k * spool * ca.sqrt(smooth_positive(drop1, p.clip_smoothing))
        flow2 = k * spool * ca.sqrt(smooth_positive(drop2, p.clip_smoothing))
        leak = (p.beta / p.alpha) * self.force(a, command) / self.head_area
        if faults is not None:
            flow1 = (1 - faults.closed) * flow1
            flow2 = (1 - faults.closed) * flow2
            leak = leak + faults.bypass * (BYPASS_DECAY_RATE / p.alpha) * (a[0:4] - a[4:8])
        dp1 = 0.5 * p.alpha * (flow1 - self.head_area * stroke_rate - leak)
        dp2 = 0.5 * p.alpha * (-flow2 + self.rod_area * stroke_rate + leak)
        spool_rate = (-spool + p.valve_gain * _saturate(command, p.command_limit)) \
            / p.spool_time_constant
        if faults is not None:
            spool_rate = (1 - faults.stuck) * spool_rate
        return ca.vertcat(dp1, dp2, spool_rate)

    def force(self, a: ca.SX, command: ca.SX) -> ca.SX:
        return self.head_area * a[0:4] - self.rod_area * a[4:8]

    def spool_position(self, a: ca.SX) -> ca.SX:
        """Spool positions x_v [m]."""
        return a[8:12]

    def pressure_margin(self, a: ca.SX, faults: ActuatorFaults | None = None) -> ca.SX:
        p1, p2 = a[0:4], a[4:8]
        supply = _supply(self.params, faults)
        return ca.fmin(ca.fmin(p1, supply - p1), ca.fmin(p2, supply - p2))

    def clip_active(self, a: ca.SX, faults: ActuatorFaults | None = None) -> ca.SX:
        drop1, drop2 = self._drops(a, faults)
        return ca.if_else(ca.fmin(drop1, drop2) < 0, 1.0, 0.0)

    def rest_state(self) -> np.ndarray:
        p = self.params
        p10 = 2.0 * p.mean_pressure / (1.0 + p.area_ratio)
        return np.concatenate([np.full(4, p10), np.full(4, p.area_ratio * p10), np.zeros(4)])


def make_actuator(kind: str, params: HydraulicParams
                  ) -> IdealActuator | LoadPressureCylinder | TwoChamberCylinder:
    """Actuator by name: ``"ideal"``, ``"eh"`` (load-pressure) or ``"two-chamber"``."""
    if kind == "ideal":
        return IdealActuator()
    if kind == "eh":
        return LoadPressureCylinder(params)
    if kind == "two-chamber":
        return TwoChamberCylinder(params)
    raise ParameterError(f"actuator kind {kind!r} is unknown; allowed: {list(ACTUATOR_KINDS)}")


def flow_gain(hydraulics: HydraulicParams) -> float:
    """Force-rate gain of the valve command at no load, K_f = k_v γ A_p √P_s [N/(s·A)]."""
    h = hydraulics
    return h.valve_gain * h.gamma * h.piston_area * math.sqrt(h.supply_pressure)
