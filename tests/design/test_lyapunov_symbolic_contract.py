"""Contract of the symbolic half of ehas.design.lyapunov: the closed-loop run
(``simulate_closed_loop``), the plant's checks, the CasADi pieces of the residual and its
sample (``estimate_residual``), the law's block and the linearised loop.

Every expectation is independent of the code under test: classical RK4 of an affine scalar
ODE written out by hand, residuals of scalar and two-state loops in closed form, the
documented ``default_rng(seed)`` / ``default_rng(seed + 1)`` draws, least squares by
``numpy.linalg.lstsq`` on a basis written out, loops linearised by hand.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from scipy.linalg import solve_continuous_lyapunov

from ehas.design.fuzzy import FuzzySettings, build_robust_law
from ehas.design.lie import ControlAffineSystem
from ehas.design.lyapunov import (
    closed_loop_matrix,
    estimate_residual,
    sampled_data_analysis,
    simulate_closed_loop,
)
from ehas.design.rmpc import chen_gains, derive_rmpc
from ehas.errors import DesignError, ParameterError, SimulationError
from ehas.solvers.plant import CasadiPlant

P0 = ca.SX.sym("p", 0)
DT = 1e-3  # controller sample time [s]
K = 3.0  # Chen's (1, 0) gain 1.5 / T at T = 0.5 s [1/s]


def _scalar_plant(expr):
    """Model ẋ = u; plant ẋ = u + expr(x)."""
    x = ca.SX.sym("x", 1)
    u = ca.SX.sym("u", 1)
    sys = ControlAffineSystem.from_dynamics(x, u, u, x, ca.SX(0, 1))
    return derive_rmpc(sys, 0.5), ca.Function("plant", [x, u, P0], [u + expr(x)])


def _scalar_with_two_roads():
    """Model ẋ = u with two exogenous inputs the model ignores; plant ẋ = u + p0 x + p1."""
    x = ca.SX.sym("x", 1)
    u = ca.SX.sym("u", 1)
    p = ca.SX.sym("p", 2)
    law = derive_rmpc(ControlAffineSystem.from_dynamics(x, u, u, x, p), 0.5)
    return law, ca.Function("plant", [x, u, p], [u + p[0] * x + p[1]])


def _rk4_affine(x: float, lam: float, c: float, h: float, n: int) -> float:
    """n classical RK4 steps of ẋ = lam x + c (c constant), written out stage by stage."""
    for _ in range(n):
        k1 = lam * x + c
        k2 = lam * (x + 0.5 * h * k1) + c
        k3 = lam * (x + 0.5 * h * k2) + c
        k4 = lam * (x + h * k3) + c
        x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


# --------------------------------------------------------------------------------------------
# The closed-loop run
# --------------------------------------------------------------------------------------------


def test_default_substeps_are_four_rk4_steps_per_sample() -> None:
    """ẋ = u - 250 x with u = -K x_k held over dt = 8 ms: four RK4 steps of h = 2 ms per
    sample (λh = -0.5, where four and five steps differ by ~1e-4 relative)."""
    law, plant = _scalar_plant(lambda x: -250.0 * x)
    dt, x0 = 8e-3, 0.3
    traj = simulate_closed_loop(law, plant, [x0], 3 * dt, dt=dt)
    want, five = [x0], [x0]
    for _ in range(2):
        want.append(_rk4_affine(want[-1], -250.0, -K * want[-1], dt / 4, 4))
        five.append(_rk4_affine(five[-1], -250.0, -K * five[-1], dt / 5, 5))
    assert abs(five[2] - want[2]) > 1e-6 * abs(want[2])  # the test tells 4 from 5 apart
    # 1e-12: the same arithmetic as the simulator's RK4 up to the order of the sums
    np.testing.assert_allclose(traj.states[:, 0], want, rtol=1e-12)
    np.testing.assert_allclose(traj.inputs[:, 0], -K * np.array(want), rtol=1e-12)


def test_robust_law_dt_is_matched_to_one_part_in_1e12() -> None:
    law, plant = _scalar_plant(lambda x: 0 * x)
    robust = build_robust_law(law, FuzzySettings(input_ranges=((-1.0, 1.0),), n_sets=3),
                              dt=DT)
    # 1e-10 relative is 1e-13 s off: more than 1e-12 dt (1e-15 s), refused
    dt = DT * (1 + 1e-10)
    with pytest.raises(ParameterError) as exc:
        simulate_closed_loop(robust, plant, [0.1], 0.01, dt=dt)
    assert str(exc.value) == f"dt: got {dt!r}; allowed: the robust law's own dt = 0.001"


def test_a_run_of_exactly_one_sample() -> None:
    law, plant = _scalar_plant(lambda x: 0 * x)
    traj = simulate_closed_loop(law, plant, [0.2], DT, dt=DT)
    np.testing.assert_array_equal(traj.time, [0.0])
    np.testing.assert_array_equal(traj.states, [[0.2]])
    np.testing.assert_allclose(traj.inputs[:, 0], [-K * 0.2], rtol=1e-12)


def test_p_given_as_a_column_or_as_integers_is_the_flat_float_p() -> None:
    law, plant = _scalar_with_two_roads()
    # ẋ = u + p0 x + p1 with u = -K x_k held: the sample after x0 = 0 is set by p1 alone
    flat = simulate_closed_loop(law, plant, [0.0], 0.002, dt=DT, p=[1.0, 2.0])
    col = simulate_closed_loop(law, plant, [0.0], 0.002, dt=DT, p=[[1.0], [2.0]])
    ints = simulate_closed_loop(law, plant, [0.0], 0.002, dt=DT, p=[1, 2])
    for traj in (flat, col, ints):
        assert traj.p.shape == (2,) and traj.p.dtype == np.float64
        np.testing.assert_array_equal(traj.p, [1.0, 2.0])
        # x(dt) = (e^{dt} - 1) p1 from x = 0 with u = 0 over the first sample (p0 = 1);
        # RK4 of a linear ODE over a millisecond: 1e-12 relative
        assert traj.states[1, 0] == pytest.approx(math.expm1(DT) * 2.0, rel=1e-12)
    np.testing.assert_array_equal(col.states, flat.states)


def test_an_odeplant_keeps_its_own_runaway_check() -> None:
    """An ODEPlant (a displacement in m) is simulated as it is: its state beyond the
    simulator's runaway limit (1 m) stops the run, where the plain function would not."""
    law, f = _scalar_plant(lambda x: 10.0 * x)  # ẋ = (10 - K) x: unstable
    plant = CasadiPlant("heave", f, ("z",), ("m",))
    assert plant.runaway_indices == (0,)
    with pytest.raises(SimulationError, match=r"z \(state index 0\) = .* exceeds the runaway "
                                              r"limit 1 "):
        simulate_closed_loop(law, plant, [0.5], 0.5, dt=DT)
    traj = simulate_closed_loop(law, f, [0.5], 0.5, dt=DT)  # the function: no runaway check
    assert traj.states[-1, 0] > 1.0


