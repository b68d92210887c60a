"""The hot-path view of the contract: the per-sample frames packed and unpacked with integer shifts.

cantools' ``Message.encode`` / ``decode`` cost tens of microseconds per frame, and the lock-step
loop's budget for everything is a few hundred microseconds per sample. So the layout (start bit,
length, signedness, scale, offset, declared range) of every signal is compiled once from the
DBC (sil.contract.dbc.load_database) into shifts and masks on one 64-bit little-endian word
(every signal of the contract is Intel byte order, DLC 8); the E2E CRC uses sil.contract.e2e's
table from the data ID's precomputed seed. Nothing here repeats a number of the DBC.
tests/test_sil_frames.py holds this view to cantools and the checked codec on random frames.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import NamedTuple

from cantools.database.can import Database, Message

from sil.contract import dbc
from sil.contract.dbc import load_database, to_counts
from sil.contract.e2e import CRC8_TABLE, id_seed


@dataclass(frozen=True)
class SignalLayout:
    name: str
    start: int
    length: int
    signed: bool
    scale: float
    offset: float
    raw_min: int
    raw_max: int

    @property
    def mask(self) -> int:
        return (1 << self.length) - 1

    def get(self, word: int) -> int:
        """The raw value of this signal in a frame's 64-bit word."""
        v = (word >> self.start) & self.mask
        if self.signed and v >> (self.length - 1):
            v -= 1 << self.length
        return v


class FrameLayout:
    """One message's layout, with E2E (CRC in byte 0, alive counter in bits 8..11)."""

    def __init__(self, msg: Message) -> None:
        if msg.length != 8:
            raise ValueError(f"{msg.name}: the hot-path codec needs DLC 8, got {msg.length}")
        self.name = msg.name
        self.frame_id = msg.frame_id
        self.data_id = dbc.message_data_id(msg)
        self.seed = id_seed(self.data_id)
        self.signals: dict[str, SignalLayout] = {}
        for s in msg.signals:
            if s.byte_order != "little_endian" or s.multiplexer_ids:
                continue  # multiplexed pages (GearStatus) are decoded with cantools, off the hot path
            full_lo = -(1 << (s.length - 1)) if s.is_signed else 0
            full_hi = (1 << (s.length - 1)) - 1 if s.is_signed else (1 << s.length) - 1
            raw_lo = full_lo if s.minimum is None else max(full_lo, round((s.minimum - s.offset) / s.scale))
            raw_hi = full_hi if s.maximum is None else min(full_hi, round((s.maximum - s.offset) / s.scale))
            self.signals[s.name] = SignalLayout(
                s.name, s.start, s.length, s.is_signed, float(s.scale), float(s.offset), raw_lo, raw_hi
            )

    def crc(self, data: bytes | bytearray) -> int:
        """The E2E CRC of a frame's bytes 1..7."""
        t = CRC8_TABLE
        crc = self.seed
        for b in data[1:8]:
            crc = t[crc ^ b]
        return crc ^ 0xFF

    def pack_raw(self, raw: Mapping[str, int]) -> bytes:
        """Bytes from raw signal values (CRC computed and put in byte 0; a given CRC is ignored)."""
        word = 0
        for name, value in raw.items():
            if name == dbc.CRC_SIGNAL:
                continue
            s = self.signals[name]
            if not s.raw_min <= value <= s.raw_max:
                raise ValueError(f"{self.name}.{name}: raw {value} outside [{s.raw_min}, {s.raw_max}]")
            word |= (value & s.mask) << s.start
        data = bytearray(word.to_bytes(8, "little"))
        data[0] = self.crc(data)
        return bytes(data)

    def unpack_raw(self, data: bytes) -> dict[str, int]:
        """Raw signal values of a frame's bytes (no checks)."""
        word = int.from_bytes(data, "little")
        return {s.name: s.get(word) for s in self.signals.values()}


class TorqueFrame(NamedTuple):
    """GearTorqueCmd, unpacked. ``crc_ok`` and ``length_ok`` are the E2E checks' inputs."""

    length_ok: bool
    crc_ok: bool
    counter: int
    torque_raw: int
    mode: int
    saturated: bool
    fault: bool
    stale_input: bool
    command_stale: bool
    answered: int


