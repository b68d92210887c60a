"""The C codec (through ctypes on libgear_can.so) and the Python codec (cantools, from the same DBC) agree.

Property tests draw physical values in range and check, both ways, that C pack -> cantools decode and
cantools encode -> C unpack give the same value within one LSB (1e-5: the two sides may round a value
that lies exactly half-way between two counts differently). Golden vectors are hand-derived from the
DBC's bit positions (the derivation is in firmware/can/tests/test_gear_can.c, which checks the same bytes).
"""

from __future__ import annotations

import ctypes
import math

import pytest
from conftest import BUILD
from hypothesis import given, settings
from hypothesis import strategies as st

from sil.contract.codec import (
    CounterError,
    CrcError,
    DlcError,
    FrameCodec,
    FrameReceiver,
    FrameSender,
    SignalRangeError,
    UnknownFrameError,
)
from sil.contract.e2e import AliveCounterMonitor, Cause, CounterResult, Supervision, crc8_j1850, e2e_crc

LSB = 1e-5
ELENGTH, ECRC, ERANGE = -2, -3, -4  # GEAR_CAN_E* in firmware/can/gear_can.h

c_u8, c_u16, c_i32, c_u32 = ctypes.c_uint8, ctypes.c_uint16, ctypes.c_int32, ctypes.c_uint32


class PlantState(ctypes.Structure):  # struct gear_dbc_gear_plant_state_t (generated/gear_dbc.h)
    _fields_ = [("crc", c_u8), ("alive_counter", c_u8), ("x", c_i32), ("y", c_i32), ("sample_counter", c_u16)]


class TorqueCmd(ctypes.Structure):  # struct gear_dbc_gear_torque_cmd_t
    _fields_ = [
        ("crc", c_u8), ("alive_counter", c_u8), ("torque", c_i32), ("active_controller", c_u8),
        ("saturated", c_u8), ("fault", c_u8), ("stale_input", c_u8), ("command_stale", c_u8),
        ("answered_sample", c_u16),
    ]  # fmt: skip


class Command(ctypes.Structure):  # struct gear_dbc_gear_command_t
    _fields_ = [
        ("crc", c_u8),
        ("alive_counter", c_u8),
        ("controller", c_u8),
        ("enable", c_u8),
        ("reference", c_i32),
        ("command_sequence", c_u16),
    ]


GOLDEN = {
    "GearPlantState": ({"X": 0.01, "Y": -0.01, "SampleCounter": 5}, 1, "5c813e0018fc5f00"),
    "GearTorqueCmd": (
        {
            "Torque": -0.5,
            "ActiveController": "SMC",
            "Saturated": 1,
            "Fault": 0,
            "StaleInput": 0,
            "CommandStale": 0,
            "AnsweredSample": 0xABC,
        },
        3,
        "4803cbf306bc0a00",
    ),  # fmt: skip
    "GearCommand": (
        {"Controller": "GPC", "Enable": 1, "Reference": 0.25, "CommandSequence": 0},
        15,
        "4a5fa86100000000",
    ),
    "GearStatus": (
        {
            "Page": 1,
            "Uptime": 123456,
            "StateSupervision": "LOST",
            "CommandSupervision": "OK",
            "StateLastReject": "TIMEOUT",
            "CommandLastReject": "CRC",
        },
        1,
        "071140e201006201",
    ),  # fmt: skip
}


@pytest.fixture(scope="module")
def lib() -> ctypes.CDLL:
    path = BUILD / "firmware/can/libgear_can.so"
    if not path.exists():
        pytest.fail(f"{path} is missing: build the firmware (./gear build, or cmake --build {BUILD})")
    lib = ctypes.CDLL(str(path))
    for name, struct in (("plant_state", PlantState), ("torque_cmd", TorqueCmd), ("command", Command)):
        pack = getattr(lib, f"gear_can_pack_{name}")
        pack.argtypes = [ctypes.POINTER(struct), ctypes.POINTER(c_u8)]
        pack.restype = ctypes.c_int
        unpack = getattr(lib, f"gear_can_unpack_{name}")
        unpack.argtypes = [ctypes.POINTER(struct), ctypes.POINTER(c_u8), ctypes.c_size_t]
        unpack.restype = ctypes.c_int
    lib.gear_crc8_j1850.argtypes = [ctypes.POINTER(c_u8), ctypes.c_size_t]
    lib.gear_crc8_j1850.restype = c_u8
    return lib


