"""Run sweep tasks on Dask (or in this process), writing each record as it arrives.

- **Cluster:** a :class:`distributed.LocalCluster` by default (one single-threaded worker
  process per core, a memory limit per worker; scheduler, workers and the scheduler's
  HTTP endpoint listen on 127.0.0.1 only, the latter on a free port), or an
  existing scheduler given by its address (``tcp://host:port``).  ``workers = 0`` runs the
  tasks in this process, without Dask.  The local workers are forked from one server
  process that imported the task code once (:mod:`ehas.sweep.forkserver`), and the
  cluster runs with less of Dask's periodic monitoring (:data:`LOCAL_CLUSTER_CONFIG`).
- **Chunks:** one Dask task runs several consecutive runs (a *chunk*, :func:`run_chunk`),
  about :data:`DEFAULT_CHUNK_SECONDS` of work, so the scheduler's cost per Dask task
  (several milliseconds with every core busy) is spread over several runs.  The size is
  adaptive: one run per chunk until results arrive, then the chunk seconds over the
  median of the latest runs' own times, and smaller again near the end so that the last
  chunks are shared by every worker.  ``chunk = n`` fixes it.  Each run is still its own
  record under its own key; a chunk's records are written to the store as one part as
  soon as the chunk returns.
- **Bounded submission:** at most :data:`CHUNKS_IN_FLIGHT_PER_THREAD` chunks per worker
  thread are submitted and not yet returned; the next chunk is submitted when one
  returns.  A killed client therefore leaves at most that window queued on a running
  cluster, and a client that stops (done, ``stop_after``, an interrupt, an error) cancels
  the chunks it still has in flight.
- **Resume:** tasks whose key is in the store are skipped.  Failed tasks are finished
  tasks too (a diverging design diverges again); delete the store to rerun them.  A killed
  sweep loses at most the chunks in flight.  The store is read before any cluster is
  started or joined: a sweep with nothing left to do starts none.
- **Faults:** a chunk whose worker dies is rescheduled by the Dask scheduler (up to
  ``distributed.scheduler.allowed-failures`` times, 3 by default); if it still fails (e.g.
  ``KilledWorker``), its runs are submitted again one per Dask task, one at a time with
  nothing else in flight, so only the run that kills its worker is recorded as failed.
  A run that fails by itself returns a ``failed`` record
  (:func:`~ehas.sweep.task.run_task`); an unexpected exception of one run is recorded as
  ``failed`` with its type and text and its chunk-mates run on.
  Nothing is dropped: the counts ``done + failed + skipped`` equal the number of distinct
  tasks.
- **Order:** tasks are submitted sample by sample (:func:`interleaved`): every controller
  and scenario of sample 0, then of sample 1, ...  The work done at any moment is then
  spread evenly over the controllers, so an interrupted sweep leaves a balanced partial
  Monte Carlo (the first samples of every controller), the progress bar's rate is the
  sweep's rate, and half the tasks are half the work (a controller-major order would run
  every cheap passive run first and leave the expensive designs to the end).  A chunk is
  a run of consecutive tasks of that order.
- **Identity:** a record depends on its task only (no wall-clock figures), so a serial and
  a distributed run give the same records, bit for bit, whatever the chunks.
"""

from __future__ import annotations

import hashlib
import logging
import math
import os
import statistics
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, TextIO

from ehas.errors import ParameterError
from ehas.sweep.forkserver import WORKER_PRELOAD, start_worker_server
from ehas.sweep.forkserver import available as forkserver_available
from ehas.sweep.task import Task, run_task

if TYPE_CHECKING:  # the store lives in the client: a worker never imports pyarrow for it
    from ehas.sweep.store import RecordStore

__all__ = ["SweepStats", "ProgressBar", "run_tasks", "run_chunk", "timed_run",
           "interleaved", "chunk_size", "DEFAULT_MEMORY_LIMIT", "DEFAULT_CHUNK_SECONDS",
           "CHUNKS_IN_FLIGHT_PER_THREAD", "MAX_CHUNK", "START_METHODS", "LOCAL_CLUSTER_CONFIG",
           "local_cluster", "check_scheduler_address", "uses_forked_workers"]

