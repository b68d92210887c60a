"""The Linux SocketCAN port (gear_fw_float, gear_fw_fixed) on a real vcan bus.

All checks that need the bus run in ONE boot of the CAN environment (user-mode Linux here, where
the kernel has no CAN): the driver module tests/linux_port_driver.py starts gear_fw in each
situation, plays the plant with python-can (waiting on frames with timeouts, not sleeping), writes
what it saw to a JSON file on the host, and the tests below assert on it.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import linux_port_driver as drv
import pytest

from sil.bus import canenv
from sil.core import TUNING_FIELDS

pytestmark = pytest.mark.slow  # a user-mode Linux boot


@pytest.fixture(scope="module")
def port(build_dir: Path, tmp_path_factory: pytest.TempPathFactory, root: Path) -> dict:
    for numeric in ("float", "fixed"):
        binary = build_dir / "firmware/port/linux" / f"gear_fw_{numeric}"
        assert binary.exists(), f"{binary} is not built (./gear build)"
    out = tmp_path_factory.mktemp("linux_port")
    env = dict(os.environ, PYTHONPATH=str(root))
    run = canenv.run_with_vcan(
        [sys.executable, drv.__file__, str(build_dir), str(out)],
        cwd=root,
        env=env,
        iface=["vcan0", "vcan1"],
        timeout_s=150,
    )
    assert run.returncode == 0, f"driver failed:\n{run.stderr[-3000:]}"
    return json.loads((out / "results.json").read_text())


@pytest.mark.parametrize("numeric", sorted(drv.LOCKSTEP_RUNS))
def test_lockstep_answers_every_state_frame(port: dict, numeric: str) -> None:
    n, controller = drv.LOCKSTEP_RUNS[numeric]
    r = port[f"lockstep_{numeric}"]
    assert r["ready"]
    answers = r["answers"]
    assert len(answers) == n and None not in answers, f"unanswered state frames: {answers.count(None)}"
    assert r["decode_errors"] == 0  # every torque frame passes the DBC, CRC and range checks
    # once both channels are OK (5 state frames, 2 commands) the chosen controller answers each sample
    engaged = [a for a in answers if a[2] == controller]
    assert len(engaged) >= n - 25
    tail = answers[-50:]
    assert [a[0] for a in tail] == [i % 4096 for i in range(n - 49, n + 1)]  # AnsweredSample echoes
    assert all(abs(a[1]) <= 4.0 for a in answers)


@pytest.mark.parametrize("numeric", ["float", "fixed"])
def test_lockstep_sigterm_exits_cleanly_with_stats(port: dict, numeric: str) -> None:
    r = port[f"lockstep_{numeric}"]
    assert r["rc"] == 0, r["stderr"]
    st = r["stats"]
    assert st["build"] == numeric and st["mode"] == "lockstep"
    assert st["exit_reason"] == "SIGTERM"
    assert st["state_rx"] >= r["n"] + 1
    assert st["torque_tx"] == st["ticks"] >= r["n"]
    assert st["rx_to_tx_us"]["count"] >= r["n"]
    assert 0 < st["rx_to_tx_us"]["p50"] <= st["rx_to_tx_us"]["max"]
    assert st["app"]["state_supervision"] == 0  # OK at the end


def test_realtime_cycles_and_timing_accounting(port: dict) -> None:
    r = port["realtime_cycles"]
    assert r["rc"] == 0, r["stderr"]
    st = r["stats"]
    assert st["exit_reason"] == "cycles done" and st["ticks"] == 50
    assert st["trigger"] == "frame+deadline"
    # no plant: every tick is a deadline tick, each one stale, at the safe torque
    assert st["deadline_ticks"] == 50 and st["frame_ticks"] == 0
    assert st["wake_latency_us"]["count"] == st["timer_wake_latency_us"]["count"] == 50
    assert st["step_time_us"]["count"] == 50
    assert st["stale_ticks"] == 50 and st["app"]["u_raw"] == 0
    assert st["stream"] == {"ticks": 0, "stale_ticks": 0, "trailing_stale": 0}  # no fresh tick at all
    assert st["torque_tx"] == 50 and st["status_tx"] == 5  # status at 10 Hz
    assert st["sched"]["policy"] in ("SCHED_FIFO", "SCHED_OTHER")
    # wall time is at least the 49 periods between the first and the last tick
    assert st["wall_s"] >= 0.49


def test_realtime_sigint_flushes_stats(port: dict) -> None:
    r = port["realtime_sigint"]
    assert r["rc"] == 0, r["stderr"]
    assert r["stats"]["exit_reason"] == "SIGINT"
    assert r["stats"]["build"] == "fixed"
    assert r["seen_before_signal"] == 30  # the driver waited for 30 torque frames, then signalled
    assert r["stats"]["ticks"] >= 30 and r["stats"]["torque_tx"] == r["stats"]["ticks"]


def test_realtime_ticks_on_the_accepted_state_frame(port: dict) -> None:
    """The real-time tick runs on an accepted state frame's arrival and answers it: every accepted
    state frame is used by exactly one tick, or replaced by a newer one (a state overrun), or
    still pending at the end; each fresh torque frame answers a different sample."""
    r = port["realtime_plant"]
    assert r["rc"] == 0 and r["ready"], r["stderr"]
    st = r["stats"]
    assert st["frame_ticks"] + st["deadline_ticks"] == st["ticks"] == st["torque_tx"]
    fresh_ticks = st["ticks"] - st["stale_ticks"]
    assert fresh_ticks == r["fresh_torque"]  # the firmware's count is the bus's
    assert st["state_rejected"] == 0 and st["state_rx"] == drv.RT_PLANT_SAMPLES
    accepted = st["app"]["state_accepted"]
    assert accepted == drv.RT_PLANT_SAMPLES
    assert accepted - fresh_ticks - st["app"]["state_overruns"] in (0, 1)
    assert len(set(r["answered"])) == len(r["answered"])  # no sample answered twice
    # a hung or phase-blind loop would answer few (load-independent floor: half the samples)
    assert st["frame_ticks"] > drv.RT_PLANT_SAMPLES // 2
    assert st["rx_to_tx_us"]["count"] == fresh_ticks
    assert st["wake_latency_us"]["count"] == st["ticks"]
    # the stream (first to last fresh tick) holds every fresh tick; before and after it the plant was silent
    stream = st["stream"]
    assert stream["ticks"] - stream["stale_ticks"] == fresh_ticks
    assert stream["ticks"] + stream["trailing_stale"] <= st["ticks"] and stream["trailing_stale"] > 0


def test_rejected_state_frames_never_tick_and_foreign_frames_never_arrive(port: dict) -> None:
    r = port["rejected"]
    assert r["rc"] == 0 and r["bring_up_sends"] > 0, r["stderr"]
    st = r["stats"]
    # every torque frame answered the good frame just sent, none the rejected ones
    assert r["in_order"] == drv.REJECT_VALID
    assert r["last_answered"] == drv.REJECT_VALID + drv.REJECT_TAIL
    # the hello, then one tick per SilTick: every accepted state frame answered, nothing else ticked
    assert st["ticks"] == r["torque_frames"] == st["app"]["state_accepted"] + 1
    assert st["app"]["state_accepted"] == drv.REJECT_VALID + drv.REJECT_TAIL + 1
    assert st["stale_ticks"] == 1  # the hello: a rejected frame is not fresh, and it never ticked
    forged = drv.REJECT_VALID * drv.REJECT_FORGED_PER_VALID
    assert st["state_rejected"] == forged
    assert st["rejected_rx"] == st["state_rejected"]
    assert st["tick_rejected"] == 4 * drv.REJECT_VALID  # the forged ticks: none stepped
    # the kernel filter: foreign IDs, our ID as an extended or a remote frame never reach us
    assert st["other_rx"] == 0 and st["app"]["unknown_id_frames"] == 0
    assert st["state_rx"] == st["state_rejected"] + st["app"]["state_accepted"]
    # controller error frames, counted by kind
    e = st["bus_errors"]
    assert e["frames"] == r["error_frames_sent"] == sum(drv.ERROR_FRAMES.values())
    want = tuple(drv.ERROR_FRAMES[k] for k in ("warning", "passive", "bus_off", "protocol"))
    assert (e["error_warning"], e["error_passive"], e["bus_off"], e["protocol"]) == want
    assert e["last_error_code"] == 1  # CAN_ERR_PROT_STUFF: the bxCAN code of a stuff error
    # ... and in the status frame, page 5 (GearStatus in the DBC), next to the host clock
    p5 = r["status_pages"]["5"]
    assert (p5["CanErrorWarning"], p5["CanErrorPassive"], p5["CanBusOff"], p5["CanLastErrorEvents"]) == want
    assert (p5["CanLastErrorCode"], p5["ClockSource"], p5["ClockFallback"]) == (
        1,
        0,
        0,
    )  # STUFF, HOST, no fallback


def test_flood_cannot_starve_the_step(port: dict) -> None:
    """cangen floods our state ID and random IDs at full rate: the run still completes its ticks,
    the frames read from each socket between two ticks never exceed --rx-budget, and the state
    socket's budget was spent (the flood did reach it)."""
    r = port["flood"]
    assert r["rc"] == 0, r["stderr"]
    st = r["stats"]
    assert st["exit_reason"] == "cycles done" and st["ticks"] == drv.FLOOD_CYCLES
    assert st["rx_budget"] == drv.FLOOD_BUDGET
    # the budget is per receive socket (one per ID): a random ID may hit 0x030 as well
    ids = st["rx_ids"]
    assert set(ids) == {"0x020", "0x030"}
    assert all(0 <= v["max_per_tick"] <= drv.FLOOD_BUDGET for v in ids.values())
    assert ids["0x020"]["max_per_tick"] == drv.FLOOD_BUDGET and ids["0x020"]["budget_spent"] > 0
    assert 0 < st["rx_max_per_tick"] <= drv.FLOOD_BUDGET * len(ids)
    assert st["rx_budget_spent"] > 0
    assert st["state_rejected"] > 0 and st["app"]["state_accepted"] <= st["state_rx"] - st["state_rejected"]
    assert st["app"]["unknown_id_frames"] == 0  # random IDs are stopped by the kernel filter


