"""Pure-Python lock-step closed loop: the plant of eq. (11) and the firmware core (ctypes).

No bus and no clock: sample k reads the plant state at tau_k = k*Ts, the core computes u_k, and
the actuator applies it from tau_{k+delay} for one sample (zero-order hold). This is the SIL's
reference timing without transport effects; ``delay_samples`` models whole samples of actuator
(or bus) delay.

Signal path of a command: the core's u (physical units) -> quantised to the torque frame's LSB
1e-5 (round half away from zero, as ``gear_num_to_raw``) and clipped to the frame's +-4 ->
delay line -> plant. The quantised, clipped command is what the core gets back as ``u_applied``
at the next step (anti-windup: its memory holds what the actuator accepted).

``quantise_state`` rounds the measured x, y to the state frame's 1e-5 counts before the core
sees them (what the CAN path does); off by default, so that the core's own numerics are what a
comparison shows.

The paper's scenario (section 5): f_e = 30, x(0) = y(0) = 0.01, control engaged at tau = 500,
run to tau = 1500; reference w = 0.001, then 0. The paper does not say when w changes; we
switch at tau = 1000, the middle of the 1000-tau control period, so each level is held 500 tau
and the last 500 tau (the window of the Lyapunov estimate) run at w = 0.

Plant integration: classical RK4, 4 substeps per sample (``IntegratorConfig()`` defaults), on
scalars through the runner's stepper ``sil.fastplant``; tests/test_core_closed_loop.py checks it
against ``sil.plant``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from sil.core_lib import MODE_GPC, MODE_OFF, MODE_SMC, Controller, Core
from sil.fastplant import FastPlant
from sil.frames import torque_lsb_and_range
from sil.plant import SAMPLE_TIME, GearParams, IntegratorConfig, ParameterError

# The torque frame's resolution (1e-5) and physical range (4.0), from the DBC.
TORQUE_LSB, TORQUE_RANGE = torque_lsb_and_range()
FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Scenario:
    """The closed-loop experiment; defaults are the paper's scenario (module docstring)."""

    f_e: float = 30.0
    tau_engage: float = 500.0
    tau_switch: float = 1000.0
    tau_end: float = 1500.0
    w_before: float = 0.001
    w_after: float = 0.0
    delay_samples: int = 0
    quantise_u: bool = True
    quantise_state: bool = False  # feed x, y rounded to the state frame's 1e-5 counts
    substeps: int = 4
    x0: float = 0.01
    y0: float = 0.01

    def __post_init__(self) -> None:
        if not 0 <= self.delay_samples <= 16:
            raise ParameterError(f"delay_samples must be in [0, 16], got {self.delay_samples!r}")
        if not 0.0 <= self.tau_engage <= self.tau_end or self.tau_end > 1e5:
            raise ParameterError("need 0 <= tau_engage <= tau_end <= 1e5")
        if not 1 <= self.substeps <= 1000:
            raise ParameterError(f"substeps must be in [1, 1000], got {self.substeps!r}")

    def w(self, tau: float) -> float:
        return self.w_before if tau < self.tau_switch - 1e-9 else self.w_after

    @property
    def n_samples(self) -> int:
        return int(round(self.tau_end / SAMPLE_TIME))

    @property
    def k_engage(self) -> int:
        return int(round(self.tau_engage / SAMPLE_TIME))


def quantise(u: float) -> float:
    """The torque frame: clip to +-4, round to 1e-5 (half away from zero)."""
    u = max(-TORQUE_RANGE, min(TORQUE_RANGE, u))
    n = math.floor(abs(u) / TORQUE_LSB + 0.5)
    return math.copysign(n * TORQUE_LSB, u) if n else 0.0


