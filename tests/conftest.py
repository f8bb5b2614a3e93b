"""Shared fixtures: unique virtual CAN channels and zenoh ports, a frame recorder on the bus,
and a check that fails any test which leaves a thread running (python-can's conftest idea)."""

from __future__ import annotations

import compileall
import gc
import itertools
import os
import threading
import time
from collections.abc import Generator, Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import can
import pytest

from tests.hil.rig import raise_receive_buffer
from tests.ports import free_port

if TYPE_CHECKING:
    from tests.service_rig import ServiceRig

_counter = itertools.count()

_ROOT = Path(__file__).resolve().parent.parent
_PACKAGES = (
    "calib", "client", "config", "daemon", "drivers", "protocol", "simulators", "workstation",
)


def pytest_sessionstart(session: pytest.Session) -> None:
    """Compile the project's modules before any test runs. Where PYTHONDONTWRITEBYTECODE is
    set, a module first imported inside a test (``client.cli`` by the demo, say) is compiled
    from source holding the GIL, which stalls the robot service running in the same process
    (installed packages get their bytecode from ``[tool.uv] compile-bytecode``)."""
    for name in _PACKAGES:
        if (_ROOT / name).is_dir():
            compileall.compile_dir(_ROOT / name, quiet=1, workers=1)


_FAILED_CAPTURES: list[str] = []


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(
    item: pytest.Item, call: pytest.CallInfo[None]
) -> Generator[None, pytest.TestReport, None]:
    """A failing test that kept a capture of its bus (``item.hil_capture_path``, the hil runs)
    names it in its report and in the summary."""
    outcome = yield
    report: pytest.TestReport = outcome.get_result()
    path = getattr(item, "hil_capture_path", None)
    if path is not None and report.failed:
        report.sections.append(("hil capture", f"candump-style capture of this test: {path}"))
        if str(path) not in _FAILED_CAPTURES:
            _FAILED_CAPTURES.append(str(path))


_DESELECTED_SLOW: list[str] = []


def pytest_deselected(items: list[pytest.Item]) -> None:
    _DESELECTED_SLOW.extend(i.nodeid for i in items if i.get_closest_marker("slow") is not None)


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    """Say where the deselected end-to-end tier is (``pytest tests/test_demo.py`` alone would
    otherwise report only "deselected"), and list the hil captures of failed tests."""
    if _DESELECTED_SLOW and "not slow" in str(terminalreporter.config.option.markexpr or ""):
        terminalreporter.write_line(
            f"{len(_DESELECTED_SLOW)} end-to-end tests (marked slow) were not run: "
            "`uv run pytest -m slow` runs them (.ci/run does)"
        )
    if _FAILED_CAPTURES:
        terminalreporter.section("hil captures of failed tests")
        for p in _FAILED_CAPTURES:
            terminalreporter.write_line(p)


@pytest.fixture
def channel() -> str:
    """A virtual CAN channel no other test uses."""
    return f"t{os.getpid()}-{next(_counter)}"


@pytest.fixture
def port() -> int:
    """A TCP port no listener holds, outside the ephemeral range (:mod:`tests.ports`)."""
    return free_port()


#: The recorder's flush marker: an extended (29-bit) identifier, which no CANopen node reads.
FLUSH_MARKER_ID = 0x1F7FF1A5


