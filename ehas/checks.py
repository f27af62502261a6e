"""The design checks behind ``ehas check``: every check of the full-car RMPC, PASS/FAIL with
its figure.

A check configuration is a TOML file with the parameter tables of
:func:`~ehas.models.params.load_params` (``preset``, ``[vehicle]``, ``[hydraulics]``), an
optional ``[study]`` table (the fields of :class:`~ehas.studies.StudyConfig`) and a
``[design]`` table::

    [design]
    level = "force-rate"     # "force-rate" (the paper's outputs) | "force" (the default here)
    horizon = 0.2            # T [s]
    control_order = 0        # r
    outputs = "paper"        # "paper" | "default" | "deflections" | "body" | a list
    robust = true            # the FLS and robust terms (rmpc) or not (rmpc-nominal)
    output_weights = [...]   # optional diagonal of Q (default: the tuned one for
                             # "default", ones otherwise)
    input_weight = 1e-9      # optional R
    relative_degrees = 2     # optional: the degree(s) the design assumes

Without a ``[design]`` table (or with ``level = "force-rate"`` and no outputs) the design
is the tuned force-rate design on the paper's outputs
(:func:`~ehas.design.fullcar.rmpc_paper.paper_design`); a ``[design]`` table without
``level`` is a force-level design (tuned displacement defaults unless it says otherwise).
Output choices: ``"paper"`` = z̈, θ̈, φ̈, the four
deflections and the four held forces (force-rate level); ``"default"`` = z, θ, φ and the
four deflections (docs/theory/equations.md §4);
``"deflections"`` = the four deflections; ``"body"`` = z, θ, φ; or any list of names of
:data:`~ehas.design.fullcar.rmpc.OUTPUT_CHOICES`.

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
``lyapunov.constants``, ``lyapunov.trajectory.nominal``, ``lyapunov.trajectory.perturbed``
    c_1, c_2 and the ultimate bound, and V(t) against its bound along runs on the nominal
    car and on the vertices of the parameter box (:mod:`ehas.design.lyapunov`);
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
``codegen``
    the force law exported to C, compiled and compared with Python on random states
    (PASS within 1e-12 relative); a hook the caller may replace.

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
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from ehas.design import lyapunov as lyap
from ehas.design.fuzzy import RobustRMPCLaw
from ehas.design.lie import extended_dynamics
from ehas.design.lyapunov import CheckResult
from ehas.design.rmpc import RMPCLaw, chen_gains, error_dynamics_roots
from ehas.errors import CodegenError, DesignError, ParameterError, SimulationError
from ehas.models.params import SuspensionParams
from ehas.models.vehicle import FullCar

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
    "run_checks",
    "format_table",
    "to_json",
]

OUTPUT_SETS: Mapping[str, tuple[str, ...]] = {
    "paper": ("heave_acc", "pitch_acc", "roll_acc", "deflection_1", "deflection_2",
              "deflection_3", "deflection_4", "force_1", "force_2", "force_3", "force_4"),
    "default": ("z", "theta", "phi", "deflection_1", "deflection_2", "deflection_3",
                "deflection_4"),
    "deflections": ("deflection_1", "deflection_2", "deflection_3", "deflection_4"),
    "body": ("z", "theta", "phi"),
}
"""Named output choices of the ``[design]`` table."""

_RANGES_KEYS = ("mass", "hydraulic_gain", "spring", "damper")


@dataclass(frozen=True)
class CheckSettings:
    """Numerical settings of :func:`run_checks` (print an instance to see them explained)."""

    n_samples: int = 2000
    """Points of the residual fit and, independently, of its check (ε̄), and of G(x)."""
    seed: int = 0
    """Seed of ``numpy.random.default_rng`` for every sample (fit: seed, check: seed + 1)."""
    region_half_widths: tuple[float, ...] = (
        0.05, 0.03, 0.03, 0.03, 0.03, 0.03, 0.03,
        0.3, 0.3, 0.6, 0.5, 0.5, 0.5, 0.5,
        0.03, 0.03, 0.03, 0.03)
    """Operating region, symmetric about rest, over [x (14); q (4)]: z [m], θ, φ [rad],
    z_ui [m], ż [m/s], θ̇, φ̇ [rad/s], ż_ui [m/s], road heights [m].  The velocity ranges
    match the default FLS ranges; the road range is the bump height (3 cm)."""
    force_half_width: float = 3000.0
    """Half-width of the operating region over the held forces U [N] of a force-rate design
    (its law's state is [x; U]): about the largest force of the default design on the bump."""
    trajectory_duration: float = 3.0
    """Length of each Lyapunov trajectory run [s]."""
    trajectory_x0: tuple[float, float, float] = (0.02, 0.01, 0.01)
    """Initial body offset (z [m], θ [rad], φ [rad]) of the trajectory runs, from rest."""
    trajectory_road: tuple[float, float, float, float] = (0.01, 0.0, 0.0, 0.0)
    """Constant road heights under the wheels during the trajectory runs [m] (a step the
    road-blind law does not see)."""
    ranges: tuple[float, float, float, float] = (0.3, 0.2, 0.2, 0.2)
    """Relative half-ranges of the parameter box: sprung mass, hydraulic (force) gain,
    spring stiffness, damping."""
    lmi_s_max: float = 2.0
    """Upper end of the bisection over the box scale (mass factor 1 ± 0.6 at s = 2)."""
    lmi_tol: float = 0.1
    """Resolution of the bisection in s (one parameter-dependent solve takes ~7 s)."""
    lmi_interior_samples: int = 32
    """Random points inside the certified box where the parameter-dependent certificate is
    tested against the model's own closed-loop matrix."""
    min_damping: float = 0.1
    """Smallest accepted damping ratio of a closed-loop mode."""
    cond_limit: float = 1e6
    """Largest accepted condition number of G(x): above it the weighted least-squares law
    amplifies model errors by more than 1e6."""
    stroke_limit: float = 0.08
    """Suspension stroke limit [m] (docs/theory/equations.md §8)."""
    tyre_rms_limit: float = 1.0 / 3.0
    """Road holding on the random road: RMS(F_dyn)/F_static at every wheel must not exceed
    this.  docs/theory/equations.md §8 asks the dynamic tyre load to stay below the static load;
    on a random road the largest value of a record is not a property of the design (for a
    Gaussian load it grows like σ√(2 ln(ν D)) with the record length D, so any design fails
    a long enough run), so the limit is read as the usual 3σ rule of vehicle dynamics: with
    σ ≤ F_static/3 the load stays below static 99.87 % of the time.  The largest unloading
    of the run is printed beside it."""
    bump_tyre_factor: float = 1.1
    """Road holding on the bump: the unloading may exceed passive's by this factor at most.
    The point-contact tyre sees the bump edge sharply and the passive car itself unloads
    to 1.15 on the default bump (docs/theory/equations.md §3), so an absolute limit of 1 would fail
    every controller, passive included."""
    codegen_samples: int = 200
    """Random states of the generated-C comparison."""

    def __post_init__(self) -> None:
        for name in ("n_samples", "seed", "codegen_samples", "lmi_interior_samples"):
            v = getattr(self, name)
            low = 0 if name == "seed" else 1
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise ParameterError(f"CheckSettings.{name}: got {v!r}; allowed: an integer "
                                     f">= {low}")
        if len(self.region_half_widths) != 18 or not all(
                math.isfinite(v) and v >= 0 for v in self.region_half_widths):
            raise ParameterError(f"CheckSettings.region_half_widths: got "
                                 f"{self.region_half_widths!r}; allowed: 18 numbers >= 0")
        if len(self.ranges) != 4 or not all(math.isfinite(v) and 0 < v < 1 for v in self.ranges):
            raise ParameterError(f"CheckSettings.ranges: got {self.ranges!r}; allowed: four "
                                 "relative half-ranges in (0, 1)")
        for name in ("force_half_width", "trajectory_duration", "lmi_s_max", "lmi_tol",
                     "cond_limit", "stroke_limit", "tyre_rms_limit", "bump_tyre_factor"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ParameterError(f"CheckSettings.{name}: got {v!r}; allowed: a finite "
                                     "number > 0")
        if self.lmi_s_max * max(self.ranges) >= 1.0:
            raise ParameterError(f"CheckSettings.lmi_s_max: got {self.lmi_s_max!r}; allowed: "
                                 f"< {1.0 / max(self.ranges):.4g} so that every factor stays "
                                 "> 0")
        if not 0.0 <= self.min_damping <= 1.0:
            raise ParameterError(f"CheckSettings.min_damping: got {self.min_damping!r}; "
                                 "allowed: in [0, 1]")

    @classmethod
    def quick(cls) -> CheckSettings:
        """Fewer samples, shorter runs, a coarser bisection."""
        return cls(n_samples=400, trajectory_duration=1.0, lmi_tol=0.25, codegen_samples=50)


@dataclass(frozen=True)
class CheckConfig:
    """What :func:`run_checks` checks: parameters, study settings and the design."""

    study: Any
    """A :class:`~ehas.studies.StudyConfig` (parameters, scenarios, durations, numerics)."""
    design: Any
    """A force-level :class:`~ehas.design.fullcar.rmpc.FullCarDesign`."""
    robust: bool = True
    """Check the law with the FLS and robust terms (``rmpc``) or without (``rmpc-nominal``)."""
    declared_degrees: tuple[int, ...] | None = None
    """Relative degrees the design assumes (None: 2 per displacement-type output, 0 per
    acceleration)."""
    source: str = "defaults"
    """Where the configuration came from."""

    @property
    def params(self) -> SuspensionParams:
        """The parameter set."""
        return self.study.params


def _outputs(value: object, source: str) -> tuple[str, ...]:
    if isinstance(value, str):
        if value not in OUTPUT_SETS:
            raise ParameterError(f"{source}: design.outputs = {value!r}; allowed: "
                                 f"{', '.join(repr(k) for k in OUTPUT_SETS)} or a list of names")
        return OUTPUT_SETS[value]
    if isinstance(value, list | tuple) and value and all(isinstance(v, str) for v in value):
        return tuple(value)
    raise ParameterError(f"{source}: design.outputs = {value!r}; allowed: a name of an output "
                         "set or a non-empty list of output names")


def design_from_table(table: Mapping[str, Any], *, source: str = "[design]"
                      ) -> tuple[Any, bool, tuple[int, ...] | None]:
    """Parse a ``[design]`` table into (FullCarDesign, robust, declared degrees)."""
    from ehas.design.fullcar.rmpc import FullCarDesign

    if not isinstance(table, Mapping):
        raise ParameterError(f"{source}: [design] must be a table, got {table!r}")
    allowed = {"level", "horizon", "control_order", "outputs", "robust", "output_weights",
               "input_weight", "relative_degrees"}
    for key in table:
        if key not in allowed:
            raise ParameterError(f"{source}: unknown key design.{key}; allowed keys are "
                                 f"{sorted(allowed)}")
    from ehas.design.fullcar.rmpc_paper import paper_design

    level = table.get("level", "force")
    if level not in ("force", "force-rate"):
        raise ParameterError(f"{source}: design.level = {level!r}; allowed: 'force', "
                             "'force-rate'")
    paper = paper_design()
    outputs = _outputs(table.get("outputs", "paper" if level == "force-rate" else "default"),
                       source)
    kwargs: dict[str, Any] = {"outputs": outputs, "level": level}
    if level == "force-rate" and outputs == paper.outputs:
        kwargs.update(horizon=paper.horizon, control_order=paper.control_order,
                      output_weights=paper.output_weights, input_weight=paper.input_weight)
    for key in ("horizon", "control_order", "input_weight"):
        if key in table:
            kwargs[key] = table[key]
    if "output_weights" in table:
        kwargs["output_weights"] = tuple(table["output_weights"])
    elif outputs not in (OUTPUT_SETS["default"], paper.outputs):
        kwargs["output_weights"] = None
    elif level == "force" and outputs == paper.outputs:
        kwargs["output_weights"] = None
    robust = table.get("robust", True)
    if not isinstance(robust, bool):
        raise ParameterError(f"{source}: design.robust = {robust!r}; allowed: true or false")
    declared = table.get("relative_degrees")
    if declared is not None:
        if isinstance(declared, int) and not isinstance(declared, bool):
            declared = (declared,) * len(outputs)
        if (not isinstance(declared, list | tuple) or len(declared) != len(outputs)
                or not all(isinstance(d, int) and not isinstance(d, bool) and d >= 0
                           for d in declared)):
            raise ParameterError(f"{source}: design.relative_degrees = {declared!r}; "
                                 f"allowed: one integer >= 0 or {len(outputs)} of them")
        declared = tuple(declared)
    try:
        design = FullCarDesign(**kwargs)
    except TypeError as exc:  # pragma: no cover - keys are screened above
        raise ParameterError(f"{source}: [design]: {exc}") from exc
    return design, robust, declared


def load_check_config(path: str | Path | None) -> CheckConfig:
    """Read a check configuration (module docstring); None gives the default design.

    Raises
    ------
    ParameterError
        Unreadable file, invalid TOML, unknown keys or bad values (each naming the key).
    """
    from ehas.design.fullcar.rmpc_paper import default_design
    from ehas.studies import StudyConfig, read_config, study_config_from_mapping

    if path is None:
        return CheckConfig(StudyConfig(), default_design())
    path = Path(path)
    data = read_config(path)
    design_table = data.pop("design", None)
    study = study_config_from_mapping(data, source=path.name)
    if design_table is None:
        return CheckConfig(study, default_design(), True, None, str(path))
    design, robust, declared = design_from_table(design_table, source=path.name)
    return CheckConfig(study, design, robust, declared, str(path))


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


@dataclass(frozen=True, eq=False)
class DesignModel:
    """The derived design and what the checks need of it."""

    fullcar: Any
    """The :class:`~ehas.design.fullcar.rmpc.FullCarRMPC` (law, modes, degrees)."""
    controller: Any
    """The :class:`~ehas.design.fullcar.rmpc.RMPCController` (force law, FLS states)."""
    law: RMPCLaw | RobustRMPCLaw = field(repr=False)
    """The law analysed: the robust or nominal law, road-blind if the road is unknown."""
    region: tuple[np.ndarray, np.ndarray] = field(repr=False)
    """Operating box over [x; q] (x: the law's state, [body state; U] for a force-rate
    design)."""
    extended: bool = False
    """The design is force-rate (:func:`~ehas.design.lie.dynamic_extension`): the law runs
    on the car extended by its held forces, :meth:`plant`."""

    def plant(self, params: SuspensionParams,
              factors: Mapping[str, float] | None = None) -> ca.Function:
        """The design plant the law's checks run on: :func:`car_plant`, extended by the held
        forces (``(x_e, U̇, q) -> ẋ_e``) for a force-rate design."""
        car = car_plant(params, factors)
        return extended_dynamics(car) if self.extended else car


def build_design(config: CheckConfig, settings: CheckSettings) -> DesignModel:
    """Derive the design of ``config`` (raises what the derivation raises)."""
    from ehas.design.fullcar.rmpc_paper import rmpc_controller

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the checks below report every warned mode
        ctrl = rmpc_controller(config.params, robust=config.robust,
                               sample_time=config.study.control_dt, design=config.design)
    law: RMPCLaw | RobustRMPCLaw = ctrl.robust_law if config.robust else ctrl.rmpc.law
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
    from ehas.design.fullcar.rmpc import closed_loop_modes

    # a force-rate law is analysed with its force integrator (its own closed loop)
    law = dm.controller.nominal_force_law() if dm.extended else dm.fullcar.law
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


def _eh_modes_check(config: CheckConfig, settings: CheckSettings) -> CheckResult:
    """Modes of the complete sampled loop with the EH actuators and the force loop.

    The nominal controller is linearised: at the robust law's initial state (ω̂ = 0,
    α̂ = α̂(0) = 0 by default) the FLS and robust terms and their first derivatives vanish,
    and the update of α̂ (through |φ|) is not differentiable there.
    """
    from ehas.design.fullcar.force_loop import PIForceLoop, for_plant
    from ehas.design.fullcar.rmpc import closed_loop_modes
    from ehas.design.fullcar.rmpc_paper import rmpc_controller
    from ehas.models.plant import Plant

    study = config.study
    plant = Plant(study.params, "eh")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        outer = rmpc_controller(study.params, robust=False, sample_time=study.control_dt,
                                design=config.design, check_modes=False)
    if study.force_loop == "pi":
        inner = PIForceLoop(study.params.hydraulics)
    else:
        from ehas.design.fullcar.force_fopid import default_force_fopid

        inner = default_force_fopid(study.params, dt=study.control_dt)
    try:
        modes = closed_loop_modes(for_plant(outer, plant, inner), plant,
                                  sample_time=study.control_dt,
                                  threshold=settings.min_damping, warn=False)
    except (DesignError, ParameterError) as exc:
        return CheckResult("internal_dynamics.eh", False, "error", f">= {settings.min_damping:g}",
                           str(exc))
    freq, zeta = modes.worst_mode
    detail = (f"EH plant + force loop + nominal law, sampled at {study.control_dt:g} s: worst "
              f"mode {freq:.4g} Hz, zeta = {zeta:.3g}; {len(modes.poorly_damped())} distinct "
              f"modes below {settings.min_damping:g}; max |z| = "
              f"{float(np.max(np.abs(modes.sampled_eigenvalues_z))):.4g}")
    return CheckResult("internal_dynamics.eh",
                       bool(modes.worst_damping >= settings.min_damping and modes.stable),
                       float(modes.worst_damping), f">= {settings.min_damping:g}", detail)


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
            res = CheckResult("t", False, math.inf, "", f"{type(exc).__name__}: {exc}")
        if worst is None or (not res.passed and worst.passed) or (
                res.passed == worst.passed and float(res.figure) > float(worst.figure)):
            worst, worst_v = res, v
    assert worst is not None  # 16 vertices were checked
    label = ", ".join(f"{k} x{f:.2f}" for k, f in worst_v.items())
    out.append(CheckResult("lyapunov.trajectory.perturbed", worst.passed, worst.figure,
                           worst.limit, f"worst of {2 ** len(ranges)} vertices ({label}): "
                           f"{worst.detail}"))
    return out


def _lmi_coordinates(dm: DesignModel) -> tuple[np.ndarray, str]:
    """(S, solver) of the LMI check: the closed loop is analysed as S A S⁻¹ (a similarity,
    which leaves every Lyapunov certificate intact).  A force-rate design carries its held
    forces as states: S expresses them in kN, and the SDP is solved by SCS, because CLARABEL
    fails numerically on that 18-state loop (measured: "solver error" at s = 0.1 to 1 in N
    and in kN, while SCS certifies s = 1, t* = −2.1e-4).  The interior test then checks the
    certificate with A from the model, so SCS's lower accuracy cannot pass a false one."""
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
        common = lyap.robust_lmi_margin(verts, s_max=settings.lmi_s_max, tol=settings.lmi_tol)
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


def constraint_results(metrics: Mapping[str, float | None], params: SuspensionParams,
                       scenario: str, settings: CheckSettings,
                       passive: Mapping[str, float | None] | None = None,
                       zero_demand: Mapping[str, float | None] | None = None
                       ) -> list[CheckResult]:
    """The four constraint checks of one run from its metrics (docs/conventions.md names).

    Road holding: on the bump the unloading ratio ``max_tyre_unload_ratio`` may exceed the
    passive car's (``passive``, its metrics) by ``bump_tyre_factor`` at most (without
    ``passive``: below 1); on a random road ``rms_tyre_load_ratio`` ≤ ``tyre_rms_limit``.
    ``zero_demand`` (the metrics of the same actuators commanded zero force) adds that
    run's figure to each detail, which tells a limit the actuators break by themselves from
    one the law breaks.
    """
    fmax = params.hydraulics.max_force
    if scenario.startswith("bump"):
        tyre_key, tyre_limit, tyre_rel = "max_tyre_unload_ratio", 1.0, "<"
        if passive is not None and passive.get("max_tyre_unload_ratio") is not None:
            tyre_limit = settings.bump_tyre_factor * float(passive["max_tyre_unload_ratio"])
            tyre_rel = "<="
    else:
        tyre_key, tyre_limit, tyre_rel = "rms_tyre_load_ratio", settings.tyre_rms_limit, "<="
    rows = [
        ("stroke", "max_stroke", settings.stroke_limit, "<=", "m"),
        ("tyre_load", tyre_key, tyre_limit, tyre_rel, "-"),
        ("force", "max_actuator_force", fmax, "<=", "N"),
        ("pressure_margin", "min_pressure_margin", 0.0, ">", "Pa"),
    ]
    out = []
    for label, key, limit, rel, unit in rows:
        value = metrics.get(key)
        name = f"constraints.{scenario}.{label}"
        if value is None or not math.isfinite(float(value)):
            out.append(CheckResult(name, False, "n/a", f"{rel} {limit:g} {unit}",
                                   f"{key} not available for this run"))
            continue
        v = float(value)
        ok = {"<=": v <= limit, "<": v < limit, ">": v > limit}[rel]
        detail = f"{key} = {v:.4g} {unit}"
        if label == "tyre_load" and key != "max_tyre_unload_ratio" \
                and metrics.get("max_tyre_unload_ratio") is not None:
            detail += f"; largest unloading {float(metrics['max_tyre_unload_ratio']):.4g}"
        if zero_demand is not None and zero_demand.get(key) is not None:
            detail += (f"; the actuators with zero force demand: "
                       f"{float(zero_demand[key]):.4g} {unit}")
        out.append(CheckResult(name, bool(ok), v, f"{rel} {limit:.4g} {unit}", detail))
    return out


def _run_scenario(config: CheckConfig, scenario: str, duration: float | None) -> Any:
    """The designed RMPC (through the EH actuators) on one scenario."""
    from ehas.design.fullcar.rmpc_paper import rmpc_controller
    from ehas.studies import run_one

    name = "rmpc" if config.robust else "rmpc-nominal"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        outer = rmpc_controller(config.study.params, robust=config.robust,
                                sample_time=config.study.control_dt, design=config.design)
    return run_one(name, scenario, config.study, duration=duration, outer=outer)


def _constraint_checks(config: CheckConfig, settings: CheckSettings, quick: bool
                       ) -> list[CheckResult]:
    out: list[CheckResult] = []
    for scenario in ("bump", "iso-C"):
        duration = None
        if quick:
            duration = min(2.0, config.study.bump_duration) if scenario.startswith(
                "bump") else min(
                5.0, config.study.iso_duration)
        try:
            run = _run_scenario(config, scenario, duration)
        except SimulationError as exc:
            out.append(CheckResult(f"constraints.{scenario}.run", False, "diverged",
                                   "a finite run", str(exc)[:300]))
            continue
        from ehas.design.fullcar.baselines import Passive
        from ehas.studies import run_one

        passive = run_one("passive", scenario, config.study, duration=duration).metrics
        # the same actuators and force loop, commanded zero force (the name picks the plant)
        zero = run_one("rmpc", scenario, config.study, duration=duration,
                       outer=Passive()).metrics
        out.extend(constraint_results(run.metrics, config.params, scenario, settings,
                                      passive, zero))
    return out


CodegenHook = Callable[[ca.Function, CheckSettings], CheckResult]
"""A generated-C equivalence check: (force law, settings) -> CheckResult."""


def default_codegen_check(law: ca.Function, settings: CheckSettings) -> CheckResult:
    """Export ``law`` to C (:mod:`ehas.design.codegen`), compile it and compare it with
    Python on random inputs: PASS if every output agrees within 1e-12 relative (the double
    build performs CasADi's operations in the same order; see
    :func:`~ehas.design.codegen.verify`).

    Random inputs: law state uniform in [−1, 1] per entry, body state and road uniform in
    ±(0.05 m, 0.03 rad, …) of the default region, from ``default_rng(settings.seed)``.
    """
    from ehas.design import codegen as cg

    half = np.asarray(settings.region_half_widths, dtype=float)

    def sample(rng: np.random.Generator) -> list[np.ndarray]:
        c = rng.uniform(-1.0, 1.0, law.size1_in(0))
        x = rng.uniform(-half[:14], half[:14])
        q = rng.uniform(-half[14:], half[14:])
        return [c, x, q]

    try:
        with tempfile.TemporaryDirectory(prefix="ehas-check-codegen-") as tmp:
            export = cg.export_c(law, Path(tmp) / "law",
                                 settings=cg.ExportSettings(name="ehas_check_law"))
            lib = cg.compile_shared(export)
            compiled = cg.load_compiled(lib, export.name)
            report = cg.verify(export.function, compiled, sample, n=settings.codegen_samples,
                               rtol=1e-12, seed=settings.seed, raise_on_fail=False)
    except (CodegenError, OSError) as exc:
        return CheckResult("codegen", False, "error", "<= 1e-12 relative", str(exc)[:300])
    return CheckResult("codegen", bool(report.passed), float(report.max_rel_error),
                       "<= 1e-12 relative", f"{report.n_samples} random inputs, max abs error "
                       f"{report.max_abs_error:.3g}, {export.n_instructions} instructions")


# --------------------------------------------------------------------------------------------
# Runner and output
# --------------------------------------------------------------------------------------------


def _as_config(config: object, design: object, robust: bool | None) -> CheckConfig:
    from ehas.design.fullcar.rmpc import FullCarDesign
    from ehas.design.fullcar.rmpc_paper import default_design
    from ehas.studies import StudyConfig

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


def run_checks(config: CheckConfig | Any = None, *, design: Any = None,
               robust: bool | None = None, quick: bool = False,
               settings: CheckSettings | None = None,
               codegen_check: CodegenHook | None = default_codegen_check,
               include_runs: bool = True) -> list[CheckResult]:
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
    codegen_check : callable or None
        The generated-C equivalence check, called with the controller's force law
        ``(law_state, body_state, road) -> (law_state_next, force)``; None leaves the check
        out of the results.
    include_runs : bool
        Run the constraint checks (closed-loop runs with the EH actuators).

    Returns
    -------
    list of CheckResult
    """
    cfg = _as_config(config, design, robust)
    st = settings or (CheckSettings.quick() if quick else CheckSettings())
    results: list[CheckResult] = []
    t0 = time.perf_counter()
    try:
        dm = build_design(cfg, st)
    except (DesignError, ParameterError) as exc:
        return [CheckResult("derivation", False, "error", "a law", str(exc))]
    law = dm.fullcar.law
    results.append(CheckResult("derivation", True, float(law.n_operations), "a law",
                               f"{type(dm.law).__name__}, {law.n_outputs} outputs, "
                               f"{law.n_operations} operations, derived in "
                               f"{time.perf_counter() - t0:.2f} s"))
    results.append(_degrees_check(cfg, dm))
    results.extend(_decoupling_checks(dm, st))
    results.append(_hurwitz_check(cfg, dm))
    results.append(_modes_check(dm, cfg, st))
    results.append(_eh_modes_check(cfg, st))
    if all(r >= 1 for r in law.relative_degrees) and law.hurwitz:
        results.extend(_lyapunov_checks(dm, cfg, st))
    else:
        results.append(CheckResult("lyapunov.constants", False, "n/a", "c1 > 0",
                                   "needs Hurwitz error dynamics and rho_i >= 1 for every "
                                   "output"))
    results.append(lyap.sampled_data_check(dm.law, dm.plant(cfg.params), cfg.study.control_dt))
    results.append(_lmi_check(dm, cfg, st, quick))
    if include_runs:
        results.extend(_constraint_checks(cfg, st, quick))
    if codegen_check is not None:
        results.append(codegen_check(dm.controller.force_law(), st))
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
