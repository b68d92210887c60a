"""A send/expect helper for tests on a real CAN bus, in the style of cantools' ``Tester``.

:class:`BusTester` opens a python-can SocketCAN bus and speaks the contract through the checked
codec (sil.contract.codec): ``send(name, signals)`` encodes with the E2E CRC and the next alive
counter of that frame; ``expect(name, timeout_s, where=...)`` waits, on the frames as they come
(no sleeps), for the next frame of that name whose decoded signals match ``where`` and returns it,
or None at the timeout. Frames that fail the E2E or range checks are counted by cause in
``rejected`` and skipped, as a receiver would.

    with BusTester("vcan0") as t:
        t.send("GearPlantState", {"X": 0.01, "Y": 0.01, "SampleCounter": 0})
        frame = t.expect("GearTorqueCmd", timeout_s=1.0, where={"AnsweredSample": 0})

Also the helpers of the tests that compare a target with the SIL (tests/test_pil*.py):
:func:`sil_batch` runs lock-step SIL runs (gear_fw over vcan, ``sil.cli.run.run_bus``) of named
configurations in one user-mode Linux boot (natively where the kernel has CAN), and
:func:`torque_counts` reads a run's commanded torque in counts of GearTorqueCmd.Torque.
"""

from __future__ import annotations

import json
import os
import pickle
import sys
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from types import TracebackType
from typing import Any

import can

from sil.contract.codec import (
    CanCodecError,
    DecodedFrame,
    FrameCodec,
    FrameReceiver,
    FrameSender,
)
from sil.contract.dbc import SignalValue

Condition = Mapping[str, SignalValue] | Callable[[DecodedFrame], bool] | None


class BusTester:
    """send/expect on one CAN channel with the contract's E2E protection."""

    def __init__(self, channel: str = "vcan0", *, receive_own_messages: bool = False) -> None:
        self.codec = FrameCodec()
        self.sender = FrameSender(self.codec)
        self.receiver = FrameReceiver(self.codec)
        self.bus = can.Bus(interface="socketcan", channel=channel, receive_own_messages=receive_own_messages)
        self.received: list[can.Message] = []

    @property
    def rejected(self) -> dict[str, int]:
        return self.receiver.rejected

    def send(self, name: str, signals: Mapping[str, SignalValue]) -> bytes:
        """Encode (CRC, next alive counter of this frame) and send; returns the payload."""
        frame_id, payload = self.sender.frame(name, signals)
        self.bus.send(can.Message(arbitration_id=frame_id, data=payload, is_extended_id=False))
        return payload

    def send_raw(self, frame_id: int, data: bytes) -> None:
        """Send bytes as they are (a forged or malformed frame)."""
        self.bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))

    def expect(self, name: str, timeout_s: float = 1.0, where: Condition = None) -> DecodedFrame | None:
        """The next frame ``name`` that passes the receiver's checks and matches ``where`` (a dict of
        signal values, or a predicate), or None when ``timeout_s`` passes first."""
        frame_id = self.codec.message(name).frame_id
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            msg = self.bus.recv(timeout=left)
            if msg is None:
                return None
            self.received.append(msg)
            if msg.arbitration_id != frame_id or msg.is_error_frame:
                continue
            try:
                decoded = self.receiver.accept(msg.arbitration_id, bytes(msg.data))
            except CanCodecError:
                continue
            if _matches(decoded, where):
                return decoded
        return None

    def flush_input(self) -> int:
        """Drop what is queued; returns how many frames were dropped."""
        n = 0
        while self.bus.recv(timeout=0.0) is not None:
            n += 1
        return n

    def close(self) -> None:
        self.bus.shutdown()

    def __enter__(self) -> BusTester:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def _matches(frame: DecodedFrame, where: Condition) -> bool:
    if where is None:
        return True
    if callable(where):
        return bool(where(frame))
    return all(frame.signals.get(k) == v for k, v in where.items())


# ---------------------------------------------------------------- SIL runs to compare a target with

ROOT = Path(__file__).resolve().parents[1]
_BATCH = "sil_batch.pickle"


def in_guest(argv: list[str], timeout_s: float = 600.0) -> Any:
    """``python argv...`` where vcan0 exists (inside one user-mode Linux boot where this kernel has no
    CAN: sil.bus.canenv.run_with_vcan), from the project root, with the project on PYTHONPATH and
    GEAR_SIL_BUS_CHILD=1 (the runs know they are a test's batch). Returns the CompletedRun."""
    from sil.bus import canenv

    env = dict(os.environ, GEAR_SIL_BUS_CHILD="1", PYTHONPATH=str(ROOT))
    return canenv.run_with_vcan([sys.executable, *argv], cwd=ROOT, env=env, timeout_s=timeout_s)


def sil_batch(out: Path, build: Path, cfgs: Mapping[str, Any], timeout_s: float = 600.0) -> dict[str, Path]:
    """The lock-step SIL run of each named RunConfig into ``out/<name>`` (run_bus: gear_fw over vcan0),
    all in one user-mode Linux boot where this kernel has no CAN. Returns the run folders; AssertionError
    with the guest's output when a run fails (its logs stay in its folder)."""
    out.mkdir(parents=True, exist_ok=True)
    (out / _BATCH).write_bytes(pickle.dumps(dict(cfgs)))
    res = in_guest(["-m", "sil.testing", str(out), str(build)], timeout_s)
    status_file = out / "batch.json"
    status = json.loads(status_file.read_text()) if status_file.exists() else None
    if res.returncode != 0 or status != {name: 0 for name in cfgs}:
        raise AssertionError(
            f"the SIL batch failed (status {res.returncode}, runs {status}):\n"
            f"{res.stderr[-3000:]}\n{res.stdout[-2000:]}"
        )
    return {name: out / name for name in cfgs}


def _sil_batch_main(out: Path, build: Path) -> int:
    """The guest side of :func:`sil_batch`."""
    from sil.cli.run import run_bus

    cfgs = pickle.loads((out / _BATCH).read_bytes())
    status = {name: run_bus(cfg, out / name, build, uml=True) for name, cfg in cfgs.items()}
    (out / "batch.json").write_text(json.dumps(status))
    return 0


def torque_counts(run_dir: Path) -> Any:
    """A run's commanded torque (trace.csv u_cmd) in counts of GearTorqueCmd.Torque (numpy int64)."""
    import numpy as np

    from sil.analysis.trace import read_trace
    from sil.contract.hot import HotCodec

    u = read_trace(run_dir / "trace.csv").u_cmd
    return np.round(u / HotCodec().u_scale).astype(np.int64)


if __name__ == "__main__":
    sys.exit(_sil_batch_main(Path(sys.argv[1]), Path(sys.argv[2])))
