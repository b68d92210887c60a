"""Worst-case bus load of the DBC's frame set (classic CAN, bit stuffing included)."""

from __future__ import annotations

from dataclasses import dataclass

from cantools.database.can import Database

from sil.contract.dbc import load_database, sil_only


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
    """Bus load of every frame of the DBC at its GenMsgCycleTime (every frame must have one), less the
    SIL-only ones (the lock-step tick is not on a vehicle's bus)."""
    if bitrate <= 0:
        raise ValueError(f"bit rate {bitrate} is not positive")
    db = db if db is not None else load_database()
    frames = []
    for msg in sorted(db.messages, key=lambda m: m.frame_id):
        if sil_only(msg):
            continue
        if not msg.cycle_time:
            raise ValueError(f"{msg.name} has no GenMsgCycleTime in the DBC")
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
