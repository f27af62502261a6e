"""What one step of ehas.solvers.qp_mpc reports, and what its fallback does, value by value.

Every expectation is computed here from the module docstring's rules (the counted fallback:
the last solved plan shifted, then the saturated LQR move clip(−K x0, −u_max, u_max), the
first move held within du_max of u_prev; the plan clipped to the force limit; a solve slower
than its budget, or with a non-finite solution, is a failure named by its reason), from a
clock read around the call, or from a rollout of the plan by scipy's matrix exponential
(test_qp_mpc_contract.py's second route).  The cases are those the other QP test files left
open (docs/testing/mutation.md, the step's survivors).
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from test_qp_mpc import OSQP, TIGHT, make
from test_qp_mpc_contract import _rollout

from ehas.solvers.qp_mpc import MPCSettings

X0 = np.array([0.01, 0.0, 0.2, 0.0])
X_BIG = np.array([0.0, 0.1, 0.0, 0.0])
"""A body velocity whose LQR move −K x is far beyond every force limit used here (checked)."""
Q0 = [0.0]


def test_a_budget_overrun_is_a_fallback_named_time_budget_exceeded():
    m = make(MPCSettings(time_budget=1e-9))  # no solve takes 1 ns
    sol = m.solve(X0, Q0)
    assert sol.used_fallback is True and sol.status == "time budget exceeded"
    assert m.fallback_reasons == {"time budget exceeded": 1}


@pytest.mark.parametrize("route", [{}, OSQP], ids=["daqp", "osqp"])
def test_a_fast_solve_within_its_budget_is_accepted_late_in_the_process(route):
    """The budget is compared with the solve's own duration, not with the CPU time the
    process (or thread) has used before it: after 0.2 s of work, a step of a few ms within
    a 50 ms budget is solved."""
    settings = dict(route, time_budget=0.05)
    m = make(MPCSettings(**settings))
    deadline = time.monotonic() + 5.0  # bounded: at most 5 s of busy work
    while time.thread_time() < 0.2 and time.monotonic() < deadline:
        sum(i * i for i in range(10_000))
    assert time.thread_time() >= 0.2
    for _ in range(3):
        sol = m.solve(X0, Q0)
        assert sol.status == "solved" and sol.used_fallback is False
    assert m.fallback_count == 0


def test_solve_time_is_the_wall_time_of_the_call_and_used_fallback_a_bool():
    """solve_time [s] lies between 0 and the wall time measured around the call; a solved
    step's used_fallback is the bool False (it is written to JSON as false, not null)."""
    m = make(MPCSettings())
    for kwargs in ({}, {"fail_status": "injected"}):
        t_before = time.perf_counter()
        sol = m.solve(X0, Q0, **kwargs)
        wall = time.perf_counter() - t_before
        assert 0.0 < sol.solve_time <= wall
        assert isinstance(sol.used_fallback, bool)
        assert sol.used_fallback is bool(kwargs)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_lqr_fallback_saturates_at_either_force_limit(sign):
    u_max = 500.0
    m = make(MPCSettings(), u_max=u_max)
    x = sign * X_BIG
    u_free = -m.lqr_gain @ x
    assert abs(u_free[0]) > 2 * u_max  # the saturation acts, on the side of the sign
    sol = m.solve(x, Q0, fail_status="injected")  # no plan yet: the LQR move
    np.testing.assert_array_equal(sol.u0, np.clip(u_free, -u_max, u_max))
    assert abs(sol.u0[0]) == u_max
    np.testing.assert_array_equal(sol.u_plan, np.tile(sol.u0, (m.N, 1)))


def test_no_rate_clip_on_a_fallback_first_move_after_construction():
    """The rate limit acts from the second move: a first step that fails applies the
    saturated LQR move itself, however far it is from 0."""
    m = make(MPCSettings(), u_max=800.0, du_max=50.0)
    sol = m.solve(X_BIG, Q0, fail_status="injected")
    expected = np.clip(-m.lqr_gain @ X_BIG, -800.0, 800.0)
    assert abs(expected[0]) == 800.0
    np.testing.assert_array_equal(sol.u0, expected)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_fallback_first_move_is_held_within_du_max_on_either_side(sign):
    du = 50.0
    m = make(MPCSettings(), u_max=800.0, du_max=du)
    x = sign * X_BIG
    u_lqr = np.clip(-m.lqr_gain @ x, -800.0, 800.0)
    u_prev = -0.5 * u_lqr  # the LQR move lies 1200 N beyond u_prev, on the sign's side
    sol = m.solve(x, Q0, u_prev=u_prev, fail_status="injected")
    np.testing.assert_allclose(sol.u0, u_prev + du * np.sign(u_lqr), rtol=0, atol=1e-9)


