"""ehas.solvers.lmi on families whose answer is known without an SDP.

- Badly scaled normal matrices D R D⁻¹, R = [[−σ, ω], [−ω, −σ]]: a common P = D⁻ᵀD⁻¹
  certifies every decay rate μ < σ and none above (A + μI has eigenvalues −σ + μ ± jω), so
  the balancing, the time scaling and the coordinates of the returned P must all be right
  for the answer at 0.98 σ and 1.02 σ, and for the certificate checked here by eigenvalues.
- The feasibility threshold t* < −1e-7 of the scaled problem: for a normal matrix with
  ‖A‖ = 1 the optimum is P = I, t* = −2ε exactly (ε the decay rate).
- Two stable matrices whose mid-point is unstable: [[−1, 0], [4, −1]] and [[−1, 4], [0, −1]]
  (eigenvalues −1, −1 each; the mean [[−1, 2], [2, −1]] has +1).  No Lyapunov function of any
  kind covers the segment, so only the multi-convexity constraints keep the
  parameter-dependent test from certifying its two vertices separately.
"""

from __future__ import annotations

import itertools
import math

import cvxpy as cp
import numpy as np
import pytest

from ehas.errors import ParameterError
from ehas.solvers import lmi
from ehas.solvers.lmi import common_lyapunov, parameter_dependent_lyapunov

SIGMA, OMEGA = 0.7, 3.0
D = np.diag([100.0, 0.01])


def _normal(sigma: float = SIGMA, omega: float = OMEGA) -> np.ndarray:
    return np.array([[-sigma, omega], [-omega, -sigma]])


def _scaled(omega: float) -> np.ndarray:
    return D @ _normal(omega=omega) @ np.linalg.inv(D)  # entries 3e4 and 3e-4


def _certifies(a: np.ndarray, p: np.ndarray, mu: float) -> bool:
    lhs = a.T @ p + p @ a + 2 * mu * p
    return bool(np.max(np.linalg.eigvalsh(0.5 * (lhs + lhs.T))) < 0
                and np.min(np.linalg.eigvalsh(0.5 * (p + p.T))) > 0)


def test_badly_scaled_pair_has_the_exact_decay_margin() -> None:
    pair = [_scaled(OMEGA), _scaled(-2.0)]
    ok, p, info = common_lyapunov(pair, margin=0.98 * SIGMA)
    assert ok and info["status"] == "optimal" and info["n_vertices"] == 2
    assert all(_certifies(a, p, 0.98 * SIGMA) for a in pair)
    # up to a positive factor the certificate is D^-T D^-1 = diag(1e-4, 1e4)
    ratio = p / p[0, 0]
    np.testing.assert_allclose(np.diag(ratio), [1.0, 1e8], rtol=0.02)
    assert abs(ratio[0, 1]) < 1e-3 * math.sqrt(ratio[1, 1])
    ok, p, _ = common_lyapunov(pair, margin=1.02 * SIGMA)
    assert not ok and p is None


def test_time_scale_is_the_largest_norm_of_the_balanced_matrices() -> None:
    ok, p, info = common_lyapunov([_normal(), _normal(omega=1.0)], margin=0.5)
    assert ok and info["solver"] == "CLARABEL"
    assert info["scale"] == pytest.approx(math.hypot(SIGMA, OMEGA), rel=1e-12)  # normal: |λ|
    ok, _, info = common_lyapunov([np.zeros((2, 2))])
    assert not ok and info["scale"] == 1.0  # no time scale to divide by


@pytest.mark.parametrize(("eps", "feasible"), [(3e-7, True), (1e-8, False)])
def test_feasibility_threshold_of_the_scaled_problem(eps: float, feasible: bool) -> None:
    c, s = math.sqrt(1 - eps ** 2), eps  # ‖A‖ = 1: the scaled problem is the matrix itself
    a = np.array([[-s, c], [-c, -s]])
    ok, _, info = common_lyapunov([a])
    # P = I is optimal; 5e-8: Clarabel's tolerances (~1e-8) with margin, still half the
    # distance of either case to the threshold 1e-7
    assert info["t_opt"] == pytest.approx(-2 * eps, abs=5e-8)
    assert ok is feasible


