"""The process the workers of a local sweep cluster are forked from.

A LocalCluster worker started the default way (``spawn``) is a fresh interpreter that
imports Dask, NumPy, SciPy, CasADi and the task code itself: about 2 s of CPU a worker,
paid by every worker of every invocation.  With multiprocessing's ``forkserver`` method one
server process imports all of it once (:data:`WORKER_PRELOAD`) and every worker is a fork
of it, ready in about 0.1 s.  :func:`start_worker_server` starts that server; ``ehas
montecarlo`` and ``ehas pareto`` call it before they import the workbench, so the server
imports the task code on one core while the command imports it on the other.

The server is started once per process and lives as long as it (multiprocessing's own
rule); where there is no forkserver (Windows) the workers are spawned.  A forked worker
has the server's environment, so :mod:`ehas.sweep.engine` hands the
process's environment of the moment to each worker (Dask's ``env``), as a spawned worker
would have it.  This module imports nothing heavy at import time: the command imports it
before the workbench.
"""

from __future__ import annotations

import importlib.util
import multiprocessing
import multiprocessing.forkserver
import os
import sys
from pathlib import Path

__all__ = ["WORKER_PRELOAD", "available", "start_worker_server"]

WORKER_PRELOAD = "ehas.sweep.preload"
"""The module every worker imports before its first task (the task code)."""

_DASK_HASH_SEED = "6640"
# Dask's nanny sets this PYTHONHASHSEED for the processes it spawns when none is set
# (distributed.nanny.Nanny, "consistent hashing on subprocesses"); a forked worker's seed is
# the server's, so the server is started with the same one


_PRE_SPAWN = "distributed.nanny.pre-spawn-environ"


def _configured_pre_spawn() -> dict[str, object]:
    """Dask's ``distributed.nanny.pre-spawn-environ`` setting, without importing
    ``distributed`` (about 0.7 s, which would delay the server's start by as much):
    distributed's own default (its ``distributed.yaml``, the file ``distributed.config``
    loads as Dask's defaults) updated by what the user's Dask configuration sets.  Once
    ``distributed`` is imported, Dask's configuration holds both already."""
    import dask.config

    configured = dask.config.get(_PRE_SPAWN, default=None) or {}
    if "distributed.config" in sys.modules:
        return dict(configured)
    spec = importlib.util.find_spec("distributed")
    if spec is None or spec.origin is None:
        return dict(configured)
    import yaml  # a dependency of Dask's configuration

    with open(Path(spec.origin).parent / "distributed.yaml", encoding="utf-8") as handle:
        defaults = yaml.safe_load(handle) or {}
    value = dict(defaults.get("distributed", {}).get("nanny", {}).get("pre-spawn-environ")
                 or {})
    value.update(configured)
    return value


def _pre_spawn_environ() -> dict[str, str]:
    """What Dask's nanny puts in the environment before it starts a worker process
    (``distributed.nanny.pre-spawn-environ``: one thread for OpenMP, MKL and OpenBLAS,
    the malloc trim threshold), an existing variable taking precedence, as in Dask."""
    configured = _configured_pre_spawn()
    environ = {k: os.environ.get(k, str(v)) for k, v in configured.items() if v is not None}
    if os.environ.get("PYTHONHASHSEED") in (None, "0"):
        environ["PYTHONHASHSEED"] = _DASK_HASH_SEED
    return environ


def available() -> bool:
    """True where multiprocessing has the ``forkserver`` method (POSIX; not Windows)."""
    return "forkserver" in multiprocessing.get_all_start_methods()


def start_worker_server() -> bool:
    """Start this process's forkserver with the task code preloaded (once; later calls
    return at once); False where there is no forkserver (:func:`available`).

    The server starts in the background: this call returns before its imports are done
    (about 2 s of CPU), and the first worker forked waits for them.  Dask's nanny would set
    its pre-spawn environment in this process before the first start anyway; it is set
    here before the server starts, so the server imports NumPy with one BLAS thread.
    """
    if not available():
        return False
    # The first ``distributed.utils.get_mp_context()`` with the forkserver method (the
    # nanny's, as it starts a worker) builds the server's preload list by importing, in
    # this process, every package of Dask's version report that is installed (numpy,
    # pandas, lz4: pandas alone ~0.8 s) and sets that list.  The list is set here
    # (``distributed`` and the task code) and Dask's flag marked, so none of that is
    # imported here; both are without effect once the server runs (multiprocessing
    # starts it once).  ``distributed`` itself is not imported here: the flag is marked
    # by the call that comes once it is (the local cluster's start calls this again).
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(["distributed", WORKER_PRELOAD])
    utils = sys.modules.get("distributed.utils")
    if utils is not None and hasattr(utils, "_forkserver_preload_set"):
        utils._forkserver_preload_set = True
    os.environ.update(_pre_spawn_environ())
    multiprocessing.forkserver.ensure_running()
    return True
