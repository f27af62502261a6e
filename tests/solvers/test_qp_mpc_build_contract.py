"""The programs ehas.solvers.qp_mpc assembles (sparse and condensed), row by row, against
expectations written here from the module docstring: the first move's rate rows
|u_0 − u_prev| ≤ du_max are unit rows on u_0 with bounds u_prev ± du_max, and without a
previous command (the first step after construction or a reset) exactly those rows are free.
The cases are those the other QP test files left open (docs/testing/mutation.md,
``qp-mpc-build``).
"""

from __future__ import annotations

import numpy as np
import pytest
from quarter_car import KT, MS, MU, G, quarter_car
from test_cvx import CLARABEL_OPTS, L1, route_tolerance
from test_qp_mpc import OSQP, TIGHT, make

from ehas.solvers.cvx import CvxMPC
from ehas.solvers.qp_mpc import QPMPC, MPCConstraints, MPCSettings, MPCWeights

X0 = np.array([0.01, 0.0, 0.2, 0.0])
Q0 = [0.0]
DU = 50.0
U_PREV = 123.0
"""A previous command whose rate bounds U_PREV ± DU are not the force limits ±U_MAX."""
U_MAX = 800.0


def _first_move_rate_rows(data, n_u: int) -> np.ndarray:
    """Rows of A equal to the unit row on the first input u_0 with bounds U_PREV ± DU."""
    A = data.A.toarray()
    rows = []
    for i in range(A.shape[0]):
        unit = np.flatnonzero(A[i])
        if (unit.size == 1 and A[i, unit[0]] == 1.0 and np.isclose(data.l[i], U_PREV - DU)
                and np.isclose(data.u[i], U_PREV + DU)):
            rows.append((i, unit[0]))
    return np.array(rows)


@pytest.mark.parametrize("settings", [{}, dict(form="condensed", **OSQP),
                                      dict(form="sparse", max_iter=100_000, **OSQP)],
                         ids=["daqp", "osqp-condensed", "osqp-sparse"])
def test_without_a_previous_command_exactly_the_first_move_rate_rows_are_free(settings):
    m = make(MPCSettings(**settings), u_max=U_MAX, du_max=DU)
    given = m.qp_matrices(X0, Q0, u_prev=[U_PREV])
    rows = _first_move_rate_rows(given, m.nu)
    assert rows.shape[0] == m.nu  # one rate row per input of the first move
    free = m.qp_matrices(X0, Q0)  # after construction: no previous command
    changed = np.flatnonzero((free.l != given.l) | (free.u != given.u))
    np.testing.assert_array_equal(changed, rows[:, 0])
    assert np.all(free.l[changed] == -np.inf) and np.all(free.u[changed] == np.inf)
    np.testing.assert_array_equal(free.q, given.q)


@pytest.mark.parametrize("settings", [{}, dict(form="condensed", **OSQP),
                                      dict(form="sparse", max_iter=100_000, **OSQP)],
                         ids=["daqp", "osqp-condensed", "osqp-sparse"])
def test_first_move_after_construction_is_not_rate_limited_on_every_route(settings):
    x_big = np.array([0.0, 0.05, 0.0, 0.0])
    first = make(MPCSettings(**settings), u_max=U_MAX, du_max=DU).solve(x_big, Q0)
    assert first.status == "solved" and abs(first.u0[0]) > 4 * DU
    held = make(MPCSettings(**settings), u_max=U_MAX, du_max=DU).solve(x_big, Q0,
                                                                       u_prev=[0.0])
    assert abs(held.u0[0]) <= DU + 1e-3  # OSQP meets the bound to its tolerance


CROSS = 30.0
"""A cross weight between the body acceleration and the tyre deflection in Q_z (Q_z stays
positive definite: 1·1e4 > 30²), so the cost couples u_0 (through D_zu) with q_0 (through
D_zq): the term D_zuᵀ Q_z D_zq q_k that a diagonal Q_z with this car cancels."""


@pytest.mark.parametrize("form", ["daqp", "sparse"])
def test_a_cost_coupling_force_and_road_matches_the_cvxpy_twin(form):
    """The cvxpy twin (ehas.solvers.cvx: the same problem written as a cvxpy program and
    solved by Clarabel at 1e-10) against the route, with q_0 ≠ 0 and a previewed road whose
    q_0, q_1, … differ: the cross terms of u_0 with x_0 and with each q_k enter once, with
    their sign, at their own step.  Tolerance: test_cvx.py's route bound."""
    s = quarter_car()
    Qz = np.diag([1.0, 1.0e2, 1.0e4])
    Qz[0, 2] = Qz[2, 0] = CROSS
    W = MPCWeights(Qz, np.array([[1.0e-7]]), slack_l1=L1)
    cons = MPCConstraints(3000.0, None, s["C_c"], None, s["D_cq"], np.array([0.08, 1e5]))

    def build(route):
        st = MPCSettings(eps_abs=1e-7, eps_rel=1e-7, polish=True, max_iter=200000,
                         preview=True, time_budget=60.0, **route)
        return (s["A"], s["B"], s["E"], s["C_z"], s["D_zu"], s["D_zq"], W, cons, st)

    route = dict(solver="daqp") if form == "daqp" else dict(solver="osqp", form=form)
    m = QPMPC(*build(route))
    twin = CvxMPC(*build(route), solver_options=CLARABEL_OPTS)
    ref_m = QPMPC(*build(dict(solver="osqp", form="condensed")))
    x0 = np.array([0.01, -0.002, 0.1, -0.3])
    q = 0.02 * np.cos(np.linspace(0.0, 3.0, m.N + 1))[:, None] + 0.01  # q_0 = 0.03 m
    a = m.solve(x0, q[0], q_preview=q)
    b = twin.solve(x0, q[0], q_preview=q)
    r = ref_m.solve(x0, q[0], q_preview=q)
    assert a.status == "solved" and b.status == "optimal"
    tol = route_tolerance(form, ref_m, r, 3000.0)
    assert tol < 1.0
    np.testing.assert_allclose(a.u_plan, b.u_plan, rtol=0, atol=tol)


