"""The fault campaign: lock-step runs with faults injected between the two ends of the bus, each
judged against a stated criterion (issue 11).

Every scenario is one lock-step run of the same loop (GPC by default, engaged at ``ENGAGE``, run to
``DURATION``) with the faults of sil/bus/faults.py starting at sample ``AT``, and a candump of the
bus beside it (can-utils, the independent record). Its verdict is the conjunction of these checks,
each named in the report:

``counted``
    The fault is counted by cause on the side that must see it, as many times as the contract says,
    and nothing is counted anywhere else: the firmware's state and command channels (its stats), the
    actuator side's torque channel and the host's status channel (run.json), the firmware's refused
    SIL ticks. Counts the scenario does not name must be 0.
``no forged torque``
    No forged torque frame reached the actuator and the firmware never answered a state frame that
    the plant did not send.
``safe reaction``
    The side that must react puts the safe torque (0) in force within the channel's E2E_TimeoutMs
    (the DBC) of the fault's start: the firmware (its answer OFF, torque 0) or the actuator side
    (LOST, 0 applied). Steps before it hold the last torque when the scenario says so.
``recovery``
    Control is back (a fresh answer from the engaged controller, applied by the actuator side)
    within the resume time of the channels that went LOST, (E2E_ResumeFrames + 1) frame periods
    (the +1: the phase of the first frame), from the end of the fault's effect; one period more
    when the actuator side was LOST (the host engages the controller again in the sample after it
    is OK: sil/bus/runner.py, ``host_reaction``).
``control after``
    Over the last ``WINDOW`` tau, max |x| is within 1.5x (+0.005) of the clean run's over the window
    as long after its engagement as the faulted run's window is after its recovery: after a
    fault the loop is as good as a fresh engagement.
``frames logged``
    frames.log holds exactly the frames candump saw (as a multiset of ID and payload), frames.blf
    as many, candump dropped none.
``end``
    A run that must end (a hung or dead firmware) ends with a message naming the cause and the
    exit status 1 of ``gear-sil run``, its trace as long as the samples it reports; every other run
    completes without an error.

The scenarios cover each of our frames in both directions (lost, late, duplicated, corrupted,
replayed, forged three ways), the SIL tick (forged), a dead, a hung and a restarted firmware, a
firmware that exits or cannot open its bus, the bus going down and up, and a silent plant.
"""

from __future__ import annotations

import io
import json
import math
import os
import re
import signal
import subprocess
import time
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sil.bus import RunError
from sil.bus.faults import Fault
from sil.bus.supervisor import DriverConfig
from sil.contract import dbc
from sil.contract.e2e import Supervision
from sil.model.plant import SAMPLE_TIME
from sil.scenario import COMMAND_EVERY, CONTROLLERS

#: The campaign's run: engaged at tau 2, the fault at tau 6, 26 tau in all (2,600 samples).
ENGAGE = 2.0
AT = 600
DURATION = 26.0
WINDOW = 5.0
#: Lock-step: how long the runner waits for an answer before it calls the firmware silent (s).
TIMEOUT_S = 2.0
PERIOD_MS = 10.0
COMMAND_PERIOD_MS = COMMAND_EVERY * PERIOD_MS

#: The sides whose counts the verdict reads, and where they come from.
SIDES = ("firmware.state", "firmware.command", "firmware.tick", "actuator", "status")
CAUSES = ("length", "crc", "repeat", "jump", "range", "answer", "timeout")

Count = int | tuple[int, int]  # exact, or an inclusive range


@dataclass(frozen=True)
class Scenario:
    """One run of the campaign: its faults and what its verdict expects (module docstring)."""

    name: str
    what: str
    faults: tuple[Fault, ...] = ()
    #: side -> cause -> count (exact or (lo, hi)); every other count must be 0
    counted: Mapping[str, Mapping[str, Count]] = field(default_factory=dict)
    #: which side must put the safe torque in force: "firmware", "actuator" or None
    react: str | None = None
    #: the channel whose E2E_TimeoutMs bounds the reaction (state, command, torque)
    react_channel: str = "state"
    #: steps between the fault's start and the reaction hold the last torque
    hold: bool = False
    #: channels that go LOST and bound the recovery by their resume time; "restart": the firmware
    #: starts again (all its channels start LOST)
    lost: tuple[str, ...] = ()
    #: samples after the last faulty sample during which the fault still acts (delays, replays)
    tail: int = 0
    recovers: bool = True
    #: the run must end, with an error matching this pattern
    ends: str | None = None
    #: extra firmware options (a misconfigured firmware)
    fw_args: tuple[str, ...] = ()

    @property
    def sil_only(self) -> bool:
        """The scenario needs the gear_fw process or a SocketCAN interface (options of gear_fw, the
        bus set down): it has no PIL form (sil/bus/pil.py)."""
        return bool(self.fw_args) or any(f.kind == "bus_down" for f in self.faults)

    @property
    def start(self) -> int:
        return min((f.start for f in self.faults), default=AT)

    @property
    def end(self) -> int:
        """The first sample after the fault's effect."""
        return max((f.end for f in self.faults), default=AT) + self.tail


