"""Contract of the rest of ehas.design.lyapunov (the functions outside the check rows): the
error dynamics and the Hurwitz row, the argument checks word for word, the residual sample,
the Lyapunov constants of two channels, the closed-loop run, the sampled-data row, the
linearised loop, P(σ) and the polytope's vertices.

Every expectation is independent of the code under test: a companion matrix and its roots
typed out or from ``numpy.roots``, ``scipy.linalg.solve_continuous_lyapunov``, ZOH by
``scipy.signal.cont2discrete``, a loop linearised by hand, vertices written out by hand.
"""

from __future__ import annotations

import dataclasses
import math

import casadi as ca
import numpy as np
import pytest
from scipy.linalg import solve_continuous_lyapunov, solve_discrete_lyapunov
from scipy.signal import cont2discrete

from ehas.design.fuzzy import KAPPA, FuzzySettings, build_robust_law
from ehas.design.lie import ControlAffineSystem
from ehas.design.lyapunov import (
    Trajectory,
    _HeldInput,
    _low_offset,
    closed_loop_matrix,
    error_dynamics,
    estimate_residual,
    hurwitz_check,
    lyapunov_bound,
    lyapunov_matrix_at,
    polytope_vertices,
    sampled_data_analysis,
    sampled_data_check,
    simulate_closed_loop,
)
from ehas.design.rmpc import chen_gains, derive_rmpc
from ehas.errors import DesignError, ParameterError

P0 = ca.SX.sym("p", 0)
DT = 1e-3  # controller sample time [s]


def _chain(rho: int):
    """ρ integrators in series, y = x_0 (model and plant)."""
    x = ca.SX.sym("x", rho)
    u = ca.SX.sym("u", 1)
    f = ca.vertcat(x[1:], u) if rho > 1 else u
    return (ControlAffineSystem.from_dynamics(x, u, f, x[0:1], ca.SX(0, 1)),
            ca.Function("plant", [x, u, P0], [f]))


def _two_channels():
    """Channel 0: ẋ0 = u0 (ρ = 1); channel 1: ẋ1 = x2, ẋ2 = u1 (ρ = 2)."""
    x = ca.SX.sym("x", 3)
    u = ca.SX.sym("u", 2)
    f = ca.vertcat(u[0], x[2], u[1])
    return (ControlAffineSystem.from_dynamics(x, u, f, ca.vertcat(x[0], x[1]), ca.SX(0, 1)),
            ca.Function("plant", [x, u, P0], [f]))


def _twin_scalars():
    """Two identical channels ẋi = ui (ρ = 1 each): their roots tie."""
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u", 2)
    return (ControlAffineSystem.from_dynamics(x, u, u, x, ca.SX(0, 1)),
            ca.Function("plant", [x, u, P0], [u]))


def _scalar_with_road():
    """Model ẋ = u with an exogenous input p that the model ignores; plant ẋ = u + p x."""
    x = ca.SX.sym("x", 1)
    u = ca.SX.sym("u", 1)
    p = ca.SX.sym("p", 1)
    sys = ControlAffineSystem.from_dynamics(x, u, u, x, p)
    return sys, ca.Function("plant", [x, u, p], [u + p * x])


def _scalar_plant(expr):
    """Model ẋ = u; plant ẋ = u + expr(x)."""
    x = ca.SX.sym("x", 1)
    u = ca.SX.sym("u", 1)
    sys = ControlAffineSystem.from_dynamics(x, u, u, x, ca.SX(0, 1))
    return sys, ca.Function("plant", [x, u, P0], [u + expr(x)])


@pytest.fixture(scope="module")
def chain2():
    sys, plant = _chain(2)
    return derive_rmpc(sys, 0.5), plant


@pytest.fixture(scope="module")
def two():
    sys, plant = _two_channels()
    return derive_rmpc(sys, 0.5), plant


# --------------------------------------------------------------------------------------------
# Error dynamics and the Hurwitz row
# --------------------------------------------------------------------------------------------


def test_law_of_another_type_is_refused_word_for_word() -> None:
    with pytest.raises(ParameterError) as exc:
        hurwitz_check("law")
    assert str(exc.value) == "law: got str; allowed: RMPCLaw or RobustRMPCLaw"


def test_error_dynamics_of_a_chain_of_three_typed_out() -> None:
    sys, _ = _chain(3)
    law = derive_rmpc(sys, 0.7)
    K = np.asarray(chen_gains(3, 0, 0.7), float)
    (ch,) = error_dynamics(law)
    # companion matrix of s^3 + K2 s^2 + K1 s + K0, typed out
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-K[0], -K[1], -K[2]]])
    assert ch.rho == 3 and isinstance(ch.rho, int)
    np.testing.assert_array_equal(ch.gains, K)
    np.testing.assert_allclose(ch.A, A, rtol=0, atol=1e-14)
    np.testing.assert_array_equal(ch.B, np.array([[0.0], [0.0], [1.0]]))
    # 1e-9: companion eigenvalues and numpy.roots of a well-separated cubic agree to ~1e-13
    np.testing.assert_allclose(np.sort_complex(ch.roots),
                               np.sort_complex(np.roots([1.0, K[2], K[1], K[0]])), rtol=1e-9)
    assert ch.roots.dtype == complex
    assert ch.hurwitz is True


@pytest.mark.parametrize(("gains", "hurwitz"), [
    ((0.0, 1.0), False),        # s(s + 1): a root exactly at 0
    ((1e-12, 1.0), False),      # a root at -1e-12, inside the 1e-10 relative margin
    ((1e-8, 1.0), True),        # a root at -1e-8, outside it
    ((1.0, -0.5), False),       # s^2 - 0.5 s + 1: right half plane pair
    ((1e-9, 100.0), False),     # roots -1e-11 and -100: the margin is 1e-10 * 100 = 1e-8
])
def test_hurwitz_margin_is_relative_to_the_largest_root(chain2, gains, hurwitz) -> None:
    law, _ = chain2
    law = dataclasses.replace(law, gains=(np.array(gains, float),))
    (ch,) = error_dynamics(law)
    roots = np.roots([1.0, gains[1], gains[0]])
    assert ch.hurwitz is hurwitz
    res = hurwitz_check(law)
    assert res.passed is hurwitz
    # 1e-6 relative + 1e-13 absolute: a tiny root next to a large one is known only to
    # ~machine epsilon times the largest root (100 here: ~2e-14)
    assert res.figure == pytest.approx(float(np.max(roots.real)), rel=1e-6, abs=1e-13)


def test_hurwitz_row_names_the_worst_channel_word_for_word(two) -> None:
    law, _ = two
    res = hurwitz_check(law)
    k1 = 1.5 / 0.5
    r2 = np.roots(np.concatenate([[1.0], np.asarray(chen_gains(2, 0, 0.5))[::-1]]))
    assert max(r2.real) > -k1  # channel 1 (ρ = 2) is the slower one
    chans = error_dynamics(law)
    assert res.name == "hurwitz" and res.limit == "< 0 [1/s]" and res.passed is True
    assert res.figure == pytest.approx(float(max(r2.real)), rel=1e-9)
    roots_text = np.array2string(chans[1].roots, precision=4)
    assert res.detail == (f"(rho, r) = (1, 2), 0; T = 0.5 s; worst channel 1 roots "
                          f"{roots_text} 1/s")


