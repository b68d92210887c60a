"""Chaos analysis of the open-loop gear plant: Lyapunov exponent, Poincare section, bifurcation scan.

Method choices (and why)
------------------------
*Largest Lyapunov exponent*: Benettin's two-trajectory method. A reference and a perturbed
trajectory are integrated side by side with the plant's own integrator (``IntegratorConfig``:
explicit Euler at step h, the paper's method, or RK4 with substeps), sample by sample exactly as
``plant.simulate_open_loop`` does. Every ``renorm_tau`` the separation ``d`` is measured, ``log(d/d0)``
is accumulated and the perturbed state is pulled back to distance ``d0`` along the current
separation. The exponent is the accumulated log-growth divided by the measuring time.

- ``d0 = 1e-8``: the attractor has size ~1, so 1e-8 is deep in the linear regime, yet 1e8 times
  the rounding of a state of size 1 (1e-16): the separation carries about 8 good digits.
- ``renorm_tau = 1.0`` (100 samples): the fastest local stretching of eq. (11) is the saddle's
  eigenvalue ~0.33 per tau unit, so between renormalisations ``d`` stays within a factor e^0.33 of
  d0 on the way up (never leaves the linear regime) and, with the damping 2*eps*mu = 0.18, at most
  a factor e^-0.18 below it on the way down (never sinks into rounding). Renormalising costs one
  ``hypot`` per interval, so the short interval is free.
- ``tau_transient = 500`` (~40 excitation periods): the linear damping rate is eps*mu = 0.09 per tau
  unit, so the start-up transient from x(0) = y(0) = 0.01 has decayed by e^-45; the pair runs (and
  renormalises) during the transient too, so the separation has turned into the most unstable
  direction before measuring starts.
- ``tau_measure = 2000`` (~160 excitation periods): the estimate's scatter over initial conditions
  is about +-0.004 (1 sigma, Euler at f_e = 30, 8 starts: 0.047 to 0.060; tests/test_chaos.py),
  well below the exponents away from the threshold (-0.09 at f_e = 20, +0.04 to +0.06 at 30).
  Near the threshold the exponent is close to 0 and longer runs are needed to decide its sign.

*Which integrator*: the results depend on it, and the difference is physics, not noise. With the
paper's explicit Euler at h = 0.01 the chaos at f_e = 30 is sustained (every start tried stays
chaotic). With an accurate integrator (RK4, or Euler at h = 0.001) f_e = 30 has a stable period-2
orbit besides a chaotic saddle: the chaos is transient and almost every start settles on the orbit
after some hundreds of excitation periods (from the paper's start, RK4 with 4 substeps, at tau ~
1250). Euler's error acts as a slight negative damping (h*|lambda|^2/2 against eps*mu = 0.09),
which removes that orbit. tests/bench/bench_chaos.py measures both.

*Poincare section*: the state where the excitation phase Omega_e*tau + phi_e is a whole multiple
of 2*pi, i.e. at tau = k * 2*pi/Omega_e for the paper's phi_e = 0. 2*pi/0.5 = 12.566... is not a
whole number of 0.01 samples, so at each section time the trajectory is branched off at the last
sample before it and integrated exactly to the section time with the plant's scheme (whole steps,
one shorter last step, like ``plant.integrate``); the sampled trajectory itself is not disturbed.

*Fast paths*: ``plant.integrate`` costs about 200 us per RK4 sample in numpy (array overhead on a
2-vector), i.e. 50 s for one 2500-tau trajectory. This module re-implements the same arithmetic
in ``_euler_step``/``_rk4_step`` on plain Python floats (about 30x faster for one trajectory) and,
unchanged, on numpy arrays (vectorised over many f_e values in a sweep). Tests check both against
``plant.integrate``/``plant.simulate_open_loop`` to 1e-12. The general ``benettin`` takes any
one-sample step function (e.g. a closed loop with a controller) and uses no fast path.
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from queue import Empty
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sil.plant import (
    BACKLASH_K3,
    SAMPLE_TIME,
    GearParams,
    IntegratorConfig,
    ParameterError,
    initial_state,
)

FloatArray = NDArray[np.float64]
#: A one-sample step: (tau at the start of the sample, state) -> state at the end of the sample.
StepFn = Callable[[float, FloatArray], FloatArray]

#: Defaults of the Lyapunov estimate; the module docstring says why.
D0 = 1e-8
RENORM_TAU = 1.0
TAU_TRANSIENT = 500.0
TAU_MEASURE = 2000.0


def _check_positive(name: str, value: float, hi: float = 1e7) -> None:
    if not math.isfinite(value) or not 0.0 < value <= hi:
        raise ParameterError(f"{name} must be a finite number in (0, {hi}], got {value!r}")


def _check_nonneg(name: str, value: float, hi: float = 1e7) -> None:
    if not math.isfinite(value) or not 0.0 <= value <= hi:
        raise ParameterError(f"{name} must be a finite number in [0, {hi}], got {value!r}")


# --------------------------------------------------------------------------------------------
# The plant's arithmetic on floats or arrays (duck-typed: the same code serves both paths)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Coeffs:
    """Coefficients of eq. (11); ``amp`` (eps*f_e*Omega_e**2) may be an array for a sweep."""

    damping: float
    k3: float
    eps: float
    f_m: float
    amp: Any
    omega: float
    phi: float

    @staticmethod
    def of(p: GearParams, f_e: Any = None) -> _Coeffs:
        fe = p.f_e if f_e is None else f_e
        return _Coeffs(p.damping, BACKLASH_K3, p.eps, p.f_m, fe * p.omega_e**2, p.omega_e, p.phi_e)


def _dy(x: Any, y: Any, t: float, co: _Coeffs) -> Any:
    # Same association as plant.rhs: eps*(f_m + f_e*Om^2*cos(.)), with f_e*Om^2 folded into amp.
    forcing = co.eps * (co.f_m + co.amp * math.cos(co.omega * t + co.phi))
    return -co.damping * y + co.k3 * x - co.k3 * (x * x * x) + forcing


def _euler_step(x: Any, y: Any, t: float, dt: float, co: _Coeffs) -> tuple[Any, Any]:
    return x + dt * y, y + dt * _dy(x, y, t, co)


def _rk4_step(x: Any, y: Any, t: float, dt: float, co: _Coeffs) -> tuple[Any, Any]:
    h2 = dt / 2
    k1x, k1y = y, _dy(x, y, t, co)
    x2, y2 = x + h2 * k1x, y + h2 * k1y
    k2x, k2y = y2, _dy(x2, y2, t + h2, co)
    x3, y3 = x + h2 * k2x, y + h2 * k2y
    k3x, k3y = y3, _dy(x3, y3, t + h2, co)
    x4, y4 = x + dt * k3x, y + dt * k3y
    k4x, k4y = y4, _dy(x4, y4, t + dt, co)
    h6 = dt / 6
    return x + h6 * (k1x + 2 * k2x + 2 * k3x + k4x), y + h6 * (k1y + 2 * k2y + 2 * k3y + k4y)


def _integrate(x: Any, y: Any, tau: float, duration: float, co: _Coeffs, cfg: IntegratorConfig) -> tuple:
    """Mirror of ``plant.integrate`` (u = 0): whole steps of cfg.step, then one shorter step."""
    stepper = _rk4_step if cfg.method == "rk4" else _euler_step
    step = cfg.step
    n_full = int(duration / step + 1e-9)
    rest = duration - n_full * step
    t = tau
    for _ in range(n_full):
        x, y = stepper(x, y, t, step, co)
        t += step
    if rest > 1e-12 * step:
        x, y = stepper(x, y, t, rest, co)
    return x, y


def simulate(
    p: GearParams,
    cfg: IntegratorConfig,
    tau_end: float,
    state0: Sequence[float] | None = None,
    sample_time: float = SAMPLE_TIME,
) -> tuple[FloatArray, FloatArray]:
    """Fast equivalent of ``plant.simulate_open_loop``: returns (tau, states of shape (n+1, 2))."""
    _check_positive("tau_end", tau_end)
    _check_positive("sample_time", sample_time, 10.0)
    co = _Coeffs.of(p)
    n = int(round(tau_end / sample_time))
    x0, y0 = initial_state() if state0 is None else state0
    x, y = float(x0), float(y0)
    out = np.empty((n + 1, 2))
    out[0] = x, y
    for k in range(n):
        x, y = _integrate(x, y, k * sample_time, sample_time, co, cfg)
        out[k + 1, 0] = x
        out[k + 1, 1] = y
    return np.arange(n + 1) * sample_time, out


# --------------------------------------------------------------------------------------------
# Benettin, general form: any one-sample step function (open or closed loop)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LyapunovResult:
    """Outcome of a Benettin run: the exponent, its running estimate and the reference's end state."""

    exponent: float
    running: FloatArray  # estimate after each renormalisation of the measuring phase
    tau_measure: float
    final_state: FloatArray


