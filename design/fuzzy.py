r"""Fuzzy approximator, adaptive weight law and robust term of the RMPC law (paper eqs. 22–42).

The closed-form RMPC law :math:`U_m` (``ehas.design.rmpc``) is exact only for the model it was
derived from.  The plant's residual :math:`P_i` (neglected Taylor terms, model error, unknown
disturbances) enters the :math:`\rho_i`-th derivative of output :math:`i`.  This module adds
two corrections (docs/theory/equations.md §5–6):

.. math::

    U = U_m + U_1 + U_2,\qquad U_1 = -G^{+}(x)\,\hat\Omega^T\lambda(x),\qquad
    U_2 = -G^{+}(x)\,v_r,\quad v_{r,i} = \hat\alpha_i\tanh(\hat\alpha_i\varphi_i/\eta),

with :math:`G^{+}` the (weighted) inverse of the decoupling matrix that the nominal law itself
uses (``nominal.pseudo_inverse``; docs/theory/corrections.md: the paper's eqs. 30, 31 and 42
misprint it as :math:`G`).

Sign conventions
----------------
The tracking error is :math:`e_i = y_i - w_i` and :math:`\hat e_i = [e_i, \dot e_i, \dots,
e_i^{(\rho_i-1)}]^T`.  The residual enters positively, so with :math:`U_m` alone
:math:`e_i^{(\rho_i)} + K_{i,\rho_i-1}e_i^{(\rho_i-1)} + \dots + K_{i,0}e_i = P_i`, and with
the corrections (for a square invertible :math:`G`, so that :math:`G G^{+} = I`)

.. math::

    \dot{\hat e}_i = A_i\hat e_i + B_i\,(P_i - \hat\omega_i^T\lambda(x) - v_{r,i}),

where :math:`A_i` is the companion matrix of the gain row :math:`K_i` and
:math:`B_i = e_{\rho_i}`.  :math:`U_1` cancels the FLS estimate of :math:`P_i` and :math:`U_2`
dominates what is left.  For a non-square :math:`G` (more outputs than inputs) the
cancellation holds only in the weighted least-squares sense of the nominal law.

Lyapunov argument (per channel; drop the index :math:`i`)
---------------------------------------------------------
Write :math:`P = \omega^{*T}\lambda(x) + \varepsilon` with :math:`\|\omega^*\|\le M` and
:math:`|\varepsilon|\le\bar\varepsilon` on the region (eq. 28), :math:`\tilde\omega =
\omega^* - \hat\omega`, :math:`\alpha^* = \bar\varepsilon`, :math:`\tilde\alpha = \alpha^* -
\hat\alpha`, :math:`P_L` the solution of :math:`A^TP_L + P_LA = -Q_0` and
:math:`\varphi = B^TP_L\hat e`.  With

.. math::

    V = \tfrac12\hat e^TP_L\hat e + \tfrac{1}{2\Gamma}\tilde\omega^T\tilde\omega
        + \tfrac{1}{2\gamma_\alpha}\tilde\alpha^2

one gets :math:`\dot V = -\tfrac12\hat e^TQ_0\hat e + \varphi(\tilde\omega^T\lambda +
\varepsilon - v_r) + \tfrac1\Gamma\tilde\omega^T\dot{\tilde\omega} +
\tfrac1{\gamma_\alpha}\tilde\alpha\dot{\tilde\alpha}`.

* **Weights.**  :math:`\dot{\hat\omega} = \Gamma\lambda\varphi` cancels
  :math:`\varphi\tilde\omega^T\lambda`.  Projection (below) adds a term that is never
  positive; σ-modification :math:`\dot{\hat\omega} = \Gamma(\lambda\varphi - \sigma\hat\omega)`
  adds :math:`\sigma\tilde\omega^T\hat\omega \le \tfrac\sigma2(\|\omega^*\|^2 -
  \|\tilde\omega\|^2)`.
* **Robust term.**  Keep :math:`\hat\alpha\ge 0`.  From :math:`0\le|s|-s\tanh(s/\eta)\le
  \kappa\eta` with :math:`s=\hat\alpha\varphi`,
  :math:`\varphi v_r = \hat\alpha\varphi\tanh(\hat\alpha\varphi/\eta)\ge\hat\alpha|\varphi| -
  \kappa\eta`, hence :math:`\varphi(\varepsilon - v_r)\le(\alpha^*-\hat\alpha)|\varphi| +
  \kappa\eta = \tilde\alpha|\varphi| + \kappa\eta`.  The gain law

  .. math:: \dot{\hat\alpha} = \gamma_\alpha\,(|\varphi| - \sigma_\alpha\hat\alpha)

  cancels :math:`\tilde\alpha|\varphi|` and its leakage adds :math:`\sigma_\alpha
  \tilde\alpha\hat\alpha\le\tfrac{\sigma_\alpha}2(\alpha^{*2}-\tilde\alpha^2)`.
  :math:`\hat\alpha` is also projected onto :math:`[0, \bar\alpha]`; with
  :math:`\bar\alpha\ge\alpha^*` this adds a term that is never positive.

Altogether :math:`\dot V\le-\tfrac12\lambda_{\min}(Q_0)\|\hat e\|^2 - \tfrac\sigma2
\|\tilde\omega\|^2 - \tfrac{\sigma_\alpha}2\tilde\alpha^2 + c`, with
:math:`c = \tfrac\sigma2 M^2 + \tfrac{\sigma_\alpha}2\bar\varepsilon^2 + \kappa\eta`
per channel, i.e. :math:`\dot V\le -c_1V + c_2` (eq. 40–41) when both leakages are positive;
with pure projection the weight errors are bounded by :math:`2M` instead.

Discrete-time realisation
-------------------------
The law runs sampled at step ``dt``.  The adaptive quantities are explicit controller
states, updated by explicit Euler of their ODE followed by a projection:

* projection mode: :math:`\hat\omega^+ = \Pi_M(\hat\omega + dt\,\Gamma\lambda\varphi)` with
  the radial projection :math:`\Pi_M(v) = v\,M/\max(\|v\|, M)`.  Then
  :math:`\|\hat\omega^+\|\le M` after every step whatever the input, and, because
  :math:`\Pi_M` is the Euclidean projection onto the convex ball that contains
  :math:`\omega^*`, :math:`\|\Pi_M(v)-\omega^*\|\le\|v-\omega^*\|`: the projection never
  increases the weight part of :math:`V`.  Started on the sphere, :math:`(\Pi_M(\hat\omega +
  dt\,y) - \hat\omega)/dt = \operatorname{Proj}(y) + O(dt)`, where ``Proj`` is the standard
  *discontinuous* projection operator of :func:`weight_rate` (remove the outward radial
  component when :math:`\|\hat\omega\| = M` and :math:`\hat\omega^Ty > 0`).
* σ mode: :math:`\hat\omega^+ = (1 - dt\,\Gamma\sigma)\hat\omega + dt\,\Gamma\lambda\varphi`,
  no projection.  Since :math:`\lambda\ge 0` and :math:`\sum\lambda = 1`,
  :math:`\|\lambda\|\le 1`, so for :math:`0 < dt\,\Gamma\sigma < 1`
  :math:`\|\hat\omega_k\|\le\max(\|\hat\omega_0\|, \sup|\varphi|/\sigma)`.
* robust gain: :math:`\hat\alpha^+ = \min(\max(\hat\alpha + dt\,\gamma_\alpha(|\varphi| -
  \sigma_\alpha\hat\alpha), 0), \bar\alpha)`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

import casadi as ca
import numpy as np

from ehas.design.rmpc import RMPCLaw, companion_matrix, saturate
from ehas.errors import DesignError, ParameterError
from ehas.solvers.block import CasadiBlock, Signal
from ehas.solvers.linalg import continuous_lyapunov
from ehas.validation import finite, non_negative, positive

__all__ = [
    "KAPPA",
    "CLAMP_SPANS",
    "FuzzySettings",
    "FuzzyFit",
    "FuzzyApproximator",
    "RobustRMPCLaw",
    "fls_basis",
    "lyapunov_matrix",
    "weight_rate",
    "weight_update",
    "radial_projection",
    "robust_term",
    "alpha_rate",
    "alpha_update",
    "build_robust_law",
]

KAPPA: float = 0.2785
r"""The constant :math:`\kappa` of :math:`0\le|x| - x\tanh(x/\eta)\le\kappa\eta`, the root of
:math:`\kappa = e^{-(\kappa+1)}` (Polycarpou & Ioannou 1996)."""

CLAMP_SPANS: float = 1.0e6
"""Each FLS input is clipped to [min centre − L, max centre + L] with
L = CLAMP_SPANS · (centre span + largest width).  That far out the normalised basis has
reached its one-hot limit in double precision (the exponent gap between neighbouring sets is
of order 1e6 · spacing / width), so the clip changes no representable value for a sensible set
layout, while it keeps (x − p)² finite even for x = ±inf."""


# --------------------------------------------------------------------------------------------
# Settings
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FuzzySettings:
    """Settings of the FLS, the adaptive weight law and the robust term.

    Units: the FLS output :math:`\\hat\\omega^T\\lambda` has the unit of the output's
    :math:`\\rho`-th derivative (e.g. m/s² for a displacement with force input); the basis is
    dimensionless; :math:`\\varphi = B^TP_L\\hat e` carries the units of :math:`P_L\\hat e`.
    Gains are per second accordingly.  ``input_ranges`` and ``n_sets`` are normalised in
    ``__post_init__`` (``n_sets`` becomes a tuple with one entry per input).
    """

    input_ranges: tuple[tuple[float, float], ...]
    """(low, high) of every FLS input variable, in that variable's SI unit; low < high.  The
    fuzzy-set centres are spread uniformly over [low, high], ends included."""

    n_sets: int | tuple[int, ...] = 3
    """Number of Gaussian fuzzy sets per input (>= 2): one int for all inputs or one per input.
    The number of rules is the product over the inputs."""

    width_rule: Literal["crossing", "spacing"] = "crossing"
    """How the Gaussian width q follows from the centre spacing s.  ``"crossing"``:
    neighbouring memberships cross at ``crossing_level`` c, q = s / (2 sqrt(2 ln(1/c))), which
    for c = 0.5 is s / (2 sqrt(2 ln 2)) ≈ 0.4247 s.  ``"spacing"``: q = s."""

    crossing_level: float = 0.5
    """Membership level c at which neighbouring sets cross, in (0, 1); used by
    ``width_rule="crossing"``."""

    weight_gain: float = 1.0
    """Adaptation gain Γ (λ_ω of eq. 36) of the FLS weights, > 0."""

    weight_bound: float = 10.0
    """Bound M > 0 of the weight ball ‖ω̂_i‖ <= M (eq. 27), per output channel.  It must
    exceed the norm of the ideal weights ω* for the Lyapunov bound to hold."""

    weight_mode: Literal["projection", "sigma"] = "projection"
    """``"projection"``: gradient law with projection onto ‖ω̂‖ <= M.  ``"sigma"``:
    σ-modification ω̂' = Γ(λφ − σω̂), without projection."""

    weight_sigma: float = 0.0
    """σ-modification gain σ [1/s] (>= 0; > 0 is required in ``"sigma"`` mode; it is ignored
    in ``"projection"`` mode)."""

    eta: float = 0.01
    """Smoothing width η > 0 of the robust term α̂ tanh(α̂ φ / η); the residual it leaves
    is at most κη per channel (unit: that of α̂ φ)."""

    alpha_gain: float = 1.0
    """Adaptation gain γ_α (λ_α of eq. 36) of the robust gain α̂, > 0."""

    alpha0: float = 0.0
    """Initial robust gain α̂(0), in [0, alpha_bound] (unit of the FLS output)."""

    alpha_bound: float = 10.0
    """Upper bound ᾱ > 0 of the robust gain; α̂ is projected onto [0, ᾱ].  It should exceed
    the approximation-error bound ε̄."""

    alpha_sigma: float = 0.0
    """Leakage σ_α >= 0 [1/s] of the robust gain law α̂' = γ_α(|φ| − σ_α α̂)."""

    max_rules: int = 4096
    """Largest number of rules accepted (product of ``n_sets``); guards against building an
    expression that is too large to evaluate or export."""

    def __post_init__(self) -> None:
        ranges = self.input_ranges
        if isinstance(ranges, np.ndarray):
            ranges = ranges.tolist()
        if not isinstance(ranges, Sequence) or len(ranges) == 0:
            raise ParameterError(
                f"input_ranges = {self.input_ranges!r}: must be a non-empty sequence of "
                "(low, high) pairs"
            )
        norm: list[tuple[float, float]] = []
        for j, pair in enumerate(ranges):
            if not isinstance(pair, Sequence | np.ndarray) or len(pair) != 2:
                raise ParameterError(
                    f"input_ranges[{j}] = {pair!r}: must be a (low, high) pair"
                )
            lo = finite("FuzzySettings", f"input_ranges[{j}][0]", pair[0])
            hi = finite("FuzzySettings", f"input_ranges[{j}][1]", pair[1])
            if not lo < hi:
                raise ParameterError(
                    f"input_ranges[{j}] = ({lo}, {hi}): low must be < high"
                )
            norm.append((lo, hi))
        object.__setattr__(self, "input_ranges", tuple(norm))

        n_in = len(norm)
        sets = self.n_sets
        if isinstance(sets, int | np.integer) and not isinstance(sets, bool):
            sets_t = (int(sets),) * n_in
        elif isinstance(sets, Sequence | np.ndarray) and not isinstance(sets, str):
            sets_t = tuple(sets)
            if len(sets_t) != n_in:
                raise ParameterError(
                    f"n_sets = {self.n_sets!r}: needs one entry per input ({n_in})"
                )
        else:
            raise ParameterError(f"n_sets = {self.n_sets!r}: must be an int or a tuple of ints")
        for j, n in enumerate(sets_t):
            if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 2:
                raise ParameterError(f"n_sets[{j}] = {n!r}: must be an integer >= 2")
        sets_t = tuple(int(n) for n in sets_t)
        object.__setattr__(self, "n_sets", sets_t)
        n_rules = math.prod(sets_t)
        if isinstance(self.max_rules, bool) or not isinstance(self.max_rules, int | np.integer):
            raise ParameterError(f"max_rules = {self.max_rules!r}: must be an integer >= 1")
        if self.max_rules < 1:
            raise ParameterError(f"max_rules = {self.max_rules!r}: must be an integer >= 1")
        if n_rules > self.max_rules:
            raise ParameterError(
                f"n_sets = {sets_t}: gives {n_rules} rules, more than max_rules = "
                f"{self.max_rules}; use fewer inputs or sets, or raise max_rules"
            )

        if self.width_rule not in ("crossing", "spacing"):
            raise ParameterError(
                f"width_rule = {self.width_rule!r}: must be 'crossing' or 'spacing'"
            )
        c = finite("FuzzySettings", "crossing_level", self.crossing_level)
        if not 0.0 < c < 1.0:
            raise ParameterError(f"crossing_level = {self.crossing_level!r}: must be in (0, 1)")
        positive("FuzzySettings", "weight_gain", self.weight_gain)
        positive("FuzzySettings", "weight_bound", self.weight_bound)
        if self.weight_mode not in ("projection", "sigma"):
            raise ParameterError(
                f"weight_mode = {self.weight_mode!r}: must be 'projection' or 'sigma'"
            )
        sigma = non_negative("FuzzySettings", "weight_sigma", self.weight_sigma)
        if self.weight_mode == "sigma" and sigma <= 0.0:
            raise ParameterError(
                f"weight_sigma = {self.weight_sigma!r}: must be > 0 with weight_mode='sigma'"
            )
        positive("FuzzySettings", "eta", self.eta)
        positive("FuzzySettings", "alpha_gain", self.alpha_gain)
        abar = positive("FuzzySettings", "alpha_bound", self.alpha_bound)
        a0 = non_negative("FuzzySettings", "alpha0", self.alpha0)
        if a0 > abar:
            raise ParameterError(
                f"alpha0 = {self.alpha0!r}: must lie in [0, alpha_bound = {abar}]"
            )
        non_negative("FuzzySettings", "alpha_sigma", self.alpha_sigma)

    @property
    def n_inputs(self) -> int:
        """Number of FLS input variables."""
        return len(self.input_ranges)

    @property
    def n_rules(self) -> int:
        """Number of rules h = product of ``n_sets``."""
        return math.prod(self.n_sets)  # type: ignore[arg-type]

    def centres(self) -> tuple[np.ndarray, ...]:
        """Centres p of the fuzzy sets, one array per input, uniform over the range."""
        return tuple(
            np.linspace(lo, hi, n)
            for (lo, hi), n in zip(self.input_ranges, self.n_sets, strict=True)  # type: ignore[arg-type]
        )

    def widths(self) -> tuple[np.ndarray, ...]:
        """Gaussian widths q, one array per input (equal within an input), from the width rule."""
        out = []
        for (lo, hi), n in zip(self.input_ranges, self.n_sets, strict=True):  # type: ignore[arg-type]
            s = (hi - lo) / (n - 1)
            if self.width_rule == "crossing":
                q = s / (2.0 * math.sqrt(2.0 * math.log(1.0 / self.crossing_level)))
            else:
                q = s
            out.append(np.full(n, q))
        return tuple(out)