def test_hurwitz_row_on_a_tie_names_the_first_channel() -> None:
    law = derive_rmpc(_twin_scalars()[0], 0.5)
    res = hurwitz_check(law)
    assert res.figure == pytest.approx(-3.0, rel=1e-12)  # K = 1.5 / T
    assert res.detail.endswith("worst channel 0 roots [-3.+0.j] 1/s")


# --------------------------------------------------------------------------------------------
# Argument checks of the plant, the region and the counts, word for word
# --------------------------------------------------------------------------------------------


def test_plant_that_is_not_a_function_word_for_word(chain2) -> None:
    law, _ = chain2
    with pytest.raises(ParameterError) as exc:
        estimate_residual(law, "plant", ([-1, -1], [1, 1]))
    assert str(exc.value) == ("plant: got str; allowed: casadi.Function plant(x, u, p) -> xdot"
                              " or an ODEPlant")


def test_plant_with_two_inputs_word_for_word(chain2) -> None:
    law, _ = chain2
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u", 1)
    f = ca.Function("f", [x, u], [x])
    with pytest.raises(ParameterError) as exc:
        closed_loop_matrix(law, f)
    assert str(exc.value) == "plant: has 2 inputs; allowed: plant(x, u, p)"
    no_out = ca.Function("f", [x, u, P0], [])
    with pytest.raises(ParameterError) as exc:
        closed_loop_matrix(law, no_out)
    assert str(exc.value) == "plant: has 3 inputs; allowed: plant(x, u, p)"


def test_plant_of_the_wrong_sizes_word_for_word(chain2) -> None:
    law, _ = chain2
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u", 1)
    short = ca.Function("f", [x, u, P0], [x[0]])
    with pytest.raises(ParameterError) as exc:
        sampled_data_analysis(law, short, DT)
    assert str(exc.value) == ("plant: input sizes (2, 1, 0), output 1; allowed: (2, 1, 0) -> 2"
                              " (the law's sizes)")
    wide = ca.Function("f", [x, ca.SX.sym("u", 2), P0], [x])
    with pytest.raises(ParameterError, match=r"input sizes \(2, 2, 0\), output 2"):
        sampled_data_analysis(law, wide, DT)
    with pytest.raises(ParameterError, match=r"input sizes \(2, 1, 1\)"):
        sampled_data_analysis(law, ca.Function("f", [x, u, ca.SX.sym("p", 1)], [x]), DT)
    with pytest.raises(ParameterError, match=r"input sizes \(1, 1, 0\)"):
        sampled_data_analysis(law, _chain(1)[1], DT)


@pytest.mark.parametrize("region", [5.0, ([-1.0],), (["a", 1.0], [1.0, 1.0])])
def test_region_that_is_not_two_bounds_word_for_word(chain2, region) -> None:
    law, plant = chain2
    with pytest.raises(ParameterError) as exc:
        estimate_residual(law, plant, region, n_fit=5, n_check=5)
    assert str(exc.value) == (f"region: got {region!r}; allowed: (lo, hi) over [x; p] of "
                              "length 2")


@pytest.mark.parametrize(("lo", "hi"), [
    ([-1.0], [1.0]), ([-1.0, -1.0], [1.0]), ([-1.0, -1.0, 0.0], [1.0, 1.0, 0.0]),
    ([-1.0, math.nan], [1.0, 1.0]), ([-1.0, -1.0], [1.0, math.inf]),
    ([-1.0, 2.0], [1.0, 1.0])])
def test_region_bounds_refused_word_for_word(chain2, lo, hi) -> None:
    law, plant = chain2
    with pytest.raises(ParameterError) as exc:
        estimate_residual(law, plant, (lo, hi), n_fit=5, n_check=5)
    assert str(exc.value) == (f"region: got lo={lo}, hi={hi}; allowed: finite bounds of length "
                              "n_x + n_p = 2, lo <= hi")


@pytest.mark.parametrize(("name", "value", "low"), [
    ("n_fit", 0, 1), ("n_fit", True, 1), ("n_fit", 2.0, 1), ("n_check", 0, 1),
    ("n_check", False, 1), ("seed", -1, 0), ("seed", 0.5, 0)])
def test_sample_counts_and_seed_refused_word_for_word(chain2, name, value, low) -> None:
    law, plant = chain2
    kw = {"n_fit": 5, "n_check": 5, "seed": 0, name: value}
    with pytest.raises(ParameterError) as exc:
        estimate_residual(law, plant, ([-1, -1], [1, 1]), **kw)
    assert str(exc.value) == f"{name}: got {value!r}; allowed: an integer >= {low}"


def test_smallest_counts_seed_zero_and_a_flat_box_are_accepted() -> None:
    sys, plant = _scalar_plant(lambda x: x * x)
    law = derive_rmpc(sys, 0.5)
    res = estimate_residual(law, plant, ([0.5], [0.5]), n_fit=1, n_check=1, seed=0)
    # P = ẋ + K x = x^2 at the only point x = 0.5 of the flat box
    assert res.residual_max[0] == pytest.approx(0.25, rel=1e-12)
    assert (res.n_fit, res.n_check, res.seed) == (1, 1, 0)
    np.testing.assert_array_equal(res.region[0], [0.5])
    np.testing.assert_array_equal(res.region[1], [0.5])


# --------------------------------------------------------------------------------------------
# The residual sample
# --------------------------------------------------------------------------------------------


def test_check_sample_is_drawn_from_seed_plus_one_over_the_box() -> None:
    sys, plant = _scalar_plant(lambda x: x * x)
    law = derive_rmpc(sys, 0.5)
    lo, hi = -0.4, 1.1
    res = estimate_residual(law, plant, ([lo], [hi]), n_fit=3, n_check=7, seed=4)
    # independent: the documented draw, x = lo + (hi - lo) U with U from default_rng(seed + 1);
    # P = x^2 (model ẋ = u, u = -K x, plant adds x^2)
    xs = lo + (hi - lo) * np.random.default_rng(5).random((7, 1))
    assert res.residual_max[0] == pytest.approx(float(np.max(xs**2)), rel=1e-12)
    assert res.eps_bar[0] == pytest.approx(float(np.max(xs**2)), rel=1e-12)
    assert res.fit_error[0] == pytest.approx(float(np.max(xs**2)), rel=1e-12)
    np.testing.assert_array_equal(res.mismatch, [0.0])
    assert res.omega_star is None
    np.testing.assert_array_equal(res.omega_star_norm, [0.0])
    np.testing.assert_array_equal(res.omega_ls_norm, [0.0])
    assert res.decoupling_error == pytest.approx(0.0, abs=1e-14)