def benettin(
    step_fn: StepFn,
    state0: Sequence[float] | FloatArray,
    *,
    sample_time: float = SAMPLE_TIME,
    tau0: float = 0.0,
    tau_transient: float = TAU_TRANSIENT,
    tau_measure: float = TAU_MEASURE,
    renorm_tau: float = RENORM_TAU,
    d0: float = D0,
    direction: Sequence[float] | None = None,
    dims: Sequence[int] | None = None,
) -> LyapunovResult:
    """Largest Lyapunov exponent of the map ``state -> step_fn(tau, state)`` by Benettin's method.

    ``step_fn(tau, state)`` advances one sample of ``sample_time`` starting at ``tau`` and must be
    a pure function of its arguments (it is called for the reference and, separately, for the
    perturbed state). The state may be longer than the plant's (x, y), e.g. include a controller's
    memory; the separation is measured over the components ``dims`` (default: all) and the whole
    difference vector is rescaled at each renormalisation. ``direction`` is the initial
    perturbation (default: equal parts along ``dims``). Defaults and their reasons: module docstring.
    Returns the exponent per tau unit.
    """
    _check_positive("sample_time", sample_time, 10.0)
    _check_nonneg("tau_transient", tau_transient)
    _check_positive("tau_measure", tau_measure)
    _check_positive("renorm_tau", renorm_tau)
    _check_positive("d0", d0, 1.0)
    ref = np.array(state0, dtype=float)
    if ref.ndim != 1 or not np.all(np.isfinite(ref)):
        raise ParameterError("state0 must be a finite 1-D state vector")
    idx = np.arange(ref.size) if dims is None else np.asarray(dims, dtype=int)
    dvec = np.zeros_like(ref)
    if direction is None:
        dvec[idx] = 1.0
    else:
        dvec[:] = np.asarray(direction, dtype=float)
    norm = float(np.linalg.norm(dvec[idx]))
    if not math.isfinite(norm) or norm == 0.0:
        raise ParameterError("direction must be finite with a non-zero part along dims")
    pert = ref + dvec * (d0 / norm)
    every = max(1, int(round(renorm_tau / sample_time)))
    n_trans = int(round(tau_transient / sample_time / every))
    n_meas = max(1, int(round(tau_measure / sample_time / every)))
    k = 0
    log_sum = 0.0
    running = np.empty(n_meas)
    for block in range(n_trans + n_meas):
        for _ in range(every):
            tau = tau0 + k * sample_time
            ref = step_fn(tau, ref)
            pert = step_fn(tau, pert)
            k += 1
        diff = pert - ref
        d = float(np.linalg.norm(diff[idx]))
        if not math.isfinite(d) or d == 0.0:
            raise ParameterError(f"the separation became {d!r} at tau = {tau0 + k * sample_time}")
        pert = ref + diff * (d0 / d)
        if block >= n_trans:
            m = block - n_trans
            log_sum += math.log(d / d0)
            running[m] = log_sum / ((m + 1) * every * sample_time)
    return LyapunovResult(float(running[-1]), running, n_meas * every * sample_time, ref)


