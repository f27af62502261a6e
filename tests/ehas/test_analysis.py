"""Frequency-domain analysis: transmissibility against hand-typed matrices, python-control
hand-off against ehas's own mode analysis."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from ehas.analysis import (
    closed_loop,
    frequency_response,
    linearise_plant,
    plant_iosystem,
    to_statespace,
    transmissibility,
)
from ehas.design.fullcar.baselines import LQR, Passive, Skyhook
from ehas.design.fullcar.force_loop import for_plant
from ehas.design.fullcar.rmpc import closed_loop_modes
from ehas.models.params import DEFAULT_PRESET, load_preset
from ehas.models.plant import Plant
from ehas.models.vehicle import FullCar

PARAMS = load_preset(DEFAULT_PRESET)
FREQS = np.array([0.05, 0.3, 1.0, 1.2, 2.0, 5.0, 9.0, 12.0, 20.0, 50.0])  # ten [Hz]


def _hand_typed_heave(freq_hz: np.ndarray) -> np.ndarray:
    """z / q for all four wheels in phase, from (M s² + C s + K) X = [0; K_t] q.

    Generalised coordinates [z, θ, φ, z_u1..z_u4]; the corner heights are z_c = T [z, θ, φ]
    with T typed here from the geometry (FL, FR, RL, RR: −a/+b pitch arm, ±l/2 roll arm);
    no tyre damping.  Nothing is taken from the model but the parameter values.
    """
    v = PARAMS.vehicle
    a, b, h = v.front_distance, v.rear_distance, v.track_width / 2
    t = np.array([[1, -a, h], [1, -a, -h], [1, b, h], [1, b, -h]], float)
    ks, cs, kt = np.diag(v.spring_stiffness), np.diag(v.damping), np.diag(v.tyre_stiffness)
    m = np.diag([v.sprung_mass, v.pitch_inertia, v.roll_inertia, *v.unsprung_mass])
    k = np.block([[t.T @ ks @ t, -t.T @ ks], [-ks @ t, ks + kt]])
    c = np.block([[t.T @ cs @ t, -t.T @ cs], [-cs @ t, cs]])
    force = np.concatenate([np.zeros(3), kt @ np.ones(4)])   # [0; K_t] times q_i = 1
    out = []
    for f in freq_hz:
        s = 2j * np.pi * f
        out.append(np.linalg.solve(m * s * s + c * s + k, force)[0])
    return np.array(out)


def test_passive_heave_transmissibility_equals_the_hand_typed_7dof_car() -> None:
    system = closed_loop(Plant(PARAMS, "ideal"))           # zero command: the passive car
    assert system.dt is None
    h = transmissibility(system, FREQS, "z", "heave")
    expected = _hand_typed_heave(FREQS)
    # Same linear equations solved by two routes (CasADi Jacobians of the ODE and a
    # first-order state space, against a second-order solve): rounding only, 1e-9 of |H|.
    np.testing.assert_allclose(h, expected, rtol=1e-9, atol=0)
    # At 0.01 Hz the car rides the road: |z/q| -> 1 (static deflection from an in-phase
    # lift is zero); the quasi-static error grows as (f / f_body)^2 ~ 1e-4.
    low = transmissibility(system, [0.01], "z", "heave")[0]
    assert abs(low - 1.0) < 1e-3
    # and the body resonance lifts it above 1 near 1-1.5 Hz: the test is not trivial
    assert np.max(np.abs(h)) > 1.2


def test_heave_acceleration_is_s_squared_times_displacement() -> None:
    # an independent identity: the heave-acceleration output is (j 2 pi f)^2 times z
    system = closed_loop(Plant(PARAMS, "ideal"))
    acc = transmissibility(system, FREQS, "heave_acc", "heave")
    z = transmissibility(system, FREQS, "z", "heave")
    np.testing.assert_allclose(acc, (2j * np.pi * FREQS) ** 2 * z, rtol=1e-9)


def test_tyre_load_of_the_in_phase_road_at_low_frequency_vanishes() -> None:
    # the car rides a slow lift rigidly: the tyres are not compressed (|F_t| / (k_t q) -> 0)
    system = closed_loop(Plant(PARAMS, "ideal"))
    tyre = transmissibility(system, [0.01], "tyre_load_1", "heave")[0]
    assert abs(tyre) / PARAMS.vehicle.tyre_stiffness[0] < 1e-3


def test_sampled_closed_loop_matches_continuous_one_below_the_sample_rate() -> None:
    # A memoryless law (skyhook through ideal actuators): continuous and ZOH-sampled loops
    # agree at low frequency; the ZOH delays by dt/2, so the relative difference at 2 Hz is
    # about 2 pi f dt/2 ~ 6e-3 plus the loop's sensitivity: allow 5 %.
    plant = Plant(PARAMS, "ideal")
    ctrl = for_plant(Skyhook(PARAMS), plant)
    cont = closed_loop(plant, ctrl, continuous=True)
    samp = closed_loop(plant, ctrl, continuous=False, sample_time=1e-3)
    f = np.array([0.2, 1.0, 2.0])
    hc, hs = (transmissibility(s, f, "heave_acc") for s in (cont, samp))
    assert np.all(np.abs(hs - hc) / np.abs(hc) < 0.05)
    assert np.all(np.abs(hc - transmissibility(closed_loop(plant), f, "heave_acc")) > 0)


try:
    import control
except ImportError:  # the optional extra: pip install 'ehas[control]'
    control = None
needs_control = pytest.mark.skipif(control is None, reason="python-control not installed "
                                   "(pip install 'ehas[control]')")


def _match(a: np.ndarray, b: np.ndarray) -> float:
    """Largest distance from each of ``a`` to its nearest in ``b`` (and back)."""
    d = np.abs(a[:, None] - b[None, :])
    return float(max(d.min(axis=1).max(), d.min(axis=0).max()))


@needs_control
def test_control_poles_of_the_passive_car_equal_the_mode_analysis() -> None:
    car = FullCar(PARAMS.vehicle)
    ss = to_statespace(linearise_plant(Plant(PARAMS, "ideal")))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        modes = closed_loop_modes(Passive().block(), car)
    poles = np.asarray(control.poles(ss))
    # the same matrix's eigenvalues by two routes: 1e-9 of the largest |lambda|
    scale = np.max(np.abs(modes.eigenvalues))
    assert _match(poles, modes.eigenvalues) < 1e-9 * scale


@needs_control
def test_control_poles_of_an_lqr_loop_equal_the_mode_analysis() -> None:
    lqr = LQR(PARAMS)
    plant = Plant(PARAMS, "ideal")
    system = closed_loop(plant, for_plant(lqr, plant), continuous=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        modes = closed_loop_modes(lqr.block(), FullCar(PARAMS.vehicle))
    poles = np.asarray(control.poles(to_statespace(system)))
    scale = np.max(np.abs(modes.eigenvalues))
    assert _match(poles, modes.eigenvalues) < 1e-9 * scale


@needs_control
def test_control_poles_of_the_sampled_eh_cascade_equal_the_mode_analysis() -> None:
    # skyhook through the EH actuators and the FOPID force loop: a law with internal states,
    # sampled at 1 ms; z-plane poles of the discrete StateSpace against the sampled modes
    from ehas.studies import StudyConfig, build_controller

    ctrl, plant = build_controller("skyhook", StudyConfig())
    system = closed_loop(plant, ctrl)
    assert system.dt == pytest.approx(1e-3)
    ss = to_statespace(system)
    assert control.isdtime(ss, strict=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        modes = closed_loop_modes(ctrl, plant, sample_time=1e-3)
    poles = np.asarray(control.poles(ss))
    # |z| <= 1 for a stable loop: 1e-9 absolute in the z-plane
    assert _match(poles, modes.sampled_eigenvalues_z) < 1e-9
    assert np.max(np.abs(poles)) < 1.0


@needs_control
def test_statespace_frequency_response_equals_ehas() -> None:
    system = closed_loop(Plant(PARAMS, "ideal"))
    ss = to_statespace(system)
    resp = ss(2j * np.pi * FREQS)  # (outputs, inputs, freqs)
    ours = frequency_response(system, FREQS)
    np.testing.assert_allclose(np.moveaxis(resp, 2, 0), ours, rtol=1e-9)


@needs_control
def test_nonlinear_iosystem_evaluates_the_plant_ode() -> None:
    plant = Plant(PARAMS, "eh")
    sys = plant_iosystem(plant)
    rng = np.random.default_rng(3)
    x = plant.rest_state() + 1e-3 * rng.standard_normal(plant.n_states)
    u, q = 0.1 * rng.standard_normal(4), 1e-2 * rng.standard_normal(4)
    xdot = sys._rhs(0.0, x, np.concatenate([u, q]))
    expected = np.asarray(plant.dynamics()(x, u, q), float).reshape(-1)
    np.testing.assert_allclose(xdot, expected, rtol=1e-12, atol=0)
    # its linearisation by python-control (finite differences) equals the CasADi Jacobian
    lin = sys.linearize(plant.rest_state(), np.zeros(8))
    ours = linearise_plant(plant, inputs="command+road")
    scale = np.max(np.abs(ours.A))
    # central-difference error of a smooth ODE with python-control's default step: 1e-6
    assert np.max(np.abs(np.asarray(lin.A) - ours.A)) < 1e-6 * scale


def test_a_raw_law_function_linearises_like_its_block() -> None:
    # the skyhook cascade as a Block and as its bare CasADi law (c, x, q) -> (c+, u), with
    # the block's initial state: the same sampled closed loop
    from ehas.solvers.integrate import controller_law
    from ehas.studies import StudyConfig, build_controller

    ctrl, plant = build_controller("skyhook", StudyConfig())
    a = closed_loop(plant, ctrl)
    assert a.A.shape[0] > plant.n_states            # the force loop has states
    if np.any(ctrl.initial_state()):
        pytest.skip("the bare-law path assumes a zero initial law state")
    b = closed_loop(plant, controller_law(ctrl, plant), sample_time=ctrl.sample_time)
    np.testing.assert_array_equal(a.A, b.A)   # the same Jacobians of the same function
    np.testing.assert_array_equal(a.B, b.B)
