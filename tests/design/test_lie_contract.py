"""Edges of the Lie engine (ehas.design.lie) that test_lie.py and test_dynamic_extension.py
do not reach; added after mutation testing (docs/testing/mutation.md).

Every expectation is written by hand from the docstrings: derivatives of small systems
taken on paper, messages naming the argument, its value and what is allowed, the
affinity and relative-degree tests on expressions whose second derivative or input gain
is known in closed form (zero, a constant, or not finite on the whole sample box)."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from ehas.design import lie
from ehas.design.lie import (
    ControlAffineSystem,
    check_decoupling,
    decoupling_matrix,
    dynamic_extension,
    extended_dynamics,
    lie_derivative,
    lie_derivatives,
    relative_degrees,
    sample_points,
    taylor_prediction,
)
from ehas.errors import DesignError, ParameterError


def _message(exc_info: pytest.ExceptionInfo) -> str:
    return str(exc_info.value)


def _two_input_system() -> ControlAffineSystem:
    """x = (x0, x1, x2), u = (u0, u1), p = (p0,):
    x0' = x1 + p0 u0,  x1' = -x0 + x2 u1,  x2' = u0 - u1;
    outputs y0 = x0 + 2 u0 - u1 (feedthrough), y1 = x1 x2 (no feedthrough)."""
    x = ca.SX.sym("x", 3)
    u = ca.SX.sym("u", 2)
    p = ca.SX.sym("p", 1)
    F = ca.vertcat(x[1] + p[0] * u[0], -x[0] + x[2] * u[1], u[0] - u[1])
    h = ca.vertcat(x[0] + 2 * u[0] - u[1], x[1] * x[2])
    return ControlAffineSystem.from_dynamics(x, u, F, h, p)


def _eval(expr: ca.SX, sys: ControlAffineSystem, xv, pv=()) -> np.ndarray:
    fun = ca.Function("e", [sys.x, sys.p], [expr])
    return np.asarray(fun(xv, list(pv)), dtype=float)


# --------------------------------------------------------------------------------------------
# The system
# --------------------------------------------------------------------------------------------



def _refused(x: ca.SX, u: ca.SX, F: ca.SX, p: ca.SX, seed: int) -> bool:
    """Whether the input-affinity check refuses F on the 4-point draw of ``seed``."""
    try:
        ControlAffineSystem.from_dynamics(x, u, F, x[0], p, seed=seed, n_samples=4)
    except DesignError:
        return True
    return False

def test_split_sizes_and_feedthrough_of_a_two_input_system() -> None:
    sys = _two_input_system()
    assert (sys.n_x, sys.n_u, sys.n_p, sys.n_outputs) == (3, 2, 1, 2)
    xv, pv = [0.3, -0.4, 0.7], [1.5]
    # by hand: f = [x1, -x0, 0], g = [[p0, 0], [0, x2], [1, -1]]
    np.testing.assert_array_equal(_eval(sys.f, sys, xv, pv).ravel(), [-0.4, -0.3, 0.0])
    np.testing.assert_array_equal(_eval(sys.g, sys, xv, pv), [[1.5, 0.0], [0.0, 0.7], [1.0, -1.0]])
    # h0 = h at u = 0; D = dh/du = [[2, -1], [0, 0]]
    np.testing.assert_array_equal(_eval(sys.h0, sys, xv, pv).ravel(), [0.3, -0.4 * 0.7])
    np.testing.assert_array_equal(_eval(sys.feedthrough, sys, xv, pv), [[2.0, -1.0], [0.0, 0.0]])
    lie_d = lie_derivatives(sys, 2)
    assert len(lie_d.lf) == 3 and len(lie_d.lglf) == 2
    np.testing.assert_array_equal(_eval(lie_d.input_gain(0), sys, xv, pv), [[2.0, -1.0],
                                                                            [0.0, 0.0]])
    np.testing.assert_array_equal(_eval(lie_d.input_gain(2), sys, xv, pv),
                                  _eval(lie_d.lglf[1], sys, xv, pv))
    # L_g h0 for y1 = x1 x2: [0, x2, x1] g = [x1, x2² - x1]
    np.testing.assert_allclose(_eval(lie_d.input_gain(1), sys, xv, pv)[1],
                               [-0.4, 0.7**2 + 0.4], rtol=1e-15)
    assert lie_derivatives(sys, 0).lglf == () and len(lie_derivatives(sys, 0).lf) == 1
    with pytest.raises(ParameterError) as e:
        lie_derivatives(sys, -1)
    assert _message(e) == "max_order = -1: allowed an integer >= 0"


def test_constructor_messages_name_the_field() -> None:
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u")
    none = ca.SX(0, 1)
    with pytest.raises(ParameterError) as e:
        ControlAffineSystem(x=ca.DM([1.0, 2.0]), u=u, p=none, f=x, g=ca.SX.zeros(2, 1), h=x[0])
    assert _message(e) == ("ControlAffineSystem.x: got DM of shape (2, 1); allowed: a column "
                           "of casadi.SX symbols")
    with pytest.raises(ParameterError) as e:
        ControlAffineSystem(x="x", u=u, p=none, f=x, g=ca.SX.zeros(2, 1), h=x[0])
    assert _message(e) == ("ControlAffineSystem.x: got str of shape ?; allowed: a column "
                           "of casadi.SX symbols")
    row = ca.SX.sym("r", 1, 2)
    with pytest.raises(ParameterError) as e:
        ControlAffineSystem(x=row, u=u, p=none, f=row.T, g=ca.SX.zeros(2, 1), h=row[0])
    assert _message(e) == ("ControlAffineSystem.x: got SX of shape (1, 2); allowed: a column "
                           "of casadi.SX symbols")
    for not_symbols in (2 * ca.SX.sym("s"), ca.vertcat(x[0], 2 * x[1])):
        with pytest.raises(ParameterError, match="ControlAffineSystem.x: got SX of shape"):
            ControlAffineSystem(x=not_symbols, u=u, p=none, f=not_symbols,
                                g=ca.SX.zeros(not_symbols.numel(), 1), h=not_symbols[0])
    with pytest.raises(ParameterError) as e:
        ControlAffineSystem(x=x, u=ca.SX(0, 1), p=none, f=x, g=ca.SX(2, 0), h=x[0])
    assert _message(e) == ("ControlAffineSystem: got n_x=2, n_u=0; allowed: at least one state "
                           "and one input")
    with pytest.raises(ParameterError) as e:
        ControlAffineSystem(x=x, u=u, p=none, f=x, g=ca.SX.zeros(3, 1), h=x[0])
    assert _message(e) == "ControlAffineSystem.g: got shape (3, 1); allowed: (2, 1)"
    with pytest.raises(ParameterError) as e:
        ControlAffineSystem(x=x, u=u, p=none, f=x, g=ca.SX.zeros(2, 1), h=ca.horzcat(x[0], x[1]))
    assert _message(e) == ("ControlAffineSystem.h: got shape (1, 2); allowed: (m, 1) with "
                           "m >= 1")
    with pytest.raises(ParameterError) as e:
        ControlAffineSystem(x=x, u=u, p=none, f=x, g=ca.SX.zeros(2, 1), h=ca.SX(0, 1))
    assert "(m, 1) with m >= 1" in _message(e)
    with pytest.raises(DesignError) as e:
        ControlAffineSystem(x=x, u=u, p=none, f=x, g=ca.vertcat(u, 1), h=x[0])
    assert _message(e) == ("ControlAffineSystem.g: depends on the input u; allowed: a "
                           "function of (x, p) only (use ControlAffineSystem.from_dynamics to "
                           "split F(x, u, p))")
    stray = ca.SX.sym("w")
    with pytest.raises(ParameterError) as e:
        ControlAffineSystem(x=x, u=u, p=none, f=x, g=ca.SX.zeros(2, 1), h=x[0] + stray)
    assert _message(e) == ("ControlAffineSystem.h: contains free symbols ['w']; allowed: only "
                           "symbols of x, u and p")
    with pytest.raises(ParameterError) as e:
        ControlAffineSystem(x=x, u=u, p=none, f=ca.MX.sym("m", 2), g=ca.SX.zeros(2, 1), h=x[0])
    assert _message(e) == ("ControlAffineSystem.f: got a casadi.MX expression; only casadi.SX "
                           "is allowed")
    with pytest.raises(ParameterError) as e:
        ControlAffineSystem(x=x, u=u, p=none, f="x", g=ca.SX.zeros(2, 1), h=x[0])
    assert _message(e) == "ControlAffineSystem.f: got str, which is not a casadi.SX expression"
    with pytest.raises(ParameterError) as e:
        ControlAffineSystem(x=x, u=u, p=none, f=x, g=ca.MX.sym("m", 2), h=x[0])
    assert _message(e) == ("ControlAffineSystem.g: got a casadi.MX expression; only casadi.SX "
                           "is allowed")
    with pytest.raises(ParameterError) as e:
        ControlAffineSystem(x=x, u=u, p=none, f=x, g=ca.SX.zeros(2, 1), h="y")
    assert _message(e) == "ControlAffineSystem.h: got str, which is not a casadi.SX expression"
    # numbers are accepted and converted: f = [1, 2], g = [0, 3], h = [5] constant
    sys = ControlAffineSystem(x=x, u=u, p=none, f=[1.0, 2.0], g=[0.0, 3.0], h=[5.0])
    np.testing.assert_array_equal(_eval(sys.f, sys, [0.0, 0.0]).ravel(), [1.0, 2.0])
    np.testing.assert_array_equal(_eval(sys.g, sys, [0.0, 0.0]).ravel(), [0.0, 3.0])
    np.testing.assert_array_equal(_eval(sys.h, sys, [0.0, 0.0]).ravel(), [5.0])


def test_from_dynamics_messages() -> None:
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u")
    with pytest.raises(ParameterError) as e:
        ControlAffineSystem.from_dynamics(x, ca.SX(0, 1), ca.vertcat(x[1], x[0]), x[0])
    assert _message(e) == ("u: got shape (0, 1); allowed: a nonempty column of casadi.SX "
                           "symbols")
    with pytest.raises(ParameterError) as e:
        ControlAffineSystem.from_dynamics(x, u, ca.vertcat(x[1], x[0], u), x[0])
    assert _message(e) == "F: got shape (3, 1); allowed: (2, 1), one equation per state"
    with pytest.raises(ParameterError) as e:
        ControlAffineSystem.from_dynamics(ca.vertcat(x[0], 2 * x[1]), u, ca.vertcat(x[1], u), x[0])
    assert _message(e) == "F: got shape (2, 1); allowed: (2, 1), one equation per state"
    with pytest.raises(ParameterError) as e:
        ControlAffineSystem.from_dynamics(x, "u", ca.vertcat(x[1], x[0]), x[0])
    assert _message(e) == "u: got shape ?; allowed: a nonempty column of casadi.SX symbols"
    with pytest.raises(ParameterError) as e:
        ControlAffineSystem.from_dynamics(x, u, ca.MX.sym("F", 2), x[0])
    assert _message(e) == "F: got a casadi.MX expression; only casadi.SX is allowed"
    # two inputs: u = 0 substituted as a column of two
    u2 = ca.SX.sym("u", 2)
    sys = ControlAffineSystem.from_dynamics(x, u2, ca.vertcat(x[1] + u2[1], 3 * u2[0]), x[0])
    np.testing.assert_array_equal(_eval(sys.f, sys, [0.5, 0.25]).ravel(), [0.25, 0.0])
    np.testing.assert_array_equal(_eval(sys.g, sys, [0.5, 0.25]), [[0.0, 1.0], [3.0, 0.0]])


def test_affinity_check_reports_the_second_derivative_and_the_equation() -> None:
    # second equation 1.5 u1² + u0: d²/du² has the entry 3 (u1, u1); the first equation
    # u0 u1 exp(x0) exp(-x0) - u0 u1 is affine (its Hessian vanishes numerically only)
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 2)
    zero_hess = u[0] * u[1] * ca.exp(x[0]) * ca.exp(-x[0]) - u[0] * u[1]
    F = ca.vertcat(x[1] + zero_hess, 1.5 * u[1] ** 2 + u[0])
    with pytest.raises(DesignError) as e:
        ControlAffineSystem.from_dynamics(x, u, F, x[0])
    assert _message(e).startswith("state equation 1 (d/dt x_1) is not control-affine: its "
                                  "second derivative with respect to u reaches 3 at sampled "
                                  "points; allowed: an expression affine in u (expression: ")
    # structurally nonzero and affine: accepted, g as the split gives
    sys = ControlAffineSystem.from_dynamics(x, u, ca.vertcat(x[1] + zero_hess, u[0]), x[0])
    np.testing.assert_allclose(_eval(sys.g, sys, [0.2, 0.1]), [[0.0, 0.0], [1.0, 0.0]],
                               atol=1e-15)


def test_affinity_check_that_no_sample_can_confirm() -> None:
    # sqrt(-1 - x0²) is NaN everywhere: the Hessian 2 sqrt(...) of u² sqrt(...) is never finite
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u")
    F = ca.vertcat(x[1], u**2 * ca.sqrt(-1 - x[0] ** 2))
    with pytest.raises(DesignError) as e:
        ControlAffineSystem.from_dynamics(x, u, F, x[0], n_samples=7)
    assert _message(e).startswith(
        "state equation 1 (d/dt x_1): its second derivative with respect to u is structurally "
        "nonzero and not finite at any of the 7 sample points in [-1, 1], so control affinity "
        "cannot be confirmed; allowed: an expression affine in u (expression: ")
    assert _message(e).endswith(f"(expression: {F[1]})")
    with pytest.raises(DesignError, match="not finite at any of the 20 sample points"):
        ControlAffineSystem.from_dynamics(x, u, F, x[0])           # the default count
    with pytest.raises(DesignError, match="output 0: .* not finite at any of the 20 sample"):
        ControlAffineSystem(x=x, u=u, p=ca.SX(0, 1), f=x, g=ca.SX.zeros(2, 1),
                            h=x[0] + u**2 * ca.sqrt(-1 - x[1] ** 2))
    # finite on half of the box (x0 > 0): the finite samples decide, 2 sqrt(x0) > 1e-10
    F = ca.vertcat(x[1], u**2 * ca.sqrt(x[0]))
    with pytest.raises(DesignError, match="state equation 1 .* is not control-affine"):
        ControlAffineSystem.from_dynamics(x, u, F, x[0])
    # an output: labelled "output", without the state's name
    with pytest.raises(DesignError) as e:
        ControlAffineSystem.from_dynamics(x, u, ca.vertcat(x[1], u), ca.vertcat(x[0], 2 * u**2))
    assert _message(e) == ("output 1 is not control-affine: its second derivative with "
                           "respect to u reaches 4 at sampled points; allowed: an expression "
                           "affine in u (expression: (2.*sq(u)))")
    # a second derivative of exactly 1e-10 is not above the tolerance: accepted
    ControlAffineSystem.from_dynamics(x, u, ca.vertcat(x[1], 5e-11 * u**2), x[0])
    with pytest.raises(DesignError, match="reaches 2e-10"):
        ControlAffineSystem.from_dynamics(x, u, ca.vertcat(x[1], 1e-10 * u**2), x[0])


def _gated_hessian_outcomes(seed: int, n_samples: int, threshold: float) -> bool:
    """Whether the documented draw (``default_rng(seed)``, uniform on [-1, 1] over
    (x, u, p), columns in that order) has a sample with x0 > threshold."""
    pts = np.random.default_rng(seed).uniform(-1.0, 1.0, size=(n_samples, 2 + 1 + 1))
    return bool(np.any(pts[:, 0] > threshold))


def test_affinity_check_samples_the_documented_draw() -> None:
    # d²F/du² = 2 max(x0 - c, 0) p0²... nonzero only where x0 > c (p0 ≠ 0 almost surely):
    # the check refuses F exactly when one of the documented sample points has x0 > c
    x, u, p = ca.SX.sym("x", 2), ca.SX.sym("u"), ca.SX.sym("p")
    c = 0.8
    F = ca.vertcat(x[1], ca.fmax(x[0] - c, 0) * (1 + p**2) * u**2 + u)
    outcomes = set()
    for seed in range(12):
        want = _gated_hessian_outcomes(seed, 4, c)
        outcomes.add(want)
        assert _refused(x, u, F, p, seed) is want, seed
    assert outcomes == {True, False}
    # and the lower end of the box: nonzero only where x0 < -c
    outcomes = set()
    F = ca.vertcat(x[1], ca.fmax(-c - x[0], 0) * (1 + p**2) * u**2 + u)
    for seed in range(12):
        pts = np.random.default_rng(seed).uniform(-1.0, 1.0, size=(4, 4))
        want = bool(np.any(pts[:, 0] < -c))
        outcomes.add(want)
        assert _refused(x, u, F, p, seed) is want, seed
    assert outcomes == {True, False}
    # the defaults: seed 0, 20 samples; a threshold between the largest x0 of that draw
    # and of seed 1's (or of 21 samples) tells them apart
    top = {(s, n): np.random.default_rng(s).uniform(-1, 1, size=(n, 4))[:, 0].max()
           for s, n in ((0, 20), (1, 20), (0, 21))}
    for other in ((1, 20), (0, 21)):
        if top[other] == top[(0, 20)]:
            continue
        c = 0.5 * (top[other] + top[(0, 20)])
        F = ca.vertcat(x[1], ca.fmax(x[0] - c, 0) * (1 + p**2) * u**2 + u)
        want = bool(top[(0, 20)] > c)
        try:
            ControlAffineSystem.from_dynamics(x, u, F, x[0], p)
            refused = False
        except DesignError:
            refused = True
        assert refused is want, other
        # the output check of the constructor uses the same draw (x, u, p columns)
        h = x[0] + ca.fmax(x[0] - c, 0) * (1 + p**2) * u**2
        try:
            ControlAffineSystem(x=x, u=u, p=p, f=x, g=ca.SX.zeros(2, 1), h=h)
            refused = False
        except DesignError:
            refused = True
        assert refused is want, other


def test_long_expressions_are_shortened_to_sixty_characters() -> None:
    x = ca.SX.sym("x")
    long = sum((x ** (k + 2) for k in range(12)), ca.SX(0))
    text = lie._short(long)
    assert len(text) == 60 and text.endswith("...") and str(long).startswith(text[:-3])
    assert lie._short(x) == "x"
    assert lie._short(long, limit=10) == str(long)[:7] + "..."
    exact = "a" * 60
    assert lie._short(exact) == exact  # at the limit: kept whole


def test_lie_derivative_of_a_wrong_field_is_refused() -> None:
    x = ca.SX.sym("x", 2)
    with pytest.raises(ParameterError) as e:
        lie_derivative(x[0] * x[1], ca.vertcat(1, 2, 3), x)
    assert _message(e) == "vector_field: got 3 rows; allowed: n_x = 2"
    # a column field: the directional derivative (x1, x0) . (1, 2) at (0.5, 3)
    val = float(ca.Function("l", [x], [lie_derivative(x[0] * x[1], ca.vertcat(1, 2), x)])(
        [0.5, 3.0]))
    assert val == 3.0 + 2 * 0.5


# --------------------------------------------------------------------------------------------
# Sample points and relative degrees
# --------------------------------------------------------------------------------------------


def test_sample_points_messages_and_default_box() -> None:
    for bad in (0, True, 2.0, "3"):
        with pytest.raises(ParameterError) as e:
            sample_points(1, 1, bad)
        assert _message(e) == f"n_samples: got {bad!r}; allowed: an integer >= 1"
    xs, ps = sample_points(2, 1, 1)  # one sample is allowed
    assert xs.shape == (1, 2) and ps.shape == (1, 1)
    xs, ps = sample_points(2, 1, 4000, seed=5)
    pts = np.hstack([xs, ps])
    # uniform on [-1, 1]: every entry inside, both halves reached, mean 0 within 5 sigma
    assert np.all(pts >= -1.0) and np.all(pts <= 1.0)
    assert pts.min() < -0.99 and pts.max() > 0.99
    assert np.all(np.abs(pts.mean(axis=0)) < 5 * np.sqrt(1 / 3 / 4000))
    # the seed is numpy's default_rng(seed): the same draw by hand
    want = -1.0 + 2.0 * np.random.default_rng(5).random((4000, 3))
    np.testing.assert_array_equal(pts, want)
    with pytest.raises(ParameterError) as e:
        sample_points(2, 1, 3, sample_box=([0, 0, 0], [1, 1]))
    assert _message(e) == ("sample_box: got bounds of lengths 3 and 2; allowed: length "
                           "n_x + n_p = 3")
    with pytest.raises(ParameterError) as e:
        sample_points(1, 1, 3, sample_box=([0, 2], [1, 1]))
    assert _message(e) == ("sample_box: got lo=[0.0, 2.0], hi=[1.0, 1.0]; allowed: finite "
                           "bounds with lo <= hi")
    for box in (([0, np.nan], [1, 1]), ([0, 0], [1, np.inf])):
        with pytest.raises(ParameterError, match="finite bounds with lo <= hi"):
            sample_points(1, 1, 3, sample_box=box)
    for box in ((["a"], [1]), (1.0,), 3.0):
        with pytest.raises(ParameterError) as e:
            sample_points(1, 0, 3, sample_box=box)
        assert _message(e) == (f"sample_box: got {box!r}; allowed: a pair (lo, hi) of arrays of "
                               "length n_x + n_p = 1")
    # the default seed is 0; a given box maps the same draw
    np.testing.assert_array_equal(np.hstack(sample_points(1, 1, 5)),
                                  -1.0 + 2.0 * np.random.default_rng(0).random((5, 2)))
    lo, hi = np.array([0.5, -3.0]), np.array([2.5, -1.0])
    got = np.hstack(sample_points(1, 1, 5, seed=2, sample_box=(lo, hi)))
    np.testing.assert_array_equal(got, lo + (hi - lo) * np.random.default_rng(2).random((5, 2)))
    column = np.hstack(sample_points(1, 1, 5, seed=2, sample_box=(lo[:, None], hi[:, None])))
    np.testing.assert_array_equal(column, got)
    # a degenerate box (lo = hi) is allowed: every point is lo
    xs, ps = sample_points(1, 1, 3, sample_box=([0.5, -2.0], [0.5, -2.0]))
    np.testing.assert_array_equal(xs, 0.5)
    np.testing.assert_array_equal(ps, -2.0)


def _gated_system() -> ControlAffineSystem:
    """x0' = x1 + max(x0, 0) u, x1' = u, y = x0: L_g h = max(x0, 0), so ρ = 1 where x0 > 0
    is sampled and ρ = 2 on a box with x0 <= 0 (L_g L_f h = 1)."""
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u")
    return ControlAffineSystem.from_dynamics(x, u, ca.vertcat(x[1] + ca.fmax(x[0], 0) * u, u),
                                             x[0])


def test_relative_degree_follows_the_sample_box_seed_and_count() -> None:
    sys = _gated_system()
    assert relative_degrees(sys) == (1,)
    assert relative_degrees(sys, sample_box=([-2.0, -1.0], [-1.0, 1.0])) == (2,)
    # a box reaching x0 > 0 on a sixth of its width: of 3 samples, one falls there for
    # some seeds only
    box = ([-1.0, -1.0], [0.2, 1.0])
    degrees = set()
    for seed in range(40):
        xs, _ = sample_points(2, 0, 3, seed, box)
        want = 1 if np.any(xs[:, 0] > 1e-10) else 2
        assert relative_degrees(sys, n_samples=3, seed=seed, sample_box=box) == (want,), seed
        degrees.add(want)
    assert degrees == {1, 2}  # both cases were met


def test_zero_tolerance_is_inclusive_and_adjustable() -> None:
    # L_g h = 2^-20 exactly (about 9.5e-7, a constant): zero for zero_tol >= 2^-20
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u")
    gain = 2.0**-20
    sys = ControlAffineSystem(x=x, u=u, p=ca.SX(0, 1), f=ca.vertcat(x[1], 0),
                              g=ca.vertcat(gain, 1), h=x[0])
    assert relative_degrees(sys) == (1,)
    assert relative_degrees(sys, zero_tol=2 * gain) == (2,)
    assert relative_degrees(sys, zero_tol=gain) == (2,)  # "<= zero_tol" counts as zero
    assert relative_degrees(sys, zero_tol=gain * (1 - 1e-15)) == (1,)
    with pytest.raises(ParameterError) as e:
        relative_degrees(sys, zero_tol=-1.0)
    assert _message(e) == "zero_tol = -1.0: allowed a finite number >= 0"
    with pytest.raises(ParameterError) as e:
        relative_degrees(sys, max_degree=-1)
    assert _message(e) == "max_degree = -1: allowed an integer >= 0"
    assert relative_degrees(sys, max_degree=1) == (1,)
    # max_degree 0 is allowed: a feedthrough output
    feed = ControlAffineSystem(x=x, u=u, p=ca.SX(0, 1), f=x, g=ca.SX.zeros(2, 1), h=x[0] + u)
    assert relative_degrees(feed, max_degree=0) == (0,)


def test_relative_degree_default_seed_and_count() -> None:
    # gate at c: ρ = 1 iff a documented sample point has x0 > c
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u")
    top = {(s, n): sample_points(2, 0, n, s)[0][:, 0].max() for s, n in ((0, 20), (1, 20))}
    c = 0.5 * (top[(0, 20)] + top[(1, 20)])
    sys = ControlAffineSystem.from_dynamics(x, u, ca.vertcat(x[1] + ca.fmax(x[0] - c, 0) * u,
                                                             u), x[0])
    want = (1,) if top[(0, 20)] > c else (2,)
    assert relative_degrees(sys) == want
    assert relative_degrees(sys, seed=1) != want
    bad = ControlAffineSystem(x=x, u=u, p=ca.SX(0, 1), f=ca.vertcat(x[1], 0),
                              g=ca.vertcat(ca.sqrt(-1 - x[0] ** 2), 0), h=x[0])
    with pytest.raises(DesignError, match="not finite at any of the 20 sample points"):
        relative_degrees(bad)


def test_relative_degree_messages() -> None:
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u")
    # the input gain sqrt(-1 - x0²) is never finite
    sys = ControlAffineSystem(x=x, u=u, p=ca.SX(0, 1), f=ca.vertcat(x[1], 0),
                              g=ca.vertcat(ca.sqrt(-1 - x[0] ** 2), 0), h=x[0])
    with pytest.raises(DesignError) as e:
        relative_degrees(sys, n_samples=4)
    assert _message(e) == ("output 0 (h[0] = x_0): the input gain of order 1 is not finite at "
                           "any of the 4 sample points; allowed: a sample_box inside the "
                           "model's domain")
    # y0 = x0 (ρ 3), y1 = x1 (ρ 2) on the chain x0' = x1, x1' = x2, x2' = u: the default
    # max_degree is n_x = 3 (accepted); 2 is too small for y0 and the message says so
    x3 = ca.SX.sym("x", 3)
    chain = ControlAffineSystem.from_dynamics(x3, u, ca.vertcat(x3[1], x3[2], u),
                                              ca.vertcat(x3[0], x3[1]))
    assert relative_degrees(chain) == (3, 2)
    with pytest.raises(DesignError) as e:
        relative_degrees(chain, max_degree=2)
    assert _message(e) == ("output 0 (h[0] = x_0): relative degree undefined or larger than "
                           "max_degree=2 (the input does not appear in its derivatives of "
                           "order 0..2); allowed: a relative degree <= 2")
    # an output that never sees u, after one that does: the message names output 1
    never = ControlAffineSystem.from_dynamics(x3, u, ca.vertcat(x3[1], -x3[0], u),
                                              ca.vertcat(x3[2], x3[0]))
    with pytest.raises(DesignError) as e:
        relative_degrees(never)
    assert _message(e).startswith("output 1 (h[1] = x_0): relative degree undefined or larger "
                                  "than max_degree=3")


def test_relative_degrees_of_mixed_outputs() -> None:
    # two-input system: y0 has feedthrough (ρ 0); y1 = x1 x2 has L_g h = [x1, x2² - x1],
    # nonzero on the box: ρ 1
    sys = _two_input_system()
    assert relative_degrees(sys) == (0, 1)
    # degrees 0 and 3 in one system: the jtimes chain of the slower output is built on
    x3, u = ca.SX.sym("x", 3), ca.SX.sym("u")
    sys = ControlAffineSystem.from_dynamics(x3, u, ca.vertcat(x3[1], x3[2], x3[0] + u),
                                            ca.vertcat(x3[0] + u, x3[0], x3[1]))
    assert relative_degrees(sys) == (0, 3, 2)
    G = _eval(decoupling_matrix(sys, (0, 3, 2)), sys, [0.1, 0.2, 0.3])
    np.testing.assert_array_equal(G, [[1.0], [1.0], [1.0]])


# --------------------------------------------------------------------------------------------
# Decoupling matrix and its check
# --------------------------------------------------------------------------------------------


def test_degrees_argument_is_checked() -> None:
    sys = _two_input_system()
    for bad in ((0,), (0, -1), (0, 1.0), (0, True), (0, 1, 2)):
        with pytest.raises(ParameterError) as e:
            decoupling_matrix(sys, bad)
        assert _message(e) == f"degrees: got {tuple(bad)!r}; allowed: 2 integers >= 0"
    with pytest.raises(ParameterError) as e:
        taylor_prediction(sys, 3, 0)
    assert _message(e) == "degrees: got 3; allowed: a sequence of integers"
    assert lie._check_degrees(sys, np.array([0, 1])) == (0, 1)
    assert all(type(d) is int for d in lie._check_degrees(sys, np.array([0, 1])))


def test_check_decoupling_of_a_wide_matrix_with_an_exogenous_input() -> None:
    sys = _two_input_system()
    # G = [D_0; L_g h_1] = [[2, -1], [x1, x2² - x1]] at x = (0.3, -0.4, 0.7), p0 = 1.5
    chk = check_decoupling(sys, (0, 1), [0.3, -0.4, 0.7], [1.5])
    G = np.array([[2.0, -1.0], [-0.4, 0.7**2 + 0.4]])
    np.testing.assert_allclose(chk.G, G, rtol=1e-15)
    sv = np.linalg.svd(G, compute_uv=False)
    np.testing.assert_allclose(chk.singular_values, sv, rtol=1e-14)
    assert chk.rank == 2 and chk.condition_number == pytest.approx(sv[0] / sv[1], rel=1e-14)
    # one output of two inputs: k = min(m, n_u) = 1, the condition number is 1
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 2)
    wide = ControlAffineSystem.from_dynamics(x, u, ca.vertcat(x[1], 3 * u[0] + 4 * u[1]), x[0])
    chk = check_decoupling(wide, (2,), [0.0, 0.0])
    assert chk.G.shape == (1, 2) and chk.rank == 1 and chk.condition_number == 1.0
    np.testing.assert_allclose(chk.singular_values, [5.0], rtol=1e-15)
    # p depends on the operating point: G = [p0, ...] with p0 = 0 is singular
    with pytest.raises(DesignError) as e:
        check_decoupling(sys, (1, 1), [0.3, -0.4, 0.7], [0.0])
    assert "rank 1 < 2" in _message(e) and "condition number inf" in _message(e)
    assert _message(e).endswith("allowed: full rank min(m, n_u) = 2")
    assert check_decoupling(sys, (1, 1), [0.3, -0.4, 0.7], [2.0]).rank == 2


def test_check_decoupling_messages() -> None:
    sys = _two_input_system()
    with pytest.raises(ParameterError) as e:
        check_decoupling(sys, (0, 1), [0, 0])
    assert _message(e) == "x0: got [0.0, 0.0]; allowed: 3 finite values"
    with pytest.raises(ParameterError) as e:
        check_decoupling(sys, (0, 1), [0.0, np.nan, 0.0])
    assert _message(e) == "x0: got [0.0, nan, 0.0]; allowed: 3 finite values"
    with pytest.raises(ParameterError) as e:
        check_decoupling(sys, (0, 1), [0.0, 0.0, 0.0], [1, 2])
    assert _message(e) == "p0: got [1.0, 2.0]; allowed: 1 finite values"
    with pytest.raises(ParameterError) as e:
        check_decoupling(sys, (0, 1), [[0.0], [np.nan], [0.0]], [[np.inf]])
    assert _message(e) == "x0: got [0.0, nan, 0.0]; allowed: 3 finite values"
    with pytest.raises(ParameterError) as e:
        check_decoupling(sys, (0, 1), [[0.0], [1.0], [0.0]], [[np.inf]])
    assert _message(e) == "p0: got [inf]; allowed: 1 finite values"
    with pytest.raises(ParameterError) as e:
        check_decoupling(sys, (0, 1), [0.0, 0.0, 0.0], [np.inf])
    assert _message(e) == "p0: got [inf]; allowed: 1 finite values"
    # the default p0 is zero: G's L_g row of y0 = x0 is [p0, 0] -> singular at p0 = 0
    with pytest.raises(DesignError, match="singular, rank 1 < 2"):
        check_decoupling(sys, (1, 1), [0.3, -0.4, 0.7])
    # a gain 1/x0 at x0 = 0 is not finite
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u")
    sys1 = ControlAffineSystem(x=x, u=u, p=ca.SX(0, 1), f=ca.vertcat(x[1], 0),
                               g=ca.vertcat(1 / x[0], 0), h=x[0])
    with pytest.raises(DesignError) as e:
        check_decoupling(sys1, (1,), [0.0, 0.5])
    assert _message(e) == "decoupling matrix at x0=[0.0, 0.5]: not finite ([[inf]])"
    assert check_decoupling(sys1, (1,), [[0.25], [0.5]]).G.tolist() == [[4.0]]  # reshaped
    # G = 0: rank 0 and condition number inf (not 0/0)
    sys0 = ControlAffineSystem(x=x, u=u, p=ca.SX(0, 1), f=ca.vertcat(x[1], 0),
                               g=ca.vertcat(x[1], 0), h=x[0])
    with pytest.raises(DesignError) as e:
        check_decoupling(sys0, (1,), [0.3, 0.0])
    assert _message(e) == ("decoupling matrix G at x0=[0.3, 0.0]: singular, rank 0 < 1, "
                           "condition number inf; allowed: full rank min(m, n_u) = 1")


# --------------------------------------------------------------------------------------------
# Taylor prediction, dynamic extension
# --------------------------------------------------------------------------------------------


def test_taylor_prediction_of_two_inputs_and_a_feedthrough_output() -> None:
    # linear system, so the prediction is the Taylor polynomial of the exact output:
    # y0 = x0 + 2 u0 - u1 (ρ 0), y1 = x1 x2 (ρ 1) with p0 = 1.5
    sys = _two_input_system()
    tp = taylor_prediction(sys, (0, 1), 1)
    assert tp.degrees == (0, 1) and tp.control_order == 1
    assert [len(c) for c in tp.coefficients] == [2, 3]
    xv, pv = np.array([0.3, -0.4, 0.7]), [1.5]
    np.testing.assert_allclose(_eval(tp.decoupling, sys, xv, pv),
                               [[2.0, -1.0], [-0.4, 0.7**2 + 0.4]], rtol=1e-15)
    v = ca.SX.sym("v", 4)  # [u0, u1, u0', u1']
    tau = 0.3
    fun = ca.Function("p", [sys.x, sys.p, v], [tp.predict(tau, v)])
    vv = np.array([0.2, -0.5, 1.1, 0.4])
    got = np.asarray(fun(xv, pv, vv), dtype=float).ravel()
    x0, x1, x2 = xv
    u0, u1, du0, du1 = vv
    # y0: k = 0: x0 + 2u0 - u1; k = 1: L_f h0 + G0 u' = x1 + 2 du0 - du1
    y0 = (x0 + 2 * u0 - u1) + tau * (x1 + 2 * du0 - du1)
    # y1 = x1 x2: L_f h = x2 (-x0) + x1·0 = -x0 x2; L_f² h = -(x1 x2 + x0·0) = -x1 x2
    y1 = x1 * x2 + tau * (-x0 * x2 + x1 * u0 + (x2**2 - x1) * u1) \
        + tau**2 / 2 * (-x1 * x2 + x1 * du0 + (x2**2 - x1) * du1)
    np.testing.assert_allclose(got, [y0, y1], rtol=1e-14)
    with pytest.raises(ParameterError) as e:
        taylor_prediction(sys, (0, 1), -1)
    assert _message(e) == "control_order = -1: allowed an integer >= 0"


def test_taylor_prediction_uses_factorials() -> None:
    # y = x0 on x0' = x1, x1' = x2, x2' = 0 (r = 0, no input effect beyond ρ = 3 here):
    # coefficients x0, x1, x2, 0 -> y(τ) = x0 + τ x1 + τ²/2 x2 + τ³/6 u
    x, u = ca.SX.sym("x", 3), ca.SX.sym("u")
    sys = ControlAffineSystem.from_dynamics(x, u, ca.vertcat(x[1], x[2], u), x[0])
    tp = taylor_prediction(sys, (3,), 0)
    v = ca.SX.sym("v", 1)
    tau = 2.0
    got = float(ca.Function("p", [sys.x, v], [tp.predict(tau, v)])([1.0, 3.0, 5.0], [7.0]))
    assert got == 1.0 + tau * 3.0 + tau**2 / 2 * 5.0 + tau**3 / math.factorial(3) * 7.0


def test_dynamic_extension_names_and_matrices() -> None:
    sys = _two_input_system()
    ext = dynamic_extension(sys, name="held")
    assert [str(s) for s in ca.symvar(ext.x)][-2:] == ["held_0", "held_1"]
    assert str(ext.u[0]) == "held_rate_0" and ext.p is sys.p
    default = dynamic_extension(sys)
    assert str(default.x[3]) == "u_state_0" and str(default.u[1]) == "u_state_rate_1"
    xe, pv = [0.3, -0.4, 0.7, 0.2, -0.5], [1.5]
    # f_e = [f + g u_held; 0], g_e = [0; I], h with u -> u_held
    np.testing.assert_allclose(_eval(ext.f, ext, xe, pv).ravel(),
                               [-0.4 + 1.5 * 0.2, -0.3 + 0.7 * -0.5, 0.2 + 0.5, 0.0, 0.0],
                               rtol=1e-15)
    np.testing.assert_array_equal(_eval(ext.g, ext, xe, pv), np.vstack([np.zeros((3, 2)),
                                                                        np.eye(2)]))
    np.testing.assert_allclose(_eval(ext.h, ext, xe, pv).ravel(),
                               [0.3 + 2 * 0.2 + 0.5, -0.4 * 0.7], rtol=1e-15)
    with pytest.raises(ParameterError) as e:
        dynamic_extension(3.0)  # type: ignore[arg-type]
    assert _message(e) == "system: got float; allowed: ControlAffineSystem"


def test_extended_dynamics_names_and_refusals() -> None:
    x, u, p = ca.SX.sym("x", 2), ca.SX.sym("u", 2), ca.SX.sym("p", 2)
    plant = ca.Function("car", [x, u, p], [ca.vertcat(x[1] * p[0] + p[1], u[0] - x[0] * u[1])])
    ext = extended_dynamics(plant)
    assert ext.name() == "car_extended"
    assert ext.name_in() == ["x", "v", "p"] and ext.name_out() == ["xdot"]
    assert [ext.size1_in(i) for i in range(3)] == [4, 2, 2]
    got = np.asarray(ext([0.5, 2.0, 0.25, 3.0], [4.0, -1.0], [3.0, 0.5]), dtype=float).ravel()
    np.testing.assert_array_equal(got, [2.0 * 3.0 + 0.5, 0.25 - 0.5 * 3.0, 4.0, -1.0])
    two_out = ca.Function("t", [x, u, p], [x, u])
    for bad in (two_out, ca.Function("f", [x, u], [x]), "car"):
        with pytest.raises(ParameterError) as e:
            extended_dynamics(bad)  # type: ignore[arg-type]
        assert _message(e) == "dynamics: allowed: a casadi.Function (x, u, p) -> xdot"
