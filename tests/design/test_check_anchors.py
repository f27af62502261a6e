"""Analytic anchors of the check layer (ehas.design.lyapunov): every figure here is compared
with a closed-form value computed in this file, not with the function under test.

* Trajectory check: the scalar plant ẋ = u + d under the nominal law u = −Kx.  The sampled
  loop is x_{k+1} = x_k + Δt(−Kx_k + d) exactly (RK4 of a constant derivative is exact), so
  e_k = a + (e_0 − a)(1 − KΔt)^k with a = d/K, and with Q_0 = q_0 the constants are
  Q_L = q_0/(2K), c_1 = K, c_2/c_1 = ½Q_L a² (module notes of lyapunov.py; checked by hand in
  test_lyapunov.py).  Hence V/bound = e_k²/(a² + (e_0² − a²)e^{−Kt_k}) at every sample,
  and the check's figure is the informative margin min (1 − V/bound) over t ≥ ln 2 / c_1
  (or 1 − V/bound where V breaks its bound earlier).
* LMI margins: (i) ẋ = −(1 − sσ/0.7)x, σ ∈ [−1, 1]: every certificate exists iff s < 0.7;
  (ii) ẍ + cẋ + kx = 0, k ∈ [1 − s, 1 + s]: a common quadratic Lyapunov function of two
  companion matrices exists iff A₁A₂ has no negative real eigenvalue (Shorten & Narendra,
  IEEE TAC 48(4), 2003), i.e. iff (√k₂ − √k₁)² < c², i.e. s < √(1 − (1 − c²/2)²); an
  affine parameter-dependent one, V = (k + εc)x² + 2εxẋ + ẋ² (0 < ε < c, V̇ = −2εkx² −
  2(c − ε)ẋ², ∂A/∂k makes the multi-convexity term zero), exists for every k > 0, i.e. s < 1.
"""

from __future__ import annotations

import dataclasses
import math

import casadi as ca
import numpy as np
import pytest

from ehas.design.lie import ControlAffineSystem
from ehas.design.lyapunov import (
    ROUNDOFF_RATIO,
    LyapunovBound,
    estimate_residual,
    lyapunov_bound,
    lyapunov_check,
    lyapunov_values,
    robust_lmi_check,
    robust_lmi_margin,
    simulate_closed_loop,
    trajectory_check,
)
from ehas.design.rmpc import derive_rmpc

DT = 1e-3  # controller sample time [s]
T = 0.5  # prediction horizon [s]; Chen's (1, 0) gain is K = 1.5/T = 3 1/s
K = 1.5 / T
Q0 = 2.0


def _scalar_loop(d: float, e0: float, duration: float):
    x = ca.SX.sym("x", 1)
    u = ca.SX.sym("u", 1)
    p = ca.SX.sym("p", 0)
    sys = ControlAffineSystem.from_dynamics(x, u, u, x, ca.SX(0, 1))
    plant = ca.Function("plant", [x, u, p], [u + d])
    law = derive_rmpc(sys, T)
    res = estimate_residual(law, plant, ([-1.0], [1.0]), n_fit=50, n_check=50)
    bound = lyapunov_bound(law, res, Q0=Q0)
    traj = simulate_closed_loop(law, plant, [e0], duration, dt=DT)
    return law, bound, traj


def _analytic_ratio(d: float, e0: float, t: np.ndarray, floor_factor: float = 1.0,
                    c1: float = K) -> np.ndarray:
    """V_k / bound_k of the sampled scalar loop, in closed form (module docstring); the
    bound's floor c_2/c_1 multiplied by ``floor_factor``, its decay rate ``c1``."""
    a = d / K
    k = np.rint(t / DT)
    e = a + (e0 - a) * (1.0 - K * DT) ** k
    floor = floor_factor * a**2
    # the check's round-off allowance: ROUNDOFF_RATIO times max(V(0), c2/c1)
    atol = ROUNDOFF_RATIO * max(e0**2, floor)
    return e**2 / (floor + (e0**2 - floor) * np.exp(-c1 * t) + atol)


