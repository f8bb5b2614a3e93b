"""Robot service figures on the virtual CAN bus with 4 simulated drives; prints ONE JSON object.

* ``stop_latency_ms``: from the stop query arriving at the service (zenoh callback) to the last
  drive's quick-stop controlword on the bus (the virtual bus stamps frames when sent), p50/p99;
  also from the client's send, which adds the zenoh hop.
* ``drive_loss_detect_ms``: from a drive going silent to the robot's FAULT event, next to its
  bound (3 heartbeat periods + one loop period).
* ``rpc_ratio``: median round trip of ``robot/cmd/state`` over that of a bare zenoh echo
  queryable in the same process, measured interleaved in the same run (back to back, so most
  state queries hit the per-loop-cycle snapshot); ``rpc_ratio_cold``: the same with a gap of
  more than one loop period before each query, so every state reply is built afresh.
* ``loop_jitter_ms``: |period − nominal| p50/p99/max of the control loop while moving, at
  100 Hz and 250 Hz.
* ``overruns_under_clients``: control-loop overruns during a scan-like sequence of 16 rz moves
  while N clients (0, 20, 50; in a process of their own) query ``state`` back to back; the
  0-client run is the baseline of the same run (goal: 0 with 20 clients). Also the state
  queries served per second and the commander's own polls turned away ``busy``.
* ``state_query_cpu_us``: the service process's CPU per ``state`` query under 20 pollers,
  through the command server (daemon/rpc.py) and, as the baseline of the same run, through a
  bare zenoh queryable answering in its callback (zenoh's own share).

Run: ``uv run python bench/robot.py [--stops 40] [--clients 0,20,50]``.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import struct
import sys
import tempfile
import threading
import time
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import can
import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.state_load import overruns_under_clients, rpc_cpu_per_query
from config.models import RobotConfig, default_sim_config
from daemon.audit import read_audit
from daemon.robot.service import RobotService
from protocol.client import RobotClient
from protocol.messages import RobotMode
from protocol.zenoh_config import ZenohSettings, open_session
from simulators.robot_world import SimRobotWorld

QUICK_STOP = 0x0002


def _free_port() -> int:
    from tests.ports import free_port

    return free_port()


def _config(tmp: Path, channel: str, port: int, rate_hz: float = 100.0) -> RobotConfig:
    data = default_sim_config().model_dump(mode="python")
    data["can"]["channel"] = channel
    data["audit"]["path"] = tmp / f"audit-{channel}.jsonl"
    data["zenoh"]["listen"] = [f"tcp/127.0.0.1:{port}"]
    data["loop"]["rate_hz"] = rate_hz
    return RobotConfig.model_validate(data)


def _pct(values: list[float], p: float) -> float:
    v = sorted(values)
    return v[min(len(v) - 1, round(p / 100 * (len(v) - 1)))]


class Frames(can.Listener):
    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.lock = threading.Lock()
        self.qs: list[tuple[float, int]] = []  # (send wall time, node) of quick-stop RPDOs
        self.notifier = can.Notifier(self.bus, [self], timeout=0.05)

    def on_message_received(self, msg: can.Message) -> None:
        if (
            0x200 < msg.arbitration_id < 0x280
            and len(msg.data) >= 2
            and struct.unpack_from("<H", bytes(msg.data))[0] == QUICK_STOP
        ):
            with self.lock:
                self.qs.append((msg.timestamp, msg.arbitration_id - 0x200))

    def close(self) -> None:
        self.notifier.stop()
        self.bus.shutdown()


class Rig:
    def __init__(self, tmp: Path, name: str, rate_hz: float = 100.0) -> None:
        self.port = _free_port()
        self.config = _config(tmp, name, self.port, rate_hz)
        self.stack = ExitStack()
        self.frames = Frames(name)
        self.stack.callback(self.frames.close)
        self.world = self.stack.enter_context(SimRobotWorld(self.config))
        self.service = self.stack.enter_context(RobotService(self.config))
        settings = ZenohSettings(connect=[f"tcp/127.0.0.1:{self.port}"])
        self.session: zenoh.Session = self.stack.enter_context(open_session(settings))
        self.client = RobotClient(self.session, client_id="bench")
        deadline = time.monotonic() + 10
        while self.client.state().mode is not RobotMode.DISABLED:
            if time.monotonic() > deadline:
                raise RuntimeError("robot service did not start")
            time.sleep(0.05)

    def enable_home(self) -> None:
        self.client.enable()
        r = self.client.home()
        self.client.wait_motion(r.move_id, timeout_s=20)

    def close(self) -> None:
        self.stack.close()


def stop_latency(rig: Rig, n: int) -> dict[str, Any]:
    c = rig.client
    from_arrival: list[float] = []
    from_send: list[float] = []
    key = rig.service.keys.robot_cmd("stop", c.client_id)
    nodes = {j.node_id for j in rig.config.joints}
    for i in range(n):
        c.move_joints([math.radians(20 * (-1) ** i), 0.1, 0.5 * (-1) ** i, 50.0], watchdog_s=10.0)
        time.sleep(0.15)
        with rig.frames.lock:
            rig.frames.qs.clear()
        t_send = time.time()
        c.stop()
        time.sleep(0.05)
        with rig.frames.lock:
            qs = list(rig.frames.qs)
        last = {}
        for t, node in qs:
            last.setdefault(node, t)  # first quick stop per node: the one stop sent
        assert set(last) == nodes, f"quick stop missing for {nodes - set(last)}"
        t_last = max(last.values())
        from_arrival.append((t_last - rig.service.server.arrivals[key]) * 1e3)
        from_send.append((t_last - t_send) * 1e3)
        c.clear_fault()
        c.enable()
        if not c.state().homed:
            r = c.home()
            c.wait_motion(r.move_id)
    return {
        "n": n,
        "p50": round(statistics.median(from_arrival), 3),
        "p99": round(_pct(from_arrival, 99), 3),
        "max": round(max(from_arrival), 3),
        "from_client_send_p50": round(statistics.median(from_send), 3),
        "from_client_send_p99": round(_pct(from_send, 99), 3),
        "goal_p99": 5.0,
    }


def drive_loss(rig: Rig, n: int) -> dict[str, Any]:
    c = rig.client
    out: list[float] = []
    for i in range(n):
        joint = rig.config.joints[i % 4].name
        drive = rig.world.drive(joint)
        t0 = time.monotonic()
        drive.go_silent(True)
        deadline = t0 + 3.0
        while c.state().mode is not RobotMode.FAULT:
            if time.monotonic() > deadline:
                raise RuntimeError("no FAULT after drive loss")
            time.sleep(0.002)
        time.sleep(0.1)
        faults = [
            r
            for r in read_audit(rig.config.audit.path)
            if r["kind"] == "fault" and r["mono_time"] >= t0 and "silent" in r["message"]
        ]
        out.append((faults[0]["mono_time"] - t0) * 1e3)
        drive.go_silent(False)
        time.sleep(0.2)
        c.clear_fault()
    hb = rig.config.drive.heartbeat_ms
    loop = 1000.0 / rig.config.loop.rate_hz
    return {
        "n": n,
        "p50": round(statistics.median(out), 2),
        "max": round(max(out), 2),
        "bound_ms": 3 * hb + loop,
        "heartbeat_ms": hb,
        "loop_period_ms": loop,
        "note": "measured from go_silent(); the last heartbeat before it was up to one "
        "heartbeat period earlier, so the bound from the last heartbeat is "
        "3 periods + one loop period",
    }


def rpc_ratio(rig: Rig, n: int, gap_s: float = 0.0) -> dict[str, Any]:
    """Interleaved state/echo round trips. With ``gap_s`` longer than a loop period every
    state query misses the per-cycle snapshot cache (the cold path)."""
    echo_key = f"bench/{rig.port}/echo"
    assert rig.service.session is not None
    echo = rig.service.session.declare_queryable(
        echo_key, lambda q: q.reply(echo_key, b"{}"), complete=True
    )
    state_key = rig.service.keys.robot_cmd("state", "bench")
    payload = b'{"client":"bench"}'
    t_state: list[float] = []
    t_echo: list[float] = []
    try:
        for _ in range(20):  # warm-up
            list(rig.session.get(state_key, payload=payload, timeout=2))
            list(rig.session.get(echo_key, payload=payload, timeout=2))
        for _ in range(n):
            if gap_s:
                time.sleep(gap_s)
            t0 = time.perf_counter()
            r = list(rig.session.get(echo_key, payload=payload, timeout=2))
            t_echo.append(time.perf_counter() - t0)
            assert r and r[0].ok is not None
            if gap_s:
                time.sleep(gap_s)
            t0 = time.perf_counter()
            r = list(rig.session.get(state_key, payload=payload, timeout=2))
            t_state.append(time.perf_counter() - t0)
            assert r and r[0].ok is not None
    finally:
        echo.undeclare()
    ms = statistics.median(t_state) * 1e3
    me = statistics.median(t_echo) * 1e3
    return {
        "n": n,
        "state_median_ms": round(ms, 3),
        "echo_median_ms": round(me, 3),
        "ratio": round(ms / me, 3),
        "goal": 2.0,
    }


def loop_jitter(tmp: Path, rate_hz: float) -> dict[str, Any]:
    rig = Rig(tmp, f"bench-jitter-{int(rate_hz)}", rate_hz)
    try:
        rig.enable_home()
        ctrl = rig.service.controller
        assert ctrl is not None
        ctrl.stats.periods.clear()
        for q in ([0.3, 0.2, 1.0, 60.0], [-0.3, -0.2, -1.0, 10.0]):
            r = rig.client.move_joints(q, watchdog_s=10)
            rig.client.wait_motion(r.move_id, timeout_s=30)
        nominal = 1.0 / rate_hz
        dev = [abs(p - nominal) * 1e3 for p in ctrl.stats.periods]
        return {
            "rate_hz": rate_hz,
            "cycles": len(dev),
            "p50": round(statistics.median(dev), 3),
            "p99": round(_pct(dev, 99), 3),
            "max": round(max(dev), 3),
            "overruns": ctrl.stats.overruns,
        }
    finally:
        rig.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--stops", type=int, default=40)
    ap.add_argument("--losses", type=int, default=8)
    ap.add_argument("--rpcs", type=int, default=300)
    ap.add_argument("--clients", default="0,20,50", help="state pollers per load run")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        rig = Rig(tmp, "bench-main")
        try:
            rig.enable_home()
            result: dict[str, Any] = {
                "drives": 4,
                "rpc_ratio": rpc_ratio(rig, args.rpcs),
                "rpc_ratio_cold": rpc_ratio(rig, args.rpcs // 3, gap_s=0.011),
                "stop_latency_ms": stop_latency(rig, args.stops),
                "drive_loss_detect_ms": drive_loss(rig, args.losses),
            }
            ctrl = rig.service.controller
            assert ctrl is not None
            result["overruns_under_clients"] = [
                overruns_under_clients(rig.client, ctrl, f"tcp/127.0.0.1:{rig.port}", int(n))
                for n in args.clients.split(",")
            ]
        finally:
            rig.close()
        result["loop_jitter_ms"] = [loop_jitter(tmp, 100.0), loop_jitter(tmp, 250.0)]
    result["state_query_cpu_us"] = {
        "command_server": rpc_cpu_per_query(raw=False),
        "bare_zenoh_baseline": rpc_cpu_per_query(raw=True),
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
