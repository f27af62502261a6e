r"""The full-car closed-form predictive law (RMPC) and its closed-loop mode analysis.

This module applies the generic engine (:func:`ehas.design.rmpc.derive_rmpc`) to the
suspension (docs/theory/equations.md §4–5):

* **Force level (default).**  Model: the 7-DOF car of :class:`~ehas.models.vehicle.FullCar`,
  inputs the four actuator forces U [N], exogenous input p the four road heights q [m].
  Outputs z, θ, φ and the four deflections z_i − z_ui, all of relative degree 2, so the
  decoupling matrix G is 7×4 and the law is the Q-weighted least-squares solution,
  regularised by R.  The force loop (:func:`ehas.design.fullcar.force_loop.for_plant`) makes the
  cylinders follow the commanded forces.
* **Spool level.**  Model: the car with the load-pressure cylinders
  (:class:`~ehas.models.plant.Plant` ``"eh"``, 22 states), input the valve commands.  Each
  actuator lag adds one to the relative degree: displacements have ρ = 4.  For ρ = 4 and
  r = 0 the nominal error dynamics are Hurwitz but poorly damped (ζ = 0.082); the design
  warns about it (:class:`DesignWarning`).

Internal dynamics
-----------------
The law cancels the modelled suspension forces.  With R = 0 it leaves the unactuated part of
the car, the tyres, without any damping: the closed loop contains undamped zero dynamics.
With the four deflections as the only outputs the suspension locks and the body bounces on
its tyres.  :func:`closed_loop_modes` therefore always reports the eigenvalues of the complete
linearised closed loop (plant and law), both continuous and sampled at the controller rate
(zero-order hold, eigenvalues mapped back by :math:`\log(z)/\Delta t`), and warns with a
:class:`DesignWarning` that names the frequency of every mode with ζ below a threshold
(0.1 by default).  The default weights are chosen so that every mode has ζ ≥ 0.1.

Road
----
The model's exogenous input is the road height under each wheel.  A real car does not measure
it, so the default is ``road="unknown"``: the law is evaluated with p = 0 and the road acts as
an unmeasured disturbance, left to the feedback (and, in the robust law, to the FLS and robust
terms).  ``road="measured"`` feeds the simulator's current road heights q to the law instead.

Saturation
----------
The force law is saturated explicitly at ``force_fraction · A_p P_s`` (default 0.8, i.e.
21.8 kN for the seed set, which keeps 20 % of P_s across the valve orifice so that the valve
can still pass flow).  The limit is stored in :attr:`FullCarRMPC.force_limit`.

Default tuning
--------------
The ``rmpc`` and ``rmpc-nominal`` controllers of the workbench use the force-rate design on
the paper's outputs (:func:`ehas.design.fullcar.rmpc_paper.paper_design`, chosen by
measurement: ``docs/design/rmpc-paper.md``).  :class:`FullCarDesign`'s own defaults, the
displacement design below, stay available as a named option
(:func:`ehas.design.fullcar.rmpc_paper.displacement_design`).

The defaults of :class:`FullCarDesign` come from ``benchmarks/tune_rmpc_defaults.py``: a
search over (T, Q, R) with the outputs z, θ, φ and the four deflections, on the bump test
(20 km/h) and the ISO-C road (72 km/h, 20 s, seed 0) with ideal actuators.  It minimises the
shortfall of the reductions against passive from the seed paper's bump figures (32.5, 31.8 and
45.4 % on the heave, pitch and roll peaks) and from 25 % on the ISO-C RMS heave acceleration,
subject to the limits of ``ehas check`` less a margin: every closed-loop mode with
ζ ≥ 0.105, the bump tyre unloading ≤ 1.06 × passive's (check: 1.1 × for the robust law
through the EH actuators), the ISO-C RMS dynamic tyre load ≤ 0.31 of the static load
(check: 1/3) and strokes ≤ 0.07 m.  Rerun that script to reproduce or retune them.

Measured with the simulator on the default parameter set (reductions against passive:
heave / pitch / roll peaks on the bump; RMS heave on ISO-C):

* ``rmpc-nominal@ideal``: 32.5 / 19.0 / 1.3 %, 28.5 %; bump tyre unloading 1.214 (passive
  1.146), ISO-C RMS tyre load 0.302 of static (passive 0.266);
* ``rmpc@ideal``: 32.3 / 19.0 / 1.3 %, 35.4 %;
* ``rmpc`` through the EH actuators: 26.7 / 18.9 / 1.4 %, 32.8 %; unloading 1.238, RMS
  tyre load 0.305; every check of ``ehas check`` passes;
* worst closed-loop mode ζ = 0.124 (11.7 Hz, wheel hop), nominal error dynamics ζ = 0.685.

Road holding is what binds.  The previous defaults (T = 2.78 s, tuned without the random-
road limit and with the bump limit at 1.098 × passive for the nominal law with ideal
actuators) reached 32.9 / 32.0 / 20.0 % and 27.8 %, but unloaded the bump tyre to 1.285 ×
through the EH actuators and left ISO-C at 0.32; the first tuning (T = 2 s) reached 39.7 %
on roll with 11.6 % on heave.  Along this family of laws, roll and pitch isolation on the
bump trade directly against the tyre unloading (a larger q_φ of 0.2 gives 40 % on roll at
1.12 × passive and 0.34 on ISO-C), so under the check's limits the paper's pitch and roll
figures are out of reach; heave and ISO-C are met.

Body accelerations as outputs (ρ = 0: they feed through from the forces; the paper's eq. 7
output vector [z̈, θ̈, φ̈, deflections]) do better:
:meth:`FullCarDesign.body_accelerations` (tuned with the objective of the previous defaults,
without the random-road limit, on a linear model), measured with the simulator as
``rmpc-nominal@ideal``: 40.1 / 34.7 / 41.6 % on the bump, 25.2 % RMS heave on ISO-C, bump
tyre-load ratio 1.078 × passive, stroke 0.057 m, worst closed-loop ζ = 0.105.  It is not
the default because the FLS and robust terms (:func:`~ehas.design.fuzzy.build_robust_law`)
and the Lyapunov checks of ``ehas check`` are defined on error dynamics, which a ρ = 0
output does not have: ``RMPCController(..., robust=True)`` rejects it with a
:class:`~ehas.errors.DesignError`.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import casadi as ca
import numpy as np

from ehas.design.fullcar.force_loop import BODY_STATE, FORCE, force_block, force_law_function
from ehas.design.fuzzy import FuzzySettings, RobustRMPCLaw, build_robust_law
from ehas.design.lie import ControlAffineSystem, dynamic_extension
from ehas.design.rmpc import RMPCLaw, derive_rmpc
from ehas.errors import ParameterError
from ehas.models.params import SuspensionParams
from ehas.models.plant import Plant
from ehas.models.vehicle import (
    BODY_STATE_NAMES,
    BODY_STATE_SCALES,
    BODY_STATE_UNITS,
    N_BODY_STATES,
    FullCar,
)
from ehas.solvers.block import Block, CasadiBlock, Signal, connect, static_block
from ehas.solvers.modes import ModeReport, damping, loop_modes
from ehas.solvers.plant import CasadiPlant
from ehas.validation import in_range, integer_at_least, non_negative, positive

__all__ = [
    "DesignWarning",
    "OUTPUT_CHOICES",
    "DEFAULT_OUTPUTS",
    "FullCarDesign",
    "FullCarRMPC",
    "RMPCControllerProperties",
    "ModeReport",
    "fullcar_system",
    "rmpc_fullcar",
    "closed_loop_modes",
    "default_fuzzy_settings",
    "body_velocity_inputs",
    "lyapunov_weights",
    "RMPCController",
    "SpoolRMPCController",
]


class DesignWarning(UserWarning):
    """A design that works but is questionable: poorly damped or unstable modes."""


OUTPUT_CHOICES: tuple[str, ...] = (
    "z", "theta", "phi",
    "deflection_1", "deflection_2", "deflection_3", "deflection_4",
    "heave_acc", "pitch_acc", "roll_acc",
    "z_u1", "z_u2", "z_u3", "z_u4",
    "tyre_deflection_1", "tyre_deflection_2", "tyre_deflection_3", "tyre_deflection_4",
    "force_1", "force_2", "force_3", "force_4",
)
"""Outputs the full-car design accepts: body displacements [m, rad], suspension deflections
z_i − z_ui [m], body accelerations [m/s², rad/s²] (relative degree 0 at the force level),
wheel heights [m], tyre deflections z_ui − q_i [m] and the actuator forces U_i [N] (relative
degree 0 at the force level, 1 at the force-rate level, where weighting them penalises the
predicted force over the horizon as R does at the force level)."""

DEFAULT_OUTPUTS: tuple[str, ...] = OUTPUT_CHOICES[:7]
"""The default outputs of docs/theory/equations.md §4: z, θ, φ and the four deflections."""

# Result of benchmarks/tune_rmpc_defaults.py (ideal actuators, bump + ISO-C, seed car);
# see the module docstring.  Q entries in 1/(unit² s), R in 1/(N² s).  The optimum of the
# search (T 4.890 s, q_θ 0.2915, q_φ 0.00465, q_df 6.65e-5, q_dr 2.21e-7, R 5.35e-5),
# rounded: worst ζ 0.124 (wheel hop), bump tyre unloading 1.060 x passive, ISO-C RMS tyre
# load 0.302 of static (linear model).  A rerun after the linear model's tyre load was moved
# to the tick instant (it had been read half a plant step late, 0.03 of the static load off on
# ISO-C) finds objective 3.896 at T 4.95 s, q_θ 0.310, q_φ 0.0018, q_df 4.7e-5, q_dr 1.6e-7,
# R 5.6e-5 (32.5 / 19.9 / 0.5 %, 27.9 %); these defaults score 3.916 under the same model
# and meet the same constraints, so they were kept.
_TUNED_HORIZON = 4.89
_TUNED_Q = (1.0, 0.29, 0.0046, 6.6e-5, 6.6e-5, 2.2e-7, 2.2e-7)
_TUNED_R = 5.35e-5


@dataclass(frozen=True)
class FullCarDesign:
    """Choices of the full-car RMPC design (defaults: the tuned force-level design)."""

    level: Literal["force", "force-rate", "spool"] = "force"
    """``"force"``: inputs the actuator forces U [N] on the 14-state car.
    ``"force-rate"``: the same car dynamically extended
    (:func:`~ehas.design.lie.dynamic_extension`): the forces become states and the decision
    input is their rate U̇ [N/s], so every relative degree grows by one (the paper's design,
    :mod:`ehas.design.fullcar.rmpc_paper`).
    ``"spool"``: inputs the valve commands of the EH plant (22 states)."""

    outputs: tuple[str, ...] = DEFAULT_OUTPUTS
    """Tracked outputs, names from :data:`OUTPUT_CHOICES`; all are regulated to zero."""

    horizon: float = _TUNED_HORIZON
    """Prediction horizon T [s], > 0.  For ρ = 2, r = 0 the nominal error dynamics have
    ω_n = 1.826/T and ζ = 0.685."""

    control_order: int = 0
    """Control order r >= 0 (0: the input is constant over the horizon)."""

    output_weights: tuple[float, ...] | None = _TUNED_Q
    """Diagonal of Q, one entry >= 0 per output [1/(unit² s)]; None means all ones.  The
    default belongs to the default outputs; give your own with other outputs."""

    input_weight: float = _TUNED_R
    """R = input_weight · I, >= 0 [1/(N² s)] at the force level, [1/(A² s)] at the spool
    level.  R > 0 keeps part of the passive damping that the law would otherwise cancel."""

    road: Literal["unknown", "measured"] = "unknown"
    """``"unknown"``: the law is evaluated with p = 0 (the honest default: the road under the
    wheel is not measured).  ``"measured"``: the simulator's current road heights are used."""

    force_fraction: float = 0.8
    """Saturation of the force law at this fraction of A_p P_s, in (0, 1] (force level)."""

    min_damping: float = 0.1
    """Damping ratio below which a closed-loop or error-dynamics mode is reported (warned)."""

    def __post_init__(self) -> None:
        if self.level not in ("force", "force-rate", "spool"):
            raise ParameterError(f"FullCarDesign.level: got {self.level!r}; allowed: "
                                 "'force', 'force-rate', 'spool'")
        outs = tuple(self.outputs)
        if not outs:
            raise ParameterError("FullCarDesign.outputs: got an empty tuple; allowed: at least "
                                 "one name from OUTPUT_CHOICES")
        for name in outs:
            if name not in OUTPUT_CHOICES:
                raise ParameterError(f"FullCarDesign.outputs: got {name!r}; allowed: "
                                     f"{', '.join(OUTPUT_CHOICES)}")
        if len(set(outs)) != len(outs):
            raise ParameterError(f"FullCarDesign.outputs: got duplicates in {outs}; allowed: "
                                 "distinct names")
        object.__setattr__(self, "outputs", outs)
        positive("FullCarDesign", "horizon", self.horizon)
        integer_at_least("FullCarDesign", "control_order", self.control_order, 0)
        if self.output_weights is not None:
            w = tuple(self.output_weights)
            if len(w) != len(outs):
                raise ParameterError(
                    f"FullCarDesign.output_weights: got {len(w)} entries for {len(outs)} "
                    "outputs; allowed: one weight >= 0 per output (or None)")
            object.__setattr__(self, "output_weights", tuple(
                non_negative("FullCarDesign", f"output_weights[{i}]", v)
                for i, v in enumerate(w)))
        non_negative("FullCarDesign", "input_weight", self.input_weight)
        if self.road not in ("unknown", "measured"):
            raise ParameterError(f"FullCarDesign.road: got {self.road!r}; allowed: "
                                 "'unknown', 'measured'")
        in_range("FullCarDesign", "force_fraction", self.force_fraction, 0.0, 1.0,
                 low_open=True)
        in_range("FullCarDesign", "min_damping", self.min_damping, 0.0, 1.0)

    @classmethod
    def body_accelerations(cls, **changes: Any) -> FullCarDesign:
        """The tuned mixed-degree design: outputs z̈, θ̈, φ̈ (ρ = 0) and the deflections (ρ = 2).

        T = 9.3 ms, Q = diag(1, 0.555, 0.164, 1.49e4, 1.49e4, 4.05e4, 4.05e4) (the
        acceleration entries in s³/m² and s³/rad², the deflections in 1/(m² s)),
        R = 1.3e-6 · I; figures in the module docstring.  Nominal law only (see there).
        """
        base: dict[str, Any] = {
            "outputs": ("heave_acc", "pitch_acc", "roll_acc") + DEFAULT_OUTPUTS[3:],
            "horizon": 9.3e-3,
            "output_weights": (1.0, 0.555, 0.164, 1.49e4, 1.49e4, 4.05e4, 4.05e4),
            "input_weight": 1.3e-6}
        base.update(changes)
        return cls(**base)

    @classmethod
    def spool(cls, **changes: Any) -> FullCarDesign:
        """The spool-level design: default outputs with unit weights, R = 0, T = 0.2 s."""
        base: dict[str, Any] = {"level": "spool", "output_weights": None, "input_weight": 0.0,
                                "horizon": 0.2}
        base.update(changes)
        return cls(**base)


