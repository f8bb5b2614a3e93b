"""``calibrate_probe`` end to end on the simulated world (robot moves, frames, lines, solve,
store), cancel, the calibration store, and the offline OBS.json → CAL.json path."""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from calib.kinematics import JointLimits, TrusKinematics
from calib.probe import Scales, plan_poses, predict_line_px
from calib.transforms import pose_difference
from daemon.guidance.probe_job import ProbeObservations, cad_T_P_I, solve_observations
from daemon.guidance.store import CalibrationStore
from protocol.client import call
from protocol.errors import InvalidArgumentError, NotFoundError, WrongStateError
from protocol.keys import Keys
from protocol.messages import (
    CalibrateProbeRequest,
    CalibrationReply,
    CalibrationRequest,
    JobReply,
    JobRequest,
    JobsReply,
    JobState,
    JobStatus,
    RobotMode,
)
from protocol.results import ProbeCalibrationResult
from simulators.ultrasound import ProbeModel
from tests.robot_rig import wait_for
from tests.stack_rig import StackRig

pytestmark = pytest.mark.slow  # end to end on the whole simulated stack: `pytest -m slow`

K = Keys("sim")
ME = "ws1"  # the rig's robot client: the commander


@pytest.fixture
def rig(channel: str, tmp_path: Path) -> Iterator[StackRig]:
    with StackRig(channel, tmp_path) as r:
        r.enable_home()
        yield r


def _job(rig: StackRig, job_id: str) -> JobStatus:
    return call(
        rig.session, K.guidance_cmd("jobs", ME), JobRequest(job_id=job_id), JobsReply, 5.0
    ).jobs[0]


def _wait_job(rig: StackRig, job_id: str, timeout_s: float = 120.0) -> JobStatus:
    deadline = time.monotonic() + timeout_s
    while True:
        st = _job(rig, job_id)
        if st.progress.state is not JobState.RUNNING:
            return st
        assert time.monotonic() < deadline, f"job {job_id} still {st.progress.stage}"
        time.sleep(0.3)


@pytest.mark.slow
def test_calibrate_probe_recovers_the_true_calibration(rig: StackRig) -> None:
    r = call(
        rig.session,
        K.guidance_cmd("calibrate_probe", ME),
        CalibrateProbeRequest(n_poses=14),
        JobReply,
        5.0,
    )
    st = _wait_job(rig, r.job.progress.job_id)
    assert st.progress.state is JobState.DONE, st.error
    assert isinstance(st.result, ProbeCalibrationResult)
    cal = st.result.calibration
    truth: ProbeModel = rig.probe_world.probe
    dt, dr = pose_difference(np.asarray(cal["T_P_I"]), truth.T_P_I)
    # calib.probe's refined σ on simulated frames is ~0.03-0.07° and ~0.05-0.12 mm per axis
    # (bench/calib_probe.py); 4σ-ish bounds:
    assert math.degrees(dr) < 0.3
    assert dt < 0.5
    assert np.allclose(cal["isocenter_px"], truth.isocenter_px, atol=2.0)
    assert cal["observability"]["observable"] is True
    assert cal["residual_rms_mm"] < 0.1
    # stored, active, listed
    reply = call(
        rig.session, K.guidance_cmd("calibration", ME), CalibrationRequest(), CalibrationReply, 5.0
    )
    assert reply.active["probe"] == st.result.calibration_id
    assert [c["id"] for c in reply.calibrations] == [st.result.calibration_id]
    # the offline solver on the job's own observations (OBS.json) gives the same result
    doc = rig.guidance.store.load("probe", st.result.calibration_id)
    offline = solve_observations(
        ProbeObservations.model_validate(doc["provenance"]["observations"])
    )
    dt2, dr2 = pose_difference(np.asarray(offline["T_P_I"]), np.asarray(cal["T_P_I"]))
    assert dt2 < 1e-6 and dr2 < 1e-9
    assert np.allclose(offline["isocenter_px"], cal["isocenter_px"], atol=1e-6)
    # the robot went back where it started and is still enabled
    state = rig.robot.state()
    assert state.mode is RobotMode.ENABLED
    assert all(abs(j.position) < 1e-3 for j in state.joints)


def test_cancel_stops_the_job_and_the_robot(rig: StackRig) -> None:
    r = call(
        rig.session,
        K.guidance_cmd("calibrate_probe", ME),
        CalibrateProbeRequest(n_poses=14),
        JobReply,
        5.0,
    )
    job_id = r.job.progress.job_id
    wait_for(
        lambda: _job(rig, job_id).progress.stage == "acquire", timeout_s=20.0, what="acquisition"
    )
    time.sleep(0.3)
    call(rig.session, K.guidance_cmd("cancel", ME), JobRequest(job_id=job_id), JobReply, 5.0)
    assert rig.robot.state().mode is RobotMode.STOPPED  # stopped before the reply
    st = _wait_job(rig, job_id, 10.0)
    assert st.progress.state is JobState.CANCELLED
    reply = call(
        rig.session, K.guidance_cmd("calibration", ME), CalibrationRequest(), CalibrationReply, 5.0
    )
    assert reply.calibrations == []  # nothing half-done was stored


