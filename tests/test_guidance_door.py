"""Safety 16 on the guidance service: a job request is checked in full — its fields, the
robot's state, the scanner's settings and the plan it implies — before a job id is returned.
A refusal starts no job, moves nothing and never latches STOPPED (the issue-13 probing found
scans from -1e308 to 1e308 accepted, failing inside the job with an OverflowError and
latching STOPPED although nothing had moved). Requests name their output, never a path."""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterator

import pytest

from protocol.client import call
from protocol.codec import decode
from protocol.errors import ErrorCode
from protocol.keys import Keys
from protocol.messages import ErrorReply, JobRequest, JobsReply, RobotMode, RobotState
from tests.stack_rig import StackRig

pytestmark = pytest.mark.slow  # end to end on the whole simulated stack: `pytest -m slow`

K = Keys("sim")
ME = "ws1"


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[StackRig]:
    """One stack for the module (each test leaves the robot ENABLED and homed, as found)."""
    with StackRig(f"door{os.getpid()}", tmp_path_factory.mktemp("guidance-door")) as r:
        r.enable_home()
        r.store_true_probe_calibration()
        yield r


def _refused(rig: StackRig, name: str, body: dict[str, object]) -> ErrorReply:
    """Send ``body`` raw; assert one error reply, no job, and the robot as it was."""
    before = rig.robot.state()
    replies = list(rig.session.get(K.guidance_cmd(name, ME), payload=json.dumps(body).encode(),
                                   timeout=10.0))
    assert len(replies) == 1 and replies[0].err is not None, (name, body)
    err = decode(replies[0].err.payload.to_bytes(), ErrorReply)
    jobs = call(rig.session, K.guidance_cmd("jobs", ME), JobRequest(), JobsReply, 5.0).jobs
    assert jobs == [], [j.progress for j in jobs]
    after = rig.robot.state()
    _same_robot(before, after)
    return err


def _same_robot(before: RobotState, after: RobotState) -> None:
    assert after.mode is before.mode and after.mode is not RobotMode.STOPPED
    assert after.last_motion == before.last_motion and after.motion is None


@pytest.mark.parametrize(("body", "field", "code"), [
    ({"kind": "linear", "start": -1e308, "stop": 1e308}, "start", "invalid_argument"),
    ({"kind": "rotary", "start": -1e308, "stop": 1e308}, "start", "invalid_argument"),
    ({"kind": "rotary", "start": -60, "stop": 60, "step": 1e-3}, "step", "out_of_limits"),
    ({"kind": "rotary", "start": -100, "stop": 0, "step": 5}, "start", "out_of_limits"),
    ({"kind": "linear", "start": 0, "stop": 120, "step": 5}, "stop", "out_of_limits"),
    ({"kind": "linear", "start": -50, "stop": 100, "step": 30, "spacing_mm": 0.1},
     "spacing_mm", "out_of_limits"),  # 6.8e8 voxels
    ({"kind": "rotary", "step": 5e-324}, "step", "invalid_argument"),
    ({"kind": "rotary", "start": -60, "stop": 60, "step": 10, "speed_scale": 0.001},
     "speed_scale", "out_of_limits"),  # its moves would outlast loop.max_move_s
    ({"name": "../escape"}, "name", "invalid_argument"),
])
def test_16_scans_refused_at_the_door(rig: StackRig, body: dict[str, object], field: str,
                                      code: str) -> None:
    err = _refused(rig, "scan", body)
    assert err.code.value == code, err
    assert err.details.get("field") == field, err
    assert "internal" not in err.message.lower()


def test_16_a_job_needs_the_robot_ready_and_says_so_before_starting(rig: StackRig) -> None:
    rig.robot.disable()
    try:
        err = _refused(rig, "scan", {"start": -2, "stop": 2})
        assert err.code is ErrorCode.WRONG_STATE and "enabled and homed" in err.message
        assert rig.robot.state().mode is RobotMode.DISABLED
    finally:
        rig.robot.enable()


def test_16_a_stylet_sweep_beyond_rz_from_here_is_refused(rig: StackRig) -> None:
    r = rig.robot.move_joints([0.0, 0.0, math.radians(60), 0.0])
    rig.robot.wait_motion(r.move_id)
    try:
        err = _refused(rig, "calibrate_needle", {"sweep_deg": 50})  # 60 + 50 > 95
        assert err.code is ErrorCode.OUT_OF_LIMITS and err.details["field"] == "sweep_deg"
        assert "rz" in err.message
    finally:
        back = rig.robot.move_joints([0.0, 0.0, 0.0, 0.0])
        rig.robot.wait_motion(back.move_id or 0)


@pytest.mark.parametrize(("body", "field"), [
    ({"depth_mm": 50}, "depth_mm"),  # no such setting on this scanner
    ({"depth_mm": 60, "second_depth_mm": 60}, "second_depth_mm"),
    ({"second_depth_mm": 5e-324}, "second_depth_mm"),
    ({"max_incidence_deg": 5e-324}, "max_incidence_deg"),
    ({"n_poses": 2**70}, "n_poses"),
    ({"speed_scale": 0.001}, "speed_scale"),  # 40° across the workspace: 1300 s a move
])
def test_16_probe_calibrations_refused_at_the_door(rig: StackRig, body: dict[str, object],
                                                   field: str) -> None:
    err = _refused(rig, "calibrate_probe", body)
    assert err.code in (ErrorCode.INVALID_ARGUMENT, ErrorCode.OUT_OF_LIMITS), err
    assert err.details.get("field") == field, err


def test_16_targets_refused_at_the_door(rig: StackRig) -> None:
    rig.guidance.store.save("needle", {"g_P": [0.0, 0.0, 1.0], "q_P_mm": [35.0, 0.0, 45.0],
                                       "needle_length_mm": 200.0}, {"source": "test"})
    err = _refused(rig, "target", {"target_R_mm": [0.0, 0.0, 5000.0]})
    assert err.code is ErrorCode.OUT_OF_LIMITS
    err = _refused(rig, "target", {"target_R_mm": [1e308, 0.0, 0.0]})
    assert err.code is ErrorCode.INVALID_ARGUMENT and err.details["field"] == "target_R_mm.0"
    err = _refused(rig, "target", {"volume": "x", "voxel": [-1e308, 0, 0]})
    assert err.details["field"] == "voxel.0"


def test_validate_names_its_report_never_a_path(rig: StackRig) -> None:
    err = _refused(rig, "validate", {"report_dir": "/tmp/anywhere"})
    assert err.code is ErrorCode.INVALID_ARGUMENT and err.details["field"] == "report_dir"
    for bad in ("../../etc", ".hidden", "a/b", ""):
        err = _refused(rig, "validate", {"report": bad})
        assert err.details["field"] == "report", (bad, err)


def test_unknown_guidance_command_names_the_command(rig: StackRig) -> None:
    replies = list(rig.session.get(f"{K.root}/guidance/cmd/fly/{ME}", payload=b"{}",
                                   timeout=5.0))
    assert len(replies) == 1 and replies[0].err is not None
    err = decode(replies[0].err.payload.to_bytes(), ErrorReply)
    assert err.code is ErrorCode.NOT_FOUND and "unknown command 'fly'" in err.message


def test_jobs_reply_names_the_instance(rig: StackRig) -> None:
    r = call(rig.session, K.guidance_cmd("jobs", ME), JobRequest(), JobsReply, 5.0)
    assert r.instance == rig.guidance.instance and len(r.instance) >= 16
