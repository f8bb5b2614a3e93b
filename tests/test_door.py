"""Safety 16 on the robot service: a request is checked in full at the door — an error reply
never leaves a motion running, a refusal never latches STOPPED — and a motion is accepted
atomically (its reply built and valid before it can take a step); ``robot/state`` keeps its
contract in every state the controller reaches.

The cases come from an integrator's raw-zenoh probing of ``trusbot up --sim`` (issue 13): a
subnormal ``speed_scale`` was accepted with an infinite planned duration, replied
``internal`` and moved until the watchdog held it; ``1e-300`` planned 3.8e298 s; a
``watchdog_s`` of 1e-300 was accepted; an unknown command was named by its caller chunk."""

from __future__ import annotations

import json
import math
import threading
import time
from pathlib import Path

import pytest
import zenoh
from zenoh import ext as zext

from daemon.audit import AuditLog
from daemon.robot.controller import RobotController
from daemon.robot.events import EventSink
from protocol.codec import decode, encode
from protocol.errors import ErrorCode
from protocol.keys import Keys
from protocol.messages import ErrorReply, RobotMode, RobotState
from tests.robot_rig import Rig, rpdo_frames, wait_for
from tests.service_rig import ServiceRig, no_motion_since

KEYS = Keys("sim")
ME = "ws1"
GOAL = [math.radians(10), math.radians(5), math.radians(20), 10.0]


def _err(rig: ServiceRig, name: str, body: dict[str, object]) -> ErrorReply:
    replies = rig.raw(KEYS.robot_cmd(name, ME), json.dumps(body).encode())
    assert len(replies) == 1
    assert replies[0].err is not None, f"{name} {body} was accepted"
    return decode(replies[0].err.payload.to_bytes(), ErrorReply)


@pytest.mark.parametrize(("body", "field", "code"), [
    ({"q": GOAL, "speed_scale": 5e-324}, "speed_scale", "invalid_argument"),  # subnormal
    ({"q": GOAL, "speed_scale": 1e-300}, "speed_scale", "invalid_argument"),
    ({"q": GOAL, "watchdog_s": 1e-300}, "watchdog_s", "invalid_argument"),
    ({"q": GOAL, "watchdog_s": 0.015}, "watchdog_s", "out_of_limits"),  # < 2 loop periods
    ({"q": [0.0, 0.0, 0.0, 1e308]}, "q.3", "out_of_limits"),
    ({"q": [0.0, 0.0, 0.0]}, "q", "invalid_argument"),
    ({"T_R_P": [[1e308, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}, "T_R_P.0.0",
     "invalid_argument"),
    ({"T_R_P": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 1e308], [0, 0, 0, 1]]}, "T_R_P.2.3",
     "out_of_limits"),
])
def test_16_out_of_bounds_refused_at_the_door_naming_field_and_limit(
        ready: ServiceRig, body: dict[str, object], field: str, code: str) -> None:
    name = "move_pose" if "T_R_P" in body else "move_joints"
    t0 = time.monotonic()
    err = _err(ready, name, body)
    assert err.code.value == code, err
    assert err.details.get("field") == field, err
    assert field.split(".")[0] in err.message
    if code == "invalid_argument" and "limit" in err.details:  # a bound of the schema
        assert err.details["limit"], err
    no_motion_since(ready, t0)  # nothing sent, still ENABLED: nothing latched


def test_16_a_move_too_slow_to_finish_is_refused_naming_the_speed_that_fits(
        ready: ServiceRig) -> None:
    """speed_scale = 0.001 is in the schema, but 40° at 0.1 % of 30°/s would take far longer
    than loop.max_move_s (600 s): refused with out_of_limits, never started."""
    t0 = time.monotonic()
    far = [math.radians(40), math.radians(25), math.radians(90), 95.0]
    err = _err(ready, "move_joints", {"q": far, "speed_scale": 0.001})
    assert err.code is ErrorCode.OUT_OF_LIMITS and err.details["field"] == "speed_scale"
    assert err.details["limit_s"] == ready.config.loop.max_move_s
    assert "speed_scale >=" in err.message
    no_motion_since(ready, t0)
    r = ready.client.move_joints(GOAL)  # a sane one still goes
    assert r.duration_s is not None and 0 < r.duration_s < ready.config.loop.max_move_s
    ready.client.wait_motion(r.move_id or 0)


def test_16_home_with_an_impossible_deadline_is_refused(ready: ServiceRig) -> None:
    t0 = time.monotonic()
    err = _err(ready, "home", {"watchdog_s": 1e-300})
    assert err.code is ErrorCode.INVALID_ARGUMENT and err.details["field"] == "watchdog_s"
    no_motion_since(ready, t0)


