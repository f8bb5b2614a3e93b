"""The three validation experiments of Kim 2013 (sections IV-V), as pure maths.

(a) Probe calibration accuracy, string grid (IV-A, V-A). Six Φ0.36 mm strings form a 3x3
    orthogonal grid with 20 mm spacing, in two crossing layers. The strings are segmented in
    the 3-D scan, each fitted with a 3-D line, and the nine "intersection points" computed (the
    strings of the two layers do not touch, so an intersection is the midpoint of the common
    perpendicular of a string pair, one string from each layer). Compared with the CAD model:

    * the angles between the ``C(6,2) = 15`` string pairs (true 0° within a layer, 90° across),
    * the distances between the ``C(9,2) = 36`` intersection pairs (true 20, 40, 20√2, 20√5,
      40√2 mm).

    Accuracy = mean of the differences (measured − true), precision = their sample standard
    deviation (paper: 0.08° / 0.46° and 0.06 mm / 0.40 mm).

(b) Reversed targeting (IV-B, V-B, Table I). At 12 robot orientations ``(Ry, Rx, Rz)`` the robot
    implants a marker at the needle point; ``R_q = F(θ) · P_q`` is where forward kinematics and
    the needle-guide calibration put it, ``R_p`` where the scan images it. The table lists
    ``R_p − R_q`` (X, Y, Z, norm); accuracy = column means, precision = column sample standard
    deviations (ddof = 1: this reproduces the paper's last two rows from its 12 rows).
    :data:`TABLE_I` holds the paper's rows.

(c) Direct targeting (IV-C, V-C). Six inclusions are segmented in a rotary scan, their centroids
    targeted with the needle point, and the error is the distance between the placed marker
    and the targeted centroid; accuracy = mean norm, precision = its standard deviation (paper:
    1.55 mm / 0.55 mm).

All points in the robot frame R, mm; angles in radians inside (``*_deg`` fields say so).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from calib.needle import Line3, fit_line_pca
from calib.reconstruct import Volume

__all__ = [
    "TABLE_I",
    "TABLE_I_ORIENTATIONS_DEG",
    "Blob",
    "ErrorStats",
    "StringGridResult",
    "TargetingTable",
    "closest_points",
    "line_angle_rad",
    "match_points",
    "segment_blobs",
    "segment_lines",
    "string_grid_cad",
    "string_grid_validation",
    "targeting_table",
]

FloatArray = NDArray[np.float64]

TABLE_I_ORIENTATIONS_DEG: tuple[tuple[float, float, float], ...] = (
    (-20.0, -15.0, -30.0), (-20.0, -15.0, 30.0), (0.0, -15.0, -30.0), (0.0, -15.0, 30.0),
    (20.0, -15.0, -30.0), (20.0, -15.0, 30.0), (-20.0, 15.0, -30.0), (-20.0, 15.0, 30.0),
    (0.0, 15.0, -30.0), (0.0, 15.0, 30.0), (20.0, 15.0, -30.0), (20.0, 15.0, 30.0),
)
"""Kim 2013 Table I robot orientations ``(Ry, Rx, Rz)`` in degrees (joints ry, rx, rz)."""

TABLE_I: tuple[tuple[float, float, float, float], ...] = (
    (0.690, -0.296, -1.328, 1.525), (0.374, -0.463, 0.866, 1.051),
    (0.045, -1.170, -1.457, 1.869), (-0.906, -2.182, -1.711, 2.917),
    (-0.886, -0.021, -1.409, 1.664), (-1.863, -1.756, -2.041, 3.274),
    (3.944, 1.404, -1.355, 4.400), (1.112, 0.498, -1.895, 2.253),
    (1.019, 1.641, -1.889, 2.702), (-1.427, 0.3585, -1.922, 2.421),
    (0.260, 1.848, -2.064, 2.783), (-0.572, 0.372, -1.235, 1.411),
)
"""Kim 2013 Table I: ``R_p − R_q`` (X, Y, Z, norm) mm per orientation of
:data:`TABLE_I_ORIENTATIONS_DEG` (paper's accuracy row 0.149, 0.019, −1.453, 2.356; precision
1.528, 1.283, 0.789, 0.937)."""


@dataclass(frozen=True)
class ErrorStats:
    """Accuracy (mean of the differences) and precision (sample std, ddof = 1) of a measure."""

    accuracy: float
    precision: float
    mean_abs: float
    max_abs: float
    n: int

    @classmethod
    def of(cls, diffs: ArrayLike) -> ErrorStats:
        d = np.asarray(diffs, dtype=np.float64).reshape(-1)
        if d.size == 0:
            raise ValueError("ErrorStats needs at least one difference")
        prec = float(np.std(d, ddof=1)) if d.size > 1 else 0.0
        return cls(float(d.mean()), prec, float(np.abs(d).mean()), float(np.abs(d).max()),
                   int(d.size))


# --------------------------------------------------------------------------- (a) string grid
def line_angle_rad(a: Line3, b: Line3) -> float:
    """Angle between two undirected lines, in [0, π/2] rad."""
    c = min(abs(float(a.direction @ b.direction)), 1.0)
    return math.acos(c)


def closest_points(a: Line3, b: Line3) -> tuple[FloatArray, FloatArray]:
    """Points of lines a and b closest to each other (ends of the common perpendicular), mm.
    Raises ValueError for (near-)parallel lines, which have no unique pair."""
    d1, d2 = a.direction, b.direction
    w = a.point - b.point
    bb = float(d1 @ d2)
    den = 1.0 - bb * bb
    if den < 1e-12:
        raise ValueError("lines are parallel: no unique closest points")
    d, e = float(d1 @ w), float(d2 @ w)
    s = (bb * e - d) / den
    t = (e - bb * d) / den
    return a.point + s * d1, b.point + t * d2


def string_grid_cad(spacing_mm: float = 20.0, layer_gap_mm: float = 20.0
                    ) -> tuple[list[Line3], list[Line3]]:
    """CAD model of the 3x3 grid in its own frame G: layer 0 along x at y = -s, 0, s (z = 0),
    layer 1 along y at x = -s, 0, s (z = gap). Same layout as the simulator's string grid."""
    s = float(spacing_mm)
    l0 = [Line3(np.array([0.0, o, 0.0]), np.array([1.0, 0.0, 0.0])) for o in (-s, 0.0, s)]
    l1 = [Line3(np.array([o, 0.0, layer_gap_mm]), np.array([0.0, 1.0, 0.0])) for o in (-s, 0.0, s)]
    return l0, l1


