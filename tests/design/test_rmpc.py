"""Tests of ehas.design.rmpc: the generic closed-form predictive-law engine."""

from fractions import Fraction
from math import factorial

import casadi as ca
import numpy as np
import pytest
from scipy.optimize import minimize

from ehas.design.lie import ControlAffineSystem
from ehas.design.rmpc import (
    DerivationSettings,
    chen_gains,
    chen_gains_exact,
    companion_matrix,
    cost_matrix,
    derive_rmpc,
    error_dynamics_roots,
    law_with_limits,
)
from ehas.errors import DesignError, ParameterError

# ---------------------------------------------------------------------------------------
# Test plant: two masses with cubic springs and a cubic coupling spring, two force inputs.
# The Lie derivatives are derived by hand below in numpy, independently of CasADi.
# ---------------------------------------------------------------------------------------
MASS = np.array([1.0, 2.0])
K1, K3, K2, KC, KC3 = 1.0, 0.5, 1.5, 0.8, 0.3
DAMP = np.array([0.2, 0.1])
B_IN = np.array([[1.0, 0.3], [-0.2, 1.0]])


def _plant_sx():
    x = ca.SX.sym("x", 4)
    u = ca.SX.sym("u", 2)
    q, v = x[:2], x[2:]
    d = q[0] - q[1]
    spring = ca.vertcat(K1 * q[0] + K3 * q[0] ** 3 + KC * d + KC3 * d**3,
                        K2 * q[1] - KC * d - KC3 * d**3)
    acc = (-spring - ca.DM(DAMP) * v + ca.mtimes(ca.DM(B_IN), u)) / ca.DM(MASS)
    return x, u, ca.vertcat(v, acc)


def _hand(xn):
    """Hand-derived q, v, L_f^2 q (a0), L_f^3 q (j) and G = L_g L_f q of the test plant."""
    q, v = xn[:2], xn[2:]
    d = q[0] - q[1]
    spring = np.array([K1 * q[0] + K3 * q[0] ** 3 + KC * d + KC3 * d**3,
                       K2 * q[1] - KC * d - KC3 * d**3])
    kd = KC + 3 * KC3 * d**2
    stiff = np.array([[K1 + 3 * K3 * q[0] ** 2 + kd, -kd], [-kd, K2 + kd]])
    a0 = (-spring - DAMP * v) / MASS
    jerk = (-stiff @ v - DAMP * a0) / MASS
    G = B_IN / MASS[:, None]
    return q, v, a0, jerk, G


def _system(kind):
    """(system, hand function x -> (list of per-output Lie chains, G))."""
    x, u, F = _plant_sx()
    if kind == "pos":
        h = x[:2]

        def hand(xn):
            q, v, a0, j, G = _hand(xn)
            return [[q[i], v[i], a0[i], j[i]] for i in range(2)], G
    elif kind == "vel":
        h = x[2:]

        def hand(xn):
            q, v, a0, j, G = _hand(xn)
            return [[v[i], a0[i], j[i]] for i in range(2)], G
    elif kind == "mixed":
        h = ca.vertcat(x[0], x[3])

        def hand(xn):
            q, v, a0, j, G = _hand(xn)
            return [[q[0], v[0], a0[0], j[0]], [v[1], a0[1], j[1]]], G
    elif kind == "nonsquare":
        h = ca.vertcat(x[0], x[1], ca.sin(x[0]) + x[1])

        def hand(xn):
            q, v, a0, j, G = _hand(xn)
            s, c = np.sin(q[0]), np.cos(q[0])
            third = [s + q[1], c * v[0] + v[1], -s * v[0] ** 2 + c * a0[0] + a0[1],
                     -c * v[0] ** 3 - 3 * s * v[0] * a0[0] + c * j[0] + j[1]]
            chains = [[q[i], v[i], a0[i], j[i]] for i in range(2)] + [third]
            return chains, np.vstack([G, c * G[0] + G[1]])
    else:
        raise ValueError(kind)
    return ControlAffineSystem.from_dynamics(x, u, F, h), hand


