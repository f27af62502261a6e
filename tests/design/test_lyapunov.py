"""Tests of ehas.design.lyapunov on small systems built here.

Systems: chains of integrators (Hurwitz table), a scalar integrator with a constant
disturbance (constants by hand), a mass-spring-damper with force input (ρ = 2) and the same
with a first-order force lag (ρ = 3), all derived by ``ehas.design.rmpc.derive_rmpc``.
"""

from __future__ import annotations

import dataclasses
import math

import casadi as ca
import numpy as np
import pytest

from ehas.design.fuzzy import KAPPA, FuzzySettings, build_robust_law
from ehas.design.lie import ControlAffineSystem
from ehas.design.lyapunov import (
    CheckResult,
    closed_loop_matrix,
    common_lyapunov,
    error_dynamics,
    estimate_residual,
    hurwitz_check,
    lyapunov_bound,
    lyapunov_check,
    lyapunov_matrix_at,
    lyapunov_values,
    parameter_dependent_lyapunov,
    polytope_vertices,
    robust_lmi_check,
    robust_lmi_margin,
    sampled_data_analysis,
    sampled_data_check,
    simulate_closed_loop,
    trajectory_check,
)
from ehas.design.rmpc import chen_gains, derive_rmpc
from ehas.errors import ParameterError

DT = 1e-3  # controller sample time of every run here [s]
P0 = ca.SX.sym("p", 0)


def _chain(rho: int) -> tuple[ControlAffineSystem, ca.Function]:
    """ρ integrators in series, y = x_0."""
    x = ca.SX.sym("x", rho)
    u = ca.SX.sym("u", 1)
    f = ca.vertcat(x[1:], u) if rho > 1 else u
    return (ControlAffineSystem.from_dynamics(x, u, f, x[0:1], ca.SX(0, 1)),
            ca.Function("plant", [x, u, P0], [f]))


def _scalar(d: float = 0.0) -> tuple[ControlAffineSystem, ca.Function]:
    """Model ẋ = u; plant ẋ = u + d (constant disturbance d)."""
    x = ca.SX.sym("x", 1)
    u = ca.SX.sym("u", 1)
    sys = ControlAffineSystem.from_dynamics(x, u, u, x, ca.SX(0, 1))
    return sys, ca.Function("plant", [x, u, P0], [u + d])


def _msd(m: float = 1.0, k: float = 4.0, c: float = 0.4
         ) -> tuple[ControlAffineSystem, ca.Function]:
    """Mass-spring-damper, force input, y = position (ρ = 2)."""
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u", 1)
    f = ca.vertcat(x[1], (-k * x[0] - c * x[1] + u) / m)
    return (ControlAffineSystem.from_dynamics(x, u, f, x[0:1], ca.SX(0, 1)),
            ca.Function("plant", [x, u, P0], [f]))


def _lagged(m: float = 1.0, k: float = 4.0, c: float = 0.4, gain: float = 1.0
            ) -> tuple[ControlAffineSystem, ca.Function]:
    """Mass-spring-damper driven by an integrating actuator, Ḟ = gain·u (the hydraulic
    cylinder's force-rate behaviour); y = position, ρ = 3."""
    x = ca.SX.sym("x", 3)
    u = ca.SX.sym("u", 1)
    f = ca.vertcat(x[1], (-k * x[0] - c * x[1] + x[2]) / m, gain * u)
    return (ControlAffineSystem.from_dynamics(x, u, f, x[0:1], ca.SX(0, 1)),
            ca.Function("plant", [x, u, P0], [f]))


def _rate_driven(m: float = 1.0) -> tuple[ControlAffineSystem, ca.Function]:
    """A mass whose force is driven at a commanded rate, state [position, velocity,
    acceleration], ȧ = u/m; y = position, ρ = 3."""
    x = ca.SX.sym("x", 3)
    u = ca.SX.sym("u", 1)
    f = ca.vertcat(x[1], x[2], u / m)
    return (ControlAffineSystem.from_dynamics(x, u, f, x[0:1], ca.SX(0, 1)),
            ca.Function("plant", [x, u, P0], [f]))


# --------------------------------------------------------------------------------------------
# Hurwitz
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("rho", "r"), [(1, 0), (2, 0), (3, 0), (4, 0), (5, 0), (6, 0),
                                        (5, 1), (6, 1), (6, 2)])
