"""Shared fixtures: where the project and its CMake build live."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BUILD = Path(os.environ.get("GEAR_BUILD", ROOT / "build"))


@pytest.fixture(scope="session")
def root() -> Path:
    return ROOT


@pytest.fixture(scope="session")
def build_dir() -> Path:
    """The CMake build made by ./gear; tests fail (not skip) when it is missing."""
    if not (BUILD / "CMakeCache.txt").exists():
        pytest.fail(f"no CMake build at {BUILD}: run the tests through ./gear test")
    return BUILD
