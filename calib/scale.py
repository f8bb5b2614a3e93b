"""Pixel scales s_x, s_y from the scanner's scale bars (Kim et al. 2013, section II-C).

Assumptions: the scanner draws a depth ruler (short horizontal ticks stacked along v, in a band of
columns at the side of the picture) and a lateral ruler (short vertical ticks along u, in a band
of rows above the picture), each with ticks every ``tick_spacing_mm`` mm; the bands hold nothing
else.  Model: the tick centres along each axis are ``p_k = p_0 + k * tick_spacing_mm / s``
(k = 0, 1, ...), so a straight-line fit of centre against tick index gives px/tick and
s = tick_spacing_mm / slope.  As the paper notes, precision is highest when the longest feature
of the bar is used: the fit uses every tick, from the first to the last.

Unknowns: s_x (mm/px along u) and s_y (mm/px along v) of eq. 2, for the depth setting shown.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from calib.lines import check_gray_image


@dataclass(frozen=True)
class ScaleBarLayout:
    """Where the scanner draws its rulers on the 720x576 frame (px, half-open bands).

    depth_ruler_cols: columns [u0, u1) holding the depth ruler's horizontal ticks.
    lateral_ruler_rows: rows [v0, v1) holding the lateral ruler's vertical ticks.
    major_tick_len_px / minor_tick_len_px: dash lengths; every ``major_every``-th tick is major.
    tick_width_px: dash thickness across its length (drawn anti-aliased at sub-pixel positions).
    """

    depth_ruler_cols: tuple[int, int] = (694, 708)
    lateral_ruler_rows: tuple[int, int] = (14, 28)
    major_tick_len_px: int = 12
    minor_tick_len_px: int = 7
    major_every: int = 2
    tick_width_px: float = 2.0
    tick_spacing_mm: float = 5.0


DEFAULT_LAYOUT = ScaleBarLayout()


@dataclass(frozen=True)
class RulerFit:
    """Fit of one ruler: px per tick, tick count, RMS residual of the tick centres (px)."""

    mm_per_px: float
    px_per_tick: float
    first_tick_px: float
    n_ticks: int
    residual_rms_px: float


@dataclass(frozen=True)
class ScaleDetection:
    """s_x, s_y (mm/px) of eq. 2 read off the rulers, with each ruler's fit."""

    sx_mm_per_px: float
    sy_mm_per_px: float
    lateral: RulerFit
    depth: RulerFit


def _tick_centres(profile: NDArray[np.float64], min_contrast: float) -> NDArray[np.float64]:
    """Background-subtracted intensity centroids of the bright runs of a 1-D profile."""
    bg = float(np.median(profile))
    peak = float(profile.max())
    if peak - bg < min_contrast:
        return np.empty(0)
    w = profile - (bg + 0.2 * (peak - bg))
    on = w > 0.0
    edges = np.flatnonzero(np.diff(np.concatenate(([0], on.astype(np.int8), [0]))))
    starts, stops = edges[0::2], edges[1::2]
    centres = []
    for a, b in zip(starts, stops, strict=True):
        lo, hi = max(a - 1, 0), min(b + 1, profile.size)
        ww = np.clip(profile[lo:hi] - bg, 0.0, None)
        s = float(ww.sum())
        if s > 0.0:
            centres.append(float((ww * np.arange(lo, hi)).sum() / s))
    return np.asarray(centres)


