"""The design checks behind ``ehas check``: every check of the full-car RMPC, PASS/FAIL with
its figure.

A check configuration is read by :func:`ehas.config.load_config`
(``docs/reference/configuration.md``): the parameter tables (``preset``, ``[vehicle]``,
``[hydraulics]``, or the same inside ``[params]``), an optional ``[study]`` table (the
fields of :class:`~ehas.config.StudyConfig`), an optional ``[check]`` table (the fields of
:class:`~ehas.config.CheckSettings`, and ``controller``) and a ``[design]`` table::

    [design]
    horizon = 0.2            # T [s], in (0, 100]
    control_order = 0        # r, in [0, 5]
    outputs = "default"      # "default" | "deflections" | "body" | a list of names
    robust = true            # the FLS and robust terms (rmpc) or not (rmpc-nominal)
    output_weights = [...]   # optional diagonal of Q (default: the tuned one for
                             # "default", ones otherwise)
    input_weight = 1e-9      # optional R
    relative_degrees = 2     # optional: the degree(s) the design assumes

Output choices: ``"default"`` = z, θ, φ and the four deflections (docs/theory/equations.md §4);
``"deflections"`` = the four deflections; ``"body"`` = z, θ, φ; or any list of names of
:data:`~ehas.design.fullcar.rmpc.OUTPUT_CHOICES`.

The design is derived once per process (:mod:`ehas.design_cache`): the design checks,
the EH mode analysis, the constraint runs and the export all use that one derivation.

A controller other than the RMPC design (``run_checks(controller=...)``, ``ehas check
--controller``, ``[check] controller``: a registered name, a ``module:callable`` reference,
a builder or a block) gets the checks that apply to any controller: ``controller``,
``internal_dynamics.eh``, the ``constraints.*`` rows and, for a force law or a QP-MPC,
``codegen``.

The checks (names as printed):

``derivation``
    the law derives (a singular design is reported here and ends the run);
``relative_degrees``
    the computed degrees equal the assumed ones (2 for every displacement-type output at
    the force level, 0 for accelerations, or those of ``relative_degrees``);
``decoupling.rank``, ``decoupling.condition``
    rank and condition number of G(x) over the sampled operating region;
``hurwitz``
    the nominal error dynamics of the designed (ρ, r) are Hurwitz;
``internal_dynamics``
    every eigenvalue of the linearised closed loop of the design model (ideal-force car and
    law, continuous and sampled) has ζ ≥ 0.1; the worst mode is named;
``internal_dynamics.eh``
    the same for the complete sampled loop: EH plant, force loop and law;
``integrator.rk4``
    the simulator's RK4 step ``[study] plant_dt`` is inside RK4's stability region for
    every decaying mode of the EH plant linearised at rest; the figure is
    ``max stable plant_dt / plant_dt`` (PASS: >= 1) and the row names the mode's state and
    the parameter that sets it (:mod:`ehas.budget`);
``lyapunov.constants``, ``lyapunov.trajectory.nominal``, ``lyapunov.trajectory.perturbed``
    c_1, c_2 and the ultimate bound, and V(t) against its bound along runs on the nominal
    car and on the vertices of the parameter box (:mod:`ehas.design.lyapunov`); a
    trajectory row's figure is the informative margin, min (bound − V)/bound over
    t ≥ ln 2 / c_1 (PASS: ≥ 0; the perturbed row gives the vertex of the smallest);
``sampled_data``
    the law sampled at the controller rate on the car: spectral radius < 1 and a discrete
    Lyapunov function;
``lmi.robust_margin``
    the largest scale s of the parameter box with an affine parameter-dependent Lyapunov
    function (:func:`~ehas.design.lyapunov.parameter_dependent_lyapunov`), tested again at
    random points inside the box with the model's own closed-loop matrix (PASS: s ≥ 1 and
    the interior test holds).  It replaces the common quadratic Lyapunov function first
    specified for this check; that one proves stability even for parameters that vary
    arbitrarily fast, which mass, springs, dampers and actuator gain do not, and it is too
    conservative to be the criterion: the passive car itself has one only up to s ≈ 1.03
    (a parameter-dependent one beyond s = 2), the default design up to s ≈ 0.5 though
    every vertex is stable.  Its scale is printed in the detail;
``constraints.<scenario>.<quantity>``
    stroke ≤ 0.08 m, road holding, force ≤ A_p P_s and pressure margin > 0 on the bump
    and ISO-C runs with the EH actuators (:func:`ehas.studies.run_one`).  Road holding: on
    the bump the largest tyre unloading at most 1.1 × the passive car's, on ISO-C
    RMS(F_dyn)/F_static ≤ 1/3 at every wheel (see :attr:`CheckSettings.tyre_rms_limit`).
    Each detail also gives the figure of the same actuators commanded zero force: where
    that run breaks a limit too, the actuators and not the law are the cause;
``fault.<fault>``
    the checked controller through the EH actuators on a 3 s bump run under each single
    fault of ``[faults] check`` (:data:`~ehas.faults.DEFAULT_CHECK_FAULTS`; the row is named
    by the fault, e.g. ``fault.stuck-spool:fl@0.4``): PASS when the run neither diverges nor
    runs away, the largest stroke stays within 0.08 m, and the car has come to rest at the
    end (the RMS body accelerations over the last 0.5 s within 20 % of their RMS over the
    run, above twice their level before the bump: the response to sensor noise alone) or is
    coming to rest (at most 0.9 of their RMS over the 0.5 s before): a sustained or growing
    oscillation fails.
    The detail gives the degradation against the fault-free run.  A fault that does not
    apply to the controller (``qp-fail`` without a QP) has no row (:func:`fault_checks`);
``codegen``
    the force law exported to C, compiled and compared with Python on random states
    (PASS within 1e-12 relative); a hook the caller may replace.  For a QP-MPC
    (``--controller qp-mpc``): its DAQP route exported to C, compiled and run beside the
    Python route on its closed-loop MPC inputs (:func:`mpc_codegen_check`; PASS: first
    move within 1e-6 N, the same active sets and fallbacks).

Parameter box (docs/theory/equations.md §6): sprung mass ±30 %, hydraulic gain ±20 % (at the force
level, the gain from commanded to delivered force: the plant's input matrix is scaled),
spring stiffness and damping ±20 % (all corners together).  The closed-loop matrix is
multi-affine in (1/m, k, c, gain), so the vertices cover the box (see
:func:`~ehas.design.lyapunov.robust_lmi_margin`).

Road: the default design does not measure the road (``road = "unknown"``), so the analysis
uses the *road-blind* law u(x, w, 0) while the plant sees the road q; the residual includes
the road's effect on the wheels over the region's road range.
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from ehas import budget
from ehas.config import (
    OUTPUT_SETS,
    CheckSettings,
    Configuration,
    StudyConfig,
    design_from_table,
    load_config,
)
from ehas.design import codegen as cg
from ehas.design import lyapunov as lyap
from ehas.design.fullcar.baselines import Passive
from ehas.design.fullcar.force_fopid import default_force_fopid
from ehas.design.fullcar.force_loop import (
    ForceController,
    ForceFeedback,
    PIForceLoop,
    for_plant,
    force_block,
    force_law_function,
)
from ehas.design.fullcar.mpc import QPMPCController
from ehas.design.fullcar.rmpc import (
    FullCarDesign,
    FullCarRMPC,
    RMPCController,
    closed_loop_modes,
)
from ehas.design.fullcar.rmpc_paper import default_design
from ehas.design.fuzzy import RobustRMPCLaw
from ehas.design.lie import extended_dynamics
from ehas.design.lyapunov import CheckResult
from ehas.design.rmpc import RMPCLaw, chen_gains, error_dynamics_roots
from ehas.design_cache import rmpc_controller
from ehas.errors import CodegenError, DesignError, ParameterError, SimulationError
from ehas.faults import CORNER_NAMES, FaultSpec
from ehas.limits import constraint_results
from ehas.metrics import percent_change
from ehas.models.params import SuspensionParams
from ehas.models.plant import Plant
from ehas.models.vehicle import FullCar
from ehas.progress import Progress
from ehas.solvers.block import Block, CasadiBlock
from ehas.studies import (
    MPC_SEQUENCE_SCALE,
    ControllerSpec,
    FaultCase,
    RunOutcome,
    build_controller,
    mpc_sequence,
    resolve_controller,
    run_fault_case,
    run_one,
)

__all__ = [
    "CheckResult",
    "CheckSettings",
    "CheckConfig",
    "DesignModel",
    "CodegenHook",
    "OUTPUT_SETS",
    "load_check_config",
    "design_from_table",
    "build_design",
    "car_plant",
    "road_blind",
    "robust_margin_check",
    "constraint_results",
    "default_codegen_check",
    "mpc_codegen_check",
    "fault_checks",
    "fault_check_row",
    "monitor_text",
    "rest_ratio",
    "FAULT_CHECK_SCENARIO",
    "FAULT_CHECK_DURATION",
    "SETTLE_WINDOW",
    "SETTLE_LIMIT",
    "DECAY_LIMIT",
    "QUIET_WINDOW",
    "decay_ratio",
    "run_checks",
    "format_table",
    "to_json",
]

_RANGES_KEYS = ("mass", "hydraulic_gain", "spring", "damper")


CheckConfig = Configuration
"""What :func:`run_checks` checks: study settings, the design and the ``[check]`` table
(:class:`ehas.config.Configuration`; ``CheckConfig`` is kept as its name here)."""


def load_check_config(path: str | Path | None) -> CheckConfig:
    """Read a check configuration (:func:`ehas.config.load_config`); None gives the
    default design.

    Raises
    ------
    ParameterError
        Unreadable file, invalid TOML, unknown keys or bad values (each naming the key).
    """
    return load_config(path)


# --------------------------------------------------------------------------------------------
# Design model pieces
# --------------------------------------------------------------------------------------------


def car_plant(params: SuspensionParams, factors: Mapping[str, float] | None = None
              ) -> ca.Function:
    """The ideal-force car ``plant(x (14), U (4), q (4)) -> xdot`` with parameter factors.

    Parameters
    ----------
    params : SuspensionParams
    factors : mapping, optional
        Multiplicative factors ``mass`` (sprung mass), ``hydraulic_gain`` (delivered over
        commanded force), ``spring`` and ``damper`` (all corners); missing ones are 1.
    """
    f = {k: 1.0 for k in _RANGES_KEYS}
    for k, v in (factors or {}).items():
        if k not in f:
            raise ParameterError(f"factors: unknown key {k!r}; allowed: {list(_RANGES_KEYS)}")
        if not (math.isfinite(v) and v > 0):
            raise ParameterError(f"factors[{k!r}]: got {v!r}; allowed: a number > 0")
        f[k] = float(v)
    v = params.vehicle
    veh = dataclasses.replace(
        v, sprung_mass=v.sprung_mass * f["mass"],
        spring_stiffness=tuple(k * f["spring"] for k in v.spring_stiffness),
        damping=tuple(c * f["damper"] for c in v.damping))
    car = FullCar(veh)
    return ca.Function("car_plant", [car.x, car.u, car.q],
                       [car.rhs(car.x, f["hydraulic_gain"] * car.u, car.q)],
                       ["x", "U", "q"], ["xdot"])


def _blind(fun: ca.Function, p_index: int) -> ca.Function:
    """The same function with its input ``p_index`` (the road) replaced by zeros."""
    args = [ca.SX.sym(fun.name_in(i), fun.sparsity_in(i)) for i in range(fun.n_in())]
    call = list(args)
    call[p_index] = ca.DM.zeros(fun.sparsity_in(p_index).shape)
    return ca.Function(fun.name(), args, fun.call(call), fun.name_in(), fun.name_out())


def road_blind(law: RMPCLaw | RobustRMPCLaw) -> RMPCLaw | RobustRMPCLaw:
    """The law as it runs with ``road = "unknown"``: every function evaluated at p = 0.

    The result keeps the signature (the p input is ignored), so plant and law can share
    one p: the plant sees the road, the law does not.
    """
    if isinstance(law, RobustRMPCLaw):
        nominal = road_blind(law.nominal)
        return dataclasses.replace(
            law, nominal=nominal, step=_blind(law.step, 3), phi=_blind(law.phi, 2),
            basis=None if law.basis is None else _blind(law.basis, 1))
    return dataclasses.replace(
        law, law=_blind(law.law, 2), law_unsaturated=_blind(law.law_unsaturated, 2),
        error_states=_blind(law.error_states, 2), decoupling=_blind(law.decoupling, 1),
        pseudo_inverse=_blind(law.pseudo_inverse, 1))


@dataclass(frozen=True)
class NominalForceLaw:
    """The nominal law U_m of a derived full-car RMPC as a force controller.

    It is built from the design already derived (no second derivation): ``rmpc`` is the
    robust controller's own :class:`~ehas.design.fullcar.rmpc.FullCarRMPC`, whose law is
    the nominal one.  The law reads the road only when the design says it is measured.
    """

    rmpc: FullCarRMPC
    """The derived design."""
    sample_time: float
    """Controller period [s]."""
    name: str = "rmpc-nominal"
    """Name of the controller."""

    def initial_law_state(self) -> np.ndarray:
        """Empty: the nominal law is memoryless."""
        return np.zeros(0)

    def force_law(self) -> ca.Function:
        """``(law_state (0), body_state (14), road (4)) -> (law_state_next, force (4))``."""
        law = self.rmpc.law
        w = ca.DM.zeros(law.n_w)
        measured = self.rmpc.design.road == "measured"

        def body(c: ca.SX, xb: ca.SX, q: ca.SX) -> tuple[ca.SX, ca.SX]:
            return c, law.law(xb, w, q if measured else ca.SX.zeros(4))

        return force_law_function("force_rmpc_nominal", 0, body, {"cse": True})

    def block(self) -> CasadiBlock:
        """The force law as a block: ``body_state``, ``road`` -> ``force`` [N]."""
        return force_block(self)


@dataclass(frozen=True, eq=False)
class DesignModel:
    """The derived design and what the checks need of it."""

    fullcar: FullCarRMPC
    """The derived law with its design report (modes, degrees)."""
    controller: RMPCController
    """The controller (force law, FLS states) that the runs and the export use."""
    law: RMPCLaw | RobustRMPCLaw = field(repr=False)
    """The law analysed: the robust or nominal law, road-blind if the road is unknown."""
    region: tuple[np.ndarray, np.ndarray] = field(repr=False)
    """Operating box over [x; q] (x: the law's state, [body state; U] for a force-rate
    design)."""
    extended: bool = False
    """The design is force-rate (:func:`~ehas.design.lie.dynamic_extension`): the law runs on
    the car extended by its held forces, :meth:`plant`."""

    @property
    def nominal(self) -> Any:
        """The nominal force controller of the same design."""
        if not self.controller.robust:
            return self.controller
        if self.extended:
            return self.controller.nominal()
        return NominalForceLaw(self.fullcar, self.controller.sample_time)

    def plant(self, params: SuspensionParams,
              factors: Mapping[str, float] | None = None) -> ca.Function:
        """The design plant of the law's checks: :func:`car_plant`, extended by the held
        forces (``(x_e, U̇, q) -> ẋ_e``) for a force-rate design."""
        car = car_plant(params, factors)
        return extended_dynamics(car) if self.extended else car


def build_design(config: CheckConfig, settings: CheckSettings) -> DesignModel:
    """The design of ``config``, derived once per process (:mod:`ehas.design_cache`);
    raises what the derivation raises."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the checks below report every warned mode
        ctrl = rmpc_controller(config.params, robust=config.robust,
                               sample_time=config.study.control_dt, design=config.design)
    law: RMPCLaw | RobustRMPCLaw
    if config.robust and ctrl.robust_law is not None:
        law = ctrl.robust_law
    else:
        law = ctrl.rmpc.law
    if config.design.road == "unknown":
        law = road_blind(law)
    half = np.asarray(settings.region_half_widths, dtype=float)
    extended = config.design.level == "force-rate"
    if extended:  # [x (14); U (4); q (4)]
        half = np.concatenate([half[:14], np.full(4, settings.force_half_width), half[14:]])
    return DesignModel(ctrl.rmpc, ctrl, law, (-half, half), extended)


