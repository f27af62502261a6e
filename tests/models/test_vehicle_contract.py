"""Contract of ehas.models.vehicle beyond test_vehicle.py: the parts a mutation run found
unchecked (docs/testing/mutation.md, "Models, fractional and fuzzy modules").

The exported casadi.Functions (names, inputs, values), the default kinematics, and the
linearisation away from the origin, checked against matrices typed from eq. (4) and
against central finite differences (a second method).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ehas.models.params import load_preset
from ehas.models.vehicle import FullCar

VEHICLE = load_preset("seed").vehicle
A_, B_, L_ = 1.4, 1.7, 1.5               # a, b, l of the seed [m] (docs/theory/parameters.md)
M_, JY, JX, MU = 1500.0, 2100.0, 450.0, 45.0
K_, C_, KT = 14000.0, 1600.0, 240000.0


def hand_model() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, E, T) of eq. (6), typed from eq. (4) and the seed's numbers."""
    h = L_ / 2
    t = np.array([[1, -A_, h], [1, -A_, -h], [1, B_, h], [1, B_, -h]], float)
    mass = np.diag([M_, JY, JX, MU, MU, MU, MU])
    coupling = np.hstack([t, -np.eye(4)])
    stiff = K_ * coupling.T @ coupling + np.diag([0, 0, 0, KT, KT, KT, KT])
    damp = C_ * coupling.T @ coupling
    a = np.block([[np.zeros((7, 7)), np.eye(7)],
                  [-np.linalg.solve(mass, stiff), -np.linalg.solve(mass, damp)]])
    b = np.vstack([np.zeros((7, 4)), np.linalg.solve(mass, np.vstack([t.T, -np.eye(4)]))])
    e = np.vstack([np.zeros((10, 4)), KT / MU * np.eye(4)])
    return a, b, e, t


RNG = np.random.default_rng(17)
X = RNG.normal(scale=0.02, size=14)
U = RNG.normal(scale=500.0, size=4)
Q = RNG.normal(scale=0.01, size=4)


def test_dynamics_function_is_named_and_equals_the_hand_model() -> None:
    f = FullCar(VEHICLE).dynamics()
    assert f.name() == "full_car"
    assert f.name_in() == ["x", "U", "q"] and f.name_out() == ["xdot"]
    a, b, e, _ = hand_model()
    # Called by the documented input names; 1e-9 relative to ẋ entries up to ~1e2.
    xdot = np.array(f(x=X, U=U, q=Q)["xdot"]).ravel()
    np.testing.assert_allclose(xdot, a @ X + b @ U + e @ Q, rtol=1e-12, atol=1e-9)


def test_output_function_is_named_and_equals_the_hand_model() -> None:
    g = FullCar(VEHICLE).output_function()
    assert g.name() == "full_car_outputs"
    assert g.name_in() == ["x", "U", "q"] and g.name_out() == ["y"]
    a, b, e, t = hand_model()
    y = np.array(g(x=X, U=U, q=Q)["y"]).ravel()
    acc = (a @ X + b @ U + e @ Q)[7:10]
    np.testing.assert_allclose(y[:3], acc, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(y[3:], t @ X[:3] - X[3:7], rtol=1e-12, atol=1e-15)


def test_default_kinematics_is_small_angle() -> None:
    # Paper eq. (5) is the default: z_1 = z − a θ + (l/2) φ with no sine.
    car = FullCar(VEHICLE)
    assert car.small_angle is True
    z, th, ph = 0.01, 0.3, -0.2
    got = np.array(car.corner_positions(ca.DM([z, th, ph]))).ravel()
    np.testing.assert_allclose(got[0], z - A_ * th + L_ / 2 * ph, rtol=1e-15)


def central_jacobian(fun, point: np.ndarray, step: float) -> np.ndarray:
    """Central finite differences of a vector function, column by column."""
    cols = []
    for k in range(point.size):
        dp = np.zeros(point.size)
        dp[k] = step
        cols.append((fun(point + dp) - fun(point - dp)) / (2 * step))
    return np.stack(cols, axis=1)


def test_linearisation_away_from_the_origin_matches_finite_differences() -> None:
    # Exact sin kinematics at θ = 0.2, φ = −0.15 with a force and a road height applied:
    # A then depends on x0, U0 and q0 (the generalised force −J(θ, φ)ᵀF with F ≠ 0).
    car = FullCar(VEHICLE, small_angle=False)
    f, g = car.dynamics(), car.output_function()
    x0 = X.copy()
    x0[1], x0[2] = 0.2, -0.15
    u0, q0 = np.array([800.0, -400.0, 300.0, 0.0]), np.array([0.02, 0.0, -0.01, 0.005])
    lin = car.linear(list(x0), list(u0), list(q0))

    def fx(v):
        return np.array(f(v, u0, q0)).ravel()

    def fu(v):
        return np.array(f(x0, v, q0)).ravel()

    def fq(v):
        return np.array(f(x0, u0, v)).ravel()

    def yx(v):
        return np.array(g(v, u0, q0)).ravel()

    # Steps: 1e-6 in states (truncation ~1e-12 x the third derivative, which is O(1e3)
    # here), 1 N in forces and 1e-6 m in road heights (linear in U and q: exact up to
    # rounding).  Tolerance 1e-6 absolute on entries up to ~5e3, ~3e-7 relative to the
    # largest entry; the angle-dependent terms that a wrong x0, U0 or q0 would change are
    # of order F·a/J_y ~ 1, so a mistake is 1e6 times the tolerance.
    np.testing.assert_allclose(lin.A, central_jacobian(fx, x0, 1e-6), rtol=1e-7, atol=1e-6)
    np.testing.assert_allclose(lin.B, central_jacobian(fu, u0, 1.0), rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(lin.E, central_jacobian(fq, q0, 1e-6), rtol=1e-7, atol=1e-4)
    np.testing.assert_allclose(lin.C, central_jacobian(yx, x0, 1e-6), rtol=1e-7, atol=1e-6)
    # The point matters: the same car linearised at the origin differs in its body rows.
    at_origin = car.linear()
    assert np.max(np.abs(lin.A[7:10] - at_origin.A[7:10])) > 1e-2
    # ... and at the origin the exact kinematics linearise to the small-angle model
    # (cos 0 = 1): the hand-typed matrices of eq. (6).
    a, b, e, _ = hand_model()
    np.testing.assert_allclose(at_origin.A, a, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(at_origin.B, b, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(at_origin.E, e, rtol=1e-12, atol=1e-15)
