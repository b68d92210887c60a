"""``./gear flash --board NAME``: write an STM32 application image through a debug probe with OpenOCD
(the Debian package openocd), verify it and reset the chip.

Boards (the image each takes, its clock source, the CAN wiring):

=================  ==========================  ==========================================================
board              image (CMake preset)        notes
=================  ==========================  ==========================================================
stm32f4discovery   stm32f405-{float,fixed}     STM32F407VG (the F405 image runs unchanged: same core, flash
                                               and CAN1), 8 MHz crystal = the image's default clock
                                               (GEAR_CLOCK crystal); on-board ST-LINK/V2 (SWD)
stm32f405-stlink   stm32f405-{float,fixed}     any STM32F405 board with an 8 MHz crystal and an
                                               ST-LINK on SWD (interface/stlink.cfg, target/stm32f4x.cfg)
nucleo-f072rb      m0-fixed                    STM32F072RB, HSE bypass from the on-board ST-LINK/V2-1's 8 MHz
                                               MCO = the image's default clock (GEAR_CLOCK bypass)
=================  ==========================  ==========================================================

CAN on every board: PB8 = CAN_RX, PB9 = CAN_TX (alternate function 9 on the F4, 4 on the F0) to a
3.3 V transceiver (e.g. TI SN65HVD230: D = PB9, R = PB8), 120 ohm at each end of the bus, 500 kbit/s.

``--check`` validates without hardware: OpenOCD parses the board configuration (``-c shutdown`` after
the scripts, before any adapter is opened), the image exists and was built for the board's chip; it
prints the command it would run. Without ``--check`` the image is written with OpenOCD's ``program
ELF verify reset exit``; when no probe answers, the message says so and the exit status is 1.

    ./gear flash --board NAME [--numeric fixed|float] [--image ELF] [--check]
"""

from __future__ import annotations

import argparse
import json
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[4]


class FlashError(RuntimeError):
    """What is missing or wrong, in one line."""


#: board -> (image board, presets by numeric, OpenOCD scripts)
BOARDS: dict[str, tuple[str, dict[str, str], list[str]]] = {
    "stm32f4discovery": (
        "stm32f405",
        {"float": "stm32f405-float", "fixed": "stm32f405-fixed"},
        ["board/stm32f4discovery.cfg"],
    ),
    "stm32f405-stlink": (
        "stm32f405",
        {"float": "stm32f405-float", "fixed": "stm32f405-fixed"},
        ["interface/stlink.cfg", "target/stm32f4x.cfg"],
    ),
    "nucleo-f072rb": ("stm32f072", {"fixed": "m0-fixed"}, ["board/st_nucleo_f0.cfg"]),
}
#: OpenOCD's words for "no probe": the adapter driver found no device.
NO_PROBE = ("open failed", "no device found", "unable to find", "libusb_open", "could not find")


def openocd() -> str:
    path = shutil.which("openocd")
    if path is None:
        raise FlashError("openocd not found: install the Debian package openocd (./gear setup does it)")
    return path


def image_for(board: str, numeric: str, image: Path | None) -> Path:
    """The ELF to write: --image, or the board's preset build (built when missing)."""
    chip, presets, _ = BOARDS[board]
    if image is not None:
        if not image.is_file():
            raise FlashError(f"image {image} not found")
        return image
    if numeric not in presets:
        raise FlashError(
            f"{board} takes the {'/'.join(presets)} image only (GEAR_NUMERIC={numeric} is not built for it)"
        )
    preset = presets[numeric]
    bdir = ROOT / "build" / f"arm-{preset}"
    if not (bdir / "gear_image.json").is_file():
        for cmd in (["cmake", "--preset", preset], ["cmake", "--build", str(bdir)]):
            res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
            if res.returncode != 0:
                raise FlashError(f"{' '.join(cmd)} failed:\n{res.stdout[-2000:]}{res.stderr[-2000:]}")
    manifest = json.loads((bdir / "gear_image.json").read_text())
    if manifest.get("board") != chip:
        raise FlashError(f"{bdir} holds a {manifest.get('board')} image, not one for {board} ({chip})")
    elf = Path(manifest["elf"])
    if not elf.is_file():
        raise FlashError(f"image {elf} not built (cmake --build {bdir})")
    return elf


def openocd_argv(board: str, action: list[str]) -> list[str]:
    argv = [openocd()]
    for script in BOARDS[board][2]:
        argv += ["-f", script]
    for cmd in action:
        argv += ["-c", cmd]
    return argv


def check(board: str, elf: Path) -> list[str]:
    """OpenOCD parses the board's scripts (no adapter opened); returns the program command."""
    res = subprocess.run(openocd_argv(board, ["shutdown"]), capture_output=True, text=True, timeout=60)
    if res.returncode != 0:
        raise FlashError(f"OpenOCD refused the configuration of {board}:\n{res.stderr[-2000:]}")
    return openocd_argv(board, [f"program {elf} verify reset exit"])


def flash(board: str, elf: Path) -> None:
    argv = check(board, elf)
    res = subprocess.run(argv, capture_output=True, text=True, timeout=300)
    if res.returncode != 0:
        text = res.stderr + res.stdout
        if any(w in text.lower() for w in NO_PROBE):
            raise FlashError(
                f"no probe attached: OpenOCD found no debug adapter for {board} (connect the board's ST-LINK "
                f"by USB; {' '.join(BOARDS[board][2])}): " + "; ".join(text.strip().splitlines()[-3:])
            )
        raise FlashError(f"writing {elf.name} to {board} failed:\n{text[-2000:]}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="./gear flash", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--board", required=True, help=f"one of {', '.join(BOARDS)}")
    ap.add_argument(
        "--numeric", default="fixed", choices=["fixed", "float"], help="the image's numeric build"
    )
    ap.add_argument("--image", type=Path, help="an ELF to write instead of the board's preset build")
    ap.add_argument(
        "--check", action="store_true", help="validate the configuration and image; no probe needed"
    )
    args = ap.parse_args(argv)
    try:
        if args.board not in BOARDS:
            raise FlashError(f"unknown board {args.board!r}: use one of {', '.join(BOARDS)}")
        elf = image_for(args.board, args.numeric, args.image)
        if args.check:
            print("would run: " + shlex.join(check(args.board, elf)))
            return 0
        flash(args.board, elf)
    except FlashError as exc:
        print(f"gear flash: {exc}", file=sys.stderr)
        return 1
    print(f"gear flash: {elf.name} written to {args.board}, verified, reset")
    return 0


if __name__ == "__main__":
    sys.exit(main())