DEFAULT_MEMORY_LIMIT = "1.5GiB"
"""Memory limit of each LocalCluster worker (a 10 s EH run needs ~250 MB)."""

DEFAULT_CHUNK_SECONDS = 0.5
"""Work of one Dask task [s]: scheduling costs ~3-10 ms a Dask task, < 2 % of it."""

CHUNKS_IN_FLIGHT_PER_THREAD = 3
"""Chunks submitted and not yet returned, per worker thread: one running, two queued
(a worker never waits for its next chunk, and a killed client leaves little behind)."""

MAX_CHUNK = 64
"""Most runs in one chunk (bounds what a worker's death costs)."""

_RECENT = 64  # runs whose own times set the adaptive chunk size


@dataclass
class SweepStats:
    """Counts and timing of one call of :func:`run_tasks`.

    ``submitted`` counts the Dask tasks (chunks) submitted and ``max_in_flight`` the most
    of them submitted and not yet returned at once (0 for a serial run).
    """

    done: int = 0
    failed: int = 0
    skipped: int = 0
    wall_seconds: float = 0.0
    task_seconds: list[float] = field(default_factory=list)
    workers: int = 0
    submitted: int = 0
    max_in_flight: int = 0
    chunk_sizes: list[int] = field(default_factory=list)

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


def _failed(task: Task, exc: BaseException) -> dict[str, Any]:
    record = task.describe()
    record.update(status="failed", error=f"{type(exc).__name__}: {exc}")
    return record


def timed_run(task: Task, runner: Callable[[Task], dict[str, Any]] = run_task
              ) -> tuple[dict[str, Any], float]:
    """``(record, seconds)``: the record and the task's own wall time (not stored)."""
    start = time.perf_counter()
    try:
        record = runner(task)
    except Exception as exc:  # a bug, not a diverging design: still recorded, never lost
        record = _failed(task, exc)
    return record, time.perf_counter() - start


def run_chunk(tasks: Sequence[Task], runner: Callable[[Task], dict[str, Any]] = run_task
              ) -> list[tuple[dict[str, Any], float]]:
    """:func:`timed_run` of each task in turn (one Dask task); a run's exception is its
    own failed record and never stops its chunk-mates."""
    return [timed_run(task, runner) for task in tasks]


def chunk_size(recent_seconds: Sequence[float], remaining: int, threads: int,
               chunk_seconds: float = DEFAULT_CHUNK_SECONDS) -> int:
    """Runs in the next chunk: ``chunk_seconds`` over the median of ``recent_seconds``
    (1 before any result), at most :data:`MAX_CHUNK`, and at most ``remaining`` shared by
    ``2 threads`` chunks, so that the end of the sweep keeps every worker busy."""
    finite = [s for s in recent_seconds if math.isfinite(s)]
    size = 1
    if finite:
        size = max(1, round(chunk_seconds / max(statistics.median(finite), 1e-6)))
    return max(1, min(size, MAX_CHUNK, math.ceil(remaining / (2 * max(threads, 1)))))


def interleaved(tasks: Sequence[Task]) -> list[Task]:
    """The tasks sample by sample: ordered by (sample, road seed), and within one sample in
    their given order (a stable sort, so equal keys keep the caller's controller order)."""
    return sorted(tasks, key=lambda t: (t.sample, t.road_seed))


START_METHODS: tuple[str, ...] = ("forkserver", "spawn")
"""How a LocalCluster starts its worker processes (:func:`run_tasks`, module docstring)."""


def uses_forked_workers(scheduler: str | None, workers: int | None) -> bool:
    """True when :func:`run_tasks` with these arguments (and the default start method)
    starts a local cluster whose workers fork from the worker server
    (:mod:`ehas.sweep.forkserver`): no ``scheduler``, ``workers`` not 0, a forkserver."""
    return not scheduler and workers != 0 and forkserver_available()


