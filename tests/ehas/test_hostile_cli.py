"""Property-based tests of the CLI argument space of ``compare``, ``check``, ``montecarlo``,
``pareto`` and ``codegen`` (issue #16, item 11; ``simulate`` and the TOML and CSV readers
are in test_hostile.py).

Properties of every generated argument set:

* the exit code is 0, 1 or 2, and no exception escapes :func:`ehas.cli.main` (in a shell,
  a traceback) nor does stderr carry one;
* ``--json`` stdout is strict JSON: no NaN or Infinity;
* nothing is written outside ``--out``: the tree of a scratch folder holding the working
  directory, the configurations and the outputs is compared before and after the command.

The work is bounded.  Most generated sets are refused by validation before any run.  Those
that pass it reach a runner injected in this process instead of the simulator
(:class:`_Injected`: a synthetic run of 0.6 s with the real metrics and limits computed on
it, synthetic check rows with a NaN figure, a one-file export, sweep tasks whose records
are the synthetic run's metrics), so that the commands' own writing of results.json,
reports, stores and JSON is exercised for real.  Hypothesis runs derandomized with a small
``max_examples``: the examples are the same on every run and in CI.

Every case of the issue's list has a corpus file under ``tests/data/hostile/`` or a named
test (:data:`CASES`, checked by ``test_every_listed_case_has_a_corpus_file_or_a_test``).
"""

from __future__ import annotations

import json
import os
import tempfile
import zlib
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ehas import checks, cli, studies
from ehas.design.lyapunov import CheckResult
from ehas.metrics import ride_metrics
from ehas.models.params import DEFAULT_PRESET, load_preset
from ehas.solvers import atomic
from ehas.solvers.integrate import SimulationResult
from ehas.sweep import engine, montecarlo, pareto

TESTS = Path(__file__).resolve().parents[1]
DATA = TESTS / "data" / "hostile"

_SETTINGS = settings(max_examples=25, deadline=None, derandomize=True, database=None,
                     suppress_health_check=[HealthCheck.function_scoped_fixture,
                                            HealthCheck.too_slow])

# -- the injected runner --------------------------------------------------------------------

_PARAMS = load_preset(DEFAULT_PRESET)
_STATIC = np.asarray(_PARAMS.vehicle.static_tyre_loads())


def _synthetic_metrics(controller: str, scenario: str, seed: int = 0
                       ) -> tuple[SimulationResult, dict[str, Any]]:
    """A 0.6 s run of small random signals (seeded by the names) and its real metrics."""
    rng = np.random.default_rng(zlib.crc32(f"{controller}/{scenario}/{seed}".encode()))
    n = 600
    t = np.arange(n) * 1e-3
    ideal = str(controller).endswith("@ideal")
    signals = {"body_acc": 0.5 * rng.standard_normal((n, 3)),
               "strokes": 0.01 * rng.standard_normal((n, 4)),
               "tyre_loads": 300.0 * rng.standard_normal((n, 4)),
               "forces": 200.0 * rng.standard_normal((n, 4)),
               "pressure_margin": (np.full((n, 4), np.inf) if ideal
                                   else 5e6 + 1e5 * rng.standard_normal((n, 4))),
               "clip_active": np.zeros((n, 4))}
    result = SimulationResult(time=t, states=np.zeros((n, 14)), commands=np.zeros((n, 4)),
                              road=np.zeros((n, 4)), signals=signals,
                              controller=str(controller), plant="ideal" if ideal else "eh",
                              meta={"loop": "injected"})
    metrics = ride_metrics(t, signals["body_acc"], signals["strokes"], signals["tyre_loads"],
                           _STATIC, signals["forces"],
                           pressure_margin=None if ideal else signals["pressure_margin"])
    metrics["clip_count"] = 0
    return result, metrics


def _fake_run_one(controller: Any, scenario: str, config: Any = None, **_: Any
                  ) -> studies.RunOutcome:
    result, metrics = _synthetic_metrics(controller, scenario)
    return studies.RunOutcome(result, metrics)


def _fake_pooled(jobs: Any, *, workers: int, on_done: Any = None, total: Any = None,
                 finished: Any = None) -> Any:
    results = {}
    for key, function, args, kwargs in jobs:
        results[key] = function(*args, **kwargs)
        if on_done is not None:
            on_done(key)
    return SimpleNamespace(results=results, failed={})


