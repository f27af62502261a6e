r"""The paper's RMPC: outputs [z̈, θ̈, φ̈, z_i − z_ui] (eq. 7) with the robust terms on every channel.

At the force level the body accelerations feed through from the forces (relative degree 0),
so a law designed there has no error dynamics on them for the FLS, the adaptive law, the
robust term and the Lyapunov checks to act on.  This module designs on the car
*dynamically extended* (:func:`~ehas.design.lie.dynamic_extension`): the four forces become
states and the decision input is their rate :math:`\dot U` [N/s].  Then

* z̈, θ̈, φ̈ have ρ = 1 (error dynamics :math:`\dot e + \tfrac{3}{2T} e = P`),
* the deflections z_i − z_ui have ρ = 3,

and the closed-form law of :func:`~ehas.design.rmpc.derive_rmpc` (Q-weighted least
squares, 7 outputs, 4 inputs), :func:`~ehas.design.fuzzy.build_robust_law` (FLS, adaptive
weights and robust tanh term on all seven channels) and the Lyapunov checks of
``ehas check`` apply unchanged.  Every derivative comes from the CasADi model through the
Lie engine.  The paper's own derivation (eq. 16) expands the input with its derivatives in
the same spirit.

Realisation: the force is a state of the law, integrated at the controller rate,
:math:`U_{k+1} = \operatorname{sat}(U_k + \Delta t\,\dot U_k)` with the rate decided from
the body state and :math:`U_k`; :math:`U_{k+1}` is the force demanded over the next
period (to the EH force loop, or to ideal actuators).  The saturation at
``force_fraction · A_p P_s`` holds the integrator (no wind-up).

A named option, :class:`ForceLead` (``force_lead=``), hands the rate to a first-order
force loop :math:`\dot F = (g U_d − F)/\tau` by the demand :math:`U_d = (F + \tau
\dot U)/g`, F the law's force or the measured cylinder forces.  Measured
(``benchmarks/aware_rmpc_paper.py``, ``docs/design/rmpc-paper.md`` §3b, on the ideal-force
tuning) it is not better on the targets on both presets (alleyne-hedrick: bump roll
16.6 → 17.8 % but ISO-C heave 13.9 → 11.9 %; on the measured forces the EH loop is unstable
at 317 Hz), so the default stays the lead Δt.  What is shipped instead is a tuning through
the identified lag (:data:`TUNINGS`, :func:`paper_design`).

Why dynamic extension and not the spool level
---------------------------------------------
Both give the accelerations error dynamics; ``docs/design/rmpc-paper.md`` compares them.  At
the spool level (inputs the valve commands of the 22-state EH plant) z̈ has ρ = 2 and the
deflections ρ = 4, whose Chen error dynamics have ζ = 0.082 whatever T (r = 0), below the
checks' 0.1; that law also needs the hydraulic states and the valve model to be right, and
it replaces the force loop.  The force-rate design keeps the force loop and a design model
that does not depend on the actuator.

Two additions were found necessary by measurement: the held forces as weighted outputs
(:data:`FORCE_OUTPUTS`; without them the law cancels the passive suspension forces and the
loop is undamped) and control order r = 1 (objective 5.60 against 9.69 with r = 0).

Measured for the default, force-lag tuning (``benchmarks/verify_rmpc_paper.py``, through
the EH actuators, road unknown; heave / pitch / roll peak reductions, ISO-C RMS heave
reduction): alleyne-hedrick bump 36.4 / 35.0 / 16.9 %, ISO-C 12.5 %, bump-paper
8.4 / 12.7 / −70.0 % (the actuator cannot follow that sharp bump; tyre unloading
1.098 × passive, within the 1.1 limit); seed-consistent bump 35.8 / 33.2 / 19.2 %,
bump-paper 34.3 / 32.3 / 20.4 %, ISO-C 13.3 %; every limit met on both presets.  The
ideal-force tuning (``paper_design("ideal-forces")``) measures 36.0 / 35.5 / 16.6 %, ISO-C
13.9 % and bump-paper 6.9 / 12.8 / −71.7 % on alleyne-hedrick, where its bump-paper tyre
unloading, 1.116 × passive, breaks the limit.  The default FLS and robust terms change
the tracking error under +30 % mass and γ × 0.8 by 0.0 % (both tunings): on the
acceleration channels φ = P_L e is ~1e-4 and the default gains leave the FLS output at
~1e-6 m/s³; on the deflection channels the terms sit at their bounds but reach
the rate command through small pseudo-inverse columns (≤ 0.5 N/s against ~1e4 N/s).  The
FLS on the accelerations alone with Γ ≈ 1.75e8 (``channels=`` and ``use_robust=False``)
cuts it by 20 % on alleyne-hedrick and 15 % on seed-consistent (ideal-force tuning), at the
cost of the bump peaks (``benchmarks/robust_rmpc_paper.py``,
``docs/design/rmpc-paper.md`` §3a).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import time
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import casadi as ca
import numpy as np

from ehas.design.fullcar.force_fopid import default_force_fopid
from ehas.design.fullcar.force_loop import (
    BODY_STATE,
    FORCE,
    ROAD,
    ForceFeedback,
    body_state_block,
    for_plant,
    force_block,
    force_law_function,
    force_loop_block,
)
from ehas.design.fullcar.rmpc import (
    DesignWarning,
    FullCarDesign,
    FullCarRMPC,
    ModeReport,
    RMPCController,
    RMPCControllerProperties,
    _damping,
    body_velocity_inputs,
    closed_loop_modes,
    default_fuzzy_settings,
    fullcar_system,
    lyapunov_weights,
)
from ehas.design.fuzzy import FuzzySettings, RobustRMPCLaw, build_robust_law
from ehas.design.rmpc import RMPCLaw, derive_rmpc
from ehas.errors import ParameterError
from ehas.models.params import SuspensionParams
from ehas.models.plant import Plant
from ehas.models.vehicle import FullCar
from ehas.solvers.block import CasadiBlock, Signal, connect, static_block
from ehas.solvers.integrate import SimulationResult
from ehas.solvers.plant import state_signal

__all__ = [
    "PAPER_OUTPUTS",
    "FORCE_OUTPUTS",
    "paper_design",
    "TUNINGS",
    "displacement_design",
    "default_design",
    "rmpc_paper",
    "robust_channels",
    "channel_view",
    "PaperRMPCController",
    "rmpc_controller",
    "tracking_error",
    "ForceLead",
    "FORCE_SOURCES",
    "lead_demand",
]

PAPER_OUTPUTS: tuple[str, ...] = ("heave_acc", "pitch_acc", "roll_acc", "deflection_1",
                                  "deflection_2", "deflection_3", "deflection_4")
"""The paper's output vector (eq. 7): z̈ [m/s²], θ̈, φ̈ [rad/s²], z_i − z_ui [m]."""

