"""Long fuzz run: libFuzzer on the CAN decoders and the supervision (firmware/can/fuzz) under ASan and
UBSan, to a number of inputs (default 10^7), with the corpus kept between runs.

The target and its build are the CI run's (tests/can_fuzz_build.py; tests/test_can_fuzz.py keeps a
15 s run in the suite). The corpus lives in out/fuzz/corpus (not committed) and grows from run to
run; findings (crash-, leak-, timeout-, oom- files) go to out/fuzz/artifacts.

    python tests/bench/bench_fuzz.py --out DIR [--runs N] [--jobs J] [--seed S] [--corpus DIR] [--build DIR]

Prints the figures and writes DIR/bench_fuzz.json: inputs executed, inputs per second, coverage
(libFuzzer's cov: edges and ft: features), corpus size before and after, peak RSS, the slowest
input, and the findings (0 is the target). Exit status 1 when anything was found.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests"))

import can_fuzz_build as fz  # noqa: E402

DONE = re.compile(r"#(\d+)\s+DONE\s+cov: (\d+) ft: (\d+) corp: (\d+)/(\S+)")
STAT = re.compile(r"^stat::(\w+):\s+(\d+)", re.MULTILINE)


def corpus_size(corpus: Path) -> dict[str, int]:
    files = [p for p in corpus.iterdir() if p.is_file()]
    return {"files": len(files), "bytes": sum(p.stat().st_size for p in files)}


def clang_version() -> str:
    out = subprocess.run(["clang", "--version"], capture_output=True, text=True).stdout
    return out.splitlines()[0] if out else "unknown"


def run(args: argparse.Namespace) -> int:
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    fuzz = Path(args.corpus).resolve().parent
    corpus = Path(args.corpus).resolve()
    artifacts = fuzz / "artifacts"
    binary = fuzz / "bin"
    for d in (corpus, artifacts, binary):
        d.mkdir(parents=True, exist_ok=True)
    try:
        exe = fz.build(binary, Path(args.build).resolve())
    except fz.FuzzBuildError as exc:
        print(f"bench_fuzz: {exc}", file=sys.stderr)
        return 2
    if not any(corpus.iterdir()):
        fz.seed(corpus)
    before = corpus_size(corpus)
    per_job = -(-args.runs // args.jobs)
    logs = [fuzz / f"fuzz-{k}.log" for k in range(args.jobs)]
    t0 = time.monotonic()
    procs = []
    for k in range(args.jobs):
        cmd = [
            str(exe),
            f"-runs={per_job}",
            f"-seed={args.seed + k}",
            f"-max_len={fz.MAX_LEN}",
            "-print_final_stats=1",
            "-print_pcs=0",
            f"-artifact_prefix={artifacts}/",
            str(corpus),
        ]
        print(
            f"[bench_fuzz] job {k + 1}/{args.jobs}: {per_job} inputs ({' '.join(cmd[1:])})", file=sys.stderr
        )
        procs.append(subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                      stderr=logs[k].open("w"), cwd=fuzz))  # fmt: skip
    rcs = [p.wait() for p in procs]
    wall = time.monotonic() - t0
    jobs = []
    found: list[str] = []
    for k, log in enumerate(logs):
        text = log.read_text()
        stats = {m.group(1): int(m.group(2)) for m in STAT.finditer(text)}
        done = DONE.findall(text)
        job = {"exit_status": rcs[k], "log": str(log), **stats}
        if done:
            n, cov, ft, corp, corp_size = done[-1]
            job |= {"done_at": int(n), "cov": int(cov), "ft": int(ft), "corpus_units": int(corp)}
        jobs.append(job)
        found += fz.findings(text, artifacts)
        if rcs[k] != 0 and not found:
            found.append(f"job {k} exited {rcs[k]} (see {log})")
    after = corpus_size(corpus)
    executed = sum(j.get("number_of_executed_units", 0) for j in jobs)
    res = {
        "benchmark": "bench_fuzz",
        "target": "firmware/can/fuzz/fuzz_gear_can.c (decoders, E2E, gear_app supervision and status)",
        "sanitizers": fz.SANITIZERS,
        "compiler": clang_version(),
        "host": platform.node(),
        "cpus": os.cpu_count(),
        "jobs": args.jobs,
        "runs_requested": args.runs,
        "inputs_executed": executed,
        "wall_s": round(wall, 1),
        "inputs_per_s": round(executed / wall) if wall > 0 else 0,
        "cov_edges": max((j.get("cov", 0) for j in jobs), default=0),
        "features": max((j.get("ft", 0) for j in jobs), default=0),
        "corpus_before": before,
        "corpus_after": after,
        "corpus": str(corpus),
        "peak_rss_mb": max((j.get("peak_rss_mb", 0) for j in jobs), default=0),
        "slowest_unit_s": max((j.get("slowest_unit_time_sec", 0) for j in jobs), default=0),
        "new_units_added": sum(j.get("new_units_added", 0) for j in jobs),
        "findings": sorted(set(found)),
        "per_job": jobs,
    }
    (out / "bench_fuzz.json").write_text(json.dumps(res, indent=1) + "\n")
    print(
        f"bench_fuzz: {executed:,} inputs in {wall:.0f} s ({res['inputs_per_s']:,}/s, {args.jobs} job(s)), "
        f"{fz.SANITIZERS}; cov {res['cov_edges']} edges, {res['features']} features; corpus "
        f"{before['files']} -> {after['files']} files ({after['bytes'] / 1024:.0f} KiB), peak RSS "
        f"{res['peak_rss_mb']} MB; findings: {len(res['findings'])} {res['findings'] or ''}"
    )
    print(f"  JSON: {out / 'bench_fuzz.json'}; corpus kept in {corpus}")
    return 1 if res["findings"] or executed < args.runs else 0


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    parser.add_argument("--out", default=str(ROOT / "out" / "bench"), help="folder of bench_fuzz.json")
    parser.add_argument("--runs", type=int, default=10_000_000, help="inputs in all (split over the jobs)")
    parser.add_argument("--jobs", type=int, default=1, help="fuzzer processes sharing the corpus")
    parser.add_argument("--seed", type=int, default=1, help="libFuzzer seed of job 0 (job k: seed + k)")
    parser.add_argument("--corpus", default=str(ROOT / "out" / "fuzz" / "corpus"), help="kept between runs")
    parser.add_argument(
        "--build", default=os.environ.get("GEAR_BUILD", str(ROOT / "build")), help="host build"
    )
    args = parser.parse_args()
    if args.runs < 1 or not 1 <= args.jobs <= 64:
        parser.error(f"--runs must be >= 1 and --jobs in [1, 64] (got {args.runs}, {args.jobs})")
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
