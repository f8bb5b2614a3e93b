"""Small pure helpers for rigid transforms (DESIGN.md "Conventions").

Units are millimetres and radians. A pose is a 4x4 float64 homogeneous matrix ``T_a_b`` that
maps coordinates in frame ``b`` to frame ``a`` (the pose of ``b`` in ``a``), so poses compose
as ``T_a_c = T_a_b @ T_b_c``.

The elementary rotations are written out in closed form (they are called in inner loops of the
kinematics and their sign conventions are the thing a reader wants to see); scipy's
:class:`scipy.spatial.transform.Rotation` is used where it adds something, namely the robust
rotation angle of :func:`pose_difference` (matrix -> quaternion, accurate near zero where
``arccos((tr R - 1) / 2)`` is not).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

__all__ = [
    "ORTHONORMAL_TOL",
    "check_pose",
    "check_rotation",
    "homogeneous",
    "hrot_x",
    "hrot_y",
    "hrot_z",
    "invert_pose",
    "pose_difference",
    "rot_x",
    "rot_y",
    "rot_z",
    "trans",
    "trans_x",
    "trans_y",
    "trans_z",
]

FloatArray = NDArray[np.float64]

ORTHONORMAL_TOL = 1e-6
"""Tolerance of :func:`check_rotation` on ``max|RᵀR - I|`` and ``|det R - 1|``."""

_LAST_ROW = np.array([0.0, 0.0, 0.0, 1.0])
_LAST_ROW_TOL = 1e-9


def _fmt(a: ArrayLike) -> str:
    return np.array2string(np.asarray(a), precision=6, separator=", ", max_line_width=200)


def rot_x(a: float) -> FloatArray:
    """3x3 rotation by ``a`` rad about x: ``[[1,0,0],[0,c,-s],[0,s,c]]``."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> FloatArray:
    """3x3 rotation by ``a`` rad about y: ``[[c,0,s],[0,1,0],[-s,0,c]]``."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> FloatArray:
    """3x3 rotation by ``a`` rad about z: ``[[c,-s,0],[s,c,0],[0,0,1]]``."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def homogeneous(R: ArrayLike, t: ArrayLike = (0.0, 0.0, 0.0)) -> FloatArray:
    """4x4 pose ``[[R, t], [0, 0, 0, 1]]`` from a 3x3 rotation and a translation (mm).

    Only shapes are checked here; use :func:`check_pose` for orthonormality.
    """
    Ra = np.asarray(R, dtype=np.float64)
    ta = np.asarray(t, dtype=np.float64)
    if Ra.shape != (3, 3):
        raise ValueError(f"homogeneous: R must be 3x3, got shape {Ra.shape}: {_fmt(Ra)}")
    if ta.shape != (3,):
        raise ValueError(f"homogeneous: t must have 3 elements, got shape {ta.shape}: {_fmt(ta)}")
    T = np.eye(4)
    T[:3, :3] = Ra
    T[:3, 3] = ta
    return T


def hrot_x(a: float) -> FloatArray:
    """4x4 rotation by ``a`` rad about x."""
    return homogeneous(rot_x(a))


def hrot_y(a: float) -> FloatArray:
    """4x4 rotation by ``a`` rad about y."""
    return homogeneous(rot_y(a))


def hrot_z(a: float) -> FloatArray:
    """4x4 rotation by ``a`` rad about z."""
    return homogeneous(rot_z(a))


def trans(t: ArrayLike) -> FloatArray:
    """4x4 pure translation by the 3-vector ``t`` (mm)."""
    return homogeneous(np.eye(3), t)


def trans_x(d: float) -> FloatArray:
    """4x4 pure translation by ``d`` mm along x."""
    return trans((d, 0.0, 0.0))


def trans_y(d: float) -> FloatArray:
    """4x4 pure translation by ``d`` mm along y."""
    return trans((0.0, d, 0.0))


