"""Named scenarios, named controllers and the comparison study.

Scenario names (docs/conventions.md): ``bump`` (the paper's road test: one triangular bump
per track, docs/theory/equations.md §3), ``bump-paper`` (a two-track bump fitted to the
passive peaks of the paper's Table 4, :data:`~ehas.models.road.PAPER_BUMP`) and ``iso-A`` …
``iso-H`` (random road of that ISO 8608 class).

Controller names: ``passive``, ``skyhook``, ``lqr``, ``rmpc``, ``rmpc-nominal``,
``qp-mpc`` and ``qp-mpc-preview``.  Every active controller drives the EH actuators through
the force loop (:mod:`ehas.design.fullcar.force_loop`); append ``@ideal`` for ideal force
actuators.  ``passive`` is always the car on its springs and dampers alone.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
import tomllib
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ehas.errors import ParameterError
from ehas.metrics import ride_metrics
from ehas.models.params import (
    DEFAULT_PRESET,
    SuspensionParams,
    load_preset,
    params_from_mapping,
)
from ehas.models.plant import Plant
from ehas.models.road import (
    ISO8608_CLASSES,
    RoadProfile,
    bump_road,
    iso8608_road,
    paper_bump_road,
)
from ehas.solvers.integrate import SimulationResult, SimulationSettings, simulate
from ehas.solvers.protocol import CasadiLawController

__all__ = ["StudyConfig", "CONTROLLER_NAMES", "SCENARIO_NAMES", "parse_controller",
           "make_road", "build_controller", "check_scenario", "run_one", "compare", "RunOutcome",
           "load_study_config", "Progress", "COMPARED", "read_config",
           "study_config_from_mapping"]

CONTROLLER_NAMES: tuple[str, ...] = ("passive", "skyhook", "lqr", "rmpc", "rmpc-nominal",
                                     "qp-mpc", "qp-mpc-preview")
COMPARED: tuple[str, ...] = CONTROLLER_NAMES + tuple(
    f"{n}@ideal" for n in CONTROLLER_NAMES if n != "passive")
"""What ``ehas compare`` runs by default: every controller through the EH actuators, and
every active one with ideal actuators too."""
SCENARIO_NAMES: tuple[str, ...] = ("bump", "bump-paper") + tuple(
    f"iso-{c}" for c in ISO8608_CLASSES)


class Progress:
    """Stage timing lines on stderr (``stage … done in 0.8 s``); silent when disabled."""

    def __init__(self, enabled: bool = True, stream: Any = None) -> None:
        self.enabled = enabled
        self.stream = stream or sys.stderr

    @contextmanager
    def stage(self, label: str) -> Iterator[None]:
        start = time.perf_counter()
        if self.enabled:
            print(f"stage {label} …", end="", file=self.stream, flush=True)
        try:
            yield
        except BaseException:
            if self.enabled:
                print(" failed", file=self.stream, flush=True)
            raise
        if self.enabled:
            print(f" done in {time.perf_counter() - start:.1f} s", file=self.stream, flush=True)


@dataclass(frozen=True)
class StudyConfig:
    """Settings of a study: parameters, scenarios, controllers and numerics."""

    params: SuspensionParams = field(default_factory=lambda: load_preset(DEFAULT_PRESET))
    """Vehicle and actuator parameters."""
    controllers: tuple[str, ...] = COMPARED
    """Controllers to compare (each may carry ``@ideal``)."""
    scenarios: tuple[str, ...] = ("bump", "iso-C")
    """Scenarios to run."""
    bump_speed_kmh: float = 20.0
    """Speed over the bump [km/h]."""
    bump_duration: float = 3.0
    """Length of the bump run [s]."""
    iso_speed_kmh: float = 72.0
    """Speed on the random road [km/h]."""
    iso_duration: float = 20.0
    """Length of the random-road run [s]."""
    seed: int = 0
    """Seed of the random road."""
    plant_dt: float = 1e-4
    """Plant RK4 step [s]."""
    control_dt: float = 1e-3
    """Controller tick [s]."""
    force_loop: str = "auto"
    """Force feedback of the EH loop: ``"fopid"``, ``"pi"``, or ``"auto"`` (FOPID)."""
    processes: int = 2
    """Worker processes of :func:`compare` (runs are independent; 1 runs in-process)."""

    def __post_init__(self) -> None:
        for name in ("bump_speed_kmh", "bump_duration", "iso_speed_kmh", "iso_duration"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ParameterError(f"study.{name} must be > 0, got {value!r}")
        for name in self.controllers:
            parse_controller(name)
        for name in self.scenarios:
            check_scenario(name)
        if self.force_loop not in ("auto", "fopid", "pi"):
            raise ParameterError(f"study.force_loop = {self.force_loop!r}; allowed: 'auto', "
                                 "'fopid', 'pi'")
        SimulationSettings(plant_dt=self.plant_dt, control_dt=self.control_dt)
        if isinstance(self.processes, bool) or not isinstance(self.processes, int) \
                or self.processes < 1:
            raise ParameterError(f"study.processes must be an integer >= 1, got "
                                 f"{self.processes!r}")

    @property
    def simulation(self) -> SimulationSettings:
        return SimulationSettings(plant_dt=self.plant_dt, control_dt=self.control_dt)

    def replace(self, **changes: Any) -> StudyConfig:
        return dataclasses.replace(self, **changes)


def read_config(path: str | Path) -> dict[str, Any]:
    """Parse a TOML configuration file; unreadable or invalid files raise ParameterError."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except OSError as exc:
        raise ParameterError(f"cannot read config {str(path)!r}: {exc.strerror}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"config {str(path)!r} is not valid TOML: {exc}") from exc


def study_config_from_mapping(data: Mapping[str, Any], *, source: str) -> StudyConfig:
    """A :class:`StudyConfig` from parameter tables and an optional ``[study]`` table."""
    data = dict(data)
    study = data.pop("study", {})
    if not isinstance(study, Mapping):
        raise ParameterError(f"{source}: [study] must be a table")
    params = params_from_mapping(data, source=source)
    allowed = {f.name for f in dataclasses.fields(StudyConfig)} - {"params"}
    for key in study:
        if key not in allowed:
            raise ParameterError(f"{source}: unknown key study.{key}; allowed keys are "
                                 f"{sorted(allowed)}")
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in study.items()}
    return StudyConfig(params=params, **values)


