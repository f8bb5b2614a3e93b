"""Check a capture of a robot's CAN bus: do the frames decode as CiA 301/402 traffic of the
configured nodes, in order, at the configured SYNC, PDO and heartbeat rates?

The input is any sequence of :class:`can.Message` with timestamps: a file that python-can's
:class:`can.LogReader` reads (can-utils' ``candump -L`` ``.log``, ``.asc``, ``.blf``, ...),
or frames received live while ``canplayer`` replays such a file onto a bus. No drive and no
controller is needed: a capture from a real robot is checked the same way as one from the
simulator (``trusbot robot check-capture``).

What is judged (each a line of :attr:`CaptureReport.problems`):

* every frame's COB-ID belongs to the configured nodes or the master (NMT, SYNC, EMCY, TPDO1,
  TPDO2, RPDO1, SDO, boot-up and heartbeat: the process data of :mod:`drivers.drive`);
  extended, remote and error frames are reported;
* timestamps never go backwards;
* frames of known layout have it (RPDO1 6 bytes ``<Hi`` controlword + target, TPDO1 7 bytes
  ``<Hib`` statusword + position + mode display, TPDO2 8 bytes ``<ii`` velocity + following
  error, EMCY 8, heartbeat 1, SYNC 0 or 1);
* the mean SYNC period is within ``rate_tolerance`` of ``1/sync_hz`` and no gap between SYNCs
  exceeds ``max_gap_periods`` periods;
* while a node's RPDO1s (TPDO1s, TPDO2s) flow (runs without a pause of 3 SYNC periods: RPDO1s
  flow only while the robot is powered), it gets one per SYNC (within ``rate_tolerance``);
* each node's mean heartbeat period is within ``rate_tolerance`` of the configured one (the
  master's between its period and its period plus one SYNC period: it sends at the first loop
  cycle due), and no heartbeat gap reaches the loss bound (``loss_periods`` periods). A
  boot-up frame (state 0) is not a heartbeat: the producer starts once the master has
  configured 0x1017, so the wait before it is no gap.

EMCY frames are listed, not judged: a capture of a fault is a valid capture.
"""

from __future__ import annotations

import itertools
import statistics
import struct
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

NMT, SYNC_EMCY, TPDO1, RPDO1, TPDO2, SDO_TX, SDO_RX, HEARTBEAT = (
    0x000,
    0x080,
    0x180,
    0x200,
    0x280,
    0x580,
    0x600,
    0x700,
)


@dataclass(frozen=True)
class Expectations:
    """What the robot's configuration says the bus carries (``trusbot robot check-capture``
    builds it from the robot config)."""

    node_ids: tuple[int, ...]
    master_id: int
    sync_hz: float
    heartbeat_s: float  # the drives' producer period
    master_heartbeat_s: float
    rate_tolerance: float = 0.1  # relative
    max_gap_periods: float = 5.0  # SYNC
    loss_periods: int = 3  # heartbeat gap that the robot service would call a loss

    def __post_init__(self) -> None:
        if not self.node_ids:
            raise ValueError("node_ids is empty")
        for name in ("sync_hz", "heartbeat_s", "master_heartbeat_s"):
            v = getattr(self, name)
            if not v > 0:
                raise ValueError(f"{name} must be > 0 (is {v!r})")


@dataclass(frozen=True)
class Periods:
    """Intervals between consecutive frames of one kind, in ms."""

    n: int
    mean_ms: float
    p99_ms: float
    max_ms: float

    @classmethod
    def of(cls, times: Sequence[float]) -> Periods | None:
        if len(times) < 2:
            return None
        d = sorted((b - a) * 1e3 for a, b in itertools.pairwise(times))
        return cls(
            len(d), statistics.fmean(d), d[min(len(d) - 1, round(0.99 * (len(d) - 1)))], d[-1]
        )


