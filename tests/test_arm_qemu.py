"""QEMU self-test of the Cortex-M images: the control core, built for the target from the same
sources, replays the host-recorded vectors; fixed-point outputs must be bit-identical to the
host fixed-point build, float outputs within one torque-frame LSB (1e-5, plus 1e-6 relative) of
the host float build, and the instruction counts (-icount shift=0) are parsed and bounded.

Why a tolerance for float at all: host (x86-64 SSE) and target (FPv4-SP) both do IEEE-754 single
precision with correct rounding and the build does not contract a*b+c (-std=c11 implies
-ffp-contract=off), so the outputs are expected to be equal - and are measured equal today
(max_abs_err_e9=0) - but the C standard does not guarantee it (library functions, a future
-O option): anything below one count of the torque frame cannot be seen on the bus."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent / "bench"))
import arm_size  # noqa: E402
import bench_arm  # noqa: E402
from test_arm_images import arm_images  # noqa: E402, F401  (the shared build fixture)

# Generous bounds (instructions per step, worst step): far above today's figures, so a broken
# measurement (wrap-around) or a gross regression fails while normal work on the core does not.
# They are NOT the targets (40 / 60 / 2000 on M4, 4x on M0): bench_arm.py reports those.
BOUND = {
    "cortex-m4": {
        "gpc_unconstrained": 400,
        "smc": 600,
        "gpc_constrained": 60_000,
        "gpc_qp_cap": 60_000,
        "off": 200,
    },
    "cortex-m0": {
        "gpc_unconstrained": 1600,
        "smc": 2400,
        "gpc_constrained": 240_000,
        "gpc_qp_cap": 240_000,
        "off": 800,
    },
}


@pytest.fixture(scope="session")
def selftests(arm_images: dict[str, arm_size.Image]) -> dict[str, bench_arm.SelfTest]:  # noqa: F811
    try:
        arm_size.require_tool("qemu-system-arm")
    except arm_size.ToolMissing as exc:
        pytest.fail(str(exc))
    return {p: bench_arm.run_selftest(arm_images[p]) for p in arm_size.QEMU_PRESETS}


@pytest.mark.parametrize("preset", arm_size.QEMU_PRESETS)
def test_selftest_passes(selftests: dict[str, bench_arm.SelfTest], preset: str) -> None:
    st = selftests[preset]
    assert st.returncode == 0, st.output
    assert "SELFTEST PASS" in st.output
    assert set(st.results) == set(BOUND[st.cpu]), st.output
    for case, r in st.results.items():
        assert r["steps"] >= (1 if case == "gpc_qp_cap" else 100)
        assert r["mismatches"] == 0, f"{preset} {case}: outputs differ from the host build\n{st.output}"
        if st.numeric == "fixed":
            assert r["max_abs_err_e9"] == 0
    # the capped step really is one: the QP stopped at its cap (the default, 10)
    cap = st.results["gpc_qp_cap"]
    assert cap["capped"] == 1 and cap["max_iterations"] == 10 and cap["qp_active_steps"] == 1, cap


@pytest.mark.parametrize("preset", arm_size.QEMU_PRESETS)
def test_instruction_counts(selftests: dict[str, bench_arm.SelfTest], preset: str) -> None:
    st = selftests[preset]
    # The method, on a function of exactly 1000 NOPs + BX LR: within the stated resolution.
    assert abs(st.calib["measured_x100"] - st.calib["expected_x100"]) <= st.calib["resolution_x100"] + 100
    for case, r in st.results.items():
        mean, worst = r["insn_mean_x100"] / 100, r["insn_max_x100"] / 100
        bound = BOUND[st.cpu][case]
        assert 5 < mean <= worst + 1.5, f"{preset} {case}: mean {mean} max {worst}"
        assert worst < bound, f"{preset} {case}: {worst} instructions per step >= bound {bound}"
    # The controllers cost more than the interface alone (OFF mode).
    for case in ("gpc_unconstrained", "gpc_constrained", "smc"):
        assert st.results[case]["insn_mean_x100"] > st.results["off"]["insn_mean_x100"]
    con = st.results["gpc_constrained"]
    # The worst case is exercised: the QP is active and some step used its whole sweep budget.
    assert con["qp_active_steps"] > 0 and con["max_iterations"] > 0


@pytest.mark.parametrize("preset", arm_size.QEMU_PRESETS)
def test_measured_stack_within_static_bound(
    selftests: dict[str, bench_arm.SelfTest],
    arm_images: dict[str, arm_size.Image],  # noqa: F811
    preset: str,
) -> None:
    st = selftests[preset]
    bound = arm_size.size_report(arm_images[preset]).stack_bound
    assert 0 < st.stack_used <= bound <= st.stack_size, (st.stack_used, bound, st.stack_size)


def test_fixed_point_is_the_same_on_m0_and_m4(selftests: dict[str, bench_arm.SelfTest]) -> None:
    assert (
        selftests["qemu-m0-fixed"].results["gpc_constrained"]["max_iterations"]
        == (selftests["qemu-m4-fixed"].results["gpc_constrained"]["max_iterations"])
    )


@pytest.mark.parametrize("preset", arm_size.QEMU_PRESETS)
def test_tick_deadline_monitoring(selftests: dict[str, bench_arm.SelfTest], preset: str) -> None:
    """gear_tick.c on the emulated SysTick (100 Hz, 5 ms deadline): steps of about 2, 7, 23 and
    2 ms of virtual time -> 2 deadline misses, 1 period never served, durations measured."""
    t = selftests[preset].tick
    assert t["steps"] == 4 and t["deadline_misses"] == 2 and t["overruns"] == 1, t
    # 23000 calls of a 1001-instruction function at 1 ns per instruction: 23.0 .. 23.5 ms.
    assert 23_000 <= t["max_us"] <= 23_500, t
    assert 2_000 <= t["last_us"] <= 2_100, t


@pytest.mark.parametrize("preset", arm_size.QEMU_PRESETS)
def test_double_comparisons_on_target(selftests: dict[str, bench_arm.SelfTest], preset: str) -> None:
    """The image's double comparisons (on the M0 the core's own __aeabi_dcmp* helpers, which
    replace libgcc's for flash) give IEEE 754's answers for every pair of a table with signed
    zeros, subnormals, infinities and NaNs."""
    d = selftests[preset].dcmp
    assert d.get("pairs", 0) == 14 * 14 and d["mismatches"] == 0, d


@pytest.mark.parametrize("preset", arm_size.QEMU_PRESETS)
def test_smc_boundary_layer_on_target(selftests: dict[str, bench_arm.SelfTest], preset: str) -> None:
    """The SMC's saturation law inside its boundary layer and beyond it on both sides (the SMC
    vector's closed loop stays beyond it): the image's clamp (on the M4F a VCVT pair, in fixed
    point two SSATs or their ARMv6-M equivalent) gives the host build's u, bit for bit in fixed
    point."""
    d = selftests[preset].smc_layer
    assert d.get("points", 0) == 32 and d["mismatches"] == 0, d


@pytest.mark.parametrize("preset", arm_size.QEMU_PRESETS)
def test_application_period_on_target(selftests: dict[str, bench_arm.SelfTest], preset: str) -> None:
    """gear_app_on_frame + gear_app_tick on the target with frames packed by the codec: no frame
    is rejected, the GPC produces torque once supervision is OK, and the period's cost is counted."""
    a = selftests[preset].app
    assert a["periods"] == 400 and a["rejected"] == 0, a
    # The state channel needs a few frames (resume_frames) before the GPC runs.
    assert a["torque_nonzero"] >= 350, a
    bound = 40_000 if selftests[preset].cpu == "cortex-m0" else 20_000
    assert 0 < a["insn_mean_x100"] / 100 <= a["insn_max_coarse"] + 100 < bound, a
