"""The one E2E receiver of the Python side (sil.contract.e2e.Channel): the supervision rules of the
DBC's database comment, step by step."""

from __future__ import annotations

from sil.contract.codec import FrameCodec, FrameSender
from sil.contract.e2e import Cause, Channel, Supervision

CODEC = FrameCodec()
STATE = "GearPlantState"


def _frames(n: int) -> list[bytes]:
    tx = FrameSender(CODEC)
    return [tx.frame(STATE, {"X": 0.0, "Y": 0.0, "SampleCounter": i})[1] for i in range(n)]


def _channel() -> Channel:
    return Channel(CODEC.data_id(STATE), timeout_steps=3, resume_frames=5)


def test_starts_lost_recovers_after_resume_frames_and_times_out() -> None:
    ch = _channel()
    frames = _frames(40)
    assert ch.state is Supervision.LOST
    for i in range(5):
        assert ch.e2e(frames[i]) is Cause.NONE
        ch.accept()
        assert ch.step() is True
        assert ch.state is (Supervision.OK if i == 4 else Supervision.RECOVERING)
    # two stale steps are within the timeout, the third is LOST (one TIMEOUT counted)
    assert (ch.step(), ch.state) == (False, Supervision.OK)
    assert (ch.step(), ch.state) == (False, Supervision.OK)
    assert (ch.step(), ch.state) == (False, Supervision.LOST)
    assert ch.counts[Cause.TIMEOUT] == 1
    ch.step()
    assert ch.counts[Cause.TIMEOUT] == 1  # one per transition, not per stale step
    # a LOST channel forgot its counter reference: any counter is accepted next
    assert ch.e2e(frames[30]) is Cause.NONE


def test_a_rejection_restarts_the_resume_count_and_moves_a_jumped_reference() -> None:
    ch = _channel()
    frames = _frames(20)
    for f in frames[:3]:
        ch.e2e(f)
        ch.accept()
    assert ch.good_run == 3
    assert ch.e2e(frames[2]) is Cause.REPEAT  # a duplicate: the reference stays
    assert ch.good_run == 0
    assert ch.e2e(frames[3]) is Cause.NONE
    ch.accept()
    assert ch.e2e(frames[7]) is Cause.JUMP  # frames lost: the reference moves to 7
    assert ch.e2e(frames[8]) is Cause.NONE  # so the next in-order frame passes
    bad = bytes([frames[9][0] ^ 0x80]) + frames[9][1:]
    ch.accept()
    run = ch.good_run
    assert run == 1
    assert ch.e2e(bad) is Cause.CRC
    assert ch.e2e(frames[9][:7]) is Cause.LENGTH
    assert ch.good_run == run  # not the sender's frames: the resume count goes on
    assert ch.reject(Cause.RANGE) is Cause.RANGE
    assert ch.good_run == 0  # a frame of the stream refused: the count restarts
    assert {c: n for c, n in ch.counts.items() if n} == {
        Cause.REPEAT: 1,
        Cause.JUMP: 1,
        Cause.CRC: 1,
        Cause.LENGTH: 1,
        Cause.RANGE: 1,
    }
    assert ch.last_reject is Cause.RANGE
    s = ch.summary()
    assert s["jump"] == 1 and s["accepted"] == 5 and s["state"] == "RECOVERING"
