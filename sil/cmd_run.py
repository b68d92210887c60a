"""``gear-sil run`` and ``gear-sil demo``: the plant runner against the firmware process over vcan.

``run`` starts the firmware (build/firmware/port/linux/gear_fw_{float,fixed}), runs the plant
runner (sil/runner.py) on the CAN interface, then analyses the run and draws it (on the host).
Where the host kernel has no CAN, the bus part re-runs itself inside user-mode Linux through
sil/canenv.py (one boot; it says so on stderr); the guest's root is the host's file system, so
the artefacts land in ``--out`` on the host.

``demo`` runs the paper's scenario (f_e = 30, engaged at 500, 1500 tau, lock-step, float) for GPC
and SMC over vcan in one boot, adds the offline comparison of GPC designed with d = 0 against
the right d under a long actuator delay, writes the side-by-side report and prints where it is.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from sil.actuator import ActuatorParams
from sil.cli import CliError
from sil.plant import SAMPLE_TIME, GearParams, IntegratorConfig

ROOT = Path(__file__).resolve().parents[1]
INSIDE_ENV = "GEAR_SIL_BUS_CHILD"  # set in the re-run inside user-mode Linux


def default_build() -> Path:
    return Path(os.environ.get("GEAR_BUILD", ROOT / "build"))


def firmware_path(build: Path, numeric: str) -> Path:
    return build / "firmware" / "port" / "linux" / f"gear_fw_{numeric}"


def _float_or_inf(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None


def _tuning_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("controller tuning (default: the firmware's gear_ctrl_default_cfg)")
    g.add_argument("--gpc-d", type=int, default=None, help="GPC model delay d in samples (default 0)")
    g.add_argument("--gpc-lambda", type=float, default=None, help="GPC control weight (default 0.1)")
    g.add_argument("--gpc-x-gain", type=float, default=None, help="GPC outer x loop, 0 = paper (default 0.2)")
    g.add_argument("--smc-k", type=float, default=None, help="SMC reaching gain k (default 0.1)")
    g.add_argument("--smc-phi", type=float, default=None, help="SMC boundary layer phi (default 0.02)")


def _tuning(args: argparse.Namespace) -> dict[str, float]:
    from sil.runner import TUNING_KEYS

    return {k: getattr(args, k) for k in TUNING_KEYS if getattr(args, k, None) is not None}


def _actuator_args(p: argparse.ArgumentParser) -> None:
    d = ActuatorParams()
    g = p.add_argument_group("actuator (tau units; one tau = 1 s on the rig, sample 0.01)")
    g.add_argument("--act-delay", type=float, default=d.delay, help=f"transport delay (default {d.delay})")
    g.add_argument(
        "--act-bandwidth-hz",
        type=_float_or_inf,
        default=d.bandwidth_hz,
        help=f"lag bandwidth, cycles per tau (= Hz on the rig); inf = no lag (default {d.bandwidth_hz})",
    )
    g.add_argument(
        "--act-rate-limit",
        type=_float_or_inf,
        default=d.rate_limit,
        help=f"slew limit, u per tau; inf = none (default {d.rate_limit})",
    )
    g.add_argument("--act-u-max", type=float, default=d.u_max, help=f"saturation |u| (default {d.u_max})")
    g.add_argument("--act-dac-lsb", type=float, default=d.dac_lsb, help="coarser DAC resolution; 0 = none")
    g.add_argument(
        "--act-pieces", type=int, default=d.pieces, help="lag output pieces per sample (default 4)"
    )
    g.add_argument(
        "--apply-offset",
        type=float,
        default=0.0005,
        help="lock-step: the torque frame's simulated arrival inside the sample (default 0.0005 = 0.5 ms)",
    )


def actuator_from(args: argparse.Namespace) -> ActuatorParams:
    return ActuatorParams(
        delay=args.act_delay,
        bandwidth_hz=args.act_bandwidth_hz,
        rate_limit=args.act_rate_limit,
        u_max=args.act_u_max,
        dac_lsb=args.act_dac_lsb,
        pieces=args.act_pieces,
    )


def _common_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--iface", default="vcan0", help="CAN interface (default vcan0)")
    p.add_argument("--build", type=Path, default=None, help="CMake build with the firmware (default: build/)")
    p.add_argument("--timeout-s", type=float, default=2.0, help="lock-step: wait for a torque frame (s)")
    p.add_argument("--method", choices=("rk4", "euler"), default="rk4", help="plant integrator (default rk4)")
    p.add_argument("--substeps", type=int, default=4, help="RK4 steps per sample (default 4)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--bus-only", action="store_true", help=argparse.SUPPRESS)


def add_parser(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    r = subparsers.add_parser("run", help="one SIL run: plant runner + firmware over vcan")
    r.add_argument("--controller", choices=("off", "gpc", "smc"), default="gpc")
    r.add_argument("--numeric", choices=("float", "fixed"), default="float")
    r.add_argument("--fe", type=float, default=30.0, help="excitation amplitude f_e (default 30)")
    r.add_argument("--engage", type=float, default=500.0, help="controller engaged at this tau (default 500)")
    r.add_argument("--duration", type=float, default=1500.0, help="run length in tau (default 1500)")
    r.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    r.add_argument("--reference", type=float, default=0.0, help="reference w (default 0)")
    r.add_argument(
        "--stop-sending-at", type=float, default=None, help="real-time: stop the state frames at this tau"
    )
    r.add_argument("--out", type=Path, required=True, help="output directory")
    _common_args(r)
    _actuator_args(r)
    _tuning_args(r)
    r.set_defaults(func=cmd_run)

    d = subparsers.add_parser("demo", help="the paper's scenario for GPC and SMC over vcan, with the report")
    d.add_argument("--out", type=Path, default=Path("out/demo"), help="output directory (default out/demo)")
    d.add_argument("--duration", type=float, default=1500.0, help="run length in tau (default 1500)")
    d.add_argument("--engage", type=float, default=500.0, help="engage time (default 500)")
    d.add_argument("--numeric", choices=("float", "fixed"), default="float")
    d.add_argument(
        "--delay-for-d",
        type=float,
        default=0.02,
        help="total delay (arrival offset + actuator delay) of the d = 0 / right-d GPC comparison "
        "(tau; default 0.02 = 2 samples)",
    )
    _common_args(d)
    _actuator_args(d)
    _tuning_args(d)
    d.set_defaults(func=cmd_demo)


# ---------------------------------------------------------------- the bus part


def _run_config(args: argparse.Namespace, controller: str, numeric: str, out: Path, **kw: Any) -> Any:
    from sil.runner import RunConfig

    return RunConfig(
        controller=controller,
        numeric=numeric,
        f_e=kw.get("f_e", 30.0),
        engage=kw.get("engage", args.engage),
        duration=kw.get("duration", args.duration),
        mode=kw.get("mode", "lockstep"),
        iface=args.iface,
        actuator=actuator_from(args),
        apply_offset=args.apply_offset,
        reference=kw.get("reference", 0.0),
        timeout_s=args.timeout_s,
        stop_sending_at=kw.get("stop_sending_at"),
        integrator=_integrator(args),
        progress=not args.no_progress,
        tuning=_tuning(args),
    )


def run_bus(cfg: Any, out: Path, build: Path, *, uml: bool) -> int:
    """One run on the bus in this process (the interface must exist here). Returns an exit status."""
    from sil.runner import Firmware, RunError, Runner

    binary = firmware_path(build, cfg.numeric)
    out.mkdir(parents=True, exist_ok=True)
    fw_args = [
        "--iface",
        cfg.iface,
        "--mode",
        cfg.mode,
        "--stats",
        str(out / "firmware_stats.json"),
        "--quiet",
    ]
    if cfg.mode == "lockstep":
        fw_args += ["--idle-timeout-s", "30"]
    fw_args += cfg.firmware_tuning_args()
    fw = Firmware(binary, fw_args, stats_path=out / "firmware_stats.json", log_path=out / "firmware.log")
    try:
        Runner(cfg, out, fw, uml=uml).run()
    except RunError as exc:
        print(f"gear-sil: run failed: {exc} (logs so far in {out})", file=sys.stderr)
        return 1
    return 0


def _in_guest_or_native(argv: list[str], iface: str) -> tuple[bool, int | None]:
    """Run the bus part natively when possible; otherwise re-run argv inside user-mode Linux.

    Returns (ran_elsewhere, exit status of the re-run)."""
    from sil import canenv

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


def cmd_run(args: argparse.Namespace) -> int:
    build = args.build or default_build()
    cfg = _run_config(
        args,
        args.controller,
        args.numeric,
        args.out,
        f_e=args.fe,
        mode=args.mode,
        reference=args.reference,
        stop_sending_at=args.stop_sending_at,
    )
    if not firmware_path(build, cfg.numeric).is_file():
        raise CliError(
            f"firmware binary {firmware_path(build, cfg.numeric)} not found (build it: ./gear build)"
        )
    if not args.bus_only:
        elsewhere, status = _in_guest_or_native(
            ["run", *_strip_argv(sys.argv[1:]), "--bus-only", "--out", str(args.out.resolve())], args.iface
        )
        if elsewhere:
            if status != 0:
                _print_errors([args.out])
                return status or 1
            return _analyse_and_plot(args.out, cfg.controller.upper(), build)
    status = run_bus(cfg, args.out, build, uml=os.environ.get(INSIDE_ENV) == "1")
    if args.bus_only or status != 0:
        return status
    return _analyse_and_plot(args.out, cfg.controller.upper(), build)


def _print_errors(dirs: list[Path]) -> None:
    """Repeat on the host what a run inside user-mode Linux recorded as its failure."""
    import json

    for d in dirs:
        try:
            err = json.loads((d / "run.json").read_text()).get("error")
        except (OSError, ValueError):
            continue
        if err:
            print(f"gear-sil: run failed: {err} (logs so far in {d})", file=sys.stderr)


def _strip_argv(argv: list[str]) -> list[str]:
    """The user's arguments without the subcommand and --out (given again, absolute)."""
    out: list[str] = []
    skip = False
    for i, a in enumerate(argv):
        if skip:
            skip = False
            continue
        if i == 0 and a in ("run", "demo"):
            continue
        if a == "--out":
            skip = True
            continue
        if a.startswith("--out="):
            continue
        out.append(a)
    return out