def test_residual_not_finite_is_refused_word_for_word() -> None:
    sys, plant = _scalar_plant(lambda x: ca.sqrt(x))
    law = derive_rmpc(sys, 0.5)
    with pytest.raises(DesignError) as exc:
        estimate_residual(law, plant, ([-1.0], [-0.5]), n_fit=3, n_check=3)
    assert str(exc.value) == ("residual: not finite at some sampled points of the region; "
                              "allowed: a region inside the model's domain")


def test_projection_scales_the_fit_onto_the_weight_bound() -> None:
    d = 0.4
    sys, plant = _scalar_plant(lambda x: d + 0 * x)
    law = derive_rmpc(sys, 0.5)
    st = FuzzySettings(input_ranges=((-1.0, 1.0),), n_sets=3, weight_mode="projection",
                       weight_bound=0.1, alpha_bound=0.2, eta=0.01)
    robust = build_robust_law(law, st, dt=DT)
    res = estimate_residual(robust, plant, ([-1.0], [1.0]), n_fit=50, n_check=50)
    # the basis sums to 1: the LS weights are d·1 (‖·‖ = d√3), projected onto ‖ω‖ = M = 0.1
    assert res.omega_ls_norm[0] == pytest.approx(d * math.sqrt(3), rel=1e-9)
    assert res.omega_star_norm[0] == pytest.approx(0.1, rel=1e-12)
    np.testing.assert_allclose(res.omega_star[:, 0], np.full(3, 0.1 / math.sqrt(3)), rtol=1e-9)
    # the fit is then ω*ᵀλ = (0.1/√3) Σλ = 0.1/√3, short of P = d by d - 0.1/√3
    assert res.fit_error[0] == pytest.approx(d - 0.1 / math.sqrt(3), rel=1e-9)
    # square exact model: no mismatch whatever M + ᾱ
    assert res.mismatch[0] == pytest.approx(0.0, abs=1e-12)


def test_decoupling_error_of_a_heavier_plant_without_corrections() -> None:
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u", 1)
    model = ca.vertcat(x[1], u)
    sys = ControlAffineSystem.from_dynamics(x, u, model, x[0:1], ca.SX(0, 1))
    law = derive_rmpc(sys, 0.5)
    plant = ca.Function("plant", [x, u, P0], [ca.vertcat(x[1], u / 1.3)])
    res = estimate_residual(law, plant, ([-1.0, -1.0], [1.0, 1.0]), n_fit=5, n_check=20)
    # G_p G⁺ = 1/1.3: |1 - 1/1.3| whatever the state; the nominal law has M + ᾱ = 0
    assert res.decoupling_error == pytest.approx(1 - 1 / 1.3, rel=1e-12)
    np.testing.assert_array_equal(res.mismatch, [0.0])


def test_low_offset_by_hand() -> None:
    # channel blocks of the stacked δ: max(ρ - 1, 1) rows each
    assert _low_offset((3, 1, 2), 0) == 0
    assert _low_offset((3, 1, 2), 1) == 2
    assert _low_offset((3, 1, 2), 2) == 3
    assert _low_offset((1, 1, 4), 2) == 2


def test_delta_of_the_second_channel_reads_its_own_rows() -> None:
    """Two channels: ρ = 1 (exact) and ρ = 2 whose plant's position rate is 1.2 v: δ of the
    second channel is Q_L [0.2 v, 0]ᵀ, the first channel's is 0."""
    x = ca.SX.sym("x", 3)
    u = ca.SX.sym("u", 2)
    f = ca.vertcat(u[0], x[2], u[1])
    sys = ControlAffineSystem.from_dynamics(x, u, f, ca.vertcat(x[0], x[1]), ca.SX(0, 1))
    law = derive_rmpc(sys, 0.5)
    plant = ca.Function("plant", [x, u, P0], [ca.vertcat(u[0], 1.2 * x[2], u[1])])
    region = ([-1.0, -1.0, -2.0], [1.0, 1.0, 2.0])
    res = estimate_residual(law, plant, region, n_fit=5, n_check=30, seed=2)
    ql = solve_continuous_lyapunov(error_dynamics(law)[1].A.T, -np.eye(2))
    lo, hi = np.array(region[0]), np.array(region[1])
    pts = lo + (hi - lo) * np.random.default_rng(3).random((30, 3))  # the check draw, seed + 1
    v = pts[:, 2]
    expected = max(np.linalg.norm(ql @ np.array([0.2 * vk, 0.0])) for vk in v)
    assert res.delta_bar[0] == 0.0
    assert res.delta_bar[1] == pytest.approx(expected, rel=1e-9)


# --------------------------------------------------------------------------------------------
# Lyapunov constants
# --------------------------------------------------------------------------------------------


def test_q0_per_channel_and_as_one_matrix_against_scipy(two) -> None:
    law, plant = two
    res = estimate_residual(law, plant, ([-1.0] * 3, [1.0] * 3), n_fit=5, n_check=5)
    q_a, q_b = np.array([[3.0]]), np.array([[2.0, 0.5], [0.5, 1.0]])
    b = lyapunov_bound(law, res, Q0=[q_a, q_b])
    for ch, cb, q in zip(error_dynamics(law), b.channels, (q_a, q_b), strict=True):
        np.testing.assert_array_equal(cb.Q0, q)
        # scipy solves A X + X Aᴴ = Q: with A -> Aᵀ, Q -> -Q0 that is Aᵀ Q_L + Q_L A = -Q0
        np.testing.assert_allclose(cb.QL, solve_continuous_lyapunov(ch.A.T, -q), rtol=1e-10)
        assert cb.lam_min_Q0 == pytest.approx(float(np.linalg.eigvalsh(q)[0]), rel=1e-12)
    sys, p1 = _chain(2)
    law2 = derive_rmpc(sys, 0.5)
    r2 = estimate_residual(law2, p1, ([-1.0] * 2, [1.0] * 2), n_fit=5, n_check=5)
    (cb,) = lyapunov_bound(law2, r2, Q0=q_b).channels
    np.testing.assert_allclose(cb.QL, solve_continuous_lyapunov(
        error_dynamics(law2)[0].A.T, -q_b), rtol=1e-10)
    (cs,) = lyapunov_bound(law2, r2, Q0=2.5).channels
    np.testing.assert_allclose(cs.Q0, 2.5 * np.eye(2), rtol=0)
    (ch,) = lyapunov_bound(law2, r2, Q0=0.5).channels  # any number > 0, below 1 too
    np.testing.assert_allclose(ch.Q0, 0.5 * np.eye(2), rtol=0)


def test_a_channel_of_relative_degree_zero_has_no_bound_word_for_word(chain2) -> None:
    law, _ = chain2
    law = dataclasses.replace(law, relative_degrees=(0,), gains=(np.zeros(0),))
    with pytest.raises(DesignError) as exc:
        lyapunov_bound(law, None)  # type: ignore[arg-type]
    assert str(exc.value) == ("output 0: relative degree 0 has no error dynamics; allowed: "
                              "rho_i >= 1 for the Lyapunov bound")


