r"""Lyapunov bound checks of the closed-form predictive law (eqs. 32–41;
docs/theory/equations.md §5–6).

Every function here works on an :class:`~ehas.design.rmpc.RMPCLaw` (the nominal law
:math:`U_m`) or on a :class:`~ehas.design.fuzzy.RobustRMPCLaw` (:math:`U_m + U_1 + U_2`), and
on a *plant* given as a CasADi function ``plant(x, u, p) -> xdot`` with the law's state
``x``, input ``u`` and exogenous input ``p`` (the road, held constant over a run here).  The
plant may differ from the model the law was derived from (perturbed parameters).

Error dynamics
--------------
Output :math:`i` (relative degree :math:`\rho_i`) has the error states
:math:`\hat e_i = [e_i, \dots, e_i^{(\rho_i-1)}]` of the law's ``error_states`` (regulation,
:math:`w = 0`), the companion matrix :math:`A_i` of its gain row :math:`K_i` and
:math:`B_i = e_{\rho_i}`.  Along the plant, with the unsaturated nominal input
:math:`u_m = U_m(x, 0, p)`,

.. math::

    \dot{\hat e}_i = A_i\hat e_i + B_i\big(P_i - \hat\omega_i^T\lambda - v_{r,i}
        + \Delta_i\big) + \delta_i,

where :math:`P_i = \frac{d}{dt}\hat e_{i,\rho_i-1} + K_i\hat e_i` (at :math:`u_m`) is the
residual that the FLS approximates: the plant's true :math:`\rho_i`-th output derivative
minus the model's :math:`L_f^{\rho}h + Gu_m`, plus the part of :math:`L_f^{\rho}h + Gu_m +
K\hat e` that a weighted least-squares law (non-square G, R > 0) leaves nonzero;
:math:`\delta_i = \frac{d}{dt}\hat e_{i,0:\rho_i-1} - \hat e_{i,1:\rho_i}`
(upper rows; zero when the plant shares the model's kinematic chain)
and :math:`\Delta = (I - G_pG^+)(\hat\Omega^T\lambda + v_r)` the part of the corrections that
the plant's decoupling matrix :math:`G_p` does not pass (zero for a square, exact model).

Residual estimate (ε̄)
---------------------
:func:`estimate_residual` samples :math:`(x, p)` uniformly over the operating box
(``numpy.random.default_rng(seed)``), evaluates :math:`P_i`, fits the FLS weights by least
squares on ``n_fit`` points (the law's own basis :math:`\lambda`) and takes
:math:`\omega_i^* = \Pi_M(\omega_{i,LS})` (radially projected onto :math:`\|\omega\|\le M` in
projection mode, so that the projection argument holds for that :math:`\omega^*`).  On an
*independent* sample of ``n_check`` points it measures

.. math::

    \bar\varepsilon_i = \max_k \Big(|P_i - \omega_i^{*T}\lambda|
        + \textstyle\sum_j |(I - G_pG^+)_{ij}|\,(M + \bar\alpha)\Big), \qquad
    \bar\delta_i = \max_k \|Q_{L,i}\,\delta_i\|,

using :math:`|\hat\omega_j^T\lambda|\le\|\hat\omega_j\|\|\lambda\|\le M` and
:math:`|v_{r,j}|\le\bar\alpha`.  A sampled maximum is an estimate, not a proof; the trajectory
check below verifies the consequence along simulated runs.

Lyapunov constants (per channel; drop :math:`i`)
-----------------------------------------------
:math:`Q_L` solves :math:`A^TQ_L + Q_LA = -Q_0` and

.. math::

    V = \tfrac12\hat e^TQ_L\hat e + \tfrac1{2\Gamma}\|\tilde\omega\|^2
        + \tfrac1{2\gamma_\alpha}\tilde\alpha^2, \qquad \tilde\omega = \omega^* - \hat\omega,
    \quad \tilde\alpha = \alpha^* - \hat\alpha,\quad \alpha^* = \min(\bar\varepsilon,
    \bar\alpha).

Following the derivation of :mod:`ehas.design.fuzzy` (robust term: :math:`0\le|s| -
s\tanh(s/\eta)\le\kappa\eta`, :math:`\kappa = 0.2785`), the part of ε̄ above ᾱ,
:math:`\varepsilon_x = \bar\varepsilon - \alpha^*` (all of ε̄ without the robust term), and
:math:`\bar\delta` are dominated by Young's inequality: with :math:`n_y` such terms
(:math:`a_1 = \|Q_LB\|\varepsilon_x`, :math:`a_2 = \bar\delta`),
:math:`-\tfrac12\lambda_{\min}(Q_0)\|\hat e\|^2 + \sum a_j\|\hat e\|\le
-\tfrac14\lambda_{\min}(Q_0)\|\hat e\|^2 + n_y\sum a_j^2/\lambda_{\min}(Q_0)`.  Hence

.. math::

    c_e = \frac{\lambda_{\min}(Q_0)}{\lambda_{\max}(Q_L)}\cdot
          \begin{cases}1 & n_y = 0\\ \tfrac12 & n_y > 0\end{cases}, \qquad
    c_Y = \frac{n_y\,(\|Q_LB\|^2\varepsilon_x^2 + \bar\delta^2)}{\lambda_{\min}(Q_0)}.

Each adaptive block :math:`j` has a decay rate :math:`r_j` (its leakage: :math:`\sigma\Gamma`
for σ-modification, :math:`\sigma_\alpha\gamma_\alpha` for the robust gain, 0 otherwise), a
constant :math:`c_j` and, when a projection bounds it, a largest value :math:`W_j`:

* weights, projection mode: :math:`r = 0`, :math:`c = 0`,
  :math:`W = (M + \|\omega^*\|)^2/(2\Gamma)` (:math:`\|\tilde\omega\|\le\|\hat\omega\| +
  \|\omega^*\|`);
* weights, σ mode: :math:`r = \sigma\Gamma`, :math:`c = \tfrac\sigma2\|\omega^*\|^2`,
  :math:`W = \infty`;
* robust gain (projected onto :math:`[0, \bar\alpha]`): :math:`r = \sigma_\alpha\gamma_\alpha`,
  :math:`c = \tfrac{\sigma_\alpha}2\alpha^{*2} + \kappa\eta`,
  :math:`W = \max(\alpha^*, \bar\alpha - \alpha^*)^2/(2\gamma_\alpha)`.

With :math:`-r_jV_j \le -c_1V_j + (c_1 - r_j)^+W_j`:

.. math::

    c_1 = \min\big(c_e, \min_{W_j = \infty} r_j\big), \qquad
    c_2 = c_Y + \sum_j c_j + \sum_{W_j < \infty}(c_1 - r_j)^+\,W_j,

so :math:`\dot V\le -c_1V + c_2`, :math:`V(t)\le c_2/c_1 + (V(0) - c_2/c_1)e^{-c_1t}`, and
the ultimate bound is :math:`\|\hat e\|\le\sqrt{2c_2/(c_1\lambda_{\min}(Q_L))}`.  For the
nominal law alone (no adaptive blocks) and a scalar channel :math:`\dot e = -Ke + d`,
:math:`|d|\le\bar\varepsilon`, this gives exactly :math:`|e|\le\bar\varepsilon/K`.

Trajectory check
----------------
:func:`lyapunov_values` evaluates :math:`V(t)` along a simulated run (:math:`\hat e` from
``error_states``, :math:`\hat\omega, \hat\alpha` from the law state).  :math:`\omega^*` is
unknown; we use the projected least-squares :math:`\omega^*` of the ε̄ estimate, for which
the derivation above holds.  :func:`trajectory_check` reports the worst ratio
:math:`V(t)/\mathrm{bound}(t)` (pass: at most 1 up to round-off).

Sampled-data and robust checks
------------------------------
:func:`sampled_data_analysis` linearises plant and law at an operating point, discretises the
plant by zero-order hold at the controller step and checks the spectral radius of the
sampled closed loop and the discrete Lyapunov equation.  :func:`robust_lmi_margin` bisects
the scale of a parameter box over which the linearised (continuous) closed loop has a
Lyapunov certificate from its vertex matrices: a common quadratic Lyapunov function
:math:`A_v^TP + PA_v \prec 0` (:func:`common_lyapunov`, which also covers parameters that
vary arbitrarily fast), or a parameter-dependent one :math:`P(\theta)` affine in the
parameters (:func:`parameter_dependent_lyapunov`, for constant uncertain parameters; less
conservative).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from ehas.design.fuzzy import KAPPA, RobustRMPCLaw, lyapunov_matrix
from ehas.design.rmpc import RMPCLaw, companion_matrix
from ehas.errors import DesignError, ParameterError
from ehas.solvers.block import Block
from ehas.solvers.integrate import SimulationSettings, simulate
from ehas.solvers.linalg import discrete_lyapunov, zoh
from ehas.solvers.lmi import common_lyapunov, parameter_dependent_lyapunov
from ehas.solvers.modes import linear_loop
from ehas.solvers.plant import CasadiPlant, ODEPlant, Road

__all__ = [
    "CheckResult",
    "ChannelDynamics",
    "ResidualEstimate",
    "ChannelBound",
    "LyapunovBound",
    "Trajectory",
    "SampledData",
    "RobustMargin",
    "LMI_METHODS",
    "ROUNDOFF_RATIO",
    "error_dynamics",
    "hurwitz_check",
    "estimate_residual",
    "lyapunov_bound",
    "lyapunov_check",
    "simulate_closed_loop",
    "lyapunov_values",
    "trajectory_check",
    "sampled_data_analysis",
    "sampled_data_check",
    "closed_loop_matrix",
    "parameter_dependent_lyapunov",
    "lyapunov_matrix_at",
    "common_lyapunov",
    "polytope_vertices",
    "robust_lmi_margin",
    "robust_lmi_check",
]

ROUNDOFF_RATIO: float = 1e-9
"""Allowed excess of V(t)/bound(t) over 1 in :func:`trajectory_check`: at t = 0 the ratio is
1 up to the round-off of the two evaluations (~1e-16 relative); 1e-9 leaves seven decades
and is far below any real violation (a wrong c_1 shows as a ratio of order 1 and more)."""


# --------------------------------------------------------------------------------------------
# Results
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CheckResult:
    """Outcome of one design check.

    Attributes
    ----------
    name : str
        Short identifier, e.g. ``"lyapunov.trajectory.nominal"``.
    passed : bool
        Whether the check passed.
    figure : float or str
        The measured figure (unit in ``limit``/``detail``).
    limit : str
        What the figure is compared with, e.g. ``"< 1"``.
    detail : str
        One line explaining the figure (worst case, where, units).
    """

    name: str
    passed: bool
    figure: float | str
    limit: str
    detail: str


Law = RMPCLaw | RobustRMPCLaw
"""The laws these checks analyse: a nominal closed-form law or the composite robust law."""

PlantModel = ca.Function | ODEPlant
"""A plant: ``plant(x, u, p) -> xdot`` as a casadi.Function, or an
:class:`~ehas.solvers.plant.ODEPlant` (its :meth:`dynamics`)."""


def _law_parts(law: Law) -> tuple[RMPCLaw, RobustRMPCLaw | None]:
    if isinstance(law, RobustRMPCLaw):
        return law.nominal, law
    if isinstance(law, RMPCLaw):
        return law, None
    raise ParameterError(f"law: got {type(law).__name__}; allowed: RMPCLaw or RobustRMPCLaw")


# --------------------------------------------------------------------------------------------
# Error dynamics and Hurwitz check
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ChannelDynamics:
    """Nominal error dynamics of one output channel.

    Attributes
    ----------
    rho : int
        Relative degree.
    gains : numpy.ndarray
        :math:`[K_0 \\dots K_{\\rho-1}]`, in s^-(ρ-k).
    A : numpy.ndarray
        Companion matrix (ρ × ρ), 1/s.
    B : numpy.ndarray
        Input column :math:`e_\\rho` (ρ × 1).
    roots : numpy.ndarray
        Eigenvalues of A, 1/s.
    hurwitz : bool
        All roots with real part below ``-1e-10 max|root|``.
    """

    rho: int
    gains: np.ndarray
    A: np.ndarray
    B: np.ndarray
    roots: np.ndarray
    hurwitz: bool


def error_dynamics(law: Law) -> tuple[ChannelDynamics, ...]:
    """Per-channel companion error dynamics :math:`\\dot{\\hat e} = A\\hat e + B\\,\\cdot`.

    Parameters
    ----------
    law : RMPCLaw or RobustRMPCLaw

    Returns
    -------
    tuple of ChannelDynamics
        One per output.
    """
    nominal, _ = _law_parts(law)
    out = []
    for rho, k in zip(nominal.relative_degrees, nominal.gains, strict=True):
        ka = np.asarray(k, dtype=float).reshape(-1)
        a = companion_matrix(ka)
        b = np.zeros((int(rho), 1))
        if rho:
            b[-1, 0] = 1.0
        roots = np.linalg.eigvals(a).astype(complex) if rho else np.zeros(0, complex)
        scale = float(np.max(np.abs(roots))) if rho else 0.0
        hurwitz = bool(np.all(roots.real < -1e-10 * scale)) if rho else True
        out.append(ChannelDynamics(int(rho), ka, a, b, roots, hurwitz))
    return tuple(out)


def hurwitz_check(law: Law) -> CheckResult:
    """Are the nominal error dynamics of every channel Hurwitz?

    Figure: the largest real part over all roots [1/s]; limit < 0 (relative margin
    1e-10 of the root magnitude, as :func:`~ehas.design.rmpc.error_dynamics_roots`).
    """
    nominal, _ = _law_parts(law)
    chans = error_dynamics(law)
    worst, where = -math.inf, -1
    for i, ch in enumerate(chans):
        if ch.rho and float(np.max(ch.roots.real)) > worst:
            worst, where = float(np.max(ch.roots.real)), i
    passed = all(ch.hurwitz for ch in chans)
    rhos = tuple(ch.rho for ch in chans)
    detail = (f"(rho, r) = {rhos}, {nominal.control_order}; T = {nominal.horizon:g} s; "
              f"worst channel {where}")
    if where >= 0:
        detail += f" roots {np.array2string(chans[where].roots, precision=4)} 1/s"
    return CheckResult("hurwitz", passed, worst, "< 0 [1/s]", detail)


# --------------------------------------------------------------------------------------------
# Residual and ε̄
# --------------------------------------------------------------------------------------------


def _plant_function(plant: PlantModel, n_x: int, n_u: int, n_p: int) -> ca.Function:
    if isinstance(plant, ODEPlant):
        plant = plant.dynamics()
    if not isinstance(plant, ca.Function):
        raise ParameterError(f"plant: got {type(plant).__name__}; allowed: casadi.Function "
                             "plant(x, u, p) -> xdot or an ODEPlant")
    if plant.n_in() != 3 or plant.n_out() < 1:
        raise ParameterError(f"plant: has {plant.n_in()} inputs; allowed: plant(x, u, p)")
    sizes = (plant.numel_in(0), plant.numel_in(1), plant.numel_in(2))
    if sizes != (n_x, n_u, n_p) or plant.numel_out(0) != n_x:
        raise ParameterError(f"plant: input sizes {sizes}, output {plant.numel_out(0)}; "
                             f"allowed: ({n_x}, {n_u}, {n_p}) -> {n_x} (the law's sizes)")
    return plant


def _box(region: object, n: int) -> tuple[np.ndarray, np.ndarray]:
    try:
        lo = np.asarray(region[0], dtype=float).reshape(-1)  # type: ignore[index]
        hi = np.asarray(region[1], dtype=float).reshape(-1)  # type: ignore[index]
    except (TypeError, ValueError, IndexError) as exc:
        raise ParameterError(f"region: got {region!r}; allowed: (lo, hi) over [x; p] of "
                             f"length {n}") from exc
    if lo.size != n or hi.size != n or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))
                                            and np.all(lo <= hi)):
        raise ParameterError(f"region: got lo={lo.tolist()}, hi={hi.tolist()}; allowed: "
                             f"finite bounds of length n_x + n_p = {n}, lo <= hi")
    return lo, hi


@dataclass(frozen=True, eq=False)
class ResidualEstimate:
    """Sampled residual of a law on a plant over an operating box (module notes).

    Attributes
    ----------
    eps_bar : numpy.ndarray (m,)
        ε̄_i: largest |P_i − ω*_iᵀλ| + mismatch over the check sample (unit of the
        ρ_i-th output derivative).
    fit_error : numpy.ndarray (m,)
        Largest |P_i − ω*_iᵀλ| alone over the check sample.
    mismatch : numpy.ndarray (m,)
        Largest Σ_j |(I − G_p G⁺)_ij| (M + ᾱ) over the check sample.
    delta_bar : numpy.ndarray (m,)
        δ̄_i: largest ‖Q_L,i δ_i‖ over the check sample (upper-row mismatch).
    residual_max : numpy.ndarray (m,)
        Largest |P_i| (no FLS) over the check sample.
    omega_star : numpy.ndarray (n_rules, m) or None
        The ideal weights used (projected LS fit), None without the FLS term.
    omega_star_norm : numpy.ndarray (m,)
        ‖ω*_i‖ (zeros without the FLS term).
    omega_ls_norm : numpy.ndarray (m,)
        ‖ω_LS,i‖ before the projection.
    decoupling_error : float
        Largest ‖I − G_p G⁺‖_∞ over the check sample.
    n_fit, n_check : int
        Sample sizes.
    seed : int
        Seed of the samples (fit: seed, check: seed + 1).
    """

    eps_bar: np.ndarray
    fit_error: np.ndarray
    mismatch: np.ndarray
    delta_bar: np.ndarray
    residual_max: np.ndarray
    omega_star: np.ndarray | None
    omega_star_norm: np.ndarray
    omega_ls_norm: np.ndarray
    decoupling_error: float
    n_fit: int
    n_check: int
    seed: int
    region: tuple[np.ndarray, np.ndarray] = field(repr=False)


def _q0_refusal(Q0: object, n_outputs: int) -> str:
    return (f"Q0: got {Q0!r}; allowed: None, a number > 0, a matrix or a sequence of "
            f"matrices (one per output, {n_outputs} here)")


def _q_matrices(nominal: RMPCLaw, robust: RobustRMPCLaw | None,
                Q0: object) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """(Q0_i, Q_L,i) per channel: the robust law's own, or from ``Q0`` (None: identity)."""
    if robust is not None:
        return list(robust.Q0_matrices), list(robust.P_matrices)
    q0s, qls = [], []
    channels = error_dynamics(nominal)
    for i, ch in enumerate(channels):
        if ch.rho < 1:
            raise DesignError(f"output {i}: relative degree 0 has no error dynamics; allowed: "
                              "rho_i >= 1 for the Lyapunov bound")
        if Q0 is None:
            q = np.eye(ch.rho)
        elif isinstance(Q0, bool | np.bool_):
            raise ParameterError(_q0_refusal(Q0, len(channels)))
        elif isinstance(Q0, int | float):
            if not (math.isfinite(Q0) and Q0 > 0):
                raise ParameterError(f"Q0: got {Q0!r}; allowed: a number > 0")
            q = float(Q0) * np.eye(ch.rho)
        else:
            per_output = isinstance(Q0, Sequence) and not isinstance(Q0, str | bytes)
            try:
                q = np.atleast_2d(np.asarray(Q0[i] if per_output else Q0, float))
            except (TypeError, ValueError, IndexError):
                raise ParameterError(_q0_refusal(Q0, len(channels))) from None
        try:
            ql = lyapunov_matrix(ch.A, q)
        except DesignError as exc:
            raise DesignError(f"output {i}: {exc}") from exc
        q0s.append(q)
        qls.append(ql)
    return q0s, qls


