"""Robustness maps: closed-loop sweeps of the batch kernel over any scenario parameter, on Dask.

``space.py`` (what to run: grid, Latin hypercube, from options or a YAML/TOML file, each run
validated and given a stable id), ``runner.py`` (running it: chunks of runs on a dask.distributed
cluster or in this process, failures recorded), ``store.py`` (the results: Parquet, the full
configuration of every run; a sweep run again skips what is there), ``maps.py`` (heatmaps and the
Markdown section). :func:`run_sweep` joins them; ``gear-sil sweep`` (sil/cli/sweep.py) is its
command line.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.compute as pc

from sil.sweep.maps import Criterion, write_section
from sil.sweep.runner import Runner, Summary, dask_client
from sil.sweep.space import Point, Spec, expand
from sil.sweep.store import Store

RESULTS = "results"


def run_sweep(
    spec: Spec,
    out: Path,
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    serial: bool = False,
    chunk: int | None = None,
    retry_failed: bool = False,
    progress: bool = True,
    build: Path | None = None,
    points: list[Point] | None = None,
    client: Any = None,
    flush_rows: int = 500,
) -> tuple[Summary, list[Point]]:
    """Validate the spec (nothing runs if a value is refused), then run what the results under
    ``out`` lack: in this process (``serial``), on ``client``, on the scheduler at ``scheduler``, or
    on a LocalCluster of ``workers`` processes."""
    pts = points if points is not None else expand(spec, build=build)
    store = Store(out / RESULTS)
    out.mkdir(parents=True, exist_ok=True)
    (out / "sweep.json").write_text(json.dumps({"spec": spec.to_json(), "runs": len(pts)}, indent=2) + "\n")
    kw: dict[str, Any] = {
        "chunk": chunk,
        "progress": progress,
        "build": build,
        "retry_failed": retry_failed,
        "flush_rows": flush_rows,
    }
    if serial:
        return Runner(store, **kw).run(pts), pts
    if client is not None:
        return Runner(store, client=client, **kw).run(pts), pts
    done = store.status()
    if all(p.run_id in done and not (retry_failed and done[p.run_id] == "error") for p in pts):
        return Runner(store, **kw).run(pts), pts  # nothing to run: no cluster needed
    with dask_client(scheduler, workers) as c:
        return Runner(store, client=c, **kw).run(pts), pts


def results(out: Path, points: list[Point] | None = None) -> pa.Table:
    """The results under ``out`` (only the runs of ``points`` when given)."""
    t = Store(out / RESULTS).read()
    if points is not None:
        t = t.filter(pc.is_in(t.column("run_id"), value_set=pa.array([p.run_id for p in points])))
    return t


def write_report(
    out: Path,
    spec: Spec,
    points: list[Point],
    *,
    report: Path | None = None,
    x: str | None = None,
    y: str | None = None,
    crit: Criterion | None = None,
    title: str = "Robustness map",
    level: int = 2,
) -> list[str]:
    """The map of the sweep's runs: heatmaps under ``out``/maps and the Markdown lines (written to
    ``report`` when it is ``out``/sweep.md, the default)."""
    path = report or out / "sweep.md"
    swept = [a.name for a in spec.axes]
    lines = write_section(
        results(out, points), swept, out / "maps", report=path, x=x, y=y, crit=crit, title=title, level=level
    )
    if report is None:
        path.write_text("\n".join(lines) + "\n")
    return lines


__all__ = ["Criterion", "Spec", "Summary", "run_sweep", "results", "write_report", "expand"]
