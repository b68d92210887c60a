"""The actuator driver's supervision of torque frames (sil/bus/supervisor.py) and the fault injector
(sil/bus/faults.py), without a bus: the rules step by step, the residual acceptance of random
payloads stage by stage against its theory, and the injector's faults."""

from __future__ import annotations

import math
import random

import pytest

from sil.bus.faults import Fault, Injector
from sil.bus.supervisor import DriverConfig, TorqueSupervisor, residual_acceptance
from sil.contract.codec import FrameCodec, FrameSender
from sil.contract.e2e import Cause, Supervision
from sil.contract.hot import HotCodec
from sil.errors import ParameterError

HOT = HotCodec()
CODEC = FrameCodec()


class Firmware:
    """Genuine torque frames: the next alive counter, answering a sample."""

    def __init__(self) -> None:
        self.tx = FrameSender(CODEC)

    def torque(self, answered: int, u: float = 0.1, stale: int = 0) -> bytes:
        sig = {
            "Torque": u,
            "ActiveController": 1,
            "Saturated": 0,
            "Fault": 0,
            "StaleInput": stale,
            "CommandStale": 0,
            "AnsweredSample": answered,
        }
        return self.tx.frame("GearTorqueCmd", sig)[1]


def _run(
    sup: TorqueSupervisor, fw: Firmware, k: int, *, send: bool = True
) -> tuple[Cause | None, int | None]:
    sup.sent_state(k % 4096)
    cause, out = None, None
    if send:
        cause, _, out = sup.frame(fw.torque(k % 4096))
    step = sup.step(k * 0.01)
    return cause, (step if step is not None else out)


def test_the_dbc_sets_timeout_and_resume() -> None:
    cfg = DriverConfig()
    assert (cfg.timeout_steps, cfg.resume_frames) == (3, 5)  # E2E_TimeoutMs 30 / 10 ms, E2E_ResumeFrames
    with pytest.raises(ParameterError, match="reaction"):
        DriverConfig(reaction="panic")


@pytest.mark.parametrize("reaction", ["hold", "zero"])
def test_safe_reaction_timeout_and_resume(reaction: str) -> None:
    sup, fw = TorqueSupervisor(DriverConfig(reaction=reaction), HOT), Firmware()
    applied = [_run(sup, fw, k)[1] for k in range(10)]
    # the first resume_frames frames recover the channel (torque 0), then the torque is applied
    assert applied[:4] == [0, 0, 0, 0] and applied[4:] == [10000] * 6
    assert sup.channel.state is Supervision.OK
    # three stale steps: hold keeps the torque (leaves the actuator), zero sets 0 at once; then LOST
    stale = [_run(sup, fw, k, send=False)[1] for k in range(10, 13)]
    assert stale == ([None, None, 0] if reaction == "hold" else [0, 0, 0])
    assert sup.channel.state is Supervision.LOST and sup.channel.counts[Cause.TIMEOUT] == 1
    back = [_run(sup, fw, k)[1] for k in range(13, 20)]
    assert back == [0, 0, 0, 0, 10000, 10000, 10000]
    assert sup.summary()["losses"] == [pytest.approx(0.12)]


def test_answers_must_name_a_sent_state_frame() -> None:
    sup, fw = TorqueSupervisor(DriverConfig(answer_window=8), HOT), Firmware()
    for k in range(20):
        _run(sup, fw, k)
    sup.sent_state(20)
    cause, _, out = sup.frame(fw.torque(3))  # names a sample long gone: a replay or a forgery
    assert (cause, out) == (Cause.ANSWER, None)
    cause, _, out = sup.frame(fw.torque(13))  # answered fresh at 13 already: a replay
    assert (cause, out) == (Cause.ANSWER, None)
    cause, _, out = sup.frame(fw.torque(13, stale=1))  # 8 back, stale: still inside the window
    assert cause is Cause.NONE and out == 10000


def test_range_is_checked_after_the_counter() -> None:
    sup, fw = TorqueSupervisor(DriverConfig(), HOT), Firmware()
    for k in range(6):
        _run(sup, fw, k)
    good = bytearray(fw.torque(5))
    word = int.from_bytes(good, "little")
    mode = HOT.torque.signals["ActiveController"]
    word = (word & ~(mode.mask << mode.start)) | (3 << mode.start)  # no controller 3
    data = bytearray(word.to_bytes(8, "little"))
    from sil.bus.faults import _with_crc  # noqa: PLC0415

    data = _with_crc(HOT.torque, data)
    sup.sent_state(6)
    assert sup.frame(data)[0] is Cause.RANGE
    assert sup.frame(fw.torque(6))[0] is Cause.NONE  # the range rejection moved the reference