def _symbolic_pieces(nominal: RMPCLaw, robust: RobustRMPCLaw | None,
                     plant: ca.Function) -> ca.Function:
    """(x, p) -> (P, δ-rows, N = I − G_p G⁺, λ) along the plant at the nominal input."""
    x = ca.SX.sym("x", nominal.n_x)
    p = ca.SX.sym("p", nominal.n_p)
    w0 = ca.DM.zeros(nominal.n_w)
    u_m = nominal.law_unsaturated(x, w0, p)
    e = nominal.error_states(x, w0, p)
    xdot = plant(x, u_m, p)
    edot = ca.jtimes(e, x, xdot)
    u = ca.SX.sym("u", nominal.n_u)
    edot_u = ca.jacobian(ca.jtimes(e, x, plant(x, u, p)), u)
    edot_u = ca.substitute(edot_u, u, u_m)
    res, low, gp_rows = [], [], []
    off = 0
    for rho, k in zip(nominal.relative_degrees, nominal.gains, strict=True):
        ka = np.asarray(k, dtype=float).reshape(-1)
        blk = e[off:off + rho]
        dblk = edot[off:off + rho]
        res.append(dblk[rho - 1] + ca.dot(ca.DM(ka), blk))
        low.append(dblk[: rho - 1] - blk[1:] if rho > 1 else ca.SX.zeros(1))
        gp_rows.append(edot_u[off + rho - 1, :])
        off += rho
    m = nominal.n_outputs
    gp = ca.vertcat(*gp_rows)
    mism = ca.DM.eye(m) - ca.mtimes(gp, nominal.pseudo_inverse(x, p))
    lam = robust.basis(x, p) if (robust is not None and robust.use_fls) else ca.SX.zeros(1)
    return ca.Function("residual_pieces", [x, p],
                       [ca.vertcat(*res), ca.vertcat(*low), mism, lam, e])


