"""The fault campaign's lock-step scenarios against the processor-in-the-loop targets (sil/bus/pil.py):
the application image in QEMU, faults injected on its SLCAN line (the injector's second node on the
same line, QEMU killed, restarted and stopped), each scenario judged by the same verdict as on the SIL
(sil/bus/campaign.py), with QEMU's own record of the UART in place of candump.

A selection that covers each kind of fault and each side that must see it, on the Cortex-M4 (float)
and the Cortex-M0 (fixed), through ``gear-sil faults``; the whole campaign on each target is
``gear-sil faults --target pil-m4 --controls`` (figures in the README).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

pytestmark = pytest.mark.slow  # QEMU runs, about a minute

ROOT = Path(__file__).resolve().parents[1]

M4 = [
    "state corrupted 20",  # the image's state supervisor: CRC, timeout, OFF in time
    "state forged, random",  # a second node on the line
    "command lost 60",  # the image's command supervisor
    "torque replayed",  # the actuator side (host) against the image's answers
    "tick forged, random",  # the image's SIL tick check
    "firmware restarted",  # QEMU killed, a new QEMU 50 samples later
    "firmware dead",
    "firmware hung",  # QEMU stopped: the run must end
]
M0 = ["state lost 20", "command forged, out of range", "torque forged, random", "firmware restarted"]


def _faults(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "sil", "faults", *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=900,
    )


def _campaign(out: Path, build: Path, target: str, names: list[str], *extra: str) -> dict[str, Any]:
    args = ["--target", target, "--out", str(out), "--build", str(build), *extra]
    for n in names:
        args += ["--scenario", n]
    res = _faults(*args)
    results = json.loads((out / "results.json").read_text()) if (out / "results.json").exists() else []
    return {"res": res, "results": {r["scenario"]: r for r in results}}


@pytest.fixture(scope="module")
def m4(build_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    return _campaign(tmp_path_factory.mktemp("pil_faults_m4"), build_dir, "pil-m4", M4, "--controls")


@pytest.fixture(scope="module")
def m0(build_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    return _campaign(tmp_path_factory.mktemp("pil_faults_m0"), build_dir, "pil-m0", M0)


def _failed(results: dict[str, Any]) -> dict[str, Any]:
    return {
        name: {k: c["detail"] for k, c in r["checks"].items() if not c["ok"]}
        for name, r in results.items()
        if not r["verdict"]
    }


@pytest.mark.parametrize("board", ["m4", "m0"])
def test_every_pil_scenario_passes_its_verdict(request: pytest.FixtureRequest, board: str) -> None:
    got = request.getfixturevalue(board)
    res, results = got["res"], got["results"]
    names = ["clean", *(M4 if board == "m4" else M0)]
    assert set(names) <= set(results), (sorted(results), res.stderr[-2000:])
    assert not _failed(results), _failed(results)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    for n in names:  # the frame record is QEMU's own, and the image counted what it got
        detail = results[n]["checks"]["frames logged"]["detail"]
        assert "0 missing, 0 extra; the image's" in detail and "against QEMU's record" in detail, detail


def test_the_image_itself_counts_the_faults_on_its_side(m4: dict[str, Any]) -> None:
    r = m4["results"]
    # rejections by cause in the image's own report (its supervisors, on the Cortex-M4)
    assert r["state corrupted 20"]["detected"]["firmware.state"] == {"crc": 20, "timeout": 1}
    assert r["tick forged, random"]["detected"]["firmware.tick"] == {"refused": 800}
    assert r["command lost 60"]["detected"]["firmware.command"] == {"timeout": 1}
    # the image was killed and a new one answered; the hung one ended the run with the runner's message
    events = [e["kind"] for e in r["firmware restarted"]["events"]]
    assert events.count("kill_firmware") == 1 and "firmware" in events, events
    assert "the firmware is silent" in (r["firmware hung"]["error"] or "")


def test_the_negative_controls_fail_their_check_on_pil(m4: dict[str, Any]) -> None:
    controls = {n: r for n, r in m4["results"].items() if n.startswith("control:")}
    assert len(controls) == 3, sorted(m4["results"])
    for name, r in controls.items():
        assert r["verdict"], (name, r["checks"])  # the check the control names failed


def test_a_lost_uart_line_fails_the_frame_check(m4: dict[str, Any], tmp_path: Path) -> None:
    """The PIL frame check reads QEMU's record: one image line taken out of it is seen."""
    from sil.bus import campaign

    res = m4["res"]
    out = Path(res.args[res.args.index("--out") + 1])
    src = out / campaign.slug("torque replayed")
    d = tmp_path / "copy"
    shutil.copytree(src, d)
    raw = (d / "uart.log").read_bytes()
    cut = raw.index(b"\rt010") + 1  # the image's first torque frame line
    (d / "uart.log").write_bytes(raw[:cut] + raw[raw.index(b"\r", cut) + 1 :])
    sc = campaign.by_name(["torque replayed"], "pil-m4")[0]
    check = campaign.judge(sc, d, out / "clean")["checks"]["frames logged"]
    assert not check["ok"] and "1 extra" in check["detail"], check


def test_a_scenario_without_a_pil_form_is_refused(tmp_path: Path, build_dir: Path) -> None:
    res = _faults(
        "--target", "pil-m4", "--scenario", "bus down 50", "--out", str(tmp_path), "--build", str(build_dir)
    )
    assert res.returncode == 2 and "has no form on pil-m4" in res.stderr, res.stderr
    from sil.bus import RunError, pil
    from sil.bus.faults import Fault
    from sil.bus.runner import RunConfig

    cfg = RunConfig(faults=(Fault("bus_down", start=10),), progress=False)
    with pytest.raises(RunError, match="bus_down needs a SocketCAN interface"):
        pil.pil_runner(cfg, tmp_path, build_dir, "pil-m4")
