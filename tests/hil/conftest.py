"""Fixtures of the hil suite: skip without vcan0, one capture file per test (its path printed
when the test fails; can-utils' candump logs the bus, python-can writes the ASC file), the
simulated drives as processes (shared, restarted when killed)."""

from __future__ import annotations

import time
from collections.abc import Generator, Iterator
from pathlib import Path

import pytest

from tests.hil.rig import (
    CAPTURE_DIR,
    NODES,
    VCAN,
    Allowance,
    Capture,
    DriveProcesses,
    vcan_missing_reason,
)

_RUN_DIR = CAPTURE_DIR / time.strftime("%Y%m%d-%H%M%S")
_FAILED_CAPTURES: list[str] = []
_ALLOWANCE: list[Allowance] = []


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    reason = vcan_missing_reason(VCAN)
    if reason is None:
        return
    skip = pytest.mark.skip(reason=reason)
    for item in items:
        if "hil" in item.keywords:
            item.add_marker(skip)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(
    item: pytest.Item, call: pytest.CallInfo[None]
) -> Generator[None, pytest.TestReport, None]:
    outcome = yield
    report: pytest.TestReport = outcome.get_result()
    path = getattr(item, "hil_capture_path", None)
    if path is not None and report.failed:
        report.sections.append(("hil capture", f"candump-style capture of this test: {path}"))
        if str(path) not in _FAILED_CAPTURES:
            _FAILED_CAPTURES.append(str(path))


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    for a in _ALLOWANCE:
        terminalreporter.section("hil timing")
        terminalreporter.write_line(str(a))
    if _FAILED_CAPTURES:
        terminalreporter.section("hil captures of failed tests")
        for p in _FAILED_CAPTURES:
            terminalreporter.write_line(p)


@pytest.fixture(scope="session")
def drive_procs() -> Iterator[DriveProcesses]:
    procs = DriveProcesses(NODES, _RUN_DIR / "logs")
    try:
        yield procs
    finally:
        procs.close()


@pytest.fixture(scope="session")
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
