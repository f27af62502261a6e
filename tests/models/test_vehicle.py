"""Tests of ehas.models.vehicle: virtual-work structure, linear model, energy, modes."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import scipy.linalg as sla

from ehas.models.params import SuspensionParams, load_preset
from ehas.models.plant import Plant
from ehas.models.vehicle import (
    BODY_STATE_NAMES,
    OUTPUT_NAMES,
    PERFORMANCE_NAMES,
    FullCar,
)
from ehas.solvers.integrate import rk4_step_function

SEED = load_preset("seed")
A_, B_, L_ = 1.4, 1.7, 1.5  # a, b, l of the seed [m] (docs/theory/parameters.md)


def corner_matrix(a: float = A_, b: float = B_, track: float = L_) -> np.ndarray:
    """T of docs/theory/equations.md §1, typed from eq. (4) (FL, FR, RL, RR)."""
    h = track / 2
    return np.array([[1, -a, h], [1, -a, -h], [1, b, h], [1, b, -h]], float)


def exact_corner_jacobian(theta: float, phi: float) -> np.ndarray:
    """∂z_c/∂(z, θ, φ) of z_i = z ∓ a sin θ ± (l/2) sin φ, by hand."""
    ct, cp = np.cos(theta), np.cos(phi)
    return np.array([[1, -A_ * ct, L_ / 2 * cp], [1, -A_ * ct, -L_ / 2 * cp],
                     [1, B_ * ct, L_ / 2 * cp], [1, B_ * ct, -L_ / 2 * cp]])


def undamped() -> SuspensionParams:
    return SEED.replace(vehicle={"damping": 0.0})


def test_names_and_sizes() -> None:
    assert len(BODY_STATE_NAMES) == 14 and len(OUTPUT_NAMES) == 7
    assert len(PERFORMANCE_NAMES) == 15
    lin = FullCar(SEED.vehicle).linear()
    assert lin.A.shape == (14, 14) and lin.B.shape == (14, 4) and lin.E.shape == (14, 4)
    assert lin.C.shape == (7, 14) and lin.D.shape == (7, 8)


@pytest.mark.parametrize(("small_angle", "theta", "phi"),
                         [(True, 0.0, 0.0), (True, 0.2, -0.1), (False, 0.2, -0.1)])
def test_generalised_force_is_minus_transpose_of_corner_jacobian(
        small_angle: bool, theta: float, phi: float) -> None:
    car = FullCar(SEED.vehicle, small_angle=small_angle)
    m = np.diag([1500.0, 2100.0, 450.0])
    # Generalised forces [m z̈, J_y θ̈, J_x φ̈] and wheel forces m_u z̈_u as functions of U.
    gen = ca.mtimes(ca.DM(m), car.rhs(car.x, car.u, car.q)[7:10])
    wheel = 45.0 * car.rhs(car.x, car.u, car.q)[10:14]
    jac = ca.Function("j", [car.x, car.u, car.q],
                      [ca.jacobian(gen, car.u), ca.jacobian(wheel, car.u)])
    rng = np.random.default_rng(1)
    x = rng.normal(scale=0.02, size=14)
    x[1], x[2] = theta, phi
    d_gen_du, d_wheel_du = (np.array(v) for v in jac(x, rng.normal(size=4), np.zeros(4)))
    # F = ... − U, so ∂(gen)/∂F = −∂(gen)/∂U; virtual work demands ∂(gen)/∂F = −Jᵀ.
    expected_j = corner_matrix() if small_angle else exact_corner_jacobian(theta, phi)
    # 1e-12: a Jacobian of linear-in-U expressions, exact up to rounding of O(1) entries.
    np.testing.assert_allclose(-d_gen_du, -expected_j.T, atol=1e-12)
    # The same F acts upward on the wheel: ∂(m_u z̈_u)/∂F = +I, so ∂/∂U = −I.
    np.testing.assert_allclose(d_wheel_du, -np.eye(4), atol=1e-12)
    # corner_map gives that J too.
    np.testing.assert_allclose(np.array(car.corner_map(ca.DM([0.01, theta, phi]))),
                               expected_j, atol=1e-14)


def test_corner_positions_follow_eq4() -> None:
    for small, s in ((True, lambda v: v), (False, np.sin)):
        car = FullCar(SEED.vehicle, small_angle=small)
        z, th, ph = 0.03, 0.15, -0.2
        got = np.array(car.corner_positions(ca.DM([z, th, ph]))).ravel()
        expected = [z - A_ * s(th) + L_ / 2 * s(ph), z - A_ * s(th) - L_ / 2 * s(ph),
                    z + B_ * s(th) + L_ / 2 * s(ph), z + B_ * s(th) - L_ / 2 * s(ph)]
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-15)  # same arithmetic


def test_linear_model_equals_hand_built_matrices() -> None:
    # Second derivation of eq. (6) from M, K, C written by hand in (z, θ, φ, z_u) coordinates.
    v = SEED.vehicle
    t = corner_matrix()
    k, c, kt, mu = 14000.0, 1600.0, 240000.0, 45.0
    mass = np.diag([1500.0, 2100.0, 450.0, mu, mu, mu, mu])
    coupling = np.hstack([t, -np.eye(4)])           # deflections = coupling @ q
    stiff = k * coupling.T @ coupling + np.diag([0, 0, 0, kt, kt, kt, kt])
    damp = c * coupling.T @ coupling
    a_hand = np.block([[np.zeros((7, 7)), np.eye(7)],
                       [-np.linalg.solve(mass, stiff), -np.linalg.solve(mass, damp)]])
    force_dir = np.vstack([t.T, -np.eye(4)])       # U up on the body, down on the wheel
    b_hand = np.vstack([np.zeros((7, 4)), np.linalg.solve(mass, force_dir)])
    e_hand = np.vstack([np.zeros((10, 4)), kt / mu * np.eye(4)])
    lin = FullCar(v).linear()
    # 1e-9 relative to entries up to ~5e3: both are one rounding per product.
    np.testing.assert_allclose(lin.A, a_hand, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(lin.B, b_hand, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(lin.E, e_hand, rtol=1e-12, atol=1e-15)
    # Body rows of B equal M_b⁻¹ Tᵀ: a positive U pushes the body up at its corner.
    np.testing.assert_allclose(lin.B[7:10], np.diag([1 / 1500, 1 / 2100, 1 / 450]) @ t.T,
                               rtol=1e-14)
    assert lin.B[7, 0] > 0 and lin.B[10, 0] < 0
    # Outputs: the accelerations feed through D_u (docs/theory/corrections.md).
    np.testing.assert_allclose(lin.C[:3], lin.A[7:10], rtol=1e-14)
    np.testing.assert_allclose(lin.D_u[:3], lin.B[7:10], rtol=1e-14)
    np.testing.assert_allclose(lin.C[3:], np.hstack([coupling, np.zeros((4, 7))]), atol=1e-15)
    assert np.all(lin.D_q == 0)
    np.testing.assert_allclose(FullCar(v).mass_matrix(), mass)


def test_performance_outputs_linearisation() -> None:
    car = FullCar(SEED.vehicle)
    c_z, d_zu, d_zq = car.linear_performance()
    lin = car.linear()
    np.testing.assert_allclose(c_z[:7], lin.C, rtol=1e-14)
    np.testing.assert_allclose(c_z[7:11, 3:7], np.eye(4))      # tyre deflection z_u − q
    np.testing.assert_allclose(d_zq[7:11], -np.eye(4))
    np.testing.assert_allclose(d_zu[11:], np.eye(4))           # the forces themselves


def energy(plant: Plant, states: np.ndarray) -> np.ndarray:
    """½ẋᵀMẋ + ½Σk(z_i − z_ui)² + ½Σk_t z_ui², written from the parameters."""
    v = plant.params.vehicle
    cp = ca.Function("cp", [plant.x], [plant.car.corner_positions(plant.x[0:3])])
    zc = np.array(cp.map(states.shape[0])(states.T)).T
    mass = plant.car.mass_matrix()
    kin = 0.5 * np.einsum("ij,jk,ik->i", states[:, 7:14], mass, states[:, 7:14])
    spring = 0.5 * np.sum(np.asarray(v.spring_stiffness) * (zc - states[:, 3:7]) ** 2, axis=1)
    tyre = 0.5 * np.sum(np.asarray(v.tyre_stiffness) * states[:, 3:7] ** 2, axis=1)
    return kin + spring + tyre


def free_run(plant: Plant, x0: np.ndarray, h: float, duration: float) -> np.ndarray:
    n = int(round(duration / h))
    run = rk4_step_function(plant, h).mapaccum("free", n)
    return np.vstack([x0, np.array(run(x0, np.zeros((4, n)), np.zeros((4, n)))).T])


X0 = np.array([0.02, 0.01, -0.02, 0.01, -0.005, 0.003, 0.0,
               0.1, -0.2, 0.3, 0.5, -0.4, 0.2, 0.1])


def test_energy_decay_of_rk4_matches_its_amplification_factor() -> None:
    # Linear conservative system: RK4 is x_{n+1} = R(hA) x_n with R the degree-4 Taylor
    # polynomial.  The modes are energy-orthogonal, so E_n = Σ_j E_j |R(h λ_j)|^{2n}
    # exactly: an independent prediction of the energy error, O(h^5) globally.
    plant = Plant(undamped(), "ideal")
    h, duration = 1e-3, 5.0
    states = free_run(plant, X0, h, duration)
    e = energy(plant, states)
    lam, vec = np.linalg.eig(plant.linear().A)
    coeff = np.linalg.solve(vec, X0)
    n = states.shape[0] - 1
    pred_final = 0.0
    for j in np.where(lam.imag > 0)[0]:
        mode = 2 * np.real(coeff[j] * vec[:, j])           # the real mode-pair component
        z = h * lam[j]
        amp = abs(1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24)
        pred_final += energy(plant, mode[None, :])[0] * amp ** (2 * n)
    drop, pred_drop = e[0] - e[-1], e[0] - pred_final
    assert drop > 0                                        # RK4 is dissipative here
    # 1e-6 of the drop (~1.8e-6 E0): rounding in the 1.6e3 J energy sums is ~1e-13 J.
    assert drop == pytest.approx(pred_drop, rel=1e-6)
    # Bound with 65 % margin over the measured 3.0e-6 E0 at h = 1 ms over 5 s.
    assert np.max(np.abs(e - e[0])) / e[0] < 5e-6


@pytest.mark.parametrize("small_angle", [True, False])
def test_energy_is_conserved_to_integration_order(small_angle: bool) -> None:
    # Without damping, road or force the car is conservative (also with exact sin
    # kinematics: the generalised force is −∂V/∂q by construction).  The energy error
    # must fall at least like h^4 when h halves (measured ratio 32 = 2^5: for RK4 the
    # energy error of an oscillation is one order better than the state error).
    plant = Plant(undamped(), "ideal", small_angle=small_angle)
    x0 = X0.copy()
    if not small_angle:
        x0[1], x0[2] = 0.2, -0.15                          # attitudes where sin θ ≠ θ
    errors = []
    for h in (2e-3, 1e-3):
        e = energy(plant, free_run(plant, x0, h, 5.0))
        errors.append(np.max(np.abs(e - e[0])) / e[0])
    # Measured 3.0e-6 (small angles) and 0.9e-6 (sin, larger E0) of E0 at h = 1 ms.
    assert errors[1] < 5e-6
    assert errors[0] / errors[1] > 2**4 * 0.9              # 10 % margin on the h^4 ratio


def mode_frequencies(a: np.ndarray, n_pos: int) -> tuple[np.ndarray, np.ndarray]:
    """Undamped frequencies [rad/s] and the dominant coordinate of each mode shape."""
    lam, vec = np.linalg.eig(a)
    keep = lam.imag > 0
    return lam[keep].imag, np.abs(vec[:n_pos, keep])


def test_body_and_wheel_hop_frequencies_match_uncoupled_estimates() -> None:
    car = FullCar(undamped().vehicle)
    w, shapes = mode_frequencies(car.linear().A, 7)
    k, kt, m, mu, jy, jx = 14000.0, 240000.0, 1500.0, 45.0, 2100.0, 450.0
    k_eq = k * kt / (k + kt)
    estimate = {0: np.sqrt(4 * k_eq / m),                        # heave
                1: np.sqrt(2 * k_eq * (A_**2 + B_**2) / jy),     # pitch
                2: np.sqrt(4 * k_eq * (L_ / 2) ** 2 / jx)}       # roll
    body = np.argsort(w)[:3]
    scale = np.sqrt(np.diag(car.mass_matrix()))[:, None]
    for idx in body:
        dof = int(np.argmax(shapes[:3, idx] * scale[:3, 0]))  # mass-weighted dominant DOF
        # 2 %: a ≠ b couples heave and pitch through the off-diagonal stiffness
        # 2 k_eq (b − a); measured heave −1.09 %, pitch +0.58 %, roll −0.04 %.
        assert w[idx] == pytest.approx(estimate[dof], rel=0.02), dof
    # Each of heave, pitch and roll appears once among the three body modes.
    dofs = {int(np.argmax(shapes[:3, i] * scale[:3, 0])) for i in body}
    assert dofs == {0, 1, 2}
    # Passive body modes near 1 Hz, wheel hop near 12 Hz (docs/theory/equations.md §10).
    assert np.all((w[body] / (2 * np.pi) > 0.9) & (w[body] / (2 * np.pi) < 1.4))
    hop = np.sort(w)[3:]
    # 0.2 %: the body moves little at 12 Hz; measured spread 0.02 %.
    np.testing.assert_allclose(hop, np.sqrt((k + kt) / mu), rtol=2e-3)


def test_body_modes_match_the_coupled_rigid_body_on_series_springs() -> None:
    # Tighter independent estimate: the 3-DOF body on corner springs k_eq, with the
    # heave–pitch coupling; only the wheel inertia is neglected.
    car = FullCar(undamped().vehicle)
    w, _ = mode_frequencies(car.linear().A, 7)
    t = corner_matrix()
    k_eq = 14000.0 * 240000.0 / 254000.0
    body = np.sqrt(sla.eigh(k_eq * t.T @ t, np.diag([1500.0, 2100.0, 450.0]),
                            eigvals_only=True))
    # 0.2 %: the neglected wheel inertia shifts ~(ω_body/ω_hop)² m_u/m; measured 0.04 %.
    np.testing.assert_allclose(np.sort(w)[:3], np.sort(body), rtol=2e-3)


def test_damped_body_modes_are_near_one_hertz_with_ride_damping() -> None:
    lam = np.linalg.eigvals(FullCar(SEED.vehicle).linear().A)
    body = lam[(lam.imag > 0) & (lam.imag < 20)]
    zeta = -body.real / np.abs(body)
    assert body.size == 3
    # docs/theory/equations.md §10 expects 0.9–1.4 Hz and ζ ≈ 0.3–0.45 (orders of magnitude).
    assert np.all((np.abs(body) / (2 * np.pi) > 0.9) & (np.abs(body) / (2 * np.pi) < 1.4))
    assert np.all((zeta > 0.25) & (zeta < 0.5))