def _evaluate(fun: ca.Function, pts: np.ndarray, n_x: int) -> list[np.ndarray]:
    mapped = fun.map(pts.shape[0])
    outs = mapped(pts[:, :n_x].T, pts[:, n_x:].T)
    return [np.asarray(o, dtype=float) for o in outs]


def estimate_residual(
    law: Law,
    plant: PlantModel,
    region: tuple[Sequence[float], Sequence[float]],
    *,
    n_fit: int = 2000,
    n_check: int = 2000,
    seed: int = 0,
    Q0: object = None,
) -> ResidualEstimate:
    """Sample the residual of ``law`` on ``plant`` over ``region`` (module notes).

    Parameters
    ----------
    law : RMPCLaw or RobustRMPCLaw
    plant : casadi.Function
        ``plant(x, u, p) -> xdot`` with the law's sizes (SI units).
    region : (lo, hi)
        Operating box over ``[x; p]`` (length n_x + n_p, SI units).
    n_fit, n_check : int
        Points of the least-squares fit and of the independent check sample (>= 1).
    seed : int
        ``numpy.random.default_rng(seed)`` draws the fit sample, ``seed + 1`` the check.
    Q0 : float, matrix or sequence, optional
        Right-hand side of the Lyapunov equation for a nominal law (a robust law uses its
        own); default identity.

    Returns
    -------
    ResidualEstimate
    """
    nominal, robust = _law_parts(law)
    for name, v, low in (("n_fit", n_fit, 1), ("n_check", n_check, 1), ("seed", seed, 0)):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < low:
            raise ParameterError(f"{name}: got {v!r}; allowed: an integer >= {low}")
    n_x, n_p, m = nominal.n_x, nominal.n_p, nominal.n_outputs
    plant = _plant_function(plant, n_x, nominal.n_u, n_p)
    lo, hi = _box(region, n_x + n_p)
    _, qls = _q_matrices(nominal, robust, Q0)
    fun = _symbolic_pieces(nominal, robust, plant)
    fit_pts = lo + (hi - lo) * np.random.default_rng(seed).random((n_fit, n_x + n_p))
    chk_pts = lo + (hi - lo) * np.random.default_rng(seed + 1).random((n_check, n_x + n_p))
    res_c, low_c, mism_c, lam_c, e_c = _evaluate(fun, chk_pts, n_x)
    if not (np.all(np.isfinite(res_c)) and np.all(np.isfinite(low_c))
            and np.all(np.isfinite(mism_c))):
        raise DesignError("residual: not finite at some sampled points of the region; allowed: "
                          "a region inside the model's domain")
    use_fls = robust is not None and robust.use_fls
    use_rob = robust is not None and robust.use_robust
    # mism_c is (m, m * n_check): sample k occupies columns k*m .. k*m + m - 1, so the
    # C-order reshape gives mism_blocks[i, k, j] = N_k[i, j].
    mism_blocks = mism_c.reshape(m, n_check, m)
    n_abs = np.abs(mism_blocks)  # (m, n_check, m): [i, k, j]
    M = robust.settings.weight_bound if use_fls else 0.0
    abar = robust.settings.alpha_bound if use_rob else 0.0
    mismatch_pts = np.sum(n_abs, axis=2) * (M + abar)  # (m, n_check)
    decoupling_error = float(np.max(np.sum(n_abs, axis=2))) if m else 0.0

    omega_star = None
    omega_norm = np.zeros(m)
    omega_ls_norm = np.zeros(m)
    approx_c = np.zeros((m, n_check))
    if use_fls:
        res_f, _, _, lam_f, _ = _evaluate(fun, fit_pts, n_x)
        w_ls, *_ = np.linalg.lstsq(lam_f.T, res_f.T, rcond=None)  # (n_rules, m)
        omega_ls_norm = np.linalg.norm(w_ls, axis=0)
        if robust.settings.weight_mode == "projection":
            scale = np.minimum(1.0, M / np.maximum(omega_ls_norm, 1e-300))
            omega_star = w_ls * scale[None, :]
        else:
            omega_star = w_ls
        omega_norm = np.linalg.norm(omega_star, axis=0)
        approx_c = (lam_c.T @ omega_star).T
    fit_pts_err = np.abs(res_c - approx_c)
    eps_bar = np.max(fit_pts_err + mismatch_pts, axis=1)
    delta = np.zeros(m)
    for i, rho in enumerate(nominal.relative_degrees):
        if rho > 1:
            start = _low_offset(nominal.relative_degrees, i)
            full = np.vstack([low_c[start:start + rho - 1, :], np.zeros((1, n_check))])
            delta[i] = float(np.max(np.linalg.norm(qls[i] @ full, axis=0)))
            # Round-off floor: a plant that shares the model's kinematic chain leaves
            # delta ~ 1e-16 of the terms that cancel in it (Q_L [e_1..e_rho-1]); 1e-10 of
            # that scale counts as exactly zero.
            off = sum(nominal.relative_degrees[:i])
            upper = np.vstack([e_c[off + 1:off + rho, :], np.zeros((1, n_check))])
            floor = 1e-10 * float(np.max(np.linalg.norm(qls[i] @ upper, axis=0)))
            if delta[i] <= floor:
                delta[i] = 0.0
    return ResidualEstimate(
        eps_bar=eps_bar, fit_error=np.max(fit_pts_err, axis=1),
        mismatch=np.max(mismatch_pts, axis=1), delta_bar=delta,
        residual_max=np.max(np.abs(res_c), axis=1), omega_star=omega_star,
        omega_star_norm=omega_norm, omega_ls_norm=omega_ls_norm,
        decoupling_error=decoupling_error, n_fit=int(n_fit), n_check=int(n_check),
        seed=int(seed), region=(lo, hi))