class BusRecorder(can.Listener):
    """Records every frame seen on a channel, with a monotonic receive time (on SocketCAN the
    kernel's receive timestamp, moved to the monotonic clock).

    Its receive thread runs behind the senders by a few frames (more on a loaded machine), so a
    test that asserts on what was sent calls :meth:`flush` first. On SocketCAN the kernel
    drops what does not fit in the socket's receive buffer (the default holds about a second
    of the hil suite's traffic; a starved test process once lost its flush marker that way in
    CI): the buffer is raised to :data:`tests.hil.rig.RECORDER_RCVBUF` bytes."""

    def __init__(self, channel: str, interface: str = "virtual") -> None:
        self._interface = interface
        self._channel = channel
        self.bus = can.Bus(interface=interface, channel=channel, receive_own_messages=False)
        if interface == "socketcan":
            raise_receive_buffer(self.bus)
        self.frames: list[tuple[float, can.Message]] = []
        self._lock = threading.Lock()
        self._marker_seen = threading.Condition(self._lock)
        self._markers_sent = 0
        self._markers_seen = 0
        self._marker_bus: can.BusABC | None = None
        self.notifier = can.Notifier(self.bus, [self], timeout=0.05)

    def on_message_received(self, msg: can.Message) -> None:
        with self._lock:
            if msg.is_extended_id and msg.arbitration_id == FLUSH_MARKER_ID:
                self._markers_seen = max(self._markers_seen, int.from_bytes(msg.data, "little"))
                self._marker_seen.notify_all()
                return
            t = time.monotonic()
            if self._interface == "socketcan":  # the kernel's receive time, on this clock
                t -= max(0.0, time.time() - msg.timestamp)
            self.frames.append((t, msg))

    def flush(self, timeout_s: float = 15.0) -> None:
        """Return once every frame sent on the channel before this call has been recorded.

        Sends a marker from a second bus on the channel and waits for it to come out of the
        recorder's receive queue, which is first in, first out: what was queued before the
        marker has then been recorded. The marker itself is not recorded."""
        if self._marker_bus is None:
            self._marker_bus = can.Bus(
                interface=self._interface, channel=self._channel, receive_own_messages=False
            )
        with self._lock:
            self._markers_sent += 1
            seq = self._markers_sent
        marker = can.Message(
            arbitration_id=FLUSH_MARKER_ID, is_extended_id=True, data=seq.to_bytes(4, "little")
        )
        self._marker_bus.send(marker)
        with self._lock:
            seen = self._marker_seen.wait_for(
                lambda: self._markers_seen >= seq or self.notifier.exception is not None,
                timeout_s,
            )
        if self.notifier.exception is not None:
            raise RuntimeError(
                f"bus recorder: its receive thread failed: {self.notifier.exception!r}"
            ) from self.notifier.exception
        if not seen:
            raise TimeoutError(
                f"bus recorder: flush marker {seq} not seen in {timeout_s} s (a receive thread "
                f"starved that long, or a receive buffer that overflowed and lost frames)"
            )

    def since(self, t0: float, cob_id: int | None = None) -> list[tuple[float, can.Message]]:
        with self._lock:
            return [
                (t, m)
                for t, m in self.frames
                if t >= t0 and (cob_id is None or m.arbitration_id == cob_id)
            ]

    def send(self, cob_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))

    def close(self) -> None:
        self.notifier.stop()
        self.bus.shutdown()
        if self._marker_bus is not None:
            self._marker_bus.shutdown()


@pytest.fixture
def recorder(channel: str) -> Iterator[BusRecorder]:
    rec = BusRecorder(channel)
    yield rec
    rec.close()


_GC_MODULE: list[str] = [""]


@pytest.fixture(autouse=True)
def quiet_garbage_collector(request: pytest.FixtureRequest) -> None:
    """Collect, then freeze, what earlier tests left: a full collection over a heap grown by
    hundreds of tests pauses every thread long enough (>100 ms seen) to look like a lost
    drive heartbeat or a late SYNC to the real-time parts under test.

    What is frozen stays frozen, so each test collects only what the previous one left
    (microseconds; unfreezing after each test made every collection a full one, 60-100 ms
    per test, a tenth of the suite); the first test of each module unfreezes and collects
    everything once (a finished module's shared rigs)."""
    module = getattr(request.node.module, "__name__", "")
    if module != _GC_MODULE[0]:
        _GC_MODULE[0] = module
        gc.unfreeze()
    gc.collect()
    gc.freeze()


@pytest.fixture(autouse=True)
def no_leaked_threads() -> Iterator[None]:
    before = set(threading.enumerate())
    yield
    deadline = time.monotonic() + 3.0
    while True:
        leaked = [
            t
            for t in threading.enumerate()
            if t not in before
            and t.is_alive()
            and not t.name.startswith(("asyncio", "ThreadPoolExecutor"))
        ]
        if not leaked or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    assert not leaked, f"test leaked threads: {[t.name for t in leaked]}"


@pytest.fixture
def svc(channel: str, tmp_path: Path) -> Iterator[ServiceRig]:
    """The robot service started (DISABLED) with its drives, recorder and a ``ws1`` client."""
    from tests.service_rig import ServiceRig

    rig = ServiceRig(channel, tmp_path)
    try:
        rig.wait_started()
        yield rig
    finally:
        rig.close()


@pytest.fixture
def ready(svc: ServiceRig) -> ServiceRig:
    """:func:`svc` enabled and homed by ``ws1``, which therefore commands the robot."""
    svc.enable_home()
    return svc