def _feedthrough_system():
    """One mass, outputs [position (rho 2), acceleration (rho 0, feedthrough)], one input."""
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u")
    acc = -x[0] - x[0] ** 3 - 0.2 * x[1] + u
    sys = ControlAffineSystem.from_dynamics(x, u, ca.vertcat(x[1], acc), ca.vertcat(x[0], acc))

    def hand(xn):
        q, v = xn
        a0 = -q - q**3 - 0.2 * v
        j = -(1 + 3 * q**2) * v - 0.2 * a0
        return [[q, v, a0, j], [a0, j]], np.array([[1.0], [1.0]])

    return sys, hand


DEGREES = {"pos": (2, 2), "vel": (1, 1), "mixed": (2, 1), "nonsquare": (2, 2, 2)}


def _random_w(rng, deg, r):
    return rng.normal(0.0, 0.5, size=sum(d + r + 1 for d in deg))


def _split_w(w, deg, r):
    out, k = [], 0
    for d in deg:
        out.append(w[k : k + d + r + 1])
        k += d + r + 1
    return out


# ---------------------------------------------------------------------------------------
# chen_gains
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("T", [0.01, 0.3, 2.0])
def test_chen_gains_worked_values(T):
    # docs/theory/equations.md §4: rho=1 -> 3/(2T); rho=2 -> [10/(3T^2), 5/(2T)]. 1e-14: round-off.
    np.testing.assert_allclose(chen_gains(1, 0, T), [1.5 / T], rtol=1e-14)
    np.testing.assert_allclose(chen_gains(2, 0, T), [10 / (3 * T**2), 5 / (2 * T)], rtol=1e-14)
    assert chen_gains_exact(1, 0) == [Fraction(3, 2)]
    assert chen_gains_exact(2, 0) == [Fraction(10, 3), Fraction(5, 2)]


@pytest.mark.parametrize("rho", [1, 2, 3, 4])
@pytest.mark.parametrize("r", [0, 1, 2])
def test_chen_gains_equal_float_pi_formula(rho, r):
    # Second method: K = first row of Pi_rr^-1 Pi_rho_r^T in floating point with numpy.
    T = 0.7
    P = lambda i, j: T ** (i + j + 1) / ((i + j + 1) * factorial(i) * factorial(j))  # noqa: E731
    Prr = np.array([[P(rho + j, rho + k) for k in range(r + 1)] for j in range(r + 1)])
    Prho = np.array([[P(a, rho + j) for j in range(r + 1)] for a in range(rho)])
    K = np.linalg.solve(Prr, Prho.T)[0]
    # Pi_rr is Hilbert-like, cond <= ~1e6 for r <= 2: float solve good to ~1e-10 relative.
    np.testing.assert_allclose(chen_gains(rho, r, T), K, rtol=1e-9)
    # K_k T^(rho-k) does not depend on T (exact coefficients).
    c = chen_gains_exact(rho, r)
    np.testing.assert_allclose(chen_gains(rho, r, 3.1) * 3.1 ** (rho - np.arange(rho)),
                               [float(ck) for ck in c], rtol=1e-14)


def test_chen_gains_reject_bad_arguments():
    with pytest.raises(ParameterError, match="horizon"):
        chen_gains(2, 0, 0.0)
    with pytest.raises(ParameterError, match="horizon"):
        chen_gains(2, 0, float("nan"))
    with pytest.raises(ParameterError, match="rho"):
        chen_gains(-1, 0, 1.0)
    with pytest.raises(ParameterError, match=r"^r = 0\.5 .*allowed an integer >= 0"):
        chen_gains(1, 0.5, 1.0)
    assert chen_gains(0, 1, 1.0).shape == (0,)


def test_cost_matrix_is_monomial_gram_matrix():
    # Independent: Gauss-Legendre quadrature (exact for these degree <= 6 polynomials).
    T = 0.4
    nodes, weights = np.polynomial.legendre.leggauss(10)
    tau, wts = 0.5 * T * (nodes + 1), 0.5 * T * weights
    basis = np.array([tau**k / factorial(k) for k in (0, 1, 3)])
    np.testing.assert_allclose(cost_matrix([0, 1, 3], T), (basis * wts) @ basis.T, rtol=1e-13)


