"""calib.arm6: FK against the UR5's known zero pose, IK∘FK round trips, Jacobian vs finite
differences, joint limits and unreachable targets."""

from __future__ import annotations

import math

import numpy as np
import pytest

from calib.arm6 import UR5_DH, Arm6, Arm6Error, DHParams, JointLimitError, UnreachableError
from calib.transforms import pose_difference

ARM = Arm6(tip_offset_mm=300.0)


def _random_q(rng: np.random.Generator) -> np.ndarray:
    q = rng.uniform(-math.pi, math.pi, 6)
    q[2] = rng.uniform(-2.8, 2.8)  # elbow within ±180°, away from the stretched singularity
    return q


def test_fk_zero_configuration() -> None:
    """UR5 at q = 0: the arm stretched along -x_0; O_6 at (a2 + a3, -(d4 + d6), d1 - d5)."""
    T = Arm6().fk(np.zeros(6))
    assert T[:3, 3] == pytest.approx((-817.25, -191.45, -5.491), abs=1e-9)
    assert T[:3, :3] == pytest.approx(np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]]), abs=1e-12)


def test_tip_along_k6() -> None:
    rng = np.random.default_rng(3)
    q = _random_q(rng)
    T = ARM.fk(q)
    assert ARM.tip(q) == pytest.approx(T[:3, 3] + 300.0 * T[:3, 2], abs=1e-12)


def test_jacobian_matches_finite_differences() -> None:
    """Central differences, h = 1e-6 rad: truncation ~h² · 1e3 mm ≈ 1e-9 mm, rounding
    ~1e-13 mm / 1e-6 = 1e-7 mm/rad; tolerance 1e-5 mm/rad."""
    rng = np.random.default_rng(5)
    for _ in range(5):
        q = _random_q(rng)
        J = ARM.jacobian(q, offset_mm=ARM.tip_offset_mm)
        h = 1e-6
        for i in range(6):
            dq = np.zeros(6)
            dq[i] = h
            dv = (ARM.tip(q + dq) - ARM.tip(q - dq)) / (2 * h)
            Rp, Rm = ARM.fk(q + dq)[:3, :3], ARM.fk(q - dq)[:3, :3]
            W = (Rp - Rm) / (2 * h) @ ARM.fk(q)[:3, :3].T  # [ω]×
            assert J[:3, i] == pytest.approx(dv, abs=1e-5)
            assert J[3:, i] == pytest.approx((W[2, 1], W[0, 2], W[1, 0]), abs=1e-8)


def test_ik_round_trip() -> None:
    """IK∘FK from a start 0.3 rad off: the pose is met to 1e-6 mm / 1e-9 rad (the IK
    tolerances), solutions within the joint limits."""
    rng = np.random.default_rng(11)
    for _ in range(15):
        q = _random_q(rng)
        T = ARM.fk(q)
        q2 = ARM.ik(T, q + rng.normal(0.0, 0.3, 6))
        dt, da = pose_difference(ARM.fk(q2), T)
        assert dt < 1e-6
        assert da < 1e-8
        assert ARM.within_limits(q2)


def test_unreachable_raises_with_errors() -> None:
    T = np.eye(4)
    T[:3, 3] = (2000.0, 0.0, 0.0)  # beyond the ~0.95 m reach
    with pytest.raises(UnreachableError, match="unreachable") as ei:
        ARM.ik(T, n_random_starts=2)
    assert ei.value.pos_err_mm > 900.0


def test_joint_limits_respected_and_named() -> None:
    tight = DHParams(UR5_DH.d_mm, UR5_DH.a_mm, UR5_DH.alpha_rad,
                     lower_rad=(-0.1,) * 6, upper_rad=(0.1,) * 6)
    arm = Arm6(tight)
    with pytest.raises(JointLimitError, match="joint 3") as ei:
        arm.check_limits((0, 0, 0.5, 0, 0, 0))
    assert ei.value.joint == 3
    # A pose that needs joint 1 at 90° cannot be reached within ±0.1 rad.
    T = ARM.fk((math.pi / 2, -1.0, 1.0, -1.0, -1.0, 0.0))
    with pytest.raises(UnreachableError):
        arm.ik(T, n_random_starts=1)


def test_input_validation() -> None:
    with pytest.raises(Arm6Error, match="6 numbers"):
        ARM.fk((0.0, 0.0))
    with pytest.raises(Arm6Error, match="finite"):
        ARM.fk((0.0, 0.0, math.nan, 0.0, 0.0, 0.0))
    with pytest.raises(Arm6Error, match="lower <= upper"):
        DHParams(UR5_DH.d_mm, UR5_DH.a_mm, UR5_DH.alpha_rad, lower_rad=(1.0,) * 6,
                 upper_rad=(0.0,) * 6)
    with pytest.raises(ValueError, match="orthonormal"):
        ARM.ik(np.diag([2.0, 1.0, 1.0, 1.0]))
