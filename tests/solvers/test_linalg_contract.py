"""ehas.solvers.linalg against closed forms and second methods (the ``linalg`` mutation
target): the argument checks word for word, the ZOH of several inputs, Van Loan's cost with a
cross term in closed form, the LQR gains with a cross term against the scalar Riccati
equations solved by hand and against value iteration, the Lyapunov solutions of a
non-symmetric matrix against the Kronecker form.

Tolerances: 1e-12 relative for closed forms in double precision (expm of a 2×2 or 3×3
matrix is accurate to a few ulps); 1e-10 for value iteration, which is run until its step is
below 1e-15 (a contraction: the error is below the step over one minus the rate); 1e-11 for
the Kronecker solve of a 9×9 (or 4×4) system with condition number below 1e2.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ehas.errors import DesignError, ParameterError
from ehas.solvers.linalg import (
    continuous_lyapunov,
    discrete_lyapunov,
    dlqr,
    lqr,
    van_loan,
    zoh,
)

A, B, DT = -3.0, 2.0, 0.05


@pytest.mark.parametrize("a,shape", [([[1.0, 2.0]], "(1, 2)"), ([1.0, 2.0], "(2,)"),
                                     ([[[1.0]]], "(1, 1, 1)"), ([[math.nan]], "(1, 1)"),
                                     ([[1.0, math.inf], [0.0, 1.0]], "(2, 2)")])
def test_a_state_matrix_that_is_not_finite_and_square_is_refused_word_for_word(a, shape) -> None:
    msg = f"A: got shape {shape}; allowed: a finite square matrix"
    for call in (lambda: zoh(a, [[1.0]], DT), lambda: van_loan(a, [[1.0]], 1, 1, None, DT),
                 lambda: continuous_lyapunov(a, [[1.0]]), lambda: discrete_lyapunov(a, [[1.0]])):
        with pytest.raises(ParameterError) as err:
            call()
        assert str(err.value) == msg


@pytest.mark.parametrize("b,shape", [([[1.0], [2.0]], "(2, 1)"), ([1.0], "(1,)"),
                                     ([[math.nan]], "(1, 1)"), ([[[1.0]]], "(1, 1, 1)")])
def test_an_input_matrix_of_the_wrong_rows_is_refused_word_for_word(b, shape) -> None:
    msg = f"B: got shape {shape}; allowed: a finite (1, m) matrix"
    for call in (lambda: zoh([[A]], b, DT), lambda: van_loan([[A]], b, [[1.0]], [[1.0]], None,
                                                             DT)):
        with pytest.raises(ParameterError) as err:
            call()
        assert str(err.value) == msg


@pytest.mark.parametrize("dt", [0.0, -0.1, math.inf, math.nan])
def test_a_sample_time_not_above_zero_is_refused_word_for_word(dt) -> None:
    for call in (lambda: zoh([[A]], [[B]], dt),
                 lambda: van_loan([[A]], [[B]], [[1.0]], [[1.0]], None, dt)):
        with pytest.raises(ParameterError) as err:
            call()
        assert str(err.value) == f"dt = {dt!r} s: allowed a finite number > 0 s"


def test_zoh_of_two_input_groups_is_each_group_s_closed_form() -> None:
    # ẋ = a x + b1 u1 + b2 u2 (n = 1, m = 2): B_d = (e^{a dt} − 1)/a · [b1, b2]
    ad, bd = zoh([[A]], [[B, -7.0]], DT)
    g = math.expm1(A * DT) / A
    assert ad.shape == (1, 1) and bd.shape == (1, 2)
    np.testing.assert_allclose(ad, [[math.exp(A * DT)]], rtol=1e-14, atol=0)
    np.testing.assert_allclose(bd, [[g * B, -7.0 * g]], rtol=1e-13, atol=0)
    # a 2-state, 1-input case (m < n): the oscillator ẍ = −ω² x + u at ω dt = 0.3
    w = 6.0
    ad, bd = zoh([[0.0, 1.0], [-w ** 2, 0.0]], [[0.0], [1.0]], DT)
    c, s = math.cos(w * DT), math.sin(w * DT)
    np.testing.assert_allclose(ad, [[c, s / w], [-w * s, c]], rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(bd, [[(1 - c) / w ** 2], [s / w]], rtol=1e-13, atol=0)
    # the results are arrays of their own (not views into one exponential)
    ad[0, 0] = 99.0
    assert bd[0, 0] == pytest.approx((1 - c) / w ** 2, rel=1e-13)


def test_van_loan_with_a_cross_term_is_the_closed_form() -> None:
    # x(t) = e^{at} x0 + c (e^{at} − 1) u with c = b/a; cost ∫ q x² + 2 s x u + r u² dt
    q, r, s, h = 4.0, 0.5, 0.7, DT
    ad, bd, qd, rd, sd = van_loan([[A]], [[B]], [[q]], [[r]], [[s]], h)
    e1 = math.expm1(A * h) / A
    e2 = math.expm1(2 * A * h) / (2 * A)
    c = B / A
    assert ad[0, 0] == pytest.approx(math.exp(A * h), rel=1e-13)
    assert bd[0, 0] == pytest.approx(B * e1, rel=1e-12)
    assert qd[0, 0] == pytest.approx(q * e2, rel=1e-12)
    assert sd[0, 0] == pytest.approx(q * c * (e2 - e1) + s * e1, rel=1e-12)
    assert rd[0, 0] == pytest.approx(r * h + q * c ** 2 * (e2 - 2 * e1 + h)
                                     + 2 * s * c * (e1 - h), rel=1e-12)


def test_van_loan_of_two_inputs_returns_the_blocks_of_their_sizes() -> None:
    # two inputs with B = [b, 0]: the second input does nothing, so its weight is r22 · h
    q, h = 4.0, DT
    r = np.array([[0.5, 0.1], [0.1, 2.0]])
    ad, bd, qd, rd, sd = van_loan([[A]], [[B, 0.0]], [[q]], r, None, h)
    assert (ad.shape, bd.shape, qd.shape, rd.shape, sd.shape) == ((1, 1), (1, 2), (1, 1),
                                                                  (2, 2), (1, 2))
    e1 = math.expm1(A * h) / A
    e2 = math.expm1(2 * A * h) / (2 * A)
    c = B / A
    assert rd[1, 1] == pytest.approx(2.0 * h, rel=1e-12)
    assert rd[0, 1] == pytest.approx(0.1 * h, rel=1e-12)
    assert rd[1, 0] == rd[0, 1]  # symmetrised
    assert sd[0, 1] == pytest.approx(0.0, abs=1e-17)
    assert sd[0, 0] == pytest.approx(q * c * (e2 - e1), rel=1e-12)
    np.testing.assert_allclose(bd, [[B * e1, 0.0]], rtol=1e-12, atol=1e-17)


def test_van_loan_refuses_weights_of_the_wrong_shape_word_for_word() -> None:
    with pytest.raises(ParameterError) as err:
        van_loan([[A]], [[B, 1.0]], [[1.0]], [[1.0]], None, DT)
    assert str(err.value) == ("Q, R, S: got shapes (1, 1), (1, 1), (1, 2); allowed: (1, 1), "
                              "(2, 2), (1, 2)")
    with pytest.raises(ParameterError) as err:
        van_loan([[A]], [[B]], np.eye(2), [[1.0]], [[0.0, 0.0]], DT)
    assert str(err.value) == ("Q, R, S: got shapes (2, 2), (1, 1), (1, 2); allowed: (1, 1), "
                              "(1, 1), (1, 1)")


def test_continuous_lqr_with_a_cross_term_solves_the_scalar_care_by_hand() -> None:
    # 2 a p − (b p + s)²/r + q = 0  <=>  b² p² + 2 (b s − a r) p + s² − q r = 0,
    # the stabilising root the larger one; K = (b p + s)/r
    a, b, q, r, s = 1.5, 2.0, 4.0, 0.5, 0.6
    k, p = lqr([[a]], [[b]], [[q]], [[r]], [[s]])
    half = b * s - a * r
    p_exact = (-half + math.sqrt(half ** 2 - b ** 2 * (s ** 2 - q * r))) / b ** 2
    assert p[0, 0] == pytest.approx(p_exact, rel=1e-12)
    assert k[0, 0] == pytest.approx((b * p_exact + s) / r, rel=1e-12)
    assert a - b * k[0, 0] < 0
    # S = None is S = 0
    k0, p0 = lqr([[a]], [[b]], [[q]], [[r]])
    p_exact = r * (a + math.sqrt(a ** 2 + b ** 2 * q / r)) / b ** 2
    assert p0[0, 0] == pytest.approx(p_exact, rel=1e-12)
    assert k0[0, 0] == pytest.approx(b * p_exact / r, rel=1e-12)


def _value_iteration(a, b, q, r, s) -> np.ndarray:
    """The DARE's P as the limit of the Riccati difference equation (a second method)."""
    p = np.array(q, dtype=float)
    for _ in range(100000):
        g = b.T @ p @ a + s.T
        nxt = a.T @ p @ a + q - g.T @ np.linalg.solve(r + b.T @ p @ b, g)
        if np.max(np.abs(nxt - p)) <= 1e-15 * np.max(np.abs(nxt)):
            return nxt
        p = nxt
    raise AssertionError("value iteration did not converge")


