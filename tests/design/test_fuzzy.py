"""Tests of ehas.design.fuzzy: FLS basis, least-squares fit, adaptive laws, composite law.

The composite law is tested on a stand-in for ``RMPCLaw`` built by hand: a two-output
double integrator ÿ = B0 u (B0 constant, non-diagonal) with ρ = 2, r = 0, whose closed-form
law u = −B0⁻¹(K M + L_f²h − ẅ) uses Chen's gains K = [10/(3T²), 5/(2T)]
(docs/theory/equations.md §4).
The same system derived by ``ehas.design.rmpc`` is used once as a cross-check.
"""

from __future__ import annotations

import math
import shutil
import subprocess
from dataclasses import dataclass

import casadi as ca
import numpy as np
import pytest
from scipy.optimize import brentq

from ehas.design.fuzzy import (
    CLAMP_SPANS,
    KAPPA,
    FuzzyApproximator,
    FuzzySettings,
    alpha_rate,
    alpha_update,
    build_robust_law,
    fls_basis,
    lyapunov_matrix,
    radial_projection,
    robust_term,
    weight_rate,
    weight_update,
)
from ehas.errors import DesignError, ParameterError

DT = 1e-3  # controller sample time and RK4 step of the closed-loop tests [s]
B0 = np.array([[2.0, 0.5], [0.3, 1.5]])  # input matrix of the double-integrator stand-in


# --------------------------------------------------------------------------------------------
# Independent helpers
# --------------------------------------------------------------------------------------------


def numpy_basis(x: np.ndarray, centres: list[np.ndarray], widths: list[np.ndarray]) -> np.ndarray:
    """Direct textbook formula (eqs. 23–24): products of memberships over the full grid
    divided by their sum, rules in row-major order.  Valid only where nothing underflows."""
    grids_p = np.meshgrid(*centres, indexing="ij")
    grids_q = np.meshgrid(*widths, indexing="ij")
    prod = np.ones(grids_p[0].size)
    for j in range(len(centres)):
        prod *= np.exp(-((x[j] - grids_p[j].ravel()) ** 2) / (2.0 * grids_q[j].ravel() ** 2))
    return prod / prod.sum()


@dataclass(frozen=True, eq=False)
class StandInLaw:
    """Hand-built object with the RMPCLaw fields (the shared contract)."""

    law: ca.Function
    law_unsaturated: ca.Function
    n_x: int
    n_u: int
    n_p: int
    n_w: int
    n_outputs: int
    relative_degrees: tuple[int, ...]
    control_order: int
    horizon: float
    gains: tuple[np.ndarray, ...]
    error_roots: tuple[np.ndarray, ...]
    hurwitz: bool
    error_states: ca.Function
    decoupling: ca.Function
    pseudo_inverse: ca.Function
    n_operations: int
    u_limits: tuple[np.ndarray, np.ndarray] | None


def chen_k2(T: float) -> np.ndarray:
    """Chen's gains for ρ = 2, r = 0 (docs/theory/equations.md §4)."""
    return np.array([10.0 / (3.0 * T * T), 5.0 / (2.0 * T)])


def standin(T: float = 0.5, u_limits: tuple[np.ndarray, np.ndarray] | None = None) -> StandInLaw:
    """State x = [y1, y2, ẏ1, ẏ2]; w = [w1, ẇ1, ẅ1, w2, ẇ2, ẅ2]; no exogenous input."""
    K = chen_k2(T)
    x = ca.SX.sym("x", 4)
    w = ca.SX.sym("w", 6)
    p = ca.SX.sym("p", 0)
    e = ca.vertcat(x[0] - w[0], x[2] - w[1], x[1] - w[3], x[3] - w[4])
    v = ca.vertcat(K[0] * e[0] + K[1] * e[1] - w[2], K[0] * e[2] + K[1] * e[3] - w[5])
    b_inv = np.linalg.inv(B0)
    u = -ca.mtimes(ca.DM(b_inv), v)
    unsat = ca.Function("rmpc_law_unsat", [x, w, p], [u])
    if u_limits is not None:
        u = ca.fmin(ca.fmax(u, ca.DM(u_limits[0])), ca.DM(u_limits[1]))
    law = ca.Function("rmpc_law", [x, w, p], [u])
    roots = np.roots([1.0, K[1], K[0]])
    return StandInLaw(
        law=law,
        law_unsaturated=unsat,
        n_x=4,
        n_u=2,
        n_p=0,
        n_w=6,
        n_outputs=2,
        relative_degrees=(2, 2),
        control_order=0,
        horizon=T,
        gains=(K, K),
        error_roots=(roots, roots),
        hurwitz=bool(np.all(roots.real < 0)),
        error_states=ca.Function("rmpc_error", [x, w, p], [e]),
        decoupling=ca.Function("rmpc_decoupling", [x, p], [ca.DM(B0)]),
        pseudo_inverse=ca.Function("rmpc_pinv", [x, p], [ca.DM(b_inv)]),
        n_operations=int(law.n_instructions()),
        u_limits=u_limits,
    )


