"""Quality gates through the REAL jobs (issue 22): the whole simulated stack (tests/stack_rig.py),
a wrong scene or a corrupted observation set, and the refusal — a result that contradicts what
is known (the stylet's length, the guide bracket's and the probe's CAD, one flat rig) is never
stored, activated or targeted with; the active calibration does not change.

The issue's failure first: ``trusbot calibrate needle`` with the plane rig still in the tank
stored a 55 mm "stylet" 14° off the guide as the ACTIVE needle calibration.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from protocol.client import call
from protocol.errors import NotFoundError, WrongStateError
from protocol.messages import (
    CalibrateNeedleRequest,
    CalibrateProbeRequest,
    CalibrationReply,
    CalibrationRequest,
    JobReply,
    JobRequest,
    JobsReply,
    JobState,
    JobStatus,
    RobotMode,
    TargetRequest,
    ValidateRequest,
)
from protocol.results import NeedleCalibrationResult
from simulators.ultrasound import PlaneRig, plane_tank_scene
from tests.stack_rig import StackRig

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]


@pytest.fixture
def rig(channel: str, tmp_path: Path) -> Iterator[StackRig]:
    with StackRig(channel, tmp_path) as r:
        r.enable_home()
        yield r


def _refused(st: JobStatus, code: str) -> str:
    assert st.progress.state is JobState.FAILED, st.result
    assert st.error is not None and st.error.code.value == code, st.error
    return " ".join(st.error.message.split())


def _calibration(rig: StackRig, **kw: object) -> CalibrationReply:
    return call(rig.session, rig.keys.guidance_cmd("calibration", "ws1"),
                CalibrationRequest(**kw), CalibrationReply, 5.0)  # type: ignore[arg-type]


def test_needle_calibration_without_the_stylet_in_view_is_refused(rig: StackRig) -> None:
    """The issue's session: probe calibrated, then ``calibrate needle`` with the plane rig
    still in the tank. The frame at the start pose shows a 55 mm line, not a 25 mm segment:
    refused before anything moves, naming the phantom it needs; nothing stored."""
    probe_id = rig.store_truth_probe()
    assert rig.probe_world.scene_name == "plane"
    before = rig.robot.state()
    st = rig.run_job("calibrate_needle", CalibrateNeedleRequest())
    msg = _refused(st, "wrong_state")
    assert "stylet" in msg and "plane rig" in msg and "trusbot sim scene stylet" in msg, msg
    assert "55" in msg or "54" in msg or "56" in msg, msg  # the line it saw, in mm
    store = rig.guidance.store
    assert store.list("needle") == [] and "needle" not in store.active_ids()
    assert store.active_ids()["probe"] == probe_id
    assert rig.robot.state().last_motion == before.last_motion  # nothing moved


def test_out_of_bounds_is_stored_only_when_accepted_and_never_used(rig: StackRig) -> None:
    """``--accept-out-of-bounds`` on the same wrong scene: the job goes on, the fit finds the
    plane (far longer than the stylet, off the bracket's cone), the result is stored NOT
    active with the failures and who accepted them in its provenance. Activating it takes the
    flag too, and targeting refuses it even then."""
    probe_id = rig.store_truth_probe()
    good = rig.store_truth_needle(probe_id)
    st = rig.run_job("calibrate_needle", CalibrateNeedleRequest(client="ws1",
                                                                accept_out_of_bounds=True))
    assert st.progress.state is JobState.DONE, st.error
    res = st.result
    assert isinstance(res, NeedleCalibrationResult) and res.active is False
    bad = res.calibration_id
    store = rig.guidance.store
    assert store.active_ids()["needle"] == good
    gates = store.load("needle", bad)["provenance"]["gates"]
    assert gates["passed"] is False and gates["accepted_out_of_bounds"] is True
    assert gates["accepted_by"] == "ws1"
    failed = {c["name"] for c in gates["checks"] if not c["ok"]}
    assert {"stylet_in_view_mm", "stylet_length_mm", "guide_cone_deg"} <= failed, failed
    assert res.calibration["stylet_length_mm"] > 40.0  # the plane, as in the issue
    listed = {c["id"]: c["in_bounds"] for c in _calibration(rig, kind="needle").calibrations}
    assert listed == {good: True, bad: False}
    with pytest.raises(WrongStateError, match="out of bounds"):
        _calibration(rig, action="use", kind="needle", id=bad)
    assert store.active_ids()["needle"] == good
    _calibration(rig, action="use", kind="needle", id=bad, accept_out_of_bounds=True)
    assert store.active_ids()["needle"] == bad
    rig.recover()
    target = (rig.probe_world.kinematics.fk(np.zeros(4)) @ np.array([32.0, 4.0, 40.0, 1.0]))[:3]
    for name, req in (("target", TargetRequest(target_R_mm=target.tolist())),
                      ("validate", ValidateRequest(experiments=["reversed"]))):
        with pytest.raises(WrongStateError, match=f"{bad} is out of bounds"):
            rig.start_job(name, req)


def test_stylet_through_a_bent_guide_is_refused(rig: StackRig) -> None:
    """A wrong scene the start frame cannot tell: a real stylet, but implanted through a guide
    bracket bent 12° off its CAD (the cone is 5°). The scan and fit succeed; the gate on the
    guide's direction refuses; the active (good) calibration stays active."""
    probe_id = rig.store_truth_probe()
    good = rig.store_truth_needle(probe_id)
    w = rig.probe_world
    a = math.radians(12.0 + math.degrees(math.atan2(0.25, 1.0)))
    w.true_guide_g_P = np.array([math.sin(a), 0.0, math.cos(a)])
    rig.scene("stylet")
    st = rig.run_job("calibrate_needle", CalibrateNeedleRequest())
    msg = _refused(st, "out_of_limits")
    assert "angle of ᴾg from the CAD guide direction" in msg and "OUTSIDE ≤ 5 deg" in msg, msg
    assert "stylet length" not in msg  # the stylet itself was fine
    store = rig.guidance.store
    assert [c["id"] for c in store.list("needle")] == [good]
    assert store.active_ids()["needle"] == good


def test_a_wrong_stylet_length_is_refused(rig: StackRig) -> None:
    """The technician implanted a 19 mm segment (the method's stylet is 25 mm): it is in view
    (within the start frame's loose window), but the fitted length is outside 25 ± 2.5 mm.
    (Speckle can break its echo in the start frame so that it already looks too short there:
    refused at once then, which is right too.)"""
    from simulators.ultrasound.phantoms import ScatterBox, Scene, Tube
    from simulators.ultrasound.probe import make_pose

    probe_id = rig.store_truth_probe()
    good = rig.store_truth_needle(probe_id)
    w = rig.probe_world
    T_W_P = w.true_T_W_P()
    g_W = T_W_P[:3, :3] @ w.true_guide_g_P
    tip = (T_W_P @ np.append(w.true_guide_q_P, 1.0))[:3]
    p0 = tip - 19.0 * g_W
    w.sim.scene = Scene([ScatterBox(make_pose(np.eye(3), tuple(p0)), (60.0, 60.0, 60.0), 0.05),
                         Tube(tuple(p0), tuple(tip), 0.42, 1.0, "stylet", "stylet")],
                        attenuation_db_per_mm=0.05)
    st = rig.run_job("calibrate_needle", CalibrateNeedleRequest())
    assert st.error is not None
    if st.error.code.value == "wrong_state":
        msg = _refused(st, "wrong_state")
        assert "only a short bright echo" in msg, msg
    else:
        msg = _refused(st, "out_of_limits")
        assert "stylet length ℓ" in msg and "[22.5, 27.5] mm" in msg, msg
    assert rig.guidance.store.active_ids()["needle"] == good
    assert len(rig.guidance.store.list("needle")) == 1


def test_needle_calibration_with_a_probe_calibration_that_no_longer_holds_is_refused(
    rig: StackRig,
) -> None:
    """A corrupted input: the active probe calibration passed its gates when it was made, but
    the probe has since slid 8 mm in its holder (the scan reconstructs the stylet 8 mm off).
    The guide's point lands outside the bracket's envelope: refused."""
    probe_id = rig.store_truth_probe()
    good = rig.store_truth_needle(probe_id)
    store = rig.guidance.store
    doc = store.load("probe", probe_id)
    T = np.asarray(doc["result"]["T_P_I"])
    T[0, 3] += 8.0
    slid = store.save("probe", {**doc["result"], "T_P_I": T.tolist()}, doc["provenance"])
    rig.scene("stylet")
    st = rig.run_job("calibrate_needle", CalibrateNeedleRequest())
    msg = _refused(st, "out_of_limits")
    assert "distance of ᴾq from the CAD guide line" in msg, msg
    assert store.active_ids() == {"probe": slid, "needle": good}
    assert len(store.list("needle")) == 1


def test_probe_calibration_with_the_stylet_in_view_is_refused(rig: StackRig) -> None:
    """Wrong phantom for the probe calibration: no plane line at the start pose; refused at
    once naming the phantom, nothing moved, the active calibration unchanged."""
    probe_id = rig.store_truth_probe()
    rig.scene("stylet")
    before = rig.robot.state()
    st = rig.run_job("calibrate_probe", CalibrateProbeRequest(n_poses=10))
    msg = _refused(st, "wrong_state")
    assert "plane rig" in msg and "trusbot sim scene plane" in msg, msg
    assert rig.robot.state().last_motion == before.last_motion
    assert [c["id"] for c in rig.guidance.store.list("probe")] == [probe_id]


def test_probe_calibration_on_the_string_grid_is_refused(rig: StackRig) -> None:
    """The string grid in the tank: a string lies along the array at the start pose and passes
    for the plane's line, but at the planned poses the lines are missing or elsewhere: too few
    poses kept; refused, nothing stored."""
    probe_id = rig.store_truth_probe()
    rig.scene("grid")
    st = rig.run_job("calibrate_probe", CalibrateProbeRequest(n_poses=10))
    assert st.progress.state is JobState.FAILED and st.error is not None
    msg = " ".join(st.error.message.split())
    assert "plane rig" in msg or "poses kept" in msg, msg
    assert [c["id"] for c in rig.guidance.store.list("probe")] == [probe_id]
    assert rig.guidance.store.active_ids()["probe"] == probe_id


def test_probe_calibration_with_a_rig_that_moved_is_refused(rig: StackRig) -> None:
    """A corrupted observation set: the plane rig slips 4 mm in the tank (and tilts 3°) half
    way through the calibration. The lines no longer lie on one plane: the residual and the
    parameters' σ exceed their bounds; refused, the active calibration unchanged."""
    probe_id = rig.store_truth_probe()
    w = rig.probe_world
    plane: PlaneRig = w.sim.scene.phantoms[0]
    n = np.asarray(plane.normal_W, dtype=np.float64)
    t = np.cross(n, [0.0, 1.0, 0.0])
    t /= np.linalg.norm(t)
    moved = PlaneRig(point_W=tuple(np.asarray(plane.point_W) + 4.0 * n),
                     normal_W=tuple(n * math.cos(math.radians(3)) + t * math.sin(math.radians(3))))
    job = rig.start_job("calibrate_probe", CalibrateProbeRequest(n_poses=12, n_dual=0,
                                                                 second_depth_mm=None))
    slipped = threading.Event()

    def slip() -> None:
        while not slipped.is_set():
            p = call(rig.session, rig.keys.guidance_cmd("jobs", "ws1"), JobRequest(job_id=job),
                     JobsReply, 5.0).jobs[0].progress
            if p.state is not JobState.RUNNING:
                return
            if p.stage == "acquire" and p.fraction > 0.45:
                w.sim.scene = plane_tank_scene(moved)
                slipped.set()
                return
            threading.Event().wait(0.1)

    th = threading.Thread(target=slip, name="rig-slips")
    th.start()
    st = rig.wait_job(job)
    slipped.set()
    th.join()
    msg = _refused(st, "out_of_limits")
    assert "probe calibration refused" in msg and "RMS point-to-plane residual" in msg, msg
    assert [c["id"] for c in rig.guidance.store.list("probe")] == [probe_id]
    assert rig.guidance.store.active_ids()["probe"] == probe_id


def test_probe_calibration_that_contradicts_the_cad_is_refused(channel: str,
                                                               tmp_path: Path) -> None:
    """What is known contradicts the result: the configured CAD says the image's isocenter is
    8 mm further along the probe axis and the scanner's display 10 % taller than the probe
    really has (a wrong holder, a wrong preset). The calibration itself succeeds on the plane;
    the CAD envelope gates refuse it and name the offset and the scales."""
    with StackRig(channel, tmp_path, guidance__probe_cad__offset_mm=(10.0, 0.0, 38.0),
                  guidance__probe_cad__nominal_sy_per_depth=1.0 / 550.0) as rig:
        rig.enable_home()
        st = rig.run_job("calibrate_probe", CalibrateProbeRequest(n_poses=10))
        msg = _refused(st, "out_of_limits")
        assert "distance of x from the CAD's x_CAD" in msg and "s_y at depth 60 mm" in msg, msg
        assert rig.guidance.store.list("probe") == []


def test_handeye_with_the_probe_knocked_half_way_is_refused(tmp_path: Path) -> None:
    """A corrupted observation set on the fixed-probe system: the probe is knocked (3 mm, 2°)
    half way through the poses; no single pose explains both halves, the fit error exceeds the
    paper's 2 px: refused, nothing stored."""
    import os

    from calib.transforms import rot_y
    from protocol.messages import CalibrateHandEyeRequest
    from simulators.ultrasound.probe import make_pose
    from tests.arm6_rig import Arm6Rig

    with Arm6Rig(f"gate{os.getpid()}", tmp_path) as rig:
        rig.enable_home()
        w = rig.probe_world
        T0 = w.T_W_P.copy()
        keys = rig.guidance.keys
        job = call(rig.session, keys.guidance_cmd("calibrate_handeye", "ws1"),
                   CalibrateHandEyeRequest(client="ws1"), JobReply, 5.0).job.progress.job_id

        def progress() -> JobStatus:
            return call(rig.session, keys.guidance_cmd("jobs", "ws1"), JobRequest(job_id=job),
                        JobsReply, 5.0).jobs[0]

        knocked = False
        deadline = time.monotonic() + 240.0
        while (st := progress()).progress.state is JobState.RUNNING:
            if not knocked and st.progress.stage == "acquire" and st.progress.fraction > 0.4:
                w.T_W_P = T0 @ make_pose(rot_y(math.radians(2.0)), (3.0, 0.0, 0.0))
                knocked = True
            assert time.monotonic() < deadline
            time.sleep(0.2)
        assert knocked
        msg = _refused(st, "out_of_limits")
        assert "hand-eye calibration refused" in msg and "fit RMS error" in msg, msg
        assert rig.guidance.store.list("handeye") == []


def test_target_and_validate_refuse_a_mismatched_chain(rig: StackRig) -> None:
    """Nothing is targeted with a calibration it was not validated with: a needle calibration
    made with probe calibration A while B is active, or older than a newer probe calibration
    B even after A is made active again, or one without a gate record: refused at once,
    naming which and why; nothing moves."""
    a = rig.store_truth_probe()
    needle = rig.store_truth_needle(a)
    target = TargetRequest(target_R_mm=(rig.probe_world.kinematics.fk(np.zeros(4))
                                        @ np.array([32.0, 4.0, 40.0, 1.0]))[:3].tolist(),
                           move=False)
    st = rig.run_job("target", target, 30.0)  # the chain holds: solved
    assert st.progress.state is JobState.DONE, st.error
    b = rig.store_truth_probe()
    assert rig.guidance.store.active_ids()["probe"] == b
    before = rig.robot.state()
    for name, req in (("target", target), ("validate", ValidateRequest())):
        with pytest.raises(WrongStateError) as exc:
            rig.start_job(name, req)
        msg = exc.value.message
        assert f"made with probe calibration {a}" in msg and f"active probe calibration is {b}" \
            in msg, msg
        assert f"probe calibration {b} is newer than needle-guide calibration {needle}" in msg
    _calibration(rig, action="use", kind="probe", id=a)
    with pytest.raises(WrongStateError, match=f"{b} is newer than needle-guide calibration"):
        rig.start_job("target", target)
    # a needle calibration with no gate record (stored by hand, or before the gates)
    rig.guidance.store.save("needle", {"g_P": [0.0, 0.0, 1.0], "q_P_mm": [35.0, 0.0, 45.0],
                                       "probe_calibration_id": b}, {"source": "by hand"})
    _calibration(rig, action="use", kind="probe", id=b)
    with pytest.raises(WrongStateError, match="has no quality-gate record"):
        rig.start_job("target", target)
    assert rig.robot.state().last_motion == before.last_motion
    assert rig.robot.state().mode is RobotMode.ENABLED


def test_no_active_needle_calibration_is_a_clear_refusal(rig: StackRig) -> None:
    rig.store_truth_probe()
    with pytest.raises(NotFoundError, match="calibrate needle"):
        rig.start_job("target", TargetRequest(target_R_mm=[0.0, 0.0, 60.0]))