def _analytic_figure(d: float, e0: float, t: np.ndarray, floor_factor: float = 1.0,
                     c1: float = K) -> float:
    """The check's figure in closed form: min (1 - V/bound) over t >= ln 2 / c1 (the second
    half of the run when it ends before), or 1 - V/bound where V breaks its bound earlier."""
    ratio = _analytic_ratio(d, e0, t, floor_factor, c1)
    start = math.log(2.0) / c1
    start = start if start <= t[-1] else 0.5 * t[-1]
    late = (t >= start) & (t > 0)
    figure = float(np.min(1.0 - ratio[late]))
    before = (t > 0) & ~late
    if np.any(before) and np.max(ratio[before]) > 1.0 + ROUNDOFF_RATIO:
        figure = min(figure, 1.0 - float(np.max(ratio[before])))
    return figure


def _scaled_floor(bound: LyapunovBound, factor: float) -> LyapunovBound:
    chans = tuple(dataclasses.replace(c, c2=factor * c.c2) for c in bound.channels)
    return dataclasses.replace(bound, channels=chans, c2=factor * bound.c2)


# --------------------------------------------------------------------------------------------
# Trajectory check
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("d", "e0"), [(0.3, 1.0), (0.3, 0.0), (-0.2, 0.5)])
def test_trajectory_figure_equals_the_closed_form_margin(d: float, e0: float) -> None:
    law, bound, traj = _scalar_loop(d, e0, 2.0)
    QL = Q0 / (2 * K)
    assert bound.c1 == pytest.approx(K, rel=1e-12)
    assert bound.c2 / bound.c1 == pytest.approx(0.5 * QL * (d / K) ** 2, rel=1e-12)
    # V itself: ½ Q_L e² along the closed-form error sequence
    a = d / K
    e = a + (e0 - a) * (1.0 - K * DT) ** np.arange(traj.time.size)
    np.testing.assert_allclose(lyapunov_values(law, bound, traj)[:, 0], 0.5 * QL * e**2,
                               rtol=1e-9, atol=1e-15)
    res = trajectory_check(law, bound, traj)
    want = _analytic_figure(d, e0, traj.time)
    # the same numbers by two routes: agreement to round-off of the figure (a margin in
    # [0, 1]; its terms are O(1), so 1e-9 absolute)
    assert res.figure == pytest.approx(want, abs=1e-9)
    assert res.passed and 0.0 < res.figure < 1.0
    # the row says what its figure is and where the window starts: ln 2 / K = 0.231 s
    assert res.limit == f">= 0 (-{ROUNDOFF_RATIO:g} round-off)"
    assert f"min (bound - V)/bound over t >= {math.log(2.0) / K:.4g} s = " in res.detail
    assert "ln2/c1, where the bound's transient has halved" in res.detail


def test_the_figure_is_not_the_by_construction_first_samples() -> None:
    # d = 0.3, e0 = 1: at t = 1 ms V/bound = (1 - K dt)^2 e^{K dt}-ish, 1 - 0.3 %: the old
    # headline; the informative margin over t >= ln2/K is ~100 times larger
    law, bound, traj = _scalar_loop(0.3, 1.0, 2.0)
    res = trajectory_check(law, bound, traj)
    first = 1.0 - float(_analytic_ratio(0.3, 1.0, traj.time)[1])
    assert 0.0 < first < 0.004
    assert res.figure > 30 * first
    early = float(np.max(_analytic_ratio(0.3, 1.0, traj.time)[1:232]))
    assert f"before the window max V/bound = {early:.6g} at t = 0.001 s" in res.detail


