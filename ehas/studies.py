"""Studies: one run, the comparison of controllers, and the export of a controller's law.

A controller is given as

* a **name**: a registered one (:mod:`ehas.registry`; built in: ``passive``, ``skyhook``,
  ``lqr``, ``rmpc``, ``rmpc-nominal``, ``qp-mpc``, ``qp-mpc-preview``) or a
  ``package.module:callable`` reference, optionally with the sugar ``@ideal``;
* a **builder** ``builder(config, plant) -> controller``; or
* a **controller object**: a :class:`~ehas.solvers.block.Block`, either a force law
  ``(body_state, road) -> force`` (run through the force loop on the EH plant, alone on
  the ideal one) or a controller ``(plant_state, road[, road_ahead]) -> command``; a
  design that gives its block (a :class:`~ehas.solvers.protocol.ControllerDesign` with
  ``block()``: the built-in baselines, the RMPC and the spool-level RMPC).

Whatever is given, the simulator gets one controller block
(:func:`build_controller`).

Every active controller drives the EH actuators through the force loop
(:mod:`ehas.design.fullcar.force_loop`) unless the plant is ideal: ``plant="ideal"`` (or the
name's ``@ideal``).  ``passive`` is always the car on its springs and dampers alone.

Scenarios are names of :mod:`ehas.registry` (``bump``, ``iso-A`` … ``iso-H``, registered
ones, references); ``bump`` runs at the study's bump speed and length, every other one at
the random-road speed and length.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from ehas import budget, registry, report
from ehas.config import (
    COMPARED,
    StudyConfig,
    check_duration,
    check_speed,
    config_from_mapping,
    load_config,
    read_toml,
)
from ehas.design.codegen import (
    DAQP_VERSION,
    FIRST_MOVE_TOL_N,
    ExportSettings,
    SignalDoc,
    compile_daqp,
    compile_shared,
    export_c,
    export_daqp,
    float_rtol,
    load_compiled,
    load_ctypes,
    prepare_export_dir,
    verify,
    verify_daqp,
)
from ehas.design.fopid import FOPID
from ehas.design.fullcar.baselines import LQR, TUNED_LQR_WEIGHTS, Passive, stationary_rms
from ehas.design.fullcar.fault_monitor import trip_times
from ehas.design.fullcar.force_fopid import default_force_fopid
from ehas.design.fullcar.force_loop import ForceFeedback, PIForceLoop, for_plant
from ehas.design.fullcar.mpc import QPMPCController
from ehas.design.fullcar.rmpc import RMPCController
from ehas.design.fullcar.rmpc_paper import PaperRMPCController
from ehas.errors import CodegenError, ParameterError, SimulationError
from ehas.faults import FaultSpec, not_applicable, prepare_faulted_run
from ehas.limits import check_limits, mark_limits
from ehas.metrics import ride_metrics
from ehas.models.faults import N_ROAD
from ehas.models.params import SuspensionParams
from ehas.models.plant import Plant
from ehas.models.road import RoadProfile
from ehas.progress import Progress
from ehas.solvers.atomic import check_output_dir
from ehas.solvers.block import Block, CasadiBlock
from ehas.solvers.integrate import SimulationResult, controller_law, simulate
from ehas.solvers.protocol import ControllerDesign
from ehas.workers import RunsInterrupted, run_pooled

__all__ = ["StudyConfig", "CONTROLLER_NAMES", "SCENARIO_NAMES", "COMPARED", "ControllerSpec",
           "PlantSpec", "parse_controller", "make_road", "resolve_controller",
           "build_controller", "check_scenario",
           "run_one", "compare", "compare_and_report", "RunOutcome", "metrics_of", "lqr_bound",
           "load_study_config", "Progress", "read_config", "study_config_from_mapping",
           "operating_samples", "export_controller", "export_mpc", "mpc_sequence",
           "MPCSequence", "MPC_SEQUENCE_SCALE", "closed_loop_equivalence",
           "prepare_export_dir", "run_record", "run_records", "preflight", "FaultCase",
           "run_fault_case", "run_monitored", "fault_degradation", "fault_record",
           "FAULT_METRICS"]

CONTROLLER_NAMES: tuple[str, ...] = registry.controller_names()
"""The built-in controller names."""
SCENARIO_NAMES: tuple[str, ...] = registry.scenario_names()
"""The built-in scenario names."""

ControllerSpec = str | Callable[..., Any] | Any
"""A controller name or reference, a builder ``(config, plant) -> controller``, or a
controller object (module docstring)."""
PlantSpec = str | Plant | None
"""``"eh"``, ``"ideal"``, a :class:`~ehas.models.plant.Plant`, or None (by the name)."""


# --------------------------------------------------------------------------------------------
# Configuration (kept names: the reader itself is ehas.config)
# --------------------------------------------------------------------------------------------


def read_config(path: str | Path) -> dict[str, Any]:
    """Parse a TOML configuration file (:func:`ehas.config.read_toml`)."""
    return read_toml(path)


def study_config_from_mapping(data: Mapping[str, Any], *, source: str) -> StudyConfig:
    """The :class:`StudyConfig` of a parsed configuration document
    (:func:`ehas.config.config_from_mapping`)."""
    return config_from_mapping(data, source=source).study


def load_study_config(path: str | Path | None) -> StudyConfig:
    """The study settings of a configuration file (:func:`ehas.config.load_config`)."""
    return load_config(path).study


# --------------------------------------------------------------------------------------------
# Names, roads and controllers
# --------------------------------------------------------------------------------------------


def parse_controller(name: str) -> tuple[str, bool]:
    """Split ``"lqr@ideal"`` into ``("lqr", True)``; unknown names raise ParameterError."""
    parsed = registry.parse_controller(name)
    return parsed.base, parsed.ideal


def check_scenario(name: str) -> None:
    """Raise ParameterError unless ``name`` is a registered scenario or a reference."""
    registry.check_scenario(name)


def make_road(scenario: str, params: SuspensionParams, *, speed_kmh: float,
              duration: float, seed: int = 0, dt: float = 1e-4) -> RoadProfile:
    """The road of a named scenario at the four wheels."""
    return registry.build_road(scenario, params, speed_kmh=speed_kmh, duration=duration, seed=seed,
                      dt=dt)


def _force_feedback(config: StudyConfig, plant: Plant) -> ForceFeedback:
    if config.force_loop == "pi":
        return PIForceLoop(plant.params.hydraulics)
    return default_force_fopid(plant.params, dt=config.control_dt)


FORCE_LAW_PORTS = (frozenset({"body_state", "road"}), ("force",))
"""Inputs and outputs of a full-car force-law block."""


def _is_controller(obj: object) -> bool:
    """A built controller: a block, or a design that gives its block."""
    return isinstance(obj, (Block, ControllerDesign))


def _on_plant(built: Block | ControllerDesign, plant: Plant, config: StudyConfig, *,
              field: str) -> Block:
    """The controller block (``plant_state``, ``road`` -> ``command``) of a built
    controller on ``plant``: a force law runs through the force loop
    (:func:`~ehas.design.fullcar.force_loop.for_plant`), a controller block as it is."""
    block = built if isinstance(built, Block) else built.block()
    if (frozenset(block.input_names), block.output_names) == FORCE_LAW_PORTS:
        inner = None if plant.kind == "ideal" else _force_feedback(config, plant)
        return for_plant(block, plant, inner)
    if block.output_names == ("command",) and {"plant_state", "road"} <= set(
            block.input_names):
        return block
    raise ParameterError(f"{field}: block {block.name!r} has inputs "
                         f"{list(block.input_names)} and outputs {list(block.output_names)};"
                         " allowed: (body_state, road) -> force, or (plant_state, road"
                         "[, road_ahead]) -> command")


def _plant_for(config: StudyConfig, plant: PlantSpec, ideal: bool) -> Plant:
    if isinstance(plant, Plant):
        return Plant(plant.params, "ideal") if ideal else plant
    if plant is None:
        return Plant(config.params, "ideal" if ideal else "eh")
    if plant not in ("eh", "ideal"):
        raise ParameterError(f"plant = {plant!r}; allowed: 'eh', 'ideal' or a Plant")
    return Plant(config.params, "ideal" if ideal or plant == "ideal" else "eh")


def resolve_controller(controller: ControllerSpec, config: StudyConfig, *,
                       plant: PlantSpec = None, label: str | None = None,
                       field: str = "controller") -> tuple[Any, Plant, str]:
    """The built controller (before composition with the plant), its plant and its label.

    A name or a builder is built here (``builder(config, plant)``) and checked; an object
    is returned as it is.  See :func:`build_controller` for the arguments.
    """
    if isinstance(controller, str):
        parsed = registry.parse_controller(controller, field=field)
        ideal, builder, obj = parsed.ideal, parsed.builder, None
        label = label or controller
    elif _is_controller(controller):
        ideal, builder, obj = False, None, controller
        label = label or str(getattr(controller, "name", type(controller).__name__))
    elif callable(controller):
        ideal, builder, obj = False, controller, None
        label = label or getattr(controller, "__name__", "controller")
    else:
        raise ParameterError(f"{field} = {controller!r}: allowed: a controller name, a "
                             "builder (config, plant) -> controller, or a controller object")
    the_plant = _plant_for(config, plant, ideal)
    if obj is None:
        if isinstance(controller, str):  # a reference's exceptions become typed errors
            obj = registry.call_user_builder(controller, field, builder, config, the_plant)
        else:
            obj = builder(config, the_plant)  # type: ignore[misc]
        if not _is_controller(obj):
            raise ParameterError(f"{field} = {label!r}: its builder returned a "
                                 f"{type(obj).__name__}; allowed: a Block (ehas.solvers.block) "
                                 "or a design with block() "
                                 "(ehas.solvers.protocol.ControllerDesign)")
    return obj, the_plant, str(label)


def build_controller(controller: ControllerSpec, config: StudyConfig, *, outer: Any = None,
                     plant: PlantSpec = None, label: str | None = None,
                     field: str = "controller") -> tuple[Any, Plant]:
    """The simulator-ready controller and its plant.

    Parameters
    ----------
    controller : name, builder or controller object
        See the module docstring.
    config : StudyConfig
    outer : controller object, optional
        Replaces the named controller's own design (e.g. an RMPC with another
        :class:`~ehas.design.fullcar.rmpc.FullCarDesign`); the name still picks the plant
        (``@ideal`` or EH) and labels the run.
    plant : "eh", "ideal", Plant or None
        The plant of an active controller (``@ideal`` in a name asks for the ideal one;
        ``passive`` always runs on the ideal plant).  A Plant's parameters are used as
        they are.
    label : str, optional
        The run's name (default: the name, or the object's ``name``).
    field : str
        Names the argument in error messages.
    """
    if outer is not None:
        if isinstance(controller, str):
            parsed = registry.parse_controller(controller, field=field)
            the_plant = _plant_for(config, plant, parsed.ideal)
            label = label or controller
        else:
            the_plant = _plant_for(config, plant, False)
            label = label or str(getattr(outer, "name", "controller"))
        obj = outer
    else:
        obj, the_plant, label = resolve_controller(controller, config, plant=plant,
                                                   label=label, field=field)
    if isinstance(plant, Plant) and plant.params is not config.params:
        config = config.replace(params=plant.params)
    simulated = _on_plant(obj, the_plant, config, field=field)
    if not any(simulated is o for o in (controller, outer)):  # a user's object keeps its name
        simulated.name = label
    return simulated, the_plant


@dataclass
class RunOutcome:
    """One run: the simulation result and its metrics."""

    result: SimulationResult
    metrics: dict[str, float | None]


def preflight(config: StudyConfig, scenario: str, *, speed_kmh: float | None = None,
              duration: float | None = None, plant: PlantSpec = None,
              speed_field: str | None = None, duration_field: str | None = None
              ) -> tuple[float, float, Plant, RoadProfile]:
    """The checks of a run that need no controller, before any work: speed and duration
    in range, the integrator stable at ``plant_dt`` on the plant's fastest mode, memory
    within ``config.memory_budget_mb``, enough controller ticks, and a road that is not
    flat over the run (:mod:`ehas.budget`).

    Returns the speed [km/h], the duration [s], the plant the sizes were taken from and
    the road.
    """
    is_bump = scenario.startswith("bump")
    which = "bump" if is_bump else "iso"
    speed_field = speed_field or ("speed_kmh" if speed_kmh is not None
                                  else f"study.{which}_speed_kmh")
    duration_field = duration_field or ("duration" if duration is not None
                                        else f"study.{which}_duration")
    speed = check_speed(speed_kmh if speed_kmh is not None else (
        config.bump_speed_kmh if is_bump else config.iso_speed_kmh), speed_field)
    length = check_duration(duration if duration is not None else (
        config.bump_duration if is_bump else config.iso_duration), duration_field)
    sized = plant if isinstance(plant, Plant) else Plant(config.params, "eh")
    budget.require_rk4_stable(sized, config.plant_dt)
    budget.check_run(sized, duration=length, plant_dt=config.plant_dt,
                     control_dt=config.control_dt, budget_mb=config.memory_budget_mb,
                     duration_field=duration_field)
    road = make_road(scenario, sized.params, speed_kmh=speed, duration=length + 0.01,
                     seed=config.seed, dt=config.plant_dt)
    budget.check_road(road.at(np.arange(0.0, length, config.plant_dt)), scenario=scenario,
                      speed_kmh=speed, duration=length, speed_field=speed_field,
                      duration_field=duration_field)
    return speed, length, sized, road


def run_one(controller: ControllerSpec, scenario: str, config: StudyConfig | None = None, *,
            speed_kmh: float | None = None, duration: float | None = None,
            outer: Any = None, plant: PlantSpec = None,
            label: str | None = None, speed_field: str | None = None,
            duration_field: str | None = None, faults: Sequence[FaultSpec] = (),
            fault_field: str = "--fault") -> RunOutcome:
    """Run one controller on one scenario and compute its metrics.

    Parameters
    ----------
    controller : name, builder or controller object
        See the module docstring.
    scenario : str
        A scenario name or reference.
    config : StudyConfig, optional
        Default ``StudyConfig()``.
    speed_kmh, duration : float, optional
        Override the study's speed [km/h] and run length [s] of the scenario.
    outer, plant, label
        See :func:`build_controller`.
    speed_field, duration_field : str, optional
        Names of the speed and duration in error messages (e.g. ``--duration``).
    faults : sequence of FaultSpec, optional
        Faults acting together in this run (:mod:`ehas.faults`); each must apply to the
        run (``fault_field`` names them in the error otherwise).  Their sensor noise draws
        from ``config.fault_seed``.

    Notes
    -----
    Before any work, the run is checked by :mod:`ehas.budget`: its memory against
    ``config.memory_budget_mb``, at least ``MIN_TICKS`` controller ticks, a road that is
    not flat over the run, and RK4's stability at ``config.plant_dt``.
    """
    config = config or StudyConfig()
    registry.check_scenario(scenario)
    speed, length, sized, road = preflight(config, scenario, speed_kmh=speed_kmh,
                                           duration=duration, plant=plant,
                                           speed_field=speed_field,
                                           duration_field=duration_field)
    built, the_plant = build_controller(controller, config, outer=outer, plant=plant,
                                        label=label)
    return _run_built(built, the_plant, scenario, config, speed, length, sized, road,
                      tuple(faults), fault_field)


def run_monitored(controller: ControllerSpec, scenario: str, config: StudyConfig | None = None,
                  *, duration: float | None = None, label: str | None = None) -> RunOutcome:
    """A fault-free run of ``controller`` through the EH actuators with the valve fault
    monitor of ``config.fault_monitor`` in the loop, as every faulted run has it
    (:mod:`ehas.design.fullcar.fault_monitor`).  ``result.meta["monitor_trips"]`` says
    when a corner tripped (None: never); a fault-free run whose monitor never trips is the
    run without the monitor (the fault-free runs of ``compare``), which the tests check."""
    config = config or StudyConfig()
    registry.check_scenario(scenario)
    speed, length, sized, road = preflight(config, scenario, duration=duration, plant="eh")
    built, the_plant = build_controller(controller, config, plant="eh", label=label)
    if not config.fault_monitor.enabled:
        raise ParameterError("run_monitored: study.fault_monitor.enabled is False; allowed: "
                             "a study with the monitor on")
    return _run_built(built, the_plant, scenario, config, speed, length, sized, road, (),
                      "faults", monitor_only=True)


def _run_built(built: Block, the_plant: Plant, scenario: str, config: StudyConfig,
               speed: float, length: float, sized: Plant, road: RoadProfile,
               faults: tuple[FaultSpec, ...], fault_field: str, *,
               monitor_only: bool = False) -> RunOutcome:
    """The run of a built controller (after :func:`preflight`), with ``faults`` if any
    (``monitor_only``: none, but the valve fault monitor in the loop)."""
    budget.require_rk4_stable(the_plant, config.plant_dt)
    params = the_plant.params
    if params is not sized.params:
        road = make_road(scenario, params, speed_kmh=speed, duration=length + 0.01,
                         seed=config.seed, dt=config.plant_dt)
    if faults or monitor_only:
        setup = prepare_faulted_run(faults, the_plant, built, road,
                                    control_dt=config.control_dt, duration=length,
                                    seed=config.fault_seed, plant_dt=config.plant_dt,
                                    field=fault_field, monitor=config.fault_monitor)
        result = simulate(setup.plant, setup.controller, setup.road, config.simulation,
                          duration=length, x0=setup.x0)
        result.road = result.road[:, :N_ROAD]  # the road heights, not the fault channels
        result.meta["faults"] = [f.text for f in faults]
        if setup.monitored:  # when each corner's monitor tripped [s], None: never
            result.meta["monitor_trips"] = trip_times(result.time, result.commands)
    else:
        result = simulate(the_plant, built, road, config.simulation, duration=length)
    if isinstance(built, QPMPCController):
        result.meta.update(built.run_meta())  # qp_fallbacks, qp_statuses, ... (issue #13)
        built.inject_failures(())
    return RunOutcome(result, metrics_of(result, params, the_plant))


@dataclass
class FaultCase:
    """One controller on one scenario under one fault (:func:`run_fault_case`)."""

    fault: FaultSpec
    """The fault."""
    outcome: RunOutcome | None = None
    """The run, when it finished."""
    diverged: str | None = None
    """The simulator's message, when the run diverged (a NaN or a runaway)."""
    not_applicable: str | None = None
    """Why the fault does not apply to this controller (no run then)."""