def p_analytic(K: np.ndarray) -> np.ndarray:
    """Solution of AᵀP + PA = −I for A = [[0, 1], [−K0, −K1]], solved by hand."""
    a, b = K
    p12 = 1.0 / (2.0 * a)
    p22 = (1.0 + 2.0 * p12) / (2.0 * b)
    p11 = b * p12 + a * p22
    return np.array([[p11, p12], [p12, p22]])


def references(t: np.ndarray) -> np.ndarray:
    """Reference stack (6, N): two sinusoids and their first two derivatives."""
    a1, w1 = 0.25, 1.0
    a2, w2, ph = 0.2, 1.3, 0.5
    return np.stack([
        a1 * np.sin(w1 * t), a1 * w1 * np.cos(w1 * t), -a1 * w1**2 * np.sin(w1 * t),
        a2 * np.sin(w2 * t + ph), a2 * w2 * np.cos(w2 * t + ph),
        -a2 * w2**2 * np.sin(w2 * t + ph),
    ])


def plant_disturbance(y: ca.SX, gain: float) -> ca.SX:
    """Unknown additive acceleration of the plant [m/s²], absent from the model."""
    return gain * ca.vertcat(1.0 + 0.5 * ca.sin(3.0 * y[0]), -0.8 + 0.4 * ca.cos(2.0 * y[1]))


