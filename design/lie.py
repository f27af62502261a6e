r"""Lie derivatives, relative degrees and Taylor output prediction of control-affine systems.

The systems handled here have the form

.. math::

    \dot x = f(x, p) + g(x, p)\,u, \qquad y = h(x, u, p) = h_0(x, p) + D(x, p)\,u,

with state :math:`x \in \mathbb{R}^{n_x}`, input :math:`u \in \mathbb{R}^{n_u}`, exogenous
input :math:`p \in \mathbb{R}^{n_p}` (held constant over a prediction horizon, for instance
the road height under the wheels) and :math:`m` outputs. A direct feedthrough :math:`D` is
allowed; an output with a nonzero row of :math:`D` has relative degree 0.

Everything is symbolic CasADi ``SX``. Each Lie derivative :math:`L_f^k h` is built from
:math:`L_f^{k-1} h` by one directional derivative (never from scratch), which keeps the
expression graphs small. Units follow the model: if :math:`h` is in m and time in s,
:math:`L_f^k h` is in m/s\ :sup:`k`.

This module is generic: it knows nothing about suspensions.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ehas.errors import DesignError, ParameterError
from ehas.validation import integer_at_least, non_negative

__all__ = [
    "ControlAffineSystem",
    "LieDerivatives",
    "DecouplingCheck",
    "TaylorPrediction",
    "lie_derivative",
    "lie_derivatives",
    "relative_degrees",
    "decoupling_matrix",
    "check_decoupling",
    "taylor_prediction",
    "sample_points",
    "dynamic_extension",
    "extended_dynamics",
]

#: Absolute level below which a sampled Lie derivative counts as numerically zero.
#: Round-off of order-one expressions is ~1e-16; 1e-10 leaves six decades of margin.
DEFAULT_ZERO_TOL = 1e-10


def _is_symbolic_column(v: ca.SX) -> bool:
    return isinstance(v, ca.SX) and v.size2() == 1 and (v.numel() == 0 or v.is_valid_input())


def _short(expr: ca.SX, limit: int = 60) -> str:
    text = str(expr)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _sx_column(v: ca.SX | float | Sequence[float], name: str) -> ca.SX:
    if isinstance(v, ca.SX):
        return v
    if isinstance(v, ca.MX):
        raise ParameterError(f"{name}: got a casadi.MX expression; only casadi.SX is allowed")
    try:
        return ca.SX(ca.DM(v))
    except Exception as exc:  # casadi raises NotImplementedError/RuntimeError variants
        raise ParameterError(
            f"{name}: got {type(v).__name__}, which is not a casadi.SX expression"
        ) from exc


def sample_points(
    n_x: int,
    n_p: int,
    n_samples: int,
    seed: int = 0,
    sample_box: tuple[Sequence[float], Sequence[float]] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Draw random sample points of the state and the exogenous input.

    Parameters
    ----------
    n_x, n_p : int
        Number of states and of exogenous inputs.
    n_samples : int
        Number of points, at least 1.
    seed : int, optional
        Seed of ``numpy.random.default_rng``.
    sample_box : (lo, hi), optional
        Lower and upper bounds of the box over the concatenation ``[x; p]`` (length
        ``n_x + n_p``), in the units of the model. Default: ``[-1, 1]`` for every entry.

    Returns
    -------
    xs : ndarray, shape (n_samples, n_x)
    ps : ndarray, shape (n_samples, n_p)
    """
    if isinstance(n_samples, bool) or not isinstance(n_samples, int | np.integer) or n_samples < 1:
        raise ParameterError(f"n_samples: got {n_samples!r}; allowed: an integer >= 1")
    n = n_x + n_p
    if sample_box is None:
        lo, hi = -np.ones(n), np.ones(n)
    else:
        try:
            lo = np.asarray(sample_box[0], dtype=float).reshape(-1)
            hi = np.asarray(sample_box[1], dtype=float).reshape(-1)
        except (TypeError, ValueError, IndexError) as exc:
            raise ParameterError(
                f"sample_box: got {sample_box!r}; allowed: a pair (lo, hi) of arrays of "
                f"length n_x + n_p = {n}"
            ) from exc
        if lo.size != n or hi.size != n:
            raise ParameterError(
                f"sample_box: got bounds of lengths {lo.size} and {hi.size}; allowed: "
                f"length n_x + n_p = {n}"
            )
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo <= hi)):
            raise ParameterError(
                f"sample_box: got lo={lo.tolist()}, hi={hi.tolist()}; allowed: finite "
                "bounds with lo <= hi"
            )
    rng = np.random.default_rng(seed)
    pts = lo + (hi - lo) * rng.random((n_samples, n))
    return pts[:, :n_x], pts[:, n_x:]


