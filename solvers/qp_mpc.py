r"""Constrained linear MPC on a force-input model, solved by DAQP (or OSQP).

The plant is the continuous linear model

.. math::

    \dot x = A x + B u + E q,

with actuator forces :math:`u` [N] and road heights :math:`q` [m].  It is discretised by
exact zero-order hold at the MPC rate ``dt`` (for both :math:`u` and :math:`q`), and the
controller solves, at every step, the quadratic programme

.. math::

    \min_{u, x, s}\; \sum_{k=0}^{N-1} \left(z_k^\top Q_z z_k + u_k^\top R u_k\right)
        + x_N^\top P x_N + \rho_1 \sum_k \mathbf 1^\top s_k + \rho_2 \sum_k s_k^\top s_k

    z_k = C_z x_k + D_{zu} u_k + D_{zq} q_k, \qquad
    x_{k+1} = A_d x_k + B_d u_k + E_d q_k,

    |u_k| \le u_{\max}, \qquad |u_k - u_{k-1}| \le \Delta u_{\max}, \qquad
    \left|W_c (C_c x_k + D_{cu} u_k + D_{cq} q_k)\right| \le 1 + s_k, \quad s_k \ge 0,

with :math:`W_c = \mathrm{diag}(1/c_{\max})`, so that the slack :math:`s_k` is dimensionless
(a fraction of the limit) and one exact-penalty weight :math:`\rho_1` serves constraints of
different units.  The soft constraints are imposed at :math:`k = 0 .. N`; at :math:`k = N`
the feedthrough :math:`D_{cu} u_N` is left out (there is no :math:`u_N`).  The terminal
weight :math:`P` is the solution of the discrete algebraic Riccati equation of the same
stage weights, with the cross term :math:`S = C_z^\top Q_z D_{zu}`, so that with the
constraints inactive and :math:`q = 0` the first move equals the discrete LQR
:math:`u_0 = -K x_0` (:func:`discrete_lqr`).

The road over the horizon is held at the measured :math:`q_0` by default; with
``MPCSettings(preview=True)`` the caller supplies :math:`q_0 .. q_N`.

The QP is built once.  Its vectors are affine in the parameter
:math:`\theta = (x_0, q_{0..N}, u_{-1})`; the maps are precomputed, so each step costs a few
matrix-vector products, one update of the solver's vectors and a warm-started solve.

The shipped route (``MPCSettings(solver="daqp")``)
--------------------------------------------------
The same optimisation, made small:

* condensed: the states are eliminated, :math:`X = \Phi x_0 + \Gamma U + \Psi Q`;
* the hard input limits are variable bounds (DAQP's simple bounds), not rows;
* no row that cannot bind: a soft row whose coefficients on the inputs are all zero (the
  stroke and tyre limits at :math:`k = 0`, fixed by the measured :math:`x_0`) and its
  slack are dropped: the slack is a constant of the cost, the minimiser is the same;
* the soft limits are DAQP soft rows with the linear weight :math:`\rho_1` and DAQP's
  quadratic parameter ``rho = 1/(2 ρ₂)``: DAQP's cost of a violation :math:`s` is then
  :math:`\rho_1 s + \rho_2 s^2`, the exact penalty of the slacks above (checked against
  the explicit-slack QP solved by Clarabel, tests/solvers/test_cvx.py), with no slack
  variable.  Upper and lower sides have separate slacks, which is the same penalty: the
  two sides cannot be violated at once.

Full car (N = 20): 80 variables, 80 bounds and 160 soft rows, against 248 variables and
584 rows of the OSQP route.

Move blocking (``MPCSettings.input_blocks``, DAQP route): the input is held over blocks
of steps, :math:`U = M V` with one input vector per block, so a long horizon at a fast
rate keeps a small QP (N = 100 at 1 ms in 20 blocks: 80 variables).  With
``constraint_stride`` s the soft limits are imposed at k = s, 2s, … and at k = N only.
Both change the optimisation (fewer degrees of freedom, fewer rows): the unconstrained
first move is then no longer the discrete LQR's.  :meth:`QPMPC.daqp_data` returns the QP
DAQP solves (without blocking), :meth:`QPMPC.first_move_map` its unconstrained first move.

Runtime route: :meth:`QPMPC.attach_step` hands the DAQP route's step to a backend
(:class:`StepBackend`; the exported C through ``ctypes``,
:func:`ehas.design.codegen.attach_runtime`, the default of the full-car controllers when a
compiler is found).  :meth:`QPMPC.solve` then checks the inputs, calls the backend (which
does the vectors, the warm-started solve and the fallback), counts the fallbacks and gives
the same :class:`MPCSolution`; :attr:`QPMPC.runtime` says which route runs.

DAQP is a dual active-set method: the inputs are scaled by
:math:`u_{\max}` (so that the bounds are ±1), the working set of the previous step is the
warm start, and a step ends on an exact active set (first move within 1e-5 N of a
Clarabel solve at 1e-10).  :meth:`QPMPC.qp_matrices` returns this reduced QP with its
slacks made explicit.

The OSQP route (``solver="osqp"``) is the QP of ehas 0.1: every slack a variable, every row
kept.    Inside the QP the inputs are scaled by :math:`u_{\max}`
(a well-conditioned Hessian whatever the force units) and the slacks by :math:`1/\rho_1`
(unit linear cost, so the ADMM duals stay O(1): on one bump step this took OSQP from
>20000 to ~300 iterations).  OSQP's infeasibility detection is switched off: the QP is
feasible and bounded by construction, and at tight tolerances it raised false
"primal infeasible" certificates.  :meth:`QPMPC.qp_matrices` returns the unscaled QP.

It has two forms, built from the same data:

* ``"sparse"``: states, inputs and slacks are variables, the dynamics are equality rows;
* ``"condensed"``: the states are eliminated, :math:`X = \Phi x_0 + \Gamma U + \Psi Q`,
  leaving inputs and slacks (dense Hessian and dense constraint rows).

Measured with ``benchmarks/bench_mpc_qp.py`` (hand-built full car: 14 states, 4 inputs,
11 outputs, 8 soft limits; held road; 200 closed-loop steps on a random road with an 8 cm
bump; OSQP 1.1.3, eps 1e-4, warm start, check_termination 5; shared 2-core machine, load
average ~1.5), per-step median / p99 wall time, median OSQP iterations, fallbacks:

=========  ================================  ================================
form       N = 20                            N = 50
=========  ================================  ================================
sparse     5.9 ms / 159 ms, 175 it, 29 fb    14.2 ms / 309 ms, 165 it, 29 fb
condensed  0.84 ms / 67 ms, 20 it, 0 fb      5.3 ms / 537 ms, 20 it, 0 fb
cvxpy      8.6 ms (10x condensed)            19.1 ms (3.6x condensed)
=========  ================================  ================================

(The sparse form's fallbacks are "maximum iterations reached" or "solved inaccurate".)
Under heavier load (average ~4.5) the same run gave condensed 0.94-1.7 ms at N = 20, so
the figures move by up to 2x.  Of the OSQP forms the **condensed one is the default**: with
the states eliminated, ADMM needs ~8x fewer iterations on this stiff model (wheel-hop poles, stiff
tyres, states of very different scales), which outweighs its denser KKT factor at both
horizons, and it had no fallback.  The p99 comes from the ~40 steps where the bump drives
a soft limit into violation (slack > 0): ADMM then needs 1000-2500 iterations.  For hard
real time, lower ``max_iter`` and rely on the fallback.

Iteration cap and time budget: ``MPCSettings.max_iter`` and ``time_budget`` (default half
the MPC step) are handed to the solver; a solve that reaches either, or whose CPU time
exceeds the budget, is not used.

A solve whose status is not ``solved`` (iteration limit, numerical trouble) never raises:
the controller falls back to the previous plan shifted by one step, if there is one left,
else to the saturated LQR :math:`u = \mathrm{clip}(-K x_0)`; the event is counted in
:attr:`QPMPC.fallback_count` and its reason in :attr:`QPMPC.fallback_reasons`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import NamedTuple, Protocol

import daqp
import numpy as np
import osqp
import scipy.sparse as sp

from ehas.errors import DesignError, ParameterError
from ehas.solvers.linalg import dlqr, zoh
from ehas.validation import in_range, integer_at_least, non_negative, positive

__all__ = [
    "MPCWeights",
    "MPCConstraints",
    "MPCSettings",
    "MPCSolution",
    "QPData",
    "DAQPData",
    "BackendStep",
    "StepBackend",
    "BACKEND_OUTCOMES",
    "QPMPC",
    "discretize_zoh",
    "discrete_lqr",
    "stage_weights",
]

_FORMS = ("sparse", "condensed")
_SOLVERS = ("daqp", "osqp")
_DAQP_INF = 1.0e30  # DAQP's "no bound"
_OSQP_INF = osqp.constant("OSQP_INFTY")  # OSQP's "no bound" (1e30)
_OSQP_REJECTED = "QP data rejected (non-finite or lower bound above upper)"
"""The fallback reason of a step whose vectors OSQP's data check would refuse."""


