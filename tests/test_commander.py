"""Who commands the robot: the caller's name in the command key, the commander, the explicit and
logged takeover, and its release when the commander's liveliness token goes (docs/security.md).

Real robot service, real zenoh sessions on loopback, simulated drives on the virtual bus; motion
is judged on the drives' own frames and the simulator's true joints."""

from __future__ import annotations

import json
import math
import time

import pytest

from daemon.audit import read_audit
from protocol.client import RobotClient
from protocol.codec import decode
from protocol.errors import ErrorCode, NotPermittedError
from protocol.keys import Keys
from protocol.messages import ErrorReply, RobotMode
from protocol.zenoh_config import ZenohSettings, open_session
from tests.robot_rig import wait_for
from tests.service_rig import ServiceRig, no_motion_since

KEYS = Keys("sim")
GOAL = [math.radians(30), math.radians(10), math.radians(60), 60.0]


def _second(rig: ServiceRig, name: str) -> tuple[object, RobotClient]:
    """A second workstation: its own session and name."""
    cm = open_session(ZenohSettings(connect=[f"tcp/127.0.0.1:{rig.port}"]))
    s = rig.stack.enter_context(cm)
    return s, RobotClient(s, client_id=name, timeout_s=5.0)


def _audit(rig: ServiceRig, kind: str) -> list[dict[str, object]]:
    time.sleep(0.6)  # the audit log is flushed every 0.5 s
    return [r for r in read_audit(rig.config.audit.path) if r.get("kind") == kind]


def test_the_name_in_the_key_is_the_caller(ready: ServiceRig) -> None:
    """The audit log and the commander carry the key's name; a request whose ``client`` field
    names someone else is refused before anything runs."""
    st = ready.client.state()
    assert st.commander == "ws1"
    t0 = time.time()
    payload = json.dumps({"client": "ws2", "q": GOAL}).encode()
    replies = ready.raw(KEYS.robot_cmd("move_joints", "ws1"), payload)
    assert len(replies) == 1 and replies[0].err is not None
    err = decode(replies[0].err.payload.to_bytes(), ErrorReply)
    assert err.code is ErrorCode.INVALID_ARGUMENT
    assert err.details["field"] == "client" and err.details["caller"] == "ws1"
    no_motion_since(ready, t0)


def test_a_key_without_a_caller_is_refused(ready: ServiceRig) -> None:
    t0 = time.time()
    for key in (KEYS.robot_cmd_base("move_joints"), KEYS.robot_cmd_base("move_joints") + "/*"):
        replies = ready.raw(key, json.dumps({"q": GOAL}).encode())
        assert replies, key
        for r in replies:
            assert r.err is not None, key
            body = decode(r.err.payload.to_bytes(), ErrorReply)
            assert body.code is ErrorCode.INVALID_ARGUMENT, key
    no_motion_since(ready, t0)


def test_another_workstation_cannot_command_but_can_stop(ready: ServiceRig) -> None:
    _, ws2 = _second(ready, "ws2")
    t0 = time.time()
    for attempt in (
        lambda: ws2.move_joints(GOAL),
        lambda: ws2.home(),
        lambda: ws2.disable(),
        lambda: ws2.set_interlock(False),
    ):
        with pytest.raises(NotPermittedError, match="commanded by 'ws1'") as exc:
            attempt()
        assert exc.value.details == {"commander": "ws1", "client": "ws2"}
    no_motion_since(ready, t0)
    # anyone may stop (and set the needle interlock, which only refuses motion)
    r = ready.client.move_joints(GOAL, speed_scale=0.3, watchdog_s=10.0)
    time.sleep(0.2)
    assert ws2.stop().state.mode is RobotMode.STOPPED
    st = ready.client.state()
    assert st.last_motion is not None and st.last_motion["move_id"] == r.move_id
    assert st.last_motion["result"] == "stopped"
    with pytest.raises(NotPermittedError):
        ws2.clear_fault()  # the commander decides when to go on
    ready.client.clear_fault()
    rejected = _audit(ready, "rejection")
    assert any("robot/cmd/move_joints/ws2" in str(r["message"]) for r in rejected)


def test_takeover_stops_the_other_motion_and_is_logged(ready: ServiceRig) -> None:
    _, ws2 = _second(ready, "ws2")
    r = ready.client.move_joints(GOAL, speed_scale=0.3, watchdog_s=10.0)
    time.sleep(0.3)
    before = ready.world.true_joints()
    reply = ws2.take_control("ws1 froze; taking over at the bedside")
    assert reply.state.commander == "ws2"
    assert reply.state.mode is RobotMode.STOPPED  # ws1's motion did not go on
    for name in ("ry", "rx", "rz", "d"):
        wait_for(lambda n=name: ready.world.truth(n).state.name != "OPERATION_ENABLED",
                 timeout_s=2.0, what=f"{name} quick-stopped")
    after = ready.world.true_joints()
    assert abs(after[3] - before[3]) < 20.0  # stopped, far short of the 60 mm goal
    with pytest.raises(NotPermittedError, match="commanded by 'ws2'"):
        ready.client.clear_fault()
    ws2.clear_fault()
    ws2.enable()
    taken = _audit(ready, "takeover")
    assert len(taken) == 1
    details = taken[0]["details"]
    assert isinstance(details, dict)
    assert details["client"] == "ws2" and details["previous"] == "ws1"
    assert details["reason"] == "ws1 froze; taking over at the bedside"
    assert details["stopped_move"] == r.move_id


