"""Real-time flood benchmark: the SIL rig in real time (plant runner sil/runner.py + gear_fw), clean
and under full-rate floods on each of our IDs and on random IDs, beside cyclictest, in ONE guest.

One boot of user-mode Linux (or natively where the host kernel has CAN), one vcan0. Per repetition
and scenario: start the flood (`cangen vcan0 -g 0 -L 8 -D r -I <id>`, can-utils; none for the
clean run), then a real-time SMC run of the rig under it (as `gear-sil run --controller smc --mode
realtime --engage 10 --duration D` runs it) with cyclictest at the control period beside it (same
guest, same time, same flood), then stop the flood. The scenarios rotate between repetitions, so
load bursts on the host (the guest shares 2 CPUs with other work) do not fall on one scenario
only. With --baseline, the clean scenario also runs with another gear_fw binary (e.g. the one
before the frame-triggered tick), in the same rounds.

Reported per scenario (each figure per repetition, with the median): the firmware's wake-up p99
(every tick: actual minus requested wake; requested = the state frame's arrival for a frame tick,
the deadline for a deadline tick) and its missed periods (deadline misses + overruns), the stale
share while the plant sends (the firmware's "stream" counts; for a baseline binary from the frame
log), the state-to-torque latency p50 (firmware: kernel RX of the state frame to torque written;
plant: state sent to torque received), the plant runner's wake-up p99 and missed periods (wake-ups
later than one period), cyclictest's p99 under the same flood, the p99 ratios against cyclictest,
and the flood's frame rate on the bus.

    python tests/bench/bench_flood.py --out DIR [--duration S] [--reps N]
                                      [--scenarios clean,0x010,...,random] [--baseline PATH] [--build DIR]

Prints a table and writes DIR/bench_flood.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_bus import _hist_summary, cyclictest  # noqa: E402 - the one cyclictest runner of the benchmarks

PERIOD_US = 10_000
OUR_IDS = (0x010, 0x020, 0x030, 0x040)
SCENARIOS = ("clean", *(f"0x{i:03X}" for i in OUR_IDS), "random")
HIST_KEYS = ("wake_latency_us", "timer_wake_latency_us", "step_time_us", "rx_to_tx_us")
CT_EXTRA_S = 10.0  # cyclictest runs this much longer than the SIL run it sits beside (its start-up)


# ------------------------------------------------------------------------------- inside the guest


def _bus_frames() -> int:
    return int(Path("/sys/class/net/vcan0/statistics/tx_packets").read_text())


def _start_flood(scenario: str) -> subprocess.Popen[bytes] | None:
    if scenario == "clean":
        return None
    ident = "r" if scenario == "random" else f"{int(scenario, 16):03X}"
    return subprocess.Popen(
        ["cangen", "vcan0", "-g", "0", "-L", "8", "-D", "r", "-I", ident],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )


def _stop(proc: subprocess.Popen[bytes] | None, wait_s: float = 10.0) -> None:
    """SIGINT, then SIGKILL after wait_s."""
    if proc is None:
        return
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(wait_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def _stale_from_log(frames_log: Path) -> dict[str, int]:
    """Ticks and stale ticks from the first to the last fresh torque frame in a candump log (each
    firmware tick sends one torque frame; StaleInput is bit 36). For clean runs only: a flood on
    the torque ID would add forged frames."""
    flags: list[bool] = []
    with frames_log.open() as f:
        for line in f:
            parts = line.split()
            if len(parts) < 4 or parts[3] != "R" or not parts[2].startswith("010#"):
                continue
            data = bytes.fromhex(parts[2][4:])
            if len(data) == 8:
                flags.append(bool(data[4] & 0x10))
    fresh = [i for i, stale in enumerate(flags) if not stale]
    if not fresh:
        return {"ticks": 0, "stale_ticks": 0}
    window = flags[fresh[0] : fresh[-1] + 1]
    return {"ticks": len(window), "stale_ticks": sum(window)}


def _sil_run(binary: Path, out: Path, duration: float) -> dict[str, Any]:
    """One real-time SMC run of the rig with the plant runner as it is (sil/runner.py)."""
    from sil.bus import RunError
    from sil.bus.firmware import Firmware
    from sil.bus.runner import RunConfig, Runner

    class _Runner(Runner):
        """The runner as it is, except that a GearStatus frame it cannot decode (a forged one with
        a page outside 0..5: cantools raises DecodeError, which Runner._status does not catch)
        does not lose the run's figures after the run ended."""

        def _status(self) -> dict[str, Any]:
            try:
                return super()._status()
            except Exception as exc:  # noqa: BLE001 - reported in the figures
                return {"error": f"status frames not decoded: {type(exc).__name__}: {exc}"}

    out.mkdir(parents=True, exist_ok=True)
    stats = out / "firmware_stats.json"
    fw_args = ["--iface", "vcan0", "--mode", "realtime", "--stats", str(stats), "--quiet"]
    fw = Firmware(binary, fw_args, stats_path=stats, log_path=out / "firmware.log")
    cfg = RunConfig(controller="smc", mode="realtime", engage=10.0, duration=duration, progress=False)
    error = None
    try:
        _Runner(cfg, out, fw, uml=True).run()
    except RunError as exc:
        error = str(exc)
    except KeyboardInterrupt:
        error = "stopped by the benchmark (the run overran)"
    run = json.loads((out / "run.json").read_text()) if (out / "run.json").exists() else {}
    fws = json.loads(stats.read_text()) if stats.exists() else {}
    for k in HIST_KEYS:
        if k in fws:
            fws[k].pop("hist", None)
    return {"error": error, "run": run, "fw": fws}


