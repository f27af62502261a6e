r"""Closed-form continuous-time predictive control law (Chen, Ballance & Gawthrop 2003).

The engine takes a :class:`~ehas.design.lie.ControlAffineSystem`, a horizon :math:`T`, a
control order :math:`r` and weights :math:`Q, R`, and derives the control law as a CasADi
function, symbolically (docs/theory/equations.md §4).

Derivation
----------
Output :math:`i` (relative degree :math:`\rho_i`) is predicted by its Taylor polynomial of
order :math:`\rho_i + r` (see :class:`~ehas.design.lie.TaylorPrediction`), the reference by
the Taylor polynomial of the reference stack ``w``, so that the predicted error is

.. math::

    \hat e_i(\tau) = \sum_{k=0}^{\rho_i+r} \frac{\tau^k}{k!} c_{ik}, \qquad
    c_{ik} = L_f^k h_i - w_i^{(k)} + [k \ge \rho_i]\, G_i\, u^{(k-\rho_i)},

with the decision variables :math:`v = [u; \dot u; \dots; u^{(r)}]` and the input over the
horizon :math:`\hat u(\tau) = \sum_{j \le r} \tau^j/j!\, u^{(j)}`. The cost

.. math::

    J = \tfrac12 \int_0^T \hat e^\mathsf{T} Q \hat e \,d\tau
      + \tfrac12 \int_0^T \hat u^\mathsf{T} R \hat u \,d\tau

is integrated exactly with :math:`\int_0^T \tau^a/a!\,\tau^b/b!\,d\tau = \Pi(a, b) =
T^{a+b+1}/((a+b+1)\,a!\,b!)`:

.. math::

    J = \tfrac12 \sum_{i,l} Q_{il} \sum_{a,b} \Pi(a, b)\, c_{ia} c_{lb}
      + \tfrac12 \sum_{j,k} \Pi(j, k)\, u^{(j)\mathsf{T}} R\, u^{(k)}.

For :math:`r = 0` the control term reduces to :math:`\tfrac12 T u^\mathsf{T} R u` (the cost
of docs/theory/equations.md §4); for :math:`r > 0` it is its natural generalisation, the integral
of the predicted input's weighted square. :math:`\partial J/\partial v = 0` is the linear system
:math:`H(x)\, v = -b(x, w)` with blocks

.. math::

    H_{jk} = G^\mathsf{T} S_{jk} G + \Pi(j, k) R, \quad
    (S_{jk})_{il} = Q_{il}\, \Pi(\rho_i + j, \rho_l + k), \quad
    b_j = G^\mathsf{T} d_j, \quad (d_j)_i = \sum_l Q_{il} \sum_b \Pi(\rho_i + j, b)\,
    (L_f^b h_l - w_l^{(b)}),

which is solved symbolically (by an LDL^T factorisation, in the time-scaled variables
:math:`T^j u^{(j)}`, which are better conditioned) and only :math:`u` is kept (receding
horizon). Off-diagonal entries of :math:`Q` couple outputs of different relative degree
through :math:`\Pi(\rho_i + j, \rho_l + k)`. For a square invertible :math:`G` and
:math:`R = 0` the result does not depend on :math:`Q` (if all :math:`\rho_i` are equal, or
:math:`Q` is diagonal) and equals

.. math::

    u = -G^{-1}\big(K M_\rho + L_f^\rho h - w^{(\rho)}\big),

with :math:`K` from :func:`chen_gains`. A non-square :math:`G` gives the :math:`Q`-weighted
least-squares solution; :math:`R > 0` regularises it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from fractions import Fraction

import casadi as ca
import numpy as np

from ehas.design.lie import (
    DEFAULT_ZERO_TOL,
    ControlAffineSystem,
    relative_degrees,
    sample_points,
    taylor_prediction,
)
from ehas.errors import DesignError, ParameterError
from ehas.solvers.block import CasadiBlock, Signal
from ehas.validation import integer_at_least, non_negative, positive

__all__ = [
    "DerivationSettings",
    "RMPCLaw",
    "chen_gains",
    "chen_gains_exact",
    "cost_matrix",
    "companion_matrix",
    "error_dynamics_roots",
    "derive_rmpc",
    "law_with_limits",
    "saturate",
]


def _pi_exact(a: int, b: int) -> Fraction:
    """Dimensionless Π(a, b) / T^(a+b+1) = 1 / ((a+b+1) a! b!)."""
    return Fraction(1, (a + b + 1) * math.factorial(a) * math.factorial(b))


def _pi(a: int, b: int, T: float) -> float:
    """Π(a, b) = ∫_0^T τ^a/a! τ^b/b! dτ."""
    return T ** (a + b + 1) / ((a + b + 1) * math.factorial(a) * math.factorial(b))


def cost_matrix(orders: Sequence[int], T: float) -> np.ndarray:
    r"""Gram matrix :math:`\Pi(a_i, b_j)` of the monomials :math:`\tau^k/k!` on :math:`[0, T]`.

    Parameters
    ----------
    orders : sequence of int
        Monomial orders used for rows and columns.
    T : float
        Horizon, s.

    Returns
    -------
    numpy.ndarray, shape (len(orders), len(orders))
        :math:`\Pi(a, b) = T^{a+b+1}/((a+b+1)\,a!\,b!)`, in s^(a+b+1).
    """
    Tf = positive("", "horizon", T, unit="s")
    ks = [integer_at_least("", "orders[k]", k, 0) for k in orders]
    return np.array([[_pi(a, b, Tf) for b in ks] for a in ks])


def _solve_fraction(A: list[list[Fraction]], B: list[list[Fraction]]) -> list[list[Fraction]]:
    """Exact solution X of A X = B (Gauss-Jordan with row pivoting on nonzero entries)."""
    n = len(A)
    M = [list(A[i]) + list(B[i]) for i in range(n)]
    for col in range(n):
        piv = next(i for i in range(col, n) if M[i][col] != 0)
        M[col], M[piv] = M[piv], M[col]
        pv = M[col][col]
        M[col] = [v / pv for v in M[col]]
        for i in range(n):
            if i != col and M[i][col] != 0:
                fac = M[i][col]
                M[i] = [vi - fac * vc for vi, vc in zip(M[i], M[col], strict=True)]
    return [row[n:] for row in M]


def chen_gains_exact(rho: int, r: int) -> list[Fraction]:
    r"""Exact coefficients of the Chen gains: :math:`K_k = c_k / T^{\rho - k}`.

    :math:`K` is the first row of :math:`\Pi_{rr}^{-1}\Pi_{\rho r}^\mathsf{T}`, with
    :math:`(\Pi_{rr})_{jk} = \Pi(\rho+j, \rho+k)` and
    :math:`(\Pi_{\rho r})_{aj} = \Pi(a, \rho+j)`, ``a < rho``, ``j, k <= r``. Scaling
    :math:`\Pi(a,b) = T\,T^a \pi(a,b)\,T^b` leaves the rational matrix :math:`\pi`, solved
    here in exact rational arithmetic.

    Parameters
    ----------
    rho : int
        Relative degree :math:`\rho \ge 0` (``rho = 0`` gives an empty list).
    r : int
        Control order :math:`r \ge 0`.

    Returns
    -------
    list of fractions.Fraction
        :math:`[c_0, \dots, c_{\rho-1}]`. Examples: ``rho=1, r=0`` gives ``[3/2]``;
        ``rho=2, r=0`` gives ``[10/3, 5/2]``.
    """
    rho = integer_at_least("", "rho", rho, 0)
    r = integer_at_least("", "r", r, 0)
    if rho == 0:
        return []
    A = [[_pi_exact(rho + j, rho + k) for k in range(r + 1)] for j in range(r + 1)]
    B = [[_pi_exact(a, rho + j) for a in range(rho)] for j in range(r + 1)]
    X = _solve_fraction(A, B)
    return list(X[0])


def chen_gains(rho: int, r: int, T: float) -> np.ndarray:
    r"""Gains :math:`K = [K_0, \dots, K_{\rho-1}]` of the closed-form law (square G, R = 0).

    The nominal error dynamics are
    :math:`e^{(\rho)} + K_{\rho-1} e^{(\rho-1)} + \dots + K_0 e = 0`.

    Parameters
    ----------
    rho : int
        Relative degree :math:`\rho \ge 0`.
    r : int
        Control order :math:`r \ge 0`.
    T : float
        Prediction horizon, s, > 0.

    Returns
    -------
    numpy.ndarray, shape (rho,)
        :math:`K_k` in s^-(rho-k); ``rho=1`` gives :math:`3/(2T)`, ``rho=2`` gives
        :math:`[10/(3T^2), 5/(2T)]`.
    """
    Tf = positive("", "horizon", T, unit="s")
    c = chen_gains_exact(rho, r)
    return np.array([float(ck) / Tf ** (rho - k) for k, ck in enumerate(c)], dtype=float)


def companion_matrix(K: Sequence[float]) -> np.ndarray:
    r"""Companion matrix of :math:`s^\rho + K_{\rho-1}s^{\rho-1} + \dots + K_0`.

    Parameters
    ----------
    K : sequence of float
        :math:`[K_0, \dots, K_{\rho-1}]`.

    Returns
    -------
    numpy.ndarray, shape (rho, rho)
        State matrix of :math:`[e, \dot e, \dots, e^{(\rho-1)}]`.
    """
    Ka = np.asarray(K, dtype=float).reshape(-1)
    n = Ka.size
    C = np.zeros((n, n))
    if n:
        C[:-1, 1:] = np.eye(n - 1)
        C[-1, :] = -Ka
    return C


def error_dynamics_roots(K: Sequence[float]) -> tuple[np.ndarray, bool]:
    """Roots of the nominal error dynamics and whether they are all strictly stable.

    Parameters
    ----------
    K : sequence of float
        :math:`[K_0, \\dots, K_{\\rho-1}]`, in s^-(rho-k).

    Returns
    -------
    roots : numpy.ndarray of complex, 1/s
        Eigenvalues of the companion matrix.
    hurwitz : bool
        True if every root has real part below ``-1e-10 * max|root|`` (a relative margin
        so that a root on the imaginary axis up to round-off, ~1e-16 relative, is never
        called stable). Vacuously True for ``rho = 0``.
    """
    C = companion_matrix(K)
    if C.size == 0:
        return np.zeros(0, dtype=complex), True
    roots = np.linalg.eigvals(C).astype(complex)
    scale = float(np.max(np.abs(roots)))
    return roots, bool(np.all(roots.real < -1e-10 * scale))


@dataclass(frozen=True)
class DerivationSettings:
    """Numerical settings of :func:`derive_rmpc` (the design itself is in its arguments)."""

    n_samples: int = 20
    """Random sample points used to confirm relative degrees and the Hessian's rank."""
    seed: int = 0
    """Seed of ``numpy.random.default_rng`` for the sample points."""
    sample_box: tuple[tuple[float, ...], tuple[float, ...]] | None = None
    """Box (lo, hi) over ``[x; p]`` (length n_x + n_p, model units) for the samples;
    None means [-1, 1] per entry."""
    max_degree: int | None = None
    """Largest relative degree accepted; None means n_x."""
    zero_tol: float = DEFAULT_ZERO_TOL
    """Magnitude at or below which a sampled input gain counts as zero."""
    cond_limit: float = 1e12
    """Largest accepted condition number of the Hessian H(x) at a sample point; above it
    the design is singular (1e12 keeps four decades above double round-off, ~1e-16)."""
    cse: bool = True
    """Common-subexpression elimination in the generated casadi.Function objects."""

    def __post_init__(self) -> None:
        integer_at_least("DerivationSettings", "seed", self.seed, 0)
        if integer_at_least("DerivationSettings", "n_samples", self.n_samples, 0) < 1:
            raise ParameterError(f"DerivationSettings.n_samples: got {self.n_samples}; "
                                 "allowed: an integer >= 1")
        if self.max_degree is not None:
            integer_at_least("DerivationSettings", "max_degree", self.max_degree, 0)
        non_negative("DerivationSettings", "zero_tol", self.zero_tol)
        if not (self.cond_limit > 1 and not math.isnan(self.cond_limit)):
            raise ParameterError(f"DerivationSettings.cond_limit: got {self.cond_limit!r}; "
                                 "allowed: a number > 1")


