"""Contract of ehas.design.fullcar.mpc against expectations built here (issue #17).

The prediction model's rows and limits are typed by hand from the linear car (the wheel
velocity is the body state ż_ui, a stroke rate reads the stroke's position coefficients on
the velocities, the static deflection is the static tyre load over k_t, the stall force is
A_p P_s), the force-lag augmentation is checked as the ODE Ḟ = (g F_d − F)/τ it stands for,
and its exact discretisation in closed form (a = e^{−T/τ}, b = g(1 − a)).  The MPC block is
checked through what it hands the QP: a recorder wraps the QP's ``solve`` and a twin QP,
built alike, gives the first moves; the road preview is sampled by hand.  The messages of
the typed errors are pinned word for word.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

import ehas.design.fullcar.mpc as mpc_module
from ehas.design.fullcar.baselines import RideWeights
from ehas.design.fullcar.force_loop import PIForceLoop, force_loop_block
from ehas.design.fullcar.mpc import (
    DAQP_MAX_ITER,
    INJECTED_FAILURE,
    MPC_RIDE_WEIGHTS,
    PREVIEW_RIDE_WEIGHTS,
    ForceLag,
    MPCRideWeights,
    QPMPCController,
    QPMPCForceLaw,
    build_qp_mpc,
    compiled_force_loop,
    design_model_modes,
    identify_force_lag,
    mpc_model,
)
from ehas.errors import ParameterError
from ehas.models.params import GRAVITY, load_preset
from ehas.models.plant import Plant
from ehas.models.vehicle import FullCar
from ehas.solvers.block import Signal
from ehas.solvers.qp_mpc import MPCSettings

PARAMS = load_preset("alleyne-hedrick")
"""The preset of ``StudyConfig()``, the comparison's."""
LAG = ForceLag(time_constant=0.0028, gain=0.998, fit_rms_error=0.0, force_rms=1.0)
"""The alleyne-hedrick loop's identified lag (the module docstring), fixed."""
SHORT = MPCSettings(horizon=4, max_iter=DAQP_MAX_ITER, time_budget=10.0)
"""A 4-step horizon keeps the QPs small; the time budget is out of the way (a preempted
solve on the shared machine is not what these tests check)."""
DT = 0.005
"""The MPC step [s] (MPCSettings' default)."""


# ----------------------------------------------------------------------------- helpers
class Recorder:
    """Wraps a QP's ``solve`` and keeps what the controller handed it."""

    def __init__(self, mpc) -> None:
        self.calls: list[dict] = []
        self._solve = getattr(mpc.solve, "_solve", mpc.solve)  # not a recorder's recorder
        mpc.solve = self

    def __call__(self, x0, q0, q_preview=None, u_prev=None, fail_status=None):
        sol = self._solve(x0, q0, q_preview=q_preview, u_prev=u_prev,
                          fail_status=fail_status)
        self.calls.append({"x0": np.array(x0, float), "q0": np.array(q0, float),
                           "q_preview": None if q_preview is None else np.array(q_preview),
                           "fail_status": fail_status, "u0": sol.u0.copy()})
        return sol


class Bench:
    """The QPs (each with a twin built alike) and plants of one test module's run: a build
    takes ~0.3 s, so each kind is built once (in a fixture, not a module-level cache: one
    process runs many sessions under mutation testing)."""

    def __init__(self) -> None:
        self._qps: dict[tuple[bool, bool], tuple] = {}
        self._plants: dict[str, Plant] = {}

    def plant(self, kind: str) -> Plant:
        if kind not in self._plants:
            self._plants[kind] = Plant(PARAMS, kind)
        return self._plants[kind]

    def law(self, plant_kind: str = "ideal", *, lag: ForceLag | None = None,
            preview: bool = False, aware: bool = False, force_state: str = "measured",
            control_dt: float = 1e-3) -> tuple[QPMPCForceLaw, Recorder, object]:
        """A law on a fresh reset QP, the recorder of its solves and the reset twin."""
        key = (lag is not None, preview)
        if key not in self._qps:
            settings = MPCSettings(**{**SHORT.__dict__, "preview": preview})
            self._qps[key] = tuple(build_qp_mpc(PARAMS, settings=settings, force_lag=lag)
                                   for _ in range(2))
        mpc, twin = self._qps[key]
        twin.reset()
        law = QPMPCForceLaw(mpc, self.plant(plant_kind), control_dt=control_dt,
                            preview=preview, aware=aware, name="law", force_state=force_state)
        return law, Recorder(mpc), twin


@pytest.fixture(scope="module")
def bench() -> Bench:
    return Bench()


def _plant_states(n_states: int, ticks: int, seed: int) -> np.ndarray:
    """Small random plant states (strokes of mm: the soft limits stay inactive)."""
    return 1e-3 * np.random.default_rng(seed).standard_normal((ticks, n_states))


# ----------------------------------------------------------------------------- weights
@pytest.mark.parametrize("name", ["heave_acc", "pitch_acc", "roll_acc", "stroke",
                                  "tyre_deflection", "force", "wheel_velocity",
                                  "stroke_rate"])
def test_every_scale_of_the_mpc_weights_is_refused_word_for_word(name):
    with pytest.raises(ParameterError) as err:
        MPCRideWeights(**{name: -1.0})
    assert str(err.value) == f"MPCRideWeights.{name} = -1.0: allowed a finite number > 0"
    with pytest.raises(ParameterError) as err:
        MPCRideWeights(**{name: 0.0})
    assert str(err.value) == f"MPCRideWeights.{name} = 0.0: allowed a finite number > 0"


