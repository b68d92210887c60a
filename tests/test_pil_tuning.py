"""The PIL image takes gear_fw's tuning options (firmware/app/gear_app_opts.h, from QEMU's semihosting
command line; sil/bus/pil.py passes RunConfig.firmware_tuning_args()).

One short lock-step run (10 tau: chaos for 5, the constrained GPC with a non-default tuning for 5) on
pil-m4 in fixed point against the SIL (gear_fw over vcan, same numeric build, same tuning): the torque
identical count for count; the host core replays the PIL trace exactly with the tuning and departs
from it with the default tuning (so the image did apply it). A value out of range and a combination
the core refuses: a clear error naming the option, a non-zero exit, the logs kept.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sil.testing import sil_batch, torque_counts

pytestmark = pytest.mark.slow  # one QEMU run and one user-mode Linux boot: about 15 s

DURATION = 10.0
ENGAGE = 5.0
#: Not the defaults (gear_gpc_default_cfg: unconstrained, lambda 0.1): the QP with a torque-change
#: limit that binds after engagement, a float and an integer option, a value written with 17 digits.
TUNING: dict[str, float] = {
    "gpc_constrained": 1,
    "gpc_lambda": 0.30000000000000004,
    "gpc_du_max": 0.02,
    "gpc_qp_iter_max": 8,
}


def _cfg(tuning: dict[str, float], **kw: Any) -> Any:
    from sil.bus.runner import RunConfig

    return RunConfig(
        controller="gpc",
        numeric="fixed",
        duration=DURATION,
        engage=ENGAGE,
        progress=False,
        tuning=tuning,
        **kw,
    )


@pytest.fixture(scope="module")
def runs(build_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    from sil.bus import pil

    base = tmp_path_factory.mktemp("pil_tuning")
    out = base / "pil"
    assert pil.run_pil(_cfg(TUNING), out, build_dir, "pil-m4") == 0
    return {"pil": out, **sil_batch(base / "sil", build_dir, {"sil": _cfg(TUNING)})}


def test_tuned_pil_torque_equals_the_sil_count_for_count(runs: dict[str, Path]) -> None:
    u_pil, u_sil = torque_counts(runs["pil"]), torque_counts(runs["sil"])
    assert len(u_pil) == len(u_sil) == round(DURATION / 0.01)
    k = round(ENGAGE / 0.01)
    assert np.all(u_sil[:k] == 0) and np.count_nonzero(u_sil[k:]) > 0.9 * (len(u_sil) - k)
    assert np.array_equal(u_pil, u_sil), f"first difference at sample {int(np.argmax(u_pil != u_sil))}"
    # the torque-change limit binds: the moves after engagement reach du_max (2000 counts)
    assert int(np.max(np.abs(np.diff(u_pil[k:])))) == round(TUNING["gpc_du_max"] / 1e-5)
    # the image got the options as the rig passed them, and the run's files record the tuning
    log = (runs["pil"] / "firmware.log").read_text()
    assert "PIL TUNING --gpc-constrained 1 --gpc-lambda 0.30000000000000004 --gpc-du-max 0.02" in log
    for d in runs.values():
        assert json.loads((d / "config.json").read_text())["tuning"] == TUNING
    stats = json.loads((runs["pil"] / "firmware_stats.json").read_text())
    assert stats["reason"] == "closed" and stats["qemu_status"] == 0 and stats["controller_faults"] == 0


def test_the_image_applied_the_tuning(runs: dict[str, Path], build_dir: Path) -> None:
    """The host core (same numeric build) replays the PIL loop exactly with the tuning, not without."""
    from sil.analysis.trace import read_trace
    from sil.loop import OfflineLoop, verify

    tr = read_trace(runs["pil"] / "trace.csv")
    assert verify(OfflineLoop(_cfg(TUNING), build_dir), tr)["first_u_mismatch_sample"] == -1
    default = verify(OfflineLoop(_cfg({}), build_dir), tr)["first_u_mismatch_sample"]
    assert default >= round(ENGAGE / 0.01), default  # the same until engagement, then not


@pytest.mark.parametrize(
    ("tuning", "message"),
    [
        ({"gpc_lambda": 0.0}, "--gpc-lambda 0.0: not a number in [1e-12, 1e+06]"),
        ({"gpc_qp_iter_max": 65}, "--gpc-qp-iter-max 65: not an integer in [1, 64]"),
        # each in range, refused together (gear_ctrl_cfg_check), in gear_fw's words
        ({"gpc_constrained": 1, "gpc_lambda": 1e-12}, "gpc.lambda = 1e-12, allowed [0.001, 1e+06]"),
    ],
)
def test_a_bad_tuning_is_a_clear_error_with_the_logs_kept(
    build_dir: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    tuning: dict[str, float],
    message: str,
) -> None:
    from sil.bus import pil

    out = tmp_path / "bad"
    assert pil.run_pil(_cfg(tuning), out, build_dir, "pil-m4") == 1
    err = capsys.readouterr().err
    assert f"the PIL image refused its tuning: {message}" in err, err
    assert f"PIL CONFIG {message}" in (out / "firmware.log").read_text()
    stats = json.loads((out / "firmware_stats.json").read_text())
    assert stats["qemu_status"] == 2  # GEAR_PIL_EXIT_CONFIG: before the first step
    assert json.loads((out / "config.json").read_text())["tuning"] == tuning
    assert (out / "run.json").exists()
