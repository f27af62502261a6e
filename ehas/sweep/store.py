"""The on-disk record store of a sweep: one Parquet dataset, one row per task.

Why Parquet: a sweep's records are a table (one row per task: controller, scenario, seed,
parameter deviations, tuning, status, error text and the metrics), ragged rather than an
N-d grid (failed tasks have no metrics, an ideal actuator no pressure margin, each family
its own tuning), and engineers open tables: ``pandas.read_parquet(path)``,
``polars.read_parquet(f"{path}/*.parquet")``, DuckDB, or ``pyarrow.parquet.read_table``,
with no ehas installed.  Parquet keeps float64 bit for bit.

Layout: the store is a folder ``records.parquet/`` of part files.  The records of every
completed chunk of tasks (:mod:`ehas.sweep.engine`) are written at once as one part (a
temporary file, flushed and fsynced, then renamed into place), so a killed sweep leaves
only complete parts: the store stays readable and loses at most the chunks in flight.
:meth:`RecordStore.compact` merges the parts into one
file (the merged file is renamed in before the parts are removed; a kill in between
leaves duplicates, which :meth:`RecordStore.read` drops by key).
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from ehas.errors import ParameterError
from ehas.sweep.resume import STORE_NAME

__all__ = ["RecordStore", "STORE_NAME"]



def _read_part(path: Path, columns: list[str] | None = None) -> pa.Table:
    """One part file, read as a single Parquet file: ``pq.read_table`` would go through
    pyarrow's dataset layer, which imports pandas when it is installed (~0.4 s), and a
    rerun with nothing to do reads the store and little else."""
    with pq.ParquetFile(path) as handle:
        return handle.read(columns=columns)


class RecordStore:
    """Append-only Parquet records keyed by the task key (column ``key``).

    Parameters
    ----------
    path : path
        The store folder (created on demand).
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        if self.path.exists() and not self.path.is_dir():
            raise ParameterError(f"record store {str(self.path)!r} exists and is not a folder")

    def _parts(self) -> list[Path]:
        if not self.path.is_dir():
            return []
        return sorted(self.path.glob("part-*.parquet"), key=lambda p: p.stat().st_mtime_ns)

    def prepare(self) -> None:
        """Do once in this process what the first :meth:`append` would: pyarrow converts
        Python values through pandas' API when pandas is installed, and imports it then
        (about 0.4 s).  A sweep calls this in a thread while its cluster starts, so that
        the import is not paid when the first records arrive."""
        try:
            pa.array(["key"])
        except Exception:  # the first append meets it again, and reports it
            return

    def empty(self) -> bool:
        """True when the store holds no part (no record)."""
        return not self._parts()

    def append(self, records: Iterable[Mapping[str, Any]]) -> None:
        """Write ``records`` as one new part, atomically.

        The part's columns are the union of the records' keys (in first-seen order); a
        record without a column (a failed run has no metrics) has a null there.
        """
        rows = list(records)
        if not rows:
            return
        names = list(dict.fromkeys(k for row in rows for k in row))
        columns = {name: [row.get(name) for row in rows] for name in names}
        self.path.mkdir(parents=True, exist_ok=True)
        self._write_part(pa.table(columns))

    def _write_part(self, table: pa.Table) -> None:
        """Write ``table`` as a new part: a temporary file, flushed and fsynced, renamed in."""
        name = f"part-{uuid.uuid4().hex}.parquet"
        tmp = self.path / f".{name}.tmp"
        with open(tmp, "wb") as handle:
            pq.write_table(table, handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, self.path / name)

    def read(self) -> pa.Table:
        """Every record (the last written per key), or an empty table."""
        tables = [_read_part(p) for p in self._parts()]
        if not tables:
            return pa.schema([("key", pa.string())]).empty_table()
        table = pa.concat_tables(tables, promote_options="permissive")
        keys = table.column("key").to_pylist()
        last = {k: i for i, k in enumerate(keys)}
        if len(last) == len(keys):
            return table
        return table.take(pa.array(sorted(last.values())))

    def keys(self) -> set[str]:
        """Keys of the recorded tasks."""
        keys: set[str] = set()
        for part in self._parts():
            keys.update(_read_part(part, ["key"]).column("key").to_pylist())
        return keys

    def records(self) -> list[dict[str, Any]]:
        """Every record as a dict, in key order."""
        table = self.read()
        if table.num_rows == 0:
            return []
        table = table.take(pc.sort_indices(table, [("key", "ascending")]))
        return table.to_pylist()

    def compact(self) -> None:
        """Merge all parts into one (safe against a kill at any point)."""
        parts = self._parts()
        if len(parts) <= 1:
            return
        self._write_part(self.read())
        for part in parts:
            part.unlink(missing_ok=True)
