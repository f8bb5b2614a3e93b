"""Plausibility gates of the fixed-probe hand-eye calibration (Vitrani & Morel, ``calib.handeye``).

What is known before the blob centroids are solved for the 8 parameters ``p`` of eq. 4:

* the model's error: after calibration "the remaining error between the real measurements and
  the model remains less than 2 pixels" (section I), the fit's largest error was 1.88 mm and
  the held-out poses' 1.50 mm (IV-B, fig. 6-7): the fit's RMS ``‖s_mes − s_rec‖`` in px and its
  largest error on Π in mm, and the same on the validation poses, are below their bounds;
* the uncertainty: σ of each parameter from ``Σ_p = σ² (J_pᵀ J_p)⁻¹`` below its bound
  (position ``ᴾd_PO0`` in mm, angles in degrees, scales ``k_x, k_y`` as a fraction of their
  value);
* the user's ruler: the probe was mounted where the nominal pose ``p_nom`` says (the planner's
  and solver's seed): the image-plane frame's origin within ``max_position_from_nominal_mm``
  and its orientation within ``max_rotation_from_nominal_deg`` of the nominal (compared as
  ``T_0_P``, the frame in the robot base); ``k_x, k_y`` within ``max_scale_deviation`` (a
  fraction) of the nominal ``1/s`` of the scanner's CAD;
* the poses: at least ``min_fit_poses`` and ``min_fit_fraction`` of the planned fit poses
  showed the instrument's blob, and (when validation poses were planned) at least
  ``min_validation_poses`` of them;
* the solver stopped by one of the paper's two rules (``converged``) and the column-scaled
  ``J_p`` is well conditioned (``condition_number ≤ max_condition_number``).

Units: mm, px, degrees in the bounds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

from calib.gates.check import Check, GateReport, flag
from calib.handeye import HandEyeParams
from calib.transforms import invert_pose

__all__ = ["HandEyeBounds", "HandEyeFigures", "handeye_gates"]


@dataclass(frozen=True)
class HandEyeBounds:
    """Bounds of the hand-eye calibration (module docstring)."""

    max_residual_rms_px: float = 2.0
    max_fit_error_mm: float = 2.5
    max_validation_rms_px: float = 2.0
    max_validation_error_mm: float = 2.5
    max_position_std_mm: float = 3.0
    max_angle_std_deg: float = 0.5
    max_scale_std_fraction: float = 0.01
    max_position_from_nominal_mm: float = 20.0
    max_rotation_from_nominal_deg: float = 10.0
    max_scale_deviation: float = 0.10
    min_fit_poses: int = 6
    min_fit_fraction: float = 0.75
    min_validation_poses: int = 3
    max_condition_number: float = 1e4


@dataclass(frozen=True)
class HandEyeFigures:
    """What the solve reported: fit RMS (px) and largest error on Π (mm); the same on the
    validation poses (None without them); poses used and planned; the solver's verdict."""

    residual_rms_px: float
    fit_max_norm_mm: float
    validation_rms_px: float | None
    validation_max_norm_mm: float | None
    n_fit: int
    n_fit_planned: int
    n_validation: int
    n_validation_planned: int
    converged: bool
    condition_number: float


