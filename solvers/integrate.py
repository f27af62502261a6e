"""Compiled fixed-step closed-loop simulator: any plant, any controller block.

The plant (an :class:`~ehas.solvers.plant.ODEPlant`, e.g. the full car
``ehas.models.plant.Plant``) is integrated by classical RK4 at ``plant_dt`` (0.1 ms
default: the full car's hydraulic modes lie near 200 Hz and explicit RK4 goes unstable above
about 2 ms).  The controller (a :class:`~ehas.solvers.block.Block` with inputs
``"plant_state"`` and ``"road"`` and the output ``"command"``) is sampled every
``control_dt`` (1 ms default) and its command is held (zero-order hold).  The road (anything
with ``.at(times) -> (n, n_road)`` and ``.duration``) is sampled at the midpoint of every
plant step and held over it, which keeps the road input second-order accurate; the
controller and the recorded signals see the road at the tick time t_k itself.  The recorded
signals are the plant's own (:attr:`~ehas.solvers.plant.ODEPlant.recorded_signals`).

Two paths, one result:

- A CasADi block running at ``control_dt`` is compiled *into* the loop: one CasADi
  function advances block and plant over one controller tick, ``mapaccum`` strings ticks
  into chunks, and the chunk is compiled to native code through the system C compiler
  (:mod:`ehas.solvers.compile`, cached on disk) with the VM as fallback.
- A Python block (OSQP), or a block at a slower rate, is stepped from Python around the
  compiled plant tick.

The plant's parameters are an input of the compiled code when the plant is a
:class:`~ehas.solvers.plant.ParametricPlant` (the full car is): the generated C, and so
the cache key of :mod:`ehas.solvers.compile`, depends on the equations, the controller's
law and the settings (steps, chunk length), never on the values of the plant's
parameters.  A sweep over cars with one controller design compiles its loop once; each
run passes its car's ``p``.  The result equals the loop with the numbers as constants bit
for bit (``tests/solvers/test_integrate.py``).

Each process keeps the last 16 native loops loaded, keyed by their content (the
serialised tick, not its values): a sweep's later runs of one design skip building,
generating and loading the loop altogether.

The controller is a Block and nothing else: anything else is a ParameterError.

Every chunk is checked: a NaN or a runaway raises :class:`~ehas.errors.SimulationError`
giving the time, the state index and the controller.
"""

from __future__ import annotations

import hashlib
import math
import os
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from ehas.errors import ParameterError, SimulationError
from ehas.solvers.atomic import atomic_write
from ehas.solvers.block import Block, CasadiBlock
from ehas.solvers.compile import CompileInfo, cache_directory, compile_native
from ehas.solvers.plant import (
    ODEPlant,
    ParametricPlant,
    Road,
    as_parametric,
    check_plant,
)
from ehas.validation import integer_at_least, positive

__all__ = ["SimulationSettings", "SimulationResult", "simulate", "rk4_step_function",
           "plant_tick_function", "state_scales", "controller_law", "CONTROLLER_INPUTS",
           "CONTROLLER_OUTPUT"]

CONTROLLER_INPUTS = ("plant_state", "road")
"""Inputs of a controller block (a Python block may add ``"road_ahead"``)."""
CONTROLLER_OUTPUT = "command"
"""Output of a controller block."""


