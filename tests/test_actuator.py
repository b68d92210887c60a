"""The actuator model (sil/actuator.py) and the scalar plant stepper (sil/fastplant.py).

Expected values are worked out by hand from the model's definition; tolerances are a few ulps of
the quantities involved (1e-12) unless stated.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sil.actuator import Actuator, ActuatorParams, quantise, slew_lag
from sil.fastplant import FastPlant
from sil.plant import GearParams, InputChange, IntegratorConfig, ParameterError, advance_sample

TS = 0.01


def ideal(**kw: float) -> ActuatorParams:
    base = {"delay": 0.0, "bandwidth_hz": math.inf, "rate_limit": math.inf}
    base.update(kw)
    return ActuatorParams(**base)  # type: ignore[arg-type]


def test_ideal_actuator_changes_exactly_at_the_arrival_instant() -> None:
    a = Actuator(ideal())
    assert a.command(0.003, 0.25) == 0.25
    u_start, changes, mean = a.advance(0.0, TS)
    assert u_start == 0.0
    assert changes == [InputChange(pytest.approx(0.003, abs=1e-15), 0.25)]
    assert mean == pytest.approx(0.25 * 0.7, abs=1e-15)
    # The next sample holds the value from its start.
    assert a.advance(TS, TS) == (0.25, [], 0.25)


def test_transport_delay_shifts_the_change() -> None:
    a = Actuator(ideal(delay=0.004))
    a.command(0.003, -0.5)
    u_start, changes, _ = a.advance(0.0, TS)
    assert u_start == 0.0
    assert [c.offset for c in changes] == [pytest.approx(0.007, abs=1e-15)]
    # A delay longer than a sample lands in the next one.
    b = Actuator(ideal(delay=0.012))
    b.command(0.003, 1.0)
    assert b.advance(0.0, TS) == (0.0, [], 0.0)
    u_start, changes, mean = b.advance(TS, TS)
    assert [c.offset for c in changes] == [pytest.approx(0.005, abs=1e-15)]
    assert mean == pytest.approx(0.5, abs=1e-15)


def test_quantisation_saturation_and_dac() -> None:
    a = Actuator(ideal())
    assert a.shape(0.1234567) == pytest.approx(0.12346, abs=1e-15)
    assert a.shape(-0.1234549) == pytest.approx(-0.12345, abs=1e-15)
    assert a.shape(5.0) == 4.0
    assert a.shape(-7.5) == -4.0
    d = Actuator(ideal(dac_lsb=0.001, u_max=2.0))
    assert d.shape(0.1234567) == pytest.approx(0.123, abs=1e-15)
    assert d.shape(3.0) == 2.0
    assert quantise(0.5e-5, 1e-5) == 0.0  # ties to even
    with pytest.raises(ParameterError, match="u_cmd"):
        a.shape(math.nan)


def test_rate_limit_alone_ramps_linearly() -> None:
    a = Actuator(ideal(rate_limit=10.0))
    a.command(0.0, 1.0)
    u_start, changes, mean = a.advance(0.0, TS)
    # 10 per tau over 0.01: reaches 0.1, mean 0.05; four pieces with means 0.0125, 0.0375, ...
    assert a.u == pytest.approx(0.1, abs=1e-15)
    assert mean == pytest.approx(0.05, abs=1e-15)
    assert u_start == pytest.approx(0.0125, abs=1e-15)
    assert [c.u for c in changes] == pytest.approx([0.0375, 0.0625, 0.0875], abs=1e-15)
    assert [c.offset for c in changes] == pytest.approx([0.0025, 0.005, 0.0075], abs=1e-15)


def test_first_order_lag_is_exact() -> None:
    tc = 0.01
    a = Actuator(ideal(bandwidth_hz=1.0 / (2 * math.pi * tc)))
    assert a.params.time_constant == pytest.approx(tc, rel=1e-15)
    a.command(0.0, 1.0)
    _, _, mean = a.advance(0.0, TS)
    assert a.u == pytest.approx(1.0 - math.exp(-1.0), abs=1e-12)
    # mean of 1 - exp(-t/tc) over [0, tc] is exp(-1)
    assert mean == pytest.approx(math.exp(-1.0), abs=1e-12)


def test_ramp_then_exponential() -> None:
    # rate 100, tc 0.001: ramp while |e| > 0.1, i.e. until t = 0.009, then 0.001 of exponential.
    u, integral = slew_lag(0.0, 1.0, 0.01, 0.001, 100.0)
    assert u == pytest.approx(1.0 - 0.1 * math.exp(-1.0), abs=1e-12)
    ramp = 100.0 * 0.009**2 / 2
    expo = 1.0 * 0.001 - 0.1 * 0.001 * (1 - math.exp(-1.0))
    assert integral == pytest.approx(ramp + expo, abs=1e-15)
    # Downwards is symmetric.
    u, integral2 = slew_lag(0.0, -1.0, 0.01, 0.001, 100.0)
    assert (u, integral2) == (pytest.approx(-(1.0 - 0.1 * math.exp(-1.0)), abs=1e-12), -integral)


def test_default_output_stays_within_limits_and_pieces_integrate_to_the_mean() -> None:
    a = Actuator(ActuatorParams())
    for k in range(200):
        a.command(k * TS + 0.001, 6.0 if (k // 20) % 2 else -6.0)
        u_start, changes, mean = a.advance(k * TS, TS)
        offsets = [0.0] + [c.offset for c in changes] + [TS]
        values = [u_start] + [c.u for c in changes]
        area = sum(v * (offsets[i + 1] - offsets[i]) for i, v in enumerate(values))
        assert area == pytest.approx(mean * TS, abs=1e-15)
        assert all(abs(v) <= 4.0 + 1e-12 for v in values)
    assert abs(a.u) == pytest.approx(4.0, abs=1e-9)  # 20 samples of 0.01 are far longer than T


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("delay", -0.001),
        ("delay", math.nan),
        ("bandwidth_hz", 0.0),
        ("bandwidth_hz", -math.inf),
        ("rate_limit", 0.0),
        ("u_max", -1.0),
        ("u_max", math.inf),
        ("frame_lsb", 0.0),
        ("dac_lsb", 1e-7),
        ("dac_lsb", 2.0),
        ("pieces", 0),
        ("pieces", 2.5),
    ],
)
def test_bad_parameters_name_the_parameter(name: str, value: float) -> None:
    with pytest.raises(ParameterError, match=name):
        ActuatorParams(**{name: value})  # type: ignore[arg-type]


@settings(max_examples=50, deadline=None)
@given(
    x=st.floats(-2, 2),
    y=st.floats(-2, 2),
    tau=st.floats(0, 1500),
    u0=st.floats(-4, 4),
    offsets=st.lists(st.floats(0, TS), max_size=5),
    method=st.sampled_from(["rk4", "euler"]),
)
def test_fast_plant_matches_plant(
    x: float, y: float, tau: float, u0: float, offsets: list[float], method: str
) -> None:
    p = GearParams()
    cfg = IntegratorConfig(method=method)  # type: ignore[arg-type]
    changes = [InputChange(o, 0.1 * i - 0.2) for i, o in enumerate(offsets)]
    ref, u_ref = advance_sample(tau, np.array([x, y]), u0, changes, TS, p, cfg)
    fx, fy, fu = FastPlant(p, cfg).advance_sample(tau, x, y, u0, changes, TS)
    # Same operations in a different order (numpy vs scalar): agreement to rounding.
    assert (fx, fy) == (pytest.approx(ref[0], abs=1e-12), pytest.approx(ref[1], abs=1e-12))
    assert fu == u_ref
