"""The CAN contract's one source of truth, can_dbc/gear.dbc, loaded once.

Every Python path that needs a frame's ID, layout, scaling, range, cycle time or E2E data ID reads
it from :func:`load_database` (cantools, strict mode: overlapping or out-of-frame signals fail).
"""

from __future__ import annotations

import functools
from pathlib import Path

import cantools
from cantools.database.can import Database, Message

#: The contract: can_dbc/gear.dbc at the repository root.
DBC_PATH = Path(__file__).resolve().parents[2] / "can_dbc" / "gear.dbc"

#: Message names of the contract.
TORQUE = "GearTorqueCmd"
STATE = "GearPlantState"
COMMAND = "GearCommand"
STATUS = "GearStatus"
#: The SIL-only lock-step tick (DBC attribute SIL_Only): the firmware steps on it in lock-step runs.
TICK = "SilTick"
#: The frames whose sequence signal (+1 mod 4096 per frame) is checked with the alive counter.
SEQUENCE_SIGNALS = {STATE: "SampleCounter", COMMAND: "CommandSequence"}

#: The E2E signals every frame carries, and the DBC attribute with each frame's data ID.
CRC_SIGNAL = "CRC"
COUNTER_SIGNAL = "AliveCounter"
DATA_ID_ATTRIBUTE = "E2E_DataID"


#: A decoded signal value: a number, or a choice's name.
SignalValue = float | int | str


@functools.cache
def load_database(path: Path = DBC_PATH) -> Database:
    """The DBC in cantools' strict mode, loaded once per path."""
    db = cantools.database.load_file(str(path), strict=True)
    if not isinstance(db, Database):
        raise TypeError(f"{path} is not a CAN database")
    return db


def message_data_id(msg: Message) -> int:
    """The E2E data ID of a message (DBC attribute ``E2E_DataID``; the frame ID where it has none)."""
    attrs = msg.dbc.attributes if msg.dbc is not None else {}
    return int(attrs[DATA_ID_ATTRIBUTE].value) if DATA_ID_ATTRIBUTE in attrs else int(msg.frame_id)


def message_attribute(name: str, attr: str) -> int:
    """An integer DBC attribute of a message by name (KeyError when the DBC does not give it)."""
    msg = load_database().get_message_by_name(name)
    attrs = msg.dbc.attributes if msg.dbc is not None else {}
    if attr not in attrs:
        raise KeyError(f"{name} has no attribute {attr} in {DBC_PATH.name}")
    return int(attrs[attr].value)


def sil_only(msg: Message) -> bool:
    """The frame exists only on the SIL rig's bus (DBC attribute SIL_Only)."""
    attrs = msg.dbc.attributes if msg.dbc is not None else {}
    return "SIL_Only" in attrs and int(attrs["SIL_Only"].value) == 1


def decode_signals(msg: Message, data: bytes, *, choices: bool = False) -> dict[str, SignalValue]:
    """cantools' decode of one (non-multiplexed or multiplexed) message as a plain dict; choice
    names as strings when ``choices``. Raises cantools.database.DecodeError, KeyError, ValueError."""
    decoded = msg.decode(bytes(data), decode_choices=choices, scaling=True)
    if not isinstance(decoded, dict):
        raise ValueError(f"{msg.name}: unexpected container message")
    return {k: (v if isinstance(v, int | float) else str(v)) for k, v in decoded.items()}


@functools.cache
def torque_lsb_and_range(path: Path = DBC_PATH) -> tuple[float, float]:
    """The torque frame's resolution (one count, 1e-5) and physical limit (4.0), from the DBC."""
    sig = load_database(path).get_message_by_name(TORQUE).get_signal_by_name("Torque")
    if sig.maximum is None:
        raise ValueError(f"the DBC's {TORQUE}.Torque has no maximum")
    return float(sig.scale), float(sig.maximum)


def to_counts(value: float, lsb: float) -> int:
    """The nearest whole number of ``lsb`` to ``value``, ties away from zero: the rounding of the
    firmware's gear_num_to_raw, used for every quantisation to counts on the Python side."""
    n = int(abs(value) / lsb + 0.5)
    return n if value >= 0 else -n


def quantise(value: float, lsb: float) -> float:
    """``value`` rounded to a whole number of ``lsb`` (ties away from zero); ``lsb`` = 0 leaves it."""
    return value if lsb == 0.0 else to_counts(value, lsb) * lsb