@dataclass(frozen=True)
class SimulationSettings:
    """Settings of a closed-loop run."""

    plant_dt: float = 1e-4
    """Plant RK4 step [s]."""
    control_dt: float = 1e-3
    """Controller tick and recording interval [s]; a multiple of ``plant_dt``."""
    compile: str = "auto"
    """``"auto"`` (native code when a C compiler exists, else VM), ``"native"`` or ``"vm"``."""
    chunk: int = 250
    """Controller ticks per compiled chunk; a runaway is caught at the end of a chunk.
    Measured (10 s EH skyhook bump, CPU time): 250 ticks runs 88× real time, 1000 ticks
    57× (the larger output blocks fall out of cache), 25 ticks 77× (call overhead)."""
    runaway_limit: float = 1.0
    """A body or wheel displacement above this plus the largest |road height| of the run
    [m, rad] stops the run as a runaway."""

    def __post_init__(self) -> None:
        for name in ("plant_dt", "control_dt", "runaway_limit"):
            positive("SimulationSettings", name, getattr(self, name))
        ratio = self.control_dt / self.plant_dt
        if abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
            raise ParameterError(
                f"SimulationSettings.control_dt = {self.control_dt!r} s must be a whole "
                f"multiple of plant_dt = {self.plant_dt!r} s")
        if self.plant_dt > 2e-3:
            raise ParameterError(
                f"SimulationSettings.plant_dt = {self.plant_dt!r} s: RK4 is unstable on the "
                "~200 Hz hydraulic modes above about 2e-3 s; allowed is plant_dt <= 2e-3")
        if self.compile not in ("auto", "native", "vm"):
            raise ParameterError(f"SimulationSettings.compile = {self.compile!r}; allowed: "
                                 "'auto', 'native', 'vm'")
        integer_at_least("SimulationSettings", "chunk", self.chunk, 1)

    @property
    def substeps(self) -> int:
        return int(round(self.control_dt / self.plant_dt))


@dataclass
class SimulationResult:
    """A closed-loop run, sampled at every controller tick.

    Attributes
    ----------
    time : (n,) ndarray
        Tick times t_k [s].
    states : (n, n_x) ndarray
        Plant state at t_k.
    commands : (n, n_u) ndarray
        Command applied over [t_k, t_k+1) (forces in N or valve commands).
    road : (n, n_road) ndarray
        Road heights at t_k [m].
    signals : dict of ndarray
        The plant's recorded signals at t_k (for the full car
        :data:`~ehas.models.plant.SIGNAL_NAMES`).
    controller, plant : str
        Names.
    step_times : ndarray
        Wall times of controller evaluations [s] (a controller may report its own through
        an ``evaluation_times()`` method, e.g. the OSQP solves of an MPC that runs slower
        than the force loop).
    meta : dict
        Settings, compile information, clip count.
    controller_states : (n, n_c) ndarray
        The controller block's state at t_k (before its step at t_k).
    """

    time: np.ndarray
    states: np.ndarray
    commands: np.ndarray
    road: np.ndarray
    signals: dict[str, np.ndarray]
    controller: str
    plant: str
    step_times: np.ndarray = field(default_factory=lambda: np.zeros(0))
    meta: dict[str, Any] = field(default_factory=dict)
    controller_states: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))

    @property
    def clip_count(self) -> int:
        """Number of (sample, corner) pairs where the orifice-drop clip was active (0 for a
        plant that records no ``clip_active`` signal)."""
        if "clip_active" not in self.signals:
            return 0
        return int(np.sum(self.signals["clip_active"] > 0.5))

    def save(self, path: str | Path, *, option: str = "path") -> Path:
        """Save as ``.npz`` (arrays; names and meta as strings), through a temporary file
        and an atomic rename (:mod:`ehas.solvers.atomic`).  ``.npz`` is appended when the
        name does not end with it; returns the path written."""
        path = Path(path)
        target = path if path.suffix == ".npz" else path.with_name(path.name + ".npz")
        arrays = {f"signal_{k}": v for k, v in self.signals.items()}
        atomic_write(target, lambda handle: np.savez_compressed(
            handle, time=self.time, states=self.states, commands=self.commands,
            road=self.road, step_times=self.step_times, controller=np.array(self.controller),
            plant=np.array(self.plant), meta=np.array(repr(self.meta)), **arrays),
            option=option)
        return target

    @classmethod
    def load(cls, path: str | Path) -> SimulationResult:
        """Load a result written by :meth:`save` (``meta`` comes back as its text)."""
        with np.load(Path(path)) as data:
            signals = {k[len("signal_"):]: data[k] for k in data.files if k.startswith("signal_")}
            return cls(time=data["time"], states=data["states"], commands=data["commands"],
                       road=data["road"], signals=signals, controller=str(data["controller"]),
                       plant=str(data["plant"]), step_times=data["step_times"],
                       meta={"saved": str(data["meta"])})