def test_discrete_lqr_with_a_cross_term_equals_value_iteration() -> None:
    a = np.array([[1.1, 0.3], [-0.2, 0.9]])
    b = np.array([[0.0], [0.5]])
    q = np.array([[2.0, 0.3], [0.3, 1.0]])
    r = np.array([[0.4]])
    s = np.array([[0.1], [-0.2]])
    k, p = dlqr(a, b, q, r, s)
    p_vi = _value_iteration(a, b, q, r, s)
    np.testing.assert_allclose(p, p_vi, rtol=1e-10, atol=0)
    k_vi = np.linalg.solve(r + b.T @ p_vi @ b, b.T @ p_vi @ a + s.T)
    np.testing.assert_allclose(k, k_vi, rtol=1e-10, atol=0)
    assert np.array_equal(p, p.T)
    assert np.max(np.abs(np.linalg.eigvals(a - b @ k))) < 1
    # S = None is S = 0
    k0, p0 = dlqr(a, b, q, r)
    np.testing.assert_allclose(p0, _value_iteration(a, b, q, r, np.zeros((2, 1))), rtol=1e-10,
                               atol=0)


def test_riccati_failures_are_design_errors_word_for_word() -> None:
    with pytest.raises(DesignError) as err:
        lqr([[1.0]], [[0.0]], [[1.0]], [[1.0]], name="my car")
    assert str(err.value) == ("my car: the Riccati equation has no stabilising solution "
                              "(Failed to find a finite solution.)")
    with pytest.raises(DesignError) as err:
        lqr([[1.0]], [[0.0]], [[1.0]], [[1.0]])
    assert str(err.value) == ("continuous LQR: the Riccati equation has no stabilising "
                              "solution (Failed to find a finite solution.)")
    with pytest.raises(DesignError) as err:
        dlqr([[2.0]], [[0.0]], [[1.0]], [[1.0]])
    assert str(err.value) == ("discrete LQR: the Riccati equation has no stabilising "
                              "solution (Failed to find a finite solution.)")
    # the DARE is solved (P = 0 with Q = 0) but its gain K = 0 leaves z = 1 on the circle
    with pytest.raises(DesignError) as err:
        dlqr([[1.0]], [[1.0]], [[0.0]], [[1.0]], name="edge")
    assert str(err.value) == ("edge: the Riccati equation has no stabilising solution "
                              "(closed-loop spectral radius 1, must be < 1)")


