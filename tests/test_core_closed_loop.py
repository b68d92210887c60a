"""Closed loop, the paper's scenario, in the loop the rig runs (sil.loop.OfflineLoop: the lock-step bus
loop with the firmware core in place of the firmware process): chaos ended, orbit, delay, the paper's
neutral mode, fixed against float, constrained GPC.

A 1500-tau run costs about 5 s in Python, its exponent over the last 200 tau about 3 s; runs are
cached per module so that several assertions share them.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest

from sil.core import FLAG_FAULT, Controller, Core
from sil.loop import LoopRecord, OfflineLoop, exponent_window
from sil.model.actuator import ActuatorParams
from sil.scenario import Scenario

pytestmark = pytest.mark.slow  # 1500-tau closed-loop scenarios in Python

#: One sample of extra actuator delay: with the 0.5 ms arrival offset and 0.5 ms of the default
#: driver's own, the torque acts 1.05 samples after its state sample.
ONE_SAMPLE = 0.01


@functools.cache
def _run(numeric: str, kind: str, delay_samples: int, **tuning: float) -> tuple[OfflineLoop, LoopRecord]:
    from conftest import BUILD

    act = dataclasses.replace(ActuatorParams(), delay=ActuatorParams().delay + delay_samples * ONE_SAMPLE)
    tuning.setdefault("gpc_d", delay_samples)
    sc = Scenario(controller=kind, numeric=numeric, actuator=act, tuning=dict(tuning))
    loop = OfflineLoop(sc, BUILD)
    return loop, loop.run()


def orbit(rec: LoopRecord, tau_from: float = 1300.0) -> dict[str, float]:
    tr = rec.trace.window(tau_from, 1500.0)
    return {
        "x_amp": float((tr.x.max() - tr.x.min()) / 2),
        "y_amp": float((tr.y.max() - tr.y.min()) / 2),
        "x_centre": float((tr.x.max() + tr.x.min()) / 2),
    }


def exponent(loop: OfflineLoop) -> float:
    """The loop's exponent over the last 200 tau (the pair aligned over the 50 tau before)."""
    return exponent_window(loop, 1300.0, 1500.0)["exponent"]


def test_open_loop_attractor_range_supports_q_format() -> None:
    """Uncontrolled (first 500 tau): |x| < 2, |y| < 0.5, the ranges gear_num.h's Q4.27 rests on."""
    _, rec = _run("float", "gpc", 0)
    tr = rec.trace.window(0.0, 500.0)
    assert np.abs(tr.x).max() < 2.0 and np.abs(tr.y).max() < 0.5
    assert np.abs(tr.x).max() > 1.0  # really on the attractor
    assert np.abs(tr.u_cmd).max() == 0.0  # and really uncontrolled


@pytest.mark.parametrize(
    ("numeric", "kind", "delay"),
    [
        ("float", "gpc", 0),
        ("float", "smc", 0),
        ("fixed", "gpc", 0),
        ("fixed", "smc", 0),
        ("float", "gpc", 1),
        ("fixed", "smc", 1),
    ],
)
def test_controller_ends_chaos(numeric: str, kind: str, delay: int) -> None:
    loop, rec = _run(numeric, kind, delay)
    lam = exponent(loop)
    o = orbit(rec)
    print(f"{numeric} {kind} delay={delay}: exponent {lam:.4f}/tau orbit {o}")
    # negative with margin: the open loop's is about +0.05 at f_e = 30 (sil/analysis/openloop.py)
    assert lam < -0.05
    assert np.abs(rec.trace.u_cmd).max() <= 4.0
    if kind == "gpc":
        # x_gain = 0.2: exponent ~ -x_gain; the orbit is the residual of the forcing and of the
        # 1e-5 sensor quantisation
        assert o["x_amp"] < 1e-3 and o["y_amp"] < 1e-3
        assert abs(o["x_centre"]) < 1e-3
    else:
        # boundary layer phi = 0.02: |s| <= ~phi, x offset eps*f_m*phi/(k*lambda) = 0.02
        assert o["x_amp"] < 0.05 and o["y_amp"] < 0.03
        assert abs(o["x_centre"] - 0.02) < 0.005


def test_gpc_needs_model_delay_one_with_one_sample_delay() -> None:
    """With one sample of actuator delay, a GPC designed for d = 0 does not stabilise (the loop
    swings and saturates); d = 1 does (test_controller_ends_chaos)."""
    _, rec = _run("float", "gpc", 1, gpc_d=0)
    assert orbit(rec)["x_amp"] > 0.5
    assert np.abs(rec.trace.window(1300.0, 1500.0).u_cmd).max() >= 3.99