def _f(kind: str, frame: str = "state", samples: int = 1, **kw: int) -> Fault:
    return Fault(kind=kind, frame=frame, start=AT, samples=samples, **kw)


FORGED = 4 * 200  # frames of each random forgery scenario

SCENARIOS: tuple[Scenario, ...] = (
    Scenario("clean", "no fault: the reference for the others"),
    # -- to the firmware: GearPlantState
    Scenario(
        "state lost once",
        "one state frame lost",
        (_f("drop"),),
        # the next frame skips a counter: JUMP; the answer to it names an old sample: ANSWER
        {"firmware.state": {"jump": 1}, "actuator": {"answer": 1}},
        hold=True,
    ),
    Scenario(
        "state lost 20",
        "20 state frames lost",
        (_f("drop", samples=20),),
        {"firmware.state": {"timeout": 1}, "actuator": {"answer": (2, 19), "timeout": 1}},
        react="firmware",
        hold=True,
        lost=("state", "torque"),
    ),
    Scenario(
        "plant silent 20",
        "the plant sends no state frame for 20 samples",
        (_f("stop_plant", samples=20),),
        {"firmware.state": {"timeout": 1}},
        react="firmware",
        hold=True,
        lost=("state",),
    ),
    Scenario(
        "state late 1",
        "10 state frames each one sample late",
        (_f("delay", samples=10, param=1),),
        {"firmware.state": {"jump": 3}, "actuator": {"answer": 2}},
        hold=True,
        tail=2,
    ),
    Scenario(
        "state duplicated",
        "10 state frames sent twice",
        (_f("duplicate", samples=10),),
        {"firmware.state": {"repeat": 10}},
    ),
    Scenario(
        "state corrupted once",
        "3 bits flipped in one state frame",
        (_f("corrupt", param=3),),
        {"firmware.state": {"crc": 1, "jump": 1}, "actuator": {"answer": 1}},
        hold=True,
    ),
    Scenario(
        "state corrupted 20",
        "3 bits flipped in 20 state frames",
        (_f("corrupt", samples=20, param=3),),
        {"firmware.state": {"crc": 20, "timeout": 1}, "actuator": {"answer": (2, 19), "timeout": 1}},
        react="firmware",
        hold=True,
        lost=("state", "torque"),
    ),
    Scenario(
        "state replayed",
        "the frame of 160 samples earlier instead (same alive counter, old SampleCounter)",
        (_f("replay", param=160),),
        {"firmware.state": {"jump": 2}, "actuator": {"answer": 1}},
        hold=True,
    ),
    Scenario(
        "state forged, random",
        f"{FORGED} random payloads at 0x020 from a second node",
        (_f("forge_random", samples=200, per_sample=4),),
        {
            "firmware.state": {"crc": (FORGED - 20, FORGED), "jump": (0, 40), "repeat": (0, 20)},
            "actuator": {"answer": (0, 20)},
        },
    ),
    Scenario(
        "state forged, repeated counter",
        "50 frames with a valid CRC and the last counter",
        (_f("forge_counter", samples=50),),
        {"firmware.state": {"repeat": 50}},
    ),
    Scenario(
        "state forged, out of range",
        "a frame with a valid CRC, the next counter and sequence, X or Y out of range",
        (_f("forge_range"),),
        # the forgery moved the references: the real frame that follows repeats its counter
        {"firmware.state": {"range": 1, "repeat": 1}},
        hold=True,
        tail=1,
    ),
    # -- to the firmware: GearCommand (every 10 samples)
    Scenario(
        "command lost 60",
        "6 command frames lost (600 ms)",
        (_f("drop", "command", samples=60),),
        {"firmware.command": {"timeout": 1}},
        react="firmware",
        react_channel="command",
        lost=("command",),
    ),
    Scenario(
        "command corrupted",
        "3 bits flipped in one command frame",
        (_f("corrupt", "command", param=3),),
        {"firmware.command": {"crc": 1, "jump": 1}},
    ),
    Scenario(
        "command replayed",
        "the command of 16 frames earlier instead (same alive counter, old CommandSequence)",
        (_f("replay", "command", param=160),),
        {"firmware.command": {"jump": 2}},
    ),
    Scenario(
        "command forged, out of range",
        "a command with a valid CRC, the next counter and sequence, a value out of range",
        (_f("forge_range", "command"),),
        {"firmware.command": {"range": 1, "repeat": 1}},
    ),
    Scenario(
        "command forged, random",
        f"{FORGED} random payloads at 0x030",
        (_f("forge_random", "command", samples=200, per_sample=4),),
        {"firmware.command": {"crc": (FORGED - 20, FORGED), "jump": (0, 40), "repeat": (0, 20)}},
    ),
    # -- to the plant: GearTorqueCmd, on the actuator side's receive path
    Scenario(
        "torque lost once",
        "one torque frame lost",
        (_f("drop", "torque"),),
        {"actuator": {"jump": 1}},
        hold=True,
    ),
    Scenario(
        "torque lost 20",
        "20 torque frames lost",
        (_f("drop", "torque", samples=20),),
        {"actuator": {"timeout": 1}},
        react="actuator",
        react_channel="torque",
        hold=True,
        lost=("torque",),
    ),
    Scenario(
        "torque late 2",
        "10 torque frames each two samples late",
        (_f("delay", "torque", samples=10, param=2),),
        # S..S+7 come two samples late (ANSWER); S+8, S+9 arrive after S+10 and S+11 (JUMP)
        {"actuator": {"answer": 9, "jump": 3, "timeout": 1}},
        react="actuator",
        react_channel="torque",
        hold=True,
        lost=("torque",),
        tail=2,
    ),
    Scenario(
        "torque duplicated",
        "10 torque frames received twice",
        (_f("duplicate", "torque", samples=10),),
        {"actuator": {"repeat": 10}},
    ),
    Scenario(
        "torque corrupted",
        "3 bits flipped in one torque frame",
        (_f("corrupt", "torque", param=3),),
        {"actuator": {"crc": 1, "jump": 1}},
        hold=True,
    ),
    Scenario(
        "torque replayed",
        "the torque frame of 160 samples earlier instead (same counter, old AnsweredSample)",
        (_f("replay", "torque", param=160),),
        {"actuator": {"answer": 1}},
        hold=True,
    ),
    Scenario(
        "torque forged, random",
        f"{FORGED} random payloads at 0x010",
        (_f("forge_random", "torque", samples=200, per_sample=4),),
        {
            "actuator": {
                "crc": (FORGED - 20, FORGED),
                "jump": (0, 40),
                "repeat": (0, 20),
                "range": (0, 20),
                "answer": (0, 20),
            }
        },
    ),
    Scenario(
        "torque forged, repeated counter",
        "50 torque frames with a valid CRC and the last counter",
        (_f("forge_counter", "torque", samples=50),),
        {"actuator": {"repeat": 50}},
    ),
    Scenario(
        "torque forged, out of range",
        "a torque frame with a valid CRC and the next counter, a value out of range",
        (_f("forge_range", "torque"),),
        {"actuator": {"range": 1, "repeat": 1}},
        hold=True,
    ),
    # -- the status frame and the SIL tick
    Scenario(
        "status corrupted",
        "3 bits flipped in the status frames of 60 samples",
        (_f("corrupt", "status", samples=60, param=3),),
        {"status": {"crc": 6, "jump": 1}},
    ),
    Scenario(
        "status forged, random",
        f"{FORGED} random payloads at 0x040",
        (_f("forge_random", "status", samples=200, per_sample=4),),
        {"status": {"crc": (FORGED - 20, FORGED), "jump": (0, 40), "repeat": (0, 20)}},
    ),
    Scenario(
        "tick forged, random",
        f"{FORGED} random payloads at the SIL tick 0x7F0",
        (_f("forge_random", "tick", samples=200, per_sample=4),),
        {"firmware.tick": {"refused": FORGED}},
    ),
    Scenario(
        "tick forged, repeated counter",
        "50 ticks with a valid CRC and the last counter",
        (_f("forge_counter", "tick", samples=50),),
        {"firmware.tick": {"refused": 50}},
    ),
    # -- events
    Scenario(
        "firmware restarted",
        "the firmware killed (SIGKILL) and started again 50 samples later",
        (_f("kill_firmware", samples=50),),
        # a restarted firmware's status frames start their counter again: one JUMP
        {"actuator": {"timeout": 1}, "status": {"jump": 1}},
        react="actuator",
        react_channel="torque",
        lost=("restart", "torque"),
    ),
    Scenario(
        "firmware dead",
        "the firmware killed and never started again: the actuator side stays safe to the end",
        (_f("kill_firmware", samples=10**6),),
        {"actuator": {"timeout": 1}},
        react="actuator",
        react_channel="torque",
        recovers=False,
    ),
    Scenario(
        "bus down 50",
        "the interface down for 50 samples, then up (the firmware exits 4 and is restarted)",
        (_f("bus_down", samples=50),),
        # a restarted firmware's status frames start their counter again: one JUMP
        {"actuator": {"timeout": 1}, "status": {"jump": 1}},
        react="actuator",
        react_channel="torque",
        lost=("restart", "torque"),
    ),
    Scenario(
        "firmware hung",
        "the firmware stopped (SIGSTOP): the run must end",
        (_f("hang_firmware"),),
        recovers=False,
        ends=r"no answer to the tick of sample 600 .*the firmware is silent",
    ),
    Scenario(
        "firmware exits",
        "a firmware that ends after 700 ticks (--cycles 700): the run must end",
        recovers=False,
        ends=r"ended by itself \(status 0\) at sample 69\d",
        fw_args=("--cycles", "700"),
    ),
    Scenario(
        "firmware without its bus",
        "a firmware started on an interface that does not exist: the run must end",
        recovers=False,
        ends=r"exited early \(status 3\)",
        fw_args=("--iface", "vcan9"),
    ),
)