def test_residual_acceptance_of_random_payloads_agrees_with_its_theory() -> None:
    """2 x 10^5 random payloads at the torque ID, between genuine frames: the measured pass rate of
    each stage (CRC, counter, range, answer) within 4 sigma of the theory; none applied."""
    # every genuine frame here is answered before the forgeries that follow it: no fresh answer is due
    theory = residual_acceptance(HOT, DriverConfig().answer_window, unanswered=0)
    rng = random.Random(1)
    sup, fw = TorqueSupervisor(DriverConfig(), HOT), Firmware()
    n = 200_000
    passed = {"crc": 0, "counter": 0, "range": 0, "answer": 0}
    for k in range(n):
        if k % 100 == 0:  # the genuine stream goes on between the forgeries
            sup.sent_state(k % 4096)
            sup.frame(fw.torque(k % 4096))
        cause, _, out = sup.frame(rng.randbytes(8))
        if cause is not Cause.CRC:
            passed["crc"] += 1
            if cause not in (Cause.REPEAT, Cause.JUMP):
                passed["counter"] += 1
                if cause is not Cause.RANGE:
                    passed["range"] += 1
                    if cause is not Cause.ANSWER:
                        passed["answer"] += 1
    prev = n
    for stage in ("crc", "counter", "range"):
        p = theory[stage] * (theory["rules"] if stage == "range" else 1.0)  # RANGE counts both
        sigma = math.sqrt(prev * p * (1 - p))
        print(f"{stage}: {passed[stage]} of {prev} (theory {prev * p:.1f})")
        assert abs(passed[stage] - prev * p) <= 4 * sigma + 1, (stage, passed[stage], prev * p)
        prev = passed[stage]
    assert passed["answer"] == 0  # expected n * theory['all'] = 0.002
    assert theory["frames_per_acceptance"] > 1e8
    assert residual_acceptance(HOT, DriverConfig().answer_window)["frames_per_acceptance"] > 1e8


def test_torque_frames_whose_signals_disagree_are_refused() -> None:
    """Rule 7 of the DBC: what the firmware's frames always satisfy; a frame that breaks it is a
    RANGE rejection, and a fresh answer to a sample answered fresh before is an ANSWER one."""
    sup, fw = TorqueSupervisor(DriverConfig(), HOT), Firmware()
    for k in range(8):  # resume
        sup.sent_state(k)
        assert sup.frame(fw.torque(k))[0] is Cause.NONE
    sup.sent_state(8)

    def frame(**sig: float) -> bytes:
        values = {"Torque": 0.01, "ActiveController": 1, "Saturated": 0, "Fault": 0, "StaleInput": 0,
                  "CommandStale": 0, "AnsweredSample": 8, **sig}  # fmt: skip
        return fw.tx.frame("GearTorqueCmd", values)[1]  # the next alive counter, a valid CRC

    for bad in (
        {"ActiveController": 0},  # OFF with a torque
        {"CommandStale": 1},  # a controller without an OK command channel
        {"StaleInput": 1, "Saturated": 1},  # a held torque with the flags of a step
        {"StaleInput": 1, "Fault": 1},
    ):
        assert sup.frame(frame(**bad))[0] is Cause.RANGE, bad
    assert sup.frame(frame(AnsweredSample=7))[0] is Cause.ANSWER  # 7 was answered fresh already
    assert sup.frame(frame(StaleInput=1, AnsweredSample=7))[0] is Cause.NONE  # a stale repeat may
    off = frame(ActiveController=0, Torque=0, CommandStale=1, StaleInput=1, AnsweredSample=7)
    assert sup.frame(off)[0] is Cause.NONE
    assert sup.frame(frame())[0] is Cause.NONE  # 8: not answered fresh yet
    assert sup.channel.counts[Cause.RANGE] == 4 and sup.channel.counts[Cause.ANSWER] == 1


def test_injector_frame_faults_are_deterministic() -> None:
    faults = [
        Fault("drop", "state", start=2, samples=2),
        Fault("corrupt", "command", start=0, samples=10, param=3),
        Fault("delay", "torque", start=5, samples=1, param=2),
        Fault("duplicate", "state", start=6, per_sample=2),
        Fault("replay", "state", start=8, param=3),
    ]
    a, b = Injector(faults, HOT, seed=4), Injector(faults, HOT, seed=4)
    frames = {k: bytes([k] * 8) for k in range(10)}
    out_a = [a.frame(k, "state", frames[k]) for k in range(10)]
    assert out_a == [b.frame(k, "state", frames[k]) for k in range(10)]
    assert out_a[2] == out_a[3] == [] and out_a[6] == [frames[6]] * 3 and out_a[8] == [frames[5]]
    corrupted = a.frame(0, "command", frames[0])[0]
    assert bin(int.from_bytes(corrupted, "little") ^ int.from_bytes(frames[0], "little")).count("1") == 3
    assert (
        a.frame(5, "torque", frames[5]) == []
        and a.due(7, "torque") == [frames[5]]
        and a.due(7, "torque") == []
    )


def test_forgeries_pass_the_crc_where_they_should() -> None:
    inj = Injector(
        [
            Fault("forge_counter", "state", start=0, per_sample=5),
            Fault("forge_range", "torque", start=0, per_sample=5),
            Fault("forge_random", "command", start=0, per_sample=5),
        ],
        HOT,
    )
    inj.frame(
        0, "state", FrameSender(CODEC).frame("GearPlantState", {"X": 0.0, "Y": 0.0, "SampleCounter": 0})[1]
    )
    forged = inj.forgeries(0)
    assert len(forged) == 15
    for fid, data in forged:
        if fid == HOT.state.frame_id:
            assert HOT.state.crc(data) == data[0] and data[1] & 0x0F == 0  # repeats the last counter
        elif fid == HOT.torque.frame_id:
            assert HOT.torque.crc(data) == data[0]
            tf = HOT.unpack_torque(data)
            s = HOT.torque.signals
            assert not (
                s["Torque"].raw_min <= tf.torque_raw <= s["Torque"].raw_max
                and tf.mode <= s["ActiveController"].raw_max
            )
    with pytest.raises(ParameterError, match="kind"):
        Fault("wiggle")
