"""Tests of ehas.checks: configuration, the check runner on the default and bad designs,
the constraint and output helpers.

The fast tests run ``run_checks(quick=True)`` without the closed-loop EH runs; the full
runner (EH runs on the bump and ISO-C, bisection of the LMI margin) is marked slow.
"""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from ehas.checks import (
    OUTPUT_SETS,
    CheckConfig,
    CheckResult,
    CheckSettings,
    car_plant,
    constraint_results,
    default_codegen_check,
    format_table,
    load_check_config,
    road_blind,
    run_checks,
    to_json,
)
from ehas.design import lyapunov as lyap
from ehas.errors import ParameterError
from ehas.models.params import DEFAULT_PRESET, load_preset
from ehas.models.vehicle import FullCar

DATA = Path(__file__).resolve().parents[1] / "data"

# Checks of the design itself (model, law, Lyapunov, sampled loop, generated C).  The
# complete EH loop, the LMI margin and the EH runs are also measured but depend on the
# force loop and the tuning of other modules; they are tested against independent
# computations below rather than for PASS.
DESIGN_CHECKS = ("derivation", "relative_degrees", "decoupling.rank", "decoupling.condition",
                 "hurwitz", "internal_dynamics", "lyapunov.constants",
                 "lyapunov.trajectory.nominal", "lyapunov.trajectory.perturbed",
                 "sampled_data", "codegen")


def _by_name(results: list[CheckResult]) -> dict[str, CheckResult]:
    return {r.name: r for r in results}


@pytest.fixture(scope="module")
def default_results() -> list[CheckResult]:
    return run_checks(None, quick=True, include_runs=False)


@pytest.fixture(scope="module")
def quick_results():
    """run_checks(quick, no EH runs, no codegen) of a data file, computed once per file."""
    cache: dict[str, list[CheckResult]] = {}

    def get(file: str) -> list[CheckResult]:
        if file not in cache:
            cache[file] = run_checks(DATA / file, quick=True, include_runs=False,
                                     codegen_check=None)
        return cache[file]
    return get


# --------------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------------


