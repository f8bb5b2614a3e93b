"""Scans, needle-guide calibration and targeting as guidance jobs on the simulated world.

The probe calibration is the simulator's true one, stored as the active calibration, so these
tests measure the scan/needle/target chain alone (tests/test_calibrate_probe_job.py covers the
probe calibration itself)."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from drivers.volume_io import read_volume
from protocol.client import RobotClient, call
from protocol.errors import (
    InterlockError,
    InvalidArgumentError,
    NotFoundError,
    NotPermittedError,
    OutOfLimitsError,
    WrongStateError,
)
from protocol.keys import Keys
from protocol.messages import (
    CalibrateNeedleRequest,
    EmptyRequest,
    JobReply,
    JobRequest,
    JobsReply,
    JobState,
    JobStatus,
    RobotMode,
    ScanRequest,
    SimSceneRequest,
    TargetRequest,
    VolumeReply,
    VolumeRequest,
)
from protocol.results import NeedleCalibrationResult, ScanResult, TargetResult
from tests.robot_rig import wait_for
from tests.stack_rig import StackRig

pytestmark = pytest.mark.slow  # end to end on the whole simulated stack: `pytest -m slow`

K = Keys("sim")
ME = "ws1"  # the rig's robot client: the commander


def _true_probe_calibration(rig: StackRig) -> str:
    return rig.store_truth_probe()


@pytest.fixture
def rig(channel: str, tmp_path: Path) -> Iterator[StackRig]:
    with StackRig(channel, tmp_path) as r:
        r.enable_home()
        yield r


def _start(rig: StackRig, name: str, req: Any) -> str:
    r = call(rig.session, K.guidance_cmd(name, req.client if req.client != "anonymous" else ME),
             req, JobReply, 5.0)
    return r.job.progress.job_id


def _wait(rig: StackRig, job_id: str, timeout_s: float = 120.0) -> JobStatus:
    deadline = time.monotonic() + timeout_s
    while True:
        st = call(rig.session, K.guidance_cmd("jobs", ME), JobRequest(job_id=job_id), JobsReply,
                  5.0).jobs[0]
        if st.progress.state is not JobState.RUNNING:
            return st
        assert time.monotonic() < deadline
        time.sleep(0.3)


def _scene(rig: StackRig, scene: str) -> None:
    call(rig.session, K.guidance_cmd("sim_scene", ME), SimSceneRequest(scene=scene), JobsReply, 5.0)  # type: ignore[arg-type]


def test_scan_needs_a_probe_calibration(rig: StackRig) -> None:
    with pytest.raises(NotFoundError, match="calibrate probe"):
        call(rig.session, K.guidance_cmd("scan", ME), ScanRequest(), JobReply, 5.0)


def test_only_the_robots_commander_starts_a_job(rig: StackRig) -> None:
    """ws1 commands the robot (it enabled and homed it): ws2's scan is refused, nothing runs and
    nothing moves; after an explicit takeover ws2's scan starts."""
    _true_probe_calibration(rig)
    before = rig.robot.state()
    with pytest.raises(NotPermittedError, match="commanded by 'ws1'"):
        _start(rig, "scan", ScanRequest(client="ws2", start=-2, stop=2, step=1, spacing_mm=1.0))
    assert call(rig.session, K.guidance_cmd("jobs", ME), JobRequest(), JobsReply, 5.0).jobs == []
    after = rig.robot.state()
    assert after.mode is RobotMode.ENABLED and after.last_motion == before.last_motion
    RobotClient(rig.session, client_id="ws2").take_control("test: ws2 runs the scan")
    job_id = _start(rig, "scan", ScanRequest(client="ws2", start=-2, stop=2, step=1,
                                             spacing_mm=1.0))
    assert _wait(rig, job_id).progress.state is JobState.DONE