# ---------------------------------------------------------------------------------------
# Error dynamics
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("rho,hurwitz", [(1, True), (2, True), (3, True), (4, True), (5, False)])
def test_error_dynamics_hurwitz_only_up_to_rho_four(rho, hurwitz):
    # Chen et al. 2003: the r = 0 law is stable only for rho <= 4.
    K = chen_gains(rho, 0, 0.25)
    roots, flag = error_dynamics_roots(K)
    expect = np.roots(np.r_[1.0, K[::-1]])  # characteristic polynomial, independent route
    np.testing.assert_allclose(np.sort_complex(roots), np.sort_complex(expect), rtol=1e-9)
    assert flag is hurwitz
    assert bool(np.max(expect.real) < 0) is hurwitz


def test_companion_matrix_characteristic_polynomial():
    K = [2.0, 3.0, 4.0]
    np.testing.assert_allclose(np.poly(companion_matrix(K)), [1, 4, 3, 2], rtol=1e-12)


@pytest.mark.parametrize("rho", [1, 3, 5])
def test_reported_roots_are_the_closed_loop_poles(rho):
    # Integrator chain y^(rho) = u: the law's closed loop is linear, with state = error for
    # w = 0; its eigenvalues (from the Jacobian of the closed loop) must be the roots.
    x = ca.SX.sym("x", rho)
    u = ca.SX.sym("u")
    F = ca.vertcat(*[x[k + 1] for k in range(rho - 1)], u)
    sys = ControlAffineSystem.from_dynamics(x, u, F, x[0])
    law = derive_rmpc(sys, 0.5, 0)
    w = ca.DM.zeros(law.n_w)
    closed = ca.substitute(F, u, law.law(x, w, ca.DM(0, 1)))
    A = np.asarray(ca.Function("A", [x], [ca.jacobian(closed, x)])(np.zeros(rho)))
    poles = np.linalg.eigvals(A)
    np.testing.assert_allclose(np.sort_complex(poles), np.sort_complex(law.error_roots[0]),
                               rtol=1e-8)  # eigenvalue conditioning of companion matrices
    assert law.hurwitz is (rho <= 4)