def test_load_check_config_reads_design_study_and_parameters(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_text('preset = "seed"\n[vehicle]\nsprung_mass = 1600.0\n'
                    '[study]\ncontrol_dt = 0.001\n'
                    '[design]\nhorizon = 0.3\noutputs = "deflections"\nrobust = false\n'
                    'relative_degrees = [2, 2, 2, 2]\n')
    cfg = load_check_config(path)
    assert cfg.params.vehicle.sprung_mass == 1600.0
    assert cfg.design.horizon == 0.3
    assert cfg.design.outputs == OUTPUT_SETS["deflections"]
    assert cfg.design.output_weights is None  # non-default outputs: unit weights
    assert cfg.robust is False
    assert cfg.declared_degrees == (2, 2, 2, 2)


@pytest.mark.parametrize(("text", "match"), [
    ("[design]\nhorizn = 0.2\n", "design.horizn"),
    ("[design]\noutputs = \"wheels\"\n", "design.outputs"),
    ("[design]\nrobust = 1\n", "design.robust"),
    ("[design]\nrelative_degrees = [2, 2]\n", "design.relative_degrees"),
    ("[design]\nhorizon = -1.0\n", "horizon"),
    ("[study]\nspeed = 3\n", "study.speed"),
    ("[design\n", "not valid TOML"),
])
def test_bad_config_raises_parameter_error(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ParameterError, match=match):
        load_check_config(path)


def test_settings_validation() -> None:
    with pytest.raises(ParameterError, match="lmi_s_max"):
        CheckSettings(lmi_s_max=4.0)  # mass factor 1 - 4 * 0.3 < 0
    with pytest.raises(ParameterError, match="n_samples"):
        CheckSettings(n_samples=0)


# --------------------------------------------------------------------------------------------
# Model pieces
# --------------------------------------------------------------------------------------------


def test_car_plant_factors_scale_the_linear_model() -> None:
    params = load_preset("seed")
    lin = FullCar(params.vehicle).linear()
    x, u, q = ca.SX.sym("x", 14), ca.SX.sym("u", 4), ca.SX.sym("q", 4)
    f = car_plant(params, {"hydraulic_gain": 1.2, "mass": 1.3})
    B = np.asarray(ca.Function("B", [x, u, q], [ca.jacobian(f(x, u, q), u)])(0, 0, 0))
    expected = lin.B * 1.2
    expected[7] /= 1.3  # heave row: 1/m
    # exact rational arithmetic of a few operations: round-off 1e-15 relative
    np.testing.assert_allclose(B, expected, rtol=1e-12, atol=1e-15)
    with pytest.raises(ParameterError, match="factors"):
        car_plant(params, {"inertia": 1.1})


def test_road_blind_law_ignores_the_road() -> None:
    from ehas.design.fullcar.rmpc import rmpc_fullcar

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        law = rmpc_fullcar(load_preset("seed"), check_modes=False).law
    blind = road_blind(law)
    rng = np.random.default_rng(0)
    x = rng.normal(0, 0.01, 14)
    q = rng.normal(0, 0.01, 4)
    w = np.zeros(law.n_w)
    ref = np.asarray(law.law(x, w, np.zeros(4))).ravel()
    assert np.array_equal(np.asarray(blind.law(x, w, q)).ravel(), ref)
    # and the road does change the original law (the test can fail)
    assert not np.allclose(np.asarray(law.law(x, w, q)).ravel(), ref)


# --------------------------------------------------------------------------------------------
# Runner on the default design
# --------------------------------------------------------------------------------------------


def test_default_design_checks_pass(default_results: list[CheckResult]) -> None:
    res = _by_name(default_results)
    for name in DESIGN_CHECKS:
        assert name in res, name
        assert res[name].passed, f"{name}: {res[name].figure} {res[name].detail}"
    # the default is the force-rate design on the paper's outputs: z̈, θ̈, φ̈ (1), the four
    # deflections (3), the four held forces (1)
    assert res["relative_degrees"].figure == "1,1,1,3,3,3,3,1,1,1,1"
    assert res["codegen"].figure <= 1e-12


def _sampled_modes_by_integration(block, vehicle, dt: float) -> tuple[float, int]:
    """Worst damping ratio of the sampled closed loop of a force law on the ideal-force car,
    by a route that shares no analysis code with the check: the law evaluated by its own
    CasADi function, the car's equations integrated over one tick by scipy's DOP853
    (rtol 1e-11) with the force held, the tick's Jacobian by central differences, the
    z-plane eigenvalues mapped by log(z)/dt.  The check linearises by CasADi and
    discretises by a matrix exponential (ZOH) instead.  Returns (worst zeta, size)."""
    from scipy.integrate import solve_ivp

    from ehas.design.fullcar.rmpc import _as_controller
    from ehas.solvers.integrate import controller_law

    car = FullCar(vehicle)
    f = car.dynamics()
    law = controller_law(_as_controller(block, car.n_states))
    n_c, n_x = block.n_states, car.n_states
    c0 = np.asarray(block.initial_state(), float).reshape(-1)
    q0 = np.zeros(4)

    def tick(z: np.ndarray) -> np.ndarray:
        c, x = z[:n_c], z[n_c:]
        c_next, u = (np.asarray(v, float).reshape(-1) for v in law(c, x, q0))
        sol = solve_ivp(lambda _t, y: np.asarray(f(y, u, q0), float).reshape(-1),
                        (0.0, dt), x, method="DOP853", rtol=1e-11, atol=1e-14)
        return np.concatenate([c_next, sol.y[:, -1]])

    z0 = np.concatenate([c0, np.zeros(n_x)])
    n = z0.size
    jac = np.empty((n, n))
    for i in range(n):
        h = 1e-6 * max(1.0, abs(z0[i]))
        e = np.zeros(n)
        e[i] = h
        jac[:, i] = (tick(z0 + e) - tick(z0 - e)) / (2.0 * h)
    zs = np.linalg.eigvals(jac).astype(complex)
    lam = (np.log(np.abs(zs)) + 1j * np.angle(zs)) / dt
    tiny = np.abs(lam) <= 1e-12 * max(1.0, float(np.max(np.abs(lam))))  # an integrator
    zeta = np.where(tiny, 0.0, -lam.real / np.where(tiny, 1.0, np.abs(lam)))
    return float(np.min(zeta)), n


def test_default_internal_dynamics_figure_by_a_second_route(
        default_results: list[CheckResult]) -> None:
    # the default design's law, built as the runner builds it; its modes by integration and
    # finite differences (above) instead of the check's CasADi Jacobians and matrix
    # exponential
    from ehas.checks import build_design

    cfg = load_check_config(None)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        dm = build_design(cfg, CheckSettings.quick())
    block = dm.controller.nominal_block() if dm.extended else dm.fullcar.law.block(
        cfg.study.control_dt, saturated=False)
    assert block.n_states > 0  # a law with state: the figure is the sampled loop's alone
    worst, n = _sampled_modes_by_integration(block, cfg.params.vehicle, cfg.study.control_dt)
    figure = _by_name(default_results)["internal_dynamics"].figure
    assert n == 14 + block.n_states
    # the loop is linear at rest, so central differences are exact up to round-off, and
    # DOP853 at rtol 1e-11 is within ~1e-11 of the exponential: measured 5e-15 apart;
    # 1e-8 absolute leaves room for another machine's round-off
    assert figure == pytest.approx(worst, abs=1e-8)


def test_default_lmi_figure_is_consistent_with_vertex_stability(
        default_results: list[CheckResult]) -> None:
    res = _by_name(default_results)["lmi.robust_margin"]
    params = load_preset(DEFAULT_PRESET)
    from ehas.design.fullcar.rmpc import rmpc_fullcar
    from ehas.design.lie import extended_dynamics

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        law = rmpc_fullcar(params, check_modes=False).law  # the displacement design
    ranges = {"mass": 0.3, "hydraulic_gain": 0.2, "spring": 0.2, "damper": 0.2}
    boxes = lyap.polytope_vertices(ranges, 1.0)
    verts = [lyap.closed_loop_matrix(law, car_plant(params, v)) for v in boxes]
    # every vertex is stable, and the parameter-dependent certificate exists; the common
    # quadratic one does not (the reason the check uses the former)
    assert all(np.max(np.linalg.eigvals(a).real) < 0 for a in verts)
    ok, parts, _ = lyap.parameter_dependent_lyapunov(verts)
    assert ok
    assert not lyap.common_lyapunov(verts)[0]
    # the default (force-rate) design: its vertices, built here from the extended plant
    # independently of the runner, are stable, as the check's certificate says
    from ehas.checks import build_design

    dm = build_design(load_check_config(None), CheckSettings.quick())
    ext = [lyap.closed_loop_matrix(dm.law, extended_dynamics(car_plant(params, v)))
           for v in boxes]
    assert all(np.max(np.linalg.eigvals(a).real) < 0 for a in ext)
    assert res.passed and res.figure == 1.0
    # independent of the vertex argument: P(σ) at interior points of the box, A there
    # computed from the model (σ affine in 1/m and in the other factors)
    rng = np.random.default_rng(11)
    for _ in range(10):
        f = {k: 1.0 + r * (2.0 * rng.random() - 1.0) for k, r in ranges.items()}
        sig = [(2.0 * (1.0 / f[k] - 1.0 / (1 - r)) / (1.0 / (1 + r) - 1.0 / (1 - r)) - 1.0)
               if k == "mass" else (f[k] - 1.0) / r for k, r in ranges.items()]
        a = lyap.closed_loop_matrix(law, car_plant(params, f))
        p = lyap.lyapunov_matrix_at(parts, sig)
        assert np.min(np.linalg.eigvalsh(0.5 * (p + p.T))) > 0
        assert np.max(np.linalg.eigvalsh(a.T @ p + p @ a)) < 0


def test_output_formats(default_results: list[CheckResult]) -> None:
    table = format_table(default_results)
    n_fail = sum(not r.passed for r in default_results)
    assert table.splitlines()[-1] == f"{len(default_results) - n_fail} passed, {n_fail} failed"
    assert sum(line.startswith(("PASS", "FAIL")) for line in table.splitlines()) == len(
        default_results)
    doc = to_json(default_results)
    text = json.dumps(doc, allow_nan=False)  # strict JSON
    back = json.loads(text)
    assert back["n_passed"] + back["n_failed"] == len(default_results)
    assert [c["name"] for c in back["checks"]] == [r.name for r in default_results]


def test_to_json_non_finite_figures_become_strings() -> None:
    doc = to_json([CheckResult("a", False, math.inf, "<= 1", ""),
                   CheckResult("b", True, 0.5, "<= 1", "")])
    assert doc["checks"][0]["figure"] == "inf" and doc["checks"][1]["figure"] == 0.5
    assert doc["passed"] is False and doc["n_failed"] == 1
    json.dumps(doc, allow_nan=False)


# --------------------------------------------------------------------------------------------
# Bad designs
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("file", "failing", "figure_check"), [
    ("bad_design_short_horizon.toml", "sampled_data", lambda f: f > 1.5),
    ("bad_design_rho5.toml", "hurwitz", lambda f: f > 0),
    ("bad_design_rho5.toml", "relative_degrees", lambda f: f == "2,2,2,2,2,2,2"),
    ("bad_design_singular.toml", "decoupling.rank", lambda f: f == 2.0),
])
def test_bad_design_fails_the_named_check(file: str, failing: str, figure_check,
                                          quick_results) -> None:
    res = _by_name(quick_results(file))[failing]
    assert not res.passed, res.detail
    assert figure_check(res.figure), res.figure


