"""Faults as scenarios (ehas.faults): the grammar, the faulted runs and their reports.

Expectations are independent of the implementation: a stuck spool does not move, a closed
valve leaves the hydraulic continuity equation with the piston term alone, sensor noise
has the std asked for, a delay hands over the signal n ticks earlier, a failed QP window
of 0.1 s at a 5 ms MPC step is 20 counted fallbacks, and the compiled and the Python loop
agree on a faulted run.
"""

from __future__ import annotations

import json
import math

import casadi as ca
import numpy as np
import pytest

from ehas.checks import decay_ratio, fault_check_row, fault_checks, rest_ratio
from ehas.cli import main
from ehas.config import CheckSettings, Configuration, StudyConfig, load_config
from ehas.design.fullcar.fault_monitor import FaultMonitorSettings
from ehas.design.fullcar.mpc import INJECTED_FAILURE
from ehas.errors import ParameterError
from ehas.faults import DEFAULT_CHECK_FAULTS, FaultSpec, parse_fault, prepare_faulted_run
from ehas.models.params import load_preset
from ehas.models.plant import Plant
from ehas.models.road import RoadProfile
from ehas.solvers.block import PythonBlock, Signal, static_block
from ehas.solvers.integrate import SimulationResult, SimulationSettings, simulate
from ehas.solvers.plant import state_signal
from ehas.studies import FaultCase, RunOutcome, run_one

PARAMS = load_preset("alleyne-hedrick")
H = PARAMS.hydraulics
EH = Plant(PARAMS, "eh")
VM = SimulationSettings(compile="vm")
ROAD = Signal("road", 4, "m")
COMMAND = Signal("command", 4, "-")


# --------------------------------------------------------------------------------------------
# Grammar
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("text, kind, corners, signal, value, mode, start, end", [
    ("stuck-spool:fl@0.4", "stuck-spool", (0,), None, None, None, 0.4, math.inf),
    ("lost-actuator:rr@0.5=bypass", "lost-actuator", (3,), None, None, "bypass", 0.5,
     math.inf),
    ("lost-actuator:2@0.5..0.9=closed", "lost-actuator", (1,), None, None, "closed", 0.5, 0.9),
    ("supply-drop@0.5=0.6", "supply-drop", (0, 1, 2, 3), None, 0.6, None, 0.5, math.inf),
    ("supply-drop:rl@1=0", "supply-drop", (2,), None, 0.0, None, 1.0, math.inf),
    ("sensor-bias:z@0=-0.005", "sensor-bias", (), "z", -0.005, None, 0.0, math.inf),
    ("sensor-noise:velocities@0=1e-2", "sensor-noise", (), "velocities", 0.01, None, 0.0,
     math.inf),
    ("sensor-delay:all@0.1=0.005", "sensor-delay", (), "all", 0.005, None, 0.1, math.inf),
    ("sensor-delay:motion@0=0.005", "sensor-delay", (), "motion", 0.005, None, 0.0, math.inf),
    ("qp-fail@0.5=0.1", "qp-fail", (), None, 0.1, None, 0.5, 0.6),
    ("qp-fail@0.5..0.75", "qp-fail", (), None, 0.25, None, 0.5, 0.75),
])
def test_grammar(text, kind, corners, signal, value, mode, start, end) -> None:
    f = parse_fault(text)
    assert (f.kind, f.corners, f.signal, f.mode) == (kind, corners, signal, mode)
    assert f.start == start and f.end == pytest.approx(end)
    if value is None:
        assert f.value is None
    else:
        assert f.value == pytest.approx(value)
    assert parse_fault(f.text) == f                       # the canonical text reads back


