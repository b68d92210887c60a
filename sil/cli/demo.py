"""``gear-sil demo``: the paper's scenario for GPC and SMC over vcan, side by side, with the report.

The paper's scenario (f_e = 30, engaged at 500, 1500 tau, lock-step, float) for GPC and SMC over
vcan in one boot, then on the host: the analysis of both runs, the offline comparison of a GPC
designed with d = 0 against the right d under a long actuator delay, the uncontrolled plant over
the same window and the paper's open-loop study, the side-by-side report, and where it is.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from sil.cli.options import Formatter, add_actuator, add_bus, add_integrator, add_scenario, add_tuning
from sil.cli.run import (
    INSIDE_ENV,
    check_firmware,
    in_guest_or_native,
    print_errors,
    run_bus,
    run_config,
    strip_argv,
)
from sil.core import build_dir

DEMO_RUNS = (("gpc", "GPC"), ("smc", "SMC"))


def add_parser(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    d = subparsers.add_parser(
        "demo",
        help="the paper's scenario for GPC and SMC over vcan, with the report",
        formatter_class=Formatter,
    )
    d.add_argument("--out", type=Path, default=Path("out/demo"), help="output directory")
    d.add_argument(
        "--delay-for-d",
        type=float,
        default=0.02,
        help="total delay (arrival offset + actuator delay, tau) of the d = 0 / right-d GPC comparison",
    )
    d.add_argument(
        "--no-map",
        action="store_true",
        help="leave out the small robustness map (gear-sil sweep on a LocalCluster, about 10-30 s)",
    )
    add_scenario(d, controller=False)
    add_bus(d, mode=False)
    add_integrator(d)
    add_actuator(d)
    add_tuning(d)
    d.set_defaults(func=cmd_demo)


def cmd_demo(args: argparse.Namespace) -> int:
    build = args.build or build_dir()
    out: Path = args.out.resolve()
    for ctrl, _ in DEMO_RUNS:
        cfg = run_config(args, controller=ctrl)  # validate before any boot
    check_firmware(build, args.numeric, cfg.tuning)
    t0 = time.monotonic()
    if args.bus_only:
        return _demo_bus(args, build, out)
    elsewhere, status = in_guest_or_native(
        ["demo", *strip_argv(sys.argv[1:]), "--bus-only", "--out", str(out)], args.iface
    )
    if elsewhere and status != 0:
        print_errors([out / ctrl for ctrl, _ in DEMO_RUNS])
        return status or 1
    if not elsewhere:
        status = _demo_bus(args, build, out)
        if status != 0:
            return status
    return _demo_report(args, build, out, t0)


def _demo_bus(args: argparse.Namespace, build: Path, out: Path) -> int:
    uml = os.environ.get(INSIDE_ENV) == "1"
    for ctrl, name in DEMO_RUNS:
        cfg = run_config(args, controller=ctrl)
        print(
            f"gear-sil demo: {name} over {args.iface}{' (user-mode Linux)' if uml else ''}", file=sys.stderr
        )
        status = run_bus(cfg, out / ctrl, build, uml=uml)
        if status != 0:
            return status
    return 0


#: The demo's map: both controllers on both drivers over f_e and the actuator's delay (144 runs of
#: the paper's 1,500 tau; tens of seconds on two cores).
DEMO_MAP = (
    "controller=gpc,smc",
    "actuator=magnetic,hydraulic",
    "f_e=20:40:6",
    "act_delay=0:0.01:6",
)


def _demo_map(out: Path, build: Path) -> str:
    """The small robustness map (sil.sweep) as a report section, or why it could not be made."""
    from sil.sweep import run_sweep, write_report
    from sil.sweep.space import Spec, parse_axis

    t0 = time.monotonic()
    try:
        spec = Spec(grid=tuple(parse_axis(a, "grid") for a in DEMO_MAP))
        summary, pts = run_sweep(spec, out / "map", progress=False, build=build)
        lines = write_report(out / "map", spec, pts, report=out / "report.md")
    except Exception as exc:  # noqa: BLE001 - the map is an addition; the report still gets written
        return f"The robustness map could not be made: {type(exc).__name__}: {exc}"
    wall_s = time.monotonic() - t0
    print(f"gear-sil demo: robustness map of {summary.total} runs in {wall_s:.0f} s", file=sys.stderr)
    cmd = "gear-sil sweep " + " ".join(f"--grid {a}" for a in DEMO_MAP)
    lines.append(
        f"The map's {summary.total} runs took {wall_s:.0f} s on a LocalCluster ({summary.workers} workers) "
        f"with the batch kernel; its results are in `map/results/` (Parquet). The same map: `{cmd}`."
    )
    return "\n".join(lines)


def _demo_report(args: argparse.Namespace, build: Path, out: Path, t_start: float) -> int:
    from sil.analysis.metrics import analyse
    from sil.analysis.studies import delay_comparison, uncontrolled_note
    from sil.analysis.trace import read_trace
    from sil.cli.chaos import open_loop_study
    from sil.report import plot_comparison, plot_run, write_report

    runs = []
    for ctrl, name in DEMO_RUNS:
        m = analyse(out / ctrl, build=build)
        figs = plot_run(read_trace(out / ctrl / "trace.csv"), out / ctrl, name, m["config"]["engage"])
        runs.append((name, m, figs))
    scenario = run_config(args, controller="gpc").scenario()
    notes = []
    try:
        cmp = delay_comparison(scenario, delay=args.delay_for_d, build=build)
        (out / "gpc_delay").mkdir(parents=True, exist_ok=True)
        plot_comparison(
            cmp["traces"], out / "gpc_delay" / "gpc_d0_vs_right_d.png", scenario.engage, cmp["title"]
        )
        notes += [cmp["note"], "![GPC d=0 vs right d](gpc_delay/gpc_d0_vs_right_d.png)"]
    except Exception as exc:  # noqa: BLE001 - the comparison is an addition; the report still gets written
        notes.append(f"The d = 0 / right-d comparison could not be made: {exc}")
    notes.append(uncontrolled_note(scenario))
    study = open_loop_study(out / "open_loop", jobs=1)
    notes.append(
        "Open-loop study (paper Figs. 2-5, Euler h = 0.01): largest Lyapunov exponent "
        f"{study['fe20']['lyapunov_exponent']:+.4f} at f_e = 20, {study['fe30']['lyapunov_exponent']:+.4f} "
        "at f_e = 30; figures and the bifurcation diagram in `open_loop/`."
    )
    if any(m.get("uml") for _, m, _ in runs):
        notes.append("The bus runs ran inside user-mode Linux (this host's kernel has no CAN).")
    if not args.no_map:
        notes.append(_demo_map(out, build))  # last: its headings would take the notes after it
    write_report(out / "report.md", runs, notes)
    wall_s = time.monotonic() - t_start
    print(f"gear-sil demo: report {out / 'report.md'} (figures, logs and traces under {out}; {wall_s:.0f} s)")
    return 0
