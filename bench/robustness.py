"""Robustness figures of issue 13, printed as ONE JSON object.

* ``requests``: requests generated from each request model's schema (tests/schema_strategies.py:
  allowed values, bounds and one ulp beyond, subnormals, ±1e308, -0.0, huge integers, long
  strings, unknown fields), sent raw to every command of the robot service (its own rig, with
  a bus recorder), of the guidance service (the whole simulated stack in this process, with a
  true probe and needle calibration stored) and to every browser command of the workstation
  (its hub over a fake of the services). Per command: tried, accepted, clear errors, internal
  errors (goal 0), motions after an error (goal 0), jobs failed after acceptance for a reason
  checkable at the door (goal 0), and any other broken rule (tests/robustness_rig.py).
* ``loop_overruns``: on ``trusbot up --sim`` (its own process tree, as a user runs it), the
  control loop's overruns during a scan-like sequence of 16 rz moves while 0, 20 and 50
  clients (another process) query ``state`` back to back; the 0-client run is the baseline
  (goal: 0 with 20 clients).
* ``sigkill_up_to_no_process_s``: from SIGKILL of ``trusbot up`` to no process of its tree
  left (guidance, workstation, multiprocessing's tracker), over a few runs.

Run: ``uv run python bench/robustness.py [--robot 40 --guidance 12 --browser 60]``.
"""

from __future__ import annotations

import argparse
import json
import logging
import multiprocessing
import os
import signal
import statistics
import sys
import tempfile
import time
import warnings
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from bench.state_load import _hammer, scan_moves  # noqa: E402
from protocol.client import RobotClient  # noqa: E402
from protocol.keys import ROBOT_COMMANDS  # noqa: E402
from protocol.zenoh_config import ZenohSettings, open_session  # noqa: E402
from tests.robustness_rig import (  # noqa: E402
    GuidanceProbe,
    Outcome,
    RobotProbe,
    StateWatch,
    guidance_overrides,
    robot_strategies,
)
from tests.schema_strategies import request_payloads  # noqa: E402

READY = "running; Ctrl-C to stop"


def _run(strategy: st.SearchStrategy[Any], n: int, fn: Callable[[Any], None]) -> None:
    @settings(max_examples=n, deadline=None, database=None,
              suppress_health_check=list(HealthCheck))
    @given(x=strategy)
    def run(x: Any) -> None:
        fn(x)

    run()


def _tally(outcomes: list[Outcome]) -> dict[str, Any]:
    by: dict[str, list[Outcome]] = defaultdict(list)
    for o in outcomes:
        by[o.command].append(o)
    per = {}
    for name, os_ in sorted(by.items()):
        per[name] = {
            "tried": len(os_),
            "accepted": sum(o.accepted for o in os_),
            "clear_errors": sum(o.clear_error for o in os_),
            "internal_errors": sum(o.internal for o in os_),
            "motions_after_error": sum(o.moved_after_error for o in os_),
            "jobs_failed_for_a_door_reason": sum(o.job_failed_at_door_reason for o in os_),
            "other_problems": sum(bool(o.problems) and not (o.internal or o.moved_after_error
                                                            or o.job_failed_at_door_reason)
                                  for o in os_),
        }
    examples = [f"{o.command}: {p}" for o in outcomes for p in o.problems][:10]
    total = {k: sum(v[k] for v in per.values()) for k in next(iter(per.values()))}
    return {"per_command": per, "total": total, "problems": examples}


def robot_requests(tmp: Path, n: int) -> list[Outcome]:
    from tests.service_rig import ServiceRig

    (tmp / "robot").mkdir()
    rig = ServiceRig(f"rb{os.getpid()}", tmp / "robot")
    outcomes: list[Outcome] = []
    try:
        rig.wait_started()
        rig.enable_home()
        ctrl = rig.service.controller
        probe = RobotProbe(rig.session, rig.client, rig.recorder, ctrl,
                           rig.config.loop.max_move_s)
        strategies = robot_strategies(rig.config)
        watch = StateWatch(rig.session)
        for name in ROBOT_COMMANDS:
            def one(payload: bytes, name: str = name) -> None:
                outcomes.append(probe.probe(name, payload))
                probe.restore()

            _run(strategies[name], n, one)
        watch.close()
        if watch.bad:
            outcomes.append(Outcome("robot/state", problems=watch.bad[:3]))
    finally:
        rig.close()
    return outcomes


def guidance_requests(tmp: Path, n: int) -> list[Outcome]:
    from tests.stack_rig import StackRig

    outcomes: list[Outcome] = []
    (tmp / "stack").mkdir()
    with StackRig(f"gb{os.getpid()}", tmp / "stack") as rig:
        rig.enable_home()
        rig.store_true_probe_calibration()
        rig.store_true_needle_calibration()
        commands = {c.key.rsplit("/", 1)[-1]: c.request_model
                    for c in rig.guidance._commands()}
        overrides = guidance_overrides(rig.config)
        probe = GuidanceProbe(rig)
        for name, model in sorted(commands.items()):
            def one(payload: bytes, name: str = name) -> None:
                outcomes.append(probe.probe(name, payload))
                probe.restore()

            _run(request_payloads(model, overrides), n, one)
    return outcomes


