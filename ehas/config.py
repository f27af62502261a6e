"""One configuration reader: the ``[params] [study] [design] [check]`` tables of a TOML file.

Every command reads its configuration through :func:`load_config`
(``docs/reference/configuration.md`` lists every key)::

    preset = "alleyne-hedrick"   # or in [params]; the parameter tables of
    [vehicle]                    # ehas.models.params.load_params ([vehicle], [hydraulics]),
    sprung_mass = 1600.0         # also accepted as [params.vehicle], [params.hydraulics]
    [study]                      # StudyConfig: controllers, scenarios, speeds, seed, ...
    controllers = ["passive", "lqr", "mypkg.designs:build"]
    [design]                     # the full-car RMPC design that ehas check checks
    horizon = 4.89
    [check]                      # CheckSettings: samples, seeds, limits of ehas check
    n_samples = 400
    [faults]                     # faults as scenarios (ehas.faults, docs/howto/faults.md)
    run = ["stuck-spool:fl@0.4"] # each fault a scenario of compare (together in simulate)
    check = ["supply-drop@0.3=0.5"]  # the single faults of ehas check ([] for none)
    seed = 0                     # seed of the sensor noise

Input is strict: a boolean is never a number, seeds and counts are integers, a number
outside its range is refused with the range, an integer beyond 2**53 anywhere is refused
(it cannot be represented as a float), an empty list of controllers or scenarios is
refused, and a file that is not UTF-8 or not TOML is refused naming the file.  Each
refusal is a :class:`~ehas.errors.ParameterError` naming the file, the key, the value and
what is allowed.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ehas.design.fullcar.fault_monitor import FaultMonitorSettings
from ehas.design.fullcar.rmpc import FullCarDesign
from ehas.design.fullcar.rmpc_paper import (
    FORCE_OUTPUTS,
    PAPER_OUTPUTS,
    default_design,
    paper_design,
)
from ehas.errors import ParameterError
from ehas.faults import DEFAULT_CHECK_FAULTS, FaultSpec, parse_faults
from ehas.models.params import DEFAULT_PRESET, SuspensionParams, load_preset, params_from_mapping
from ehas.registry import check_scenario, parse_controller
from ehas.solvers.integrate import SimulationSettings
from ehas.validation import in_range, integer_in_range, positive, shown

__all__ = ["StudyConfig", "CheckSettings", "Configuration", "COMPARED", "OUTPUT_SETS",
           "MAX_CONTROL_ORDER", "MAX_HORIZON", "MAX_INTEGER", "SPEED_RANGE_KMH",
           "DURATION_RANGE", "read_toml", "load_config", "config_from_mapping",
           "study_from_table", "design_from_table", "check_settings_from_table",
           "faults_from_table",
           "check_speed", "check_duration", "check_seed"]

MAX_INTEGER = 2 ** 53
"""Largest integer magnitude accepted anywhere in a configuration (exact as a float)."""
MAX_CONTROL_ORDER = 5
"""Largest control order r of ``[design]``: at r = 6 the predictive cost's Hessian of the
default design is singular to double precision (condition 1.7e13), and the exact Chen
gains of a large r take minutes (r = 1000 hangs)."""
MAX_HORIZON = 100.0
"""Longest prediction horizon T [s] of ``[design]`` (the tuned one is 4.89 s; beyond
about 1e150 s the gains' T powers overflow)."""
SPEED_RANGE_KMH = (0.0, 250.0)
"""Open-closed range (low, high] of a vehicle speed [km/h]."""
DURATION_RANGE = (0.0, 3600.0)
"""Open-closed range (low, high] of a run length [s]."""
_SEED_MAX = 2 ** 63 - 1

COMPARED: tuple[str, ...] = ("passive", "skyhook", "lqr", "rmpc", "rmpc-nominal", "qp-mpc",
                             "qp-mpc-preview", "skyhook@ideal", "lqr@ideal", "rmpc@ideal",
                             "rmpc-nominal@ideal", "qp-mpc@ideal", "qp-mpc-preview@ideal")
"""What ``ehas compare`` runs by default: every built-in controller through the EH
actuators, and every active one with ideal actuators too."""

OUTPUT_SETS: Mapping[str, tuple[str, ...]] = {
    "paper": PAPER_OUTPUTS + FORCE_OUTPUTS,
    "default": ("z", "theta", "phi", "deflection_1", "deflection_2", "deflection_3",
                "deflection_4"),
    "deflections": ("deflection_1", "deflection_2", "deflection_3", "deflection_4"),
    "body": ("z", "theta", "phi"),
}
"""Named output choices of the ``[design]`` table."""


# --------------------------------------------------------------------------------------------
# Strict scalar checks (shared by the dataclasses, the tables and the CLI)
# --------------------------------------------------------------------------------------------


def _checked(check: Any, owner: str, name: str, value: Any, *args: Any, source: str = "",
             **kwargs: Any) -> Any:
    """``check(owner, name, value, *args, **kwargs)``, an :mod:`ehas.validation` check,
    whose message shows a boolean as the TOML file wrote it (``true``) and starts with
    ``source: `` when given."""
    try:
        return check(owner, name, value, *args, **kwargs)
    except ParameterError as exc:
        text = str(exc)
        if isinstance(value, bool):
            text = text.replace(f"= {value!r} (", f"= {str(value).lower()} (", 1)
        raise ParameterError(f"{source}: {text}" if source else text) from None


def check_speed(value: object, name: str = "speed_kmh") -> float:
    """A vehicle speed [km/h] in :data:`SPEED_RANGE_KMH` (booleans and strings refused)."""
    return _checked(in_range, "", name, value, *SPEED_RANGE_KMH, low_open=True, unit="km/h")


def check_duration(value: object, name: str = "duration") -> float:
    """A run length [s] in :data:`DURATION_RANGE` (booleans and strings refused)."""
    return _checked(in_range, "", name, value, *DURATION_RANGE, low_open=True, unit="s")


def check_seed(value: object, name: str = "seed") -> int:
    """A seed of ``numpy.random.default_rng``: an integer in [0, 2**63 - 1]."""
    return _checked(integer_in_range, "", name, value, 0, _SEED_MAX)


def _names(name: str, value: object, kind: str) -> tuple[str, ...]:
    if isinstance(value, str) or not isinstance(value, Sequence):
        raise ParameterError(f"{name} = {value!r}: allowed: a non-empty list of {kind} names")
    if not value:
        raise ParameterError(f"{name} = []: allowed: a non-empty list of {kind} names")
    for i, item in enumerate(value):
        if not isinstance(item, str):
            raise ParameterError(f"{name}[{i}] = {item!r}: allowed: a {kind} name (a string)")
    return tuple(value)


# --------------------------------------------------------------------------------------------
# Settings
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class StudyConfig:
    """Settings of a study: parameters, scenarios, controllers and numerics."""

    params: SuspensionParams = field(default_factory=lambda: load_preset(DEFAULT_PRESET))
    """Vehicle and actuator parameters."""
    controllers: tuple[str, ...] = COMPARED
    """Controllers to compare: registered names or ``module:callable`` references, each
    may carry ``@ideal``."""
    scenarios: tuple[str, ...] = ("bump", "bump-paper", "iso-C")
    """Scenarios to run: registered names or ``module:callable`` references."""
    bump_speed_kmh: float = 20.0
    """Speed over the bump [km/h]."""
    bump_duration: float = 3.0
    """Length of the bump run [s]."""
    iso_speed_kmh: float = 72.0
    """Speed on the random road (and on every scenario but ``bump``) [km/h]."""
    iso_duration: float = 20.0
    """Length of the random-road run (and of every scenario but ``bump``) [s]."""
    seed: int = 0
    """Seed of the random road."""
    plant_dt: float = 1e-4
    """Plant RK4 step [s]."""
    control_dt: float = 1e-3
    """Controller tick [s]."""
    force_loop: str = "auto"
    """Force feedback of the EH loop: ``"fopid"``, ``"pi"``, or ``"auto"`` (FOPID)."""
    processes: int = 2
    """Worker processes of :func:`ehas.studies.compare` (runs are independent; 1 runs
    in-process)."""
    memory_budget_mb: float = 4096.0
    """Largest estimated memory of one run [MiB]; a run above it is refused before it
    starts (:mod:`ehas.budget`, ``docs/howto/robust-runs.md``)."""
    compile: str = "auto"
    """Closed-loop code: ``"auto"`` (native code when a C compiler exists), ``"native"`` or
    ``"vm"`` (CasADi virtual machine: no compile, about 3x slower per simulated second;
    the better choice when every run has new parameters, as in a Monte Carlo sweep)."""
    faults: tuple[FaultSpec, ...] = ()
    """Faults as scenarios (``[faults] run``, ``--fault``; :mod:`ehas.faults`): compare runs
    every controller under each one alone, besides the fault-free run; simulate applies
    them together."""
    fault_seed: int = 0
    """Seed of the sensor noise of the faults (``[faults] seed``, ``--fault-seed``)."""
    fault_monitor: FaultMonitorSettings = field(default_factory=FaultMonitorSettings)
    """The valve fault monitor and its safe state in every faulted run through the EH
    actuators (``[faults] monitor``, ``monitor_threshold``, ``monitor_confirm_time``;
    :mod:`ehas.design.fullcar.fault_monitor`)."""

    def __post_init__(self) -> None:
        if not isinstance(self.params, SuspensionParams):
            raise ParameterError(f"study.params: got {type(self.params).__name__}; allowed: "
                                 "SuspensionParams")
        for name in ("bump_speed_kmh", "iso_speed_kmh"):
            check_speed(getattr(self, name), f"study.{name}")
        for name in ("bump_duration", "iso_duration"):
            check_duration(getattr(self, name), f"study.{name}")
        object.__setattr__(self, "controllers",
                           _names("study.controllers", self.controllers, "controller"))
        object.__setattr__(self, "scenarios",
                           _names("study.scenarios", self.scenarios, "scenario"))
        for i, name in enumerate(self.controllers):
            parse_controller(name, field=f"study.controllers[{i}]")
        for i, name in enumerate(self.scenarios):
            check_scenario(name, field=f"study.scenarios[{i}]")
        check_seed(self.seed, "study.seed")
        _checked(in_range, "study", "plant_dt", self.plant_dt, 1e-7, 2e-3, low_open=True,
                 unit="s")
        _checked(in_range, "study", "control_dt", self.control_dt, 1e-7, 1.0, low_open=True,
                 unit="s")
        if self.force_loop not in ("auto", "fopid", "pi"):
            raise ParameterError(f"study.force_loop = {self.force_loop!r}; allowed: 'auto', "
                                 "'fopid', 'pi'")
        SimulationSettings(plant_dt=self.plant_dt, control_dt=self.control_dt,
                           compile=self.compile)
        _checked(integer_in_range, "study", "processes", self.processes, 1, 256)
        _checked(in_range, "study", "memory_budget_mb", self.memory_budget_mb, 0.0, 1e9,
                 low_open=True, unit="MiB")
        object.__setattr__(self, "faults", parse_faults(self.faults, field="faults.run"))
        check_seed(self.fault_seed, "faults.seed")
        if not isinstance(self.fault_monitor, FaultMonitorSettings):
            raise ParameterError(f"study.fault_monitor: got {type(self.fault_monitor).__name__}"
                                 "; allowed: FaultMonitorSettings")

    @property
    def simulation(self) -> SimulationSettings:
        """The simulator settings of this study."""
        return SimulationSettings(plant_dt=self.plant_dt, control_dt=self.control_dt,
                                  compile=self.compile)

    def replace(self, **changes: Any) -> StudyConfig:
        """A copy with ``changes`` (validated again)."""
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class CheckSettings:
    """Numerical settings of :func:`ehas.checks.run_checks` (print an instance to see them
    explained); the ``[check]`` table sets any of them."""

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
    """Suspension stroke limit [m] (``docs/theory/equations.md``, constraints)."""
    tyre_rms_limit: float = 1.0 / 3.0
    """Road holding on the random road: RMS(F_dyn)/F_static at every wheel must not exceed
    this.  The model's constraint asks the dynamic tyre load to stay below the static
    load; on a random road the largest value of a record is not a property of the design
    (for a Gaussian load it grows like σ√(2 ln(ν D)) with the record length D, so any
    design fails a long enough run), so the limit is read as the usual 3σ rule of vehicle
    dynamics: with σ ≤ F_static/3 the load stays below static 99.87 % of the time.  The
    largest unloading of the run is printed beside it."""
    bump_tyre_factor: float = 1.1
    """Road holding on the bump: the unloading may exceed passive's by this factor at most.
    The point-contact tyre sees the bump edge sharply and the passive car itself unloads
    to 1.15 on the default bump, so an absolute limit of 1 would fail every controller,
    passive included."""
    codegen_samples: int = 200
    """Random states of the generated-C comparison."""

    def __post_init__(self) -> None:
        owner = "CheckSettings"
        for name in ("n_samples", "codegen_samples", "lmi_interior_samples"):
            _checked(integer_in_range, owner, name, getattr(self, name), 1, 10 ** 7)
        check_seed(self.seed, "CheckSettings.seed")
        for name, n, low, high in (("region_half_widths", 18, 0.0, math.inf),
                                   ("trajectory_x0", 3, -math.inf, math.inf),
                                   ("trajectory_road", 4, -math.inf, math.inf),
                                   ("ranges", 4, 0.0, 1.0)):
            value = getattr(self, name)
            if isinstance(value, str) or not isinstance(value, Sequence) or len(value) != n:
                raise ParameterError(f"{owner}.{name} = {shown(value)}: allowed {n} numbers")
            # ranges are relative half-ranges in (0, 1); half-widths are >= 0
            open_ends = name == "ranges"
            object.__setattr__(self, name, tuple(
                _checked(in_range, owner, f"{name}[{i}]", v, low, high, low_open=open_ends,
                         high_open=open_ends) for i, v in enumerate(value)))
        for name in ("force_half_width", "trajectory_duration", "lmi_s_max", "lmi_tol",
                     "cond_limit", "stroke_limit", "tyre_rms_limit", "bump_tyre_factor"):
            _checked(positive, owner, name, getattr(self, name))
        check_duration(self.trajectory_duration, "CheckSettings.trajectory_duration")
        _checked(in_range, owner, "lmi_s_max", self.lmi_s_max, 0.0, 1.0 / max(self.ranges),
                 low_open=True, high_open=True)  # every factor 1 - s r of the box stays > 0
        _checked(in_range, owner, "min_damping", self.min_damping, 0.0, 1.0)

    @classmethod
    def quick(cls, **changes: Any) -> CheckSettings:
        """Fewer samples, shorter runs, a coarser bisection (then ``changes``)."""
        base: dict[str, Any] = {"n_samples": 400, "trajectory_duration": 1.0, "lmi_tol": 0.25,
                                "codegen_samples": 50}
        base.update(changes)
        return cls(**base)


@dataclass(frozen=True)
class Configuration:
    """Everything a configuration file says: study, design and check settings.

    This is also what :func:`ehas.checks.run_checks` checks (``CheckConfig`` is this
    class).
    """

    study: StudyConfig = field(default_factory=StudyConfig)
    """Parameters, scenarios, durations, numerics (``[params]`` and ``[study]``)."""
    design: FullCarDesign = field(default_factory=default_design)
    """The full-car RMPC design (``[design]``; default the force-rate design on the paper's
    outputs, :func:`~ehas.design.fullcar.rmpc_paper.paper_design`)."""
    robust: bool = True
    """Check the law with the FLS and robust terms (``rmpc``) or without
    (``rmpc-nominal``)."""
    declared_degrees: tuple[int, ...] | None = None
    """Relative degrees the design assumes (None: 2 per displacement-type output, 0 per
    acceleration)."""
    source: str = "defaults"
    """Where the configuration came from."""
    check: Mapping[str, Any] = field(default_factory=dict)
    """The ``[check]`` table: :class:`CheckSettings` fields set by the file (applied over
    the full or the quick settings by :meth:`check_settings`)."""
    controller: str | None = None
    """``[check] controller``: a controller name or ``module:callable`` reference that
    ``ehas check`` checks instead of the RMPC design (:func:`ehas.checks.run_checks`)."""
    check_faults: tuple[FaultSpec, ...] = DEFAULT_CHECK_FAULTS
    """``[faults] check``: the single faults under which ``ehas check`` runs the checked
    controller (one ``fault.*`` row each; :data:`~ehas.faults.DEFAULT_CHECK_FAULTS`)."""

    @property
    def params(self) -> SuspensionParams:
        """The parameter set."""
        return self.study.params

    def check_settings(self, *, quick: bool = False) -> CheckSettings:
        """The check settings: the full or quick defaults with the ``[check]`` table over
        them."""
        return CheckSettings.quick(**self.check) if quick else CheckSettings(**self.check)


# --------------------------------------------------------------------------------------------
# Reader
# --------------------------------------------------------------------------------------------


def read_toml(path: str | Path) -> dict[str, Any]:
    """Parse a TOML file; unreadable, non-UTF-8 or invalid files raise ParameterError."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ParameterError(f"cannot read config {str(path)!r}: "
                             f"{exc.strerror or exc}") from exc
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ParameterError(f"config {str(path)!r} is not UTF-8 text (byte {exc.start}: "
                             f"{raw[exc.start:exc.start + 1]!r}); allowed: a UTF-8 TOML "
                             "file") from exc
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"config {str(path)!r} is not valid TOML: {exc}") from exc


def _screen_integers(value: object, where: str, source: str) -> None:
    """Refuse any integer beyond :data:`MAX_INTEGER` anywhere in the document."""
    if isinstance(value, bool):
        return
    if isinstance(value, int):
        if abs(value) > MAX_INTEGER:
            raise ParameterError(f"{source}: {where} is an integer of {len(str(abs(value)))} "
                                 f"digits; allowed: magnitude <= 2**53 ({MAX_INTEGER})")
    elif isinstance(value, Mapping):
        for k, v in value.items():
            _screen_integers(v, f"{where}.{k}" if where else str(k), source)
    elif isinstance(value, list):
        for i, v in enumerate(value):
            _screen_integers(v, f"{where}[{i}]", source)


def _table(data: Mapping[str, Any], name: str, source: str) -> Mapping[str, Any]:
    table = data.get(name, {})
    if not isinstance(table, Mapping):
        raise ParameterError(f"{source}: [{name}] must be a table, got {table!r}")
    return table


def _unknown(table: Mapping[str, Any], allowed: set[str], prefix: str, source: str) -> None:
    for key in table:
        if key not in allowed:
            raise ParameterError(f"{source}: unknown key {prefix}.{key}; allowed keys are "
                                 f"{sorted(allowed)}")


def study_from_table(params: SuspensionParams, table: Mapping[str, Any], *,
                     source: str, faults: Mapping[str, Any] | None = None) -> StudyConfig:
    """A :class:`StudyConfig` from parameters and a ``[study]`` table (and the study's
    fields of the ``[faults]`` table, :func:`faults_from_table`)."""
    allowed = {f.name for f in dataclasses.fields(StudyConfig)} - {"params", "faults",
                                                                   "fault_seed",
                                                                   "fault_monitor"}
    _unknown(table, allowed, "study", source)
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in table.items()}
    try:
        return StudyConfig(params=params, **values, **(faults or {}))
    except ParameterError as exc:
        raise ParameterError(f"{source}: {exc}") from exc


_FAULT_KEYS = {"run", "check", "seed", "monitor", "monitor_threshold",
               "monitor_confirm_time"}


def faults_from_table(table: Mapping[str, Any], *, source: str
                      ) -> tuple[dict[str, Any], tuple[FaultSpec, ...]]:
    """Parse a ``[faults]`` table: ``run`` (a list of faults :data:`~ehas.faults.GRAMMAR`),
    ``check`` (the same; default :data:`~ehas.faults.DEFAULT_CHECK_FAULTS`) and ``seed``
    (the sensor noise).  Returns the :class:`StudyConfig` fields (``faults``,
    ``fault_seed``) and the check's faults."""
    _unknown(table, _FAULT_KEYS, "faults", source)
    try:
        study: dict[str, Any] = {}
        if "run" in table:
            study["faults"] = parse_faults(table["run"], field="faults.run")
        if "seed" in table:
            study["fault_seed"] = check_seed(table["seed"], "faults.seed")
        monitor = {key: table[f"monitor_{key}" if key != "enabled" else "monitor"]
                   for key in ("enabled", "threshold", "confirm_time")
                   if (f"monitor_{key}" if key != "enabled" else "monitor") in table}
        if monitor:
            study["fault_monitor"] = _monitor_settings(monitor)
        check = (parse_faults(table["check"], field="faults.check") if "check" in table
                 else DEFAULT_CHECK_FAULTS)
    except ParameterError as exc:
        raise ParameterError(f"{source}: {exc}") from exc
    return study, check


def _monitor_settings(values: Mapping[str, Any]) -> FaultMonitorSettings:
    try:
        return FaultMonitorSettings(**values)
    except ParameterError as exc:
        text = str(exc).replace("FaultMonitorSettings.enabled", "faults.monitor").replace(
            "FaultMonitorSettings.", "faults.monitor_")
        raise ParameterError(text) from exc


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


_DESIGN_KEYS = {"level", "horizon", "control_order", "outputs", "robust", "output_weights",
                "input_weight", "relative_degrees"}


def design_from_table(table: Mapping[str, Any], *, source: str = "[design]"
                      ) -> tuple[FullCarDesign, bool, tuple[int, ...] | None]:
    """Parse a ``[design]`` table into (FullCarDesign, robust, declared degrees)."""
    if not isinstance(table, Mapping):
        raise ParameterError(f"{source}: [design] must be a table, got {table!r}")
    _unknown(table, _DESIGN_KEYS, "design", source)
    # no [design] table: the default design; a table without ``level``: the force level
    if not table:
        return default_design(), True, None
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
    if "horizon" in table:
        kwargs["horizon"] = _checked(in_range, "design", "horizon", table["horizon"], 0.0,
                                     MAX_HORIZON, low_open=True, unit="s", source=source)
    if "control_order" in table:
        kwargs["control_order"] = _checked(integer_in_range, "design", "control_order",
                                           table["control_order"], 0, MAX_CONTROL_ORDER,
                                           source=source)
    if "input_weight" in table:
        w = table["input_weight"]
        if isinstance(w, bool) or not isinstance(w, int | float):
            raise ParameterError(f"{source}: design.input_weight = {w!r}; allowed: a number "
                                 ">= 0")
        kwargs["input_weight"] = w
    if "output_weights" in table:
        weights = table["output_weights"]
        if not isinstance(weights, list) or any(
                isinstance(v, bool) or not isinstance(v, int | float) for v in weights):
            raise ParameterError(f"{source}: design.output_weights = {weights!r}; allowed: a "
                                 f"list of {len(outputs)} numbers >= 0")
        kwargs["output_weights"] = tuple(weights)
    elif outputs not in (OUTPUT_SETS["default"], paper.outputs) or (
            level == "force" and outputs == paper.outputs):
        kwargs["output_weights"] = None
    robust = table.get("robust", True)
    if not isinstance(robust, bool):
        raise ParameterError(f"{source}: design.robust = {robust!r}; allowed: true or false")
    declared = table.get("relative_degrees")
    if declared is not None:
        if isinstance(declared, int) and not isinstance(declared, bool):
            declared = (declared,) * len(outputs)
        if (not isinstance(declared, list | tuple) or len(declared) != len(outputs)
                or not all(isinstance(d, int) and not isinstance(d, bool) and 0 <= d <= 20
                           for d in declared)):
            raise ParameterError(f"{source}: design.relative_degrees = {declared!r}; "
                                 f"allowed: one integer in [0, 20] or {len(outputs)} of them")
        declared = tuple(declared)
    try:
        design = FullCarDesign(**kwargs)
    except ParameterError as exc:
        raise ParameterError(f"{source}: {exc}") from exc
    return design, robust, declared


def check_settings_from_table(table: Mapping[str, Any], *, source: str) -> dict[str, Any]:
    """Validate a ``[check]`` table (fields of :class:`CheckSettings`, and ``controller``);
    returns the settings' values."""
    allowed = {f.name for f in dataclasses.fields(CheckSettings)} | {"controller"}
    _unknown(table, allowed, "check", source)
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in table.items()
              if k != "controller"}
    try:
        CheckSettings(**values)
        CheckSettings.quick(**values)
    except ParameterError as exc:
        raise ParameterError(f"{source}: {exc}".replace("CheckSettings.", "check.")) from exc
    return values


