"""Acceptance test of the Block contract: a user's own quarter car, end to end.

The quarter car is written here with plain CasADi (nothing of ``ehas.models``), with a force
actuator between body and wheel.  It goes through the public API only: derive the RMPC
(:func:`ehas.design.rmpc.derive_rmpc`), make it a Block, simulate it on a bump and a random
road (:func:`ehas.solvers.integrate.simulate`), compute metrics (:mod:`ehas.metrics`), run
the design checks (Hurwitz error dynamics, sampled-loop modes, Lyapunov bound) and export,
compile and verify C (:mod:`ehas.design.codegen`).  The expectations are independent:
scipy's ``lsim`` of the passive car's hand-written transfer function, numpy eigenvalues of
the closed loop derived by hand from the predictive cost, and the RMPC law formula itself.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass

import casadi as ca
import numpy as np
import pytest
import scipy.linalg as sla
import scipy.signal as sig

from ehas.design import codegen
from ehas.design.lie import ControlAffineSystem
from ehas.design.lyapunov import (
    estimate_residual,
    hurwitz_check,
    lyapunov_bound,
    lyapunov_check,
    sampled_data_analysis,
)
from ehas.design.rmpc import derive_rmpc
from ehas.metrics import peak, rms
from ehas.solvers.block import CasadiBlock, Signal, static_block
from ehas.solvers.integrate import SimulationSettings, controller_law, simulate
from ehas.solvers.modes import loop_modes
from ehas.solvers.plant import CasadiPlant, state_signal

MS, MU, K, CS, KT = 375.0, 45.0, 14.0e3, 1.6e3, 240.0e3
"""Body and wheel mass [kg], spring [N/m], damper [N s/m], tyre [N/m]."""
T_H, Q_W, R_W = 1.0, (1.0, 1e-4), 1e-6
"""RMPC horizon [s], output weights (body height, stroke) and input weight."""
DT = 1e-3


def quarter_car() -> tuple[CasadiPlant, ControlAffineSystem, ca.Function]:
    """x = [z_s, z_u, ż_s, ż_u]; u = actuator force [N] (body up, wheel down); q = road [m]."""
    x, u, q = ca.SX.sym("x", 4), ca.SX.sym("u", 1), ca.SX.sym("q", 1)
    zs, zu, vs, vu = x[0], x[1], x[2], x[3]
    suspension = K * (zs - zu) + CS * (vs - vu)
    rhs = ca.vertcat(vs, vu, (-suspension + u) / MS, (suspension - u - KT * (zu - q)) / MU)
    f = ca.Function("quarter_car", [x, u, q], [rhs], ["x", "u", "q"], ["xdot"])
    signals = ca.Function("quarter_car_signals", [x, u, q],
                          [rhs[2], zs - zu, KT * (zu - q)], ["x", "u", "q"],
                          ["body_acc", "stroke", "tyre_load"])
    plant = CasadiPlant("quarter-car", f, ("z_s", "z_u", "z_s_dot", "z_u_dot"),
                        ("m", "m", "m/s", "m/s"), signals=signals,
                        signal_units=("m/s^2", "m", "N"))
    system = ControlAffineSystem.from_dynamics(x, u, rhs, ca.vertcat(zs, zs - zu), q)
    return plant, system, f


@dataclass(frozen=True)
class SampledRoad:
    """A road given on a time grid, linearly interpolated (the simulator's Road)."""

    time: np.ndarray
    height: np.ndarray

    @property
    def duration(self) -> float:
        return float(self.time[-1] - self.time[0])

    def at(self, t: np.ndarray) -> np.ndarray:
        return np.interp(np.asarray(t, float), self.time, self.height)[:, None]


def bump(duration: float = 1.5) -> SampledRoad:
    """A 5 cm, 0.1 s half-cosine bump at t = 0.2 s."""
    t = np.arange(0.0, duration + 1e-9, 1e-4)
    s = np.clip((t - 0.2) / 0.1, 0.0, 1.0)
    return SampledRoad(t, 0.025 * (1.0 - np.cos(2.0 * np.pi * s)))


def random_road(duration: float = 3.0, seed: int = 0) -> SampledRoad:
    """Low-passed white noise (first-order, 2 Hz corner, 1 cm RMS), seeded."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration + 1e-9, 1e-3)
    a = np.exp(-2.0 * np.pi * 2.0 * 1e-3)
    w = rng.standard_normal(t.size) * 0.01 * np.sqrt(1.0 - a * a)
    h = np.zeros(t.size)
    for k in range(1, t.size):
        h[k] = a * h[k - 1] + w[k]
    return SampledRoad(t, h)


def linear_model() -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of the quarter car, typed by hand."""
    a = np.array([[0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0],
                  [-K / MS, K / MS, -CS / MS, CS / MS],
                  [K / MU, -(K + KT) / MU, CS / MU, -CS / MU]])
    b = np.array([[0.0], [0.0], [1.0 / MS], [-1.0 / MU]])
    return a, b


def hand_rmpc_gain() -> np.ndarray:
    """u = −K x of the r = 0 predictive law on the linear car, from the cost by hand.

    Output i with ρ = 2 is predicted as ê_i(τ) = e_i + τ ė_i + τ²/2 (a_i + g_i u) over the
    horizon T; minimising ½ Σ Q_i ∫₀ᵀ ê_i² dτ + ½ T R u² gives
    u = −[Σ Q_i g_i² T⁵/20 + T R]⁻¹ Σ Q_i g_i (T³/6 e_i + T⁴/8 ė_i + T⁵/20 a_i),
    with e_i = C_i x, ė_i = C_i A x, a_i = C_i A² x, g_i = C_i A B (road unknown: q = 0).
    """
    a, b = linear_model()
    outputs = np.array([[1.0, 0.0, 0.0, 0.0], [1.0, -1.0, 0.0, 0.0]])
    t = T_H
    num = np.zeros(4)
    den = T_H * R_W
    for qi, c in zip(Q_W, outputs, strict=True):
        g = float((c @ a @ b).item())
        num += qi * g * (t**3 / 6 * c + t**4 / 8 * c @ a + t**5 / 20 * c @ a @ a)
        den += qi * g * g * t**5 / 20
    return (num / den)[None, :]


@pytest.fixture(scope="module")
def design():
    plant, system, f = quarter_car()
    law = derive_rmpc(system, T_H, 0, Q=np.array(Q_W), R=R_W)
    block = law.block(DT, state=state_signal(plant), command=Signal("command", 1, "N"),
                      road=Signal("road", 1, "m"), road_known=False, name="qc_rmpc")
    return plant, law, block, f


def passive_block(plant: CasadiPlant) -> CasadiBlock:
    return static_block("passive", [state_signal(plant), Signal("road", 1, "m")],
                        [Signal("command", 1, "N")], lambda x, q: ca.DM.zeros(1))


def test_passive_quarter_car_matches_its_transfer_function(design):
    plant, _, _, _ = design
    road = bump()
    res = simulate(plant, passive_block(plant), road, SimulationSettings(), x0=np.zeros(4))
    # Z_s/Q = K_t (c s + k) / [(m_s s² + c s + k)(m_u s² + c s + k + k_t) − (c s + k)²]
    den = np.polysub(np.polymul([MS, CS, K], [MU, CS, K + KT]), np.polymul([CS, K], [CS, K]))
    tf = sig.lti(KT * np.array([CS, K]), den)
    t_fine = np.arange(0.0, road.duration + 1e-9, 1e-4)
    _, zs, _ = sig.lsim(tf, road.at(t_fine)[:, 0], t_fine)
    expected = np.interp(res.time, t_fine, zs)
    # RK4 at 0.1 ms with the road held at the step midpoints against lsim's linear
    # interpolation on the same 0.1 ms grid: both are O(dt²) accurate on a signal whose
    # fastest mode is ~12 Hz, so they agree to ~1e-6 of the 5 cm response peak.
    assert np.max(np.abs(expected)) > 0.01
    np.testing.assert_allclose(res.states[:, 0], expected, rtol=0,
                               atol=1e-6 * np.max(np.abs(expected)))
    assert set(res.signals) == {"body_acc", "stroke", "tyre_load"}
    assert res.meta["loop"] == "compiled" and res.clip_count == 0


def test_rmpc_law_and_modes_against_the_hand_derived_closed_loop(design):
    plant, law, block, _ = design
    a, b = linear_model()
    gain = hand_rmpc_gain()
    # the derived law is the hand formula (a linear plant: the law is linear in x)
    rng = np.random.default_rng(3)
    fun = controller_law(block)
    for _ in range(5):
        xs = rng.normal(scale=[0.02, 0.01, 0.2, 0.5])
        _, u = fun(np.zeros(0), xs, rng.normal(scale=0.02, size=1))
        # tolerance: the engine's LDL solve and sums against the hand expression, 1e-9
        assert float(u) == pytest.approx(-(gain @ xs).item(), rel=1e-9, abs=1e-9)
    expected = np.sort_complex(np.linalg.eigvals(a - b @ gain))
    ad = sla.expm(np.block([[a, b], [np.zeros((1, 5))]]) * DT)
    expected_z = np.sort_complex(np.linalg.eigvals(ad[:4, :4] - ad[:4, 4:] @ gain))
    report = loop_modes(plant, block, method="zoh")
    # same matrices built two ways: eigenvalues agree to conditioning, 1e-8 relative
    np.testing.assert_allclose(np.sort_complex(report.eigenvalues), expected, rtol=1e-8)
    np.testing.assert_allclose(np.sort_complex(report.sampled_eigenvalues_z), expected_z,
                               rtol=1e-9)
    # the simulator's own tick (RK4, 10 substeps) against the exact ZOH: RK4's local error
    # (h|λ|)^5/120 ≈ 3e-13 per substep on the 12 Hz mode, far below 1e-9
    tick = loop_modes(plant, block, method="tick")
    np.testing.assert_allclose(np.sort_complex(tick.sampled_eigenvalues_z), expected_z,
                               rtol=1e-9, atol=1e-12)
    assert report.stable and report.worst_damping > 0.15  # measured 0.178 (wheel hop)


def test_rmpc_on_a_bump_and_a_random_road_with_metrics(design):
    plant, _, block, _ = design
    for road, what in ((bump(), "bump"), (random_road(), "random")):
        passive = simulate(plant, passive_block(plant), road, x0=np.zeros(4))
        active = simulate(plant, block, road, x0=np.zeros(4))
        assert active.meta["loop"] == "compiled" and active.commands.shape[1] == 1
        # the body stays closer to its rest height than on the passive car (the law's first
        # output) and is less shaken, on both roads (measured: 0.82 and 0.81 of passive's
        # RMS height, 0.87 and 0.85 of its RMS acceleration)
        assert rms(active.states[:, 0]) < 0.9 * rms(passive.states[:, 0]), what
        assert rms(active.signals["body_acc"][:, 0]) < 0.95 * rms(
            passive.signals["body_acc"][:, 0]), what
        assert peak(active.signals["stroke"][:, 0]) < 0.1
        # the command is the law at the tick: recompute it from the recorded state
        fun = controller_law(block)
        k = active.time.size // 2
        _, u = fun(np.zeros(0), active.states[k], active.road[k])
        assert float(u) == float(active.commands[k, 0])


def test_design_checks_hurwitz_sampled_data_and_lyapunov(design):
    plant, law, _, f = design
    hurwitz = hurwitz_check(law)
    # ρ = 2, r = 0: roots of s² + 5/(2T) s + 10/(3T²) (Chen et al.), both in the LHP
    roots = np.sort_complex(np.roots([1.0, 5.0 / (2 * T_H), 10.0 / (3 * T_H**2)]))
    assert hurwitz.passed and hurwitz.figure == pytest.approx(float(roots[0].real), rel=1e-9)
    sd = sampled_data_analysis(law, f, DT)
    a, b = linear_model()
    assert sd.spectral_radius == pytest.approx(
        float(np.max(np.abs(np.linalg.eigvals(
            sla.expm(np.block([[a, b], [np.zeros((1, 5))]]) * DT)[:4, :4]
            - sla.expm(np.block([[a, b], [np.zeros((1, 5))]]) * DT)[:4, 4:]
            @ hand_rmpc_gain())))), rel=1e-9)
    # Lyapunov bound (square design: body height alone, R = 0, so that the residual is the
    # model mismatch alone).  On its own design model the residual is round-off.
    x, u, q = ca.SX.sym("x", 4), ca.SX.sym("u", 1), ca.SX.sym("q", 1)
    rhs = f(x, u, q)
    square = derive_rmpc(ControlAffineSystem.from_dynamics(x, u, rhs, x[0], q), T_H, 0,
                         Q=np.array([1.0]), R=0.0)
    box = ([-0.05, -0.03, -0.5, -1.0, -0.05], [0.05, 0.03, 0.5, 1.0, 0.05])
    own = estimate_residual(square, f, box, n_fit=200, n_check=200)
    assert float(np.max(own.eps_bar)) < 1e-9
    # a 20 % heavier body: the law's input gain is 1/1.2 of the model's, so the decoupling
    # error 1 − G_p G⁺ is exactly 1 − 1/1.2; the bound is finite and no longer zero
    heavy = ca.Function("heavy", [x, u, q], [ca.vertcat(rhs[0], rhs[1], rhs[2] / 1.2,
                                                         rhs[3])])
    res = estimate_residual(square, heavy, box, n_fit=200, n_check=200)
    assert res.decoupling_error == pytest.approx(1.0 - 1.0 / 1.2, rel=1e-9)
    check = lyapunov_check(lyapunov_bound(square, res))
    nominal = lyapunov_check(lyapunov_bound(square, own))
    assert check.passed and np.isfinite(check.figure) and check.figure > 1e6 * nominal.figure


@pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None,
                    reason="no C compiler on this machine")
