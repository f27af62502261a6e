"""The constrained QP-MPC (OSQP) as a full-car controller, with optional road preview.

:class:`QPMPCController` builds :class:`~ehas.solvers.qp_mpc.QPMPC` on the linear
force-input full car (``FullCar(params).linear()``), with the performance outputs and
weights of the LQR baseline (:class:`~ehas.design.fullcar.baselines.RideWeights`), so that the MPC
and the LQR bound are on the same cost.  Constraints (soft, exact penalty): stroke
``|z_i − z_ui| ≤ 0.08 m`` and dynamic tyre load ``|k_t (q_i − z_ui)| ≤`` static load; hard:
``|U_i| ≤ force_limit``.

OSQP has no CasADi law, so the MPC runs in the Python loop around the compiled plant.  On
an EH plant the force loop still runs every controller tick (1 kHz) as one compiled
CasADi function: the same cascade as every other controller
(:class:`~ehas.design.fullcar.force_loop.CascadeController`), whose outer law simply holds the
force demand that the MPC set at its own, slower rate.

Preview (``qp-mpc-preview``): the front wheels measure the road, so the rear wheels'
input over the horizon is known (the front track delayed by wheelbase/speed); the front
wheels' input is held at its current value.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ehas.design.fullcar.baselines import RideWeights
from ehas.design.fullcar.force_loop import CascadeController, ForceFeedback, force_law_function
from ehas.errors import ParameterError
from ehas.models.params import SuspensionParams
from ehas.models.plant import Plant
from ehas.models.vehicle import N_BODY_STATES, FullCar
from ehas.solvers.compile import compile_function
from ehas.solvers.protocol import Measurement
from ehas.solvers.qp_mpc import QPMPC, MPCConstraints, MPCSettings, MPCWeights
from ehas.validation import positive

__all__ = ["QPMPCController", "HeldForce", "build_qp_mpc", "STROKE_LIMIT"]

STROKE_LIMIT = 0.08
"""Suspension stroke limit |z_i − z_ui| [m] (docs/theory/equations.md §8)."""


def build_qp_mpc(params: SuspensionParams, *, weights: RideWeights | None = None,
                 settings: MPCSettings | None = None, force_limit: float | None = None,
                 stroke_limit: float = STROKE_LIMIT, input_weight: float = 1e-12) -> QPMPC:
    """The QP-MPC of the full car (see the module docstring).

    Parameters
    ----------
    params : SuspensionParams
    weights : RideWeights, optional
        Performance weights (the LQR baseline's by default).
    settings : MPCSettings, optional
        Rate (5 ms), horizon (20), OSQP settings, preview.
    force_limit : float, optional
        Hard force limit [N]; default the stall force A_p P_s.
    stroke_limit : float
        Soft stroke limit [m].
    input_weight : float
        Extra R on the forces [1/N²], a regulariser: the forces are already weighted as
        performance outputs.
    """
    weights = weights or RideWeights()
    car = FullCar(params.vehicle)
    lin = car.linear()
    c_z, d_zu, d_zq = car.linear_performance()
    force_limit = params.hydraulics.max_force if force_limit is None else float(force_limit)
    positive("", "stroke_limit", stroke_limit, unit="m")
    kt = np.asarray(params.vehicle.tyre_stiffness)
    static = np.asarray(params.vehicle.static_tyre_loads())
    # rows 3..6 of the performance outputs are the strokes, 7..10 the tyre deflections
    constraints = MPCConstraints(
        u_max=force_limit, C_c=c_z[3:11], D_cu=d_zu[3:11], D_cq=d_zq[3:11],
        c_max=np.concatenate([np.full(4, stroke_limit), static / kt]))
    mpc_weights = MPCWeights(Q_z=np.diag(weights.vector()), R=input_weight * np.eye(4))
    return QPMPC(lin.A, lin.B, lin.E, c_z, d_zu, d_zq, mpc_weights, constraints,
                 settings or MPCSettings())


class HeldForce:
    """Outer force law that outputs its own state: the force demand set from outside."""

    name = "held-force"

    def __init__(self, sample_time: float) -> None:
        self.sample_time = sample_time

    def initial_law_state(self) -> np.ndarray:
        return np.zeros(4)

    def force_law(self) -> ca.Function:
        return force_law_function("held_force", 4, lambda c, xb, q: (c, c))


class QPMPCController:
    """QP-MPC on OSQP as a plant controller (Python loop, compiled force loop).

    Parameters
    ----------
    params : SuspensionParams
    preview : bool
        Use the rear wheels' road preview (``qp-mpc-preview``).
    settings : MPCSettings, optional
    weights : RideWeights, optional
    control_dt : float
        Tick of the force loop and of the simulator [s]; the MPC runs every
        ``settings.dt / control_dt`` ticks.
    """

    def __init__(self, params: SuspensionParams, *, preview: bool = False,
                 settings: MPCSettings | None = None, weights: RideWeights | None = None,
                 control_dt: float = 1e-3) -> None:
        # eps 1e-3 (on inputs scaled by the force limit, i.e. ~27 N): measured on ISO-C at
        # 72 km/h, the same closed loop as 1e-4 (RMS heave 0.4373 against 0.4372 m/s²) at
        # half the solve time (median 0.69 against 1.33 ms, 10 against 20 iterations).
        settings = settings or MPCSettings(eps_abs=1e-3, eps_rel=1e-3)
        if settings.preview != preview:
            settings = MPCSettings(**{**settings.__dict__, "preview": preview})
        self.params = params
        self.preview = preview
        self.mpc = build_qp_mpc(params, weights=weights, settings=settings)
        self.name = "qp-mpc-preview" if preview else "qp-mpc"
        self.sample_time = float(control_dt)
        ratio = settings.dt / control_dt
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ParameterError(f"MPC dt = {settings.dt} s must be a multiple of the control "
                                 f"tick {control_dt} s")
        self.period = int(round(ratio))
        self._plant: Plant | None = None
        self._loop: ca.Function | None = None
        self._inner_state = np.zeros(0)
        self._tick = 0
        self._force = np.zeros(4)

    def for_plant(self, plant: Plant, feedback: ForceFeedback | None = None
                  ) -> QPMPCController:
        """Bind to a plant; on an EH plant ``feedback`` closes the force loop."""
        self._plant = plant
        if plant.kind == "ideal":
            self._loop = None
        else:
            cascade = CascadeController(HeldForce(self.sample_time), plant, feedback)
            law = cascade.casadi_law()
            sym_in = [ca.MX.sym(law.name_in(i), law.sparsity_in(i)) for i in range(3)]
            # one stacked output [law_state_next; command]: one conversion per tick
            self._loop, _ = compile_function(
                ca.Function("qp_force_loop", sym_in, [ca.vertcat(*law(*sym_in))]))
            self._inner_state = cascade.initial_law_state()[4:]
            self._initial_inner = self._inner_state.copy()
        return self

    @property
    def fallback_count(self) -> int:
        return self.mpc.fallback_count

    def evaluation_times(self) -> np.ndarray:
        """Wall times of the MPC solves of the last run [s] (the simulator's step time)."""
        return np.asarray(self._solve_times)

    def reset(self, plant_state0: np.ndarray) -> None:
        self.mpc.reset()
        self._solve_times: list[float] = []
        self._tick = 0
        self._force = np.zeros(4)
        if self._loop is not None:
            self._inner_state = self._initial_inner.copy()

    def _preview(self, meas: Measurement) -> np.ndarray | None:
        if not self.preview:
            return None
        n = self.mpc.N
        times = np.arange(n + 1) * self.mpc.settings.dt
        ahead = np.asarray(meas.road_ahead(times), dtype=float)  # (N+1, 4)
        held = np.repeat(np.asarray(meas.road, float)[None, :], n + 1, axis=0)
        held[:, 2:] = ahead[:, 2:]  # rear wheels: known from the front track
        return held

    def step(self, t: float, measurement: Measurement) -> np.ndarray:
        if self._tick % self.period == 0:
            xb = np.asarray(measurement.state[:N_BODY_STATES], float)
            sol = self.mpc.solve(xb, np.asarray(measurement.road, float),
                                 q_preview=self._preview(measurement))
            self._force = sol.u0
            self._solve_times.append(sol.solve_time)
        self._tick += 1
        if self._loop is None:
            return self._force.copy()
        law_state = np.concatenate([self._force, self._inner_state])
        out = self._loop(law_state, measurement.state, measurement.road).full().reshape(-1)
        self._inner_state = out[4:law_state.size]
        return out[law_state.size:]
