"""``gear-sil sweep``: a map of closed-loop runs of the batch kernel over any scenario parameter, on Dask.

    gear-sil sweep --grid controller=gpc,smc --grid actuator=magnetic,hydraulic \\
        --grid f_e=20:40:9 --grid act_delay=0:0.02:6 --out out/sweep
    gear-sil sweep --config sweep.yaml --scheduler tcp://host:8786

Every run is validated before any starts (a refused value names where it came from, the parameter
and its range; exit 2). Results go to OUT/results (Parquet, one row per run with its full
configuration); the same command again skips the runs already there (a resumed sweep). The map:
OUT/maps/*.png and OUT/sweep.md. Runs that failed (a run that raised, a worker that died) are in the
results with their error; the command then exits 1 and says how many.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from sil.cli import CliError
from sil.cli.options import Formatter

if TYPE_CHECKING:
    from sil.sweep.space import Spec


def add_parser(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    from sil.sweep.maps import Criterion
    from sil.sweep.runner import CHUNK_MAX, default_workers

    p = subparsers.add_parser(
        "sweep",
        help="a robustness map: closed-loop runs of the batch kernel over a grid or Latin hypercube, on Dask",
        description="A map of closed-loop runs of the batch kernel over any scenario parameter, on Dask: "
        "every run validated before any starts, results to OUT/results (Parquet; the same command again "
        "resumes), the map to OUT/sweep.md and OUT/maps/. Runs that failed are recorded with their "
        "error and the command exits 1.",
        formatter_class=Formatter,
    )
    g = p.add_argument_group(
        "what to run (any flat-record name: f_e, actuator, act_<field>, timing fields, controller, "
        "tuning keys, seed, duration...; see sil.batch.flat_names)"
    )
    g.add_argument("--config", type=Path, default=None, help="a YAML or TOML sweep file (base, grid, lhs)")
    g.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=None,
        metavar="NAME=VALUE",
        help="a value every run shares (repeat)",
    )
    g.add_argument(
        "--grid",
        action="append",
        default=None,
        metavar="NAME=VALUES",
        help="a grid axis: V1,V2,... or START:STOP:NUM[:log] (repeat; the axes are combined)",
    )
    g.add_argument(
        "--lhs",
        action="append",
        default=None,
        metavar="NAME=LO:HI[:log]",
        help="a Latin hypercube range (repeat; sampled --samples times, at each grid point)",
    )
    g.add_argument("--samples", type=int, default=0, metavar="N", help="Latin hypercube points")
    g.add_argument("--lhs-seed", type=int, default=0, metavar="SEED", help="seed of the Latin hypercube")
    g.add_argument("--dry-run", action="store_true", help="validate and count the runs, run nothing")
    w = p.add_argument_group("where it runs")
    w.add_argument("--out", type=Path, default=Path("out/sweep"), help="output directory")
    w.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="an existing Dask scheduler (tcp://host:8786); default: a LocalCluster",
    )
    w.add_argument(
        "--workers",
        type=int,
        default=default_workers(),
        help="LocalCluster worker processes (one thread each; default: one per core)",
    )
    w.add_argument("--serial", action="store_true", help="no Dask: every run in this process")
    w.add_argument(
        "--chunk",
        type=int,
        default=None,
        help=f"runs per Dask task (default: about 16 tasks per worker, at most {CHUNK_MAX})",
    )
    w.add_argument(
        "--write-every",
        type=int,
        default=500,
        metavar="N",
        help="write the results every N runs (and every 10 s): an interruption loses at most that",
    )
    w.add_argument(
        "--retry-failed", action="store_true", help="run again the runs recorded as failed (status error)"
    )
    w.add_argument(
        "--build", type=Path, default=None, help="CMake build with the kernel ($GEAR_BUILD or build/)"
    )
    w.add_argument("--no-progress", action="store_true", help="no progress bar")
    m = p.add_argument_group("the map")
    m.add_argument("--map-x", default=None, metavar="NAME", help="x axis (default: the first swept number)")
    m.add_argument("--map-y", default=None, metavar="NAME", help="y axis (default: the second swept number)")
    c = Criterion()
    m.add_argument(
        "--stable-lyapunov",
        type=float,
        metavar="PER_TAU",
        default=c.lyap_max,
        help="stabilised: the largest Lyapunov exponent below this (per tau)",
    )
    m.add_argument(
        "--stable-x",
        type=float,
        default=c.x_max,
        metavar="X",
        help="stabilised: x half peak-to-peak below this",
    )
    m.add_argument("--no-maps", action="store_true", help="results only, no heatmaps or sweep.md")
    p.set_defaults(func=cmd_sweep)


def spec_from_args(args: argparse.Namespace) -> Spec:
    from sil.sweep.space import Spec, check_axes, load_spec_file, parse_axis, parse_set

    spec = Spec()
    if args.config is not None:
        if not args.config.is_file():
            raise CliError(f"--config: no such file: {args.config}")
        spec = load_spec_file(args.config)
    sets = [parse_set(s) for s in args.sets or ()]
    opts = Spec(
        base=dict(sets),
        grid=tuple(parse_axis(t, "grid") for t in args.grid or ()),
        lhs=tuple(parse_axis(t, "lhs") for t in args.lhs or ()),
        samples=args.samples,
        lhs_seed=args.lhs_seed,
        base_source={name: f"--set {name}" for name, _ in sets},
    )
    check_axes(opts.axes)  # on the command line, once each; an option replaces the file's axis
    return spec.merged(opts)


def cmd_sweep(args: argparse.Namespace) -> int:
    from sil.sweep import run_sweep, write_report
    from sil.sweep.maps import Criterion
    from sil.sweep.runner import SweepAborted
    from sil.sweep.space import CATEGORICAL, expand

    if args.workers < 1:
        raise CliError(f"--workers must be at least 1, got {args.workers}")
    if args.chunk is not None and args.chunk < 1:
        raise CliError(f"--chunk must be at least 1, got {args.chunk}")
    if args.write_every < 1:
        raise CliError(f"--write-every must be at least 1, got {args.write_every}")
    if args.samples < 0:
        raise CliError(f"--samples must be at least 0, got {args.samples}")
    spec = spec_from_args(args)
    swept = [a.name for a in spec.axes]
    for opt, name in (("--map-x", args.map_x), ("--map-y", args.map_y)):
        if name is not None and name not in swept:
            raise CliError(f"{opt}: {name!r} is not swept (swept: {', '.join(swept) or 'nothing'})")
        if name in CATEGORICAL:
            raise CliError(f"{opt}: {name} is a label (the map has a panel for each), not a number")
    points = expand(spec, build=args.build)
    out: Path = args.out
    print(f"gear-sil sweep: {len(points)} runs, every one validated", file=sys.stderr)
    if args.dry_run:
        return 0
    try:
        summary, points = run_sweep(
            spec,
            out,
            scheduler=args.scheduler,
            workers=args.workers,
            serial=args.serial,
            chunk=args.chunk,
            retry_failed=args.retry_failed,
            progress=not args.no_progress,
            build=args.build,
            points=points,
            flush_rows=args.write_every,
        )
    except SweepAborted as exc:
        print(f"gear-sil sweep: {exc}; the runs written so far are in {out / 'results'}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(
            f"gear-sil sweep: interrupted; the runs written so far are in {out / 'results'}: "
            "the same command again resumes the sweep",
            file=sys.stderr,
        )
        raise
    where = "this process" if args.serial else (args.scheduler or f"a LocalCluster of {args.workers} workers")
    print(
        f"gear-sil sweep: {summary.computed} runs computed on {where} in {summary.wall_s:.1f} s"
        + (
            f" ({summary.computed / summary.wall_s:.1f} runs/s)"
            if summary.computed and summary.wall_s > 0
            else ""
        )
        + f", {summary.skipped} already in the results; results in {out / 'results'}",
        file=sys.stderr,
    )
    if not args.no_maps:
        crit = Criterion(lyap_max=args.stable_lyapunov, x_max=args.stable_x)
        write_report(out, spec, points, x=args.map_x, y=args.map_y, crit=crit)
        print(f"gear-sil sweep: map {out / 'sweep.md'} (heatmaps in {out / 'maps'})", file=sys.stderr)
    if summary.failed:
        print(
            f"gear-sil sweep: {summary.failed} of {summary.total} runs failed (status 'error' in the "
            "results, with the error; --retry-failed runs them again)",
            file=sys.stderr,
        )
        return 1
    return 0
