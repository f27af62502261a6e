"""Contract of ehas.models.hydraulics beyond test_hydraulics.py: the parts a mutation run
found unchecked (docs/testing/mutation.md, "Models, fractional and fuzzy modules").

Every expectation is written from the equations of the module docstrings, not read back
from the functions under test.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from ehas.models.hydraulics import (
    IdealActuator,
    LoadPressureCylinder,
    TwoChamberCylinder,
    flow_gain,
    make_actuator,
    smooth_positive,
)
from ehas.models.params import load_preset

H = load_preset("seed").hydraulics


def numeric(fn, *args: np.ndarray) -> np.ndarray:
    """Evaluate an SX expression builder on numbers."""
    syms = [ca.SX.sym(f"a{i}", np.size(a)) for i, a in enumerate(args)]
    return np.array(ca.Function("f", syms, [fn(*syms)])(*args)).ravel()


def test_smooth_positive_of_unit_width_is_smooth() -> None:
    # ½(v + √(v² + 1)) at v = 0 is 1/2 exactly; only width 0 gives the hard max.
    got = numeric(lambda s: smooth_positive(s, 1.0), np.array([0.0, 3.0, -3.0]))
    np.testing.assert_allclose(got, [0.5, 0.5 * (3 + math.sqrt(10)), 0.5 * (math.sqrt(10) - 3)],
                               rtol=1e-15)


def test_ideal_actuator_without_limit_passes_the_command_and_has_no_state() -> None:
    ideal = IdealActuator()
    cmd = np.array([5e4, -7e4, 0.0, 1e-3])
    np.testing.assert_array_equal(numeric(lambda u: ideal.force(ca.SX(0, 1), u), cmd), cmd)
    rhs = ideal.rhs(ca.SX(0, 1), ca.SX.zeros(4), ca.SX.zeros(4), ca.SX.zeros(4))
    assert rhs.shape == (0, 1)
    flags = ideal.clip_active(ca.SX(0, 1))
    assert flags.shape == (4, 1) and np.all(np.array(ca.DM(flags)) == 0.0)
    assert isinstance(make_actuator("ideal", H), IdealActuator)


def test_load_pressure_clip_flag_is_strict() -> None:
    # Clipped only where the orifice drop P_s − sgn(x_v) U/A_p is negative: a drop of
    # exactly 0 Pa, or of 0.5 Pa, is not clipped (max(Δp, 0) leaves it unchanged).
    cyl = LoadPressureCylinder(H)
    ap, ps = H.piston_area, H.supply_pressure
    assert (ps * ap) / ap == ps                              # the zero drop is exact here
    force = np.array([ps * ap, -ps * ap, (ps - 0.5) * ap, (ps + 0.5) * ap])
    spool = np.array([1e-3, -1e-3, 1e-3, 1e-3])
    drops = ps - np.sign(spool) * force / ap
    assert drops[0] == 0.0 and drops[1] == 0.0 and 0.0 < drops[2] < 1.0 and drops[3] < 0.0
    flags = numeric(cyl.clip_active, np.concatenate([force, spool]))
    np.testing.assert_array_equal(flags, [0.0, 0.0, 0.0, 1.0])


def test_flow_spool_floors_the_drop_at_a_thousandth_of_the_supply() -> None:
    # Beyond the stall force the inverse uses Δp = 1e-3 P_s (docstring of flow_spool).
    cyl = LoadPressureCylinder(H)
    stall = H.piston_area * H.supply_pressure
    rate = np.array([0.1, -0.2, 0.3, 0.05])
    force = np.sign(rate) * 1.5 * stall
    got = numeric(cyl.flow_spool, rate, force)
    expected = H.alpha * H.piston_area * rate / (H.gamma * math.sqrt(1e-3 * H.supply_pressure))
    np.testing.assert_allclose(got, expected, rtol=1e-14)


def test_flow_gain_is_the_no_load_force_rate_per_ampere() -> None:
    # Second route: U̇ of eq. 8 at U = 0, ṡ = 0 and the spool at its steady k_v i is
    # γ A_p k_v i √(smooth P_s) = K_f i; the smooth clip adds ε²/(4 P_s) to P_s, a relative
    # 1.25e-7 on the root for ε = 1e4 Pa, P_s = 2e7 Pa: 1e-6 covers it.
    cyl = LoadPressureCylinder(H)
    i = 0.3
    a = np.concatenate([np.zeros(4), np.full(4, H.valve_gain * i)])
    u_dot = numeric(lambda a_: cyl.rhs(a_, ca.SX.zeros(4), ca.SX.zeros(4),
                                       ca.SX.zeros(4)), a)[:4]
    np.testing.assert_allclose(u_dot / i, flow_gain(H), rtol=1e-6)
    k_f = H.valve_gain * H.gamma * H.piston_area * math.sqrt(H.supply_pressure)
    assert flow_gain(H) == pytest.approx(k_f, rel=1e-15)


def test_two_chamber_margin_spool_and_clip_flag() -> None:
    cyl = TwoChamberCylinder(H)
    ps = H.supply_pressure
    p1 = np.array([0.3, 0.9, 0.5, 0.5]) * ps
    p2 = np.array([0.6, 0.4, 0.05, 0.9]) * ps
    spool = np.array([1e-3, -2e-3, 3e-3, -4e-3])
    a = np.concatenate([p1, p2, spool])
    # Smallest of the four chamber margins P, P_s − P (hand-computed per corner).
    expected = np.minimum(np.minimum(p1, ps - p1), np.minimum(p2, ps - p2))
    np.testing.assert_allclose(numeric(cyl.pressure_margin, a), expected, rtol=1e-15)
    # Each of P_1, P_s − P_1, P_2 and P_s − P_2 is the smallest at one corner.
    np.testing.assert_allclose(expected / ps, [0.3, 0.1, 0.05, 0.1], rtol=1e-12)
    np.testing.assert_array_equal(numeric(cyl.spool_position, a), spool)
    assert np.all(numeric(cyl.clip_active, a) == 0.0)        # every drop positive
    # Clipped corners: x_v ≥ 0 uses the drops P_s − P_1 and P_2, x_v < 0 uses P_1 and
    # P_s − P_2 (the class docstring).  A closed spool (x_v = 0) takes the x_v ≥ 0 branch.
    p1 = np.array([1.1, 0.5, -0.1, 0.5]) * ps
    p2 = np.array([0.5, -0.1, 0.5, 0.5]) * ps
    spool = np.array([0.0, 1e-3, -1e-3, -1e-3])
    flags = numeric(cyl.clip_active, np.concatenate([p1, p2, spool]))
    np.testing.assert_array_equal(flags, [1.0, 1.0, 1.0, 0.0])
    p2[3] = 1.2 * ps                                         # P_s − P_2 < 0 for x_v < 0
    flags = numeric(cyl.clip_active, np.concatenate([p1, p2, spool]))
    np.testing.assert_array_equal(flags, [1.0, 1.0, 1.0, 1.0])
    # Drops of exactly 0 Pa and of 0.5 Pa are not clipped (max(Δp, 0) leaves them).
    p1 = np.array([ps, ps - 0.5, 0.5 * ps, 0.5 * ps])
    p2 = np.array([0.5 * ps, 0.5 * ps, 0.0, 0.5])
    spool = np.full(4, 1e-3)
    assert ps - p1[0] == 0.0 and 0.0 < ps - p1[1] < 1.0
    flags = numeric(cyl.clip_active, np.concatenate([p1, p2, spool]))
    np.testing.assert_array_equal(flags, [0.0, 0.0, 0.0, 0.0])
