"""Settings of the whole test session: the suite runs on every core with pytest-xdist.

``make test`` runs ``pytest -n auto --dist loadgroup`` (the Makefile's ``PYTEST_ARGS``;
``make test PYTEST_ARGS="-n 0"`` runs it serially).  Every xdist worker is a process of its
own that collects the whole suite and runs the tests the controller hands it, so a
module-scoped fixture is built once per worker that runs a test needing it.  Three rules
keep that cheap:

- A test that uses a module-scoped (or wider) fixture defined under ``tests/`` is marked
  ``xdist_group(<its module>)`` here (``xdist_group(<the fixture's file>)`` for a session
  fixture), so that every such test runs on one worker and the fixture (a derived design,
  a compiled build, a Dask cluster, a check run) is built once per run, as in a serial
  run.  A test without such a fixture is scheduled on its own, wherever a worker is free.
  A test's own ``xdist_group`` mark is kept.
- ``-n auto`` is one worker per core this process may use, and no more workers than the
  available memory holds at :data:`MEMORY_PER_WORKER` each
  (``PYTEST_XDIST_AUTO_NUM_WORKERS`` overrides it, as in pytest-xdist).
- Under xdist the longest tests (:data:`LONG_TESTS`, measured) are handed out first, so
  that a long test does not start last while the other workers idle.  A serial run keeps
  the collection order.

Shared state between workers: the compile cache (``$EHAS_CACHE_DIR``) is safe to share (an
entry is built under an exclusive lock and renamed into place,
``tests/solvers/test_compile_cache.py``).  Tests write to ``tmp_path`` or a fresh temporary
folder (per test, so per worker), with two exceptions: the documentation build
(``tests/test_docs.py``, the one test that writes ``build/api-src/`` and ``docs/notebooks/``)
and the notebook tests, which replace their executed copies in ``build/notebooks/``
atomically (``tests/test_notebooks.py``) because the documentation build may be reading them
on another worker at the same time.  Ports are the system's free ones (port 0).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

__all__ = ["LONG_TESTS", "MEMORY_PER_WORKER"]

TESTS = Path(__file__).resolve().parent
_GROUP = pytest.StashKey[str]()

MEMORY_PER_WORKER = 3 * 1024 ** 3
"""Bytes of memory one worker may need [B]: the largest tests (a notebook kernel beside its
worker, a Dask cluster of two 1 GiB workers) peak at 2-3 GB."""

LONG_TESTS = (
    "tests/ehas/test_checks.py",
    "tests/test_notebooks.py::test_notebook_04_lyapunov_checks",
    "tests/design/test_fopid_loop.py",
    "tests/ehas/test_cli.py::test_check_on_the_seed_actuator_fails_road_holding",
    "tests/test_notebooks.py",
    "tests/ehas/test_sweep.py",
    "tests/ehas/test_cli.py::test_compare_json_schema",
    "tests/ehas/test_cli.py::test_check_exits_1_naming_the_failing_check",
    "tests/test_docs.py",
    "tests/design/test_baselines.py::test_stationary_rms_agrees_with_a_long_simulation",
    "tests/design/test_qp_runtime.py",
    "tests/design/test_codegen_daqp.py",
)
"""Node-id prefixes of the longest tests and modules, longest first, by their mean over
three 2-worker runs of 2026-12-17 (load average 5-13): 234, 204, 187, 141, 128 (the other
notebooks), 125, 117, 99, 68, 67, 65 (one run) and 63 s; 64-71 % of the suite's 1970-2190 s
of test time on that machine.  Under xdist the collection is reordered so that these come
first; a prefix that matches nothing is ignored
(tests/test_parallel.py checks that each names a file and test that exist)."""


def _available_memory() -> int | None:
    """MemAvailable of /proc/meminfo [B], or None where there is no such file."""
    try:
        with open("/proc/meminfo", encoding="ascii") as handle:
            for line in handle:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


@pytest.hookimpl(tryfirst=True, optionalhook=True)
def pytest_xdist_auto_num_workers(config: pytest.Config) -> int | None:
    """Workers of ``-n auto``: the usable cores, capped by the available memory."""
    if os.environ.get("PYTEST_XDIST_AUTO_NUM_WORKERS"):
        return None  # pytest-xdist reads it
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") \
        else (os.cpu_count() or 1)
    memory = _available_memory()
    if memory is not None:
        cores = min(cores, memory // MEMORY_PER_WORKER)
    return max(1, int(cores))


def _shared_fixture_group(item: pytest.Item) -> str | None:
    """The group of ``item`` if it uses a fixture of wider than function scope that is
    defined under ``tests/``: its module for a module- or class-scoped fixture, the file
    that defines the fixture for a session- or package-scoped one (so that every module
    using a conftest's session fixture shares one worker).  Built-in and plugin fixtures
    (``tmp_path_factory``, ``worker_id``) cost nothing to build twice."""
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return None
    for name in info.names_closure:
        definitions = info.name2fixturedefs.get(name, ())
        if not definitions or definitions[-1].scope == "function":
            continue
        definition = definitions[-1]  # the one this item gets
        source = getattr(definition.func, "__code__", None)
        if source is None or not Path(source.co_filename).is_relative_to(TESTS):
            continue
        if definition.scope in ("session", "package"):
            return Path(source.co_filename).relative_to(TESTS.parent).as_posix()
        return item.nodeid.split("::", 1)[0]
    return None


def _long_rank(nodeid: str) -> int:
    for rank, prefix in enumerate(LONG_TESTS):
        if nodeid.startswith(prefix):
            return rank
    return len(LONG_TESTS)


def pytest_configure(config: pytest.Config) -> None:
    # pytest-xdist's scope schedulers (loadgroup, loadscope, loadfile) reorder the work
    # units by their number of tests unless told not to; the order of the collection
    # below (long tests first, then groups by size) is the one meant
    if getattr(config.option, "dist", "no") in ("loadgroup", "loadscope", "loadfile"):
        config.option.loadscopereorder = False


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Group the tests of a module fixture; in an xdist worker, order the collection so
    that the long tests come first, then the groups by their number of tests, then the
    rest in collection order."""
    sizes: dict[str, int] = {}
    for item in items:
        if item.get_closest_marker("xdist_group") is None:
            module = _shared_fixture_group(item)
            if module is not None:
                item.add_marker(pytest.mark.xdist_group(module))
        # the group's name as pytest-xdist forms it (every xdist_group mark of the item)
        names = {str(m.args[0] if m.args else m.kwargs.get("name", "default"))
                 for m in item.iter_markers("xdist_group")}
        if names:
            group = "_".join(sorted(names))
            sizes[group] = sizes.get(group, 0) + 1
            item.stash[_GROUP] = group
    if not hasattr(config, "workerinput"):
        return  # the controller or a serial run: collection order

    def key(item: pytest.Item) -> tuple[int, int]:
        group = item.stash.get(_GROUP, None)
        return _long_rank(item.nodeid), -(sizes[group] if group is not None else 1)

    items.sort(key=key)  # stable: a group stays together, in collection order
