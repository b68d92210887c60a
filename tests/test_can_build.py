"""The CAN codec and the application layer are in the build, and their fixed-point path is float-free."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest
from conftest import BUILD, ROOT

C_TESTS = {"can_codec", "can_codec_asan_ubsan", "app_supervision_float", "app_supervision_fixed",
           "app_supervision_asan_ubsan"}  # fmt: skip
WARNINGS = ["-Wall", "-Wextra", "-Werror", "-pedantic", "-Wconversion", "-Wsign-conversion"]
WARNINGS += ["-Wdouble-promotion", "-Wfloat-equal", "-Wundef", "-Wshadow", "-Wcast-align", "-Wvla"]


def test_c_tests_are_registered(build_dir: Path) -> None:
    out = subprocess.run(
        ["ctest", "--show-only=json-v1"], cwd=build_dir, capture_output=True, text=True, check=True
    ).stdout
    names = {t["name"] for t in json.loads(out)["tests"]}
    missing = C_TESTS - names
    assert not missing, f"ctest in {BUILD} lacks {sorted(missing)} (firmware/can, firmware/app CMakeLists)"


@pytest.mark.parametrize("source", ["can/gear_can.c", "can/gear_e2e.c", "app/gear_app.c"])
def test_cortex_m0_fixed_build_needs_no_floating_point(tmp_path: Path, source: str) -> None:
    """The Cortex-M0 has no FPU: any float or double operation would pull in a soft-float helper
    (__aeabi_f*, __aeabi_d*, conversions __aeabi_*2f / *2d). None may be referenced."""
    gcc = shutil.which("arm-none-eabi-gcc")
    if gcc is None:
        pytest.fail("arm-none-eabi-gcc is not installed (Debian: gcc-arm-none-eabi, see .ci/apt-packages)")
    fw = ROOT / "firmware"
    obj = tmp_path / "out.o"
    cmd = [gcc, "-mcpu=cortex-m0", "-mthumb", "-std=c11", "-O2", "-DGEAR_FIXED_POINT=1", *WARNINGS,
           f"-I{fw / 'can'}", f"-I{fw / 'can/generated'}", f"-I{fw / 'app'}", f"-I{fw / 'core'}",
           "-c", str(fw / source), "-o", str(obj)]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    undefined = subprocess.run(
        ["arm-none-eabi-nm", "-u", str(obj)], capture_output=True, text=True, check=True
    ).stdout.split()
    soft_float = [s for s in undefined if re.match(r"__aeabi_(f|d|[a-z0-9]*2f|[a-z0-9]*2d)", s)]
    assert not soft_float, f"{source} uses floating point on the M0: {soft_float}"
