"""The runner's hot-path codec (sil/contract/hot.py) against cantools and the checked codec."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from sil.contract.codec import FrameCodec
from sil.contract.e2e import crc8_j1850, e2e_crc
from sil.contract.hot import HotCodec

C = HotCodec()
CODEC = FrameCodec()


def _crc8_bitwise(data: bytes, crc: int = 0xFF) -> int:
    """The CRC's definition, bit by bit (SAE J1850: poly 0x1D, init 0xFF, final XOR 0xFF)."""
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def test_crc_check_value_and_definition() -> None:
    assert crc8_j1850(b"123456789") == 0x4B
    for data in (b"", b"\x00", bytes(range(7)), b"\xff" * 9, bytes(range(256))):
        assert crc8_j1850(data) == _crc8_bitwise(data)
    frame = bytes(range(8))
    assert (
        C.state.crc(frame)
        == e2e_crc(C.state.data_id, frame)
        == _crc8_bitwise(bytes((C.state.data_id & 0xFF, C.state.data_id >> 8)) + frame[1:])
    )


def test_layout_comes_from_the_dbc() -> None:
    assert (C.state.frame_id, C.torque.frame_id) == (0x020, 0x010)
    assert C.state.data_id == CODEC.data_id("GearPlantState")
    assert C.torque.data_id == CODEC.data_id("GearTorqueCmd")
    x = C.state.signals["X"]
    assert (x.start, x.length, x.signed, x.scale) == (12, 20, True, 1e-5)
    assert (x.raw_min, x.raw_max) == (-500000, 500000)  # declared range +-5.0


@settings(max_examples=300, deadline=None)
@given(
    counter=st.integers(0, 15),
    x=st.integers(-500000, 500000),
    y=st.integers(-500000, 500000),
    sample=st.integers(0, 4095),
)
def test_state_frame_equals_cantools(counter: int, x: int, y: int, sample: int) -> None:
    fast = C.pack_state(counter, x, y, sample)
    ref = CODEC.encode("GearPlantState", {"X": x * 1e-5, "Y": y * 1e-5, "SampleCounter": sample}, counter)
    assert fast == ref
    dec = CODEC.decode(0x020, fast)  # CRC checked there too
    assert round(dec.signals["X"] / 1e-5) == x and round(dec.signals["Y"] / 1e-5) == y
    assert C.state_sample(fast) == sample


@settings(max_examples=300, deadline=None)
@given(
    counter=st.integers(0, 15),
    u=st.integers(-400000, 400000),
    ans=st.integers(0, 4095),
    mode=st.integers(0, 2),
    stale=st.integers(0, 1),
    fault=st.integers(0, 1),
)
def test_torque_frame_decodes_as_cantools(
    counter: int, u: int, ans: int, mode: int, stale: int, fault: int
) -> None:
    data = CODEC.encode(
        "GearTorqueCmd",
        {
            "Torque": u * 1e-5,
            "AnsweredSample": ans,
            "ActiveController": mode,
            "StaleInput": stale,
            "Fault": fault,
            "Saturated": 0,
            "CommandStale": 0,
        },
        counter,
    )
    tf = C.unpack_torque(data)
    assert tf.crc_ok and tf.length_ok and tf.torque_raw == u and tf.answered == ans
    assert (tf.counter, tf.mode, tf.stale_input, tf.fault) == (counter, mode, bool(stale), bool(fault))
    assert not tf.saturated and not tf.command_stale
    bad = bytes([data[0] ^ 0x01]) + data[1:]
    assert C.unpack_torque(bad).crc_ok is False
    assert C.unpack_torque(data[:7]).length_ok is False


def test_state_raw_rounds_and_clamps() -> None:
    assert C.state_raw(0.0123449, -0.0123451) == (1234, -1235)
    assert C.state_raw(7.0, -9.0) == (500000, -500000)
    # x and y each with their own signal's scale and range (the DBC's, not repeated here)
    ys = C.state.signals["Y"]
    assert C.state_raw(0.0, 3 * ys.scale) == (0, 3)


@settings(max_examples=100, deadline=None)
@given(
    counter=st.integers(0, 15),
    ctrl=st.integers(0, 2),
    enable=st.integers(0, 1),
    ref=st.integers(-500000, 500000),
    seq=st.integers(0, 4095),
)
def test_command_frame_equals_cantools(counter: int, ctrl: int, enable: int, ref: int, seq: int) -> None:
    fast = C.command.pack_raw(
        {
            "AliveCounter": counter,
            "Controller": ctrl,
            "Enable": enable,
            "Reference": ref,
            "CommandSequence": seq,
        }
    )
    want = CODEC.encode(
        "GearCommand",
        {"Controller": ctrl, "Enable": enable, "Reference": ref * 1e-5, "CommandSequence": seq},
        counter,
    )
    assert fast == want


def test_tick_frame_equals_cantools() -> None:
    for counter, tick in ((0, 0), (5, 4095), (15, 1234)):
        assert C.pack_tick(counter, tick) == CODEC.encode("SilTick", {"Tick": tick}, counter)