def _check_start_method(start_method: str) -> None:
    if start_method not in START_METHODS:
        raise ParameterError(f"start_method {start_method!r}: allowed: "
                             f"{', '.join(START_METHODS)}")


LOCAL_CLUSTER_CONFIG: Mapping[str, Any] = MappingProxyType({
    # the event loops' health check (a log warning when a loop was blocked): 20 ms by
    # default, i.e. 50 wake-ups a second in every process of the cluster
    "distributed.admin.tick.interval": "1s",
    # CPU, memory and network figures for the dashboard: 500 ms by default
    "distributed.admin.system-monitor.interval": "2s",
    # the statistical profiler of each worker, for the dashboard: a stack sample of the
    # running task every 10 ms by default
    "distributed.worker.profile.enabled": False,
})
"""Dask settings of the LocalCluster a sweep starts (not of a cluster it joins).  Dask's
periodic monitoring costs an idle 2-worker cluster about 12 % of one core (measured: 4-5 %
in this process, 7-8 % in the workers), about 3 % with these; the nanny's memory check
(every 100 ms, which enforces the memory limit) and work stealing are left as they are."""


def _cluster_config(method: str) -> Any:
    """``dask.config.set`` of the worker start method and :data:`LOCAL_CLUSTER_CONFIG`
    (a context manager; a LocalCluster's scheduler, nannies and workers read them as it
    starts)."""
    import dask

    return dask.config.set({**LOCAL_CLUSTER_CONFIG,
                            "distributed.worker.multiprocessing-method": method})


def local_cluster(workers: int, memory_limit: str = DEFAULT_MEMORY_LIMIT,
                  start_method: str = "forkserver") -> Any:
    """The LocalCluster a sweep starts: ``workers`` single-threaded worker processes on
    127.0.0.1 (dashboard on a free port), ``memory_limit`` each, started by
    ``start_method`` (:data:`START_METHODS`), with :data:`LOCAL_CLUSTER_CONFIG`.

    Close it with ``cluster.close()``.
    """
    import dask
    from distributed import LocalCluster

    _check_start_method(start_method)
    if start_method == "forkserver" and not start_worker_server():
        start_method = "spawn"  # no forkserver here (Windows)
    # a forked worker has the server's environment: it gets this process's, as a spawned
    # one would (EHAS_CACHE_DIR, CC, ... as they are now), but for what Dask's own
    # ``distributed.nanny.environ`` sets; the Dask preload imports the task code in a
    # worker that does not have it yet (spawn, or a worker restarted after a death)
    configured = dask.config.get("distributed.nanny.environ", default={}) or {}
    environ = {k: v for k, v in os.environ.items() if k not in configured}
    with _cluster_config(start_method):
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                            host="127.0.0.1", dashboard_address="127.0.0.1:0",
                            memory_limit=memory_limit, silence_logs=logging.ERROR,
                            preload=[WORKER_PRELOAD], env=environ)


def check_scheduler_address(scheduler: str | None) -> None:
    """Refuse a ``--scheduler`` that is not a Dask address (``tcp://host:port``, ...);
    whether it answers is found out when the sweep joins it."""
    if scheduler is not None and not (
            isinstance(scheduler, str)
            and scheduler.startswith(("tcp://", "tls://", "inproc://", "ws://", "wss://"))):
        raise ParameterError(f"--scheduler {scheduler!r}: allowed: an address such as "
                             "tcp://host:8786")


def _client(scheduler: str | None, workers: int, memory_limit: str,
            start_method: str = "forkserver") -> tuple[Any, Any]:
    from distributed import Client

    if scheduler:
        check_scheduler_address(scheduler)
        try:
            return Client(scheduler, timeout="20s"), None
        except OSError as exc:
            raise ParameterError(f"--scheduler {scheduler!r}: cannot connect ({exc})") from exc
    cluster = local_cluster(workers, memory_limit, start_method)
    return Client(cluster), cluster