@pytest.mark.parametrize("excess", [1.2, 1.5, 1.9])
def test_trajectory_between_the_bound_and_twice_it_is_a_violation(excess: float) -> None:
    # The floor c_2/c_1 lowered by 1/excess: after the transient V sits at `excess` times the
    # bound, between 1 and 2, a margin between 0 and -1.  A comparator loosened by a factor of
    # 2 (V/(2·bound), or a limit of -1) would pass all three; the check must fail them with
    # the figure in closed form.
    d, e0 = 0.3, 1.0
    law, bound, traj = _scalar_loop(d, e0, 6.0)
    low = _scaled_floor(bound, 1.0 / excess)
    res = trajectory_check(law, low, traj)
    want = _analytic_figure(d, e0, traj.time, 1.0 / excess)
    # 18 time constants: what is left of the bound's transient, e^{-18}/(c2/c1) ~ 2e-6
    assert want == pytest.approx(1.0 - excess, abs=1e-5)
    assert res.figure == pytest.approx(want, abs=1e-9)
    assert not res.passed
    assert f"-{ROUNDOFF_RATIO:g}" in res.limit


def test_trajectory_just_above_the_bound_is_a_violation() -> None:
    # the pass limit is -1e-9: a trajectory 1e-4 above its bound fails
    d, e0 = 0.3, 1.0
    law, bound, traj = _scalar_loop(d, e0, 6.0)
    res = trajectory_check(law, _scaled_floor(bound, 1.0 / (1.0 + 1e-4)), traj)
    want = _analytic_figure(d, e0, traj.time, 1.0 / (1.0 + 1e-4))
    assert res.figure == pytest.approx(want, abs=1e-12)
    assert not res.passed and -1e-4 < res.figure < -9e-5


def test_trajectory_check_uses_the_decay_rate_of_each_channel() -> None:
    # V = ½Q_L e² decays at 2K while the true bound decays at c_1 = K; a c_1 of 3K (floor
    # c_2/c_1 kept) makes the bound fall faster than V, so the ratio grows like e^{Kt}
    # until the floor: it is broken from the first samples on, inside the initial window
    # t < ln2/(3K) too, and the figure is 1 - max V/bound in closed form, below -1
    d, e0 = 0.03, 1.0
    law, bound, traj = _scalar_loop(d, e0, 2.0)
    fast = dataclasses.replace(bound, channels=tuple(
        dataclasses.replace(c, c1=3 * c.c1, c2=3 * c.c2) for c in bound.channels))
    res = trajectory_check(law, fast, traj)
    a = d / K
    kk = np.arange(1, traj.time.size)
    e = a + (e0 - a) * (1.0 - K * DT) ** kk
    b = a**2 + (e0**2 - a**2) * np.exp(-3 * K * traj.time[1:]) + ROUNDOFF_RATIO * e0**2
    assert res.figure == pytest.approx(1.0 - float(np.max(e**2 / b)), abs=1e-9)
    assert res.figure == pytest.approx(_analytic_figure(d, e0, traj.time, c1=3 * K), abs=1e-9)
    assert not res.passed and res.figure < -1.0


def test_a_run_shorter_than_ln2_over_c1_is_judged_on_its_second_half() -> None:
    # c_1 1000 times too small (floor kept): ln2/c1 = 231 s, beyond the 2 s run; the bound
    # then barely moves from V(0), and the margin over the second half is in closed form
    d, e0 = 0.03, 1.0
    law, bound, traj = _scalar_loop(d, e0, 2.0)
    slow = dataclasses.replace(bound, channels=tuple(
        dataclasses.replace(c, c1=c.c1 / 1000, c2=c.c2 / 1000) for c in bound.channels))
    res = trajectory_check(law, slow, traj)
    want = _analytic_figure(d, e0, traj.time, c1=K / 1000)
    assert res.figure == pytest.approx(want, abs=1e-9) and 0.9 < want < 1.0
    assert res.passed and "its second half" in res.detail
    assert f"t >= {0.5 * traj.time[-1]:.4g} s = " in res.detail


