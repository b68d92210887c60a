"""The batch closed-loop kernel (batch/gear_batch.c) from Python: one scenario per call, figures back.

``run(Scenario(...))`` runs one closed-loop scenario (sil.scenario.Scenario) of the rig in C (the
plant, the actuator, a timing model and the firmware core unchanged: libgear_batch_{float,fixed}.so
of the CMake build) and returns a :class:`RunResult`: the figures of the last window (the largest
Lyapunov exponent by Benettin's method on the whole loop state, orbit size, u RMS and peak, share of
saturated samples) and the counts of lost frames and timeouts, optionally the per-sample trace as a
``sil.analysis.trace.Trace``. What is measured, and over which window, is a :class:`Measure`. The
kernel repeats sil/loop.py's ``OfflineLoop`` operation for operation, so without jitter and loss a
run is that loop's lock-step scenario bit for bit (tests/test_batch_kernel.py).

For sweeps (Dask workers, threads): a call holds no lock while it runs (ctypes releases the GIL;
the kernel's only shared state is the mutex around gear_ctrl_init), every call has its own
workspace, ``Scenario``, ``Measure`` and ``RunResult`` are plain picklable values, and the
libraries are loaded once per process. :func:`from_flat` / :func:`to_flat` map a flat
``{name: value}`` record (a grid point, a Parquet row) to a validated scenario and measure and back;
a bad name or value raises sil.errors.ParameterError naming it and its range, before anything runs.

Time: tau units; one tau runs in 1 s on the rig (a sample of 0.01 tau is 10 ms), so a latency of
L microseconds is an arrival offset of L * 1e-6 tau.
"""

from __future__ import annotations

import ctypes as C
import functools
import math
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sil.analysis.trace import Trace
from sil.core import TUNING_INTEGERS, build_dir
from sil.errors import ParameterError, check_range
from sil.model.actuator import PRESETS, ActuatorParams
from sil.model.plant import SAMPLE_TIME, GearParams, IntegratorConfig
from sil.scenario import CONTROLLERS, JITTERS, NUMERICS, Scenario, Timing

ROOT = Path(__file__).resolve().parents[1]
#: The controller tuning the kernel takes (a subset of sil.core.TUNING_FIELDS: no constraints).
TUNING_KEYS = ("gpc_d", "gpc_lambda", "gpc_x_gain", "smc_k", "smc_phi")
_EINVAL, _ECTRL, _EDIVERGED, _EMODEL, _EOVERFLOW = 32, 33, 34, 35, 36
_STATUS = {0: "ok", -_EDIVERGED: "diverged"}
#: The kernel's compile-time limits (batch/gear_batch.h).
PIECES_MAX = 64
REFERENCE_STEPS_MAX = 8
GPC_D_MAX = 4
FloatArray = NDArray[np.float64]


class BatchError(RuntimeError):
    """The kernel is missing or mismatched, or a run stopped on an error of the model."""


@dataclass(frozen=True)
class Measure:
    """What a run measures, over its last window: ``window`` tau (None: from max(engage, duration - 500)
    to the end, the whole run when the controller is never engaged); the largest Lyapunov exponent
    (``lyapunov``; Benettin aligned ``lyap_align`` tau before the window, d0 = ``lyap_d0``, renormalised
    every ``lyap_renorm`` tau, as sil.loop.exponent_window)."""

    window: float | None = None
    lyapunov: bool = True
    lyap_align: float = 50.0
    lyap_d0: float = 1e-3
    lyap_renorm: float = 1.0

    def __post_init__(self) -> None:
        if self.window is not None:
            check_range("window", self.window, SAMPLE_TIME, 1e6)
        check_range("lyap_align", self.lyap_align, 0.0, 1e6)
        check_range("lyap_d0", self.lyap_d0, 1e-12, 1.0)
        check_range("lyap_renorm", self.lyap_renorm, SAMPLE_TIME, 1e3)

    def window_tau(self, sc: Scenario) -> float:
        if self.window is not None:
            if self.window > sc.duration:
                raise ParameterError(
                    f"window must be at most the duration {sc.duration}, got {self.window}", "window"
                )
            return self.window
        start = max(sc.engage, sc.duration - 500.0)
        return sc.duration - start if sc.duration - start >= SAMPLE_TIME else sc.duration