def _connect(scheduler: str | None, workers: int, memory_limit: str,
             start_method: str) -> Future:
    """Start :func:`_client` in a thread: the cluster starts (and its workers import the
    task code) while this process reads the store and orders the tasks."""
    pool = ThreadPoolExecutor(1, thread_name_prefix="ehas-cluster-start")
    try:
        return pool.submit(_client, scheduler, workers, memory_limit, start_method)
    finally:
        pool.shutdown(wait=False)


def _prepare_in_background(store: RecordStore) -> None:
    """:meth:`RecordStore.prepare` in a thread: done while this process mostly waits (for
    the cluster, the sample, the first results)."""
    threading.Thread(target=store.prepare, name="ehas-store-prepare", daemon=True).start()


def _close(client: Any, cluster: Any) -> None:
    try:
        client.close()
    finally:
        if cluster is not None:
            cluster.close()


def run_tasks(tasks: Sequence[Task] | Callable[[], Sequence[Task]], store: RecordStore, *,
              scheduler: str | None = None,
              workers: int | None = None, progress: bool = True, label: str = "sweep",
              memory_limit: str = DEFAULT_MEMORY_LIMIT,
              runner: Callable[[Task], dict[str, Any]] = run_task,
              stop_after: int | None = None, chunk: int | None = None,
              chunk_seconds: float = DEFAULT_CHUNK_SECONDS,
              start_method: str = "forkserver") -> SweepStats:
    """Run every task not yet in ``store``; write each chunk's records as it completes.

    Parameters
    ----------
    tasks : sequence of Task, or a function returning them
        Duplicates (equal keys) count once.  A function is called once, here: when the
        store is empty (a fresh sweep, which has work) the cluster starts while it runs
        (e.g. while the sample is drawn); otherwise the store is read first and a cluster
        is started only for a sweep with work left.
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
    chunk : int, optional
        Runs per Dask task; default: adaptive, about ``chunk_seconds`` of work.
    chunk_seconds : float
        Target work of one Dask task [s] when ``chunk`` is not given.
    start_method : {"forkserver", "spawn"}
        How a LocalCluster starts its workers: ``forkserver`` (default) forks every worker
        from one server process that has imported the task code once (``spawn`` where
        there is no forkserver, e.g. on Windows); ``spawn`` (Dask's default) starts each
        worker as a fresh interpreter that imports it itself.  A worker restarted after a
        death is spawned either way.
    """
    start = time.perf_counter()
    if workers is None:
        workers = os.cpu_count() or 1
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
        raise ParameterError(f"--workers {workers!r}: allowed: an integer >= 0")
    if chunk is not None and (isinstance(chunk, bool) or not isinstance(chunk, int)
                              or chunk < 1):
        raise ParameterError(f"chunk {chunk!r}: allowed: an integer >= 1 (runs per Dask "
                             "task), or None for an adaptive size")
    if not (isinstance(chunk_seconds, int | float) and chunk_seconds > 0
            and math.isfinite(chunk_seconds)):
        raise ParameterError(f"chunk_seconds {chunk_seconds!r}: allowed: a number > 0 [s]")
    _check_start_method(start_method)
    check_scheduler_address(scheduler or None)
    distributed = workers > 0 or bool(scheduler)
    connecting = None
    if callable(tasks) and distributed and store.empty():
        # a fresh sweep has work: the cluster starts while the tasks are made
        connecting = _connect(scheduler, workers, memory_limit, start_method)
        _prepare_in_background(store)
    try:
        # otherwise the store first (a few milliseconds a part, ~0.15 ms a key): a sweep
        # with nothing left to do starts no cluster and no worker, and joins none
        unique = list({t.key: t for t in (tasks() if callable(tasks) else tasks)}.values())
        finished = store.keys()
    except BaseException:
        if connecting is not None and connecting.exception() is None:
            _close(*connecting.result())
        raise
    todo = interleaved([t for t in unique if t.key not in finished])
    if connecting is None and todo and distributed:
        connecting = _connect(scheduler, workers, memory_limit, start_method)
        _prepare_in_background(store)
    stats = SweepStats(skipped=len(unique) - len(todo))
    bar = ProgressBar(len(todo), label, progress)

    def record(results: Sequence[tuple[dict[str, Any], float]]) -> bool:
        """Write one chunk's records; True when ``stop_after`` records are written."""
        if stop_after is not None:
            results = results[:max(0, stop_after - stats.done - stats.failed)]
        store.append([rec for rec, _ in results])
        for rec, seconds in results:
            stats.task_seconds.append(seconds)
            failed = rec["status"] != "done"
            stats.failed += int(failed)
            stats.done += int(not failed)
            bar.update(failed)
        return stop_after is not None and stats.done + stats.failed >= stop_after

    try:
        if connecting is not None:
            client, cluster = connecting.result()  # an unreachable --scheduler raises here
            try:
                if todo:
                    _run_distributed(client, todo, bool(scheduler), workers, runner, record,
                                     stats, chunk, chunk_seconds)
            finally:
                _close(client, cluster)
        else:
            stats.workers = 0
            for task in todo:
                if record([timed_run(task, runner)]):
                    break
    finally:
        bar.close()
    stats.wall_seconds = time.perf_counter() - start
    return stats


