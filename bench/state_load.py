"""Concurrent ``state`` clients against a robot service, and the control loop's overruns
meanwhile (bench/robot.py, bench/robustness.py).

The clients run in a process of their own (as an integrator's would: their CPU is not the
service's), ``n`` threads on one zenoh session, each querying ``robot/cmd/state/<name>`` back
to back. Meanwhile the service runs a scan-like sequence of moves of rz (step, settle, step),
and the loop's overrun counter is read before and after.
"""

from __future__ import annotations

import math
import multiprocessing
import threading
import time
from typing import Any

from protocol.client import RobotClient
from protocol.errors import BusyError


def _hammer(endpoint: str, system: str, n: int, stop_evt: Any, ready: Any, done: Any) -> None:
    from protocol.keys import Keys
    from protocol.zenoh_config import ZenohSettings, open_session

    keys = Keys(system)
    counts = [0] * n
    with open_session(ZenohSettings(connect=[endpoint])) as session:
        stop = threading.Event()

        def run(i: int) -> None:
            key = keys.robot_cmd("state", f"load{i}")
            while not stop.is_set():
                for _ in session.get(key, payload=b"{}", timeout=2.0):
                    pass
                counts[i] += 1

        threads = [threading.Thread(target=run, args=(i,), daemon=True) for i in range(n)]
        for t in threads:
            t.start()
        ready.set()
        stop_evt.wait()
        stop.set()
        for t in threads:
            t.join(timeout=5.0)
    done.put(sum(counts))


def _state(client: RobotClient, busy: list[int]) -> Any:
    while True:
        try:
            return client.state()
        except BusyError:  # the service's state queue is full: the commander is turned away
            busy[0] += 1
            time.sleep(0.01)


def scan_moves(client: RobotClient, steps: int, step_deg: float = 4.0) -> int:
    """rz stepped ``steps`` times by ``step_deg`` and back, each move waited for (a scan);
    returns how many of the commander's state polls were turned away busy."""
    busy = [0]
    q = [j.position for j in _state(client, busy).joints]
    rz0 = q[2]
    for i in range(steps):
        q[2] = rz0 + math.radians(step_deg) * ((i + 1) if i < steps // 2 else (steps - i - 1))
        r = client.move_joints(q, watchdog_s=5.0)
        deadline = time.monotonic() + 30.0
        while True:
            st = _state(client, busy)
            if st.motion is None or st.motion.move_id != r.move_id:
                if (st.last_motion or {}).get("result") != "done":
                    raise RuntimeError(f"move {r.move_id} ended {st.last_motion} ({st.mode})")
                break
            if time.monotonic() > deadline:
                raise RuntimeError(f"move {r.move_id} did not end")
            time.sleep(0.05)
    return busy[0]


def rpc_cpu_per_query(raw: bool, clients: int = 20, seconds: float = 5.0) -> float:
    """This process's CPU (µs) per ``state`` query from ``clients`` pollers: through a
    :class:`daemon.rpc.CommandServer` with the robot service's ten commands (``state``
    answering cached bytes, as the robot's does), or (``raw``) a bare zenoh queryable that
    replies in its callback."""

    from daemon.rpc import Command, CommandServer, Encoded
    from protocol.keys import ROBOT_COMMANDS, Keys
    from protocol.messages import EmptyRequest
    from protocol.zenoh_config import ZenohSettings, open_session
    from tests.ports import free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    keys = Keys("sim")
    data = b"x" * 1500  # a state reply's size
    ctx = multiprocessing.get_context("spawn")
    with open_session(ZenohSettings(listen=[endpoint])) as session:
        closers: list[Any] = []
        if raw:
            qa = session.declare_queryable(keys.robot_cmd_base("state") + "/*",
                                           lambda q: q.reply(q.key_expr, data), complete=True)
            closers.append(qa.undeclare)
        else:
            cmds = [Command(keys.robot_cmd_base(n), EmptyRequest,
                            lambda _r: Encoded(data, "application/json"),
                            queue_depth=256 if n == "state" else 32, polled=n == "state")
                    for n in ROBOT_COMMANDS]
            server = CommandServer(session, cmds)
            server.add_catch_all(keys.robot_cmd_base("x").rsplit("/", 1)[0] + "/**",
                                 {c.key for c in cmds})
            closers.append(server.close)
        ready, stop_evt, done = ctx.Event(), ctx.Event(), ctx.Queue()
        proc = ctx.Process(target=_hammer, args=(endpoint, "sim", clients, stop_evt, ready,
                                                  done), daemon=True)
        proc.start()
        try:
            if not ready.wait(60.0):
                raise RuntimeError("state clients did not start")
            c0 = time.process_time()  # the clients count their queries from now on
            time.sleep(seconds)
            cpu = time.process_time() - c0
        finally:
            stop_evt.set()
            queries = done.get(timeout=30.0)
            proc.join(timeout=10.0)
            for close in closers:
                close()
    return round(cpu / max(queries, 1) * 1e6, 1)


def overruns_under_clients(client: RobotClient, controller: Any, endpoint: str, n: int,
                           steps: int = 16) -> dict[str, Any]:
    """Loop overruns while ``n`` state clients hammer the service and a scan runs."""
    ctx = multiprocessing.get_context("spawn")
    ready, stop_evt, done = ctx.Event(), ctx.Event(), ctx.Queue()
    proc = None
    if n:
        proc = ctx.Process(target=_hammer, args=(endpoint, client.keys.system, n, stop_evt,
                                                  ready, done), daemon=True)
        proc.start()
        if not ready.wait(60.0):
            raise RuntimeError("state clients did not start")
        time.sleep(0.5)
    before = controller.stats.overruns
    controller.stats.periods.clear()
    t0 = time.monotonic()
    busy = -1
    try:
        busy = scan_moves(client, steps)
    finally:
        elapsed = time.monotonic() - t0
        overruns = controller.stats.overruns - before
        periods = list(controller.stats.periods)
        queries = 0
        if proc is not None:
            stop_evt.set()
            queries = done.get(timeout=30.0)
            proc.join(timeout=10.0)
    nominal = 1.0 / controller.config.loop.rate_hz
    late = sorted(max(0.0, p - nominal) * 1e3 for p in periods)
    return {
        "clients": n,
        "overruns": overruns,
        "cycles": len(periods),
        "scan_s": round(elapsed, 2),
        "state_queries_per_s": round(queries / elapsed, 1),
        "commander_polls_busy": busy,
        "late_p99_ms": round(late[min(len(late) - 1, int(0.99 * len(late)))], 3) if late
        else None,
        "late_max_ms": round(late[-1], 3) if late else None,
    }
