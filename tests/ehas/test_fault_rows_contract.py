"""The fault rows of ``ehas check`` (ehas.checks) and compare's faults section
(ehas.report) on inputs whose answer is known without a simulation; added after mutation
testing (docs/testing/mutation.md).

The rest and decay figures are checked on piecewise-constant and sampled sine signals whose
RMS over each window is known in closed form; the row's verdict, figure and text on
synthetic runs placed just inside and just outside each limit; the faults table line by
line on figures chosen so that every printed number is exact."""

from __future__ import annotations

import numpy as np

from ehas.report import fault_table, faults_block

# --------------------------------------------------------------------------------------------
# compare's faults section
# --------------------------------------------------------------------------------------------

_STUCK = "spool stuck at its position at corner FL from t = 0.4 s"


def _record() -> dict:
    return {
        "description": _STUCK,
        "controllers": {
            "skyhook": {"peak_heave_acc": 2.5, "peak_pitch_acc": 1.25, "peak_roll_acc": 0.5,
                        "max_stroke": 0.03125, "broken_limits": [],
                        "degradation_pct": {"peak_heave_acc": 25.0, "peak_pitch_acc": -12.5,
                                            "max_stroke": 50.0}},
            "fopid": {"diverged": "d" * 130},
            "lqr": {"peak_heave_acc": 3.0, "peak_pitch_acc": None, "peak_roll_acc": 1.0,
                    "max_stroke": 0.125, "broken_limits": ["stroke", "force"],
                    "degradation_pct": {"max_stroke": 0.0}},
        },
        "not_applicable": {"skyhook@ideal": "ideal force actuators", "mpc": "no QP"},
    }


def test_fault_table_line_by_line() -> None:
    got = fault_table("bump", "stuck-spool:fl@0.4", _record()).split("\n")
    want = [
        f"### bump under `stuck-spool:fl@0.4`: {_STUCK}",
        "",
        "| controller | peak_heave_acc [m/s²] | peak_pitch_acc [rad/s²] | peak_roll_acc [rad/s²]"
        " | max_stroke [m] | limits |",
        "|---|---|---|---|---|---|",
        "| skyhook | 2.5 (+25.0 %) | 1.25 (-12.5 %) | 0.5 | 0.03125 (+50.0 %) | ok |",
        "| fopid | — | — | — | — | ✗ diverged: " + "d" * 120 + " |",
        "| lqr | 3 | — | 1 | 0.125 (+0.0 %) | ✗ stroke, force |",
        "",
        "Not applicable: skyhook@ideal (ideal force actuators); mpc (no QP)",
    ]
    assert got == want


def test_fault_table_of_a_random_road_without_skipped_controllers() -> None:
    record = {"controllers": {"skyhook": {"rms_heave_acc": 0.75, "rms_pitch_acc": 0.5,
                                          "rms_roll_acc": 0.25, "max_stroke": 0.0625,
                                          "peak_heave_acc": 9.0}}}
    got = fault_table("iso-C", "supply-drop@0=0.5", record).split("\n")
    assert got == [
        "### iso-C under `supply-drop@0=0.5`: ",
        "",
        "| controller | rms_heave_acc [m/s²] | rms_pitch_acc [rad/s²] | rms_roll_acc [rad/s²]"
        " | max_stroke [m] | limits |",
        "|---|---|---|---|---|---|",
        "| skyhook | 0.75 | 0.5 | 0.25 | 0.0625 | ok |",
    ]
    # a record without controllers or description: the heading and the header only
    assert fault_table("bump", "x@0", {}).split("\n") == [
        "### bump under `x@0`: ", "",
        "| controller | peak_heave_acc [m/s²] | peak_pitch_acc [rad/s²] | peak_roll_acc [rad/s²]"
        " | max_stroke [m] | limits |", "|---|---|---|---|---|---|"]
    # nothing skipped (an empty mapping too): no "Not applicable" line
    record["not_applicable"] = {}
    assert "Not applicable" not in fault_table("iso-C", "supply-drop@0=0.5", record)


