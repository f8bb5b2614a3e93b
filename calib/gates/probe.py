"""Plausibility gates of the probe calibration (Kim 2013 II-C..E, ``calib.probe``).

What is known before the plane-rig frames are solved:

* the residual: the lines of a flat rig, seen from every pose, lie on ONE plane in R; the RMS
  point-to-plane distance of the kept observations (``residual_rms_mm``) is below
  ``max_residual_rms_mm`` (a 0.53 mm sheet imaged with sub-pixel line detection);
* the uncertainty: each parameter's σ from the refinement's covariance ``σ² (JᵀJ)⁻¹`` is below
  its bound (rotation of ``X`` in degrees, offset ``x`` in mm, isocenter ``O`` in px when it
  was solved from two depth settings, eq. 3-4): a result the data barely determine is not one
  to reconstruct with;
* the CAD: ``P_I G = [X x; 0 1] S`` (eq. 2) of a probe in its holder is near the CAD's: the
  rotation of ``X`` from ``X_CAD`` (the seed ``X_0`` of eq. 9) within
  ``max_rotation_from_cad_deg``, ``x`` within ``max_offset_from_cad_mm`` of ``x_CAD``, ``O``
  within ``max_isocenter_from_cad_px`` of the CAD isocenter, each scale ``s_x``, ``s_y`` of
  each depth setting within ``max_scale_deviation`` (a fraction) of the nominal scale (depth /
  display rows, times the pixel aspect for ``s_x``);
* the poses: after the missed detections and the refinement's outlier rejection, at least
  ``min_poses_kept`` distinct robot poses and ``min_kept_fraction`` of the planned ones are
  left (a wrong phantom shows no line, or a line somewhere else, at most poses);
* observability: every refined parameter is determined (the Jacobian verdict of
  ``calib.probe.observability``, ``σ_min/σ_max ≥ min_relative_sv``).

Units: mm, px, degrees in the bounds; frames P, I and R as in DESIGN.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

from calib.gates.check import Check, GateReport, flag
from calib.probe import LineObservation, ProbeCalibration, Scales
from calib.probe.model import pose_groups

__all__ = ["ProbeBounds", "probe_gates"]


@dataclass(frozen=True)
class ProbeBounds:
    """Bounds of the probe calibration (module docstring); the CAD itself is given to
    :func:`probe_gates`."""

    max_residual_rms_mm: float = 0.3
    # σ bounds: good 10- and 24-pose runs of the job on the simulator fitted to real echoes
    # (0.7 x 0.5 mm PSF, reverberations) reached 0.30°, 0.57 mm and 3.4 px, while a 2° homing
    # error of the robot gives 0.45° (bench/gates.py), which these bounds still refuse.
    max_rotation_std_deg: float = 0.4
    max_offset_std_mm: float = 0.75
    max_isocenter_std_px: float = 4.5
    max_rotation_from_cad_deg: float = 8.0
    max_offset_from_cad_mm: float = 5.0
    max_isocenter_from_cad_px: float = 15.0
    max_scale_deviation: float = 0.05
    min_poses_kept: int = 8
    min_kept_fraction: float = 0.75
    min_relative_sv: float = 1e-3


def probe_gates(cal: ProbeCalibration, observations: Sequence[LineObservation],
                n_poses_planned: int, T_P_I_cad: ArrayLike, isocenter_cad_px: ArrayLike,
                nominal_scales: Mapping[float, Scales], bounds: ProbeBounds) -> GateReport:
    """Check ``cal`` (solved from ``observations``, the lines detected at ``n_poses_planned``
    planned poses) against the CAD (``T_P_I_cad`` (4, 4), ``isocenter_cad_px`` (2,),
    ``nominal_scales`` per depth setting) and ``bounds``."""
    b = bounds
    checks = [Check("residual_rms_mm", "RMS point-to-plane residual", cal.residual_rms_mm,
                    None, b.max_residual_rms_mm, "mm", "one flat rig seen from every pose")]
    sd = cal.std_devs
    for a in "xyz":
        k = f"rot_{a}_I_deg"
        if k in sd:
            checks.append(Check(f"std_{k}", f"σ of X's rotation about {a}_I", sd[k], None,
                                b.max_rotation_std_deg, "deg", "the refinement's covariance"))
    for a in "xyz":
        k = f"x_P_{a}"
        if k in sd:
            checks.append(Check(f"std_{k}", f"σ of the offset x along {a}_P", sd[k], None,
                                b.max_offset_std_mm, "mm", "the refinement's covariance"))
    for k in ("O_u", "O_v"):
        if k in sd:
            checks.append(Check(f"std_{k}", f"σ of the isocenter {k}", sd[k], None,
                                b.max_isocenter_std_px, "px", "the refinement's covariance"))
    T_cad = np.asarray(T_P_I_cad, dtype=np.float64)
    rot = math.degrees(float(Rotation.from_matrix(T_cad[:3, :3].T @ cal.T_P_I[:3, :3])
                             .magnitude()))
    checks.append(Check("rotation_from_cad_deg", "rotation of X from the CAD's X_CAD", rot,
                        None, b.max_rotation_from_cad_deg, "deg", "the probe's holder CAD"))
    off = float(np.linalg.norm(cal.T_P_I[:3, 3] - T_cad[:3, 3]))
    checks.append(Check("offset_from_cad_mm", "distance of x from the CAD's x_CAD", off, None,
                        b.max_offset_from_cad_mm, "mm", "the probe's holder CAD"))
    dO = float(np.hypot(*(np.asarray(cal.O_px, dtype=np.float64)
                          - np.asarray(isocenter_cad_px, dtype=np.float64))))
    checks.append(Check("isocenter_from_cad_px", "distance of O from the CAD isocenter", dO,
                        None, b.max_isocenter_from_cad_px, "px", "the scanner's CAD"))
    pct = 100.0 * b.max_scale_deviation
    for D, s in sorted(cal.scales.items()):
        nom = nominal_scales.get(float(D))
        if nom is None:
            checks.append(Check(f"scale_known_{D:g}", f"nominal scales known at depth {D:g} mm",
                                0.0, 1.0, None, "(1 = yes)", "the CAD's depth settings"))
            continue
        for axis, v, n in (("s_x", s.sx_mm_per_px, nom.sx_mm_per_px),
                           ("s_y", s.sy_mm_per_px, nom.sy_mm_per_px)):
            checks.append(Check(f"scale_{axis}_{D:g}", f"{axis} at depth {D:g} mm vs nominal",
                                100.0 * (v / n - 1.0), -pct, pct, "%",
                                f"nominal {n:.5f} mm/px: depth / display rows"))
    bad = set(cal.outliers)
    kept = [o for k, o in enumerate(observations) if k not in bad]
    n_kept = len(pose_groups(kept)) if kept else 0
    checks.append(Check("poses_kept", "robot poses kept (a line seen, not an outlier)",
                        float(n_kept), float(b.min_poses_kept), None, "",
                        f"of {n_poses_planned} planned"))
    frac = n_kept / max(int(n_poses_planned), 1)
    checks.append(Check("poses_kept_fraction", "fraction of the planned poses kept", frac,
                        b.min_kept_fraction, None, "",
                        "a wrong phantom shows no line, or another line, at most poses"))
    checks.append(flag("observable", "every refined parameter observable",
                       bool(cal.observability.observable), "the Jacobian's verdict"))
    checks.append(Check("relative_singular_value", "σ_min/σ_max of the column-scaled Jacobian",
                        cal.observability.relative_singular_value, b.min_relative_sv, None, "",
                        f"weakest: {', '.join(cal.observability.weakest) or '-'}"))
    return GateReport.of("probe", checks)