@dataclass(frozen=True)
class Control:
    """A negative control: a scenario run with one safeguard taken away, whose named check must
    then fail (the campaign's checks would see that safeguard missing)."""

    name: str
    scenario: str
    what: str
    overrides: Mapping[str, Any]
    fails: str


CONTROLS: tuple[Control, ...] = (
    Control(
        "no ANSWER check",
        "torque replayed",
        "the actuator side accepts a torque frame that answers any of the last 2048 state frames, "
        "also one answered before",
        {"driver": DriverConfig(answer_window=2048, fresh_once=False)},
        "counted",
    ),
    Control(
        "zero on a stale step",
        "torque lost once",
        "the actuator side gives 0 on a stale step instead of holding",
        {"driver": DriverConfig(reaction="zero")},
        "hold",
    ),
    Control(
        "no host reaction",
        "torque lost 20",
        "the host keeps the controller engaged while the actuator side is LOST",
        {"host_reaction": False},
        "control after",
    ),
)


def by_name(names: list[str] | None, target: str = "sil") -> tuple[Scenario, ...]:
    """The scenarios named (all that apply to the target when None); an unknown name, or one with no
    form on a PIL target, is a ValueError listing the known."""
    pil = target != "sil"
    if not names:
        return tuple(s for s in SCENARIOS if not (pil and s.sil_only))
    known = {s.name: s for s in SCENARIOS}
    missing = [n for n in names if n not in known]
    if missing:
        raise ValueError(f"no scenario {', '.join(map(repr, missing))}; known: {', '.join(known)}")
    sil_only = [n for n in names if pil and known[n].sil_only]
    if sil_only:
        raise ValueError(
            f"scenario {', '.join(map(repr, sil_only))} needs gear_fw or a SocketCAN interface: "
            f"it has no form on {target} (run it with --target sil)"
        )
    return tuple(known[n] for n in names)


