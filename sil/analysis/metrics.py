"""Figures of merit of a run directory: Lyapunov exponents, orbit, control effort, latency, counts.

Lyapunov exponents from a bus run. Over the bus there is one trajectory, so Benettin's method
(which needs a reference and a perturbed copy of the whole closed loop) cannot run on the bus
itself. Two estimators are used, each where it is exact:

* ``tangent`` (before engagement, the loop is open and the applied torque is 0, which is checked):
  Benettin's method on the tangent map along the *recorded* trajectory. At each sample the
  one-sample plant map is linearised at the recorded state (central differences, step 1e-6, with
  the plant stepper the runner used), a tangent vector is pushed through it and renormalised; the
  exponent is the mean log growth per tau. The residual between the recorded next state and the
  map of the recorded state is reported too (0 to rounding when the trace is the runner's own).
* ``replay`` (any window, closed loop): the recorded closed loop is re-run offline (sil/loop.py):
  the same plant stepper, the same actuator model and timing, the same core library (float or
  fixed) through ctypes, the application layer's conversions. The replay is first checked against
  the bus trace (it must reproduce the commanded torque); then Benettin's method runs on the
  replay with a perturbed copy of everything (plant state, actuator state, controller memory).

The first is an independent check of the second before engagement.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from sil.analysis.lyapunov import benettin
from sil.analysis.trace import Trace, control_figures, orbit_amplitude, percentiles, read_trace, write_json
from sil.contract.e2e import Cause
from sil.model.plant import SAMPLE_TIME, GearParams, IntegratorConfig, PlantKernel

#: Length of the analysis windows (the paper: controller engaged at 500 of 1500 tau).
WINDOW_TAU = 500.0


class TangentPair:
    """A tangent vector pushed along a recorded open-loop trajectory (u = the recorded u_applied):
    at each sample the one-sample plant map is linearised at the recorded state by central
    differences (step ``fd_step``) with the plant kernel the runner used. The residual between the
    recorded next state and the map of the recorded state is kept (0 to rounding when the trace is
    the runner's own)."""

    def __init__(self, tr: Trace, kernel: PlantKernel, fd_step: float = 1e-6) -> None:
        self.tr = tr
        self.kernel = kernel
        self.h = fd_step
        self.vx = self.vy = 1.0 / math.sqrt(2)
        self.residual = 0.0

    def step(self, k: int) -> None:
        tr, h, adv, ts = self.tr, self.h, self.kernel.advance_sample, SAMPLE_TIME
        tau, x, y, u = float(tr.tau[k]), float(tr.x[k]), float(tr.y[k]), float(tr.u_applied[k])
        fx, fy, _ = adv(tau, x, y, u, (), ts)
        self.residual = max(self.residual, abs(fx - tr.x[k + 1]), abs(fy - tr.y[k + 1]))
        a1, b1, _ = adv(tau, x + h, y, u, (), ts)
        a2, b2, _ = adv(tau, x - h, y, u, (), ts)
        c1, d1, _ = adv(tau, x, y + h, u, (), ts)
        c2, d2, _ = adv(tau, x, y - h, u, (), ts)
        j11, j21 = (a1 - a2) / (2 * h), (b1 - b2) / (2 * h)
        j12, j22 = (c1 - c2) / (2 * h), (d1 - d2) / (2 * h)
        self.vx, self.vy = j11 * self.vx + j12 * self.vy, j21 * self.vx + j22 * self.vy

    def separation(self) -> float:
        return math.hypot(self.vx, self.vy)

    def rescale(self, factor: float) -> None:
        self.vx *= factor
        self.vy *= factor


def tangent_exponent(tr: Trace, kernel: PlantKernel, fd_step: float = 1e-6) -> dict[str, float]:
    """Largest exponent along the recorded trajectory of an open loop (u = recorded u_applied),
    renormalised every sample. Uses rows 0..n-2 (each row's map needs the next row)."""
    n = len(tr) - 1
    if n < 2:
        return {"exponent": math.nan, "residual": math.nan, "tau": 0.0}
    pair = TangentPair(tr, kernel, fd_step)
    res = benettin(pair, n_transient=0, n_measure=n, every=1, d0=1.0)
    return {"exponent": float(res.exponent), "residual": pair.residual, "tau": res.tau_measure}


def _firmware_counts(run: dict[str, Any]) -> tuple[int | None, int | None]:
    fw = run.get("firmware") or {}
    misses = fw.get("deadline_misses")
    rejected = fw.get("rejected_rx")
    return (int(misses) if misses is not None else None, int(rejected) if rejected is not None else None)


def _driver_rejected(run: dict[str, Any]) -> int | None:
    """Torque frames the actuator side's supervision refused, all causes (a timeout is no frame)."""
    drv = run.get("driver")
    if not drv:
        return None
    return sum(int(drv.get(c.name.lower(), 0)) for c in Cause if c not in (Cause.NONE, Cause.TIMEOUT))


def analyse(
    run_dir: Path, *, window: float = WINDOW_TAU, replay: bool = True, build: Path | None = None
) -> dict[str, Any]:
    """metrics.json of a run directory (trace.csv + run.json), also returned."""
    run = json.loads((run_dir / "run.json").read_text())
    cfg = run["config"]
    tr = read_trace(run_dir / "trace.csv")
    integ = IntegratorConfig(**cfg["integrator"])
    kernel = PlantKernel(GearParams(**cfg["plant"]), integ)
    engage = float(cfg["engage"])
    end = float(tr.tau[-1] + SAMPLE_TIME) if len(tr) else 0.0
    before = tr.window(0.0, min(engage, window))
    last = tr.window(max(engage, end - window), end)
    after = tr.window(engage, end)
    metrics: dict[str, Any] = {
        "config": cfg,
        "samples": len(tr),
        "complete": len(tr) == round(cfg["duration"] / SAMPLE_TIME),
        "windows": {"before": [0.0, min(engage, window)], "last": [max(engage, end - window), end]},
        "counts": run.get("counts", {}),
        "latency_us": percentiles(tr.latency_us),
        "wake_us": run.get("wake_us"),
        "firmware": run.get("firmware", {}),
        "driver": run.get("driver", {}),
        "faults": run.get("faults"),
        "torque_rejected": _driver_rejected(run),
        "error": run.get("error"),
        "uml": run.get("uml", False),
    }
    loop_s = run.get("loop_s") or 0.0
    if cfg.get("mode") == "lockstep" and loop_s > 0:
        metrics["rate_samples_per_s"] = len(tr) / loop_s
    misses, rejected = _firmware_counts(run)
    metrics["firmware_deadline_misses"] = misses
    metrics["rejected_frames"] = rejected
    if len(last):
        metrics["orbit"] = orbit_amplitude(last)
        metrics["control_last"] = control_figures(last)
    if len(after):
        metrics["control"] = control_figures(after)
    lyap: dict[str, Any] = {}
    if len(before) > 2:
        u_before = float(np.abs(before.u_applied).max())
        t = tangent_exponent(before, kernel)
        lyap.update(
            {
                "before_tangent": t["exponent"],
                "before_tangent_residual": t["residual"],
                "before_max_abs_u": u_before,
            }
        )
        lyap["before"] = t["exponent"]
    if replay and len(tr) > 2:
        try:
            from sil.loop import exponents_for_run

            r = exponents_for_run(cfg, tr, windows=metrics["windows"], build=build)
        except (ImportError, RuntimeError) as exc:
            lyap["replay_error"] = str(exc)
        else:
            lyap.update(r)
            if "after" in r:
                lyap["after"] = r["after"]
    lyap["method"] = (
        "before engagement (open loop, u = 0): Benettin on the tangent map along the recorded "
        "trajectory; last window (closed loop): Benettin on the offline replay of the recorded loop "
        "with the same core library, actuator and plant stepper (sil/analysis.py)."
    )
    metrics["lyapunov"] = lyap
    write_json(run_dir / "metrics.json", metrics)
    return metrics