def _eval_samples(fun: ca.Function, xs: np.ndarray, ps: np.ndarray) -> list[np.ndarray]:
    return [np.asarray(fun(xk, pk), dtype=float) for xk, pk in zip(xs, ps, strict=True)]


@dataclass(frozen=True)
class ControlAffineSystem:
    r"""A control-affine system :math:`\dot x = f + g u`, :math:`y = h`.

    Attributes
    ----------
    x : casadi.SX, shape (n_x, 1)
        Symbolic state (units of the model, SI).
    u : casadi.SX, shape (n_u, 1)
        Symbolic control input.
    p : casadi.SX, shape (n_p, 1)
        Symbolic exogenous input, held constant over a prediction horizon; may be empty,
        ``casadi.SX(0, 1)``.
    f : casadi.SX, shape (n_x, 1)
        Drift vector field :math:`f(x, p)`; must not depend on ``u``.
    g : casadi.SX, shape (n_x, n_u)
        Input matrix :math:`g(x, p)`; must not depend on ``u``.
    h : casadi.SX, shape (m, 1)
        Outputs :math:`h(x, u, p)`. They may depend on ``u``, affinely (feedthrough; such an
        output has relative degree 0).

    Raises
    ------
    ParameterError
        If a shape is wrong or ``x``, ``u``, ``p`` are not purely symbolic columns.
    DesignError
        If ``f`` or ``g`` depend on ``u``, or ``h`` is not affine in ``u`` (checked
        structurally, then numerically at 20 points of ``[-1, 1]`` drawn with
        ``numpy.random.default_rng(0)``, as in :meth:`from_dynamics`).
    """

    x: ca.SX
    u: ca.SX
    p: ca.SX
    f: ca.SX
    g: ca.SX
    h: ca.SX

    def __post_init__(self) -> None:
        for name in ("x", "u", "p"):
            v = getattr(self, name)
            if not _is_symbolic_column(v):
                raise ParameterError(
                    f"ControlAffineSystem.{name}: got {type(v).__name__} of shape "
                    f"{getattr(v, 'shape', '?')}; allowed: a column of casadi.SX symbols"
                )
        if self.x.numel() < 1 or self.u.numel() < 1:
            raise ParameterError(
                f"ControlAffineSystem: got n_x={self.x.numel()}, n_u={self.u.numel()}; "
                "allowed: at least one state and one input"
            )
        object.__setattr__(self, "f", _sx_column(self.f, "ControlAffineSystem.f"))
        object.__setattr__(self, "g", _sx_column(self.g, "ControlAffineSystem.g"))
        object.__setattr__(self, "h", _sx_column(self.h, "ControlAffineSystem.h"))
        n_x, n_u = self.n_x, self.n_u
        if self.f.shape != (n_x, 1):
            raise ParameterError(f"ControlAffineSystem.f: got shape {self.f.shape}; allowed: "
                                 f"({n_x}, 1)")
        if self.g.shape != (n_x, n_u):
            raise ParameterError(f"ControlAffineSystem.g: got shape {self.g.shape}; allowed: "
                                 f"({n_x}, {n_u})")
        if self.h.size2() != 1 or self.h.size1() < 1:
            raise ParameterError(f"ControlAffineSystem.h: got shape {self.h.shape}; allowed: "
                                 "(m, 1) with m >= 1")
        for name in ("f", "g"):
            expr = getattr(self, name)
            if ca.depends_on(expr, self.u):
                raise DesignError(
                    f"ControlAffineSystem.{name}: depends on the input u; allowed: a function "
                    "of (x, p) only (use ControlAffineSystem.from_dynamics to split F(x, u, p))"
                )
        allowed = ca.vertcat(self.x, self.u, self.p)
        for name in ("f", "g", "h"):
            expr = getattr(self, name)
            free = ca.symvar(expr)
            stray = [s for s in free if not ca.depends_on(s, allowed)]
            if stray:
                raise ParameterError(
                    f"ControlAffineSystem.{name}: contains free symbols "
                    f"{[str(s) for s in stray]}; allowed: only symbols of x, u and p"
                )
        _check_affine(self.h, self.u, self.x, self.p, "output", seed=0, n_samples=20)

    @property
    def n_x(self) -> int:
        """Number of states."""
        return int(self.x.numel())

    @property
    def n_u(self) -> int:
        """Number of control inputs."""
        return int(self.u.numel())

    @property
    def n_p(self) -> int:
        """Number of exogenous inputs."""
        return int(self.p.numel())

    @property
    def n_outputs(self) -> int:
        """Number of outputs m."""
        return int(self.h.numel())

    @property
    def h0(self) -> ca.SX:
        """Outputs with the input set to zero, :math:`h_0(x, p)`, shape (m, 1)."""
        return ca.substitute(self.h, self.u, ca.SX.zeros(self.n_u, 1))

    @property
    def feedthrough(self) -> ca.SX:
        """Direct feedthrough :math:`D = \\partial h / \\partial u`, shape (m, n_u)."""
        # h is affine in u (checked on construction): evaluate dh/du at u = 0 so that terms
        # cancelling only numerically do not leave a structural dependence on u.
        return ca.substitute(ca.jacobian(self.h, self.u), self.u, ca.SX.zeros(self.n_u, 1))

    @classmethod
    def from_dynamics(
        cls,
        x: ca.SX,
        u: ca.SX,
        F: ca.SX,
        h: ca.SX,
        p: ca.SX | None = None,
        *,
        seed: int = 0,
        n_samples: int = 20,
    ) -> ControlAffineSystem:
        r"""Split general dynamics :math:`\dot x = F(x, u, p)` into :math:`f + g u`.

        :math:`f = F(x, 0, p)` and :math:`g = \partial F / \partial u`. The split is exact
        only if :math:`F` is affine in :math:`u`: this is checked structurally
        (:math:`\partial g/\partial u \equiv 0`) and, where the structure does not settle it,
        numerically at ``n_samples`` random points of :math:`(x, u, p) \in [-1, 1]` drawn with
        ``numpy.random.default_rng(seed)``.

        Parameters
        ----------
        x, u : casadi.SX
            Symbolic state (n_x, 1) and input (n_u, 1).
        F : casadi.SX, shape (n_x, 1)
            Right-hand side of the dynamics, in state units per second.
        h : casadi.SX, shape (m, 1)
            Outputs; may depend affinely on ``u``.
        p : casadi.SX, optional
            Symbolic exogenous input (n_p, 1); default none.
        seed : int, optional
            Seed of the numerical affinity check.
        n_samples : int, optional
            Number of sample points of the numerical affinity check.

        Returns
        -------
        ControlAffineSystem

        Raises
        ------
        DesignError
            If a state equation is not affine in ``u``; the message names it.
        """
        p = ca.SX(0, 1) if p is None else p
        F = _sx_column(F, "F")
        if not _is_symbolic_column(u) or u.numel() < 1:
            raise ParameterError(f"u: got shape {getattr(u, 'shape', '?')}; allowed: a "
                                 "nonempty column of casadi.SX symbols")
        if not _is_symbolic_column(x) or F.shape != (x.numel(), 1):
            raise ParameterError(f"F: got shape {F.shape}; allowed: ({x.numel()}, 1), one "
                                 "equation per state")
        _check_affine(F, u, x, p, "state equation", seed=seed, n_samples=n_samples)
        zero_u = ca.SX.zeros(u.numel(), 1)
        f = ca.substitute(F, u, zero_u)
        # F is affine in u, so dF/du does not depend on u; evaluating it at u = 0 removes
        # terms that cancel only numerically (e.g. 2 u exp(x) exp(-x) - 2 u).
        g = ca.substitute(ca.jacobian(F, u), u, zero_u)
        return cls(x=x, u=u, p=p, f=f, g=g, h=h)


