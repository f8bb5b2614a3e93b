"""``trusbot up`` owns its children (daemon/supervise.py), as a real process tree: a SIGKILLed
``up`` leaves no process behind; a child's death is logged with its exit status, stops the
robot and ends ``up`` with exit code 3 (or restarts the child, configured); a stale service on
the guidance endpoint is named and refused, never taken for the child ``up`` started. Also
the endpoint check of a service started on a taken port."""

from __future__ import annotations

import os
import signal
import socket
from pathlib import Path

import pytest

from daemon.audit import read_audit
from daemon.endpoints import EndpointTakenError, open_service_session
from daemon.supervise import CHILD_DIED_EXIT
from protocol.client import RobotClient
from protocol.messages import RobotMode
from protocol.zenoh_config import ZenohSettings, open_session
from tests.robot_rig import wait_for
from tests.up_rig import Up, alive

pytestmark = [pytest.mark.slow, pytest.mark.timeout(400)]

READY = "running; Ctrl-C to stop"


def _audit(folder: Path) -> list[str]:
    return [str(r.get("message")) for r in read_audit(folder / "var" / "audit" / "robot.jsonl")]


def test_sigkill_of_up_leaves_no_process_behind(tmp_path: Path) -> None:
    up = Up(tmp_path)
    try:
        up.wait_for(READY)
        tree = up.children()
        guidance = up.child_pid("guidance service")
        assert guidance in tree and len(tree) >= 3, tree  # guidance, workstation, tracker
        os.kill(up.proc.pid, signal.SIGKILL)
        up.proc.wait(timeout=10.0)
        wait_for(lambda: not any(alive(p) for p in tree), timeout_s=10.0,
                 what=f"no process of {sorted(tree)} left")
    finally:
        up.close()


def test_a_dead_guidance_child_stops_the_robot_and_ends_up(tmp_path: Path) -> None:
    """kill -9 of the guidance child: logged with its exit status at once, the robot
    STOPPED (audit log), ``up`` ends with exit code 3 and its workstation goes too."""
    up = Up(tmp_path)
    try:
        up.wait_for(READY)
        tree = up.children()
        guidance = up.child_pid("guidance service")
        os.kill(guidance, signal.SIGKILL)
        assert up.proc.wait(timeout=60.0) == CHILD_DIED_EXIT, up.log()[-3000:]
        assert f"guidance service (pid {guidance}) died: killed by SIGKILL" in up.log()
        assert any("stop by guidance service died (killed by SIGKILL)" in m
                   for m in _audit(tmp_path))
        wait_for(lambda: not any(alive(p) for p in tree), timeout_s=20.0,
                 what="the other children gone too")
    finally:
        up.close()


def test_a_restarted_guidance_child_leaves_the_robot_stopped(tmp_path: Path) -> None:
    """With ``[supervision] restart``: the dead child is started again (a new instance, checked
    by its id), the robot stays STOPPED until cleared, and ``up`` keeps running."""
    up = Up(tmp_path, restart=True, workstation=False)
    try:
        first = up.wait_for(READY)
        settings = ZenohSettings(connect=[f"tcp/127.0.0.1:{up.robot_port}"])
        with open_session(settings) as session:
            robot = RobotClient(session, client_id="ws1")
            robot.enable()
            old = up.child_pid("guidance service")
            os.kill(old, signal.SIGKILL)
            up.wait_for("restarting it (1 of 2)", timeout_s=30.0, after=first)
            up.wait_for("guidance service up in process", timeout_s=120.0, after=first + 1)
            assert up.child_pid("guidance service") != old
            assert up.proc.poll() is None
            st = robot.state()
            assert st.mode is RobotMode.STOPPED, st.mode
    finally:
        up.close()


def test_a_stale_guidance_service_is_named_and_refused(tmp_path: Path) -> None:
    """An older ``up``'s guidance service holds the guidance endpoint: the new ``up`` must not
    take its answers for its own child's (the instance id differs): it refuses to run (exit
    code 2), naming the process that holds the endpoint."""
    stale = Up(tmp_path / "old", workstation=False)
    try:
        stale.wait_for(READY)
        holder = stale.child_pid("guidance service")
        up = Up(tmp_path / "new", workstation=False, guidance_port=stale.guidance_port)
        try:
            assert up.proc.wait(timeout=120.0) == 2, up.log()[-3000:]
            log = up.log()
            assert f"tcp/127.0.0.1:{stale.guidance_port}" in log
            assert f"pid {holder}" in log, log[-3000:]
            assert READY not in log
        finally:
            up.close()
        assert alive(holder)  # the new up did not touch it
    finally:
        stale.close()


def test_a_service_on_a_taken_endpoint_names_the_holder() -> None:
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        port = holder.getsockname()[1]
        settings = ZenohSettings(listen=[f"tcp/127.0.0.1:{port}"])
        with pytest.raises(EndpointTakenError) as ei:
            open_service_session(settings, "guidance service")
        assert f"tcp/127.0.0.1:{port}" in str(ei.value)
        assert f"pid {os.getpid()}" in str(ei.value), str(ei.value)


def test_up_runs_on_the_secure_layout(tmp_path: Path) -> None:
    """``trusbot up --sim`` with the robot's and the guidance's files of ``trusbot security
    init`` (TLS + users + ACL): its readiness check is a pipe from the child, not a zenoh
    session, so it comes up (it timed out after 60 s before), and an operator's identity file
    reaches both services."""
    from daemon.security.init import init_security
    from protocol.keys import Keys
    from tests.ports import free_port

    layout = init_security(
        tmp_path / "sec",
        endpoints={"robot": f"tls/127.0.0.1:{free_port()}",
                   "guidance": f"tls/127.0.0.1:{free_port()}"},
        operators=("ws1",), observers=("viewer",),
    )
    up = Up(tmp_path / "up", workstation=True, secure=layout.directory)
    try:
        up.wait_for(READY, timeout_s=180.0)
        # the workstation, as ws1 ([workstation] config_file): an observer page gets the
        # robot's state through it
        import asyncio
        import json
        import re

        import websockets

        url = re.search(r"observer (http://\S+)", up.log())
        assert url is not None, up.log()[-2000:]

        async def first_state() -> dict[str, object]:
            ws_url = url.group(1).replace("http://", "ws://").replace("/observer", "/ws/observer")
            async with websockets.connect(ws_url) as ws:
                while True:
                    msg = json.loads(await asyncio.wait_for(ws.recv(), 20.0))
                    if msg.get("t") == "state":
                        return dict(msg["state"])

        assert asyncio.run(first_state())["mode"] == "disabled"
        keys = Keys("sim")
        with open_session(ZenohSettings(config_file=layout.config("ws1"))) as s:
            robot = RobotClient(s, client_id="ws1", timeout_s=5.0)
            wait_for(lambda: robot.state().mode is RobotMode.DISABLED, timeout_s=20.0,
                     what="the robot over TLS + ACL")
            replies = list(s.get(keys.guidance_cmd("jobs", "ws1"), payload=b"{}", timeout=5.0))
            assert len(replies) == 1 and replies[0].ok is not None, replies
        with open_session(ZenohSettings(config_file=layout.config("viewer"))) as s:
            assert list(s.get(keys.robot_cmd("state", "viewer"), timeout=1.0)) == []
    finally:
        up.close()