class Plant:
    """Eq. (11) with u held over one sample, RK4 with ``substeps`` steps, on scalars.

    A thin front of the runner's stepper (``sil.fastplant.FastPlant``), so that the offline
    closed loop and the SIL integrate with the same arithmetic.
    """

    def __init__(self, p: GearParams, substeps: int = 4, sample_time: float = SAMPLE_TIME) -> None:
        self._plant = FastPlant(p, IntegratorConfig(method="rk4", h=sample_time, substeps=substeps))
        self._ts = sample_time

    def sample(self, tau: float, x: float, y: float, u: float) -> tuple[float, float]:
        return self._plant.integrate(tau, x, y, u, self._ts)


def make_controller(core: Core, kind: str, gpc: dict | None = None, smc: dict | None = None) -> Controller:
    """A controller in OFF mode with the defaults of gear_ctrl_default_cfg and overrides.

    ``gpc`` / ``smc`` map field names of gear_gpc_cfg_t / gear_smc_cfg_t (``lambda_`` for lambda)
    to values. ``kind`` ('gpc' | 'smc') is only validated here; the runner switches the mode on.
    """
    if kind not in ("gpc", "smc"):
        raise ParameterError(f"kind must be 'gpc' or 'smc', got {kind!r}")
    cfg = core.default_config()
    cfg.mode = MODE_OFF
    for sub, over in ((cfg.gpc, gpc or {}), (cfg.smc, smc or {})):
        for name, value in over.items():
            if not hasattr(sub, name):
                raise ParameterError(f"unknown controller parameter {name!r}")
            setattr(sub, name, value)
    return Controller(core, cfg)


MODES = {"gpc": MODE_GPC, "smc": MODE_SMC}


@dataclass
class Trace:
    """One closed-loop run sampled at every controller step."""

    tau: FloatArray
    x: FloatArray
    y: FloatArray
    u: FloatArray  # core output (physical), 0 before engagement
    u_applied: FloatArray  # quantised command fed to the delay line
    iterations: NDArray[np.int64]
    flags: NDArray[np.int64]
    window_state: list[float] = field(default_factory=list)  # full loop state at tau_window

    def orbit(self, tau_from: float) -> dict[str, float]:
        """Centre and half peak-to-peak amplitude of x and y from tau_from on."""
        m = self.tau >= tau_from - 1e-9
        out: dict[str, float] = {}
        for name in ("x", "y"):
            v = getattr(self, name)[m]
            out[f"{name}_centre"] = float((v.max() + v.min()) / 2)
            out[f"{name}_amp"] = float((v.max() - v.min()) / 2)
        out["u_amp"] = float((self.u[m].max() - self.u[m].min()) / 2)
        return out


def simulate(ctrl: Controller, kind: str, sc: Scenario, tau_window: float | None = None) -> Trace:
    """Run ``sc`` with ``ctrl`` engaged as ``kind`` at tau_engage. Records the full closed-loop
    state (``loop_state`` layout) at ``tau_window`` (default tau_end - 500) for ``lyapunov``."""
    plant = Plant(GearParams(f_e=sc.f_e), sc.substeps)
    core = ctrl.core
    n = sc.n_samples
    k_on = sc.k_engage
    k_win = int(round(((sc.tau_end - 500.0) if tau_window is None else tau_window) / SAMPLE_TIME))
    tau = np.arange(n) * SAMPLE_TIME
    xs = np.empty(n)
    ys = np.empty(n)
    us = np.zeros(n)
    ua = np.zeros(n)
    its = np.zeros(n, dtype=np.int64)
    fl = np.zeros(n, dtype=np.int64)
    x, y = sc.x0, sc.y0
    queue = [0.0] * sc.delay_samples
    u_cmd = 0.0
    to_real, from_real = core.to_real, core.from_real
    step_raw = ctrl.step_raw
    qz = sc.quantise_u
    qs = sc.quantise_state
    window: list[float] = []
    ctrl.set_mode(MODE_OFF)
    for k in range(n):
        t = k * SAMPLE_TIME
        xs[k] = x
        ys[k] = y
        if k == k_on:
            ctrl.set_mode(MODES[kind])
        if k == k_win:
            window = [x, y, u_cmd, *queue, *ctrl.memory()]
        if k >= k_on:
            xm, ym = (round(x * 1e5) * 1e-5, round(y * 1e5) * 1e-5) if qs else (x, y)
            r = step_raw(to_real(xm), to_real(ym), to_real(sc.w(t)), to_real(u_cmd))
            u = from_real(r.u)
            us[k] = u
            its[k] = r.iterations
            fl[k] = r.flags
            u_cmd = quantise(u) if qz else max(-TORQUE_RANGE, min(TORQUE_RANGE, u))
        ua[k] = u_cmd
        if queue:
            queue.append(u_cmd)
            u_now = queue.pop(0)
        else:
            u_now = u_cmd
        x, y = plant.sample(t, x, y, u_now)
        if not (abs(x) < 1e6 and abs(y) < 1e6):
            raise ParameterError(f"the closed loop diverged at tau = {t:.2f}")
    return Trace(tau, xs, ys, us, ua, its, fl, window)


