"""The whole probe calibration: the paper's sequence (II-C..E), then the joint refinement.

Order (Kim et al. 2013): scales S (II-C, given: scale bars or a phantom, ``calib.probe.scale``)
→ isocenter O from the poses seen at two depth settings (eq. 3-4) → orientation X from the
CAD guess X_0 (eq. 6-9) → plane normal n and offset x (eq. 10-12) → joint refinement of every
parameter (``calib.probe.refine``) with its covariance and observability verdict.

The result composes as the paper's ``P_I G = [X x; 0 1] S`` (eq. 2): ``T_P_I`` maps the image
frame I (mm, origin at O) into P, and ``T_R_P(θ_i) · T_P_I`` (eq. 1-2) maps it into R.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from calib.probe.isocenter import IsocenterResult, depth_pairs, isocenter_from_depths
from calib.probe.model import (
    DEFAULT_HALF_LENGTH_PX,
    FloatArray,
    LineObservation,
    ProbeCalibrationError,
    Scales,
    check_isocenter,
    check_observations,
    check_scales,
)
from calib.probe.observability import DEFAULT_MIN_RELATIVE_SV, Observability
from calib.probe.offset import OffsetResult, solve_offset
from calib.probe.orientation import OrientationResult, solve_orientation
from calib.probe.refine import RefinementResult, refine_jointly

__all__ = [
    "ProbeCalibration",
    "SequentialCalibration",
    "calibrate_probe",
    "calibrate_sequential",
    "pose_from_Xx",
]

_DEG_NAMES = ("rot_x_I", "rot_y_I", "rot_z_I", "plane_tilt_1", "plane_tilt_2")


def pose_from_Xx(X: ArrayLike, x_mm: ArrayLike) -> FloatArray:
    """``T_P_I = [X x; 0 1]`` (4, 4)."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(X, dtype=np.float64)
    T[:3, 3] = np.asarray(x_mm, dtype=np.float64)
    return T


@dataclass(frozen=True)
class SequentialCalibration:
    """The paper's sequential result: T_P_I (4, 4); O_px (2,); scales per depth (mm key);
    plane n_R (3,) unit, d_mm; and each step's own result."""

    T_P_I: FloatArray
    O_px: FloatArray
    scales: dict[float, Scales]
    n_R: FloatArray
    d_mm: float
    isocenter: IsocenterResult | None
    orientation: OrientationResult
    offset: OffsetResult


def calibrate_sequential(observations: Sequence[LineObservation],
                         scales: Mapping[float, Scales], X0: ArrayLike,
                         O_px: ArrayLike | None = None, *,
                         half_length_px: float = DEFAULT_HALF_LENGTH_PX,
                         min_relative_sv: float = DEFAULT_MIN_RELATIVE_SV
                         ) -> SequentialCalibration:
    """Kim II-C..E in order.

    observations: lines seen at ≥ 3 distinct poses (and, if O_px is None, ≥ 2 poses seen at two
    depth settings); scales: s_x, s_y per depth setting (mm key); X0: (3, 3) CAD guess of X;
    O_px: known isocenter (2,) px, or None to solve eq. 4.
    """
    obs = check_observations(observations, 3, "probe calibration")
    sc = check_scales(dict(scales), obs)
    iso: IsocenterResult | None = None
    if O_px is None:
        iso = isocenter_from_depths(depth_pairs(obs), sc)
        O_uv = iso.O_px
    else:
        O_uv = check_isocenter(O_px)
    ori = solve_orientation(obs, sc, X0, min_relative_sv=min_relative_sv)
    off = solve_offset(obs, sc, O_uv, ori.X, half_length_px=half_length_px,
                       min_relative_sv=min_relative_sv)
    return SequentialCalibration(pose_from_Xx(ori.X, off.x_mm), O_uv, sc, off.n_R, off.d_mm,
                                 iso, ori, off)


