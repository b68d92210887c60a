"""Lint as CI runs it: ruff (lint and format) on sil/ and tests/, mypy --strict on sil/."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def _run(*argv: str) -> subprocess.CompletedProcess[str]:
    tool = BIN / argv[0]
    if not tool.exists():
        pytest.fail(f"{tool} is not installed (./gear setup installs the test extra of pyproject.toml)")
    return subprocess.run([str(tool), *argv[1:]], cwd=ROOT, capture_output=True, text=True, timeout=600)


def test_ruff_check() -> None:
    r = _run("ruff", "check", "sil", "tests")
    assert r.returncode == 0, r.stdout + r.stderr


def test_ruff_format() -> None:
    r = _run("ruff", "format", "--check", "sil", "tests")
    assert r.returncode == 0, r.stdout + r.stderr


def test_mypy_strict_on_sil() -> None:
    r = _run("mypy", "--strict", "sil")
    assert r.returncode == 0, r.stdout + r.stderr


#: cppcheck's checks on every firmware source (the generated codec is cantools' and left out).
CPPCHECK_DIRS = ("firmware/core", "firmware/can", "firmware/app", "firmware/port", "firmware/testing")


@pytest.mark.slow
def test_cppcheck_on_firmware_warnings_as_errors() -> None:
    """cppcheck (warning, style, performance, portability) on firmware/, every finding an error but
    the reviewed false positives of firmware/cppcheck-suppressions.txt (each with its reason)."""
    import shutil

    exe = shutil.which("cppcheck")
    if exe is None:
        pytest.fail("cppcheck is not installed (Debian package cppcheck; ./gear installs .ci/apt-packages)")
    include_dirs = (*CPPCHECK_DIRS, "firmware/can/generated", "firmware/port/linux", "firmware/port/cortexm")
    includes = [f"-I{d}" for d in include_dirs]
    r = subprocess.run(
        [exe, "--enable=warning,style,performance,portability", "--std=c11", "--error-exitcode=1",
         "--inline-suppr", "--quiet", "-j2", "--suppress=missingIncludeSystem",
         "--suppressions-list=firmware/cppcheck-suppressions.txt", "-ifirmware/can/generated",
         *includes, *CPPCHECK_DIRS],
        cwd=ROOT, capture_output=True, text=True, timeout=900,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-6000:]
