"""The raw SocketCAN socket of the plant side, and absolute sleeps on CLOCK_MONOTONIC.

python-can's ``can.Bus(interface="socketcan")`` opens and configures the socket (filters, own
messages); the hot path then uses that socket directly with preallocated ``struct can_frame``
bytes, because python-can's ``Message`` round trip makes about 10 syscalls where 2 suffice, and in
user-mode Linux every syscall costs microseconds.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import socket
import struct
from pathlib import Path
from typing import Any, Protocol

import can

from sil.bus import RunError

FRAME = struct.Struct("=IB3x8s")  # struct can_frame
TIMESPEC = struct.Struct("@ll")  # struct timespec of SO_TIMESTAMPNS
ANC_SIZE = socket.CMSG_SPACE(TIMESPEC.size)
MSG_CONFIRM = 0x800  # recvmsg flag of our own frames echoed back (CAN_RAW_RECV_OWN_MSGS)


class Node(Protocol):
    """What sends frames on a bus: a :class:`FrameBus`, or a send-only second node (the fault
    injector's forgeries: a RawBus without IDs, or the PIL line's :class:`sil.bus.pil.SlcanNode`)."""

    iface: str

    def send(self, can_id: int, data: bytes) -> None: ...
    def close(self) -> None: ...


class FrameBus(Protocol):
    """What the plant runner's lock-step loop needs of a bus: :class:`RawBus` on SocketCAN, or the
    SLCAN link of a processor-in-the-loop target (sil/bus/pil.py). ``recvmsg`` has the raw socket's
    contract (``struct can_frame`` bytes, SO_TIMESTAMPNS ancillary data, MSG_CONFIRM for our own
    frames, TimeoutError when nothing came in time)."""

    iface: str

    def send(self, can_id: int, data: bytes) -> None: ...
    def recv(self) -> tuple[int, bytes, float, bool] | None: ...
    def recvmsg(
        self, bufsize: int, ancbufsize: int
    ) -> tuple[bytes, list[tuple[int, int, bytes]], int, Any]: ...
    def settimeout(self, timeout_s: float) -> None: ...
    def set_recv_timeout(self, timeout_s: float) -> None: ...
    def check_up(self) -> None: ...
    def close(self) -> None: ...


class RawBus:
    """python-can's SocketcanBus for set-up; its raw socket for the hot path.

    ``ids``: the frame IDs this socket receives (a kernel filter: frames of other IDs, e.g. a flood,
    never reach the process); ``own``: also our own frames of those IDs, echoed with their kernel
    timestamps (CAN_RAW_RECV_OWN_MSGS); ``rcvbuf``: a receive buffer of that many bytes (a small one
    makes the kernel drop what a flood queues instead of the process reading it)."""

    def __init__(self, iface: str, ids: list[int], *, own: bool = True, rcvbuf: int | None = None) -> None:
        filters = [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids]
        if not filters:  # a send-only socket: a filter no frame matches (an extended ID on a standard bus)
            filters = [{"can_id": 0x1FFFFFFF, "can_mask": 0x1FFFFFFF, "extended": True}]
        try:
            self.bus = can.Bus(
                interface="socketcan", channel=iface, receive_own_messages=own, can_filters=filters
            )
        except (OSError, can.CanError) as exc:
            raise RunError(
                f"cannot open CAN interface {iface}: {exc} (is vcan up? see sil/bus/canenv.py)"
            ) from None
        self.sock: socket.socket = self.bus.socket  # type: ignore[attr-defined]
        if rcvbuf is not None:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        self.iface = iface
        self.recvmsg = self.sock.recvmsg  # the hot path: the socket's own method
        self.settimeout = self.sock.settimeout

    def check_up(self) -> None:
        check_iface_up(self.iface)

    def send(self, can_id: int, data: bytes) -> None:
        try:
            self.sock.send(FRAME.pack(can_id, 8, data))
        except OSError as exc:
            raise RunError(
                f"sending on {self.iface} failed: {exc.strerror or exc} (interface down?)"
            ) from None

    def recv(self) -> tuple[int, bytes, float, bool] | None:
        """(can_id, data, kernel timestamp [s, CLOCK_REALTIME], own frame) or None on timeout."""
        try:
            raw, anc, flags, _ = self.sock.recvmsg(16, ANC_SIZE)
        except (TimeoutError, BlockingIOError):
            return None
        except OSError as exc:
            raise RunError(
                f"receiving on {self.iface} failed: {exc.strerror or exc} (interface down?)"
            ) from None
        can_id, dlc, data = FRAME.unpack(raw)
        ts = 0.0
        for level, _kind, blob in anc:
            if level == socket.SOL_SOCKET:
                sec, nsec = TIMESPEC.unpack_from(blob)
                ts = sec + nsec * 1e-9
        return can_id & 0x7FF, data[:dlc], ts, bool(flags & MSG_CONFIRM)

    def set_recv_timeout(self, timeout_s: float) -> None:
        """Blocking socket with a kernel receive timeout (SO_RCVTIMEO): one recvmsg syscall per
        frame, where Python's own timeout adds a poll() before each."""
        self.sock.settimeout(None)
        self.sock.setsockopt(
            socket.SOL_SOCKET,
            socket.SO_RCVTIMEO,
            TIMESPEC.pack(int(timeout_s), int((timeout_s % 1.0) * 1e6)),
        )

    def close(self) -> None:
        self.bus.shutdown()


def check_iface_up(iface: str) -> None:
    """RunError when the interface is down or gone (a vcan that is down swallows frames silently)."""
    try:
        state = (Path("/sys/class/net") / iface / "operstate").read_text().strip()
        flags = int((Path("/sys/class/net") / iface / "flags").read_text().strip(), 16)
    except (OSError, ValueError):
        raise RunError(f"the CAN interface {iface} is gone") from None
    if state == "down" or not flags & 0x1:  # IFF_UP
        raise RunError(f"the CAN interface {iface} went down during the run")


_libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


_CLOCK_MONOTONIC = 1
_TIMER_ABSTIME = 1
_EINTR = 4


def sleep_until_ns(deadline_ns: int) -> None:
    """clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME): wake at an absolute time, no drift."""
    ts = _Timespec(deadline_ns // 1_000_000_000, deadline_ns % 1_000_000_000)
    while _libc.clock_nanosleep(_CLOCK_MONOTONIC, _TIMER_ABSTIME, ctypes.byref(ts), None) == _EINTR:
        pass
