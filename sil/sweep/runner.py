"""Running a sweep's runs: on a Dask cluster (dask.distributed) or in this process, into the store.

The unit of work sent to a worker is a chunk of runs (:func:`run_chunk`): a Dask task costs about a
millisecond of scheduling and transfer, a run of the paper's 1,500 tau about 60 ms, so a chunk of
tens of runs keeps the overhead well under 1 % while leaving enough chunks to balance the workers.
The chunks are submitted through a window of a few per worker (the scheduler never holds the whole
sweep) and collected as they complete; the driver writes the rows to the store every
``flush_rows`` runs or ``flush_s`` seconds, so an interrupted sweep keeps what it had written.

Failures: a run that raises is caught on its worker and recorded as a row with status ``error`` and
the exception; the chunk goes on. A chunk whose worker died (Dask gives up on a task after its
``allowed-failures`` deaths: KilledWorker) is split into single runs, and those are sent again
alone, one at a time (each up to SINGLE_RETRIES times), so that only the run that kills its worker
is recorded as failed, with the worker's death as its error, and not one that only waited behind
it on that worker. Losing the scheduler itself stops the sweep (what was written stays).

Workers: a LocalCluster of one single-threaded worker process per core by default
(:func:`dask_client`), or any scheduler's address; every worker must have this package and its
CMake build (the kernel, sil/batch.py), e.g. a checkout with ``./gear setup`` on each machine.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import socket
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sil.sweep.space import Point, row_to_flat
from sil.sweep.store import Store

#: Runs per chunk at most (about 4 s of work at 60 ms a run).
CHUNK_MAX = 64
#: A run whose worker died is sent again alone this many times before it is recorded as failed.
SINGLE_RETRIES = 2


def run_chunk(
    records: Sequence[tuple[str, dict[str, Any]]], build: str | None = None
) -> list[dict[str, Any]]:
    """Run each (run id, flat record) on this process's kernel; one result row per run, failures
    included (status ``error`` and the exception's type and message)."""
    from sil.batch import from_flat, run

    where = f"{socket.gethostname()}:{os.getpid()}"
    out: list[dict[str, Any]] = []
    for rid, flat in records:
        t0 = time.perf_counter()
        row: dict[str, Any] = {"run_id": rid, "worker": where}
        try:
            sc, m = from_flat(flat)
            r = run(sc, m, build=Path(build) if build else None)
            row.update(r.figures)
            row["status"] = r.status
        except Exception as exc:  # noqa: BLE001 - every failure of a run is recorded, the rest goes on
            row["status"] = "error"
            row["error"] = f"{type(exc).__name__}: {exc}"
        row["elapsed_s"] = time.perf_counter() - t0
        row["finished_unix"] = time.time()
        out.append(row)
    return out


@dataclass
class Summary:
    """What a sweep did: ``total`` runs in the spec, ``skipped`` (already in the results),
    ``computed`` now, ``failed`` (runs of the spec whose last row is an error, old ones included)."""

    total: int
    skipped: int = 0
    computed: int = 0
    failed: int = 0
    wall_s: float = 0.0
    workers: int = 0
    chunk: int = 0
    failed_ids: list[str] = field(default_factory=list)


class SweepAborted(RuntimeError):
    """The cluster went away; the rows written so far are kept."""


def default_chunk(todo: int, workers: int) -> int:
    """About 16 chunks per worker, at most CHUNK_MAX runs each."""
    return max(1, min(CHUNK_MAX, todo // max(1, 16 * workers)))


def default_workers() -> int:
    return os.cpu_count() or 1


def _distributed() -> Any:
    """dask.distributed (its API is untyped: Any keeps mypy --strict quiet about it)."""
    import distributed

    return distributed


@contextlib.contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None) -> Iterator[Any]:
    """A dask.distributed Client: on the scheduler at ``scheduler`` (``tcp://host:8786``), else on
    a LocalCluster of ``workers`` single-threaded worker processes (default: one per core)."""
    dist = _distributed()
    if scheduler:
        try:
            client = dist.Client(scheduler, timeout="30s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise SweepAborted(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
        try:
            yield client
        finally:
            client.close()
        return
    import dask

    # Worker memory flat in the number of runs: no statistical profiler (it keeps a snapshot a second
    # for the dashboard, low-level-log-length of them) and short developer logs (each entry of the
    # stimulus log holds a task's records); the worker processes inherit this configuration.
    quiet = {"distributed.worker.profile.enabled": False, "distributed.admin.low-level-log-length": 100}
    with dask.config.set(quiet):
        cluster = dist.LocalCluster(
            n_workers=workers or default_workers(),
            threads_per_worker=1,
            processes=True,
            dashboard_address=":0",
            silence_logs=logging.ERROR,
        )
    client = dist.Client(cluster)
    try:
        yield client
    finally:
        client.close()
        cluster.close()


class Runner:
    """Runs points into a store: ``client`` a dask.distributed Client, None for this process."""

    def __init__(
        self,
        store: Store,
        *,
        client: Any = None,
        chunk: int | None = None,
        progress: bool = True,
        build: Path | None = None,
        retry_failed: bool = False,
        flush_rows: int = 500,
        flush_s: float = 10.0,
        on_chunk: Callable[[int], None] | None = None,
    ) -> None:
        self.store = store
        self.client = client
        self.chunk = chunk
        self.progress = progress
        self.build = str(build) if build else None
        self.retry_failed = retry_failed
        self.flush_rows = flush_rows
        self.flush_s = flush_s
        self.on_chunk = on_chunk
        self._rows: dict[str, dict[str, Any]] = {}
        self._buffer: list[dict[str, Any]] = []
        self._last_flush = time.monotonic()
        self._failed = 0

    def _workers(self) -> int:
        if self.client is None:
            return 1
        try:
            self.client.wait_for_workers(1, timeout=60)
        except TimeoutError:
            raise SweepAborted("no Dask worker joined the scheduler within 60 s") from None
        info = self.client.scheduler_info()["workers"]
        return max(1, sum(int(w.get("nthreads", 1)) for w in info.values()))

    def run(self, points: Sequence[Point]) -> Summary:
        t0 = time.monotonic()
        done = self.store.status()
        todo = [
            p for p in points if p.run_id not in done or (self.retry_failed and done[p.run_id] == "error")
        ]
        summary = Summary(total=len(points), skipped=len(points) - len(todo))
        if todo:
            summary.workers = self._workers()
            summary.chunk = self.chunk or default_chunk(len(todo), summary.workers)
            self._rows = {p.run_id: p.row for p in todo}
            chunks = [todo[i : i + summary.chunk] for i in range(0, len(todo), summary.chunk)]
            bar = _progress(len(todo), self.progress)
            try:
                if self.client is None:
                    for c in chunks:
                        self._take(run_chunk([(p.run_id, row_to_flat(p.row)) for p in c], self.build), bar)
                else:
                    self._run_dask(chunks, summary.workers, bar)
            finally:
                self._flush(force=True)
                bar.close()
            summary.computed = len(todo)
        status = self.store.status()
        summary.failed_ids = [p.run_id for p in points if status.get(p.run_id) == "error"]
        summary.failed = len(summary.failed_ids)
        summary.wall_s = time.monotonic() - t0
        return summary

    def _take(self, rows: list[dict[str, Any]], bar: Any) -> None:
        before = self._failed
        for r in rows:
            self._buffer.append(self._rows[r["run_id"]] | r | {"session": self.store.session})
            self._failed += r["status"] == "error"
        bar.update(len(rows))
        if self._failed != before:
            bar.set_postfix(failed=self._failed, refresh=False)
        self._flush()
        if self.on_chunk is not None:
            self.on_chunk(len(rows))

    def _flush(self, force: bool = False) -> None:
        if not self._buffer:
            return
        if (
            force
            or len(self._buffer) >= self.flush_rows
            or time.monotonic() - self._last_flush >= self.flush_s
        ):
            self.store.append(self._buffer)
            self._buffer = []
            self._last_flush = time.monotonic()

    def _run_dask(self, chunks: list[list[Point]], workers: int, bar: Any) -> None:
        client = self.client
        pending: deque[list[Point]] = deque(chunks)
        # Runs whose task failed with its worker: each is sent alone, one at a time, so that a run
        # that kills its worker dies alone and one that only waited behind it on that worker is not
        # blamed (Dask fails every task of a dead worker).
        suspects: deque[Point] = deque()
        deaths: dict[str, int] = {}
        # one task running on each worker thread and one waiting: no worker waits for the driver
        window = workers + 1
        inflight: dict[Any, list[Point]] = {}
        ac = _distributed().as_completed()
        serial = 0

        def send(c: list[Point]) -> None:
            nonlocal serial
            recs = [(p.run_id, row_to_flat(p.row)) for p in c]
            what = f"run-{c[0].run_id}" if len(c) == 1 else f"chunk-{c[0].run_id}-{len(c)}"
            key = f"gear-sweep-{self.store.session}-{serial}-{what}"
            serial += 1
            fut = client.submit(run_chunk, recs, self.build, key=key, pure=False)
            inflight[fut] = c
            ac.add(fut)

        def submit() -> None:
            if suspects and not any(len(c) == 1 and c[0].run_id in deaths for c in inflight.values()):
                send([suspects.popleft()])
            while pending and len(inflight) < window:
                send(pending.popleft())

        try:
            submit()
            for fut in ac:
                c = inflight.pop(fut)
                try:
                    rows = fut.result()
                except Exception as exc:  # noqa: BLE001 - a dead worker (KilledWorker) or a lost task
                    if client.status != "running":
                        raise SweepAborted(f"lost the Dask scheduler: {exc}") from exc
                    for p in c:
                        deaths[p.run_id] = deaths.get(p.run_id, 0) + 1
                    if len(c) == 1 and deaths[c[0].run_id] > SINGLE_RETRIES:
                        self._take([_failed_row(c[0].run_id, exc)], bar)
                    else:
                        suspects.extend(c)
                else:
                    self._take(rows, bar)
                fut.release()
                submit()
        except BaseException:
            for f in inflight:
                f.cancel()
            raise


def _failed_row(rid: str, exc: BaseException) -> dict[str, Any]:
    text = f"{type(exc).__name__}: {exc}"
    if type(exc).__name__ == "KilledWorker":
        text = f"KilledWorker: the worker process died while running this run ({exc})"
    return {"run_id": rid, "status": "error", "error": text[:2000], "finished_unix": time.time()}


class _NoBar:
    def update(self, n: int) -> None:
        pass

    def set_postfix(self, **kw: Any) -> None:
        pass

    def close(self) -> None:
        pass


def _progress(total: int, enabled: bool) -> Any:
    if not enabled:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, unit="run", smoothing=0.05, mininterval=0.5, dynamic_ncols=True)


def rate(summary: Summary) -> float:
    """Runs computed per wall second."""
    return summary.computed / summary.wall_s if summary.wall_s > 0 else math.nan
