"""Tests of ehas.solvers.qp_mpc on a hand-built quarter car (independent of models/)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla
from quarter_car import quarter_car

from ehas.errors import ParameterError
from ehas.solvers.qp_mpc import (
    QPMPC,
    MPCConstraints,
    MPCSettings,
    MPCWeights,
    discrete_lqr,
    discretize_zoh,
    stage_weights,
)

U_MAX = 3000.0
L1 = 1.0e3



WEIGHTS = MPCWeights(np.diag([1.0, 1.0e2, 1.0e4]), np.array([[1.0e-7]]), slack_l1=L1)


def make(settings: MPCSettings, u_max: float = U_MAX, du_max=None, stroke=0.08, soft=True):
    s = quarter_car()
    c_max = s["c_max"].copy()
    c_max[0] = stroke
    cons = (
        MPCConstraints(u_max, du_max, s["C_c"], None, s["D_cq"], c_max)
        if soft
        else MPCConstraints(u_max, du_max)
    )
    return QPMPC(s["A"], s["B"], s["E"], s["C_z"], s["D_zu"], s["D_zq"], WEIGHTS, cons, settings)


OSQP = dict(solver="osqp", time_budget=60.0)  # the OSQP route; no time budget in tests
TIGHT = dict(eps_abs=1e-7, eps_rel=1e-7, polish=True, max_iter=200000, **OSQP)


def u_tolerance(m: QPMPC, sol, eps_abs: float, eps_rel: float) -> float:
    """Bound on |u - u*|∞ implied by OSQP's stopping rule, for the condensed QP.

    OSQP works on w̄ = D⁻¹ w with D = diag(u_max for u, 1/ρ₁ for s) and stops when the
    dual residual ‖P̄w̄ + q̄ + Āᵀȳ‖∞ ≤ ε_d = eps_abs + eps_rel·max(‖P̄w̄‖∞, ‖Āᵀȳ‖∞, ‖q̄‖∞)
    (and the primal residual is as small).  At the optimum Āᵀȳ = −(P̄w̄ + q̄), so
    ‖Āᵀȳ‖∞ ≤ ‖P̄w̄‖∞ + ‖q̄‖∞.  P̄ is block diagonal (inputs | slacks).  With exact
    complementarity (polishing) the input error obeys μ̄·‖Δū‖₂ ≤ ‖r_u‖₂ ≤ √n_u·ε_d, with
    μ̄ = λmin of the input block: the slacks carry almost no curvature (2ρ₂/ρ₁²) but are
    pinned by their rows (s = 0 or s = the violation, a function of u), so they do not
    widen the bound.  Hence ‖u − u*‖∞ ≤ u_max·√n_u·ε_d/μ̄.
    """
    d = m.qp_matrices()
    N = m.N
    nU = N * m.nu
    scale = np.concatenate([np.full(nU, U_MAX), np.full((N + 1) * m.nc, 1.0 / L1)])
    Pb = scale[:, None] * d.P.toarray() * scale[None, :]
    qb = scale * d.q
    wb = np.concatenate([sol.u_plan.ravel() / U_MAX, (sol.slack / m.c_max).ravel() * L1])
    pw = float(np.max(np.abs(Pb @ wb)))
    qn = float(np.max(np.abs(qb)))
    eps_d = eps_abs + eps_rel * (pw + qn)
    mu = float(np.min(np.linalg.eigvalsh(Pb[:nU, :nU])))
    return U_MAX * np.sqrt(nU) * eps_d / mu


# ----------------------------------------------------------------------------- ZOH, LQR
def test_discretize_zoh_scalar_and_double_integrator():
    a, b, e, dt = -3.0, 2.0, 0.5, 0.01
    Ad, Bd, Ed = discretize_zoh([[a]], [[b]], [[e]], dt)
    # analytic scalar ZOH: Ad = e^{a dt}, Bd = (e^{a dt} - 1)/a · b; 1e-14: round-off of expm
    assert Ad[0, 0] == pytest.approx(np.exp(a * dt), rel=1e-14)
    assert Bd[0, 0] == pytest.approx((np.exp(a * dt) - 1) / a * b, rel=1e-12)
    assert Ed[0, 0] == pytest.approx((np.exp(a * dt) - 1) / a * e, rel=1e-12)
    Ad, Bd, _ = discretize_zoh([[0, 1], [0, 0]], [[0], [1]], [[0], [0]], dt)
    # double integrator: Bd = [dt²/2, dt] exactly (nilpotent series ends), 1e-15 round-off
    np.testing.assert_allclose(Ad, [[1, dt], [0, 1]], atol=1e-15)
    np.testing.assert_allclose(Bd[:, 0], [dt**2 / 2, dt], rtol=1e-12)


def test_discrete_lqr_matches_riccati_iteration_with_cross_term():
    s = quarter_car()
    Ad, Bd, _ = discretize_zoh(s["A"], s["B"], s["E"], 0.005)
    Qx, Ru, S = stage_weights(s["C_z"], s["D_zu"], WEIGHTS.Q_z, WEIGHTS.R)
    K, P = discrete_lqr(Ad, Bd, Qx, Ru, S)
    # second method: backward Riccati value iteration with the cross term, to convergence
    Pi = np.zeros_like(Qx)
    for _ in range(20000):
        Ki = np.linalg.solve(Ru + Bd.T @ Pi @ Bd, Bd.T @ Pi @ Ad + S.T)
        Pn = Qx + Ad.T @ Pi @ Ad - (Ad.T @ Pi @ Bd + S) @ Ki
        if np.max(np.abs(Pn - Pi)) <= 1e-12 * np.max(np.abs(Pn)):
            Pi = Pn
            break
        Pi = Pn
    # 1e-8 relative: the iteration stops at 1e-12 relative change per step; the
    # contraction rate (≈ spectral radius² ≈ 0.99) leaves ≲ 1e-10 of residual error
    np.testing.assert_allclose(P, Pi, rtol=1e-8, atol=1e-8 * np.max(np.abs(Pi)))
    np.testing.assert_allclose(K, Ki, rtol=1e-7, atol=1e-7 * np.max(np.abs(Ki)))
    assert np.max(np.abs(np.linalg.eigvals(Ad - Bd @ K))) < 1.0


# ----------------------------------------------------------------------------- optimality
@pytest.mark.parametrize("form", ["sparse", "condensed"])
def test_first_move_equals_discrete_lqr_when_unconstrained(form):
    m = make(MPCSettings(form=form, **TIGHT))
    rng = np.random.default_rng(3)
    K = m.lqr_gain
    for _ in range(3):
        # small state: forces ≪ u_max, strokes ≪ 8 cm, no constraint active
        x0 = rng.standard_normal(4) * np.array([1e-3, 3e-4, 1e-2, 1e-2])
        sol = m.solve(x0, [0.0])
        assert sol.status == "solved" and not sol.used_fallback
        u_lqr = -K @ x0
        # the unconstrained QP with the DARE terminal cost is exactly the LQR problem; the
        # tolerance is the solver-accuracy bound of u_tolerance (condensed-QP form; the
        # sparse form's optimum is the same point, so the same bound applies), plus 1e-9 N
        # of round-off
        m_c = make(MPCSettings(form="condensed", **TIGHT))
        sol_c = m_c.solve(x0, [0.0])
        tol = u_tolerance(m_c, sol_c, 1e-7, 1e-7) + 1e-9
        assert np.max(np.abs(sol.u0 - u_lqr)) <= tol
        assert np.max(np.abs(u_lqr)) > 100 * tol  # the check is not vacuous
        assert sol.slack_max <= 1e-9  # no soft constraint is violated (round-off only)


def test_daqp_first_move_equals_discrete_lqr_when_unconstrained():
    """The reduced DAQP route: with no limit active the QP is the LQR problem (DARE terminal
    cost), and an active-set method ends on the empty active set, exactly: 1e-9 of u_max
    (round-off of the dense Cholesky of a Hessian with condition ~1e6)."""
    m = make(MPCSettings())
    rng = np.random.default_rng(3)
    for _ in range(3):
        x0 = rng.standard_normal(4) * np.array([1e-3, 3e-4, 1e-2, 1e-2])
        sol = m.solve(x0, [0.0])
        assert sol.status == "solved" and not sol.used_fallback
        u_lqr = -m.lqr_gain @ x0
        assert np.max(np.abs(sol.u0 - u_lqr)) <= 1e-9 * U_MAX
        assert np.max(np.abs(u_lqr)) > 1e-6 * U_MAX  # not vacuous
    # the k = 0 soft rows (no input feedthrough) are dropped, the k = 1..N rows kept
    assert m._A_daqp.shape == (m.N * m.nc, m.N * m.nu)


def test_sparse_and_condensed_give_the_same_solution_with_active_constraints():
    sp_ = make(MPCSettings(form="sparse", **TIGHT), u_max=800.0, du_max=300.0, stroke=0.02)
    cd_ = make(MPCSettings(form="condensed", **TIGHT), u_max=800.0, du_max=300.0, stroke=0.02)
    rng = np.random.default_rng(7)
    n_sat = n_soft = 0
    for _ in range(6):
        x0 = rng.standard_normal(4) * np.array([0.02, 0.005, 0.4, 0.4])
        q0 = rng.standard_normal(1) * 0.01
        a = sp_.solve(x0, q0, u_prev=[0.0])
        b = cd_.solve(x0, q0, u_prev=[0.0])
        assert a.status == b.status == "solved"
        tol = 2.0 * u_tolerance(cd_, b, 1e-7, 1e-7)  # each form within the bound of w*
        np.testing.assert_allclose(a.u_plan, b.u_plan, rtol=0, atol=tol)
        n_sat += int(np.any(np.abs(b.u_plan) > 800.0 - 1e-3))
        n_soft += int(b.slack_max > 1e-6)
        # slacks agree too (dimensionless): the input bound divided by u_max, plus 1e-6
        assert abs(a.slack_max - b.slack_max) <= tol / 800.0 + 1e-6
        # prediction consistency: the sparse form's states are the rollout of its inputs
        x = x0.copy()
        for k in range(sp_.N):
            x = sp_.Ad @ x + sp_.Bd @ a.u_plan[k] + sp_.Ed @ q0
        # 1e-6 m: equality residual bound eps_abs + eps_rel·‖x‖ ≪ 1e-6 after polishing
        np.testing.assert_allclose(a.x_plan[-1], x, atol=1e-6)
    assert n_sat > 0 and n_soft > 0  # saturation and soft limits really were active


def test_rate_limit_and_input_limit_are_hard():
    m = make(MPCSettings(**TIGHT), u_max=1000.0, du_max=100.0)
    x0 = np.array([0.03, 0.0, 0.5, 0.0])
    sol = m.solve(x0, [0.0], u_prev=[0.0])
    # 1e-4 N: primal residual bound (1e-7 of the scaled rows, times u_max)
    assert np.all(np.abs(sol.u_plan) <= 1000.0 + 1e-4)
    assert abs(sol.u0[0] - 0.0) <= 100.0 + 1e-4
    assert np.all(np.abs(np.diff(sol.u_plan[:, 0])) <= 100.0 + 1e-4)
    assert abs(sol.u0[0]) == pytest.approx(100.0, abs=1e-3)  # the rate limit binds here
    # u_prev omitted: the last applied u0 is used
    sol2 = m.solve(x0, [0.0])
    assert abs(sol2.u0[0] - sol.u0[0]) <= 100.0 + 1e-4


def test_preview_of_a_constant_road_equals_the_held_road():
    held = make(MPCSettings(form="condensed", **TIGHT))
    prev = make(MPCSettings(form="condensed", preview=True, **TIGHT))
    x0 = np.array([0.01, 0.002, 0.1, -0.2])
    q0 = np.array([0.015])
    a = held.solve(x0, q0)
    b = prev.solve(x0, q0, q_preview=np.full((held.N + 1, 1), 0.015))
    tol = 2.0 * u_tolerance(held, a, 1e-7, 1e-7)
    np.testing.assert_allclose(a.u_plan, b.u_plan, atol=tol)


# ----------------------------------------------------------------------------- closed loop
def bump_road(n: int, dt: float) -> np.ndarray:
    t = np.arange(n) * dt
    h, t0, T = 0.06, 0.1, 0.1  # 6 cm cosine bump lasting 0.1 s
    q = np.where((t >= t0) & (t < t0 + T), h / 2 * (1 - np.cos(2 * np.pi * (t - t0) / T)), 0.0)
    return q


def run_closed_loop(stroke: float, soft: bool):
    m = make(MPCSettings(form="condensed", preview=True, **OSQP), stroke=stroke, soft=soft)
    dt, n = m.settings.dt, 120
    q = bump_road(n + m.N + 1, dt)
    x = np.zeros(4)
    strokes, bounds, smax = [], [], 0.0
    for k in range(n):
        sol = m.solve(x, q[k : k + 1], q_preview=q[k : k + m.N + 1, None])
        assert not sol.used_fallback
        # the plant is the exact ZOH model with the road held over the step, so the
        # realised x_{k+1} is the predicted x_1
        x = m.Ad @ x + m.Bd @ sol.u0 + m.Ed @ q[k : k + 1]
        strokes.append(abs(x[0] - x[1]))
        if soft:
            bounds.append(stroke + sol.slack[1, 0])
            smax = max(smax, sol.slack_max)
    return np.array(strokes), np.array(bounds), smax, m


def test_stroke_limit_respected_up_to_reported_slack_and_reduces_stroke():
    limit = 0.04  # 6 cm bump: the passive-like free stroke is ≈ 6.1 cm
    free, _, _, _ = run_closed_loop(limit, soft=False)
    cons, bounds, smax, m = run_closed_loop(limit, soft=True)
    assert free.max() > 1.4 * limit  # without the constraint the bump exceeds the limit
    # OSQP (eps 1e-4) meets the normalised rows to eps_abs + eps_rel·|row| ≈ 2e-4 of the
    # limit: 2e-4 · 0.04 m = 8e-6 m; we allow 1e-5 m
    tol = 1e-5
    assert np.all(cons <= bounds + tol)
    assert cons.max() <= limit * (1.0 + smax) + tol
    assert cons.max() < free.max()
    # the force limit cannot stop the bump entirely (the plan's slack is up to ~10 %), the
    # realised overshoot is 4 %; 10 % bounds it
    assert cons.max() <= 1.1 * limit
    assert m.fallback_count == 0


# ----------------------------------------------------------------------------- fallback
def test_forced_solver_failure_falls_back_to_saturated_lqr_and_counts():
    m = make(MPCSettings(max_iter=1, warm_start=False, **OSQP), u_max=500.0)
    x0 = np.array([0.0, 0.05, 0.0, 0.0])  # wheel displaced 5 cm: -K x0 ≈ -720 N
    sol = m.solve(x0, [0.0])
    assert sol.used_fallback and m.fallback_count == 1
    assert sol.status in m.fallback_reasons
    np.testing.assert_allclose(sol.u0, np.clip(-m.lqr_gain @ x0, -500.0, 500.0), rtol=1e-12)
    assert abs(np.clip(-m.lqr_gain @ x0, -1e9, 1e9)[0]) > 500.0  # saturation really acts
    for _ in range(3):
        m.solve(x0, [0.0])
    assert m.fallback_count == 4
    m.reset()
    assert m.fallback_count == 0


def test_fallback_uses_the_shifted_previous_plan():
    m = make(MPCSettings(**OSQP))
    x0 = np.array([0.01, 0.0, 0.2, 0.0])
    good = m.solve(x0, [0.0])
    assert not good.used_fallback
    m._prob.update_settings(max_iter=1, warm_starting=False)  # white-box: force failure
    m._prob.warm_start(x=np.zeros(m.n_variables), y=np.zeros(m.n_constraints))
    bad = m.solve(x0, [0.0])
    assert bad.used_fallback and m.fallback_count == 1
    np.testing.assert_array_equal(bad.u0, good.u_plan[1])
    np.testing.assert_array_equal(bad.u_plan[:-1], good.u_plan[1:])
    assert np.all(np.isfinite(bad.x_plan))


# ----------------------------------------------------------------------------- validation
@pytest.mark.parametrize(
    "kwargs",
    [
        dict(dt=0.0),
        dict(dt=-1e-3),
        dict(dt=float("nan")),
        dict(horizon=0),
        dict(horizon=2.5),
        dict(form="dense"),
        dict(solver="qpoases"),
        dict(time_budget=0.0),
        dict(time_budget=float("nan")),
        dict(eps_abs=0.0),
        dict(eps_rel=-1.0),
        dict(max_iter=0),
        dict(warm_start="yes"),
        dict(check_termination=0),
    ],
)
def test_bad_settings_raise_parameter_error(kwargs):
    with pytest.raises(ParameterError):
        MPCSettings(**kwargs)


def test_bad_weights_constraints_and_inputs_raise_parameter_error():
    with pytest.raises(ParameterError, match="Q_z"):
        MPCWeights(np.diag([1.0, -1.0, 1.0]), np.eye(1))
    with pytest.raises(ParameterError, match="R"):
        MPCWeights(np.eye(3), np.zeros((1, 1)))
    with pytest.raises(ParameterError, match="slack_l1"):
        MPCWeights(np.eye(3), np.eye(1), slack_l1=0.0)
    with pytest.raises(ParameterError, match="u_max"):
        MPCConstraints(-1.0)
    with pytest.raises(ParameterError, match="du_max"):
        MPCConstraints(1.0, du_max=0.0)
    with pytest.raises(ParameterError, match="c_max"):
        MPCConstraints(1.0, C_c=np.eye(4)[:1])
    m = make(MPCSettings())
    with pytest.raises(ParameterError, match="x0"):
        m.solve(np.zeros(3), [0.0])
    with pytest.raises(ParameterError, match="x0"):
        m.solve(np.array([np.nan, 0, 0, 0]), [0.0])
    with pytest.raises(ParameterError, match="q_preview"):
        m.solve(np.zeros(4), [0.0], q_preview=np.zeros((m.N + 1, 1)))
    with pytest.raises(ParameterError, match="u_prev"):
        m.solve(np.zeros(4), [0.0], u_prev=[2 * U_MAX])
    p = make(MPCSettings(preview=True))
    with pytest.raises(ParameterError, match="q_preview"):
        p.solve(np.zeros(4), [0.0])
    s = quarter_car()
    with pytest.raises(ParameterError, match="Q_z"):
        QPMPC(
            s["A"], s["B"], s["E"], s["C_z"], s["D_zu"], s["D_zq"],
            MPCWeights(np.eye(2), np.eye(1)), MPCConstraints(U_MAX), MPCSettings(),
        )  # fmt: skip


def test_qp_matrices_minimiser_is_the_lqr_move():
    """Second method: solve the equality-constrained QP of qp_matrices() by its KKT system."""
    m = make(MPCSettings(form="sparse", **OSQP))
    x0 = np.array([1e-3, 2e-4, 1e-2, -1e-2])
    d = m.qp_matrices(x0, [0.0])
    nX, nU = m.N * m.nx, m.N * m.nu
    keep = slice(0, nX + nU)  # slacks are zero when no soft constraint is active
    P = d.P.toarray()[keep, keep]
    Aeq = d.A.toarray()[:nX, keep]
    KKT = np.block([[P, Aeq.T], [Aeq, np.zeros((nX, nX))]])
    w = np.linalg.solve(KKT, np.concatenate([-d.q[keep], d.l[:nX]]))
    u0 = w[nX : nX + m.nu]
    # 1e-6 relative: dense KKT solve with condition number ~1e12 (cond ≈ 1e12·1e-16 ≈ 1e-4
    # worst case; observed 1e-10) — we allow 1e-6 relative
    np.testing.assert_allclose(u0, -m.lqr_gain @ x0, rtol=1e-6)
    np.testing.assert_allclose(d.l[:nX], d.u[:nX])  # dynamics rows are equalities
    assert sla.norm(d.P.toarray() - d.P.toarray().T) == 0.0


# ----------------------------------------------------------------------------- move blocking
def _rollout_cost(m: QPMPC, x0: np.ndarray, q0: np.ndarray, U: np.ndarray) -> float:
    """The MPC cost of the plan U (N, nu) by simulation: stages k = 0..N−1, terminal P."""
    x, J = x0.copy(), 0.0
    for k in range(m.N):
        z = m.C_z @ x + m.D_zu @ U[k] + m.D_zq @ q0
        J += z @ m.weights.Q_z @ z + U[k] @ m.weights.R @ U[k]
        x = m.Ad @ x + m.Bd @ U[k] + m.Ed @ q0
    return J + x @ m.terminal_weight @ x


@pytest.mark.parametrize("blocks", [(1, 2, 3, 6, 8), (5, 5, 5, 5)])
def test_move_blocking_minimises_the_rollout_cost_over_held_inputs(blocks):
    """Inputs held over the blocks, no limit active: the first move equals the minimiser
    of the cost built here by rollouts of the quarter car (a quadratic in the block values
    V, its Hessian and gradient recovered exactly from 1 + n + n(n+1)/2 evaluations).
    Tolerance 1e-6 of the move: rounding of two dense linear solves (κ ~ 1e4)."""
    m = make(MPCSettings(horizon=20, input_blocks=blocks), soft=False)
    x0, q0 = np.array([0.002, -0.001, 0.01, 0.0]), np.array([0.001])
    nb = len(blocks)
    held = np.repeat(np.eye(nb), blocks, axis=0)  # (N, nb): U = held @ V

    def J(v: np.ndarray) -> float:
        return _rollout_cost(m, x0, q0, held @ v[:, None])

    step = 1000.0  # N: a probe of the force scale keeps the differences well above rounding
    j0 = J(np.zeros(nb))
    e = step * np.eye(nb)
    jp = np.array([J(e[i]) for i in range(nb)])
    jm = np.array([J(-e[i]) for i in range(nb)])
    g = 0.5 * (jp - jm) / step
    H = np.diag(jp + jm - 2 * j0) / step**2
    for i in range(nb):
        for k in range(i + 1, nb):
            H[i, k] = H[k, i] = (J(e[i] + e[k]) - jp[i] - jp[k] + j0) / step**2
    v = np.linalg.solve(H, -g)
    sol = m.solve(x0, q0)
    assert np.all(np.abs(v) < U_MAX) and not sol.used_fallback
    assert sol.u0[0] == pytest.approx(v[0], rel=1e-6)
    # the plan holds the input over each block
    np.testing.assert_allclose(sol.u_plan[:, 0], held @ v, rtol=1e-6, atol=1e-9 * U_MAX)


def test_constraint_stride_keeps_the_soft_rows_at_the_stride_and_the_end():
    m = make(MPCSettings(horizon=20, constraint_stride=3))
    steps = sorted(set(m._soft_keep // m.nc))
    assert steps == [3, 6, 9, 12, 15, 18, 20]
    data = m.daqp_data()
    assert data.A.shape == (data.rate_rows + len(steps) * m.nc, 20 * m.nu)


def test_move_blocking_settings_are_checked():
    with pytest.raises(ParameterError, match="input_blocks"):
        MPCSettings(horizon=10, input_blocks=(5, 4))
    with pytest.raises(ParameterError, match="input_blocks"):
        MPCSettings(horizon=10, input_blocks=(5, 0, 5))
    with pytest.raises(ParameterError, match="solver"):
        MPCSettings(horizon=10, input_blocks=(5, 5), solver="osqp")
    with pytest.raises(ParameterError, match="input_blocks"):
        make(MPCSettings(horizon=10, input_blocks=(5, 5)), du_max=100.0)
