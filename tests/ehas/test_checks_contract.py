"""The decision and output functions of the ``ehas check`` runner (ehas/checks.py), each on
an input whose right answer is known without the runner: a decoupling matrix whose
condition number is known in closed form at every sampled state, Chen's error-dynamics
roots of ρ = 1, 2 (−3/(2T) and −5/(4T) ± j…, docs/theory/equations.md §4), the box
coordinates of the interior LMI test at the box's corners and centre, and the exact text
and JSON of the table.  No design is derived here (each test < 0.1 s): the rows of a real
design are in test_checks.py and test_check_rows_fail.py.
"""

from __future__ import annotations

import dataclasses
import json
import math
from types import SimpleNamespace

import casadi as ca
import numpy as np
import pytest

from ehas import checks
from ehas.checks import CheckResult, CheckSettings, format_table, to_json
from ehas.config import Configuration, StudyConfig
from ehas.design.fullcar.rmpc import FullCarDesign
from ehas.design.lie import ControlAffineSystem
from ehas.design.rmpc import derive_rmpc
from ehas.errors import ParameterError
from ehas.models.params import load_preset
from ehas.models.vehicle import FullCar


def test_expected_degree_at_the_force_and_force_rate_levels() -> None:
    for name, force in (("z", 2), ("theta", 2), ("deflection_1", 2), ("z_acc", 0),
                        ("force_2", 0)):
        assert checks._expected_degree(name) == force
        assert checks._expected_degree(name, "force") == force
        assert checks._expected_degree(name, "force-rate") == force + 1


def _degrees(got: tuple[int, ...], outputs: tuple[str, ...], declared=None, level="force"):
    cfg = SimpleNamespace(design=SimpleNamespace(outputs=outputs, level=level),
                          declared_degrees=declared)
    dm = SimpleNamespace(fullcar=SimpleNamespace(relative_degrees=got))
    return checks._degrees_check(cfg, dm)


def test_degrees_row_compares_with_the_expected_or_declared_degrees() -> None:
    ok = _degrees((2, 0), ("z", "z_acc"))
    assert ok == CheckResult("relative_degrees", True, "2,0", "= 2,0", "all as designed")
    bad = _degrees((3, 1), ("z", "z_acc"))
    assert not bad.passed and bad.figure == "3,1" and bad.limit == "= 2,0"
    assert bad.detail == "z: 3 (designed 2); z_acc: 1 (designed 0)"
    assert _degrees((3, 1), ("z", "z_acc"), level="force-rate").passed
    declared = _degrees((2, 2), ("z", "theta"), declared=(2, 3))
    assert not declared.passed and declared.limit == "= 2,3"
    assert declared.detail == "theta: 2 (designed 3)"


def _decoupling_design(entry: ca.SX, x: ca.SX, q: ca.SX, m: int, nu: int,
                       region: tuple[np.ndarray, np.ndarray]) -> SimpleNamespace:
    law = SimpleNamespace(decoupling=ca.Function("G", [x, q], [entry]), n_x=x.numel(),
                          n_outputs=m, n_u=nu)
    return SimpleNamespace(fullcar=SimpleNamespace(law=law), region=region)


def test_condition_row_is_the_worst_sampled_condition_number() -> None:
    # G(x, q) = 3 diag(1, 2 + x_0 + q_0): singular values 3 and 3 (2 + x_0 + q_0), so the
    # condition number at a sample is 2 + x_0 + q_0; the worst is the largest sampled one
    x, q = ca.SX.sym("x", 2), ca.SX.sym("q", 1)
    g = 3 * ca.diag(ca.vertcat(1, 2 + x[0] + q[0]))
    lo, hi = np.array([-1.0, -5.0, 0.25]), np.array([1.0, 5.0, 0.25])
    dm = _decoupling_design(g, x, q, 2, 2, (lo, hi))
    st = CheckSettings(n_samples=40, seed=3)
    rank, cond = checks._decoupling_checks(dm, st)
    pts = lo + (hi - lo) * np.random.default_rng(3).random((40, 3))  # the documented draw
    worst = float(np.max(2.0 + pts[:, 0] + pts[:, 2]))
    assert worst > 2.5  # the samples spread over x_0
    assert cond.figure == pytest.approx(worst, rel=1e-12)
    assert cond.name == "decoupling.condition"
    assert cond.passed and cond.limit == "<= 1e+06"
    assert cond.detail == "largest condition number of G over 40 sampled states"
    assert rank == CheckResult("decoupling.rank", True, 2.0, "= 2",
                               "smallest rank of G (2x2) over 40 sampled states")
    tight = checks._decoupling_checks(dm, dataclasses.replace(st, cond_limit=worst * 0.999))[1]
    assert not tight.passed and tight.limit == f"<= {worst * 0.999:g}"
    at = checks._decoupling_checks(dm, dataclasses.replace(st, cond_limit=worst))[1]
    assert at.passed  # the limit is inclusive
    # a condition number below 2 everywhere is reported as it is (1.5 here)
    flat = _decoupling_design(ca.diag(ca.vertcat(2, 3 + 0 * x[0])), x, q, 2, 2, (lo, hi))
    assert checks._decoupling_checks(flat, st)[1].figure == pytest.approx(1.5, rel=1e-12)


