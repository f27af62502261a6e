"""Contract of ehas.solvers.cvx against independent expectations.

The cvxpy twin :class:`CvxMPC` is checked on small plants (one state, or two states and two
inputs) against the QP-MPC's own plan on the DAQP route (an active-set method that ends on
the exact active set: a second, independent formulation of the same QP), against rollouts
typed here from the discrete model, and against the fallback rules of the QP-MPC written
out by hand (the plan shifted by one step, then the clipped LQR move, the rate clip of the
first move, the slacks of the fallback plan).  :func:`common_lyapunov_lmi` is checked on
scalar vertices (whose certificate is known in closed form) and through its messages, word
for word.
"""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest

from ehas.errors import ParameterError
from ehas.solvers.cvx import CvxMPC, _psd_factor, common_lyapunov_lmi
from ehas.solvers.qp_mpc import QPMPC, MPCConstraints, MPCSettings, MPCWeights

CLARABEL_OPTS = dict(tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
"""Clarabel at 1e-10: its plan is then within ~1e-8 of the exact minimiser."""
U_TOL = 1e-5
"""|u_cvx − u_daqp| allowed, as a fraction of u_max: DAQP's primal tolerance (1e-6 of the
scaled inputs) plus Clarabel's error, which at 1e-10 gaps is ~1e-8 on a regular step but
2.3e-6 on a degenerate one (a soft row exactly at its limit, where the slack's l1 term has
its kink; OSQP at 1e-12 with polishing agrees with DAQP there to 1e-12)."""


def scalar_plant(du_max=0.3, soft=True, preview=False, horizon=3, d_cu=None):
    """ẋ = 0.5 x + 2 u + q, z = x, |u| ≤ 1, |Δu| ≤ du_max, soft |x + d_cu u| ≤ 0.5."""
    A, B, E = np.array([[0.5]]), np.array([[2.0]]), np.array([[1.0]])
    W = MPCWeights(np.eye(1), np.array([[0.1]]), slack_l1=1.0e3, slack_l2=10.0)
    if soft:
        cons = MPCConstraints(1.0, du_max, np.eye(1), d_cu, None, 0.5)
    else:
        cons = MPCConstraints(1.0, du_max)
    st = MPCSettings(dt=0.1, horizon=horizon, preview=preview, time_budget=10.0)
    return (A, B, E, np.eye(1), np.zeros((1, 1)), np.zeros((1, 1)), W, cons, st)


def two_input_plant():
    """Two states, two inputs of different limits, a non-diagonal R, input and road
    feedthrough in z and c (every block of the cost and of the soft rows non-zero)."""
    A = np.array([[0.0, 1.0], [-2.0, -0.3]])
    B = np.array([[0.0, 0.5], [1.0, -0.4]])
    E = np.array([[0.2], [1.0]])
    C_z = np.array([[1.0, 0.0], [0.3, 1.0]])
    D_zu = np.array([[0.1, 0.0], [0.0, 0.2]])
    D_zq = np.array([[0.5], [0.0]])
    W = MPCWeights(np.array([[2.0, 0.3], [0.3, 1.0]]), np.array([[0.2, 0.05], [0.05, 0.1]]),
                   slack_l1=1.0e3, slack_l2=5.0)
    cons = MPCConstraints(np.array([1.0, 2.0]), np.array([0.5, 0.8]),
                          np.array([[1.0, 0.0], [0.0, 1.0]]),
                          np.array([[0.2, 0.0], [0.0, 0.1]]), np.array([[0.3], [0.0]]),
                          np.array([0.4, 0.6]))
    st = MPCSettings(dt=0.05, horizon=4, preview=True, time_budget=10.0)
    return (A, B, E, C_z, D_zu, D_zq, W, cons, st)


def pair(args, **kw):
    """The DAQP-route QP-MPC and its cvxpy twin on the same data."""
    return QPMPC(*args), CvxMPC(*args, solver_options=CLARABEL_OPTS, **kw)


def rollout(Ad, Bd, Ed, x0, U, Q):
    """x_{k+1} = Ad x_k + Bd u_k + Ed q_k, typed here."""
    X = [np.asarray(x0, float)]
    for k in range(U.shape[0]):
        X.append(Ad @ X[-1] + Bd @ U[k] + Ed @ Q[k])
    return np.array(X)


def assert_same_step(a, b, u_max):
    tol = U_TOL * float(np.max(u_max))
    np.testing.assert_allclose(b.u_plan, a.u_plan, rtol=0, atol=tol)
    np.testing.assert_allclose(b.u0, a.u0, rtol=0, atol=tol)
    np.testing.assert_allclose(b.x_plan, a.x_plan, rtol=0, atol=10 * tol)
    np.testing.assert_allclose(b.slack, a.slack, rtol=0, atol=10 * tol)
    assert abs(b.slack_max - a.slack_max) <= 10 * tol


# ----------------------------------------------------------------------------- factor
def test_psd_factor_of_a_psd_matrix_reproduces_it():
    M = np.array([[4.0, 2.0], [2.0, 3.0]])
    L = _psd_factor(M)
    np.testing.assert_allclose(L @ L.T, M, rtol=0, atol=1e-12)


def test_psd_factor_symmetrises_and_cuts_negative_eigenvalues():
    # 0.5 (M + Mᵀ) = diag(4, −1): the negative direction is cut, L Lᵀ = diag(4, 0)
    M = np.array([[4.0, 3.0], [-3.0, -1.0]])
    L = _psd_factor(M)
    np.testing.assert_allclose(L @ L.T, np.diag([4.0, 0.0]), rtol=0, atol=1e-12)
    assert np.all(np.isfinite(L))


# ----------------------------------------------------------------------------- set-up
def test_bad_solver_message_word_for_word():
    args = scalar_plant()
    with pytest.raises(ParameterError) as err:
        CvxMPC(*args, solver="NOT_A_SOLVER")
    assert str(err.value) == (
        f"solver: received 'NOT_A_SOLVER', allowed one of {cp.installed_solvers()}"
    )


def test_model_and_limits_are_the_qp_mpcs():
    args = scalar_plant()
    m, c = pair(args)
    # ZOH of ẋ = 0.5 x + 2 u + q over 0.1 s in closed form
    ad = np.exp(0.05)
    np.testing.assert_allclose(c.Ad, [[ad]], rtol=1e-12)
    np.testing.assert_allclose(c.Bd, [[2.0 * (ad - 1.0) / 0.5]], rtol=1e-12)
    np.testing.assert_allclose(c.Ed, [[(ad - 1.0) / 0.5]], rtol=1e-12)
    assert (c.N, c.nx, c.nu, c.nq, c.nc) == (3, 1, 1, 1, 1)
    np.testing.assert_array_equal(c.u_max, [1.0])
    np.testing.assert_array_equal(c.du_max, [0.3])
    np.testing.assert_array_equal(c.lqr_gain, m.lqr_gain)
    np.testing.assert_array_equal(c.terminal_weight, m.terminal_weight)
    assert c.settings is args[-1] and c.solver == "CLARABEL"
    assert c.solver_options == CLARABEL_OPTS and c.solver_options is not CLARABEL_OPTS
    assert c.fallback_count == 0 and c.fallback_reasons == {}


def test_default_settings_are_mpcsettings():
    args = scalar_plant()[:-1]
    c = CvxMPC(*args)
    assert c.settings == MPCSettings() and c.N == MPCSettings().horizon
    assert c.solver_options == {}
    sol = c.solve(np.array([0.2]), np.array([0.0]))
    assert sol.status == "optimal" and not sol.used_fallback


# ----------------------------------------------------------------------------- steps
@pytest.mark.parametrize("x0", [0.05, 0.4, 1.0, -2.0])
def test_steps_equal_the_qp_mpcs_plan_with_memory_of_the_last_command(x0):
    # 0.05: nothing binds; 0.4: the soft row of x; 1.0, −2.0: the bound, the rate rows and
    # the soft row; three steps each, the first without a previous command, then the
    # controller's memory of its last command
    m, c = pair(scalar_plant())
    x = np.array([x0])
    for _ in range(3):
        a = m.solve(x, np.array([0.1]))
        b = c.solve(x, np.array([0.1]))
        assert b.status == "optimal" and b.used_fallback is False and b.iterations > 0
        assert_same_step(a, b, 1.0)
        x = b.x_plan[1]
    np.testing.assert_allclose(
        b.x_plan, rollout(c.Ad, c.Bd, c.Ed, b.x_plan[0], b.u_plan, np.full((4, 1), 0.1)),
        rtol=0, atol=1e-9)
    assert c.fallback_count == 0


def test_first_step_without_previous_command_has_no_rate_row():
    # from x0 = 2 the plan saturates at once: u0 = −1, beyond the rate limit 0.3 from 0
    m, c = pair(scalar_plant())
    b = c.solve(np.array([2.0]), np.array([0.0]))
    assert_same_step(m.solve(np.array([2.0]), np.array([0.0])), b, 1.0)
    assert b.u0[0] == pytest.approx(-1.0, abs=1e-8)
    # the rate rows between the planned moves hold
    assert np.all(np.abs(np.diff(b.u_plan[:, 0])) <= 0.3 + 1e-8)
    # with a previous command of 0 the first move is limited to −0.3
    b = c.solve(np.array([2.0]), np.array([0.0]), u_prev=np.array([0.0]))
    assert b.u0[0] == pytest.approx(-0.3, abs=1e-8)
    assert_same_step(m.solve(np.array([2.0]), np.array([0.0]), u_prev=np.array([0.0])), b, 1.0)


def test_without_rate_limit_or_soft_rows():
    m, c = pair(scalar_plant(du_max=None, soft=False))
    for x0 in (0.3, 3.0):
        a = m.solve(np.array([x0]), np.array([0.0]), u_prev=np.array([0.5]))
        b = c.solve(np.array([x0]), np.array([0.0]), u_prev=np.array([0.5]))
        assert_same_step(a, b, 1.0)
        assert b.slack.shape == (4, 0) and b.slack_max == 0.0
    assert b.u0[0] == pytest.approx(-1.0, abs=1e-8)  # the bound, from 0.5 in one step


@pytest.mark.parametrize("horizon", [1, 2])
def test_short_horizons_with_rate_limit(horizon):
    # N = 2 has one rate row between the planned moves, N = 1 none
    m, c = pair(scalar_plant(horizon=horizon, soft=False))
    for x0, up in ((1.0, None), (1.0, np.array([0.0])), (3.0, np.array([1.0]))):
        a = m.solve(np.array([x0]), np.array([0.0]), u_prev=up)
        b = c.solve(np.array([x0]), np.array([0.0]), u_prev=up)
        assert_same_step(a, b, 1.0)
    if horizon == 2:  # from u0 = 0.7 the next move is limited to 0.7 - 0.3
        assert b.u_plan[:, 0] == pytest.approx([0.7, 0.4], abs=1e-7)


def test_problem_names_its_parameters_and_variables_and_times_the_step():
    import time

    c = CvxMPC(*scalar_plant(), solver_options=CLARABEL_OPTS)
    assert sorted(p.name() for p in c.problem.parameters()) == [
        "du_first", "q_road", "u_prev", "x0"]
    assert sorted(v.name() for v in c.problem.variables()) == ["slack", "u_scaled", "x"]
    t0 = time.perf_counter()
    sol = c.solve(np.array([0.2]), np.array([0.0]))
    wall = time.perf_counter() - t0
    assert 0.0 < sol.solve_time <= wall


def test_soft_row_with_input_feedthrough():
    m, c = pair(scalar_plant(d_cu=np.array([[0.4]])))
    for x0 in (0.45, 1.0):
        a = m.solve(np.array([x0]), np.array([0.0]))
        b = c.solve(np.array([x0]), np.array([0.0]))
        assert_same_step(a, b, 1.0)
    assert b.slack_max > 0.1  # the soft row binds


def test_two_inputs_with_preview_equal_the_qp_mpcs_plan():
    args = two_input_plant()
    m, c = pair(args)
    rng = np.random.default_rng(3)
    for scale in (0.1, 1.0, 3.0, 10.0):
        x0 = scale * rng.standard_normal(2)
        road = scale * rng.standard_normal((5, 1))
        up = np.clip(rng.standard_normal(2), -1.0, 1.0)
        a = m.solve(x0, road[0], q_preview=road, u_prev=up)
        b = c.solve(x0, road[0], q_preview=road, u_prev=up)
        assert b.status == "optimal"
        assert_same_step(a, b, 2.0)
        np.testing.assert_allclose(b.x_plan, rollout(c.Ad, c.Bd, c.Ed, x0, b.u_plan, road),
                                   rtol=0, atol=1e-9)
    # the last case drives both inputs to their own limits (1 and 2) and a soft row beyond
    # its limit (the second input beyond the first one's limit: the limits are per input)
    assert np.max(np.abs(b.u_plan), axis=0) == pytest.approx([1.0, 2.0], abs=1e-7)
    assert b.slack_max > 0.0


# ----------------------------------------------------------------------------- fallback
def test_fallback_shifts_the_plan_then_takes_the_clipped_lqr_move():
    m, c = pair(scalar_plant(soft=False, du_max=None))
    x0 = np.array([0.3])
    good = c.solve(x0, np.array([0.0]))
    P = good.u_plan.copy()
    c.solver_options = dict(max_iter=1)
    f1 = c.solve(x0, np.array([0.0]))
    assert f1.used_fallback and f1.status == "user_limit" and f1.iterations == 1
    np.testing.assert_array_equal(f1.u_plan, np.vstack([P[1:], P[-1:]]))
    np.testing.assert_array_equal(f1.u0, P[1])
    f2 = c.solve(x0, np.array([0.0]))
    np.testing.assert_array_equal(f2.u_plan, np.vstack([P[2:], P[-1:], P[-1:]]))
    f3 = c.solve(np.array([5.0]), np.array([0.0]))  # N − 1 = 2 shifts used: the LQR move
    k = float(c.lqr_gain[0, 0])
    assert k * 5.0 > 1.0  # the LQR move is clipped at the bound
    np.testing.assert_array_equal(f3.u_plan, np.full((3, 1), -1.0))
    np.testing.assert_allclose(
        f3.x_plan, rollout(c.Ad, c.Bd, c.Ed, [5.0], f3.u_plan, np.zeros((4, 1))),
        rtol=1e-12, atol=0)
    f4 = c.solve(np.array([0.1]), np.array([0.0]))  # the LQR plan is not shifted
    np.testing.assert_allclose(f4.u_plan, np.full((3, 1), -0.1 * k), rtol=1e-12)
    assert c.fallback_count == 4 and c.fallback_reasons == {"user_limit": 4}
    # reset forgets the counts and the plan: a failure then takes the LQR move
    c.solver_options = dict(CLARABEL_OPTS)
    c.solve(x0, np.array([0.0]))
    c.reset()
    assert c.fallback_count == 0 and c.fallback_reasons == {}
    c.solver_options = dict(max_iter=1)
    f5 = c.solve(x0, np.array([0.0]))
    np.testing.assert_allclose(f5.u_plan, np.full((3, 1), -0.3 * k), rtol=1e-12)
    assert c.fallback_count == 1


def test_fallback_clips_the_first_move_to_the_rate_and_reports_its_slacks():
    c = CvxMPC(*scalar_plant(), solver_options=dict(max_iter=1))
    k = float(c.lqr_gain[0, 0])
    x0 = np.array([0.2])
    assert 1.0 > 0.2 * k > 0.3 + 0.1  # the LQR move −0.2 k is beyond 0.1 − 0.3, inside 1
    sol = c.solve(x0, np.array([0.0]), u_prev=np.array([0.1]))
    U = np.full((3, 1), -0.2 * k)
    U[0] = -0.2
    np.testing.assert_allclose(sol.u_plan, U, rtol=1e-12)
    X = rollout(c.Ad, c.Bd, c.Ed, x0, U, np.zeros((4, 1)))
    np.testing.assert_allclose(sol.x_plan, X, rtol=1e-12)
    over = np.maximum(np.abs(X) - 0.5, 0.0)  # |x| beyond 0.5, in units of x
    np.testing.assert_allclose(sol.slack, over, rtol=1e-12, atol=1e-15)
    assert sol.slack_max == pytest.approx(float(np.max(over)) / 0.5, rel=1e-12, abs=1e-15)
    # from a larger state the plan leaves the soft limit: the slacks are positive
    sol = c.solve(np.array([3.0]), np.array([0.0]), u_prev=np.array([0.0]))
    U = np.full((3, 1), -1.0)
    U[0] = -0.3
    np.testing.assert_allclose(sol.u_plan, U, rtol=1e-12)
    X = rollout(c.Ad, c.Bd, c.Ed, [3.0], U, np.zeros((4, 1)))
    over = np.maximum(np.abs(X) - 0.5, 0.0)
    assert np.min(over) > 2.0
    np.testing.assert_allclose(sol.slack, over, rtol=1e-12)
    assert sol.slack_max == pytest.approx(float(np.max(over)) / 0.5, rel=1e-12)
    # the fallback's first move is the controller's last command: the next step's rate
    # row is around it (no u_prev given)
    nxt = c.solve(np.array([3.0]), np.array([0.0]))
    assert nxt.u0[0] == pytest.approx(-0.6, abs=1e-12)


def test_fallback_without_soft_rows_has_empty_slacks():
    c = CvxMPC(*scalar_plant(soft=False), solver_options=dict(max_iter=1))
    sol = c.solve(np.array([0.2]), np.array([0.0]))
    assert sol.used_fallback is True and sol.slack.shape == (4, 0) and sol.slack_max == 0.0
    # a first step without a previous command: no rate clip of the LQR move −0.2 k
    k = float(c.lqr_gain[0, 0])
    assert 0.2 * k > 0.3
    np.testing.assert_allclose(sol.u_plan, np.full((3, 1), -0.2 * k), rtol=1e-12)
    # the clip from above: the LQR move +0.2 k from −0.2, limited to −0.1 + 0.3
    c.reset()
    sol = c.solve(np.array([-0.2]), np.array([0.0]), u_prev=np.array([-0.1]))
    U = np.full((3, 1), 0.2 * k)
    U[0] = 0.2
    np.testing.assert_allclose(sol.u_plan, U, rtol=1e-12)
    # and the LQR move clipped at +u_max
    c.reset()
    sol = c.solve(np.array([-5.0]), np.array([0.0]))
    np.testing.assert_array_equal(sol.u_plan, np.full((3, 1), 1.0))


def test_fallback_rate_clip_of_a_shifted_plan():
    # the shifted plan's first move (the old plan's second) is clipped to u_prev ± du_max
    c = CvxMPC(*scalar_plant(soft=False), solver_options=CLARABEL_OPTS)
    P = c.solve(np.array([0.5]), np.array([0.0]), u_prev=np.array([0.0])).u_plan.copy()
    up = P[1, 0] + 0.1  # the old second move is inside the rate band, the third is not
    assert abs(P[2, 0] - up) > 0.3 + 1e-6
    c.solver_options = dict(max_iter=1)
    sol = c.solve(np.array([0.5]), np.array([0.0]), u_prev=np.array([up]))
    U = np.vstack([P[1:], P[-1:]])
    U[0] = np.clip(U[0], up - 0.3, up + 0.3)
    np.testing.assert_allclose(sol.u_plan, U, rtol=1e-12)


def test_fallback_slacks_with_input_and_road_feedthrough():
    args = two_input_plant()
    c = CvxMPC(*args, solver_options=dict(max_iter=1))
    x0, road = np.array([0.3, -0.2]), np.linspace(0.5, 1.0, 5)[:, None]
    sol = c.solve(x0, road[0], q_preview=road, u_prev=np.array([0.0, 0.0]))
    assert sol.used_fallback
    U = sol.u_plan
    X = rollout(c.Ad, c.Bd, c.Ed, x0, U, road)
    cons = args[7]
    Uext = np.vstack([U, np.zeros((1, 2))])
    C = X @ cons.C_c.T + Uext @ cons.D_cu.T + road @ cons.D_cq.T
    over = np.maximum(np.abs(C) - cons.c_max, 0.0)
    assert np.max(over) > 0.0
    np.testing.assert_allclose(sol.slack, over, rtol=1e-9, atol=1e-12)


def test_a_solver_error_is_a_counted_fallback(monkeypatch):
    c = CvxMPC(*scalar_plant(soft=False, du_max=None))

    def fail(*args, **kwargs):
        raise cp.error.SolverError("stand-in failure")

    monkeypatch.setattr(c.problem, "solve", fail)
    sol = c.solve(np.array([0.2]), np.array([0.0]))
    assert sol.status == "solver error: stand-in failure" and sol.iterations == 0
    assert sol.used_fallback
    assert c.fallback_reasons == {"solver error: stand-in failure": 1}
    k = float(c.lqr_gain[0, 0])
    np.testing.assert_allclose(sol.u_plan, np.full((3, 1), -0.2 * k), rtol=1e-12)


# ----------------------------------------------------------------------------- LMI
def test_lmi_of_scalar_vertices_in_closed_form():
    # a 1×1 vertex a < 0: P = 1 after normalisation, aP + Pa + 2αP = 2(a + α)
    ok, P, info = common_lyapunov_lmi([np.array([[-1.0]]), np.array([[-3.0]])], margin=0.25)
    assert ok and info["status"] == "optimal"
    assert set(info) == {"status", "margin", "kappa", "max_eig", "lmi"}
    np.testing.assert_allclose(P, [[1.0]], rtol=1e-12)
    assert common_lyapunov_lmi([np.array([[-1.0]])], kappa_max=1.5)[0]  # κ = 1 ≤ 1.5
    assert info["kappa"] == pytest.approx(1.0, rel=1e-12)
    np.testing.assert_allclose(info["max_eig"], [-1.5, -5.5], rtol=1e-9)
    assert info["margin"] == 0.25 and type(info["margin"]) is float
    assert info["lmi"]["status"] == "optimal"


def test_lmi_certificate_is_normalised_and_its_figures_are_its_own():
    A_list = (np.array([[-1.0, 2.0], [0.0, -3.0]]), np.array([[-2.0, 0.0], [1.0, -1.0]]))
    ok, P, info = common_lyapunov_lmi(A_list, margin=0.1)  # a tuple is accepted
    assert ok
    lam = np.linalg.eigvalsh(P)
    assert lam[0] == pytest.approx(1.0, rel=1e-9)
    np.testing.assert_allclose(P, P.T, rtol=0, atol=0)
    assert info["kappa"] == pytest.approx(lam[-1] / lam[0], rel=1e-9)
    assert info["kappa"] > 1.0
    want = [float(np.max(np.linalg.eigvalsh(A.T @ P + P @ A + 0.2 * P))) for A in A_list]
    np.testing.assert_allclose(info["max_eig"], want, rtol=1e-9)
    assert max(want) < 0.0
    # a condition number just above kappa_max is refused, with both figures in the status
    kappa = info["kappa"]
    bad, P_bad, info_bad = common_lyapunov_lmi(A_list, margin=0.1, kappa_max=0.999 * kappa)
    assert not bad and P_bad is None
    assert info_bad["status"] == (
        f"infeasible (condition number {kappa:.3g} > {0.999 * kappa:g})")
    assert info_bad["kappa"] == pytest.approx(kappa, rel=1e-9)
    np.testing.assert_allclose(info_bad["max_eig"], want, rtol=1e-9)
    assert common_lyapunov_lmi(A_list, margin=0.1, kappa_max=1.001 * kappa)[0]
    assert common_lyapunov_lmi(A_list, margin=0.1, kappa_max=kappa)[0]  # κ = κmax: accepted


def test_lmi_infeasible_status_names_t_star_and_the_solvers_status():
    ok, P, info = common_lyapunov_lmi([np.array([[1.0]])], margin=0)
    assert not ok and P is None and type(info["margin"]) is float
    lmi = info["lmi"]
    assert lmi["t_opt"] >= 0.0
    assert info["status"] == f"infeasible (t* = {lmi['t_opt']:.3g} >= 0; {lmi['status']})"
    assert info["kappa"] is None and info["max_eig"] is None and info["margin"] == 0.0


@pytest.mark.parametrize("bad", [[], (), "abc", np.eye(2), None])
def test_lmi_a_list_message_word_for_word(bad):
    with pytest.raises(ParameterError) as err:
        common_lyapunov_lmi(bad)
    assert str(err.value) == f"A_list: received {bad!r}, allowed a non-empty list of matrices"


@pytest.mark.parametrize("kappa_max", [1.0, 0.5, np.inf, np.nan, -3.0])
def test_lmi_kappa_max_message_word_for_word(kappa_max):
    with pytest.raises(ParameterError) as err:
        common_lyapunov_lmi([np.array([[-1.0]])], kappa_max=kappa_max)
    assert str(err.value) == f"kappa_max: received {kappa_max}, allowed finite > 1"


def test_lmi_solver_is_handed_on():
    ok, P, info = common_lyapunov_lmi([np.array([[-1.0]])], solver="SCS")
    assert ok and info["lmi"]["solver"] == "SCS"
    np.testing.assert_allclose(P, [[1.0]], rtol=1e-12)
    with pytest.raises(ParameterError) as err:
        common_lyapunov_lmi([np.array([[-1.0]])], solver="MOSEK")
    assert str(err.value) == "solver: got 'MOSEK'; allowed: 'CLARABEL', 'SCS'"