# --------------------------------------------------------------------------------------------
# Individual checks
# --------------------------------------------------------------------------------------------


def _expected_degree(name: str, level: str = "force") -> int:
    """ρ of an output at the force level (accelerations and forces feed through, the rest
    has ρ = 2); the force-rate level adds one."""
    base = 0 if name.endswith("_acc") or name.startswith("force_") else 2
    return base + (1 if level == "force-rate" else 0)


def _degrees_check(config: CheckConfig, dm: DesignModel) -> CheckResult:
    outs = config.design.outputs
    got = tuple(dm.fullcar.relative_degrees)
    want = config.declared_degrees or tuple(_expected_degree(n, config.design.level)
                                            for n in outs)
    bad = [f"{n}: {g} (designed {w})" for n, g, w in zip(outs, got, want, strict=True) if g != w]
    detail = "all as designed" if not bad else "; ".join(bad)
    return CheckResult("relative_degrees", got == want, ",".join(map(str, got)),
                       "= " + ",".join(map(str, want)), detail)


def _decoupling_checks(dm: DesignModel, settings: CheckSettings) -> list[CheckResult]:
    law = dm.fullcar.law
    lo, hi = dm.region
    rng = np.random.default_rng(settings.seed)
    n = settings.n_samples
    pts = lo + (hi - lo) * rng.random((n, lo.size))
    G = np.asarray(law.decoupling.map(n)(pts[:, :law.n_x].T, pts[:, law.n_x:].T), dtype=float)
    m, nu = law.n_outputs, law.n_u
    blocks = G.reshape(m, n, nu)  # column blocks: sample k is G[:, k*nu:(k+1)*nu]
    full = min(m, nu)
    worst_rank, worst_cond = full, 1.0
    for k in range(n):
        sv = np.linalg.svd(blocks[:, k, :], compute_uv=False)
        # numpy's default rank tolerance: sv_max * max(m, n) * eps
        rank = int(np.sum(sv > sv[0] * max(m, nu) * np.finfo(float).eps)) if sv[0] > 0 else 0
        cond = float(sv[0] / sv[full - 1]) if sv[full - 1] > 0 else math.inf
        worst_rank, worst_cond = min(worst_rank, rank), max(worst_cond, cond)
    return [
        CheckResult("decoupling.rank", worst_rank == full, float(worst_rank), f"= {full}",
                    f"smallest rank of G ({m}x{nu}) over {n} sampled states"),
        CheckResult("decoupling.condition", worst_cond <= settings.cond_limit, worst_cond,
                    f"<= {settings.cond_limit:g}",
                    f"largest condition number of G over {n} sampled states"),
    ]


