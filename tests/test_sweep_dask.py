"""gear-sil sweep on real dask.distributed clusters: two workers give the serial results bit for bit; a
sweep interrupted with Ctrl-C resumes without recomputing a run; a run that raises (a worker without
the kernel) and a worker that dies (SIGKILL from inside it) are recorded with their errors while
the rest of the sweep goes on, and the command exits 1 saying how many runs failed."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cloudpickle
import dask
import pytest
from distributed import Client, LocalCluster, WorkerPlugin

from sil.cli import main
from sil.sweep import results, run_sweep
from sil.sweep.runner import default_chunk
from sil.sweep.space import Spec, expand, parse_axis, parse_set
from sil.sweep.store import META_COLUMNS, Store

ROOT = Path(__file__).resolve().parents[1]
VENV_BIN = Path(sys.executable).parent
# the fault-injection plugin below travels to the worker processes by value
cloudpickle.register_pickle_by_value(sys.modules[__name__])


def _spec(*grid: str, sets: tuple[str, ...] = ()) -> Spec:
    return Spec(base=dict(parse_set(s) for s in sets), grid=tuple(parse_axis(g, "grid") for g in grid))


def _cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str]:
    with pytest.raises(SystemExit) as exc:
        main(["sweep", *argv])
    return int(exc.value.code or 0), capsys.readouterr().err


@pytest.fixture(scope="module")
def client() -> Iterator[Client]:
    with (
        LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=":0") as cluster,
        Client(cluster) as c,
    ):
        yield c


def _same(a: Any, b: Any) -> bool:
    return a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b))


def test_two_workers_give_the_serial_results(tmp_path: Path, client: Client) -> None:
    # jitter, loss and supervision in every run: figures that depend on the seeded draws
    spec = _spec(
        "controller=gpc,smc",
        "actuator=magnetic,hydraulic",
        "seed=0,1,2",
        sets=("duration=400", "engage=100", "jitter=exponential", "jitter_tau=0.002", "p_loss_state=0.05"),
    )
    serial, pts = run_sweep(spec, tmp_path / "serial", serial=True, progress=False)
    dask_s, _ = run_sweep(spec, tmp_path / "dask", client=client, chunk=2, progress=False, points=pts)
    assert serial.computed == dask_s.computed == 12 and dask_s.workers == 2
    a = {r["run_id"]: r for r in results(tmp_path / "serial", pts).to_pylist()}
    b = {r["run_id"]: r for r in results(tmp_path / "dask", pts).to_pylist()}
    assert a.keys() == b.keys() == {p.run_id for p in pts}
    assert len({r["worker"] for r in b.values()}) == 2  # both workers ran some
    assert sum(r["state_lost"] for r in a.values()) > 0 and len({r["lyapunov"] for r in a.values()}) == 12
    for rid, ra in a.items():
        diff = [k for k in ra if k not in META_COLUMNS and not _same(ra[k], b[rid][k])]
        assert not diff, f"{rid}: {diff}"


def test_an_interrupted_sweep_resumes_without_recomputing(tmp_path: Path, capsys: Any) -> None:
    out = tmp_path / "out"
    argv = ["--grid", "controller=gpc,smc", "--grid", "f_e=20:40:30", "--out", str(out)]
    argv += ["--set", "duration=1500", "--no-maps", "--no-progress"]
    n = 60
    proc = subprocess.Popen(
        [str(VENV_BIN / "gear-sil"), "sweep", *argv, "--workers", "2", "--chunk", "1", "--write-every", "4"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    store = Store(out / "results")
    deadline = time.monotonic() + 120
    while not store.files() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)  # Ctrl-C
    try:
        _, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise
    assert proc.returncode == 130, err
    assert "interrupted" in err and "resumes the sweep" in err
    first = {r["run_id"]: r for r in store.read().to_pylist()}
    assert 0 < len(first) < n, f"the interruption came too late to test anything: {len(first)} of {n}"
    assert not list((out / "results").glob(".*.tmp"))  # only whole files

    code, err = _cli(capsys, *argv, "--serial")
    assert code == 0, err
    assert f"{n - len(first)} runs computed on this process" in err and f"{len(first)} already" in err
    rows = Store(out / "results").read().to_pylist()
    assert len(rows) == n and len({r["run_id"] for r in rows}) == n
    sessions = {r["session"] for r in rows}
    assert len(sessions) == 2
    # every run of the first session kept its row (not recomputed): same session, same figures
    for r in rows:
        if r["run_id"] in first:
            old = first[r["run_id"]]
            assert r.keys() == old.keys() and all(_same(r[k], old[k]) for k in r)
    assert sum(r["run_id"] not in first for r in rows) == n - len(first)
    # one result file per write: the resumed session wrote only its own runs
    assert sum(pq_rows(f) for f in Store(out / "results").files()) == n


def pq_rows(path: Path) -> int:
    import pyarrow.parquet as pq

    return int(pq.ParquetFile(path).metadata.num_rows)


class KillWorkerOn(WorkerPlugin):
    """Kills its worker process (SIGKILL, as the kernel's OOM killer would) when the worker starts a
    task of the sweep that holds the run ``target``."""

    name = "kill-worker-on-run"

    def __init__(self, target: str) -> None:
        self.target = target

    def transition(self, key: Any, start: str, finish: str, **kw: Any) -> None:
        if finish == "executing" and self.target in str(key):
            os.kill(os.getpid(), signal.SIGKILL)


def test_a_worker_that_dies_is_recorded_and_the_sweep_goes_on(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    grid = ("--grid", "controller=gpc,smc", "--grid", "f_e=26:34:5", "--set", "duration=200")
    pts = expand(_spec("controller=gpc,smc", "f_e=26:34:5", sets=("duration=200",)))
    chunk = 3
    target = pts[chunk].run_id  # the first run of the second chunk: its chunk's task, then its own
    # Dask gives up on a task at the first death of its worker (allowed-failures 0, default 3); the
    # sweep splits the chunk and sends the killing run alone, twice more, before it records it
    cfg = {"distributed.scheduler.allowed-failures": 0}
    with (
        dask.config.set(cfg),
        LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=":0") as cluster,
        Client(cluster) as c,
    ):
        c.register_plugin(KillWorkerOn(target))
        pids_before = set(c.run(os.getpid).values())
        code, err = _cli(
            capsys, *grid, "--scheduler", cluster.scheduler_address, "--chunk", str(chunk),
            "--out", str(tmp_path), "--no-progress", "--no-maps",
        )  # fmt: skip
        pids_after = set(c.run(os.getpid).values())
    assert code == 1, err
    assert f"1 of {len(pts)} runs failed" in err
    assert pids_before - pids_after, "no worker process died"
    rows = {r["run_id"]: r for r in Store(tmp_path / "results").read().to_pylist()}
    assert rows.keys() == {p.run_id for p in pts}
    assert rows[target]["status"] == "error" and "KilledWorker" in rows[target]["error"]
    assert all(r["status"] == "ok" for rid, r in rows.items() if rid != target)


def test_a_run_that_raises_is_recorded_and_the_sweep_goes_on(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """One of two workers has no kernel (GEAR_BUILD points nowhere): each run it takes raises."""
    grid = ("--grid", "controller=gpc,smc", "--grid", "f_e=20:40:8", "--set", "duration=300")
    n = 16
    with (
        LocalCluster(n_workers=1, threads_per_worker=1, dashboard_address=":0") as cluster,
        Client(cluster) as c,
    ):
        bad = subprocess.Popen(
            [
                str(VENV_BIN / "dask"),
                "worker",
                cluster.scheduler_address,
                "--nthreads",
                "1",
                "--no-dashboard",
            ],
            env=os.environ | {"GEAR_BUILD": str(tmp_path / "no-build")},
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            c.wait_for_workers(2, timeout=60)
            code, err = _cli(
                capsys, *grid, "--scheduler", cluster.scheduler_address, "--chunk", "1",
                "--out", str(tmp_path / "out"), "--no-progress", "--no-maps",
            )  # fmt: skip
        finally:
            bad.send_signal(signal.SIGTERM)
            bad.wait(timeout=30)
        rows = Store(tmp_path / "out" / "results").read().to_pylist()
        failed = [r for r in rows if r["status"] == "error"]
        assert code == 1, err
        assert len(rows) == n and 0 < len(failed) < n
        assert f"{len(failed)} of {n} runs failed" in err
        assert all("BatchError" in r["error"] and "not found" in r["error"] for r in failed)
        assert all(r["lyapunov"] is None for r in failed)
        # the good worker alone runs them again
        c.wait_for_workers(1)
        code, err = _cli(
            capsys, *grid, "--scheduler", cluster.scheduler_address, "--retry-failed",
            "--out", str(tmp_path / "out"), "--no-progress", "--no-maps",
        )  # fmt: skip
    assert code == 0, err
    assert f"{len(failed)} runs computed" in err
    rows = Store(tmp_path / "out" / "results").read().to_pylist()
    assert len(rows) == n and all(r["status"] == "ok" for r in rows)


def test_default_chunk_keeps_tasks_few_and_many_enough() -> None:
    assert default_chunk(10_000, 2) == 64  # ~4 s of runs per task: overhead << 1 %
    assert default_chunk(1_000, 2) == 31  # 32 tasks: 16 per worker to balance
    assert default_chunk(10, 2) == 1