# ---------------------------------------------------------------------------------------
# The general engine against the closed form
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["pos", "vel"])
@pytest.mark.parametrize("r", [0, 1])
def test_engine_equals_chen_closed_form(kind, r):
    sys, hand = _system(kind)
    deg = DEGREES[kind]
    T = 0.3
    Q = np.array([[2.0, 0.5], [0.5, 1.0]])  # with equal rho, square G, R = 0: Q drops out
    law = derive_rmpc(sys, T, r, Q=Q)
    assert law.relative_degrees == deg and law.control_order == r
    rho = deg[0]
    K = chen_gains(rho, r, T)
    rng = np.random.default_rng(10 + r)
    for _ in range(8):
        xn = rng.uniform(-1.0, 1.0, 4)
        w = _random_w(rng, deg, r)
        chains, G = hand(xn)
        ws = _split_w(w, deg, r)
        corr = np.array([sum(K[k] * (chains[i][k] - ws[i][k]) for k in range(rho))
                         + chains[i][rho] - ws[i][rho] for i in range(2)])
        expect = -np.linalg.solve(G, corr)
        # Same arithmetic in a different order; the Hessian solve squares cond(G) (~2):
        # agreement to 1e-9 relative leaves a wide margin over round-off (~1e-14).
        np.testing.assert_allclose(law.evaluate(xn, w), expect, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(np.asarray(law.pseudo_inverse(xn, [])), np.linalg.inv(G),
                                   rtol=1e-9)
        np.testing.assert_allclose(np.asarray(law.decoupling(xn, [])), G, rtol=1e-14)


def _numeric_optimum(chains, G, deg, r, w, Q, R, T):
    """Minimise the integral cost by BFGS, with the integral done by Gauss-Legendre
    quadrature of the Taylor prediction (no use of the engine's Pi matrices)."""
    m, n_u = G.shape
    n_v = n_u * (r + 1)
    nodes, weights = np.polynomial.legendre.leggauss(24)  # exact up to degree 47
    taus, wts = 0.5 * T * (nodes + 1), 0.5 * T * weights
    ws = _split_w(w, deg, r)
    e0s, Es, Us = [], [], []
    for tau in taus:
        e0 = np.zeros(m)
        E = np.zeros((m, n_v))
        for i in range(m):
            for k in range(deg[i] + r + 1):
                e0[i] += tau**k / factorial(k) * (chains[i][k] - ws[i][k])
            for j in range(r + 1):
                E[i, j * n_u : (j + 1) * n_u] = tau ** (deg[i] + j) / factorial(deg[i] + j) * G[i]
        U = np.hstack([tau**j / factorial(j) * np.eye(n_u) for j in range(r + 1)])
        e0s.append(e0)
        Es.append(E)
        Us.append(U)
    scale = sum(wt * e0 @ Q @ e0 for wt, e0 in zip(wts, e0s, strict=True)) + 1e-300

    def cost(v):
        J, grad = 0.0, np.zeros(n_v)
        for wt, e0, E, U in zip(wts, e0s, Es, Us, strict=True):
            e = e0 + E @ v
            uu = U @ v
            J += 0.5 * wt * (e @ Q @ e + uu @ R @ uu)
            grad += wt * (E.T @ Q @ e + U.T @ R @ uu)
        return J / scale, grad / scale

    res = minimize(cost, np.zeros(n_v), jac=True, method="BFGS",
                   options={"gtol": 1e-13, "maxiter": 2000})
    return res.x[:n_u]


CASES = [
    # (kind, r, Q, R)
    ("pos", 0, np.diag([1.0, 3.0]), np.diag([0.05, 0.02])),
    ("pos", 1, np.array([[1.0, 0.4], [0.4, 2.0]]), np.array([[0.03, 0.01], [0.01, 0.02]])),
    ("nonsquare", 0, np.diag([1.0, 2.0, 4.0]), np.zeros((2, 2))),
    ("nonsquare", 1, np.diag([1.0, 2.0, 4.0]), 0.01 * np.eye(2)),
    ("mixed", 0, np.array([[1.0, 0.6], [0.6, 2.0]]), np.zeros((2, 2))),
    ("mixed", 1, np.array([[1.0, -0.5], [-0.5, 1.5]]), 0.02 * np.eye(2)),
]


@pytest.mark.parametrize("kind,r,Q,R", CASES)
def test_engine_equals_numeric_optimisation(kind, r, Q, R):
    sys, hand = _system(kind)
    deg = DEGREES[kind]
    T = 0.8
    law = derive_rmpc(sys, T, r, Q=Q, R=R)
    assert law.relative_degrees == deg
    rng = np.random.default_rng(20 + r)
    for _ in range(3):
        xn = rng.uniform(-1.0, 1.0, 4)
        w = _random_w(rng, deg, r)
        chains, G = hand(xn)
        expect = _numeric_optimum(chains, G, deg, r, w, Q, R, T)
        # BFGS works in the unscaled v, where powers of T spread the Hessian's condition
        # number to ~1e5; stopping at a normalised gradient of 1e-13 it finds the minimiser
        # to ~1e-8 relative (worst measured 6e-9): allow 1e-7.
        np.testing.assert_allclose(law.evaluate(xn, w), expect, rtol=1e-7, atol=1e-9)


@pytest.mark.parametrize("r", [0, 1])
def test_feedthrough_output_numeric_optimisation(r):
    sys, hand = _feedthrough_system()
    law = derive_rmpc(sys, 0.6, r, Q=[1.0, 0.5], R=0.01)
    assert law.relative_degrees == (2, 0)
    rng = np.random.default_rng(30)
    for _ in range(3):
        xn = rng.uniform(-1.0, 1.0, 2)
        w = _random_w(rng, (2, 0), r)
        chains, G = hand(xn)
        expect = _numeric_optimum(chains, G, (2, 0), r, w, np.diag([1.0, 0.5]),
                                  np.array([[0.01]]), 0.6)
        # BFGS accuracy as in test_engine_equals_numeric_optimisation.
        np.testing.assert_allclose(law.evaluate(xn, w), expect, rtol=1e-7, atol=1e-9)


def test_feedthrough_law_tracks_exactly():
    # Only the rho = 0 output, square, R = 0, r = 0: u = -(h0 - w)/D, so h(x, u) = w exactly.
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u")
    acc = -x[0] - x[0] ** 3 - 0.2 * x[1] + 2.0 * u
    sys = ControlAffineSystem.from_dynamics(x, u, ca.vertcat(x[1], acc), acc)
    law = derive_rmpc(sys, 0.1, 0)
    assert law.relative_degrees == (0,) and law.n_w == 1
    assert law.gains[0].shape == (0,) and law.hurwitz
    assert law.error_states.size1_out(0) == 0
    fun = ca.Function("y", [x, u], [acc])
    for xn, wn in [([0.3, -0.4], 0.7), ([-1.2, 0.5], -2.0)]:
        un = law.evaluate(xn, [wn])
        assert float(fun(xn, un[0])) == pytest.approx(wn, rel=1e-13)  # round-off


# ---------------------------------------------------------------------------------------
# Linear case
# ---------------------------------------------------------------------------------------
def test_linear_system_gives_linear_law_with_analytic_gains():
    A = np.array([[0, 0, 1, 0], [0, 0, 0, 1], [-2.0, 1.0, -0.3, 0.1], [0.5, -1.5, 0.05, -0.2]])
    B = np.array([[0, 0], [0, 0], [1.0, 0.3], [-0.2, 0.5]])
    C = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]])
    x = ca.SX.sym("x", 4)
    u = ca.SX.sym("u", 2)
    sys = ControlAffineSystem.from_dynamics(x, u, ca.mtimes(ca.DM(A), x) + ca.mtimes(ca.DM(B), u),
                                            ca.mtimes(ca.DM(C), x))
    T = 0.2
    law = derive_rmpc(sys, T, 0, Q=np.diag([1.0, 5.0]))
    xw = ca.SX.sym("xw", 4 + law.n_w)
    uexpr = law.law(xw[:4], xw[4:], ca.DM(0, 1))
    hess = ca.jacobian(ca.jacobian(uexpr, xw), xw)
    # Linear law: the Hessian w.r.t. (x, w) is zero; numerically at random points (round-off).
    hfun = ca.Function("h", [xw], [hess])
    rng = np.random.default_rng(5)
    for pt in rng.normal(size=(3, 4 + law.n_w)):
        assert np.max(np.abs(np.asarray(hfun(pt)))) < 1e-12
    jac = np.asarray(ca.Function("j", [xw], [ca.jacobian(uexpr, xw)])(np.zeros(4 + law.n_w)))
    # Analytic: u = -G^-1 (K0 (Cx - w) + K1 (CAx - w') + CA^2 x - w''), G = CAB.
    K0, K1 = chen_gains(2, 0, T)
    Ginv = np.linalg.inv(C @ A @ B)
    Kx = -Ginv @ (K0 * C + K1 * C @ A + C @ A @ A)
    Kw = np.zeros((2, 6))
    for i in range(2):
        Kw[:, 3 * i : 3 * i + 3] = np.outer(Ginv[:, i], [K0, K1, 1.0])
    np.testing.assert_allclose(jac[:, :4], Kx, rtol=1e-10, atol=1e-10)  # round-off margin
    np.testing.assert_allclose(jac[:, 4:], Kw, rtol=1e-10, atol=1e-10)


