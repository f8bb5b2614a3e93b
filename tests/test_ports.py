"""The rigs' port picker: never a port the kernel could give an outgoing connection, never the
same port twice, never one a listener holds."""

from __future__ import annotations

import socket

import pytest

from tests import ports
from tests.ports import ephemeral_range, free_port


def test_ports_are_outside_the_ephemeral_range_and_never_repeat() -> None:
    lo, hi = ephemeral_range()
    ports = [free_port() for _ in range(200)]
    assert len(set(ports)) == len(ports)
    assert all(not lo <= p <= hi for p in ports), [p for p in ports if lo <= p <= hi]


def test_a_held_port_is_skipped(monkeypatch: pytest.MonkeyPatch) -> None:
    a, b = free_port(), free_port()
    with socket.socket() as held:
        held.bind(("127.0.0.1", a))
        held.listen()
        # The picker's next candidates: the held port first, then a free one.
        monkeypatch.setattr(ports, "_order", iter([a, b]))
        monkeypatch.setattr(ports, "_given", set())
        assert free_port() == b
    with socket.socket() as s:
        s.bind(("127.0.0.1", b))  # what it returned can be bound
