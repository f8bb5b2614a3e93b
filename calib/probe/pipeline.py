"""The whole probe calibration: the paper's sequence (II-C..E), then the joint refinement.

Order (Kim et al. 2013): scales S (II-C, given: scale bars or a phantom, ``calib.probe.scale``)
→ isocenter O from the poses seen at two depth settings (eq. 3-4) → orientation X from the
CAD guess X_0 (eq. 6-9) → plane normal n and offset x (eq. 10-12) → joint refinement of every
parameter (``calib.probe.refine``) with its covariance and observability verdict → held-out
error by cross-validation over the poses (``calib.probe.heldout``).

Starts of the joint refinement: the sequential result, and, when the CAD's offset ``x_0`` is
given, also the CAD's ``T_P_I = [X_0 x_0]`` (with the plane through the points it maps,
``calib.probe.offset.plane_through_points``). The sequential steps are plain least squares: a
few wrong lines (a reverberation taken for the rig) can pull eq. 9 tens of degrees off, and
the refinement then converges to a flipped solution, while from the CAD it reaches the truth.
The solution with the lower median absolute residual over all points (a criterion the
outliers do not drive) is kept; the CAD's only when that is lower by more than
``START_MARGIN`` (both usually converge to the same minimum, and then the sequential start is
reported).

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

from calib.probe.heldout import HeldOutErrors, held_out_errors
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
    check_X,
)
from calib.probe.observability import DEFAULT_MIN_RELATIVE_SV, Observability
from calib.probe.offset import OffsetResult, plane_through_points, solve_offset
from calib.probe.orientation import OrientationResult, solve_orientation
from calib.probe.refine import RefinementResult, refine_jointly

__all__ = [
    "START_MARGIN",
    "ProbeCalibration",
    "RefinementStart",
    "SequentialCalibration",
    "calibrate_probe",
    "calibrate_sequential",
    "pose_from_Xx",
]

_DEG_NAMES = ("rot_x_I", "rot_y_I", "rot_z_I", "plane_tilt_1", "plane_tilt_2")

START_MARGIN = 0.05
"""The CAD start's solution replaces the sequential one when its median absolute residual is
lower by more than this fraction (a different minimum differs by far more: 0.011 against
2.0 mm in the flipped case of tests/test_probe_calibration_defects.py)."""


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


@dataclass(frozen=True)
class RefinementStart:
    """One start of the joint refinement and where it led.

    name: ``"sequential"`` (the paper's II-C..E result) or ``"cad"`` (the CAD's
    ``T_P_I = [X_0 x_0]``); T_P_I: (4, 4) the start (mm); median_abs_residual_mm: median of
    ``|r|`` over every point at the solution reached (mm; NaN if it failed); nfev: function
    evaluations; error: why the refinement from it failed, else None.
    """

    name: str
    T_P_I: FloatArray
    median_abs_residual_mm: float
    nfev: int
    error: str | None = None

    def to_dict(self) -> dict[str, Any]:
        med = self.median_abs_residual_mm
        return {"name": self.name, "T_P_I": self.T_P_I.tolist(), "offset_mm":
                self.T_P_I[:3, 3].tolist(),
                "median_abs_residual_mm": float(med) if math.isfinite(med) else None,
                "nfev": self.nfev, "error": self.error}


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
    iterations: {"orientation": eq. 9 iterations, "refine": function evaluations of the
    refinement kept};
    sequential: the paper's sequential result (the refinement's first start);
    validation: the held-out error (mm) of cross-validation over the poses
    (``calib.probe.heldout``), or None when not asked for;
    starts: the refinement's starts (the sequential result; the CAD's T_P_I when its offset
    was given) and where each led; start: the name of the one whose solution this is.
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
    validation: HeldOutErrors | None = None
    starts: tuple[RefinementStart, ...] = ()
    start: str = "sequential"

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
            "validation": None if self.validation is None else self.validation.to_dict(),
            "refinement_start": self.start,
            "refinement_starts": [s.to_dict() for s in self.starts],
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
                    x0_mm: ArrayLike | None = None,
                    refine_scales: bool = False, refine_isocenter: bool | None = None,
                    loss: str = "soft_l1", half_length_px: float = DEFAULT_HALF_LENGTH_PX,
                    min_relative_sv: float = DEFAULT_MIN_RELATIVE_SV,
                    validation_folds: int | None = None) -> ProbeCalibration:
    """Sequential calibration (II-C..E), the joint robust refinement, its held-out error.

    See :func:`calibrate_sequential` and :func:`calib.probe.refine.refine_jointly` for the
    arguments. x0_mm: the CAD's offset ``x_0`` (3,) mm of ``T_P_I`` (with X0 the CAD's
    ``[X_0 x_0]``), the refinement's second start (module docstring); None: the sequential
    start alone. validation_folds: folds of the cross-validation over poses
    (:func:`calib.probe.heldout.held_out_errors`: None its default, k ≥ 2 k folds, 0 none).
    Raises UnobservableError naming the parameter when the pose set leaves one free,
    ProbeCalibrationError for invalid input.
    """
    x0 = None
    if x0_mm is not None:
        x0 = np.array(x0_mm, dtype=np.float64)
        if x0.shape != (3,) or not np.all(np.isfinite(x0)):
            raise ProbeCalibrationError(f"x0_mm must be 3 finite numbers, got {x0_mm!r}")
    if validation_folds is not None and validation_folds != 0 and validation_folds < 2:
        raise ProbeCalibrationError(
            f"validation_folds must be None, 0 or at least 2, got {validation_folds!r}")
    seq = calibrate_sequential(observations, scales, X0, O_px, half_length_px=half_length_px,
                               min_relative_sv=min_relative_sv)
    obs = tuple(observations)
    if refine_isocenter is None:
        refine_isocenter = len({o.depth_mm for o in obs}) >= 2
    options: dict[str, Any] = {"refine_isocenter": refine_isocenter,
                               "refine_scales": refine_scales, "loss": loss,
                               "half_length_px": half_length_px,
                               "min_relative_sv": min_relative_sv}
    ref: RefinementResult = refine_jointly(
        obs, seq.orientation.X, seq.offset.x_mm, seq.n_R, seq.d_mm, seq.O_px, seq.scales,
        **options)
    med = float(np.median(np.abs(ref.residuals_mm)))
    starts = [RefinementStart("sequential", seq.T_P_I, med, ref.iterations)]
    start = "sequential"
    if x0 is not None:
        X_cad = check_X(X0, "X0")
        T_cad = pose_from_Xx(X_cad, x0)
        try:
            n_cad, d_cad = plane_through_points(obs, seq.scales, seq.O_px, X_cad, x0,
                                                half_length_px=half_length_px)
            ref_cad = refine_jointly(obs, X_cad, x0, n_cad, d_cad, seq.O_px, seq.scales,
                                     **options)
        except ProbeCalibrationError as exc:
            starts.append(RefinementStart("cad", T_cad, float("nan"), 0, str(exc)))
        else:
            med_cad = float(np.median(np.abs(ref_cad.residuals_mm)))
            starts.append(RefinementStart("cad", T_cad, med_cad, ref_cad.iterations))
            if med_cad < (1.0 - START_MARGIN) * med:
                ref, start = ref_cad, "cad"
    r = ref.residuals_mm.reshape(-1, 2)
    per_obs = np.sqrt(np.mean(r * r, axis=1))
    bad = ~ref.inliers.reshape(-1, 2).all(axis=1)
    if not np.any(ref.inliers):
        raise ProbeCalibrationError("joint refinement: no inlier residuals")
    rms = float(np.sqrt(np.mean(ref.residuals_mm[ref.inliers] ** 2)))
    outliers = tuple(int(k) for k in np.flatnonzero(bad))
    validation = None
    if validation_folds != 0:
        validation = held_out_errors(obs, ref.X, ref.x_mm, ref.n_R, ref.d_mm, ref.O_px,
                                     ref.scales, folds=validation_folds, outliers=outliers,
                                     **options)
    return ProbeCalibration(
        pose_from_Xx(ref.X, ref.x_mm), ref.scales, ref.O_px, ref.n_R, ref.d_mm, rms, per_obs,
        outliers, ref.names, ref.covariance, _std_devs(ref.names, ref.covariance),
        ref.observability, {"orientation": seq.orientation.iterations, "refine": ref.iterations},
        seq, validation, tuple(starts), start)