def check_for_kernel(sc: Scenario) -> None:
    """The scenario within the kernel's compile-time limits and the tuning it takes."""
    if sc.actuator.pieces > PIECES_MAX:
        raise ParameterError(
            f"pieces must be in [1, {PIECES_MAX}] for the batch kernel, got {sc.actuator.pieces}", "pieces"
        )
    if sc.actuator.delay + sc.timing.offset_max > 10.1:
        raise ParameterError(
            "delay + offset_max must be at most 10.1 tau (the kernel's command queue)", "delay"
        )
    if len(sc.reference_steps) > REFERENCE_STEPS_MAX:
        raise ParameterError(
            f"reference_steps must hold at most {REFERENCE_STEPS_MAX} steps, got {len(sc.reference_steps)}",
            "reference_steps",
        )
    for key, value in sc.tuning.items():
        if key not in TUNING_KEYS:
            raise ParameterError(
                f"the batch kernel takes the tuning {', '.join(TUNING_KEYS)}, not {key!r}", key
            )
        if key == "gpc_d" and not 0 <= value <= GPC_D_MAX:
            raise ParameterError(
                f"gpc_d must be in [0, {GPC_D_MAX}] for the batch kernel, got {value!r}", key
            )


# ---- flat records (sweep grids, Parquet rows) ----


def to_flat(sc: Scenario, measure: Measure | None = None) -> dict[str, Any]:
    """One flat record: every field by name (actuator fields as act_<name>, plant and timing fields by
    their own names, tuning keys, the measure's), so that from_flat(to_flat(s, m)) == (s, m)."""
    m = measure or Measure()
    out: dict[str, Any] = {
        "controller": sc.controller,
        "numeric": sc.numeric,
        "x0": sc.x0,
        "y0": sc.y0,
        "engage": sc.engage,
        "duration": sc.duration,
        "reference": sc.reference,
        "reference_steps": sc.reference_steps,
        "method": sc.integrator.method,
        "substeps": sc.integrator.substeps,
        "h": sc.integrator.h,
    }
    out.update(asdict(m))
    out.update(asdict(sc.plant))
    out.update({f"act_{k}": v for k, v in asdict(sc.actuator).items()})
    t = asdict(sc.timing)
    t.pop("latency_tau")
    out.update(t)
    out.update({k: sc.tuning.get(k, math.nan) for k in TUNING_KEYS})
    return out


def flat_names() -> frozenset[str]:
    """Every name a flat record may hold."""
    return frozenset(to_flat(Scenario())) | {"actuator", "latency_trace"}


def from_flat(rec: Mapping[str, Any]) -> tuple[Scenario, Measure]:
    """A scenario and measure from a flat record: any subset of to_flat()'s names, plus ``actuator``
    (a preset name of sil.model.actuator.PRESETS, overridden by act_<name> entries) and
    ``latency_trace`` (the path of a trace.csv whose latency_us column is replayed). Tuning values
    that are NaN or None mean the firmware's default. Unknown names are refused."""
    rec = dict(rec)
    known = flat_names()
    for key in rec:
        if key not in known:
            raise ParameterError(
                f"unknown scenario parameter {key!r} (known: {', '.join(sorted(known))})", key
            )
    act_over = {k[4:]: rec.pop(k) for k in list(rec) if k.startswith("act_")}
    actuator = ActuatorParams.preset(rec.pop("actuator", "magnetic"), **act_over)
    plant = GearParams(**{f.name: rec.pop(f.name) for f in fields(GearParams) if f.name in rec})
    integ = IntegratorConfig(**{k: rec.pop(k) for k in ("method", "h", "substeps") if k in rec})
    tkeys = {f.name for f in fields(Timing)} - {"latency_tau"}
    tvals = {k: rec.pop(k) for k in list(rec) if k in tkeys}
    trace_path = rec.pop("latency_trace", None)
    timing = Timing.from_trace_csv(Path(trace_path), **tvals) if trace_path else Timing(**tvals)
    mvals = {k: rec.pop(k) for k in [f.name for f in fields(Measure)] if k in rec}
    tuning: dict[str, float] = {}
    for k in TUNING_KEYS:
        v = rec.pop(k, None)
        if v is not None and not (isinstance(v, float) and math.isnan(v)):
            tuning[k] = int(v) if k in TUNING_INTEGERS and float(v).is_integer() else v
    if "reference_steps" in rec:
        rec["reference_steps"] = tuple(tuple(s) for s in rec["reference_steps"])
    sc = Scenario(plant=plant, integrator=integ, actuator=actuator, timing=timing, tuning=tuning, **rec)
    return sc, Measure(**mvals)