# ---------------------------------------------------------------------------------------
# Pseudo-inverse, error states, limits, operation count
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind,r,R", [("nonsquare", 0, 0.0), ("nonsquare", 1, 0.0),
                                      ("mixed", 1, 0.05)])
def test_pseudo_inverse_is_the_laws_sensitivity(kind, r, R):
    sys, hand = _system(kind)
    deg = DEGREES[kind]
    m = len(deg)
    Q = np.diag([1.0, 2.0, 4.0][:m])
    law = derive_rmpc(sys, 0.5, r, Q=Q, R=R)
    rng = np.random.default_rng(7)
    xn = rng.uniform(-1, 1, 4)
    w = _random_w(rng, deg, r)
    Gp = np.asarray(law.pseudo_inverse(xn, []))
    _, G = hand(xn)
    if kind == "nonsquare" and r == 0:
        # Equal rho, r = 0: S = Pi(rho, rho) Q, so G+ = (G^T Q G)^-1 G^T Q, the Q-weighted
        # least-squares inverse (round-off only; cond(G^T Q G) ~ 10).
        np.testing.assert_allclose(Gp, np.linalg.solve(G.T @ Q @ G, G.T @ Q), rtol=1e-9)
    # Adding delta to the predicted rho_i-th derivatives = subtracting it from w_i^(rho_i):
    # the law is affine in w, so its change is exactly -G+ delta (up to round-off).
    delta = np.array([0.3, -0.2, 0.5][:m])
    idx = np.cumsum([0] + [d + r + 1 for d in deg[:-1]]) + np.array(deg)
    w2 = w.copy()
    w2[idx] -= delta
    du = law.evaluate(xn, w2) - law.evaluate(xn, w)
    np.testing.assert_allclose(du, -Gp @ delta, rtol=1e-8, atol=1e-12)