def test_paper_gpc_without_x_loop_has_neutral_mode() -> None:
    """x_gain = 0 (the paper's GPC): B's zero at z = 1 cancels the integrator; x parks where the
    w = 0.001 phase left it (~0.5) and the exponent is ~0, not clearly negative."""
    loop, rec = _run("float", "gpc", 0, gpc_x_gain=0.0)
    assert 0.3 < orbit(rec)["x_centre"] < 0.8
    assert abs(exponent(loop)) < 0.01


@pytest.mark.parametrize("kind", ["gpc", "smc"])
def test_fixed_core_replays_the_float_loop_within_one_lsb(kind: str) -> None:
    """The CAN path: x, y arrive as 1e-5 counts. The fixed core fed the float loop's own inputs (the
    state counts, w, the applied torque) stays within one torque LSB (1e-5) of the float core over
    the whole scenario: integer conversion of a non-dyadic count, then the y-difference gains, is
    why Q4.27 and not Q7.24 (gear_num.h). And the two closed loops give the same physics."""
    from conftest import BUILD

    loop, rec = _run("float", kind, 0)
    fx = Controller(Core("fixed", BUILD))
    fx.set_mode({"gpc": 1, "smc": 2}[kind])
    tr = rec.trace
    k0 = loop.scenario.engage_sample
    worst = 0.0
    for i in range(k0, len(tr)):
        xm, ym = round(tr.x[i] * 1e5) * 1e-5, round(tr.y[i] * 1e5) * 1e-5
        w = loop.scenario.reference_at(float(tr.tau[i]))
        u = fx.step(xm, ym, w, float(tr.u_cmd[i - 1])).u
        worst = max(worst, abs(u - rec.u_core[i]))
    print(f"{kind}: CAN-count replay into the fixed core: max |u_fixed - u_float| = {worst:.3g}")
    assert worst <= 1e-5
    _, rec_fixed = _run("fixed", kind, 0)
    assert orbit(rec_fixed) == pytest.approx(orbit(rec), abs=2e-5)


def test_nonfinite_input_holds_last_output(build_dir) -> None:
    ctl = Controller(Core("float", build_dir))
    ctl.set_mode(1)
    r1 = ctl.step(0.1, 0.05, 0.0, 0.0)
    r2 = ctl.step(float("nan"), 0.05, 0.0, r1.u)
    assert r2.rc < 0 and r2.flags & FLAG_FAULT and r2.u == r1.u
    assert ctl.fault_count == 1


def test_constrained_gpc_limits_and_iterations() -> None:
    """u_max below the unconstrained peak: |u| <= u_max at every step, the du limit binds the move
    from the applied u, sweeps <= budget, the QP really active, and the loop still ends the chaos."""
    _, unc = _run("float", "gpc", 0)
    peak = float(np.abs(unc.u_core).max())
    u_max = round(0.5 * peak, 3)
    for numeric in ("float", "fixed"):
        loop, rec = _run(
            numeric, "gpc", 0, gpc_constrained=1, gpc_u_max=u_max, gpc_du_max=0.05, gpc_qp_iter_max=12
        )
        tr = rec.trace
        k = loop.scenario.engage_sample
        assert np.abs(rec.u_core).max() <= u_max + 1e-7
        assert np.abs(rec.u_core[k + 1 :] - tr.u_cmd[k:-1]).max() <= 0.05 + 1e-7
        assert rec.iterations.max() <= 12
        assert (rec.iterations > 0).sum() > 0
        assert exponent(loop) < -0.05
        print(
            f"{numeric}: peak unconstrained {peak:.3f}, u_max {u_max:.3f}, active steps "
            f"{int((rec.iterations > 0).sum())}, max sweeps {rec.iterations.max()}, capped "
            f"{int(((rec.flags & 4) > 0).sum())}"
        )


def test_constrained_gpc_with_loose_limits_is_the_unconstrained_law() -> None:
    _, unc = _run("float", "gpc", 1)
    _, loose = _run("float", "gpc", 1, gpc_constrained=1, gpc_u_max=4.0, gpc_du_max=8.0)
    assert np.array_equal(unc.u_core, loose.u_core)  # bit for bit
    assert loose.iterations.max() == 0
