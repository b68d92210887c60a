"""Benchmark of the constrained GPC's QP solver against DAQP's C solver, on the same QP set, in
one process (tests/bench/bench_qp_harness.c): ns per QP (mean, p99, max), instructions per QP
(valgrind callgrind, each solver alone) and the first move's error against quadprog (the
project's over its uncapped solves; the capped ones, feasible but stopped at the default cap of
working-set changes, are counted and their largest deviation reported apart).

QP sets (built by the float core, as its steps build them: U*, u_prev, bounds; H from the design):
  closed_loop: the paper's closed loop (f_e = 30, engaged at tau = 500, to tau = 1500) with
    u_max = 0.05, du_max = 0.002, every active step, solved in order with warm starts (both
    solvers keep their working set from the previous QP, as in the loop);
  random: 20,000 random states (tests/test_core_qp_oracle.py's generator) at the same limits,
    each solved cold.
DAQP is built from its PyPI sdist (pip download daqp --no-binary :all:) into a temporary
directory at run time; nothing of it is kept. Both solvers are compiled with the same flags
(-O2 -mavx2 -mfma: the host's FMA unit for GEAR_FMA; DAQP in double). The project's solver runs
in the float build (the FPU images' numeric type) and in the double build. DAQP gets the
problem in its best form (the merged first move and the du rows as simple bounds, ms = nu) and
its own per-problem work (f = -H U*, daqp_update_ldp) is part of its time: the project's solver
takes U* directly.

Usage: python tests/bench/bench_qp.py --out DIR [--repeats R]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from test_core_qp_oracle import a_matrix, closed_loop_qps, constrained, oracle_quadprog, random_ustar  # noqa: E402

from sil.core import Core  # noqa: E402

U_MAX, DU_MAX = 0.05, 0.002
CFLAGS = ["-O2", "-mavx2", "-mfma", "-std=c11", "-DNDEBUG"]  # valgrind 3.19 knows AVX2/FMA, not AVX-512


def fetch_daqp(tmp: Path) -> Path:
    """DAQP's C sources from its PyPI sdist; raises with a clear message when it cannot."""
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "download",
            "daqp",
            "--no-binary",
            ":all:",
            "--no-deps",
            "-d",
            str(tmp),
            "-q",
        ],
        capture_output=True,
        text=True,
    )
    sdists = list(tmp.glob("daqp-*.tar.gz"))
    if proc.returncode != 0 or not sdists:
        raise RuntimeError(f"cannot fetch DAQP's sdist from PyPI (pip download daqp): {proc.stderr[-500:]}")
    with tarfile.open(sdists[0]) as tf:
        tf.extractall(tmp, filter="data")
    csrc = next(tmp.glob("daqp-*/csrc"))
    return csrc


def build(tmp: Path, csrc: Path, variant: str) -> Path:
    exe = tmp / f"bench_qp_{variant}"
    core = ROOT / "firmware" / "core"
    defs = ["-DGEAR_FIXED_POINT=0"] + (["-DGEAR_REAL_DOUBLE=1"] if variant == "double" else [])
    srcs = [str(p) for p in sorted((csrc / "src").glob("*.c"))] + [
        str(core / n) for n in ("gear_gpc.c", "gear_smc.c", "gear_ctrl.c")
    ]
    cmd = [
        "cc",
        *CFLAGS,
        *defs,
        f"-I{csrc / 'include'}",
        f"-I{core}",
        str(ROOT / "tests/bench/bench_qp_harness.c"),
        *srcs,
        "-lm",
        "-o",
        str(exe),
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"building the harness failed:\n{proc.stderr[-3000:]}")
    return exe


