"""Access-control figures (issue 8); prints ONE JSON object.

A robot service (4 simulated drives on the virtual bus) behind the configuration that
``trusbot security init`` writes (mutual TLS, user/password, default-deny ACL on exact command
keys with the caller's name in the key), and, for the baseline, a second one on plain loopback
TCP in the same process and run.

* ``deadman_stop_ms``: a workstation process (``--child``: its own session as ``ws1``, holds
  ``alive/ws1``, takes control, starts a slow move and keeps renewing the motion watchdog) is
  killed; from just before ``kill`` to the robot service's ``-> stopped`` event (its wall clock,
  same host), p50/p99/max. ``SIGKILL``: the link closes at once. ``SIGSTOP``: a frozen process
  or pulled cable, found when its beats (every 50 ms) stop for ``[access]
  deadman_timeout_ms`` (200 ms; before the beats, the announced lease ``lease_ms``, 2 s).
* ``rpc_ratio_tls_acl``: median round trip of ``state`` over TLS + ACL divided by the same over
  plain TCP, interleaved query by query.
* ``hostile``: per robot command, hostile payloads sent as ws1 (the commander, so only
  validation stands in the way) and how many failed: any reply other than exactly one error
  (``state`` may answer), a robot that leaves ENABLED, or a new drive target on the bus.
  Must be 0.

Run: ``uv run python bench/security.py [--kills 10] [--freezes 4] [--rtt 400] [--hostile 150]``.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import random
import signal
import statistics
import struct
import subprocess
import sys
import tempfile
import threading
import time
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import can
import zenoh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from config.models import RobotConfig, default_sim_config  # noqa: E402
from daemon.robot.service import RobotService  # noqa: E402
from daemon.security import SecurityLayout, init_security  # noqa: E402
from protocol.client import RobotClient  # noqa: E402
from protocol.codec import decode  # noqa: E402
from protocol.errors import TrusbotError  # noqa: E402
from protocol.keys import ROBOT_COMMANDS, Keys  # noqa: E402
from protocol.messages import (  # noqa: E402
    REQUEST_MODELS,
    Event,
    RobotMode,
)
from protocol.zenoh_config import LEASE_MS, ZenohSettings, open_session  # noqa: E402
from simulators.robot_world import SimRobotWorld  # noqa: E402

KEYS = Keys("sim")
MODELS = REQUEST_MODELS  # the robot service's request model of each command
FIELDS = ("client", "q", "T_R_P", "speed_scale", "watchdog_s", "needle_inserted", "reason",
          "for_client")


def _free_port() -> int:
    from tests.ports import free_port

    return free_port()


def _pct(values: list[float], p: float) -> float:
    v = sorted(values)
    return v[min(len(v) - 1, round(p / 100 * (len(v) - 1)))]


def _summary(values: list[float]) -> dict[str, float]:
    return {"p50": round(_pct(values, 50), 1), "p99": round(_pct(values, 99), 1),
            "max": round(max(values), 1), "n": len(values)}


def _identity(layout: SecurityLayout, name: str) -> ZenohSettings:
    return ZenohSettings(config_file=layout.config(name))


class Service:
    """A robot service with its simulated drives; ``zenoh`` settings decide plain or secure."""

    def __init__(self, tmp: Path, name: str, zenoh_settings: ZenohSettings) -> None:
        data = default_sim_config().model_dump(mode="python")
        data["can"]["channel"] = name
        data["audit"]["path"] = tmp / f"audit-{name}.jsonl"
        data["zenoh"] = zenoh_settings.model_dump(mode="python")
        # drives, their simulator and the bench share one process (as in tests/stack_rig.py):
        # longer heartbeats keep a busy host from faulting the drives; no figure here uses them
        data["drive"]["heartbeat_ms"] = 250
        data["drive"]["master_timeout_ms"] = 1000
        self.config = RobotConfig.model_validate(data)
        self.stack = ExitStack()
        self.world = self.stack.enter_context(SimRobotWorld(self.config))
        self.service = self.stack.enter_context(RobotService(self.config))
        self.targets: list[tuple[float, int, int]] = []  # (time, node, target) of RPDO1
        self.bus = can.Bus(interface="virtual", channel=name)
        self.notifier = can.Notifier(self.bus, [self._on_frame], timeout=0.05)
        self.stack.callback(self.bus.shutdown)
        self.stack.callback(self.notifier.stop)

    def _on_frame(self, msg: can.Message) -> None:
        if 0x200 < msg.arbitration_id < 0x280 and len(msg.data) >= 6:
            self.targets.append((time.monotonic(), msg.arbitration_id - 0x200,
                                 struct.unpack_from("<i", msg.data, 2)[0]))

    def close(self) -> None:
        self.stack.close()


def _wait(pred: Any, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise RuntimeError(f"timed out waiting for {what}")
        time.sleep(0.01)


# --------------------------------------------------------------------------- the workstation
def child(config_file: str) -> None:
    """The killed workstation: take control, start a slow move, renew its watchdog."""
    settings = ZenohSettings(config_file=Path(config_file))
    with open_session(settings) as s:
        c = RobotClient(s, client_id="ws1", timeout_s=5.0)
        token = c.declare_presence()
        c.take_control("bench: the workstation about to be killed")
        c.move_joints([math.radians(40), math.radians(25), math.radians(90), 95.0],
                      speed_scale=0.2, watchdog_s=60.0)
        print("READY", flush=True)
        while True:
            c.state()
            time.sleep(0.1)
        token.undeclare()


def deadman(svc: Service, op: RobotClient, layout: SecurityLayout, how: str,
            n: int) -> list[float]:
    stopped: list[float] = []
    lock = threading.Lock()

    def on_event(sample: zenoh.Sample) -> None:
        ev = Event.model_validate_json(sample.payload.to_bytes())
        if ev.kind == "state" and ev.details.get("new") == "stopped":
            with lock:
                stopped.append(ev.wall_time)

    sub = op.session.declare_subscriber(KEYS.robot_event, on_event)
    out: list[float] = []
    try:
        for _ in range(n):
            st = op.state()
            if st.mode in (RobotMode.STOPPED, RobotMode.FAULT):
                op.take_control("bench: re-arm")
                op.clear_fault()
            if op.state().mode is RobotMode.DISABLED:
                op.take_control("bench: re-arm")
                op.enable()
            proc = subprocess.Popen(
                [sys.executable, __file__, "--child", str(layout.config("ws1"))],
                cwd=ROOT, stdout=subprocess.PIPE, text=True,
            )
            try:
                assert proc.stdout is not None
                if proc.stdout.readline().strip() != "READY":
                    raise RuntimeError("workstation child did not start")
                time.sleep(0.3)
                with lock:
                    stopped.clear()
                t_kill = time.time()
                os.kill(proc.pid, getattr(signal, how))
                _wait(lambda: bool(stopped), LEASE_MS / 1000 + 5.0, f"{how} dead-man stop")
                with lock:
                    out.append((stopped[0] - t_kill) * 1e3)
            finally:
                proc.kill()
                proc.wait()
            _wait(lambda: op.state().mode is RobotMode.STOPPED, 5.0, "stopped")
    finally:
        sub.undeclare()
    return out


def rtt(secure: RobotClient, plain: RobotClient, n: int) -> dict[str, float]:
    t_s: list[float] = []
    t_p: list[float] = []
    for i in range(n + 20):
        for client, acc in ((secure, t_s), (plain, t_p)):
            time.sleep(0.012)  # more than a loop period: each reply is built afresh
            t0 = time.perf_counter()
            client.state()
            if i >= 20:
                acc.append((time.perf_counter() - t0) * 1e3)
    ms, mp = statistics.median(t_s), statistics.median(t_p)
    return {"rpc_ratio_tls_acl": round(ms / mp, 2), "tls_acl_ms": round(ms, 3),
            "plain_ms": round(mp, 3)}


def _hostile_payload(rng: random.Random) -> bytes:
    kind = rng.randrange(4)
    if kind == 0:
        return bytes(rng.randrange(256) for _ in range(rng.randrange(300)))
    if kind == 1:
        return json.dumps(rng.choice([None, 1, -1e308, "x" * 50, [], {}, [1, 2], True])).encode()
    values = ["NaN", "Infinity", "-1e999", "1e999", '"x"', "null", "[]", "{}", "true",
              "[NaN, 0, 0, 0]", "[1e308, 1e308, 1e308, 1e308]", '"' + "z" * 300 + '"',
              "[[1, 0], [0]]", "-0", str(2**70), '"ws2"', '"a/b*"']
    fields = rng.sample(FIELDS, rng.randrange(1, 4))
    body = ", ".join(f'"{f}": {rng.choice(values)}' for f in fields)
    return ("{" + body + ("}" if kind == 2 else "")).encode()


def hostile(svc: Service, session: zenoh.Session, op: RobotClient, n: int,
            seed: int = 7) -> dict[str, Any]:
    rng = random.Random(seed)
    ctrl = svc.service.controller
    assert ctrl is not None
    hold = {ax.drive.node_id: ax.drive.target_counts for ax in ctrl.axes}
    per: dict[str, dict[str, int]] = {}
    t0 = time.monotonic()
    for name in ROBOT_COMMANDS:
        tried = failed = 0
        key = KEYS.robot_cmd(name, "ws1")
        while tried < n:
            payload = _hostile_payload(rng)
            try:
                decode(payload, MODELS[name])
                if name != "state":
                    continue  # a valid request is a command, not hostile input
            except TrusbotError:
                pass
            tried += 1
            replies = list(session.get(key, payload=payload, timeout=5.0))
            ok = len(replies) == 1 and (replies[0].err is not None or name == "state")
            if not ok or ctrl.mode is not RobotMode.ENABLED:
                failed += 1
        per[name] = {"tried": tried, "failed": failed}
    time.sleep(0.15)
    moved = [t for t in svc.targets if t[0] >= t0 and t[2] != hold.get(t[1])]
    return {"per_command": per, "total_tried": sum(v["tried"] for v in per.values()),
            "total_failed": sum(v["failed"] for v in per.values()) + len(moved),
            "new_drive_targets": len(moved),
            "still_answering": op.state().mode is RobotMode.ENABLED}


def attacker(layout_dir: Path, robot_ep: str) -> dict[str, Any]:
    """tests/attacker.py (zenoh only) against the secured service: cases per role, breaches
    (goal 0) and whether its controls passed."""
    out = subprocess.run(
        [sys.executable, str(Path(__file__).resolve().parents[1] / "tests" / "attacker.py"),
         str(layout_dir), robot_ep], capture_output=True, text=True, timeout=600)
    rep = json.loads(out.stdout)
    return {"cases": rep["cases"], "cases_per_role": rep["cases_per_role"],
            "breaches": len(rep["breaches"]), "breach_list": rep["breaches"],
            "controls_ok": all(rep["controls"].values())}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--child", metavar="CONFIG")
    ap.add_argument("--kills", type=int, default=10)
    ap.add_argument("--freezes", type=int, default=4)
    ap.add_argument("--rtt", type=int, default=400)
    ap.add_argument("--hostile", type=int, default=150)
    args = ap.parse_args()
    logging.disable(logging.WARNING)  # every hostile payload is a logged rejection
    if args.child:
        child(args.child)
        return
    with tempfile.TemporaryDirectory() as d, ExitStack() as stack:
        tmp = Path(d)
        robot_ep = f"tls/127.0.0.1:{_free_port()}"
        layout = init_security(
            tmp / "sec",
            endpoints={"robot": robot_ep, "guidance": f"tls/127.0.0.1:{_free_port()}"},
            operators=("ws1", "ws2"), observers=("viewer",),
        )
        secure = Service(tmp, "bench-tls", _identity(layout, "robot"))
        stack.callback(secure.close)
        s_sec = stack.enter_context(open_session(_identity(layout, "ws1")))
        op = RobotClient(s_sec, client_id="ws1", timeout_s=5.0)
        out: dict[str, Any] = {
            "lease_ms": LEASE_MS,
            "deadman_timeout_ms": secure.config.access.deadman_timeout_ms,
        }
        port = _free_port()
        with ExitStack() as baseline:  # the plain service only for the round-trip baseline
            plain = Service(tmp, "bench-plain", ZenohSettings(listen=[f"tcp/127.0.0.1:{port}"]))
            baseline.callback(plain.close)
            s_plain = baseline.enter_context(
                open_session(ZenohSettings(connect=[f"tcp/127.0.0.1:{port}"])))
            base = RobotClient(s_plain, client_id="ws1", timeout_s=5.0)
            for c in (op, base):
                _wait(lambda c=c: _alive(c), 15.0, "robot service")
            out.update(rtt(op, base, args.rtt))
        out["attacker"] = attacker(layout.directory, robot_ep)
        op.enable()
        r = op.home()
        op.wait_motion(r.move_id, timeout_s=20.0)
        out["hostile"] = hostile(secure, s_sec, op, args.hostile)
        out["deadman_stop_ms"] = {
            "SIGKILL": _summary(deadman(secure, op, layout, "SIGKILL", args.kills)),
            "SIGSTOP": _summary(deadman(secure, op, layout, "SIGSTOP", args.freezes)),
        }
        print(json.dumps(out))


def _alive(c: RobotClient) -> bool:
    try:
        return c.state().mode is RobotMode.DISABLED
    except TrusbotError:
        return False


if __name__ == "__main__":
    main()
