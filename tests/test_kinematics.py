"""Tests of calib.transforms and calib.kinematics (the 4-DoF TRUS robot model)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from calib.kinematics import (
    JointLimitError,
    JointLimits,
    TrusKinematics,
    TrusKinematicsParams,
    UnreachablePoseError,
)
from calib.transforms import (
    check_pose,
    homogeneous,
    hrot_x,
    hrot_y,
    hrot_z,
    invert_pose,
    pose_difference,
    rot_x,
    rot_y,
    rot_z,
    trans_z,
)

# derandomize: the examples are a fixed function of the test, so every run sees the same cases
SETTINGS = settings(max_examples=200, derandomize=True, deadline=None)

LIMITS = JointLimits.from_deg_mm((-60, 60), (-60, 60), (-180, 180), (-50, 150))

# Round-trip accuracy: FK/IK are a handful of float64 products and atan2s on values of at most
# ~200 mm, so errors are ~1e-13; 1e-9 leaves margin without hiding a real (>= 1e-6) defect.
ATOL = 1e-9


def angle(deg_lo: float, deg_hi: float) -> st.SearchStrategy[float]:
    return st.floats(math.radians(deg_lo), math.radians(deg_hi), allow_nan=False)


joints = st.tuples(
    angle(-60, 60), angle(-60, 60), angle(-180, 180), st.floats(-50, 150, allow_nan=False)
).map(lambda q: np.array(q, dtype=np.float64))

flanges = st.tuples(
    st.tuples(*[st.floats(-math.pi, math.pi, allow_nan=False)] * 3),
    st.tuples(*[st.floats(-60, 60, allow_nan=False)] * 3),
).map(lambda rt: homogeneous(Rotation.from_rotvec(rt[0]).as_matrix(), rt[1]))


def wrapped_diff(q1: NDArray[np.float64], q2: NDArray[np.float64]) -> NDArray[np.float64]:
    """|q1 - q2| per joint, angles compared modulo 2π."""
    e = np.abs(q1 - q2)
    for i in range(3):
        e[i] = abs(math.remainder(q1[i] - q2[i], 2 * math.pi))
    return e


# ---------------------------------------------------------------- transforms


def test_elementary_rotations_hand_values() -> None:
    c, s = math.cos(0.3), math.sin(0.3)
    np.testing.assert_allclose(rot_x(0.3), np.array([[1, 0, 0], [0, c, -s], [0, s, c]]), atol=1e-15)
    np.testing.assert_allclose(rot_y(0.3), np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]), atol=1e-15)
    np.testing.assert_allclose(rot_z(0.3), np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]), atol=1e-15)
    # right-handed: +90 deg about z takes x to y, about x takes y to z, about y takes z to x
    np.testing.assert_allclose(rot_z(math.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(rot_x(math.pi / 2) @ [0, 1, 0], [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(rot_y(math.pi / 2) @ [0, 0, 1], [1, 0, 0], atol=1e-15)
    for f3, f4 in ((rot_x, hrot_x), (rot_y, hrot_y), (rot_z, hrot_z)):
        np.testing.assert_array_equal(f4(0.7)[:3, :3], f3(0.7))
    np.testing.assert_array_equal(trans_z(5.0)[:3, 3], [0, 0, 5])


def test_scipy_agrees_on_elementary_rotations() -> None:
    for axis, f in (("x", rot_x), ("y", rot_y), ("z", rot_z)):
        np.testing.assert_allclose(f(0.9), Rotation.from_euler(axis, 0.9).as_matrix(), atol=1e-15)


@SETTINGS
@given(flanges, flanges)
def test_invert_and_pose_difference(T1: NDArray[np.float64], T2: NDArray[np.float64]) -> None:
    np.testing.assert_allclose(T1 @ invert_pose(T1), np.eye(4), atol=1e-12)
    dt, da = pose_difference(T1, T1)
    assert dt == 0.0
    assert da < 1e-7
    dt, da = pose_difference(T1, T2)
    assert dt == pytest.approx(float(np.linalg.norm(T1[:3, 3] - T2[:3, 3])))
    assert 0.0 <= da <= math.pi + 1e-12


def test_pose_difference_small_angle_is_accurate() -> None:
    dt, da = pose_difference(np.eye(4), hrot_z(1e-9) @ trans_z(3.0))
    assert dt == pytest.approx(3.0)
    assert da == pytest.approx(1e-9, rel=1e-6)


@pytest.mark.parametrize(
    ("T", "fragment"),
    [
        (np.eye(3), "4x4"),
        (np.full((4, 4), np.nan), "non-finite"),
        (homogeneous(np.diag([1.0, 1.0, 1.01])), "not orthonormal"),
        (homogeneous(np.diag([1.0, 1.0, -1.0])), "determinant"),
        (np.vstack([np.eye(4)[:3], [0.0, 0.0, 1.0, 1.0]]), "last row"),
        ("not a pose", "numeric"),
    ],
)
def test_check_pose_rejects(T: object, fragment: str) -> None:
    with pytest.raises(ValueError, match=fragment) as info:
        check_pose(T, "T_test")  # type: ignore[arg-type]
    assert "T_test" in str(info.value)


# ---------------------------------------------------------------- forward kinematics


def test_fk_hand_computed() -> None:
    k = TrusKinematics()
    # ry = 30 deg, d = 20 mm: the probe tip swings in the x-z plane
    T = k.fk([math.radians(30), 0.0, 0.0, 20.0])
    np.testing.assert_allclose(T[:3, 3], [10.0, 0.0, 20 * math.cos(math.radians(30))], atol=1e-12)
    np.testing.assert_allclose(T[:3, 2], [0.5, 0.0, math.cos(math.radians(30))], atol=1e-12)
    # rx = +90 deg: Rx takes z to -y
    T = k.fk([0.0, math.pi / 2, 0.0, 10.0])
    np.testing.assert_allclose(T[:3, 3], [0.0, -10.0, 0.0], atol=1e-12)
    # order of composition: Tz(d) before Rz(rz) before T_flange
    kf = TrusKinematics(TrusKinematicsParams(T_flange=homogeneous(np.eye(3), [1.0, 0.0, 0.0])))
    T = kf.fk([0.0, 0.0, math.pi / 2, 10.0])
    np.testing.assert_allclose(T[:3, 3], [0.0, 1.0, 10.0], atol=1e-12)
    np.testing.assert_allclose(T[:3, :3], rot_z(math.pi / 2), atol=1e-15)


@SETTINGS
@given(joints, flanges)
def test_fk_equals_product_and_probe_axis(q: NDArray[np.float64], Tf: NDArray[np.float64]) -> None:
    k = TrusKinematics(TrusKinematicsParams(T_flange=Tf))
    ry, rx, rz, d = q
    expected = hrot_y(ry) @ hrot_x(rx) @ trans_z(d) @ hrot_z(rz) @ Tf
    T = k.fk(q)
    np.testing.assert_allclose(T, expected, atol=1e-12)
    check_pose(T, "fk")
    origin, direction = k.probe_axis(q)
    np.testing.assert_allclose(origin, T[:3, 3], atol=1e-12)
    np.testing.assert_allclose(direction, T[:3, 2], atol=1e-12)
    assert np.linalg.norm(direction) == pytest.approx(1.0)


def test_rcm_is_fixed_with_identity_flange() -> None:
    """With T_flange = I the probe axis passes through the RCM for every q."""
    k = TrusKinematics()
    rng = np.random.default_rng(1)
    for _ in range(50):
        q = np.array([*rng.uniform(-1, 1, 3), rng.uniform(-50, 150)])
        origin, direction = k.probe_axis(q)
        np.testing.assert_allclose(np.cross(origin, direction), 0.0, atol=1e-12)
        assert float(origin @ direction) == pytest.approx(q[3])


# ---------------------------------------------------------------- Jacobian


def numeric_jacobian(k: TrusKinematics, q: NDArray[np.float64], h: float) -> NDArray[np.float64]:
    J = np.zeros((6, 4))
    R0 = k.fk(q)[:3, :3]
    for i in range(4):
        e = np.zeros(4)
        e[i] = h
        Tp, Tm = k.fk(q + e), k.fk(q - e)
        J[:3, i] = (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
        W = (Tp[:3, :3] - Tm[:3, :3]) / (2 * h) @ R0.T  # Ṙ Rᵀ = [ω]x
        J[3:, i] = [W[2, 1], W[0, 2], W[1, 0]]
    return J


@SETTINGS
@given(joints, flanges)
def test_jacobian_matches_central_differences(
    q: NDArray[np.float64], Tf: NDArray[np.float64]
) -> None:
    k = TrusKinematics(TrusKinematicsParams(T_flange=Tf))
    J = k.jacobian(q)
    assert J.shape == (6, 4)
    # central differences with h = 1e-5: truncation ~h²·|p| ≈ 2e-8 mm, rounding ~eps·|p|/h ≈ 4e-9
    Jn = numeric_jacobian(k, q, 1e-5)
    np.testing.assert_allclose(J, Jn, atol=1e-6)


def test_jacobian_known_columns_at_home() -> None:
    J = TrusKinematics().jacobian([0.0, 0.0, 0.0, 10.0])
    np.testing.assert_allclose(J[:, 3], [0, 0, 1, 0, 0, 0])  # d: along z, no rotation
    np.testing.assert_allclose(J[:, 0], [10, 0, 0, 0, 1, 0])  # ry: ω = y, v = y x (0,0,10)
    np.testing.assert_allclose(J[:, 1], [0, -10, 0, 1, 0, 0])  # rx: ω = x, v = x x (0,0,10)
    np.testing.assert_allclose(J[:, 2], [0, 0, 0, 0, 0, 1])  # rz: spin about the axis


# ---------------------------------------------------------------- inverse kinematics


@SETTINGS
@given(joints, flanges)
def test_ik_fk_round_trip(q: NDArray[np.float64], Tf: NDArray[np.float64]) -> None:
    k = TrusKinematics(TrusKinematicsParams(T_flange=Tf))
    T = k.fk(q)
    for kwargs in ({"limits": LIMITS}, {"q_ref": q}, {"q_ref": q, "limits": LIMITS}):
        q2 = k.ik(T, **kwargs)
        assert wrapped_diff(q2, q).max() < ATOL, kwargs
        assert LIMITS.contains(q2)
    # no hints: the principal branch, which reproduces the pose
    q3 = k.ik(T)
    assert abs(q3[1]) <= math.pi / 2
    dt, da = pose_difference(k.fk(q3), T)
    assert dt < ATOL
    assert da < ATOL


@SETTINGS
@given(joints)
def test_ik_other_branch_nearest_to_reference(q: NDArray[np.float64]) -> None:
    """The second Euler branch (ry+π, π-rx, rz+π) gives the same pose; q_ref selects it."""
    k = TrusKinematics()
    other = np.array([q[0] + math.pi, math.pi - q[1], q[2] + math.pi, q[3]])
    T = k.fk(q)
    np.testing.assert_allclose(k.fk(other), T, atol=1e-9)
    q2 = k.ik(T, q_ref=other)
    np.testing.assert_allclose(q2, other, atol=ATOL)


def test_ik_unwraps_towards_reference_and_limits() -> None:
    k = TrusKinematics()
    q = np.array([0.1, 0.2, math.radians(170), 30.0])
    T = k.fk(q)
    ref = np.array([0.1, 0.2, math.radians(-175), 30.0])
    q2 = k.ik(T, q_ref=ref)
    assert q2[2] == pytest.approx(math.radians(170 - 360))
    wide = JointLimits.from_deg_mm((-60, 60), (-60, 60), (180, 540), (-50, 150))
    q3 = k.ik(T, limits=wide)
    assert q3[2] == pytest.approx(math.radians(170 + 360))


def test_ik_gimbal_is_deterministic() -> None:
    k = TrusKinematics()
    for rx in (math.pi / 2, -math.pi / 2):
        q = np.array([0.3, rx, 0.2, 10.0])
        T = k.fk(q)
        # with a reference: rz kept, ry absorbs the rest -> the same joints back
        np.testing.assert_allclose(k.ik(T, q_ref=q), q, atol=ATOL)
        # without: rz = 0 and the pose is still reproduced, identically on every call
        q0 = k.ik(T)
        assert q0[2] == 0.0
        assert q0[1] == rx
        np.testing.assert_array_equal(q0, k.ik(T))
        dt, da = pose_difference(k.fk(q0), T)
        assert dt < ATOL
        assert da < ATOL


def perpendicular_offset(k: TrusKinematics, q: NDArray[np.float64]) -> NDArray[np.float64]:
    """A unit vector perpendicular to the reachable line of fk(q)'s orientation."""
    a = (k.fk(q) @ invert_pose(k.params.T_flange))[:3, 2]
    v = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
    return v / np.linalg.norm(v)


