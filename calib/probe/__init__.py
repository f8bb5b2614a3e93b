"""Probe calibration of a robot-held TRUS probe from a plane rig (Kim et al. 2013, II-C..E).

One module per algorithm: ``scale`` (S, II-C), ``isocenter`` (O, eq. 3-4), ``orientation``
(X, eq. 6-9), ``offset`` (n and x, eq. 10-12), ``refine`` (joint robust refinement and
covariance), ``observability`` (Jacobian verdict: excitation and SVD), ``heldout`` (held-out
error by cross-validation over poses), ``planner`` (poses), ``pipeline`` (all of it, the
frozen result with ``to_dict``); ``model`` holds the shared types.
"""

from calib.probe.heldout import HeldOutErrors, held_out_errors
from calib.probe.isocenter import IsocenterResult, depth_pairs, isocenter_from_depths
from calib.probe.model import (
    LineObservation,
    ProbeCalibrationError,
    Scales,
    UnobservableError,
    line_direction_mm,
    px_to_image_mm,
)
from calib.probe.observability import Observability, analyse_jacobian, require_observable
from calib.probe.offset import (
    OffsetResult,
    plane_normal_svd,
    plane_through_points,
    solve_offset,
)
from calib.probe.orientation import OrientationResult, coplanarity_system, solve_orientation
from calib.probe.pipeline import (
    ProbeCalibration,
    RefinementStart,
    SequentialCalibration,
    calibrate_probe,
    calibrate_sequential,
    pose_from_Xx,
)
from calib.probe.planner import (
    PosePlan,
    incidence_rad,
    plan_poses,
    predict_line_px,
    visible_length_mm,
)
from calib.probe.refine import RefinementResult, refine_jointly
from calib.probe.scale import scales_from_known_lengths, scales_from_scale_bars

__all__ = [
    "HeldOutErrors",
    "IsocenterResult",
    "LineObservation",
    "Observability",
    "OffsetResult",
    "OrientationResult",
    "PosePlan",
    "ProbeCalibration",
    "ProbeCalibrationError",
    "RefinementResult",
    "RefinementStart",
    "Scales",
    "SequentialCalibration",
    "UnobservableError",
    "analyse_jacobian",
    "calibrate_probe",
    "calibrate_sequential",
    "coplanarity_system",
    "depth_pairs",
    "held_out_errors",
    "incidence_rad",
    "isocenter_from_depths",
    "line_direction_mm",
    "plan_poses",
    "plane_normal_svd",
    "plane_through_points",
    "pose_from_Xx",
    "predict_line_px",
    "px_to_image_mm",
    "refine_jointly",
    "require_observable",
    "scales_from_known_lengths",
    "scales_from_scale_bars",
    "solve_offset",
    "solve_orientation",
    "visible_length_mm",
]
