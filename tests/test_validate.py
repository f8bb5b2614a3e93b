"""The ``validate`` job (daemon.guidance.validate_job) on the whole simulated stack: the paper's
three experiments through the same jobs a user runs, with the calibrations made by a plan.

Tolerances (simulated noise: speckle, beam elevation blur ~2.5-3 mm FWHM, 1 mm voxels, encoder
noise 0; the calibrations are the ones the stack makes, not the truth):

* string grid, each of the 15 angle errors < 1°: a 60-80 mm string fitted to 1 mm voxels
  whose cross-section centroids scatter by ~0.2-0.3 mm has a direction error of ~0.3-0.5°
  (seen: max 0.3-0.55°); the probe calibration's rotation error (~0.1°) adds little.
  Each of the 36 distance errors < 1 mm: the intersection points (midpoints of common
  perpendiculars) scatter by ~0.2 mm (seen: max 0.2-0.45 mm); the scale error is ~1e-5.
* reversed targeting, each norm < 2 mm: with no encoder noise the error is the needle-guide
  calibration's point error seen from each orientation, |P_q,est − P_q,true| (stylet end along
  g ~0.5 mm, across ~0.3 mm with the true probe calibration; seen 0.4-0.9 mm in the stack).
* direct targeting, each norm < 3 mm: that guide error plus the inclusion segmentation error
  (centroid vs true centre, < 1 mm: test_reconstruct) plus the IK residual (< 1e-6 mm).
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest

from client.plan import parse_plan, run_plan
from daemon.guidance.jobs import JobRunner
from daemon.guidance.scan_job import GuidanceJobs
from daemon.guidance.validate_job import ValidationSettings, bar_chart, run_validation
from protocol.client import call
from protocol.keys import Keys
from protocol.messages import JobRequest, JobsReply, JobState, JobStatus, RobotMode, ValidateRequest
from tests.stack_rig import StackRig

K = Keys("sim")


def test_bar_chart_draws_positive_and_negative_series() -> None:
    img = bar_chart(np.array([[1.0, -0.5], [0.2, 0.3]]), ["a", "b"], "t", "mm", ("x", "y"))
    assert img.shape == (420, 1000, 3) and img.dtype == np.uint8
    assert (img < 255).any()
    ok, _ = cv2.imencode(".png", img)
    assert ok


@pytest.fixture
def rig(channel: str, tmp_path: Path) -> Iterator[StackRig]:
    with StackRig(channel, tmp_path) as r:
        r.enable_home()
        yield r


def _start(rig: StackRig, req: ValidateRequest, settings: ValidationSettings | None = None) -> str:
    """Start the job as the guidance service's ``validate`` command does."""
    g = rig.guidance
    assert g.robot is not None and g.frames is not None
    gj = GuidanceJobs(g.config, g.robot, g.frames, g.kinematics, g.store, g.current_depth)
    jobs: JobRunner = g.jobs
    job = jobs.start(
        "validate", lambda ctx: run_validation(ctx, gj, g.store, rig.probe_world, req, settings),
        "ws1",  # the rig's robot client, which commands the robot
    )
    return job.id


def _wait(rig: StackRig, job_id: str, timeout_s: float) -> JobStatus:
    deadline = time.monotonic() + timeout_s
    while True:
        st = call(
            rig.session, K.guidance_cmd("jobs", "ws1"), JobRequest(job_id=job_id), JobsReply, 5.0
        ).jobs[0]
        if st.progress.state is not JobState.RUNNING:
            return st
        assert time.monotonic() < deadline, f"{job_id} still at {st.progress.stage}"
        time.sleep(0.5)