@SETTINGS
@given(joints, flanges, st.floats(0.01, 100.0))
def test_unreachable_pose_reports_distance(
    q: NDArray[np.float64], Tf: NDArray[np.float64], off: float
) -> None:
    k = TrusKinematics(TrusKinematicsParams(T_flange=Tf))
    T = k.fk(q)
    T[:3, 3] += off * perpendicular_offset(k, q)
    with pytest.raises(UnreachablePoseError, match="mm from the reachable set") as info:
        k.ik(T)
    assert info.value.distance_mm == pytest.approx(off, rel=1e-9, abs=1e-9)
    assert f"{off:.6g} mm" in str(info.value)
    assert isinstance(info.value, ValueError)


def test_slightly_off_pose_is_projected_within_tolerance() -> None:
    k = TrusKinematics()
    q = np.array([0.2, -0.3, 0.5, 40.0])
    T = k.fk(q)
    T[:3, 3] += 1e-4 * perpendicular_offset(k, q)
    np.testing.assert_allclose(k.ik(T, limits=LIMITS), q, atol=1e-9)
    with pytest.raises(UnreachablePoseError):
        k.ik(T, tol_mm=1e-5)


@pytest.mark.parametrize(
    ("q_deg_mm", "joint", "value_text", "limit_text"),
    [
        ((0, 75, 0, 10), "rx", "75.000 deg", "upper limit 60.000 deg"),
        ((-70, 10, 0, 10), "ry", "-70.000 deg", "lower limit -60.000 deg"),
        ((10, 10, 0, 200), "d", "200.000 mm", "upper limit 150.000 mm"),
        ((10, 10, 0, -60), "d", "-60.000 mm", "lower limit -50.000 mm"),
    ],
)
def test_joint_limit_error_names_joint(
    q_deg_mm: tuple[float, float, float, float], joint: str, value_text: str, limit_text: str
) -> None:
    k = TrusKinematics()
    q = [math.radians(q_deg_mm[0]), math.radians(q_deg_mm[1]), math.radians(q_deg_mm[2])]
    T = k.fk([*q, q_deg_mm[3]])
    with pytest.raises(JointLimitError) as info:
        k.ik(T, limits=LIMITS)
    msg = str(info.value)
    assert f"'{joint}'" in msg
    assert value_text in msg
    assert limit_text in msg
    assert info.value.joint == joint
    with pytest.raises(JointLimitError, match=f"'{joint}'"):
        LIMITS.check([*q, q_deg_mm[3]])


