"""Tests of ehas.design.fopid: GL operators, Oustaloup filters and the FOPID controller."""

import math

import numpy as np
import pytest
from scipy.signal import sosfilt
from scipy.special import gamma

from ehas.design.fopid import (
    FOPID,
    PID,
    FOPIDGains,
    FOPIDSettings,
    GLDifferintegrator,
    discretize_zpk,
    gl_derivative,
    gl_weights,
    oustaloup,
    oustaloup_refined,
    zpk_freqresp,
)
from ehas.errors import ParameterError

ALPHAS = [0.3, 0.5, 0.9, -0.5, -0.9, 1.5, -1.5]


def _limit_response(alpha, wl, wh, w, refined, b=10.0, d=9.0):
    """N -> infinity limit of the recursive filters.

    Each zero/pole pair (s + w'_k)/(s + w_k) is a Riemann-sum term of
    -beta * integral of w/(s+w) dln(w) over [wl, wh], so the chain tends to
    wh^beta ((s+wl)/(s+wh))^beta: the smooth band-edge trend without any ripple.
    """
    s = 1j * w
    m = math.floor(alpha) if refined else math.trunc(alpha)
    beta = alpha - m
    h = s**m * wh**beta * ((s + wl) / (s + wh)) ** beta
    if refined:
        h = h * (d / b) ** beta * (d * s**2 + b * wh * s) / (
            d * (1 - beta) * s**2 + b * wh * s + d * beta
        )
    return h


def _inner_band(wl, wh, n=3000):
    return np.logspace(math.log10(10 * wl), math.log10(wh / 10), n)


def _phase_deg(h):
    return np.degrees(np.unwrap(np.angle(h)))


# ------------------------------------------------------------------------------ GL
def test_gl_weights_are_binomial():
    # w_j = (-1)^j binom(alpha, j) = (-1)^j Gamma(alpha+1) / (Gamma(j+1) Gamma(alpha-j+1)).
    alpha = 0.37
    w = gl_weights(alpha, 8)
    j = np.arange(8)
    expected = (-1.0) ** j * gamma(alpha + 1) / (gamma(j + 1) * gamma(alpha - j + 1))
    # Recursion of 8 products: a few ulp of rounding, 1e-13 leaves ample room.
    np.testing.assert_allclose(w, expected, rtol=1e-13)


@pytest.mark.parametrize("alpha", [0.3, 0.5, 0.7, -0.5])
@pytest.mark.parametrize("power", [1, 2])
def test_gl_power_law_first_order_convergence(alpha, power):
    # D^a t = t^(1-a)/Gamma(2-a), D^a t^2 = 2 t^(2-a)/Gamma(3-a), evaluated at t = 1.
    exact = gamma(power + 1) / gamma(power + 1 - alpha)
    errors = []
    for h in (1e-2, 5e-3):
        t = np.arange(0.0, 1.0 + h / 2, h)
        y = gl_derivative(t**power, alpha, h)
        errors.append(abs(y[-1] - exact))
    order = math.log2(errors[0] / errors[1])
    # GL is first order: err = C h + O(h^2); at h = 1e-2 the O(h^2) term shifts the
    # observed order by about log2(1 + O(h)) ~ 0.015, so +-0.05 is a safe margin.
    assert abs(order - 1.0) < 0.05
    # and the error itself is of first order: below 10 h at h = 5e-3 (C ~ 0.1-0.8 here).
    assert errors[1] < 10 * 5e-3


def test_gl_alpha_one_is_backward_difference():
    rng = np.random.default_rng(1)
    x = rng.normal(size=200)
    h = 1e-3
    y = gl_derivative(x, 1.0, h)
    expected = np.diff(x, prepend=0.0) / h
    # w = [1, -1, 0, 0, ...] exactly, so the sum is x_k - x_(k-1) with no rounding beyond
    # the difference itself: bitwise equality.
    np.testing.assert_array_equal(y, expected)


def test_gl_alpha_minus_one_is_rectangle_rule():
    rng = np.random.default_rng(2)
    x = rng.normal(size=500)
    h = 2e-3
    y = gl_derivative(x, -1.0, h)
    # All weights are 1: h * cumulative sum.  The summation order differs from cumsum, so
    # allow rounding of 500 additions (~500 ulp of the partial sums).
    np.testing.assert_allclose(y, h * np.cumsum(x), rtol=0, atol=1e-12)