@pytest.mark.slow
@pytest.mark.timeout(420)
def test_validation_on_the_simulator_writes_a_sane_report(rig: StackRig, tmp_path: Path) -> None:
    calibrate = parse_plan(
        {
            "name": "calibrate",
            "client": "ws1",  # the rig's robot client, which commands the robot
            "steps": [
                {"do": "calibrate_probe", "n_poses": 10},
                {"do": "scene", "scene": "stylet"},
                {"do": "calibrate_needle"},
                {"do": "scene", "scene": "plane"},
            ],
        }
    )
    cals = run_plan(rig.session, calibrate, "sim", poll_s=0.3)
    probe_id = cals[0].result["calibration_id"]
    needle_id = cals[2].result["calibration_id"]
    report_dir = rig.config.guidance.storage_dir / "reports" / "v1"  # named, never a path
    t0 = time.monotonic()
    st = _wait(rig, _start(rig, ValidateRequest(report="v1")), 240.0)
    took_s = time.monotonic() - t0
    assert st.progress.state is JobState.DONE, st.error
    assert took_s < 180.0, f"validation took {took_s:.0f} s"
    res = st.result
    assert res is not None and res["report_dir"] == str(report_dir)
    for name in (
        "report.md",
        "report.json",
        "string_grid_angles.png",
        "string_grid_distances.png",
        "string_grid_mip.png",
        "reversed_targeting.png",
        "direct_targeting.png",
        "gelatin_mip.png",
    ):
        assert (report_dir / name).stat().st_size > 0, name
        if name.endswith(".png"):
            assert cv2.imread(str(report_dir / name)) is not None
    assert res["calibrations"]["probe_id"] == probe_id
    assert res["calibrations"]["needle_id"] == needle_id
    assert res["calibrations"]["consistent"]
    md = (report_dir / "report.md").read_text()
    assert probe_id in md and needle_id in md and "| Accuracy |" in md
    rep = json.loads((report_dir / "report.json").read_text())
    assert "interrupted" not in rep, rep["interrupted"]
    # the verdict against the paper's figures with a margin ([guidance.validation])
    assert rep["verdict"]["overall"] == "PASS", rep["verdict"]
    assert res["verdict"] == rep["verdict"] and "## Verdict: **PASS**" in md
    assert set(rep["verdict"]["experiments"]) == {"string_grid", "reversed", "direct"}
    ex = rep["experiments"]

    g = ex["string_grid"]
    ang = np.array([a["measured_deg"] - a["true_deg"] for a in g["angles"]])
    dist = np.array([d["measured_mm"] - d["true_mm"] for d in g["distances"]])
    assert ang.shape == (15,) and dist.shape == (36,)
    assert np.abs(ang).max() < 1.0, ang
    assert np.abs(dist).max() < 1.0, dist
    assert g["probe_calibration_id"] == probe_id

    rv = ex["reversed"]["table"]
    rows = np.array(rv["rows"])
    assert rows.shape == (12, 4)
    # no encoder noise and the model kinematics are the true ones: R_p − R_q is the guide's
    # point error R(θ)·(P_q,true − P_q,est) seen at each orientation, so its norm is constant
    w = rig.probe_world
    q_err = np.linalg.norm(np.asarray(w.true_guide_q_P) - rep["calibrations"]["needle_q_P_mm"])
    np.testing.assert_allclose(rows[:, 3], q_err, atol=0.05)
    assert rows[:, 3].max() < 2.0, rows
    np.testing.assert_allclose(rows[:, 3], np.linalg.norm(rows[:, :3], axis=1), atol=1e-9)
    np.testing.assert_allclose(rv["accuracy"], rows.mean(axis=0), atol=1e-9)

    d = ex["direct"]
    # the faintest inclusions are marginal at 1 mm voxels (see ValidationSettings.blob_k_sigma)
    assert d["n_segmented"] >= 5 and d["n_targeted"] == d["n_segmented"]
    assert len({t["inclusion"] for t in d["targets"]}) == d["n_segmented"]
    assert max(t["segmentation_error_mm"] for t in d["targets"]) < 1.5
    drows = np.array(d["table"]["rows"])
    assert drows[:, 3].max() < 3.0, drows

    # the job ends where it started, with the phantom it found
    assert rig.probe_world.scene_name == "plane"
    st_robot = rig.robot.state()
    assert st_robot.mode is RobotMode.ENABLED
    assert max(abs(j.position) for j in st_robot.joints) < 1e-3