@dataclass(frozen=True, eq=False)
class RMPCLaw:
    r"""A derived closed-form predictive control law (shared contract with ``fuzzy.py``).

    Attributes
    ----------
    law : casadi.Function
        ``"rmpc_law"``: ``(x, w, p) -> u``, saturated to ``u_limits`` if those are set.
    law_unsaturated : casadi.Function
        ``"rmpc_law_unsat"``: the same law without saturation (add robust terms to this
        one, then saturate).
    n_x, n_u, n_p, n_w, n_outputs : int
        Sizes of state, input, exogenous input, reference stack and outputs (m).
    relative_degrees : tuple of int
        :math:`\\rho_i`.
    control_order : int
        :math:`r`.
    horizon : float
        :math:`T`, s.
    gains : tuple of numpy.ndarray
        Row :math:`K_i = [K_0 \\dots K_{\\rho_i-1}]` of output i's nominal error dynamics.
        These are the gains of the decoupled square, R = 0 design with the same
        :math:`(\\rho_i, r, T)` (:func:`chen_gains`); for a non-square G, R > 0 or a Q that
        couples outputs of different relative degree they describe that reference design,
        not the exact closed loop of this law.
    error_roots : tuple of numpy.ndarray
        Roots of each output's error dynamics, 1/s.
    hurwitz : bool
        All roots strictly in the open left half plane.
    error_states : casadi.Function
        ``"rmpc_error"``: ``(x, w, p) -> e``, stacked ``[e_1, ė_1, ..., e_1^(ρ_1-1), e_2,
        ...]`` with :math:`e_i^{(k)} = L_f^k h_i - w_i^{(k)}`.
    decoupling : casadi.Function
        ``"rmpc_decoupling"``: ``(x, p) -> G`` (m × n_u).
    pseudo_inverse : casadi.Function
        ``"rmpc_pinv"``: ``(x, p) -> G⁺`` (n_u × m). Adding ``δ`` to the predicted
        :math:`\\rho_i`-th output derivatives changes the law by ``-G⁺ δ``; for square
        invertible G and R = 0 it is :math:`G^{-1}`, otherwise the weighted pseudo-inverse
        :math:`[H^{-1}]_{0\\cdot}[G^\\mathsf{T} S_{00}; \\dots; G^\\mathsf{T} S_{r0}]`.
    hessian : casadi.Function
        ``"rmpc_hessian"``: ``(x, p) -> H`` ((r+1) n_u square), the Hessian of the cost in
        the time-scaled decision variables :math:`[u; T\dot u; \dots; T^r u^{(r)}]`.
    hessian_condition : float
        Largest condition number of H over the sample points of the derivation.
    n_operations : int
        Instruction count of ``law``.
    u_limits : (numpy.ndarray, numpy.ndarray) or None
        Saturation bounds (lo, hi) applied by ``law``, input units.
    Q, R : numpy.ndarray
        Output weight (m × m) and input weight (n_u × n_u) used.
    cse : bool
        Whether the functions were built with common-subexpression elimination
        (:attr:`DerivationSettings.cse`); :func:`law_with_limits` builds its law the same way.
    """

    law: ca.Function
    law_unsaturated: ca.Function
    n_x: int
    n_u: int
    n_p: int
    n_w: int
    n_outputs: int
    relative_degrees: tuple[int, ...]
    control_order: int
    horizon: float
    gains: tuple[np.ndarray, ...]
    error_roots: tuple[np.ndarray, ...]
    hurwitz: bool
    error_states: ca.Function
    decoupling: ca.Function
    pseudo_inverse: ca.Function
    hessian: ca.Function
    hessian_condition: float
    n_operations: int
    u_limits: tuple[np.ndarray, np.ndarray] | None
    Q: np.ndarray = field(repr=False)
    R: np.ndarray = field(repr=False)
    cse: bool = True

    def block(self, sample_time: float, *, state: Signal | None = None,
              road: Signal | None = None, command: Signal | None = None,
              road_known: bool = True, saturated: bool = True,
              name: str = "rmpc") -> CasadiBlock:
        """The law as a memoryless block ``(state, road) -> command``, reference w = 0.

        Parameters
        ----------
        sample_time : float
            [s] at which the law is evaluated (zero-order hold).
        state, road, command : Signal, optional
            Ports; default ``plant_state`` (n_x), ``road`` (n_p) [m] and ``command`` (n_u),
            units ``"-"`` (give your own to carry units).
        road_known : bool
            False: the law is evaluated with p = 0 (the road input is kept but ignored).
        saturated : bool
            Use :attr:`law` (True) or :attr:`law_unsaturated`.
        """
        state = state or Signal("plant_state", self.n_x, "-")
        road = road or Signal("road", self.n_p, "m")
        command = command or Signal("command", self.n_u, "-")
        x = ca.SX.sym("x", 0)
        xs = ca.SX.sym(state.name, self.n_x)
        p = ca.SX.sym(road.name, self.n_p)
        fun = self.law if saturated else self.law_unsaturated
        u = fun(xs, ca.SX.zeros(self.n_w), p if road_known else ca.SX.zeros(self.n_p))
        step = ca.Function(f"{name}_step", [x, xs, p], [x, u],
                           ["x", state.name, road.name], ["x_next", command.name])
        return CasadiBlock(step, [state, road], [command], sample_time, name=name)

    @property
    def reference_offsets(self) -> tuple[int, ...]:
        """Start index of each output's block ``[w_i, ..., w_i^(ρ_i+r)]`` in ``w``."""
        offs = [0]
        for rho in self.relative_degrees:
            offs.append(offs[-1] + rho + self.control_order + 1)
        return tuple(offs[:-1])

    def _vector(self, v: object, n: int, name: str) -> np.ndarray:
        if v is None:
            return np.zeros(n)
        try:
            a = np.asarray(v, dtype=float).reshape(-1)
        except (TypeError, ValueError) as exc:
            raise ParameterError(f"{name}: got {v!r}; allowed: {n} finite numbers") from exc
        if a.size != n or not np.all(np.isfinite(a)):
            raise ParameterError(f"{name}: got {a.tolist()}; allowed: {n} finite numbers")
        return a

    def evaluate(self, x: Sequence[float], w: Sequence[float] | None = None,
                 p: Sequence[float] | None = None) -> np.ndarray:
        """Evaluate the law numerically.

        Parameters
        ----------
        x : array_like, shape (n_x,)
            State, model units.
        w : array_like, shape (n_w,), optional
            Reference stack; default zeros (regulation to the origin).
        p : array_like, shape (n_p,), optional
            Exogenous input; default zeros.

        Returns
        -------
        numpy.ndarray, shape (n_u,)
            Input, model units.

        Raises
        ------
        DesignError
            If the law is not finite at this point (G singular or outside the model's domain).
        """
        xa = self._vector(x, self.n_x, "x")
        wa = self._vector(w, self.n_w, "w")
        pa = self._vector(p, self.n_p, "p")
        u = np.asarray(self.law(xa, wa, pa), dtype=float).reshape(-1)
        if not np.all(np.isfinite(u)):
            raise DesignError(
                f"rmpc_law at x={xa.tolist()}: got u={u.tolist()}; allowed: finite values "
                "(the Hessian is singular here or the state is outside the model's domain)"
            )
        return u