def test_a_job_started_while_no_one_commands_makes_its_starter_the_commander(
    rig: StackRig,
) -> None:
    """The job's moves go through the guidance delegate *for* its starter: once it moves, no
    one else can slip a move in between the job's moves without a takeover."""
    _true_probe_calibration(rig)
    ws1 = RobotClient(rig.session, client_id=ME)
    ws1.declare_presence().undeclare()  # ws1 goes: no one commands
    wait_for(lambda: rig.robot.state().commander is None, timeout_s=3.0, what="no commander")
    job_id = _start(rig, "scan", ScanRequest(client="ws2", start=-20, stop=20, step=1,
                                             spacing_mm=1.0))
    wait_for(lambda: rig.robot.state().commander == "ws2", timeout_s=20.0,
             what="the job's starter in charge")
    with pytest.raises(NotPermittedError, match="commanded by 'ws2'"):
        RobotClient(rig.session, client_id="ws3").move_joints([0.0, 0.0, 0.0, 5.0])
    assert _wait(rig, job_id).progress.state is JobState.DONE


def test_scan_beyond_joint_limits_is_refused_naming_the_field(rig: StackRig) -> None:
    """Refused at the door (safety 16), naming the field and the limit: no job id, no job,
    nothing moved and the robot still ENABLED (it used to start a job that failed and
    latched STOPPED)."""
    _true_probe_calibration(rig)
    before = rig.robot.state()
    with pytest.raises(OutOfLimitsError, match="rz") as ei:
        _start(rig, "scan", ScanRequest(start=-100, stop=0, step=5))
    assert ei.value.details.get("field") == "start"
    assert ei.value.details.get("lower") == pytest.approx(math.radians(-95))
    assert call(rig.session, K.guidance_cmd("jobs", ME), JobRequest(), JobsReply, 5.0).jobs == []
    after = rig.robot.state()
    assert after.mode is RobotMode.ENABLED and after.last_motion == before.last_motion


@pytest.mark.slow
def test_rotary_scan_places_inclusions_where_they_are(rig: StackRig) -> None:
    cal_id = _true_probe_calibration(rig)
    _scene(rig, "gelatin")
    job = _start(rig, "scan", ScanRequest(start=-50, stop=50, step=2.5, spacing_mm=1.0,
                                          name="gel"))
    st = _wait(rig, job)
    assert st.progress.state is JobState.DONE, st.error
    assert isinstance(st.result, ScanResult) and st.result.probe_calibration_id == cal_id
    vol = read_volume(st.result.path)
    assert vol.metadata.get("calibration_id") == cal_id
    # each inclusion centre (truth, in R) must sit inside a region that differs from the
    # gelatin's background: sample the volume there (nearest voxel), 1 voxel tolerance.
    from calib.validation import match_points, segment_blobs

    blobs = segment_blobs(vol, 6)
    truth = rig.probe_world.true_inclusions_R()
    in_view = [t for t in truth if np.all((vol.R_to_voxel(t) >= 0) &
                                          (vol.R_to_voxel(t) < np.array(vol.data.shape) - 1))]
    found = [b.centre_R_mm for b in blobs]
    _idx, dist = match_points(found, in_view) if len(found) <= len(in_view) else \
        match_points(in_view, found)
    errors = [float(d) for d in dist]
    # segment_blobs finds the conspicuous inclusions (the faint hypoechoic ones of the
    # simulated gelatin sit near its noise floor); every one it finds must be in place
    assert len(errors) >= 2
    # 2 mm: a 1 mm grid with 2.5° steps (up to ~1.5 mm between slices at 35 mm radius)
    assert max(errors) < 2.0, errors


