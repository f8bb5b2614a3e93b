"""Shared model of the probe calibration (Kim et al. 2013, section II-B, eq. 1-2).

Model
-----
The robot's forward kinematics ``F(θ_i) = [R_i t_i; 0 1]`` (eq. 1) is ``T_R_P`` of pose i. The
calibration ``P_I G = [X x; 0 1] S`` (eq. 2) is ``T_P_I = [X x; 0 1]`` (rotation ``X``, offset
``x`` mm, image frame I with its origin at the isocenter O) plus the scales ``S = diag(s_x, s_y)``
mm/px of each depth setting. A pixel (u, v) (u right, v down) maps to the image frame as

    ``I_p = ((u - O_u) s_x, (v - O_v) s_y, 0)``  [mm]

and to the robot base as ``R_p = R_i (X I_p + x) + t_i`` (eq. 10).

The rig is a plane in R: ``{p : n·p = d}`` with unit normal ``n`` (pointing toward the probe,
against the beam) and offset ``d`` mm.

An observation is one detected line at one robot pose and one depth setting: a point ``p_i``
and a unit direction ``l_i`` in px (``calib.lines.LineDetection``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from calib.transforms import check_pose, check_rotation

__all__ = [
    "DEFAULT_HALF_LENGTH_PX",
    "LineObservation",
    "ProbeCalibrationError",
    "Scales",
    "UnobservableError",
    "check_observations",
    "line_direction_mm",
    "px_to_image_mm",
    "skew",
    "so3_exp",
]

FloatArray = NDArray[np.float64]

DEFAULT_HALF_LENGTH_PX = 150.0
"""Half-length (px) along ``l_i`` of the two points taken on each detected line (eq. 10-12)."""

UNIT_TOL = 1e-6
"""Largest accepted ``| |l_i| - 1 |`` of a line direction."""


class ProbeCalibrationError(ValueError):
    """The data cannot give a probe calibration (invalid input, too few poses, no convergence)."""


class UnobservableError(ProbeCalibrationError):
    """The pose set leaves parameters unobservable.

    parameters: names of the parameters in the null-space direction (largest share first);
    direction: one weight per name: its component of the null-space direction (column-
    normalised Jacobian), or its share of the null space when that has several dimensions;
    relative_singular_value: the smallest singular value over the largest.
    """

    def __init__(self, parameters: Sequence[str], direction: Sequence[float],
                 relative_singular_value: float, note: str = "") -> None:
        self.parameters = tuple(parameters)
        self.direction = tuple(float(w) for w in direction)
        self.relative_singular_value = float(relative_singular_value)
        combo = " + ".join(f"{w:+.2f}·{p}" for p, w in zip(self.parameters, self.direction,
                                                             strict=True))
        super().__init__(
            f"pose set leaves {', '.join(repr(p) for p in self.parameters)} unobservable "
            f"(null-space direction {combo}; σ_min/σ_max = {relative_singular_value:.2e})"
            + (f"; {note}" if note else ""))


@dataclass(frozen=True)
class Scales:
    """Scales of one depth setting: ``s_x``, ``s_y`` of eq. 2 in mm/px."""

    sx_mm_per_px: float
    sy_mm_per_px: float

    def __post_init__(self) -> None:
        for name, v in (("sx_mm_per_px", self.sx_mm_per_px),
                        ("sy_mm_per_px", self.sy_mm_per_px)):
            if not (math.isfinite(v) and v > 0.0):
                raise ProbeCalibrationError(f"Scales.{name} must be finite and > 0, got {v!r}")

    @property
    def S(self) -> FloatArray:
        """The 2x2 ``S = diag(s_x, s_y)`` (mm/px)."""
        return np.diag([self.sx_mm_per_px, self.sy_mm_per_px])


@dataclass(frozen=True, eq=False)
class LineObservation:
    """One detected line of the rig plane.

    T_R_P: (4, 4) pose of the probe in R at the frame, ``F(θ_i)`` of eq. 1 (mm).
    point_px: ``p_i``, a point on the line (u, v) px; direction_px: ``l_i``, unit (u, v).
    depth_mm: the depth setting the frame was taken at (selects ``S``).
    """

    T_R_P: FloatArray
    point_px: tuple[float, float]
    direction_px: tuple[float, float]
    depth_mm: float

    def __post_init__(self) -> None:
        T = check_pose(self.T_R_P, "LineObservation.T_R_P")
        T.setflags(write=False)
        object.__setattr__(self, "T_R_P", T)
        p = tuple(float(v) for v in self.point_px)
        ell = tuple(float(v) for v in self.direction_px)
        if len(p) != 2 or not all(math.isfinite(v) for v in p):
            raise ProbeCalibrationError(
                f"LineObservation.point_px must be 2 finite numbers, got {self.point_px!r}")
        if len(ell) != 2 or not all(math.isfinite(v) for v in ell):
            raise ProbeCalibrationError(
                f"LineObservation.direction_px must be 2 finite numbers, got "
                f"{self.direction_px!r}")
        norm = math.hypot(*ell)
        if abs(norm - 1.0) > UNIT_TOL:
            raise ProbeCalibrationError(
                f"LineObservation.direction_px must be a unit vector, got {self.direction_px!r} "
                f"(norm {norm:.9g})")
        if not (math.isfinite(self.depth_mm) and self.depth_mm > 0.0):
            raise ProbeCalibrationError(
                f"LineObservation.depth_mm must be finite and > 0, got {self.depth_mm!r}")
        object.__setattr__(self, "point_px", (p[0], p[1]))
        object.__setattr__(self, "direction_px", (ell[0], ell[1]))
        object.__setattr__(self, "depth_mm", float(self.depth_mm))

    @classmethod
    def from_detection(cls, T_R_P: ArrayLike, detection: object, depth_mm: float
                       ) -> LineObservation:
        """From a ``calib.lines.LineDetection`` (anything with point_px and direction_px)."""
        point = detection.point_px  # type: ignore[attr-defined]
        direction = detection.direction_px  # type: ignore[attr-defined]
        return cls(np.asarray(T_R_P, dtype=np.float64), point, direction, depth_mm)


def check_observations(observations: Sequence[LineObservation], min_poses: int,
                       what: str) -> tuple[LineObservation, ...]:
    """Return ``observations`` as a tuple after checking types and the number of distinct poses.

    Raises ProbeCalibrationError quoting the count when fewer than ``min_poses`` distinct
    ``T_R_P`` are given (``what`` names the step in the message).
    """
    obs = tuple(observations)
    for k, o in enumerate(obs):
        if not isinstance(o, LineObservation):
            raise ProbeCalibrationError(
                f"{what}: observation {k} is not a LineObservation: {o!r}")
    n = len(pose_groups(obs))
    if n < min_poses:
        raise ProbeCalibrationError(
            f"{what}: needs at least {min_poses} distinct robot poses, got {n} "
            f"({len(obs)} observations)")
    return obs


def pose_groups(observations: Sequence[LineObservation]) -> list[list[int]]:
    """Indices of the observations grouped by identical ``T_R_P`` (same robot pose)."""
    groups: dict[bytes, list[int]] = {}
    for k, o in enumerate(observations):
        groups.setdefault(np.ascontiguousarray(o.T_R_P).tobytes(), []).append(k)
    return list(groups.values())


def check_scales(scales: dict[float, Scales], observations: Sequence[LineObservation]
                 ) -> dict[float, Scales]:
    """Scales keyed by depth (mm); ProbeCalibrationError naming a depth that has none."""
    out = {float(k): v for k, v in scales.items()}
    for o in observations:
        if o.depth_mm not in out:
            raise ProbeCalibrationError(
                f"no scales for depth setting {o.depth_mm!r} mm; known: {sorted(out)}")
    return out


def check_isocenter(O_px: ArrayLike) -> FloatArray:
    """O = (O_u, O_v) px as a float64 (2,) array, or ProbeCalibrationError quoting it."""
    O_uv = np.array(O_px, dtype=np.float64)
    if O_uv.shape != (2,) or not np.all(np.isfinite(O_uv)):
        raise ProbeCalibrationError(f"isocenter O must be 2 finite numbers (px), got {O_px!r}")
    return O_uv


def check_X(X: ArrayLike, name: str = "X0") -> FloatArray:
    """A 3x3 rotation, or ProbeCalibrationError quoting it."""
    try:
        return check_rotation(X, name)
    except ValueError as exc:
        raise ProbeCalibrationError(str(exc)) from exc


def skew(a: ArrayLike) -> FloatArray:
    """The paper's hat operator: ``â`` with ``â x = a × x``; a (3,) or (..., 3)."""
    v = np.asarray(a, dtype=np.float64)
    out = np.zeros((*v.shape[:-1], 3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def so3_exp(delta: ArrayLike) -> FloatArray:
    """``e^δ̂`` (eq. 7) for a rotation vector δ (rad)."""
    return np.asarray(Rotation.from_rotvec(np.asarray(delta, dtype=np.float64)).as_matrix())


def px_to_image_mm(uv_px: ArrayLike, O_px: ArrayLike, scales: Scales) -> FloatArray:
    """Pixels (..., 2) → ``I_p`` (..., 3) mm: ``((u - O_u) s_x, (v - O_v) s_y, 0)``."""
    uv = np.asarray(uv_px, dtype=np.float64)
    O_uv = np.asarray(O_px, dtype=np.float64)
    out = np.zeros((*uv.shape[:-1], 3))
    out[..., 0] = (uv[..., 0] - O_uv[0]) * scales.sx_mm_per_px
    out[..., 1] = (uv[..., 1] - O_uv[1]) * scales.sy_mm_per_px
    return out


def line_direction_mm(direction_px: ArrayLike, scales: Scales) -> FloatArray:
    """``l_i`` in I (3,) unit, mm: ``S l_i / |S l_i|`` with a zero z component."""
    ell = np.asarray(direction_px, dtype=np.float64)
    v = np.array([ell[0] * scales.sx_mm_per_px, ell[1] * scales.sy_mm_per_px, 0.0])
    return v / np.linalg.norm(v)


def line_points_px(o: LineObservation, half_length_px: float) -> FloatArray:
    """The two points ``p_i ± h l_i`` (2, 2) px taken on an observed line."""
    p = np.asarray(o.point_px)
    ell = np.asarray(o.direction_px)
    return np.stack([p - half_length_px * ell, p + half_length_px * ell])