# --------------------------------------------------------------------------------------------
# Basis
# --------------------------------------------------------------------------------------------


def _per_input(name: str, value: object, n_in: int) -> list[np.ndarray]:
    if isinstance(value, np.ndarray) and value.ndim == 2:
        rows = [value[j] for j in range(value.shape[0])]
    elif isinstance(value, np.ndarray) and value.ndim == 1 and name == "widths":
        rows = [np.array([v]) for v in value]
    elif isinstance(value, np.ndarray) and value.ndim == 1 and n_in == 1:
        rows = [value]
    elif isinstance(value, Sequence):
        rows = [np.atleast_1d(np.asarray(v, dtype=float)) for v in value]
    else:
        raise ParameterError(
            f"{name} = {value!r}: must be a sequence of 1-D arrays or a 2-D array, one row per "
            "input"
        )
    if len(rows) != n_in:
        raise ParameterError(f"{name}: has {len(rows)} rows, the FLS has {n_in} inputs")
    out = []
    for j, r in enumerate(rows):
        r = np.asarray(r, dtype=float)
        if r.ndim != 1 or r.size == 0 or not np.all(np.isfinite(r)):
            raise ParameterError(f"{name}[{j}] = {r!r}: must be a non-empty finite 1-D array")
        out.append(r)
    return out


