"""Local sweep workers forked from one server that imported the task code once
(ehas.sweep.forkserver, the engine's default start of a LocalCluster).

The runs are the tiny VM runs of test_sweep (bump at 40 km/h for 0.3 s, ~0.1-0.3 s each).
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
from pathlib import Path

import pytest

from ehas.studies import StudyConfig
from ehas.sweep.engine import LOCAL_CLUSTER_CONFIG, run_tasks
from ehas.sweep.forkserver import start_worker_server
from ehas.sweep.space import ParameterBox
from ehas.sweep.store import RecordStore
from ehas.sweep.task import Task, run_task

STUDY = StudyConfig(bump_duration=0.3, bump_speed_kmh=40.0, compile="vm")
PROBES = ("probe_pid", "probe_parent", "probe_cpu_before", "probe_signal", "probe_env",
          "probe_profile", "probe_tick")


def _tasks() -> list[Task]:
    box = ParameterBox(seed=5)
    rows = box.sample(2)
    return [Task(c, "bump", 0, i, tuple(zip(box.names, map(float, r), strict=True)), (),
                 STUDY) for c in ("passive", "skyhook") for i, r in enumerate(rows)]


def _cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _probe(task: Task) -> dict:
    """The record, plus what the worker process had before this run started."""
    before = _cpu()
    had_signal = "scipy.signal" in sys.modules  # the preload imports it; a task alone not
    import dask

    record = run_task(task)
    record.update(probe_pid=os.getpid(), probe_parent=os.getppid(), probe_cpu_before=before,
                  probe_signal=had_signal, probe_env=os.environ.get("EHAS_TEST_FORK_ENV", ""),
                  probe_profile=dask.config.get("distributed.worker.profile.enabled"),
                  probe_tick=dask.config.get("distributed.admin.tick.interval"))
    return record


@pytest.fixture
def by_value():
    import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    try:
        yield
    finally:
        cloudpickle.unregister_pickle_by_value(sys.modules[__name__])


def _import_cpu_of_a_fresh_interpreter() -> float:
    """CPU seconds a fresh interpreter spends importing the task code (what a spawned
    worker pays before its first task)."""
    code = ("import resource, ehas.sweep.preload; u = resource.getrusage("
            "resource.RUSAGE_SELF); print(u.ru_utime + u.ru_stime)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=True)
    return float(out.stdout.split()[-1])


def test_forked_workers_start_with_the_task_code_and_give_the_serial_records(
        tmp_path, by_value, monkeypatch) -> None:
    start_worker_server()  # the server may run already (an earlier test): either is fine
    # set after the server started: a forked worker must still see it, as a spawned one
    monkeypatch.setenv("EHAS_TEST_FORK_ENV", "set-after-the-server-started")
    tasks = _tasks()
    serial = RecordStore(tmp_path / "s")
    forked = RecordStore(tmp_path / "f")
    a = run_tasks(tasks, serial, workers=0, progress=False)
    b = run_tasks(tasks, forked, workers=2, progress=False, runner=_probe, chunk=1)
    assert a.as_dict() == b.as_dict() == {"done": 4, "failed": 0, "skipped": 0}
    rows = forked.records()
    for x, y in zip(serial.records(), rows, strict=True):
        assert x == {k: v for k, v in y.items() if k not in PROBES}  # floats exactly
    assert {r["probe_env"] for r in rows} == {"set-after-the-server-started"}
    assert all(r["probe_signal"] for r in rows)
    # the workers run with the engine's lighter monitoring, not Dask's defaults
    assert {r["probe_profile"] for r in rows} == {False}
    assert {r["probe_tick"] for r in rows} == {LOCAL_CLUSTER_CONFIG[
        "distributed.admin.tick.interval"]}
    # forked, not spawned: a spawned worker's parent is its nanny, i.e. this process
    parents = {r["probe_parent"] for r in rows}
    assert os.getpid() not in parents
    for parent in parents:
        cmdline = Path(f"/proc/{parent}/cmdline")
        if cmdline.exists():
            assert b"multiprocessing.forkserver" in cmdline.read_bytes()
    # and the imports were not the worker's: at its first run a forked worker has used
    # well under half the CPU that importing the task code costs a fresh interpreter
    # (measured: ~0.1-0.3 s forked against ~1.8 s for the imports)
    first = {}
    for r in rows:
        first[r["probe_pid"]] = min(first.get(r["probe_pid"], float("inf")),
                                    r["probe_cpu_before"])
    reference = _import_cpu_of_a_fresh_interpreter()
    assert reference > 0.5
    assert max(first.values()) < 0.5 * reference, (first, reference)


@pytest.mark.slow  # a spawned worker imports the task code itself: ~3-6 s
def test_spawned_workers_give_the_same_records(tmp_path) -> None:
    tasks = _tasks()[:2]
    serial = RecordStore(tmp_path / "s")
    spawned = RecordStore(tmp_path / "p")
    run_tasks(tasks, serial, workers=0, progress=False)
    stats = run_tasks(tasks, spawned, workers=1, progress=False, start_method="spawn")
    assert stats.as_dict() == {"done": 2, "failed": 0, "skipped": 0}
    assert serial.records() == spawned.records()


def test_an_unknown_start_method_is_refused_by_name(tmp_path) -> None:
    from ehas.errors import ParameterError

    with pytest.raises(ParameterError, match="start_method 'fork'.*forkserver, spawn"):
        run_tasks(_tasks()[:1], RecordStore(tmp_path / "x"), workers=1, start_method="fork")


def _killing_probe(task: Task) -> dict:
    """Kill the worker process the first time it meets sample 1 of skyhook."""
    marker = Path(os.environ["EHAS_TEST_KILL_MARKER"])
    if task.controller == "skyhook" and task.sample == 1 and not marker.exists():
        marker.write_text("killed")
        os._exit(17)
    return run_task(task)


def test_a_forked_worker_that_dies_is_replaced_and_every_record_present(
        tmp_path, by_value, monkeypatch) -> None:
    # the nanny restarts a dead worker the default way (spawned, the Dask preload
    # importing the task code): the sweep goes on with every record
    marker = tmp_path / "marker"
    monkeypatch.setenv("EHAS_TEST_KILL_MARKER", str(marker))
    tasks = _tasks()
    store = RecordStore(tmp_path / "k")
    stats = run_tasks(tasks, store, workers=2, progress=False, runner=_killing_probe, chunk=1)
    assert marker.read_text() == "killed"  # a worker really died mid-sweep
    assert stats.as_dict() == {"done": 4, "failed": 0, "skipped": 0}
    assert store.keys() == {t.key for t in tasks}
