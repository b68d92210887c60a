"""Bus benchmark: the floors the SIL runner is measured against, all in ONE CAN environment.

One boot of user-mode Linux (or natively, where the host kernel has CAN), one vcan0, one kernel:
  1.+2. cyclictest (rt-tests) at the firmware's period, and gear_fw_float in real time on the same
     kernel (no plant: stale ticks, torque 0), in alternating rounds with merged histograms: wake
     latency p50/p99/max of both and the firmware's deadline misses;
  3. the C ping-pong (can_pingpong): two C processes, one frame each way: the round-trip floor;
  4. Python peers against the C echo: naive python-can (Bus.send / Bus.recv), and python-can's
     SocketcanBus for the set-up with the raw socket in the hot path (preallocated frames):
     send + recv_into; send + recvmsg_into with the kernel timestamp the runner needs (CPython
     adds a SIOCGIFNAME ioctl per AF_CAN recvmsg for the source address); libc recvmsg through
     ctypes (timestamp, no ioctl); os.write + os.readv. Syscalls per round trip counted with
     strace on a short run of each. Figures in interleaved rounds (host load comes in bursts);
     under UML every clock read is a syscall, so rates are also measured without per-trip timing;
  5. a Python peer (raw socket, preencoded frames) against gear_fw in lock-step: state frame in,
     torque frame out, controller GPC enabled by GearCommand frames: lock-step samples per second,
     in the same rounds as (3) and (4).

    python tests/bench/bench_bus.py --out DIR [--rt-cycles N] [--pingpong N] [--py N] [--rounds N]
                                    [--build DIR] [--uml-nice N]

Prints the figures and writes DIR/bench_bus.json. Every figure names where it was measured
("environment": user-mode Linux or native).
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import platform
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

CAN_FRAME = struct.Struct("=IB3x8s")  # struct can_frame: id, dlc, pad, data
PING_ID, PONG_ID = 0x100, 0x101
TS_STRUCT = struct.Struct("@ll")  # struct timespec


def _pct(samples: list[float], p: float) -> float:
    if not samples:
        return 0.0
    s = sorted(samples)
    return s[min(len(s) - 1, max(0, round(p / 100.0 * (len(s) - 1))))]


def _summary_us(samples_ns: list[int], elapsed_s: float) -> dict[str, float]:
    us = [x / 1000.0 for x in samples_ns]
    return {
        "count": len(us),
        "p50": _pct(us, 50),
        "p90": _pct(us, 90),
        "p99": _pct(us, 99),
        "max": max(us) if us else 0.0,
        "mean": sum(us) / len(us) if us else 0.0,
        "rate_hz": len(us) / elapsed_s if elapsed_s > 0 else 0.0,
    }


# ----------------------------------------------------------------------------- python peers


def _open_bus(filter_id: int):  # noqa: ANN202 - python-can type only imported here
    import can

    return can.Bus(
        channel="vcan0", interface="socketcan", can_filters=[{"can_id": filter_id, "can_mask": 0x7FF}]
    )


def _wait_for_echo(bus, timeout_s: float = 10.0) -> None:  # noqa: ANN001
    """Pings until the echo answers, so no measured frame is lost to a socket not yet bound."""
    import can

    deadline = time.monotonic() + timeout_s
    msg = can.Message(arbitration_id=PING_ID, data=b"\xff" * 8, is_extended_id=False)
    while time.monotonic() < deadline:
        bus.send(msg)
        if bus.recv(timeout=0.05) is not None:
            while bus.recv(timeout=0.05) is not None:  # drain late answers
                pass
            return
    raise RuntimeError("the C echo never answered")


def py_loop(variant: str, count: int, timed: bool = True) -> tuple[list[int], float]:
    """``count`` round trips of one Python variant against a C echo already running on vcan0.

    Returns the round-trip times [ns] (empty when not ``timed``: under user-mode Linux each clock
    read is a syscall, so the rate is also measured without them) and the elapsed wall time [s]."""
    import can

    bus = _open_bus(PONG_ID)
    try:
        _wait_for_echo(bus)
        rtt: list[int] = []
        clock = time.perf_counter_ns if timed else int
        if variant == "naive_python_can":
            t_start = time.perf_counter()
            for i in range(count):
                msg = can.Message(arbitration_id=PING_ID, data=i.to_bytes(8, "little"), is_extended_id=False)
                t0 = clock()
                bus.send(msg)
                got = bus.recv(timeout=2.0)
                rtt.append(clock() - t0)
                if got is None or bytes(got.data) != msg.data:
                    raise RuntimeError(f"{variant}: bad answer to ping {i}")
        else:
            sock: socket.socket = bus.socket
            sock.setblocking(True)
            frames = [CAN_FRAME.pack(PING_ID, 8, i.to_bytes(8, "little")) for i in range(256)]
            buf = bytearray(CAN_FRAME.size)
            view = memoryview(buf)
            send = sock.send
            t_start = time.perf_counter()
            if variant == "raw_send_recv_into":
                recv_into = sock.recv_into
                for i in range(count):
                    frame = frames[i & 255]
                    t0 = clock()
                    send(frame)
                    recv_into(view)
                    rtt.append(clock() - t0)
                    if buf[8:] != frame[8:]:
                        raise RuntimeError(f"{variant}: bad answer to ping {i}")
            elif variant == "raw_recvmsg_into_timestamp":
                recvmsg_into = sock.recvmsg_into
                bufs = [view]
                anc = socket.CMSG_SPACE(TS_STRUCT.size)
                last_ts = 0.0
                for i in range(count):
                    frame = frames[i & 255]
                    t0 = clock()
                    send(frame)
                    _, ancdata, _, _ = recvmsg_into(bufs, anc)
                    rtt.append(clock() - t0)
                    sec, nsec = TS_STRUCT.unpack_from(ancdata[0][2])
                    last_ts = sec + nsec * 1e-9
                    if buf[8:] != frame[8:]:
                        raise RuntimeError(f"{variant}: bad answer to ping {i}")
                if count and last_ts <= 0:
                    raise RuntimeError("no kernel timestamp")
            elif variant == "ctypes_recvmsg_timestamp":
                # libc recvmsg through ctypes on a preallocated msghdr with no msg_name: the kernel
                # timestamp without the SIOCGIFNAME ioctl CPython's recvmsg makes for every AF_CAN
                # source address (2 syscalls per round trip instead of 3)
                rx = _CtypesRecvmsg(sock.fileno())
                last_ns = 0
                for i in range(count):
                    frame = frames[i & 255]
                    t0 = clock()
                    send(frame)
                    last_ns = rx.recv()
                    rtt.append(clock() - t0)
                    if rx.data[8:] != frame[8:]:
                        raise RuntimeError(f"{variant}: bad answer to ping {i}")
                if count and last_ns <= 0:
                    raise RuntimeError("no kernel timestamp")
            elif variant == "os_write_read":
                fd = sock.fileno()
                write, readv = os.write, os.readv
                for i in range(count):
                    frame = frames[i & 255]
                    t0 = clock()
                    write(fd, frame)
                    readv(fd, [view])
                    rtt.append(clock() - t0)
            else:
                raise ValueError(variant)
        elapsed = time.perf_counter() - t_start
        return (rtt if timed else []), elapsed
    finally:
        bus.shutdown()


class _CtypesRecvmsg:
    """recvmsg(2) through ctypes on preallocated buffers: frame + SO_TIMESTAMPNS in one syscall."""

    class _Iovec(ctypes.Structure):
        _fields_ = [("iov_base", ctypes.c_void_p), ("iov_len", ctypes.c_size_t)]

    class _Msghdr(ctypes.Structure):
        _fields_ = [
            ("msg_name", ctypes.c_void_p),
            ("msg_namelen", ctypes.c_uint32),
            ("msg_iov", ctypes.c_void_p),
            ("msg_iovlen", ctypes.c_size_t),
            ("msg_control", ctypes.c_void_p),
            ("msg_controllen", ctypes.c_size_t),
            ("msg_flags", ctypes.c_int),
        ]

    def __init__(self, fd: int) -> None:
        self.libc = ctypes.CDLL(None, use_errno=True)
        self.fd = fd
        self.frame = ctypes.create_string_buffer(CAN_FRAME.size)
        self.ctrl = ctypes.create_string_buffer(socket.CMSG_SPACE(TS_STRUCT.size))
        self.iov = self._Iovec(ctypes.cast(self.frame, ctypes.c_void_p), CAN_FRAME.size)
        ctrl_p = ctypes.cast(self.ctrl, ctypes.c_void_p)
        self.msg = self._Msghdr(None, 0, ctypes.addressof(self.iov), 1, ctrl_p, len(self.ctrl), 0)
        self._recvmsg = self.libc.recvmsg
        self._ref = ctypes.byref(self.msg)
        self.ctrl_len = len(self.ctrl)

    def recv(self) -> int:
        """Blocks for one frame; returns its kernel timestamp [ns, CLOCK_REALTIME] (0 if none)."""
        self.msg.msg_controllen = self.ctrl_len
        if self._recvmsg(self.fd, self._ref, 0) != CAN_FRAME.size:
            raise OSError(ctypes.get_errno(), "recvmsg failed")
        if self.msg.msg_controllen < 16 + TS_STRUCT.size:
            return 0
        sec, nsec = TS_STRUCT.unpack_from(self.ctrl.raw, 16)  # after the 16-byte cmsghdr
        return sec * 1_000_000_000 + nsec

    @property
    def data(self) -> bytes:
        return self.frame.raw


def _start_echo(pingpong: Path) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [str(pingpong), "--role", "echo", "--ping-id", hex(PING_ID), "--pong-id", hex(PONG_ID)],
        stdin=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )


def _stop_echo(echo: subprocess.Popen[bytes]) -> None:
    echo.send_signal(signal.SIGTERM)
    try:
        echo.wait(5)
    except subprocess.TimeoutExpired:
        echo.kill()
        echo.wait()


def _strace_counts(out_file: Path) -> dict[str, int]:
    """Calls per syscall name in an ``strace -c`` summary (% time, seconds, usecs/call, calls, ...)."""
    counts: dict[str, int] = {}
    for line in out_file.read_text().splitlines():
        fields = line.split()
        if len(fields) >= 5 and fields[0][0].isdigit() and fields[3].isdigit():
            counts[fields[-1]] = int(fields[3])
    if "total" not in counts:
        raise RuntimeError(f"cannot parse the strace summary {out_file}")
    return counts


def syscalls_per_round_trip(variant: str, work: Path, n: int = 400) -> dict[str, float] | None:
    """The Python side's syscalls per untimed round trip, under strace: (calls at n - calls at 0) / n,
    by name (the C echo must be running)."""
    strace = shutil.which("strace")
    if strace is None:
        return None
    runs = []
    for count in (0, n):
        out = work / f"strace-{variant}-{count}.txt"
        subprocess.run(
            [
                strace,
                "-f",
                "-c",
                "-o",
                str(out),
                sys.executable,
                __file__,
                "--py-loop",
                variant,
                "--py",
                str(count),
            ],
            check=True,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            cwd=ROOT,
        )
        runs.append(_strace_counts(out))
    per = {name: (runs[1].get(name, 0) - runs[0].get(name, 0)) / n for name in runs[1]}
    return {name: round(v, 2) for name, v in sorted(per.items()) if abs(v) >= 0.05}


# ----------------------------------------------------------------------------- lock-step floor


class LockstepPeer:
    """A minimal Python plant stand-in (raw socket, preencoded frames) against gear_fw --mode lockstep:
    one state frame and its SilTick out, wait for the torque frame that answers it. GPC is enabled by a
    GearCommand frame every 10 samples, as a plant runner would send it."""

    def __init__(self, fw: Path, work: Path) -> None:
        from sil.contract.codec import FrameCodec
        from sil.contract.hot import HotCodec

        codec, hot = FrameCodec(), HotCodec()
        state = {"X": 0.01, "Y": 0.01}
        self.states = [
            CAN_FRAME.pack(0x020, 8, codec.encode("GearPlantState", state | {"SampleCounter": i}, i % 16))
            for i in range(4096)
        ]
        self.ticks = [CAN_FRAME.pack(hot.tick.frame_id, 8, hot.pack_tick(i % 16, i)) for i in range(4096)]
        command = {"Controller": 1, "Enable": 1, "Reference": 0.0}
        self.commands = [
            CAN_FRAME.pack(0x030, 8, codec.encode("GearCommand", command | {"CommandSequence": k}, k % 16))
            for k in range(4096)
        ]
        self.stats = work / "gear_fw_lockstep.json"
        self.bus = _open_bus(0x010)  # before gear_fw starts: its hello is not missed
        self.sock: socket.socket = self.bus.socket
        self.proc = subprocess.Popen(
            [str(fw), "--iface", "vcan0", "--mode", "lockstep", "--stats", str(self.stats), "--quiet"],
            stdin=subprocess.DEVNULL,
        )
        self.buf = bytearray(CAN_FRAME.size)
        self.view = memoryview(self.buf)
        self.extra = 0
        self.sample = 0
        self.sock.settimeout(10.0)
        try:  # gear_fw's hello: the one tick it runs by itself once it listens
            self.sock.recv_into(self.view)
            self.sock.settimeout(2.0)
            self.sock.send(self.states[0])
            self.sock.send(self.ticks[0])
            self.sock.recv_into(self.view)
            while not self._fresh():
                self.sock.recv_into(self.view)
        except TimeoutError:
            self.close()
            raise RuntimeError("gear_fw never answered") from None

    def _fresh(self) -> bool:
        # StaleInput (bit 36) is 0 only on the tick that used a freshly accepted state frame;
        # AnsweredSample is not usable while the controller is OFF (gear_app keeps it then)
        return not (int.from_bytes(self.buf[8:16], "little") >> 36) & 1

    def phase(self, n: int, timed: bool) -> tuple[list[int], float]:
        send, recv_into, view, states, ticks, commands = (
            self.sock.send, self.sock.recv_into, self.view, self.states, self.ticks, self.commands,
        )  # fmt: skip
        rtt: list[int] = []
        clock = time.perf_counter_ns if timed else int
        t_start = time.perf_counter()
        for _ in range(n):
            self.sample += 1
            if self.sample % 10 == 1:
                send(commands[(self.sample // 10) % 4096])
            t0 = clock()
            send(states[self.sample % 4096])
            send(ticks[self.sample % 4096])
            recv_into(view)
            while not self._fresh():  # a stale tick's frame
                self.extra += 1
                recv_into(view)
            rtt.append(clock() - t0)
        return (rtt if timed else []), time.perf_counter() - t_start

    def close(self) -> dict[str, object]:
        self.bus.shutdown()
        self.proc.send_signal(signal.SIGTERM)
        rc = self.proc.wait(10)
        fw_stats = json.loads(self.stats.read_text())
        keep = ("ticks", "state_rx", "torque_tx", "rx_to_tx_us")
        out: dict[str, object] = {k: fw_stats[k] for k in keep}
        out["rx_to_tx_us"].pop("hist", None)  # type: ignore[attr-defined]
        out["app_mode"] = fw_stats["app"]["mode"]
        out["exit_status"] = rc
        return out


# ----------------------------------------------------------------------------- real time


def _hist_summary(bins: dict[int, int], overflow: int, max_us: float) -> dict[str, float]:
    """Percentiles of a 1 us histogram (upper bin edges, as gear_fw reports them); overflowed samples
    count as the maximum."""
    total = sum(bins.values()) + overflow
    ordered = sorted(bins.items())

    def pct(p: float) -> float:
        rank, seen = max(1, round(p / 100.0 * total)), 0
        for us, n in ordered:
            seen += n
            if seen >= rank:
                return float(min(us + 1, max_us))
        return max_us

    return {
        "count": total,
        "p50": pct(50),
        "p90": pct(90),
        "p99": pct(99),
        "max": max_us,
        "overflow": overflow,
    }


def cyclictest(cycles: int, period_us: int, work: Path) -> tuple[dict[int, int], int, float, str]:
    """One cyclictest run: (histogram {us: count}, overflows, max us, command)."""
    hist = work / "cyclictest.hist"
    cmd = ["cyclictest", "-q", "-m", "-p", "80", "-i", str(period_us), "-l", str(cycles), "-h", "20000",
           f"--histfile={hist}"]  # fmt: skip
    proc = subprocess.run(
        cmd, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=cycles * 0.05 + 60
    )
    if proc.returncode != 0:
        raise RuntimeError(f"cyclictest failed: {proc.stderr.strip()}")
    bins: dict[int, int] = {}
    overflow, max_us = 0, 0.0
    for line in hist.read_text().splitlines():
        if line.startswith("# Max Latencies:"):
            max_us = float(line.split(":")[1].split()[0])
        elif line.startswith("# Histogram Overflows:"):
            overflow = int(line.split(":")[1].split()[0])
        elif line and line[0].isdigit():
            us, n = line.split()[:2]
            if int(n):
                bins[int(us)] = int(n)
    return bins, overflow, max_us, " ".join(cmd)


def firmware_realtime(fw: Path, cycles: int, period_us: int, work: Path) -> dict[str, object]:
    """One gear_fw real-time run without a plant; its stats JSON (with the histograms)."""
    stats = work / "gear_fw_realtime.json"
    cmd = [str(fw), "--iface", "vcan0", "--mode", "realtime", "--cycles", str(cycles), "--period-us",
           str(period_us), "--stats", str(stats), "--quiet"]  # fmt: skip
    proc = subprocess.run(
        cmd,
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=cycles * period_us / 1e6 * 2 + 60,
    )
    if proc.returncode != 0:
        raise RuntimeError(f"gear_fw failed ({proc.returncode}): {proc.stderr.strip()}")
    return json.loads(stats.read_text())


def realtime_rounds(
    fw: Path | None, cycles: int, period_us: int, rounds: int, work: Path
) -> dict[str, object]:
    """cyclictest and gear_fw in alternating rounds on the same kernel, histograms merged, so that
    both see the same mix of host load."""
    per = max(10, cycles // rounds)
    ct_bins: dict[int, int] = {}
    fw_bins: dict[int, int] = {}
    ct_over = fw_over = 0
    ct_max = fw_max = 0.0
    misses = overruns = ticks = 0
    policy, cmd = "", ""
    for k in range(rounds):
        print(
            f"[bench_bus] real-time round {k + 1}/{rounds}: cyclictest and gear_fw, {per} cycles",
            file=sys.stderr,
        )
        bins, over, mx, cmd = cyclictest(per, period_us, work)
        for us, n in bins.items():
            ct_bins[us] = ct_bins.get(us, 0) + n
        ct_over, ct_max = ct_over + over, max(ct_max, mx)
        if fw is not None:
            d = firmware_realtime(fw, per, period_us, work)
            w = d["wake_latency_us"]
            for us, n in w["hist"]:
                fw_bins[us] = fw_bins.get(us, 0) + n
            fw_over, fw_max = fw_over + w["overflow"], max(fw_max, w["max"])
            misses, overruns, ticks = (
                misses + d["deadline_misses"],
                overruns + d["overruns"],
                ticks + d["ticks"],
            )
            policy = d["sched"]["policy"]
    res: dict[str, object] = {
        "rounds": rounds,
        "cyclictest": {"command": cmd + f" (x{rounds})"} | _hist_summary(ct_bins, ct_over, ct_max),
    }
    if fw is not None:
        res["gear_fw_realtime"] = {
            "wake_latency_us": _hist_summary(fw_bins, fw_over, fw_max),
            "deadline_misses": misses,
            "overruns": overruns,
            "ticks": ticks,
            "sched": policy,
            "note": "no plant on the bus: every tick is stale, torque 0",
        }
    return res


# ----------------------------------------------------------------------------- inner / outer


def inner(args: argparse.Namespace) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    build = Path(args.build)
    pingpong = build / "firmware/port/linux/can_pingpong"
    fw = build / "firmware/port/linux/gear_fw_float"
    work = Path(tempfile.mkdtemp(prefix="bench_bus-", dir=out))
    res: dict[str, object] = {"kernel": platform.release(), "period_us": args.period_us}

    rt = realtime_rounds(fw if fw.exists() else None, args.rt_cycles, args.period_us, args.rounds, work)
    res["cyclictest"] = rt["cyclictest"]
    if "gear_fw_realtime" in rt:
        res["gear_fw_realtime"] = rt["gear_fw_realtime"]
        ratio = rt["gear_fw_realtime"]["wake_latency_us"]["p99"] / max(1.0, rt["cyclictest"]["p99"])  # type: ignore
        res["gear_fw_realtime"]["wake_p99_vs_cyclictest_p99"] = ratio  # type: ignore[index]

    # The bus figures in interleaved rounds, so that a burst of load on the host (UML shares its CPUs
    # with everything else) does not fall on one variant only.
    rounds = args.rounds
    variants = (
        "naive_python_can",
        "raw_send_recv_into",
        "raw_recvmsg_into_timestamp",
        "ctypes_recvmsg_timestamp",
        "os_write_read",
    )
    c_timed: list[dict[str, object]] = []
    c_untimed: list[float] = []
    py_rtt: dict[str, list[int]] = {v: [] for v in variants}
    py_timed_s: dict[str, float] = dict.fromkeys(variants, 0.0)
    py_untimed: dict[str, list[float]] = {v: [] for v in variants}
    n_c = max(100, args.pingpong // rounds)
    n_py = max(100, args.py // rounds)
    ls_rtt: list[int] = []
    ls_timed_s = 0.0
    ls_untimed: list[float] = []
    echo = _start_echo(pingpong)
    peer = LockstepPeer(fw, work) if fw.exists() else None
    try:
        for k in range(rounds):
            print(
                f"[bench_bus] bus round {k + 1}/{rounds}: C ping-pong {n_c}, Python {n_py} each",
                file=sys.stderr,
            )
            for timed in (True, False):
                pp_json = work / "pingpong.json"
                subprocess.run(
                    [str(pingpong), "--count", str(n_c), "--json", str(pp_json), "--ping-id", "0x200",
                     "--pong-id", "0x201", *([] if timed else ["--rate-only"])],
                    check=True, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                )  # fmt: skip
                pp = json.loads(pp_json.read_text())
                if timed:
                    c_timed.append(pp)
                else:
                    c_untimed.append(pp["rate_hz"])
            for v in variants:
                r, e = py_loop(v, n_py, timed=True)
                py_rtt[v] += r
                py_timed_s[v] += e
                _, e = py_loop(v, n_py, timed=False)
                py_untimed[v].append(n_py / e)
            if peer is not None:
                r, e = peer.phase(n_py, True)
                ls_rtt += r
                ls_timed_s += e
                _, e = peer.phase(n_py, False)
                ls_untimed.append(n_py / e)
        print("[bench_bus] syscalls per round trip (strace)", file=sys.stderr)
        syscalls = {v: syscalls_per_round_trip(v, work) for v in variants}
    finally:
        _stop_echo(echo)
        fw_lockstep = peer.close() if peer is not None else None

    def median(xs: list[float]) -> float:
        return sorted(xs)[len(xs) // 2]

    c_rate = median(c_untimed)
    res["c_pingpong"] = {
        "rounds": rounds,
        "count_per_round": n_c,
        "rtt_us_per_round": [p["rtt_us"] for p in c_timed],
        "rtt_us_p50_median": median([p["rtt_us"]["p50"] for p in c_timed]),  # type: ignore[index]
        "rtt_us_p99_median": median([p["rtt_us"]["p99"] for p in c_timed]),  # type: ignore[index]
        "rate_timed_hz_per_round": [round(float(p["rate_hz"])) for p in c_timed],  # type: ignore[arg-type]
        "rate_untimed_hz_per_round": [round(x) for x in c_untimed],
        "rate_untimed_hz": c_rate,
        "syscalls_per_round_trip": {
            "ping": "write + read (+2 clock_gettime when timed)",
            "echo": "read + write",
        },
    }
    py: dict[str, object] = {}
    for v in variants:
        figures: dict[str, object] = dict(_summary_us(py_rtt[v], py_timed_s[v]))
        figures["rate_untimed_hz_per_round"] = [round(x) for x in py_untimed[v]]
        figures["rate_untimed_hz"] = median(py_untimed[v])
        figures["vs_c_rate"] = median(py_untimed[v]) / c_rate
        figures["vs_c_p50"] = float(res["c_pingpong"]["rtt_us_p50_median"]) / float(figures["p50"])  # type: ignore[index]
        figures["python_syscalls_per_round_trip"] = syscalls[v]
        py[v] = figures
    res["python_vs_c_echo"] = py

    if peer is not None:
        res["lockstep_python_vs_gear_fw"] = {
            "round_trip_us": _summary_us(ls_rtt, ls_timed_s),
            "rate_untimed_hz_rounds": [round(x) for x in ls_untimed],
            "rate_untimed_hz": median(ls_untimed),
            "vs_c_rate": median(ls_untimed) / c_rate,
            "vs_c_p50": float(res["c_pingpong"]["rtt_us_p50_median"]) / _pct([x / 1000 for x in ls_rtt], 50),  # type: ignore
            "extra_torque_frames": peer.extra,
            "gear_fw": fw_lockstep,
        }
    (out / "bench_bus.inner.json").write_text(json.dumps(res, indent=1))
    shutil.rmtree(work, ignore_errors=True)
    return 0


def outer(args: argparse.Namespace) -> int:
    from sil.bus import canenv

    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    build = Path(args.build).resolve()
    for tool in ("can_pingpong",):
        if not (build / "firmware/port/linux" / tool).exists():
            print(f"bench_bus: {tool} is not built in {build} (run ./gear build)", file=sys.stderr)
            return 2
    inner_file = out / "bench_bus.inner.json"
    inner_file.unlink(missing_ok=True)
    argv = [
        sys.executable,
        str(Path(__file__).resolve()),
        "--inner",
        "--out",
        str(out),
        "--build",
        str(build),
        "--rt-cycles",
        str(args.rt_cycles),
        "--pingpong",
        str(args.pingpong),
        "--py",
        str(args.py),
        "--period-us",
        str(args.period_us),
        "--rounds",
        str(args.rounds),
    ]
    t0 = time.monotonic()
    load_before = os.getloadavg()[0]
    run = canenv.run_with_vcan(
        argv, cwd=ROOT, timeout_s=args.rt_cycles * args.period_us / 1e6 * 3 + 600, host_nice=args.uml_nice
    )
    sys.stderr.write(run.stderr)
    if run.returncode != 0 or not inner_file.exists():
        print(f"bench_bus: the run inside the CAN environment failed ({run.returncode})", file=sys.stderr)
        return 1
    res = json.loads(inner_file.read_text())
    inner_file.unlink()
    res = {
        "benchmark": "bench_bus",
        "environment": "user-mode Linux (hostfs, vcan0 in the guest)" if run.used_uml else "native vcan0",
        "used_uml": run.used_uml,
        "uml_boot_s": round(run.boot_s, 3) if run.used_uml else None,
        "wall_s": round(time.monotonic() - t0, 2),
        "host_kernel": platform.release(),
        "uml_host_nice": args.uml_nice if run.used_uml else None,
        "host_load_avg_1min": [load_before, os.getloadavg()[0]],  # before, after: 2 CPUs here
    } | res
    (out / "bench_bus.json").write_text(json.dumps(res, indent=1) + "\n")

    where = res["environment"]
    print(f"bench_bus ({where}, kernel {res['kernel']}):")
    if run.used_uml:
        print(f"  UML boot (launch to vcan0 up): {res['uml_boot_s']:.2f} s")
    ct = res["cyclictest"]
    print(
        f"  cyclictest {args.period_us} us: wake latency p50 {ct['p50']:.0f} / p99 {ct['p99']:.0f} / "
        f"max {ct['max']:.0f} us ({ct['count']} cycles)"
    )
    if "gear_fw_realtime" in res:
        g = res["gear_fw_realtime"]
        w = g["wake_latency_us"]
        print(
            f"  gear_fw real time: wake latency p50 {w['p50']:.0f} / p99 {w['p99']:.0f} / "
            f"max {w['max']:.0f} us, "
            f"{g['deadline_misses']} deadline misses in {g['ticks']} cycles ({g['sched']}); "
            f"p99 = {g['wake_p99_vs_cyclictest_p99']:.2f} x cyclictest's"
        )
    pp = res["c_pingpong"]
    print(
        f"  C ping-pong: p50 {pp['rtt_us_p50_median']:.1f} / p99 {pp['rtt_us_p99_median']:.1f} us (median of "
        f"{pp['rounds']} rounds), {pp['rate_untimed_hz']:.0f} round trips/s untimed"
    )
    for name, f in res["python_vs_c_echo"].items():
        sc = f["python_syscalls_per_round_trip"]
        print(
            f"  Python {name:27s} vs C echo: p50 {f['p50']:.1f} / p99 {f['p99']:.1f} us, "
            f"{f['rate_untimed_hz']:.0f}/s = {f['vs_c_rate']:.2f} x C (by p50 {f['vs_c_p50']:.2f} x); "
            f"syscalls/round trip {sc}"
        )
    if "lockstep_python_vs_gear_fw" in res:
        ls = res["lockstep_python_vs_gear_fw"]
        r = ls["round_trip_us"]
        print(
            f"  Python raw peer vs gear_fw lock-step (GPC): p50 {r['p50']:.1f} / p99 {r['p99']:.1f} us, "
            f"{ls['rate_untimed_hz']:.0f} samples/s untimed = {ls['vs_c_rate']:.2f} x C ping-pong "
            f"(by p50 {ls['vs_c_p50']:.2f} x); gear_fw state-to-torque p50/p99 "
            f"{ls['gear_fw']['rx_to_tx_us']['p50']:.0f}/{ls['gear_fw']['rx_to_tx_us']['p99']:.0f} us"
        )
    print(f"  JSON: {out / 'bench_bus.json'}")
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(ROOT / "out" / "bench"))
    parser.add_argument("--build", default=os.environ.get("GEAR_BUILD", str(ROOT / "build")))
    parser.add_argument("--rt-cycles", type=int, default=2000, help="cyclictest and gear_fw real-time cycles")
    parser.add_argument("--period-us", type=int, default=10000)
    parser.add_argument("--pingpong", type=int, default=20000, help="C ping-pong round trips")
    parser.add_argument("--py", type=int, default=6000, help="round trips of each Python variant")
    parser.add_argument("--rounds", type=int, default=5, help="interleaved rounds of the bus figures")
    parser.add_argument(
        "--uml-nice", type=int, default=0, help="host nice value of the UML kernel (e.g. -10)"
    )
    parser.add_argument("--inner", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--py-loop", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.py_loop:  # one variant alone, for strace (count 0: the same set-up, no round trips)
        py_loop(args.py_loop, args.py, timed=False)
        return 0
    return inner(args) if args.inner else outer(args)


if __name__ == "__main__":
    sys.exit(main())
