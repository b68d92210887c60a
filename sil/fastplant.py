"""A scalar (math-module) stepper of the plant of ``sil.plant``: the same integration, about 20x faster.

``sil.plant`` is vectorised numpy, which costs tens of microseconds per call on a 2-vector; the
runner advances one sample per bus round trip, so its budget is a few hundred microseconds. This
module repeats exactly the step arithmetic of ``sil.plant.integrate`` / ``advance_sample`` (the
same whole steps plus a shorter last one, the same input-change handling) with floats, and
tests/test_actuator.py compares the two to 1e-12.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from sil.plant import BACKLASH_K3, GearParams, InputChange, IntegratorConfig, ParameterError


class FastPlant:
    """Precomputed constants of eq. (11) and the integrator, for scalar stepping."""

    def __init__(self, p: GearParams, cfg: IntegratorConfig) -> None:
        self.p = p
        self.cfg = cfg
        self.damping = p.damping
        self.bias = p.eps * p.f_m
        self.amp = p.eps * p.f_e * p.omega_e**2
        self.omega = p.omega_e
        self.phi = p.phi_e
        self.step = cfg.step
        self.rk4 = cfg.method == "rk4"

    def _rk4(self, t: float, x: float, y: float, u: float, h: float) -> tuple[float, float]:
        c, b, a, w, ph = self.damping, self.bias + u, self.amp, self.omega, self.phi
        k3 = BACKLASH_K3
        f1 = b + a * math.cos(w * t + ph)
        f2 = b + a * math.cos(w * (t + h / 2) + ph)
        f4 = b + a * math.cos(w * (t + h) + ph)
        k1x = y
        k1y = -c * y + k3 * x - k3 * x * x * x + f1
        x2 = x + h / 2 * k1x
        y2 = y + h / 2 * k1y
        k2x = y2
        k2y = -c * y2 + k3 * x2 - k3 * x2 * x2 * x2 + f2
        x3 = x + h / 2 * k2x
        y3 = y + h / 2 * k2y
        k3x = y3
        k3y = -c * y3 + k3 * x3 - k3 * x3 * x3 * x3 + f2
        x4 = x + h * k3x
        y4 = y + h * k3y
        k4x = y4
        k4y = -c * y4 + k3 * x4 - k3 * x4 * x4 * x4 + f4
        return (
            x + h / 6 * (k1x + 2 * k2x + 2 * k3x + k4x),
            y + h / 6 * (k1y + 2 * k2y + 2 * k3y + k4y),
        )

    def _euler(self, t: float, x: float, y: float, u: float, h: float) -> tuple[float, float]:
        forcing = self.bias + self.amp * math.cos(self.omega * t + self.phi)
        dy = -self.damping * y + BACKLASH_K3 * x - BACKLASH_K3 * x**3 + forcing + u
        return x + h * y, y + h * dy

    def integrate(self, tau: float, x: float, y: float, u: float, duration: float) -> tuple[float, float]:
        """Same as ``sil.plant.integrate`` for a single state."""
        step = self.step
        stepper = self._rk4 if self.rk4 else self._euler
        n_full = int(duration / step + 1e-9)
        rest = duration - n_full * step
        t = tau
        for _ in range(n_full):
            x, y = stepper(t, x, y, u, step)
            t += step
        if rest > 1e-12 * step:
            x, y = stepper(t, x, y, u, rest)
        return x, y

    def advance_sample(
        self,
        tau: float,
        x: float,
        y: float,
        u_start: float,
        changes: Sequence[InputChange],
        sample_time: float,
    ) -> tuple[float, float, float]:
        """Same as ``sil.plant.advance_sample`` for a single state: returns (x, y, u_end)."""
        t0 = 0.0
        u = u_start
        for change in sorted(changes, key=lambda c: c.offset):
            if not 0.0 <= change.offset <= sample_time:
                raise ParameterError(
                    f"input change offset must be in [0, {sample_time}], got {change.offset!r}"
                )
            x, y = self.integrate(tau + t0, x, y, u, change.offset - t0)
            t0 = change.offset
            u = change.u
        x, y = self.integrate(tau + t0, x, y, u, sample_time - t0)
        return x, y, u
