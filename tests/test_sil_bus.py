"""The SIL over a real vcan bus: plant runner (sil/runner.py) against the firmware process.

All bus runs happen in ONE batch (one user-mode Linux boot where the host kernel has no CAN,
natively otherwise): this file is also the batch driver (``python tests/test_sil_bus.py OUT BUILD``).
The batch runs the paper's scenario shortened to 1000 tau (chaos for 500 tau, then the controller
for 500 tau: both windows of the paper's analysis, two thirds of the bus time) in lock-step for
GPC and SMC, float and fixed; a 20 s real-time run; a real-time run where the plant stops sending;
and the failure cases (silent firmware, interface down mid-run, no such interface). The analysis
(exponents, replay check) runs afterwards on the host.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import pytest

pytestmark = pytest.mark.slow  # one user-mode Linux batch of bus runs, minutes

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = [("gpc", "float"), ("smc", "float"), ("gpc", "fixed"), ("smc", "fixed")]
DURATION = 1000.0
ENGAGE = 500.0
RT_SECONDS = 20.0
TUNED = {"gpc_d": 2, "gpc_lambda": 0.2}
TUNED_DELAY = 0.0195  # tau: with the 0.0005 arrival offset the torque acts 2 samples late


# ---------------------------------------------------------------- the batch (runs where vcan is)


def _batch(out: Path, build: Path) -> None:
    sys.path.insert(0, str(ROOT))
    from sil.bus import RunError
    from sil.bus.firmware import Firmware, firmware_path
    from sil.bus.runner import RunConfig, Runner
    from sil.model.actuator import ActuatorParams

    uml = os.environ.get("GEAR_SIL_BUS_CHILD") == "1"
    results: dict[str, Any] = {}

    def fw(numeric: str, mode: str, d: Path, extra: list[str] | None = None) -> Firmware:
        d.mkdir(parents=True, exist_ok=True)
        args = ["--iface", "vcan0", "--mode", mode, "--stats", str(d / "firmware_stats.json"), "--quiet"]
        args += extra or []
        return Firmware(firmware_path(build, numeric), args, d / "firmware_stats.json", d / "firmware.log")

    def attempt(name: str, cfg: RunConfig, firmware: Firmware | None) -> None:
        d = out / name
        t0 = time.monotonic()
        try:
            Runner(cfg, d, firmware, uml=uml).run()
            results[name] = {"error": None}
        except RunError as exc:
            results[name] = {"error": str(exc)}
        results[name]["wall_s"] = time.monotonic() - t0
        (out / "batch.json").write_text(json.dumps(results, indent=1))

    for ctrl, numeric in SCENARIOS:
        name = f"{ctrl}_{numeric}"
        cfg = RunConfig(controller=ctrl, numeric=numeric, duration=DURATION, engage=ENGAGE, progress=False)
        attempt(name, cfg, fw(numeric, "lockstep", out / name))
    # Tuning over the bus: two samples of actuator delay, a GPC designed for them (d = 2, lambda 0.2).
    cfg = RunConfig(
        controller="gpc",
        duration=DURATION,
        engage=ENGAGE,
        actuator=ActuatorParams(delay=TUNED_DELAY),
        tuning=dict(TUNED),
        progress=False,
    )
    attempt("gpc_tuned", cfg, fw("float", "lockstep", out / "gpc_tuned", cfg.firmware_tuning_args()))
    cfg = RunConfig(controller="smc", duration=RT_SECONDS, engage=1.0, mode="realtime", progress=False)
    attempt("realtime", cfg, fw("float", "realtime", out / "realtime"))
    cfg = RunConfig(
        controller="smc", duration=4.0, engage=1.0, mode="realtime", stop_sending_at=3.0, progress=False
    )
    attempt("stop_sending", cfg, fw("float", "realtime", out / "stop_sending"))
    # The other side silent: no firmware at all.
    cfg = RunConfig(controller="smc", duration=1.0, engage=0.5, timeout_s=0.5, progress=False)
    attempt("silent", cfg, None)
    # No such interface.
    cfg = RunConfig(controller="smc", duration=1.0, iface="vcan7", progress=False)
    attempt("no_iface", cfg, None)
    # The interface goes down mid-run.
    cfg = RunConfig(controller="smc", duration=300.0, engage=1.0, timeout_s=1.0, progress=False)
    trace = out / "iface_down" / "trace.csv"

    def pull_plug() -> None:
        while not trace.exists() or trace.stat().st_size < 200_000:
            time.sleep(0.05)
        subprocess.run(["ip", "link", "set", "vcan0", "down"], check=True)

    t = threading.Thread(target=pull_plug, daemon=True)
    t.start()
    attempt("iface_down", cfg, fw("float", "lockstep", out / "iface_down"))
    t.join(timeout=5)
    subprocess.run(["ip", "link", "set", "vcan0", "up"], check=False)


# ---------------------------------------------------------------- fixtures (host)


@pytest.fixture(scope="module")
def batch(build_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    from sil.testing import in_guest

    for numeric in ("float", "fixed"):
        fw = build_dir / "firmware" / "port" / "linux" / f"gear_fw_{numeric}"
        if not fw.is_file():
            pytest.fail(f"firmware {fw} not built")
    reuse = os.environ.get("GEAR_SIL_REUSE_BATCH")  # development aid: analyse an earlier batch again
    if reuse:
        return Path(reuse)
    out = tmp_path_factory.mktemp("sil_bus")
    res = in_guest([str(Path(__file__).resolve()), str(out), str(build_dir)], timeout_s=1200)
    if res.returncode != 0 or not (out / "batch.json").exists():
        pytest.fail(
            f"the bus batch failed (status {res.returncode}):\n{res.stderr[-3000:]}\n{res.stdout[-2000:]}"
        )
    return out


def _analyse(args: tuple[str, str]) -> dict[str, Any]:
    run_dir, build = args
    os.environ["GEAR_BUILD"] = build
    from sil.analysis.metrics import analyse

    return analyse(Path(run_dir))


@pytest.fixture(scope="module")
def metrics(batch: Path, build_dir: Path) -> dict[str, dict[str, Any]]:
    names = [f"{c}_{n}" for c, n in SCENARIOS] + ["gpc_tuned"]
    with ProcessPoolExecutor(max_workers=2) as pool:
        done = list(pool.map(_analyse, [(str(batch / n), str(build_dir)) for n in names]))
    return dict(zip(names, done, strict=True))


def _results(batch: Path) -> dict[str, Any]:
    return json.loads((batch / "batch.json").read_text())


# ---------------------------------------------------------------- the scenario


@pytest.mark.parametrize(("ctrl", "numeric"), SCENARIOS)
def test_scenario_chaos_before_and_controlled_after(
    batch: Path, metrics: dict[str, dict[str, Any]], ctrl: str, numeric: str
) -> None:
    name = f"{ctrl}_{numeric}"
    assert _results(batch)[name]["error"] is None
    m = metrics[name]
    assert m["complete"] and m["samples"] == round(DURATION / 0.01)
    lyap = m["lyapunov"]
    # Before engagement the loop is open: the applied torque is exactly 0 and the trace replays exactly.
    assert lyap["before_max_abs_u"] == 0.0
    assert lyap["before_tangent_residual"] < 1e-12
    # The replay of the bus run reproduces every commanded torque to the count.
    assert lyap["replay_check"]["first_u_mismatch_sample"] == -1, lyap["replay_check"]
    # Chaos before (f_e = 30: about +0.05 per tau), a contracting loop after.
    assert lyap["before"] > 0.02, lyap
    assert abs(lyap["before_replay"] - lyap["before"]) < 0.01  # two estimators of the same thing
    assert lyap["after"] < -0.03, lyap
    # A small bounded orbit over the last window (the chaotic attractor spans |x| up to ~1.5).
    orbit = m["orbit"]
    assert orbit["r_max"] < 0.2 and orbit["x_half_pp"] < 0.15, orbit
    # Moderate effort once engaged: far from the +-4 limit, RMS of the order of the forcing (0.075).
    assert m["control"]["u_peak"] < 2.0 and m["control_last"]["u_rms"] < 0.15, (
        m["control"],
        m["control_last"],
    )
    # The firmware saw every frame: no rejection, no deadline miss.
    assert m["rejected_frames"] == 0
    assert m["torque_rejected"] == 0 and m["driver"]["state"] == "OK"


def test_controller_tuning_reaches_the_firmware(batch: Path, metrics: dict[str, dict[str, Any]]) -> None:
    """gear_fw --gpc-d 2 --gpc-lambda 0.2: the replay, built with the same tuning, reproduces every torque
    count of the bus run (with the default design it could not), and the delayed loop is controlled."""
    assert _results(batch)["gpc_tuned"]["error"] is None
    m = metrics["gpc_tuned"]
    assert m["config"]["tuning"] == TUNED
    fw_log = (batch / "gpc_tuned" / "firmware.log").read_text()
    assert "refused" not in fw_log, fw_log
    lyap = m["lyapunov"]
    assert lyap["replay_check"]["first_u_mismatch_sample"] == -1, lyap["replay_check"]
    assert lyap["after"] < -0.03, lyap
    assert m["orbit"]["r_max"] < 0.2, m["orbit"]


@pytest.mark.parametrize("name", ["gpc_float", "smc_fixed"])
def test_frame_log_decodes_into_the_trace(batch: Path, name: str) -> None:
    import can
    import cantools
    import numpy as np

    from sil.analysis.trace import read_trace

    db = cantools.database.load_file(str(ROOT / "can_dbc" / "gear.dbc"))
    tr = read_trace(batch / name / "trace.csv")
    torque: list[float] = []
    states: list[tuple[float, float, int]] = []
    n_log = 0
    for msg in can.LogReader(str(batch / name / "frames.log")):
        n_log += 1
        if msg.arbitration_id == 0x010 and msg.is_rx:
            sig = db.decode_message(0x010, msg.data)
            if sig["StaleInput"] == 0:  # the answers; stale ticks (before the run starts) are not
                torque.append(sig["Torque"])
        elif msg.arbitration_id == 0x020 and not msg.is_rx:
            sig = db.decode_message(0x020, msg.data)
            states.append((sig["X"], sig["Y"], sig["SampleCounter"]))
    assert len(torque) == len(tr)
    np.testing.assert_allclose(np.array(torque), tr.u_cmd, rtol=0, atol=1e-12)
    assert len(states) == len(tr)
    xs = np.array([s[0] for s in states])
    # The state frames carry the trace's state rounded to the 1e-5 count.
    assert np.max(np.abs(xs - tr.x)) <= 0.5e-5 + 1e-12
    assert [s[2] for s in states[:5000]] == [k % 4096 for k in range(5000)]
    n_blf = sum(1 for _ in can.BLFReader(str(batch / name / "frames.blf")))
    assert n_blf == n_log


def test_lockstep_firmware_stats(batch: Path) -> None:
    stats = json.loads((batch / "smc_float" / "firmware_stats.json").read_text())
    assert stats["mode"] == "lockstep" and stats["state_rx"] == round(DURATION / 0.01)
    assert stats["rejected_rx"] == 0 and stats["tx_errors"] == 0


# ---------------------------------------------------------------- real time


def test_realtime_latencies_and_no_deadline_miss(batch: Path) -> None:
    assert _results(batch)["realtime"]["error"] is None
    run = json.loads((batch / "realtime" / "run.json").read_text())
    n = round(RT_SECONDS / 0.01)
    assert run["samples"] == n
    fw = run["firmware"]
    # Percentiles reported by both sides.
    for key in ("p50", "p99", "max"):
        assert math.isfinite(run["latency_us"][key]) and run["latency_us"][key] > 0
        assert fw["wake_latency_us"][key] > 0
        assert math.isfinite(run["wake_us"][key])
    # Every state frame after the first second is answered by number (while OFF, before 1 tau,
    # gear_app does not number its torque frames).
    assert run["latency_us"]["n"] > 0.5 * n
    # Deadline misses against a generous bound: no wake-up of either side later than 25 periods
    # (250 ms: a hung loop, not jitter; GEAR_SIL_RT_BOUND_US sets it). The guest is one host
    # process: when other jobs load the host, user-mode Linux wakes tens of ms late (measured
    # under load: p99 30 ms, max 91 ms), so the firmware's strict count (a step ending after its
    # next release) is a benchmark figure (tests/bench/bench_sil.py), not asserted here.
    bound = float(os.environ.get("GEAR_SIL_RT_BOUND_US", "250000"))
    assert fw["wake_latency_us"]["max"] < bound, fw["wake_latency_us"]["max"]
    assert run["wake_us"]["max"] < bound, run["wake_us"]["max"]
    assert fw["tx_errors"] == 0 and fw["rejected_rx"] == 0
    # The torque answered a state frame within one period (phase-locked firmware).
    assert run["latency_us"]["p50"] < 10_000


def test_torque_goes_to_safe_value_when_the_plant_stops(batch: Path) -> None:
    import can
    import cantools

    assert _results(batch)["stop_sending"]["error"] is None
    run = json.loads((batch / "stop_sending" / "run.json").read_text())
    safe_us = run["counts"]["safe_after_stop_us"]
    # gear_app: 3 stale ticks (30 ms) hold the torque, then LOST and 0 at the next tick; the
    # bound adds the same load allowance as the real-time test.
    bound = float(os.environ.get("GEAR_SIL_RT_BOUND_US", "250000"))
    assert 0 < safe_us <= 30_000 + bound, safe_us
    db = cantools.database.load_file(str(ROOT / "can_dbc" / "gear.dbc"))
    last_state_ts = 0.0
    torques: list[tuple[float, float, int]] = []
    for msg in can.LogReader(str(batch / "stop_sending" / "frames.log")):
        if msg.arbitration_id == 0x020 and not msg.is_rx:
            last_state_ts = msg.timestamp
        elif msg.arbitration_id == 0x010 and msg.is_rx:
            sig = db.decode_message(0x010, msg.data)
            torques.append((msg.timestamp, sig["Torque"], sig["StaleInput"]))
    before = [u for ts, u, _ in torques if ts < last_state_ts]
    after = [(ts - last_state_ts, u, st) for ts, u, st in torques if ts > last_state_ts]
    assert any(u != 0 for u in before[-50:])  # the controller was acting
    assert after and all(st == 1 for _, _, st in after[1:])
    zero_at = next(t for t, u, _ in after if u == 0)
    assert zero_at <= 0.03 + bound * 1e-6
    assert all(u == 0 for t, u, _ in after if t >= zero_at)


# ---------------------------------------------------------------- bad input


def _readable_logs(d: Path) -> int:
    import can

    from sil.analysis.trace import read_trace

    n_log = sum(1 for _ in can.LogReader(str(d / "frames.log")))
    n_blf = sum(1 for _ in can.BLFReader(str(d / "frames.blf")))
    assert n_log == n_blf
    json.loads((d / "run.json").read_text())
    read_trace(d / "trace.csv")
    return n_log


def test_silent_firmware_ends_with_a_clear_error(batch: Path) -> None:
    err = _results(batch)["silent"]["error"]
    assert err and "no answer to the tick of sample 0" in err and "silent" in err
    _readable_logs(batch / "silent")


def test_missing_interface_ends_with_a_clear_error(batch: Path) -> None:
    err = _results(batch)["no_iface"]["error"]
    assert err and "cannot open CAN interface vcan7" in err


def test_interface_down_mid_run_keeps_the_logs(batch: Path) -> None:
    err = _results(batch)["iface_down"]["error"]
    assert err and ("went down" in err or "Network is down" in err or "failed" in err), err
    d = batch / "iface_down"
    n = _readable_logs(d)
    from sil.analysis.trace import read_trace

    rows = len(read_trace(d / "trace.csv"))
    assert rows > 2000 and n >= 2 * rows  # every sample's state and torque frame were logged
    run = json.loads((d / "run.json").read_text())
    assert run["error"] == err and run["samples"] == rows


if __name__ == "__main__":
    _batch(Path(sys.argv[1]), Path(sys.argv[2]))