def _analyse_and_plot(out: Path, title: str, build: Path) -> int:
    from sil.analysis import analyse
    from sil.report import plot_run, write_report
    from sil.trace import read_trace

    m = analyse(out, build=build)
    figs = plot_run(read_trace(out / "trace.csv"), out, title, m["config"]["engage"])
    write_report(out / "report.md", [(title, m, figs)])
    lyap = m.get("lyapunov", {})
    print(
        f"{title}: Lyapunov exponent before {lyap.get('before', math.nan):+.4f}, "
        f"after {lyap.get('after', math.nan):+.4f} per tau; report {out / 'report.md'}"
    )
    return 0


# ---------------------------------------------------------------- demo


DEMO_RUNS = (("gpc", "GPC"), ("smc", "SMC"))


def cmd_demo(args: argparse.Namespace) -> int:
    build = args.build or default_build()
    out: Path = args.out.resolve()
    for ctrl, _ in DEMO_RUNS:
        _run_config(args, ctrl, args.numeric, out)  # validate before any boot
    if not firmware_path(build, args.numeric).is_file():
        raise CliError(
            f"firmware binary {firmware_path(build, args.numeric)} not found (build it: ./gear build)"
        )
    t0 = time.monotonic()
    if not args.bus_only:
        elsewhere, status = _in_guest_or_native(
            ["demo", *_strip_argv(sys.argv[1:]), "--bus-only", "--out", str(out)], args.iface
        )
        if elsewhere and status != 0:
            _print_errors([out / ctrl for ctrl, _ in DEMO_RUNS])
            return status or 1
        if not elsewhere:
            status = _demo_bus(args, build, out)
            if status != 0:
                return status
    else:
        return _demo_bus(args, build, out)
    return _demo_report(args, out, t0)