def test_hurwitz_matches_numpy_roots(rho: int, r: int) -> None:
    sys, _ = _chain(rho)
    law = derive_rmpc(sys, 0.7, r)
    K = chen_gains(rho, r, 0.7)
    # independent: numpy's polynomial roots of s^rho + K_{rho-1} s^{rho-1} + ... + K_0
    roots = np.roots(np.concatenate([[1.0], K[::-1]]))
    expected = bool(np.all(roots.real < 0))
    res = hurwitz_check(law)
    assert isinstance(res, CheckResult)
    assert res.passed is expected
    # 1e-8 relative: companion-matrix eigenvalues and np.roots agree to ~1e-12 for these
    # well-separated roots of degree <= 6; 1e-8 leaves margin for multiple-root sensitivity.
    assert res.figure == pytest.approx(float(np.max(roots.real)), rel=1e-8, abs=1e-10)
    got = np.sort_complex(error_dynamics(law)[0].roots)
    np.testing.assert_allclose(got, np.sort_complex(roots), rtol=1e-8)


def test_rho5_r0_is_not_hurwitz_and_rho4_is() -> None:
    # The Chen gains of (5, 0) put a pair in the right half plane (docs/theory/equations.md §4).
    assert not hurwitz_check(derive_rmpc(_chain(5)[0], 1.0, 0)).passed
    assert hurwitz_check(derive_rmpc(_chain(4)[0], 1.0, 0)).passed


# --------------------------------------------------------------------------------------------
# Constants by hand
# --------------------------------------------------------------------------------------------


def test_scalar_nominal_constants_by_hand() -> None:
    T, d = 0.5, 0.3
    K = 1.5 / T
    sys, plant = _scalar(d)
    law = derive_rmpc(sys, T)
    res = estimate_residual(law, plant, ([-1.0], [1.0]), n_fit=50, n_check=50)
    # residual P = ė + K e = (u + d) + K x with u = -K x: exactly d everywhere
    np.testing.assert_allclose(res.eps_bar, [d], rtol=1e-12)
    q0 = 2.0
    b = lyapunov_bound(law, res, Q0=q0)
    QL = q0 / (2 * K)                   # A = -K: -2K QL = -q0
    c1 = q0 / (2 * QL)                  # n_y = 1 (no robust term): half the rate, = K
    c2 = QL**2 * d**2 / q0              # ||QL B||^2 eps^2 / lambda_min(Q0)
    assert b.channels[0].QL[0, 0] == pytest.approx(QL, rel=1e-12)
    assert b.c1 == pytest.approx(c1, rel=1e-12)
    assert b.c2 == pytest.approx(c2, rel=1e-12)
    assert b.c1 == pytest.approx(K, rel=1e-12)
    # the ultimate bound is exactly d/K, the steady state of ė = -K e + d
    assert b.ultimate_bound == pytest.approx(d / K, rel=1e-12)
    traj = simulate_closed_loop(law, plant, [1.0], 10.0, dt=DT)
    # after 10 s = 30 time constants the error sits at d/K (Euler-exact for a ZOH integrator)
    assert traj.states[-1, 0] == pytest.approx(d / K, rel=1e-9)
    assert trajectory_check(law, b, traj).passed


def test_scalar_robust_constants_by_hand() -> None:
    T, d = 0.5, 0.4
    K = 1.5 / T
    sys, plant = _scalar(d)
    law = derive_rmpc(sys, T)
    st = FuzzySettings(input_ranges=((-1.0, 1.0),), n_sets=3, weight_mode="sigma",
                       weight_sigma=0.5, weight_gain=2.0, alpha_sigma=2.0, alpha_gain=1.0,
                       alpha_bound=5.0, eta=0.01)
    robust = build_robust_law(law, st, dt=DT)
    res = estimate_residual(robust, plant, ([-1.0], [1.0]), n_fit=200, n_check=200)
    # The normalised basis sums to 1, so ω* = d·1 fits P = d exactly: ||ω*|| = d √3, ε̄ ≈ 0.
    assert res.omega_star_norm[0] == pytest.approx(d * math.sqrt(3), rel=1e-9)
    assert res.eps_bar[0] < 1e-12  # least-squares round-off on O(1) numbers
    b = lyapunov_bound(robust, res)
    QL = 1.0 / (2 * K)
    c_e = 1.0 / QL                      # no Young term: full rate 2K = 6
    r_w = 0.5 * 2.0                     # σΓ = 1 < 6, weights unbounded: c1 = 1
    c1 = min(c_e, r_w)
    r_a = 2.0 * 1.0                     # σ_α γ_α = 2 >= c1: the bounded α block adds 0
    assert r_a >= c1
    eps = float(res.eps_bar[0])
    c2 = 0.5 * 0.5 * 3 * d**2 + 0.5 * 2.0 * eps**2 + KAPPA * 0.01
    assert b.c1 == pytest.approx(c1, rel=1e-12)
    assert b.c2 == pytest.approx(c2, rel=1e-9)
    assert b.ultimate_bound == pytest.approx(math.sqrt(2 * c2 / (c1 * QL)), rel=1e-9)
    traj = simulate_closed_loop(robust, plant, [0.8], 6.0, dt=DT)
    assert trajectory_check(robust, b, traj).passed
    assert lyapunov_check(b).passed


