"""Offline replay of a lock-step bus run, and Benettin's method on it (closed-loop Lyapunov exponents).

The replay is the bus loop without the bus: the runner's plant stepper (sil/fastplant.py) and
actuator (sil/actuator.py) with the same timing, and the firmware's controller from the same core
shared library (build/firmware/core/libgear_core_{float,fixed}.so) through ctypes, fed exactly as
firmware/app/gear_app.c feeds it: x, y rounded to CAN counts, converted by gear_num_from_raw; the
last torque sent as u_applied; the torque converted by gear_num_to_raw and clamped to +-4; OFF
(torque 0, controller memory cleared on entry) until the GearCommand with Enable = 1 arrives,
which the runner sends every 10 samples. :func:`verify` checks that the replay reproduces the
trace's commanded torque (exactly, to the count) before any exponent is trusted.

Benettin on the replay: a reference and a perturbed copy of the whole loop (plant state, actuator
state, controller memory, last torque) run side by side. Every ``renorm_tau`` the plant-state
separation d is measured, log(d/d0) accumulated, and the *whole* difference is scaled by d0/d:
the plant and actuator states as floats, the controller's memory through the core's
gear_ctrl_memory_get/set (its real-valued memory as doubles; sil/core_lib.py).
``d0`` = 1e-3 (100 counts): the loop quantises the measured state to 1e-5, so a separation below a
few counts is invisible to the controller and the loop is open at that scale; 1e-3 is still small
against the orbit (and the chaotic attractor, size ~1), so this is the loop's finite-size exponent
at the scale the controller acts on. ``renorm_tau`` = 1 (as sil/chaos.py, for the same reason).

The core is loaded through sil/core_lib.py (which checks its struct mirror against the library's
ABI); the GPC's d for the delay comparison is set in that configuration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from sil.actuator import Actuator, ActuatorParams
from sil.fastplant import FastPlant
from sil.frames import Contract
from sil.plant import SAMPLE_TIME, GearParams, IntegratorConfig, initial_state
from sil.trace import Trace

ROOT = Path(__file__).resolve().parents[1]
MODES = {"off": 0, "gpc": 1, "smc": 2}
TORQUE_RAW_MAX = 400_000
D0 = 1e-3
RENORM_TAU = 1.0


class ReplayUnavailable(RuntimeError):
    """The replay cannot run (no core library, or its layout is not the expected one)."""


class Core:
    """One controller of the core library (sil/core_lib.py), fed in CAN counts as gear_app.c does."""

    def __init__(self, core: Any, cfg: Any) -> None:
        from sil.core_lib import Controller

        self.fixed = core.fixed
        self.q_sig = int(getattr(core, "q_sig", 24) or 24)  # GEAR_Q_SIG of the fixed build
        self.ctrl = Controller(core, cfg)
        self._step_raw = self.ctrl.step_raw

    def clone_from(self, other: Core) -> None:
        self.ctrl.restore(other.ctrl.snapshot())

    def set_mode(self, mode: int) -> None:
        self.ctrl.set_mode(mode)

    def from_raw(self, raw: int) -> Any:
        """gear_num_from_raw."""
        if self.fixed:  # raw * 2^Q / 1e5, ties away from zero, saturated to int32
            num = raw * (1 << self.q_sig)
            q = (num + 50_000) // 100_000 if num >= 0 else -((-num + 50_000) // 100_000)
            return max(-(2**31), min(2**31 - 1, q))
        return float(np.float32(raw) / np.float32(100_000))  # (float)raw / (float)1e5

    def to_raw(self, v: Any) -> int:
        """gear_num_to_raw."""
        if self.fixed:  # gear_rshift_round(v * 1e5, Q): ties away from zero
            num = int(v) * 100_000
            q = self.q_sig
            half = 1 << (q - 1)
            return (num + half) >> q if num >= 0 else -((-num + half) >> q)
        s = np.float32(v) * np.float32(100_000)
        if not math.isfinite(float(s)):
            return 0
        s = s + np.float32(0.5) if s >= 0 else s - np.float32(0.5)
        return int(max(-(2**31), min(2**31 - 1, math.trunc(float(s)))))

    def step(self, x_raw: int, y_raw: int, w_raw: int, u_applied_raw: int) -> int:
        fr = self.from_raw
        r = self._step_raw(fr(x_raw), fr(y_raw), fr(w_raw), fr(u_applied_raw))
        u = self.to_raw(r.u)
        return TORQUE_RAW_MAX if u > TORQUE_RAW_MAX else -TORQUE_RAW_MAX if u < -TORQUE_RAW_MAX else u

    def memory(self) -> list[float]:
        return self.ctrl.memory()

    def set_memory(self, values: list[float]) -> None:
        self.ctrl.set_memory(values)


#: RunConfig.tuning key -> (controller, field of gear_gpc_cfg_t / gear_smc_cfg_t in sil/core_lib.py)
_TUNING_FIELDS = {
    "gpc_d": ("gpc", "d"),
    "gpc_lambda": ("gpc", "lambda_"),
    "gpc_x_gain": ("gpc", "x_gain"),
    "smc_k": ("smc", "k"),
    "smc_phi": ("smc", "phi"),
}


def load_core(
    numeric: str, build: Path | None = None, gpc_d: int | None = None, tuning: dict[str, float] | None = None
) -> tuple[Any, Any]:
    """The core library (sil/core_lib.py) and its default configuration with the run's tuning applied
    as gear_fw applies its --gpc-* / --smc-* options (GPC d optionally changed on top)."""
    from sil.core_lib import Core as CoreLib
    from sil.core_lib import CoreError

    try:
        lib = CoreLib(numeric, build)
    except CoreError as exc:
        raise ReplayUnavailable(str(exc)) from None
    cfg = lib.default_config()
    for key, value in (tuning or {}).items():
        part, name = _TUNING_FIELDS[key]
        setattr(getattr(cfg, part), name, int(value) if key == "gpc_d" else float(value))
        if key == "gpc_d":
            cfg.gpc.n1 = 0  # N1 = d + 1, as gear_fw sets it
    if gpc_d is not None:
        cfg.gpc.d = gpc_d
        cfg.gpc.n1 = 0  # N1 = d + 1
    return lib, cfg


@dataclass
class LoopState:
    """Everything the closed loop carries from one sample to the next."""

    x: float
    y: float
    actuator: Actuator
    core: Core
    u_raw: int = 0
    mode: int = 0
    enabled: bool = False

    def copy_into(self, other: LoopState) -> None:
        other.x, other.y, other.u_raw, other.mode, other.enabled = (
            self.x,
            self.y,
            self.u_raw,
            self.mode,
            self.enabled,
        )
        a = self.actuator
        other.actuator = replace(a, pending=list(a.pending))
        other.core.clone_from(self.core)


@dataclass
class Loop:
    """The replayed closed loop of one run configuration."""

    controller: str
    numeric: str
    f_e: float
    engage: float
    actuator: ActuatorParams
    apply_offset: float
    integrator: IntegratorConfig
    reference: float = 0.0
    build: Path | None = None
    gpc_d: int | None = None
    tuning: dict[str, float] = field(default_factory=dict)
    contract: Contract = field(default_factory=Contract)

    def __post_init__(self) -> None:
        self.lib, self.cfg = load_core(self.numeric, self.build, self.gpc_d, self.tuning)
        self.plant = FastPlant(GearParams(f_e=self.f_e), self.integrator)
        self.mode_on = MODES[self.controller]
        self.engage_k = int(round(self.engage / SAMPLE_TIME))
        self.w_raw = round(self.reference / self.contract.x_scale)

    def new_state(self) -> LoopState:
        x, y = (float(v) for v in initial_state())
        return LoopState(x, y, Actuator(self.actuator), Core(self.lib, self.cfg))

    def step(self, k: int, s: LoopState) -> float:
        """Advance sample k; returns the commanded torque (physical units) of this sample."""
        c = self.contract
        tau = k * SAMPLE_TIME
        if k % 10 == 0:
            s.enabled = k >= self.engage_k
        # gear_app: OFF until the command channel is OK (its 2nd frame, k = 10) and enabled.
        mode = self.mode_on if (s.enabled and k >= 10) else 0
        if mode != s.mode:
            s.core.set_mode(mode)
            s.mode = mode
        xr, yr = c.state_raw(s.x, s.y)
        s.u_raw = 0 if mode == 0 else s.core.step(xr, yr, self.w_raw, s.u_raw)
        u_cmd = s.u_raw * c.u_scale
        s.actuator.command(tau + self.apply_offset, u_cmd)
        u0, changes, _ = s.actuator.advance(tau, SAMPLE_TIME)
        s.x, s.y, _ = self.plant.advance_sample(tau, s.x, s.y, u0, changes, SAMPLE_TIME)
        return u_cmd

    def run(self, n: int) -> Trace:
        s = self.new_state()
        out = np.empty((n, 4))
        for k in range(n):
            x, y = s.x, s.y
            u = self.step(k, s)
            out[k] = (k * SAMPLE_TIME, x, y, u)
        nan = np.full(n, np.nan)
        return Trace(out[:, 0], out[:, 1], out[:, 2], out[:, 3], nan.copy(), nan)

    @classmethod
    def from_config(cls, cfg: dict[str, Any], build: Path | None = None, **kw: Any) -> Loop:
        act = {k: v for k, v in cfg["actuator"].items() if k != "time_constant"}
        return cls(
            controller=cfg["controller"],
            numeric=cfg["numeric"],
            f_e=cfg["f_e"],
            engage=cfg["engage"],
            actuator=ActuatorParams(**act),
            apply_offset=cfg["apply_offset"],
            integrator=IntegratorConfig(**cfg["integrator"]),
            reference=cfg.get("reference", 0.0),
            build=build,
            tuning=cfg.get("tuning", {}),
            **kw,
        )


def _scale_into(loop: Loop, ref: LoopState, pert: LoopState, factor: float) -> None:
    """pert := ref + factor * (pert - ref), over the whole loop state."""
    pert.x = ref.x + factor * (pert.x - ref.x)
    pert.y = ref.y + factor * (pert.y - ref.y)
    pert.u_raw = ref.u_raw + round(factor * (pert.u_raw - ref.u_raw))
    ra, pa = ref.actuator, pert.actuator
    pa.u = ra.u + factor * (pa.u - ra.u)
    pa.target = ra.target + factor * (pa.target - ra.target)
    pa.pending = [
        (t, rv + factor * (pv - rv)) for (t, rv), (_, pv) in zip(ra.pending, pa.pending, strict=True)
    ]
    mr, mp = ref.core.memory(), pert.core.memory()
    if mr != mp:
        pert.core.set_memory([a + factor * (b - a) for a, b in zip(mr, mp, strict=True)])


def benettin_window(
    loop: Loop,
    t0: float,
    t1: float,
    *,
    align_tau: float = 50.0,
    d0: float = D0,
    renorm_tau: float = RENORM_TAU,
) -> dict[str, float]:
    """Largest exponent of the replayed loop over [t0, t1): the pair starts align_tau before t0."""
    n0 = int(round(t0 / SAMPLE_TIME))
    n1 = int(round(t1 / SAMPLE_TIME))
    na = max(0, n0 - int(round(align_tau / SAMPLE_TIME)))
    every = max(1, int(round(renorm_tau / SAMPLE_TIME)))
    ref = loop.new_state()
    for k in range(na):
        loop.step(k, ref)
    pert = loop.new_state()
    ref.copy_into(pert)
    pert.x += d0 / math.sqrt(2)
    pert.y += d0 / math.sqrt(2)
    log_sum = 0.0
    measured = 0
    running = []
    for k in range(na, n1):
        loop.step(k, ref)
        loop.step(k, pert)
        if (k + 1 - na) % every == 0:
            d = math.hypot(pert.x - ref.x, pert.y - ref.y)
            if d == 0.0 or not math.isfinite(d):
                # The copies merged (or blew up): renormalise from a fresh offset.
                ref.copy_into(pert)
                pert.x += d0 / math.sqrt(2)
                pert.y += d0 / math.sqrt(2)
                continue
            if k + 1 > n0:
                log_sum += math.log(d / d0)
                measured += every
                running.append(log_sum / (measured * SAMPLE_TIME))
            _scale_into(loop, ref, pert, d0 / d)
    tau = measured * SAMPLE_TIME
    return {
        "exponent": log_sum / tau if tau > 0 else math.nan,
        "tau": tau,
        "spread": float(np.std(running[len(running) // 2 :])) if len(running) > 4 else math.nan,
    }


def verify(loop: Loop, tr: Trace) -> dict[str, float]:
    """Replay the run and compare the commanded torque and the state with the trace."""
    rep = loop.run(len(tr))
    du = np.abs(rep.u_cmd - tr.u_cmd)
    dx = np.maximum(np.abs(rep.x - tr.x), np.abs(rep.y - tr.y))
    first_bad = int(np.argmax(du > 0.5e-5)) if np.any(du > 0.5e-5) else -1
    return {
        "max_u_diff": float(du.max()),
        "max_state_diff": float(dx.max()),
        "first_u_mismatch_sample": first_bad,
    }


def exponents_for_run(
    run_dir: Path, cfg: dict[str, Any], tr: Trace, windows: dict[str, list[float]], build: Path | None = None
) -> dict[str, Any]:
    """Verify the replay against the trace, then Benettin on it for the 'before' and 'last' windows."""
    if cfg.get("mode") != "lockstep":
        raise ReplayUnavailable("the replay reproduces lock-step runs only (real-time arrival times vary)")
    loop = Loop.from_config(cfg, build)
    check = verify(loop, tr)
    out: dict[str, Any] = {"replay_check": check}
    if check["first_u_mismatch_sample"] != -1:
        out["replay_error"] = (
            f"the replay departs from the bus trace at sample {check['first_u_mismatch_sample']}; "
            "no closed-loop exponent"
        )
        return out
    b0, b1 = windows["before"]
    l0, l1 = windows["last"]
    before = benettin_window(loop, b0, b1, align_tau=0.0)
    out["before_replay"] = before["exponent"]
    after = benettin_window(loop, l0, l1)
    out["after"] = after["exponent"]
    out["after_spread"] = after["spread"]
    out["d0"] = D0
    return out


def delay_comparison(out: Path, args: Any, *, delay: float) -> dict[str, Any]:
    """GPC designed with d = 0 against the right d when the torque acts ``delay`` after the sample
    (arrival offset + actuator transport delay; offline replay, lock-step timing)."""
    out.mkdir(parents=True, exist_ok=True)
    act = ActuatorParams(
        delay=max(0.0, delay - args.apply_offset),
        bandwidth_hz=args.act_bandwidth_hz,
        rate_limit=args.act_rate_limit,
        u_max=args.act_u_max,
        dac_lsb=args.act_dac_lsb,
        pieces=args.act_pieces,
    )
    total = act.delay + args.apply_offset
    d_right = int(round(total / SAMPLE_TIME))
    n = int(round(args.duration / SAMPLE_TIME))
    integ = IntegratorConfig(method=args.method, substeps=args.substeps)
    rows = []
    traces = []
    # The run's other tuning (lambda, x gain) stays; only d is compared.
    tuning = {k: v for k in _TUNING_FIELDS if k != "gpc_d" and (v := getattr(args, k, None)) is not None}
    for d in sorted({0, d_right}):
        loop = Loop(
            "gpc",
            args.numeric,
            30.0,
            args.engage,
            act,
            args.apply_offset,
            integ,
            build=args.build,
            gpc_d=d,
            tuning=tuning,
        )
        tr = loop.run(n)
        w0 = max(args.engage, args.duration - 500.0)  # the last 500 tau, controller engaged
        last = tr.window(w0, args.duration)
        lam = benettin_window(loop, w0, args.duration)["exponent"]
        amp = float((last.x.max() - last.x.min()) / 2)
        u_rms = float(np.sqrt(np.mean(last.u_cmd**2)))
        rows.append((d, lam, amp, float(np.abs(last.u_cmd).max()), u_rms))
        traces.append((f"GPC d = {d}", tr))
    lines = [
        f"GPC designed with d = 0 against the right d = {d_right}: the torque acts "
        f"{total / SAMPLE_TIME:.2f} samples after its state sample (actuator delay {act.delay:g} tau + "
        f"arrival offset {args.apply_offset:g} tau, plus the {act.bandwidth_hz:g} Hz lag). Offline "
        "replay of the lock-step loop with the same core library, actuator model and plant (the "
        "firmware process has no run-time option for d, so this comparison is not over the bus):",
        "",
        "| GPC design | exponent, last window | x half peak-to-peak | peak u | RMS u |",
        "|---|---|---|---|---|",
    ]
    for d, lam, amp, peak, rms in rows:
        lines.append(f"| d = {d} | {lam:+.4f} | {amp:.4g} | {peak:.4g} | {rms:.4g} |")
    for d, _lam, _, peak, _ in rows:
        if peak >= 0.99 * act.u_max:
            lines += [
                "",
                f"With d = {d} the torque runs into the +-{act.u_max:g} limit for good: a saturated limit "
                "cycle. Its exponent can be negative (a saturated input does not react to a perturbation), "
                "so the orbit and the effort, not the exponent, show the failure.",
            ]
    return {
        "rows": rows,
        "d_right": d_right,
        "note": "\n".join(lines),
        "traces": traces,
        "title": f"GPC with a {total / SAMPLE_TIME:.1f}-sample delay: d = 0 vs d = {d_right}",
    }