def test_gl_short_memory_stepper_matches_vectorised():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(300, 4))
    alpha, h, memory = 0.6, 1e-3, 40
    op = GLDifferintegrator(alpha, h, memory, n_channels=4)
    stepped = np.array([op.step(xk) for xk in x])
    vec = gl_derivative(x, alpha, h, memory=memory)
    # Independent direct sum of the truncated definition for one sample.
    k = 250
    w = gl_weights(alpha, memory)
    direct = sum(w[j] * x[k - j] for j in range(memory)) / h**alpha
    # Same 40-term sums in different order: rounding ~ 40 ulp of |sum| ~ 1e3.
    np.testing.assert_allclose(stepped, vec, rtol=0, atol=1e-10)
    np.testing.assert_allclose(vec[k], direct, rtol=0, atol=1e-10)
    op.reset()
    assert op.step(np.zeros(4)) == pytest.approx(np.zeros(4))


# ------------------------------------------------------------------------ Oustaloup
def test_oustaloup_check_value():
    # docs/theory/equations.md §7: alpha = 0.5 on [0.01, 100], N = 2 -> 45.02 deg at 1 rad/s.
    z, p, k = oustaloup(0.5, 0.01, 100.0, 2)
    assert len(z) == len(p) == 5
    phase = np.degrees(np.angle(zpk_freqresp(z, p, k, np.array([1.0]))[0]))
    assert abs(phase - 45.02) < 0.01


@pytest.mark.parametrize("alpha", ALPHAS + [2.0, -3.0])
@pytest.mark.parametrize("order", [2, 5])
def test_oustaloup_centre_magnitude_exact(alpha, order):
    # w'_k w_(-k) = wl wh = wc^2: zeros are the mirror images of the poles about wc, so
    # |jwc + wc^2/p| = (wc/p)|jwc + p| and the product telescopes to wc^alpha exactly.
    wl, wh = 0.3, 2.0e3
    wc = math.sqrt(wl * wh)
    h = zpk_freqresp(*oustaloup(alpha, wl, wh, order), np.array([wc]))[0]
    # Only rounding of ~4N+2 complex factors remains: ~1e-14; 1e-12 leaves margin.
    assert abs(abs(h) / wc**alpha - 1.0) < 1e-12


def test_oustaloup_zero_order_and_integer_orders():
    z, p, k = oustaloup(0.0, 1.0, 10.0, 3)
    assert len(z) == len(p) == 0 and k == 1.0
    z, p, k = oustaloup(2.0, 1.0, 10.0, 3)
    np.testing.assert_array_equal(z, [0.0, 0.0])
    assert len(p) == 0
    z, p, k = oustaloup(-1.0, 1.0, 10.0, 3)
    np.testing.assert_array_equal(p, [0.0])


def _ripple_bound(order):
    """Stated bound [deg] on the deviation from the N -> infinity limit.

    The chain is a midpoint-rule sum of the limit integral with log-spacing
    Delta = ln(wh/wl)/(2N+1), so its error falls as Delta^2 (plus a periodic ripple
    ~2|sin(pi a)| exp(-pi^2/Delta) rad, negligible for N >= 2 on four decades).
    Anchored at 0.75 deg for N = 2 on [0.01, 100] and scaled by Delta^2.
    """
    return 0.75 * (5.0 / (2 * order + 1)) ** 2


