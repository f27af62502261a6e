"""The targets of ``make mutation`` (tools/mutation.py) name what exists.

A target whose function was renamed or moved would mutate nothing of it and report a score
over the rest; a target whose test file was renamed would fail only when someone runs the
(slow, not in ``make test``) mutation job.  Checked here against the repository itself: the
source file of every target, each of its functions (top-level functions and methods, by
the ``Class.method`` names of tools/mutation.py, parsed with ``ast``), each test file and
each test node named, and ``DEFAULT_RUN``.  And the command line's guard against
``--exclude-tests`` reading a module name as a file.
"""

from __future__ import annotations

import ast
import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _load_tool():
    spec = importlib.util.spec_from_file_location("ehas_mutation_tool",
                                                  ROOT / "tools" / "mutation.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses resolve their module by name
    try:
        spec.loader.exec_module(module)
    finally:
        del sys.modules[spec.name]
    return module


TOOL = _load_tool()


def _repository_path(source: str) -> Path:
    """``ehas/design/x.py`` -> ``design/x.py`` by the tool's own package map, longest
    import path first."""
    for dest, src in sorted(TOOL.PACKAGE_DIRS.items(), key=lambda kv: -len(kv[0])):
        if source.startswith(dest + "/"):
            return ROOT / src / source[len(dest) + 1:]
    raise AssertionError(f"{source}: not under any of {sorted(TOOL.PACKAGE_DIRS)}")


def _definitions(path: Path) -> set[str]:
    """Top-level functions and the methods of top-level classes (``Class.method``)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names: set[str] = set()
    for node in tree.body:
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            names.add(node.name)
        elif isinstance(node, ast.ClassDef):
            names.update(f"{node.name}.{item.name}" for item in node.body
                         if isinstance(item, ast.FunctionDef | ast.AsyncFunctionDef))
    return names


def _test_names(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    return {node.name for node in tree.body
            if isinstance(node, ast.FunctionDef) and node.name.startswith("test_")}


def test_package_map_is_the_repository_layout() -> None:
    # the tool's map against the two fixed points: the workbench folder and one of each
    assert _repository_path("ehas/checks.py") == ROOT / "ehas" / "checks.py"
    assert _repository_path("ehas/design/rmpc.py") == ROOT / "design" / "rmpc.py"
    assert _repository_path("ehas/solvers/lmi.py") == ROOT / "solvers" / "lmi.py"
    assert _repository_path("ehas/models/road.py") == ROOT / "models" / "road.py"


@pytest.mark.parametrize("name", sorted(TOOL.MODULES))
def test_target_names_existing_source_functions_and_tests(name: str) -> None:
    target = TOOL.MODULES[name]
    source = _repository_path(target.source)
    assert source.is_file(), (name, target.source)
    missing = sorted(set(target.functions) - _definitions(source))
    assert not missing, (name, missing)
    assert len(set(target.functions)) == len(target.functions), (name, "a function twice")
    assert target.tests, name
    for test in target.tests:
        file, _, node = test.partition("::")
        assert (ROOT / file).is_file(), (name, file)
        if node:
            assert node.split("[")[0] in _test_names(ROOT / file), (name, test)


def test_default_run_is_made_of_known_targets_once_each() -> None:
    assert set(TOOL.DEFAULT_RUN) <= set(TOOL.MODULES)
    assert len(set(TOOL.DEFAULT_RUN)) == len(TOOL.DEFAULT_RUN)


def test_union_targets_are_the_union_of_their_halves() -> None:
    modules = TOOL.MODULES
    for whole, halves in (("qp-mpc-rest-other", ("qp-mpc-rest-settings", "qp-mpc-rest-setup")),
                          ("lyapunov-rest", ("lyapunov-rest-numeric",
                                             "lyapunov-rest-symbolic"))):
        parts = [f for h in halves for f in modules[h].functions]
        assert sorted(modules[whole].functions) == sorted(parts), whole


def test_exclude_tests_does_not_swallow_a_module_name(capsys, monkeypatch) -> None:
    def never(*args, **kwargs):  # without the guard the whole DEFAULT_RUN would start
        raise AssertionError("a mutation run was started")

    monkeypatch.setattr(TOOL, "run_module", never)
    assert TOOL.main(["--exclude-tests", "tests/x.py", "limits"]) == 2
    assert capsys.readouterr().err == (
        "--exclude-tests takes test files, got the module name(s) ['limits']; put -- before "
        "the module names: --exclude-tests FILE -- MODULE\n")
    assert TOOL.main(["no-such-module"]) == 2
    assert capsys.readouterr().err.startswith("unknown module(s) ['no-such-module']; allowed: ")


def test_selection_marks_the_rest_and_refuses_a_missing_function(tmp_path) -> None:
    pytest.importorskip("libcst")  # mutmut's own dependency (the `mutation` extra)
    source = tmp_path / "m.py"
    text = ("def kept(x):\n    return x + 1\n\n\ndef other(x):\n    return x - 1\n\n\n"
            "class C:\n    def method(self):\n        return 2\n")
    source.write_text(text)
    assert TOOL._skip_unselected(source, ("kept", "C.method")) == 1
    lines = source.read_text().splitlines()
    assert lines[4] == "def other(x):  # pragma: no mutate block"
    assert lines[0] == "def kept(x):" and lines[9] == "    def method(self):"
    source.write_text(text)
    with pytest.raises(ValueError, match=r"^m\.py: no function or method \['C\.gone', "
                                         r"'renamed'\] to mutate$"):
        TOOL._skip_unselected(source, ("kept", "renamed", "C.gone"))
    assert source.read_text() == text  # nothing written