def test_a_flood_at_one_receive_id_does_not_crowd_out_the_other(port: dict) -> None:
    """A socket per receive ID: under a full-rate flood at GearCommand every state frame the driver
    sent is read and accepted, and in lock-step no sample is stale (the tick never overtakes its
    state frame); under one at GearPlantState every command is. In real time the flood overflowed
    its own socket's queue only (per-ID kernel drops). Counts, not timing: at most one frame of
    the other ID is queued at a time in lock-step (each tick is answered first), three in real
    time (three ticks between samples), against a queue of about FLOOD_RT_BUDGET."""
    n = drv.FLOOD_SAMPLES
    for mode in ("lockstep", "realtime"):
        r = port[f"flood_030_{mode}"]
        assert r["rc"] == 0, r["stderr"]
        assert r["ready"] and r["flooding"]
        st = r["stats"]
        m = 1 if mode == "lockstep" else 0  # the bring-up's state frame 0
        assert st["state_rx"] == n + m and st["state_rejected"] == 0, mode
        assert st["app"]["state_accepted"] == n + m, mode
        ids = st["rx_ids"]
        assert set(ids) == ({"0x020", "0x030", "0x7F0"} if mode == "lockstep" else {"0x020", "0x030"})
        assert ids["0x020"]["kernel_drops"] == 0 and ids["0x030"]["frames"] > n, mode
        assert st["kernel_drops"] == sum(v["kernel_drops"] for v in ids.values())
    assert port["flood_030_lockstep"]["answered"] == n
    assert port["flood_030_lockstep"]["stats"]["stream"]["stale_ticks"] == 0
    rt = port["flood_030_realtime"]["stats"]["rx_ids"]["0x030"]
    assert rt["kernel_drops"] > 0 and rt["budget_spent"] > 0  # the flood overflowed its own queue

    for mode in ("lockstep", "realtime"):
        r = port[f"flood_020_{mode}"]
        assert r["rc"] == 0, r["stderr"]
        assert r["ready"] and r["flooding"]
        st = r["stats"]
        # the flood's forged state frames cost no command
        assert st["command_rx"] == n and st["app"]["command_accepted"] == n, mode
        ids = st["rx_ids"]
        assert ids["0x030"]["kernel_drops"] == 0 and ids["0x020"]["frames"] > n, mode
    assert port["flood_020_lockstep"]["answered"] == n
    rt = port["flood_020_realtime"]["stats"]["rx_ids"]["0x020"]
    assert rt["kernel_drops"] > 0 and rt["budget_spent"] > 0