@pytest.mark.parametrize("q0", [0.0, -1.0, math.inf, math.nan])
def test_q0_number_refused_word_for_word(chain2, q0) -> None:
    law, plant = chain2
    with pytest.raises(ParameterError) as exc:
        estimate_residual(law, plant, ([-1, -1], [1, 1]), n_fit=5, n_check=5, Q0=q0)
    assert str(exc.value) == f"Q0: got {q0!r}; allowed: a number > 0"


def test_non_hurwitz_channel_names_its_output() -> None:
    law = derive_rmpc(_chain(5)[0], 1.0, 0)
    with pytest.raises(DesignError, match=r"^output 0: "):
        lyapunov_bound(law, None)  # type: ignore[arg-type]


def test_totals_of_two_channels_by_hand(two) -> None:
    """Channel 0: ε̄ = 0, δ̄ = 0.5 (one Young term); channel 1: ε̄ = 0.3, δ̄ = 0.1 (two)."""
    law, plant = two
    res = estimate_residual(law, plant, ([-1.0] * 3, [1.0] * 3), n_fit=5, n_check=5)
    res = dataclasses.replace(res, eps_bar=np.array([0.0, 0.3]), delta_bar=np.array([0.5, 0.1]))
    b = lyapunov_bound(law, res)
    K = 3.0  # channel 0: A = -K, Q_L = 1 / (2K), λ = 1/(2K)
    ql0 = 1.0 / (2 * K)
    c0 = b.channels[0]
    assert c0.lam_min_QL == pytest.approx(ql0, rel=1e-12)
    assert c0.lam_max_QL == pytest.approx(ql0, rel=1e-12)
    assert c0.c_e == pytest.approx(0.5 / ql0, rel=1e-12)    # a Young term halves the rate
    y0 = 1 * (0.0 + 0.5**2) / 1.0                            # n_y ((‖Q_L B‖ε)² + δ̄²)/λ(Q0)
    assert c0.c2 == pytest.approx(y0, rel=1e-12)
    ch1 = error_dynamics(law)[1]
    ql1 = solve_continuous_lyapunov(ch1.A.T, -np.eye(2))
    ev = np.linalg.eigvalsh(ql1)
    c1 = b.channels[1]
    y1 = 2 * ((np.linalg.norm(ql1[:, 1]) * 0.3) ** 2 + 0.1**2) / 1.0
    assert c1.lam_min_QL == pytest.approx(ev[0], rel=1e-10)
    assert c1.lam_max_QL == pytest.approx(ev[-1], rel=1e-10)
    assert c1.c1 == pytest.approx(0.5 / ev[-1], rel=1e-10)
    assert c1.c2 == pytest.approx(y1, rel=1e-10)
    assert b.c1 == pytest.approx(min(0.5 / ql0, 0.5 / ev[-1]), rel=1e-10)
    assert b.c2 == pytest.approx(y0 + y1, rel=1e-10)
    lmin = min(ql0, ev[0])
    assert b.ultimate_bound == pytest.approx(math.sqrt(2 * b.c2 / (b.c1 * lmin)), rel=1e-12)
    assert c1.ultimate_bound == pytest.approx(math.sqrt(2 * c1.c2 / (c1.c1 * ev[0])), rel=1e-12)
    np.testing.assert_array_equal(b.eps_bar, [0.0, 0.3])
    assert c0.terms == {"young": y0, "weights": 0.0, "robust": 0.0, "bounded_blocks": 0.0}


def test_sigma_weights_constant_is_half_sigma_times_the_weight_norm_squared() -> None:
    d = 0.4
    sys, plant = _scalar_plant(lambda x: d + 0 * x)
    law = derive_rmpc(sys, 0.5)
    st = FuzzySettings(input_ranges=((-1.0, 1.0),), n_sets=3, weight_mode="sigma",
                       weight_sigma=0.5, weight_gain=2.0, eta=0.01)
    robust = build_robust_law(law, st, dt=DT)
    res = estimate_residual(robust, plant, ([-1.0], [1.0]), n_fit=50, n_check=50)
    (cb,) = lyapunov_bound(robust, res).channels
    # ‖ω*‖² = 3 d² (the basis sums to 1): σ‖ω*‖²/2
    assert cb.terms["weights"] == pytest.approx(0.5 * 0.5 * 3 * d**2, rel=1e-9)


def test_projection_block_of_a_robust_law_by_hand() -> None:
    d = 0.4
    sys, plant = _scalar_plant(lambda x: d + 0 * x)
    law = derive_rmpc(sys, 0.5)
    st = FuzzySettings(input_ranges=((-1.0, 1.0),), n_sets=3, weight_mode="projection",
                       weight_bound=2.0, weight_gain=4.0, alpha_bound=0.5, alpha_gain=2.0,
                       alpha_sigma=1.0, eta=0.01)
    robust = build_robust_law(law, st, dt=DT, Q0=2.0)
    res = estimate_residual(robust, plant, ([-1.0], [1.0]), n_fit=50, n_check=50)
    res = dataclasses.replace(res, eps_bar=np.array([0.3]))
    (cb,) = lyapunov_bound(robust, res).channels
    wn = d * math.sqrt(3)
    K = 3.0
    ql = 2.0 / (2 * K)                                              # the law's own Q0 = 2
    assert cb.QL[0, 0] == pytest.approx(ql, rel=1e-12)
    assert cb.Q0[0, 0] == pytest.approx(2.0, rel=1e-12)
    assert cb.alpha_star == pytest.approx(0.3, rel=1e-12)          # min(ε̄ = 0.3, ᾱ = 0.5)
    c_e = 2.0 / ql                                                  # ε̄ - α* = 0: no Young
    r_a = 1.0 * 2.0                                                 # σ_α γ_α < c1
    c1 = c_e                                                        # projection: bounded
    w_w = (2.0 + wn) ** 2 / (2 * 4.0)                               # (M + ‖ω*‖)² / (2Γ)
    w_a = max(0.3, 0.5 - 0.3) ** 2 / (2 * 2.0)
    bounded = max(c1 - 0.0, 0.0) * w_w + max(c1 - r_a, 0.0) * w_a
    assert c1 > r_a  # the α block is a bounded one that adds (c1 - r_a) W_α
    robust_const = 0.5 * 1.0 * 0.3**2 + KAPPA * 0.01                # σ_α α*²/2 + κη
    assert cb.c1 == pytest.approx(c1, rel=1e-12)
    assert cb.terms["young"] == 0.0
    assert cb.terms["weights"] == 0.0
    assert cb.terms["robust"] == pytest.approx(robust_const, rel=1e-12)
    assert cb.terms["bounded_blocks"] == pytest.approx(bounded, rel=1e-9)
    assert cb.c2 == pytest.approx(robust_const + bounded, rel=1e-9)