def handeye_gates(params: HandEyeParams, std: ArrayLike, nominal: HandEyeParams,
                  figures: HandEyeFigures, bounds: HandEyeBounds) -> GateReport:
    """Check the estimate ``params`` (with its σ ``std`` (8,) in eq. 4's order and units: mm,
    rad, px/mm) against the ``nominal`` parameters (the ruler pose and CAD scales), the solve's
    ``figures`` and ``bounds``."""
    b, f = bounds, figures
    s = np.asarray(std, dtype=np.float64).reshape(8)
    checks = [
        Check("residual_rms_px", "fit RMS error ‖s_mes − s_rec‖", f.residual_rms_px, None,
              b.max_residual_rms_px, "px", "the paper: < 2 px after calibration"),
        Check("fit_max_error_mm", "largest fit error on Π", f.fit_max_norm_mm, None,
              b.max_fit_error_mm, "mm", "the paper's fit: 1.88 mm at most"),
    ]
    if f.n_validation_planned > 0:
        vr = float("nan") if f.validation_rms_px is None else f.validation_rms_px
        vm = float("nan") if f.validation_max_norm_mm is None else f.validation_max_norm_mm
        checks += [
            Check("validation_rms_px", "validation RMS error (held-out poses)", vr, None,
                  b.max_validation_rms_px, "px", "the paper: < 2 px"),
            Check("validation_max_error_mm", "largest validation error on Π", vm, None,
                  b.max_validation_error_mm, "mm", "the paper's validation: 1.50 mm at most"),
        ]
    for i, a in enumerate("xyz"):
        checks.append(Check(f"std_{a}_O0", f"σ of ᴾd_PO0 along {a}", s[i], None,
                            b.max_position_std_mm, "mm", "Σ_p = σ²(J_pᵀJ_p)⁻¹"))
    for i, a in enumerate(("rx", "ry", "rz")):
        checks.append(Check(f"std_{a}", f"σ of the angle {a}", math.degrees(s[3 + i]), None,
                            b.max_angle_std_deg, "deg", "Σ_p = σ²(J_pᵀJ_p)⁻¹"))
    for i, (a, k) in enumerate((("kx", params.kx_px_per_mm), ("ky", params.ky_px_per_mm))):
        checks.append(Check(f"std_{a}", f"σ of {a} / {a}", s[6 + i] / k, None,
                            b.max_scale_std_fraction, "", "Σ_p = σ²(J_pᵀJ_p)⁻¹"))
    T_0_P, T_0_P_nom = invert_pose(params.T_P_0), invert_pose(nominal.T_P_0)
    dpos = float(np.linalg.norm(T_0_P[:3, 3] - T_0_P_nom[:3, 3]))
    drot = math.degrees(float(Rotation.from_matrix(T_0_P_nom[:3, :3].T @ T_0_P[:3, :3])
                              .magnitude()))
    checks += [
        Check("position_from_nominal_mm", "image-plane origin from the nominal (ruler) pose",
              dpos, None, b.max_position_from_nominal_mm, "mm", "[guidance.handeye] nominal"),
        Check("rotation_from_nominal_deg", "image-plane orientation from the nominal pose", drot,
              None, b.max_rotation_from_nominal_deg, "deg", "[guidance.handeye] nominal"),
    ]
    pct = 100.0 * b.max_scale_deviation
    for a, k, kn in (("kx", params.kx_px_per_mm, nominal.kx_px_per_mm),
                     ("ky", params.ky_px_per_mm, nominal.ky_px_per_mm)):
        checks.append(Check(f"scale_{a}", f"{a} vs nominal", 100.0 * (k / kn - 1.0), -pct, pct,
                            "%", f"nominal {kn:.4f} px/mm from the scanner's CAD"))
    checks += [
        Check("fit_poses", "fit poses that showed the instrument", float(f.n_fit),
              float(b.min_fit_poses), None, "", f"of {f.n_fit_planned} planned"),
        Check("fit_poses_fraction", "fraction of the planned fit poses used",
              f.n_fit / max(f.n_fit_planned, 1), b.min_fit_fraction, None, "",
              "a blob at most poses"),
    ]
    if f.n_validation_planned > 0:
        need = min(b.min_validation_poses, f.n_validation_planned)
        checks.append(Check("validation_poses", "validation poses that showed the instrument",
                            float(f.n_validation), float(need), None, "",
                            f"of {f.n_validation_planned} planned"))
    checks += [
        flag("converged", "the solver stopped by the paper's rules", f.converged,
             "‖s_rec − s_mes‖ ≤ e_max or ‖δp‖ ≤ δp_max"),
        Check("condition_number", "condition number of the column-scaled J_p",
              f.condition_number, None, b.max_condition_number, "", "observability"),
    ]
    return GateReport.of("hand-eye", checks)
