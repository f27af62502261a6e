"""Contract of ehas.design.fullcar.force_loop against independent expectations.

The valve servo's command is written out in NumPy from the module docstring's formula
(inverse valve model, its stroke-rate derivative taken by hand, the stroke acceleration of
the linear small-angle car, the spool feedback, the clamp); the PI feedback's four
anti-windup branches by hand; the cascades of :func:`for_plant` against those pieces
composed by hand; the blocks' ports, names, periods and initial states; every refusal word
for word.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from ehas.design.fullcar.baselines import LQR, Passive, Skyhook
from ehas.design.fullcar.force_fopid import default_force_fopid
from ehas.design.fullcar.force_loop import (
    BODY_STATE,
    FORCE,
    ROAD,
    PIForceLoop,
    PIForceLoopSettings,
    ValveServo,
    body_state_block,
    feedback_block,
    for_plant,
    force_block,
    force_law_block,
    force_law_function,
    force_loop_block,
)
from ehas.errors import ParameterError
from ehas.models.params import load_preset
from ehas.models.plant import Plant
from ehas.models.vehicle import BODY_STATE_NAMES, BODY_STATE_UNITS, FullCar
from ehas.solvers.block import static_block

SEED = load_preset("seed")
H = SEED.hydraulics
EH = Plant(SEED, "eh")
IDEAL = Plant(SEED, "ideal")
K_F = H.valve_gain * H.gamma * H.piston_area * math.sqrt(H.supply_pressure)
"""Flow gain k_v γ A_p √P_s [N/(s·A)], typed out (≈ 9.20e7 for the seed)."""


def corner_matrix() -> np.ndarray:
    """ż_c = T [ż, θ̇, φ̇] (small angles), typed out from the seed's geometry."""
    v = SEED.vehicle
    a, b, h = v.front_distance, v.rear_distance, v.track_width / 2
    return np.array([[1, -a, h], [1, -a, -h], [1, b, h], [1, b, -h]], float)


LIN = FullCar(SEED.vehicle).linear()