def test_16_robot_state_keeps_its_contract_through_refused_requests(ready: ServiceRig) -> None:
    """While the issue's hostile moves are refused, every ``robot/state`` sample parses."""
    bad: list[str] = []
    n = 0
    lock = threading.Lock()

    def on_state(sample: zenoh.Sample) -> None:
        nonlocal n
        with lock:
            n += 1
            try:
                RobotState.model_validate_json(sample.payload.to_bytes())
            except ValueError as exc:
                bad.append(str(exc)[:200])

    sub = zext.declare_advanced_subscriber(ready.session, KEYS.robot_state, on_state)
    try:
        t0 = time.monotonic()
        for scale in (5e-324, 1e-300, 1e-5):
            ready.raw(KEYS.robot_cmd("move_joints", ME),
                      json.dumps({"q": GOAL, "speed_scale": scale}).encode())
        time.sleep(0.5)
        no_motion_since(ready, t0)
    finally:
        sub.undeclare()
    assert n >= 5 and not bad, bad[:3]


def test_unknown_command_names_the_command_not_the_caller(ready: ServiceRig) -> None:
    replies = ready.raw(f"{KEYS.root}/robot/cmd/fly/{ME}", b"{}")
    assert len(replies) == 1 and replies[0].err is not None
    err = decode(replies[0].err.payload.to_bytes(), ErrorReply)
    assert err.code is ErrorCode.NOT_FOUND
    assert "unknown command 'fly'" in err.message, err.message
    assert f"'{ME}'" not in err.message


# ---------------------------------------------------------------------------------------------
# accepted atomically: the controller with its own rig


@pytest.fixture
def homed(channel: str, tmp_path: Path):  # type: ignore[no-untyped-def]
    with Rig(channel, tmp_path) as r:
        r.enable_and_home()
        yield r


def test_16_a_failure_between_acceptance_and_start_cancels_the_motion(homed: Rig) -> None:
    """``accept`` (where the service builds and validates its reply) raising: the motion is
    gone before anything is sent, the robot stays ENABLED, nothing is latched, the next move
    goes."""
    c = homed.c
    before = c.state()
    t0 = time.monotonic()

    def refuse(state: RobotState, move_id: int, duration_s: float) -> None:
        assert state.mode in (RobotMode.MOVING, RobotMode.HOMING) and state.motion is not None
        raise ValueError("the reply cannot be built")

    with pytest.raises(ValueError, match="reply cannot"):
        c.move_joints("test", GOAL, 1.0, 5.0, accept=refuse)
    with pytest.raises(ValueError, match="reply cannot"):
        c.home("test", 30.0, accept=refuse)
    time.sleep(0.2)
    homed.recorder.flush()
    for ax in c.axes:
        sent = {t for _, _, t in rpdo_frames(homed.recorder.since(t0), ax.drive.node_id)}
        assert sent <= {ax.drive.target_counts}, (ax.name, sent)
    after = c.state()
    assert after.mode is RobotMode.ENABLED and after.motion is None
    assert after.last_motion == before.last_motion and after.commander == before.commander
    _, move_id, _ = c.move_joints("test", GOAL, 1.0, 5.0)
    assert move_id == (before.last_motion or {}).get("move_id", 0) + 1


def _valid(st: RobotState) -> RobotState:
    """What a subscriber of robot/state would parse."""
    return RobotState.model_validate_json(encode(st))


def test_16_every_state_the_controller_reaches_is_valid(channel: str, tmp_path: Path) -> None:
    """STARTING (nothing read yet), DISABLED, ENABLED unhomed, HOMING, MOVING, a held motion,
    the interlock, STOPPED, FAULT (a silent drive): each state, as published, parses."""
    seen: dict[str, RobotState] = {}
    with Rig(channel, tmp_path, start=False) as rig:
        events = EventSink(AuditLog(tmp_path / "a.jsonl"))
        c = RobotController(rig.config, events)
        try:
            seen["starting"] = _valid(c.state())  # no feedback, no heartbeat yet
        finally:
            c.close()
            events.close()
        c = rig.start_controller()
        wait_for(lambda: c.mode is RobotMode.DISABLED, what="DISABLED")
        seen["disabled"] = _valid(c.state())
        c.enable("test")
        seen["enabled"] = _valid(c.state())
        c.home("test", 30.0)
        seen["homing"] = _valid(c.state())
        wait_for(lambda: c.mode is RobotMode.ENABLED and c.state().homed, timeout_s=10.0,
                 what="homed")
        _, move_id, _ = c.move_joints("test", GOAL, 0.2, 0.3)
        seen["moving"] = _valid(c.state())
        wait_for(lambda: (c.state().last_motion or {}).get("move_id") == move_id,
                 timeout_s=20.0, what="held")
        seen["held"] = _valid(c.state())
        assert seen["held"].last_motion is not None
        c.set_interlock("test", True)
        seen["interlock"] = _valid(c.state())
        c.set_interlock("test", False)
        c.move_joints("test", [0.0, 0.0, 0.0, 0.0], 0.2, 5.0)
        c.stop("test")
        seen["stopped"] = _valid(c.state())
        c.clear_fault("test")
        rig.world.drive("rx").go_silent(True)
        wait_for(lambda: c.mode is RobotMode.FAULT, timeout_s=3.0, what="FAULT")
        seen["fault"] = _valid(c.state())
    modes = {k: v.mode for k, v in seen.items()}
    assert set(modes.values()) == set(RobotMode), modes
    assert seen["fault"].faults and not all(j.drive.online for j in seen["fault"].joints)