# --------------------------------------------------------------------------------------------
# Model
# --------------------------------------------------------------------------------------------


def _output_expressions(car: FullCar, xb: ca.SX, force: ca.SX, q: ca.SX,
                        names: Sequence[str]) -> ca.SX:
    acc = car.rhs(xb, force, q)[7:10]
    defl = car.deflections(xb)
    table: dict[str, ca.SX] = {"z": xb[0], "theta": xb[1], "phi": xb[2],
                               "heave_acc": acc[0], "pitch_acc": acc[1], "roll_acc": acc[2]}
    for i in range(4):
        table[f"deflection_{i + 1}"] = defl[i]
        table[f"z_u{i + 1}"] = xb[3 + i]
        table[f"tyre_deflection_{i + 1}"] = xb[3 + i] - q[i]
        table[f"force_{i + 1}"] = force[i]
    return ca.vertcat(*[table[n] for n in names])


def fullcar_system(params: SuspensionParams, outputs: Sequence[str] = DEFAULT_OUTPUTS,
                   level: Literal["force", "force-rate", "spool"] = "force", *,
                   small_angle: bool = True) -> ControlAffineSystem:
    """The full car as a control-affine system for the RMPC engine.

    Parameters
    ----------
    params : SuspensionParams
        Vehicle (and, for ``level="spool"``, hydraulic) parameters.
    outputs : sequence of str
        Names from :data:`OUTPUT_CHOICES`.
    level : {"force", "force-rate", "spool"}
        ``"force"``: x = the 14 body states, u = forces U [N].  ``"force-rate"``: the force
        level dynamically extended, x = [14 body states; U (4)], u = U̇ [N/s].  ``"spool"``:
        x = the 22 states of the EH plant, u = valve commands [A or normalised].
    small_angle : bool
        Small-angle corner kinematics (the linear design model) or exact ``sin``.

    Returns
    -------
    ControlAffineSystem
        With p = the road heights q [m] under the four wheels.
    """
    design = FullCarDesign(level=level, outputs=tuple(outputs), output_weights=None)
    if design.level == "force-rate":
        return dynamic_extension(fullcar_system(params, outputs, "force",
                                                small_angle=small_angle), name="force")
    if design.level == "force":
        car = FullCar(params.vehicle, small_angle=small_angle)
        x, u, q = car.x, car.u, car.q
        rhs = car.rhs(x, u, q)
        h = _output_expressions(car, x, u, q, design.outputs)
    else:
        plant = Plant(params, "eh", small_angle=small_angle)
        x, u, q = plant.x, plant.u, plant.q
        rhs = plant.rhs(x, u, q)
        h = _output_expressions(plant.car, x[:N_BODY_STATES], plant.force(x, u), q,
                                design.outputs)
    return ControlAffineSystem.from_dynamics(x, u, rhs, h, q)