def _osqp_accepts(q: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> bool:
    """OSQP's check of updated vectors: a finite linear term and, after its clip of the
    bounds at ±OSQP_INFTY (1e30), lower ≤ upper.  A state far outside the model's range
    (e.g. 1e150 m) breaks it.  OSQP's ``update`` does not raise on a refusal: it prints an
    error and keeps the old data."""
    return bool(np.isfinite(q).all()
                and (np.maximum(lower, -_OSQP_INF) <= np.minimum(upper, _OSQP_INF)).all())


_DAQP_STATUS = {
    1: "solved",
    2: "solved",  # optimal with soft constraints violated (the exact penalty at work)
    -1: "primal infeasible",
    -2: "cycling",
    -3: "unbounded",
    -4: "iteration limit reached",
    -5: "nonconvex",
    -6: "initial working set overdetermined",
    -7: "time limit reached",
}


# ----------------------------------------------------------------------------- helpers
_FLOAT = np.dtype(float)
"""The dtype of a step's inputs that :meth:`QPMPC._parse` takes without conversion."""


def _as_matrix(name: str, value: object, shape: tuple[int | None, int | None]) -> np.ndarray:
    """Return ``value`` as a finite float 2-D array with the given shape (None: any)."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"{name}: cannot convert {value!r} to a float matrix") from exc
    if arr.ndim == 0 and shape == (1, 1):
        arr = arr.reshape(1, 1)
    if arr.ndim != 2:
        raise ParameterError(f"{name}: expected a 2-D matrix, received shape {arr.shape}")
    for axis, want in enumerate(shape):
        if want is not None and arr.shape[axis] != want:
            raise ParameterError(
                f"{name}: received shape {arr.shape}, expected {shape} (None = any)"
            )
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"{name}: contains NaN or inf; all entries must be finite")
    return arr


def _as_vector(name: str, value: object, size: int | None = None, *,
               finite: bool = True) -> np.ndarray:
    """Return ``value`` as a finite float 1-D array (a scalar broadcasts to ``size``);
    ``finite=False`` leaves the finiteness to the caller (:meth:`QPMPC._parse` checks every
    input of a step at once)."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"{name}: cannot convert {value!r} to a float vector") from exc
    if arr.ndim == 0:
        arr = np.full(1 if size is None else size, float(arr))
    if arr.ndim != 1:
        raise ParameterError(f"{name}: expected a 1-D vector, received shape {arr.shape}")
    if size is not None and arr.size != size:
        raise ParameterError(f"{name}: received length {arr.size}, expected {size}")
    if finite:
        _check_finite(name, arr)
    return arr


def _check_finite(name: str, arr: np.ndarray) -> None:
    if not np.isfinite(arr).all():
        raise ParameterError(f"{name}: received {arr}, all entries must be finite")


def _frozen(arr: np.ndarray) -> np.ndarray:
    out = np.array(arr, dtype=float)
    out.flags.writeable = False
    return out


def _limits(name: str, value: object, allowed: str) -> np.ndarray:
    """``value`` as a 1-D array of finite limits > 0 (a scalar is one entry); anything else,
    a text, a truth value, a complex number, a missing (None) entry, a matrix or a ragged
    nesting among them, is refused by ``name`` with what is ``allowed``."""
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError):  # a ragged nesting
        raw = None
    if (raw is None or raw.dtype.kind not in "iuf" or raw.ndim > 1
            or any(isinstance(v, bool | np.bool_) for v in np.ravel(np.asarray(value, object)))
            or not np.all(np.isfinite(raw)) or np.any(raw <= 0)):
        raise ParameterError(f"{name}: received {value}, allowed {allowed}")
    return np.atleast_1d(raw.astype(float))


def _check_psd(name: str, M: np.ndarray, strict: bool) -> None:
    if M.shape[0] != M.shape[1]:
        raise ParameterError(f"{name}: must be square, received shape {M.shape}")
    scale = max(1.0, float(np.max(np.abs(M), initial=0.0)))  # 0 x 0: no entry
    if not np.allclose(M, M.T, rtol=1e-10, atol=1e-12 * scale):
        raise ParameterError(f"{name}: must be symmetric, received {M}")
    lam_min = float(np.min(np.linalg.eigvalsh(M))) if M.size else 1.0
    if strict and lam_min <= 0.0:
        raise ParameterError(
            f"{name}: must be positive definite, received smallest eigenvalue {lam_min:.3e}"
        )
    if not strict and lam_min < -1e-10 * scale:
        raise ParameterError(
            f"{name}: must be positive semidefinite, received smallest eigenvalue {lam_min:.3e}"
        )


# ----------------------------------------------------------------------------- settings
@dataclass(frozen=True)
class MPCWeights:
    """Weights of the MPC cost (see the module docstring for the cost)."""

    Q_z: np.ndarray
    """Weight on the performance outputs z, (nz, nz), symmetric PSD, in 1/(unit of z)²."""
    R: np.ndarray
    """Weight on the actuator forces, (nu, nu), symmetric positive definite, in 1/N²."""
    slack_l1: float = 1.0e4
    """Exact-penalty (linear) weight ρ₁ on the dimensionless slacks; must exceed the largest
    constraint multiplier of the hard problem for the soft constraints to be exact."""
    slack_l2: float = 1.0e1
    """Small quadratic weight ρ₂ on the slacks (keeps the QP strictly convex), ≥ 0."""

    def __post_init__(self) -> None:
        Q = _as_matrix("MPCWeights.Q_z", self.Q_z, (None, None))
        R = _as_matrix("MPCWeights.R", self.R, (None, None))
        _check_psd("MPCWeights.Q_z", Q, strict=False)
        _check_psd("MPCWeights.R", R, strict=True)
        positive("MPCWeights", "slack_l1", self.slack_l1)
        non_negative("MPCWeights", "slack_l2", self.slack_l2)
        object.__setattr__(self, "Q_z", _frozen(0.5 * (Q + Q.T)))
        object.__setattr__(self, "R", _frozen(0.5 * (R + R.T)))
        object.__setattr__(self, "slack_l1", float(self.slack_l1))
        object.__setattr__(self, "slack_l2", float(self.slack_l2))


@dataclass(frozen=True)
class MPCConstraints:
    """Constraints of the MPC: hard input limits, optional rate limit, soft output limits."""

    u_max: np.ndarray | float
    """Hard actuator limit |u_k| ≤ u_max [N], per input (a scalar applies to every input)."""
    du_max: np.ndarray | float | None = None
    """Optional rate limit |u_k − u_{k−1}| ≤ du_max [N per MPC step]; None: no limit."""
    C_c: np.ndarray | None = None
    """State map of the soft constrained outputs c = C_c x + D_cu u + D_cq q, (nc, nx)."""
    D_cu: np.ndarray | None = None
    """Input feedthrough of c, (nc, nu); None: zero."""
    D_cq: np.ndarray | None = None
    """Road feedthrough of c, (nc, nq); None: zero."""
    c_max: np.ndarray | float | None = None
    """Limits |c| ≤ c_max (units of c, > 0), required with C_c."""

    def __post_init__(self) -> None:
        u_max = _limits("MPCConstraints.u_max", self.u_max, "finite values > 0")
        object.__setattr__(self, "u_max", _frozen(u_max))
        if self.du_max is not None:
            du = _limits("MPCConstraints.du_max", self.du_max, "None or finite > 0")
            object.__setattr__(self, "du_max", _frozen(du))
        if self.C_c is None:
            for name in ("D_cu", "D_cq", "c_max"):
                if getattr(self, name) is not None:
                    raise ParameterError(
                        f"MPCConstraints.{name}: received a value without C_c; give C_c too"
                    )
            return
        C_c = _as_matrix("MPCConstraints.C_c", self.C_c, (None, None))
        nc = C_c.shape[0]
        object.__setattr__(self, "C_c", _frozen(C_c))
        if self.c_max is None:
            raise ParameterError("MPCConstraints.c_max: received None, required with C_c")
        c_max = _as_vector("MPCConstraints.c_max", self.c_max, nc)
        if np.any(c_max <= 0):
            raise ParameterError(f"MPCConstraints.c_max: received {c_max}, allowed values > 0")
        object.__setattr__(self, "c_max", _frozen(c_max))
        for name in ("D_cu", "D_cq"):
            val = getattr(self, name)
            if val is not None:
                object.__setattr__(
                    self, name, _frozen(_as_matrix(f"MPCConstraints.{name}", val, (nc, None)))
                )


@dataclass(frozen=True)
class MPCSettings:
    """Numerical settings of the MPC."""

    dt: float = 0.005
    """MPC sampling period [s], > 0 (zero-order hold of u and q)."""
    horizon: int = 20
    """Prediction horizon N [steps], 1 ≤ N ≤ 100 (the QP is assembled from dense blocks)."""
    solver: str = "daqp"
    """QP route: "daqp" (the reduced condensed QP, dense, DAQP active set, warm-started
    working set, soft limits as DAQP soft rows) or "osqp" (the per-step-slack QP of
    ``form``, solved by OSQP; the route of ehas 0.1)."""
    form: str = "condensed"
    """OSQP route only: "sparse" (states as variables) or "condensed" (states eliminated)."""
    eps_abs: float = 1.0e-4
    """OSQP absolute tolerance, in (0, 1)."""
    eps_rel: float = 1.0e-4
    """OSQP relative tolerance, in [0, 1)."""
    max_iter: int = 4000
    """Hard iteration cap, ≥ 1 (OSQP ADMM iterations or DAQP active-set changes); reaching
    it triggers the counted fallback."""
    time_budget: float | None = None
    """Hard time budget of one solve [s], > 0; None: half of ``dt``.  The solver stops at
    it (DAQP ``time_limit``, OSQP ``time_limit``), and a solve whose CPU time exceeds it is
    discarded: the counted fallback applies, so a step never overruns the MPC period (on
    a shared host the wall time also holds preemption by other processes)."""
    check_termination: int = 5
    """OSQP checks convergence every this many iterations, ≥ 1 (OSQP's own default is 25;
    5 saves ~10 of the ~25 iterations of a warm-started step, see the module docstring)."""
    warm_start: bool = True
    """Warm-start OSQP from the previous solution."""
    polish: bool = False
    """Polish the OSQP solution (active-set refinement; more accurate, slower)."""
    preview: bool = False
    """True: the caller supplies the road q_0..q_N over the horizon; False: q held at q_0."""
    input_blocks: tuple[int, ...] | None = None
    """DAQP route only: move blocking, the lengths of the input blocks (each ≥ 1, summing
    to ``horizon``); the input is held over each block, so the QP has one input vector per
    block.  None: one per step (no blocking)."""
    constraint_stride: int = 1
    """DAQP route only: the soft limits are imposed at the steps k = stride, 2·stride, …
    and at k = N (1: every step)."""

    def __post_init__(self) -> None:
        positive("MPCSettings", "dt", self.dt, unit="s")
        if (
            isinstance(self.horizon, bool)
            or not isinstance(self.horizon, int | np.integer)
            or not 1 <= self.horizon <= 100
        ):
            raise ParameterError(
                f"MPCSettings.horizon: received {self.horizon!r}, allowed integer in [1, 100]"
            )
        if self.form not in _FORMS:
            raise ParameterError(f"MPCSettings.form: received {self.form!r}, allowed {_FORMS}")
        if self.solver not in _SOLVERS:
            raise ParameterError(
                f"MPCSettings.solver: received {self.solver!r}, allowed {_SOLVERS}")
        if self.time_budget is not None:
            positive("MPCSettings", "time_budget", self.time_budget, unit="s")
        in_range("MPCSettings", "eps_abs", self.eps_abs, 0.0, 1.0, low_open=True, high_open=True)
        in_range("MPCSettings", "eps_rel", self.eps_rel, 0.0, 1.0, high_open=True)
        integer_at_least("MPCSettings", "max_iter", self.max_iter, 1)
        integer_at_least("MPCSettings", "check_termination", self.check_termination, 1)
        for name in ("warm_start", "polish", "preview"):
            if not isinstance(getattr(self, name), bool):
                raise ParameterError(
                    f"MPCSettings.{name}: received {getattr(self, name)!r}, allowed True/False"
                )
        object.__setattr__(self, "dt", float(self.dt))
        object.__setattr__(self, "horizon", int(self.horizon))
        object.__setattr__(self, "max_iter", int(self.max_iter))
        integer_at_least("MPCSettings", "constraint_stride", self.constraint_stride, 1)
        object.__setattr__(self, "constraint_stride", int(self.constraint_stride))
        if self.input_blocks is not None:
            blocks = tuple(self.input_blocks)
            if (not blocks or any(isinstance(b, bool) or not isinstance(b, int | np.integer)
                                  or b < 1 for b in blocks) or sum(blocks) != self.horizon):
                raise ParameterError(
                    f"MPCSettings.input_blocks: received {self.input_blocks!r}, allowed None "
                    f"or integers >= 1 summing to the horizon {self.horizon}")
            object.__setattr__(self, "input_blocks", tuple(int(b) for b in blocks))
        if self.solver != "daqp" and (self.input_blocks is not None
                                      or self.constraint_stride != 1):
            raise ParameterError(
                f"MPCSettings.solver: received {self.solver!r} with input_blocks or "
                "constraint_stride; allowed: 'daqp' (the OSQP route keeps ehas 0.1's QP)")
        if self.time_budget is not None:
            object.__setattr__(self, "time_budget", float(self.time_budget))

    @property
    def solve_budget(self) -> float:
        """The time budget in force [s]: ``time_budget``, or half of ``dt`` when None."""
        return 0.5 * self.dt if self.time_budget is None else self.time_budget