def c_pack(lib: ctypes.CDLL, name: str, msg: ctypes.Structure) -> tuple[int, bytes]:
    out = (c_u8 * 8)()
    rc = getattr(lib, f"gear_can_pack_{name}")(ctypes.byref(msg), out)
    return rc, bytes(out)


def c_unpack(lib: ctypes.CDLL, name: str, struct: type, data: bytes) -> tuple[int, ctypes.Structure]:
    msg = struct()
    buf = (c_u8 * max(len(data), 1)).from_buffer_copy(data.ljust(1, b"\0"))
    rc = getattr(lib, f"gear_can_unpack_{name}")(ctypes.byref(msg), buf, len(data))
    return rc, msg


codec = FrameCodec()
phys_state = st.floats(-5.0, 5.0, allow_nan=False)
phys_torque = st.floats(-4.0, 4.0, allow_nan=False)
counter = st.integers(0, 15)
sample = st.integers(0, 4095)


# ---------------------------------------------------------------- CRC and counter


def test_crc_check_value_and_autosar_examples(lib: ctypes.CDLL) -> None:
    examples = {
        b"123456789": 0x4B,
        bytes.fromhex("00000000"): 0x59,
        bytes.fromhex("F20183"): 0x37,
        bytes.fromhex("0FAA0055"): 0x79,
        bytes.fromhex("00FF5511"): 0xB8,
        bytes.fromhex("332255AABBCCDDEEFF"): 0xCB,
        bytes.fromhex("926B55"): 0x8C,
        bytes.fromhex("FFFFFFFF"): 0x74,
    }
    for data, want in examples.items():
        assert crc8_j1850(data) == want, data
        assert lib.gear_crc8_j1850((c_u8 * len(data)).from_buffer_copy(data), len(data)) == want


def test_e2e_crc_covers_data_id_and_not_byte0() -> None:
    payload = bytes.fromhex("00813e0018fc5f00")
    assert e2e_crc(0x1020, payload) == 0x5C
    assert e2e_crc(0x1020, b"\xaa" + payload[1:]) == 0x5C
    assert e2e_crc(0x1030, payload) != 0x5C
    assert e2e_crc(0x1020, payload) == crc8_j1850(bytes([0x20, 0x10]) + payload[1:])


def test_counter_monitor_wrap_repeat_jump() -> None:
    m = AliveCounterMonitor()
    assert m.check(14) is CounterResult.SYNC
    assert m.check(15) is CounterResult.OK
    assert m.check(0) is CounterResult.OK  # wrap
    assert m.check(0) is CounterResult.REPEAT
    assert m.check(1) is CounterResult.OK  # the reference stayed at 0
    assert m.check(3) is CounterResult.JUMP
    assert m.check(4) is CounterResult.OK  # resynchronised on 3
    assert m.check(3) is CounterResult.JUMP  # a step back
    m.reset()
    assert m.check(9) is CounterResult.SYNC


def test_sender_and_receiver_count_by_cause() -> None:
    tx, rx = FrameSender(), FrameReceiver()
    frames = [tx.frame("GearPlantState", {"X": 0.1 * i, "Y": 0.0, "SampleCounter": i}) for i in range(20)]
    assert [f[1][1] & 0x0F for f in frames] == [i % 16 for i in range(20)]
    for fid, data in frames[:3]:
        assert rx.accept(fid, data).signals["X"] == pytest.approx(float(frames.index((fid, data))) * 0.1)
    with pytest.raises(CounterError, match="repeat"):
        rx.accept(*frames[2])
    with pytest.raises(CounterError, match="jump") as exc:
        rx.accept(*frames[5])
    assert exc.value.result is CounterResult.JUMP
    rx.accept(*frames[6])
    with pytest.raises(CrcError):
        rx.accept(frames[7][0], bytes([frames[7][1][0] ^ 1]) + frames[7][1][1:])
    with pytest.raises(DlcError):
        rx.accept(frames[7][0], frames[7][1][:7])
    with pytest.raises(UnknownFrameError):
        rx.accept(0x7FF, frames[7][1])
    assert rx.rejected == {"repeat": 1, "jump": 1, "crc": 1, "length": 1, "unknown": 1}
    ch = rx.channels[frames[0][0]]  # the one E2E receiver's channel of that ID, with its state
    assert (ch.accepted, ch.counts[Cause.JUMP], ch.state) == (4, 1, Supervision.RECOVERING)
    # a refused encode does not move the sender's counter
    with pytest.raises(SignalRangeError):
        tx.frame("GearPlantState", {"X": math.nan, "Y": 0.0, "SampleCounter": 0})
    assert tx.frame("GearPlantState", {"X": 0.0, "Y": 0.0, "SampleCounter": 0})[1][1] & 0x0F == 20 % 16


