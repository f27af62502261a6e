"""The start of a sweep invocation: stored samples, the rank correlation without
scipy.stats, no cluster for a sweep with nothing to do, the completion marker, and what
the command's process does not import."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys

import numpy as np
import pytest

import ehas.sweep.engine as engine
import ehas.sweep.samples as samples
from ehas.cli import main
from ehas.errors import ParameterError
from ehas.studies import StudyConfig
from ehas.sweep.engine import run_tasks
from ehas.sweep.montecarlo import average_ranks, spearman_rho
from ehas.sweep.resume import invocation_fingerprint
from ehas.sweep.space import ParameterBox, sample_unit
from ehas.sweep.store import RecordStore
from ehas.sweep.task import Task

STUDY = StudyConfig(bump_duration=0.3, bump_speed_kmh=40.0, compile="vm")


def _fake_run(task: Task) -> dict:
    record = task.describe()
    record.update(status="done", error="", peak_heave_acc=float(task.sample))
    return record


def _tasks(n: int = 3) -> list[Task]:
    box = ParameterBox(seed=3)
    return [Task("passive", "bump", 0, i, tuple(zip(box.names, map(float, r), strict=True)),
                 (), STUDY) for i, r in enumerate(box.sample(n))]


def test_rank_correlation_equals_scipy_bit_for_bit() -> None:
    from scipy.stats import rankdata, spearmanr

    rng = np.random.default_rng(7)
    for trial in range(60):
        n = int(rng.integers(3, 120))
        # every other trial with many ties (integers from a small range)
        x = (rng.integers(0, max(2, n // 4), n).astype(float) if trial % 2
             else rng.normal(size=n))
        y = rng.normal(size=n) + 0.5 * x
        if np.ptp(x) == 0:
            continue
        np.testing.assert_array_equal(average_ranks(x), rankdata(x))
        assert spearman_rho(x, y) == float(spearmanr(x, y).statistic)
    # a known value: a monotone but nonlinear relation has rho exactly 1, a reversed one -1
    x = np.array([0.1, 0.5, 0.2, 0.9])
    assert spearman_rho(x, np.exp(x)) == pytest.approx(1.0, abs=1e-15)
    assert spearman_rho(x, -x ** 3) == pytest.approx(-1.0, abs=1e-15)


def test_a_stored_sample_is_read_back_bit_for_bit_and_only_for_its_arguments(
        tmp_path, monkeypatch) -> None:
    first = samples.stored_unit_samples("sobol", 7, 16, 4, tmp_path)
    np.testing.assert_array_equal(first, sample_unit("sobol", 7, 16, 4))
    path = samples.samples_path(tmp_path, "sobol", 7, 16, 4)
    assert path.is_file() and path.name.startswith("_samples-")

    def no_drawing(method, dimension, n, seed):
        if dimension:
            raise AssertionError("drew a sample that is stored")
        return np.zeros((n, 0))

    monkeypatch.setattr(samples, "sample_unit", no_drawing)
    again = samples.stored_unit_samples("sobol", 7, 16, 4, tmp_path)
    assert again.tobytes() == first.tobytes()
    monkeypatch.undo()
    # every argument is part of the name: a changed one draws its own sample
    for method, dimension, n, seed in [("sobol", 7, 16, 5), ("sobol", 7, 32, 4),
                                       ("lhs", 7, 16, 4), ("sobol", 6, 16, 4)]:
        other = samples.stored_unit_samples(method, dimension, n, seed, tmp_path)
        np.testing.assert_array_equal(other, sample_unit(method, dimension, n, seed))
        assert samples.samples_path(tmp_path, method, dimension, n, seed) != path
    assert len(list(tmp_path.glob("_samples-*.npy"))) == 5
    # a file that is not the expected array is drawn again and replaced
    np.save(path, np.full((3, 7), 0.5))
    repaired = samples.stored_unit_samples("sobol", 7, 16, 4, tmp_path)
    assert repaired.tobytes() == first.tobytes()
    np.testing.assert_array_equal(np.load(path), first)


def test_a_sample_drawn_in_the_worker_server_is_the_same(tmp_path, monkeypatch) -> None:
    if not engine.uses_forked_workers(None, 2):
        pytest.skip("no forkserver on this platform")
    drawn = []

    def draw(*args):
        drawn.append(real(*args))
        return drawn[-1]

    real = samples._draw_in_server
    monkeypatch.setattr(samples, "_draw_in_server", draw)
    monkeypatch.setattr(samples, "_sampler_loaded", lambda: False)  # as in the command
    forked = samples.stored_unit_samples("lhs", 5, 24, 11, tmp_path, forked=True)
    assert drawn == [True]  # the forked process drew and stored it
    np.testing.assert_array_equal(forked, sample_unit("lhs", 5, 24, 11))


def test_montecarlo_tasks_are_the_same_with_a_stored_sample(tmp_path) -> None:
    from ehas.sweep.config import SweepSettings
    from ehas.sweep.montecarlo import montecarlo_tasks

    settings = SweepSettings(samples=8, controllers=("skyhook",))
    direct = montecarlo_tasks(STUDY, settings)
    stored = montecarlo_tasks(STUDY, settings, tmp_path)
    reread = montecarlo_tasks(STUDY, settings, tmp_path)
    assert [t.key for t in direct] == [t.key for t in stored] == [t.key for t in reread]
    assert [t.deviations for t in direct] == [t.deviations for t in reread]


def test_a_sweep_with_nothing_left_to_do_starts_no_cluster(tmp_path, monkeypatch) -> None:
    tasks = _tasks()
    store = RecordStore(tmp_path / "r")
    run_tasks(tasks, store, workers=0, progress=False, runner=_fake_run)

    def no_cluster(*args, **kwargs):
        raise AssertionError("a cluster was started for a sweep with nothing to do")

    monkeypatch.setattr(engine, "_connect", no_cluster)
    for where in ({"workers": 2}, {"scheduler": "tcp://127.0.0.1:9"}):
        stats = run_tasks(tasks, store, progress=False, runner=_fake_run, **where)
        assert stats.as_dict() == {"done": 0, "failed": 0, "skipped": 3}
    # a malformed address is still refused by name, work or not
    with pytest.raises(ParameterError, match="--scheduler 'localhost:1'"):
        run_tasks(tasks, store, scheduler="localhost:1", progress=False)


def test_the_fingerprint_changes_with_every_input(tmp_path) -> None:
    config = tmp_path / "c.toml"
    config.write_text("[sweep]\nsamples = 4\n")
    base = invocation_fingerprint("montecarlo", {"samples": 4}, config)
    assert base == invocation_fingerprint("montecarlo", {"samples": 4}, config)
    assert base != invocation_fingerprint("pareto", {"samples": 4}, config)
    assert base != invocation_fingerprint("montecarlo", {"samples": 5}, config)
    assert base != invocation_fingerprint("montecarlo", {"samples": 4}, None)
    config.write_text("[sweep]\nsamples = 8\n")
    assert base != invocation_fingerprint("montecarlo", {"samples": 4}, config)
    assert invocation_fingerprint("montecarlo", {}, tmp_path / "missing.toml") is None


def _argv(out, samples: int, workers: int) -> list[str]:
    return ["montecarlo", "--samples", str(samples), "--controllers", "skyhook",
            "--bump-duration", "0.6", "--out", str(out), "--workers", str(workers), "--json",
            "--no-plots"]


def test_a_finished_rerun_starts_no_worker_server(tmp_path, monkeypatch, capsys) -> None:
    import ehas.sweep.forkserver as forkserver
    import ehas.sweep.montecarlo as montecarlo

    out = tmp_path / "mc"
    assert main(_argv(out, 2, 0)) == 0
    first = json.loads(capsys.readouterr().out)
    assert first["tasks"] == {"done": 4, "failed": 0, "skipped": 0}
    assert len(list((out / "records.parquet").glob("_complete-*"))) == 1
    # the store's folder still reads as a Parquet dataset of the records alone
    import pyarrow.dataset as ds

    assert ds.dataset(out / "records.parquet", format="parquet").count_rows() == 4

    started: list[bool] = []
    monkeypatch.setattr(forkserver, "start_worker_server", lambda: started.append(True))
    # the same invocation on a local cluster: finished, so no server and no cluster
    monkeypatch.setattr(engine, "_connect", lambda *a, **k: pytest.fail("cluster started"))
    assert main(_argv(out, 2, 2)) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["tasks"] == {"done": 0, "failed": 0, "skipped": 4}
    assert started == []
    assert again["controllers"] == first["controllers"]  # the same analysis
    # another invocation (one more sample) has not finished: the server starts first thing
    monkeypatch.setattr(montecarlo, "stored_unit_samples", _refuse)
    with pytest.raises(_Stop):
        main(_argv(out, 3, 2))
    assert started == [True]


class _Stop(Exception):
    pass


def _refuse(*args, **kwargs):
    raise _Stop


needs_pandas = pytest.mark.skipif(importlib.util.find_spec("pandas") is None,
                                  reason="pandas is not installed: nothing to avoid")


@needs_pandas
def test_the_command_process_imports_neither_pandas_nor_scipy_stats(tmp_path,
                                                                     capsys) -> None:
    """What a rerun with nothing to do imports: no pandas (Dask's forkserver context and
    pyarrow's dataset reader would import it), no scipy.stats (the samples are stored,
    the rank correlation is numpy's), no distributed (no cluster, no server)."""
    out = tmp_path / "mc"
    assert main(_argv(out, 2, 0)) == 0  # the first run, here (what it imports is not tested)
    capsys.readouterr()
    code = ("import sys, json; from ehas.cli import main; "
            f"code = main({_argv(out, 2, 2)!r}); "
            "print(json.dumps({'code': code, 'modules': sorted(m for m in sys.modules "
            "if m.split('.')[0] in ('pandas', 'scipy', 'distributed'))}), file=sys.stderr)")
    rerun = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           timeout=300, check=True)
    doc = json.loads(rerun.stderr.splitlines()[-1])
    assert doc["code"] == 0 and json.loads(rerun.stdout)["tasks"]["skipped"] == 4
    modules = set(doc["modules"])
    assert not any(m.split(".")[0] == "pandas" for m in modules), modules
    assert not any(m.split(".")[0] == "distributed" for m in modules), modules
    assert not any(m.startswith("scipy.stats") for m in modules), modules