def write_set(
    path: Path, h: np.ndarray, ustar: np.ndarray, u_prev: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> None:
    n, nu = ustar.shape
    with path.open("wb") as f:
        np.array([nu, n], dtype="<i4").tofile(f)
        np.array([U_MAX, DU_MAX], dtype="<f8").tofile(f)
        h.astype("<f8").tofile(f)
        np.column_stack([ustar, u_prev, lo, hi]).astype("<f8").tofile(f)


def callgrind_ir(exe: Path, args: list[str], fn: str) -> int:
    with tempfile.TemporaryDirectory() as t:
        out = Path(t) / "cg.out"
        subprocess.run(
            [
                "valgrind",
                "--tool=callgrind",
                f"--toggle-collect={fn}",
                f"--callgrind-out-file={out}",
                str(exe),
                *args,
            ],
            capture_output=True,
            text=True,
            check=True,
        )
        m = re.search(r"^totals:\s+(\d+)", out.read_text(), re.M) or re.search(
            r"^summary:\s+(\d+)", out.read_text(), re.M
        )
        return int(m.group(1)) if m else -1


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--repeats", type=int, default=5, help="timing repeats per QP (the minimum is kept)")
    args = ap.parse_args()
    if shutil.which("valgrind") is None:
        print("error: valgrind (callgrind) is not installed", file=sys.stderr)
        return 2
    build_dir = Path(os.environ.get("GEAR_BUILD", ROOT / "build"))
    core = Core("float", build_dir)
    ctl, rows = closed_loop_qps(core, U_MAX, DU_MAX)
    h = ctl.core.design(ctl.cfg.gpc).h
    sets = {
        "closed_loop": (
            np.array([q.ustar for q, *_ in rows]),
            np.array([q.u_prev for q, *_ in rows]),
            np.array([q.lo for q, *_ in rows]),
            np.array([q.hi for q, *_ in rows]),
            "warm",
        )
    }
    rng = np.random.default_rng(7)
    ctl2 = constrained(core, U_MAX, DU_MAX)
    us = random_ustar(core, ctl2, rng, 20_000, DU_MAX)
    up = rng.uniform(-(U_MAX + DU_MAX), U_MAX + DU_MAX, us.shape[0])
    res = ctl2.qp_solve_batch(us, up, warm=False)
    act = (res.flags & 0x08) > 0
    sets["random"] = (
        res.ustar[act],
        -(res.lo[act, h.shape[0]] + res.hi[act, h.shape[0]]) / 2,
        res.lo[act],
        res.hi[act],
        "cold",
    )
    results = []
    with tempfile.TemporaryDirectory() as t:
        tmp = Path(t)
        try:
            csrc = fetch_daqp(tmp)
        except RuntimeError as exc:
            print(f"bench_qp: {exc}", file=sys.stderr)
            return 2
        exes = {v: build(tmp, csrc, v) for v in ("float", "double")}
        a = a_matrix(h.shape[0])
        for name, (ustar, u_prev, lo, hi, mode) in sets.items():
            setf = tmp / f"{name}.bin"
            write_set(setf, h, ustar, u_prev, lo, hi)
            ref = np.array([oracle_quadprog(h, ustar[k], a, lo[k], hi[k]) for k in range(ustar.shape[0])])
            for variant, exe in exes.items():
                outf = tmp / f"{name}_{variant}.out"
                subprocess.run(
                    [str(exe), str(setf), str(outf), mode, str(args.repeats)],
                    check=True,
                    capture_output=True,
                    text=True,
                )
                o = np.fromfile(outf, dtype="<f8").reshape(-1, 6)
                capped = o[:, 4] > 0
                iterating = o[:, 5] > 0  # the project's solve needed a working-set change
                n = o.shape[0]
                ir = {
                    fn: callgrind_ir(exe, [str(setf), str(tmp / "cg.out"), mode, "1"], fn) / n
                    for fn in ("solve_ours", "solve_daqp")
                }
                for solver, col, fn in (("project", 0, "solve_ours"), ("daqp", 1, "solve_daqp")):
                    ns = o[:, 2 + col]
                    err = np.abs(o[:, col] - ref) / 1e-5
                    cap = capped if col == 0 else np.zeros_like(capped)
                    row = {
                        "set": name,
                        "mode": mode,
                        "build": variant,
                        "solver": solver if solver == "daqp" else f"project-{variant}",
                        "qps": int(n),
                        "ns_mean": float(ns.mean()),
                        "ns_p99": float(np.percentile(ns, 99)),
                        "ns_max": float(ns.max()),
                        "iterating_qps": int(iterating.sum()),
                        "ns_mean_iterating": float(ns[iterating].mean()) if iterating.any() else 0.0,
                        "instructions_per_qp": float(ir[fn]),
                        "max_err_vs_quadprog_lsb": float(err[~cap].max()),
                        "capped": int(cap.sum()),
                        "max_err_capped_lsb": float(err[cap].max()) if cap.any() else 0.0,
                    }
                    results.append(row)
    print(
        f"{'set':12} {'solver':15} {'QPs':>6} {'ns mean':>8} {'p99':>8} {'max':>8} "
        f"{'Ir/QP':>8} {'err LSB':>8} {'capped':>6} {'its err':>8}"
    )
    for r in results:
        print(
            f"{r['set']:12} {r['solver']:15} {r['qps']:6d} {r['ns_mean']:8.0f} {r['ns_p99']:8.0f} "
            f"{r['ns_max']:8.0f} "
            f"{r['instructions_per_qp']:8.0f} {r['max_err_vs_quadprog_lsb']:8.4f} {r['capped']:6d} "
            f"{r['max_err_capped_lsb']:8.1f}"
        )
    ratios = {}
    for r in results:
        if r["solver"].startswith("project"):
            d = next(
                x
                for x in results
                if x["set"] == r["set"] and x["build"] == r["build"] and x["solver"] == "daqp"
            )
            ratios[f"{r['set']}/{r['build']}"] = {
                "time_ratio_mean": r["ns_mean"] / d["ns_mean"],
                "instruction_ratio": r["instructions_per_qp"] / d["instructions_per_qp"],
                "iterating_qps": r["iterating_qps"],
                "time_ratio_iterating": r["ns_mean_iterating"] / d["ns_mean_iterating"]
                if d["ns_mean_iterating"] > 0
                else 0.0,
            }
    for k, v in ratios.items():
        print(
            f"{k}: project / DAQP time {v['time_ratio_mean']:.2f}, instructions {v['instruction_ratio']:.2f} "
            f"(target: time <= 0.5); on the {v['iterating_qps']} QPs the project's solver needed a "
            f"working-set change for: time {v['time_ratio_iterating']:.2f}"
        )
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench_qp.json").write_text(
        json.dumps({"results": results, "ratios": ratios}, indent=2) + "\n"
    )
    print(f"wrote {args.out / 'bench_qp.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
