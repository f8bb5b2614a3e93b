"""Detection of a plane's line in a B-mode frame (Kim et al. 2013, section III-A), on frames as a
frame grabber delivers them.

The paper: "the image is first eroded to sharpen the line, and pixels belonging to the line were
detected by edge detection.  A line was then fitted to the detected pixels using the RANSAC
method."  Real frames break that recipe in ways the paper's did not show: black water with no
speckle at all, saturated echoes 5-15 px thick, reverberation copies of the plane below it, the
scanner's text, rulers and colour bar, other reflectors (the tank's floor, a phantom's walls,
tissue layers).  So the line is found in three stages, each with a reason to give up:

1. **Ridges** (half resolution, Gaussian pyramid level 1).  A white top-hat with a square of
   ``2 · max_thickness`` removes everything thicker than an echo in every direction (tissue
   regions, shadows' edges, gain and TGC slopes) and keeps ridges of any brightness; a pixel is
   a ridge crest if it is a local maximum across v (or across u, for steep lines) and stands
   ``min_snr`` robust sigmas above the ridge map's own noise floor (and ``min_contrast / 2``
   gray levels: black water has no noise to speak of).
2. **Candidates.**  A Hough transform of the crests gives the straight lines with the most
   support; each is followed along its length: the longest run of crests within ±2 px, with
   gaps no longer than ``max_gap_px``, is the candidate's extent, its median ridge height its
   strength.  Candidates shorter than ``min_length_px`` are dropped.  Of the rest, the strongest
   (length x height) wins, except that a weaker near-parallel candidate *nearer the transducer*
   (smaller v) is preferred to it when its strength is at least ``reverb_ratio`` of the
   strongest: a plane's reverberation copies lie below it and the tank floor lies below the rig,
   so the first strong echo along the beam is the plane.  A candidate of comparable strength at
   another angle makes the frame ambiguous ("two lines").
3. **Sub-pixel fit** (full resolution), within the candidate's extent only:

   a. along each column (each row if the line is steeper than 45°) the ridge centre is the
      intensity-weighted centroid of the pixels above half the local peak height in a window
      around the coarse line (the ridge profile across a plane echo is symmetric: axial PSF ⊗
      beam thickness, and a saturated echo's plateau is centred too, so its centroid is
      unbiased);
   b. a total-least-squares line through these centres (principal axis of the point cloud),
      iterated with 3-sigma rejection of outlying centres;
   c. checks: extent (``min_length_px``), contrast (``min_contrast``), thickness (at least
      ``min_thickness_px`` at half height: overlay strokes are 1-2 px, echoes are blurred by the
      PSF), straightness (sagitta of a parabola through the centres at most ``max_sagitta_px``:
      bone and curved walls are not planes) and residual (``max_residual_px``).

Output in px (u right, v down, origin at the centre of the top-left pixel): a point on the line
and its unit direction l (with l_u >= 0); the paper's l⊥ (eq. 3-4) is ``normal_px``.
:func:`find_line` returns a :class:`LineSearch` that says why there is no line when there is
none; :func:`detect_line` returns the line or None.

Sizes are in px of the frame; :class:`LineDetectorSettings` (from a probe profile) can give
them in mm with the frame's approximate spacing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum

import cv2
import numpy as np
from numpy.typing import NDArray


def check_gray_image(image: object, name: str = "image", min_side: int = 16
                     ) -> NDArray[np.uint8]:
    """Return ``image`` if it is a 2-D uint8 array of at least min_side px a side, else raise."""
    if not isinstance(image, np.ndarray):
        raise TypeError(f"{name} must be a numpy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise TypeError(f"{name} must have dtype uint8, got {image.dtype}")
    if image.ndim != 2:
        raise ValueError(f"{name} must be 2-D (H, W) grayscale, got shape {image.shape}")
    if min(image.shape) < min_side:
        raise ValueError(f"{name} must be at least {min_side} px a side, got {image.shape}")
    return image


class LineMiss(StrEnum):
    """Why a frame has no line."""

    NO_CANDIDATE = "no candidate"
    """Nothing line-like stands above the frame's noise (blank, saturated, water only)."""
    TOO_SHORT = "too short"
    """Ridges line up, but over less than min_length_px."""
    TOO_FAINT = "too faint"
    """The line's ridge is less than min_contrast above its local background."""
    TOO_THIN = "too thin"
    """Thinner than an echo can be: a drawn overlay line, not a reflector."""
    OVERLAY = "overlay"
    """Sharp-edged strokes with several peaks across them: the scanner's text or graphics,
    which no echo can look like (an echo's edges are blurred by the PSF)."""
    TOO_CURVED = "too curved"
    """The ridge bends more than max_sagitta_px over its length: not a plane."""
    SCATTERED = "scattered"
    """The ridge centres do not lie on a line (residual above max_residual_px)."""
    TWO_LINES = "two lines"
    """Two candidates of comparable strength at different angles: ambiguous."""


