"""Every ``ehas check`` row has a case where it must FAIL, with its figure compared against a
second computation where one exists.

Where each row's failing case lives:

=============================  ===========================================================
row                            failing case
=============================  ===========================================================
derivation                     test_checks.py::test_singular_derivation_error_is_reported
relative_degrees, hurwitz      test_checks.py (bad_design_rho5.toml)
decoupling.rank                test_checks.py (bad_design_singular.toml)
decoupling.condition           here: a rank-deficient G (condition inf) and a strict limit
internal_dynamics (+ .eh)      here: a limit above the design's ζ, the figure by scipy ZOH
lyapunov.constants             here and test_check_anchors.py (c_1 = 0, a tight bound)
lyapunov.trajectory.*          test_check_anchors.py (V between the bound and 2×, c_1 3×)
sampled_data                   test_checks.py (bad_design_short_horizon.toml)
lmi.robust_margin              here (margin < 1, interior test) and test_check_anchors.py
constraints.*                  test_checks.py::test_constraint_results_against_limits, here
codegen                        test_codegen_check.py
=============================  ===========================================================

The rows are computed by the runner's own row functions on a design built once
(``build_design``): ``run_checks`` itself always solves the parameter-dependent LMI
(~25 s on a loaded machine), which these rows do not need.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from scipy.signal import cont2discrete

from ehas import checks
from ehas.checks import CheckSettings, build_design, car_plant, constraint_results
from ehas.design import lyapunov as lyap
from ehas.models.params import load_preset

DATA = Path(__file__).resolve().parents[1] / "data"


@pytest.fixture(scope="module")
def default_design():
    cfg = checks.load_check_config(None)
    st = CheckSettings.quick()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return cfg, st, build_design(cfg, st)


def _zeta(eigs: np.ndarray) -> np.ndarray:
    mag = np.abs(eigs)
    return np.where(mag > 0, -eigs.real / np.maximum(mag, 1e-300), 1.0)


def _independent_worst_damping(cfg, dm) -> float:
    """ζ_min of the design-model loop by a second route: the closed-loop matrix of
    lyapunov.closed_loop_matrix (continuous) and scipy's ZOH of plant and law gain
    (sampled, λ = log z / Δt), not solvers.modes."""
    law = dm.fullcar.law
    plant = car_plant(cfg.params)
    a_cl = lyap.closed_loop_matrix(law, plant)
    x, u, q = ca.SX.sym("x", 14), ca.SX.sym("u", 4), ca.SX.sym("q", 4)
    f = plant(x, u, q)
    jac = ca.Function("j", [x, u, q], [ca.jacobian(f, x), ca.jacobian(f, u)])
    A, B = (np.asarray(m) for m in jac(0, 0, 0))
    K = np.linalg.lstsq(B, a_cl - A, rcond=None)[0]  # a_cl = A + B K, B full column rank
    dt = cfg.study.control_dt
    Ad, Bd, *_ = cont2discrete((A, B, np.eye(14), np.zeros((14, 4))), dt, method="zoh")
    z = np.linalg.eigvals(Ad + Bd @ K).astype(complex)
    lam = (np.log(np.abs(z)) + 1j * np.angle(z)) / dt
    return float(min(np.min(_zeta(np.linalg.eigvals(a_cl))), np.min(_zeta(lam))))


def test_internal_dynamics_figure_by_a_second_route_and_a_strict_limit_fails(
        default_design) -> None:
    cfg, st, dm = default_design
    row = checks._modes_check(dm, cfg, st)
    want = _independent_worst_damping(cfg, dm)
    # two computations of the same eigenvalues (CasADi Jacobians + numpy eig, and the
    # matrix exponential by two libraries): agreement to 1e-9
    assert row.passed and row.figure == pytest.approx(want, rel=1e-9)
    strict = dataclasses.replace(st, min_damping=min(1.0, want * 1.001))
    bad = checks._modes_check(dm, cfg, strict)
    assert not bad.passed and bad.figure == pytest.approx(want, rel=1e-9)
    assert "1 distinct modes" in bad.detail or "distinct modes below" in bad.detail


def test_eh_loop_modes_fail_a_limit_above_their_damping(default_design) -> None:
    cfg, st, _ = default_design
    row = checks._eh_modes_check(cfg, st)
    assert row.passed and 0.1 <= row.figure <= 1.0
    bad = checks._eh_modes_check(cfg, dataclasses.replace(st, min_damping=min(
        1.0, float(row.figure) * 1.001)))
    assert not bad.passed and bad.figure == pytest.approx(row.figure, rel=1e-12)


def test_condition_row_fails_a_limit_below_the_sampled_condition(default_design) -> None:
    cfg, st, dm = default_design
    rank, cond = checks._decoupling_checks(dm, st)
    assert rank.passed and cond.passed
    # independent: the condition number of G at rest (one point of the sampled region, so
    # a lower bound on the row's maximum over the samples)
    G0 = np.asarray(dm.fullcar.law.decoupling(np.zeros(14), np.zeros(4)))
    sv = np.linalg.svd(G0, compute_uv=False)
    assert cond.figure >= sv[0] / sv[-1] * (1 - 1e-9)
    tight = dataclasses.replace(st, cond_limit=float(cond.figure) * 0.999)
    assert not checks._decoupling_checks(dm, tight)[1].passed


def test_rank_deficient_g_fails_rank_and_condition() -> None:
    cfg = checks.load_check_config(DATA / "bad_design_singular.toml")
    st = CheckSettings(n_samples=50)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        dm = build_design(cfg, st)
    rank, cond = checks._decoupling_checks(dm, st)
    assert not rank.passed and rank.figure == 2.0
    # rank 2 of 4: the smallest singular value is round-off, condition >= 1e12
    assert not cond.passed and cond.figure > 1e12


def test_lyapunov_constants_fail_without_decay_or_with_a_tight_limit() -> None:
    ch = lyap.ChannelBound(np.eye(1), np.eye(1), 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, math.sqrt(2.0),
                           0.0, {})
    good = lyap.LyapunovBound((ch,), 1.0, 1.0, math.sqrt(2.0), np.array([1.0]), None)
    assert lyap.lyapunov_check(good).passed
    assert not lyap.lyapunov_check(dataclasses.replace(good, c1=0.0)).passed
    assert not lyap.lyapunov_check(dataclasses.replace(good, c2=math.inf)).passed
    assert not lyap.lyapunov_check(good, limit=1.41).passed  # bound sqrt(2) = 1.414
    assert lyap.lyapunov_check(good, limit=1.42).passed


def test_lmi_row_fails_below_the_design_box() -> None:
    res = lyap.RobustMargin(0.96, False, 2.0, 0.02, None, 7, "parameter-dependent")
    row = lyap.robust_lmi_check(res)
    assert not row.passed and row.figure == 0.96 and row.limit == ">= 1"
    assert lyap.robust_lmi_check(dataclasses.replace(res, scale=1.0)).passed


def test_constraint_rows_fail_one_at_a_time() -> None:
    # each limit broken alone fails only its own row (no row reads another's figure)
    params = load_preset("seed")
    st = CheckSettings()
    fmax = params.hydraulics.max_force
    good = {"max_stroke": 0.05, "max_tyre_unload_ratio": 0.8, "rms_tyre_load_ratio": 0.3,
            "max_actuator_force": 0.9 * fmax, "min_pressure_margin": 1e6}
    breaks = {"max_stroke": 0.0801, "max_actuator_force": fmax * 1.0001,
              "min_pressure_margin": -1.0}
    for scenario, tyre in (("bump", ("max_tyre_unload_ratio", 1.0)),
                           ("iso-C", ("rms_tyre_load_ratio", 1 / 3 + 1e-6))):
        for i, (key, value) in enumerate([*list(breaks.items())[:1], tyre,
                                          *list(breaks.items())[1:]]):
            rows = constraint_results({**good, key: value}, params, scenario, st)
            assert [r.passed for r in rows] == [j != i for j in range(4)], (scenario, key)
            assert rows[i].figure == value
    # limits sit exactly at the boundary values of the documentation
    at = {**good, "max_stroke": 0.08, "max_actuator_force": fmax}
    assert all(r.passed for r in constraint_results(at, params, "bump", st))
    nan = constraint_results({**good, "max_stroke": float("nan")}, params, "bump", st)
    assert not nan[0].passed and nan[0].figure == "n/a"


@pytest.mark.slow
def test_default_design_lmi_margins_are_the_documented_ones(default_design) -> None:
    """README / checks docstring: parameter-dependent s = 1.25, common s = 0.5 (bisection
    over [0, 2] at resolution 0.1).  Pinned by the four solves that decide those figures:
    feasible at the figure, infeasible at the next bisection point above it (PD: 1.3125,
    common: 0.5625).  ~60 s on a loaded 2-core machine (two 14-state, 16-vertex PD SDPs)."""
    cfg, _, dm = default_design
    ranges = dict(zip(("mass", "hydraulic_gain", "spring", "damper"),
                      CheckSettings().ranges, strict=True))

    def verts(s: float) -> list[np.ndarray]:
        return [lyap.closed_loop_matrix(dm.law, car_plant(cfg.params, v))
                for v in lyap.polytope_vertices(ranges, s)]

    assert lyap.common_lyapunov(verts(0.5))[0]
    assert not lyap.common_lyapunov(verts(0.5625))[0]
    assert lyap.parameter_dependent_lyapunov(verts(1.25))[0]
    assert not lyap.parameter_dependent_lyapunov(verts(1.3125))[0]
