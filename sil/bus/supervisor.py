"""The actuator driver's supervision of torque commands: the plant side as careful as the firmware.

A real actuator driver does not apply whatever arrives at its command ID. :class:`TorqueSupervisor`
is the driver of the plant simulator: every GearTorqueCmd frame goes through the contract's E2E
receiver (sil.contract.e2e.Channel: LENGTH, CRC, REPEAT, JUMP, then RANGE of every signal and of
the signals against each other, and ANSWER: the frame's AnsweredSample must name one of the last
``answer_window`` state frames this side actually sent, and a fresh answer one not answered fresh
before), each rejection counted by cause; the timeout and the resume count are the
DBC's (E2E_TimeoutMs and E2E_ResumeFrames of GearTorqueCmd, in plant steps of 10 ms).

What reaches the actuator (the safe reaction, ``reaction``):
- an accepted frame while the channel is OK: its torque, at its arrival;
- an accepted frame while RECOVERING (fewer than resume_frames good frames in a row since a loss,
  also at the start): torque 0;
- a stale step (no accepted frame in the step): ``hold`` keeps the last good torque, ``zero`` sets
  0 at once;
- LOST (timeout_steps stale steps in a row): torque 0, until resume_frames good frames in a row.
A rejected frame never reaches the actuator. Counts only increase; ``summary()`` is what
metrics.json records.

The signals against each other (the DBC's rule 7; what the firmware's frames always satisfy,
firmware/app/gear_app.c's tick): ActiveController OFF means Torque 0; CommandStale 1 means
ActiveController OFF (the firmware runs a controller only with an OK command channel); StaleInput 1
means Saturated 0 and Fault 0 (a held torque carries no flags of a step). A fresh answer
(StaleInput 0) follows a newly accepted state frame, so it never names a sample answered fresh
before; a stale one repeats the last AnsweredSample. Each rule cuts what a random payload can pass
(``residual_acceptance``).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from sil.contract import dbc
from sil.contract.e2e import Cause, Channel, Supervision
from sil.contract.hot import HotCodec, TorqueFrame
from sil.errors import check_choice, check_int

#: The plant side's step (one sample, 10 ms on the rig).
STEP_MS = 10
REACTIONS = ("hold", "zero")


@dataclass(frozen=True)
class DriverConfig:
    """How the actuator driver supervises torque frames; the timeout and resume count default to the
    DBC's attributes of GearTorqueCmd (E2E_TimeoutMs in plant steps, E2E_ResumeFrames)."""

    reaction: str = "hold"
    timeout_steps: int = field(
        default_factory=lambda: max(1, dbc.message_attribute(dbc.TORQUE, "E2E_TimeoutMs") // STEP_MS)
    )
    resume_frames: int = field(default_factory=lambda: dbc.message_attribute(dbc.TORQUE, "E2E_ResumeFrames"))
    answer_window: int = 2
    #: a fresh answer must name a state frame not answered fresh before (off only in a control)
    fresh_once: bool = True

    def __post_init__(self) -> None:
        check_choice("reaction", self.reaction, REACTIONS)
        check_int("timeout_steps", self.timeout_steps, 1, 10000)
        check_int("resume_frames", self.resume_frames, 1, 10000)
        check_int("answer_window", self.answer_window, 1, 2048)


class TorqueSupervisor:
    """The driver between the torque frames on the bus and the actuator model (see the module doc)."""

    def __init__(self, cfg: DriverConfig, codec: HotCodec) -> None:
        self.cfg = cfg
        self.codec = codec
        self.channel = Channel(codec.torque.data_id, cfg.timeout_steps, cfg.resume_frames)
        self.sent: deque[int] = deque(maxlen=cfg.answer_window)
        self.answered_fresh: deque[int] = deque(maxlen=cfg.answer_window)
        tq = codec.torque.signals
        self._ranges = [
            (s.start, s.mask, s.signed, s.length, s.raw_min, s.raw_max)
            for s in tq.values()
            if s.name not in (dbc.CRC_SIGNAL, dbc.COUNTER_SIGNAL)
        ]
        self.last_good_raw = 0
        self.applied_raw = 0  # what the driver last gave the actuator (counts)
        self.fresh = False  # the last step had an accepted frame
        self.frames = 0
        self.applied = 0
        self.safe_steps = 0  # steps the driver held the actuator at 0 because of the channel
        self.reactions: list[dict[str, Any]] = []

    def sent_state(self, sample_counter: int) -> None:
        """A state frame with this SampleCounter went out: an answer may now name it."""
        self.sent.append(sample_counter)

    def _in_range(self, data: bytes) -> bool:
        word = int.from_bytes(data, "little")
        for start, mask, signed, length, lo, hi in self._ranges:
            v = (word >> start) & mask
            if signed and v >> (length - 1):
                v -= 1 << length
            if not lo <= v <= hi:
                return False
        return True

    @staticmethod
    def _consistent(tf: TorqueFrame) -> bool:
        """The signals agree with each other (module docstring)."""
        off = tf.mode == 0
        if off and tf.torque_raw != 0:
            return False
        if tf.command_stale and not off:
            return False
        return not (tf.stale_input and (tf.saturated or tf.fault))

    def frame(self, data: bytes) -> tuple[Cause, TorqueFrame | None, int | None]:
        """One received torque frame: (cause, the unpacked frame when it passed E2E, the torque in
        counts to give the actuator now, or None to leave it)."""
        self.frames += 1
        ch = self.channel
        cause = ch.e2e(data)
        if cause is not Cause.NONE:
            return cause, None, None
        tf = self.codec.unpack_torque(data)
        if not (self._in_range(data) and self._consistent(tf)):
            return ch.reject(Cause.RANGE), tf, None
        fresh = not tf.stale_input
        repeated = fresh and self.cfg.fresh_once and tf.answered in self.answered_fresh
        if tf.answered not in self.sent or repeated:
            return ch.reject(Cause.ANSWER), tf, None
        ch.accept()
        if fresh:
            self.answered_fresh.append(tf.answered)
        self.last_good_raw = tf.torque_raw
        out = tf.torque_raw if ch.state is Supervision.OK else 0
        self.applied += 1 if ch.state is Supervision.OK else 0
        self.applied_raw = out
        return Cause.NONE, tf, out

    def step(self, tau: float) -> int | None:
        """The end of a plant step at ``tau``: the timeout and the stale-step reaction; the torque in
        counts to give the actuator now, or None to leave it."""
        ch = self.channel
        before = ch.state
        fresh = ch.step()
        self.fresh = fresh
        out: int | None = None
        if ch.state is Supervision.LOST:
            if before is not Supervision.LOST:
                self.reactions.append({"tau": tau, "event": "lost", "last_good": self.last_good_raw})
            out = 0
        elif not fresh and self.cfg.reaction == "zero":
            out = 0
        if ch.state is not Supervision.OK:
            self.safe_steps += 1
        if out is not None:
            self.applied_raw = out
        return out

    def summary(self) -> dict[str, Any]:
        s = self.channel.summary()
        s.update(
            frames=self.frames,
            applied=self.applied,
            safe_steps=self.safe_steps,
            reaction=self.cfg.reaction,
            timeout_steps=self.cfg.timeout_steps,
            resume_frames=self.cfg.resume_frames,
            losses=[r["tau"] for r in self.reactions],
        )
        return s


def residual_acceptance(codec: HotCodec, answer_window: int, unanswered: int = 1) -> dict[str, float]:
    """The probability that a random 8-byte payload at the torque ID passes each stage of the
    supervision, and all of them: CRC 2^-8, counter 2^-4 (reference + 1), every signal in its
    declared range, the signals' agreement (module docstring; counted as RANGE too), and the answer:
    a stale answer (StaleInput 1) one of ``answer_window`` of 4096, a fresh one one of the
    ``unanswered`` state frames sent and not yet answered fresh (1 when a forgery comes between our
    state frame and the firmware's answer, as in lock-step). Every stage given the ones before."""
    tq = codec.torque.signals
    p_range = 1.0
    for s in tq.values():
        if s.name in (dbc.CRC_SIGNAL, dbc.COUNTER_SIGNAL):
            continue
        p_range *= (s.raw_max - s.raw_min + 1) / float(1 << s.length)
    mode, torque = tq["ActiveController"], tq["Torque"]
    n_modes = mode.raw_max - mode.raw_min + 1
    p_zero = 1.0 / (torque.raw_max - torque.raw_min + 1)
    # OFF with Torque 0 (CommandStale either), or a controller with CommandStale 0
    p_fresh = p_zero / n_modes + (n_modes - 1) / n_modes * 0.5
    p_stale = p_fresh * 0.25  # and Saturated 0, Fault 0
    p_rules = 0.5 * (p_fresh + p_stale)  # StaleInput 0 or 1
    m = float(codec.sample_modulus)
    p_answer = 0.5 * (p_fresh * unanswered / m + p_stale * answer_window / m) / p_rules
    p_crc, p_counter = 2.0**-8, 2.0**-4
    p_all = p_crc * p_counter * p_range * p_rules * p_answer
    return {
        "crc": p_crc,
        "counter": p_counter,
        "range": p_range,
        "rules": p_rules,
        "answer": p_answer,
        "all": p_all,
        "frames_per_acceptance": 1.0 / p_all,
        "log10_all": math.log10(p_all),
    }