@dataclass(frozen=True)
class LineDetection:
    """A detected line, px.

    point_px: centroid of the ridge samples (on the line); direction_px: unit l, l_u >= 0;
    normal_px: unit l⊥ = (-l_v, l_u); n_inliers: ridge samples in the final fit;
    residual_rms_px: RMS perpendicular distance of those samples; contrast: median ridge peak
    minus local background (gray levels); ransac_inliers: crest pixels supporting the coarse
    line (name kept from the RANSAC stage it replaced); thickness_px: median full width at half
    height across the line; sagitta_px: bow of a parabola through the centres over the extent;
    extent_px: length covered by the ridge samples; coverage: fraction of the columns (rows)
    in the extent with a ridge sample kept; thickness_spread: interquartile range of the width
    at half height over its median; single_peak: fraction of the columns where the ridge
    above half height is one run; edge_steepness: median of the steepest one-pixel step across
    the ridge over its contrast (overlay strokes are sharp, echoes are blurred by the PSF).
    """

    point_px: tuple[float, float]
    direction_px: tuple[float, float]
    n_inliers: int
    residual_rms_px: float
    contrast: float
    ransac_inliers: int
    thickness_px: float = 0.0
    sagitta_px: float = 0.0
    extent_px: float = 0.0
    coverage: float = 1.0
    thickness_spread: float = 0.0
    single_peak: float = 1.0
    edge_steepness: float = 0.0

    @property
    def normal_px(self) -> tuple[float, float]:
        return (-self.direction_px[1], self.direction_px[0])

    @property
    def angle_rad(self) -> float:
        """Angle of l from +u toward +v, in (-pi/2, pi/2]."""
        return float(np.arctan2(self.direction_px[1], self.direction_px[0]))

    def distance_px(self, u: float, v: float) -> float:
        """Signed distance (px) of (u, v) from the line along l⊥."""
        nu, nv = self.normal_px
        return (u - self.point_px[0]) * nu + (v - self.point_px[1]) * nv

    def v_at(self, u: float) -> float:
        """v of the line at column u (inf for a vertical line)."""
        du, dv = self.direction_px
        if du == 0.0:
            return float("inf")
        return self.point_px[1] + (u - self.point_px[0]) * dv / du

    def endpoints_px(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """The two ends of the fitted extent (for display)."""
        h = 0.5 * self.extent_px
        (pu, pv), (du, dv) = self.point_px, self.direction_px
        return (pu - h * du, pv - h * dv), (pu + h * du, pv + h * dv)


@dataclass(frozen=True)
class LineCandidate:
    """A straight run of ridge crests (full-frame px): its ends, support (crests on it),
    strength (median ridge height, gray levels) and what became of it."""

    start_px: tuple[float, float]
    end_px: tuple[float, float]
    support: int
    strength: float
    verdict: str

    @property
    def length_px(self) -> float:
        return float(np.hypot(self.end_px[0] - self.start_px[0],
                              self.end_px[1] - self.start_px[1]))

    @property
    def angle_deg(self) -> float:
        d = np.subtract(self.end_px, self.start_px)
        return float(np.degrees(np.arctan2(d[1], d[0])))


@dataclass(frozen=True)
class LineSearch:
    """What :func:`find_line` saw: the line, or the reason (and a sentence with the numbers)
    why there is none, and the candidates it weighed."""

    line: LineDetection | None
    reason: LineMiss | None
    message: str
    candidates: tuple[LineCandidate, ...] = field(default=())

    def __bool__(self) -> bool:
        return self.line is not None


@dataclass(frozen=True)
class LineDetectorSettings:
    """The detector's parameters, in px of the frame (see :func:`find_line`)."""

    min_length_px: float = 80.0
    min_contrast: float = 25.0
    max_residual_px: float = 1.5
    max_thickness_px: float = 32.0
    min_thickness_px: float = 2.5
    max_sagitta_px: float = 1.5
    max_gap_px: float = 24.0
    min_snr: float = 5.0
    reverb_ratio: float = 0.35
    ambiguity_ratio: float = 0.6
    max_angle_deg: float = 60.0
    min_single_peak: float = 0.8
    max_edge_steepness: float = 0.5

    def __post_init__(self) -> None:
        for name in ("min_length_px", "min_contrast", "max_residual_px", "max_thickness_px",
                     "min_thickness_px", "max_sagitta_px", "max_gap_px", "min_snr",
                     "min_single_peak", "max_edge_steepness"):
            v = getattr(self, name)
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        if not 0.0 < self.max_angle_deg <= 90.0:
            raise ValueError(f"max_angle_deg must be in (0, 90], got {self.max_angle_deg!r}")
        for name in ("reverb_ratio", "ambiguity_ratio"):
            v = getattr(self, name)
            if not 0.0 < v <= 1.0:
                raise ValueError(f"{name} must be in (0, 1], got {v!r}")
        if self.max_thickness_px < 2.0:
            raise ValueError(f"max_thickness_px must be >= 2, got {self.max_thickness_px!r}")

    @classmethod
    def from_mm(cls, spacing_mm_per_px: float, *, min_length_mm: float = 15.0,
                max_thickness_mm: float = 6.0, min_thickness_mm: float = 0.4,
                max_gap_mm: float = 5.0, **px_settings: float) -> LineDetectorSettings:
        """Settings from physical sizes and the frame's approximate spacing (mm/px)."""
        s = float(spacing_mm_per_px)
        if not np.isfinite(s) or not 0.01 <= s <= 2.0:
            raise ValueError(f"spacing_mm_per_px must be in [0.01, 2], got {spacing_mm_per_px!r}")
        return cls(min_length_px=min_length_mm / s, max_thickness_px=max(2.0, max_thickness_mm / s),
                   min_thickness_px=min_thickness_mm / s, max_gap_px=max_gap_mm / s,
                   **px_settings)


DEFAULT_SETTINGS = LineDetectorSettings()

_DRAWN = (LineMiss.OVERLAY, LineMiss.TOO_THIN)
"""Reasons that say a candidate is drawn, not an echo: it is set aside and the rest weighed."""


def _tls(pts: NDArray[np.float64], w: NDArray[np.float64] | None = None
         ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Total-least-squares line: (centroid, unit direction) of (N, 2) points."""
    if w is None:
        c = pts.mean(axis=0)
        d = pts - c
        cov = d.T @ d
    else:
        c = (pts * w[:, None]).sum(axis=0) / w.sum()
        d = pts - c
        cov = (d * w[:, None]).T @ d
    _, evecs = np.linalg.eigh(cov)
    return c, evecs[:, 1]


# -- stage 1: ridge crests at quarter resolution ------------------------------------------------

_SCALE = 4
"""The candidate stages work on Gaussian pyramid level 2 (pyrDown twice): 1/16 of the pixels,
still 4 px per sample, and the sub-pixel fit returns to the full frame."""


def _crests(small: NDArray[np.uint8], max_thickness: int, min_level: float, min_snr: float
            ) -> tuple[NDArray[np.uint8], NDArray[np.float32], float]:
    """Crest mask (uint8 0/1) and ridge map of a reduced frame, and the crest threshold."""
    side = 2 * max_thickness + 1
    ridge = cv2.morphologyEx(small, cv2.MORPH_TOPHAT, np.ones((side, side), np.uint8))
    r = ridge.astype(np.float32)
    hist = cv2.calcHist([ridge], [0], None, [256], [0, 256]).ravel()
    cum = np.cumsum(hist)
    n = float(cum[-1])
    med = float(np.searchsorted(cum, 0.5 * n))
    q75 = float(np.searchsorted(cum, 0.75 * n))
    q25 = float(np.searchsorted(cum, 0.25 * n))
    sigma = max((q75 - q25) / 1.349, 0.5)
    thr = max(med + min_snr * sigma, min_level)
    above = r >= thr
    up = np.empty_like(r)
    dn = np.empty_like(r)
    up[1:], up[0] = r[:-1], np.inf
    dn[:-1], dn[-1] = r[1:], np.inf
    crest = above & (r >= up) & (r > dn)
    lf = np.empty_like(r)
    rt = np.empty_like(r)
    lf[:, 1:], lf[:, 0] = r[:, :-1], np.inf
    rt[:, :-1], rt[:, -1] = r[:, 1:], np.inf
    crest |= above & (r >= lf) & (r > rt)
    return crest.astype(np.uint8), r, thr


# -- stage 2: candidates --------------------------------------------------------------------------

@dataclass(eq=False)
class _Cand:
    start: NDArray[np.float64]  # reduced-frame px
    end: NDArray[np.float64]
    support: int
    strength: float
    verdict: str = ""

    @property
    def length(self) -> float:
        """Length in full-frame px."""
        return _SCALE * float(np.hypot(*(self.end - self.start)))

    @property
    def score(self) -> float:
        return self.length * self.strength

    def angle(self) -> float:
        d = self.end - self.start
        return float(np.arctan2(d[1], d[0]))

    def mid(self) -> NDArray[np.float64]:
        return 0.5 * (self.start + self.end)


def _candidates(small: NDArray[np.uint8], s: LineDetectorSettings,
                box: tuple[int, int, int, int]) -> tuple[list[_Cand], float, int]:
    """Straight runs of ridge crests in the reduced frame, as candidates.

    Crests below a quarter of the height that a minimal line's crests reach are dropped (so the
    speckle beside a strong echo does not join it); each 8-connected cluster of crests is
    summarised by its second moments (a cluster of length L and thickness t along a straight
    ridge has principal variances L²/12 and t²/12); thin clusters that continue one another
    (same direction within 5°, within 1.5 px across, gaps up to ``max_gap_px``) are chained; a
    chain at least ``min_length_px / 2`` long and within ``max_angle_deg`` of the u axis is a
    candidate, its ends the extreme crests along its axis."""
    max_th = max(1, round(s.max_thickness_px / _SCALE))
    crest, ridge, thr = _crests(small, max_th, s.min_contrast / _SCALE, s.min_snr)
    h, w = crest.shape
    qu0, qv0 = (math.ceil((box[0] - 1.5) / _SCALE), math.ceil((box[1] - 1.5) / _SCALE))
    qu1, qv1 = (math.floor((box[2] - 2.5) / _SCALE) + 1, math.floor((box[3] - 2.5) / _SCALE) + 1)
    if (qu0, qv0, qu1, qv1) != (0, 0, w, h):
        inside = np.zeros_like(crest)
        inside[max(qv0, 0):min(qv1, h), max(qu0, 0):min(qu1, w)] = 1
        crest &= inside
    min_len = s.min_length_px / _SCALE
    nz = cv2.findNonZero(crest)
    n_crest = 0 if nz is None else int(nz.shape[0])
    if nz is None or n_crest < 0.5 * min_len:
        return [], thr, n_crest
    iuv = nz.reshape(-1, 2)
    wt = ridge[iuv[:, 1], iuv[:, 0]]
    k = min(wt.size, max(1, int(0.5 * min_len)))
    top = float(np.partition(wt, wt.size - k)[wt.size - k])
    thr2 = max(thr, 0.25 * top)
    keep = wt >= thr2
    iuv, wt = iuv[keep], wt[keep].astype(np.float64)
    mask = np.zeros_like(crest)
    mask[iuv[:, 1], iuv[:, 0]] = 1
    n, labels = cv2.connectedComponentsWithAlgorithm(mask, 8, cv2.CV_32S, cv2.CCL_GRANA)
    uv = iuv.astype(np.float64)
    lab = labels[iuv[:, 1], iuv[:, 0]]
    cnt = np.bincount(lab, minlength=n).astype(np.float64)
    su = np.bincount(lab, uv[:, 0], n)
    sv = np.bincount(lab, uv[:, 1], n)
    suu = np.bincount(lab, uv[:, 0] ** 2, n)
    svv = np.bincount(lab, uv[:, 1] ** 2, n)
    suv = np.bincount(lab, uv[:, 0] * uv[:, 1], n)
    big = np.flatnonzero(cnt >= 3.0)
    big = big[big > 0]
    if big.size == 0:
        return [], thr2, n_crest
    c = cnt[big]
    mu, mv = su[big] / c, sv[big] / c
    cuu, cvv, cuv = suu[big] / c - mu**2, svv[big] / c - mv**2, suv[big] / c - mu * mv
    tr, det = cuu + cvv, cuu * cvv - cuv**2
    disc = np.sqrt(np.maximum(0.25 * tr**2 - det, 0.0))
    length = np.sqrt(12.0 * (0.5 * tr + disc))
    thick = np.sqrt(12.0 * np.maximum(0.5 * tr - disc, 0.0))
    ang = 0.5 * np.arctan2(2.0 * cuv, cuu - cvv)  # principal axis angle from +u
    thin = np.flatnonzero(thick <= 0.25 * length + 1.5)
    thin = thin[np.argsort(-length[thin])[:24]]
    # Chains of pieces along one straight ridge (greedy, longest piece first), from each
    # piece's centre, direction and half-length: scalar work only.
    gap = s.max_gap_px / _SCALE
    chains: list[list[int]] = []
    axes: list[list[float]] = []  # centre u, v, angle, t_lo, t_hi of the chain's first piece
    for i in thin:
        th, half = float(ang[i]), 0.5 * float(length[i])
        cu0, cv0 = float(mu[i]), float(mv[i])
        placed = False
        for j, ax in enumerate(axes):
            cu, cv, ca, lo, hi = ax
            da = abs(math.degrees(th - ca)) % 180.0
            if min(da, 180.0 - da) > 5.0:
                continue
            cs, sn = math.cos(ca), math.sin(ca)
            t_mid = (cu0 - cu) * cs + (cv0 - cv) * sn
            across = abs(-(cu0 - cu) * sn + (cv0 - cv) * cs)
            if across > 1.5 + 0.02 * abs(t_mid):
                continue
            if t_mid - half > hi + gap or t_mid + half < lo - gap:
                continue
            chains[j].append(int(i))
            ax[3], ax[4] = min(lo, t_mid - half), max(hi, t_mid + half)
            placed = True
            break
        if not placed:
            chains.append([int(i)])
            axes.append([cu0, cv0, th, -half, half])
    sw = np.bincount(lab, wt, n)
    out: list[_Cand] = []
    for chain, (cu, cv, ca, lo, hi) in zip(chains, axes, strict=True):
        if hi - lo < 0.5 * min_len or abs(math.degrees(ca)) > s.max_angle_deg:
            continue
        d = np.array([math.cos(ca), math.sin(ca)])
        centre = np.array([cu, cv])
        labs = big[chain]
        n_c = float(cnt[labs].sum())
        out.append(_Cand(centre + lo * d, centre + hi * d, int(n_c),
                         float(sw[labs].sum()) / n_c))
    out.sort(key=lambda c: -c.score)
    return out[:10], thr2, n_crest


def _angle_diff_deg(a: _Cand, b: _Cand) -> float:
    """Angle between two candidates' directions, in [0, 90] degrees."""
    d = abs(math.degrees(a.angle() - b.angle())) % 180.0
    return min(d, 180.0 - d)


def _same_line(a: _Cand, b: _Cand) -> bool:
    if _angle_diff_deg(a, b) > 4.0:
        return False
    th = a.angle()
    m = b.mid()
    return abs((m[0] - a.start[0]) * -math.sin(th) + (m[1] - a.start[1]) * math.cos(th)) \
        < 8.0 / _SCALE


def _line_coeffs(c: _Cand) -> tuple[float, float] | None:
    """(a, b) of v = a + b u for a candidate that is not vertical."""
    du, dv = c.end[0] - c.start[0], c.end[1] - c.start[1]
    if abs(du) < 1e-9:
        return None
    b = dv / du
    return float(c.start[1] - b * c.start[0]), float(b)


def _reverb_of(a: _Cand, b: _Cand) -> bool:
    """Whether b looks like a reverberation copy of a: drawn at n (2, 3, ...) times a's depth
    along each beam line, so tilted n times as much, the two meeting at the transducer's row
    (above a, not far above the frame)."""
    ca, cb = _line_coeffs(a), _line_coeffs(b)
    if ca is None or cb is None or abs(ca[1]) < math.tan(math.radians(3.0)):
        return False
    n = cb[1] / ca[1]
    if not 1.6 <= n <= 4.4 or abs(n - round(n)) > 0.3:
        return False
    v0 = (n * ca[0] - cb[0]) / (n - 1.0)
    top_a = min(a.start[1], a.end[1])
    return v0 < top_a and v0 > -0.5 * max(top_a, 1.0) - 8.0 and b.mid()[1] > a.mid()[1]


def _choose(cands: list[_Cand], s: LineDetectorSettings
            ) -> tuple[list[_Cand], LineMiss | None, list[_Cand]]:
    """The candidates to fit, in order of preference, or why there is none; for two lines,
    the strongest and its rival."""
    long_ = [c for c in cands if c.length >= s.min_length_px]
    for c in cands:
        if c.length < s.min_length_px:
            c.verdict = "too short"
    if not long_:
        return [], (LineMiss.TOO_SHORT if cands else LineMiss.NO_CANDIDATE), []
    long_.sort(key=lambda c: -c.score)
    uniq: list[_Cand] = []
    for c in long_:
        if any(_same_line(u, c) for u in uniq):
            c.verdict = "duplicate"
            continue
        uniq.append(c)
    best = uniq[0]
    # A shallower line whose n-fold copy the strongest is: the strongest is its reverberation.
    for c in uniq[1:]:
        if c.score >= s.reverb_ratio * best.score and _reverb_of(c, best):
            best.verdict = "reverberation of a shallower line"
            best = c
    for c in uniq:
        if c is not best and not c.verdict and _reverb_of(best, c):
            c.verdict = "reverberation"
    for c in uniq[1:]:
        if c is best or c.verdict:
            continue
        if _angle_diff_deg(c, best) > 10.0 and c.score >= s.ambiguity_ratio * best.score:
            c.verdict = "as strong as the best"
            best.verdict = "ambiguous"
            return [best], LineMiss.TWO_LINES, [c]
    # A weaker near-parallel line nearer the transducer is the plane, the stronger one below
    # it its reverberation (or the tank floor under the rig): try the shallower ones first.
    shallower = []
    for c in uniq[1:]:
        if (_angle_diff_deg(c, best) <= 10.0 and c.score >= s.reverb_ratio * best.score
                and c.mid()[1] < best.mid()[1]):
            overlap = min(c.end[0], best.end[0]) - max(c.start[0], best.start[0])
            span = min(abs(c.end[0] - c.start[0]), abs(best.end[0] - best.start[0]))
            if overlap > 0.3 * span:
                shallower.append(c)
    shallower.sort(key=lambda c: c.mid()[1])
    for c in uniq:
        if not c.verdict:
            c.verdict = "weaker"
    return [*shallower, best], None, []


# -- stage 3: sub-pixel fit -----------------------------------------------------------------------

def _band(img: NDArray[np.uint8], c: NDArray[np.float64], d: NDArray[np.float64], half: int,
          u_lo: float, u_hi: float) -> tuple[NDArray[np.float32], NDArray[np.float64],
                                              NDArray[np.float64]]:
    """The frame's columns u in [u_lo, u_hi] sheared so that the line through c along d
    (|d_u| >= |d_v|) runs along the band's middle row: band[k + half, j] is the frame at column
    u[j], row rint(v_line(u[j])) + k.  Returns (band (2 half + 1, n) float32, u, rint(v_line));
    columns whose window leaves the frame are dropped."""
    h, w = img.shape
    slope = d[1] / d[0]
    u = np.arange(max(0, math.ceil(u_lo)), min(w - 1, math.floor(u_hi)) + 1,
                  dtype=np.float64)
    v0 = np.rint(c[1] + (u - c[0]) * slope)
    keep = (v0 - half >= 0) & (v0 + half <= h - 1)
    u, v0 = u[keep], v0[keep]
    if u.size == 0:
        return np.empty((2 * half + 1, 0), np.float32), u, v0
    map_x = np.broadcast_to(u.astype(np.float32)[None, :], (2 * half + 1, u.size))
    map_y = (v0.astype(np.float32)[None, :]
             + np.arange(-half, half + 1, dtype=np.float32)[:, None])
    band = cv2.remap(img, np.ascontiguousarray(map_x), np.ascontiguousarray(map_y),
                     cv2.INTER_NEAREST)
    return band.astype(np.float32), u, v0


def _ridge_centres(img: NDArray[np.uint8], c: NDArray[np.float64], d: NDArray[np.float64],
                   half: int, u_lo: float, u_hi: float
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64],
                              NDArray[np.bool_], NDArray[np.float64]]:
    """Sub-pixel ridge centres along the columns in [u_lo, u_hi] crossed by a line with
    |d_u| >= |d_v|.  Returns (points (M, 2) px, contrast per sample, width at half height per
    sample, whether the part above half height is one run, the steepest step across the
    ridge as a fraction of its contrast)."""
    win, u, v0 = _band(img, c, d, half, u_lo, u_hi)
    if u.size == 0:
        return (np.empty((0, 2)), np.empty(0), np.empty(0), np.empty(0, bool), np.empty(0))
    edge = max(2, half // 4)
    bg = np.minimum(win[:edge].mean(axis=0), win[-edge:].mean(axis=0))
    peak = win.max(axis=0)
    contrast = peak - bg
    wts = win - 0.5 * (peak + bg)
    np.maximum(wts, 0.0, out=wts)
    on = wts > 0
    fwhm = np.count_nonzero(on, axis=0).astype(np.float64)
    # Runs above half height per column: 1 for an echo; glyphs of text have several strokes.
    runs = np.count_nonzero(on[1:] & ~on[:-1], axis=0) + on[0]
    steep = np.abs(np.diff(win, axis=0)).max(axis=0) / np.maximum(contrast, 1.0)
    tot = wts.sum(axis=0)
    good = tot > 0
    off = np.arange(-half, half + 1, dtype=np.float32) @ wts
    vc = v0 + np.where(good, off / np.where(good, tot, 1.0), 0.0)
    pts = np.stack([u, vc], axis=1)
    return (pts[good], contrast[good].astype(np.float64), fwhm[good], runs[good] == 1,
            steep[good].astype(np.float64))


def _profile_width(img: NDArray[np.uint8], c: NDArray[np.float64], d: NDArray[np.float64],
                   u_lo: float, u_hi: float, reach: int
                   ) -> tuple[NDArray[np.float64], int] | None:
    """Mean profile across a line with |d_u| >= |d_v| over [u_lo, u_hi]: the point moved to the
    centre of the echo nearest the line, and a window half-height that holds that echo only
    (not a reverberation copy or a neighbouring reflector)."""
    band, u, _ = _band(img, c, d, reach, u_lo, u_hi)
    if u.size == 0:
        return None
    prof = band.mean(axis=1)
    bg = float(prof.min())
    near = max(0, reach - 4)
    centre = near + int(np.argmax(prof[near:reach + 5]))  # the coarse line is within ±2 px
    peak = float(prof[centre])
    if peak <= bg:
        return None
    above = prof > 0.5 * (peak + bg)
    lo = centre
    while lo > 0 and above[lo - 1]:
        lo -= 1
    hi = centre
    while hi < prof.size - 1 and above[hi + 1]:
        hi += 1
    k = np.arange(-reach, reach + 1)
    wts = np.clip(prof[lo:hi + 1] - 0.5 * (peak + bg), 0.0, None)
    shift = float((wts * k[lo:hi + 1]).sum() / max(float(wts.sum()), 1e-9))
    fwhm = hi - lo + 1
    return np.array([c[0], c[1] + shift]), int(np.clip(fwhm + 3, 4, reach))


def _fit(img: NDArray[np.uint8], cand: _Cand, s: LineDetectorSettings,
         box: tuple[int, int, int, int]) -> tuple[LineDetection | None, LineMiss | None, str]:
    # Pyramid level 2 pixel i is centred on full-res pixel 4i + 1.5.
    a, b = _SCALE * cand.start + 1.5, _SCALE * cand.end + 1.5
    d = b - a
    transpose = abs(d[0]) < abs(d[1])
    work = np.ascontiguousarray(img.T) if transpose else img
    if transpose:
        a, b, d = a[::-1].copy(), b[::-1].copy(), d[::-1].copy()
    if d[0] < 0:
        a, b, d = b, a, -d
    d = d / np.linalg.norm(d)
    c = 0.5 * (a + b)
    lo_b, hi_b = (box[1], box[3] - 1) if transpose else (box[0], box[2] - 1)
    u_lo, u_hi = max(a[0] - 2.0, lo_b), min(b[0] + 2.0, hi_b)
    width = _profile_width(work, c, d, u_lo, u_hi, int(np.clip(s.max_thickness_px, 4, 64)))
    if width is None:
        return None, LineMiss.TOO_FAINT, "no ridge across the candidate"
    c, half = width
    pts = np.empty((0, 2))
    con = np.empty(0)
    fw = np.empty(0)
    one = np.empty(0, bool)
    stp = np.empty(0)
    for _ in range(2):
        pts, con, fw, one, stp = _ridge_centres(work, c, d, half, u_lo, u_hi)
        sel = con >= 0.5 * s.min_contrast
        pts, con, fw, one, stp = pts[sel], con[sel], fw[sel], one[sel], stp[sel]
        if pts.shape[0] < 10:
            return None, LineMiss.TOO_FAINT, (f"{pts.shape[0]} columns with a ridge "
                                              f"{0.5 * s.min_contrast:g} above background")
        c, d = _tls(pts)
        # Reject outlying centres (3 robust sigmas) and fit again.
        r = (pts - c) @ np.array([-d[1], d[0]])
        sig = max(1.4826 * float(np.median(np.abs(r))), 0.05)
        sel = np.abs(r) < 3.0 * sig + 0.25
        pts, con, fw, one, stp = pts[sel], con[sel], fw[sel], one[sel], stp[sel]
        if pts.shape[0] < 10:
            return None, LineMiss.SCATTERED, "ridge centres do not line up"
        c, d = _tls(pts)
        if d[0] < 0:
            d = -d
    nrm = np.array([-d[1], d[0]])
    r = (pts - c) @ nrm
    rms = float(np.sqrt(np.mean(r * r)))
    along = (pts - c) @ d
    extent = float(along.max() - along.min())
    contrast = float(np.median(con))
    fws = np.sort(fw)
    thickness = float(fws[fws.size // 2])
    spread = float(fws[(3 * fws.size) // 4] - fws[fws.size // 4]) / max(thickness, 1.0)
    single = float(np.mean(one))
    steepness = float(np.median(stp))
    coverage = pts.shape[0] / max(float(np.ptp(pts[:, 0])) + 1.0, 1.0)
    # Sagitta of the parabola r = k0 + k1 t + k2 t² over the extent (t scaled to [-1, 1]):
    # the bow is |k2|.  Least squares by the normal equations (3x3).
    tn = along / max(0.5 * extent, 1.0)
    V = np.stack([tn * tn, tn, np.ones_like(tn)], axis=1)
    sagitta = abs(float(np.linalg.solve(V.T @ V + 1e-9 * np.eye(3), V.T @ r)[0]))
    if transpose:
        c, d = c[::-1], d[::-1]
    if d[0] < 0 or (d[0] == 0 and d[1] < 0):
        d = -d
    det = LineDetection((float(c[0]), float(c[1])), (float(d[0]), float(d[1])),
                        int(pts.shape[0]), rms, contrast, cand.support, thickness, sagitta,
                        extent, coverage, spread, single, steepness)
    if extent < s.min_length_px:
        return None, LineMiss.TOO_SHORT, f"extent {extent:.0f} px < {s.min_length_px:.0f} px"
    if contrast < s.min_contrast:
        return None, LineMiss.TOO_FAINT, f"contrast {contrast:.0f} < {s.min_contrast:g}"
    if thickness < s.min_thickness_px:
        return None, LineMiss.TOO_THIN, (f"thickness {thickness:.1f} px < "
                                         f"{s.min_thickness_px:g} px (a drawn line?)")
    if single < s.min_single_peak and steepness > s.max_edge_steepness:
        return None, LineMiss.OVERLAY, (f"sharp strokes (steepest step {steepness:.0%} of the "
                                        f"contrast > {s.max_edge_steepness:.0%}) and one peak "
                                        f"across it in only {single:.0%} of its columns: drawn "
                                        "text or graphics, not an echo")
    if sagitta > s.max_sagitta_px:
        return None, LineMiss.TOO_CURVED, (f"bows {sagitta:.1f} px over {extent:.0f} px "
                                           f"(> {s.max_sagitta_px:g} px)")
    if rms > s.max_residual_px:
        return None, LineMiss.SCATTERED, (f"residual {rms:.2f} px > {s.max_residual_px:g} px")
    return det, None, "ok"


def _public(c: _Cand) -> LineCandidate:
    a, b = _SCALE * c.start + 1.5, _SCALE * c.end + 1.5
    return LineCandidate((float(a[0]), float(a[1])), (float(b[0]), float(b[1])), c.support,
                         c.strength, c.verdict)


def find_line(image: NDArray[np.uint8], *, roi: tuple[int, int, int, int] | None = None,
              settings: LineDetectorSettings = DEFAULT_SETTINGS) -> LineSearch:
    """Find the plane's line in a B-mode frame, or say why there is none (see module doc).

    image: (H, W) uint8 frame.  roi: (u0, v0, u1, v1) half-open px box to search in (default:
    the whole frame).  settings: the detector's parameters.
    """
    img = check_gray_image(image)
    box = (0, 0, img.shape[1], img.shape[0])
    if roi is not None:
        box = tuple(int(x) for x in roi)  # type: ignore[assignment]
        u0, v0, u1, v1 = box
        if not (0 <= u0 < u1 <= img.shape[1] and 0 <= v0 < v1 <= img.shape[0]
                and min(u1 - u0, v1 - v0) >= 16):
            raise ValueError(f"roi {roi!r} is not a box of at least 16 px inside the image of "
                             f"shape {img.shape}")
    # The frame's own statistics set the thresholds; the roi only bounds the search.
    small = np.asarray(cv2.pyrDown(cv2.pyrDown(img)), dtype=np.uint8)
    cands, thr, n_crest = _candidates(small, settings, box)
    if not cands:
        return LineSearch(None, LineMiss.NO_CANDIDATE,
                          f"no straight ridge: {n_crest} ridge crests {thr:.0f} gray levels "
                          "above the frame's noise (pyramid level 2)")
    fits: dict[int, tuple[LineDetection | None, LineMiss | None, str]] = {}

    def fit(c: _Cand) -> tuple[LineDetection | None, LineMiss | None, str]:
        if id(c) not in fits:
            fits[id(c)] = _fit(img, c, settings, box)
        return fits[id(c)]

    def report() -> tuple[LineCandidate, ...]:
        return tuple(_public(c) for c in cands)

    active = list(cands)
    for _ in range(4):
        for c in active:
            c.verdict = ""
        order, miss, rivals = _choose(active, settings)
        if miss is LineMiss.TWO_LINES:
            # Drawn strokes (text, graphics) cannot make a frame ambiguous: look at the two.
            drawn = [c for c in (*order, *rivals) if fit(c)[1] in _DRAWN]
            if drawn:
                for c in drawn:
                    c.verdict = (fit(c)[1] or LineMiss.OVERLAY).value
                active = [c for c in active if c not in drawn]
                continue
            return LineSearch(None, LineMiss.TWO_LINES, "two candidates of comparable "
                              "strength at different angles", report())
        if not order:
            if miss is LineMiss.TOO_SHORT:
                longest = max(c.length for c in active)
                msg = f"longest straight ridge {longest:.0f} px < {settings.min_length_px:.0f} px"
            else:
                msg = "no candidate beside drawn overlay" if len(active) < len(cands) else (
                    "no candidate")
            return LineSearch(None, miss or LineMiss.NO_CANDIDATE, msg, report())
        last: tuple[LineMiss, str] = (LineMiss.SCATTERED, "")
        for k, cand in enumerate(order):
            det, why, msg = fit(cand)
            if det is not None:
                cand.verdict = "chosen"
                for other in order[k + 1:]:
                    other.verdict = "below the line (reverberation?)"
                return LineSearch(det, None, "ok", report())
            last = (why or LineMiss.SCATTERED, msg)
            cand.verdict = last[0].value
        drawn = [c for c in order if fit(c)[1] in _DRAWN]
        if not drawn or len(drawn) == len(active):
            # The strongest candidate is tried last: its reason says most about the frame.
            return LineSearch(None, last[0], last[1], report())
        active = [c for c in active if c not in drawn]
    return LineSearch(None, LineMiss.OVERLAY, "only drawn overlay strokes", report())


def detect_line(image: NDArray[np.uint8], *, roi: tuple[int, int, int, int] | None = None,
                min_length_px: float = 80.0, min_contrast: float = 25.0,
                max_residual_px: float = 1.5, settings: LineDetectorSettings | None = None
                ) -> LineDetection | None:
    """The plane's line (Kim III-A), sub-pixel, or None: :func:`find_line` without the reason.

    image: (H, W) uint8 B-mode frame; roi: (u0, v0, u1, v1) half-open px box; min_length_px,
    min_contrast, max_residual_px: see :class:`LineDetectorSettings` (ignored if settings is
    given).
    """
    s = settings or LineDetectorSettings(min_length_px=min_length_px, min_contrast=min_contrast,
                                         max_residual_px=max_residual_px)
    return find_line(image, roi=roi, settings=s).line
