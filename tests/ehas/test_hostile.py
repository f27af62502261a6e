"""Hostile inputs, faults and interruptions (issue #16): each case was a traceback, a hang, a
memory blow-up or a silent wrong result before; each must now be a typed error (exit 2,
one line), a refusal before any work, or a clean interruption (exit 130)."""

from __future__ import annotations

import errno
import importlib.util
import json
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ehas import cli
from ehas.budget import estimate_run, rk4_check
from ehas.config import load_config
from ehas.errors import ParameterError
from ehas.models.params import DEFAULT_PRESET, load_preset
from ehas.models.plant import Plant
from ehas.models.road import load_road_csv
from ehas.solvers import atomic
from ehas.solvers.stability import RK4_REAL_AXIS_LIMIT, rk4_amplification, rk4_max_step

DATA = Path(__file__).resolve().parents[1] / "data" / "hostile"


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = cli.main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def _one_line_error(err: str, *names: str) -> None:
    lines = [ln for ln in err.strip().splitlines() if not ln.startswith("stage ")]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for name in names:
        assert name in lines[0], (name, lines[0])


# -- typed errors of hostile configuration files (exit 2, one line naming the field) --------

@pytest.mark.parametrize(("name", "field"), [
    ("plant_dt_tiny.toml", "plant_dt"),
    ("seed_300_digits.toml", "seed"),
    ("seed_string.toml", "seed"),
    ("speed_bool.toml", "bump_speed_kmh"),
    ("scenarios_empty.toml", "scenarios"),
    ("not_utf8.toml", "UTF-8"),
    ("spool_fast.toml", "spool_time_constant"),
    ("bump_speed_1kmh.toml", "bump_speed_kmh"),
])
def test_hostile_config_is_refused_before_any_run(name, field, capsys):
    code, out, err = _run(["simulate", "--controller", "lqr", "--scenario", "bump",
                           "--config", str(DATA / name)], capsys)
    assert code == 2
    _one_line_error(err, field)


@pytest.mark.parametrize("command", ["compare", "montecarlo"])
def test_fast_spool_is_refused_before_any_design(command, tmp_path, capsys):
    """compare and montecarlo build their designs first (the QP-MPC's design simulates
    its force loop): the integrator's stability is checked before that, so the message
    names the spool, not a runaway of that identification run."""
    argv = [command, "--config", str(DATA / "spool_fast.toml"), "--out", str(tmp_path / "o")]
    if command == "montecarlo":
        argv += ["--samples", "2", "--workers", "0", "--controllers", "lqr"]
    code, _, err = _run(argv, capsys)
    assert code == 2
    _one_line_error(err, "spool_time_constant", "plant_dt")
    assert "runaway" not in err
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_horizon_1e300_is_refused_by_check(capsys):
    code, _, err = _run(["check", "--quick", "--config", str(DATA / "horizon_1e300.toml")],
                        capsys)
    assert code == 2
    _one_line_error(err, "horizon")


@pytest.mark.parametrize(("argv", "field"), [
    (["--duration", "0.0015"], "--duration"),   # 1 tick: was "got 1 sample"
    (["--duration", "3600"], "--duration"),     # 12 GB estimated: over the budget
    (["--speed", "1e9"], "--speed"),
    (["--speed", "0.01"], "--speed"),           # the bump is never reached: all-zero metrics
])
def test_meaningless_or_huge_cli_runs_are_refused(argv, field, capsys):
    code, _, err = _run(["simulate", "--controller", "passive", "--scenario", "bump", *argv],
                        capsys)
    assert code == 2
    _one_line_error(err, field)


def test_bump_duration_zero_is_not_ignored(capsys, tmp_path):
    code, _, err = _run(["compare", "--controllers", "lqr", "--scenarios", "bump",
                         "--bump-duration", "0", "--out", str(tmp_path / "o")], capsys)
    assert code == 2
    _one_line_error(err, "bump_duration")


# -- resource estimate and RK4 stability ----------------------------------------------------

def test_memory_estimate_scales_with_plant_steps():
    plant = Plant(load_preset(DEFAULT_PRESET), "eh")
    a = estimate_run(plant, 20.0, 1e-4, 1e-3)
    b = estimate_run(plant, 20.0, 1e-5, 1e-3)
    assert a.plant_steps == 200100 and a.ticks == 20000
    # the road part is proportional to the plant steps; ten times the steps, >5x the bytes
    assert 5 < b.bytes / a.bytes < 10


def test_rk4_limit_is_the_analytic_real_axis_root():
    h, lam = rk4_max_step([-1.0])
    assert h == pytest.approx(RK4_REAL_AXIS_LIMIT, rel=1e-9)
    assert rk4_amplification(-RK4_REAL_AXIS_LIMIT) == pytest.approx(1.0, abs=1e-9)
    # on the imaginary axis the limit is 2*sqrt(2) (|R(i y)| = 1 at y = sqrt(8))
    assert rk4_max_step([-1e-12 + 1j])[0] == pytest.approx(np.sqrt(8.0), rel=1e-6)


