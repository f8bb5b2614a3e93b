"""The fixed-probe system's pieces without services: the ``arm6`` configuration, the robot
model protocol both robots satisfy, and the simulated fixed probe (rod blob, gain, depth)."""

from __future__ import annotations

import math
import tomllib
from types import SimpleNamespace

import numpy as np
import pytest

from calib.blobs import detect_blob
from calib.handeye import HandEyeParams, predict
from calib.kinematics import JointLimitError, TrusKinematics, UnreachablePoseError
from config.kinematics import (
    Arm6Model,
    RobotModel,
    TrusModel,
    arm6_from_config,
    robot_model_from_config,
)
from config.models import ConfigError, RobotConfig, default_sim_config, parse_config
from daemon.guidance.handeye_job import nominal_params, region_px, start_handeye_job
from protocol.errors import WrongStateError
from protocol.messages import CalibrateHandEyeRequest
from simulators.fixed_probe_world import (
    TRUE_DISPLAY_ROWS,
    SimFixedProbeWorld,
    fixed_probe_world_from_config,
)
from tests.arm6_rig import ARM6_TOML

HOME = np.radians([0.0, -90.0, 90.0, -90.0, -90.0, 0.0])


def _arm6_data() -> dict[str, object]:
    return tomllib.loads(ARM6_TOML.read_text())


def _cfg() -> RobotConfig:
    return parse_config(_arm6_data(), str(ARM6_TOML))


def test_sim_arm6_config_loads() -> None:
    cfg = _cfg()
    assert cfg.kinematics.model == "arm6" and len(cfg.joints) == 6
    assert [j.home_position for j in cfg.joints] == [0, -90, 90, -90, -90, 0]
    assert cfg.guidance.handeye.n_fit == 20 and cfg.guidance.handeye.n_validation == 5


def test_arm6_needs_six_rotary_joints() -> None:
    data = _arm6_data()
    data["joints"] = data["joints"][:5]  # type: ignore[index]
    with pytest.raises(ConfigError, match=r"arm6.*6 rotary joints"):
        parse_config(data, "x.toml")


def test_bad_handeye_region_names_the_field() -> None:
    data = _arm6_data()
    data["guidance"]["handeye"]["region_depth_fraction"] = [0.8, 0.2]  # type: ignore[index]
    with pytest.raises(ConfigError, match=r"guidance\.handeye"):
        parse_config(data, "x.toml")


def test_both_models_satisfy_the_protocol() -> None:
    trus = robot_model_from_config(default_sim_config())
    arm = robot_model_from_config(_cfg())
    assert isinstance(trus, TrusModel) and isinstance(arm, Arm6Model)
    assert isinstance(trus, RobotModel) and isinstance(arm, RobotModel)
    assert (trus.n_joints, arm.n_joints) == (4, 6)
    # the TRUS model is unchanged: the same pose as calib.kinematics
    q4 = np.array([0.1, -0.05, 0.3, 12.0])
    assert np.allclose(trus.fk(q4), TrusKinematics().fk(q4))


def test_arm6_model_ik_round_trip_within_limits() -> None:
    cfg = _cfg()
    model = robot_model_from_config(cfg)
    q = HOME + np.radians([10.0, 5.0, -8.0, 12.0, -6.0, 30.0])
    lo = [j.lower for j in cfg.joints]
    hi = [j.upper for j in cfg.joints]
    q2 = model.ik(model.fk(q), HOME, lo, hi)
    assert np.allclose(model.fk(q2), model.fk(q), atol=1e-6)
    assert all(lo[i] <= q2[i] <= hi[i] for i in range(6))


def test_arm6_model_unreachable_is_an_unreachable_pose() -> None:
    cfg = _cfg()
    model = robot_model_from_config(cfg)
    T = np.eye(4)
    T[:3, 3] = (3000.0, 0.0, 0.0)  # far beyond the ~850 mm reach
    with pytest.raises(UnreachablePoseError, match="6-DoF arm"):
        model.ik(T, HOME, [j.lower for j in cfg.joints], [j.upper for j in cfg.joints])


