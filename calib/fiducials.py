"""N-wire fiducials in a B-mode frame: the wire cross-sections of a multi-N phantom, found and
grouped by the phantom's geometry (the fiducial detection step of PLUS Toolkit's calibration,
``PlusFidSegmentation`` + ``PlusFidLineFinder``/``PlusFidLabeling``; Chen et al. 2009).

Model.  An N-wire pattern is three wires in one plane of the phantom: two parallel outer wires
``w1``, ``w3`` a distance ``D`` apart and a diagonal ``w2`` joining them.  The image plane cuts
the pattern's plane along a line, so the pattern's three wire echoes are collinear, the middle
one between the outer two, and the outer two at least ``D`` apart (``D / cos θ`` for an image
plane at θ to the wires' normal plane).  Parallel patterns (the double-N phantom of PLUS's iCal:
two patterns 20 mm apart) give parallel lines, at least the pattern spacing apart.

Pipeline: compact echoes (:func:`calib.blobs.find_blobs`), the strongest ``max_candidates``;
every pair of candidates whose distance is in [``min_scale`` · D, ``max_scale`` · D] and whose
direction is within ``max_theta_deg`` of the image's u axis, with a third candidate within
``collinear_tol_mm`` of the segment between them, is one pattern line; the set of pattern lines,
one per pattern, pairwise parallel within ``max_angle_diff_deg`` and at the pattern spacing
(same scale window), with the largest total intensity, is the detection.

Output: points in px, pattern by pattern in the order of the phantom definition's patterns as
they appear from the top of the image (smallest v first), each pattern's points from left to
right (u increasing); which wire each point is depends on the probe's orientation and is left to
the calibration that uses them.  A miss says why.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from calib.blobs import Blob, find_blobs
from calib.echo_filters import DEFAULT_SPACING_MM_PER_PX, check_spacing


class PhantomDefinitionError(ValueError):
    """A phantom definition that cannot be a multi-N phantom; names the pattern and wire."""


@dataclass(frozen=True)
class NWire:
    """One wire: its end points in the phantom frame (mm), as PLUS's ``EndPointFront``/``Back``."""

    name: str
    front_mm: tuple[float, float, float]
    back_mm: tuple[float, float, float]


@dataclass(frozen=True)
class NWirePattern:
    """Three wires w1, w2, w3 of one N: w1 and w3 parallel, w2 the diagonal."""

    wires: tuple[NWire, NWire, NWire]

    def outer_distance_mm(self) -> float:
        """D: distance between the outer wires (mm), checked parallel."""
        w1, _, w3 = self.wires
        a = np.subtract(w1.back_mm, w1.front_mm).astype(np.float64)
        b = np.subtract(w3.back_mm, w3.front_mm).astype(np.float64)
        cos = abs(float(a @ b)) / float(np.linalg.norm(a) * np.linalg.norm(b))
        if cos < math.cos(math.radians(1.0)):
            raise PhantomDefinitionError(f"wires {w1.name} and {w3.name} are not parallel "
                                         f"({math.degrees(math.acos(min(cos, 1.0))):.2f}°)")
        d = np.subtract(w3.front_mm, w1.front_mm)
        a /= np.linalg.norm(a)
        return float(np.linalg.norm(d - (d @ a) * a))

    def plane(self) -> tuple[NDArray[np.float64], float]:
        """The pattern's plane: unit normal n and offset c (n · p = c, mm)."""
        p = np.array([self.wires[0].front_mm, self.wires[0].back_mm, self.wires[2].front_mm])
        n = np.cross(p[1] - p[0], p[2] - p[0])
        n /= np.linalg.norm(n)
        return n, float(n @ p[0])


@dataclass(frozen=True)
class MultiNPhantom:
    """A phantom of parallel N-wire patterns (PLUS ``<PhantomDefinition>`` of Type "Multi-N")."""

    name: str
    patterns: tuple[NWirePattern, ...]

    def __post_init__(self) -> None:
        if not self.patterns:
            raise PhantomDefinitionError(f"phantom {self.name!r} has no N-wire pattern")
        n0, _ = self.patterns[0].plane()
        offs = []
        for i, p in enumerate(self.patterns):
            p.outer_distance_mm()
            n, c = p.plane()
            if abs(float(n @ n0)) < np.cos(np.deg2rad(1.0)):
                raise PhantomDefinitionError(f"pattern {i + 1} of {self.name!r} is not parallel "
                                             "to pattern 1")
            offs.append(c if float(n @ n0) > 0 else -c)
        gaps = tuple(abs(b - a) for a, b in itertools.pairwise(offs))
        if any(g < 1.0 for g in gaps):
            raise PhantomDefinitionError(f"patterns of {self.name!r} less than 1 mm apart: "
                                         f"{gaps} mm")
        object.__setattr__(self, "_gaps", gaps)
        object.__setattr__(self, "_outer", max(p.outer_distance_mm() for p in self.patterns))

    def spacings_mm(self) -> tuple[float, ...]:
        """Distances (mm) between consecutive patterns' planes, in definition order."""
        return self._gaps  # type: ignore[attr-defined]

    def outer_distance_mm(self) -> float:
        """The largest outer-wire distance D of its patterns (mm)."""
        return self._outer  # type: ignore[attr-defined]


