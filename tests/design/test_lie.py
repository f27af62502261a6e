"""Tests of ehas.design.lie: Lie derivatives, relative degrees, decoupling, Taylor prediction."""

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ehas.design.lie import (
    ControlAffineSystem,
    check_decoupling,
    decoupling_matrix,
    lie_derivative,
    lie_derivatives,
    relative_degrees,
    sample_points,
    taylor_prediction,
)
from ehas.errors import DesignError, ParameterError


def _pendulum(control_gain: float = 2.0) -> ControlAffineSystem:
    """x1' = x2, x2' = -sin(x1) + c cos(x1) u, y = x1 (relative degree 2 where cos != 0)."""
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u")
    F = ca.vertcat(x[1], -ca.sin(x[0]) + control_gain * ca.cos(x[0]) * u)
    return ControlAffineSystem.from_dynamics(x, u, F, x[0])


def test_from_dynamics_splits_drift_and_input_matrix():
    sys = _pendulum(2.0)
    fun = ca.Function("fg", [sys.x], [sys.f, sys.g])
    rng = np.random.default_rng(1)
    for xk in rng.uniform(-2, 2, size=(5, 2)):
        f, g = (np.asarray(v, dtype=float).ravel() for v in fun(xk))
        # Hand split of F: f = [x2, -sin x1], g = [0, 2 cos x1]; exact up to round-off (1e-14).
        np.testing.assert_allclose(f, [xk[1], -np.sin(xk[0])], atol=1e-14)
        np.testing.assert_allclose(g, [0.0, 2.0 * np.cos(xk[0])], atol=1e-14)
    assert sys.n_x == 2 and sys.n_u == 1 and sys.n_p == 0 and sys.n_outputs == 1


def test_non_affine_dynamics_raise_naming_the_equation():
    x = ca.SX.sym("x", 3)
    u = ca.SX.sym("u")
    F = ca.vertcat(x[1], x[2], ca.tanh(u) + x[0])
    with pytest.raises(DesignError, match="state equation 2"):
        ControlAffineSystem.from_dynamics(x, u, F, x[0])


def test_structurally_nonzero_but_affine_dynamics_accepted():
    # d2/du2 of u^2 exp(x1) exp(-x1) - u^2 is structurally nonzero but vanishes numerically.
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u")
    F = ca.vertcat(x[1], u**2 * ca.exp(x[0]) * ca.exp(-x[0]) - u**2 + 3 * u)
    hess = ca.jacobian(ca.jacobian(F[1], u), u)
    assert not hess.is_zero()  # so the numerical check is what accepts it
    sys = ControlAffineSystem.from_dynamics(x, u, F, x[0])
    g = float(ca.Function("g", [sys.x, sys.u], [sys.g[1]])([0.4, 0.1], 0.0))
    # At u = 0 the gain is exactly the affine part 3 (the u^2 terms cancel to round-off).
    assert g == pytest.approx(3.0, abs=1e-12)


def test_direct_constructor_rejects_u_in_drift():
    x = ca.SX.sym("x")
    u = ca.SX.sym("u")
    with pytest.raises(DesignError, match="depends on the input"):
        ControlAffineSystem(x=x, u=u, p=ca.SX(0, 1), f=x * u, g=ca.SX(1), h=x)
    with pytest.raises(ParameterError, match="shape"):
        ControlAffineSystem(x=x, u=u, p=ca.SX(0, 1), f=ca.vertcat(x, x), g=ca.SX(1), h=x)


def test_lie_derivatives_match_hand_derivation():
    sys = _pendulum(2.0)
    lie = lie_derivatives(sys, 3)
    fun = ca.Function("lie", [sys.x], list(lie.lf) + list(lie.lglf))
    rng = np.random.default_rng(2)
    for x1, x2 in rng.uniform(-1.5, 1.5, size=(6, 2)):
        vals = [float(v) for v in fun([x1, x2])]
        # Hand: h = x1, L_f h = x2, L_f^2 h = -sin x1, L_f^3 h = -cos(x1) x2,
        # L_g h = 0, L_g L_f h = 2 cos x1, L_g L_f^2 h = 0 (g has no first component).
        expect = [x1, x2, -np.sin(x1), -np.cos(x1) * x2, 0.0, 2 * np.cos(x1), 0.0]
        np.testing.assert_allclose(vals, expect, atol=1e-14)  # round-off of O(1) terms


