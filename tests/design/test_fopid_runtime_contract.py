"""Contract of ehas.design.fopid's runtime: the argument checks, the section cascade, the
Python step, the CasADi step, the block, the state and the PID (docs/testing/mutation.md,
"fopid-runtime").

The expectations are independent of the kernel the controller runs: SciPy's sosfilt (its
own direct-form II transposed recursion, started from given section states), the Tustin
PID written out by hand, the closed-form fractional integral of a step and its
Grünwald–Letnikov sum, the block contract of ehas.solvers.block, and the messages the
validation module's format gives (owner.name = value: allowed rule).
"""

from __future__ import annotations

import math
import re
from fractions import Fraction

import casadi as ca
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
    _CasadiOps,
    _FloatOps,
    gl_derivative,
    oustaloup,
    oustaloup_refined,
)
from ehas.errors import ParameterError
from ehas.solvers.block import Signal

FRACTIONAL = FOPIDGains(kp=0.8, ki=4.0, kd=0.02, lam=0.6, mu=0.7)


def _exact(message: str) -> str:
    return "^" + re.escape(message) + "$"


# ------------------------------------------------------------------ argument checks
@pytest.mark.parametrize("fun", [oustaloup, oustaloup_refined])
def test_operator_band_and_order_messages(fun) -> None:
    cases = [
        ((0.5, 0.0, 10.0, 2), "w_low = 0.0: allowed a finite number > 0"),
        ((0.5, 1.0, math.nan, 2), "w_high = nan: allowed a finite number"),
        ((0.5, 2.0, 2.0, 2), "w_high must be > w_low = 2.0 rad/s, got 2.0"),
        ((0.5, 2.0, 1.0, 2), "w_high must be > w_low = 2.0 rad/s, got 1.0"),
        ((5.5, 1.0, 10.0, 2), "alpha must satisfy |alpha| <= 5.0, got 5.5"),
        ((-5.01, 1.0, 10.0, 2), "alpha must satisfy |alpha| <= 5.0, got -5.01"),
        ((math.inf, 1.0, 10.0, 2), "alpha = inf: allowed a finite number"),
    ]
    for args, message in cases:
        with pytest.raises(ParameterError, match=_exact(message)):
            fun(*args)
    # The edges are allowed: |alpha| = 5 (five zeros or poles at the origin), a narrow band.
    z, p, k = fun(5.0, 1.0, 10.0, 2)
    np.testing.assert_array_equal(z, np.zeros(5))
    assert p.size == 0 and k == 1.0
    z, p, k = fun(-5.0, 1.0, 1.0 + 1e-9, 2)
    np.testing.assert_array_equal(p, np.zeros(5))
    assert z.size == 0 and k == 1.0


def test_gl_stepper_messages_and_its_shortest_settings() -> None:
    cases = [
        ((math.nan, 1e-3, 3), "alpha = nan: allowed a finite number"),
        ((0.5, 0.0, 3), "h = 0.0: allowed a finite number > 0"),
        ((0.5, 1e-3, 0), "memory = 0: allowed an integer >= 1"),
        ((0.5, 1e-3, 2, 0), "n_channels = 0: allowed an integer >= 1"),
    ]
    for args, message in cases:
        with pytest.raises(ParameterError, match=_exact(message)):
            GLDifferintegrator(*args)
    # Memory 1: D^a x_k = h^-a w_0 x_k with w_0 = 1; one channel returns a float.
    gl = GLDifferintegrator(0.5, 0.01, 1)
    assert gl.alpha == 0.5 and gl.h == 0.01 and gl.memory == 1 and gl.n_channels == 1
    y = gl.step(3.0)
    assert type(y) is float and y == pytest.approx(3.0 / 0.1, rel=1e-15)


