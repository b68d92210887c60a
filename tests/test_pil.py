"""Processor-in-the-loop: the application image on the Cortex-M4 (QEMU mps2-an386) and the Cortex-M0
(QEMU microbit) under -icount shift=0, in lock-step with the plant runner over SLCAN on the board's UART
(sil/bus/pil.py).

Short runs (20 tau: chaos for 10, the GPC for 10): PIL on the M4 fixed and float, on the M0 fixed, and
on the M4 fixed with malformed SLCAN lines written among the frames; the SIL (gear_fw over vcan, in one
user-mode Linux boot where the kernel has no CAN: sil.testing.sil_batch) of the same scenario for both
numeric builds.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytestmark = pytest.mark.slow  # QEMU runs and one user-mode Linux boot, about a minute

ROOT = Path(__file__).resolve().parents[1]
DURATION = 20.0
ENGAGE = 10.0
LSB = 1e-5  # one count of GearTorqueCmd.Torque
#: Malformed lines the test writes before the state frame of sample MALFORMED_AT: a bad hex digit,
#: a wrong length for the DLC, an extended frame, an unknown command, and a line over the maximum.
MALFORMED = [b"t02G8" + b"00" * 8, b"t0208" + b"00" * 7, b"T000000208" + b"00" * 8, b"Q", b"t020" + b"1" * 40]
MALFORMED_AT = 1200


def _cfg(numeric: str, **kw: Any) -> Any:
    from sil.bus.runner import RunConfig

    args: dict[str, Any] = {"duration": DURATION, "engage": ENGAGE, **kw}
    return RunConfig(controller="gpc", numeric=numeric, progress=False, **args)


# ---------------------------------------------------------------- the SIL runs (where vcan is)


@pytest.fixture(scope="module")
def sil(build_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The SIL runs of the same scenario, both numeric builds, in one user-mode Linux boot."""
    from sil.testing import sil_batch

    out = tmp_path_factory.mktemp("pil_sil")
    sil_batch(out, build_dir, {f"sil-{n}": _cfg(n) for n in ("fixed", "float")})
    return out


# ---------------------------------------------------------------- the PIL runs (host)


@dataclass
class PilRun:
    out: Path
    status: int
    stats: dict[str, Any]
    run: dict[str, Any]


def _pil(out: Path, build: Path, numeric: str, inject: bool = False, target: str = "pil-m4") -> PilRun:
    from sil.bus import pil
    from sil.bus.runner import Runner

    out.mkdir(parents=True, exist_ok=True)
    status = 0
    if not inject:
        status = pil.run_pil(_cfg(numeric), out, build, target)
    else:
        fw, link = pil.make_pil("pil-m4", numeric, build, out)
        sent = {"state": 0}

        def factory(ids: list[int]) -> pil.SlcanLink:
            link.ids = frozenset(ids)
            send = link.send

            def send_with_garbage(can_id: int, data: bytes, own: bool = True) -> None:
                if can_id == 0x020:
                    if sent["state"] == MALFORMED_AT:
                        link.write_raw(b"".join(m + b"\r" for m in MALFORMED))
                    sent["state"] += 1
                send(can_id, data, own)

            link.send = send_with_garbage  # type: ignore[method-assign]
            return link

        Runner(_cfg(numeric), out, fw, bus_factory=factory).run()
    stats = json.loads((out / "firmware_stats.json").read_text())
    return PilRun(out, status, stats, json.loads((out / "run.json").read_text()))


@pytest.fixture(scope="module")
def pil_runs(build_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, PilRun]:
    base = tmp_path_factory.mktemp("pil")
    return {
        "fixed": _pil(base / "fixed", build_dir, "fixed"),
        "float": _pil(base / "float", build_dir, "float"),
        "malformed": _pil(base / "malformed", build_dir, "fixed", inject=True),
        "m0": _pil(base / "m0", build_dir, "fixed", target="pil-m0"),
    }


def _torque(d: Path) -> np.ndarray:
    from sil.analysis.trace import read_trace

    return read_trace(d / "trace.csv").u_cmd


@pytest.mark.parametrize("name", ["fixed", "m0"])
def test_pil_run_chaos_before_and_control_after(
    pil_runs: dict[str, PilRun], build_dir: Path, name: str
) -> None:
    from sil.analysis.metrics import analyse

    r = pil_runs[name]
    assert r.status == 0 and r.run["error"] is None
    assert r.run["samples"] == round(DURATION / 0.01)
    c = r.run["counts"]
    assert c["torque_answered"] == c["ticks_sent"] == r.run["samples"]
    s = r.stats
    assert s["reason"] == "closed" and s["qemu_status"] == 0 and not s["fault"]
    # the image stepped once per tick (plus its hello) and took every frame the runner sent
    assert s["ticks"] == r.run["samples"] + 1 and s["tick_rejected"] == 0
    assert s["state_rx"] == c["state_sent"] and s["command_rx"] == c["command_sent"]
    assert s["rejected_rx"] == 0 and s["malformed"] == 0
    # a miss can only be the emulated clock seen a whole period off (gear_pil_main.c), never a slow step
    assert s["deadline_misses"] == s["clock_glitches"] <= 2 and s["app_deadline_misses"] == 0, s
    m = analyse(r.out, build=build_dir)
    lyap = m["lyapunov"]
    assert lyap["before_max_abs_u"] == 0.0  # OFF before engagement: the torque is the safe 0
    assert lyap["before"] > 0.02, lyap  # chaos
    assert lyap["after"] < -0.05, lyap  # controlled
    # the host core library (same numeric build) replays the PIL loop exactly
    assert lyap["replay_check"]["first_u_mismatch_sample"] == -1, lyap["replay_check"]
    u = _torque(r.out)
    k = round(ENGAGE / 0.01)
    assert np.all(u[:k] == 0.0) and np.count_nonzero(u[k:]) > 0.9 * (len(u) - k)