@pytest.mark.slow
def test_needle_calibration_then_targeting_reaches_the_target(rig: StackRig) -> None:
    _true_probe_calibration(rig)
    _scene(rig, "stylet")
    st = _wait(rig, _start(rig, "calibrate_needle", CalibrateNeedleRequest(step_deg=1.0)))
    assert st.progress.state is JobState.DONE, st.error
    assert isinstance(st.result, NeedleCalibrationResult)
    cal = st.result.calibration
    w = rig.probe_world
    angle = math.degrees(math.acos(min(1.0, float(np.dot(cal["g_P"], w.true_guide_g_P)))))
    # calib/needle on simulated stylet scans: ~0.03-0.8° and ~0.3-0.5 mm (end estimate)
    assert angle < 1.5
    assert np.linalg.norm(np.asarray(cal["q_P_mm"]) - w.true_guide_q_P) < 1.0
    # aim the needle tip at a point in front of the probe and check it with the TRUE guide
    target = (w.kinematics.fk(np.zeros(4)) @ np.array([32.0, 4.0, 40.0, 1.0]))[:3]
    st = _wait(rig, _start(rig, "target", TargetRequest(target_R_mm=target.tolist(),
                                                        mode="tip")))
    assert st.progress.state is JobState.DONE, st.error
    assert isinstance(st.result, TargetResult) and st.result.moved is True
    q_true = np.asarray(rig.world.true_joints())
    tip_R = w.kinematics.fk(q_true) @ np.append(w.true_guide_q_P, 1.0)
    # calibration error (≤1.5° over ~25 mm lever, ≤1 mm) + the robot's position tolerance
    assert np.linalg.norm(tip_R[:3] - target) < 2.0
    assert st.result.insertion_depth_mm == pytest.approx(200.0, abs=1e-6)
    # while the needle is in, the robot refuses to move the guide
    rig.robot.set_interlock(True)
    st = _wait(rig, _start(rig, "target", TargetRequest(
        target_R_mm=(target + np.array([0.0, 0.0, 1.0])).tolist(), mode="tip")))
    assert st.progress.state is JobState.FAILED and st.error is not None
    assert st.error.code.value == "interlock", st.error
    assert rig.robot.state().mode is RobotMode.STOPPED  # any job error stops the robot
    rig.robot.clear_fault()
    rig.robot.enable()
    with pytest.raises(InterlockError):
        rig.robot.move_joints([0.0, 0.0, 0.1, 0.0])


def test_unreachable_target_refused(rig: StackRig) -> None:
    rig.store_truth_needle(_true_probe_calibration(rig))
    before = rig.robot.state()
    with pytest.raises(OutOfLimitsError, match=r"unreachable|limit"):  # at the door (safety 16)
        _start(rig, "target", TargetRequest(target_R_mm=[0.0, 0.0, 5000.0]))
    assert call(rig.session, K.guidance_cmd("jobs", ME), JobRequest(), JobsReply, 5.0).jobs == []
    after = rig.robot.state()
    assert after.mode is RobotMode.ENABLED and after.last_motion == before.last_motion


def test_cancelled_scan_keeps_what_was_acquired(rig: StackRig) -> None:
    _true_probe_calibration(rig)
    job = _start(rig, "scan", ScanRequest(start=-30, stop=30, step=1, spacing_mm=1.0,
                                          name="partial"))
    wait_for(lambda: call(rig.session, K.guidance_cmd("jobs", ME), JobRequest(job_id=job),
                          JobsReply, 5.0).jobs[0].progress.message.startswith("frame 6"),
             timeout_s=30.0, what="a few frames")
    # a job is its starter's: another client (not the robot's commander) cannot cancel it;
    # it may stop the robot (anyone may), which is not tried here
    with pytest.raises(NotPermittedError, match=r"'ws1' started it and 'ws1' commands"):
        call(rig.session, K.guidance_cmd("cancel", "ws2"), JobRequest(job_id=job), JobReply,
             5.0)
    st = call(rig.session, K.guidance_cmd("jobs", ME), JobRequest(job_id=job), JobsReply,
              5.0).jobs[0]
    assert st.progress.state is JobState.RUNNING
    assert rig.robot.state().mode is not RobotMode.STOPPED  # the refusal stopped nothing
    call(rig.session, K.guidance_cmd("cancel", ME), JobRequest(job_id=job), JobReply, 5.0)
    st = _wait(rig, job, 20.0)
    assert st.progress.state is JobState.CANCELLED
    assert st.progress.message == f"cancelled by {ME}"
    assert rig.robot.state().mode is RobotMode.STOPPED
    path = Path(rig.config.guidance.storage_dir) / "scans" / "partial.nrrd"
    assert path.exists()
    vol = read_volume(path)
    assert vol.data.size > 0


def test_sim_scene_refused_without_simulator_and_bad_names(rig: StackRig) -> None:
    with pytest.raises(WrongStateError.__mro__[1]):  # any TrusbotError
        call(rig.session, K.guidance_cmd("sim_scene", ME), SimSceneRequest.model_construct(
            client="x", scene="moon"), JobsReply, 5.0)


def test_target_voxel_outside_volume_refused(rig: StackRig) -> None:
    with pytest.raises(NotFoundError):
        call(rig.session, K.guidance_cmd("target", ME),
             TargetRequest(volume="nope", voxel=[1, 2, 3]), JobReply, 5.0)
    with pytest.raises(OutOfLimitsError.__mro__[1]):
        call(rig.session, K.guidance_cmd("target", ME), EmptyRequest(), JobReply, 5.0)


