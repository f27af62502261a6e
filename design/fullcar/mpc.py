r"""The constrained QP-MPC of the full car, aware of the EH force loop, as a Block.

:func:`build_qp_mpc` builds :class:`~ehas.solvers.qp_mpc.QPMPC` on the linear
force-input full car (``FullCar(params).linear()``) with the performance outputs of the LQR
baseline (:class:`~ehas.design.fullcar.baselines.RideWeights`).  Constraints (soft, exact
penalty): stroke ``|z_i − z_ui| ≤ 0.08 m`` and dynamic tyre load ``|k_t (q_i − z_ui)| ≤``
static load; hard: ``|F_d,i| ≤ force_limit``.

Actuator-aware prediction
-------------------------
Through the EH actuators the MPC's force demand :math:`F_d` is not the force: the force
loop (FOPID feedback + valve servo, :mod:`ehas.design.fullcar.force_loop`) follows it with
a lag.  With an ideal-force prediction model the MPC's aggressive, nearly unweighted
demand (the forces are weighted only as outputs) interacts with that lag: on the bump the
peak pitch was +37 % and roll +40 % against passive.  Two remedies were measured (seed
road 0, alleyne-hedrick preset, 5 ms MPC step, N = 20):

* **Force-rate limits from the valve.**  The largest force rate of the cylinder is the
  flow gain times the valve's command limit, :math:`K_f i_{\max} = 16.6` MN/s, i.e.
  83 kN per 5 ms step: 24 times the force limit, so a rate limit derived from the valve
  can never bind and cannot change the QP's solution: the closed loop stays that of the
  ideal model.  The lag is the force loop's, not the valve's rate.
* **A first-order force-loop model identified from the loop's own response**
  (:func:`identify_force_lag`): random demand steps, the EH plant and the force loop in
  closed loop, and a least-squares fit of :math:`F_{k+1} = a F_k + b F_{d,k}` at the MPC
  step (4 corners pooled).  Alleyne-hedrick set: :math:`\tau = 2.8` ms, DC gain 0.998,
  fit residual 1 % of the force RMS.  The prediction model becomes
  :math:`\dot F = (g F_d − F)/\tau` with the force :math:`F` as four extra states
  (measured: the cylinder forces of the plant state) and the demand as the input.

The first-order model is shipped: with the LQR baseline's weights the bump peaks through
EH became 2.07 / 1.40 / 2.16 (heave m/s², pitch and roll rad/s²) against passive
2.97 / 1.91 / 3.94 and the ideal-model MPC's 2.25 / 2.63 / 5.52.  ``actuator_model=
"first-order"`` is the default on an EH plant; an ideal plant uses the ideal model.

Weights and damping
-------------------
:class:`MPCRideWeights` adds a wheel-velocity (and optionally a stroke-rate) output to the
LQR baseline's performance outputs.  Without it the unconstrained MPC's 12 Hz wheel hop
had ζ = 0.08 (0.05 for the preview's weights), below the ζ ≥ 0.1 of the limits.
:data:`MPC_RIDE_WEIGHTS` and :data:`PREVIEW_RIDE_WEIGHTS` are tuned by
``benchmarks/tune_baselines.py`` (the criterion of the other baselines, on the MPC's own
linear model): through EH, ζ = 0.120 and 0.105 (:func:`closed_loop_modes`), bump peaks
−15.4 / −36.7 / −35.3 % and −46.9 / −39.3 / −33.9 % against passive, ISO-C RMS
−15.1 / −26.7 / −20.0 % and −27.0 / −35.7 / −26.2 %, within the limits
(docs/design/qp-mpc.md).

Run as a block
--------------
:class:`QPMPCController` is a :class:`~ehas.solvers.block.PythonBlock` (inputs
``plant_state``, ``road`` and, for ``qp-mpc-preview``, ``road_ahead``; output ``command``).
It is the composition (:func:`~ehas.solvers.block.connect`) of the MPC block
(:class:`QPMPCForceLaw`, output ``force``, the demand held between MPC steps) and, on an EH
plant, the force-loop block (a :class:`~ehas.solvers.block.CasadiBlock`, inputs ``force``,
``plant_state``, ``road``, output ``command``).  It has no CasADi law (the QP solver is
called from Python); its DAQP route is exported to C by
:func:`ehas.design.codegen.export_daqp` (docs/design/qp-mpc.md, docs/howto/export-c.md),
and that exported C step is its runtime route when a compiler is found (``runtime``,
:func:`ehas.design.codegen.attach_runtime`): the simulation runs the code a user flashes.

Preview (``qp-mpc-preview``): the front wheels measure the road, so the rear wheels' input
over the horizon is known (the front track delayed by wheelbase/speed); the front wheels'
input is held at its current value.

The MPC runs at 5 ms, not at the force loop's 1 kHz (``benchmarks/bench_mpc_1khz.py``):
with move blocking (``MPCSettings.input_blocks``) the 100 ms horizon at 1 ms keeps an
80-variable QP, but the first-order force-loop model fitted at 1 ms leaves an 11 %
residual, and with the measured force fed back the linearised EH closed loop is unstable
at 311 Hz (ζ = −0.11).  With the model's own force prediction (``force_state="model"``)
it is stable (ζ = 0.120, step CPU p99 0.47 ms on the Python route, 0.36 ms on the C
runtime route at load 12) and within 1.2 points of the 5 ms MPC, but not at least as good
on every figure (docs/design/qp-mpc.md): the solve time allows 1 kHz, the closed loop
does not gain.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ehas.design.codegen.daqp_runtime import attach_runtime
from ehas.design.fullcar.baselines import RideWeights
from ehas.design.fullcar.force_loop import FORCE, ROAD, ForceFeedback, force_loop_block
from ehas.errors import ParameterError
from ehas.models.params import SuspensionParams
from ehas.models.plant import Plant
from ehas.models.road import RoadProfile
from ehas.models.vehicle import N_BODY_STATES, FullCar
from ehas.solvers.block import Block, CasadiBlock, PythonBlock, Signal, connect
from ehas.solvers.compile import compile_function
from ehas.solvers.integrate import SimulationSettings, simulate
from ehas.solvers.modes import ModeReport, sampled_loop_matrix
from ehas.solvers.plant import state_signal
from ehas.solvers.qp_mpc import QPMPC, MPCConstraints, MPCSettings, MPCWeights
from ehas.validation import positive

__all__ = ["QPMPCController", "QPMPCForceLaw", "ForceLag", "identify_force_lag",
           "MPCRideWeights", "MPCModel", "mpc_model", "design_model_modes",
           "closed_loop_modes", "build_qp_mpc", "compiled_force_loop", "STROKE_LIMIT",
           "MPC_RIDE_WEIGHTS", "PREVIEW_RIDE_WEIGHTS", "ACTUATOR_MODELS", "FORCE_STATES",
           "DAQP_MAX_ITER", "INJECTED_FAILURE"]

STROKE_LIMIT = 0.08
"""Suspension stroke limit |z_i − z_ui| [m] (docs/theory/equations.md §8)."""

ACTUATOR_MODELS = ("first-order", "ideal")
"""Prediction models of the actuators: the identified first-order force loop, or ideal."""

FORCE_STATES = ("measured", "model")
"""The first-order model's force state: the measured cylinder force, or the model's own
prediction (:class:`QPMPCForceLaw`)."""


@dataclass(frozen=True)
class MPCRideWeights(RideWeights):
    """:class:`~ehas.design.fullcar.baselines.RideWeights` plus two damping outputs of the
    MPC, each as an acceptable size (None: not weighted).

    The wheel velocity ``ż_ui`` is the tyre-deflection rate ``ż_ui − q̇_i`` of the
    prediction model, whose road is held over the horizon (``q̇ = 0``); the stroke rate is
    the damper velocity ``ż_i − ż_ui``.  Both rows are derived from the linear car (the
    time derivative of the stroke and tyre-deflection rows of ``C_z``: ``C_z A``).
    """

    wheel_velocity: float | None = None
    """Acceptable wheel (unsprung) velocity [m/s]; None: not weighted."""
    stroke_rate: float | None = None
    """Acceptable stroke rate [m/s]; None: not weighted."""

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            if name in ("wheel_velocity", "stroke_rate") and value is None:
                continue
            positive("MPCRideWeights", name, value)

    def damping_vector(self) -> np.ndarray:
        """Diagonal weights of the damping outputs [wheel velocities (4), stroke rates (4)]
        that are weighted, 1/s²."""
        scales = [s for s in (self.wheel_velocity, self.stroke_rate) if s is not None]
        return np.repeat(1.0 / np.square(scales), 4) if scales else np.zeros(0)


MPC_RIDE_WEIGHTS = MPCRideWeights(pitch_acc=0.788, roll_acc=1.73, stroke=0.0351,
                                  tyre_deflection=0.0115, force=2570.0, wheel_velocity=1.5)
"""Performance weights of ``qp-mpc``, tuned by ``benchmarks/tune_baselines.py`` (the
criterion of the other baselines, on the MPC's own linear model with the identified force
lag; design-model ζ ≥ 0.105; better than passive on every bump peak and ISO-C RMS).
The wheel-velocity weight (1.5 m/s) damps the wheel hop: without it the closed loop's
least-damped mode is the 12 Hz wheel hop at ζ = 0.08 (docs/design/qp-mpc.md)."""

PREVIEW_RIDE_WEIGHTS = MPCRideWeights(pitch_acc=1.34, roll_acc=2.47, stroke=0.0712,
                                      tyre_deflection=0.0267, force=2510.0,
                                      wheel_velocity=2.07)
"""Performance weights of ``qp-mpc-preview``, tuned as :data:`MPC_RIDE_WEIGHTS` (with the
rear-track preview in the tuning loop).  The LQR baseline's weights of ehas 0.1 left the
preview MPC's wheel hop at ζ = 0.05 on its design model (docs/design/qp-mpc.md)."""