@pytest.mark.parametrize("refined", [False, True], ids=["standard", "refined"])
@pytest.mark.parametrize("alpha", ALPHAS)
def test_phase_ripple_shrinks_with_order(alpha, refined):
    wl, wh = 0.01, 100.0
    w = _inner_band(wl, wh)
    fun = oustaloup_refined if refined else oustaloup
    limit = _limit_response(alpha, wl, wh, w, refined)
    # Smooth band-edge error of the N -> infinity limit (analytic, no ripple): 1.7-5.2 deg
    # for the standard filter, 0.06-0.5 deg for the refined one on this band.
    edge = np.max(np.abs(_phase_deg(limit) - alpha * 90.0))
    ripples = []
    for order in (2, 3, 4, 5):
        h = zpk_freqresp(*fun(alpha, wl, wh, order), w)
        ripple = np.max(np.abs(np.degrees(np.angle(h / limit))))
        ripples.append(ripple)
        assert ripple < _ripple_bound(order)
        # Stated tolerance on the phase itself: within edge + ripple bound of alpha*90 deg.
        assert np.max(np.abs(_phase_deg(h) - alpha * 90.0)) < edge + _ripple_bound(order)
    assert all(a > b for a, b in zip(ripples, ripples[1:], strict=False))
    # Midpoint-rule convergence: from N = 3 to 5 the deviation scales by (7/11)^2 = 0.405;
    # 20 % slack covers the higher-order quadrature terms (measured 0.41-0.42).
    assert ripples[-1] / ripples[1] == pytest.approx((7 / 11) ** 2, rel=0.2)


@pytest.mark.parametrize("alpha", [0.3, 0.5, 0.9, -0.5, -0.9, 1.5])
def test_refined_beats_standard_phase_on_symmetric_band(alpha):
    # Xue's correction factor is designed for wl*wh = 1 (here [0.01, 100]): it cancels the
    # band-edge phase error of the standard filter.
    wl, wh, order = 0.01, 100.0, 4
    w = _inner_band(wl, wh)
    err_std = np.max(np.abs(_phase_deg(zpk_freqresp(*oustaloup(alpha, wl, wh, order), w))
                            - alpha * 90.0))
    err_ref = np.max(np.abs(
        _phase_deg(zpk_freqresp(*oustaloup_refined(alpha, wl, wh, order), w)) - alpha * 90.0
    ))
    # Measured: standard 1.7-5.2 deg, refined 0.04-0.5 deg (about ten times smaller).
    # Stated tolerance for the refined filter: 0.6 deg; at least 4x better than standard.
    assert err_ref < 0.6
    assert err_ref < err_std / 4.0


def test_refined_matches_published_formula():
    # Direct evaluation of Xue's rational formula (no roots) against the zpk returned.
    wl, wh, n, b, d, alpha = 0.01, 100.0, 3, 10.0, 9.0, 0.4
    w = np.logspace(-4, 4, 200)
    s = 1j * w
    k = np.arange(-n, n + 1)
    wz = wl * (wh / wl) ** ((k + n + 0.5 * (1 - alpha)) / (2 * n + 1))
    wp = wl * (wh / wl) ** ((k + n + 0.5 * (1 + alpha)) / (2 * n + 1))
    direct = (d * wh / b) ** alpha * (d * s**2 + b * wh * s) / (
        d * (1 - alpha) * s**2 + b * wh * s + d * alpha
    )
    for zi, pi in zip(wz, wp, strict=True):
        direct = direct * (s + zi) / (s + pi)
    got = zpk_freqresp(*oustaloup_refined(alpha, wl, wh, n), w)
    # Two evaluations of the same rational function: rounding only (~1e-15 per factor).
    np.testing.assert_allclose(got, direct, rtol=1e-12)
    # Mid-band the correction factor is ~1, so the refined magnitude sits (d/b)^alpha
    # below the ideal: 20 log10(0.9^0.4) = -0.18 dB (refined trades magnitude for phase).
    h_c = zpk_freqresp(*oustaloup_refined(alpha, wl, wh, n), np.array([1.0]))[0]
    # Correction factor at 1 rad/s differs from 1 by ~ d/(b wh) = 1e-2 relative.
    assert abs(abs(h_c) / (d / b) ** alpha - 1.0) < 2e-2
    # The s^-0.5 variant cancels the correction's origin zero: no root at the origin.
    z, p, _ = oustaloup_refined(-0.5, wl, wh, n)
    assert np.all(np.abs(z) > 0) and np.all(np.abs(p) > 0) and np.all(np.real(p) < 0)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"order": 0}, "order"),
        ({"order": 2.5}, "order"),
        ({"w_low": 100.0, "w_high": 10.0}, "w_high"),
        ({"w_low": 10.0, "w_high": 10.0}, "w_high"),
        ({"w_low": 0.0}, "w_low"),
        ({"alpha": 5.5}, "alpha"),
        ({"alpha": float("nan")}, "alpha"),
        ({"w_high": float("inf")}, "w_high"),
    ],
)
@pytest.mark.parametrize("fun", [oustaloup, oustaloup_refined])
def test_oustaloup_bad_input(fun, kwargs, field):
    args = {"alpha": 0.5, "w_low": 0.1, "w_high": 100.0, "order": 3} | kwargs
    with pytest.raises(ParameterError, match=field):
        fun(**args)