@dataclass(frozen=True)
class PatternLine:
    """Three collinear fiducials of one pattern: points (3, 2) px left to right, their summed
    blob intensity, the line's angle from +u (deg) and its TLS residual (px RMS)."""

    points_px: tuple[tuple[float, float], ...]
    intensity: float
    angle_deg: float
    residual_px: float


@dataclass(frozen=True)
class FiducialDetection:
    """The phantom's fiducials in one frame: one PatternLine per pattern, top first; ``blobs``
    are the candidates considered (for display)."""

    lines: tuple[PatternLine, ...]
    blobs: tuple[Blob, ...]

    @property
    def points_px(self) -> NDArray[np.float64]:
        """(3 x patterns, 2) px, line by line."""
        return np.array([p for ln in self.lines for p in ln.points_px], dtype=np.float64)


@dataclass(frozen=True)
class FiducialMiss:
    """No detection, and why: ``reason`` one of "few candidates", "no pattern line",
    "no pattern set"; ``message`` says it with the numbers."""

    reason: str
    message: str
    blobs: tuple[Blob, ...]


def _pattern_lines(P: NDArray[np.float64], w: NDArray[np.float64], outer_px: float,
                   min_scale: float, max_scale: float, tol_px: float, max_theta_deg: float
                   ) -> list[tuple[int, int, int, float]]:
    """Candidate index triples (left, middle, right, intensity) that can be one pattern."""
    d = P[None, :, :] - P[:, None, :]  # d[i, j] = P_j - P_i
    length = np.hypot(d[..., 0], d[..., 1])
    ang = np.degrees(np.arctan2(d[..., 1], d[..., 0]))
    ok = ((d[..., 0] > 0) & (np.abs(ang) <= max_theta_deg)
          & (length >= min_scale * outer_px) & (length <= max_scale * outer_px))
    ii, jj = np.nonzero(ok)
    if ii.size == 0:
        return []
    u = d[ii, jj] / length[ii, jj][:, None]  # (M, 2) unit directions
    rel = P[None, :, :] - P[ii][:, None, :]  # (M, K, 2)
    t = rel[..., 0] * u[:, None, 0] + rel[..., 1] * u[:, None, 1]
    off = np.abs(rel[..., 1] * u[:, None, 0] - rel[..., 0] * u[:, None, 1])
    L = length[ii, jj][:, None]
    mid = (off < tol_px) & (t > 0.05 * L) & (t < 0.95 * L)
    m = np.arange(ii.size)
    mid[m, ii] = False
    mid[m, jj] = False
    has = np.any(mid, axis=1)
    k = np.argmax(np.where(mid, w[None, :], -np.inf), axis=1)
    return [(int(a), int(c), int(b), float(w[a] + w[b] + w[c]))
            for a, b, c in zip(ii[has], jj[has], k[has], strict=True)]


def _tls_angle_residual(pts: NDArray[np.float64]) -> tuple[float, float, NDArray[np.float64]]:
    c = pts.mean(axis=0)
    _, sv, vt = np.linalg.svd(pts - c)
    d = vt[0] if vt[0, 0] >= 0 else -vt[0]
    res = float(sv[-1] / np.sqrt(len(pts)))
    return float(np.degrees(np.arctan2(d[1], d[0]))), res, c