def run_fault_case(controller: ControllerSpec, scenario: str, config: StudyConfig,
                   fault: FaultSpec, *, label: str | None = None, plant: PlantSpec = None,
                   duration: float | None = None) -> FaultCase:
    """Run ``controller`` on ``scenario`` under ``fault`` alone.

    A fault that does not apply (:func:`ehas.faults.not_applicable`) gives a case without a
    run; a run that diverges gives the simulator's message instead of raising, since a
    fault the controller cannot survive is a result.
    """
    speed, length, sized, road = preflight(config, scenario, plant=plant, duration=duration)
    obj, _, name = resolve_controller(controller, config, plant=plant, label=label)
    built, the_plant = build_controller(controller, config, outer=obj, plant=plant,
                                        label=name)
    reason = not_applicable(fault, the_plant, built, passive=isinstance(obj, Passive)
                            and the_plant.kind == "ideal")
    if reason is not None:
        return FaultCase(fault, not_applicable=reason)
    try:
        outcome = _run_built(built, the_plant, scenario, config, speed, length, sized, road,
                             (fault,), f"fault {fault.text}")
    except SimulationError as exc:
        return FaultCase(fault, diverged=" ".join(str(exc).split()))
    return FaultCase(fault, outcome)


def metrics_of(result: SimulationResult, params: SuspensionParams,
               plant: Plant) -> dict[str, float | None]:
    """The metrics of a run (names and units: ``docs/conventions.md``; pressure margin only
    for EH actuators)."""
    s = result.signals
    margin = None if plant.kind == "ideal" else s["pressure_margin"]
    steps = result.step_times if result.step_times.size else None
    out = ride_metrics(result.time, s["body_acc"], s["strokes"], s["tyre_loads"],
                       np.asarray(params.vehicle.static_tyre_loads()), s["forces"],
                       pressure_margin=margin, step_times=steps)
    out["clip_count"] = result.clip_count
    return out