def fls_basis(inputs: ca.SX, centres: np.ndarray, widths: np.ndarray) -> ca.SX:
    r"""Normalised fuzzy basis :math:`\lambda(x)` over the full grid of rules (eqs. 22–24).

    .. math::

        A_{j,k}(x_j) = \exp\!\Big(-\frac{(x_j-p_{j,k})^2}{2q_{j,k}^2}\Big),\qquad
        \lambda_r(x) = \frac{\prod_j A_{j,k_j(r)}(x_j)}{\sum_{r'}\prod_j A_{j,k_j(r')}(x_j)}.

    Parameters
    ----------
    inputs : casadi.SX, shape (n_in, 1)
        The FLS input variables (SI units of each variable).
    centres : sequence of 1-D arrays or 2-D array
        Centres :math:`p_{j,k}` of the sets of input ``j`` (same unit as the input), one row
        per input; rows may have different lengths when given as a sequence.
    widths : sequence of 1-D arrays, 2-D array, or 1-D array
        Widths :math:`q_{j,k} > 0` laid out like ``centres``; a 1-D array gives one width per
        input.

    Returns
    -------
    casadi.SX, shape (h, 1)
        :math:`\lambda`, with :math:`h = \prod_j n_j`.  Rule ``r`` is the multi-index
        :math:`(k_1,\dots,k_n)` in row-major order (last input fastest), as
        ``numpy.ravel_multi_index``.  :math:`\lambda\ge 0` and :math:`\sum\lambda = 1`.

    Notes
    -----
    Numerically safe: the grid sum factorises, :math:`\sum_r\prod_j A_{j,k_j} = \prod_j\sum_k
    A_{j,k}`, so :math:`\lambda = \mu_1\otimes\dots\otimes\mu_n` with the per-input normalised
    memberships :math:`\mu_{j,k} = A_{j,k}/\sum_l A_{j,l}`.  Each :math:`\mu_j` is formed in
    the log domain, subtracting the largest exponent before ``exp``, so its denominator is
    at least 1 and it never divides 0/0 far outside the ranges.  Inputs are first clipped
    as described by :data:`CLAMP_SPANS` so that the squares stay finite.  A NaN input still
    yields NaN.
    """
    n_in = int(inputs.numel())
    if n_in == 0:
        raise ParameterError("inputs: the FLS needs at least one input variable, got 0")
    p_rows = _per_input("centres", centres, n_in)
    q_rows = _per_input("widths", widths, n_in)
    lam = None
    for j in range(n_in):
        p = p_rows[j]
        q = q_rows[j]
        if q.size == 1 and p.size > 1:
            q = np.full(p.size, q[0])
        if q.size != p.size:
            raise ParameterError(
                f"widths[{j}]: has {q.size} entries, centres[{j}] has {p.size}"
            )
        if np.any(q <= 0.0):
            raise ParameterError(f"widths[{j}] = {q!r}: every width must be > 0")
        span = float(p.max() - p.min())
        reach = CLAMP_SPANS * (span + float(q.max()))
        xj = ca.fmin(ca.fmax(inputs[j], float(p.min()) - reach), float(p.max()) + reach)
        expo = [-0.5 * ((xj - float(pk)) / float(qk)) ** 2 for pk, qk in zip(p, q, strict=True)]
        zmax = expo[0]
        for z in expo[1:]:
            zmax = ca.fmax(zmax, z)
        a = ca.vertcat(*[ca.exp(z - zmax) for z in expo])
        mu = a / ca.sum1(a)
        lam = mu if lam is None else ca.kron(lam, mu)
    return lam


