"""The plant runner: the gear plant on one side of a SocketCAN bus, the firmware on the other.

Two modes (both over python-can's socketcan interface; ``can.Bus`` opens and configures the raw
socket, the hot path then uses that socket directly with preallocated ``struct can_frame`` bytes,
because python-can's ``Message`` round trip costs several times the bus's own latency):

* **lock-step** (deterministic, as fast as the bus allows): for each sample k the plant sends the
  command frame when due, the state frame (SampleCounter = k mod 4096), the fault injector's frames,
  then the SIL tick (SilTick, Tick = k mod 4096), on which the firmware steps once; it waits at most
  ``timeout_s`` for the first torque frame after its tick's echo (the answer), gives what the
  actuator side's supervision lets through to the actuator as arriving at ``apply_offset`` inside
  the sample (the actuator's timing is simulated, so the result does not depend on the bus's
  latency), and advances the plant one sample.
* **real-time**: samples start on an absolute CLOCK_MONOTONIC schedule (clock_nanosleep with
  TIMER_ABSTIME, period 10 ms = 0.01 tau, so one tau unit is one second); at each tick the runner
  drains the socket, gives every torque frame to the actuator at the instant the kernel received
  it (the SO_TIMESTAMPNS receive timestamp, which python-can's ``Message.timestamp`` is too),
  integrates the sample that just ended, and sends the next state frame.

The runner is also the host: it sends GearCommand (controller, enable, reference) every 10 samples;
the firmware keeps the torque at 0 while that frame is missing, and ``Enable`` turns 1 at the engage
time. The host's reaction to the actuator side (``host_reaction``): while the actuator side's
supervision of the torque frames is not OK, Enable is 0, and the frame that disengages goes at once
(event-triggered) rather than at the next 100 ms slot; Enable is 1 again at the first slot after
the actuator side is OK, and the firmware enters the controller from cleared memory. Without it, a
GPC that cannot see that its torque is not applied winds up against the idle actuator (its
incremental model ramps the torque to the limit in a few samples) and kicks the plant when the
actuator follows again.

Every frame the socket sees (our own state and command frames come back with their kernel
timestamps, CAN_RAW_RECV_OWN_MSGS) goes to the frame log; each sample to the trace CSV. Failures
(no interface, the firmware silent, the interface going down) raise :class:`RunError` with a
one-line message after the logs so far have been closed, complete and readable.
"""

from __future__ import annotations

import gc
import json
import math
import os
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cantools
import numpy as np

from sil.analysis.trace import TraceWriter, percentiles, write_json
from sil.bus import RunError
from sil.bus.faults import Fault, Injector
from sil.bus.firmware import Firmware
from sil.bus.framelog import FrameLog
from sil.bus.socket import ANC_SIZE, FRAME, MSG_CONFIRM, TIMESPEC, FrameBus, Node, RawBus, sleep_until_ns
from sil.bus.supervisor import DriverConfig, TorqueSupervisor
from sil.contract.dbc import decode_signals, to_counts
from sil.contract.e2e import Cause, Channel, Supervision
from sil.contract.hot import HotCodec
from sil.errors import ParameterError, check_choice, check_int, check_range
from sil.model.plant import SAMPLE_TIME
from sil.model.plant_side import PlantSide
from sil.scenario import COMMAND_EVERY, CONTROLLERS, Scenario

PERIOD_NS = 10_000_000  # real-time mode: one sample of 0.01 tau in 10 ms
#: Lock-step: an answer naming one of our state frames of the last this many samples answers a late
#: frame of ours (a delay fault); any other is an answer to a frame the plant never sent.
#: The payloads the injector's node sent at the plant side's receive IDs in one sample.
Forged = set[bytes] | frozenset[bytes]
NO_FORGERIES: frozenset[bytes] = frozenset()
LATE_SAMPLES = 64
MODES = ("lockstep", "realtime")