# ---------------------------------------------------------------- golden vectors


@pytest.mark.parametrize("name", sorted(GOLDEN))
def test_golden_vectors_python(name: str) -> None:
    signals, cnt, hexbytes = GOLDEN[name]
    data = codec.encode(name, signals, cnt)
    assert data.hex() == hexbytes
    decoded = codec.decode(codec.message(name).frame_id, data, decode_choices=True)
    assert decoded.counter == cnt
    for key, value in signals.items():
        got = decoded.signals[key]
        assert (
            got == pytest.approx(value, abs=LSB / 2) if isinstance(value, float) else str(got) == str(value)
        )


def test_golden_vectors_c(lib: ctypes.CDLL) -> None:
    rc, data = c_pack(lib, "plant_state", PlantState(alive_counter=1, x=1000, y=-1000, sample_counter=5))
    assert (rc, data.hex()) == (0, GOLDEN["GearPlantState"][2])
    t = TorqueCmd(alive_counter=3, torque=-50000, active_controller=2, saturated=1, answered_sample=0xABC)
    assert c_pack(lib, "torque_cmd", t) == (0, bytes.fromhex(GOLDEN["GearTorqueCmd"][2]))
    c = Command(alive_counter=15, controller=1, enable=1, reference=25000)
    assert c_pack(lib, "command", c) == (0, bytes.fromhex(GOLDEN["GearCommand"][2]))


# ---------------------------------------------------------------- properties: C and cantools agree


@settings(max_examples=300, deadline=None)
@given(x=phys_state, y=phys_state, cnt=counter, smp=sample)
def test_state_c_pack_then_cantools_decode(lib: ctypes.CDLL, x: float, y: float, cnt: int, smp: int) -> None:
    # The firmware side converts with round-to-nearest (gear_num_to_raw); Python's round is as good here.
    msg = PlantState(alive_counter=cnt, x=round(x / LSB), y=round(y / LSB), sample_counter=smp)
    rc, data = c_pack(lib, "plant_state", msg)
    assert rc == 0
    d = codec.decode(0x020, data)
    assert abs(d.signals["X"] - x) <= LSB and abs(d.signals["Y"] - y) <= LSB
    assert (d.counter, d.signals["SampleCounter"]) == (cnt, smp)


@settings(max_examples=300, deadline=None)
@given(x=phys_state, y=phys_state, cnt=counter, smp=sample)
def test_state_cantools_encode_then_c_unpack(
    lib: ctypes.CDLL, x: float, y: float, cnt: int, smp: int
) -> None:
    data = codec.encode("GearPlantState", {"X": x, "Y": y, "SampleCounter": smp}, cnt)
    rc, m = c_unpack(lib, "plant_state", PlantState, data)
    assert rc == 0
    assert abs(m.x * LSB - x) <= LSB and abs(m.y * LSB - y) <= LSB
    assert (m.alive_counter, m.sample_counter, m.crc) == (cnt, smp, data[0])


@settings(max_examples=300, deadline=None)
@given(u=phys_torque, ctrl=st.integers(0, 2), flags=st.integers(0, 15), cnt=counter, smp=sample)
def test_torque_both_ways(lib: ctypes.CDLL, u: float, ctrl: int, flags: int, cnt: int, smp: int) -> None:
    bits = [(flags >> i) & 1 for i in range(4)]
    msg = TorqueCmd(cnt, cnt, round(u / LSB), ctrl, *bits, smp)
    rc, data = c_pack(lib, "torque_cmd", msg)
    assert rc == 0
    d = codec.decode(0x010, data).signals
    assert abs(d["Torque"] - u) <= LSB
    assert [d["Saturated"], d["Fault"], d["StaleInput"], d["CommandStale"]] == bits
    assert (d["ActiveController"], d["AnsweredSample"]) == (ctrl, smp)
    names = ("Saturated", "Fault", "StaleInput", "CommandStale")
    data2 = codec.encode(
        "GearTorqueCmd",
        {"Torque": u, "ActiveController": ctrl, "AnsweredSample": smp, **dict(zip(names, bits, strict=True))},
        cnt,
    )
    rc, m = c_unpack(lib, "torque_cmd", TorqueCmd, data2)
    assert rc == 0 and abs(m.torque * LSB - u) <= LSB
    assert [m.saturated, m.fault, m.stale_input, m.command_stale] == bits