def _weight(M: object, n: int, name: str) -> np.ndarray:
    """Symmetric PSD n×n weight; a 1-D array is a diagonal, a scalar a multiple of I."""
    try:
        A = np.asarray(M, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"{name}: got {M!r}; allowed: a symmetric PSD {n}x{n} matrix") from exc
    if A.ndim == 0:
        A = float(A) * np.eye(n)
    elif A.ndim == 1 and A.size == n:
        A = np.diag(A)
    if A.shape != (n, n) or not np.all(np.isfinite(A)):
        raise ParameterError(
            f"{name}: got shape {A.shape} / values {A.tolist()}; allowed: a finite symmetric "
            f"PSD {n}x{n} matrix (or {n} diagonal entries)"
        )
    scale = max(float(np.max(np.abs(A))), 1e-300)
    # 1e-12 relative: far above round-off of user-typed symmetric matrices (~1e-16).
    if np.max(np.abs(A - A.T)) > 1e-12 * scale:
        raise ParameterError(f"{name}: got a non-symmetric matrix {A.tolist()}; allowed: "
                             "symmetric")
    A = 0.5 * (A + A.T)
    eig = np.linalg.eigvalsh(A)
    if eig.size and eig[0] < -1e-12 * scale:
        raise ParameterError(f"{name}: got smallest eigenvalue {eig[0]:.3g}; allowed: positive "
                             "semidefinite (all eigenvalues >= 0)")
    return A