def test_lie_derivative_of_matrix_field_is_jacobian_times_field():
    x = ca.SX.sym("x", 2)
    expr = ca.vertcat(x[0] * x[1], ca.exp(x[0]))
    g = ca.horzcat(ca.vertcat(1, x[0]), ca.vertcat(x[1], 0))
    val = np.asarray(ca.Function("l", [x], [lie_derivative(expr, g, x)])([0.3, -0.7]))
    x1, x2 = 0.3, -0.7
    jac = np.array([[x2, x1], [np.exp(x1), 0.0]])
    gn = np.array([[1.0, x2], [x1, 0.0]])
    np.testing.assert_allclose(val, jac @ gn, rtol=1e-14)  # round-off


def test_relative_degree_double_integrator_is_two():
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u")
    sys = ControlAffineSystem.from_dynamics(x, u, ca.vertcat(x[1], u), x[0])
    assert relative_degrees(sys) == (2,)


def test_relative_degree_chain_with_actuator_lag_is_three():
    # x1' = x2, x2' = x3 (force), x3' = (u - x3)/tau_a: the lag adds one to the degree.
    x = ca.SX.sym("x", 3)
    u = ca.SX.sym("u")
    F = ca.vertcat(x[1], x[2], (u - x[2]) / 0.02)
    sys = ControlAffineSystem.from_dynamics(x, u, F, ca.vertcat(x[0], x[1], x[2]))
    assert relative_degrees(sys) == (3, 2, 1)


def test_feedthrough_output_has_relative_degree_zero():
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u")
    F = ca.vertcat(x[1], -x[0] + u)
    # y2 = acceleration = -x1 + u depends directly on u.
    sys = ControlAffineSystem.from_dynamics(x, u, F, ca.vertcat(x[0], -x[0] + u))
    assert relative_degrees(sys) == (2, 0)
    G = ca.Function("G", [sys.x], [decoupling_matrix(sys, (2, 0))])([0.2, 0.1])
    np.testing.assert_array_equal(np.asarray(G), [[1.0], [1.0]])


def test_non_affine_output_rejected():
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u")
    with pytest.raises(DesignError, match="output 0"):
        ControlAffineSystem.from_dynamics(x, u, ca.vertcat(x[1], u), x[0] + u**2)


def test_numerically_zero_gain_is_skipped():
    # L_g h = exp(x1) exp(-x1) - 1 is structurally nonzero but identically zero: rho = 2.
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u")
    zero = ca.exp(x[0]) * ca.exp(-x[0]) - 1
    sys = ControlAffineSystem.from_dynamics(x, u, ca.vertcat(x[1] + zero * u, u), x[0])
    assert not lie_derivatives(sys, 1).lglf[0].is_zero()  # the structural test alone says 1
    assert relative_degrees(sys) == (2,)


def test_undefined_relative_degree_raises_naming_output():
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u")
    sys = ControlAffineSystem.from_dynamics(x, u, ca.vertcat(-x[0], u), ca.vertcat(x[1], x[0]))
    with pytest.raises(DesignError, match="output 1"):
        relative_degrees(sys)


def test_relative_degree_above_limit_raises():
    x = ca.SX.sym("x", 3)
    u = ca.SX.sym("u")
    sys = ControlAffineSystem.from_dynamics(x, u, ca.vertcat(x[1], x[2], u), x[0])
    with pytest.raises(DesignError, match="max_degree=2"):
        relative_degrees(sys, max_degree=2)
    assert relative_degrees(sys, max_degree=3) == (3,)


def test_check_decoupling_rank_and_condition_number():
    x = ca.SX.sym("x", 4)
    u = ca.SX.sym("u", 2)
    B = np.array([[1.0, 0.5], [0.0, 2.0]])
    F = ca.vertcat(x[2], x[3], -x[0] ** 3 + ca.mtimes(ca.DM(B[0:1]), u),
                   -x[1] + ca.mtimes(ca.DM(B[1:2]), u))
    sys = ControlAffineSystem.from_dynamics(x, u, F, x[:2])
    chk = check_decoupling(sys, (2, 2), np.zeros(4))
    assert chk.rank == 2
    # Independent: numpy's 2-norm condition number of the hand G = B (agree to round-off).
    assert chk.condition_number == pytest.approx(np.linalg.cond(B), rel=1e-12)
    np.testing.assert_allclose(chk.G, B, rtol=1e-15)


