"""``calibrate_handeye`` end to end on the simulated fixed-probe system (Vitrani & Morel):
six simulated drives under the robot service's 6-DoF arm model, the guidance job moving the
instrument rod through the FIXED probe's image plane, blobs, solve, validation, store; the
paper's experiments (IV-B, IV-C) against the simulator's truth; cancel.

Truth: simulators/fixed_probe_world.py puts the probe 3-4 mm and 2-2.5° away from the
config's nominal pose and its scales 3 % away from the nominal ones (TRUE_DISPLAY_ROWS), so the
nominal p_init is wrong in all 8 parameters and the job must find them.
"""

from __future__ import annotations

import json
import math
import os
import re
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from calib.handeye import HandEyeParams, predict, validate
from daemon.handeye_files import HandEyeCalibration, HandEyeObservations, solve_observations
from protocol.client import call
from protocol.errors import WrongStateError
from protocol.keys import Keys
from protocol.messages import (
    CalibrateHandEyeRequest,
    CalibrateNeedleRequest,
    CalibrateProbeRequest,
    CalibrationReply,
    CalibrationRequest,
    JobReply,
    JobRequest,
    JobsReply,
    JobState,
    JobStatus,
    Request,
    RobotMode,
    ScanRequest,
    TargetRequest,
    ValidateRequest,
)
from protocol.results import HandEyeCalibrationResult
from tests.arm6_rig import Arm6Rig
from tests.robot_rig import wait_for

pytestmark = [pytest.mark.slow, pytest.mark.timeout(400)]  # a job takes 30-60 s here

K = Keys("sim")
ME = "ws1"  # the rig's robot client: the robot's commander, who may start jobs
DEPTH = 80.0


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Arm6Rig]:
    with Arm6Rig(f"he{os.getpid()}", tmp_path_factory.mktemp("handeye")) as r:
        r.enable_home()
        yield r


def _job(rig: Arm6Rig, job_id: str) -> JobStatus:
    return call(
        rig.session, K.guidance_cmd("jobs", ME), JobRequest(job_id=job_id), JobsReply, 5.0
    ).jobs[0]


def _wait_job(rig: Arm6Rig, job_id: str, timeout_s: float = 240.0) -> JobStatus:
    deadline = time.monotonic() + timeout_s
    while True:
        st = _job(rig, job_id)
        if st.progress.state is not JobState.RUNNING:
            return st
        assert time.monotonic() < deadline, f"job {job_id} still {st.progress.stage}"
        time.sleep(0.3)


def _run(rig: Arm6Rig, **req: Any) -> dict[str, Any]:
    t0 = time.monotonic()
    r = call(rig.session, K.guidance_cmd("calibrate_handeye", ME),
             CalibrateHandEyeRequest(client=ME, **req), JobReply, 5.0)
    st = _wait_job(rig, r.job.progress.job_id)
    assert st.progress.state is JobState.DONE, st.error
    assert isinstance(st.result, HandEyeCalibrationResult), st.result
    return {**st.result.model_dump(), "wall_s": time.monotonic() - t0}


@pytest.fixture(scope="module")
def base(rig: Arm6Rig) -> dict[str, Any]:
    """The paper's first experiment (IV-B): 20 fit + 5 validation poses, gain 0 dB."""
    return _run(rig, depth_mm=DEPTH, gain_db=0.0)


def _params(res: dict[str, Any]) -> HandEyeParams:
    return HandEyeCalibration.model_validate(res["calibration"]).params()