def load_study_config(path: str | Path | None) -> StudyConfig:
    """Read a study configuration (TOML).

    The file may hold the parameter tables of :func:`~ehas.models.params.load_params`
    (``preset``, ``[vehicle]``, ``[hydraulics]``) and a ``[study]`` table with any field of
    :class:`StudyConfig` except ``params``.
    """
    if path is None:
        return StudyConfig()
    return study_config_from_mapping(read_config(path), source=Path(path).name)


def parse_controller(name: str) -> tuple[str, bool]:
    """Split ``"lqr@ideal"`` into ``("lqr", True)``; unknown names raise ParameterError."""
    if not isinstance(name, str):
        raise ParameterError(f"controller name must be a string, got {name!r}")
    base, _, suffix = name.partition("@")
    if base not in CONTROLLER_NAMES or suffix not in ("", "ideal"):
        allowed = ", ".join(CONTROLLER_NAMES)
        raise ParameterError(f"controller {name!r} is unknown; allowed: {allowed}, each "
                             "optionally with '@ideal'")
    return base, suffix == "ideal" or base == "passive"


def check_scenario(name: str) -> None:
    """Raise ParameterError unless ``name`` is a scenario name."""
    if name not in SCENARIO_NAMES:
        raise ParameterError(f"scenario {name!r} is unknown; allowed: "
                             f"{', '.join(SCENARIO_NAMES)}")


def make_road(scenario: str, params: SuspensionParams, *, speed_kmh: float,
              duration: float, seed: int = 0, dt: float = 1e-4) -> RoadProfile:
    """The road of a named scenario at the four wheels."""
    check_scenario(scenario)
    speed = speed_kmh / 3.6
    wheelbase = params.vehicle.wheelbase
    if scenario == "bump":
        return bump_road(speed, duration, dt, wheelbase)
    if scenario == "bump-paper":
        return paper_bump_road(speed, duration, dt, wheelbase)
    return iso8608_road(scenario.split("-", 1)[1], speed, duration, dt, wheelbase, seed=seed)