# ---- the library ----


class _ActCfg(C.Structure):
    _fields_ = [
        ("dynamics", C.c_uint32),
        ("pieces", C.c_uint32),
        ("delay", C.c_double),
        ("bandwidth_hz", C.c_double),
        ("rate_limit", C.c_double),
        ("u_max", C.c_double),
        ("frame_lsb", C.c_double),
        ("dac_lsb", C.c_double),
        ("natural_hz", C.c_double),
        ("damping", C.c_double),
        ("deadband", C.c_double),
        ("hysteresis", C.c_double),
    ]


class _TimingCfg(C.Structure):
    _fields_ = [
        ("jitter", C.c_uint32),
        ("latency_n", C.c_uint32),
        ("latency_start", C.c_uint32),
        ("state_timeout_ticks", C.c_uint16),
        ("state_resume_frames", C.c_uint16),
        ("apply_offset", C.c_double),
        ("jitter_tau", C.c_double),
        ("offset_max_tau", C.c_double),
        ("p_loss_torque", C.c_double),
        ("p_loss_state", C.c_double),
        ("seed", C.c_uint64),
        ("latency_tau", C.POINTER(C.c_double)),
    ]


class _Cfg(C.Structure):
    _fields_ = [
        *((n, C.c_double) for n in ("eps", "f_m", "omega_e", "mu", "phi_e", "f_e", "x0", "y0")),
        ("method", C.c_uint32),
        ("substeps", C.c_uint32),
        ("h", C.c_double),
        ("controller", C.c_uint32),
        ("gpc_d", C.c_int32),
        *((n, C.c_double) for n in ("gpc_lambda", "gpc_x_gain", "smc_k", "smc_phi")),
        *((n, C.c_double) for n in ("engage_tau", "duration_tau", "reference")),
        ("ref_steps", C.c_uint32),
        ("ref_step_tau", C.c_double * 8),
        ("ref_step_w", C.c_double * 8),
        ("act", _ActCfg),
        ("timing", _TimingCfg),
        ("lyapunov", C.c_uint32),
        *((n, C.c_double) for n in ("window_tau", "lyap_align_tau", "lyap_d0", "lyap_renorm_tau")),
    ]


_P = C.POINTER(C.c_double)


class _TraceOut(C.Structure):
    _fields_ = [
        *((n, _P) for n in ("x", "y", "u_cmd", "u_applied", "arrival", "lyap_running")),
        ("lyap_running_cap", C.c_uint32),
        ("lyap_running_n", C.c_uint32),
    ]


_RESULT_COUNTS = ("torque_lost", "state_lost", "state_rejected", "timeouts", "ctrl_faults")