@dataclass(frozen=True)
class StringGridResult:
    """String-grid validation (V-A).

    lines: the six fitted strings, layer 0 then layer 1, each ordered across the grid;
    intersections_mm: (9, 3) midpoints of the common perpendiculars, index 3·i + j for layer-0
    string i and layer-1 string j; angle_pairs: the 15 ``(a, b)`` index pairs;
    angles_deg / true_angles_deg: (15,); distance_pairs: the 36 pairs of intersection indices;
    distances_mm / true_distances_mm: (36,); angle_stats (deg), distance_stats (mm): accuracy
    and precision of measured − true; line_rms_mm: (6,) RMS point-to-line residual of each fit.
    """

    lines: tuple[Line3, ...]
    intersections_mm: FloatArray
    angle_pairs: tuple[tuple[int, int], ...]
    angles_deg: FloatArray
    true_angles_deg: FloatArray
    distance_pairs: tuple[tuple[int, int], ...]
    distances_mm: FloatArray
    true_distances_mm: FloatArray
    angle_stats: ErrorStats
    distance_stats: ErrorStats
    line_rms_mm: FloatArray


def _order_layers(lines: Sequence[Line3]) -> tuple[list[Line3], list[Line3]]:
    if len(lines) != 6:
        raise ValueError(f"the string grid has 6 strings, got {len(lines)} lines")
    ref = lines[0].direction
    layer0 = [ln for ln in lines if abs(float(ln.direction @ ref)) >= math.cos(math.radians(45))]
    layer1 = [ln for ln in lines if abs(float(ln.direction @ ref)) < math.cos(math.radians(45))]
    if len(layer0) != 3 or len(layer1) != 3:
        dirs = [ln.direction.round(3).tolist() for ln in lines]
        raise ValueError(f"expected two layers of 3 parallel strings, got {len(layer0)} and "
                         f"{len(layer1)} (directions {dirs})")
    # order each layer along the other layer's mean direction (a consistent grid labelling)
    d0 = np.mean([ln.direction * np.sign(ln.direction @ layer0[0].direction) for ln in layer0], 0)
    d1 = np.mean([ln.direction * np.sign(ln.direction @ layer1[0].direction) for ln in layer1], 0)
    layer0.sort(key=lambda ln: float(ln.point @ d1))
    layer1.sort(key=lambda ln: float(ln.point @ d0))
    return layer0, layer1


