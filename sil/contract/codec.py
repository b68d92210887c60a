"""The checked codec of the gear CAN contract: encode and decode through cantools from the DBC.

Everything about a frame (ID, layout, scaling, ranges, cycle time, E2E data ID) comes from the DBC
(sil.contract.dbc); the E2E CRC and alive counter are sil.contract.e2e's. Bad input raises a
subclass of :class:`CanCodecError` with a one-line message. This is the codec for tests, tools and
everything off the hot path; the runner's per-sample frames use the view compiled from the same
DBC in sil.contract.hot.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import cantools
from cantools.database.can import Database, Message

from sil.contract.dbc import (
    COUNTER_SIGNAL,
    CRC_SIGNAL,
    DBC_PATH,
    SEQUENCE_SIGNALS,
    SignalValue,
    decode_signals,
    load_database,
    message_data_id,
)
from sil.contract.e2e import COUNTER_MODULO, Cause, Channel, CounterResult, e2e_crc

CLASSIC_DLC = 8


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


# ---------------------------------------------------------------- codec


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
        return message_data_id(self.message(key))

    def sequence(self, key: int | str) -> tuple[int, int] | None:
        """(start bit, length) of the frame's sequence signal (SEQUENCE_SIGNALS), or None."""
        msg = self.message(key)
        name = SEQUENCE_SIGNALS.get(msg.name)
        if name is None:
            return None
        sig = msg.get_signal_by_name(name)
        return int(sig.start), int(sig.length)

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
            decoded = decode_signals(msg, data)
        except (cantools.database.DecodeError, KeyError, ValueError) as exc:
            raise SignalRangeError(f"{msg.name}: cannot decode {bytes(data).hex()}: {exc}") from None
        frame = DecodedFrame(frame_id, msg.name, int(decoded[COUNTER_SIGNAL]), decoded)
        if check_range:
            self.check_range(frame)
        if decode_choices:
            frame = DecodedFrame(frame_id, msg.name, frame.counter, decode_signals(msg, data, choices=True))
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
    """Keeps one alive counter per frame ID, and the sequence of frames that have one (SEQUENCE_SIGNALS)
    when the caller does not give it: ``frame(key, signals)`` -> (frame ID, payload)."""

    codec: FrameCodec = field(default_factory=FrameCodec)
    counters: dict[int, int] = field(default_factory=dict)
    sequences: dict[int, int] = field(default_factory=dict)

    def frame(self, key: int | str, signals: Mapping[str, SignalValue]) -> tuple[int, bytes]:
        msg = self.codec.message(key)
        counter = self.counters.get(msg.frame_id, 0)
        seq_name = SEQUENCE_SIGNALS.get(msg.name)
        values = dict(signals)
        if seq_name is not None and seq_name not in values:
            values[seq_name] = self.sequences.get(msg.frame_id, 0)
        payload = self.codec.encode(msg.frame_id, values, counter)  # raises before the counters move
        self.counters[msg.frame_id] = (counter + 1) % COUNTER_MODULO
        if seq_name is not None:
            self.sequences[msg.frame_id] = (int(values[seq_name]) + 1) % 4096
        return msg.frame_id, payload


@dataclass
class FrameReceiver:
    """The checked receiver of every frame ID: sil.contract.e2e.Channel's rules (the DBC's, the
    firmware's) with cantools' decode and range check, and typed errors.

    ``accept`` returns the decoded frame or raises the typed error (DlcError, CrcError,
    CounterError, SignalRangeError, UnknownFrameError); ``rejected`` counts by cause (the Channel's
    cause names in lower case, ``unknown`` for an ID the DBC does not define) and only increases.
    ``channels`` holds each ID's Channel (state, counts); call its ``step()`` where the receiver
    has steps, for the timeout."""

    codec: FrameCodec = field(default_factory=FrameCodec)
    channels: dict[int, Channel] = field(default_factory=dict)
    rejected: dict[str, int] = field(default_factory=dict)

    def channel(self, frame_id: int) -> Channel:
        ch = self.channels.get(frame_id)
        if ch is None:
            ch = self.channels[frame_id] = Channel(
                self.codec.data_id(frame_id), sequence=self.codec.sequence(frame_id)
            )
        return ch

    def _count(self, cause: str) -> None:
        self.rejected[cause] = self.rejected.get(cause, 0) + 1

    def accept(self, frame_id: int, data: bytes) -> DecodedFrame:
        try:
            msg = self.codec.message(frame_id)
        except UnknownFrameError:
            self._count("unknown")
            raise
        ch = self.channel(frame_id)
        cause = ch.e2e(bytes(data))
        if cause is Cause.NONE:
            decoded = self.codec.decode(frame_id, data, check_range=False)
            try:
                self.codec.check_range(decoded)
            except SignalRangeError:
                ch.reject(Cause.RANGE)
                self._count("range")
                raise
            ch.accept()
            return decoded
        self._count(cause.name.lower())
        if cause is Cause.LENGTH:
            raise DlcError(f"{msg.name}: {len(data)} bytes, the DBC says {msg.length}")
        if cause is Cause.CRC:
            raise CrcError(f"{msg.name}: bad E2E CRC 0x{data[0]:02X}")
        result = CounterResult.REPEAT if cause is Cause.REPEAT else CounterResult.JUMP
        raise CounterError(f"{msg.name}: alive counter {data[1] & 0x0F} ({result.value})", result)