def slug(name: str) -> str:
    return re.sub(r"[^a-z0-9]+", "_", name.lower()).strip("_")


# ---------------------------------------------------------------- running (where vcan exists)


#: candump's socket receive buffer (bytes): a whole burst of forgeries and more.
CANDUMP_RCVBUF = 16 << 20


class Candump:
    """``candump -L`` of the interface into a file, started before a run and stopped after it."""

    def __init__(self, iface: str, path: Path) -> None:
        exe = _which("candump")
        self.path = path
        before = _rcv_lists()
        self.err = path.with_suffix(".err")
        with path.open("wb") as out, self.err.open("wb") as err:
            # -r: a deep receive queue (lock-step runs as fast as the bus goes); -d: kernel drops
            # reported (DROPCOUNT lines in its output), so an incomplete reference is seen; "any":
            # a socket bound to the interface itself ends with ENETDOWN when the interface goes down
            # stdbuf -oL: a line a frame, so the file shows what candump has read (stop() waits on it)
            self.proc = subprocess.Popen(
                [_which("stdbuf"), "-oL", exe, "-L", "-d", "-r", str(CANDUMP_RCVBUF), "any"],
                stdout=out,
                stderr=err,
            )
        deadline = time.monotonic() + 5.0
        while _rcv_lists() <= before:  # its receiver is registered: it sees every frame from now
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.stop()
                raise RunError(f"candump did not start on {iface}: {self.err.read_text().strip()}")
            time.sleep(0.01)

    def stop(self, expected: int | None = None) -> dict[str, Any]:
        """Once candump has written ``expected`` frames (the frames the run logged; SIGINT would
        drop what is still queued in its socket), or, without a figure or after 60 s, once its
        output has not grown for 2 s (the bus is quiet after a run; the guest stalls for up to a
        few hundred ms under load), SIGINT, and its figures."""
        size, still, deadline = -1, time.monotonic(), time.monotonic() + 60.0
        read, lines = 0, 0  # the file grows only: count the new bytes' lines, not the whole file again
        while self.proc.poll() is None and time.monotonic() < deadline:
            now = self.path.stat().st_size
            if expected is not None and now != size:
                with self.path.open("rb") as f:
                    f.seek(read)
                    chunk = f.read()
                read += len(chunk)
                lines += chunk.count(b"\n")
                if lines >= expected:
                    break
            if now != size:
                size, still = now, time.monotonic()
            elif expected is None and time.monotonic() - still > 2.0:
                break
            time.sleep(0.05)
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        err = self.err.read_text(errors="replace")
        dropped = re.findall(r"dropped (\d+) CAN frame", self.path.read_text(errors="replace"))
        return {"status": self.proc.returncode, "drops": sum(map(int, dropped)), "stderr": err[-400:]}


def _lines(path: Path) -> int:
    with path.open("rb") as f:
        return sum(chunk.count(b"\n") for chunk in iter(lambda: f.read(1 << 20), b""))


