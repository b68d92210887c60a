"""``./gear flash`` without hardware (firmware/port/cortexm/tools/gear_flash.py): OpenOCD parses each
board's configuration, the command names the board's image, and flashing with no probe attached ends
with a message that says so (this machine has no probe: that path really runs OpenOCD)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from test_arm_images import arm_images  # noqa: F401  (the shared build fixture)

ROOT = Path(__file__).resolve().parents[1]
TOOL = ROOT / "firmware" / "port" / "cortexm" / "tools" / "gear_flash.py"
BOARDS = {
    "stm32f4discovery": "gear_stm32f405_fixed.elf",
    "stm32f405-stlink": "gear_stm32f405_fixed.elf",
    "nucleo-f072rb": "gear_stm32f072_fixed.elf",
}


def _flash(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(TOOL), *args], capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("board", sorted(BOARDS))
def test_check_parses_the_configuration(board: str, arm_images: object) -> None:  # noqa: F811
    res = _flash("--board", board, "--check")
    assert res.returncode == 0, res.stderr
    assert "would run: " in res.stdout and "openocd" in res.stdout
    assert BOARDS[board] in res.stdout and "verify reset exit" in res.stdout


def test_no_probe_is_a_clear_error(arm_images: object) -> None:  # noqa: F811
    res = _flash("--board", "stm32f4discovery")
    assert res.returncode == 1
    assert "no probe attached" in res.stderr, res.stderr


def test_bad_board_image_and_numeric_are_refused(tmp_path: Path) -> None:
    res = _flash("--board", "nucleo-f446re", "--check")
    assert res.returncode == 1 and "unknown board" in res.stderr and "stm32f4discovery" in res.stderr
    res = _flash("--board", "nucleo-f072rb", "--numeric", "float", "--check")
    assert res.returncode == 1 and "fixed image only" in res.stderr, res.stderr
    res = _flash("--board", "nucleo-f072rb", "--image", str(tmp_path / "none.elf"), "--check")
    assert res.returncode == 1 and "not found" in res.stderr
