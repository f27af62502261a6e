"""Contract of ehas.design.fullcar.baselines against independent expectations.

Passive is zero force; skyhook's force is −c_sky ż_c with ż_c = T [ż, θ̇, φ̇] typed out; the
LQR gains are scipy's Riccati solutions on the model's own linear matrices (the discrete one
with the sampled-data cost integrated by quadrature, not by Van Loan's exponential); the
stationary RMS of every performance output against the integral of its power spectrum; every
refusal word for word.  Most checks run on a car with four different corners, so that a
corner or a column taken for another shows.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
import scipy.linalg as sla
import scipy.signal as ssig

from ehas.design.fullcar.baselines import (
    LQR,
    TUNED_LQR_WEIGHTS,
    Passive,
    RideWeights,
    Skyhook,
    critical_skyhook,
    discrete_lqr_gain,
    lqr_gain,
    performance_weights,
    stationary_rms,
)
from ehas.errors import DesignError, ParameterError
from ehas.models.params import load_preset
from ehas.models.road import ISO8608_CLASSES, ou_coefficients
from ehas.models.vehicle import PERFORMANCE_NAMES, FullCar

SEED = load_preset("seed")
CORNERS = SEED.replace(vehicle={
    "front_distance": 1.2, "rear_distance": 1.6, "track_width": 1.6,
    "spring_stiffness": (12000.0, 14000.0, 16000.0, 18000.0),
    "damping": (1600.0, 1500.0, 1700.0, 1650.0),
    "tyre_stiffness": (240000.0, 220000.0, 260000.0, 250000.0)})
"""The seed car with four different corners and another geometry."""


def corner_matrix(a: float, b: float, track: float) -> np.ndarray:
    """ż_c = T [ż, θ̇, φ̇] for small angles (docs/theory/equations.md eq. 4), typed out."""
    h = track / 2
    return np.array([[1, -a, h], [1, -a, -h], [1, b, h], [1, b, -h]], float)


def model(params=CORNERS, weights: RideWeights | None = None):
    car = FullCar(params.vehicle)
    lin = car.linear()
    qx, r, s = performance_weights(car, weights or RideWeights())
    return lin, qx, r, s


def care_gain(a, b, q, r, s=None) -> np.ndarray:
    """K = R⁻¹(BᵀP + Sᵀ) from scipy's CARE."""
    if s is None:
        p = sla.solve_continuous_are(a, b, q, r)
        return np.linalg.solve(r, b.T @ p)
    p = sla.solve_continuous_are(a, b, q, r, s=s)
    return np.linalg.solve(r, b.T @ p + s.T)


def sampled_gain(a, b, q, r, s, dt: float) -> np.ndarray:
    """Sampled-data LQR by a second route: ZOH model from scipy.signal.cont2discrete, the
    cost ∫₀^dt e^{Fᵀt} W e^{Ft} dt by 12-point Gauss–Legendre quadrature (the integrand is
    entire; F's spectral radius times dt is 0.08 at 1 ms, 0.31 at 4 ms), then scipy's DARE."""
    n, m = b.shape
    ad, bd, *_ = ssig.cont2discrete((a, b, np.eye(n), np.zeros((n, m))), dt, method="zoh")
    f = np.zeros((n + m, n + m))
    f[:n, :n], f[:n, n:] = a, b
    w = np.block([[q, s], [s.T, r]])
    nodes, weights = np.polynomial.legendre.leggauss(12)
    wd = np.zeros_like(w)
    for node, weight in zip(0.5 * dt * (nodes + 1.0), 0.5 * dt * weights, strict=True):
        e = sla.expm(f * node)
        wd += weight * e.T @ w @ e
    wd = 0.5 * (wd + wd.T)
    qd, rd, sd = wd[:n, :n], wd[n:, n:], wd[:n, n:]
    p = sla.solve_discrete_are(ad, bd, qd, rd, s=sd)
    return np.linalg.solve(rd + bd.T @ p @ bd, bd.T @ p @ ad + sd.T)


# ---------------------------------------------------------------------------------------
# passive and the static-law plumbing
# ---------------------------------------------------------------------------------------
def test_passive_force_is_exactly_zero_and_its_law_has_the_protocol_signature() -> None:
    law = Passive().force_law()
    rng = np.random.default_rng(1)
    for _ in range(3):
        c_next, force = law(np.zeros(0), rng.normal(size=14), rng.normal(size=4))
        np.testing.assert_array_equal(np.array(force).ravel(), np.zeros(4))
        assert np.array(c_next).size == 0
    assert law.name() == "force_passive"
    assert law.name_in() == ["law_state", "body_state", "road"]
    assert law.name_out() == ["law_state_next", "force"]
    assert (law.size1_in(0), law.size1_in(1), law.size1_in(2)) == (0, 14, 4)
    assert law.size1_out(1) == 4
    assert Passive().initial_law_state().shape == (0,)


