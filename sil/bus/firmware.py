"""The firmware process (firmware/port/linux, gear_fw_float / gear_fw_fixed): started before a run,
stopped after it, its stats JSON read back."""

from __future__ import annotations

import json
import os
import signal
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sil.bus import RunError
from sil.core import build_dir


def firmware_path(build: Path | None, numeric: str) -> Path:
    """The gear_fw binary of a numeric build in a CMake build (default: $GEAR_BUILD or build/)."""
    return (build or build_dir()) / "firmware" / "port" / "linux" / f"gear_fw_{numeric}"


@dataclass
class Firmware:
    """The firmware process: ``start()`` before the run, ``stop()`` after it."""

    binary: Path
    argv: list[str]
    stats_path: Path | None = None
    log_path: Path | None = None
    proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        if not self.binary.is_file() or not os.access(self.binary, os.X_OK):
            raise RunError(f"firmware binary {self.binary} not found (build it: ./gear build)")
        # appended: a restarted firmware (a fault campaign) keeps its predecessor's log
        out = self.log_path.open("ab") if self.log_path else subprocess.DEVNULL
        try:
            self.proc = subprocess.Popen(
                [str(self.binary), *self.argv], stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT
            )
        finally:
            if self.log_path:
                out.close()  # type: ignore[union-attr]

    @property
    def ended(self) -> bool:
        """The process was started and has ended."""
        return self.proc is not None and self.proc.poll() is not None

    def kill(self) -> int:
        """SIGKILL (a fault), and its status."""
        assert self.proc is not None
        self.proc.kill()
        return self.proc.wait()

    def hang(self) -> None:
        """SIGSTOP (a fault: a hung firmware); ``stop()`` still ends it cleanly."""
        assert self.proc is not None
        self.proc.send_signal(signal.SIGSTOP)

    def check_alive(self) -> None:
        if self.proc is not None and self.proc.poll() is not None:
            raise RunError(
                f"the firmware process {self.binary.name} exited early (status {self.proc.returncode})"
            )

    def stop(self) -> dict[str, Any]:
        """SIGTERM (and SIGCONT, should it be stopped), wait, and return its stats JSON (empty when it
        wrote none)."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            self.proc.send_signal(signal.SIGCONT)
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self.stats_path and self.stats_path.exists():
            try:
                return dict(json.loads(self.stats_path.read_text()))
            except (OSError, ValueError):
                return {"error": f"unreadable stats file {self.stats_path}"}
        return {}