def _which(tool: str) -> str:
    import shutil

    exe = shutil.which(tool)
    if exe is None:
        raise RunError(f"{tool} not found: the fault campaign needs can-utils (Debian package can-utils)")
    return exe


def _rcv_lists() -> int:
    """Receivers registered with the CAN core (lines of /proc/net/can/rcvlist_all)."""
    try:
        return len(Path("/proc/net/can/rcvlist_all").read_text().splitlines())
    except OSError:
        return 0


def run_scenario(
    sc: Scenario,
    out: Path,
    build: Path,
    *,
    iface: str = "vcan0",
    controller: str = "gpc",
    overrides: Mapping[str, Any] | None = None,
    duration: float = DURATION,
    target: str = "sil",
    numeric: str = "float",
) -> None:
    """One scenario on the bus (for the SIL, vcan must exist here) or on a PIL target's line: the run
    directory with the runner's files, candump.log (SIL) or QEMU's uart.log and wire.log (PIL), and
    scenario.json (the run's end: error and the exit status gear-sil run gives)."""
    from sil.bus.firmware import Firmware, firmware_path
    from sil.bus.runner import RunConfig, Runner

    out.mkdir(parents=True, exist_ok=True)
    cfg = RunConfig(
        controller=controller,
        numeric=numeric,
        duration=duration,
        engage=ENGAGE,
        faults=sc.faults,
        fault_seed=1,
        timeout_s=TIMEOUT_S,
        iface=iface,
        progress=False,
        **(overrides or {}),
    )
    stats = out / "firmware_stats.json"
    stats.unlink(missing_ok=True)
    (out / "firmware.log").unlink(missing_ok=True)
    error: str | None = None
    cd: dict[str, Any] | None = None
    if target != "sil":
        from sil.bus.pil import pil_runner

        if sc.sil_only:
            raise RunError(f"scenario {sc.name!r} has no form on {target} (it needs gear_fw or SocketCAN)")
        runner = pil_runner(cfg, out, build, target)  # a PilError here: the rig cannot run
        try:
            runner.run()
        except RunError as exc:
            error = str(exc)
    else:
        argv = [
            "--iface",
            iface,
            "--mode",
            "lockstep",
            "--stats",
            str(stats),
            "--quiet",
            "--idle-timeout-s",
            "30",
        ]
        argv += [*cfg.firmware_tuning_args(), *sc.fw_args]
        fw = Firmware(firmware_path(build, numeric), argv, stats_path=stats, log_path=out / "firmware.log")
        dump = Candump(iface, out / "candump.log")
        try:
            Runner(cfg, out, fw, uml=os.environ.get("GEAR_SIL_BUS_CHILD") == "1").run()
        except RunError as exc:
            error = str(exc)
        finally:
            log = out / "frames.log"
            cd = dump.stop(_lines(log) if log.exists() else None)
    (out / "scenario.json").write_text(
        json.dumps(
            {
                "name": sc.name,
                "target": target,
                "error": error,
                "exit_status": 0 if error is None else 1,
                "candump": cd,
            }
        )
    )


# ---------------------------------------------------------------- judging (anywhere)


@dataclass
class Timeline:
    """timeline.csv of a run: per sample the answer's mode and StaleInput (-1: none), the actuator
    side's supervision state, whether it accepted a frame, the torque it applies."""

    mode: np.ndarray
    stale: np.ndarray
    driver: np.ndarray
    fresh: np.ndarray
    applied: np.ndarray

    @classmethod
    def read(cls, path: Path) -> Timeline:
        if not path.exists():
            z = np.zeros(0, dtype=np.int64)
            return cls(z, z, z, z, z)
        a = np.loadtxt(path, delimiter=",", skiprows=1, dtype=np.int64, ndmin=2)
        return cls(a[:, 1], a[:, 2], a[:, 3], a[:, 4], a[:, 5])


def _counts(run: dict[str, Any], fw: dict[str, Any]) -> dict[str, dict[str, int]]:
    """Counts by side and cause (the verdict's sources, module docstring)."""
    drv = run.get("driver") or {}
    st = run.get("status_channel") or {}
    out: dict[str, dict[str, int]] = {
        "firmware.state": {c: int(v) for c, v in (fw.get("state_rejects") or {}).items()},
        "firmware.command": {c: int(v) for c, v in (fw.get("command_rejects") or {}).items()},
        "firmware.tick": {"refused": int(fw.get("tick_rejected", 0))},
        "actuator": {c: int(drv.get(c, 0)) for c in CAUSES},
        "status": {c: int(st.get(c, 0)) for c in CAUSES if c != "answer"},
    }
    return out


def _matches(value: int, want: Count) -> bool:
    return value == want if isinstance(want, int) else want[0] <= value <= want[1]


def _timeout_ms(channel: str) -> float:
    msg = {"state": dbc.STATE, "command": dbc.COMMAND, "torque": dbc.TORQUE}[channel]
    return float(dbc.message_attribute(msg, "E2E_TimeoutMs"))