# --------------------------------------------------------------------------------------------
# Closed-loop modes
# --------------------------------------------------------------------------------------------


_damping = damping


def car_plant(car: FullCar) -> CasadiPlant:
    """The force-input full car (14 states, forces in N, road heights in m) as a plant."""
    fun = ca.Function("full_car", [car.x, car.u, car.q], [car.rhs(car.x, car.u, car.q)],
                      ["x", "u", "q"], ["xdot"])
    return CasadiPlant("full-car/force", fun, BODY_STATE_NAMES, BODY_STATE_UNITS,
                       runaway_indices=tuple(range(7)), scales=BODY_STATE_SCALES)


def _as_controller(law: Block, n_x: int) -> Block:
    """A force law (body_state, road -> force) on a force-input plant of ``n_x`` states as
    a controller block (plant_state, road -> command)."""
    x_port = Signal("plant_state", n_x, "-")
    select = static_block("body_state_of_plant", [x_port], [BODY_STATE],
                          lambda x: x[:N_BODY_STATES])
    command = static_block("force_command", [FORCE], [Signal("command", 4, "N")],
                           lambda f: f)
    return connect([select, law, command], inputs=["plant_state", "road"],
                   outputs=["command"], name=law.name)


def closed_loop_modes(law: Block | RMPCLaw, plant_or_car: FullCar | Plant, *,
                      sample_time: float = 1e-3, threshold: float = 0.1,
                      warn: bool = True) -> ModeReport:
    r"""Eigenvalues of the linearised closed loop of a plant and a law, at rest.

    The analysis is :func:`ehas.solvers.modes.loop_modes` with the ``"zoh"`` method: the
    plant linearised at rest and held over Δt, the law by CasADi Jacobians at its initial
    state with zero road (:math:`u = K_x x + K_c c`, :math:`c^+ = F_x x + F_c c`).

    * Continuous: :math:`\dot x = (A + B K_x) x`, for laws without internal state.
    * Sampled: :math:`x^+ = (A_d + B_d K_x) x + B_d K_c c`, :math:`c^+ = F_x x + F_c c`;
      the eigenvalues :math:`z` are mapped back by :math:`\lambda = \log(z)/\Delta t`.

    Analyse an RMPC's nominal law (``RMPCController(...).rmpc.law``): with zero initial
    weights and robust gains the FLS and robust terms vanish at the origin, and their local
    linearisation there is not defined.

    Parameters
    ----------
    law : Block or RMPCLaw
        A controller block (``plant_state``, ``road`` -> ``command``, e.g. from
        :func:`~ehas.design.fullcar.force_loop.for_plant`), a force-law block
        (``body_state``, ``road`` -> ``force``) for a :class:`FullCar` or an ideal
        :class:`Plant`, or an :class:`~ehas.design.rmpc.RMPCLaw` over the plant's state
        (analysed unsaturated).
    plant_or_car : FullCar or Plant
    sample_time : float
        Controller period Δt [s], > 0.
    threshold : float
        ζ below which a mode is reported, in [0, 1].
    warn : bool
        Emit a :class:`DesignWarning` naming every poorly damped mode's frequency.

    Raises
    ------
    ParameterError
        Bad sizes, a force law given for an EH plant, or bad ``sample_time``/``threshold``.
    DesignError
        The linearised law is not finite at the origin.
    """
    dt = positive("", "sample_time", sample_time, unit="s")
    thr = in_range("", "threshold", threshold, 0.0, 1.0)
    if isinstance(plant_or_car, FullCar):
        plant: CasadiPlant | Plant = car_plant(plant_or_car)
        x0 = np.zeros(plant_or_car.n_states)
    elif isinstance(plant_or_car, Plant):
        plant, x0 = plant_or_car, plant_or_car.rest_state()
    else:
        raise ParameterError(f"plant_or_car: got {type(plant_or_car).__name__}; allowed: "
                             "FullCar or Plant")
    if isinstance(law, RMPCLaw):
        if law.n_x != plant.n_states:
            raise ParameterError(f"law: takes a state of size {law.n_x}, the plant has "
                                 f"{plant.n_states} states; allowed: equal sizes")
        law = law.block(dt, saturated=False)
    if not isinstance(law, Block):
        raise ParameterError(f"law: got {type(law).__name__}; allowed: a Block (a force law's "
                             ".block(), for_plant(...)) or an RMPCLaw")
    if "force" in law.output_names and "body_state" in law.input_names:
        if plant.n_states != N_BODY_STATES:
            raise ParameterError(
                f"law: {law.name!r} is a force law (14 body states in, forces out), the plant "
                f"has {plant.n_states} states; allowed: a force-input plant (a force law on "
                "an EH plant: wrap it with ehas.design.fullcar.force_loop.for_plant)")
        law = _as_controller(law, plant.n_states)
    report = loop_modes(plant, law, sample_time=dt, method="zoh", threshold=thr, x0=x0)
    if warn:
        bad = report.poorly_damped()
        if bad:
            listing = ", ".join(f"{f:.3g} Hz (zeta = {z:.3g})" for f, z in bad[:8])
            more = f" and {len(bad) - 8} more" if len(bad) > 8 else ""
            warnings.warn(f"closed loop has modes with damping ratio below {thr:g}: "
                          f"{listing}{more}", DesignWarning, stacklevel=2)
    return report