def rk4_step_function(plant: ODEPlant, h: float, *, parametric: bool = False
                      ) -> ca.Function:
    """One RK4 step of the plant, ``rk4(x, u, q) -> x_next``, road held over the step.

    With ``parametric`` (a :class:`~ehas.solvers.plant.ParametricPlant`):
    ``rk4(x, u, q, p) -> x_next`` on the plant's :meth:`parametric_dynamics`.
    """
    f = (as_parametric(plant, "rk4_step_function").parametric_dynamics() if parametric
         else plant.dynamics())
    x = ca.SX.sym("x", plant.n_states)
    u = ca.SX.sym("u", plant.n_inputs)
    q = ca.SX.sym("q", plant.n_road)
    p = ca.SX.sym("p", f.size1_in(3) if parametric else 0)
    extra = [p] if parametric else []
    k1 = f(x, u, q, *extra)
    k2 = f(x + 0.5 * h * k1, u, q, *extra)
    k3 = f(x + 0.5 * h * k2, u, q, *extra)
    k4 = f(x + h * k3, u, q, *extra)
    return ca.Function("rk4", [x, u, q, *extra],
                       [x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)])


def controller_law(controller: Block, plant: ODEPlant | None = None, *,
                   state_names: tuple[str, str] = ("x", "x_next")) -> ca.Function:
    """The CasADi law of a controller block: ``(c, plant_state, road) -> (c_next, command)``.

    The block's own step function when its ports are exactly these, else a function that
    reorders them (the block may have further outputs, which are dropped).  ``state_names``
    names the state input and output (e.g. ``("law_state", "law_state_next")`` for an
    exported law).

    Raises
    ------
    ParameterError
        The block lacks one of the ports or its sizes do not fit ``plant``.
    CodegenError
        A Python block (it has no CasADi law).
    """
    check_controller(controller, plant, python_inputs=False)
    fun = controller.step_function()
    names_in = [controller.input(n) for n in CONTROLLER_INPUTS]
    if (controller.input_names == CONTROLLER_INPUTS
            and controller.output_names == (CONTROLLER_OUTPUT,)
            and state_names == ("x", "x_next")):
        return fun
    sym = ca.SX if fun.is_a("SXFunction") else ca.MX
    c = sym.sym("x", controller.n_states)
    args = {p.name: sym.sym(p.name, p.size) for p in names_in}
    outs = fun(c, *(args[n] for n in controller.input_names))
    outs = outs if isinstance(outs, tuple) else (outs,)
    k = controller.output_names.index(CONTROLLER_OUTPUT)
    return ca.Function(f"law_{fun.name()}", [c, *args.values()], [outs[0], outs[1 + k]],
                       [state_names[0], *CONTROLLER_INPUTS],
                       [state_names[1], CONTROLLER_OUTPUT])


def check_controller(controller: Block, plant: ODEPlant | None, *,
                     python_inputs: bool = True) -> None:
    """ParameterError unless ``controller`` has the controller ports (sized for ``plant``)."""
    allowed = set(CONTROLLER_INPUTS) | ({"road_ahead"} if python_inputs else set())
    extra = [n for n in controller.input_names if n not in allowed]
    missing = [n for n in CONTROLLER_INPUTS if n not in controller.input_names]
    if missing or extra or CONTROLLER_OUTPUT not in controller.output_names:
        raise ParameterError(
            f"controller {controller.name!r}: inputs {controller.input_names}, outputs "
            f"{controller.output_names}; allowed: inputs 'plant_state' and 'road'"
            f"{' (and road_ahead for a Python block)' if python_inputs else ''}, output "
            "'command'")
    if plant is None:
        return
    sizes = {"plant_state": plant.n_states, "road": plant.n_road}
    for name, n in sizes.items():
        if controller.input(name).size != n:
            raise ParameterError(f"controller {controller.name!r}: input {name!r} has size "
                                 f"{controller.input(name).size}, plant {plant.name!r} needs {n}")
    if controller.output(CONTROLLER_OUTPUT).size != plant.n_inputs:
        raise ParameterError(f"controller {controller.name!r}: 'command' has size "
                             f"{controller.output(CONTROLLER_OUTPUT).size}, plant "
                             f"{plant.name!r} takes {plant.n_inputs} inputs")


