"""The robot model of a configuration (both services build the same one).

Two models, chosen by ``[kinematics] model`` (DESIGN.md: the robot model is configuration):

* ``trus4`` (default): the TRUS robot, ``T_R_P(q) = Ry(ry)·Rx(rx)·Tz(d)·Rz(rz)·T_flange``
  (:class:`calib.kinematics.TrusKinematics`), 4 joints;
* ``arm6``: a 6-DoF serial arm holding an instrument rod along ``k_6``
  (:class:`calib.arm6.Arm6`, Vitrani & Morel's fixed-probe system), 6 joints; its tool pose is
  the end effector ``T_0_6``.

The robot service sees either through :class:`RobotModel`: the number of joints, ``fk`` (the
tool pose in the base frame R, 4x4 mm) and ``ik`` within box limits. Both raise the errors of
:mod:`calib.kinematics` (:class:`~calib.kinematics.UnreachablePoseError`, and for the TRUS
robot :class:`~calib.kinematics.JointLimitError`), which the service turns into ``out of
limits``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from calib.arm6 import UR5_DH, Arm6, DHParams, UnreachableError
from calib.kinematics import (
    JointLimits,
    TrusKinematics,
    TrusKinematicsParams,
    UnreachablePoseError,
)
from config.models import RobotConfig

__all__ = [
    "ARM_DH",
    "Arm6Model",
    "ArmPoseUnreachableError",
    "RobotModel",
    "TrusModel",
    "arm6_from_config",
    "kinematics_from_config",
    "robot_model_from_config",
]

FloatArray = NDArray[np.float64]

ARM_DH: dict[str, DHParams] = {"UR5": UR5_DH}
"""6-DoF arm DH tables by the name of ``[kinematics] arm``."""


@runtime_checkable
class RobotModel(Protocol):
    """What the robot service needs of a robot model (joints in rad / mm, poses 4x4 mm)."""

    name: str
    n_joints: int
    tool_frame: str
    """The frame ``fk`` returns the pose of: ``P`` (TRUS probe) or ``6`` (arm end effector)."""

    def fk(self, q: ArrayLike) -> FloatArray:
        """The tool pose in the base frame R for joints ``q`` (n_joints,)."""
        ...

    def ik(self, T: ArrayLike, q_ref: ArrayLike | None, lower: Sequence[float],
           upper: Sequence[float]) -> FloatArray:
        """Joints within ``[lower, upper]`` (n_joints each) with ``fk(q) = T``, near ``q_ref``.

        Raises :class:`~calib.kinematics.UnreachablePoseError` or
        :class:`~calib.kinematics.JointLimitError`; ValueError for a malformed pose."""
        ...


def kinematics_from_config(config: RobotConfig) -> TrusKinematics:
    """``T_R_P(q) = Ry(ry)·Rx(rx)·Tz(d)·Rz(rz)·T_flange`` with T_flange from ``[kinematics]``
    (the TRUS model, used by the TRUS jobs; :func:`robot_model_from_config` gives the model of
    any configuration)."""
    k = config.kinematics
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", k.flange_rotation_deg, degrees=True).as_matrix()
    T[:3, 3] = k.flange_translation_mm
    return TrusKinematics(TrusKinematicsParams(T_flange=T))


class TrusModel:
    """:class:`RobotModel` of the 4-DoF TRUS robot (tool: the probe frame P)."""

    name = "trus4"
    n_joints = 4
    tool_frame = "P"

    def __init__(self, kinematics: TrusKinematics) -> None:
        self.kinematics = kinematics

    def fk(self, q: ArrayLike) -> FloatArray:
        return self.kinematics.fk(q)

    def ik(self, T: ArrayLike, q_ref: ArrayLike | None, lower: Sequence[float],
           upper: Sequence[float]) -> FloatArray:
        limits = JointLimits(lower=tuple(lower), upper=tuple(upper))  # type: ignore[arg-type]
        return self.kinematics.ik(np.asarray(T), q_ref=q_ref, limits=limits)


def arm6_from_config(config: RobotConfig) -> Arm6:
    """The configured 6-DoF arm: DH table ``[kinematics] arm``, joint limits from
    ``[[joints]]`` (rad), instrument tip ``tip_offset_mm`` along ``k_6``."""
    k = config.kinematics
    if k.model != "arm6":
        raise ValueError(f"kinematics model is {k.model!r}, not 'arm6'")
    dh = ARM_DH[k.arm]
    lo = tuple(j.lower for j in config.joints)
    hi = tuple(j.upper for j in config.joints)
    dh6 = DHParams(dh.d_mm, dh.a_mm, dh.alpha_rad, dh.theta_offset_rad, lo, hi, dh.name)
    return Arm6(dh6, tip_offset_mm=k.tip_offset_mm)


class ArmPoseUnreachableError(UnreachablePoseError):
    """The arm's IK left ``distance_mm`` (and an angle) from the pose: the arm's own message."""

    def __init__(self, exc: UnreachableError, tol_mm: float) -> None:
        self.distance_mm = exc.pos_err_mm
        self.tol_mm = tol_mm
        ValueError.__init__(self, str(exc))


class Arm6Model:
    """:class:`RobotModel` of a 6-DoF arm (tool: the end-effector frame 6, ``T_0_6``)."""

    name = "arm6"
    n_joints = 6
    tool_frame = "6"

    def __init__(self, arm: Arm6, tol_mm: float = 1e-3, tol_rad: float = 1e-6) -> None:
        self.arm = arm
        self._tol_mm = tol_mm
        self._tol_rad = tol_rad

    def fk(self, q: ArrayLike) -> FloatArray:
        return self.arm.fk(q)

    def ik(self, T: ArrayLike, q_ref: ArrayLike | None, lower: Sequence[float],
           upper: Sequence[float]) -> FloatArray:
        lo, hi = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
        dh = self.arm.dh
        arm = Arm6(DHParams(dh.d_mm, dh.a_mm, dh.alpha_rad, dh.theta_offset_rad,
                            tuple(np.maximum(lo, dh.lower_rad)),
                            tuple(np.minimum(hi, dh.upper_rad)), dh.name),
                   tip_offset_mm=self.arm.tip_offset_mm)
        try:
            q = arm.ik(T, q_ref, tol_mm=self._tol_mm, tol_rad=self._tol_rad)
        except UnreachableError as exc:
            raise ArmPoseUnreachableError(exc, self._tol_mm) from None
        return q  # within the limits: the IK projects every iterate onto them


def robot_model_from_config(config: RobotConfig) -> TrusModel | Arm6Model:
    """The :class:`RobotModel` of ``[kinematics] model``."""
    if config.kinematics.model == "arm6":
        return Arm6Model(arm6_from_config(config))
    return TrusModel(kinematics_from_config(config))