def test_shifted_plan_first_move_within_the_rate_limit_is_applied_unchanged():
    """u_prev equal to the shifted plan's first move P[1]: the rate clip leaves it as it
    is (P[1] exactly), although the next move P[2] differs from it."""
    du = 300.0
    m = make(MPCSettings(), u_max=800.0, du_max=du)
    good = m.solve(X_BIG, Q0, u_prev=[0.0])
    plan = good.u_plan
    assert good.status == "solved" and abs(plan[2, 0] - plan[1, 0]) > 1.0
    sol = m.solve(X_BIG, Q0, u_prev=plan[1], fail_status="injected")
    np.testing.assert_array_equal(sol.u0, plan[1])
    np.testing.assert_array_equal(sol.u_plan, np.vstack([plan[1:], plan[-1:]]))


def test_blocked_plan_at_its_iteration_cap_is_a_counted_fallback():
    """Move blocking (4 blocks over N = 20) with one iteration allowed: DAQP stops at its
    iteration limit, the step falls back to the saturated LQR move and counts it."""
    m = make(MPCSettings(input_blocks=(2, 4, 6, 8), max_iter=1), u_max=500.0)
    sol = m.solve(X_BIG, Q0)
    assert sol.used_fallback is True and sol.status == "iteration limit reached"
    assert m.fallback_reasons == {"iteration limit reached": 1}
    np.testing.assert_array_equal(sol.u0, np.clip(-m.lqr_gain @ X_BIG, -500.0, 500.0))


def test_a_non_finite_solution_is_a_counted_fallback_with_a_finite_move():
    """A state of 1e307 m overflows the QP's linear term (inf): DAQP returns a non-finite
    point with a positive exit flag; the step refuses it by name and applies the saturated
    LQR move (finite), never a NaN."""
    m = make(MPCSettings())
    x = np.array([1e307, 0.0, 0.0, 0.0])
    with np.errstate(over="ignore", invalid="ignore"):
        sol = m.solve(x, Q0)
    assert sol.used_fallback is True and sol.status == "non-finite solution"
    assert m.fallback_reasons == {"non-finite solution": 1}
    assert np.all(np.isfinite(sol.u_plan)) and np.all(np.abs(sol.u_plan) <= 3000.0)


@pytest.mark.parametrize("big", [1e150, 1e307])
def test_osqp_route_refuses_data_osqp_would_reject_as_a_counted_fallback(big, capfd):
    """A state of 1e150 m makes the soft rows' bounds pass OSQP's infinity (1e30) with
    lower above upper.  OSQP's update refuses such vectors without raising and keeps the
    previous step's data: the step once reported that old solution as "solved".  Now it
    is a failure by name; after a solved step the fallback shifts that step's plan
    (N − 1 shifts), and OSQP prints nothing."""
    m = make(MPCSettings(**OSQP))
    first = m.solve(X0, Q0)
    assert first.status == "solved"
    with np.errstate(over="ignore", invalid="ignore"):
        sol = m.solve(np.array([big, 0.0, 0.0, 0.0]), Q0)
    assert sol.used_fallback is True
    assert sol.status == "QP data rejected (non-finite or lower bound above upper)"
    assert m.fallback_reasons == {sol.status: 1}
    np.testing.assert_array_equal(sol.u_plan[:-1], first.u_plan[1:])
    np.testing.assert_array_equal(sol.u_plan[-1], first.u_plan[-1])
    assert "ERROR" not in capfd.readouterr().err
    # the controller recovers on the next sane state: OSQP's data are the new step's
    again = m.solve(X0, Q0)
    assert again.status == "solved"
    np.testing.assert_allclose(again.u0, first.u0, atol=1e-3)


def test_osqp_plan_is_clipped_to_the_force_limit_on_both_sides():
    """OSQP meets the input bounds only to its tolerance; the plan it reports lies inside
    [−u_max, u_max] exactly, with the limit reached on each side."""
    u_max = 500.0
    m = make(MPCSettings(**OSQP), u_max=u_max)
    reached = []
    for sign in (1.0, -1.0):
        m.reset()
        sol = m.solve(sign * X_BIG, Q0)
        assert sol.status == "solved"
        assert np.max(sol.u_plan) <= u_max and np.min(sol.u_plan) >= -u_max
        reached.append(float(np.max(np.abs(sol.u_plan))))
    assert min(reached) > u_max - 1.0  # the limit is active in both directions


def test_osqp_condensed_plan_states_are_the_rollout_of_its_plan():
    """The condensed OSQP route has no state variables: its x_plan is the plan rolled out
    from x0, equal to the matrix-exponential rollout to round-off (1e-9 of the scale)."""
    m = make(MPCSettings(form="condensed", **TIGHT), u_max=800.0, stroke=0.02)
    sol = m.solve(X0, [0.005])
    assert sol.status == "solved"
    road = np.tile([0.005], (m.N + 1, 1))
    xs = _rollout(X0, sol.u_plan, road, m.settings.dt)
    np.testing.assert_allclose(sol.x_plan, xs, rtol=0,
                               atol=1e-9 * (1 + float(np.max(np.abs(xs)))))