def _sil_run_bounded(
    binary: Path, out: Path, duration: float, flood: subprocess.Popen[bytes] | None
) -> tuple[dict[str, Any], bool]:
    """_sil_run in a child process, bounded in time: a runner that cannot keep up with a flood
    (its drain of our IDs never ends) is stopped: the flood first (its drains end), then SIGINT
    (the runner ends the run, stops the firmware, which writes its statistics, and writes run.json).
    Returns the result and whether the run overran."""
    res_file = out / "result.json"
    out.mkdir(parents=True, exist_ok=True)
    child = subprocess.Popen(
        [sys.executable, str(Path(__file__).resolve()), "--one-run", str(binary), str(out), str(duration)],
        stdin=subprocess.DEVNULL,
    )
    overran = False
    try:
        child.wait(duration + 60)
    except subprocess.TimeoutExpired:
        overran = True
        print(
            f"[bench_flood] the runner overran {duration + 60:g} s: flood stopped, SIGINT",
            file=sys.stderr,
        )
        _stop(flood)
        _stop(child, 120.0)
    if res_file.exists():
        return json.loads(res_file.read_text()), overran
    # the child was killed before it wrote its result: what the files say
    run = json.loads((out / "run.json").read_text()) if (out / "run.json").exists() else {}
    stats = out / "firmware_stats.json"
    fws = json.loads(stats.read_text()) if stats.exists() else {}
    for k in HIST_KEYS:
        if k in fws:
            fws[k].pop("hist", None)
    return {"error": f"runner exit {child.returncode}", "run": run, "fw": fws}, overran


