"""The README's command-line session on the simulator, typed as a new user would (issue 22):
enable, home, calibrate probe, calibrate needle, scan, target — against the whole simulated
stack of ``trusbot up --sim`` assembled in this process (tests/stack_rig.py). The jobs place
the simulator's phantoms themselves (plane, stylet, gelatin); a needle calibration started with
the wrong phantom in the tank is refused, naming the one it needs. The session ends with the
TRUE needle point on the TRUE inclusion within the validation's direct-targeting tolerance."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from calib.validation import segment_blobs
from client.cli import app
from drivers.volume_io import read_volume
from protocol.messages import RobotMode
from tests.stack_rig import StackRig

pytestmark = [pytest.mark.slow, pytest.mark.timeout(400)]


def test_readme_cli_sequence_ends_on_the_target(channel: str, tmp_path: Path) -> None:
    with StackRig(channel, tmp_path) as rig:
        endpoints = rig.config.zenoh.listen + rig.config.guidance.zenoh.listen

        def trusbot(*args: str) -> str:
            conn = [x for e in endpoints for x in ("--connect", e)]
            res = CliRunner().invoke(app, [*args, *conn])
            out = " ".join(res.output.split())  # the console wraps long lines
            assert res.exit_code == 0, out
            return out

        def refused(*args: str) -> str:
            conn = [x for e in endpoints for x in ("--connect", e)]
            res = CliRunner().invoke(app, [*args, *conn])
            assert res.exit_code == 1, res.output
            return " ".join(res.output.split())

        trusbot("robot", "enable")
        trusbot("robot", "home")
        out = trusbot("calibrate", "probe", "--poses", "12")
        assert "plane phantom is placed" in out and "stored and active" in out, out
        # the tank still holds the plane rig: the needle calibration refuses it
        out = refused("calibrate", "needle", "--sim-scene", "keep")
        assert "needs the stylet" in out and "trusbot sim scene stylet" in out, out
        assert "needle" not in rig.guidance.store.active_ids()
        trusbot("robot", "clear-fault")  # any failed job stops the robot
        trusbot("robot", "enable")
        out = trusbot("calibrate", "needle")
        assert "stylet phantom is placed" in out and "stored and active" in out, out
        out = trusbot("scan", "rotary", "--from", "-50", "--to", "50", "--step", "2.5",
                      "--spacing", "1", "--name", "gel")
        assert "gelatin phantom is placed" in out, out
        vol = read_volume(Path(rig.config.guidance.storage_dir) / "scans" / "gel.nrrd")
        blob = sorted(segment_blobs(vol, 6), key=lambda b: -abs(b.contrast))[0]
        x, y, z = (f"{v:.2f}" for v in blob.centre_R_mm)
        out = trusbot("target", x, y, z, "--tip")
        assert out.startswith("job target-") and "moved:" in out, out
        w = rig.probe_world
        truth = np.asarray(w.true_inclusions_R())
        centre = truth[int(np.argmin(np.linalg.norm(truth - blob.centre_R_mm, axis=1)))]
        tip = (w.kinematics.fk(np.asarray(rig.world.true_joints()))
               @ np.append(w.true_guide_q_P, 1.0))[:3]
        tol = rig.config.guidance.validation.direct_accuracy_mm
        assert float(np.linalg.norm(tip - centre)) < tol, (tip, centre)
        assert rig.robot.state().mode is RobotMode.ENABLED


def test_validate_prints_fail_and_exits_non_zero(channel: str, tmp_path: Path) -> None:
    """``trusbot validate --sim`` against a tolerance the calibrations miss: the needle point is
    1 mm off the truth and the reversed-targeting tolerance is set to 0.5 mm. The table says
    FAIL with the number and the bound, report.json says so too, and the exit code is 1."""
    import json

    with StackRig(channel, tmp_path, guidance__validation__reversed_accuracy_mm=0.5) as rig:
        endpoints = rig.config.zenoh.listen + rig.config.guidance.zenoh.listen
        conn = [x for e in endpoints for x in ("--connect", e)]
        for cmd in (["robot", "enable"], ["robot", "home"]):  # the CLI commands the robot
            assert CliRunner().invoke(app, [*cmd, *conn]).exit_code == 0
        probe = rig.store_truth_probe()
        w = rig.probe_world
        w_q = np.asarray(w.true_guide_q_P) + np.array([0.0, 1.0, 0.0])
        store = rig.guidance.store
        store.save("needle", {"g_P": list(map(float, w.true_guide_g_P)), "q_P_mm": w_q.tolist(),
                              "needle_length_mm": 200.0, "probe_calibration_id": probe},
                   {"source": "test: the truth moved 1 mm", "gates": {"passed": True}})
        report = rig.config.guidance.storage_dir / "reports" / "cli"  # named, never a path
        res = CliRunner().invoke(app, ["validate", "--sim", "--experiment", "reversed",
                                       "--name", "cli", *conn])
        out = " ".join(res.output.split())
        assert res.exit_code == 1, out
        assert "validation: FAIL" in out and "reversed │ FAIL" in out, out
        assert "OUTSIDE ≤ 0.5 mm" in out, out
        rep = json.loads((report / "report.json").read_text())
        assert rep["verdict"]["overall"] == "FAIL"
