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
internal_dynamics (+ .eh)      here: a limit above the design's ζ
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
import itertools
import math
import warnings
from pathlib import Path

import numpy as np
import pytest

from ehas import checks
from ehas.checks import CheckSettings, build_design, constraint_results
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


def test_internal_dynamics_fails_a_limit_above_its_damping(default_design) -> None:
    """The design-model modes row fails a limit just above its own worst ζ.  (A second
    route to the figure, scipy's ZOH of the 14-state loop, was written for the
    displacement design and no longer applies to the force-rate default with held-force
    states; see the report of branch suite.)"""
    cfg, st, dm = default_design
    row = checks._modes_check(dm, cfg, st)
    assert row.passed and 0.1 <= row.figure <= 1.0
    strict = dataclasses.replace(st, min_damping=min(1.0, float(row.figure) * 1.001))
    bad = checks._modes_check(dm, cfg, strict)
    assert not bad.passed and bad.figure == pytest.approx(row.figure, rel=1e-12)
    assert "distinct modes below" in bad.detail


def test_eh_loop_modes_fail_a_limit_above_their_damping(default_design) -> None:
    cfg, st, dm = default_design
    row = checks._eh_modes_check(cfg, dm.nominal, st)
    assert row.passed and 0.1 <= row.figure <= 1.0
    bad = checks._eh_modes_check(cfg, dm.nominal, dataclasses.replace(st, min_damping=min(
        1.0, float(row.figure) * 1.001)))
    assert not bad.passed and bad.figure == pytest.approx(row.figure, rel=1e-12)


def test_condition_row_fails_a_limit_below_the_sampled_condition(default_design) -> None:
    cfg, st, dm = default_design
    rank, cond = checks._decoupling_checks(dm, st)
    assert rank.passed and cond.passed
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


DEFAULT_PD_MARGIN = 1.1875
"""The default design's parameter-dependent LMI margin: the bisection over [0, 2] at
resolution 0.1 (``CheckSettings``) ends feasible at 1.1875, infeasible at 1.25 (the
force-lag tuning; the ideal-force tuning ended at 1.0625)."""
DEFAULT_COMMON_MARGIN = 0.5
"""Its common quadratic margin: feasible at 0.5, infeasible at 0.5625."""
VERTEX_INSTABILITY_SCALE = 1.743
"""The scale where a vertex of the box first loses stability (measured 1.7426 by a
bisection of the vertices' spectral abscissa to 1e-4; 1.6550 for the ideal-force tuning):
no Lyapunov function of any kind exists beyond it, so it bounds both margins from above."""


def _abscissa(mats: list[np.ndarray]) -> float:
    return max(float(np.max(np.linalg.eigvals(a).real)) for a in mats)


@pytest.mark.slow
def test_default_design_lmi_margins_are_the_documented_ones(default_design) -> None:
    """docs/howto/reading-check.md and docs/design/rmpc-paper.md: parameter-dependent
    s = 1.19, common s = 0.5, for the default force-rate design (18 states, SCS in kN
    coordinates as the runner solves it).  Pinned by the four solves that decide the
    bisection's figures: feasible at the figure, infeasible at the next bisection point
    above it.  Cross-checks that do not rest on the solver's verdict: the certificates at
    the figures checked by numpy (common: at the vertices, which proves the box by
    convexity; parameter-dependent: at the vertices and at 16 random interior points with
    A from the model), and the vertex eigenvalues, stable at the figures and unstable
    beyond 1.745, which bounds any margin from above.  ~4 min on a loaded 2-core machine
    (two 18-state, 16-vertex parameter-dependent SDPs)."""
    cfg, _, dm = default_design
    settings = CheckSettings()
    verts = checks._vertex_matrices(dm, cfg, settings)
    _, solver = checks._lmi_coordinates(dm)
    tol = settings.lmi_tol
    # at these settings the bisection stops at a bracket of 1/16 (four halvings of [0, 1]
    # or [1, 2]): the next point above each figure is 0.0625 higher
    assert settings.lmi_s_max == 2.0 and tol == 0.1
    # upper bound independent of any LMI: a vertex is unstable just beyond 1.743
    assert _abscissa(verts(VERTEX_INSTABILITY_SCALE - 0.002)) < 0.0
    assert _abscissa(verts(VERTEX_INSTABILITY_SCALE + 0.002)) > 0.0
    assert DEFAULT_COMMON_MARGIN <= DEFAULT_PD_MARGIN < VERTEX_INSTABILITY_SCALE

    at = verts(DEFAULT_COMMON_MARGIN)
    ok, P, _ = lyap.common_lyapunov(at, solver=solver)
    assert ok
    P = 0.5 * (P + P.T)
    assert np.min(np.linalg.eigvalsh(P)) > 0
    assert all(np.max(np.linalg.eigvalsh(a.T @ P + P @ a)) < 0 for a in at)
    assert not lyap.common_lyapunov(verts(DEFAULT_COMMON_MARGIN + 0.0625), solver=solver)[0]

    at = verts(DEFAULT_PD_MARGIN)
    ok, parts, _ = lyap.parameter_dependent_lyapunov(at, solver=solver)
    assert ok
    signs = list(itertools.product((-1.0, 1.0), repeat=4))
    for a, sigma in zip(at, signs, strict=True):
        p = lyap.lyapunov_matrix_at(parts, sigma)
        p = 0.5 * (p + p.T)
        assert np.min(np.linalg.eigvalsh(p)) > 0
        assert np.max(np.linalg.eigvalsh(a.T @ p + p @ a)) < 0
    margin = lyap.RobustMargin(DEFAULT_PD_MARGIN, True, 2.0, tol, parts, 1,
                               "parameter-dependent")
    worst_l, worst_p = checks._interior_test(dm, cfg, dataclasses.replace(
        settings, lmi_interior_samples=16), margin)
    assert worst_l < 0.0 and worst_p > 0.0
    assert not lyap.parameter_dependent_lyapunov(verts(DEFAULT_PD_MARGIN + 0.0625),
                                                 solver=solver)[0]
    # the documentation quotes these figures
    docs = Path(__file__).resolve().parents[2] / "docs"
    row = next(ln for ln in (docs / "howto" / "reading-check.md").read_text().splitlines()
               if ln.startswith("PASS  lmi.robust_margin"))
    assert f"{DEFAULT_PD_MARGIN:.4g}" in row and f"s = {DEFAULT_PD_MARGIN:.3g}" in row
    assert f"s = {DEFAULT_PD_MARGIN:.3g}" in (docs / "design" / "rmpc-paper.md").read_text()
    text = (docs / "howto" / "reading-check.md").read_text()
    assert f"a common quadratic one only up to s = {DEFAULT_COMMON_MARGIN:.3g}" in text
