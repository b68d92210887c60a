"""The plant runner: the gear plant on one side of a SocketCAN bus, the firmware on the other.

Two modes (both over python-can's socketcan interface; ``can.Bus`` opens and configures the raw
socket, the hot path then uses that socket directly with preallocated ``struct can_frame`` bytes,
because python-can's ``Message`` round trip costs several times the bus's own latency):

* **lock-step** (deterministic, as fast as the bus allows): for each sample k the plant sends the
  state frame (SampleCounter = k mod 4096), waits at most ``timeout_s`` for the torque frame whose
  AnsweredSample is k, gives it to the actuator as arriving at ``apply_offset`` inside the sample
  (the actuator's timing is simulated, so the result does not depend on the bus's latency), and
  advances the plant one sample.
* **real-time**: samples start on an absolute CLOCK_MONOTONIC schedule (clock_nanosleep with
  TIMER_ABSTIME, period 10 ms = 0.01 tau, so one tau unit is one second); at each tick the runner
  drains the socket, gives every torque frame to the actuator at the instant the kernel received
  it (the SO_TIMESTAMPNS receive timestamp, which python-can's ``Message.timestamp`` is too),
  integrates the sample that just ended, and sends the next state frame.

The runner also sends GearCommand (controller, enable, reference) every 10 samples: the firmware
keeps the torque at 0 while that frame is missing, and ``Enable`` turns 1 at the engage time.

Every frame the socket sees (our own state and command frames come back with their kernel
timestamps, CAN_RAW_RECV_OWN_MSGS) goes to the frame log; each sample to the trace CSV. Failures
(no interface, the firmware silent, the interface going down) raise :class:`RunError` with a
one-line message after the logs so far have been closed, complete and readable.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import json
import math
import os
import signal
import socket
import struct
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import can

from sil.actuator import Actuator, ActuatorParams
from sil.fastplant import FastPlant
from sil.framelog import FrameLog
from sil.frames import Contract
from sil.plant import SAMPLE_TIME, GearParams, IntegratorConfig, ParameterError, initial_state
from sil.trace import TraceWriter, percentiles, write_json

CONTROLLERS = {"off": 0, "gpc": 1, "smc": 2}
PERIOD_NS = 10_000_000  # real-time mode: one sample of 0.01 tau in 10 ms
CMD_EVERY = 10  # GearCommand every 10 samples (10 Hz in real time)

_FRAME = struct.Struct("=IB3x8s")  # struct can_frame
_TS = struct.Struct("@ll")  # struct timespec of SO_TIMESTAMPNS
_ANC_SIZE = socket.CMSG_SPACE(_TS.size)
_MSG_CONFIRM = 0x800  # recvmsg flag of our own frames echoed back (CAN_RAW_RECV_OWN_MSGS)


class RunError(RuntimeError):
    """A run could not go on; the message is one line for the user. Logs so far are closed."""


#: Controller settings that a run may change: the GPC's model delay d, control weight lambda (the
#: paper's alpha) and outer x gain, the SMC's reaching gain k and boundary layer phi.
TUNING_KEYS = ("gpc_d", "gpc_lambda", "gpc_x_gain", "smc_k", "smc_phi")


@dataclass(frozen=True)
class RunConfig:
    """What to run. Times are in tau units (0.01 = one sample) unless the name says otherwise."""

    controller: str = "gpc"
    numeric: str = "float"
    f_e: float = 30.0
    engage: float = 500.0
    duration: float = 1500.0
    mode: str = "lockstep"
    iface: str = "vcan0"
    actuator: ActuatorParams = field(default_factory=ActuatorParams)
    apply_offset: float = 0.0005  # lock-step: where in the sample the torque frame "arrives"
    reference: float = 0.0
    timeout_s: float = 2.0  # lock-step: wait for a torque frame at most this long (wall seconds)
    stop_sending_at: float | None = None  # real-time: stop the state frames here (safe-state test)
    integrator: IntegratorConfig = field(default_factory=IntegratorConfig)
    progress: bool = True
    # Controller tuning passed to the firmware (gear_fw --gpc-d ...) and to the offline replay;
    # keys from TUNING_KEYS, absent = the firmware's defaults (gear_ctrl_default_cfg).
    tuning: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.controller not in CONTROLLERS:
            raise ParameterError(f"controller must be one of off, gpc, smc, got {self.controller!r}")
        if self.numeric not in ("float", "fixed"):
            raise ParameterError(f"numeric must be float or fixed, got {self.numeric!r}")
        if self.mode not in ("lockstep", "realtime"):
            raise ParameterError(f"mode must be lockstep or realtime, got {self.mode!r}")
        GearParams(f_e=self.f_e)  # validates f_e
        for name in ("engage", "duration"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 1e6):
                raise ParameterError(f"{name} must be in [0, 1e6] tau, got {v!r}")
        if self.duration < SAMPLE_TIME:
            raise ParameterError(
                f"duration must be at least one sample ({SAMPLE_TIME}), got {self.duration!r}"
            )
        if not (math.isfinite(self.apply_offset) and 0.0 <= self.apply_offset < SAMPLE_TIME):
            raise ParameterError(f"apply_offset must be in [0, {SAMPLE_TIME}), got {self.apply_offset!r}")
        if not (math.isfinite(self.reference) and abs(self.reference) <= 5.0):
            raise ParameterError(f"reference must be in [-5, 5], got {self.reference!r}")
        if not (math.isfinite(self.timeout_s) and 0.001 <= self.timeout_s <= 600):
            raise ParameterError(f"timeout_s must be in [0.001, 600] s, got {self.timeout_s!r}")
        if self.stop_sending_at is not None and not 0.0 <= self.stop_sending_at <= self.duration:
            raise ParameterError(f"stop_sending_at must be in [0, duration], got {self.stop_sending_at!r}")
        for key, value in self.tuning.items():
            if key not in TUNING_KEYS:
                raise ParameterError(f"unknown controller tuning {key!r} (known: {', '.join(TUNING_KEYS)})")
            if not (math.isfinite(value) and value >= 0.0):
                raise ParameterError(f"{key} must be a finite number >= 0, got {value!r}")
            if key == "gpc_d" and value != int(value):
                raise ParameterError(f"gpc_d must be a whole number of samples, got {value!r}")

    def firmware_tuning_args(self) -> list[str]:
        """The tuning as gear_fw options (the firmware checks the ranges at init)."""
        out: list[str] = []
        for key, value in self.tuning.items():
            out += ["--" + key.replace("_", "-"), str(int(value)) if key == "gpc_d" else repr(float(value))]
        return out

    @property
    def samples(self) -> int:
        return int(round(self.duration / SAMPLE_TIME))

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["actuator"]["time_constant"] = self.actuator.time_constant
        return d


# ---------------------------------------------------------------- the firmware process


@dataclass
class Firmware:
    """The firmware process (firmware/port/linux): started before the run, stopped after it."""

    binary: Path
    argv: list[str]
    stats_path: Path | None = None
    log_path: Path | None = None
    proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        if not self.binary.is_file() or not os.access(self.binary, os.X_OK):
            raise RunError(f"firmware binary {self.binary} not found (build it: ./gear build)")
        out = self.log_path.open("wb") if self.log_path else subprocess.DEVNULL
        try:
            self.proc = subprocess.Popen(
                [str(self.binary), *self.argv], stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT
            )
        finally:
            if self.log_path:
                out.close()  # type: ignore[union-attr]

    def check_alive(self) -> None:
        if self.proc is not None and self.proc.poll() is not None:
            raise RunError(
                f"the firmware process {self.binary.name} exited early (status {self.proc.returncode})"
            )

    def stop(self) -> dict[str, Any]:
        """SIGTERM, wait, and return its stats JSON (empty when it wrote none)."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self.stats_path and self.stats_path.exists():
            try:
                return json.loads(self.stats_path.read_text())
            except (OSError, ValueError):
                return {"error": f"unreadable stats file {self.stats_path}"}
        return {}