def test_export_compile_and_verify_c(design, tmp_path):
    plant, _, block, _ = design
    law = controller_law(block, state_names=("law_state", "law_state_next"))
    settings = codegen.ExportSettings(name="qc_rmpc")
    export = codegen.export_c(law, tmp_path, settings=settings)
    library = codegen.compile_shared(export, settings=settings)
    compiled = codegen.load_ctypes(library, "qc_rmpc")
    report = codegen.verify(export.function, compiled,
                            lambda rng: [np.zeros(0), rng.normal(scale=[0.02, 0.01, 0.2, 0.5]),
                                         rng.normal(scale=0.02, size=1)], n=200, rtol=1e-12)
    assert report.n_samples == 200 and report.max_rel_error <= 1e-12
    # the generated C drives the simulator to the same run as the Python law
    external = codegen.load_compiled(library, "qc_rmpc")
    c_block = CasadiBlock(external, block.inputs, block.outputs, DT, name="qc_rmpc_c")
    vm = SimulationSettings(compile="vm")
    py_run = simulate(plant, block, bump(0.5), vm, x0=np.zeros(4))
    c_run = simulate(plant, c_block, bump(0.5), vm, x0=np.zeros(4))
    np.testing.assert_allclose(c_run.states, py_run.states, rtol=0, atol=1e-12)