def _limits(u_limits: object, n_u: int) -> tuple[np.ndarray, np.ndarray] | None:
    if u_limits is None:
        return None
    try:
        lo = np.asarray(u_limits[0], dtype=float).reshape(-1)  # type: ignore[index]
        hi = np.asarray(u_limits[1], dtype=float).reshape(-1)  # type: ignore[index]
    except (TypeError, ValueError, IndexError, KeyError) as exc:
        raise ParameterError(f"u_limits: got {u_limits!r}; allowed: a pair (lo, hi) of "
                             f"{n_u} values") from exc
    if lo.size == 1:
        lo = np.full(n_u, lo[0])
    if hi.size == 1:
        hi = np.full(n_u, hi[0])
    if lo.size != n_u or hi.size != n_u or np.any(np.isnan(lo)) or np.any(np.isnan(hi)) or (
        np.any(lo >= hi)
    ):
        raise ParameterError(
            f"u_limits: got lo={lo.tolist()}, hi={hi.tolist()}; allowed: {n_u} values each, "
            "no NaN, lo < hi (±inf allowed)"
        )
    return lo, hi


def saturate(u: ca.SX, limits: tuple[np.ndarray, np.ndarray] | None) -> ca.SX:
    """Clip each entry of ``u`` to [lo, hi] (an infinite bound is skipped); None: no clip."""
    if limits is None:
        return u
    lo, hi = limits
    out = []
    for k in range(u.numel()):
        uk = u[k]
        if np.isfinite(lo[k]):
            uk = ca.fmax(uk, float(lo[k]))
        if np.isfinite(hi[k]):
            uk = ca.fmin(uk, float(hi[k]))
        out.append(uk)
    return ca.vertcat(*out)