# --------------------------------------------------------------------------------------------
# The closed-loop run
# --------------------------------------------------------------------------------------------


def test_road_samples_and_the_held_input() -> None:
    t = np.array([0.0, 0.1, 0.2])
    traj = Trajectory(t, np.zeros((3, 1)), np.zeros((3, 0)), np.zeros((3, 1)), np.array([2.0, 3]))
    np.testing.assert_array_equal(traj.road_samples(), [[2.0, 3.0]] * 3)
    roads = np.arange(6.0).reshape(3, 2)
    with_roads = dataclasses.replace(traj, roads=roads)
    assert with_roads.road_samples() is roads
    held = _HeldInput(np.array([1.5, -2.0]), 0.3)
    assert held.duration == 0.3
    np.testing.assert_array_equal(held.at(np.array([0.0, 0.1, 0.2, 0.3])), [[1.5, -2.0]] * 4)
    np.testing.assert_array_equal(held.at(0.0), [[1.5, -2.0]])


@pytest.mark.parametrize(("kw", "message"), [
    ({"dt": 0.0}, "dt: got 0.0; allowed: a finite number > 0 [s]"),
    ({"dt": math.inf}, "dt: got inf; allowed: a finite number > 0 [s]"),
    ({"dt": "0.1"}, "dt: got '0.1'; allowed: a finite number > 0 [s]"),
    ({"duration": -1.0}, "duration: got -1.0; allowed: a finite number > 0 [s]"),
    ({"substeps": 0}, "substeps: got 0; allowed: an integer >= 1"),
    ({"substeps": True}, "substeps: got True; allowed: an integer >= 1"),
    ({"substeps": 2.0}, "substeps: got 2.0; allowed: an integer >= 1"),
    ({"duration": 0.0009}, "duration: got 0.0009 s; allowed: at least dt = 0.001 s"),
    ({"x0": [0.0]}, "x0, p: got sizes 1, 0; allowed: 2, 0"),
    ({"p": [1.0]}, "x0, p: got sizes 2, 1; allowed: 2, 0"),
])
def test_run_arguments_refused_word_for_word(chain2, kw, message) -> None:
    law, plant = chain2
    args = {"x0": [0.1, 0.0], "duration": 0.01, "dt": DT, **kw}
    with pytest.raises(ParameterError) as exc:
        simulate_closed_loop(law, plant, args.pop("x0"), args.pop("duration"), **args)
    assert str(exc.value) == message


def test_robust_law_refuses_another_dt_word_for_word() -> None:
    sys, plant = _scalar_plant(lambda x: 0 * x)
    law = derive_rmpc(sys, 0.5)
    st = FuzzySettings(input_ranges=((-1.0, 1.0),), n_sets=3)
    robust = build_robust_law(law, st, dt=DT)
    with pytest.raises(ParameterError) as exc:
        simulate_closed_loop(robust, plant, [0.1], 0.01, dt=2e-3)
    assert str(exc.value) == "dt: got 0.002; allowed: the robust law's own dt = 0.001"
    # within 1e-12 relative it is the same dt: the run goes ahead
    traj = simulate_closed_loop(robust, plant, [0.1], 0.004, dt=DT * (1 + 1e-13))
    assert traj.states.shape[1] == 1 and traj.time.size >= 4


def test_run_of_a_scalar_loop_against_its_exact_samples() -> None:
    """ẋ = u, u = -K x held over dt: x_{k+1} = (1 - K dt) x_k exactly (RK4 is exact on a
    constant rate); the run has floor(duration/dt) samples from t = 0, 3 for 0.003/0.001
    (whose float quotient is 2.9999999999999996)."""
    sys, plant = _scalar_plant(lambda x: 0 * x)
    law = derive_rmpc(sys, 0.5)
    K = 3.0
    traj = simulate_closed_loop(law, plant, [0.2], 0.003, dt=DT, substeps=1)
    np.testing.assert_allclose(traj.time, [0.0, 1e-3, 2e-3], rtol=0, atol=1e-15)
    np.testing.assert_allclose(traj.states[:, 0], 0.2 * (1 - K * DT) ** np.arange(3),
                               rtol=1e-12)
    np.testing.assert_allclose(traj.inputs[:3, 0], -K * traj.states[:3, 0], rtol=1e-12)
    np.testing.assert_array_equal(traj.p, np.zeros(0))
    assert traj.roads is None
    assert traj.adaptive.shape[0] == 3


def test_run_with_a_held_p_and_with_a_road() -> None:
    sys, plant = _scalar_with_road()
    law = derive_rmpc(sys, 0.5)
    K = 3.0
    # ẋ = (p - K) x between ticks with u held: over 1 ms at p = 0.5 the sample ratio is
    # close to 1 - (K - p) dt; the held p is reported as p and as no road samples
    traj = simulate_closed_loop(law, plant, [1.0], 0.002, dt=DT, p=[0.5])
    np.testing.assert_array_equal(traj.p, [0.5])
    assert traj.roads is None
    # u = -K x_k held, ẋ = u + 0.5 x: x(dt) = x_k (e^{0.5 dt} (1 - K/0.5 (1 - e^{-0.5 dt})))
    g = math.exp(0.5 * DT) * (1 - K / 0.5 * (1 - math.exp(-0.5 * DT)))
    # RK4 with 4 substeps on this scalar linear ODE: relative error ~1e-16; 1e-10 is loose
    np.testing.assert_allclose(traj.states[:, 0], g ** np.arange(2), rtol=1e-10)
    road = _HeldInput(np.array([0.25]), 0.002)
    traj2 = simulate_closed_loop(law, plant, [1.0], 0.002, dt=DT, p=[9.0], road=road)
    np.testing.assert_array_equal(traj2.p, [0.25])
    np.testing.assert_array_equal(traj2.road_samples(), np.full((2, 1), 0.25))


# --------------------------------------------------------------------------------------------
# The sampled-data row and the linearised loop
# --------------------------------------------------------------------------------------------


