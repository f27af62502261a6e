"""Tests of ehas.design.fullcar.baselines: passive, skyhook, LQR and the stationary RMS bound."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
import scipy.linalg as sla

from ehas.design.fullcar.baselines import (
    LQR,
    Passive,
    RideWeights,
    Skyhook,
    critical_skyhook,
    discrete_lqr_gain,
    lqr_gain,
    performance_weights,
    stationary_rms,
)
from ehas.design.fullcar.force_loop import for_plant
from ehas.errors import DesignError, ParameterError
from ehas.models.params import load_preset
from ehas.models.plant import Plant
from ehas.models.road import ISO8608_CLASSES, iso8608_road, ou_coefficients
from ehas.models.vehicle import PERFORMANCE_NAMES, FullCar
from ehas.solvers.integrate import SimulationSettings, simulate

SEED = load_preset("seed")
A_, B_, L_ = 1.4, 1.7, 1.5
T = np.array([[1, -A_, L_ / 2], [1, -A_, -L_ / 2], [1, B_, L_ / 2], [1, B_, -L_ / 2]])


# ---------------------------------------------------------------------------------------
# passive and skyhook
# ---------------------------------------------------------------------------------------
def test_passive_law_is_zero_and_has_no_state() -> None:
    law = Passive().force_law()
    _, force = law(np.zeros(0), np.ones(14), np.ones(4))
    np.testing.assert_array_equal(np.array(force).ravel(), np.zeros(4))
    assert Passive().initial_law_state().size == 0


def test_skyhook_uses_the_absolute_corner_velocity() -> None:
    rng = np.random.default_rng(42)
    xb = rng.normal(size=14)
    sky = Skyhook(SEED, gain=3000.0)
    _, force = sky.force_law()(np.zeros(0), xb, rng.normal(size=4))
    # ż_c = T [ż, θ̇, φ̇] (absolute body velocity at the corner, eq. 4), by hand; not the
    # deflection rate ż_c − ż_u, which would make it a plain damper.
    expected = -3000.0 * T @ xb[7:10]
    np.testing.assert_allclose(np.array(force).ravel(), expected, rtol=1e-14)
    assert not np.allclose(expected, -3000.0 * (T @ xb[7:10] - xb[10:14]))


def test_critical_skyhook_gain_of_the_seed() -> None:
    c = critical_skyhook(SEED)
    # docs/theory/equations.md §9: ≈ 4.6 kN·s/m; 2√(k m/4) = 4582.6 N·s/m.
    assert c == pytest.approx(4.6e3, rel=0.01)
    # Second method: a quarter of the body on one spring, with c as its only damper, has
    # a double real eigenvalue (ζ = 1).
    m, k = 1500.0 / 4, 14000.0
    lam = np.linalg.eigvals(np.array([[0, 1], [-k / m, -c / m]]))
    assert np.all(np.abs(lam.imag) < 1e-6 * np.abs(lam))          # real (rounding only)
    assert lam[0].real == pytest.approx(lam[1].real, rel=1e-6)     # repeated root
    assert Skyhook(SEED).gain == c


def test_skyhook_on_the_eh_plant_is_a_cascade() -> None:
    plant = Plant(SEED, "eh")
    ctrl = for_plant(Skyhook(SEED), plant)
    assert ctrl.name == "skyhook"
    assert for_plant(Skyhook(SEED), Plant(SEED, "ideal")).name == "skyhook@ideal"
    assert ctrl.input_names == ("plant_state", "road") and ctrl.output_names == ("command",)
    law = ctrl.step_function()
    assert law.size1_in(1) == 22 and law.size1_out(1) == 4
    # At rest the cascade commands nothing.
    _, cmd = law(ctrl.initial_state(), plant.rest_state(), np.zeros(4))
    np.testing.assert_allclose(np.array(cmd).ravel(), 0.0, atol=1e-15)


# ---------------------------------------------------------------------------------------
# LQR
# ---------------------------------------------------------------------------------------
def lqr_problem():
    car = FullCar(SEED.vehicle)
    lin = car.linear()
    qx, r, s = performance_weights(car, RideWeights())
    return lin, qx, r, s


def test_performance_weights_are_the_quadratic_form_of_the_outputs() -> None:
    car = FullCar(SEED.vehicle)
    qx, r, s = performance_weights(car, RideWeights())
    c_z, d_zu, _ = car.linear_performance()
    rng = np.random.default_rng(0)
    x, u = rng.normal(size=14), rng.normal(size=4) * 1e3
    z = c_z @ x + d_zu @ u
    w = RideWeights().vector()
    # zᵀWz = xᵀQx + 2xᵀSu + uᵀRu (expansion); 1e-12 relative rounding.
    assert x @ qx @ x + 2 * x @ s @ u + u @ r @ u == pytest.approx(np.sum(w * z**2), rel=1e-12)
    assert w[0] == 1.0 and w[3] == pytest.approx(1 / 0.04**2) and w[-1] == pytest.approx(1e-6
                                                                                         / 9)


def test_continuous_lqr_solves_the_riccati_equation_and_its_cost_is_lyapunov() -> None:
    lin, qx, r, s = lqr_problem()
    k, p = lqr_gain(lin.A, lin.B, qx, r, s)
    # CARE: AᵀP + PA − (PB + S) R⁻¹ (BᵀP + Sᵀ) + Q = 0, and K = R⁻¹(BᵀP + Sᵀ).
    res = lin.A.T @ p + p @ lin.A - (p @ lin.B + s) @ np.linalg.solve(r, lin.B.T @ p + s.T) + qx
    # Relative to ‖Q‖: the residual of a backward-stable Schur solver is ~1e-12 there.
    assert np.max(np.abs(res)) < 1e-8 * np.max(np.abs(qx))
    np.testing.assert_allclose(k, np.linalg.solve(r, lin.B.T @ p + s.T), rtol=1e-10)
    a_cl = lin.A - lin.B @ k
    assert np.max(np.linalg.eigvals(a_cl).real) < 0
    # Second method: the cost-to-go of the closed loop from a Lyapunov equation equals P.
    q_cl = qx - s @ k - k.T @ s.T + k.T @ r @ k
    x_cost = sla.solve_continuous_lyapunov(a_cl.T, -q_cl)
    np.testing.assert_allclose(x_cost, p, rtol=1e-6, atol=1e-8 * np.max(np.abs(p)))
    # LQR beats a perturbed gain on the same initial state (optimality).
    x0 = np.linspace(-0.01, 0.01, 14)
    k_bad = 1.1 * k
    a_bad = lin.A - lin.B @ k_bad
    q_bad = qx - s @ k_bad - k_bad.T @ s.T + k_bad.T @ r @ k_bad
    assert x0 @ sla.solve_continuous_lyapunov(a_bad.T, -q_bad) @ x0 > x0 @ p @ x0


def test_lqr_on_casadi_matrices_equals_lqr_on_hand_built_matrices() -> None:
    # Sanity of the A/B that CasADi derives: scipy's gain on a hand-built model is the same.
    lin, qx, r, s = lqr_problem()
    mass = np.diag([1500.0, 2100.0, 450.0, 45.0, 45.0, 45.0, 45.0])
    coupling = np.hstack([T, -np.eye(4)])
    stiff = 14000.0 * coupling.T @ coupling + np.diag([0, 0, 0] + [240000.0] * 4)
    damp = 1600.0 * coupling.T @ coupling
    a = np.block([[np.zeros((7, 7)), np.eye(7)],
                  [-np.linalg.solve(mass, stiff), -np.linalg.solve(mass, damp)]])
    b = np.vstack([np.zeros((7, 4)), np.linalg.solve(mass, np.vstack([T.T, -np.eye(4)]))])
    k_hand, _ = lqr_gain(a, b, qx, r, s)
    k_ca, _ = lqr_gain(lin.A, lin.B, qx, r, s)
    # 1e-7: the Riccati solution amplifies ~1e-13 matrix differences by its condition.
    np.testing.assert_allclose(k_ca, k_hand, rtol=1e-7, atol=1e-7 * np.max(np.abs(k_hand)))


def test_discrete_lqr_tends_to_the_continuous_gain() -> None:
    lin, qx, r, s = lqr_problem()
    k_c, _ = lqr_gain(lin.A, lin.B, qx, r, s)
    errs = []
    for dt in (1e-3, 1e-4, 1e-5):
        k_d, _ = discrete_lqr_gain(lin.A, lin.B, qx, r, s, dt)
        errs.append(np.linalg.norm(k_d - k_c) / np.linalg.norm(k_c))
    # The sampled-data gain differs from the continuous one by O(dt) (measured 7.5e-2,
    # 7.6e-3, 7.6e-4): each tenfold reduction of dt shrinks the gap 10× ± 20 %.
    assert errs[0] / errs[1] == pytest.approx(10.0, rel=0.2)
    assert errs[1] / errs[2] == pytest.approx(10.0, rel=0.2)
    assert errs[2] < 1e-3                                          # dt = 10 µs
    lqr = LQR(SEED)
    np.testing.assert_allclose(lqr.gain, discrete_lqr_gain(lin.A, lin.B, qx, r, s, 1e-3)[0])
    assert np.max(np.abs(np.linalg.eigvals(sla.expm(lqr.closed_loop() * 1e-3)))) < 1


def test_lqr_law_is_minus_k_x() -> None:
    lqr = LQR(SEED, discrete=False)
    xb = np.random.default_rng(9).normal(size=14)
    _, force = lqr.force_law()(np.zeros(0), xb, np.zeros(4))
    np.testing.assert_allclose(np.array(force).ravel(), -lqr.gain @ xb, rtol=1e-12)


# ---------------------------------------------------------------------------------------
# stationary RMS
# ---------------------------------------------------------------------------------------
def frequency_domain_rms(gain: np.ndarray, road_class: str, speed: float) -> np.ndarray:
    """RMS of the performance outputs by integrating their PSD (a second method).

    Per track, the output is H(jω) = M_front(jω) + M_rear(jω) e^{−jωτ} times the road
    height, with M(s) = C_x (sI − A_cl)⁻¹ E + D_zq; the OU road has the two-sided PSD
    b²/(a² + ω²) per rad/s over 2π.  The left and right tracks are independent.
    """
    car = FullCar(SEED.vehicle)
    lin = car.linear()
    c_z, d_zu, d_zq = car.linear_performance()
    a_cl = lin.A - lin.B @ gain
    c_x = c_z - d_zu @ gain
    lam, vec = np.linalg.eig(a_cl)
    left = (c_x @ vec)[:7]                             # accelerations and strokes only
    right = np.linalg.solve(vec, lin.E)
    a, b = ou_coefficients(ISO8608_CLASSES[road_class], speed)
    tau = SEED.vehicle.wheelbase / speed
    w = np.linspace(0.0, 1500.0, 75_001)               # dω = 0.02 rad/s ≪ 2π/τ = 40 rad/s
    resp = 1.0 / (1j * w[:, None] - lam[None, :])      # (n_w, 14) modal responses
    m = (resp[:, None, :] * left[None]) @ right + d_zq[None, :7]
    delay = np.exp(-1j * w * tau)[:, None]
    h_left = m[:, :, 0] + m[:, :, 2] * delay
    h_right = m[:, :, 1] + m[:, :, 3] * delay
    psd = b * b / (a * a + w**2)
    integrand = (np.abs(h_left) ** 2 + np.abs(h_right) ** 2) * psd[:, None]
    var = 2.0 * np.trapezoid(integrand, w, axis=0) / (2 * np.pi)  # ω < 0 mirrors ω > 0
    return np.sqrt(var)


@pytest.mark.parametrize("which", ["lqr", "passive"])
def test_stationary_rms_equals_the_frequency_domain_integral(which: str) -> None:
    gain = LQR(SEED).gain if which == "lqr" else np.zeros((4, 14))
    exact = stationary_rms(SEED, gain, "C", 20.0)
    freq = frequency_domain_rms(gain, "C", 20.0)
    # Body accelerations and strokes (indices 0..6), whose PSDs fall like ω⁻⁴ above the
    # 12 Hz wheel hop.  1e-3: trapezoid error on resonances of half-width ≥ 4 rad/s at
    # dω = 0.02, plus the neglected tail above 1500 rad/s (measured agreement ≤ 6e-6).
    for i in range(7):
        assert exact[PERFORMANCE_NAMES[i]] == pytest.approx(freq[i], rel=1e-3), i
    assert exact["rms_heave_acc"] == exact["heave_acc"]
    assert exact["rms_tyre_load_1"] == pytest.approx(240000.0 * exact["tyre_deflection_1"])


def standard_error_of_rms(x: np.ndarray, dt: float, max_lag: float = 20.0) -> float:
    """Relative standard error of the RMS of a stationary Gaussian record.

    Var(σ̂²)/σ⁴ ≈ 2 τ_c / T_rec with τ_c = ∫ ρ(τ)² dτ over all lags (Bartlett), so the
    relative error of σ̂ is √(τ_c / (2 T_rec)).
    """
    n = x.size
    f = np.fft.rfft(x - x.mean(), 2 * n)
    acov = np.fft.irfft(np.abs(f) ** 2)[:n] / np.arange(n, 0, -1)
    rho = acov / acov[0]
    lags = int(max_lag / dt)
    tau_c = dt * (1.0 + 2.0 * np.sum(rho[1:lags] ** 2))
    return math.sqrt(tau_c / (2.0 * n * dt))


@pytest.mark.parametrize(("which", "duration"), [("lqr", 600.0), ("passive", 500.0)])
def test_stationary_rms_agrees_with_a_long_simulation(which: str, duration: float) -> None:
    plant = Plant(SEED, "ideal")
    outer = LQR(SEED) if which == "lqr" else Passive()
    gain = outer.gain if which == "lqr" else np.zeros((4, 14))
    dt = 1e-3                        # ideal actuators: no hydraulic modes, RK4 at 1 ms is
    settings = SimulationSettings(plant_dt=dt, control_dt=dt, chunk=5000)  # |λ|h < 0.1
    road = iso8608_road("C", 20.0, duration, dt, SEED.vehicle.wheelbase, seed=2026)
    res = simulate(plant, for_plant(outer, plant), road, settings)
    keep = res.time > 5.0            # the run starts at rest; the transient decays in ~1 s
    record = {"heave_acc": res.signals["body_acc"][keep, 0],
              "pitch_acc": res.signals["body_acc"][keep, 1],
              "roll_acc": res.signals["body_acc"][keep, 2],
              "stroke_1": res.signals["strokes"][keep, 0],
              "stroke_3": res.signals["strokes"][keep, 2]}
    exact = stationary_rms(SEED, gain, "C", 20.0)
    for name, x in record.items():
        se = standard_error_of_rms(x, dt)
        # The record is long enough that 5 % is at least three standard errors (measured
        # SE 0.7-1.5 %; the strokes, with the longest correlation, set the length).  Known
        # bias: stationary_rms treats the 1 kHz sampled gain as continuous feedback; for
        # LQR roll this costs ~2 % (about 0.8 % at 10 kHz).
        assert 3 * se < 0.05, (name, se)
        assert np.sqrt(np.mean(x**2)) == pytest.approx(exact[name], rel=0.05), name


# ---------------------------------------------------------------------------------------
# bad input
# ---------------------------------------------------------------------------------------
def test_bad_inputs_raise_typed_errors() -> None:
    with pytest.raises(ParameterError, match=r"Skyhook\.gain = -1"):
        Skyhook(SEED, gain=-1.0)
    with pytest.raises(ParameterError, match=r"Skyhook\.gain = nan"):
        Skyhook(SEED, gain=float("nan"))
    with pytest.raises(ParameterError, match=r"RideWeights.stroke.*0"):
        RideWeights(stroke=0.0)
    with pytest.raises(ParameterError, match=r"'Z'"):
        stationary_rms(SEED, np.zeros((4, 14)), "Z", 20.0)
    with pytest.raises(ParameterError, match=r"speed.*-3"):
        stationary_rms(SEED, np.zeros((4, 14)), "C", -3.0)
    # A destabilising gain (positive feedback on the heave velocity) has no stationary RMS.
    bad = np.zeros((4, 14))
    bad[:, 7] = -2e4
    with pytest.raises(DesignError, match="not stable"):
        stationary_rms(SEED, bad, "C", 20.0)
    lin, qx, r, s = lqr_problem()
    # An unstable, uncontrollable pair (A + 10 I, B = 0) has no stabilising solution.
    unstable = lin.A + 10.0 * np.eye(14)
    with pytest.raises(DesignError, match="continuous LQR"):
        lqr_gain(unstable, np.zeros_like(lin.B), qx, r, s)
    with pytest.raises(DesignError, match="discrete LQR.*spectral radius"):
        discrete_lqr_gain(unstable, np.zeros_like(lin.B), qx, r, s, 1e-3)


def test_casadi_law_of_lqr_through_for_plant_matches_gain() -> None:
    plant = Plant(SEED, "ideal")
    ctrl = for_plant(LQR(SEED), plant)
    x = np.random.default_rng(4).normal(size=14)
    _, u = ctrl.step_function()(np.zeros(0), x, np.zeros(4))
    np.testing.assert_allclose(np.array(u).ravel(), -LQR(SEED).gain @ x, rtol=1e-12)
    assert isinstance(ctrl.step_function(), ca.Function) and ctrl.exportable
