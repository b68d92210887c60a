"""The Cortex-M images: they build with the ARM presets, link no heap, fit the targets' memory,
their stack bound fits the reserved stack, and bad build options stop at configure time."""

from __future__ import annotations

import functools
import re
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent / "bench"))
import arm_size  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
HEAP_SYMBOLS = {"malloc", "free", "calloc", "realloc", "_malloc_r", "_free_r", "sbrk", "_sbrk", "_sbrk_r"}


@functools.cache
def _build_all() -> dict[str, arm_size.Image]:
    """Configures and builds every ARM preset once per session (fails, never skips, when a tool
    is missing). Cached here because test_arm_qemu.py imports the fixture, which pytest then
    sets up once per module."""
    try:
        arm_size.require_tool("arm-none-eabi-gcc")
        arm_size.require_newlib()
        arm_size.require_tool("ninja")
    except arm_size.ToolMissing as exc:
        pytest.fail(str(exc))
    host = arm_size.host_build()
    if not (host / "CMakeCache.txt").exists():
        pytest.fail(f"no host CMake build at {host}: run the tests through ./gear test")
    # The vectors come from the host core libraries: bring them up to date with the sources the
    # ARM images compile, or a stale library would show up as a false mismatch.
    proc = subprocess.run(
        ["cmake", "--build", str(host), "--target", "gear_core_fixed", "gear_core_float"],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, (
        f"host core libraries do not build:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    )
    images = {}
    for preset in arm_size.ALL_PRESETS:
        proc = arm_size.build_preset(preset)
        assert proc.returncode == 0, f"preset {preset} failed:\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}"
        images[preset] = arm_size.Image.load(arm_size.preset_binary_dir(preset), preset)
    return images


@pytest.fixture(scope="session")
def arm_images() -> dict[str, arm_size.Image]:
    return _build_all()


def test_artefacts_exist(arm_images: dict[str, arm_size.Image]) -> None:
    for img in arm_images.values():
        for ext in (".elf", ".bin", ".hex", ".map"):
            f = img.elf.with_suffix(ext)
            assert f.exists() and f.stat().st_size > 0, f"missing {f}"


def test_no_heap_linked(arm_images: dict[str, arm_size.Image]) -> None:
    for img in arm_images.values():
        syms = set(arm_size.linked_symbols(img.elf))
        assert not (syms & HEAP_SYMBOLS), f"{img.name} links heap functions {sorted(syms & HEAP_SYMBOLS)}"
        # The check itself must see symbols: the step function is there.
        assert "gear_ctrl_step" in syms


def test_application_images_fit_targets(arm_images: dict[str, arm_size.Image]) -> None:
    """Issue 6 target: whole application image <= 32 KiB flash and <= 8 KiB RAM incl. stack."""
    for preset in arm_size.APP_PRESETS:
        r = arm_size.size_report(arm_images[preset])
        assert 1024 < r.flash <= 32 * 1024, r.line()
        assert r.ram <= 8 * 1024, r.line()


def test_stack_bound_fits_reserved_stack(arm_images: dict[str, arm_size.Image]) -> None:
    for img in arm_images.values():
        r = arm_size.size_report(img)
        assert not r.dynamic_frames, f"{img.name}: dynamic stack frames {r.dynamic_frames}"
        assert 0 < r.stack_bound <= r.stack_reserved, r.line()


def _vfp_instructions(img: arm_size.Image, roots: tuple[str, ...]) -> dict[str, int]:
    """FPU (VFP) instructions per function in the call graph below roots, from the disassembly."""
    syms = set(arm_size.linked_symbols(img.elf))
    graph = arm_size.CallGraph.load(img.objects, syms)
    names = {t.split(":")[-1] for r in roots for t in graph.reachable(r)}
    assert set(roots) <= names
    dis = subprocess.run(
        ["arm-none-eabi-objdump", "-d", "--no-show-raw-insn", str(img.elf)],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    counts: dict[str, int] = {}
    current = None
    for line in dis.splitlines():
        if line.endswith(">:"):
            current = line.split("<")[1].rstrip(">:")
        elif current in names and re.search(r"\tv[a-z]", line):
            counts[current] = counts.get(current, 0) + 1
    return counts


def test_fixed_point_step_uses_no_fpu(arm_images: dict[str, arm_size.Image]) -> None:
    """The fixed build on the M4F must not touch the FPU in the 100 Hz path (everything
    gear_app_tick, gear_app_on_frame and gear_ctrl_step call); the float build must (so the
    check can fail). Init and design may use floating point (soft double)."""
    roots = ("gear_app_tick", "gear_app_on_frame", "gear_ctrl_step")
    assert _vfp_instructions(arm_images["stm32f405-fixed"], roots) == {}
    assert sum(_vfp_instructions(arm_images["stm32f405-float"], roots).values()) > 0


def _configure(tmp_path: Path, *defs: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [
            "cmake",
            "-S",
            str(ROOT),
            "-B",
            str(tmp_path),
            "-G",
            "Ninja",
            f"-DCMAKE_TOOLCHAIN_FILE={ROOT / 'cmake/arm-none-eabi.cmake'}",
            f"-DGEAR_HOST_BUILD={arm_size.host_build()}",
            *defs,
        ],
        capture_output=True,
        text=True,
    )


@pytest.mark.parametrize(
    ("defs", "message"),
    [
        (("-DGEAR_CPU=cortex-m0", "-DGEAR_BOARD=stm32f072", "-DGEAR_NUMERIC=float"), "no FPU"),
        (("-DGEAR_CPU=cortex-m0", "-DGEAR_BOARD=microbit", "-DGEAR_NUMERIC=float"), "no FPU"),
        (
            ("-DGEAR_CPU=cortex-m4", "-DGEAR_BOARD=stm32f405", "-DGEAR_NUMERIC=double"),
            "GEAR_NUMERIC 'double' is not supported",
        ),
        (("-DGEAR_CPU=cortex-m4", "-DGEAR_BOARD=microbit", "-DGEAR_NUMERIC=fixed"), "is a cortex-m0"),
        (("-DGEAR_CPU=cortex-m7", "-DGEAR_BOARD=stm32f405", "-DGEAR_NUMERIC=fixed"), "GEAR_CPU='cortex-m7'"),
        (("-DGEAR_CPU=cortex-m4", "-DGEAR_BOARD=stm32h7", "-DGEAR_NUMERIC=fixed"), "GEAR_BOARD='stm32h7'"),
        (
            ("-DGEAR_CPU=cortex-m4", "-DGEAR_BOARD=stm32f405", "-DGEAR_NUMERIC=fixed", "-DGEAR_CLOCK=rc"),
            "GEAR_CLOCK 'rc' is not supported",
        ),
        (
            ("-DGEAR_CPU=cortex-m0", "-DGEAR_BOARD=microbit", "-DGEAR_NUMERIC=fixed", "-DGEAR_CLOCK=hsi"),
            "GEAR_CLOCK applies to the STM32 boards only",
        ),
    ],
)
def test_bad_options_fail_at_configure(tmp_path: Path, defs: tuple[str, ...], message: str) -> None:
    proc = _configure(tmp_path, *defs)
    assert proc.returncode != 0
    assert message in " ".join(proc.stderr.split()), proc.stderr[-2000:]
    assert not (tmp_path / "build.ninja").exists()


def test_missing_tool_names_debian_package(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PATH", "/nonexistent")
    with pytest.raises(arm_size.ToolMissing, match="gcc-arm-none-eabi"):
        arm_size.require_tool("arm-none-eabi-gcc")
    with pytest.raises(arm_size.ToolMissing, match="Debian package qemu-system-arm"):
        arm_size.require_tool("qemu-system-arm")


def test_every_clock_source_compiles_strictly(tmp_path: Path) -> None:
    """GEAR_CLOCK=crystal|bypass|hsi changes only the start-up (gear_boot.c): it compiles for both
    STM32 boards with each source and the firmware's strict warnings (the presets build the boards'
    defaults in full). The start-up logic itself is tested on a simulated register file
    (firmware/port/cortexm/host/test_boot_sim.c, under ctest)."""
    flags = re.search(
        r"target_compile_options\(gear_warnings INTERFACE\s+(.*?)\)",
        (ROOT / "firmware/CMakeLists.txt").read_text(),
        re.S,
    )
    assert flags is not None
    warn = flags.group(1).split()
    port = ROOT / "firmware/port/cortexm"
    for board, cpu in (("STM32F405", "cortex-m4"), ("STM32F072", "cortex-m0")):
        for source in ("GEAR_CLOCK_HSE_CRYSTAL", "GEAR_CLOCK_HSE_BYPASS", "GEAR_CLOCK_HSI"):
            defs = [f"-DGEAR_BOARD_{board}=1", f"-DGEAR_BOARD_CLOCK={source}", f"-I{port}"]
            cmd = ["arm-none-eabi-gcc", f"-mcpu={cpu}", "-mthumb", "-std=c11", "-O2", *warn, *defs, "-c"]
            cmd += [str(port / "gear_boot.c"), "-o", str(tmp_path / "boot.o")]
            proc = subprocess.run(cmd, capture_output=True, text=True)
            assert proc.returncode == 0, f"{board} {source}:\n{proc.stderr}"
