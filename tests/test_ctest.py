"""Runs each C unit test of the CMake build (ctest) as one pytest test, so one command reports all."""

from __future__ import annotations

import json
import subprocess

import pytest
from conftest import BUILD


def _ctest_names() -> list[str]:
    if not (BUILD / "CTestTestfile.cmake").exists():
        return []
    out = subprocess.run(
        ["ctest", "--show-only=json-v1"], cwd=BUILD, capture_output=True, text=True, check=True
    ).stdout
    return [t["name"] for t in json.loads(out).get("tests", [])]


NAMES = _ctest_names()


def test_ctest_suite_is_not_empty() -> None:
    assert NAMES, f"ctest lists no tests in {BUILD}: the C unit tests are missing from the build"


@pytest.mark.parametrize("name", NAMES)
def test_c_unit(name: str) -> None:
    proc = subprocess.run(
        ["ctest", "--output-on-failure", "-R", f"^{name}$"], cwd=BUILD, capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