def test_gl_bad_input():
    with pytest.raises(ParameterError, match="n"):
        gl_weights(0.5, 0)
    with pytest.raises(ParameterError, match="alpha"):
        gl_weights(float("inf"), 3)
    with pytest.raises(ParameterError, match="h"):
        gl_derivative(np.ones(5), 0.5, -1e-3)
    with pytest.raises(ParameterError, match="memory"):
        GLDifferintegrator(0.5, 1e-3, 0)


# ---------------------------------------------------------------------------- FOPID
GAINS = FOPIDGains(kp=1.0, ki=5.0, kd=0.01, lam=0.7, mu=0.6)


def test_tustin_is_exact_warped_copy():
    # Tustin pre-warped at wp: H_d(e^{jw dt}) = H_a(j c tan(w dt / 2)), c = wp/tan(wp dt/2).
    s = FOPIDSettings(discretization="tustin")
    c = FOPID(GAINS, s)
    w = np.logspace(-1, math.log10(0.9 * math.pi / s.dt), 300)
    cw = s.warp / math.tan(0.5 * s.warp * s.dt)
    h_d = c.discrete_freqresp(w)
    h_a = c.approx_freqresp(cw * np.tan(0.5 * w * s.dt))
    # Sections with poles at z = exp(-wl dt) ~ 1 - 1e-4 lose eps/(wl dt)^2 ~ 2e-8 of
    # relative accuracy in their quadratic coefficients near z = 1; 1e-7 covers it.
    np.testing.assert_allclose(h_d, h_a, rtol=1e-7)


@pytest.mark.parametrize(
    ("method", "approximation"),
    [("tustin", "oustaloup"), ("tustin", "refined"), ("matched", "oustaloup")],
)
def test_discrete_matches_continuous_to_03_nyquist(method, approximation):
    s = FOPIDSettings(discretization=method, approximation=approximation)
    c = FOPID(GAINS, s)
    w_max = 0.3 * math.pi / s.dt
    w = np.logspace(-1, math.log10(w_max), 400)
    err = np.abs(c.discrete_freqresp(w) / c.approx_freqresp(w) - 1.0)
    # Stated tolerance (w_max dt)^2 / 12 = 7.4 % at 0.3 Nyquist.  Tustin: the response is the
    # analogue one at the warped frequency, tan(x)/x - 1 ~ x^2/3 with x = w dt/2, times a
    # log-slope |dlnH/dlnw| <= 1 here.  Matched: each pole/zero factor is exact up to
    # sinh(x)/x - 1 = O(dt^2) terms, of the same scale for the poles below w_high.
    # Measured: 1.6 % (Tustin), 1.4 % (refined, Tustin), 3.6 % (matched).
    assert np.max(err) < (w_max * s.dt) ** 2 / 12.0
    if method == "tustin":
        # Second order in w: well inside the band (w < 0.03 Nyquist) 100 times smaller.
        # (Matched is not: its error there is set by the poles near w_high, ~0.2 %.)
        low = w < 0.03 * math.pi / s.dt
        assert np.max(err[low]) < (0.03 * math.pi) ** 2 / 12.0