def _intersections(layer0: Sequence[Line3], layer1: Sequence[Line3]) -> FloatArray:
    pts = []
    for a in layer0:
        for b in layer1:
            pa, pb = closest_points(a, b)
            pts.append(0.5 * (pa + pb))
    return np.asarray(pts)


def string_grid_validation(lines: Sequence[Line3], spacing_mm: float = 20.0,
                           layer_gap_mm: float = 20.0) -> StringGridResult:
    """Angles (15 pairs) and intersection distances (36 pairs) of six fitted strings versus the
    CAD grid (``spacing_mm``, ``layer_gap_mm``); see the module docstring. ``lines`` in any
    order (they are split into layers by direction and ordered across the grid)."""
    layer0, layer1 = _order_layers(lines)
    ordered = (*layer0, *layer1)
    c0, c1 = string_grid_cad(spacing_mm, layer_gap_mm)
    cad = (*c0, *c1)
    apairs = tuple(itertools.combinations(range(6), 2))
    ang = np.array([math.degrees(line_angle_rad(ordered[a], ordered[b])) for a, b in apairs])
    ang_true = np.array([math.degrees(line_angle_rad(cad[a], cad[b])) for a, b in apairs])
    X = _intersections(layer0, layer1)
    Xc = _intersections(c0, c1)
    dpairs = tuple(itertools.combinations(range(9), 2))
    dist = np.array([float(np.linalg.norm(X[a] - X[b])) for a, b in dpairs])
    dist_true = np.array([float(np.linalg.norm(Xc[a] - Xc[b])) for a, b in dpairs])
    return StringGridResult(
        ordered, X, apairs, ang, ang_true, dpairs, dist, dist_true,
        ErrorStats.of(ang - ang_true), ErrorStats.of(dist - dist_true),
        np.array([ln.rms_mm for ln in ordered]))