@pytest.mark.parametrize("design", [Passive(), Skyhook(SEED), LQR(SEED, sample_time=2e-3)],
                         ids=["passive", "skyhook", "lqr"])
def test_block_of_a_static_law_has_the_force_ports_no_state_and_the_law(design) -> None:
    block = design.block()
    assert block.name == design.name
    assert block.sample_time == design.sample_time
    assert block.input_names == ("body_state", "road") and block.output_names == ("force",)
    assert block.n_states == 0 and block.initial_state().shape == (0,)
    xb = np.random.default_rng(2).normal(size=14)
    q = np.array([0.01, -0.02, 0.03, 0.0])
    _, force = block.step(np.zeros(0), xb, q)
    _, direct = design.force_law()(np.zeros(0), xb, q)
    np.testing.assert_array_equal(force, np.array(direct).ravel())
    assert design.force_law().name() == f"force_{design.name}"


def test_names_and_periods_of_the_baselines() -> None:
    assert (Passive.name, Skyhook.name, LQR.name) == ("passive", "skyhook", "lqr")
    assert Passive().sample_time == 1e-3 and Skyhook(SEED).sample_time == 1e-3
    assert LQR(SEED).sample_time == 1e-3


# ---------------------------------------------------------------------------------------
# skyhook
# ---------------------------------------------------------------------------------------
def test_critical_skyhook_is_twice_the_root_of_mean_stiffness_times_a_quarter_mass() -> None:
    # 2 √(k̄ m/4) with k̄ = (12 + 14 + 16 + 18)/4 kN/m = 15 kN/m, m = 1500 kg, by hand.
    assert critical_skyhook(CORNERS) == pytest.approx(2.0 * math.sqrt(15000.0 * 375.0),
                                                      rel=1e-15)
    assert Skyhook(CORNERS).gain == critical_skyhook(CORNERS)


def test_skyhook_force_is_minus_gain_times_the_absolute_corner_velocity() -> None:
    sky = Skyhook(CORNERS, gain=2500.0)
    rng = np.random.default_rng(3)
    xb = rng.normal(size=14)
    _, force = sky.force_law()(np.zeros(0), xb, rng.normal(size=4))
    expected = -2500.0 * corner_matrix(1.2, 1.6, 1.6) @ xb[7:10]
    np.testing.assert_allclose(np.array(force).ravel(), expected, rtol=1e-14, atol=1e-12)
    # the wheel velocities and the positions do not enter
    xb2 = xb.copy()
    xb2[:7] += 1.0
    xb2[10:] += 1.0
    _, force2 = sky.force_law()(np.zeros(0), xb2, np.zeros(4))
    np.testing.assert_array_equal(np.array(force2).ravel(), np.array(force).ravel())


def test_skyhook_gain_zero_is_accepted_and_a_numpy_gain_becomes_a_float() -> None:
    assert Skyhook(SEED, gain=0.0).gain == 0.0
    g = Skyhook(SEED, gain=np.float64(1234.5)).gain
    assert type(g) is float and g == 1234.5
    _, force = Skyhook(SEED, gain=0.0).force_law()(np.zeros(0), np.ones(14), np.ones(4))
    np.testing.assert_array_equal(np.array(force).ravel(), np.zeros(4))


@pytest.mark.parametrize(("gain", "text"), [
    (-1.0, "Skyhook.gain = -1.0 N s/m: allowed a finite number >= 0 N s/m"),
    (math.inf, "Skyhook.gain = inf N s/m: allowed a finite number >= 0 N s/m"),
    ("3", "Skyhook.gain = '3' (of type str): allowed a finite number >= 0 N s/m"),
])
def test_skyhook_refuses_a_bad_gain_word_for_word(gain, text: str) -> None:
    with pytest.raises(ParameterError) as err:
        Skyhook(SEED, gain=gain)
    assert str(err.value) == text


# ---------------------------------------------------------------------------------------
# weights
# ---------------------------------------------------------------------------------------
DISTINCT = RideWeights(heave_acc=0.5, pitch_acc=0.7, roll_acc=1.3, stroke=0.03,
                       tyre_deflection=0.011, force=2000.0)