def _check_affine(
    expr: ca.SX, u: ca.SX, x: ca.SX, p: ca.SX, what: str, *, seed: int, n_samples: int
) -> None:
    """Raise DesignError if some entry of ``expr`` is not affine in ``u``."""
    if not ca.depends_on(expr, u):
        return
    n_u = u.numel()
    suspicious = []
    hessians = []
    for i in range(expr.numel()):
        hess = ca.jacobian(ca.jacobian(expr[i], u), u)
        if not hess.is_zero():
            suspicious.append(i)
            hessians.append(hess)
    if not suspicious:
        return
    fun = ca.Function("affinity_check", [x, u, p], [ca.vertcat(*[ca.vec(h) for h in hessians])])
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-1.0, 1.0, size=(n_samples, x.numel() + n_u + p.numel()))
    worst = np.zeros(len(suspicious))
    n_finite = np.zeros(len(suspicious), dtype=int)
    block = n_u * n_u
    for pt in pts:
        val = np.asarray(
            fun(pt[: x.numel()], pt[x.numel() : x.numel() + n_u], pt[x.numel() + n_u :]),
            dtype=float,
        ).reshape(-1)
        for k in range(len(suspicious)):
            seg = val[k * block : (k + 1) * block]
            if np.all(np.isfinite(seg)):  # points outside the model's domain are ignored
                n_finite[k] += 1
                worst[k] = max(worst[k], float(np.max(np.abs(seg))))
    for k, i in enumerate(suspicious):
        label = f"{what} {i}"
        if what == "state equation":
            label += f" (d/dt {_short(x[i])})"
        if n_finite[k] == 0:
            raise DesignError(
                f"{label}: its second derivative with respect to u is structurally nonzero and "
                f"not finite at any of the {n_samples} sample points in [-1, 1], so control "
                f"affinity cannot be confirmed; allowed: an expression affine in u "
                f"(expression: {_short(expr[i])})"
            )
        if worst[k] > DEFAULT_ZERO_TOL:
            raise DesignError(
                f"{label} is not control-affine: its second derivative with respect to u "
                f"reaches {worst[k]:.3g} at sampled points; allowed: an expression affine in u "
                f"(expression: {_short(expr[i])})"
            )


