"""Is the phantom a calibration needs in view? Judged from one B-mode frame, as on a real system.

The needle-guide calibration (Kim 2013 III-B) scans a 25 mm stylet segment implanted through
the guide, which lies in the image plane of a sagittal array: in the frame at the insertion pose
it is a bright, thin, straight echo about ``ℓ_s`` long. The plane rig of the probe calibration
images as a bright line across the whole array (55 mm); gelatin shows speckle and round
inclusions; an empty tank shows nothing. This module finds the bright elongated echoes of a
frame and measures them in mm with the active probe calibration's scales:

1. smooth (Gaussian, ``sigma_px``), threshold at ``max((median + p99.9) / 2, median + min_rise)``
   of the grey levels inside the image sector (the stylet's and the plane's echoes are the
   brightest structures, far above speckle);
2. a morphological closing (``close_px``) bridges the gaps speckle leaves in an echo, then
   8-connected components; each one's principal axis in mm (``u`` scaled by ``s_x``, ``v`` by
   ``s_y``): length = extent along it, width = 4 σ across it;
3. elongated components (length ≥ ``min_elongation`` × width) are the candidate segments.

:func:`stylet_in_view` turns the longest one into a :class:`~calib.gates.check.Check` of its
length against ``[0.5, 1.5] ℓ_s`` (the stylet may leave the thin beam slab at one end) and
says what the frame shows instead.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from calib.gates.check import Check

__all__ = ["BrightSegment", "StyletView", "bright_segments", "stylet_in_view"]


@dataclass(frozen=True)
class BrightSegment:
    """A bright elongated echo: length and width in mm, pixel count, centre (u, v) px."""

    length_mm: float
    width_mm: float
    n_px: int
    centre_px: tuple[float, float]


def bright_segments(image: NDArray[np.uint8], sx_mm_per_px: float, sy_mm_per_px: float,
                    mask: NDArray[np.bool_] | None = None, *, sigma_px: float = 1.5,
                    min_rise: float = 40.0, min_px: int = 10, min_elongation: float = 4.0,
                    close_px: int = 7) -> list[BrightSegment]:
    """The elongated bright echoes of ``image`` (H, W) uint8, longest first (module docstring).

    mask: (H, W) the image sector (None: the whole frame); sx/sy: mm per px.
    """
    img = np.asarray(image)
    if img.ndim != 2 or img.dtype != np.uint8:
        raise ValueError(f"image must be a 2-D uint8 frame, got {img.dtype} {img.shape}")
    m = np.ones(img.shape, bool) if mask is None else np.asarray(mask, bool)
    if m.shape != img.shape or not m.any():
        raise ValueError(f"mask must be a non-empty {img.shape} boolean array")
    f = cv2.GaussianBlur(img.astype(np.float32), (0, 0), sigma_px)
    vals = f[m]
    bg = float(np.median(vals))
    thr = max(0.5 * (bg + float(np.percentile(vals, 99.9))), bg + min_rise)
    bw = ((f > thr) & m).astype(np.uint8)
    # bridge the gaps speckle leaves in a bright echo (a stylet broken in two is one stylet)
    closed = cv2.morphologyEx(
        bw, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (close_px, close_px)))
    bw = np.where(m, closed, 0).astype(np.uint8)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(bw, connectivity=8)
    out: list[BrightSegment] = []
    for i in range(1, n):
        if stats[i, cv2.CC_STAT_AREA] < min_px:
            continue
        vv, uu = np.nonzero(lab == i)
        P = np.stack([uu * sx_mm_per_px, vv * sy_mm_per_px], axis=1)
        c = P.mean(axis=0)
        evals, evecs = np.linalg.eigh(np.cov((P - c).T))
        t = (P - c) @ evecs[:, 1]
        length = float(t.max() - t.min())
        width = 4.0 * float(np.sqrt(max(float(evals[0]), 0.0)))
        if length >= min_elongation * max(width, 0.25):
            out.append(BrightSegment(length, width, int(P.shape[0]),
                                     (float(uu.mean()), float(vv.mean()))))
    return sorted(out, key=lambda s: -s.length_mm)


@dataclass(frozen=True)
class StyletView:
    """The verdict on one frame: the check (longest bright segment's length, 0 if none), what
    the frame shows in words, and the segment itself."""

    check: Check
    seen: str
    segment: BrightSegment | None


def stylet_in_view(image: NDArray[np.uint8], sx_mm_per_px: float, sy_mm_per_px: float,
                   mask: NDArray[np.bool_] | None, stylet_length_mm: float,
                   window: tuple[float, float] = (0.5, 1.5)) -> StyletView:
    """Whether the frame at the insertion pose shows a segment as long as the stylet."""
    segs = bright_segments(image, sx_mm_per_px, sy_mm_per_px, mask)
    seg = segs[0] if segs else None
    lo, hi = window[0] * stylet_length_mm, window[1] * stylet_length_mm
    length = 0.0 if seg is None else seg.length_mm
    if seg is None:
        seen = "no bright straight echo (no stylet, or the probe is not at the insertion pose)"
    elif length > hi:
        seen = (f"a bright line {length:.0f} mm long (the plane rig, or a string of the grid), "
                f"not a {stylet_length_mm:g} mm segment")
    elif length < lo:
        seen = f"only a short bright echo ({length:.1f} mm)"
    else:
        seen = f"a bright segment {length:.1f} mm long"
    check = Check("stylet_in_view_mm", "longest bright straight echo in the frame at the start "
                  "pose", length, lo, hi, "mm",
                  f"the {stylet_length_mm:g} mm stylet lies in the image plane of the "
                  "insertion pose")
    return StyletView(check, seen, seg)
