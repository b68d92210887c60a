"""Benchmark of gear-sil sweep end to end on dask.distributed (sil/sweep), against the bare kernel.

    python tests/bench/bench_sweep.py --out DIR [--runs 1000] [--repeat 1] [--map-side 50] [--no-map]

Measures, in one run, on the paper's 1,500-tau scenario with every figure (the sweep's unit of work):
1. the bare kernel: a sample of the sweep's runs called one after the other in this process
   (sil.batch.run), runs per second by the wall clock and per CPU second of this thread;
2. Dask end to end (validation, LocalCluster of 1 and then 2 single-threaded worker processes,
   chunks, results to Parquet): a ``--runs`` sweep (controller x actuator x f_e x actuator delay)
   on each; runs per second of the sweep's wall time (the cluster already up; its start-up is
   reported beside), the speed-up of 2 workers over 1 (target 1.8) and the rate of 2 workers
   against twice the bare kernel's rate (target 0.8); also the workers' CPU seconds per run
   against the bare kernel's, which is what Dask costs whatever else the machine runs, and the
   bare kernel in 2 plain processes (no Dask) at the same time: what the shared machine gives;
   and each worker's busy share (its runs' wall time over the sweep's: 1 = never waiting for Dask;
   on a shared machine a run's wall time also holds the time the kernel lent the core to others);
3. the 10^4-run map (``--map-side``^2 x 4: GPC and SMC, magnetic and hydraulic, f_e by actuator
   delay) on 2 workers (target 10 minutes), with every worker's resident memory sampled every few
   seconds over the sweep (target: flat in the number of runs) and the map written as a report.
The machine is shared: the load average is recorded at each step; ``--repeat`` repeats step 2.
Prints the figures and writes DIR/bench_sweep.json (and the map under DIR/bench_sweep_map/).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from sil.batch import from_flat, run  # noqa: E402
from sil.sweep import run_sweep, write_report  # noqa: E402
from sil.sweep.runner import Runner, dask_client  # noqa: E402
from sil.sweep.space import Point, Spec, expand, parse_axis, row_to_flat  # noqa: E402
from sil.sweep.store import Store  # noqa: E402


def _rss_and_cpu() -> tuple[int, float]:
    import psutil

    p = psutil.Process()
    t = p.cpu_times()
    return int(p.memory_info().rss), float(t.user + t.system)


def _spec(n_fe: int, n_delay: int) -> Spec:
    return Spec(
        grid=(
            parse_axis("controller=gpc,smc", "grid"),
            parse_axis("actuator=magnetic,hydraulic", "grid"),
            parse_axis(f"f_e=20:40:{n_fe}", "grid"),
            parse_axis(f"act_delay=0:0.01:{n_delay}", "grid"),
        )
    )


def bare_kernel(points: list[Point], n: int) -> dict[str, float]:
    step = max(1, len(points) // n)
    sample = points[::step][:n]
    run(*from_flat(row_to_flat(sample[0].row)))  # warm: the library loaded
    wall, cpu = time.perf_counter(), time.thread_time()
    for p in sample:
        run(*from_flat(row_to_flat(p.row)))
    wall, cpu = time.perf_counter() - wall, time.thread_time() - cpu
    return {
        "runs": len(sample),
        "wall_s": wall,
        "cpu_s": cpu,
        "runs_per_s_wall": len(sample) / wall,
        "runs_per_s_cpu": len(sample) / cpu,
        "cpu_s_per_run": cpu / len(sample),
    }


def _run_rows(rows: list[dict[str, Any]]) -> float:
    t = time.perf_counter()
    for row in rows:
        run(*from_flat(row_to_flat(row)))
    return time.perf_counter() - t


def plain_processes(points: list[Point], workers: int, n: int) -> dict[str, float]:
    """The same runs in ``workers`` plain processes (no Dask): what the machine gives right now."""
    step = max(1, len(points) // n)
    rows = [p.row for p in points[::step][:n]]
    with ProcessPoolExecutor(workers) as ex:
        list(ex.map(_run_rows, [rows[:1]] * workers))  # warm
        t = time.perf_counter()
        list(ex.map(_run_rows, [rows[i::workers] for i in range(workers)]))
        wall = time.perf_counter() - t
    return {"workers": workers, "runs": len(rows), "wall_s": wall, "runs_per_s": len(rows) / wall}


def dask_sweep(points: list[Point], workers: int, folder: Path, sample_s: float = 0.0) -> dict[str, Any]:
    t0 = time.perf_counter()
    with dask_client(workers=workers) as client:
        start_s = time.perf_counter() - t0
        client.run(lambda: None)  # every worker up and answering
        cpu0 = sum(c for _, c in client.run(_rss_and_cpu).values())
        memory: list[dict[str, Any]] = []
        done = 0
        last = -1e9
        t_run = time.perf_counter()

        def sample(n: int) -> None:
            nonlocal done, last
            done += n
            now = time.perf_counter()
            if sample_s and now - last >= sample_s:
                last = now
                rss = {w: r for w, (r, _) in client.run(_rss_and_cpu).items()}
                memory.append(
                    {
                        "t_s": now - t_run,
                        "runs_done": done,
                        "worker_rss_mb": sorted(v / 2**20 for v in rss.values()),
                        "driver_rss_mb": _rss_and_cpu()[0] / 2**20,
                        "load_avg_1min": os.getloadavg()[0],
                    }
                )

        drv0 = _rss_and_cpu()[1]
        summary = Runner(Store(folder), client=client, progress=False, on_chunk=sample).run(points)
        drv1 = _rss_and_cpu()[1]
        cpu1 = sum(c for _, c in client.run(_rss_and_cpu).values())
    failed = summary.failed
    t = Store(folder).read(["worker", "elapsed_s"])
    busy: dict[str, float] = {}
    for w, e in zip(t.column("worker").to_pylist(), t.column("elapsed_s").to_pylist(), strict=True):
        busy[str(w)] = busy.get(str(w), 0.0) + float(e or 0.0)
    return {
        "worker_busy_share": sorted(v / summary.wall_s for v in busy.values()),
        "workers": workers,
        "runs": summary.computed,
        "failed": failed,
        "chunk": summary.chunk,
        "cluster_start_s": start_s,
        "sweep_wall_s": summary.wall_s,
        "runs_per_s": summary.computed / summary.wall_s,
        "worker_cpu_s": cpu1 - cpu0,
        "worker_cpu_s_per_run": (cpu1 - cpu0) / summary.computed,
        "driver_cpu_s_per_run": (drv1 - drv0) / summary.computed,
        "load_avg_end": os.getloadavg(),
        "memory": memory,
    }


def _mem_growth(memory: list[dict[str, Any]]) -> dict[str, float]:
    """Worker RSS from the first sample after 10 % of the runs to the last, and the slope of a
    straight line through the samples (MB per 1,000 runs)."""
    import numpy as np

    if len(memory) < 3:
        return {}
    total = memory[-1]["runs_done"]
    after = [m for m in memory if m["runs_done"] >= 0.1 * total] or memory
    x = np.array([m["runs_done"] for m in after], dtype=float)
    y = np.array([max(m["worker_rss_mb"]) for m in after])
    slope = float(np.polyfit(x, y, 1)[0] * 1000) if len(after) >= 2 and np.ptp(x) > 0 else float("nan")
    return {
        "worker_rss_mb_at_10pct": float(y[0]),
        "worker_rss_mb_end": float(y[-1]),
        "worker_rss_mb_max": float(max(max(m["worker_rss_mb"]) for m in memory)),
        "growth_mb": float(y[-1] - y[0]),
        "slope_mb_per_1000_runs": slope,
        "samples": len(memory),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("out/bench"))
    ap.add_argument("--runs", type=int, default=1000, help="runs of the 1-vs-2-worker sweep")
    ap.add_argument("--bare", type=int, default=100, help="runs of the bare-kernel baseline")
    ap.add_argument("--repeat", type=int, default=1, help="repeats of the 1-vs-2-worker comparison")
    ap.add_argument("--map-side", type=int, default=50, help="f_e and delay values of the map (x4 runs)")
    ap.add_argument("--no-map", action="store_true", help="leave out the 10^4-run map")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    res: dict[str, Any] = {"cores": os.cpu_count(), "load_avg_start": os.getloadavg()}
    n_fe = 25
    n_delay = max(1, round(args.runs / 4 / n_fe))
    points = expand(_spec(n_fe, n_delay))
    res["sweep_runs"] = len(points)
    print(
        f"load average {res['load_avg_start']}; {len(points)}-run sweep ({n_fe} f_e x {n_delay} delays x 4)"
    )

    tmp = Path(tempfile.mkdtemp(prefix="bench_sweep_"))
    try:
        reps: list[dict[str, Any]] = []
        for rep in range(args.repeat):
            r: dict[str, Any] = {"load_avg_start": os.getloadavg()}
            r["bare"] = bare_kernel(points, args.bare)
            b = r["bare"]
            print(
                f"[{rep + 1}] bare kernel: {b['runs_per_s_wall']:.1f} runs/s wall, "
                f"{b['runs_per_s_cpu']:.1f} per CPU s ({b['cpu_s_per_run'] * 1e3:.1f} ms CPU/run, "
                f"{b['runs']} runs)"
            )
            r["plain_2"] = plain_processes(points, 2, args.bare)
            print(
                f"[{rep + 1}] bare kernel in 2 plain processes (no Dask): "
                f"{r['plain_2']['runs_per_s']:.1f} runs/s = "
                f"{r['plain_2']['runs_per_s'] / b['runs_per_s_wall']:.2f}x one (what the machine gives now)"
            )
            for w in (1, 2):
                d = dask_sweep(points, w, tmp / f"r{rep}w{w}")
                r[f"dask_{w}"] = d
                print(
                    f"[{rep + 1}] dask, {w} worker{'s' if w > 1 else ' '}: {d['runs_per_s']:.1f} runs/s "
                    f"({d['runs']} runs in {d['sweep_wall_s']:.1f} s, chunks of {d['chunk']}, cluster up "
                    f"{d['cluster_start_s']:.1f} s), {d['worker_cpu_s_per_run'] * 1e3:.1f} ms worker CPU/run "
                    f"+ {d['driver_cpu_s_per_run'] * 1e3:.1f} ms driver,"
                    f" busy {', '.join(f'{b:.3f}' for b in d['worker_busy_share'])},"
                    f" load {d['load_avg_end'][0]:.2f}"
                )
            r["speedup_2_vs_1"] = r["dask_2"]["runs_per_s"] / r["dask_1"]["runs_per_s"]
            r["vs_bare_times_workers"] = r["dask_2"]["runs_per_s"] / (2 * b["runs_per_s_wall"])
            r["cpu_efficiency"] = b["cpu_s_per_run"] / r["dask_2"]["worker_cpu_s_per_run"]
            r["vs_plain_2"] = r["dask_2"]["runs_per_s"] / r["plain_2"]["runs_per_s"]
            print(
                f"[{rep + 1}] 2 workers / 1 worker: {r['speedup_2_vs_1']:.2f}x (target 1.8); 2 workers / "
                f"(2 x bare kernel): {r['vs_bare_times_workers']:.2f} (target 0.8); bare CPU per run / "
                f"worker CPU per run: {r['cpu_efficiency']:.2f}; 2 workers / 2 plain processes: "
                f"{r['vs_plain_2']:.2f}"
            )
            reps.append(r)
        res["repeats"] = reps
        res["speedup_2_vs_1"] = {
            "best": max(r["speedup_2_vs_1"] for r in reps),
            "median": statistics.median(r["speedup_2_vs_1"] for r in reps),
        }
        res["vs_bare_times_workers"] = {
            "best": max(r["vs_bare_times_workers"] for r in reps),
            "median": statistics.median(r["vs_bare_times_workers"] for r in reps),
        }

        if not args.no_map:
            spec = _spec(args.map_side, args.map_side)
            pts = expand(spec)
            folder = args.out / "bench_sweep_map"
            shutil.rmtree(folder, ignore_errors=True)
            t0 = time.perf_counter()
            m = dask_sweep(pts, 2, folder / "results", sample_s=5.0)
            m["end_to_end_s"] = time.perf_counter() - t0
            m["memory_growth"] = _mem_growth(m["memory"])
            run_sweep(spec, folder, serial=True, progress=False, points=pts)  # all there: runs nothing
            write_report(folder, spec, pts, title="Robustness map: 10^4 runs of the paper's scenario")
            res["map"] = m
            g = m["memory_growth"]
            print(
                f"map: {m['runs']} runs of 1,500 tau in {m['sweep_wall_s']:.0f} s ({m['end_to_end_s']:.0f} s "
                f"with the cluster's start; target 600 s), {m['runs_per_s']:.1f} runs/s, "
                f"{m['failed']} failed; "
                f"worker RSS {g.get('worker_rss_mb_at_10pct', float('nan')):.1f} MB at 10 % -> "
                f"{g.get('worker_rss_mb_end', float('nan')):.1f} MB at the end "
                f"(slope {g.get('slope_mb_per_1000_runs', float('nan')):+.2f} MB per 1,000 runs); "
                f"report {folder / 'sweep.md'}"
            )
            res["map_target_met"] = m["sweep_wall_s"] <= 600.0
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    res["targets"] = {"speedup_2_vs_1": 1.8, "vs_bare_times_workers": 0.8, "map_s": 600}
    res["load_avg_end"] = os.getloadavg()
    (args.out / "bench_sweep.json").write_text(json.dumps(res, indent=2, sort_keys=True) + "\n")
    print(f"load average at the end {res['load_avg_end']}; wrote {args.out / 'bench_sweep.json'}")


if __name__ == "__main__":
    main()