def flow_by_hand(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stroke rates, the inverse valve model x_flow = α A_p ṡ / (γ √drop) and ∂x_flow/∂ṡ."""
    xb, force = x[:14], x[14:18]
    rate = corner_matrix() @ xb[7:10] - xb[10:14]
    drop = np.maximum(H.supply_pressure - np.sign(rate) * force / H.piston_area,
                      1e-3 * H.supply_pressure)
    per_rate = H.alpha * H.piston_area / (H.gamma * np.sqrt(drop))
    # the drop depends on ṡ only through sgn(ṡ), whose derivative is 0
    return rate, per_rate * rate, per_rate


def servo_by_hand(x: np.ndarray, q: np.ndarray, fb: np.ndarray, *, lead: bool = True,
                  spool_gain: float = 1000.0) -> tuple[np.ndarray, np.ndarray]:
    """The valve command (clamped) and the raw command, in NumPy."""
    xb, force, spool = x[:14], x[14:18], x[18:22]
    _, x_flow, d_flow = flow_by_hand(x)
    demand = x_flow + H.valve_gain * fb
    acc = LIN.A @ xb + LIN.B @ force + LIN.E @ q     # the small-angle car is linear
    rate_dot = corner_matrix() @ acc[7:10] - acc[10:14]
    ahead = H.spool_time_constant * d_flow * rate_dot if lead else np.zeros(4)
    servo = H.spool_time_constant * spool_gain * (demand - spool)
    raw = (demand + ahead + servo) / H.valve_gain
    return np.clip(raw, -H.command_limit, H.command_limit), raw


def eh_state(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A plant state and road with the spools at their flow demand (commands mostly inside
    the limit) and corner 4 stalled: stroke rate 4 mm/s against a force 1.2 A_p P_s, so
    that its pressure drop sits at the floor 1e-3 P_s."""
    rng = np.random.default_rng(seed)
    x = np.zeros(22)
    x[:7] = 0.002 * rng.normal(size=7)
    x[7:14] = 0.05 * rng.normal(size=7)
    x[13] = (corner_matrix() @ x[7:10])[3] - 4e-3
    x[14:18] = 300.0 * rng.normal(size=4)
    x[17] = 1.2 * H.piston_area * H.supply_pressure
    x[18:22] = flow_by_hand(x)[1]
    return x, 0.002 * rng.normal(size=4)


def servo_function(servo: ValveServo, plant: Plant = EH) -> ca.Function:
    x, q, fb = ca.SX.sym("x", plant.n_states), ca.SX.sym("q", 4), ca.SX.sym("fb", 4)
    return ca.Function("servo", [x, q, fb], [servo.command(plant, x, q, fb)])


def pi_by_hand(loop: PIForceLoop, s: np.ndarray, e: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    limit = H.command_limit
    raw = loop.kp * e + s
    cmd = np.clip(raw, -limit, limit)
    winding = ((raw > limit) & (e > 0)) | ((raw < -limit) & (e < 0))
    return np.where(winding, s, s + loop.ki * loop.settings.dt * e), cmd


# ---------------------------------------------------------------------------------------
# the valve servo
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize(("lead", "gain"), [(True, 1000.0), (False, 1000.0), (True, 0.0),
                                            (True, 250.0)])
def test_valve_command_is_the_docstring_formula(lead: bool, gain: float) -> None:
    fun = servo_function(ValveServo(lead=lead, spool_gain=gain))
    for seed in range(3):
        x, q = eh_state(seed)
        fb = np.array([2e-3, -1e-3, 5e-4, 0.0])
        want, raw = servo_by_hand(x, q, fb, lead=lead, spool_gain=gain)
        assert np.any(np.abs(raw) < H.command_limit)      # the formula, not only the clamp
        # 1e-9 relative: the same formula evaluated by CasADi and NumPy (rounding only)
        np.testing.assert_allclose(np.array(fun(x, q, fb)).ravel(), want, rtol=1e-9,
                                   atol=1e-12)


def test_valve_command_clamps_at_the_command_limit_both_ways() -> None:
    fun = servo_function(ValveServo())
    x, q = eh_state(4)
    fb = np.array([50.0, -50.0, 0.0, 0.0])              # ± 50 A of feedback: far beyond
    want, raw = servo_by_hand(x, q, fb)
    assert raw[0] > H.command_limit and raw[1] < -H.command_limit
    got = np.array(fun(x, q, fb)).ravel()
    assert got[0] == H.command_limit and got[1] == -H.command_limit
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)


def test_the_lead_and_the_spool_feedback_each_change_the_command() -> None:
    x, q = eh_state(1)
    fb = np.array([0.01, 0.01, -0.01, 0.0])
    base = np.array(servo_function(ValveServo())(x, q, fb)).ravel()
    for other in (ValveServo(lead=False), ValveServo(spool_gain=0.0)):
        assert np.max(np.abs(np.array(servo_function(other)(x, q, fb)).ravel() - base)) > 1e-3


def test_servo_settings_defaults_and_refusal_word_for_word() -> None:
    assert ValveServo().lead is True and ValveServo().spool_gain == 1000.0
    assert ValveServo(spool_gain=0.0).spool_gain == 0.0
    with pytest.raises(ParameterError) as err:
        ValveServo(spool_gain=-1.0)
    assert str(err.value) == "ValveServo.spool_gain = -1.0 1/s: allowed a finite number >= 0 1/s"


# ---------------------------------------------------------------------------------------
# the PI feedback
# ---------------------------------------------------------------------------------------
def test_pi_gains_are_the_crossover_over_the_flow_gain_and_the_integral_corner() -> None:
    loop = PIForceLoop(H, PIForceLoopSettings(crossover=40.0, integral_ratio=0.5, dt=2e-3))
    assert loop.kp == pytest.approx(40.0 / K_F, rel=1e-14)
    assert loop.ki == pytest.approx(40.0 / K_F * 40.0 * 0.5, rel=1e-14)
    assert loop.hydraulics is H and loop.settings.dt == 2e-3
    default = PIForceLoop(H)
    assert default.settings == PIForceLoopSettings()
    assert default.kp == pytest.approx(60.0 / K_F, rel=1e-14)
    assert default.ki == pytest.approx(60.0 / K_F * 60.0 * 0.2, rel=1e-14)
    assert PIForceLoopSettings().dt == 1e-3
    np.testing.assert_array_equal(default.initial_state(), np.zeros(4))
    assert PIForceLoop.name == "pi"


def test_pi_step_takes_each_anti_windup_branch_by_hand() -> None:
    loop = PIForceLoop(H, PIForceLoopSettings(dt=2e-3))
    step = loop.casadi_step()
    assert step.name() == "pi_force_loop"
    assert step.name_in() == ["state", "force_error"]
    assert step.name_out() == ["state_next", "command"]
    big = 2.0 / loop.kp                                   # an error worth 2 A
    cases = [  # (integral, error) per channel
        (np.array([0.1, 0.0, 0.8, 0.0]), np.array([1e5, big, -1e5, -big])),
        (np.array([0.0, -0.9, 0.5, 0.0]), np.array([-big, 1e5, -0.4 / loop.kp, 0.0])),
        (np.array([3.0, -3.0, 0.0, 0.0]), np.array([-1e4, 1e4, 1e3, -1e3])),
        # errors of ±0.5 N and 0 beyond the limit: a sub-newton error is still an error
        (np.array([2.0, -2.0, 2.0, -2.0]), np.array([0.5, -0.5, -0.5, 0.5])),
        (np.array([2.0, -2.0, 0.0, 0.0]), np.array([0.0, 0.0, 0.0, 0.0])),
    ]
    for s, e in cases:
        s_next, cmd = step(s, e)
        want_s, want_cmd = pi_by_hand(loop, s, e)
        np.testing.assert_allclose(np.array(s_next).ravel(), want_s, rtol=1e-14, atol=1e-15)
        np.testing.assert_allclose(np.array(cmd).ravel(), want_cmd, rtol=1e-14, atol=1e-15)
    # the first case holds channels 2 and 4 (winding) and integrates 1 and 3
    s_next, _ = step(*cases[0])
    assert np.array(s_next).ravel()[1] == 0.0 and np.array(s_next).ravel()[3] == 0.0
    # exactly at the limit with a positive error the integral still runs (strict >)
    e = np.full(4, 1e5)
    s = 1.0 - loop.kp * e
    assert np.all(loop.kp * e + s == 1.0)
    s_next, cmd = step(s, e)
    np.testing.assert_allclose(np.array(s_next).ravel(), s + loop.ki * 2e-3 * e, rtol=1e-14)
    s_next, _ = step(-s, -e)
    np.testing.assert_allclose(np.array(s_next).ravel(), -s - loop.ki * 2e-3 * e, rtol=1e-14)


@pytest.mark.parametrize(("field", "value", "text"), [
    ("crossover", 0.0, "PIForceLoopSettings.crossover = 0.0: allowed a finite number > 0"),
    ("dt", -1e-3, "PIForceLoopSettings.dt = -0.001: allowed a finite number > 0"),
    ("integral_ratio", 1.0, "PIForceLoopSettings.integral_ratio must be in [0, 1), got 1.0"),
    ("integral_ratio", -0.1,
     "PIForceLoopSettings.integral_ratio must be in [0, 1), got -0.1"),
])
def test_pi_settings_refusals_word_for_word(field: str, value: float, text: str) -> None:
    with pytest.raises(ParameterError) as err:
        PIForceLoopSettings(**{field: value})
    assert str(err.value) == text


def test_pi_settings_accept_their_boundaries() -> None:
    assert PIForceLoopSettings(integral_ratio=0.0).integral_ratio == 0.0
    assert PIForceLoopSettings(integral_ratio=0.999).integral_ratio == 0.999


# ---------------------------------------------------------------------------------------
# the blocks
# ---------------------------------------------------------------------------------------
class Counter:
    """A force law with a state of two: c_next = c + [1, 2], force = c₁ · (road)."""

    name = "count-er 2"
    sample_time = 5e-3

    def initial_law_state(self) -> np.ndarray:
        return np.array([0.5, -1.0])

    def force_law(self) -> ca.Function:
        return force_law_function("force_counter", 2, lambda c, xb, q: (
            c + ca.DM([1.0, 2.0]), c[0] * q + xb[7]))


def test_force_law_function_has_the_protocol_signature() -> None:
    fun = Counter().force_law()
    assert fun.name() == "force_counter"
    assert fun.name_in() == ["law_state", "body_state", "road"]
    assert fun.name_out() == ["law_state_next", "force"]
    assert (fun.size1_in(0), fun.size1_in(1), fun.size1_in(2)) == (2, 14, 4)
    xb = np.arange(14.0)
    c_next, force = fun([0.5, -1.0], xb, [1.0, 2.0, 3.0, 4.0])
    np.testing.assert_array_equal(np.array(c_next).ravel(), [1.5, 1.0])
    np.testing.assert_array_equal(np.array(force).ravel(), [7.5, 8.0, 8.5, 9.0])


def test_force_block_carries_the_laws_state_period_and_name() -> None:
    block = force_block(Counter())
    assert block.name == "count-er 2" and block.sample_time == 5e-3
    np.testing.assert_array_equal(block.initial_state(), [0.5, -1.0])
    assert block.inputs == (BODY_STATE, ROAD) and block.outputs == (FORCE,)
    x_next, force = block.step(block.initial_state(), np.zeros(14), np.ones(4))
    np.testing.assert_array_equal(x_next, [1.5, 1.0])
    np.testing.assert_array_equal(force, [0.5] * 4)


def test_force_law_block_names_its_function_and_passes_x0_and_options() -> None:
    block = force_law_block("my-law 2", 1, lambda c, xb, q: (c + 1, ca.repmat(c, 4, 1)),
                            2e-3, x0=np.array([3.0]))
    assert block.name == "my-law 2" and block.sample_time == 2e-3
    assert block.step_function().name() == "force_my_law_2"
    assert block.inputs == (BODY_STATE, ROAD) and block.outputs == (FORCE,)
    np.testing.assert_array_equal(block.initial_state(), [3.0])
    x_next, force = block.step([3.0], np.zeros(14), np.zeros(4))
    assert x_next.tolist() == [4.0] and force.tolist() == [3.0] * 4
    plain = force_law_block("plain", 1, lambda c, xb, q: (c, ca.repmat(c, 4, 1)), 1e-3)
    np.testing.assert_array_equal(plain.initial_state(), [0.0])
    with pytest.raises(RuntimeError, match="not_an_option"):
        force_law_block("opts", 0, lambda c, xb, q: (c, xb[:4]), 1e-3,
                        options={"not_an_option": 1})


def test_body_state_block_selects_the_first_fourteen_states() -> None:
    block = body_state_block(EH)
    assert block.name == "body_state_of_plant"
    assert block.input_names == ("plant_state",) and block.outputs == (BODY_STATE,)
    assert BODY_STATE.labels == BODY_STATE_NAMES and BODY_STATE.units == BODY_STATE_UNITS
    x = np.arange(22.0)
    _, xb = block.step(np.zeros(0), x)
    np.testing.assert_array_equal(xb, np.arange(14.0))


class Accumulate:
    """A feedback with a non-zero start: s_next = s + e, command = 1e-7 e + 1e-3 s."""

    name = "acc"

    def initial_state(self) -> np.ndarray:
        return np.array([1.0, 2.0, 3.0, 4.0])

    def casadi_step(self) -> ca.Function:
        s, e = ca.SX.sym("s", 4), ca.SX.sym("e", 4)
        return ca.Function("acc", [s, e], [s + e, 1e-7 * e + 1e-3 * s])


def test_feedback_block_ports_units_and_start() -> None:
    block = feedback_block(Accumulate(), 3e-3)
    assert block.name == "acc" and block.sample_time == 3e-3
    assert block.inputs[0].name == "force_error" and block.inputs[0].unit == "N"
    assert block.inputs[0].size == 4
    assert block.outputs[0].name == "feedback" and block.outputs[0].unit == "A"
    assert block.outputs[0].size == 4
    assert feedback_block(Accumulate(), 3e-3, "N").outputs[0].unit == "N"
    # the block takes the feedback's name, not its step function's ("pi_force_loop")
    assert feedback_block(PIForceLoop(H), 1e-3).name == "pi"
    np.testing.assert_array_equal(block.initial_state(), [1.0, 2.0, 3.0, 4.0])


def test_force_loop_is_error_then_feedback_then_servo_by_hand() -> None:
    loop = force_loop_block(EH, Accumulate(), 3e-3)
    assert loop.name == "force_loop" and loop.sample_time == 3e-3
    assert loop.input_names == ("force", "plant_state", "road")
    assert loop.output_names == ("command",) and loop.outputs[0].unit == "A"
    np.testing.assert_array_equal(loop.initial_state(), [1.0, 2.0, 3.0, 4.0])
    x, q = eh_state(2)
    s = np.array([1.0, 2.0, 3.0, 4.0])
    desired = x[14:18] + np.array([2e4, -3e4, 1e4, 0.0])
    s_next, cmd = loop.step(s, desired, x, q)
    error = desired - x[14:18]
    np.testing.assert_allclose(s_next, s + error, rtol=1e-14)
    want, _ = servo_by_hand(x, q, 1e-7 * error + 1e-3 * s)
    np.testing.assert_allclose(cmd, want, rtol=1e-9, atol=1e-12)
    lagless = force_loop_block(EH, Accumulate(), 3e-3, ValveServo(lead=False))
    _, cmd = lagless.step(s, desired, x, q)
    np.testing.assert_allclose(cmd, servo_by_hand(x, q, 1e-7 * error + 1e-3 * s,
                                                  lead=False)[0], rtol=1e-9, atol=1e-12)


def test_force_loop_refuses_ideal_actuators_word_for_word() -> None:
    with pytest.raises(ParameterError) as err:
        force_loop_block(IDEAL, Accumulate(), 1e-3)
    assert str(err.value) == ("force_loop_block: plant has ideal actuators; allowed: an EH "
                              "plant ('eh' or 'two-chamber')")


class Named(Accumulate):
    def __init__(self, name: str) -> None:
        self.name = name


@pytest.mark.parametrize("taken", ["force_error", "valve_servo"])
def test_force_loop_pieces_have_fixed_names_a_feedback_cannot_take(taken: str) -> None:
    with pytest.raises(ParameterError) as err:
        force_loop_block(EH, Named(taken), 1e-3)
    assert str(err.value) == (f"connect: block names ['{taken}'] repeat; allowed: distinct "
                              "names")
    assert force_loop_block(EH, Named("fb"), 1e-3).n_states == 4


# ---------------------------------------------------------------------------------------
# for_plant
# ---------------------------------------------------------------------------------------
def test_for_plant_on_ideal_actuators_commands_the_force() -> None:
    lqr = LQR(SEED, sample_time=2e-3)
    ctrl = for_plant(lqr, IDEAL)
    assert ctrl.name == "lqr@ideal" and ctrl.sample_time == 2e-3
    assert ctrl.input_names == ("plant_state", "road") and ctrl.output_names == ("command",)
    assert ctrl.outputs[0].unit == "N" and ctrl.n_states == 0
    x = np.random.default_rng(6).normal(size=14)
    _, cmd = ctrl.step(np.zeros(0), x, np.zeros(4))
    np.testing.assert_allclose(cmd, -lqr.gain @ x, rtol=1e-12, atol=1e-9)
    counted = for_plant(force_block(Counter()), IDEAL)          # a block, with a state
    assert counted.name == "count-er 2@ideal"
    x_next, cmd = counted.step(counted.initial_state(), x, np.ones(4))
    np.testing.assert_array_equal(x_next, [1.5, 1.0])
    np.testing.assert_allclose(cmd, 0.5 + x[7], rtol=1e-15)


def test_for_plant_pieces_have_fixed_names_a_law_cannot_take() -> None:
    law = force_law_block("force_command", 0, lambda c, xb, q: (c, q), 1e-3)
    with pytest.raises(ParameterError) as err:
        for_plant(law, IDEAL)
    assert str(err.value) == ("connect: block names ['force_command'] repeat; allowed: "
                              "distinct names")
    assert for_plant(law, EH, PIForceLoop(H)).name == "force_command"


def test_for_plant_refuses_a_law_without_sample_time_word_for_word() -> None:
    timeless = static_block("timeless", [BODY_STATE, ROAD], [FORCE], lambda xb, q: q)
    for plant in (IDEAL, EH):
        with pytest.raises(ParameterError) as err:
            for_plant(timeless, plant)
        assert str(err.value) == "for_plant: force law 'timeless' has no sample time"


def test_for_plant_on_eh_actuators_is_law_then_force_loop_by_hand() -> None:
    sky = Skyhook(SEED, gain=3000.0)
    pi = PIForceLoop(H)
    ctrl = for_plant(sky, EH, pi)
    assert ctrl.name == "skyhook" and ctrl.sample_time == 1e-3
    assert ctrl.input_names == ("plant_state", "road") and ctrl.output_names == ("command",)
    assert ctrl.n_states == 4
    x, q = eh_state(3)
    s = np.array([0.01, -0.02, 0.0, 0.03])
    s_next, cmd = ctrl.step(s, x, q)
    error = -3000.0 * corner_matrix() @ x[7:10] - x[14:18]
    want_s, fb = pi_by_hand(pi, s, error)
    np.testing.assert_allclose(s_next, want_s, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(cmd, servo_by_hand(x, q, fb)[0], rtol=1e-9, atol=1e-12)
    slow = for_plant(sky, EH, pi, ValveServo(spool_gain=0.0))
    _, cmd = slow.step(s, x, q)
    np.testing.assert_allclose(cmd, servo_by_hand(x, q, fb, spool_gain=0.0)[0], rtol=1e-9,
                               atol=1e-12)


def test_for_plant_default_inner_loop_is_the_tuned_fopid_at_the_laws_period() -> None:
    law = Passive().block()
    law_slow = force_law_block("slow-passive", 0, lambda c, xb, q: (c, ca.SX.zeros(4)), 4e-3)
    x, q = eh_state(5)
    for outer in (law, law_slow):
        dt = outer.sample_time
        fopid = default_force_fopid(SEED, dt=dt)
        ctrl = for_plant(outer, EH)
        by_name = for_plant(outer, EH, fopid)
        np.testing.assert_array_equal(ctrl.initial_state(), fopid.initial_state())
        s = ctrl.initial_state() + 0.01
        a, b = ctrl.step(s, x, q), by_name.step(s, x, q)
        for got, want in zip(a, b, strict=True):
            np.testing.assert_array_equal(got, want)
    other = default_force_fopid(SEED, dt=1e-3).casadi_step()
    s = for_plant(law_slow, EH).initial_state() + 0.01
    fb_fast = np.array(other(s, -x[14:18])[1]).ravel()
    fb_slow = np.array(default_force_fopid(SEED, dt=4e-3).casadi_step()(s, -x[14:18])[1])
    assert not np.allclose(fb_fast, fb_slow.ravel())       # the period does matter
