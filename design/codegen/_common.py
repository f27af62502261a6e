"""Shared helpers of the C export: C identifiers, external tools, CSV files, templates."""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
from collections.abc import Sequence
from importlib import resources
from pathlib import Path
from string import Template

import numpy as np

from ehas.errors import CodegenError, ParameterError

__all__ = ["check_identifier", "default_compiler", "resolve_tool", "run_tool", "csv_text",
           "render", "undefined_symbols", "ALLOC_SYMBOLS", "TOOL_TIMEOUT_S"]

#: Unit round-off of IEEE-754 binary64 and binary32.
EPS_DOUBLE = 2.0**-53
EPS_FLOAT = 2.0**-24

_C_KEYWORDS = frozenset(
    "auto break case char const continue default do double else enum extern float for goto "
    "if inline int long register restrict return short signed sizeof static struct switch "
    "typedef union unsigned void volatile while main".split()
)
_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
TOOL_TIMEOUT_S = 600.0
ALLOC_SYMBOLS = frozenset({"malloc", "calloc", "realloc", "free", "aligned_alloc"})


def default_compiler() -> str:
    """The C compiler command: ``$CC``, else ``gcc``."""
    return os.environ.get("CC", "") or "gcc"


def check_identifier(quantity: str, value: object) -> None:
    """Raise :class:`ParameterError` unless ``value`` is a C identifier, not a keyword."""
    if not isinstance(value, str) or not _IDENT.match(value) or value in _C_KEYWORDS:
        raise ParameterError(
            f"{quantity} = {value!r} is not allowed; expected a C identifier "
            "([A-Za-z_][A-Za-z0-9_]*) that is not a C keyword"
        )


def resolve_tool(command: str, what: str, hint: str) -> list[str]:
    """Split a command into words and check that its program exists."""
    words = shlex.split(command)
    if not words or shutil.which(words[0]) is None:
        raise CodegenError(f"{what} '{command}' not found; {hint}")
    return words


def run_tool(cmd: list[str], cwd: Path, what: str) -> subprocess.CompletedProcess[str]:
    """Run a build tool; a failure raises :class:`CodegenError` with its output."""
    try:
        proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True,
                              timeout=TOOL_TIMEOUT_S, check=False)
    except FileNotFoundError as exc:
        raise CodegenError(f"{what}: program '{cmd[0]}' not found ({exc})") from exc
    except subprocess.TimeoutExpired as exc:
        raise CodegenError(f"{what} took longer than {TOOL_TIMEOUT_S:.0f} s: "
                           f"{' '.join(cmd)}") from exc
    except OSError as exc:
        raise CodegenError(f"{what} could not run '{' '.join(cmd)}': {exc}") from exc
    if proc.returncode != 0:
        raise CodegenError(
            f"{what} failed (exit {proc.returncode}): {' '.join(cmd)}\n"
            f"--- stderr ---\n{proc.stderr.strip()}\n--- stdout ---\n{proc.stdout.strip()}"
        )
    return proc


def csv_text(columns: Sequence[str], data: np.ndarray) -> str:
    """A CSV file: one header line, then each row with ``repr`` (round-trip) numbers."""
    lines = [",".join(columns)]
    lines.extend(",".join(repr(float(v)) for v in row) for row in np.atleast_2d(data))
    return "\n".join(lines) + "\n"


def render(template: str, **values: object) -> str:
    """Fill a template of ``templates/`` (``string.Template``; every field required)."""
    text = resources.files("ehas.design.codegen").joinpath("templates", template) \
        .read_text(encoding="utf-8")
    return Template(text).substitute({k: str(v) for k, v in values.items()})


def undefined_symbols(library: str | os.PathLike[str]) -> list[str]:
    """Names of the undefined (imported) symbols of a shared library, via ``nm -D``.

    Version suffixes (``sin@GLIBC_2.2.5``) are stripped. Used to check that a build
    imports nothing but libc/libm maths and no allocator.

    Raises
    ------
    CodegenError
        ``nm`` is not installed or fails.
    """
    nm = resolve_tool("nm", "symbol lister", "install binutils")
    proc = run_tool([*nm, "-D", "--undefined-only", str(library)], Path(library).parent, "nm")
    names = []
    for line in proc.stdout.splitlines():
        parts = line.split()
        if parts:
            names.append(parts[-1].split("@")[0])
    return names
