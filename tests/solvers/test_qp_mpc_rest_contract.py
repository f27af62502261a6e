"""Contract of the rest of ehas.solvers.qp_mpc (target ``qp-mpc-rest``): the input
helpers and their word-for-word messages, the ZOH against scipy's ``cont2discrete``, the
LQR against ``scipy.linalg.solve_discrete_are``, the stage weights against the expanded
cost, the held-road θ map, the soft rows the reduction keeps, the rollout against
``scipy.signal.dlsim`` and the violations computed by hand."""

from __future__ import annotations

import re

import numpy as np
import pytest
import scipy.linalg as sla
import scipy.signal as sig
from quarter_car import quarter_car

from ehas.errors import DesignError, ParameterError
from ehas.solvers.qp_mpc import (
    QPMPC,
    BackendStep,
    MPCConstraints,
    MPCSettings,
    MPCSolution,
    MPCWeights,
    _as_matrix,
    _as_vector,
    _check_finite,
    _check_psd,
    _frozen,
    _osqp_accepts,
    discrete_lqr,
    discretize_zoh,
    stage_weights,
)

# a small system with two road inputs and an input feedthrough into the soft limit
A2 = np.array([[0.0, 1.0], [-4.0, -0.4]])
B2 = np.array([[0.0], [1.0]])
E2 = np.array([[0.0, 0.0], [1.0, 0.5]])
CZ2, DZU2, DZQ2 = np.eye(2), np.zeros((2, 1)), np.zeros((2, 2))
W2 = MPCWeights(np.eye(2), np.array([[0.1]]))


def small(horizon: int = 5, stride: int = 1, d_cu=((0.2,),), preview: bool = False,
          nc2: bool = False) -> QPMPC:
    C_c = np.array([[1.0, 0.0], [0.0, 1.0]]) if nc2 else np.array([[1.0, 0.0]])
    d_cu = None if d_cu is None else np.array(d_cu * (2 if nc2 else 1))
    D_cq = np.array([[0.1, -0.3]] * (2 if nc2 else 1))
    cons = MPCConstraints(5.0, None, C_c, d_cu, D_cq, [0.5] * C_c.shape[0])
    st = MPCSettings(dt=0.05, horizon=horizon, constraint_stride=stride, preview=preview)
    return QPMPC(A2, B2, E2, CZ2, DZU2, DZQ2, W2, cons, st)


# ----------------------------------------------------------------------------- helpers
def test_as_matrix_converts_reshapes_and_names_every_refusal():
    np.testing.assert_array_equal(_as_matrix("M", 2.5, (1, 1)), [[2.5]])
    out = _as_matrix("M", [[1, 2], [3, 4]], (2, None))
    assert out.dtype == float and out.shape == (2, 2)
    with pytest.raises(ParameterError, match=re.escape(
            "M: expected a 2-D matrix, received shape ()")):
        _as_matrix("M", 2.5, (None, None))
    with pytest.raises(ParameterError, match=re.escape(
            "M: expected a 2-D matrix, received shape (3,)")):
        _as_matrix("M", [1.0, 2.0, 3.0], (None, None))
    with pytest.raises(ParameterError, match=re.escape(
            "M: received shape (2, 3), expected (3, None) (None = any)")):
        _as_matrix("M", np.ones((2, 3)), (3, None))
    with pytest.raises(ParameterError, match=re.escape(
            "M: received shape (2, 3), expected (None, 2) (None = any)")):
        _as_matrix("M", np.ones((2, 3)), (None, 2))
    with pytest.raises(ParameterError, match=re.escape(
            "M: contains NaN or inf; all entries must be finite")):
        _as_matrix("M", [[1.0, np.inf]], (1, 2))
    with pytest.raises(ParameterError, match=re.escape(
            "M: cannot convert 'ab' to a float matrix")):
        _as_matrix("M", "ab", (None, None))


def test_as_vector_broadcasts_a_scalar_and_names_every_refusal():
    np.testing.assert_array_equal(_as_vector("v", 3.0, 4), [3.0, 3.0, 3.0, 3.0])
    np.testing.assert_array_equal(_as_vector("v", 3.0), [3.0])
    np.testing.assert_array_equal(_as_vector("v", [1, 2]), [1.0, 2.0])
    assert _as_vector("v", [1, 2]).dtype == float and _as_vector("v", 1, 2).dtype == float
    assert np.isnan(_as_vector("v", [np.nan, 1.0], 2, finite=False)[0])
    with pytest.raises(ParameterError, match=re.escape(
            "v: received [nan  1.], all entries must be finite")):
        _as_vector("v", [np.nan, 1.0], 2)
    with pytest.raises(ParameterError, match=re.escape(
            "v: expected a 1-D vector, received shape (1, 2)")):
        _as_vector("v", [[1.0, 2.0]])
    with pytest.raises(ParameterError, match=re.escape("v: received length 2, expected 3")):
        _as_vector("v", [1.0, 2.0], 3)
    with pytest.raises(ParameterError, match=re.escape(
            "v: cannot convert 'ab' to a float vector")):
        _as_vector("v", "ab")
    _check_finite("v", np.array([1.0, -2.0]))
    with pytest.raises(ParameterError, match=re.escape(
            "v: received [ 1. inf], all entries must be finite")):
        _check_finite("v", np.array([1.0, np.inf]))


