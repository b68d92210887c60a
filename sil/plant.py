"""The gear-pair plant of the seed paper, equation (11), with the control torque u as input.

    dx/dtau = y
    dy/dtau = -2*eps*mu*y + 0.1667*x - 0.1667*x**3
              + eps*(f_m + f_e*Omega_e**2*cos(Omega_e*tau + phi_e)) + u

Pure functions on numpy arrays: no I/O, no clock. The state may carry extra leading axes
(``state[..., 0]`` is x, ``state[..., 1]`` is y) so that sweeps and Lyapunov pairs run
vectorised; every parameter may be a numpy array that broadcasts against them.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

# Cubic approximation of the backlash function, paper eq. (10): f_h = -K3*x + K3*x**3.
BACKLASH_K3 = 0.1667

#: Sample time of the controller and of the paper's Euler integration (tau units).
SAMPLE_TIME = 0.01

FloatArray = NDArray[np.float64]


class ParameterError(ValueError):
    """A plant or integrator parameter is outside its valid range; the message names it."""


def _check_finite(name: str, value: float) -> None:
    if not math.isfinite(value):
        raise ParameterError(f"{name} must be a finite number, got {value!r}")


def _check_range(name: str, value: float, lo: float, hi: float, *, lo_open: bool = False) -> None:
    left = "(" if lo_open else "["
    if not math.isfinite(value):
        raise ParameterError(f"{name} must be a finite number in {left}{lo}, {hi}], got {value!r}")
    if (value <= lo if lo_open else value < lo) or value > hi:
        raise ParameterError(f"{name} must be in {left}{lo}, {hi}], got {value!r}")


@dataclass(frozen=True)
class GearParams:
    """Physical constants of eq. (11), defaults from the paper (section 2.2)."""

    eps: float = 0.01
    f_m: float = 1.0
    omega_e: float = 0.5
    mu: float = 9.0
    phi_e: float = 0.0
    f_e: float = 30.0

    def __post_init__(self) -> None:
        # eps is the paper's small parameter, 0 <= eps <= 1 (section 2.2).
        _check_range("eps", self.eps, 0.0, 1.0)
        _check_range("f_m", self.f_m, -1e3, 1e3)
        _check_range("omega_e", self.omega_e, 0.0, 1e3, lo_open=True)
        _check_range("mu", self.mu, 0.0, 1e3)
        _check_range("phi_e", self.phi_e, -2 * math.pi, 2 * math.pi)
        _check_range("f_e", self.f_e, 0.0, 1e3)

    @property
    def damping(self) -> float:
        """The linear damping coefficient 2*eps*mu (0.18 with the paper's values)."""
        return 2.0 * self.eps * self.mu

    @property
    def excitation_period(self) -> float:
        """Period 2*pi/Omega_e of the mesh excitation: the Poincare section's stride."""
        return 2.0 * math.pi / self.omega_e


@dataclass(frozen=True)
class IntegratorConfig:
    """How one controller sample is integrated.

    ``euler`` is the paper's method at step ``h``; ``rk4`` takes ``substeps`` classical
    Runge-Kutta steps per sample of length ``h``.
    """

    method: Literal["euler", "rk4"] = "rk4"
    h: float = SAMPLE_TIME
    substeps: int = 4

    def __post_init__(self) -> None:
        if self.method not in ("euler", "rk4"):
            raise ParameterError(f"method must be 'euler' or 'rk4', got {self.method!r}")
        _check_range("h", self.h, 0.0, 10.0, lo_open=True)
        if isinstance(self.substeps, bool) or not isinstance(self.substeps, int):
            raise ParameterError(f"substeps must be an integer in [1, 10000], got {self.substeps!r}")
        if not 1 <= self.substeps <= 10000:
            raise ParameterError(f"substeps must be in [1, 10000], got {self.substeps!r}")

    @property
    def step(self) -> float:
        """The integration step inside one sample."""
        return self.h / self.substeps if self.method == "rk4" else self.h


def rhs(tau: ArrayLike, state: FloatArray, u: ArrayLike, p: GearParams) -> FloatArray:
    """Right-hand side of eq. (11): d(x, y)/dtau at time tau with input u held."""
    x = state[..., 0]
    y = state[..., 1]
    forcing = p.eps * (p.f_m + p.f_e * p.omega_e**2 * np.cos(p.omega_e * np.asarray(tau) + p.phi_e))
    dy = -p.damping * y + BACKLASH_K3 * x - BACKLASH_K3 * x**3 + forcing + u
    return np.stack(np.broadcast_arrays(y, dy), axis=-1)


def euler_step(tau: float, state: FloatArray, u: ArrayLike, dt: float, p: GearParams) -> FloatArray:
    """One explicit Euler step of length dt (the paper's integrator)."""
    return state + dt * rhs(tau, state, u, p)


def rk4_step(tau: float, state: FloatArray, u: ArrayLike, dt: float, p: GearParams) -> FloatArray:
    """One classical fourth-order Runge-Kutta step of length dt, u held constant."""
    k1 = rhs(tau, state, u, p)
    k2 = rhs(tau + dt / 2, state + dt / 2 * k1, u, p)
    k3 = rhs(tau + dt / 2, state + dt / 2 * k2, u, p)
    k4 = rhs(tau + dt, state + dt * k3, u, p)
    return state + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


_STEPPERS: dict[str, Callable[[float, FloatArray, ArrayLike, float, GearParams], FloatArray]] = {
    "euler": euler_step,
    "rk4": rk4_step,
}


def integrate(
    tau: float, state: FloatArray, u: ArrayLike, duration: float, p: GearParams, cfg: IntegratorConfig
) -> FloatArray:
    """Advance ``state`` from ``tau`` over ``duration`` with ``u`` held.

    Whole steps of ``cfg.step`` are taken, and one shorter last step where ``duration`` is not
    a whole number of them, so that an input change inside a sample lands exactly at its time.
    """
    if duration < 0 or not math.isfinite(duration):
        raise ParameterError(f"duration must be finite and >= 0, got {duration!r}")
    stepper = _STEPPERS[cfg.method]
    step = cfg.step
    n_full = int(duration / step + 1e-9)
    rest = duration - n_full * step
    t = tau
    for _ in range(n_full):
        state = stepper(t, state, u, step, p)
        t += step
    if rest > 1e-12 * step:
        state = stepper(t, state, u, rest, p)
    return state


@dataclass(frozen=True)
class InputChange:
    """The held input becomes ``u`` at ``offset`` (tau units) after the start of a sample."""

    offset: float
    u: float


@dataclass
class HeldInput:
    """A zero-order-held input that can change at any instant inside a sample."""

    u: float = 0.0
    pending: list[InputChange] = field(default_factory=list)


def advance_sample(
    tau: float,
    state: FloatArray,
    u_start: float,
    changes: Sequence[InputChange],
    sample_time: float,
    p: GearParams,
    cfg: IntegratorConfig,
) -> tuple[FloatArray, float]:
    """Advance one sample of length ``sample_time``.

    The input is ``u_start`` at the beginning and takes each change's value from its offset
    on (changes are applied in time order; offsets outside [0, sample_time] are an error).
    Returns the new state and the input held at the end of the sample.
    """
    ordered = sorted(changes, key=lambda c: c.offset)
    t0 = 0.0
    u = u_start
    for change in ordered:
        if not 0.0 <= change.offset <= sample_time:
            raise ParameterError(f"input change offset must be in [0, {sample_time}], got {change.offset!r}")
        _check_finite("u", change.u)
        state = integrate(tau + t0, state, u, change.offset - t0, p, cfg)
        t0 = change.offset
        u = change.u
    state = integrate(tau + t0, state, u, sample_time - t0, p, cfg)
    return state, u


def initial_state() -> FloatArray:
    """x(0) = y(0) = 0.01, as in the paper."""
    return np.array([0.01, 0.01])


def simulate_open_loop(
    p: GearParams,
    cfg: IntegratorConfig,
    tau_end: float,
    state0: FloatArray | None = None,
    sample_time: float = SAMPLE_TIME,
) -> tuple[FloatArray, FloatArray]:
    """Uncontrolled response (u = 0) sampled every ``sample_time``; returns (tau, states)."""
    _check_range("tau_end", tau_end, 0.0, 1e7, lo_open=True)
    n = int(round(tau_end / sample_time))
    state = initial_state() if state0 is None else np.asarray(state0, dtype=float)
    out = np.empty((n + 1,) + state.shape)
    out[0] = state
    for k in range(n):
        state = integrate(k * sample_time, state, 0.0, sample_time, p, cfg)
        out[k + 1] = state
    return np.arange(n + 1) * sample_time, out