@needs_pandas
def test_starting_the_worker_server_imports_no_pandas(tmp_path) -> None:
    """The server starts before this process imports distributed (Dask's pre-spawn
    environment is read from its configuration files), and Dask's first forkserver
    context, which would import pandas (and numpy, lz4) here to list the server's preload,
    imports nothing: the worker server sets that list itself (marked again by the local
    cluster's own call, once distributed is imported)."""
    result = tmp_path / "modules.json"
    code = ("import json, sys, dask; from ehas.sweep.forkserver import start_worker_server; "
            "assert start_worker_server(); early = 'distributed' in sys.modules; "
            "from distributed.utils import get_mp_context; start_worker_server(); "
            "before = set(sys.modules); "
            "dask.config.set({'distributed.worker.multiprocessing-method': 'forkserver'}); "
            "get_mp_context(); "
            f"open({str(result)!r}, 'w').write(json.dumps([early, 'pandas' in sys.modules, "
            "sorted(set(sys.modules) - before)]))")
    # no pipes: the server inherits them and lives until its own imports are done
    subprocess.run([sys.executable, "-c", code], stdin=subprocess.DEVNULL,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=300,
                   check=True)
    assert json.loads(result.read_text()) == [False, False, []]


def test_the_pre_spawn_environment_read_without_distributed_is_dasks(tmp_path) -> None:
    """The worker server's environment is set before distributed is imported: the
    setting read from Dask's configuration and distributed's defaults file must be what
    Dask itself holds once distributed is imported, a user's override included."""
    code = ("import json, sys; from ehas.sweep.forkserver import _configured_pre_spawn; "
            "early = _configured_pre_spawn(); assert 'distributed' not in sys.modules; "
            "import dask, distributed; "
            "late = dask.config.get('distributed.nanny.pre-spawn-environ'); "
            "print(json.dumps([early, dict(late)]))")
    folder = tmp_path / "dask"  # a user's Dask configuration file overriding one value
    folder.mkdir()
    (folder / "user.yaml").write_text(
        "distributed:\n  nanny:\n    pre-spawn-environ:\n      OMP_NUM_THREADS: 3\n")
    env = {**os.environ, "DASK_CONFIG": str(folder)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300, check=True, env=env).stdout
    early, late = json.loads(out)
    assert early == late
    assert str(early["OMP_NUM_THREADS"]) == "3" and "MALLOC_TRIM_THRESHOLD_" in early


