"""Tests of ehas.design.fullcar.mpc: the actuator-aware full-car QP-MPC as a block."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ehas.design.fullcar.mpc import (
    PREVIEW_RIDE_WEIGHTS,
    ForceLag,
    QPMPCController,
    build_qp_mpc,
    closed_loop_modes,
    design_model_modes,
    identify_force_lag,
)
from ehas.errors import CodegenError, ParameterError
from ehas.models.plant import Plant
from ehas.solvers.block import PythonBlock
from ehas.solvers.cvx import CvxMPC
from ehas.solvers.qp_mpc import MPCSettings
from ehas.studies import StudyConfig, _force_feedback, run_one

DATA = Path(__file__).parent / "data" / "qp_mpc_bump_states.npz"
TIGHT = dict(tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
LAG = ForceLag(time_constant=0.0028, gain=0.998, fit_rms_error=0.0, force_rms=1.0)
"""The alleyne-hedrick loop's identified lag (module docstring), fixed for the QP tests so
that they do not depend on the identification run."""


@pytest.fixture(scope="module")
def config() -> StudyConfig:
    return StudyConfig()


@pytest.fixture(scope="module")
def stored() -> tuple[np.ndarray, np.ndarray]:
    d = np.load(DATA)
    return d["states"], d["road"]


def _twin(mpc, options=None) -> CvxMPC:
    """ehas 0.1's QP (per-step slacks at k = 0..N, every row) written in cvxpy."""
    return CvxMPC(mpc.A, mpc.B, mpc.E, mpc.C_z, mpc.D_zu, mpc.D_zq, mpc.weights,
                  mpc.constraints, mpc.settings, solver_options=options)


# ----------------------------------------------------------------------------- QP
def test_reduced_qp_gives_the_old_first_move_on_a_stored_state_sequence(config, stored):
    """The shipped QP (DAQP, reduced) against ehas 0.1's formulation solved tightly by
    Clarabel, on compare's bump states, as recorded (no soft limit active) and scaled by
    2.5 (x and q together: the linear QP's data scale, soft limits active); every 4th
    step (30 per scale) keeps the Clarabel solves few."""
    X, Q = stored[0][::4], stored[1][::4]
    new = build_qp_mpc(config.params, force_lag=LAG)
    old = _twin(new, TIGHT)
    active = 0
    for scale in (1.0, 2.5):
        new.reset()
        old.reset()
        for x, q in zip(X * scale, Q * scale, strict=True):
            a, b = new.solve(x, q), old.solve(x, q)
            assert not a.used_fallback and b.status == "optimal"
            # 1 N: the issue's bound on the first move (Clarabel at 1e-10 is ~1e-4 N away
            # from the exact optimum; DAQP ends on the exact active set)
            assert np.max(np.abs(a.u0 - b.u0)) <= 1.0
            active += int(b.slack_max > 1e-6)
    assert active >= 5  # the soft limits really were active on the scaled sequence


def _linear_closed_loop(mpc, model, road: np.ndarray) -> dict[str, float]:
    """``mpc`` on the ZOH prediction model of ``model`` (a QPMPC) over ``road`` (n, 4)."""
    x = np.zeros(model.nx)
    z_peak = np.zeros(3)
    stroke = tyre = 0.0
    for q in road:
        u = mpc.solve(x, q).u0
        z = model.C_z @ x + model.D_zu @ u + model.D_zq @ q
        z_peak = np.maximum(z_peak, np.abs(z[:3]))
        stroke = max(stroke, float(np.max(np.abs(z[3:7]))))
        tyre = max(tyre, float(np.max(np.abs(z[7:11]))))
        x = model.Ad @ x + model.Bd @ u + model.Ed @ q
    return {"heave": z_peak[0], "pitch": z_peak[1], "roll": z_peak[2], "stroke": stroke,
            "tyre_deflection": tyre}


def test_closed_loop_with_active_soft_limits_equals_the_old_qp_within_1_percent(config,
                                                                                 stored):
    """A soft-limit-active run (the stored bump road doubled, 60 steps): the metrics of the
    reduced DAQP route and of ehas 0.1's formulation (Clarabel, tight) agree to 1 %."""
    _, Q = stored
    road = 2.0 * Q[:60]
    new = build_qp_mpc(config.params, force_lag=LAG)
    old = _twin(new, TIGHT)
    a, b = _linear_closed_loop(new, new, road), _linear_closed_loop(old, new, road)
    for key in a:
        assert a[key] == pytest.approx(b[key], rel=0.01), key
    # the soft tyre limit (static deflection) is reached in this run
    assert b["tyre_deflection"] > 0.9 * float(np.min(new.c_max[4:]))