def _controller_entries(controllers: Mapping[str, ControllerSpec] | Sequence[str]
                        ) -> dict[str, ControllerSpec]:
    if isinstance(controllers, Mapping):
        entries = dict(controllers)
        for label in entries:
            if not isinstance(label, str) or not label:
                raise ParameterError(f"controllers: label {label!r}; allowed: a non-empty "
                                     "string")
    elif isinstance(controllers, str) or not isinstance(controllers, Sequence):
        raise ParameterError(f"controllers = {controllers!r}: allowed: a mapping label -> "
                             "controller, or a list of names")
    else:
        entries = {}
        for i, name in enumerate(controllers):
            if not isinstance(name, str):
                raise ParameterError(f"controllers[{i}] = {name!r}: allowed: a name; give "
                                     "objects as a mapping label -> controller")
            entries[name] = name
    if not entries:
        raise ParameterError("controllers: empty; allowed: at least one controller")
    return entries


def _portable(spec: ControllerSpec) -> bool:
    """True when a worker process can rebuild the controller from its name alone."""
    if not isinstance(spec, str):
        return False
    base = spec.rpartition("@")[0] if "@" in spec else spec
    return registry.is_builtin(base) or registry.is_reference(base)


def compare(config: StudyConfig | None = None, progress: Progress | None = None, *,
            controllers: Mapping[str, ControllerSpec] | Sequence[str] | None = None,
            plant: PlantSpec = None, scenarios: Sequence[str] | None = None,
            failures: dict[str, dict[str, str]] | None = None,
            faulted: dict[str, dict[str, dict[str, FaultCase]]] | None = None
            ) -> dict[str, dict[str, RunOutcome]]:
    """Run every controller on every scenario, and under each of ``config.faults`` alone.

    SIGINT or SIGTERM raises :class:`~ehas.workers.RunsInterrupted` carrying the finished
    runs; a run whose worker process died twice is left out of the result and its reason
    put in ``failures`` (``{scenario: {label: reason}}``) when given (:mod:`ehas.workers`).

    Parameters
    ----------
    config : StudyConfig, optional
        Default ``StudyConfig()``; its ``controllers`` and ``scenarios`` unless given here.
    progress : Progress, optional
    controllers : mapping or sequence, optional
        ``{label: controller}`` (names, builders or objects, module docstring), or a list
        of names, e.g. ``{"mine": my_block, "lqr": "lqr"}``.
    plant : "eh", "ideal", Plant or None
        The plant of every active controller (see :func:`build_controller`).
    scenarios : sequence of str, optional
    faulted : dict, optional
        Filled with the faulted runs, ``{scenario: {fault text: {label: FaultCase}}}``
        (every controller but ``passive`` under each fault of ``config.faults``; a fault
        that does not apply, or a run that diverges, is a :class:`FaultCase` too).

    Returns
    -------
    dict
        ``{scenario: {label: RunOutcome}}``; ``passive`` is always included, as the
        reference of the % changes.  Runs given by built-in names or references go to
        ``config.processes`` worker processes (compiled artefacts are shared through the
        on-disk cache); builders, objects and names registered from Python run in this
        process.
    """
    config = config or StudyConfig()
    progress = progress or Progress(False)
    entries = _controller_entries(config.controllers if controllers is None else controllers)
    entries = {"passive": "passive", **entries} if "passive" not in entries else entries
    scenario_list = tuple(config.scenarios if scenarios is None else scenarios)
    if not scenario_list or isinstance(scenarios, str):
        raise ParameterError(f"scenarios = {scenarios!r}: allowed: a non-empty list of "
                             "scenario names")
    for i, name in enumerate(scenario_list):
        registry.check_scenario(name, field=f"scenarios[{i}]")
    for name in scenario_list:  # every refusal before the first run
        preflight(config, name, plant=plant)
    jobs: list[tuple[str, ...]] = [(scenario, label) for scenario in scenario_list
                                   for label in entries]
    faults = {f.text: f for f in config.faults}
    jobs += [(scenario, label, text) for scenario in scenario_list for text in faults
             for label in entries if entries[label] != "passive"]
    out: dict[str, dict[str, RunOutcome]] = {s: {} for s in scenario_list}
    progress.plan(len(jobs), "compare")
    portable_scenarios = all(registry.SCENARIOS.is_builtin(s) or registry.is_reference(s)
                             for s in scenario_list)
    pooled = [job for job in jobs if portable_scenarios and _portable(entries[job[1]])
              and not isinstance(plant, Plant)]
    results: dict[tuple[str, ...], Any] = {}

    def run(job: tuple[str, ...]) -> Any:
        scenario, label = job[:2]
        if len(job) == 3:
            return run_fault_case(entries[label], scenario, config, faults[job[2]],
                                  label=label, plant=plant)
        return run_one(entries[label], scenario, config, plant=plant, label=label)

    def stage(job: tuple[str, ...]) -> str:
        return f"{job[0]}: {job[1]}" + (f" under {job[2]}" if len(job) == 3 else "")

    if config.processes == 1 or len(pooled) <= 1:
        pooled = []
    try:
        for job in jobs:
            if job not in pooled:
                with progress.stage(stage(job)):
                    results[job] = run(job)
    except KeyboardInterrupt:
        raise RunsInterrupted(f"interrupted: {len(results)} of {len(jobs)} runs finished",
                              results, len(jobs)) from None
    if pooled:
        # longest first (Python-loop OSQP runs on the random road), so the pool packs well
        def cost(job: tuple[str, ...]) -> tuple[bool, bool]:
            return (not str(entries[job[1]]).startswith("qp-mpc"), job[0] == "bump")

        def done(key: Any) -> None:
            progress.advance(stage(key))

        def pool_job(job: tuple[str, ...]) -> tuple[Any, ...]:
            scenario, label = job[:2]
            if len(job) == 3:
                return (job, run_fault_case, (entries[label], scenario, config,
                                              faults[job[2]]), {"plant": plant, "label": label})
            return (job, run_one, (entries[label], scenario, config),
                    {"plant": plant, "label": label})

        pool_jobs = [pool_job(job) for job in sorted(pooled, key=cost)]
        pooled_out = run_pooled(pool_jobs, workers=config.processes, on_done=done,
                                total=len(jobs), finished=results)
        results.update(pooled_out.results)
        for key, reason in pooled_out.failed.items():
            progress.advance(f"{stage(key)} failed: {reason}")
            if failures is not None:
                failures.setdefault(key[0], {})[stage(key).split(": ", 1)[1]] = reason
    progress.close()
    for job in jobs:  # keep the order of the tables
        if job in results and len(job) == 2:
            out[job[0]][job[1]] = results[job]
        elif job in results and faulted is not None:
            faulted.setdefault(job[0], {}).setdefault(job[2], {})[job[1]] = results[job]
    mark_limits(out, config.params)
    if faulted is not None:
        for scenario, by_fault in faulted.items():
            passive = out[scenario].get("passive")
            reference = None if passive is None else passive.metrics
            for cases in by_fault.values():
                for case in cases.values():
                    if case.outcome is not None:
                        verdict = check_limits(case.outcome.metrics, config.params, scenario,
                                               reference)
                        case.outcome.metrics["limits_ok"] = verdict.limits_ok
                        case.outcome.metrics["broken_limits"] = list(verdict.broken_limits)
    return out


