"""E2E protection of every frame: CRC-8 SAE J1850 over data ID and payload, 4-bit alive counter.

The rules (stated once, in the DBC's comments, and implemented the same way in C in
firmware/can/gear_e2e.c): byte 0 is the CRC-8 (polynomial 0x1D, init 0xFF, no reflection, final
XOR 0xFF; check value 0x4B for "123456789") over the data ID's low byte, its high byte, then
payload bytes 1..7; bits 8..11 are the alive counter, +1 (mod 16) per frame sent. A receiver
takes the first counter it sees as its reference (SYNC), accepts +1 (OK), and rejects the same
counter again (REPEAT, a duplicate: the reference stays) or any other step (JUMP: frames lost or
reordered; the reference moves to the new counter). Frames with a sequence signal (SampleCounter,
CommandSequence: 12 bits, +1 per frame) have it checked with the counter: a sequence that does not
follow is a JUMP too, and its reference moves with the counter's.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

COUNTER_MODULO = 16
_POLY = 0x1D


def _table() -> tuple[int, ...]:
    out = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ _POLY) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        out.append(crc)
    return tuple(out)


#: CRC-8 SAE J1850 lookup table (the bitwise definition, evaluated once per byte value).
CRC8_TABLE = _table()


def crc8_j1850(data: bytes, init: int = 0xFF) -> int:
    """CRC-8 SAE J1850 of ``data`` (final XOR 0xFF included); crc8_j1850(b"123456789") = 0x4B."""
    t = CRC8_TABLE
    crc = init
    for b in data:
        crc = t[crc ^ b]
    return crc ^ 0xFF


def id_seed(data_id: int) -> int:
    """The CRC register after the data ID's two bytes: each frame's CRC starts from this."""
    t = CRC8_TABLE
    return t[t[0xFF ^ (data_id & 0xFF)] ^ ((data_id >> 8) & 0xFF)]


def e2e_crc(data_id: int, payload: bytes) -> int:
    """The E2E CRC of an 8-byte payload: CRC-8 over data ID low byte, high byte, payload[1:8]."""
    t = CRC8_TABLE
    crc = id_seed(data_id)
    for b in payload[1:8]:
        crc = t[crc ^ b]
    return crc ^ 0xFF


class CounterResult(enum.Enum):
    OK = "ok"  # last + 1 (mod 16)
    SYNC = "sync"  # first counter seen: accepted as the reference
    REPEAT = "repeat"  # the same counter again: a duplicate; the reference is kept
    JUMP = "jump"  # frames skipped or reordered: the reference moves to the new counter


@dataclass
class AliveCounterMonitor:
    """Receiver-side alive-counter check of one frame ID (the rules of the module docstring)."""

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


class Cause(enum.IntEnum):
    """Why a frame was rejected (the DBC's StateLastReject / CommandLastReject values; ANSWER is the
    actuator side's own check of a torque frame's AnsweredSample)."""

    NONE = 0
    LENGTH = 1
    CRC = 2
    REPEAT = 3
    JUMP = 4
    RANGE = 5
    TIMEOUT = 6  # not a frame: a transition to LOST
    ANSWER = 7


class Supervision(enum.IntEnum):
    """A channel's state (the DBC's StateSupervision values)."""

    OK = 0
    RECOVERING = 1
    LOST = 2


@dataclass
class Channel:
    """The receiver of one frame ID under the contract's supervision rules (the DBC's database
    comment; the same as firmware/app/gear_app.c's gear_sup_t): checks in the order LENGTH, CRC,
    counter (REPEAT, JUMP), then the caller's value checks (RANGE, ANSWER), one counted cause per
    rejected frame; a step without an accepted frame is stale; ``timeout_steps`` stale steps in a row
    make the channel LOST (one TIMEOUT; the counter reference is forgotten); ``resume_frames``
    accepted frames in a row make it OK again (RECOVERING while counting). Channels start LOST.
    Counts only increase."""

    data_id: int
    timeout_steps: int = 3
    resume_frames: int = 5
    #: (start bit, length) of the frame's sequence signal, checked with the alive counter, or None
    sequence: tuple[int, int] | None = None
    state: Supervision = Supervision.LOST
    fresh: bool = False
    stale_steps: int = 0
    good_run: int = 0
    accepted: int = 0
    last_reject: Cause = Cause.NONE
    counts: dict[Cause, int] = field(default_factory=lambda: {c: 0 for c in Cause if c is not Cause.NONE})
    monitor: AliveCounterMonitor = field(default_factory=AliveCounterMonitor)
    last_seq: int = 0

    def __post_init__(self) -> None:
        self._seed = id_seed(self.data_id)
        if not (1 <= self.timeout_steps <= 10000 and 1 <= self.resume_frames <= 10000):
            raise ValueError(f"timeout_steps and resume_frames must be in [1, 10000], got {self}")

    def reject(self, cause: Cause) -> Cause:
        """A rejected frame, counted by cause; a frame of the stream refused (REPEAT, JUMP, RANGE,
        ANSWER) or a TIMEOUT restarts the resume count, a LENGTH or CRC failure does not (the frame
        is not attributable to the sender: noise, or another node)."""
        self.counts[cause] += 1
        self.last_reject = cause
        if cause not in (Cause.LENGTH, Cause.CRC):
            self.good_run = 0
        return cause

    def e2e(self, data: bytes) -> Cause:
        """LENGTH, CRC and the alive counter of one frame; NONE when they pass (the counter reference
        has moved). The caller then checks the values and calls accept() or reject()."""
        if len(data) != 8:
            return self.reject(Cause.LENGTH)
        t = CRC8_TABLE
        crc = self._seed
        for b in data[1:8]:
            crc = t[crc ^ b]
        if crc ^ 0xFF != data[0]:
            return self.reject(Cause.CRC)
        synced = self.monitor.last is not None
        result = self.monitor.check(data[1] & 0x0F)
        if result is CounterResult.REPEAT:
            return self.reject(Cause.REPEAT)  # both references kept
        if self.sequence is not None:
            start, length = self.sequence
            seq = (int.from_bytes(data, "little") >> start) & ((1 << length) - 1)
            if result is CounterResult.OK and synced and seq != (self.last_seq + 1) % (1 << length):
                result = CounterResult.JUMP  # the counter fits, the longer sequence does not
            self.last_seq = seq  # with the counter's reference
        if result is CounterResult.JUMP:
            return self.reject(Cause.JUMP)
        return Cause.NONE

    def accept(self) -> Cause:
        self.accepted += 1
        self.fresh = True
        if self.state is not Supervision.OK:
            self.good_run += 1
            self.state = Supervision.OK if self.good_run >= self.resume_frames else Supervision.RECOVERING
        return Cause.NONE

    def step(self) -> bool:
        """One receiver step: consumes the fresh mark and applies the timeout; returns whether a frame
        was accepted since the previous step."""
        fresh = self.fresh
        self.fresh = False
        if fresh:
            self.stale_steps = 0
            return True
        self.stale_steps += 1
        if self.stale_steps >= self.timeout_steps and self.state is not Supervision.LOST:
            self.reject(Cause.TIMEOUT)
            self.state = Supervision.LOST
            self.monitor.reset()
            self.last_seq = 0
        return False

    def summary(self) -> dict[str, object]:
        """Counts by cause (lower-case names), accepted frames and the state, for metrics.json."""
        out: dict[str, object] = {c.name.lower(): n for c, n in self.counts.items()}
        out.update(accepted=self.accepted, state=self.state.name, last_reject=self.last_reject.name)
        return out
