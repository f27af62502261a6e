"""The counted fallback of the shipped DAQP route (ehas.solvers.qp_mpc), step by step.

The module docstring's rule, checked against plans computed here: a failed step applies the
last solved plan shifted by one step (its last move held) while one is left, then the
saturated LQR move clip(−K x0), and every failure is counted by its reason; a rate limit
then still holds on the first move.  The OSQP route's fallback is in test_qp_mpc.py.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_qp_mpc import make

from ehas.errors import ParameterError
from ehas.solvers.qp_mpc import MPCSettings

X0 = np.array([0.01, 0.0, 0.2, 0.0])
Q0 = [0.0]


def test_injected_failures_shift_the_last_plan_then_fall_back_to_saturated_lqr():
    m = make(MPCSettings(), u_max=500.0)
    good = m.solve(X0, Q0)
    assert good.status == "solved" and not good.used_fallback and m.fallback_count == 0
    N = m.N
    expected = good.u_plan.copy()
    for k in range(1, N):  # N − 1 shifts of the solved plan
        bad = m.solve(X0, Q0, fail_status="injected")
        expected = np.vstack([expected[1:], expected[-1:]])
        assert bad.used_fallback and bad.status == "injected"
        np.testing.assert_array_equal(bad.u_plan, expected)
        np.testing.assert_array_equal(bad.u0, good.u_plan[min(k, N - 1)])
        assert m.fallback_count == k
    # no plan left: the saturated LQR move, held over the horizon
    x_big = np.array([0.0, 0.05, 0.0, 0.0])
    u_lqr = np.clip(-m.lqr_gain @ x_big, -500.0, 500.0)
    assert abs((-m.lqr_gain @ x_big)[0]) > 500.0  # the saturation acts
    last = m.solve(x_big, Q0, fail_status="injected")
    np.testing.assert_array_equal(last.u0, u_lqr)
    np.testing.assert_array_equal(last.u_plan, np.tile(u_lqr, (N, 1)))
    assert m.fallback_count == N and m.fallback_reasons == {"injected": N}
    # a solved step restores the plan; the fallback then shifts the new one
    again = m.solve(X0, Q0)
    assert not again.used_fallback
    after = m.solve(X0, Q0, fail_status="injected")
    np.testing.assert_array_equal(after.u0, again.u_plan[1])
    assert m.fallback_count == N + 1


def test_fallback_first_move_keeps_the_rate_limit():
    du = 50.0
    m = make(MPCSettings(), u_max=800.0, du_max=du)
    m.solve(X0, Q0, u_prev=[0.0])
    x_big = np.array([0.0, 0.05, 0.0, 0.0])
    for _ in range(m.N):  # use up the plan: the LQR move, far beyond the rate limit
        sol = m.solve(x_big, Q0, u_prev=[100.0], fail_status="injected")
    assert abs(np.clip(-m.lqr_gain @ x_big, -800.0, 800.0)[0] - 100.0) > du
    assert sol.used_fallback
    assert abs(sol.u0[0] - 100.0) == pytest.approx(du, rel=1e-12)
    # the rest of the plan is the LQR move itself (the limit is on the first move only)
    np.testing.assert_allclose(sol.u_plan[1:], np.tile(
        np.clip(-m.lqr_gain @ x_big, -800.0, 800.0), (m.N - 1, 1)), rtol=1e-12)


def test_time_budget_and_iteration_cap_are_counted_failures():
    budget = make(MPCSettings(time_budget=1e-9))
    sol = budget.solve(X0, Q0)
    assert sol.used_fallback and budget.fallback_count == 1
    assert sum(budget.fallback_reasons.values()) == 1
    # no plan yet: the saturated LQR move
    np.testing.assert_allclose(sol.u0, np.clip(-budget.lqr_gain @ X0, -3000.0, 3000.0),
                               rtol=1e-12)
    free = make(MPCSettings())
    ref = free.solve(np.array([0.0, 0.05, 0.0, 0.0]), Q0)
    assert ref.iterations > 1
    capped = make(MPCSettings(max_iter=1))
    out = capped.solve(np.array([0.0, 0.05, 0.0, 0.0]), Q0)
    assert out.used_fallback and capped.fallback_count == 1
    assert capped.iterations_max >= 1 and free.iterations_max == ref.iterations


@pytest.mark.parametrize(("field", "kwargs"), [
    ("x0", dict(x0=[np.nan, 0.0, 0.0, 0.0])),
    ("q0", dict(q0=[np.inf])),
    ("u_prev", dict(u_prev=[np.nan])),
    ("u_prev", dict(u_prev=[1e4])),
])
def test_bad_step_inputs_are_refused_and_not_counted(field, kwargs):
    m = make(MPCSettings(), du_max=50.0)
    args = dict(x0=X0, q0=Q0) | kwargs
    with pytest.raises(ParameterError, match=field):
        m.solve(args.pop("x0"), args.pop("q0"), **args)
    assert m.fallback_count == 0 and m.fallback_reasons == {}
