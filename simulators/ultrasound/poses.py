"""Probe poses that look at a phantom in a chosen way (for tests, benches and scan plans)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from simulators.ultrasound.phantoms import PlaneRig, _unit
from simulators.ultrasound.probe import ProbeModel, make_pose


def _axis_angle(axis: NDArray[np.float64], angle: float) -> NDArray[np.float64]:
    k = _unit(axis)
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)


def image_pose_for_plane(plane: PlaneRig, depth_at_centre_mm: float, incidence_rad: float,
                         azimuth_rad: float = 0.0, lateral_mm: float = 0.0,
                         spin_rad: float = 0.0) -> NDArray[np.float64]:
    """T_W_I such that the beam meets the plane at ``incidence_rad`` (beam y_I to normal).

    azimuth_rad chooses the tilt axis in the image plane basis: 0 tilts about z_I (the line
    tilts in the image), pi/2 tilts about x_I (out of plane: the line stays level but widens).
    The plane's point ``point_W`` is imaged at I = (lateral_mm, depth_at_centre_mm, 0) mm before
    the tilt moves it along the line.  spin_rad rotates the whole view about the plane normal.
    """
    n = _unit(plane.normal_W)
    y = -n
    ref = np.array((1.0, 0.0, 0.0)) if abs(n[0]) < 0.9 else np.array((0.0, 1.0, 0.0))
    x = _unit(np.cross(ref, n))
    x = _axis_angle(n, spin_rad) @ x
    z = np.cross(x, y)
    R = np.column_stack([x, y, z])
    tilt_axis_I = np.array((np.sin(azimuth_rad), 0.0, np.cos(azimuth_rad)))
    R = R @ _axis_angle(tilt_axis_I, incidence_rad)
    q = np.asarray(plane.point_W, dtype=np.float64)
    o = q - R @ np.array((lateral_mm, depth_at_centre_mm, 0.0))
    return make_pose(R, o)


def probe_pose_for_plane(probe: ProbeModel, plane: PlaneRig, depth_at_centre_mm: float,
                         incidence_rad: float, azimuth_rad: float = 0.0, lateral_mm: float = 0.0,
                         spin_rad: float = 0.0) -> NDArray[np.float64]:
    """T_W_P = T_W_I · T_P_I^-1 for :func:`image_pose_for_plane`."""
    T_W_I = image_pose_for_plane(plane, depth_at_centre_mm, incidence_rad, azimuth_rad,
                                 lateral_mm, spin_rad)
    return T_W_I @ np.linalg.inv(probe.T_P_I)


def image_pose_for_point(target_W: tuple[float, float, float], target_I: tuple[float, float],
                         R_W_I: NDArray[np.float64]) -> NDArray[np.float64]:
    """T_W_I with rotation R_W_I that images ``target_W`` at I = (x, y, 0) mm."""
    R = np.asarray(R_W_I, dtype=np.float64)
    o = np.asarray(target_W) - R @ np.array((target_I[0], target_I[1], 0.0))
    return make_pose(R, o)