def test_short_horizon_spectral_radius_is_independent_zoh(quick_results) -> None:
    # independent: ZOH of the linearised loop via scipy's cont2discrete (a different route
    # than the runner's block exponential)
    from scipy.signal import cont2discrete

    cfg = load_check_config(DATA / "bad_design_short_horizon.toml")
    from ehas.checks import build_design

    dm = build_design(cfg, CheckSettings.quick())
    plant = car_plant(cfg.params)
    x, u, q = ca.SX.sym("x", 14), ca.SX.sym("u", 4), ca.SX.sym("q", 4)
    jac = ca.Function("j", [x, u, q], [ca.jacobian(plant(x, u, q), x),
                                       ca.jacobian(plant(x, u, q), u)])
    A, B = (np.asarray(m) for m in jac(0, 0, 0))
    s = ca.SX.sym("s", dm.law.n_adaptive_states)
    _, ux = dm.law.step(s, x, ca.DM.zeros(dm.law.nominal.n_w), q)
    K = np.asarray(ca.Function("k", [s, x, q], [ca.jacobian(ux, x)])(
        dm.law.initial_state, 0, 0))
    Ad, Bd, *_ = cont2discrete((A, B, np.eye(14), np.zeros((14, 4))), 1e-3, method="zoh")
    rho = float(np.max(np.abs(np.linalg.eigvals(Ad + Bd @ K))))
    res = _by_name(quick_results("bad_design_short_horizon.toml"))
    # two routes to the same matrix exponential: agreement to 1e-9 relative
    assert res["sampled_data"].figure == pytest.approx(rho, rel=1e-9)


