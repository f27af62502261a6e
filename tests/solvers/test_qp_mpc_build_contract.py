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
from quarter_car import quarter_car
from test_cvx import CLARABEL_OPTS, L1, route_tolerance
from test_qp_mpc import OSQP, make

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