def test_faults_block_orders_scenarios_then_faults() -> None:
    assert faults_block({}) == ""
    assert faults_block({"bump": {}}) == ""
    one = {"controllers": {}}
    block = faults_block({"bump": {"a@0": one, "b@0": one}, "iso-C": {"c@0": one}})
    head = ("## Faults\n\nEach controller under each single fault (docs/howto/faults.md); in "
            "brackets the change against the same controller's fault-free run on the same road; "
            "✗: a broken limit, or a run that diverged.")
    tables = [fault_table("bump", "a@0", one), fault_table("bump", "b@0", one),
              fault_table("iso-C", "c@0", one)]
    assert block == "\n\n".join([head, *tables])
    assert tables[2].startswith("### iso-C under `c@0`: \n\n| controller | rms_heave_acc")


# --------------------------------------------------------------------------------------------
# The rest and decay figures
# --------------------------------------------------------------------------------------------
# A grid of 1/64 s (exact in binary): 192 samples, t[-1] = 191/64 s.  The last 0.5 s is
# t >= 159/64: samples 159..191 (33); the 0.5 s before it samples 127..158 (32).  A road
# first moving at sample 64 (t = 1 s) has the quiet window 0.75 <= t < 1: samples 48..63.
# Signals are constant on these windows with dyadic values, so every RMS is exact.

DT = 1.0 / 64.0
T = np.arange(192) * DT


def _road(first: int | None, n: int = 192, step: float = 0.01) -> np.ndarray:
    road = np.zeros((n, 4))
    if first is not None:
        road[first:, 1] = step
    return road


def _rms(values_counts: list[tuple[float, int]]) -> float:
    total = sum(n for _, n in values_counts)
    return float(np.sqrt(sum(v * v * n for v, n in values_counts) / total))


def test_rest_ratio_of_piecewise_constant_signals() -> None:
    from ehas.checks import rest_ratio
    s = np.zeros((192, 2))
    s[48] = 0.25                 # first sample of the quiet window (t = 0.75 s exactly)
    s[49:64] = 0.125             # rest of the quiet window
    s[64] = 4.0                  # the sample where the road moves: not quiet
    s[65:159] = 2.0
    s[159] = 1.0                 # first sample of the last 0.5 s (t = t[-1] - 0.5 exactly)
    s[160:] = 0.5
    s[:, 1] *= 0.5               # a second, smaller column: the first is the largest ratio
    quiet = _rms([(0.25, 1), (0.125, 15)])
    whole = _rms([(0.25, 1), (0.125, 15), (4.0, 1), (2.0, 94), (1.0, 1), (0.5, 32), (0.0, 48)])
    late = _rms([(1.0, 1), (0.5, 32)])
    want = late / (2 * quiet + 0.2 * whole)
    got = rest_ratio(s, T, _road(64))
    assert abs(got - want) <= 1e-14 * want
    # a window of 0.25 s: samples 175..191 (17), all 0.5
    got = rest_ratio(s, T, _road(64), window=0.25)
    assert abs(got - 0.5 / (2 * quiet + 0.2 * whole)) <= 1e-14
    # a column that never moves is left out (0/0 otherwise); all still: 0
    still = np.zeros((192, 2))
    still[:, 0] = s[:, 0]
    assert abs(rest_ratio(still, T, _road(64)) - want) <= 1e-14 * want
    assert rest_ratio(np.zeros((192, 3)), T, _road(64)) == 0.0
    tiny = np.full((192, 1), 1e-10)            # RMS 1e-10 < 1e-9: "never moves"
    assert rest_ratio(tiny, T, _road(64)) == 0.0
    small = np.full((192, 1), 2e-9)            # RMS 2e-9 > 1e-9: moves; steady: 1/(2+0.2)
    assert abs(rest_ratio(small, T, _road(None)) - 1 / 0.2) <= 1e-12
    assert abs(rest_ratio(small, T, _road(64)) - 1 / 2.2) <= 1e-12