def _smooth_normalised(vol: Volume, sigma_mm: float) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Gaussian smoothing restricted to covered voxels (normalised convolution)."""
    cov = vol.covered
    sig = sigma_mm / vol.spacing_mm
    data = np.asarray(vol.data, dtype=np.float32) * cov
    num = ndimage.gaussian_filter(data, sig, mode="constant")
    den = ndimage.gaussian_filter(cov.astype(np.float32), sig, mode="constant")
    out = np.zeros_like(num)
    np.divide(num, den, out=out, where=den > 1e-3)
    return out.astype(np.float64), cov & (den > 0.5)


def segment_lines(vol: Volume, n_lines: int, threshold: float | None = None,
                  min_length_mm: float = 10.0, sigma_mm: float = 0.0) -> list[Line3]:
    """Bright thin lines (strings) in a volume: threshold, connected components (26-connected),
    the ``n_lines`` largest components at least ``min_length_mm`` long, each fitted by PCA
    (grey-level weighted). ``threshold`` defaults to the midpoint between the covered
    background median and the 99.9th percentile. Raises ValueError if fewer lines are found."""
    if sigma_mm > 0.0:
        data, cov = _smooth_normalised(vol, sigma_mm)
    else:
        data, cov = np.asarray(vol.data, dtype=np.float64), vol.covered
    vals = data[cov]
    thr = (float(threshold) if threshold is not None
           else 0.5 * (float(np.median(vals)) + float(np.percentile(vals, 99.9))))
    lab, n = ndimage.label((data > thr) & cov, structure=np.ones((3, 3, 3)))
    if n == 0:
        raise ValueError(f"no voxel above threshold {thr:.1f}")
    sizes = np.bincount(lab.reshape(-1))[1:]
    order = np.argsort(sizes)[::-1]
    out: list[Line3] = []
    for c in order:
        ijk = np.argwhere(lab == c + 1)
        pts = vol.voxel_to_R(ijk)
        w = data[tuple(ijk.T)] - thr
        line = fit_line_pca(pts, np.maximum(w, 1e-6))
        if line.length_mm >= min_length_mm:
            out.append(line)
        if len(out) == n_lines:
            return out
    raise ValueError(f"found {len(out)} line(s) of >= {min_length_mm} mm, expected {n_lines} "
                     f"(threshold {thr:.1f}, {n} components)")


# --------------------------------------------------------------------------- blobs (inclusions)
@dataclass(frozen=True)
class Blob:
    """A segmented blob (inclusion). centre_R_mm: (3,) centroid in R; volume_mm3; polarity +1
    hyperechoic / -1 hypoechoic; contrast: mean smoothed grey level minus background."""

    centre_R_mm: FloatArray
    volume_mm3: float
    polarity: int
    contrast: float
    n_voxels: int


def segment_blobs(vol: Volume, n_expected: int | None = None, sigma_mm: float = 1.5,
                  k_sigma: float = 2.0, min_volume_mm3: float = 100.0,
                  max_volume_mm3: float = 5000.0, polarity: int = 0,
                  refine: bool = True, min_contrast: float = 5.0,
                  outside_fraction: float = 0.3) -> list[Blob]:
    """Inclusions as blobs brighter or darker than the background.

    Detection: the volume is smoothed (Gaussian ``sigma_mm`` over covered voxels only, so
    speckle averages out); background = median, noise σ = 1.4826·MAD of the smoothed covered
    voxels; voxels beyond ``background ± max(k_sigma·σ, min_contrast)`` (grey levels; the
    floor keeps a nearly noise-free background from merging every blob's tail) are labelled
    (26-connected) and the
    components of ``min..max_volume_mm3`` not touching uncovered space nor the grid border are
    candidates. ``polarity``: +1 bright only, −1 dark only, 0 both.
    Refinement (``refine``): each candidate is re-thresholded at half its own peak contrast
    (95th percentile of its |smoothed − background|) and the connected region around it kept:
    a half-maximum contour is symmetric about the centre of a blurred sphere whatever its
    contrast, so the centroid does not depend on a global threshold.
    Outside the phantom: voxels darker than ``outside_fraction`` of the background level are
    the anechoic water (or air, or a shadow) around the phantom, far darker than any inclusion
    (a hypoechoic inclusion of -12 dB is at about 60 % of the background on a 50 dB display);
    a candidate touching them is not an inclusion but the phantom's edge.
    Sorted by ``|contrast|·volume`` (strongest first), at most ``n_expected``.
    """
    sm, cov = _smooth_normalised(vol, sigma_mm)
    vals = sm[cov]
    bg = float(np.median(vals))
    noise = 1.4826 * float(np.median(np.abs(vals - bg)))
    voxel_mm3 = float(np.prod(vol.spacing_mm))
    edge = ~cov | (cov & (sm < outside_fraction * bg))
    edge[0, :, :] = edge[-1, :, :] = edge[:, 0, :] = edge[:, -1, :] = True
    edge[:, :, 0] = edge[:, :, -1] = True
    edge = ndimage.binary_dilation(edge)
    blobs: list[Blob] = []
    st = np.ones((3, 3, 3))
    for pol in (+1, -1):
        if polarity not in (0, pol):
            continue
        contrast = (sm - bg) * pol
        thr = max(k_sigma * noise, float(min_contrast))
        lab, _ = ndimage.label((contrast > thr) & cov, structure=st)
        for c, sl in enumerate(ndimage.find_objects(lab), start=1):
            if sl is None:
                continue
            comp = lab[sl] == c
            vmm = float(comp.sum()) * voxel_mm3
            if not (min_volume_mm3 <= vmm <= max_volume_mm3) or bool(edge[sl][comp].any()):
                continue
            region, off = comp, np.array([s_.start for s_ in sl])
            if refine:
                pad = 3
                box = tuple(slice(max(s_.start - pad, 0), min(s_.stop + pad, n_))
                            for s_, n_ in zip(sl, lab.shape, strict=True))
                boff = np.array([b.start for b in box])
                local = contrast[box]
                peak = float(np.percentile(contrast[sl][comp], 95))
                rl, _ = ndimage.label((local > 0.5 * peak) & cov[box], structure=st)
                seed_ids = np.unique(rl[tuple((np.argwhere(comp) + off - boff).T)])
                seed_ids = seed_ids[seed_ids > 0]
                if seed_ids.size:
                    region, off = np.isin(rl, seed_ids), boff
                    vmm = float(region.sum()) * voxel_mm3
            ijk = np.argwhere(region) + off
            cen = ijk.mean(axis=0)
            mean_c = float(contrast[tuple(ijk.T)].mean()) * pol
            blobs.append(Blob(vol.voxel_to_R(cen), vmm, pol, mean_c, int(ijk.shape[0])))
    blobs.sort(key=lambda b: -abs(b.contrast) * b.volume_mm3)
    return blobs[:n_expected] if n_expected is not None else blobs


def match_points(found: ArrayLike, truth: ArrayLike) -> tuple[NDArray[np.intp], FloatArray]:
    """Optimal one-to-one assignment (Hungarian) of found points (n, 3) to truth (m, 3), n ≤ m:
    returns for each found point the truth index and the distance (mm)."""
    from scipy.optimize import linear_sum_assignment

    F = np.asarray(found, dtype=np.float64).reshape(-1, 3)
    T = np.asarray(truth, dtype=np.float64).reshape(-1, 3)
    C = np.linalg.norm(F[:, None, :] - T[None, :, :], axis=2)
    r, c = linear_sum_assignment(C)
    idx = np.empty(F.shape[0], dtype=np.intp)
    idx[r] = c
    return idx, C[np.arange(F.shape[0]), idx]


# --------------------------------------------------------------------------- (b), (c) targeting
@dataclass(frozen=True)
class TargetingTable:
    """Targeting errors ``e_i = R_p_i − R_q_i`` (mm, R): rows (n, 4) = X, Y, Z, norm;
    accuracy (4,) = column means, precision (4,) = column sample std (ddof = 1), as Table I.
    The paper's scalar accuracy is ``accuracy[3]`` (mean norm) and precision ``precision[3]``.
    labels: per row, e.g. the orientation in degrees."""

    rows: FloatArray
    accuracy: FloatArray
    precision: FloatArray
    labels: tuple[str, ...]

    def markdown(self, label_header: str = "case") -> str:
        """The table as Markdown (mm)."""
        lines = [f"| {label_header} | X [mm] | Y [mm] | Z [mm] | Norm [mm] |",
                 "| --- | ---: | ---: | ---: | ---: |"]
        for lab, r in zip(self.labels, self.rows, strict=True):
            lines.append(f"| {lab} | " + " | ".join(f"{v:.3f}" for v in r) + " |")
        lines.append("| Accuracy | " + " | ".join(f"{v:.3f}" for v in self.accuracy) + " |")
        lines.append("| Precision | " + " | ".join(f"{v:.3f}" for v in self.precision) + " |")
        return "\n".join(lines)


def targeting_table(measured_R_mm: ArrayLike, planned_R_mm: ArrayLike,
                    labels: Sequence[str] | None = None) -> TargetingTable:
    """Error table of measured (imaged marker ``R_p``, or placed tip) minus planned
    (``R_q = F(θ)·P_q``, or target) positions, both (n, 3) in R mm; Table I's layout."""
    p = np.asarray(measured_R_mm, dtype=np.float64).reshape(-1, 3)
    q = np.asarray(planned_R_mm, dtype=np.float64).reshape(-1, 3)
    if p.shape != q.shape or p.shape[0] == 0:
        raise ValueError(f"measured {p.shape} and planned {q.shape} must be equal (n, 3), n > 0")
    e = p - q
    rows = np.column_stack([e, np.linalg.norm(e, axis=1)])
    prec = rows.std(axis=0, ddof=1) if rows.shape[0] > 1 else np.zeros(4)
    labs = tuple(labels) if labels is not None else tuple(str(i) for i in range(rows.shape[0]))
    if len(labs) != rows.shape[0]:
        raise ValueError(f"{len(labs)} labels for {rows.shape[0]} rows")
    return TargetingTable(rows, rows.mean(axis=0), prec, labs)
