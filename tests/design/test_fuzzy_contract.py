"""Edges of the fuzzy and adaptive engine (ehas.design.fuzzy) that test_fuzzy.py does not
reach; added after mutation testing (docs/testing/mutation.md).

The composite law is checked on a scalar stand-in with ρ = 1 (ẏ = b u, one rule grid of two
sets), whose Lyapunov matrix is q/(2K) by hand and whose every figure follows from the
formulas of the module docstrings written out with numpy; the laws on points placed at and
around their switching conditions; the messages name the argument and its value."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from types import SimpleNamespace

import casadi as ca
import numpy as np
import pytest

from ehas.design.fuzzy import (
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


def _msg(e: pytest.ExceptionInfo) -> str:
    return str(e.value)


# --------------------------------------------------------------------------------------------
# The approximator
# --------------------------------------------------------------------------------------------


def test_evaluate_shapes_and_refusals() -> None:
    approx = FuzzyApproximator(FuzzySettings(input_ranges=((-1.0, 1.0),), n_sets=3))
    x = np.array([[-0.5], [0.25]])
    lam = approx.basis_values(x)
    w = np.array([1.0, 2.0, 4.0])
    # one point (1-D x): a scalar; several: a vector; two targets: a column each
    one = approx.evaluate(np.array([0.25]), w)
    assert np.shape(one) == () and one == pytest.approx(lam[1] @ w, rel=1e-15)
    np.testing.assert_allclose(approx.evaluate(x, w), lam @ w, rtol=1e-15)
    w2 = np.stack([w, -w], axis=1)
    two = approx.evaluate(np.array([0.25]), w2)
    assert two.shape == (2,)
    np.testing.assert_allclose(two, [lam[1] @ w, -(lam[1] @ w)], rtol=1e-15)
    assert approx.evaluate(x, w2).shape == (2, 2)
    for bad in (np.ones(4), np.ones((3, 1, 1))):
        with pytest.raises(ParameterError) as e:
            approx.evaluate(x, bad)
        assert _msg(e) == f"weights: shape {bad.shape}, expected (3,) or (3, k)"


def test_fit_reports_per_target_errors_on_the_check_set() -> None:
    # two targets: the constant 1 (exact: partition of unity) and x (not in the span)
    approx = FuzzyApproximator(FuzzySettings(input_ranges=((-1.0, 1.0),), n_sets=3))
    xs = np.linspace(-1.0, 1.0, 41)[:, None]
    ys = np.column_stack([np.ones(41), xs[:, 0]])
    chk = np.array([[-0.9], [0.1], [0.7], [0.35]])
    fit = approx.fit_least_squares(xs, ys, check_samples=chk,
                                   check_targets=np.column_stack([np.ones(4), chk[:, 0]]))
    lam = approx.basis_values(chk)
    res = np.column_stack([np.ones(4), chk[:, 0]]) - lam @ fit.weights
    np.testing.assert_allclose(fit.max_error, np.abs(res).max(axis=0), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(fit.rms_error, np.sqrt((res**2).mean(axis=0)), rtol=1e-12,
                               atol=1e-15)
    np.testing.assert_allclose(fit.weight_norm, np.linalg.norm(fit.weights, axis=0),
                               rtol=1e-15)
    assert fit.n_samples == 4 and fit.weights.shape == (3, 2)
    assert fit.max_error[0] < 1e-12 < fit.max_error[1]
    # without a check set: the fitting samples
    own = approx.fit_least_squares(xs, ys)
    assert own.n_samples == 41
    with pytest.raises(ParameterError) as e:
        approx.fit_least_squares(xs, ys[:40])
    assert _msg(e) == "targets: shape (40, 2), expected (41,) or (41, k)"
    with pytest.raises(ParameterError) as e:
        approx.fit_least_squares(xs, np.ones((41, 1, 1)))
    assert _msg(e) == "targets: shape (41, 1, 1), expected (41,) or (41, k)"
    bad = ys.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ParameterError) as e:
        approx.fit_least_squares(xs, bad)
    assert _msg(e) == "targets: contains a NaN or an infinite value"
    for kw in ({"check_samples": chk}, {"check_targets": ys[:4]}):
        with pytest.raises(ParameterError) as e:
            approx.fit_least_squares(xs, ys, **kw)
        assert _msg(e) == "check_samples/check_targets: give both or neither"
    for wrong in (np.ones((2, 2)), np.ones(4)):
        with pytest.raises(ParameterError) as e:
            approx.fit_least_squares(xs, ys, check_samples=chk, check_targets=wrong)
        assert _msg(e) == f"check_targets: shape {wrong.shape}, expected (4,)(2,)"


def test_basis_messages_and_a_width_per_input() -> None:
    x = ca.SX.sym("x", 2)
    with pytest.raises(ParameterError) as e:
        fls_basis(ca.SX(0, 1), [np.zeros(2)], [np.ones(2)])
    assert _msg(e) == "inputs: the FLS needs at least one input variable, got 0"
    with pytest.raises(ParameterError) as e:
        fls_basis(x, [np.array([0.0, 1.0]), np.array([0.0, 1.0, 2.0])],
                  [np.array([1.0, 1.0]), np.array([1.0, 1.0])])
    assert _msg(e) == "widths[1]: has 2 entries, centres[1] has 3"
    with pytest.raises(ParameterError) as e:
        fls_basis(x, [np.array([0.0, 1.0])] * 2, [np.array([1.0, 1.0]), np.array([0.5, 0.0])])
    assert _msg(e) == "widths[1] = array([0.5, 0. ]): every width must be > 0"
    # one width per input (a 1-D array): the same as that width repeated
    centres = [np.array([-1.0, 0.0, 2.0]), np.array([0.0, 1.0])]
    f1 = ca.Function("a", [x], [fls_basis(x, centres, np.array([0.5, 2.0]))])
    f2 = ca.Function("b", [x], [fls_basis(x, centres, [np.full(3, 0.5), np.full(2, 2.0)])])
    for pt in ([0.3, 0.2], [-2.0, 5.0]):
        np.testing.assert_array_equal(np.asarray(f1(pt)), np.asarray(f2(pt)))


def _textbook(z: float, centres: np.ndarray, widths: np.ndarray) -> np.ndarray:
    a = np.exp(-((z - centres) ** 2) / (2 * widths**2))
    return a / a.sum()


def test_inputs_a_few_widths_outside_the_range_are_not_clipped() -> None:
    # the clip lies CLAMP_SPANS (span + q) beyond the sets; a few widths outside, the basis
    # is the textbook one, on ranges not centred at 0, wide, and of two sets q = s apart
    x = ca.SX.sym("x")
    for (lo, hi), n, rule in (((-3.0, -1.0), 3, "crossing"), ((0.0, 1e6), 3, "crossing"),
                              ((0.0, 1.0), 2, "spacing")):
        s = FuzzySettings(input_ranges=((lo, hi),), n_sets=n, width_rule=rule)
        c, q = s.centres()[0], s.widths()[0]
        f = ca.Function("lam", [x], [fls_basis(x, [c], [q])])
        for z in (lo - 3 * q[0], hi + 2.5 * q[0], 0.5 * (lo + hi)):
            np.testing.assert_allclose(np.asarray(f(z)).ravel(), _textbook(z, c, q),
                                       rtol=1e-12, atol=1e-300)


def test_basis_values_of_a_batch_not_a_multiple_of_the_inputs() -> None:
    s = FuzzySettings(input_ranges=((-1.0, 1.0), (0.0, 2.0)), n_sets=(3, 2))
    approx = FuzzyApproximator(s)
    pts = np.array([[-0.5, 0.3], [0.2, 1.9], [0.9, 0.0], [-1.0, 1.0], [0.0, 0.5]])
    lam = approx.basis_values(pts)
    assert lam.shape == (5, 6)
    c, q = s.centres(), s.widths()
    for row, (z0, z1) in zip(lam, pts, strict=True):
        np.testing.assert_allclose(row, np.kron(_textbook(z0, c[0], q[0]),
                                                _textbook(z1, c[1], q[1])), rtol=1e-13)
    x2 = ca.SX.sym("x", 2)
    with pytest.raises(ParameterError) as e:
        fls_basis(x2, [np.zeros(2)], [np.ones(2), np.ones(2)])
    assert _msg(e) == "centres: has 1 rows, the FLS has 2 inputs"


def test_settings_centres_widths_and_rule_order() -> None:
    s = FuzzySettings(input_ranges=((0.0, 3.0), (-1.0, 1.0)), n_sets=(4, 2),
                      crossing_level=0.25)
    c = s.centres()
    np.testing.assert_array_equal(c[0], [0.0, 1.0, 2.0, 3.0])
    np.testing.assert_array_equal(c[1], [-1.0, 1.0])
    # crossing at c: exp(-(s/2)²/(2q²)) = c  ->  q = s / (2 sqrt(2 ln(1/c)))
    q = s.widths()
    for spacing, qj in ((1.0, q[0]), (2.0, q[1])):
        assert qj.shape == ((4,) if spacing == 1.0 else (2,))
        assert math.exp(-((spacing / 2) ** 2) / (2 * qj[0] ** 2)) == pytest.approx(0.25,
                                                                                   rel=1e-14)
    spacing = FuzzySettings(input_ranges=((0.0, 3.0), (-1.0, 1.0)), n_sets=(4, 2),
                            width_rule="spacing").widths()
    np.testing.assert_array_equal(spacing[0], np.ones(4))
    np.testing.assert_array_equal(spacing[1], [2.0, 2.0])
    approx = FuzzyApproximator(s)
    # rule r = (k1, k2) in row-major order, the last input fastest
    np.testing.assert_array_equal(approx.rule_centres(),
                                  [[0, -1], [0, 1], [1, -1], [1, 1], [2, -1], [2, 1], [3, -1],
                                   [3, 1]])


# --------------------------------------------------------------------------------------------
# The laws
# --------------------------------------------------------------------------------------------


def _fn(expr_builder, n: int):
    om = ca.SX.sym("om", n)
    lam = ca.SX.sym("lam", n)
    phi = ca.SX.sym("phi")
    return ca.Function("f", [om, lam, phi], [expr_builder(om, lam, phi)])


def test_weight_rate_projection_with_a_bound_of_two() -> None:
    s = FuzzySettings(input_ranges=((-1.0, 1.0),), n_sets=2, weight_gain=3.0,
                      weight_bound=2.0)
    rate = _fn(lambda o, lam, p: weight_rate(o, lam, p, s), 2)
    lam = np.array([0.75, 0.25])

    def proj(omega: np.ndarray, phi: float) -> np.ndarray:
        y = 3.0 * lam * phi
        if omega @ omega >= 4.0 and omega @ y > 0:
            return y - omega * (omega @ y) / (omega @ omega)
        return y

    for omega, phi in (([2.0, 0.0], 1.0),      # on the sphere, outward
                       ([0.0, 2.0], 0.1),      # on the sphere, ωᵀy = 0.075: small, outward
                       ([3.0, 0.0], 1.0),      # outside, outward
                       ([0.0, 3.0], -0.2),     # outside, inward: unchanged
                       ([1.0, 1.0], 1.0)):     # inside: unchanged
        omega = np.array(omega)
        got = np.asarray(rate(omega, lam, phi)).ravel()
        np.testing.assert_allclose(got, proj(omega, phi), rtol=1e-14, atol=1e-15)
    # on the sphere the projected rate is tangential
    got = np.asarray(rate(np.array([2.0, 0.0]), lam, 1.0)).ravel()
    np.testing.assert_allclose(got, [0.0, 0.75], atol=1e-15)


def test_weight_laws_in_sigma_mode() -> None:
    s = FuzzySettings(input_ranges=((-1.0, 1.0),), n_sets=2, weight_gain=3.0,
                      weight_bound=2.0, weight_mode="sigma", weight_sigma=0.5)
    rate = _fn(lambda o, lam, p: weight_rate(o, lam, p, s), 2)
    step = _fn(lambda o, lam, p: weight_update(o, lam, p, s, 0.01), 2)
    omega, lam, phi = np.array([4.0, -1.0]), np.array([0.75, 0.25]), 2.0
    want = 3.0 * (lam * phi - 0.5 * omega)     # no projection: outside the ball too
    np.testing.assert_allclose(np.asarray(rate(omega, lam, phi)).ravel(), want, rtol=1e-15)
    np.testing.assert_allclose(np.asarray(step(omega, lam, phi)).ravel(),
                               omega + 0.01 * want, rtol=1e-15)


def test_robust_gain_rate_at_its_bounds() -> None:
    s = FuzzySettings(input_ranges=((-1.0, 1.0),), alpha_gain=200.0, alpha_bound=3.0,
                      alpha_sigma=0.2)
    a, ph = ca.SX.sym("a"), ca.SX.sym("phi")
    rate = ca.Function("r", [a, ph], [alpha_rate(a, ph, s)])

    def raw(alpha: float, phi: float) -> float:
        return 200.0 * (abs(phi) - 0.2 * alpha)

    # inside: the raw law (σ_α α̂, not σ_α/α̂)
    for alpha, phi in ((2.0, 0.5), (1.0, 0.1), (2.5, -1.0)):
        assert float(rate(alpha, phi)) == pytest.approx(raw(alpha, phi), rel=1e-14)
    assert raw(1.0, 0.1) < 0            # a negative rate inside the interval is kept
    # at the upper bound: an outward rate, however small, is stopped; an inward one kept
    assert float(rate(3.0, 0.601)) == 0.0 and raw(3.0, 0.601) > 0
    assert float(rate(3.0, 0.5)) == pytest.approx(raw(3.0, 0.5), rel=1e-14)
    # at zero the law with σ_α >= 0 never points below zero: the rate is |φ| γ
    assert float(rate(0.0, 0.001)) == pytest.approx(0.2, rel=1e-12)


def test_messages_of_the_step_arguments() -> None:
    s = FuzzySettings(input_ranges=((-1.0, 1.0),))
    a, ph = ca.SX.sym("a"), ca.SX.sym("phi")
    with pytest.raises(ParameterError) as e:
        robust_term(a, ph, 0.0)
    assert _msg(e) == "eta = 0.0: allowed a finite number > 0"
    with pytest.raises(ParameterError) as e:
        alpha_update(a, ph, s, -1e-3)
    assert _msg(e) == "dt = -0.001: allowed a finite number > 0"
    om = ca.SX.sym("om", 3)
    with pytest.raises(ParameterError) as e:
        radial_projection(om, 0.0)
    assert _msg(e) == "weight_bound = 0.0: allowed a finite number > 0"
    with pytest.raises(ParameterError) as e:
        weight_update(om, om, ph, s, 0.0)
    assert _msg(e) == "dt = 0.0: allowed a finite number > 0"


def test_lyapunov_matrix_messages() -> None:
    a = np.array([[0.0, 1.0], [-2.0, -3.0]])
    with pytest.raises(ParameterError) as e:
        lyapunov_matrix(a, np.eye(3))
    assert _msg(e) == "Q0: shape (3, 3), expected finite (2, 2)"
    with pytest.raises(ParameterError) as e:
        lyapunov_matrix(a, np.array([[1.0, np.inf], [0.0, 1.0]]))
    assert _msg(e) == "Q0: shape (2, 2), expected finite (2, 2)"
    with pytest.raises(ParameterError) as e:
        lyapunov_matrix(a, np.array([[1.0, 0.1], [0.0, 1.0]]))
    assert _msg(e) == "Q0: must be symmetric"
    # absolute tolerance 1e-12 · max(1, max|Q0|), no relative one: 1.5e-12 off at scale 1
    # and 1e-7 off on entries near 1 are refused
    for q in (np.array([[1.0, 1.5e-12], [0.0, 1.0]]), np.array([[2.0, 1.0 + 1e-7], [1.0, 3.0]])):
        with pytest.raises(ParameterError, match="Q0: must be symmetric"):
            lyapunov_matrix(a, q)
    # the symmetry tolerance is 1e-12 of the largest entry: 1e-3 off on entries of 1e10 pass
    big = np.array([[1e10, 1e-3], [0.0, 1e10]])
    P = lyapunov_matrix(a, big)
    assert np.abs(a.T @ P + P @ a + 0.5 * (big + big.T)).max() < 1e-3
    with pytest.raises(ParameterError) as e:
        lyapunov_matrix(a, np.diag([1.0, 0.0]))
    assert _msg(e) == "Q0: eigenvalues [0. 1.], must all be > 0"
    with pytest.raises(DesignError) as e:
        lyapunov_matrix(np.array([[0.0, 1.0], [0.0, -1.0]]), np.eye(2))  # roots 0, -1
    assert _msg(e) == ("error dynamics: roots [ 0. -1.] are not all in the open left half "
                       "plane; the Lyapunov equation has no positive definite solution")


# --------------------------------------------------------------------------------------------
# The composite law on a scalar stand-in: ẏ = B u, ρ = 1
# --------------------------------------------------------------------------------------------

B = 2.0
K = 4.0  # the nominal gain: ė = −K e


@dataclass(frozen=True, eq=False)
class ScalarLaw:
    """The RMPCLaw fields build_robust_law reads, for ẏ = B u: u = −(K e − ẇ)/B."""

    law: ca.Function
    law_unsaturated: ca.Function | None
    error_states: ca.Function
    pseudo_inverse: ca.Function
    gains: tuple
    relative_degrees: tuple
    n_outputs: int
    u_limits: tuple | None


def scalar_law(u_limits=None, *, unsaturated: bool = True) -> ScalarLaw:
    x, w, p = ca.SX.sym("x", 1), ca.SX.sym("w", 2), ca.SX.sym("p", 2)
    e = x - w[0]
    u = -(K * e - w[1]) / B
    sat = u if u_limits is None else ca.fmin(ca.fmax(u, u_limits[0][0]), u_limits[1][0])
    return ScalarLaw(
        law=ca.Function("law", [x, w, p], [sat]),
        law_unsaturated=ca.Function("unsat", [x, w, p], [u]) if unsaturated else None,
        error_states=ca.Function("err", [x, w, p], [e]),
        pseudo_inverse=ca.Function("pinv", [x, p], [ca.DM(1.0 / B) + 0 * p[1]]),
        gains=(np.array([K]),), relative_degrees=(1,), n_outputs=1, u_limits=u_limits)


def _settings(**kw) -> FuzzySettings:
    base = dict(input_ranges=((-1.0, 1.0),), n_sets=2, weight_gain=50.0, weight_bound=0.5,
                eta=0.1, alpha_gain=20.0, alpha_bound=2.0, alpha0=0.25, alpha_sigma=0.5)
    base.update(kw)
    return FuzzySettings(**base)


def _basis(z: float, s: FuzzySettings) -> np.ndarray:
    """The textbook normalised Gaussian memberships of one input."""
    c, q = s.centres()[0], s.widths()[0]
    a = np.exp(-((z - c) ** 2) / (2 * q**2))
    return a / a.sum()


def test_scalar_composite_law_by_hand() -> None:
    s = _settings()
    dt, q0 = 0.01, 3.0
    nominal = scalar_law()
    law = build_robust_law(nominal, s, dt=dt, Q0=q0)
    assert law.nominal is nominal
    P = q0 / (2 * K)                                   # −K P − P K = −q0
    assert len(law.P_matrices) == 1
    assert law.P_matrices[0].ravel().tolist() == pytest.approx([P], rel=1e-14)
    np.testing.assert_array_equal(law.Q0_matrices[0], [[q0]])
    assert law.n_rules == 2 and law.n_adaptive_states == 3
    np.testing.assert_array_equal(law.initial_state, [0.0, 0.0, 0.25])
    assert law.dt == dt and law.use_fls and law.use_robust and law.settings is s
    assert law.n_operations == law.step.n_instructions() > 0
    assert law.basis.name() == "fls_basis"
    assert law.basis.name_in() == ["x", "p"] and law.basis.name_out() == ["lambda"]
    assert law.phi.name() == "rmpc_phi" and law.phi.name_in() == ["x", "w", "p"]
    assert law.phi.name_out() == ["phi"]
    for xv, wv, state in ((0.3, (0.1, 0.5), (0.2, -0.1, 0.25)),
                          (-0.6, (0.2, -1.0), (0.45, 0.2, 1.9)),
                          (0.9, (-0.5, 0.0), (0.3, 0.4, 0.0))):
        e = xv - wv[0]
        phi = P * e
        assert float(law.phi([xv], list(wv), [0.0, 0.0])) == pytest.approx(phi, rel=1e-14)
        lam = _basis(xv, s)                            # default FLS input: the state
        np.testing.assert_allclose(np.asarray(law.basis([xv], [0.0, 0.0])).ravel(), lam,
                                   rtol=1e-14)
        om, al = np.array(state[:2]), state[2]
        nxt, u = law.step(list(state), [xv], list(wv), [0.0, 0.0])
        u_m = -(K * e - wv[1]) / B
        want_u = u_m - (om @ lam + al * math.tanh(al * phi / s.eta)) / B
        assert float(u) == pytest.approx(want_u, rel=1e-13, abs=1e-15)
        om_next = om + dt * s.weight_gain * lam * phi
        om_next *= s.weight_bound / max(np.linalg.norm(om_next), s.weight_bound)
        al_next = min(max(al + dt * s.alpha_gain * (abs(phi) - s.alpha_sigma * al), 0.0),
                      s.alpha_bound)
        np.testing.assert_allclose(np.asarray(nxt).ravel(), [*om_next, al_next], rtol=1e-13,
                                   atol=1e-15)


def test_scalar_law_with_one_term_and_fls_inputs() -> None:
    s = _settings()
    # the FLS alone, its input the road p (fls_inputs): no robust gain in the state
    fls = build_robust_law(scalar_law(), s, dt=0.01, use_robust=False,
                           fls_inputs=lambda x, p: p[1])
    assert fls.n_adaptive_states == 2 and fls.initial_state.tolist() == [0.0, 0.0]
    nxt, u = fls.step([0.2, -0.1], [0.3], [0.1, 0.5], [0.7, -0.4])
    lam = _basis(-0.4, s)
    P = 1.0 / (2 * K)                                  # the default Q0 is the identity
    phi = P * (0.3 - 0.1)
    assert float(u) == pytest.approx(-(K * 0.2 - 0.5) / B - np.array([0.2, -0.1]) @ lam / B,
                                     rel=1e-13)
    np.testing.assert_allclose(np.asarray(nxt).ravel(),
                               np.array([0.2, -0.1]) + 0.01 * s.weight_gain * lam * phi,
                               rtol=1e-13)
    # the robust term alone: no basis
    rob = build_robust_law(scalar_law(), s, dt=0.01, use_fls=False)
    assert rob.basis is None and rob.n_rules == 0 and rob.n_adaptive_states == 1
    assert rob.initial_state.tolist() == [0.25]
    _, u = rob.step([1.0], [0.3], [0.1, 0.5], [0.0, 0.0])
    assert float(u) == pytest.approx(-(K * 0.2 - 0.5) / B - math.tanh(phi / 0.1) / B,
                                     rel=1e-13)
    w_split, a_split = rob.split_state([1.5])
    assert w_split.shape == (0, 1) and a_split.tolist() == [1.5]


def test_saturation_of_the_sum_and_a_nominal_without_unsaturated_law() -> None:
    s = _settings()
    limits = (np.array([-0.1]), np.array([0.1]))
    law = build_robust_law(scalar_law(limits), s, dt=0.01)
    # the nominal alone is inside the limits (u_m = 0.05), the terms push it beyond
    _, u = law.step([0.5, 0.5, 2.0], [0.1], [0.1, 0.1], [0.0, 0.0])
    assert float(u) == -0.1
    # the nominal beyond its limit (u_m = 0.3), the terms bring the sum back inside: the
    # unsaturated nominal enters the sum (0.3 - 0.25 = 0.05), not its saturation (0.1)
    lam = _basis(0.1, s)
    for kw, state, corr in (({}, [0.5, 0.5, 0.0], 0.25), ({"use_robust": False}, [0.5, 0.5],
                                                            0.25)):
        one = build_robust_law(scalar_law(limits), s, dt=0.01, **kw)
        _, u = one.step(state, [0.1], [0.1, 0.6], [0.0, 0.0])
        assert np.array(state[:2]) @ lam / B == pytest.approx(corr, rel=1e-14)
        assert float(u) == pytest.approx(0.3 - corr, rel=1e-12)
    # one term alone is saturated too: the FLS pushes the sum to 0.3 + 0.25 beyond 0.1
    one = build_robust_law(scalar_law(limits), s, dt=0.01, use_robust=False)
    assert float(one.step([-0.5, -0.5], [0.1], [0.1, 0.6], [0.0, 0.0])[1]) == 0.1
    # equal limits are allowed: the command is that value
    fixed = build_robust_law(scalar_law((np.array([0.1]), np.array([0.1]))), s, dt=0.01)
    assert float(fixed.step([0.5, 0.5, 2.0], [0.3], [0.1, 0.1], [0.0, 0.0])[1]) == 0.1
    # a nominal without law_unsaturated: its saturated law is used (and saturated again)
    plain = build_robust_law(scalar_law(limits, unsaturated=False), s, dt=0.01)
    for state, x in (([0.5, 0.5, 2.0], 0.1), ([0.0, 0.0, 0.0], -0.3)):
        _, u1 = plain.step(state, [x], [0.1, 0.1], [0.0, 0.0])
        u_m = min(max(-(K * (x - 0.1) - 0.1) / B, -0.1), 0.1)
        phi = (x - 0.1) / (2 * K)
        lam = _basis(x, s)
        want = u_m - (np.array(state[:2]) @ lam + state[2] * math.tanh(state[2] * phi / 0.1)) / B
        assert float(u1) == pytest.approx(min(max(want, -0.1), 0.1), rel=1e-13, abs=1e-15)
    # a nominal object without the attribute at all (it is optional)
    fields = {k: v for k, v in vars(scalar_law(limits)).items() if k != "law_unsaturated"}
    bare = build_robust_law(SimpleNamespace(**fields), s, dt=0.01)
    _, u2 = bare.step([0.5, 0.5, 2.0], [0.1], [0.1, 0.1], [0.0, 0.0])
    assert float(u2) == -0.1
    # both terms off: the nominal law itself, unsaturated law unused
    off = build_robust_law(scalar_law(limits), s, dt=0.01, use_fls=False, use_robust=False)
    assert off.n_adaptive_states == 0 and off.basis is None
    _, u = off.step(np.zeros(0), [-2.0], [0.0, 0.0], [0.0, 0.0])
    assert float(u) == 0.1                       # the nominal's own saturation


def test_leakage_limits_of_the_euler_updates() -> None:
    law = scalar_law()
    # dt Γ σ exactly 1 is refused, 0.5 is accepted; the product, not Γ/σ
    with pytest.raises(ParameterError) as e:
        build_robust_law(law, _settings(weight_mode="sigma", weight_sigma=1.0,
                                        weight_gain=1000.0), dt=1e-3)
    assert _msg(e) == ("dt*weight_gain*weight_sigma = 1.0: must be < 1 for a stable Euler "
                       "leakage")
    build_robust_law(law, _settings(weight_mode="sigma", weight_sigma=0.25,
                                    weight_gain=2000.0), dt=1e-3)
    with pytest.raises(ParameterError, match="= 1.5: must be < 1"):
        build_robust_law(law, _settings(weight_mode="sigma", weight_sigma=1.5,
                                        weight_gain=1000.0), dt=1e-3)
    # projection mode ignores σ; sigma mode without the FLS has no weights to leak
    build_robust_law(law, _settings(weight_sigma=5.0, weight_gain=1000.0), dt=1e-3)
    build_robust_law(law, _settings(weight_mode="sigma", weight_sigma=5.0,
                                    weight_gain=1000.0), dt=1e-3, use_fls=False)
    with pytest.raises(ParameterError) as e:
        build_robust_law(law, _settings(alpha_sigma=1.0, alpha_gain=1000.0), dt=1e-3)
    assert _msg(e) == "dt*alpha_gain*alpha_sigma = 1.0: must be < 1 for a stable Euler leakage"
    with pytest.raises(ParameterError, match="= 1.5: must be < 1"):
        build_robust_law(law, _settings(alpha_sigma=1.5, alpha_gain=1000.0), dt=1e-3)
    build_robust_law(law, _settings(alpha_sigma=1.5, alpha_gain=1000.0), dt=1e-3,
                     use_robust=False)
    with pytest.raises(ParameterError) as e:
        build_robust_law(law, _settings(), dt=0.0)
    assert _msg(e) == "dt = 0.0: allowed a finite number > 0"


def test_composite_law_refusals() -> None:
    s = _settings()
    law = scalar_law()
    with pytest.raises(DesignError) as e:
        build_robust_law(replace(law, relative_degrees=(1, 1)), s, dt=0.01)
    assert _msg(e) == "relative_degrees = (1, 1): has 2 entries, n_outputs = 1"
    with pytest.raises(DesignError) as e:
        build_robust_law(replace(law, relative_degrees=(0,)), s, dt=0.01)
    assert _msg(e) == ("relative_degrees = (0,): the FLS and robust terms need rho_i >= 1 for "
                       "every output (an output with rho = 0 has no error dynamics to adapt on)")
    with pytest.raises(DesignError) as e:
        build_robust_law(replace(law, gains=(np.array([K]),) * 2), s, dt=0.01)
    assert _msg(e) == "gains: 2 rows, n_outputs = 1"
    with pytest.raises(DesignError) as e:
        build_robust_law(replace(law, gains=([4, 1],)), s, dt=0.01)
    assert _msg(e) == "gains[0] = [4. 1.]: has 2 entries, rho_0 = 1"
    with pytest.raises(DesignError) as e:
        build_robust_law(replace(law, gains=(np.array([-K]),)), s, dt=0.01)
    assert _msg(e).startswith("output 0: error dynamics: roots [4.")
    with pytest.raises(ParameterError) as e:
        build_robust_law(law, s, dt=0.01, Q0=[np.array([[-1.0]])])
    assert _msg(e) == "Q0[0]: Q0: eigenvalues [-1.], must all be > 0"
    x, w, p = ca.SX.sym("x", 1), ca.SX.sym("w", 2), ca.SX.sym("p", 2)
    two = ca.Function("err", [x, w, p], [ca.vertcat(x, x)])
    with pytest.raises(DesignError) as e:
        build_robust_law(replace(law, error_states=two), s, dt=0.01)
    assert _msg(e) == "error_states: returns 2 entries, sum of rho = 1"
    wide = ca.Function("pinv", [x, p], [ca.DM([[1.0, 2.0]])])
    with pytest.raises(DesignError) as e:
        build_robust_law(replace(law, pseudo_inverse=wide), s, dt=0.01)
    assert _msg(e) == "pseudo_inverse: shape (1, 2), expected (1, 1)"
    with pytest.raises(ParameterError) as e:
        build_robust_law(law, s, dt=0.01, fls_inputs=lambda x, p: ca.vertcat(x, p))
    assert _msg(e) == ("fls_inputs: gives 3 FLS inputs, settings.input_ranges has 1")
    for limits in ((np.array([0.2]), np.array([0.1])), (np.array([np.nan]), np.array([1.0])),
                   (np.array([-1.0, -1.0]), np.array([1.0, 1.0])),
                   (np.array([-1.0]), np.array([1.0, 1.0])),
                   (np.array([-1.0]), np.array([np.nan]))):
        with pytest.raises(DesignError) as e:
            build_robust_law(replace(law, u_limits=limits), s, dt=0.01)
        assert _msg(e).startswith("u_limits = ") and _msg(e).endswith(
            ": need n_u = 1 pairs lo <= hi, no NaN")
    # a gain row given as a column is flattened; Q0 as a number or a matrix
    ok = build_robust_law(replace(law, gains=(np.array([[K]]),)), s, dt=0.01, Q0=2.0)
    assert ok.P_matrices[0].ravel().tolist() == pytest.approx([2.0 / (2 * K)], rel=1e-14)
    ok = build_robust_law(law, s, dt=0.01, Q0=np.array([[5.0]]))
    assert ok.P_matrices[0].ravel().tolist() == pytest.approx([5.0 / (2 * K)], rel=1e-14)


def test_three_channels_each_with_its_own_error_slice_and_q0() -> None:
    # ẏ_i = b_i u_i, ρ = (1, 1, 1): φ_i = P_i e_i with P_i = q_i / (2 K_i), e_i = x_i - w_2i
    b, gains, q0 = np.array([2.0, 0.5, 4.0]), np.array([4.0, 1.0, 8.0]), [1.0, 3.0, 0.5]
    x, w, p = ca.SX.sym("x", 3), ca.SX.sym("w", 6), ca.SX.sym("p", 1)
    e = ca.vertcat(*[x[i] - w[2 * i] for i in range(3)])
    u = ca.vertcat(*[-(gains[i] * e[i] - w[2 * i + 1]) / b[i] for i in range(3)])
    law = ScalarLaw(law=ca.Function("law", [x, w, p], [u]), law_unsaturated=None,
                    error_states=ca.Function("err", [x, w, p], [e]),
                    pseudo_inverse=ca.Function("pinv", [x, p], [ca.DM(np.diag(1.0 / b))]),
                    gains=tuple(np.array([k]) for k in gains), relative_degrees=(1, 1, 1),
                    n_outputs=3, u_limits=None)
    rl = build_robust_law(law, _settings(input_ranges=((-1.0, 1.0),) * 3), dt=0.01,
                          use_fls=False, Q0=[np.array([[q]]) for q in q0])
    P = [q / (2 * k) for q, k in zip(q0, gains, strict=True)]
    for i in range(3):
        assert rl.P_matrices[i].item() == pytest.approx(P[i], rel=1e-14)
    xv, wv = [0.3, -0.2, 0.5], [0.1, 0.0, 0.4, 0.0, -0.5, 0.0]
    want = [P[i] * (xv[i] - wv[2 * i]) for i in range(3)]
    np.testing.assert_allclose(np.asarray(rl.phi(xv, wv, [0.0])).ravel(), want, rtol=1e-14)
