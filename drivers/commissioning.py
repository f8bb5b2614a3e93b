"""Commissioning a CANopen bus of drives (issue 21): who answers, what each says it is.

:func:`scan_bus` asks every node id for its device type (canopen's ``NodeScanner``: one SDO
upload of 0x1000 per id), listens for heartbeats meanwhile, then reads each answering node's
identity object (0x1018) by SDO: nothing is written, no node changes state. It needs no
object dictionary: a drive of any vendor answers these CiA 301 objects.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import canopen

from drivers.drive_api import (
    IDENTITY_ADDRESSES,
    NMT_STATES,
    identity_differences,
    identity_label,
)


@dataclass
class NodeReport:
    """One node found on the bus: its identity fields (those it answered), its NMT state
    from its heartbeat (None: no heartbeat heard) and what could not be read."""

    node_id: int
    identity: dict[str, int] = field(default_factory=dict)
    nmt_state: str | None = None
    errors: list[str] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return {"node_id": self.node_id, "identity": dict(self.identity),
                "nmt_state": self.nmt_state, "errors": list(self.errors)}


def scan_bus(network: canopen.Network, limit: int = 127, listen_s: float = 0.5,
             sdo_timeout_s: float = 0.3) -> list[NodeReport]:
    """The nodes that answer on ``network`` (ids 1..``limit``), sorted by id."""
    heard: dict[int, int] = {}

    def on_heartbeat(can_id: int, data: bytearray, _ts: float) -> None:
        if data:
            heard[can_id - 0x700] = data[0] & 0x7F

    for node_id in range(1, limit + 1):
        network.subscribe(0x700 + node_id, on_heartbeat)
    try:
        network.scanner.reset()
        network.scanner.search(limit)
        time.sleep(listen_s)
        found = sorted(set(network.scanner.nodes) | set(heard))
        reports = []
        for node_id in found:
            rep = NodeReport(node_id)
            node = canopen.RemoteNode(node_id, canopen.ObjectDictionary())
            node.sdo.RESPONSE_TIMEOUT = sdo_timeout_s
            network.add_node(node)
            try:
                for name, (index, sub) in IDENTITY_ADDRESSES.items():
                    try:
                        raw = node.sdo.upload(index, sub or 0)
                        rep.identity[name] = int.from_bytes(raw[:4], "little")
                    except (canopen.SdoAbortedError, canopen.SdoCommunicationError) as exc:
                        rep.errors.append(f"{identity_label(name)}: {exc}")
            finally:
                network.nodes.pop(node_id, None)
            reports.append(rep)
        for rep in reports:
            state = heard.get(rep.node_id)
            rep.nmt_state = None if state is None else NMT_STATES.get(state, f"0x{state:02X}")
        return reports
    finally:
        for node_id in range(1, limit + 1):
            network.unsubscribe(0x700 + node_id, on_heartbeat)


def identity_problems(have: dict[str, int], want: Any) -> list[str]:
    """``want`` (a joint's ``identity`` setting) against what a node answered: one line per
    field that differs or was not read."""
    return [f"{label} not read" if got is None else
            f"{label} is 0x{got:08X}, 0x{expected:08X} configured"
            for label, got, expected in identity_differences(have, want)]


__all__ = ["NMT_STATES", "NodeReport", "identity_problems", "scan_bus"]
