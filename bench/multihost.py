"""The robot service and its workstation on separate hosts (issue 17); prints ONE JSON object.

Run by ``scripts/multihost --bench [--n 10] [--rtt 300]`` (root: the hosts are network
namespaces joined by a bridge, over mutual TLS + ACL as ``trusbot security init`` writes them;
tests/multihost/rig.py). The workstation host's client (ws1) takes control and starts a slow
move; then it is lost, ``n`` times each way:

* ``cable``: its link pulled at the bridge (no FIN, no RST: only silence);
* ``SIGSTOP``: the process frozen (a hung workstation);
* ``SIGKILL``: the process killed (its TCP link closes at once).

``stop_ms``: from just before the loss to the robot service's ``-> stopped`` event (its wall
clock; the same machine), p50/p99/max. Goal: p99 <= 250 ms each way (``[access]
deadman_timeout_ms`` 200 ms + the loop). ``false_stops``: stops while no client was lost
(goal 0). ``rtt_ms``: ``state`` round trips from the workstation host across the bridge, and
the same client on the robot host itself (the same TLS, no link) as the baseline, with their
ratio. ``motion`` (``--motion-s S``): the workstation moves the robot back and forth for S
seconds; ``false_stops`` counts the robot's stops then (no client was lost: goal 0) and
``state_gap_ms`` the longest gap between two states received here. Under
``MULTIHOST_NETEM`` (scripts/multihost) every link delays and drops as it says, which the JSON
records as ``netem``.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from protocol.messages import RobotMode  # noqa: E402
from tests.multihost.rig import Hosts, available  # noqa: E402


def _summary(values: list[float]) -> dict[str, float]:
    v = sorted(values)
    return {"p50": v[len(v) // 2], "p99": v[min(len(v) - 1, round(0.99 * (len(v) - 1)))],
            "max": v[-1], "n": len(v)}


def losses(hosts: Hosts, how: str, n: int) -> tuple[list[float], int]:
    out: list[float] = []
    false_stops = 0
    for _ in range(n):
        ws = hosts.start_ws("move")
        t_armed = time.time()
        time.sleep(0.3)
        if hosts.stopped_since(t_armed) is not None:
            false_stops += 1
        t_lost = time.time()
        if how == "cable":
            hosts.link("ws", up=False)
        else:
            hosts.kill("ws", getattr(signal, how))
        ev = hosts.wait_stopped(t_lost)
        out.append((ev.wall_time - t_lost) * 1e3)
        hosts.wait_mode(RobotMode.STOPPED)
        if how == "cable":
            hosts.link("ws", up=True)
        hosts.end("ws")
        if ws.poll() is None:
            ws.kill()
    return out, false_stops


def motion(hosts: Hosts, seconds: float) -> dict[str, Any]:
    """Moves for ``seconds`` with no client lost: the stops counted are false ones."""
    t0 = time.time()
    gaps: list[float] = []
    last = time.monotonic()
    seen = None
    ws = hosts.start_ws("moves", str(seconds))
    while ws.poll() is None:
        st = hosts.latest()
        if st is not None and st[1] is not seen:
            gaps.append((st[0] - last) * 1e3)
            last, seen = st[0], st[1]
        time.sleep(0.005)
    assert ws.stdout is not None
    lines = ws.stdout.read().strip().splitlines()
    if not lines:
        raise RuntimeError(f"the workstation's moves ended without a report:\n{hosts.log('ws')}")
    report = json.loads(lines[-1])
    hosts.end("ws")
    stops = [ev for ev in list(hosts.events)
             if ev.kind == "state" and ev.details.get("new") == "stopped" and ev.wall_time >= t0]
    return {"seconds": seconds, "moves": report["moves"], "false_stops": len(stops),
            "moves_not_done": report["stopped"], "errors": report["errors"],
            "state_gap_ms": max(gaps[1:], default=0.0),
            "stop_reasons": [ev.message for ev in stops][:5]}


def rtt(hosts: Hosts, host: str, n: int) -> dict[str, float]:
    argv = [sys.executable, "-m", "tests.multihost.ws_client",
            str(hosts.layout.config("ws1")), "rtt", str(n)]
    r = subprocess.run(["ip", "netns", "exec", hosts.netns(host), *argv], cwd=ROOT,
                       env=dict(os.environ, PYTHONPATH=str(ROOT)), capture_output=True,
                       text=True, timeout=300, check=True)
    return dict(json.loads(r.stdout.strip().splitlines()[-1]))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=10, help="losses of each kind")
    ap.add_argument("--rtt", type=int, default=300, help="state round trips per host")
    ap.add_argument("--motion-s", type=float, default=60.0,
                    help="seconds of motion with no client lost (false stops)")
    ap.add_argument("--no-losses", action="store_true", help="only the motion and round trips")
    args = ap.parse_args()
    if not available():
        sys.exit("bench/multihost.py runs inside scripts/multihost --bench (root)")
    with tempfile.TemporaryDirectory(prefix="trusbot-multihost-") as d:
        hosts = Hosts(Path(d))
        try:
            hosts.start_robot()
            out: dict[str, Any] = {"netem": os.environ.get("TRUSBOT_MULTIHOST_NETEM"),
                                   "stop_ms": {}, "false_stops": 0}
            if not args.no_losses:
                for how in ("cable", "SIGSTOP", "SIGKILL"):
                    stops, false_stops = losses(hosts, how, args.n)
                    out["stop_ms"][how] = _summary(stops)
                    out["false_stops"] += false_stops
            if args.motion_s > 0:
                out["motion"] = motion(hosts, args.motion_s)
                out["false_stops"] += out["motion"]["false_stops"]
            link, local = rtt(hosts, "ws", args.rtt), rtt(hosts, "robot", args.rtt)
            out["rtt_ms"] = {"across_bridge": link, "same_host": local,
                             "ratio_p50": link["p50"] / local["p50"]}
            out["goal"] = {"stop_p99_ms": 250.0, "false_stops": 0}
            out["met"] = (all(s["p99"] <= 250.0 for s in out["stop_ms"].values())
                          and out["false_stops"] == 0)
            print(json.dumps(out))
        finally:
            hosts.close()


if __name__ == "__main__":
    main()