def _resume_ms(channel: str) -> float:
    if channel == "restart":  # every firmware channel starts LOST
        return max(_resume_ms("state"), _resume_ms("command"))
    msg = {"state": dbc.STATE, "command": dbc.COMMAND, "torque": dbc.TORQUE}[channel]
    period = COMMAND_PERIOD_MS if channel == "command" else PERIOD_MS
    return (float(dbc.message_attribute(msg, "E2E_ResumeFrames")) + 1.0) * period


def _max_abs_x(trace: Any, t0: float, t1: float) -> float:
    w = trace.window(t0, t1)
    return float(np.abs(w.x).max()) if len(w) else math.nan


def _frames(reader: Any) -> Counter[tuple[int, bytes]]:
    return Counter((m.arbitration_id, bytes(m.data)) for m in reader if not m.is_error_frame)


def _frames_check(
    d: Path, sc_json: dict[str, Any], run: dict[str, Any], fw: dict[str, Any]
) -> tuple[bool, str]:
    """The *frames logged* check of a run directory (``run``, ``fw``: its run.json and firmware
    stats, as the judge read them)."""
    import can

    if sc_json.get("target", "sil") != "sil":
        return _pil_frames_check(d, run, fw)
    logged = _frames(can.LogReader(str(d / "frames.log")))
    iface = run["config"]["iface"]
    lines = (d / "candump.log").read_text().splitlines(keepends=True)
    ours = "".join(x for x in lines if x.startswith("(") and x.split()[1] == iface)
    dumped = _frames(can.io.CanutilsLogReader(io.StringIO(ours)))
    n_blf = sum(1 for _ in can.BLFReader(str(d / "frames.blf")))
    n_log, n_dump = sum(logged.values()), sum(dumped.values())
    missing, extra = sum((dumped - logged).values()), sum((logged - dumped).values())
    drops = int(sc_json.get("candump", {}).get("drops", 0))
    ok = missing == 0 and extra == 0 and n_blf == n_log and drops == 0
    return (
        ok,
        f"{n_log} logged, {n_dump} by candump, {missing} missing, {extra} extra, BLF {n_blf}, drops {drops}",
    )


def _pil_frames_check(d: Path, run: dict[str, Any], fw: dict[str, Any]) -> tuple[bool, str]:
    """PIL (no SocketCAN, no candump): frames.log holds exactly the frames of the line's transcript
    (wire.log, both directions); the image's side of it is exactly what QEMU itself recorded of the
    UART's output (uart.log, and uart.N.log of each image before a restart); the image counted as
    many frame lines as the host wrote to it since its last start; frames.blf as many as frames.log."""
    import can

    from sil.bus.pil import frame_line, frame_lines

    logged = _frames(can.LogReader(str(d / "frames.log")))
    sent: Counter[tuple[int, bytes]] = Counter()
    got: Counter[tuple[int, bytes]] = Counter()
    for line in (d / "wire.log").read_bytes().splitlines():
        f = frame_line(line[2:])
        if f is not None:
            (sent if line.startswith(b"> ") else got)[f] += 1
    killed = any(e.get("kind") == "kill_firmware" for e in run["events"])
    qemu = Counter(f for log in d.glob("uart*.log") for f in frame_lines(log.read_bytes(), killed=killed))
    n_blf = sum(1 for _ in can.BLFReader(str(d / "frames.blf")))
    wire = sent + got
    n_log = sum(logged.values())
    missing, extra = sum((wire - logged).values()), sum((logged - wire).values())
    q_missing, q_extra = sum((qemu - got).values()), sum((got - qemu).values())
    last = ((fw.get("link") or {}).get("tx_frames") or [None])[-1]
    if "frames" in fw and last is not None:  # the image's frame lines: to its queue or its filter's
        image = int(fw["frames"])
        count_ok, count = image == last, f"the image counted {image} of the {last} written since its start"
    else:
        count_ok, count = True, "no report from the last image (killed)"
    ok = missing == 0 and extra == 0 and q_missing == 0 and q_extra == 0 and count_ok and n_blf == n_log
    return (
        ok,
        f"{n_log} logged, {sum(wire.values())} on the line, {missing} missing, {extra} extra; the image's "
        f"{sum(got.values())} against QEMU's record {sum(qemu.values())} ({q_missing} missing, "
        f"{q_extra} extra); {count}; BLF {n_blf}",
    )