@dataclass
class CaptureReport:
    frames: int = 0
    span_s: float = 0.0
    kinds: dict[str, int] = field(default_factory=dict)
    out_of_order: int = 0
    sync: Periods | None = None
    heartbeats: dict[int, Periods | None] = field(default_factory=dict)
    rpdo_per_sync: dict[int, float] = field(default_factory=dict)
    tpdo_per_sync: dict[int, float] = field(default_factory=dict)
    tpdo2_per_sync: dict[int, float] = field(default_factory=dict)
    emcy: list[tuple[float, int, int]] = field(default_factory=list)  # (time, node, code)
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems and self.frames > 0

    def to_json(self) -> dict[str, Any]:
        def per(p: Periods | None) -> dict[str, Any] | None:
            return None if p is None else {k: round(v, 3) for k, v in vars(p).items()}

        return {
            "ok": self.ok,
            "frames": self.frames,
            "span_s": round(self.span_s, 3),
            "kinds": dict(sorted(self.kinds.items())),
            "out_of_order": self.out_of_order,
            "sync_period_ms": per(self.sync),
            "heartbeat_period_ms": {str(n): per(p) for n, p in sorted(self.heartbeats.items())},
            "rpdo_per_sync": {str(n): round(v, 3) for n, v in sorted(self.rpdo_per_sync.items())},
            "tpdo_per_sync": {str(n): round(v, 3) for n, v in sorted(self.tpdo_per_sync.items())},
            "tpdo2_per_sync": {str(n): round(v, 3) for n, v in sorted(self.tpdo2_per_sync.items())},
            "emcy": [{"t": round(t, 6), "node": n, "code": f"0x{c:04X}"} for t, n, c in self.emcy],
            "problems": self.problems,
        }


def read_capture(path: Path) -> list[can.Message]:
    """The frames of a capture file, in file order (python-can's :class:`can.LogReader`)."""
    if not path.is_file():
        raise FileNotFoundError(f"capture {path}: no such file")
    with can.LogReader(str(path)) as reader:
        return list(reader)


def _per_sync(times: Sequence[float], syncs: Sequence[float], period_s: float) -> float | None:
    """Frames per SYNC while the frames flow: over each run of them (a pause longer than
    3 SYNC periods ends a run: RPDO1s flow only while the robot is powered)."""
    runs: list[list[float]] = []
    for t in times:
        if runs and t - runs[-1][-1] <= 3 * period_s:
            runs[-1].append(t)
        else:
            runs.append([t])
    n_frames = n_sync = 0
    for run in runs:
        if len(run) < 2:
            continue
        n_frames += len(run)
        # each frame's own SYNC is within half a period of it (a TPDO answers the SYNC just
        # before it, the master's RPDO1 precedes the SYNC of its cycle)
        lo, hi = run[0] - period_s / 2, run[-1] + period_s / 2
        n_sync += sum(1 for s in syncs if lo <= s <= hi)
    return n_frames / n_sync if n_sync else None