def test_rest_ratio_quiet_window_rules() -> None:
    from ehas.checks import rest_ratio
    steady = np.ones((192, 1))
    # a road that moves by 1e-9 or less has not moved: no quiet window, steady -> 1 / 0.2
    assert abs(rest_ratio(steady, T, _road(64, step=1e-9)) - 5.0) <= 1e-12
    assert abs(rest_ratio(steady, T, _road(64, step=2e-9)) - 1 / 2.2) <= 1e-12
    # moving before 0.05 s (sample 3, t = 0.047 s): no quiet window; at sample 4
    # (t = 0.0625 s) the quiet window is samples 0..3
    assert abs(rest_ratio(steady, T, _road(3)) - 5.0) <= 1e-12
    assert abs(rest_ratio(steady, T, _road(4)) - 1 / 2.2) <= 1e-12
    # the road of the first sample is the reference: a road standing at 0.03 m from t = 0
    # that does not move has no quiet window either
    raised = np.full((192, 4), 0.03)
    assert abs(rest_ratio(steady, T, raised) - 5.0) <= 1e-12
    # the reference is the first sample's road, not zero: standing at 0.03 m, then moving
    # to 0.04 m at 1 s, the quiet window is there
    raised[64:, 2] = 0.04
    assert abs(rest_ratio(steady, T, raised) - 1 / 2.2) <= 1e-12
    # a coarse grid (1/16 s) whose road moves at the second sample, t = 0.0625 s >= 0.05 s:
    # the quiet window is the first sample alone
    t16 = np.arange(48) / 16.0
    road16 = np.zeros((48, 4))
    road16[1:, 0] = 0.01
    sig = np.ones((48, 1))
    sig[0] = 4.0                # quiet level 4; RMS(run)² = (16 + 47)/48
    want = 1.0 / (2 * 4.0 + 0.2 * np.sqrt(63 / 48))
    assert abs(rest_ratio(sig, t16, road16) - want) <= 1e-14
    # the road's moving column may be any of the four
    road = np.zeros((192, 4))
    road[64:, 3] = -0.02
    assert abs(rest_ratio(steady, T, road) - 1 / 2.2) <= 1e-12


def test_decay_ratio_of_piecewise_constant_signals() -> None:
    from ehas.checks import decay_ratio
    s = np.zeros((192, 2))
    s[126] = 8.0            # just before the earlier window: not in it
    s[127] = 1.0            # first sample of the earlier window (t = t[-1] - 1 s exactly)
    s[128:159] = 0.5
    s[159] = 0.25           # first of the last window
    s[160:] = 0.125
    s[:, 1] = 0.0           # at rest in the earlier window: left out
    want = _rms([(0.25, 1), (0.125, 32)]) / _rms([(1.0, 1), (0.5, 31)])
    got = decay_ratio(s, T)
    assert abs(got - want) <= 1e-14 * want
    # window 0.25 s: last samples 175..191 (0.125), before 159..174 (one 0.25, 15 of 0.125)
    got = decay_ratio(s, T, window=0.25)
    want = 0.125 / _rms([(0.25, 1), (0.125, 15)])
    assert abs(got - want) <= 1e-14 * want
    assert decay_ratio(np.zeros((192, 2)), T) == 0.0
    # growth: the larger of two columns
    g = np.zeros((192, 2))
    g[127:159] = [0.5, 0.25]
    g[159:] = [0.5, 1.0]
    assert decay_ratio(g, T) == 4.0


# --------------------------------------------------------------------------------------------
# The row
# --------------------------------------------------------------------------------------------


