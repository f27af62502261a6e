"""The comparison's headline figures as ``ehas compare`` prints them (ehas/report.py): the
% change against passive in every cell, the verdict words, the largest changes, the marked
limits and the paper's Table 4 beside ehas's reductions.

Every expected figure is worked out by hand from metrics chosen so that the changes are
exact in binary floating point (passive 2.0 or 4.0, controllers at 1.0, 1.5, 3.0, ...):
100·(v − r)/r, e.g. 1.5 against 2.0 is −25 %.  The tables are matched line by line, so a
sign, a reference or a column that moves shows as a wrong cell.
"""

from __future__ import annotations

import pytest

from ehas import report


def _m(heave: float, pitch: float | None, roll: float, **extra: object) -> dict:
    """Peaks as given, RMS a quarter of them (None: the metric does not apply)."""
    peaks = {"heave": heave, "pitch": pitch, "roll": roll}
    m: dict = {f"peak_{k}_acc": v for k, v in peaks.items()}
    m.update({f"rms_{k}_acc": None if v is None else v / 4 for k, v in peaks.items()})
    m.update(extra)
    return m


def test_change_or_none_is_the_relative_change_or_undefined() -> None:
    assert report.change_or_none(1.5, 2.0) == -25.0
    assert report.change_or_none(3.0, 2.0) == 50.0
    assert report.change_or_none(2.0, 2.0) == 0.0
    for value, ref in ((None, 2.0), (1.0, None), (1.0, 0), (1.0, 0.0)):
        assert report.change_or_none(value, ref) is None
    assert report.change_or_none(0.0, 2.0) == -100.0  # a zero value is a real figure


def test_headline_keys_are_peaks_on_a_bump_and_rms_on_a_random_road() -> None:
    assert report.is_random_road("iso-C") and report.is_random_road("iso-A")
    assert not report.is_random_road("bump") and not report.is_random_road("bump-paper")
    assert not report.is_random_road("isolated")
    assert report.headline_keys("iso-C") == ("rms_heave_acc", "rms_pitch_acc", "rms_roll_acc")
    assert report.headline_keys("bump-paper") == ("peak_heave_acc", "peak_pitch_acc",
                                                  "peak_roll_acc")


def test_peak_table_cells_carry_the_change_against_passive() -> None:
    runs = {"passive": _m(2.0, 4.0, 2.0), "a": _m(1.5, 3.0, 3.0), "b": _m(1.0, None, 2.0)}
    text = report.peak_table("bump", runs)
    assert text.splitlines() == [
        "### bump: peak body accelerations", "",
        "| controller | peak_heave_acc [m/s²] | peak_pitch_acc [rad/s²] | "
        "peak_roll_acc [rad/s²] |",
        "|---|---|---|---|",
        "| passive | 2 | 4 | 2 |",
        "| a | 1.5 (-25.0 %) | 3 (-25.0 %) | 3 (+50.0 %) |",
        "| b | 1 (-50.0 %) | — | 2 (+0.0 %) |"]
    iso = report.peak_table("iso-C", runs).splitlines()
    assert iso[0] == "### iso-C: RMS body accelerations"
    assert iso[5] == "| a | 0.375 (-25.0 %) | 0.75 (-25.0 %) | 0.75 (+50.0 %) |"
    # explicit keys; no passive run: no change is printed
    alone = report.peak_table("x", {"a": _m(1.5, 3.0, 3.0)}, keys=("rms_heave_acc",))
    assert alone.splitlines()[0] == "### x: RMS body accelerations"
    assert alone.splitlines()[-1] == "| a | 0.375 |"
    zero_ref = report.peak_table("bump", {"passive": _m(0.0, 4.0, 2.0), "a": _m(1, 2, 1)})
    assert zero_ref.splitlines()[-1] == "| a | 1 | 2 (-50.0 %) | 1 (-50.0 %) |"