class _Result(C.Structure):
    _fields_ = [
        ("status", C.c_int32),
        ("bad_field", C.c_int32),
        ("samples", C.c_uint32),
        ("window_samples", C.c_uint32),
        ("lyapunov", C.c_double),
        ("lyap_tau", C.c_double),
        ("lyap_renorms", C.c_uint32),
        ("lyap_restarts", C.c_uint32),
        *(
            (n, C.c_double)
            for n in (
                "x_half_pp",
                "y_half_pp",
                "x_mean",
                "y_mean",
                "u_cmd_rms",
                "u_cmd_peak",
                "u_applied_rms",
                "u_applied_peak",
                "saturated_share",
            )
        ),
        *((n, C.c_uint32) for n in ("saturated_samples", "fw_saturated_samples", "act_saturated_samples")),
        *((n, C.c_uint32) for n in _RESULT_COUNTS),
    ]


def figure_types() -> dict[str, type]:
    """The names of :class:`RunResult`'s figures, each with its type (int: counts, float: figures), in
    the order of gear_batch_result_t: the columns of a sweep's results."""
    out: dict[str, type] = {f[0]: int if f[1] is C.c_uint32 else float for f in _Result._fields_[2:]}
    out["lyap_spread"] = float
    return out


@functools.cache
def _check_contract() -> None:
    """The kernel's frame constants (1e-5 per count, x/y in +-5, torque in +-4) are the DBC's."""
    from sil.contract.hot import HotCodec

    c = HotCodec()
    tq = c.torque.signals["Torque"]
    x, y = c.state.signals["X"], c.state.signals["Y"]
    want = (1e-5, 1e-5, 1e-5, 1e-5, 500_000, 500_000, 400_000)
    got = (c.x_scale, c.y_scale, c.reference_scale, c.u_scale, x.raw_max, y.raw_max, tq.raw_max)
    if got != want or -x.raw_min != x.raw_max or -tq.raw_min != tq.raw_max:
        raise BatchError(f"the DBC's state/torque scales and ranges {got} are not the kernel's {want}")


