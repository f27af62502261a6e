"""Run sweep tasks on Dask (or in this process), writing each record as it arrives.

- **Cluster:** a :class:`distributed.LocalCluster` by default (one single-threaded worker
  process per core, a memory limit per worker; scheduler, workers and the scheduler's
  HTTP endpoint listen on 127.0.0.1 only, the latter on a free port), or an
  existing scheduler given by its address (``tcp://host:port``).  ``workers = 0`` runs the
  tasks in this process, without Dask.
- **Resume:** tasks whose key is in the store are skipped.  Failed tasks are finished
  tasks too (a diverging design diverges again); delete the store to rerun them.
- **Faults:** a task whose worker dies is rescheduled by the Dask scheduler (up to
  ``distributed.scheduler.allowed-failures`` times, 3 by default); a task that fails by
  itself returns a ``failed`` record (:func:`~ehas.sweep.task.run_task`); an unexpected
  exception is recorded as ``failed`` with its type and text.  Nothing is dropped: the
  counts ``done + failed + skipped`` equal the number of distinct tasks.
- **Order:** tasks are submitted sample by sample (:func:`interleaved`): every controller
  and scenario of sample 0, then of sample 1, ...  The work done at any moment is then
  spread evenly over the controllers, so an interrupted sweep leaves a balanced partial
  Monte Carlo (the first samples of every controller), the progress bar's rate is the
  sweep's rate, and half the tasks are half the work (a controller-major order would run
  every cheap passive run first and leave the expensive designs to the end).
- **Identity:** a record depends on its task only (no wall-clock figures), so a serial and
  a distributed run give the same records, bit for bit.
"""

from __future__ import annotations

import logging
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, TextIO

from ehas.errors import ParameterError
from ehas.sweep.store import RecordStore
from ehas.sweep.task import Task, run_task

__all__ = ["SweepStats", "ProgressBar", "run_tasks", "timed_run", "interleaved",
           "DEFAULT_MEMORY_LIMIT"]

DEFAULT_MEMORY_LIMIT = "1.5GiB"
"""Memory limit of each LocalCluster worker (a 10 s EH run needs ~250 MB)."""


@dataclass
class SweepStats:
    """Counts and timing of one call of :func:`run_tasks`."""

    done: int = 0
    failed: int = 0
    skipped: int = 0
    wall_seconds: float = 0.0
    task_seconds: list[float] = field(default_factory=list)
    workers: int = 0

    def as_dict(self) -> dict[str, int]:
        return {"done": self.done, "failed": self.failed, "skipped": self.skipped}


class ProgressBar:
    """A one-line progress bar on a stream (stderr); silent when disabled."""

    def __init__(self, total: int, label: str, enabled: bool = True,
                 stream: TextIO | None = None) -> None:
        self.total, self.label, self.enabled = total, label, enabled
        self.stream = stream or sys.stderr
        self.count = self.failed = 0
        self.start = time.perf_counter()

    def update(self, failed: bool) -> None:
        self.count += 1
        self.failed += int(failed)
        if not self.enabled:
            return
        width = 30
        filled = int(width * self.count / max(self.total, 1))
        elapsed = time.perf_counter() - self.start
        eta = elapsed / self.count * (self.total - self.count)
        print(f"\r{self.label} [{'#' * filled}{'.' * (width - filled)}] "
              f"{self.count}/{self.total} failed {self.failed}  {elapsed:.0f} s, "
              f"eta {eta:.0f} s", end="", file=self.stream, flush=True)

    def close(self) -> None:
        if self.enabled and self.total:
            print(file=self.stream, flush=True)


def timed_run(task: Task, runner: Callable[[Task], dict[str, Any]] = run_task
              ) -> tuple[dict[str, Any], float]:
    """``(record, seconds)``: the record and the task's own wall time (not stored)."""
    start = time.perf_counter()
    try:
        record = runner(task)
    except Exception as exc:  # a bug, not a diverging design: still recorded, never lost
        record = task.describe()
        record.update(status="failed", error=f"{type(exc).__name__}: {exc}")
    return record, time.perf_counter() - start