def test_reduced_qp_drops_exactly_the_rows_the_inputs_cannot_change(config):
    mpc = build_qp_mpc(config.params, force_lag=LAG)
    # the strokes and tyre deflections have no input feedthrough, so the k = 0 rows go and
    # the k = 1..N rows stay: N·nc soft rows; the inputs are bounds, not rows
    assert mpc._A_daqp.shape == (mpc.N * mpc.nc, mpc.N * mpc.nu)
    assert mpc.N * mpc.nu == 80 and mpc.N * mpc.nc == 160


def test_iteration_cap_and_time_budget_trigger_the_counted_fallback(config, stored):
    X, Q = stored
    for settings, reason in ((MPCSettings(max_iter=1), "iteration limit reached"),
                             (MPCSettings(time_budget=1e-9), "time budget exceeded")):
        mpc = build_qp_mpc(config.params, force_lag=LAG, settings=settings)
        sols = [mpc.solve(x, q) for x, q in zip(X[:10] * 2.5, Q[:10] * 2.5, strict=True)]
        assert all(s.used_fallback for s in sols)
        assert mpc.fallback_count == 10 and mpc.fallback_reasons == {reason: 10}
        # the first fallback has no plan yet: the saturated LQR move
        u_lqr = np.clip(-mpc.lqr_gain @ (X[0] * 2.5), -mpc.u_max, mpc.u_max)
        np.testing.assert_allclose(sols[0].u0, u_lqr, rtol=1e-12)


def test_fallbacks_and_statuses_reach_the_run_meta_as_json(config):
    plant = Plant(config.params, "ideal")
    ctrl = QPMPCController(config.params, plant, settings=MPCSettings(time_budget=1e-9))
    run = run_one("qp-mpc@ideal", "iso-C", config, duration=0.1, outer=ctrl)  # bump: flat in 0.1 s
    meta = json.loads(json.dumps({k: v for k, v in run.result.meta.items()
                                  if k.startswith("qp_")}))
    assert meta["qp_fallbacks"] == 20  # every MPC step of 0.1 s at 5 ms
    assert meta["qp_fallback_reasons"] == {"time budget exceeded": 20}
    assert meta["qp_statuses"] == {"time budget exceeded": 20}
    assert meta["qp_solver"] == "daqp" and meta["qp_actuator_model"] == "ideal"


def test_controller_is_a_python_block_that_cannot_be_exported(config):
    plant = Plant(config.params, "ideal")
    ctrl = QPMPCController(config.params, plant, preview=True)
    assert isinstance(ctrl, PythonBlock) and not ctrl.exportable
    assert ctrl.input_names == ("plant_state", "road", "road_ahead")
    assert ctrl.output_names == ("command",)
    with pytest.raises(CodegenError):
        ctrl.step_function()


# ----------------------------------------------------------------------------- force lag
def test_identified_force_lag_predicts_a_fresh_run(config):
    """Identified on one random demand, the first-order model predicts the force of
    another (seed 1) to 3 % of its RMS one step ahead (the fit's own residual is ~1 %)."""
    plant = Plant(config.params, "eh")
    fb = _force_feedback(config, plant)
    lag = identify_force_lag(config.params, fb, duration=1.0, seed=0)
    check = identify_force_lag(config.params, fb, duration=1.0, seed=1)
    assert 1e-3 < lag.time_constant < 1e-2 and lag.gain == pytest.approx(1.0, abs=0.02)
    assert lag.fit_rms_error <= 0.03 * lag.force_rms
    # the two fits agree: their time constants within 10 %
    assert check.time_constant == pytest.approx(lag.time_constant, rel=0.1)