def test_interface_down_is_a_clear_error_with_stats(port: dict) -> None:
    r = port["iface_down"]
    assert r["rc"] == 4
    assert "vcan1" in r["stderr"] and "down" in r["stderr"]
    assert "down" in r["stats"]["exit_reason"]
    assert r["seen_before_down"] == 10
    assert r["stats"]["ticks"] >= 10  # what ran before the failure is recorded


def test_silent_plant_ends_lockstep(port: dict) -> None:
    r = port["silent"]
    assert r["rc"] == 5
    assert "no frame from the plant" in r["stderr"]
    st = r["stats"]
    # lock-step steps only on the plant's SilTick: a silent plant gets the hello tick and nothing more
    assert st["state_rx"] == 0 and st["ticks"] == st["stale_ticks"] == 1
    assert st["app"]["u_raw"] == 0


def test_missing_interface_and_bad_usage(port: dict) -> None:
    assert port["no_iface"]["rc"] == 3
    assert "no CAN interface nosuch0" in port["no_iface"]["stderr"]
    assert port["no_iface"]["stats"]["exit_reason"] == "cannot open the CAN interface"
    assert port["bad_mode"]["rc"] == 2
    assert "--mode sideways" in port["bad_mode"]["stderr"]


def test_missing_binary_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(canenv.CanEnvError, match="no such executable.*gear build"):
        canenv.run_with_vcan([str(tmp_path / "gear_fw_float"), "--iface", "vcan0"], timeout_s=10)