def browser_requests(n: int) -> list[Outcome]:
    from starlette.testclient import TestClient

    from tests.test_workstation import TOKEN, FakeBridge, recv_json
    from workstation.commands import BROWSER_COMMANDS
    from workstation.server import Hub, create_app

    outcomes: list[Outcome] = []
    bridge = FakeBridge()
    hub = Hub(bridge, TOKEN, client_prefix="b", poll_s=0.1, max_fps=0.0)  # type: ignore[arg-type]
    with TestClient(create_app(hub)) as client, \
            client.websocket_connect(f"/ws?token={TOKEN}") as ws:
        recv_json(ws, lambda m: m["t"] == "hello")
        counter = [0]
        for name, model in sorted(BROWSER_COMMANDS.items()):
            def one(args: Any, name: str = name) -> None:
                counter[0] += 1
                i = counter[0]
                before = len(bridge.commands())
                ws.send_text(json.dumps({"t": "cmd", "id": i, "name": name, "args": args}))
                r = recv_json(ws, lambda m: m.get("id") == i and m["t"] in ("reply", "error"))
                out = Outcome(name, accepted=r["t"] == "reply", code=r.get("code"))
                if r["t"] == "error":
                    out.internal = r["code"] == "internal"
                    if out.internal or not r.get("message"):
                        out.problems.append(f"{r['code']}: {r.get('message')}")
                    calls = [c for c in bridge.commands()[before:] if c[0] in (
                        "robot", "guidance") and c[2] not in ("jobs", "calibration", "cancel")]
                    if r["code"] == "invalid_argument" and name != "stop" and calls:
                        out.moved_after_error = True
                        out.problems.append(f"services called after an error: {calls}")
                outcomes.append(out)

            _run(st.one_of(st.just({}), request_payloads(model).map(json.loads)), n, one)
    return outcomes


# ---------------------------------------------------------------------------------------------
# trusbot up as a process tree


def _up(tmp: Path, name: str) -> Any:
    from tests.up_rig import Up

    up = Up(tmp / name, workstation=(name != "load"))
    up.wait_for(READY, timeout_s=180.0)
    return up


def loop_overruns(tmp: Path, clients: list[int]) -> list[dict[str, Any]]:
    up = _up(tmp, "load")
    out = []
    try:
        endpoint = f"tcp/127.0.0.1:{up.robot_port}"
        with open_session(ZenohSettings(connect=[endpoint])) as session:
            robot = RobotClient(session, client_id="bench")
            robot.enable()
            r = robot.home()
            robot.wait_motion(r.move_id or 0, timeout_s=30.0)
            ctx = multiprocessing.get_context("spawn")
            for n in clients:
                ready, stop_evt, done = ctx.Event(), ctx.Event(), ctx.Queue()
                proc = None
                if n:
                    proc = ctx.Process(target=_hammer, args=(endpoint, "sim", n, stop_evt,
                                                              ready, done), daemon=True)
                    proc.start()
                    ready.wait(60.0)
                    time.sleep(0.5)
                o0 = robot.state().loop_overruns
                t0 = time.monotonic()
                busy = scan_moves(robot, 16)
                elapsed = time.monotonic() - t0
                o1 = robot.state().loop_overruns
                queries = 0
                if proc is not None:
                    stop_evt.set()
                    queries = done.get(timeout=30.0)
                    proc.join(timeout=10.0)
                out.append({"clients": n, "overruns": o1 - o0, "scan_s": round(elapsed, 2),
                            "state_queries_per_s": round(queries / elapsed, 1),
                            "commander_polls_busy": busy})
    finally:
        up.close()
    return out


def sigkill_cleanup(tmp: Path, runs: int) -> dict[str, Any]:
    from tests.up_rig import alive

    times: list[float] = []
    left: list[int] = []
    for i in range(runs):
        up = _up(tmp, f"kill{i}")
        try:
            tree = up.children()
            t0 = time.monotonic()
            os.kill(up.proc.pid, signal.SIGKILL)
            deadline = t0 + 30.0
            while any(alive(p) for p in tree) and time.monotonic() < deadline:
                time.sleep(0.005)
            times.append(time.monotonic() - t0)
            left.append(sum(alive(p) for p in tree))
        finally:
            up.close()
    return {"runs": runs, "processes_in_tree": len(tree), "median_s": round(
        statistics.median(times), 3), "max_s": round(max(times), 3),
        "processes_left": max(left)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--robot", type=int, default=40, help="examples per robot command")
    ap.add_argument("--guidance", type=int, default=12, help="examples per guidance command")
    ap.add_argument("--browser", type=int, default=60, help="examples per browser command")
    ap.add_argument("--clients", default="0,20,50")
    ap.add_argument("--kills", type=int, default=3)
    ap.add_argument("--parts", default="requests,loop,kill")
    args = ap.parse_args()
    parts = set(args.parts.split(","))
    logging.basicConfig(level=logging.ERROR)
    warnings.filterwarnings("ignore")
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        result: dict[str, Any] = {}
        if "requests" in parts:
            result["requests"] = {
                "robot": _tally(robot_requests(tmp, args.robot)),
                "guidance": _tally(guidance_requests(tmp, args.guidance)),
                "browser": _tally(browser_requests(args.browser)),
            }
        if "loop" in parts:
            result["loop_overruns"] = loop_overruns(
                tmp, [int(x) for x in args.clients.split(",")])
        if "kill" in parts:
            result["sigkill_up_to_no_process_s"] = sigkill_cleanup(tmp, args.kills)
    goals = {"internal_errors": 0, "motions_after_error": 0,
             "jobs_failed_for_a_door_reason": 0, "overruns_with_20_clients": 0}
    result["goals"] = goals
    print(json.dumps(result))


if __name__ == "__main__":
    main()