def test_takeover_of_an_idle_robot_does_not_stop_it(ready: ServiceRig) -> None:
    _, ws2 = _second(ready, "ws2")
    st = ws2.take_control("shift change").state
    assert st.mode is RobotMode.ENABLED and st.commander == "ws2"
    r = ws2.move_joints([0.0, 0.0, 0.0, 5.0])
    assert ws2.wait_motion(r.move_id).last_motion["result"] == "done"  # type: ignore[index]


def test_the_guidance_delegate_cannot_take_control(ready: ServiceRig) -> None:
    _, guidance = _second(ready, "guidance")
    with pytest.raises(NotPermittedError, match="acts for the commander"):
        guidance.take_control("no")
    r = guidance.move_joints([0.0, 0.0, 0.0, 3.0])  # acts for ws1
    guidance.wait_motion(r.move_id)
    assert ready.client.state().commander == "ws1"


def test_a_vanished_commander_leaves_no_one_in_charge(ready: ServiceRig) -> None:
    s, ws3 = _second(ready, "ws3")
    token = ws3.declare_presence()
    ws3.take_control("testing the release")
    assert ready.client.state().commander == "ws3"
    token.undeclare()
    wait_for(lambda: ready.client.state().commander is None, timeout_s=3.0,
             what="commander released")
    r = ready.client.move_joints([0.0, 0.0, 0.0, 4.0])  # no takeover needed now
    ready.client.wait_motion(r.move_id)
    assert ready.client.state().commander == "ws1"
    del s


def test_one_of_two_sessions_of_a_name_going_keeps_its_motion(ready: ServiceRig) -> None:
    """Two sessions hold ``alive/ws4`` (two processes of one identity, or the next CLI command
    before the last one's token went): one going neither stops ws4's motion nor releases it."""
    s_old, ws4_old = _second(ready, "ws4")
    s_new, ws4 = _second(ready, "ws4")
    old_token = ws4_old.declare_presence()
    token = ws4.declare_presence()
    ws4.take_control("test: ws4 commands")
    ws4.move_joints(GOAL, speed_scale=0.3)
    old_token.undeclare()
    time.sleep(0.8)  # longer than the dead-man's query and stop
    st = ready.client.state()
    assert st.mode is RobotMode.MOVING and st.commander == "ws4"
    token.undeclare()  # now no session holds the name: the dead-man stops the motion
    wait_for(lambda: ready.client.state().mode is RobotMode.STOPPED, timeout_s=3.0,
             what="the dead-man stop")
    assert ready.client.state().commander is None
    del s_old, s_new


def test_a_late_handled_disappearance_spares_what_came_after(ready: ServiceRig) -> None:
    """The token of ws1's last session went before ws1's next session moved the robot, but the
    dead-man got to it only after (a busy machine): that move goes on. One that was already
    running when the token went is stopped."""
    ctrl = ready.service.controller
    assert ctrl is not None
    gone_at = time.monotonic()
    ready.client.move_joints(GOAL, speed_scale=0.3)
    assert ctrl.client_gone("ws1", gone_at) is False
    st = ready.client.state()
    assert st.mode is RobotMode.MOVING and st.commander == "ws1"
    assert ctrl.client_gone("ws1", time.monotonic()) is True
    assert ready.client.state().mode is RobotMode.STOPPED


def test_a_job_starter_commands_through_the_delegate(ready: ServiceRig) -> None:
    """The guidance service moves the robot for a job's starter (``for_client``): only for the
    commander, and while no one commands, the starter becomes the commander, so no one else
    can slip a move in between the job's moves without a takeover."""
    _, guidance = _second(ready, "guidance")
    job_of_ws3 = guidance.acting_for("ws3")
    _, ws3 = _second(ready, "ws3")
    _, ws2 = _second(ready, "ws2")
    t0 = time.time()
    with pytest.raises(NotPermittedError, match="commanded by 'ws1'"):
        job_of_ws3.move_joints(GOAL)  # ws1 commands: not for ws3
    with pytest.raises(NotPermittedError, match="not a delegate") as exc:
        ws2.acting_for("ws1").move_joints(GOAL)  # only a delegate acts for another client
    assert exc.value.details["field"] == "for_client"
    no_motion_since(ready, t0)
    # ws1 goes: no one commands; the job's first move makes its starter the commander
    ready.client.declare_presence().undeclare()
    wait_for(lambda: ready.client.state().commander is None, timeout_s=3.0,
             what="commander released")
    r = job_of_ws3.move_joints([0.0, 0.0, math.radians(5), 2.0])
    assert ready.client.state().commander == "ws3"
    ws3.wait_motion(r.move_id)
    t1 = time.time()
    with pytest.raises(NotPermittedError, match="commanded by 'ws3'"):
        ws2.move_joints(GOAL)  # between the job's moves
    no_motion_since(ready, t1)
    r = job_of_ws3.move_joints([0.0, 0.0, 0.0, 0.0])  # the job goes on
    ws3.wait_motion(r.move_id)
