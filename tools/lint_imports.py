"""Run ``lint-imports`` (import-linter) on the installed layout of ehas.

The distribution maps folders outside ``ehas/`` into the package
(``[tool.setuptools.package-dir]``: ``models/`` is ``ehas.models`` and so on), and
import-linter discovers a package's modules by walking one folder.  This script builds
that folder in a temporary directory, with a symbolic link per mapped entry, and runs
``lint-imports`` on it with the contracts of ``pyproject.toml``.  Exit status: that of
``lint-imports`` (0: every contract kept).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def build_tree(target: Path) -> None:
    """Lay out the ``ehas`` package under ``target`` as it is installed."""
    mapping = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))[
        "tool"]["setuptools"]["package-dir"]
    package = target / "ehas"
    package.mkdir()
    for entry in (ROOT / mapping["ehas"]).iterdir():
        if entry.suffix == ".py" or (entry.is_dir() and (entry / "__init__.py").exists()):
            (package / entry.name).symlink_to(entry)
    for name, folder in mapping.items():
        if name != "ehas":
            link = target / Path(*name.split("."))
            if not link.exists():
                link.symlink_to(ROOT / folder)


def main() -> int:
    exe = shutil.which("lint-imports", path=str(Path(sys.executable).parent)) or shutil.which(
        "lint-imports")
    if exe is None:
        print("lint_imports: lint-imports not found; install the dev extras "
              "(pip install -e '.[dev]')", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="ehas-lint-imports-") as tmp:
        build_tree(Path(tmp))
        env = {**os.environ, "PYTHONPATH": tmp}
        return subprocess.run([exe, str(ROOT / "pyproject.toml"), "--no-cache",
                               *sys.argv[1:]], cwd=tmp, env=env, check=False).returncode


if __name__ == "__main__":
    sys.exit(main())