# ----------------------------------------------------------------------------- closed loop
def _bump_runs(config: StudyConfig, duration: float | None) -> dict[str, dict]:
    """passive, qp-mpc, qp-mpc-preview and the preview's MPC without preview (same
    weights), through EH on the bump, over the same ``duration`` (None: the full test)."""
    plant = Plant(config.params, "eh")
    fb = _force_feedback(config, plant)
    lag = identify_force_lag(config.params, fb)
    no_preview = QPMPCController(config.params, plant, feedback=fb, force_lag=lag,
                                 weights=PREVIEW_RIDE_WEIGHTS)
    preview = QPMPCController(config.params, plant, feedback=fb, force_lag=lag,
                              preview=True)
    shipped = QPMPCController(config.params, plant, feedback=fb, force_lag=lag)
    run = {"duration": duration}
    out = {"passive": run_one("passive", "bump", config, **run)}
    out["qp-mpc"] = run_one("qp-mpc", "bump", config, outer=shipped, **run)
    out["qp-mpc-preview"] = run_one("qp-mpc-preview", "bump", config, outer=preview, **run)
    out["no-preview"] = run_one("qp-mpc", "bump", config, outer=no_preview, **run)
    return {k: {**v.metrics, **v.result.meta} for k, v in out.items()}


@pytest.fixture(scope="module")
def bump_window(config) -> dict[str, dict]:
    """The first 1.2 s of the bump test (both axles cross the bump), every run alike."""
    return _bump_runs(config, 1.2)


PEAKS = ("peak_heave_acc", "peak_pitch_acc", "peak_roll_acc")


def test_qp_mpc_through_eh_beats_passive_on_the_bump_crossing(bump_window):
    """Regression floor (issue #13), fast: over the same 1.2 s window every peak of
    qp-mpc through EH is below passive, within the limits, without a fallback."""
    p, m = bump_window["passive"], bump_window["qp-mpc"]
    for key in PEAKS:
        assert m[key] < p[key], key
    assert m["max_stroke"] <= 0.08
    assert m["max_tyre_unload_ratio"] <= 1.1 * p["max_tyre_unload_ratio"]
    assert m["qp_fallbacks"] == 0


def test_preview_beats_the_same_mpc_without_preview_on_the_bump(bump_window):
    """Same weights, with and without the rear-track preview.  The preview (rear wheels
    only) lowers the heave peak by at least 10 % (measured 13 %; 17 % with the weights of
    ehas 0.1); the pitch peak comes at the front crossing, before any preview acts, so it
    may not rise (measured equal)."""
    a, b = bump_window["qp-mpc-preview"], bump_window["no-preview"]
    assert a["peak_heave_acc"] <= 0.9 * b["peak_heave_acc"]
    assert a["peak_pitch_acc"] <= b["peak_pitch_acc"] * (1 + 1e-9)
    assert a["peak_roll_acc"] <= b["peak_roll_acc"] * (1 + 1e-9)
    assert a["peak_heave_acc"] < bump_window["qp-mpc"]["peak_heave_acc"]


@pytest.mark.slow
def test_bump_test_floors_of_issue_13(config):
    """Regression floors on the full bump test (3 s): qp-mpc below passive on every peak
    within the limits; qp-mpc-preview keeps ehas 0.1's reductions 38.2 / 33.3 / 31.7 %."""
    runs = _bump_runs(config, None)
    p, m, a = runs["passive"], runs["qp-mpc"], runs["qp-mpc-preview"]
    for key in PEAKS:
        assert m[key] < p[key], key
    assert m["max_stroke"] <= 0.08
    assert m["max_tyre_unload_ratio"] <= 1.1 * p["max_tyre_unload_ratio"]
    for key, floor in zip(PEAKS, (0.382, 0.333, 0.317), strict=True):
        assert 1.0 - a[key] / p[key] >= floor, key
    assert m["qp_fallbacks"] == 0 and a["qp_fallbacks"] == 0


@pytest.mark.slow
def test_qp_mpc_through_eh_beats_passive_on_iso_c(config):
    """Regression floor (issue #13): ISO-C RMS heave, pitch and roll below passive, strokes
    within 0.08 m, RMS tyre load within a third of the static load (20 s, seed 0)."""
    p = run_one("passive", "iso-C", config).metrics
    m = run_one("qp-mpc", "iso-C", config)
    for key in ("rms_heave_acc", "rms_pitch_acc", "rms_roll_acc"):
        assert m.metrics[key] < p[key], key
    assert m.metrics["max_stroke"] <= 0.08
    assert m.metrics["rms_tyre_load_ratio"] <= 1.0 / 3.0
    assert m.result.meta["qp_fallbacks"] == 0



