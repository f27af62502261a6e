"""ehas.limits, row by row: which limit each run breaks, the limit and detail texts the
check table prints, and which reference the bump's road-holding limit uses.

The expectations are the documented limits (docs/conventions.md, ``ehas check``'s
``constraints.*`` rows): stroke <= 0.08 m, bump unloading < 1 (or <= 1.1 x passive's), random
road RMS tyre load <= 1/3 of static, force <= A_p P_s (computed here from the preset's
piston area and supply pressure), pressure margin > 0, no pressure clip.  Figures sit at,
just inside and just outside each limit, so a relation moved by one step (``<=`` to ``<``)
or a limit changed by a factor fails.
"""

from __future__ import annotations

import dataclasses

import pytest

from ehas.config import CheckSettings
from ehas.limits import (
    LIMIT_NAMES,
    check_limits,
    constraint_results,
    describe_broken,
    mark_limits,
)
from ehas.models.params import load_preset

PARAMS = load_preset("seed")
FMAX = PARAMS.hydraulics.piston_area * PARAMS.hydraulics.supply_pressure  # A_p P_s [N]
ST = CheckSettings()
GOOD = {"max_stroke": 0.05, "max_tyre_unload_ratio": 0.8, "rms_tyre_load_ratio": 0.3,
        "max_actuator_force": 0.5 * FMAX, "min_pressure_margin": 2e6, "clip_count": 0}


def test_rows_name_limit_and_detail_of_each_quantity_on_the_bump() -> None:
    rows = constraint_results(GOOD, PARAMS, "bump", ST)
    assert [r.name for r in rows] == ["constraints.bump.stroke", "constraints.bump.tyre_load",
                                      "constraints.bump.force",
                                      "constraints.bump.pressure_margin"]
    assert all(r.passed for r in rows)
    assert [r.figure for r in rows] == [0.05, 0.8, 0.5 * FMAX, 2e6]
    # without the passive run the bump's unloading must stay below 1 (strictly)
    assert [r.limit for r in rows] == ["<= 0.08 m", "< 1 -", f"<= {FMAX:.4g} N", "> 0 Pa"]
    assert [r.detail for r in rows] == ["max_stroke = 0.05 m", "max_tyre_unload_ratio = 0.8 -",
                                        f"max_actuator_force = {0.5 * FMAX:.4g} N",
                                        "min_pressure_margin = 2e+06 Pa"]


def test_random_road_row_reads_the_rms_and_reports_the_largest_unloading() -> None:
    rows = constraint_results(GOOD, PARAMS, "iso-C", ST)
    tyre = rows[1]
    assert tyre.name == "constraints.iso-C.tyre_load" and tyre.figure == 0.3
    assert tyre.limit == "<= 0.3333 -"
    assert tyre.detail == "rms_tyre_load_ratio = 0.3 -; largest unloading 0.8"
    # only the tyre row carries the unloading; the others are their own metric alone
    assert rows[0].detail == "max_stroke = 0.05 m"
    assert rows[2].detail == f"max_actuator_force = {0.5 * FMAX:.4g} N"
    without = {k: v for k, v in GOOD.items() if k != "max_tyre_unload_ratio"}
    assert constraint_results(without, PARAMS, "iso-C", ST)[1].detail == \
        "rms_tyre_load_ratio = 0.3 -"


@pytest.mark.parametrize(("value", "passes"), [(1 / 3 - 1e-9, True), (1 / 3, True),
                                               (1 / 3 + 1e-9, False)])
def test_random_road_limit_is_one_third_inclusive(value: float, passes: bool) -> None:
    row = constraint_results({**GOOD, "rms_tyre_load_ratio": value}, PARAMS, "iso-D", ST)[1]
    assert row.passed is passes


