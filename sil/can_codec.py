"""The Python side of the gear CAN contract: encode and decode through cantools from can_dbc/gear.dbc.

Everything about a frame (ID, layout, scaling, ranges, cycle time, E2E data ID) comes from the DBC;
this module only adds what a DBC cannot express: the E2E CRC-8 (SAE J1850, poly 0x1D, init and final
XOR 0xFF, over the data ID low and high byte and payload bytes 1..7), the 4-bit alive counter, and
the worst-case bus load. Bad input raises a subclass of :class:`CanCodecError` with a one-line message.
"""

from __future__ import annotations

import argparse
import enum
import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import cantools
from cantools.database.can import Database, Message

DBC_PATH = Path(__file__).resolve().parents[1] / "can_dbc" / "gear.dbc"

CRC_SIGNAL = "CRC"
COUNTER_SIGNAL = "AliveCounter"
DATA_ID_ATTRIBUTE = "E2E_DataID"
CLASSIC_DLC = 8
COUNTER_MODULO = 16

SignalValue = float | int | str


class CanCodecError(ValueError):
    """Base of every codec error: the frame or value was refused; nothing was sent or decoded."""


class UnknownFrameError(CanCodecError):
    """A frame ID or message name that the DBC does not define."""


class DlcError(CanCodecError):
    """A payload whose length is not the DBC's (8 bytes for every frame here)."""


class CrcError(CanCodecError):
    """A payload whose E2E CRC does not match."""


class SignalRangeError(CanCodecError):
    """A missing, unknown, non-finite or out-of-range signal value (encode), or a decoded value
    outside the DBC's declared range (decode)."""


class CounterError(CanCodecError):
    """A repeated or skipped alive counter (see :class:`AliveCounterMonitor`)."""

    def __init__(self, message: str, result: CounterResult) -> None:
        super().__init__(message)
        self.result = result


# ---------------------------------------------------------------- CRC and alive counter


def crc8_j1850(data: bytes, init: int = 0xFF) -> int:
    """CRC-8 SAE J1850 (poly 0x1D, not reflected, final XOR 0xFF) of ``data``; check("123456789") = 0x4B.

    Bitwise on purpose: eight lines that mirror firmware/can/gear_e2e.c, no table to get wrong."""
    crc = init
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def e2e_crc(data_id: int, payload: bytes) -> int:
    """The E2E CRC of an 8-byte payload: CRC-8 over data ID low byte, high byte, payload[1:8]."""
    return crc8_j1850(bytes((data_id & 0xFF, (data_id >> 8) & 0xFF)) + bytes(payload[1:]))


class CounterResult(enum.Enum):
    OK = "ok"  # last + 1 (mod 16)
    SYNC = "sync"  # first counter seen: accepted as the reference
    REPEAT = "repeat"  # the same counter again: a duplicate; the reference is kept
    JUMP = "jump"  # frames skipped or reordered: the reference moves to the new counter


@dataclass
class AliveCounterMonitor:
    """Receiver-side alive-counter check of one frame ID (the same rules as gear_e2e_rx_check in C)."""

    last: int | None = None

    def check(self, counter: int) -> CounterResult:
        c = counter % COUNTER_MODULO
        if self.last is None:
            self.last = c
            return CounterResult.SYNC
        delta = (c - self.last) % COUNTER_MODULO
        if delta == 0:
            return CounterResult.REPEAT
        self.last = c
        return CounterResult.OK if delta == 1 else CounterResult.JUMP

    def reset(self) -> None:
        self.last = None


# ---------------------------------------------------------------- codec


@functools.cache
def load_database(path: Path = DBC_PATH) -> Database:
    """The DBC, loaded once, in cantools' strict mode (overlapping or out-of-frame signals fail)."""
    return cantools.database.load_file(str(path), strict=True)


@dataclass(frozen=True)
class DecodedFrame:
    frame_id: int
    name: str
    counter: int
    signals: dict[str, SignalValue]