# --------------------------------------------------------------------------------------------
# Approximator
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class FuzzyFit:
    """Result of a least-squares fit of the FLS weights to samples of a target function."""

    weights: np.ndarray
    """Fitted weights ω*, shape (h,) or (h, k) for k targets."""

    max_error: np.ndarray | float
    """Largest absolute residual over the evaluation samples: the estimate of ε̄ (per target)."""

    rms_error: np.ndarray | float
    """RMS residual over the evaluation samples (per target)."""

    weight_norm: np.ndarray | float
    """‖ω*‖ (per target); the bound M of the adaptive law must exceed it."""

    n_samples: int
    """Number of samples the errors were measured on."""


class FuzzyApproximator:
    """The fuzzy logic system ŷ = ωᵀλ(x) on the grid that ``settings`` defines.

    Parameters
    ----------
    settings : FuzzySettings
        Input ranges, sets per input and width rule.
    """

    def __init__(self, settings: FuzzySettings) -> None:
        if not isinstance(settings, FuzzySettings):
            raise ParameterError(
                f"settings = {settings!r}: must be a FuzzySettings instance"
            )
        self.settings = settings
        self.centres = settings.centres()
        self.widths = settings.widths()
        self.n_inputs = settings.n_inputs
        self.n_rules = settings.n_rules
        xs = ca.SX.sym("x", self.n_inputs)
        self._basis_fn = ca.Function("fls_basis", [xs], [self.basis(xs)], ["x"], ["lambda"])

    def basis(self, x_sym: ca.SX) -> ca.SX:
        """Symbolic normalised basis λ(x), shape (n_rules, 1); see :func:`fls_basis`."""
        if int(x_sym.numel()) != self.n_inputs:
            raise ParameterError(
                f"x_sym: has {int(x_sym.numel())} entries, the FLS has {self.n_inputs} inputs"
            )
        return fls_basis(x_sym, list(self.centres), list(self.widths))

    def rule_centres(self) -> np.ndarray:
        """Centre of every rule, shape (n_rules, n_inputs), in rule order."""
        grids = np.meshgrid(*self.centres, indexing="ij")
        return np.stack([g.ravel() for g in grids], axis=1)

    def _samples(self, x: np.ndarray) -> np.ndarray:
        arr = np.asarray(x, dtype=float)
        if arr.ndim == 1:
            arr = arr.reshape(1, -1)
        if arr.ndim != 2 or arr.shape[1] != self.n_inputs:
            raise ParameterError(
                f"x: shape {np.shape(x)}, expected ({self.n_inputs},) or (N, {self.n_inputs})"
            )
        if not np.all(np.isfinite(arr)):
            raise ParameterError("x: contains a NaN or an infinite value")
        return arr

    def basis_values(self, x: np.ndarray) -> np.ndarray:
        """Numeric λ at the samples ``x`` (shape (N, n_inputs)), shape (N, n_rules)."""
        arr = self._samples(x)
        lam = self._basis_fn.map(arr.shape[0])(arr.T)
        return np.asarray(lam).T.reshape(arr.shape[0], self.n_rules)

    def evaluate(self, x: np.ndarray, weights: np.ndarray) -> np.ndarray:
        """FLS output ωᵀλ(x).

        Parameters
        ----------
        x : array, shape (n_inputs,) or (N, n_inputs)
            Input values (SI units).
        weights : array, shape (n_rules,) or (n_rules, k)
            Rule consequents ω (unit of the approximated quantity).

        Returns
        -------
        numpy.ndarray
            Shape (N,) or (N, k); a single point gives shape () or (k,).
        """
        single = np.asarray(x).ndim == 1
        lam = self.basis_values(x)
        w = np.asarray(weights, dtype=float)
        if w.shape[0] != self.n_rules or w.ndim > 2:
            raise ParameterError(
                f"weights: shape {w.shape}, expected ({self.n_rules},) or ({self.n_rules}, k)"
            )
        out = lam @ w
        return out[0] if single else out

    def sample_region(
        self, n_samples: int, seed: int = 0, method: Literal["uniform", "grid"] = "uniform"
    ) -> np.ndarray:
        """Points of the input box, shape (N, n_inputs).

        ``"uniform"`` draws ``n_samples`` points independently and uniformly over the box from
        ``numpy.random.default_rng(seed)``.  ``"grid"`` takes a tensor grid with
        ceil(n_samples^(1/n_inputs)) points per input, ends included (``seed`` unused).
        """
        if isinstance(n_samples, bool) or not isinstance(n_samples, int | np.integer):
            raise ParameterError(f"n_samples = {n_samples!r}: must be an integer >= 1")
        if n_samples < 1:
            raise ParameterError(f"n_samples = {n_samples!r}: must be an integer >= 1")
        lo = np.array([r[0] for r in self.settings.input_ranges])
        hi = np.array([r[1] for r in self.settings.input_ranges])
        if method == "uniform":
            rng = np.random.default_rng(seed)
            return lo + (hi - lo) * rng.random((int(n_samples), self.n_inputs))
        if method == "grid":
            k = max(2, math.ceil(n_samples ** (1.0 / self.n_inputs) - 1e-9))
            axes = [np.linspace(a, b, k) for a, b in zip(lo, hi, strict=True)]
            grids = np.meshgrid(*axes, indexing="ij")
            return np.stack([g.ravel() for g in grids], axis=1)
        raise ParameterError(f"method = {method!r}: must be 'uniform' or 'grid'")

    def fit_least_squares(
        self,
        samples: np.ndarray,
        targets: np.ndarray,
        *,
        check_samples: np.ndarray | None = None,
        check_targets: np.ndarray | None = None,
    ) -> FuzzyFit:
        """Least-squares weights ω* = argmin Σ (target − ωᵀλ(x))² over the samples.

        The minimum-norm solution is taken (``numpy.linalg.lstsq``).  The approximation
        error ε̄ is measured on ``check_samples``/``check_targets`` when given (an independent
        set, e.g. a fresh uniform draw from :meth:`sample_region` with another seed, which is
        the honest estimate), otherwise on the fitting samples themselves.

        Parameters
        ----------
        samples : array, shape (N, n_inputs)
            Fitting points in the input box.
        targets : array, shape (N,) or (N, k)
            Values of the target function (its SI unit).
        check_samples, check_targets : arrays, optional
            Independent evaluation set, same layout.

        Returns
        -------
        FuzzyFit
        """
        lam = self.basis_values(samples)
        y = np.asarray(targets, dtype=float)
        if y.shape[0] != lam.shape[0] or y.ndim > 2:
            raise ParameterError(
                f"targets: shape {y.shape}, expected ({lam.shape[0]},) or ({lam.shape[0]}, k)"
            )
        if not np.all(np.isfinite(y)):
            raise ParameterError("targets: contains a NaN or an infinite value")
        weights, *_ = np.linalg.lstsq(lam, y, rcond=None)
        if (check_samples is None) != (check_targets is None):
            raise ParameterError(
                "check_samples/check_targets: give both or neither"
            )
        if check_samples is not None:
            lam_c = self.basis_values(check_samples)
            y_c = np.asarray(check_targets, dtype=float)
            if y_c.shape[0] != lam_c.shape[0] or y_c.shape[1:] != y.shape[1:]:
                raise ParameterError(
                    f"check_targets: shape {y_c.shape}, expected ({lam_c.shape[0]},)"
                    f"{y.shape[1:]}"
                )
        else:
            lam_c, y_c = lam, y
        res = y_c - lam_c @ weights
        return FuzzyFit(
            weights=weights,
            max_error=np.max(np.abs(res), axis=0),
            rms_error=np.sqrt(np.mean(res**2, axis=0)),
            weight_norm=np.linalg.norm(weights, axis=0),
            n_samples=int(lam_c.shape[0]),
        )