DAQP_MAX_ITER = 200
"""Iteration cap of the shipped DAQP route: the closed-loop bump and ISO-C runs need at
most 3 active-set iterations per step (``benchmarks/bench_mpc.py``), so 200 is a cap that
only a pathological step reaches (its fallback is counted)."""

_MPC_DT = 0.005

INJECTED_FAILURE = "injected failure (fault qp-fail)"
"""Status of a QP solve made to fail by a ``qp-fail`` fault
(:attr:`QPMPCForceLaw.failure_windows`)."""


# --------------------------------------------------------------------------- force lag
@dataclass(frozen=True)
class ForceLag:
    r"""First-order model of the EH force loop, :math:`\dot F = (g F_d − F)/\tau`."""

    time_constant: float
    """τ [s]."""
    gain: float
    """DC gain g from demand to force [-]."""
    fit_rms_error: float
    """RMS one-step prediction error of the fit [N]."""
    force_rms: float
    """RMS of the identified force [N] (the scale of ``fit_rms_error``)."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.time_constant) and self.time_constant > 0):
            raise ParameterError(f"ForceLag.time_constant: received {self.time_constant!r}, "
                                 "allowed finite > 0 s")
        if not (math.isfinite(self.gain) and self.gain > 0):
            raise ParameterError(f"ForceLag.gain: received {self.gain!r}, allowed finite > 0")


def _demand_player(loop: Block, demand: np.ndarray, period: int) -> PythonBlock:
    """A controller block that plays a force-demand sequence through the force loop."""
    state = {"x": loop.initial_state(), "tick": 0}

    def reset() -> None:
        loop.reset()
        state.update(x=loop.initial_state(), tick=0)

    def step(x: np.ndarray, plant_state: np.ndarray, road: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
        k = min(state["tick"] // period, len(demand) - 1)
        state["tick"] += 1
        state["x"], command = loop.step(state["x"], demand[k], plant_state, road)
        return np.zeros(0), command

    return PythonBlock("force_lag_identification", loop.sample_time,
                       [loop.input("plant_state"), ROAD], [loop.output("command")], step,
                       reset=reset)


def identify_force_lag(params: SuspensionParams, feedback: ForceFeedback, *,
                       control_dt: float = 1e-3, sample_time: float = _MPC_DT,
                       duration: float = 2.0, amplitude: float = 1500.0,
                       seed: int = 0) -> ForceLag:
    r"""Identify the first-order force-loop model from the loop's own response.

    The EH plant (car on a flat road) and the force loop (``feedback`` and the valve servo)
    run in closed loop under random force-demand steps on the four corners (held 20–100 ms,
    uniform in ±``amplitude``); the force :math:`F` is read at every MPC step and
    :math:`F_{k+1} = a F_k + b F_{d,k}` is fitted by least squares (corners pooled), so
    :math:`\tau = −T/\ln a` and :math:`g = b/(1 − a)` with :math:`T` = ``sample_time``.

    Parameters
    ----------
    params : SuspensionParams
    feedback : ForceFeedback
        The force loop's feedback (the one the controller will run).
    control_dt : float
        Force-loop tick [s].
    sample_time : float
        MPC step [s] at which the model is fitted.
    duration : float
        Identification run [s].
    amplitude : float
        Demand amplitude [N].
    seed : int
        Seed of the random demand.

    Returns
    -------
    ForceLag

    Raises
    ------
    ParameterError
        If the fitted pole is not in (0, 1) (no first-order lag fits).
    """
    plant = Plant(params, "eh")
    loop = compiled_force_loop(plant, feedback, control_dt)
    period = int(round(sample_time / control_dt))
    n = int(round(duration / sample_time))
    rng = np.random.default_rng(seed)
    demand = np.zeros((n, 4))
    k = 0
    while k < n:
        hold = int(rng.integers(4, 21))
        demand[k:k + hold] = rng.uniform(-amplitude, amplitude, 4)
        k += hold
    road = RoadProfile(np.array([0.0, duration + 0.1]), np.zeros((2, 4)), 20.0,
                       "flat road (force-loop identification)")
    settings = SimulationSettings(control_dt=control_dt)
    res = simulate(plant, _demand_player(loop, demand, period), road, settings,
                   duration=duration)
    force = res.signals["forces"][::period][:n]
    X = np.column_stack([force[:-1].ravel(), demand[:-1].ravel()])
    y = force[1:].ravel()
    (a, b), *_ = np.linalg.lstsq(X, y, rcond=None)
    if not 0.0 < a < 1.0:
        raise ParameterError(f"identify_force_lag: fitted pole a = {a:.4g}; a first-order "
                             "lag needs 0 < a < 1")
    err = y - X @ np.array([a, b])
    return ForceLag(time_constant=float(-sample_time / math.log(a)), gain=float(b / (1 - a)),
                    fit_rms_error=float(np.sqrt(np.mean(err ** 2))),
                    force_rms=float(np.sqrt(np.mean(force ** 2))))


# --------------------------------------------------------------------------- the QP
@dataclass(frozen=True)
class MPCModel:
    r"""The QP-MPC's data in one place: prediction model, outputs, weights, limits.

    ``ẋ = A x + B u + E q``; performance outputs ``z = C_z x + D_zu u + D_zq q`` weighted by
    ``diag(q_z)``; the first 15 rows of ``z`` are
    :data:`~ehas.models.vehicle.PERFORMANCE_NAMES`, then the weighted damping outputs of
    :class:`MPCRideWeights`.  State ``[14 body states]`` or, with a force lag,
    ``[14 body states, F_1..F_4]`` (input: the demand).
    """

    A: np.ndarray
    B: np.ndarray
    E: np.ndarray
    C_z: np.ndarray
    D_zu: np.ndarray
    D_zq: np.ndarray
    q_z: np.ndarray
    """Diagonal of the output weight [1/unit²]."""
    constraints: MPCConstraints


def mpc_model(params: SuspensionParams, weights: RideWeights | None = None, *,
              force_lag: ForceLag | None = None, force_limit: float | None = None,
              stroke_limit: float = STROKE_LIMIT) -> MPCModel:
    """The prediction model, outputs, weights and limits of :func:`build_qp_mpc`."""
    weights = weights or MPC_RIDE_WEIGHTS
    car = FullCar(params.vehicle)
    lin = car.linear()
    c_z, d_zu, d_zq = car.linear_performance()
    force_limit = params.hydraulics.max_force if force_limit is None else float(force_limit)
    positive("", "stroke_limit", stroke_limit, unit="m")
    kt = np.asarray(params.vehicle.tyre_stiffness)
    static = np.asarray(params.vehicle.static_tyre_loads())
    A, B, E = lin.A, lin.B, lin.E
    q_z = weights.vector()
    if isinstance(weights, MPCRideWeights):
        # rates of the stroke (rows 3..6) and tyre-deflection (rows 7..10) outputs: these
        # rows read positions only, so their rate is C A (no input or road term)
        rows = []
        if weights.wheel_velocity is not None:
            rows.append(c_z[7:11] @ A)
        if weights.stroke_rate is not None:
            rows.append(c_z[3:7] @ A)
        if rows:
            extra = np.vstack(rows)
            c_z = np.vstack([c_z, extra])
            d_zu = np.vstack([d_zu, np.zeros((extra.shape[0], 4))])
            d_zq = np.vstack([d_zq, np.zeros((extra.shape[0], 4))])
            q_z = np.concatenate([q_z, weights.damping_vector()])
    if force_lag is not None:
        nx = A.shape[0]
        tau, g = force_lag.time_constant, force_lag.gain
        A = np.block([[A, B], [np.zeros((4, nx)), -np.eye(4) / tau]])
        B = np.vstack([np.zeros((nx, 4)), g * np.eye(4) / tau])
        E = np.vstack([E, np.zeros((4, E.shape[1]))])
        c_z, d_zu = np.hstack([c_z, d_zu]), np.zeros_like(d_zu)
    # rows 3..6 of the performance outputs are the strokes, 7..10 the tyre deflections
    constraints = MPCConstraints(
        u_max=force_limit, C_c=c_z[3:11], D_cu=d_zu[3:11], D_cq=d_zq[3:11],
        c_max=np.concatenate([np.full(4, stroke_limit), static / kt]))
    return MPCModel(A, B, E, c_z, d_zu, d_zq, q_z, constraints)


def build_qp_mpc(params: SuspensionParams, *, weights: RideWeights | None = None,
                 settings: MPCSettings | None = None, force_limit: float | None = None,
                 stroke_limit: float = STROKE_LIMIT, input_weight: float = 1e-12,
                 force_lag: ForceLag | None = None) -> QPMPC:
    r"""The QP-MPC of the full car (see the module docstring).

    Parameters
    ----------
    params : SuspensionParams
    weights : RideWeights, optional
        Performance weights (default :data:`MPC_RIDE_WEIGHTS`); an :class:`MPCRideWeights`
        adds the wheel-velocity and stroke-rate outputs.
    settings : MPCSettings, optional
        Rate (5 ms), horizon (20), solver route, preview.
    force_limit : float, optional
        Hard limit on the force demand [N]; default the stall force A_p P_s.
    stroke_limit : float
        Soft stroke limit [m].
    input_weight : float
        Extra R on the force demand [1/N²], a regulariser: the forces are already weighted
        as performance outputs.
    force_lag : ForceLag, optional
        None: ideal actuators (the force is the input).  Given: the prediction model has
        the four forces as states, :math:`\dot F = (g F_d − F)/\tau`, and the demand
        :math:`F_d` as input; the performance and constrained outputs read the force
        state (state order ``[14 body states, F_1..F_4]``).
    """
    m = mpc_model(params, weights, force_lag=force_lag, force_limit=force_limit,
                  stroke_limit=stroke_limit)
    mpc_weights = MPCWeights(Q_z=np.diag(m.q_z), R=input_weight * np.eye(4))
    return QPMPC(m.A, m.B, m.E, m.C_z, m.D_zu, m.D_zq, mpc_weights, m.constraints,
                 settings or MPCSettings(max_iter=DAQP_MAX_ITER))


def design_model_modes(mpc: QPMPC, threshold: float = 0.1) -> ModeReport:
    """Modes of the unconstrained MPC on its own design model: ``A_d + B_d G_x`` at the MPC
    step, with ``u_0 = G_x x_0`` its unconstrained first move on a flat road
    (:meth:`~ehas.solvers.qp_mpc.QPMPC.first_move_map`; ``G_x = −K``, the discrete LQR of
    the same weights, without move blocking)."""
    return ModeReport.from_matrices(mpc.Ad + mpc.Bd @ _state_gain(mpc), mpc.settings.dt,
                                    threshold)


def _state_gain(mpc: QPMPC) -> np.ndarray:
    """G_x of the unconstrained first move u_0 = G_x x_0 + G_q q_0 (−K without move
    blocking; with blocking, the blocked QP's)."""
    return mpc.first_move_map()[0][:, : mpc.nx]


# --------------------------------------------------------------------------- blocks
def compiled_force_loop(plant: Plant, feedback: ForceFeedback, sample_time: float
                        ) -> CasadiBlock:
    """The EH force loop block (:func:`~ehas.design.fullcar.force_loop.force_loop_block`:
    ``force`` demand, ``plant_state``, ``road`` -> ``command``) with its step function
    compiled to native code (same ports, state and operations): the MPC's Python loop
    steps it once per tick."""
    loop = force_loop_block(plant, feedback, sample_time)
    compiled, _ = compile_function(loop.step_function())
    return CasadiBlock(compiled, loop.inputs, loop.outputs, sample_time,
                       x0=loop.initial_state(), name=loop.name)


class QPMPCForceLaw(PythonBlock):
    """The MPC as a block: ``plant_state``, ``road`` (, ``road_ahead``) -> ``force``.

    It ticks at ``control_dt`` and solves the QP every ``mpc.settings.dt / control_dt``
    ticks, holding the demand in between.  With a first-order actuator model the force
    state is the measured cylinder force of the plant state (``force_state="measured"``)
    or the model's own prediction of it, ``F̂ ← a F̂ + b F_d`` at every MPC step
    (``"model"``: the force loop's fast dynamics stay out of the MPC's feedback).
    Counters of the last run:
    :attr:`fallback_count`, :attr:`statuses`, :attr:`iterations_max`,
    :meth:`evaluation_times`.
    """

    def __init__(self, mpc: QPMPC, plant: Plant, *, control_dt: float, preview: bool,
                 aware: bool, name: str, force_state: str = "measured") -> None:
        if force_state not in FORCE_STATES:
            raise ParameterError(f"force_state: received {force_state!r}, allowed "
                                 f"{FORCE_STATES}")
        ratio = mpc.settings.dt / control_dt
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ParameterError(f"MPCSettings.dt: received {mpc.settings.dt} s, allowed a "
                                 f"multiple of the control tick {control_dt} s")
        inputs = [state_signal(plant), ROAD]
        if preview:
            inputs.append(Signal("road_ahead", 4, "m"))
        super().__init__(name, control_dt, inputs, [FORCE])
        self.mpc = mpc
        self.preview = preview
        self.period = int(round(ratio))
        self.control_dt = control_dt
        self.failure_windows: tuple[tuple[float, float], ...] = ()
        """Time windows [start, end) [s] in which every QP solve is made to fail (the
        ``qp-fail`` fault scenario): the solver's answer is discarded and the counted
        fallback acts (:meth:`~ehas.solvers.qp_mpc.QPMPC.solve`, ``fail_status``)."""
        self._aware = aware
        self.force_state = force_state
        nb = N_BODY_STATES
        self._force_model = (mpc.Ad[nb:, nb:].copy(), mpc.Bd[nb:].copy()) if aware else None
        self._measured_force: Callable[[np.ndarray], np.ndarray] | None = None
        if aware and plant.kind != "ideal" and force_state == "measured":
            xs = ca.SX.sym("x", plant.n_states)
            fun = ca.Function("measured_force", [xs], [plant.force(xs, ca.SX.zeros(4))])
            self._measured_force = lambda x: np.asarray(fun(x), float).reshape(-1)
        self.reset()

    def reset(self) -> None:
        self.mpc.reset()
        self._tick = 0
        self._force = np.zeros(4)
        self._force_hat = np.zeros(4)
        self._times: list[float] = []
        self.statuses: dict[str, int] = {}

    @property
    def fallback_count(self) -> int:
        """Steps of the last run that used the fallback."""
        return self.mpc.fallback_count

    @property
    def iterations_max(self) -> int:
        """Largest solver iteration count of the last run."""
        return self.mpc.iterations_max

    def evaluation_times(self) -> np.ndarray:
        """Wall times of the MPC solves of the last run [s]."""
        return np.asarray(self._times)

    def _road_preview(self, road: np.ndarray, ahead: Callable[[np.ndarray], np.ndarray]
                      ) -> np.ndarray:
        n = self.mpc.N
        times = np.arange(n + 1) * self.mpc.settings.dt
        rows = np.asarray(ahead(times), dtype=float)  # (N+1, 4)
        held = np.repeat(np.asarray(road, float)[None, :], n + 1, axis=0)
        held[:, 2:] = rows[:, 2:]  # rear wheels: known from the front track
        return held

    def step(self, x: np.ndarray, plant_state: np.ndarray, road: np.ndarray,
             road_ahead: Callable[[np.ndarray], np.ndarray] | None = None
             ) -> tuple[np.ndarray, ...]:
        if self._tick % self.period == 0:
            xs = np.asarray(plant_state, float)
            xm = xs[:N_BODY_STATES]
            if self._aware:
                if self.force_state == "model":
                    measured = self._force_hat
                elif self._measured_force is None:
                    measured = self._force
                else:
                    measured = self._measured_force(xs)
                xm = np.concatenate([xm, measured])
            preview = None if road_ahead is None else self._road_preview(road, road_ahead)
            t = self._tick * self.control_dt
            failed = any(a <= t + 1e-9 * self.control_dt < b for a, b in self.failure_windows)
            sol = self.mpc.solve(xm, np.asarray(road, float), q_preview=preview,
                                 fail_status=INJECTED_FAILURE if failed else None)
            self._force = sol.u0
            if self._force_model is not None:
                a, b = self._force_model
                self._force_hat = a @ self._force_hat + b @ sol.u0
            self._times.append(sol.solve_time)
            self.statuses[sol.status] = self.statuses.get(sol.status, 0) + 1
        self._tick += 1
        return np.zeros(0), self._force.copy()


class QPMPCController(PythonBlock):
    """The full-car QP-MPC on a plant: a controller block (see the module docstring).

    Parameters
    ----------
    params : SuspensionParams
    plant : Plant
        The plant it drives: ideal actuators (the force is the command) or EH (the force
        loop ``feedback`` turns the demand into a valve command).
    preview : bool
        Use the rear wheels' road preview (``qp-mpc-preview``).
    feedback : ForceFeedback, optional
        The EH force loop's feedback; required on an EH plant.
    settings : MPCSettings, optional
        Default: 5 ms, N = 20, DAQP, cap :data:`DAQP_MAX_ITER`, time budget half the step.
    weights : RideWeights, optional
        Default :data:`MPC_RIDE_WEIGHTS`, :data:`PREVIEW_RIDE_WEIGHTS` with preview.
    actuator_model : {"first-order", "ideal"}
        Prediction model of the EH actuators (ignored on an ideal plant).
    force_lag : ForceLag, optional
        The first-order model; default identified by :func:`identify_force_lag`.
    control_dt : float
        Tick of the force loop and of the simulator [s].
    force_state : {"measured", "model"}
        The first-order model's force state (:class:`QPMPCForceLaw`).
    runtime : {"auto", "c", "python"}, optional
        Where the MPC step runs (:func:`ehas.design.codegen.attach_runtime`): ``"c"`` the
        exported C step through ``ctypes`` (the code of ``ehas codegen --controller
        qp-mpc``), ``"python"`` DAQP's Python package, ``"auto"`` C when a compiler is
        found and the build succeeds, else Python with a warning.  None (default):
        ``$EHAS_QP_RUNTIME``, else ``"auto"``.  :attr:`runtime` is the route in use.
    """

    def __init__(self, params: SuspensionParams, plant: Plant, *, preview: bool = False,
                 feedback: ForceFeedback | None = None, settings: MPCSettings | None = None,
                 weights: RideWeights | None = None, actuator_model: str = "first-order",
                 force_lag: ForceLag | None = None, control_dt: float = 1e-3,
                 force_state: str = "measured", runtime: str | None = None) -> None:
        if actuator_model not in ACTUATOR_MODELS:
            raise ParameterError(f"actuator_model: received {actuator_model!r}, allowed "
                                 f"{ACTUATOR_MODELS}")
        settings = settings or MPCSettings(max_iter=DAQP_MAX_ITER)
        if settings.preview != preview:
            settings = MPCSettings(**{**settings.__dict__, "preview": preview})
        ideal = plant.kind == "ideal"
        if not ideal and feedback is None:
            raise ParameterError("feedback: received None for an EH plant; give the force "
                                 "loop's feedback (e.g. default_force_fopid)")
        aware = not ideal and actuator_model == "first-order"
        if aware and force_lag is None:
            force_lag = identify_force_lag(params, feedback, control_dt=control_dt,
                                           sample_time=settings.dt)
        self.force_lag = force_lag if aware else None
        self.plant, self.feedback = plant, feedback
        self.actuator_model = actuator_model if not ideal else "ideal"
        self.params = params
        self.preview = preview
        name = ("qp-mpc-preview" if preview else "qp-mpc") + ("@ideal" if ideal else "")
        if weights is None:
            weights = PREVIEW_RIDE_WEIGHTS if preview else MPC_RIDE_WEIGHTS
        mpc = build_qp_mpc(params, weights=weights, settings=settings,
                           force_lag=self.force_lag)
        self.runtime = attach_runtime(mpc, runtime)
        """The route the MPC step runs on, ``"c"`` or ``"python"``."""
        self.law = QPMPCForceLaw(mpc, plant, control_dt=control_dt, preview=preview,
                                 aware=aware, name="qp_mpc", force_state=force_state)
        self.mpc = mpc
        ins = ["plant_state", "road"] + (["road_ahead"] if preview else [])
        if ideal:
            unit = PythonBlock("force_command", None, [FORCE], [Signal("command", 4, "N")],
                               lambda x, f: (np.zeros(0), f), feedthrough=True)
            parts: list[Block] = [self.law, unit]
        else:
            self.loop = compiled_force_loop(plant, feedback, control_dt)
            parts = [self.law, self.loop]
        self._composite = connect(parts, inputs=ins, outputs=["command"], name=name)
        super().__init__(name, control_dt, self._composite.inputs, self._composite.outputs,
                         n_states=self._composite.n_states,
                         x0=self._composite.initial_state())

    def reset(self) -> None:
        self._composite.reset()

    def step(self, x: np.ndarray, *u: object) -> tuple[np.ndarray, ...]:
        return self._composite.step(x, *u)

    def evaluation_times(self) -> np.ndarray:
        """Wall times of the MPC solves of the last run [s] (the simulator's step time)."""
        return self.law.evaluation_times()

    @property
    def fallback_count(self) -> int:
        """Steps of the last run that used the fallback."""
        return self.law.fallback_count

    def inject_failures(self, windows: tuple[tuple[float, float], ...]) -> None:
        """Make every QP solve in the time windows ``[start, end)`` [s] fail (a fault
        scenario; ``()`` clears them).  Kept across :meth:`reset`."""
        checked = []
        for window in windows:
            a, b = (float(v) for v in window)
            if not (np.isfinite(a) and a >= 0 and b > a):
                raise ParameterError(f"inject_failures: window {window!r}; allowed: "
                                     "(start, end) with 0 <= start < end [s]")
            checked.append((a, b))
        self.law.failure_windows = tuple(checked)

    def run_meta(self) -> dict[str, object]:
        """The QP figures of the last run, for a result's meta: ``qp_fallbacks``,
        ``qp_statuses``, ``qp_iterations_max``, ``qp_solve_time_max_s``,
        ``qp_time_budget_s``, ``qp_solver``, ``qp_runtime`` (``"c"`` or ``"python"``),
        ``qp_actuator_model``, ``qp_force_lag_s``."""
        times = self.law.evaluation_times()
        return {
            "qp_fallbacks": int(self.law.fallback_count),
            "qp_fallback_reasons": dict(self.mpc.fallback_reasons),
            "qp_statuses": dict(self.law.statuses),
            "qp_iterations_max": int(self.law.iterations_max),
            "qp_solve_time_max_s": float(times.max()) if times.size else None,
            "qp_time_budget_s": self.mpc.settings.solve_budget,
            "qp_solver": self.mpc.settings.solver,
            "qp_runtime": self.mpc.runtime,
            "qp_actuator_model": self.actuator_model,
            "qp_force_lag_s": None if self.force_lag is None else self.force_lag.time_constant,
        }


# --------------------------------------------------------------------------- modes
def _unconstrained_law_block(controller: QPMPCController, plant: Plant,
                             feedback: ForceFeedback | None, update: bool) -> CasadiBlock:
    """One tick of the unconstrained MPC (``u_d = G_x x̂``, the discrete LQR of its weights)
    on ``plant`` as a CasADi block: ``update`` ticks compute the demand, the others hold
    it; on an EH plant the force loop follows.  State ``[held demand (4), loop state]``."""
    gain = _state_gain(controller.mpc)
    xs = ca.SX.sym("plant_state", plant.n_states)
    q = ca.SX.sym("road", 4)
    held = ca.SX.sym("held", 4)
    f_hat = ca.SX.sym("force_hat", 4)
    xb = xs[:N_BODY_STATES]
    model = controller.force_lag is not None and controller.law.force_state == "model"
    if controller.force_lag is not None:
        xb = ca.vertcat(xb, f_hat if model else plant.force(xs, ca.SX.zeros(4)))
    demand = ca.mtimes(ca.DM(gain), xb) if update else held
    mine, mine_next = held, demand
    if model:  # the predicted force advances at the MPC step
        a, b = (ca.DM(m) for m in controller.law._force_model)
        mine = ca.vertcat(held, f_hat)
        mine_next = ca.vertcat(demand, ca.mtimes(a, f_hat) + ca.mtimes(b, demand)
                               if update else f_hat)
    if plant.kind == "ideal":
        c, c_next, command = mine, mine_next, demand
    else:
        loop = force_loop_block(plant, feedback, controller.law.sample_time).step_function()
        xl = ca.SX.sym("loop", loop.size1_in(0))
        c = ca.vertcat(mine, xl)
        xl_next, command = loop(xl, demand, xs, q)
        c_next = ca.vertcat(mine_next, xl_next)
    fun = ca.Function("unconstrained_mpc_tick", [c, xs, q], [c_next, command])
    return CasadiBlock(fun, [state_signal(plant), ROAD],
                       [Signal("command", 4, plant.actuator.command_unit if plant.kind
                               != "ideal" else "N")],
                       controller.law.sample_time, name="unconstrained_mpc")


def closed_loop_modes(controller: QPMPCController, plant: Plant,
                      feedback: ForceFeedback | None = None, *,
                      threshold: float = 0.1) -> ModeReport:
    r"""Modes of the unconstrained MPC closing the loop around ``plant`` (EH or ideal).

    The MPC solves every ``P`` ticks and holds its demand; the loop is periodic with period
    ``P Δt``.  The monodromy matrix :math:`M = J_h^{P-1} J_u` is the product of the tick
    Jacobians of the simulator (:func:`~ehas.solvers.modes.sampled_loop_matrix`: the
    plant's RK4 substeps and the force loop, exact linearisation at rest) for the update
    tick :math:`J_u` and the hold ticks :math:`J_h`; its eigenvalues map to continuous
    time by :math:`\log(z)/(P\,\Delta t)` (:class:`~ehas.solvers.modes.ModeReport`).
    The law is the MPC's unconstrained first move, the discrete LQR of its weights.
    """
    settings = SimulationSettings(control_dt=controller.law.sample_time)
    x0 = plant.rest_state()
    mats = [sampled_loop_matrix(plant, _unconstrained_law_block(controller, plant, feedback,
                                                                update), settings, x0=x0)
            for update in (True, False)]
    period = controller.law.period
    monodromy = np.linalg.matrix_power(mats[1], period - 1) @ mats[0]
    return ModeReport.from_matrices(monodromy, period * settings.control_dt, threshold)