def test_exogenous_input_enters_the_law():
    # Quarter-car-like: q'' = -k (q - p) - c q' + u, y = q, p = road height (n_p = 1).
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u")
    p = ca.SX.sym("p")
    k, c = 4.0, 0.4
    F = ca.vertcat(x[1], -k * (x[0] - p) - k * 0.1 * (x[0] - p) ** 3 - c * x[1] + u)
    sys = ControlAffineSystem.from_dynamics(x, u, F, x[0], p)
    T = 0.2
    law = derive_rmpc(sys, T, 0)
    assert law.n_p == 1
    K0, K1 = chen_gains(2, 0, T)
    for xn, pn, w in [([0.1, -0.3], 0.05, [0.02, 0.0, 0.1]), ([-0.4, 0.2], -0.2, [0, 0, 0])]:
        d = xn[0] - pn
        lf2 = -k * d - k * 0.1 * d**3 - c * xn[1]
        expect = -(K0 * (xn[0] - w[0]) + K1 * (xn[1] - w[1]) + lf2 - w[2])
        # G = 1: the two routes differ only by round-off.
        assert law.evaluate(xn, w, [pn])[0] == pytest.approx(expect, rel=1e-12)


def test_error_states_layout():
    sys, hand = _system("mixed")
    law = derive_rmpc(sys, 0.4, 1)
    xn = np.array([0.2, -0.1, 0.4, 0.3])
    w = np.arange(law.n_w, dtype=float) * 0.1
    assert law.n_w == (2 + 2) + (1 + 2)
    chains, _ = hand(xn)
    e = np.asarray(law.error_states(xn, w, [])).ravel()
    # [q1 - w1, v1 - w1', v2 - w2]: offsets 0, 1 and 4 of the stack.
    np.testing.assert_allclose(e, [chains[0][0] - w[0], chains[0][1] - w[1], chains[1][0] - w[4]],
                               rtol=1e-14)


def test_limits_saturate_and_are_recorded():
    sys, _ = _system("pos")
    law = derive_rmpc(sys, 0.3, 0, u_limits=([-1.0, -2.0], [1.0, 2.0]))
    assert law.u_limits is not None
    np.testing.assert_array_equal(law.u_limits[0], [-1.0, -2.0])
    rng = np.random.default_rng(8)
    for _ in range(5):
        xn = rng.uniform(-1, 1, 4)
        raw = np.asarray(law.law_unsaturated(xn, np.zeros(law.n_w), [])).ravel()
        np.testing.assert_array_equal(law.evaluate(xn), np.clip(raw, [-1, -2], [1, 2]))
    free = law_with_limits(law, None)
    assert free.u_limits is None
    xn = np.full(4, 0.9)
    np.testing.assert_allclose(free.evaluate(xn),
                               np.asarray(law.law_unsaturated(xn, np.zeros(law.n_w), [])).ravel(),
                               rtol=1e-15)
    with pytest.raises(ParameterError, match="u_limits"):
        derive_rmpc(sys, 0.3, 0, u_limits=([1.0, 1.0], [0.0, 2.0]))


def test_operation_count_reported():
    sys, _ = _system("nonsquare")
    law = derive_rmpc(sys, 0.3, 1, R=0.01)
    assert law.n_operations == law.law.n_instructions() > 0
    assert law.law.name() == "rmpc_law" and law.error_states.name() == "rmpc_error"
    assert law.decoupling.name() == "rmpc_decoupling" and law.pseudo_inverse.name() == "rmpc_pinv"
    assert law.law.name_in() == ["x", "w", "p"]
    assert (law.n_x, law.n_u, law.n_p, law.n_outputs) == (4, 2, 0, 3)


