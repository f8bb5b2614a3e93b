"""``trusbot up --sim --demo``'s script (client/demo.py), the README's first command, run
against the whole simulated stack in this process: the TRUS robot's calibrate -> scan ->
target, and the fixed-probe arm's hand-eye self-calibration; judged on what the services
stored and on the simulators' truth."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from calib.validation import segment_blobs
from client.demo import run_demo
from daemon.handeye_files import HandEyeCalibration
from drivers.volume_io import read_volume
from protocol.messages import RobotMode
from tests.arm6_rig import Arm6Rig
from tests.robot_rig import wait_for
from tests.stack_rig import StackRig

pytestmark = [pytest.mark.slow, pytest.mark.timeout(400)]


def test_trus_demo_calibrates_scans_and_targets(channel: str, tmp_path: Path) -> None:
    with StackRig(channel, tmp_path) as rig:
        wait_for(lambda: rig.robot.state().mode is RobotMode.DISABLED, what="start-up")
        assert run_demo(rig.config) == 0
        store = rig.guidance.store
        assert set(store.active_ids()) >= {"probe", "needle"}
        probe = store.load("probe", None)["result"]
        truth = rig.probe_world.probe
        # the demo's 16-pose calibration: the offset within 1 mm of the simulated truth
        offset = np.asarray(probe["T_P_I"])[:3, 3]
        assert np.linalg.norm(offset - truth.T_P_I[:3, 3]) < 1.0
        scans = list((Path(rig.config.guidance.storage_dir) / "scans").glob("scan-*.nrrd"))
        assert len(scans) == 1
        st = rig.robot.state()
        assert st.mode is RobotMode.DISABLED and not st.interlocks.needle_inserted
        # does the needle reach the target? The demo aimed the tip at the scan's most
        # conspicuous inclusion: that inclusion is a true one, and the TRUE guide's tip (the
        # robot still where the demo left it) is on it
        blobs = sorted(segment_blobs(read_volume(scans[0]), 6), key=lambda b: -abs(b.contrast))
        target = np.asarray(blobs[0].centre_R_mm)
        w = rig.probe_world
        truth_in = np.asarray(w.true_inclusions_R())
        assert float(np.min(np.linalg.norm(truth_in - target, axis=1))) < 2.0
        tip = w.kinematics.fk(np.asarray(rig.world.true_joints())) @ np.append(
            w.true_guide_q_P, 1.0)
        # needle calibration (≤1.5°, ≤1 mm, tests/test_scan_target_jobs.py) + position tolerance
        assert float(np.linalg.norm(tip[:3] - target)) < 2.5


def test_arm_demo_calibrates_the_fixed_probe(tmp_path: Path) -> None:
    with Arm6Rig(f"demo{os.getpid()}", tmp_path) as rig:
        wait_for(lambda: rig.robot.state().mode is RobotMode.DISABLED, what="start-up")
        assert run_demo(rig.config) == 0
        store = rig.guidance.store
        assert "handeye" in store.active_ids()
        cal = HandEyeCalibration.model_validate(store.load("handeye", None)["result"])
        e = cal.params().vector() - rig.probe_world.truth_params(rig.config.guidance.grabber
                                                                 .depth_mm).vector()
        std = np.array([cal.parameters[n].std for n in ("x_O0", "y_O0", "z_O0")])
        # as tests/test_calibrate_handeye_job.py: 3 mm or 4σ of the fit's own covariance
        assert float(np.max(np.abs(e[:3]))) < max(3.0, 4.0 * float(np.max(std))), (e, std)
        assert rig.robot.state().mode is RobotMode.DISABLED