def judge(sc: Scenario, d: Path, clean: Path | None) -> dict[str, Any]:
    """The verdict of one scenario's run directory (module docstring), with its figures."""
    from sil.analysis.trace import read_trace

    sc_json = json.loads((d / "scenario.json").read_text())
    run = json.loads((d / "run.json").read_text())
    fw = json.loads((d / "firmware_stats.json").read_text()) if (d / "firmware_stats.json").exists() else {}
    tl = Timeline.read(d / "timeline.csv")
    tr = read_trace(d / "trace.csv")
    checks: dict[str, tuple[bool, str]] = {}
    counts = _counts(run, fw)

    # counted: what the scenario names, exactly; nothing else anywhere
    bad = []
    for side in SIDES:
        want = sc.counted.get(side, {})
        for cause, v in counts.get(side, {}).items():
            w = want.get(cause, 0)
            if not _matches(v, w):
                bad.append(f"{side} {cause} {v} (want {w})")
    for side, want in sc.counted.items():
        for cause in want:
            if cause not in counts.get(side, {}):
                bad.append(f"{side} {cause} not reported")
    detected = {s: {c: v for c, v in cs.items() if v} for s, cs in counts.items()}
    detected = {s: cs for s, cs in detected.items() if cs}
    checks["counted"] = (not bad, "; ".join(bad) or _fmt_counts(detected))

    rc = run.get("counts", {})
    forged, foreign = int(rc.get("forged_applied", 0)), int(rc.get("foreign_answers", 0))
    checks["no forged torque"] = (
        forged == 0 and foreign == 0,
        f"{forged} forged torque frames applied, {foreign} answers to frames the plant did not send",
    )

    # the end of the run
    err = sc_json.get("error")
    if sc.ends is not None:
        ok = bool(err) and re.search(sc.ends, err or "") is not None and sc_json["exit_status"] != 0
        ok = ok and len(tr) == run["samples"]
        checks["end"] = (
            ok,
            f"exit {sc_json['exit_status']}: {err}; trace {len(tr)} of {run['samples']} samples",
        )
    else:
        checks["end"] = (
            err is None and len(tr) == round(DURATION / SAMPLE_TIME),
            f"completed: {err or 'yes'}",
        )

    checks["frames logged"] = _frames_check(d, sc_json, run, fw)

    # the safe reaction and the hold before it
    start, end = sc.start, sc.end
    reaction_ms: float | None = None
    k_safe: int | None = None
    if sc.react is not None and len(tl.mode) > start:
        if sc.react == "firmware":
            hit = np.nonzero(tl.mode[start:] == 0)[0]
        else:
            hit = np.nonzero((tl.driver[start:] == Supervision.LOST) & (tl.applied[start:] == 0))[0]
        if len(hit):
            k_safe = start + int(hit[0])
            reaction_ms = (k_safe - start + 1) * PERIOD_MS
        bound = _timeout_ms(sc.react_channel)
        checks["safe reaction"] = (
            reaction_ms is not None and reaction_ms <= bound,
            f"{sc.react} safe after {reaction_ms} ms (bound {bound:g} ms)",
        )
        if k_safe is not None and sc.react == "actuator":
            after = tl.applied[k_safe:] if not sc.recovers else tl.applied[k_safe : max(k_safe, end)]
            if np.any(after != 0):
                checks["safe reaction"] = (
                    False,
                    f"the actuator side applied torque again at sample "
                    f"{k_safe + int(np.nonzero(after)[0][0])} before the fault ended",
                )
    if sc.hold and len(tl.applied) > start:
        # every step without a fresh answer accepted by the actuator side, up to the reaction,
        # keeps the torque of the step before it
        stop = k_safe if k_safe is not None else min(end, len(tl.applied))
        ks = [k for k in range(start, stop) if tl.stale[k] != 0 or not tl.fresh[k]]
        changed = [k for k in ks if tl.applied[k] != tl.applied[k - 1]]
        checks["hold"] = (
            bool(ks) and not changed,
            f"{len(ks)} steps without a fresh answer held the torque"
            + (f"; it changed at samples {changed[:5]}" if changed else ""),
        )

    # recovery
    recovery_ms: float | None = None
    if sc.recovers and len(tl.mode) > end:
        mode_on = CONTROLLERS[run["config"]["controller"]]
        good = (tl.mode[end:] == mode_on) & (tl.stale[end:] == 0) & (tl.driver[end:] == Supervision.OK)
        hit = np.nonzero(good)[0]
        if len(hit):
            recovery_ms = int(hit[0]) * PERIOD_MS
        bound = max([_resume_ms(c) for c in sc.lost] or [2 * PERIOD_MS])
        if "torque" in sc.lost:  # the host engages the controller again in the sample after
            bound += PERIOD_MS
        checks["recovery"] = (
            recovery_ms is not None and recovery_ms <= bound,
            f"control back {recovery_ms} ms after the fault (bound {bound:g} ms)",
        )

    # control after recovery, against a fresh engagement in the clean run
    control: float | None = None
    if sc.recovers and clean is not None and recovery_ms is not None and len(tr):
        ctr = read_trace(clean / "trace.csv")
        t_end = len(tr) * SAMPLE_TIME
        t_rec = end * SAMPLE_TIME + recovery_ms / PERIOD_MS * SAMPLE_TIME
        lag = max(0.0, (t_end - WINDOW) - t_rec)
        ref = _max_abs_x(ctr, ENGAGE + lag, ENGAGE + lag + WINDOW)
        control = _max_abs_x(tr, t_end - WINDOW, t_end)
        checks["control after"] = (
            control <= 1.5 * ref + 0.005,
            f"max |x| {control:.4f} over the last {WINDOW:g} tau; a fresh engagement {ref:.4f} "
            f"(bound {1.5 * ref + 0.005:.4f})",
        )
    return {
        "scenario": sc.name,
        "what": sc.what,
        "injected": (run.get("faults") or {}).get("injected", {}),
        "detected": detected,
        "reaction_ms": reaction_ms,
        "recovery_ms": recovery_ms,
        "control_max_abs_x": control,
        "events": run.get("events", []),
        "error": err,
        "checks": {k: {"ok": ok, "detail": det} for k, (ok, det) in checks.items()},
        "verdict": all(ok for ok, _ in checks.values()),
    }