# --------------------------------------------------------------------------------------------
# Adaptive weight law and robust term
# --------------------------------------------------------------------------------------------


def radial_projection(v: ca.SX, bound: float) -> ca.SX:
    """Euclidean projection of ``v`` onto the ball ‖v‖ <= bound: v · M / max(‖v‖, M).

    Exact identity inside the ball (M/M = 1 in floating point: sqrt(fl(M²)) = M in binary
    arithmetic) and never divides by zero (bound > 0).  The norm is taken as
    sqrt(max(‖v‖², M²)) rather than max(‖v‖, M): the same value, but differentiable at
    v = 0 (the Jacobian of ‖v‖ is 0/0 there), so that a law with zero initial weights can be
    linearised at rest (the closed-loop mode analysis of the robust law).
    """
    m = positive("", "weight_bound", bound)
    return v * (m / ca.sqrt(ca.fmax(ca.dot(v, v), m * m)))


def weight_rate(omega: ca.SX, lam: ca.SX, phi: ca.SX, settings: FuzzySettings) -> ca.SX:
    r"""Continuous-time weight law :math:`\dot{\hat\omega}` of one channel.

    ``"projection"`` mode uses the standard discontinuous projection operator on
    :math:`\|\hat\omega\|\le M`: with :math:`y = \Gamma\lambda\varphi`,
    :math:`\operatorname{Proj}(y) = y - \hat\omega\hat\omega^Ty/\|\hat\omega\|^2` when
    :math:`\|\hat\omega\|\ge M` and :math:`\hat\omega^Ty > 0`, else :math:`y`.
    ``"sigma"`` mode: :math:`\Gamma(\lambda\varphi - \sigma\hat\omega)`.
    Units: weight unit per second.
    """
    g = settings.weight_gain
    if settings.weight_mode == "sigma":
        return g * (lam * phi - settings.weight_sigma * omega)
    y = g * lam * phi
    nrm2 = ca.dot(omega, omega)
    radial = ca.dot(omega, y)
    active = ca.logic_and(nrm2 >= settings.weight_bound**2, radial > 0)
    safe = ca.fmax(nrm2, settings.weight_bound**2)
    return y - ca.if_else(active, omega * (radial / safe), ca.SX.zeros(omega.shape))


