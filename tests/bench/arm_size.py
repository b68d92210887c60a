"""Size and stack report of the Cortex-M images (printed by ``./gear size``).

For every image built with the ARM presets (a ``gear_image.json`` manifest in its build
directory): flash (vector table + code + constants + .data load image), RAM (.stack + .data +
.bss), .data and .bss from ``arm-none-eabi-size -A``, and a static stack bound from the
per-function frames and call edges GCC writes with ``-fstack-usage -fcallgraph-info=su``
(one ``.ci`` file per object):

    bound = deepest path from gear_reset_handler (start-up and main loop)
          + deepest interrupt path, once per preemption level, each with its exception frame
            (8 words; 26 words with the FPU's lazy-stacked context on Cortex-M4F)

Functions without a frame size (libgcc and newlib routines, linked as binaries) are charged
EXTERN_FRAME_BYTES each; an indirect call is charged the deepest path of any function in the
image. Recursion, which the core forbids, makes the bound fail loudly.

Also the module the tests and bench_arm.py share: configure and build the presets, find the
images and check the tools. Usage: python tests/bench/arm_size.py [--no-build] [--json FILE]
(builds the ARM presets incrementally first, with $GEAR_BUILD or build/ as the host build).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
APP_PRESETS = ["stm32f405-float", "stm32f405-fixed", "m0-fixed"]
QEMU_PRESETS = ["qemu-m4-float", "qemu-m4-fixed", "qemu-m0-fixed"]
ALL_PRESETS = APP_PRESETS + QEMU_PRESETS
# Debian package of each tool: a missing tool is an error that names it (./gear installs them).
TOOLS = {
    "arm-none-eabi-gcc": "gcc-arm-none-eabi",
    "arm-none-eabi-size": "binutils-arm-none-eabi",
    "arm-none-eabi-nm": "binutils-arm-none-eabi",
    "qemu-system-arm": "qemu-system-arm",
    "cmake": "cmake",
    "ninja": "ninja-build",
}
EXTERN_FRAME_BYTES = 64
ISR_ROOTS = ("gear_isr_systick", "gear_isr_can_rx0", "gear_isr_can_sce", "gear_hardfault_handler")
FLASH_SECTIONS = (".isr_vector", ".text", ".ARM.exidx", ".data")
RAM_SECTIONS = (".stack", ".data", ".bss")


class ToolMissing(RuntimeError):
    """A required tool is not installed; the message names the Debian package."""


def require_tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        pkg = TOOLS.get(name, name)
        raise ToolMissing(
            f"{name} not found: install the Debian package {pkg}"
            " (./gear setup installs it from .ci/apt-packages)"
        )
    return path


def require_newlib() -> None:
    out = subprocess.run(
        [require_tool("arm-none-eabi-gcc"), "-mcpu=cortex-m4", "-mthumb", "-print-file-name=libc.a"],
        capture_output=True,
        text=True,
    ).stdout.strip()
    if not out or not Path(out).is_absolute() or not Path(out).exists():
        raise ToolMissing(
            "newlib for arm-none-eabi not found: install the Debian package libnewlib-arm-none-eabi"
        )


def host_build() -> Path:
    return Path(os.environ.get("GEAR_BUILD", ROOT / "build"))


def preset_binary_dir(preset: str) -> Path:
    """The preset's binaryDir (build/arm-*), or $GEAR_ARM_BUILD/<preset> when that is set."""
    override = os.environ.get("GEAR_ARM_BUILD")
    if override:
        return Path(override) / preset
    return ROOT / "build" / f"arm-{preset}"


def build_preset(preset: str) -> subprocess.CompletedProcess[str]:
    """Configures (with the host build as vector source) and builds one preset."""
    for tool in ("cmake", "ninja", "arm-none-eabi-gcc"):
        require_tool(tool)
    bdir = preset_binary_dir(preset)
    cfg = [
        "cmake",
        "--preset",
        preset,
        "-B",
        str(bdir),
        f"-DGEAR_HOST_BUILD={host_build()}",
    ]
    proc = subprocess.run(cfg, cwd=ROOT, capture_output=True, text=True)
    if proc.returncode != 0:
        return proc
    return subprocess.run(["cmake", "--build", str(bdir)], cwd=ROOT, capture_output=True, text=True)


