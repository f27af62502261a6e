"""Tests of the actuator faults (ehas.models.faults, ehas.models.hydraulics.ActuatorFaults).

Each fault is checked against the physics it stands for, written out here by hand: the
continuity equation of a closed valve, the exponential decay through an open bypass, the
orifice law at the new supply pressure, and a spool that does not move once stuck.
"""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest

from ehas.errors import ParameterError
from ehas.models.faults import CHANNEL_SCALE, N_ACTUATOR_CHANNELS, FaultedPlant
from ehas.models.hydraulics import BYPASS_DECAY_RATE, flow_gain
from ehas.models.params import load_preset
from ehas.models.plant import Plant

PARAMS = load_preset("alleyne-hedrick")
H = PARAMS.hydraulics
EH = Plant(PARAMS, "eh")
FAULTED = FaultedPlant(EH)
F_BASE = EH.dynamics()
F_FAULT = FAULTED.dynamics()
SIG = FAULTED.signal_function()


def _q(road: np.ndarray, *, stuck=(0, 0, 0, 0), closed=(0, 0, 0, 0), bypass=(0, 0, 0, 0),
       scale=(1, 1, 1, 1)) -> np.ndarray:
    gates = np.concatenate([stuck, closed, bypass, scale]).astype(float)
    return np.concatenate([road, CHANNEL_SCALE * gates])


def _random_state(rng: np.random.Generator) -> np.ndarray:
    x = np.concatenate([rng.uniform(-0.02, 0.02, 7), rng.uniform(-0.3, 0.3, 7),
                        rng.uniform(-2e3, 2e3, 4), rng.uniform(-3e-3, 3e-3, 4)])
    return x


def _stroke_rate(x: np.ndarray) -> np.ndarray:
    """ż_i − ż_ui from the state (the car's eq. (4) kinematics, small angles)."""
    a, b = PARAMS.vehicle.front_distance, PARAMS.vehicle.rear_distance
    w = PARAMS.vehicle.track_width / 2
    zd, thd, phd = x[7], x[8], x[9]
    body = np.array([zd - a * thd + w * phd, zd - a * thd - w * phd,
                     zd + b * thd + w * phd, zd + b * thd - w * phd])
    return body - x[10:14]


def _stroke(x: np.ndarray) -> float:
    """z_1 − z_u1 from the state (front left, small angles)."""
    a, w = PARAMS.vehicle.front_distance, PARAMS.vehicle.track_width / 2
    return float(x[0] - a * x[1] + w * x[2] - x[3])


def test_no_fault_is_the_fault_free_plant() -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        x, u, q = _random_state(rng), rng.uniform(-1, 1, 4), rng.uniform(-0.03, 0.03, 4)
        # 1e-12 relative: the same terms, one of them multiplied by (1 - 0)
        np.testing.assert_allclose(np.array(F_FAULT(x, u, _q(q))).ravel(),
                                   np.array(F_BASE(x, u, q)).ravel(), rtol=1e-12, atol=1e-9)
    assert FAULTED.n_road == 4 + N_ACTUATOR_CHANNELS


def test_kinematics_of_the_stroke_rate_match_the_model() -> None:
    # the hand-written stroke rate used below is the model's own (sign and lever arms)
    x = _random_state(np.random.default_rng(1))
    xs = ca.SX.sym("x", 14)
    model = ca.Function("s", [xs], [EH.car.deflection_rates(xs)])
    np.testing.assert_allclose(np.array(model(x[:14])).ravel(), _stroke_rate(x), rtol=1e-12)


def test_closed_valve_leaves_only_the_piston_in_the_continuity_equation() -> None:
    rng = np.random.default_rng(2)
    x, u, q = _random_state(rng), np.array([0.8, -0.5, 0.3, 1.0]), np.zeros(4)
    xdot = np.array(F_FAULT(x, u, _q(q, closed=(1, 0, 0, 0)))).ravel()
    nominal = np.array(F_BASE(x, u, q)).ravel()
    # continuity: U̇ = A_p · (4 β_e / V_t) (Q_valve − A_p ṡ − C_tl P_L) with Q_valve = 0
    expected = -H.beta * x[14] - H.alpha * H.piston_area ** 2 * _stroke_rate(x)[0]
    assert xdot[14] == pytest.approx(expected, rel=1e-12)
    np.testing.assert_allclose(xdot[15:], nominal[15:], rtol=1e-12)   # the others unchanged
    assert xdot[14] != pytest.approx(nominal[14], rel=1e-3)           # the valve did flow


