"""``gear-sil run``: one SIL run, the plant runner against the firmware process over vcan.

The firmware (build/firmware/port/linux/gear_fw_{float,fixed}) is started, the plant runner
(sil/bus/runner.py) runs on the CAN interface, then the run is analysed and drawn on the host.
Where the host kernel has no CAN, the bus part re-runs itself inside user-mode Linux through
sil/bus/canenv.py (one boot; it says so on stderr); the guest's root is the host's file system,
so the artefacts land in ``--out`` on the host.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path
from typing import Any

from sil.bus.firmware import Firmware, firmware_path
from sil.bus.pil import TARGETS
from sil.bus.runner import RunConfig
from sil.cli.options import (
    Formatter,
    add_actuator,
    add_bus,
    add_integrator,
    add_scenario,
    add_tuning,
    scenario_kwargs,
)
from sil.core import build_dir

ROOT = Path(__file__).resolve().parents[2]
INSIDE_ENV = "GEAR_SIL_BUS_CHILD"  # set in the re-run inside user-mode Linux


def add_parser(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    r = subparsers.add_parser(
        "run", help="one SIL run: plant runner + firmware over vcan", formatter_class=Formatter
    )
    r.add_argument("--out", type=Path, required=True, help="output directory")
    r.add_argument(
        "--target",
        choices=TARGETS,
        default="sil",
        help="sil: the gear_fw process over vcan; pil-m4: the application image on the Cortex-M4 in QEMU "
        "(mps2-an386), lock-step over SLCAN on its UART (sil/bus/pil.py); pil-m0: on the Cortex-M0 "
        "(microbit, fixed point)",
    )
    add_scenario(r)
    add_bus(r, mode=True)
    add_integrator(r)
    add_actuator(r)
    add_tuning(r)
    r.set_defaults(func=cmd_run)


def run_config(args: argparse.Namespace, **override: Any) -> RunConfig:
    """The RunConfig of the parsed options (validated here: a bad value raises ParameterError)."""
    kw = scenario_kwargs(args)
    kw.update(
        iface=args.iface,
        timeout_s=args.timeout_s,
        progress=not args.no_progress,
        mode=getattr(args, "mode", "lockstep"),
        stop_sending_at=getattr(args, "stop_sending_at", None),
        rt_priority=getattr(args, "rt_priority", RunConfig.rt_priority),
    )
    kw.update(override)
    return RunConfig(**kw)


def check_firmware(build: Path, numeric: str, tuning: dict[str, float]) -> None:
    """The firmware is built, and its core accepts the tuning (checked here, before any boot)."""
    from sil.cli import CliError
    from sil.core import Core, CoreError, check_tuning

    if not firmware_path(build, numeric).is_file():
        raise CliError(f"firmware binary {firmware_path(build, numeric)} not found (build it: ./gear build)")
    try:
        core = Core(numeric, build)
    except CoreError as exc:
        raise CliError(str(exc)) from None
    check_tuning(core, tuning)


def run_bus(cfg: RunConfig, out: Path, build: Path, *, uml: bool) -> int:
    """One run on the bus in this process (the interface must exist here). Returns an exit status."""
    from sil.bus import RunError
    from sil.bus.runner import Runner

    out.mkdir(parents=True, exist_ok=True)
    stats = out / "firmware_stats.json"
    fw_args = ["--iface", cfg.iface, "--mode", cfg.mode, "--stats", str(stats), "--quiet"]
    if cfg.mode == "lockstep":
        fw_args += ["--idle-timeout-s", "30"]
    fw_args += cfg.firmware_tuning_args()
    fw = Firmware(firmware_path(build, cfg.numeric), fw_args, stats_path=stats, log_path=out / "firmware.log")
    try:
        Runner(cfg, out, fw, uml=uml).run()
    except RunError as exc:
        print(f"gear-sil: run failed: {exc} (logs so far in {out})", file=sys.stderr)
        return 1
    return 0


def in_guest_or_native(argv: list[str], iface: str) -> tuple[bool, int | None]:
    """Run the bus part natively when possible; otherwise re-run argv inside user-mode Linux.

    Returns (ran elsewhere, exit status of the re-run)."""
    from sil.bus import canenv
    from sil.cli import CliError

    if os.environ.get(INSIDE_ENV) == "1" or canenv.host_has_can(iface):
        return False, None
    env = dict(os.environ)
    env[INSIDE_ENV] = "1"
    env["GEAR_PROGRESS"] = "1"
    print(
        "gear-sil: this kernel has no CAN support: the bus part runs inside user-mode Linux "
        "(vcan there; the files land here)",
        file=sys.stderr,
    )
    try:
        res = canenv.run_with_vcan(
            [sys.executable, "-m", "sil", *argv],
            cwd=ROOT,
            env=env,
            iface=iface,
            timeout_s=3600,
            live_stderr=True,
        )
    except canenv.CanEnvError as exc:
        raise CliError(str(exc)) from None
    if res.stdout:
        sys.stdout.write(res.stdout)
    if res.stderr:
        sys.stderr.write(res.stderr)
    print(
        f"gear-sil: user-mode Linux booted in {res.boot_s:.1f} s, whole run {res.wall_s:.1f} s",
        file=sys.stderr,
    )
    return True, res.returncode


def strip_argv(argv: list[str]) -> list[str]:
    """The user's arguments without the subcommand and --out (given again, absolute)."""
    out: list[str] = []
    skip = False
    for i, a in enumerate(argv):
        if skip:
            skip = False
            continue
        if i == 0 and a in ("run", "demo", "faults"):
            continue
        if a == "--out":
            skip = True
            continue
        if a.startswith("--out="):
            continue
        out.append(a)
    return out