def _run(body_acc: np.ndarray, stroke: float, road: np.ndarray | None = None,
         meta: dict | None = None, metrics: dict | None = None):
    from ehas.solvers.integrate import SimulationResult
    from ehas.studies import RunOutcome
    n = body_acc.shape[0]
    result = SimulationResult(time=T[:n], states=np.zeros((n, 22)), commands=np.zeros((n, 4)),
                              road=_road(64, n) if road is None else road,
                              signals={"body_acc": body_acc, "strokes": np.zeros((n, 4))},
                              controller="synthetic", plant="full-car/eh", meta=meta or {})
    m = {"max_stroke": stroke, "peak_heave_acc": 2.0, "peak_pitch_acc": 1.0,
         "peak_roll_acc": 0.5}
    m.update(metrics or {})
    return RunOutcome(result, m)


def _decaying(late: float, before: float) -> np.ndarray:
    """Body accelerations: 0 before the road moves, 4 up to the earlier window, then
    ``before``, then ``late`` (three equal columns); 0.2 RMS(run) is about 0.46."""
    s = np.zeros((192, 3))
    s[64:127] = 4.0
    s[127:159] = before
    s[159:] = late
    return s


def test_fault_row_limits_are_inclusive_and_the_text_gives_every_figure() -> None:
    from ehas.checks import fault_check_row
    from ehas.config import CheckSettings
    from ehas.faults import parse_fault
    from ehas.studies import FaultCase
    fault = parse_fault("stuck-spool:fl@0.4")
    st = CheckSettings(stroke_limit=0.0625)
    reference = _run(_decaying(0.5, 1.0), 0.05, metrics={"peak_heave_acc": 1.6,
                                                           "peak_pitch_acc": 0.8})
    # decay exactly 0.9 (0.5625 / 0.625), stroke exactly at the limit: PASS
    case = FaultCase(fault, _run(_decaying(0.5625, 0.625), 0.0625))
    row = fault_check_row(case, reference, st)
    assert row.name == "fault.stuck-spool:fl@0.4" and row.passed is True
    assert row.figure == 0.0625 and row.limit == "<= 0.0625 m, settles"
    acc = case.outcome.result.signals["body_acc"]
    from ehas.checks import rest_ratio
    rest = rest_ratio(acc, T, case.outcome.result.road)
    assert rest > 1.0  # so the decay alone passes it
    assert row.detail == (
        f"{fault.describe()}: max stroke 0.0625 m (fault-free 0.05 m, +25.0 %); peak heave "
        "+25.0 %, pitch +25.0 %, roll +0.0 % against the fault-free run; RMS body acceleration "
        f"over the last 0.5 s: {rest:.2f} of the at-rest level (at rest: <= 1) and 0.90 of the "
        "0.5 s before (coming to rest: <= 0.9)")
    # just outside each: the verdict names what failed
    beyond = fault_check_row(FaultCase(fault, _run(_decaying(0.5625, 0.625), 0.0626)),
                             reference, st)
    assert not beyond.passed
    assert beyond.detail.startswith("FAILS: stroke beyond the limit; spool stuck")
    steady = fault_check_row(FaultCase(fault, _run(_decaying(0.625, 0.625), 0.03125)),
                             reference, st)
    assert not steady.passed
    assert steady.detail.startswith("FAILS: not coming to rest (a sustained or growing "
                                    "oscillation); spool stuck")
    both = fault_check_row(FaultCase(fault, _run(_decaying(1.0, 0.5), 1.0)), None, st)
    assert not both.passed and both.figure == 1.0
    assert both.detail.startswith("FAILS: stroke beyond the limit and not coming to rest")
    # without a fault-free run: no reference text, every change n/a
    assert "max stroke 1 m; peak heave n/a, pitch n/a, roll n/a against" in both.detail
    # at rest by the first test although not decaying: PASS
    at_rest = _decaying(0.625, 0.625)
    at_rest[:64] = 1.0     # quiet level 1: 0.625 <= 2 * 1 + 0.2 RMS(run)
    row = fault_check_row(FaultCase(fault, _run(at_rest, 0.0)), reference, st)
    assert row.passed and "0.90 of" not in row.detail and "1.00 of the 0.5 s" in row.detail


