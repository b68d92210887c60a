"""Fast pack/unpack of the DBC's frames for the runner's hot path, derived from cantools at start.

cantools' ``Message.encode`` / ``decode`` cost tens of microseconds per frame; the lock-step loop
budget is a few hundred microseconds per sample for everything. So the layout (start bit, length,
signedness, scale, offset, declared range) of every signal is read once from the DBC through
cantools, and packing is then integer shifts on one 64-bit little-endian word (every signal of the
contract is Intel byte order, DLC 8). The E2E CRC-8 (SAE J1850, over the Data ID low and high byte
then payload bytes 1..7) uses a 256-entry table. tests/test_sil_frames.py checks both against
cantools and the CAN helper's codec on random values.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import cantools

#: The contract (INTERFACES.md); the runner reads it from here unless told otherwise.
DBC_PATH = Path(__file__).resolve().parents[1] / "can_dbc" / "gear.dbc"


@functools.cache
def torque_lsb_and_range(dbc_path: Path = DBC_PATH) -> tuple[float, float]:
    """The torque frame's resolution (one count) and physical limit, as the DBC states them."""
    sig = cantools.database.load_file(str(dbc_path)).get_message_by_name("GearTorqueCmd")
    torque = sig.get_signal_by_name("Torque")
    return float(torque.scale), float(torque.maximum)


def _crc8_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


CRC8_TABLE = _crc8_table()


def crc8_j1850(data: bytes, crc: int = 0xFF) -> int:
    """CRC-8 SAE J1850: poly 0x1D, init 0xFF, no reflection, final XOR 0xFF (check("123456789") = 0x4B)."""
    t = CRC8_TABLE
    for b in data:
        crc = t[crc ^ b]
    return crc ^ 0xFF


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


class FrameLayout:
    """One message's layout, with E2E (CRC in byte 0, alive counter in bits 8..11)."""

    def __init__(self, msg: cantools.database.can.Message) -> None:
        if msg.length != 8:
            raise ValueError(f"{msg.name}: the fast codec needs DLC 8, got {msg.length}")
        self.name = msg.name
        self.frame_id = msg.frame_id
        attrs = msg.dbc.attributes if msg.dbc is not None else {}
        self.data_id = int(attrs["E2E_DataID"].value) if "E2E_DataID" in attrs else msg.frame_id
        self._id_crc = CRC8_TABLE[CRC8_TABLE[0xFF ^ (self.data_id & 0xFF)] ^ (self.data_id >> 8)]
        self.signals: dict[str, SignalLayout] = {}
        for s in msg.signals:
            if s.byte_order != "little_endian" or s.multiplexer_ids:
                continue  # multiplexed pages (GearStatus) are decoded with cantools, off the hot path
            lo = s.minimum if s.minimum is not None else None
            hi = s.maximum if s.maximum is not None else None
            full_lo = -(1 << (s.length - 1)) if s.is_signed else 0
            full_hi = (1 << (s.length - 1)) - 1 if s.is_signed else (1 << s.length) - 1
            raw_lo = full_lo if lo is None else max(full_lo, round((lo - s.offset) / s.scale))
            raw_hi = full_hi if hi is None else min(full_hi, round((hi - s.offset) / s.scale))
            self.signals[s.name] = SignalLayout(
                s.name, s.start, s.length, s.is_signed, float(s.scale), float(s.offset), raw_lo, raw_hi
            )

    def crc(self, data: bytes) -> int:
        """The E2E CRC of a frame's bytes 1..7."""
        t = CRC8_TABLE
        crc = self._id_crc
        for b in data[1:8]:
            crc = t[crc ^ b]
        return crc ^ 0xFF

    def pack_raw(self, raw: Mapping[str, int]) -> bytes:
        """Bytes from raw signal values (CRC computed and put in byte 0; a given CRC is ignored)."""
        word = 0
        for name, value in raw.items():
            if name == "CRC":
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
        out = {}
        for s in self.signals.values():
            v = (word >> s.start) & s.mask
            if s.signed and v >> (s.length - 1):
                v -= 1 << s.length
            out[s.name] = v
        return out


class Contract:
    """The DBC's frames as fast layouts, plus the cantools database for everything else."""

    def __init__(self, dbc_path: Path = DBC_PATH) -> None:
        self.db = cantools.database.load_file(str(dbc_path))
        self.state = FrameLayout(self.db.get_message_by_name("GearPlantState"))
        self.torque = FrameLayout(self.db.get_message_by_name("GearTorqueCmd"))
        self.command = FrameLayout(self.db.get_message_by_name("GearCommand"))
        self.status_id = self.db.get_message_by_name("GearStatus").frame_id
        x = self.state.signals["X"]
        t = self.torque.signals["Torque"]
        self.x_scale = x.scale
        self.u_scale = t.scale
        # Precomputed pieces of the two hot-path frames.
        ys = self.state.signals["Y"]
        sc = self.state.signals["SampleCounter"]
        self._x_lim = (x.raw_min, x.raw_max)
        self._y_lim = (ys.raw_min, ys.raw_max)
        self._x_sh, self._y_sh, self._sc_sh = x.start, ys.start, sc.start
        self._sc_mask = sc.mask
        self._x_mask, self._y_mask = x.mask, ys.mask
        tq = self.torque.signals
        self._u_sh, self._u_len = tq["Torque"].start, tq["Torque"].length
        self._ans_sh, self._ans_mask = tq["AnsweredSample"].start, tq["AnsweredSample"].mask
        self.sample_modulus = sc.mask + 1
        # Torque-frame flag bits inside byte 4 (bits 32..39 of the frame).
        self.fault_bit = 1 << (tq["Fault"].start - 32)
        self.stale_bit = 1 << (tq["StaleInput"].start - 32)
        self.mode_mask = tq["ActiveController"].mask << (tq["ActiveController"].start - 32)

    def state_raw(self, x: float, y: float) -> tuple[int, int]:
        """Raw counts of x and y, rounded to the nearest count and clamped to the declared range."""
        xr = round(x / self.x_scale)
        yr = round(y / self.x_scale)
        lo, hi = self._x_lim
        xr = lo if xr < lo else hi if xr > hi else xr
        lo, hi = self._y_lim
        yr = lo if yr < lo else hi if yr > hi else yr
        return xr, yr

    def pack_state(self, counter: int, x_raw: int, y_raw: int, sample: int) -> bytes:
        """GearPlantState bytes: counter mod 16, sample mod 4096, x and y raw (already in range)."""
        word = (
            ((counter & 0xF) << 8)
            | ((x_raw & self._x_mask) << self._x_sh)
            | ((y_raw & self._y_mask) << self._y_sh)
            | ((sample & self._sc_mask) << self._sc_sh)
        )
        data = bytearray(word.to_bytes(8, "little"))
        data[0] = self.state.crc(data)
        return bytes(data)

    def unpack_state_counter(self, data: bytes) -> int:
        """SampleCounter of GearPlantState bytes."""
        return (int.from_bytes(data, "little") >> self._sc_sh) & self._sc_mask

    def unpack_torque(self, data: bytes) -> tuple[bool, int, int]:
        """(CRC good, Torque raw, AnsweredSample) of GearTorqueCmd bytes."""
        word = int.from_bytes(data, "little")
        u = (word >> self._u_sh) & ((1 << self._u_len) - 1)
        if u >> (self._u_len - 1):
            u -= 1 << self._u_len
        ok = len(data) == 8 and self.torque.crc(data) == data[0]
        return ok, u, (word >> self._ans_sh) & self._ans_mask
