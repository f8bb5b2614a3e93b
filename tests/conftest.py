"""Shared fixtures: unique virtual CAN channels and zenoh ports, a frame recorder on the bus,
and a check that fails any test which leaves a thread running (python-can's conftest idea)."""

from __future__ import annotations

import gc
import itertools
import os
import socket
import threading
import time
from collections.abc import Iterator

import can
import pytest

_counter = itertools.count()


@pytest.fixture
def channel() -> str:
    """A virtual CAN channel no other test uses."""
    return f"t{os.getpid()}-{next(_counter)}"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def port() -> int:
    return free_port()


class BusRecorder(can.Listener):
    """Records every frame seen on a channel, with a monotonic receive time."""

    def __init__(self, channel: str, interface: str = "virtual") -> None:
        self.bus = can.Bus(interface=interface, channel=channel, receive_own_messages=False)
        self.frames: list[tuple[float, can.Message]] = []
        self._lock = threading.Lock()
        self.notifier = can.Notifier(self.bus, [self], timeout=0.05)

    def on_message_received(self, msg: can.Message) -> None:
        with self._lock:
            self.frames.append((time.monotonic(), msg))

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


@pytest.fixture
def recorder(channel: str) -> Iterator[BusRecorder]:
    rec = BusRecorder(channel)
    yield rec
    rec.close()


@pytest.fixture(autouse=True)
def quiet_garbage_collector() -> Iterator[None]:
    """Collect, then freeze, what earlier tests left: a full collection over a heap grown by
    hundreds of tests pauses every thread long enough (>100 ms seen) to look like a lost
    drive heartbeat or a late SYNC to the real-time parts under test."""
    gc.collect()
    gc.freeze()
    yield
    gc.unfreeze()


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