# --------------------------------------------------------------------------------------------
# Residual estimate
# --------------------------------------------------------------------------------------------


def test_residual_of_mass_perturbation_matches_analytic_maximum() -> None:
    m0, k0, c0, T = 1.0, 4.0, 0.4, 0.5
    sys, _ = _msd(m0, k0, c0)
    law = derive_rmpc(sys, T)
    m, k, c = 1.3, 3.2, 0.5
    _, plant = _msd(m, k, c)
    K0, K1 = chen_gains(2, 0, T)
    # independent: u = m0 (-K0 x - K1 v) + k0 x + c0 v, P = v̇_plant + K0 x + K1 v, linear in
    # (x, v), so its maximum modulus over the box is at a corner.
    corners = np.array([[sx, sv] for sx in (-1.0, 1.0) for sv in (-2.0, 2.0)])
    def P(x: float, v: float) -> float:
        u = m0 * (-K0 * x - K1 * v) + k0 * x + c0 * v
        return (-k * x - c * v + u) / m + K0 * x + K1 * v
    exact = max(abs(P(*cn)) for cn in corners)
    res = estimate_residual(law, plant, ([-1.0, -2.0], [1.0, 2.0]), n_check=4000, seed=3)
    assert res.residual_max[0] <= exact * (1 + 1e-12)
    # 4000 uniform points in 2-D come within ~2 % of a corner in each coordinate with
    # overwhelming probability; 0.9 of the corner value is a safe floor.
    assert res.residual_max[0] >= 0.9 * exact
    assert res.delta_bar[0] == 0.0  # position/velocity chain is shared by model and plant


def test_delta_bar_nonzero_when_chain_differs() -> None:
    sys, _ = _lagged()
    law = derive_rmpc(sys, 0.5)
    _, same = _lagged()
    _, heavy = _lagged(m=1.3)
    region = ([-0.5, -1.0, -5.0], [0.5, 1.0, 5.0])
    assert estimate_residual(law, same, region, n_check=200, n_fit=10).delta_bar[0] == 0.0
    # acceleration row of ê is the model's, d/dt of velocity the plant's: δ ≠ 0
    assert estimate_residual(law, heavy, region, n_check=200, n_fit=10).delta_bar[0] > 1e-3


# --------------------------------------------------------------------------------------------
# Trajectory check
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("perturbation", [dict(m=1.0), dict(m=1.3, k=3.2), dict(m=0.7, c=0.5)])
def test_trajectory_bound_holds_nominal_and_perturbed(perturbation: dict) -> None:
    sys, _ = _msd()
    law = derive_rmpc(sys, 0.5)
    _, plant = _msd(**perturbation)
    region = ([-1.0, -2.0], [1.0, 2.0])
    b = lyapunov_bound(law, estimate_residual(law, plant, region))
    traj = simulate_closed_loop(law, plant, [0.5, 0.0], 4.0, dt=DT)
    res = trajectory_check(law, b, traj, region=region)
    assert res.passed, res.detail
    assert "0.0 % of samples outside" in res.detail


