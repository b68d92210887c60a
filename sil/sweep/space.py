"""The parameter space of a sweep: fixed values, a grid and a Latin hypercube, and the runs they make.

A sweep is a :class:`Spec`: ``base`` (values every run shares), ``grid`` (axes whose values are
combined as a Cartesian product) and ``lhs`` (ranges sampled by a Latin hypercube of ``samples``
points, scipy.stats.qmc, seeded), over any name of a flat record (sil.batch.flat_names(): f_e and
the other plant fields, ``actuator`` (a preset) and its ``act_<field>`` overrides, the timing
fields, ``controller``, ``numeric``, the tuning keys, the measure, ``seed``...). With both a grid
and a hypercube, every grid point is run at every hypercube point. The spec comes from options
(:func:`parse_axis`) or from a YAML or TOML file (:func:`load_spec_file`)::

    base:                       # every run
      duration: 1500
    grid:                       # a list, or start/stop/num (log: true for a geometric series)
      controller: [gpc, smc]
      actuator: [magnetic, hydraulic]
      f_e: {start: 20, stop: 40, num: 9}
    lhs:                        # samples points over these ranges ([lo, hi] or lo/hi/log)
      samples: 200
      seed: 1
      ranges:
        act_delay: [0.0, 0.02]

:func:`expand` validates every run before any starts (sil.batch.from_flat, the kernel's limits and
the firmware's gear_ctrl_init for each distinct tuning): a bad value raises :class:`SpecError`
naming where it came from (``--grid act_delay``, ``sweep.yaml: grid.f_e``), the parameter and its
range. Each run is a :class:`Point`: its full configuration as a row of typed columns
(:func:`config_columns`) and a stable run id, the hash of that configuration, so that the same run
asked for again (a resumed sweep, an overlapping one) is recognised.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from sil.batch import Measure, check_for_kernel, flat_names, from_flat, kernel, to_flat
from sil.errors import ParameterError
from sil.model.actuator import PRESETS, ActuatorParams
from sil.model.plant import SAMPLE_TIME
from sil.scenario import Scenario

#: Names that are labels, not numbers, on a map (its panels).
CATEGORICAL = ("controller", "actuator", "numeric", "method", "act_dynamics", "jitter")
#: The most runs one sweep may ask for (a typo in a grid should not start 10^9 runs).
RUNS_MAX = 10_000_000


class SpecError(ParameterError):
    """A sweep specification that cannot run: the message names where the value came from, the
    parameter and its allowed range. ``param`` is None: the message already names the source."""

    def __init__(self, message: str) -> None:
        super().__init__(message, None)


#: Flat-record names whose column is named otherwise (the figure ``lyapunov`` is the exponent).
COLUMN_OF = {"lyapunov": "measure_lyapunov"}
_FLAT_OF = {v: k for k, v in COLUMN_OF.items()}


def config_columns() -> dict[str, type]:
    """The configuration columns of a run, each with its Python type: every name of a flat record
    (sil.batch.to_flat of the default scenario; Measure's ``lyapunov`` switch as
    ``measure_lyapunov``), the actuator preset's name and the latency trace's path.
    ``reference_steps`` is JSON text; a float NaN means "absent" (tuning: the firmware's default;
    ``window``: the measure's default)."""
    cols: dict[str, type] = {"actuator": str}
    for name, value in to_flat(Scenario(), Measure()).items():
        name = COLUMN_OF.get(name, name)
        if name == "reference_steps":
            cols[name] = str
        elif name == "window" or isinstance(value, float):
            cols[name] = float
        else:
            cols[name] = type(value)
    cols["latency_trace"] = str
    return cols


_COLUMNS = config_columns()


def _coerce(name: str, value: Any, source: str) -> Any:
    """A value of the column's type (so that 2, 2.0 and np.int64(2) are one run)."""
    typ = _COLUMNS[COLUMN_OF.get(name, name)]
    try:
        if typ is float:
            return math.nan if value is None else float(value)
        if typ is int:
            f = float(value)
            if not f.is_integer():
                raise ValueError
            return int(value) if isinstance(value, int) else int(f)
        if typ is bool:
            if isinstance(value, str):
                if value.lower() not in ("true", "false", "1", "0"):
                    raise ValueError
                return value.lower() in ("true", "1")
            return bool(value)
        if name == "reference_steps":
            steps = json.loads(value) if isinstance(value, str) else value
            return json.dumps([[float(t), float(w)] for t, w in steps])
        return str(value)
    except (TypeError, ValueError):
        kind = {float: "a number", int: "an integer", bool: "true or false"}.get(typ, "text")
        raise SpecError(f"{source}: {name} must be {kind}, got {value!r}") from None


def row_to_flat(row: Mapping[str, Any]) -> dict[str, Any]:
    """The flat record (sil.batch.from_flat) of a configuration row."""
    flat = {_FLAT_OF.get(k, k): row[k] for k in _COLUMNS if k in row}
    if "reference_steps" in flat:
        flat["reference_steps"] = tuple(tuple(s) for s in json.loads(flat["reference_steps"]))
    if "window" in flat and isinstance(flat["window"], float) and math.isnan(flat["window"]):
        flat["window"] = None
    if not flat.get("latency_trace"):
        flat.pop("latency_trace", None)
    return flat


def run_id(row: Mapping[str, Any], latency: tuple[float, ...] = ()) -> str:
    """The stable id of a run: a hash of its configuration (the actuator's name left out, its values
    in; a replayed latency trace by its values, not its path)."""
    cfg = {k: row[k] for k in sorted(row) if k in _COLUMNS and k not in ("actuator", "latency_trace")}
    text = json.dumps(cfg, sort_keys=True, allow_nan=True)
    if latency:
        text += json.dumps(list(latency), allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()[:20]


@dataclass(frozen=True)
class Axis:
    """One swept name: ``values`` (a grid axis) or ``lo``/``hi`` (a hypercube range, ``log`` for a
    geometric scale). ``source`` says where it was given, for the messages."""

    name: str
    source: str
    values: tuple[Any, ...] = ()
    lo: float = math.nan
    hi: float = math.nan
    log: bool = False


@dataclass(frozen=True)
class Spec:
    base: dict[str, Any] = field(default_factory=dict)
    grid: tuple[Axis, ...] = ()
    lhs: tuple[Axis, ...] = ()
    samples: int = 0
    lhs_seed: int = 0
    base_source: dict[str, str] = field(default_factory=dict)

    @property
    def axes(self) -> tuple[Axis, ...]:
        return self.grid + self.lhs

    def merged(self, other: Spec) -> Spec:
        """This spec with ``other``'s values on top (options over a file)."""
        grid = {a.name: a for a in self.grid} | {a.name: a for a in other.grid}
        lhs = {a.name: a for a in self.lhs} | {a.name: a for a in other.lhs}
        return Spec(
            base=self.base | other.base,
            grid=tuple(grid.values()),
            lhs=tuple(lhs.values()),
            samples=other.samples or self.samples,
            lhs_seed=other.lhs_seed or self.lhs_seed,
            base_source=self.base_source | other.base_source,
        )

    def to_json(self) -> dict[str, Any]:
        """The spec as written to a sweep's sweep.json."""
        return {
            "base": self.base,
            "grid": {a.name: list(a.values) for a in self.grid},
            "lhs": {
                "samples": self.samples,
                "seed": self.lhs_seed,
                "ranges": {a.name: {"lo": a.lo, "hi": a.hi, "log": a.log} for a in self.lhs},
            },
        }


def _check_name(name: str, source: str) -> None:
    known = flat_names()
    if name not in known:
        raise SpecError(f"{source}: unknown sweep parameter {name!r} (known: {', '.join(sorted(known))})")


def _number(text: str, source: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise SpecError(f"{source}: not a number: {text!r}") from None


def _series(name: str, start: float, stop: float, num: Any, log: bool, source: str) -> tuple[Any, ...]:
    if isinstance(num, bool) or not isinstance(num, int | float) or not float(num).is_integer() or num < 1:
        raise SpecError(f"{source}: the number of values must be an integer >= 1, got {num!r}")
    if log and not (start > 0 and stop > 0):
        raise SpecError(f"{source}: a log series needs start and stop > 0, got {start:g}, {stop:g}")
    vals = np.geomspace(start, stop, int(num)) if log else np.linspace(start, stop, int(num))
    out = [
        _coerce(name, round(float(v)) if _COLUMNS[COLUMN_OF.get(name, name)] is int else float(v), source)
        for v in vals
    ]
    return tuple(dict.fromkeys(out))


def parse_axis(text: str, kind: str) -> Axis:
    """An option's axis: ``NAME=V1,V2,...`` or ``NAME=START:STOP:NUM[:log]`` (``kind`` "grid"),
    ``NAME=LO:HI[:log]`` ("lhs")."""
    if "=" not in text:
        raise SpecError(f"--{kind} {text}: expected NAME=VALUES")
    name, rhs = (s.strip() for s in text.split("=", 1))
    source = f"--{kind} {name}"
    _check_name(name, source)
    parts = rhs.split(":")
    log = parts[-1] == "log"
    if log:
        parts = parts[:-1]
    if kind == "lhs":
        if len(parts) != 2:
            raise SpecError(f"{source}: expected LO:HI or LO:HI:log, got {rhs!r}")
        return _lhs_axis(name, _number(parts[0], source), _number(parts[1], source), log, source)
    if len(parts) == 3:
        if _COLUMNS[COLUMN_OF.get(name, name)] not in (int, float):
            raise SpecError(f"{source}: START:STOP:NUM needs a numeric parameter, {name} is not")
        num = _number(parts[2], source)
        values = _series(name, _number(parts[0], source), _number(parts[1], source), num, log, source)
        return Axis(name, source, values=values)
    if len(parts) != 1 or log:
        raise SpecError(f"{source}: expected V1,V2,... or START:STOP:NUM[:log], got {rhs!r}")
    return Axis(name, source, values=tuple(_coerce(name, v.strip(), source) for v in rhs.split(",")))


def parse_set(text: str) -> tuple[str, Any]:
    """``--set NAME=VALUE``: a value every run shares."""
    if "=" not in text:
        raise SpecError(f"--set {text}: expected NAME=VALUE")
    name, value = (s.strip() for s in text.split("=", 1))
    source = f"--set {name}"
    _check_name(name, source)
    return name, _coerce(name, value, source)


def _lhs_axis(name: str, lo: float, hi: float, log: bool, source: str) -> Axis:
    if _COLUMNS[COLUMN_OF.get(name, name)] not in (int, float):
        raise SpecError(f"{source}: a Latin hypercube range needs a numeric parameter, {name} is not")
    if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
        raise SpecError(f"{source}: the range must be finite with LO <= HI, got [{lo:g}, {hi:g}]")
    if log and not lo > 0:
        raise SpecError(f"{source}: a log range needs LO > 0, got {lo:g}")
    return Axis(name, source, lo=lo, hi=hi, log=log)


def spec_from_mapping(d: Mapping[str, Any], where: str) -> Spec:
    """A spec from a file's mapping (see the module docstring); unknown keys are refused."""
    extra = set(d) - {"base", "grid", "lhs"}
    if extra:
        raise SpecError(f"{where}: unknown section(s) {', '.join(sorted(extra))} (known: base, grid, lhs)")
    base: dict[str, Any] = {}
    base_source: dict[str, str] = {}
    for name, value in (d.get("base") or {}).items():
        source = f"{where}: base.{name}"
        _check_name(name, source)
        base[name] = _coerce(name, value, source)
        base_source[name] = source
    grid: list[Axis] = []
    for name, value in (d.get("grid") or {}).items():
        source = f"{where}: grid.{name}"
        _check_name(name, source)
        if isinstance(value, Mapping):
            unknown = set(value) - {"start", "stop", "num", "log"}
            if unknown or not {"start", "stop", "num"} <= set(value):
                raise SpecError(f"{source}: a series is start, stop, num (and log), got {dict(value)}")
            lo, hi = _number(str(value["start"]), source), _number(str(value["stop"]), source)
            values = _series(name, lo, hi, value["num"], bool(value.get("log", False)), source)
        else:
            items = value if isinstance(value, list) else [value]
            values = tuple(_coerce(name, v, source) for v in items)
        if not values:
            raise SpecError(f"{source}: no values")
        grid.append(Axis(name, source, values=values))
    lhs_d = d.get("lhs") or {}
    unknown = set(lhs_d) - {"samples", "seed", "ranges"}
    if unknown:
        raise SpecError(
            f"{where}: lhs: unknown key(s) {', '.join(sorted(unknown))} (known: samples, seed, ranges)"
        )
    lhs: list[Axis] = []
    for name, value in (lhs_d.get("ranges") or {}).items():
        source = f"{where}: lhs.ranges.{name}"
        _check_name(name, source)
        if isinstance(value, Mapping):
            r_lo, r_hi, log = value.get("lo"), value.get("hi"), bool(value.get("log", False))
        elif isinstance(value, list) and len(value) == 2:
            r_lo, r_hi, log = value[0], value[1], False
        else:
            raise SpecError(f"{source}: a range is [lo, hi] or lo, hi (and log), got {value!r}")
        lhs.append(_lhs_axis(name, _number(str(r_lo), source), _number(str(r_hi), source), log, source))
    samples = lhs_d.get("samples", 0)
    seed = lhs_d.get("seed", 0)
    for key, v in (("samples", samples), ("seed", seed)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise SpecError(f"{where}: lhs.{key} must be an integer >= 0, got {v!r}")
    return Spec(base, tuple(grid), tuple(lhs), samples, seed, base_source)


def load_spec_file(path: Path) -> Spec:
    """A spec from a YAML (.yaml, .yml) or TOML (.toml) file."""
    import yaml

    text = path.read_text()
    try:
        if path.suffix == ".toml":
            data: Any = tomllib.loads(text)
        elif path.suffix in (".yaml", ".yml"):
            data = yaml.safe_load(text) or {}
        else:
            raise SpecError(f"{path}: a sweep file is .yaml, .yml or .toml")
    except (tomllib.TOMLDecodeError, yaml.YAMLError) as exc:
        raise SpecError(f"{path}: not valid {path.suffix[1:].upper()}: {exc}") from None
    if not isinstance(data, Mapping):
        raise SpecError(f"{path}: expected a mapping with base, grid and lhs")
    return spec_from_mapping(data, path.name)


def _lhs_points(spec: Spec) -> list[dict[str, Any]]:
    if not spec.lhs:
        return [{}]
    if spec.samples < 1:
        raise SpecError(f"{spec.lhs[0].source}: a Latin hypercube needs --samples N >= 1")
    from scipy.stats import qmc  # type: ignore[import-untyped]

    unit = qmc.LatinHypercube(d=len(spec.lhs), rng=np.random.default_rng(spec.lhs_seed)).random(spec.samples)
    out: list[dict[str, Any]] = []
    for row in unit:
        point: dict[str, Any] = {}
        for a, u in zip(spec.lhs, row, strict=True):
            v = (
                math.exp(math.log(a.lo) + u * (math.log(a.hi) - math.log(a.lo)))
                if a.log
                else a.lo + u * (a.hi - a.lo)
            )
            point[a.name] = _coerce(
                a.name, round(v) if _COLUMNS[COLUMN_OF.get(a.name, a.name)] is int else v, a.source
            )
        out.append(point)
    return out


@dataclass(frozen=True)
class Point:
    """One run of a sweep: its configuration row (every column of config_columns()) and id."""

    run_id: str
    row: dict[str, Any]


def _source_of(param: str | None, spec: Spec, swept: Mapping[str, Any]) -> str:
    """Where the value that ParameterError ``param`` names came from."""
    if param is None:
        return ""
    act = {f.name for f in fields(ActuatorParams)}
    names = [param, f"act_{param}"] if param in act else [param]
    for a in spec.axes:
        if a.name in names:
            return a.source
    for n in names:
        if n in spec.base_source:
            return spec.base_source[n]
    if param in act and "actuator" in swept:
        return next(a.source for a in spec.axes if a.name == "actuator")
    return ""


def _describe(swept: Mapping[str, Any]) -> str:
    return ", ".join(f"{k}={v}" for k, v in swept.items())


def check_axes(axes: Iterable[Axis]) -> None:
    """A name is swept once (a second --grid of the same name would be a second product axis)."""
    seen: dict[str, str] = {}
    for a in axes:
        if a.name in seen:
            raise SpecError(f"{a.source}: {a.name} is swept twice (also by {seen[a.name]})")
        seen[a.name] = a.source


def expand(spec: Spec, *, check_tuning: bool = True, build: Path | None = None) -> list[Point]:
    """Every run of the spec, validated, without repeats (in grid-then-hypercube order); a swept
    name overrides the same name in ``base``. Raises SpecError on the first bad value, before
    anything runs."""
    check_axes(spec.axes)
    grid_values = [a.values for a in spec.grid]
    n = math.prod(len(v) for v in grid_values) * (max(1, spec.samples) if spec.lhs else 1)
    if n > RUNS_MAX:
        raise SpecError(f"the sweep asks for {n} runs, more than {RUNS_MAX}")
    lhs = _lhs_points(spec)
    points: dict[str, Point] = {}
    tunings: dict[tuple[Any, ...], tuple[str, Mapping[str, Any], Scenario]] = {}
    for combo in itertools.product(*grid_values):
        for lp in lhs:
            swept = dict(zip((a.name for a in spec.grid), combo, strict=True)) | lp
            flat = dict(spec.base) | swept
            try:
                sc, m = from_flat(
                    row_to_flat({COLUMN_OF.get(k, k): _coerce(k, v, "") for k, v in flat.items()})
                )
                check_for_kernel(sc)
                m.window_tau(sc)
            except SpecError:
                raise
            except ParameterError as exc:
                src = _source_of(exc.param, spec, swept)
                where = src or (f"the run {_describe(swept)}" if swept else "the sweep's base values")
                raise SpecError(f"{where}: {exc}") from None
            row = {COLUMN_OF.get(k, k): _coerce(k, v, "") for k, v in to_flat(sc, m).items()}
            row["actuator"] = str(flat.get("actuator", "magnetic"))
            row["latency_trace"] = str(flat.get("latency_trace", "") or "")
            rid = run_id(row, sc.timing.latency_tau if row["latency_trace"] else ())
            points.setdefault(rid, Point(rid, row))
            key = (sc.controller, sc.numeric, tuple(sorted(sc.tuning.items())))
            tunings.setdefault(key, (rid, swept, sc))
    if check_tuning:
        _check_tunings(tunings.values(), spec, build)
    return list(points.values())


def _check_tunings(
    cases: Iterable[tuple[str, Mapping[str, Any], Scenario]], spec: Spec, build: Path | None
) -> None:
    """The firmware's gear_ctrl_init accepts each distinct tuning: a one-sample run through the
    kernel (which calls it first, as every run does) before the sweep starts."""
    probe = Measure(lyapunov=False)
    for _, swept, sc in cases:
        if not sc.tuning:
            continue
        short = replace(sc, duration=SAMPLE_TIME, engage=0.0, reference_steps=())
        try:
            kernel(sc.numeric, build).run(short, probe)
        except ParameterError as exc:
            keys = [k for k in sc.tuning if any(a.name == k for a in spec.axes) or k in spec.base]
            src = next((_source_of(k, spec, swept) for k in keys), "") or "the tuning"
            ranges = "firmware/core/gear_gpc.h" if sc.controller == "gpc" else "firmware/core/gear_smc.h"
            vals = ", ".join(f"{k}={v:g}" for k, v in sc.tuning.items())
            raise SpecError(
                f"{src}: the firmware's gear_ctrl_init refuses the {sc.controller} tuning {vals} "
                f"({exc}; the ranges are stated in {ranges})"
            ) from None


def paper_value(name: str, actuator: str = "magnetic") -> Any:
    """The value of ``name`` in the paper's scenario (the default Scenario; the tuning is the
    firmware's default; an actuator field is the preset's)."""
    if name.startswith("act_"):
        return getattr(ActuatorParams.preset(actuator if actuator in PRESETS else "magnetic"), name[4:])
    from sil.batch import TUNING_KEYS

    if name in TUNING_KEYS:
        from sil.core import TUNING_FIELDS, Core

        part, fld = TUNING_FIELDS[name]
        return float(getattr(getattr(Core("float").default_config(), part), fld))
    flat = to_flat(Scenario(), Measure())
    return flat.get(name)
