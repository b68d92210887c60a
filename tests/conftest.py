"""Shared fixtures: where the project and its CMake build live; how the suite is split between workers.

``./gear test`` runs pytest on two workers (pytest-xdist, ``-n 2 --dist loadgroup``;
GEAR_TEST_WORKERS=0 runs it in one process). Every test file is one unit of work (its group), so a
module- or session-scoped fixture (one user-mode Linux batch, one ARM build) is made once, on one
worker. Files that must not run beside each other share a group: the ARM image builds (they write
the same build/arm-* folders), the PIL image builds likewise, and, where the host kernel itself has
CAN, every file that runs on the bus (they would share the host's vcan0; inside user-mode Linux
each boot has its own). The longest files are handed out first, so that no long file starts last.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BUILD = Path(os.environ.get("GEAR_BUILD", ROOT / "build"))

#: Files that build into the same build/arm-* folders (test_arm_qemu and test_flash import
#: test_arm_images' build fixture).
ARM_BUILD_FILES = ("test_arm_images", "test_arm_qemu", "test_flash")
#: Files that build the PIL images (sil.bus.pil.pil_image: build/arm-pil-*: the PIL runs, the PIL
#: fault campaign, the PIL tuning).
PIL_BUILD_FILES = ("test_pil", "test_pil_faults", "test_pil_tuning")
#: Files whose runs need a CAN interface (sil.bus.canenv.run_with_vcan, or gear-sil commands that use it).
BUS_FILES = ("test_sil_bus", "test_faults", "test_linux_port", "test_canenv", *PIL_BUILD_FILES)
#: Handed out first on several workers, longest first (measured with --durations; the rest keep
#: their order; ./gear test passes --no-loadscope-reorder, or xdist would order the files by their
#: number of tests).
LONGEST_FIRST = (
    "test_sil_bus",  # 330 s serial (e6797b9, 2 cores): one user-mode Linux batch of bus runs
    "test_faults",  # 128 s: the fault campaign, one boot
    "test_pil_faults",  # 100 s (d91a02e): the fault campaign's selection on the PIL targets, with test_pil
    "test_core_closed_loop",  # 97 s
    "test_core_qp_oracle",  # 40 s
    "test_pil",  # 40 s
    "test_sweep_dask",  # 40 s
    "test_chaos",  # 32 s
    "test_lint",  # 32 s
    "test_can_fuzz",  # 18 s
    "test_canenv",  # 16 s
)


@pytest.fixture(scope="session")
def root() -> Path:
    return ROOT


@pytest.fixture(scope="session")
def build_dir() -> Path:
    """The CMake build made by ./gear; tests fail (not skip) when it is missing."""
    if not (BUILD / "CMakeCache.txt").exists():
        pytest.fail(f"no CMake build at {BUILD}: run the tests through ./gear test")
    return BUILD


def _native_can() -> bool:
    """Whether the bus files would run on this host's own vcan (sil.bus.canenv's choice)."""
    mode = os.environ.get("GEAR_CANENV", "auto")
    if mode == "uml":
        return False
    if mode == "native":
        return True
    from sil.bus import canenv

    return canenv.host_has_can()


@pytest.hookimpl(tryfirst=True)  # before xdist's own hook reads the groups
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if not hasattr(config, "workerinput"):  # one process: nothing to split, the usual order
        return
    shared_bus = _native_can()
    for item in items:
        stem = item.path.stem
        group = stem
        if stem in ARM_BUILD_FILES:
            group = "arm_build"
        elif shared_bus and stem in BUS_FILES:
            group = "host_vcan"
        elif stem in PIL_BUILD_FILES:
            group = "pil_build"
        item.add_marker(pytest.mark.xdist_group(group))
    rank = {stem: i for i, stem in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda it: rank.get(it.path.stem, len(rank)))  # stable: file order kept otherwise