def test_check_psd_tolerances_at_their_edges():
    """Symmetry: |M − Mᵀ| ≤ 1e-12·max(1, max|M|) off a zero entry (rtol·0 adds nothing);
    PSD: λmin ≥ −1e-10·max(1, max|M|); PD: λmin > 0.  Each case sits 1.5x beyond or 0.5x
    inside its bound, on a matrix with max|M| < 1 (scale 1) and one with max|M| = 100."""
    _check_psd("M", np.array([[0.5, 0.5e-12], [0.0, 0.5]]), strict=False)
    with pytest.raises(ParameterError, match=re.escape("M: must be symmetric, received")):
        _check_psd("M", np.array([[0.5, 1.5e-12], [0.0, 0.5]]), strict=False)
    _check_psd("M", np.array([[100.0, 0.5e-10], [0.0, 100.0]]), strict=False)
    with pytest.raises(ParameterError, match="must be symmetric"):
        _check_psd("M", np.array([[100.0, 1.5e-10], [0.0, 100.0]]), strict=False)
    # relative symmetry: 1e-10 of the entry (0.5e-10 accepted, 1e-7 refused at 1)
    _check_psd("M", np.array([[1.0, 1.0 + 0.5e-10], [1.0, 3.0]]), strict=False)
    with pytest.raises(ParameterError, match="must be symmetric"):
        _check_psd("M", np.array([[1.0, 1.0 + 1e-7], [1.0, 3.0]]), strict=False)
    _check_psd("M", np.diag([0.5, -0.5e-10]), strict=False)
    _check_psd("M", np.diag([0.5, -1e-10]), strict=False)  # the bound itself is accepted
    with pytest.raises(ParameterError, match=re.escape(
            "M: must be positive semidefinite, received smallest eigenvalue -1.500e-10")):
        _check_psd("M", np.diag([0.5, -1.5e-10]), strict=False)
    _check_psd("M", np.diag([100.0, -0.5e-8]), strict=False)
    with pytest.raises(ParameterError, match="semidefinite"):
        _check_psd("M", np.diag([100.0, -1.5e-8]), strict=False)
    _check_psd("M", np.diag([1.0, 0.0]), strict=False)
    _check_psd("M", np.diag([2.0, 0.5]), strict=True)
    _check_psd("M", np.diag([2.0, 1e-300]), strict=True)
    with pytest.raises(ParameterError, match=re.escape(
            "M: must be positive definite, received smallest eigenvalue 0.000e+00")):
        _check_psd("M", np.diag([1.0, 0.0]), strict=True)
    with pytest.raises(ParameterError, match=re.escape(
            "M: must be square, received shape (2, 3)")):
        _check_psd("M", np.zeros((2, 3)), strict=False)
    _check_psd("M", np.zeros((0, 0)), strict=True)  # no eigenvalue: nothing to refuse