# ---------------------------------------------------------------- the bus


class RawBus:
    """python-can's SocketcanBus for set-up; its raw socket for the hot path."""

    def __init__(self, iface: str, contract: Contract) -> None:
        ids = [
            contract.torque.frame_id,
            contract.state.frame_id,
            contract.command.frame_id,
            contract.status_id,
        ]
        try:
            self.bus = can.Bus(
                interface="socketcan",
                channel=iface,
                receive_own_messages=True,
                can_filters=[{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids],
            )
        except (OSError, can.CanError) as exc:
            raise RunError(
                f"cannot open CAN interface {iface}: {exc} (is vcan up? see sil/canenv.py)"
            ) from None
        self.sock: socket.socket = self.bus.socket  # type: ignore[attr-defined]
        self.iface = iface

    def send(self, can_id: int, data: bytes) -> None:
        try:
            self.sock.send(_FRAME.pack(can_id, 8, data))
        except OSError as exc:
            raise RunError(
                f"sending on {self.iface} failed: {exc.strerror or exc} (interface down?)"
            ) from None

    def recv(self) -> tuple[int, bytes, float, bool] | None:
        """(can_id, data, kernel timestamp [s, CLOCK_REALTIME], own frame) or None on timeout."""
        try:
            raw, anc, flags, _ = self.sock.recvmsg(16, _ANC_SIZE)
        except (TimeoutError, BlockingIOError):
            return None
        except OSError as exc:
            raise RunError(
                f"receiving on {self.iface} failed: {exc.strerror or exc} (interface down?)"
            ) from None
        can_id, dlc, data = _FRAME.unpack(raw)
        ts = 0.0
        for level, _kind, blob in anc:
            if level == socket.SOL_SOCKET:
                sec, nsec = _TS.unpack_from(blob)
                ts = sec + nsec * 1e-9
        return can_id & 0x7FF, data[:dlc], ts, bool(flags & _MSG_CONFIRM)

    def close(self) -> None:
        self.bus.shutdown()


# ---------------------------------------------------------------- absolute sleeps

_libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


_CLOCK_MONOTONIC = 1
_TIMER_ABSTIME = 1


def sleep_until_ns(deadline_ns: int) -> None:
    """clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME): wake at an absolute time, no drift."""
    ts = _Timespec(deadline_ns // 1_000_000_000, deadline_ns % 1_000_000_000)
    while _libc.clock_nanosleep(_CLOCK_MONOTONIC, _TIMER_ABSTIME, ctypes.byref(ts), None) == 4:  # EINTR
        pass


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
    error: str | None = None


class Runner:
    """Runs one configuration and writes ``trace.csv``, ``frames.log``, ``frames.blf``, ``run.json``."""

    def __init__(self, cfg: RunConfig, out: Path, firmware: Firmware | None, *, uml: bool = False) -> None:
        self.cfg = cfg
        self.uml = uml
        self.out = out
        self.firmware = firmware
        self.contract = Contract()
        self.plant = FastPlant(GearParams(f_e=cfg.f_e), cfg.integrator)
        self.actuator = Actuator(cfg.actuator)
        self.counts = {
            "state_sent": 0,
            "torque_frames": 0,
            "torque_answered": 0,
            "torque_bad_crc": 0,
            "torque_stale": 0,
            "torque_off_unnumbered": 0,
            "torque_fault": 0,
            "torque_stale_input": 0,
            "status_frames": 0,
            "command_sent": 0,
            "plant_clamped": 0,
            "deadline_misses": 0,
        }
        self.status_frames: list[tuple[float, bytes]] = []
        self._cmd_counter = 0

    # -- helpers

    def _send_command(self, bus: RawBus, enable: bool) -> None:
        data = self.contract.command.pack_raw(
            {
                "AliveCounter": self._cmd_counter,
                "Controller": CONTROLLERS[self.cfg.controller],
                "Enable": int(enable),
                "Reference": round(self.cfg.reference / self.contract.x_scale),
            }
        )
        self._cmd_counter = (self._cmd_counter + 1) % 16
        bus.send(self.contract.command.frame_id, data)
        self.counts["command_sent"] += 1

    def run(self, on_progress: Callable[[int], None] | None = None) -> RunResult:
        self.out.mkdir(parents=True, exist_ok=True)
        cfg = self.cfg
        (self.out / "config.json").write_text(json.dumps(cfg.as_dict(), indent=2, default=str) + "\n")
        trace = TraceWriter(self.out / "trace.csv")
        log: FrameLog | None = None
        bus: RawBus | None = None
        error: str | None = None
        t_start = time.monotonic()
        loop_s = 0.0
        latencies: list[float] = []
        wakes: list[float] = []
        fw_stats: dict[str, Any] = {}
        bar = None
        try:
            bus = RawBus(cfg.iface, self.contract)
            # Real time: write the log a few frames at a time (a 4096-frame batch costs about
            # 0.1 s of CPU, several periods); lock-step: large batches, for throughput.
            log = FrameLog(
                self.out / "frames.log",
                self.out / "frames.blf",
                cfg.iface,
                flush_every=16 if cfg.mode == "realtime" else 4096,
            )
            if self.firmware is not None:
                self.firmware.start()
                self._wait_ready(bus, log)
            if (
                cfg.progress
                and sys.stderr.isatty()
                or cfg.progress
                and os.environ.get("GEAR_PROGRESS") == "1"
            ):
                from tqdm import tqdm

                bar = tqdm(
                    total=cfg.samples, unit="sample", unit_scale=True, desc=f"{cfg.controller} {cfg.mode}"
                )
            t_loop = time.monotonic()
            gc.disable()  # no collector pauses inside the loop (it allocates no cycles)
            try:
                if cfg.mode == "lockstep":
                    self._lockstep(bus, log, trace, latencies, bar)
                else:
                    self._realtime(bus, log, trace, latencies, wakes, bar)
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
            if self.firmware is not None:
                fw_stats = self.firmware.stop()
            if bus is not None and log is not None:
                self._drain(bus, log, 0.05)
            trace.close()
            if log is not None:
                log.close()
            if bus is not None:
                bus.close()
        result = RunResult(
            samples=trace.rows,
            wall_s=time.monotonic() - t_start,
            loop_s=loop_s,
            counts=self.counts,
            latency_us=percentiles(_arr(latencies)),
            wake_us=percentiles(_arr(wakes)),
            firmware=fw_stats,
            error=error,
        )
        write_json(
            self.out / "run.json",
            {"config": cfg.as_dict(), **asdict(result), "status": self._status(), "uml": self.uml},
        )
        if error is not None:
            raise RunError(error)
        return result

    def _status(self) -> dict[str, Any]:
        """The last GearStatus page of each kind, decoded with cantools."""
        pages: dict[str, Any] = {}
        msg = self.contract.db.get_message_by_frame_id(self.contract.status_id)
        for _, data in self.status_frames[-10:]:
            try:
                sig = msg.decode(data, decode_choices=False)
            except (ValueError, KeyError, can.CanError):
                continue
            pages[f"page{int(sig['Page'])}"] = {k: float(v) for k, v in sig.items() if k not in ("CRC",)}
        return pages

    def _wait_ready(self, bus: RawBus, log: FrameLog, timeout_s: float = 10.0) -> None:
        """Wait for the firmware's first torque frame (it ticks once on its own when idle), so
        that no state frame is sent before its socket is bound."""
        assert self.firmware is not None
        bus.sock.settimeout(0.05)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            got = bus.recv()
            if got is None:
                self.firmware.check_alive()
                continue
            can_id, data, ts, own = got
            log.add(ts, can_id, data, not own)
            if can_id == self.contract.status_id:
                self.status_frames.append((ts, data))
            if can_id == self.contract.torque.frame_id and not own:
                return
        self.firmware.check_alive()
        raise RunError(f"the firmware sent no frame on {self.cfg.iface} within {timeout_s:g} s of its start")

    def _drain(self, bus: RawBus, log: FrameLog, wait_s: float) -> None:
        """Log what is still queued (frames that arrived after the last sample)."""
        try:
            bus.sock.settimeout(wait_s)
            while (got := bus.recv()) is not None:
                can_id, data, ts, own = got
                log.add(ts, can_id, data, not own)
                if can_id == self.contract.status_id:
                    self.status_frames.append((ts, data))
        except RunError:
            pass

    def _lockstep(self, bus: RawBus, log: FrameLog, trace: TraceWriter, lat: list[float], bar: Any) -> None:
        cfg = self.cfg
        c = self.contract
        state_id, torque_id, status_id = c.state.frame_id, c.torque.frame_id, c.status_id
        mod = c.sample_modulus
        ts_sample = SAMPLE_TIME
        u_scale = c.u_scale
        x, y = (float(v) for v in initial_state())
        send = bus.sock.send
        recvmsg = bus.sock.recvmsg
        pack = _FRAME.pack
        unpack = _FRAME.unpack
        add = log.add
        fw = self.firmware
        counts = self.counts
        # Blocking socket with a kernel receive timeout (SO_RCVTIMEO): one recvmsg syscall per
        # frame, where Python's own timeout adds a poll() before each (syscalls are dear in UML).
        bus.sock.settimeout(None)
        bus.sock.setsockopt(
            socket.SOL_SOCKET,
            socket.SO_RCVTIMEO,
            struct.pack("@ll", int(cfg.timeout_s), int((cfg.timeout_s % 1.0) * 1e6)),
        )
        n = cfg.samples
        engage_k = int(round(cfg.engage / ts_sample))
        for k in range(n):
            tau = k * ts_sample
            if k % CMD_EVERY == 0:
                self._send_command(bus, k >= engage_k)
            xr, yr = c.state_raw(x, y)
            if abs(x) > 5.0 or abs(y) > 5.0:
                counts["plant_clamped"] += 1
            want = k % mod
            try:
                send(pack(state_id, 8, c.pack_state(k, xr, yr, want)))
            except OSError as exc:
                raise RunError(
                    f"sending on {cfg.iface} failed at sample {k}: {exc.strerror or exc}"
                ) from None
            counts["state_sent"] += 1
            t_state = math.nan
            deadline = 0.0  # set on the first frame that is not the answer (rare)
            while True:
                try:
                    raw, anc, flags, _ = recvmsg(16, _ANC_SIZE)
                except (TimeoutError, BlockingIOError):
                    _check_iface_up(cfg.iface)
                    if fw is not None:
                        fw.check_alive()
                    raise RunError(
                        f"no torque frame answering sample {k} (tau {tau:.2f}) within {cfg.timeout_s:g} s: "
                        "the firmware is silent"
                    ) from None
                except OSError as exc:
                    raise RunError(
                        f"receiving on {cfg.iface} failed at sample {k}: {exc.strerror or exc}"
                    ) from None
                can_id, dlc, data = unpack(raw)
                sec, nsec = _TS.unpack_from(anc[0][2]) if anc else (0, 0)
                t_rx = sec + nsec * 1e-9
                own = flags & _MSG_CONFIRM
                add(t_rx, can_id, data, not own)
                if can_id == torque_id and not own:
                    counts["torque_frames"] += 1
                    ok, u_raw, ans = c.unpack_torque(data)
                    if not ok:
                        counts["torque_bad_crc"] += 1
                    elif ans == want:
                        break
                    elif not data[4] & c.stale_bit and not data[4] & c.mode_mask:
                        # gear_app keeps the old AnsweredSample while OFF (torque 0); a fresh
                        # (not StaleInput) OFF frame after our state frame is the answer to it.
                        counts["torque_off_unnumbered"] += 1
                        break
                    else:
                        counts["torque_stale"] += 1
                elif can_id == state_id and own:
                    t_state = t_rx
                    continue
                elif can_id == status_id:
                    counts["status_frames"] += 1
                    self.status_frames.append((t_rx, data))
                    continue
                elif own:
                    continue
                # Frames keep coming but none answers: the timeout still holds.
                now = time.monotonic()
                if deadline == 0.0:
                    deadline = now + cfg.timeout_s
                elif now > deadline:
                    raise RunError(f"no torque frame answering sample {k} within {cfg.timeout_s:g} s")
            counts["torque_answered"] += 1
            flags_byte = data[4]
            if flags_byte & c.fault_bit:
                counts["torque_fault"] += 1
            if flags_byte & c.stale_bit:
                counts["torque_stale_input"] += 1
            u_cmd = u_raw * u_scale
            lat_us = (t_rx - t_state) * 1e6
            lat.append(lat_us)
            self.actuator.command(tau + cfg.apply_offset, u_cmd)
            u0, changes, u_mean = self.actuator.advance(tau, ts_sample)
            trace.row(tau, x, y, u_cmd, u_mean, lat_us)
            x, y, _ = self.plant.advance_sample(tau, x, y, u0, changes, ts_sample)
            if not (math.isfinite(x) and math.isfinite(y)):
                raise RunError(f"the plant state became non-finite at sample {k}")
            if bar is not None and k % 1000 == 999:
                bar.update(1000)

    def _realtime(
        self, bus: RawBus, log: FrameLog, trace: TraceWriter, lat: list[float], wakes: list[float], bar: Any
    ) -> None:
        cfg = self.cfg
        c = self.contract
        state_id, torque_id, status_id = c.state.frame_id, c.torque.frame_id, c.status_id
        mod = c.sample_modulus
        u_scale = c.u_scale
        x, y = (float(v) for v in initial_state())
        n = cfg.samples
        engage_k = int(round(cfg.engage / SAMPLE_TIME))
        stop_k = n + 1 if cfg.stop_sending_at is None else int(round(cfg.stop_sending_at / SAMPLE_TIME))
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
            # Drain: every frame queued since the last tick, with its kernel receive time.
            u_cmd_sample = math.nan
            while (got := bus.recv()) is not None:
                can_id, data, ts, own = got
                log.add(ts, can_id, data, not own)
                if can_id == state_id and own:
                    sent_ts[c.unpack_state_counter(data)] = ts
                elif can_id == torque_id and not own:
                    self.counts["torque_frames"] += 1
                    ok, u_raw, ans = c.unpack_torque(data)
                    if not ok:
                        self.counts["torque_bad_crc"] += 1
                        continue
                    if data[4] & c.stale_bit:
                        self.counts["torque_stale_input"] += 1
                    u_cmd_sample = u_raw * u_scale
                    tau_arr = (ts - t0_real) / (PERIOD_NS * 1e-9) * SAMPLE_TIME
                    self.actuator.command(tau_arr, u_cmd_sample)
                    if ans in sent_ts:
                        lat.append((ts - sent_ts.pop(ans)) * 1e6)
                        self.counts["torque_answered"] += 1
                    if k >= stop_k and u_raw == 0 and math.isnan(u_first_zero_after_stop):
                        u_first_zero_after_stop = tau_arr - stop_k * SAMPLE_TIME
                elif can_id == status_id:
                    self.counts["status_frames"] += 1
                    self.status_frames.append((ts, data))
            if k > 0:
                tau = (k - 1) * SAMPLE_TIME
                u0, changes, u_mean = self.actuator.advance(tau, SAMPLE_TIME)
                if not math.isnan(u_cmd_sample):
                    u_last = u_cmd_sample
                trace.row(tau, x, y, u_last, u_mean, lat[-1] if lat else math.nan)
                x, y, _ = self.plant.advance_sample(tau, x, y, u0, changes, SAMPLE_TIME)
            if k == n:
                break
            if k % CMD_EVERY == 0:
                self._send_command(bus, k >= engage_k)
            if k < stop_k:
                xr, yr = c.state_raw(x, y)
                bus.send(state_id, c.pack_state(k, xr, yr, k % mod))
                self.counts["state_sent"] += 1
            if fw is not None and k % 100 == 0:
                fw.check_alive()
            if bar is not None and k % 100 == 99:
                bar.update(100)
        # tau units are seconds in real time (0.01 tau per 10 ms).
        self.counts["safe_after_stop_us"] = (
            -1 if math.isnan(u_first_zero_after_stop) else int(u_first_zero_after_stop * 1e6)
        )


def _check_iface_up(iface: str) -> None:
    """RunError when the interface is down (a vcan that is down swallows frames silently)."""
    try:
        state = (Path("/sys/class/net") / iface / "operstate").read_text().strip()
        flags = int((Path("/sys/class/net") / iface / "flags").read_text().strip(), 16)
    except (OSError, ValueError):
        raise RunError(f"the CAN interface {iface} is gone") from None
    if state == "down" or not flags & 0x1:  # IFF_UP
        raise RunError(f"the CAN interface {iface} went down during the run")


def _arr(values: list[float]) -> Any:
    import numpy as np

    return np.asarray(values, dtype=float)
