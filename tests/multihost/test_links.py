"""The robot service and its workstation on separate hosts (network namespaces joined by a
bridge, mutual TLS + ACL): a workstation that drops off during a move stops the robot within
the dead-man bound, the stop latches, the audit log names the client, and nothing moves when the
workstation comes back (DESIGN safety 15; issue 17).

Run with ``scripts/multihost`` (root); elsewhere these tests skip. The stop times over many runs
are bench/multihost.py's.
"""

from __future__ import annotations

import json
import math
import os
import signal
import time

import pytest

from config.models import load_config
from protocol.messages import RobotMode
from tests.multihost.rig import Hosts

pytestmark = [pytest.mark.multihost, pytest.mark.timeout(300)]

#: Scheduling of a shared 2-core machine on top of the dead-man rule: the rule itself adds the
#: robot service's own deaf time (protocol.presence.Listening), which this bounds.
ALLOWANCE_MS = 150.0


def _joints(hosts: Hosts) -> list[float]:
    return [j.position for j in hosts.state().joints]


def _settled(hosts: Hosts) -> list[float]:
    """The joints once the quick stop's deceleration is over (two readings 0.2 s apart
    agree within 0.01° or 0.01 mm)."""
    deadline = time.monotonic() + 5.0
    q = _joints(hosts)
    while True:
        time.sleep(0.2)
        q2 = _joints(hosts)
        if all(abs(a - b) < math.radians(0.01) for a, b in zip(q, q2, strict=True)):
            return q2
        assert time.monotonic() < deadline, f"the joints still move after the stop: {q} {q2}"
        q = q2


@pytest.mark.parametrize("how", ["cable", "SIGSTOP", "SIGKILL"])
def test_a_lost_workstation_stops_the_move_and_nothing_moves_when_it_returns(
        hosts: Hosts, how: str) -> None:
    deadman_ms = load_config(hosts.config).access.deadman_timeout_ms
    hosts.start_robot()
    ws = hosts.start_ws("move")
    time.sleep(0.3)
    assert hosts.state().mode is RobotMode.MOVING
    t_lost = time.time()
    if how == "cable":
        hosts.link("ws", up=False)  # the cable pulled: no FIN, no RST, only silence
    else:
        hosts.kill("ws", getattr(signal, how))
    ev = hosts.wait_stopped(t_lost)
    stop_ms = (ev.wall_time - t_lost) * 1e3
    print(f"{how}: stopped {stop_ms:.0f} ms after the loss")
    assert stop_ms <= deadman_ms + ALLOWANCE_MS, (how, stop_ms)
    hosts.wait_mode(RobotMode.STOPPED)
    stops = [json.loads(line) for line in hosts.audit().splitlines() if "dead-man" in line]
    assert stops and "ws1" in json.dumps(stops[-1]), hosts.audit()[-2000:]
    q_stop = _settled(hosts)
    # the workstation comes back (the cable plugged in, the process thawed): its session
    # reconnects or resumes, it reads the state, and the robot stays where it stopped
    if how == "cable":
        hosts.link("ws", up=True)
    elif how == "SIGSTOP":
        os.kill(ws.pid, signal.SIGCONT)
    time.sleep(3.0)  # beyond the link lease (2 s): a reconnect has happened by now
    st = hosts.state()
    assert st.mode is RobotMode.STOPPED, st.mode
    q = _joints(hosts)
    assert all(abs(a - b) < math.radians(0.01) for a, b in zip(q, q_stop, strict=True)), \
        (q, q_stop)


def test_a_restarted_robot_host_comes_back_disabled_with_its_audit_log(hosts: Hosts) -> None:
    hosts.start_robot()
    ws = hosts.start_ws("move")
    time.sleep(0.3)
    hosts.end("ws")  # its motion stops with it
    before = hosts.audit()
    assert "move_joints" in before, before[-2000:]
    hosts.kill("robotd")  # the robot host loses power
    hosts.procs["robotd"].wait(timeout=10.0)
    assert ws.poll() is not None
    hosts.start_robot()
    st = hosts.wait_mode(RobotMode.DISABLED)
    assert not st.homed
    assert all(j.drive.cia402_state != "operation_enabled" for j in st.joints)
    assert hosts.audit().startswith(before)  # appended to, never rewritten