def check_capture(frames: Iterable[can.Message], expect: Expectations) -> CaptureReport:
    rep = CaptureReport()
    nodes = set(expect.node_ids)
    syncs: list[float] = []
    hb: dict[int, list[float]] = {n: [] for n in (*expect.node_ids, expect.master_id)}
    rpdo: dict[int, list[float]] = {n: [] for n in expect.node_ids}
    tpdo: dict[int, list[float]] = {n: [] for n in expect.node_ids}
    tpdo2: dict[int, list[float]] = {n: [] for n in expect.node_ids}
    # the process data of drivers/drive.py: COB-ID base -> (name, length, times per node)
    pdos = {TPDO1: ("TPDO1", 7, tpdo), TPDO2: ("TPDO2", 8, tpdo2), RPDO1: ("RPDO1", 6, rpdo)}
    unknown: dict[str, int] = {}
    bad_layout: dict[str, int] = {}
    first = last = None

    def kind(name: str) -> None:
        rep.kinds[name] = rep.kinds.get(name, 0) + 1

    def layout(name: str, ok: bool) -> bool:
        if not ok:
            bad_layout[name] = bad_layout.get(name, 0) + 1
        return ok

    for m in frames:
        rep.frames += 1
        t = float(m.timestamp)
        if last is not None and t < last:
            rep.out_of_order += 1
        last = t if last is None else max(last, t)
        first = t if first is None else min(first, t)
        if m.is_error_frame or m.is_remote_frame or m.is_extended_id:
            what = "error" if m.is_error_frame else "remote" if m.is_remote_frame else "extended"
            kind(what)
            unknown[f"{what} frame 0x{m.arbitration_id:X}"] = (
                unknown.get(f"{what} frame 0x{m.arbitration_id:X}", 0) + 1
            )
            continue
        cob, data = m.arbitration_id, bytes(m.data)
        base, node = cob & 0x780, cob & 0x07F
        if cob == NMT:
            kind("nmt")
            layout("NMT", len(data) == 2)
        elif cob == SYNC_EMCY:
            kind("sync")
            if layout("SYNC", len(data) <= 1):
                syncs.append(t)
        elif base == SYNC_EMCY and node in nodes:
            kind("emcy")
            if layout("EMCY", len(data) == 8):
                rep.emcy.append((t, node, struct.unpack_from("<H", data)[0]))
        elif base in pdos and node in nodes:
            label, length, flow = pdos[base]
            kind(label.lower())
            if layout(label, len(data) == length):
                flow[node].append(t)
        elif base == SDO_TX and node in nodes:
            kind("sdo_response")
            layout("SDO", len(data) == 8)
        elif base == SDO_RX and node in nodes:
            kind("sdo_request")
            layout("SDO", len(data) == 8)
        elif base == HEARTBEAT and node in hb:
            if layout("heartbeat", len(data) == 1) and data[0] == 0:
                kind("bootup")
            elif len(data) == 1:
                kind("heartbeat")
                hb[node].append(t)
        else:
            kind("unknown")
            unknown[f"0x{cob:03X}"] = unknown.get(f"0x{cob:03X}", 0) + 1

    if rep.frames == 0:
        rep.problems.append("the capture has no frames")
        return rep
    if first is None or last is None:  # frames > 0: both were set
        raise RuntimeError("capture check: frames counted without timestamps")
    rep.span_s = last - first
    if rep.out_of_order:
        rep.problems.append(f"{rep.out_of_order} frames go back in time")
    for what, n in sorted(unknown.items()):
        rep.problems.append(f"{n} frames of {what}: not a configured node's or the master's")
    for what, n in sorted(bad_layout.items()):
        rep.problems.append(f"{n} {what} frames have the wrong length")

    tol = expect.rate_tolerance
    period_ms = 1e3 / expect.sync_hz
    rep.sync = Periods.of(syncs)
    if rep.sync is None:
        rep.problems.append("fewer than 2 SYNC frames")
    else:
        if abs(rep.sync.mean_ms / period_ms - 1) > tol:
            rep.problems.append(
                f"SYNC mean period {rep.sync.mean_ms:.2f} ms, configured {period_ms:.2f} ms "
                f"(tolerance {tol:.0%})"
            )
        if rep.sync.max_ms > expect.max_gap_periods * period_ms:
            rep.problems.append(
                f"a SYNC gap of {rep.sync.max_ms:.1f} ms (> {expect.max_gap_periods:g} periods)"
            )
    for label, flows, out in (
        ("RPDO1", rpdo, rep.rpdo_per_sync),
        ("TPDO1", tpdo, rep.tpdo_per_sync),
        ("TPDO2", tpdo2, rep.tpdo2_per_sync),
    ):
        for n, times in flows.items():
            r = _per_sync(times, syncs, period_ms / 1e3)
            if r is None:
                continue
            out[n] = r
            if abs(r - 1) > tol:
                rep.problems.append(f"node {n}: {r:.2f} {label} per SYNC, expected 1")
    for n, times in hb.items():
        want_s = expect.master_heartbeat_s if n == expect.master_id else expect.heartbeat_s
        p = rep.heartbeats[n] = Periods.of(times)
        who = "the master" if n == expect.master_id else f"node {n}"
        if p is None:
            rep.problems.append(f"{who}: fewer than 2 heartbeats")
            continue
        lo_ms = want_s * 1e3 * (1 - tol)
        hi_ms = (want_s * 1e3 + (period_ms if n == expect.master_id else 0.0)) * (1 + tol)
        if not lo_ms <= p.mean_ms <= hi_ms:
            rep.problems.append(
                f"{who}: heartbeat mean period {p.mean_ms:.1f} ms, configured "
                f"{want_s * 1e3:.0f} ms (tolerance {tol:.0%})"
            )
        if p.max_ms >= expect.loss_periods * want_s * 1e3:
            rep.problems.append(
                f"{who}: a heartbeat gap of {p.max_ms:.0f} ms (>= {expect.loss_periods} periods)"
            )
    return rep
