"""The robot service over real zenoh sessions on loopback: the typed client, bad input of every
kind (each refused with a code and a message naming the field, with no frame that would move a
drive), wildcard and unknown commands, the state publisher for late joiners, the liveliness
token and the event stream."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import pytest
from zenoh import ext as zext

from daemon.audit import read_audit
from protocol.client import RobotClient
from protocol.codec import decode
from protocol.errors import (
    ErrorCode,
    InterlockError,
    NotRunningError,
    OutOfLimitsError,
    WrongStateError,
)
from protocol.keys import Keys
from protocol.messages import ErrorReply, RobotMode, RobotState
from protocol.zenoh_config import ZenohSettings, open_session
from tests.ports import free_port
from tests.robot_rig import wait_for
from tests.service_rig import ServiceRig, no_motion_since

KEYS = Keys("sim")


def test_client_drives_the_robot(ready: ServiceRig) -> None:
    c = ready.client
    goal = [math.radians(10), math.radians(-5), math.radians(20), 15.0]
    r = c.move_joints(goal)
    assert r.duration_s > 0
    seen: list[float] = []
    st = c.wait_motion(
        r.move_id, on_progress=lambda s: seen.append(s.motion.fraction if s.motion else 1.0)
    )
    assert st.last_motion is not None and st.last_motion["result"] == "done"
    assert any(0.0 < f < 1.0 for f in seen)  # progress was visible while moving
    truth = ready.world.true_joints()
    tol = ready.config.loop.position_tolerance  # "done" means every joint within it (deg/mm)
    for i, g in enumerate(goal):
        assert abs(truth[i] - g) <= (math.radians(tol) if i < 3 else tol) + 1e-6
    assert st.T_R_P is not None
    stopped = c.stop().state
    assert stopped.mode is RobotMode.STOPPED
    with pytest.raises(WrongStateError) as ei:
        c.move_joints(goal)
    assert ei.value.code is ErrorCode.WRONG_STATE
    assert c.clear_fault().state.mode is RobotMode.DISABLED


def test_make_ready_says_each_step_and_clears_a_stop_only_when_told(svc: ServiceRig) -> None:
    """The one "enable and home" every client starts with: from DISABLED and not homed it says
    and does both; a STOPPED robot is refused unless the caller clears it, as a person must."""
    c, said = svc.client, []
    st = c.make_ready(say=said.append)
    assert said == ["the robot is disabled: enabling it", "the robot is not homed: homing it"]
    assert st.mode is RobotMode.ENABLED and all(j.homed for j in st.joints)
    assert all(j.homed for j in svc.service.controller.state().joints)  # type: ignore[union-attr]
    said.clear()
    assert c.make_ready(say=said.append).mode is RobotMode.ENABLED and said == []
    c.stop()
    with pytest.raises(WrongStateError, match="the robot is stopped: clear it first"):
        c.make_ready()
    assert c.state().mode is RobotMode.STOPPED  # nothing was done
    st = c.make_ready(clear=True, say=said.append)
    assert said == ["the robot is stopped: clearing it", "the robot is disabled: enabling it"]
    assert st.mode is RobotMode.ENABLED


def test_typed_errors_carry_the_code(ready: ServiceRig) -> None:
    with pytest.raises(OutOfLimitsError) as ei:
        ready.client.move_joints([0.0, math.radians(45), 0.0, 0.0])
    assert ei.value.code is ErrorCode.OUT_OF_LIMITS
    assert ei.value.details["joint"] == "rx"
    ready.client.set_interlock(True)
    with pytest.raises(InterlockError):
        ready.client.move_joints([0.0, 0.0, 0.0, 5.0])
    with pytest.raises(OutOfLimitsError, match="unreachable"):
        ready.client.move_pose([[1, 0, 0, 50], [0, 1, 0, 0], [0, 0, 1, 10], [0, 0, 0, 1]])


BAD_MOVES: list[tuple[bytes, str]] = [
    (b'{"q": [NaN, 0, 0, 0]}', "q.0"),
    (b'{"q": [0, Infinity, 0, 0]}', "q.1"),
    (b'{"q": [0, 0, 0, 1e999]}', "q.3"),
    (b'{"q": [0, 0, 0]}', "q"),
    (b'{"q": [0, 0, 0, 0, 0]}', "q"),
    (b'{"q": "fast"}', "q"),
    (b'{"q": [true, 0, 0, 0]}', "q.0"),
    (b'{"q": [0, 0, 0, 0], "speed_scale": 0}', "speed_scale"),
    (b'{"q": [0, 0, 0, 0], "turbo": true}', "turbo"),
    (b'{"q": [0, 0, 0, 0], "watchdog_s": -1}', "watchdog_s"),
    (b'{"q": [0, 0, 0, 0]', "<body>"),
    (b"\x00\x01\x02", "<body>"),
    (b"[]", "<body>"),
    (b'{"q": [0, 0.7, 0, 0]}', "q.1"),  # 40 deg: beyond rx's 30 deg limit
    (b'{"q": [0, 0, 0, 1000]}', "q.3"),
]


@pytest.mark.parametrize(("payload", "field"), BAD_MOVES)
def test_bad_move_input_refused_naming_field_nothing_sent(
    ready: ServiceRig, payload: bytes, field: str
) -> None:
    t0 = time.monotonic()
    replies = ready.raw(KEYS.robot_cmd("move_joints", "test"), payload)
    assert len(replies) == 1 and replies[0].err is not None
    err = decode(replies[0].err.payload.to_bytes(), ErrorReply)
    assert err.code in (ErrorCode.INVALID_ARGUMENT, ErrorCode.OUT_OF_LIMITS)
    assert field in err.message or field in json.dumps(err.details)
    no_motion_since(ready, t0)


def test_wildcard_selector_gets_errors_never_motion(ready: ServiceRig) -> None:
    t0 = time.monotonic()
    payload = b'{"q": [0.1, 0.1, 0.1, 10.0]}'
    for selector in (
        "trusbot/v1/sim/robot/cmd/*",
        "trusbot/v1/sim/robot/**",
        "trusbot/v1/*/robot/cmd/move_joints",
        "trusbot/v1/sim/robot/cmd/move_$*",
    ):
        replies = ready.raw(selector, payload)
        assert replies, selector
        assert all(r.err is not None for r in replies), selector
        codes = {decode(r.err.payload.to_bytes(), ErrorReply).code for r in replies if r.err}
        assert codes == {ErrorCode.INVALID_ARGUMENT}
    no_motion_since(ready, t0)


def test_unknown_command_is_not_found(ready: ServiceRig) -> None:
    replies = ready.raw("trusbot/v1/sim/robot/cmd/self_destruct", b"{}")
    assert len(replies) == 1 and replies[0].err is not None
    err = decode(replies[0].err.payload.to_bytes(), ErrorReply)
    assert err.code is ErrorCode.NOT_FOUND and "self_destruct" in err.message


def test_service_answers_after_garbage(ready: ServiceRig) -> None:
    for name in ("enable", "stop", "state", "set_interlock", "move_pose", "home"):
        for payload in (b"\xff" * 64, b'{"client": 5}', b'{"needle_inserted": "on"}'):
            replies = ready.raw(KEYS.robot_cmd(name, "test"), payload)
            assert replies and replies[0].err is not None, (name, payload)
    assert ready.client.state().mode is RobotMode.ENABLED


def test_no_service_is_not_running(tmp_path: Path) -> None:
    settings = ZenohSettings(connect=[f"tcp/127.0.0.1:{free_port()}"])
    with open_session(settings) as s:
        c = RobotClient(s, timeout_s=0.5)
        with pytest.raises(NotRunningError, match="not running"):
            c.state()


def test_state_kept_for_late_joiners_and_liveliness(svc: ServiceRig) -> None:
    settings = ZenohSettings(connect=[f"tcp/127.0.0.1:{svc.port}"])
    with open_session(settings) as late:
        got: list[RobotState] = []
        sub = zext.declare_advanced_subscriber(
            late,
            KEYS.robot_state,
            lambda s: got.append(RobotState.model_validate_json(s.payload.to_bytes())),
            history=zext.HistoryConfig(detect_late_publishers=True, max_samples=1),
        )
        wait_for(lambda: bool(got), timeout_s=3.0, what="state sample")
        assert got[0].system == "sim" and len(got[0].joints) == 4
        sub.undeclare()
        tokens = list(late.liveliness().get(KEYS.alive("robot"), timeout=2.0))
        assert [str(t.ok.key_expr) for t in tokens if t.ok] == [KEYS.alive("robot")]


def test_events_published_for_commands(svc: ServiceRig) -> None:
    events: list[dict[str, object]] = []
    sub = svc.session.declare_subscriber(
        KEYS.robot_event, lambda s: events.append(json.loads(s.payload.to_bytes()))
    )
    time.sleep(0.3)
    svc.client.enable()
    with pytest.raises(WrongStateError):
        svc.client.move_joints([0.0, 0.0, 0.0, 1.0])  # not homed
    wait_for(
        lambda: any(e["kind"] == "rejection" for e in events), timeout_s=2.0, what="rejection event"
    )
    sub.undeclare()
    assert any(e["kind"] == "command" and "enable" in str(e["message"]) for e in events)


@pytest.mark.slow
@pytest.mark.parametrize("how", ["SIGKILL", "SIGSTOP"])
def test_deadman_stops_the_motion_when_the_workstation_dies(ready: ServiceRig, how: str) -> None:
    """The commanding workstation process dies or freezes during a move: the robot
    quick-stops, latches STOPPED, names the client in the audit log, and stays stopped when a
    frozen client resumes (safety 15).

    - SIGKILL (crash): the kernel closes the TCP link at once and the liveliness token goes.
      Bound asserted: 1 s.
    - SIGSTOP (frozen, or a pulled cable: the link stays up but nothing arrives): its beats
      stop; the robot stops at the first loop cycle after ``access.deadman_timeout_ms``
      (200 ms) without one, where the zenoh lease (2 s) used to be the only bound. Bound
      asserted, on the audit's clock: the timeout + one beat period (the last beat came at most
      that long before the freeze) + one loop period + 100 ms of scheduling on a shared
      2-core machine. The workstation's motion watchdog (60 s here) is not what stops it."""
    import os
    import signal
    import subprocess
    import sys

    from protocol.presence import BEAT_PERIOD_S

    root = Path(__file__).resolve().parents[1]
    proc = subprocess.Popen(
        [sys.executable, "-m", "tests.deadman_client", f"tcp/127.0.0.1:{ready.port}"],
        cwd=root, stdout=subprocess.PIPE, text=True,
    )
    cfg = ready.config
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "READY"
        wait_for(lambda: ready.client.state().mode is RobotMode.MOVING, what="moving")
        time.sleep(0.5)
        timeout_s = cfg.access.deadman_timeout_ms / 1000
        bound_s = 1.0 if how == "SIGKILL" else (
            timeout_s + BEAT_PERIOD_S + 1.0 / cfg.loop.rate_hz + 0.1
        )  # fmt: skip
        t_kill = time.monotonic()
        os.kill(proc.pid, getattr(signal, how))
        wait_for(lambda: ready.client.state().mode is RobotMode.STOPPED,
                 timeout_s=bound_s + 2.0, what="dead-man stop")
        def audited(kind: str, text: str) -> list[dict[str, Any]]:
            return [r for r in read_audit(cfg.audit.path)
                    if r["kind"] == kind and text in r["message"]]

        # the audit log is written behind the service: wait for the record, time it by its clock
        wait_for(lambda: bool(audited("state", "dead-man (ws-deadman")), timeout_s=5.0,
                 what="the dead-man stop in the audit log")
        latency = audited("state", "dead-man (ws-deadman")[-1]["mono_time"] - t_kill
        if how == "SIGSTOP":
            assert audited("rejection", "ws-deadman silent for"), "the silent client unnamed"
            os.kill(proc.pid, signal.SIGCONT)  # it comes back, beating and polling again
            time.sleep(0.5)
            assert ready.client.state().mode is RobotMode.STOPPED  # nothing resumes by itself
    finally:
        proc.kill()
        proc.wait()
    assert latency < bound_s, f"{how}: stopped after {latency:.3f} s (bound {bound_s:.3f} s)"
    if how == "SIGSTOP":  # not before the timeout since the last beat (<= the freeze)
        assert latency > timeout_s - BEAT_PERIOD_S, f"stopped after {latency:.3f} s"
    st = ready.client.state()
    assert st.last_motion is not None and st.last_motion["result"] == "stopped"
    for name in ("ry", "rx", "rz", "d"):
        wait_for(lambda n=name: ready.world.truth(n).state.name != "OPERATION_ENABLED",
                 timeout_s=2.0, what=f"{name} stopped")


def test_other_clients_leaving_do_not_stop_the_motion(ready: ServiceRig) -> None:
    settings = ZenohSettings(connect=[f"tcp/127.0.0.1:{ready.port}"])
    with open_session(settings) as other:
        viewer = RobotClient(other, client_id="viewer")
        token = viewer.declare_presence()
        r = ready.client.move_joints([0.1, 0.0, 0.0, 20.0])
        time.sleep(0.2)
        token.undeclare()
    st = ready.client.wait_motion(r.move_id)
    assert st.last_motion is not None and st.last_motion["result"] == "done"
