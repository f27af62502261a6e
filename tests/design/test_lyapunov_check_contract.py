"""Contract of the check layer's rows (ehas.design.lyapunov), on hand-made inputs.

The trajectory check, V(t) and the constants row are pure functions of a law's error map,
a :class:`LyapunovBound` and a :class:`Trajectory`.  Here the bound is typed in by hand and
the trajectory is built backwards from the ratios V/bound wanted at each sample: with
Q_L = q, V = ½ q x² for an integrator channel, and the bound
b(t) = c₂/c₁ + (V(0) − c₂/c₁)e^{−c₁t} + 10⁻⁹·max(V(0), c₂/c₁) (the check's round-off
allowance), the state x_k = √(2 r_k b_k / q) gives V_k / b_k = r_k to round-off.  So every
figure below (1 − r at the worst sample) and every detail text is known before the call:
the window edges, a break before the window, the round-off limit, ties between channels,
the region box and its edges.

The LMI bisection is driven through families with an exact margin S (ẋ = −(1 − sσ/S)x,
σ ∈ [−1, 1]: a certificate exists iff s < S) and bisection steps that are exact in binary,
so the whole sequence of scales tested is typed out by hand for each branch: a margin above
the design box, below it, beyond s_max, an s_max below 1, and a nominal loop without one.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from ehas.design.lie import ControlAffineSystem
from ehas.design.lyapunov import (
    ROUNDOFF_RATIO,
    ChannelBound,
    LyapunovBound,
    Trajectory,
    lyapunov_check,
    lyapunov_values,
    robust_lmi_check,
    robust_lmi_margin,
    trajectory_check,
)
from ehas.design.rmpc import derive_rmpc
from ehas.errors import ParameterError

T = 0.5  # prediction horizon of the laws [s]; only their error map e = x is used here
LN2 = math.log(2.0)


def _integrators(n: int, with_input: bool = False):
    """n decoupled integrators ẋ_i = u_i (+ p), y = x: every error state is x_i (w = 0)."""
    x = ca.SX.sym("x", n)
    u = ca.SX.sym("u", n)
    p = ca.SX.sym("p", 1) if with_input else ca.SX(0, 1)
    f = u + p if with_input else u
    return derive_rmpc(ControlAffineSystem.from_dynamics(x, u, f, x, p), T)


@pytest.fixture(scope="module")
def scalar_law():
    return _integrators(1)


@pytest.fixture(scope="module")
def three_law():
    return _integrators(3)


def _channel(c1: float, c2: float, q: float, ub: float = 1.0, lam=None,
             alpha_star: float = 0.0) -> ChannelBound:
    lo, hi = lam if lam is not None else (q, q)
    return ChannelBound(Q0=np.eye(1), QL=np.array([[q]]), lam_min_QL=lo, lam_max_QL=hi,
                        lam_min_Q0=1.0, c_e=c1, c1=c1, c2=c2, ultimate_bound=ub,
                        alpha_star=alpha_star, terms={})


def _bound(chans, eps=None, omega_star=None) -> LyapunovBound:
    eps = np.zeros(len(chans)) if eps is None else np.asarray(eps, float)
    return LyapunovBound(tuple(chans), min(c.c1 for c in chans), sum(c.c2 for c in chans),
                         max(c.ultimate_bound for c in chans), eps, omega_star)


def _states(t: np.ndarray, ratios: dict[int, float], default: float, c1: float, c2: float,
            q: float, x0: float = 1.0) -> np.ndarray:
    """x_k with V_k/b_k = ratios.get(k, default) for k >= 1 (module docstring)."""
    v0 = 0.5 * q * x0**2
    floor = c2 / c1
    b = floor + (v0 - floor) * np.exp(-c1 * t) + ROUNDOFF_RATIO * max(v0, floor)
    r = np.array([ratios.get(k, default) for k in range(t.size)])
    x = np.sqrt(2.0 * r * b / q)
    x[0] = x0
    return x


def _traj(t: np.ndarray, x: np.ndarray, n_p: int = 0, p=None) -> Trajectory:
    X = x.reshape(t.size, -1)
    return Trajectory(time=t, states=X, adaptive=np.zeros((t.size, 0)),
                      inputs=np.zeros_like(X),
                      p=np.zeros(n_p) if p is None else np.asarray(p, float))


LIMIT = f">= 0 (-{ROUNDOFF_RATIO:g} round-off)"
C1, C2, Q = 1.0, 0.1, 2.0  # c1 [1/s], c2, Q_L: floor c2/c1 = 0.1, window from ln2 = 0.693 s
T31 = 0.1 * np.arange(31)  # 0 … 3 s: t = 0.1 … 0.6 before the window, 0.7 … 3 in it


def _row(law, ratios, default_early, default_late, t=T31, c1=C1, c2=C2, **kw):
    start = LN2 / c1 if LN2 / c1 <= t[-1] else 0.5 * t[-1]
    merged = {k: (default_early if t[k] < start else default_late) for k in range(1, t.size)}
    merged.update(ratios)
    x = _states(t, merged, default_late, c1, c2, Q)
    bound = _bound([_channel(c1, c2, Q)])
    return trajectory_check(law, bound, _traj(t, x), **kw)


# --------------------------------------------------------------------------------------------
# Trajectory check
# --------------------------------------------------------------------------------------------


def test_a_break_before_the_window_decides_the_row_word_for_word(scalar_law) -> None:
    # V/bound = 1.2 at t = 0.3 s (before the window), worst 0.8 in it: the figure is
    # 1 − 1.2 = −0.2, not the window's margin 0.2
    row = _row(scalar_law, {3: 1.2, 15: 0.8}, 0.9, 0.5)
    assert row.figure == pytest.approx(-0.2, abs=1e-12)
    assert (row.name, row.passed, row.limit) == ("lyapunov.trajectory", False, LIMIT)
    assert row.detail == (
        "min (bound - V)/bound over t >= 0.6931 s = 0.2 at t = 1.500 s, channel 0 (the "
        "window starts at ln2/c1, where the bound's transient has halved); c1 = 1 1/s, "
        "c2/c1 = 0.1; before the window max V/bound = 1.2 at t = 0.300 s, channel 0 "
        "(BROKEN: the figure is 1 - V/bound there)")


def test_an_early_ratio_within_round_off_is_not_a_break(scalar_law) -> None:
    # 5e-10 above the bound before the window: inside the 1e-9 allowance, the figure stays
    # the window's margin 0.2 and the detail does not say BROKEN
    row = _row(scalar_law, {3: 1.0 + 5e-10, 15: 0.8}, 0.9, 0.5)
    assert row.figure == pytest.approx(0.2, abs=1e-12) and row.passed is True
    assert row.detail == (
        "min (bound - V)/bound over t >= 0.6931 s = 0.2 at t = 1.500 s, channel 0 (the "
        "window starts at ln2/c1, where the bound's transient has halved); c1 = 1 1/s, "
        "c2/c1 = 0.1; before the window max V/bound = 1 at t = 0.300 s, channel 0")


@pytest.mark.parametrize(("excess", "passed"), [(5e-10, True), (2e-9, False)])
def test_the_pass_limit_is_minus_the_round_off_ratio(scalar_law, excess, passed) -> None:
    # V at (1 + excess) times its bound in the window: figure −excess; −5e-10 passes, −2e-9
    # fails (the limit is −1e-9, not 0 and not +1e-9)
    row = _row(scalar_law, {15: 1.0 + excess}, 0.9, 0.5)
    assert row.figure == pytest.approx(-excess, abs=1e-13)
    assert row.passed is passed


def test_a_sample_exactly_at_ln2_over_c1_is_in_the_window(scalar_law) -> None:
    t = np.array([0.0, 0.2, 0.4, 0.6, LN2, 1.0, 1.5, 2.0])
    row = _row(scalar_law, {4: 0.9}, 0.5, 0.5, t=t)
    assert row.figure == pytest.approx(0.1, abs=1e-12)
    assert row.detail.startswith("min (bound - V)/bound over t >= 0.6931 s = 0.1 at "
                                 "t = 0.693 s, channel 0 (the window starts at ln2/c1")


def test_a_run_ending_exactly_at_ln2_over_c1_has_reached_its_window(scalar_law) -> None:
    # ln2/c1 <= t[-1] (equal): the window is the last sample, not the run's second half
    t = np.array([0.0, 0.2, 0.4, 0.6, LN2])
    row = _row(scalar_law, {1: 0.6, 4: 0.7}, 0.5, 0.5, t=t)
    assert row.figure == pytest.approx(0.3, abs=1e-12)
    assert row.detail == (
        "min (bound - V)/bound over t >= 0.6931 s = 0.3 at t = 0.693 s, channel 0 (the "
        "window starts at ln2/c1, where the bound's transient has halved); c1 = 1 1/s, "
        "c2/c1 = 0.1; before the window max V/bound = 0.6 at t = 0.200 s, channel 0")


def test_a_run_shorter_than_ln2_over_c1_row_word_for_word(scalar_law) -> None:
    # c1 = 0.1 1/s: ln2/c1 = 6.93 s beyond the 2 s run, judged over t >= 1 s
    t = 0.1 * np.arange(21)
    row = _row(scalar_law, {1: 0.9, 14: 0.7}, 0.8, 0.6, t=t, c1=0.1, c2=0.01)
    assert row.figure == pytest.approx(0.3, abs=1e-12) and row.passed
    assert row.detail == (
        "min (bound - V)/bound over t >= 1 s = 0.3 at t = 1.400 s, channel 0 (the run ends "
        "before ln2/c1 = 6.93 s: its second half); c1 = 0.1 1/s, c2/c1 = 0.1; before the "
        "window max V/bound = 0.9 at t = 0.100 s, channel 0")


def test_a_two_sample_run_has_a_figure(scalar_law) -> None:
    # one sample after t = 0 is enough: its margin 1 − 0.95 over the run's second half
    row = _row(scalar_law, {1: 0.95}, 0.95, 0.95, t=np.array([0.0, 0.1]))
    assert row.figure == pytest.approx(0.05, abs=1e-12) and row.passed is True
    assert row.detail.startswith("min (bound - V)/bound over t >= 0.05 s = 0.05 at "
                                 "t = 0.100 s, channel 0 (the run ends before")


def test_a_run_without_a_sample_after_zero_row_word_for_word(scalar_law) -> None:
    row = _row(scalar_law, {}, 0.5, 0.5, t=np.array([0.0]))
    assert (row.name, row.passed, row.figure, row.limit, row.detail) == (
        "lyapunov.trajectory", False, "n/a", LIMIT,
        "no sample after t = 0: V(0) equals its bound by construction; run longer")
    assert row.passed is False


def test_on_a_tie_the_first_channel_is_named(three_law) -> None:
    # three identical channels with identical states: the same margin and the same early
    # break in each; the row names channel 0 for both
    x = _states(T31, {3: 1.2, 15: 0.8}, 0.5, C1, C2, Q)
    bound = _bound([_channel(C1, C2, Q)] * 3)
    row = trajectory_check(three_law, bound, _traj(T31, np.column_stack([x, x, x])))
    assert row.figure == pytest.approx(-0.2, abs=1e-12)
    assert "= 0.2 at t = 1.500 s, channel 0 (" in row.detail
    assert "max V/bound = 1.2 at t = 0.300 s, channel 0 (BROKEN" in row.detail


def test_the_region_share_counts_its_edges_inside_and_reads_the_exogenous_input() -> None:
    law = _integrators(1, with_input=True)
    assert law.n_p == 1
    t = np.array([0.0, 0.1, 0.2, 0.3])
    x = np.array([-1.0, 0.0, 0.5, 0.7])  # on the lower edge, inside, on the upper edge, out
    bound = _bound([_channel(C1, C2, Q)])
    region = (np.array([-1.0, -0.1]), np.array([0.5, 0.1]))  # over (x, p)
    inside_p = trajectory_check(law, bound, _traj(t, x, p=[0.05]), region=region)
    assert inside_p.detail.endswith("; 25.0 % of samples outside the region")
    outside_p = trajectory_check(law, bound, _traj(t, x, p=[0.2]), region=region)
    assert outside_p.detail.endswith("; 100.0 % of samples outside the region")


# --------------------------------------------------------------------------------------------
# V(t) and the constants row
# --------------------------------------------------------------------------------------------


def test_lyapunov_values_of_three_channels_read_their_own_states(three_law) -> None:
    t = np.array([0.0, 0.1, 0.2])
    X = np.array([[1.0, -2.0, 3.0], [0.5, 0.25, -0.75], [0.1, 0.2, 0.4]])
    qs = (2.0, 3.0, 5.0)
    bound = _bound([_channel(C1, C2, q) for q in qs])
    V = lyapunov_values(three_law, bound, _traj(t, X))
    np.testing.assert_allclose(V, 0.5 * np.array(qs) * X**2, rtol=1e-15)
    # a bound of another law (two channels for three outputs) is refused, not truncated
    with pytest.raises(ParameterError, match=r"bound\.channels has 2 channels, the law 3"):
        lyapunov_values(three_law, _bound([_channel(C1, C2, q) for q in qs[:2]]),
                        _traj(t, X))


def test_lyapunov_values_alpha_error_of_a_robust_law_by_hand() -> None:
    from ehas.design.fuzzy import FuzzySettings, build_robust_law

    st = FuzzySettings(input_ranges=((-1.0, 1.0),), n_sets=3, weight_mode="sigma",
                       weight_sigma=0.5, weight_gain=2.0, alpha_sigma=2.0, alpha_gain=1.5,
                       alpha_bound=5.0, eta=0.01)
    robust = build_robust_law(_integrators(1), st, dt=1e-3)
    n_r = robust.n_rules
    t = np.array([0.0, 0.1, 0.2])
    x = np.array([0.8, 0.4, -0.2])
    w_hat = np.array([[0.1 * (j + 1) * (k + 1) for j in range(n_r)] for k in range(3)])
    a_hat = np.array([0.05, 0.2, 0.7])
    w_star = np.linspace(-0.3, 0.3, n_r)
    q, a_star = 2.0, 0.3  # α* ≠ 0 and α̂ ≠ 0: α* − α̂ and α* + α̂ differ
    bound = _bound([_channel(C1, C2, q, alpha_star=a_star)], omega_star=w_star[:, None])
    traj = Trajectory(time=t, states=x[:, None], adaptive=np.column_stack([w_hat, a_hat]),
                      inputs=np.zeros((3, 1)), p=np.zeros(0))
    want = (0.5 * q * x**2 + np.sum((w_star - w_hat) ** 2, axis=1) / (2.0 * 2.0)
            + (a_star - a_hat) ** 2 / (2.0 * 1.5))
    np.testing.assert_allclose(lyapunov_values(robust, bound, traj)[:, 0], want, rtol=1e-14)


def test_constants_row_names_the_channel_of_the_largest_bound_word_for_word() -> None:
    big = _channel(1.5, 0.1, 0.2, ub=2.0, lam=(0.1, 0.4))
    small = _channel(2.0, 0.15, 0.3, ub=1.0, lam=(0.3, 0.3))
    for chans, worst in (((big, small), 0), ((small, big), 1)):
        row = lyapunov_check(_bound(chans, eps=[0.3, 0.2]))
        assert row.detail == (f"c1 = 1.5 1/s, c2 = 0.25, eps_bar max = 0.3; worst channel "
                              f"{worst}: lambda(Q_L) in [0.1, 0.4], bound 2")
        assert (row.figure, row.passed) == (2.0, True)


# --------------------------------------------------------------------------------------------
# The LMI bisection, branch by branch
# --------------------------------------------------------------------------------------------


def _family(limit: float, calls: list[float]):
    def vertices(s: float) -> list[np.ndarray]:
        calls.append(s)
        return [np.array([[-(1.0 + g * s / limit)]]) for g in (-1.0, 1.0)]
    return vertices


def _certifies(P, mats) -> bool:
    P = np.asarray(P)
    return bool(np.min(np.linalg.eigvalsh(P)) > 0 and all(
        np.max(np.linalg.eigvalsh(a.T @ P + P @ a)) < 0 for a in mats))


@pytest.mark.parametrize(("limit", "s_max", "tol", "scales", "scale", "at_one"), [
    # margin above the design box: 1 feasible, s_max not, bisection over [1, s_max]
    (1.7, 3.0, 0.25, [1.0, 3.0, 2.0, 1.5, 1.75], 1.5, True),
    # below it: 1 infeasible, the nominal loop (s = 0) tested, bisection over [0, 1]
    (0.7, 3.0, 0.25, [1.0, 3.0, 0.0, 0.5, 0.75], 0.5, False),
    (0.7, 1.5, 0.25, [1.0, 1.5, 0.0, 0.5, 0.75], 0.5, False),
    # no bisection step feasible: the answer is the nominal loop's 0 with its certificate
    (0.3, 3.0, 0.5, [1.0, 3.0, 0.0, 0.5], 0.0, False),
    # s_max below 1: the design box is not tested, bisection over [0, s_max]
    (0.3, 0.5, 0.25, [0.5, 0.0, 0.25], 0.25, False),
    # feasible at s_max: no bisection
    (0.7, 0.5, 0.25, [0.5], 0.5, False),
    (5.0, 3.0, 0.25, [1.0, 3.0], 3.0, True),
    # s_max = 1: the design box is the upper end, solved once (feasible, or bisected below)
    (1.7, 1.0, 0.25, [1.0], 1.0, True),
    (0.7, 1.0, 0.25, [1.0, 0.0, 0.5, 0.75], 0.5, False),
])
def test_bisection_tests_the_scales_typed_out_by_hand(limit, s_max, tol, scales, scale,
                                                      at_one) -> None:
    calls: list[float] = []
    res = robust_lmi_margin(_family(limit, calls), s_max=s_max, tol=tol)
    assert calls == scales
    assert res.scale == scale and res.feasible_at_one is at_one
    assert res.n_solves == len(scales)
    assert _certifies(res.P, _family(limit, [])(scale))


@pytest.mark.parametrize("s_max", [3.0, 1.9])
def test_margin_above_the_design_box_is_pinned_to_the_resolution(s_max) -> None:
    tol = 0.005
    res = robust_lmi_margin(_family(1.7, []), s_max=s_max, tol=tol)
    assert 1.7 - tol <= res.scale < 1.7 and res.feasible_at_one is True
    assert robust_lmi_check(res).passed and robust_lmi_check(res, required=1.7).passed is False


def test_a_nominal_loop_without_a_certificate_gives_scale_zero() -> None:
    calls: list[float] = []

    def unstable(s: float) -> list[np.ndarray]:
        calls.append(s)
        return [np.array([[0.5 + 0.1 * g * s]]) for g in (-1.0, 1.0)]

    res = robust_lmi_margin(unstable, s_max=3.0, tol=0.25)
    assert calls == [1.0, 3.0, 0.0]
    assert res.scale == 0.0 and isinstance(res.scale, float)
    assert res.feasible_at_one is False and res.P is None and res.n_solves == 3


@pytest.mark.parametrize("method", ["common", "parameter-dependent"])
def test_the_solver_is_passed_on(method) -> None:
    with pytest.raises(ParameterError, match="solver: got 'NOPE'"):
        robust_lmi_margin(_family(0.7, []), solver="NOPE", method=method)


def test_the_margin_method_rule_message_word_for_word() -> None:
    with pytest.raises(ParameterError) as exc:
        robust_lmi_margin(_family(0.7, []), margin=0.1, method="parameter-dependent")
    assert str(exc.value) == ("margin: got 0.1 with method 'parameter-dependent'; allowed: 0 "
                              "(only the common test offers a decay-rate margin)")