def test_singular_derivation_error_is_reported(tmp_path: Path) -> None:
    # R = 0 with a rank-deficient G: the engine refuses the design with its condition number
    path = tmp_path / "sing0.toml"
    path.write_text('[design]\noutputs = ["z_u1", "tyre_deflection_1"]\ninput_weight = 0.0\n')
    results = run_checks(path, quick=True, include_runs=False, codegen_check=None)
    assert [r.name for r in results] == ["derivation"]
    assert not results[0].passed and "condition number" in results[0].detail


# --------------------------------------------------------------------------------------------
# Constraints and the codegen hook
# --------------------------------------------------------------------------------------------


def test_constraint_results_against_limits() -> None:
    params = load_preset("seed")
    fmax = params.hydraulics.piston_area * params.hydraulics.supply_pressure  # 27.3 kN
    st = CheckSettings()
    good = {"max_stroke": 0.05, "max_tyre_unload_ratio": 0.8, "rms_tyre_load_ratio": 0.3,
            "max_actuator_force": 0.9 * fmax, "min_pressure_margin": 1e6}
    assert all(r.passed for r in constraint_results(good, params, "bump", st))
    assert all(r.passed for r in constraint_results(good, params, "iso-C", st))
    bad = {"max_stroke": 0.081, "max_tyre_unload_ratio": 1.0, "rms_tyre_load_ratio": 0.334,
           "max_actuator_force": 1.01 * fmax, "min_pressure_margin": 0.0}
    for scenario in ("bump", "iso-C"):
        res = constraint_results(bad, params, scenario, st)
        assert [r.name for r in res] == [f"constraints.{scenario}.{k}" for k in
                                         ("stroke", "tyre_load", "force", "pressure_margin")]
        assert not any(r.passed for r in res)  # each value sits just outside its limit
    missing = constraint_results({**good, "min_pressure_margin": None}, params, "bump", st)
    assert not missing[-1].passed and missing[-1].figure == "n/a"
    # on the bump, road holding is judged against passive: 1.1 x its unloading ratio
    passive = {"max_tyre_unload_ratio": 1.15}
    within = {**good, "max_tyre_unload_ratio": 1.25}  # 1.25 <= 1.265
    beyond = {**good, "max_tyre_unload_ratio": 1.27}
    assert constraint_results(within, params, "bump", st, passive)[1].passed
    assert not constraint_results(beyond, params, "bump", st, passive)[1].passed
    # on the random road by the RMS (3-sigma rule), whatever the largest unloading
    iso = constraint_results(within, params, "iso-C", st, passive)[1]
    assert iso.passed and iso.figure == 0.3 and "largest unloading 1.25" in iso.detail
    # the zero-demand figure is reported beside the law's
    row = constraint_results(beyond, params, "bump", st, passive,
                             zero_demand={"max_tyre_unload_ratio": 1.75})[1]
    assert "zero force demand: 1.75" in row.detail