def _demo_bus(args: argparse.Namespace, build: Path, out: Path) -> int:
    uml = os.environ.get(INSIDE_ENV) == "1"
    for ctrl, name in DEMO_RUNS:
        cfg = _run_config(args, ctrl, args.numeric, out / ctrl)
        print(
            f"gear-sil demo: {name} over {args.iface}{' (user-mode Linux)' if uml else ''}", file=sys.stderr
        )
        status = run_bus(cfg, out / ctrl, build, uml=uml)
        if status != 0:
            return status
    return 0


def _integrator(args: argparse.Namespace) -> IntegratorConfig:
    return IntegratorConfig(method=args.method, substeps=args.substeps)


def _open_loop_notes(args: argparse.Namespace, out: Path) -> list[str]:
    """The uncontrolled plant over the same last window, and the paper's open-loop study (Figs. 2-5).

    With an accurate integrator the chaos at f_e = 30 is transient (README), so the report shows what
    the plant does *without* control over the window in which the controlled exponents are measured.
    """
    from sil import chaos
    from sil.cmd_chaos import open_loop_study

    window = 500.0
    p = GearParams(f_e=30.0)
    lines = [f"Uncontrolled plant over the same last {window:.0f} tau (from the same start):", ""]
    lines += ["| integrator | exponent | max abs x | max abs y |", "|---|---|---|---|"]
    for label, cfg in (
        (f"{args.method}, {args.substeps} substeps (this run's plant)", _integrator(args)),
        ("Euler h = 0.01 (the paper's)", IntegratorConfig(method="euler")),
    ):
        lam = chaos.largest_lyapunov(p, cfg, tau_transient=args.duration - window, tau_measure=window)
        _, st = chaos.simulate(p, cfg, args.duration)
        last = st[-int(window / SAMPLE_TIME) :]
        lines.append(
            f"| {label} | {lam:+.4f} | {np.abs(last[:, 0]).max():.3f} | {np.abs(last[:, 1]).max():.3f} |"
        )
    study = open_loop_study(out / "open_loop", jobs=1)
    lines += [
        "",
        "Open-loop study (paper Figs. 2-5, Euler h = 0.01): largest Lyapunov exponent "
        f"{study['fe20']['lyapunov_exponent']:+.4f} at f_e = 20, {study['fe30']['lyapunov_exponent']:+.4f} "
        f"at f_e = 30; figures and the bifurcation diagram in `open_loop/`.",
    ]
    return ["\n".join(lines)]