def _low_offset(rhos: Sequence[int], i: int) -> int:
    """Row offset of channel i's upper-row block in the stacked δ vector."""
    return sum(max(r - 1, 1) for r in rhos[:i])


# --------------------------------------------------------------------------------------------
# Lyapunov constants
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ChannelBound:
    """Lyapunov constants of one output channel (module notes for the formulas).

    Attributes
    ----------
    Q0, QL : numpy.ndarray
        Right-hand side and solution of :math:`A^TQ_L + Q_LA = -Q_0`.
    lam_min_QL, lam_max_QL, lam_min_Q0 : float
        Extreme eigenvalues.
    c_e : float
        Decay rate of the error part [1/s].
    c1 : float
        Decay rate of V [1/s].
    c2 : float
        Constant of :math:`\\dot V \\le -c_1V + c_2` [unit of V per s].
    ultimate_bound : float
        :math:`\\sqrt{2c_2/(c_1\\lambda_{\\min}(Q_L))}`, bound on :math:`\\|\\hat e\\|`.
    alpha_star : float
        :math:`\\alpha^* = \\min(\\bar\\varepsilon, \\bar\\alpha)` (0 without the robust term).
    terms : dict
        The pieces of c2: ``"young"``, ``"weights"``, ``"robust"``, ``"bounded_blocks"``.
    """

    Q0: np.ndarray
    QL: np.ndarray
    lam_min_QL: float
    lam_max_QL: float
    lam_min_Q0: float
    c_e: float
    c1: float
    c2: float
    ultimate_bound: float
    alpha_star: float
    terms: dict[str, float]


@dataclass(frozen=True, eq=False)
class LyapunovBound:
    """Lyapunov constants of all channels.

    Attributes
    ----------
    channels : tuple of ChannelBound
    c1 : float
        :math:`\\min_i c_{1,i}` [1/s] (for the total :math:`V = \\sum V_i`).
    c2 : float
        :math:`\\sum_i c_{2,i}`.
    ultimate_bound : float
        Bound on the stacked :math:`\\|\\hat e\\|` from the total V.
    eps_bar : numpy.ndarray
        ε̄ used, per channel.
    omega_star : numpy.ndarray or None
        ω* used for the weight errors, (n_rules, m).
    """

    channels: tuple[ChannelBound, ...]
    c1: float
    c2: float
    ultimate_bound: float
    eps_bar: np.ndarray
    omega_star: np.ndarray | None