# --------------------------------------------------------------------------------------------
# Design
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class FullCarRMPC:
    """A derived full-car law with its design report."""

    design: FullCarDesign
    """The choices it was built from."""
    system: ControlAffineSystem = field(repr=False)
    """The design model."""
    law: RMPCLaw = field(repr=False)
    """The closed-form law (x, w, p) -> u (saturated at ``force_limit`` at force level)."""
    relative_degrees: tuple[int, ...]
    """ρ_i of the outputs."""
    error_roots: tuple[np.ndarray, ...] = field(repr=False)
    """Roots of each output's nominal error dynamics [1/s]."""
    error_damping: float
    """Smallest ζ of the nominal error dynamics (negative: unstable)."""
    modes: ModeReport | None = field(repr=False)
    """Closed-loop modes with the design plant (FullCar or the EH plant), or None."""
    force_limit: float | None
    """Saturation |U_i| <= force_limit [N] of a force-level law; None at spool level."""
    derivation_time: float
    """Wall time of the symbolic derivation and Function construction [s]."""
    sample_time: float
    """Controller period used for the sampled mode analysis [s]."""

    @property
    def n_operations(self) -> int:
        """Instruction count of the law."""
        return self.law.n_operations

    @property
    def gains(self) -> tuple[np.ndarray, ...]:
        """Chen gain rows K_i of the outputs."""
        return self.law.gains