def _demo_report(args: argparse.Namespace, out: Path, t_start: float) -> int:
    from sil.analysis import analyse
    from sil.report import plot_comparison, plot_run, write_report
    from sil.trace import read_trace

    runs = []
    for ctrl, name in DEMO_RUNS:
        m = analyse(out / ctrl, build=args.build or default_build())
        figs = plot_run(read_trace(out / ctrl / "trace.csv"), out / ctrl, name, m["config"]["engage"])
        runs.append((name, m, figs))
    notes = []
    try:
        from sil import replay

        cmp = replay.delay_comparison(out / "gpc_delay", args, delay=args.delay_for_d)
        notes.append(cmp["note"])
        plot_comparison(cmp["traces"], out / "gpc_delay" / "gpc_d0_vs_right_d.png", args.engage, cmp["title"])
        notes.append("![GPC d=0 vs right d](gpc_delay/gpc_d0_vs_right_d.png)")
    except Exception as exc:  # noqa: BLE001 - the comparison is an addition; the report still gets written
        notes.append(f"The d = 0 / right-d comparison could not be made: {exc}")
    notes.extend(_open_loop_notes(args, out))
    uml = any(m.get("uml") for _, m, _ in runs)
    if uml:
        notes.append("The bus runs ran inside user-mode Linux (this host's kernel has no CAN).")
    write_report(out / "report.md", runs, notes)
    wall_s = time.monotonic() - t_start
    print(f"gear-sil demo: report {out / 'report.md'} (figures, logs and traces under {out}; {wall_s:.0f} s)")
    return 0