def _summarise_run(res: dict[str, Any], frames_log: Path, clean: bool) -> dict[str, Any]:
    run, fw = res["run"], res["fw"]
    counts = run.get("counts", {})
    s: dict[str, Any] = {"error": res["error"]}
    if fw:
        stream = fw.get("stream") or (_stale_from_log(frames_log) if clean else None)
        s["fw"] = {
            "ticks": fw["ticks"],
            "stale_ticks": fw.get("stale_ticks"),
            "stream": stream,
            "stream_stale_share": (stream["stale_ticks"] / stream["ticks"])
            if stream and stream["ticks"]
            else None,
            "frame_ticks": fw.get("frame_ticks"),
            "deadline_ticks": fw.get("deadline_ticks"),
            "deadline_misses": fw["deadline_misses"],
            "overruns": fw["overruns"],
            # the periods without a tick the design would have run (gear_fw); a binary before that
            # count: its overruns (deadlines passed without a tick)
            "missed_periods": fw.get("missed_periods", fw["overruns"]),
            "wake_us": {k: fw["wake_latency_us"][k] for k in ("count", "p50", "p99", "max")},
            "timer_wake_us": (
                {k: fw["timer_wake_latency_us"][k] for k in ("count", "p50", "p99", "max")}
                if "timer_wake_latency_us" in fw
                else None
            ),
            "rx_to_tx_us": {k: fw["rx_to_tx_us"][k] for k in ("count", "p50", "p99", "max")},
            "state_rejected": fw.get("state_rejected"),
            "kernel_drops": fw.get("kernel_drops"),
            "rx_budget_spent": fw.get("rx_budget_spent"),
            # the commands that got through (the plant runner sends one per sample when due); per
            # receive socket (gear_fw with a socket per ID): frames read, its kernel drops
            "command_rx": fw.get("command_rx"),
            "command_rejects": fw.get("command_rejects"),
            "command_accepted": (fw.get("app") or {}).get("command_accepted"),
            "rx_ids": fw.get("rx_ids"),
            "trigger": fw.get("trigger", "phase lock (before the frame-triggered tick)"),
        }
        if clean and "stream" in fw:
            s["fw"]["stream_from_log"] = _stale_from_log(frames_log)  # a cross-check of the firmware's count
    if run:
        s["plant"] = {
            "samples": run.get("samples"),
            "wake_us": run.get("wake_us"),
            "missed_periods": counts.get("deadline_misses"),
            "latency_us": run.get("latency_us"),
            "torque_frames": counts.get("torque_frames"),
            "torque_rejected": sum(
                v
                for k, v in (run.get("driver") or {}).items()
                if k in ("length", "crc", "repeat", "jump", "range", "answer")
            ),
            "torque_answered": counts.get("torque_answered"),
        }
    return s


#: The actuator side's rejection causes in run.json's "driver" summary (sil.contract.e2e.Cause).
REJECT_CAUSES = ("length", "crc", "repeat", "jump", "range", "answer")


def inner(args: argparse.Namespace) -> int:
    out = Path(args.out)
    build = Path(args.build)
    fw_new = build / "firmware/port/linux/gear_fw_float"
    binaries = {"new": fw_new} | ({"baseline": Path(args.baseline)} if args.baseline else {})
    # The runs' files in the guest's tmpfs: under a flood on our IDs the runner logs every frame it
    # sees (hundreds of MB in candump and BLF), which the host filesystem of user-mode Linux cannot
    # take at that rate; the figures are kept, the files removed after each run.
    shm = Path("/dev/shm")
    work = Path(tempfile.mkdtemp(prefix="bench_flood-", dir=shm if shm.is_dir() else out))
    scenarios = args.scenarios.split(",")
    ct_cycles = int((args.duration + CT_EXTRA_S) * 1e6 / PERIOD_US)
    rounds: list[dict[str, Any]] = []
    for rep in range(args.reps):
        order = scenarios[rep % len(scenarios) :] + scenarios[: rep % len(scenarios)]
        for scenario in order:
            flood = _start_flood(scenario)
            entry: dict[str, Any] = {"rep": rep, "scenario": scenario}
            try:
                time.sleep(0.5 if flood else 0.0)  # the flood at full rate before measuring
                for name, binary in binaries.items():
                    if name != "new" and scenario != "clean":
                        continue
                    print(
                        f"[bench_flood] rep {rep + 1}/{args.reps} {scenario}: SIL run, {name} gear_fw "
                        f"{args.duration:g} s, cyclictest beside it",
                        file=sys.stderr,
                        flush=True,
                    )
                    run_dir = work / f"rep{rep}-{scenario}-{name}"
                    if flood is None and scenario != "clean":
                        flood = _start_flood(scenario)  # stopped after a run that overran
                    ct: list[Any] = []
                    ct_thread = threading.Thread(
                        target=lambda out_=ct: out_.append(cyclictest(ct_cycles, PERIOD_US, work))
                    )
                    f0, t0 = _bus_frames(), time.monotonic()
                    ct_thread.start()
                    res, overran = _sil_run_bounded(binary, run_dir, args.duration, flood)
                    bus_rate = (_bus_frames() - f0) / (time.monotonic() - t0)
                    flood = None if overran else flood
                    ct_thread.join()
                    bins, over, mx, ct_cmd = ct[0]
                    late = sum(n for us, n in bins.items() if us >= PERIOD_US) + over
                    entry[name] = _summarise_run(res, run_dir / "frames.log", scenario == "clean")
                    entry[name] |= {
                        "runner_overran": overran,
                        "bus_frames_per_s": round(bus_rate),
                        "cyclictest": _hist_summary(bins, over, mx)
                        | {"command": ct_cmd, "missed_periods": late},
                    }
                    shutil.rmtree(run_dir, ignore_errors=True)  # flood logs are large; the figures are kept
            finally:
                _stop(flood)
            rounds.append(entry)
            (out / "bench_flood.inner.json").write_text(json.dumps(rounds, indent=1))
    shutil.rmtree(work, ignore_errors=True)
    return 0