def test_weight_vector_is_one_over_each_scale_squared_in_output_order() -> None:
    by_hand = np.array([1 / 0.25, 1 / 0.49, 1 / 1.69] + [1 / 0.0009] * 4
                       + [1 / 0.011**2] * 4 + [1 / 4e6] * 4)
    np.testing.assert_allclose(DISTINCT.vector(), by_hand, rtol=1e-14)
    assert DISTINCT.vector().shape == (len(PERFORMANCE_NAMES),)


@pytest.mark.parametrize("field", ["heave_acc", "pitch_acc", "roll_acc", "stroke",
                                   "tyre_deflection", "force"])
def test_ride_weights_refuse_a_zero_scale_word_for_word(field: str) -> None:
    with pytest.raises(ParameterError) as err:
        RideWeights(**{field: 0.0})
    assert str(err.value) == f"RideWeights.{field} = 0.0: allowed a finite number > 0"
    with pytest.raises(ParameterError) as err:
        RideWeights(**{field: -2.0})
    assert str(err.value) == f"RideWeights.{field} = -2.0: allowed a finite number > 0"


def test_performance_weights_expand_the_weighted_outputs_with_distinct_scales() -> None:
    car = FullCar(CORNERS.vehicle)
    qx, r, s = performance_weights(car, DISTINCT)
    c_z, d_zu, _ = car.linear_performance()
    w = DISTINCT.vector()
    # Σ_j w_j c_jᵀ c_j and the like, a sum over the outputs (not a matrix product)
    q_sum = sum(w[j] * np.outer(c_z[j], c_z[j]) for j in range(w.size))
    r_sum = sum(w[j] * np.outer(d_zu[j], d_zu[j]) for j in range(w.size))
    s_sum = sum(w[j] * np.outer(c_z[j], d_zu[j]) for j in range(w.size))
    for got, want in ((qx, q_sum), (r, r_sum), (s, s_sum)):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * np.max(np.abs(want)))


# ---------------------------------------------------------------------------------------
# LQR
# ---------------------------------------------------------------------------------------
def test_continuous_gain_equals_scipys_care_with_and_without_cross_term() -> None:
    lin, qx, r, s = model()
    k, p = lqr_gain(lin.A, lin.B, qx, r, s)
    # 1e-9: the same CARE solver on the same matrices (measured: identical); the margin is
    # for a LAPACK that orders its rounding differently.
    np.testing.assert_allclose(k, care_gain(lin.A, lin.B, qx, r, s), rtol=1e-9,
                               atol=1e-9 * np.max(np.abs(k)))
    np.testing.assert_allclose(p, sla.solve_continuous_are(lin.A, lin.B, qx, r, s=s),
                               rtol=1e-9, atol=1e-9 * np.max(np.abs(p)))
    k0, _ = lqr_gain(lin.A, lin.B, qx, r)
    np.testing.assert_allclose(k0, care_gain(lin.A, lin.B, qx, r), rtol=1e-9,
                               atol=1e-9 * np.max(np.abs(k0)))
    assert not np.allclose(k0, k, rtol=1e-3)  # the cross term matters here


@pytest.mark.parametrize("dt", [1e-3, 4e-3])
def test_sampled_data_gain_equals_a_second_route(dt: float) -> None:
    lin, qx, r, s = model()
    k, _ = discrete_lqr_gain(lin.A, lin.B, qx, r, s, dt)
    # 1e-6: the two routes' W_d agree to rounding; the DARE amplifies that by its condition
    # (measured agreement 2e-10 at 1 ms, 2e-11 at 4 ms).
    np.testing.assert_allclose(k, sampled_gain(lin.A, lin.B, qx, r, s, dt), rtol=1e-6,
                               atol=1e-6 * np.max(np.abs(k)))


def test_lqr_design_uses_its_weights_period_and_car() -> None:
    lin, qx, r, s = model(CORNERS, TUNED_LQR_WEIGHTS)
    lqr = LQR(CORNERS, TUNED_LQR_WEIGHTS, sample_time=4e-3)
    assert lqr.weights is TUNED_LQR_WEIGHTS and lqr.params is CORNERS
    assert lqr.sample_time == 4e-3 and type(lqr.sample_time) is float
    np.testing.assert_allclose(lqr.gain, sampled_gain(lin.A, lin.B, qx, r, s, 4e-3),
                               rtol=1e-6, atol=1e-6 * np.max(np.abs(lqr.gain)))
    np.testing.assert_array_equal(lqr.linear.A, lin.A)
    np.testing.assert_array_equal(lqr.closed_loop(), lin.A - lin.B @ lqr.gain)
    cont = LQR(CORNERS, TUNED_LQR_WEIGHTS, discrete=False)
    np.testing.assert_allclose(cont.gain, care_gain(lin.A, lin.B, qx, r, s), rtol=1e-9,
                               atol=1e-9 * np.max(np.abs(cont.gain)))
    assert LQR(CORNERS).weights == RideWeights()
    assert type(LQR(CORNERS, sample_time=2).sample_time) is float