def test_bump_road_holding_against_passive_is_inclusive_at_1_1_times() -> None:
    passive = {"max_tyre_unload_ratio": 0.5}
    at = constraint_results({**GOOD, "max_tyre_unload_ratio": 0.55}, PARAMS, "bump", ST,
                            passive)[1]
    assert at.passed and at.limit == "<= 0.55 -"  # 1.1 x 0.5
    over = constraint_results({**GOOD, "max_tyre_unload_ratio": 0.5501}, PARAMS, "bump-paper",
                              ST, passive)[1]
    assert not over.passed and over.name == "constraints.bump-paper.tyre_load"
    # without passive: < 1; a passive run without the figure counts as none
    for ref in (None, {"max_tyre_unload_ratio": None}):
        assert not constraint_results({**GOOD, "max_tyre_unload_ratio": 1.0}, PARAMS, "bump",
                                      ST, ref)[1].passed
        assert constraint_results({**GOOD, "max_tyre_unload_ratio": 0.999}, PARAMS, "bump",
                                  ST, ref)[1].passed


def test_settings_move_the_limits() -> None:
    st = dataclasses.replace(ST, stroke_limit=0.04, bump_tyre_factor=2.0, tyre_rms_limit=0.25)
    rows = constraint_results(GOOD, PARAMS, "bump", st, {"max_tyre_unload_ratio": 0.41})
    assert not rows[0].passed and rows[0].limit == "<= 0.04 m"
    assert rows[1].passed and rows[1].limit == "<= 0.82 -"  # 2 x 0.41 >= 0.8
    iso = constraint_results(GOOD, PARAMS, "iso-C", st)[1]
    assert not iso.passed and iso.limit == "<= 0.25 -"


def test_force_and_pressure_at_their_boundaries() -> None:
    at = constraint_results({**GOOD, "max_actuator_force": FMAX}, PARAMS, "bump", ST)[2]
    assert at.passed
    assert not constraint_results({**GOOD, "max_actuator_force": FMAX * (1 + 1e-9)}, PARAMS,
                                  "bump", ST)[2].passed
    zero = constraint_results({**GOOD, "min_pressure_margin": 0.0}, PARAMS, "bump", ST)[3]
    assert not zero.passed  # the margin must stay strictly positive
    assert constraint_results({**GOOD, "min_pressure_margin": 1e-3}, PARAMS, "bump",
                              ST)[3].passed


def test_missing_or_non_finite_metric_fails_its_row_with_its_limit() -> None:
    rows = constraint_results({**GOOD, "max_stroke": None, "max_actuator_force": float("inf")},
                              PARAMS, "bump", ST)
    assert rows[0].passed is False and rows[0].figure == "n/a"
    assert rows[0].limit == "<= 0.08 m"
    assert rows[0].detail == "max_stroke not available for this run"
    assert not rows[2].passed and rows[2].figure == "n/a"
    assert rows[2].limit == f"<= {FMAX:g} N"
    assert rows[1].passed and rows[3].passed  # the others are judged as usual


def test_zero_demand_figure_is_added_to_each_detail() -> None:
    zero = {"max_stroke": 0.07, "min_pressure_margin": 1e6}
    rows = constraint_results(GOOD, PARAMS, "bump", ST, zero_demand=zero)
    assert rows[0].detail == "max_stroke = 0.05 m; the actuators with zero force demand: 0.07 m"
    assert rows[1].detail == "max_tyre_unload_ratio = 0.8 -"  # no zero-demand figure
    assert rows[3].detail.endswith("zero force demand: 1e+06 Pa")


def test_check_limits_names_each_broken_limit_in_order_with_its_words() -> None:
    m = {**GOOD, "max_stroke": 0.09, "min_pressure_margin": -1.0, "clip_count": 3}
    v = check_limits(m, PARAMS, "bump")
    assert not v.limits_ok
    assert v.broken_limits == ("stroke", "pressure_margin", "pressure_clip")
    assert v.details == {"stroke": "max_stroke = 0.09 m (limit <= 0.08 m)",
                         "pressure_margin": "min_pressure_margin = -1 Pa (limit > 0 Pa)",
                         "pressure_clip": "clip_count = 3 (limit 0)"}
    assert set(v.broken_limits) <= set(LIMIT_NAMES)
    ok = check_limits(GOOD, PARAMS, "iso-C")
    assert ok.limits_ok and ok.broken_limits == () and ok.details == {}