_RUN_RECORD_KEYS = ("loop", "compile", "compile_reason", "clip_count", "faults",
                    "monitor_trips")


def run_record(outcome: RunOutcome) -> dict[str, Any]:
    """The solver figures of one run, for every JSON result: the loop (compiled or
    Python), how the plant was compiled, the count of clipped command samples, the faults
    of a faulted run and when its valve fault monitor tripped each corner, and every
    solver figure the controller put in the run's meta (``qp_*``: QP fallbacks, statuses,
    iterations; any ``*fallback*`` or ``*status*`` key)."""
    meta = outcome.result.meta
    record: dict[str, Any] = {"clip_count": int(outcome.result.clip_count)}
    for key, value in meta.items():
        if key in _RUN_RECORD_KEYS or key.startswith("qp_") or "fallback" in key \
                or "status" in key:
            record[key] = report.clean_json(value)
    return record


def run_records(outcomes: Mapping[str, Mapping[str, RunOutcome]]
                ) -> dict[str, dict[str, dict[str, Any]]]:
    """:func:`run_record` of every run, ``{scenario: {label: record}}``."""
    return {s: {c: run_record(o) for c, o in runs.items()} for s, runs in outcomes.items()}


def lqr_bound(config: StudyConfig, scenario: str) -> dict[str, float] | None:
    """The LQR stationary RMS (the yardstick) on an ISO scenario, ``None`` for others."""
    if not (scenario.startswith("iso-") and registry.SCENARIOS.is_builtin(scenario)):
        return None
    # the same weights as the compared ``lqr`` (ehas.builtins)
    lqr = LQR(config.params, TUNED_LQR_WEIGHTS, sample_time=config.control_dt, discrete=False)
    rms = stationary_rms(config.params, lqr.gain, scenario.split("-", 1)[1],
                         config.iso_speed_kmh / 3.6)
    return {k: rms[k] for k in ("rms_heave_acc", "rms_pitch_acc", "rms_roll_acc")}