def _kron_lyapunov(a: np.ndarray, q: np.ndarray, discrete: bool) -> np.ndarray:
    """P of Aᵀ P + P A = −Q (or Aᵀ P A − P = −Q) by the Kronecker form, vec column-major."""
    n = a.shape[0]
    eye = np.eye(n)
    if discrete:
        m = np.kron(a.T, a.T) - np.eye(n * n)
    else:
        m = np.kron(eye, a.T) + np.kron(a.T, eye)
    return np.linalg.solve(m, -q.reshape(-1, order="F")).reshape(n, n, order="F")


def test_lyapunov_of_a_non_symmetric_matrix_equals_the_kronecker_form() -> None:
    a = np.array([[-1.0, 2.0, 0.0], [-0.5, -2.0, 1.0], [0.0, 0.3, -1.5]])
    q = np.array([[2.0, 0.5, 0.0], [0.5, 1.0, 0.2], [0.0, 0.2, 3.0]])
    p = continuous_lyapunov(a, q)
    np.testing.assert_allclose(p, _kron_lyapunov(a, q, False), rtol=1e-11, atol=1e-14)
    assert np.array_equal(p, p.T)
    phi = 0.4 * a
    pd = discrete_lyapunov(phi, q)
    np.testing.assert_allclose(pd, _kron_lyapunov(phi, q, True), rtol=1e-11, atol=1e-14)
    assert np.array_equal(pd, pd.T)