def test_rk4_check_names_the_spool_for_a_fast_spool():
    params = load_preset(DEFAULT_PRESET)
    fast = load_config(DATA / "spool_fast.toml").params
    check = rk4_check(Plant(fast, "eh"), 1e-4)
    # the spool mode is -1/tau = -5e5 1/s: RK4 needs h <= 2.785 / 5e5 = 5.57 us
    assert not check.stable
    assert check.max_stable_dt == pytest.approx(RK4_REAL_AXIS_LIMIT * 2e-6, rel=1e-6)
    assert check.state.startswith("x_v") and "spool_time_constant" in check.parameter
    assert rk4_check(Plant(params, "eh"), 1e-4).stable


# -- CSV cells are parsed strictly ---------------------------------------------------------

@pytest.mark.parametrize("name", ["csv_underscore.csv", "csv_hex.csv", "csv_nan.csv"])
def test_csv_cells_are_strict(name):
    with pytest.raises(ParameterError, match="line 3"):
        load_road_csv(DATA / name, speed=10.0, duration=0.1, dt=1e-3, wheelbase=2.7)


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.text(st.characters(blacklist_categories=("Cs",)), max_size=12))
def test_csv_cell_property(tmp_path, cell):
    # any cell text: a finite road or a ParameterError, never another exception
    path = tmp_path / "road.csv"
    path.write_text(f"distance_m,height_m\n0,0\n1,{cell}\n", encoding="utf-8")
    try:
        road = load_road_csv(path, speed=10.0, duration=0.1, dt=1e-3, wheelbase=2.7)
    except ParameterError:
        return
    assert np.all(np.isfinite(road.heights))


# -- safe outputs ---------------------------------------------------------------------------

@pytest.mark.parametrize("where", ["file", "under_file", "read_only", "empty"])
def test_unwritable_out_is_refused_before_any_run(where, tmp_path, capsys):
    target = tmp_path / "f"
    target.write_text("x")
    if where == "file":
        out = target
    elif where == "under_file":
        out = target / "sub"
    elif where == "empty":  # was: the current folder
        out = ""
    else:
        out = tmp_path / "ro"
        out.mkdir()
        out.chmod(0o500)
        if os.access(out, os.W_OK):  # root ignores permissions
            pytest.skip("running as root: a read-only folder is writable")
    start = time.perf_counter()
    code, _, err = _run(["compare", "--controllers", "lqr", "--scenarios", "bump",
                         "--out", str(out)], capsys)
    assert code == 2
    _one_line_error(err, "--out")
    assert time.perf_counter() - start < 5.0  # before the runs (a run takes longer)