def compare_and_report(config: StudyConfig, out_dir: Path, progress: Progress | None = None,
                       *, plots: bool = True,
                       controllers: Mapping[str, ControllerSpec] | Sequence[str] | None = None,
                       plant: PlantSpec = None, scenarios: Sequence[str] | None = None,
                       option: str = "--out") -> tuple[dict[str, Any], str]:
    """Run :func:`compare`, write ``results.json``, ``report.md`` and the figures.

    ``out_dir`` is checked writable before any run (``option`` names it in the
    :class:`~ehas.errors.ParameterError`); every file goes through a temporary file and an
    atomic rename, ``results.json`` before the figures.  On SIGINT or SIGTERM the finished
    runs are written to ``results.json`` (``meta.interrupted``) and
    :class:`~ehas.workers.RunsInterrupted` is raised again.

    Returns the JSON document and the text of the tables.
    """
    progress = progress or Progress(False)
    out_dir = check_output_dir(out_dir, option=option)  # before any run
    failures: dict[str, dict[str, str]] = {}
    faulted: dict[str, dict[str, dict[str, FaultCase]]] = {}
    try:
        outcomes = compare(config, progress, controllers=controllers, plant=plant,
                           scenarios=scenarios, failures=failures, faulted=faulted)
    except RunsInterrupted as stop:
        # what finished is written at once; no figures
        finished: dict[str, dict[str, RunOutcome]] = {}
        for key, outcome in stop.finished.items():
            if len(key) == 2:  # the fault-free runs (a faulted one needs its reference)
                finished.setdefault(key[0], {})[key[1]] = outcome
        done = {s: {c: o.metrics for c, o in runs.items()} for s, runs in finished.items()}
        meta = report.run_meta(params=config.params.name, seed=config.seed,
                               interrupted=True, finished_runs=len(stop.finished),
                               total_runs=stop.total, runs=run_records(finished))
        report.write_json(report.results_dict(done, meta), out_dir / "results.json",
                          option=option)
        raise
    labels = list(_controller_entries(config.controllers if controllers is None
                                      else controllers))
    metrics = {s: {c: o.metrics for c, o in runs.items()} for s, runs in outcomes.items()}
    bounds: dict[str, dict[str, float]] = {}
    for scenario in metrics:
        bound = lqr_bound(config, scenario)
        if bound is not None:
            bounds[scenario] = bound
    extras = {s: {"LQR stationary bound (continuous LQR, linear model, exact Lyapunov)": b}
              for s, b in bounds.items()}
    meta = report.run_meta(params=config.params.name, seed=config.seed,
                           controllers=labels, scenarios=list(outcomes),
                           bump_speed_kmh=config.bump_speed_kmh,
                           iso_speed_kmh=config.iso_speed_kmh,
                           iso_duration=config.iso_duration, bump_duration=config.bump_duration,
                           force_loop=config.force_loop, lqr_stationary_bound=bounds,
                           runs=run_records(outcomes), failed_runs=failures)
    doc = report.results_dict(metrics, meta)
    fault_docs = {s: {text: fault_record(cases, metrics[s]) for text, cases in by_fault.items()}
                  for s, by_fault in faulted.items()}
    for scenario, by_fault in fault_docs.items():
        doc["scenarios"][scenario]["faults"] = by_fault
    if config.faults:
        doc["meta"]["faults"] = {f.text: f.describe() for f in config.faults}
        doc["meta"]["fault_seed"] = config.fault_seed
    # the results first: a figure that fails later cannot lose the runs
    report.write_json(doc, out_dir / "results.json", option=option)
    figures: list[Path] = []
    if plots and report.plots_enabled():
        with progress.stage("figures"):
            for scenario, runs in outcomes.items():
                figures += report.plot_scenario(runs, scenario, out_dir)
    intro = (f"Parameters: `{config.params.name}`; road seed {config.seed}; active controllers "
             "run through the EH actuators and the force loop unless marked `@ideal`. "
             "Numbers: [results.json](results.json).")
    text = report.write_compare_report(out_dir, metrics, intro=intro, figures=figures,
                                       extras=extras, faults=fault_docs)
    return doc, text


