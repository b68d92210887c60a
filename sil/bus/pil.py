"""Processor-in-the-loop (PIL): the application image on the Cortex-M instruction set, in QEMU, in the
loop with the plant runner over SLCAN.

The image (firmware/port/cortexm/pil: the application main, gear_app, codec, supervision, core, with
the CAN driver replaced by SLCAN on the board's UART) runs in ``qemu-system-arm -icount shift=0``
(deterministic: one instruction is 1 ns of emulated time). QEMU's UART is a TCP chardev on
127.0.0.1 (``-serial tcp:127.0.0.1:PORT,server=on,wait=on``: the guest starts once the host is
connected, so no byte is lost before that). The plant runner (sil/bus/runner.py, its lock-step loop
unchanged) talks to it directly through :class:`SlcanLink`, which gives the runner the raw socket's
contract (:class:`sil.bus.socket.FrameBus`): our own frames of the listened IDs echoed (as
CAN_RAW_RECV_OWN_MSGS does), a receive timeout.

Why directly and not through a bridge to vcan0: there is no vcan outside user-mode Linux here, and
UML has no network to the host, so QEMU would have to run inside UML too; QEMU moves the UART one
byte per main-loop iteration (a poll and a read or write per byte, ~90 bytes per sample) and every
syscall in UML costs microseconds. Directly, the whole PIL run is native. The frame logs
(frames.log in candump format, frames.blf) still hold every frame, written by the runner as it sends
and receives them; candump itself has no SocketCAN interface to listen on.

Public API::

    TARGETS                        ("sil", "pil-m4", "pil-m0")
    pil_image(target, numeric, build) -> Path     builds the image (CMake) when needed
    pil_runner(cfg, out, build, target) -> Runner the plant runner against the image (the campaign)
    run_pil(cfg, out, build, target) -> int       one lock-step run, as run_bus for the SIL

Faults (sil/bus/faults.py) act on the PIL line as on the bus: the injector's second node is
:class:`SlcanNode` on the same line; a killed image is QEMU killed, a restarted one a new QEMU on the
same port; a hung one QEMU stopped (SIGSTOP). ``bus_down`` needs a SocketCAN interface and is refused.
The frame record beside frames.log: QEMU's own log of the UART output (uart.log, the image's lines;
uart.N.log of the images before a restart),
the link's transcript of both directions (wire.log), and the image's count of the lines it got.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sil.bus import RunError
from sil.bus.firmware import Firmware
from sil.bus.socket import FRAME, MSG_CONFIRM, TIMESPEC

if TYPE_CHECKING:
    from sil.bus.runner import Runner

ROOT = Path(__file__).resolve().parents[2]
TARGETS = ("sil", "pil-m4", "pil-m0")
#: target -> (QEMU machine, CPU, CMake board)
BOARDS = {
    "pil-m4": ("mps2-an386", "cortex-m4", "mps2-an386"),
    "pil-m0": ("microbit", "cortex-m0", "microbit"),
}
QEMU_MIN = (6, 0)  # mps2-an386 came with QEMU 6.0
#: The image's report on its semihosting console (gear_pil_main.c, report()).
PIL_LINE = re.compile(r"^PIL (board=.*)$", re.M)  # not the PIL TUNING / CONFIG / FAULT lines
#: The image's line when it refuses its tuning (gear_pil_main.c, config_refused()).
PIL_CONFIG = re.compile(r"^PIL CONFIG (.*)$", re.M)
_KV = re.compile(r"(\w+)=(\S+)")


class PilError(RunError):
    """A PIL run cannot start or go on; the message names what is missing."""


# ---------------------------------------------------------------- QEMU and the image


def require_qemu(machine: str) -> str:
    """The qemu-system-arm binary, checked for its version and for the board; PilError otherwise."""
    qemu = shutil.which("qemu-system-arm")
    if qemu is None:
        raise PilError(
            "qemu-system-arm not found: install the Debian package qemu-system-arm (./gear setup does it)"
        )
    try:
        ver = subprocess.run([qemu, "--version"], capture_output=True, text=True, timeout=20).stdout
        machines = subprocess.run(
            [qemu, "-machine", "help"], capture_output=True, text=True, timeout=20
        ).stdout
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise PilError(f"{qemu} does not run: {exc}") from None
    m = re.search(r"version (\d+)\.(\d+)", ver)
    if m is None or (int(m.group(1)), int(m.group(2))) < QEMU_MIN:
        raise PilError(
            f"{qemu} is too old ({ver.strip() or 'no version'}): the PIL needs QEMU >= "
            f"{QEMU_MIN[0]}.{QEMU_MIN[1]} (the mps2-an386 board)"
        )
    if not re.search(rf"^{re.escape(machine)}\s", machines, re.M):
        raise PilError(f"{qemu} has no board {machine} (qemu-system-arm -machine help)")
    return qemu


def pil_image(target: str, numeric: str, build: Path) -> Path:
    """The PIL image of a target and numeric build, (re)built with CMake into build/arm-<target>-<numeric>;
    PilError when the target has no PIL image or the build fails."""
    if target not in BOARDS:
        raise PilError(f"unknown PIL target {target!r}: use one of {', '.join(BOARDS)}")
    machine, cpu, board = BOARDS[target]
    if cpu == "cortex-m0" and numeric != "fixed":
        raise PilError(f"{target} runs fixed point only (the Cortex-M0 has no FPU): use --numeric fixed")
    for tool, pkg in (
        ("cmake", "cmake"),
        ("ninja", "ninja-build"),
        ("arm-none-eabi-gcc", "gcc-arm-none-eabi"),
    ):
        if shutil.which(tool) is None:
            raise PilError(f"{tool} not found: install the Debian package {pkg} (./gear setup does it)")
    bdir = build / f"arm-{target}-{numeric}"
    if not (bdir / "build.ninja").is_file():
        cmd = [
            "cmake",
            "-S",
            str(ROOT),
            "-B",
            str(bdir),
            "-G",
            "Ninja",
            f"-DCMAKE_TOOLCHAIN_FILE={ROOT / 'cmake' / 'arm-none-eabi.cmake'}",
            "-DCMAKE_BUILD_TYPE=RelWithDebInfo",
            f"-DGEAR_CPU={cpu}",
            f"-DGEAR_BOARD={board}",
            f"-DGEAR_NUMERIC={numeric}",
            "-DGEAR_PIL=ON",
            f"-DGEAR_HOST_BUILD={build}",
        ]
        res = subprocess.run(cmd, capture_output=True, text=True)
        if res.returncode != 0:
            raise PilError(
                f"configuring the PIL image failed ({' '.join(cmd)}):\n"
                f"{res.stdout[-2000:]}{res.stderr[-2000:]}"
            )
    res = subprocess.run(["cmake", "--build", str(bdir)], capture_output=True, text=True)
    if res.returncode != 0:
        raise PilError(f"building the PIL image in {bdir} failed:\n{res.stdout[-3000:]}{res.stderr[-2000:]}")
    elf = bdir / "firmware" / "port" / "cortexm" / f"gear_pil_{board.replace('-', '_')}_{numeric}.elf"
    if not elf.is_file():
        raise PilError(f"the PIL build made no {elf}")
    return elf


def free_port() -> int:
    """A TCP port on 127.0.0.1 that is free now (QEMU binds it a moment later)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def parse_report(text: str) -> dict[str, Any]:
    """The image's last "PIL key=value ..." line as a dict (numbers as int), with the instruction
    figures: one SysTick count is ns_per_count_x2 / 2 instructions under -icount shift=0."""
    lines = PIL_LINE.findall(text)
    if not lines:
        return {}
    out: dict[str, Any] = {}
    for k, v in _KV.findall(lines[-1]):
        out[k] = int(v) if v.lstrip("-").isdigit() else v
    per = out.get("ns_per_count_x2", 0) / 2
    n = out.get("periods_measured", 0)
    total = out.get("period_counts_sum_lo", 0) + (out.get("period_counts_sum_hi", 0) << 32)
    out["insn_per_period_mean"] = total * per / n if n else 0.0
    out["insn_per_period_max"] = out.get("period_counts_max", 0) * per
    out["insn_per_step_max"] = out.get("step_counts_max", 0) * per
    app = out.get("app_counts_sum_lo", 0) + (out.get("app_counts_sum_hi", 0) << 32)
    out["insn_app_mean"] = app * per / n if n else 0.0
    out["insn_app_max"] = out.get("app_counts_max", 0) * per
    out["insn_resolution"] = per
    out["fault"] = "PIL FAULT" in text
    # the supervisors' rejections by cause, named as in gear_fw's stats (the campaign reads them)
    for side in ("state", "command"):
        pre = f"{side}_rej_"
        causes = {k[len(pre) :]: v for k, v in out.items() if k.startswith(pre)}
        if causes:
            out[f"{side}_rejects"] = causes
    return out