# ------------------------------------------------------------------------------- outside


def _median(xs: list[float]) -> float | None:
    xs = [x for x in xs if x is not None]
    return statistics.median(xs) if xs else None


def _fig(rows: list[dict[str, Any]], *path: str) -> list[Any]:
    vals = []
    for r in rows:
        v: Any = r
        for p in path:
            v = v.get(p) if isinstance(v, dict) else None
        vals.append(v)
    return vals


def summarise(rounds: list[dict[str, Any]], scenarios: list[str]) -> dict[str, Any]:
    table: dict[str, Any] = {}
    for sc in scenarios:
        rows = [r for r in rounds if r["scenario"] == sc]
        for name in ("new", "baseline"):
            runs = [r for r in rows if name in r]
            if not runs:
                continue
            ct = _fig(runs, name, "cyclictest", "p99")
            fw_p99 = _fig(runs, name, "fw", "wake_us", "p99")
            pl_p99 = _fig(runs, name, "plant", "wake_us", "p99")
            key = sc if name == "new" else f"{sc} (baseline gear_fw)"
            table[key] = {
                "reps": len(runs),
                "bus_frames_per_s": _fig(runs, name, "bus_frames_per_s"),
                "cyclictest_p99_us": ct,
                "cyclictest_missed_periods": _fig(runs, name, "cyclictest", "missed_periods"),
                "fw_wake_p99_us": fw_p99,
                "fw_wake_p99_vs_cyclictest": [
                    a / b if a and b else None for a, b in zip(fw_p99, ct, strict=True)
                ],
                "fw_missed_periods": _fig(runs, name, "fw", "missed_periods"),
                "fw_stream_stale_share": _fig(runs, name, "fw", "stream_stale_share"),
                "fw_stale_ticks_all": _fig(runs, name, "fw", "stale_ticks"),
                "fw_ticks": _fig(runs, name, "fw", "ticks"),
                "fw_state_to_torque_p50_us": _fig(runs, name, "fw", "rx_to_tx_us", "p50"),
                "plant_state_to_torque_p50_us": _fig(runs, name, "plant", "latency_us", "p50"),
                "plant_wake_p99_us": pl_p99,
                "plant_wake_p99_vs_cyclictest": [
                    a / b if a and b else None for a, b in zip(pl_p99, ct, strict=True)
                ],
                "plant_missed_periods": _fig(runs, name, "plant", "missed_periods"),
                "plant_torque_rejected": _fig(runs, name, "plant", "torque_rejected"),
                "fw_state_rejected": _fig(runs, name, "fw", "state_rejected"),
                "fw_kernel_drops": _fig(runs, name, "fw", "kernel_drops"),
                "errors": [e for e in _fig(runs, name, "error") if e],
            }
            table[key]["median"] = {
                k: _median(v) for k, v in table[key].items() if isinstance(v, list) and k != "errors"
            }
    clean = table.get("clean", {}).get("median", {})
    for sc, t in table.items():
        if sc == "clean" or "baseline" in sc or not clean:
            continue
        m = t["median"]
        t["vs_clean"] = {
            "fw_missed_periods_flood_minus_clean": (
                None
                if m["fw_missed_periods"] is None
                else m["fw_missed_periods"] - clean["fw_missed_periods"]
            ),
            "plant_wake_p99_flood_over_clean": (
                m["plant_wake_p99_us"] / clean["plant_wake_p99_us"]
                if clean.get("plant_wake_p99_us") and m.get("plant_wake_p99_us") is not None
                else None
            ),
        }
    return table