def test_trajectory_check_fails_with_wrong_c1() -> None:
    sys, _ = _msd()
    law = derive_rmpc(sys, 0.5)
    _, plant = _msd(m=1.3)
    b = lyapunov_bound(law, estimate_residual(law, plant, ([-1.0, -2.0], [1.0, 2.0])))
    traj = simulate_closed_loop(law, plant, [0.5, 0.0], 4.0, dt=DT)
    assert trajectory_check(law, b, traj).passed
    # A 20 times faster decay than the true closed loop's (slowest pole 2.5 1/s, c1 ~0.3)
    # and a floor 1000 times lower must be violated by the actual V(t).
    wrong = [dataclasses.replace(c, c1=20 * c.c1, c2=c.c2 / 50) for c in b.channels]
    bad = dataclasses.replace(b, channels=tuple(wrong))
    res = trajectory_check(law, bad, traj)
    assert not res.passed
    assert res.figure < -0.5  # V at more than 1.5 times its bound somewhere


def test_robust_law_trajectory_bound_on_perturbed_plant() -> None:
    sys, _ = _msd()
    law = derive_rmpc(sys, 0.5)
    st = FuzzySettings(input_ranges=((-1.0, 1.0), (-2.0, 2.0)), n_sets=3, weight_bound=10.0,
                       alpha_bound=10.0, eta=0.01)
    robust = build_robust_law(law, st, dt=DT)
    _, plant = _msd(m=1.3, k=3.2)
    region = ([-1.0, -2.0], [1.0, 2.0])
    res = estimate_residual(robust, plant, region)
    # mismatch: G_p G+ = m0/m, |1 - 1/1.3| (M + ᾱ) exactly
    assert res.mismatch[0] == pytest.approx((1 - 1 / 1.3) * 20.0, rel=1e-9)
    b = lyapunov_bound(robust, res)
    traj = simulate_closed_loop(robust, plant, [0.5, 0.0], 3.0, dt=DT)
    V = lyapunov_values(robust, b, traj)
    assert V.shape == (traj.time.size, 1) and np.all(V >= 0)
    assert trajectory_check(robust, b, traj).passed


# --------------------------------------------------------------------------------------------
# Sampled-data check
# --------------------------------------------------------------------------------------------


def _double_integrator_phi(K: np.ndarray, dt: float) -> np.ndarray:
    """Independent ZOH closed loop of ẍ = u, u = -K0 x - K1 v, by the textbook formulas."""
    phi = np.array([[1.0, dt], [0.0, 1.0]])
    gam = np.array([[dt**2 / 2], [dt]])
    return phi - gam @ K.reshape(1, 2)


@pytest.mark.parametrize(("T", "stable"), [(0.2, True), (0.05, True), (1.2e-3, False)])
def test_sampled_data_matches_textbook_zoh(T: float, stable: bool) -> None:
    sys, plant = _chain(2)
    law = derive_rmpc(sys, T)
    sd = sampled_data_analysis(law, plant, DT)
    phi = _double_integrator_phi(chen_gains(2, 0, T), DT)
    # expm of a nilpotent block matrix is exact up to round-off: 1e-10 relative
    np.testing.assert_allclose(sd.Phi, phi, rtol=1e-10, atol=1e-12)
    rho = float(np.max(np.abs(np.linalg.eigvals(phi))))
    assert sd.spectral_radius == pytest.approx(rho, rel=1e-10)
    res = sampled_data_check(law, plant, DT)
    assert res.passed is stable
    if stable:
        # the discrete Lyapunov equation holds: residual at round-off of ||P||
        resid = phi.T @ sd.P @ phi - sd.P + np.eye(2)
        assert np.max(np.abs(resid)) < 1e-8 * np.max(np.abs(sd.P))


# --------------------------------------------------------------------------------------------
# Robust LMI check
# --------------------------------------------------------------------------------------------


def _lagged_vertices(law: object, ranges: dict) -> object:
    def verts(s: float) -> list[np.ndarray]:
        out = []
        for v in polytope_vertices(ranges, s):
            _, pl = _lagged(m=v.get("mass", 1.0), k=4.0 * v.get("spring", 1.0),
                            gain=v.get("gain", 1.0))
            out.append(closed_loop_matrix(law, pl))
        return out
    return verts


