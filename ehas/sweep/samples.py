"""Unit-cube samples of a sweep, stored beside its records so that a rerun reads them.

Drawing a Sobol or Latin-hypercube sample (:func:`ehas.sweep.space.sample_unit`) needs
``scipy.stats.qmc``, and importing it costs about 2 s of CPU (scipy.stats imports every
distribution).  ``ehas montecarlo`` and ``ehas pareto`` therefore keep each sample they
draw as one file in the record store's folder, named by a hash of everything the sample
depends on (method, dimension, count, seed, and the SciPy and NumPy versions):

- a rerun of the same sweep reads the file (NumPy's ``.npy``, float64 bit for bit) and
  never imports scipy.stats;
- a changed argument is another hash, hence another file: a stale sample is never reused;
- a file that does not hold an ``(n, dimension)`` float64 array in ``[0, 1)`` is drawn
  again and replaced.

A fresh sweep on a local cluster draws its sample in a process forked from the worker
server (:mod:`ehas.sweep.forkserver`), which has scipy.stats imported already for the
workers, so the command's own process does not import it; elsewhere (no forkserver, a
helper that fails) the sample is drawn here.  Both give the same numbers: the same
function of the same libraries.

The file name starts with ``_``: ``pandas.read_parquet`` and ``pyarrow.dataset`` skip such
files in a dataset folder, and the store reads ``part-*.parquet`` only.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import uuid
from importlib import metadata
from pathlib import Path

import numpy as np

from ehas.sweep.space import sample_unit

__all__ = ["stored_unit_samples", "samples_path", "SAMPLER_TIMEOUT"]

SAMPLER_TIMEOUT = 300.0
"""Longest wait [s] for the forked sampler (it waits for the worker server's imports,
a few seconds; far longer only on a machine that is stalled), after which the sample is
drawn in this process."""

_FORMAT = 1  # bump when the file's layout or meaning changes


def _version(package: str) -> str:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return "unknown"


def samples_path(folder: str | os.PathLike[str], method: str, dimension: int, n: int,
                 seed: int) -> Path:
    """The file of one sample in ``folder``: ``_samples-<hash>.npy``, the hash (SHA-256,
    20 hex digits) of the method, dimension, count, seed and the SciPy and NumPy
    versions."""
    spec = {"format": _FORMAT, "method": method, "dimension": int(dimension), "n": int(n),
            "seed": int(seed), "scipy": _version("scipy"), "numpy": np.__version__}
    text = json.dumps(spec, sort_keys=True, separators=(",", ":"))
    return Path(folder) / f"_samples-{hashlib.sha256(text.encode()).hexdigest()[:20]}.npy"


def _read(path: Path, dimension: int, n: int) -> np.ndarray | None:
    """The stored sample, or None when the file is absent or not the expected array."""
    try:
        unit = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError):
        return None
    if not (isinstance(unit, np.ndarray) and unit.dtype == np.float64
            and unit.shape == (n, dimension) and np.all(unit >= 0.0)
            and np.all(unit < 1.0)):
        return None
    return unit


def _write(path: Path, unit: np.ndarray) -> None:
    """``unit`` to ``path`` atomically (a temporary file renamed in)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    try:
        with open(tmp, "wb") as handle:
            np.save(handle, unit, allow_pickle=False)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _sampler_loaded() -> bool:
    """True when this process has scipy.stats imported: a sample is then drawn here in
    about 10 ms, less than a forked process costs."""
    return "scipy.stats" in sys.modules


def _draw_to_file(method: str, dimension: int, n: int, seed: int, path: str) -> None:
    """Draw the sample and store it (the forked sampler's work)."""
    _write(Path(path), sample_unit(method, dimension, n, seed))


def _draw_in_server(method: str, dimension: int, n: int, seed: int, path: Path) -> bool:
    """Draw the sample in a process forked from the worker server; True when it stored
    it.  Starts the server if it is not running (the local cluster will need it)."""
    import multiprocessing

    from ehas.sweep.forkserver import start_worker_server

    if not start_worker_server():
        return False
    process = multiprocessing.get_context("forkserver").Process(
        target=_draw_to_file, args=(method, dimension, n, seed, str(path)),
        name="ehas-sampler", daemon=True)
    process.start()
    process.join(SAMPLER_TIMEOUT)
    if process.exitcode is None:
        process.kill()
        process.join(5.0)
    return process.exitcode == 0


def stored_unit_samples(method: str, dimension: int, n: int, seed: int,
                        folder: str | os.PathLike[str], *, forked: bool = False
                        ) -> np.ndarray:
    """``sample_unit(method, dimension, n, seed)``, read from ``folder`` when stored there
    (module docstring), else drawn and stored.

    Parameters
    ----------
    method, dimension, n, seed
        As :func:`ehas.sweep.space.sample_unit` (validated there).
    folder : path
        Where the sample is stored (the record store's folder).
    forked : bool
        Draw a missing sample in a process forked from the worker server (for a sweep
        that starts a local cluster, which starts that server anyway), unless this
        process has scipy.stats imported already.
    """
    if dimension == 0:
        return sample_unit(method, dimension, n, seed)
    path = samples_path(folder, method, dimension, n, seed)
    unit = _read(path, dimension, n)
    if unit is not None:
        return unit
    if forked and not _sampler_loaded():
        sample_unit(method, 0, n, seed)  # a bad method or count: refused here, not there
        path.parent.mkdir(parents=True, exist_ok=True)
        if _draw_in_server(method, dimension, n, seed, path):
            unit = _read(path, dimension, n)
            if unit is not None:
                return unit
    unit = sample_unit(method, dimension, n, seed)
    _write(path, unit)
    return unit
