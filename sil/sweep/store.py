"""A sweep's results on disk: Parquet files (pyarrow), one row per run, its full configuration beside
its figures.

The store is a folder of ``part-<session>-<n>.parquet`` files; each is written to a temporary name
and renamed when complete, so an interrupted sweep leaves only whole files and loses only the runs
it had not written yet. A row: ``run_id`` (the hash of the configuration, sil.sweep.space.run_id),
``status`` (``ok``, ``diverged`` or ``error``), ``error`` (the exception, or the dead worker, of a
failed run), every figure of sil.batch.figure_types() (null for a failed run), every configuration
column of sil.sweep.space.config_columns(), and ``worker``, ``elapsed_s`` (the run's wall time on
its worker), ``session`` (the sweep invocation that computed it) and ``finished_unix``. A run asked
for again (``--retry-failed``) gets a new row; :meth:`Store.read` keeps the last row of each run.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from sil.batch import figure_types
from sil.sweep.space import config_columns

_ARROW: dict[type, pa.DataType] = {float: pa.float64(), int: pa.int64(), bool: pa.bool_(), str: pa.string()}
#: Columns about the run itself, after run_id and before the figures.
RUN_COLUMNS: dict[str, pa.DataType] = {
    "run_id": pa.string(),
    "status": pa.string(),
    "error": pa.string(),
}
#: Columns about where and when it ran, after the configuration.
META_COLUMNS: dict[str, pa.DataType] = {
    "worker": pa.string(),
    "elapsed_s": pa.float64(),
    "session": pa.string(),
    "finished_unix": pa.float64(),
}


def schema() -> pa.Schema:
    cols = dict(RUN_COLUMNS)
    cols |= {k: _ARROW[t] for k, t in figure_types().items()}
    cfg = {k: _ARROW[t] for k, t in config_columns().items()}
    cfg["seed"] = pa.uint64()  # Timing.seed spans [0, 2^64)
    cols |= cfg
    cols |= META_COLUMNS
    return pa.schema(list(cols.items()))


def session_name() -> str:
    """A name for this invocation that sorts by time: the files of later sessions come later."""
    return time.strftime("%Y%m%dT%H%M%S", time.gmtime()) + f"-{os.getpid()}"


class Store:
    """The results folder of a sweep."""

    def __init__(self, folder: Path, session: str | None = None) -> None:
        self.folder = folder
        self.session = session or session_name()
        self.schema = schema()
        self._seq = 0
        self.rows_written = 0

    def files(self) -> list[Path]:
        return sorted(self.folder.glob("part-*.parquet")) if self.folder.is_dir() else []

    def read(self, columns: Iterable[str] | None = None) -> pa.Table:
        """Every run recorded, the last row of each run id."""
        files = self.files()
        cols = list(columns) if columns is not None else None
        if cols is not None and "run_id" not in cols:
            cols = ["run_id", *cols]
        if not files:
            return self.schema.empty_table() if cols is None else self.schema.empty_table().select(cols)
        table = pa.concat_tables(
            [pq.read_table(f, columns=cols, schema=self.schema) for f in files], promote_options="none"
        )
        ids = table.column("run_id").to_pylist()
        last = {rid: i for i, rid in enumerate(ids)}
        if len(last) == len(ids):
            return table
        return table.take(sorted(last.values()))

    def status(self) -> dict[str, str]:
        """run id -> status of the last row recorded for it."""
        t = self.read(["status"])
        ids = [str(v) for v in t.column("run_id").to_pylist()]
        return dict(zip(ids, [str(v) for v in t.column("status").to_pylist()], strict=True))

    def append(self, rows: Sequence[Mapping[str, Any]]) -> Path | None:
        """Write rows as one new file (complete or not at all)."""
        if not rows:
            return None
        self.folder.mkdir(parents=True, exist_ok=True)
        names = self.schema.names
        table = pa.Table.from_pydict({n: [r.get(n) for r in rows] for n in names}, schema=self.schema)
        path = self.folder / f"part-{self.session}-{self._seq:05d}.parquet"
        tmp = path.with_name("." + path.name + ".tmp")
        pq.write_table(table, tmp, compression="zstd")
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        tmp.replace(path)
        self._seq += 1
        self.rows_written += len(rows)
        return path
