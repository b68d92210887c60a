"""Benchmark: instructions per controller step on Cortex-M4 (float and fixed) and Cortex-M0
(fixed), measured by the QEMU self-test images under ``qemu-system-arm -icount shift=0``, with
the share of the 10 ms budget at the chip clock. Prints a table and writes JSON to
``--out DIR/bench_arm.json``.

Clocks: STM32F405 at 168 MHz (the application image's chip) for the M4 figures, STM32F072 at
48 MHz (the m0-fixed application image's chip) for the M0 figures. The budget share assumes one
instruction per cycle, which QEMU does not model: on the real parts, flash wait states (hidden
by the STM32F4 ART accelerator for straight code), multi-cycle loads and the FPU's/multiplier's
latencies make cycles >= instructions, so read the share as a lower bound within a small
factor, not as a cycle count.

    python tests/bench/bench_arm.py [--no-build] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import arm_size  # noqa: E402

QEMU_MACHINE = {"mps2-an386": "mps2-an386", "microbit": "microbit"}
CHIP = {"cortex-m4": ("STM32F405", 168_000_000), "cortex-m0": ("STM32F072", 48_000_000)}
# A slower M0 for comparison: the nRF51822 the QEMU microbit models runs at 16 MHz.
CHIP_ALT = {"cortex-m0": ("nRF51822", 16_000_000)}
PERIOD_S = 0.01
# Issue 10's targets (instructions per step; constrained: worst step): (cpu, numeric) -> case -> target
# gpc_qp_cap: the constrained GPC's step whose QP its cap stops (the worst case the cap allows);
# gpc_constrained: the worst step of the closed-loop vector.
TARGETS = {
    ("cortex-m4", "float"): {
        "gpc_unconstrained": 40,
        "smc": 40,
        "gpc_constrained": 2000,
        "gpc_qp_cap": 2000,
        "off": 0,
    },
    ("cortex-m4", "fixed"): {
        "gpc_unconstrained": 40,
        "smc": 60,
        "gpc_constrained": 3400,
        "gpc_qp_cap": 3400,
        "off": 0,
    },
    ("cortex-m0", "fixed"): {
        "gpc_unconstrained": 160,
        "smc": 240,
        "gpc_constrained": 8000,
        "gpc_qp_cap": 8000,
        "off": 0,
    },
}
WORST_CASES = ("gpc_constrained", "gpc_qp_cap")  # targets on the worst step, the others on the mean
_KV = re.compile(r"(\w+)=(\S+)")


@dataclass
class SelfTest:
    preset: str
    board: str
    cpu: str
    numeric: str
    returncode: int
    output: str
    calib: dict[str, int] = field(default_factory=dict)
    results: dict[str, dict[str, int]] = field(default_factory=dict)
    stack_used: int = 0
    stack_size: int = 0
    sizeof_ctrl: int = 0
    tick: dict[str, int] = field(default_factory=dict)
    app: dict[str, int] = field(default_factory=dict)
    dcmp: dict[str, int] = field(default_factory=dict)
    smc_layer: dict[str, int] = field(default_factory=dict)


def _kv(line: str) -> dict[str, str]:
    return dict(_KV.findall(line))


def run_selftest(img: arm_size.Image, timeout_s: float = 60.0) -> SelfTest:
    qemu = arm_size.require_tool("qemu-system-arm")
    cmd = [
        qemu,
        "-M",
        QEMU_MACHINE[img.board],
        "-nographic",
        "-monitor",
        "none",
        "-serial",
        "none",
        "-icount",
        "shift=0",
        "-semihosting-config",
        "enable=on,target=native",
        "-kernel",
        str(img.elf),
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    st = SelfTest(img.preset, img.board, img.cpu, img.numeric, proc.returncode, proc.stdout + proc.stderr)
    # QEMU's semihosting console (target=native) writes to its stderr.
    for line in (proc.stdout + "\n" + proc.stderr).splitlines():
        kv = _kv(line)
        if line.startswith("GEAR-SELFTEST"):
            st.sizeof_ctrl = int(kv.get("sizeof_ctrl", 0))
        elif line.startswith("CALIB"):
            st.calib = {k: int(v) for k, v in kv.items()}
        elif line.startswith("RESULT"):
            case = kv.pop("case")
            kv.pop("numeric", None)
            st.results[case] = {k: int(v) for k, v in kv.items()}
        elif line.startswith("APP"):
            st.app = {k: int(v) for k, v in kv.items()}
        elif line.startswith("TICK"):
            st.tick = {k: int(v) for k, v in kv.items()}
        elif line.startswith("DCMP"):
            st.dcmp = {k: int(v) for k, v in kv.items()}
        elif line.startswith("SMCLAYER"):
            st.smc_layer = {k: int(v) for k, v in kv.items()}
        elif line.startswith("STACK"):
            st.stack_used, st.stack_size = int(kv["used"]), int(kv["size"])
    return st


def summarise(st: SelfTest) -> list[dict[str, object]]:
    chip, hz = CHIP[st.cpu]
    rows = []
    for case, r in st.results.items():
        mean, worst = r["insn_mean_x100"] / 100, r["insn_max_x100"] / 100
        target = TARGETS[(st.cpu, st.numeric)][case]
        # the unconstrained laws' targets are means, the constrained one a worst case
        judged = worst if case in WORST_CASES else mean
        rows.append(
            {
                "preset": st.preset,
                "cpu": st.cpu,
                "numeric": st.numeric,
                "controller": case,
                "insn_per_step_mean": mean,
                "insn_per_step_max": worst,
                "worst_step": r["insn_max_step"],
                "qp_iterations_max": r["max_iterations"],
                "target_insn": target,
                "meets_target": None if case == "off" else (judged <= target),
                "chip": chip,
                "chip_hz": hz,
                "budget_share_max_percent": 100 * worst / hz / PERIOD_S,
                "budget_share_mean_percent": 100 * mean / hz / PERIOD_S,
                "init_insn": r["init_insn"],
                "interface_only": case == "off",
                "mismatches": r["mismatches"],
            }
        )
        if st.cpu in CHIP_ALT:
            alt, alt_hz = CHIP_ALT[st.cpu]
            rows[-1]["alt_chip"] = alt
            rows[-1]["alt_budget_share_max_percent"] = 100 * worst / alt_hz / PERIOD_S
    if st.app:
        # The whole period of the application (frames in, GPC, frames out); max is coarse.
        mean, worst = st.app["insn_mean_x100"] / 100, float(st.app["insn_max_coarse"])
        rows.append(
            {
                "preset": st.preset,
                "cpu": st.cpu,
                "numeric": st.numeric,
                "controller": "app_period_gpc",
                "insn_per_step_mean": mean,
                "insn_per_step_max": worst,
                "max_is_coarse": True,
                "target_insn": 0,
                "meets_target": None,
                "chip": chip,
                "chip_hz": hz,
                "budget_share_max_percent": 100 * worst / hz / PERIOD_S,
                "budget_share_mean_percent": 100 * mean / hz / PERIOD_S,
                "interface_only": False,
            }
        )
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Cortex-M instructions per step under QEMU -icount")
    ap.add_argument("--out", type=Path, default=Path("out/bench"))
    ap.add_argument("--no-build", action="store_true", help="run the images as built, do not (re)build them")
    args = ap.parse_args(argv)
    try:
        if not args.no_build:
            for p in arm_size.QEMU_PRESETS:
                proc = arm_size.build_preset(p)
                if proc.returncode != 0:
                    print(proc.stdout[-3000:] + proc.stderr[-3000:], file=sys.stderr)
                    return 1
        images = arm_size.find_images(arm_size.QEMU_PRESETS)
        if len(images) != len(arm_size.QEMU_PRESETS):
            print("bench_arm: QEMU self-test images missing (run without --no-build)", file=sys.stderr)
            return 1
        runs = [run_selftest(i) for i in images]
    except arm_size.ToolMissing as exc:
        print(f"bench_arm: {exc}", file=sys.stderr)
        return 2
    rows = [row for st in runs for row in summarise(st)]
    head = ("image", "controller", "mean", "max", "target", "chip", "10ms %")
    print("{:16s} {:18s} {:>9s} {:>9s} {:>7s} {:10s} {:>7s}".format(*head))
    for r in rows:
        print(
            f"{r['preset']:16s} {r['controller']:18s}"
            f" {r['insn_per_step_mean']:9.1f} {r['insn_per_step_max']:9.1f}"
            f" {r['target_insn']:7d} {r['chip']:10s} {r['budget_share_max_percent']:7.3f}"
        )
    fails = [st.preset for st in runs if st.returncode != 0]
    args.out.mkdir(parents=True, exist_ok=True)
    out = {
        "method": "qemu-system-arm -icount shift=0; SysTick windows of 100 repetitions"
        " minus the same window around an empty function",
        "assumed_cycles_per_instruction": 1,
        "rows": rows,
        "selftests": [
            {
                "preset": st.preset,
                "returncode": st.returncode,
                "calib": st.calib,
                "stack_used": st.stack_used,
                "stack_size": st.stack_size,
                "sizeof_gear_ctrl_t": st.sizeof_ctrl,
            }
            for st in runs
        ],
    }
    try:
        out["images"] = [asdict(arm_size.size_report(i)) for i in arm_size.find_images()]
    except (arm_size.ToolMissing, ValueError) as exc:
        out["images_error"] = str(exc)
    (args.out / "bench_arm.json").write_text(json.dumps(out, indent=2))
    print(f"wrote {args.out / 'bench_arm.json'}")
    if fails:
        print(f"bench_arm: self-test failed for {fails}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
