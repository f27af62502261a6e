"""The figure of ``lyapunov.trajectory`` (issue #16) is the informative margin, min
(bound - V)/bound over t >= ln 2 / c1: the worst V/bound of a passing run sits at the first
samples, where V equals its bound by construction.  Checked here against the closed form of
a scalar loop (e+ = e + dt (d - K e), V = Q_L e^2 / 2, bound with c1 = K): a passing run, a
wrong c1 that must fail, and a close case."""

from __future__ import annotations

import dataclasses
import math

import casadi as ca
import numpy as np
import pytest

from ehas.design.lie import ControlAffineSystem
from ehas.design.lyapunov import (
    ROUNDOFF_RATIO,
    estimate_residual,
    lyapunov_bound,
    simulate_closed_loop,
    trajectory_check,
)
from ehas.design.rmpc import derive_rmpc

DT, T, Q0 = 1e-3, 0.5, 2.0
K = 1.5 / T  # Chen's (1, 0) gain [1/s]


def _loop(d: float, e0: float, duration: float):
    x, u, p = ca.SX.sym("x", 1), ca.SX.sym("u", 1), ca.SX.sym("p", 0)
    sys = ControlAffineSystem.from_dynamics(x, u, u, x, ca.SX(0, 1))
    plant = ca.Function("plant", [x, u, p], [u + d])
    law = derive_rmpc(sys, T)
    bound = lyapunov_bound(law, estimate_residual(law, plant, ([-1.0], [1.0]), n_fit=50,
                                                  n_check=50), Q0=Q0)
    return law, bound, simulate_closed_loop(law, plant, [e0], duration, dt=DT)


def _closed_form(d: float, e0: float, t: np.ndarray, c1: float, floor_factor: float = 1.0
                 ) -> float:
    a = d / K
    e = a + (e0 - a) * (1.0 - K * DT) ** np.rint(t / DT)
    floor = floor_factor * a ** 2
    b = floor + (e0 ** 2 - floor) * np.exp(-c1 * t) + ROUNDOFF_RATIO * max(e0 ** 2, floor)
    late = t >= math.log(2.0) / c1
    return float(np.min((b[late] - e[late] ** 2) / b[late]))


def test_passing_run_margin_is_the_closed_form_and_informative():
    # a tiny disturbance: V decays at 2K, the bound at K, so after t = ln2/K the bound is
    # at least twice V: the margin is 1 - exp(-K ln2/K) = 0.5 there, while the worst ratio
    # (at t = 1 ms, by construction) leaves a margin of only 0.3 %
    law, bound, traj = _loop(1e-4, 1.0, 3.0)
    res = trajectory_check(law, bound, traj)
    assert res.passed
    margin = res.figure
    assert margin == pytest.approx(_closed_form(1e-4, 1.0, traj.time, K), rel=1e-3)
    assert margin == pytest.approx(0.5, abs=0.01)  # sampled e: (1 - K dt)^2k vs exp(-2Kt)
    early = float(res.detail.split("before the window max V/bound = ")[1].split()[0])
    assert 1.0 - early < 0.01


def test_wrong_c1_fails_with_a_negative_margin():
    # c1 three times too large: the bound falls faster than V (which decays at 2K)
    law, bound, traj = _loop(0.03, 1.0, 2.0)
    fast = dataclasses.replace(bound, channels=tuple(
        dataclasses.replace(c, c1=3 * c.c1, c2=3 * c.c2) for c in bound.channels))
    res = trajectory_check(law, fast, traj)
    assert not res.passed
    assert res.figure < -1.0


def test_close_case_margin_is_small_and_positive():
    # the floor raised by 1 %: after the transient V sits at 1/1.01 of the bound
    law, bound, traj = _loop(0.3, 1.0, 6.0)
    chans = tuple(dataclasses.replace(c, c2=1.01 * c.c2) for c in bound.channels)
    res = trajectory_check(law, dataclasses.replace(bound, channels=chans, c2=1.01 * bound.c2),
                           traj)
    assert res.passed
    margin = res.figure
    assert margin == pytest.approx(_closed_form(0.3, 1.0, traj.time, K, 1.01), rel=1e-3)
    assert 0.0 < margin < 0.02