def test_a_run_without_a_sample_after_zero_has_no_figure() -> None:
    law, bound, traj = _scalar_loop(0.3, 1.0, 2.0)
    one = dataclasses.replace(traj, time=traj.time[:1], states=traj.states[:1],
                              adaptive=traj.adaptive[:1], inputs=traj.inputs[:1])
    res = trajectory_check(law, bound, one)
    assert res.figure == "n/a" and not res.passed


def test_ultimate_bound_limit_is_compared_with_the_closed_form() -> None:
    d = 0.3
    _, bound, _ = _scalar_loop(d, 1.0, 0.01)
    # |e| <= d/K = 0.1 exactly (test_lyapunov.py): a limit just below fails, just above passes
    assert bound.ultimate_bound == pytest.approx(d / K, rel=1e-12)
    assert lyapunov_check(bound, limit=0.1 * (1 + 1e-9)).passed
    assert not lyapunov_check(bound, limit=0.1 * (1 - 1e-6)).passed
    bad = dataclasses.replace(bound, c1=0.0)
    assert not lyapunov_check(bad).passed
    # the row itself: name, figure, limit text; a bound equal to its limit passes (<=)
    row = lyapunov_check(bound, limit=bound.ultimate_bound)
    assert row.passed and row.name == "lyapunov.constants"
    assert row.figure == bound.ultimate_bound
    assert row.limit == f"c1 > 0, bound <= {bound.ultimate_bound:g}"
    assert lyapunov_check(bound).limit == "c1 > 0"
    assert f"bound {bound.ultimate_bound:.4g}" in row.detail and "worst channel 0" in row.detail


# --------------------------------------------------------------------------------------------
# LMI margins
# --------------------------------------------------------------------------------------------

S_SCALAR = 0.7  # exact margin of the scalar family


def _scalar_family(s: float) -> list[np.ndarray]:
    return [np.array([[-(1.0 + g * s / S_SCALAR)]]) for g in (-1.0, 1.0)]


C_OSC = 0.5  # damping of the oscillator family [1/s]
S_COMMON = math.sqrt(1.0 - (1.0 - C_OSC**2 / 2.0) ** 2)  # 0.48412...
S_DEPENDENT = 1.0


def _oscillator_family(s: float) -> list[np.ndarray]:
    return [np.array([[0.0, 1.0], [-(1.0 + g * s), -C_OSC]]) for g in (-1.0, 1.0)]


def _certifies(P: np.ndarray, mats: list[np.ndarray]) -> bool:
    return bool(np.min(np.linalg.eigvalsh(P)) > 0 and all(
        np.max(np.linalg.eigvalsh(a.T @ P + P @ a)) < 0 for a in mats))


@pytest.mark.parametrize("method", ["common", "parameter-dependent"])
def test_scalar_family_margin_is_pinned_to_the_bisection_resolution(method: str) -> None:
    tol = 0.005
    res = robust_lmi_margin(_scalar_family, s_max=3.0, tol=tol, method=method)
    # a certificate can never reach past the exact limit; the bisection ends within tol
    # below it (a bisection returning its infeasible upper bracket gives > 0.7)
    assert S_SCALAR - tol <= res.scale < S_SCALAR
    assert not res.feasible_at_one
    assert not robust_lmi_check(res).passed
    assert robust_lmi_check(res, required=S_SCALAR - tol).passed


def test_common_margin_of_the_oscillator_matches_shorten_narendra() -> None:
    tol = 0.005
    res = robust_lmi_margin(_oscillator_family, s_max=3.0, tol=tol)
    assert S_COMMON == pytest.approx(0.484123, abs=1e-6)
    assert S_COMMON - tol <= res.scale < S_COMMON
    # the certificate returned is one of the scale returned
    assert _certifies(np.asarray(res.P), _oscillator_family(res.scale))
    # and none can exist just beyond the analytic limit: A₁A₂ has a negative real eigenvalue
    a1, a2 = _oscillator_family(S_COMMON + 0.01)
    ev = np.linalg.eigvals(a1 @ a2)
    assert np.all(np.abs(ev.imag) < 1e-12) and np.all(ev.real < 0)


