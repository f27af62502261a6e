r"""Linear matrix inequalities for stability certificates, by semidefinite programming.

- :func:`common_lyapunov`: one quadratic Lyapunov function :math:`x^TPx` for every matrix of a
  set (the vertices of a polytope of linear systems), with a decay-rate margin;
- :func:`parameter_dependent_lyapunov`: an affine parameter-dependent one,
  :math:`P(\sigma) = P_0 + \sum_i \sigma_i P_i`, for a multi-affine family of matrices.

Both solve a "min t" problem that is always feasible, so a verdict never rests on a solver's
infeasibility certificate, and both check the certificate they return by eigenvalues in the
original coordinates.  cvxpy is imported on first use (about 0.9 s), so importing this
module stays cheap.
"""

from __future__ import annotations

import itertools
import math
import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np
import scipy.linalg as sla

from ehas.errors import ParameterError
from ehas.validation import non_negative

__all__ = ["common_lyapunov", "parameter_dependent_lyapunov"]


def _balanced(mats: Sequence[np.ndarray]) -> tuple[list[np.ndarray], np.ndarray, float]:
    """The matrices under one common diagonal similarity (``matrix_balance`` of their mean)
    and divided by their largest norm ω: (scaled matrices, T⁻¹, ω)."""
    _, t = sla.matrix_balance(np.mean(mats, axis=0), permute=False, separate=False)
    tinv = np.diag(1.0 / np.diag(t))
    bal = [tinv @ a @ t for a in mats]
    omega = max(float(np.linalg.norm(a, 2)) for a in bal) or 1.0
    return [a / omega for a in bal], tinv, omega


def _solve_min_t(prob: Any, tv: Any, solver: str) -> tuple[str, float, bool]:
    """Solve a min-t SDP: (status, t*, whether t* < −1e-7 at an optimal status)."""
    import cvxpy as cp

    try:
        with warnings.catch_warnings():
            # cvxpy warns on "optimal_inaccurate"; that status is reported in info instead
            warnings.filterwarnings("ignore", message="Solution may be inaccurate")
            prob.solve(solver=solver)
        status = str(prob.status)
    except cp.error.SolverError as exc:
        status = f"solver error: {exc}"
    t_opt = float(tv.value) if tv.value is not None else math.nan
    return status, t_opt, status in ("optimal", "optimal_inaccurate") and t_opt < -1e-7