@dataclass
class Image:
    name: str
    board: str
    cpu: str
    numeric: str
    image: str
    elf: Path
    objects: Path
    preset: str = ""

    @staticmethod
    def load(bdir: Path, preset: str = "") -> Image:
        m = json.loads((bdir / "gear_image.json").read_text())
        return Image(
            m["name"],
            m["board"],
            m["cpu"],
            m["numeric"],
            m["image"],
            Path(m["elf"]),
            Path(m["objects"]),
            preset,
        )


def find_images(presets: list[str] | None = None) -> list[Image]:
    out = []
    for p in presets or ALL_PRESETS:
        bdir = preset_binary_dir(p)
        if (bdir / "gear_image.json").exists() and Image.load(bdir).elf.exists():
            out.append(Image.load(bdir, p))
    return out


def section_sizes(elf: Path) -> dict[str, int]:
    text = subprocess.run(
        [require_tool("arm-none-eabi-size"), "-A", str(elf)], capture_output=True, text=True, check=True
    ).stdout
    sizes: dict[str, int] = {}
    for line in text.splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0].startswith(".") and parts[1].isdigit():
            sizes[parts[0]] = int(parts[1])
    return sizes


def linked_symbols(elf: Path) -> dict[str, int]:
    """Defined symbols -> size (nm -S)."""
    text = subprocess.run(
        [require_tool("arm-none-eabi-nm"), "-S", "--defined-only", str(elf)],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    syms: dict[str, int] = {}
    for line in text.splitlines():
        parts = line.split()
        if len(parts) == 4:
            syms[parts[3]] = int(parts[1], 16)
        elif len(parts) == 3:
            syms.setdefault(parts[2], 0)
    return syms


_NODE = re.compile(r'node: \{ title: "([^"]+)" label: "([^"]*)"')
_EDGE = re.compile(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"')
_FRAME = re.compile(r"\\n(\d+) bytes \((static|dynamic[^)]*)\)")


@dataclass
class CallGraph:
    frame: dict[str, int] = field(default_factory=dict)
    dynamic: set[str] = field(default_factory=set)
    calls: dict[str, set[str]] = field(default_factory=dict)

    @staticmethod
    def load(objects: Path, linked: set[str]) -> CallGraph:
        g = CallGraph()
        raw_edges: list[tuple[str, str]] = []
        for ci in sorted(objects.rglob("*.ci")):
            for m in _NODE.finditer(ci.read_text()):
                title, label = m.group(1), m.group(2)
                fm = _FRAME.search(label)
                if fm:
                    g.frame[title] = int(fm.group(1))
                    if fm.group(2) != "static":
                        g.dynamic.add(title)
            raw_edges += _EDGE.findall(ci.read_text())
        for src, dst in raw_edges:
            g.calls.setdefault(src, set()).add(dst)
        # Keep only functions that survived --gc-sections (static ones are "file:name").
        keep = {t for t in g.frame if t.split(":")[-1] in linked}
        g.frame = {t: v for t, v in g.frame.items() if t in keep}
        return g

    def reachable(self, fn: str) -> set[str]:
        """Every function reachable from fn (titles; static functions are "file:name")."""
        seen: set[str] = set()
        todo = [fn]
        while todo:
            f = todo.pop()
            if f not in seen:
                seen.add(f)
                todo += sorted(self.calls.get(f, set()))
        return seen

    def depth(self, fn: str, stack: tuple[str, ...] = ()) -> int:
        if fn in stack:
            raise ValueError(f"recursion through {' -> '.join(stack + (fn,))}: no static stack bound")
        if fn == "__indirect_call":
            return max((self.depth(f, stack) for f in self.frame if f not in stack), default=0)
        own = self.frame.get(fn, EXTERN_FRAME_BYTES)
        callees = self.calls.get(fn, set())
        return own + max((self.depth(c, stack + (fn,)) for c in callees), default=0)


@dataclass
class SizeReport:
    name: str
    board: str
    cpu: str
    numeric: str
    image: str
    flash: int
    ram: int
    data: int
    bss: int
    stack_reserved: int
    stack_bound: int
    stack_main_path: int
    stack_isr_path: int
    dynamic_frames: list[str]
    core_state_bytes: int
    core_static_bytes: int
    core_step_stack: int

    def line(self) -> str:
        return (
            f"{self.name:34s} flash {self.flash:6d} B  RAM {self.ram:6d} B"
            f" (.data {self.data:5d}, .bss {self.bss:5d},"
            f" stack {self.stack_reserved:5d})  stack bound {self.stack_bound:5d} B"
            f" (main {self.stack_main_path}, isr {self.stack_isr_path});"
            f" {'gear_app_t' if self.image == 'app' else 'gear_ctrl_t'} {self.core_state_bytes} B,"
            f" gear_ctrl_step stack {self.core_step_stack} B"
        )


def size_report(img: Image) -> SizeReport:
    sizes = section_sizes(img.elf)
    syms = linked_symbols(img.elf)
    graph = CallGraph.load(img.objects, set(syms))
    main_path = graph.depth("gear_reset_handler")
    fpu = img.cpu == "cortex-m4"
    frame = (26 if fpu else 8) * 4
    isr_paths = [graph.depth(r) + frame for r in ISR_ROOTS if any(t.endswith(r) for t in graph.frame)]
    # Preemption levels in the application: SysTick (lowest), CAN (0x40), faults (above all).
    isr_total = sum(sorted(isr_paths, reverse=True)[:3])
    # The port compiles ../../core/*.c, which CMake puts under CMakeFiles/<image>.dir/__/__/core/.
    core_objs = [o for o in img.objects.rglob("*.obj") if "/__/__/core/" in str(o)]
    core_static = 0
    for o in core_objs:
        for sec, size in section_sizes(o).items():
            if sec.startswith(".data") or sec.startswith(".bss"):
                core_static += size
    # The caller-owned state: the application's `app` (gear_app_t, which embeds the core's
    # gear_ctrl_t) or the self-test's `ctrl` (gear_ctrl_t); the core itself has no static data
    # (core_static_bytes counts .data/.bss of the core's objects).
    core_state = syms.get("ctrl", 0) or syms.get("app", 0)
    return SizeReport(
        name=img.name,
        board=img.board,
        cpu=img.cpu,
        numeric=img.numeric,
        image=img.image,
        flash=sum(sizes.get(s, 0) for s in FLASH_SECTIONS),
        ram=sum(sizes.get(s, 0) for s in RAM_SECTIONS),
        data=sizes.get(".data", 0),
        bss=sizes.get(".bss", 0),
        stack_reserved=sizes.get(".stack", 0),
        stack_bound=main_path + isr_total,
        stack_main_path=main_path,
        stack_isr_path=isr_total,
        dynamic_frames=sorted(graph.dynamic),
        core_state_bytes=core_state,
        core_static_bytes=core_static,
        core_step_stack=graph.depth("gear_ctrl_step"),
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--no-build", action="store_true", help="report the images as built, do not (re)build them"
    )
    ap.add_argument("--json", type=Path, help="also write the report as JSON")
    args = ap.parse_args(argv)
    try:
        if not args.no_build:
            for p in ALL_PRESETS:
                proc = build_preset(p)
                if proc.returncode != 0:
                    print(proc.stdout[-3000:] + proc.stderr[-3000:], file=sys.stderr)
                    print(f"arm_size: building preset {p} failed", file=sys.stderr)
                    return 1
        images = find_images()
        if not images:
            print("arm_size: no Cortex-M images built (run without --no-build)", file=sys.stderr)
            return 1
        reports = [size_report(i) for i in images]
    except (ToolMissing, ValueError) as exc:
        print(f"arm_size: {exc}", file=sys.stderr)
        return 2
    for r in reports:
        print(r.line())
    if args.json:
        args.json.write_text(json.dumps([asdict(r) for r in reports], indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
