"""Ground-truth model of a linear (sagittal) TRUS array and its video frame.

This is the truth the probe calibration of Kim et al. 2013 (section II-B to II-E) has to recover:

    P_I G = [X x; 0 1] S                                                   (eq. 2)

In trusbot's names ``X, x`` are the rotation and translation of ``T_P_I`` (pose of the image
frame I in the probe frame P, mm) and ``S = diag(sx, sy, 0, 1)`` holds the scales in mm/px.
Because the image origin is put at the isocenter O (the centre of the transducer array, the
scale-invariant point of fig. 2), a pixel maps to the image frame as

    I_p = ((u - O_u) * sx, (v - O_v) * sy, 0)   [mm]

with (u, v) in px (u right, v down, origin at the centre of the top-left pixel) and O = (O_u, O_v)
px.  Image axes: x_I along u (lateral, i.e. along the array, which for a sagittal array lies
along the probe axis z_P), y_I along v (depth, the beam direction, away from the transducer),
z_I = x_I × y_I (elevation, normal to the image plane).

Depth settings: the scanner maps the depth range [0, D] mm onto a fixed number of display rows
starting at O_v, so sy(D) = D / display_rows_px and, like every PAL-digitised scanner,
sx(D) = sy(D) * 59/54: the 720x576 frame grabber's pixels are 59/54 times wider than tall
(the ITU-R BT.601 625-line pixel aspect ratio, width/height).  Changing D therefore scales
the picture about O, which is exactly the behaviour eq. 3-4 relies on to find O.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np
from numpy.typing import NDArray

FRAME_WIDTH_PX = 720
FRAME_HEIGHT_PX = 576
PIXEL_ASPECT = 59.0 / 54.0
"""Pixel width / pixel height of the digitised PAL frame, i.e. sx / sy."""


def rotation_xyz(rx: float, ry: float, rz: float) -> NDArray[np.float64]:
    """Rotation ``Rx(rx) @ Ry(ry) @ Rz(rz)`` (radians)."""
    cx, sx_, cy, sy_, cz, sz = (np.cos(rx), np.sin(rx), np.cos(ry), np.sin(ry),
                                np.cos(rz), np.sin(rz))
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cx, -sx_], [0.0, sx_, cx]])
    Ry = np.array([[cy, 0.0, sy_], [0.0, 1.0, 0.0], [-sy_, 0.0, cy]])
    Rz = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]])
    return Rx @ Ry @ Rz


def make_pose(R: NDArray[np.float64], t: NDArray[np.float64] | tuple[float, ...]) -> NDArray[
        np.float64]:
    """4x4 float64 homogeneous pose from a 3x3 rotation and a translation (mm)."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, dtype=np.float64)
    return T