def lyapunov_bound(law: Law, residual: ResidualEstimate, *, Q0: object = None
                   ) -> LyapunovBound:
    """The constants c_1, c_2 and the ultimate bound of every channel (module notes).

    Parameters
    ----------
    law : RMPCLaw or RobustRMPCLaw
    residual : ResidualEstimate
        From :func:`estimate_residual` (ε̄, δ̄, ω*), on the plant of interest.
    Q0 : optional
        As in :func:`estimate_residual` (nominal law only).

    Returns
    -------
    LyapunovBound

    Raises
    ------
    DesignError
        Non-Hurwitz error dynamics, or a channel with ρ = 0.
    """
    nominal, robust = _law_parts(law)
    q0s, qls = _q_matrices(nominal, robust, Q0)
    chans = error_dynamics(nominal)
    use_fls = robust is not None and robust.use_fls
    use_rob = robust is not None and robust.use_robust
    st = robust.settings if robust is not None else None
    out = []
    for i, ch in enumerate(chans):
        ql, q0 = qls[i], q0s[i]
        ev = np.linalg.eigvalsh(ql)
        lq = float(np.linalg.eigvalsh(q0)[0])
        eps = float(residual.eps_bar[i])
        a_star = min(eps, st.alpha_bound) if use_rob else 0.0  # type: ignore[union-attr]
        eps_x = eps - a_star
        qlb = float(np.linalg.norm(ql @ ch.B))
        d_bar = float(residual.delta_bar[i])
        n_y = int(eps_x > 0.0) + int(d_bar > 0.0)
        c_e = lq / float(ev[-1]) * (0.5 if n_y else 1.0)
        young = n_y * ((qlb * eps_x) ** 2 + d_bar**2) / lq
        blocks: list[tuple[float, float, float]] = []  # (rate, constant, W_max)
        if use_fls:
            wn = float(residual.omega_star_norm[i])
            if st.weight_mode == "projection":  # type: ignore[union-attr]
                blocks.append((0.0, 0.0, (st.weight_bound + wn) ** 2  # type: ignore[union-attr]
                               / (2.0 * st.weight_gain)))  # type: ignore[union-attr]
            else:
                blocks.append((st.weight_sigma * st.weight_gain,  # type: ignore[union-attr]
                               0.5 * st.weight_sigma * wn**2, math.inf))  # type: ignore[union-attr]
        if use_rob:
            w_a = max(a_star, st.alpha_bound - a_star) ** 2 / (2.0 * st.alpha_gain)  # type: ignore[union-attr]
            blocks.append((st.alpha_sigma * st.alpha_gain,  # type: ignore[union-attr]
                           0.5 * st.alpha_sigma * a_star**2 + KAPPA * st.eta,  # type: ignore[union-attr]
                           w_a))
        c1 = min([c_e] + [r for r, _, w in blocks if math.isinf(w)])
        bounded = sum(max(c1 - r, 0.0) * w for r, _, w in blocks if not math.isinf(w))
        consts = [c for _, c, _ in blocks]
        c2 = young + sum(consts) + bounded
        ub = math.sqrt(2.0 * c2 / (c1 * float(ev[0]))) if c1 > 0 else math.inf
        terms = {"young": young, "weights": consts[0] if use_fls else 0.0,
                 "robust": consts[-1] if use_rob else 0.0, "bounded_blocks": bounded}
        out.append(ChannelBound(q0, ql, float(ev[0]), float(ev[-1]), lq, c_e, c1, c2, ub,
                                a_star, terms))
    c1_all = min(c.c1 for c in out)
    c2_all = sum(c.c2 for c in out)
    lmin = min(c.lam_min_QL for c in out)
    ub_all = math.sqrt(2.0 * c2_all / (c1_all * lmin)) if c1_all > 0 else math.inf
    return LyapunovBound(tuple(out), c1_all, c2_all, ub_all, np.asarray(residual.eps_bar),
                         residual.omega_star)


def lyapunov_check(bound: LyapunovBound, *, limit: float | None = None,
                   name: str = "lyapunov.constants") -> CheckResult:
    """Check that the constants exist (c_1 > 0, c_2 finite) and, optionally, that the
    ultimate bound on ‖ê‖ is at most ``limit`` (unit of the stacked error states)."""
    ok = bound.c1 > 0 and math.isfinite(bound.c2)
    if limit is not None:
        ok = ok and bound.ultimate_bound <= limit
    worst = max(range(len(bound.channels)), key=lambda i: bound.channels[i].ultimate_bound)
    ch = bound.channels[worst]
    detail = (f"c1 = {bound.c1:.4g} 1/s, c2 = {bound.c2:.4g}, eps_bar max = "
              f"{float(np.max(bound.eps_bar)):.4g}; worst channel {worst}: lambda(Q_L) in "
              f"[{ch.lam_min_QL:.3g}, {ch.lam_max_QL:.3g}], bound {ch.ultimate_bound:.4g}")
    lim = "c1 > 0" + ("" if limit is None else f", bound <= {limit:g}")
    return CheckResult(name, bool(ok), float(bound.ultimate_bound), lim, detail)