def _hurwitz_check(config: CheckConfig, dm: DesignModel) -> CheckResult:
    res = lyap.hurwitz_check(dm.fullcar.law)
    if config.declared_degrees is None:
        return res
    r, T = config.design.control_order, config.design.horizon
    worst, ok = -math.inf, True
    for rho in sorted(set(config.declared_degrees)):
        if rho == 0:
            continue
        roots, hurwitz = error_dynamics_roots(chen_gains(rho, r, T))
        ok = ok and hurwitz
        worst = max(worst, float(np.max(roots.real)))
    detail = (f"designed (rho, r) = ({','.join(map(str, config.declared_degrees))}, {r}), "
              f"T = {T:g} s: largest real part {worst:.4g} 1/s; derived law: {res.detail}")
    return CheckResult("hurwitz", bool(ok and res.passed), max(worst, float(res.figure)),
                       "< 0 [1/s]", detail)


def _modes_check(dm: DesignModel, config: CheckConfig, settings: CheckSettings
                 ) -> CheckResult:
    # a force-rate law is analysed with its force integrator (its own closed loop)
    law = dm.controller.nominal_block() if dm.extended else dm.fullcar.law
    modes = closed_loop_modes(law, FullCar(config.params.vehicle),
                              sample_time=config.study.control_dt,
                              threshold=settings.min_damping, warn=False)
    freq, zeta = modes.worst_mode
    worst = modes.worst_damping
    n_bad = len(modes.poorly_damped())
    detail = (f"worst mode {freq:.3g} Hz, zeta = {zeta:.3g} (continuous and sampled at "
              f"{config.study.control_dt:g} s); {n_bad} distinct modes below "
              f"{settings.min_damping:g}")
    return CheckResult("internal_dynamics", bool(worst >= settings.min_damping and modes.stable),
                       float(worst), f">= {settings.min_damping:g}", detail)


def _force_feedback(study: StudyConfig) -> ForceFeedback:
    if study.force_loop == "pi":
        return PIForceLoop(study.params.hydraulics)
    return default_force_fopid(study.params, dt=study.control_dt)