def find_fiducials(image: NDArray[np.uint8], phantom: MultiNPhantom, *,
                   spacing_mm_per_px: float = DEFAULT_SPACING_MM_PER_PX,
                   roi: tuple[int, int, int, int] | None = None, max_candidates: int = 48,
                   collinear_tol_mm: float = 1.38, max_theta_deg: float = 70.0,
                   max_angle_diff_deg: float = 11.0, min_scale: float = 0.85,
                   max_scale: float = 1.35, scale_tol: float = 0.1,
                   max_shift_mm: float = 10.0) -> FiducialDetection | FiducialMiss:
    """Find the phantom's N-wire fiducials in a frame (see the module doc).

    spacing_mm_per_px: approximate pixel size (probe profile or the scanner's ruler: a 10 %
    error is tolerated by the scale window); roi: search box (u0, v0, u1, v1); the tolerances
    default to PLUS's iCal settings (CollinearPointsMaxDistanceFromLineMm, MaxThetaDegrees,
    MaxAngleDifferenceDegrees, MaxLineShiftMm).  min_scale/max_scale: the window of the
    outer-wire distance and the pattern spacing, as multiples of the phantom's (tilted planes
    see them longer); scale_tol: the patterns of one set have their outer wires at the same
    multiple of D within this fraction (one image plane cuts parallel patterns alike);
    max_shift_mm: the lines' centres differ by at most this along the lines.
    """
    s = check_spacing(spacing_mm_per_px)
    blobs = tuple(find_blobs(image, spacing_mm_per_px=s, roi=roi, max_blobs=max_candidates))
    n_pat = len(phantom.patterns)
    if len(blobs) < 3 * n_pat:
        return FiducialMiss("few candidates", f"{len(blobs)} compact echoes, the phantom has "
                            f"{3 * n_pat} wires", blobs)
    P = np.array([b.centroid_px for b in blobs])
    w = np.array([b.intensity for b in blobs])
    outer = phantom.outer_distance_mm() / s
    triples = _pattern_lines(P, w, outer, min_scale, max_scale, collinear_tol_mm / s,
                             max_theta_deg)
    if len(triples) < n_pat:
        return FiducialMiss("no pattern line", f"{len(triples)} collinear triples of "
                            f"{outer * s:.1f} mm, the phantom has {n_pat} patterns", blobs)
    idx = np.array([t[:3] for t in triples], dtype=np.int64)  # (T, 3) left, middle, right
    score = np.array([t[3] for t in triples])
    ang = np.degrees(np.arctan2(P[idx[:, 2], 1] - P[idx[:, 0], 1],
                                P[idx[:, 2], 0] - P[idx[:, 0], 0]))
    centre = P[idx].mean(axis=1)
    scale = np.hypot(*(P[idx[:, 2]] - P[idx[:, 0]]).T) / outer  # outer distance / D
    th = np.deg2rad(ang)
    nrm = np.stack([-np.sin(th), np.cos(th)], axis=1)
    dirs = np.stack([np.cos(th), np.sin(th)], axis=1)
    rel = centre[None, :, :] - centre[:, None, :]  # rel[i, j] = c_j - c_i
    dist = np.einsum("ijk,ik->ij", rel, nrm)  # along line i's normal
    shift = np.abs(np.einsum("ijk,ik->ij", rel, dirs))
    disjoint = ~np.any(idx[:, None, :, None] == idx[None, :, None, :], axis=(2, 3))
    common = (disjoint & (np.abs(ang[:, None] - ang[None, :]) <= max_angle_diff_deg)
              & (np.abs(scale[:, None] - scale[None, :]) <= scale_tol * scale[:, None])
              & (shift <= max_shift_mm / s))
    best: tuple[float, list[int]] | None = None
    for sign in (1.0, -1.0):
        total = score.copy()
        back: list[NDArray[np.int64]] = []
        for sp_mm in phantom.spacings_mm():
            sp = sp_mm / s
            ok = common & (sign * dist >= min_scale * sp) & (sign * dist <= max_scale * sp)
            cand = np.where(ok, total[:, None], -np.inf)  # (from i, to j)
            frm = np.argmax(cand, axis=0)
            total = cand[frm, np.arange(len(triples))] + score
            back.append(frm)
        j = int(np.argmax(total))
        if not np.isfinite(total[j]):
            continue
        chain = [j]
        for frm in reversed(back):
            chain.append(int(frm[chain[-1]]))
        used = idx[chain].ravel()
        if len(set(used.tolist())) != used.size:
            continue  # a blob in two non-consecutive lines: no valid set this way
        if best is None or total[j] > best[0]:
            best = (float(total[j]), chain[::-1])
    if best is None:
        return FiducialMiss("no pattern set", f"{len(triples)} pattern lines, none "
                            f"{n_pat} parallel at the phantom's spacing "
                            f"{phantom.spacings_mm()} mm", blobs)
    lines = []
    for i in best[1]:
        pts = P[idx[i]]
        a_deg, res, _ = _tls_angle_residual(pts)
        pts = pts[np.argsort(pts[:, 0])]
        lines.append(PatternLine(tuple((float(x), float(y)) for x, y in pts), float(score[i]),
                                 a_deg, res))
    lines.sort(key=lambda ln: float(np.mean([p[1] for p in ln.points_px])))
    return FiducialDetection(tuple(lines), blobs)
