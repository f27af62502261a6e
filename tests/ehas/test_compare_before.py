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

from ehas.config import StudyConfig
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


def test_bump_law_controllers_equal_the_pre_refactor_figures() -> None:
    names = ["skyhook", "lqr", "rmpc", "rmpc-nominal@ideal"]
    out = compare(StudyConfig(processes=1), controllers=names, scenarios=["bump"])
    _assert_equal("bump", ["passive", *names], out)


@pytest.mark.slow
def test_full_compare_equals_the_pre_refactor_figures() -> None:
    config = StudyConfig()
    assert list(config.controllers) == FIXTURE["meta"]["controllers"]
    assert list(config.scenarios) == FIXTURE["meta"]["scenarios"]
    out = compare(config)
    for scenario in config.scenarios:
        # the QP-MPC changed on purpose after the refactor (issue #13: actuator-aware model,
        # its own weights, DAQP); its figures are in docs/design/qp-mpc.md
        names = [n for n in FIXTURE["scenarios"][scenario]["controllers"]
                 if not n.startswith("qp-mpc")]
        _assert_equal(scenario, names, out)
