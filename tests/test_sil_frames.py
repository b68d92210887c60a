"""The runner's fast frame codec (sil/frames.py) against cantools and the CAN helper's codec."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from sil.can_codec import FrameCodec, crc8_j1850
from sil.frames import Contract
from sil.frames import crc8_j1850 as fast_crc

C = Contract()
CODEC = FrameCodec()


def test_crc_check_value_and_agreement() -> None:
    assert fast_crc(b"123456789") == 0x4B
    for data in (b"", b"\x00", bytes(range(7)), b"\xff" * 9):
        assert fast_crc(data) == crc8_j1850(data)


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
    assert C.unpack_state_counter(fast) == sample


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
    ok, u_raw, answered = C.unpack_torque(data)
    assert ok and u_raw == u and answered == ans
    assert bool(data[4] & C.stale_bit) == bool(stale)
    assert bool(data[4] & C.fault_bit) == bool(fault)
    assert bool(data[4] & C.mode_mask) == bool(mode)
    bad = bytes([data[0] ^ 0x01]) + data[1:]
    assert C.unpack_torque(bad)[0] is False


def test_state_raw_rounds_and_clamps() -> None:
    assert C.state_raw(0.0123449, -0.0123451) == (1234, -1235)
    assert C.state_raw(7.0, -9.0) == (500000, -500000)


@settings(max_examples=100, deadline=None)
@given(
    counter=st.integers(0, 15),
    ctrl=st.integers(0, 2),
    enable=st.integers(0, 1),
    ref=st.integers(-500000, 500000),
)
def test_command_frame_equals_cantools(counter: int, ctrl: int, enable: int, ref: int) -> None:
    fast = C.command.pack_raw(
        {"AliveCounter": counter, "Controller": ctrl, "Enable": enable, "Reference": ref}
    )
    want = CODEC.encode(
        "GearCommand", {"Controller": ctrl, "Enable": enable, "Reference": ref * 1e-5}, counter
    )
    assert fast == want