def _force_feedback(config: StudyConfig, plant: Plant) -> Any:
    if config.force_loop == "pi":
        from ehas.design.fullcar.force_loop import PIForceLoop

        return PIForceLoop(plant.params.hydraulics)
    from ehas.design.fullcar.force_fopid import default_force_fopid

    return default_force_fopid(plant.params, dt=config.control_dt)


# Each builder returns a force controller (ehas.design.fullcar.force_loop.ForceController) or a
# plant-level controller (the Python-loop QP-MPC, which runs its own force loop).
def _build_skyhook(config: StudyConfig, plant: Plant) -> Any:
    from ehas.design.fullcar.baselines import TUNED_SKYHOOK_GAIN, Skyhook

    return Skyhook(config.params, gain=TUNED_SKYHOOK_GAIN)


def _build_lqr(config: StudyConfig, plant: Plant) -> Any:
    from ehas.design.fullcar.baselines import LQR, TUNED_LQR_WEIGHTS

    return LQR(config.params, TUNED_LQR_WEIGHTS, sample_time=config.control_dt)


def _build_rmpc(config: StudyConfig, plant: Plant, *, robust: bool) -> Any:
    from ehas.design.fullcar.rmpc_paper import rmpc_controller

    return rmpc_controller(config.params, robust=robust, sample_time=config.control_dt)


def _build_qp(config: StudyConfig, plant: Plant, *, preview: bool) -> Any:
    from ehas.design.fullcar.mpc import QPMPCController

    return QPMPCController(config.params, preview=preview)


_BUILDERS: Mapping[str, Callable[[StudyConfig, Plant], Any]] = {
    "skyhook": _build_skyhook,
    "lqr": _build_lqr,
    "rmpc": lambda c, p: _build_rmpc(c, p, robust=True),
    "rmpc-nominal": lambda c, p: _build_rmpc(c, p, robust=False),
    "qp-mpc": lambda c, p: _build_qp(c, p, preview=False),
    "qp-mpc-preview": lambda c, p: _build_qp(c, p, preview=True),
}


def build_controller(name: str, config: StudyConfig, *, outer: Any = None
                     ) -> tuple[Any, Plant]:
    """The plant and the simulator-ready controller of a named controller.

    ``outer`` replaces the named controller's own design (e.g. an RMPC with another
    :class:`~ehas.design.fullcar.rmpc.FullCarDesign`); the name still picks the plant
    (``@ideal`` or EH) and labels the run.
    """
    from ehas.design.fullcar.baselines import Passive
    from ehas.design.fullcar.force_loop import for_plant

    base, ideal = parse_controller(name)
    plant = Plant(config.params, "ideal" if ideal else "eh")
    if base == "passive" and outer is None:
        return for_plant(Passive(), plant), plant
    if outer is None:
        outer = _BUILDERS[base](config, plant)
    if hasattr(outer, "force_law"):
        inner = None if ideal else _force_feedback(config, plant)
        controller = for_plant(outer, plant, inner)
    else:
        controller = outer.for_plant(plant, None if ideal else _force_feedback(config, plant))
    controller.name = name
    return controller, plant


@dataclass
class RunOutcome:
    """One run: the simulation result and its metrics."""

    result: SimulationResult
    metrics: dict[str, float | None]


def run_one(name: str, scenario: str, config: StudyConfig, *,
            speed_kmh: float | None = None, duration: float | None = None,
            outer: Any = None) -> RunOutcome:
    """Run one controller on one scenario and compute its metrics.

    ``outer`` optionally replaces the named controller's design (see
    :func:`build_controller`).
    """
    check_scenario(scenario)
    controller, plant = build_controller(name, config, outer=outer)
    is_bump = scenario.startswith("bump")
    speed = speed_kmh or (config.bump_speed_kmh if is_bump else config.iso_speed_kmh)
    length = duration or (config.bump_duration if is_bump else config.iso_duration)
    road = make_road(scenario, config.params, speed_kmh=speed, duration=length + 0.01,
                     seed=config.seed, dt=config.plant_dt)
    result = simulate(plant, controller, road, config.simulation, duration=length)
    return RunOutcome(result, metrics_of(result, config.params, plant))