def _eh_modes_check(config: CheckConfig, outer: Block | RMPCController | NominalForceLaw,
                    settings: CheckSettings,
                    what: str = "nominal law") -> CheckResult:
    """Modes of the complete sampled loop with the EH actuators and the force loop.

    For the RMPC the nominal controller is linearised: at the robust law's initial state
    (ω̂ = 0, α̂ = α̂(0) = 0 by default) the FLS and robust terms and their first derivatives
    vanish, and the update of α̂ (through |φ|) is not differentiable there.  ``outer`` is a
    force-law design (``block()``), or a controller block already composed with the EH
    plant.
    """
    study = config.study
    plant = Plant(study.params, "eh")
    try:
        loop = outer if isinstance(outer, Block) else for_plant(outer, plant,
                                                                _force_feedback(study))
        modes = closed_loop_modes(loop, plant, sample_time=study.control_dt,
                                  threshold=settings.min_damping, warn=False)
    except (DesignError, ParameterError) as exc:
        return CheckResult("internal_dynamics.eh", False, "error", f">= {settings.min_damping:g}",
                           str(exc))
    freq, zeta = modes.worst_mode
    detail = (f"EH plant + force loop + {what}, sampled at {study.control_dt:g} s: worst "
              f"mode {freq:.4g} Hz, zeta = {zeta:.3g}; {len(modes.poorly_damped())} distinct "
              f"modes below {settings.min_damping:g}; max |z| = "
              f"{float(np.max(np.abs(modes.sampled_eigenvalues_z))):.4g}")
    return CheckResult("internal_dynamics.eh",
                       bool(modes.worst_damping >= settings.min_damping and modes.stable),
                       float(modes.worst_damping), f">= {settings.min_damping:g}", detail)


def _rk4_check(config: CheckConfig) -> CheckResult:
    """RK4 at ``[study] plant_dt`` on the EH plant's fastest decaying mode."""
    check = budget.rk4_check(Plant(config.study.params, "eh"), config.study.plant_dt)
    return CheckResult("integrator.rk4", bool(check.stable), float(check.margin), ">= 1",
                       "max stable plant_dt / plant_dt; " + check.describe())


def _runs_skipped() -> CheckResult:
    return CheckResult("constraints", False, "n/a", "runs within limits",
                       "not run: [study] plant_dt is outside RK4's stability region "
                       "(integrator.rk4); a run would diverge, whatever the controller")


def _lyapunov_checks(dm: DesignModel, config: CheckConfig, settings: CheckSettings
                     ) -> list[CheckResult]:
    law, region = dm.law, dm.region
    n, seed, dt = settings.n_samples, settings.seed, config.study.control_dt
    x0 = np.zeros(law.n_x if isinstance(law, RMPCLaw) else law.nominal.n_x)
    x0[:3] = settings.trajectory_x0
    road = np.asarray(settings.trajectory_road, dtype=float)
    out: list[CheckResult] = []

    def one(factors: Mapping[str, float] | None) -> tuple[lyap.LyapunovBound, CheckResult]:
        plant = dm.plant(config.params, factors)
        res = lyap.estimate_residual(law, plant, region, n_fit=n, n_check=n, seed=seed)
        bound = lyap.lyapunov_bound(law, res)
        traj = lyap.simulate_closed_loop(law, plant, x0, settings.trajectory_duration, dt=dt,
                                         p=road)
        return bound, lyap.trajectory_check(law, bound, traj, region=region)

    try:
        bound, nominal = one(None)
    except (DesignError, SimulationError) as exc:
        return [CheckResult("lyapunov.constants", False, "error", "c1 > 0", str(exc))]
    out.append(lyap.lyapunov_check(bound))
    out.append(dataclasses.replace(nominal, name="lyapunov.trajectory.nominal"))
    ranges = dict(zip(_RANGES_KEYS, settings.ranges, strict=True))
    worst: CheckResult | None = None
    worst_v: Mapping[str, float] = {}
    for v in lyap.polytope_vertices(ranges, 1.0):
        try:
            _, res = one(v)
        except (DesignError, SimulationError) as exc:
            res = CheckResult("t", False, -math.inf, "", f"{type(exc).__name__}: {exc}")
        # the worst vertex: a failing one first, then the smallest informative margin
        if worst is None or (not res.passed and worst.passed) or (
                res.passed == worst.passed and _margin(res) < _margin(worst)):
            worst, worst_v = res, v
    assert worst is not None  # 16 vertices were checked
    label = ", ".join(f"{k} x{f:.2f}" for k, f in worst_v.items())
    out.append(CheckResult("lyapunov.trajectory.perturbed", worst.passed, worst.figure,
                           worst.limit, f"worst of {2 ** len(ranges)} vertices ({label}): "
                           f"{worst.detail}"))
    return out


def _margin(row: CheckResult) -> float:
    """A trajectory row's figure as a number ("n/a", no sample after t = 0: -inf)."""
    return float(row.figure) if not isinstance(row.figure, str) else -math.inf


def _lmi_coordinates(dm: DesignModel) -> tuple[np.ndarray, str]:
    """(S, solver) of the LMI check: the closed loop is analysed as S A S⁻¹ (a similarity,
    which leaves every Lyapunov certificate intact).  A force-rate design carries its held
    forces as states: S expresses them in kN, and the SDP is solved by SCS, because CLARABEL
    fails numerically on that 18-state loop (measured: "solver error" at s = 0.1 to 1 in N
    and in kN, while SCS certifies s = 1, t* = −2.1e-4).  The interior test then checks the
    certificate with A from the model, so SCS's lower accuracy cannot pass a false one.  The
    common margin beside it uses the same solver: on the default force-rate design both
    solvers give s = 0.5 (measured: CLARABEL "optimal_inaccurate" at s = 0.5625, SCS's
    answer there rejected by the vertex inequalities' own check), SCS in 41 s against 136 s."""
    n = dm.law.n_x if isinstance(dm.law, RMPCLaw) else dm.law.nominal.n_x
    if not dm.extended:
        return np.eye(n), "CLARABEL"
    return np.diag(np.r_[np.ones(14), np.full(n - 14, 1e-3)]), "SCS"


def _vertex_matrices(dm: DesignModel, config: CheckConfig,
                     settings: CheckSettings) -> Callable[[float], list[np.ndarray]]:
    ranges = dict(zip(_RANGES_KEYS, settings.ranges, strict=True))
    law = dm.law
    sc, _ = _lmi_coordinates(dm)
    sc_inv = np.diag(1.0 / np.diag(sc))

    def verts(s: float) -> list[np.ndarray]:
        return [sc @ lyap.closed_loop_matrix(law, dm.plant(config.params, v)) @ sc_inv
                for v in lyap.polytope_vertices(ranges, s)]
    return verts


def _box_coordinates(factors: Mapping[str, float], ranges: Mapping[str, float],
                     scale: float) -> list[float]:
    """Normalised coordinates σ in [−1, 1] of a point of the box at ``scale``, affine in the
    quantity the closed loop is multi-affine in: 1/factor for the mass, the factor else."""
    out = []
    for k, r in ranges.items():
        lo, hi, f = 1.0 - scale * r, 1.0 + scale * r, factors[k]
        if k == "mass":
            lo, hi, f = 1.0 / lo, 1.0 / hi, 1.0 / f
        out.append(-1.0 + 2.0 * (f - lo) / (hi - lo))
    return out


