"""Targeting IK: the guide line through the target, refusals, interlock predicate."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from calib.kinematics import JointLimitError, JointLimits, TrusKinematics
from calib.needle import NeedleGuideCalibration
from calib.targeting import UnreachableTargetError, moves_guide, solve_targeting

KIN = TrusKinematics()
G = np.array([0.05, 0.0, 1.0]) / np.linalg.norm([0.05, 0.0, 1.0])
GUIDE = NeedleGuideCalibration(G, np.array([25.0, 0.5, 110.0]), 200.0)
LIMITS = JointLimits.from_deg_mm((-45, 45), (-45, 45), (-120, 120), (-40, 60))


def _dist_to_line(sol_q: np.ndarray, target: np.ndarray) -> float:
    qR, gR = GUIDE.line_R(KIN.fk(sol_q))
    v = target - qR
    return float(np.linalg.norm(v - (v @ gR) * gR))


@settings(max_examples=40, deadline=None)
@given(st.floats(-15, 15), st.floats(-15, 15), st.floats(-15, 15))
def test_line_through_target(dx: float, dy: float, dz: float) -> None:
    target = np.array([40.0 + dx, dy, 60.0 + dz])
    q0 = np.array([0.05, -0.02, 0.1, 2.0])
    sol = solve_targeting(target, GUIDE, KIN, q0, limits=LIMITS, needle_length_mm=200.0)
    assert _dist_to_line(sol.q, target) < 1e-6  # checked with FK, not the solver's residual
    assert LIMITS.contains(sol.q)
    # insertion depth: the tip of the needle inserted that deep is at the target
    qR, gR = GUIDE.line_R(KIN.fk(sol.q))
    tip = qR + (sol.s_target_mm) * gR
    np.testing.assert_allclose(tip, target, atol=1e-6)
    assert sol.insertion_depth_mm == pytest.approx(200.0 - sol.retract_from_full_mm)


def test_minimum_motion_choice_stays_near_current() -> None:
    target = np.array([45.0, 3.0, 55.0])
    far = solve_targeting(target, GUIDE, KIN, np.array([0.0, 0.0, 1.5, 20.0]))
    near = solve_targeting(target, GUIDE, KIN, np.array([0.0, 0.0, 0.0, 0.0]))
    assert abs(far.q[2] - 1.5) < abs(near.q[2] - 1.5)
    # a target already on the line needs no motion
    q0 = np.array([0.1, 0.05, -0.2, 3.0])
    qR, gR = GUIDE.line_R(KIN.fk(q0))
    sol = solve_targeting(qR - 30.0 * gR, GUIDE, KIN, q0)
    assert sol.motion_cost < 1e-6


def test_tip_mode_puts_the_needle_point_on_target() -> None:
    target = np.array([42.0, -4.0, 70.0])
    sol = solve_targeting(target, GUIDE, KIN, np.zeros(4), mode="tip", needle_length_mm=180.0)
    T = KIN.fk(sol.q)
    np.testing.assert_allclose(T[:3, :3] @ GUIDE.tip_P(180.0) + T[:3, 3], target, atol=1e-6)
    assert sol.retract_from_full_mm == pytest.approx(0.0, abs=1e-6)


def test_unreachable_target_quotes_distance() -> None:
    guide = NeedleGuideCalibration(np.array([0.0, 0.0, 1.0]), np.array([25.0, 0.0, 110.0]))
    # every guide line is 25 mm from the probe axis, hence >= 25 mm from the RCM
    with pytest.raises(UnreachableTargetError) as ei:
        solve_targeting(np.zeros(3), guide, KIN, np.zeros(4))
    assert ei.value.distance_mm == pytest.approx(25.0, abs=1e-3)
    assert "mm" in str(ei.value)


def test_target_beyond_needle_reach_refused() -> None:
    with pytest.raises(UnreachableTargetError, match="too short"):
        solve_targeting(np.array([40.0, 0.0, 60.0]), GUIDE, KIN, np.zeros(4),
                        needle_length_mm=100.0)


def test_joint_limit_violation_names_joint() -> None:
    tight = JointLimits.from_deg_mm((-5, 5), (-5, 5), (-10, 10), (-5, 5))
    with pytest.raises(JointLimitError) as ei:
        solve_targeting(np.array([20.0, 30.0, 60.0]), GUIDE, KIN, np.zeros(4), limits=tight)
    assert ei.value.joint in ("ry", "rx", "rz", "d")
    assert ei.value.joint in str(ei.value)


def test_moves_guide_predicate() -> None:
    q = np.array([0.1, 0.0, 0.2, 5.0])
    assert not moves_guide(KIN, q, q.copy())
    for i, dq in enumerate((0.01, 0.01, 0.01, 0.5)):
        q2 = q.copy()
        q2[i] += dq
        assert moves_guide(KIN, q, q2), i
        assert moves_guide(KIN, q, q2, guide=GUIDE), i
