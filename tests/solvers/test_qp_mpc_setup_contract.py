"""Contract of the QP controller's set-up, accessors, reset and backend step (target
``qp-mpc-rest-setup`` of tools/mutation.py): the DAQP data, the first move and
``qp_matrices`` of a scalar plant against its condensed QP typed out by hand (the ZOH, the
scalar Riccati equation and the two-step cost in closed form); the step on both routes
against that QP's minimiser found by enumerating its active sets; the OSQP settings by
their effects; a reset against a new controller; the step through an attached backend
against what the controller is documented to keep; the refusals word for word.

Tolerances: exact where the controller copies a value (bounds, weights, flags, the DAQP
settings); 1e-12 relative for rows that are one product of the ZOH factors (round-off);
1e-10 for the Hessian and the θ-map, which go through the DARE (it agrees with the
closed-form root to 4e-16 here; 1e-10 leaves room for other LAPACK builds and is far below
any wrong factor or sign); 1e-9 for the LQR gain and for DAQP's plan (an exact active set,
the round-off of a small solve), 1e-6 N for OSQP's at eps 1e-9 (ADMM stops within its
tolerance, not at the vertex)."""

from __future__ import annotations

import itertools
import math
import re
import types

import numpy as np
import pytest

import ehas.solvers.qp_mpc as qp_mpc_module
from ehas.errors import DesignError, ParameterError
from ehas.solvers.qp_mpc import (
    QPMPC,
    BackendStep,
    MPCConstraints,
    MPCSettings,
    MPCWeights,
)

# the scalar plant x' = a x + b u + e q, z = x, soft limit |x| <= C_MAX
A_S, B_S, E_S = -1.0, 2.0, 0.5
DT = 0.1
QZ, R_U = 3.0, 0.2
U_MAX, DU_MAX, C_MAX = 4.0, 1.5, 0.8
L1, L2 = 50.0, 7.0


def scalar(solver: str = "daqp", du_max: float | None = DU_MAX, preview: bool = False,
           horizon: int = 2, **settings) -> QPMPC:
    return QPMPC([[A_S]], [[B_S]], [[E_S]], [[1.0]], [[0.0]], [[0.0]],
                 MPCWeights([[QZ]], [[R_U]], L1, L2),
                 MPCConstraints(U_MAX, du_max, [[1.0]], None, None, C_MAX),
                 MPCSettings(dt=DT, horizon=horizon, solver=solver, preview=preview,
                             **settings))


def by_hand() -> dict[str, float]:
    """ZOH, the scalar DARE's positive root and the LQR gain of the scalar plant."""
    ad = math.exp(A_S * DT)
    bd = B_S * (ad - 1.0) / A_S
    ed = E_S * (ad - 1.0) / A_S
    # P (r + bd² P) = qz (r + bd² P) + ad² P r  <=>  bd² P² + (r − qz bd² − ad² r) P − qz r = 0
    b_coef = R_U - QZ * bd**2 - ad**2 * R_U
    p = (-b_coef + math.sqrt(b_coef**2 + 4.0 * bd**2 * QZ * R_U)) / (2.0 * bd**2)
    k = bd * p * ad / (R_U + bd**2 * p)
    return dict(ad=ad, bd=bd, ed=ed, p=p, k=k)