def _interior_test(dm: DesignModel, config: CheckConfig,
                   settings: CheckSettings, margin: lyap.RobustMargin) -> tuple[float, float]:
    """The parameter-dependent certificate at random points inside the certified box:
    (largest eigenvalue of A(θ)ᵀP(θ) + P(θ)A(θ) relative to ‖P(θ)‖·‖A(θ)‖, smallest of
    P(θ) relative to ‖P(θ)‖).  A is computed there from the model, not interpolated, so
    this tests the multi-affinity the vertex argument rests on."""
    ranges = dict(zip(_RANGES_KEYS, settings.ranges, strict=True))
    rng = np.random.default_rng(settings.seed + 2)
    worst_l, worst_p = -math.inf, math.inf
    for _ in range(settings.lmi_interior_samples):
        factors = {k: 1.0 + margin.scale * r * (2.0 * rng.random() - 1.0)
                   for k, r in ranges.items()}
        sc, _ = _lmi_coordinates(dm)
        a = sc @ lyap.closed_loop_matrix(dm.law, dm.plant(config.params, factors)) @ np.diag(
            1.0 / np.diag(sc))
        p = lyap.lyapunov_matrix_at(margin.P, _box_coordinates(factors, ranges, margin.scale))
        p = 0.5 * (p + p.T)
        norm_p = float(np.linalg.norm(p, 2))
        lhs = a.T @ p + p @ a
        worst_l = max(worst_l, float(np.max(np.linalg.eigvalsh(0.5 * (lhs + lhs.T))))
                      / (norm_p * float(np.linalg.norm(a, 2))))
        worst_p = min(worst_p, float(np.min(np.linalg.eigvalsh(p))) / norm_p)
    return worst_l, worst_p


def _lmi_check(dm: DesignModel, config: CheckConfig, settings: CheckSettings, quick: bool
               ) -> CheckResult:
    verts = _vertex_matrices(dm, config, settings)
    _, solver = _lmi_coordinates(dm)
    if quick:
        ok, parts, info = lyap.parameter_dependent_lyapunov(verts(1.0), solver=solver)
        margin = lyap.RobustMargin(1.0 if ok else 0.0, bool(ok), 1.0, 1.0, parts, 1,
                                   "parameter-dependent")
        result = CheckResult("lmi.robust_margin", bool(ok), margin.scale, ">= 1",
                             f"quick: design box only (s = 1): parameter-dependent Lyapunov "
                             f"function {info['status']}, t* = {info['t_opt']:.3g} "
                             "(feasible iff < -1e-7)")
    else:
        margin = lyap.robust_lmi_margin(verts, s_max=settings.lmi_s_max, tol=settings.lmi_tol,
                                        method="parameter-dependent", solver=solver)
        common = lyap.robust_lmi_margin(verts, s_max=settings.lmi_s_max, tol=settings.lmi_tol,
                                        solver=solver)
        result = lyap.robust_lmi_check(margin)
        result = dataclasses.replace(result, detail=(
            f"{result.detail}; a common quadratic one (which would also cover parameters "
            f"varying in time) only up to s = {common.scale:.3g}"))
    if margin.P is None or margin.scale == 0.0:
        return result
    worst_l, worst_p = _interior_test(dm, config, settings, margin)
    ok = result.passed and worst_l < 0.0 and worst_p > 0.0
    return dataclasses.replace(result, passed=bool(ok), detail=(
        f"{result.detail}; at {settings.lmi_interior_samples} random points inside it, with "
        f"A from the model: max eig(A'P + PA) = {worst_l:.3g} ||P|| ||A||, min eig(P) = "
        f"{worst_p:.3g} ||P||"))


def robust_margin_check(config: CheckConfig, settings: CheckSettings | None = None, *,
                        quick: bool = False) -> CheckResult:
    """The ``lmi.robust_margin`` check of a configuration alone (derives its design)."""
    st = settings or CheckSettings()
    return _lmi_check(build_design(config, st), config, st, quick)


def _constraint_checks(config: CheckConfig, settings: CheckSettings, quick: bool,
                       controller: ControllerSpec, label: str) -> list[CheckResult]:
    """The constraint rows of ``controller`` (through the EH actuators) on the bump and
    ISO-C, against the passive car and the same actuators commanded zero force."""
    out: list[CheckResult] = []
    for scenario in ("bump", "iso-C"):
        duration = None
        if quick:
            duration = min(2.0, config.study.bump_duration) if scenario.startswith(
                "bump") else min(
                5.0, config.study.iso_duration)
        try:
            run: RunOutcome = run_one(controller, scenario, config.study, duration=duration,
                                      plant="eh", label=label)
        except SimulationError as exc:
            out.append(CheckResult(f"constraints.{scenario}.run", False, "diverged",
                                   "a finite run", str(exc)[:300]))
            continue
        passive = run_one("passive", scenario, config.study, duration=duration).metrics
        # the same actuators and force loop, commanded zero force
        zero = run_one(Passive(), scenario, config.study, duration=duration, plant="eh",
                       label="zero force demand").metrics
        out.extend(constraint_results(run.metrics, config.params, scenario, settings,
                                      passive, zero))
    return out


FAULT_CHECK_SCENARIO = "bump"
"""The road of the fault rows: the bump at the study's bump speed."""
FAULT_CHECK_DURATION = 3.0
"""Length of each fault run [s]: at 20 km/h the last wheel leaves the bump at 1.57 s, so
the car has 0.9 s (about one body period) to come to rest before the settling window."""
SETTLE_WINDOW = 0.5
"""The end of the run over which the car must have come to rest [s]."""
SETTLE_LIMIT = 0.2
"""At rest: the RMS body acceleration over the last :data:`SETTLE_WINDOW` is at most this
fraction of its RMS over the whole run, above twice the run's own quiet level (its RMS
before the road first moves: the response to sensor noise alone).  Accelerations, not
strokes: a slow creep (the oil of a closed valve leaks at β = 1/s, so a locked cylinder
relaxes over seconds) moves the strokes but not the body, and is no instability."""
DECAY_LIMIT = 0.9
"""Coming to rest: the RMS body acceleration over the last :data:`SETTLE_WINDOW` is at most
0.9 of its RMS over the window before (a mode decaying by less has ζ·f < 0.034 Hz, e.g.
ζ < 0.003 at the 12 Hz wheel hop)."""
QUIET_WINDOW = 0.25
"""Length of the window before the road first moves whose RMS is the run's quiet level
[s] (at 20 km/h the bump is met at 0.36 s: the window is 0.11–0.36 s)."""


def _rms(signals: np.ndarray, mask: np.ndarray) -> np.ndarray:
    if not mask.any():
        return np.zeros(signals.shape[1])
    return np.sqrt(np.mean(signals[mask] ** 2, axis=0))