def weight_update(
    omega: ca.SX, lam: ca.SX, phi: ca.SX, settings: FuzzySettings, dt: float
) -> ca.SX:
    r"""Sampled weight update of one channel, step ``dt`` [s] (see module notes).

    ``"projection"``: :math:`\Pi_M(\hat\omega + dt\,\Gamma\lambda\varphi)`, so
    :math:`\|\hat\omega^+\|\le M` always.  ``"sigma"``: explicit Euler of
    :math:`\Gamma(\lambda\varphi - \sigma\hat\omega)`.
    """
    h = positive("", "dt", dt)
    if settings.weight_mode == "sigma":
        return omega + h * settings.weight_gain * (lam * phi - settings.weight_sigma * omega)
    return radial_projection(omega + h * settings.weight_gain * lam * phi, settings.weight_bound)


def robust_term(alpha: ca.SX, phi: ca.SX, eta: float) -> ca.SX:
    r"""Robust term :math:`v_r = \hat\alpha\tanh(\hat\alpha\varphi/\eta)` (eq. 33), elementwise."""
    e = positive("", "eta", eta)
    return alpha * ca.tanh(alpha * phi / e)


def alpha_rate(alpha: ca.SX, phi: ca.SX, settings: FuzzySettings) -> ca.SX:
    r"""Continuous-time robust-gain law :math:`\gamma_\alpha(|\varphi| - \sigma_\alpha\hat\alpha)`,
    projected onto :math:`[0, \bar\alpha]` (rate set to zero at a bound when it points out)."""
    raw = settings.alpha_gain * (ca.fabs(phi) - settings.alpha_sigma * alpha)
    out_hi = ca.logic_and(alpha >= settings.alpha_bound, raw > 0)
    out_lo = ca.logic_and(alpha <= 0, raw < 0)
    return ca.if_else(ca.logic_or(out_hi, out_lo), ca.SX.zeros(raw.shape), raw)


def alpha_update(alpha: ca.SX, phi: ca.SX, settings: FuzzySettings, dt: float) -> ca.SX:
    r"""Sampled robust-gain update: explicit Euler, then clip to :math:`[0, \bar\alpha]`."""
    h = positive("", "dt", dt)
    raw = alpha + h * settings.alpha_gain * (ca.fabs(phi) - settings.alpha_sigma * alpha)
    return ca.fmin(ca.fmax(raw, 0.0), settings.alpha_bound)


# --------------------------------------------------------------------------------------------
# Lyapunov pieces
# --------------------------------------------------------------------------------------------


def lyapunov_matrix(a: np.ndarray, q0: np.ndarray) -> np.ndarray:
    r"""Solution :math:`P > 0` of :math:`A^TP + PA = -Q_0` for a Hurwitz :math:`A`.

    Raises
    ------
    DesignError
        If :math:`A` is not Hurwitz.
    ParameterError
        If :math:`Q_0` is not symmetric positive definite of the right size.
    """
    a = np.asarray(a, dtype=float)
    q = np.asarray(q0, dtype=float)
    n = a.shape[0]
    if q.shape != (n, n) or not np.all(np.isfinite(q)):
        raise ParameterError(f"Q0: shape {q.shape}, expected finite ({n}, {n})")
    if not np.allclose(q, q.T, rtol=0.0, atol=1e-12 * max(1.0, float(np.abs(q).max()))):
        raise ParameterError("Q0: must be symmetric")
    eq = np.linalg.eigvalsh(q)
    if eq.min() <= 0.0:
        raise ParameterError(f"Q0: eigenvalues {eq}, must all be > 0")
    roots = np.linalg.eigvals(a)
    if np.max(roots.real) >= 0.0:
        raise DesignError(
            f"error dynamics: roots {roots} are not all in the open left half plane; the "
            "Lyapunov equation has no positive definite solution"
        )
    return continuous_lyapunov(a, q)