def _ldl_solve(H: ca.SX, B: ca.SX) -> ca.SX:
    """Symbolic solution of H X = B for a symmetric positive definite H, by LDL^T.

    Without pivoting, LDL^T is backward stable for SPD matrices (Higham, *Accuracy and
    Stability of Numerical Algorithms*, §10.1), which the cost Hessian is whenever the design
    is not singular (checked numerically before this is used). It is more accurate than
    CasADi's generic symbolic solve (cofactors up to 3x3, unpivoted QR above).
    """
    n = H.size1()
    L = [[None] * n for _ in range(n)]
    d: list[ca.SX] = []
    for j in range(n):
        dj = H[j, j]
        for k in range(j):
            dj = dj - L[j][k] ** 2 * d[k]
        d.append(dj)
        for i in range(j + 1, n):
            lij = H[i, j]
            for k in range(j):
                lij = lij - L[i][k] * L[j][k] * d[k]
            L[i][j] = lij / dj
    cols = []
    for c in range(B.size2()):
        y: list[ca.SX] = []
        for i in range(n):
            yi = B[i, c]
            for k in range(i):
                yi = yi - L[i][k] * y[k]
            y.append(yi)
        z = [y[i] / d[i] for i in range(n)]
        xs: list[ca.SX | None] = [None] * n
        for i in reversed(range(n)):
            xi = z[i]
            for k in range(i + 1, n):
                xi = xi - L[k][i] * xs[k]
            xs[i] = xi
        cols.append(ca.vertcat(*xs))
    return ca.horzcat(*cols)