def test_rank_row_finds_a_sample_where_g_loses_rank() -> None:
    # G = [[1, 0, 0], [0, x_0, 0]] (2x3): rank 2 except at x_0 = 0; a region pinned at
    # x_0 = 0 gives rank 1 and an infinite condition number
    x, q = ca.SX.sym("x", 1), ca.SX.sym("q", 1)
    g = ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, x[0], 0))
    st = CheckSettings(n_samples=5)
    zero = _decoupling_design(g, x, q, 2, 3, (np.zeros(2), np.zeros(2)))
    rank, cond = checks._decoupling_checks(zero, st)
    assert not rank.passed and rank.figure == 1.0 and rank.limit == "= 2"
    assert rank.detail == "smallest rank of G (2x3) over 5 sampled states"
    assert not cond.passed and cond.figure == math.inf
    full = _decoupling_design(g, x, q, 2, 3, (np.array([2.0, 0.0]), np.array([4.0, 0.0])))
    rank, cond = checks._decoupling_checks(full, st)
    assert rank.passed and rank.figure == 2.0
    assert 2.0 <= cond.figure <= 4.0  # sigma = (1, x_0): condition x_0 in [2, 4]
    allzero = _decoupling_design(ca.SX.zeros(2, 3) * x[0], x, q, 2, 3,
                                 (np.zeros(2), np.zeros(2)))
    rank, cond = checks._decoupling_checks(allzero, st)
    assert rank.figure == 0.0 and cond.figure == math.inf  # G = 0: rank 0, not 0/0
    # numpy's rank tolerance sv_max max(m, n) eps: 3e-16 next to 1 is round-off
    tiny = _decoupling_design(ca.diag(ca.vertcat(1, 3e-16 + 0 * x[0])), x, q, 2, 2,
                              (np.zeros(2), np.zeros(2)))
    g = np.diag([1.0, 3e-16])
    assert checks._decoupling_checks(tiny, st)[0].figure == np.linalg.matrix_rank(g) == 1


def test_hurwitz_row_adds_the_declared_degrees_chen_roots(monkeypatch) -> None:
    derived = CheckResult("hurwitz", True, -10.0, "< 0 [1/s]", "derived")
    the_law = object()

    def fake(law):
        assert law is the_law  # the derived law is the one checked
        return derived

    monkeypatch.setattr(checks.lyap, "hurwitz_check", fake)
    dm = SimpleNamespace(fullcar=SimpleNamespace(law=the_law))

    def cfg(declared):
        return SimpleNamespace(declared_degrees=declared,
                               design=SimpleNamespace(control_order=0, horizon=0.2))

    assert checks._hurwitz_check(cfg(None), dm) is derived
    # rho = 1: s + 3/(2T) (root -7.5 1/s); rho = 2: s^2 + 5/(2T) s + 10/(3T^2), real part
    # -5/(4T) = -6.25 1/s; rho = 0 has no error dynamics
    row = checks._hurwitz_check(cfg((0, 1, 2)), dm)
    assert row.passed and row.name == "hurwitz" and row.limit == "< 0 [1/s]"
    assert row.figure == pytest.approx(-6.25, rel=1e-12)
    assert row.detail == ("designed (rho, r) = (0,1,2, 0), T = 0.2 s: largest real part "
                          "-6.25 1/s; derived law: derived")
    assert checks._hurwitz_check(cfg((1,)), dm).figure == pytest.approx(-7.5, rel=1e-12)
    # the derived law's figure wins when it is the larger
    monkeypatch.setattr(checks.lyap, "hurwitz_check",
                        lambda law: dataclasses.replace(derived, figure=-1.0))
    assert checks._hurwitz_check(cfg((1, 2)), dm).figure == -1.0
    # Chen's law with r = 0 is not Hurwitz for rho >= 5 (the bad_design_rho5 case)
    bad = checks._hurwitz_check(cfg((2, 5)), dm)
    assert not bad.passed and bad.figure > 0
    monkeypatch.setattr(checks.lyap, "hurwitz_check",
                        lambda law: dataclasses.replace(derived, passed=False))
    assert not checks._hurwitz_check(cfg((1, 2)), dm).passed


