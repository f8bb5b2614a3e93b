"""The workstation host's client (identity ws1), run in its own network namespace by the
multihost rig: ``python -m tests.multihost.ws_client CONFIG ACTION``.

``move``: declare presence, take control, clear a latched stop, enable, home if needed, start a
slow long move, print ``READY``, then keep reading the state (which renews nothing: only the
dead-man's beats keep the motion alive) until killed. ``rtt N``: print the median and p99 of N
``state`` round trips, in ms, as JSON."""

from __future__ import annotations

import json
import math
import statistics
import sys
import time
from pathlib import Path

from protocol.client import RobotClient
from protocol.messages import RobotMode
from protocol.zenoh_config import ZenohSettings, open_session

#: A long, slow move: seconds of motion at 0.2 of the joints' speeds.
FAR = [math.radians(40), math.radians(25), math.radians(90), 95.0]
NEAR = [0.0, 0.0, 0.0, 5.0]


def _ready(c: RobotClient) -> None:
    deadline = time.monotonic() + 60.0
    while True:
        try:
            c.state()
            return
        except Exception:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def move(c: RobotClient) -> None:
    c.take_control("multihost test: this workstation moves the robot")
    st = c.state()
    if st.mode in (RobotMode.STOPPED, RobotMode.FAULT):
        c.clear_fault()
    if c.state().mode is RobotMode.DISABLED:
        c.enable()
    if not c.state().homed:
        c.wait_motion(c.home().move_id, timeout_s=60.0)
    q = [j.position for j in c.state().joints]
    goal = FAR if abs(q[2]) < math.radians(45) else NEAR
    c.move_joints(goal, speed_scale=0.2, watchdog_s=60.0)
    print("READY", flush=True)
    while True:
        c.state()
        time.sleep(0.1)


def rtt(c: RobotClient, n: int) -> None:
    out: list[float] = []
    for _ in range(n + 10):
        time.sleep(0.012)
        t0 = time.perf_counter()
        c.state()
        out.append((time.perf_counter() - t0) * 1e3)
    v = sorted(out[10:])
    print(json.dumps({"p50": statistics.median(v), "p99": v[min(len(v) - 1, int(0.99 * len(v)))],
                      "n": len(v)}), flush=True)


def main() -> None:
    config, action = Path(sys.argv[1]), sys.argv[2]
    with open_session(ZenohSettings(config_file=config)) as s:
        c = RobotClient(s, client_id="ws1", timeout_s=5.0)
        token = c.declare_presence()
        _ready(c)
        if action == "move":
            move(c)
        elif action == "rtt":
            rtt(c, int(sys.argv[3]))
        token.undeclare()


if __name__ == "__main__":
    main()