def lie_derivative(expr: ca.SX, vector_field: ca.SX, x: ca.SX) -> ca.SX:
    r"""Lie derivative :math:`L_v \phi = (\partial \phi / \partial x)\, v`.

    Parameters
    ----------
    expr : casadi.SX, shape (k, 1)
        Function :math:`\phi(x)` (column); a scalar field gives a scalar.
    vector_field : casadi.SX, shape (n_x, 1) or (n_x, q)
        Vector field :math:`v(x)`; with ``q`` columns (an input matrix ``g``) the result is
        the (k, q) matrix :math:`(\partial\phi/\partial x) g`.
    x : casadi.SX, shape (n_x, 1)
        State with respect to which the derivative is taken.

    Returns
    -------
    casadi.SX
        Shape (k, q); units of ``expr`` times those of the field over those of ``x``.
    """
    if vector_field.size1() != x.numel():
        raise ParameterError(
            f"vector_field: got {vector_field.size1()} rows; allowed: n_x = {x.numel()}"
        )
    if vector_field.size2() == 1:
        return ca.jtimes(expr, x, vector_field)
    return ca.mtimes(ca.jacobian(expr, x), vector_field)


def _lie_chain(h0: ca.SX, f: ca.SX, x: ca.SX, order: int) -> list[ca.SX]:
    """[h0, L_f h0, ..., L_f^order h0], each built from the previous one."""
    chain = [h0]
    for _ in range(order):
        chain.append(ca.jtimes(chain[-1], x, f))
    return chain


@dataclass(frozen=True)
class LieDerivatives:
    r"""Lie derivatives of the outputs of a control-affine system.

    Attributes
    ----------
    lf : tuple of casadi.SX
        ``lf[k]`` is :math:`L_f^k h_0`, shape (m, 1), for ``k = 0 .. max_order``.
    lglf : tuple of casadi.SX
        ``lglf[k]`` is :math:`L_g L_f^k h_0`, shape (m, n_u), for ``k = 0 .. max_order - 1``.
    feedthrough : casadi.SX
        :math:`D = \partial h / \partial u`, shape (m, n_u): the input gain of relative
        degree 0.
    """

    lf: tuple[ca.SX, ...]
    lglf: tuple[ca.SX, ...]
    feedthrough: ca.SX

    def input_gain(self, k: int) -> ca.SX:
        r"""Input gain of the ``k``-th output derivative: :math:`D` for ``k = 0``, else
        :math:`L_g L_f^{k-1} h_0`."""
        return self.feedthrough if k == 0 else self.lglf[k - 1]