def test_job_deadman_cancels_when_the_starter_dies(rig: StackRig) -> None:
    """The workstation that started a scan is SIGKILLed: the job is cancelled and the robot
    stopped (bound asserted 2 s: the link closes at once; the poll below is 0.3 s)."""
    import os
    import signal
    import subprocess
    import sys

    _true_probe_calibration(rig)
    endpoints = rig.config.zenoh.listen + rig.config.guidance.zenoh.listen
    proc = subprocess.Popen([sys.executable, "-m", "tests.deadman_job_client", *endpoints],
                            cwd=Path(__file__).resolve().parents[1], stdout=subprocess.PIPE,
                            text=True)
    try:
        assert proc.stdout is not None
        word, job_id = proc.stdout.readline().split()
        assert word == "READY"
        wait_for(lambda: call(rig.session, K.guidance_cmd("jobs", ME), JobRequest(job_id=job_id),
                              JobsReply, 5.0).jobs[0].progress.stage == "acquire",
                 timeout_s=20.0, what="scan acquiring")
        t_kill = time.monotonic()
        os.kill(proc.pid, signal.SIGKILL)
        st = _wait(rig, job_id, 10.0)
        latency = time.monotonic() - t_kill
    finally:
        proc.kill()
        proc.wait()
    assert st.progress.state is JobState.CANCELLED
    assert rig.robot.state().mode is RobotMode.STOPPED
    assert latency < 2.0


def test_volume_command_serves_a_stored_scan(rig: StackRig) -> None:
    """A workstation on another computer gets a scan's voxels and grid over zenoh, exactly
    as stored (the NRRD's T_LPS_R undone: in R)."""
    from calib.reconstruct import Volume
    from drivers.volume_io import volume_from_reply, write_volume

    rng = np.random.default_rng(7)
    data = rng.integers(0, 255, size=(40, 31, 23), dtype=np.uint8)
    c, s_ = math.cos(0.3), math.sin(0.3)
    dirs = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
    truth = Volume(data, np.array([0.5, 0.6, 0.7]), np.array([-10.0, 4.0, 30.0]), dirs,
                   metadata={"calibration_id": "cal-7"})
    T = np.eye(4)
    T[:3, 3] = [1.0, 2.0, 3.0]
    write_volume(Path(rig.config.guidance.storage_dir) / "scans" / "remote.nrrd", truth, T)
    reply = call(rig.session, K.guidance_cmd("volume", ME), VolumeRequest(name="remote"),
                 VolumeReply, 10.0)
    got = volume_from_reply(reply)
    assert reply.name == "remote" and got.data.dtype == np.uint8
    assert np.array_equal(got.data, data)
    assert np.allclose(got.spacing_mm, truth.spacing_mm) and np.allclose(got.origin_mm,
                                                                           truth.origin_mm)
    assert np.allclose(got.directions, dirs)
    assert got.metadata["calibration_id"] == "cal-7" and got.metadata["frame"] == "R"
    # and from the command line, as NRRD on the workstation's disk (never overwritten)
    from typer.testing import CliRunner

    from client.cli import app

    out = Path(rig.config.guidance.storage_dir).parent / "fetched.nrrd"
    connect = [a for e in rig.config.guidance.zenoh.listen for a in ("--connect", e)]
    res = CliRunner().invoke(app, ["fetch-scan", "remote", "--out", str(out), *connect])
    assert res.exit_code == 0, res.output
    back = read_volume(out)
    assert np.array_equal(back.data, data) and np.allclose(back.origin_mm, truth.origin_mm)
    assert np.allclose(back.directions, dirs) and back.metadata["calibration_id"] == "cal-7"
    res = CliRunner().invoke(app, ["fetch-scan", "remote", "--out", str(out), *connect])
    assert res.exit_code == 1 and "never overwritten" in res.output
    with pytest.raises(NotFoundError, match="no scan 'absent'"):
        call(rig.session, K.guidance_cmd("volume", ME), VolumeRequest(name="absent"),
             VolumeReply, 5.0)
    with pytest.raises(InvalidArgumentError, match="name"):
        call(rig.session, K.guidance_cmd("volume", ME),
             VolumeRequest.model_construct(client=ME, name="../../etc/passwd"), VolumeReply, 5.0)