def _fit_ruler(centres: NDArray[np.float64], tick_spacing_mm: float) -> RulerFit | None:
    """Straight-line fit of tick centre against tick index.  The tick pitch is the median gap;
    the ticks are the largest set of centres on one lattice of that pitch (within a quarter
    pitch), so a tick hidden by a marker is skipped and a mark between ticks (a focus marker,
    a text row crossing the band) is left out."""
    if centres.size < 3:
        return None
    step = float(np.median(np.diff(centres)))
    if step <= 1.0:
        return None
    best: NDArray[np.bool_] | None = None
    for ref in centres:
        frac = (centres - ref) / step
        on = np.abs(frac - np.rint(frac)) < 0.25
        if best is None or int(on.sum()) > int(best.sum()):
            best = on
    if best is None or int(best.sum()) < 3:
        return None
    keep = best
    for _ in range(2):  # refit, then keep the ticks within a tenth of the pitch of the fit
        c = centres[keep]
        k = np.rint((c - c[0]) / step)
        if np.any(np.diff(k) < 1) or c.size < 3:
            return None
        A = np.column_stack([np.ones_like(k), k])
        (p0, slope), *_ = np.linalg.lstsq(A, c, rcond=None)
        step = float(slope)
        kk = np.rint((centres - p0) / step)
        keep = np.abs(centres - (p0 + step * kk)) < 0.1 * step
    c = centres[keep]
    if c.size < 3:
        return None
    k = np.rint((c - p0) / step)
    A = np.column_stack([np.ones_like(k), k])
    (p0, slope), *_ = np.linalg.lstsq(A, c, rcond=None)
    res = c - (p0 + slope * k)
    rms = float(np.sqrt(np.mean(res**2)))
    if rms > 0.1 * slope:
        return None
    return RulerFit(tick_spacing_mm / float(slope), float(slope), float(p0), int(c.size), rms)


def read_ruler(image: NDArray[np.uint8], band: tuple[int, int], axis: str,
               tick_spacing_mm: float, *, min_contrast: float = 12.0) -> RulerFit | None:
    """One ruler of the scanner's overlay: ``axis`` "v" for a depth ruler (ticks stacked along
    v in the columns ``band``), "u" for a lateral one (ticks along u in the rows ``band``);
    mm per px from every tick (paper II-C), or None when fewer than 3 evenly spaced ticks."""
    img = check_gray_image(image)
    a, b = band
    if axis == "v":
        if not 0 <= a < b <= img.shape[1]:
            raise ValueError(f"band {band} outside the image's columns (0, {img.shape[1]})")
        profile = img[:, a:b].astype(np.float64).max(axis=1)
    elif axis == "u":
        if not 0 <= a < b <= img.shape[0]:
            raise ValueError(f"band {band} outside the image's rows (0, {img.shape[0]})")
        profile = img[a:b, :].astype(np.float64).max(axis=0)
    else:
        raise ValueError(f"axis must be 'u' or 'v', got {axis!r}")
    if not np.isfinite(tick_spacing_mm) or tick_spacing_mm <= 0:
        raise ValueError(f"tick_spacing_mm must be positive, got {tick_spacing_mm!r}")
    return _fit_ruler(_tick_centres(profile, min_contrast), tick_spacing_mm)


def detect_scale(image: NDArray[np.uint8], layout: ScaleBarLayout = DEFAULT_LAYOUT, *,
                 min_contrast: float = 40.0) -> ScaleDetection | None:
    """Read s_x and s_y (mm/px) from the rulers drawn by the scanner (paper II-C).

    image: (H, W) uint8 frame.  layout: where the rulers are and their tick spacing in mm.
    Returns None if either ruler has fewer than 3 ticks or is not evenly spaced.
    """
    img = check_gray_image(image)
    u0, u1 = layout.depth_ruler_cols
    v0, v1 = layout.lateral_ruler_rows
    if not (0 <= u0 < u1 <= img.shape[1] and 0 <= v0 < v1 <= img.shape[0]):
        raise ValueError(f"ruler bands {layout.depth_ruler_cols}, {layout.lateral_ruler_rows} "
                         f"outside the image of shape {img.shape}")
    depth_profile = img[:, u0:u1].astype(np.float64).mean(axis=1)
    lateral_profile = img[v0:v1, :].astype(np.float64).mean(axis=0)
    fit_v = _fit_ruler(_tick_centres(depth_profile, min_contrast * 0.3), layout.tick_spacing_mm)
    fit_u = _fit_ruler(_tick_centres(lateral_profile, min_contrast * 0.3), layout.tick_spacing_mm)
    if fit_u is None or fit_v is None:
        return None
    return ScaleDetection(fit_u.mm_per_px, fit_v.mm_per_px, fit_u, fit_v)