@dataclass(frozen=True)
class RunConfig(Scenario):
    """A scenario and how it runs on the bus. Times in tau units unless the name says otherwise."""

    mode: str = "lockstep"
    iface: str = "vcan0"
    #: Lock-step: wait for the firmware's answer to a tick at most this long (wall seconds).
    timeout_s: float = 2.0
    #: Real time: stop the state frames here (the safe-state test).
    stop_sending_at: float | None = None
    progress: bool = True
    #: The actuator driver's supervision of torque frames (sil/bus/supervisor.py).
    driver: DriverConfig = field(default_factory=DriverConfig)
    #: Lock-step: faults to inject (sil/bus/faults.py), drawn from ``fault_seed``.
    faults: tuple[Fault, ...] = ()
    fault_seed: int = 0
    #: Real time: frames read per tick at most (bounded receive work under a flood).
    rx_budget: int = 32
    #: The host disengages the controller while the actuator side's supervision is not OK (module
    #: docstring): a controller must not integrate against an actuator that does not follow it.
    host_reaction: bool = True
    #: Real time: the plant runner's SCHED_FIFO priority (0: SCHED_OTHER). Below gear_fw's 80: the
    #: plant is the rig's real-time side too, and a flood's sender must not take its processor.
    rt_priority: int = 70

    def __post_init__(self) -> None:
        super().__post_init__()
        check_choice("mode", self.mode, MODES)
        check_range("timeout_s", self.timeout_s, 0.001, 600.0)
        if self.stop_sending_at is not None:
            check_range("stop_sending_at", self.stop_sending_at, 0.0, self.duration)
        check_int("fault_seed", self.fault_seed, 0, 2**63)
        check_int("rx_budget", self.rx_budget, 1, 100000)
        check_int("rt_priority", self.rt_priority, 0, 99)
        if self.faults and self.mode != "lockstep":
            raise ParameterError(
                "faults are injected in lock-step runs only (real-time floods: bench_flood)", "faults"
            )


# ---------------------------------------------------------------- the run


@dataclass
class RunResult:
    """What a run leaves besides its files."""

    samples: int
    wall_s: float
    loop_s: float
    counts: dict[str, int]
    latency_us: dict[str, float]
    wake_us: dict[str, float]
    firmware: dict[str, Any]
    driver: dict[str, Any]
    faults: dict[str, Any]
    error: str | None = None


