"""The bus side of tests/test_linux_port.py: runs gear_fw in each situation on a real vcan bus and
records what it saw (the firmware's stats JSON, the frames it sent) into one results JSON.

It runs where the CAN interfaces exist (inside user-mode Linux here, through sil.canenv):

    python tests/linux_port_driver.py BUILD_DIR OUT_DIR

Every wait is on an event with a timeout: a torque frame that answers a state frame, a number of
torque frames seen on the bus, the process's exit. The one place that sleeps is the plant stand-in
of the real-time scenario, which sends its state frames on its own 10 ms clock as a plant does.
Importable: the test uses the constants below (sizes of the scenarios) in its assertions.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

STATE_ID, TORQUE_ID, COMMAND_ID, STATUS_ID, TICK_ID = 0x020, 0x010, 0x030, 0x040, 0x7F0
LOCKSTEP_RUNS = {"float": (300, 1), "fixed": (150, 2)}  # numeric: (state frames, controller)
REJECT_VALID = 40  # valid state frames in the rejection scenario
REJECT_TAIL = 30  # valid frames after the error frames (62 ticks in all: the status reaches page 5)
REJECT_FORGED_PER_VALID = 3  # bad CRC, repeated counter, bad length before each valid one
FOREIGN_FRAMES = 4  # frames on foreign IDs / formats the kernel filter must stop (per valid frame)
ERROR_FRAMES = {"warning": 2, "passive": 1, "bus_off": 1, "protocol": 3}
RT_PLANT_SAMPLES = 300  # real time with a plant stand-in: 3 s
FLOOD_CYCLES = 200
FLOOD_BUDGET = 4
FLOOD_RT_BUDGET = 8  # real time under a flood at one of our IDs: queues of about 8 frames
FLOOD_SAMPLES = 60  # samples (lock-step, then real time) under a flood at one of our IDs
STALE_MS_LONG = 5000  # lock-step scenarios that must see no stale tick while the driver runs


def _codec() -> Any:
    from sil.contract.codec import FrameCodec  # the one Python codec (cantools from the DBC)

    return FrameCodec()


class Torque:
    """Torque (and status) frames from gear_fw on one interface, with waits that time out."""

    def __init__(self, iface: str = "vcan0") -> None:
        import can

        self.codec = _codec()
        self.bus = can.Bus(
            channel=iface,
            interface="socketcan",
            can_filters=[{"can_id": TORQUE_ID, "can_mask": 0x7FF}, {"can_id": STATUS_ID, "can_mask": 0x7FF}],
        )
        self.torque: list[dict[str, Any]] = []
        self.status = 0
        self.status_pages: dict[int, dict[str, Any]] = {}  # the last GearStatus of each page
        self.decode_errors = 0

    def next(self, timeout_s: float) -> dict[str, Any] | None:
        """The next torque frame's signals (status frames counted), or None after timeout_s (0: only
        what is queued now)."""
        deadline = time.monotonic() + timeout_s
        while True:
            m = self.bus.recv(max(0.0, deadline - time.monotonic()))
            if m is None:
                return None
            if m.arbitration_id == STATUS_ID:
                self.status += 1
                try:
                    st = self.codec.decode(STATUS_ID, bytes(m.data)).signals
                    self.status_pages[int(st["Page"])] = {
                        k: (v if isinstance(v, int | float) else str(v)) for k, v in st.items()
                    }
                except Exception:
                    self.decode_errors += 1
                continue
            try:
                sig = dict(self.codec.decode(TORQUE_ID, bytes(m.data)).signals)
            except Exception:
                self.decode_errors += 1
                continue
            sig["t"] = m.timestamp
            self.torque.append(sig)
            return sig

    def drain(self, quiet_s: float) -> None:
        """Reads until no frame came for quiet_s."""
        while self.next(quiet_s) is not None:
            pass

    def wait_for(self, pred: Callable[[dict[str, Any]], bool], timeout_s: float) -> dict[str, Any] | None:
        """The first torque frame for which pred holds, or None after timeout_s."""
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            sig = self.next(left)
            if sig is not None and pred(sig):
                return sig
        return None

    def wait_count(self, n: int, timeout_s: float) -> int:
        """Waits until n torque frames were seen (in total); returns the count reached."""
        deadline = time.monotonic() + timeout_s
        while len(self.torque) < n and (left := deadline - time.monotonic()) > 0:
            self.next(left)
        return len(self.torque)

    def send(self, can_id: int, data: bytes, **kw: Any) -> None:
        import can

        self.bus.send(
            can.Message(arbitration_id=can_id, is_extended_id=kw.pop("extended", False), data=data, **kw)
        )

    def close(self) -> None:
        self.bus.shutdown()


class Driver:
    def __init__(self, build: Path, out: Path) -> None:
        self.build, self.out = build, out
        self.codec = _codec()
        self.results: dict[str, Any] = {}

    def fw(self, numeric: str) -> str:
        return str(self.build / "firmware/port/linux" / f"gear_fw_{numeric}")

    def start(
        self, numeric: str, name: str, *args: str, iface: str = "vcan0"
    ) -> tuple[subprocess.Popen, Path]:
        stats = self.out / f"{name}.json"
        err = (self.out / f"{name}.stderr").open("wb")
        proc = subprocess.Popen(
            [self.fw(numeric), "--iface", iface, "--stats", str(stats), *args],
            stdin=subprocess.DEVNULL,
            stderr=err,
        )
        err.close()
        return proc, stats

    def finish(
        self, name: str, proc: subprocess.Popen, stats: Path, *, stop: bool = False, **extra: Any
    ) -> None:
        if stop and proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        rc = proc.wait(30)
        stderr = (self.out / f"{name}.stderr").read_text()
        st = json.loads(stats.read_text()) if stats.exists() else None
        if st:
            for k in ("wake_latency_us", "timer_wake_latency_us", "step_time_us", "rx_to_tx_us"):
                st[k].pop("hist")
        self.results[name] = dict(rc=rc, stderr=stderr, stats=st, **extra)

    def state(self, i: int, counter: int | None = None) -> bytes:
        signals = {"X": 0.01, "Y": -0.02, "SampleCounter": i % 4096}
        return self.codec.encode("GearPlantState", signals, i % 16 if counter is None else counter)

    def command(self, k: int, controller: int = 1) -> bytes:
        signals = {"Controller": controller, "Enable": 1, "Reference": 0.0, "CommandSequence": k % 4096}
        return self.codec.encode("GearCommand", signals, k % 16)

    def tick(self, bus: Torque, i: int) -> None:
        """The SIL lock-step tick of sample i: gear_fw steps once on it."""
        bus.send(TICK_ID, self.codec.encode("SilTick", {"Tick": i % 4096}, i % 16))

    def bring_up(self, bus: Torque, send_state0: Callable[[], None]) -> int:
        """gear_fw's hello (the one tick it runs by itself when it listens), then state frame 0 and
        its tick, answered freshly. Returns the frames sent (0: no hello or no answer)."""
        if bus.wait_for(lambda s: True, 10.0) is None:
            return 0
        send_state0()
        self.tick(bus, 0)
        return 1 if bus.wait_for(lambda s: not s["StaleInput"], 2.0) is not None else 0

    # ------------------------------------------------------------------ scenarios

    def lockstep(self, numeric: str) -> None:
        n, controller = LOCKSTEP_RUNS[numeric]
        name = f"lockstep_{numeric}"
        bus = Torque()  # before the firmware starts: its hello is not missed
        proc, stats = self.start(numeric, name, "--mode", "lockstep")
        ready = self.bring_up(bus, lambda: bus.send(STATE_ID, self.state(0))) > 0
        answers: list[list[Any] | None] = []
        stale_frames = 0
        for i in range(1, n + 1):
            if i % 10 == 1:
                bus.send(COMMAND_ID, self.command(i // 10, controller))
            bus.send(STATE_ID, self.state(i))
            self.tick(bus, i)
            sig = bus.wait_for(lambda s: not s["StaleInput"], 2.0)
            stale_frames = sum(1 for s in bus.torque if s["StaleInput"])
            if sig is None:
                answers.append(None)
                continue
            answers.append([sig["AnsweredSample"], sig["Torque"], int(sig["ActiveController"])])
        bus.close()
        self.finish(
            name,
            proc,
            stats,
            stop=True,
            answers=answers,
            stale_frames=stale_frames,
            decode_errors=bus.decode_errors,
            n=n,
            ready=ready,
        )

    def rejected_and_foreign(self) -> None:
        """Rejected state frames never count as fresh and never tick (only the SilTick does); frames
        the kernel filter stops never reach the process; controller error frames are counted by
        kind; forged SilTicks (bad CRC, repeated, ahead, right counter but wrong Tick) step nothing and
        do not disturb the real ones. Every tick of this run is the hello or one the driver's ticks
        caused."""
        name = "rejected"
        bus = Torque()
        proc, stats = self.start("float", name, "--mode", "lockstep", "--stale-ms", str(STALE_MS_LONG))
        ready = self.bring_up(bus, lambda: bus.send(STATE_ID, self.state(0)))
        in_order = 0
        for i in range(1, REJECT_VALID + 1):
            good = self.state(i)
            bus.send(STATE_ID, bytes([good[0] ^ 0xFF]) + good[1:])  # CRC
            bus.send(STATE_ID, self.state(i - 1))  # the previous frame again: repeated counter
            bus.send(STATE_ID, good[:5])  # DLC 5: length
            bus.send(0x123, good)  # a foreign ID
            bus.send(STATE_ID, good, extended=True)  # our ID as an extended frame
            bus.send(STATE_ID, b"", is_remote_frame=True, dlc=8)  # a remote frame
            bus.send(0x7FF, good)
            bus.send(STATE_ID, good)
            # forged ticks before the real one: a bad CRC, the last tick again, a tick ahead
            tick = self.codec.encode("SilTick", {"Tick": i % 4096}, i % 16)
            bus.send(TICK_ID, bytes([tick[0] ^ 0x5A]) + tick[1:])
            bus.send(TICK_ID, self.codec.encode("SilTick", {"Tick": (i - 1) % 4096}, (i - 1) % 16))
            bus.send(TICK_ID, self.codec.encode("SilTick", {"Tick": (i + 1) % 4096}, (i + 1) % 16))
            bus.send(TICK_ID, self.codec.encode("SilTick", {"Tick": (i + 7) % 4096}, i % 16))
            self.tick(bus, i)
            # the next torque frame answers this good frame: none answered the rejected ones
            sig = bus.next(2.0)
            if sig is not None and not sig["StaleInput"] and sig["AnsweredSample"] == i:
                in_order += 1
        errors = 0
        for kind, count in ERROR_FRAMES.items():
            for _ in range(count):
                # linux/can/error.h: CAN_ERR_CRTL 0x4 (data[1]: RX_WARNING 0x04, RX_PASSIVE 0x10),
                # CAN_ERR_BUSOFF 0x40, CAN_ERR_PROT 0x8 (data[2]: STUFF 0x04)
                cls, data = {
                    "warning": (0x4, b"\0\x04" + bytes(6)),
                    "passive": (0x4, b"\0\x10" + bytes(6)),
                    "bus_off": (0x40, bytes(8)),
                    "protocol": (0x8, b"\0\0\x04" + bytes(5)),
                }[kind]
                bus.send(cls, data, is_error_frame=True)
                errors += 1
        # valid frames after them: through the same socket queue, and on to the status page 5
        last = None
        for i in range(REJECT_VALID + 1, REJECT_VALID + 1 + REJECT_TAIL):
            bus.send(STATE_ID, self.state(i))
            self.tick(bus, i)
            last = bus.wait_for(lambda s: not s["StaleInput"], 2.0)
        bus.drain(0.2)
        bus.close()
        self.finish(
            name,
            proc,
            stats,
            stop=True,
            bring_up_sends=ready,
            in_order=in_order,
            last_answered=None if last is None else last["AnsweredSample"],
            error_frames_sent=errors,
            torque_frames=len(bus.torque),
            status_pages=bus.status_pages,
        )

    def realtime_plant(self) -> None:
        """Real time with a plant stand-in on its own 10 ms schedule: the firmware ticks on each
        accepted state frame and answers it."""
        name = "realtime_plant"
        proc, stats = self.start("float", name, "--mode", "realtime")
        bus = Torque()
        ready = bus.wait_count(1, 10.0) >= 1  # its first (deadline) tick: the socket is bound
        t0 = time.monotonic() + 0.02
        for k in range(RT_PLANT_SAMPLES):
            if k % 10 == 0:
                bus.send(COMMAND_ID, self.command(k // 10, 2))
            delay = t0 + k * 0.01 - time.monotonic()
            if delay > 0:
                time.sleep(delay)  # the plant's own clock
            bus.send(STATE_ID, self.state(k + 1))
            while bus.next(0.0) is not None:  # what came meanwhile, without waiting
                pass
        bus.wait_for(lambda s: s["AnsweredSample"] == RT_PLANT_SAMPLES and not s["StaleInput"], 1.0)
        proc.send_signal(signal.SIGTERM)
        proc.wait(30)
        bus.drain(0.3)  # python-can's socket queued the answers meanwhile; the firmware has stopped
        bus.close()
        fresh = [s for s in bus.torque if not s["StaleInput"]]
        answered = [int(s["AnsweredSample"]) for s in fresh]
        self.finish(
            name,
            proc,
            stats,
            stop=True,
            ready=ready,
            fresh_torque=len(fresh),
            answered=answered,
            torque_frames=len(bus.torque),
            decode_errors=bus.decode_errors,
        )

    def flood(self) -> None:
        """Real time, no plant, while cangen floods our state ID and random IDs at full rate: the
        step keeps its count of ticks, and the receive work per tick stays within --rx-budget."""
        name = "flood"
        floods = [
            subprocess.Popen(
                ["cangen", "vcan0", "-g", "0", "-L", "8", "-D", "r", "-I", f"{STATE_ID:03X}"],
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            ),
            subprocess.Popen(
                ["cangen", "vcan0", "-g", "0", "-L", "8", "-D", "r", "-I", "r"],
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            ),
        ]
        try:
            proc, stats = self.start(
                "float",
                name,
                "--mode",
                "realtime",
                "--cycles",
                str(FLOOD_CYCLES),
                "--rx-budget",
                str(FLOOD_BUDGET),
            )
            self.finish(name, proc, stats)
        finally:
            for f in floods:
                f.send_signal(signal.SIGINT)
                f.wait(10)

    def flooded(self, flood_id: int) -> None:
        """While cangen floods one of our receive IDs at full rate: lock-step (per sample a command, a
        state frame and the tick, each answered before the next), then real time with --rx-budget
        FLOOD_RT_BUDGET (per sample a command and a state frame, then three of the firmware's
        ticks). The other ID has its own socket and queue, so none of its frames is lost to the
        flood (in real time the flood overflows its own queue: FLOOD_RT_BUDGET frames a tick are
        read of it)."""
        import can

        name = f"flood_{flood_id:03x}"
        flood = subprocess.Popen(
            ["cangen", "vcan0", "-g", "0", "-L", "8", "-D", "r", "-I", f"{flood_id:03X}"],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            seen = can.Bus(
                channel="vcan0", interface="socketcan", can_filters=[{"can_id": flood_id, "can_mask": 0x7FF}]
            )
            flooding = seen.recv(10.0) is not None  # the flood is on the bus before the firmware starts
            seen.shutdown()
            bus = Torque()
            proc, stats = self.start("float", f"{name}_lockstep", "--mode", "lockstep", "--stale-ms", "5000")
            ready = self.bring_up(bus, lambda: bus.send(STATE_ID, self.state(0)))
            answered = 0
            for i in range(1, FLOOD_SAMPLES + 1):
                bus.send(COMMAND_ID, self.command(i, 1))
                bus.send(STATE_ID, self.state(i))
                self.tick(bus, i)
                answered += bus.next(5.0) is not None  # the tick's torque frame (stale or not)
            bus.close()
            self.finish(
                f"{name}_lockstep", proc, stats, stop=True, ready=ready, flooding=flooding, answered=answered
            )

            proc, stats = self.start(
                "float", f"{name}_realtime", "--mode", "realtime", "--rx-budget", str(FLOOD_RT_BUDGET)
            )
            bus = Torque()
            ready = bus.wait_count(1, 10.0) >= 1  # its first (deadline) tick: the sockets are bound
            for k in range(FLOOD_SAMPLES):
                while bus.next(0.0) is not None:  # what came meanwhile, without waiting
                    pass
                bus.send(COMMAND_ID, self.command(k + 1, 2))
                bus.send(STATE_ID, self.state(k + 1))
                # three ticks later (the first may have been on its way): the firmware has read
                # both frames (it reads every socket with budget left between two ticks), so no
                # more than three of either ID are ever queued, whatever the load
                bus.wait_count(len(bus.torque) + 3, 5.0)
            proc.send_signal(signal.SIGTERM)
            proc.wait(30)
            bus.close()
            self.finish(f"{name}_realtime", proc, stats, ready=ready, flooding=flooding)
        finally:
            flood.send_signal(signal.SIGINT)
            flood.wait(10)

    def realtime_cycles(self) -> None:
        proc, stats = self.start("float", "realtime_cycles", "--mode", "realtime", "--cycles", "50")
        self.finish("realtime_cycles", proc, stats)

    def realtime_sigint(self) -> None:
        proc, stats = self.start("fixed", "realtime_sigint", "--mode", "realtime")
        bus = Torque()
        seen = bus.wait_count(30, 20.0)  # 30 ticks happened
        bus.close()
        proc.send_signal(signal.SIGINT)
        self.finish("realtime_sigint", proc, stats, seen_before_signal=seen)

    def iface_down(self) -> None:
        proc, stats = self.start("float", "iface_down", "--mode", "realtime", iface="vcan1")
        bus = Torque("vcan1")
        seen = bus.wait_count(10, 20.0)
        bus.close()
        subprocess.run(["ip", "link", "set", "vcan1", "down"], check=True)
        self.finish("iface_down", proc, stats, seen_before_down=seen)

    def misc(self) -> None:
        proc, stats = self.start(
            "float", "silent", "--mode", "lockstep", "--idle-timeout-s", "1", "--stale-ms", "20"
        )
        self.finish("silent", proc, stats)
        proc, stats = self.start("float", "no_iface", "--mode", "lockstep", iface="nosuch0")
        self.finish("no_iface", proc, stats)
        proc, stats = self.start("float", "bad_mode", "--mode", "sideways")
        self.finish("bad_mode", proc, stats)

    def run_all(self) -> dict[str, Any]:
        scenarios: list[tuple[str, Callable[[], None]]] = [
            ("lockstep float", lambda: self.lockstep("float")),
            ("lockstep fixed", lambda: self.lockstep("fixed")),
            ("rejected and foreign frames", self.rejected_and_foreign),
            ("real time, 50 cycles", self.realtime_cycles),
            ("real time, SIGINT", self.realtime_sigint),
            ("real time with a plant", self.realtime_plant),
            ("real time under a flood", self.flood),
            ("a flood at 0x020", lambda: self.flooded(STATE_ID)),
            ("a flood at 0x030", lambda: self.flooded(COMMAND_ID)),
            ("interface down", self.iface_down),
            ("silent plant, bad usage", self.misc),
        ]
        for label, run in scenarios:
            t0 = time.monotonic()
            run()
            print(f"linux_port_driver: {label}: {time.monotonic() - t0:.1f} s", file=sys.stderr, flush=True)
        return self.results


def main(argv: list[str]) -> int:
    build, out = Path(argv[1]), Path(argv[2])
    results = Driver(build, out).run_all()
    (out / "results.json").write_text(json.dumps(results))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
