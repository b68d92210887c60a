"""Deterministic fault injection between the two ends of the bus, addressed by sample number.

The injector sits in the plant runner's lock-step loop, where every sample is one exchange: the
plant side's frames of sample k (the command frame every 10 samples, the state frame, then the SIL
tick that makes the firmware step), and the firmware's answer to that tick. A fault acts on one of
our frames in one direction over samples [start, start + samples):

to the firmware (GearPlantState ``state``, GearCommand ``command``), on what the plant side sends:
  ``drop`` (not sent), ``delay`` (sent ``param`` samples later instead), ``duplicate`` (sent
  ``1 + per_sample`` times), ``corrupt`` (``param`` bits flipped, at positions drawn from the seed),
  ``replay`` (the frame of ``param`` samples earlier sent instead);
to the plant side (GearTorqueCmd ``torque``, GearStatus ``status``), on what its receiver gets of
  the firmware's frame (the frame itself was on the bus; the fault is on the receive path):
  ``drop``, ``delay``, ``duplicate``, ``corrupt``, ``replay`` likewise;
forgeries at any of our IDs (also the SilTick, ``tick``), sent on the bus from a second node (the
  injector's own socket), before the tick so that they reach the receivers first:
  ``forge_random`` (random payload), ``forge_counter``
  (a valid CRC with a repeated counter), ``forge_range`` (a valid CRC and the next counter, a value
  outside its declared range), ``per_sample`` of them per sample;
events: ``bus_down`` (the interface is set down for the samples, then up), ``kill_firmware`` (the
  firmware process is killed at ``start`` and restarted ``samples`` later), ``hang_firmware`` (the
  firmware process is stopped, SIGSTOP, at ``start`` and never resumed: the run must end, with the
  runner's "the firmware is silent"), ``stop_plant`` (the plant sends no state frames for the
  samples; the tick goes on).

Everything random is drawn from ``random.Random(seed, fault index, sample)``: a campaign is the same
every time. :class:`Injector` keeps what it did (``log``), which the campaign's verdicts read.
"""

from __future__ import annotations

import random
from collections import defaultdict
from dataclasses import dataclass
from typing import Any

from sil.contract import dbc
from sil.contract.e2e import CRC8_TABLE, id_seed
from sil.contract.hot import FrameLayout, HotCodec
from sil.errors import ParameterError, check_choice, check_int

FRAME_KINDS = ("drop", "delay", "duplicate", "corrupt", "replay")
FORGE_KINDS = ("forge_random", "forge_counter", "forge_range")
EVENT_KINDS = ("bus_down", "kill_firmware", "hang_firmware", "stop_plant")
KINDS = FRAME_KINDS + FORGE_KINDS + EVENT_KINDS
TO_FIRMWARE = ("state", "command")
TO_PLANT = ("torque", "status")
FRAMES = TO_FIRMWARE + TO_PLANT
#: Frames only a forgery can target: the SIL tick has no frame faults (a lost tick is a hung rig).
FORGE_ONLY = ("tick",)


@dataclass(frozen=True)
class Fault:
    """One fault (module docstring): what, on which frame, from which sample, for how long."""

    kind: str
    frame: str = "state"
    start: int = 0
    samples: int = 1
    per_sample: int = 1
    param: int = 1

    def __post_init__(self) -> None:
        check_choice("kind", self.kind, KINDS)
        if self.kind in FORGE_KINDS:
            check_choice("frame", self.frame, FRAMES + FORGE_ONLY)
        elif self.kind not in EVENT_KINDS:
            check_choice("frame", self.frame, FRAMES)
        if self.kind == "forge_counter" and self.frame == "status":
            raise ParameterError(
                "forge_counter needs a frame with one counter: state, command, torque, tick", "frame"
            )
        if self.kind == "forge_range" and self.frame not in ("state", "command", "torque"):
            raise ParameterError(
                f"forge_range needs a frame with a declared range narrower than its field: state, command, "
                f"torque, not {self.frame}",
                "frame",
            )
        check_int("start", self.start, 0, 10**8)
        check_int("samples", self.samples, 1, 10**8)
        check_int("per_sample", self.per_sample, 1, 10000)
        check_int("param", self.param, 0, 4096)
        if self.kind in ("delay", "replay") and self.param < 1:
            raise ParameterError(f"{self.kind} needs param >= 1 sample, got {self.param}", "param")
        if self.kind == "corrupt" and not 1 <= self.param <= 64:
            raise ParameterError(f"corrupt flips param bits in [1, 64], got {self.param}", "param")

    def active(self, k: int) -> bool:
        return self.start <= k < self.start + self.samples

    @property
    def end(self) -> int:
        return self.start + self.samples