def rmpc_fullcar(params: SuspensionParams, design: FullCarDesign | None = None, *,
                 sample_time: float = 1e-3, check_modes: bool = True) -> FullCarRMPC:
    """Derive the full-car RMPC law and report its error and closed-loop dynamics.

    Parameters
    ----------
    params : SuspensionParams
    design : FullCarDesign, optional
        Default: the tuned force-level design (see the module docstring).
    sample_time : float
        Controller period [s] for the sampled mode analysis.
    check_modes : bool
        Compute :func:`closed_loop_modes` with the design plant (warns on poorly damped
        modes).

    Returns
    -------
    FullCarRMPC

    Warns
    -----
    DesignWarning
        If the nominal error dynamics of (ρ, r) have ζ below ``design.min_damping`` or are
        unstable, or if a closed-loop mode has ζ below it.

    Raises
    ------
    ParameterError, DesignError
        From the design and the engine (e.g. a singular Hessian with R = 0 and G rank
        deficient).
    """
    design = FullCarDesign() if design is None else design
    if not isinstance(design, FullCarDesign):
        raise ParameterError(f"design: got {type(design).__name__}; allowed: FullCarDesign")
    if design.level == "force-rate":
        raise ParameterError("design.level: got 'force-rate'; allowed here: 'force', 'spool' "
                             "(derive a force-rate design with "
                             "ehas.design.fullcar.rmpc_paper.rmpc_paper)")
    if not isinstance(params, SuspensionParams):
        raise ParameterError(f"params: got {type(params).__name__}; allowed: SuspensionParams")
    dt = positive("", "sample_time", sample_time, unit="s")
    t0 = time.perf_counter()
    system = fullcar_system(params, design.outputs, design.level)
    m = system.n_outputs
    q_w = np.ones(m) if design.output_weights is None else np.asarray(design.output_weights)
    limit = None
    u_limits = None
    if design.level == "force":
        limit = design.force_fraction * params.hydraulics.max_force
        u_limits = (-limit, limit)
    law = derive_rmpc(system, design.horizon, design.control_order, Q=q_w,
                      R=design.input_weight, u_limits=u_limits)
    elapsed = time.perf_counter() - t0
    roots = law.error_roots
    zetas = [float(np.min(_damping(r_)[1])) for r_ in roots if r_.size]
    err_zeta = min(zetas) if zetas else 1.0
    if err_zeta < design.min_damping or not law.hurwitz:
        worst = int(np.argmin(zetas))
        what = "unstable" if not law.hurwitz else "poorly damped"
        warnings.warn(
            f"nominal error dynamics of output {design.outputs[worst]!r} (rho = "
            f"{law.relative_degrees[worst]}, r = {design.control_order}) are {what}: "
            f"zeta = {err_zeta:.3g}, below {design.min_damping:g}; roots "
            f"{np.array2string(roots[worst], precision=3)} 1/s", DesignWarning, stacklevel=2)
    modes = None
    if check_modes:
        target: FullCar | Plant = (FullCar(params.vehicle) if design.level == "force"
                                   else Plant(params, "eh"))
        modes = closed_loop_modes(law, target, sample_time=dt, threshold=design.min_damping,
                                  warn=False)
        bad = modes.poorly_damped()
        if bad:
            listing = ", ".join(f"{f:.3g} Hz (zeta = {z:.3g})" for f, z in bad[:8])
            warnings.warn(f"full-car RMPC ({design.level} level, outputs "
                          f"{', '.join(design.outputs)}): closed-loop modes with damping ratio "
                          f"below {design.min_damping:g}: {listing}", DesignWarning,
                          stacklevel=2)
    return FullCarRMPC(design=design, system=system, law=law,
                       relative_degrees=law.relative_degrees, error_roots=roots,
                       error_damping=err_zeta, modes=modes, force_limit=limit,
                       derivation_time=elapsed, sample_time=dt)


