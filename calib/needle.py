"""Needle-guide calibration from an implanted stylet segment (Kim 2013 III-B).

Model
-----
The guide is described in the probe frame P by its direction ``P_g`` (unit) and a reference
point ``P_q``: the point of the calibration needle (18 Ga × 200 mm trocar) when fully inserted.
A 25 mm stylet segment is implanted through the fully inserted trocar and left in the gelatin
when the trocar is backed out, so the segment lies along the guide with its **distal end at the
needle point**. A 3-D scan (reconstructed in R, :mod:`calib.reconstruct`) images it; its axis
gives ``R_g``, its distal end ``R_q``; with the pose ``F(θ) = T_R_P`` the needle was inserted at

    ``P_g = F(θ)⁻¹ R_g`` (a direction: rotation only, ``R_R_Pᵀ R_g``),
    ``P_q = F(θ)⁻¹ R_q``                                                     (III-B)

For another needle of length ``ℓ`` the point is ``q' = q + λ g`` with ``λ = ℓ − ℓ_cal`` the
length difference relative to the calibration needle.

Segmentation: threshold (midpoint between the background median and a high percentile of the
covered voxels, or given), largest 26-connected component, principal-axis (PCA) line fit with
a RANSAC pass against speckle outliers. The ends are where the intensity profile along the
axis crosses half-way between the segment's plateau and the background, with the grey levels
first linearised from the scanner's log compression (``dynamic_range_db``); a Gaussian-blurred
step crosses its half amplitude at the true end, so the estimate is unbiased for any symmetric
PSF. The distal end is the end further along ``g``; the sign of ``g`` is chosen toward the
nominal insertion direction ``g_nominal_P`` (default ``+z_P``, along the probe axis).

Units: mm, radians; frames R (robot base) and P (probe).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from calib.reconstruct import Volume
from calib.transforms import check_pose

__all__ = [
    "CALIBRATION_NEEDLE_LENGTH_MM",
    "STYLET_LENGTH_MM",
    "Line3",
    "NeedleGuideCalibration",
    "NeedleSegmentationError",
    "StyletFit",
    "calibrate_needle_guide",
    "find_stylet",
    "fit_line_pca",
    "guide_from_stylet",
]

FloatArray = NDArray[np.float64]

STYLET_LENGTH_MM = 25.0
RANSAC_INLIER_MM = 3.0
"""RANSAC inlier distance (mm): wider than the elevation blur of a thin wire (beam FWHM ~3 mm)."""
CALIBRATION_NEEDLE_LENGTH_MM = 200.0


class NeedleSegmentationError(ValueError):
    """The stylet segment could not be found in the volume (message says why)."""


@dataclass(frozen=True, eq=False)
class Line3:
    """A 3-D line ``point + t·direction`` (mm, unit direction) fitted to points.

    rms_mm: RMS perpendicular residual; length_mm: extent of the points along the line;
    n_points; angle_std_rad: standard deviation of the direction from the fit (small-angle,
    per perpendicular axis); point_std_mm: perpendicular standard deviation of ``point``.
    """

    point: FloatArray
    direction: FloatArray
    rms_mm: float = 0.0
    length_mm: float = 0.0
    n_points: int = 0
    angle_std_rad: float = 0.0
    point_std_mm: float = 0.0

    def __post_init__(self) -> None:
        p = np.asarray(self.point, dtype=np.float64).reshape(3)
        d = np.asarray(self.direction, dtype=np.float64).reshape(3)
        n = float(np.linalg.norm(d))
        if not (np.all(np.isfinite(p)) and math.isfinite(n) and n > 0.0):
            raise ValueError(f"Line3 needs a finite point and a non-zero direction, got {p}, {d}")
        object.__setattr__(self, "point", p)
        object.__setattr__(self, "direction", d / n)

    def distance_mm(self, p: ArrayLike) -> FloatArray:
        """Perpendicular distance of points (..., 3) to the line, mm."""
        v = np.asarray(p, dtype=np.float64) - self.point
        return np.asarray(np.linalg.norm(v - (v @ self.direction)[..., None] * self.direction,
                                         axis=-1))


def fit_line_pca(points: ArrayLike, weights: ArrayLike | None = None) -> Line3:
    """Total-least-squares line through points (n, 3) mm: the weighted centroid and the
    principal axis of the weighted scatter matrix. Uncertainties assume independent residuals:
    ``σ_angle ≈ rms / sqrt(Σw·var_along)``, ``σ_point ≈ rms / sqrt(n_eff)``."""
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if P.shape[0] < 2:
        raise ValueError(f"a line fit needs >= 2 points, got {P.shape[0]}")
    w = np.ones(P.shape[0]) if weights is None else np.asarray(weights, dtype=np.float64)
    if w.shape != (P.shape[0],) or not np.all(w >= 0.0) or w.sum() <= 0.0:
        raise ValueError("weights must be (n,) non-negative with a positive sum")
    c = (w @ P) / w.sum()
    X = P - c
    C = (X * w[:, None]).T @ X / w.sum()
    evals, evecs = np.linalg.eigh(C)
    d = evecs[:, 2]
    t = X @ d
    perp = X - t[:, None] * d
    rms = float(np.sqrt((w @ np.sum(perp * perp, axis=1)) / w.sum()))
    n_eff = float(w.sum() ** 2 / (w @ w))
    var_along = float(evals[2])
    ang = rms / math.sqrt(max(n_eff * var_along, 1e-300))
    return Line3(c, d, rms, float(t.max() - t.min()), int(P.shape[0]), ang,
                 rms / math.sqrt(max(n_eff, 1.0)))


def _ransac_line(P: FloatArray, w: FloatArray, inlier_mm: float, rng: np.random.Generator,
                 iterations: int = 200) -> NDArray[np.bool_]:
    best = np.ones(P.shape[0], dtype=bool)
    best_score = -1.0
    for _ in range(iterations):
        i, j = rng.choice(P.shape[0], 2, replace=False)
        d = P[j] - P[i]
        n = float(np.linalg.norm(d))
        if n < 2.0 * inlier_mm:
            continue
        ln = Line3(P[i], d)
        inl = ln.distance_mm(P) <= inlier_mm
        score = float(w[inl].sum())
        if score > best_score:
            best, best_score = inl, score
    return best


@dataclass(frozen=True, eq=False)
class StyletFit:
    """The stylet segment found in a volume (frame R, mm).

    axis: fitted line (``direction`` along ``g``, i.e. toward the distal end);
    proximal_R_mm, distal_R_mm: (3,) end points on the axis; length_mm: their distance;
    end_std_mm: uncertainty of each end along the axis (profile bin / √12 and the fit);
    threshold: grey level used; n_voxels: voxels in the component; inlier_fraction: RANSAC.
    """

    axis: Line3
    proximal_R_mm: FloatArray
    distal_R_mm: FloatArray
    length_mm: float
    end_std_mm: float
    threshold: float
    n_voxels: int
    inlier_fraction: float


def _half_crossing(t: FloatArray, prof: FloatArray, level: float, from_end: bool) -> float:
    """Where a profile sampled at t first drops below ``level`` walking outward from its middle
    (linear interpolation between bins)."""
    mid = len(t) // 2
    rng = range(mid, len(t) - 1) if from_end else range(mid, 0, -1)
    for i in rng:
        j = i + 1 if from_end else i - 1
        if prof[i] >= level > prof[j]:
            f = (prof[i] - level) / (prof[i] - prof[j])
            return float(t[i] + f * (t[j] - t[i]))
    return float(t[-1] if from_end else t[0])


def _refine_axis_by_sections(P: FloatArray, w: FloatArray, axis: Line3, tube_mm: float,
                             section_mm: float = 1.0, iterations: int = 3) -> Line3:
    """Refit the axis through the weighted centroids of 1 mm cross-sections of the bright
    component. Speckle clusters touching the wire pull a fit over all voxels by degrees; a
    line through per-section centroids (each within ``tube_mm`` of the current axis, weighted
    by the squared excess brightness) weighs every millimetre of wire once."""
    for _ in range(iterations):
        rel = P - axis.point
        t = rel @ axis.direction
        radial = rel - np.outer(t, axis.direction)
        near = np.linalg.norm(radial, axis=1) <= tube_mm
        if near.sum() < 5:
            return axis
        bins = np.floor(t[near] / section_mm).astype(np.int64)
        pts, wts = P[near], w[near] ** 2
        cents, cw = [], []
        for b in np.unique(bins):
            m = bins == b
            s = float(wts[m].sum())
            if s > 0 and m.sum() >= 2:
                cents.append((pts[m] * wts[m, None]).sum(axis=0) / s)
                cw.append(s)
        if len(cents) < 5:
            return axis
        new = fit_line_pca(np.asarray(cents), np.asarray(cw))
        if float(new.direction @ axis.direction) < 0:
            new = Line3(new.point, -new.direction, new.rms_mm, new.length_mm, new.n_points,
                        new.angle_std_rad, new.point_std_mm)
        axis = new
    return axis


def find_stylet(vol: Volume, g_nominal_R: ArrayLike, threshold: float | None = None,
                dynamic_range_db: float | None = 50.0, tube_radius_mm: float = 1.5,
                expected_length_mm: float = STYLET_LENGTH_MM, seed: int = 0) -> StyletFit:
    """Find the implanted stylet (bright thin segment) in a volume in R; see module docstring.

    g_nominal_R: (3,) rough insertion direction in R (only its sign matters for the result);
    threshold: grey level (default: midpoint of background median and 99.95th percentile);
    dynamic_range_db: the scanner's log compression, 255 grey levels = this many dB, used to
    linearise the profile for the end estimate (None: use grey levels as they are).
    """
    data = np.asarray(vol.data, dtype=np.float64)
    cov = vol.covered
    vals = data[cov]
    if vals.size == 0:
        raise NeedleSegmentationError("the volume has no covered voxel")
    bg = float(np.median(vals))
    thr = float(threshold) if threshold is not None else 0.5 * (
        bg + float(np.percentile(vals, 99.95)))
    lab, n = ndimage.label((data > thr) & cov, structure=np.ones((3, 3, 3)))
    if n == 0:
        raise NeedleSegmentationError(f"no voxel above threshold {thr:.1f} (background {bg:.1f})")
    sizes = np.bincount(lab.reshape(-1))[1:]
    big = int(np.argmax(sizes)) + 1
    ijk = np.argwhere(lab == big)
    if ijk.shape[0] < 5:
        raise NeedleSegmentationError(f"largest bright component has {ijk.shape[0]} voxels")
    P = vol.voxel_to_R(ijk)
    w = data[tuple(ijk.T)] - thr + 1.0
    inl = _ransac_line(P, w, max(float(vol.spacing_mm.max()), RANSAC_INLIER_MM),
                       np.random.default_rng(seed))
    axis = fit_line_pca(P[inl], w[inl])
    axis = _refine_axis_by_sections(P, w, axis, tube_radius_mm)
    gn = np.asarray(g_nominal_R, dtype=np.float64)
    if float(axis.direction @ gn) < 0.0:
        axis = Line3(axis.point, -axis.direction, axis.rms_mm, axis.length_mm, axis.n_points,
                     axis.angle_std_rad, axis.point_std_mm)
    # intensity profile along the axis, max over a thin tube around it
    step = 0.5 * float(vol.spacing_mm.min())
    half = 0.5 * max(axis.length_mm, expected_length_mm) + 6.0
    t = np.arange(-half, half + step / 2, step)
    r = tube_radius_mm
    offs = np.array([(a, b) for a in np.arange(-r, r + 1e-9, step)
                     for b in np.arange(-r, r + 1e-9, step) if a * a + b * b <= r * r])
    e1 = np.cross(axis.direction, [1.0, 0.0, 0.0])
    if np.linalg.norm(e1) < 0.5:
        e1 = np.cross(axis.direction, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis.direction, e1)
    pts = (axis.point[None, None, :] + t[:, None, None] * axis.direction
           + offs[None, :, 0, None] * e1 + offs[None, :, 1, None] * e2)
    ijkf = vol.R_to_voxel(pts.reshape(-1, 3)).T
    lin = data if dynamic_range_db is None else 10.0 ** (data * (dynamic_range_db / 255.0) / 20.0)
    samp = ndimage.map_coordinates(lin, ijkf, order=1, mode="constant", cval=np.nan)
    prof = np.nanmax(samp.reshape(len(t), -1), axis=1)
    prof = np.where(np.isfinite(prof), prof, np.nanmin(prof))
    core = np.abs(t) <= 0.25 * axis.length_mm
    plateau = float(np.median(prof[core]))
    bg_lin = bg if dynamic_range_db is None else 10.0 ** (bg * (dynamic_range_db / 255.0) / 20.0)
    level = 0.5 * (plateau + bg_lin)
    t_hi = _half_crossing(t, prof, level, True)
    t_lo = _half_crossing(t, prof, level, False)
    distal = axis.point + t_hi * axis.direction
    proximal = axis.point + t_lo * axis.direction
    end_std = math.hypot(step / math.sqrt(12.0), 0.5 * axis.length_mm * axis.angle_std_rad)
    return StyletFit(axis, proximal, distal, float(t_hi - t_lo), end_std, thr,
                     int(ijk.shape[0]), float(inl.mean()))


@dataclass(frozen=True, eq=False)
class NeedleGuideCalibration:
    """Needle-guide calibration ``(P_g, P_q)`` (III-B), frame P, mm.

    g_P: (3,) unit guide direction (toward the needle point); q_P: (3,) the calibration
    needle's point when fully inserted; needle_length_mm: that needle's length ``ℓ_cal``;
    cov_q_P: (3, 3) covariance of q_P (mm²); g_angle_std_rad: direction uncertainty (per
    perpendicular axis); residual_rms_mm: RMS voxel distance to the fitted axis;
    stylet_length_mm: measured segment length (25 mm expected, a check on the end estimate);
    probe_calibration_id: the probe calibration the scan was reconstructed with.
    """

    g_P: FloatArray
    q_P: FloatArray
    needle_length_mm: float = CALIBRATION_NEEDLE_LENGTH_MM
    cov_q_P: FloatArray = field(default_factory=lambda: np.zeros((3, 3)))
    g_angle_std_rad: float = 0.0
    residual_rms_mm: float = 0.0
    stylet_length_mm: float = float("nan")
    probe_calibration_id: str = ""

    def __post_init__(self) -> None:
        g = np.asarray(self.g_P, dtype=np.float64).reshape(3)
        q = np.asarray(self.q_P, dtype=np.float64).reshape(3)
        n = float(np.linalg.norm(g))
        if not (np.all(np.isfinite(q)) and math.isfinite(n) and n > 0.0):
            raise ValueError(f"g_P must be non-zero and q_P finite, got {g}, {q}")
        g = g / n
        g.setflags(write=False)
        q.setflags(write=False)
        object.__setattr__(self, "g_P", g)
        object.__setattr__(self, "q_P", q)
        c = np.asarray(self.cov_q_P, dtype=np.float64).reshape(3, 3)
        c.setflags(write=False)
        object.__setattr__(self, "cov_q_P", c)

    def offset_mm(self, needle_length_mm: float) -> float:
        """``λ = ℓ − ℓ_cal``: the point of a needle of length ℓ is ``q + λ g``."""
        return float(needle_length_mm) - self.needle_length_mm

    def tip_P(self, needle_length_mm: float | None = None) -> FloatArray:
        """``P_q' = P_q + λ P_g`` for a fully inserted needle of the given length (mm)."""
        lam = 0.0 if needle_length_mm is None else self.offset_mm(needle_length_mm)
        return np.asarray(self.q_P + lam * self.g_P)

    def line_R(self, T_R_P: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """The guide line in R at pose ``T_R_P``: ``(R_q, R_g)``."""
        T = check_pose(T_R_P, "T_R_P")
        return T[:3, :3] @ self.q_P + T[:3, 3], T[:3, :3] @ self.g_P

    def to_dict(self) -> dict[str, object]:
        """JSON-native dict, units in the keys."""
        return {"g_P": self.g_P.tolist(), "q_P_mm": self.q_P.tolist(),
                "needle_length_mm": self.needle_length_mm, "cov_q_P_mm2": self.cov_q_P.tolist(),
                "g_angle_std_rad": self.g_angle_std_rad,
                "residual_rms_mm": self.residual_rms_mm,
                "stylet_length_mm": self.stylet_length_mm,
                "probe_calibration_id": self.probe_calibration_id}


def guide_from_stylet(fit: StyletFit, T_R_P_insert: ArrayLike,
                      needle_length_mm: float = CALIBRATION_NEEDLE_LENGTH_MM,
                      probe_calibration_id: str = "") -> NeedleGuideCalibration:
    """``P_g = R_R_Pᵀ R_g``, ``P_q = F(θ)⁻¹ R_q`` with ``F(θ) = T_R_P_insert``, the pose at which
    the needle was inserted and the stylet implanted (III-B)."""
    T = check_pose(T_R_P_insert, "T_R_P_insert")
    R, t = T[:3, :3], T[:3, 3]
    g_P = R.T @ fit.axis.direction
    q_P = R.T @ (fit.distal_R_mm - t)
    # covariance of the distal end in R: along-axis end_std, perpendicular from the fit
    d = fit.axis.direction
    perp_var = fit.axis.point_std_mm**2 + (0.5 * fit.length_mm * fit.axis.angle_std_rad) ** 2
    C_R = fit.end_std_mm**2 * np.outer(d, d) + perp_var * (np.eye(3) - np.outer(d, d))
    return NeedleGuideCalibration(g_P, q_P, float(needle_length_mm), R.T @ C_R @ R,
                                  fit.axis.angle_std_rad, fit.axis.rms_mm, fit.length_mm,
                                  probe_calibration_id)


def calibrate_needle_guide(vol: Volume, T_R_P_insert: ArrayLike,
                           g_nominal_P: ArrayLike = (0.0, 0.0, 1.0),
                           needle_length_mm: float = CALIBRATION_NEEDLE_LENGTH_MM,
                           threshold: float | None = None,
                           dynamic_range_db: float | None = 50.0) -> tuple[NeedleGuideCalibration,
                                                                           StyletFit]:
    """Find the stylet in ``vol`` (R) and express the guide in P (III-B). Returns the
    calibration and the fit (for reports: length check, residuals)."""
    T = check_pose(T_R_P_insert, "T_R_P_insert")
    fit = find_stylet(vol, T[:3, :3] @ np.asarray(g_nominal_P, dtype=np.float64), threshold,
                      dynamic_range_db)
    cal = guide_from_stylet(fit, T, needle_length_mm, vol.metadata.get("calibration_id", ""))
    return cal, fit