def _params(data: Mapping[str, Any], source: str) -> SuspensionParams:
    """The parameter set: top-level ``preset``/``[vehicle]``/``[hydraulics]`` or the same
    keys inside ``[params]`` (not both)."""
    top = {k: data[k] for k in ("preset", "vehicle", "hydraulics") if k in data}
    if "params" in data:
        table = _table(data, "params", source)
        if top:
            raise ParameterError(f"{source}: parameters given both in [params] and at the top "
                                 f"level ({', '.join(sorted(top))}); allowed: one of the two")
        top = dict(table)
    return params_from_mapping(top, source=source)


_TABLES = {"params", "preset", "vehicle", "hydraulics", "study", "design", "check", "faults"}


def config_from_mapping(data: Mapping[str, Any], *, source: str) -> Configuration:
    """A :class:`Configuration` from a parsed TOML document (see the module docstring)."""
    _screen_integers(data, "", source)
    for key in data:
        if key not in _TABLES:
            raise ParameterError(f"{source}: unknown key {key!r}; allowed top-level keys are "
                                 f"{sorted(_TABLES)}")
    params = _params(data, source)
    fault_fields, check_faults = faults_from_table(_table(data, "faults", source),
                                                   source=source)
    study = study_from_table(params, _table(data, "study", source), source=source,
                             faults=fault_fields)
    design, robust, declared = design_from_table(_table(data, "design", source),
                                                 source=source)
    check_table = _table(data, "check", source)
    check = check_settings_from_table(check_table, source=source)
    controller = check_table.get("controller")
    if controller is not None:
        if not isinstance(controller, str):
            raise ParameterError(f"{source}: check.controller = {controller!r}; allowed: a "
                                 "controller name or a 'package.module:callable' reference")
        parse_controller(controller, field=f"{source}: check.controller")
    return Configuration(study, design, robust, declared, source, check, controller,
                         check_faults)


def load_config(path: str | Path | None) -> Configuration:
    """Read a configuration file; ``None`` gives the defaults.

    Raises
    ------
    ParameterError
        Unreadable, non-UTF-8 or invalid TOML; unknown keys; bad values (each naming the
        file and the key).
    """
    if path is None:
        return Configuration()
    path = Path(path)
    config = config_from_mapping(read_toml(path), source=path.name)
    return dataclasses.replace(config, source=str(path))
