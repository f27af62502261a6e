"""Atomic file output: every file is written to a temporary file in its own folder, then
renamed over the target.

A reader (or a rerun after a full disk, a kill or a power cut) therefore sees either the
previous complete file or the new complete file, never a truncated one.  An OS error (no
space, read-only folder, a path under a regular file) becomes a
:class:`~ehas.errors.ParameterError` that names the option the path came from and the
path; the temporary file is removed and the previous target is left untouched.

:func:`check_output_dir` checks, before any work starts, that a folder exists or can be
made and that a file can be created in it.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO

from ehas.errors import ParameterError

__all__ = ["atomic_write", "atomic_writer", "write_bytes", "write_text", "check_output_dir"]


def _refuse_target(target: Path, option: str) -> None:
    if target.is_symlink():
        raise ParameterError(f"{option}: '{target}' is a symbolic link; ehas never writes "
                             "through links, remove it")
    if target.exists() and not target.is_file():
        raise ParameterError(f"{option}: '{target}' exists and is not a regular file")


@contextmanager
def atomic_writer(path: str | Path, *, option: str = "output", mode: int = 0o644
                  ) -> Iterator[BinaryIO]:
    """A binary file handle whose content replaces ``path`` only when the block ends
    without an exception.

    Parameters
    ----------
    path : str or Path
        The target file; its folder must exist.
    option : str
        The option or field the path came from (``--out``, ``--save``), for messages.
    mode : int
        Permission bits of the new file.
    """
    target = Path(path)
    _refuse_target(target, option)
    folder = target.parent
    try:
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{target.name}.", suffix=".tmp")
    except OSError as exc:
        raise ParameterError(f"{option}: cannot write in '{folder}' "
                             f"({exc.strerror or exc})") from exc
    try:
        with os.fdopen(fd, "wb") as handle:
            yield handle  # type: ignore[misc]
            handle.flush()
            os.fsync(handle.fileno())
            os.fchmod(handle.fileno(), mode)
        os.replace(tmp, target)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise ParameterError(f"{option}: cannot write '{target}' ({exc.strerror or exc}); "
                             "the previous file, if any, is unchanged") from exc
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write(path: str | Path, write: Callable[[BinaryIO], object], *,
                 option: str = "output") -> Path:
    """Call ``write(handle)`` on a temporary file, then rename it to ``path``."""
    with atomic_writer(path, option=option) as handle:
        write(handle)
    return Path(path)


def write_bytes(path: str | Path, data: bytes, *, option: str = "output") -> Path:
    """Write ``data`` to ``path`` atomically."""
    return atomic_write(path, lambda handle: handle.write(data), option=option)


def write_text(path: str | Path, text: str, *, option: str = "output") -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    return write_bytes(path, text.encode("utf-8"), option=option)


def check_output_dir(path: str | Path, *, option: str) -> Path:
    """Make sure ``path`` is a folder ehas can write in, before any work starts.

    The folder is created (with its parents) if needed; a path that is a file, lies under
    a file, is empty, or a folder where no file can be created raises
    :class:`~ehas.errors.ParameterError` naming ``option``.  Returns the folder.
    """
    if str(path) == "":
        raise ParameterError(f"{option} = '': allowed: a folder path")
    folder = Path(path)
    if folder.exists() and not folder.is_dir():
        raise ParameterError(f"{option} = '{folder}': exists and is not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ParameterError(f"{option} = '{folder}': cannot create the folder "
                             f"({exc.strerror or exc})") from exc
    try:
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".ehas-write-check.", suffix=".tmp")
    except OSError as exc:
        raise ParameterError(f"{option} = '{folder}': cannot write in the folder "
                             f"({exc.strerror or exc})") from exc
    os.close(fd)
    os.unlink(probe)
    return folder