def test_calibrate_needs_an_enabled_homed_robot(channel: str, tmp_path: Path) -> None:
    """Refused at the door (safety 16): no job, and the robot left DISABLED, not STOPPED."""
    with StackRig(channel, tmp_path) as rig:
        with pytest.raises(WrongStateError, match="homed"):
            call(rig.session, K.guidance_cmd("calibrate_probe", ME), CalibrateProbeRequest(),
                 JobReply, 5.0)
        jobs = call(rig.session, K.guidance_cmd("jobs", ME), JobRequest(), JobsReply, 5.0)
        assert jobs.jobs == []
        assert rig.robot.state().mode is RobotMode.DISABLED


def test_store_never_overwrites_and_use_switches(tmp_path: Path) -> None:
    store = CalibrationStore(tmp_path)
    a = store.save("probe", {"residual_rms_mm": 0.1}, {"source": "test"})
    b = store.save("probe", {"residual_rms_mm": 0.2}, {"source": "test"})
    assert a != b and store.active_ids() == {"probe": b}
    store.use("probe", a)
    assert store.load("probe")["id"] == a
    with pytest.raises(NotFoundError):
        store.use("probe", "nope")
    with pytest.raises(InvalidArgumentError):
        store.load("probe", "../../etc")
    assert len(list((tmp_path / "calibrations" / "probe").glob("*.json"))) == 2
    assert not list((tmp_path / "calibrations").rglob("*.tmp"))


def _synthetic_obs(truth: ProbeModel) -> tuple[dict[str, object], dict[float, Scales]]:
    scales = {D: Scales(s.sx_mm_per_px, s.sy_mm_per_px) for D, s in truth.depths.items()}
    n_R = np.array([-1.0, 0.0, 0.0])  # plane below the probe along -x_R, 45 mm from the RCM
    d = -45.0
    kin = TrusKinematics()
    limits = JointLimits.from_deg_mm((-20, 20), (-20, 20), (-30, 30), (0, 30))
    cad = ProbeObservations(observations=[]).cad if False else None
    del cad
    from config.models import ProbeCadSettings

    T_cad = cad_T_P_I(ProbeCadSettings())
    plan = plan_poses(kin, limits, T_cad, (360.0, 45.0), scales, n_R, d, n_poses=16, seed=3)
    records = []
    for T, depths in zip(plan.T_R_P, plan.depths_mm, strict=True):
        for D in depths:
            line = predict_line_px(T, truth.T_P_I, truth.isocenter_px, scales[D], n_R, d)
            assert line is not None
            p, ell = line
            records.append(
                {
                    "T_R_P": np.asarray(T).tolist(),
                    "depth_mm": D,
                    "line": {
                        "point_px": list(map(float, p)),
                        "direction_px": list(map(float, ell)),
                    },
                }
            )
    doc = {
        "observations": records,
        "scales_mm_per_px": {f"{D:g}": [s.sx_mm_per_px, s.sy_mm_per_px] for D, s in scales.items()},
    }
    return doc, scales


def test_offline_exact_observations_recover_truth(tmp_path: Path) -> None:
    truth = ProbeModel()
    doc, _ = _synthetic_obs(truth)
    cal = solve_observations(ProbeObservations.model_validate(doc))
    dt, dr = pose_difference(np.asarray(cal["T_P_I"]), truth.T_P_I)
    assert dt < 1e-5 and dr < 1e-7
    assert np.allclose(cal["isocenter_px"], truth.isocenter_px, atol=1e-5)
    json.dumps(cal)  # CAL.json is plain JSON


