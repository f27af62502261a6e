"""The documentation site builds in strict mode (a warning fails), with every page."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
mkdocs = pytest.importorskip("mkdocs", reason="docs extra not installed "
                             "(pip install -e '.[docs]')")


def test_site_builds_strict_with_cli_api_and_notebooks(tmp_path: Path) -> None:
    site = tmp_path / "site"
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1", MPLBACKEND="Agg")
    # run from build/, as `make docs` does: the API collector must find the staged layout
    cwd = ROOT / "build"
    cwd.mkdir(exist_ok=True)
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-f",
                           str(ROOT / "mkdocs.yml"), "-d", str(site)], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "WARNING" not in proc.stderr, proc.stderr[-3000:]
    # the CLI reference is the parser's own help: every sub-command is there
    from ehas.cli import build_parser

    cli = (site / "reference" / "cli" / "index.html").read_text()
    sub = next(a for a in build_parser()._actions if hasattr(a, "choices") and a.choices)
    for name in sub.choices:
        assert f"ehas {name}" in cli
    assert "--progress" in cli
    # the API reference renders docstrings (a function's numpydoc parameters)
    api = (site / "reference" / "api" / "ehas.limits" / "index.html").read_text()
    assert "check_limits" in api and "broken_limits" in api
    # every notebook is a page, and every how-to page exists
    for nb in (ROOT / "notebooks").glob("*.ipynb"):
        assert (site / "notebooks" / nb.stem / "index.html").exists(), nb.name
    for page in (ROOT / "docs" / "howto").glob("*.md"):
        assert (site / "howto" / page.stem / "index.html").exists(), page.name
