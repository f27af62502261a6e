r"""cvxpy twins: the MPC QP of :mod:`ehas.solvers.qp_mpc` and a common-Lyapunov LMI.

:class:`CvxMPC` writes the same constrained MPC as :class:`~ehas.solvers.qp_mpc.QPMPC`
directly in modelling form (states, inputs and slacks as matrix variables) with cvxpy
``Parameter`` objects for the step data :math:`x_0`, the road :math:`q_0 .. q_N` and the
previous command, so that the problem is DPP (``problem.is_dcp(dpp=True)``) and is
canonicalised once; each step only refreshes the parameters and calls Clarabel.  It is an
independent formulation of the same problem (no QP matrix is shared with the OSQP
version), used to cross-check the OSQP solution and as the slow reference route in
``benchmarks/bench_mpc_qp.py``.

:func:`common_lyapunov_lmi` is :func:`ehas.solvers.lmi.common_lyapunov` (a common quadratic
Lyapunov function of the vertices of a polytope of linear systems) normalised to P ⪰ I.
"""

from __future__ import annotations

import time
import warnings

import cvxpy as cp
import numpy as np

from ehas.errors import ParameterError
from ehas.solvers.lmi import common_lyapunov
from ehas.solvers.qp_mpc import (
    QPMPC,
    MPCConstraints,
    MPCSettings,
    MPCSolution,
    MPCWeights,
)

__all__ = ["CvxMPC", "common_lyapunov_lmi"]

_OPTIMAL = (cp.OPTIMAL,)


def _psd_factor(M: np.ndarray) -> np.ndarray:
    """Return L with M = L Lᵀ for a symmetric PSD M (eigen-decomposition, negatives cut)."""
    lam, V = np.linalg.eigh(0.5 * (M + M.T))
    return V * np.sqrt(np.maximum(lam, 0.0))