def flip_bits(data: bytes, rng: random.Random, n: int) -> bytes:
    """``data`` with ``n`` distinct bits flipped (positions from ``rng``)."""
    out = bytearray(data)
    for pos in rng.sample(range(8 * len(out)), n):
        out[pos // 8] ^= 1 << (pos % 8)
    return bytes(out)


def _field_max(length: int, signed: bool) -> int:
    return (1 << (length - 1)) - 1 if signed else (1 << length) - 1


def _with_crc(layout: FrameLayout, payload: bytearray) -> bytes:
    crc = id_seed(layout.data_id)
    for b in payload[1:8]:
        crc = CRC8_TABLE[crc ^ b]
    payload[0] = crc ^ 0xFF
    return bytes(payload)


class Injector:
    """The faults of one run, applied by the lock-step runner at its hooks (module docstring)."""

    def __init__(self, faults: list[Fault] | tuple[Fault, ...], codec: HotCodec, seed: int = 0) -> None:
        self.faults = list(faults)
        self.codec = codec
        self.seed = seed
        self.layouts: dict[str, FrameLayout] = {
            "state": codec.state,
            "command": codec.command,
            "torque": codec.torque,
            "tick": codec.tick,
        }
        self.ids = {
            "state": codec.state.frame_id,
            "command": codec.command.frame_id,
            "torque": codec.torque.frame_id,
            "status": codec.status_id,
            "tick": codec.tick.frame_id,
        }
        self.history: dict[str, list[tuple[int, bytes]]] = defaultdict(list)  # frames seen, by kind
        self.delayed: dict[int, list[tuple[str, bytes]]] = defaultdict(list)  # due sample -> frames
        self.log: list[dict[str, Any]] = []  # what the injector did
        self.counts: dict[str, int] = defaultdict(int)
        self.last_counter: dict[str, int] = {}
        self.last_seq: dict[str, int] = {}
        #: the sequence signal of each frame that has one (the DBC's SEQUENCE_SIGNALS; the tick's Tick)
        self.seq_signal = {
            frame: layout.signals[name]
            for frame, layout in self.layouts.items()
            for name in (dbc.SEQUENCE_SIGNALS.get(layout.name, "Tick" if frame == "tick" else ""),)
            if name in layout.signals
        }

    def _rng(self, i: int, k: int, salt: int = 0) -> random.Random:
        return random.Random((self.seed * 1_000_003 + i) * 10_000_019 + k * 31 + salt)

    def _note(self, k: int, kind: str, frame: str, n: int = 1) -> None:
        self.counts[f"{kind}:{frame}"] += n
        if len(self.log) < 100_000:
            self.log.append({"sample": k, "kind": kind, "frame": frame, "n": n})

    def frame(self, k: int, frame: str, data: bytes) -> list[bytes]:
        """One frame of ``frame`` at sample k through the frame faults: what goes on (to the
        firmware: what is sent; to the plant: what its receiver gets), in order. The frame itself
        is kept for later replays; delayed frames come back from :meth:`due`."""
        self.history[frame].append((k, data))
        if len(self.history[frame]) > 4096:
            del self.history[frame][:2048]
        self.sent(frame, data)
        out = [data]
        for i, f in enumerate(self.faults):
            if f.kind not in FRAME_KINDS or f.frame != frame or not f.active(k):
                continue
            if f.kind == "drop":
                out = []
            elif f.kind == "delay":
                self.delayed[k + f.param].extend((frame, d) for d in out)
                out = []
            elif f.kind == "duplicate":
                out = [d for d in out for _ in range(1 + f.per_sample)]
            elif f.kind == "corrupt":
                out = [flip_bits(d, self._rng(i, k), f.param) for d in out]
            elif f.kind == "replay":
                old = [d for kk, d in self.history[frame] if kk == k - f.param]
                out = old[:1] if old else out
            self._note(k, f.kind, frame)
        return out

    def sent(self, frame: str, data: bytes) -> None:
        """A frame of ``frame`` went on the bus: its counter is what forge_counter repeats, its
        sequence + 1 what forge_range carries (so that the sequence check passes and RANGE is
        the cause)."""
        self.last_counter[frame] = data[1] & 0x0F if len(data) > 1 else 0
        sig = self.seq_signal.get(frame)
        if sig is not None and len(data) == 8:
            self.last_seq[frame] = (int.from_bytes(data, "little") >> sig.start) & sig.mask

    def due(self, k: int, frame: str) -> list[bytes]:
        """Delayed frames of ``frame`` that are due at sample k."""
        due = [d for fr, d in self.delayed.get(k, []) if fr == frame]
        if k in self.delayed:
            self.delayed[k] = [(fr, d) for fr, d in self.delayed[k] if fr != frame]
        return due

    def forgeries(self, k: int) -> list[tuple[int, bytes]]:
        """Frames the second node sends at sample k: (frame ID, payload)."""
        out: list[tuple[int, bytes]] = []
        for i, f in enumerate(self.faults):
            if f.kind not in FORGE_KINDS or not f.active(k):
                continue
            rng = self._rng(i, k, 1)
            fid = self.ids[f.frame]
            layout = self.layouts.get(f.frame)
            for j in range(f.per_sample):
                if f.kind == "forge_random" or layout is None:
                    data = rng.randbytes(8)
                else:
                    data = self._forge_valid(f, layout, rng, j)
                out.append((fid, data))
            self._note(k, f.kind, f.frame, f.per_sample)
        return out

    def _forge_valid(self, f: Fault, layout: FrameLayout, rng: random.Random, j: int) -> bytes:
        """A frame with a valid CRC: a repeated counter (forge_counter) or the next counter with one
        signal outside its declared range (forge_range)."""
        last = self.last_counter.get(f.frame, 0)
        payload = bytearray(rng.randbytes(8))
        if f.kind == "forge_counter":
            counter = last
        else:
            counter = (last + 1 + j) % 16
            full_max = {
                n: (1 << (s.length - 1)) - 1 if s.signed else s.mask for n, s in layout.signals.items()
            }
            ranged = [s for s in layout.signals.values() if s.raw_max < full_max[s.name]]
            s = ranged[rng.randrange(len(ranged))]
            bad = rng.randint(s.raw_max + 1, full_max[s.name])  # just outside the declared range
            word = int.from_bytes(payload, "little")
            word = (word & ~(s.mask << s.start)) | ((bad & s.mask) << s.start)
            seq = self.seq_signal.get(f.frame)
            if seq is not None:
                nxt = (self.last_seq.get(f.frame, 0) + 1 + j) & seq.mask
                word = (word & ~(seq.mask << seq.start)) | (nxt << seq.start)
            payload = bytearray(word.to_bytes(8, "little"))
        payload[1] = (payload[1] & 0xF0) | counter
        return _with_crc(layout, payload)

    def event(self, kind: str, k: int) -> str | None:
        """``start``/``end`` when an event fault of ``kind`` starts or ends at sample k, else None."""
        for f in self.faults:
            if f.kind == kind and k == f.start:
                self._note(k, kind, "-")
                return "start"
            if f.kind == kind and k == f.end:
                return "end"
        return None

    def stopped(self, k: int) -> bool:
        """The plant sends no state frame at sample k (stop_plant)."""
        return any(f.kind == "stop_plant" and f.active(k) for f in self.faults)