def test_box_coordinates_are_affine_in_the_inverse_mass() -> None:
    ranges = {"mass": 0.3, "hydraulic_gain": 0.2, "spring": 0.2, "damper": 0.2}
    s = 0.5
    lo = {k: 1.0 - s * r for k, r in ranges.items()}
    hi = {k: 1.0 + s * r for k, r in ranges.items()}
    assert checks._box_coordinates(lo, ranges, s) == pytest.approx([-1, -1, -1, -1])
    assert checks._box_coordinates(hi, ranges, s) == pytest.approx([1, 1, 1, 1])
    # the centre of the box in 1/m, not in m: 1/f = (1/0.85 + 1/1.15) / 2
    centre = {"mass": 2.0 / (1 / 0.85 + 1 / 1.15), "hydraulic_gain": 1.0, "spring": 1.0,
              "damper": 1.05}
    assert checks._box_coordinates(centre, ranges, s) == pytest.approx([0, 0, 0, 0.5],
                                                                       abs=1e-12)
    # at m = 1 the mass coordinate is not 0: (1/0.85 - 1) / (1/0.85 - 1/1.15) * 2 - 1
    one = checks._box_coordinates({**centre, "mass": 1.0}, ranges, s)[0]
    assert one == pytest.approx(2 * (1 / 0.85 - 1) / (1 / 0.85 - 1 / 1.15) - 1, rel=1e-12)
    assert one == pytest.approx(0.15, rel=1e-12)  # = 0.15 · 1.15 / 0.3 · 2 − 1


def test_lmi_coordinates_express_held_forces_in_kilonewtons() -> None:
    law = SimpleNamespace(nominal=SimpleNamespace(n_x=18))
    sc, solver = checks._lmi_coordinates(SimpleNamespace(law=law, extended=True))
    assert solver == "SCS"
    np.testing.assert_array_equal(np.diag(sc), [1.0] * 14 + [1e-3] * 4)
    assert np.count_nonzero(sc - np.diag(np.diag(sc))) == 0
    sc, solver = checks._lmi_coordinates(SimpleNamespace(law=law, extended=False))
    assert solver == "CLARABEL"
    np.testing.assert_array_equal(sc, np.eye(18))
    # a nominal law (RMPCLaw) has its own state count: a double integrator, 2 states
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u")
    rmpc = derive_rmpc(ControlAffineSystem.from_dynamics(x, u, ca.vertcat(x[1], u), x[0]), 0.2)
    sc, _ = checks._lmi_coordinates(SimpleNamespace(law=rmpc, extended=False))
    np.testing.assert_array_equal(sc, np.eye(2))


def test_car_plant_factors_are_validated_and_scale_springs_and_dampers() -> None:
    params = load_preset("seed")
    for bad, match in (({"inertia": 1.1}, "unknown key 'inertia'"),
                       ({"mass": 0.0}, r"factors\['mass'\]: got 0.0"),
                       ({"spring": -1.0}, r"factors\['spring'\]"),
                       ({"damper": math.nan}, r"factors\['damper'\]")):
        with pytest.raises(ParameterError, match=match):
            checks.car_plant(params, bad)
    # a second route: the car with its springs and dampers scaled by hand
    veh = params.vehicle
    scaled = dataclasses.replace(veh, spring_stiffness=tuple(1.2 * k for k in
                                                             veh.spring_stiffness),
                                 damping=tuple(0.9 * c for c in veh.damping),
                                 sprung_mass=1.1 * veh.sprung_mass)
    car = FullCar(scaled)
    rng = np.random.default_rng(1)
    x, u, q = rng.normal(size=14) * 0.01, rng.normal(size=4) * 100, rng.normal(size=4) * 0.01
    rhs = ca.Function("f", [car.x, car.u, car.q], [car.rhs(car.x, car.u, car.q)])
    want = np.asarray(rhs(x, 1.3 * u, q)).ravel()  # the gain scales the delivered force
    f = checks.car_plant(params, {"spring": 1.2, "damper": 0.9, "mass": 1.1,
                                  "hydraulic_gain": 1.3})
    got = np.asarray(f(x, u, q)).ravel()
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    nominal = np.asarray(checks.car_plant(params)(x, u, q)).ravel()
    assert np.max(np.abs(nominal - got)) > 1e-3  # the factors do act
    assert f.name() == "car_plant"
    assert f.name_in() == ["x", "U", "q"] and f.name_out() == ["xdot"]
    # without factors, or with some: the others are 1 (the car as given)
    car0 = FullCar(veh)
    rhs0 = ca.Function("f0", [car0.x, car0.u, car0.q], [car0.rhs(car0.x, car0.u, car0.q)])
    np.testing.assert_allclose(nominal, np.asarray(rhs0(x, u, q)).ravel(), rtol=1e-12,
                               atol=1e-12)
    only = np.asarray(checks.car_plant(params, {"hydraulic_gain": 1.3})(x, u, q)).ravel()
    np.testing.assert_allclose(only, np.asarray(rhs0(x, 1.3 * u, q)).ravel(), rtol=1e-12,
                               atol=1e-12)