def test_sampled_data_against_scipy_zoh_and_discrete_lyapunov(chain2) -> None:
    law, plant = chain2
    K = np.asarray(chen_gains(2, 0, 0.5), float)
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    dt = 0.05
    ad, bd, *_ = cont2discrete((A, B, np.eye(2), np.zeros((2, 1))), dt, method="zoh")
    phi = ad - bd @ K.reshape(1, 2)
    sd = sampled_data_analysis(law, plant, dt)
    # 1e-10: both are the exact ZOH of a nilpotent A up to round-off
    np.testing.assert_allclose(sd.Phi, phi, rtol=1e-10, atol=1e-13)
    a_cl = A - B @ K.reshape(1, 2)
    np.testing.assert_allclose(sd.A_continuous, a_cl, rtol=1e-12, atol=1e-13)
    assert sd.dt == dt and isinstance(sd.dt, float)
    assert sd.spectral_radius == pytest.approx(max(abs(np.linalg.eigvals(phi))), rel=1e-10)
    assert sd.continuous_abscissa == pytest.approx(max(np.linalg.eigvals(a_cl).real), rel=1e-10)
    P = solve_discrete_lyapunov(phi.T, np.eye(2))
    np.testing.assert_allclose(sd.P, P, rtol=1e-8)
    assert sd.P_min_eig == pytest.approx(float(np.linalg.eigvalsh(P)[0]), rel=1e-8)
    row = sampled_data_check(law, plant, dt, name="sd.row")
    assert row.name == "sd.row" and row.passed is True and row.limit == "< 1 and P > 0"
    assert row.figure == sd.spectral_radius
    assert row.detail == (f"dt = 0.05 s; spectral radius {sd.spectral_radius:.6f}; continuous "
                          f"abscissa {sd.continuous_abscissa:.4g} 1/s; discrete Lyapunov min "
                          f"eig(P) = {sd.P_min_eig:.4g}")
    assert sampled_data_check(law, plant, dt).name == "sampled_data"


def test_sampled_data_of_an_unstable_sampled_loop_fails(chain2) -> None:
    law, plant = chain2
    # dt = 1 s against closed-loop poles of a few 1/s: the sampled loop diverges
    K = np.asarray(chen_gains(2, 0, 0.5), float)
    ad, bd, *_ = cont2discrete((np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]]),
                                np.eye(2), np.zeros((2, 1))), 1.0, method="zoh")
    rho = max(abs(np.linalg.eigvals(ad - bd @ K.reshape(1, 2))))
    assert rho > 1
    row = sampled_data_check(law, plant, 1.0)
    assert row.passed is False
    assert row.figure == pytest.approx(rho, rel=1e-10)


@pytest.mark.parametrize("dt", [0.0, -1e-3, math.nan, math.inf, "1e-3"])
def test_sampled_data_dt_refused_word_for_word(chain2, dt) -> None:
    law, plant = chain2
    with pytest.raises(ParameterError) as exc:
        sampled_data_analysis(law, plant, dt)
    assert str(exc.value) == f"dt: got {dt!r}; allowed: a finite number > 0 [s]"


def test_sampled_data_reads_a_column_x0_and_a_two_component_p0(chain2) -> None:
    law, plant = chain2
    # a linear loop: the same matrices at any operating point, given in any shape
    at_origin = sampled_data_analysis(law, plant, 0.05)
    col = sampled_data_analysis(law, plant, 0.05, x0=[[0.3], [0.1]])
    np.testing.assert_allclose(col.Phi, at_origin.Phi, rtol=1e-12, atol=1e-15)
    x = ca.SX.sym("x", 1)
    u = ca.SX.sym("u", 1)
    p = ca.SX.sym("p", 2)
    sys = ControlAffineSystem.from_dynamics(x, u, u, x, p)
    law2 = derive_rmpc(sys, 0.5)
    plant2 = ca.Function("plant", [x, u, p], [u + p[0] * x + p[1]])
    # ẋ = u + p0 x + p1: A_cl = p0 - K = 0.5 - 3
    sd = sampled_data_analysis(law2, plant2, DT, p0=[[0.5], [7.0]])
    assert sd.A_continuous[0, 0] == pytest.approx(-2.5, rel=1e-12)
    col2 = sampled_data_analysis(law2, plant2, DT, x0=[[0.2]], p0=np.array([0.5, 7.0]))
    assert col2.A_continuous[0, 0] == pytest.approx(-2.5, rel=1e-12)


def test_sampled_data_check_reads_x0_and_p0_against_the_scalar_zoh() -> None:
    # plant ẋ = u + sin x at x0 = 0.7: a = cos 0.7, Φ = e^{a dt} - K (e^{a dt} - 1)/a
    sys, plant = _scalar_plant(lambda x: ca.sin(x))
    law = derive_rmpc(sys, 0.5)
    a, dt, K = math.cos(0.7), 0.2, 3.0
    phi = math.exp(a * dt) - K * (math.exp(a * dt) - 1) / a
    row = sampled_data_check(law, plant, dt, x0=[0.7])
    assert row.figure == pytest.approx(abs(phi), rel=1e-10)
    sys2, plant2 = _scalar_with_road()
    law2 = derive_rmpc(sys2, 0.5)
    phi2 = math.exp(0.5 * dt) - K * (math.exp(0.5 * dt) - 1) / 0.5
    row2 = sampled_data_check(law2, plant2, dt, p0=[0.5])
    assert row2.figure == pytest.approx(abs(phi2), rel=1e-10)


def test_deadbeat_loop_has_p_equal_to_identity_and_passes() -> None:
    """ẋ = u, u = -3 x held over dt = 1/3 s: Φ = 1 - 3 dt = 0, so P = I exactly."""
    sys, plant = _scalar_plant(lambda x: 0 * x)
    law = derive_rmpc(sys, 0.5)
    sd = sampled_data_analysis(law, plant, 1 / 3)
    assert sd.spectral_radius == pytest.approx(0.0, abs=1e-15)
    assert sd.P_min_eig == pytest.approx(1.0, abs=1e-15)
    assert sampled_data_check(law, plant, 1 / 3).passed is True


def test_a_loop_with_a_pole_at_one_has_no_discrete_lyapunov_matrix(chain2) -> None:
    """The plant cancels the law's position gain: A_cl = [[0, 1], [0, -K1]] has a pole at 0,
    Φ one at 1; ΦᵀPΦ - P = -I has no solution."""
    law, _ = chain2
    K0, _ = chen_gains(2, 0, 0.5)
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u", 1)
    plant = ca.Function("p", [x, u, P0], [ca.vertcat(x[1], u + K0 * x[0])])
    sd = sampled_data_analysis(law, plant, 1e-2)
    assert sd.P is None
    assert sd.P_min_eig == -math.inf
    assert sd.spectral_radius == pytest.approx(1.0, abs=1e-12)
    row = sampled_data_check(law, plant, 1e-2)
    assert row.passed is False
    assert row.detail.endswith("discrete Lyapunov min eig(P) = -inf")


def test_linearisation_not_finite_word_for_word() -> None:
    sys, plant = _scalar_plant(lambda x: ca.sqrt(x))
    law = derive_rmpc(sys, 0.5)
    for x0 in ([-1.0], [[-1.0]]):  # the operating point flattened, whatever its shape
        with pytest.raises(DesignError) as exc:
            sampled_data_analysis(law, plant, DT, x0=x0)
        assert str(exc.value) == ("linearisation at x0 = [-1.0]: not finite; allowed: an "
                                  "operating point inside the model's domain")


def test_closed_loop_matrix_of_the_double_integrator_by_hand(chain2) -> None:
    law, plant = chain2
    K0, K1 = chen_gains(2, 0, 0.5)
    np.testing.assert_allclose(closed_loop_matrix(law, plant),
                               [[0.0, 1.0], [-K0, -K1]], rtol=1e-12, atol=1e-13)


