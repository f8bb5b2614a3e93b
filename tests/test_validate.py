"""The ``validate`` job (daemon.guidance.validate_job) on the whole simulated stack: the paper's
three experiments through the same jobs a user runs, from a fresh stack through the CLI.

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
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from client.cli import app
from daemon.guidance.validate_job import bar_chart
from protocol.keys import Keys
from protocol.messages import RobotMode
from tests.stack_rig import StackRig

pytestmark = pytest.mark.slow  # end to end on the whole simulated stack: `pytest -m slow`

K = Keys("sim")


def test_bar_chart_draws_positive_and_negative_series() -> None:
    img = bar_chart(np.array([[1.0, -0.5], [0.2, 0.3]]), ["a", "b"], "t", "mm", ("x", "y"))
    assert img.shape == (420, 1000, 3) and img.dtype == np.uint8
    assert (img < 255).any()
    ok, _ = cv2.imencode(".png", img)
    assert ok


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_validation_from_a_fresh_stack_writes_a_sane_report(channel: str, tmp_path: Path) -> None:
    """``trusbot validate --sim`` as a newcomer types it on a fresh ``trusbot up --sim``: the
    robot disabled and not homed, no calibration stored. It says what it does first (enable,
    home, calibrate the probe, calibrate the needle guide), validates those calibrations and
    copies the report where --report says."""
    with StackRig(channel, tmp_path / "stack") as rig:
        assert rig.robot.state().mode is RobotMode.DISABLED
        assert rig.guidance.store.active_ids() == {}
        endpoints = rig.config.zenoh.listen + rig.config.guidance.zenoh.listen
        conn = [x for e in endpoints for x in ("--connect", e)]
        copy = tmp_path / "copy" / "report"
        cli = CliRunner().invoke(app, ["validate", "--sim", "--name", "v1", "--report", str(copy),
                                       *conn])
        out = " ".join(cli.output.split())
        assert cli.exit_code == 0, out
        for said in ("the robot is disabled: enabling it", "the robot is not homed: homing it",
                     "no active probe calibration: calibrating the probe first",
                     "no active needle-guide calibration for it: calibrating the needle guide",
                     "validation: PASS", f"report copied to {copy}"):
            assert said in out, (said, out)
        active = rig.guidance.store.active_ids()
        probe_id, needle_id = active["probe"], active["needle"]
        report_dir = rig.config.guidance.storage_dir / "reports" / "v1"  # named, never a path
        files = sorted(p.name for p in report_dir.iterdir())
        assert sorted(p.name for p in copy.iterdir()) == files
        res = json.loads((report_dir / "report.json").read_text())
        _check_report(rig, res, report_dir, probe_id, needle_id)


def _check_report(rig: StackRig, res: dict[str, Any], report_dir: Path, probe_id: str,
                  needle_id: str) -> None:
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

    # the job ends where it started, with the phantom it found (the needle calibration's)
    assert rig.probe_world.scene_name == "stylet"
    st_robot = rig.robot.state()
    assert st_robot.mode is RobotMode.ENABLED
    assert max(abs(j.position) for j in st_robot.joints) < 1e-3