def simulate(rl, d_gain: float, tf: float = 10.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sampled closed loop: law evaluated every DT and held, plant by one RK4 step of DT,
    run as one compiled CasADi loop (mapaccum).  Starts on the reference.

    Returns time, tracking errors (2, N) and the final adaptive state."""
    nx, na = 4, rl.n_adaptive_states
    z = ca.SX.sym("z", nx + na)
    wk = ca.SX.sym("w", 6)
    xk, sk = z[:nx], z[nx:]
    s_next, u = rl.step(sk, xk, wk, ca.SX(0, 1))

    def f(xx: ca.SX) -> ca.SX:
        return ca.vertcat(xx[2:], ca.mtimes(ca.DM(B0), u) + plant_disturbance(xx[:2], d_gain))

    k1 = f(xk)
    k2 = f(xk + DT / 2 * k1)
    k3 = f(xk + DT / 2 * k2)
    k4 = f(xk + DT * k3)
    x_next = xk + DT / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    loop = ca.Function("closed_loop", [z, wk], [ca.vertcat(x_next, s_next)])
    n = int(round(tf / DT))
    if n % 500:
        raise ValueError(f"tf = {tf}: must be a multiple of 0.5 s")
    t = np.arange(n) * DT
    w_all = references(t)
    x0 = w_all[[0, 3, 1, 4], 0]
    z0 = np.concatenate([x0, rl.initial_state])
    # Compiled loop in chunks of CHUNK steps (building one mapaccum over all 10^4 steps costs
    # ~1 s of CasADi graph construction; a 500-step one is built in milliseconds).
    chunk = 500
    sim = loop.mapaccum("sim", chunk)
    parts = [z0[:, None]]
    for k0 in range(0, n, chunk):
        parts.append(np.asarray(sim(parts[-1][:, -1], w_all[:, k0 : k0 + chunk])))
    traj = np.hstack(parts)[:, :n]  # state at t_k, k = 0..n-1
    assert np.all(np.isfinite(traj))
    return t, traj[:2] - w_all[[0, 3]], traj[nx:, -1]


def demo_settings(**kw) -> FuzzySettings:
    base = dict(
        input_ranges=((-0.4, 0.4), (-0.4, 0.4)), n_sets=5, weight_gain=5000.0,
        weight_bound=20.0, eta=1e-4, alpha_gain=1000.0, alpha_bound=5.0, alpha_sigma=1e-3,
    )
    base.update(kw)
    return FuzzySettings(**base)


def first_two(x: ca.SX, p: ca.SX) -> ca.SX:
    return x[:2]


# --------------------------------------------------------------------------------------------
# κ
# --------------------------------------------------------------------------------------------


def test_kappa_solves_fixed_point() -> None:
    root = brentq(lambda k: k - math.exp(-(k + 1.0)), 0.0, 1.0, xtol=1e-15)
    # KAPPA is published to 4 digits; 1e-4 is that rounding.
    assert abs(KAPPA - root) < 1e-4
    assert abs(KAPPA - math.exp(-(KAPPA + 1.0))) < 1e-4


@pytest.mark.parametrize("eta", [1e-4, 0.05, 3.0])
def test_tanh_inequality_on_dense_grid(eta: float) -> None:
    x = np.linspace(-40.0 * eta, 40.0 * eta, 800_001)
    gap = np.abs(x) - x * np.tanh(x / eta)
    # Round-off of |x| − x tanh: a few ulp of |x| (≤ 40 η); 1e-14·40η bounds it.
    assert gap.min() >= -1e-14 * 40.0 * eta
    assert gap.max() <= KAPPA * eta
    # The supremum is W(1/e)·η = 0.2784645η; the grid step 1e-4 η resolves it to ~1e-8
    # relative and KAPPA rounds it up by 1.27e-4 relative, so the sup must reach KAPPA·η
    # within 2e-4 relative.
    assert gap.max() >= KAPPA * eta * (1.0 - 2e-4)


# --------------------------------------------------------------------------------------------
# Basis
# --------------------------------------------------------------------------------------------


def basis_function(approx: FuzzyApproximator) -> ca.Function:
    xs = ca.SX.sym("x", approx.n_inputs)
    return ca.Function("lam", [xs], [approx.basis(xs)])


@pytest.mark.parametrize(
    "point",
    [
        (0.0, 0.0, 0.0),
        (3.0, -7.0, 1.0),
        (1e4, -1e4, 1e4),
        (1e200, -1e300, 5.0),
        (math.inf, -math.inf, 0.3),
    ],
)
def test_basis_partition_of_unity_everywhere(point: tuple[float, float, float]) -> None:
    s = FuzzySettings(input_ranges=((-1.0, 1.0), (0.0, 2.0), (-0.5, 0.5)), n_sets=(3, 4, 2))
    approx = FuzzyApproximator(s)
    lam = np.asarray(basis_function(approx)(point)).ravel()
    assert lam.size == 24 == approx.n_rules
    assert np.all(np.isfinite(lam))
    assert np.all(lam >= 0.0)
    # Σλ is a product of per-input sums of ≤ 4 terms each: ~10 ulp round-off.
    assert abs(lam.sum() - 1.0) < 1e-14


def test_basis_far_outside_is_one_hot_at_nearest_corner() -> None:
    s = FuzzySettings(input_ranges=((-1.0, 1.0), (-1.0, 1.0)), n_sets=3)
    approx = FuzzyApproximator(s)
    lam = np.asarray(basis_function(approx)([50.0, -50.0])).ravel()
    # Nearest corner (+1, −1) is rule (2, 0) = index 6; far out the neighbours' exponents
    # trail by ~1e3, so λ is one-hot to machine precision.
    assert lam[6] == pytest.approx(1.0, abs=1e-15)
    assert CLAMP_SPANS >= 1e3  # the clip must lie well beyond the point tested above


def test_basis_matches_numpy_twin() -> None:
    centres = [np.array([-1.0, 0.2, 1.5]), np.array([0.0, 1.0]), np.array([-2.0, -1.0, 0.0, 2.0])]
    widths = [np.array([0.4, 0.7, 0.5]), np.array([0.6, 0.6]), np.array([0.3, 0.8, 0.5, 1.0])]
    xs = ca.SX.sym("x", 3)
    fun = ca.Function("lam", [xs], [fls_basis(xs, centres, widths)])
    rng = np.random.default_rng(7)
    pts = rng.uniform([-2.0, -1.0, -3.0], [2.5, 2.0, 3.0], size=(200, 3))
    for x in pts:
        got = np.asarray(fun(x)).ravel()
        want = numpy_basis(x, centres, widths)
        # Two double-precision evaluations of a ratio of ~24 products: agree to ~1e-15;
        # 1e-13 absolute leaves room for exp round-off of exponents up to ~100.
        np.testing.assert_allclose(got, want, rtol=0.0, atol=1e-13)


def test_basis_peaks_at_rule_centre() -> None:
    s = FuzzySettings(input_ranges=((-1.0, 1.0), (0.0, 3.0)), n_sets=(4, 3))
    approx = FuzzyApproximator(s)
    lam = approx.basis_values(approx.rule_centres())
    for r in range(approx.n_rules):
        assert int(np.argmax(lam[r])) == r
    # At its own centre λ_r equals Π_j 1/Σ_k exp(−(p_j − p_jk)²/(2q_j²)) (numpy twin).
    want = np.array([numpy_basis(c, list(approx.centres), list(approx.widths))[r]
                     for r, c in enumerate(approx.rule_centres())])
    np.testing.assert_allclose(np.diag(lam), want, rtol=1e-13)  # round-off only


def test_width_rule_crossing_half() -> None:
    s = FuzzySettings(input_ranges=((0.0, 2.0),), n_sets=3)
    q = s.widths()[0][0]
    # Spacing 1: the neighbouring memberships cross at 0.5 at the midpoint.
    assert math.exp(-(0.5**2) / (2 * q * q)) == pytest.approx(0.5, rel=1e-14)
    s2 = FuzzySettings(input_ranges=((0.0, 2.0),), n_sets=3, width_rule="spacing")
    assert s2.widths()[0][0] == pytest.approx(1.0, rel=1e-15)


# --------------------------------------------------------------------------------------------
# Least squares
# --------------------------------------------------------------------------------------------


def test_fit_of_constant_is_exact() -> None:
    approx = FuzzyApproximator(FuzzySettings(input_ranges=((-1.0, 1.0), (-2.0, 2.0)), n_sets=4))
    x = approx.sample_region(500, seed=3)
    fit = approx.fit_least_squares(x, np.full(500, 2.5))
    # Partition of unity: ω = 2.5·1 is exact; lstsq round-off ~1e-14.
    assert fit.max_error < 1e-12
    y = approx.evaluate(approx.sample_region(50, seed=4), fit.weights)
    np.testing.assert_allclose(y, 2.5, rtol=1e-12)


def test_fit_error_decreases_as_sets_grow() -> None:
    def target(x: np.ndarray) -> np.ndarray:
        return np.sin(2.0 * x[:, 0]) * np.cos(x[:, 1]) + 0.3 * x[:, 0] ** 2

    errors = []
    for n in (3, 5, 9, 13):
        approx = FuzzyApproximator(
            FuzzySettings(input_ranges=((-1.0, 1.0), (-1.5, 1.5)), n_sets=n, max_rules=200)
        )
        fit_x = approx.sample_region(3000, seed=1)
        chk_x = approx.sample_region(3000, seed=2)
        fit = approx.fit_least_squares(
            fit_x, target(fit_x), check_samples=chk_x, check_targets=target(chk_x)
        )
        errors.append(float(fit.max_error))
        assert fit.n_samples == 3000
    print("FLS max error on an independent sample, n_sets 3/5/9/13:", errors)
    assert all(b < a for a, b in zip(errors, errors[1:], strict=False))
    # Smooth target, spacing 1.0 → 0.17: a >10x drop (measured ≈ 14x) shows convergence.
    assert errors[-1] < errors[0] / 10.0


# --------------------------------------------------------------------------------------------
# Adaptive laws
# --------------------------------------------------------------------------------------------


def random_basis_inputs(n_steps: int, h_sets: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    approx = FuzzyApproximator(FuzzySettings(input_ranges=((-1.0, 1.0),), n_sets=h_sets))
    rng = np.random.default_rng(seed)
    lam = approx.basis_values(rng.uniform(-1.5, 1.5, size=(n_steps, 1)))
    return lam, rng.standard_normal(n_steps) * 50.0


def test_projection_keeps_weights_in_ball_long_random_run() -> None:
    s = FuzzySettings(input_ranges=((-1.0, 1.0),), n_sets=6, weight_gain=40.0, weight_bound=2.0)
    om = ca.SX.sym("om", 6)
    lam_s = ca.SX.sym("lam", 6)
    phi_s = ca.SX.sym("phi")
    upd = ca.Function("upd", [om, lam_s, phi_s], [weight_update(om, lam_s, phi_s, s, DT)])
    lam, phi = random_basis_inputs(20_000, 6, seed=11)
    traj = np.asarray(upd.mapaccum("run", lam.shape[0])(np.zeros(6), lam.T, phi))
    norms = np.linalg.norm(traj, axis=0)
    # ‖Π_M(v)‖ = ‖v‖·M/‖v‖ = M up to one rounding of the scale: 1e-14 relative.
    assert norms.max() <= 2.0 * (1.0 + 1e-14)
    assert norms.max() > 1.99  # the run does push against the bound


def test_radial_projection_is_nonexpansive_towards_ideal_weights() -> None:
    v = ca.SX.sym("v", 5)
    proj = ca.Function("proj", [v], [radial_projection(v, 1.5)])
    rng = np.random.default_rng(5)
    for _ in range(500):
        star = rng.standard_normal(5)
        star *= rng.uniform(0.0, 1.5) / np.linalg.norm(star)  # ideal weights inside the ball
        vv = rng.standard_normal(5) * rng.uniform(0.1, 5.0)
        pv = np.asarray(proj(vv)).ravel()
        assert np.linalg.norm(pv - star) <= np.linalg.norm(vv - star) * (1 + 1e-14)
        if np.linalg.norm(vv) <= 1.5:
            assert np.array_equal(pv, vv)  # identity inside: M/M == 1 exactly


def test_radial_projection_is_differentiable_at_rest() -> None:
    # Inside the ball the projection is the identity, so its Jacobian there is I; at v = 0
    # (the zero initial weights a mode analysis linearises at) it must be I, not 0/0.
    v = ca.SX.sym("v", 4)
    jac = ca.Function("projection_jacobian", [v], [ca.jacobian(radial_projection(v, 2.0), v)])
    assert np.array_equal(np.asarray(jac(np.zeros(4))), np.eye(4))
    out = np.array([3.0, 0.0, 0.0, 4.0])  # ‖v‖ = 5 > M: d(vM/‖v‖)/dv = (M/‖v‖)(I − v̂v̂ᵀ)
    want = 2.0 / 5.0 * (np.eye(4) - np.outer(out, out) / 25.0)
    assert np.allclose(np.asarray(jac(out)), want, rtol=0, atol=1e-15)


def test_discrete_projection_is_first_order_continuous_operator() -> None:
    s = FuzzySettings(input_ranges=((-1.0, 1.0),), n_sets=4, weight_gain=3.0, weight_bound=1.0)
    om = ca.SX.sym("om", 4)
    lam_s = ca.SX.sym("lam", 4)
    phi_s = ca.SX.sym("phi")
    rate = ca.Function("rate", [om, lam_s, phi_s], [weight_rate(om, lam_s, phi_s, s)])
    omega = np.array([0.6, 0.0, 0.8, 0.0])  # on the sphere ‖ω‖ = M = 1
    lam = np.array([0.4, 0.3, 0.2, 0.1])
    phi = 2.0  # ωᵀλφ > 0: points outward, so the operator removes the radial part
    y_cont = np.asarray(rate(omega, lam, phi)).ravel()
    assert abs(omega @ y_cont) < 1e-14  # tangential
    errs = []
    for dt in (1e-3, 5e-4):
        step = ca.Function("u", [om, lam_s, phi_s], [weight_update(om, lam_s, phi_s, s, dt)])
        y_disc = (np.asarray(step(omega, lam, phi)).ravel() - omega) / dt
        errs.append(np.linalg.norm(y_disc - y_cont))
    # First-order agreement: the error halves with dt (ratio 2 ± 5 % for O(dt²) terms).
    assert errs[0] < 1e-2
    assert errs[0] / errs[1] == pytest.approx(2.0, rel=0.05)
    # Inward update: the operator leaves it alone.
    y_in = np.asarray(rate(omega, lam, -phi)).ravel()
    np.testing.assert_allclose(y_in, 3.0 * lam * (-phi), rtol=1e-15)


def test_sigma_modification_bounds_weights() -> None:
    sigma, gain = 0.5, 40.0
    s = FuzzySettings(input_ranges=((-1.0, 1.0),), n_sets=6, weight_gain=gain,
                      weight_bound=1.0, weight_mode="sigma", weight_sigma=sigma)
    om = ca.SX.sym("om", 6)
    lam_s = ca.SX.sym("lam", 6)
    phi_s = ca.SX.sym("phi")
    upd = ca.Function("upd", [om, lam_s, phi_s], [weight_update(om, lam_s, phi_s, s, DT)])
    lam, phi = random_basis_inputs(20_000, 6, seed=12)
    phi = np.abs(phi)  # a persistent one-signed drive: pure gradient adaptation drifts
    traj = np.asarray(upd.mapaccum("run", lam.shape[0])(np.zeros(6), lam.T, phi))
    norms = np.linalg.norm(traj, axis=0)
    bound = np.abs(phi).max() / sigma  # ‖λ‖ ≤ 1 ⇒ ‖ω‖ ≤ sup|φ|/σ (module notes)
    assert norms.max() <= bound * (1 + 1e-12)
    # Without leakage the same drive makes ‖ω‖ grow like Γ Σ λφ dt: far beyond the bound.
    drift = np.linalg.norm(gain * DT * (lam * phi[:, None]).sum(axis=0))
    assert drift > 1.5 * norms.max()


def test_alpha_update_matches_formula_and_stays_in_bounds() -> None:
    s = FuzzySettings(input_ranges=((-1.0, 1.0),), alpha_gain=200.0, alpha_bound=3.0,
                      alpha_sigma=0.2)
    a = ca.SX.sym("a")
    ph = ca.SX.sym("phi")
    upd = ca.Function("upd", [a, ph], [alpha_update(a, ph, s, DT)])
    rng = np.random.default_rng(9)
    phis = rng.standard_normal(5000) * 0.5
    traj = np.asarray(upd.mapaccum("run", 5000)(0.0, phis)).ravel()
    assert traj.min() >= 0.0 and traj.max() <= 3.0
    prev = np.concatenate([[0.0], traj[:-1]])
    want = np.clip(prev + DT * 200.0 * (np.abs(phis) - 0.2 * prev), 0.0, 3.0)
    np.testing.assert_allclose(traj, want, rtol=1e-14, atol=1e-15)  # same formula, round-off
    rate = ca.Function("r", [a, ph], [alpha_rate(a, ph, s)])
    assert float(rate(3.0, 1.0)) == 0.0  # at the upper bound, outward: stopped
    assert float(rate(1.0, -0.5)) == pytest.approx(200.0 * (0.5 - 0.2))
    vr = ca.Function("v", [a, ph], [robust_term(a, ph, 0.01)])
    assert float(vr(2.0, 0.003)) == pytest.approx(2.0 * math.tanh(2.0 * 0.003 / 0.01))


def test_lyapunov_matrix_against_hand_solution() -> None:
    K = chen_k2(0.2)
    A = np.array([[0.0, 1.0], [-K[0], -K[1]]])
    np.testing.assert_allclose(lyapunov_matrix(A, np.eye(2)), p_analytic(K), rtol=1e-12)
    A3 = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-6.0, -11.0, -6.0]])  # roots −1, −2, −3
    Q = np.diag([1.0, 2.0, 3.0])
    P = lyapunov_matrix(A3, Q)
    # Residual relative to ‖Q‖: a backward-stable solver leaves ~1e-15.
    assert np.abs(A3.T @ P + P @ A3 + Q).max() < 1e-12
    assert np.linalg.eigvalsh(P).min() > 0.0
    with pytest.raises(DesignError, match="left half plane"):
        lyapunov_matrix(np.array([[0.0, 1.0], [1.0, -1.0]]), np.eye(2))
    with pytest.raises(ParameterError, match="Q0"):
        lyapunov_matrix(A, -np.eye(2))


# --------------------------------------------------------------------------------------------
# Composite law
# --------------------------------------------------------------------------------------------


def random_points(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.uniform(-0.5, 0.5, size=(n, 4)), rng.uniform(-1.0, 1.0, size=(n, 6))


@pytest.mark.parametrize("limits", [None, (np.array([-1.0, -2.0]), np.array([1.5, 0.5]))])
def test_step_without_terms_equals_nominal(limits) -> None:
    nom = standin(0.5, limits)
    rl = build_robust_law(nom, demo_settings(), dt=DT, use_fls=False, use_robust=False)
    assert rl.n_adaptive_states == 0 and rl.step.name() == "rmpc_robust_step"
    assert rl.step.name_in() == ["adaptive_state", "x", "w", "p"]
    assert rl.step.name_out() == ["adaptive_state_next", "u"]
    xs, ws = random_points(200, 1)
    for x, w in zip(xs, ws, strict=True):
        _, u = rl.step(np.zeros(0), x, w, np.zeros(0))
        assert np.array_equal(np.asarray(u), np.asarray(nom.law(x, w, np.zeros(0))))


def test_step_matches_independent_computation() -> None:
    T = 0.5
    nom = standin(T)
    s = demo_settings(weight_bound=0.7)
    rl = build_robust_law(nom, s, fls_inputs=first_two, dt=DT)
    K = chen_k2(T)
    P = p_analytic(K)
    for Pi in rl.P_matrices:
        np.testing.assert_allclose(Pi, P, rtol=1e-12)  # Lyapunov solver vs hand solution
    h = rl.n_rules
    assert h == 25 and rl.n_adaptive_states == 2 * h + 2
    approx = FuzzyApproximator(s)
    rng = np.random.default_rng(3)
    xs, ws = random_points(30, 2)
    for x, w in zip(xs, ws, strict=True):
        state = np.concatenate([rng.normal(0, 0.2, 2 * h), rng.uniform(0, 2, 2)])
        s_next, u = rl.step(state, x, w, np.zeros(0))
        om = state[: 2 * h].reshape(2, h).T
        al = state[2 * h :]
        e = np.array([[x[0] - w[0], x[2] - w[1]], [x[1] - w[3], x[3] - w[4]]])
        phi = e @ P[-1]
        lam = numpy_basis(x[:2], list(approx.centres), list(approx.widths))
        corr = K @ e.T - w[[2, 5]] + om.T @ lam + al * np.tanh(al * phi / s.eta)
        u_want = -np.linalg.solve(B0, corr)
        om_next = om + DT * s.weight_gain * np.outer(lam, phi)
        om_next *= s.weight_bound / np.maximum(np.linalg.norm(om_next, axis=0), s.weight_bound)
        al_next = np.clip(al + DT * s.alpha_gain * (np.abs(phi) - s.alpha_sigma * al), 0, 5.0)
        # Same arithmetic in a different order: agreement to ~1e-13 of the magnitudes.
        np.testing.assert_allclose(np.asarray(u).ravel(), u_want, rtol=1e-10, atol=1e-12)
        want_state = np.concatenate([om_next.T.ravel(), al_next])
        np.testing.assert_allclose(np.asarray(s_next).ravel(), want_state, rtol=1e-10,
                                   atol=1e-13)
        w_split, a_split = rl.split_state(state)
        assert np.array_equal(w_split, om) and np.array_equal(a_split, al)


def test_saturation_applies_to_the_sum() -> None:
    limits = (np.array([-0.2, -0.3]), np.array([0.25, 0.1]))
    nom = standin(0.5, limits)
    rl = build_robust_law(nom, demo_settings(alpha0=5.0), fls_inputs=first_two, dt=DT)
    xs, ws = random_points(100, 4)
    us = np.array([np.asarray(rl.step(rl.initial_state, x, w, np.zeros(0))[1]).ravel()
                   for x, w in zip(xs, ws, strict=True)])
    assert np.all(us >= limits[0]) and np.all(us <= limits[1])
    assert np.any(us == limits[0]) and np.any(us == limits[1])  # the clip is active


def test_composite_reduces_tracking_error_under_plant_disturbance() -> None:
    nom = standin(0.5)
    s = demo_settings()
    runs = {}
    for name, (fls, rob) in {"nominal": (False, False), "fls": (True, False),
                             "robust": (False, True), "composite": (True, True)}.items():
        rl = build_robust_law(nom, s, fls_inputs=first_two, dt=DT, use_fls=fls, use_robust=rob)
        t, e, final = simulate(rl, d_gain=1.0)
        runs[name] = (float(np.sum(e**2) * DT), float(np.abs(e[:, -1]).max()), final, rl)
    figures = {k: f"∫‖e‖²={v[0]:.3g} m²s, |e(T)|={v[1]:.3g} m" for k, v in runs.items()}
    print("tracking under plant disturbance:", figures)
    j_nom, j_all = runs["nominal"][0], runs["composite"][0]
    # The nominal law leaves e ≈ d/K0 ≈ 0.075 m (d ≈ 1 m/s², K0 = 13.3 1/s²).  Each term must
    # remove most of it; we demand 10x (measured ≈ 100x-600x), so the check is about the
    # effect, not the tuning.
    assert runs["fls"][0] < j_nom / 10.0
    assert runs["robust"][0] < j_nom / 10.0
    assert j_all < j_nom / 10.0
    assert runs["composite"][1] < runs["nominal"][1] / 10.0
    rl = runs["composite"][3]
    weights, alpha = rl.split_state(runs["composite"][2])
    assert np.all(np.linalg.norm(weights, axis=0) <= s.weight_bound * (1 + 1e-14))
    assert np.all((alpha >= 0.0) & (alpha <= s.alpha_bound))


def test_composite_does_not_degrade_without_disturbance() -> None:
    nom = standin(0.5)
    j = {}
    for name, on in {"nominal": False, "composite": True}.items():
        rl = build_robust_law(nom, demo_settings(), fls_inputs=first_two, dt=DT, use_fls=on,
                              use_robust=on)
        _, e, _ = simulate(rl, d_gain=0.0)
        j[name] = float(np.sum(e**2) * DT)
    print("tracking without disturbance (sample-and-hold error only):", j)
    # Only the 1 ms hold error is left (|e| ~ 1e-5 m).  Allowed degradation: 10 % (the
    # adaptation acts on that hold error; measured: it even reduces it).
    assert j["composite"] <= 1.10 * j["nominal"]


def test_composite_on_derived_rmpc_law() -> None:
    from ehas.design.lie import ControlAffineSystem
    from ehas.design.rmpc import derive_rmpc

    x = ca.SX.sym("x", 4)
    u = ca.SX.sym("u", 2)
    sys = ControlAffineSystem(x=x, u=u, p=ca.SX(0, 1),
                              f=ca.vertcat(x[2], x[3], 0, 0),
                              g=ca.vertcat(ca.SX.zeros(2, 2), ca.SX(ca.DM(B0))),
                              h=x[:2])
    nom = derive_rmpc(sys, 0.5)
    ref = standin(0.5)
    xs, ws = random_points(20, 8)
    for xx, ww in zip(xs, ws, strict=True):
        # Independent derivations of the same law: agree to round-off of the 2x2 solve.
        np.testing.assert_allclose(np.asarray(nom.law(xx, ww, np.zeros(0))),
                                   np.asarray(ref.law(xx, ww, np.zeros(0))),
                                   rtol=1e-9, atol=1e-9)
    j = {}
    for on in (False, True):
        rl = build_robust_law(nom, demo_settings(), fls_inputs=first_two, dt=DT, use_fls=on,
                              use_robust=on)
        _, e, _ = simulate(rl, d_gain=1.0, tf=5.0)
        j[on] = float(np.sum(e**2) * DT)
    print("derived RMPC law under disturbance, ∫‖e‖² nominal/composite:", j)
    assert j[True] < j[False] / 10.0  # as in the stand-in test


def test_step_exports_to_c_and_matches(tmp_path) -> None:
    if shutil.which("gcc") is None:
        pytest.skip("no C compiler")
    rl = build_robust_law(standin(0.5), demo_settings(), fls_inputs=first_two, dt=DT)
    assert not rl.step.has_free() and rl.step.is_a("SXFunction")
    cg = ca.CodeGenerator("robust_step.c", {"with_header": True})
    cg.add(rl.step)
    cg.generate(str(tmp_path) + "/")
    lib = tmp_path / "robust_step.so"
    subprocess.run(["gcc", "-O1", "-fPIC", "-shared", str(tmp_path / "robust_step.c"), "-o",
                    str(lib)], check=True, capture_output=True)
    ext = ca.external("rmpc_robust_step", str(lib))
    rng = np.random.default_rng(0)
    xs, ws = random_points(10, 6)
    for x, w in zip(xs, ws, strict=True):
        st = np.concatenate([rng.normal(0, 0.3, 50), rng.uniform(0, 2, 2)])
        for a, b in zip(rl.step(st, x, w, np.zeros(0)), ext(st, x, w, np.zeros(0)),
                        strict=True):
            # Same operations compiled by gcc vs the CasADi VM: ulp-level differences.
            np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-12, atol=1e-14)


# --------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        (dict(n_sets=1), "n_sets"),
        (dict(input_ranges=((1.0, 1.0),)), "input_ranges"),
        (dict(input_ranges=((0.0, math.nan),)), "input_ranges"),
        (dict(weight_bound=0.0), "weight_bound"),
        (dict(weight_mode="clip"), "weight_mode"),
        (dict(weight_mode="sigma"), "weight_sigma"),
        (dict(eta=-1.0), "eta"),
        (dict(alpha_gain=0.0), "alpha_gain"),
        (dict(alpha0=6.0, alpha_bound=5.0), "alpha0"),
        (dict(alpha_sigma=-0.1), "alpha_sigma"),
        (dict(crossing_level=1.0), "crossing_level"),
        (dict(width_rule="wide"), "width_rule"),
        (dict(n_sets=(3, 3, 3)), "n_sets"),
        (dict(n_sets=70, max_rules=4096), "max_rules"),
    ],
)
def test_settings_validation(kwargs, field) -> None:
    base = dict(input_ranges=((-1.0, 1.0), (0.0, 1.0)))
    base.update(kwargs)
    with pytest.raises(ParameterError, match=field):
        FuzzySettings(**base)


def test_build_validation() -> None:
    nom = standin(0.5)
    with pytest.raises(ParameterError, match="dt"):
        build_robust_law(nom, demo_settings(), fls_inputs=first_two, dt=0.0)
    with pytest.raises(ParameterError, match="fls_inputs"):
        build_robust_law(nom, demo_settings(), dt=DT)  # default inputs: 4 states, 2 ranges
    with pytest.raises(ParameterError, match="weight_sigma"):
        build_robust_law(nom, demo_settings(weight_mode="sigma", weight_sigma=1.0,
                                            weight_gain=2000.0), fls_inputs=first_two, dt=DT)
    with pytest.raises(ParameterError, match="alpha_sigma"):
        build_robust_law(nom, demo_settings(alpha_sigma=2.0), fls_inputs=first_two, dt=DT)
    bad = StandInLaw(**{**nom.__dict__, "gains": (np.array([1.0, -1.0]),) * 2})
    with pytest.raises(DesignError, match="output 0"):
        build_robust_law(bad, demo_settings(), fls_inputs=first_two, dt=DT)
    with pytest.raises(ParameterError, match="Q0"):
        build_robust_law(nom, demo_settings(), fls_inputs=first_two, dt=DT, Q0=-1.0)
