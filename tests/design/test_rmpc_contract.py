"""Edges of the Chen-gain numerics (ehas.design.rmpc) that test_rmpc.py does not reach;
added after mutation testing (docs/testing/mutation.md): the exact solver's pivoting,
the Hurwitz margin relative to the root scale, the cost matrix's absolute scale, and the
messages of bad arguments (they name the argument and its unit)."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest

from ehas.design import rmpc
from ehas.errors import ParameterError


def test_cost_matrix_entries_by_hand() -> None:
    # Π(a, b) = T^(a+b+1) / ((a+b+1) a! b!): Π(0,0) = T, Π(0,1) = T²/2, Π(1,1) = T³/3,
    # Π(2,3) = T⁶/(6·2·6)
    T = 0.7
    got = rmpc.cost_matrix([0, 1, 2, 3], T)
    assert got[0, 0] == pytest.approx(T, rel=1e-15)
    assert got[0, 1] == got[1, 0] == pytest.approx(T**2 / 2, rel=1e-15)
    assert got[1, 1] == pytest.approx(T**3 / 3, rel=1e-15)
    assert got[2, 3] == pytest.approx(T**6 / (6 * 2 * 6), rel=1e-15)
    assert rmpc._pi_exact(2, 3) == Fraction(1, 72)


def test_exact_solver_pivots_past_a_zero_and_eliminates_unit_entries() -> None:
    F = Fraction
    A = [[F(0), F(1), F(2)], [F(1), F(1), F(0)], [F(1), F(0), F(1)]]
    B = [[F(1)], [F(2)], [F(3)]]
    X = rmpc._solve_fraction(A, B)
    want = np.linalg.solve(np.array(A, float), np.array(B, float))
    np.testing.assert_allclose(np.array(X, float), want, rtol=1e-15)
    # and the result is exact: A X = B in rationals
    for i in range(3):
        assert sum(A[i][k] * X[k][0] for k in range(3)) == B[i][0]


def test_hurwitz_margin_is_relative_to_the_root_scale() -> None:
    # roots −ε and −1000: with ε = 1e-9 the slow root lies inside the documented margin
    # 1e-10 · max|root| = 1e-7, so the gains are reported not Hurwitz; ε = 1e-6 is outside
    for eps, hurwitz in ((1e-9, False), (1e-6, True)):
        K = [1000.0 * eps, 1000.0 + eps]  # s² + K1 s + K0 = (s + ε)(s + 1000)
        roots, ok = rmpc.error_dynamics_roots(K)
        assert ok is hurwitz, eps
        # the small root to 1e-3: numpy.roots loses ~eps·1000/ε of it to round-off
        np.testing.assert_allclose(np.sort(roots.real), [-1000.0, -eps], rtol=1e-3)
    roots, ok = rmpc.error_dynamics_roots([])
    assert roots.size == 0 and roots.dtype == complex and ok


def test_companion_matrix_of_a_row_given_as_2d() -> None:
    flat = rmpc.companion_matrix([2.0, 3.0])
    np.testing.assert_array_equal(rmpc.companion_matrix(np.array([[2.0, 3.0]])), flat)
    np.testing.assert_array_equal(rmpc.companion_matrix(np.array([[2.0], [3.0]])), flat)
    np.testing.assert_array_equal(flat, [[0.0, 1.0], [-2.0, -3.0]])


@pytest.mark.parametrize(("call", "text"), [
    (lambda: rmpc.chen_gains(2, 0, -1.0), "horizon = -1.0 s: allowed a finite number > 0 s"),
    (lambda: rmpc.cost_matrix([0, 1], 0.0), "horizon = 0.0 s: allowed a finite number > 0 s"),
    (lambda: rmpc.cost_matrix([0, -1], 1.0), "orders[k] = -1: allowed an integer >= 0"),
    (lambda: rmpc.chen_gains_exact(-1, 0), "rho = -1: allowed an integer >= 0"),
    (lambda: rmpc.chen_gains_exact(2, -1), "r = -1: allowed an integer >= 0"),
])
def test_bad_arguments_are_named_with_their_unit(call, text: str) -> None:
    with pytest.raises(ParameterError) as info:
        call()
    assert str(info.value) == text


def test_chen_gains_are_floats_of_the_exact_ones() -> None:
    K = rmpc.chen_gains(3, 1, 0.5)
    assert K.dtype == np.float64
    exact = rmpc.chen_gains_exact(3, 1)
    np.testing.assert_allclose(K, [float(c) / 0.5 ** (3 - k) for k, c in enumerate(exact)],
                               rtol=1e-15)
    assert math.isclose(float(exact[0]) / 0.5**3, K[0], rel_tol=1e-15)
