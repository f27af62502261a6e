"""What a sweep command knows about its output folder before it imports the workbench.

- :func:`code_version`: the ehas version and a hash of its source (part of every task key).
- :func:`invocation_fingerprint`: a hash of one invocation's inputs (the command, the
  arguments that define its tasks, the configuration file's bytes, the code version).
- :func:`completion_marker`: the file a command writes into the record store's folder once
  every task of an invocation is in the store.

``ehas montecarlo`` and ``ehas pareto`` start the server their local workers fork from
(:mod:`ehas.sweep.forkserver`) first thing, so that its imports overlap the command's
own.  A rerun of a finished invocation (the marker of its fingerprint present) skips that
early start: it has nothing to run, and the engine still starts a cluster when the store
says otherwise (:func:`ehas.sweep.engine.run_tasks` reads the store before it starts any),
so the marker decides when the server starts, never which tasks run.  This module imports
nothing heavy: the command imports it before the workbench.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import ehas
import ehas.design
import ehas.models
import ehas.solvers

__all__ = ["code_version", "invocation_fingerprint", "completion_marker", "STORE_NAME"]

STORE_NAME = "records.parquet"
"""Folder name of the record store inside a sweep's output folder."""


@functools.cache
def code_version() -> str:
    """ehas version and a SHA-256 (12 hex digits) of the installed package's source.

    A changed equation, design or metric gives new keys, so a resumed sweep never mixes
    records of two versions of the code.
    """
    root = Path(ehas.__file__).resolve().parent
    digest = hashlib.sha256()
    dirs = [root] + [Path(m.__path__[0]) for m in (ehas.models, ehas.design, ehas.solvers)]
    for folder in dirs:
        for path in sorted(folder.rglob("*.py")):
            digest.update(path.relative_to(folder).as_posix().encode())
            digest.update(path.read_bytes())
    return f"{ehas.__version__}+{digest.hexdigest()[:12]}"


def invocation_fingerprint(command: str, arguments: Mapping[str, Any],
                           config: str | os.PathLike[str] | None) -> str | None:
    """SHA-256 (20 hex digits) of ``command``, ``arguments`` (JSON-able values), the bytes
    of the ``config`` file and :func:`code_version`; None when the file cannot be read
    (the command then reports it, and no marker is used)."""
    spec: dict[str, Any] = {"command": command, "arguments": dict(arguments),
                            "code": code_version(), "config": None}
    if config is not None:
        try:
            spec["config"] = hashlib.sha256(Path(config).read_bytes()).hexdigest()
        except OSError:
            return None
    try:
        text = json.dumps(spec, sort_keys=True, separators=(",", ":"))
    except (TypeError, ValueError):
        return None
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def completion_marker(out_dir: str | os.PathLike[str], fingerprint: str) -> Path:
    """The marker file of a finished invocation: ``_complete-<fingerprint>`` in the store's
    folder (a ``_`` name, which Parquet readers of the folder skip)."""
    return Path(out_dir) / STORE_NAME / f"_complete-{fingerprint}"