def test_a_road_longer_than_the_run_is_cut_at_the_run_duration_and_sampled() -> None:
    """The run lasts ``duration``, not the road's own duration: a ramp road p = 1 + t of 1 s
    under a 2 ms run gives two samples; p is the road at t = 0, the road samples are the
    ramp at the ticks."""
    x = ca.SX.sym("x", 1)
    u = ca.SX.sym("u", 1)
    p = ca.SX.sym("p", 1)
    law = derive_rmpc(ControlAffineSystem.from_dynamics(x, u, u, x, p), 0.5)
    plant = ca.Function("plant", [x, u, p], [u + p])

    class Ramp:
        duration = 1.0

        def at(self, t):
            return 1.0 + np.asarray(t, float).reshape(-1, 1)

    traj = simulate_closed_loop(law, plant, [0.0], 0.002, dt=DT, road=Ramp())
    np.testing.assert_allclose(traj.time, [0.0, DT], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(traj.p, [1.0])
    # 1e-12: the tick times are sums of the plant step
    np.testing.assert_allclose(traj.road_samples(), [[1.0], [1.0 + DT]], rtol=1e-12)
    # ẋ = u + 1 + t from x = 0, u = 0 over the first sample: x(dt) = dt + dt²/2 (the road
    # held at the plant-step midpoints integrates a ramp exactly)
    assert traj.states[1, 0] == pytest.approx(DT + DT**2 / 2, rel=1e-12)


def test_a_run_that_blows_up_names_the_law_block_and_the_state() -> None:
    """ẋ = u + x³ from x = 5 escapes in finite time (about 1/(2·25) s): the simulator stops
    at the first non-finite state and names the controller block "law" and the state x0,
    for the nominal law and for the robust one."""
    law, plant = _scalar_plant(lambda x: x**3)
    robust = build_robust_law(law, FuzzySettings(input_ranges=((-1.0, 1.0),), n_sets=3),
                              dt=DT)
    for which in (law, robust):
        with pytest.raises(SimulationError) as exc:
            simulate_closed_loop(which, plant, [5.0], 0.2, dt=DT)
        text = str(exc.value)
        assert text.startswith("simulation of controller 'law' stopped at t = ")
        assert "non-finite value: x0 (state index 0) became" in text


# --------------------------------------------------------------------------------------------
# The residual's pieces and its sample
# --------------------------------------------------------------------------------------------


def test_residual_of_a_loop_with_two_exogenous_inputs_by_hand() -> None:
    """Model ẋ = u, plant ẋ = u + p0 x + p1, law u = -K x: P = ẋ + K x = p0 x + p1 at every
    point [x, p0, p1] of the box; the check sample is the documented default_rng(seed + 1)
    draw."""
    law, plant = _scalar_with_two_roads()
    lo, hi = np.array([-1.0, 0.0, -2.0]), np.array([1.0, 1.0, 2.0])
    res = estimate_residual(law, plant, (lo, hi), n_fit=4, n_check=9, seed=3)
    pts = lo + (hi - lo) * np.random.default_rng(4).random((9, 3))
    want = np.max(np.abs(pts[:, 1] * pts[:, 0] + pts[:, 2]))
    # 1e-12: a product and a sum per point
    assert res.residual_max[0] == pytest.approx(want, rel=1e-12)
    assert res.eps_bar[0] == pytest.approx(want, rel=1e-12)


def test_residual_of_the_third_of_three_channels_reads_its_own_error_states() -> None:
    """Channels ρ = (2, 1, 1) on x = [x0, x1, x2, x3] (ẍ0 = u0, ẋ2 = u1, ẋ3 = u2); the plant
    adds x3² to the third: P = (0, 0, x3²) and the third channel's δ block is empty."""
    x = ca.SX.sym("x", 4)
    u = ca.SX.sym("u", 3)
    f = ca.vertcat(x[1], u[0], u[1], u[2])
    sys = ControlAffineSystem.from_dynamics(x, u, f, ca.vertcat(x[0], x[2], x[3]), ca.SX(0, 1))
    law = derive_rmpc(sys, 0.5)
    plant = ca.Function("plant", [x, u, P0], [ca.vertcat(x[1], u[0], u[1], u[2] + x[3] ** 2)])
    lo, hi = np.array([-1.0, -1.0, -1.0, -0.5]), np.array([1.0, 1.0, 1.0, 1.5])
    res = estimate_residual(law, plant, (lo, hi), n_fit=3, n_check=11, seed=5)
    pts = lo + (hi - lo) * np.random.default_rng(6).random((11, 4))
    # 1e-12: one square per point; the two exact channels cancel to round-off (1e-14)
    np.testing.assert_allclose(res.residual_max, [0.0, 0.0, np.max(pts[:, 3] ** 2)],
                               rtol=1e-12, atol=1e-13)
    np.testing.assert_array_equal(res.delta_bar, [0.0, 0.0, 0.0])


def test_defaults_are_two_thousand_points_each_from_seed_zero() -> None:
    law, plant = _scalar_plant(lambda x: x * x)
    res = estimate_residual(law, plant, ([-1.0], [1.0]))
    assert (res.n_fit, res.n_check, res.seed) == (2000, 2000, 0)
    # P = x² over the documented check draw: 2000 points of default_rng(0 + 1)
    xs = -1.0 + 2.0 * np.random.default_rng(1).random((2000, 1))
    assert res.residual_max[0] == pytest.approx(float(np.max(xs**2)), rel=1e-12)


def test_delta_of_a_robust_law_uses_its_own_q0() -> None:
    """Model ẍ = u, plant position rate 1.2 v: δ = [0.2 v, 0]; a robust law built with
    Q0 = 2 I has Q_L = 2 × that of I, so δ̄ = max ‖Q_L δ‖ doubles."""
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u", 1)
    sys = ControlAffineSystem.from_dynamics(x, u, ca.vertcat(x[1], u), x[0:1], ca.SX(0, 1))
    law = derive_rmpc(sys, 0.5)
    plant = ca.Function("plant", [x, u, P0], [ca.vertcat(1.2 * x[1], u)])
    st = FuzzySettings(input_ranges=((-1.0, 1.0), (-2.0, 2.0)), n_sets=3)
    robust = build_robust_law(law, st, dt=DT, use_fls=False, Q0=2.0)
    lo, hi = np.array([-1.0, -2.0]), np.array([1.0, 2.0])
    res = estimate_residual(robust, plant, (lo, hi), n_fit=3, n_check=13, seed=0)
    K0, K1 = chen_gains(2, 0, 0.5)
    A = np.array([[0.0, 1.0], [-K0, -K1]])
    ql = solve_continuous_lyapunov(A.T, -2.0 * np.eye(2))  # Aᵀ Q_L + Q_L A = -2 I
    v = (lo + (hi - lo) * np.random.default_rng(1).random((13, 2)))[:, 1]
    want = max(np.linalg.norm(ql @ np.array([0.2 * vk, 0.0])) for vk in v)
    # 1e-9: a 2 x 2 Lyapunov solve by two routes
    assert res.delta_bar[0] == pytest.approx(want, rel=1e-9)


def test_fit_sample_is_drawn_from_seed_over_the_box() -> None:
    """The least-squares weights are those of the documented fit draw default_rng(seed):
    P = x² against the law's basis λ at those points, solved by numpy.linalg.lstsq."""
    law, plant = _scalar_plant(lambda x: x * x)
    st = FuzzySettings(input_ranges=((-1.0, 1.0),), n_sets=3, weight_bound=100.0)
    robust = build_robust_law(law, st, dt=DT)
    res = estimate_residual(robust, plant, ([-1.0], [1.0]), n_fit=25, n_check=5, seed=7)
    xs = -1.0 + 2.0 * np.random.default_rng(7).random(25)
    lam = np.array([np.asarray(robust.basis(xk, ca.DM(0, 1)), float).reshape(-1)
                    for xk in xs])
    w, *_ = np.linalg.lstsq(lam, xs**2, rcond=None)
    # 1e-9: a 25 x 3 least-squares problem of moderate condition, two evaluations of λ
    assert res.omega_ls_norm[0] == pytest.approx(float(np.linalg.norm(w)), rel=1e-9)
    np.testing.assert_allclose(res.omega_star[:, 0], w, rtol=1e-9)  # ‖w‖ < M: not projected


def test_eps_bar_adds_the_decoupling_mismatch_to_the_fit_error() -> None:
    """Model ẋ = u, plant ẋ = u / 1.3, robust term alone (M = 0, ᾱ = 0.5): P = K x (1 - 1/1.3)
    at u_m = -K x and the mismatch |1 - 1/1.3| ᾱ at every point; ε̄ is their sum's maximum."""
    x = ca.SX.sym("x", 1)
    u = ca.SX.sym("u", 1)
    law = derive_rmpc(ControlAffineSystem.from_dynamics(x, u, u, x, ca.SX(0, 1)), 0.5)
    plant = ca.Function("plant", [x, u, P0], [u / 1.3])
    st = FuzzySettings(input_ranges=((-1.0, 1.0),), n_sets=3, alpha_bound=0.5)
    robust = build_robust_law(law, st, dt=DT, use_fls=False)
    res = estimate_residual(robust, plant, ([-1.0], [1.0]), n_fit=3, n_check=17, seed=2)
    xs = -1.0 + 2.0 * np.random.default_rng(3).random(17)
    g = 1.0 - 1.0 / 1.3
    # 1e-12: a product per point
    assert res.fit_error[0] == pytest.approx(K * g * float(np.max(np.abs(xs))), rel=1e-12)
    assert res.mismatch[0] == pytest.approx(g * 0.5, rel=1e-12)
    assert res.eps_bar[0] == pytest.approx(K * g * float(np.max(np.abs(xs))) + g * 0.5,
                                           rel=1e-12)


def _rate_plant(model_rate, plant_rate):
    """Model ẋ0 = model_rate(x1), ẋ1 = u, y = x0; the plant's position rate plant_rate(x1)."""
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u", 1)
    sys = ControlAffineSystem.from_dynamics(x, u, ca.vertcat(model_rate(x[1]), u), x[0:1],
                                            ca.SX(0, 1))
    plant = ca.Function("plant", [x, u, P0], [ca.vertcat(plant_rate(x[1]), u)])
    return derive_rmpc(sys, 0.5), plant


def test_delta_round_off_is_zero_relative_to_the_run_scale() -> None:
    """Model rate x1/10, plant rate 0.1·x1: δ = 0.1 x1 - x1/10 is round-off (~1e-16 of the
    upper error states ~1e5 here), below 1e-10 of their scale: δ̄ = 0 exactly."""
    law, plant = _rate_plant(lambda v: v / 10, lambda v: 0.1 * v)
    lo, hi = np.array([-1.0, -1e6]), np.array([1.0, 1e6])
    res = estimate_residual(law, plant, (lo, hi), n_fit=3, n_check=50, seed=0)
    v = (lo + (hi - lo) * np.random.default_rng(1).random((50, 2)))[:, 1]
    assert np.max(np.abs(0.1 * v - v / 10)) > 0  # the draw does hold round-off
    assert res.delta_bar[0] == 0.0


def test_delta_above_the_floor_of_the_worst_sample_is_kept() -> None:
    """Plant rate (1 + 3e-10) x1: δ = 3e-10 x1, three times the floor 1e-10 max_k ‖Q_L ê_up‖
    of the worst sample (not of all samples at once, which would be ~10 times larger over
    400 points and zero it)."""
    law, plant = _rate_plant(lambda v: v, lambda v: (1 + 3e-10) * v)
    lo, hi = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    res = estimate_residual(law, plant, (lo, hi), n_fit=3, n_check=400, seed=0)
    K0, K1 = chen_gains(2, 0, 0.5)
    ql = solve_continuous_lyapunov(np.array([[0.0, 1.0], [-K0, -K1]]).T, -np.eye(2))
    v = (lo + (hi - lo) * np.random.default_rng(1).random((400, 2)))[:, 1]
    want = 3e-10 * float(np.max(np.abs(v))) * float(np.linalg.norm(ql[:, 0]))
    # 1e-5: δ is (1 + 3e-10) v - v, exact to ~1e-16 / 3e-10 ~ 1e-6 relative
    assert res.delta_bar[0] == pytest.approx(want, rel=1e-5)


def test_linearisation_not_finite_names_the_law_and_the_plant_in_its_cause() -> None:
    law, plant = _scalar_plant(lambda x: ca.sqrt(x))
    with pytest.raises(DesignError) as exc:
        sampled_data_analysis(law, plant, DT, x0=[-1.0])
    assert str(exc.value.__cause__) == ("mode analysis of 'law' on 'plant': the Jacobian df/dx "
                                        "at the operating point is not finite; allowed: a loop "
                                        "differentiable there")


def test_law_and_input_jacobians_not_finite_are_refused_word_for_word() -> None:
    """At x0 = 0: a law u = -(√x + K x) (model ẋ = u + √x) has dU/dx = -∞; a plant
    ẋ = u + √u has df/du = +∞ at u0 = 0, while its df/dx = 0 is finite."""
    x = ca.SX.sym("x", 1)
    u = ca.SX.sym("u", 1)
    law = derive_rmpc(ControlAffineSystem.from_dynamics(x, u, u + ca.sqrt(x), x, ca.SX(0, 1)),
                      0.5)
    with pytest.raises(DesignError) as exc:
        closed_loop_matrix(law, ca.Function("plant", [x, u, P0], [u]), x0=[0.0])
    assert str(exc.value) == ("mode analysis of 'law' on 'plant': the Jacobian dU/dx at the "
                              "operating point is not finite; allowed: a loop differentiable "
                              "there")
    law2, _ = _scalar_plant(lambda v: 0 * v)
    with pytest.raises(DesignError) as exc:
        closed_loop_matrix(law2, ca.Function("plant", [x, u, P0], [u + ca.sqrt(u)]), x0=[0.0])
    assert str(exc.value) == ("mode analysis of 'law' on 'plant': the Jacobian df/du at the "
                              "operating point is not finite; allowed: a loop differentiable "
                              "there")