def _fmt_counts(c: Mapping[str, Mapping[str, int]]) -> str:
    return "; ".join(f"{s}: " + ", ".join(f"{k} {v}" for k, v in cs.items()) for s, cs in c.items()) or "none"


def write_report(path: Path, results: list[dict[str, Any]], target: str = "sil, float") -> None:
    """The campaign's table (Markdown): scenario, injected, detected, reaction, recovery, control
    after, verdict; then every failed check. ``target``: the firmware the runs were against."""
    lines = [
        f"# Fault campaign (lock-step, {target})",
        "",
        f"{sum(r['verdict'] for r in results)} of {len(results)} scenarios pass. GPC engaged at tau "
        f"{ENGAGE:g}, faults from sample {AT} (tau {AT * SAMPLE_TIME:g}), {DURATION:g} tau per run. "
        "Criteria: sil/bus/campaign.py. A control is a scenario with one safeguard taken away: it passes "
        "when the check it names fails.",
        "",
        "| scenario | injected | detected (side: cause count) | reaction | recovery | max abs x after "
        "| verdict |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in results:
        inj = ", ".join(f"{k} {v}" for k, v in r["injected"].items()) or "-"
        rea = "-" if r["reaction_ms"] is None else f"{r['reaction_ms']:g} ms"
        rec = "-" if r["recovery_ms"] is None else f"{r['recovery_ms']:g} ms"
        ctl = "-" if r["control_max_abs_x"] is None else f"{r['control_max_abs_x']:.4f}"
        det = _fmt_counts(r["detected"])
        if r["error"]:
            det += f"; the run ended: {r['error']}"
        verdict = "pass" if r["verdict"] else "**FAIL**"
        if "control" in r:  # a negative control passes when its check fails
            verdict = f"pass ({r['control']} failed, as it must)" if r["verdict"] else "**FAIL** (not caught)"
        lines.append(f"| {r['scenario']} | {inj} | {det} | {rea} | {rec} | {ctl} | {verdict} |")
    failed = [(r["scenario"], k, c["detail"]) for r in results for k, c in r["checks"].items() if not c["ok"]]
    if failed:
        lines += ["", "## Failed checks", ""]
        lines += [f"- {s}, {k}: {d}" for s, k, d in failed]
    path.write_text("\n".join(lines) + "\n")


def judge_all(
    scenarios: tuple[Scenario, ...], out: Path, controls: tuple[Control, ...] = ()
) -> list[dict[str, Any]]:
    """Every scenario's verdict from its run directory under ``out`` (the clean one as reference),
    then each control's (under ``out/controls``): a control passes when its check fails."""
    clean = out / slug("clean")
    ref = clean if (clean / "trace.csv").exists() else None
    known = {s.name: s for s in SCENARIOS}
    jobs: list[tuple[Scenario, Path, Control | None]] = [(sc, out / slug(sc.name), None) for sc in scenarios]
    jobs += [(known[c.scenario], out / "controls" / slug(c.name), c) for c in controls]
    results = []
    for sc, d, ctl in jobs:
        try:
            r = judge(sc, d, ref)
            if ctl is not None:
                check = r["checks"].get(ctl.fails, {"ok": True, "detail": "not checked"})
                r = r | {
                    "scenario": f"control: {ctl.name} ({ctl.scenario})",
                    "what": ctl.what,
                    "control": ctl.fails,
                    "verdict": not check["ok"],
                    "checks": {f"{ctl.fails} must fail": {"ok": not check["ok"], "detail": check["detail"]}},
                }
            results.append(r)
        except (OSError, ValueError, KeyError) as exc:
            failed = {"files": {"ok": False, "detail": f"cannot judge {d}: {exc}"}}
            results.append(
                {
                    "scenario": sc.name if ctl is None else f"control: {ctl.name} ({ctl.scenario})",
                    "what": sc.what, "injected": {}, "detected": {}, "reaction_ms": None,
                    "recovery_ms": None, "control_max_abs_x": None, "events": [], "error": str(exc),
                    "checks": failed, "verdict": False,
                }
            )  # fmt: skip
    return results