def test_trus_model_limits_still_name_the_joint() -> None:
    model = robot_model_from_config(default_sim_config())
    T = TrusKinematics().fk([0.0, 0.0, 0.0, 200.0])
    with pytest.raises(JointLimitError, match="'d'"):
        model.ik(T, None, (-1.0, -1.0, -1.0, 0.0), (1.0, 1.0, 1.0, 100.0))


def _world(depth: float = 80.0, gain: float = 0.0) -> SimFixedProbeWorld:
    w = fixed_probe_world_from_config(_cfg())
    w.depth_mm, w.gain_db = depth, gain
    return w


def test_world_truth_is_the_model_of_the_rod_crossing() -> None:
    """The rendered truth blob is eq. 1-3 at the world's true parameters (frames agree)."""
    w = _world()
    arm = arm6_from_config(_cfg())
    for dq in ([0, 0, 0, 0, 0, 0], [0.8, -0.5, 0.6, 2, -2, 40], [-6, 4, -2, -9, 7, -30]):
        q = HOME + np.radians(dq)
        w.set_true_joints(q)
        blob = next(iter(w.render_truth().blobs), None)  # in view or not
        assert blob is not None
        assert np.allclose(predict(w.truth_params(), arm.fk(q)), blob.centre_px, atol=1e-9)


def test_true_scales_differ_from_the_nominal() -> None:
    w = _world()
    truth = w.truth_params(80.0)
    nominal = nominal_params(_cfg(), 80.0)
    assert truth.ky_px_per_mm == pytest.approx(TRUE_DISPLAY_ROWS / 80.0, rel=1e-12)
    assert nominal.ky_px_per_mm == pytest.approx(500.0 / 80.0, rel=1e-12)


@pytest.mark.parametrize("dq_deg", [[0, 0, 0, 0, 0, 0], [0.8, -0.5, 0.6, 2, -2, 40]])
def test_gain_changes_blob_size_not_centroid(dq_deg: list[float]) -> None:
    w = _world()
    w.set_true_joints(HOME + np.radians(dq_deg))
    img0, _, _ = w.render(0.0)
    w.gain_db = 20.0
    img20, _, _ = w.render(0.0)
    d0, d20 = detect_blob(img0), detect_blob(img20)
    assert d0 is not None and d20 is not None
    assert d20.area_px > 1.1 * d0.area_px  # the job test: > 1.2x on average over 25 poses
    assert math.dist(d0.centroid_px, d20.centroid_px) < 1.0
    true = w.render_truth().blob
    assert true is not None
    assert math.dist(d20.centroid_px, true.centre_px) < 1.5


def test_depth_halved_doubles_the_scales_about_the_pixel_origin() -> None:
    w = _world()
    p80, p40 = w.truth_params(80.0), w.truth_params(40.0)
    assert p40.kx_px_per_mm / p80.kx_px_per_mm == pytest.approx(2.0, rel=1e-12)
    assert p40.ky_px_per_mm / p80.ky_px_per_mm == pytest.approx(2.0, rel=1e-12)
    assert np.allclose(p40.r_xyz_rad, p80.r_xyz_rad)  # the probe did not move
    w.set_true_joints(HOME)
    blob80 = w.render_truth().blobs[0]
    w.depth_mm = 40.0
    blob40 = w.render_truth().blobs[0]  # deeper than the 40 mm field: out of view, still true
    o_px = w.probe.isocenter_px
    # the picture scales by 2 about the isocenter O
    assert np.allclose(np.subtract(blob40.centre_px, o_px),
                       2.0 * np.subtract(blob80.centre_px, o_px))


def test_region_and_nominal_are_consistent() -> None:
    cfg = _cfg()
    u0, v0, u1, v1 = region_px(cfg, 80.0)
    assert u0 < u1 and v0 < v1
    assert isinstance(nominal_params(cfg, 80.0), HandEyeParams)


def test_trus_system_refuses_calibrate_handeye() -> None:
    svc = SimpleNamespace(config=default_sim_config())
    with pytest.raises(WrongStateError, match="arm6"):
        start_handeye_job(svc, CalibrateHandEyeRequest())
