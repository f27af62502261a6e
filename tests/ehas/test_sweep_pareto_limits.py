"""``ehas pareto``'s summary judges every point against the limits, front or not.

Hand-made records (no simulation) with figures chosen so that the expected summary follows
from the definitions alone: reductions 1 - x / passive, the bump's unloading limit 1.1 x
passive's, the front non-dominated in (heave peak, RMS tyre load, stroke).
"""

from __future__ import annotations

import json

import pytest

from ehas.models.params import load_preset
from ehas.sweep.pareto import _fronts, plot_fronts

PARAMS = load_preset("alleyne-hedrick")


def _record(controller: str, tuning: dict, heave: float, pitch: float, roll: float,
            unload: float, tyre_rms: float, stroke: float) -> dict:
    return {"controller": controller, "status": "done", "tuning": json.dumps(tuning),
            "peak_heave_acc": heave, "peak_pitch_acc": pitch, "peak_roll_acc": roll,
            "max_tyre_unload_ratio": unload, "rms_tyre_load_ratio": tyre_rms,
            "max_stroke": stroke, "max_actuator_force": 1000.0}


RECORDS = [
    _record("passive", {}, 2.0, 2.0, 2.0, 1.0, 0.20, 0.030),
    # A: the shipped default, within the limits: 25 / 20 / 10 %
    _record("rmpc", {}, 1.5, 1.6, 1.8, 1.00, 0.20, 0.030),
    # B: Table 4 reached (40 / 40 / 50 %) by unloading the tyre 1.2 x passive (limit 1.1)
    _record("rmpc", {"q_roll": 3.0}, 1.2, 1.2, 1.0, 1.20, 0.25, 0.040),
    # C: dominated by A in every objective, within the limits, the best roll (40 %)
    _record("rmpc", {"q_roll": 2.0}, 1.6, 1.7, 1.2, 1.05, 0.21, 0.031),
]


def test_limits_and_best_reductions_count_points_off_the_front() -> None:
    entry = _fronts(RECORDS, "bump", PARAMS)["rmpc"]
    front_tunings = [p["tuning"] for p in entry["front"]]
    assert {"q_roll": 2.0} not in front_tunings  # C is dominated by A
    assert entry["within_limits"] == 2  # A and C; B breaks the unloading limit
    best = entry["best_within_limits"]
    assert best["peak_roll_acc"] == pytest.approx(0.40)  # C's, off the front
    assert best["peak_heave_acc"] == pytest.approx(0.25)  # A's
    assert best["peak_pitch_acc"] == pytest.approx(0.20)
    assert entry["paper_point_reached"] is True  # B
    assert entry["paper_point_reached_within_limits"] is False
    b = next(p for p in entry["front"] if p["tuning"] == {"q_roll": 3.0})
    assert b["limits_ok"] is False and b["broken_limits"] == ["tyre_load"]
    assert b["reductions"]["peak_roll_acc"] == pytest.approx(0.50)


def test_a_random_road_judges_the_rms_tyre_load_and_reports_rms_reductions(tmp_path) -> None:
    records = [dict(r, iso2631_awz=r["peak_heave_acc"] / 4, rms_heave_acc=r["peak_heave_acc"]
                    / 3, rms_pitch_acc=0.5, rms_roll_acc=0.5) for r in RECORDS]
    records[2]["rms_tyre_load_ratio"] = 0.34  # B breaks the 1/3 limit of a random road
    fronts = _fronts(records, "iso-C", PARAMS)
    entry = fronts["rmpc"]
    assert entry["within_limits"] == 2
    assert entry["best_within_limits"]["rms_heave_acc"] == pytest.approx(0.25)  # A
    assert "paper_point_reached" not in entry  # Table 4 is a bump result
    # the figure of a bump has the third (roll) panel; a random road's has two
    path = plot_fronts(RECORDS, _fronts(RECORDS, "bump", PARAMS), "bump", tmp_path / "b.png")
    assert path.stat().st_size > 0
