"""The law's derivation and runtime in ehas.design.rmpc, each against an expectation from
outside the module; added after mutation testing (docs/testing/mutation.md, target
``rmpc-law``).

The second route for the law is the normal equations of the predictive cost integrated by
Gauss-Legendre quadrature of the Taylor prediction (no Π matrices, no time scaling, no
LDL^T): for a linear plant the Lie derivatives are C A^k x (+ C A^(k-1) E p), typed here
with numpy, so the law, its Hessian and its pseudo-inverse are known without the engine.
The small systems keep each derivation to a few milliseconds.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from ehas.design import rmpc
from ehas.design.lie import ControlAffineSystem, sample_points
from ehas.errors import DesignError, ParameterError
from ehas.solvers.block import Signal


# ---------------------------------------------------------------------------------------
# The second route: the cost's normal equations by quadrature
# ---------------------------------------------------------------------------------------
def _quadrature(chains, G, deg, r, w_blocks, Q, R, T):
    """(u, N, P): the minimiser's u, the Gram matrix N of the cost in the unscaled
    v = [u; u'; ...; u^(r)], and the sensitivity P of u to the predicted rho_i-th
    derivatives.  e(τ) = Σ_k τ^k/k! (L_f^k h_i - w_i^(k)) + Σ_j τ^(ρ_i+j)/(ρ_i+j)! G_i u^(j),
    û(τ) = Σ_j τ^j/j! u^(j); 16 Gauss-Legendre nodes are exact to degree 31 (here <= 12)."""
    m, n_u = G.shape
    n_v = n_u * (r + 1)
    nodes, weights = np.polynomial.legendre.leggauss(16)
    N = np.zeros((n_v, n_v))
    g = np.zeros(n_v)
    S = np.zeros((n_v, m))
    for node, weight in zip(nodes, weights, strict=True):
        tau, wt = 0.5 * T * (node + 1.0), 0.5 * T * weight
        e0 = np.array([sum(tau**k / math.factorial(k) * (chains[i][k] - w_blocks[i][k])
                           for k in range(deg[i] + r + 1)) for i in range(m)])
        E = np.zeros((m, n_v))
        for i in range(m):
            for j in range(r + 1):
                k = deg[i] + j
                E[i, j * n_u:(j + 1) * n_u] = tau**k / math.factorial(k) * G[i]
        U = np.hstack([tau**j / math.factorial(j) * np.eye(n_u) for j in range(r + 1)])
        Phi = np.diag([tau ** deg[i] / math.factorial(deg[i]) for i in range(m)])
        N += wt * (E.T @ Q @ E + U.T @ R @ U)
        g += wt * E.T @ Q @ e0
        S += wt * E.T @ Q @ Phi
    return -np.linalg.solve(N, g)[:n_u], N, np.linalg.solve(N, S)[:n_u]


def _time_scaled(N, n_u, r, T):
    """N in the variables z_j = T^j u^(j) (the engine's documented Hessian variables)."""
    d = np.repeat([T ** (-j) for j in range(r + 1)], n_u)
    return d[:, None] * N * d[None, :]


# A linear plant with three outputs of relative degrees (2, 1, 2), two inputs, a road input:
# chains C_i A^k x + C_i A^(k-1) E p, G_i = C_i A^(ρ_i - 1) B.
A_LIN = np.array([[0.0, 1.0, 0.0, 0.0],
                  [-2.0, -0.3, 1.0, 0.0],
                  [0.0, 0.0, 0.0, 1.0],
                  [0.5, 0.1, -1.5, -0.2]])
B_LIN = np.array([[0.0, 0.0], [1.0, 0.3], [0.0, 0.0], [-0.2, 1.0]])
E_LIN = np.array([[0.0], [0.7], [0.0], [-0.4]])
C_LIN = np.array([[1.0, 0.0, 0.0, 0.0],      # x1: ρ = 2 (C B = 0, C A B ≠ 0)
                  [0.0, 1.0, 0.0, 0.5],      # x2 + x4/2: ρ = 1
                  [0.0, 0.0, 1.0, 0.0]])     # x3: ρ = 2
DEG_LIN = (2, 1, 2)


def _linear_system():
    x = ca.SX.sym("x", 4)
    u = ca.SX.sym("u", 2)
    p = ca.SX.sym("p", 1)
    F = ca.mtimes(ca.DM(A_LIN), x) + ca.mtimes(ca.DM(B_LIN), u) + ca.mtimes(ca.DM(E_LIN), p)
    return ControlAffineSystem.from_dynamics(x, u, F, ca.mtimes(ca.DM(C_LIN), x), p)


def _linear_chains(xn, pn, deg, r):
    chains = []
    for i, rho in enumerate(deg):
        c = C_LIN[i]
        row = [c @ xn]
        for k in range(1, rho + r + 1):
            row.append(c @ np.linalg.matrix_power(A_LIN, k) @ xn
                       + c @ np.linalg.matrix_power(A_LIN, k - 1) @ E_LIN @ pn)
        chains.append(row)
    G = np.array([C_LIN[i] @ np.linalg.matrix_power(A_LIN, rho - 1) @ B_LIN
                  for i, rho in enumerate(deg)])
    return chains, G


def _split(w, deg, r):
    out, k = [], 0
    for rho in deg:
        out.append(w[k:k + rho + r + 1])
        k += rho + r + 1
    return out


# Q with a zero before a nonzero entry in a row (rows 0 and 2), coupling outputs of
# different relative degree; R with a cross term.
Q_LIN = np.array([[2.0, 0.0, 0.4], [0.0, 1.0, 0.0], [0.4, 0.0, 1.5]])
R_LIN = np.array([[0.02, 0.005], [0.005, 0.01]])


@pytest.mark.parametrize("r", [0, 1, 2])
def test_linear_law_hessian_and_pinv_equal_the_quadrature_normal_equations(r):
    T = 0.6
    law = rmpc.derive_rmpc(_linear_system(), T, r, Q=Q_LIN, R=R_LIN)
    assert law.relative_degrees == DEG_LIN
    rng = np.random.default_rng(100 + r)
    for _ in range(2):
        xn, pn = rng.uniform(-1, 1, 4), rng.uniform(-0.5, 0.5, 1)
        w = rng.normal(0.0, 0.5, law.n_w)
        chains, G = _linear_chains(xn, pn, DEG_LIN, r)
        u, N, P = _quadrature(chains, G, DEG_LIN, r, _split(w, DEG_LIN, r), Q_LIN, R_LIN, T)
        # Two exact routes to the same linear solve, apart in round-off only: the unscaled
        # N has condition 1.5e5 at r = 2, worst measured 2.5e-11 relative in u (6e-14 in
        # P, 4e-16 in H): allow 1e-9 (1e-12 for H).
        np.testing.assert_allclose(law.evaluate(xn, w, pn), u, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(np.asarray(law.law_unsaturated(xn, w, pn)).ravel(), u,
                                   rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(np.asarray(law.hessian(xn, pn)),
                                   _time_scaled(N, 2, r, T), rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(np.asarray(law.pseudo_inverse(xn, pn)), P, rtol=1e-9,
                                   atol=1e-12)
        np.testing.assert_allclose(np.asarray(law.decoupling(xn, pn)), G, rtol=1e-14)
    # H is constant for a linear plant: its condition number is that of the quadrature's.
    assert law.hessian_condition == pytest.approx(np.linalg.cond(_time_scaled(N, 2, r, T)),
                                                  rel=1e-8)


def test_unit_q_and_zero_r_are_the_defaults_and_a_scalar_q_is_a_multiple_of_identity():
    sys = _linear_system()
    T = 0.5
    law = rmpc.derive_rmpc(sys, T, 1)
    np.testing.assert_array_equal(law.Q, np.eye(3))
    np.testing.assert_array_equal(law.R, np.zeros((2, 2)))
    xn, pn = np.array([0.3, -0.2, 0.5, 0.1]), np.array([0.2])
    w = np.linspace(-0.3, 0.4, law.n_w)
    chains, G = _linear_chains(xn, pn, DEG_LIN, 1)
    u, _, _ = _quadrature(chains, G, DEG_LIN, 1, _split(w, DEG_LIN, 1), np.eye(3),
                          np.zeros((2, 2)), T)
    # round-off only, as in the test above (r = 1: condition 7e2)
    np.testing.assert_allclose(law.evaluate(xn, w, pn), u, rtol=1e-9, atol=1e-12)
    scaled = rmpc.derive_rmpc(sys, T, 1, Q=2.5, R=0.01)
    np.testing.assert_array_equal(scaled.Q, 2.5 * np.eye(3))
    np.testing.assert_array_equal(scaled.R, 0.01 * np.eye(2))
    u2, _, _ = _quadrature(chains, G, DEG_LIN, 1, _split(w, DEG_LIN, 1), 2.5 * np.eye(3),
                           0.01 * np.eye(2), T)
    np.testing.assert_allclose(scaled.evaluate(xn, w, pn), u2, rtol=1e-9, atol=1e-12)


def test_law_record_sizes_names_gains_and_error_states():
    sys = _linear_system()
    T, r = 0.4, 1
    law = rmpc.derive_rmpc(sys, T, r, u_limits=(-2.0, 3.0))
    assert (law.n_x, law.n_u, law.n_p, law.n_outputs) == (4, 2, 1, 3)
    # w holds [w_i, ..., w_i^(ρ_i + r)] per output: 4 + 3 + 4
    assert law.n_w == 11 and law.reference_offsets == (0, 4, 7)
    assert law.control_order == 1 and law.horizon == 0.4 and isinstance(law.horizon, float)
    assert law.relative_degrees == DEG_LIN and isinstance(law.relative_degrees, tuple)
    # the gains of each output's Chen law (docs/theory/equations.md §4): K_k = c_k / T^(ρ-k)
    # with the exact rational c_k of chen_gains_exact for (ρ, r)
    for K, rho in zip(law.gains, DEG_LIN, strict=True):
        exact = rmpc.chen_gains_exact(rho, r)
        np.testing.assert_allclose(K, [float(c) / T ** (rho - k) for k, c in enumerate(exact)],
                                   rtol=1e-14)
        assert len(K) == rho
    for roots, K in zip(law.error_roots, law.gains, strict=True):
        np.testing.assert_allclose(np.sort_complex(roots),
                                   np.sort_complex(np.roots(np.r_[1.0, K[::-1]])), rtol=1e-9)
    assert law.hurwitz is True
    names = {f.name(): (f.name_in(), f.name_out()) for f in
             (law.law, law.law_unsaturated, law.error_states, law.decoupling,
              law.pseudo_inverse, law.hessian)}
    assert names == {"rmpc_law": (["x", "w", "p"], ["u"]),
                     "rmpc_law_unsat": (["x", "w", "p"], ["u"]),
                     "rmpc_error": (["x", "w", "p"], ["e"]),
                     "rmpc_decoupling": (["x", "p"], ["G"]),
                     "rmpc_pinv": (["x", "p"], ["Gpinv"]),
                     "rmpc_hessian": (["x", "p"], ["H"])}
    assert law.n_operations == law.law.n_instructions()
    lo, hi = law.u_limits
    np.testing.assert_array_equal(lo, [-2.0, -2.0])
    np.testing.assert_array_equal(hi, [3.0, 3.0])
    # error states [e_1, ė_1, e_2, e_3, ė_3], e_i^(k) = C_i A^k x + C_i A^(k-1) E p - w_i^(k)
    xn, pn = np.array([0.3, -0.2, 0.5, 0.1]), np.array([0.2])
    w = np.arange(11) * 0.1
    chains, _ = _linear_chains(xn, pn, DEG_LIN, r)
    e = np.asarray(law.error_states(xn, w, pn)).ravel()
    np.testing.assert_allclose(e, [chains[0][0] - w[0], chains[0][1] - w[1],
                                   chains[1][0] - w[4],
                                   chains[2][0] - w[7], chains[2][1] - w[8]], rtol=1e-14)


def test_unstable_error_dynamics_are_reported_not_hurwitz():
    # Chen et al. 2003: the r = 0 law is unstable for ρ >= 5 (a 5-integrator chain).
    x = ca.SX.sym("x", 5)
    u = ca.SX.sym("u")
    sys = ControlAffineSystem.from_dynamics(x, u, ca.vertcat(x[1], x[2], x[3], x[4], u), x[0])
    law = rmpc.derive_rmpc(sys, 0.5)
    assert law.relative_degrees == (5,) and law.hurwitz is False
    assert np.max(law.error_roots[0].real) > 0


# ---------------------------------------------------------------------------------------
# A scalar law in closed form, and the law's runtime (evaluate, block)
# ---------------------------------------------------------------------------------------
def _scalar_system():
    """ẋ = -x³ + p + (2 + sin x) u, y = x: ρ = 1, L_f h = -x³ + p, L_g h = 2 + sin x."""
    x = ca.SX.sym("x")
    u = ca.SX.sym("u")
    p = ca.SX.sym("p")
    return ControlAffineSystem.from_dynamics(x, u, -x**3 + p + (2 + ca.sin(x)) * u, x, p)


def _scalar_law(xn, pn, w, T):
    """ρ = 1, r = 0, R = 0: u = -(L_f h - w' + K (x - w)) / L_g h, K = 3/(2T)."""
    return -((-xn**3 + pn) - w[1] + 1.5 / T * (xn - w[0])) / (2 + math.sin(xn))


def test_scalar_law_is_chens_closed_form_with_defaults_for_w_and_p():
    T = 0.25
    law = rmpc.derive_rmpc(_scalar_system(), T)
    assert law.n_w == 2 and law.n_p == 1
    for xn, pn, w in [(0.4, 0.1, [0.2, -0.3]), (-0.7, -0.2, [0.0, 0.5])]:
        # the closed form and the engine differ by round-off only: 1e-12
        assert law.evaluate([xn], w, [pn])[0] == pytest.approx(_scalar_law(xn, pn, w, T),
                                                               rel=1e-12)
    # error state e = x - w (ρ = 1: one entry)
    assert float(law.error_states([0.4], [0.1, 0.0], [0.2])) == pytest.approx(0.3, rel=1e-15)
    # w and p default to zeros
    assert law.evaluate([0.4])[0] == pytest.approx(_scalar_law(0.4, 0.0, [0, 0], T), rel=1e-12)
    got = law.evaluate(np.array([[0.4]]), w=None, p=[0.1])
    assert got.shape == (1,) and got.dtype == float
    assert got[0] == pytest.approx(_scalar_law(0.4, 0.1, [0, 0], T), rel=1e-12)


def test_evaluate_names_a_bad_argument_and_a_non_finite_law():
    law = rmpc.derive_rmpc(_scalar_system(), 0.25)
    for x in ([0.1, 0.2], np.array([[0.1], [0.2]])):  # a column is read as a flat vector
        with pytest.raises(ParameterError) as exc:
            law.evaluate(x)
        assert str(exc.value) == "x: got [0.1, 0.2]; allowed: 1 finite numbers"
    with pytest.raises(ParameterError) as exc:
        law.evaluate([0.1], [0.0, np.inf])
    assert str(exc.value) == "w: got [0.0, inf]; allowed: 2 finite numbers"
    with pytest.raises(ParameterError) as exc:
        law.evaluate([0.1], None, "road")
    assert str(exc.value) == "p: got 'road'; allowed: 1 finite numbers"
    assert isinstance(exc.value.__cause__, ValueError)
    with pytest.raises(ParameterError) as exc:
        law.evaluate([0.1], None, [np.nan])
    assert str(exc.value) == "p: got [nan]; allowed: 1 finite numbers"
    # ẋ = 1/x + u, y = x: L_f h = 1/x is infinite at x = 0 (no sample point is exactly 0)
    x = ca.SX.sym("x")
    u = ca.SX.sym("u")
    pole = rmpc.derive_rmpc(ControlAffineSystem.from_dynamics(x, u, 1 / x + u, x), 0.25)
    with pytest.raises(DesignError) as exc:
        pole.evaluate([0.0])
    assert str(exc.value) == (
        "rmpc_law at x=[0.0]: got u=[-inf]; allowed: finite values (the Hessian is singular "
        "here or the state is outside the model's domain)")


def test_block_evaluates_the_law_with_zero_reference_on_its_ports():
    T = 0.25
    law = rmpc.derive_rmpc(_scalar_system(), T, u_limits=(-1.0, 1.0))
    blk = law.block(0.01)
    assert blk.name == "rmpc" and blk.sample_time == 0.01 and blk.n_states == 0
    assert [(s.name, s.size, s.unit) for s in blk.inputs] == [("plant_state", 1, "-"),
                                                              ("road", 1, "m")]
    assert [(s.name, s.size, s.unit) for s in blk.outputs] == [("command", 1, "-")]
    assert blk.step_function().name() == "rmpc_step"
    # unsaturated command at (0.1, 0.05) is inside ±1; at x = 0.9 it is below -1
    for xn, pn in [(0.1, 0.05), (0.9, 0.3)]:
        raw = _scalar_law(xn, pn, [0, 0], T)
        x_next, cmd = blk.step(np.zeros(0), [xn], [pn])
        assert x_next.shape == (0,)
        assert cmd[0] == pytest.approx(min(max(raw, -1.0), 1.0), rel=1e-12)
    assert _scalar_law(0.9, 0.3, [0, 0], T) < -1.0
    free = law.block(0.02, saturated=False, road_known=False, name="nominal")
    assert free.name == "nominal" and free.step_function().name() == "nominal_step"
    assert free.sample_time == 0.02
    _, cmd = free.step(np.zeros(0), [0.9], [0.3])  # the road is ignored: p = 0
    assert cmd[0] == pytest.approx(_scalar_law(0.9, 0.0, [0, 0], T), rel=1e-12)
    # two states and no road input: the ports take the law's sizes
    two = rmpc.derive_rmpc(_two_channel_system(lambda x1: 2 + x1), 0.3)
    blk2 = two.block(0.01)
    assert [s.size for s in blk2.inputs] == [2, 0] and blk2.outputs[0].size == 2
    _, cmd = blk2.step(np.zeros(0), [0.3, -0.6], np.zeros(0))
    # f = 0, G = diag(1, 2 + x1), Q = I, R = 0: u_i = -K x_i / G_ii with K = 3/(2T) = 5
    np.testing.assert_allclose(cmd, [-5 * 0.3, 5 * 0.6 / 2.3], rtol=1e-12)
    own = law.block(0.01, state=Signal("z", 1, "m"), road=Signal("q", 1, "m"),
                    command=Signal("force", 1, "N"))
    assert own.input_names == ("z", "q") and own.output_names == ("force",)
    assert own.outputs[0].unit == "N"
    _, cmd = own.step(np.zeros(0), [0.1], [0.05])
    assert cmd[0] == pytest.approx(_scalar_law(0.1, 0.05, [0, 0], T), rel=1e-12)


# ---------------------------------------------------------------------------------------
# Saturation and new limits
# ---------------------------------------------------------------------------------------
def test_saturate_clips_each_entry_by_hand_and_skips_infinite_bounds():
    u = ca.SX.sym("u", 3)
    lo = np.array([-1.0, -np.inf, 0.5])
    hi = np.array([1.0, 2.0, np.inf])
    f = ca.Function("s", [u], [rmpc.saturate(u, (lo, hi))])
    for pt, want in [([-3.0, -50.0, 0.0], [-1.0, -50.0, 0.5]),
                     ([3.0, 5.0, 9.0], [1.0, 2.0, 9.0]),
                     ([0.2, 1.5, 0.7], [0.2, 1.5, 0.7])]:
        np.testing.assert_array_equal(np.asarray(f(pt)).ravel(), want)
    assert rmpc.saturate(u, None) is u
    # an infinite bound adds no operation: both infinite is the identity
    ident = ca.Function("i", [u], [rmpc.saturate(u, (np.full(3, -np.inf), np.full(3, np.inf)))])
    assert ident.n_instructions() == ca.Function("j", [u], [u]).n_instructions()
    one = ca.Function("o", [u], [rmpc.saturate(u, (np.array([-1.0, -np.inf, -np.inf]),
                                                   np.full(3, np.inf)))])
    assert one.n_instructions() == ident.n_instructions() + 2  # one fmax and its constant


@pytest.mark.parametrize("cse", [True, False])
def test_law_with_limits_builds_the_law_as_the_derivation_did(cse):
    # the same law with the same limits by two routes: derived with them, or derived without
    # and given them afterwards.  The linear plant's law has subexpressions only CSE merges
    # (test_cse_option_reaches_the_generated_functions), so the instruction counts of the
    # two routes agree only if both build it with the same option
    system, limits = _linear_system(), ([-0.5, -1.0], [0.5, 0.1])
    settings = rmpc.DerivationSettings(cse=cse)
    direct = rmpc.derive_rmpc(system, 0.3, 1, R=0.01, u_limits=limits, settings=settings)
    later = rmpc.law_with_limits(
        rmpc.derive_rmpc(system, 0.3, 1, R=0.01, settings=settings), limits)
    assert direct.cse is later.cse is cse
    assert later.n_operations == direct.n_operations
    xn, pn = np.array([0.3, -0.2, 0.5, 0.1]), np.array([0.2])
    np.testing.assert_array_equal(later.evaluate(xn, None, pn), direct.evaluate(xn, None, pn))


def test_law_with_limits_replaces_only_the_saturation():
    T = 0.25
    law = rmpc.derive_rmpc(_scalar_system(), T, u_limits=(-1.0, 1.0))
    new = rmpc.law_with_limits(law, ([-0.2], [np.inf]))
    np.testing.assert_array_equal(new.u_limits[0], [-0.2])
    np.testing.assert_array_equal(new.u_limits[1], [np.inf])
    assert new.law.name() == "rmpc_law"
    assert new.law.name_in() == ["x", "w", "p"] and new.law.name_out() == ["u"]
    assert new.n_operations == new.law.n_instructions()
    assert new.law_unsaturated is law.law_unsaturated and new.hessian is law.hessian
    for xn in (0.9, -0.9):
        raw = _scalar_law(xn, 0.1, [0.0, 0.0], T)
        assert new.evaluate([xn], None, [0.1])[0] == pytest.approx(max(raw, -0.2), rel=1e-12)
    assert _scalar_law(-0.9, 0.1, [0, 0], T) > 1.0  # above the old limit, not clipped now
    free = rmpc.law_with_limits(law, None)
    assert free.u_limits is None
    assert free.n_operations == free.law.n_instructions() < law.n_operations
    assert free.evaluate([-0.9], None, [0.1])[0] == pytest.approx(
        _scalar_law(-0.9, 0.1, [0, 0], T), rel=1e-12)
    with pytest.raises(ParameterError, match=r"^u_limits: got lo=\[1.0\], hi=\[0.0\]"):
        rmpc.law_with_limits(law, (1.0, 0.0))
    # infinite bounds cost no operation: the same count as the law without limits
    assert rmpc.law_with_limits(law, (-np.inf, np.inf)).n_operations == free.n_operations
    # two states, no road input, a reference of six entries (other sizes than above)
    two = rmpc.derive_rmpc(_two_channel_system(lambda x1: 2 + x1), 0.3, 1)
    clipped = rmpc.law_with_limits(two, ([-0.5, -np.inf], [0.5, 0.1]))
    xn, w = np.array([0.3, -0.6]), np.array([0.1, -0.2, 0.3, 0.0, 0.2, -0.1])
    raw = two.evaluate(xn, w)
    assert np.all(np.abs(raw) > [0.5, 0.1])  # both entries outside their limits
    np.testing.assert_array_equal(clipped.evaluate(xn, w),
                                  np.clip(raw, [-0.5, -np.inf], [0.5, 0.1]))
    assert [clipped.law.numel_in(i) for i in range(3)] == [2, 6, 0]  # (x, w, p) sizes


def test_limits_broadcast_and_name_every_bad_form():
    assert rmpc._limits(None, 2) is None
    lo, hi = rmpc._limits((-1, 2), 3)
    np.testing.assert_array_equal(lo, [-1.0, -1.0, -1.0])
    np.testing.assert_array_equal(hi, [2.0, 2.0, 2.0])
    assert lo.dtype == float and hi.dtype == float
    lo, hi = rmpc._limits(([-1.0, -np.inf], [[3.0, 4.0]]), 2)
    np.testing.assert_array_equal(lo, [-1.0, -np.inf])
    np.testing.assert_array_equal(hi, [3.0, 4.0])
    lo, hi = rmpc._limits(([[-1.0, -2.0]], 4.0), 2)  # a row of bounds is flattened too
    assert lo.shape == hi.shape == (2,) and lo.tolist() == [-1.0, -2.0]
    lo, hi = rmpc._limits(([-1.0], 5.0), 1)
    assert lo.tolist() == [-1.0] and hi.tolist() == [5.0]
    for bad, cause in [(3.0, TypeError), ((1.0,), IndexError), ({"lo": 1}, KeyError),
                       (("a", "b"), ValueError)]:
        with pytest.raises(ParameterError) as exc:
            rmpc._limits(bad, 2)
        assert str(exc.value) == (f"u_limits: got {bad!r}; allowed: a pair (lo, hi) of 2 "
                                  "values")
        assert isinstance(exc.value.__cause__, cause)
    tail = "allowed: 2 values each, no NaN, lo < hi (±inf allowed)"
    for bad, text in [(([0.0, 1.0], [1.0, 1.0]), "lo=[0.0, 1.0], hi=[1.0, 1.0]"),
                      (([0.0, 2.0], [1.0, 1.0]), "lo=[0.0, 2.0], hi=[1.0, 1.0]"),
                      (([0.0, 0.0, 0.0], 1.0), "lo=[0.0, 0.0, 0.0], hi=[1.0, 1.0]"),
                      ((0.0, [1.0, 1.0, 1.0]), "lo=[0.0, 0.0], hi=[1.0, 1.0, 1.0]"),
                      ((np.nan, 1.0), "lo=[nan, nan], hi=[1.0, 1.0]"),
                      ((0.0, np.nan), "lo=[0.0, 0.0], hi=[nan, nan]")]:
        with pytest.raises(ParameterError) as exc:
            rmpc._limits(bad, 2)
        assert str(exc.value) == f"u_limits: got {text}; {tail}"


# ---------------------------------------------------------------------------------------
# Weights
# ---------------------------------------------------------------------------------------
def test_weights_shorthands_symmetrisation_and_tolerances():
    np.testing.assert_array_equal(rmpc._weight(2.0, 3, "Q"), 2.0 * np.eye(3))
    np.testing.assert_array_equal(rmpc._weight([1.0, 4.0], 2, "Q"), np.diag([1.0, 4.0]))
    np.testing.assert_array_equal(rmpc._weight(np.zeros((2, 2)), 2, "R"), np.zeros((2, 2)))
    # asymmetry of 1e-13 relative (below 1e-12) is accepted and averaged out
    scale = 1e3
    A = scale * np.array([[1.0, 0.2], [0.2 + 1e-13, 1.0]])
    got = rmpc._weight(A, 2, "Q")
    np.testing.assert_array_equal(got, 0.5 * (A + A.T))
    assert got[0, 1] == got[1, 0]
    with pytest.raises(ParameterError) as exc:
        rmpc._weight(scale * np.array([[1.0, 0.2], [0.2 + 1e-11, 1.0]]), 2, "Q")
    assert str(exc.value).startswith("Q: got a non-symmetric matrix [[1000.0, 200.0], ")
    assert str(exc.value).endswith("; allowed: symmetric")
    # the tolerance is relative also below unit scale: 1e-11 relative at scale 1e-3
    with pytest.raises(ParameterError, match="non-symmetric"):
        rmpc._weight(1e-3 * np.array([[1.0, 0.2], [0.2 + 1e-11, 1.0]]), 2, "Q")
    # smallest eigenvalue -1e-13 relative is round-off: accepted; -1e-11 is not
    rmpc._weight(scale * np.diag([1.0, -1e-13]), 2, "R")
    with pytest.raises(ParameterError) as exc:
        rmpc._weight(scale * np.diag([1.0, -1e-11]), 2, "R")
    assert str(exc.value) == ("R: got smallest eigenvalue -1e-08; allowed: positive "
                              "semidefinite (all eigenvalues >= 0)")
    with pytest.raises(ParameterError) as exc:
        rmpc._weight([1.0, 2.0, 3.0], 2, "Q")
    assert str(exc.value) == ("Q: got shape (3,) / values [1.0, 2.0, 3.0]; allowed: a finite "
                              "symmetric PSD 2x2 matrix (or 2 diagonal entries)")
    with pytest.raises(ParameterError) as exc:
        rmpc._weight(np.diag([1.0, np.nan]), 2, "R")
    assert str(exc.value) == ("R: got shape (2, 2) / values [[1.0, 0.0], [0.0, nan]]; "
                              "allowed: a finite symmetric PSD 2x2 matrix (or 2 diagonal "
                              "entries)")
    with pytest.raises(ParameterError) as exc:
        rmpc._weight("heavy", 2, "Q")
    assert str(exc.value) == "Q: got 'heavy'; allowed: a symmetric PSD 2x2 matrix"
    assert isinstance(exc.value.__cause__, ValueError)


# ---------------------------------------------------------------------------------------
# The symbolic LDL^T solve
# ---------------------------------------------------------------------------------------
def test_ldl_solve_equals_numpy_solve_for_spd_and_indefinite_matrices():
    n = 4
    Hs = ca.SX.sym("H", n, n)
    Bs = ca.SX.sym("B", n, 2)
    f = ca.Function("ldl", [Hs, Bs], [rmpc._ldl_solve(Hs, Bs)])
    rng = np.random.default_rng(3)
    M = rng.normal(size=(n, n))
    spd = M @ M.T + n * np.eye(n)
    # symmetric indefinite with nonzero leading minors (LDL^T without pivoting exists)
    indef = np.array([[2.0, 1.0, 0.5, 0.0], [1.0, -1.0, 0.3, 0.2],
                      [0.5, 0.3, 1.5, -0.4], [0.0, 0.2, -0.4, -2.0]])
    B = rng.normal(size=(n, 2))
    for H in (spd, indef):
        # condition numbers < 30: agreement to 1e-12 relative is round-off
        np.testing.assert_allclose(np.asarray(f(H, B)), np.linalg.solve(H, B), rtol=1e-12,
                                   atol=1e-13)
    one = ca.Function("ldl1", [Hs, Bs[:, 0]], [rmpc._ldl_solve(Hs, Bs[:, 0])])
    np.testing.assert_allclose(np.asarray(one(spd, B[:, 0])).ravel(),
                               np.linalg.solve(spd, B[:, 0]), rtol=1e-12, atol=1e-13)


def _with_cse(f):
    """f's instruction count after CSE is applied to it (again)."""
    ins = f.sx_in()
    return ca.Function("again", ins, f.call(ins), {"cse": True}).n_instructions()


def test_every_generated_function_is_cse_reduced_by_default():
    # outputs and gains that repeat subexpressions (two separate sin/cos nodes of x1), so
    # that each of the six Functions has something for CSE to merge
    x = ca.SX.sym("x", 3)
    u = ca.SX.sym("u", 2)
    F = ca.vertcat(x[1], -ca.sin(x[0]) * ca.cos(x[2]) + (2 + ca.cos(x[0])) * u[0] + 0.1 * u[1],
                   -x[2] ** 3 + (1.5 + ca.cos(x[0]) * ca.cos(x[2])) * u[1])
    h = ca.vertcat(ca.sin(x[0]) + 0.1 * ca.sin(x[0]) ** 2, x[2])
    sys = ControlAffineSystem.from_dynamics(x, u, F, h)
    merged = rmpc.derive_rmpc(sys, 0.3, 1, R=0.01)
    plain = rmpc.derive_rmpc(sys, 0.3, 1, R=0.01, settings=rmpc.DerivationSettings(cse=False))
    for name in ("law", "law_unsaturated", "hessian", "pseudo_inverse", "decoupling",
                 "error_states"):
        f, g = getattr(merged, name), getattr(plain, name)
        assert _with_cse(g) < g.n_instructions(), name  # the system has duplicates here
        assert _with_cse(f) == f.n_instructions(), name  # and the default merged them


def test_cse_option_reaches_the_generated_functions():
    assert rmpc._opts(True) == {"cse": True}
    assert rmpc._opts(False) == {}
    # the linear plant's law repeats subexpressions that only CSE merges (measured: 185
    # against 196 instructions); the law is the same either way
    sys = _linear_system()
    merged = rmpc.derive_rmpc(sys, 0.3, 1, R=0.01)
    plain = rmpc.derive_rmpc(sys, 0.3, 1, R=0.01, settings=rmpc.DerivationSettings(cse=False))
    assert merged.n_operations < plain.n_operations
    xn, pn = np.array([0.3, -0.2, 0.5, 0.1]), np.array([0.2])
    np.testing.assert_allclose(merged.evaluate(xn, None, pn), plain.evaluate(xn, None, pn),
                               rtol=1e-12)


# ---------------------------------------------------------------------------------------
# The Hessian check
# ---------------------------------------------------------------------------------------
def _two_channel_system(gain2):
    """ẋ1 = u1, ẋ2 = gain2(x1) u2, y = x: ρ = (1, 1), G = diag(1, gain2), and for Q = I,
    R = 0, r = 0 the Hessian is Π(1, 1) G^T G, of condition number gain2² (gain2 >= 1)."""
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u", 2)
    F = ca.vertcat(u[0], gain2(x[0]) * u[1])
    return ControlAffineSystem.from_dynamics(x, u, F, x)


def test_hessian_condition_is_the_worst_sample_in_closed_form():
    sys = _two_channel_system(lambda x1: 2 + x1)
    settings = rmpc.DerivationSettings(n_samples=7, seed=3, sample_box=((-1.0, 0.0),
                                                                         (0.5, 1.0)))
    law = rmpc.derive_rmpc(sys, 0.3, settings=settings)
    xs, _ = sample_points(2, 0, 7, 3, ((-1.0, 0.0), (0.5, 1.0)))
    worst = (2 + xs[:, 0].max()) ** 2
    assert law.hessian_condition == pytest.approx(worst, rel=1e-12)  # SVD round-off
    # the limit is inclusive: a condition number equal to it passes
    same = rmpc.DerivationSettings(n_samples=7, seed=3, sample_box=((-1.0, 0.0), (0.5, 1.0)),
                                   cond_limit=law.hessian_condition)
    assert rmpc.derive_rmpc(sys, 0.3, settings=same).hessian_condition == law.hessian_condition
    low = rmpc.DerivationSettings(n_samples=7, seed=3, sample_box=((-1.0, 0.0), (0.5, 1.0)),
                                  cond_limit=0.99 * worst)
    with pytest.raises(DesignError) as exc:
        rmpc.derive_rmpc(sys, 0.3, settings=low)
    at = np.array2string(xs[int(np.argmax(xs[:, 0]))], precision=3)
    assert str(exc.value) == (
        f"Hessian H(x) of the predictive cost is singular: condition number {worst:.3g} at "
        f"sample point x={at}; allowed: condition number <= {0.99 * worst:.3g} (G rank "
        "deficient with R = 0? use R > 0 or fewer inputs than independent outputs)")


def test_hessian_check_skips_points_outside_the_domain():
    # gain2 = 1 + sqrt(x1) is NaN for x1 < 0: only the samples with x1 >= 0 count
    sys = _two_channel_system(lambda x1: 1 + ca.sqrt(x1))
    settings = rmpc.DerivationSettings(n_samples=12, seed=1)
    law = rmpc.derive_rmpc(sys, 0.3, settings=settings)
    xs, _ = sample_points(2, 0, 12, 1)
    inside = xs[xs[:, 0] >= 0, 0]
    # a skipped point comes before the worst one (seed 1: sample 1 is skipped, 3 is worst)
    assert 0 < inside.size < 12
    assert np.argmax(xs[:, 0] < 0) < np.argmax(xs[:, 0])
    assert law.hessian_condition == pytest.approx((1 + math.sqrt(inside.max())) ** 2,
                                                  rel=1e-12)


def test_hessian_check_of_hand_made_matrices():
    sys = _two_channel_system(lambda x1: 2 + x1)
    x = ca.SX.sym("x", 2)
    p = ca.SX.sym("p", 0)
    settings = rmpc.DerivationSettings(n_samples=4, seed=2)
    xs, _ = sample_points(2, 0, 4, 2)

    def check(H):
        return rmpc._check_hessian(ca.Function("H", [x, p], [H]), sys, settings)

    # cond diag(1, 4 + x2) = 4 + x2 for x2 in [-1, 1]: the worst sample's
    assert check(ca.diag(ca.vertcat(1.0, 4 + x[1]))) == pytest.approx(4 + xs[:, 1].max(),
                                                                      rel=1e-14)
    assert check(ca.SX.eye(2)) == 1.0
    # an exactly singular matrix has condition number inf, also the zero matrix (not 0/0)
    for H in (ca.diag(ca.vertcat(1.0, 0.0)), ca.SX.zeros(2, 2) * x[0]):
        with pytest.raises(DesignError, match=r"singular: condition number inf at sample"):
            check(H)
    with pytest.raises(DesignError) as exc:
        check(ca.SX.eye(2) * ca.log(-1 - x[0] ** 2))  # NaN everywhere
    assert str(exc.value) == (
        "Hessian H(x): not finite at any of the 4 sample points; allowed: a sample_box inside "
        "the model's domain (DerivationSettings.sample_box)")


# ---------------------------------------------------------------------------------------
# Arguments of derive_rmpc and the settings
# ---------------------------------------------------------------------------------------
def test_derive_rmpc_names_each_bad_argument():
    sys = _scalar_system()
    cases = [
        (dict(system=sys, horizon=0.0), ParameterError,
         "horizon = 0.0 s: allowed a finite number > 0 s"),
        (dict(system=sys, horizon=0.1, control_order=-1), ParameterError,
         "control_order = -1: allowed an integer >= 0"),
        (dict(system=sys, horizon=0.1, settings={"n_samples": 3}), ParameterError,
         "settings: got dict; allowed: DerivationSettings"),
        (dict(system="plant", horizon=0.1), ParameterError,
         "system: got str; allowed: ControlAffineSystem"),
        (dict(system=sys, horizon=0.1, degrees=(1, 1)), ParameterError,
         "degrees: got (1, 1); allowed: 1 integers >= 0"),
        (dict(system=sys, horizon=0.1, degrees=(True,)), ParameterError,
         "degrees: got (True,); allowed: 1 integers >= 0"),
        (dict(system=sys, horizon=0.1, degrees=(1.0,)), ParameterError,
         "degrees: got (1.0,); allowed: 1 integers >= 0"),
        (dict(system=sys, horizon=0.1, degrees=(-1,)), ParameterError,
         "degrees: got (-1,); allowed: 1 integers >= 0"),
        (dict(system=sys, horizon=0.1, degrees=(2,)), DesignError,
         "degrees: got (2,); the system's relative degrees are (1,)"),
        (dict(system=sys, horizon=0.1, Q=[[1.0, 0.0]]), ParameterError,
         "Q: got shape (1, 2) / values [[1.0, 0.0]]; allowed: a finite symmetric PSD 1x1 "
         "matrix (or 1 diagonal entries)"),
        (dict(system=sys, horizon=0.1, R=-1.0), ParameterError,
         "R: got smallest eigenvalue -1; allowed: positive semidefinite (all eigenvalues "
         ">= 0)"),
        (dict(system=sys, horizon=0.1, u_limits=(1.0, -1.0)), ParameterError,
         "u_limits: got lo=[1.0], hi=[-1.0]; allowed: 1 values each, no NaN, lo < hi (±inf "
         "allowed)"),
    ]
    for kwargs, err, text in cases:
        with pytest.raises(err) as exc:
            rmpc.derive_rmpc(**kwargs)
        assert str(exc.value) == text, kwargs


def test_given_degrees_are_checked_against_the_system():
    sys = _linear_system()
    law = rmpc.derive_rmpc(sys, 0.3, degrees=[np.int64(2), 1, 2])
    assert law.relative_degrees == DEG_LIN
    assert all(type(d) is int for d in law.relative_degrees)
    # too small a degree: the search up to max(given) = 1 finds no gain for outputs 0 and 2
    with pytest.raises(DesignError) as exc:
        rmpc.derive_rmpc(sys, 0.3, degrees=(1, 1, 1))
    assert str(exc.value).startswith("degrees: got (1, 1, 1), but the system disagrees: "
                                     "output 0 ")
    assert isinstance(exc.value.__cause__, DesignError)
    with pytest.raises(DesignError) as exc:
        rmpc.derive_rmpc(sys, 0.3, degrees=(0, 1, 2))
    assert str(exc.value) == "degrees: got (0, 1, 2); the system's relative degrees are (2, 1, 2)"


def test_settings_reach_the_relative_degree_search():
    # ẋ = (fmax(x - c, 0) + 1e-3 (2 + x)) u, y = x: below c the input gain is at most
    # 2.2e-3, zero for zero_tol = 1e-2; c is just above every sample point of the settings
    x = ca.SX.sym("x")
    u = ca.SX.sym("u")
    box = ((-1.0,), (0.2,))
    xs_used, _ = sample_points(1, 0, 3, 11, box)
    c = float(xs_used.max()) + 1e-3
    # without any one of the settings some sample is > c + 0.02 (a gain > zero_tol there)
    assert sample_points(1, 0, 3, 11)[0].max() > c + 0.02        # the default box [-1, 1]
    assert sample_points(1, 0, 20, 11, box)[0].max() > c + 0.02  # the default 20 samples
    assert sample_points(1, 0, 3, 0, box)[0].max() > c + 0.02    # the default seed 0
    sys = ControlAffineSystem.from_dynamics(x, u, (ca.fmax(x - c, 0) + 1e-3 * (2 + x)) * u, x)
    base = dict(n_samples=3, seed=11, sample_box=box)
    with pytest.raises(DesignError, match="relative degree undefined"):
        rmpc.derive_rmpc(sys, 0.2, settings=rmpc.DerivationSettings(**base, zero_tol=1e-2))
    law = rmpc.derive_rmpc(sys, 0.2, R=1.0, settings=rmpc.DerivationSettings(**base))
    assert law.relative_degrees == (1,)
    with pytest.raises(DesignError, match="output 0"):
        rmpc.derive_rmpc(_linear_system(), 0.2, settings=rmpc.DerivationSettings(max_degree=1))


def test_given_degrees_are_verified_with_the_settings():
    # the system of test_settings_reach_the_relative_degree_search: with zero_tol = 1e-2 no
    # input gain is seen at the settings' samples, so a given degree 1 is refused
    x = ca.SX.sym("x")
    u = ca.SX.sym("u")
    box = ((-1.0,), (0.2,))
    c = float(sample_points(1, 0, 3, 11, box)[0].max()) + 1e-3
    sys = ControlAffineSystem.from_dynamics(x, u, (ca.fmax(x - c, 0) + 1e-3 * (2 + x)) * u, x)
    settings = rmpc.DerivationSettings(n_samples=3, seed=11, sample_box=box, zero_tol=1e-2)
    with pytest.raises(DesignError, match=r"^degrees: got \(1,\), but the system disagrees: "
                                          r"output 0 .*relative degree undefined"):
        rmpc.derive_rmpc(sys, 0.2, degrees=(1,), settings=settings)


def test_error_states_of_a_feedthrough_law_are_an_empty_column():
    # ρ = 0 (y = -x + 2u depends on u directly): no error states, a 0 x 1 column
    x = ca.SX.sym("x")
    u = ca.SX.sym("u")
    law = rmpc.derive_rmpc(ControlAffineSystem.from_dynamics(x, u, -x + 2 * u, -x + 2 * u), 0.1)
    assert law.relative_degrees == (0,)
    assert law.error_states.size_out(0) == (0, 1)


def test_settings_are_validated_word_for_word():
    rmpc.DerivationSettings(n_samples=1, seed=0, max_degree=0, zero_tol=0.0,
                            cond_limit=1.0000001)
    cases = [
        (dict(seed=-1), "DerivationSettings.seed = -1: allowed an integer >= 0"),
        (dict(n_samples=0), "DerivationSettings.n_samples: got 0; allowed: an integer >= 1"),
        (dict(n_samples=-1), "DerivationSettings.n_samples = -1: allowed an integer >= 0"),
        (dict(max_degree=-1), "DerivationSettings.max_degree = -1: allowed an integer >= 0"),
        (dict(zero_tol=-1e-3),
         "DerivationSettings.zero_tol = -0.001: allowed a finite number >= 0"),
        (dict(cond_limit=1.0), "DerivationSettings.cond_limit: got 1.0; allowed: a number > 1"),
        (dict(cond_limit=math.nan),
         "DerivationSettings.cond_limit: got nan; allowed: a number > 1"),
    ]
    for kwargs, text in cases:
        with pytest.raises(ParameterError) as exc:
            rmpc.DerivationSettings(**kwargs)
        assert str(exc.value) == text, kwargs