def lie_derivatives(system: ControlAffineSystem, max_order: int) -> LieDerivatives:
    r"""All :math:`L_f^k h` and :math:`L_g L_f^k h` up to ``max_order``.

    Each :math:`L_f^k h` is built from :math:`L_f^{k-1} h` (one directional derivative).

    Parameters
    ----------
    system : ControlAffineSystem
    max_order : int
        Highest order ``k`` of :math:`L_f^k h`, at least 0.

    Returns
    -------
    LieDerivatives
    """
    max_order = integer_at_least("", "max_order", max_order, 0)
    lf = _lie_chain(system.h0, system.f, system.x, int(max_order))
    lglf = [lie_derivative(lf[k], system.g, system.x) for k in range(int(max_order))]
    return LieDerivatives(lf=tuple(lf), lglf=tuple(lglf), feedthrough=system.feedthrough)


def relative_degrees(
    system: ControlAffineSystem,
    max_degree: int | None = None,
    n_samples: int = 20,
    seed: int = 0,
    sample_box: tuple[Sequence[float], Sequence[float]] | None = None,
    *,
    zero_tol: float = DEFAULT_ZERO_TOL,
) -> tuple[int, ...]:
    r"""Relative degree of every output.

    :math:`\rho_i` is the smallest ``k`` for which the input gain of the ``k``-th derivative,
    :math:`D_i` (``k = 0``) or :math:`L_g L_f^{k-1} h_i` (``k >= 1``), is not zero.

    A candidate is first tested structurally (CasADi's ``is_zero``). A structurally nonzero
    candidate is then evaluated at ``n_samples`` random points of ``[x; p]`` in
    ``sample_box`` (``numpy.random.default_rng(seed)``). If it is numerically zero (every
    entry ``<= zero_tol`` in magnitude) at every finite sample, it is an expression that is
    identically zero but not simplified (e.g. :math:`e^{x} e^{-x} - 1`) and it is treated
    as zero: the search continues at the next order. Samples where the expression is not
    finite (outside the model's domain) are ignored.

    Parameters
    ----------
    system : ControlAffineSystem
    max_degree : int, optional
        Largest relative degree accepted; default ``n_x`` (a well-defined relative degree of
        a system with an affine output map never exceeds it).
    n_samples : int, optional
        Number of random sample points of the numerical confirmation.
    seed : int, optional
        Seed of the sample points.
    sample_box : (lo, hi), optional
        Box over ``[x; p]`` (length ``n_x + n_p``) in model units; default ``[-1, 1]``.
    zero_tol : float, optional
        Magnitude at or below which a sampled gain counts as zero.

    Returns
    -------
    tuple of int
        :math:`\rho_i` per output.

    Raises
    ------
    DesignError
        If some output's gain stays zero up to ``max_degree`` (undefined or too large
        relative degree), or no sample point gives finite values; the message names the
        output.
    """
    if max_degree is None:
        max_degree = system.n_x
    max_degree = integer_at_least("", "max_degree", max_degree, 0)
    non_negative("", "zero_tol", zero_tol)
    xs, ps = sample_points(system.n_x, system.n_p, n_samples, seed, sample_box)
    m = system.n_outputs
    degrees: list[int | None] = [None] * m
    h0 = system.h0
    current = [h0[i] for i in range(m)]  # L_f^{k-1} h_i during the loop over k
    for k in range(int(max_degree) + 1):
        pending = [i for i in range(m) if degrees[i] is None]
        for i in pending:
            if k == 0:
                row = system.feedthrough[i, :]
            else:
                if k >= 2:
                    current[i] = ca.jtimes(current[i], system.x, system.f)
                row = lie_derivative(current[i], system.g, system.x)
            if row.is_zero():
                continue
            fun = ca.Function("gain_row", [system.x, system.p], [row])
            vals = _eval_samples(fun, xs, ps)
            finite = [v for v in vals if np.all(np.isfinite(v))]
            if not finite:
                raise DesignError(
                    f"output {i} (h[{i}] = {_short(system.h[i])}): the input gain of order "
                    f"{k} is not finite at any of the {len(vals)} sample points; allowed: a "
                    "sample_box inside the model's domain"
                )
            if max(float(np.max(np.abs(v))) for v in finite) > zero_tol:
                degrees[i] = k
        if all(d is not None for d in degrees):
            break
    missing = [i for i in range(m) if degrees[i] is None]
    if missing:
        i = missing[0]
        raise DesignError(
            f"output {i} (h[{i}] = {_short(system.h[i])}): relative degree undefined or larger "
            f"than max_degree={max_degree} (the input does not appear in its derivatives of "
            f"order 0..{max_degree}); allowed: a relative degree <= {max_degree}"
        )
    return tuple(int(d) for d in degrees)  # type: ignore[arg-type]


