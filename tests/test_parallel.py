"""The suite's parallel settings (tests/conftest.py): module fixtures stay on one worker,
long tests are handed out first, and ``-n auto`` respects the cores and the memory."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

pytest_plugins = ["pytester"]

CONFTEST = Path(__file__).resolve().parent / "conftest.py"


def _conftest_module():
    spec = importlib.util.spec_from_file_location("ehas_tests_conftest", CONFTEST)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_auto_workers_are_capped_by_cores_and_memory(monkeypatch) -> None:
    conftest = _conftest_module()
    monkeypatch.delenv("PYTEST_XDIST_AUTO_NUM_WORKERS", raising=False)
    monkeypatch.setattr(conftest.os, "sched_getaffinity", lambda pid: {0, 1, 2, 3})
    per = conftest.MEMORY_PER_WORKER
    for memory, expected in ((None, 4), (100 * per, 4), (2.5 * per, 2), (0.5 * per, 1)):
        monkeypatch.setattr(conftest, "_available_memory",
                            lambda m=memory: None if m is None else int(m))
        assert conftest.pytest_xdist_auto_num_workers(None) == expected, memory
    # the environment variable of pytest-xdist is left to pytest-xdist
    monkeypatch.setenv("PYTEST_XDIST_AUTO_NUM_WORKERS", "7")
    assert conftest.pytest_xdist_auto_num_workers(None) is None


def test_available_memory_is_read_from_proc_meminfo() -> None:
    if not Path("/proc/meminfo").exists():
        pytest.skip("no /proc/meminfo on this system")
    memory = _conftest_module()._available_memory()
    # between 1 MiB and the total memory (a second reading of the same file)
    total = next(int(line.split()[1]) * 1024 for line in
                 Path("/proc/meminfo").read_text().splitlines() if line.startswith("MemTotal:"))
    assert 2 ** 20 < memory <= total


def test_module_fixture_tests_share_a_worker_and_long_tests_go_first(pytester,
                                                                     monkeypatch) -> None:
    """Two workers, four modules: the three tests of a module fixture run on one worker and
    build it once, as do the four tests (two modules) of a conftest's session fixture; the
    free tests of the same module may run anywhere; the test named in LONG_TESTS is the
    first one a worker starts."""
    text = CONFTEST.read_text()
    long_tests = re.search(r"LONG_TESTS = \(\n(.*?)\n\)", text, re.S)
    assert long_tests, "LONG_TESTS is no longer a tuple literal; adjust this test"
    text = text.replace(long_tests.group(0), 'LONG_TESTS = ("test_b.py::test_long",)')
    # a session fixture of the conftest, used by two modules: one build per run
    text += (
        "\n\n@pytest.fixture(scope='session')\ndef session_costly():\n"
        "    ran = TESTS / 'ran'\n    ran.mkdir(exist_ok=True)\n"
        "    (ran / ('session-' + os.environ['PYTEST_XDIST_WORKER'])).touch()\n")
    pytester.makeconftest(text)
    for module in ("test_c", "test_d"):
        pytester.makepyfile(**{module: """
            import pytest

            @pytest.mark.parametrize("i", range(2))
            def test_uses_the_session_fixture(session_costly, i):
                pass
        """})
    pytester.makepyfile(
        test_a="""
            import os
            from pathlib import Path

            import pytest

            RAN = Path(__file__).parent / "ran"

            @pytest.fixture(scope="module")
            def costly():
                RAN.mkdir(exist_ok=True)
                (RAN / ("built-" + os.environ["PYTEST_XDIST_WORKER"])).touch()

            @pytest.mark.parametrize("i", range(3))
            def test_uses(costly, i):
                (RAN / ("used-%d-" % i + os.environ["PYTEST_XDIST_WORKER"])).touch()

            @pytest.mark.parametrize("i", range(6))
            def test_free(i):
                pass
        """,
        test_b="""
            def test_quick():
                pass

            def test_long():
                pass
        """,
    )
    # only pytest-xdist is loaded (the installed plugins cost seconds per worker)
    monkeypatch.setenv("PYTEST_DISABLE_PLUGIN_AUTOLOAD", "1")
    result = pytester.runpytest_subprocess("-p", "xdist", "-n", "2", "--dist", "loadgroup", "-v",
                                           "-p", "no:cacheprovider", timeout=240)
    result.assert_outcomes(passed=15)
    ran = sorted(p.name for p in (pytester.path / "ran").iterdir())
    built = [name for name in ran if name.startswith("built-")]
    used = {name.rsplit("-", 1)[1] for name in ran if name.startswith("used-")}
    assert len(built) == 1 and used == {built[0].rsplit("-", 1)[1]}, ran
    assert len([name for name in ran if name.startswith("session-")]) == 1, ran
    assert len(ran) == 5, ran  # one build and three uses of the module's, one session's
    # pytest-xdist prints "[gwN] [ x%] PASSED nodeid" as each result arrives, in the order
    # the worker ran its tests; the long test is the first test of one of the two workers
    firsts: dict[str, str] = {}
    for line in result.stdout.lines:
        m = re.match(r"\[(gw\d)\] .*PASSED (\S+)", line)
        if m and m.group(1) not in firsts:
            firsts[m.group(1)] = m.group(2)
    assert "test_b.py::test_long" in firsts.values(), result.stdout.lines


def test_conftest_names_existing_long_tests() -> None:
    # a renamed test would silently drop out of the head of the queue
    conftest = _conftest_module()
    root = CONFTEST.parents[1]
    for prefix in conftest.LONG_TESTS:
        path, _, name = prefix.partition("::")
        assert (root / path).is_file(), prefix
        if name:
            assert f"def {name}" in (root / path).read_text(), prefix  # a name or its start