# ----------------------------------------------------------------------------- modes
def test_closed_loop_modes_on_ideal_actuators_are_the_design_models(config):
    """Two routes to the unconstrained MPC's modes on ideal actuators: the simulator's
    tick Jacobians (RK4 at 0.1 ms, the 5 ms hold as a product of five ticks) and the design
    model's A_d − B_d K (exact ZOH).  The 14 body eigenvalues agree to 1e-6 (RK4's local
    error (ωh)⁵/120 at ωh ≤ 0.1 over 50 substeps); the 4 held-demand states are
    overwritten every MPC step (eigenvalue 0)."""
    plant = Plant(config.params, "ideal")
    ctrl = QPMPCController(config.params, plant)
    sim = closed_loop_modes(ctrl, plant)
    design = design_model_modes(ctrl.mpc)
    z_sim = sim.sampled_eigenvalues_z
    z_sim = z_sim[np.argsort(-np.abs(z_sim))]
    assert np.all(np.abs(z_sim[14:]) < 1e-9)
    want = design.sampled_eigenvalues_z
    for z in want:
        assert np.min(np.abs(z_sim[:14] - z)) <= 1e-6, z


@pytest.mark.parametrize("preview", [False, True], ids=["qp-mpc", "qp-mpc-preview"])
def test_shipped_mpc_damps_every_closed_loop_mode(config, preview):
    """Issue #12's ζ ≥ 0.1 for every closed-loop mode of the unconstrained MPC, on its
    design model and on the EH closed loop (the simulator's tick Jacobians: plant, force
    loop, the MPC's 5 ms hold), both with the force lag identified as the controller
    does.  Measured: qp-mpc 0.119 / 0.120, qp-mpc-preview 0.105 / 0.105 (the 12 Hz wheel
    hop; without the wheel-velocity weight 0.082 and 0.051 on the design model)."""
    plant = Plant(config.params, "eh")
    fb = _force_feedback(config, plant)
    ctrl = QPMPCController(config.params, plant, feedback=fb, preview=preview)
    design = design_model_modes(ctrl.mpc)
    eh = closed_loop_modes(ctrl, plant, fb)
    assert design.stable and eh.stable
    assert design.worst_damping >= 0.1 and eh.worst_damping >= 0.1
    # the least-damped mode is the wheel hop, on both routes
    assert 10.0 < design.worst_mode[0] < 14.0 and 10.0 < eh.worst_mode[0] < 14.0


def test_force_state_is_checked(config):
    plant = Plant(config.params, "ideal")
    with pytest.raises(ParameterError, match="force_state"):
        QPMPCController(config.params, plant, force_state="estimated")


@pytest.mark.slow
def test_at_1_khz_the_measured_force_feedback_destabilises_the_eh_loop(config):
    """The measured reason why the MPC does not run at 1 kHz (docs/design/qp-mpc.md): with
    the force lag fitted at 1 ms (residual ~11 % of the force RMS, against ~1 % at 5 ms)
    and the measured force fed back every tick, the linearised EH closed loop is unstable
    near 311 Hz; with the MPC's own force prediction instead it is stable, ζ ≥ 0.1."""
    plant = Plant(config.params, "eh")
    fb = _force_feedback(config, plant)
    blocks = (1, 1, 1, 1, 1, 2, 2, 2, 3, 3, 4, 4, 5, 6, 7, 8, 9, 10, 12, 18)
    settings = MPCSettings(dt=0.001, horizon=100, input_blocks=blocks, constraint_stride=5)
    measured = QPMPCController(config.params, plant, feedback=fb, settings=settings)
    assert measured.force_lag.fit_rms_error > 0.05 * measured.force_lag.force_rms
    bad = closed_loop_modes(measured, plant, fb)
    assert not bad.stable and 250.0 < bad.worst_mode[0] < 400.0
    model = QPMPCController(config.params, plant, feedback=fb, settings=settings,
                            force_lag=measured.force_lag, force_state="model")
    good = closed_loop_modes(model, plant, fb)
    assert good.stable and good.worst_damping >= 0.1