def plant_tick_function(plant: ODEPlant, settings: SimulationSettings,
                        law: ca.Function | None = None, *, parametric: bool = False
                        ) -> ca.Function:
    """One controller tick: law (optional) then ``substeps`` RK4 steps.

    With a law: ``tick(c, x, Q) -> (c_next, x_next, u, *signals)``; without:
    ``tick(x, u, Q) -> (x_next, *signals)``.  ``Q`` is (n_road, substeps + 1): the road at
    the midpoint of each plant step, then the road at the tick time (seen by the law and the
    recorded signals).  With ``parametric`` (a
    :class:`~ehas.solvers.plant.ParametricPlant`) the tick takes the plant's parameter
    vector ``p`` as a last input, so that its code does not depend on the values of ``p``.
    """
    n_sub = settings.substeps
    steps = rk4_step_function(plant, settings.plant_dt, parametric=parametric
                              ).mapaccum("rk4_steps", n_sub)
    signals = (as_parametric(plant, "plant_tick_function").parametric_signal_function()
               if parametric else plant.signal_function())
    x = ca.MX.sym("x", plant.n_states)
    q_all = ca.MX.sym("Q", plant.n_road, n_sub + 1)
    road = q_all[:, :n_sub]
    q_now = q_all[:, n_sub]
    p = ca.MX.sym("p", signals.size1_in(3) if parametric else 0)
    extra = [p] if parametric else []
    held_p = [ca.repmat(p, 1, n_sub)] if parametric else []
    if law is None:
        u = ca.MX.sym("u", plant.n_inputs)
        x_next = steps(x, ca.repmat(u, 1, n_sub), road, *held_p)[:, -1]
        sig = _as_list(signals(x, u, q_now, *extra))
        return ca.Function("plant_tick", [x, u, q_all, *extra], [x_next, *sig])
    c = ca.MX.sym("c", law.size1_in(0))
    c_next, u = law(c, x, q_now)
    x_next = steps(x, ca.repmat(u, 1, n_sub), road, *held_p)[:, -1]
    sig = _as_list(signals(x, u, q_now, *extra))
    return ca.Function("closed_loop_tick", [c, x, q_all, *extra], [c_next, x_next, u, *sig])


def _as_list(out: Any) -> list[Any]:
    return list(out) if isinstance(out, tuple | list) else [out]


def state_scales(plant: ODEPlant) -> np.ndarray:
    """Typical magnitudes of the plant states (the plant's own declaration), for absolute
    tolerances of adaptive solvers and relative comparisons."""
    return np.asarray(plant.state_scales(), dtype=float)


def _road_grid(road: Road, n_ticks: int, settings: SimulationSettings,
               n_road: int) -> np.ndarray:
    """(n_ticks·(substeps + 1), n_road): per tick the plant-step midpoints, then the tick."""
    n_sub = settings.substeps
    k = np.arange(n_ticks)[:, None]
    j = np.arange(n_sub + 1)[None, :]
    times = k * settings.control_dt + np.where(j < n_sub, (j + 0.5) * settings.plant_dt, 0.0)
    grid = np.asarray(road.at(times.reshape(-1)), dtype=float)
    grid = grid.reshape(grid.shape[0], -1)
    if grid.shape != (times.size, n_road) or not np.all(np.isfinite(grid)):
        raise ParameterError(f"simulate: road.at(times) gave shape {grid.shape} "
                             f"(finite: {bool(np.all(np.isfinite(grid)))}); allowed: "
                             f"({times.size}, {n_road}) finite values")
    return grid


def _runaway_limit(settings: SimulationSettings, grid: np.ndarray) -> tuple[float, float]:
    """(limit, road peak) [m]: a displacement beyond ``runaway_limit`` plus the largest
    |road height| of the run is a runaway (the car follows a rough road's long waves)."""
    peak = float(np.max(np.abs(grid))) if grid.size else 0.0
    return settings.runaway_limit + peak, peak