def metrics_of(result: SimulationResult, params: SuspensionParams,
               plant: Plant) -> dict[str, float | None]:
    """docs/conventions.md metrics of a run (pressure margin only for EH actuators)."""
    s = result.signals
    margin = None if plant.kind == "ideal" else s["pressure_margin"]
    steps = result.step_times if result.step_times.size else None
    out = ride_metrics(result.time, s["body_acc"], s["strokes"], s["tyre_loads"],
                       np.asarray(params.vehicle.static_tyre_loads()), s["forces"],
                       pressure_margin=margin, step_times=steps)
    out["clip_count"] = result.clip_count
    return out


def compare(config: StudyConfig, progress: Progress | None = None
            ) -> dict[str, dict[str, RunOutcome]]:
    """Run every controller of ``config`` on every scenario.

    Returns ``{scenario: {controller: RunOutcome}}``; ``passive`` is always included, as the
    reference of the % changes.  The runs are independent and go to ``config.processes``
    worker processes (compiled artefacts are shared through the on-disk cache).
    """
    progress = progress or Progress(False)
    names = list(dict.fromkeys(("passive",) + tuple(config.controllers)))
    jobs = [(scenario, name) for scenario in config.scenarios for name in names]
    out: dict[str, dict[str, RunOutcome]] = {s: {} for s in config.scenarios}
    if config.processes == 1 or len(jobs) == 1:
        for scenario, name in jobs:
            with progress.stage(f"{scenario}: {name}"):
                out[scenario][name] = run_one(name, scenario, config)
        return out
    import concurrent.futures as cf
    import multiprocessing

    start = time.perf_counter()
    ctx = multiprocessing.get_context("spawn")  # no fork of a process holding CasADi state
    with cf.ProcessPoolExecutor(max_workers=config.processes, mp_context=ctx) as pool:
        # longest first (Python-loop OSQP runs on the random road), so the pool packs well
        def cost(job: tuple[str, str]) -> tuple[bool, bool]:
            return (not job[1].startswith("qp-mpc"), job[0] == "bump")

        futures = {pool.submit(run_one, name, scenario, config): (scenario, name)
                   for scenario, name in sorted(jobs, key=cost)}
        results = {}
        for future in cf.as_completed(futures):
            scenario, name = futures[future]
            results[(scenario, name)] = future.result()
            if progress.enabled:
                print(f"stage {scenario}: {name} … done at {time.perf_counter() - start:.1f} s",
                      file=progress.stream, flush=True)
    for scenario, name in jobs:  # keep the order of the tables
        out[scenario][name] = results[(scenario, name)]
    return out


def lqr_bound(config: StudyConfig, scenario: str) -> dict[str, float] | None:
    """The LQR stationary RMS (the yardstick) on an ISO scenario, ``None`` for the bump."""
    if not scenario.startswith("iso-"):
        return None
    from ehas.design.fullcar.baselines import LQR, stationary_rms

    lqr = LQR(config.params, sample_time=config.control_dt, discrete=False)
    rms = stationary_rms(config.params, lqr.gain, scenario.split("-", 1)[1],
                         config.iso_speed_kmh / 3.6)
    return {k: rms[k] for k in ("rms_heave_acc", "rms_pitch_acc", "rms_roll_acc")}