def test_check_decoupling_singular_reports_condition_number():
    x = ca.SX.sym("x", 4)
    u = ca.SX.sym("u", 2)
    # Both inputs act through the same direction: G = [[1, 2], [1, 2]] has rank 1.
    F = ca.vertcat(x[2], x[3], u[0] + 2 * u[1], u[0] + 2 * u[1])
    sys = ControlAffineSystem.from_dynamics(x, u, F, x[:2])
    with pytest.raises(DesignError, match="condition number"):
        check_decoupling(sys, (2, 2), np.zeros(4))


def test_sample_points_are_seeded_and_inside_box():
    a = sample_points(2, 1, 5, seed=3, sample_box=([0, 1, 2], [1, 2, 3]))
    b = sample_points(2, 1, 5, seed=3, sample_box=([0, 1, 2], [1, 2, 3]))
    np.testing.assert_array_equal(a[0], b[0])
    pts = np.hstack(a)
    assert np.all(pts >= [0, 1, 2]) and np.all(pts <= [1, 2, 3])
    with pytest.raises(ParameterError, match="sample_box"):
        sample_points(2, 1, 5, sample_box=([0, 0], [1, 1]))


def _true_output(sys_fun, x0, u_of_t, tau):
    sol = solve_ivp(lambda t, x: sys_fun(x, u_of_t(t)), (0.0, tau), x0, rtol=1e-12,
                    atol=1e-14, method="DOP853")
    return sol.y[0, -1]


@pytest.mark.parametrize("r", [0, 1])
def test_taylor_prediction_error_converges_at_order_rho_plus_one(r):
    # Pendulum, rho = 2. The neglected term L_g L_f^2 h u is zero here, but L_f^3 h is not
    # kept for r = 0 and the u'-dependent part of y''' is neglected for r = 1, so the
    # prediction error is O(tau^3): halving tau divides it by 2^3 = 8.
    sys = _pendulum(2.0)
    tp = taylor_prediction(sys, (2,), r)
    v = ca.SX.sym("v", r + 1)
    tau = ca.SX.sym("tau")
    pred = ca.Function("pred", [sys.x, v, tau], [tp.predict(tau, v)])
    x0 = np.array([0.4, -0.3])
    vv = np.array([0.5, 0.8][: r + 1])

    def dyn(x, u):
        return [x[1], -np.sin(x[0]) + 2.0 * np.cos(x[0]) * u]

    def u_of_t(t):
        return vv[0] + (vv[1] * t if r == 1 else 0.0)

    errs = []
    for h in (0.02, 0.01):
        errs.append(abs(float(pred(x0, vv, h)) - _true_output(dyn, x0, u_of_t, h)))
    # Next-order terms change the ratio by O(h) relative (~5 % at h = 0.02): allow 8 +- 1.
    assert 7.0 < errs[0] / errs[1] < 9.0


def test_taylor_prediction_exact_on_integrator_chain():
    # y''' = u with u(t) = u0 + u1 t: nothing is neglected, the prediction of order 3 + 1 is
    # the exact solution (a quartic polynomial).
    x = ca.SX.sym("x", 3)
    u = ca.SX.sym("u")
    sys = ControlAffineSystem.from_dynamics(x, u, ca.vertcat(x[1], x[2], u), x[0])
    tp = taylor_prediction(sys, (3,), 1)
    assert [c.is_zero() for c in tp.coefficients[0][3:]] == [True, True]
    x0 = np.array([0.1, -0.2, 0.3])
    u0, u1, t = 0.7, -1.1, 0.9
    y_exact = x0[0] + x0[1] * t + x0[2] * t**2 / 2 + u0 * t**3 / 6 + u1 * t**4 / 24
    v = ca.SX.sym("v", 2)
    got = float(ca.Function("p", [sys.x, v], [tp.predict(t, v)])(x0, [u0, u1]))
    assert got == pytest.approx(y_exact, rel=1e-14)  # polynomial evaluation round-off
