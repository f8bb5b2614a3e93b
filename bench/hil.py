"""Hardware-in-loop figures; prints ONE JSON object.

* ``vcan``: the robot controller on SocketCAN ``vcan0`` with one simulated-drive *process* per
  joint (kernel CAN frames, kernel receive timestamps);
* ``virtual``: the same controller and configuration on python-can's ``virtual`` bus with the
  simulated drives in-process, measured in the same run on the same machine (in the VM when
  run through ``scripts/hil-vm --bench``);
* ``serial``: a ReadObject round trip at 115200 baud against the line-rate limit
  (``bench/serial_rtt.py``: over a pty as fast as it goes, and paced to the wire time).

Per bus:

* ``stop_latency_ms``: from the ``stop`` command entering the controller to the last of the 4
  drives' quick-stop controlwords on the bus (frame timestamps), p50/p99/max;
* ``drive_loss_detect_ms``: from the silent drive's last heartbeat on the bus to the robot's
  FAULT (a drive process SIGKILLed on vcan; ``go_silent`` on the virtual bus), next to its
  bound, 3 heartbeat periods + one loop period, of the configuration used (the hil timing of
  ``tests/hil/rig.py``, the same on both buses);
* ``master_loss_detect_ms`` (vcan): the control loop hangs (no SYNC, no setpoints, no master
  heartbeat); from the master's last heartbeat on the wire to each drive's heartbeat-consumer
  EMCY 0x8130 on the wire, next to its bound, the consumer timeout + one drive tick;
* ``flood`` (vcan): 16 unrelated COB-IDs at 500 frames/s in all (BCM cyclic sends) during a
  move: frames sent (rate x time) and seen on the wire, the move's result;
* ``heartbeat_gaps_ms`` (vcan): the longest interval between two heartbeats of each drive,
  over the stop-latency and flood phases (no drive killed), beside the configured period;
* ``suite_runs`` (``--suite-runs N``, default 0): the hil suite (``pytest -m hil``) run N times
  in a row here: passes, and each run's exit code and duration.

Where the kernel has no CAN, the vcan part runs in the VM: ``bench/hil.py`` then re-runs itself
there through ``scripts/hil-vm --bench`` and prints the VM's object (``--no-vm`` prevents that).

Run: ``uv run python bench/hil.py [--stops N] [--losses N] [--no-vm]``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Any

import can

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import serial_rtt  # noqa: E402

from config.models import RobotConfig  # noqa: E402
from daemon.audit import AuditLog  # noqa: E402
from daemon.robot.controller import HEARTBEAT_LOSS_PERIODS, RobotController  # noqa: E402
from daemon.robot.events import EventSink  # noqa: E402
from protocol.messages import RobotMode  # noqa: E402
from simulators.robot_world import SimRobotWorld  # noqa: E402
from tests.hil.rig import (  # noqa: E402
    DRIVE_TICK_HZ,
    EMCY_HEARTBEAT,
    HIL_TIMING,
    MASTER_ID,
    NO_FRAMES,
    NODES,
    VCAN,
    DriveProcesses,
    vcan_missing_reason,
)
from tests.robot_rig import make_config  # noqa: E402

QUICK_STOP = 0x0002
RESULT_FILE = ROOT / "var" / "hil" / "bench.json"


def _pct(values: list[float], p: float) -> float:
    v = sorted(values)
    return v[min(len(v) - 1, round(p / 100 * (len(v) - 1)))]


def _stats(values_s: list[float]) -> dict[str, float]:
    ms = [v * 1e3 for v in values_s]
    return {
        "p50": round(_pct(ms, 50), 3),
        "p99": round(_pct(ms, 99), 3),
        "max": round(max(ms), 3),
        "n": len(ms),
    }


class Frames(can.Listener):
    """Quick-stop RPDOs and heartbeats seen on the bus, with their bus timestamps."""

    def __init__(self, interface: str, channel: str) -> None:
        # RPDOs and heartbeats only (a kernel filter on vcan0: nothing else wakes this thread)
        filters = [
            {"can_id": 0x200, "can_mask": 0x780},
            {"can_id": 0x700, "can_mask": 0x780},
            {"can_id": 0x080, "can_mask": 0x780},  # SYNC and EMCY
        ]
        self.bus = can.Bus(interface=interface, channel=channel, can_filters=filters)
        self.lock = threading.Lock()
        self.qs: list[tuple[float, int]] = []
        self.hb: dict[int, float] = {}
        self.hb_all: dict[int, list[float]] = {}
        self.emcy: list[tuple[float, int, int]] = []
        self.notifier = can.Notifier(self.bus, [self], timeout=0.05)

    def on_message_received(self, msg: can.Message) -> None:
        cob = msg.arbitration_id
        if 0x200 < cob < 0x280 and len(msg.data) >= 2:
            if struct.unpack_from("<H", bytes(msg.data))[0] == QUICK_STOP:
                with self.lock:
                    self.qs.append((msg.timestamp, cob - 0x200))
        elif 0x700 < cob < 0x780:
            with self.lock:
                self.hb[cob - 0x700] = msg.timestamp  # boot-up included: the drive is there
                if msg.data and msg.data[0]:  # a heartbeat proper, for the gaps
                    self.hb_all.setdefault(cob - 0x700, []).append(msg.timestamp)
        elif 0x080 < cob < 0x100 and len(msg.data) == 8:
            with self.lock:
                self.emcy.append(
                    (msg.timestamp, cob - 0x080, struct.unpack_from("<H", msg.data)[0])
                )

    def gaps_ms(self, after: float, before: float) -> dict[str, float]:
        """Longest heartbeat interval of each drive within [after, before]."""
        out = {}
        with self.lock:
            for node in NODES:
                ts = [t for t in self.hb_all.get(node, []) if after <= t <= before]
                if len(ts) > 1:
                    out[str(node)] = round(max(b - a for a, b in itertools.pairwise(ts)) * 1e3, 1)
        return out

    def close(self) -> None:
        self.notifier.stop()
        self.bus.shutdown()


def _wait(cond: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise RuntimeError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.02)


@contextmanager
def _controller(cfg: RobotConfig) -> Iterator[RobotController]:
    events = EventSink(AuditLog(cfg.audit.path))
    ctrl = RobotController(cfg, events)
    try:
        ctrl.start()
        _wait(lambda: ctrl.mode is RobotMode.DISABLED, 60.0, "DISABLED")
        ctrl.enable("bench")
        ctrl.home("bench", watchdog_s=60.0)
        _wait(lambda: ctrl.mode is RobotMode.ENABLED and ctrl.state().homed, 60.0, "homed")
        yield ctrl
    finally:
        ctrl.close()
        events.close()


def _stop_latencies(ctrl: RobotController, frames: Frames, n: int) -> list[float]:
    out = []
    for i in range(n):
        sign = (-1) ** i
        ctrl.move_joints("bench", [math.radians(10 * sign), 0.05, 0.3 * sign, 20.0], 1.0, 30.0)
        time.sleep(0.3)
        with frames.lock:
            frames.qs.clear()
        t_cmd = time.time()
        ctrl.stop("bench")
        first: dict[int, float] = {}

        def all_seen(first: dict[int, float] = first) -> bool:
            with frames.lock:
                for t, node in frames.qs:
                    first.setdefault(node, t)
            return set(first) >= set(NODES)

        try:  # (the frames' own timestamps are the figure; this only waits for them)
            _wait(all_seen, 10.0, "a quick-stop controlword to every drive")
        except RuntimeError:
            raise RuntimeError(f"quick stop missing for nodes {set(NODES) - set(first)}") from None
        out.append(max(first.values()) - t_cmd)
        ctrl.clear_fault("bench")
        ctrl.enable("bench")
        ctrl.home("bench", watchdog_s=60.0)
        _wait(lambda: ctrl.mode is RobotMode.ENABLED and ctrl.state().homed, 60.0, "homed")
    return out


def _loss_detect(ctrl: RobotController, frames: Frames, silence: Callable[[], None]) -> float:
    ctrl.move_joints("bench", [math.radians(8.0), 0.0, 0.0, 10.0], 1.0, 30.0)
    time.sleep(0.3)
    t_cut = time.time()
    silence()
    _wait(lambda: ctrl.mode is RobotMode.FAULT, 5.0, "FAULT")
    fault = next(f for f in ctrl.state().faults if f.source == "rx" and "silent" in f.message)
    with frames.lock:
        last_hb = frames.hb[2]
    if last_hb > t_cut + 0.001:
        raise RuntimeError("a heartbeat of the silenced drive came after it was cut")
    return fault.wall_time - last_hb


def _master_loss(ctrl: RobotController, frames: Frames) -> list[float]:
    """The loop hangs; per drive, its EMCY 0x8130 on the wire minus the master's last heartbeat."""
    with frames.lock:
        frames.emcy.clear()
    t_hang = time.time()
    ctrl._stop_evt.set()  # the loop ends without a word: no SYNC, setpoints, heartbeat

    def all_emcy() -> bool:
        with frames.lock:
            return {n for _, n, c in frames.emcy if c == EMCY_HEARTBEAT} >= set(NODES)

    _wait(all_emcy, 10.0, "every drive's heartbeat-consumer EMCY")
    with frames.lock:
        last_master = frames.hb[MASTER_ID]
        first = {}
        for t, n, c in frames.emcy:
            if c == EMCY_HEARTBEAT:
                first.setdefault(n, t)
    if last_master > t_hang + 0.05:
        raise RuntimeError("a master heartbeat came after the loop hung")
    return [t - last_master for t in first.values()]