# --------------------------------------------------------------------------------------------
# Closed-loop simulation and the trajectory check
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A sampled closed-loop run of a law on a plant.

    Attributes
    ----------
    time : numpy.ndarray (N,)
        Sample times [s].
    states : numpy.ndarray (N, n_x)
        Plant state at each sample.
    adaptive : numpy.ndarray (N, n_a)
        Law state at each sample (empty columns for a nominal law).
    inputs : numpy.ndarray (N, n_u)
        Input held over each sample interval.
    p : numpy.ndarray (n_p,)
        Exogenous input at t = 0 (the whole run's, when it was held constant).
    roads : numpy.ndarray (N, n_p) or None
        Exogenous input at each sample (None: ``p`` throughout).
    """

    time: np.ndarray
    states: np.ndarray
    adaptive: np.ndarray
    inputs: np.ndarray
    p: np.ndarray
    roads: np.ndarray | None = None

    def road_samples(self) -> np.ndarray:
        """(N, n_p): the exogenous input at every sample."""
        if self.roads is not None:
            return self.roads
        return np.tile(self.p[None, :], (self.time.size, 1))


def law_block(law: Law, dt: float) -> Block:
    """The law as a controller block (reference w = 0, the exogenous input as ``road``);
    a robust law runs at its own ``dt``."""
    nominal, robust = _law_parts(law)
    if robust is not None:
        return robust.block(name="law")
    return nominal.block(dt, name="law")


@dataclass(frozen=True)
class _HeldInput:
    """A constant exogenous input over ``duration`` (a Road)."""

    value: np.ndarray
    length: float

    @property
    def duration(self) -> float:
        return self.length

    def at(self, t: np.ndarray) -> np.ndarray:
        return np.tile(self.value[None, :], (np.asarray(t).size, 1))


def simulate_closed_loop(law: Law, plant: PlantModel, x0: Sequence[float], duration: float,
                         *, dt: float, substeps: int = 4, p: Sequence[float] | None = None,
                         road: Road | None = None) -> Trajectory:
    """Run ``law`` (sampled at ``dt``, zero-order hold) on ``plant`` (RK4, ``substeps`` per
    sample) from ``x0``, reference w = 0, with the simulator
    (:func:`ehas.solvers.integrate.simulate`).

    Parameters
    ----------
    law : RMPCLaw or RobustRMPCLaw
        A robust law runs at its own ``dt``; ``dt`` must equal it.
    plant : casadi.Function or ODEPlant
        ``plant(x, u, p) -> xdot``.
    x0 : array_like (n_x,)
        Initial state.
    duration : float
        Run length [s], at least one sample.
    dt : float
        Controller sample time [s].
    substeps : int
        RK4 steps per sample.
    p : array_like (n_p,), optional
        Constant exogenous input; default zeros (ignored when ``road`` is given).
    road : Road, optional
        The exogenous input over time (``road.at(times) -> (n, n_p)``), sampled as the
        simulator samples a road: at the plant-step midpoints, the law at the ticks.

    Returns
    -------
    Trajectory

    Raises
    ------
    SimulationError
        A non-finite state.
    """
    nominal, robust = _law_parts(law)
    f = _plant_function(plant, nominal.n_x, nominal.n_u, nominal.n_p)
    for name, v in (("dt", dt), ("duration", duration)):
        if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
            raise ParameterError(f"{name}: got {v!r}; allowed: a finite number > 0 [s]")
    if robust is not None and abs(robust.dt - dt) > 1e-12 * dt:
        raise ParameterError(f"dt: got {dt!r}; allowed: the robust law's own dt = {robust.dt}")
    if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
        raise ParameterError(f"substeps: got {substeps!r}; allowed: an integer >= 1")
    n = int(math.floor(duration / dt + 1e-9))
    if n < 1:
        raise ParameterError(f"duration: got {duration!r} s; allowed: at least dt = {dt} s")
    pa = np.zeros(nominal.n_p) if p is None else np.asarray(p, dtype=float).reshape(-1)
    xa = np.asarray(x0, dtype=float).reshape(-1)
    if pa.size != nominal.n_p or xa.size != nominal.n_x:
        raise ParameterError(f"x0, p: got sizes {xa.size}, {pa.size}; allowed: "
                             f"{nominal.n_x}, {nominal.n_p}")
    model = plant if isinstance(plant, ODEPlant) else CasadiPlant(
        "plant", f, tuple(f"x{i}" for i in range(nominal.n_x)), ("-",) * nominal.n_x,
        runaway_indices=())
    source: Road = road if road is not None else _HeldInput(pa, n * dt)
    settings = SimulationSettings(plant_dt=dt / substeps, control_dt=dt, compile="vm",
                                  chunk=max(1, min(n, 1000)))
    res = simulate(model, law_block(law, dt), source, settings, duration=n * dt, x0=xa)
    p_at_0 = np.asarray(res.road[0], dtype=float) if road is not None else pa
    return Trajectory(time=res.time, states=res.states, adaptive=res.controller_states,
                      inputs=res.commands, p=p_at_0,
                      roads=np.asarray(res.road, float) if road is not None else None)


def lyapunov_values(law: Law, bound: LyapunovBound, traj: Trajectory) -> np.ndarray:
    """V_i(t) along a run, shape (N, m) (module notes for V and ω*).

    The ω̃ part uses ``bound.omega_star`` and α̃ = α*_i − α̂_i.
    """
    nominal, robust = _law_parts(law)
    if len(bound.channels) != nominal.n_outputs:
        raise ParameterError(
            f"lyapunov_values: bound.channels has {len(bound.channels)} channels, the law "
            f"{nominal.n_outputs} outputs; allowed: the bound of this law (lyapunov_bound)")
    n = traj.time.size
    w0 = np.zeros(nominal.n_w)
    ef = nominal.error_states.map(n)
    e = np.asarray(ef(traj.states.T, np.tile(w0[:, None], (1, n)),
                      traj.road_samples().T), dtype=float)  # (sum rho, N)
    m = nominal.n_outputs
    V = np.zeros((n, m))
    off = 0
    if robust is not None:
        split = [robust.split_state(s) for s in traj.adaptive]
    for i, (rho, ch) in enumerate(zip(nominal.relative_degrees, bound.channels, strict=True)):
        blk = e[off:off + rho]
        V[:, i] = 0.5 * np.einsum("jk,jl,lk->k", blk, ch.QL, blk)
        off += rho
        if robust is not None and robust.use_fls:
            wstar = bound.omega_star[:, i]  # type: ignore[index]
            dw = np.array([wstar - sp[0][:, i] for sp in split])
            V[:, i] += np.sum(dw**2, axis=1) / (2.0 * robust.settings.weight_gain)
        if robust is not None and robust.use_robust:
            da = np.array([ch.alpha_star - sp[1][i] for sp in split])
            V[:, i] += da**2 / (2.0 * robust.settings.alpha_gain)
    return V


def trajectory_check(law: Law, bound: LyapunovBound, traj: Trajectory, *,
                     name: str = "lyapunov.trajectory",
                     region: tuple[np.ndarray, np.ndarray] | None = None) -> CheckResult:
    """Verify :math:`V_i(t)\\le c_{2,i}/c_{1,i} + (V_i(0) - c_{2,i}/c_{1,i})e^{-c_{1,i}t}`.

    Figure: the **informative margin**, the smallest (bound − V)/bound over the channels
    and the samples of each channel's informative window, t ≥ ln 2 / c₁, where the bound's
    transient has fallen to half its start.  Before it the margin says little: at t = 0, V
    equals its bound by construction, and at the first samples both have barely moved.  A
    run that ends before ln 2 / c₁ (a tiny c₁) is judged over its second half instead, and
    the detail says so.  Pass: figure ≥ −``ROUNDOFF_RATIO``.  V must stay below its bound
    before the window too: a violation there (V/bound > 1 + ``ROUNDOFF_RATIO``) makes the
    figure the margin 1 − V/bound at that sample, so the figure always decides the row.  A
    run without a sample after t = 0 has no figure (``"n/a"``) and fails.

    The detail gives where the figure occurs, the window, the largest V/bound of the
    initial window and where, and, with ``region``, the share of samples outside the box
    over which ε̄ was estimated.
    """
    V = lyapunov_values(law, bound, traj)
    t = traj.time
    limit = f">= 0 (-{ROUNDOFF_RATIO:g} round-off)"
    if t.size < 2:
        return CheckResult(name, False, "n/a", limit, "no sample after t = 0: V(0) equals "
                           "its bound by construction; run longer")
    # Absolute floor: a channel with V(0) = 0 and c2 = 0 has bound 0; its V is then round-off
    # of the run's scale, which ROUNDOFF_RATIO times the largest V(0) or c2/c1 absorbs.
    scale = max([float(np.max(V[0]))] + [c.c2 / c.c1 for c in bound.channels] + [1e-300])
    atol = ROUNDOFF_RATIO * scale
    info, info_t, info_i, info_from, halved = math.inf, math.nan, 0, math.nan, True
    early, early_t, early_i = -math.inf, math.nan, 0  # largest V/bound before the window
    for i, ch in enumerate(bound.channels):
        floor = ch.c2 / ch.c1
        b = floor + (V[0, i] - floor) * np.exp(-ch.c1 * t) + atol
        margin = (b - V[:, i]) / b
        start = math.log(2.0) / ch.c1
        ch_halved = start <= t[-1]
        if not ch_halved:
            start = 0.5 * float(t[-1])
        late = (t >= start) & (t > 0.0)
        j = int(np.argmin(np.where(late, margin, np.inf)))
        if margin[j] < info:
            info, info_t, info_i = float(margin[j]), float(t[j]), i
            info_from, halved = start, ch_halved
        before = (t > 0.0) & ~late
        if np.any(before):
            ratio = np.where(before, V[:, i] / b, -np.inf)
            k = int(np.argmax(ratio))
            if ratio[k] > early:
                early, early_t, early_i = float(ratio[k]), float(t[k]), i
    figure = info
    where = (f"min (bound - V)/bound over t >= {info_from:.4g} s = {info:.3g} at "
             f"t = {info_t:.3f} s, channel {info_i}")
    if halved:
        where += " (the window starts at ln2/c1, where the bound's transient has halved)"
    else:
        where += (f" (the run ends before ln2/c1 = "
                  f"{math.log(2.0) / bound.channels[info_i].c1:.3g} s: its second half)")
    ch = bound.channels[info_i]
    detail = f"{where}; c1 = {ch.c1:.4g} 1/s, c2/c1 = {ch.c2 / ch.c1:.4g}"
    if math.isfinite(early):
        broken = early > 1.0 + ROUNDOFF_RATIO
        if broken and 1.0 - early < figure:
            figure = 1.0 - early
        detail += (f"; before the window max V/bound = {early:.6g} at t = {early_t:.3f} s, "
                   f"channel {early_i}" + (" (BROKEN: the figure is 1 - V/bound there)"
                                           if broken else ""))
    if region is not None:
        pts = np.hstack([traj.states, np.tile(traj.p, (traj.states.shape[0], 1))])
        outside = np.any((pts < region[0]) | (pts > region[1]), axis=1)
        detail += f"; {100.0 * float(np.mean(outside)):.1f} % of samples outside the region"
    return CheckResult(name, bool(figure >= -ROUNDOFF_RATIO), figure, limit, detail)


# --------------------------------------------------------------------------------------------
# Sampled-data check
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class SampledData:
    """Linearised closed loop at an operating point, continuous and sampled.

    Attributes
    ----------
    A_continuous : numpy.ndarray
        :math:`A_p + B_pK_x` (the law acting continuously) [1/s].
    Phi : numpy.ndarray
        Sampled closed loop :math:`\\Phi + \\Gamma K_x` (ZOH at ``dt``).
    dt : float
        Sample time [s].
    spectral_radius : float
        :math:`\\max|\\mathrm{eig}(\\Phi_{cl})|`.
    continuous_abscissa : float
        :math:`\\max\\mathrm{Re}\\,\\mathrm{eig}(A_{cl})` [1/s].
    P : numpy.ndarray or None
        Solution of :math:`\\Phi_{cl}^TP\\Phi_{cl} - P = -I`, None if it could not be solved.
    P_min_eig : float
        Smallest eigenvalue of P (-inf if unsolved).
    """

    A_continuous: np.ndarray
    Phi: np.ndarray
    dt: float
    spectral_radius: float
    continuous_abscissa: float
    P: np.ndarray | None
    P_min_eig: float


def _linear_pieces(law: Law, plant: ca.Function, dt: float, x0: np.ndarray,
                   p0: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A_p, B_p, K_x) at (x0, p0) (:func:`ehas.solvers.modes.linear_loop`): the law with
    its adaptive state at the initial value (ω̂ = 0, α̂ = α̂(0)); the adaptation is a neutral
    integrator there (eigenvalue 1 of the sampled update), whose boundedness is the subject
    of the Lyapunov bound."""
    nominal, _ = _law_parts(law)
    model = CasadiPlant("plant", plant, tuple(f"x{i}" for i in range(nominal.n_x)),
                        ("-",) * nominal.n_x)
    lin = linear_loop(model, law_block(law, dt), x0=x0, q0=p0, required=("Kx", "A", "B"))
    return lin.A, lin.B, lin.Kx


def sampled_data_analysis(law: Law, plant: PlantModel, dt: float, *,
                          x0: Sequence[float] | None = None,
                          p0: Sequence[float] | None = None) -> SampledData:
    """Linearise plant and law at (x0, p0) and discretise the loop by ZOH at ``dt``.

    Parameters
    ----------
    law : RMPCLaw or RobustRMPCLaw
    plant : casadi.Function
        ``plant(x, u, p) -> xdot``.
    dt : float
        Controller sample time [s].
    x0, p0 : array_like, optional
        Operating point (default the origin).

    Returns
    -------
    SampledData
    """
    nominal, robust = _law_parts(law)
    plant = _plant_function(plant, nominal.n_x, nominal.n_u, nominal.n_p)
    if not (isinstance(dt, int | float) and math.isfinite(dt) and dt > 0):
        raise ParameterError(f"dt: got {dt!r}; allowed: a finite number > 0 [s]")
    xa = np.zeros(nominal.n_x) if x0 is None else np.asarray(x0, dtype=float).reshape(-1)
    pa = np.zeros(nominal.n_p) if p0 is None else np.asarray(p0, dtype=float).reshape(-1)
    try:
        a, b, k = _linear_pieces(law, plant, dt, xa, pa)
    except DesignError as exc:
        raise DesignError(f"linearisation at x0 = {xa.tolist()}: not finite; allowed: an "
                          "operating point inside the model's domain") from exc
    n = a.shape[0]
    ad, bd = zoh(a, b, dt)
    phi = ad + bd @ k
    a_cl = a + b @ k
    rad = float(np.max(np.abs(np.linalg.eigvals(phi))))
    absc = float(np.max(np.linalg.eigvals(a_cl).real))
    P: np.ndarray | None
    try:
        P = discrete_lyapunov(phi, np.eye(n))
        pmin = float(np.linalg.eigvalsh(P)[0]) if np.all(np.isfinite(P)) else -math.inf
    except (np.linalg.LinAlgError, ValueError):
        P, pmin = None, -math.inf
    return SampledData(a_cl, phi, float(dt), rad, absc, P, pmin)


def sampled_data_check(law: Law, plant: PlantModel, dt: float, *,
                       x0: Sequence[float] | None = None, p0: Sequence[float] | None = None,
                       name: str = "sampled_data") -> CheckResult:
    """Spectral radius of the sampled closed loop < 1 and a discrete Lyapunov P ≻ 0.

    Figure: the spectral radius (dimensionless).  P solves
    :math:`\\Phi_{cl}^TP\\Phi_{cl} - P = -I`; its smallest eigenvalue must be > 0.
    """
    sd = sampled_data_analysis(law, plant, dt, x0=x0, p0=p0)
    passed = sd.spectral_radius < 1.0 and sd.P_min_eig > 0.0
    detail = (f"dt = {dt:g} s; spectral radius {sd.spectral_radius:.6f}; continuous abscissa "
              f"{sd.continuous_abscissa:.4g} 1/s; discrete Lyapunov min eig(P) = "
              f"{sd.P_min_eig:.4g}")
    return CheckResult(name, bool(passed), sd.spectral_radius, "< 1 and P > 0", detail)


# --------------------------------------------------------------------------------------------
# Robust LMI check
# --------------------------------------------------------------------------------------------


def closed_loop_matrix(law: Law, plant: PlantModel, *, x0: Sequence[float] | None = None,
                       p0: Sequence[float] | None = None) -> np.ndarray:
    """Continuous linearised closed loop :math:`A_p + B_pK_x` at (x0, p0) [1/s]."""
    nominal, robust = _law_parts(law)
    plant = _plant_function(plant, nominal.n_x, nominal.n_u, nominal.n_p)
    xa = np.zeros(nominal.n_x) if x0 is None else np.asarray(x0, dtype=float).reshape(-1)
    pa = np.zeros(nominal.n_p) if p0 is None else np.asarray(p0, dtype=float).reshape(-1)
    a, b, k = _linear_pieces(law, plant, 1.0 if robust is None else robust.dt, xa, pa)
    return a + b @ k


def lyapunov_matrix_at(parts: Sequence[np.ndarray], sigma: Sequence[float]) -> np.ndarray:
    r""":math:`P(\sigma) = P_0 + \sum_i \sigma_i P_i` of
    :func:`parameter_dependent_lyapunov`, at normalised coordinates σ in [−1, 1]^p."""
    sig = np.asarray(sigma, dtype=float).reshape(-1)
    if sig.size != len(parts) - 1 or not np.all(np.abs(sig) <= 1.0 + 1e-12):
        raise ParameterError(f"sigma: got {sig.tolist()}; allowed: {len(parts) - 1} numbers "
                             "in [-1, 1]")
    return parts[0] + sum(g * pi for g, pi in zip(sig, parts[1:], strict=True))


def polytope_vertices(ranges: Mapping[str, float], scale: float) -> list[dict[str, float]]:
    """Vertices of the box of multiplicative factors :math:`1 \\pm s\\,r_k`.

    Parameters
    ----------
    ranges : mapping name -> relative half-range r_k (> 0), e.g. ``{"mass": 0.3}``.
    scale : float
        s >= 0; every factor must stay > 0.

    Returns
    -------
    list of dict
        2^len(ranges) dicts of factors.
    """
    if (isinstance(scale, bool | np.bool_) or not isinstance(scale, int | float | np.number)
            or not (math.isfinite(scale) and scale >= 0)):
        raise ParameterError(f"scale: got {scale!r}; allowed: a finite number >= 0")
    names = list(ranges)
    for k in names:
        r = ranges[k]
        if isinstance(r, bool | np.bool_) or not (isinstance(r, int | float)
                                                  and math.isfinite(r) and r > 0):
            raise ParameterError(f"ranges[{k!r}]: got {r!r}; allowed: a number > 0")
        if scale * r >= 1.0:
            raise ParameterError(f"scale: got {scale!r}; with ranges[{k!r}] = {r} the factor "
                                 f"1 - s r = {1 - scale * r:.3g}; allowed: s < {1 / r:.4g}")
    return [{k: 1.0 + sgn * scale * ranges[k] for k, sgn in zip(names, signs, strict=True)}
            for signs in itertools.product((-1.0, 1.0), repeat=len(names))]


@dataclass(frozen=True, eq=False)
class RobustMargin:
    """Result of :func:`robust_lmi_margin`.

    Attributes
    ----------
    scale : float
        Largest box scale s found feasible (0 if even the nominal loop has none).
    feasible_at_one : bool
        Whether the design box itself (s = 1) is feasible.
    s_max : float
        Upper end of the bisection.
    tol : float
        Bisection resolution in s.
    P : numpy.ndarray, list of numpy.ndarray, or None
        The certificate at ``scale``: the common Lyapunov matrix, or ``[P_0, …, P_p]`` of
        the parameter-dependent one.
    n_solves : int
        LMI solves done.
    method : str
        ``"common"`` or ``"parameter-dependent"``.
    """

    scale: float
    feasible_at_one: bool
    s_max: float
    tol: float
    P: np.ndarray | list[np.ndarray] | None
    n_solves: int
    method: str = "common"


LMI_METHODS: tuple[str, ...] = ("common", "parameter-dependent")
"""The certificates :func:`robust_lmi_margin` can look for."""


def robust_lmi_margin(vertex_matrices: Callable[[float], Sequence[np.ndarray]], *,
                      s_max: float = 3.0, tol: float = 0.02, margin: float = 0.0,
                      solver: str = "CLARABEL", method: str = "common") -> RobustMargin:
    """Largest box scale s in [0, s_max] with a Lyapunov certificate from the vertices.

    ``method="common"``: a common quadratic Lyapunov function (:func:`common_lyapunov`).
    When the closed-loop matrix is multi-affine in the box parameters (true for the full car
    in (1/m, k, c, force gain)), it lies in the convex hull of the vertex matrices over the
    whole box, so a common P of the vertices proves the whole box, even for parameters
    that vary in time.  ``method="parameter-dependent"``: an affine parameter-dependent one
    (:func:`parameter_dependent_lyapunov`, vertices in :func:`polytope_vertices` order), a
    proof for constant parameters that is never more conservative.  Either way feasibility
    is monotone in s (a smaller box lies inside a bigger one, where the certificate holds),
    so bisection applies.

    Parameters
    ----------
    vertex_matrices : callable s -> sequence of closed-loop matrices at the vertices
        E.g. ``lambda s: [closed_loop_matrix(law, plant_of(v)) for v in
        polytope_vertices(ranges, s)]``.
    s_max : float
        Upper end (> 0).
    tol : float
        Resolution of the bisection in s (> 0).
    margin : float
        Decay-rate margin of :func:`common_lyapunov` (``"common"`` only).
    solver : str
        As in :func:`common_lyapunov`.
    method : str
        One of :data:`LMI_METHODS`.

    Returns
    -------
    RobustMargin
    """
    if not (math.isfinite(s_max) and s_max > 0 and math.isfinite(tol) and tol > 0):
        raise ParameterError(f"s_max, tol: got {s_max!r}, {tol!r}; allowed: finite numbers > 0")
    if method not in LMI_METHODS:
        raise ParameterError(f"method: got {method!r}; allowed: {list(LMI_METHODS)}")
    if method != "common" and margin != 0.0:
        raise ParameterError(f"margin: got {margin!r} with method {method!r}; allowed: 0 "
                             "(only the common test offers a decay-rate margin)")
    n_solves = 0

    def test(s: float) -> tuple[bool, Any]:
        nonlocal n_solves
        n_solves += 1
        mats = list(vertex_matrices(s))
        if method == "common":
            ok, P, _ = common_lyapunov(mats, margin=margin, solver=solver)
        else:
            ok, P, _ = parameter_dependent_lyapunov(mats, solver=solver)
        return ok, P

    def result(scale: float, at_one: bool, P: Any) -> RobustMargin:
        return RobustMargin(scale, at_one, s_max, tol, P, n_solves, method)

    ok1, p1 = test(1.0) if s_max >= 1.0 else (False, None)
    ok_top, p_top = (ok1, p1) if s_max == 1.0 else test(s_max)
    if ok_top:
        return result(s_max, ok1 or s_max >= 1.0, p_top)
    lo, hi, p_lo = (1.0, s_max, p1) if ok1 else (0.0, 1.0 if s_max >= 1.0 else s_max, None)
    if not ok1:
        ok0, p0 = test(0.0)
        if not ok0:
            return result(0.0, False, None)
        p_lo = p0
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        ok, P = test(mid)
        if ok:
            lo, p_lo = mid, P
        else:
            hi = mid
    return result(lo, ok1, p_lo)


def robust_lmi_check(result: RobustMargin, *, required: float = 1.0,
                     name: str = "lmi.robust_margin") -> CheckResult:
    """PASS when the largest feasible box scale is at least ``required`` (1: the design
    box itself)."""
    passed = result.scale >= required
    kind = ("common quadratic Lyapunov function" if result.method == "common" else
            "parameter-dependent Lyapunov function")
    detail = (f"{kind} up to s = {result.scale:.3g} (bisection over [0, {result.s_max:g}], "
              f"resolution {result.tol:g}, {result.n_solves} LMI solves); s = 1 is the "
              "design box")
    return CheckResult(name, bool(passed), float(result.scale), f">= {required:g}", detail)

