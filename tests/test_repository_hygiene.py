"""Repository hygiene: no control bytes in a source file, no path outside the repository.

A user's clone carries only the repository, so a source file that names a document or a path
outside it (a sibling ``shared`` folder, a machine path, the design notes the project was
started from) points at nothing.  The project's own documents live in ``docs/``.

Control bytes (0x00–0x08, 0x0b, 0x0c, 0x0e–0x1f) in a source file are almost always a
``\\a`` or ``\\b`` escape that landed in a non-raw string, e.g. a LaTeX ``\\approx`` or
``\\bigl`` in a docstring; they are also checked for in the docstrings Python actually sees.
"""

from __future__ import annotations

import ast
import os
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

SOURCE_SUFFIXES = {
    ".py", ".ipynb", ".md", ".toml", ".cfg", ".txt", ".yml", ".yaml",
    ".c", ".h", ".in", ".tmpl", ".j2", ".jinja", ".mk",
}
SOURCE_NAMES = {"Makefile", "CMakeLists.txt"}
SKIP_DIRS = {"__pycache__", "build", "dist", "site", "ehas-out", "node_modules"}

CONTROL_BYTES = re.compile(rb"[\x00-\x08\x0b\x0c\x0e-\x1f]")
# Built by concatenation so that this file does not name them itself.
OUTSIDE_NAMES = ("../" + "shared", "/" + "work/", "DESIGN" + ".md", "EQUATIONS" + ".md")


def _skipped(path: Path) -> bool:
    parts = path.relative_to(ROOT).parts[:-1]
    return any(p.startswith(".") or p in SKIP_DIRS or p.endswith(".egg-info") for p in parts)


def source_files() -> list[Path]:
    """Every source file of the repository: code, notebooks, documents, configs, templates.

    The walk does not descend into a skipped folder (``.venv`` alone holds tens of thousands
    of files, which every pytest-xdist worker would otherwise list at collection)."""
    found = []
    walked = []
    for folder, dirs, files in os.walk(ROOT):
        dirs[:] = [d for d in dirs if not (d.startswith(".") or d in SKIP_DIRS
                                           or d.endswith(".egg-info"))]
        walked += [Path(folder) / name for name in files]
    for path in sorted(walked):
        if not path.is_file() or _skipped(path):
            continue
        in_templates = "templates" in path.relative_to(ROOT).parts
        if path.suffix in SOURCE_SUFFIXES or path.name in SOURCE_NAMES or in_templates:
            found.append(path)
    return found


FILES = source_files()


def test_the_file_list_covers_the_layers():
    # Guards the walk itself: a wrong ROOT or skip rule would make the checks below vacuous.
    names = {p.relative_to(ROOT).parts[0] for p in FILES}
    assert {"ehas", "models", "design", "solvers", "tests", "docs"} <= names
    assert ROOT / "pyproject.toml" in FILES and ROOT / "README.md" in FILES
    assert not any(".venv" in p.parts for p in FILES)


def test_no_control_bytes_in_source_files():
    bad = []
    for path in FILES:
        for lineno, line in enumerate(path.read_bytes().splitlines(), start=1):
            if CONTROL_BYTES.search(line):
                bad.append(f"{path.relative_to(ROOT)}:{lineno}")
    assert not bad, f"control bytes in {bad}"


def test_no_control_characters_in_docstrings():
    # A "\a" in a non-raw docstring is clean in the file and a BEL byte in help().
    bad = []
    for path in FILES:
        if path.suffix != ".py":
            continue
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
                doc = ast.get_docstring(node, clean=False)
                if doc is not None and CONTROL_BYTES.search(doc.encode("utf-8")):
                    line = getattr(node, "lineno", 1)
                    bad.append(f"{path.relative_to(ROOT)}:{line}")
    assert not bad, f"control characters in the docstrings of {bad}"


@pytest.mark.parametrize("name", OUTSIDE_NAMES)
def test_no_path_outside_the_repository(name):
    bad = [
        str(path.relative_to(ROOT))
        for path in FILES
        if name.encode() in path.read_bytes()
    ]
    assert not bad, f"{name!r} named in {bad}"