def plant_step_fn(p: GearParams, cfg: IntegratorConfig, sample_time: float = SAMPLE_TIME) -> StepFn:
    """The open-loop plant (u = 0) as a ``benettin`` step function, through ``plant.integrate``."""
    from sil.plant import integrate

    return lambda tau, state: integrate(tau, state, 0.0, sample_time, p, cfg)


# --------------------------------------------------------------------------------------------
# Fast open-loop analysis: one f_e (floats) or many f_e at once (arrays)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Analysis:
    """One open-loop run from the paper's initial state: exponent, section, optional time history."""

    f_e: Any  # float, or array for a sweep
    exponent: Any  # float, or array (one per f_e)
    running: FloatArray  # running estimate per renormalisation (last axis)
    section: FloatArray  # Poincare points, shape (n_points, 2) or (n_points, n_fe, 2)
    tau: FloatArray | None  # sample times of the recorded history (None if not recorded)
    history: FloatArray | None  # shape (n + 1, 2)


def _section_samples(period: float, phase_tau: float, sample_time: float, tau_from: float, n: int) -> list:
    """(sample index, offset) of each section time in [tau_from, n*sample_time)."""
    out = []
    m = max(0, math.ceil((tau_from - phase_tau) / period - 1e-9))
    while True:
        ts = phase_tau + m * period
        if ts >= n * sample_time - 1e-12:
            break
        j = int(ts / sample_time + 1e-9)
        out.append((j, ts - j * sample_time))
        m += 1
    return out