class FrameCodec:
    """Encode and decode the gear frames with their CRC and counter, from the DBC."""

    def __init__(self, db: Database | None = None) -> None:
        self.db = db if db is not None else load_database()

    def message(self, key: int | str) -> Message:
        try:
            return (
                self.db.get_message_by_frame_id(key)
                if isinstance(key, int)
                else self.db.get_message_by_name(key)
            )
        except KeyError:
            shown = f"0x{key:03X}" if isinstance(key, int) else repr(key)
            raise UnknownFrameError(f"frame {shown} is not in {DBC_PATH.name}") from None

    def data_id(self, key: int | str) -> int:
        msg = self.message(key)
        return int(msg.dbc.attributes[DATA_ID_ATTRIBUTE].value)

    def encode(self, key: int | str, signals: Mapping[str, SignalValue], counter: int) -> bytes:
        """The 8 payload bytes of ``key`` with ``signals`` (physical values or choice names; CRC and
        AliveCounter are filled in here) and alive counter ``counter`` (0..15)."""
        msg = self.message(key)
        if isinstance(counter, bool) or not isinstance(counter, int) or not 0 <= counter < COUNTER_MODULO:
            raise SignalRangeError(f"{msg.name}: alive counter {counter!r} is not an integer in [0, 15]")
        values: dict[str, SignalValue] = {}
        for name, value in signals.items():
            if name in (CRC_SIGNAL, COUNTER_SIGNAL):
                continue
            values[name] = self._checked_value(msg, name, value)
        values[CRC_SIGNAL] = 0
        values[COUNTER_SIGNAL] = counter
        try:
            payload = bytearray(msg.encode(values, scaling=True, padding=False, strict=True))
        except (cantools.database.EncodeError, KeyError, ValueError) as exc:
            raise SignalRangeError(f"{msg.name}: cannot encode {dict(signals)!r}: {exc}") from None
        payload[0] = e2e_crc(self.data_id(msg.frame_id), bytes(payload))
        return bytes(payload)

    def _checked_value(self, msg: Message, name: str, value: SignalValue) -> SignalValue:
        try:
            sig = msg.get_signal_by_name(name)
        except KeyError:
            raise SignalRangeError(f"{msg.name} has no signal {name!r}") from None
        if isinstance(value, str):
            if sig.choices is None or value not in {str(v) for v in sig.choices.values()}:
                raise SignalRangeError(f"{msg.name}.{name}: {value!r} is not one of its named values")
            return value
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise SignalRangeError(f"{msg.name}.{name}: {value!r} is not a number")
        if not math.isfinite(value):
            raise SignalRangeError(f"{msg.name}.{name}: {value!r} is not finite")
        lo, hi = sig.minimum, sig.maximum
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise SignalRangeError(f"{msg.name}.{name} = {value!r} is outside its range [{lo}, {hi}]")
        return value

    def decode(
        self, frame_id: int, data: bytes, *, decode_choices: bool = False, check_range: bool = True
    ) -> DecodedFrame:
        """Checks, in this order, ID, length, CRC and (unless ``check_range`` is false; then call
        :meth:`check_range`) the declared range of every decoded value."""
        msg = self.message(frame_id)
        if len(data) != msg.length:
            raise DlcError(f"{msg.name}: {len(data)} bytes, the DBC says {msg.length}")
        want = e2e_crc(self.data_id(frame_id), bytes(data))
        if data[0] != want:
            raise CrcError(f"{msg.name}: CRC 0x{data[0]:02X}, expected 0x{want:02X}")
        try:
            decoded = msg.decode(bytes(data), decode_choices=False, scaling=True)
        except (cantools.database.DecodeError, KeyError, ValueError) as exc:
            raise SignalRangeError(f"{msg.name}: cannot decode {bytes(data).hex()}: {exc}") from None
        frame = DecodedFrame(frame_id, msg.name, int(decoded[COUNTER_SIGNAL]), dict(decoded))  # type: ignore[arg-type]
        if check_range:
            self.check_range(frame)
        if decode_choices:
            named = msg.decode(bytes(data), decode_choices=True, scaling=True)
            signals = {k: (v if isinstance(v, int | float) else str(v)) for k, v in named.items()}
            frame = DecodedFrame(frame_id, msg.name, frame.counter, signals)
        return frame

    def check_range(self, frame: DecodedFrame) -> None:
        """Raises SignalRangeError when a numeric value lies outside its DBC [minimum, maximum]."""
        msg = self.message(frame.frame_id)
        for name, value in frame.signals.items():
            if isinstance(value, str):
                continue
            sig = msg.get_signal_by_name(name)
            lo, hi = sig.minimum, sig.maximum
            # A raw value is exact; allow half an LSB so that the scaled float of the limit passes.
            tol = abs(sig.scale) / 2
            if (lo is not None and value < lo - tol) or (hi is not None and value > hi + tol):
                raise SignalRangeError(f"{msg.name}.{name} = {value!r} is outside its range [{lo}, {hi}]")


