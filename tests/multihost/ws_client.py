"""The workstation host's client (identity ws1), run in its own network namespace by the
multihost rig: ``python -m tests.multihost.ws_client CONFIG ACTION``.

``move``: declare presence, take control, clear a latched stop, enable, home if needed, start a
slow long move, print ``READY``, then keep reading the state (which renews nothing: only the
dead-man's beats keep the motion alive) until killed. ``scan``: the same preparation, then a
long rotary scan through the guidance service; ``READY <job id>`` once it has frames, then
``END <JobStatus JSON>`` when the job has ended (polling through any link loss). ``rtt N``:
print the median and p99 of N ``state`` round trips, in ms, as JSON."""

from __future__ import annotations

import json
import math
import statistics
import sys
import time
from pathlib import Path

from protocol.client import GuidanceClient, RobotClient
from protocol.errors import TrusbotError
from protocol.messages import JobReply, JobRequest, JobsReply, JobState, ScanRequest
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


def _prepare(c: RobotClient) -> None:
    c.take_control("multihost test: this workstation moves the robot")
    c.make_ready(clear=True)


def scan(c: RobotClient) -> None:
    _prepare(c)
    g = GuidanceClient(c.session, "sim", "ws1", timeout_s=5.0)
    # slow steps (4° at 0.1 of the joints' speed: most of a step's time is motion), so that a
    # link cut catches the guidance service's move
    r = g.call("scan", ScanRequest(client="ws1", kind="rotary", start=-40.0, stop=40.0,
                                   step=4.0, speed_scale=0.1, name="mh-scan"), JobReply)
    job_id = r.job.progress.job_id
    while True:
        st = g.call("jobs", JobRequest(client="ws1", job_id=job_id), JobsReply).jobs[0]
        if st.progress.state is not JobState.RUNNING:
            print(f"END {st.model_dump_json()}", flush=True)
            return
        if st.progress.fraction > 0.1:
            break
        time.sleep(0.1)
    print(f"READY {job_id}", flush=True)
    while True:
        try:
            st = g.call("jobs", JobRequest(client="ws1", job_id=job_id), JobsReply).jobs[0]
        except TrusbotError:
            time.sleep(0.5)  # the guidance host unreachable: ask again
            continue
        if st.progress.state is not JobState.RUNNING:
            print(f"END {st.model_dump_json()}", flush=True)
            return
        time.sleep(0.3)


def move(c: RobotClient) -> None:
    _prepare(c)
    q = [j.position for j in c.state().joints]
    goal = FAR if abs(q[2]) < math.radians(45) else NEAR
    c.move_joints(goal, speed_scale=0.2, watchdog_s=60.0)
    print("READY", flush=True)
    while True:
        c.state()
        time.sleep(0.1)


def moves(c: RobotClient, seconds: float) -> None:
    """Back and forth for ``seconds``; print ``{"moves": n, "stopped": k, "errors": [...]}``:
    ``stopped`` counts moves that did not end done (a stop nobody asked for), each then
    cleared and the robot re-enabled, as a person would."""
    _prepare(c)
    n, stopped, errors = 0, 0, []
    t_end = time.monotonic() + seconds
    goal = FAR
    while time.monotonic() < t_end:
        try:
            r = c.move_joints(goal, speed_scale=0.5, watchdog_s=60.0)
            c.wait_motion(r.move_id, timeout_s=120.0)
            n += 1
        except TrusbotError as exc:
            stopped += 1
            errors.append(str(exc)[:200])
            _prepare(c)
        goal = NEAR if goal is FAR else FAR
    print(json.dumps({"moves": n, "stopped": stopped, "errors": errors[:5]}), flush=True)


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
        elif action == "scan":
            scan(c)
        elif action == "moves":
            moves(c, float(sys.argv[3]))
        elif action == "rtt":
            rtt(c, int(sys.argv[3]))
        token.undeclare()


if __name__ == "__main__":
    main()
