"""Builds the libFuzzer target firmware/can/fuzz/fuzz_gear_can.c (ASan + UBSan) and its seed corpus:
the one recipe for the CI run (tests/test_can_fuzz.py) and the long run (tests/bench/bench_fuzz.py).

clang with libFuzzer's runtime is needed (Debian: clang, libclang-rt-14-dev in .ci/apt-packages);
a missing tool raises FuzzBuildError with the reason (the callers fail, never skip).
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SANITIZERS = "fuzzer,address,undefined"
# libFuzzer's own limits per input (records of 11 bytes: up to 100 steps)
MAX_LEN = 1100


class FuzzBuildError(RuntimeError):
    """The fuzz target could not be built; the message says why."""


def build(out_dir: Path, build_dir: Path) -> Path:
    """Compiles the target into out_dir and returns the executable."""
    clang = shutil.which("clang")
    if clang is None:
        raise FuzzBuildError(
            "clang is not installed (Debian: clang and libclang-rt-14-dev, see .ci/apt-packages)"
        )
    core = build_dir / "firmware/core/libgear_core_float.a"
    if not core.exists():
        raise FuzzBuildError(f"{core} is missing: build the firmware first (./gear build)")
    exe = out_dir / "fuzz_gear_can"
    fw = ROOT / "firmware"
    cmd = [
        clang, "-g", "-O1", "-std=c11", "-Wall", "-Wextra", "-Werror",
        f"-fsanitize={SANITIZERS}", "-fno-sanitize-recover=all",
        f"-I{fw / 'can'}", f"-I{fw / 'can/generated'}", f"-I{fw / 'app'}", f"-I{fw / 'core'}",
        "-DGEAR_FIXED_POINT=0",
        str(fw / "can/fuzz/fuzz_gear_can.c"), str(fw / "can/gear_can.c"), str(fw / "can/gear_e2e.c"),
        str(fw / "can/generated/gear_dbc.c"), str(fw / "app/gear_app.c"), str(core), "-lm", "-o", str(exe),
    ]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise FuzzBuildError("building the fuzz target failed:\n" + proc.stderr)
    return exe


def seed(corpus: Path) -> None:
    """Both channels brought up (frames with CRC and counter fixed up by the target: op 0|4|8), then
    control ticks, so the fuzzer starts from the OK state as well as from the empty input; and the
    port status op (2|0x10)."""
    corpus.mkdir(parents=True, exist_ok=True)
    state, cmd = bytes([0x0C, 0x00, 8, 0, 0, 0x40]) + bytes(5), bytes([0x0C, 0x03, 8, 0, 0x50]) + bytes(6)
    tick = bytes([0x01, 100, 0]) + bytes(8)
    port = bytes([0x12, 3, 0, 1, 2, 3, 4, 0, 5, 0, 0])
    (corpus / "bring_up").write_bytes((cmd + state + tick) * 8 + (state + tick) * 20 + port + tick * 60)


FINDINGS = ("ERROR: AddressSanitizer", "runtime error:", "deadly signal", "ERROR: libFuzzer")


def findings(stderr: str, work: Path) -> list[str]:
    """What the run found: sanitizer or libFuzzer reports in its output, crash/leak/timeout files."""
    found = [f for f in FINDINGS if f in stderr]
    for pattern in ("crash-*", "leak-*", "timeout-*", "oom-*"):
        found += [p.name for p in work.glob(pattern)]
    return found