FORCE_OUTPUTS: tuple[str, ...] = ("force_1", "force_2", "force_3", "force_4")
"""The held forces U_i [N], weighted as outputs (ρ = 1): the cost of the predicted force over
the horizon, the force-rate counterpart of R on U at the force level.  Without it nothing
holds the force's level (R acts on its rate) and the law cancels the passive suspension
forces: measured, the loop is then undamped or unstable (ζ from −0.04 to 0.04)."""

TUNINGS: tuple[str, ...] = ("force-lag", "ideal-forces")
"""Named tunings of :func:`paper_design` (both by ``benchmarks/tune_rmpc_paper.py``, one
criterion, ``docs/design/rmpc-paper.md`` §2 and §3b):

* ``"force-lag"`` (the default): tuned on the linear car whose forces follow the first-order
  force loops identified on both presets (alleyne-hedrick τ = 2.91 ms, g = 1.015;
  seed-consistent τ = 0.51 ms, g = 0.977), the objective summed over both; through the EH
  actuators it meets every limit on both presets;
* ``"ideal-forces"``: tuned on the car with ideal force actuators (the default until the
  force-lag tuning; through EH on alleyne-hedrick its bump-paper tyre unloading is
  1.116 × passive, over the 1.1 limit)."""

# Results of benchmarks/tune_rmpc_paper.py (see paper_design): T [s], control order r,
# Q (z̈, θ̈, φ̈, 4 deflections, 4 forces), R.
_TUNED: dict[str, dict[str, Any]] = {
    # --maxfev 120 --force-lag 0.00291 1.015 --force-lag 0.00051 0.977, all digits of its
    # JSON (a rerun gives the same floats): objective 10.98 summed over both lags, worst
    # sampled closed-loop ζ 0.125.
    "force-lag": {
        "horizon": 0.003406738637200574, "control_order": 1,
        "output_weights": (1.0, 0.6359096132843725, 0.07547985250665805,
                           16677.187468994012, 16677.187468994012,
                           549073.0352261509, 549073.0352261509)
        + (1.7108787969428806e-06,) * 4,
        "input_weight": 1.8954202218739695e-14},
    # --control-order 1 (ideal forces), rounded: objective 5.60, worst sampled ζ 0.119;
    # the search ends near its shortest horizon (3 ms).
    "ideal-forces": {
        "horizon": 3.14e-3, "control_order": 1,
        "output_weights": (1.0, 0.751, 0.0803, 1.49e4, 1.49e4, 5.78e5, 5.78e5)
        + (1.73e-6,) * 4,
        "input_weight": 7.6e-15},
}