def test_lqr_force_is_minus_gain_times_the_body_state() -> None:
    lqr = LQR(CORNERS, DISTINCT, discrete=False)
    xb = np.random.default_rng(5).normal(size=14)
    _, force = lqr.force_law()(np.zeros(0), xb, np.ones(4))
    np.testing.assert_allclose(np.array(force).ravel(), -lqr.gain @ xb, rtol=1e-12,
                               atol=1e-12 * np.max(np.abs(lqr.gain @ xb)))


def test_lqr_refusals_start_with_the_design_name_word_for_word() -> None:
    lin, qx, r, s = model(SEED)
    unstable = lin.A + 10.0 * np.eye(14)
    with pytest.raises(DesignError) as err:
        lqr_gain(unstable, np.zeros_like(lin.B), qx, r, s)
    assert str(err.value).startswith(
        "continuous LQR: the Riccati equation has no stabilising solution (")
    with pytest.raises(DesignError) as err:
        discrete_lqr_gain(unstable, np.zeros_like(lin.B), qx, r, s, 1e-3)
    text = str(err.value)
    assert text.startswith("discrete LQR: the Riccati equation has no stabilising solution")
    assert text.endswith("must be < 1)")


# ---------------------------------------------------------------------------------------
# stationary RMS
# ---------------------------------------------------------------------------------------
def spectral_rms(params, gain: np.ndarray, road_class: str, speed: float) -> np.ndarray:
    """RMS of all 15 performance outputs from their power spectra (a second method).

    Per frequency, (jωI − A_cl) X = E is solved directly (no modes); per track the output
    is M_front + M_rear e^{−jωτ} times the road height, M = C_x X + D_zq, with the OU road's
    two-sided PSD b²/(a² + ω²).  Above Ω the transfer is its feed-through D_zq (the tyre
    deflections' road term; the rest falls like 1/ω), whose tail integral is closed form.
    """
    car = FullCar(params.vehicle)
    lin = car.linear()
    c_z, d_zu, d_zq = car.linear_performance()
    a_cl = lin.A - lin.B @ gain
    c_x = c_z - d_zu @ gain
    a, b = ou_coefficients(ISO8608_CLASSES[road_class], speed)
    tau = params.vehicle.wheelbase / speed
    top, n_w = 1500.0, 7501                            # dω = 0.2 rad/s
    w = np.linspace(0.0, top, n_w)
    x = np.linalg.solve(1j * w[:, None, None] * np.eye(a_cl.shape[0]) - a_cl,
                        np.broadcast_to(lin.E, (n_w, *lin.E.shape)))
    m = c_x @ x + d_zq
    delay = np.exp(-1j * w * tau)[:, None]
    power = (np.abs(m[:, :, 0] + m[:, :, 2] * delay) ** 2
             + np.abs(m[:, :, 1] + m[:, :, 3] * delay) ** 2)
    psd = b * b / (a * a + w**2)
    var = np.trapezoid(power * psd[:, None], w, axis=0) / np.pi   # ω < 0 mirrors ω > 0
    tail = (b * b / a) * (math.pi / 2 - math.atan(top / a)) / math.pi
    var += tail * np.sum(d_zq**2, axis=1)
    return np.sqrt(var)


@pytest.mark.parametrize("which", ["lqr", "passive"])
def test_stationary_rms_of_every_output_equals_the_spectral_integral(which: str) -> None:
    gain = (LQR(CORNERS, discrete=False).gain if which == "lqr" else np.zeros((4, 14)))
    exact = stationary_rms(CORNERS, gain, "D", 15.0)
    spectral = spectral_rms(CORNERS, gain, "D", 15.0)
    # 1e-4: trapezoid rule at dω = 0.2 rad/s on resonances of half-width >= 4 rad/s and
    # the tails above 1500 rad/s beyond the feed-through (measured agreement <= 4e-6; the
    # passive car's forces are zero both ways).
    for j, name in enumerate(PERFORMANCE_NAMES):
        assert exact[name] == pytest.approx(spectral[j], rel=1e-4, abs=1e-12), name
    assert set(exact) == {*PERFORMANCE_NAMES, "rms_heave_acc", "rms_pitch_acc",
                          "rms_roll_acc", *(f"rms_tyre_load_{i}" for i in range(1, 5))}
    assert all(type(v) is float for v in exact.values())
    for axis in ("heave", "pitch", "roll"):
        assert exact[f"rms_{axis}_acc"] == exact[f"{axis}_acc"]
    for i, kt in enumerate(CORNERS.vehicle.tyre_stiffness, start=1):
        assert exact[f"rms_tyre_load_{i}"] == kt * exact[f"tyre_deflection_{i}"]