def rest_ratio(signals: np.ndarray, time: np.ndarray, road: np.ndarray,
               window: float = SETTLE_WINDOW) -> float:
    """How far a run is from rest at its end: the largest over the columns of ``signals``
    (the body accelerations) of RMS(last ``window``) / (2 RMS(quiet) + 0.2 RMS(whole run)),
    the quiet window being the :data:`QUIET_WINDOW` before the road ``road`` (heights at
    ``time``) first moves (none when it moves within 0.05 s, or never).  At most 1: at
    rest (:data:`SETTLE_LIMIT`); columns that never move (RMS < 1e-9) are left out."""
    signals = np.asarray(signals, float)
    t = np.asarray(time, float)
    road = np.asarray(road, float)
    moved = np.flatnonzero(np.any(np.abs(road - road[0]) > 1e-9, axis=1))
    first = float(t[moved[0]]) if moved.size else -np.inf
    quiet = (t >= first - QUIET_WINDOW) & (t < first) if first >= 0.05 else np.zeros(t.size,
                                                                                    bool)
    late = t >= float(t[-1]) - window
    whole = _rms(signals, np.ones(t.size, bool))
    allowed = 2.0 * _rms(signals, quiet) + SETTLE_LIMIT * whole
    moving = whole > 1e-9
    return float(np.max(_rms(signals, late)[moving] / allowed[moving])) if moving.any() \
        else 0.0


def decay_ratio(signals: np.ndarray, time: np.ndarray, window: float = SETTLE_WINDOW
                ) -> float:
    """The largest over the columns of ``signals`` of RMS(last ``window`` [s]) / RMS(the
    ``window`` before it): below 1 for a decaying motion, about 1 for a limit cycle (or a
    stationary response to noise), above 1 for a growing one (columns at rest in the
    earlier window, RMS < 1e-9, are left out)."""
    signals = np.asarray(signals, float)
    t = np.asarray(time, float)
    late = t >= float(t[-1]) - window
    before = (t >= float(t[-1]) - 2 * window) & ~late
    earlier = _rms(signals, before)
    moving = earlier > 1e-9
    return float(np.max(_rms(signals, late)[moving] / earlier[moving])) if moving.any() \
        else 0.0


def _change_text(value: float | None, reference: float | None) -> str:
    if value is None or reference is None or reference == 0:
        return "n/a"
    return f"{percent_change(value, reference):+.1f} %"


def fault_check_row(case: FaultCase, fault_free: RunOutcome | None,
                    settings: CheckSettings) -> CheckResult:
    """The ``fault.<fault>`` row of one faulted run (module docstring): PASS when it did not
    diverge, its largest stroke is within ``settings.stroke_limit`` and its body has come to
    rest (:func:`rest_ratio` at most 1) or is coming to rest (:func:`decay_ratio` at most
    :data:`DECAY_LIMIT`)."""
    fault = case.fault
    name = f"fault.{fault.text}"
    limit = f"<= {settings.stroke_limit:g} m, settles"
    if case.not_applicable is not None:
        raise ParameterError(f"fault_check_row: {fault.text} does not apply "
                             f"({case.not_applicable}); it has no row")
    if case.outcome is None:
        return CheckResult(name, False, "diverged", limit,
                           f"{fault.describe()}: the run diverged: {(case.diverged or '')[:300]}")
    m = case.outcome.metrics
    stroke = float(m["max_stroke"])  # type: ignore[arg-type]
    result = case.outcome.result
    acc = result.signals["body_acc"]
    rest = rest_ratio(acc, result.time, result.road)
    decay = decay_ratio(acc, result.time)
    within = stroke <= settings.stroke_limit
    settled = rest <= 1.0 or decay <= DECAY_LIMIT
    ref = fault_free.metrics if fault_free is not None else {}
    heave, pitch, roll = (_change_text(m.get(k), ref.get(k))  # type: ignore[arg-type]
                          for k in ("peak_heave_acc", "peak_pitch_acc", "peak_roll_acc"))
    verdict = ("" if within and settled else "FAILS: " + " and ".join(
        w for w, bad in (("stroke beyond the limit", not within),
                         ("not coming to rest (a sustained or growing oscillation)",
                          not settled)) if bad) + "; ")
    ref_text = ""
    if fault_free is not None:
        ref_text = (f" (fault-free {float(ref['max_stroke']):.4g} m, "  # type: ignore[arg-type]
                    f"{_change_text(stroke, ref.get('max_stroke'))})")  # type: ignore[arg-type]
    detail = (f"{verdict}{fault.describe()}: max stroke {stroke:.4g} m{ref_text}; peak heave "
              f"{heave}, pitch {pitch}, roll {roll} against the fault-free run; RMS body "
              f"acceleration over the last {SETTLE_WINDOW:g} s: {rest:.2f} of the at-rest "
              f"level (at rest: <= 1) and {decay:.2f} of the {SETTLE_WINDOW:g} s before "
              f"(coming to rest: <= {DECAY_LIMIT:g})")
    if "monitor_trips" in result.meta:
        detail += "; " + monitor_text(result.meta["monitor_trips"], fault.start)
    if "qp_fallbacks" in result.meta:
        detail += f"; QP fallbacks {result.meta.get('qp_fallbacks')}"
    return CheckResult(name, bool(within and settled), stroke, limit, detail)


def monitor_text(trips: Sequence[float | None], fault_start: float) -> str:
    """The valve fault monitor's part of a fault row's detail: which corners tripped to
    their safe state, when, and the detection time after the fault's start."""
    tripped = [(CORNER_NAMES[c].upper(), t) for c, t in enumerate(trips) if t is not None]
    if not tripped:
        return "valve fault monitor: no trip"
    return "valve fault monitor: " + ", ".join(
        f"{corner} to its safe state (valve cut off, bypass open) at {t:.3f} s, "
        f"{1e3 * (t - fault_start):.0f} ms after the fault" for corner, t in tripped)


def fault_checks(config: CheckConfig, settings: CheckSettings, controller: ControllerSpec,
                 label: str, faults: tuple[FaultSpec, ...] | None = None
                 ) -> list[CheckResult]:
    """The ``fault.*`` rows of ``controller`` through the EH actuators: one fault-free bump
    run of :data:`FAULT_CHECK_DURATION` (the reference of the degradation), then one run
    per applicable fault of ``faults`` (default ``config.check_faults``)."""
    faults = config.check_faults if faults is None else faults
    if not faults:
        return []
    study = config.study
    try:
        reference: RunOutcome | None = run_one(controller, FAULT_CHECK_SCENARIO, study,
                                               duration=FAULT_CHECK_DURATION, plant="eh",
                                               label=label)
    except SimulationError:
        reference = None  # the constraint rows report the fault-free divergence
    rows = []
    for fault in faults:
        case = run_fault_case(controller, FAULT_CHECK_SCENARIO, study, fault, label=label,
                              plant="eh", duration=FAULT_CHECK_DURATION)
        if case.not_applicable is None:
            rows.append(fault_check_row(case, reference, settings))
    return rows


CodegenHook = Callable[[ca.Function, CheckSettings], CheckResult]
"""A generated-C equivalence check: (force law, settings) -> CheckResult."""