def test_approximation_follows_ideal_in_band():
    s = FOPIDSettings(order=5, w_low=0.01, w_high=3000.0, rolloff_frequency=3000.0)
    c = FOPID(GAINS, s)
    w = np.logspace(0, 2, 50)  # >= 1.5 decades from each band edge
    jw = 1j * w
    wf = s.rolloff_frequency
    checks = [
        (zpk_freqresp(*c.integral_zpk(), w), jw ** (-GAINS.lam), -GAINS.lam),
        (
            zpk_freqresp(*c.derivative_zpk(), w),
            GAINS.kd * jw**GAINS.mu * wf / (jw + wf),
            GAINS.mu,
        ),
    ]
    for approx, ideal, alpha in checks:
        edge = np.abs(_limit_response(alpha, s.w_low, s.w_high, w, False) / jw**alpha - 1.0)
        # Analytic band-edge error of the N -> infinity limit (up to 2.3 % here) plus 1 %
        # for the N = 5 chain (ripple bound 0.155 deg = 0.27 % in phase, similar in gain).
        assert np.all(np.abs(approx / ideal - 1.0) < edge + 1e-2)
    # The whole controller: a weighted sum of the per-term errors; the terms do not cancel
    # here (|term| <= |G|), so the largest per-term bound applies: 2.3 % + 1 % (measured
    # 0.7 %).
    rel = np.abs(c.approx_freqresp(w) / c.continuous_freqresp(w, rolloff=True) - 1.0)
    assert np.max(rel) < 3.3e-2


def test_pid_reduces_exactly():
    s = FOPIDSettings(rolloff_frequency=500.0)
    kp, ki, kd = 2.0, 30.0, 0.05
    pid = PID(kp, ki, kd, s)
    w = np.logspace(-2, 3, 100)
    jw = 1j * w
    wf = s.rolloff_frequency
    ideal = kp + ki / jw + kd * jw * wf / (jw + wf)
    # Integer orders are realised exactly: analogue zpk == textbook PID to rounding.
    np.testing.assert_allclose(pid.approx_freqresp(w), ideal, rtol=1e-13)
    # Discrete: closed-form pre-warped Tustin, s -> c (z - 1)/(z + 1).
    cw = s.warp / math.tan(0.5 * s.warp * s.dt)
    z = np.exp(1j * w * s.dt)
    sd = cw * (z - 1) / (z + 1)
    expected = kp + ki / sd + kd * sd * wf / (sd + wf)
    np.testing.assert_allclose(pid.discrete_freqresp(w), expected, rtol=1e-10)
    # Time domain: constant error through the Tustin integrator gives a ramp
    # u_k = kp e + ki e (2k + 1)/c (kd = 0 here).
    pi_ = PID(kp, ki, 0.0, s)
    e = 0.3
    u = np.array([pi_.step(e) for _ in range(50)])
    k = np.arange(50)
    np.testing.assert_allclose(u, kp * e + ki * e * (2 * k + 1) / cw, rtol=1e-12)


def test_step_matches_sosfilt_and_channels_independent():
    rng = np.random.default_rng(4)
    e = rng.normal(size=(400, 4))
    c = FOPID(GAINS, FOPIDSettings(), n_channels=4)
    u = np.array([c.step(ek) for ek in e])
    expected = GAINS.kp * e + sosfilt(c.sos_i, GAINS.ki * e, axis=0) + sosfilt(c.sos_d, e, axis=0)
    # Same DF2T recursion in scipy's C code: differences are rounding only.
    np.testing.assert_allclose(u, expected, rtol=0, atol=1e-10)
    single = FOPID(GAINS, FOPIDSettings())
    u2 = np.array([single.step(ek) for ek in e[:, 2]])
    np.testing.assert_array_equal(u2, u[:, 2])


CASADI_CASES = [
    (GAINS, {"anti_windup": "back-calculation"}),
    (GAINS, {"anti_windup": "back-calculation", "aw_gain": 0.0}),
    (GAINS, {"anti_windup": "clamping"}),
    (GAINS, {"anti_windup": "none"}),
    (GAINS, {"anti_windup": "clamping", "approximation": "refined"}),
    (FOPIDGains(kp=0.5, ki=0.0, kd=0.02, lam=0.5, mu=1.0), {"anti_windup": "back-calculation"}),
    (FOPIDGains(kp=0.0, ki=8.0, kd=0.01, lam=1.0, mu=1.0), {"anti_windup": "clamping"}),
    (FOPIDGains(kp=1.0, ki=3.0, kd=0.001, lam=1.5, mu=1.3), {"anti_windup": "back-calculation"}),
]