class Kernel:
    """One numeric build of the kernel (libgear_batch_<numeric>.so); use :func:`kernel` to share it."""

    def __init__(self, numeric: str = "float", build: Path | None = None) -> None:
        if numeric not in NUMERICS:
            raise ParameterError(f"numeric must be one of {', '.join(NUMERICS)}, got {numeric!r}")
        path = (build or build_dir()) / "batch" / f"libgear_batch_{numeric}.so"
        if not path.exists():
            raise BatchError(f"{path} not found: build it first (./gear build, or set GEAR_BUILD)")
        _check_contract()
        lib = C.CDLL(str(path))
        self.path = path
        self.numeric = numeric
        lib.gear_batch_abi.restype = C.c_uint32
        lib.gear_batch_abi.argtypes = [C.c_uint]
        if bool(lib.gear_batch_abi(0) & 1) != (numeric == "fixed"):
            raise BatchError(f"{path}: its core is not the {numeric} build")
        for what, cls in ((1, _Cfg), (2, _Result), (3, _TraceOut), (4, _ActCfg), (5, _TimingCfg)):
            if C.sizeof(cls) != lib.gear_batch_abi(what):
                raise BatchError(
                    f"{path}: struct mirror {cls.__name__} is {C.sizeof(cls)} bytes, C says "
                    f"{lib.gear_batch_abi(what)}: sil/batch.py is out of date with batch/gear_batch.h"
                )
        lib.gear_batch_work_size.restype = C.c_uint32
        lib.gear_batch_default_cfg.argtypes = [C.POINTER(_Cfg)]
        lib.gear_batch_default_cfg.restype = None
        lib.gear_batch_run.argtypes = [C.POINTER(_Cfg), C.c_void_p, C.POINTER(_TraceOut), C.POINTER(_Result)]
        lib.gear_batch_run.restype = C.c_int
        lib.gear_batch_field_name.argtypes = [C.c_int32]
        lib.gear_batch_field_name.restype = C.c_char_p
        lib.gear_batch_uniform.argtypes = [C.c_uint64, C.c_uint32, C.c_uint32]
        lib.gear_batch_uniform.restype = C.c_double
        lib.gear_batch_hypot.argtypes = [C.c_double, C.c_double]
        lib.gear_batch_hypot.restype = C.c_double
        self.lib = lib
        self._work_doubles = (lib.gear_batch_work_size() + 7) // 8

    def _cfg(self, sc: Scenario, m: Measure) -> tuple[_Cfg, Any]:
        check_for_kernel(sc)
        c = _Cfg()
        self.lib.gear_batch_default_cfg(C.byref(c))
        p = sc.plant
        for name in ("eps", "f_m", "omega_e", "mu", "phi_e", "f_e"):
            setattr(c, name, float(getattr(p, name)))
        c.x0, c.y0 = sc.x0, sc.y0
        c.method = 0 if sc.integrator.method == "rk4" else 1
        c.substeps = sc.integrator.substeps
        c.h = sc.integrator.h
        c.controller = CONTROLLERS[sc.controller]
        t = sc.tuning
        c.gpc_d = int(t["gpc_d"]) if "gpc_d" in t else -1
        for key in ("gpc_lambda", "gpc_x_gain", "smc_k", "smc_phi"):
            setattr(c, key, float(t[key]) if key in t else math.nan)
        c.engage_tau, c.duration_tau, c.reference = sc.engage, sc.duration, sc.reference
        c.ref_steps = len(sc.reference_steps)
        for i, (t_step, w_step) in enumerate(sc.reference_steps):
            c.ref_step_tau[i], c.ref_step_w[i] = t_step, w_step
        a = sc.actuator
        c.act.dynamics = 0 if a.dynamics == "first_order" else 1
        c.act.pieces = a.pieces
        for name in (
            "delay",
            "bandwidth_hz",
            "rate_limit",
            "u_max",
            "frame_lsb",
            "dac_lsb",
            "natural_hz",
            "damping",
            "deadband",
            "hysteresis",
        ):
            setattr(c.act, name, float(getattr(a, name)))
        tm = sc.timing
        c.timing.jitter = JITTERS[tm.jitter]
        c.timing.state_timeout_ticks = tm.state_timeout_ticks
        c.timing.state_resume_frames = tm.state_resume_frames
        c.timing.apply_offset = tm.apply_offset
        c.timing.jitter_tau = tm.jitter_tau
        c.timing.offset_max_tau = tm.offset_max
        c.timing.p_loss_torque = tm.p_loss_torque
        c.timing.p_loss_state = tm.p_loss_state
        c.timing.seed = tm.seed
        keep: Any = None
        if tm.jitter == "trace":
            keep = (C.c_double * len(tm.latency_tau))(*tm.latency_tau)
            c.timing.latency_tau = C.cast(keep, _P)
            c.timing.latency_n = len(tm.latency_tau)
            c.timing.latency_start = tm.latency_start % len(tm.latency_tau)
        c.lyapunov = 1 if m.lyapunov else 0
        c.window_tau, c.lyap_align_tau = m.window_tau(sc), m.lyap_align
        c.lyap_d0, c.lyap_renorm_tau = m.lyap_d0, m.lyap_renorm
        return c, keep

    def run(self, sc: Scenario, measure: Measure | None = None, *, trace: bool = False) -> RunResult:
        """Run one scenario (its numeric must be this kernel's)."""
        if sc.numeric != self.numeric:
            raise ParameterError(f"scenario numeric {sc.numeric!r} on the {self.numeric} kernel", "numeric")
        m = measure or Measure()
        cfg, keep = self._cfg(sc, m)
        return self._run_cfg(cfg, keep, sc, m, trace=trace)

    def _run_cfg(self, cfg: _Cfg, keep: Any, sc: Scenario, m: Measure, *, trace: bool = False) -> RunResult:
        n = sc.samples
        work = (C.c_double * self._work_doubles)()
        res = _Result()
        n_run = max(1, int(math.ceil(min(m.window_tau(sc), sc.duration) / m.lyap_renorm)) + 2)
        running = np.full(n_run, np.nan)
        cols = {k: np.full(n, np.nan) for k in ("x", "y", "u_cmd", "u_applied", "arrival")} if trace else {}
        tr = _TraceOut()
        for k, arr in cols.items():
            setattr(tr, k, arr.ctypes.data_as(_P))
        tr.lyap_running = running.ctypes.data_as(_P)
        tr.lyap_running_cap = n_run
        self.lib.gear_batch_run(C.byref(cfg), work, C.byref(tr), C.byref(res))
        del keep
        status = res.status
        if status == -_EINVAL:
            name = self.lib.gear_batch_field_name(res.bad_field).decode()
            raise ParameterError(f"{name} is out of the batch kernel's range")
        if status == -_ECTRL:
            raise ParameterError(f"the controller refused its tuning {dict(sc.tuning)} (gear_ctrl_init)")
        if status not in _STATUS:
            raise BatchError(f"the kernel stopped at sample {res.samples} with error {status}")
        run_vals = running[: tr.lyap_running_n]
        figures: dict[str, float | int] = {f[0]: getattr(res, f[0]) for f in _Result._fields_[2:]}
        figures["lyap_spread"] = (
            float(np.std(run_vals[len(run_vals) // 2 :])) if len(run_vals) > 4 else math.nan
        )
        out_trace = None
        if trace:
            n_out = res.samples
            tau = np.arange(n_out) * SAMPLE_TIME
            out_trace = Trace(
                tau,
                cols["x"][:n_out],
                cols["y"][:n_out],
                cols["u_cmd"][:n_out],
                cols["u_applied"][:n_out],
                cols["arrival"][:n_out] * 1e6,  # tau -> microseconds on the rig
            )
        return RunResult(status=_STATUS[status], figures=figures, trace=out_trace)


@functools.cache
def _kernel(numeric: str, build: str) -> Kernel:
    return Kernel(numeric, Path(build))


def kernel(numeric: str = "float", build: Path | None = None) -> Kernel:
    """The process's kernel of this numeric build (loaded once)."""
    return _kernel(numeric, str(build or build_dir()))


@dataclass
class RunResult:
    """The figures of one run (see gear_batch_result_t in batch/gear_batch.h) and its optional trace.

    ``status``: ``ok`` or ``diverged`` (the plant left |x|, |y| < 1e6; figures up to there).
    ``figures``: lyapunov (per tau, NaN when not computed), lyap_tau, lyap_renorms, lyap_restarts,
    lyap_spread, x_half_pp, y_half_pp, x_mean, y_mean, u_cmd_rms, u_cmd_peak (the torque the
    firmware sent), u_applied_rms, u_applied_peak (the actuator's output, mean over each sample),
    saturated_share (window samples where the firmware's output or the actuator's force was at its
    limit) with saturated_samples, fw_saturated_samples, act_saturated_samples; over the whole run:
    torque_lost, state_lost, state_rejected (frames after a loss, rejected by the alive counter),
    timeouts (the state channel went LOST), ctrl_faults; samples, window_samples.
    """

    status: str
    figures: dict[str, float | int]
    trace: Trace | None = None

    def __getitem__(self, key: str) -> float | int:
        return self.figures[key]


def run(
    sc: Scenario, measure: Measure | None = None, *, trace: bool = False, build: Path | None = None
) -> RunResult:
    """Run one scenario on the kernel of its numeric build."""
    return kernel(sc.numeric, build).run(sc, measure, trace=trace)


def run_many(
    scenarios: Iterable[Scenario],
    measure: Measure | None = None,
    *,
    trace: bool = False,
    build: Path | None = None,
) -> list[RunResult]:
    """Run scenarios one after the other (in this thread)."""
    return [run(sc, measure, trace=trace, build=build) for sc in scenarios]


def preset_scenario(actuator: str = "magnetic", **kw: Any) -> Scenario:
    """The paper's scenario with an actuator preset (``magnetic``, ``hydraulic``, ``ideal``)."""
    if actuator not in PRESETS:
        raise ParameterError(f"actuator must be one of {', '.join(PRESETS)}, got {actuator!r}", "actuator")
    return replace(Scenario(**kw), actuator=ActuatorParams.preset(actuator))
