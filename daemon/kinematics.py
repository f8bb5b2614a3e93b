"""The robot model of a configuration (both services build the same one)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from calib.kinematics import TrusKinematics, TrusKinematicsParams
from daemon.config import RobotConfig


def kinematics_from_config(config: RobotConfig) -> TrusKinematics:
    """``T_R_P(q) = Ry(ry)·Rx(rx)·Tz(d)·Rz(rz)·T_flange`` with T_flange from ``[kinematics]``."""
    k = config.kinematics
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", k.flange_rotation_deg, degrees=True).as_matrix()
    T[:3, 3] = k.flange_translation_mm
    return TrusKinematics(TrusKinematicsParams(T_flange=T))
