"""Scale factors s_x, s_y (Kim et al. 2013, section II-C, the ``S`` of eq. 2).

Two sources, as in the paper:

1. the scanner's scale bars: :func:`scales_from_scale_bars` takes a ``calib.scale``
   detection (s_x, s_y mm/px read off the rulers by a fit over every tick);
2. a calibration rig of known physical dimensions (when the scale bars are not trusted):
   :func:`scales_from_known_lengths` takes pairs of pixel points whose distance in mm is known
   (e.g. string-grid strings 20 mm apart) and solves

       ``D_k² = s_x² Δu_k² + s_y² Δv_k²``     for ``(s_x², s_y²)``

   by linear least squares over k = 1..m (m ≥ 2, with segments in at least two directions).

Assumptions: pixels are rectangular (no shear), the scales are the same over the whole frame.
Units: px in, mm/px out.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from calib.probe.model import ProbeCalibrationError, Scales

__all__ = ["scales_from_known_lengths", "scales_from_scale_bars"]


def scales_from_scale_bars(detection: object) -> Scales:
    """``Scales`` from a ``calib.scale.ScaleDetection`` (or anything with sx/sy_mm_per_px)."""
    sx = float(detection.sx_mm_per_px)  # type: ignore[attr-defined]
    sy = float(detection.sy_mm_per_px)  # type: ignore[attr-defined]
    return Scales(sx, sy)


def scales_from_known_lengths(a_px: ArrayLike, b_px: ArrayLike, length_mm: ArrayLike,
                              max_condition: float = 1e6) -> Scales:
    """s_x, s_y from segments of known length imaged on a phantom.

    a_px, b_px: (m, 2) end points (u, v) px of m segments; length_mm: (m,) their true lengths D_k.
    Raises ProbeCalibrationError quoting the bad value for NaN, mismatched lengths, m < 2,
    non-positive lengths, or segments all in one direction (the 2x2 system is singular).
    """
    a = np.asarray(a_px, dtype=np.float64)
    b = np.asarray(b_px, dtype=np.float64)
    D = np.asarray(length_mm, dtype=np.float64).reshape(-1)
    if a.ndim != 2 or a.shape[1] != 2 or b.shape != a.shape or D.shape[0] != a.shape[0]:
        raise ProbeCalibrationError(
            f"a_px, b_px must be (m, 2) and length_mm (m,), got {a.shape}, {b.shape}, {D.shape}")
    if a.shape[0] < 2:
        raise ProbeCalibrationError(f"needs at least 2 segments, got {a.shape[0]}")
    for name, arr in (("a_px", a), ("b_px", b), ("length_mm", D)):
        if not np.all(np.isfinite(arr)):
            raise ProbeCalibrationError(f"{name} has non-finite values: {arr.tolist()}")
    if np.any(D <= 0.0):
        raise ProbeCalibrationError(f"length_mm must be > 0, got {D.tolist()}")
    d = b - a
    A = d * d  # rows (Δu², Δv²)
    # Row-normalise so long and short segments weigh by relative error.
    w = 1.0 / (D * D)
    Aw, yw = A * w[:, None], D * D * w
    cond = float(np.linalg.cond(Aw))
    if not math.isfinite(cond) or cond > max_condition:
        raise ProbeCalibrationError(
            f"segments do not span two directions (condition number {cond:.3g}); "
            f"image segments both along u and along v")
    s2, *_ = np.linalg.lstsq(Aw, yw, rcond=None)
    if np.any(s2 <= 0.0):
        raise ProbeCalibrationError(f"inconsistent segment lengths: s² = {s2.tolist()}")
    return Scales(float(np.sqrt(s2[0])), float(np.sqrt(s2[1])))
