"""Fixtures of the hil suite: skip without vcan0, one capture file per test (its path printed
when the test fails, by tests/conftest.py; can-utils' candump logs the bus, python-can writes
the ASC file), the simulated drives as processes (shared, restarted when killed)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.hil.rig import (
    HIL_REQUIRED,
    NODES,
    RUN_DIR,
    VCAN,
    Allowance,
    Capture,
    DriveProcesses,
    hil_required,
    vcan_missing_reason,
)

_RUN_DIR = RUN_DIR
_ALLOWANCE: list[Allowance] = []


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    reason = vcan_missing_reason(VCAN)
    if reason is None:
        return
    if hil_required():
        raise pytest.UsageError(f"{HIL_REQUIRED} is set but {reason}")
    skip = pytest.mark.skip(reason=reason)
    for item in items:
        if "hil" in item.keywords:
            item.add_marker(skip)


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    for a in _ALLOWANCE:
        terminalreporter.section("hil timing")
        terminalreporter.write_line(str(a))


@pytest.fixture(scope="module")
def drive_procs() -> Iterator[DriveProcesses]:
    """The four drive processes of this module's tests, ended with the module: the safety
    tests on vcan0 (tests/test_robot_safety.py) start drives of the same node ids."""
    procs = DriveProcesses(NODES, _RUN_DIR / "logs")
    try:
        yield procs
    finally:
        procs.close()


@pytest.fixture(scope="module")
def allowance(drive_procs: DriveProcesses, request: pytest.FixtureRequest) -> Allowance:
    """The scheduling allowance of this guest (:class:`Allowance`), measured once, before the
    first test that needs it, with the drives up; printed and added to the timing bounds."""
    cap = Capture(_RUN_DIR / "allowance.asc")
    try:
        drive_procs.ensure_running(cap)
        a = Allowance.measure(cap, NODES)
    finally:
        cap.close()
    _ALLOWANCE.append(a)
    reporter = request.config.pluginmanager.get_plugin("terminalreporter")
    if reporter is not None:
        reporter.write_line("")
        reporter.write_line(f"hil: {a}")
    return a


@pytest.fixture
def capture(request: pytest.FixtureRequest) -> Iterator[Capture]:
    path = _RUN_DIR / f"{request.node.name}.asc"
    request.node.hil_capture_path = path
    cap = Capture(path)
    try:
        yield cap
    finally:
        cap.close()


@pytest.fixture
def drives(drive_procs: DriveProcesses, capture: Capture) -> DriveProcesses:
    """The four drive processes, all alive and heartbeating on vcan0."""
    drive_procs.ensure_running(capture)
    return drive_procs


@pytest.fixture
def run_dir() -> Path:
    _RUN_DIR.mkdir(parents=True, exist_ok=True)
    return _RUN_DIR