def compare_and_report(config: StudyConfig, out_dir: Path, progress: Progress | None = None,
                       *, plots: bool = True) -> tuple[dict[str, Any], str]:
    """Run :func:`compare`, write ``results.json``, ``report.md`` and the figures.

    Returns the JSON document and the text of the tables.
    """
    from ehas import report

    progress = progress or Progress(False)
    out_dir.mkdir(parents=True, exist_ok=True)
    outcomes = compare(config, progress)
    metrics = {s: {c: o.metrics for c, o in runs.items()} for s, runs in outcomes.items()}
    sections, bounds = [], {}
    for scenario, runs in metrics.items():
        bound = lqr_bound(config, scenario)
        extra = None
        if bound is not None:
            bounds[scenario] = bound
            extra = {"LQR stationary bound (continuous LQR, linear model, exact Lyapunov)":
                     bound}
        sections.append(report.peak_table(scenario, runs))
        sections.append(report.detail_table(scenario, runs, extra))
    if plots and report.plots_enabled():
        with progress.stage("figures"):
            for scenario, runs in outcomes.items():
                report.plot_time_histories(runs, scenario, out_dir)
                report.plot_reductions(metrics[scenario], scenario, out_dir)
    meta = report.run_meta(params=config.params.name, seed=config.seed,
                           controllers=list(config.controllers),
                           scenarios=list(config.scenarios),
                           bump_speed_kmh=config.bump_speed_kmh,
                           iso_speed_kmh=config.iso_speed_kmh,
                           iso_duration=config.iso_duration, bump_duration=config.bump_duration,
                           force_loop=config.force_loop, lqr_stationary_bound=bounds)
    doc = report.results_dict(metrics, meta)
    report.write_json(doc, out_dir / "results.json")
    text = "\n\n".join(sections)
    report.write_report(out_dir / "report.md", "ehas compare", [
        f"Parameters: `{config.params.name}`; road seed {config.seed}; active controllers run "
        "through the EH actuators and the force loop unless marked `@ideal`.", text])
    return doc, text


def operating_samples(name: str, config: StudyConfig, *, n: int = 1000, seed: int = 0,
                      duration: float = 1.0) -> list[list[np.ndarray]]:
    """Law inputs (law state, plant state, road) from the operating region of a controller.

    The region is sampled where the law really runs: a bump run records the triples, and
    each sample is a recorded triple (at a random tick) perturbed by ±10 % of each signal's
    recorded range, so that states never visited together are also covered.
    """
    controller, plant = build_controller(name, config)
    law = controller.casadi_law()
    road = make_road("bump", config.params, speed_kmh=config.bump_speed_kmh,
                     duration=duration + 0.01, dt=config.plant_dt)
    result = simulate(plant, controller, road, config.simulation, duration=duration)
    c = np.asarray(controller.initial_law_state(), float)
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