def interleaved(tasks: Sequence[Task]) -> list[Task]:
    """The tasks sample by sample: ordered by (sample, road seed), and within one sample in
    their given order (a stable sort, so equal keys keep the caller's controller order)."""
    return sorted(tasks, key=lambda t: (t.sample, t.road_seed))


def _client(scheduler: str | None, workers: int, memory_limit: str) -> tuple[Any, Any]:
    from distributed import Client, LocalCluster

    if scheduler:
        if not scheduler.startswith(("tcp://", "tls://", "inproc://", "ws://", "wss://")):
            raise ParameterError(f"--scheduler {scheduler!r}: allowed: an address such as "
                                 "tcp://host:8786")
        try:
            return Client(scheduler, timeout="20s"), None
        except OSError as exc:
            raise ParameterError(f"--scheduler {scheduler!r}: cannot connect ({exc})") from exc
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                           host="127.0.0.1", dashboard_address="127.0.0.1:0",
                           memory_limit=memory_limit, silence_logs=logging.ERROR)
    return Client(cluster), cluster


def run_tasks(tasks: Sequence[Task], store: RecordStore, *, scheduler: str | None = None,
              workers: int | None = None, progress: bool = True, label: str = "sweep",
              memory_limit: str = DEFAULT_MEMORY_LIMIT,
              runner: Callable[[Task], dict[str, Any]] = run_task,
              stop_after: int | None = None) -> SweepStats:
    """Run every task not yet in ``store``; write each record as it completes.

    Parameters
    ----------
    tasks : sequence of Task
        Duplicates (equal keys) count once.
    store : RecordStore
    scheduler : str, optional
        Address of a running Dask scheduler; default: a LocalCluster.
    workers : int, optional
        LocalCluster workers (default: the number of cores); 0 runs in this process.
    progress : bool
        Progress bar on stderr.
    memory_limit : str
        Memory limit of each LocalCluster worker (Dask syntax, e.g. ``"1.5GiB"``).
    runner : callable
        The function that runs one task (tests inject faults here).
    stop_after : int, optional
        Stop after this many records (benchmarks use it to stand in for a kill).
    """
    start = time.perf_counter()
    unique = list({t.key: t for t in tasks}.values())
    finished = store.keys()
    todo = interleaved([t for t in unique if t.key not in finished])
    stats = SweepStats(skipped=len(unique) - len(todo))
    if workers is None:
        workers = os.cpu_count() or 1
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
        raise ParameterError(f"--workers {workers!r}: allowed: an integer >= 0")
    bar = ProgressBar(len(todo), label, progress)

    def record(result: tuple[dict[str, Any], float]) -> bool:
        rec, seconds = result
        store.append([rec])
        stats.task_seconds.append(seconds)
        failed = rec["status"] != "done"
        stats.failed += int(failed)
        stats.done += int(not failed)
        bar.update(failed)
        return stop_after is not None and stats.done + stats.failed >= stop_after

    try:
        if not todo:
            pass
        elif workers == 0 and not scheduler:
            stats.workers = 0
            for task in todo:
                if record(timed_run(task, runner)):
                    break
        else:
            _run_distributed(todo, scheduler, workers, memory_limit, runner, record, stats)
    finally:
        bar.close()
    stats.wall_seconds = time.perf_counter() - start
    return stats


def _run_distributed(todo: Sequence[Task], scheduler: str | None, workers: int,
                     memory_limit: str, runner: Callable[[Task], dict[str, Any]],
                     record: Callable[[tuple[dict[str, Any], float]], bool],
                     stats: SweepStats) -> None:
    from distributed import as_completed

    client, cluster = _client(scheduler, workers, memory_limit)
    try:
        stats.workers = len(client.scheduler_info(n_workers=-1).get("workers", {})) \
            if scheduler else workers
        futures = [client.submit(timed_run, task, runner, key=f"ehas-task-{task.key}",
                                 pure=False) for task in todo]
        by_key = {f.key: t for f, t in zip(futures, todo, strict=True)}
        for future in as_completed(futures):
            try:
                result = future.result()
            except Exception as exc:  # e.g. KilledWorker after repeated worker deaths
                rec = by_key[future.key].describe()
                rec.update(status="failed", error=f"{type(exc).__name__}: {exc}")
                result = (rec, float("nan"))
            if record(result):
                break
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
