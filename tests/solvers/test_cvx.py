"""Tests of ehas.solvers.cvx: the cvxpy MPC twin and the common-Lyapunov LMI."""

from __future__ import annotations

import numpy as np
import pytest
from quarter_car import MS, MU, G, quarter_car

from ehas.errors import ParameterError
from ehas.solvers.cvx import CvxMPC, common_lyapunov_lmi
from ehas.solvers.qp_mpc import QPMPC, MPCConstraints, MPCSettings, MPCWeights

L1 = 1.0e3
CLARABEL_TOL = 1e-10
CLARABEL_OPTS = dict(tol_gap_abs=CLARABEL_TOL, tol_gap_rel=CLARABEL_TOL, tol_feas=CLARABEL_TOL)



ROUTES = ("sparse", "condensed", "daqp")
"""QP routes of QPMPC: OSQP on the sparse or the condensed per-step-slack QP, DAQP on the
reduced dense QP (the shipped route)."""


def pair(form: str, u_max: float, du_max: float | None, stroke: float, preview: bool = False):
    """QPMPC on route ``form`` and its cvxpy twin, from the same data."""
    s = quarter_car()
    W = MPCWeights(np.diag([1.0, 1.0e2, 1.0e4]), np.array([[1.0e-7]]), slack_l1=L1)
    cons = MPCConstraints(
        u_max, du_max, s["C_c"], None, s["D_cq"], np.array([stroke, (MS + MU) * G])
    )
    route = dict(solver="daqp") if form == "daqp" else dict(solver="osqp", form=form)
    st = MPCSettings(
        eps_abs=1e-7, eps_rel=1e-7, polish=True, max_iter=200000, preview=preview,
        time_budget=60.0, **route,
    )
    args = (s["A"], s["B"], s["E"], s["C_z"], s["D_zu"], s["D_zq"], W, cons, st)
    return QPMPC(*args), CvxMPC(*args, solver_options=CLARABEL_OPTS)


def u_tolerance(m: QPMPC, sol, u_max: float, eps_abs: float, eps_rel: float) -> float:
    """|u_osqp − u*|∞ bound from OSQP's stopping rule on the condensed QP.

    OSQP solves over w̄ = D⁻¹w, D = diag(u_max for u, 1/ρ₁ for s), and stops at a dual
    residual ε_d = eps_abs + eps_rel·max(‖P̄w̄‖∞, ‖Āᵀȳ‖∞, ‖q̄‖∞) ≤ eps_abs + eps_rel·(‖P̄w̄‖∞ +
    ‖q̄‖∞) (as Āᵀȳ = −P̄w̄ − q̄ at the optimum).  After polishing (exact complementarity) the
    input error satisfies μ̄‖Δū‖₂ ≤ √n_u·ε_d with μ̄ = λmin of the input block of P̄ (P̄ is
    block diagonal inputs | slacks, and the slacks are pinned by their rows), so
    ‖Δu‖∞ ≤ u_max·√n_u·ε_d/μ̄.  The same bound with Clarabel's tolerance (1e-10, relative
    and absolute) covers the cvxpy solution; the two are added.
    """
    d = m.qp_matrices()
    nU = m.N * m.nu
    scale = np.concatenate([np.full(nU, u_max), np.full((m.N + 1) * m.nc, 1.0 / L1)])
    Pb = scale[:, None] * d.P.toarray() * scale[None, :]
    qb = scale * d.q
    wb = np.concatenate([sol.u_plan.ravel() / u_max, (sol.slack / m.c_max).ravel() * L1])
    size = float(np.max(np.abs(Pb @ wb))) + float(np.max(np.abs(qb)))
    mu = float(np.min(np.linalg.eigvalsh(Pb[:nU, :nU])))
    eps_osqp = eps_abs + eps_rel * size
    eps_clar = CLARABEL_TOL * (1.0 + size)
    return u_max * np.sqrt(nU) * (eps_osqp + eps_clar) / mu


def route_tolerance(form: str, m_ref: QPMPC, ref, u_max: float) -> float:
    """|u − u_cvxpy|∞ allowed for a route: the OSQP + Clarabel bound of :func:`u_tolerance`
    (computed on the OSQP-condensed reference ``m_ref``/``ref``, which bounds both an OSQP
    route and Clarabel); DAQP, an active-set method, ends on the exact active set, its
    error is within its primal tolerance 1e-6 of the scaled inputs (1e-6·u_max)."""
    tol = u_tolerance(m_ref, ref, u_max, 1e-7, 1e-7)
    return tol + (1e-6 * u_max if form == "daqp" else 0.0)