def test_only_the_two_damping_scales_may_be_none():
    w = MPCRideWeights(wheel_velocity=None, stroke_rate=None)
    assert w.damping_vector().shape == (0,)
    for name in ("heave_acc", "force"):
        with pytest.raises(ParameterError, match=f"MPCRideWeights.{name} = None"):
            MPCRideWeights(**{name: None})


def test_damping_vector_by_hand():
    both = MPCRideWeights(wheel_velocity=2.0, stroke_rate=0.5).damping_vector()
    np.testing.assert_array_equal(both, [0.25] * 4 + [4.0] * 4)
    np.testing.assert_array_equal(MPCRideWeights(stroke_rate=0.5).damping_vector(), [4.0] * 4)
    np.testing.assert_array_equal(MPCRideWeights(wheel_velocity=0.5).damping_vector(),
                                  [4.0] * 4)


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"time_constant": 0.0}, "ForceLag.time_constant: received 0.0, allowed finite > 0 s"),
    ({"time_constant": -1e-3},
     "ForceLag.time_constant: received -0.001, allowed finite > 0 s"),
    ({"time_constant": math.inf}, "ForceLag.time_constant: received inf, allowed finite > 0 s"),
    ({"time_constant": math.nan}, "ForceLag.time_constant: received nan, allowed finite > 0 s"),
    ({"gain": 0.0}, "ForceLag.gain: received 0.0, allowed finite > 0"),
    ({"gain": -1.0}, "ForceLag.gain: received -1.0, allowed finite > 0"),
    ({"gain": math.inf}, "ForceLag.gain: received inf, allowed finite > 0"),
    ({"gain": math.nan}, "ForceLag.gain: received nan, allowed finite > 0"),
])
def test_force_lag_refuses_word_for_word(kwargs, message):
    args = {"time_constant": 1e-3, "gain": 1.0, "fit_rms_error": 0.0, "force_rms": 1.0}
    with pytest.raises(ParameterError) as err:
        ForceLag(**{**args, **kwargs})
    assert str(err.value) == message
    ForceLag(**{**args, "time_constant": 1e-9, "gain": 1e-9})  # tiny but valid


# ----------------------------------------------------------------------------- the model
@pytest.fixture(scope="module")
def car():
    c = FullCar(PARAMS.vehicle)
    return c.linear(), c.linear_performance()


def test_damping_outputs_are_the_wheel_velocities_then_the_stroke_rates(car):
    """15 performance rows of the car, then ż_ui (unit rows on the body states 10..13),
    then ż_i − ż_ui (the strokes' position coefficients moved onto the velocities)."""
    lin, (cz, dzu, dzq) = car
    w = MPCRideWeights(wheel_velocity=2.0, stroke_rate=0.5)
    m = mpc_model(PARAMS, w)
    assert m.C_z.shape == (23, 14) and m.D_zu.shape == (23, 4) and m.D_zq.shape == (23, 4)
    np.testing.assert_array_equal(m.C_z[:15], cz)
    wheel = np.zeros((4, 14))
    wheel[:, 10:14] = np.eye(4)
    np.testing.assert_allclose(m.C_z[15:19], wheel, atol=1e-12)
    rate = np.zeros((4, 14))
    rate[:, 7:14] = cz[3:7, 0:7]
    np.testing.assert_allclose(m.C_z[19:23], rate, atol=1e-12)
    np.testing.assert_array_equal(m.D_zu[15:], 0.0)
    np.testing.assert_array_equal(m.D_zq[15:], 0.0)
    np.testing.assert_array_equal(m.D_zu[:15], dzu)
    np.testing.assert_array_equal(m.D_zq[:15], dzq)
    scales = [1.0, 1.0, 1.0] + [0.04] * 4 + [0.015] * 4 + [3000.0] * 4 + [2.0] * 4 + [0.5] * 4
    np.testing.assert_allclose(m.q_z, 1.0 / np.square(scales), rtol=1e-15)
    np.testing.assert_array_equal(m.A, lin.A)
    np.testing.assert_array_equal(m.B, lin.B)
    np.testing.assert_array_equal(m.E, lin.E)
    # the stroke rate alone takes rows 15..18
    only = mpc_model(PARAMS, MPCRideWeights(stroke_rate=0.5))
    assert only.C_z.shape == (19, 14)
    np.testing.assert_allclose(only.C_z[15:], rate, atol=1e-12)
    np.testing.assert_allclose(only.q_z[15:], [4.0] * 4)


def test_plain_ride_weights_and_the_default_weights(car):
    _, (cz, _, _) = car
    plain = mpc_model(PARAMS, RideWeights())
    assert plain.C_z.shape == (15, 14)
    np.testing.assert_array_equal(plain.C_z, cz)
    np.testing.assert_allclose(plain.q_z, RideWeights().vector())
    default = mpc_model(PARAMS)  # MPC_RIDE_WEIGHTS: wheel velocity 1.5 m/s, no stroke rate
    assert default.C_z.shape == (19, 14)
    scales = ([1.0, 0.788, 1.73] + [0.0351] * 4 + [0.0115] * 4 + [2570.0] * 4 + [1.5] * 4)
    np.testing.assert_allclose(default.q_z, 1.0 / np.square(scales), rtol=1e-15)


