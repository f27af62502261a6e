"""``compare`` results equal the results from before the workbench refactor.

The fixture ``tests/data/compare_before.json`` holds every metric of ``ehas compare --json``
(default configuration: 13 controllers on the bump and ISO-C) at the commit before the
registries, the configuration reader and the design cache (bbc48a8), less the wall-time
metric ``control_step_time_median``.

Tolerance: none; the figures must be *equal*.  The runs are deterministic (fixed seeds,
fixed-step RK4, the same CasADi expressions compiled by the same compiler, OSQP with the
same settings and warm starts), so a refactor of the workbench that changes any bit of a
figure has changed what is computed.  Measured at the refactor: all 364 figures equal bit
for bit.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ehas import registry
from ehas.config import StudyConfig
from ehas.design.fullcar.baselines import LQR, Skyhook
from ehas.design.fullcar.rmpc import RMPCController
from ehas.design.fullcar.rmpc_paper import displacement_design
from ehas.studies import compare

FIXTURE = json.loads((Path(__file__).resolve().parents[1] / "data" /
                      "compare_before.json").read_text(encoding="utf-8"))
WALL_TIME = "control_step_time_median"


def _assert_equal(scenario: str, controllers: list[str], outcomes: dict) -> None:
    before = FIXTURE["scenarios"][scenario]["controllers"]
    for name in controllers:
        got = outcomes[scenario][name].metrics
        want = before[name]
        # every metric of then is still there (metrics added since, e.g. the limit flags,
        # have no figure from before to equal)
        assert set(want) <= set(got), (name, set(want) - set(got))
        for key, value in want.items():
            assert got[key] == value, (scenario, name, key, got[key], value)


# The paper-RMPC issue changed the defaults of ``skyhook`` (tuned gain), ``lqr`` (tuned
# weights) and ``rmpc``/``rmpc-nominal`` (the force-rate design); the fixture holds the
# figures of the previous defaults, which stay available and are registered here under
# their own names, so that the refactor is still compared bit for bit.
_BEFORE = {
    "skyhook-before": lambda config, plant: Skyhook(config.params),
    "lqr-before": lambda config, plant: LQR(config.params, sample_time=config.control_dt),
    "rmpc-before": lambda config, plant: RMPCController(
        config.params, robust=True, sample_time=config.control_dt,
        design=displacement_design()),
    "rmpc-nominal-before": lambda config, plant: RMPCController(
        config.params, robust=False, sample_time=config.control_dt,
        design=displacement_design()),
}


@pytest.fixture
def before_names():
    for name, builder in _BEFORE.items():
        registry.register_controller(name, builder, replace=True)
    yield
    for name in _BEFORE:
        registry.CONTROLLERS.unregister(name)


def test_bump_law_controllers_equal_the_pre_refactor_figures(before_names) -> None:
    names = ["skyhook-before", "lqr-before", "rmpc-before", "rmpc-nominal-before@ideal"]
    out = compare(StudyConfig(processes=1), controllers=names, scenarios=["bump"])
    renamed = {"bump": {n.replace("-before", ""): o for n, o in out["bump"].items()}}
    _assert_equal("bump", ["passive", "skyhook", "lqr", "rmpc", "rmpc-nominal@ideal"],
                  renamed)


@pytest.mark.slow
def test_full_compare_equals_the_pre_refactor_figures() -> None:
    # the controllers whose defaults the paper-RMPC issue did not change
    config = StudyConfig()
    assert list(config.controllers) == FIXTURE["meta"]["controllers"]
    # the default scenarios have grown since (bump-paper, the paper-RMPC issue): the
    # fixture's own two are run, in their order
    scenarios = FIXTURE["meta"]["scenarios"]
    assert scenarios == ["bump", "iso-C"] and set(scenarios) <= set(config.scenarios)
    out = compare(config, scenarios=scenarios)
    changed = ("skyhook", "lqr", "rmpc")
    for scenario in scenarios:
        # the QP-MPC changed on purpose after the refactor (issue #13: actuator-aware model,
        # its own weights, DAQP; docs/design/qp-mpc.md); skyhook, lqr and rmpc too (the
        # paper-RMPC issue: docs/design/rmpc-paper.md)
        same = [n for n in FIXTURE["scenarios"][scenario]["controllers"]
                if not n.split("@")[0].startswith(changed + ("qp-mpc",))]
        _assert_equal(scenario, same, out)