def _chunk_key(chunk: Sequence[Task]) -> str:
    """The Dask key of a chunk: a hash of its tasks' keys (a resubmitted chunk of a
    killed client, still on a running cluster, is then the same Dask task)."""
    digest = hashlib.sha256("\x1f".join(t.key for t in chunk).encode()).hexdigest()[:24]
    return f"ehas-chunk{len(chunk)}-{digest}"


def _threads(client: Any) -> int:
    return max(1, sum(client.nthreads().values()))


def _run_distributed(client: Any, todo: Sequence[Task], joined: bool, workers: int,
                     runner: Callable[[Task], dict[str, Any]],
                     record: Callable[[Sequence[tuple[dict[str, Any], float]]], bool],
                     stats: SweepStats, chunk: int | None, chunk_seconds: float) -> None:
    from distributed import as_completed

    pending: deque[list[Task]] = deque()  # chunks to run again one run per Dask task
    queue = deque(todo)
    in_flight: dict[str, tuple[Any, list[Task]]] = {}
    recent: deque[float] = deque(maxlen=_RECENT)
    completed = as_completed()
    try:
        threads = _threads(client)
        stats.workers = len(client.scheduler_info(n_workers=-1).get("workers", {})) \
            if joined else workers
        checked = time.monotonic()

        def send(tasks: list[Task]) -> None:
            future = client.submit(run_chunk, tasks, runner, key=_chunk_key(tasks),
                                   pure=False)
            in_flight[future.key] = (future, tasks)
            completed.add(future)
            stats.submitted += 1
            stats.chunk_sizes.append(len(tasks))
            stats.max_in_flight = max(stats.max_in_flight, len(in_flight))

        def submit() -> None:
            if pending:
                # the runs of a chunk that failed as a whole run one at a time, alone on
                # the cluster: a worker's death then counts against its own run only
                # (Dask counts it against every task the worker held)
                if not in_flight:
                    send(pending.popleft())
                return
            while queue and len(in_flight) < CHUNKS_IN_FLIGHT_PER_THREAD * threads:
                size = chunk or chunk_size(recent, len(queue), threads, chunk_seconds)
                send([queue.popleft() for _ in range(min(size, len(queue)))])

        submit()
        for future in completed:
            _, tasks = in_flight.pop(future.key)
            try:
                results = future.result()
            except Exception as exc:  # e.g. KilledWorker after repeated worker deaths
                if len(tasks) > 1:  # one run per Dask task: only the culprit fails
                    pending.extend([t] for t in tasks)
                    submit()
                    continue
                results = [(_failed(tasks[0], exc), float("nan"))]
            recent.extend(seconds for _, seconds in results)
            if record(results):
                break
            if time.monotonic() - checked > 5.0:  # workers may join or leave a cluster
                threads, checked = _threads(client), time.monotonic()
            submit()
    finally:
        if in_flight:
            client.cancel([f for f, _ in in_flight.values()])