def _check(states: np.ndarray, t0: float, dt: float, controller: str,
           limit: float, monitored: tuple[int, ...], road_peak: float = 0.0,
           state_names: tuple[str, ...] = ()) -> None:
    bad = ~np.isfinite(states)
    runaway = np.zeros_like(bad)
    idx = list(monitored)
    runaway[:, idx] = np.abs(np.where(bad[:, idx], 0.0, states[:, idx])) > limit
    flags = bad | runaway
    if flags.any():
        row, col = (int(i) for i in np.argwhere(flags)[0])
        label = state_names[col] if col < len(state_names) else f"x[{col}]"
        value = float(states[row, col])
        if bad[row, col]:
            why = f"non-finite value: {label} (state index {col}) became {value}"
        else:
            why = (f"{label} (state index {col}) = {value:.4g} exceeds the runaway limit "
                   f"{limit:.4g} (runaway_limit {limit - road_peak:g} + the largest road "
                   f"height {road_peak:.4g} m of this run)")
        raise SimulationError(
            f"simulation of controller {controller!r} stopped at t = {t0 + row * dt:.4f} s: "
            f"{why}; the displacements then were "
            + ", ".join(f"{state_names[i] if i < len(state_names) else f'x[{i}]'} "
                        f"{float(states[row, i]):.4g}" for i in idx))


def simulate(plant: ODEPlant, controller: Block | Any, road: Road,
             settings: SimulationSettings | None = None, *, duration: float | None = None,
             x0: np.ndarray | None = None) -> SimulationResult:
    """Run a closed loop.

    Parameters
    ----------
    plant : ODEPlant
        Any plant of the :class:`~ehas.solvers.plant.ODEPlant` contract (the full car
        ``ehas.models.plant.Plant``, a :class:`~ehas.solvers.plant.CasadiPlant`, ...).
    controller : Block
        Inputs ``"plant_state"`` and ``"road"`` (a Python block may add ``"road_ahead"``),
        output ``"command"``.  A CasADi block at ``settings.control_dt`` (or static) is
        compiled into the loop; any other block is stepped from Python.
    road : Road
        ``road.at(times) -> (len(times), n_road)`` and ``road.duration`` [s], e.g. a
        :class:`~ehas.models.road.RoadProfile`.
    settings : SimulationSettings, optional
    duration : float, optional
        Run length [s]; default the road's duration.
    x0 : ndarray, optional
        Initial plant state; default the static equilibrium on the road at t = 0.

    Returns
    -------
    SimulationResult
    """
    plant = check_plant(plant, "simulate")
    settings = settings or SimulationSettings()
    if not isinstance(controller, Block):
        raise ParameterError(f"simulate: controller got {type(controller).__name__}; allowed: "
                             "a Block (ehas.solvers.block) with inputs plant_state, road, "
                             "output command")
    block = controller
    check_controller(block, plant)
    duration = float(road.duration) if duration is None else float(duration)
    if not (math.isfinite(duration) and duration > 0):
        raise ParameterError(f"simulate: duration must be > 0 s, got {duration!r}")
    n_ticks = int(math.floor(duration / settings.control_dt + 1e-9))
    if n_ticks < 1:
        raise ParameterError(f"simulate: duration {duration!r} s is shorter than one "
                             f"controller tick ({settings.control_dt} s)")
    grid = _road_grid(road, n_ticks, settings, plant.n_road)
    if x0 is None:
        x0 = plant.equilibrium(q0=np.asarray(road.at(np.array([0.0])), float).reshape(-1))
    x0 = np.asarray(x0, dtype=float).reshape(-1)
    if x0.shape != (plant.n_states,):
        raise ParameterError(f"simulate: x0 has {x0.size} entries, the plant has "
                             f"{plant.n_states} states")
    sample_time = settings.control_dt if block.sample_time is None else block.sample_time
    block.reset()
    compiled_loop = (isinstance(block, CasadiBlock) and "road_ahead" not in block.input_names
                     and abs(sample_time - settings.control_dt) < 1e-12)
    t_start = time.perf_counter()
    if compiled_loop:
        out = _run_compiled(plant, block, grid, x0, n_ticks, settings)
    else:
        out = _run_python(plant, block, grid, x0, n_ticks, settings, road, sample_time)
    out.meta.update(wall_time=time.perf_counter() - t_start, duration=n_ticks *
                    settings.control_dt, plant_dt=settings.plant_dt,
                    control_dt=settings.control_dt, clip_count=out.clip_count,
                    loop="compiled" if compiled_loop else "python")
    return out