def test_a_fresh_sweep_starts_its_cluster_while_the_tasks_are_made(tmp_path,
                                                                   monkeypatch) -> None:
    from concurrent.futures import Future

    order: list[str] = []

    def connect(*args):
        order.append("connect")
        done: Future = Future()
        done.set_result(("client", None))
        return done

    def plan():
        order.append("plan")
        raise _Stop

    monkeypatch.setattr(engine, "_connect", connect)
    monkeypatch.setattr(engine, "_close", lambda client, cluster: order.append("close"))
    empty = RecordStore(tmp_path / "empty")
    with pytest.raises(_Stop):
        run_tasks(plan, empty, workers=2, progress=False)
    assert order == ["connect", "plan", "close"]  # started first, closed on the error
    # a store with records: read first, and no cluster before the tasks are known
    order.clear()
    used = RecordStore(tmp_path / "used")
    run_tasks(_tasks(1), used, workers=0, progress=False, runner=_fake_run)
    with pytest.raises(_Stop):
        run_tasks(plan, used, workers=2, progress=False)
    assert order == ["plan"]


@pytest.mark.parametrize("command", [["montecarlo"], ["pareto", "--controllers", "lqr"]])
def test_a_bad_run_length_is_refused_before_the_worker_server_starts(
        command, tmp_path, monkeypatch, capsys) -> None:
    import ehas.sweep.forkserver as forkserver

    monkeypatch.setattr(forkserver, "start_worker_server",
                        lambda: pytest.fail("the server started for a refused call"))
    assert main([*command, "--bump-duration", "-1", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--bump-duration" in err, err