def two_step_qp(preview: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """∇²J and the θ-map of ∇J at U = 0 for N = 2, J = Σ_{k<2} (qz x_k² + r u_k²) + P x_2²:
    the QP ½ Uᵀ H U + (F θ)ᵀ U, θ = (x0, q0, u_prev) or (x0, q0, q1, q2, u_prev)."""
    h = by_hand()
    ad, bd, ed, p = h["ad"], h["bd"], h["ed"], h["p"]
    H = np.array([[2 * R_U + 2 * QZ * bd**2 + 2 * p * (ad * bd) ** 2, 2 * p * ad * bd**2],
                  [2 * p * ad * bd**2, 2 * R_U + 2 * p * bd**2]])
    # x1 = ad x0 + bd u0 + ed q0, x2 = ad x1 + bd u1 + ed q1:  ∂J/∂u0 = 2 qz x1 bd +
    # 2 P x2 ad bd, ∂J/∂u1 = 2 P x2 bd, at U = 0
    f_x = [2 * QZ * ad * bd + 2 * p * ad**3 * bd, 2 * p * ad**2 * bd]
    f_q0 = [2 * QZ * ed * bd + 2 * p * ad * ed * ad * bd, 2 * p * ad * ed * bd]
    f_q1 = [2 * p * ed * ad * bd, 2 * p * ed * bd]
    if preview:
        F = np.column_stack([f_x, f_q0, f_q1, [0.0, 0.0], [0.0, 0.0]])
    else:  # the road held: q1 = q0
        F = np.column_stack([f_x, np.add(f_q0, f_q1), [0.0, 0.0]])
    return H, F


# ----------------------------------------------------------------------------- construction
def test_each_model_matrix_is_refused_by_its_own_name():
    a, b, e, cz, dzu, dzq = [[A_S]], [[B_S]], [[E_S]], [[1.0]], [[0.0]], [[0.0]]
    w, c = MPCWeights([[QZ]], [[R_U]]), MPCConstraints(U_MAX)

    def refused(message, *args):
        with pytest.raises(ParameterError, match="^" + re.escape(message) + "$"):
            QPMPC(*args, w, c)

    refused("A: expected a 2-D matrix, received shape (1,)", [A_S], b, e, cz, dzu, dzq)
    refused("B: received shape (2, 1), expected (1, None) (None = any)",
            a, [[B_S], [B_S]], e, cz, dzu, dzq)
    refused("E: received shape (2, 1), expected (1, None) (None = any)",
            a, b, [[E_S], [E_S]], cz, dzu, dzq)
    refused("D_zu: received shape (1, 2), expected (1, 1) (None = any)",
            a, b, e, cz, [[0.0, 0.0]], dzq)


def test_settings_none_are_the_default_settings():
    m = QPMPC([[A_S]], [[B_S]], [[E_S]], [[1.0]], [[0.0]], [[0.0]], MPCWeights([[QZ]], [[R_U]]),
              MPCConstraints(U_MAX))
    assert m.settings == MPCSettings() and m.N == 20
    np.testing.assert_allclose(m.Ad, [[math.exp(A_S * 0.005)]], rtol=1e-14)


def test_a_numerically_singular_input_weight_is_refused_by_its_name():
    """R = 1e-20·I is positive definite, but R + D_zuᵀ Q_z D_zu = [[1, 1], [1, 1]] + 1e-20·I
    rounds to the singular [[1, 1], [1, 1]] (smallest eigenvalue 0 to round-off)."""
    with pytest.raises(ParameterError, match="^" + re.escape(
            "R + D_zuᵀ Q_z D_zu: must be positive definite, received smallest eigenvalue ")
            + r"-?\d\.\d{3}e[+-]\d{2}$"):
        QPMPC([[A_S]], [[B_S, B_S]], [[E_S]], [[1.0]], [[1.0, 1.0]], [[0.0]],
              MPCWeights([[1.0]], 1e-20 * np.eye(2)), MPCConstraints(U_MAX))


def test_without_soft_limits_the_limit_matrices_are_empty_with_the_models_widths():
    m = QPMPC([[A_S]], [[B_S]], [[E_S, E_S]], [[1.0]], [[0.0]], [[0.0, 0.0]],
              MPCWeights([[QZ]], [[R_U]]), MPCConstraints(U_MAX),
              MPCSettings(dt=DT, horizon=2))
    assert (m.nc, m.C_c.shape, m.D_cu.shape, m.D_cq.shape, m.c_max.shape) == (
        0, (0, 1), (0, 1), (0, 2), (0,))
    sol = m.solve([0.3], [0.0, 0.0], fail_status="forced")     # a plan simulated
    assert sol.slack.shape == (3, 0) and sol.slack_max == 0.0


def test_a_new_controller_has_no_history():
    for solver in ("daqp", "osqp"):
        m = scalar(solver)
        assert (m.fallback_count, m.fallback_reasons, m.iterations_max) == (0, {}, 0)
        # the vectors of θ = 0 with the first rate row inactive (no previous command)
        _assert_qp(m.qp_matrices(), _qp_by_hand(0.0, (0.0,), None, solver == "osqp"))


def test_the_daqp_route_condenses_whatever_the_osqp_form_and_takes_any_positive_l2():
    """``form`` is the OSQP route's; the DAQP route always solves the condensed QP.  Any
    slack_l2 > 0 is accepted there (0.5: DAQP's rho = 1/(2·0.5) = 1)."""
    sparse = scalar(form="sparse").daqp_data()
    H, F = two_step_qp()
    np.testing.assert_allclose(sparse.H, U_MAX**2 * H, rtol=1e-10)
    np.testing.assert_allclose(sparse.f_theta, U_MAX * F, rtol=1e-10, atol=1e-12)
    m = QPMPC([[A_S]], [[B_S]], [[E_S]], [[1.0]], [[0.0]], [[0.0]],
              MPCWeights([[QZ]], [[R_U]], L1, 0.5),
              MPCConstraints(U_MAX, None, [[1.0]], None, None, C_MAX),
              MPCSettings(dt=DT, horizon=2))
    np.testing.assert_array_equal(m.daqp_data().soft["rho_u"], np.ones(4))


# ----------------------------------------------------------------------------- DAQP data
def test_daqp_data_of_a_scalar_plant_is_the_condensed_qp_typed_by_hand():
    m = scalar(max_iter=123)
    d = m.daqp_data()
    h = by_hand()
    ad, bd, ed = h["ad"], h["bd"], h["ed"]
    H, F = two_step_qp()
    # x̄ = U / u_max: H and f scale by u_max² and u_max
    np.testing.assert_allclose(d.H, U_MAX**2 * H, rtol=1e-10)
    np.testing.assert_allclose(d.f_theta, U_MAX * F, rtol=1e-10, atol=1e-12)
    np.testing.assert_array_equal(d.f_const, [0.0, 0.0])   # no reference: no constant term
    # rows: the two rate rows (u0 − u_prev, u1 − u0), then the soft rows x1, x2 over c_max
    # (x0's row has no input in it and is dropped)
    A = np.array([[1.0, 0.0], [-1.0, 1.0], [bd / C_MAX, 0.0], [ad * bd / C_MAX, bd / C_MAX]])
    np.testing.assert_allclose(d.A, A * U_MAX, rtol=1e-12)
    np.testing.assert_array_equal(d.lower_const, [-1, -1, -DU_MAX, -DU_MAX, -1, -1])
    np.testing.assert_array_equal(d.upper_const, [1, 1, DU_MAX, DU_MAX, 1, 1])
    # θ = (x0, q0, u_prev): the rate row of u0 moves with u_prev, the soft rows with the
    # free response x1 = ad x0 + ed q0, x2 = ad² x0 + (ad + 1) ed q0
    th = np.array([[0, 0, 0], [0, 0, 0], [0, 0, 1.0], [0, 0, 0],
                   [-ad / C_MAX, -ed / C_MAX, 0], [-ad**2 / C_MAX, -(ad + 1) * ed / C_MAX, 0]])
    np.testing.assert_allclose(d.lower_theta, th, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(d.upper_theta, th, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(d.sense, [0, 0, 0, 0, 8, 8])
    assert d.sense.dtype == np.int32
    for side in ("rho_l", "rho_u"):
        np.testing.assert_array_equal(d.soft[side], np.full(6, 1.0 / (2.0 * L2)))
    for side in ("w_l", "w_u"):
        np.testing.assert_array_equal(d.soft[side], np.full(6, L1))
    assert d.settings["iter_limit"] == 123
    assert d.settings["time_limit"] == pytest.approx(DT / 2, rel=1e-15)
    np.testing.assert_array_equal(d.input_scale, [U_MAX, U_MAX])
    assert d.rate_rows == 2 and type(d.rate_rows) is int
    np.testing.assert_allclose(d.lqr_gain, [[h["k"]]], rtol=1e-9)
    np.testing.assert_array_equal(d.u_max, [U_MAX])
    np.testing.assert_array_equal(d.du_max, [DU_MAX])
    assert d.time_budget == DT / 2 and type(d.time_budget) is float
    assert (d.nx, d.nu, d.nq, d.horizon) == (1, 1, 1, 2)
    assert d.preview is False and d.input_blocks is None


def test_daqp_data_with_preview_and_without_a_rate_limit():
    m = scalar(du_max=None, preview=True, time_budget=0.01)
    d = m.daqp_data()
    H, F = two_step_qp(preview=True)
    np.testing.assert_allclose(d.H, U_MAX**2 * H, rtol=1e-10)
    np.testing.assert_allclose(d.f_theta, U_MAX * F, rtol=1e-10, atol=1e-12)
    assert d.rate_rows == 0 and d.du_max is None
    assert d.preview is True and d.time_budget == 0.01
    np.testing.assert_array_equal(d.sense, [0, 0, 8, 8])
    assert d.lower_theta.shape == (4, 5) and d.upper_theta.shape == (4, 5)


def test_daqp_data_is_a_copy_of_the_workspace():
    m = scalar()
    d = m.daqp_data()
    for arr in (d.H, d.f_const, d.f_theta, d.A, d.lower_const, d.upper_const, d.lower_theta,
                d.upper_theta, d.input_scale, d.lqr_gain, d.u_max, d.du_max,
                *d.soft.values()):
        arr[...] = 99.0
    again = m.daqp_data()
    assert again.H[0, 0] != 99.0 and again.f_theta[0, 0] != 99.0 and again.A[0, 0] != 99.0
    assert again.lower_theta[2, 2] == 1.0 and again.upper_theta[2, 2] == 1.0
    assert again.lower_const[0] == -1.0 and again.upper_const[0] == 1.0
    assert again.f_const[0] == 0.0 and again.input_scale[0] == U_MAX
    assert again.lqr_gain[0, 0] != 99.0 and again.u_max[0] == U_MAX
    assert again.du_max[0] == DU_MAX and again.soft["w_l"][0] == L1
    # and the controller still solves its own QP
    sol = m.solve([0.3], [0.0])
    assert sol.status == "solved"


# ----------------------------------------------------------------------------- first move
def test_first_move_map_is_the_first_row_of_the_hand_qps_minimiser():
    for preview in (False, True):
        m = scalar(du_max=None, preview=preview)
        H, F = two_step_qp(preview=preview)
        G, g = m.first_move_map()
        np.testing.assert_allclose(G, -np.linalg.solve(H, F)[:1], rtol=1e-9, atol=1e-12)
        np.testing.assert_array_equal(g, [0.0])


def test_theta_and_its_rate_flag_on_a_rate_limited_controller():
    m = scalar()
    theta, active = m.theta([0.3], [0.1], u_prev=[0.5])
    np.testing.assert_array_equal(theta, [0.3, 0.1, 0.5])
    assert active is True
    theta, active = m.theta([0.3], [0.1])        # no previous command yet: no rate row
    np.testing.assert_array_equal(theta, [0.3, 0.1, 0.0])
    assert active is False


# ----------------------------------------------------------------------------- qp_matrices
def _qp_by_hand(x0: float, road: tuple[float, ...], u_prev: float | None,
                osqp_route: bool) -> tuple[np.ndarray, ...]:
    """The physical QP (P, q, A, l, u) of the scalar plant, N = 2, typed out: w = [u0, u1,
    slacks] (DAQP route: the slacks of x1, x2; OSQP route: of x0, x1, x2), rows: input box,
    rate rows, the soft rows W c − s ≤ 1, then W c + s ≥ −1, then s ≥ 0."""
    h = by_hand()
    ad, bd, ed = h["ad"], h["bd"], h["ed"]
    preview = len(road) == 3
    H, F = two_step_qp(preview=preview)
    up = 0.0 if u_prev is None else u_prev
    theta = np.array([x0, *road, up])
    q0, q1 = road[0], road[1] if preview else road[0]
    free = [x0, ad * x0 + ed * q0, ad**2 * x0 + ad * ed * q0 + ed * q1]   # x_k at U = 0
    gain = [[0.0, 0.0], [bd, 0.0], [ad * bd, bd]]                          # ∂x_k/∂U
    ks = (0, 1, 2) if osqp_route else (1, 2)
    ns = len(ks)
    P = np.zeros((2 + ns, 2 + ns))
    P[:2, :2] = H
    P[2:, 2:] = 2.0 * L2 * np.eye(ns)
    q = np.concatenate([F @ theta, np.full(ns, L1)])
    inf = np.inf
    rows = [[1, 0] + [0] * ns, [0, 1] + [0] * ns, [1, 0] + [0] * ns, [-1, 1] + [0] * ns]
    lo = [-U_MAX, -U_MAX, up - DU_MAX if u_prev is not None else -inf, -DU_MAX]
    hi = [U_MAX, U_MAX, up + DU_MAX if u_prev is not None else inf, DU_MAX]
    for sign in (+1.0, -1.0):
        for j, k in enumerate(ks):
            s = [0.0] * ns
            s[j] = -sign
            rows.append([gain[k][0] / C_MAX, gain[k][1] / C_MAX] + s)
            lo.append(-inf if sign > 0 else -1.0 - free[k] / C_MAX)
            hi.append(1.0 - free[k] / C_MAX if sign > 0 else inf)
    for j in range(ns):
        s = [0.0] * ns
        s[j] = 1.0
        rows.append([0.0, 0.0] + s)
        lo.append(0.0)
        hi.append(inf)
    return P, q, np.array(rows, dtype=float), np.array(lo), np.array(hi)


def _assert_qp(data, ref) -> None:
    P, q, A, lo, hi = ref
    np.testing.assert_allclose(data.P.toarray(), P, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(data.q, q, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(data.A.toarray(), A, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(data.l, lo, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(data.u, hi, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("solver", ["daqp", "osqp"])
def test_qp_matrices_of_a_step_are_the_qp_typed_by_hand(solver):
    m = scalar(solver)
    osqp_route = solver == "osqp"
    _assert_qp(m.qp_matrices([0.3], [0.1]), _qp_by_hand(0.3, (0.1,), None, osqp_route))
    _assert_qp(m.qp_matrices([0.3], [0.1], u_prev=[0.5]),
               _qp_by_hand(0.3, (0.1,), 0.5, osqp_route))
    p = scalar(solver, preview=True)
    road = (0.1, -0.2, 0.4)
    _assert_qp(p.qp_matrices([0.3], [0.1], q_preview=np.array(road)[:, None], u_prev=[0.5]),
               _qp_by_hand(0.3, road, 0.5, osqp_route))
    # without arguments: the vectors of the last step (its θ and its rate flag)
    m.solve([0.3], [0.1], u_prev=[0.5])
    _assert_qp(m.qp_matrices(), _qp_by_hand(0.3, (0.1,), 0.5, osqp_route))


def _qp_minimiser(P, q, A, lo, hi) -> np.ndarray:
    """The minimiser of ½ wᵀPw + qᵀw, lo ≤ Aw ≤ hi (P ≻ 0), by enumeration of the active
    sets: the one whose KKT point is feasible with multipliers of the right signs (exact to
    round-off; a second method, independent of DAQP and OSQP)."""
    n = P.shape[0]
    sides = [[None] + (["l"] if np.isfinite(lo[i]) else []) + (["u"] if np.isfinite(hi[i])
                                                                 else [])
             for i in range(A.shape[0])]
    for choice in itertools.product(*sides):
        act = [i for i, c in enumerate(choice) if c is not None]
        Aa = A[act]
        b = np.array([lo[i] if choice[i] == "l" else hi[i] for i in act])
        K = np.block([[P, Aa.T], [Aa, np.zeros((len(act), len(act)))]])
        try:
            sol = np.linalg.solve(K, np.concatenate([-q, b]))
        except np.linalg.LinAlgError:
            continue
        w, lam = sol[:n], sol[n:]                 # P w + q + Aaᵀ λ = 0
        viol = np.maximum(A @ w - hi, 0.0) + np.maximum(lo - A @ w, 0.0)
        signs = [lam[j] <= 1e-9 if choice[i] == "l" else lam[j] >= -1e-9
                 for j, i in enumerate(act)]
        if viol.max() <= 1e-9 and all(signs):
            return w
    raise AssertionError("no KKT point found")


def test_the_minimiser_of_the_hand_qp_by_enumeration_is_its_kkt_point():
    # the enumeration itself, on a box-constrained pair with one bound active: the
    # unconstrained minimiser (2, -1) of (w0 − 2)² + (w1 + 1)² clipped to w0 <= 1
    w = _qp_minimiser(2.0 * np.eye(2), np.array([-4.0, 2.0]), np.eye(2),
                      np.array([-5.0, -5.0]), np.array([1.0, 5.0]))
    np.testing.assert_allclose(w, [1.0, -1.0], atol=1e-12)


SOLVE_CASES = [((0.9,), (0.05,), None), ((-2.5,), (0.2,), None), ((1.7,), (0.0,), None),
               ((1.7,), (-0.1,), 0.5), ((0.4,), (0.0,), -3.9), ((-0.2,), (0.3,), 2.0)]
"""(x0, q0, u_prev): the first three without a previous command (the rate row of u0
inactive: u0 = −2.08 in the first is 2.1 N from 0), the others with it.  At the hand
minimiser the second has the input bound and the soft row of x1 active, the third x1's
soft row at its limit with u0 = −3.88 inside the bound (without the soft rows it would be
−3.64) and the rate row of u1, the fourth the two rate rows and x1's soft row, the last two
the rate row of u0."""


@pytest.mark.parametrize("solver", ["daqp", "osqp"])
def test_the_step_solves_the_qp_typed_by_hand(solver):
    """DAQP's plan (u0, u1) to 1e-9 N (an exact active set), OSQP's at eps 1e-9 to 1e-6 N,
    of the hand QP's minimiser (the QP without x0's soft row: its slack is fixed by x0, so
    the OSQP route's minimiser in U is the same)."""
    extra = dict(eps_abs=1e-9, eps_rel=1e-9, max_iter=100000, time_budget=10.0) \
        if solver == "osqp" else dict(time_budget=10.0)
    tol = 1e-9 if solver == "daqp" else 1e-6
    m = scalar(solver, **extra)
    binding = set()
    for x0, q0, up in SOLVE_CASES:
        sol = m.solve(x0, q0, u_prev=None if up is None else [up])
        ref = _qp_by_hand(x0[0], q0, up, False)
        w = _qp_minimiser(*ref)
        assert sol.status == "solved" and sol.used_fallback is False
        np.testing.assert_allclose(sol.u_plan[:, 0], w[:2], rtol=0, atol=tol)
        A, lo, hi = ref[2], ref[3], ref[4]
        binding |= {i for i in range(A.shape[0])
                    if min(abs(A[i] @ w - lo[i]), abs(A[i] @ w - hi[i])) < 1e-9}
        m.reset()
    # the cases bind the input bound (rows 0, 1), the rate rows (2, 3) and a soft row
    assert {0, 2} <= binding and (binding & {4, 5, 6, 7})


class _FailingModel:
    """Stands in for ``daqp.Model``: its setup returns the exit flag it is given (DAQP's
    own setup returns 1, or −1 for crossed bounds, −5 for a nonconvex H: the controller's
    H and bounds never give those, so the refusal is reached only this way)."""

    flag = -5

    def setup(self, *args):
        return type(self).flag, 0.0


@pytest.mark.parametrize(("flag", "name"), [(-5, "nonconvex"), (-1, "primal infeasible"),
                                            (-42, "unknown")])
def test_a_failed_daqp_setup_is_a_design_error_naming_the_flag(monkeypatch, flag, name):
    monkeypatch.setattr(_FailingModel, "flag", flag)
    monkeypatch.setattr(qp_mpc_module, "daqp", types.SimpleNamespace(Model=_FailingModel))
    with pytest.raises(DesignError, match="^" + re.escape(
            f"DAQP setup failed with exit flag {flag} ({name})") + "$"):
        scalar()


# ----------------------------------------------------------------------------- OSQP set-up
def test_osqp_is_set_up_with_the_controllers_settings(capfd):
    """Each setting reaches OSQP: its termination check every ``check_termination``
    iterations (so every count is a multiple of 7, and not all of 25, OSQP's default), the
    warm start (a repeated step is quicker warm-started, the same cold), the time budget
    (OSQP's own limit stops the solve: OSQP's status, not the controller's after-check),
    and no output (OSQP prints its banner and a table per solve when verbose)."""
    m = scalar("osqp", check_termination=7)
    counts = [m.solve(x, [0.05]).iterations for x in ([0.9], [0.3], [-2.5], [1.7])]
    assert all(c % 7 == 0 for c in counts) and any(c % 25 for c in counts)
    cold = scalar("osqp", warm_start=False)
    first, again = cold.solve([0.9], [0.05]), cold.solve([0.9], [0.05])
    assert first.iterations == again.iterations
    warm = scalar("osqp")
    first, again = warm.solve([0.9], [0.05]), warm.solve([0.9], [0.05])
    assert again.iterations < first.iterations
    late = scalar("osqp", time_budget=1e-7).solve([0.9], [0.05])
    assert (late.status, late.used_fallback) == ("run time limit reached", True)
    out, err = capfd.readouterr()
    assert (out, err) == ("", "")


# ----------------------------------------------------------------------------- reset
STEPS = [([0.9], [0.05]), ([-2.5], [0.2]), ([1.7], [-0.1]), ([0.4], [0.0])]
"""A few steps of the scalar plant, some of them with the soft limit and the input bound
active."""


@pytest.mark.parametrize("solver", ["daqp", "osqp"])
def test_a_reset_controller_repeats_a_new_controllers_steps(solver):
    """After a reset the steps are those of a new controller, to the bit and to the
    iteration: no plan, no previous command, no warm start, and on the OSQP route the
    step size ρ of the set-up (OSQP adapts ρ during the solves; with only the warm start
    zeroed, STEPS[0] took 105 iterations here instead of a new controller's 35)."""
    new = scalar(solver)
    fresh = [new.solve(x, q) for x, q in STEPS]
    m = scalar(solver)
    for x, q in STEPS[::-1]:
        m.solve(x, q)
    m.solve([0.2], [0.0], fail_status="forced")
    m.reset()
    assert (m.fallback_count, m.fallback_reasons, m.iterations_max) == (0, {}, 0)
    # the vectors of θ = 0 with the first rate row inactive, as before any step
    _assert_qp(m.qp_matrices(), _qp_by_hand(0.0, (0.0,), None, solver == "osqp"))
    again = [m.solve(x, q) for x, q in STEPS]
    for a, b in zip(fresh, again, strict=True):
        assert (a.status, a.iterations, a.used_fallback) == (b.status, b.iterations,
                                                             b.used_fallback)
        np.testing.assert_array_equal(a.u_plan, b.u_plan)


# ----------------------------------------------------------------------------- backend
class _Replay:
    """A step backend (the protocol of the exported C route) that replays given steps and
    records what it was handed."""

    name = "replay"

    def __init__(self, steps: list[BackendStep]) -> None:
        self.steps, self.calls, self.resets = list(steps), [], 0

    def reset(self) -> None:
        self.resets += 1

    def step(self, x0, road, u_prev, injected):
        self.calls.append((x0, road, u_prev, injected))
        return self.steps.pop(0)


def test_the_backend_gets_the_steps_inputs_and_the_controller_its_verdicts():
    m = scalar()
    plan = np.array([[0.5], [-0.25]])
    be = _Replay([BackendStep(plan[0], plan, "solved", 1, 3),
                  BackendStep(plan[0] * 2, plan * 2, "time budget exceeded", 1, 4)])
    m.attach_step(be)
    a = m.solve([0.3], [0.1], u_prev=[0.5])
    np.testing.assert_array_equal(be.calls[0][0], [0.3])       # x0 as given
    np.testing.assert_array_equal(be.calls[0][1], [0.1])       # the held road q0
    np.testing.assert_array_equal(be.calls[0][2], [0.5])
    assert a.used_fallback is False and a.status == "solved"
    # the QP of the last step is the backend step's: its θ and its active rate row
    _assert_qp(m.qp_matrices(), _qp_by_hand(0.3, (0.1,), 0.5, False))
    b = m.solve([-0.2], [0.0])
    assert b.used_fallback is True and b.status == "time budget exceeded"
    np.testing.assert_array_equal(b.u0, [1.0])
    # no u_prev given: the backend uses its own last move, θ the controller's (a's u0)
    assert be.calls[1][2] is None
    _assert_qp(m.qp_matrices(), _qp_by_hand(-0.2, (0.0,), 0.5, False))
    p = scalar(preview=True)
    bp = _Replay([BackendStep(plan[0], plan, "solved", 1, 3)])
    p.attach_step(bp)
    road = np.array([[0.1], [-0.2], [0.4]])
    p.solve([0.3], [0.1], q_preview=road)
    np.testing.assert_array_equal(bp.calls[0][1], road)        # the preview, (N+1, nq)