# --------------------------------------------------------------------------------------------
# Composite law
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class RobustRMPCLaw:
    """The composite law U = U_m + U_1 + U_2 as one sampled CasADi Function with states.

    ``step(adaptive_state, x, w, p) -> (adaptive_state_next, u)``: u is computed from the
    current adaptive state; the next state is the sampled update over ``dt``.  The adaptive
    state is all ω̂_i stacked (channel by channel, n_rules each) then all α̂_i; a disabled
    term contributes no state.
    """

    step: ca.Function
    """``"rmpc_robust_step"``: (adaptive_state, x, w, p) -> (adaptive_state_next, u)."""

    n_adaptive_states: int
    """Length of the adaptive state: m·n_rules (if use_fls) + m (if use_robust)."""

    initial_state: np.ndarray
    """Initial adaptive state: zero weights, α̂ = settings.alpha0."""

    P_matrices: tuple[np.ndarray, ...]
    """Lyapunov matrices P_i (A_iᵀP_i + P_iA_i = −Q0_i), one per output channel."""

    Q0_matrices: tuple[np.ndarray, ...]
    """The Q0_i used, one per output channel."""

    phi: ca.Function
    """``"rmpc_phi"``: (x, w, p) -> φ (m,), φ_i = B_iᵀP_i ê_i."""

    basis: ca.Function | None
    """``"fls_basis"``: (x, p) -> λ (n_rules,), or None without the FLS term."""

    settings: FuzzySettings
    """The settings the law was built with."""

    nominal: RMPCLaw
    """The nominal closed-form law U_m."""

    dt: float
    """Sampling step [s] of the adaptive update."""

    use_fls: bool
    """Whether U_1 (FLS compensation) is included."""

    use_robust: bool
    """Whether U_2 (robust term) is included."""

    n_rules: int
    """Number of FLS rules h (0 without the FLS term)."""

    n_operations: int
    """Instruction count of ``step``."""

    def block(self, *, state: Signal | None = None, road: Signal | None = None,
              command: Signal | None = None, road_known: bool = True,
              name: str = "rmpc") -> CasadiBlock:
        """The composite law as a block ``(state, road) -> command`` sampled at :attr:`dt`;
        its state is the adaptive state (initially :attr:`initial_state`), reference w = 0.

        Ports and ``road_known`` as in :meth:`~ehas.design.rmpc.RMPCLaw.block`.
        """
        nom = self.nominal
        state = state or Signal("plant_state", nom.n_x, "-")
        road = road or Signal("road", nom.n_p, "m")
        command = command or Signal("command", nom.n_u, "-")
        c = ca.SX.sym("x", self.n_adaptive_states)
        xs = ca.SX.sym(state.name, nom.n_x)
        p = ca.SX.sym(road.name, nom.n_p)
        c_next, u = self.step(c, xs, ca.SX.zeros(nom.n_w),
                              p if road_known else ca.SX.zeros(nom.n_p))
        fun = ca.Function(f"{name}_step", [c, xs, p], [c_next, u],
                          ["x", state.name, road.name], ["x_next", command.name])
        return CasadiBlock(fun, [state, road], [command], self.dt, x0=self.initial_state,
                           name=name)

    def split_state(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Split an adaptive state into weights (n_rules, m) and robust gains (m,)."""
        s = np.asarray(state, dtype=float).ravel()
        if s.size != self.n_adaptive_states:
            raise ParameterError(
                f"state: has {s.size} entries, expected {self.n_adaptive_states}"
            )
        m = len(self.P_matrices)
        nw = self.n_rules * m
        weights = s[:nw].reshape(m, self.n_rules).T if self.use_fls else np.zeros((0, m))
        alpha = s[nw:] if self.use_robust else np.zeros(0)
        return weights, alpha


def _q0_list(q0: object, rhos: Sequence[int]) -> list[np.ndarray]:
    if q0 is None:
        return [np.eye(r) for r in rhos]
    if isinstance(q0, int | float) and not isinstance(q0, bool):
        v = positive("", "Q0", q0)
        return [v * np.eye(r) for r in rhos]
    if isinstance(q0, np.ndarray):
        if q0.ndim != 2:
            raise ParameterError(f"Q0: shape {q0.shape}, expected a square 2-D array")
        return [np.asarray(q0, dtype=float) for _ in rhos]
    if isinstance(q0, Sequence):
        if len(q0) != len(rhos):
            raise ParameterError(f"Q0: has {len(q0)} matrices, expected one per output "
                                 f"({len(rhos)})")
        return [np.atleast_2d(np.asarray(q, dtype=float)) for q in q0]
    raise ParameterError(f"Q0 = {q0!r}: must be None, a positive number, a matrix or a "
                         "sequence of matrices")


def build_robust_law(
    nominal: RMPCLaw,
    settings: FuzzySettings,
    *,
    fls_inputs: Callable[[ca.SX, ca.SX], ca.SX] | None = None,
    dt: float,
    use_fls: bool = True,
    use_robust: bool = True,
    Q0: np.ndarray | Sequence[np.ndarray] | float | None = None,
) -> RobustRMPCLaw:
    r"""Compose U = U_m + U_1 + U_2 with explicit adaptive states (module notes).

    Parameters
    ----------
    nominal : RMPCLaw
        The nominal law.  Used: ``law`` (and ``law_unsaturated`` if present, to which the
        terms are added before saturation), ``error_states``, ``pseudo_inverse``, ``gains``,
        ``relative_degrees``, ``n_outputs``, ``u_limits``.  Any object with these attributes
        works.
    settings : FuzzySettings
        FLS grid, adaptation and robust-term settings.  The FLS basis is shared by all output
        channels; each channel has its own weights ω̂_i and robust gain α̂_i.
    fls_inputs : callable (x, p) -> casadi.SX, optional
        Maps the model state x (n_x,) and the exogenous input p (n_p,) to the FLS inputs
        (length ``settings.n_inputs``).  Default: x itself.
    dt : float
        Sampling step of the controller [s], > 0.
    use_fls, use_robust : bool
        Include U_1 and U_2.  With both False, ``step`` returns the nominal law exactly.
    Q0 : matrix, sequence of matrices, positive float or None
        Right-hand side of A_iᵀP_i + P_iA_i = −Q0_i: None is the identity, a float a multiple
        of it, one matrix is used for every channel, a sequence gives one per channel.

    Returns
    -------
    RobustRMPCLaw

    Raises
    ------
    ParameterError
        Bad dt, Q0, FLS input size, or an Euler leakage step dt·Γ·σ or dt·γ_α·σ_α not < 1.
    DesignError
        An output with ρ_i < 1, gains inconsistent with ρ, or non-Hurwitz error dynamics.

    Notes
    -----
    Error convention :math:`e = y - w`;
    :math:`\dot{\hat e}_i = A_i\hat e_i + B_i(P_i - \hat\omega_i^T\lambda - v_{r,i})`.
    Saturation ``nominal.u_limits`` is applied to the sum.  The adaptation is not frozen
    during saturation; the projections keep the states bounded regardless.
    """
    h = positive("", "dt", dt)
    if settings.weight_mode == "sigma" and use_fls:
        a = h * settings.weight_gain * settings.weight_sigma
        if not a < 1.0:
            raise ParameterError(
                f"dt*weight_gain*weight_sigma = {a}: must be < 1 for a stable Euler leakage"
            )
    if use_robust:
        a = h * settings.alpha_gain * settings.alpha_sigma
        if not a < 1.0:
            raise ParameterError(
                f"dt*alpha_gain*alpha_sigma = {a}: must be < 1 for a stable Euler leakage"
            )

    law = nominal.law
    n_x = int(law.size1_in(0))
    n_w = int(law.size1_in(1))
    n_p = int(law.size1_in(2))
    m = int(nominal.n_outputs)
    rhos = tuple(int(r) for r in nominal.relative_degrees)
    if len(rhos) != m:
        raise DesignError(
            f"relative_degrees = {rhos}: has {len(rhos)} entries, n_outputs = {m}"
        )
    if any(r < 1 for r in rhos):
        raise DesignError(
            f"relative_degrees = {rhos}: the FLS and robust terms need rho_i >= 1 for every "
            "output (an output with rho = 0 has no error dynamics to adapt on)"
        )
    if len(nominal.gains) != m:
        raise DesignError(f"gains: {len(nominal.gains)} rows, n_outputs = {m}")

    q0s = _q0_list(Q0, rhos)
    p_mats: list[np.ndarray] = []
    for i, (k_row, rho) in enumerate(zip(nominal.gains, rhos, strict=True)):
        k = np.asarray(k_row, dtype=float).ravel()
        if k.size != rho:
            raise DesignError(f"gains[{i}] = {k}: has {k.size} entries, rho_{i} = {rho}")
        try:
            p_mats.append(lyapunov_matrix(companion_matrix(k), q0s[i]))
        except DesignError as exc:
            raise DesignError(f"output {i}: {exc}") from exc
        except ParameterError as exc:
            raise ParameterError(f"Q0[{i}]: {exc}") from exc

    x = ca.SX.sym("x", n_x)
    w = ca.SX.sym("w", n_w)
    p = ca.SX.sym("p", n_p)

    # U_m: the unsaturated law when the nominal offers one (saturate the sum, not U_m);
    # with both terms off the nominal ``law`` itself, so that step equals it exactly.
    unsat = getattr(nominal, "law_unsaturated", None)
    u_m = unsat(x, w, p) if (unsat is not None and (use_fls or use_robust)) else law(x, w, p)
    n_u = int(u_m.numel())
    e_hat = nominal.error_states(x, w, p)
    if int(e_hat.numel()) != sum(rhos):
        raise DesignError(
            f"error_states: returns {int(e_hat.numel())} entries, sum of rho = {sum(rhos)}"
        )
    phis = []
    off = 0
    for rho, pm in zip(rhos, p_mats, strict=True):
        phis.append(ca.mtimes(ca.DM(pm[-1:, :]), e_hat[off : off + rho]))
        off += rho
    phi = ca.vertcat(*phis)

    n_rules = settings.n_rules if use_fls else 0
    n_a = m * n_rules + (m if use_robust else 0)
    s = ca.SX.sym("adaptive_state", n_a)
    u = u_m
    s_next: list[ca.SX] = []
    basis_fn = None
    if use_fls or use_robust:
        g_plus = nominal.pseudo_inverse(x, p)
        if g_plus.shape != (n_u, m):
            raise DesignError(
                f"pseudo_inverse: shape {g_plus.shape}, expected ({n_u}, {m})"
            )
    if use_fls:
        approx = FuzzyApproximator(settings)
        z = x if fls_inputs is None else fls_inputs(x, p)
        z = ca.SX(z)
        if int(z.numel()) != settings.n_inputs:
            raise ParameterError(
                f"fls_inputs: gives {int(z.numel())} FLS inputs, settings.input_ranges has "
                f"{settings.n_inputs}"
            )
        lam = approx.basis(ca.vec(z))
        basis_fn = ca.Function("fls_basis", [x, p], [lam], ["x", "p"], ["lambda"])
        omega = ca.reshape(s[: m * n_rules], n_rules, m)
        u = u - ca.mtimes(g_plus, ca.mtimes(omega.T, lam))
        for i in range(m):
            s_next.append(weight_update(omega[:, i], lam, phi[i], settings, h))
    if use_robust:
        alpha = s[m * n_rules :]
        u = u - ca.mtimes(g_plus, robust_term(alpha, phi, settings.eta))
        s_next.append(alpha_update(alpha, phi, settings, h))
    if nominal.u_limits is not None:
        lo = np.asarray(nominal.u_limits[0], dtype=float).ravel()
        hi = np.asarray(nominal.u_limits[1], dtype=float).ravel()
        if lo.size != n_u or hi.size != n_u or np.any(np.isnan(lo)) or np.any(np.isnan(hi)) or (
            np.any(lo > hi)
        ):
            raise DesignError(
                f"u_limits = {nominal.u_limits!r}: need n_u = {n_u} pairs lo <= hi, no NaN"
            )
        if use_fls or use_robust:
            u = saturate(u, (lo, hi))
    s_out = ca.vertcat(*s_next) if s_next else ca.SX(0, 1)
    step = ca.Function(
        "rmpc_robust_step",
        [s, x, w, p],
        [s_out, u],
        ["adaptive_state", "x", "w", "p"],
        ["adaptive_state_next", "u"],
        {"cse": True},
    )
    phi_fn = ca.Function("rmpc_phi", [x, w, p], [phi], ["x", "w", "p"], ["phi"])
    init = np.concatenate(
        [np.zeros(m * n_rules), np.full(m if use_robust else 0, float(settings.alpha0))]
    )
    return RobustRMPCLaw(
        step=step,
        n_adaptive_states=n_a,
        initial_state=init,
        P_matrices=tuple(p_mats),
        Q0_matrices=tuple(q0s),
        phi=phi_fn,
        basis=basis_fn,
        settings=settings,
        nominal=nominal,
        dt=h,
        use_fls=use_fls,
        use_robust=use_robust,
        n_rules=n_rules,
        n_operations=int(step.n_instructions()),
    )
