"""``gear-sil faults``: the fault campaign (sil/bus/campaign.py) over vcan or against a PIL target,
with its report.

Every scenario is a lock-step run with faults injected at sample numbers. On the SIL (gear_fw) a
candump of the bus is beside it and the runs happen where vcan exists (inside user-mode Linux where
this kernel has no CAN, one boot for the whole campaign); on a PIL target (the application image in
QEMU, sil/bus/pil.py) the runs are native and QEMU's record of the UART is beside each. The verdicts
and the report are made on the host. Exit status 0 when every scenario passes its verdict, 1 when
one fails.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from sil.bus import campaign
from sil.bus.pil import TARGETS
from sil.cli.options import Formatter
from sil.cli.run import INSIDE_ENV, check_firmware, in_guest_or_native, strip_argv
from sil.core import build_dir


def add_parser(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser(
        "faults",
        help="the fault campaign in lock-step over vcan: verdicts and a report",
        formatter_class=Formatter,
    )
    p.add_argument("--out", type=Path, default=Path("out/faults"), help="output directory")
    p.add_argument(
        "--scenario",
        action="append",
        metavar="NAME",
        help="run only this scenario (repeatable; --list names them); the clean run is always added",
    )
    p.add_argument("--list", action="store_true", help="list the scenarios and the controls, and exit")
    p.add_argument(
        "--controls",
        action="store_true",
        help="also run the negative controls: scenarios with one safeguard taken away, whose check must fail",
    )
    p.add_argument("--controller", choices=("gpc", "smc"), default="gpc", help="the engaged controller")
    p.add_argument(
        "--target",
        choices=TARGETS,
        default="sil",
        help="sil: the gear_fw process over vcan; pil-m4, pil-m0: the application image in QEMU over "
        "SLCAN (the scenarios that need gear_fw or SocketCAN are left out, --list marks them)",
    )
    p.add_argument(
        "--numeric",
        choices=("float", "fixed"),
        default=None,
        help="the firmware's numeric build (default: float, fixed on pil-m0, which has no FPU)",
    )
    p.add_argument("--iface", default="vcan0", help="CAN interface")
    p.add_argument(
        "--build", type=Path, default=None, help="CMake build with the firmware ($GEAR_BUILD or build/)"
    )
    p.add_argument("--bus-only", action="store_true", help=argparse.SUPPRESS)
    p.set_defaults(func=cmd_faults)


def _selected(args: argparse.Namespace) -> tuple[campaign.Scenario, ...]:
    from sil.cli import CliError

    names = args.scenario
    if names and "clean" not in names:
        names = ["clean", *names]
    try:
        return campaign.by_name(names, args.target)
    except ValueError as exc:
        raise CliError(str(exc)) from None


def cmd_faults(args: argparse.Namespace) -> int:
    if args.numeric is None:
        args.numeric = "fixed" if args.target == "pil-m0" else "float"
    scenarios = _selected(args)
    if args.list:
        for sc in campaign.SCENARIOS:
            print(f"{sc.name:34s} {sc.what}{' [SIL only]' if sc.sil_only else ''}")
        for c in campaign.CONTROLS:
            print(f"control: {c.name:25s} {c.scenario}: {c.what}; its {c.fails!r} check must fail")
        return 0
    build = args.build or build_dir()
    out: Path = args.out.resolve()
    check_firmware(build, args.numeric, {})
    if args.bus_only:
        return _bus(scenarios, out, build, args)
    t0 = time.monotonic()
    elsewhere, status = False, None
    if args.target == "sil":  # a PIL target's runs are native (QEMU over a TCP socket)
        elsewhere, status = in_guest_or_native(
            ["faults", *strip_argv(sys.argv[1:]), "--bus-only", "--out", str(out)], args.iface
        )
    if not elsewhere:
        status = _bus(scenarios, out, build, args)
    if status != 0:
        print(f"gear-sil faults: the campaign's runs stopped (status {status}); judging what is there",
              file=sys.stderr)  # fmt: skip
    controls = campaign.CONTROLS if args.controls else ()
    results = campaign.judge_all(scenarios, out, controls)
    (out / "results.json").write_text(json.dumps(results, indent=1) + "\n")
    campaign.write_report(out / "report.md", results, f"{args.target}, {args.numeric}")
    for r in results:
        failed = [k for k, c in r["checks"].items() if not c["ok"]]
        line = "pass" if r["verdict"] else "FAIL: " + ", ".join(failed)
        print(f"{r['scenario']:34s} {line}")
    n_pass = sum(r["verdict"] for r in results)
    print(
        f"gear-sil faults: {n_pass} of {len(results)} scenarios pass ({time.monotonic() - t0:.0f} s); "
        f"report {out / 'report.md'}"
    )
    return 0 if n_pass == len(results) and status == 0 else 1


def _bus(scenarios: tuple[campaign.Scenario, ...], out: Path, build: Path, args: argparse.Namespace) -> int:
    from sil.bus import RunError

    uml = " (user-mode Linux)" if os.environ.get(INSIDE_ENV) == "1" else ""
    known = {s.name: s for s in campaign.SCENARIOS}
    none: Mapping[str, Any] = {}
    jobs = [(sc.name, sc, out / campaign.slug(sc.name), none) for sc in scenarios]
    if args.controls:
        jobs += [
            (f"control: {c.name}", known[c.scenario], out / "controls" / campaign.slug(c.name), c.overrides)
            for c in campaign.CONTROLS
        ]
    for i, (label, sc, d, overrides) in enumerate(jobs, 1):
        t0 = time.monotonic()
        try:
            campaign.run_scenario(
                sc,
                d,
                build,
                iface=args.iface,
                controller=args.controller,
                overrides=overrides,
                target=args.target,
                numeric=args.numeric,
            )
        except RunError as exc:  # the rig itself failed (no candump, no QEMU): the campaign cannot go on
            print(f"gear-sil faults: {label}: {exc}", file=sys.stderr)
            return 1
        print(
            f"gear-sil faults{uml}: [{i}/{len(jobs)}] {label} ({time.monotonic() - t0:.1f} s)",
            file=sys.stderr,
        )
    return 0
