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
from drivers.volume_io import read_volume
from protocol.messages import JobState, JobStatus, RobotMode
from protocol.results import ScanResult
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


def test_the_guidance_host_cut_during_a_scan_stops_the_robot_and_keeps_the_frames(
        hosts: Hosts) -> None:
    """The guidance service moves the robot for its scan (a delegate, beating on its own
    name): its host cut off, the robot stops within the dead-man bound; the job fails, the
    frames acquired so far are saved, and the workstation is told why once it reaches the
    guidance host again."""
    deadman_ms = load_config(hosts.config).access.deadman_timeout_ms
    hosts.seed_probe_calibration()
    hosts.start_robot()
    hosts.start_guidance()
    ws = hosts.start_ws("scan")
    line = hosts.read_line(ws, 120.0)
    assert line.startswith("READY "), (line, hosts.log("ws"), hosts.log("guided"))
    _wait_moving(hosts)
    t_lost = time.time()
    hosts.link("guidance", up=False)
    ev = hosts.wait_stopped(t_lost)
    stop_ms = (ev.wall_time - t_lost) * 1e3
    print(f"guidance cut: stopped {stop_ms:.0f} ms after the loss")
    assert stop_ms <= deadman_ms + ALLOWANCE_MS, stop_ms
    hosts.wait_mode(RobotMode.STOPPED)
    assert "guidance silent" in hosts.audit(), hosts.audit()[-2000:]
    time.sleep(1.0)
    hosts.link("guidance", up=True)
    line = hosts.read_line(ws, 60.0)
    assert line.startswith("END "), line
    st = JobStatus.model_validate_json(line[4:])
    assert st.progress.state in (JobState.FAILED, JobState.CANCELLED), st.progress
    assert st.progress.message, st.progress  # the workstation is told why
    assert isinstance(st.result, ScanResult) and st.result.outcome != "complete", st.result
    assert 0 < st.result.frames < st.result.planned_frames
    vol = read_volume(st.result.path)  # the guidance host's file (one file system here)
    assert vol.data.any()
    assert hosts.state().mode is RobotMode.STOPPED  # nothing moved on by itself


def _wait_moving(hosts: Hosts) -> None:
    """Until the scan's robot moves (a state at most 0.1 s old says so; a step's move lasts
    longer): the cut then catches a motion the guidance service commands."""
    deadline = time.monotonic() + 20.0
    while hosts.state(max_age_s=0.1).mode is not RobotMode.MOVING:
        assert time.monotonic() < deadline, "the scan's robot never moved"
        time.sleep(0.005)