def _compile(function: ca.Function, settings: SimulationSettings
             ) -> tuple[Any, CompileInfo]:
    """The function as a numpy-in, numpy-out caller: native (ctypes) or the VM."""
    if settings.compile == "vm":
        def vm(*args: Any) -> list[np.ndarray]:
            return [np.array(r) for r in function.call(list(args))]
        return vm, CompileInfo("vm", 0.0, None, "compile='vm' requested")
    compiled, info = compile_native(function)
    if info.mode == "vm" and settings.compile == "native":
        raise SimulationError(f"native compilation was requested but failed: {info.reason}")
    return compiled, info


_LOADED_LIMIT = 16
"""Loops (and laws) kept loaded per process by :func:`_compiled`."""
_loaded: OrderedDict[tuple[Any, ...], tuple[Any, CompileInfo]] = OrderedDict()
_loaded_lock = threading.Lock()


def _compiled(source: ca.Function, tag: str, build: Callable[[], ca.Function],
              settings: SimulationSettings) -> tuple[Any, CompileInfo]:
    """:func:`_compile` of ``build()``, memoised in this process by the content of
    ``source``.

    The key is the SHA-256 of ``source``'s serialisation (2 ms for a full-car tick), ``tag``
    (what ``build`` makes of it, e.g. the chunk length), the compile mode, the cache folder
    and compiler, and the thread (a native function owns its work arrays).  Equal
    serialisations generate equal code, so a hit is the very function a rebuild would give;
    it skips building the chunk (``mapaccum``), generating C, checking the trusted disk
    cache and loading the library: 0.2 to 0.4 s per run of a sweep, where the run itself
    takes 0.05 s.  At most :data:`_LOADED_LIMIT` entries are kept (least recently used
    first out).  A hit of a native build reports ``mode = "cached"``.

    Only native libraries are kept.  The VM route (asked for, or the fallback) is built
    every time: a function that calls an external library (an exported law under test)
    cannot be compiled into the loop, and its serialisation names the library without its
    code, so a memo of it could run a replaced library's old code.
    """
    if settings.compile == "vm":
        return _compile(build(), settings)
    try:
        text = source.serialize()
    except RuntimeError:
        return _compile(build(), settings)
    key = (hashlib.sha256(text.encode()).hexdigest(), tag, settings.compile,
           str(cache_directory()), os.environ.get("CC", ""), threading.get_ident())
    with _loaded_lock:
        hit = _loaded.get(key)
        if hit is not None:
            _loaded.move_to_end(key)
    if hit is not None:
        run, info = hit
        return run, (CompileInfo("cached", 0.0, info.library) if info.mode == "compiled"
                     else info)
    run, info = _compile(build(), settings)
    if info.library is None:  # the VM after all: nothing loaded to keep
        return run, info
    with _loaded_lock:
        _loaded[key] = (run, info)
        while len(_loaded) > _LOADED_LIMIT:
            _loaded.popitem(last=False)
    return run, info


def _assemble(times: np.ndarray, states: np.ndarray, commands: np.ndarray,
              grid: np.ndarray, sig: list[np.ndarray], settings: SimulationSettings,
              controller: str, plant: ODEPlant, step_times: np.ndarray,
              meta: dict[str, Any]) -> SimulationResult:
    road_now = grid[settings.substeps:: settings.substeps + 1]
    names = [s.name for s in plant.recorded_signals]
    return SimulationResult(time=times, states=states, commands=commands, road=road_now,
                            signals={k: v for k, v in zip(names, sig, strict=True)},
                            controller=controller, plant=plant.name, step_times=step_times,
                            meta=meta)