def test_a_solver_failure_is_a_status_not_a_verdict() -> None:
    class Failing:
        status = "never solved"

        def solve(self, solver: str) -> None:
            raise cp.error.SolverError(f"{solver} gave up")

    class Unset:
        value = None

    status, t_opt, ok = lmi._solve_min_t(Failing(), Unset(), "SCS")
    assert status == "solver error: SCS gave up" and math.isnan(t_opt) and ok is False


def test_scs_is_accepted_and_other_solvers_are_refused() -> None:
    ok, p, info = common_lyapunov([_normal()], margin=0.5, solver="SCS")
    assert ok and info["solver"] == "SCS" and _certifies(_normal(), p, 0.5)
    ok, parts, info = parameter_dependent_lyapunov([_normal(), _normal(omega=1.0)],
                                                   solver="SCS")
    assert ok and info["solver"] == "SCS"
    for solve in (lambda: common_lyapunov([_normal()], solver="MOSEK"),
                  lambda: parameter_dependent_lyapunov([_normal()] * 2, solver="MOSEK")):
        with pytest.raises(ParameterError,
                           match="solver: got 'MOSEK'; allowed: 'CLARABEL', 'SCS'"):
            solve()


@pytest.mark.parametrize("mats", [[], [np.eye(2), np.eye(3)], [np.ones((2, 3))],
                                  [np.ones(2)], [np.array([[0.0, np.nan], [0.0, -1.0]])],
                                  [-np.eye(2), np.ones((2, 3))]])
def test_common_lyapunov_refuses_matrices_that_are_not_one_square_size(mats) -> None:
    with pytest.raises(ParameterError, match=r"^A_list: got matrices of shapes .*allowed: one "
                                             "or more finite square matrices of one size"):
        common_lyapunov(mats)


def test_negative_margin_is_refused_with_its_unit() -> None:
    with pytest.raises(ParameterError,
                       match=r"^margin = -0.5 1/s: allowed a finite number >= 0 1/s$"):
        common_lyapunov([_normal()], margin=-0.5)
    assert common_lyapunov([_normal()], margin=0.0)[0]


@pytest.mark.parametrize("mats", [[-np.eye(2)], [-np.eye(2)] * 3, [-np.eye(2)] * 6,
                                  [-np.eye(2), -np.eye(3)], [np.ones((2, 3))] * 2,
                                  [np.ones(2)] * 2, [-np.eye(2), np.full((2, 2), np.inf)]])
def test_parameter_dependent_refuses_a_wrong_vertex_set(mats) -> None:
    with pytest.raises(ParameterError, match=r"^A_vertices: got matrices of shapes .*allowed: "
                                             r"2\^p \(p >= 1\) finite square matrices of "
                                             r"one size$"):
        parameter_dependent_lyapunov(mats)


A1 = np.array([[-1.0, 0.0], [4.0, -1.0]])
A2 = np.array([[-1.0, 4.0], [0.0, -1.0]])


def test_unstable_midpoint_is_refused_by_every_test() -> None:
    assert np.max(np.linalg.eigvals(0.5 * (A1 + A2)).real) == pytest.approx(1.0)
    assert common_lyapunov([A1])[0] and common_lyapunov([A2])[0]
    assert not common_lyapunov([A1, A2])[0]
    ok, parts, info = parameter_dependent_lyapunov([A1, A2])
    assert not ok and parts is None and info["n_params"] == 1