def test_lmi_feasible_small_box_and_certificate_holds_inside() -> None:
    sys, _ = _lagged()
    law = derive_rmpc(sys, 0.5)
    verts = _lagged_vertices(law, {"mass": 0.1, "spring": 0.1})
    ok, P, info = common_lyapunov(verts(1.0))
    assert ok, info
    # independent: the certificate must hold at random interior points of the box
    # (A is multi-affine in (1/m, k), so the hull argument covers them)
    rng = np.random.default_rng(5)
    for _ in range(20):
        fm, fk = 1 + 0.1 * (2 * rng.random() - 1), 1 + 0.1 * (2 * rng.random() - 1)
        A = closed_loop_matrix(law, _lagged(m=fm, k=4.0 * fk)[1])
        assert np.max(np.linalg.eigvalsh(A.T @ P + P @ A)) < 0
    margin = robust_lmi_margin(verts, s_max=3.0, tol=0.05)
    assert margin.feasible_at_one
    assert robust_lmi_check(margin).passed


def test_lmi_infeasible_for_mass_times_ten() -> None:
    sys, _ = _rate_driven()
    law = derive_rmpc(sys, 0.5)
    A_nom = closed_loop_matrix(law, _rate_driven()[1])
    A_heavy = closed_loop_matrix(law, _rate_driven(m=10.0)[1])
    # independent: the loop is s^3 + (m0/m)(K2 s^2 + K1 s + K0); Routh needs
    # m/m0 < K1 K2 / K0 = c1 c2 / c0 = 2.8 with Chen's (3, 0) gains, so with ten times the
    # mass it is unstable and no Lyapunov function, common or not, can exist
    assert np.max(np.linalg.eigvals(A_heavy).real) > 0
    ok, P, info = common_lyapunov([A_nom, A_heavy])
    assert not ok and P is None
    assert common_lyapunov([A_nom])[0]


def test_lmi_margin_bisection_brackets_the_stability_limit() -> None:
    sys, _ = _lagged()
    law = derive_rmpc(sys, 0.5)
    verts = _lagged_vertices(law, {"gain": 0.3})
    res = robust_lmi_margin(verts, s_max=3.0, tol=0.02)
    # A common P cannot exist beyond the scale where a vertex loses stability: find it
    # independently by a fine scan of the vertex eigenvalues.
    s_unstable = next(s for s in np.arange(0.0, 3.0, 0.01)
                      if any(np.max(np.linalg.eigvals(A).real) >= 0 for A in verts(s)))
    assert res.scale <= s_unstable
    assert res.scale > 0.0


def _oscillator(inv_mass: float, damping: float, stiffness: float = 1.0) -> np.ndarray:
    """ẍ = −(1/m)(k x + c ẋ): multi-affine in (1/m, c), stable for every positive value
    (s² + (c/m) s + k/m has both roots in the left half-plane)."""
    return np.array([[0.0, 1.0], [-inv_mass * stiffness, -inv_mass * damping]])


def test_parameter_dependent_lyapunov_where_no_common_one_exists() -> None:
    # 1/m over a factor 25 and c over a factor 4: every member is stable, but the natural
    # frequency spans a factor 5 at light damping, too wide for one quadratic form; the
    # energy V = k(1/m) x² + ẋ² is affine in 1/m (V̇ = −2(c/m) ẋ²), so an affine P(σ) can
    # exist
    lo_m, hi_m, lo_c, hi_c = 0.2, 5.0, 0.1, 0.4
    verts = [_oscillator(im, c) for im in (lo_m, hi_m) for c in (lo_c, hi_c)]
    assert not common_lyapunov(verts)[0]
    ok, parts, info = parameter_dependent_lyapunov(verts)
    assert ok, info
    assert len(parts) == 3 and info["n_params"] == 2
    # independent of the vertex argument: the certificate at random interior points, with
    # A computed directly (not interpolated) and σ affine in (1/m, c)
    rng = np.random.default_rng(3)
    for _ in range(200):
        sig = 2.0 * rng.random(2) - 1.0
        im = lo_m + (sig[0] + 1.0) / 2.0 * (hi_m - lo_m)
        c = lo_c + (sig[1] + 1.0) / 2.0 * (hi_c - lo_c)
        a, p = _oscillator(im, c), lyapunov_matrix_at(parts, sig)
        assert np.min(np.linalg.eigvalsh(p)) > 0
        assert np.max(np.linalg.eigvalsh(a.T @ p + p @ a)) < 0

    # the bisection follows the method
    def scaled(s: float) -> list[np.ndarray]:
        c_m, c_c = (lo_m + hi_m) / 2, (lo_c + hi_c) / 2
        h_m, h_c = s * (hi_m - lo_m) / 2, s * (hi_c - lo_c) / 2
        return [_oscillator(c_m + a * h_m, c_c + b * h_c) for a in (-1, 1) for b in (-1, 1)]
    common = robust_lmi_margin(scaled, s_max=1.0, tol=0.05)
    dependent = robust_lmi_margin(scaled, s_max=1.0, tol=0.05, method="parameter-dependent")
    assert dependent.scale == 1.0 and dependent.method == "parameter-dependent"
    assert common.scale < 1.0
    assert "parameter-dependent" in robust_lmi_check(dependent).detail


