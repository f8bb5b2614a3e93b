"""Morphological filters that separate the echoes a detector wants from the rest of a B-mode frame.

Shared by the line, blob and fiducial detectors.  All work on uint8 frames as a frame grabber
delivers them (log-compressed B-mode, scanner overlay included) and are sized in millimetres
through an approximate pixel spacing, so the same physical settings hold for any probe, depth
and frame size:

- ``compact_tophat``: what is left after removing every structure that holds a straight bar of
  ``bar_mm`` in any of four directions (0°, 45°, 90°, 135°) and every structure thinner than a
  disc of ``disc_radius_mm``.  Long echoes (planes, walls, the sector's edge) and thin overlay
  strokes (text, rulers) go; compact echoes (wire and rod cross-sections) stay.  This is the
  morphology of PLUS Toolkit's fiducial segmentation (``PlusFidSegmentation``: bar openings
  subtracted in four directions, then an opening by a circle), written here with OpenCV.
- ``ridge_tophat``: white top-hat along the beam (v): removes what is thicker along v than
  ``max_thickness_mm`` (tissue regions, shadows' edges, broad gain changes) and keeps ridges
  (plane echoes, walls, fascia) whatever their brightness.
- ``noise_floor``: robust level and spread of a frame's background (median and MAD-sigma of
  its lit pixels), the scale that the detectors' thresholds are expressed in.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

DEFAULT_SPACING_MM_PER_PX = 0.2
"""Used where no spacing is known: the middle of TRUS and linear-probe B-mode (0.08-0.4 mm/px)."""


def check_spacing(spacing_mm_per_px: float) -> float:
    """Return the spacing as a float if it is a plausible B-mode pixel size, else raise."""
    s = float(spacing_mm_per_px)
    if not np.isfinite(s) or not 0.01 <= s <= 2.0:
        raise ValueError(f"spacing_mm_per_px must be in [0.01, 2] mm/px, got {spacing_mm_per_px!r}")
    return s


def px(length_mm: float, spacing_mm_per_px: float, least: int = 1) -> int:
    """A length in mm as a whole number of px (at least ``least``)."""
    return max(least, round(length_mm / spacing_mm_per_px))


@dataclass(frozen=True)
class NoiseFloor:
    """Background of a frame: ``level`` (median gray level of the lit pixels), ``sigma``
    (1.4826 x MAD, gray levels), ``lit_fraction`` (pixels above 0)."""

    level: float
    sigma: float
    lit_fraction: float


def noise_floor(image: NDArray[np.uint8], *, lit_only: bool = True) -> NoiseFloor:
    """Median and MAD-sigma of the frame's pixels, from its histogram.

    lit_only: only the non-zero pixels (a raw frame: zero is outside the field of view);
    False for a filtered frame, whose zeros are the background."""
    hist = cv2.calcHist([image], [0], None, [256], [0, 256]).ravel()
    total = float(hist.sum())
    lit = hist.copy()
    if lit_only:
        lit[0] = 0.0
    n = float(lit.sum())
    if n < 1.0:
        return NoiseFloor(0.0, 0.0, 0.0)
    cum = np.cumsum(lit)
    med = float(np.searchsorted(cum, 0.5 * n))
    dev = np.abs(np.arange(256) - med)
    order = np.argsort(dev, kind="stable")
    cdev = np.cumsum(lit[order])
    mad = float(dev[order][np.searchsorted(cdev, 0.5 * n)])
    return NoiseFloor(med, 1.4826 * mad, n / total)


def _line_kernel(length: int, direction: int) -> NDArray[np.uint8]:
    if direction == 0:
        return np.ones((1, length), np.uint8)
    if direction == 90:
        return np.ones((length, 1), np.uint8)
    k = np.eye(length, dtype=np.uint8)
    return k if direction == 45 else np.ascontiguousarray(k[:, ::-1])


def compact_tophat(image: NDArray[np.uint8], spacing_mm_per_px: float, *, bar_mm: float = 2.0,
                   disc_radius_mm: float = 0.5) -> NDArray[np.uint8]:
    """The frame minus its bar openings (0/45/90/135°), then opened by a disc (see module doc).

    bar_mm: structures containing a straight bar this long (mm) are removed; pick it above
    the largest compact echo wanted.  disc_radius_mm: structures thinner than this disc go.
    """
    s = check_spacing(spacing_mm_per_px)
    length = 2 * px(bar_mm, s) + 1
    work = image
    for direction in (0, 45, 90, 135):
        opened = cv2.morphologyEx(work, cv2.MORPH_OPEN, _line_kernel(length, direction),
                                  borderType=cv2.BORDER_CONSTANT, borderValue=0)
        work = np.asarray(cv2.subtract(work, opened), dtype=np.uint8)
    r = px(disc_radius_mm, s)
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    return np.asarray(cv2.morphologyEx(work, cv2.MORPH_OPEN, disc), dtype=np.uint8)


def ridge_tophat(image: NDArray[np.uint8], max_thickness_px: int) -> NDArray[np.uint8]:
    """White top-hat along v with a vertical bar of ``2 * max_thickness_px + 1``: keeps bright
    structures thinner than that along the beam (ridges), removes broad ones."""
    length = 2 * max(1, int(max_thickness_px)) + 1
    k = np.ones((length, 1), np.uint8)
    return np.asarray(cv2.morphologyEx(image, cv2.MORPH_TOPHAT, k), dtype=np.uint8)
