"""sil.bus.canenv: a real vcan bus natively or in user-mode Linux, never a skip.

One boot carries every check that needs the bus (each UML boot costs about 2 s): a probe script
runs inside, does a python-can round trip on vcan0, records what it saw in a JSON file on the host
and exits with a chosen status; the host side asserts on all of it.
"""

from __future__ import annotations

import json
import sys
import textwrap
from pathlib import Path

import pytest

from sil.bus import canenv

pytestmark = pytest.mark.slow  # user-mode Linux boots

PROBE = textwrap.dedent(
    """
    import json, os, sys
    import can

    out = {"cwd": os.getcwd(), "token": os.environ.get("GEAR_TEST_TOKEN")}
    out["iface_type"] = open("/sys/class/net/vcan0/type").read().strip()
    with can.Bus(channel="vcan0", interface="socketcan") as a, \
            can.Bus(channel="vcan0", interface="socketcan") as b:
        a.send(can.Message(arbitration_id=0x123, data=bytes(range(8)), is_extended_id=False))
        got = b.recv(timeout=2.0)
        b.send(can.Message(arbitration_id=0x124, data=bytes(got.data[::-1]), is_extended_id=False))
        back = a.recv(timeout=2.0)
    out["b_got"] = [got.arbitration_id, list(got.data), got.timestamp > 0]
    out["a_got"] = [back.arbitration_id, list(back.data)]
    with open(sys.argv[1], "w") as f:
        json.dump(out, f)
    print("probe stdout line")
    print("probe stderr line", file=sys.stderr)
    sys.exit(7)
    """
)


@pytest.fixture(scope="module")
def probe_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[canenv.CompletedRun, dict, Path]:
    work = tmp_path_factory.mktemp("canenv")
    script = work / "probe.py"
    script.write_text(PROBE)
    result_file = work / "result.json"
    env = dict(__import__("os").environ, GEAR_TEST_TOKEN="tok en'$x")
    run = canenv.run_with_vcan(
        [sys.executable, str(script), str(result_file)], cwd=work, env=env, timeout_s=120
    )
    assert result_file.exists(), (
        f"probe wrote nothing; stderr:\n{run.stderr}\nconsole:\n{run.console[-2000:]}"
    )
    return run, json.loads(result_file.read_text()), work


def test_python_can_round_trip_on_vcan(probe_run: tuple[canenv.CompletedRun, dict, Path]) -> None:
    run, result, _ = probe_run
    assert result["iface_type"] == "280"  # ARPHRD_CAN
    assert result["b_got"] == [0x123, list(range(8)), True]
    assert result["a_got"] == [0x124, list(range(7, -1, -1))]


def test_exit_status_output_cwd_and_env_come_back(probe_run: tuple[canenv.CompletedRun, dict, Path]) -> None:
    run, result, work = probe_run
    assert run.returncode == 7
    assert run.stdout == "probe stdout line\n"
    assert "probe stderr line" in run.stderr
    assert result["cwd"] == str(work.resolve())
    assert result["token"] == "tok en'$x"  # quoting survives the trip into the guest


def test_environment_choice_matches_the_host(probe_run: tuple[canenv.CompletedRun, dict, Path]) -> None:
    run, _, _ = probe_run
    assert run.used_uml == (not canenv.host_has_can())
    if run.used_uml:
        # launch to "vcan0 up": measured, and well inside the timeout
        assert 0.0 < run.boot_s < 60.0
        assert run.wall_s >= run.boot_s


def test_missing_uml_binary_is_a_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("GEAR_UML", "/nonexistent/linux.uml")
    with pytest.raises(canenv.CanEnvError, match=r"user-mode-linux.*kmod"):
        canenv.run_with_vcan(["true"], mode="uml", timeout_s=10)


def test_native_mode_without_host_can_is_a_clear_error() -> None:
    if canenv.host_has_can():
        assert canenv.run_with_vcan(["true"], mode="native", timeout_s=10).returncode == 0
    else:
        with pytest.raises(canenv.CanEnvError, match="no vcan"):
            canenv.run_with_vcan(["true"], mode="native", timeout_s=10)


@pytest.mark.parametrize("bad", ["", "vcan0 up", "a" * 16, "x;rm"])
def test_bad_interface_name_is_refused(bad: str) -> None:
    with pytest.raises(ValueError, match="interface name"):
        canenv.run_with_vcan(["true"], iface=bad, timeout_s=10)


def test_timeout_kills_the_guest_and_keeps_output(tmp_path: Path) -> None:
    with pytest.raises(canenv.CanEnvTimeout, match="did not finish within") as info:
        canenv.run_with_vcan(
            ["sh", "-c", "echo before-sleep; echo err-before >&2; exec sleep 60"], cwd=tmp_path, timeout_s=8
        )
    assert info.value.partial.stdout == "before-sleep\n"
    assert "err-before" in info.value.partial.stderr


def test_live_stderr_streams_the_guest_output(capfd: pytest.CaptureFixture[str]) -> None:
    run = canenv.run_with_vcan(
        ["sh", "-c", "echo out-line; echo live-line >&2; exit 4"], timeout_s=60, live_stderr=True
    )
    assert run.returncode == 4 and run.stdout == "out-line\n"
    err = capfd.readouterr().err
    assert "live-line" in err + run.stderr  # streamed in UML, captured natively
    assert "Powering off" not in err


def test_console_forwarding_drops_the_power_off_line_split_across_reads(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """The guest console is a tty (CR LF): a read that ends between the CR and the LF of the
    power-off line must not let it through as a progress redraw; a real redraw (CR alone) passes."""
    import os
    import threading
    import time

    r, w = os.pipe()

    def guest() -> None:
        for part in (b"bar 1\rbar 2\r", b"\nlive-line\r\nPowering off.\r", b"\n"):
            os.write(w, part)
            time.sleep(0.2)  # each part its own read
        os.close(w)

    t = threading.Thread(target=guest)
    t.start()
    canenv._forward_console(r)
    t.join()
    err = capsys.readouterr().err
    assert "Powering off" not in err
    assert err == "bar 1\rbar 2\nlive-line\n"