# ---------------------------------------------------------------- the link


def frame_line(line: bytes) -> tuple[int, bytes] | None:
    """An SLCAN standard data frame line (``tIIIL`` and L bytes in hex, without its CR) as (ID,
    payload); None for any other line."""
    if line[:1] != b"t" or len(line) < 5:
        return None
    try:
        cid, dlc = int(line[1:4], 16), int(line[4:5])
        data = bytes.fromhex(line[5:].decode())
    except ValueError:
        return None
    return (cid, data) if dlc <= 8 and len(data) == dlc else None


def frame_lines(raw: bytes, *, killed: bool = False) -> list[tuple[int, bytes]]:
    """The frames in a byte stream of SLCAN lines (CR-terminated, so not what follows the last CR;
    BEL answers stripped). ``killed``: QEMU's record of an image that was killed, in which a whole
    frame line may lack its CR (QEMU records a byte after writing it to the socket: SIGKILL can come
    in between)."""
    lines = raw.split(b"\r")
    if not killed or frame_line(lines[-1]) is None:
        lines.pop()
    return [f for line in lines if (f := frame_line(line.lstrip(b"\a"))) is not None]


class SlcanLink:
    """SLCAN on QEMU's UART socket, with the raw socket's contract for the runner
    (:class:`sil.bus.socket.FrameBus`). ``ids``: the IDs received (others are dropped, as by the
    SocketCAN filter); our own sent frames of those IDs come back first, flagged MSG_CONFIRM.

    The lines are python-can's SLCAN lines (``tIIILDD..``, CR); a sample's frames go in one send
    (the runner's frames of a sample end with the tick, after which it reads), reception takes what
    the socket has in one recv and splits it at CR, and the image's answers are counted (``z``,
    BEL for a refused line). Why not python-can's SlcanBus: the same speed here (QEMU's one-byte
    UART dominates: 6.4 against 6.2 ms per sample in the same 2,000-sample run), but it drops the
    BEL answers unseen, writes a syscall per frame and reads one per byte, and its shutdown closes
    the socket right after "C", before the image's report is out."""

    def __init__(self, port: int, ids: list[int], label: str, wire_path: Path | None = None) -> None:
        self.port = port
        self.ids = frozenset(ids)
        self.iface = label
        self.sock: socket.socket | None = None
        #: recv()'s timeout (settimeout: the runner's start-up and drain) and recvmsg()'s (the loop's
        #: answer timeout, set_recv_timeout), apart as on the raw socket
        self._timeout_s = 1.0
        self._recv_timeout_s = 1.0
        #: frames of the listened IDs that come back before the image's: ours (own) and the second node's
        self._echo: collections.deque[tuple[int, bytes, float, bool]] = collections.deque()
        self._lines: collections.deque[bytes] = collections.deque()
        self._rx = b""
        self._tx: list[bytes] = []
        self._eof = False
        self._lowat = 1
        self.counts = {"rx_lines": 0, "acks": 0, "bells": 0, "other_lines": 0, "tx_dropped": 0}
        #: frame lines written per connection (the image's own count of the last one must agree)
        self.tx_frames: list[int] = []
        #: the wire transcript ("> " our frame lines, "< " the image's, "# connect"): the campaign's
        #: frame record beside QEMU's own log of the UART output
        self.wire = wire_path.open("wb") if wire_path is not None else None

    def node(self) -> SlcanNode:
        """A second node on the same line (the fault injector's forgeries)."""
        return SlcanNode(self)

    def connect(self, timeout_s: float, alive: Firmware) -> None:
        """Connects to QEMU's chardev server (retried until it listens), then opens the channel. A
        reconnection (a restarted image) keeps the previous image's whole lines still to be read."""
        if self.sock is not None:
            self.sock.close()
            self.sock = None
        # the previous image's whole lines stay to be read (frames it sent before it ended); a
        # line it did not finish is gone, as a frame cut off on a bus
        self._echo.clear()
        self._rx, self._eof, self._lowat = b"", False, 1
        self._tx.clear()
        deadline = time.monotonic() + timeout_s
        last = ""
        while time.monotonic() < deadline:
            alive.check_alive()
            try:
                sock = socket.create_connection(("127.0.0.1", self.port), timeout=1.0)
            except OSError as exc:
                last = str(exc)
                time.sleep(0.05)
                continue
            # Small writes: without TCP_NODELAY, Nagle's algorithm holds a line until the previous
            # one's delayed ACK (40 ms on loopback).
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.sock = sock
            self.tx_frames.append(0)
            if self.wire is not None:
                self.wire.write(b"# connect %d\n" % len(self.tx_frames))
            self._write(b"O\r")
            return
        raise PilError(
            f"QEMU's UART socket 127.0.0.1:{self.port} did not accept a connection "
            f"in {timeout_s:g} s ({last})"
        )

    def _write(self, data: bytes) -> None:
        if self.sock is None:
            raise PilError("the SLCAN link is not connected (QEMU not started)")
        if self._eof:  # the image ended (killed, a fault): a line nobody reads, like a bus without it
            self.counts["tx_dropped"] += data.count(b"\r")
            return
        try:
            self.sock.sendall(data)
        except (BrokenPipeError, ConnectionResetError):
            self._eof = True
            self.counts["tx_dropped"] += data.count(b"\r")
        except OSError as exc:
            raise RunError(f"sending on {self.iface} failed: {exc.strerror or exc} (QEMU ended?)") from None

    def send(self, can_id: int, data: bytes, own: bool = True) -> None:
        """One frame line (sent with the sample's others, at the next read); a frame of a listened ID
        comes back to the runner first: ours flagged MSG_CONFIRM, the second node's (``own`` False)
        as a received frame."""
        line = b"t%03X%d%s\r" % (can_id, len(data), data.hex().upper().encode())
        self._tx.append(line)
        if self.tx_frames:
            self.tx_frames[-1] += 1
        if self.wire is not None:
            self.wire.write(b"> " + line[:-1] + b"\n")
        if can_id in self.ids:
            self._echo.append((can_id, bytes(data), time.time(), own))

    def _flush(self) -> None:
        if self._tx:
            out = b"".join(self._tx)
            self._tx.clear()
            self._write(out)

    def _want(self) -> int:
        """Bytes to wait for (SO_RCVLOWAT, which poll honours on TCP): the rest of a frame line once its
        DLC has come, else 1. QEMU's UART sends one byte per segment; without it the host would wake
        for each of them, and on two cores those wake-ups take the CPU from QEMU's own threads."""
        r = self._rx
        if r[:1] != b"t":
            return 1
        if len(r) < 5:
            return 5 - len(r)
        dlc = r[4] - 0x30
        return max(1, 5 + 2 * dlc + 1 - len(r)) if 0 <= dlc <= 8 else 1

    def _line(self, deadline: float) -> bytes | None:
        """The next line from the image (without its CR), or None at the deadline or EOF."""
        while not self._lines:
            if self._eof or self.sock is None:
                return None
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self.sock.settimeout(left)
            want = self._want()
            if want != self._lowat:
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVLOWAT, want)
                self._lowat = want
            try:
                chunk = self.sock.recv(65536)
            except TimeoutError:
                return None
            except OSError:
                chunk = b""
            if not chunk:
                self._eof = True  # QEMU closed the socket (the image ended)
                return None
            self._take(chunk)
        return self._lines.popleft()

    def _take(self, chunk: bytes) -> None:
        """Bytes from the image: whole lines queued, the unfinished one kept for the next chunk."""
        parts = (self._rx + chunk).split(b"\r")
        self._rx = parts.pop()
        self._lines.extend(parts)

    def _next(self, timeout_s: float) -> tuple[int, bytes, float, bool] | None:
        self._flush()
        if self._echo:
            return self._echo.popleft()
        deadline = time.monotonic() + timeout_s
        while (line := self._line(deadline)) is not None:
            ts = time.time()
            self.counts["rx_lines"] += 1
            if line.startswith(b"\a"):  # BEL: the image refused a line of ours
                self.counts["bells"] += 1
                line = line.lstrip(b"\a")
            if line == b"z" or line == b"":
                self.counts["acks"] += 1
                continue
            frame = frame_line(line)
            if frame is None:
                self.counts["other_lines"] += 1
                continue
            if self.wire is not None:
                self.wire.write(b"< " + line + b"\n")
            if frame[0] in self.ids:
                return frame[0], frame[1], ts, False
        return None

    def recv(self) -> tuple[int, bytes, float, bool] | None:
        return self._next(self._timeout_s)

    def recvmsg(self, bufsize: int, ancbufsize: int) -> tuple[bytes, list[tuple[int, int, bytes]], int, Any]:
        got = self._next(self._recv_timeout_s)
        if got is None:
            raise TimeoutError
        cid, data, ts, own = got
        sec = int(ts)
        anc = [(socket.SOL_SOCKET, 35, TIMESPEC.pack(sec, int((ts - sec) * 1e9)))]  # SO_TIMESTAMPNS
        return FRAME.pack(cid, len(data), data), anc, MSG_CONFIRM if own else 0, None

    def collect(self) -> None:
        """Reads what the image wrote before it ended (QEMU killed), up to the end of the stream: those
        frames were on the line. Before the host writes to the closed socket again, whose answer (a
        TCP reset) would drop them unread."""
        if self.sock is None or self._eof:
            return
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVLOWAT, 1)
        self._lowat = 1
        self.sock.settimeout(2.0)
        while True:
            try:
                chunk = self.sock.recv(65536)
            except OSError:
                chunk = b""
            if not chunk:
                break
            self._take(chunk)
        self._eof = True

    def write_raw(self, data: bytes) -> None:
        """Bytes as they are (a test's malformed line)."""
        self._flush()
        self._write(data)

    def settimeout(self, timeout_s: float) -> None:
        self._timeout_s = timeout_s

    def set_recv_timeout(self, timeout_s: float) -> None:
        self._recv_timeout_s = timeout_s

    def check_up(self) -> None:
        if self._eof:
            raise RunError(
                f"the serial link {self.iface} closed: QEMU or the PIL image ended (see firmware.log)"
            )

    def close_channel(self) -> None:
        """SLCAN "C": the image reports its figures and exits (the socket stays open until it has)."""
        if self.sock is not None and not self._eof:
            try:
                self._flush()
                self.sock.sendall(b"C\r")
            except OSError:
                pass

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None
        if self.wire is not None:
            self.wire.close()
            self.wire = None