def test_limits_are_the_stall_force_the_stroke_and_the_static_deflection():
    v, h = PARAMS.vehicle, PARAMS.hydraulics
    a, b = v.front_distance, v.rear_distance
    body = v.sprung_mass * GRAVITY / (2.0 * (a + b)) * np.array([b, b, a, a])
    static = (body + GRAVITY * np.asarray(v.unsprung_mass)) / np.asarray(v.tyre_stiffness)
    m = mpc_model(PARAMS)
    c = m.constraints
    assert c.u_max.shape == (1,)  # one limit for the four actuators
    assert c.u_max[0] == pytest.approx(h.piston_area * h.supply_pressure, rel=1e-15)
    np.testing.assert_allclose(c.c_max, np.concatenate([np.full(4, 0.08), static]),
                               rtol=1e-12)
    # the rows: strokes z_i − z_ui (heave 1, the wheel −1, pitch ∓a/±b, no velocity) and
    # tyre deflections z_ui − q_i; no input feedthrough
    assert c.C_c.shape == (8, 14)
    np.testing.assert_allclose(c.C_c[:4, 0], 1.0)
    np.testing.assert_allclose(c.C_c[:4, 3:7], -np.eye(4))
    np.testing.assert_allclose(np.abs(c.C_c[:4, 1]), [a, a, b, b], rtol=1e-12)
    assert np.all(np.sign(c.C_c[:2, 1]) == -np.sign(c.C_c[2:4, 1]))
    np.testing.assert_array_equal(c.C_c[:4, 7:], 0.0)
    tyre = np.zeros((4, 14))
    tyre[:, 3:7] = np.eye(4)
    np.testing.assert_allclose(c.C_c[4:], tyre, atol=1e-15)
    np.testing.assert_array_equal(c.D_cu, 0.0)
    np.testing.assert_allclose(c.D_cq, np.vstack([np.zeros((4, 4)), -np.eye(4)]))
    given = mpc_model(PARAMS, force_limit=1234.5, stroke_limit=0.05).constraints
    assert given.u_max.tolist() == [1234.5]
    np.testing.assert_allclose(given.c_max, np.concatenate([np.full(4, 0.05), static]))
    for bad in (0.0, -0.08):
        with pytest.raises(ParameterError) as err:
            mpc_model(PARAMS, stroke_limit=bad)
        assert str(err.value) == f"stroke_limit = {bad} m: allowed a finite number > 0 m"


def test_force_lag_model_is_the_first_order_loop(car):
    """With the lag: ẋ = A x + B F + E q, Ḟ = (g F_d − F)/τ; the outputs read the force
    state where they read the force (D_zu moves into the state columns)."""
    lin, _ = car
    plain = mpc_model(PARAMS)
    m = mpc_model(PARAMS, force_lag=LAG)
    assert m.A.shape == (18, 18) and m.B.shape == (18, 4) and m.E.shape == (18, 4)
    rng = np.random.default_rng(3)
    for _ in range(3):
        x, f, fd, q = (rng.standard_normal(n) for n in (14, 4, 4, 4))
        xa = np.concatenate([x, f])
        dot = m.A @ xa + m.B @ fd + m.E @ q
        np.testing.assert_allclose(dot[:14], lin.A @ x + lin.B @ f + lin.E @ q, atol=1e-9)
        np.testing.assert_allclose(dot[14:], (LAG.gain * fd - f) / LAG.time_constant,
                                   rtol=1e-12)
        z = m.C_z @ xa + m.D_zu @ fd + m.D_zq @ q
        np.testing.assert_allclose(z, plain.C_z @ x + plain.D_zu @ f + plain.D_zq @ q,
                                   atol=1e-9)
        c = m.constraints
        np.testing.assert_allclose(c.C_c @ xa + c.D_cu @ fd + c.D_cq @ q,
                                   (plain.C_z @ x + plain.D_zu @ f + plain.D_zq @ q)[3:11],
                                   atol=1e-12)
    np.testing.assert_array_equal(m.D_zu, 0.0)
    np.testing.assert_array_equal(m.q_z, plain.q_z)


def test_build_hands_the_model_weights_limits_and_settings_to_the_qp():
    mpc = build_qp_mpc(PARAMS, settings=SHORT, force_limit=2000.0, stroke_limit=0.06,
                       input_weight=2e-9, force_lag=LAG)
    m = mpc_model(PARAMS, force_lag=LAG, force_limit=2000.0, stroke_limit=0.06)
    for name in ("A", "B", "E", "C_z", "D_zu", "D_zq"):
        np.testing.assert_array_equal(getattr(mpc, name), getattr(m, name), err_msg=name)
    np.testing.assert_array_equal(mpc.weights.Q_z, np.diag(m.q_z))
    np.testing.assert_allclose(mpc.weights.R, 2e-9 * np.eye(4), rtol=1e-15)
    np.testing.assert_array_equal(mpc.u_max, np.full(4, 2000.0))
    np.testing.assert_allclose(mpc.c_max[:4], 0.06)
    assert mpc.settings is SHORT and mpc.nx == 18


def test_default_build_is_the_documented_one():
    """5 ms, N = 20, DAQP capped at DAQP_MAX_ITER = 200, R = 1e-12 I, the stall force."""
    mpc = build_qp_mpc(PARAMS)
    s = mpc.settings
    assert (s.dt, s.horizon, s.solver, s.max_iter, s.preview) == (DT, 20, "daqp", 200, False)
    assert DAQP_MAX_ITER == 200 and s.solve_budget == pytest.approx(DT / 2, rel=1e-15)
    np.testing.assert_allclose(mpc.weights.R, 1e-12 * np.eye(4), rtol=1e-15)
    h = PARAMS.hydraulics
    np.testing.assert_allclose(mpc.u_max, h.piston_area * h.supply_pressure, rtol=1e-15)
    assert mpc.nx == 14