def test_offline_cli_writes_cal_and_refuses_overwrite(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from client.cli import app

    doc, _ = _synthetic_obs(ProbeModel())
    obs = tmp_path / "OBS.json"
    obs.write_text(json.dumps(doc))
    out = tmp_path / "CAL.json"
    runner = CliRunner()
    res = runner.invoke(app, ["calib", "probe", str(obs), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "T_P_I" in json.loads(out.read_text())
    assert json.loads(out.read_text())["gates"]["passed"] is True
    res = runner.invoke(app, ["calib", "probe", str(obs), "--out", str(out)])
    assert res.exit_code == 2 and "never overwritten" in res.output


def test_offline_cli_refuses_an_out_of_bounds_result(tmp_path: Path) -> None:
    """Scales in OBS.json 10 % off the CAD's nominal (a misread scale bar): the quality gates
    refuse, naming the scales; CAL.json is written only with --accept-out-of-bounds."""
    from typer.testing import CliRunner

    from client.cli import app

    doc, _ = _synthetic_obs(ProbeModel())
    sc = doc["scales_mm_per_px"]
    assert isinstance(sc, dict)
    doc["scales_mm_per_px"] = {k: [1.1 * v[0], 1.1 * v[1]] for k, v in sc.items()}
    obs = tmp_path / "OBS.json"
    obs.write_text(json.dumps(doc))
    out = tmp_path / "CAL.json"
    res = CliRunner().invoke(app, ["calib", "probe", str(obs), "--out", str(out)])
    text = " ".join(res.output.split())
    assert res.exit_code == 1 and "s_x at depth 60 mm vs nominal = 10" in text, text
    assert not out.exists()
    res = CliRunner().invoke(app, ["calib", "probe", str(obs), "--out", str(out),
                                   "--accept-out-of-bounds"])
    assert res.exit_code == 0, res.output
    assert json.loads(out.read_text())["gates"]["passed"] is False


@pytest.mark.parametrize(
    ("mutate", "field"),
    [
        (lambda d: d["observations"][0].pop("depth_mm"), "observations.0.depth_mm"),
        (lambda d: d["observations"][1]["line"].update(point_px=[1.0]), "observations.1.line"),
        (lambda d: d["observations"][2].update(joints=[0, 0, 0, 0]), "observations.2"),
        (lambda d: d.update(bogus=1), "bogus"),
    ],
)
def test_offline_bad_file_names_the_field(tmp_path: Path, mutate, field: str) -> None:  # type: ignore[no-untyped-def]
    from typer.testing import CliRunner

    from client.cli import app

    doc, _ = _synthetic_obs(ProbeModel())
    mutate(doc)
    obs = tmp_path / "OBS.json"
    obs.write_text(json.dumps(doc))
    res = CliRunner().invoke(app, ["calib", "probe", str(obs), "--out", str(tmp_path / "c.json")])
    assert res.exit_code == 2
    assert field in res.output
    assert not (tmp_path / "c.json").exists()


def test_offline_degenerate_pose_set_names_the_parameter() -> None:
    truth = ProbeModel()
    doc, _ = _synthetic_obs(truth)
    obs = doc["observations"]
    assert isinstance(obs, list)
    doc["observations"] = [obs[0]] * 8  # one pose repeated: nothing is observable
    with pytest.raises(InvalidArgumentError, match=r"unobservable|calibration failed"):
        solve_observations(ProbeObservations.model_validate(doc))


def test_schema_in_docs_is_current() -> None:
    from docs.export_schemas import SCHEMAS, render

    root = Path(__file__).resolve().parents[1] / "docs"
    for name, model in SCHEMAS.items():
        assert (root / name).read_text() == render(model), f"run docs/export_schemas.py ({name})"


@pytest.mark.slow
def test_calibration_in_water_corrects_the_speed_of_sound(rig: StackRig) -> None:
    """The simulated tank holds water at 20 °C (1482 m/s): the scanner draws every depth 3.9 %
    too deep.  The job told the medium (the configuration's default: water at 20 °C) records
    it and its depth scale in the medium, s_y · c / 1540, is the truth's within 0.1 %; told
    nothing (1540 m/s, as if in tissue) the same frames give a depth scale 3.9 % off (the issue:
    at least 3 %), and the probe's offset along the beam pays for it."""
    from calib.sound_speed import SCANNER_SPEED_OF_SOUND_M_S, water_speed_of_sound

    c_water = water_speed_of_sound(20.0)
    truth: ProbeModel = rig.probe_world.probe
    assert rig.probe_world.water_speed_m_s == pytest.approx(c_water)
    results = {}
    for told in (None, SCANNER_SPEED_OF_SOUND_M_S):
        r = call(rig.session, K.guidance_cmd("calibrate_probe", ME),
                 # told 1540 m/s in water, the fit is inconsistent and its σ fail the gates:
                 # stored out of bounds (not activated) so that its error can be measured
                 CalibrateProbeRequest(n_poses=14, speed_of_sound_m_s=told,
                                       accept_out_of_bounds=told is not None),
                 JobReply, 5.0)
        st = _wait_job(rig, r.job.progress.job_id)
        assert st.progress.state is JobState.DONE, st.error
        assert isinstance(st.result, ProbeCalibrationResult)
        results[told] = st.result.calibration
    for told, cal in results.items():
        medium = cal["sound_speed"]["calibration_medium_m_s"]
        assert medium == pytest.approx(c_water if told is None else SCANNER_SPEED_OF_SOUND_M_S)
        D = next(iter(cal["scales_mm_per_px"]))
        _sx, sy = cal["scales_mm_per_px"][D]
        true_sy_water = truth.scales(float(D))[1] * c_water / SCANNER_SPEED_OF_SOUND_M_S
        err = sy * medium / SCANNER_SPEED_OF_SOUND_M_S / true_sy_water - 1.0
        if told is None:
            assert abs(err) <= 1e-3, err
            # the stored scales are the scanner's (for use in tissue), as its rulers read
            assert sy == pytest.approx(truth.scales(float(D))[1], rel=1e-3)
        else:
            assert abs(err) >= 0.03, err
    dt_ok, _ = pose_difference(np.asarray(results[None]["T_P_I"]), truth.T_P_I)
    dt_bad, _ = pose_difference(np.asarray(results[SCANNER_SPEED_OF_SOUND_M_S]["T_P_I"]),
                                truth.T_P_I)
    assert dt_ok < 0.5 and dt_bad > dt_ok