# ---------------------------------------------------------------------------------------
# Errors
# ---------------------------------------------------------------------------------------
def test_non_affine_system_raises():
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u")
    with pytest.raises(DesignError, match="not control-affine"):
        ControlAffineSystem.from_dynamics(x, u, ca.vertcat(x[1], ca.sin(u)), x[0])


def test_undefined_relative_degree_raises():
    x = ca.SX.sym("x", 3)
    u = ca.SX.sym("u")
    sys = ControlAffineSystem.from_dynamics(x, u, ca.vertcat(x[1], u, -x[2]), ca.vertcat(x[0],
                                                                                         x[2]))
    with pytest.raises(DesignError, match="output 1.*relative degree undefined"):
        derive_rmpc(sys, 0.5)


def test_singular_decoupling_raises_with_condition_number():
    x = ca.SX.sym("x", 4)
    u = ca.SX.sym("u", 2)
    F = ca.vertcat(x[2], x[3], -x[0] ** 3 + u[0] + 2 * u[1], -x[1] + 0.5 * u[0] + u[1])
    sys = ControlAffineSystem.from_dynamics(x, u, F, x[:2])
    with pytest.raises(DesignError, match="condition number"):
        derive_rmpc(sys, 0.5)
    law = derive_rmpc(sys, 0.5, R=0.1)  # R > 0 regularises the same design
    assert np.isfinite(law.hessian_condition)


def test_bad_design_arguments_raise():
    sys, _ = _system("pos")
    with pytest.raises(ParameterError, match="horizon"):
        derive_rmpc(sys, -0.1)
    with pytest.raises(ParameterError, match="control_order"):
        derive_rmpc(sys, 0.1, 1.5)
    with pytest.raises(ParameterError, match="Q.*symmetric"):
        derive_rmpc(sys, 0.1, Q=[[1.0, 0.2], [0.0, 1.0]])
    with pytest.raises(ParameterError, match="Q.*semidefinite"):
        derive_rmpc(sys, 0.1, Q=[[1.0, 0.0], [0.0, -1.0]])
    with pytest.raises(ParameterError, match="R"):
        derive_rmpc(sys, 0.1, R=np.ones((3, 3)))
    with pytest.raises(DesignError, match="degrees"):
        derive_rmpc(sys, 0.1, degrees=(1, 2))
    with pytest.raises(ParameterError, match="x:"):
        derive_rmpc(sys, 0.1).evaluate([0.0, 0.0, np.nan, 0.0])


def test_given_degrees_and_settings_are_used():
    sys, _ = _system("pos")
    law = derive_rmpc(sys, 0.1, degrees=(2, 2), settings=DerivationSettings(n_samples=3, seed=4))
    assert law.relative_degrees == (2, 2)


def test_settings_are_validated():
    with pytest.raises(ParameterError, match="n_samples"):
        DerivationSettings(n_samples=0)
    with pytest.raises(ParameterError, match="cond_limit"):
        DerivationSettings(cond_limit=float("nan"))
    with pytest.raises(ParameterError, match="zero_tol"):
        DerivationSettings(zero_tol=-1.0)


@pytest.mark.parametrize("r", [0, 1])
def test_mixed_degrees_diagonal_q_decouple_into_chen_laws(r):
    # Square invertible G, R = 0, diagonal Q: each output gets the Chen law of its own rho
    # (2 for q1, 1 for v2), whatever the diagonal weights.
    sys, hand = _system("mixed")
    T = 0.4
    law = derive_rmpc(sys, T, r, Q=[3.0, 0.2])
    rng = np.random.default_rng(40 + r)
    for _ in range(4):
        xn = rng.uniform(-1, 1, 4)
        w = _random_w(rng, (2, 1), r)
        chains, G = hand(xn)
        ws = _split_w(w, (2, 1), r)
        corr = []
        for i, rho in enumerate((2, 1)):
            K = chen_gains(rho, r, T)
            corr.append(sum(K[k] * (chains[i][k] - ws[i][k]) for k in range(rho))
                        + chains[i][rho] - ws[i][rho])
        # Round-off only (Hessian condition ~1e3 here): 1e-9 relative is a wide margin.
        np.testing.assert_allclose(law.evaluate(xn, w), -np.linalg.solve(G, np.array(corr)),
                                   rtol=1e-9, atol=1e-12)