def _check_degrees(system: ControlAffineSystem, degrees: Sequence[int]) -> tuple[int, ...]:
    try:
        items = list(degrees)
    except TypeError as exc:
        raise ParameterError(f"degrees: got {degrees!r}; allowed: a sequence of integers") from exc
    ok = len(items) == system.n_outputs and all(
        isinstance(d, int | np.integer) and not isinstance(d, bool) and d >= 0 for d in items
    )
    if not ok:
        raise ParameterError(
            f"degrees: got {tuple(items)!r}; allowed: {system.n_outputs} integers >= 0"
        )
    return tuple(int(d) for d in items)


def decoupling_matrix(system: ControlAffineSystem, degrees: Sequence[int]) -> ca.SX:
    r"""Decoupling matrix :math:`G(x, p)`, row :math:`G_i = L_g L_f^{\rho_i - 1} h_i`.

    For :math:`\rho_i = 0` the row is the feedthrough :math:`D_i`.

    Parameters
    ----------
    system : ControlAffineSystem
    degrees : sequence of int
        Relative degree of each output.

    Returns
    -------
    casadi.SX, shape (m, n_u)
    """
    deg = _check_degrees(system, degrees)
    rows = []
    top = max(deg)
    chain = _lie_chain(system.h0, system.f, system.x, max(top - 1, 0))
    for i, rho in enumerate(deg):
        if rho == 0:
            rows.append(system.feedthrough[i, :])
        else:
            rows.append(lie_derivative(chain[rho - 1][i], system.g, system.x))
    return ca.vertcat(*rows)


@dataclass(frozen=True)
class DecouplingCheck:
    """Result of :func:`check_decoupling`.

    Attributes
    ----------
    G : numpy.ndarray, shape (m, n_u)
        Decoupling matrix at the operating point.
    rank : int
        Numerical rank (numpy's default tolerance).
    condition_number : float
        Ratio of the largest to the smallest of the ``min(m, n_u)`` singular values
        (``inf`` if singular).
    singular_values : numpy.ndarray
        Singular values, descending.
    """

    G: np.ndarray
    rank: int
    condition_number: float
    singular_values: np.ndarray


def check_decoupling(
    system: ControlAffineSystem,
    degrees: Sequence[int],
    x0: Sequence[float],
    p0: Sequence[float] | None = None,
) -> DecouplingCheck:
    """Rank and condition number of the decoupling matrix at an operating point.

    Parameters
    ----------
    system : ControlAffineSystem
    degrees : sequence of int
        Relative degree of each output.
    x0 : array_like, shape (n_x,)
        Operating state, model units.
    p0 : array_like, shape (n_p,), optional
        Operating exogenous input; default zeros.

    Returns
    -------
    DecouplingCheck

    Raises
    ------
    DesignError
        If ``G`` is rank deficient (rank < min(m, n_u)) at the operating point; the message
        reports the condition number.
    """
    x0a = np.asarray(x0, dtype=float).reshape(-1)
    p0a = np.zeros(system.n_p) if p0 is None else np.asarray(p0, dtype=float).reshape(-1)
    if x0a.size != system.n_x or not np.all(np.isfinite(x0a)):
        raise ParameterError(f"x0: got {x0a.tolist()}; allowed: {system.n_x} finite values")
    if p0a.size != system.n_p or not np.all(np.isfinite(p0a)):
        raise ParameterError(f"p0: got {p0a.tolist()}; allowed: {system.n_p} finite values")
    G_expr = decoupling_matrix(system, degrees)
    G = np.asarray(ca.Function("G", [system.x, system.p], [G_expr])(x0a, p0a), dtype=float)
    G = G.reshape(system.n_outputs, system.n_u)
    if not np.all(np.isfinite(G)):
        raise DesignError(f"decoupling matrix at x0={x0a.tolist()}: not finite ({G.tolist()})")
    sv = np.linalg.svd(G, compute_uv=False)
    rank = int(np.linalg.matrix_rank(G))
    k = min(G.shape)
    cond = float(sv[0] / sv[k - 1]) if sv[k - 1] > 0 else math.inf
    if rank < k:
        raise DesignError(
            f"decoupling matrix G at x0={x0a.tolist()}: singular, rank {rank} < {k}, "
            f"condition number {cond:.3g}; allowed: full rank min(m, n_u) = {k}"
        )
    return DecouplingCheck(G=G, rank=rank, condition_number=cond, singular_values=sv)