class CvxMPC:
    """The MPC of :class:`~ehas.solvers.qp_mpc.QPMPC`, written in cvxpy, solved by Clarabel.

    Parameters
    ----------
    A, B, E, C_z, D_zu, D_zq, weights, constraints, settings
        As for :class:`~ehas.solvers.qp_mpc.QPMPC` (the OSQP fields of ``settings`` and
        its ``form`` are not used).
    solver : str, optional
        cvxpy solver name, default ``"CLARABEL"``.
    solver_options : dict, optional
        Options handed to the solver (e.g. ``{"tol_gap_abs": 1e-10}`` for Clarabel).

    Attributes
    ----------
    problem : cvxpy.Problem
        The DPP problem.
    lqr_gain : ndarray
        Discrete LQR gain of the same weights (from the OSQP twin's construction).
    fallback_count : int
        Steps that used the fallback (solver status not optimal).
    fallback_reasons : dict[str, int]
        Solver status of each fallback, counted.
    """

    def __init__(
        self,
        A: np.ndarray,
        B: np.ndarray,
        E: np.ndarray,
        C_z: np.ndarray,
        D_zu: np.ndarray,
        D_zq: np.ndarray,
        weights: MPCWeights,
        constraints: MPCConstraints,
        settings: MPCSettings | None = None,
        solver: str = "CLARABEL",
        solver_options: dict | None = None,
    ) -> None:
        if solver not in cp.installed_solvers():
            raise ParameterError(
                f"solver: received {solver!r}, allowed one of {cp.installed_solvers()}"
            )
        # The OSQP twin validates every input and provides the model, the DARE and the
        # parameter parsing; its QP matrices are not used here.
        settings = MPCSettings() if settings is None else settings
        ref = QPMPC(A, B, E, C_z, D_zu, D_zq, weights, constraints, settings)
        self._ref = ref
        self.settings = settings
        self.solver = solver
        self.solver_options = dict(solver_options or {})
        self.Ad, self.Bd, self.Ed = ref.Ad, ref.Bd, ref.Ed
        self.N = N = ref.N
        self.nx, self.nu, self.nq, self.nc = nx, nu, nq, nc = ref.nx, ref.nu, ref.nq, ref.nc
        self.u_max, self.du_max = ref.u_max, ref.du_max
        self.lqr_gain = ref.lqr_gain
        self.terminal_weight = ref.terminal_weight

        self.x0 = cp.Parameter(nx, name="x0")
        self.q_road = cp.Parameter((N + 1, nq), name="q_road")
        self.u_prev = cp.Parameter(nu, name="u_prev")
        self.du_first = cp.Parameter(nu, nonneg=True, name="du_first")

        x = cp.Variable((N + 1, nx), name="x")
        ub = cp.Variable((N, nu), name="u_scaled")  # u = ub * u_max
        u = ub @ np.diag(self.u_max)
        Lz = _psd_factor(weights.Q_z)
        Lr = _psd_factor(weights.R)
        Lp = _psd_factor(self.terminal_weight)
        Qn = self.q_road[:N]
        Z = x[:N] @ ref.C_z.T + u @ ref.D_zu.T + Qn @ ref.D_zq.T
        cost = cp.sum_squares(Z @ Lz) + cp.sum_squares(u @ Lr) + cp.sum_squares(x[N] @ Lp)
        cons = [
            x[0] == self.x0,
            x[1:] == x[:N] @ self.Ad.T + u @ self.Bd.T + Qn @ self.Ed.T,
            cp.abs(ub) <= 1.0,
        ]
        if self.du_max is not None:
            cons.append(cp.abs(u[0] - self.u_prev) <= self.du_first)
            if N > 1:
                cons.append(cp.abs(u[1:] - u[:-1]) <= np.tile(self.du_max, (N - 1, 1)))
        self._s = None
        if nc > 0:
            s = cp.Variable((N + 1, nc), nonneg=True, name="slack")
            w = 1.0 / ref.c_max
            u_ext = cp.vstack([u, np.zeros((1, nu))])
            Cn = (
                x @ (ref.C_c.T * w)
                + u_ext @ (ref.D_cu.T * w)
                + self.q_road @ (ref.D_cq.T * w)
            )
            cons.append(cp.abs(Cn) <= 1.0 + s)
            cost = cost + weights.slack_l1 * cp.sum(s) + weights.slack_l2 * cp.sum_squares(s)
            self._s = s
        self.problem = cp.Problem(cp.Minimize(cost), cons)
        if not self.problem.is_dcp(dpp=True):
            raise ParameterError("CvxMPC: the problem is not DPP; cannot use parameters")
        self._x, self._u = x, u
        self.fallback_count = 0
        self.fallback_reasons: dict[str, int] = {}
        self._plan: np.ndarray | None = None
        self._plan_shift = 0
        self._u_last: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the previous plan, the last command and the fallback counts."""
        self._plan = None
        self._plan_shift = 0
        self._u_last = None
        self.fallback_count = 0
        self.fallback_reasons = {}

    def solve(
        self,
        x0: np.ndarray,
        q0: np.ndarray,
        q_preview: np.ndarray | None = None,
        u_prev: np.ndarray | None = None,
    ) -> MPCSolution:
        """Solve one MPC step; same arguments and result as :meth:`QPMPC.solve`."""
        t0 = time.perf_counter()
        ref = self._ref
        ref._u_last = self._u_last  # share the "previous command" rule with the OSQP twin
        x0v, road, up, rate_active, _ = ref._parse(x0, q0, q_preview, u_prev)
        Q = ref._road(road)
        self.x0.value = x0v
        self.q_road.value = Q
        self.u_prev.value = up
        if self.du_max is not None:
            self.du_first.value = self.du_max if rate_active else self.u_max + self.du_max
        else:
            self.du_first.value = np.zeros(self.nu)
        N, nu, nc = self.N, self.nu, self.nc
        status = "solver error"
        iterations = 0
        try:
            with warnings.catch_warnings():
                # an inaccurate solve is reported through the status and the fallback
                warnings.simplefilter("ignore", UserWarning)
                self.problem.solve(solver=self.solver, **self.solver_options)
            status = str(self.problem.status)
            stats = self.problem.solver_stats
            iterations = int(stats.num_iters) if stats.num_iters is not None else 0
        except cp.error.SolverError as exc:
            status = f"solver error: {exc}"
        ok = status in _OPTIMAL and self._u.value is not None
        if ok:
            U = np.clip(np.asarray(self._u.value), -self.u_max, self.u_max)
            X = np.asarray(self._x.value)
            ok = bool(np.all(np.isfinite(U)) and np.all(np.isfinite(X)))
        if ok:
            if nc:
                Sl = np.maximum(np.asarray(self._s.value), 0.0)
            else:
                Sl = np.zeros((N + 1, 0))
            self._plan, self._plan_shift = U, 0
            used_fallback = False
        else:
            self.fallback_count += 1
            self.fallback_reasons[status] = self.fallback_reasons.get(status, 0) + 1
            if self._plan is not None and self._plan_shift + 1 < N:
                self._plan_shift += 1
                U = np.vstack([self._plan[1:], self._plan[-1:]])
                self._plan = U
            else:
                U = np.tile(np.clip(-self.lqr_gain @ x0v, -self.u_max, self.u_max), (N, 1))
                self._plan, self._plan_shift = None, 0
            if rate_active and self.du_max is not None:
                U = U.copy()
                U[0] = np.clip(U[0], up - self.du_max, up + self.du_max)
            X = ref._rollout(x0v, U, Q)
            Sl = np.zeros((N + 1, nc))
            if nc:
                Uext = np.vstack([U, np.zeros((1, nu))])
                C = X @ ref.C_c.T + Uext @ ref.D_cu.T + Q @ ref.D_cq.T
                Sl = np.maximum(np.abs(C) / ref.c_max - 1.0, 0.0)
            used_fallback = True
        self._u_last = U[0].copy()
        return MPCSolution(
            u0=U[0].copy(),
            u_plan=U,
            x_plan=X,
            slack_max=float(np.max(Sl)) if Sl.size else 0.0,
            status=status,
            iterations=iterations,
            solve_time=time.perf_counter() - t0,
            used_fallback=used_fallback,
            slack=Sl * ref.c_max if nc else Sl,
        )


def common_lyapunov_lmi(
    A_list: list[np.ndarray],
    margin: float = 0.0,
    solver: str = "CLARABEL",
    kappa_max: float = 1.0e6,
) -> tuple[bool, np.ndarray | None, dict]:
    r"""Common quadratic Lyapunov function with a decay margin, normalised to :math:`P \succeq I`.

    The search is :func:`ehas.solvers.lmi.common_lyapunov` (one LMI in ehas): a
    :math:`P \succ 0` with :math:`A_i^\top P + P A_i + 2\alpha P \prec 0` for every
    vertex.  A feasible :math:`P` proves :math:`V = x^\top P x` decays at least as
    :math:`e^{-2\alpha t}` for every system in the convex hull of the :math:`A_i` (and under
    arbitrary switching among them).  Here it is scaled so that its smallest eigenvalue is 1,
    and refused if its condition number exceeds ``kappa_max``.

    Parameters
    ----------
    A_list : list of (n, n) ndarray
        Vertex matrices [1/s].
    margin : float, optional
        Decay rate α ≥ 0 [1/s].
    solver : str, optional
        cvxpy SDP solver, ``"CLARABEL"`` (default) or ``"SCS"``.
    kappa_max : float, optional
        Largest condition number accepted for P (> 1).

    Returns
    -------
    feasible : bool
        True if a certificate was found, verified by eigenvalues, and is conditioned
        within ``kappa_max``.
    P : ndarray or None
        The certificate (n, n), :math:`\lambda_{min}(P) = 1`; None if infeasible.
    info : dict
        ``status`` (``"optimal"`` only when feasible), ``kappa`` (λmax/λmin of P),
        ``max_eig`` (largest eigenvalue of A_iᵀP + PA_i + 2αP per vertex, all < 0 when
        feasible), ``margin``, and ``lmi``: the info of
        :func:`~ehas.solvers.lmi.common_lyapunov`.
    """
    if not isinstance(A_list, list | tuple) or len(A_list) == 0:
        raise ParameterError(f"A_list: received {A_list!r}, allowed a non-empty list of matrices")
    if not (np.isfinite(kappa_max) and kappa_max > 1.0):
        raise ParameterError(f"kappa_max: received {kappa_max}, allowed finite > 1")
    ok, P, lmi_info = common_lyapunov(A_list, margin=margin, solver=solver)
    info: dict = {"status": lmi_info["status"], "margin": float(margin), "kappa": None,
                  "max_eig": None, "lmi": lmi_info}
    if not ok or P is None:
        info["status"] = f"infeasible (t* = {lmi_info['t_opt']:.3g} >= 0; {lmi_info['status']})"
        return False, None, info
    Pv = 0.5 * (P + P.T)
    lam = np.linalg.eigvalsh(Pv)
    Pv = Pv / lam[0]
    mats = [np.asarray(M, dtype=float) for M in A_list]
    info["kappa"] = float(lam[-1] / lam[0])
    info["max_eig"] = [
        float(np.max(np.linalg.eigvalsh(M.T @ Pv + Pv @ M + 2.0 * margin * Pv))) for M in mats
    ]
    if info["kappa"] > kappa_max:
        info["status"] = f"infeasible (condition number {info['kappa']:.3g} > {kappa_max:g})"
        return False, None, info
    info["status"] = "optimal"
    return True, Pv, info
