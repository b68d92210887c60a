"""The fault campaign (sil/bus/campaign.py) in lock-step on a real vcan bus: every scenario passes
its verdict, every negative control is caught, and the command line's report and exit status.

One ``gear-sil faults --controls`` run (one user-mode Linux boot where the kernel has no CAN) gives
the campaign; the verdicts are read from its results.json and checked again from the run
directories here, so a wrong verdict of the CLI cannot hide a failure.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from sil.bus import campaign
from sil.bus.faults import Fault
from sil.errors import ParameterError

ROOT = Path(__file__).resolve().parents[1]


def _gear_sil(*args: str, timeout: float = 1200) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "sil", *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout
    )


@pytest.fixture(scope="module")
def faults(build_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("faults")
    r = _gear_sil("faults", "--controls", "--out", str(out), "--build", str(build_dir))
    if not (out / "results.json").exists():
        pytest.fail(f"gear-sil faults wrote no results (status {r.returncode}):\n{r.stderr[-3000:]}")
    (out / "cli.json").write_text(
        json.dumps({"status": r.returncode, "stdout": r.stdout, "stderr": r.stderr})
    )
    return out


def _results(out: Path) -> dict[str, dict[str, Any]]:
    return {r["scenario"]: r for r in json.loads((out / "results.json").read_text())}


#: the campaign: one user-mode Linux boot, 39 lock-step runs, about 2 minutes
slow = pytest.mark.slow


@slow
@pytest.mark.parametrize("sc", campaign.SCENARIOS, ids=lambda s: campaign.slug(s.name))
def test_scenario_passes_its_verdict(faults: Path, sc: campaign.Scenario) -> None:
    r = _results(faults)[sc.name]
    failed = {k: c["detail"] for k, c in r["checks"].items() if not c["ok"]}
    assert r["verdict"] and not failed, failed
    # judged again from the run directory, with the clean run as the reference
    again = campaign.judge(sc, faults / campaign.slug(sc.name), faults / "clean")
    assert again["verdict"] and again["checks"].keys() == r["checks"].keys()
    # every run's frame log is complete against candump, and the run's end is what it must be
    assert again["checks"]["frames logged"]["ok"] and again["checks"]["end"]["ok"]
    if sc.react is not None:
        assert again["reaction_ms"] is not None and again["checks"]["safe reaction"]["ok"]
    if sc.recovers and sc.name != "clean":
        assert again["checks"]["control after"]["ok"]


@slow
@pytest.mark.parametrize("ctl", campaign.CONTROLS, ids=lambda c: campaign.slug(c.name))
def test_negative_control_is_caught(faults: Path, ctl: campaign.Control) -> None:
    r = _results(faults)[f"control: {ctl.name} ({ctl.scenario})"]
    assert r["verdict"], r["checks"]
    sc = campaign.by_name([ctl.scenario])[0]
    again = campaign.judge(sc, faults / "controls" / campaign.slug(ctl.name), faults / "clean")
    assert not again["checks"][ctl.fails]["ok"] and not again["verdict"]


@slow
def test_counts_match_the_contract(faults: Path) -> None:
    res = _results(faults)
    # a 1-bit-to-3-bit error is always caught by the CRC (CRC-8 0x1D: Hamming distance 4 at 64 bits)
    assert res["state corrupted 20"]["detected"]["firmware.state"]["crc"] == 20
    # random payloads: each passes the CRC with probability 2^-8, none passes everything
    for frame in ("state", "command", "torque", "status"):
        r = res[f"{frame} forged, random"]
        side = {"state": "firmware.state", "command": "firmware.command", "torque": "actuator"}.get(
            frame, "status"
        )
        crc = r["detected"][side]["crc"]
        assert campaign.FORGED - 20 <= crc <= campaign.FORGED, crc
    assert res["tick forged, random"]["detected"]["firmware.tick"]["refused"] == campaign.FORGED
    # the hung firmware ended the run where it hung, with everything before it kept
    hung = res["firmware hung"]
    assert "silent" in hung["error"]
    tr = (faults / "firmware_hung" / "trace.csv").read_text().splitlines()
    assert len(tr) - 1 == campaign.AT


@slow
def test_report_and_exit_status(faults: Path) -> None:
    cli = json.loads((faults / "cli.json").read_text())
    n = len(campaign.SCENARIOS) + len(campaign.CONTROLS)
    assert cli["status"] == 0, cli["stderr"][-2000:]
    assert f"{n} of {n} scenarios pass" in cli["stdout"]
    report = (faults / "report.md").read_text()
    rows = [
        line for line in report.splitlines() if line.startswith("| ") and not line.startswith("| scenario")
    ]
    assert len(rows) == n
    assert "| state lost 20 | drop:state 20 | firmware.state: timeout 1;" in report
    assert "Failed checks" not in report


def test_cli_refuses_an_unknown_scenario() -> None:
    r = _gear_sil("faults", "--scenario", "state lost forever", "--out", "/nonexistent")
    assert (
        r.returncode == 2 and "no scenario 'state lost forever'" in r.stderr and "state lost 20" in r.stderr
    )


def test_cli_lists_scenarios_and_controls() -> None:
    r = _gear_sil("faults", "--list")
    assert r.returncode == 0
    assert all(sc.name in r.stdout for sc in campaign.SCENARIOS)
    assert all(c.name in r.stdout for c in campaign.CONTROLS)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"kind": "forge_range", "frame": "status"}, "forge_range needs a frame"),
        ({"kind": "forge_range", "frame": "tick"}, "forge_range needs a frame"),
        ({"kind": "forge_counter", "frame": "status"}, "forge_counter needs a frame"),
        ({"kind": "drop", "frame": "tick"}, "frame"),
        ({"kind": "corrupt", "param": 65}, "corrupt flips param bits"),
        ({"kind": "melt"}, "kind"),
    ],
)
def test_bad_faults_are_refused(kw: dict[str, Any], match: str) -> None:
    with pytest.raises(ParameterError, match=match):
        Fault(**kw)