def _flood(ctrl: RobotController, frames: Frames, channel: str) -> dict[str, Any]:
    seen: list[float] = []
    ids = range(0x7F0, 0x800)  # as tests/hil/test_hil_robot.py's flood
    rate_hz = 500.0
    with (
        can.Bus(
            interface="socketcan",
            channel=channel,
            can_filters=[{"can_id": 0x7F0, "can_mask": 0x7F0}],
        ) as counter,
        can.Bus(interface="socketcan", channel=channel, can_filters=NO_FRAMES) as out,
    ):
        notifier = can.Notifier(counter, [lambda m: seen.append(m.timestamp)], timeout=0.05)
        tasks = [
            out.send_periodic(
                can.Message(arbitration_id=i, data=bytes(range(8)), is_extended_id=False),
                len(ids) / rate_hz,
            )
            for i in ids
        ]
        try:
            time.sleep(0.5)
            t0 = time.time()
            _, move_id, _ = ctrl.move_joints(
                "bench", [math.radians(12.0), 0.08, 0.5, 30.0], 1.0, 30.0
            )
            _wait(lambda: (ctrl.state().last_motion or {}).get("move_id") == move_id, 60.0, "move")
            t1 = time.time()
            result = (ctrl.state().last_motion or {}).get("result")
        finally:
            for task in tasks:
                task.stop()
            time.sleep(0.2)
            notifier.stop()
    n_seen = sum(1 for t in seen if t0 <= t <= t1)
    sent = rate_hz * (t1 - t0)
    return {
        "rate_hz": rate_hz,
        "ids": len(ids),
        "duration_s": round(t1 - t0, 2),
        "sent": round(sent),
        "seen": n_seen,
        "seen_over_sent": round(n_seen / sent, 3),
        "move_result": result,
        "faults": [f.message for f in ctrl.state().faults],
        "heartbeat_gaps_ms": frames.gaps_ms(t0, t1),
    }