def test_supply_drop_follows_the_orifice_law_at_the_new_pressure() -> None:
    ratio = 0.6
    x = np.zeros(22)
    x[18:22] = 2e-3                       # spools open, no load, no motion
    xdot = np.array(F_FAULT(x, np.full(4, 0.2), _q(np.zeros(4), scale=(ratio,) * 4))).ravel()
    nominal = np.array(F_BASE(x, np.full(4, 0.2), np.zeros(4))).ravel()
    # no load: U̇ = γ A_p x_v √(r P_s) (smooth clip ε = 1e4 Pa is 1e-3 of r P_s)
    by_hand = H.gamma * H.piston_area * 2e-3 * np.sqrt(ratio * H.supply_pressure)
    np.testing.assert_allclose(xdot[14:18], by_hand, rtol=1e-6)
    np.testing.assert_allclose(xdot[14:18] / nominal[14:18], np.sqrt(ratio), rtol=1e-6)
    # the no-load flow gain of the valve at the new supply (an independent formula)
    low = dataclasses.replace(H, supply_pressure=ratio * H.supply_pressure)
    spool_per_command = H.valve_gain
    np.testing.assert_allclose(xdot[14:18], flow_gain(low) * 2e-3 / spool_per_command,
                               rtol=1e-6)
    # the recorded pressure margin is taken against the new supply
    x[14:18] = [300.0, -300.0, 0.0, 100.0]
    margin = np.array(SIG(x, np.zeros(4), _q(np.zeros(4), scale=(ratio,) * 4))[4]).ravel()
    np.testing.assert_allclose(margin, ratio * H.supply_pressure - np.abs(x[14:18])
                               / H.piston_area, rtol=1e-12)


def _rk4(f: ca.Function, x: np.ndarray, u: np.ndarray, q: np.ndarray, h: float,
         n: int) -> np.ndarray:
    out = [x]
    for _ in range(n):
        k1 = np.array(f(x, u, q)).ravel()
        k2 = np.array(f(x + h / 2 * k1, u, q)).ravel()
        k3 = np.array(f(x + h / 2 * k2, u, q)).ravel()
        k4 = np.array(f(x + h * k3, u, q)).ravel()
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out.append(x)
    return np.array(out)


def test_bypass_collapses_the_force() -> None:
    x = EH.rest_state()
    x[14] = 2000.0                         # front-left force, spool closed, car at rest
    q = _q(np.zeros(4), bypass=(1, 0, 0, 0))
    xdot = np.array(F_FAULT(x, np.zeros(4), q)).ravel()
    # chambers connected through the bypass: U̇ = −(β + α C_b) U at rest
    assert xdot[14] == pytest.approx(-(H.beta + BYPASS_DECAY_RATE) * 2000.0, rel=1e-12)
    traj = _rk4(F_FAULT, x, np.zeros(4), q, 1e-4, 10)
    force = traj[:, 14]
    # after 1 ms the force is below 1 % of its start (exp(−10) = 4.5e-5; RK4 at λh = 1
    # damps by 0.375 per step); what is left is the residual damping −(α A_p²/(β + α C_b)) ṡ
    # of the piston, which the unbalanced body has started to move
    assert abs(force[-1]) < 0.01 * 2000.0
    # the first steps are the bare decay (RK4 factor 1 − λh + (λh)²/2 − (λh)³/6 + (λh)⁴/24)
    np.testing.assert_allclose(force[1:3] / force[:2], 0.375, rtol=0.01)
    damping = H.alpha * H.piston_area ** 2 / (H.beta + BYPASS_DECAY_RATE)
    assert force[-1] == pytest.approx(-damping * _stroke_rate(traj[-1])[0], rel=0.05)
    # the same corner without the bypass keeps its force but for the piston's own motion
    # (the trapped oil's stiffness α A_p²; leakage β = 1/s is 0.1 % over 1 ms)
    kept = _rk4(F_BASE, x, np.zeros(4), np.zeros(4), 1e-4, 10)
    moved = _stroke(kept[-1]) - _stroke(kept[0])
    assert kept[-1, 14] == pytest.approx(2000.0 - H.alpha * H.piston_area ** 2 * moved,
                                         rel=2e-3)
    assert abs(kept[-1, 14]) > 0.5 * 2000.0


def test_two_chamber_bypass_equalises_the_chambers() -> None:
    plant = Plant(PARAMS, "two-chamber")
    faulted = FaultedPlant(plant)
    x = plant.rest_state()
    x[14], x[18] = 6e6, 3e6                # P1_1, P2_1: 3 MPa across the piston
    xdot = np.array(faulted.dynamics()(x, np.zeros(4), _q(np.zeros(4),
                                                            bypass=(1, 0, 0, 0)))).ravel()
    leak = (H.beta / H.alpha) * (plant.actuator.head_area * 6e6
                                 - plant.actuator.rod_area * 3e6) / plant.actuator.head_area
    # d(P1 − P2)/dt = −α C_b (P1 − P2) − α · leak, with α C_b = BYPASS_DECAY_RATE
    assert xdot[14] - xdot[18] == pytest.approx(-BYPASS_DECAY_RATE * 3e6 - H.alpha * leak,
                                                rel=1e-9)


def test_stuck_spool_holds_its_position() -> None:
    x = _random_state(np.random.default_rng(4))
    q = _q(np.zeros(4), stuck=(0, 1, 0, 0))
    xdot = np.array(F_FAULT(x, np.ones(4), q)).ravel()
    assert xdot[19] == 0.0
    assert xdot[18] != 0.0 and xdot[20] != 0.0


def test_faulted_plant_refuses_what_is_not_a_plant() -> None:
    with pytest.raises(ParameterError, match="FaultedPlant"):
        FaultedPlant("eh")  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="n_passthrough"):
        FaultedPlant(EH, n_passthrough=-1)