def test_closed_loop_matrix_reads_the_operating_point() -> None:
    # plant ẋ = u + sin x, law u = -K x: A_cl = cos x0 - K at x0
    sys, plant = _scalar_plant(lambda x: ca.sin(x))
    law = derive_rmpc(sys, 0.5)
    assert closed_loop_matrix(law, plant, x0=[0.7])[0, 0] == pytest.approx(
        math.cos(0.7) - 3.0, rel=1e-12)
    assert closed_loop_matrix(law, plant)[0, 0] == pytest.approx(1.0 - 3.0, rel=1e-12)
    sd = sampled_data_analysis(law, plant, DT, x0=[0.7])
    assert sd.A_continuous[0, 0] == pytest.approx(math.cos(0.7) - 3.0, rel=1e-12)
    # plant ẋ = u + p x: A_cl = p0 - K
    sys2, plant2 = _scalar_with_road()
    law2 = derive_rmpc(sys2, 0.5)
    assert closed_loop_matrix(law2, plant2, p0=[0.5])[0, 0] == pytest.approx(-2.5, rel=1e-12)
    assert closed_loop_matrix(law2, plant2)[0, 0] == pytest.approx(-3.0, rel=1e-12)
    sd2 = sampled_data_analysis(law2, plant2, DT, p0=[0.5])
    assert sd2.A_continuous[0, 0] == pytest.approx(-2.5, rel=1e-12)


def test_closed_loop_matrix_of_a_robust_law_is_the_nominal_loop() -> None:
    sys, plant = _scalar_plant(lambda x: 0 * x)
    law = derive_rmpc(sys, 0.5)
    st = FuzzySettings(input_ranges=((-1.0, 1.0),), n_sets=3)
    robust = build_robust_law(law, st, dt=DT)
    # at ω̂ = 0, α̂ = α̂(0) the corrections add no state feedback: A_cl = -K
    assert closed_loop_matrix(robust, plant)[0, 0] == pytest.approx(-3.0, rel=1e-9)


# --------------------------------------------------------------------------------------------
# P(σ) and the polytope's vertices
# --------------------------------------------------------------------------------------------


def test_lyapunov_matrix_at_by_hand() -> None:
    p0, p1, p2 = np.eye(2), np.array([[1.0, 2.0], [2.0, 0.0]]), np.array([[0.0, 0], [0, 3.0]])
    np.testing.assert_array_equal(lyapunov_matrix_at([p0, p1, p2], [0.5, -1.0]),
                                  [[1.5, 1.0], [1.0, -2.0]])
    np.testing.assert_array_equal(lyapunov_matrix_at([p0], []), p0)
    # the edge within 1e-12 is inside the box, up to and including 1 + 1e-12
    got = lyapunov_matrix_at([p0, p1], [1.0 + 5e-13])
    np.testing.assert_allclose(got, p0 + p1, rtol=1e-12)
    got = lyapunov_matrix_at([p0, p1], [-(1.0 + 1e-12)])
    np.testing.assert_allclose(got, p0 - (1.0 + 1e-12) * p1, rtol=1e-12, atol=1e-15)


def test_lyapunov_matrix_at_flattens_sigma() -> None:
    p0, p1 = np.eye(2), np.array([[1.0, 2.0], [2.0, 0.0]])
    np.testing.assert_array_equal(lyapunov_matrix_at([p0, p1], 0.5), p0 + 0.5 * p1)
    with pytest.raises(ParameterError) as exc:
        lyapunov_matrix_at([p0, p1], [[2.0]])
    assert str(exc.value) == "sigma: got [2.0]; allowed: 1 numbers in [-1, 1]"


@pytest.mark.parametrize(("sigma", "text"), [
    ([1.0 + 1e-9, 0.0], "[1.000000001, 0.0]"), ([0.0, -1.5], "[0.0, -1.5]"),
    ([0.5], "[0.5]"), ([0.0, 0.0, 0.0], "[0.0, 0.0, 0.0]")])
def test_lyapunov_matrix_at_refuses_word_for_word(sigma, text) -> None:
    parts = [np.eye(2)] * 3
    with pytest.raises(ParameterError) as exc:
        lyapunov_matrix_at(parts, sigma)
    assert str(exc.value) == f"sigma: got {text}; allowed: 2 numbers in [-1, 1]"


def test_polytope_vertices_by_hand() -> None:
    got = polytope_vertices({"mass": 0.25, "stiffness": 0.5}, 0.5)
    assert got == [{"mass": 0.875, "stiffness": 0.75}, {"mass": 0.875, "stiffness": 1.25},
                   {"mass": 1.125, "stiffness": 0.75}, {"mass": 1.125, "stiffness": 1.25}]
    assert polytope_vertices({"mass": 0.3}, 0.0) == [{"mass": 1.0}, {"mass": 1.0}]
    assert polytope_vertices({}, 1.0) == [{}]
    assert polytope_vertices({"k": 1}, 0.5) == [{"k": 0.5}, {"k": 1.5}]


@pytest.mark.parametrize(("ranges", "scale", "message"), [
    ({"m": 0.3}, -0.1, "scale: got -0.1; allowed: a finite number >= 0"),
    ({"m": 0.3}, math.nan, "scale: got nan; allowed: a finite number >= 0"),
    ({"m": 0.3}, math.inf, "scale: got inf; allowed: a finite number >= 0"),
    ({"m": 0.0}, 1.0, "ranges['m']: got 0.0; allowed: a number > 0"),
    ({"m": 0.3, "k": -0.1}, 1.0, "ranges['k']: got -0.1; allowed: a number > 0"),
    ({"m": math.inf}, 1.0, "ranges['m']: got inf; allowed: a number > 0"),
    ({"m": "0.3"}, 1.0, "ranges['m']: got '0.3'; allowed: a number > 0"),
    ({"m": 0.5}, 2.0, "scale: got 2.0; with ranges['m'] = 0.5 the factor 1 - s r = 0; "
                      "allowed: s < 2"),
    ({"m": 0.3}, 4.0, "scale: got 4.0; with ranges['m'] = 0.3 the factor 1 - s r = -0.2; "
                      "allowed: s < 3.333"),
])
def test_polytope_vertices_refuse_word_for_word(ranges, scale, message) -> None:
    with pytest.raises(ParameterError) as exc:
        polytope_vertices(ranges, scale)
    assert str(exc.value) == message


def test_hurwitz_row_of_a_channel_without_error_states(chain2) -> None:
    """A channel of relative degree 0 (the output reads the input) has no error dynamics:
    no roots, Hurwitz by convention, the row's figure -inf and no worst channel."""
    law, _ = chain2
    law = dataclasses.replace(law, relative_degrees=(0,), gains=(np.zeros(0),))
    (ch,) = error_dynamics(law)
    assert ch.rho == 0 and ch.roots.size == 0 and ch.hurwitz is True
    assert ch.B.shape == (0, 1)
    res = hurwitz_check(law)
    assert res.passed is True and res.figure == -math.inf
    assert res.detail == "(rho, r) = (0,), 0; T = 0.5 s; worst channel -1"