def _fmt(v: Any, spec: str = ".0f") -> str:
    if v is None:
        return "-"
    return format(v, spec)


def outer(args: argparse.Namespace) -> int:
    from sil.bus import canenv

    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    build = Path(args.build).resolve()
    fw = build / "firmware/port/linux/gear_fw_float"
    for f in [fw] + ([Path(args.baseline)] if args.baseline else []):
        if not f.exists():
            print(f"bench_flood: {f} is not built (./gear build)", file=sys.stderr)
            return 2
    for tool in ("cangen", "cyclictest"):
        if shutil.which(tool) is None:
            print(f"bench_flood: {tool} is missing (Debian: can-utils, rt-tests)", file=sys.stderr)
            return 2
    inner_file = out / "bench_flood.inner.json"
    inner_file.unlink(missing_ok=True)
    argv = [
        sys.executable,
        str(Path(__file__).resolve()),
        "--inner",
        "--out",
        str(out),
        "--build",
        str(build),
        "--duration",
        str(args.duration),
        "--reps",
        str(args.reps),
        "--scenarios",
        args.scenarios,
    ]
    if args.baseline:
        argv += ["--baseline", str(Path(args.baseline).resolve())]
    n_sc = len(args.scenarios.split(","))
    per_run = args.duration + 60 + 120 + 30  # a bounded run and its stop
    timeout = args.reps * (n_sc + (1 if args.baseline else 0)) * per_run + 600
    t0 = time.monotonic()
    load_before = os.getloadavg()[0]
    run = canenv.run_with_vcan(
        argv,
        cwd=ROOT,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
        timeout_s=timeout,
        live_stderr=True,
        mem="4G",
    )
    if run.returncode != 0 or not inner_file.exists():
        print(
            f"bench_flood: the run in the CAN environment failed ({run.returncode})\n{run.stderr[-3000:]}",
            file=sys.stderr,
        )
        return 1
    rounds = json.loads(inner_file.read_text())
    raw = out / "bench_flood.rounds.json"
    inner_file.replace(raw)  # the raw figures stay, whatever happens below
    meta = {
        "environment": "user-mode Linux (vcan0 in the guest)" if run.used_uml else "native vcan0",
        "host_kernel": platform.release(),
        "host_load_avg_1min": [load_before, os.getloadavg()[0]],
        "wall_s": round(time.monotonic() - t0, 1),
    }
    return report(rounds, args, meta, out)


