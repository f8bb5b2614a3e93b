"""Free TCP ports for the test and bench rigs, outside the kernel's ephemeral range.

A port found by binding port 0 comes from the ephemeral range
(``/proc/sys/net/ipv4/ip_local_port_range``, 32768–60999 by default), the range the kernel also
draws the local port of every outgoing connection from. Between the probe socket's close and the
service's listen, another connection of the same process (a zenoh session connecting elsewhere)
can be given that very port, and the service then fails with "address in use" held by the test
process itself. That happened once in CI (``tests/test_guidance_frames.py``, port 53143).
Ports below the ephemeral range are never given to outgoing connections, so only a listener can
take them; :func:`free_port` tries them from a per-process start (so two pytest or bench
processes rarely probe the same ones) and never hands out the same port twice in one process.
"""

from __future__ import annotations

import itertools
import os
import socket
import threading
from pathlib import Path

#: The range tried when the ephemeral range cannot be read.
_DEFAULT_EPHEMERAL = (32768, 60999)
#: The lowest port tried: above the registered services most machines run.
_LOW = 20000

_lock = threading.Lock()
_given: set[int] = set()


def ephemeral_range() -> tuple[int, int]:
    """The kernel's ephemeral port range (inclusive), or Linux's default when unreadable."""
    try:
        lo, hi = Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()
        return int(lo), int(hi)
    except (OSError, ValueError):
        return _DEFAULT_EPHEMERAL


def _candidates() -> list[int]:
    lo, hi = ephemeral_range()
    # The largest stretch outside the ephemeral range above _LOW.
    below = (_LOW, lo - 1) if lo - 1 > _LOW else None
    above = (hi + 1, 65535) if hi < 65535 else None
    spans = [s for s in (below, above) if s is not None and s[1] - s[0] >= 1000]
    if not spans:
        raise RuntimeError(
            f"no port range outside the ephemeral range {lo}-{hi} to give tests; "
            "narrow net.ipv4.ip_local_port_range"
        )
    start, end = max(spans, key=lambda s: s[1] - s[0])
    ports = list(range(start, end + 1))
    k = (os.getpid() * 7919) % len(ports)
    return ports[k:] + ports[:k]


_CANDIDATES = _candidates()
_order = itertools.cycle(_CANDIDATES)
_span = len(_CANDIDATES)


def _bindable(port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now, outside the ephemeral range, not
    given before in this process."""
    with _lock:
        for _ in range(_span):
            port = next(_order)
            if port in _given:
                continue
            if _bindable(port):
                _given.add(port)
                return port
    raise RuntimeError("no free TCP port left outside the ephemeral range")
