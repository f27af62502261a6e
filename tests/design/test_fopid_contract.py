"""Contract of ehas.design.fopid beyond test_fopid.py: the parts a mutation run found
unchecked (docs/testing/mutation.md, "Models, fractional and fuzzy modules").

Expectations come from the definitions (the GL sum, the quadratic formula, Xue's rational
formula evaluated directly, the DF2T recursion and the anti-windup rules of the FOPID class
docstring written out by hand), never from the functions under test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ehas.design.fopid import (
    FOPID,
    FOPIDGains,
    FOPIDSettings,
    GLDifferintegrator,
    _quadratic_roots,
    discretize_zpk,
    gl_derivative,
    gl_weights,
    oustaloup,
    oustaloup_refined,
    sos_freqresp,
    zpk_freqresp,
)
from ehas.errors import ParameterError


# ------------------------------------------------------------------------ Grünwald–Letnikov
def test_gl_messages_name_the_argument_and_value() -> None:
    cases = [
        (lambda: gl_weights(0.5, 0), r"^n = 0: allowed an integer >= 1$"),
        (lambda: gl_weights(math.inf, 3), r"^alpha = inf: allowed a finite number$"),
        (lambda: gl_derivative(np.ones(3), math.nan, 0.1), r"^alpha = nan: allowed"),
        (lambda: gl_derivative(np.ones(3), 0.5, -1.0), r"^h = -1.0: allowed a finite number > 0$"),
        (lambda: gl_derivative(np.ones(3), 0.5, 0.1, memory=0), r"^memory = 0: allowed an int"),
        (lambda: gl_derivative(np.ones((2, 2, 2)), 0.5, 0.1),
         r"^signal must have shape \(n,\) or \(n, channels\), got \(2, 2, 2\)$"),
        (lambda: gl_derivative(np.ones((0, 3)), 0.5, 0.1), r"^signal must have shape .*\(0, 3\)$"),
        (lambda: gl_derivative(np.array([1.0, np.inf]), 0.5, 0.1),
         r"^signal must be finite, got NaN or inf samples$"),
        (lambda: GLDifferintegrator(0.5, 0.1, 2).step(np.nan),
         r"^x must be 1 finite value\(s\), got \[nan\]$"),
        (lambda: GLDifferintegrator(0.5, 0.1, 2, n_channels=2).step([1.0]),
         r"^x must be 2 finite value\(s\), got \[1\.0\]$"),
    ]
    for call, message in cases:
        with pytest.raises(ParameterError, match=message):
            call()


def test_gl_shortest_memory_and_single_sample() -> None:
    # n = 1 weight and memory = 1 are allowed: D^α x_k = x_k / h^α (only w_0 = 1).
    np.testing.assert_array_equal(gl_weights(0.4, 1), [1.0])
    x = np.array([2.0, -1.0, 0.5])
    h, a = 0.1, 0.4
    np.testing.assert_allclose(gl_derivative(x, a, h, memory=1), x / h**a, rtol=1e-15)
    np.testing.assert_allclose(gl_derivative(x[:1], a, h), x[:1] / h**a, rtol=1e-15)
    # A single channel steps on a scalar and returns a Python float: the same GL sum.
    op = GLDifferintegrator(a, h, 2)
    w1 = 1.0 - (a + 1.0)                                   # w_1 = 1 − (α + 1)/1
    got = [op.step(v) for v in x]
    assert all(type(g) is float for g in got)
    expected = [x[0], x[1] + w1 * x[0], x[2] + w1 * x[1]]
    np.testing.assert_allclose(got, np.array(expected) / h**a, rtol=1e-14)
    with pytest.raises(ParameterError):
        GLDifferintegrator(a, h, 2, n_channels=2).step([np.nan, 1.0])


# ------------------------------------------------------------------- quadratic roots
@pytest.mark.parametrize(("c2", "c1", "c0"), [
    (0.5, 1e4, 4.5),            # wide real roots: the cancellation-free branch matters
    (1.0, 2.0, 0.9),            # a discriminant of 0.4, between 0 and 1
    (0.5, 0.5, 4.5),            # complex pair
    (2.0, 1.0, 3.0),            # complex pair, c2 != 1
])
def test_quadratic_roots_match_numpy_roots(c2: float, c1: float, c0: float) -> None:
    got = _quadratic_roots(c2, c1, c0)
    expected = np.roots([c2, c1, c0])
    key = lambda r: (round(r.real, 9), round(r.imag, 9))  # noqa: E731
    got_sorted = sorted(got, key=key)
    exp_sorted = sorted(expected.astype(complex), key=key)
    # Each root to 1e-12 relative to the root scale (numpy's companion eigenvalues).
    scale = max(abs(r) for r in expected)
    np.testing.assert_allclose(got_sorted, exp_sorted, rtol=0, atol=1e-12 * scale)
    # The small root of the wide pair must keep its digits (Vieta: r1 r2 = c0/c2).
    assert abs(got[0] * got[1] - c0 / c2) < 1e-12 * abs(c0 / c2)


def test_refined_filter_with_complex_correction_poles_matches_the_formula() -> None:
    # A band whose top lies below 1 rad/s: b ω_h < 2 d √(β(1−β)) puts the poles of Xue's
    # correction factor off the real axis.  Direct evaluation of the published formula.
    wl, wh, n, b, d, alpha = 1e-3, 0.5, 2, 10.0, 9.0, 0.5
    z, p, k = oustaloup_refined(alpha, wl, wh, n, b=b, d=d)
    assert np.any(np.abs(np.imag(p)) > 0)
    w = np.logspace(-4, 1, 60)
    s = 1j * w
    kk = np.arange(-n, n + 1)
    direct = (d * wh / b) ** alpha * (d * s**2 + b * wh * s) / (
        d * (1 - alpha) * s**2 + b * wh * s + d * alpha)
    for j in kk:
        direct = direct * (s + wl * (wh / wl) ** ((j + n + 0.5 * (1 - alpha)) / (2 * n + 1))) \
            / (s + wl * (wh / wl) ** ((j + n + 0.5 * (1 + alpha)) / (2 * n + 1)))
    np.testing.assert_allclose(zpk_freqresp(z, p, k, w), direct, rtol=1e-12)


def test_oustaloup_messages_and_first_order() -> None:
    for fun in (oustaloup, oustaloup_refined):
        with pytest.raises(ParameterError, match=r"^order = 0: allowed an integer >= 1$"):
            fun(0.5, 0.1, 10.0, 0)
        # N = 1: three zero/pole pairs, centre magnitude ω_c^α exactly (log symmetry).
        z, p, k = fun(0.5, 0.1, 10.0, 1)
        assert len(p) == (3 if fun is oustaloup else 5)
    with pytest.raises(ParameterError, match=r"^b = 0.0: allowed a finite number > 0$"):
        oustaloup_refined(0.5, 0.1, 10.0, 2, b=0.0)
    with pytest.raises(ParameterError, match=r"^d = -1.0: allowed a finite number > 0$"):
        oustaloup_refined(0.5, 0.1, 10.0, 2, d=-1.0)
    h = zpk_freqresp(*oustaloup(0.5, 0.1, 10.0, 1), np.array([1.0]))[0]
    assert abs(h) == pytest.approx(1.0, rel=1e-12)


def test_sos_freqresp_of_hand_sections() -> None:
    # H(z) = (1 + 0.5 z⁻¹)/(1 − 0.9 z⁻¹) · (2 − z⁻²)/(1 + 0.25 z⁻²) at z = e^{jω dt}.
    sos = [[1.0, 0.5, 0.0, 1.0, -0.9, 0.0], [2.0, 0.0, -1.0, 1.0, 0.0, 0.25]]
    dt = 0.01
    w = np.array([0, 3, 10, 100, 300])                   # integer input is allowed
    zi = np.exp(-1j * w * dt)
    expected = (1 + 0.5 * zi) / (1 - 0.9 * zi) * (2 - zi**2) / (1 + 0.25 * zi**2)
    np.testing.assert_allclose(sos_freqresp(sos, w, dt), expected, rtol=1e-14)
    with pytest.raises(ParameterError, match=r"^dt = 0.0: allowed a finite number > 0$"):
        sos_freqresp(sos, w, 0.0)
    with pytest.raises(ParameterError, match=r"^dt = -1.0: allowed a finite number > 0$"):
        zpk_freqresp([], [-1.0], 1.0, w, dt=-1.0)


# ------------------------------------------------------------------------ FOPID responses
def test_continuous_response_is_the_ideal_operator_and_its_rolloff() -> None:
    gains = FOPIDGains(kp=0.7, ki=3.0, kd=0.02, lam=0.6, mu=1.3)  # μ > 1: F = (ω_f/(s+ω_f))²
    s = FOPIDSettings(rolloff_frequency=800.0)
    c = FOPID(gains, s)
    w = np.array([1, 10, 100, 1000])                     # integer input is allowed
    jw = 1j * w
    # (jω)^a = ω^a e^{j a π/2} on the principal branch.
    ideal = 0.7 + 3.0 * w**-0.6 * np.exp(-0.6j * np.pi / 2) \
        + 0.02 * w**1.3 * np.exp(1.3j * np.pi / 2)
    np.testing.assert_allclose(c.continuous_freqresp(w), ideal, rtol=1e-13)
    rolled = 0.7 + 3.0 * w**-0.6 * np.exp(-0.6j * np.pi / 2) \
        + 0.02 * w**1.3 * np.exp(1.3j * np.pi / 2) * (800.0 / (jw + 800.0)) ** 2
    np.testing.assert_allclose(c.continuous_freqresp(w, rolloff=True), rolled, rtol=1e-13)
    with pytest.raises(ParameterError,
                       match=r"^w must be > 0 rad/s for the ideal fractional response$"):
        c.continuous_freqresp(np.array([0.0, 1.0]))


# ------------------------------------------------------------------------ FOPID stepping
def df2t(sos: np.ndarray, states: np.ndarray, x: float) -> float:
    """One sample through second-order sections in direct form II transposed, in place."""
    for i, (b0, b1, b2, _a0, a1, a2) in enumerate(sos):
        y = b0 * x + states[i, 0]
        states[i, 0] = b1 * x - a1 * y + states[i, 1]
        states[i, 1] = b2 * x - a2 * y
        x = y
    return x


def reference_run(c: FOPID, errors: np.ndarray) -> np.ndarray:
    """The command of the FOPID class docstring, written out sample by sample.

    u_k = sat(K_P e_k + y^I_k + y^D_k); back-calculation feeds the integral path with
    K_I e_k + k_aw (u_{k−1} − ū_{k−1}); clamping keeps the integral states and output on
    a sample where the tentative command is beyond a limit and K_I e_k pushes further out.
    """
    g, s = c.gains, c.settings
    st_i = np.zeros((len(c.sos_i), 2))
    st_d = np.zeros((len(c.sos_d), 2))
    excess, held = 0.0, 0.0
    out = []
    for e in errors:
        y_d = df2t(c.sos_d, st_d, e)
        if s.anti_windup == "back-calculation":
            v = g.ki * e + s.aw_gain * excess
        else:
            v = g.ki * e
        saved = st_i.copy()
        y_i = df2t(c.sos_i, st_i, v)
        if s.anti_windup == "clamping":
            u_try = g.kp * e + y_i + y_d
            if (u_try > s.u_max and g.ki * e > 0) or (u_try < s.u_min and g.ki * e < 0):
                y_i = held
                st_i[:] = saved
            held = y_i
        u_lin = g.kp * e + y_i + y_d
        u = min(max(u_lin, s.u_min), s.u_max)
        excess = u - u_lin
        out.append(u)
    return np.array(out)


AW_CASES = [
    (FOPIDGains(kp=1.0, ki=5.0, kd=0.01, lam=0.7, mu=0.6), "back-calculation", 50.0),
    (FOPIDGains(kp=1.5, ki=0.0, kd=1e-4, lam=0.5, mu=1.0), "back-calculation", 10.0),
    (FOPIDGains(kp=1.0, ki=5.0, kd=0.01, lam=0.7, mu=0.6), "clamping", 50.0),
    (FOPIDGains(kp=0.0, ki=8.0, kd=0.01, lam=1.0, mu=1.0), "clamping", 50.0),
    (FOPIDGains(kp=1.0, ki=3.0, kd=0.001, lam=1.5, mu=1.3), "none", 50.0),
    (FOPIDGains(kp=1.0, ki=3.0, kd=0.001, lam=0.5, mu=0.5), "back-calculation", 0.0),
]


@pytest.mark.parametrize(("gains", "anti_windup", "aw_gain"), AW_CASES)
def test_step_follows_the_documented_saturation_and_anti_windup(gains, anti_windup, aw_gain):
    s = FOPIDSettings(u_min=-0.8, u_max=1.2, anti_windup=anti_windup, aw_gain=aw_gain)
    rng = np.random.default_rng(8)
    n = 300
    errors = rng.normal(size=n) + np.where(np.arange(n) < n // 2, 1.0, -1.0)
    c = FOPID(gains, s)
    got = np.array([c.step(e) for e in errors])
    expected = reference_run(FOPID(gains, s), errors)
    # Same sums; the controller folds K_I (or k_aw) into the first section's numerator,
    # (b K_I) e versus b (K_I e): one rounding per sample, accumulated through poles
    # within 1e-4 of z = 1 over 300 samples: 1e-9 absolute on commands of order 1.
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-9)
    assert np.sum((got == s.u_max) | (got == s.u_min)) > 30   # the limits are exercised
    assert np.sum((got > s.u_min) & (got < s.u_max)) > 10     # ... and the linear range


def test_clamping_holds_the_integral_output_while_pushing_out() -> None:
    # A pure integrator (K_P = K_D = 0 apart from a tiny derivative) under clamping: once
    # the command reaches u_max with e > 0 the integral output stops growing, and it
    # falls again as soon as e < 0 (no windup to unwind).
    gains = FOPIDGains(kp=0.0, ki=10.0, kd=1e-9, lam=1.0, mu=1.0)
    s = FOPIDSettings(u_min=-1.0, u_max=1.0, anti_windup="clamping")
    c = FOPID(gains, s)
    assert c.step(0.0) == 0.0                                # a zero error at rest: u = 0
    up = np.array([c.step(1.0) for _ in range(300)])        # 10 per second: 1 after 0.1 s
    assert np.all(up <= 1.0) and np.sum(up == 1.0) == 0     # held just inside the limit
    assert up[-1] == pytest.approx(up[150], abs=1e-12) and up[-1] > 0.98
    down = c.step(-1.0)
    assert down < up[-1]                                     # leaves at once


# ------------------------------------------------------------------------- discretisation
@pytest.mark.parametrize("warp", [None, 300.0])
def test_discretisation_of_a_first_order_lag_in_closed_form(warp) -> None:
    # H(s) = k/(s + a).  Tustin s = c (z − 1)/(z + 1), c = ω_p/tan(ω_p dt/2):
    # H(z) = k (z + 1)/((c + a) z − (c − a)): zero −1, pole (c − a)/(c + a), gain k/(c + a).
    # Matched: pole e^{−a dt}, the zero at infinity to z = −1, |H| matched at ω_p.
    k, a, dt = 3.0, 40.0, 1e-3
    wp = 1.0 / dt if warp is None else warp               # default pre-warp: 1/dt
    c = wp / math.tan(0.5 * wp * dt)
    z, p, kd = discretize_zpk([], [-a], k, dt, "tustin", warp)
    np.testing.assert_allclose(z, [-1.0], rtol=1e-14)
    np.testing.assert_allclose(p, [(c - a) / (c + a)], rtol=1e-14)
    assert kd == pytest.approx(k / (c + a), rel=1e-13)
    z, p, kd = discretize_zpk([], [-a], k, dt, "matched", warp)
    np.testing.assert_allclose(z, [-1.0], rtol=1e-15)
    np.testing.assert_allclose(p, [math.exp(-a * dt)], rtol=1e-15)
    e = np.exp(1j * wp * dt)
    expected = k / abs(1j * wp + a) * abs(e - math.exp(-a * dt)) / abs(e + 1.0)
    assert kd == pytest.approx(expected, rel=1e-13)
    # Matched zeros: a finite zero maps to e^{z dt} (H(s) = k (s + 5)/(s + a)).
    z, p, kd = discretize_zpk([-5.0], [-a], k, dt, "matched", warp)
    np.testing.assert_allclose(z, [math.exp(-5.0 * dt)], rtol=1e-15)


def test_discretisation_messages() -> None:
    dt = 1e-3
    nyq = math.pi / dt
    with pytest.raises(ParameterError, match=r"^warp_frequency must be < pi/dt = 3141.59 "
                                             r"rad/s, got 3141.6$"):
        discretize_zpk([], [-1.0], 1.0, dt, "tustin", 3141.6)
    assert np.isfinite(discretize_zpk([], [-1.0], 1.0, dt, "tustin", 0.99 * nyq)[2])
    with pytest.raises(ParameterError, match=r"^warp_frequency = 0.0: allowed a finite num"):
        discretize_zpk([], [-1.0], 1.0, dt, "tustin", 0.0)
    with pytest.raises(ParameterError, match=r"^dt = 0.0: allowed a finite number > 0$"):
        discretize_zpk([], [-1.0], 1.0, 0.0)
    with pytest.raises(ParameterError, match=r"^k = nan: allowed a finite number$"):
        discretize_zpk([], [-1.0], math.nan, dt)
    with pytest.raises(ParameterError, match=r"^the model must be proper: got 2 zeros and 1 "
                                             r"poles \(allowed: zeros <= poles\)$"):
        discretize_zpk([-1.0, -2.0], [-3.0], 1.0, dt)
    with pytest.raises(ParameterError, match=r"^method must be 'tustin' or 'matched', got "
                                             r"'zoh'$"):
        discretize_zpk([], [-1.0], 1.0, dt, "zoh")


def test_discretisation_defaults_and_the_nyquist_edge() -> None:
    dt = 1e-3
    # The default method is Tustin pre-warped at 1/dt.
    for got, want in zip(discretize_zpk([], [-40.0], 3.0, dt),
                         discretize_zpk([], [-40.0], 3.0, dt, "tustin", 1.0 / dt), strict=True):
        np.testing.assert_array_equal(got, want)
    with pytest.raises(ParameterError, match=r"^warp_frequency must be < pi/dt"):
        discretize_zpk([], [-1.0], 1.0, dt, "tustin", math.pi / dt)


# ------------------------------------------------------------------ roots and integer parts
def test_real_roots_are_float_and_complex_ones_stay_complex() -> None:
    z, p, _ = oustaloup(0.5, 0.1, 100.0, 2)
    assert z.dtype == np.float64 and p.dtype == np.float64
    z, p, _ = oustaloup_refined(0.5, 1e-3, 0.5, 2)            # complex correction poles
    assert p.dtype == np.complex128 and np.sum(np.abs(p.imag) > 0) == 2
    assert z.dtype == np.float64
    zd, pd, _ = discretize_zpk(z, p, 1.0, 1e-3)
    assert zd.dtype == np.float64 and pd.dtype == np.complex128


@pytest.mark.parametrize("fun", [oustaloup, oustaloup_refined])
def test_integer_orders_are_exact_powers_of_s(fun) -> None:
    # s^2: two zeros at the origin, no pole, gain 1; s^-1: one pole at the origin.
    z, p, k = fun(2.0, 0.1, 10.0, 3)
    np.testing.assert_array_equal(z, [0.0, 0.0])
    assert p.size == 0 and k == 1.0
    z, p, k = fun(-1.0, 0.1, 10.0, 3)
    assert z.size == 0 and k == 1.0
    np.testing.assert_array_equal(p, [0.0])


# ------------------------------------------------------------------ the FOPID realisation
def test_fopid_messages() -> None:
    with pytest.raises(ParameterError, match=r"^gains must be a FOPIDGains, got dict$"):
        FOPID({"kp": 1.0})
    with pytest.raises(ParameterError, match=r"^settings must be a FOPIDSettings, got dict$"):
        FOPID(FOPIDGains(), {"dt": 1e-3})
    with pytest.raises(ParameterError, match=r"^n_channels = 0: allowed an integer >= 1$"):
        FOPID(FOPIDGains(), n_channels=0)


def test_fopid_uses_the_refined_filter_when_asked() -> None:
    gains = FOPIDGains(kp=1.0, ki=2.0, kd=0.01, lam=0.5, mu=0.5)
    s = FOPIDSettings(approximation="refined")
    c = FOPID(gains, s)
    w = np.logspace(-1, 2, 20)
    ref = zpk_freqresp(*oustaloup_refined(-0.5, s.w_low, s.w_high, s.order), w)
    std = zpk_freqresp(*oustaloup(-0.5, s.w_low, s.w_high, s.order), w)
    np.testing.assert_allclose(zpk_freqresp(*c.integral_zpk(), w), ref, rtol=1e-12)
    assert np.max(np.abs(ref / std - 1.0)) > 1e-2           # the two filters differ


def test_derivative_path_above_order_one_has_a_second_order_rolloff() -> None:
    # μ = 1.3: F(s) = (ω_f/(s + ω_f))², so the derivative path is K_D s^1.3 F(s).  In the
    # band (1.5 decades from its edges) the N = 5 filter follows the ideal within the
    # analytic band-edge error (< 3 % here, test_fopid.py) plus 1 %.
    gains = FOPIDGains(kp=0.0, ki=0.0, kd=0.02, lam=1.0, mu=1.3)
    s = FOPIDSettings(order=5, w_low=0.01, w_high=3000.0, rolloff_frequency=2000.0)
    c = FOPID(gains, s)
    assert c.rolloff_order == 2
    w = np.logspace(0, 2, 30)
    jw = 1j * w
    ideal = 0.02 * w**1.3 * np.exp(1.3j * np.pi / 2) * (2000.0 / (jw + 2000.0)) ** 2
    assert np.max(np.abs(zpk_freqresp(*c.derivative_zpk(), w) / ideal - 1.0)) < 4e-2


def test_zpk_response_with_unpaired_zeros_and_poles() -> None:
    # More zeros than poles, and more poles than zeros, away from the origin.
    w = np.array([0.5, 2.0, 30.0])
    s = 1j * w
    np.testing.assert_allclose(zpk_freqresp([-2.0, -5.0], [-1.0], 3.0, w),
                               3.0 * (s + 2) * (s + 5) / (s + 1), rtol=1e-14)
    np.testing.assert_allclose(zpk_freqresp([-2.0], [-1.0, -7.0], 3.0, w),
                               3.0 * (s + 2) / ((s + 1) * (s + 7)), rtol=1e-14)
    zd = np.exp(1j * w * 0.01)
    np.testing.assert_allclose(zpk_freqresp([0.5, -0.3], [0.9], 2.0, w, dt=0.01),
                               2.0 * (zd - 0.5) * (zd + 0.3) / (zd - 0.9), rtol=1e-14)
