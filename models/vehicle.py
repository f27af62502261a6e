"""The 7-DOF full car of the seed paper (eqs. 1–7), as a symbolic CasADi model.

State order (docs/conventions.md): ``[z, θ, φ, z_u1..z_u4, ż, θ̇, φ̇, ż_u1..ż_u4]``.  Corner order FL,
FR, RL, RR.  The equations are written once, from the single corner map

.. math::

    z_c = T(q_b), \\qquad T = \\begin{bmatrix} 1 & -a & l/2 \\\\ 1 & -a & -l/2 \\\\
                                     1 & b & l/2 \\\\ 1 & b & -l/2 \\end{bmatrix}

(exact: ``z_i = z ∓ a sin θ ± (l/2) sin φ``).  The suspension force on the body at corner
i is ``F_i = k_i (z_i − z_ui) + c_i (ż_i − ż_ui) − U_i``; it acts downward on the body and
upward on the wheel.  By virtual work the generalised force on ``(z, θ, φ)`` is
``−J(q_b)ᵀ F`` with ``J = ∂z_c/∂q_b`` (``= T`` for small angles), so the signs of the
paper's eq. (1) follow from eq. (4) automatically.  Linear matrices are CasADi Jacobians of
these expressions, never typed a second time.

The model is written in deviations from static equilibrium: gravity cancels against the
spring preload and does not appear.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ehas.models.params import VehicleParams

__all__ = ["FullCar", "LinearModel", "BODY_STATE_NAMES", "BODY_STATE_UNITS",
           "BODY_STATE_SCALES", "OUTPUT_NAMES", "N_BODY_STATES", "PERFORMANCE_NAMES"]

BODY_STATE_NAMES: tuple[str, ...] = (
    "z", "theta", "phi", "z_u1", "z_u2", "z_u3", "z_u4",
    "z_dot", "theta_dot", "phi_dot", "z_u1_dot", "z_u2_dot", "z_u3_dot", "z_u4_dot")
"""Names of the 14 body states, in order [m, rad, m/s, rad/s]."""

BODY_STATE_UNITS: tuple[str, ...] = (
    "m", "rad", "rad", "m", "m", "m", "m", "m/s", "rad/s", "rad/s", "m/s", "m/s", "m/s", "m/s")
"""SI units of the 14 body states."""

BODY_STATE_SCALES: tuple[float, ...] = (1e-2,) * 7 + (1e-1,) * 7
"""Typical magnitudes of the body states: displacements 1e-2 m (rad), velocities 1e-1 m/s
(rad/s)."""

OUTPUT_NAMES: tuple[str, ...] = (
    "heave_acc", "pitch_acc", "roll_acc",
    "deflection_1", "deflection_2", "deflection_3", "deflection_4")
"""Names of the outputs of eq. (7): body accelerations and the four deflections z_i − z_ui."""

N_BODY_STATES = 14

PERFORMANCE_NAMES: tuple[str, ...] = (
    "heave_acc", "pitch_acc", "roll_acc", "stroke_1", "stroke_2", "stroke_3", "stroke_4",
    "tyre_deflection_1", "tyre_deflection_2", "tyre_deflection_3", "tyre_deflection_4",
    "force_1", "force_2", "force_3", "force_4")
"""Performance outputs of the optimal-control baselines: body accelerations, strokes
z_i − z_ui [m], tyre deflections z_ui − q_i [m] and actuator forces U_i [N]."""


@dataclass(frozen=True)
class LinearModel:
    """Linear model ẋ = A x + B U + E q, y = C x + D_u U + D_q q (eq. 6–7, corrected).

    Attributes
    ----------
    A : (14, 14) ndarray
    B : (14, 4) ndarray
        Input matrix of the actuator forces U [N].
    E : (14, 4) ndarray
        Input matrix of the road heights q [m].
    C : (7, 14) ndarray
        Outputs of eq. (7): [z̈, θ̈, φ̈, z_i − z_ui].
    D_u : (7, 4) ndarray
        Feedthrough of the forces into the body accelerations (docs/theory/corrections.md).
    D_q : (7, 4) ndarray
        Feedthrough of the road (zero for this model, kept for generality).
    """

    A: np.ndarray
    B: np.ndarray
    E: np.ndarray
    C: np.ndarray
    D_u: np.ndarray
    D_q: np.ndarray

    @property
    def D(self) -> np.ndarray:
        """[D_u, D_q]: the feedthrough of the stacked input [U; q]."""
        return np.hstack([self.D_u, self.D_q])


def _column(values: Any) -> ca.DM | ca.SX:
    """Stacked parameter values as a CasADi column: a DM of the numbers, or the SX symbols
    of a parametric plant (:meth:`ehas.models.plant.Plant.parametric_dynamics`)."""
    if isinstance(values, ca.SX):
        return values
    if any(isinstance(v, ca.SX) for v in values):
        return ca.vertcat(*values)
    return ca.DM(values)


class FullCar:
    """Symbolic 7-DOF full-car body with four wheels.

    Parameters
    ----------
    params : VehicleParams
        Body and corner parameters (numbers; a parametric plant passes CasADi symbols for
        the masses, inertias, springs, dampers and tyres, with the same field names).
    small_angle : bool, default True
        With True the corner map is the constant T (paper eq. 5).  With False the exact
        ``sin`` kinematics of eq. (4) are used, so that the small-angle error can be measured.

    Attributes
    ----------
    x : casadi.SX (14,)
        Body state symbol.
    u : casadi.SX (4,)
        Actuator forces U_i [N] (positive pushes the body up, the wheel down).
    q : casadi.SX (4,)
        Road heights under the four wheels [m].
    """

    n_states = N_BODY_STATES
    n_inputs = 4
    n_road = 4

    def __init__(self, params: VehicleParams, *, small_angle: bool = True) -> None:
        self.params = params
        self.small_angle = bool(small_angle)
        self.x = ca.SX.sym("x", self.n_states)
        self.u = ca.SX.sym("U", self.n_inputs)
        self.q = ca.SX.sym("q", self.n_road)
        self._xdot = self.rhs(self.x, self.u, self.q)
        self._y = self.outputs(self.x, self.u, self.q)

    # -- kinematics -------------------------------------------------------------------------
    def corner_positions(self, body_positions: ca.SX) -> ca.SX:
        """Body heights at the four corners z_i [m] from (z, θ, φ) (eq. 4, or eq. 5)."""
        p = self.params
        z, theta, phi = body_positions[0], body_positions[1], body_positions[2]
        s_theta = theta if self.small_angle else ca.sin(theta)
        s_phi = phi if self.small_angle else ca.sin(phi)
        half = p.track_width / 2.0
        a, b = p.front_distance, p.rear_distance
        return ca.vertcat(z - a * s_theta + half * s_phi, z - a * s_theta - half * s_phi,
                          z + b * s_theta + half * s_phi, z + b * s_theta - half * s_phi)

    def corner_map(self, body_positions: ca.SX) -> ca.SX:
        """The corner Jacobian J = ∂z_c/∂(z, θ, φ) (4×3); equals T for small angles."""
        qb = ca.SX.sym("qb", 3)
        jac = ca.Function("J", [qb], [ca.jacobian(self.corner_positions(qb), qb)])
        return jac(body_positions)

    def deflections(self, x: ca.SX) -> ca.SX:
        """Suspension deflections z_i − z_ui [m]."""
        return self.corner_positions(x[0:3]) - x[3:7]

    def deflection_rates(self, x: ca.SX) -> ca.SX:
        """Deflection rates ż_i − ż_ui [m/s]."""
        return self.corner_velocities(x) - x[10:14]

    def corner_velocities(self, x: ca.SX) -> ca.SX:
        """Absolute body velocities at the corners ż_i [m/s]."""
        return ca.mtimes(self.corner_map(x[0:3]), x[7:10])

    def tyre_loads(self, x: ca.SX, q: ca.SX) -> ca.SX:
        """Dynamic tyre loads k_ti (q_i − z_ui) [N]; positive adds to the static load."""
        kt = _column(self.params.tyre_stiffness)
        return kt * (q - x[3:7])

    def suspension_forces(self, x: ca.SX, u: ca.SX) -> ca.SX:
        """F_i = k_i (z_i − z_ui) + c_i (ż_i − ż_ui) − U_i [N] (eq. 2)."""
        p = self.params
        k = _column(p.spring_stiffness)
        c = _column(p.damping)
        return k * self.deflections(x) + c * self.deflection_rates(x) - u

    # -- dynamics ---------------------------------------------------------------------------
    def rhs(self, x: ca.SX, u: ca.SX, q: ca.SX) -> ca.SX:
        """ẋ = f(x, U, q) of the body and wheels (eqs. 1–3)."""
        p = self.params
        forces = self.suspension_forces(x, u)
        body_mass = ca.diag(_column([p.sprung_mass, p.pitch_inertia, p.roll_inertia]))
        generalised = -ca.mtimes(self.corner_map(x[0:3]).T, forces)
        body_acc = ca.solve(body_mass, generalised)
        wheel_acc = (forces + self.tyre_loads(x, q)) / _column(p.unsprung_mass)
        return ca.vertcat(x[7:14], body_acc, wheel_acc)

    def outputs(self, x: ca.SX, u: ca.SX, q: ca.SX) -> ca.SX:
        """Outputs of eq. (7), corrected: [z̈, θ̈, φ̈, z_i − z_ui]."""
        return ca.vertcat(self.rhs(x, u, q)[7:10], self.deflections(x))

    def performance(self, x: ca.SX, u: ca.SX, q: ca.SX) -> ca.SX:
        """Performance outputs (:data:`PERFORMANCE_NAMES`) of LQR and QP-MPC."""
        return ca.vertcat(self.rhs(x, u, q)[7:10], self.deflections(x), x[3:7] - q, u)

    def linear_performance(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(C_z, D_zu, D_zq) of the performance outputs at the origin (CasADi Jacobians)."""
        z = self.performance(self.x, self.u, self.q)
        jac = ca.Function("perf_jac", [self.x, self.u, self.q], [
            ca.jacobian(z, self.x), ca.jacobian(z, self.u), ca.jacobian(z, self.q)])
        zero = np.zeros(4)
        return tuple(np.array(m) for m in jac(np.zeros(self.n_states), zero, zero))

    def dynamics(self) -> ca.Function:
        """casadi.Function ``full_car(x, U, q) -> xdot``."""
        return ca.Function("full_car", [self.x, self.u, self.q], [self._xdot],
                           ["x", "U", "q"], ["xdot"])

    def output_function(self) -> ca.Function:
        """casadi.Function ``full_car_outputs(x, U, q) -> y``."""
        return ca.Function("full_car_outputs", [self.x, self.u, self.q], [self._y],
                           ["x", "U", "q"], ["y"])

    def mass_matrix(self) -> np.ndarray:
        """Diagonal generalised mass matrix [m, J_y, J_x, m_u1..m_u4] (small angles)."""
        p = self.params
        return np.diag([p.sprung_mass, p.pitch_inertia, p.roll_inertia, *p.unsprung_mass])

    def linear(self, x0: np.ndarray | None = None, u0: np.ndarray | None = None,
               q0: np.ndarray | None = None) -> LinearModel:
        """Linearisation at (x0, U0, q0), default the origin, by CasADi Jacobians."""
        x0 = np.zeros(self.n_states) if x0 is None else np.asarray(x0, float)
        u0 = np.zeros(self.n_inputs) if u0 is None else np.asarray(u0, float)
        q0 = np.zeros(self.n_road) if q0 is None else np.asarray(q0, float)
        jac = ca.Function("full_car_jac", [self.x, self.u, self.q], [
            ca.jacobian(self._xdot, self.x), ca.jacobian(self._xdot, self.u),
            ca.jacobian(self._xdot, self.q), ca.jacobian(self._y, self.x),
            ca.jacobian(self._y, self.u), ca.jacobian(self._y, self.q)])
        mats = [np.array(m) for m in jac(x0, u0, q0)]
        return LinearModel(*mats)
