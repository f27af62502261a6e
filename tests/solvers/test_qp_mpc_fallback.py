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


# -- the step's inputs: each refusal names its argument first, with what is allowed -------

def _refusal(m, *args, **kwargs) -> str:
    with pytest.raises(ParameterError) as info:
        m.solve(*args, **kwargs)
    return str(info.value)


def test_step_refusals_name_the_argument_and_the_allowed_shape():
    m = make(MPCSettings(), du_max=50.0)  # the quarter car: nx 4, nq 1, nu 1, N 20
    assert _refusal(m, [np.nan, 0, 0, 0], Q0).startswith("x0: received [nan")
    assert _refusal(m, X0, [np.inf]).startswith("q0: received [inf]")
    assert _refusal(m, [0, 0, 0], Q0) == "x0: received length 3, expected 4"
    assert _refusal(m, X0, [0.0, 0.0]) == "q0: received length 2, expected 1"
    assert _refusal(m, X0, Q0, u_prev=[0.0, 0.0]) == "u_prev: received length 2, expected 1"
    assert _refusal(m, X0, Q0, u_prev=[np.nan]).startswith("u_prev: received [nan]")
    assert _refusal(m, X0, Q0, q_preview=np.zeros((m.N + 1, 1))) == (
        "q_preview: received a road preview, but MPCSettings.preview=False (the road is "
        "held at q0); set preview=True to use it")
    p = make(MPCSettings(preview=True))
    assert _refusal(p, X0, Q0) == ("q_preview: received None, but MPCSettings.preview=True "
                                   "needs (N+1, nq) road")
    assert _refusal(p, X0, Q0, q_preview=np.zeros((3, 1))) == (
        "q_preview: received shape (3, 1), need finite (21, 1)")
    assert _refusal(p, X0, Q0, q_preview=np.full((p.N + 1, 1), np.nan)) == (
        "q_preview: received shape (21, 1), need finite (21, 1)")
    assert m.fallback_count == 0 and p.fallback_count == 0


def test_previous_command_is_held_to_the_force_limit_up_to_round_off():
    u_max = 3000.0  # the tolerance is 1e-9 u_max + 1e-12 = 3.000000001e-6 N
    m = make(MPCSettings(), du_max=50.0)
    for u in (u_max, u_max + 2e-6, -u_max - 2e-6):  # at the limit and within round-off
        sol = m.solve(X0, Q0, u_prev=[u])
        assert not sol.used_fallback
        # the rate limit acts around the clipped command: |u0 − clip(u)| <= du_max
        assert abs(sol.u0[0] - np.clip(u, -u_max, u_max)) <= 50.0 + 1e-6
        assert abs(sol.u0[0]) <= u_max
    assert _refusal(m, X0, Q0, u_prev=[u_max + 0.5]).startswith("u_prev: received [3000.5]")
    assert "allowed |u_prev| <= u_max = [3000.]" in _refusal(m, X0, Q0, u_prev=[-u_max - 0.5])


def test_no_rate_limit_on_the_first_move_after_construction():
    """The module's rule: the rate limit acts from the second move (or with u_prev)."""
    x_big = np.array([0.0, 0.05, 0.0, 0.0])
    limited = make(MPCSettings(), du_max=50.0)
    first = limited.solve(x_big, Q0)
    assert abs(first.u0[0]) > 10 * 50.0  # far beyond du_max from 0: no limit acted
    # the same first step with u_prev = 0 given is held to du_max
    held = make(MPCSettings(), du_max=50.0).solve(x_big, Q0, u_prev=[0.0])
    assert abs(held.u0[0]) <= 50.0 + 1e-6
    second = limited.solve(x_big, Q0)
    assert abs(second.u0[0] - first.u0[0]) <= 50.0 + 1e-6