# --------------------------------------------------------------------------------------------
# The survivors of the numeric half's first runs, one test each
# --------------------------------------------------------------------------------------------


def test_region_given_as_columns_is_flattened(chain2) -> None:
    """A region of column bounds ([[lo0], [lo1]], ...) is the flat box: the same sample and
    the same figures as the flat region (the documented draw on a length-2 box)."""
    law, _ = chain2
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u", 1)
    plant = ca.Function("plant", [x, u, P0], [ca.vertcat(x[1], u + x[0] ** 2)])
    flat = estimate_residual(law, plant, ([-1.0, -0.5], [1.0, 2.0]), n_fit=3, n_check=7)
    cols = estimate_residual(law, plant, ([[-1.0], [-0.5]], [[1.0], [2.0]]), n_fit=3,
                             n_check=7)
    assert cols.region[0].shape == (2,) and cols.region[1].shape == (2,)
    np.testing.assert_array_equal(cols.region[0], [-1.0, -0.5])
    np.testing.assert_array_equal(cols.region[1], [1.0, 2.0])
    # P = ẋ1 + K e = x0² on this plant (model ẍ = u): the largest x0² of the check draw
    pts = np.array([-1.0, -0.5]) + np.array([2.0, 2.5]) * np.random.default_rng(1).random((7, 2))
    assert cols.residual_max[0] == pytest.approx(float(np.max(pts[:, 0] ** 2)), rel=1e-12)
    assert cols.residual_max[0] == flat.residual_max[0]


def test_closed_loop_matrix_reads_an_x0_of_two_states_and_a_p0_of_two_entries(chain2) -> None:
    # plant ẍ = u + x0³: A_cl = [[0, 1], [3 x0² - K0, -K1]] at the operating point x0
    law, _ = chain2
    K0, K1 = chen_gains(2, 0, 0.5)
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u", 1)
    plant = ca.Function("plant", [x, u, P0], [ca.vertcat(x[1], u + x[0] ** 3)])
    np.testing.assert_allclose(closed_loop_matrix(law, plant, x0=[0.4, -2.0]),
                               [[0.0, 1.0], [3 * 0.16 - K0, -K1]], rtol=1e-12, atol=1e-13)
    # ẋ = u + p0 x + p1: A_cl = p0 - K = 0.5 - 3 whatever p1
    xs = ca.SX.sym("x", 1)
    us = ca.SX.sym("u", 1)
    p = ca.SX.sym("p", 2)
    law2 = derive_rmpc(ControlAffineSystem.from_dynamics(xs, us, us, xs, p), 0.5)
    plant2 = ca.Function("plant", [xs, us, p], [us + p[0] * xs + p[1]])
    assert closed_loop_matrix(law2, plant2, p0=[0.5, 7.0])[0, 0] == pytest.approx(
        -2.5, rel=1e-12)


def test_robust_term_alone_has_its_constant_in_terms() -> None:
    """A robust law without the FLS term: one adaptive block (the robust gain), so
    terms["robust"] = σ_α α*²/2 + κη and terms["weights"] = 0."""
    sys, plant = _scalar_plant(lambda x: 0.2 + 0 * x)
    law = derive_rmpc(sys, 0.5)
    st = FuzzySettings(input_ranges=((-1.0, 1.0),), n_sets=3, alpha_bound=0.5, alpha_gain=2.0,
                       alpha_sigma=1.0, eta=0.01)
    robust = build_robust_law(law, st, dt=DT, use_fls=False)
    res = estimate_residual(robust, plant, ([-1.0], [1.0]), n_fit=5, n_check=5)
    res = dataclasses.replace(res, eps_bar=np.array([0.3]))
    (cb,) = lyapunov_bound(robust, res).channels
    assert cb.alpha_star == pytest.approx(0.3, rel=1e-12)          # min(ε̄ = 0.3, ᾱ = 0.5)
    assert cb.terms["weights"] == 0.0
    assert cb.terms["robust"] == pytest.approx(0.5 * 1.0 * 0.3**2 + KAPPA * 0.01, rel=1e-12)


def test_zero_gains_leave_a_double_root_at_zero_that_is_not_hurwitz(chain2) -> None:
    """Gains (0, 0): A = [[0, 1], [0, 0]], both roots exactly 0 and the largest |root| 0, so
    the margin -1e-10 max|root| is 0 itself: Re = 0 is not below it."""
    law, _ = chain2
    law = dataclasses.replace(law, gains=(np.zeros(2),))
    (ch,) = error_dynamics(law)
    np.testing.assert_array_equal(ch.roots, [0.0, 0.0])
    assert ch.hurwitz is False
    res = hurwitz_check(law)
    assert res.passed is False and res.figure == 0.0


# --------------------------------------------------------------------------------------------
# Booleans are not numbers here (refused as elsewhere in the project)
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("ranges", "scale", "message"), [
    ({"m": True}, 0.5, "ranges['m']: got True; allowed: a number > 0"),
    ({"m": 0.3, "k": np.True_}, 0.5, "ranges['k']: got np.True_; allowed: a number > 0"),
    ({"m": 0.3}, True, "scale: got True; allowed: a finite number >= 0"),
    ({"m": 0.3}, np.False_, "scale: got np.False_; allowed: a finite number >= 0"),
    ({"m": 0.3}, "0.5", "scale: got '0.5'; allowed: a finite number >= 0"),
    ({"m": 0.3}, None, "scale: got None; allowed: a finite number >= 0"),
])
def test_polytope_vertices_refuse_booleans_word_for_word(ranges, scale, message) -> None:
    # without the refusal True reads as 1 (factors 0.5 and 1.5) and False as the scale 0
    with pytest.raises(ParameterError) as exc:
        polytope_vertices(ranges, scale)
    assert str(exc.value) == message


@pytest.mark.parametrize("q0", [True, False, np.True_, "abc", [np.eye(2)] * 0])
def test_q0_boolean_refused_word_for_word(chain2, q0) -> None:
    # without the refusal True reads as the matrix [[1]] and False as [[0]]; a text, an
    # empty list raised numpy's or Python's own errors
    law, plant = chain2
    message = (f"Q0: got {q0!r}; allowed: None, a number > 0, a matrix or a sequence of "
               "matrices (one per output, 1 here)")
    with pytest.raises(ParameterError) as exc:
        estimate_residual(law, plant, ([-1, -1], [1, 1]), n_fit=5, n_check=5, Q0=q0)
    assert str(exc.value) == message
    res = estimate_residual(law, plant, ([-1, -1], [1, 1]), n_fit=5, n_check=5)
    with pytest.raises(ParameterError) as exc:
        lyapunov_bound(law, res, Q0=q0)
    assert str(exc.value) == message