def test_cells_are_formatted_in_the_units_of_the_header() -> None:
    # Pa -> MPa and s -> µs exactly (a factor 1e6, not 1e6 + 1: the large values show it);
    # force and clip count as integers, the rest to 4 significant digits
    m = {"min_pressure_margin": 1.2345e10, "control_step_time_median": 0.1,
         "max_actuator_force": 12345.6, "clip_count": 12345.0, "max_stroke": 0.0123456}
    text = report.format_metrics(m)
    lines = {ln.split()[0]: ln.split()[1:] for ln in text.splitlines()}
    assert lines == {"max_stroke": ["0.01235", "m"], "max_actuator_force": ["12346", "N"],
                     "min_pressure_margin": ["12345.00", "MPa"],
                     "control_step_time_median": ["100000.0", "µs"],
                     "clip_count": ["12345", "-"]}
    assert report.format_metrics({"max_stroke": None}).split() == ["max_stroke", "—", "m"]
    # a table of explicit keys formats each in its own unit
    table = report.peak_table("bump", {"a": {"max_actuator_force": 12345.6}},
                              keys=("max_actuator_force",))
    assert table.splitlines()[-1] == "| a | 12346 |"


def _limits(m: dict, broken: list[str]) -> dict:
    return {**m, "limits_ok": not broken, "broken_limits": broken}


def test_detail_table_marks_the_metric_of_each_broken_limit() -> None:
    base = {"iso2631_awz": 0.5, "max_stroke": 0.05, "max_tyre_load_ratio": 0.4,
            "max_tyre_unload_ratio": 0.6, "rms_tyre_load_ratio": 0.2,
            "max_actuator_force": 900.0, "min_pressure_margin": 3e6,
            "control_step_time_median": 1e-5, "clip_count": 0}
    runs = {"passive": _limits({**base, "rms_heave_acc": 0.5}, []),
            "a": _limits({**base, "rms_heave_acc": 0.25, "max_stroke": 0.09,
                          "clip_count": 2},
                         ["stroke", "tyre_load", "force", "pressure_margin", "pressure_clip"]),
            "c": {**base, "rms_heave_acc": 0.75}}
    lines = report.detail_table("iso-C", runs, {"bound": {"rms_heave_acc": 0.125,
                                                          "rms_pitch_acc": 0.5}}).splitlines()
    assert lines[:4] == [
        "### iso-C: ride, limits and cost", "",
        "| controller | rms_heave_acc [m/s²] | iso2631_awz [m/s²] | max_stroke [m] | "
        "max_tyre_load_ratio [-] | max_tyre_unload_ratio [-] | rms_tyre_load_ratio [-] | "
        "max_actuator_force [N] | min_pressure_margin [MPa] | control_step_time_median [µs] "
        "| clip_count [-] | limits |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    assert lines[4] == ("| passive | 0.5 | 0.5 | 0.05 | 0.4 | 0.6 | 0.2 | 900 | 3.00 | 10.0 "
                        "| 0 | ok |")
    # on a random road the tyre limit is the RMS ratio, not the unloading
    assert lines[5] == ("| a | 0.25 (-50.0 %) | 0.5 | **0.09 ✗** | 0.4 | 0.6 | **0.2 ✗** | "
                        "**900 ✗** | **3.00 ✗** | 10.0 | **2 ✗** | ✗ stroke, tyre_load, force, "
                        "pressure_margin, pressure_clip |")
    # a run without a limit verdict: "—"; its change against passive is still given
    assert lines[6].startswith("| c | 0.75 (+50.0 %) |") and lines[6].endswith("| — |")
    assert lines[7:] == [
        "", "✗: a broken limit (stroke ≤ 0.08 m; tyre unloading ≤ 1.1 × passive's on a bump, "
        "RMS dynamic tyre load ≤ 1/3 of static on a random road; |force| ≤ A_p P_s; pressure "
        "margin > 0 and no pressure clip); see `ehas.limits`.",
        "", "bound: rms_heave_acc = 0.125, rms_pitch_acc = 0.5"]
    assert report.detail_table("iso-C", runs).splitlines()[-1].startswith("✗: a broken")
    bump = report.detail_table("bump", {"a": runs["a"]}).splitlines()
    assert "| **0.6 ✗** | 0.2 |" in bump[4]  # on a bump: the unloading is marked


