"""Fixed-probe hand-eye self-calibration (Vitrani & Morel): a fixed 2-D probe watches a
robot-held instrument cross its image plane; the base pose in the probe frame and the pixel
scales (8 parameters, eq. 4) are identified from blob centres alone.

Modules: :mod:`~calib.handeye.model` (eq. 1-3, Jacobian eq. 9-14), :mod:`~calib.handeye.solve`
(Gauss-Newton / Levenberg-Marquardt, covariance, validation, inverse model),
:mod:`~calib.handeye.plan` (pose planning), :mod:`~calib.handeye.errors`.
"""

from calib.handeye.errors import HandEyeError, ParallelLineError, UnobservableError
from calib.handeye.model import (
    PARALLEL_TOL,
    PARAM_NAMES,
    PARAM_UNITS,
    HandEyeParams,
    Intersection,
    euler_xyz,
    intersect,
    jacobian,
    predict,
)
from calib.handeye.plan import HandEyePlan, PlannedPose, plan_poses
from calib.handeye.solve import (
    OBSERVABILITY_TOL,
    HandEyeResult,
    ValidationErrors,
    check_observability,
    reach,
    solve_handeye,
    validate,
)

__all__ = [
    "OBSERVABILITY_TOL",
    "PARALLEL_TOL",
    "PARAM_NAMES",
    "PARAM_UNITS",
    "HandEyeError",
    "HandEyeParams",
    "HandEyePlan",
    "HandEyeResult",
    "Intersection",
    "ParallelLineError",
    "PlannedPose",
    "UnobservableError",
    "ValidationErrors",
    "check_observability",
    "euler_xyz",
    "intersect",
    "jacobian",
    "plan_poses",
    "predict",
    "reach",
    "solve_handeye",
    "validate",
]