def _parameter_input(plant: ODEPlant, parametric: bool
                     ) -> tuple[list[ca.MX], list[np.ndarray]]:
    """The symbol and the value of the plant's parameter vector (both empty for a plant
    that is not parametric)."""
    if not parametric:
        return [], []
    value = np.asarray(as_parametric(plant, "simulate").parameter_values(),
                       dtype=float).reshape(-1)
    if not np.all(np.isfinite(value)):
        raise ParameterError(f"simulate: plant {plant.name!r} has non-finite parameter values "
                             f"{value!r}; allowed: finite numbers")
    return [ca.MX.sym("p", value.size)], [value]


def _run_compiled(plant: ODEPlant, controller: CasadiBlock, grid: np.ndarray, x0: np.ndarray,
                  n_ticks: int, settings: SimulationSettings) -> SimulationResult:
    name = controller.name
    law = controller_law(controller, plant)
    parametric = isinstance(plant, ParametricPlant)
    tick = plant_tick_function(plant, settings, law, parametric=parametric)
    chunk = min(settings.chunk, n_ticks)
    t0 = time.perf_counter()
    p_in, p_value = _parameter_input(plant, parametric)

    def build() -> ca.Function:
        mapped = tick.mapaccum("closed_loop_ticks", chunk, 2)
        sym_in = [ca.MX.sym(mapped.name_in(i), mapped.sparsity_in(i)) for i in range(3)]
        outs = mapped(*sym_in, *(ca.repmat(p, 1, chunk) for p in p_in))
        # one stacked output per chunk: a single conversion to numpy instead of one per
        # signal
        return ca.Function("closed_loop_chunk", sym_in + p_in, [ca.vertcat(*outs)])

    run, info = _compiled(tick, f"chunk {chunk}", build, settings)
    sizes = [tick.size1_out(i) for i in range(tick.n_out())]
    bounds = np.cumsum([0, *sizes])
    limit, road_peak = _runaway_limit(settings, grid)
    compile_seconds = time.perf_counter() - t0
    width = settings.substeps + 1  # grid rows per tick
    c = controller.initial_state()
    x = x0
    states, commands, law_states = [x0[None, :]], [], [c[None, :]]
    sig_parts: list[list[np.ndarray]] = [[] for _ in plant.recorded_signals]
    for start in range(0, n_ticks, chunk):
        count = min(chunk, n_ticks - start)
        block = grid[start * width:(start + count) * width]
        if count < chunk:  # pad the last chunk with the last road value, then drop it
            block = np.vstack([block, np.repeat(block[-1:], (chunk - count) * width, 0)])
        stacked = run(c, x, block.T, *p_value)[0]
        res = [stacked[bounds[i]:bounds[i + 1]] for i in range(len(sizes))]
        c_hist, x_hist, u_hist = res[:3]
        xs = x_hist.T[:count]
        _check(xs, (start + 1) * settings.control_dt, settings.control_dt, name,
               limit, plant.runaway_indices, road_peak, tuple(plant.state_names))
        states.append(xs)
        law_states.append(c_hist.T[:count])
        commands.append(u_hist.T[:count])
        for parts, r in zip(sig_parts, res[3:], strict=True):
            parts.append(r.T[:count])
        c = c_hist[:, count - 1]
        x = xs[-1]
    step_times = _time_law(law, controller.initial_state(), x0, plant.n_road, settings)
    times = np.arange(n_ticks) * settings.control_dt
    out = _assemble(times, np.vstack(states)[:n_ticks], np.vstack(commands), grid,
                    [np.vstack(p) for p in sig_parts], settings, name, plant, step_times,
                    {"compile": info.mode, "compile_seconds": compile_seconds,
                     "compile_reason": info.reason})
    out.controller_states = np.vstack(law_states)[:n_ticks]
    return out