# ----------------------------------------------------------------------------- ZOH, LQR
def test_discretize_zoh_equals_scipy_cont2discrete_and_splits_b_from_e():
    rng = np.random.default_rng(7)
    A = rng.normal(size=(4, 4))
    B = rng.normal(size=(4, 2))
    E = rng.normal(size=(4, 3))
    dt = 0.03
    Ad, Bd, Ed = discretize_zoh(A, B, E, dt)
    # second method: scipy's ZOH of each input matrix separately; 1e-12: expm round-off
    Ad_ref, Bd_ref, *_ = sig.cont2discrete((A, B, np.eye(4), np.zeros((4, 2))), dt, "zoh")
    _, Ed_ref, *_ = sig.cont2discrete((A, E, np.eye(4), np.zeros((4, 3))), dt, "zoh")
    np.testing.assert_allclose(Ad, Ad_ref, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(Bd, Bd_ref, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(Ed, Ed_ref, rtol=1e-12, atol=1e-14)
    assert Bd.shape == (4, 2) and Ed.shape == (4, 3)
    Bd[0, 0] = 99.0  # the returned blocks are copies, not views of one array
    assert Ed[0, 0] == pytest.approx(Ed_ref[0, 0], rel=1e-12)
    with pytest.raises(ParameterError, match=re.escape(
            "B: received shape (3, 2), expected (4, None) (None = any)")):
        discretize_zoh(A, B[:3], E, dt)
    with pytest.raises(ParameterError, match=re.escape(
            "E: received shape (3, 3), expected (4, None) (None = any)")):
        discretize_zoh(A, B, E[:3], dt)
    with pytest.raises(ParameterError, match=re.escape(
            "A: expected a 2-D matrix, received shape (4,)")):
        discretize_zoh(A[0], B, E, dt)
    # a non-square A: B and E are checked against its rows, the square test comes after
    with pytest.raises(ParameterError, match=re.escape(
            "A: got shape (4, 3); allowed: a finite square matrix")):
        discretize_zoh(A[:, :3], B, E, dt)


def test_stage_weights_reproduce_the_expanded_stage_cost():
    rng = np.random.default_rng(3)
    C = rng.normal(size=(3, 4))
    D = rng.normal(size=(3, 2))
    M = rng.normal(size=(3, 3))
    Qz = M @ M.T + np.diag([1.0, 2.0, 0.5])
    R = np.diag([0.3, 0.7])
    Qx, Ru, S = stage_weights(C, D, Qz, R)
    for _ in range(3):
        x, u = rng.normal(size=4), rng.normal(size=2)
        z = C @ x + D @ u
        expected = z @ Qz @ z + u @ R @ u
        got = x @ Qx @ x + 2.0 * x @ S @ u + u @ Ru @ u
        assert got == pytest.approx(expected, rel=1e-12)  # round-off of a few products
    np.testing.assert_allclose(S, C.T @ Qz @ D, rtol=1e-13, atol=1e-13)
    # a non-symmetric Q_z: the quadratic forms use its symmetric part
    Qa = Qz + np.triu(np.ones((3, 3)), 1)
    Qx, Ru, S = stage_weights(C, D, Qa, R)
    Qs = 0.5 * (Qa + Qa.T)
    np.testing.assert_allclose(Qx, C.T @ Qs @ C, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(Ru, R + D.T @ Qs @ D, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(Qx, Qx.T)
    np.testing.assert_array_equal(Ru, Ru.T)


def test_discrete_lqr_equals_scipy_dare_with_cross_term():
    s = quarter_car()
    Ad, Bd, _ = discretize_zoh(s["A"], s["B"], s["E"], 0.005)
    Qx, Ru, S = stage_weights(s["C_z"], s["D_zu"], np.diag([1.0, 1.0e2, 1.0e4]),
                              np.array([[1.0e-7]]))
    K, P = discrete_lqr(Ad, Bd, Qx, Ru, S)
    P_ref = sla.solve_discrete_are(Ad, Bd, Qx, Ru, s=S)
    K_ref = np.linalg.solve(Ru + Bd.T @ P_ref @ Bd, Bd.T @ P_ref @ Ad + S.T)
    # 1e-8: the DARE solved twice by the same Schur method, conditioning of P
    np.testing.assert_allclose(P, P_ref, rtol=1e-8, atol=1e-8 * np.abs(P_ref).max())
    np.testing.assert_allclose(K, K_ref, rtol=1e-8, atol=1e-8 * np.abs(K_ref).max())
    K0, P0 = discrete_lqr(Ad, Bd, Qx, Ru)
    P0_ref = sla.solve_discrete_are(Ad, Bd, Qx, Ru)
    np.testing.assert_allclose(P0, P0_ref, rtol=1e-8, atol=1e-8 * np.abs(P0_ref).max())
    assert not np.allclose(K0, K, rtol=1e-3)  # the cross term matters here
    with pytest.raises(ParameterError, match=re.escape(
            "Bd: received shape (3, 1), expected (4, None) (None = any)")):
        discrete_lqr(Ad, Bd[:3], Qx, Ru, S)
    with pytest.raises(ParameterError, match=re.escape(
            "Qx: received shape (3, 3), expected (4, 4) (None = any)")):
        discrete_lqr(Ad, Bd, Qx[:3, :3], Ru, S)
    with pytest.raises(ParameterError, match=re.escape(
            "R: received shape (2, 2), expected (1, 1) (None = any)")):
        discrete_lqr(Ad, Bd, Qx, np.eye(2), S)
    with pytest.raises(ParameterError, match=re.escape(
            "S: received shape (3, 1), expected (4, 1) (None = any)")):
        discrete_lqr(Ad, Bd, Qx, Ru, S[:3])
    with pytest.raises(ParameterError, match=re.escape(
            "Ad: contains NaN or inf; all entries must be finite")):
        discrete_lqr(np.full((1, 1), np.nan), [[1.0]], [[1.0]], [[1.0]])
    # a non-square Ad is refused by its shape, before any Riccati solve
    with pytest.raises(ParameterError, match=re.escape(
            "Ad: received shape (4, 3), expected (4, 4) (None = any)")):
        discrete_lqr(Ad[:, :3], Bd, Qx, Ru, S)
    # an unstable mode the input cannot reach: no stabilising solution
    with pytest.raises(DesignError, match=r"^discrete_lqr: "):
        discrete_lqr([[2.0]], [[0.0]], [[1.0]], [[1.0]])


# ----------------------------------------------------------------------------- controller
def test_theta_reduction_repeats_the_held_road_and_is_identity_with_preview():
    m = small(horizon=3)
    x, q, u = np.array([1.0, 2.0]), np.array([3.0, 4.0]), np.array([5.0])
    R = m._theta_reduction().toarray()
    assert R.shape == (2 + 4 * 2 + 1, 2 + 2 + 1)
    np.testing.assert_array_equal(R @ np.concatenate([x, q, u]),
                                  np.concatenate([x, np.tile(q, 4), u]))
    p = small(horizon=3, preview=True)
    np.testing.assert_array_equal(p._theta_reduction().toarray(), np.eye(2 + 4 * 2 + 1))


@pytest.mark.parametrize(("horizon", "stride", "d_cu", "nc2", "steps"), [
    (5, 1, None, False, [1, 2, 3, 4, 5]),     # no feedthrough: k = 0 is fixed by x_0
    (5, 1, ((0.2,),), False, [0, 1, 2, 3, 4, 5]),
    (6, 4, None, False, [4, 6]),              # k = stride·j and k = N
    (6, 4, ((0.2,),), False, [0, 4, 6]),
    (6, 4, None, True, [4, 6]),               # two limits per step
    (6, 2, ((0.2,),), True, [0, 2, 4, 6]),
])
def test_reduction_keeps_the_soft_rows_the_inputs_move(horizon, stride, d_cu, nc2, steps):
    m = small(horizon=horizon, stride=stride, d_cu=d_cu, nc2=nc2)
    nc = 2 if nc2 else 1
    kept = len(steps) * nc
    expected = np.array([k * nc + i for k in steps for i in range(nc)])
    np.testing.assert_array_equal(m._soft_keep, expected)
    assert m.n_variables == horizon + kept          # U (nu = 1 per step) and the slacks
    assert m.n_constraints == horizon + 3 * kept    # bounds of U; soft rows, upper, lower
    d = m.qp_matrices()
    assert d.P.shape == (horizon + kept, horizon + kept)
    assert d.A.shape == (horizon + 3 * kept, horizon + kept)
    assert m.daqp_data().rate_rows == 0
    # the reduced QP is the full condensed one (the OSQP route's) with only the rows and
    # slacks of the dropped soft limits taken out, at a step where every vector is nonzero
    full = QPMPC(A2, B2, E2, CZ2, DZU2, DZQ2, W2, m.constraints,
                 MPCSettings(dt=0.05, horizon=horizon, solver="osqp", form="condensed"))
    x0, q0, up = [0.3, -0.7], [0.2, 0.5], [0.4]
    r, f = m.qp_matrices(x0, q0, u_prev=up), full.qp_matrices(x0, q0, u_prev=up)
    nS = (horizon + 1) * nc
    cols = np.concatenate([np.arange(horizon), horizon + expected])
    rows = np.concatenate([np.arange(horizon), horizon + expected, horizon + nS + expected,
                           horizon + 2 * nS + expected])
    np.testing.assert_array_equal(r.P.toarray(), f.P.toarray()[np.ix_(cols, cols)])
    np.testing.assert_array_equal(r.A.toarray(), f.A.toarray()[np.ix_(rows, cols)])
    np.testing.assert_array_equal(r.q, f.q[cols])
    np.testing.assert_array_equal(r.l, f.l[rows])
    np.testing.assert_array_equal(r.u, f.u[rows])


def test_reduced_qp_has_the_minimiser_of_the_full_qp_on_the_osqp_route():
    """The DAQP route solves the reduced QP; the OSQP route keeps every soft row.  Their
    first moves agree to OSQP's tolerance (1e-7 abs/rel, polished) scaled by u_max."""
    d_route = small(horizon=5)
    cons = d_route.constraints
    o_route = QPMPC(A2, B2, E2, CZ2, DZU2, DZQ2, W2, cons,
                    MPCSettings(dt=0.05, horizon=5, solver="osqp", time_budget=60.0,
                                eps_abs=1e-9, eps_rel=1e-9, polish=True, max_iter=200000))
    for x0 in ([0.6, 0.0], [0.3, -2.0], [-0.1, 0.5]):
        a = d_route.solve(np.array(x0), np.array([0.2, -0.1]))
        b = o_route.solve(np.array(x0), np.array([0.2, -0.1]))
        assert not a.used_fallback and not b.used_fallback
        np.testing.assert_allclose(a.u0, b.u0, atol=1e-5 * 5.0)


def test_rate_rows_are_counted_with_a_rate_limit():
    s = quarter_car()
    cons = MPCConstraints(3000.0, 500.0, s["C_c"], None, s["D_cq"], s["c_max"])
    m = QPMPC(s["A"], s["B"], s["E"], s["C_z"], s["D_zu"], s["D_zq"],
              MPCWeights(np.diag([1.0, 1.0e2, 1.0e4]), np.array([[1.0e-7]])), cons,
              MPCSettings(horizon=4))
    assert m.daqp_data().rate_rows == 4
    assert m.n_variables == 4 + 4 * 2              # k = 0 rows dropped (no feedthrough)
    assert m.n_constraints == 4 + 4 + 3 * 4 * 2


def test_rollout_equals_dlsim_and_violations_are_computed_by_hand():
    m = small(horizon=6)
    rng = np.random.default_rng(11)
    x0 = np.array([0.4, -0.3])
    U = rng.normal(size=(6, 1))
    Q = rng.normal(size=(7, 2))
    X = m._rollout(x0, U, Q)
    # second method: scipy's discrete simulation of [u, q] as one input
    _, _, x_ref = sig.dlsim((m.Ad, np.hstack([m.Bd, m.Ed]), np.eye(2), np.zeros((2, 3)),
                             m.settings.dt), np.hstack([U, Q[:6]]), x0=x0)
    x_next = m.Ad @ x_ref[-1] + m.Bd @ U[-1] + m.Ed @ Q[5]
    np.testing.assert_allclose(X, np.vstack([x_ref, x_next]), rtol=1e-12, atol=1e-14)
    V = m._violations(X, U, Q)
    Uext = np.vstack([U, [[0.0]]])
    c = X[:, 0] + 0.2 * Uext[:, 0] + 0.1 * Q[:, 0] - 0.3 * Q[:, 1]
    np.testing.assert_allclose(V[:, 0], np.maximum(np.abs(c) / 0.5 - 1.0, 0.0),
                               rtol=1e-12, atol=1e-15)
    assert V.shape == (7, 1) and (V > 0).any() and (V == 0).any()


def test_violations_without_soft_limits_are_an_empty_column_block():
    m = QPMPC(A2, B2, E2, CZ2, DZU2, DZQ2, W2, MPCConstraints(5.0),
              MPCSettings(dt=0.05, horizon=4))
    V = m._violations(np.ones((5, 2)), np.ones((4, 1)), np.ones((5, 2)))
    assert V.shape == (5, 0)


# ----------------------------------------------------------------------------- settings
def _refused(message: str, make_it) -> None:
    with pytest.raises(ParameterError, match="^" + re.escape(message) + "$"):
        make_it()


def test_weights_are_symmetrised_frozen_floats_and_refusals_name_the_field():
    w = MPCWeights([[2.0, 1.0], [1.0 + 1e-13, 3.0]], [[4]], slack_l1=5, slack_l2=0)
    np.testing.assert_array_equal(w.Q_z, w.Q_z.T)
    assert w.Q_z[0, 1] == pytest.approx(1.0 + 0.5e-13, rel=0, abs=1e-16)
    assert w.R.dtype == float and not w.R.flags.writeable and not w.Q_z.flags.writeable
    assert type(w.slack_l1) is float and type(w.slack_l2) is float
    assert (w.slack_l1, w.slack_l2) == (5.0, 0.0)
    _refused("MPCWeights.Q_z: must be symmetric, received [[0. 1.]\n [0. 0.]]",
             lambda: MPCWeights([[0.0, 1.0], [0.0, 0.0]], [[1.0]]))
    _refused("MPCWeights.Q_z: must be positive semidefinite, received smallest eigenvalue "
             "-1.000e+00", lambda: MPCWeights([[-1.0]], [[1.0]]))
    _refused("MPCWeights.R: must be positive definite, received smallest eigenvalue "
             "0.000e+00", lambda: MPCWeights([[1.0]], [[0.0]]))
    _refused("MPCWeights.R: expected a 2-D matrix, received shape (2,)",
             lambda: MPCWeights([[1.0]], [1.0, 2.0]))
    _refused("MPCWeights.Q_z: contains NaN or inf; all entries must be finite",
             lambda: MPCWeights([[np.nan]], [[1.0]]))
    _refused("MPCWeights.slack_l1 = 0: allowed a finite number > 0",
             lambda: MPCWeights([[1.0]], [[1.0]], slack_l1=0))
    _refused("MPCWeights.slack_l2 = -1: allowed a finite number >= 0",
             lambda: MPCWeights([[1.0]], [[1.0]], slack_l2=-1))
    MPCWeights(np.zeros((1, 1)), [[1e-9]])  # Q_z may be zero (PSD), R need only be > 0


def test_constraints_normalise_and_refuse_each_field_by_name():
    c = MPCConstraints(3, 2, [[1.0, 0.0]], [[0.5]], [[0.1, 0.2]], 0.4)
    np.testing.assert_array_equal(c.u_max, [3.0])
    np.testing.assert_array_equal(c.du_max, [2.0])
    np.testing.assert_array_equal(c.c_max, [0.4])
    for arr in (c.u_max, c.du_max, c.C_c, c.D_cu, c.D_cq, c.c_max):
        assert arr.dtype == float and not arr.flags.writeable
    c = MPCConstraints([1.0, 2.0], [1.0, 0.5], [[1.0], [2.0]], None, None, [1.0, 2.0])
    assert c.D_cu is None and c.D_cq is None
    np.testing.assert_array_equal(c.c_max, [1.0, 2.0])
    for bad in (0.0, -1.0, np.inf, [[1.0]], [1.0, 0.0]):
        _refused(f"MPCConstraints.u_max: received {bad}, allowed finite values > 0",
                 lambda bad=bad: MPCConstraints(bad))
    for bad in (0.0, -1.0, np.nan, [[1.0]], [1.0, 0.0]):
        _refused(f"MPCConstraints.du_max: received {bad}, allowed None or finite > 0",
                 lambda bad=bad: MPCConstraints(1.0, bad))
    for name, kw in (("D_cu", dict(D_cu=[[1.0]])), ("D_cq", dict(D_cq=[[1.0]])),
                     ("c_max", dict(c_max=1.0))):
        _refused(f"MPCConstraints.{name}: received a value without C_c; give C_c too",
                 lambda kw=kw: MPCConstraints(1.0, **kw))
    _refused("MPCConstraints.c_max: received None, required with C_c",
             lambda: MPCConstraints(1.0, None, [[1.0]]))
    _refused("MPCConstraints.c_max: received [0.5 0. ], allowed values > 0",
             lambda: MPCConstraints(1.0, None, [[1.0], [2.0]], c_max=[0.5, 0.0]))
    _refused("MPCConstraints.c_max: received length 1, expected 2",
             lambda: MPCConstraints(1.0, None, [[1.0], [2.0]], c_max=[0.5]))
    _refused("MPCConstraints.C_c: expected a 2-D matrix, received shape (2,)",
             lambda: MPCConstraints(1.0, None, [1.0, 2.0], c_max=1.0))
    _refused("MPCConstraints.D_cu: received shape (2, 1), expected (1, None) (None = any)",
             lambda: MPCConstraints(1.0, None, [[1.0]], [[1.0], [1.0]], c_max=1.0))
    _refused("MPCConstraints.D_cq: received shape (2, 1), expected (1, None) (None = any)",
             lambda: MPCConstraints(1.0, None, [[1.0]], None, [[1.0], [1.0]], c_max=1.0))


def test_settings_normalise_and_refuse_each_field_by_name():
    s = MPCSettings(dt=1, horizon=np.int64(7), max_iter=np.int32(9), constraint_stride=np.int8(2),
                    input_blocks=[np.int64(3), 4], time_budget=1)
    assert (type(s.dt), type(s.horizon), type(s.max_iter), type(s.constraint_stride),
            type(s.time_budget)) == (float, int, int, int, float)
    assert s.input_blocks == (3, 4) and all(type(b) is int for b in s.input_blocks)
    assert s.solve_budget == 1.0 and MPCSettings(dt=0.01).solve_budget == 0.005
    MPCSettings(horizon=1)
    MPCSettings(horizon=100)
    MPCSettings(eps_rel=0.0, solver="osqp", form="sparse")
    for bad in (0, 101, True, 2.0):
        _refused(f"MPCSettings.horizon: received {bad!r}, allowed integer in [1, 100]",
                 lambda bad=bad: MPCSettings(horizon=bad))
    _refused("MPCSettings.form: received 'dense', allowed ('sparse', 'condensed')",
             lambda: MPCSettings(form="dense"))
    _refused("MPCSettings.solver: received 'qp', allowed ('daqp', 'osqp')",
             lambda: MPCSettings(solver="qp"))
    for message, kw in (
            ("dt = 0 s: allowed a finite number > 0 s", dict(dt=0)),
            ("time_budget = 0 s: allowed a finite number > 0 s", dict(time_budget=0)),
            ("eps_abs = 0.0: allowed 0 < eps_abs < 1", dict(eps_abs=0.0)),
            ("eps_abs = 1.0: allowed 0 < eps_abs < 1", dict(eps_abs=1.0)),
            ("eps_rel = 1.0: allowed 0 <= eps_rel < 1", dict(eps_rel=1.0)),
            ("max_iter = 0: allowed an integer >= 1", dict(max_iter=0)),
            ("check_termination = 0: allowed an integer >= 1", dict(check_termination=0)),
            ("constraint_stride = 0: allowed an integer >= 1", dict(constraint_stride=0))):
        _refused("MPCSettings." + message, lambda kw=kw: MPCSettings(**kw))
    for name in ("warm_start", "polish", "preview"):
        _refused(f"MPCSettings.{name}: received 1, allowed True/False",
                 lambda name=name: MPCSettings(**{name: 1}))
    for bad in ((), (3, 2), (6, 0), (7, -1), (5, True), (5.0, 1)):
        _refused(f"MPCSettings.input_blocks: received {bad!r}, allowed None or integers >= 1 "
                 "summing to the horizon 6",
                 lambda bad=bad: MPCSettings(horizon=6, input_blocks=bad))
    _refused("MPCSettings.solver: received 'osqp' with input_blocks or constraint_stride; "
             "allowed: 'daqp' (the OSQP route keeps ehas 0.1's QP)",
             lambda: MPCSettings(solver="osqp", horizon=2, input_blocks=(1, 1)))
    _refused("MPCSettings.solver: received 'osqp' with input_blocks or constraint_stride; "
             "allowed: 'daqp' (the OSQP route keeps ehas 0.1's QP)",
             lambda: MPCSettings(solver="osqp", constraint_stride=2))


# ----------------------------------------------------------------------------- the rest
def test_osqp_accepts_what_its_data_check_accepts():
    q, lo, up = np.zeros(2), np.array([-1.0, 2.0]), np.array([1.0, 2.0])
    assert _osqp_accepts(q, lo, up)                          # lower = upper is allowed
    assert _osqp_accepts(q, np.full(2, -np.inf), np.full(2, np.inf))
    assert not _osqp_accepts(np.array([0.0, np.nan]), lo, up)
    assert not _osqp_accepts(np.array([np.inf, 0.0]), lo, up)
    assert not _osqp_accepts(q, np.array([-1.0, 2.5]), up)
    # both bounds below −1e30: OSQP clips the lower one up to −1e30, above the upper one
    assert not _osqp_accepts(q[:1], np.array([-1e40]), np.array([-1e35]))
    assert _osqp_accepts(q[:1], np.array([-1e40]), np.array([-1e30]))
    assert _osqp_accepts(q[:1], np.array([1e30]), np.array([1e40]))


def test_frozen_is_a_read_only_float_copy():
    src = np.array([1, 2])
    out = _frozen(src)
    assert out.dtype == float and not out.flags.writeable
    src[0] = 5
    assert out[0] == 1.0


def test_solution_built_by_hand_keeps_its_fields_and_refuses_missing_diagnostics():
    x = np.ones((3, 2))
    sol = MPCSolution(np.array([1.0]), np.array([[1.0], [2.0]]), x, 0.25, "solved", 7, 0.5,
                      True)
    assert sol.x_plan is x and sol.slack_max == 0.25 and sol.slack.shape == (0, 0)
    assert (sol.status, sol.iterations, sol.solve_time, sol.used_fallback) == (
        "solved", 7, 0.5, True)
    d = MPCSolution(sol.u0, sol.u_plan, x, 0.0)
    assert (d.status, d.iterations, d.solve_time, d.used_fallback) == ("", 0, 0.0, False)
    sl = np.zeros((3, 1))
    assert MPCSolution(sol.u0, sol.u_plan, x, 0.0, slack=sl).slack is sl
    for kw in (dict(slack_max=0.0), dict(x_plan=x)):
        with pytest.raises(ValueError, match=r"^MPCSolution: give x_plan and slack_max$"):
            MPCSolution(sol.u0, sol.u_plan, **kw)


def test_lazy_diagnostics_of_a_step_are_those_of_its_plan():
    m = small(horizon=6)
    x0, q0 = np.array([0.6, 1.0]), np.array([0.3, -0.2])
    sol = m.solve(x0, q0)
    assert sol.status == "solved" and sol.solve_time > 0.0
    Q = np.tile(q0, (7, 1))
    X = m._rollout(x0, sol.u_plan, Q)
    m.solve(np.zeros(2), np.zeros(2))          # a later step must not change this one's
    np.testing.assert_allclose(sol.x_plan, X, rtol=1e-9, atol=1e-12)
    V = m._violations(X, sol.u_plan, Q)
    np.testing.assert_allclose(sol.slack, V * m.c_max, rtol=1e-6, atol=1e-9)
    assert sol.slack_max == pytest.approx(float(V.max()), rel=1e-6, abs=1e-9)
    assert sol.x_plan is sol.x_plan             # computed once


class _Backend:
    """A step backend that replays given outcomes (the C route's protocol)."""

    name = "fake"

    def __init__(self, steps):
        self.steps, self.resets, self.calls = list(steps), 0, []

    def reset(self) -> None:
        self.resets += 1

    def step(self, x0, road, u_prev, injected):
        self.calls.append((np.array(x0), np.array(road), u_prev, injected))
        return self.steps.pop(0)


def test_an_attached_backend_gets_the_step_and_the_controller_keeps_the_counts():
    m = small(horizon=3)
    plan = np.array([[1.0], [2.0], [3.0]])
    steps = [BackendStep(plan[0], plan, "solved", 1, 4),
             BackendStep(plan[0] * 2, plan * 2, "solver exit flag", -4, 9),
             BackendStep(plan[0] * 3, plan * 3, "solver exit flag", -99, 2),
             BackendStep(plan[0], plan, "injected failure", 1, 3),
             BackendStep(plan[0], plan, "time budget exceeded", 1, 5),
             BackendStep(plan[0], plan, "injected failure", 1, 1),
             BackendStep(plan[0], plan, "time budget exceeded", 1, 6)]
    be = _Backend(steps)
    m.attach_step(be)
    assert m.runtime == "fake" and m.step_backend is be and be.resets == 1
    x0, q0 = np.array([0.1, 0.0]), np.array([0.0, 0.0])
    statuses = [m.solve(x0, q0).status for _ in range(3)]
    s4 = m.solve(x0, q0, fail_status="forced")
    s5 = m.solve(x0, q0, u_prev=np.array([0.5]))
    s6 = m.solve(x0, q0)
    s7 = m.solve(x0, q0)
    assert [s4.iterations, s5.iterations, s6.iterations, s7.iterations] == [3, 5, 1, 6]
    assert statuses == ["solved", "iteration limit reached", "daqp exit flag -99"]
    assert (s4.status, s5.status, s6.status) == ("forced", "time budget exceeded",
                                                 "injected failure")
    assert [c[3] for c in be.calls] == [False, False, False, True, False, False, False]
    assert be.calls[4][2] is not None and be.calls[0][2] is None
    assert m.fallback_count == 6 and m.iterations_max == 9
    assert m.fallback_reasons == {"iteration limit reached": 1, "daqp exit flag -99": 1,
                                  "forced": 1, "time budget exceeded": 2,
                                  "injected failure": 1}
    # θ's previous command defaults to the last move applied (the backend's u0)
    np.testing.assert_array_equal(m.theta(x0, q0)[0], [0.1, 0.0, 0.0, 0.0, 1.0])
    m.reset()
    assert be.resets == 2 and m.fallback_count == 0 and m.fallback_reasons == {}
    assert m.iterations_max == 0
    m.attach_step(None)
    assert m.runtime == "python" and m.step_backend is None
    assert m.solve(x0, q0).status == "solved"
    o = QPMPC(A2, B2, E2, CZ2, DZU2, DZQ2, W2, MPCConstraints(5.0),
              MPCSettings(dt=0.05, horizon=3, solver="osqp"))
    _refused("attach_step: received a step backend for solver='osqp'; allowed: the 'daqp' "
             "route", lambda: o.attach_step(be))
    o.attach_step(None)
    _refused("first_move_map: solver 'osqp'; allowed: 'daqp'", o.first_move_map)
    _refused("MPCSettings.solver: received 'osqp'; daqp_data needs the 'daqp' route",
             o.daqp_data)


def test_a_solved_backend_plan_has_the_states_of_its_moves_and_a_fallback_is_simulated():
    m = small(horizon=3)
    plan = np.array([[0.5], [-0.5], [0.25]])
    m.attach_step(_Backend([BackendStep(plan[0], plan, "solved", 1, 2),
                            BackendStep(plan[0], plan, "time budget exceeded", 1, 2)]))
    x0, q0 = np.array([0.2, 0.1]), np.array([0.1, 0.3])
    X = m._rollout(x0, plan, np.tile(q0, (4, 1)))
    for sol in (m.solve(x0, q0), m.solve(x0, q0)):
        np.testing.assert_allclose(sol.x_plan, X, rtol=1e-9, atol=1e-12)
        np.testing.assert_array_equal(sol.u0, plan[0])


def test_first_move_map_is_the_lqr_gain_without_road_and_previous_move():
    m = small(horizon=8)
    G, g = m.first_move_map()
    assert G.shape == (1, 2 + 2 + 1) and g.shape == (1,)
    # with a terminal weight of the DARE's P, the unconstrained first move is −K x_0
    np.testing.assert_allclose(G[:, :2], -m.lqr_gain, rtol=1e-8, atol=1e-10)
    np.testing.assert_array_equal(g, [0.0])
    K_ref = discrete_lqr(m.Ad, m.Bd, m.Qx, m.Ru, m.S)[0]
    np.testing.assert_allclose(m.lqr_gain, K_ref, rtol=1e-12)
    theta, rate_active = m.theta([0.1, 0.2], [0.3, 0.4], u_prev=[0.7])
    np.testing.assert_array_equal(theta, [0.1, 0.2, 0.3, 0.4, 0.7])
    assert rate_active is False
    p = small(horizon=2, preview=True)
    road = np.array([[0.1, 0.2], [0.3, 0.4], [0.5, 0.6]])
    np.testing.assert_array_equal(p.theta([1.0, 2.0], road[0], q_preview=road)[0],
                                  [1.0, 2.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.0])


def test_reset_forgets_the_plan_and_the_last_step():
    m = small(horizon=4)
    x0, q0 = np.array([0.3, 0.2]), np.array([0.1, 0.0])
    fresh = m.qp_matrices()
    m.solve(x0, q0)
    m.solve(x0, q0, fail_status="forced")
    assert m.fallback_count == 1
    m.reset()
    assert m.fallback_count == 0 and m.fallback_reasons == {} and m.iterations_max == 0
    after = m.qp_matrices()                     # the vectors of θ = 0, as before any step
    np.testing.assert_array_equal(after.q, fresh.q)
    np.testing.assert_array_equal(after.l, fresh.l)
    # no plan to shift after a reset: a failed step applies the saturated LQR move
    sol = m.solve(x0, q0, fail_status="forced")
    np.testing.assert_allclose(sol.u0, np.clip(-m.lqr_gain @ x0, -5.0, 5.0), rtol=1e-12)


def test_daqp_data_carries_the_weights_settings_and_scales():
    m = QPMPC(A2, B2, E2, CZ2, DZU2, DZQ2, MPCWeights(np.eye(2), [[0.1]], 300.0, 4.0),
              MPCConstraints(5.0, None, [[1.0, 0.0]], [[0.2]], [[0.1, -0.3]], 0.5),
              MPCSettings(dt=0.05, horizon=4, max_iter=77, input_blocks=(1, 3)))
    d = m.daqp_data()
    n = 2                                   # two input blocks, one input each
    kept = 5                                # k = 0..4 (feedthrough)
    np.testing.assert_array_equal(d.input_scale, [5.0, 5.0])
    np.testing.assert_array_equal(d.sense, [0] * n + [8] * kept)
    np.testing.assert_array_equal(d.soft["rho_l"], np.full(n + kept, 1.0 / 8.0))
    np.testing.assert_array_equal(d.soft["w_u"], np.full(n + kept, 300.0))
    assert d.settings["iter_limit"] == 77 and d.settings["time_limit"] == 0.025
    np.testing.assert_array_equal(d.lower_const[:n], [-1.0, -1.0])
    np.testing.assert_array_equal(d.upper_const[n:], np.ones(kept))
    np.testing.assert_array_equal(d.H, d.H.T)
    assert d.input_blocks == (1, 3) and d.horizon == 4 and d.nq == 2


def test_controller_refuses_inconsistent_parts_by_name():
    s = MPCSettings(dt=0.05, horizon=3)
    c1 = MPCConstraints(5.0)

    def build(A=A2, B=B2, E=E2, C=CZ2, D=DZU2, Dq=DZQ2, w=W2, c=c1, st=s):
        return QPMPC(A, B, E, C, D, Dq, w, c, st)

    _refused("weights: received dict, need MPCWeights", lambda: build(w={}))
    _refused("constraints: received float, need MPCConstraints", lambda: build(c=5.0))
    _refused("settings: received dict, need MPCSettings", lambda: build(st={}))
    _refused("A: must be square, received shape (2, 3)", lambda: build(A=np.ones((2, 3))))
    _refused("weights.Q_z: received shape (1, 1), need 2²",
             lambda: build(w=MPCWeights([[1.0]], [[0.1]])))
    _refused("weights.R: received shape (2, 2), need 1²",
             lambda: build(w=MPCWeights(np.eye(2), np.eye(2))))
    _refused("constraints.u_max: received length 2, need 1",
             lambda: build(c=MPCConstraints([1.0, 2.0])))
    _refused("constraints.du_max: received length 2, need 1",
             lambda: build(c=MPCConstraints(1.0, [1.0, 2.0])))
    _refused("constraints.C_c: received shape (1, 3), need (nc, 2)",
             lambda: build(c=MPCConstraints(1.0, None, [[1.0, 0.0, 0.0]], c_max=1.0)))
    _refused("constraints.D_cu: received (1, 2), need (1, 1)",
             lambda: build(c=MPCConstraints(1.0, None, [[1.0, 0.0]], [[1.0, 1.0]], c_max=1.0)))
    _refused("constraints.D_cq: received (1, 1), need (1, 2)",
             lambda: build(c=MPCConstraints(1.0, None, [[1.0, 0.0]], None, [[1.0]], c_max=1.0)))
    _refused("MPCSettings.input_blocks: received blocks with a rate limit du_max; allowed: "
             "no rate limit with move blocking",
             lambda: build(c=MPCConstraints(1.0, 1.0), st=MPCSettings(horizon=2,
                                                                      input_blocks=(1, 1))))
    _refused("MPCWeights.slack_l2: received 0, the daqp route needs > 0 (DAQP's soft rows "
             "carry the quadratic slack weight as 1/(2 rho_2))",
             lambda: build(w=MPCWeights(np.eye(2), [[0.1]], slack_l2=0.0)))
    _refused("C_z: received shape (2, 3), expected (None, 2) (None = any)",
             lambda: build(C=np.ones((2, 3))))
    _refused("D_zq: received shape (2, 1), expected (2, 2) (None = any)",
             lambda: build(Dq=np.ones((2, 1))))
    # a scalar limit applies to every input of a two-input plant
    m = QPMPC(A2, np.hstack([B2, B2]), E2, CZ2, np.zeros((2, 2)), DZQ2,
              MPCWeights(np.eye(2), np.eye(2)), MPCConstraints(5.0, 2.0), s)
    np.testing.assert_array_equal(m.u_max, [5.0, 5.0])
    np.testing.assert_array_equal(m.du_max, [2.0, 2.0])
    assert (m.nx, m.nu, m.nq, m.nz, m.nc, m.N) == (2, 2, 2, 2, 0, 3)