@pytest.mark.parametrize("axis", [0, 1])
def test_two_parameters_keep_the_multi_convexity_of_each(axis: int) -> None:
    # the family varies along one parameter only; the other is a dummy, in either position
    # of the vertex order itertools.product((-1, 1), repeat=2)
    order = list(itertools.product((-1, 1), repeat=2))
    bad = [A1 if sg[axis] < 0 else A2 for sg in order]
    ok, parts, info = parameter_dependent_lyapunov(bad)
    assert not ok and info["n_params"] == 2
    # the Shorten-Narendra pair: every convex combination is Hurwitz, no common P exists,
    # a parameter-dependent one does; it must hold on the whole square, not only at corners
    b1 = np.array([[-0.1, 1.0], [-10.0, -0.1]])
    b2 = np.array([[-0.1, 10.0], [-1.0, -0.1]])
    good = [b1 if sg[axis] < 0 else b2 for sg in order]
    assert not common_lyapunov(good)[0]
    ok, parts, info = parameter_dependent_lyapunov(good)
    assert ok and len(parts) == 3 and info["n_params"] == 2 and info["status"] == "optimal"
    grid = np.linspace(-1.0, 1.0, 9)
    for s0, s1 in itertools.product(grid, grid):
        s = (s0, s1)[axis]
        a = 0.5 * (1 - s) * b1 + 0.5 * (1 + s) * b2
        p = parts[0] + s0 * parts[1] + s1 * parts[2]
        assert _certifies(a, p, 0.0), (s0, s1)


def test_parameter_dependent_optimum_of_two_normal_vertices() -> None:
    # each vertex is normal with decay σ: P(σ) = I is optimal, t* = −2σ/ω with ω the largest
    # norm (the time scale); a parameter-dependent P cannot beat the best P of each vertex
    ok, parts, info = parameter_dependent_lyapunov([_normal(), _normal(omega=1.0)])
    assert ok
    assert info["t_opt"] == pytest.approx(-2 * SIGMA / math.hypot(SIGMA, OMEGA), rel=1e-6)
    assert info["scale"] == pytest.approx(math.hypot(SIGMA, OMEGA), rel=1e-12)
    for p in parts:
        np.testing.assert_allclose(p, p.T, atol=1e-9 * np.max(np.abs(parts[0])))


def test_three_parameters_take_eight_vertices() -> None:
    ok, parts, info = parameter_dependent_lyapunov([_normal(omega=w) for w in range(1, 9)])
    assert ok and info["n_params"] == 3 and len(parts) == 4


def _forced_feasible(monkeypatch) -> None:
    """Make the SDP's verdict "feasible" whatever t* is: only the eigenvalue test of the
    returned certificate in the original coordinates can then refuse it."""
    solve = lmi._solve_min_t

    def forced(prob, tv, solver):
        status, t_opt, _ = solve(prob, tv, solver)
        return status, t_opt, True

    monkeypatch.setattr(lmi, "_solve_min_t", forced)


def test_eigenvalue_test_refuses_a_certificate_that_does_not_hold(monkeypatch) -> None:
    _forced_feasible(monkeypatch)
    # decay 1.02 sigma asked of a matrix that decays at sigma: the SDP's best P leaves
    # A'P + PA + 2 mu P with eigenvalues 2 (mu - sigma) > 0 (in [0, 1): small, but >= 0)
    ok, p, info = common_lyapunov([_normal()], margin=1.02 * SIGMA)
    assert ok is False and p is None
    assert info["status"].startswith("optimal (rejected: max eig of a vertex inequality ")
    assert info["status"].endswith(" >= 0)")
    # A = 0: the inequality holds with equality only, max eig exactly 0: refused
    ok, p, info = common_lyapunov([np.zeros((2, 2))])
    assert ok is False and p is None and "rejected" in info["status"]
    ok, parts, info = parameter_dependent_lyapunov([A1, A2])
    assert ok is False and parts is None
    assert info["status"].startswith("optimal (rejected: max eig of a vertex inequality ")
    # A = 0 at both vertices: equality only, max eig exactly 0: refused
    assert parameter_dependent_lyapunov([np.zeros((2, 2))] * 2)[0] is False
    # every vertex is tested, not only the last: here the first (A = I) fails, -I holds
    assert parameter_dependent_lyapunov([np.eye(2), -np.eye(2)])[0] is False


def test_convexity_is_imposed_on_every_edge_of_the_square() -> None:
    # σ1 = -1: a constant stable edge; σ1 = +1: the edge from A1 to A2 whose mid-point is
    # unstable.  Only the σ2-convexity constraint on the σ1 = +1 edge refuses it.
    s = -np.eye(2)
    assert parameter_dependent_lyapunov([s, s, A1, A2])[0] is False
    assert parameter_dependent_lyapunov([s, A1, s, A2])[0] is False
