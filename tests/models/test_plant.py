"""Tests of ehas.models.plant: the car with its actuators (stiff strut, modes, clip, statics)."""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest
import scipy.linalg as sla

from ehas.design.fullcar.baselines import Skyhook
from ehas.design.fullcar.force_loop import for_plant
from ehas.errors import ParameterError
from ehas.models.params import load_preset
from ehas.models.plant import SIGNAL_NAMES, Plant
from ehas.models.road import bump_road
from ehas.models.vehicle import FullCar
from ehas.solvers.block import Block, Signal, static_block
from ehas.solvers.integrate import SimulationSettings, rk4_step_function, simulate

SEED = load_preset("seed")
V, H = SEED.vehicle, SEED.hydraulics
A_, B_, L_ = 1.4, 1.7, 1.5
T = np.array([[1, -A_, L_ / 2], [1, -A_, -L_ / 2], [1, B_, L_ / 2], [1, B_, -L_ / 2]])


def constant_command(command: np.ndarray, n_states: int, name: str = "constant") -> Block:
    """A block holding the valve commands constant (compiled into the loop)."""
    cmd = ca.DM(np.asarray(command, float))
    return static_block(name, [Signal("plant_state", n_states, "-"), Signal("road", 4, "m")],
                        [Signal("command", 4, "A")], lambda x, q: cmd)


def test_sizes_and_names() -> None:
    for kind, n in (("ideal", 14), ("eh", 22), ("two-chamber", 26)):
        plant = Plant(SEED, kind)
        assert plant.n_states == n == len(plant.state_names)
        assert plant.name == f"full-car/{kind}"
        assert plant.rest_state().shape == (n,)
    assert Plant(SEED, "eh").state_names[14:] == ("U_1", "U_2", "U_3", "U_4",
                                                  "x_v1", "x_v2", "x_v3", "x_v4")
    sig = Plant(SEED, "eh").signal_function()
    assert sig.n_out() == len(SIGNAL_NAMES)


def test_ideal_plant_is_the_full_car() -> None:
    rng = np.random.default_rng(5)
    x, u, q = rng.normal(size=14) * 0.01, rng.normal(size=4) * 500, rng.normal(size=4) * 0.01
    got = np.array(Plant(SEED, "ideal").dynamics()(x, u, q))
    ref = np.array(FullCar(V).dynamics()(x, u, q))
    np.testing.assert_array_equal(got, ref)  # the same expression graph


def eh_spectrum() -> np.ndarray:
    return np.linalg.eigvals(Plant(SEED, "eh").linear().A)


def test_closed_valve_low_modes_are_the_car_with_stiffened_struts() -> None:
    # With x_v = 0 the force obeys U̇ = −βU − αA_p² ṡ: a spring αA_p² in parallel with k
    # (β = 1 s⁻¹ is slow against these modes).  Independent model: the 7-DOF car with
    # k → k + αA_p².
    lam = eh_spectrum()
    low = np.sort(lam[(lam.imag > 1) & (lam.imag < 200)].imag)
    stiff = FullCar(dataclasses.replace(
        V, spring_stiffness=tuple(k + H.hydraulic_stiffness for k in V.spring_stiffness)))
    lam7 = np.linalg.eigvals(stiff.linear().A)
    ref = np.sort(lam7[(lam7.imag > 1) & (lam7.imag < 200)].imag)
    assert low.size == ref.size == 3
    # 1e-4: the leakage shifts the strut stiffness by ~(β/ω)² ~ 2e-3 of a stiffness that
    # enters only through the k_t/(k + αA_p²) ~ 3e-3 compliance; measured 1e-6.
    np.testing.assert_allclose(low, ref, rtol=1e-4)
    # Second independent model: a rigid strut, body and wheels one rigid body on the tyres.
    mass = np.diag([V.sprung_mass, V.pitch_inertia, V.roll_inertia]) + 45.0 * T.T @ T
    rigid = np.sqrt(sla.eigh(240000.0 * T.T @ T, mass, eigvals_only=True))
    # 0.5 %: the strut compliance k_t/(αA_p²) = 3.2e-3 lowers ω by ~1.6e-3; measured 0.13 %.
    np.testing.assert_allclose(low, np.sort(rigid), rtol=5e-3)
    # Body on tyres: heave near √(4 k_t/(m + 4 m_u)) ≈ 3.8 Hz, well above the 1 Hz ride.
    # 2 %: a ≠ b couples heave and pitch (as for the ride modes); measured −1.1 %.
    assert low[0] / (2 * np.pi) == pytest.approx(np.sqrt(4 * 240000 / 1680) / (2 * np.pi),
                                                 rel=0.02)


