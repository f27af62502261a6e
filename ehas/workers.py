"""Worker processes of ``compare``: interruptible, never orphaned, a dead worker retried.

:func:`run_pooled` runs independent jobs in a spawn-context process pool and keeps three
promises:

* **Interruption.**  SIGINT or SIGTERM of the parent (during the pool) cancels the queued
  jobs, kills the workers and raises :class:`RunsInterrupted`, which carries the results
  that had finished; the caller writes them and exits with 130.  Workers ignore SIGINT
  (a Ctrl-C in a terminal reaches the whole process group; only the parent decides).
* **No orphans.**  Each worker asks the Linux kernel to kill it when its parent dies
  (``prctl(PR_SET_PDEATHSIG, SIGKILL)`` through ctypes) and, on every platform, runs a
  watchdog thread that exits the worker when its parent process id changes.
* **A dead worker.**  When a worker dies (killed with -9, out of memory), the pool breaks;
  every job that had not finished is run once more in a fresh pool.  A job that the second
  pool cannot finish either is reported in :attr:`PoolOutcome.failed`, not as a traceback.
"""

from __future__ import annotations

import concurrent.futures as cf
import ctypes
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Hashable, Mapping, Sequence
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import Any

from ehas.errors import EhasError

__all__ = ["RunsInterrupted", "PoolOutcome", "run_pooled", "worker_init"]

_PR_SET_PDEATHSIG = 1
_WATCHDOG_PERIOD = 0.5  # [s]


class RunsInterrupted(EhasError):
    """SIGINT or SIGTERM stopped the runs; :attr:`finished` holds what had finished."""

    def __init__(self, message: str, finished: Mapping[Hashable, Any],
                 total: int) -> None:
        super().__init__(message)
        self.finished = dict(finished)
        self.total = total


@dataclass
class PoolOutcome:
    """What a pool run gave: the results, and the jobs whose worker died twice."""

    results: dict[Hashable, Any] = field(default_factory=dict)
    failed: dict[Hashable, str] = field(default_factory=dict)


def _watchdog(parent: int) -> None:
    while True:
        if os.getppid() != parent:
            os._exit(1)
        time.sleep(_WATCHDOG_PERIOD)


def worker_init(parent: int) -> None:
    """Initializer of a worker: die with the parent, ignore SIGINT."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):  # pragma: no cover - libc without prctl
            pass
    if os.getppid() != parent:  # the parent died before prctl took effect
        os._exit(1)
    threading.Thread(target=_watchdog, args=(parent,), daemon=True,
                     name="ehas-parent-watchdog").start()


class _Stop(Exception):
    pass


def _kill_workers(pool: cf.ProcessPoolExecutor) -> None:
    processes = list(getattr(pool, "_processes", {}).values())
    for proc in processes:
        if proc.is_alive():
            proc.kill()
    for proc in processes:
        proc.join(timeout=1.0)
    pool.shutdown(wait=False, cancel_futures=True)


def _one_round(jobs: Sequence[tuple[Hashable, Callable[..., Any], tuple, dict]],
               workers: int, outcome: PoolOutcome, total: int,
               on_done: Callable[[Hashable], None] | None) -> list[Hashable]:
    """Run ``jobs``; returns the keys of jobs lost to a broken pool."""
    ctx = multiprocessing.get_context("spawn")  # no fork of a process holding CasADi
    pool = cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                                  initializer=worker_init, initargs=(os.getpid(),))
    stop = threading.Event()

    def on_signal(signum: int, _frame: Any) -> None:
        stop.set()
        raise _Stop(signal.Signals(signum).name)

    in_main = threading.current_thread() is threading.main_thread()
    previous = {}
    if in_main:
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, on_signal)
    lost: list[Hashable] = []
    try:
        futures = {pool.submit(fn, *args, **kwargs): key for key, fn, args, kwargs in jobs}
        for future in cf.as_completed(futures):
            key = futures[future]
            try:
                outcome.results[key] = future.result()
            except BrokenProcessPool:
                lost.append(key)
                continue
            if on_done is not None:
                on_done(key)
        pool.shutdown(wait=True)
    except BrokenProcessPool:  # broken while submitting
        _kill_workers(pool)
        lost = [key for key, *_ in jobs if key not in outcome.results]
    except (_Stop, KeyboardInterrupt) as exc:
        _kill_workers(pool)
        name = str(exc) or "SIGINT"
        raise RunsInterrupted(f"interrupted by {name}: {len(outcome.results)} of {total} "
                              "runs finished", outcome.results, total) from None
    except BaseException:
        _kill_workers(pool)
        raise
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return lost


def run_pooled(jobs: Sequence[tuple[Hashable, Callable[..., Any], tuple, dict]], *,
               workers: int, on_done: Callable[[Hashable], None] | None = None,
               total: int | None = None, finished: Mapping[Hashable, Any] | None = None
               ) -> PoolOutcome:
    """Run ``(key, function, args, kwargs)`` jobs in ``workers`` worker processes.

    Parameters
    ----------
    jobs : sequence
        Picklable functions and arguments; the order is the submission order.
    workers : int
        Worker processes.
    on_done : callable, optional
        Called with a job's key when it has finished (progress lines).
    total : int, optional
        The count of all runs of the study (for the interruption message).
    finished : mapping, optional
        Results that finished before the pool (carried into :class:`RunsInterrupted`).

    Raises
    ------
    RunsInterrupted
        On SIGINT or SIGTERM, with every finished result.
    """
    outcome = PoolOutcome(results=dict(finished or {}))
    total = total if total is not None else len(jobs) + len(outcome.results)
    by_key = {job[0]: job for job in jobs}
    lost = _one_round(jobs, workers, outcome, total, on_done)
    if lost:
        retry = [by_key[k] for k in lost]
        again = _one_round(retry, workers, outcome, total, on_done)
        for key in again:
            outcome.failed[key] = ("its worker process died twice (killed, or out of "
                                   "memory); the run was retried once")
    for key in list(outcome.results):
        if finished is not None and key in finished:
            del outcome.results[key]
    return outcome