@settings(max_examples=200, deadline=None)
@given(w=phys_state, ctrl=st.integers(0, 2), en=st.integers(0, 1), cnt=counter)
def test_command_both_ways(lib: ctypes.CDLL, w: float, ctrl: int, en: int, cnt: int) -> None:
    rc, data = c_pack(lib, "command", Command(0, cnt, ctrl, en, round(w / LSB)))
    assert rc == 0
    d = codec.decode(0x030, data).signals
    assert abs(d["Reference"] - w) <= LSB and (d["Controller"], d["Enable"]) == (ctrl, en)
    rc, m = c_unpack(
        lib,
        "command",
        Command,
        codec.encode(
            "GearCommand", {"Controller": ctrl, "Enable": en, "Reference": w, "CommandSequence": 0}, cnt
        ),
    )
    assert rc == 0 and abs(m.reference * LSB - w) <= LSB and (m.controller, m.enable) == (ctrl, en)


# ---------------------------------------------------------------- out of range and bad input


@settings(max_examples=200, deadline=None)
@given(raw=st.one_of(st.integers(500001, 2**19 - 1), st.integers(-(2**19), -500001)))
def test_out_of_range_refused_by_both(lib: ctypes.CDLL, raw: int) -> None:
    """Documented reaction: refused (never saturated, never wrapped) by the codecs; the app layer
    saturates the torque to +-4.0 before packing and flags it Saturated."""
    assert c_pack(lib, "plant_state", PlantState(x=raw))[0] == ERANGE
    assert c_pack(lib, "command", Command(reference=raw))[0] == ERANGE
    with pytest.raises(SignalRangeError, match="outside its range"):
        codec.encode("GearPlantState", {"X": raw * LSB, "Y": 0.0, "SampleCounter": 0}, 0)
    # A well-formed frame (good CRC) carrying the value: refused on decode by both sides.
    payload = bytearray(codec.encode("GearPlantState", {"X": 0.0, "Y": 0.0, "SampleCounter": 0}, 0))
    field = raw & 0xFFFFF
    payload[1] = (payload[1] & 0x0F) | ((field & 0x0F) << 4)
    payload[2], payload[3] = (field >> 4) & 0xFF, (field >> 12) & 0xFF
    payload[0] = e2e_crc(codec.data_id("GearPlantState"), bytes(payload))
    assert c_unpack(lib, "plant_state", PlantState, bytes(payload))[0] == ERANGE
    with pytest.raises(SignalRangeError):
        codec.decode(0x020, bytes(payload))


def test_torque_limit_refused_beyond_4(lib: ctypes.CDLL) -> None:
    assert c_pack(lib, "torque_cmd", TorqueCmd(torque=400000))[0] == 0
    assert c_pack(lib, "torque_cmd", TorqueCmd(torque=400001))[0] == ERANGE
    assert c_pack(lib, "torque_cmd", TorqueCmd(torque=-400001))[0] == ERANGE
    names = ("ActiveController", "Saturated", "Fault", "StaleInput", "CommandStale", "AnsweredSample")
    zeros = dict.fromkeys(names, 0)
    with pytest.raises(SignalRangeError):
        codec.encode("GearTorqueCmd", {"Torque": 4.00001, **zeros}, 0)