FAULT_METRICS = ("peak_heave_acc", "peak_pitch_acc", "peak_roll_acc", "rms_heave_acc",
                 "rms_pitch_acc", "rms_roll_acc", "max_stroke", "max_tyre_unload_ratio",
                 "rms_tyre_load_ratio", "max_actuator_force", "min_pressure_margin")
"""The metrics whose change against the fault-free run ``degradation_pct`` gives."""


def fault_degradation(faulted: Mapping[str, Any], fault_free: Mapping[str, Any]
                      ) -> dict[str, float | None]:
    """Percent change of each of :data:`FAULT_METRICS` under a fault against the fault-free
    run of the same controller and scenario (None where undefined: a zero or missing
    reference)."""
    return {k: report.change_or_none(faulted.get(k), fault_free.get(k)) for k in FAULT_METRICS}


def fault_record(cases: Mapping[str, FaultCase], fault_free: Mapping[str, Mapping[str, Any]]
                 ) -> dict[str, Any]:
    """The JSON record of one fault on one scenario: per controller the faulted metrics,
    ``limits_ok``, ``broken_limits`` and ``degradation_pct`` against its fault-free run; a
    diverged run as ``{"diverged": message, "limits_ok": false, "broken_limits":
    ["stable"]}``; ``not_applicable`` with the reasons."""
    controllers: dict[str, Any] = {}
    skipped: dict[str, str] = {}
    description = ""
    for label, case in cases.items():
        description = case.fault.describe()
        if case.not_applicable is not None:
            skipped[label] = case.not_applicable
        elif case.outcome is None:
            controllers[label] = {"diverged": case.diverged, "limits_ok": False,
                                  "broken_limits": ["stable"]}
        else:
            m = dict(case.outcome.metrics)
            m["degradation_pct"] = fault_degradation(m, fault_free.get(label, {}))
            m["run"] = run_record(case.outcome)
            controllers[label] = report.clean_json(m)
    return {"description": description, "controllers": controllers,
            "not_applicable": skipped}


# --------------------------------------------------------------------------------------------
# Export
# --------------------------------------------------------------------------------------------


def _law_samples(controller: Block, plant: Plant, config: StudyConfig, *, n: int, seed: int,
                 duration: float) -> list[list[np.ndarray]]:
    law = controller_law(controller)
    road = make_road("bump", plant.params, speed_kmh=config.bump_speed_kmh,
                     duration=duration + 0.01, dt=config.plant_dt)
    result = simulate(plant, controller, road, config.simulation, duration=duration)
    c = controller.initial_state()
    law_states = np.empty((result.time.size, c.size))
    for k in range(result.time.size):
        law_states[k] = c
        c = np.array(law(c, result.states[k], result.road[k])[0]).reshape(-1)
    rng = np.random.default_rng(seed)
    blocks = [law_states, result.states, result.road]
    spans = [np.ptp(b, axis=0) if b.shape[1] else np.zeros(0) for b in blocks]
    picks = rng.integers(0, result.time.size, n)
    return [[b[i] + 0.1 * s * rng.uniform(-1, 1, s.size) for b, s in zip(blocks, spans,
                                                                        strict=True)]
            for i in picks]


def operating_samples(name: ControllerSpec, config: StudyConfig, *, n: int = 1000,
                      seed: int = 0, duration: float = 1.0) -> list[list[np.ndarray]]:
    """Law inputs (law state, plant state, road) from the operating region of a controller.

    The region is sampled where the law really runs: a bump run records the triples, and
    each sample is a recorded triple (at a random tick) perturbed by ±10 % of each signal's
    recorded range, so that states never visited together are also covered.
    """
    controller, plant = build_controller(name, config)
    return _law_samples(controller, plant, config, n=n, seed=seed, duration=duration)