def report(rounds: list[dict[str, Any]], args: argparse.Namespace, meta: dict[str, Any], out: Path) -> int:
    """The table and the JSON from the rounds (also from a kept bench_flood.rounds.json: --summarise)."""
    scenarios = args.scenarios.split(",")
    res = {
        "benchmark": "bench_flood",
        **meta,
        "settings": {
            "duration_s": args.duration,
            "cyclictest": f"beside each SIL run, {CT_EXTRA_S:g} s longer",
            "reps": args.reps,
            "period_us": PERIOD_US,
            "controller": "smc",
            "engage_s": 10.0,
            "flood": "cangen vcan0 -g 0 -L 8 -D r -I <id>",
            "baseline": args.baseline,
        },
        "table": summarise(rounds, scenarios),
        "rounds": rounds,
    }
    (out / "bench_flood.json").write_text(json.dumps(res, indent=1) + "\n")
    print(f"bench_flood ({res['environment']}, {args.reps} rep(s) of {args.duration:g} s; medians):")
    head = (
        f"  {'scenario':28s} {'bus/s':>7s} {'ct p99':>7s} {'ct miss':>7s} {'fw p99':>7s} {'x ct':>5s} "
        f"{'fw miss':>7s} {'stale %':>8s} {'fw lat50':>8s} {'pl lat50':>8s} {'pl p99':>8s} {'x ct':>5s} "
        f"{'pl miss':>7s}"
    )
    print(head)
    for sc, t in res["table"].items():
        m = t["median"]
        share = m["fw_stream_stale_share"]
        print(
            f"  {sc:28s} {_fmt(m['bus_frames_per_s']):>7s} {_fmt(m['cyclictest_p99_us']):>7s} "
            f"{_fmt(m['cyclictest_missed_periods']):>7s} "
            f"{_fmt(m['fw_wake_p99_us']):>7s} {_fmt(m['fw_wake_p99_vs_cyclictest'], '.1f'):>5s} "
            f"{_fmt(m['fw_missed_periods']):>7s} {_fmt(None if share is None else 100 * share, '.3f'):>8s} "
            f"{_fmt(m['fw_state_to_torque_p50_us']):>8s} {_fmt(m['plant_state_to_torque_p50_us']):>8s} "
            f"{_fmt(m['plant_wake_p99_us']):>8s} {_fmt(m['plant_wake_p99_vs_cyclictest'], '.1f'):>5s} "
            f"{_fmt(m['plant_missed_periods']):>7s}"
        )
        if t["errors"]:
            print(f"    run errors: {t['errors']}")
    print("  per repetition: see 'table' and 'rounds' in the JSON")
    print(f"  JSON: {out / 'bench_flood.json'}")
    return 0


def main() -> int:
    p = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    p.add_argument("--out", default=str(ROOT / "out" / "bench"), help="folder of bench_flood.json")
    p.add_argument("--build", default=os.environ.get("GEAR_BUILD", str(ROOT / "build")), help="host build")
    p.add_argument("--duration", type=float, default=60.0, help="seconds of each real-time SIL run")
    p.add_argument("--reps", type=int, default=2, help="repetitions of every scenario")
    p.add_argument("--scenarios", default=",".join(SCENARIOS), help="comma-separated: clean, an ID, random")
    p.add_argument("--baseline", default=None, help="another gear_fw binary for the clean scenario")
    p.add_argument(
        "--summarise", metavar="ROUNDS_JSON", help="only the table and JSON from a kept rounds file"
    )
    p.add_argument("--inner", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--one-run", nargs=3, metavar=("BINARY", "OUT", "DURATION"), help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.one_run:
        binary, run_out, duration = args.one_run
        res = _sil_run(Path(binary), Path(run_out), float(duration))
        (Path(run_out) / "result.json").write_text(json.dumps(res))
        return 0
    for sc in args.scenarios.split(","):
        if sc not in ("clean", "random"):
            try:
                int(sc, 16)
            except ValueError:
                p.error(f"--scenarios: {sc!r} is not clean, random or a hex ID")
    if not (1.0 <= args.duration <= 3600 and 1 <= args.reps <= 20):
        p.error("--duration must be in [1, 3600] s, --reps in [1, 20]")
    if args.summarise:
        rounds = json.loads(Path(args.summarise).read_text())
        out = Path(args.out).resolve()
        out.mkdir(parents=True, exist_ok=True)
        return report(rounds, args, {"environment": "from " + args.summarise}, out)
    return inner(args) if args.inner else outer(args)


if __name__ == "__main__":
    sys.exit(main())
