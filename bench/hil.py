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
  ``tests/hil/rig.py``, the same on both buses).

Where the kernel has no CAN, the vcan part runs in the VM: ``bench/hil.py`` then re-runs itself
there through ``scripts/hil-vm --bench`` and prints the VM's object (``--no-vm`` prevents that).

Run: ``uv run python bench/hil.py [--stops N] [--losses N] [--no-vm]``.
"""

from __future__ import annotations

import argparse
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

from daemon.audit import AuditLog  # noqa: E402
from daemon.config import RobotConfig  # noqa: E402
from daemon.robot.controller import HEARTBEAT_LOSS_PERIODS, RobotController  # noqa: E402
from daemon.robot.events import EventSink  # noqa: E402
from protocol.messages import RobotMode  # noqa: E402
from simulators.robot_world import SimRobotWorld  # noqa: E402
from tests.hil.rig import HIL_TIMING, NODES, VCAN, DriveProcesses, vcan_missing_reason  # noqa: E402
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
        filters = [{"can_id": 0x200, "can_mask": 0x780}, {"can_id": 0x700, "can_mask": 0x780}]
        self.bus = can.Bus(interface=interface, channel=channel, can_filters=filters)
        self.lock = threading.Lock()
        self.qs: list[tuple[float, int]] = []
        self.hb: dict[int, float] = {}
        self.notifier = can.Notifier(self.bus, [self], timeout=0.05)

    def on_message_received(self, msg: can.Message) -> None:
        cob = msg.arbitration_id
        if 0x200 < cob < 0x280 and len(msg.data) >= 2:
            if struct.unpack_from("<H", bytes(msg.data))[0] == QUICK_STOP:
                with self.lock:
                    self.qs.append((msg.timestamp, cob - 0x200))
        elif 0x700 < cob < 0x780:
            with self.lock:
                self.hb[cob - 0x700] = msg.timestamp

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
        with _controller(cfg) as ctrl:
            lat = _stop_latencies(ctrl, frames, stops)

        def kill_rx() -> None:
            procs.kill(2)

        for _ in range(losses):
            up()
            with _controller(cfg) as ctrl:
                detects.append(_loss_detect(ctrl, frames, kill_rx))
    return {
        "bus": "SocketCAN vcan0, one drive process per joint",
        "stop_latency_ms": _stats(lat),
        "drive_loss_detect_ms": {**_stats(detects), "bound": _bound_ms(cfg)},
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
    parser.add_argument("--no-vm", action="store_true", help="never re-run inside the VM")
    args = parser.parse_args()
    reason = vcan_missing_reason(VCAN)
    if reason is not None and not args.no_vm:
        RESULT_FILE.unlink(missing_ok=True)
        extra = [f"--stops={args.stops}", f"--losses={args.losses}"]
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
    result["elapsed_s"] = round(time.monotonic() - t0, 1)
    text = json.dumps(result)
    RESULT_FILE.parent.mkdir(parents=True, exist_ok=True)
    RESULT_FILE.write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
