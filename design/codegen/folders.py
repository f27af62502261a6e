"""Safe export folders: what the C export may write to, and how it writes.

Rules:

- ``""`` (which would mean the current folder), ``/`` (any file-system root) and the
  repository root (a folder whose ``pyproject.toml`` names the project ``ehas``, or the
  git top-level of the current folder) are refused;
- a folder that is a symbolic link, or that holds one, is refused: no file is ever written
  through a link;
- an existing non-empty folder that the export did not create (it has no
  ``.ehas-export`` marker) is refused unless ``force`` is given;
- every file is written to a temporary file in the same folder, then renamed over its
  final name, so a reader never sees half a file and a full disk leaves the old file.

A violation raises :class:`~ehas.errors.ParameterError` whose message starts with the name
of the option (``out_dir`` for the Python API, ``--out`` for the command line).
"""

from __future__ import annotations

import os
import subprocess
import tempfile
import tomllib
from pathlib import Path

from ehas.errors import ParameterError

__all__ = ["MARKER", "prepare_export_dir", "write_file"]

MARKER = ".ehas-export"
"""Name of the file that marks a folder as created by the C export."""


def _is_project_root(folder: Path) -> bool:
    try:
        doc = tomllib.loads((folder / "pyproject.toml").read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return False
    project = doc.get("project")
    return isinstance(project, dict) and project.get("name") == "ehas"


def _git_top_level() -> Path | None:
    try:
        proc = subprocess.run(["git", "rev-parse", "--show-toplevel"], capture_output=True,
                              text=True, timeout=30, check=False)
    except (OSError, subprocess.TimeoutExpired):
        return None
    top = proc.stdout.strip()
    return Path(top).resolve() if proc.returncode == 0 and top else None


def prepare_export_dir(out_dir: str | os.PathLike[str], *, force: bool = False,
                       option: str = "out_dir") -> Path:
    """Check an export folder against the rules above and create it (with its marker).

    Parameters
    ----------
    out_dir : path-like
        The folder.
    force : bool
        Allow an existing non-empty folder the export did not create.
    option : str
        Name of the option in error messages (``"--out"`` on the command line).

    Returns
    -------
    pathlib.Path
        The folder, absolute (symbolic links of its parents are not resolved).

    Raises
    ------
    ParameterError
        One line naming ``option``, the folder and the rule it breaks.
    """
    text = os.fspath(out_dir)
    if not isinstance(text, str) or not text.strip():
        raise ParameterError(f"{option} = {text!r} is not allowed: an empty path would "
                             "write into the current folder; give a folder name")
    folder = Path(os.path.abspath(text))
    if folder == Path(folder.anchor):
        raise ParameterError(f"{option} = {text!r} is a file-system root; give a folder "
                             "of its own for the export")
    if folder.is_symlink():
        raise ParameterError(f"{option} = {text!r} is a symbolic link (to "
                             f"'{os.readlink(folder)}'); the export never writes through "
                             "links, give the real folder")
    resolved = folder.resolve()
    if _is_project_root(resolved) or resolved == _git_top_level():
        raise ParameterError(f"{option} = {text!r} is the root of the repository; its "
                             "README.md and Makefile would be overwritten. Give a folder "
                             "of its own, e.g. ehas-out/codegen")
    if folder.exists():
        if not folder.is_dir():
            raise ParameterError(f"{option} = {text!r} is a file, not a folder")
        try:
            entries = list(folder.iterdir())
        except OSError as exc:
            raise ParameterError(f"{option} = {text!r} cannot be read ({exc.strerror})") \
                from exc
        links = sorted(e.name for e in entries if e.is_symlink())
        if links:
            raise ParameterError(f"{option} = {text!r} holds symbolic links ({', '.join(links)}); "
                                 "the export never writes through links, remove them")
        if entries and not (folder / MARKER).is_file() and not force:
            raise ParameterError(f"{option} = {text!r} is a non-empty folder that ehas did "
                                 f"not create ({len(entries)} entries); give an empty or new "
                                 "folder, or --force (force=True) to write into it")
    else:
        try:
            folder.mkdir(parents=True)
        except OSError as exc:
            raise ParameterError(f"{option} = {text!r} cannot be created ({exc.strerror})") \
                from exc
    if not os.access(folder, os.W_OK | os.X_OK):
        raise ParameterError(f"{option} = {text!r} is not writable")
    if not (folder / MARKER).is_file():
        write_file(folder, MARKER, "This folder was created by the ehas C export "
                   "(ehas codegen / ehas.design.codegen.export_c).\n", option=option)
    return folder


def write_file(folder: Path, name: str, data: str | bytes, *, mode: int = 0o644,
               option: str = "out_dir") -> Path:
    """Write ``folder/name`` through a temporary file in ``folder`` and an atomic rename.

    An existing symbolic link, or a non-file, at the target is refused
    (:class:`~ehas.errors.ParameterError` naming ``option``); the rename itself never
    follows a link.
    """
    target = folder / name
    if target.is_symlink():
        raise ParameterError(f"{option}: '{target}' is a symbolic link; the export never "
                             "writes through links, remove it")
    if target.exists() and not target.is_file():
        raise ParameterError(f"{option}: '{target}' exists and is not a regular file")
    payload = data.encode("utf-8") if isinstance(data, str) else data
    try:
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{name}.", suffix=".tmp")
    except OSError as exc:
        raise ParameterError(f"{option}: cannot write in '{folder}' ({exc.strerror})") \
            from exc
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(payload)
            handle.flush()
            os.fchmod(handle.fileno(), mode)
        os.replace(tmp, target)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise ParameterError(f"{option}: cannot write '{target}' ({exc.strerror})") from exc
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return target
