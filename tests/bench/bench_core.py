"""Benchmark of the control core's step: ns per step and instructions (valgrind callgrind).

Runs firmware/core/bench/bench_core_{float,fixed} (built by the host CMake build) for the cases
gpc (unconstrained GPC), smc, gpc_qp_loop (the constrained GPC with tight limits, u_max = 0.05,
du_max = 0.002, warm-started from step to step: the typical step) and gpc_qp_cap (the same
controller in a state whose QP needs more working-set changes than the default cap, restored
before every counted step: each counted step is a capped one, the worst case the cap allows).
Prints a table and writes DIR/bench_core.json.

Instructions: callgrind with --toggle-collect=gear_ctrl_step counts only inside the interface
step; Ir / N is the count per step, repeatable to the instruction. These are x86-64
instructions of the host build (the float build calls libm's fmaf for GEAR_FMA there): the
Cortex-M figures are tests/bench/bench_arm.py's. The cost of one working-set change is the
capped step at two caps, differenced.
ns: CLOCK_MONOTONIC over N steps, best of 5 runs (machine dependent).

Usage: python tests/bench/bench_core.py --out DIR [--build BUILD]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CASES = ("gpc", "smc", "gpc_qp_loop", "gpc_qp_cap")
# The QP part of a constrained step: gear_gpc_step_qp_ (inclusive), the rest is the law's first
# row and the interface.
FUNCS = {"gpc_qp_loop": "gear_gpc_step_qp_", "gpc_qp_cap": "gear_gpc_step_qp_"}
SLOW = {"gpc_qp_loop": 20, "gpc_qp_cap": 200}  # fewer timed steps for the expensive cases
N_TIME = 2_000_000
N_CG = 10_000


def run_json(exe: Path, case: str, n: int) -> dict:
    out = subprocess.run([str(exe), case, str(n)], capture_output=True, text=True, check=True).stdout
    return json.loads(out)


def callgrind(exe: Path, case: str, n: int, fn: str, extra: tuple[str, ...] = ()) -> float:
    """Instructions per step inside ``fn`` (and its callees): callgrind counts only while fn runs."""
    with tempfile.TemporaryDirectory() as tmp:
        cg = Path(tmp) / "cg.out"
        subprocess.run(
            [
                "valgrind",
                "--tool=callgrind",
                f"--toggle-collect={fn}",
                f"--callgrind-out-file={cg}",
                str(exe),
                case,
                str(n),
                *extra,
            ],
            capture_output=True,
            text=True,
            check=True,
        )
        text = cg.read_text()
        m = re.search(r"^totals:\s+(\d+)", text, re.M) or re.search(r"^summary:\s+(\d+)", text, re.M)
        if not m:
            raise RuntimeError("no totals in the callgrind output")
        return int(m.group(1)) / n


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="directory for bench_core.json")
    ap.add_argument("--build", type=Path, default=Path(os.environ.get("GEAR_BUILD", ROOT / "build")))
    args = ap.parse_args()
    bench_dir = args.build / "firmware" / "core" / "bench"
    if shutil.which("valgrind") is None or shutil.which("callgrind_annotate") is None:
        print("error: valgrind (callgrind) is not installed", file=sys.stderr)
        return 2
    results: list[dict] = []
    sizes: dict[str, dict] = {}
    for variant in ("float", "fixed"):
        exe = bench_dir / f"bench_core_{variant}"
        if not exe.exists():
            print(f"error: {exe} not found: build the firmware first (./gear build)", file=sys.stderr)
            return 2
        for case in CASES:
            best = min(
                (run_json(exe, case, N_TIME // SLOW.get(case, 1)) for _ in range(5)),
                key=lambda r: r["ns_per_step_incl_loop"],
            )
            ncg = N_CG // (10 if case == "gpc_qp_cap" else 1)
            ir_ctrl = callgrind(exe, case, ncg, "gear_ctrl_step")
            ir_fn = callgrind(exe, case, ncg, FUNCS[case]) if case in FUNCS else None
            row = {
                "variant": variant,
                "case": case,
                "ns_per_step": round(best["ns_per_step_incl_loop"], 2),
                "instructions_per_step_gear_ctrl_step": round(ir_ctrl, 1),
                "instructions_per_step_qp_part": None if ir_fn is None else round(ir_fn, 1),
                "qp_changes_max": best["max_iterations"],
                "qp_changes_mean": best["mean_iterations"],
                "qp_iter_max": best["qp_iter_max"],
            }
            results.append(row)
            sizes[variant] = {
                k: best[k] for k in ("sizeof_gear_ctrl_t", "sizeof_gear_gpc_t", "sizeof_gear_smc_t")
            }
        # the cost of one working-set change: the capped step at caps 1 and the default, differenced
        cap = next(r["qp_iter_max"] for r in results if r["variant"] == variant and r["case"] == "gpc_qp_cap")
        one = callgrind(exe, "gpc_qp_cap", N_CG // 10, "gear_ctrl_step", ("1",))
        full = callgrind(exe, "gpc_qp_cap", N_CG // 10, "gear_ctrl_step", (str(cap),))
        per_change = (full - one) / (cap - 1)
        results.append(
            {
                "variant": variant,
                "case": "qp_change_cost",
                "cap": cap,
                "instructions_per_change": round(per_change, 1),
                "instructions_fixed_part": round(one - per_change, 1),
            }
        )
    print(f"{'variant':7} {'case':12} {'ns/step':>8} {'Ir ctrl_step':>13} {'Ir QP part':>11} {'changes':>8}")
    for r in results:
        if r["case"] == "qp_change_cost":
            print(
                f"{r['variant']:7} QP: {r['instructions_per_change']:.0f} instructions per "
                f"working-set change + {r['instructions_fixed_part']:.0f} fixed (cap {r['cap']})"
            )
            continue
        qp = r["instructions_per_step_qp_part"]
        print(
            f"{r['variant']:7} {r['case']:12} {r['ns_per_step']:8.1f} "
            f"{r['instructions_per_step_gear_ctrl_step']:13.1f} "
            f"{'-' if qp is None else f'{qp:.1f}':>11} {r['qp_changes_max']:8d}"
        )
    for v, s in sizes.items():
        print(
            f"{v}: sizeof gear_ctrl_t {s['sizeof_gear_ctrl_t']} B (target <= 2048), gear_gpc_t "
            f"{s['sizeof_gear_gpc_t']} B, gear_smc_t {s['sizeof_gear_smc_t']} B"
        )
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "bench_core.json"
    path.write_text(json.dumps({"results": results, "sizes": sizes, "n_callgrind": N_CG}, indent=2) + "\n")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