def _time_law(law: ca.Function, c0: np.ndarray, x0: np.ndarray, n_road: int,
              settings: SimulationSettings, calls: int = 50) -> np.ndarray:
    """Wall time of the law alone, compiled as in the loop (for ``control_step_time``)."""
    compiled, _ = _compiled(law, "law", lambda: law, settings)
    q = np.zeros(n_road)
    out = np.empty(calls)
    for i in range(calls):
        t = time.perf_counter()
        compiled(c0, x0, q)
        out[i] = time.perf_counter() - t
    return out


def _run_python(plant: ODEPlant, controller: Block, grid: np.ndarray, x0: np.ndarray,
                n_ticks: int, settings: SimulationSettings, road: Road,
                sample_time: float) -> SimulationResult:
    name = controller.name
    parametric = isinstance(plant, ParametricPlant)
    plain = plant_tick_function(plant, settings, parametric=parametric)
    p_value = _parameter_input(plant, parametric)[1]
    bounds = np.cumsum([0, *(plain.size1_out(i) for i in range(plain.n_out()))])

    def build() -> ca.Function:
        sym_in = [ca.MX.sym(plain.name_in(i), plain.sparsity_in(i))
                  for i in range(plain.n_in())]
        # one stacked output: a single conversion to numpy per tick instead of one per
        # signal
        return ca.Function("plant_tick_stacked", sym_in, [ca.vertcat(*plain(*sym_in))])

    tick, info = _compiled(plain, "stacked", build, settings)
    width = settings.substeps + 1  # grid rows per tick
    limit, road_peak = _runaway_limit(settings, grid)
    period = max(1, int(round(sample_time / settings.control_dt)))
    states = np.empty((n_ticks + 1, plant.n_states))
    commands = np.empty((n_ticks, plant.n_inputs))
    sig = [np.empty((n_ticks, s.size)) for s in plant.recorded_signals]
    step_times = []
    states[0] = x = x0
    u = np.zeros(plant.n_inputs)
    c = controller.initial_state()
    law_states = np.empty((n_ticks, c.size))
    k_cmd = 1 + controller.output_names.index(CONTROLLER_OUTPUT)
    for k in range(n_ticks):
        law_states[k] = c
        block = grid[k * width:(k + 1) * width]
        t = k * settings.control_dt
        if k % period == 0:
            feeds: dict[str, Any] = {"plant_state": x, "road": block[-1]}
            if "road_ahead" in controller.input_names:
                feeds["road_ahead"] = _ahead(road, t)
            t_call = time.perf_counter()
            out = controller.step(c, *(feeds[n] for n in controller.input_names))
            step_times.append(time.perf_counter() - t_call)
            c = out[0]
            u = np.asarray(out[k_cmd], dtype=float).reshape(-1)
            if u.shape != (plant.n_inputs,) or not np.all(np.isfinite(u)):
                raise SimulationError(f"controller {name!r} returned an invalid command "
                                      f"{u!r} at t = {t:.4f} s")
        stacked = tick(x, u, block.T, *p_value)[0].reshape(-1)
        x = stacked[:bounds[1]]
        for j, s in enumerate(sig, start=1):
            s[k] = stacked[bounds[j]:bounds[j + 1]]
        commands[k] = u
        states[k + 1] = x
        monitored = list(plant.runaway_indices)
        if not np.all(np.isfinite(x)) or np.any(np.abs(x[monitored]) > limit):
            _check(x[None, :], t + settings.control_dt, settings.control_dt, name,
                   limit, plant.runaway_indices, road_peak, tuple(plant.state_names))
    times = np.arange(n_ticks) * settings.control_dt
    own = controller.evaluation_times()  # e.g. the solves of a slower MPC
    measured = np.asarray(own) if own is not None else np.array(step_times)
    out = _assemble(times, states[:n_ticks], commands, grid, sig, settings, name, plant,
                    measured, {"compile": info.mode, "compile_reason": info.reason})
    out.controller_states = law_states
    return out


def _ahead(road: Road, t: float) -> Callable[[np.ndarray], np.ndarray]:
    """``road_ahead(times)``: the road at times relative to ``t`` [s]."""
    return lambda ts: road.at(t + np.asarray(ts))