def paper_design(tuning: str = "force-lag", **changes: Any) -> FullCarDesign:
    """The tuned force-rate design on the paper's outputs (the default of ``rmpc``).

    Parameters
    ----------
    tuning : {"force-lag", "ideal-forces"}
        Which tuning (:data:`TUNINGS`).  ``"force-lag"``, the default, is reproduced by
        ``python benchmarks/tune_rmpc_paper.py --maxfev 120 --force-lag 0.00291 1.015
        --force-lag 0.00051 0.977`` (the force lags identified by ``identify_force_lag`` on
        alleyne-hedrick and seed-consistent; its search starts from the ``"ideal-forces"``
        design): T = 3.41 ms, through the EH actuators within every limit on both presets
        (``docs/design/rmpc-paper.md`` §3).  ``"ideal-forces"``, the previous default, is
        reproduced by ``python benchmarks/tune_rmpc_paper.py`` (ideal force actuators):
        T = 3.14 ms; through EH its alleyne-hedrick bump-paper tyre unloading breaks the
        1.1 × passive limit.
    **changes
        Fields of the :class:`~ehas.design.fullcar.rmpc.FullCarDesign` to replace.

    Notes
    -----
    Q in 1/(unit² s) of each output: s³/m² (z̈), s³/rad² (θ̈, φ̈), 1/(m² s) (deflections)
    and 1/(N² s) (forces), R in s/N² (the input is U̇ [N/s]).

    Raises
    ------
    ParameterError
        For an unknown ``tuning``.
    """
    if not isinstance(tuning, str) or tuning not in _TUNED:
        raise ParameterError(f"tuning: got {tuning!r}; allowed: {list(TUNINGS)}")
    base: dict[str, Any] = {"level": "force-rate", "outputs": PAPER_OUTPUTS + FORCE_OUTPUTS,
                            **_TUNED[tuning]}
    base.update(changes)
    return FullCarDesign(**base)


def displacement_design(**changes: Any) -> FullCarDesign:
    """The previous default: outputs z, θ, φ and the deflections at the force level (ρ = 2)."""
    return FullCarDesign(**changes)


def default_design() -> FullCarDesign:
    """The design of the ``rmpc`` and ``rmpc-nominal`` controllers (chosen by measurement,
    ``docs/design/rmpc-paper.md``): :func:`paper_design`."""
    return paper_design()


def _check_design(design: FullCarDesign | None) -> FullCarDesign:
    design = paper_design() if design is None else design
    if not isinstance(design, FullCarDesign) or design.level != "force-rate":
        raise ParameterError(
            f"design: got {getattr(design, 'level', type(design).__name__)!r}; allowed: a "
            "FullCarDesign with level 'force-rate' (paper_design())")
    return design


def robust_channels(design: FullCarDesign,
                    names: Sequence[str] | None = None) -> tuple[int, ...]:
    """Indices of the outputs the FLS, adaptive and robust terms act on.

    ``names=None``: all but the forces (the seven channels of eq. 7).  Otherwise the
    indices of the named outputs of ``design.outputs`` (e.g. the three accelerations),
    in the order given; a force output or an unknown name is refused.
    """
    outs = design.outputs
    if names is None:
        return tuple(i for i, n in enumerate(outs) if not n.startswith("force_"))
    allowed = [n for n in outs if not n.startswith("force_")]
    if isinstance(names, str) or not names or any(n not in allowed for n in names) \
            or len(set(names)) != len(names):
        raise ParameterError(f"channels: got {names!r}; allowed: distinct names from "
                             f"{allowed}")
    return tuple(outs.index(n) for n in names)