def analyse(
    p: GearParams,
    cfg: IntegratorConfig,
    *,
    tau_transient: float = TAU_TRANSIENT,
    tau_measure: float = TAU_MEASURE,
    renorm_tau: float = RENORM_TAU,
    d0: float = D0,
    f_e: FloatArray | None = None,
    state0: Sequence[float] | None = None,
    sample_time: float = SAMPLE_TIME,
    record: bool = False,
    progress: Callable[[int], None] | None = None,
) -> Analysis:
    """Run the plant (u = 0) from ``state0`` for tau_transient + tau_measure.

    Returns the largest Lyapunov exponent (Benettin, measured after the transient), the Poincare
    section after the transient and, with ``record``, the sampled history (identical to
    ``plant.simulate_open_loop``). With ``f_e`` an array, all values run at once, vectorised, with
    the other parameters from ``p`` (``record`` is then not available); then ``state0`` may hold
    one initial x and y per f_e value (arrays broadcasting against ``f_e``). ``progress(n)`` is called
    with the number of samples done since the previous call.
    """
    _check_nonneg("tau_transient", tau_transient)
    _check_positive("tau_measure", tau_measure)
    _check_positive("renorm_tau", renorm_tau)
    _check_positive("d0", d0, 1.0)
    _check_positive("sample_time", sample_time, 10.0)
    vector = f_e is not None
    if vector:
        fe = np.atleast_1d(np.asarray(f_e, dtype=float))
        for v in fe:  # every value passes the scalar validation
            replace(p, f_e=float(v))
        if record:
            raise ParameterError("record is only available for a single f_e")
    co = _Coeffs.of(p, fe if vector else None)
    every = max(1, int(round(renorm_tau / sample_time)))
    n_trans = int(round(tau_transient / sample_time / every))
    n_meas = max(1, int(round(tau_measure / sample_time / every)))
    n = (n_trans + n_meas) * every
    x0, y0 = initial_state() if state0 is None else state0
    if not (np.all(np.isfinite(x0)) and np.all(np.isfinite(y0))):
        raise ParameterError(f"state0 must be finite, got {state0!r}")
    if vector:
        # Row 0: the reference, row 1: the perturbed trajectory; one column per f_e.
        xs = np.empty((2, fe.size))
        ys = np.empty((2, fe.size))
        xs[:] = np.asarray(x0, dtype=float)
        ys[:] = np.asarray(y0, dtype=float)
        xs[1] += d0 / math.sqrt(2)
        ys[1] += d0 / math.sqrt(2)
    else:
        xr, yr = float(x0), float(y0)
        xp, yp = xr + d0 / math.sqrt(2), yr + d0 / math.sqrt(2)
    sections = _section_samples(
        p.excitation_period, -p.phi_e / p.omega_e, sample_time, n_trans * every * sample_time, n
    )
    sec_iter = iter(sections)
    next_sec = next(sec_iter, None)
    sec_points: list = []
    hist = np.empty((n + 1, 2)) if record else None
    if hist is not None:
        hist[0] = xr, yr
    log_sum: Any = 0.0
    running = np.empty((n_meas,) + ((fe.size,) if vector else ()))
    stepper = _rk4_step if cfg.method == "rk4" else _euler_step
    step = cfg.step
    n_full = int(sample_time / step + 1e-9)
    rest = sample_time - n_full * step
    do_rest = rest > 1e-12 * step
    report_every = 1000
    k = 0
    for block in range(n_trans + n_meas):
        for _ in range(every):
            while next_sec is not None and next_sec[0] == k:
                t0 = k * sample_time
                if vector:
                    sx, sy = _integrate(xs[0], ys[0], t0, next_sec[1], co, cfg)
                    sec_points.append(np.stack([sx, sy], axis=-1))
                else:
                    sec_points.append(_integrate(xr, yr, t0, next_sec[1], co, cfg))
                next_sec = next(sec_iter, None)
            t = k * sample_time
            # Inlined plant.integrate over one sample, for both trajectories.
            if vector:
                for _ in range(n_full):
                    xs, ys = stepper(xs, ys, t, step, co)
                    t += step
                if do_rest:
                    xs, ys = stepper(xs, ys, t, rest, co)
            else:
                for _ in range(n_full):
                    xr, yr = stepper(xr, yr, t, step, co)
                    xp, yp = stepper(xp, yp, t, step, co)
                    t += step
                if do_rest:
                    xr, yr = stepper(xr, yr, t, rest, co)
                    xp, yp = stepper(xp, yp, t, rest, co)
            k += 1
            if hist is not None:
                hist[k, 0] = xr
                hist[k, 1] = yr
            if progress is not None and k % report_every == 0:
                progress(report_every)
        if vector:
            dx, dy = xs[1] - xs[0], ys[1] - ys[0]
            d = np.hypot(dx, dy)
            if not np.all(np.isfinite(d)) or np.any(d == 0.0):
                raise ParameterError(f"the separation became non-finite or zero at tau = {k * sample_time}")
            xs[1] = xs[0] + dx * (d0 / d)
            ys[1] = ys[0] + dy * (d0 / d)
            growth = np.log(d / d0)
        else:
            dx, dy = xp - xr, yp - yr
            d = math.hypot(dx, dy)
            if not math.isfinite(d) or d == 0.0:
                raise ParameterError(f"the separation became {d!r} at tau = {k * sample_time}")
            xp, yp = xr + dx * (d0 / d), yr + dy * (d0 / d)
            growth = math.log(d / d0)
        if block >= n_trans:
            m = block - n_trans
            log_sum = log_sum + growth
            running[m] = log_sum / ((m + 1) * every * sample_time)
    if progress is not None and k % report_every:
        progress(k % report_every)
    exponent = running[-1].copy() if vector else float(running[-1])
    section = np.array(sec_points, dtype=float).reshape(
        (len(sec_points),) + ((fe.size,) if vector else ()) + (2,)
    )
    tau = np.arange(n + 1) * sample_time if record else None
    return Analysis(fe if vector else p.f_e, exponent, running, section, tau, hist)