@dataclass(frozen=True)
class TaylorPrediction:
    r"""Taylor prediction of the outputs over a horizon, as polynomials in :math:`\tau`.

    With the input over the horizon :math:`u(t+\tau) = \sum_{j=0}^{r} \tau^j/j!\, u^{(j)}`,

    .. math::

        \hat y_i(t+\tau) = \sum_{k=0}^{\rho_i + r} \frac{\tau^k}{k!}\,
            \Big(L_f^k h_i + [k \ge \rho_i]\, G_i\, u^{(k-\rho_i)}\Big),

    that is :math:`y_i^{(\rho_i+j)} \approx L_f^{\rho_i+j} h_i + G_i u^{(j)}`. The
    derivatives of order :math:`\rho_i + j`, :math:`j \ge 1`, also contain nonlinear terms in
    :math:`u, \dot u, \dots, u^{(j-1)}` (and :math:`x`); they are neglected here. These
    neglected terms are the :math:`P_{n-\rho-1}` of the paper (eq. 16) that its fuzzy logic
    system approximates.

    Attributes
    ----------
    degrees : tuple of int
        :math:`\rho_i`.
    control_order : int
        :math:`r`.
    coefficients : tuple of tuple of casadi.SX
        ``coefficients[i][k]`` is the free part :math:`L_f^k h_i` (scalar SX, function of
        ``x`` and ``p``) of the coefficient of :math:`\tau^k/k!`, ``k = 0 .. rho_i + r``.
    input_gains : tuple of casadi.SX
        ``input_gains[i]`` is :math:`G_i`, shape (1, n_u): the coefficient of
        :math:`\tau^{\rho_i+j}/(\rho_i+j)!` gains :math:`G_i u^{(j)}`, ``j = 0 .. r``.
    """

    degrees: tuple[int, ...]
    control_order: int
    coefficients: tuple[tuple[ca.SX, ...], ...]
    input_gains: tuple[ca.SX, ...]

    @property
    def decoupling(self) -> ca.SX:
        """Decoupling matrix G, shape (m, n_u)."""
        return ca.vertcat(*self.input_gains)

    def predict(self, tau: float | ca.SX, v: ca.SX) -> ca.SX:
        r"""Symbolic :math:`\hat y(t+\tau)`, shape (m, 1), for ``v = [u; u'; ...; u^(r)]``.

        Parameters
        ----------
        tau : float or casadi.SX
            Time ahead, s.
        v : casadi.SX, shape ((r+1) n_u, 1)
            Input and its derivatives at time t.
        """
        n_u = self.input_gains[0].size2()
        out = []
        for i, rho in enumerate(self.degrees):
            yi = 0
            for k, c in enumerate(self.coefficients[i]):
                term = c
                if k >= rho:
                    j = k - rho
                    term = term + ca.mtimes(self.input_gains[i], v[j * n_u : (j + 1) * n_u])
                yi = yi + tau**k / math.factorial(k) * term
            out.append(yi)
        return ca.vertcat(*out)


