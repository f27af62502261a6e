"""Open registries and studies that take blocks: a user's design enters ``compare`` and
``ehas check`` by a name registered from Python, as an object, and as a ``module:callable``
reference named in a TOML file and on the command line.

The user's designs are in ``tests/data/user_designs.py`` (a module outside ehas, put on
``sys.path`` here).  The independent expectation: ``user_designs.lqr_block`` is the
built-in LQR's gain written by the user as a CasADi block, so through the same force loop
it performs the same floating-point operations as the built-in ``lqr`` and every metric
but the wall-time one must be *equal* (bit for bit, measured; no tolerance is needed);
``zero_command_block`` on the ideal plant is the passive car, equal likewise.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from ehas import registry
from ehas.checks import run_checks
from ehas.cli import main
from ehas.config import Configuration, StudyConfig, load_config
from ehas.errors import ParameterError
from ehas.studies import compare, run_one

DATA = Path(__file__).resolve().parents[1] / "data"
WALL_TIME = "control_step_time_median"  # a wall time: never reproducible


@pytest.fixture(autouse=True)
def user_module_on_path(monkeypatch):
    monkeypatch.syspath_prepend(str(DATA))
    monkeypatch.setenv("PYTHONPATH", str(DATA))
    yield
    for name in ("user-lqr", "user-zero"):
        if name in registry.controller_names():
            registry.CONTROLLERS.unregister(name)
    sys.modules.pop("user_designs", None)


def _same(a: dict, b: dict) -> None:
    for key in a:
        if key != WALL_TIME:
            assert a[key] == b[key], key


SHORT = StudyConfig(bump_duration=0.5, processes=1)


def test_registered_name_object_and_reference_equal_the_builtin() -> None:
    import user_designs

    registry.register_controller("user-lqr", user_designs.lqr_block)
    out = compare(SHORT, controllers={"by-name": "user-lqr", "object": user_designs.lqr_block,
                                      "reference": "user_designs:lqr_block", "lqr": "lqr"},
                  scenarios=["bump"])["bump"]
    assert list(out) == ["passive", "by-name", "object", "reference", "lqr"]
    ref = out["lqr"].metrics
    assert ref["max_actuator_force"] > 100.0  # an active law, not a zero one
    for label in ("by-name", "object", "reference"):
        _same(out[label].metrics, ref)


def test_block_object_on_the_ideal_plant_and_python_block() -> None:
    import user_designs

    block = user_designs.lqr_block(SHORT, None)
    mine = run_one(block, "bump", SHORT, plant="ideal").metrics
    _same(mine, run_one("lqr@ideal", "bump", SHORT).metrics)
    assert mine["min_pressure_margin"] is None  # ideal actuators: no pressure
    zero = run_one(user_designs.zero_command_block, "bump", SHORT, plant="ideal").metrics
    _same(zero, run_one("passive", "bump", SHORT).metrics)


def test_user_scenario_registered_by_name() -> None:
    registry.register_scenario("my-bump", registry.scenario_builder("bump"))
    try:
        mine = run_one("passive", "my-bump", SHORT, duration=0.5).metrics
    finally:
        registry.SCENARIOS.unregister("my-bump")
    # a scenario other than "bump" runs at the random-road speed: 72 km/h here, so the
    # same bump is passed faster; at the bump speed it is the bump run exactly
    assert mine != run_one("passive", "bump", SHORT).metrics
    fast = run_one("passive", "bump", SHORT, speed_kmh=SHORT.iso_speed_kmh).metrics
    _same(mine, fast)


@pytest.mark.parametrize("reference, needle", [
    ("user_designs:not_a_controller", "returned a float"),
    ("user_designs:no_such_builder", "has no attribute"),
    ("no_such_module_xyz:build", "cannot import module"),
    ("user_designs:BODY_UNITS", "not callable"),
    ("nonsense", "unknown controller"),
])
def test_bad_references_name_the_field_and_the_reference(reference: str, needle: str) -> None:
    with pytest.raises(ParameterError, match=needle) as info:
        run_one(reference, "bump", SHORT)
    assert reference in str(info.value) and "controller" in str(info.value)


def test_registration_rules() -> None:
    with pytest.raises(ParameterError, match="built in"):
        registry.register_controller("lqr", lambda c, p: None)
    with pytest.raises(ParameterError, match="allowed"):
        registry.register_controller("bad:name", lambda c, p: None)
    with pytest.raises(ParameterError, match="not callable"):
        registry.register_controller("user-zero", 3)
    registry.register_controller("user-zero", lambda c, p: None)
    with pytest.raises(ParameterError, match="already registered"):
        registry.register_controller("user-zero", lambda c, p: None)
    assert registry.controller_names()[:7] == ("passive", "skyhook", "lqr", "rmpc",
                                               "rmpc-nominal", "qp-mpc", "qp-mpc-preview")


def test_reference_in_toml_enters_compare_through_the_cli(tmp_path, capsys) -> None:
    cfg = tmp_path / "mine.toml"
    cfg.write_text('[study]\ncontrollers = ["user_designs:lqr_block", "lqr"]\n'
                   'scenarios = ["bump"]\nbump_duration = 0.5\nprocesses = 1\n')
    assert load_config(cfg).study.controllers == ("user_designs:lqr_block", "lqr")
    assert main(["compare", "--config", str(cfg), "--out", str(tmp_path / "out"), "--json",
                 "--no-plots"]) == 0
    doc = json.loads(capsys.readouterr().out)
    runs = doc["scenarios"]["bump"]["controllers"]
    assert list(runs) == ["passive", "user_designs:lqr_block", "lqr"]
    _same(runs["user_designs:lqr_block"], runs["lqr"])
    assert doc["meta"]["controllers"] == ["user_designs:lqr_block", "lqr"]


def test_user_block_enters_ehas_check_by_name_and_by_toml_reference(tmp_path, capsys) -> None:
    import user_designs

    registry.register_controller("user-lqr", user_designs.lqr_block)
    # no fault rows here (their 3 s runs): they are tested in tests/ehas/test_faults.py
    short = Configuration(study=StudyConfig(bump_duration=0.5, iso_duration=1.0),
                          check_faults=())
    rows = {r.name: r for r in run_checks(short, quick=True, controller="user-lqr",
                                          codegen_check=None)}
    assert rows["controller"].passed and "CasADi law" in rows["controller"].detail
    # the row's wiring, not its numerics: the constraint figure is the metric of the same
    # run through run_one (the built-in LQR performs the same operations as the user block)
    lqr = run_one("lqr", "bump", short.study).metrics
    assert rows["constraints.bump.stroke"].figure == lqr["max_stroke"]
    assert rows["constraints.bump.force"].figure == lqr["max_actuator_force"]
    assert "internal_dynamics.eh" in rows and "derivation" not in rows
    cfg = tmp_path / "check.toml"
    cfg.write_text('[study]\nbump_duration = 0.5\niso_duration = 1.0\n'
                   '[check]\ncontroller = "user_designs:lqr_block"\n[faults]\ncheck = []\n')
    code = main(["check", "--quick", "--json", "--config", str(cfg)])
    doc = json.loads(capsys.readouterr().out)
    assert code == (0 if doc["passed"] else 1)
    by_name = {r["name"]: r for r in doc["checks"]}
    assert by_name["constraints.bump.stroke"]["figure"] == lqr["max_stroke"]
    assert by_name["codegen"]["passed"], by_name["codegen"]["detail"]