def test_gl_stepper_reset_forgets_the_history() -> None:
    x = np.array([1.0, -2.0, 0.5, 4.0, 3.0])
    fresh = GLDifferintegrator(0.7, 1e-2, 4, 2).step([x[0], -x[0]])
    gl = GLDifferintegrator(0.7, 1e-2, 4, 2)
    for v in x:
        gl.step([v, 2 * v])
    gl.reset()
    again = gl.step([x[0], -x[0]])
    np.testing.assert_array_equal(again, fresh)
    # ... and the stepper goes on as a fresh one: the GL sum of the same samples.
    seq = [again] + [gl.step([v, -v]) for v in x[1:]]
    want = gl_derivative(np.column_stack([x, -x]), 0.7, 1e-2, memory=4)
    np.testing.assert_allclose(np.array(seq), want, rtol=1e-13)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"kp": -1.0}, "FOPIDGains.kp = -1.0: allowed a finite number >= 0"),
        ({"ki": -0.5}, "FOPIDGains.ki = -0.5: allowed a finite number >= 0"),
        ({"kd": math.nan}, "FOPIDGains.kd = nan: allowed a finite number >= 0"),
        ({"lam": 0.0}, "FOPIDGains.lam = 0.0: allowed 0 < lam <= 2"),
        ({"lam": 2.5}, "FOPIDGains.lam = 2.5: allowed 0 < lam <= 2"),
        ({"mu": 0.0}, "FOPIDGains.mu = 0.0: allowed 0 < mu <= 2"),
        ({"mu": -1.0}, "FOPIDGains.mu = -1.0: allowed 0 < mu <= 2"),
    ],
)
def test_gain_messages(change, message) -> None:
    with pytest.raises(ParameterError, match=_exact(message)):
        FOPIDGains(**change)


def test_gains_accept_the_edges() -> None:
    g = FOPIDGains(kp=0.0, ki=0.0, kd=0.0, lam=2.0, mu=2.0)
    assert (g.kp, g.ki, g.kd, g.lam, g.mu) == (0.0, 0.0, 0.0, 2.0, 2.0)
    FOPIDGains(lam=1e-9, mu=1e-9)


NYQ = "3141.59"  # pi/dt at the default dt = 1 ms, as the messages print it (6 digits)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"dt": 0.0}, "FOPIDSettings.dt = 0.0: allowed a finite number > 0"),
        ({"w_low": -1.0}, "FOPIDSettings.w_low = -1.0: allowed a finite number > 0"),
        ({"w_high": math.inf}, "FOPIDSettings.w_high = inf: allowed a finite number"),
        ({"w_high": 0.1}, "FOPIDSettings.w_high must be > w_low = 0.1 rad/s, got 0.1"),
        ({"w_high": math.pi / 1e-3},
         f"FOPIDSettings.w_high must be < Nyquist pi/dt = {NYQ} rad/s, got "
         f"{math.pi / 1e-3!r}"),
        ({"order": 0}, "FOPIDSettings.order = 0: allowed an integer >= 1"),
        ({"approximation": "cfe"},
         "FOPIDSettings.approximation must be one of ('oustaloup', 'refined'), got 'cfe'"),
        ({"rolloff_frequency": 0.0},
         "FOPIDSettings.rolloff_frequency = 0.0: allowed a finite number > 0"),
        ({"rolloff_frequency": 3200.0},
         f"FOPIDSettings.rolloff_frequency must be < pi/dt = {NYQ} rad/s, got 3200.0"),
        ({"rolloff_frequency": math.pi / 1e-3},
         f"FOPIDSettings.rolloff_frequency must be < pi/dt = {NYQ} rad/s, got "
         f"{math.pi / 1e-3!r}"),
        ({"discretization": "zoh"},
         "FOPIDSettings.discretization must be one of ('tustin', 'matched'), got 'zoh'"),
        ({"warp_frequency": 0.0},
         "FOPIDSettings.warp_frequency = 0.0: allowed a finite number > 0"),
        ({"warp_frequency": math.pi / 1e-3},
         f"FOPIDSettings.warp_frequency must be < pi/dt = {NYQ} rad/s, got "
         f"{math.pi / 1e-3!r}"),
        ({"u_min": "low"}, "FOPIDSettings.u_min must be a real number, got 'low'"),
        ({"u_max": math.nan}, "FOPIDSettings.u_max must be a real number, got nan"),
        ({"u_min": False, "u_max": True}, "FOPIDSettings.u_min must be a real number, got False"),
        ({"u_max": True}, "FOPIDSettings.u_max must be a real number, got True"),
        ({"u_min": 1.0, "u_max": 1.0}, "FOPIDSettings.u_max must be > u_min = 1.0, got 1.0"),
        ({"u_min": 2.0, "u_max": -1.0},
         "FOPIDSettings.u_max must be > u_min = 2.0, got -1.0"),
        ({"anti_windup": "magic"},
         "FOPIDSettings.anti_windup must be one of ('back-calculation', 'clamping', "
         "'none'), got 'magic'"),
        ({"aw_gain": math.nan}, "FOPIDSettings.aw_gain = nan: allowed a finite number"),
        ({"aw_gain": -1.0}, "FOPIDSettings.aw_gain must be >= 0, got -1.0"),
    ],
)
def test_settings_messages(change, message) -> None:
    with pytest.raises(ParameterError, match=_exact(message)):
        FOPIDSettings(**change)