def _study() -> dict:
    bump = {"passive": _limits(_m(2.0, 4.0, 2.0), []),
            "good": _limits(_m(1.0, 3.0, 1.5), []),
            "broke": _limits(_m(1.5, 2.0, 1.0), ["stroke"]),
            "mixed": _limits(_m(3.0, 2.0, 1.0), [])}
    iso = {"passive": _limits(_m(2.0, 4.0, 2.0), []),
           "good": _limits(_m(1.5, 2.0, 1.0), []),
           "broke": _limits(_m(1.0, 3.0, 1.0), ["tyre_load"]),
           "mixed": _limits(_m(1.0, 1.0, 1.0), [])}
    return {"bump": bump, "iso-C": iso}


def test_summary_table_gives_each_controllers_changes_and_limits() -> None:
    text = report.summary_block(_study())
    rows = [ln for ln in text.splitlines() if ln.startswith("|")]
    assert rows == [
        "| controller | bump: peak heave / pitch / roll vs passive | iso-C: RMS heave / pitch "
        "/ roll vs passive | limits |",
        "|---|---|---|---|",
        "| passive | 2 / 4 / 2 (reference) | 0.5 / 1 / 0.5 (reference) | ok |",
        "| good | better: -50.0 / -25.0 / -25.0 % | better: -25.0 / -50.0 / -50.0 % | ok |",
        "| broke | better: -25.0 / -50.0 / -50.0 % | better: -50.0 / -25.0 / -50.0 % | "
        "✗ stroke (bump), tyre_load (iso-C) |",
        "| mixed | mixed: +50.0 / -50.0 / -50.0 % | better: -50.0 / -75.0 / -50.0 % | ok |"]


def test_summary_block_opens_and_closes_with_its_title_and_reading() -> None:
    text = report.summary_block(_study())
    assert text.split("\n")[:2] == ["## Summary", ""]
    assert text.split("\n")[-2:] == [
        "", "Headline figures: peak body accelerations on a bump, RMS on a random road; "
        "negative is a reduction against passive. Limits: see the detailed tables below."]


def test_summary_lists_every_controller_of_each_verdict() -> None:
    both = {"passive": _limits(_m(2.0, 2.0, 2.0), [])}
    for name, peaks, broken in (("g1", (1.0, 1.0, 1.0), []), ("g2", (1.5, 1.0, 1.0), []),
                                ("b1", (1.0, 1.0, 1.0), ["stroke"]),
                                ("b2", (1.0, 1.0, 1.0), ["force", "pressure_clip"]),
                                ("w1", (3.0, 1.0, 1.0), []), ("w2", (3.0, 1.0, 1.0), ["force"]),
                                # an unchanged figure is not a reduction: "worse" side
                                ("z", (2.0, 1.0, 1.0), []), ("up", (2.01, 1.0, 1.0), [])):
        both[name] = _limits(_m(*peaks), broken)
    first = report.summary_block({"bump": both}).split("\n\n")[1]
    assert first.startswith(
        "Better than passive on every headline figure and within every limit: `g1`, `g2`. "
        "Better than passive on every headline figure but breaking a limit: `b1` (stroke "
        "(bump)); `b2` (force (bump), pressure_clip (bump)). Worse than passive on at least "
        "one headline figure: `w1`, `w2` (also breaks a limit), `z`, `up`. ")


def test_summary_sentences_follow_from_the_changes() -> None:
    first = report.summary_block(_study()).split("\n\n")[1]
    assert first == (
        "Better than passive on every headline figure and within every limit: `good`. "
        "Better than passive on every headline figure but breaking a limit: `broke` "
        "(stroke (bump), tyre_load (iso-C)). Worse than passive on at least one headline "
        "figure: `mixed`. Largest changes on bump: heave `good` -50.0 %, pitch `broke` "
        "-50.0 %, roll `broke` -50.0 %. Largest changes on iso-C: heave `broke` -50.0 %, "
        "pitch `mixed` -75.0 %, roll `broke` -50.0 %.")