def test_ik_at_limit_boundary_is_accepted() -> None:
    k = TrusKinematics()
    q = np.array([math.radians(60), math.radians(-60), math.pi, 150.0])
    q2 = k.ik(k.fk(q), limits=LIMITS)
    assert LIMITS.contains(q2)
    assert wrapped_diff(q2, q).max() < ATOL


@pytest.mark.parametrize(
    "q",
    [
        [0.0, 0.0, float("nan"), 0.0],
        [0.0, float("inf"), 0.0, 0.0],
        [0.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 0.0, 0.0],
        [[0.0, 0.0], [0.0, 0.0]],
        "abcd",
    ],
)
def test_bad_joint_vectors_raise(q: object) -> None:
    k = TrusKinematics()
    for f in (k.fk, k.jacobian, k.probe_axis):
        with pytest.raises(ValueError, match="q"):
            f(q)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="q_ref"):
        k.ik(np.eye(4), q_ref=q)  # type: ignore[arg-type]


def test_bad_poses_raise() -> None:
    k = TrusKinematics()
    skew = np.eye(4)
    skew[0, 1] = 0.1
    with pytest.raises(ValueError, match="not orthonormal"):
        k.ik(skew)
    nan = np.eye(4)
    nan[1, 3] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        k.ik(nan)
    with pytest.raises(ValueError, match="4x4"):
        k.ik(np.eye(3))
    with pytest.raises(ValueError, match="T_flange"):
        TrusKinematicsParams(T_flange=homogeneous(np.diag([1.0, -1.0, 1.0])))
    with pytest.raises(ValueError, match="lower <= upper"):
        JointLimits(lower=(0, 0, 0, 1), upper=(1, 1, 1, 0))


def test_params_are_read_only() -> None:
    Tf = trans_z(5.0)
    p = TrusKinematicsParams(T_flange=Tf)
    Tf[2, 3] = 99.0  # the caller's array is copied
    assert p.T_flange[2, 3] == 5.0
    with pytest.raises(ValueError, match="read-only"):
        p.T_flange[0, 0] = 2.0
