"""Execute the notebooks under ``notebooks/`` into ``build/notebooks/`` (for the site).

Usage: ``python tools/execute_notebooks.py [--all] [--no-plots]``.  A notebook whose executed
copy is newer than its source is skipped unless ``--all``.  The notebook tests write the same
copies (``tests/test_notebooks.py``), so after ``make test`` nothing is executed again; the
site (``make docs``) renders the copies without executing anything itself.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import nbformat
from nbclient import NotebookClient

ROOT = Path(__file__).resolve().parents[1]
SOURCE = ROOT / "notebooks"
TARGET = ROOT / "build" / "notebooks"


def execute(path: Path, *, timeout: int = 600) -> nbformat.NotebookNode:
    """Run one notebook in a fresh kernel (cwd = notebooks/) and return it with outputs."""
    nb = nbformat.read(path, as_version=4)
    client = NotebookClient(nb, kernel_name="python3", timeout=timeout,
                            resources={"metadata": {"path": str(path.parent)}})
    client.execute()
    return nb


def save(nb: nbformat.NotebookNode, name: str) -> Path:
    """Write an executed notebook to ``build/notebooks/name``."""
    TARGET.mkdir(parents=True, exist_ok=True)
    out = TARGET / name
    nbformat.write(nb, out)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--all", action="store_true", help="execute even if up to date")
    parser.add_argument("--no-plots", action="store_true", help="set EHAS_NO_PLOTS")
    args = parser.parse_args(argv)
    os.environ.setdefault("MPLBACKEND", "Agg")
    if args.no_plots:
        os.environ["EHAS_NO_PLOTS"] = "1"
    for src in sorted(SOURCE.glob("*.ipynb")):
        done = TARGET / src.name
        if not args.all and done.exists() and done.stat().st_mtime >= src.stat().st_mtime:
            print(f"{src.name}: up to date", file=sys.stderr)
            continue
        print(f"{src.name}: executing …", file=sys.stderr, flush=True)
        save(execute(src), src.name)
    return 0


if __name__ == "__main__":
    sys.exit(main())
