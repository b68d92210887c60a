"""libFuzzer on the CAN decoders and the application's supervision, under ASan and UBSan, for a fixed time.

The target is firmware/can/fuzz/fuzz_gear_can.c (its header says what it feeds and which invariants
abort), built by tests/can_fuzz_build.py (shared with the long run, tests/bench/bench_fuzz.py). A
missing tool is a failure with the reason, not a skip.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import can_fuzz_build as fz
import pytest
from conftest import BUILD

FUZZ_SECONDS = 15


@pytest.mark.slow
def test_fuzz_decoders_and_supervision(tmp_path: Path) -> None:
    try:
        exe = fz.build(tmp_path, BUILD)
    except fz.FuzzBuildError as exc:
        pytest.fail(str(exc))
    corpus = tmp_path / "corpus"
    fz.seed(corpus)
    proc = subprocess.run(
        [
            str(exe),
            f"-max_total_time={FUZZ_SECONDS}",
            "-seed=1",
            f"-max_len={fz.MAX_LEN}",
            "-print_final_stats=1",
        ]
        + [str(corpus)],
        capture_output=True,
        text=True,
        timeout=FUZZ_SECONDS + 60,
        cwd=tmp_path,
    )
    log = proc.stderr[-4000:]
    assert proc.returncode == 0, f"the fuzzer found a problem (exit {proc.returncode}):\n{log}"
    assert not fz.findings(proc.stderr, tmp_path), log
    assert "Done" in proc.stderr, log
    stats = [line for line in proc.stderr.splitlines() if line.startswith("stat::number_of_executed_units")]
    runs = [int(line.split()[-1]) for line in stats]
    assert runs and runs[0] > 1000, log  # it really ran