def export_controller(name: str, out_dir: Path, config: StudyConfig, *,
                      precision: str = "double", compile_and_verify: bool = True,
                      n_verify: int = 1000) -> dict[str, Any]:
    """Export a controller's CasADi law as C, then compile it and verify it against Python.

    Returns a summary: files, ``.c`` size, operation count, work sizes and, when compiled,
    the verification figures.  Raises :class:`~ehas.errors.CodegenError` on a missing
    compiler, a compile error or a failed verification.
    """
    from ehas.design.codegen import (
        ExportSettings,
        SignalDoc,
        compile_shared,
        export_c,
        float_rtol,
        load_compiled,
        load_ctypes,
        verify,
    )
    from ehas.solvers.protocol import offers_law

    controller, plant = build_controller(name, config)
    if not offers_law(controller):
        raise ParameterError(
            f"controller {name!r} has no CasADi law to export; for qp-mpc use "
            "ehas.design.codegen.export_osqp (OSQP's own embedded code)")
    law = controller.casadi_law()
    cname = "ehas_" + "".join(ch if ch.isalnum() else "_" for ch in name)
    units = ", ".join(f"{s} [{_state_unit(s)}]" for s in plant.state_names)
    state_doc = "controller states (force-loop filters, adaptive weights)"
    command_unit = "N" if plant.kind == "ideal" else "A"
    spec_in = [("law_state", law.size1_in(0), "-", state_doc),
               ("plant_state", plant.n_states, "SI", f"measured plant state: {units}"),
               ("road", 4, "m", "road heights under the wheels FL, FR, RL, RR")]
    spec_out = [("law_state_next", law.size1_out(0), "-", "next " + state_doc),
                ("command", 4, command_unit, "actuator command per corner FL, FR, RL, RR "
                 "(force or valve command)")]
    # a memoryless law has an empty state, which needs no documentation row
    inputs = [SignalDoc(*spec) for spec in spec_in if spec[1] > 0]
    outputs = [SignalDoc(*spec) for spec in spec_out if spec[1] > 0]
    samples = operating_samples(name, config, n=n_verify)
    example = np.array([np.concatenate(s) for s in samples[:20]])
    settings = ExportSettings(name=cname, precision=precision)
    export = export_c(law, out_dir, settings=settings, inputs=inputs, outputs=outputs,
                      example_inputs_csv=example)
    summary: dict[str, Any] = {
        "controller": name, "c_file": str(export.c_file), "header": str(export.h_file),
        "c_size_bytes": export.c_size_bytes, "n_instructions": export.n_instructions,
        "work": {"sz_arg": export.sz_arg, "sz_res": export.sz_res, "sz_iw": export.sz_iw,
                 "sz_w": export.sz_w}, "precision": precision}
    if compile_and_verify:
        library = compile_shared(export, settings=settings)
        compiled = load_ctypes(library, cname)
        rtol = 1e-12 if precision == "double" else float_rtol(export.function)
        report = verify(export.function, compiled, samples, rtol=rtol)
        summary.update(library=str(library), verified_samples=report.n_samples,
                       max_abs_error=report.max_abs_error, max_rel_error=report.max_rel_error,
                       rtol=rtol)
        if precision == "double":
            summary["closed_loop_max_state_error"] = closed_loop_equivalence(
                name, config, load_compiled(library, cname))
    return summary


class _ExternalLaw(CasadiLawController):
    """A controller whose law is a compiled (generated-C) function."""

    def __init__(self, law: Any, like: Any) -> None:
        self._external = law
        self.name = f"{like.name} (generated C)"
        self.sample_time = like.sample_time
        self._initial = np.asarray(like.initial_law_state(), float)

    def casadi_law(self) -> Any:
        return self._external

    def initial_law_state(self) -> np.ndarray:
        return self._initial


def closed_loop_equivalence(name: str, config: StudyConfig, compiled_law: Any, *,
                            duration: float = 1.0, tol: float = 1e-9) -> float:
    """Max state difference, relative to each state's range, between a bump run driven by
    the generated C law and one driven by the Python (CasADi) law.

    Both runs use the same compiled plant; the laws perform the same floating-point
    operations, so the trajectories agree to rounding.  ``tol`` (1e-9 of the range) leaves
    room for the growth of last-bit differences through the lightly damped hydraulic modes
    over ``duration``.  Raises :class:`~ehas.errors.CodegenError` beyond it.
    """
    from ehas.errors import CodegenError

    controller, plant = build_controller(name, config)
    road = make_road("bump", config.params, speed_kmh=config.bump_speed_kmh,
                     duration=duration + 0.01, dt=config.plant_dt)
    # the VM loop calls the generated library directly (a native loop cannot embed it)
    settings = dataclasses.replace(config.simulation, compile="vm")
    python_run = simulate(plant, controller, road, settings, duration=duration)
    c_run = simulate(plant, _ExternalLaw(compiled_law, controller), road, settings,
                     duration=duration)
    scale = np.maximum(np.ptp(python_run.states, axis=0), 1e-12)
    error = float(np.max(np.abs(c_run.states - python_run.states) / scale))
    if not error <= tol:
        raise CodegenError(f"closed-loop bump run with the generated C law of {name!r} "
                           f"departs from the Python run by {error:.3g} of the state range "
                           f"(allowed {tol:g})")
    return error


def _state_unit(name: str) -> str:
    if name.startswith("U_"):
        return "N"
    if name.startswith("P"):
        return "Pa"
    if name.startswith("x_v") or name.startswith("z") and not name.endswith("_dot"):
        return "m"
    if name in ("theta", "phi"):
        return "rad"
    if name in ("theta_dot", "phi_dot"):
        return "rad/s"
    return "m/s"
