"""Benchmark of the control core's step: ns per step and instructions (valgrind callgrind).

Runs firmware/core/bench/bench_core_{float,fixed} (built by the host CMake build) for the cases
gpc (unconstrained GPC), gpc_qp_worst (constrained GPC, the QP exhausting its sweep budget from a
cold start on every counted step) and smc. Prints a table and writes DIR/bench_core.json.

Instructions: callgrind with --toggle-collect=gear_ctrl_step counts only inside the interface
step (input checks, dispatch, controller); Ir / N is the count per step, repeatable to the
instruction. The controllers are inlined into gear_ctrl_step, so that is the figure; for the
constrained GPC the QP part (gear_gpc_step_qp_, inclusive) is also given.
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
CASES = ("gpc", "gpc_qp_worst", "smc")
TARGETS = {"gpc": 60, "gpc_qp_worst": 3000, "smc": 60}
# The controllers' step paths are inlined into gear_ctrl_step (firmware/core/gear_step_inl.h);
# only the constrained rest of a GPC step is a function of its own.
FUNCS = {"gpc_qp_worst": "gear_gpc_step_qp_"}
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
                (run_json(exe, case, N_TIME // (50 if case == "gpc_qp_worst" else 1)) for _ in range(5)),
                key=lambda r: r["ns_per_step_incl_loop"],
            )
            ir_ctrl = callgrind(exe, case, N_CG, "gear_ctrl_step")
            ir_fn = callgrind(exe, case, N_CG, FUNCS[case]) if case in FUNCS else None
            row = {
                "variant": variant,
                "case": case,
                "ns_per_step": round(best["ns_per_step_incl_loop"], 2),
                "instructions_per_step_gear_ctrl_step": round(ir_ctrl, 1),
                "instructions_per_step_qp_part": None if ir_fn is None else round(ir_fn, 1),
                "target_instructions": TARGETS[case],
                "qp_sweeps": best["max_iterations"],
                "qp_iter_max": best["qp_iter_max"],
            }
            results.append(row)
            sizes[variant] = {
                k: best[k] for k in ("sizeof_gear_ctrl_t", "sizeof_gear_gpc_t", "sizeof_gear_smc_t")
            }
        # cost per QP sweep: the worst case at budgets 1 and 12, differenced
        one = callgrind(exe, "gpc_qp_worst", N_CG // 10, "gear_ctrl_step", ("1",))
        twelve = callgrind(exe, "gpc_qp_worst", N_CG // 10, "gear_ctrl_step", ("12",))
        per_sweep = (twelve - one) / 11
        budget = int((3000 - (one - per_sweep)) // per_sweep)
        results.append(
            {
                "variant": variant,
                "case": "qp_sweep_cost",
                "instructions_per_sweep": round(per_sweep, 1),
                "instructions_fixed_part": round(one - per_sweep, 1),
                "largest_budget_within_3000": budget,
            }
        )
    print(f"{'variant':7} {'case':13} {'ns/step':>8} {'Ir ctrl_step':>13} {'Ir QP part':>11} {'target':>7}")
    for r in results:
        if r["case"] == "qp_sweep_cost":
            print(
                f"{r['variant']:7} QP: {r['instructions_per_sweep']:.0f} instructions per sweep + "
                f"{r['instructions_fixed_part']:.0f} fixed; largest budget within 3000: "
                f"{r['largest_budget_within_3000']}"
            )
            continue
        qp = r["instructions_per_step_qp_part"]
        print(
            f"{r['variant']:7} {r['case']:13} {r['ns_per_step']:8.1f} "
            f"{r['instructions_per_step_gear_ctrl_step']:13.1f} "
            f"{'-' if qp is None else f'{qp:.1f}':>11} {r['target_instructions']:7d}"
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