def channel_view(law: RMPCLaw, keep: tuple[int, ...]) -> RMPCLaw:
    """The law seen through some of its output channels (for the robust terms).

    The control law itself is unchanged; ``n_outputs``, ``relative_degrees``, ``gains``,
    ``error_roots``, ``error_states`` (the stacked errors of the kept channels),
    ``pseudo_inverse`` (its columns of the kept channels) and ``Q`` are restricted.
    """
    m = law.n_outputs
    if not keep or any(not 0 <= i < m for i in keep) or len(set(keep)) != len(keep):
        raise ParameterError(f"keep: got {keep!r}; allowed: distinct indices in [0, {m})")
    if tuple(keep) == tuple(range(m)):
        return law
    rhos = law.relative_degrees
    offs = np.concatenate([[0], np.cumsum(rhos)]).astype(int)
    rows = [int(k) for i in keep for k in range(offs[i], offs[i + 1])]
    x = ca.SX.sym("x", law.n_x)
    w = ca.SX.sym("w", law.n_w)
    p = ca.SX.sym("p", law.n_p)
    e = law.error_states(x, w, p)
    err = ca.Function("rmpc_error", [x, w, p], [e[rows]], ["x", "w", "p"], ["e"])
    gp = law.pseudo_inverse(x, p)
    pinv = ca.Function("rmpc_pinv", [x, p], [gp[:, list(keep)]], ["x", "p"], ["Gpinv"])
    idx = list(keep)
    return dataclasses.replace(
        law, n_outputs=len(keep), relative_degrees=tuple(rhos[i] for i in keep),
        gains=tuple(law.gains[i] for i in keep),
        error_roots=tuple(law.error_roots[i] for i in keep), error_states=err,
        pseudo_inverse=pinv, Q=np.asarray(law.Q)[np.ix_(idx, idx)])


FORCE_SOURCES: tuple[str, ...] = ("model", "measured")
"""Where the force of :class:`ForceLead` comes from: the law's own integrated force, or
the measured cylinder forces of the plant state."""