def test_hydraulic_modes_near_200_hz() -> None:
    lam = eh_spectrum()
    hyd = lam[lam.imag > 500]
    f = np.sort(hyd.imag) / (2 * np.pi)
    assert hyd.size == 4
    # Wheel mass on the hydraulic stiffness: √(αA_p²/m_u)/(2π) = 207 Hz for the seed set
    # (the body pins one end).  2 %: the tyre adds k_t/αA_p² = 0.3 %, the body's motion
    # couples the four wheels and spreads them by up to 11 %.
    f_wheel = np.sqrt((H.hydraulic_stiffness + 14000 + 240000) / 45.0) / (2 * np.pi)
    assert f[0] == pytest.approx(f_wheel, rel=0.02)
    assert np.all((f > 190) & (f < 240))
    zeta = -hyd.real / np.abs(hyd)
    assert np.all((zeta > 0) & (zeta < 0.05))                 # lightly damped (§2)
    assert np.max(lam.real) < 0                               # stable with the valve shut


def test_nonlinear_free_response_rings_at_the_linearised_hydraulic_mode() -> None:
    plant = Plant(SEED, "eh")
    lam, vec = np.linalg.eig(plant.linear().A)
    x0 = plant.rest_state()
    x0[14:18] = 200.0                                         # a 200 N force step, heave-like
    # Which hydraulic mode dominates U_1: modal participation of x0, from the linearisation.
    coeff = np.linalg.solve(vec, x0)
    hyd = np.where(lam.imag > 500)[0]
    dominant = hyd[np.argmax(np.abs(coeff[hyd] * vec[14, hyd]))]
    f_lin = lam[dominant].imag / (2 * np.pi)
    h, n = 1e-4, 5000                                         # 0.5 s: resolution 2 Hz
    run = rk4_step_function(plant, h).mapaccum("free", n)
    u1 = np.array(run(x0, np.zeros((4, n)), np.zeros((4, n))))[14]
    spec = np.abs(np.fft.rfft((u1 - u1.mean()) * np.hanning(n)))
    freqs = np.fft.rfftfreq(n, h)
    band = freqs > 100.0                                      # above the 4-5 Hz body modes
    f_peak = freqs[band][np.argmax(spec[band])]
    # Within one FFT bin (1/0.5 s = 2 Hz); measured 220 Hz against 219.35 Hz.
    assert abs(f_peak - f_lin) <= 1.0 / (n * h)
    assert 190 < f_peak < 240


def bump_settings() -> tuple:
    road = bump_road(20 / 3.6, 3.0, 1e-4, V.wheelbase)
    return road, SimulationSettings()


def test_clip_count_zero_on_a_mild_bump_run() -> None:
    plant = Plant(SEED, "eh")
    road, settings = bump_settings()
    res = simulate(plant, for_plant(Skyhook(SEED), plant), road, settings)
    assert res.clip_count == 0 and res.meta["clip_count"] == 0
    assert np.min(res.signals["pressure_margin"]) > 0
    assert np.max(np.abs(res.signals["forces"])) > 100.0     # the actuators did work


def test_clip_count_positive_when_forced_beyond_stall() -> None:
    # Initial force 10 % above the stall force A_p P_s with the spool open in the same
    # direction, and the valve held fully open: the orifice drop is negative.
    plant = Plant(SEED, "eh")
    x0 = plant.rest_state()
    stall = H.max_force
    x0[14:18] = [1.1 * stall, 0.5 * stall, 1.1 * stall, 0.5 * stall]
    x0[18:22] = 0.5 * H.spool_limit
    road = bump_road(20 / 3.6, 0.05, 1e-4, V.wheelbase, height=0.0)
    res = simulate(plant, constant_command(np.ones(4), plant.n_states), road, x0=x0)
    assert res.clip_count > 0
    # The flag agrees with the sign condition sgn(x_v) U > A_p P_s on the recorded states.
    u, xv = res.states[:, 14:18], res.states[:, 18:22]
    np.testing.assert_array_equal(res.signals["clip_active"] > 0.5,
                                  np.sign(xv) * u > stall)
    assert np.min(res.signals["pressure_margin"]) < 0
    assert res.signals["clip_active"][0].tolist() == [1.0, 0.0, 1.0, 0.0]