@dataclass
class FrameSender:
    """Keeps one alive counter per frame ID: ``frame(key, signals)`` -> (frame ID, payload)."""

    codec: FrameCodec = field(default_factory=FrameCodec)
    counters: dict[int, int] = field(default_factory=dict)

    def frame(self, key: int | str, signals: Mapping[str, SignalValue]) -> tuple[int, bytes]:
        msg = self.codec.message(key)
        counter = self.counters.get(msg.frame_id, 0)
        payload = self.codec.encode(msg.frame_id, signals, counter)  # raises before the counter moves
        self.counters[msg.frame_id] = (counter + 1) % COUNTER_MODULO
        return msg.frame_id, payload


@dataclass
class FrameReceiver:
    """Decodes with the alive-counter check per frame ID and counts every rejection by cause.

    ``accept`` returns the decoded frame or raises the typed error; ``rejected`` only increases. The
    checks run in the firmware's order (gear_app.h): length, CRC, alive counter, range, so a frame
    out of range still moves the counter reference."""

    codec: FrameCodec = field(default_factory=FrameCodec)
    monitors: dict[int, AliveCounterMonitor] = field(default_factory=dict)
    rejected: dict[str, int] = field(default_factory=dict)

    def accept(self, frame_id: int, data: bytes) -> DecodedFrame:
        try:
            decoded = self.codec.decode(frame_id, data, check_range=False)
            result = self.monitors.setdefault(frame_id, AliveCounterMonitor()).check(decoded.counter)
            if result in (CounterResult.REPEAT, CounterResult.JUMP):
                raise CounterError(
                    f"{decoded.name}: alive counter {decoded.counter} ({result.value})", result
                )
            self.codec.check_range(decoded)
        except CanCodecError as exc:
            cause = exc.result.value if isinstance(exc, CounterError) else type(exc).__name__
            self.rejected[cause] = self.rejected.get(cause, 0) + 1
            raise
        return decoded


# ---------------------------------------------------------------- bus load


def worst_case_frame_bits(dlc: int, extended: bool = False) -> int:
    """Worst-case length in bits of a classic CAN data frame, bit stuffing and the 3-bit interframe
    space included.

    Stuffing covers SOF, arbitration, control, data and CRC: g = 34 + 8 * dlc bits for an 11-bit ID
    (1 SOF + 11 ID + RTR + IDE + r0 + 4 DLC + 15 CRC), 54 + 8 * dlc for a 29-bit ID. After the first
    five equal bits every four more add a stuff bit, so at most floor((g - 1) / 4) stuff bits
    (Davis et al., 2007). The unstuffed tail is CRC delimiter, ACK slot, ACK delimiter, 7 EOF and
    3 IFS = 13 bits. For an 11-bit ID and 8 bytes: 98 + 13 + 24 = 135 bits (111 without stuffing)."""
    if not 0 <= dlc <= 8:
        raise ValueError(f"classic CAN DLC {dlc} is not in [0, 8]")
    g = (54 if extended else 34) + 8 * dlc
    return g + 13 + (g - 1) // 4