def test_parameter_dependent_lyapunov_fails_with_an_unstable_member() -> None:
    sys, _ = _rate_driven()
    law = derive_rmpc(sys, 0.5)
    # Routh: unstable beyond 2.8 x the mass (see test_lmi_infeasible_for_mass_times_ten)
    verts = [closed_loop_matrix(law, _rate_driven(m=m)[1]) for m in (1.0, 10.0)]
    ok, parts, info = parameter_dependent_lyapunov(verts)
    assert not ok and parts is None
    with pytest.raises(ParameterError, match="A_vertices"):
        parameter_dependent_lyapunov(verts[:1] * 3)
    with pytest.raises(ParameterError, match="sigma"):
        lyapunov_matrix_at([np.eye(2)] * 3, [0.5, 1.5])
    with pytest.raises(ParameterError, match="method"):
        robust_lmi_margin(lambda s: verts, method="polynomial")


def test_parameter_dependent_is_never_more_conservative() -> None:
    sys, _ = _lagged()
    law = derive_rmpc(sys, 0.5)
    verts = _lagged_vertices(law, {"mass": 0.1, "spring": 0.1})
    common = robust_lmi_margin(verts, s_max=3.0, tol=0.05)
    dependent = robust_lmi_margin(verts, s_max=3.0, tol=0.05, method="parameter-dependent")
    assert dependent.scale >= common.scale > 0


# --------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------


def test_bad_inputs_raise_parameter_error() -> None:
    sys, plant = _msd()
    law = derive_rmpc(sys, 0.5)
    with pytest.raises(ParameterError, match="region"):
        estimate_residual(law, plant, ([-1.0], [1.0]))
    with pytest.raises(ParameterError, match="plant"):
        estimate_residual(law, _scalar()[1], ([-1.0, -1.0], [1.0, 1.0]))
    with pytest.raises(ParameterError, match="scale"):
        polytope_vertices({"mass": 0.3}, 4.0)
    with pytest.raises(ParameterError, match="dt"):
        simulate_closed_loop(law, plant, [0.0, 0.0], 1.0, dt=float("nan"))
    with pytest.raises(ParameterError, match="A_list"):
        common_lyapunov([np.eye(2), np.eye(3)])


def _min_condition_cqlf(mats: list[np.ndarray]) -> bool:
    """Second formulation, written here on purpose: min κ s.t. I ⪯ P ⪯ κI and every vertex
    LMI ⪯ −1e-6 I (no balancing, no trace normalisation, the solver's own verdict)."""
    import cvxpy as cp

    n = mats[0].shape[0]
    P, kappa = cp.Variable((n, n), symmetric=True), cp.Variable()
    cons = [P >> np.eye(n), P << kappa * np.eye(n), kappa <= 1e6]
    for a in mats:
        lhs = a.T @ P + P @ a
        cons.append(0.5 * (lhs + lhs.T) << -1e-6 * np.eye(n))
    prob = cp.Problem(cp.Minimize(kappa), cons)
    prob.solve(solver="CLARABEL")
    return prob.status == cp.OPTIMAL


def test_lmi_agrees_with_a_second_formulation() -> None:
    # second method: the min-condition-number SDP above must reach the same verdict on
    # these well-conditioned 3x3 sets
    sys, _ = _rate_driven()
    law = derive_rmpc(sys, 0.5)
    small = [closed_loop_matrix(law, _rate_driven(m=f)[1]) for f in (0.9, 1.1)]
    absurd = [closed_loop_matrix(law, _rate_driven(m=f)[1]) for f in (1.0, 10.0)]
    for mats in (small, absurd):
        assert common_lyapunov(mats)[0] is _min_condition_cqlf(mats)
    assert common_lyapunov(small)[0] and not common_lyapunov(absurd)[0]