class MPCSolution:
    """Result of one MPC step.

    The controller applies ``u0``; the predicted states and the slacks along the plan are
    diagnostics, computed on first access (from the solution's own plan, so they are the
    same numbers as if computed at once).  Keeping them out of the step removes about
    half of the step's time on the shipped route (the DAQP solve itself is ~12 µs of a
    ~150 µs step; the rest was Python array work).

    Attributes
    ----------
    u0 : (nu,) ndarray
        Command to apply now [N].
    u_plan : (N, nu) ndarray
        Planned inputs u_0..u_{N-1} [N].
    status : str
        Solver status text ("solved", "maximum iterations reached", ...).
    iterations : int
        Solver iterations.
    solve_time : float
        Wall time of the step (update, solve, extraction of the plan) [s].
    used_fallback : bool
        True if the solver failed and u0 comes from the fallback.
    """

    __slots__ = ("u0", "u_plan", "status", "iterations", "solve_time", "used_fallback",
                 "_x_plan", "_slack", "_slack_max", "_source", "_x0", "_road", "_w", "_theta")

    def __init__(self, u0: np.ndarray, u_plan: np.ndarray, x_plan: np.ndarray | None = None,
                 slack_max: float | None = None, status: str = "", iterations: int = 0,
                 solve_time: float = 0.0, used_fallback: bool = False,
                 slack: np.ndarray | None = None) -> None:
        if x_plan is None or slack_max is None:
            raise ValueError("MPCSolution: give x_plan and slack_max")
        self.u0, self.u_plan, self.status = u0, u_plan, status
        self.iterations, self.solve_time = iterations, solve_time
        self.used_fallback = used_fallback
        self._x_plan, self._slack_max = x_plan, slack_max
        self._slack = np.zeros((0, 0)) if slack is None else slack
        self._source = None

    @classmethod
    def _of_step(cls, source: QPMPC, u0: np.ndarray, U: np.ndarray, status: str,
                 iterations: int, used_fallback: bool, x0: np.ndarray, road: np.ndarray,
                 w: np.ndarray | None, theta_red: np.ndarray, t0: float) -> MPCSolution:
        """A step's solution whose diagnostics are ``source._diagnostics(x0, U, road, w,
        theta_red)``, computed on first access.  The inputs are held in the solution's own
        slots (no closure, no tuple): the solution is the step's only new object that the
        garbage collector tracks (NumPy arrays are not tracked), so a caller that keeps
        every solution sets off a collection every ~700 steps (CPython's threshold), not
        every ~80 as with a closure and its cells.  ``solve_time`` is taken last."""
        sol = cls.__new__(cls)
        sol.u0, sol.u_plan, sol.status = u0, U, status
        sol.iterations, sol.used_fallback = iterations, used_fallback
        sol._x_plan = sol._slack = sol._slack_max = None
        sol._source, sol._x0, sol._road, sol._w, sol._theta = source, x0, road, w, theta_red
        sol.solve_time = time.perf_counter() - t0
        return sol

    def _fill(self) -> None:
        if self._source is not None:
            self._x_plan, self._slack, self._slack_max = self._source._diagnostics(
                self._x0, self.u_plan, self._road, self._w, self._theta)
            self._source = self._x0 = self._road = self._w = self._theta = None

    @property
    def x_plan(self) -> np.ndarray:
        """Predicted states x_0..x_N, (N+1, nx)."""
        self._fill()
        return self._x_plan

    @property
    def slack(self) -> np.ndarray:
        """Slacks in the units of c, (N+1, nc): |c_k| ≤ c_max + slack_k along the plan."""
        self._fill()
        return self._slack

    @property
    def slack_max(self) -> float:
        """Largest soft-constraint slack, as a fraction of its limit c_max (0: all satisfied)."""
        self._fill()
        return self._slack_max


class QPData(NamedTuple):
    """A QP ``min ½ wᵀ P w + qᵀ w  s.t.  l ≤ A w ≤ u`` in physical variables.

    The variable is ``w = [x_1..x_N, u_0..u_{N-1}, s_0..s_N]`` (sparse form) or
    ``w = [u_0..u_{N-1}, s_0..s_N]`` (condensed form), forces in N.
    """

    P: sp.csc_matrix
    q: np.ndarray
    A: sp.csc_matrix
    l: np.ndarray  # noqa: E741  (OSQP's own name for the lower bound)
    u: np.ndarray


@dataclass(frozen=True)
class DAQPData:
    r"""The shipped route's QP exactly as the controller hands it to DAQP, per step.

    Variables ``x̄ = U / d`` (``d = input_scale``), the inputs scaled so that their bounds are
    ±1.  With the parameter ``θ = (x_0, road, u_prev)`` of :meth:`QPMPC.theta` (``road`` is
    ``q_0`` (nq) with a held road, ``q_0..q_N`` ((N+1)·nq, row by row) with preview; ``u_prev``
    the previous command, zero before the first step after a reset)::

        min ½ x̄ᵀ H x̄ + fᵀ x̄,   f = f_const + f_theta θ
        lower ≤ [x̄; A x̄] ≤ upper,   lower = lower_const + lower_theta θ (the same for upper)

    The first ``n`` entries of ``lower``/``upper`` are simple bounds, the rest are the rows
    of ``A``: the rate rows (``rate_rows`` of them, first; set to ±``DAQP_INF`` while the
    rate limit is inactive) and the soft rows (``sense`` 8, DAQP's soft flag, with the
    weights ``soft``).  Every array is a copy of what the controller's DAQP workspace was
    set up with (:meth:`QPMPC.daqp_data`).
    """

    H: np.ndarray
    """Hessian of the scaled inputs (n, n), symmetric positive definite."""
    f_const: np.ndarray
    """Constant part of the linear term (n,)."""
    f_theta: np.ndarray
    """Linear term's map from θ (n, n_theta)."""
    A: np.ndarray
    """General constraint rows (m − n, n)."""
    lower_const: np.ndarray
    """Constant part of the lower bounds (m,)."""
    upper_const: np.ndarray
    """Constant part of the upper bounds (m,)."""
    lower_theta: np.ndarray
    """Lower bounds' map from θ (m, n_theta)."""
    upper_theta: np.ndarray
    """Upper bounds' map from θ (m, n_theta)."""
    sense: np.ndarray
    """DAQP constraint types (m,), int32 (0 inequality, 8 soft)."""
    soft: dict[str, np.ndarray]
    """DAQP soft-constraint weights ``rho_l``, ``rho_u``, ``w_l``, ``w_u`` (m each)."""
    settings: dict[str, float | int]
    """DAQP settings in force in the controller's workspace (every field, as DAQP's
    ``Model.settings`` gives them)."""
    input_scale: np.ndarray
    """d (n,): U = d · x̄ [N]."""
    rate_rows: int
    """Number of rate rows (the first general rows); 0 without a rate limit."""
    lqr_gain: np.ndarray
    """K (nu, nx) of the fallback u = clip(−K x_0)."""
    u_max: np.ndarray
    """Hard input limit (nu,) [N]."""
    du_max: np.ndarray | None
    """Rate limit (nu,) [N per step], or None."""
    time_budget: float
    """Time budget of one solve [s] (:attr:`MPCSettings.solve_budget`)."""
    nx: int
    nu: int
    nq: int
    horizon: int
    preview: bool
    input_blocks: tuple[int, ...] | None = None
    """Move blocking (:attr:`MPCSettings.input_blocks`): the variables are the scaled inputs
    of the blocks, step k holding its block's; None: one input per step."""


BACKEND_OUTCOMES = ("solved", "solver exit flag", "time budget exceeded",
                    "non-finite solution", "injected failure")
"""What a step backend's solve came to (:attr:`BackendStep.outcome`), in the order the
Python route checks them: the QP's move applied, DAQP's exit flag ≤ 0, the solve's CPU
time over the budget, a failure injected (``fail_status``), a non-finite solution."""