def loop_step_fn(ctrl: Controller, kind: str, sc: Scenario) -> Callable[[float, FloatArray], FloatArray]:
    """The engaged closed loop as a pure one-sample map for ``sil.chaos.benettin``.

    State layout: [x, y, u_cmd, queue (delay_samples), controller memory (gear_ctrl_memory_get)].
    The controller's memory is loaded before and read back after each step, so the same
    Controller serves the reference and the perturbed trajectory.
    """
    plant = Plant(GearParams(f_e=sc.f_e), sc.substeps)
    core = ctrl.core
    nq = sc.delay_samples
    to_real, from_real = core.to_real, core.from_real
    qz = sc.quantise_u
    ctrl.set_mode(MODES[kind])

    def step(tau: float, state: FloatArray) -> FloatArray:
        x, y, u_cmd = float(state[0]), float(state[1]), float(state[2])
        queue = [float(v) for v in state[3 : 3 + nq]]
        ctrl.set_memory(state[3 + nq :])
        r = ctrl.step_raw(to_real(x), to_real(y), to_real(sc.w(tau)), to_real(u_cmd))
        u = from_real(r.u)
        u_cmd = quantise(u) if qz else max(-TORQUE_RANGE, min(TORQUE_RANGE, u))
        if queue:
            queue.append(u_cmd)
            u_now = queue.pop(0)
        else:
            u_now = u_cmd
        x, y = plant.sample(tau, x, y, u_now)
        return np.array([x, y, u_cmd, *queue, *ctrl.memory()])

    return step


#: Lyapunov estimate settings for the closed loop (why: see ``lyapunov``).
LYAP_D0 = 1e-3
LYAP_RENORM_TAU = 1.0


def lyapunov(ctrl: Controller, kind: str, sc: Scenario, trace: Trace, tau_measure: float = 500.0) -> float:
    """Largest Lyapunov exponent (per tau) of the engaged closed loop over the last
    ``tau_measure`` tau of ``trace``, by the shared Benettin estimator (sil.chaos.benettin).

    The separation is measured on (x, y) and the whole loop-state difference (plant, delay line,
    controller memory) is rescaled. d0 = 1e-3 rather than chaos.D0 = 1e-8: the command is
    quantised to 1e-5 and the fixed build's signals to 6e-8, so a 1e-8 perturbation would mostly
    vanish in the quantisers (the map is piecewise constant at that scale); 1e-3 is 100 torque
    LSBs of response yet small against the plant's nonlinearity scale (|x| ~ 1).
    """
    from sil.chaos import benettin

    if not trace.window_state:
        raise ParameterError("the trace has no recorded window state")
    res = benettin(
        loop_step_fn(ctrl, kind, sc),
        np.array(trace.window_state),
        tau0=sc.tau_end - tau_measure,
        tau_transient=0.0,
        tau_measure=tau_measure,
        renorm_tau=LYAP_RENORM_TAU,
        d0=LYAP_D0,
        dims=[0, 1],
    )
    return res.exponent