def _fw(build_dir: Path, numeric: str = "float") -> Path:
    return build_dir / "firmware" / "port" / "linux" / f"gear_fw_{numeric}"


def test_help_lists_every_option_with_range_and_default(build_dir: Path) -> None:
    out = subprocess.run([str(_fw(build_dir)), "--help"], capture_output=True, text=True, timeout=30)
    assert out.returncode == 0
    lines = {line.split()[0]: line for line in out.stdout.splitlines() if line.startswith("  --")}
    for name in (
        "--iface",
        "--mode",
        "--cycles",
        "--duration-s",
        "--stats",
        "--period-us",
        "--prio",
        "--no-rt",
        "--no-phase-lock",
        "--deadline-margin-us",
        "--rx-budget",
        "--stale-ms",
        "--idle-timeout-s",
        "--quiet",
        "--gpc-d",
        "--gpc-lambda",
        "--gpc-x-gain",
        "--gpc-constrained",
        "--gpc-u-max",
        "--gpc-du-max",
        "--gpc-qp-iter-max",
        "--smc-k",
        "--smc-phi",
        "--help",
    ):
        assert name in lines, name
    # every tuning value the rig may pass (RunConfig.firmware_tuning_args) is an option of gear_fw
    assert {"--" + k.replace("_", "-") for k in TUNING_FIELDS} <= set(lines)
    assert "range [100, 1e+06]; default 10000" in lines["--period-us"]
    assert "range [0.01, 10]; default 0.02" in lines["--smc-phi"]  # gear_smc_default_cfg's phi
    assert "range [0, 4]; default 0" in lines["--gpc-d"]  # GEAR_GPC_D_MAX


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--smc-phi", "-1"], "--smc-phi -1: not a number in [0.01, 10]"),
        (["--smc-phi", "nan"], "--smc-phi nan: not a number in [0.01, 10]"),
        (["--gpc-lambda", "0"], "--gpc-lambda 0: not a number in [1e-12, 1e+06]"),
        (["--gpc-d", "31"], "--gpc-d 31: not an integer in [0, 4]"),
        (["--gpc-constrained", "2"], "--gpc-constrained 2: not an integer in [0, 1]"),
        (["--gpc-u-max", "0"], "--gpc-u-max 0: not a number in [1e-06, 8]"),
        (["--gpc-du-max", "9"], "--gpc-du-max 9: not a number in [1e-06, 8]"),
        (["--gpc-qp-iter-max", "0"], "--gpc-qp-iter-max 0: not an integer in [1, 64]"),
        (["--period-us", "99"], "--period-us 99: not an integer in [100, 1e+06]"),
        (["--prio", "1.5"], "--prio 1.5: not an integer in [1, 99]"),
        (["--rx-budget", "0"], "--rx-budget 0: not an integer in [1, 4096]"),
        (["--period-us", "2000", "--deadline-margin-us", "2000"], "must be below --period-us (2000)"),
        (["--frobnicate"], "unknown option --frobnicate"),
        (["--stale-ms"], "--stale-ms needs a value"),
        (["--mode", "sideways"], "--mode sideways: allowed values are realtime and lockstep"),
        (["--phase-lead-us", "500"], "--phase-lead-us was removed"),
        (["extra"], "unexpected argument extra"),
    ],
)
def test_bad_options_name_the_option_and_range_and_exit_2(
    build_dir: Path, tmp_path: Path, args: list[str], message: str
) -> None:
    """getopt_long and one table of ranges: a bad option ends the process before the bus is opened
    (so this runs on any kernel), with exit 2 and a message naming the option and its range."""
    stats = tmp_path / "stats.json"
    proc = subprocess.run(
        [str(_fw(build_dir)), "--iface", "vcan0", "--no-rt", "--stats", str(stats), *args],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert proc.returncode == 2, proc.stderr
    assert message in proc.stderr
    assert not stats.exists()  # nothing started


UNCONSTRAINED_EDGES = ["--gpc-d", "4", "--gpc-lambda", "1e-12", "--gpc-x-gain", "10", "--smc-k", "10"]
CONSTRAINED_EDGES = [
    "--gpc-constrained",
    "1",
    "--gpc-u-max",
    "1e-6",
    "--gpc-du-max",
    "8",
    "--gpc-qp-iter-max",
    "64",
]


@pytest.mark.parametrize("numeric", ["float", "fixed"])
@pytest.mark.parametrize(
    "edges", [UNCONSTRAINED_EDGES, CONSTRAINED_EDGES], ids=["unconstrained", "constrained"]
)
def test_range_edges_are_accepted_by_the_core(
    build_dir: Path, tmp_path: Path, numeric: str, edges: list[str]
) -> None:
    """The table's ranges are the core's: the edge values pass gear_app_init, so the process goes on
    to open the bus (exit 3 only where this kernel has no CAN, and never 'refused by gear_app_init')."""
    stats = tmp_path / "stats.json"
    edges = [*edges, "--smc-phi", "0.01", "--idle-timeout-s", "0.01", "--mode", "lockstep"]
    proc = subprocess.run(
        [str(_fw(build_dir, numeric)), "--iface", "nosuch0", "--no-rt", "--stats", str(stats), *edges],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert "refused by gear_app_init" not in proc.stderr
    assert (
        proc.returncode == 3
        and json.loads(stats.read_text())["exit_reason"] == "cannot open the CAN interface"
    )


def test_a_refused_combination_names_the_value_and_its_range(build_dir: Path, tmp_path: Path) -> None:
    """A value inside the option's own range that the core refuses given the others (the QP's
    conditioning bound on lambda when constrained): exit 3 before the bus, the field and its range."""
    stats = tmp_path / "stats.json"
    proc = subprocess.run(
        [str(_fw(build_dir)), "--iface", "nosuch0", "--no-rt", "--stats", str(stats),
         "--gpc-constrained", "1", "--gpc-lambda", "1e-12"],
        capture_output=True,
        text=True,
        timeout=30,
    )  # fmt: skip
    assert proc.returncode == 3
    assert "gpc.lambda = 1e-12, allowed [0.001, 1e+06]" in proc.stderr
    assert json.loads(stats.read_text())["exit_reason"] == "gear_app_init failed"