def test_full_disk_keeps_the_previous_results(tmp_path, monkeypatch):
    path = tmp_path / "results.json"
    atomic.write_text(path, json.dumps({"ok": 1}))
    real_fdopen = os.fdopen

    class Full:
        def __init__(self, handle):
            self.handle = handle

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.handle.close()
            return False

        def write(self, data):
            self.handle.write(data[: len(data) // 2])
            raise OSError(errno.ENOSPC, "No space left on device")

        def __getattr__(self, name):
            return getattr(self.handle, name)

    monkeypatch.setattr(atomic.os, "fdopen", lambda fd, mode: Full(real_fdopen(fd, mode)))
    with pytest.raises(ParameterError, match="No space left"):
        atomic.write_text(path, json.dumps({"new": list(range(1000))}), option="--out")
    assert json.loads(path.read_text()) == {"ok": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["results.json"]  # no temp file left


def test_save_into_a_folder_writes_inside_it(tmp_path, capsys):
    folder = tmp_path / "runs"
    folder.mkdir()
    code, _, err = _run(["simulate", "--controller", "passive", "--scenario", "bump",
                         "--duration", "0.5", "--save", str(folder)], capsys)
    assert code == 0, err
    assert [p.name for p in folder.iterdir()] == ["passive_bump.npz"]
    assert not (tmp_path / "runs.npz").exists()


def test_zero_reference_gives_no_percent_not_a_crash(tmp_path):
    from ehas import report
    metrics = {"passive": {"peak_heave_acc": 0.0, "peak_pitch_acc": 1.0, "peak_roll_acc": None},
               "lqr": {"peak_heave_acc": 0.5, "peak_pitch_acc": 0.5, "peak_roll_acc": None}}
    assert report.change_or_none(0.5, 0.0) is None
    assert report.change_or_none(0.5, 1.0) == pytest.approx(-50.0)
    path = report.plot_reductions(metrics, "bump", tmp_path)
    assert path.stat().st_size > 0


# -- interruption ---------------------------------------------------------------------------

def _load_interrupt_bench():
    """The /proc helpers and the small comparison of benchmarks/bench_interrupt.py (one copy:
    the benchmark times what this test asserts)."""
    path = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_interrupt.py"
    spec = importlib.util.spec_from_file_location("bench_interrupt", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


_BENCH = _load_interrupt_bench()
_alive = _BENCH.alive
_start_compare = _BENCH.start


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc")
@pytest.mark.parametrize("signum", [signal.SIGINT,
                                    pytest.param(signal.SIGTERM, marks=pytest.mark.slow)])
def test_interrupt_exits_130_without_orphans(signum, tmp_path):
    # The time from the signal to the exit (target <= 2 s) is measured by
    # benchmarks/bench_interrupt.py, not here: wall time on a shared machine is noise.  The
    # test asserts the behaviour: exit 130 with one line, no hang, no orphan, results kept.
    proc, kids = _start_compare(tmp_path)
    assert len(kids) >= 2
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=20)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and err.strip().splitlines()[-1].startswith("ehas: interr")
    time.sleep(0.5)
    assert [k for k in kids if _alive(k)] == []
    doc = json.loads((tmp_path / "out" / "results.json").read_text())
    assert doc["meta"]["interrupted"] is True


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc")
def test_workers_die_with_a_killed_parent(tmp_path):
    proc, kids = _start_compare(tmp_path)
    proc.kill()
    proc.wait(10)
    deadline = time.time() + 5
    while time.time() < deadline and any(_alive(k) for k in kids):
        time.sleep(0.1)
    assert [k for k in kids if _alive(k)] == []


# -- property: the CLI argument space -------------------------------------------------------

_NUM = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr),
                 st.integers(-10**30, 10**30).map(str), st.sampled_from(["", "1_0", "abc"]))


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(speed=_NUM, duration=_NUM, seed=_NUM)
def test_cli_simulate_arguments_never_trace(speed, duration, seed, capsys, tmp_path):
    # refusals only: a duration the budget accepts is bounded to 0.05 s of simulation
    try:
        d = float(duration)
        if d > 0.05:
            duration = "0.05" if np.isfinite(d) and d <= 3600 else duration
    except ValueError:
        pass
    code, out, err = _run(["simulate", "--controller", "passive", "--scenario", "bump",
                           "--speed", speed, "--duration", duration, "--seed", seed,
                           "--json"], capsys)
    assert code in (0, 1, 2)
    assert "Traceback" not in err
    if code == 0:
        json.loads(out, parse_constant=lambda c: pytest.fail(f"{c} in JSON"))
    assert list(tmp_path.iterdir()) == []


def test_check_reports_rk4_instability_as_a_fail_row():
    from ehas import checks
    cfg = checks._as_config(load_config(DATA / "spool_fast.toml"), None, None)
    row = checks._rk4_check(cfg)
    assert not row.passed and "spool_time_constant" in row.detail
    assert row.figure == pytest.approx(RK4_REAL_AXIS_LIMIT * 2e-6 / 1e-4, rel=1e-6)
    assert checks._rk4_check(checks._as_config(load_config(None), None, None)).passed


_TOML_VALUE = st.one_of(
    st.booleans().map(lambda b: "true" if b else "false"),
    st.integers(-10**40, 10**40).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(
        lambda f: "nan" if f != f else ("inf" if f == float("inf") else
                                        ("-inf" if f == -float("inf") else repr(f)))),
    st.text(st.characters(blacklist_categories=("Cs", "Cc")), max_size=8).map(json.dumps),
    st.sampled_from(["[]", '["bump"]', '["nope"]', "[1, 2]", "{}"]))
_STUDY_KEYS = st.sampled_from(["seed", "plant_dt", "control_dt", "bump_speed_kmh",
                               "iso_duration", "scenarios", "controllers", "processes",
                               "memory_budget_mb", "force_loop", "unknown_key"])


@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.dictionaries(_STUDY_KEYS, _TOML_VALUE, max_size=4),
       st.binary(max_size=6))
def test_toml_reader_property(tmp_path, table, junk):
    # any [study] table, with or without trailing junk bytes: a configuration or a
    # ParameterError, never another exception
    path = tmp_path / "c.toml"
    text = "[study]\n" + "".join(f"{k} = {v}\n" for k, v in table.items())
    path.write_bytes(text.encode("utf-8") + junk)
    try:
        config = load_config(path)
    except ParameterError:
        return
    study = config.study
    assert np.isfinite(study.plant_dt) and study.scenarios and study.controllers


def test_run_record_carries_solver_figures_into_json():
    from types import SimpleNamespace

    from ehas.studies import run_record
    result = SimpleNamespace(clip_count=np.int64(3), meta={
        "loop": "python", "qp_fallbacks": np.int64(2), "qp_statuses": {"solved": 98,
                                                                        "max_iter": 2},
        "qp_solve_time_max_s": np.float64(np.nan), "wall_time": 1.0})
    record = run_record(SimpleNamespace(result=result, metrics={}))
    assert record == {"clip_count": 3, "loop": "python", "qp_fallbacks": 2,
                      "qp_statuses": {"solved": 98, "max_iter": 2},
                      "qp_solve_time_max_s": None}
    json.dumps(record, allow_nan=False)  # plain JSON, no NaN
