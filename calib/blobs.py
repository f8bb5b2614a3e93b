"""Centre of gravity of the instrument's blob (Vitrani & Morel, section II-A and eq. 3).

Model (Vitrani's simplification): the centre of gravity G of the blob that the instrument rod
makes in the image is the image of the point M where the rod's axis meets the image plane;
s_mes = (u_G, v_G) px is the measurement fed to the hand-eye identification (eq. 3).

Pipeline: Gaussian smoothing (speckle), background = median of the frame (of its lit pixels
when less than half of it is black: then the black is outside a sector's field of view),
binarisation at half-way between background and the brightest smoothed pixel, connected
components; the component with the largest integrated brightness above the threshold is the
instrument (scanner overlays are thin and rejected by size, speckle grains are faint).  Its
centroid is re-measured with weights min(1, (I - t) / (I_peak - t)) (I smoothed), which is
intensity-weighted at the blob's rim — sub-pixel — and flat inside, so speckle inside the blob
does not pull G.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from calib.echo_filters import (
    DEFAULT_SPACING_MM_PER_PX,
    check_spacing,
    compact_tophat,
    noise_floor,
)
from calib.lines import check_gray_image


@dataclass(frozen=True)
class BlobDetection:
    """The instrument's blob: centroid G (px, sub-pixel), area (px above threshold),
    contrast (gray levels of the smoothed peak above background), and the bounding box
    (u0, v0, u1, v1) half-open."""

    centroid_px: tuple[float, float]
    area_px: int
    contrast: float
    bbox: tuple[int, int, int, int]


def detect_blob(image: NDArray[np.uint8], *, sigma_px: float = 2.0, min_contrast: float = 40.0,
                min_area_px: int = 12, max_area_px: int = 40000,
                min_snr: float = 8.0, min_width_px: int = 8,
                max_aspect: float = 4.0) -> BlobDetection | None:
    """Find the instrument's cross-section and its intensity-weighted centroid.

    image: (H, W) uint8 frame.  sigma_px: Gaussian smoothing; min_contrast: least smoothed peak
    above the background (gray levels); min_snr: least peak height in units of the smoothed
    background's robust standard deviation; min_area_px / max_area_px: accepted blob areas;
    min_width_px: least width and height of its bounding box (rejects the scanner's thin ruler
    ticks; the 3 mm rod is >= 14 px across at the coarsest 0.22 mm/px); max_aspect: longest
    over shortest side of the box (rejects the scanner's grey bar and text rows: the rod's
    section is an ellipse of aspect 1/cos of its tilt, 1.3 at 40°, before the PSF rounds it).
    Returns None if no component passes (blank, saturated or noise-only frames).
    """
    img = check_gray_image(image)
    if sigma_px <= 0 or not np.isfinite(sigma_px):
        raise ValueError(f"sigma_px must be positive, got {sigma_px!r}")
    sm = cv2.GaussianBlur(img, (0, 0), sigma_px)
    # Background statistics of the smoothed frame from every other pixel of every other row:
    # the smoothing has made neighbours alike, the median and quartiles do not change.
    hist = cv2.calcHist([np.ascontiguousarray(sm[::2, ::2])], [0], None, [256],
                        [0, 256]).ravel() * 4.0
    if hist[0] < 0.5 * hist.sum():
        # Black outside a sector's field of view is not background; black water is.
        hist[0] = 0.0
    cum = np.cumsum(hist)
    if cum[-1] < 100:
        return None
    bg = float(np.searchsorted(cum, 0.5 * cum[-1]))
    q1, q3 = (float(np.searchsorted(cum, q * cum[-1])) for q in (0.25, 0.75))
    noise = (q3 - q1) / 1.349  # robust std of the smoothed background
    peak = float(sm.max())
    if peak - bg < max(min_contrast, min_snr * noise):
        return None
    thr = bg + 0.5 * (peak - bg)
    mask = (sm > thr).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStatsWithAlgorithm(
        mask, 8, cv2.CV_32S, cv2.CCL_GRANA)
    if n <= 1:
        return None
    # Integrated brightness above the threshold of every component at once.
    nz = cv2.findNonZero(mask).reshape(-1, 2)
    lab_nz = labels[nz[:, 1], nz[:, 0]]
    mass = np.bincount(lab_nz, sm[nz[:, 1], nz[:, 0]].astype(np.float64) - thr, n)
    area = stats[:, cv2.CC_STAT_AREA]
    bw, bh = stats[:, cv2.CC_STAT_WIDTH], stats[:, cv2.CC_STAT_HEIGHT]
    ok = ((area >= min_area_px) & (area <= max_area_px) & (np.minimum(bw, bh) >= min_width_px)
          & (np.maximum(bw, bh) <= max_aspect * np.minimum(bw, bh)))
    ok[0] = False
    best = int(np.argmax(np.where(ok, mass, -np.inf))) if np.any(ok) else -1
    if best < 0:
        return None
    x, y, w, h = (int(stats[best, k]) for k in (cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP,
                                                cv2.CC_STAT_WIDTH, cv2.CC_STAT_HEIGHT))
    # Re-measure around the component with its own peak (a dim blob next to a bright overlay).
    pad = int(np.ceil(3 * sigma_px))
    u0, v0 = max(x - pad, 0), max(y - pad, 0)
    u1, v1 = min(x + w + pad, img.shape[1]), min(y + h + pad, img.shape[0])
    patch = sm[v0:v1, u0:u1].astype(np.float64)
    lab = labels[v0:v1, u0:u1]
    local_peak = float(patch[lab == best].max())
    t = bg + 0.5 * (local_peak - bg)
    # Keep the chosen component (dilated by the smoothing reach), not its neighbours.
    own = cv2.dilate((lab == best).astype(np.uint8), np.ones((2 * pad + 1, 2 * pad + 1),
                                                             np.uint8)) > 0
    wts = np.clip((patch - t) / max(local_peak - t, 1e-6), 0.0, 1.0) * own
    s = float(wts.sum())
    if s <= 0.0:
        return None
    vv, uu = np.mgrid[v0:v1, u0:u1]
    cu = float((wts * uu).sum() / s)
    cv = float((wts * vv).sum() / s)
    n_px = int(np.count_nonzero(wts > 0))
    return BlobDetection((cu, cv), n_px, local_peak - bg, (u0, v0, u1, v1))


@dataclass(frozen=True)
class Blob:
    """One compact echo: centroid (px, sub-pixel, weighted by the filtered intensity),
    intensity (sum of the filtered gray levels / 255, PLUS's "dot intensity"), area (px),
    peak (filtered gray levels) and bbox (u0, v0, u1, v1) half-open."""

    centroid_px: tuple[float, float]
    intensity: float
    area_px: int
    peak: float
    bbox: tuple[int, int, int, int]


def find_blobs(image: NDArray[np.uint8], *, spacing_mm_per_px: float = DEFAULT_SPACING_MM_PER_PX,
               roi: tuple[int, int, int, int] | None = None, bar_mm: float = 2.0,
               disc_radius_mm: float = 0.5, threshold_fraction: float = 0.1,
               min_snr: float = 6.0, min_level: float = 8.0, border_px: int = 4,
               max_blobs: int = 64) -> list[Blob]:
    """Every compact echo of a frame (wire or rod cross-sections), strongest first.

    Model: a compact echo is a bright region smaller than ``bar_mm`` in every direction and
    at least ``disc_radius_mm`` thick (:func:`calib.echo_filters.compact_tophat`); planes,
    walls, the scanner's text and rulers are removed by that filter.  The filtered frame is
    thresholded at the larger of ``threshold_fraction`` of its range (PLUS's
    ThresholdImagePercent) and its own noise floor (``min_snr`` robust sigmas above the median
    of its lit pixels, and at least ``min_level`` gray levels), and each 8-connected region is
    one blob, its centroid weighted by the filtered gray levels.

    spacing_mm_per_px: approximate pixel size (the probe profile's, or the scanner's ruler);
    roi: (u0, v0, u1, v1) half-open box to search; border_px: blobs touching the box's border
    by less than this are dropped (cut by the frame's edge); max_blobs: strongest kept.
    """
    img = check_gray_image(image)
    s = check_spacing(spacing_mm_per_px)
    if not 0.0 < threshold_fraction < 1.0:
        raise ValueError(f"threshold_fraction must be in (0, 1), got {threshold_fraction!r}")
    u0, v0 = 0, 0
    if roi is not None:
        u0, v0, u1, v1 = (int(x) for x in roi)
        if not (0 <= u0 < u1 <= img.shape[1] and 0 <= v0 < v1 <= img.shape[0]):
            raise ValueError(f"roi {roi!r} is not inside the image of shape {img.shape}")
        img = np.ascontiguousarray(img[v0:v1, u0:u1])
    work = compact_tophat(img, s, bar_mm=bar_mm, disc_radius_mm=disc_radius_mm)
    lo, hi = cv2.minMaxLoc(work)[:2]
    floor = noise_floor(work[::4, ::4], lit_only=False)
    thr = max(lo + threshold_fraction * (hi - lo), floor.level + min_snr * floor.sigma,
              float(min_level))
    if hi < thr:
        return []
    mask = np.asarray(cv2.threshold(work, math.ceil(thr) - 1, 1, cv2.THRESH_BINARY)[1],
                      dtype=np.uint8)  # work >= thr, work integer
    n, labels = cv2.connectedComponentsWithAlgorithm(mask, 8, cv2.CV_32S, cv2.CCL_GRANA)
    if n <= 1:
        return []
    nz = cv2.findNonZero(mask).reshape(-1, 2)
    uu, vv = nz[:, 0].astype(np.int64), nz[:, 1].astype(np.int64)
    lab = labels[vv, uu]
    order = np.argsort(lab, kind="stable")
    lab, uu, vv = lab[order], uu[order], vv[order]
    w = work[vv, uu].astype(np.float64)
    starts = np.flatnonzero(np.r_[True, lab[1:] != lab[:-1]])
    tot = np.add.reduceat(w, starts)
    cu = np.add.reduceat(w * uu, starts) / tot
    cv = np.add.reduceat(w * vv, starts) / tot
    area = np.diff(np.r_[starts, lab.size])
    pk = np.maximum.reduceat(w, starts)
    umin, umax = np.minimum.reduceat(uu, starts), np.maximum.reduceat(uu, starts) + 1
    vmin, vmax = np.minimum.reduceat(vv, starts), np.maximum.reduceat(vv, starts) + 1
    h, wd = img.shape
    keep = ((umin >= border_px) & (vmin >= border_px) & (umax <= wd - border_px)
            & (vmax <= h - border_px))
    sel = np.flatnonzero(keep)
    sel = sel[np.argsort(-tot[sel], kind="stable")][:max_blobs]
    cols = [(cu[sel] + u0).tolist(), (cv[sel] + v0).tolist(), (tot[sel] / 255.0).tolist(),
            area[sel].tolist(), pk[sel].tolist(), (umin[sel] + u0).tolist(),
            (vmin[sel] + v0).tolist(), (umax[sel] + u0).tolist(), (vmax[sel] + v0).tolist()]
    return [Blob((a, b), c, d, e, (f, g, h_, i_))
            for a, b, c, d, e, f, g, h_, i_ in zip(*cols, strict=True)]