def _fake_checks(config: Any, *, quick: bool = False, controller: Any = None,
                 progress: Any = None, **_: Any) -> list[CheckResult]:
    # a passing row, a NaN figure, an infinite one and a text one: exit 1, strict JSON
    return [CheckResult("derivation", True, 851.0, "a law", "injected"),
            CheckResult("lyapunov.trajectory.nominal", False, float("nan"), ">= 0", "nan"),
            CheckResult("lmi.robust_margin", True, float("inf"), ">= 1", "inf"),
            CheckResult("codegen", True, "n/a", "<= 1e-12", "text")]


def _fake_export(name: Any, out_dir: Path, config: Any, **_: Any) -> dict[str, Any]:
    c_file = atomic.write_text(Path(out_dir) / "law.c", "/* injected */\n")
    return {"controller": str(name), "c_file": str(c_file), "max_rel_error": 0.0}


def _fake_task(task: Any) -> dict[str, Any]:
    record = task.describe()
    _, metrics = _synthetic_metrics(task.controller, task.scenario, task.sample)
    record.update(status="done", error="")
    for key, value in metrics.items():
        if key != "control_step_time_median":
            record[key] = None if value is None or not np.isfinite(value) else float(value)
    return record


class _Injected:
    """Counts the commands that passed validation and reached the injected runner."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.reached = 0
        mp = monkeypatch

        def counted(function: Any) -> Any:
            def wrapper(*args: Any, **kwargs: Any) -> Any:
                self.reached += 1
                return function(*args, **kwargs)
            return wrapper

        mp.setattr(studies, "run_one", _fake_run_one)
        mp.setattr(studies, "run_pooled", _fake_pooled)
        mp.setattr(studies, "compare", counted(studies.compare))
        mp.setattr(checks, "run_checks", counted(_fake_checks))
        mp.setattr(studies, "export_controller", counted(_fake_export))

        def fake_tasks(tasks: Any, store: Any, *, scheduler: Any = None, workers: Any = None,
                       progress: bool = True, label: str = "sweep", **_: Any) -> Any:
            self.reached += 1
            # a scheduler address is still validated (a bad one is refused before any
            # connection); the tasks run in this process, one synthetic record each
            return engine.run_tasks(tasks, store, scheduler=scheduler,
                                    workers=workers if scheduler else 0, progress=False,
                                    label=label, runner=_fake_task)

        mp.setattr(montecarlo, "run_tasks", fake_tasks)
        mp.setattr(pareto, "run_tasks", fake_tasks)
        # the tasks run here: so are the samples drawn (not in a process forked from the
        # worker server, ~0.1-0.3 s an example; tested in test_sweep_start)
        mp.setattr(montecarlo, "uses_forked_workers", lambda scheduler, workers: False)
        mp.setattr(pareto, "uses_forked_workers", lambda scheduler, workers: False)


@pytest.fixture
def injected(monkeypatch: pytest.MonkeyPatch) -> _Injected:
    return _Injected(monkeypatch)


# -- the scratch folder and the three properties ---------------------------------------------

def _tree(root: Path) -> set[Path]:
    return {p.relative_to(root) for p in root.rglob("*")}


@contextmanager
def _scratch(monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """A fresh folder per example: ``cwd/`` (the working directory), ``file`` (a file),
    ``empty/`` (an empty folder) and ``full/`` (a folder with someone else's file)."""
    with tempfile.TemporaryDirectory(prefix="ehas-hostile-") as name:
        root = Path(name)
        (root / "cwd").mkdir()
        (root / "file").write_text("not a folder\n")
        (root / "empty").mkdir()
        (root / "full").mkdir()
        (root / "full" / "README.md").write_text("someone else's\n")
        with monkeypatch.context() as mp:
            mp.chdir(root / "cwd")
            yield root


_OUT_CHOICES = ("new", "relative", "empty", "full", "file", "under_file", "blank")


def _out_path(root: Path, choice: str) -> str:
    return {"new": str(root / "out" / "sub"), "relative": "rel-out",
            "empty": str(root / "empty"), "full": str(root / "full"),
            "file": str(root / "file"), "under_file": str(root / "file" / "sub"),
            "blank": ""}[choice]


def _allowed_root(root: Path, out: str) -> Path | None:
    if out == "":
        return None
    return (root / "cwd" / out).resolve() if not Path(out).is_absolute() else Path(out)


def _run_and_check(argv: list[str], root: Path, out: str | None,
                   capsys: pytest.CaptureFixture[str], *, json_output: bool) -> int:
    before = _tree(root)
    code = cli.main(argv)  # an exception escaping here is the traceback of a shell
    stdout, stderr = capsys.readouterr()
    assert code in (0, 1, 2), (argv, code, stderr)
    assert "Traceback" not in stderr, stderr
    if code == 2:
        assert stderr.strip(), argv  # a refusal says why
    if json_output and code in (0, 1) and stdout.strip():
        json.loads(stdout, parse_constant=lambda c: pytest.fail(f"{c} in JSON of {argv}"))
    new = _tree(root) - before
    allowed = None if out is None else _allowed_root(root, out)
    def inside(p: Path) -> bool:  # the folder, what is in it, or a parent made for it
        full = (root / p).resolve()
        return full == allowed or allowed in full.parents or full in allowed.parents

    outside = [p for p in new if allowed is None or not inside(p)]
    assert outside == [], (argv, sorted(map(str, outside)))
    return code


# -- generated arguments ------------------------------------------------------------------

_NUM = st.one_of(st.sampled_from(["0", "-1", "nan", "inf", "1e300", "1e-9", "0.0015", "0.5",
                                  "1e6", "3600", "3601", "abc", "", "1_0", "0x10"]),
                 st.floats(allow_nan=True, allow_infinity=True).map(repr))
_COUNT = st.sampled_from(["1", "2", "0", "-1", "abc", "1e3", "", "100001", str(10 ** 30)])
_CONTROLLER = st.sampled_from(["passive", "lqr", "skyhook@ideal", "rmpc", "qp-mpc-preview",
                               "nope", "lqr@@ideal", "lqr@fast", "@ideal", "", " ",
                               "ehas_no_such_module:build", "math:pi"])
_SCENARIO = st.sampled_from(["bump", "iso-C", "bump-paper", "iso-Z", "", "BUMP",
                             "ehas_no_such_module:road", "math:pi", "math:sqrt"])
_VALID_CONTROLLER = st.sampled_from(["passive", "lqr", "skyhook@ideal", "rmpc"])
_CONFIGS = [None, "missing.toml", *sorted(p.name for p in DATA.glob("*.toml"))]
_CONFIG = st.none() | st.sampled_from(_CONFIGS)  # half the examples: the default config


def _config_args(name: str | None) -> list[str]:
    if name is None:
        return []
    return ["--config", str(DATA / name)]


def _opt(flag: str, value: str | None) -> list[str]:
    return [] if value is None else [f"{flag}={value}"]


@_SETTINGS
@given(out=st.sampled_from(_OUT_CHOICES), config=_CONFIG,
       controllers=st.none() | st.lists(_CONTROLLER, max_size=3).map(",".join),
       scenarios=st.none() | st.lists(_SCENARIO, max_size=2).map(",".join),
       bump=st.none() | _NUM, iso=st.none() | _NUM, as_json=st.booleans())
def test_compare_arguments_property(injected, monkeypatch, capsys, out, config, controllers,
                                    scenarios, bump, iso, as_json):
    with _scratch(monkeypatch) as root:
        out_arg = _out_path(root, out)
        argv = ["compare", f"--out={out_arg}", "--no-plots", *_config_args(config),
                *_opt("--controllers", controllers), *_opt("--scenarios", scenarios),
                *_opt("--bump-duration", bump), *_opt("--iso-duration", iso)]
        argv += ["--json"] if as_json else []
        code = _run_and_check(argv, root, out_arg, capsys, json_output=as_json)
        if code == 0:
            doc = json.loads((Path(_allowed_root(root, out_arg)) / "results.json")
                             .read_text())
            assert doc["scenarios"]


def test_compare_property_reaches_the_runs(injected, monkeypatch, capsys):
    # the property above must not be refusals only: a plain argument set runs (injected)
    with _scratch(monkeypatch) as root:
        out = str(root / "out")
        code = _run_and_check(["compare", f"--out={out}", "--no-plots", "--json",
                               "--controllers=lqr", "--scenarios=bump,iso-C"],
                              root, out, capsys, json_output=True)
    assert code == 0 and injected.reached == 1


@_SETTINGS
@given(config=_CONFIG, controller=st.none() | _CONTROLLER, quick=st.booleans(),
       as_json=st.booleans())
def test_check_arguments_property(injected, monkeypatch, capsys, config, controller, quick,
                                  as_json):
    with _scratch(monkeypatch) as root:
        argv = ["check", *_config_args(config), *_opt("--controller", controller)]
        argv += (["--quick"] if quick else []) + (["--json"] if as_json else [])
        code = _run_and_check(argv, root, None, capsys, json_output=as_json)
        # the injected rows hold a failing one: exit 1 whenever the checks ran
        assert code in (1, 2)


@_SETTINGS
@given(out=st.sampled_from(_OUT_CHOICES + ("root",)), config=_CONFIG,
       controller=_VALID_CONTROLLER | _CONTROLLER,
       force=st.booleans(), single=st.booleans(), no_compile=st.booleans(),
       as_json=st.booleans())
def test_codegen_arguments_property(injected, monkeypatch, capsys, out, config, controller,
                                    force, single, no_compile, as_json):
    with _scratch(monkeypatch) as root:
        out_arg = "/" if out == "root" else _out_path(root, out)
        argv = ["codegen", f"--out={out_arg}", f"--controller={controller}",
                *_config_args(config)]
        argv += (["--force"] if force else []) + (["--float"] if single else [])
        argv += (["--no-compile"] if no_compile else []) + (["--json"] if as_json else [])
        code = _run_and_check(argv, root, None if out == "root" else out_arg, capsys,
                              json_output=as_json)
        if out in ("root", "blank", "file", "under_file") or (out == "full" and not force):
            assert code == 2  # refused before anything is written


@_SETTINGS
@given(out=st.sampled_from(_OUT_CHOICES), config=_CONFIG, samples=st.none() | _COUNT,
       workers=st.none() | st.sampled_from(["0", "1", "-1", "x"]),
       controllers=st.none() | st.lists(_VALID_CONTROLLER | _CONTROLLER, min_size=1,
                                        max_size=2),
       scenarios=st.none() | st.lists(_SCENARIO, min_size=1, max_size=2),
       seeds=st.none() | st.lists(_COUNT, min_size=1, max_size=2),
       scheduler=st.none() | st.sampled_from(["nope", "http://127.0.0.1:1", ""]),
       bump=st.none() | _NUM, as_json=st.booleans())
def test_montecarlo_arguments_property(injected, monkeypatch, capsys, out, config, samples,
                                       workers, controllers, scenarios, seeds, scheduler,
                                       bump, as_json):
    with _scratch(monkeypatch) as root:
        out_arg = _out_path(root, out)
        # a small default: the sweep's own 64 samples, crossed with every controller,
        # would be 64 synthetic records per controller
        argv = ["montecarlo", f"--out={out_arg}", "--no-plots", *_config_args(config),
                f"--samples={samples if samples is not None else 2}",
                *_opt("--workers", workers), *_opt("--scheduler", scheduler),
                *_opt("--bump-duration", bump)]
        for flag, values in (("--controllers", controllers), ("--scenarios", scenarios),
                             ("--road-seeds", seeds)):
            if values is not None:
                argv += [flag, *values]
        argv += ["--json"] if as_json else []
        _run_and_check(argv, root, out_arg, capsys, json_output=as_json)


@_SETTINGS
@given(out=st.sampled_from(_OUT_CHOICES), config=_CONFIG, points=st.none() | _COUNT,
       controllers=st.lists(_CONTROLLER, min_size=1, max_size=2),
       scenario=st.none() | _SCENARIO, bump=st.none() | _NUM, as_json=st.booleans())
def test_pareto_arguments_property(injected, monkeypatch, capsys, out, config, points,
                                   controllers, scenario, bump, as_json):
    with _scratch(monkeypatch) as root:
        out_arg = _out_path(root, out)
        argv = ["pareto", f"--out={out_arg}", "--no-plots", "--controllers", *controllers,
                f"--points={points if points is not None else 2}", *_config_args(config),
                *_opt("--scenario", scenario), *_opt("--bump-duration", bump)]
        argv += ["--json"] if as_json else []
        _run_and_check(argv, root, out_arg, capsys, json_output=as_json)


# -- named cases the properties found ---------------------------------------------------------

@pytest.mark.parametrize("command", ["montecarlo", "pareto"])
@pytest.mark.parametrize("out", ["file", "under_file", "blank"])
def test_sweep_out_is_refused_before_any_task(command, out, injected, monkeypatch, capsys):
    with _scratch(monkeypatch) as root:
        out_arg = _out_path(root, out)
        argv = [command, f"--out={out_arg}", "--no-plots"]
        argv += ["--controllers", "lqr"] if command == "pareto" else ["--samples=1"]
        code = _run_and_check(argv, root, out_arg, capsys, json_output=False)
        err = capsys.readouterr().err
    assert code == 2 and injected.reached == 0, err


@pytest.mark.parametrize(("argv", "field"), [
    (["montecarlo", "--samples", str(10 ** 30)], "samples"),
    (["pareto", "--controllers", "lqr", "--points", "100001"], "points"),
    (["montecarlo", "--samples=1", "--road-seeds", str(2 ** 63)], "road"),
    (["montecarlo", "--samples=1", "--bump-duration", "1e300"], "bump"),
])
def test_sweep_sizes_are_bounded_before_any_task(argv, field, injected, monkeypatch, capsys):
    with _scratch(monkeypatch) as root:
        out = str(root / "o")
        code = cli.main([*argv, f"--out={out}", "--no-plots"])
        err = capsys.readouterr().err
    assert code == 2 and injected.reached == 0, err
    assert field in err and "Traceback" not in err


def test_control_order_1000_is_refused_by_check(capsys):
    # was: accepted, and `ehas check --quick` still ran after 120 s
    code = cli.main(["check", "--quick", "--config", str(DATA / "control_order_1000.toml")])
    err = capsys.readouterr().err
    assert code == 2 and "control_order" in err and "Traceback" not in err


def test_messages_print_plain_numbers():
    from ehas.config import StudyConfig
    from ehas.errors import ParameterError
    from ehas.metrics import percent_change

    texts = []
    for bad in (lambda: percent_change(np.float64(np.nan), 1.0),
                lambda: ride_metrics(np.arange(10) * 1e-3, np.zeros((10, 3)), np.zeros((10, 4)),
                                     np.zeros((10, 4)), np.array([-1.0, 1, 1, 1]),
                                     np.zeros((10, 4))),
                lambda: StudyConfig(plant_dt=np.float64(1e-9)),
                lambda: StudyConfig(seed=10 ** 300)):
        with pytest.raises(ParameterError) as info:
            bad()
        texts.append(str(info.value))
    assert not [t for t in texts if "np." in t or "float64" in t], texts
    assert "got nan" in texts[0] and "-1.0 N at corner 1" in texts[1]
    assert "study.plant_dt = 1e-09 s" in texts[2] and "an integer of 301 digits" in texts[3]
    # the passive car runs (and is named) as itself, not as passive@ideal
    built, plant = studies.build_controller("passive", StudyConfig())
    assert built.name == "passive" and plant.kind == "ideal"


@pytest.mark.parametrize(("argv", "field"), [
    (["simulate", "--controller", "passive", "--scenario", "math:sqrt"], "scenario"),
    (["simulate", "--controller", "math:sqrt", "--scenario", "bump"], "controller"),
])
def test_a_user_builder_that_raises_is_a_typed_error(argv, field, capsys):
    code = cli.main(argv)
    err = capsys.readouterr().err
    assert code == 2 and "its builder raised TypeError" in err and field in err, err


def test_a_dead_worker_is_retried_once_then_reported_failed():
    # a worker that dies (here by os._exit, as by kill -9 or the OOM killer) breaks the
    # pool: what had not finished runs again in a fresh pool; a job that kills that one too
    # is reported, not raised (was: a BrokenProcessPool traceback and nothing written)
    import math

    from ehas.workers import run_pooled

    out = run_pooled([("fine", math.sqrt, (4.0,), {}), ("dies", os._exit, (3,), {})],
                     workers=1)
    assert out.results == {"fine": 2.0}
    assert list(out.failed) == ["dies"] and out.failed["dies"]


# -- every case of the list: a corpus file or a named test ---------------------------

_CACHE = "tests/solvers/test_compile_cache.py"

CASES: dict[str, str] = {
    # 1. the compile cache
    "library copied over another's name":
        f"{_CACHE}::test_a_library_copied_over_another_name_is_rebuilt",
    "library with a constructor": f"{_CACHE}::test_a_library_with_a_constructor_is_never_loaded",
    "truncated library (SIGBUS)": f"{_CACHE}::test_a_truncated_library_is_rebuilt_not_loaded",
    "empty or garbage cache entry": f"{_CACHE}::test_an_empty_or_garbage_entry_is_rebuilt",
    "cache directory owner or permissions":
        f"{_CACHE}::test_a_cache_folder_owned_by_another_user_is_refused",
    # 2. memory blow-up
    "[study] plant_dt = 1e-9": "tests/data/hostile/plant_dt_tiny.toml",
    "--duration 1e6, 1e300, 1e308": "test_hostile.py::test_cli_simulate_arguments_never_trace",
    # 3. codegen --out
    "codegen writes through symlinks": "test_codegen_out.py::test_symlinks_are_never_followed",
    "codegen overwrites README.md or Makefile":
        "test_codegen_out.py::test_a_non_empty_folder_needs_force",
    "codegen --out ''": "test_hostile_cli.py::test_codegen_arguments_property",
    "codegen --out /": "test_hostile_cli.py::test_codegen_arguments_property",
    # 4. atomic outputs
    "full disk replaces results.json": "test_hostile.py::test_full_disk_keeps_the_previous_results",
    "unwritable --out found after the run":
        "test_hostile.py::test_unwritable_out_is_refused_before_any_run",
    # 5. interruption
    "SIGKILL of compare orphans workers": "test_hostile.py::test_workers_die_with_a_killed_parent",
    "SIGINT waits and throws runs away":
        "test_hostile.py::test_interrupt_exits_130_without_orphans",
    "worker killed with -9":
        "test_hostile_cli.py::test_a_dead_worker_is_retried_once_then_reported_failed",
    # 6. tracebacks instead of typed errors
    "--out, --plot or --save to a file, under a file, read-only":
        "test_hostile.py::test_unwritable_out_is_refused_before_any_run",
    "EHAS_CACHE_DIR set to a file": f"{_CACHE}::test_cache_dir_pointing_to_a_file_is_a_typed_error",
    "config not UTF-8": "tests/data/hostile/not_utf8.toml",
    "300-digit integer in TOML": "tests/data/hostile/seed_300_digits.toml",
    "[design] horizon = 1e300": "tests/data/hostile/horizon_1e300.toml",
    # 7. hang
    "[design] control_order = 1000":
        "test_hostile_cli.py::test_control_order_1000_is_refused_by_check",
    # 8. late crash
    "bump_speed_kmh = 1.0": "tests/data/hostile/bump_speed_1kmh.toml",
    # 9. silently ignored or wrong input
    "simulate --config ignores [study] seed":
        "test_config.py::test_simulate_honours_the_config_seed",
    "seed = 'abc'": "tests/data/hostile/seed_string.toml",
    "bump_speed_kmh = true": "tests/data/hostile/speed_bool.toml",
    "--speed 1e9": "test_hostile.py::test_meaningless_or_huge_cli_runs_are_refused",
    "--bump-duration 0": "test_hostile.py::test_bump_duration_zero_is_not_ignored",
    "scenarios = []": "tests/data/hostile/scenarios_empty.toml",
    "--save DIR writes DIR.npz": "test_hostile.py::test_save_into_a_folder_writes_inside_it",
    "CSV cell 1_0": "tests/data/hostile/csv_underscore.csv",
    # 10. misleading diagnostics
    "spool_time_constant 2e-6 to 3e-5 s": "tests/data/hostile/spool_fast.toml",
    "iso-H runaway for passive": "tests/solvers/test_integrate.py::"
                                 "test_road_higher_than_runaway_limit_is_not_a_runaway",
    "messages say passive@ideal": "test_hostile_cli.py::test_messages_print_plain_numbers",
    "messages contain np.float64(...)": "test_hostile_cli.py::test_messages_print_plain_numbers",
    "--duration 0.0015 says 'got 1 sample'":
        "test_hostile.py::test_meaningless_or_huge_cli_runs_are_refused",
    # 11. generated C warnings
    "generated C fails -Wall -Wextra -Werror":
        "tests/design/test_codegen_export.py::test_generated_c_compiles_without_a_warning",
    # 12. QP fallback count
    "QP fallback count missing from JSON":
        "test_hostile.py::test_run_record_carries_solver_figures_into_json",
    # 13. a check that cannot fail
    "lyapunov.trajectory worst margin at t = 1 ms":
        "tests/design/test_check_anchors.py::"
        "test_the_figure_is_not_the_by_construction_first_samples",
}


def test_every_listed_case_has_a_corpus_file_or_a_test():
    missing = []
    for case, where in CASES.items():
        path, _, name = where.partition("::")
        file = TESTS.parent / path if path.startswith("tests/") else TESTS / "ehas" / path
        corpus = file.parent == DATA and not name
        if not file.exists() or not (corpus or f"def {name}(" in file.read_text()):
            missing.append((case, where))
    assert missing == []
    # every corpus file is used by a test
    used = " ".join((TESTS / "ehas" / f).read_text() for f in ("test_hostile.py",
                                                               "test_hostile_cli.py"))
    assert [p.name for p in DATA.iterdir() if p.name not in used] == []