def export_controller(name: ControllerSpec, out_dir: Path, config: StudyConfig, *,
                      precision: str = "double", compile_and_verify: bool = True,
                      n_verify: int = 1000, plant: PlantSpec = None,
                      force: bool = False) -> dict[str, Any]:
    """Export a controller's CasADi law as C, then compile it and verify it against Python.

    The controller is built once; the samples of the verification and the closed-loop
    comparison reuse it.  The export folder follows the rules of
    :mod:`ehas.design.codegen.folders` (``force`` allows a non-empty folder the export did
    not create).  It carries the law's initial state (``initial_state.csv``), 20
    operating-region example inputs and the Python twin's outputs at them (``make
    check``).  Returns a summary: files, ``.c`` size, operation count, work sizes and, when
    compiled, the verification figures.  Raises :class:`~ehas.errors.CodegenError` on a
    missing compiler, a compile error or a failed verification.
    """
    # the design and the force loop are kept here, so that their states can be named
    outer, the_plant, label = resolve_controller(name, config, plant=plant)
    inner = None if the_plant.kind == "ideal" else _force_feedback(config, the_plant)
    controller, the_plant = build_controller(name, config, outer=outer, plant=the_plant,
                                             label=label)
    if isinstance(controller, QPMPCController):
        if precision != "double":
            raise ParameterError(f"precision = {precision!r}: the QP-MPC's DAQP route is "
                                 "exported in double only")
        return export_mpc(controller, the_plant, out_dir, config, label=label,
                          compile_and_verify=compile_and_verify, force=force)
    if not controller.exportable:
        raise ParameterError(
            f"controller {label!r} has no CasADi law to export; a QP-MPC exports its DAQP "
            "route (ehas.design.codegen.export_daqp)")
    law = controller_law(controller, state_names=("law_state", "law_state_next"))
    cname = "ehas_" + "".join(ch if ch.isalnum() else "_" for ch in label)
    units = ", ".join(f"{s} [{u}]" for s, u in zip(the_plant.state_names,
                                                   the_plant.state_units, strict=True))
    state_doc = "controller states (force-loop filters, adaptive weights)"
    if the_plant.kind == "ideal":
        command_unit, command_doc = "N", "actuator force per corner FL, FR, RL, RR"
    else:
        h = the_plant.params.hydraulics
        command_unit = "-"
        command_doc = (f"normalised valve command per corner FL, FR, RL, RR (1 = rated "
                       f"command), clipped to ±{h.command_limit:g}; spool position = "
                       f"{h.valve_gain:g} m per unit command")
    spec_in = [("law_state", law.size1_in(0), "-", state_doc),
               ("plant_state", the_plant.n_states, "SI", f"measured plant state: {units}"),
               ("road", 4, "m", "road heights under the wheels FL, FR, RL, RR")]
    spec_out = [("law_state_next", law.size1_out(0), "-", "next " + state_doc),
                ("command", 4, command_unit, command_doc)]
    # a memoryless law has an empty state, which needs no documentation row
    inputs = [SignalDoc(*spec) for spec in spec_in if spec[1] > 0]
    outputs = [SignalDoc(*spec) for spec in spec_out if spec[1] > 0]
    samples = _law_samples(controller, the_plant, config, n=n_verify, seed=0, duration=1.0)
    example = np.array([np.concatenate(s) for s in samples[:20]])
    x0 = np.asarray(controller.initial_state(), float).reshape(-1)
    settings = ExportSettings(name=cname, precision=precision)
    export = export_c(law, out_dir, settings=settings, inputs=inputs, outputs=outputs,
                      example_inputs_csv=example, initial_state=x0,
                      state_names=_law_state_names(outer, inner, x0.size), force=force)
    summary: dict[str, Any] = {
        "controller": label, "c_file": str(export.c_file), "header": str(export.h_file),
        "c_size_bytes": export.c_size_bytes, "n_instructions": export.n_instructions,
        "work": {"sz_arg": export.sz_arg, "sz_res": export.sz_res, "sz_iw": export.sz_iw,
                 "sz_w": export.sz_w}, "precision": precision}
    if compile_and_verify:
        library = compile_shared(export, settings=settings)
        compiled = load_ctypes(library, cname)
        rtol = 1e-12 if precision == "double" else float_rtol(export.function)
        # against the law as given (CasADi VM), not the function the exporter prepared
        checked = verify(export.reference, compiled, samples, rtol=rtol)
        summary.update(library=str(library), verified_samples=checked.n_samples,
                       max_abs_error=checked.max_abs_error,
                       max_rel_error=checked.max_rel_error, rtol=rtol)
        if precision == "double":
            summary["closed_loop_max_state_error"] = _closed_loop_error(
                controller, the_plant, config, load_compiled(library, cname))
    return summary


MPC_SEQUENCE_SCALE = 2.5
"""Scale of the second verification sequence of a QP-MPC export: the recorded states and
roads times 2.5 (the linear QP's data scale), so that the soft stroke and tyre limits are
active (as in ``tests/design/test_fullcar_mpc.py``)."""


@dataclass(frozen=True)
class MPCSequence:
    """The inputs of every MPC solve of closed-loop runs, in order."""

    states: np.ndarray
    """Measured states (steps, nx) as the MPC got them."""
    roads: np.ndarray
    """Road heights (steps, nq) [m]."""
    previews: list[np.ndarray] | None
    """Road previews (N+1, nq) per step, with preview; else None."""

    def scaled(self, factor: float) -> MPCSequence:
        """States, roads and previews times ``factor``."""
        return MPCSequence(self.states * factor, self.roads * factor,
                           None if self.previews is None else
                           [p * factor for p in self.previews])


def mpc_sequence(controller: QPMPCController, plant: Plant, config: StudyConfig, *,
                 runs: Sequence[tuple[str, float]] = (("bump", 1.0), ("iso-C", 1.0))
                 ) -> MPCSequence:
    """Record the inputs of every MPC solve of ``controller`` on closed-loop runs.

    Each ``(scenario, duration)`` of ``runs`` is run by :func:`run_one` with the
    controller itself on ``plant``; its MPC's ``solve`` is wrapped for the run, so the record holds
    exactly the measured state, road and preview that the controller solved.
    """
    mpc = controller.mpc
    calls: list[tuple[np.ndarray, np.ndarray, np.ndarray | None]] = []
    original = mpc.solve

    def recording(x0: np.ndarray, q0: np.ndarray, q_preview: np.ndarray | None = None,
                  u_prev: np.ndarray | None = None, fail_status: str | None = None) -> Any:
        calls.append((np.array(x0, dtype=float), np.array(q0, dtype=float),
                      None if q_preview is None else np.array(q_preview, dtype=float)))
        return original(x0, q0, q_preview=q_preview, u_prev=u_prev, fail_status=fail_status)

    mpc.solve = recording  # type: ignore[method-assign]
    try:
        for scenario, duration in runs:
            run_one(controller, scenario, config, duration=duration, plant=plant)
    finally:
        del mpc.solve
    previews = None if calls[0][2] is None else [c[2] for c in calls]
    return MPCSequence(np.array([c[0] for c in calls]), np.array([c[1] for c in calls]),
                       previews)


