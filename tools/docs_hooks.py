"""MkDocs hooks of the ehas site (``mkdocs.yml``: ``hooks``).

- The notebooks under ``notebooks/`` are copied into ``docs/notebooks/`` (not tracked) before
  the build; an executed copy under ``build/notebooks/`` (written by the notebook tests or by
  ``make docs``) is preferred when it is newer than its source, so the site shows the
  outputs without executing anything itself.
- ``reference/cli.md`` is generated from ``ehas.cli.build_parser()``: every command's
  ``--help``, so the page cannot drift from the parser.
- ``reference/api/<module>.md`` is generated for every module of the four packages
  (``ehas``, ``ehas.models``, ``ehas.design``, ``ehas.solvers``), each a mkdocstrings
  ``::: module`` directive rendering its numpydoc docstrings.
"""

from __future__ import annotations

import argparse
import os
import shutil
from pathlib import Path
from typing import Any

from mkdocs.structure.files import File, Files

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {"ehas": ROOT / "ehas", "ehas.models": ROOT / "models",
            "ehas.design": ROOT / "design", "ehas.solvers": ROOT / "solvers"}
_LAYER_TITLES = {"ehas": "workbench (ehas)", "ehas.models": "models", "ehas.design": "design",
                 "ehas.solvers": "solvers"}


def _copy_notebooks(docs_dir: Path) -> None:
    target = docs_dir / "notebooks"
    target.mkdir(exist_ok=True)
    sources = sorted((ROOT / "notebooks").glob("*.ipynb"))
    names = {p.name for p in sources}
    for stale in target.glob("*.ipynb"):
        if stale.name not in names:
            stale.unlink()
    for src in sources:
        executed = ROOT / "build" / "notebooks" / src.name
        pick = executed if executed.exists() and \
            executed.stat().st_mtime >= src.stat().st_mtime else src
        dest = target / src.name
        if not dest.exists() or dest.read_bytes() != pick.read_bytes():
            shutil.copyfile(pick, dest)


def _stage_sources() -> Path:
    """``build/api-src/ehas``: a copy of the sources in the installed package layout.

    The distribution maps ``models/`` to ``ehas.models`` and so on
    (``[tool.setuptools.package-dir]``); the docstring collector reads sources statically,
    follows symlinks to their real folders, and so needs a copy laid out by import name.
    """
    stage = ROOT / "build" / "api-src" / "ehas"
    if stage.exists():
        shutil.rmtree(stage)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    shutil.copytree(ROOT / "ehas", stage, ignore=ignore)
    for name, folder in PACKAGES.items():
        if name != "ehas":
            shutil.copytree(folder, stage / name.split(".", 1)[1], ignore=ignore)
    return stage.parent


def on_startup(*, command: str, dirty: bool) -> None:
    # before any plugin's on_config: the docstring collector resolves its search paths when
    # its handler starts, and a path that does not exist yet is dropped; the collector then
    # finds the repository's own ehas/ (without models/, design/, solvers/) instead
    _stage_sources()


def on_pre_build(config: Any) -> None:
    _copy_notebooks(Path(config["docs_dir"]))


def _cli_reference() -> str:
    os.environ.setdefault("COLUMNS", "100")
    from ehas.cli import build_parser

    parser = build_parser()
    lines = ["# Command line reference", "",
             "Generated from `ehas.cli.build_parser()` at build time: each section is the "
             "command's own `--help`.", "",
             "Exit codes: 0 on success; `ehas check` and `ehas codegen` exit 1 when a check "
             "or the verification fails; a usage or configuration error exits 2 with one "
             "line on stderr. With `--json`, stdout carries only JSON; progress and warnings "
             "go to stderr.", "", "## ehas", "", "```text", parser.format_help().rstrip(),
             "```", ""]
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name, command in sub.choices.items():
        lines += [f"## ehas {name}", "", "```text", command.format_help().rstrip(), "```", ""]
    return "\n".join(lines)


def _modules() -> list[tuple[str, str]]:
    """(layer, dotted module name) of every public module."""
    out = []
    for package, folder in PACKAGES.items():
        for path in sorted(folder.rglob("*.py")):
            rel = path.relative_to(folder).with_suffix("")
            parts = list(rel.parts)
            if any(p.startswith("_") and p != "__init__" for p in parts):
                continue
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out.append((package, ".".join([package, *parts])))
    return out


def _api_index(modules: list[tuple[str, str]]) -> str:
    lines = ["# API reference", "",
             "Generated from the docstrings (numpydoc style) of every module, one page per "
             "module, grouped by layer: the imports go one way, workbench → design → "
             "solvers / models.", ""]
    for package in PACKAGES:
        lines += [f"## {_LAYER_TITLES[package]}", ""]
        lines += [f"- [`{m}`]({m}.md)" for p, m in modules if p == package]
        lines.append("")
    return "\n".join(lines)


def on_files(files: Files, config: Any) -> Files:
    files.append(File.generated(config, "reference/cli.md", content=_cli_reference()))
    modules = _modules()
    files.append(File.generated(config, "reference/api/index.md", content=_api_index(modules)))
    for _package, module in modules:
        files.append(File.generated(config, f"reference/api/{module}.md",
                                    content=f"# `{module}`\n\n::: {module}\n"))
    return files
