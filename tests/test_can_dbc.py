"""The DBC is the contract: it loads strictly and quietly, and holds the fixed decisions (IDs, data IDs,
resolutions, ranges, supervision rules) that the C and Python codecs follow."""

from __future__ import annotations

import logging
import re
import subprocess
import sys
import warnings
from pathlib import Path

import cantools
import pytest

from sil.contract.codec import FrameCodec
from sil.contract.dbc import DBC_PATH

ROOT = Path(__file__).resolve().parents[1]


def test_dbc_loads_strict_without_warnings(caplog: pytest.LogCaptureFixture) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with caplog.at_level(logging.DEBUG):
            db = cantools.database.load_file(str(DBC_PATH), strict=True)
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING], caplog.text
    assert len(db.messages) == 5  # the four of the product and the SIL rig's lock-step tick
    # And in a fresh interpreter with every warning an error (cantools warns through both channels).
    code = (
        "import logging, warnings, cantools; warnings.simplefilter('error'); logging.basicConfig(level=30); "
        f"cantools.database.load_file({str(DBC_PATH)!r}, strict=True)"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr


def test_frames_ids_and_priorities() -> None:
    db = FrameCodec().db
    ids = {m.name: m.frame_id for m in db.messages}
    assert ids == {
        "GearTorqueCmd": 0x010,
        "GearPlantState": 0x020,
        "GearCommand": 0x030,
        "GearStatus": 0x040,
        "SilTick": 0x7F0,  # SIL only, the lowest priority
    }
    assert min(ids, key=ids.__getitem__) == "GearTorqueCmd"  # lowest ID wins arbitration
    for m in db.messages:
        assert not m.is_extended_frame and m.frame_id < 0x800
        assert m.length == 8 and not m.is_fd
    cycles = {m.name: m.cycle_time for m in db.messages}
    assert cycles == {
        "GearTorqueCmd": 10,
        "GearPlantState": 10,
        "GearCommand": 100,
        "GearStatus": 100,
        "SilTick": 10,
    }
    assert [m.name for m in db.messages if m.dbc and "SIL_Only" in m.dbc.attributes] == ["SilTick"]


def test_e2e_fields_on_every_frame_and_documented() -> None:
    codec = FrameCodec()
    data_ids = set()
    for m in codec.db.messages:
        crc = m.get_signal_by_name("CRC")
        cnt = m.get_signal_by_name("AliveCounter")
        assert (crc.start, crc.length, crc.is_signed) == (0, 8, False)
        assert (cnt.start, cnt.length, cnt.is_signed) == (8, 4, False)
        assert "CRC-8" in (crc.comment or "") and "alive counter" in (cnt.comment or "")
        data_ids.add(codec.data_id(m.frame_id))
        for s in m.signals:
            assert s.byte_order == "little_endian", f"{m.name}.{s.name}"
    assert len(data_ids) == 5
    # The database comment documents the E2E scheme (cantools keeps it as the database's comment).
    text = DBC_PATH.read_text()
    for needle in (
        "CRC-8 SAE J1850",
        "0x1D",
        "init 0xFF",
        "final XOR 0xFF",
        "0x4B",
        "E2E profile 1/11",
        "alive counter",
    ):
        assert needle in text


def test_data_ids_match_the_c_codec() -> None:
    header = (ROOT / "firmware/can/gear_e2e.h").read_text()
    c_ids = {
        name: int(v, 16)
        for name, v in re.findall(r"#define GEAR_E2E_DATA_ID_(\w+) (0x[0-9A-Fa-f]+)u", header)
    }
    codec = FrameCodec()
    by_name = {
        "TORQUE_CMD": "GearTorqueCmd",
        "PLANT_STATE": "GearPlantState",
        "COMMAND": "GearCommand",
        "STATUS": "GearStatus",
        "SIL_TICK": "SilTick",
    }
    assert {by_name[k]: v for k, v in c_ids.items()} == {n: codec.data_id(n) for n in by_name.values()}


def test_torque_range_in_counts_is_the_dbcs_everywhere_it_is_written() -> None:
    """GEAR_CAN_TORQUE_RAW_MAX (gear_can.h) and its mirrors in the batch kernel and the self-test's
    host vectors are the DBC's Torque range over its scale."""
    sig = FrameCodec().db.get_message_by_name("GearTorqueCmd").get_signal_by_name("Torque")
    want = round(sig.maximum / sig.scale)
    assert round(-sig.minimum / sig.scale) == want
    header = (ROOT / "firmware/can/gear_can.h").read_text()
    found = re.search(r"#define GEAR_CAN_TORQUE_RAW_MAX (\d+)", header)
    assert found is not None and int(found.group(1)) == want
    assert "GEAR_CAN_TORQUE_RAW_MAX" in (ROOT / "firmware/app/gear_app.c").read_text()
    mirror = re.search(r"#define TORQUE_RAW_MAX (\d+)", (ROOT / "batch/gear_batch.c").read_text())
    assert mirror is not None and int(mirror.group(1)) == want
    vectors = (ROOT / "firmware/port/cortexm/tools/gear_vectors_host.c").read_text()
    assert {int(v) for v in re.findall(r"u_cmd [<>] -?(\d+)", vectors)} <= {want}


@pytest.mark.parametrize(
    ("frame", "signal", "lo", "hi"),
    [
        ("GearPlantState", "X", -5.0, 5.0),
        ("GearPlantState", "Y", -5.0, 5.0),
        ("GearTorqueCmd", "Torque", -4.0, 4.0),
        ("GearCommand", "Reference", -5.0, 5.0),
    ],
)
def test_fixed_resolutions(frame: str, signal: str, lo: float, hi: float) -> None:
    s = FrameCodec().message(frame).get_signal_by_name(signal)
    assert s.length == 20 and s.is_signed
    assert s.scale == pytest.approx(1e-5, rel=0, abs=0) and s.offset == 0
    assert (s.minimum, s.maximum) == (lo, hi)
    # the declared range fits the 20-bit field: +-5.24288 units
    assert max(abs(lo), abs(hi)) / s.scale < 2**19


def test_choices() -> None:
    codec = FrameCodec()
    for frame, sig in (("GearCommand", "Controller"), ("GearTorqueCmd", "ActiveController")):
        choices = {int(k): str(v) for k, v in codec.message(frame).get_signal_by_name(sig).choices.items()}
        assert choices == {0: "OFF", 1: "GPC", 2: "SMC"}


def test_every_frame_and_signal_has_a_comment() -> None:
    for m in FrameCodec().db.messages:
        assert (m.comment or "").strip(), m.name
        for s in m.signals:
            assert (s.comment or "").strip(), f"{m.name}.{s.name} has no CM_ comment"


def test_supervision_rules_are_stated_once_in_the_dbc() -> None:
    """The E2E and supervision rules live in the database comment (one statement for every receiver);
    the timeouts and resume counts are attributes a receiver reads."""
    text = DBC_PATH.read_text()
    assert text.count("SUPERVISION RULES") == 1
    for needle in (
        "LENGTH",
        "CRC",
        "REPEAT",
        "JUMP",
        "RANGE",
        "LOST",
        "RECOVERING",
        "E2E_TimeoutMs",
        "E2E_ResumeFrames",
        "does not trigger or time a control step",
        "Residual acceptance",
    ):
        assert needle in text, needle
    # the rules name the firmware's reject causes in the firmware's order (gear_app.h)
    header = (ROOT / "firmware/app/gear_app.h").read_text()
    order = re.findall(r"GEAR_REJ_(LENGTH|CRC|REPEAT|JUMP|RANGE) = (\d)", header)
    assert [name for name, _ in sorted(order, key=lambda t: int(t[1]))] == [
        "LENGTH",
        "CRC",
        "REPEAT",
        "JUMP",
        "RANGE",
    ]
    rules = text[text.index("SUPERVISION RULES") :]
    assert [rules.index(n) for n in ("LENGTH (", "CRC (", "REPEAT (", "JUMP (", "RANGE (")] == sorted(
        rules.index(n) for n in ("LENGTH (", "CRC (", "REPEAT (", "JUMP (", "RANGE (")
    )


def test_supervision_attributes_are_the_firmware_defaults() -> None:
    header = (ROOT / "firmware/app/gear_app.h").read_text()
    macro = {k: int(v) for k, v in re.findall(r"#define GEAR_APP_(\w+) (\d+)u", header)}
    attrs = {m.name: m.dbc.attributes for m in FrameCodec().db.messages}

    def attr(frame: str, name: str) -> int:
        return int(attrs[frame][name].value)

    tick_ms = macro["TICK_MS"]
    assert attr("GearPlantState", "E2E_TimeoutMs") == macro["STATE_TIMEOUT_TICKS"] * tick_ms
    assert attr("GearPlantState", "E2E_ResumeFrames") == macro["STATE_RESUME_FRAMES"]
    assert attr("GearCommand", "E2E_TimeoutMs") == macro["COMMAND_TIMEOUT_TICKS"] * tick_ms
    assert attr("GearCommand", "E2E_ResumeFrames") == macro["COMMAND_RESUME_FRAMES"]
    # the actuator side supervises the torque command; the status frame is not supervised
    assert attr("GearTorqueCmd", "E2E_TimeoutMs") > 0 and attr("GearTorqueCmd", "E2E_ResumeFrames") > 0
    assert "E2E_TimeoutMs" not in attrs["GearStatus"]


def test_residual_acceptance_stated_in_the_dbc_is_the_ranges() -> None:
    """The residual acceptance probabilities in the database comment follow from the declared ranges."""
    db = FrameCodec().db

    def in_range(frame: str) -> float:
        p = 1.0
        for s in db.get_message_by_name(frame).signals:
            if s.name in ("CRC", "AliveCounter") or s.minimum is None:
                continue
            lo, hi = round(s.minimum / s.scale), round(s.maximum / s.scale)
            p *= (hi - lo + 1) / 2**s.length
        return p

    text = DBC_PATH.read_text()
    # x the sequence check (2^-12) for the frames with a sequence signal; the torque frame's rule 7
    # and answer (sil/bus/supervisor.py, residual_acceptance: one fresh answer due, a window of 2)
    from sil.bus.supervisor import DriverConfig, residual_acceptance
    from sil.contract.hot import HotCodec

    tq = residual_acceptance(HotCodec(), DriverConfig().answer_window)
    for frame, stated, extra, one_in in (
        ("GearPlantState", 0.9095, 2**-12, "18,400,000"),
        ("GearCommand", 0.715, 2**-12, "23,500,000"),
        ("GearTorqueCmd", 0.572, tq["rules"] * tq["answer"], "117,000,000"),
    ):
        p = in_range(frame)
        assert abs(p - stated) < 5e-4, (frame, p)
        every = 1 / (p * 2**-12 * extra)
        assert abs(every - float(one_in.replace(",", ""))) / every < 0.01, (frame, every)
        assert f"1/{one_in}" in text