def default_codegen_check(law: ca.Function, settings: CheckSettings) -> CheckResult:
    """Export ``law`` to C (:mod:`ehas.design.codegen`), compile it and compare the compiled
    library with the law evaluated independently in Python: PASS if every output agrees
    within 1e-12 relative (the double build performs CasADi's operations in the same
    order; see :func:`~ehas.design.codegen.verify`).

    The reference is ``law`` itself as an SX function (an MX law is expanded) evaluated by
    CasADi's virtual machine, not the function the exporter prepared, so a fault anywhere
    in export, code generation or compilation shows as a FAIL.

    Random inputs: law state uniform in [−1, 1] per entry, body state and road uniform in
    ±(0.05 m, 0.03 rad, …) of the default region, from ``default_rng(settings.seed)``.
    """
    half = np.asarray(settings.region_half_widths, dtype=float)

    def sample(rng: np.random.Generator) -> list[np.ndarray]:
        c = rng.uniform(-1.0, 1.0, law.size1_in(0))
        x = rng.uniform(-half[:14], half[:14])
        q = rng.uniform(-half[14:], half[14:])
        return [c, x, q]

    try:
        reference = law if law.is_a("SXFunction") else law.expand()
        with tempfile.TemporaryDirectory(prefix="ehas-check-codegen-") as tmp:
            export = cg.export_c(law, Path(tmp) / "law",
                                 settings=cg.ExportSettings(name="ehas_check_law"))
            lib = cg.compile_shared(export)
            compiled = cg.load_compiled(lib, export.name)
            report = cg.verify(reference, compiled, sample, n=settings.codegen_samples,
                               rtol=1e-12, seed=settings.seed, raise_on_fail=False)
    except (CodegenError, OSError, RuntimeError) as exc:
        return CheckResult("codegen", False, "error", "<= 1e-12 relative", str(exc)[:300])
    return CheckResult("codegen", bool(report.passed), float(report.max_rel_error),
                       "<= 1e-12 relative", f"{report.n_samples} random inputs, compiled C "
                       f"against the law in CasADi's VM, max abs error "
                       f"{report.max_abs_error:.3g}, {export.n_instructions} instructions")


def mpc_codegen_check(controller: QPMPCController, plant: Plant, study: StudyConfig,
                      quick: bool) -> CheckResult:
    """The ``codegen`` row of a QP-MPC: its shipped DAQP route exported to C
    (:func:`~ehas.design.codegen.export_daqp`), compiled, and run beside the controller's
    Python route (:func:`~ehas.design.codegen.verify_daqp`) on the MPC inputs of bump and
    ISO-C closed-loop runs (1 s each, 0.5 s with ``quick``), as recorded and scaled by
    :data:`~ehas.studies.MPC_SEQUENCE_SCALE` (soft limits active).  PASS: the first move
    within :data:`~ehas.design.codegen.FIRST_MOVE_TOL_N` on every step, the same active
    sets and the same fallbacks."""
    limit = f"<= {cg.FIRST_MOVE_TOL_N:g} N first move, same active sets"
    seconds = 0.5 if quick else 1.0
    try:
        with tempfile.TemporaryDirectory(prefix="ehas-check-codegen-") as tmp:
            export = cg.export_daqp(controller.mpc, Path(tmp) / "mpc",
                                    prefix="ehas_check_mpc")
            cg.compile_daqp(export)
            seq = mpc_sequence(controller, plant, study,
                               runs=(("bump", seconds), ("iso-C", seconds)))
            reports = [cg.verify_daqp(export, controller.mpc, s.states, s.roads,
                                      previews=s.previews, raise_on_fail=False)
                       for s in (seq, seq.scaled(MPC_SEQUENCE_SCALE))]
    except (CodegenError, OSError, ParameterError) as exc:
        return CheckResult("codegen", False, "error", limit, str(exc)[:300])
    err = max(r.max_first_move_error for r in reports)
    misses = sum(r.active_set_mismatches + r.fallback_mismatches for r in reports)
    return CheckResult(
        "codegen", all(r.passed for r in reports), err, limit,
        f"DAQP route in C against Python on {sum(r.n_steps for r in reports)} MPC steps "
        f"(recorded and scaled x{MPC_SEQUENCE_SCALE:g}, "
        f"{sum(r.soft_active_steps for r in reports)} with a soft limit active): "
        f"{misses} active-set or fallback mismatches, iterations max "
        f"{max(r.iterations_max[0] for r in reports)}")


# --------------------------------------------------------------------------------------------
# Runner and output
# --------------------------------------------------------------------------------------------


def _as_config(config: object, design: object, robust: bool | None) -> CheckConfig:
    if config is None or isinstance(config, str | Path):
        cfg = load_check_config(config)
    elif isinstance(config, CheckConfig):
        cfg = config
    elif isinstance(config, StudyConfig):
        cfg = CheckConfig(config, default_design())
    elif isinstance(config, SuspensionParams):
        cfg = CheckConfig(StudyConfig(params=config), default_design())
    else:
        raise ParameterError(f"config: got {type(config).__name__}; allowed: CheckConfig, "
                             "StudyConfig, SuspensionParams, a path or None")
    if design is not None:
        if not isinstance(design, FullCarDesign):
            raise ParameterError(f"design: got {type(design).__name__}; allowed: FullCarDesign")
        cfg = dataclasses.replace(cfg, design=design)
    if robust is not None:
        cfg = dataclasses.replace(cfg, robust=bool(robust))
    if cfg.design.level not in ("force", "force-rate"):
        raise ParameterError(f"design.level: got {cfg.design.level!r}; allowed: 'force' or "
                             "'force-rate' (the checks analyse a law that decides forces)")
    return cfg


def _controller_checks(cfg: CheckConfig, controller: ControllerSpec, st: CheckSettings,
                       quick: bool, codegen_check: CodegenHook | None,
                       include_runs: bool) -> list[CheckResult]:
    """The checks that apply to any controller: the modes of its complete sampled loop with
    the EH actuators, the constraint runs and the export of its force law."""
    obj, plant, label = resolve_controller(controller, cfg.study, plant="eh",
                                           field="check.controller")
    built, _ = build_controller(obj, cfg.study, plant="eh", label=label,
                                field="check.controller")
    kind = ("a CasADi law" if built.exportable else
            "a QP-MPC (no CasADi law: not linearised; its DAQP route is exported)"
            if isinstance(obj, QPMPCController) else
            "a Python step (no CasADi law: not linearised, not exportable)")
    results = [CheckResult("controller", True, label, "a controller",
                           f"{type(obj).__name__} on the EH plant: {kind}")]
    if built.exportable:
        results.append(_eh_modes_check(cfg, built, st, what=label))
    else:
        results.append(CheckResult("internal_dynamics.eh", False, "n/a",
                                   f">= {st.min_damping:g}", f"{label} has no CasADi law to "
                                   "linearise (a Python-step controller)"))
    results.append(_rk4_check(cfg))
    if include_runs and not results[-1].passed:
        results.append(_runs_skipped())
    elif include_runs:
        results.extend(_constraint_checks(cfg, st, quick, obj, label))
        results.extend(fault_checks(cfg, st, obj, label))
    if codegen_check is not None:
        if isinstance(obj, CasadiBlock) and obj.output_names == ("force",):
            results.append(codegen_check(obj.step_function(), st))
        elif isinstance(obj, ForceController):
            results.append(codegen_check(obj.force_law(), st))
        elif isinstance(obj, QPMPCController):
            results.append(mpc_codegen_check(obj, plant, cfg.study, quick))
    return results