def print_errors(dirs: list[Path]) -> None:
    """Repeat on the host what a run inside user-mode Linux recorded as its failure."""
    for d in dirs:
        try:
            err = json.loads((d / "run.json").read_text()).get("error")
        except (OSError, ValueError):
            continue
        if err:
            print(f"gear-sil: run failed: {err} (logs so far in {d})", file=sys.stderr)


def cmd_run(args: argparse.Namespace) -> int:
    build = args.build or build_dir()
    cfg = run_config(args)
    check_firmware(build, cfg.numeric, cfg.tuning)
    if args.target != "sil":  # QEMU runs natively: no vcan, no user-mode Linux
        from sil.bus.pil import run_pil

        pil_status = run_pil(cfg, args.out, build, args.target)
        if args.bus_only or pil_status != 0:
            return pil_status
        return analyse_and_plot(args.out, f"{cfg.controller.upper()} ({args.target})", build)
    if not args.bus_only:
        elsewhere, status = in_guest_or_native(
            ["run", *strip_argv(sys.argv[1:]), "--bus-only", "--out", str(args.out.resolve())], args.iface
        )
        if elsewhere:
            if status != 0:
                print_errors([args.out])
                return status or 1
            return analyse_and_plot(args.out, cfg.controller.upper(), build)
    status = run_bus(cfg, args.out, build, uml=os.environ.get(INSIDE_ENV) == "1")
    if args.bus_only or status != 0:
        return status
    return analyse_and_plot(args.out, cfg.controller.upper(), build)


def analyse_and_plot(out: Path, title: str, build: Path) -> int:
    from sil.analysis.metrics import analyse
    from sil.analysis.trace import read_trace
    from sil.report import plot_run, write_report

    m = analyse(out, build=build)
    figs = plot_run(read_trace(out / "trace.csv"), out, title, m["config"]["engage"])
    write_report(out / "report.md", [(title, m, figs)])
    lyap = m.get("lyapunov", {})
    print(
        f"{title}: Lyapunov exponent before {lyap.get('before', math.nan):+.4f}, "
        f"after {lyap.get('after', math.nan):+.4f} per tau; report {out / 'report.md'}"
    )
    return 0