def nominal_frame_bits(dlc: int, extended: bool = False) -> int:
    """Length without any stuff bit (the best case), interframe space included."""
    return (54 if extended else 34) + 8 * dlc + 13


@dataclass(frozen=True)
class FrameLoad:
    name: str
    frame_id: int
    cycle_time_ms: int
    frames_per_s: float
    bits_worst: int
    bits_nominal: int


@dataclass(frozen=True)
class BusLoad:
    bitrate: int
    frames: tuple[FrameLoad, ...]

    @property
    def bits_per_s_worst(self) -> float:
        return sum(f.frames_per_s * f.bits_worst for f in self.frames)

    @property
    def bits_per_s_nominal(self) -> float:
        return sum(f.frames_per_s * f.bits_nominal for f in self.frames)

    @property
    def load_worst(self) -> float:
        return self.bits_per_s_worst / self.bitrate

    @property
    def load_nominal(self) -> float:
        return self.bits_per_s_nominal / self.bitrate

    def table(self) -> str:
        lines = [f"{'frame':<16} {'ID':>5} {'cycle':>7} {'frames/s':>9} {'bits':>5} {'bit/s':>8} {'load':>7}"]
        for f in self.frames:
            bps = f.frames_per_s * f.bits_worst
            lines.append(
                f"{f.name:<16} 0x{f.frame_id:03X} {f.cycle_time_ms:>5}ms {f.frames_per_s:>9.1f} "
                f"{f.bits_worst:>5} {bps:>8.0f} {bps / self.bitrate:>7.2%}"
            )
        lines.append(
            f"{'total':<16} {'':>5} {'':>7} {sum(f.frames_per_s for f in self.frames):>9.1f} {'':>5} "
            f"{self.bits_per_s_worst:>8.0f} {self.load_worst:>7.2%}"
        )
        lines.append(
            f"at {self.bitrate} bit/s: worst case (stuffed) {self.load_worst:.2%}, "
            f"without stuff bits {self.load_nominal:.2%}"
        )
        return "\n".join(lines)


def bus_load(bitrate: int = 500_000, db: Database | None = None) -> BusLoad:
    """Bus load of every frame of the DBC at its GenMsgCycleTime (every frame must have one)."""
    if bitrate <= 0:
        raise ValueError(f"bit rate {bitrate} is not positive")
    db = db if db is not None else load_database()
    frames = []
    for msg in sorted(db.messages, key=lambda m: m.frame_id):
        if not msg.cycle_time:
            raise CanCodecError(f"{msg.name} has no GenMsgCycleTime in the DBC")
        frames.append(
            FrameLoad(
                name=msg.name,
                frame_id=msg.frame_id,
                cycle_time_ms=msg.cycle_time,
                frames_per_s=1000.0 / msg.cycle_time,
                bits_worst=worst_case_frame_bits(msg.length, msg.is_extended_frame),
                bits_nominal=nominal_frame_bits(msg.length, msg.is_extended_frame),
            )
        )
    return BusLoad(bitrate=bitrate, frames=tuple(frames))


def _cmd_busload(args: argparse.Namespace) -> int:
    from sil.cli import CliError  # here: sil.cli imports this module

    if args.bitrate <= 0:
        raise CliError(f"--bitrate must be positive, got {args.bitrate}")
    print(bus_load(args.bitrate).table())
    return 0


def add_parser(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser("busload", help="worst-case CAN bus load of the DBC's frame set")
    p.add_argument("--bitrate", type=int, default=500_000, help="bit rate in bit/s (default 500000)")
    p.set_defaults(func=_cmd_busload)