def test_pil_instruction_counts_are_measured(pil_runs: dict[str, PilRun]) -> None:
    for name in ("fixed", "float", "m0"):
        s = pil_runs[name].stats
        assert s["periods_measured"] > 0.5 * pil_runs[name].run["samples"], s
        # the application's part within the whole period; the step within the period
        assert 500 < s["insn_app_mean"] <= s["insn_app_max"] < s["insn_per_period_max"], s
        assert s["insn_per_step_max"] < s["insn_per_period_max"], s
        assert s["insn_app_mean"] < s["insn_per_period_mean"], s


@pytest.mark.parametrize("name", ["fixed", "m0"])
def test_fixed_point_pil_torque_equals_the_sil_count_for_count(
    pil_runs: dict[str, PilRun], sil: Path, name: str
) -> None:
    u_pil = np.round(_torque(pil_runs[name].out) / LSB)
    u_sil = np.round(_torque(sil / "sil-fixed") / LSB)
    assert len(u_pil) == len(u_sil) == round(DURATION / 0.01)
    assert np.count_nonzero(u_sil) > 500  # the comparison covers the controlled part
    assert np.array_equal(u_pil, u_sil), f"first difference at sample {int(np.argmax(u_pil != u_sil))}"


def test_float_pil_torque_within_one_lsb_of_the_sil(pil_runs: dict[str, PilRun], sil: Path) -> None:
    u_pil = _torque(pil_runs["float"].out)
    u_sil = _torque(sil / "sil-float")
    assert len(u_pil) == len(u_sil) == round(DURATION / 0.01)
    assert np.count_nonzero(u_sil) > 500
    assert float(np.max(np.abs(u_pil - u_sil))) <= LSB * 1.001


def test_malformed_slcan_lines_are_counted_and_survived(pil_runs: dict[str, PilRun]) -> None:
    r = pil_runs["malformed"]
    s = r.stats
    assert r.run["error"] is None and s["reason"] == "closed" and s["qemu_status"] == 0
    assert s["malformed"] == len(MALFORMED) and s["too_long"] == 1, s
    assert s["lost_lines"] == 0 and s["uart_overruns"] == 0 and s["ring_drops"] == 0
    # every sample still answered, and the loop is the same as without them
    assert r.run["counts"]["torque_answered"] == r.run["samples"] == round(DURATION / 0.01)
    assert np.array_equal(_torque(r.out), _torque(pil_runs["fixed"].out))
    # the lines lost before the application are in the status frame (page 5, CanRxDropped)
    page5 = r.run["status"].get("page5", {})
    assert page5.get("RxDropped") == len(MALFORMED), page5


def _cli(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "sil", "run", *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env=env,
        timeout=120,
    )


def test_m0_float_and_missing_qemu_end_with_a_clear_message(tmp_path: Path) -> None:
    res = _cli("--target", "pil-m0", "--numeric", "float", "--out", str(tmp_path / "m0"), "--duration", "1")
    assert res.returncode != 0 and "pil-m0 runs fixed point only" in res.stderr, res.stderr
    env = dict(os.environ)
    env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + "/nonexistent"
    res = _cli(
        "--target",
        "pil-m4",
        "--numeric",
        "fixed",
        "--out",
        str(tmp_path / "noqemu"),
        "--duration",
        "1",
        env=env,
    )
    assert res.returncode != 0 and "qemu-system-arm not found" in res.stderr, res.stderr


def test_an_image_that_does_not_answer_ends_with_a_clear_message(tmp_path: Path, build_dir: Path) -> None:
    """QEMU started with its CPU stopped (-S): the image never answers; the runner gives up after its
    start-up timeout with a message naming what is silent, and the logs so far stay."""
    from sil.bus import RunError, pil
    from sil.bus.runner import Runner

    fw, link = pil.make_pil("pil-m4", "fixed", build_dir, tmp_path)
    fw.argv = ["-S", *fw.argv]
    fw.stop_timeout_s = 1.0

    def factory(ids: list[int]) -> pil.SlcanLink:
        link.ids = frozenset(ids)
        return link

    with pytest.raises(RunError, match="sent no frame on slcan:127.0.0.1"):
        Runner(_cfg("fixed", duration=1.0, engage=0.5), tmp_path, fw, bus_factory=factory).run()
    assert (tmp_path / "run.json").exists() and (tmp_path / "config.json").exists()
    assert (tmp_path / "firmware.log").exists()
    assert "sent no frame" in json.loads((tmp_path / "run.json").read_text())["error"]