def test_fault_row_at_rest_exactly_at_the_limit() -> None:
    # 105 samples: the last 0.5 s (samples 72..104) and the 0.5 s before (40..71) at 1, ten
    # samples of 16 before: RMS(run)² = (65 + 2560)/105 = 25, so the at-rest level is
    # 0.2 · 5 = 1 (no quiet window: a flat road) and the rest ratio is exactly 1; the decay
    # ratio is 1 (> 0.9): only "at rest: <= 1" passes it
    from ehas.checks import decay_ratio, fault_check_row, rest_ratio
    from ehas.config import CheckSettings
    from ehas.faults import parse_fault
    from ehas.studies import FaultCase
    s = np.zeros((105, 3))
    s[:10] = 16.0
    s[40:] = 1.0
    flat = np.zeros((105, 4))
    assert rest_ratio(s, T[:105], flat) == 1.0 and decay_ratio(s, T[:105]) == 1.0
    row = fault_check_row(FaultCase(parse_fault("stuck-spool:fl@0.4"), _run(s, 0.0, flat)),
                          None, CheckSettings())
    assert row.passed and "1.00 of the at-rest level" in row.detail
    # the same above the limit by one part in 2^20 fails
    s[72:] *= 1.0 + 2.0**-20
    row = fault_check_row(FaultCase(parse_fault("stuck-spool:fl@0.4"), _run(s, 0.0, flat)),
                          None, CheckSettings())
    assert not row.passed


def test_quiet_window_of_a_road_moving_at_exactly_0_05_s() -> None:
    # "none when it moves within 0.05 s": at 0.05 s itself the window exists (t < 0.05:
    # the two samples at 0 and 0.025 s)
    from ehas.checks import rest_ratio
    t = np.concatenate([[0.0, 0.025, 0.05], 0.05 + np.arange(1, 64) / 64.0])
    road = np.zeros((t.size, 4))
    road[2:, 0] = 0.01
    steady = np.ones((t.size, 1))
    assert abs(rest_ratio(steady, t, road) - 1 / 2.2) <= 1e-12
    road[:, 0] = 0.0
    road[3:, 0] = 0.01           # moving at 0.05 + 1/64 s: the window has three samples
    assert abs(rest_ratio(steady, t, road) - 1 / 2.2) <= 1e-12
    road[:, 0] = 0.0
    road[1:, 0] = 0.01           # moving at 0.025 s: no quiet window
    assert abs(rest_ratio(steady, t, road) - 5.0) <= 1e-12


def test_change_text_edges() -> None:
    from ehas.checks import _change_text
    assert _change_text(1.5, 1.0) == "+50.0 %"       # a reference of 1 is a reference
    assert _change_text(0.5, 1.0) == "-50.0 %"
    assert _change_text(None, 2.0) == "n/a"
    assert _change_text(2.0, None) == "n/a"
    assert _change_text(2.0, 0.0) == "n/a"
    assert _change_text(0.0, 2.0) == "-100.0 %"


