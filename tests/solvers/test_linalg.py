"""ehas.solvers.linalg against closed forms and residuals.

Tolerances: 1e-12 relative for closed forms evaluated in double precision (expm of a 2×2 or
4×4 matrix is accurate to a few ulps; the closed forms themselves lose at most a few more);
Riccati and Lyapunov residuals relative to the size of the terms, 1e-9 (the Schur-based
solvers are backward stable; their residual grows with the condition number, which is
below 1e3 for these random systems).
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


def test_zoh_of_a_scalar_system_is_the_closed_form() -> None:
    ad, bd = zoh([[A]], [[B]], DT)
    assert ad[0, 0] == pytest.approx(math.exp(A * DT), rel=1e-14)
    assert bd[0, 0] == pytest.approx(math.expm1(A * DT) / A * B, rel=1e-13)


def test_zoh_of_the_double_integrator() -> None:
    ad, bd = zoh([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], DT)
    np.testing.assert_allclose(ad, [[1.0, DT], [0.0, 1.0]], rtol=0, atol=1e-15)
    np.testing.assert_allclose(bd, [[DT ** 2 / 2], [DT]], rtol=1e-13)


def test_zoh_refuses_bad_input() -> None:
    with pytest.raises(ParameterError, match="dt"):
        zoh([[A]], [[B]], 0.0)
    with pytest.raises(ParameterError, match="A"):
        zoh([[1.0, 2.0]], [[B]], DT)
    with pytest.raises(ParameterError, match="B"):
        zoh([[A]], [[B], [B]], DT)


def test_van_loan_scalar_cost_is_the_closed_form() -> None:
    # x(t) = e^{at} x0 + (e^{at} - 1) b/a u over one held sample; cost ∫ q x² + r u² dt.
    q, r, h = 4.0, 0.5, DT
    _, _, qd, rd, sd = van_loan([[A]], [[B]], [[q]], [[r]], None, h)
    e1 = math.expm1(A * h) / A                 # ∫ e^{at}
    e2 = math.expm1(2 * A * h) / (2 * A)       # ∫ e^{2at}
    c = B / A
    assert qd[0, 0] == pytest.approx(q * e2, rel=1e-12)
    assert sd[0, 0] == pytest.approx(q * c * (e2 - e1), rel=1e-12)
    assert rd[0, 0] == pytest.approx(r * h + q * c ** 2 * (e2 - 2 * e1 + h), rel=1e-12)


def _random_problem(seed: int) -> tuple[np.ndarray, ...]:
    """A random 4-state, 2-input system and a positive definite joint weight [Q S; Sᵀ R]."""
    rng = np.random.default_rng(seed)
    a, b = rng.standard_normal((4, 4)), rng.standard_normal((4, 2))
    m = rng.standard_normal((6, 6))
    w = m @ m.T + np.eye(6)
    return a, b, w[:4, :4], w[4:, 4:], w[:4, 4:]


def test_continuous_lqr_scalar_and_riccati_residual() -> None:
    q, r = 4.0, 0.5
    k, p = lqr([[A]], [[B]], [[q]], [[r]])
    p_exact = r * (A + math.sqrt(A ** 2 + B ** 2 * q / r)) / B ** 2
    assert p[0, 0] == pytest.approx(p_exact, rel=1e-12)
    assert k[0, 0] == pytest.approx(B * p_exact / r, rel=1e-12)
    a, b, qm, rm, sm = _random_problem(3)
    k, p = lqr(a, b, qm, rm, sm)
    res = a.T @ p + p @ a - (p @ b + sm) @ np.linalg.solve(rm, b.T @ p + sm.T) + qm
    assert np.max(np.abs(res)) <= 1e-9 * np.max(np.abs(a.T @ p))
    assert np.max(np.linalg.eigvals(a - b @ k).real) < 0


def test_discrete_lqr_scalar_and_riccati_residual() -> None:
    a, b, q, r = 1.2, 0.5, 1.0, 0.1  # open-loop unstable
    k, p = dlqr([[a]], [[b]], [[q]], [[r]])
    c1 = r - q * b ** 2 - a ** 2 * r
    p_exact = (-c1 + math.sqrt(c1 ** 2 + 4 * b ** 2 * q * r)) / (2 * b ** 2)
    assert p[0, 0] == pytest.approx(p_exact, rel=1e-12)
    assert k[0, 0] == pytest.approx(a * b * p_exact / (r + b ** 2 * p_exact), rel=1e-12)
    ad, bd, qm, rm, sm = _random_problem(4)
    k, p = dlqr(ad, bd, qm, rm, sm)
    g = bd.T @ p @ ad + sm.T
    res = ad.T @ p @ ad - p - g.T @ np.linalg.solve(rm + bd.T @ p @ bd, g) + qm
    assert np.max(np.abs(res)) <= 1e-9 * np.max(np.abs(ad.T @ p @ ad))
    assert np.max(np.abs(np.linalg.eigvals(ad - bd @ k))) < 1


def test_lqr_without_a_stabilising_solution_raises() -> None:
    unstable, no_input = np.eye(2), np.zeros((2, 1))
    with pytest.raises(DesignError, match="continuous LQR"):
        lqr(unstable, no_input, np.eye(2), np.eye(1))
    with pytest.raises(DesignError, match="mine: .*"):
        dlqr(2.0 * unstable, no_input, np.eye(2), np.eye(1), name="mine")


def test_lyapunov_equations_scalar_and_residual() -> None:
    assert continuous_lyapunov([[A]], [[2.0]])[0, 0] == pytest.approx(-2.0 / (2 * A), rel=1e-14)
    assert discrete_lyapunov([[0.6]], [[2.0]])[0, 0] == pytest.approx(2.0 / (1 - 0.36),
                                                                       rel=1e-14)
    rng = np.random.default_rng(5)
    a = rng.standard_normal((5, 5)) - 4.0 * np.eye(5)
    assert np.max(np.linalg.eigvals(a).real) < 0
    p = continuous_lyapunov(a, np.eye(5))
    assert np.max(np.abs(a.T @ p + p @ a + np.eye(5))) < 1e-12 * np.max(np.abs(a.T @ p)) * 10
    phi = 0.3 * a / np.max(np.abs(np.linalg.eigvals(a)))
    pd = discrete_lyapunov(phi, np.eye(5))
    assert np.max(np.abs(phi.T @ pd @ phi - pd + np.eye(5))) < 1e-12
    assert np.min(np.linalg.eigvalsh(p)) > 0 and np.min(np.linalg.eigvalsh(pd)) > 0