def _suite_runs(n: int) -> dict[str, Any]:
    runs = []
    for _ in range(n):
        t0 = time.monotonic()
        rc = subprocess.call(
            [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-m", "hil"],
            cwd=ROOT,
            stdout=sys.stderr,
        )
        runs.append({"exit": rc, "s": round(time.monotonic() - t0, 1)})
    return {"runs": n, "passed": sum(r["exit"] == 0 for r in runs), "each": runs}


def _against(stats: dict[str, float], bound_ms: float) -> dict[str, float]:
    """The figure beside its bound from the configuration alone; ``max_over_bound_ms`` > 0 is
    scheduling delay in the guest (the hil tests add the allowance they measure, ~11-13 ms)."""
    return {**stats, "bound": bound_ms, "max_over_bound_ms": round(stats["max"] - bound_ms, 3)}


def _bound_ms(cfg: RobotConfig) -> float:
    return HEARTBEAT_LOSS_PERIODS * cfg.drive.heartbeat_ms + 1e3 / cfg.loop.rate_hz


def bench_virtual(tmp: Path, stops: int, losses: int) -> dict[str, Any]:
    channel = f"bench-hil-{time.monotonic_ns()}"
    cfg = make_config(channel, tmp, **HIL_TIMING)
    detects = []
    with ExitStack() as stack:
        frames = Frames("virtual", channel)
        stack.callback(frames.close)
        world = stack.enter_context(SimRobotWorld(cfg))
        with _controller(cfg) as ctrl:
            lat = _stop_latencies(ctrl, frames, stops)
        for _ in range(losses):
            with _controller(cfg) as ctrl:
                drive = world.drive("rx")
                detects.append(_loss_detect(ctrl, frames, drive.go_silent))
                drive.go_silent(False)
    return {
        "bus": "python-can virtual, drives in-process",
        "stop_latency_ms": _stats(lat),
        "drive_loss_detect_ms": {**_stats(detects), "bound": _bound_ms(cfg)},
    }


def bench_vcan(tmp: Path, stops: int, losses: int) -> dict[str, Any]:
    cfg = make_config(VCAN, tmp, can__interface="socketcan", **HIL_TIMING)
    detects = []
    with ExitStack() as stack:
        frames = Frames("socketcan", VCAN)
        stack.callback(frames.close)
        procs = DriveProcesses(NODES, tmp / "drive-logs")
        stack.callback(procs.close)

        def up() -> None:
            t0 = time.time()
            for node in NODES:
                p = procs.procs.get(node)
                if p is None or p.poll() is not None:
                    procs.start(node)
            _wait(lambda: all(frames.hb.get(n, 0.0) > t0 for n in NODES), 180.0, "heartbeats")

        up()
        t_phase = time.time()
        with _controller(cfg) as ctrl:
            lat = _stop_latencies(ctrl, frames, stops)
            flood = _flood(ctrl, frames, VCAN)
        gaps = frames.gaps_ms(t_phase, time.time())

        def kill_rx() -> None:
            procs.kill(2)

        for _ in range(losses):
            up()
            with _controller(cfg) as ctrl:
                detects.append(_loss_detect(ctrl, frames, kill_rx))
        # last: the drives end in their heartbeat consumer's fault, each time restarted
        masters = []
        for _ in range(max(1, losses)):
            for node in NODES:
                procs.kill(node)
            up()
            with _controller(cfg) as ctrl:
                masters.extend(_master_loss(ctrl, frames))
    return {
        "bus": "SocketCAN vcan0, one drive process per joint",
        "stop_latency_ms": _stats(lat),
        "drive_loss_detect_ms": _against(_stats(detects), _bound_ms(cfg)),
        "master_loss_detect_ms": _against(
            _stats(masters), cfg.drive.master_timeout_ms + 1e3 / DRIVE_TICK_HZ
        ),
        "flood": flood,
        "heartbeat_gaps_ms": {"period": cfg.drive.heartbeat_ms, "max_per_drive": gaps},
    }


def bench_serial(samples: int) -> dict[str, Any]:
    from drivers.serial.codec import OP_READ_OBJECT, OP_RESPONSE, encode_frame
    from drivers.serial.epos4 import read_object_request

    rtts, value = serial_rtt._measure(samples, paced=False)
    paced, _ = serial_rtt._measure(max(50, samples // 4), paced=True)
    request = encode_frame(OP_READ_OBJECT, read_object_request(1, serial_rtt.INDEX, 0))
    response = encode_frame(OP_RESPONSE, bytes(4) + value.to_bytes(4, "little"))
    limit_s = (len(request) + len(response)) * serial_rtt.BITS_PER_BYTE / serial_rtt.BAUD
    return {
        "baud": serial_rtt.BAUD,
        "object": f"0x{serial_rtt.INDEX:04X}:00",
        "line_rate_limit_ms": round(limit_s * 1e3, 4),
        "pty": {"samples": len(rtts), **serial_rtt._summary(rtts, limit_s)},
        "pty_paced": {"samples": len(paced), **serial_rtt._summary(paced, limit_s)},
    }


def _machine() -> dict[str, Any]:
    virt = "unknown"
    try:
        out = subprocess.run(
            ["systemd-detect-virt"], capture_output=True, text=True, timeout=5, check=False
        )
        virt = out.stdout.strip() or virt
    except (OSError, subprocess.TimeoutExpired):
        pass
    return {"kernel": Path("/proc/sys/kernel/osrelease").read_text().strip(), "virt": virt}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stops", type=int, default=10)
    parser.add_argument("--losses", type=int, default=3)
    parser.add_argument("--serial-samples", type=int, default=400)
    parser.add_argument("--suite-runs", type=int, default=0, help="run the hil suite N times")
    parser.add_argument("--no-vm", action="store_true", help="never re-run inside the VM")
    args = parser.parse_args()
    reason = vcan_missing_reason(VCAN)
    if reason is not None and not args.no_vm:
        RESULT_FILE.unlink(missing_ok=True)
        extra = [f"--stops={args.stops}", f"--losses={args.losses}"]
        extra.append(f"--suite-runs={args.suite_runs}")
        code = subprocess.call(
            [str(ROOT / "scripts" / "hil-vm"), "--bench", *extra], stdout=sys.stderr
        )
        if code != 0 or not RESULT_FILE.exists():
            raise SystemExit(f"bench in the VM failed (exit {code})")
        print(RESULT_FILE.read_text().strip())
        return
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        for sub in ("vcan", "virtual"):
            (tmp / sub).mkdir()
        result: dict[str, Any] = {"bench": "hil", "machine": _machine(), "timing": HIL_TIMING}
        result["vcan"] = (
            bench_vcan(tmp / "vcan", args.stops, args.losses)
            if reason is None
            else {"skipped": reason}
        )
        result["virtual"] = bench_virtual(tmp / "virtual", args.stops, args.losses)
        result["serial"] = bench_serial(args.serial_samples)
        if args.suite_runs and reason is None:
            result["suite_runs"] = _suite_runs(args.suite_runs)
    result["elapsed_s"] = round(time.monotonic() - t0, 1)
    text = json.dumps(result)
    RESULT_FILE.parent.mkdir(parents=True, exist_ok=True)
    RESULT_FILE.write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