class BackendStep(NamedTuple):
    """One step of the shipped route run by a step backend (:meth:`QPMPC.attach_step`):
    the whole step, fallback included, as :meth:`QPMPC.solve` does it in Python."""

    u0: np.ndarray
    """The move applied [N] (nu,)."""
    u_plan: np.ndarray
    """The plan u_0..u_{N-1} [N] (N, nu): the QP's, the shifted plan or the saturated LQR
    move held; its first row is ``u0``."""
    outcome: str
    """One of :data:`BACKEND_OUTCOMES`."""
    exitflag: int
    """DAQP's exit flag."""
    iterations: int
    """DAQP's iterations."""


class StepBackend(Protocol):
    """The shipped DAQP step run elsewhere (the exported C through ``ctypes``,
    :func:`ehas.design.codegen.compiled_runtime`), from the data of
    :meth:`QPMPC.daqp_data`.  It holds the warm start, the plan, the previous command and
    its fallback (the shifted plan, then the saturated LQR) itself; :class:`QPMPC` keeps
    the counts, the statuses and the diagnostics."""

    name: str
    """The route's name (``"c"``), :attr:`QPMPC.runtime`."""

    def reset(self) -> None:
        """Cold start: no warm start, no plan, no previous command."""

    def step(self, x0: np.ndarray, road: np.ndarray, u_prev: np.ndarray | None,
             injected: bool) -> BackendStep:
        """One step: state ``x0`` (nx), ``road`` (nq held, or (N+1, nq) with preview),
        the previous command (None: the last step's move) and whether the solve is made to
        fail (a fault scenario)."""