def test_settings_accept_the_edges() -> None:
    below = math.nextafter(math.pi / 1e-3, 0.0)   # the largest frequency below Nyquist
    s = FOPIDSettings(w_high=below, rolloff_frequency=below, warp_frequency=below,
                      aw_gain=0.0, u_min=-2, u_max=np.float64(3.0), order=1)
    assert s.warp == below
    assert FOPIDSettings(w_low=4.0, w_high=9.0).warp == 6.0      # sqrt(w_low w_high)
    assert FOPIDSettings(dt=1e-2, w_high=300.0, rolloff_frequency=300.0).dt == 1e-2
    for a in ("oustaloup", "refined"):
        FOPIDSettings(approximation=a)
    for d in ("tustin", "matched"):
        FOPIDSettings(discretization=d)
    for aw in ("back-calculation", "clamping", "none"):
        FOPIDSettings(anti_windup=aw)
    FOPIDSettings(u_min=-math.inf, u_max=math.inf)


# ------------------------------------------------------------------ kernel operations
def test_float_and_casadi_operations_truth_tables() -> None:
    assert _FloatOps.where(True, 1.0, 2.0) == 1.0 and _FloatOps.where(False, 1.0, 2.0) == 2.0
    for a in (False, True):
        for b in (False, True):
            assert bool(_FloatOps.logical_and(a, b)) == (a and b)
            assert bool(_FloatOps.logical_or(a, b)) == (a or b)
    c = ca.SX.sym("c")
    f = ca.Function("w", [c], [_CasadiOps.where(c > 0, 1.0, 2.0)])
    assert float(f(1.0)) == 1.0 and float(f(-1.0)) == 2.0


def test_cascade_is_the_direct_form_two_transposed_recursion_by_hand() -> None:
    # Section (b0, b1, b2, 1, a1, a2) with states (s1, s2), input x:
    #   y = b0 x + s1,  s1' = b1 x - a1 y + s2,  s2' = b2 x - a2 y;  y feeds the next one.
    # Binary fractions: every product is exact.
    sos = ((0.5, 0.25, 0.125, 1.0, -0.5, 0.25), (2.0, -1.0, 0.5, 1.0, 0.25, -0.5))
    y, states = FOPID._cascade(sos, [1.0, 2.0, -1.0, 0.5], 2.0)
    # First: y = 1 + 1 = 2, s1' = 0.5 + 1 + 2 = 3.5, s2' = 0.25 - 0.5 = -0.25.
    # Second (x = 2): y = 4 - 1 = 3, s1' = -2 - 0.75 + 0.5 = -2.25, s2' = 1 + 1.5 = 2.5.
    assert y == 3.0
    assert states == [3.5, -0.25, -2.25, 2.5]
    assert FOPID._cascade((), [], 1.5) == (1.5, [])