@dataclasses.dataclass(frozen=True)
class ForceLead:
    r"""Hand the law's force rate to a first-order force loop :math:`\dot F = (g U_d − F)/\tau`.

    The demand that makes such a loop deliver the rate :math:`\dot U` from the force
    :math:`F` is :math:`U_d = (F + \tau \dot U)/g` (:func:`lead_demand`): a phase lead for
    the loop's lag; the Lie design is unchanged.  Without a lead (``force_lead=None``) the
    law demands its integrated force :math:`U + \Delta t\,\dot U`.

    Parameters
    ----------
    lead_time : float
        τ [s], > 0 (e.g. :attr:`~ehas.design.fullcar.mpc.ForceLag.time_constant`).
    gain : float
        g [-], > 0, the loop's DC gain.
    force : {"model", "measured"}
        F: the law's own integrated force (its state, the rate decided from it), or the
        measured cylinder forces (the rate decided from them too; needs the plant state,
        :meth:`PaperRMPCController.controller_block`).
    """

    lead_time: float
    gain: float = 1.0
    force: str = "model"

    def __post_init__(self) -> None:
        for name in ("lead_time", "gain"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ParameterError(f"ForceLead.{name}: got {v!r}; allowed: a finite "
                                     "number > 0")
        if self.force not in FORCE_SOURCES:
            raise ParameterError(f"ForceLead.force: got {self.force!r}; allowed: one of "
                                 f"{FORCE_SOURCES}")


def lead_demand(force: Any, rate: Any, lead: ForceLead, limit: float) -> Any:
    r"""The force demand :math:`\operatorname{sat}((F + \tau \dot U)/g)` [N].

    ``force`` F [N] and ``rate`` U̇ [N/s] (numbers, arrays or CasADi expressions),
    saturated at ±``limit`` [N].
    """
    demand = (force + lead.lead_time * rate) / lead.gain
    return ca.fmin(ca.fmax(demand, -limit), limit)


def _rate_and_adaptive(law: RMPCLaw, robust: RobustRMPCLaw | None, law_state: ca.SX,
                       extended_state: ca.SX, w: ca.SX, p: ca.SX) -> tuple[ca.SX, ca.SX]:
    """The law's force rate U̇ [N/s] at ``extended_state`` = [body state; force] and the
    next adaptive states (``law_state[4:]``; none for the nominal law)."""
    if robust is None:
        return law.law(extended_state, w, p), ca.SX(0, 1)
    adaptive, rate = robust.step(law_state[4:], extended_state, w, p)
    return rate, adaptive


def _integrating_force_law(name: str, law: RMPCLaw, robust: RobustRMPCLaw | None,
                           limit: float, dt: float, measured_road: bool,
                           lead: ForceLead | None = None) -> ca.Function:
    """``(law_state, body_state, road) -> (law_state_next, force)``, law state [U; adaptive].

    ``lead`` (``force="model"``): the demand is :func:`lead_demand` of the held force and
    the realised rate (U⁺ − U)/Δt instead of U⁺.
    """
    n_a = 0 if robust is None else robust.n_adaptive_states
    w = ca.SX.zeros(law.n_w)
    if lead is not None and lead.force != "model":
        raise ParameterError(f"force_lead.force: got {lead.force!r}; a force law of the body "
                             "state needs 'model' (use controller_block for 'measured')")

    def body(c: ca.SX, xb: ca.SX, q: ca.SX) -> tuple[ca.SX, ca.SX]:
        p = q if measured_road else ca.SX.zeros(4)
        held = c[:4]
        rate, adaptive = _rate_and_adaptive(law, robust, c, ca.vertcat(xb, held), w, p)
        force = ca.fmin(ca.fmax(held + dt * rate, -limit), limit)
        demand = force if lead is None else lead_demand(held, (force - held) / dt, lead, limit)
        return ca.vertcat(force, adaptive), demand

    return force_law_function(name, 4 + n_a, body, {"cse": True})


def _measured_force_law(name: str, law: RMPCLaw, robust: RobustRMPCLaw | None, limit: float,
                        dt: float, measured_road: bool, lead: ForceLead) -> ca.Function:
    """``(law_state, body_state, measured_force, road) -> (law_state_next, force)``.

    The rate is decided from [body state; measured force F_m]; the demand is
    :func:`lead_demand` of F_m and the rate (saturated so that F_m + Δt U̇ stays within
    the limit).  Law state: [F_m + Δt U̇ (kept for inspection); adaptive].
    """
    n_a = 0 if robust is None else robust.n_adaptive_states
    w = ca.SX.zeros(law.n_w)
    c = ca.SX.sym("law_state", 4 + n_a)
    xb = ca.SX.sym("body_state", 14)
    fm = ca.SX.sym("measured_force", 4)
    q = ca.SX.sym("road", 4)
    p = q if measured_road else ca.SX.zeros(4)
    rate, adaptive = _rate_and_adaptive(law, robust, c, ca.vertcat(xb, fm), w, p)
    target = ca.fmin(ca.fmax(fm + dt * rate, -limit), limit)
    demand = lead_demand(fm, (target - fm) / dt, lead, limit)
    return ca.Function(name, [c, xb, fm, q], [ca.vertcat(target, adaptive), demand],
                       ["law_state", "body_state", "measured_force", "road"],
                       ["law_state_next", "force"], {"cse": True})


def rmpc_paper(params: SuspensionParams, design: FullCarDesign | None = None, *,
               sample_time: float = 1e-3, check_modes: bool = True) -> FullCarRMPC:
    """Derive the force-rate RMPC on the paper's outputs and report its dynamics.

    Parameters
    ----------
    params : SuspensionParams
    design : FullCarDesign, optional
        A ``level="force-rate"`` design; default :func:`paper_design`.
    sample_time : float
        Controller period [s]: the step of the force integrator and of the sampled mode
        analysis.
    check_modes : bool
        Compute the closed-loop modes of the nominal law (with its force integrator) on the
        ideal-force car, sampled at ``sample_time`` (warns below ``design.min_damping``).

    Returns
    -------
    FullCarRMPC
        ``law`` maps (x_e = [body state; U], w, p) to U̇ [N/s]; ``force_limit`` is the
        saturation of the integrated force.
    """
    design = _check_design(design)
    if not isinstance(params, SuspensionParams):
        raise ParameterError(f"params: got {type(params).__name__}; allowed: SuspensionParams")
    dt = float(sample_time)
    if not (math.isfinite(dt) and dt > 0):
        raise ParameterError(f"sample_time: got {sample_time!r}; allowed: a number > 0 [s]")
    t0 = time.perf_counter()
    system = fullcar_system(params, design.outputs, "force-rate")
    q_w = (np.ones(system.n_outputs) if design.output_weights is None
           else np.asarray(design.output_weights))
    law = derive_rmpc(system, design.horizon, design.control_order, Q=q_w,
                      R=design.input_weight)
    elapsed = time.perf_counter() - t0
    limit = design.force_fraction * params.hydraulics.max_force
    roots = law.error_roots
    zetas = [float(np.min(_damping(r_)[1])) for r_ in roots if r_.size]
    err_zeta = min(zetas) if zetas else 1.0
    if err_zeta < design.min_damping or not law.hurwitz:
        warnings.warn(f"nominal error dynamics poorly damped or unstable: zeta = {err_zeta:.3g}",
                      DesignWarning, stacklevel=2)
    modes: ModeReport | None = None
    if check_modes:
        fun = _integrating_force_law("force_rmpc_paper_nominal", law, None, limit, dt,
                                     design.road == "measured")
        modes = closed_loop_modes(force_block(_NominalLaw(fun, dt)), FullCar(params.vehicle),
                                  sample_time=dt, threshold=design.min_damping, warn=False)
        bad = modes.poorly_damped()
        if bad:
            listing = ", ".join(f"{f:.3g} Hz (zeta = {z:.3g})" for f, z in bad[:8])
            warnings.warn(f"force-rate RMPC: closed-loop modes with damping ratio below "
                          f"{design.min_damping:g}: {listing}", DesignWarning, stacklevel=2)
    return FullCarRMPC(design=design, system=system, law=law,
                       relative_degrees=law.relative_degrees, error_roots=roots,
                       error_damping=err_zeta, modes=modes, force_limit=limit,
                       derivation_time=elapsed, sample_time=dt)


@dataclasses.dataclass(frozen=True)
class _NominalLaw:
    """A nominal force-rate law function as a ForceController (law state: the forces)."""

    fun: ca.Function
    sample_time: float
    name: str = "rmpc-nominal"

    def force_law(self) -> ca.Function:
        return self.fun

    def initial_law_state(self) -> np.ndarray:
        return np.zeros(4)

    def block(self) -> Any:
        return force_block(self)


class PaperRMPCController(RMPCControllerProperties):
    """The force-rate RMPC as a :class:`~ehas.design.fullcar.force_loop.ForceController`.

    Parameters
    ----------
    params : SuspensionParams
    robust : bool
        True: ``"rmpc"`` (FLS, adaptive and robust terms on the seven channels of eq. 7,
        :func:`robust_channels`; not on the force outputs, which only regularise); False:
        ``"rmpc-nominal"``.
    sample_time : float
        Controller period [s].
    design : FullCarDesign, optional
        A force-rate design; default :func:`paper_design`.
    fuzzy : FuzzySettings, optional
        Default :func:`~ehas.design.fullcar.rmpc.default_fuzzy_settings` (FLS inputs: the
        body velocities).
    fls_inputs : callable (x_e, p) -> casadi.SX, optional
        FLS inputs from the extended state; default the body velocities.
    check_modes : bool
        Compute the closed-loop modes of the nominal law.
    channels : sequence of str, optional
        Outputs the FLS, adaptive and robust terms act on (:func:`robust_channels`);
        default the seven channels of eq. 7.
    use_fls, use_robust : bool
        Include the FLS compensation U_1 and the robust tanh term U_2 (``robust=True``).
    force_lead : ForceLead, optional
        How the rate is handed to the force loop (:class:`ForceLead`); None: the law
        demands its integrated force U + Δt U̇.
    """

    def __init__(self, params: SuspensionParams, *, robust: bool, sample_time: float = 1e-3,
                 design: FullCarDesign | None = None, fuzzy: FuzzySettings | None = None,
                 fls_inputs: Callable[[ca.SX, ca.SX], ca.SX] | None = None,
                 check_modes: bool = True, channels: Sequence[str] | None = None,
                 use_fls: bool = True, use_robust: bool = True,
                 force_lead: ForceLead | None = None) -> None:
        if not isinstance(robust, bool):
            raise ParameterError(f"robust: got {robust!r}; allowed: True or False")
        if force_lead is not None and not isinstance(force_lead, ForceLead):
            raise ParameterError(f"force_lead: got {type(force_lead).__name__}; allowed: "
                                 "None or a ForceLead")
        self.force_lead = force_lead
        self.params = params
        self.robust = robust
        self.design = _check_design(design)
        self.sample_time = float(sample_time)
        self.name = "rmpc" if robust else "rmpc-nominal"
        self.rmpc = rmpc_paper(params, self.design, sample_time=self.sample_time,
                               check_modes=check_modes)
        self.fuzzy: FuzzySettings | None = None
        self.robust_law: RobustRMPCLaw | None = None
        self.channels: tuple[int, ...] = ()
        if robust:
            self.fuzzy = default_fuzzy_settings() if fuzzy is None else fuzzy
            self.channels = robust_channels(self.design, channels)
            view = channel_view(self.rmpc.law, self.channels)
            self.robust_law = build_robust_law(
                view, self.fuzzy,
                fls_inputs=body_velocity_inputs if fls_inputs is None else fls_inputs,
                dt=self.sample_time, use_fls=use_fls, use_robust=use_robust,
                Q0=lyapunov_weights(dataclasses.replace(
                    self.rmpc, law=view, relative_degrees=view.relative_degrees)))
        self._cache: ca.Function | None = None
        self._nominal_cache: ca.Function | None = None

    def with_force_lead(self, force_lead: ForceLead | None) -> PaperRMPCController:
        """The same derivation handed to the force loop by ``force_lead`` (a copy)."""
        if force_lead is not None and not isinstance(force_lead, ForceLead):
            raise ParameterError(f"force_lead: got {type(force_lead).__name__}; allowed: "
                                 "None or a ForceLead")
        other = copy.copy(self)
        other.force_lead = force_lead
        other._cache = None
        other._nominal_cache = None
        return other

    def initial_law_state(self) -> np.ndarray:
        """Zero forces, then zero weights and α̂(0) for ``rmpc``."""
        if self.robust_law is None:
            return np.zeros(4)
        return np.concatenate([np.zeros(4), np.asarray(self.robust_law.initial_state, float)])

    def force_law(self) -> ca.Function:
        """``(law_state, body_state (14), road (4)) -> (law_state_next, force (4))``."""
        if self._cache is None:
            self._cache = _integrating_force_law(
                f"force_{self.name.replace('-', '_')}", self.rmpc.law, self.robust_law,
                self.force_limit, self.sample_time, self.design.road == "measured",
                self.force_lead)
        return self._cache

    def controller_block(self, plant: Plant, inner: ForceFeedback | None = None, *,
                         nominal: bool = False) -> Any:
        """The controller on ``plant`` (``plant_state``, ``road`` -> ``command``).

        With a ``force="measured"`` lead the law reads the cylinder forces of the plant
        state (EH plants only); otherwise :func:`~ehas.design.fullcar.force_loop.for_plant`
        of :meth:`block` (or of :meth:`nominal_block`).  ``inner``: the force loop's
        feedback (default that of ``for_plant``).
        """
        lead = self.force_lead
        if lead is None or lead.force == "model":
            return for_plant(self.nominal() if nominal else self, plant, inner)
        if plant.kind == "ideal":
            raise ParameterError("plant: ideal actuators; allowed: an EH plant for a "
                                 "force lead on the measured forces")
        robust = None if nominal else self.robust_law
        fun = _measured_force_law(f"force_{self.name.replace('-', '_')}_measured",
                                  self.rmpc.law, robust, self.force_limit, self.sample_time,
                                  self.design.road == "measured", lead)
        n_a = 0 if robust is None else robust.n_adaptive_states
        x0 = self.initial_law_state()[:4 + n_a]
        measured = Signal("measured_force", 4, "N")
        law = CasadiBlock(fun, [BODY_STATE, measured, ROAD], [FORCE], self.sample_time,
                          x0=x0, name=self.name)
        x_port = state_signal(plant)
        meter = static_block("cylinder_forces", [x_port], [measured],
                             lambda x: plant.force(x, ca.SX.zeros(4)))
        if inner is None:
            inner = default_force_fopid(plant.params, dt=self.sample_time)
        loop = force_loop_block(plant, inner, self.sample_time)
        return connect([body_state_block(plant), meter, law, loop],
                       inputs=["plant_state", "road"], outputs=["command"], name=self.name)

    def block(self) -> Any:
        """The force law as a block: ``body_state``, ``road`` -> ``force`` [N]; its state
        is the held forces and the adaptive state."""
        return force_block(self)

    def nominal_block(self) -> Any:
        """The nominal force law (no FLS and robust terms) as a block."""
        return self.nominal().block()

    def nominal(self) -> Any:
        """The nominal force controller of the same derivation (no second derivation)."""
        return _NominalLaw(self.nominal_force_law(), self.sample_time)

    def nominal_force_law(self) -> ca.Function:
        """The force law without the FLS and robust terms (law state: the four forces)."""
        if self._nominal_cache is None:
            self._nominal_cache = _integrating_force_law(
                "force_rmpc_paper_nominal", self.rmpc.law, None, self.force_limit,
                self.sample_time, self.design.road == "measured", self.force_lead)
        return self._nominal_cache


def rmpc_controller(params: SuspensionParams, *, robust: bool, sample_time: float = 1e-3,
                    design: FullCarDesign | None = None, check_modes: bool = True,
                    **kwargs: Any) -> PaperRMPCController | RMPCController:
    """The RMPC force controller of a design: force-rate (default) or force level.

    ``design=None`` gives :func:`default_design`; a ``level="force"`` design (e.g.
    :func:`displacement_design`) gives the :class:`~ehas.design.fullcar.rmpc.RMPCController`.
    """
    design = default_design() if design is None else design
    if isinstance(design, FullCarDesign) and design.level == "force":
        return RMPCController(params, robust=robust, sample_time=sample_time, design=design,
                              check_modes=check_modes, **kwargs)
    return PaperRMPCController(params, robust=robust, sample_time=sample_time, design=design,
                               check_modes=check_modes, **kwargs)


def tracking_error(result: SimulationResult,
                   ctrl: PaperRMPCController | RMPCController) -> float:
    r"""∫ Σ_i Q_i e_i² dt of a closed-loop run: the paper's e = y − y_r (y_r = 0).

    The channels are those of eq. 7 for a force-rate design (:func:`robust_channels`, not
    the force outputs) and every output for a force-level one, whatever channels the robust
    terms act on; e_i is the output itself, from the measured body state and the delivered
    forces through the design model; Q the design's weights.

    Only e_i, not its derivatives: for a deflection of ρ = 3 the stacked error ê_i ends in
    the deflection's acceleration, which the road drives at wheel hop and which would swamp
    every other term.

    Parameters
    ----------
    result : SimulationResult
        A run of ``ctrl`` (its states and the ``forces`` signal [N]).
    ctrl : PaperRMPCController or RMPCController

    Returns
    -------
    float
        In the unit of Q_i y_i² times s (dimensionless per the design's weights).
    """
    law = ctrl.rmpc.law
    force_rate = ctrl.design.level == "force-rate"
    keep = robust_channels(ctrl.design) if force_rate else tuple(range(law.n_outputs))
    view = channel_view(law, keep)
    n = result.states.shape[0]
    x = result.states[:, :14]
    if law.n_x == 18:
        x = np.hstack([x, result.signals["forces"]])
    e = np.asarray(view.error_states.map(n)(x.T, np.zeros((law.n_w, n)),
                                            np.zeros((4, n)))).T
    first = np.concatenate([[0], np.cumsum(view.relative_degrees)[:-1]]).astype(int)
    q = np.asarray(law.Q).diagonal()[list(keep)]
    return float(np.sum(e[:, first] ** 2 @ q) * result.meta["control_dt"])