def test_runs_skipped_row_fails_and_says_why() -> None:
    row = checks._runs_skipped()
    assert row.name == "constraints" and row.passed is False and row.figure == "n/a"
    assert row.limit == "runs within limits"
    assert row.detail == ("not run: [study] plant_dt is outside RK4's stability region "
                          "(integrator.rk4); a run would diverge, whatever the controller")


def test_as_config_accepts_each_documented_kind(tmp_path) -> None:
    path = tmp_path / "c.toml"
    path.write_text("[design]\nhorizon = 0.3\n")
    for given_path in (path, str(path)):
        assert checks._as_config(given_path, None, None).design.horizon == 0.3
    params = load_preset("seed")
    study = StudyConfig(params=params)
    from_study = checks._as_config(study, None, None)
    assert isinstance(from_study, Configuration) and from_study.study is study
    from_params = checks._as_config(params, None, None)
    assert from_params.params is params and from_params.robust is True
    given = Configuration(study)
    assert checks._as_config(given, None, None) is given
    assert checks._as_config(None, None, None).source == "defaults"
    assert checks._as_config(given, None, False).robust is False
    assert checks._as_config(given, None, True).robust is True
    design = dataclasses.replace(given.design, horizon=0.3)
    assert checks._as_config(given, design, None).design.horizon == 0.3
    with pytest.raises(ParameterError, match="^config: got int; allowed: CheckConfig, "
                                             "StudyConfig, SuspensionParams, a path or None$"):
        checks._as_config(42, None, None)
    with pytest.raises(ParameterError, match="design: got str; allowed: FullCarDesign"):
        checks._as_config(given, "default", None)
    spool = dataclasses.replace(given, design=dataclasses.replace(given.design, level="spool"))
    with pytest.raises(ParameterError, match=r"^design.level: got 'spool'; allowed: 'force' "
                       r"or 'force-rate' \(the checks analyse a law that decides forces\)$"):
        checks._as_config(spool, None, None)
    assert isinstance(checks._as_config(given, FullCarDesign(), None).design, FullCarDesign)


def test_figure_text_switches_to_exponent_outside_1e_3_to_1e5() -> None:
    assert checks._figure_text(0.0) == "0"  # zero is not printed with an exponent
    cases = {0: "0", 0.5: "0.5", 1e-3: "0.001", -1e-3: "-0.001",
             9.99e-4: "9.990e-04", 1234.56: "1235", 99990.0: "9.999e+04",
             1e5: "1.000e+05", -2e5: "-2.000e+05", 3.0e-7: "3.000e-07", "n/a": "n/a"}
    for figure, text in cases.items():
        assert checks._figure_text(figure) == text, figure


def _rows() -> list[CheckResult]:
    return [CheckResult("derivation", True, 1234.0, "a law", "ok"),
            CheckResult("codegen", False, 2.5e-9, "<= 1e-12 relative", "bad"),
            CheckResult("x", True, "n/a", "-", "")]


def test_format_table_aligns_columns_and_counts_the_failures() -> None:
    # widths: the longest entry of each column (status 4, name 10, figure 9, limit 17);
    # figures right-aligned, 4 significant digits or an exponent outside [1e-3, 1e5)
    assert format_table(_rows()).splitlines() == [
        "      check          figure  limit              detail",
        "PASS  derivation       1234  a law              ok",
        "FAIL  codegen     2.500e-09  <= 1e-12 relative  bad",
        "PASS  x                 n/a  -                  ",
        "2 passed, 1 failed"]


def test_to_json_is_strict_and_counts_the_failures() -> None:
    rows = [*_rows(), CheckResult("i", False, -math.inf, "", ""),
            CheckResult("n", False, math.nan, "", ""),
            CheckResult("p", True, math.inf, "", ""),
            CheckResult("f", np.True_, np.float64(0.25), "<= 1", "d")]
    doc = to_json(rows)
    assert doc["passed"] is False and doc["n_passed"] == 4 and doc["n_failed"] == 3
    assert [c["figure"] for c in doc["checks"]] == [1234.0, 2.5e-9, "n/a", "-inf", "nan",
                                                    "inf", 0.25]
    assert doc["checks"][6] == {"name": "f", "passed": True, "figure": 0.25, "limit": "<= 1",
                                "detail": "d"}
    assert type(doc["checks"][6]["passed"]) is bool and type(doc["checks"][6]["figure"]) is float
    json.dumps(doc, allow_nan=False)
    ok = to_json([CheckResult("a", True, 1.0, "", "")])
    assert ok == {"passed": True, "n_passed": 1, "n_failed": 0,
                  "checks": [{"name": "a", "passed": True, "figure": 1.0, "limit": "",
                              "detail": ""}]}