def test_parameter_dependent_margin_of_the_oscillator_reaches_the_stability_limit() -> None:
    tol = 0.005
    res = robust_lmi_margin(_oscillator_family, s_max=3.0, tol=tol,
                            method="parameter-dependent")
    assert S_DEPENDENT - tol <= res.scale < S_DEPENDENT
    # the explicit certificate of the module docstring (ε = c/2) holds over the whole box at
    # the scale found: an independent proof that the figure is not too high
    eps = C_OSC / 2
    for k in np.linspace(1.0 - res.scale, 1.0 + res.scale, 41):
        a = np.array([[0.0, 1.0], [-k, -C_OSC]])
        P = np.array([[k + eps * C_OSC, eps], [eps, 1.0]])
        assert _certifies(P, [a])


def test_bisection_returns_a_feasible_lower_bracket_with_its_certificate() -> None:
    calls: list[tuple[float, bool]] = []

    def family(s: float) -> list[np.ndarray]:
        mats = _scalar_family(s)
        calls.append((s, s < S_SCALAR))
        return mats

    res = robust_lmi_margin(family, s_max=2.0, tol=0.05)
    feasible = sorted(s for s, ok in calls if ok)
    infeasible = sorted(s for s, ok in calls if not ok)
    # the answer is the largest scale tested feasible, and the smallest infeasible one is
    # within tol above it
    assert res.scale == feasible[-1]
    assert 0.0 < infeasible[0] - res.scale <= 0.05
    assert res.n_solves == len(calls)
    assert _certifies(np.asarray(res.P), _scalar_family(res.scale))


# --------------------------------------------------------------------------------------------
# V(t) by hand: two channels of different degree, and the adaptive parts of a robust law
# --------------------------------------------------------------------------------------------


def test_lyapunov_values_of_two_channels_by_hand() -> None:
    # y0 = x0 with ẋ0 = u0 (ρ = 1); y1 = x1 with ẋ1 = x2, ẋ2 = u1 (ρ = 2); error states are
    # the plant states themselves (w = 0), Q_L solves Aᵀ Q_L + Q_L A = −I (scipy)
    from scipy.linalg import solve_continuous_lyapunov

    x = ca.SX.sym("x", 3)
    u = ca.SX.sym("u", 2)
    p = ca.SX.sym("p", 0)
    f = ca.vertcat(u[0], x[2], u[1])
    sys = ControlAffineSystem.from_dynamics(x, u, f, ca.vertcat(x[0], x[1]), ca.SX(0, 1))
    plant = ca.Function("plant", [x, u, p], [f + ca.DM([0.1, 0.0, 0.2])])
    law = derive_rmpc(sys, T)
    bound = lyapunov_bound(law, estimate_residual(law, plant, ([-1.0] * 3, [1.0] * 3),
                                                  n_fit=50, n_check=50))
    traj = simulate_closed_loop(law, plant, [0.5, -0.4, 0.3], 1.0, dt=DT)
    V = lyapunov_values(law, bound, traj)
    q1 = 1.0 / (2.0 * K)  # ρ = 1 channel: −2K q = −1
    k2 = law.gains[1]
    a2 = np.array([[0.0, 1.0], [-k2[0], -k2[1]]])
    q2 = solve_continuous_lyapunov(a2.T, -np.eye(2))
    e2 = traj.states[:, 1:3]
    np.testing.assert_allclose(V[:, 0], 0.5 * q1 * traj.states[:, 0] ** 2, rtol=1e-9)
    np.testing.assert_allclose(V[:, 1], 0.5 * np.einsum("ni,ij,nj->n", e2, q2, e2),
                               rtol=1e-9)
    assert trajectory_check(law, bound, traj).passed
    # the constants row names the channel of the largest bound
    ubs = [c.ultimate_bound for c in bound.channels]
    assert ubs[0] != ubs[1]
    assert f"worst channel {int(np.argmax(ubs))}:" in lyapunov_check(bound).detail