def test_fault_row_of_a_diverged_run_and_of_a_qp_controller() -> None:
    from ehas.checks import fault_check_row
    from ehas.config import CheckSettings
    from ehas.errors import ParameterError
    from ehas.faults import parse_fault
    from ehas.studies import FaultCase
    fault = parse_fault("qp-fail@0.5=0.25")
    st = CheckSettings()
    msg = "m" * 299 + "XYZ"
    row = fault_check_row(FaultCase(fault, diverged=msg), None, st)
    assert (row.name, row.passed, row.figure, row.limit) == (
        "fault.qp-fail@0.5=0.25", False, "diverged", "<= 0.08 m, settles")
    assert row.detail == f"{fault.describe()}: the run diverged: " + "m" * 299 + "X"
    row = fault_check_row(FaultCase(fault), None, st)   # no message given
    assert row.detail == f"{fault.describe()}: the run diverged: "
    run = _run(_decaying(0.25, 0.5), 0.01, meta={"qp_fallbacks": 7})
    row = fault_check_row(FaultCase(fault, run), run, st)
    assert row.passed and row.detail.endswith("(coming to rest: <= 0.9); QP fallbacks 7")
    assert "(fault-free 0.01 m, +0.0 %)" in row.detail
    # a fault-free stroke of 0: the change is n/a, not a division by zero
    row = fault_check_row(FaultCase(fault, run), _run(_decaying(0.25, 0.5), 0.0), st)
    assert "(fault-free 0 m, n/a)" in row.detail
    try:
        fault_check_row(FaultCase(fault, not_applicable="no QP"), None, st)
    except ParameterError as exc:
        assert str(exc) == ("fault_check_row: qp-fail@0.5=0.25 does not apply (no QP); it has "
                            "no row")
    else:
        raise AssertionError("a fault that does not apply was given a row")


def test_fault_checks_runs_the_reference_then_each_applicable_fault(monkeypatch) -> None:
    import ehas.checks as checks
    from ehas.config import CheckSettings, Configuration, StudyConfig
    from ehas.errors import SimulationError
    from ehas.faults import parse_fault
    from ehas.studies import FaultCase
    config = Configuration(study=StudyConfig(compile="vm", processes=1))
    calls: list[tuple] = []
    good = _run(_decaying(0.25, 0.5), 0.02)

    def run_one(controller, scenario, study, *, duration, plant, label):
        calls.append(("free", controller, scenario, duration, plant, label, study))
        return _run(_decaying(0.25, 0.5), 0.01)

    def run_fault_case(controller, scenario, study, fault, *, label, plant, duration):
        calls.append(("fault", fault.text, scenario, duration, plant, label, study))
        if fault.kind == "qp-fail":
            return FaultCase(fault, not_applicable="no QP")
        return FaultCase(fault, good)

    monkeypatch.setattr(checks, "run_one", run_one)
    monkeypatch.setattr(checks, "run_fault_case", run_fault_case)
    faults = (parse_fault("stuck-spool:fl@0.4"), parse_fault("qp-fail@0=1"),
              parse_fault("supply-drop@0.3=0.5"))
    rows = checks.fault_checks(config, CheckSettings(), "skyhook", "sky", faults)
    assert [r.name for r in rows] == ["fault.stuck-spool:fl@0.4", "fault.supply-drop@0.3=0.5"]
    assert all("(fault-free 0.01 m, +100.0 %)" in r.detail for r in rows)
    assert [c[:6] for c in calls] == [
        ("free", "skyhook", "bump", 3.0, "eh", "sky"),
        ("fault", "stuck-spool:fl@0.4", "bump", 3.0, "eh", "sky"),
        ("fault", "qp-fail@0=1", "bump", 3.0, "eh", "sky"),
        ("fault", "supply-drop@0.3=0.5", "bump", 3.0, "eh", "sky")]
    assert all(c[6] is config.study for c in calls)
    # the default faults are the configuration's
    calls.clear()
    rows = checks.fault_checks(config, CheckSettings(), "skyhook", "sky")
    assert [c[1] for c in calls[1:]] == [f.text for f in config.check_faults]
    assert len(rows) == sum(f.kind != "qp-fail" for f in config.check_faults)
    # none: no run at all
    calls.clear()
    assert checks.fault_checks(config, CheckSettings(), "skyhook", "sky", ()) == []
    assert calls == []

    def diverging(*args, **kwargs):
        raise SimulationError("runaway")

    monkeypatch.setattr(checks, "run_one", diverging)
    rows = checks.fault_checks(config, CheckSettings(), "skyhook", "sky", faults[:1])
    assert len(rows) == 1 and "(fault-free" not in rows[0].detail