class Runner:
    """Runs one configuration and writes ``trace.csv``, ``frames.log``, ``frames.blf``, ``run.json``."""

    def __init__(
        self,
        cfg: RunConfig,
        out: Path,
        firmware: Firmware | None,
        *,
        uml: bool = False,
        bus_factory: Callable[[list[int]], FrameBus] | None = None,
        node_factory: Callable[[], Node] | None = None,
    ) -> None:
        self.cfg = cfg
        #: Lock-step on another link than SocketCAN (a PIL target's SLCAN link, sil/bus/pil.py): makes
        #: the bus from the IDs to receive (our own frames of those IDs echoed); ``node_factory``:
        #: the fault injector's second node on that link.
        self.bus_factory = bus_factory
        self.node_factory = node_factory
        self.uml = uml
        self.out = out
        self.firmware = firmware
        self.codec = HotCodec()
        if not cfg.timing.lockstep:
            raise RunError("the bus runner has no jitter or loss model (the batch kernel's: sil/batch.py)")
        self.plant = PlantSide(cfg.plant, cfg.integrator, cfg.actuator, (cfg.x0, cfg.y0))
        self.driver = TorqueSupervisor(cfg.driver, self.codec)
        self.status_channel = Channel(self.codec.status.data_id, timeout_steps=10**4)
        self.injector = Injector(cfg.faults, self.codec, cfg.fault_seed) if cfg.faults else None
        self.counts: dict[str, int] = {
            "state_sent": 0,
            "command_sent": 0,
            "ticks_sent": 0,
            "torque_frames": 0,
            "torque_answered": 0,
            "torque_stale_input": 0,
            "torque_fault": 0,
            "foreign_answers": 0,
            "late_answers": 0,
            "forged_applied": 0,
            "forged_accepted": 0,
            "forged_accepted_at_reset": 0,
            "forged_status_accepted": 0,
            "status_frames": 0,
            "status_rejected": 0,
            "plant_clamped": 0,
            "deadline_misses": 0,
            "rx_dropped": 0,
            "send_failed": 0,
            "firmware_restarts": 0,
            "host_disengaged": 0,
            "host_engaged": 0,
        }
        self.events: list[dict[str, Any]] = []
        #: With faults, per sample: the answer's ActiveController and StaleInput (-1: no answer), the
        #: actuator side's supervision state, whether it accepted a frame in the sample and the torque
        #: it applies (counts); timeline.csv.
        self.timeline: list[tuple[int, int, int, int, int, int]] = []
        self.status_frames: list[tuple[float, bytes]] = []
        self._cmd_counter = 0
        self._cmd_seq = 0
        self._enabled = False  # the Enable of the last GearCommand sent
        self._scheduled = False  # whether the engage time had come at the last GearCommand
        self.sched = "SCHED_OTHER"  # the real-time loop's policy (run.json)
        self._tick_counter = 0
        self._log: FrameLog | None = None
        self._fw_dead = False
        self._bus_down = False

    # -- frames out and in

    def _command(self, k: int, enable: bool) -> bytes:
        c = self.codec
        data = c.command.pack_raw(
            {
                "AliveCounter": self._cmd_counter,
                "Controller": CONTROLLERS[self.cfg.controller],
                "Enable": int(enable),
                "Reference": to_counts(self.cfg.reference_at(k * SAMPLE_TIME), c.reference_scale),
                "CommandSequence": self._cmd_seq,
            }
        )
        self._cmd_counter = (self._cmd_counter + 1) % 16
        self._cmd_seq = (self._cmd_seq + 1) % 4096
        return data

    def _host_enable(self, k: int, engage_k: int) -> bool | None:
        """The host's GearCommand at sample k: its Enable, or None when no frame is due. Every
        COMMAND_EVERY samples; with ``host_reaction``, Enable is 0 while the actuator side is not
        OK, and when the actuator side's state changes that, the frame goes at once (module
        docstring). The schedule alone (the engage time) changes Enable only at a slot."""
        scheduled = k >= engage_k
        want = scheduled
        if self.cfg.host_reaction and self.driver.channel.state is not Supervision.OK:
            want = False
        event = want != self._enabled and scheduled == self._scheduled
        if not (k % COMMAND_EVERY == 0 or event):
            return None
        if event:
            self.counts["host_disengaged" if not want else "host_engaged"] += 1
            what = "engaged again: actuator side OK" if want else "disengaged: actuator side not OK"
            self._event("host", what, k)
        self._enabled, self._scheduled = want, scheduled
        return want

    def _send(self, bus: Node, can_id: int, data: bytes, log: bool = True) -> bool:
        """Send and log one frame (``log``: False for a frame our receive socket logs, as it gets the
        second node's frames at the IDs it listens to); False when the send failed while the bus is
        down (a fault)."""
        try:
            bus.send(can_id, data)
        except RunError:
            if self._bus_down:
                self.counts["send_failed"] += 1
                return False
            raise
        if log and self._log is not None:
            self._log.add(time.time(), can_id, data, False)
        return True

    def _status_rx(self, ts: float, data: bytes, forged: Forged) -> None:
        """A status frame through the one E2E receiver: only accepted pages are kept (``forged``:
        the payloads the injector's node sent at our IDs this sample, for the count of forgeries
        let through)."""
        self.counts["status_frames"] += 1
        ch = self.status_channel
        if ch.e2e(data) is Cause.NONE:
            ch.accept()
            self.status_frames.append((ts, data))
            if data in forged:
                self.counts["forged_status_accepted"] += 1
        else:
            self.counts["status_rejected"] += 1

    def _torque_rx(self, data: bytes, t_arrival: float, forged: Forged) -> None:
        """A torque frame through the actuator driver's supervision; applied if the driver says so."""
        self.counts["torque_frames"] += 1
        # for the forgery counts only (an injector's sample): a LOST channel, where any counter passes
        at_reset = bool(forged) and self.driver.channel.monitor.last is None
        cause, _, out = self.driver.frame(data)
        if cause is Cause.NONE and data in forged:
            self.counts["forged_accepted"] += 1
            self.counts["forged_accepted_at_reset"] += int(at_reset)
        if out is not None:
            self.plant.command(t_arrival, out * self.codec.u_scale)
            if out and data in forged:
                self.counts["forged_applied"] += 1

    def run(self, on_progress: Callable[[int], None] | None = None) -> RunResult:
        self.out.mkdir(parents=True, exist_ok=True)
        cfg = self.cfg
        (self.out / "config.json").write_text(json.dumps(cfg.as_dict(), indent=2, default=str) + "\n")
        trace = TraceWriter(self.out / "trace.csv")
        log: FrameLog | None = None
        bus: FrameBus | None = None
        node: Node | None = None
        error: str | None = None
        t_start = time.monotonic()
        loop_s = 0.0
        latencies: list[float] = []
        wakes: list[float] = []
        fw_stats: dict[str, Any] = {}
        bar = None
        try:
            c = self.codec
            if cfg.mode == "lockstep":
                # our tick echoed (it delimits a sample), the firmware's frames; nothing else
                ids = [c.torque.frame_id, c.status_id, c.tick.frame_id]
                bus = self.bus_factory(ids) if self.bus_factory else RawBus(cfg.iface, ids, own=True)
            else:
                # the firmware's frames only, a small queue: a flood is dropped by the kernel
                bus = RawBus(cfg.iface, [c.torque.frame_id, c.status_id], own=False, rcvbuf=4096)
            if self.injector is not None:
                # the second node the forgeries come from
                node = self.node_factory() if self.node_factory else RawBus(cfg.iface, [], own=False)
            # Real time: write the log a few frames at a time (a 4096-frame batch costs about
            # 0.1 s of CPU, several periods); lock-step: large batches, for throughput.
            log = FrameLog(
                self.out / "frames.log",
                self.out / "frames.blf",
                cfg.iface,
                flush_every=16 if cfg.mode == "realtime" else 4096,
            )
            self._log = log
            if self.firmware is not None:
                self.firmware.start()
                self._wait_ready(bus, log)
            if cfg.progress and (sys.stderr.isatty() or os.environ.get("GEAR_PROGRESS") == "1"):
                from tqdm import tqdm

                bar = tqdm(
                    total=cfg.samples, unit="sample", unit_scale=True, desc=f"{cfg.controller} {cfg.mode}"
                )
            t_loop = time.monotonic()
            gc.disable()  # no collector pauses inside the loop (it allocates no cycles)
            try:
                if cfg.mode == "lockstep":
                    self._lockstep(bus, node, log, trace, latencies, bar)
                else:
                    assert isinstance(bus, RawBus)
                    self.sched = self._real_time_priority()
                    try:
                        self._realtime(bus, log, trace, latencies, wakes, bar)
                    finally:
                        if self.sched != "SCHED_OTHER":
                            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            finally:
                gc.enable()
                loop_s = time.monotonic() - t_loop
        except RunError as exc:
            error = str(exc)
        except KeyboardInterrupt:
            error = "interrupted"
        finally:
            if bar is not None:
                bar.close()
            if self._bus_down:
                self._set_link(True)
            if self.firmware is not None:
                fw_stats = self.firmware.stop()
            if bus is not None and log is not None:
                self._drain(bus, log, 0.05)
            trace.close()
            if self.timeline:
                self._write_timeline()
            if log is not None:
                log.close()
            for b in (bus, node):
                if b is not None:
                    b.close()
        result = RunResult(
            samples=trace.rows,
            wall_s=time.monotonic() - t_start,
            loop_s=loop_s,
            counts=self.counts,
            latency_us=percentiles(np.asarray(latencies, dtype=float)),
            wake_us=percentiles(np.asarray(wakes, dtype=float)),
            firmware=fw_stats,
            driver=self.driver.summary(),
            faults=self._fault_summary(),
            error=error,
        )
        write_json(
            self.out / "run.json",
            {
                "config": cfg.as_dict(),
                **asdict(result),
                "status": self._status(),
                "status_channel": self.status_channel.summary(),
                "events": self.events,
                "uml": self.uml,
                "sched": self.sched,
            },
        )
        if error is not None:
            raise RunError(error)
        return result

    def _write_timeline(self) -> None:
        with (self.out / "timeline.csv").open("w") as f:
            f.write("sample,answer_mode,answer_stale,driver_state,driver_fresh,driver_applied_raw\n")
            f.writelines(",".join(map(str, row)) + "\n" for row in self.timeline)

    def _fault_summary(self) -> dict[str, Any]:
        inj = self.injector
        if inj is None:
            return {}
        return {"injected": dict(inj.counts), "seed": inj.seed}

    def _status(self) -> dict[str, Any]:
        """The last accepted GearStatus page of each kind, decoded with cantools."""
        pages: dict[str, Any] = {}
        msg = self.codec.db.get_message_by_frame_id(self.codec.status_id)
        for _, data in self.status_frames[-12:]:
            try:
                sig = decode_signals(msg, data)
            except (ValueError, KeyError, cantools.database.DecodeError):
                continue
            pages[f"page{int(sig['Page'])}"] = {k: float(v) for k, v in sig.items() if k not in ("CRC",)}
        return pages

    def _wait_ready(self, bus: FrameBus, log: FrameLog, timeout_s: float = 10.0) -> None:
        """Wait for the firmware's hello (its first torque frame: in lock-step it steps once by itself
        when it starts, in real time it ticks), so that no frame is sent before its socket is bound."""
        assert self.firmware is not None
        bus.settimeout(0.05)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            got = bus.recv()
            if got is None:
                self.firmware.check_alive()
                continue
            can_id, data, ts, own = got
            log.add(ts, can_id, data, not own)
            if can_id == self.codec.status_id and not own:
                self._status_rx(ts, data, NO_FORGERIES)
            if can_id == self.codec.torque.frame_id and not own:
                return
        self.firmware.check_alive()
        raise RunError(f"the firmware sent no frame on {bus.iface} within {timeout_s:g} s of its start")

    def _drain(self, bus: FrameBus, log: FrameLog, wait_s: float) -> None:
        """Log what is still queued (frames that arrived after the last sample): until the bus has
        been quiet for ``wait_s``, or for at most 20 x ``wait_s`` in all (a flood that goes on after
        the run must not keep it from ending)."""
        end = time.monotonic() + 20 * wait_s
        try:
            bus.settimeout(wait_s)
            while time.monotonic() < end and (got := bus.recv()) is not None:
                can_id, data, ts, own = got
                log.add(ts, can_id, data, not own)
                if can_id == self.codec.status_id and not own:
                    self._status_rx(ts, data, NO_FORGERIES)
        except RunError:
            pass

    # -- fault events

    def _set_link(self, up: bool) -> None:
        subprocess.run(["ip", "link", "set", self.cfg.iface, "up" if up else "down"], check=False)
        self._bus_down = not up

    def _event(self, kind: str, what: str, k: int) -> None:
        self.events.append({"sample": k, "tau": k * SAMPLE_TIME, "kind": kind, "what": what})

    def _events(self, k: int, bus: FrameBus) -> None:
        inj = self.injector
        assert inj is not None
        fw = self.firmware
        ev = inj.event("kill_firmware", k)
        if ev == "start" and fw is not None and fw.proc is not None:
            status = fw.kill()
            self._fw_dead = True
            self._event("kill_firmware", f"killed (status {status})", k)
        elif ev == "end":
            self._restart_firmware(bus, k)
        if inj.event("hang_firmware", k) == "start" and fw is not None and fw.proc is not None:
            fw.hang()
            self._event("hang_firmware", "stopped (SIGSTOP)", k)
        ev = inj.event("bus_down", k)
        if ev == "start":
            self._set_link(False)
            self._event("bus_down", "down", k)
        elif ev == "end":
            self._set_link(True)
            self._event("bus_down", "up", k)
            if fw is not None and fw.ended:
                assert fw.proc is not None
                self._event("bus_down", f"the firmware had ended (status {fw.proc.returncode})", k)
                self._restart_firmware(bus, k)
        if fw is not None and fw.ended and not self._fw_dead:
            self._firmware_ended(k)

    def _firmware_ended(self, k: int) -> None:
        """The firmware process ended without a kill_firmware: while the bus is down that is its
        documented reaction (exit 4) and it is restarted when the bus is up; otherwise the run ends."""
        fw = self.firmware
        assert fw is not None and fw.proc is not None
        what = f"ended by itself (status {fw.proc.returncode})"
        self._event("firmware", what, k)
        if not self._bus_down:
            raise RunError(
                f"the firmware process {fw.binary.name} {what} at sample {k} (tau {k * SAMPLE_TIME:.2f}); "
                f"its output is in {fw.log_path or 'the console'}"
            )
        self._fw_dead = True

    def _restart_firmware(self, bus: FrameBus, k: int) -> None:
        fw = self.firmware
        if fw is None or self._log is None:
            return
        fw.start()
        self._wait_ready(bus, self._log)
        self._fw_dead = False
        self.counts["firmware_restarts"] += 1
        self._event("firmware", "restarted", k)

    # -- lock-step

    def _lockstep(
        self,
        bus: FrameBus,
        node: Node | None,
        log: FrameLog,
        trace: TraceWriter,
        lat: list[float],
        bar: Any,
    ) -> None:
        """One sample per exchange: our command (every 10 samples) and state frame, the injector's
        forgeries, then the SIL tick, on which the firmware steps once; its answer is the first torque
        frame after our tick's echo. The firmware's timing does not matter, so a run is
        deterministic whatever the injector does."""
        cfg, c, plant, driver, inj = self.cfg, self.codec, self.plant, self.driver, self.injector
        state_id, command_id, torque_id, status_id = (
            c.state.frame_id,
            c.command.frame_id,
            c.torque.frame_id,
            c.status_id,
        )
        tick_id = c.tick.frame_id
        listened = (torque_id, status_id, tick_id)  # our receive socket gets (and logs) these
        recvmsg = bus.recvmsg
        unpack = FRAME.unpack
        add = log.add
        counts = self.counts
        fw = self.firmware
        offset = cfg.apply_offset
        timeline = self.timeline
        bus.set_recv_timeout(cfg.timeout_s)
        n = cfg.samples
        engage_k = cfg.engage_sample
        for k in range(n):
            tau = k * SAMPLE_TIME
            t_arr = tau + offset
            if inj is not None:
                self._events(k, bus)
            # our frames of this sample, through the injector
            x, y = plant.x, plant.y
            if abs(x) > 5.0 or abs(y) > 5.0:
                counts["plant_clamped"] += 1
            out: list[tuple[int, bytes]] = []
            enable = self._host_enable(k, engage_k)
            if enable is not None:
                data = self._command(k, enable)
                out += [(command_id, d) for d in (inj.frame(k, "command", data) if inj else (data,))]
                counts["command_sent"] += 1
            if inj is None or not inj.stopped(k):
                xr, yr = c.state_raw(x, y)
                data = c.pack_state(k, xr, yr, k % c.sample_modulus)
                out += [(state_id, d) for d in (inj.frame(k, "state", data) if inj else (data,))]
                counts["state_sent"] += 1
                # the actuator side knows what the plant side sent, whatever the wire did to it
                driver.sent_state(k % c.sample_modulus)
            if inj is not None:
                out += [(command_id, d) for d in inj.due(k, "command")]
                out += [(state_id, d) for d in inj.due(k, "state")]
            t_state = math.nan
            for fid, d in out:
                if fid == state_id and math.isnan(t_state):
                    t_state = time.time()  # before the send: the answer may come within it
                self._send(bus, fid, d)
            forged: Forged = NO_FORGERIES
            if inj is not None and node is not None:
                mine: set[bytes] = set()  # this sample's payloads at the receivers' IDs
                for fid, d in inj.forgeries(k):
                    if self._send(node, fid, d, log=fid not in listened) and fid in (torque_id, status_id):
                        mine.add(d)
                forged = mine
                for d in inj.due(k, "torque"):
                    self._torque_rx(d, t_arr, forged)
            tick = c.pack_tick(self._tick_counter, k % c.sample_modulus)
            ticked = self._send(bus, tick_id, tick)
            self._tick_counter = (self._tick_counter + 1) % 16
            if inj is not None:
                inj.sent("tick", tick)
            counts["ticks_sent"] += 1
            # the answer: the first torque frame after our tick's echo
            answer: bytes | None = None
            t_rx = math.nan
            wait_answer = ticked and not self._fw_dead
            seen_tick = not ticked
            while not (seen_tick and (answer is not None or not wait_answer)):
                try:
                    raw, anc, flags, _ = recvmsg(16, ANC_SIZE)
                except (TimeoutError, BlockingIOError):
                    if fw is not None and fw.ended and not self._fw_dead:
                        self._firmware_ended(k)  # ends the run unless the bus is down
                        break
                    if self._bus_down:
                        break
                    bus.check_up()
                    raise RunError(
                        f"no answer to the tick of sample {k} (tau {tau:.2f}) within {cfg.timeout_s:g} s: "
                        "the firmware is silent"
                    ) from None
                except OSError as exc:
                    if self._bus_down:
                        break
                    raise RunError(
                        f"receiving on {cfg.iface} failed at sample {k}: {exc.strerror or exc}"
                    ) from None
                can_id, dlc, data = unpack(raw)
                data = data[:dlc]
                sec, nsec = TIMESPEC.unpack_from(anc[0][2]) if anc else (0, 0)
                ts = sec + nsec * 1e-9
                own = flags & MSG_CONFIRM
                if own:
                    if can_id == tick_id:
                        seen_tick = True
                    continue  # our own frames were logged when sent
                add(ts, can_id, data, True)
                if can_id == torque_id:
                    if seen_tick and answer is None:
                        answer, t_rx = data, ts
                    for d in inj.frame(k, "torque", data) if inj else (data,):
                        self._torque_rx(d, t_arr, forged)
                elif can_id == status_id:
                    for d in inj.frame(k, "status", data) if inj else (data,):
                        self._status_rx(ts, d, forged)
            u_cmd = math.nan
            lat_us = math.nan
            if answer is not None:
                tf = c.unpack_torque(answer)
                counts["torque_answered"] += 1
                counts["torque_fault"] += tf.fault
                counts["torque_stale_input"] += tf.stale_input
                if not tf.stale_input and tf.answered != k % c.sample_modulus:
                    # a late frame of ours (a delay fault), or one the plant never sent (a forgery)
                    late = (k - tf.answered) % c.sample_modulus <= LATE_SAMPLES
                    counts["late_answers" if late else "foreign_answers"] += 1
                u_cmd = tf.torque_raw * c.u_scale
                lat_us = (t_rx - t_state) * 1e6
                lat.append(lat_us)
            react = driver.step(tau)
            if react is not None:
                plant.command(t_arr, react * c.u_scale)
            if inj is not None:
                tf_mode = -1 if answer is None else int(tf.mode)
                tf_stale = -1 if answer is None else int(tf.stale_input)
                timeline.append(
                    (k, tf_mode, tf_stale, int(driver.channel.state), int(driver.fresh), driver.applied_raw)
                )
            u_mean = plant.advance(tau)
            trace.row(tau, x, y, u_cmd, u_mean, lat_us)
            if not plant.finite():
                raise RunError(f"the plant state became non-finite at sample {k}")
            if bar is not None and k % 1000 == 999:
                bar.update(1000)

    # -- real time

    def _real_time_priority(self) -> str:
        """SCHED_FIFO at cfg.rt_priority for this thread where permitted, else a message (as gear_fw
        does) and SCHED_OTHER; returns the policy in force, for run.json."""
        prio = self.cfg.rt_priority
        if prio == 0:
            return "SCHED_OTHER"
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
        except (PermissionError, OSError) as exc:
            print(
                f"gear-sil run: SCHED_FIFO {prio} not permitted ({exc.strerror}): SCHED_OTHER",
                file=sys.stderr,
            )
            return "SCHED_OTHER"
        return f"SCHED_FIFO {prio}"

    def _realtime(
        self, bus: RawBus, log: FrameLog, trace: TraceWriter, lat: list[float], wakes: list[float], bar: Any
    ) -> None:
        cfg, c, plant, driver = self.cfg, self.codec, self.plant, self.driver
        state_id, torque_id, status_id = c.state.frame_id, c.torque.frame_id, c.status_id
        mod = c.sample_modulus
        n = cfg.samples
        engage_k = cfg.engage_sample
        stop_k = n + 1 if cfg.stop_sending_at is None else int(round(cfg.stop_sending_at / SAMPLE_TIME))
        budget = cfg.rx_budget
        bus.sock.setblocking(False)
        # Kernel timestamps are CLOCK_REALTIME; the schedule is CLOCK_MONOTONIC.
        offs = []
        for _ in range(5):
            a = time.monotonic_ns()
            r = time.time_ns()
            b = time.monotonic_ns()
            offs.append((b - a, r - (a + b) // 2))
        real_minus_mono_ns = min(offs)[1]
        t0_ns = (time.monotonic_ns() // PERIOD_NS + 20) * PERIOD_NS  # start 0.2 s ahead, on a 10 ms grid
        t0_real = (t0_ns + real_minus_mono_ns) * 1e-9
        sent_ts: dict[int, float] = {}
        u_last = math.nan
        u_first_zero_after_stop = math.nan
        miss_bound_ns = PERIOD_NS  # a wake after the next release: that cycle is lost
        fw = self.firmware
        for k in range(n + 1):
            deadline = t0_ns + k * PERIOD_NS
            sleep_until_ns(deadline)
            late = time.monotonic_ns() - deadline
            wakes.append(late / 1000.0)
            if late > miss_bound_ns:
                self.counts["deadline_misses"] += 1
            # Drain at most the budget: every frame queued since the last tick, with its kernel
            # receive time; what a flood queues beyond it stays for the kernel to drop.
            u_cmd_sample = math.nan
            for _ in range(budget):
                got = bus.recv()
                if got is None:
                    break
                can_id, data, ts, _own = got
                log.add(ts, can_id, data, True)
                if can_id == torque_id:
                    tau_arr = (ts - t0_real) / (PERIOD_NS * 1e-9) * SAMPLE_TIME
                    self._torque_rx(data, tau_arr, NO_FORGERIES)
                    tf = c.unpack_torque(data)
                    if tf.crc_ok:
                        u_cmd_sample = tf.torque_raw * c.u_scale
                        if tf.stale_input:
                            self.counts["torque_stale_input"] += 1
                        if tf.answered in sent_ts:
                            lat.append((ts - sent_ts.pop(tf.answered)) * 1e6)
                            self.counts["torque_answered"] += 1
                        if k >= stop_k and tf.torque_raw == 0 and math.isnan(u_first_zero_after_stop):
                            u_first_zero_after_stop = tau_arr - stop_k * SAMPLE_TIME
                elif can_id == status_id:
                    self._status_rx(ts, data, NO_FORGERIES)
            else:
                self.counts["rx_dropped"] += 1  # the budget ran out: a flood
            if k > 0:
                tau = (k - 1) * SAMPLE_TIME
                react = driver.step(tau)
                if react is not None:
                    plant.command(tau + SAMPLE_TIME, react * c.u_scale)
                x, y = plant.x, plant.y
                u_mean = plant.advance(tau)
                if not math.isnan(u_cmd_sample):
                    u_last = u_cmd_sample
                trace.row(tau, x, y, u_last, u_mean, lat[-1] if lat else math.nan)
            if k == n:
                break
            enable = self._host_enable(k, engage_k)
            if enable is not None:
                self._send(bus, c.command.frame_id, self._command(k, enable))
                self.counts["command_sent"] += 1
            if k < stop_k:
                xr, yr = c.state_raw(plant.x, plant.y)
                data = c.pack_state(k, xr, yr, k % mod)
                sent_ts[k % mod] = time.time()  # before the send: the answer may come within it
                self._send(bus, state_id, data)
                driver.sent_state(k % mod)
                self.counts["state_sent"] += 1
            if fw is not None and k % 100 == 0:
                fw.check_alive()
            if bar is not None and k % 100 == 99:
                bar.update(100)
        # tau units are seconds in real time (0.01 tau per 10 ms).
        self.counts["safe_after_stop_us"] = (
            -1 if math.isnan(u_first_zero_after_stop) else int(u_first_zero_after_stop * 1e6)
        )