# --------------------------------------------------------------------------------------------
# Controllers
# --------------------------------------------------------------------------------------------


def lyapunov_weights(design: FullCarRMPC) -> list[np.ndarray]:
    r"""Right-hand sides :math:`Q_{0,i} = Q_i I` of the channels' Lyapunov equations.

    The Lyapunov weight of output i follows its design weight :math:`Q_i` (floored at
    1e-12 · max Q, so that it stays positive definite).  Then
    :math:`\varphi_i = B^TP_i\hat e_i` scales with :math:`Q_i`, and channels that the law
    hardly weights (the deflections, :math:`Q_i \sim 10^{-7}` to :math:`10^{-5}`) hardly
    drive the adaptation: the FLS and robust terms act where the nominal law acts.
    """
    q = np.asarray(design.law.Q, dtype=float).diagonal()
    q = np.maximum(q, 1e-12 * float(np.max(q)))
    return [float(qi) * np.eye(rho) for qi, rho in zip(q, design.relative_degrees,
                                                      strict=True)]


def body_velocity_inputs(x: ca.SX, p: ca.SX) -> ca.SX:
    """FLS inputs of the default robust law: the body velocities [ż, θ̇, φ̇] (m/s, rad/s)."""
    return x[7:10]


def default_fuzzy_settings() -> FuzzySettings:
    """FLS, adaptation and robust-term settings of the default robust law.

    * Inputs: the body velocities ż, θ̇, φ̇ (:func:`body_velocity_inputs`), the states that
      a mass error acts through most directly; two sets per input, so 2³ = 8 rules per output
      channel (7 channels: 56 weights, plus 7 robust gains: 63 law states).
    * Ranges ±0.3 m/s, ±0.3 rad/s, ±0.6 rad/s: about twice the passive peaks on the bump.
    * Gains: Γ = 0.5, M = 20, γ_α = 2, ᾱ = 10, η = 0.02, σ_α = 0.1 1/s, with the Lyapunov
      weights of :func:`lyapunov_weights`.  Measured with the default design on the
      ``alleyne-hedrick`` set (ISO-C, 8 s, plant perturbed, law and force loop nominal):
      +30 % sprung mass with ideal actuators, the Q-weighted tracking error falls by 66 %
      against the nominal law; +30 % mass and γ × 0.8 through the EH actuators, by 42 %.
      Larger gains cut it further but cost road holding on the bump, because the unmeasured
      road acts as a residual that the terms then chase: Γ = 2, γ_α = 20 give 75 % and 54 %
      but a bump tyre unloading of 1.272 through the EH actuators (1.238 with these gains,
      1.232 for the nominal law, 1.26 the limit of ``ehas check``).
    """
    return FuzzySettings(input_ranges=((-0.3, 0.3), (-0.3, 0.3), (-0.6, 0.6)), n_sets=2,
                         weight_gain=0.5, weight_bound=20.0, alpha_gain=2.0,
                         alpha_bound=10.0, eta=0.02, alpha_sigma=0.1)