def run_checks(config: CheckConfig | StudyConfig | SuspensionParams | str | Path | None = None,
               *, design: FullCarDesign | None = None,
               robust: bool | None = None, quick: bool = False,
               settings: CheckSettings | None = None,
               codegen_check: CodegenHook | None = default_codegen_check,
               include_runs: bool = True,
               controller: ControllerSpec | None = None,
               progress: Progress | None = None) -> list[CheckResult]:
    """Run every design check (module docstring) and return the results in order.

    Parameters
    ----------
    config : CheckConfig, StudyConfig, SuspensionParams, path or None
        What to check; None is the default design on the default parameters
        (:data:`~ehas.models.params.DEFAULT_PRESET`).
    design : FullCarDesign, optional
        Replaces the configuration's design.
    robust : bool, optional
        Replaces the configuration's choice of the robust law.
    quick : bool
        :meth:`CheckSettings.quick` (unless ``settings`` is given), shorter constraint runs
        (bump 2 s, ISO-C 5 s) and the LMI at s = 1 only.
    settings : CheckSettings, optional
        Default: the configuration's ``[check]`` table over the full or quick settings.
    codegen_check : callable or None
        The generated-C equivalence check, called with the controller's force law
        ``(law_state, body_state, road) -> (law_state_next, force)``; None leaves the check
        out of the results.
    include_runs : bool
        Run the constraint checks and the fault rows (closed-loop runs with the EH
        actuators; the faults of ``[faults] check``, none when it is empty).
    controller : name, builder or controller object, optional
        Check this controller instead of the configuration's RMPC design (default: the
        configuration's ``[check] controller``): a registered name, a ``module:callable``
        reference, a builder or an object (:mod:`ehas.studies`).  The RMPC-specific checks
        (derivation, degrees, decoupling, Lyapunov, LMI) do not apply to it; the rows are
        ``controller``, ``internal_dynamics.eh``, the constraint rows and, for a force law,
        ``codegen``.
    progress : ehas.progress.Progress, optional
        Shows the stage running now on stderr (default silent).

    Returns
    -------
    list of CheckResult
    """
    cfg = _as_config(config, design, robust)
    st = settings or cfg.check_settings(quick=quick)
    controller = cfg.controller if controller is None else controller
    if controller is not None:
        return _controller_checks(cfg, controller, st, quick, codegen_check, include_runs)
    bar = progress if progress is not None else Progress(False)
    bar.plan(6 + include_runs + (include_runs and bool(cfg.check_faults))
             + (codegen_check is not None), "check")
    results: list[CheckResult] = []
    try:
        with bar.stage("derivation"):
            dm = build_design(cfg, st)
    except (DesignError, ParameterError) as exc:
        bar.close()
        return [CheckResult("derivation", False, "error", "a law", str(exc))]
    law = dm.fullcar.law
    results.append(CheckResult("derivation", True, float(law.n_operations), "a law",
                               f"{type(dm.law).__name__}, {law.n_outputs} outputs, "
                               f"{law.n_operations} operations, derived in "
                               f"{dm.fullcar.derivation_time:.2f} s"))
    with bar.stage("degrees, decoupling, modes"):
        results.append(_degrees_check(cfg, dm))
        results.extend(_decoupling_checks(dm, st))
        results.append(_hurwitz_check(cfg, dm))
        results.append(_modes_check(dm, cfg, st))
    with bar.stage("modes of the EH loop"):
        results.append(_eh_modes_check(cfg, dm.nominal, st))
        results.append(_rk4_check(cfg))
    with bar.stage("Lyapunov bounds"):
        if all(r >= 1 for r in law.relative_degrees) and law.hurwitz:
            results.extend(_lyapunov_checks(dm, cfg, st))
        else:
            results.append(CheckResult("lyapunov.constants", False, "n/a", "c1 > 0",
                                       "needs Hurwitz error dynamics and rho_i >= 1 for every "
                                       "output"))
    with bar.stage("sampled-data stability"):
        results.append(lyap.sampled_data_check(dm.law, dm.plant(cfg.params),
                                               cfg.study.control_dt))
    with bar.stage("robust LMI margin"):
        results.append(_lmi_check(dm, cfg, st, quick))
    rk4_ok = next(r.passed for r in results if r.name == "integrator.rk4")
    if include_runs and not rk4_ok:
        results.append(_runs_skipped())
    elif include_runs:
        name = "rmpc" if cfg.robust else "rmpc-nominal"
        with bar.stage("constraint runs (bump, ISO-C)"):
            results.extend(_constraint_checks(cfg, st, quick, dm.controller, name))
        if cfg.check_faults:
            with bar.stage(f"fault runs ({len(cfg.check_faults)} single faults)"):
                results.extend(fault_checks(cfg, st, dm.controller, name))
    if codegen_check is not None:
        with bar.stage("generated C"):
            results.append(codegen_check(dm.controller.force_law(), st))
    bar.close()
    return results


def _figure_text(figure: float | str) -> str:
    if isinstance(figure, str):
        return figure
    if figure == 0 or (1e-3 <= abs(figure) < 1e5):
        return f"{figure:.4g}"
    return f"{figure:.3e}"


def format_table(results: Sequence[CheckResult]) -> str:
    """A plain-text table: status, name, figure, limit and detail, then a summary line."""
    rows = [("", "check", "figure", "limit", "detail")]
    rows += [("PASS" if r.passed else "FAIL", r.name, _figure_text(r.figure), r.limit, r.detail)
             for r in results]
    w = [max(len(row[k]) for row in rows) for k in range(4)]
    lines = [f"{a:<{w[0]}}  {b:<{w[1]}}  {c:>{w[2]}}  {d:<{w[3]}}  {e}" for a, b, c, d, e in rows]
    n_fail = sum(not r.passed for r in results)
    lines.append(f"{len(results) - n_fail} passed, {n_fail} failed")
    return "\n".join(lines)


def _json_figure(figure: float | str) -> float | str:
    if isinstance(figure, str):
        return figure
    f = float(figure)
    return f if math.isfinite(f) else ("inf" if f > 0 else "-inf" if f < 0 else "nan")


def to_json(results: Sequence[CheckResult]) -> dict[str, Any]:
    """``{"passed", "n_passed", "n_failed", "checks": [{name, passed, figure, limit,
    detail}]}``; a non-finite figure becomes the string ``"inf"``/``"-inf"``/``"nan"`` so
    that the output is strict JSON."""
    checks = [{"name": r.name, "passed": bool(r.passed), "figure": _json_figure(r.figure),
               "limit": r.limit, "detail": r.detail} for r in results]
    n_fail = sum(not r.passed for r in results)
    return {"passed": n_fail == 0, "n_passed": len(results) - n_fail, "n_failed": n_fail,
            "checks": checks}
