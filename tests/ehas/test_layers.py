"""The workbench imports the layers below it at module level only.

A function-level import of ``ehas.design``, ``ehas.models`` or ``ehas.solvers`` from a
workbench module would hide a dependency from the import contract's reader and can hide a
cycle; the import-linter contract (``make test``) checks the direction, this test checks
that every such import in ``ehas/`` and its sub-packages sits at the top of its module.
(``ehas.cli`` imports the workbench modules themselves when a command runs, for the
start-up time of ``ehas --help``; that stays inside the layer.)
"""

from __future__ import annotations

import ast
from pathlib import Path

WORKBENCH = Path(__file__).resolve().parents[2] / "ehas"
LOWER = ("ehas.design", "ehas.models", "ehas.solvers")


def _function_level_imports(tree: ast.Module) -> list[tuple[int, str]]:
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            for inner in ast.walk(node):
                if isinstance(inner, ast.ImportFrom) and inner.module:
                    found.append((inner.lineno, inner.module))
                elif isinstance(inner, ast.Import):
                    found += [(inner.lineno, alias.name) for alias in inner.names]
    return found


def test_no_function_level_imports_of_lower_layers() -> None:
    offenders = []
    for path in sorted(WORKBENCH.rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        offenders += [f"{path.name}:{line} {module}"
                      for line, module in _function_level_imports(tree)
                      if module.startswith(LOWER)]
    assert not offenders, offenders


def test_the_scan_finds_a_function_level_import() -> None:
    # the scanner itself: a planted function-level import must be found
    tree = ast.parse("def f():\n    from ehas.design.rmpc import chen_gains\n")
    assert _function_level_imports(tree) == [(2, "ehas.design.rmpc")]