def test_lyapunov_values_of_a_robust_law_by_hand() -> None:
    from ehas.design.fuzzy import FuzzySettings, build_robust_law

    d = 0.4
    x = ca.SX.sym("x", 1)
    u = ca.SX.sym("u", 1)
    p = ca.SX.sym("p", 0)
    sys = ControlAffineSystem.from_dynamics(x, u, u, x, ca.SX(0, 1))
    plant = ca.Function("plant", [x, u, p], [u + d])
    st = FuzzySettings(input_ranges=((-1.0, 1.0),), n_sets=3, weight_mode="sigma",
                       weight_sigma=0.5, weight_gain=2.0, alpha_sigma=2.0, alpha_gain=1.5,
                       alpha_bound=5.0, eta=0.01)
    robust = build_robust_law(derive_rmpc(sys, T), st, dt=DT)
    bound = lyapunov_bound(robust, estimate_residual(robust, plant, ([-1.0], [1.0]),
                                                     n_fit=200, n_check=200))
    traj = simulate_closed_loop(robust, plant, [0.8], 1.0, dt=DT)
    V = lyapunov_values(robust, bound, traj)[:, 0]
    n_rules = robust.n_rules
    w_hat, a_hat = traj.adaptive[:, :n_rules], traj.adaptive[:, n_rules]
    assert np.max(np.abs(w_hat[-1])) > 1e-3 and a_hat[-1] > 1e-3  # both adapt in this run
    ql = float(bound.channels[0].QL[0, 0])
    w_star = bound.omega_star[:, 0]
    a_star = bound.channels[0].alpha_star
    want = (0.5 * ql * traj.states[:, 0] ** 2
            + np.sum((w_star - w_hat) ** 2, axis=1) / (2.0 * 2.0)
            + (a_star - a_hat) ** 2 / (2.0 * 1.5))
    np.testing.assert_allclose(V, want, rtol=1e-12)


def test_trajectory_detail_reports_the_share_outside_the_region() -> None:
    d, e0 = 0.3, 1.0
    law, bound, traj = _scalar_loop(d, e0, 1.0)
    region = (np.array([-1.0]), np.array([0.5]))
    res = trajectory_check(law, bound, traj, region=region, name="lyapunov.trajectory.x")
    share = 100.0 * float(np.mean(traj.states[:, 0] > 0.5))
    assert 5.0 < share < 95.0
    assert f"; {share:.1f} % of samples outside the region" in res.detail
    assert res.name == "lyapunov.trajectory.x"
    # the figure is reported at the time where it occurs
    ratio = _analytic_ratio(d, e0, traj.time)
    late = traj.time >= math.log(2.0) / K
    k = int(np.argmax(np.where(late, ratio, -np.inf)))
    assert f"= {res.figure:.3g} at t = {traj.time[k]:.3f} s, channel 0" in res.detail
    assert f"c2/c1 = {bound.c2 / bound.c1:.4g}" in res.detail


def test_bisection_defaults_arguments_and_decay_margin() -> None:
    from ehas.errors import ParameterError

    res = robust_lmi_margin(_scalar_family)
    assert (res.s_max, res.tol) == (3.0, 0.02)  # the documented defaults
    assert S_SCALAR - 0.02 <= res.scale < S_SCALAR
    # a decay-rate margin μ: ẋ = −(1 − s/0.7)x has rate 1 − s/0.7 >= μ iff s <= 0.7(1 − μ)
    fast = robust_lmi_margin(_scalar_family, tol=0.005, margin=0.5)
    assert 0.35 - 0.005 <= fast.scale < 0.35
    for kwargs, field in (({"s_max": 0.0}, "s_max"), ({"tol": 0.0}, "tol"),
                          ({"s_max": float("inf")}, "s_max"), ({"tol": float("nan")}, "tol"),
                          ({"method": "parameter-dependent", "margin": 0.1}, "margin")):
        with pytest.raises(ParameterError, match=field):
            robust_lmi_margin(_scalar_family, **kwargs)