@pytest.mark.parametrize("settings", [{}, dict(form="sparse", **TIGHT),
                                      dict(form="condensed", **TIGHT)],
                         ids=["daqp", "osqp-sparse", "osqp-condensed"])
def test_slack_of_the_first_step_is_the_violation_of_the_measured_state(settings):
    """At step 0 the soft outputs c_0 = C_c x0 + D_cq q0 depend on the measurement alone
    (no input feedthrough here): their slack is max(|c_0| − c_max, 0), by hand.  A wheel
    3 cm up on a road 1 cm up: tyre load KT·(0.03 − 0.01) = 4800 N against (MS + MU)·G."""
    m = make(MPCSettings(**settings), u_max=800.0)
    x0 = np.array([0.03, 0.03, 0.0, 0.0])  # stroke 0, tyre deflection 2 cm
    sol = m.solve(x0, [0.01])
    assert sol.status == "solved"
    expected = np.array([0.0, KT * 0.02 - (MS + MU) * G])
    assert expected[1] > 600.0
    # OSQP's slacks are its variables (tolerance 1e-7 of c_max = 4120 N, with margin)
    np.testing.assert_allclose(sol.slack[0], expected, rtol=0, atol=1e-2)


def _one_soft_limit_with_feedthrough(route: dict):
    """A single soft output (nc = 1) with an input feedthrough: the stroke plus a
    compliance of 1e-5 m/N times the force, limited to 2 cm.  R = 1e-4 (not test_cvx.py's
    1e-7) gives every move curvature of its own: with 1e-7 the last move, which acts on
    nothing but its own soft row, is determined only to ~1e-2 N."""
    s = quarter_car()
    cons = MPCConstraints(800.0, None, s["C_c"][:1], np.array([[1e-5]]), s["D_cq"][:1],
                          np.array([0.02]))
    W = MPCWeights(np.diag([1.0, 1.0e2, 1.0e4]), np.array([[1.0e-4]]), slack_l1=L1)
    st = MPCSettings(eps_abs=1e-7, eps_rel=1e-7, polish=True, max_iter=200000,
                     time_budget=60.0, **route)
    return (s["A"], s["B"], s["E"], s["C_z"], s["D_zu"], s["D_zq"], W, cons, st)


@pytest.mark.parametrize("form", ["daqp", "condensed"])
def test_a_single_soft_limit_with_input_feedthrough_matches_the_cvxpy_twin(form):
    """Both forms derive from the sparse program.  (The OSQP-sparse route is left out:
    it differs from Clarabel by 0.03 N here, beyond the condensed QP's bound of
    test_cvx.py, which was derived for the condensed form only.)"""
    route = dict(solver="daqp") if form == "daqp" else dict(solver="osqp", form=form)
    m = QPMPC(*_one_soft_limit_with_feedthrough(route))
    twin = CvxMPC(*_one_soft_limit_with_feedthrough(route), solver_options=CLARABEL_OPTS)
    ref_m = QPMPC(*_one_soft_limit_with_feedthrough(dict(solver="osqp", form="condensed")))
    x0 = np.array([0.015, -0.004, 0.3, -0.2])
    a, b, r = m.solve(x0, [0.0]), twin.solve(x0, [0.0]), ref_m.solve(x0, [0.0])
    assert a.status == "solved" and b.status == "optimal"
    assert b.slack_max > 1e-3  # the soft limit is active
    tol = route_tolerance(form, ref_m, r, 800.0)
    assert tol < 1.0
    np.testing.assert_allclose(a.u_plan, b.u_plan, rtol=0, atol=tol)


def test_every_sparse_row_holds_at_most_one_slack():
    """The sparse QP (variables x_1..x_N, u_0..u_{N-1}, s_0..s_N): each soft row bounds
    one output at one step with its own slack, so no row of A has two slack columns."""
    m = QPMPC(*_one_soft_limit_with_feedthrough(dict(solver="osqp", form="sparse")))
    A = m.qp_matrices(np.zeros(4), [0.0]).A.toarray()
    n_s = (m.N + 1) * m.nc
    per_row = np.count_nonzero(A[:, -n_s:], axis=1)
    assert per_row.max() == 1 and np.count_nonzero(per_row) == 3 * n_s  # ±rows, s ≥ 0