def taylor_prediction(
    system: ControlAffineSystem, degrees: Sequence[int], control_order: int
) -> TaylorPrediction:
    r"""Taylor prediction of order :math:`\rho_i + r` of every output.

    See :class:`TaylorPrediction` for the formula and the neglected terms.

    Parameters
    ----------
    system : ControlAffineSystem
    degrees : sequence of int
        Relative degree of each output (e.g. from :func:`relative_degrees`).
    control_order : int
        :math:`r \ge 0`: number of input derivatives kept (0: input constant over the
        horizon).

    Returns
    -------
    TaylorPrediction
    """
    deg = _check_degrees(system, degrees)
    r = integer_at_least("", "control_order", control_order, 0)
    coeffs = []
    gains = []
    h0 = system.h0
    D = system.feedthrough
    for i, rho in enumerate(deg):
        chain = _lie_chain(h0[i], system.f, system.x, rho + r)
        coeffs.append(tuple(chain))
        gains.append(D[i, :] if rho == 0 else lie_derivative(chain[rho - 1], system.g, system.x))
    return TaylorPrediction(
        degrees=deg, control_order=r, coefficients=tuple(coeffs), input_gains=tuple(gains)
    )


def dynamic_extension(system: ControlAffineSystem, name: str = "u_state") -> ControlAffineSystem:
    r"""The system with its input made a state and the input's rate the new input.

    .. math::

        x_e = \begin{bmatrix} x \\ \bar u \end{bmatrix},\qquad
        \dot x_e = \begin{bmatrix} f(x, p) + g(x, p)\,\bar u \\ 0 \end{bmatrix}
                 + \begin{bmatrix} 0 \\ I \end{bmatrix} v,\qquad
        y = h(x, \bar u, p),

    with :math:`v = \dot{\bar u}` (input units per second).  Every relative degree grows by
    one: an output with a direct feedthrough (:math:`\rho = 0`) gets :math:`\rho = 1`, so a
    design on the extended system gives it error dynamics.  The paper's own derivation
    (the control order of its eq. 16) expands the input with its derivatives in the same way.

    Nothing is differentiated here: the extended drift, input matrix and outputs are the
    original expressions with :math:`u` replaced by the new state; the Lie engine then
    differentiates them as any other system.

    Parameters
    ----------
    system : ControlAffineSystem
        The original system (n_x states, n_u inputs).
    name : str
        Name of the new state symbols (the held input).

    Returns
    -------
    ControlAffineSystem
        n_x + n_u states ``[x; u]``, n_u inputs ``v``, the same p and outputs.
    """
    if not isinstance(system, ControlAffineSystem):
        raise ParameterError(f"system: got {type(system).__name__}; allowed: "
                             "ControlAffineSystem")
    n_x, n_u = system.n_x, system.n_u
    held = ca.SX.sym(str(name), n_u)
    rate = ca.SX.sym(f"{name}_rate", n_u)
    drift = ca.substitute(system.f + ca.mtimes(system.g, system.u), system.u, held)
    h = ca.substitute(system.h, system.u, held)
    return ControlAffineSystem(
        x=ca.vertcat(system.x, held), u=rate, p=system.p,
        f=ca.vertcat(drift, ca.SX.zeros(n_u, 1)),
        g=ca.vertcat(ca.SX.zeros(n_x, n_u), ca.SX.eye(n_u)), h=h)


def extended_dynamics(dynamics: ca.Function) -> ca.Function:
    r"""A plant ``(x, u, p) -> xdot`` extended as :func:`dynamic_extension` extends a system.

    Returns ``(x_e, v, p) -> x_e_dot`` with :math:`x_e = [x; u]`, :math:`\dot u = v`: the
    plant that a law designed on the extended system runs on (its held input is a state of
    the law, integrated from the rate the law decides).

    Parameters
    ----------
    dynamics : casadi.Function
        Three inputs (state, input, exogenous input), one output (state derivative).
    """
    if not isinstance(dynamics, ca.Function) or dynamics.n_in() != 3 or dynamics.n_out() != 1:
        raise ParameterError("dynamics: allowed: a casadi.Function (x, u, p) -> xdot")
    n_x, n_u, n_p = (int(dynamics.size1_in(i)) for i in range(3))
    xe = ca.SX.sym("x_e", n_x + n_u)
    v = ca.SX.sym("v", n_u)
    p = ca.SX.sym("p", n_p)
    xdot = dynamics(xe[:n_x], xe[n_x:], p)
    return ca.Function(f"{dynamics.name()}_extended", [xe, v, p], [ca.vertcat(xdot, v)],
                       ["x", "v", "p"], ["xdot"])
