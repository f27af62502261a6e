"""The full-car QP-MPC against the discrete LQR of its own weights (issue #17, item 3).

Independent routes, written here from the linear car and scipy only:

* the zero-order-hold model by ``scipy.linalg.expm`` of the augmented matrix;
* the terminal weight and gain by ``scipy.linalg.solve_discrete_are`` (with the cross term);
* the held-road feedforward by dynamic programming (a backward recursion of the value
  function's linear term over the horizon), not by condensing;
* the stationary cost by the discrete Lyapunov equation of the closed loop driven by the
  ISO 8608 road's own process noise (the Ornstein–Uhlenbeck filter of
  :func:`ehas.models.road.ou_coefficients`, sampled exactly at the MPC step, the rear
  wheels on a delay line of the front track).
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla

from ehas.design.fullcar.mpc import DAQP_MAX_ITER, MPC_RIDE_WEIGHTS, build_qp_mpc
from ehas.models.params import load_preset
from ehas.models.road import ISO8608_CLASSES, Iso8608Road, ou_coefficients
from ehas.models.vehicle import FullCar
from ehas.solvers.qp_mpc import MPCSettings

SPEED = 20.0  # m/s, ISO-C at 72 km/h as compare runs it
DURATION = 30.0  # s of the closed-loop run (6000 MPC steps, ~5 s)
STEP = 0.005  # s, the MPC step
WARMUP = 2.0  # s left out of the average: the start from rest decays (slowest mode ~1 s)


@pytest.fixture(scope="module")
def params():
    return load_preset("alleyne-hedrick")


@pytest.fixture(scope="module")
def mpc(params):
    """``qp-mpc@ideal``'s QP-MPC (ideal actuators, the shipped weights, DAQP), with the time
    budget out of the way: on the shared machine a preempted solve's CPU clock can pass
    the 2.5 ms budget, and the fallback is not what these tests check."""
    return build_qp_mpc(params, settings=MPCSettings(max_iter=DAQP_MAX_ITER, time_budget=10.0))


def _independent_lqr(params, dt: float):
    """(Ad, Bd, Ed, K, P, weights) from the linear car and scipy alone."""
    car = FullCar(params.vehicle)
    lin = car.linear()
    cz, dzu, dzq = car.linear_performance()
    w = MPC_RIDE_WEIGHTS
    assert w.stroke_rate is None  # the shipped weights: a wheel-velocity output only
    # the wheel velocities are the body states 10..13 (BODY_STATE_NAMES), typed here
    wheel = np.zeros((4, 14))
    wheel[:, 10:14] = np.eye(4)
    cz = np.vstack([cz, wheel])
    dzu, dzq = np.vstack([dzu, np.zeros((4, 4))]), np.vstack([dzq, np.zeros((4, 4))])
    qz = np.diag(np.concatenate([w.vector(), np.full(4, 1.0 / w.wheel_velocity**2)]))
    n = 14
    big = np.zeros((n + 8, n + 8))
    big[:n, :n], big[:n, n:n + 4], big[:n, n + 4:] = lin.A, lin.B, lin.E
    e = sla.expm(big * dt)
    ad, bd, ed = e[:n, :n], e[:n, n:n + 4], e[:n, n + 4:]
    qx = cz.T @ qz @ cz
    ru = dzu.T @ qz @ dzu + 1e-12 * np.eye(4)
    s = cz.T @ qz @ dzu
    p = sla.solve_discrete_are(ad, bd, qx, ru, s=s)
    k = np.linalg.solve(ru + bd.T @ p @ bd, bd.T @ p @ ad + s.T)
    return ad, bd, ed, k, p, (cz, dzu, dzq, qz, qx, ru, s)


def _held_road_feedforward(ad, bd, ed, k, p, w, horizon: int) -> np.ndarray:
    """L of the first move u_0 = −K x − L q for a road held at q over the horizon.

    Dynamic programming: V_k(x) = xᵀP x + 2 xᵀ p_k q + c with P the DARE solution at every
    stage (the terminal weight is its fixed point) and p_N = 0;
    L_k = (R_u + BᵀPB)⁻¹ (N + Bᵀ(P E + p_{k+1})),
    p_k = M + Aᵀ(P E + p_{k+1}) − (S + AᵀP B) L_k, with M = C_zᵀQ_z D_zq, N = D_zuᵀQ_z D_zq.
    """
    cz, dzu, dzq, qz, _, ru, s = w
    m, nn = cz.T @ qz @ dzq, dzu.T @ qz @ dzq
    h = ru + bd.T @ p @ bd
    lin = np.zeros((ad.shape[0], 4))
    gain = None
    for _ in range(horizon):
        gain = np.linalg.solve(h, nn + bd.T @ (p @ ed + lin))
        lin = m + ad.T @ (p @ ed + lin) - (s + ad.T @ p @ bd) @ gain
    return gain


def test_unconstrained_first_move_is_the_discrete_lqr_of_the_same_weights(params, mpc):
    """Small states and roads (no bound, no soft limit active): the DAQP first move equals
    −K x − L q with K of scipy's DARE and L of the dynamic programme above.  Tolerance
    1e-6 of the move's size: DAQP ends on the exact (here empty) active set, so the
    difference is the linear algebra's rounding (measured ~1e-10)."""
    ad, bd, ed, k, p, w = _independent_lqr(params, mpc.settings.dt)
    np.testing.assert_allclose(mpc.Ad, ad, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(mpc.terminal_weight, p, rtol=1e-6, atol=1e-9 * np.abs(p).max())
    ell = _held_road_feedforward(ad, bd, ed, k, p, w, mpc.N)
    rng = np.random.default_rng(3)
    scale = np.r_[np.full(7, 1e-3), np.full(7, 1e-2)]  # 1 mm, 1 cm/s: far from the limits
    for road in (False, True):
        mpc.reset()
        for _ in range(5):
            x = scale * rng.standard_normal(14)
            q = 1e-3 * rng.standard_normal(4) if road else np.zeros(4)
            sol = mpc.solve(x, q)
            assert sol.slack_max == 0.0 and np.all(np.abs(sol.u0) < mpc.u_max)
            want = -k @ x - ell @ q
            assert np.max(np.abs(sol.u0 - want)) <= 1e-6 * np.max(np.abs(want)), road


def _road_model(params, dt: float):
    """(A_r, W_r, C_q): the road state [front L, front R, delay line of the front track]
    sampled at dt, its noise covariance, and the map to the four wheel heights."""
    a, b = ou_coefficients(ISO8608_CLASSES["C"], SPEED)
    phi = np.exp(-a * dt)
    var_d = b * b / (2 * a) * -np.expm1(-2 * a * dt)
    delay = int(round(params.vehicle.wheelbase / (SPEED * dt)))
    n = 2 + 2 * delay
    ar = np.zeros((n, n))
    ar[:2, :2] = phi * np.eye(2)
    for j in range(delay):  # slot j holds the front track j + 1 steps ago
        ar[2 + 2 * j:4 + 2 * j, 2 * j:2 * j + 2] = np.eye(2)
    wr = np.zeros((n, n))
    wr[:2, :2] = var_d * np.eye(2)
    cq = np.zeros((4, n))
    cq[:2, :2] = np.eye(2)
    cq[2:, n - 2:] = np.eye(2)  # rear = front `delay` steps ago
    return ar, wr, cq


def _stationary_cost(ad, bd, ed, k, ell, w, road) -> tuple[float, float]:
    """E[zᵀQ_z z] of u = −Kx − Lq on the road process (discrete Lyapunov equation), and the
    standard deviation of its average over the run's n steps (the run's own sampling
    error): with ξ = [x; road] Gaussian and stationary, z = C_ξ ξ, G = C_ξᵀQ_z C_ξ,
    Var = (1/n) [c_0 + 2 Σ_l (1 − l/n) c_l], c_l = 2 tr(G AˡΣ G (AˡΣ)ᵀ)."""
    cz, dzu, dzq, qz, *_ = w
    ar, wr, cq = road
    nx, nr = ad.shape[0], ar.shape[0]
    big = np.block([[ad - bd @ k, (ed - bd @ ell) @ cq], [np.zeros((nr, nx)), ar]])
    noise = sla.block_diag(np.zeros((nx, nx)), wr)
    sigma = sla.solve_discrete_lyapunov(big, noise)
    cxi = np.hstack([cz - dzu @ k, (dzq - dzu @ ell) @ cq])
    g = cxi.T @ qz @ cxi
    n = int(round((DURATION - WARMUP) / STEP))
    cov = sigma.copy()
    c0 = 2.0 * float(np.sum((g @ cov) * (g @ cov).T))
    total = c0
    for lag in range(1, n):
        cov = big @ cov
        c_l = 2.0 * float(np.sum((g @ cov) * (g @ cov.T).T))
        total += 2.0 * (1.0 - lag / n) * c_l
        if abs(c_l) < 1e-10 * c0:
            break
    return float(np.trace(g @ sigma)), float(np.sqrt(total / n))


def test_iso_c_average_stage_cost_approaches_the_exact_stationary_cost(params, mpc):
    """ISO-C at 72 km/h (30 s, seed 0), the ideal-actuator QP-MPC closing the loop on its
    own design model.  Two checks:

    * on the same road, its average stage cost zᵀQ_z z equals that of the independent
      linear law u = −Kx − Lq to 1 % relative: the difference is the soft limits' (active
      on a few percent of the steps), measured +0.24 % with the shipped weights;
    * that average equals the exact stationary cost of the law (discrete Lyapunov, module
      docstring) within 4 standard deviations of the run's own sampling error, computed
      from the same Lyapunov solution and the loop's autocovariance (σ ≈ 5 % of the cost
      at 28 s; a 4σ miss has odds 6e-5).

    Measured mutations (exact costs, shipped weights): without the feedforward L the
    law's cost is 1.06 of the exact one (6× the first check's tolerance); the gain of a
    halved terminal weight gives 1.72 (the second check fails); a halved road intensity
    gives 0.50."""
    dt = mpc.settings.dt
    ad, bd, ed, k, p, w = _independent_lqr(params, dt)
    ell = _held_road_feedforward(ad, bd, ed, k, p, w, mpc.N)
    exact, sd = _stationary_cost(ad, bd, ed, k, ell, w, _road_model(params, dt))
    road = Iso8608Road("C", SPEED, DURATION, seed=0).generate(dt, params.vehicle.wheelbase)
    cz, dzu, dzq, qz, *_ = w
    mpc.reset()
    x, x_law = np.zeros(14), np.zeros(14)
    n = road.time.size - 1
    cost, cost_law = np.empty(n), np.empty(n)
    for i, q in enumerate(road.heights[:-1]):
        u = mpc.solve(x, q).u0
        z = cz @ x + dzu @ u + dzq @ q
        cost[i] = z @ qz @ z
        x = ad @ x + bd @ u + ed @ q
        u_law = -k @ x_law - ell @ q
        z = cz @ x_law + dzu @ u_law + dzq @ q
        cost_law[i] = z @ qz @ z
        x_law = ad @ x_law + bd @ u_law + ed @ q
    assert mpc.fallback_count == 0
    start = int(round(WARMUP / dt))
    average, average_law = float(np.mean(cost[start:])), float(np.mean(cost_law[start:]))
    assert average == pytest.approx(average_law, rel=1e-2)
    assert abs(average - exact) <= 4.0 * sd, (average, exact, sd)