def test_codegen_hook_is_called_and_default_hook_verifies() -> None:
    x = ca.SX.sym("x", 14)
    c = ca.SX.sym("c", 2)
    q = ca.SX.sym("q", 4)
    fun = ca.Function("f", [c, x, q], [c * 0.5, ca.sin(x[:4]) + q * c[0]])
    res = default_codegen_check(fun, CheckSettings(codegen_samples=20))
    assert res.passed and res.figure <= 1e-12

    seen = []

    def hook(law: ca.Function, settings: CheckSettings) -> CheckResult:
        seen.append((law.size1_in(1), law.size1_out(1)))
        return CheckResult("codegen", False, 1.0, "<= 1e-12 relative", "injected")

    cfg = load_check_config(DATA / "bad_design_singular.toml")
    results = run_checks(cfg, quick=True, include_runs=False, codegen_check=hook)
    assert seen == [(14, 4)]
    assert results[-1].detail == "injected" and not results[-1].passed


def test_run_checks_rejects_bad_arguments() -> None:
    with pytest.raises(ParameterError, match="config"):
        run_checks(42)
    with pytest.raises(ParameterError, match="design"):
        run_checks(None, design="default")


# --------------------------------------------------------------------------------------------
# Full runner (EH runs, LMI bisection)
# --------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_full_runner_constraint_figures_match_run_one() -> None:
    from ehas.errors import SimulationError
    from ehas.studies import run_one

    cfg: CheckConfig = load_check_config(None)
    results = _by_name(run_checks(cfg, quick=False))
    for name in DESIGN_CHECKS:
        assert results[name].passed, f"{name}: {results[name].detail}"
    for scenario in ("bump", "iso-C"):
        try:
            metrics = run_one("rmpc", scenario, cfg.study).metrics
        except SimulationError:
            assert not results[f"constraints.{scenario}.run"].passed
            continue
        # same deterministic run twice: identical figures
        assert results[f"constraints.{scenario}.stroke"].figure == metrics["max_stroke"]
        key = "max_tyre_unload_ratio" if scenario == "bump" else "rms_tyre_load_ratio"
        assert results[f"constraints.{scenario}.tyre_load"].figure == metrics[key]
    margin = results["lmi.robust_margin"]
    assert 0.0 <= margin.figure <= CheckSettings().lmi_s_max