def common_lyapunov(A_list: Sequence[np.ndarray], *, margin: float = 0.0,
                    solver: str = "CLARABEL") -> tuple[bool, np.ndarray | None, dict[str, Any]]:
    r"""Common quadratic Lyapunov function of a set of matrices, by an SDP (cvxpy).

    Solves

    .. math::

        t^* = \min_{P = P^T,\,t}\; t \quad\text{s.t.}\quad P \succeq 0,\;
        \operatorname{tr}P = n,\; A_v^TP + PA_v + 2\mu P \preceq t I\;\;\forall v,

    which is always feasible, so the answer never rests on a solver's infeasibility
    certificate: a common P exists iff :math:`t^* < 0` (then :math:`P \succ 0` follows from
    the Lyapunov theorem for a Hurwitz :math:`A_v`).  The matrices are first balanced by one
    common diagonal similarity (``scipy.linalg.matrix_balance`` of their mean) and divided
    by their largest norm ω (time scaling); neither changes whether P exists.  Feasible
    means :math:`t^* < -10^{-7}` (Clarabel's and SCS's accuracy is ~1e-8 on this scaled
    problem; a decade above it) *and* the recovered P passes an eigenvalue test of every
    vertex inequality in the original coordinates.

    Parameters
    ----------
    A_list : sequence of (n, n) arrays
    margin : float
        Decay-rate margin μ >= 0 [1/s].
    solver : str
        A cvxpy SDP solver: ``"CLARABEL"`` or ``"SCS"``.

    Returns
    -------
    feasible : bool
    P : numpy.ndarray or None
        In the original coordinates and time scale (up to a positive factor).
    info : dict
        ``status``, ``t_opt`` (t*, scaled units), ``solver``, ``scale`` (ω), ``n_vertices``.
    """
    import cvxpy as cp

    mats = [np.asarray(a, dtype=float) for a in A_list]
    if not mats or any(a.ndim != 2 or a.shape != mats[0].shape or a.shape[0] != a.shape[1]
                       for a in mats) or not all(np.all(np.isfinite(a)) for a in mats):
        raise ParameterError("A_list: got matrices of shapes "
                             f"{[a.shape for a in mats]}; allowed: one or more finite square "
                             "matrices of one size")
    non_negative("", "margin", margin, unit="1/s")
    if solver not in ("CLARABEL", "SCS"):
        raise ParameterError(f"solver: got {solver!r}; allowed: 'CLARABEL', 'SCS'")
    n = mats[0].shape[0]
    bal, tinv, omega = _balanced(mats)
    mu = margin / omega
    P = cp.Variable((n, n), symmetric=True)
    tv = cp.Variable()
    cons = [P >> 0, cp.trace(P) == n]
    for a in bal:
        lhs = a.T @ P + P @ a + 2.0 * mu * P
        cons.append(0.5 * (lhs + lhs.T) << tv * np.eye(n))
    status, t_opt, feasible = _solve_min_t(cp.Problem(cp.Minimize(tv), cons), tv, solver)
    p_out = None
    if feasible:
        pb = np.asarray(P.value)
        p_out = tinv.T @ pb @ tinv  # x' = T^-1 x  =>  x'^T P' x' = x^T (T^-T P' T^-1) x
        worst = max(float(np.max(np.linalg.eigvalsh(a.T @ p_out + p_out @ a + 2 * margin
                                                    * p_out))) for a in mats)
        if worst >= 0.0 or float(np.linalg.eigvalsh(p_out)[0]) <= 0.0:
            feasible, p_out = False, None
            status += f" (rejected: max eig of a vertex inequality {worst:.3g} >= 0)"
    return feasible, p_out, {"status": status, "t_opt": t_opt, "solver": solver,
                             "scale": omega, "n_vertices": len(mats)}


