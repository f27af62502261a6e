"""The ``ehas`` command line: exit codes, JSON contracts and usage errors."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from ehas.cli import main
from ehas.metrics import METRIC_NAMES
from ehas.studies import COMPARED


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "ehas.cli", *args], capture_output=True,
                          text=True, timeout=600)


@pytest.mark.parametrize("args, needle", [
    (["simulate", "--controller", "fuzzy-pid", "--scenario", "bump"], "fuzzy-pid"),
    (["simulate", "--controller", "lqr", "--scenario", "iso-Z"], "iso-Z"),
    (["simulate", "--controller", "lqr@fast", "--scenario", "bump"], "lqr@fast"),
    (["simulate", "--controller", "lqr", "--scenario", "bump", "--speed", "-3"], "--speed"),
    (["simulate", "--controller", "lqr", "--scenario", "bump", "--duration", "0"],
     "--duration"),
    (["simulate", "--scenario", "bump"], "--controller"),
    (["compare", "--config", "/nonexistent/ehas.toml"], "ehas.toml"),
    (["compare", "--controllers", "passive,banana"], "banana"),
    (["frobnicate"], "frobnicate"),
])
def test_usage_errors_exit_2_with_one_line(args: list[str], needle: str, capsys) -> None:
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err
    assert len(err.splitlines()) == 1


def test_bad_config_values_exit_2(tmp_path, capsys) -> None:
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[vehicle]\nsprung_mass = -5.0\n")
    assert main(["simulate", "--controller", "passive", "--scenario", "bump", "--config",
                 str(cfg)]) == 2
    assert "sprung_mass" in capsys.readouterr().err
    cfg.write_text("[study]\nwarp_speed = 9\n")
    assert main(["compare", "--config", str(cfg)]) == 2
    assert "warp_speed" in capsys.readouterr().err


def test_help_exits_0() -> None:
    proc = run_cli("--help")
    assert proc.returncode == 0 and "compare" in proc.stdout
    for cmd in ("simulate", "compare", "check", "codegen"):
        proc = run_cli(cmd, "--help")
        assert proc.returncode == 0, proc.stderr


def test_simulate_json_only_on_stdout(tmp_path) -> None:
    proc = run_cli("simulate", "--controller", "skyhook@ideal", "--scenario", "bump",
                   "--duration", "1.0", "--json", "--plot", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)  # nothing but JSON on stdout
    assert set(METRIC_NAMES) <= set(doc["metrics"])
    assert doc["metrics"]["min_pressure_margin"] is None  # ideal actuator: not applicable
    assert isinstance(doc["metrics"]["limits_ok"], bool)
    assert "stage" not in proc.stderr  # --json and no terminal: no progress
    # files named by controller and scenario, so a second run does not overwrite the first
    assert (tmp_path / "skyhook-ideal_bump_body_acc.png").exists()
    assert (tmp_path / "skyhook-ideal_bump_strokes.png").exists()


def test_progress_goes_to_stderr_never_to_stdout() -> None:
    proc = run_cli("simulate", "--controller", "skyhook@ideal", "--scenario", "bump",
                   "--duration", "0.5", "--json", "--progress")
    assert proc.returncode == 0, proc.stderr
    json.loads(proc.stdout)                     # stdout is JSON alone
    assert "stage simulate skyhook@ideal on bump" in proc.stderr and "done in" in proc.stderr
    assert "stage" not in proc.stdout and "\r" not in proc.stdout


def test_simulate_warns_of_broken_limits() -> None:
    # The default RMPC through the EH actuators on ISO-D: the load pressure leaves the
    # supply pressure (margin < 0) and the physical clip acts; both must be named on stderr
    # and marked in the JSON.
    proc = run_cli("simulate", "--controller", "rmpc", "--scenario", "iso-D", "--json",
                   "--duration", "20")
    assert proc.returncode == 0, proc.stderr
    m = json.loads(proc.stdout)["metrics"]
    assert m["min_pressure_margin"] < 0 and m["clip_count"] > 0
    assert m["limits_ok"] is False
    assert {"pressure_margin", "pressure_clip"} <= set(m["broken_limits"])
    warning = [ln for ln in proc.stderr.splitlines() if "warning" in ln]
    assert len(warning) == 1 and "pressure_margin" in warning[0]


def test_compare_json_schema(tmp_path) -> None:
    """Every metric key for every controller and scenario (schema, not numbers)."""
    proc = run_cli("compare", "--json", "--out", str(tmp_path), "--bump-duration", "0.5",
                   "--iso-duration", "0.5", "--no-plots")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert set(doc) == {"scenarios", "meta"}
    assert set(doc["scenarios"]) == {"bump", "bump-paper", "iso-C"}
    for scenario in doc["scenarios"].values():
        controllers = scenario["controllers"]
        assert set(controllers) == set(COMPARED)  # EH and @ideal variants
        for metrics in controllers.values():
            assert set(METRIC_NAMES) <= set(metrics)
            for key in METRIC_NAMES:
                assert metrics[key] is None or isinstance(metrics[key], int | float)
            assert isinstance(metrics["limits_ok"], bool)
            assert metrics["limits_ok"] == (metrics["broken_limits"] == [])
    for key in ("ehas", "casadi", "osqp", "params", "seed", "time"):
        assert key in doc["meta"]
    assert json.loads((tmp_path / "results.json").read_text()) == doc
    assert "peak_heave_acc" in (tmp_path / "report.md").read_text()


DATA = Path(__file__).resolve().parents[1] / "data"


@pytest.mark.parametrize("config, failing", [
    # the in-process twins in tests/ehas/test_checks.py check every row of the three; the
    # CLI's exit path is the same for all, so two of them run with the slow tests only
    pytest.param("bad_design_rho5.toml", "hurwitz", marks=pytest.mark.slow),
    ("bad_design_short_horizon.toml", "sampled_data"),
    pytest.param("bad_design_singular.toml", "decoupling.rank", marks=pytest.mark.slow),
])
def test_check_exits_1_naming_the_failing_check(config: str, failing: str) -> None:
    proc = run_cli("check", "--quick", "--config", str(DATA / config))
    assert proc.returncode == 1, proc.stderr
    fail_lines = [line for line in proc.stdout.splitlines() if line.startswith("FAIL")]
    assert any(line.split()[1] == failing for line in fail_lines), proc.stdout
    proc = run_cli("check", "--quick", "--json", "--config", str(DATA / config))
    doc = json.loads(proc.stdout)
    assert proc.returncode == 1
    assert failing in {r["name"] for r in doc["checks"] if not r["passed"]}


@pytest.mark.slow  # ~10 CPU-min: the LMI bisection of the force-rate design runs on SCS
def test_check_exits_0_on_the_default_design() -> None:
    # the whole check, as a user runs it before a test drive (issue #12): every design,
    # constraint and fault row PASS; the stuck spool survives because the valve fault
    # monitor cuts the corner off in time (tests/ehas/test_fault_monitor_runs.py has the
    # same row failing without it)
    proc = run_cli("check", "--json")
    doc = json.loads(proc.stdout)
    failed = {r["name"]: r["detail"] for r in doc["checks"] if not r["passed"]}
    assert not failed, failed
    assert proc.returncode == 0 and doc["passed"]
    assert doc["parameters"] == "alleyne-hedrick"
    assert doc["config"] == "defaults"
    rows = {r["name"]: r for r in doc["checks"]}
    for scenario in ("bump", "iso-C"):
        assert {f"constraints.{scenario}.{k}" for k in
                ("stroke", "tyre_load", "force", "pressure_margin")} <= set(rows)
    assert {"lmi.robust_margin", "internal_dynamics.eh", "codegen"} <= set(rows)
    # every default fault has its row; the monitor acted on the stuck spool only where a
    # spool disagrees with its command, and never on the sensor-noise and bias rows
    assert {f"fault.{f}" for f in (
        "stuck-spool:fl@0.4", "sensor-delay:motion@0=0.005",
        "sensor-noise:spools@0=1e-05")} <= set(rows)
    assert "FL to its safe state" in rows["fault.stuck-spool:fl@0.4"]["detail"]
    for name, row in rows.items():
        if name.startswith(("fault.sensor-noise", "fault.sensor-bias",
                            "fault.sensor-delay:motion")):
            assert "valve fault monitor: no trip" in row["detail"], (name, row["detail"])


@pytest.mark.slow  # the whole check, as above, on the seed-consistent actuator
def test_check_exits_0_on_seed_consistent() -> None:
    proc = run_cli("check", "--json", "--config", str(DATA / "seed_consistent.toml"))
    doc = json.loads(proc.stdout)
    failed = {r["name"]: r["detail"] for r in doc["checks"] if not r["passed"]}
    assert not failed, failed
    assert proc.returncode == 0 and doc["passed"]
    assert any(r["name"].startswith("fault.") for r in doc["checks"])
    assert doc["parameters"] == "seed_consistent.toml (preset seed-consistent)"


@pytest.fixture
def derivations(monkeypatch):
    """Counts the calls of the RMPC derivation engine, from an empty design cache."""
    import ehas.design.fullcar.rmpc as fullcar_rmpc
    import ehas.design.fullcar.rmpc_paper as paper_rmpc
    from ehas.design_cache import DEFAULT_CACHE

    DEFAULT_CACHE.clear()
    calls: list[int] = []
    engine = fullcar_rmpc.derive_rmpc

    def counted(*args, **kwargs):
        calls.append(1)
        return engine(*args, **kwargs)

    monkeypatch.setattr(fullcar_rmpc, "derive_rmpc", counted)
    monkeypatch.setattr(paper_rmpc, "derive_rmpc", counted)
    yield calls
    DEFAULT_CACHE.clear()


def test_check_on_the_seed_actuator_fails_road_holding_with_the_actuator_named(
        capsys, derivations) -> None:
    code = main(["check", "--quick", "--json", "--config", str(DATA / "seed_actuator.toml")])
    assert code == 1
    # the whole check (design checks, EH modes, both constraint runs, the fault runs,
    # codegen) derives its design once; before the design cache it derived it four times
    assert len(derivations) == 1
    doc = json.loads(capsys.readouterr().out)
    assert doc["parameters"] == "seed_actuator.toml (preset seed)" and not doc["passed"]
    rows = {r["name"]: r for r in doc["checks"]}
    bump = rows["constraints.bump.tyre_load"]
    assert not bump["passed"]
    # the same actuators commanded zero force break the limit by themselves
    limit = float(bump["limit"].split()[1])
    zero = float(bump["detail"].split("zero force demand: ")[1].split()[0])
    assert zero > limit
    # and the design-level checks are not what fails
    assert all(rows[k]["passed"] for k in ("hurwitz", "internal_dynamics", "sampled_data",
                                           "lmi.robust_margin"))
    # the file's [faults] check gives its two fault rows, each naming its fault
    faults = [r for r in doc["checks"] if r["name"].startswith("fault.")]
    assert [r["name"] for r in faults] == ["fault.lost-actuator:fl@0.3=bypass",
                                           "fault.supply-drop@0.3=0.5"]
    assert "corner FL from t = 0.3 s" in faults[0]["detail"]
    assert all(r["limit"] == "<= 0.08 m, settles" for r in faults)


@pytest.mark.parametrize("controller", ["skyhook", "rmpc"])
def test_codegen_exports_compiles_and_verifies(tmp_path, controller: str, capsys,
                                               derivations) -> None:
    code = main(["codegen", "--controller", controller, "--out", str(tmp_path / "sky"),
                 "--json"])
    assert code == 0, capsys.readouterr().err
    # export, operating samples and the closed-loop comparison share one build (before:
    # three derivations of the rmpc design)
    assert len(derivations) == (1 if controller == "rmpc" else 0)
    doc = json.loads(capsys.readouterr().out)
    # the law (with the FOPID force loop and, for rmpc, the adaptive FLS and robust
    # states), compiled from the generated C: the
    # same operations in the same order as CasADi's VM, so 1000 operating-region samples
    # agree to 1e-12 relative and the closed-loop bump run to 1e-9 of each state's range
    assert doc["verified_samples"] == 1000 and doc["max_rel_error"] <= 1e-12
    assert doc["closed_loop_max_state_error"] <= 1e-9
    assert (tmp_path / "sky" / "README.md").exists()
    proc = run_cli("codegen", "--controller", "qp-mpc", "--float", "--out",
                   str(tmp_path / "qp"))
    assert proc.returncode == 2 and "double only" in proc.stderr


@pytest.mark.slow
def test_codegen_exports_the_qp_mpc_route_and_verifies_it(tmp_path, capsys) -> None:
    code = main(["codegen", "--controller", "qp-mpc", "--out", str(tmp_path / "qp"), "--json"])
    assert code == 0, capsys.readouterr().err
    doc = json.loads(capsys.readouterr().out)
    assert doc["route"].startswith("daqp") and doc["n_variables"] == 80
    for key in ("recorded", "scaled"):
        v = doc["verification"][key]
        # the compiled DAQP route against the controller's Python route, every MPC step
        # of 1 s bump + 1 s ISO-C: 1e-6 N (FIRST_MOVE_TOL_N), same active sets/fallbacks
        assert v["max_first_move_error_N"] <= 1e-6 and v["steps"] == 400
        assert v["active_set_mismatches"] == 0 and v["fallback_mismatches"] == 0
    assert doc["verification"]["scaled"]["soft_active_steps"] > 0
    assert (tmp_path / "qp" / "daqp" / "LICENSE").exists()


def test_codegen_missing_compiler_exits_1(tmp_path) -> None:
    env = {**os.environ, "CC": "no-such-cc-9000"}
    proc = subprocess.run([sys.executable, "-m", "ehas.cli", "codegen", "--controller",
                           "skyhook@ideal", "--out", str(tmp_path)], capture_output=True,
                          text=True, env=env, timeout=600)
    assert proc.returncode == 1
    assert "no-such-cc-9000" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