def _saturating_errors(seed, n=300, channels=4):
    rng = np.random.default_rng(seed)
    bias = np.where(np.arange(n) < n // 2, 1.0, -1.0)[:, None]
    return rng.normal(scale=1.0, size=(n, channels)) + bias


@pytest.mark.parametrize("method", ["tustin", "matched"])
@pytest.mark.parametrize(("gains", "extra"), CASADI_CASES)
def test_casadi_step_identical_to_python(gains, extra, method):
    base = {"u_min": -0.8, "u_max": 1.2, "discretization": method, "aw_gain": 50.0}
    s = FOPIDSettings(**(base | extra))
    c = FOPID(gains, s, n_channels=4)
    f = c.casadi_step()
    assert f.name() == "fopid_step" and f.size1_in(0) == c.n_states
    x = np.zeros(c.n_states)
    saturated = 0
    for ek in _saturating_errors(5):
        u_py = c.step(ek)
        x_next, u_ca = f(x, ek)
        x = np.asarray(x_next).ravel()
        u_ca = np.asarray(u_ca).ravel()
        # Same operations in the same order (constant products are pre-folded so CasADi's
        # simplifier cannot reassociate them): equal to 1e-12, bitwise in practice.
        np.testing.assert_allclose(u_ca, u_py, rtol=0, atol=1e-12)
        np.testing.assert_allclose(x, c.state, rtol=0, atol=1e-12)
        saturated += int(np.sum((u_py == s.u_max) | (u_py == s.u_min)))
    assert saturated > 50  # the sequence really exercises the saturation branches


def test_casadi_step_exports_to_c(tmp_path):
    import shutil
    import subprocess

    import casadi as ca

    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        pytest.skip("no C compiler on PATH")
    s = FOPIDSettings(u_min=-0.8, u_max=1.2, anti_windup="clamping")
    c = FOPID(GAINS, s, n_channels=4)
    f = c.casadi_step()
    src = tmp_path / "fopid_step.c"
    lib = tmp_path / "fopid_step.so"
    gen = ca.CodeGenerator(src.name, {"with_header": False})
    gen.add(f)
    gen.generate(str(tmp_path) + "/")
    # -ffp-contract=off: no fused multiply-add, so C does the same roundings as Python.
    subprocess.run(
        [cc, "-O2", "-ffp-contract=off", "-shared", "-fPIC", str(src), "-o", str(lib)],
        check=True,
    )
    g = ca.external("fopid_step", str(lib))
    x = np.zeros(c.n_states)
    for ek in _saturating_errors(6, n=200):
        u_py = c.step(ek)
        x_next, u_c = g(x, ek)
        x = np.asarray(x_next).ravel()
        np.testing.assert_allclose(np.asarray(u_c).ravel(), u_py, rtol=0, atol=1e-12)
    np.testing.assert_allclose(x, c.state, rtol=0, atol=1e-12)


@pytest.mark.parametrize("approximation", ["oustaloup", "refined"])
@pytest.mark.parametrize("method", ["tustin", "matched"])
def test_realisations_are_stable_over_order_grid(approximation, method):
    s = FOPIDSettings(approximation=approximation, discretization=method)
    for lam in (0.3, 0.5, 1.0, 1.5, 2.0):
        for mu in (0.3, 0.8, 1.0, 1.5, 2.0):
            c = FOPID(FOPIDGains(kp=1.0, ki=1.0, kd=0.01, lam=lam, mu=mu), s)
            # Splitting rule: s^-lam keeps trunc(lam) exact integrators (the refined filter's
            # floor split cancels its extra origin zero against one of floor's poles).
            n_integrators = int(lam)
            for (_z, p, _k), n_unit in (
                (c.integral_zpk(True), n_integrators),
                (c.derivative_zpk(True), 0),
            ):
                # Exact integrators sit at z = 1 (to rounding of the maps, 1e-12); every
                # other pole lies strictly inside the unit circle.
                unit = np.abs(p - 1.0) < 1e-12
                assert np.sum(unit) == n_unit
                assert np.all(np.abs(p[~unit]) < 1.0)
            assert np.all(np.isfinite(c.sos_i)) and np.all(np.isfinite(c.sos_d))


AW_GAINS = FOPIDGains(kp=0.2, ki=5.0, kd=0.0, lam=0.8, mu=1.0)


def _windup_run(anti_windup, approximation):
    """3 s of error +2 (command saturates at +1), then -0.5: (commands, steps to leave)."""
    s = FOPIDSettings(u_min=-1.0, u_max=1.0, anti_windup=anti_windup, approximation=approximation)
    c = FOPID(AW_GAINS, s)
    u = [c.step(2.0) for _ in range(3000)]
    n = 0
    while c.step(-0.5) >= 1.0 and n < 20000:
        n += 1
    return np.array(u), n


@pytest.fixture(scope="module", params=["oustaloup", "refined"])
def no_anti_windup(request):
    return request.param, _windup_run("none", request.param)


@pytest.mark.parametrize("anti_windup", ["back-calculation", "clamping"])
def test_anti_windup_bounds_recovery(anti_windup, no_anti_windup):
    approximation, (u_none, n_none) = no_anti_windup
    u_aw, n_aw = _windup_run(anti_windup, approximation)
    assert np.all((u_aw >= -1.0) & (u_aw <= 1.0)) and np.all(u_none <= 1.0)
    assert np.sum(u_aw >= 1.0 - 2e-2) > 2900  # it really sits at the limit
    # With anti-windup the integral path holds near u_max - kp e = 0.6, so the reversed
    # command -0.1 + 0.6 leaves saturation at once (bound: 5 samples).  Without it the
    # path winds up to ~ki e wl^-lam ~ 60 and drains through the slow poles (> 5000).
    assert n_aw <= 5
    assert n_none > 1000 * max(n_aw, 1)


def test_state_and_reset_roundtrip():
    c = FOPID(GAINS, FOPIDSettings(u_max=1.0), n_channels=2)
    for _ in range(20):
        c.step(np.array([0.5, -0.2]))
    x = c.state
    u_next = c.step(np.array([0.1, 0.1]))
    c.reset(x)
    np.testing.assert_array_equal(c.step(np.array([0.1, 0.1])), u_next)
    c.reset()
    np.testing.assert_array_equal(c.state, np.zeros(c.n_states))


@pytest.mark.parametrize(
    ("cls", "kwargs", "field"),
    [
        (FOPIDSettings, {"w_high": 4000.0}, "w_high"),  # pi/dt = 3141.6 rad/s at 1 kHz
        (FOPIDSettings, {"w_low": 2000.0, "w_high": 1000.0}, "w_high"),
        (FOPIDSettings, {"order": 0}, "order"),
        (FOPIDSettings, {"rolloff_frequency": 5000.0}, "rolloff_frequency"),
        (FOPIDSettings, {"discretization": "zoh"}, "discretization"),
        (FOPIDSettings, {"u_min": 1.0, "u_max": -1.0}, "u_max"),
        (FOPIDSettings, {"anti_windup": "magic"}, "anti_windup"),
        (FOPIDSettings, {"dt": float("nan")}, "dt"),
        (FOPIDGains, {"lam": 0.0}, "lam"),
        (FOPIDGains, {"mu": 2.5}, "mu"),
        (FOPIDGains, {"ki": -1.0}, "ki"),
    ],
)
def test_settings_bad_input(cls, kwargs, field):
    with pytest.raises(ParameterError, match=field):
        cls(**kwargs)


def test_step_rejects_nan_and_improper_discretisation():
    c = FOPID(GAINS)
    with pytest.raises(ParameterError, match="error"):
        c.step(float("nan"))
    with pytest.raises(ParameterError, match="proper"):
        discretize_zpk(np.array([-1.0, -2.0]), np.array([-3.0]), 1.0, 1e-3)


def test_block_steps_as_the_python_controller():
    rng = np.random.default_rng(5)
    e = rng.normal(size=(200, 4))
    c = FOPID(GAINS, FOPIDSettings(), n_channels=4)
    block = c.block()
    assert block.input_names == ("error",) and block.output_names == ("command",)
    assert block.sample_time == FOPIDSettings().dt and block.exportable
    u_py = np.array([c.step(ek) for ek in e])
    x = block.initial_state()
    u_blk = []
    for ek in e:
        x, uk = block.step(x, ek)
        u_blk.append(uk)
    # the same floating-point operations in the same order (class docstring): equal up to
    # the last bit, allowed 1e-12 for CasADi's evaluation order of the anti-windup sums
    np.testing.assert_allclose(np.array(u_blk), u_py, rtol=0, atol=1e-12)