def test_cvx_problem_is_dpp():
    _, c = pair("condensed", 3000.0, 300.0, 0.08)
    assert c.problem.is_dcp(dpp=True)
    assert c.problem.is_dpp()


@pytest.mark.parametrize("form", ROUTES)
def test_osqp_and_cvxpy_agree_at_random_states_with_active_constraints(form):
    u_max, du_max = 800.0, 300.0
    m, c = pair(form, u_max, du_max, stroke=0.02)
    m_ref, _ = pair("condensed", u_max, du_max, stroke=0.02)
    rng = np.random.default_rng(11)
    active_u = active_du = active_s = 0
    for _ in range(5):
        x0 = rng.standard_normal(4) * np.array([0.02, 0.005, 0.4, 0.4])
        q0 = rng.standard_normal(1) * 0.01
        u_prev = rng.uniform(-u_max, u_max, 1)
        a = m.solve(x0, q0, u_prev=u_prev)
        b = c.solve(x0, q0, u_prev=u_prev)
        r = m_ref.solve(x0, q0, u_prev=u_prev)
        assert a.status == "solved" and b.status == "optimal"
        tol = route_tolerance(form, m_ref, r, u_max)
        assert tol < 1.0  # the bound is meaningful (forces are hundreds of N)
        np.testing.assert_allclose(a.u_plan, b.u_plan, rtol=0, atol=tol)
        # slacks agree to the same relative accuracy (dimensionless, fraction of c_max)
        np.testing.assert_allclose(a.slack_max, b.slack_max, atol=tol / u_max + 1e-6)
        active_u += int(np.any(np.abs(b.u_plan) >= u_max - 1e-3))
        active_du += int(np.any(np.abs(np.diff(b.u_plan[:, 0])) >= du_max - 1e-3))
        active_s += int(b.slack_max > 1e-6)
    assert active_u > 0 and active_du > 0 and active_s > 0  # all constraint kinds were active


@pytest.mark.parametrize("form", ["condensed", "daqp"])
def test_cvx_preview_and_rate_memory_match_osqp(form):
    m, c = pair(form, 3000.0, 200.0, 0.03, preview=True)
    m_ref, _ = pair("condensed", 3000.0, 200.0, 0.03, preview=True)
    q = 0.04 * np.sin(np.linspace(0, np.pi, m.N + 1))[:, None]  # a bump over the horizon
    x0 = np.zeros(4)
    a1, b1 = m.solve(x0, q[0], q_preview=q), c.solve(x0, q[0], q_preview=q)
    r1 = m_ref.solve(x0, q[0], q_preview=q)
    # second call without u_prev: both remember their own last u0 for the rate limit
    a2, b2 = m.solve(x0, q[0], q_preview=q), c.solve(x0, q[0], q_preview=q)
    r2 = m_ref.solve(x0, q[0], q_preview=q)
    for a, b, r in ((a1, b1, r1), (a2, b2, r2)):
        tol = route_tolerance(form, m_ref, r, 3000.0)
        np.testing.assert_allclose(a.u_plan, b.u_plan, atol=tol)
    assert np.abs(a2.u0 - a1.u0).max() <= 200.0 + 1e-3


def test_cvx_fallback_on_solver_failure_does_not_raise():
    s = quarter_car()
    W = MPCWeights(np.diag([1.0, 1.0e2, 1.0e4]), np.array([[1.0e-7]]), slack_l1=L1)
    cons = MPCConstraints(500.0)
    c = CvxMPC(
        s["A"], s["B"], s["E"], s["C_z"], s["D_zu"], s["D_zq"], W, cons, MPCSettings(),
        solver_options=dict(max_iter=1),
    )  # fmt: skip
    x0 = np.array([0.0, 0.05, 0.0, 0.0])
    sol = c.solve(x0, [0.0])
    assert sol.used_fallback and c.fallback_count == 1
    np.testing.assert_allclose(sol.u0, np.clip(-c.lqr_gain @ x0, -500.0, 500.0), rtol=1e-12)


def test_cvx_bad_solver_raises_parameter_error():
    s = quarter_car()
    W = MPCWeights(np.eye(3), np.eye(1))
    with pytest.raises(ParameterError, match="solver"):
        CvxMPC(
            s["A"], s["B"], s["E"], s["C_z"], s["D_zu"], s["D_zq"], W, MPCConstraints(1.0),
            solver="NOT_A_SOLVER",
        )  # fmt: skip