def _obs(res: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    doc = HandEyeObservations.model_validate(res["provenance"]["observations"])
    return (np.array([m.T_0_6 for m in doc.measurements]),
            np.array([m.centroid_px for m in doc.measurements]))


def test_online_job_recovers_the_8_parameters(rig: Arm6Rig, base: dict[str, Any]) -> None:
    """Each parameter within 4σ of the job's own covariance plus a model-error allowance (the
    blob centroid of an oblique rod in a thick beam is not exactly M: a bias of up to ~1 px,
    not noise — 0.5 mm, 0.05°, 0.2 % of scale; tests/test_calib_handeye_sim.py), and within
    absolute bounds: 0.5°, 0.5 %, and for the position 3 mm or 4σ of the job's own covariance,
    whichever is larger.  (The paper's < 2 mm are image residuals, checked by the validation
    poses; the position of O is less well conditioned: with the blob noise of the simulator
    fitted to real probes, 0.6-0.7 px, its σ is 1.1-1.4 mm with 20 poses (bench/handeye.py),
    so 3 mm alone is 2.5σ and fails one run in ten.)"""
    cal = HandEyeCalibration.model_validate(base["calibration"])
    truth = rig.probe_world.truth_params(DEPTH)
    est = cal.params()
    e = est.vector() - truth.vector()
    std = np.array([cal.parameters[n].std for n in
                    ("x_O0", "y_O0", "z_O0", "rx", "ry", "rz", "kx", "ky")], dtype=np.float64)
    allow = np.array([0.5] * 3 + [math.radians(0.05)] * 3 + list(0.002 * truth.vector()[6:]))
    assert np.all(np.abs(e) <= 4.0 * std + allow), (e, std)
    assert np.max(np.abs(e[:3])) < max(3.0, 4.0 * float(np.max(std[:3]))), (e, std)
    assert math.degrees(float(np.max(np.abs(e[3:6])))) < 0.5
    assert np.max(np.abs(e[6:] / truth.vector()[6:])) < 0.005
    # the nominal p_init was wrong in every parameter: the job did find them
    p0 = HandEyeObservations.model_validate(base["provenance"]["observations"]).initial_guess
    assert p0 is not None
    e0 = p0.params().vector() - truth.vector()
    assert np.linalg.norm(e0[:3]) > 5.0 and math.degrees(float(np.max(np.abs(e0[3:6])))) > 1.0
    assert np.min(np.abs(e0[6:] / truth.vector()[6:])) > 0.02
    # the paper's numbers: fit mean ≈ 0.6 mm, max 1.88 mm; validation max 1.50 mm
    assert cal.converged and cal.fit.n == 20
    assert cal.validation is not None and cal.validation.n == 5
    assert cal.residual_rms_px < 1.0 and cal.validation.rms_px < 1.0
    assert cal.fit.max_norm_mm < 1.9 and cal.validation.max_norm_mm < 1.9
    assert base["provenance"]["missed_poses"] == []


def test_job_result_is_stored_active_and_reproduced_offline(
        rig: Arm6Rig, base: dict[str, Any]) -> None:
    reply = call(rig.session, K.guidance_cmd("calibration", ME),
                 CalibrationRequest(kind="handeye"), CalibrationReply, 5.0)
    assert reply.active["handeye"] == base["calibration_id"]
    doc = rig.guidance.store.load("handeye", base["calibration_id"])
    assert doc["result"]["parameters"] == base["calibration"]["parameters"]
    offline = solve_observations(
        HandEyeObservations.model_validate(doc["provenance"]["observations"]))
    a = _params({"calibration": offline}).vector()
    b = _params(base).vector()
    assert np.allclose(a, b, rtol=0.0, atol=1e-9)
    # the stored file is a CAL.json for `trusbot handeye predict`
    from typer.testing import CliRunner

    from client.cli import app

    stored = (rig.config.guidance.storage_dir / "calibrations" / "handeye"
              / f"{base['calibration_id']}.json")
    T, s = _obs(base)
    pose = stored.parent.parent.parent / "pose.json"
    pose.write_text(json.dumps({"T_0_6": T[0].tolist()}))
    res = CliRunner().invoke(app, ["handeye", "predict", str(stored), "--pose", str(pose),
                                   "--json"])
    assert res.exit_code == 0, res.output
    uv = json.loads(res.output)
    assert np.allclose([uv["u_px"], uv["v_px"]], predict(_params(base), T[0]), atol=1e-9)
    assert math.dist((uv["u_px"], uv["v_px"]), s[0]) < 2.0  # the measured blob is there
    # the robot went back where it started and is still enabled
    st = rig.robot.state()
    assert st.mode is RobotMode.ENABLED
    home = np.radians([0.0, -90.0, 90.0, -90.0, -90.0, 0.0])
    assert np.allclose([j.position for j in st.joints], home, atol=1e-3)


def test_state_pose_is_the_end_effector_of_the_measured_joints(rig: Arm6Rig) -> None:
    """The robot service runs the arm6 model: its state's pose is T_0_6 = FK(q)."""
    from config.kinematics import arm6_from_config

    st = rig.robot.state()
    assert len(st.joints) == 6 and st.T_R_P is not None
    arm = arm6_from_config(rig.config)
    assert np.allclose(st.T_R_P, arm.fk([j.position for j in st.joints]), atol=1e-9)


def test_move_pose_uses_the_arm_inverse_kinematics(rig: Arm6Rig) -> None:
    """move_pose on an arm6 system: the 6-DoF IK from the current setpoint, then back."""
    from config.kinematics import arm6_from_config

    arm = arm6_from_config(rig.config)
    q0 = np.array([j.position for j in rig.robot.state().joints])
    target = arm.fk(q0 + np.radians([3.0, -2.0, 4.0, 5.0, -3.0, 10.0]))
    r = rig.robot.move_pose(target.tolist())
    st = rig.robot.wait_motion(r.move_id, timeout_s=30.0)
    assert (st.last_motion or {}).get("result") == "done"
    assert st.T_R_P is not None
    assert np.allclose(np.asarray(st.T_R_P)[:3, 3], target[:3, 3], atol=1.5)  # 0.05° per joint
    r = rig.robot.move_joints([float(x) for x in q0])
    rig.robot.wait_motion(r.move_id, timeout_s=30.0)


def test_gain_20db_changes_blob_size_not_centroid(rig: Arm6Rig, base: dict[str, Any]) -> None:
    """Paper IV-C-1: the same poses at +20 dB: the blob is larger (the paper's fig. 8), its
    centre is where the 0 dB calibration predicts it (within 1 px RMS, the bound above), and
    the same poses' centroids move by less than 1 px RMS beyond the small differences of the
    reached poses."""
    g20 = _run(rig, depth_mm=DEPTH, gain_db=20.0)
    T0, s0 = _obs(base)
    T20, s20 = _obs(g20)
    err = validate(_params(base), T20, s20)
    assert err.rms_px < 1.0
    a0 = np.array(base["provenance"]["blob_area_px"], dtype=np.float64)
    a20 = np.array(g20["provenance"]["blob_area_px"], dtype=np.float64)
    assert float(a20.mean()) > 1.2 * float(a0.mean())
    # the same planned poses, reached within the position tolerance (0.05° per joint, up to
    # ~1 mm at the tip): the centroid shift beyond what the pose difference explains
    assert T0.shape == T20.shape
    assert np.max(np.abs(T0[:, :3, 3] - T20[:, :3, 3])) < 2.0
    p = _params(base)
    shift = (s20 - s0) - (predict(p, T20) - predict(p, T0))
    assert float(np.sqrt(np.mean(shift**2))) < 1.0


def test_depth_halved_scales_kx_ky_by_the_ratio(rig: Arm6Rig, base: dict[str, Any]) -> None:
    """Paper IV-C-2: depth 80 → 40 mm (the paper: 21.5 → 10.8 cm) with fewer poses (the paper
    had 9; here 12 + 3) multiplies k_x, k_y by 2 (the paper found 2.03 and 1.97): each fit's
    scale error is ≤ 0.5 % (above), so the ratio is within 1 %; the base pose is the same."""
    d40 = _run(rig, depth_mm=DEPTH / 2, gain_db=0.0, n_fit=12, n_validation=3)
    k80, k40 = _params(base).vector(), _params(d40).vector()
    ratio = k40[6:] / k80[6:]
    assert ratio == pytest.approx((2.0, 2.0), rel=0.01)
    truth = rig.probe_world.truth_params(DEPTH / 2)
    cal40 = HandEyeCalibration.model_validate(d40["calibration"])
    std40 = max(cal40.parameters[n].std for n in ("x_O0", "y_O0", "z_O0"))
    # 3 mm or 4σ of this fit's own covariance (12 poses: see the test above)
    assert np.max(np.abs(k40[:3] - truth.vector()[:3])) < max(3.0, 4.0 * std40)
    assert math.degrees(float(np.max(np.abs(k40[3:6] - truth.vector()[3:6])))) < 0.5


@pytest.mark.parametrize(
    ("name", "request_"),
    [
        ("calibrate_probe", CalibrateProbeRequest(client=ME)),
        ("scan", ScanRequest(client=ME)),
        ("calibrate_needle", CalibrateNeedleRequest(client=ME)),
        ("target", TargetRequest(client=ME, target_R_mm=[0.0, 0.0, 60.0])),
        ("validate", ValidateRequest(client=ME)),
    ],
)
def test_trus_jobs_are_refused_at_once_on_the_arm(
    rig: Arm6Rig, name: str, request_: Request
) -> None:
    """A TRUS job on a fixed-probe system is refused before it starts, naming the model; no
    job is created and no joint moves (it would otherwise fail on its first 4-joint move)."""
    jobs_before = call(rig.session, K.guidance_cmd("jobs", ME), JobRequest(), JobsReply, 5.0)
    q_before = rig.world.true_joints()
    with pytest.raises(WrongStateError, match=r"needs the TRUS robot.*'arm6'") as ei:
        call(rig.session, K.guidance_cmd(name, ME), request_, JobReply, 5.0)
    assert ei.value.details == {"model": "arm6", "job": name}
    jobs_after = call(rig.session, K.guidance_cmd("jobs", ME), JobRequest(), JobsReply, 5.0)
    assert len(jobs_after.jobs) == len(jobs_before.jobs)
    # "no joint moves": not by one encoder count (a previous test's motion may still be
    # settling by far less, about 1e-7 rad; any commanded move is thousands of counts)
    count = 1.0 / min(j.counts_per_unit for j in rig.config.joints)
    assert np.allclose(rig.world.true_joints(), q_before, rtol=0.0, atol=count)


def test_cli_moves_the_arm_joint_by_joint(rig: Arm6Rig) -> None:
    """``trusbot robot move --joint q1=... --joint q5=...`` on the 6-joint arm: the named
    joints go there, the others stay; the 4-value ``--joints`` is refused, naming the joints."""
    from typer.testing import CliRunner

    from client.cli import CLI_ID, app
    from protocol.client import RobotClient

    cli_robot = RobotClient(rig.session, client_id=CLI_ID)
    cli_robot.take_control("test: the CLI moves the arm")
    connect = [a for e in rig.endpoints for a in ("--connect", e)]
    q0 = rig.world.true_joints()
    goal = [math.degrees(q0[0]) + 5.0, math.degrees(q0[4]) - 4.0]
    res = CliRunner().invoke(app, ["robot", "move", "--joint", f"q1={goal[0]}",
                                   "--joint", f"q5={goal[1]}", *connect])
    assert res.exit_code == 0, res.output
    q = rig.world.true_joints()
    tol = math.radians(rig.config.loop.position_tolerance)
    assert abs(q[0] - math.radians(goal[0])) <= tol and abs(q[4] - math.radians(goal[1])) <= tol
    assert all(abs(q[i] - q0[i]) <= tol for i in (1, 2, 3, 5))
    res = CliRunner().invoke(app, ["robot", "move", "--joints", "0", "0", "0", "0", *connect])
    assert res.exit_code == 1 and "q1 q2 q3 q4 q5 q6" in " ".join(res.output.split()), res.output
    ws1 = RobotClient(rig.session, client_id=ME)
    ws1.take_control("test: the rig's client commands again")


def test_plan_moves_the_arm_and_calibrates(rig: Arm6Rig) -> None:
    """A plan file for the fixed-probe system: a six-joint move, then a short hand-eye job."""
    from client.plan import parse_plan, run_plan
    from protocol.client import RobotClient

    RobotClient(rig.session, client_id="plan").take_control("test: the plan takes over")
    q0 = rig.world.true_joints()
    move = [math.degrees(v) for v in q0]
    move[0] += 3.0
    plan = parse_plan(
        {
            "name": "arm",
            "steps": [
                {"do": "move", "joints_deg_mm": move},
                # 16 fit poses: with the blob noise of real probes (0.6-0.7 px) 8 poses give
                # σ of the angles ≈ 0.53° and of O_z ≈ 3.5 mm, beyond the hand-eye gates
                # (0.5°, 3 mm: [guidance.gates.handeye]), which then refuse the result
                {"do": "calibrate_handeye", "n_fit": 16, "n_validation": 2, "depth_mm": DEPTH},
            ],
        }
    )
    results = run_plan(rig.session, plan, "sim", poll_s=0.3)
    assert abs(math.degrees(results[0].result["q_reached"][0]) - move[0]) < 0.1
    he = results[1].result
    assert he["calibration_id"] in {c["id"] for c in rig.guidance.store.list("handeye")}
    e = _params(he).vector() - rig.probe_world.truth_params(DEPTH).vector()
    cal = HandEyeCalibration.model_validate(he["calibration"])
    sd = float(np.linalg.norm([cal.parameters[n].std for n in ("x_O0", "y_O0", "z_O0")]))
    # 16 + 2 poses: coarser than the paper's 20 + 5; 5 mm or 4σ of the fit's own covariance
    assert float(np.linalg.norm(e[:3])) < max(5.0, 4.0 * sd), (e, sd)
    RobotClient(rig.session, client_id=ME).take_control("test: the rig's client again")


def test_cancel_stops_the_job_and_the_robot(rig: Arm6Rig) -> None:
    """Started from the CLI (``trusbot calibrate handeye --no-wait``), cancelled while it
    moves: the robot is STOPPED before the reply, nothing is stored."""
    from typer.testing import CliRunner

    from client.cli import CLI_ID, app
    from protocol.client import RobotClient

    cli_robot = RobotClient(rig.session, client_id=CLI_ID)
    cli_robot.take_control("test: the CLI starts the job")  # only the commander may
    before = rig.guidance.store.list("handeye")
    args = ["calibrate", "handeye", "--no-wait", "--depth", str(DEPTH), "--gain", "0"]
    for e in rig.endpoints:
        args += ["--connect", e]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    m = re.search(r"job (\S+) started", res.output)
    assert m is not None, res.output
    job_id = m.group(1)
    wait_for(lambda: _job(rig, job_id).progress.stage == "acquire", timeout_s=20.0,
             what="acquisition")
    wait_for(lambda: rig.robot.state().mode is RobotMode.MOVING, timeout_s=10.0, what="motion")
    # the job is the CLI's: cancelled by its starter (another client, ws1 here, is refused
    # while the CLI commands the robot: test_scan_target_jobs)
    call(rig.session, K.guidance_cmd("cancel", CLI_ID), JobRequest(job_id=job_id), JobReply,
         5.0)
    assert rig.robot.state().mode is RobotMode.STOPPED  # stopped before the reply
    st = _wait_job(rig, job_id, 10.0)
    assert st.progress.state is JobState.CANCELLED
    assert st.progress.message == f"cancelled by {CLI_ID}"
    assert rig.guidance.store.list("handeye") == before  # nothing half-done was stored
    cli_robot.clear_fault()  # leave the rig usable