def _opts(cse: bool) -> dict:
    return {"cse": True} if cse else {}


def _check_hessian(
    H_fun: ca.Function,
    system: ControlAffineSystem,
    settings: DerivationSettings,
) -> float:
    """Worst condition number of H over the sample points; DesignError if singular."""
    xs, ps = sample_points(system.n_x, system.n_p, settings.n_samples, settings.seed,
                           settings.sample_box)
    worst = 0.0
    worst_at: np.ndarray | None = None
    n_finite = 0
    for xk, pk in zip(xs, ps, strict=True):
        H = np.asarray(H_fun(xk, pk), dtype=float)
        if not np.all(np.isfinite(H)):
            continue
        n_finite += 1
        sv = np.linalg.svd(H, compute_uv=False)
        cond = math.inf if sv[-1] <= 0 else float(sv[0] / sv[-1])
        if cond >= worst:
            worst, worst_at = cond, xk
    if n_finite == 0:
        raise DesignError(
            f"Hessian H(x): not finite at any of the {len(xs)} sample points; allowed: a "
            "sample_box inside the model's domain (DerivationSettings.sample_box)"
        )
    if worst > settings.cond_limit:
        at = np.array2string(np.asarray(worst_at), precision=3)
        raise DesignError(
            f"Hessian H(x) of the predictive cost is singular: condition number {worst:.3g} at "
            f"sample point x={at}; allowed: condition number <= {settings.cond_limit:.3g} "
            "(G rank deficient with R = 0? use R > 0 or fewer inputs than independent outputs)"
        )
    return worst