def export_mpc(controller: QPMPCController, plant: Plant, out_dir: Path,
               config: StudyConfig, *,
               label: str = "qp-mpc", compile_and_verify: bool = True,
               force: bool = False) -> dict[str, Any]:
    """Export a QP-MPC's shipped DAQP route as C, compile it and verify it (one summary).

    The QP is the controller's own (:func:`~ehas.design.codegen.export_daqp` reads it).
    The verification (:func:`~ehas.design.codegen.verify_daqp`) runs the compiled step
    beside the controller's Python route on the MPC inputs of 1 s bump and 1 s ISO-C
    closed-loop runs (:func:`mpc_sequence`), then on the same sequence scaled by
    :data:`MPC_SEQUENCE_SCALE` (soft limits active): first move within 1e-6 N, equal
    active sets and fallbacks.

    Raises
    ------
    ParameterError
        The controller is on the OSQP route (``MPCSettings(solver="osqp")``): its QP is
        not exported here (``ehas.design.codegen.export_osqp`` takes a QP's data).
    CodegenError
        No compiler, a compile error, or a failed verification.
    """
    mpc = controller.mpc
    if mpc.settings.solver != "daqp":
        raise ParameterError(f"MPCSettings.solver = {mpc.settings.solver!r}: ehas codegen "
                             "exports the shipped 'daqp' route; for OSQP's embedded code of "
                             "a QP use ehas.design.codegen.export_osqp")
    cname = "ehas_" + "".join(ch if ch.isalnum() else "_" for ch in label)
    export = export_daqp(mpc, out_dir, prefix=cname, force=force)
    summary: dict[str, Any] = {
        "controller": label, "route": "daqp (dense, warm-started working set)",
        "daqp_version": DAQP_VERSION, "out_dir": str(export.out_dir),
        "files": list(export.files), "n_variables": export.n, "n_constraints": export.m,
        "n_theta": export.n_theta, "horizon": export.data.horizon,
        "iteration_cap": int(export.data.settings["iter_limit"]),
        "time_budget_s": export.data.time_budget, "precision": "double"}
    if not compile_and_verify:
        return summary
    library = compile_daqp(export)
    seq = mpc_sequence(controller, plant, config)
    reports = {}
    for key, s in (("recorded", seq), ("scaled", seq.scaled(MPC_SEQUENCE_SCALE))):
        r = verify_daqp(export, mpc, s.states, s.roads, previews=s.previews)
        reports[key] = {"steps": r.n_steps, "max_first_move_error_N": r.max_first_move_error,
                        "active_set_mismatches": r.active_set_mismatches,
                        "fallback_mismatches": r.fallback_mismatches,
                        "fallbacks": r.fallbacks, "timing_steps": r.timing_steps,
                        "iterations_equal": r.iterations_equal,
                        "iterations_max_c": r.iterations_max[0],
                        "iterations_max_python": r.iterations_max[1],
                        "soft_active_steps": r.soft_active_steps,
                        "c_step_median_s": float(np.median(r.step_times))}
    summary.update(library=str(library), first_move_tol_N=FIRST_MOVE_TOL_N,
                   verification=reports)
    return summary


_CORNERS = ("FL", "FR", "RL", "RR")


def _law_state_names(outer: Any, inner: Any, n_states: int) -> list[str]:
    """A name for every element of a controller's law state, for the exported README.

    A controller's state is the force law's (``outer``; for the robust RMPC: the FLS
    weights ω̂, channel by channel and rule by rule, then the robust gains α̂) followed by
    the force loop's (``inner``; for the FOPID, per corner: integral-path filter states,
    derivative-path filter states, the anti-windup memory).  A state this function does not
    know is ``law_state[k]``.
    """
    inner_names: list[str] = []
    if isinstance(inner, FOPID) and inner.n_channels == len(_CORNERS) \
            and inner.states_per_channel == 2 * (len(inner.sos_i) + len(inner.sos_d)) + 1:
        sos_i, sos_d = inner.sos_i, inner.sos_d
        for corner in _CORNERS:
            inner_names += [f"force_loop.{corner}.integral[{k}]" for k in range(2 * len(sos_i))]
            inner_names += [f"force_loop.{corner}.derivative[{k}]"
                            for k in range(2 * len(sos_d))]
            inner_names.append(f"force_loop.{corner}.anti_windup")
    elif inner is not None:
        inner_names = [f"force_loop[{k}]" for k in range(np.asarray(inner.initial_state()).size)]
    n_outer = n_states - len(inner_names)
    rmpc = outer if isinstance(outer, (RMPCController, PaperRMPCController)) else None
    robust = None if rmpc is None else rmpc.robust_law
    outer_names: list[str] = []
    # a force-rate RMPC (ehas.design.fullcar.rmpc_paper) carries its four held forces first
    held = 4 if rmpc is not None and rmpc.design.level == "force-rate" else 0
    if held:
        outer_names += [f"held_force.{corner}" for corner in _CORNERS]
    if robust is not None and robust.n_adaptive_states == n_outer - held:
        m = len(robust.P_matrices)
        if robust.use_fls:
            outer_names += [f"fls_weight.channel{i}.rule{j}" for i in range(m)
                            for j in range(robust.n_rules)]
        if robust.use_robust:
            outer_names += [f"robust_gain.channel{i}" for i in range(m)]
    elif robust is None and held and n_outer == held:
        pass
    else:
        outer_names = [f"force_law_state[{k}]" for k in range(max(n_outer, 0))]
    names = outer_names + inner_names
    if len(names) != n_states or len(set(names)) != n_states:
        return [f"law_state[{k}]" for k in range(n_states)]
    return names


def _external_block(law: ca.Function, like: Block) -> Block:
    """The controller block ``like`` with its law replaced by a compiled (generated-C)
    function of the same signature."""
    return CasadiBlock(law, like.inputs, like.outputs, like.sample_time,
                       x0=like.initial_state(), name=f"{like.name} (generated C)")


def _closed_loop_error(controller: Any, plant: Plant, config: StudyConfig,
                       compiled_law: ca.Function, *, duration: float = 1.0,
                       tol: float = 1e-9) -> float:
    road = make_road("bump", plant.params, speed_kmh=config.bump_speed_kmh,
                     duration=duration + 0.01, dt=config.plant_dt)
    # the VM loop calls the generated library directly (a native loop cannot embed it)
    settings = dataclasses.replace(config.simulation, compile="vm")
    python_run = simulate(plant, controller, road, settings, duration=duration)
    c_run = simulate(plant, _external_block(compiled_law, controller), road, settings,
                     duration=duration)
    scale = np.maximum(np.ptp(python_run.states, axis=0), 1e-12)
    error = float(np.max(np.abs(c_run.states - python_run.states) / scale))
    if not error <= tol:
        raise CodegenError(f"closed-loop bump run with the generated C law of "
                           f"{controller.name!r} departs from the Python run by {error:.3g} "
                           f"of the state range (allowed {tol:g})")
    return error


def closed_loop_equivalence(name: ControllerSpec, config: StudyConfig,
                            compiled_law: ca.Function, *, duration: float = 1.0,
                            tol: float = 1e-9) -> float:
    """Max state difference, relative to each state's range, between a bump run driven by
    the generated C law and one driven by the Python (CasADi) law.

    Both runs use the same compiled plant; the laws perform the same floating-point
    operations, so the trajectories agree to rounding.  ``tol`` (1e-9 of the range) leaves
    room for the growth of last-bit differences through the lightly damped hydraulic modes
    over ``duration``.  Raises :class:`~ehas.errors.CodegenError` beyond it.
    """
    controller, plant = build_controller(name, config)
    return _closed_loop_error(controller, plant, config, compiled_law, duration=duration,
                              tol=tol)