class RMPCControllerProperties:
    """What every full-car RMPC controller reads from its design: ``self.rmpc`` (a
    :class:`FullCarRMPC`) and ``self.force_law()``."""

    rmpc: FullCarRMPC
    force_law: Callable[[], ca.Function]

    @property
    def force_limit(self) -> float:
        """Saturation |U_i| <= force_limit [N] of the commanded forces (of the integrated
        forces in a force-rate design)."""
        return float(self.rmpc.force_limit)  # type: ignore[arg-type]

    @property
    def modes(self) -> ModeReport | None:
        """Closed-loop modes of the nominal law with the ideal-force car."""
        return self.rmpc.modes

    @property
    def n_operations(self) -> int:
        """Instruction count of :meth:`force_law`."""
        return int(self.force_law().n_instructions())


class RMPCController(RMPCControllerProperties):
    """The full-car RMPC as a :class:`~ehas.design.fullcar.force_loop.ForceController`.

    Parameters
    ----------
    params : SuspensionParams
    robust : bool
        True: ``"rmpc"``, the composite law U = U_m + U_1 + U_2 with the FLS and robust terms
        (their adaptive states are the law state).  False: ``"rmpc-nominal"``, U_m alone.
    sample_time : float
        Controller period [s]; also the step of the adaptive update.
    design : FullCarDesign, optional
        Force-level design (default: the tuned one).
    fuzzy : FuzzySettings, optional
        Default :func:`default_fuzzy_settings`.
    fls_inputs : callable (x, p) -> casadi.SX, optional
        FLS inputs; default :func:`body_velocity_inputs` (must match ``fuzzy``).
    check_modes : bool
        Run :func:`closed_loop_modes` on the design (warns on poorly damped modes).
    """

    def __init__(self, params: SuspensionParams, *, robust: bool, sample_time: float = 1e-3,
                 design: FullCarDesign | None = None, fuzzy: FuzzySettings | None = None,
                 fls_inputs: Callable[[ca.SX, ca.SX], ca.SX] | None = None,
                 check_modes: bool = True) -> None:
        if not isinstance(robust, bool):
            raise ParameterError(f"robust: got {robust!r}; allowed: True or False")
        design = FullCarDesign() if design is None else design
        if not isinstance(design, FullCarDesign) or design.level != "force":
            raise ParameterError(
                f"design: got {getattr(design, 'level', type(design).__name__)!r}; allowed: a "
                "force-level FullCarDesign (use SpoolRMPCController for the spool level)")
        self.params = params
        self.robust = robust
        self.sample_time = positive("", "sample_time", sample_time, unit="s")
        self.name = "rmpc" if robust else "rmpc-nominal"
        self.rmpc = rmpc_fullcar(params, design, sample_time=self.sample_time,
                                 check_modes=check_modes)
        self.design = design
        self.fuzzy: FuzzySettings | None = None
        self.robust_law: RobustRMPCLaw | None = None
        if robust:
            self.fuzzy = default_fuzzy_settings() if fuzzy is None else fuzzy
            self.robust_law = build_robust_law(
                self.rmpc.law, self.fuzzy,
                fls_inputs=body_velocity_inputs if fls_inputs is None else fls_inputs,
                dt=self.sample_time, Q0=lyapunov_weights(self.rmpc))
        self._cache: ca.Function | None = None

    def initial_law_state(self) -> np.ndarray:
        """Zero weights and α̂(0) for ``rmpc``; empty for ``rmpc-nominal``."""
        if self.robust_law is None:
            return np.zeros(0)
        return np.array(self.robust_law.initial_state, dtype=float)

    def force_law(self) -> ca.Function:
        """``(law_state, body_state (14), road (4)) -> (law_state_next, force (4))``."""
        if self._cache is not None:
            return self._cache
        law = self.rmpc.law
        w = ca.SX.zeros(law.n_w)
        robust = self.robust_law

        def body(c: ca.SX, xb: ca.SX, q: ca.SX) -> tuple[ca.SX, ca.SX]:
            p = q if self.design.road == "measured" else ca.SX.zeros(4)
            if robust is None:
                return c, law.law(xb, w, p)
            return robust.step(c, xb, w, p)

        n_state = 0 if robust is None else robust.n_adaptive_states
        self._cache = force_law_function(f"force_{self.name.replace('-', '_')}", n_state, body,
                                         {"cse": True})
        return self._cache

    def block(self) -> CasadiBlock:
        """The force law as a block: ``body_state``, ``road`` -> ``force`` [N]; its state
        is the adaptive state (empty for ``rmpc-nominal``)."""
        return force_block(self)


