"""Benchmark: the processor-in-the-loop target (``gear-sil run --target pil-m4``): the paper's
scenario (1,500 tau, the GPC engaged at 500) end to end through the command line (QEMU mps2-an386
under -icount shift=0, lock-step over SLCAN; the trace, metrics, figures and report), its wall time,
and the instructions per application period the image measured (sil/bus/pil.py: the whole period
with the SLCAN transport, the application's part as on the chip with its CAN peripheral, and the
step alone), with their share of 10 ms at the chip clock (STM32F405 168 MHz for the M4, STM32F072
48 MHz for the M0; one instruction per cycle, a lower bound: see bench_arm.py). The M0 (microbit)
runs fixed point only. Prints a line per run and writes ``--out DIR/bench_pil.json``.

    python tests/bench/bench_pil.py [--out DIR] [--target pil-m4 pil-m0] [--numeric fixed float]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
CHIP_HZ = {"pil-m4": ("STM32F405", 168_000_000), "pil-m0": ("STM32F072", 48_000_000)}
PERIOD_S = 0.01
TARGET_WALL_S = {"pil-m4": 300.0, "pil-m0": 300.0}  # the issue states the M4's
TARGET_INSN = {"pil-m4": 5000, "pil-m0": 20000}


def run_one(target: str, numeric: str, duration: float, engage: float, out: Path) -> dict[str, Any]:
    d = out / f"run-{target}-{numeric}"
    cmd = [
        sys.executable,
        "-m",
        "sil",
        "run",
        "--target",
        target,
        "--numeric",
        numeric,
        "--duration",
        str(duration),
        "--engage",
        str(engage),
        "--no-progress",
        "--out",
        str(d),
    ]
    t0 = time.monotonic()
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    wall = time.monotonic() - t0
    if res.returncode != 0:
        raise SystemExit(f"bench_pil: {' '.join(cmd)} failed ({res.returncode}):\n{res.stderr[-3000:]}")
    run = json.loads((d / "run.json").read_text())
    fw = json.loads((d / "firmware_stats.json").read_text())
    metrics = json.loads((d / "metrics.json").read_text())
    chip, hz = CHIP_HZ[target]
    budget = hz * PERIOD_S
    keys = (
        "insn_app_mean",
        "insn_app_max",
        "insn_per_period_mean",
        "insn_per_period_max",
        "insn_per_step_max",
        "insn_resolution",
        "periods_measured",
        "periods_excluded",
        "malformed",
        "deadline_misses",
        "stack_used",
    )
    return {
        "target": target,
        "numeric": numeric,
        "duration_tau": duration,
        "samples": run["samples"],
        "wall_s": wall,
        "loop_s": run["loop_s"],
        "ms_per_sample": run["loop_s"] / run["samples"] * 1e3,
        "load_average": os.getloadavg(),
        "lyapunov_before": metrics["lyapunov"].get("before"),
        "lyapunov_after": metrics["lyapunov"].get("after"),
        "replay_first_mismatch": metrics["lyapunov"].get("replay_check", {}).get("first_u_mismatch_sample"),
        "chip": chip,
        "chip_hz": hz,
        "share_app_max_pct": 100.0 * fw["insn_app_max"] / budget,
        "share_period_max_pct": 100.0 * fw["insn_per_period_max"] / budget,
        **{k: fw[k] for k in keys},
        "target_wall_s": TARGET_WALL_S[target],
        "target_insn": TARGET_INSN[target],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "bench")
    ap.add_argument("--target", nargs="+", default=["pil-m4", "pil-m0"], choices=sorted(CHIP_HZ))
    ap.add_argument("--numeric", nargs="+", default=["fixed", "float"], choices=["fixed", "float"])
    ap.add_argument("--duration", type=float, default=1500.0, help="tau (the paper: 1500, engaged at 500)")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    engage = args.duration / 3.0
    rows = []
    runs = [(t, n) for t in args.target for n in args.numeric if not (t == "pil-m0" and n == "float")]
    for target, numeric in runs:
        r = run_one(target, numeric, args.duration, engage, args.out)
        rows.append(r)
        print(
            f"{r['target']} {numeric}: {r['samples']} samples in {r['wall_s']:.1f} s wall "
            f"({r['ms_per_sample']:.2f} ms/sample in the loop, load {r['load_average'][0]:.1f}; "
            f"target {r['target_wall_s']:.0f} s): instructions per period, application "
            f"{r['insn_app_mean']:.0f} mean / {r['insn_app_max']:.0f} max "
            f"({r['share_app_max_pct']:.2f} % of 10 ms at {r['chip_hz'] / 1e6:.0f} MHz; target "
            f"{r['target_insn']}), whole period with SLCAN {r['insn_per_period_mean']:.0f} / "
            f"{r['insn_per_period_max']:.0f}, step {r['insn_per_step_max']:.0f} max "
            f"(resolution {r['insn_resolution']:.0f} per count; {r['periods_measured']} periods, "
            f"{r['periods_excluded']} left out); Lyapunov {r['lyapunov_before']:+.3f} -> "
            f"{r['lyapunov_after']:+.3f}",
            flush=True,
        )
    (args.out / "bench_pil.json").write_text(json.dumps({"runs": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()