def check_pose(T: NDArray[np.float64], name: str = "T") -> NDArray[np.float64]:
    """Return ``T`` as float64 after checking it is a rigid 4x4 pose; raise ValueError otherwise."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"{name} must have shape (4, 4), got {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError(f"{name} contains non-finite values: {T!r}")
    R = T[:3, :3]
    err = float(np.max(np.abs(R @ R.T - np.eye(3))))
    if err > 1e-6 or np.linalg.det(R) < 0.0 or np.any(T[3] != (0.0, 0.0, 0.0, 1.0)):
        raise ValueError(f"{name} is not a rigid pose (|R R^T - I| = {err:.2e}): {T!r}")
    return T


@dataclass(frozen=True)
class DepthSetting:
    """Scales of one depth setting (paper: S_1, S_2 in eq. 3-4).

    depth_mm: imaged depth D; sx_mm_per_px / sy_mm_per_px: s_x, s_y of eq. 2.
    """

    depth_mm: float
    sx_mm_per_px: float
    sy_mm_per_px: float


def _default_depths() -> Mapping[float, DepthSetting]:
    rows = 500.0
    out = {}
    for d in (40.0, 60.0, 80.0, 100.0):
        sy = d / rows
        out[d] = DepthSetting(d, sy * PIXEL_ASPECT, sy)
    return MappingProxyType(out)


def _default_T_P_I() -> NDArray[np.float64]:
    # Nominal (CAD) image axes in P: x_I along the probe axis z_P, y_I (depth) along x_P,
    # z_I = x_I × y_I = y_P.  The true mounting is off by a few degrees and a few tenths of mm.
    X0 = np.column_stack([(0.0, 0.0, 1.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)])
    dX = rotation_xyz(np.deg2rad(1.7), np.deg2rad(-2.3), np.deg2rad(1.1))
    return make_pose(X0 @ dX, (10.6, 0.8, 31.4))


@dataclass(frozen=True)
class ProbeModel:
    """Ground truth of the probe calibration ``G = [X x; 0 1] S`` (Kim 2013 eq. 2).

    T_P_I: pose of the image frame I (origin at the isocenter O) in the probe frame P, mm.
    isocenter_px: O = (O_u, O_v) px, the same for every depth setting.
    depths: per depth setting D (mm) its scales s_x, s_y in mm/px.
    array_length_mm: lateral extent of the linear array (the image is |x_I| <= L/2, 0 <= y_I <= D).
    width_px, height_px: video frame size.
    """

    T_P_I: NDArray[np.float64] = field(default_factory=_default_T_P_I)
    isocenter_px: tuple[float, float] = (361.37, 44.62)
    depths: Mapping[float, DepthSetting] = field(default_factory=_default_depths)
    array_length_mm: float = 55.0
    width_px: int = FRAME_WIDTH_PX
    height_px: int = FRAME_HEIGHT_PX

    def __post_init__(self) -> None:
        check_pose(self.T_P_I, "T_P_I")
        if not self.depths:
            raise ValueError("ProbeModel.depths is empty")

    def setting(self, depth_mm: float) -> DepthSetting:
        """The depth setting for ``depth_mm``; ValueError quoting the known ones otherwise."""
        try:
            return self.depths[float(depth_mm)]
        except KeyError:
            raise ValueError(f"unknown depth setting {depth_mm!r} mm; known: "
                             f"{sorted(self.depths)}") from None

    def scales(self, depth_mm: float) -> tuple[float, float]:
        """(s_x, s_y) mm/px at ``depth_mm``."""
        s = self.setting(depth_mm)
        return s.sx_mm_per_px, s.sy_mm_per_px

    def px_to_image_mm(self, uv_px: NDArray[np.float64], depth_mm: float) -> NDArray[np.float64]:
        """Pixels (..., 2) → image-frame points (..., 3) mm: ((u-O_u) s_x, (v-O_v) s_y, 0)."""
        sx, sy = self.scales(depth_mm)
        uv = np.asarray(uv_px, dtype=np.float64)
        out = np.zeros((*uv.shape[:-1], 3))
        out[..., 0] = (uv[..., 0] - self.isocenter_px[0]) * sx
        out[..., 1] = (uv[..., 1] - self.isocenter_px[1]) * sy
        return out

    def image_mm_to_px(self, p_I: NDArray[np.float64], depth_mm: float) -> NDArray[np.float64]:
        """Image-frame points (..., 3) or (..., 2) mm → pixels (..., 2); z_I is ignored."""
        sx, sy = self.scales(depth_mm)
        p = np.asarray(p_I, dtype=np.float64)
        return np.stack([p[..., 0] / sx + self.isocenter_px[0],
                         p[..., 1] / sy + self.isocenter_px[1]], axis=-1)

    def G(self, depth_mm: float) -> NDArray[np.float64]:
        """The paper's 4x4 ``P_I G = [X x; 0 1] S`` for pixel coordinates taken relative to O."""
        sx, sy = self.scales(depth_mm)
        return self.T_P_I @ np.diag([sx, sy, 0.0, 1.0])