def test_check_limits_treats_not_applicable_metrics_and_clips() -> None:
    ideal = {**GOOD, "min_pressure_margin": None, "clip_count": None}
    assert check_limits(ideal, PARAMS, "bump").limits_ok  # an ideal actuator: no pressure
    # a metric that does not apply does not hide the limits checked after it
    later = check_limits({**GOOD, "max_stroke": None, "max_actuator_force": 2 * FMAX},
                         PARAMS, "bump")
    assert later.broken_limits == ("force",)
    for clips, broken in ((0, ()), (1, ("pressure_clip",)), (float("nan"), ())):
        assert check_limits({**GOOD, "clip_count": clips}, PARAMS,
                            "iso-C").broken_limits == broken


def test_check_limits_bump_variants_use_the_bump_reference_and_settings() -> None:
    m = {**GOOD, "max_tyre_unload_ratio": 1.05}
    passive = {"max_tyre_unload_ratio": 1.0}
    for scenario in ("bump", "bump-paper"):
        assert check_limits(m, PARAMS, scenario, passive).limits_ok  # 1.05 <= 1.1
        assert check_limits(m, PARAMS, scenario).broken_limits == ("tyre_load",)  # < 1
    # on a random road the unloading is not the criterion, the RMS is
    assert check_limits(m, PARAMS, "iso-C").limits_ok
    strict = dataclasses.replace(ST, stroke_limit=0.01)
    assert check_limits(GOOD, PARAMS, "iso-C", settings=strict).broken_limits == ("stroke",)


def test_describe_broken_names_controller_scenario_and_each_limit() -> None:
    v = check_limits({**GOOD, "max_stroke": 0.09, "clip_count": 2}, PARAMS, "iso-C")
    assert describe_broken("lqr", "iso-C", v) == (
        "ehas: warning: lqr on iso-C breaks 2 limit(s): stroke: max_stroke = 0.09 m "
        "(limit <= 0.08 m); pressure_clip: clip_count = 2 (limit 0)")
    assert describe_broken("lqr", "iso-C", check_limits(GOOD, PARAMS, "iso-C")) == ""


class _Outcome:
    def __init__(self, metrics: dict) -> None:
        self.metrics = metrics


def test_mark_limits_uses_each_scenarios_passive_run() -> None:
    runs = {"bump": {"passive": _Outcome({**GOOD, "max_tyre_unload_ratio": 1.0}),
                     "a": _Outcome({**GOOD, "max_tyre_unload_ratio": 1.05}),
                     "b": _Outcome({**GOOD, "max_tyre_unload_ratio": 1.2})},
            "bump-paper": {"a": _Outcome({**GOOD, "max_tyre_unload_ratio": 1.05})},
            "iso-C": {"a": _Outcome({**GOOD, "max_stroke": 0.1})}}
    mark_limits(runs, PARAMS)
    got = {(s, c): (o.metrics["limits_ok"], o.metrics["broken_limits"])
           for s, by in runs.items() for c, o in by.items()}
    assert got == {("bump", "passive"): (True, []), ("bump", "a"): (True, []),
                   ("bump", "b"): (False, ["tyre_load"]),
                   # no passive run on this road: the unloading must stay below 1
                   ("bump-paper", "a"): (False, ["tyre_load"]),
                   ("iso-C", "a"): (False, ["stroke"])}
    strict = {"iso-C": {"a": _Outcome(dict(GOOD))}}
    mark_limits(strict, PARAMS, dataclasses.replace(ST, tyre_rms_limit=0.2))
    assert strict["iso-C"]["a"].metrics["broken_limits"] == ["tyre_load"]