# ------------------------------------------------------------------ the step and its state
def _split_state(c: FOPID, flat: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Per channel: the integral-path and derivative-path section states as sosfilt's zi
    (sections x 2) and the anti-windup memory (the documented layout)."""
    n_i, n_d = 2 * len(c.sos_i), 2 * len(c.sos_d)
    out = []
    for row in flat.reshape(c.n_channels, c.states_per_channel):
        out.append((row[:n_i].reshape(-1, 2), row[n_i:n_i + n_d].reshape(-1, 2), row[-1]))
    return out


def _sosfilt_run(c: FOPID, x0: np.ndarray, errors: np.ndarray):
    """Commands and final state of an unsaturated FOPID without anti-windup by SciPy."""
    g = c.gains
    u = np.empty_like(errors)
    final = []
    for ch, (zi_i, zi_d, _mem) in enumerate(_split_state(c, x0)):
        e = errors[:, ch]
        y_i, zf_i = sosfilt(c.sos_i, g.ki * e, zi=zi_i)
        y_d, zf_d = sosfilt(c.sos_d, e, zi=zi_d)
        u[:, ch] = g.kp * e + y_i + y_d
        final.append(np.concatenate([zf_i.ravel(), zf_d.ravel(), [0.0]]))
    return u, np.concatenate(final)


def test_step_from_a_given_state_matches_sosfilt_in_the_documented_layout() -> None:
    s = FOPIDSettings(anti_windup="none")
    c = FOPID(FRACTIONAL, s, n_channels=3)
    rng = np.random.default_rng(11)
    x0 = rng.normal(size=c.n_states)
    errors = rng.normal(size=(40, 3))
    want_u, want_x = _sosfilt_run(c, x0, errors)
    c.reset(x0)
    np.testing.assert_array_equal(c.state, x0)
    got = np.array([c.step(e) for e in errors])
    # Same recursion in SciPy's C code; K_I folded into the first numerator (one rounding
    # per sample) through poles near z = 1 over 40 samples: 1e-10 on values of order 10.
    np.testing.assert_allclose(got, want_u, rtol=0, atol=1e-10)
    np.testing.assert_allclose(c.state, want_x, rtol=0, atol=1e-10)
    # The CasADi step from the same state, channel-major, gives the same.
    f = c.casadi_step()
    x = x0.copy()
    for k, e in enumerate(errors):
        x_next, u = f(x, e)
        x = np.asarray(x_next).ravel()
        np.testing.assert_allclose(np.asarray(u).ravel(), want_u[k], rtol=0, atol=1e-10)
    np.testing.assert_allclose(x, want_x, rtol=0, atol=1e-10)


def test_step_types_and_messages() -> None:
    one = FOPID(FRACTIONAL)
    u = one.step(np.array([0.5]))
    assert type(u) is float
    two = FOPID(FRACTIONAL, n_channels=2)
    u2 = two.step([0.5, 0.5])
    assert isinstance(u2, np.ndarray) and u2.shape == (2,) and u2[0] == u2[1] == u
    assert FOPID(FRACTIONAL).step(Fraction(1, 2)) == u   # a real number, read as a float
    with pytest.raises(ParameterError,
                       match=_exact("error must be 1 finite value(s), got [1.0, 2.0]")):
        one.step([1.0, 2.0])
    with pytest.raises(ParameterError,
                       match=_exact("error must be 2 finite value(s), got [1.0, nan]")):
        two.step([1.0, math.nan])
    state_before = one.state.copy()
    for bad in ("0.5", None, True, 0.5 + 0.0j, [None]):
        # a boolean, a string (even one that reads as a number), a complex number or None
        # is not an error sample: refused with the value as given, not as NaN or 1.0
        with pytest.raises(ParameterError,
                           match=_exact(f"error must be 1 finite value(s), got {bad!r}")):
            one.step(bad)
    np.testing.assert_array_equal(one.state, state_before)   # a refused step changes nothing


def test_state_reset_and_initial_state() -> None:
    c = FOPID(FRACTIONAL, n_channels=2)
    n = c.n_states
    assert n == 2 * c.states_per_channel
    assert c.states_per_channel == 2 * len(c.sos_i) + 2 * len(c.sos_d) + 1
    np.testing.assert_array_equal(c.initial_state(), np.zeros(n))
    assert c.initial_state().shape == (n,)
    for _ in range(5):
        c.step([1.0, -1.0])
    assert np.all(c.initial_state() == 0.0) and np.any(c.state != 0.0)
    x = np.arange(n, dtype=float)
    c.reset(x)
    np.testing.assert_array_equal(c.state, x)
    c.reset()
    np.testing.assert_array_equal(c.state, np.zeros(n))
    with pytest.raises(ParameterError,
                       match=_exact(f"state must be {n} finite values, got shape (3,)")):
        c.reset(np.zeros(3))
    bad = np.zeros(n)
    bad[4] = math.nan
    with pytest.raises(ParameterError,
                       match=_exact(f"state must be {n} finite values, got shape ({n},)")):
        c.reset(bad)
    c.reset(np.zeros((2, c.states_per_channel)))   # any shape of n values is flattened
    np.testing.assert_array_equal(c.state, np.zeros(n))
    c.reset([Fraction(k, 4) for k in range(n)])     # any real numbers, read as floats
    np.testing.assert_array_equal(c.state, np.arange(n) / 4)


# ------------------------------------------------------------------ the PID by hand
def _tustin_constant(s: FOPIDSettings) -> float:
    return s.warp / math.tan(0.5 * s.warp * s.dt)


def test_pid_zpk_are_the_exact_integrator_and_filtered_differentiator() -> None:
    s = FOPIDSettings(rolloff_frequency=400.0)
    kd, wf = 0.05, 400.0
    pid = PID(2.0, 30.0, kd, s)
    c = _tustin_constant(s)
    z, p, k = pid.integral_zpk()
    assert z.size == 0 and k == 1.0
    np.testing.assert_array_equal(p, [0.0])
    z, p, k = pid.integral_zpk(discrete=True)      # 1/s -> (z + 1)/(c (z - 1))
    np.testing.assert_allclose(z, [-1.0], rtol=1e-15)
    np.testing.assert_allclose(p, [1.0], rtol=1e-15)
    assert k == pytest.approx(1.0 / c, rel=1e-13)
    z, p, k = pid.derivative_zpk()                 # kd s wf / (s + wf)
    np.testing.assert_array_equal(z, [0.0])
    np.testing.assert_allclose(p, [-wf], rtol=1e-15)
    assert k == pytest.approx(kd * wf, rel=1e-15)
    z, p, k = pid.derivative_zpk(discrete=True)    # kd wf c (z - 1)/((c + wf) z - (c - wf))
    np.testing.assert_allclose(z, [1.0], rtol=1e-15)
    np.testing.assert_allclose(p, [(c - wf) / (c + wf)], rtol=1e-13)
    assert k == pytest.approx(kd * wf * c / (c + wf), rel=1e-13)


def test_pid_passes_gains_settings_and_channels() -> None:
    s = FOPIDSettings(dt=2e-3, w_high=500.0, rolloff_frequency=800.0)
    pid = PID(1.5, 2.5, 0.01, s, n_channels=3)
    assert pid.gains == FOPIDGains(kp=1.5, ki=2.5, kd=0.01, lam=1.0, mu=1.0)
    assert pid.settings is s and pid.n_channels == 3 and pid.name == "pid"
    assert PID(1.0, 0.0, 0.0).settings == FOPIDSettings() and PID(1.0, 0.0, 0.0).n_channels == 1


def test_casadi_step_first_sample_of_the_pid_by_hand() -> None:
    # From rest, the first command of Tustin's PID is e0 (kp + ki/c + kd wf c/(c + wf)):
    # the first impulse-response samples of the two discrete paths above.
    s = FOPIDSettings(rolloff_frequency=400.0, anti_windup="none")
    kp, ki, kd, wf = 2.0, 30.0, 0.05, 400.0
    c = _tustin_constant(s)
    pid = PID(kp, ki, kd, s, n_channels=2)
    f = pid.casadi_step()
    e0 = np.array([0.3, -1.2])
    x1, u0 = f(pid.initial_state(), e0)
    np.testing.assert_allclose(np.asarray(u0).ravel(), e0 * (kp + ki / c + kd * wf * c / (c + wf)),
                               rtol=1e-13)
    # The second sample of a constant error (step responses): the integrator's is
    # 3/c, (2k + 1)/c at k = 1; the differentiator's d0 + d0 (pole - 1) = d0 pole, with
    # d0 = kd wf c/(c + wf) and pole (c - wf)/(c + wf).
    _, u1 = f(x1, e0)
    pole = (c - wf) / (c + wf)
    d0 = kd * wf * c / (c + wf)
    want = e0 * (kp + 3 * ki / c + d0 * pole)
    np.testing.assert_allclose(np.asarray(u1).ravel(), want, rtol=1e-12)


def test_fractional_integral_of_a_step_against_gl_and_the_closed_form() -> None:
    # K_I s^-0.5 of a unit step is t^0.5/Gamma(1.5) (Riemann-Liouville); Oustaloup N = 5
    # over 1e-2..1e3 rad/s, Tustin at 1 kHz.  From 20 ms to 2 s (inside the band, past the
    # half-sample offset of Tustin's first samples) the CasADi step is within 1 % of the
    # closed form and of the Grünwald–Letnikov sum (measured 0.64 % and 0.64 %; GL itself is
    # within 0.6 % of the closed form there, O(h) from its first samples).
    s = FOPIDSettings(w_low=0.01, w_high=1000.0, order=5, anti_windup="none")
    c = FOPID(FOPIDGains(kp=0.0, ki=1.0, kd=0.0, lam=0.5, mu=1.0), s)
    f = c.casadi_step()
    x = c.initial_state()
    u = np.empty(2000)
    for k in range(u.size):
        x, uk = f(x, 1.0)
        u[k] = float(uk)
    t = (np.arange(u.size) + 1) * s.dt
    closed = np.sqrt(t) / gamma(1.5)
    gl = gl_derivative(np.ones(u.size), -0.5, s.dt)
    kept = t >= 0.02
    assert np.max(np.abs(u[kept] / closed[kept] - 1.0)) < 0.01
    assert np.max(np.abs(u[kept] / gl[kept] - 1.0)) < 0.01


# ------------------------------------------------------------------ the CasADi function
def test_casadi_step_interface() -> None:
    c = FOPID(FRACTIONAL, n_channels=3)
    f = c.casadi_step()
    assert f.name() == "fopid_step"
    assert f.name_in() == ["state", "error"] and f.name_out() == ["state_next", "command"]
    assert (f.size1_in(0), f.size1_in(1)) == (c.n_states, 3)
    assert (f.size1_out(0), f.size1_out(1)) == (c.n_states, 3)
    assert c.casadi_step("corner_fopid").name() == "corner_fopid"


# ------------------------------------------------------------------ the block
def test_block_follows_the_block_contract() -> None:
    s = FOPIDSettings(dt=2e-3, w_high=500.0, rolloff_frequency=800.0)
    c = FOPID(FRACTIONAL, s, n_channels=2)
    b = c.block()
    assert b.name == "fopid" and b.sample_time == 2e-3 and b.n_states == c.n_states
    assert [(p.name, p.size, p.unit) for p in b.inputs] == [("error", 2, "-")]
    assert [(p.name, p.size, p.unit) for p in b.outputs] == [("command", 2, "-")]
    np.testing.assert_array_equal(b.initial_state(), np.zeros(c.n_states))
    rng = np.random.default_rng(3)
    x0 = rng.normal(size=c.n_states)
    e = np.array([0.4, -0.7])
    x1, u = b.step(x0, e)
    c.reset(x0)
    np.testing.assert_allclose(np.ravel(u), c.step(e), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.ravel(x1), c.state, rtol=0, atol=1e-12)
    # Own ports (units carried) and name; the PID's default name is "pid".
    err, cmd = Signal("force_error", 2, "N"), Signal("feedback", 2, "A")
    own = c.block(error=err, command=cmd, name="corner_loop")
    assert own.name == "corner_loop" and own.inputs == (err,) and own.outputs == (cmd,)
    assert PID(1.0, 1.0, 0.0).block().name == "pid"