def test_stationary_rms_refusals_word_for_word() -> None:
    with pytest.raises(ParameterError) as err:
        stationary_rms(SEED, np.zeros((4, 14)), "Z", 20.0)
    assert str(err.value) == ("road_class 'Z' is unknown; allowed: "
                              "['A', 'B', 'C', 'D', 'E', 'F', 'G', 'H']")
    for speed, shown in ((-3.0, "-3.0"), (0.0, "0.0")):
        with pytest.raises(ParameterError) as err:
            stationary_rms(SEED, np.zeros((4, 14)), "C", speed)
        assert str(err.value) == f"speed = {shown} m/s: allowed a finite number > 0 m/s"
    bad = np.zeros((4, 14))
    bad[:, 7] = -2e4                       # positive feedback on the heave velocity
    with pytest.raises(DesignError) as err:
        stationary_rms(SEED, bad, "C", 20.0)
    assert str(err.value) == "stationary_rms: the closed loop is not stable"
    # A slow divergence: U_i = 14.5 kN/m · z on every corner outweighs the 14 kN/m springs,
    # so heave has a real root between 0 and 1 1/s (checked here): also refused.
    slow = np.zeros((4, 14))
    slow[:, 0] = -14500.0
    lin = FullCar(SEED.vehicle).linear()
    assert 0.0 < np.max(np.linalg.eigvals(lin.A - lin.B @ slow).real) < 1.0
    with pytest.raises(DesignError, match="^stationary_rms: the closed loop is not stable$"):
        stationary_rms(SEED, slow, "C", 20.0)


def test_stationary_rms_refuses_a_loop_on_the_stability_boundary() -> None:
    # A car of powers of two (every matrix entry exact) with U_i = k z: the heave position
    # drives nothing, the column of z in A − B K is exactly zero and 0.0 is an eigenvalue:
    # marginal, no stationary RMS (the covariance equation is singular).
    dyadic = SEED.replace(vehicle={
        "sprung_mass": 1024.0, "pitch_inertia": 2048.0, "roll_inertia": 512.0,
        "front_distance": 1.0, "rear_distance": 2.0, "track_width": 1.0,
        "unsprung_mass": 32.0, "spring_stiffness": 16384.0, "damping": 1024.0,
        "tyre_stiffness": 262144.0})
    free = np.zeros((4, 14))
    free[:, 0] = -16384.0
    lin = FullCar(dyadic.vehicle).linear()
    a_cl = lin.A - lin.B @ free
    assert np.all(a_cl[:, 0] == 0.0) and np.max(np.linalg.eigvals(a_cl).real) == 0.0
    with pytest.raises(DesignError, match="^stationary_rms: the closed loop is not stable$"):
        stationary_rms(dyadic, free, "C", 20.0)


def test_stationary_rms_takes_a_gain_given_as_nested_lists() -> None:
    gain = LQR(SEED, discrete=False).gain
    a = stationary_rms(SEED, gain.tolist(), "B", 25.0)
    b = stationary_rms(SEED, gain, "B", 25.0)
    assert a == b
    # class B has a quarter of class C's PSD: every RMS is half (the model is linear)
    c = stationary_rms(SEED, gain, "C", 25.0)
    for name in PERFORMANCE_NAMES:
        assert c[name] == pytest.approx(2.0 * b[name], rel=1e-9), name


def test_lqr_law_is_linear_with_jacobian_minus_the_gain_and_ignores_the_road() -> None:
    lqr = LQR(SEED)
    xb, q = ca.SX.sym("xb", 14), ca.SX.sym("q", 4)
    _, force = lqr.force_law()(ca.SX(0, 1), xb, q)
    jac = ca.Function("j", [xb, q], [ca.jacobian(force, xb), ca.jacobian(force, q)])
    d_x, d_q = jac(np.ones(14), np.ones(4))
    np.testing.assert_array_equal(np.array(d_x), -lqr.gain)
    np.testing.assert_array_equal(np.array(d_q), np.zeros((4, 4)))