@pytest.mark.parametrize(
    ("signals", "match"),
    [
        ({"X": math.nan, "Y": 0.0, "SampleCounter": 0}, "not finite"),
        ({"X": math.inf, "Y": 0.0, "SampleCounter": 0}, "not finite"),
        ({"X": 0.0, "Y": -5.1, "SampleCounter": 0}, "outside its range"),
        ({"X": 0.0, "Y": 0.0, "SampleCounter": 4096}, "outside its range"),
        ({"X": 0.0, "Y": 0.0}, "required"),
        ({"X": 0.0, "Y": 0.0, "SampleCounter": 0, "Z": 1.0}, "no signal 'Z'"),
        ({"X": "1.0", "Y": 0.0, "SampleCounter": 0}, "named values"),
        ({"X": None, "Y": 0.0, "SampleCounter": 0}, "not a number"),
    ],
)
def test_python_encode_bad_values(signals: dict, match: str) -> None:
    with pytest.raises(SignalRangeError, match=match):
        codec.encode("GearPlantState", signals, 0)


def test_python_bad_frames() -> None:
    good = codec.encode(
        "GearCommand", {"Controller": "SMC", "Enable": 1, "Reference": 0.0, "CommandSequence": 0}, 2
    )
    with pytest.raises(UnknownFrameError, match="0x123"):
        codec.decode(0x123, good)
    with pytest.raises(UnknownFrameError):
        codec.encode("NoSuchFrame", {}, 0)
    with pytest.raises(DlcError, match="7 bytes"):
        codec.decode(0x030, good[:7])
    with pytest.raises(DlcError):
        codec.decode(0x030, good + b"\0")
    with pytest.raises(CrcError, match="CRC"):
        codec.decode(0x030, good[:3] + bytes([good[3] ^ 0x40]) + good[4:])
    with pytest.raises(CrcError):  # the command payload under the state frame's ID (masquerade)
        codec.decode(0x020, good)
    for bad_counter in (-1, 16, 1.0, True):
        with pytest.raises(SignalRangeError, match="alive counter"):
            codec.encode(
                "GearCommand",
                {"Controller": 0, "Enable": 0, "Reference": 0.0, "CommandSequence": 0},
                bad_counter,
            )  # type: ignore[arg-type]
    # Controller = 3 with a good CRC: refused on decode
    bad = bytearray(good)
    bad[1] |= 0x30
    bad[0] = e2e_crc(codec.data_id(0x030), bytes(bad))
    with pytest.raises(SignalRangeError, match="Controller"):
        codec.decode(0x030, bytes(bad))
    # a status page that does not exist
    st_bytes = bytearray(
        codec.encode("GearStatus", {"Page": 0, "CycleTime": 1, "WorstStepTime": 2, "DeadlineMisses": 3}, 0)
    )
    st_bytes[1] = (st_bytes[1] & 0x0F) | (7 << 4)
    st_bytes[0] = e2e_crc(codec.data_id(0x040), bytes(st_bytes))
    with pytest.raises(SignalRangeError):
        codec.decode(0x040, bytes(st_bytes))


def test_c_bad_frames(lib: ctypes.CDLL) -> None:
    good = bytes.fromhex(GOLDEN["GearPlantState"][2])
    assert c_unpack(lib, "plant_state", PlantState, good)[0] == 0
    assert c_unpack(lib, "plant_state", PlantState, good[:7])[0] == ELENGTH
    assert c_unpack(lib, "plant_state", PlantState, good + b"\0")[0] == ELENGTH
    assert c_unpack(lib, "plant_state", PlantState, b"")[0] == ELENGTH
    assert c_unpack(lib, "plant_state", PlantState, good[:4] + b"\x19" + good[5:])[0] == ECRC
    assert c_unpack(lib, "command", Command, good)[0] == ECRC


def test_receiver_checks_counter_before_range() -> None:
    """Same order as the firmware (gear_app.h): a well-formed frame out of range is a RANGE rejection
    that still moves the counter reference, so the next frame is not also counted as a jump."""
    rx = FrameReceiver()
    rx.accept(*FrameSender().frame("GearCommand", {"Controller": 1, "Enable": 1, "Reference": 0.0}))
    cmd = {"Controller": 1, "Enable": 1, "Reference": 0.0, "CommandSequence": 1}
    bad = bytearray(codec.encode("GearCommand", cmd, 1))
    bad[1] |= 0x30  # Controller = 3
    bad[0] = e2e_crc(codec.data_id(0x030), bytes(bad))
    with pytest.raises(SignalRangeError):
        rx.accept(0x030, bytes(bad))
    rx.accept(0x030, codec.encode("GearCommand", {**cmd, "Controller": 2, "CommandSequence": 2}, 2))
    assert rx.rejected == {"range": 1}
