"""ehas.solvers.lmi on systems whose stability margin is known in closed form.

A = [[−σ, ω], [−ω, −σ]] is normal: AᵀP + PA + 2μP ≺ 0 holds with P = I exactly when μ < σ,
and no P can do better because A + μI has eigenvalues −σ + μ ± jω, Hurwitz only for μ < σ.
The margins tested sit 2 % inside and outside σ: far above the solver's accuracy (the
feasibility threshold t* < −1e-7 on the scaled problem) and close enough to show the bound
is tight.
"""

from __future__ import annotations

import numpy as np
import pytest

from ehas.errors import ParameterError
from ehas.solvers.lmi import common_lyapunov, parameter_dependent_lyapunov

SIGMA = 0.7


def _rotation(omega: float) -> np.ndarray:
    return np.array([[-SIGMA, omega], [-omega, -SIGMA]])


def test_common_lyapunov_margin_is_tight_at_the_known_decay_rate() -> None:
    pair = [_rotation(3.0), _rotation(-1.5)]  # share P = I, margin σ
    ok, P, info = common_lyapunov(pair, margin=0.98 * SIGMA)
    assert ok and info["n_vertices"] == 2
    for a in pair:  # the certificate, checked by eigenvalues here
        assert np.max(np.linalg.eigvalsh(a.T @ P + P @ a + 2 * 0.98 * SIGMA * P)) < 0
    assert np.min(np.linalg.eigvalsh(P)) > 0
    ok, P, _ = common_lyapunov(pair, margin=1.02 * SIGMA)
    assert not ok and P is None


def test_common_lyapunov_refuses_a_stable_pair_without_one() -> None:
    # Shorten & Narendra (IEEE TAC 1998): two Hurwitz 2×2 matrices share a quadratic
    # Lyapunov function iff A1 A2 and A1 A2⁻¹ have no negative real eigenvalue.
    a1 = np.array([[-0.1, 1.0], [-10.0, -0.1]])
    a2 = np.array([[-0.1, 10.0], [-1.0, -0.1]])
    lam = np.concatenate([np.linalg.eigvals(a1 @ a2), np.linalg.eigvals(a1 @ np.linalg.inv(a2))])
    assert np.any((np.abs(lam.imag) < 1e-12) & (lam.real < 0))
    assert not common_lyapunov([a1, a2])[0]
    assert common_lyapunov([a1])[0] and common_lyapunov([a2])[0]
    # Every convex combination is Hurwitz (trace −0.2, determinant > 0), so a
    # parameter-dependent P(σ) exists; check the one returned on a grid of σ.
    ok, parts, info = parameter_dependent_lyapunov([a1, a2])
    assert ok and info["n_params"] == 1 and len(parts) == 2
    for s in np.linspace(-1.0, 1.0, 21):
        a = 0.5 * (1 - s) * a1 + 0.5 * (1 + s) * a2
        p = parts[0] + s * parts[1]
        assert np.min(np.linalg.eigvalsh(p)) > 0
        assert np.max(np.linalg.eigvalsh(a.T @ p + p @ a)) < 0


def test_lmi_bad_input() -> None:
    with pytest.raises(ParameterError, match="A_list"):
        common_lyapunov([np.eye(2), np.eye(3)])
    with pytest.raises(ParameterError, match="margin"):
        common_lyapunov([-np.eye(2)], margin=-1.0)
    with pytest.raises(ParameterError, match="A_vertices"):
        parameter_dependent_lyapunov([-np.eye(2)] * 3)