class SlcanNode:
    """The injector's second node on the PIL line (:meth:`SlcanLink.node`): what it sends goes to the
    image, and at the IDs the runner listens to, to the runner as a received frame (as a second
    SocketCAN node's frames reach the runner's socket)."""

    def __init__(self, link: SlcanLink) -> None:
        self.link = link
        self.iface = link.iface

    def send(self, can_id: int, data: bytes) -> None:
        self.link.send(can_id, data, own=False)

    def close(self) -> None:
        pass


# ---------------------------------------------------------------- QEMU as the firmware


@dataclass
class QemuFirmware(Firmware):
    """QEMU running the PIL image: started and stopped by the runner like the gear_fw process."""

    link: SlcanLink | None = None
    connect_timeout_s: float = 10.0
    #: After "C": how long the image may take to report and exit before QEMU is killed.
    stop_timeout_s: float = 10.0
    report: dict[str, Any] = field(default_factory=dict)
    #: QEMU's record of the UART's output (qemu_argv); a restarted image's goes to a new file, the
    #: previous one kept as uart.N.log (a line the killed image did not finish stays in its own file)
    uart_log: Path | None = None
    starts: int = 0

    def start(self) -> None:
        if self.uart_log is not None and self.starts and self.uart_log.exists():
            self.uart_log.rename(self.uart_log.with_suffix(f".{self.starts}.log"))
        self.starts += 1
        super().start()
        assert self.link is not None
        self.link.connect(self.connect_timeout_s, self)

    def kill(self) -> int:
        """SIGKILL (a fault); the frames the image wrote before are read off the line."""
        status = super().kill()
        if self.link is not None:
            self.link.collect()
        return status

    def check_alive(self) -> None:
        if self.proc is not None and self.proc.poll() is not None:
            raise RunError(
                f"QEMU ({self.binary.name}) exited early (status {self.proc.returncode}); "
                f"its output is in {self.log_path or 'the console'}"
            )

    def stop(self) -> dict[str, Any]:
        """Closes the channel (the image writes its figures and exits), waits, reads the figures. A
        stopped QEMU (a hung-firmware fault) is continued first, so that it reports too."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGCONT)
        if self.link is not None:
            self.link.close_channel()
        if self.proc is not None:
            try:
                self.proc.wait(timeout=self.stop_timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        text = self.log_path.read_text(errors="replace") if self.log_path and self.log_path.exists() else ""
        rep = parse_report(text)
        if self.proc is not None:
            rep["qemu_status"] = self.proc.returncode
        if self.link is not None:
            rep["link"] = {**self.link.counts, "tx_frames": list(self.link.tx_frames)}
        if not rep.get("reason"):
            rep["error"] = "the PIL image wrote no report (see firmware.log)"
        self.report = rep
        if self.stats_path is not None:
            self.stats_path.write_text(json.dumps(rep, indent=2) + "\n")
        return rep


def qemu_argv(machine: str, elf: Path, port: int, uart_log: Path, fw_args: Sequence[str] = ()) -> list[str]:
    """QEMU's command line: the board, -icount shift=0, semihosting, UART0 on a TCP chardev whose
    output (what the image sends) QEMU also records in ``uart_log``; ``fw_args`` (gear_fw's tuning
    options) reach the image as its semihosting command line (gear_pil_main.c: the words after the
    program's name)."""
    words = ["gear_pil", *fw_args]
    if any(not w or " " in w for w in words):
        raise PilError(f"a PIL image's option must be one word without blanks: {list(fw_args)}")
    semi = ",".join(["enable=on", "target=native", *("arg=" + w.replace(",", ",,") for w in words)])
    return [
        "-M",
        machine,
        "-nographic",
        "-monitor",
        "none",
        "-icount",
        "shift=0",
        "-semihosting-config",
        semi,
        "-chardev",
        f"socket,id=uart0,host=127.0.0.1,port={port},server=on,wait=on,nodelay=on,logfile={uart_log}",
        "-serial",
        "chardev:uart0",
        "-kernel",
        str(elf),
    ]


def make_pil(
    target: str, numeric: str, build: Path, out: Path, fw_args: Sequence[str] = ()
) -> tuple[QemuFirmware, SlcanLink]:
    """QEMU with the target's image and the link to its UART (not started); ``fw_args``: the tuning
    as gear_fw options (RunConfig.firmware_tuning_args)."""
    machine = BOARDS[target][0] if target in BOARDS else target
    qemu = require_qemu(machine)
    elf = pil_image(target, numeric, build)
    port = free_port()
    for old in (*out.glob("uart*.log"), out / "wire.log"):
        old.unlink(missing_ok=True)
    link = SlcanLink(port, [], f"slcan:127.0.0.1:{port} (QEMU {machine} UART0)", out / "wire.log")
    fw = QemuFirmware(
        Path(qemu),
        qemu_argv(machine, elf, port, out / "uart.log", fw_args),
        stats_path=out / "firmware_stats.json",
        log_path=out / "firmware.log",
        link=link,
        uart_log=out / "uart.log",
    )
    return fw, link


#: Faults that need a SocketCAN interface (the PIL line has none to set down).
SIL_ONLY_FAULTS = ("bus_down",)


def pil_runner(cfg: Any, out: Path, build: Path, target: str) -> Runner:
    """The plant runner (sil/bus/runner.py, as for the SIL) against the target's PIL image (cfg: a
    RunConfig, lock-step); PilError when the run cannot be made."""
    from sil.bus.runner import Runner

    if cfg.mode != "lockstep":
        raise PilError("the PIL targets run in lock-step only (--mode lockstep)")
    bad = sorted({f.kind for f in cfg.faults if f.kind in SIL_ONLY_FAULTS})
    if bad:
        raise PilError(f"fault {', '.join(bad)} needs a SocketCAN interface: run it with --target sil")
    # the bus's name in the logs and the report: the target (frames.log is candump's format)
    cfg = dataclasses.replace(cfg, iface=target)
    fw, link = make_pil(target, cfg.numeric, build, out, cfg.firmware_tuning_args())

    def factory(ids: list[int]) -> SlcanLink:
        link.ids = frozenset(ids)
        return link

    return Runner(cfg, out, fw, bus_factory=factory, node_factory=link.node)


def run_pil(cfg: Any, out: Path, build: Path, target: str) -> int:
    """One lock-step run against the PIL image (cfg: a RunConfig), faults included. Returns an exit
    status; on a failure the message names what is missing and the logs so far stay in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    try:
        pil_runner(cfg, out, build, target).run()
    except RunError as exc:
        err: RunError = exc
        log = out / "firmware.log"
        refused = PIL_CONFIG.findall(log.read_text(errors="replace")) if log.is_file() else []
        if refused:  # the image refused its tuning and ended with status 2 (gear_pil_main.c)
            err = PilError(f"the PIL image refused its tuning: {refused[-1]} (see {log})")
        print(f"gear-sil: PIL run failed: {err} (logs so far in {out})", file=sys.stderr)
        return 1
    return 0
