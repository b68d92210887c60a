"""``gear-sil run`` / ``demo`` argument handling and the host-side failures (no bus needed)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from sil.bus.canenv import host_has_can

ROOT = Path(__file__).resolve().parents[1]


def _sil(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "sil", *args], cwd=ROOT, capture_output=True, text=True, env=env, timeout=120
    )


def test_missing_firmware_binary_is_a_clear_error(tmp_path: Path) -> None:
    r = _sil("run", "--build", str(tmp_path / "nobuild"), "--out", str(tmp_path / "o"))
    assert r.returncode == 2
    assert "firmware binary" in r.stderr and "not found" in r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.parametrize(
    ("args", "word"),
    [
        (["--act-delay", "-1"], "delay"),
        (["--act-bandwidth-hz", "0"], "bandwidth_hz"),
        (["--act-dac-lsb", "1e-7"], "dac_lsb"),
        (["--apply-offset", "0.02"], "apply_offset"),
        (["--duration", "0"], "duration"),
        (["--fe", "-3"], "f_e"),
        (["--gpc-lambda", "0"], "--gpc-lambda: gpc.lambda = 0 is out of range"),
        (
            ["--gpc-constrained", "1", "--gpc-lambda", "1e-4"],
            "--gpc-lambda: gpc.lambda = 0.0001 is out of range [0.001",
        ),
        (["--gpc-constrained", "1", "--gpc-u-max", "0"], "--gpc-u-max: gpc.u_max = 0 is out of range"),
        (
            ["--actuator", "hydraulic", "--act-bandwidth-hz", "200"],
            "--act-bandwidth-hz: bandwidth_hz must be inf",
        ),
    ],
)
def test_bad_parameters_are_one_line_errors(
    tmp_path: Path, args: list[str], word: str, build_dir: Path
) -> None:
    r = _sil("run", "--build", str(build_dir), "--out", str(tmp_path / "o"), *args)
    assert r.returncode == 2, r.stderr
    assert word in r.stderr and "Traceback" not in r.stderr


def test_runner_without_can_ends_cleanly_and_leaves_readable_files(tmp_path: Path) -> None:
    """On this host (no CAN in the kernel) the runner itself cannot open vcan0: a RunError."""
    if host_has_can("vcan0", create=False):
        iface = "vcan_absent0"
    else:
        iface = "vcan0"
    from sil.bus import RunError
    from sil.bus.runner import RunConfig, Runner

    out = tmp_path / "r"
    with pytest.raises(RunError, match=f"cannot open CAN interface {iface}"):
        Runner(RunConfig(iface=iface, duration=1.0, progress=False), out, None).run()
    run = json.loads((out / "run.json").read_text())
    assert run["error"].startswith("cannot open CAN interface")
    assert (out / "trace.csv").read_text().startswith("tau,x,y,u_cmd,u_applied,latency_us")