class SpoolRMPCController:
    """The spool-level full-car RMPC on the EH plant: valve commands from the 22 states.

    A :class:`~ehas.solvers.protocol.ControllerDesign` whose :meth:`block` is a controller
    block (no force loop; simulate it directly on ``Plant(params, "eh")``).  The command is
    saturated by the valve model itself.

    Parameters
    ----------
    params : SuspensionParams
    design : FullCarDesign, optional
        Default :meth:`FullCarDesign.spool`.
    sample_time : float
        Controller period [s].
    """

    def __init__(self, params: SuspensionParams, design: FullCarDesign | None = None, *,
                 sample_time: float = 1e-3) -> None:
        design = FullCarDesign.spool() if design is None else design
        if not isinstance(design, FullCarDesign) or design.level != "spool":
            raise ParameterError("design: allowed: a spool-level FullCarDesign "
                                 "(FullCarDesign.spool())")
        self.params = params
        self.design = design
        self.sample_time = positive("", "sample_time", sample_time, unit="s")
        self.name = "rmpc-spool"
        self.rmpc = rmpc_fullcar(params, design, sample_time=self.sample_time)
        self._cache: ca.Function | None = None

    def initial_law_state(self) -> np.ndarray:
        return np.zeros(0)

    def block(self) -> CasadiBlock:
        """The controller block: ``plant_state`` (22), ``road`` (4) [m] -> ``command`` (4)."""
        return CasadiBlock(self.casadi_law(),
                           [Signal("plant_state", self.rmpc.law.n_x, "-"), Signal("road", 4, "m")],
                           [Signal("command", 4, "A")], self.sample_time, name=self.name)

    def casadi_law(self) -> ca.Function:
        """``(law_state (0), plant_state (22), road (4)) -> (law_state_next, command (4))``."""
        if self._cache is not None:
            return self._cache
        law = self.rmpc.law
        x = ca.SX.sym("plant_state", law.n_x)
        q = ca.SX.sym("road", 4)
        c = ca.SX.sym("law_state", 0)
        p = q if self.design.road == "measured" else ca.SX.zeros(4)
        u = law.law(x, ca.SX.zeros(law.n_w), p)
        self._cache = ca.Function("law_rmpc_spool", [c, x, q], [c, u],
                                  ["law_state", "plant_state", "road"],
                                  ["law_state_next", "command"], {"cse": True})
        return self._cache