def test_design_model_modes_are_those_of_the_qps_own_first_moves():
    """A second route to G_x: the first moves of unconstrained QP solves (x_0 = ε e_i on a
    flat road, the soft limits inactive), column by column; the modes are the eigenvalues
    of A_d + B_d G_x at the MPC step (relative 1e-8: DAQP solves the KKT system exactly up
    to rounding)."""
    mpc = build_qp_mpc(PARAMS, settings=SHORT)
    eps = 1e-5
    cols = []
    for i in range(mpc.nx):
        mpc.reset()
        x0 = np.zeros(mpc.nx)
        x0[i] = eps
        sol = mpc.solve(x0, np.zeros(4))
        assert not sol.used_fallback and sol.slack_max == 0.0
        cols.append(sol.u0 / eps)
    gain = np.column_stack(cols)
    want = np.linalg.eigvals(mpc.Ad + mpc.Bd @ gain)
    report = design_model_modes(mpc, threshold=0.37)
    assert report.threshold == 0.37 and report.sample_time == DT
    got = report.sampled_eigenvalues_z
    assert got.shape == (14,)
    for z in want:
        assert np.min(np.abs(got - z)) <= 1e-8 * max(1.0, abs(z)), z
    assert design_model_modes(mpc).threshold == 0.1


# ----------------------------------------------------------------------------- the block
def test_the_block_holds_the_body_state_and_road_of_every_fifth_tick(bench):
    """1 ms ticks, 5 ms MPC: solves at ticks 0, 5, 10 with the body state (the first 14
    plant states) and road of those ticks; the demand is held in between, and the block
    hands out a copy."""
    law, rec, twin = bench.law()
    assert law.period == 5 and law.sample_time == 1e-3 and law.control_dt == 1e-3
    assert law.input_names == ("plant_state", "road") and law.output_names == ("force",)
    xs = _plant_states(14, 12, 1)
    qs = 1e-3 * np.random.default_rng(2).standard_normal((12, 4))
    out = []
    for x, q in zip(xs, qs, strict=True):
        xn, f = law.step(np.zeros(0), x, q)
        assert xn.shape == (0,)
        out.append(f.copy())
        f[:] = 99.0  # the caller's copy: the held demand must not change
    assert len(rec.calls) == 3
    want = []
    for call, k in zip(rec.calls, (0, 5, 10), strict=True):
        np.testing.assert_array_equal(call["x0"], xs[k])
        np.testing.assert_array_equal(call["q0"], qs[k])
        assert call["q_preview"] is None and call["fail_status"] is None
        want.append(twin.solve(xs[k], qs[k]).u0)
    for t, f in enumerate(out):
        np.testing.assert_allclose(f, want[t // 5], rtol=1e-12, atol=1e-9)
    assert np.max(np.abs(want[0])) > 1.0  # a real demand, not zeros
    assert len(law.evaluation_times()) == 3 and np.all(law.evaluation_times() >= 0)
    assert law.statuses == {"solved": 3}


def test_reset_starts_the_hold_and_the_counters_again(bench):
    law, rec, twin = bench.law("eh", lag=LAG, aware=True, force_state="model")
    xs = _plant_states(bench.plant("eh").n_states, 7, 4)
    q = np.zeros(4)
    for x in xs:
        law.step(np.zeros(0), x, q)
    assert len(rec.calls) == 2
    law.reset()
    assert law.statuses == {} and law.evaluation_times().shape == (0,)
    _, f = law.step(np.zeros(0), xs[0], q)
    assert len(rec.calls) == 3  # the first tick after a reset solves
    np.testing.assert_array_equal(rec.calls[2]["x0"][14:], 0.0)  # F̂ starts at zero again
    np.testing.assert_allclose(f, twin.solve(rec.calls[2]["x0"], q).u0, rtol=1e-12,
                               atol=1e-9)
    assert law.statuses == {"solved": 1} and len(law.evaluation_times()) == 1


def test_period_and_force_state_are_checked_word_for_word():
    mpc = build_qp_mpc(PARAMS, settings=SHORT)
    plant = Plant(PARAMS, "ideal")
    for dt in (0.002, 0.003, 0.01):
        with pytest.raises(ParameterError) as err:
            QPMPCForceLaw(mpc, plant, control_dt=dt, preview=False, aware=False, name="a")
        assert str(err.value) == (f"MPCSettings.dt: received 0.005 s, allowed a multiple of "
                                  f"the control tick {dt} s")
    one = QPMPCForceLaw(mpc, plant, control_dt=DT, preview=False, aware=False, name="a")
    assert one.period == 1
    with pytest.raises(ParameterError) as err:
        QPMPCForceLaw(mpc, plant, control_dt=1e-3, preview=False, aware=False, name="a",
                      force_state="estimated")
    assert str(err.value) == ("force_state: received 'estimated', allowed "
                              "('measured', 'model')")


def test_preview_feeds_the_rear_track_ahead_and_holds_the_front(bench):
    """q_preview row k at t = k·dt: the front wheels the road now, the rear wheels the
    road ahead's columns 3 and 4 (its front columns are ignored)."""
    law, rec, _ = bench.law(preview=True)
    assert law.input_names == ("plant_state", "road", "road_ahead")
    assert law.input("road_ahead") == Signal("road_ahead", 4, "m")
    asked = []

    def ahead(t):
        asked.append(np.array(t))
        return np.column_stack([np.full_like(t, 7.0), np.full_like(t, 8.0),
                                0.01 + 0.5 * t, -0.02 + 0.25 * t])

    road = np.array([0.003, -0.002, 0.001, 0.004])
    law.step(np.zeros(0), np.zeros(14), road, ahead)
    np.testing.assert_allclose(asked[0], np.arange(5) * DT, rtol=0, atol=1e-15)
    t = np.arange(5) * DT
    want = np.column_stack([np.full(5, 0.003), np.full(5, -0.002), 0.01 + 0.5 * t,
                            -0.02 + 0.25 * t])
    np.testing.assert_allclose(rec.calls[0]["q_preview"], want, rtol=1e-15)
    np.testing.assert_array_equal(rec.calls[0]["q0"], road)
    # a road of integers (a flat road typed as [0, 0, 0, 0]) keeps the rear's decimals
    law.reset()
    law.step(np.zeros(0), np.zeros(14), [0, 0, 0, 0], ahead)
    want[:, :2] = 0.0
    np.testing.assert_allclose(rec.calls[1]["q_preview"], want, rtol=1e-15)


def test_failure_windows_fail_the_solves_in_start_inclusive_end_exclusive(bench):
    """Solves at 0, 5, …, 30 ms; the window [10, 20) ms fails those at 10 and 15 ms; a
    start within 1e-9 of a tick of the solve's time still takes it (rounding of k·dt)."""
    law, rec, _ = bench.law()
    law.failure_windows = ((0.010, 0.020), (0.025 + 0.5e-12, 0.0250005))
    for _ in range(31):
        law.step(np.zeros(0), np.zeros(14), np.zeros(4))
    status = [c["fail_status"] for c in rec.calls]
    assert status == [None, None, INJECTED_FAILURE, INJECTED_FAILURE, None,
                      INJECTED_FAILURE, None]
    assert law.statuses == {"solved": 4, INJECTED_FAILURE: 3}
    assert law.fallback_count == 3
    law.reset()
    law.failure_windows = ((0.025 + 2e-12, 1.0),)  # 2e-9 of a tick after 25 ms: 30 ms on
    for _ in range(31):
        law.step(np.zeros(0), np.zeros(14), np.zeros(4))
    assert [c["fail_status"] for c in rec.calls[7:]] == [None] * 6 + [INJECTED_FAILURE]
    # the comparison is start <= t + 1e-9·tick < end, at its edges exactly (t = 10 ms)
    edge = 10 * 1e-3 + 1e-9 * 1e-3
    for window, fails in (((edge, 1.0), True), ((0.0, edge), False)):
        law.reset()
        law.failure_windows = (window,)
        for _ in range(11):
            law.step(np.zeros(0), np.zeros(14), np.zeros(4))
        assert (rec.calls[-1]["fail_status"] == INJECTED_FAILURE) is fails, window


def test_measured_force_state_is_the_plant_force(bench):
    """EH plant, first-order model, measured: x_0 = [body state, U_1..U_4] (plant states
    14..17 of the load-pressure model)."""
    law, rec, _ = bench.law("eh", lag=LAG, aware=True)
    xs = _plant_states(bench.plant("eh").n_states, 6, 5)
    xs[:, 14:18] = [[100.0, -200.0, 300.0, -400.0]] * 6
    for x in xs:
        law.step(np.zeros(0), x, np.zeros(4))
    for call, k in zip(rec.calls, (0, 5), strict=True):
        np.testing.assert_array_equal(call["x0"], xs[k][:18])


def test_model_force_state_follows_the_exact_discrete_lag(bench):
    """force_state="model": F̂ ← a F̂ + b F_d at every MPC step with a = e^{−T/τ} and
    b = g (1 − e^{−T/τ}) (the zero-order hold of Ḟ = (g F_d − F)/τ), from F̂ = 0."""
    law, rec, _ = bench.law("eh", lag=LAG, aware=True, force_state="model")
    xs = _plant_states(bench.plant("eh").n_states, 11, 6)
    xs[:, 14:18] = 5000.0  # a measured force the model must not read
    for x in xs:
        law.step(np.zeros(0), x, np.zeros(4))
    a = math.exp(-DT / LAG.time_constant)
    b = LAG.gain * (1.0 - a)
    f_hat = np.zeros(4)
    assert len(rec.calls) == 3
    for call, k in zip(rec.calls, (0, 5, 10), strict=True):
        np.testing.assert_array_equal(call["x0"][:14], xs[k][:14])
        np.testing.assert_allclose(call["x0"][14:], f_hat, rtol=1e-12, atol=1e-9)
        f_hat = a * f_hat + b * call["u0"]
    assert np.max(np.abs(rec.calls[2]["x0"][14:])) > 1.0


def test_without_a_plant_force_the_force_state_is_the_last_demand(bench):
    """Aware on ideal actuators (no force state in the plant): the force fed back is the
    demand of the previous MPC step (zero at the first)."""
    law, rec, _ = bench.law("ideal", lag=LAG, aware=True)
    xs = _plant_states(14, 11, 7)
    for x in xs:
        law.step(np.zeros(0), x, np.zeros(4))
    np.testing.assert_array_equal(rec.calls[0]["x0"], np.concatenate([xs[0], np.zeros(4)]))
    for i, k in ((1, 5), (2, 10)):
        np.testing.assert_array_equal(rec.calls[i]["x0"],
                                      np.concatenate([xs[k], rec.calls[i - 1]["u0"]]))


def test_not_aware_feeds_the_body_state_only(bench):
    law, rec, _ = bench.law("eh")
    xs = _plant_states(bench.plant("eh").n_states, 1, 8)
    law.step(np.zeros(0), xs[0], np.zeros(4))
    np.testing.assert_array_equal(rec.calls[0]["x0"], xs[0][:14])


# ----------------------------------------------------------------------------- controller
def _scales(w: MPCRideWeights) -> list[float]:
    return ([w.heave_acc, w.pitch_acc, w.roll_acc] + [w.stroke] * 4
            + [w.tyre_deflection] * 4 + [w.force] * 4 + [w.wheel_velocity] * 4)


def test_controller_on_ideal_actuators_commands_the_mpcs_force(bench):
    """Name, weights (the documented defaults, typed), the preview flag forced into the
    settings, the ideal model on an ideal plant, and the command = the MPC's demand."""
    plant = bench.plant("ideal")
    typed = {False: [1.0, 0.788, 1.73] + [0.0351] * 4 + [0.0115] * 4 + [2570.0] * 4
             + [1.5] * 4,
             True: [1.0, 1.34, 2.47] + [0.0712] * 4 + [0.0267] * 4 + [2510.0] * 4
             + [2.07] * 4}
    assert typed[False] == _scales(MPC_RIDE_WEIGHTS)
    assert typed[True] == _scales(PREVIEW_RIDE_WEIGHTS)
    for preview, name in ((False, "qp-mpc@ideal"), (True, "qp-mpc-preview@ideal")):
        other = MPCSettings(**{**SHORT.__dict__, "preview": not preview})
        ctrl = QPMPCController(PARAMS, plant, preview=preview, settings=other,
                               force_lag=LAG, runtime="python")
        assert ctrl.name == name and ctrl.actuator_model == "ideal"
        assert ctrl.force_lag is None and ctrl.mpc.nx == 14 and ctrl.preview is preview
        s = ctrl.mpc.settings
        assert s.preview is preview and (s.horizon, s.time_budget) == (4, 10.0)
        np.testing.assert_allclose(np.diag(ctrl.mpc.weights.Q_z),
                                   1.0 / np.square(typed[preview]), rtol=1e-15)
        assert ctrl.runtime == "python" and ctrl.law.period == 5
        assert ctrl.law.preview is preview and ctrl.law.mpc is ctrl.mpc
        assert ctrl.input_names == ("plant_state", "road") + (("road_ahead",) if preview
                                                              else ())
        assert ctrl.output_names == ("command",) and ctrl.sample_time == 1e-3
    # the last one (preview) steps: its command is the demand of a twin QP
    ctrl = QPMPCController(PARAMS, plant, settings=SHORT, runtime="python")
    twin = build_qp_mpc(PARAMS, settings=SHORT)
    xs = _plant_states(14, 6, 9)
    x = ctrl.initial_state()
    for k, xp in enumerate(xs):
        x, command = ctrl.step(x, xp, np.zeros(4))
        if k % 5 == 0:
            want = twin.solve(xp, np.zeros(4)).u0
        np.testing.assert_allclose(command, want, rtol=1e-12, atol=1e-9)
    assert np.max(np.abs(want)) > 1.0
    assert len(ctrl.evaluation_times()) == 2
    ctrl.reset()
    assert len(ctrl.evaluation_times()) == 0


def test_default_controller_settings_are_the_documented_ones(bench):
    ctrl = QPMPCController(PARAMS, bench.plant("ideal"), runtime="python")
    s = ctrl.mpc.settings
    assert (s.dt, s.horizon, s.max_iter, s.solver, s.preview) == (DT, 20, 200, "daqp", False)
    assert ctrl.name == "qp-mpc@ideal" and ctrl.law.control_dt == 1e-3


def test_controller_arguments_are_refused_word_for_word(bench):
    plant = bench.plant("ideal")
    with pytest.raises(ParameterError) as err:
        QPMPCController(PARAMS, plant, actuator_model="second-order")
    assert str(err.value) == ("actuator_model: received 'second-order', allowed "
                              "('first-order', 'ideal')")
    with pytest.raises(ParameterError) as err:
        QPMPCController(PARAMS, bench.plant("eh"), settings=SHORT)
    assert str(err.value) == ("feedback: received None for an EH plant; give the force "
                              "loop's feedback (e.g. default_force_fopid)")


@pytest.fixture(scope="module")
def feedback():
    """The PI force loop (``force_loop = "pi"``): cheaper to build than the FOPID, and the
    block does not depend on which feedback it runs."""
    return PIForceLoop(PARAMS.hydraulics)


def test_controller_on_eh_is_the_aware_mpc_then_the_force_loop(bench, feedback):
    """EH plant, first-order model: the QP gets [body state, U_1..U_4] and the command is
    the compiled force loop's answer to the demand."""
    plant = bench.plant("eh")
    ctrl = QPMPCController(PARAMS, plant, feedback=feedback, force_lag=LAG, settings=SHORT,
                           force_state="model", runtime="python")
    assert ctrl.name == "qp-mpc" and ctrl.actuator_model == "first-order"
    assert ctrl.force_lag is LAG and ctrl.mpc.nx == 18 and ctrl.law.force_state == "model"
    meta = ctrl.run_meta()
    assert meta["qp_actuator_model"] == "first-order" and meta["qp_force_lag_s"] == 0.0028
    ctrl = QPMPCController(PARAMS, plant, feedback=feedback, force_lag=LAG, settings=SHORT,
                           runtime="python")
    rec = Recorder(ctrl.mpc)
    loop = compiled_force_loop(plant, feedback, 1e-3)
    xl = loop.initial_state()
    x = ctrl.initial_state()
    xs = _plant_states(plant.n_states, 3, 10)
    for xp in xs:
        x, command = ctrl.step(x, xp, np.zeros(4))
        xl, want = loop.step(xl, rec.calls[0]["u0"], xp, np.zeros(4))
        np.testing.assert_allclose(command, want, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(rec.calls[0]["x0"], xs[0][:18])
    ideal = QPMPCController(PARAMS, plant, feedback=feedback, force_lag=LAG, settings=SHORT,
                            actuator_model="ideal", runtime="python")
    assert ideal.force_lag is None and ideal.mpc.nx == 14
    assert ideal.actuator_model == "ideal" and ideal.run_meta()["qp_force_lag_s"] is None


def test_failure_windows_are_checked_and_kept_across_reset(bench):
    ctrl = QPMPCController(PARAMS, bench.plant("ideal"), settings=SHORT, runtime="python")
    ctrl.inject_failures(((0, 0.5), (1, math.inf)))
    assert ctrl.law.failure_windows == ((0.0, 0.5), (1.0, math.inf))
    assert all(type(v) is float for w in ctrl.law.failure_windows for v in w)
    ctrl.reset()
    assert ctrl.law.failure_windows == ((0.0, 0.5), (1.0, math.inf))
    for bad in ((-1, 1), (1, 1), (2, 1), (math.nan, 1), (math.inf, math.inf)):
        with pytest.raises(ParameterError) as err:
            ctrl.inject_failures((bad,))
        assert str(err.value) == (f"inject_failures: window {bad!r}; allowed: (start, end) "
                                  "with 0 <= start < end [s]")
    ctrl.inject_failures(())
    assert ctrl.law.failure_windows == ()


def test_run_meta_reports_the_last_run(bench):
    """A 1e-9 s budget: every solve of 11 ticks (3) falls back, and the meta says so."""
    tight = MPCSettings(**{**SHORT.__dict__, "time_budget": 1e-9})
    ctrl = QPMPCController(PARAMS, bench.plant("ideal"), settings=tight, runtime="python")
    before = ctrl.run_meta()
    assert before["qp_solve_time_max_s"] is None and before["qp_statuses"] == {}
    x = ctrl.initial_state()
    for _ in range(11):
        x, _ = ctrl.step(x, np.zeros(14), np.zeros(4))
    meta = ctrl.run_meta()
    times = ctrl.evaluation_times()
    assert len(times) == 3 and ctrl.fallback_count == 3
    assert meta == {
        "qp_fallbacks": 3, "qp_fallback_reasons": {"time budget exceeded": 3},
        "qp_statuses": {"time budget exceeded": 3},
        "qp_iterations_max": ctrl.law.iterations_max,
        "qp_solve_time_max_s": float(np.max(times)), "qp_time_budget_s": 1e-9,
        "qp_solver": "daqp", "qp_runtime": "python", "qp_actuator_model": "ideal",
        "qp_force_lag_s": None}
    assert type(meta["qp_fallbacks"]) is int and type(meta["qp_iterations_max"]) is int


def test_compiled_force_loop_is_the_force_loop_block(bench, feedback):
    plant = bench.plant("eh")
    loop = compiled_force_loop(plant, feedback, 1e-3)
    ref = force_loop_block(plant, feedback, 1e-3)
    assert loop.inputs == ref.inputs and loop.outputs == ref.outputs
    assert loop.sample_time == 1e-3 and loop.name == ref.name
    np.testing.assert_array_equal(loop.initial_state(), ref.initial_state())
    fun = ref.step_function()
    rng = np.random.default_rng(11)
    x = ref.initial_state() + 1e-3 * rng.standard_normal(ref.n_states)
    demand, xp, q = 500.0 * rng.standard_normal(4), _plant_states(plant.n_states, 1, 12)[0], \
        1e-3 * rng.standard_normal(4)
    got = loop.step(x, demand, xp, q)
    want = fun(x, demand, xp, q)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_allclose(g, np.asarray(w, float).reshape(-1), rtol=1e-12,
                                   atol=1e-12)

    class Offset(PIForceLoop):
        """A feedback whose initial state is not zero (the shipped ones start at rest)."""

        def initial_state(self) -> np.ndarray:
            return super().initial_state() + 1.0

    offset = Offset(PARAMS.hydraulics)
    np.testing.assert_array_equal(compiled_force_loop(plant, offset, 1e-3).initial_state(),
                                  force_loop_block(plant, offset, 1e-3).initial_state())
    assert np.all(force_loop_block(plant, offset, 1e-3).initial_state() == 1.0)


# ----------------------------------------------------------------------------- identification
class _PassLoop:
    """A force loop whose command is its demand (the identification's plant is replaced by
    an exact first-order lag of it, so the fit has a closed-form answer)."""

    sample_time = 1e-3

    def __init__(self) -> None:
        self.resets = 0

    def input(self, name: str) -> Signal:
        return Signal(name, 22, "mixed", units=("-",) * 22)

    def output(self, name: str) -> Signal:
        return Signal(name, 4, "A")

    def initial_state(self) -> np.ndarray:
        return np.zeros(0)

    def reset(self) -> None:
        self.resets += 1

    def step(self, x, demand, plant_state, road):
        return x, np.asarray(demand, float)


def _lag_plant(tau: float, gain: float, noise: float = 0.0, forces=None):
    """A stand-in for ``simulate``: steps the identification's controller every tick and
    returns the forces of the exact lag F_{j+1} = α F_j + g (1 − α) u_j, α = e^{−dt/τ}
    (or ``forces(n)``), plus ``noise`` N of seeded white noise; keeps what it was given."""
    seen: dict = {}

    def simulate(plant, controller, road, settings, *, duration):
        dt = settings.control_dt
        ticks = int(round(duration / dt))
        seen.update(plant=plant, road=road, dt=dt, duration=duration)
        controller.reset()
        x = controller.initial_state()
        commands = np.zeros((ticks, 4))
        for j in range(ticks):
            x, commands[j] = controller.step(x, np.zeros(22), road.at(j * dt))
        alpha = math.exp(-dt / tau)
        f = np.zeros((ticks + 1, 4))
        for j in range(ticks):
            f[j + 1] = alpha * f[j] + gain * (1 - alpha) * commands[j]
        if forces is not None:
            f = forces(ticks + 1)
        f = f + noise * np.random.default_rng(21).standard_normal(f.shape)
        seen.update(commands=commands, forces=f)
        return SimpleNamespace(signals={"forces": f})

    return simulate, seen


def test_identification_recovers_an_exact_lag_from_its_own_demand(monkeypatch):
    loop = _PassLoop()
    monkeypatch.setattr(mpc_module, "compiled_force_loop", lambda *a: loop)
    simulate, seen = _lag_plant(0.004, 0.97)
    monkeypatch.setattr(mpc_module, "simulate", simulate)
    lag = identify_force_lag(PARAMS, None, duration=0.6, amplitude=800.0, seed=3)
    # the demand: held over whole MPC steps (5 ticks) for 4..20 steps, within ±amplitude
    steps = seen["commands"][::5]
    assert steps.shape == (120, 4) and seen["dt"] == 1e-3 and seen["duration"] == 0.6
    np.testing.assert_array_equal(seen["commands"], np.repeat(steps, 5, axis=0))
    assert np.max(np.abs(steps)) <= 800.0 and np.max(np.abs(steps)) > 400.0
    change = np.flatnonzero(np.any(np.diff(steps, axis=0) != 0, axis=1)) + 1
    runs = np.diff(np.concatenate([[0], change, [len(steps)]]))
    assert np.all(runs[:-1] >= 4) and np.all(runs[:-1] <= 20) and runs[-1] <= 20
    assert np.all(np.diff(steps[change], axis=0) != 0)  # every corner drawn anew
    assert seen["plant"].kind == "eh" and loop.resets >= 1
    assert seen["road"].at(0.0).tolist() == [0.0] * 4 and seen["road"].at(0.6).tolist() \
        == [0.0] * 4
    # the exact lag sampled at 5 ms: a = e^{−T/τ}, b = g (1 − a): τ and g come back
    assert lag.time_constant == pytest.approx(0.004, rel=1e-9)
    assert lag.gain == pytest.approx(0.97, rel=1e-9)
    f = seen["forces"][::5][:120]
    assert lag.force_rms == pytest.approx(float(np.sqrt(np.mean(f ** 2))), rel=1e-12)
    assert lag.fit_rms_error <= 1e-9 * lag.force_rms
    # another seed draws another demand
    identify_force_lag(PARAMS, None, duration=0.6, amplitude=800.0, seed=4)
    assert not np.array_equal(seen["commands"][::5], steps)


def test_identification_fit_is_the_least_squares_one(monkeypatch):
    """With noise on the forces the fit is the 2×2 normal equations' (Cramer's rule here),
    and its residual RMS is reported."""
    monkeypatch.setattr(mpc_module, "compiled_force_loop", lambda *a: _PassLoop())
    simulate, seen = _lag_plant(0.003, 1.0, noise=20.0)
    monkeypatch.setattr(mpc_module, "simulate", simulate)
    lag = identify_force_lag(PARAMS, None, duration=0.5, amplitude=1000.0, seed=0)
    f, d = seen["forces"][::5][:100], seen["commands"][::5]
    u, v, y = f[:-1].ravel(), d[:-1].ravel(), f[1:].ravel()
    det = (u @ u) * (v @ v) - (u @ v) ** 2
    a = ((u @ y) * (v @ v) - (v @ y) * (u @ v)) / det
    b = ((u @ u) * (v @ y) - (u @ v) * (u @ y)) / det
    assert lag.time_constant == pytest.approx(-DT / math.log(a), rel=1e-9)
    assert lag.gain == pytest.approx(b / (1 - a), rel=1e-9)
    res = y - a * u - b * v
    assert lag.fit_rms_error == pytest.approx(float(np.sqrt(np.mean(res ** 2))), rel=1e-9)
    assert lag.fit_rms_error > 10.0


@pytest.mark.parametrize(("pole", "text"), [(-0.5, "-0.5"), (0.0, "0"), (1.01, "1.01")])
def test_identification_refuses_a_pole_outside_the_unit_interval(monkeypatch, pole, text):
    """Forces F_k = 100·pole^k at the MPC steps (F_0 = 100): the fit is a = pole, b = 0
    exactly, and a pole outside (0, 1) is refused by its message (a pole of exactly 1 is
    not reachable: the fit of a constant force lands within rounding of 1, either side)."""
    monkeypatch.setattr(mpc_module, "compiled_force_loop", lambda *a: _PassLoop())

    def forces(n):
        k = np.arange(n) // 5
        return 100.0 * np.power(pole, k)[:, None] * np.ones(4) if pole else \
            np.where(k[:, None] == 0, 100.0, 0.0) * np.ones(4)

    simulate, _ = _lag_plant(0.003, 1.0, forces=forces)
    monkeypatch.setattr(mpc_module, "simulate", simulate)
    with pytest.raises(ParameterError) as err:
        identify_force_lag(PARAMS, None, duration=0.2, seed=0)
    assert str(err.value) == (f"identify_force_lag: fitted pole a = {text}; a first-order "
                              "lag needs 0 < a < 1")
