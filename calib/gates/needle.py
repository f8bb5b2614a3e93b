"""Plausibility gates of the needle-guide calibration (Kim 2013 III-B).

What is known before the stylet scan is fitted:

* the stylet segment's length ``ℓ_s`` (25 mm in the paper, a cut piece of an 18 Ga stylet,
  ± its cutting tolerance); the fitted segment's length is measured from two ends, each found
  to within about ``end_tolerance_voxels`` voxels of the reconstruction, so
  ``|ℓ − ℓ_s| ≤ cut + 2 · end_tolerance_voxels · h`` with ``h`` the voxel size;
* a thin segment of length ``ℓ_s`` occupies at least ``ℓ_s / h`` voxels (one per voxel along
  it); ``min_voxels_per_length`` times that bounds the bright component from below (a stray
  speckle cluster is smaller);
* the segment is ONE straight line: the RANSAC inlier fraction of the component's voxels
  (``StyletFit.inlier_fraction``) is high; a plane or a speckled block is not a line;
* the guide bracket's CAD: the guide direction ``ᴾg`` lies within a cone of half-angle
  ``cone_half_angle_deg`` about the CAD direction ``ᴾg_CAD``; the needle point ``ᴾq`` of a
  fully inserted needle of length ``ℓ`` lies near ``ᴾq_CAD + (ℓ − ℓ_CAD) ᴾg_CAD`` (the CAD
  point for the CAD needle ``ℓ_CAD``, moved along the guide, the paper's ``q' = q + λ g``):
  within ``q_radial_tolerance_mm`` across the CAD line and ``q_axial_tolerance_mm`` along it
  (the bracket's envelope);
* the residual: the RMS distance of the segment's voxels to the fitted axis (``rms_mm`` of the
  line fit) is below ``max_residual_rms_mm`` (a 0.4 mm wire blurred by the beam).

Units: mm, degrees in the bounds (converted here), frames P (probe) and R (robot).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from calib.gates.check import Check, GateReport
from calib.needle import NeedleGuideCalibration, StyletFit

__all__ = ["NeedleGuideBounds", "needle_guide_gates", "stylet_length_tolerance_mm"]


@dataclass(frozen=True)
class NeedleGuideBounds:
    """The known stylet and guide bracket, and the tolerances (see the module docstring).

    stylet_length_mm: ``ℓ_s``; stylet_cut_tolerance_mm; end_tolerance_voxels;
    min_voxels_per_length; min_inlier_fraction; g_cad_P (3,) the CAD guide direction (any
    length); cone_half_angle_deg; q_cad_P_mm (3,) the CAD needle point of the
    ``cad_needle_length_mm`` needle; q_radial_tolerance_mm / q_axial_tolerance_mm;
    max_residual_rms_mm.
    """

    stylet_length_mm: float = 25.0
    stylet_cut_tolerance_mm: float = 0.5
    end_tolerance_voxels: float = 2.0
    min_voxels_per_length: float = 2.0
    min_inlier_fraction: float = 0.7
    g_cad_P: tuple[float, float, float] = (0.25, 0.0, 1.0)
    cone_half_angle_deg: float = 5.0
    q_cad_P_mm: tuple[float, float, float] = (35.0, 0.0, 45.0)
    cad_needle_length_mm: float = 200.0
    q_radial_tolerance_mm: float = 3.0
    q_axial_tolerance_mm: float = 5.0
    max_residual_rms_mm: float = 0.3


def stylet_length_tolerance_mm(bounds: NeedleGuideBounds, voxel_mm: float) -> float:
    """``cut + 2 · end_tolerance_voxels · h``: the half-width of the stylet length's window."""
    return bounds.stylet_cut_tolerance_mm + 2.0 * bounds.end_tolerance_voxels * float(voxel_mm)


def _unit(v: ArrayLike) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64).reshape(3)
    n = float(np.linalg.norm(a))
    if not n > 0.0:
        raise ValueError(f"a CAD direction must be non-zero, got {a}")
    return a / n


def needle_guide_gates(fit: StyletFit, guide: NeedleGuideCalibration, voxel_mm: float,
                       bounds: NeedleGuideBounds) -> GateReport:
    """Check a stylet fit and the guide ``(ᴾg, ᴾq)`` derived from it against ``bounds``.

    fit: the segment found in the scan (R); guide: the calibration in P (its
    ``needle_length_mm`` is the ``ℓ`` of the needle the stylet stands for); voxel_mm: the
    scan's voxel size ``h`` (the largest spacing when not isotropic).
    """
    h = float(voxel_mm)
    ls = bounds.stylet_length_mm
    tol = stylet_length_tolerance_mm(bounds, h)
    g_cad = _unit(bounds.g_cad_P)
    lam = guide.needle_length_mm - bounds.cad_needle_length_mm
    q_exp = np.asarray(bounds.q_cad_P_mm, dtype=np.float64) + lam * g_cad
    dq = guide.q_P - q_exp
    axial = float(dq @ g_cad)
    radial = float(np.linalg.norm(dq - axial * g_cad))
    angle = math.degrees(math.acos(max(-1.0, min(1.0, float(guide.g_P @ g_cad)))))
    min_vox = math.ceil(bounds.min_voxels_per_length * ls / h)
    checks = [
        Check("stylet_length_mm", "stylet length ℓ", fit.length_mm, ls - tol, ls + tol, "mm",
              f"the {ls:g} mm stylet ± {tol:.2f} mm: {bounds.stylet_cut_tolerance_mm:g} mm "
              f"cut + 2 ends × {bounds.end_tolerance_voxels:g} voxels of {h:g} mm"),
        Check("stylet_voxels", "voxels in the stylet's bright component", float(fit.n_voxels),
              float(min_vox), None, "",
              f"{bounds.min_voxels_per_length:g} per voxel length of a {ls:g} mm segment at "
              f"{h:g} mm voxels"),
        Check("stylet_inlier_fraction", "fraction of the bright voxels on one straight line",
              fit.inlier_fraction, bounds.min_inlier_fraction, None, "",
              "a stylet is one straight segment; a plane or a speckled block is not"),
        Check("guide_cone_deg", "angle of ᴾg from the CAD guide direction", angle, None,
              bounds.cone_half_angle_deg, "deg",
              f"the guide bracket's cone about ᴾg_CAD = "
              f"[{', '.join(f'{x:.3f}' for x in g_cad)}]"),
        Check("q_radial_mm", "distance of ᴾq from the CAD guide line", radial, None,
              bounds.q_radial_tolerance_mm, "mm", "the guide bracket's envelope"),
        Check("q_axial_mm", "offset of ᴾq along the CAD guide from the CAD needle point",
              axial, -bounds.q_axial_tolerance_mm, bounds.q_axial_tolerance_mm, "mm",
              f"the bracket's envelope for a {guide.needle_length_mm:g} mm needle"),
        Check("residual_rms_mm", "RMS distance of the stylet voxels to the fitted axis",
              fit.axis.rms_mm, None, bounds.max_residual_rms_mm, "mm",
              "a thin wire blurred by the beam"),
    ]
    return GateReport.of("needle guide", checks)
