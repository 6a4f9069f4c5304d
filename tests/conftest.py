"""Shared fixtures. The project's config/ folder is the source of truth for every test."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
CONFIG_DIR = ROOT / "config"


@pytest.fixture
def config_dir() -> Path:
    return CONFIG_DIR


def pytest_configure(config: pytest.Config) -> None:
    # tests/test_vcan_vm.py: boots a qemu VM (tools/vcan-vm) for real SocketCAN; `-m "not vcan"`
    # leaves it out.
    config.addinivalue_line("markers", "vcan: needs the SocketCAN VM of tools/vcan-vm")
    # Slow checks (full-length runs, statistics over seeds): `make test-full`, which CI also
    # runs; `make test` leaves them out to stay fast.
    config.addinivalue_line("markers", "full: slow check, run by make test-full")


# The longest files first, longest first (pytest --durations, 2026-12-15): with `make test`'s
# two processes (pytest-xdist, --dist loadfile --no-loadscope-reorder) the first two go to
# different processes at once, so the longest overlaps the rest instead of ending the run;
# each process takes the next file when it is almost done with its last, so what is left at
# the end are short files that even out the two. In `make test-full` the two VM files are
# the first and the third: pytest-xdist hands out the first files in turn, so both go to
# one process, one after the other (tools/vcan-vm runs one VM at a time on the machine:
# otherwise the second process would wait idle for the lock).
# Files not named here follow in collection order.
LONG_FIRST = (
    "test_vcan_two_process.py",
    "test_drive.py",
    "test_sweep.py",
    "test_run_outputs.py",
    "test_report.py",
    "test_fault_matrix.py",
    "test_live.py",
    "test_bridge_backends.py",
    "test_canopen_conformance.py",
    "test_ideal_reference.py",
    "test_field.py",
    "test_motors_driver.py",
    "test_bench.py",
)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    rank = {name: i for i, name in enumerate(LONG_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(LONG_FIRST)))  # stable