def largest_lyapunov(
    params: GearParams,
    integ: IntegratorConfig,
    tau_transient: float = TAU_TRANSIENT,
    tau_measure: float = TAU_MEASURE,
    *,
    renorm_tau: float = RENORM_TAU,
    d0: float = D0,
    state0: Sequence[float] | None = None,
    sample_time: float = SAMPLE_TIME,
) -> float:
    """Largest Lyapunov exponent (per tau unit) of the open-loop plant, Benettin's method.

    Same numbers as ``benettin(plant_step_fn(params, integ), ...)`` (tested), on the fast path.
    """
    res = analyse(
        params,
        integ,
        tau_transient=tau_transient,
        tau_measure=tau_measure,
        renorm_tau=renorm_tau,
        d0=d0,
        state0=state0,
        sample_time=sample_time,
    )
    return float(res.exponent)


def cluster_count(points: FloatArray, tol: float = 1e-3) -> int:
    """Number of distinct points in a section: greedy leader clustering, a point within ``tol`` of an
    earlier cluster's first point joins it. A period-n orbit gives n, chaos gives ~ the point count."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    centres: list[FloatArray] = []
    for q in pts:
        if not any(np.hypot(*(q - c)) <= tol for c in centres):
            centres.append(q)
    return len(centres)


# --------------------------------------------------------------------------------------------
# Bifurcation scan over f_e, chunks on a process pool
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Bifurcation:
    f_e: FloatArray  # (n_fe,)
    exponent: FloatArray  # (n_fe,)
    section_x: FloatArray  # (n_points, n_fe): Poincare x after the transient
    section_y: FloatArray


def _scan_chunk(args: tuple) -> tuple[FloatArray, FloatArray]:
    p, cfg, fe, kwargs, progress = args
    res = analyse(p, cfg, f_e=fe, progress=progress, **kwargs)
    return res.exponent, res.section


def bifurcation(
    f_e_values: Sequence[float] | FloatArray,
    p: GearParams | None = None,
    cfg: IntegratorConfig | None = None,
    *,
    tau_transient: float = TAU_TRANSIENT,
    tau_measure: float = TAU_MEASURE,
    jobs: int = 2,
    chunks: int | None = None,
    progress: bool = True,
) -> Bifurcation:
    """Exponent and Poincare section for each f_e, vectorised per chunk, chunks on ``jobs`` processes.

    A tqdm bar counts samples of all chunks (the workers report through a queue).
    """
    from tqdm import tqdm

    p = GearParams() if p is None else p
    cfg = IntegratorConfig() if cfg is None else cfg
    fe = np.asarray(f_e_values, dtype=float)
    if fe.ndim != 1 or fe.size == 0:
        raise ParameterError("f_e values must be a non-empty 1-D sequence")
    if isinstance(jobs, bool) or not isinstance(jobs, int) or not 1 <= jobs <= 256:
        raise ParameterError(f"jobs must be an integer in [1, 256], got {jobs!r}")
    n_chunks = min(fe.size, chunks if chunks is not None else jobs)
    parts = [c for c in np.array_split(fe, n_chunks) if c.size]
    kwargs = {"tau_transient": tau_transient, "tau_measure": tau_measure}
    n_samples = int(round((tau_transient + tau_measure) / SAMPLE_TIME))
    total = n_samples * len(parts)
    show = None if progress else True
    if jobs == 1:
        with tqdm(total=total, unit="sample", disable=show, desc="f_e scan") as bar:
            results = [_scan_chunk((p, cfg, c, kwargs, bar.update)) for c in parts]
    else:
        import multiprocessing as mp

        # fork (explicitly: 3.14 changes the default), so that callers need no __main__ guard and
        # scripts from stdin work. All workers are forked at the first submit, before the tqdm bar
        # (and its monitor thread) exists.
        ctx = mp.get_context("fork")
        with (
            ctx.Manager() as manager,
            ProcessPoolExecutor(max_workers=min(jobs, len(parts)), mp_context=ctx) as pool,
        ):
            queue = manager.Queue()
            futures = [pool.submit(_scan_chunk, (p, cfg, c, kwargs, queue.put)) for c in parts]
            with tqdm(total=total, unit="sample", disable=show, desc="f_e scan") as bar:
                while not all(f.done() for f in futures):
                    try:
                        bar.update(queue.get(timeout=0.2))
                    except Empty:  # no report in the last 0.2 s
                        pass
                results = [f.result() for f in futures]
                while not queue.empty():
                    bar.update(queue.get())
    exps = np.concatenate([r[0] for r in results])
    sec = np.concatenate([r[1] for r in results], axis=1)
    return Bifurcation(fe, exps, sec[..., 0], sec[..., 1])


#: An exponent counts as chaos above this margin: at a period-doubling point the periodic orbit's
#: exponent touches 0, and a finite run can read it as +0.001; chaotic values here are >= 0.008.
THRESHOLD_MARGIN = 0.005


def chaos_threshold(scan: Bifurcation, margin: float = THRESHOLD_MARGIN) -> float:
    """Onset of chaos: the first f_e of the scan whose exponent exceeds ``margin`` (nan if none)."""
    pos = np.nonzero(scan.exponent > margin)[0]
    return float(scan.f_e[pos[0]]) if pos.size else math.nan


def write_bifurcation_csv(scan: Bifurcation, path: Path) -> None:
    """Long format: one row per (f_e, Poincare point), with the exponent of that f_e."""
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["f_e", "lyapunov", "point", "x", "y"])
        for i, f in enumerate(scan.f_e):
            for j in range(scan.section_x.shape[0]):
                w.writerow(
                    [
                        f"{f:.6g}",
                        f"{scan.exponent[i]:.6e}",
                        j,
                        f"{scan.section_x[j, i]:.9g}",
                        f"{scan.section_y[j, i]:.9g}",
                    ]
                )


def default_jobs() -> int:
    return max(1, min(2, os.cpu_count() or 1))
