"""Ground truth and fault injection of simulated drives running in another process.

A drive process (``python -m tests.hil.drive --control``) serves its drives' :class:`DriveTruth`
and the fault-injection methods of :class:`SimDrive` as one JSON object per line on a pair of
streams (its stdin and stdout), so that a test can do to a drive process what it does to an
in-process drive: read its true state, make it silent, raise an EMCY, widen an object. The bus
side stays real (kernel CAN frames); only the simulator's back door goes through the pipe.

Requests: ``{"op": OP, "node": N, ...}`` with OP one of ``truth``, ``go_silent`` (``silent``,
``deaf``), ``mute_pdos`` (``muted``), ``raise_emcy`` (``code``, ``fault``, ``persistent``),
``clear_fault_cause`` (``code``), ``set_od`` (``index``, ``subindex``, ``value``), and, where
the process offers it, ``power_cycle`` (``seed``, ``encoder_noise_counts``,
``position_counts``: the drive switched off and on again, a fresh one with these settings,
booting on the bus). Replies: ``{"ok":
true, "truth": {...}}`` or ``{"ok": false, "error": "..."}``.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import threading
from collections.abc import Callable, Mapping, MutableMapping
from typing import IO, Any

from canopen.sdo import SdoAbortedError

from simulators.cia402.drive import DriveTruth, SimDrive, SimDriveError
from simulators.cia402.statemachine import State402

log = logging.getLogger(__name__)

OPS = ("truth", "go_silent", "mute_pdos", "raise_emcy", "clear_fault_cause", "set_od",
       "power_cycle")
#: ``power_cycle(node, request)``: replaces the drive of ``node`` in the mapping by a fresh one
PowerCycle = Callable[[int, Mapping[str, Any]], None]


def truth_to_json(t: DriveTruth) -> dict[str, Any]:
    d = dataclasses.asdict(t)
    d["state"] = t.state.name
    return d


def truth_from_json(d: Mapping[str, Any]) -> DriveTruth:
    fields = dict(d)
    fields["state"] = State402[fields["state"]]
    for name in ("error_history", "emcy_sent", "fault_causes"):
        fields[name] = tuple(fields[name])
    return DriveTruth(**fields)


def handle(
    drives: Mapping[int, SimDrive], req: Mapping[str, Any], power_cycle: PowerCycle | None = None
) -> dict[str, Any]:
    """Apply one request to the drive it names; the reply carries that drive's truth after it."""
    op = req.get("op")
    if op not in OPS or (op == "power_cycle" and power_cycle is None):
        return {"ok": False, "error": f"op {op!r} is not one this process serves"}
    node = req.get("node")
    drive = drives.get(node) if isinstance(node, int) else None
    if drive is None or not isinstance(node, int):
        return {"ok": False, "error": f"node {node!r} is not one of {sorted(drives)}"}
    try:
        if op == "power_cycle":
            if power_cycle is None:
                return {"ok": False, "error": "this drive server cannot power-cycle"}
            power_cycle(node, req)
            drive = drives[node]
        elif op == "go_silent":
            drive.go_silent(bool(req.get("silent", True)), deaf=bool(req.get("deaf", False)))
        elif op == "mute_pdos":
            drive.mute_pdos(bool(req.get("muted", True)))
        elif op == "raise_emcy":
            drive.raise_emcy(
                int(req["code"]),
                bool(req.get("fault", True)),
                persistent=bool(req.get("persistent", False)),
            )
        elif op == "clear_fault_cause":
            code = req.get("code")
            drive.clear_fault_cause(None if code is None else int(code))
        elif op == "set_od":
            drive.set_od(int(req["index"]), int(req["subindex"]), req["value"])
    except (SimDriveError, SdoAbortedError, KeyError, TypeError, ValueError) as exc:
        # the caller's error (a missing field, a value that does not fit): its reply
        return {"ok": False, "error": f"{op}: {type(exc).__name__}: {exc}"}
    return {"ok": True, "truth": truth_to_json(drive.truth())}


def serve(
    drives: MutableMapping[int, SimDrive],
    rfile: IO[str],
    wfile: IO[str],
    power_cycle: PowerCycle | None = None,
) -> threading.Thread:
    """Answer requests from ``rfile`` on ``wfile`` in a daemon thread until ``rfile`` ends.
    ``drives`` (by node id) is read at each request: ``power_cycle`` replaces entries."""

    def run() -> None:
        for line in rfile:
            if not line.strip():
                continue
            try:
                req = json.loads(line)
                reply = (
                    handle(drives, req, power_cycle)
                    if isinstance(req, dict)
                    else {"ok": False, "error": "a request is a JSON object"}
                )
            except json.JSONDecodeError as exc:
                reply = {"ok": False, "error": f"not JSON: {exc}"}
            wfile.write(json.dumps(reply) + "\n")
            wfile.flush()
        log.info("control stream closed")

    t = threading.Thread(target=run, name="sim-drive-control", daemon=True)
    t.start()
    return t