class HotCodec:
    """The per-sample frames (state out, torque in, command out) of the DBC as shifts and masks."""

    def __init__(self, db: Database | None = None) -> None:
        self.db = db if db is not None else load_database()
        self.state = FrameLayout(self.db.get_message_by_name(dbc.STATE))
        self.torque = FrameLayout(self.db.get_message_by_name(dbc.TORQUE))
        self.command = FrameLayout(self.db.get_message_by_name(dbc.COMMAND))
        self.status = FrameLayout(self.db.get_message_by_name(dbc.STATUS))
        self.status_id = self.status.frame_id
        self.tick = FrameLayout(self.db.get_message_by_name(dbc.TICK))
        self._tick_sig = self.tick.signals["Tick"]
        self._tick_cnt = self.tick.signals[dbc.COUNTER_SIGNAL]
        self._cmd_seq = self.command.signals["CommandSequence"]
        st = self.state.signals
        self._x, self._y, self._sc = st["X"], st["Y"], st["SampleCounter"]
        self._cnt = st[dbc.COUNTER_SIGNAL]
        self.x_scale = self._x.scale
        self.y_scale = self._y.scale
        self.sample_modulus = self._sc.mask + 1
        tq = self.torque.signals
        self._u = tq["Torque"]
        self.u_scale = self._u.scale
        self.torque_raw_max = self._u.raw_max
        self._tq = (
            tq[dbc.COUNTER_SIGNAL],
            tq["ActiveController"],
            tq["Saturated"],
            tq["Fault"],
            tq["StaleInput"],
            tq["CommandStale"],
            tq["AnsweredSample"],
        )
        self.reference_scale = self.command.signals["Reference"].scale

    def state_raw(self, x: float, y: float) -> tuple[int, int]:
        """Raw counts of x and y (the sensor's quantisation), clamped to the declared range."""
        xs, ys = self._x, self._y
        xr = to_counts(x, xs.scale)
        yr = to_counts(y, ys.scale)
        xr = xs.raw_min if xr < xs.raw_min else xs.raw_max if xr > xs.raw_max else xr
        yr = ys.raw_min if yr < ys.raw_min else ys.raw_max if yr > ys.raw_max else yr
        return xr, yr

    def pack_state(self, counter: int, x_raw: int, y_raw: int, sample: int) -> bytes:
        """GearPlantState bytes: alive counter mod 16, x and y raw (in range), sample mod 4096."""
        xs, ys, sc, cn = self._x, self._y, self._sc, self._cnt
        word = (
            ((counter & cn.mask) << cn.start)
            | ((x_raw & xs.mask) << xs.start)
            | ((y_raw & ys.mask) << ys.start)
            | ((sample & sc.mask) << sc.start)
        )
        data = bytearray(word.to_bytes(8, "little"))
        data[0] = self.state.crc(data)
        return bytes(data)

    def pack_tick(self, counter: int, tick: int) -> bytes:
        """SilTick bytes: alive counter mod 16, the sample number mod 4096."""
        t, cn = self._tick_sig, self._tick_cnt
        word = ((counter & cn.mask) << cn.start) | ((tick & t.mask) << t.start)
        data = bytearray(word.to_bytes(8, "little"))
        data[0] = self.tick.crc(data)
        return bytes(data)

    def state_sample(self, data: bytes) -> int:
        """SampleCounter of GearPlantState bytes."""
        return self._sc.get(int.from_bytes(data, "little"))

    def unpack_torque(self, data: bytes) -> TorqueFrame:
        """Every field of GearTorqueCmd bytes (no check: see sil.contract.e2e for those)."""
        word = int.from_bytes(data, "little")
        cn, mode, sat, fault, stale, cstale, ans = self._tq
        u = (word >> self._u.start) & self._u.mask
        if u >> (self._u.length - 1):
            u -= 1 << self._u.length
        ok = len(data) == 8
        return TorqueFrame(
            ok,
            ok and self.torque.crc(data) == data[0],
            (word >> cn.start) & cn.mask,
            u,
            (word >> mode.start) & mode.mask,
            bool((word >> sat.start) & sat.mask),
            bool((word >> fault.start) & fault.mask),
            bool((word >> stale.start) & stale.mask),
            bool((word >> cstale.start) & cstale.mask),
            (word >> ans.start) & ans.mask,
        )