def test_summary_without_a_winner_and_with_missing_runs() -> None:
    study = {"bump": {"passive": _m(2.0, 2.0, 2.0), "worse": _limits(_m(3.0, 2.0, 1.0),
                                                                     ["force"])},
             "iso-C": {"other": _m(1.0, 1.0, 1.0)}}
    text = report.summary_block(study)
    first = text.split("\n\n")[1]
    assert first.startswith("No controller is better than passive on every headline figure "
                            "while keeping every limit. Worse than passive on at least one "
                            "headline figure: `worse` (also breaks a limit).")
    assert "Largest changes on bump: heave `worse` +50.0 %, pitch `worse` +0.0 %, roll " \
           "`worse` -50.0 %." in first
    assert "Largest changes on iso-C" not in first  # no passive run there
    # a road without passive before one with it: the later one is still summarised
    later = report.summary_block({"iso-C": study["iso-C"], "bump": study["bump"]})
    assert "Largest changes on bump: heave `worse` +50.0 %" in later
    rows = {ln.split("|")[1].strip(): ln for ln in text.splitlines() if ln.startswith("| ")}
    # one of three figures lower: "mixed"
    assert rows["worse"] == "| worse | mixed: +50.0 / +0.0 / -50.0 % | — | ✗ force (bump) |"
    assert rows["other"] == "| other | — | — | ok |"  # no passive on iso-C: nothing known


def test_verdict_words() -> None:
    # an unchanged figure is not better: 0 % counts against "better"
    study = {"bump": {"passive": _m(2.0, 2.0, 2.0), "same": _m(2.0, 2.0, 2.0),
                      "worse": _m(3.0, 3.0, 4.0), "half": _m(1.0, None, 1.0)}}
    rows = {ln.split("|")[1].strip(): ln.split("|")[2].strip()
            for ln in report.summary_block(study).splitlines() if ln.startswith("| ")}
    assert rows["same"] == "worse: +0.0 / +0.0 / +0.0 %"
    assert rows["worse"] == "worse: +50.0 / +50.0 / +100.0 %"
    assert rows["half"] == "better: -50.0 / — / -50.0 %"


def test_paper_block_prints_table_4_beside_ehas_reductions() -> None:
    runs = {"passive": _m(2.0, 4.0, 2.0), "rmpc": _m(1.5, 3.0, 1.0),
            "rmpc@ideal": _m(1.0, None, 1.0)}
    lines = report.paper_block({"bump": runs}).splitlines()
    assert lines == [
        "## Paper vs ehas (Table 4, scenario `bump`)", "",
        "| figure | heave | pitch | roll |", "|---|---|---|---|",
        "| passive peak, paper [m/s², rad/s², rad/s²] | 2.375 | 2.759 | 2.090 |",
        "| passive peak, ehas | 2 | 4 | 2 |",
        "| RMPC reduction, paper | 32.5 % | 31.8 % | 45.4 % |",
        # a reduction is printed positive: 1.5 against 2.0 is a 25 % reduction
        "| `rmpc` reduction, ehas | 25.0 % | 25.0 % | 50.0 % |",
        "| `rmpc@ideal` reduction, ehas | 50.0 % | — | 50.0 % |",
        "", "The `bump` scenario is the paper's road test as specified, not fitted to Table "
        "4's passive peaks (the scenario `bump-paper` is), so its passive peaks differ from "
        "the paper's."]
    paper = report.paper_block({"bump": runs, "bump-paper": {"passive": _m(2.0, 2.0, 2.0)}})
    assert paper.splitlines()[0] == "## Paper vs ehas (Table 4, scenario `bump-paper`)"
    assert "not fitted" not in paper and "reduction, ehas" not in paper
    assert report.paper_block({"bump": {"rmpc": runs["rmpc"]}}) == ""
    assert report.paper_block({"iso-C": runs}) == ""


@pytest.mark.parametrize(("limit", "scenario", "metric"), [
    ("stroke", "bump", "max_stroke"), ("force", "iso-C", "max_actuator_force"),
    ("pressure_margin", "bump", "min_pressure_margin"), ("pressure_clip", "bump", "clip_count"),
    ("tyre_load", "bump", "max_tyre_unload_ratio"), ("tyre_load", "iso-D", "rms_tyre_load_ratio"),
])
def test_each_limit_marks_its_own_metric(limit: str, scenario: str, metric: str) -> None:
    base = {k: 1.0 for k in (*report.DETAIL_KEYS, "clip_count")}
    table = report.detail_table(scenario, {"a": _limits(base, [limit])})
    row = table.splitlines()[4].split(" | ")
    header = table.splitlines()[2].split(" | ")
    marked = [h.split(" [")[0] for h, c in zip(header, row, strict=True) if "✗**" in c]
    assert marked == [metric]