def trans_z(d: float) -> FloatArray:
    """4x4 pure translation by ``d`` mm along z."""
    return trans((0.0, 0.0, d))


def check_rotation(R: ArrayLike, name: str = "R", tol: float = ORTHONORMAL_TOL) -> FloatArray:
    """Return ``R`` as a float64 3x3 array after checking it is a proper rotation.

    Raises ``ValueError`` (quoting ``name`` and the value) if the shape is not 3x3, an entry is
    not finite, ``max|RᵀR - I| > tol`` or ``|det R - 1| > tol`` (a reflection has det -1).
    """
    Ra = np.array(R, dtype=np.float64)
    if Ra.shape != (3, 3):
        raise ValueError(f"{name}: rotation must be 3x3, got shape {Ra.shape}: {_fmt(Ra)}")
    if not np.all(np.isfinite(Ra)):
        raise ValueError(f"{name}: rotation has non-finite entries: {_fmt(Ra)}")
    ortho_err = float(np.max(np.abs(Ra.T @ Ra - np.eye(3))))
    if ortho_err > tol:
        raise ValueError(
            f"{name}: rotation is not orthonormal (max|RᵀR - I| = {ortho_err:.3g} > {tol:g}): "
            f"{_fmt(Ra)}"
        )
    det = float(np.linalg.det(Ra))
    if abs(det - 1.0) > tol:
        raise ValueError(
            f"{name}: rotation determinant is {det:.9g}, not 1 (a reflection?): {_fmt(Ra)}"
        )
    return Ra


def check_pose(T: ArrayLike, name: str = "T", tol: float = ORTHONORMAL_TOL) -> FloatArray:
    """Return ``T`` as a new float64 4x4 array after checking it is a rigid pose.

    Raises ``ValueError`` quoting ``name`` and the offending value if: the shape is not 4x4; an
    entry is not finite; the rotation block is not orthonormal with det 1 within ``tol``
    (see :func:`check_rotation`); or the last row is not ``[0, 0, 0, 1]`` (within 1e-9).
    """
    try:
        Ta = np.array(T, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: pose is not a numeric 4x4 array: {T!r}") from exc
    if Ta.shape != (4, 4):
        raise ValueError(f"{name}: pose must be 4x4, got shape {Ta.shape}: {_fmt(Ta)}")
    if not np.all(np.isfinite(Ta)):
        raise ValueError(f"{name}: pose has non-finite entries: {_fmt(Ta)}")
    if float(np.max(np.abs(Ta[3] - _LAST_ROW))) > _LAST_ROW_TOL:
        raise ValueError(f"{name}: last row of pose must be [0, 0, 0, 1], got {_fmt(Ta[3])}")
    check_rotation(Ta[:3, :3], f"{name}", tol)
    return Ta


def invert_pose(T: ArrayLike) -> FloatArray:
    """Inverse of a rigid pose: ``T_b_a`` from ``T_a_b`` (``[[Rᵀ, -Rᵀt], [0, 1]]``)."""
    Ta = check_pose(T, "invert_pose(T)")
    R = Ta[:3, :3]
    t = Ta[:3, 3]
    Ti = np.eye(4)
    Ti[:3, :3] = R.T
    Ti[:3, 3] = -R.T @ t
    return Ti


def pose_difference(T_a: ArrayLike, T_b: ArrayLike) -> tuple[float, float]:
    """Distance between two poses of the same frame: ``(translation mm, rotation angle rad)``.

    The translation is ``|t_a - t_b|``; the angle is that of the relative rotation ``R_aᵀ R_b``
    in ``[0, π]`` (computed through a quaternion, accurate for small angles).
    """
    Ta = check_pose(T_a, "T_a")
    Tb = check_pose(T_b, "T_b")
    dt = float(np.linalg.norm(Ta[:3, 3] - Tb[:3, 3]))
    dR = Ta[:3, :3].T @ Tb[:3, :3]
    angle = float(Rotation.from_matrix(dR).magnitude())
    return dt, angle