def _jsonable(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    return v


@dataclass(frozen=True)
class ProbeCalibration:
    """The probe calibration ``P_I G = [X x; 0 1] S`` (eq. 2) with its evidence.

    T_P_I: (4, 4) pose of I (mm, origin at O) in P; scales: {depth mm: Scales} (s_x, s_y mm/px);
    O_px: (2,) isocenter px; plane_n_R (3,) unit and plane_d_mm: the rig plane nᵀp = d in R;
    residual_rms_mm: RMS point-to-plane distance of the inliers (mm);
    per_observation_rms_mm: (n_obs,) RMS of each observation's two residuals (mm);
    outliers: indices of observations with a residual outside 3.5σ (robust σ);
    parameter_names (p,) and covariance (p, p) in rad / mm / px / mm/px;
    std_devs: {name: σ} with angles in deg (names suffixed ``_deg``), mm, px, mm/px;
    observability: Jacobian analysis at the solution (verdict, condition, weakest parameters);
    iterations: {"orientation": eq. 9 iterations, "refine": function evaluations};
    sequential: the paper's sequential result the refinement started from.
    """

    T_P_I: FloatArray
    scales: dict[float, Scales]
    O_px: FloatArray
    plane_n_R: FloatArray
    plane_d_mm: float
    residual_rms_mm: float
    per_observation_rms_mm: FloatArray
    outliers: tuple[int, ...]
    parameter_names: tuple[str, ...]
    covariance: FloatArray
    std_devs: dict[str, float]
    observability: Observability
    iterations: dict[str, int]
    sequential: SequentialCalibration

    @property
    def sx_mm_per_px(self) -> float:
        """s_x of the first (smallest) depth setting."""
        return self.scales[min(self.scales)].sx_mm_per_px

    @property
    def sy_mm_per_px(self) -> float:
        return self.scales[min(self.scales)].sy_mm_per_px

    def G(self, depth_mm: float) -> FloatArray:
        """The paper's 4x4 ``P_I G = [X x; 0 1] S`` for px taken relative to O."""
        s = self.scales[float(depth_mm)]
        return self.T_P_I @ np.diag([s.sx_mm_per_px, s.sy_mm_per_px, 0.0, 1.0])

    def to_dict(self) -> dict[str, Any]:
        """JSON-native dict (lists, floats, str keys) for CAL.json; pydantic validates it as
        ``dict[str, Any]``. Units are in the keys."""
        seq = self.sequential
        return {
            "T_P_I": self.T_P_I.tolist(),
            "scales_mm_per_px": {f"{D:g}": [s.sx_mm_per_px, s.sy_mm_per_px]
                                 for D, s in sorted(self.scales.items())},
            "isocenter_px": self.O_px.tolist(),
            "plane_R": {"normal": self.plane_n_R.tolist(), "d_mm": self.plane_d_mm},
            "residual_rms_mm": self.residual_rms_mm,
            "per_observation_rms_mm": self.per_observation_rms_mm.tolist(),
            "outliers": list(self.outliers),
            "parameter_names": list(self.parameter_names),
            "covariance": self.covariance.tolist(),
            "std_devs": dict(self.std_devs),
            "observability": {
                "observable": bool(self.observability.observable),
                "condition": _jsonable(self.observability.condition),
                "singular_values": self.observability.singular_values.tolist(),
                "weakest": list(self.observability.weakest),
            },
            "iterations": dict(self.iterations),
            "sequential": {"T_P_I": seq.T_P_I.tolist(), "isocenter_px": seq.O_px.tolist(),
                           "plane_R": {"normal": seq.n_R.tolist(), "d_mm": seq.d_mm}},
        }


def _std_devs(names: Sequence[str], cov: FloatArray) -> dict[str, float]:
    out = {}
    for k, name in enumerate(names):
        s = math.sqrt(max(float(cov[k, k]), 0.0))
        if name in _DEG_NAMES:
            out[f"{name}_deg"] = math.degrees(s)
        else:
            out[name] = s
    return out


def calibrate_probe(observations: Sequence[LineObservation], scales: Mapping[float, Scales],
                    X0: ArrayLike, O_px: ArrayLike | None = None, *,
                    refine_scales: bool = False, refine_isocenter: bool | None = None,
                    loss: str = "soft_l1", half_length_px: float = DEFAULT_HALF_LENGTH_PX,
                    min_relative_sv: float = DEFAULT_MIN_RELATIVE_SV) -> ProbeCalibration:
    """Sequential calibration (II-C..E) then the joint robust refinement.

    See :func:`calibrate_sequential` and :func:`calib.probe.refine.refine_jointly` for the
    arguments. Raises UnobservableError naming the parameter when the pose set leaves one
    free, ProbeCalibrationError for invalid input.
    """
    seq = calibrate_sequential(observations, scales, X0, O_px, half_length_px=half_length_px,
                               min_relative_sv=min_relative_sv)
    obs = tuple(observations)
    if refine_isocenter is None:
        refine_isocenter = len({o.depth_mm for o in obs}) >= 2
    ref: RefinementResult = refine_jointly(
        obs, seq.orientation.X, seq.offset.x_mm, seq.n_R, seq.d_mm, seq.O_px, seq.scales,
        refine_isocenter=refine_isocenter, refine_scales=refine_scales, loss=loss,
        half_length_px=half_length_px, min_relative_sv=min_relative_sv)
    r = ref.residuals_mm.reshape(-1, 2)
    per_obs = np.sqrt(np.mean(r * r, axis=1))
    bad = ~ref.inliers.reshape(-1, 2).all(axis=1)
    if not np.any(ref.inliers):
        raise ProbeCalibrationError("joint refinement: no inlier residuals")
    rms = float(np.sqrt(np.mean(ref.residuals_mm[ref.inliers] ** 2)))
    return ProbeCalibration(
        pose_from_Xx(ref.X, ref.x_mm), ref.scales, ref.O_px, ref.n_R, ref.d_mm, rms, per_obs,
        tuple(int(k) for k in np.flatnonzero(bad)), ref.names, ref.covariance,
        _std_devs(ref.names, ref.covariance), ref.observability,
        {"orientation": seq.orientation.iterations, "refine": ref.iterations}, seq)