def parameter_dependent_lyapunov(A_vertices: Sequence[np.ndarray], *,
                                 solver: str = "CLARABEL"
                                 ) -> tuple[bool, list[np.ndarray] | None, dict[str, Any]]:
    r"""Affine parameter-dependent Lyapunov function of a multi-affine matrix family, by an
    SDP (cvxpy).

    The family is :math:`A(\sigma)`, :math:`\sigma \in [-1, 1]^p`, multi-affine (affine in
    each :math:`\sigma_i` with the others fixed), given by its :math:`2^p` vertex matrices
    in the order of ``itertools.product((-1, 1), repeat=p)`` (that of
    :func:`polytope_vertices`; a parameter that enters through its inverse, as the mass does,
    is multi-affine in the inverse, which has the same vertices).  With
    :math:`P(\sigma) = P_0 + \sum_i \sigma_i P_i` and
    :math:`L(\sigma) = A^TP + PA`, the SDP is

    .. math::

        t^* = \min t \;\text{s.t.}\; \operatorname{tr}P_0 = n,\; P(v) \succeq 0,\;
        L(v) \preceq tI \;\forall v,\;
        D_i(v)^TP_i + P_iD_i(v) \succeq 0 \;\forall i, v,

    with :math:`D_i = \partial A/\partial\sigma_i` (half the difference of the two vertices
    that differ in :math:`\sigma_i`).  The last constraints make :math:`x^TL(\sigma)x`
    convex in each :math:`\sigma_i` (its second derivative is :math:`2x^T(D_i^TP_i +
    P_iD_i)x`, multi-affine in the other parameters, hence non-negative on the box if at its
    vertices), so its maximum over the box is at a vertex: :math:`t^* < 0` proves
    :math:`L(\sigma) \prec 0` and :math:`P(\sigma) \succ 0` on the whole box, i.e. every
    fixed :math:`\sigma` gives a stable :math:`A(\sigma)` with Lyapunov function
    :math:`x^TP(\sigma)x`.  This is the multi-convexity argument of Gahinet, Apkarian and
    Chilali (IEEE TAC 41(3), 1996), there for affine A; it holds for multi-affine A as
    above.  It proves stability for constant (or slowly varying) parameters, which is what
    mass, stiffness, damping and actuator gain are; with :math:`P_i = 0` it is the common
    quadratic test, so it is never more conservative.  Balancing, time scaling, the
    feasibility threshold and the a-posteriori eigenvalue test of every vertex inequality
    are those of :func:`common_lyapunov`.

    Parameters
    ----------
    A_vertices : sequence of 2^p (n, n) arrays
    solver : str
        ``"CLARABEL"`` or ``"SCS"``.

    Returns
    -------
    feasible : bool
    P : list of numpy.ndarray or None
        ``[P_0, P_1, …, P_p]`` in the original coordinates and time scale (up to a common
        positive factor).
    info : dict
        ``status``, ``t_opt``, ``solver``, ``scale`` (ω), ``n_params``.
    """
    import cvxpy as cp

    mats = [np.asarray(a, dtype=float) for a in A_vertices]
    n_v = len(mats)
    n_p = n_v.bit_length() - 1
    if n_v < 2 or n_v != 2 ** n_p or any(
            a.ndim != 2 or a.shape != mats[0].shape or a.shape[0] != a.shape[1]
            for a in mats) or not all(np.all(np.isfinite(a)) for a in mats):
        raise ParameterError("A_vertices: got matrices of shapes "
                             f"{[a.shape for a in mats]}; allowed: 2^p (p >= 1) finite square "
                             "matrices of one size")
    if solver not in ("CLARABEL", "SCS"):
        raise ParameterError(f"solver: got {solver!r}; allowed: 'CLARABEL', 'SCS'")
    n = mats[0].shape[0]
    signs = list(itertools.product((-1.0, 1.0), repeat=n_p))
    bal, tinv, omega = _balanced(mats)
    ps = [cp.Variable((n, n), symmetric=True) for _ in range(n_p + 1)]
    tv = cp.Variable()
    cons = [cp.trace(ps[0]) == n]

    def sym(m: Any) -> Any:
        return 0.5 * (m + m.T)

    for a, sg in zip(bal, signs, strict=True):
        pv = ps[0] + sum(g * pi for g, pi in zip(sg, ps[1:], strict=True))
        cons += [sym(pv) >> 0, sym(a.T @ pv + pv @ a) << tv * np.eye(n)]
    for i in range(n_p):
        bit = 1 << (n_p - 1 - i)  # the index of sigma_i in the product order
        for v in range(n_v):
            if v & bit:
                continue
            d = 0.5 * (bal[v | bit] - bal[v])
            cons.append(sym(d.T @ ps[i + 1] + ps[i + 1] @ d) >> 0)
    status, t_opt, feasible = _solve_min_t(cp.Problem(cp.Minimize(tv), cons), tv, solver)
    parts = None
    if feasible:
        parts = [tinv.T @ np.asarray(pi.value) @ tinv for pi in ps]
        worst = -math.inf
        for a, sg in zip(mats, signs, strict=True):
            pv = parts[0] + sum(g * pi for g, pi in zip(sg, parts[1:], strict=True))
            lhs = a.T @ pv + pv @ a
            worst = max(worst, float(np.max(np.linalg.eigvalsh(0.5 * (lhs + lhs.T)))),
                        -float(np.min(np.linalg.eigvalsh(0.5 * (pv + pv.T)))))
        if worst >= 0.0:
            feasible, parts = False, None
            status += f" (rejected: max eig of a vertex inequality {worst:.3g} >= 0)"
    return feasible, parts, {"status": status, "t_opt": t_opt, "solver": solver,
                             "scale": omega, "n_params": n_p}