# ----------------------------------------------------------------------------- LMI
def polytope_with_known_lyapunov(n: int, m: int, seed: int):
    """Vertices A_i = P0⁻¹(S_i − Q_i), S_i skew, Q_i ≻ 0: A_iᵀP0 + P0A_i = −2Q_i ≺ 0."""
    rng = np.random.default_rng(seed)
    M = rng.standard_normal((n, n))
    P0 = M @ M.T + n * np.eye(n)
    out = []
    for _ in range(m):
        S = rng.standard_normal((n, n))
        S = S - S.T
        Qm = rng.standard_normal((n, n))
        Q = Qm @ Qm.T + 0.5 * np.eye(n)
        out.append(np.linalg.solve(P0, S - Q))
    return out, P0


def test_common_lyapunov_feasible_on_polytope_sharing_a_lyapunov_function():
    A_list, P0 = polytope_with_known_lyapunov(3, 4, seed=5)
    feasible, P, info = common_lyapunov_lmi(A_list)
    assert feasible and info["status"] == "optimal"
    # independent check of the certificate by eigenvalues
    assert np.min(np.linalg.eigvalsh(P)) >= 1.0 - 1e-6  # normalisation P ⪰ I (solver 1e-8)
    for A in A_list:
        assert np.max(np.linalg.eigvalsh(A.T @ P + P @ A)) < 0.0
    # every convex combination shares it too (sampled)
    rng = np.random.default_rng(0)
    for _ in range(20):
        w = rng.dirichlet(np.ones(len(A_list)))
        Ac = sum(wi * Ai for wi, Ai in zip(w, A_list, strict=True))
        assert np.max(np.linalg.eigvalsh(Ac.T @ P + P @ Ac)) < 0.0
    # the known P0 gives a lower bound on the achievable decay margin:
    # A_iᵀP0 + P0A_i ⪯ −2 α0 P0 with α0 = min_i λmin(Q_i, P0) (generalised eigenvalue)
    alpha0 = min(
        float(np.min(np.linalg.eigvals(np.linalg.solve(P0, -(A.T @ P0 + P0 @ A) / 2)).real))
        for A in A_list
    )
    assert alpha0 > 0
    ok, _, _ = common_lyapunov_lmi(A_list, margin=0.9 * alpha0)
    assert ok
    # an upper bound: A_i + αI must be Hurwitz for every vertex, so α < min_i(−max Re λ(A_i))
    alpha_max = min(-float(np.max(np.linalg.eigvals(A).real)) for A in A_list)
    bad, P_bad, info_bad = common_lyapunov_lmi(A_list, margin=1.1 * alpha_max)
    assert not bad and P_bad is None and info_bad["status"] != "optimal"


def test_common_lyapunov_infeasible_for_stable_pair_without_cqlf():
    # classic pair: each matrix is Hurwitz (eigenvalues −0.1 ± j√10) …
    A1 = np.array([[-0.1, 1.0], [-10.0, -0.1]])
    A2 = np.array([[-0.1, 10.0], [-1.0, -0.1]])
    for A in (A1, A2):
        assert np.max(np.linalg.eigvals(A).real) < 0
    # … but by Shorten & Narendra (IEEE TAC 1998), two 2×2 Hurwitz matrices have a common
    # quadratic Lyapunov function iff A1A2 and A1A2⁻¹ have no negative real eigenvalue:
    lam = np.concatenate([np.linalg.eigvals(A1 @ A2), np.linalg.eigvals(A1 @ np.linalg.inv(A2))])
    assert np.any((np.abs(lam.imag) < 1e-12) & (lam.real < 0))
    # second, independent witness: a state-dependent switching between them diverges
    # (choose the mode that maximises d/dt ‖x‖²); with a CQLF every switching would converge
    x, dt = np.array([1.0, 0.0]), 1e-3
    for _ in range(20000):
        A = A1 if x @ (A1 @ x) >= x @ (A2 @ x) else A2
        x = x + dt * (A @ x)  # forward Euler; dt ≪ 1/|λ| ≈ 0.3 s
    assert np.linalg.norm(x) > 10.0
    feasible, P, info = common_lyapunov_lmi([A1, A2])
    assert not feasible and P is None
    # and each one alone is feasible
    assert common_lyapunov_lmi([A1])[0] and common_lyapunov_lmi([A2])[0]


def test_common_lyapunov_bad_input_raises_parameter_error():
    with pytest.raises(ParameterError, match="A_list"):
        common_lyapunov_lmi([])
    with pytest.raises(ParameterError, match="A_list"):
        common_lyapunov_lmi([np.eye(2), np.eye(3)])
    with pytest.raises(ParameterError, match="margin"):
        common_lyapunov_lmi([-np.eye(2)], margin=-1.0)
