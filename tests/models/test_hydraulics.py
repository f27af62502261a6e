"""Tests of ehas.models.hydraulics: the load-pressure and two-chamber cylinders."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from ehas.errors import ParameterError
from ehas.models.hydraulics import (
    ACTUATOR_KINDS,
    IdealActuator,
    LoadPressureCylinder,
    TwoChamberCylinder,
    make_actuator,
    smooth_positive,
)
from ehas.models.params import load_preset
from ehas.models.plant import Plant
from ehas.solvers.integrate import rk4_step_function

SEED = load_preset("seed")
H = SEED.hydraulics


def numeric(fn, *args: np.ndarray) -> np.ndarray:
    """Evaluate an SX expression builder on numbers."""
    syms = [ca.SX.sym(f"a{i}", np.size(a)) for i, a in enumerate(args)]
    return np.array(ca.Function("f", syms, [fn(*syms)])(*args)).ravel()


def test_smooth_positive_limits() -> None:
    v = np.array([-1e6, -1e3, 0.0, 1e3, 1e6])
    exact = numeric(lambda s: smooth_positive(s, 0.0), v)
    np.testing.assert_array_equal(exact, np.maximum(v, 0.0))
    smooth = numeric(lambda s: smooth_positive(s, 1e4), v)
    # ½(v + √(v² + w²)): w/2 at zero, ≈ w²/(4|v|) far below, ≈ v + w²/(4v) far above.
    assert smooth[2] == pytest.approx(5e3, rel=1e-15)
    assert smooth[0] == pytest.approx(1e8 / 4e6, rel=1e-3)   # next term is O((w/v)²)
    assert smooth[4] == pytest.approx(1e6 + 25.0, rel=1e-9)
    assert np.all(smooth > 0) and np.all(np.diff(smooth) > 0)


def test_load_pressure_rhs_is_equation_8() -> None:
    cyl = LoadPressureCylinder(H)
    rng = np.random.default_rng(3)
    force = rng.uniform(-2e4, 2e4, 4)
    spool = rng.uniform(-5e-3, 5e-3, 4)
    rate = rng.uniform(-0.3, 0.3, 4)
    cmd = np.array([0.3, -0.7, 1.5, -4.0])                   # two beyond the ±1 limit
    a = np.concatenate([force, spool])
    got = numeric(lambda a_, s_, r_, c_: cyl.rhs(a_, s_, r_, c_), a, np.zeros(4), rate, cmd)
    drop = H.supply_pressure - np.sign(spool) * force / H.piston_area
    sq = np.sqrt(0.5 * (drop + np.sqrt(drop**2 + H.clip_smoothing**2)))
    u_dot = -H.beta * force - H.alpha * H.piston_area**2 * rate + H.gamma * H.piston_area \
        * spool * sq
    xv_dot = (-spool + H.valve_gain * np.clip(cmd, -1.0, 1.0)) / H.spool_time_constant
    # 1e-9 relative: entries up to ~1e7 N/s, differences only in summation order.
    np.testing.assert_allclose(got, np.concatenate([u_dot, xv_dot]), rtol=1e-9, atol=1e-6)
    margin = numeric(cyl.pressure_margin, a)
    np.testing.assert_allclose(margin, H.supply_pressure - np.abs(force) / H.piston_area,
                               rtol=1e-14)
    np.testing.assert_array_equal(numeric(lambda a_: cyl.force(a_, ca.SX.zeros(4)), a), force)


def test_clip_flag_is_the_sign_condition() -> None:
    cyl = LoadPressureCylinder(H)
    stall = H.piston_area * H.supply_pressure
    force = np.array([1.1 * stall, 1.1 * stall, -1.1 * stall, 0.5 * stall])
    spool = np.array([1e-3, -1e-3, -1e-3, 1e-3])
    flags = numeric(cyl.clip_active, np.concatenate([force, spool]))
    # Clipped where sgn(x_v) U > A_p P_s (docs/theory/equations.md §2): corners 1 and 3.
    np.testing.assert_array_equal(flags, [1.0, 0.0, 1.0, 0.0])


def test_flow_spool_holds_the_force_constant() -> None:
    # The inverse valve model: at the spool position of flow_spool the valve flow cancels
    # the piston displacement, so U̇ = −βU only.
    cyl = LoadPressureCylinder(H)
    rate = np.array([0.2, -0.1, 0.05, -0.3])
    force = np.array([3e3, -5e3, 1e3, 8e3])
    spool = numeric(cyl.flow_spool, rate, force)
    a = np.concatenate([force, spool])
    u_dot = numeric(lambda a_, r_: cyl.rhs(a_, ca.SX.zeros(4), r_, ca.SX.zeros(4)), a, rate)[:4]
    # The plant's smooth clip (w = 1e4 Pa) adds w²/(4ΔP) ≤ 1.8 Pa to drops ≥ 14 MPa, a
    # relative ≤ 6.5e-8 on the root, times the flow term αA_p²|ṡ| ≤ 2.3e7 N/s: ≤ 1.5 N/s.
    # (The inverse floors the drop instead; measured 0.55 N/s.)  Bound 3 N/s, versus a
    # flow term of 1e6..2e7 N/s that an error in the inverse would leave.
    np.testing.assert_allclose(u_dot, -H.beta * force, atol=3.0)
    assert np.all(np.sign(spool) == np.sign(rate))
    np.testing.assert_array_equal(numeric(cyl.spool_position, a), spool)


def two_chamber_params():
    # r = 1 and P_m = P_s/2: the symmetric cylinder whose P_1 + P_2 = P_s.
    return SEED.replace(hydraulics={"area_ratio": 1.0, "mean_pressure": H.supply_pressure / 2})


def test_two_chamber_rest_state_has_zero_force() -> None:
    for params in (SEED, two_chamber_params(), SEED.replace(hydraulics={"area_ratio": 3.0})):
        cyl = TwoChamberCylinder(params.hydraulics)
        rest = cyl.rest_state()
        r = params.hydraulics.area_ratio
        assert rest[4] == pytest.approx(r * rest[0], rel=1e-15)
        # U = A_1 P_1 − A_2 P_2 with A_2 = A_1 / r: zero up to rounding of ~1e4 N terms.
        force = numeric(lambda a, c=cyl: c.force(a, ca.SX.zeros(4)), rest)
        np.testing.assert_allclose(force, 0.0, atol=1e-9)
        # At rest on a flat road the whole plant is still (x_v = 0, no stroke rate).
        plant = Plant(params, "two-chamber")
        xdot = np.array(plant.dynamics()(plant.rest_state(), np.zeros(4), np.zeros(4)))
        # Leakage βU/α·A with U ~ 1e-9 N: the pressure rates are below 1e-6 Pa/s.
        np.testing.assert_allclose(xdot, 0.0, atol=1e-6)


def test_two_chamber_reduces_to_load_pressure_for_unit_ratio() -> None:
    params = two_chamber_params()
    lp, tc = Plant(params, "eh"), Plant(params, "two-chamber")
    h, n = 1e-4, 3000                                        # 0.3 s of valve activity
    t = np.arange(n) * h
    cmd = np.tile(0.05 * np.sin(2 * np.pi * 5 * t) + 0.02, (4, 1))
    cmd[1] *= -1.0                                           # both spool directions
    cmd[2] *= 0.5
    x_lp = np.array(rk4_step_function(lp, h).mapaccum("a", n)(
        lp.rest_state(), cmd, np.zeros((4, n)))).T
    x_tc = np.array(rk4_step_function(tc, h).mapaccum("b", n)(
        tc.rest_state(), cmd, np.zeros((4, n)))).T
    a1 = params.hydraulics.piston_area
    force_tc = a1 * (x_tc[:, 14:18] - x_tc[:, 18:22])
    force_lp = x_lp[:, 14:18]
    peak = np.max(np.abs(force_lp))
    assert peak > 1e3                                        # a real force trajectory
    # With P_1 + P_2 = P_s the two models are algebraically the same; only the smooth
    # clip differs, by O((w/ΔP)²) ~ 1e-6 relative at drops ≥ 10 MPa.  1e-5 of the peak.
    np.testing.assert_allclose(force_tc, force_lp, atol=1e-5 * peak)
    np.testing.assert_allclose(x_tc[:, :14], x_lp[:, :14], atol=1e-5 * np.max(np.abs(x_lp[:,
                               :14])))
    # P_1 + P_2 stays at P_s (the exchange flows balance): 1e-6 relative.
    np.testing.assert_allclose(x_tc[:, 14:18] + x_tc[:, 18:22], H.supply_pressure, rtol=1e-6)


def test_two_chamber_asymmetry_changes_the_response() -> None:
    # With the seed's r = 2 the same command gives a different force: the model mismatch
    # that the robust terms must absorb is real, not zero.
    base, asym = Plant(two_chamber_params(), "two-chamber"), Plant(SEED, "two-chamber")
    h, n = 1e-4, 1000
    cmd = np.full((4, n), 0.05)
    xs = [np.array(rk4_step_function(p, h).mapaccum("c", n)(p.rest_state(), cmd,
                                                            np.zeros((4, n)))).T
          for p in (base, asym)]
    a1 = H.piston_area
    f_sym = a1 * (xs[0][:, 14] - xs[0][:, 18])
    f_asym = a1 * xs[1][:, 14] - a1 / 2 * xs[1][:, 18]
    assert np.max(np.abs(f_asym - f_sym)) > 0.05 * np.max(np.abs(f_sym))


def test_ideal_actuator_and_factory() -> None:
    ideal = IdealActuator(force_limit=100.0)
    got = numeric(lambda u: ideal.force(ca.SX(0, 1), u), np.array([50.0, 150.0, -300.0, 0.0]))
    np.testing.assert_array_equal(got, [50.0, 100.0, -100.0, 0.0])
    assert ideal.rest_state().size == 0 and ideal.pressure_margin(ca.SX(0, 1)) is None
    assert ACTUATOR_KINDS == ("ideal", "eh", "two-chamber")
    assert isinstance(make_actuator("eh", H), LoadPressureCylinder)
    assert make_actuator("two-chamber", H).n_states == 12
    with pytest.raises(ParameterError, match=r"'servo'.*ideal"):
        make_actuator("servo", H)
    with pytest.raises(ParameterError, match="servo"):
        Plant(SEED, "servo")