def derive_rmpc(
    system: ControlAffineSystem,
    horizon: float,
    control_order: int = 0,
    Q: object = None,
    R: object = None,
    *,
    u_limits: tuple[Sequence[float], Sequence[float]] | None = None,
    degrees: Sequence[int] | None = None,
    settings: DerivationSettings | None = None,
) -> RMPCLaw:
    r"""Derive the closed-form predictive law of a control-affine system.

    See the module docstring for the derivation.

    Parameters
    ----------
    system : ControlAffineSystem
        The model; its outputs ``h`` are the tracked quantities.
    horizon : float
        Prediction horizon :math:`T`, s, > 0.
    control_order : int, optional
        :math:`r \ge 0`: derivatives of u kept in the prediction (0: u constant).
    Q : array_like, optional
        Output weight, symmetric PSD m × m (1-D: diagonal; scalar: multiple of I), in
        1/(output unit)² per s; default identity.
    R : array_like, optional
        Input weight, symmetric PSD n_u × n_u (same shorthand), default zero.
    u_limits : (lo, hi), optional
        Saturation of the law's output, per input (scalars broadcast; ±inf allowed). Recorded
        in :attr:`RMPCLaw.u_limits`.
    degrees : sequence of int, optional
        Relative degrees; default computed with :func:`~ehas.design.lie.relative_degrees`.
        Given ones are verified against the computed ones.
    settings : DerivationSettings, optional
        Sampling and numerical settings.

    Returns
    -------
    RMPCLaw

    Raises
    ------
    ParameterError
        Bad T, r, Q, R, u_limits or degrees.
    DesignError
        Undefined relative degree, or a singular Hessian (e.g. R = 0 with rank-deficient G),
        reported with its condition number at a sample point.
    """
    settings = DerivationSettings() if settings is None else settings
    if not isinstance(settings, DerivationSettings):
        raise ParameterError(f"settings: got {type(settings).__name__}; allowed: "
                             "DerivationSettings")
    if not isinstance(system, ControlAffineSystem):
        raise ParameterError(f"system: got {type(system).__name__}; allowed: "
                             "ControlAffineSystem")
    T = positive("", "horizon", horizon, unit="s")
    r = integer_at_least("", "control_order", control_order, 0)
    m, n_u, n_x, n_p = system.n_outputs, system.n_u, system.n_x, system.n_p
    Qa = np.eye(m) if Q is None else _weight(Q, m, "Q")
    Ra = np.zeros((n_u, n_u)) if R is None else _weight(R, n_u, "R")
    limits = _limits(u_limits, n_u)

    deg_kwargs = {
        "n_samples": settings.n_samples,
        "seed": settings.seed,
        "sample_box": settings.sample_box,
        "zero_tol": settings.zero_tol,
    }
    if degrees is None:
        deg = relative_degrees(system, settings.max_degree, **deg_kwargs)
    else:
        given = tuple(degrees)
        if len(given) != m or not all(
            isinstance(d, int | np.integer) and not isinstance(d, bool) and d >= 0 for d in given
        ):
            raise ParameterError(f"degrees: got {given!r}; allowed: {m} integers >= 0")
        given = tuple(int(d) for d in given)
        try:
            found = relative_degrees(system, max(given), **deg_kwargs)
        except DesignError as exc:
            raise DesignError(f"degrees: got {given}, but the system disagrees: {exc}") from exc
        if found != given:
            raise DesignError(f"degrees: got {given}; the system's relative degrees are {found}")
        deg = given

    tp = taylor_prediction(system, deg, r)
    orders = [rho + r for rho in deg]
    offsets = np.concatenate([[0], np.cumsum([o + 1 for o in orders])]).astype(int)
    n_w = int(offsets[-1])
    w = ca.SX.sym("w", n_w)
    x, p = system.x, system.p

    # a: free part of the predicted error coefficients, same layout as w.
    a = ca.vertcat(*[tp.coefficients[i][k] - w[int(offsets[i]) + k]
                     for i in range(m) for k in range(orders[i] + 1)])
    G = tp.decoupling
    Gt = G.T

    # Numeric weight matrices: D_j maps a to d_j, S_jk couples the input blocks.
    D = []
    for j in range(r + 1):
        Dj = np.zeros((m, n_w))
        for i in range(m):
            for l_out in range(m):
                if Qa[i, l_out] == 0.0:
                    continue
                for b in range(orders[l_out] + 1):
                    Dj[i, offsets[l_out] + b] = Qa[i, l_out] * _pi(deg[i] + j, b, T)
        D.append(Dj)
    S = [[np.array([[Qa[i, l_out] * _pi(deg[i] + j, deg[l_out] + k, T) for l_out in range(m)]
                    for i in range(m)]) for k in range(r + 1)] for j in range(r + 1)]

    # Time scaling: the solve works in the variables T^j u^(j), which removes the spread of
    # powers of T between the blocks of H (only the Hilbert-like conditioning of the
    # rational Gram matrix remains). u itself (j = 0) is unscaled.
    for j in range(r + 1):
        D[j] = D[j] / T**j
        for k in range(r + 1):
            S[j][k] = S[j][k] / T ** (j + k)
    GtS = [[ca.mtimes(Gt, ca.DM(S[j][k])) for k in range(r + 1)] for j in range(r + 1)]
    H = ca.blockcat([[ca.mtimes(GtS[j][k], G) + (_pi(j, k, T) / T ** (j + k)) * ca.DM(Ra)
                      for k in range(r + 1)] for j in range(r + 1)])
    b = ca.vertcat(*[ca.mtimes(Gt, ca.mtimes(ca.DM(D[j]), a)) for j in range(r + 1)])

    opts = _opts(settings.cse)
    H_fun = ca.Function("rmpc_hessian", [x, p], [H], ["x", "p"], ["H"], opts)
    cond = _check_hessian(H_fun, system, settings)

    v = _ldl_solve(H, b)
    u = -v[:n_u]
    law_unsat = ca.Function("rmpc_law_unsat", [x, w, p], [u], ["x", "w", "p"], ["u"], opts)
    law = ca.Function("rmpc_law", [x, w, p], [saturate(u, limits)], ["x", "w", "p"], ["u"],
                      opts)

    P = _ldl_solve(H, ca.vertcat(*[GtS[j][0] for j in range(r + 1)]))
    pinv = ca.Function("rmpc_pinv", [x, p], [P[:n_u, :]], ["x", "p"], ["Gpinv"], opts)
    dec = ca.Function("rmpc_decoupling", [x, p], [G], ["x", "p"], ["G"], opts)
    e = ca.vertcat(*[tp.coefficients[i][k] - w[int(offsets[i]) + k]
                     for i in range(m) for k in range(deg[i])])
    if e.numel() == 0:
        e = ca.SX(0, 1)
    err = ca.Function("rmpc_error", [x, w, p], [e], ["x", "w", "p"], ["e"], opts)

    gains = tuple(chen_gains(rho, r, T) for rho in deg)
    roots_flags = [error_dynamics_roots(K) for K in gains]
    return RMPCLaw(
        law=law,
        law_unsaturated=law_unsat,
        n_x=n_x,
        n_u=n_u,
        n_p=n_p,
        n_w=n_w,
        n_outputs=m,
        relative_degrees=tuple(deg),
        control_order=r,
        horizon=T,
        gains=gains,
        error_roots=tuple(rf[0] for rf in roots_flags),
        hurwitz=all(rf[1] for rf in roots_flags),
        error_states=err,
        decoupling=dec,
        pseudo_inverse=pinv,
        hessian=H_fun,
        hessian_condition=cond,
        n_operations=int(law.n_instructions()),
        u_limits=limits,
        Q=Qa,
        R=Ra,
        cse=settings.cse,
    )


def law_with_limits(
    law: RMPCLaw, u_limits: tuple[Sequence[float], Sequence[float]] | None
) -> RMPCLaw:
    """The same law with new saturation bounds (None removes them).

    Parameters
    ----------
    law : RMPCLaw
    u_limits : (lo, hi) or None
        Per-input bounds, input units (scalars broadcast; ±inf allowed).

    Returns
    -------
    RMPCLaw
        ``law`` and ``u_limits`` replaced, everything else shared.
    """
    limits = _limits(u_limits, law.n_u)
    fun = law.law_unsaturated
    x = ca.SX.sym("x", law.n_x)
    w = ca.SX.sym("w", law.n_w)
    p = ca.SX.sym("p", law.n_p)
    u = saturate(fun(x, w, p), limits)
    new = ca.Function("rmpc_law", [x, w, p], [u], ["x", "w", "p"], ["u"], _opts(law.cse))
    return replace(law, law=new, u_limits=limits, n_operations=int(new.n_instructions()))