@pytest.mark.parametrize("text, needles", [
    ("stuck-spool@0.4", ("corner", "fl, fr, rl, rr")),
    ("stuck-spool:xx@0.4", ("corner 'xx'", "fl, fr, rl, rr")),
    ("stuck-spool:fl@0.4=3", ("value '3'", "none")),
    ("stuck-spool:fl", ("no start time",)),
    ("stuck-spool:fl@-1", ("start time '-1'", "[0, 3600]")),
    ("stuck-spool:fl@nan", ("start time 'nan'",)),
    ("stuck-spool:fl@0.5..0.2", ("end time '0.2'",)),
    ("lost-actuator:fl@0.5=open", ("mode 'open'", "closed", "bypass")),
    ("supply-drop@0.5=1.5", ("supply ratio '1.5'", "[0, 1)")),
    ("supply-drop@0.5", ("supply ratio None",)),
    ("sensor-bias:zz@0=1", ("signal 'zz'", "displacements")),
    ("sensor-bias:all@0=1", ("signal 'all'", "one quantity")),
    ("sensor-noise:motion@0=1", ("signal 'motion'", "one quantity")),
    ("sensor-bias:z@0=0", ("bias '0'", "other than 0")),
    ("sensor-noise:z@0=-1", ("noise std '-1'", "> 0")),
    ("sensor-noise:z@0=1_0", ("noise std '1_0'",)),
    ("sensor-delay:z@0=0.5", ("delay '0.5'", "(0, 0.1]")),
    ("qp-fail:fl@0.5=0.1", ("target 'fl'",)),
    ("qp-fail@0.5", ("qp-fail needs its length",)),
    ("frobnicate@0.5", ("kind 'frobnicate'", "stuck-spool")),
])
def test_bad_fault_exits_2_naming_the_field(capsys, text, needles) -> None:
    assert main(["simulate", "--controller", "lqr", "--scenario", "bump", "--fault", text]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert "--fault" in err and text in err, err
    for needle in needles:
        assert needle in err, err


def test_faults_table_of_the_config(tmp_path, capsys) -> None:
    cfg = tmp_path / "faults.toml"
    cfg.write_text('[faults]\nrun = ["stuck-spool:fl@0.4", "qp-fail@0.5=0.1"]\n'
                   'check = []\nseed = 7\n')
    conf = load_config(cfg)
    assert [f.text for f in conf.study.faults] == ["stuck-spool:fl@0.4", "qp-fail@0.5=0.1"]
    assert conf.study.fault_seed == 7 and conf.check_faults == ()
    assert load_config(None).check_faults == DEFAULT_CHECK_FAULTS
    for text, needles in (('[faults]\nrun = ["stuck-spool:fl@x"]\n', ("faults.run[0]", "'x'")),
                          ('[faults]\ncheck = "stuck-spool:fl@1"\n', ("faults.check",
                                                                      "a list")),
                          ('[faults]\nseed = -2\n', ("faults.seed",)),
                          ('[faults]\nwhen = 1\n', ("unknown key faults.when",)),
                          ('[study]\nfaults = []\n', ("unknown key study.faults",))):
        cfg.write_text(text)
        assert main(["compare", "--config", str(cfg), "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "faults.toml" in err, err
        for needle in needles:
            assert needle in err, err


# --------------------------------------------------------------------------------------------
# Physics faults in a run
# --------------------------------------------------------------------------------------------


def _constant(command: float) -> object:
    return static_block("constant", [state_signal(EH), ROAD], [COMMAND],
                        lambda x, q: ca.DM(np.full(4, command)) + 0 * q)


def _flat(duration: float) -> RoadProfile:
    return RoadProfile(np.array([0.0, duration + 0.1]), np.zeros((2, 4)), 10.0, "flat")


def _faulted(faults, controller, road, duration, *, settings=VM, seed=0):
    setup = prepare_faulted_run(faults, EH, controller, road, control_dt=settings.control_dt,
                                duration=duration, seed=seed)
    return simulate(setup.plant, setup.controller, setup.road, settings, duration=duration,
                    x0=setup.x0), setup


def test_stuck_spool_keeps_its_position_after_the_fault() -> None:
    fault = parse_fault("stuck-spool:fr@0.05")
    result, _ = _faulted((fault,), _constant(0.3), _flat(0.15), 0.15)
    spool = result.states[:, 19]
    t = result.time
    after = t >= 0.05 + 1e-3     # the gate acts from the first plant step past 0.05 s
    assert np.ptp(spool[after]) == 0.0                    # frozen exactly
    before = spool[t < 0.05]
    assert np.ptp(before) > 1e-3                          # it was moving (k_v i = 3 mm)
    # frozen where it was at the fault time: within one tick of travel of the spool
    travel = np.max(np.abs(np.diff(before)))
    assert abs(spool[after][0] - spool[t <= 0.05][-1]) <= travel
    # the other spools go on to k_v i = 3 mm
    assert result.states[-1, 18] == pytest.approx(H.valve_gain * 0.3, rel=0.02)


def test_closed_valve_pressure_follows_the_piston_only() -> None:
    t = np.linspace(0.0, 0.35, 3501)
    heights = np.zeros((t.size, 4))
    heights[:, 0] = 0.02 * np.sin(2 * np.pi * 8.0 * t)    # the front-left wheel shaken
    road = RoadProfile(t, heights, 10.0, "shaker")
    fault = parse_fault("lost-actuator:fl@0=closed")
    result, _ = _faulted((fault,), _constant(0.5), road, 0.3)
    force = result.states[:, 14]
    stroke = result.signals["strokes"][:, 0]
    # continuity with no valve flow: U̇ = −β U − α A_p² ṡ, so U + α A_p² s + β ∫U dt is constant
    integral = np.concatenate([[0.0], np.cumsum(0.5 * (force[1:] + force[:-1]) * 1e-3)])
    invariant = force + H.alpha * H.piston_area ** 2 * stroke + H.beta * integral
    swing = np.ptp(force)
    assert swing > 500.0                                  # the piston moved the pressure
    # 1e-3 of the swing: the trapezoid of β∫U on 1 ms ticks errs by about
    # β T h² |Ü| / 12 ≈ 6e-5 of the swing at 8 Hz (β = 1/s, T = 0.3 s); RK4 far less
    assert np.ptp(invariant - invariant[0]) < 1e-3 * swing
    # the commanded valve (0.5) builds force at the other corners
    assert abs(result.states[-1, 15]) > 1e2


def test_noise_and_delay_reach_the_controller_as_asked() -> None:
    seen: list[np.ndarray] = []

    def probe(c, x, q):
        seen.append(np.array(x, float))
        return np.zeros(0), np.zeros(4)

    controller = PythonBlock("probe", 1e-3, [state_signal(EH), ROAD], [COMMAND], probe)
    std = 0.01
    faults = (parse_fault(f"sensor-noise:velocities@0={std}"),
              parse_fault("sensor-delay:forces@0=0.004"))
    t = np.linspace(0.0, 1.1, 1101)
    heights = np.tile(0.01 * np.sin(2 * np.pi * 3.0 * t)[:, None], (1, 4))
    road = RoadProfile(t, heights, 10.0, "slow swell")
    result, _ = _faulted(faults, controller, road, 1.0, seed=3)
    measured = np.array(seen)
    noise = measured[:, 7:14] - result.states[:, 7:14]
    # 7000 draws: the sample std is within 5 % of 0.01 (its own error is 0.85 %, 1/√(2N))
    assert np.std(noise) == pytest.approx(std, rel=0.05)
    assert abs(np.mean(noise)) < 4 * std / np.sqrt(noise.size)
    # displacements untouched; the forces are those of four ticks earlier
    np.testing.assert_array_equal(measured[:, :7], result.states[:, :7])
    np.testing.assert_array_equal(measured[4:, 14:18], result.states[:-4, 14:18])
    np.testing.assert_array_equal(measured[:4, 14:18], np.tile(result.states[0, 14:18], (4, 1)))
    # the same seed gives the same draws, another seed others
    seen.clear()
    again, _ = _faulted(faults, controller, road, 1.0, seed=3)
    np.testing.assert_array_equal(np.array(seen)[:, 7:14] - again.states[:, 7:14], noise)
    seen.clear()
    _faulted(faults, controller, road, 1.0, seed=4)
    assert not np.allclose(np.array(seen)[:, 7:14] - result.states[:, 7:14], noise)


def test_compiled_and_python_loops_agree_under_faults() -> None:
    rng = np.random.default_rng(5)
    gain = np.zeros((4, EH.n_states))
    gain[:, 7:14] = rng.normal(scale=0.5, size=(4, 7))   # velocity feedback, O(0.1) commands
    law = static_block("gain", [state_signal(EH), ROAD], [COMMAND],
                       lambda x, q: -ca.mtimes(ca.DM(gain), x) + 0 * q, sample_time=1e-3)
    as_python = PythonBlock("gain_py", 1e-3, law.inputs, law.outputs,
                            lambda c, x, q: law.step(c, x, q))
    faults = (parse_fault("sensor-bias:z@0.01=0.004"), parse_fault("sensor-noise:phi@0=0.002"),
              parse_fault("sensor-delay:velocities@0=0.002"),
              parse_fault("supply-drop@0.02=0.7"), parse_fault("lost-actuator:rl@0.03=bypass"))
    t = np.linspace(0.0, 0.25, 2501)
    road = RoadProfile(t, np.tile(0.02 * t[:, None], (1, 4)), 10.0, "ramp")
    compiled, setup_c = _faulted(faults, law, road, 0.2)
    stepped, setup_p = _faulted(faults, as_python, road, 0.2)
    assert compiled.meta["loop"] == "compiled" and stepped.meta["loop"] == "python"
    scale = np.maximum(np.ptp(stepped.states, axis=0), 1e-12)
    # the same operations in both loops: equal to rounding (1e-9 of each state's range)
    assert np.max(np.abs(compiled.states - stepped.states) / scale) < 1e-9


def test_qp_fail_window_counts_one_fallback_per_failed_solve() -> None:
    config = StudyConfig(compile="vm", processes=1)
    fault = parse_fault("qp-fail@0.1=0.1")
    run = run_one("qp-mpc@ideal", "bump", config, duration=0.5, faults=(fault,))
    clean = run_one("qp-mpc@ideal", "bump", config, duration=0.5)
    # MPC solves every 5 ms (ticks 0, 5, 10, ...): those at 0.100, 0.105, ..., 0.195 s fail
    ticks = np.arange(0, 500, 5) * 1e-3
    expected = int(np.sum((ticks >= 0.1 - 1e-12) & (ticks < 0.2 - 1e-12)))
    assert expected == 20
    assert run.result.meta["qp_fallbacks"] == expected
    assert run.result.meta["qp_fallback_reasons"] == {INJECTED_FAILURE: expected}
    assert clean.result.meta["qp_fallbacks"] == 0
    assert run.result.meta["faults"] == ["qp-fail@0.1=0.1"]
    assert run.result.road.shape[1] == 4


def test_a_fault_that_does_not_apply_is_refused() -> None:
    config = StudyConfig(compile="vm", processes=1)
    with pytest.raises(ParameterError, match="solves no QP"):
        run_one("skyhook", "bump", config, duration=0.5, faults=(parse_fault("qp-fail@0=0.1"),))
    with pytest.raises(ParameterError, match="ideal force actuators"):
        run_one("skyhook@ideal", "bump", config, duration=0.5,
                faults=(parse_fault("stuck-spool:fl@0"),))
    with pytest.raises(ParameterError, match="after the end of the run"):
        run_one("skyhook", "bump", config, duration=0.5,
                faults=(parse_fault("stuck-spool:fl@0.7"),))


# --------------------------------------------------------------------------------------------
# The check row
# --------------------------------------------------------------------------------------------


def _synthetic(strokes: np.ndarray, time: np.ndarray) -> RunOutcome:
    n = time.size
    result = SimulationResult(time=time, states=np.zeros((n, 22)), commands=np.zeros((n, 4)),
                              road=np.zeros((n, 4)),
                              signals={"strokes": strokes, "body_acc": 50.0 * strokes[:, :3]},
                              controller="synthetic", plant="full-car/eh")
    metrics = {"max_stroke": float(np.max(np.abs(strokes))), "peak_heave_acc": 2.0,
               "peak_pitch_acc": 1.0, "peak_roll_acc": 1.0}
    return RunOutcome(result, metrics)


def _wave(t: np.ndarray, rate: float, hz: float = 12.0) -> np.ndarray:
    return np.tile((0.02 * np.exp(rate * t) * np.sin(2 * np.pi * hz * t))[:, None], 3)


def test_rest_and_decay_of_known_signals() -> None:
    t = np.arange(0.0, 3.0, 1e-3)
    flat = np.zeros((t.size, 4))
    # 12 Hz: six whole periods per 0.5 s window, so RMS ratios are those of the envelope.
    # A steady sine: RMS at the end = RMS over the run, so 1 / 0.2 of the at-rest level
    assert rest_ratio(_wave(t, 0.0), t, flat) == pytest.approx(5.0, rel=0.01)
    # a decaying one: RMS over the last 0.5 s ≈ e^(−3·2.5) of the first window's: at rest
    assert rest_ratio(_wave(t, -3.0), t, flat) < 1e-2
    # decay over 0.5 s: e^(−1.5) decaying, 1 for a cycle, e^0.1 for a 20 %/s growth (1 %:
    # the envelope's change within a sampled period)
    assert decay_ratio(_wave(t, -3.0), t) == pytest.approx(np.exp(-1.5), rel=0.01)
    assert decay_ratio(_wave(t, 0.0), t) == pytest.approx(1.0, rel=0.01)
    assert decay_ratio(_wave(t, 0.2), t) == pytest.approx(np.exp(0.1), rel=0.01)
    # stationary noise of std 0.1 throughout, a bump response of 1 after t = 1 s: the noise
    # before the road moves is the quiet level, so the noisy end counts as at rest
    rng = np.random.default_rng(0)
    road = np.zeros((t.size, 4))
    road[t >= 1.0] = 0.03
    burst = np.where(t >= 1.0, np.exp(-5.0 * (t - 1.0)), 0.0) * np.sin(2 * np.pi * 1.2 * t)
    noisy = 0.1 * rng.standard_normal((t.size, 3)) + burst[:, None]
    # RMS 0.1 at the end against 2 · 0.1 + 0.2 · RMS(run) ≈ 0.24: about 0.4
    assert rest_ratio(noisy, t, road) == pytest.approx(0.1 / (0.2 + 0.2 * np.sqrt(
        np.mean(noisy ** 2, axis=0)).min()), rel=0.15)
    assert rest_ratio(noisy, t, road) < 1.0
    assert rest_ratio(noisy, t, flat) > 1.0               # without a quiet window: not


def test_fault_row_passes_and_fails_on_cases_built_for_it() -> None:
    st = CheckSettings()
    t = np.arange(0.0, 3.0, 1e-3)
    fault = parse_fault("stuck-spool:fl@0.4")
    calm = np.tile((0.05 * np.exp(-3.0 * t) * np.sin(9.4 * t))[:, None], 4)
    reference = _synthetic(0.8 * calm, t)
    passed = fault_check_row(FaultCase(fault, _synthetic(calm, t)), reference, st)
    assert passed.passed and passed.name == "fault.stuck-spool:fl@0.4"
    assert passed.figure == pytest.approx(np.max(np.abs(calm)))
    assert "+25.0 %" in passed.detail                     # 1/0.8 of the fault-free stroke
    big = _synthetic(3.0 * calm, t)                       # 0.095 m > 0.08 m
    failed = fault_check_row(FaultCase(fault, big), reference, st)
    assert not failed.passed and "stroke beyond the limit" in failed.detail
    assert "corner FL from t = 0.4 s" in failed.detail
    cycling = _synthetic(np.tile((0.01 * np.sin(2 * np.pi * 12.0 * t))[:, None], 4), t)
    unsettled = fault_check_row(FaultCase(fault, cycling), reference, st)
    assert not unsettled.passed and "not coming to rest" in unsettled.detail
    assert rest_ratio(cycling.result.signals["body_acc"], t, cycling.result.road) > 1.0
    diverged = fault_check_row(FaultCase(fault, diverged="stopped at t = 1.2 s"), reference, st)
    assert not diverged.passed and diverged.figure == "diverged"
    assert "spool stuck" in diverged.detail and "1.2 s" in diverged.detail
    with pytest.raises(ParameterError, match="does not apply"):
        fault_check_row(FaultCase(fault, not_applicable="no QP"), reference, st)


def test_fault_rows_of_a_real_controller_fail_a_stuck_spool_and_pass_a_closed_valve() -> None:
    # physics, not a built signal: a spool stuck open drives the cylinder to its stall
    # force A_p P_s = 3.46 kN, which the 14 kN/m spring answers with a stroke far beyond
    # 0.08 m; a valve lost closed locks one corner, which stays within the limit and decays.
    # Without the valve fault monitor (its safe state: tests/ehas/test_fault_monitor_runs.py)
    config = Configuration(study=StudyConfig(compile="vm", processes=1,
                                             fault_monitor=FaultMonitorSettings(enabled=False)))
    stuck, closed = parse_fault("stuck-spool:fl@0.4"), parse_fault("lost-actuator:fl@0.3=closed")
    rows = {r.name: r for r in fault_checks(config, CheckSettings(), "skyhook", "skyhook",
                                            faults=(stuck, closed, parse_fault("qp-fail@0=1")))}
    assert set(rows) == {"fault.stuck-spool:fl@0.4", "fault.lost-actuator:fl@0.3=closed"}
    assert not rows["fault.stuck-spool:fl@0.4"].passed
    assert rows["fault.stuck-spool:fl@0.4"].figure > 0.1
    assert "stroke beyond the limit" in rows["fault.stuck-spool:fl@0.4"].detail
    assert rows["fault.lost-actuator:fl@0.3=closed"].passed
    assert rows["fault.lost-actuator:fl@0.3=closed"].figure < 0.08


def test_fault_spec_is_checked() -> None:
    with pytest.raises(ParameterError, match="kind"):
        FaultSpec("melt", 0.0)
    with pytest.raises(ParameterError, match="end"):
        FaultSpec("qp-fail", 1.0, 0.5)


# --------------------------------------------------------------------------------------------
# compare: scenarios x faults
# --------------------------------------------------------------------------------------------


def test_simulate_json_gives_the_faulted_run_and_its_degradation(tmp_path, capsys) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text('[study]\ncompile = "vm"\n[faults]\nseed = 5\n')
    code = main(["simulate", "--controller", "skyhook", "--scenario", "bump", "--duration",
                 "0.6", "--config", str(cfg), "--json", "--fault", "supply-drop@0.3=0.5",
                 "--fault", "sensor-noise:z_dot@0=0.01"])
    assert code == 0
    doc = json.loads(capsys.readouterr().out)
    assert [f["fault"] for f in doc["faults"]] == ["supply-drop@0.3=0.5",
                                                   "sensor-noise:z_dot@0=0.01"]
    assert doc["meta"]["run"]["faults"] == [f["fault"] for f in doc["faults"]]
    # the valve fault monitor ran and did not trip: the spools follow their commands
    assert doc["meta"]["run"]["monitor_trips"] == [None] * 4
    assert doc["meta"]["fault_seed"] == 5
    m, free = doc["metrics"], doc["fault_free"]
    for key in ("peak_heave_acc", "min_pressure_margin"):
        assert doc["degradation_pct"][key] == pytest.approx(
            100.0 * (m[key] - free[key]) / free[key], rel=1e-9)
    # the margin is taken against the halved supply: it falls by at least half of P_s
    assert free["min_pressure_margin"] - m["min_pressure_margin"] > 0.5 * H.supply_pressure \
        - abs(free["min_pressure_margin"] - H.supply_pressure) - 1e-6


def test_compare_reports_each_fault_against_the_fault_free_run(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("EHAS_NO_PLOTS", "1")
    cfg = tmp_path / "c.toml"
    cfg.write_text('[study]\ncompile = "vm"\nprocesses = 1\n')
    out = tmp_path / "out"
    code = main(["compare", "--config", str(cfg), "--out", str(out), "--controllers",
                 "skyhook,skyhook@ideal", "--scenarios", "bump", "--bump-duration", "0.6",
                 "--fault", "lost-actuator:fl@0.3=bypass", "--no-plots"])
    assert code == 0
    doc = json.loads((out / "results.json").read_text())
    bump = doc["scenarios"]["bump"]
    record = bump["faults"]["lost-actuator:fl@0.3=bypass"]
    assert record["description"].startswith("actuator lost (bypass open) at corner FL")
    assert set(record["controllers"]) == {"skyhook"}
    assert "ideal" in record["not_applicable"]["skyhook@ideal"]
    faulted = record["controllers"]["skyhook"]
    free = bump["controllers"]["skyhook"]
    for key in ("peak_heave_acc", "max_stroke"):
        want = 100.0 * (faulted[key] - free[key]) / free[key]
        assert faulted["degradation_pct"][key] == pytest.approx(want, rel=1e-9)
    assert isinstance(faulted["limits_ok"], bool) and "broken_limits" in faulted
    assert faulted["run"]["monitor_trips"] == [None] * 4   # an open bypass: no valve fault
    assert faulted["max_actuator_force"] != free["max_actuator_force"]
    assert doc["meta"]["faults"] == {"lost-actuator:fl@0.3=bypass":
                                     record["description"]}
    text = (out / "report.md").read_text()
    assert "## Faults" in text and "bump under `lost-actuator:fl@0.3=bypass`" in text


def test_faults_table_sets_the_valve_fault_monitor(tmp_path, capsys) -> None:
    cfg = tmp_path / "monitor.toml"
    cfg.write_text('[faults]\nmonitor = false\nmonitor_threshold = 0.001\n'
                   'monitor_confirm_time = 0.02\n')
    monitor = load_config(cfg).study.fault_monitor
    assert (monitor.enabled, monitor.threshold, monitor.confirm_time) == (False, 0.001, 0.02)
    assert load_config(None).study.fault_monitor == FaultMonitorSettings()
    for text, needle in (('[faults]\nmonitor = 1\n', "faults.monitor"),
                         ('[faults]\nmonitor_threshold = -1.0\n', "faults.monitor_threshold"),
                         ('[faults]\nmonitor_confirm_time = true\n',
                          "faults.monitor_confirm_time")):
        cfg.write_text(text)
        assert main(["compare", "--config", str(cfg), "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "monitor.toml" in err and needle in err, err