def expected_statics(q0: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Body (z, θ, φ), wheel heights and spring forces on road q0, by hand.

    Each corner is the spring k in series with the tyre k_t, k_eq = k k_t/(k + k_t); the
    body balances Tᵀ k_eq (T q_b − q0) = 0 (a least-squares plane through the four road
    heights, all k_eq being equal), and each wheel sits where its tyre carries the spring
    force: z_u = q0 + F/k_t.
    """
    k, kt = 14000.0, 240000.0
    k_eq = k * kt / (k + kt)
    qb = np.linalg.solve(T.T @ T, T.T @ q0)
    force = k_eq * (T @ qb - q0)
    return qb, q0 + force / kt, force


@pytest.mark.parametrize("kind", ["ideal", "eh", "two-chamber"])
def test_equilibrium_on_a_non_zero_road(kind: str) -> None:
    plant = Plant(SEED, kind)
    q0 = np.array([0.01, 0.02, -0.005, 0.015])                # with a warp component
    x = plant.equilibrium(q0)
    xdot = np.array(plant.dynamics()(x, np.zeros(4), q0)).ravel()
    # f = 0: the Newton tolerance is 1e-10 relative to max(|x|, 1); rates are ~k·x/m.
    np.testing.assert_allclose(xdot, 0.0, atol=1e-8)
    qb, zu, spring = expected_statics(q0)
    # 1e-12 m: linear statics solved to the Newton tolerance, well below rounding of 1e-2 m.
    np.testing.assert_allclose(x[:3], qb, atol=1e-12)
    np.testing.assert_allclose(x[3:7], zu, atol=1e-12)
    # Velocities: Newton leaves rounding-level values (measured ≤ 3e-13 m/s).
    np.testing.assert_allclose(x[7:14], 0.0, atol=1e-11)
    force = np.array(plant.signal_function()(x, np.zeros(4), q0)[3]).ravel()
    np.testing.assert_allclose(force, 0.0, atol=1e-6)        # the actuators carry nothing
    # The spring deflections carry the warp force (nonzero: the road is not a plane).
    np.testing.assert_allclose(14000.0 * (T @ x[:3] - x[3:7]), spring, atol=1e-8)
    assert np.max(np.abs(spring)) > 1.0


def test_equilibrium_on_a_plane_road_is_a_rigid_shift() -> None:
    # A road that is a plane through the corners (heave, pitch, roll only): no deflection.
    plant = Plant(SEED, "eh")
    qb_true = np.array([0.02, 0.01, -0.005])
    x = plant.equilibrium(T @ qb_true)
    np.testing.assert_allclose(x[:3], qb_true, atol=1e-12)
    np.testing.assert_allclose(x[3:7], T @ qb_true, atol=1e-12)


def test_equilibrium_rejects_bad_sizes() -> None:
    with pytest.raises(ParameterError, match="4 entries"):
        Plant(SEED, "ideal").equilibrium(np.zeros(3))
    with pytest.raises(ParameterError, match="4 entries"):
        Plant(SEED, "ideal").equilibrium(None, np.zeros(5))


# -- runtime parameter vector p ----------------------------------------------------------------

BUILT = SEED.replace(
    vehicle={"sprung_mass": 1890.0, "pitch_inertia": 2450.0, "roll_inertia": 410.0,
             "unsprung_mass": (44.0, 46.0, 47.0, 43.0),
             "spring_stiffness": (15100.0, 13900.0, 16000.0, 12500.0),
             "damping": (1700.0, 1500.0, 1650.0, 1400.0),
             "tyre_stiffness": (231000.0, 249000.0, 240500.0, 226000.0)},
    hydraulics={"gamma": 1.3e9, "supply_pressure": 1.8e7, "alpha": 4.1e13})
"""A car as built: every entry of p differs from the seed set (corners differ too)."""


def _operating_points(plant: Plant, n: int, seed: int) -> list[tuple[np.ndarray, ...]]:
    # states at their typical magnitudes, commands that drive the valves (and the ideal
    # forces) into saturation and both signs of the orifice drop, roads of a few cm
    rng = np.random.default_rng(seed)
    scale = plant.state_scales() * (3.0 if plant.kind == "ideal" else 30.0)
    command = 2000.0 if plant.kind == "ideal" else 1.5
    return [(rng.normal(size=plant.n_states) * scale, rng.normal(size=4) * command,
             rng.normal(size=4) * 0.03) for _ in range(n)]


@pytest.mark.parametrize("kind", ["ideal", "eh", "two-chamber"])
def test_parametric_functions_equal_the_constants_bit_for_bit(kind: str) -> None:
    # The same equations evaluated with the parameters as symbols, then given this car's
    # numbers at run time, do the same floating-point operations in the same order as with
    # the numbers folded in: equality is exact (no tolerance), on the seed set and on a car
    # whose every parameter differs, for the dynamics and every recorded signal.
    for params in (SEED, BUILT):
        plant = Plant(params, kind)
        f, f_p = plant.dynamics(), plant.parametric_dynamics()
        s, s_p = plant.signal_function(), plant.parametric_signal_function()
        p = plant.parameter_values()
        assert f_p.n_in() == 4 and f_p.size1_in(3) == p.size == len(plant.parameter_names)
        for x, u, q in _operating_points(plant, 40, seed=11):
            np.testing.assert_array_equal(np.array(f_p(x, u, q, p)), np.array(f(x, u, q)))
            for got, ref in zip(s_p(x, u, q, p), s(x, u, q), strict=True):
                np.testing.assert_array_equal(np.array(got), np.array(ref))


def test_parametric_dynamics_of_one_plant_serve_another_car() -> None:
    # One parametric function (built from the seed plant) with the built car's p is the
    # built car's own dynamics; with the seed's p it is not (the entries of p are used).
    f_p = Plant(SEED, "eh").parametric_dynamics()
    built = Plant(BUILT, "eh")
    p_built, p_seed = built.parameter_values(), Plant(SEED, "eh").parameter_values()
    for x, u, q in _operating_points(built, 20, seed=12):
        ref = np.array(built.dynamics()(x, u, q))
        np.testing.assert_array_equal(np.array(f_p(x, u, q, p_built)), ref)
        assert not np.array_equal(np.array(f_p(x, u, q, p_seed)), ref)


def test_parameter_vector_layout() -> None:
    from ehas.models.plant import PARAMETER_NAMES, PARAMETER_UNITS, parameter_vector

    assert len(PARAMETER_NAMES) == len(PARAMETER_UNITS) == 3 + 4 * 4 + 3
    assert PARAMETER_NAMES[:4] == ("sprung_mass", "pitch_inertia", "roll_inertia",
                                   "unsprung_mass_1")
    assert PARAMETER_NAMES[-3:] == ("gamma", "supply_pressure", "alpha")
    p = dict(zip(PARAMETER_NAMES, parameter_vector(BUILT), strict=True))
    units = dict(zip(PARAMETER_NAMES, PARAMETER_UNITS, strict=True))
    assert p["sprung_mass"] == 1890.0 and units["sprung_mass"] == "kg"
    assert [p[f"spring_stiffness_{i}"] for i in range(1, 5)] == [15100.0, 13900.0, 16000.0,
                                                                 12500.0]
    assert [p[f"tyre_stiffness_{i}"] for i in range(1, 5)] == [231000.0, 249000.0, 240500.0,
                                                               226000.0]
    assert (p["gamma"], p["supply_pressure"], p["alpha"]) == (1.3e9, 1.8e7, 4.1e13)
    assert units["supply_pressure"] == "Pa" and units["damping_3"] == "N s/m"
    np.testing.assert_array_equal(Plant(BUILT, "ideal").parameter_values(),
                                  parameter_vector(BUILT))
