"""The shipped DAQP route of ehas.solvers.qp_mpc with its limits active, against a second
route built here: the hand-built quarter car (tests/solvers/quarter_car.py) discretised by
scipy's matrix exponential of the augmented matrix, the plan rolled out step by step, the
constrained outputs c = C_c x + D_cq q and their violations max(|c| − c_max, 0) computed from
that rollout.  The plan itself is compared with the OSQP route's (a different QP: every
slack a variable, every row kept) within OSQP's accuracy bound.
"""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest
import scipy.linalg as sla
from quarter_car import quarter_car
from test_qp_mpc import OSQP, TIGHT, make, u_tolerance

from ehas.errors import ParameterError
from ehas.solvers.qp_mpc import MPCSettings

LIMITS = dict(u_max=800.0, du_max=300.0, stroke=0.02)


def _second_route(dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    s = quarter_car()
    m = np.zeros((6, 6))
    m[:4, :4], m[:4, 4:5], m[:4, 5:6] = s["A"], s["B"], s["E"]
    phi = sla.expm(m * dt)  # [[Ad, Bd, Ed], [0, I, 0], [0, 0, I]]
    return phi[:4, :4], phi[:4, 4:5], phi[:4, 5:6]


def _rollout(x0: np.ndarray, u_plan: np.ndarray, road: np.ndarray, dt: float) -> np.ndarray:
    ad, bd, ed = _second_route(dt)
    xs = [x0]
    for k in range(u_plan.shape[0]):
        xs.append(ad @ xs[-1] + bd @ u_plan[k] + ed @ road[k])
    return np.array(xs)


def _violations(xs: np.ndarray, road: np.ndarray, stroke: float) -> np.ndarray:
    s = quarter_car()
    c_max = s["c_max"].copy()
    c_max[0] = stroke
    c = xs @ s["C_c"].T + road @ s["D_cq"].T  # no input feedthrough in c
    return np.maximum(np.abs(c) - c_max, 0.0), c_max


def test_daqp_plan_equals_osqp_and_reports_the_violations_of_its_rollout():
    daqp = make(MPCSettings(), **LIMITS)
    osqp = make(MPCSettings(form="condensed", **TIGHT), **LIMITS)
    rng = np.random.default_rng(7)
    n_soft = n_sat = 0
    for _ in range(5):
        x0 = rng.standard_normal(4) * np.array([0.02, 0.005, 0.4, 0.4])
        q0 = rng.standard_normal(1) * 0.01
        a = daqp.solve(x0, q0, u_prev=[0.0])
        b = osqp.solve(x0, q0, u_prev=[0.0])
        assert a.status == "solved" and not a.used_fallback
        # OSQP within its accuracy bound of the optimum; DAQP's active set is exact up to
        # 1e-6 of u_max (the module's measured 1e-5 N against Clarabel, with margin)
        tol = 2.0 * u_tolerance(osqp, b, 1e-7, 1e-7) + 1e-6 * LIMITS["u_max"]
        np.testing.assert_allclose(a.u_plan, b.u_plan, rtol=0, atol=tol)
        road = np.tile(q0, (daqp.N + 1, 1))
        xs = _rollout(x0, a.u_plan, road, daqp.settings.dt)
        # the two discretisations agree to round-off: 1e-9 of the state scale
        np.testing.assert_allclose(a.x_plan, xs, rtol=0,
                                   atol=1e-9 * (1 + float(np.max(np.abs(xs)))))
        viol, c_max = _violations(xs, road, LIMITS["stroke"])
        np.testing.assert_allclose(a.slack / c_max, viol / c_max, rtol=0, atol=1e-9)
        assert a.slack_max == pytest.approx(float(np.max(viol / c_max)), abs=1e-9)
        n_soft += int(np.max(viol[1:, 0]) > 1e-6)
        n_sat += int(np.any(np.abs(a.u_plan) > LIMITS["u_max"] - 1e-3))
        assert np.all(np.abs(np.diff(np.r_[[[0.0]], a.u_plan], axis=0)) <= 300.0 + 1e-6)
    assert n_soft > 0 and n_sat > 0  # the stroke and the force limits really were active


def test_daqp_preview_of_a_constant_road_equals_the_held_road():
    held = make(MPCSettings(), **LIMITS)
    prev = make(MPCSettings(preview=True), **LIMITS)
    x0 = np.array([0.01, 0.002, 0.1, -0.2])
    a = held.solve(x0, [0.015], u_prev=[0.0])
    b = prev.solve(x0, [0.015], q_preview=np.full((held.N + 1, 1), 0.015), u_prev=[0.0])
    np.testing.assert_allclose(a.u_plan, b.u_plan, rtol=0, atol=1e-6 * LIMITS["u_max"])
    # and a road that changes over the horizon gives another plan, the one of its rollout
    road = np.linspace(0.0, 0.03, held.N + 1)[:, None]
    c = prev.solve(x0, [0.0], q_preview=road, u_prev=[0.0])
    assert np.max(np.abs(c.u_plan - a.u_plan)) > 1.0
    np.testing.assert_allclose(c.x_plan, _rollout(x0, c.u_plan, road, prev.settings.dt),
                               rtol=0, atol=1e-9)


@pytest.mark.parametrize("q0", [0.0, 0.012])
def test_fallback_plan_reports_the_violations_of_its_own_rollout(q0: float):
    m = make(MPCSettings(max_iter=1, warm_start=False, **OSQP), u_max=500.0, stroke=0.02)
    x0 = np.array([0.03, 0.0, 0.3, 0.0])  # stroke 3 cm > 2 cm: violated from k = 0
    sol = m.solve(x0, [q0])
    assert sol.used_fallback
    road = np.full((m.N + 1, 1), q0)
    xs = _rollout(x0, sol.u_plan, road, m.settings.dt)
    np.testing.assert_allclose(sol.x_plan, xs, rtol=0, atol=1e-9)
    viol, c_max = _violations(xs, road, 0.02)
    np.testing.assert_allclose(sol.slack / c_max, viol / c_max, rtol=0, atol=1e-12)
    assert viol[0, 0] == pytest.approx(0.01, rel=1e-9)  # 3 cm against 2 cm at k = 0
    assert sol.slack_max == pytest.approx(float(np.max(viol / c_max)), rel=1e-12)


def test_daqp_routes_qp_matrices_are_the_qp_it_solves():
    """qp_matrices() of the DAQP route (the reduced QP with its slacks made explicit),
    solved here by Clarabel at 1e-12, has DAQP's plan as its minimiser: 1e-6 of u_max
    (DAQP's exact active set; the last input carries little curvature, so a looser solve
    moves it by ~0.4 N)."""
    m = make(MPCSettings(), **LIMITS)
    x0 = np.array([0.025, -0.004, 0.5, -0.3])
    sol = m.solve(x0, [0.004], u_prev=[0.0])
    d = m.qp_matrices()
    P, A = d.P.toarray(), d.A.toarray()
    n_u = m.N * m.nu
    assert P.shape[0] == A.shape[1] > n_u  # inputs and the kept slacks
    w = cp.Variable(P.shape[0])
    lo, up = np.isfinite(d.l), np.isfinite(d.u)
    cons = [A[lo] @ w >= d.l[lo], A[up] @ w <= d.u[up]]
    prob = cp.Problem(cp.Minimize(0.5 * cp.quad_form(w, cp.psd_wrap(P)) + d.q @ w), cons)
    prob.solve(solver="CLARABEL", tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
    assert prob.status == "optimal"
    np.testing.assert_allclose(w.value[:n_u], sol.u_plan.ravel(), rtol=0,
                               atol=1e-6 * LIMITS["u_max"])
    assert np.max(np.abs(sol.u_plan)) > LIMITS["u_max"] - 1e-3  # the box is active
    # the same QP from explicit step arguments
    e = m.qp_matrices(x0, [0.004], u_prev=[0.0])
    np.testing.assert_array_equal(e.q, d.q)
    np.testing.assert_array_equal(e.l, d.l)
    np.testing.assert_array_equal(e.u, d.u)


def test_a_qp_without_soft_limits_has_no_slacks():
    m = make(MPCSettings(), soft=False)
    sol = m.solve(np.array([0.01, 0.0, 0.1, 0.0]), [0.0])
    assert sol.slack.shape == (m.N + 1, 0) and sol.slack_max == 0.0
    with pytest.raises(ParameterError, match="^q0: received None with x0; give both or "
                                             "neither$"):
        m.qp_matrices(np.zeros(4))