# ----------------------------------------------------------------------------- functions
def discretize_zoh(
    A: np.ndarray, B: np.ndarray, E: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r"""Exact zero-order-hold discretisation of :math:`\dot x = A x + B u + E q`.

    .. math::

        \exp\left(\begin{bmatrix} A & B & E \\ 0 & 0 & 0 \\ 0 & 0 & 0\end{bmatrix} dt\right)
        = \begin{bmatrix} A_d & B_d & E_d \\ 0 & I & 0 \\ 0 & 0 & I\end{bmatrix}

    Parameters
    ----------
    A : (nx, nx) array_like
        State matrix [1/s].
    B : (nx, nu) array_like
        Input matrix (state units per N per s).
    E : (nx, nq) array_like
        Road-input matrix (state units per m per s).
    dt : float
        Sampling period [s], > 0.

    Returns
    -------
    Ad, Bd, Ed : ndarray
        Discrete matrices, with u and q held constant over each period.
    """
    A = _as_matrix("A", A, (None, None))
    B = _as_matrix("B", B, (A.shape[0], None))
    E = _as_matrix("E", E, (A.shape[0], None))
    nu = B.shape[1]
    Ad, BEd = zoh(A, np.hstack([B, E]), dt)
    return Ad, BEd[:, :nu].copy(), BEd[:, nu:].copy()


def stage_weights(
    C_z: np.ndarray, D_zu: np.ndarray, Q_z: np.ndarray, R: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r"""State, input and cross weights of the stage cost :math:`z^\top Q_z z + u^\top R u`.

    With :math:`z = C_z x + D_{zu} u`: :math:`Q_x = C_z^\top Q_z C_z`,
    :math:`R_u = R + D_{zu}^\top Q_z D_{zu}`, :math:`S = C_z^\top Q_z D_{zu}`.

    Returns
    -------
    Qx, Ru, S : ndarray
    """
    Qx = C_z.T @ Q_z @ C_z
    Ru = R + D_zu.T @ Q_z @ D_zu
    S = C_z.T @ Q_z @ D_zu
    return 0.5 * (Qx + Qx.T), 0.5 * (Ru + Ru.T), S


def discrete_lqr(
    Ad: np.ndarray,
    Bd: np.ndarray,
    Qx: np.ndarray,
    R: np.ndarray,
    S: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    r"""Discrete infinite-horizon LQR with a cross term.

    Minimises :math:`\sum_k x_k^\top Q_x x_k + 2 x_k^\top S u_k + u_k^\top R u_k` subject to
    :math:`x_{k+1} = A_d x_k + B_d u_k`.  :math:`P` solves the DARE
    (``scipy.linalg.solve_discrete_are`` with ``s=S``) and

    .. math:: K = (R + B_d^\top P B_d)^{-1}(B_d^\top P A_d + S^\top), \qquad u = -K x.

    Parameters
    ----------
    Ad, Bd : ndarray
        Discrete model, (nx, nx) and (nx, nu).
    Qx : ndarray
        State weight (nx, nx), symmetric.
    R : ndarray
        Input weight (nu, nu), symmetric positive definite (includes any feedthrough part).
    S : ndarray, optional
        Cross weight (nx, nu); None: zero.

    Returns
    -------
    K : ndarray
        Gain (nu, nx), u = −K x.
    P : ndarray
        DARE solution (nx, nx), the infinite-horizon cost-to-go x'Px.

    Raises
    ------
    ParameterError
        A matrix of the wrong shape (``Ad`` not square, the others not matching it) or with
        a non-finite entry.
    DesignError
        If the DARE has no stabilising solution.
    """
    Ad = _as_matrix("Ad", Ad, (None, None))
    nx = Ad.shape[0]
    Ad = _as_matrix("Ad", Ad, (nx, nx))  # square: the state maps to itself
    Bd = _as_matrix("Bd", Bd, (nx, None))
    nu = Bd.shape[1]
    Qx = _as_matrix("Qx", Qx, (nx, nx))
    R = _as_matrix("R", R, (nu, nu))
    S = np.zeros((nx, nu)) if S is None else _as_matrix("S", S, (nx, nu))
    return dlqr(Ad, Bd, Qx, R, S, name="discrete_lqr")


# ----------------------------------------------------------------------------- controller
class QPMPC:
    """Constrained linear MPC solved by OSQP (see the module docstring).

    Parameters
    ----------
    A, B, E : ndarray
        Continuous model ẋ = A x + B u + E q, (nx, nx), (nx, nu), (nx, nq).
    C_z, D_zu, D_zq : ndarray
        Performance outputs z = C_z x + D_zu u + D_zq q, (nz, nx), (nz, nu), (nz, nq).
    weights : MPCWeights
        Cost weights; Q_z is (nz, nz), R is (nu, nu).
    constraints : MPCConstraints
        Input, rate and soft output limits.
    settings : MPCSettings, optional
        Sampling period, horizon, QP form and OSQP settings.

    Attributes
    ----------
    Ad, Bd, Ed : ndarray
        ZOH-discretised model at ``settings.dt``.
    lqr_gain : ndarray
        Discrete LQR gain K (nu, nx) of the same weights, u = −K x.
    terminal_weight : ndarray
        DARE solution P used as the terminal cost.
    fallback_count : int
        Number of steps that used the fallback since construction or :meth:`reset`.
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
    ) -> None:
        settings = MPCSettings() if settings is None else settings
        if not isinstance(weights, MPCWeights):
            raise ParameterError(f"weights: received {type(weights).__name__}, need MPCWeights")
        if not isinstance(constraints, MPCConstraints):
            raise ParameterError(
                f"constraints: received {type(constraints).__name__}, need MPCConstraints"
            )
        if not isinstance(settings, MPCSettings):
            raise ParameterError(f"settings: received {type(settings).__name__}, need MPCSettings")
        A = _as_matrix("A", A, (None, None))
        nx = A.shape[0]
        if A.shape != (nx, nx):
            raise ParameterError(f"A: must be square, received shape {A.shape}")
        B = _as_matrix("B", B, (nx, None))
        E = _as_matrix("E", E, (nx, None))
        nu, nq = B.shape[1], E.shape[1]
        C_z = _as_matrix("C_z", C_z, (None, nx))
        nz = C_z.shape[0]
        D_zu = _as_matrix("D_zu", D_zu, (nz, nu))
        D_zq = _as_matrix("D_zq", D_zq, (nz, nq))
        if weights.Q_z.shape != (nz, nz):
            raise ParameterError(f"weights.Q_z: received shape {weights.Q_z.shape}, need {nz}²")
        if weights.R.shape != (nu, nu):
            raise ParameterError(f"weights.R: received shape {weights.R.shape}, need {nu}²")
        u_max = constraints.u_max
        if u_max.size == 1:
            u_max = np.full(nu, float(u_max[0]))
        if u_max.size != nu:
            raise ParameterError(f"constraints.u_max: received length {u_max.size}, need {nu}")
        du_max = constraints.du_max
        if du_max is not None:
            du_max = np.full(nu, float(du_max[0])) if du_max.size == 1 else du_max
            if du_max.size != nu:
                raise ParameterError(
                    f"constraints.du_max: received length {du_max.size}, need {nu}"
                )
        if constraints.C_c is not None:
            C_c = constraints.C_c
            if C_c.shape[1] != nx:
                raise ParameterError(
                    f"constraints.C_c: received shape {C_c.shape}, need (nc, {nx})"
                )
            nc = C_c.shape[0]
            D_cu = np.zeros((nc, nu)) if constraints.D_cu is None else constraints.D_cu
            D_cq = np.zeros((nc, nq)) if constraints.D_cq is None else constraints.D_cq
            if D_cu.shape != (nc, nu):
                raise ParameterError(f"constraints.D_cu: received {D_cu.shape}, need ({nc}, {nu})")
            if D_cq.shape != (nc, nq):
                raise ParameterError(f"constraints.D_cq: received {D_cq.shape}, need ({nc}, {nq})")
            c_max = constraints.c_max
        else:
            nc = 0
            C_c, D_cu, D_cq = np.zeros((0, nx)), np.zeros((0, nu)), np.zeros((0, nq))
            c_max = np.zeros(0)

        self.settings = settings
        self.weights = weights
        self.constraints = constraints
        self.nx, self.nu, self.nq, self.nz, self.nc = nx, nu, nq, nz, nc
        self.N = settings.horizon
        self.u_max = u_max
        self.du_max = du_max
        self.C_z, self.D_zu, self.D_zq = C_z, D_zu, D_zq
        self.C_c, self.D_cu, self.D_cq, self.c_max = C_c, D_cu, D_cq, c_max
        self.A, self.B, self.E = A, B, E
        self.Ad, self.Bd, self.Ed = discretize_zoh(A, B, E, settings.dt)

        Qx, Ru, S = stage_weights(C_z, D_zu, weights.Q_z, weights.R)
        _check_psd("R + D_zuᵀ Q_z D_zu", Ru, strict=True)
        self.Qx, self.Ru, self.S = Qx, Ru, S
        K, P = discrete_lqr(self.Ad, self.Bd, Qx, Ru, S)
        self._K = K
        self.terminal_weight = P

        if settings.input_blocks is not None and du_max is not None:
            raise ParameterError(
                "MPCSettings.input_blocks: received blocks with a rate limit du_max; allowed: "
                "no rate limit with move blocking")
        if settings.solver == "daqp" and weights.slack_l2 <= 0.0:
            raise ParameterError(
                "MPCWeights.slack_l2: received 0, the daqp route needs > 0 (DAQP's soft rows "
                "carry the quadratic slack weight as 1/(2 rho_2))")
        self._build_sparse()
        if settings.form == "condensed" or settings.solver == "daqp":
            self._condense()
        if settings.solver == "daqp":
            self._reduce()
            self._setup_daqp()
        else:
            self._setup_osqp()
        self.fallback_count = 0
        self.fallback_reasons: dict[str, int] = {}
        self.iterations_max = 0
        self._plan: np.ndarray | None = None
        self._plan_shift = 0
        self._u_last: np.ndarray | None = None
        self._theta_red_last = np.zeros(self._theta_reduce.shape[1])
        self._last_rate_active = False
        self._backend: StepBackend | None = None

    # ------------------------------------------------------------------ properties
    @property
    def runtime(self) -> str:
        """Where the step runs: ``"python"`` (DAQP's Python package, or OSQP) or the
        attached backend's name (``"c"``: the exported C, :meth:`attach_step`)."""
        return "python" if self._backend is None else self._backend.name

    @property
    def step_backend(self) -> StepBackend | None:
        """The attached step backend, or None (the Python route)."""
        return self._backend

    def attach_step(self, backend: StepBackend | None) -> None:
        """Run the DAQP route's step through ``backend`` (None: back to Python), then
        :meth:`reset`.

        The backend does the whole step of :meth:`solve` (the vectors, DAQP's warm-started
        solve, the fallback) from :meth:`daqp_data`; :meth:`solve` still checks the
        inputs, counts the fallbacks and their reasons and gives the diagnostics, so a
        caller sees the same :class:`MPCSolution` on both routes.

        Raises
        ------
        ParameterError
            The controller is not on the DAQP route.
        """
        if backend is not None and self.settings.solver != "daqp":
            raise ParameterError(
                f"attach_step: received a step backend for solver={self.settings.solver!r}; "
                "allowed: the 'daqp' route")
        self._backend = backend
        self.reset()

    @property
    def lqr_gain(self) -> np.ndarray:
        """Discrete LQR gain K (nu, nx) of the same weights; u = −K x."""
        return self._K.copy()

    def first_move_map(self) -> tuple[np.ndarray, np.ndarray]:
        """The unconstrained first move, ``u_0 = G θ + g_0`` [N] (DAQP route).

        ``θ = [x_0, q_0, u_prev]`` with a held road, ``[x_0, q_0..q_N (row-major), u_prev]``
        with preview: the minimiser of the QP when no bound and no soft limit is active
        (with ``q = 0`` it is the discrete LQR, ``G_x = −K``).

        Raises
        ------
        ParameterError
            On the OSQP route.
        """
        if self.settings.solver != "daqp":
            raise ParameterError(f"first_move_map: solver {self.settings.solver!r}; "
                                 "allowed: 'daqp'")
        sol = -np.linalg.solve(self._H_daqp, np.column_stack([self._F_theta, self._f_const]))
        u0 = (self._block_map @ (self._dscale_u[:, None] * sol))[: self.nu]
        return u0[:, :-1], u0[:, -1]

    @property
    def n_variables(self) -> int:
        """Number of QP variables."""
        return self._n_var

    @property
    def n_constraints(self) -> int:
        """Number of QP constraint rows."""
        return self._A_phys.shape[0]

    # ------------------------------------------------------------------ construction
    def _build_sparse(self) -> None:
        """Build the sparse-form QP with vectors affine in θ = (x0, q_0..q_N, u_prev)."""
        nx, nu, nq, nc, N = self.nx, self.nu, self.nq, self.nc, self.N
        Ad, Bd, Ed = self.Ad, self.Bd, self.Ed
        Qz, Cz, Dzu, Dzq = self.weights.Q_z, self.C_z, self.D_zu, self.D_zq
        l1, l2 = self.weights.slack_l1, self.weights.slack_l2
        nX, nU, nS = N * nx, N * nu, (N + 1) * nc
        n = nX + nU + nS
        n_th = nx + (N + 1) * nq + nu
        self._n_theta = n_th
        self._nX, self._nU, self._nS = nX, nU, nS

        def ix(k: int) -> slice:  # x_k, k = 1..N
            return slice((k - 1) * nx, k * nx)

        def iu(k: int) -> slice:  # u_k, k = 0..N-1
            return slice(nX + k * nu, nX + (k + 1) * nu)

        def i_s(k: int) -> slice:  # s_k, k = 0..N
            return slice(nX + nU + k * nc, nX + nU + (k + 1) * nc)

        th_x = slice(0, nx)

        def th_q(k: int) -> slice:
            return slice(nx + k * nq, nx + (k + 1) * nq)

        th_up = slice(nx + (N + 1) * nq, n_th)

        # cost: w'Hw + 2 h'w with h = Hth @ theta
        H = np.zeros((n, n))
        Hth = np.zeros((n, n_th))
        Qx, Ru, S = self.Qx, self.Ru, self.S
        ZQ = Qz @ Dzq  # (nz, nq)
        H[iu(0), iu(0)] += Ru
        Hth[iu(0), th_x] += Dzu.T @ Qz @ Cz
        Hth[iu(0), th_q(0)] += Dzu.T @ ZQ
        for k in range(1, N):
            H[ix(k), ix(k)] += Qx
            H[ix(k), iu(k)] += S
            H[iu(k), ix(k)] += S.T
            H[iu(k), iu(k)] += Ru
            Hth[ix(k), th_q(k)] += Cz.T @ ZQ
            Hth[iu(k), th_q(k)] += Dzu.T @ ZQ
        H[ix(N), ix(N)] += self.terminal_weight
        for k in range(N + 1):
            H[i_s(k), i_s(k)] += l2 * np.eye(nc)
        h_const = np.zeros(n)
        h_const[nX + nU :] = 0.5 * l1

        rows: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []

        def block(m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
            # (A rows, lower const, upper const, lower θ-map, upper θ-map)
            return (
                np.zeros((m, n)),
                np.zeros(m),
                np.zeros(m),
                np.zeros((m, n_th)),
                np.zeros((m, n_th)),
            )

        # dynamics: x_{k+1} - Ad x_k - Bd u_k = Ed q_k (+ Ad x0 at k = 0)
        Ab, lc, uc, lt, ut = block(nX)
        for k in range(N):
            r = slice(k * nx, (k + 1) * nx)
            Ab[r, ix(k + 1)] = np.eye(nx)
            Ab[r, iu(k)] = -Bd
            if k > 0:
                Ab[r, ix(k)] = -Ad
            else:
                lt[r, th_x] = Ad
            lt[r, th_q(k)] = Ed
        ut[:] = lt
        rows.append((Ab, lc, uc, lt, ut))
        self._row_dyn = slice(0, nX)
        m0 = nX

        # input box
        Ab, lc, uc, lt, ut = block(nU)
        for k in range(N):
            r = slice(k * nu, (k + 1) * nu)
            Ab[r, iu(k)] = np.eye(nu)
            lc[r] = -self.u_max
            uc[r] = self.u_max
        rows.append((Ab, lc, uc, lt, ut))
        m0 += nU

        # rate limit: u_0 - u_prev, u_k - u_{k-1}
        self._row_rate0 = None
        if self.du_max is not None:
            Ab, lc, uc, lt, ut = block(nU)
            for k in range(N):
                r = slice(k * nu, (k + 1) * nu)
                Ab[r, iu(k)] = np.eye(nu)
                if k > 0:
                    Ab[r, iu(k - 1)] = -np.eye(nu)
                else:
                    lt[r, th_up] = np.eye(nu)
                    ut[r, th_up] = np.eye(nu)
                lc[r] = -self.du_max
                uc[r] = self.du_max
            rows.append((Ab, lc, uc, lt, ut))
            self._row_rate0 = slice(m0, m0 + nu)
            m0 += nU

        # soft output limits, normalised by c_max
        if nc > 0:
            W = np.diag(1.0 / self.c_max)
            WC, WDu, WDq = W @ self.C_c, W @ self.D_cu, W @ self.D_cq
            for sign in (+1.0, -1.0):
                # sign=+1:  W c - s <= 1   ;   sign=-1:  W c + s >= -1
                Ab, lc, uc, lt, ut = block(nS)
                for k in range(N + 1):
                    r = slice(k * nc, (k + 1) * nc)
                    if k > 0:
                        Ab[r, ix(k)] = WC
                    if k < N:
                        Ab[r, iu(k)] = WDu
                    Ab[r, i_s(k)] = -sign * np.eye(nc)
                    off = np.zeros((nc, n_th))
                    off[:, th_q(k)] = -WDq
                    if k == 0:
                        off[:, th_x] = -WC
                    if sign > 0:
                        lc[r], uc[r] = -np.inf, 1.0
                        ut[r] = off
                    else:
                        lc[r], uc[r] = -1.0, np.inf
                        lt[r] = off
                rows.append((Ab, lc, uc, lt, ut))
                m0 += nS
            # slack >= 0
            Ab, lc, uc, lt, ut = block(nS)
            Ab[:, nX + nU :] = np.eye(nS)
            uc[:] = np.inf
            rows.append((Ab, lc, uc, lt, ut))
            m0 += nS

        self._P_phys = sp.csc_matrix(2.0 * H)
        self._Pdense_phys = 2.0 * H
        self._qc_phys = 2.0 * h_const
        self._Qth_phys = 2.0 * Hth
        self._A_phys = np.vstack([r[0] for r in rows])
        self._lc_phys = np.concatenate([r[1] for r in rows])
        self._uc_phys = np.concatenate([r[2] for r in rows])
        self._Lth_phys = np.vstack([r[3] for r in rows])
        self._Uth_phys = np.vstack([r[4] for r in rows])
        self._n_var = n
        self._n_dyn = nX
        # offsets to read the solution
        self._slice_U = slice(nX, nX + nU)
        self._slice_S = slice(nX + nU, n)
        self._slice_X: slice | None = slice(0, nX)

    def _condense(self) -> None:
        """Eliminate the states: w_sparse = T w_cond + Tth θ; drop the dynamics rows."""
        nx, nu, nq, N = self.nx, self.nu, self.nq, self.N
        nX, nU, nS = self._nX, self._nU, self._nS
        n_th = self._n_theta
        Ad, Bd, Ed = self.Ad, self.Bd, self.Ed
        # X = Phi x0 + Gam U + Psi Q  (X = x_1..x_N)
        Gam = np.zeros((nX, nU))
        Tth = np.zeros((nX, n_th))
        prev = np.zeros((nx, n_th))
        prev[:, :nx] = np.eye(nx)  # x_0 = x0
        prev_u = np.zeros((nx, nU))
        for k in range(N):
            cur = Ad @ prev
            cur[:, nx + k * nq : nx + (k + 1) * nq] += Ed
            cur_u = Ad @ prev_u
            cur_u[:, k * nu : (k + 1) * nu] += Bd
            Tth[k * nx : (k + 1) * nx] = cur
            Gam[k * nx : (k + 1) * nx] = cur_u
            prev, prev_u = cur, cur_u
        self._Gam = Gam
        self._Xth = Tth
        nw = nU + nS
        T = np.zeros((nX + nU + nS, nw))
        T[:nX, :nU] = Gam
        T[nX : nX + nU, :nU] = np.eye(nU)
        T[nX + nU :, nU:] = np.eye(nS)
        T0 = np.zeros((nX + nU + nS, n_th))
        T0[:nX] = Tth
        Ps = self._Pdense_phys
        Pc = T.T @ Ps @ T
        Pc = 0.5 * (Pc + Pc.T)
        qc_const = T.T @ self._qc_phys
        Qth = T.T @ (Ps @ T0 + self._Qth_phys)
        Ain = self._A_phys[nX:]
        Ac = Ain @ T
        shift = Ain @ T0
        self._Pdense_phys = Pc
        self._P_phys = sp.csc_matrix(Pc)
        self._qc_phys = qc_const
        self._Qth_phys = Qth
        self._A_phys = Ac
        self._lc_phys = self._lc_phys[nX:]
        self._uc_phys = self._uc_phys[nX:]
        self._Lth_phys = self._Lth_phys[nX:] - shift
        self._Uth_phys = self._Uth_phys[nX:] - shift
        if self._row_rate0 is not None:
            r = self._row_rate0
            self._row_rate0 = slice(r.start - nX, r.stop - nX)
        self._n_var = nw
        self._n_dyn = 0
        self._slice_U = slice(0, nU)
        self._slice_S = slice(nU, nw)
        self._slice_X = None

    def _reduce(self) -> None:
        """Drop the soft rows (and their slacks) whose value the inputs cannot change.

        A soft row whose coefficients on the inputs are all zero (at k = 0 a constrained
        output without input feedthrough is fixed by the measured x_0) has a slack fixed by
        θ: a constant of the cost, so the rows and slacks go and the minimiser in U is the
        same.  The QP left is ``w = [U, s_kept]``; :meth:`qp_matrices` returns it.
        """
        nU, nS = self._nU, self._nS
        nR = nU if self.du_max is not None else 0
        base = nU + nR
        G = self._A_phys[base: base + nS, :nU]
        keep = np.flatnonzero(np.any(G != 0.0, axis=1))
        stride = self.settings.constraint_stride
        if stride > 1:
            step = keep // max(self.nc, 1)
            keep = keep[(step % stride == 0) | (step == self.N)]
        self._soft_keep = keep
        cols = np.concatenate([np.arange(nU), nU + keep])
        rows = np.concatenate([np.arange(base), base + keep, base + nS + keep,
                               base + 2 * nS + keep])
        self._Pdense_phys = self._Pdense_phys[np.ix_(cols, cols)]
        self._P_phys = sp.csc_matrix(self._Pdense_phys)
        self._qc_phys = self._qc_phys[cols]
        self._Qth_phys = self._Qth_phys[cols]
        self._A_phys = self._A_phys[np.ix_(rows, cols)]
        for name in ("_lc_phys", "_uc_phys", "_Lth_phys", "_Uth_phys"):
            setattr(self, name, getattr(self, name)[rows])
        self._n_var = cols.size
        self._slice_U = slice(0, nU)
        self._slice_S = slice(nU, cols.size)
        self._n_rate_rows = nR

    def _theta_reduction(self) -> sp.csr_matrix:
        """θ = R θ_red: with a held road, q_0..q_N = q0 collapses onto one block."""
        nx, nq, nu, N = self.nx, self.nq, self.nu, self.N
        if self.settings.preview:
            return sp.identity(self._n_theta, format="csr")
        R = np.zeros((self._n_theta, nx + nq + nu))
        R[:nx, :nx] = np.eye(nx)
        for k in range(N + 1):
            R[nx + k * nq: nx + (k + 1) * nq, nx: nx + nq] = np.eye(nq)
        R[nx + (N + 1) * nq:, nx + nq:] = np.eye(nu)
        return sp.csr_matrix(R)

    def _setup_daqp(self) -> None:
        """Dense DAQP data of the reduced QP, inputs scaled by u_max (see the module doc).

        Variables ``ū = U / u_max`` with the simple bounds |ū| ≤ 1; general rows: the rate
        rows (hard) and the kept soft rows ``W c = G U + g θ`` as DAQP soft rows with the
        two-sided bound ±1, the linear weight ρ₁ and the quadratic weight ρ₂
        (DAQP's ``rho = 1/(2 ρ₂)``): the same exact penalty ρ₁ s + ρ₂ s² as the slacks.
        """
        N, nu = self.N, self.nu
        nU, nR = self._nU, self._n_rate_rows
        keep = self._soft_keep
        nK = keep.size
        # move blocking: U = M V, one input vector per block (M = I without blocking)
        blocks = self.settings.input_blocks or (1,) * N
        nV = len(blocks) * nu
        M = np.zeros((nU, nV))
        k = 0
        for b, length in enumerate(blocks):
            for _ in range(length):
                M[k * nu:(k + 1) * nu, b * nu:(b + 1) * nu] = np.eye(nu)
                k += 1
        self._block_map = M
        self._blocked = self.settings.input_blocks is not None  # else M is the identity
        self._nV = nV
        d = np.tile(self.u_max, len(blocks))
        self._dscale_u = d
        R = self._theta_reduction().toarray()
        self._theta_reduce = sp.csr_matrix(R)
        H = d[:, None] * (M.T @ self._Pdense_phys[:nU, :nU] @ M) * d[None, :]
        self._H_daqp = np.ascontiguousarray(0.5 * (H + H.T))
        self._f_const = d * (M.T @ self._qc_phys[:nU])
        self._F_theta = d[:, None] * (M.T @ self._Qth_phys[:nU] @ R)
        # general rows: rate rows then the soft "+" rows (W c − s ≤ 1) of the kept slacks
        A_rate = self._A_phys[nU: nU + nR, :nU]
        soft_plus = slice(nU + nR, nU + nR + nK)
        G = self._A_phys[soft_plus, :nU]
        g_theta = -self._Uth_phys[soft_plus] @ R  # W c = G U + g_theta θ_red
        self._A_daqp = np.ascontiguousarray(np.vstack([A_rate, G]) @ M * d[None, :])
        m_g = nR + nK
        self._lo_const = np.concatenate([np.full(nV, -1.0), self._lc_phys[nU: nU + nR],
                                         np.full(nK, -1.0)])
        self._up_const = np.concatenate([np.full(nV, 1.0), self._uc_phys[nU: nU + nR],
                                         np.full(nK, 1.0)])
        self._lo_theta = np.vstack([np.zeros((nV, R.shape[1])),
                                    self._Lth_phys[nU: nU + nR] @ R, -g_theta])
        self._up_theta = np.vstack([np.zeros((nV, R.shape[1])),
                                    self._Uth_phys[nU: nU + nR] @ R, -g_theta])
        sense = np.zeros(nV + m_g, dtype=np.int32)
        sense[nV + nR:] = 8  # DAQP soft constraint
        self._sense = sense
        self._m = nV + m_g
        # f, lower and upper bounds of one step as one affine map of θ_red (one product)
        self._vec_theta = np.ascontiguousarray(
            np.vstack([self._F_theta, self._lo_theta, self._up_theta]))
        self._vec_const = np.concatenate([self._f_const, self._lo_const, self._up_const])
        # the plan's states x_1..x_N = Xθ θ_red + Γ U, one product instead of a rollout
        self._X_theta = self._Xth @ R
        self._Gam_dense = np.ascontiguousarray(self._Gam)
        self._daqp_settings = dict(iter_limit=self.settings.max_iter,
                                   time_limit=self.settings.solve_budget)
        self._daqp_cold()

    def _daqp_cold(self) -> None:
        """(Re)build the DAQP workspace: a cold start with an empty working set."""
        theta0 = np.zeros(self._theta_reduce.shape[1])
        f, lo, up = self._daqp_vectors(theta0, rate_active=False)
        model = daqp.Model()
        flag, _ = model.setup(self._H_daqp, f, self._A_daqp, up, lo, self._sense.copy())
        if flag < 0:
            raise DesignError(f"DAQP setup failed with exit flag {flag} "
                              f"({_DAQP_STATUS.get(flag, 'unknown')})")
        m = self._m
        rho = np.full(m, 1.0 / (2.0 * self.weights.slack_l2))
        w = np.full(m, self.weights.slack_l1)
        self._daqp_soft = dict(rho_l=rho, rho_u=rho.copy(), w_l=w, w_u=w.copy())
        model.soft_weights(**{k: v.copy() for k, v in self._daqp_soft.items()})
        settings = model.settings
        settings.update(self._daqp_settings)
        model.settings = settings
        self._daqp = model

    def _daqp_vectors(self, theta_red: np.ndarray, rate_active: bool
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        v = self._vec_const + self._vec_theta @ theta_red
        n_f, m = self._F_theta.shape[0], self._m
        f, lo, up = v[:n_f], v[n_f:n_f + m], v[n_f + m:]
        if self._n_rate_rows and not rate_active:
            r = slice(self._nV, self._nV + self.nu)
            lo[r] = -_DAQP_INF
            up[r] = _DAQP_INF
        return f, lo, up

    def _setup_osqp(self) -> None:
        """Scale the inputs by u_max, reduce the θ maps, set up OSQP once."""
        N, nu = self.N, self.nu
        d = np.ones(self._n_var)
        d[self._slice_U] = np.tile(self.u_max, N)
        # slack in units of 1/ρ₁: its linear cost coefficient becomes 1, which keeps the
        # ADMM duals O(1) (measured: 20000+ -> ~300 iterations on an active-bump step)
        d[self._slice_S] = 1.0 / self.weights.slack_l1
        self._dscale = d
        D = sp.diags(d)
        P = (D @ self._P_phys @ D).tocsc()
        P = sp.triu(P, format="csc")
        A = sp.csc_matrix(self._A_phys) @ D
        A = sp.csc_matrix(A)
        A.eliminate_zeros()
        # θ-maps; with a held road, q_0..q_N = q0 collapses onto one block
        nx, nq = self.nx, self.nq
        if self.settings.preview:
            R = sp.identity(self._n_theta, format="csr")
        else:
            n_red = nx + nq + nu
            R = np.zeros((self._n_theta, n_red))
            R[:nx, :nx] = np.eye(nx)
            for k in range(N + 1):
                R[nx + k * nq : nx + (k + 1) * nq, nx : nx + nq] = np.eye(nq)
            R[nx + (N + 1) * nq :, nx + nq :] = np.eye(nu)
            R = sp.csr_matrix(R)
        self._theta_reduce = R

        def red(M: np.ndarray) -> sp.csr_matrix:
            out = sp.csr_matrix(M) @ R
            out = sp.csr_matrix(out)
            out.eliminate_zeros()
            return out

        self._Gq = red(d[:, None] * self._Qth_phys)
        self._qc = d * self._qc_phys
        self._Gl = red(self._Lth_phys)
        self._Gu = red(self._Uth_phys)
        self._lc = self._lc_phys.copy()
        self._uc = self._uc_phys.copy()
        m = A.shape[0]
        theta0 = np.zeros(R.shape[1])
        q0, l0, u0 = self._vectors_reduced(theta0, rate_active=False)
        self._m = m
        s = self.settings
        self._osqp_settings = dict(
            eps_abs=s.eps_abs,
            eps_rel=s.eps_rel,
            max_iter=s.max_iter,
            warm_starting=s.warm_start,
            polishing=s.polish,
            check_termination=s.check_termination,
            # the QP is feasible and bounded by construction (slacks, box on u, strictly
            # convex in u): any infeasibility certificate is spurious (seen with the
            # default 1e-4 at tight eps), so detection is made practically inactive
            eps_prim_inf=1e-15,
            eps_dual_inf=1e-15,
            time_limit=s.solve_budget,
            verbose=False,
        )
        self._prob = osqp.OSQP()
        self._prob.setup(P, q0, A, l0, u0, **self._osqp_settings)

    # ------------------------------------------------------------------ vectors
    def _vectors_reduced(
        self, theta_red: np.ndarray, rate_active: bool
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        q = self._qc + self._Gq @ theta_red
        lo = self._lc + self._Gl @ theta_red
        up = self._uc + self._Gu @ theta_red
        if self._row_rate0 is not None and not rate_active:
            # no previous command: the first rate row is made inactive
            r = self._row_rate0
            lo[r] = -np.inf
            up[r] = np.inf
        return q, lo, up

    def _parse(
        self,
        x0: np.ndarray,
        q0: np.ndarray,
        q_preview: np.ndarray | None,
        u_prev: np.ndarray | None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool, np.ndarray]:
        """Validate the step inputs; return x0, the road (the preview (N+1, nq), or q0 (nq,)
        held over the horizon, see :meth:`_road`), u_prev, rate_active, θ_red."""
        nx, nq = self.nx, self.nq
        if (q_preview is None and u_prev is None and type(x0) is np.ndarray
                and type(q0) is np.ndarray and x0.dtype is _FLOAT and q0.dtype is _FLOAT
                and x0.shape == (nx,) and q0.shape == (nq,) and not self.settings.preview):
            # a controller's every step (float arrays of the sizes, the road held, the last
            # command): θ_red = (x0, q0, u_last) filled into one new array, x0 and the road
            # its views; a non-finite θ takes the checks below, which name the input
            theta_red = np.empty(nx + nq + self.nu)
            theta_red[:nx] = x0
            theta_red[nx:nx + nq] = q0
            up = self._u_last
            theta_red[nx + nq:] = 0.0 if up is None else up
            if math.isfinite(np.add.reduce(theta_red)):
                return (theta_red[:nx], theta_red[nx:nx + nq], theta_red[nx + nq:],
                        up is not None and self.du_max is not None, theta_red)
        x0 = _as_vector("x0", x0, self.nx, finite=False)
        q0 = _as_vector("q0", q0, self.nq, finite=False)
        N, nq = self.N, self.nq
        if self.settings.preview:
            if q_preview is None:
                raise ParameterError(
                    "q_preview: received None, but MPCSettings.preview=True needs (N+1, nq) road"
                )
            Q = np.array(q_preview, dtype=float)
            if Q.shape != (N + 1, nq):
                raise ParameterError(
                    f"q_preview: received shape {Q.shape}, need finite ({N + 1}, {nq})"
                )
        else:
            if q_preview is not None:
                raise ParameterError(
                    "q_preview: received a road preview, but MPCSettings.preview=False "
                    "(the road is held at q0); set preview=True to use it"
                )
            Q = q0  # the road held at q0: tiled over the horizon only when a plan needs it
        if u_prev is None:
            up = self._u_last
        else:
            up = _as_vector("u_prev", u_prev, self.nu)
            tol = 1e-9 * self.u_max + 1e-12
            if np.any(np.abs(up) > self.u_max + tol):
                raise ParameterError(
                    f"u_prev: received {up}, allowed |u_prev| <= u_max = {self.u_max}"
                )
            up = np.clip(up, -self.u_max, self.u_max)
        rate_active = up is not None and self.du_max is not None
        up_vec = np.zeros(self.nu) if up is None else up
        if self.settings.preview:
            theta_red = np.concatenate([x0, Q.ravel(), up_vec])
        else:
            theta_red = np.concatenate([x0, q0, up_vec])
        # one reduction checks every input (a NaN or an inf makes the sum non-finite); only
        # then, or on an overflow of finite values, are the inputs checked one by one
        if not math.isfinite(theta_red.sum()):
            _check_finite("x0", x0)
            _check_finite("q0", q0)
            if self.settings.preview and not np.isfinite(Q).all():
                raise ParameterError(
                    f"q_preview: received shape {Q.shape}, need finite ({N + 1}, {nq})")
        return x0, Q, up_vec, rate_active, theta_red

    def qp_matrices(
        self,
        x0: np.ndarray | None = None,
        q0: np.ndarray | None = None,
        q_preview: np.ndarray | None = None,
        u_prev: np.ndarray | None = None,
    ) -> QPData:
        """QP data ``(P, q, A, l, u)`` in physical variables (forces in N).

        Without arguments, the vectors are those of the last :meth:`solve` (zeros before
        the first).  With ``x0`` and ``q0`` (and ``q_preview``, ``u_prev`` as in
        :meth:`solve`), they are those of that step.  OSQP solves the same QP with the
        inputs scaled by u_max.  Inactive bounds are ±inf.
        """
        if x0 is None:
            theta = self._theta_reduce @ self._theta_red_last
            rate_active = self._last_rate_active
        else:
            if q0 is None:
                raise ParameterError("q0: received None with x0; give both or neither")
            *_, rate_active, theta_red = self._parse(x0, q0, q_preview, u_prev)
            theta = self._theta_reduce @ theta_red
        q = self._qc_phys + self._Qth_phys @ theta
        lo = self._lc_phys + self._Lth_phys @ theta
        up = self._uc_phys + self._Uth_phys @ theta
        if self._row_rate0 is not None and not rate_active:
            lo[self._row_rate0] = -np.inf
            up[self._row_rate0] = np.inf
        return QPData(self._P_phys.copy(), q, sp.csc_matrix(self._A_phys), lo, up)

    def daqp_data(self) -> DAQPData:
        """The shipped route's QP as this controller's DAQP workspace holds it (copies).

        Read by the C export (:func:`ehas.design.codegen.export_daqp`): every array is the
        controller's own, so the export follows the QP the controller solves.

        Raises
        ------
        ParameterError
            The controller is on the OSQP route (``MPCSettings(solver="osqp")``).
        """
        if self.settings.solver != "daqp":
            raise ParameterError(f"MPCSettings.solver: received {self.settings.solver!r}; "
                                 "daqp_data needs the 'daqp' route")
        settings = dict(self._daqp.settings)
        return DAQPData(
            H=self._H_daqp.copy(), f_const=self._f_const.copy(),
            f_theta=np.array(self._F_theta), A=self._A_daqp.copy(),
            lower_const=self._lo_const.copy(), upper_const=self._up_const.copy(),
            lower_theta=np.array(self._lo_theta), upper_theta=np.array(self._up_theta),
            sense=self._sense.astype(np.int32), soft={k: v.copy() for k, v in
                                                      self._daqp_soft.items()},
            settings=settings, input_scale=self._dscale_u.copy(),
            rate_rows=int(self._n_rate_rows), lqr_gain=self._K.copy(),
            u_max=self.u_max.copy(), du_max=None if self.du_max is None else
            self.du_max.copy(), time_budget=float(self.settings.solve_budget),
            nx=self.nx, nu=self.nu, nq=self.nq, horizon=self.N,
            preview=bool(self.settings.preview), input_blocks=self.settings.input_blocks)

    def theta(self, x0: np.ndarray, q0: np.ndarray, q_preview: np.ndarray | None = None,
              u_prev: np.ndarray | None = None) -> tuple[np.ndarray, bool]:
        """The QP parameter θ of one step (the layout of :class:`DAQPData`) and whether
        the rate limit is active, from the inputs of :meth:`solve` (checked as there)."""
        *_, rate_active, theta_red = self._parse(x0, q0, q_preview, u_prev)
        return theta_red, bool(rate_active)

    # ------------------------------------------------------------------ stepping
    def reset(self) -> None:
        """Forget the previous plan, the last command, the warm start and the fallback counts.

        The steps after a reset are those of a new controller: DAQP's workspace is built
        anew (a cold start); on the OSQP route the warm start is zeroed and the step size ρ
        that OSQP adapted during the earlier solves goes back to the set-up's (with the warm
        start alone zeroed, a step after a reset could take 3x the iterations of the same
        step on a new controller)."""
        self._plan = None
        self._plan_shift = 0
        self._u_last = None
        self._theta_red_last = np.zeros(self._theta_reduce.shape[1])
        self._last_rate_active = False
        self.fallback_count = 0
        self.fallback_reasons = {}
        self.iterations_max = 0
        if self._backend is not None:
            self._backend.reset()
        elif self.settings.solver == "daqp":
            self._daqp_cold()
        else:
            self._prob.update_settings(rho=self._prob.settings.rho)  # the set-up's ρ
            self._prob.warm_start(x=np.zeros(self._n_var), y=np.zeros(self._m))

    def _violations(self, X: np.ndarray, U: np.ndarray, Q: np.ndarray) -> np.ndarray:
        """Soft-limit violations along a plan as fractions of c_max, (N+1, nc) (u_N = 0)."""
        if not self.nc:
            return np.zeros((self.N + 1, 0))
        Uext = np.vstack([U, np.zeros((1, self.nu))])
        C = X @ self.C_c.T + Uext @ self.D_cu.T + Q @ self.D_cq.T
        return np.maximum(np.abs(C) / self.c_max - 1.0, 0.0)

    def _rollout(self, x0: np.ndarray, U: np.ndarray, Q: np.ndarray) -> np.ndarray:
        X = np.empty((self.N + 1, self.nx))
        X[0] = x0
        for k in range(self.N):
            X[k + 1] = self.Ad @ X[k] + self.Bd @ U[k] + self.Ed @ Q[k]
        return X

    def solve(
        self,
        x0: np.ndarray,
        q0: np.ndarray,
        q_preview: np.ndarray | None = None,
        u_prev: np.ndarray | None = None,
        fail_status: str | None = None,
    ) -> MPCSolution:
        """Solve one MPC step.

        Parameters
        ----------
        x0 : (nx,) array_like
            Measured state.
        q0 : (nq,) array_like
            Measured road heights [m].
        q_preview : (N+1, nq) array_like, optional
            Road q_0..q_N [m]; required with ``preview=True``, refused otherwise.
        u_prev : (nu,) array_like, optional
            Previously applied command [N] for the rate limit; None: the u0 of the last
            step (no rate limit on the first move after construction or :meth:`reset`).
        fail_status : str, optional
            An injected solver failure (a fault scenario): the solve runs, its solution is
            discarded and the step reports this status, so the counted fallback acts.

        Returns
        -------
        MPCSolution
            Never raises on a solver failure: see the fallback in the module docstring.
        """
        t0 = time.perf_counter()
        x0, Q, up_vec, rate_active, theta_red = self._parse(x0, q0, q_preview, u_prev)
        if self._backend is not None:
            return self._solve_backend(t0, x0, Q, None if u_prev is None else up_vec,
                                       rate_active, theta_red, fail_status)
        if self.settings.solver == "daqp":
            f, lo, up = self._daqp_vectors(theta_red, rate_active)
            self._daqp.update(f=f, bupper=up, blower=lo)
            c0 = time.thread_time()
            x_bar, _, flag, dinfo = self._daqp.solve()
            solver_time = time.thread_time() - c0
            status = _DAQP_STATUS.get(int(flag), f"daqp exit flag {int(flag)}")
            iterations = int(dinfo["iterations"])
            ok = flag > 0
            v = np.asarray(x_bar, dtype=float) * self._dscale_u if ok else None
            w = (self._block_map @ v if self._blocked else v) if ok else None
        else:
            qv, lo, up = self._vectors_reduced(theta_red, rate_active)
            if _osqp_accepts(qv, lo, up):
                self._prob.update(q=qv, l=lo, u=up)
                c0 = time.thread_time()
                res = self._prob.solve(raise_error=False)
                solver_time = time.thread_time() - c0
                status = str(res.info.status)
                iterations = int(res.info.iter)
                ok = res.info.status_val == osqp.SolverStatus.OSQP_SOLVED
                w = np.asarray(res.x) * self._dscale if ok else None
            else:
                # OSQP would refuse these vectors, print an error and keep the previous
                # step's data, whose solution it would then report as solved
                status, iterations, solver_time, ok, w = _OSQP_REJECTED, 0, 0.0, False, None
        if ok and solver_time > self.settings.solve_budget:
            # the solvers check their own limit only every few iterations: a solution that
            # took more than the budget would be applied late, so the fallback applies.  The
            # solve's CPU time is used: on a real-time target it is its wall time, on a
            # shared host it leaves out the preemption by other processes
            ok, status = False, "time budget exceeded"
        if ok and fail_status is not None:
            ok, status = False, str(fail_status)
        self._theta_red_last = theta_red
        self._last_rate_active = rate_active
        self.iterations_max = max(self.iterations_max, iterations)
        if ok and not np.all(np.isfinite(w)):
            ok, status = False, "non-finite solution"
        N, nu = self.N, self.nu
        if ok:
            U = np.clip(w[self._slice_U].reshape(N, nu), -self.u_max, self.u_max)
            self._plan = U
            self._plan_shift = 0
            used_fallback = False
        else:
            self.fallback_count += 1
            self.fallback_reasons[status] = self.fallback_reasons.get(status, 0) + 1
            if self._plan is not None and self._plan_shift + 1 < N:
                self._plan_shift += 1
                U = np.vstack([self._plan[1:], self._plan[-1:]])
                self._plan = U
            else:
                u_lqr = np.clip(-self._K @ x0, -self.u_max, self.u_max)
                U = np.tile(u_lqr, (N, 1))
                self._plan = None
                self._plan_shift = 0
            if rate_active and self.du_max is not None:
                u_ref = theta_red[-nu:]
                U = U.copy()
                U[0] = np.clip(U[0], u_ref - self.du_max, u_ref + self.du_max)
            used_fallback = True
            w = None
        self._u_last = U[0].copy()
        return MPCSolution._of_step(self, U[0].copy(), U, status, iterations, used_fallback,
                                    x0, Q, w, theta_red, t0)

    def _solve_backend(self, t0: float, x0: np.ndarray, Q: np.ndarray,
                       u_prev: np.ndarray | None, rate_active: bool, theta_red: np.ndarray,
                       fail_status: str | None) -> MPCSolution:
        """:meth:`solve` through the attached backend: the same counts and diagnostics."""
        res = self._backend.step(x0, Q, u_prev, fail_status is not None)
        outcome = res.outcome
        if outcome == "solved":
            status = "solved"
        elif outcome == "solver exit flag":
            status = _DAQP_STATUS.get(res.exitflag, f"daqp exit flag {res.exitflag}")
        elif outcome == "injected failure" and fail_status is not None:
            status = str(fail_status)
        else:
            status = outcome
        self._theta_red_last = theta_red
        self._last_rate_active = rate_active
        self.iterations_max = max(self.iterations_max, res.iterations)
        ok = outcome == "solved"
        if not ok:
            self.fallback_count += 1
            self.fallback_reasons[status] = self.fallback_reasons.get(status, 0) + 1
        U = res.u_plan
        self._u_last = res.u0.copy()
        # a solved plan's states are the condensed map's (as on the Python route, from the
        # clipped plan, the same to round-off); a fallback plan is simulated
        return MPCSolution._of_step(self, res.u0, U, status, res.iterations, not ok, x0, Q,
                                    U.reshape(-1) if ok else None, theta_red, t0)

    def _road(self, road: np.ndarray) -> np.ndarray:
        """The road over the horizon (N+1, nq): the preview, or q0 (nq,) held."""
        return np.tile(road, (self.N + 1, 1)) if road.ndim == 1 else road

    def _diagnostics(self, x0: np.ndarray, U: np.ndarray, Q: np.ndarray,
                     w: np.ndarray | None, theta_red: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, float]:
        """The plan's states, slacks [units of c] and largest slack [fraction of c_max],
        evaluated when a caller asks (:class:`MPCSolution`)."""
        N, nc = self.N, self.nc
        road = self._road(Q)
        if w is None:  # a fallback plan: simulate it
            X = self._rollout(x0, U, road)
            Sl = self._violations(X, U, road)
        else:
            if self._slice_X is not None:
                X = np.vstack([x0, w[self._slice_X].reshape(N, self.nx)])
            elif self.settings.solver == "daqp":
                Xf = self._X_theta @ theta_red + self._Gam_dense @ w[self._slice_U]
                X = np.vstack([x0, Xf.reshape(N, self.nx)])
            else:
                X = self._rollout(x0, U, road)
            if self.settings.solver == "osqp":  # every slack is a QP variable
                Sl = np.maximum(w[self._slice_S].reshape(N + 1, nc), 0.0)
            else:  # the soft rows' slacks are implicit in DAQP: the plan's violations
                Sl = self._violations(X, U, road)
        slack_max = float(np.max(Sl)) if Sl.size else 0.0
        return X, (Sl * self.c_max if nc else Sl), slack_max
