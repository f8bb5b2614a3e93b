"""Plane normal and image offset x (Kim et al. 2013, section II-E, eq. 10-12).

Assumptions: X, the scales and O are known (sections II-C, II-D); the same frames as for the
orientation.

Model: with X known the lines ``L_i = R_i X l_i`` (eq. 5) are known and span the rig plane, so
its unit normal ``n`` is the null space of the stacked ``L_iᵀ`` (n, 3): the right singular
vector of the smallest singular value. Its sign is chosen against the beams (``n`` points
toward the probe: ``nᵀ R_i X e_y < 0`` on average). A point ``I_p`` on the line of pose i is
in R

    ``R_p_i = R_i X I_p_i + R_i x + t_i``                                           (eq. 10)

and any two such points lie in the plane:

    ``nᵀ (R_p_i - R_p_j) = 0``                                                       (eq. 11)

stacked over the pairs of points of different poses (C(2n,2) minus same-pose pairs):

    ``[ nᵀ (R_i - R_j) ] x = [ nᵀ (R_j X I_p_j - R_i X I_p_i + t_j - t_i) ]``            (eq. 12)

solved for x by least squares. (The paper prints the right side with the point indices
swapped, ``R_i X p_j - R_j X p_i``; this is the form that follows from eq. 10-11.) The plane
offset is then ``d = mean(nᵀ R_p_i)``. Each observation contributes two points
``p_i ± h l_i`` px (h = half_length_px), which fix its line.

Unknowns: n (3,) unit in R, x (3,) mm in P, d mm. x along a direction ``w`` with ``nᵀ R_i w``
the same for every pose is unobservable (e.g. all poses related by rotations about n and
translations parallel to the plane); the rank check names the components. Each row
``nᵀ (R_i - R_j)`` has entries of at most 2 (a difference of two unit vectors): the physical
scale of each column of eq. 12 is ``2 √N`` (N pairs), against which
``calib.probe.observability`` finds a column of rounding noise (poses that all share one
rotation: eq. 12 is 0 = 0 for x).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from itertools import combinations

import numpy as np
from numpy.typing import ArrayLike

from calib.probe.model import (
    DEFAULT_HALF_LENGTH_PX,
    FloatArray,
    LineObservation,
    ProbeCalibrationError,
    Scales,
    check_isocenter,
    check_observations,
    check_scales,
    check_X,
    line_direction_mm,
    line_points_px,
    px_to_image_mm,
)
from calib.probe.observability import (
    DEFAULT_MIN_RELATIVE_SV,
    analyse_jacobian,
    require_observable,
)

__all__ = ["OFFSET_NAMES", "OffsetResult", "plane_normal_svd", "plane_through_points",
           "solve_offset"]

OFFSET_NAMES = ("x_P_x", "x_P_y", "x_P_z")
"""Components of the offset x of T_P_I, in P (mm)."""


@dataclass(frozen=True)
class OffsetResult:
    """n (3,) unit plane normal in R; d mm (plane nᵀp = d in R); x (3,) mm, translation of
    T_P_I; residual_rms_mm: RMS point-to-plane distance of the points used (mm);
    normal_singular_values: (3,) of the stacked L_i; condition of the eq. 12 matrix."""

    n_R: FloatArray
    d_mm: float
    x_mm: FloatArray
    residual_rms_mm: float
    normal_singular_values: FloatArray
    condition: float


def plane_normal_svd(L: ArrayLike, beams: ArrayLike | None = None) -> tuple[FloatArray,
                                                                            FloatArray]:
    """Unit normal of the plane spanned by the stacked directions L (n, 3), and the singular
    values. beams (n, 3): the beam directions ``R_i X e_y``; ``n`` is signed against them."""
    La = np.asarray(L, dtype=np.float64)
    _, sv, Vt = np.linalg.svd(La, full_matrices=True)
    n = Vt[-1]
    if beams is not None and float(np.sum(np.asarray(beams) @ n)) > 0.0:
        n = -n
    return n, sv


def plane_through_points(observations: Sequence[LineObservation],
                         scales: Mapping[float, Scales], O_px: ArrayLike, X: ArrayLike,
                         x_mm: ArrayLike, *, half_length_px: float = DEFAULT_HALF_LENGTH_PX
                         ) -> tuple[FloatArray, float]:
    """The plane ``nᵀp = d`` (n (3,) unit in R, d mm) fitted (total least squares) through the
    points ``R_p_i`` (eq. 10) that the calibration ``[X x]`` (X (3, 3), x_mm (3,)), O (2,) px
    and the scales map the observations' two points to; n signed against the beams as in
    :func:`plane_normal_svd`. The plane a given calibration (e.g. the CAD's) sees the rig in."""
    obs = tuple(observations)
    sc = check_scales(dict(scales), obs)
    O_uv = check_isocenter(O_px)
    Xa = check_X(X, "X")
    xa = np.asarray(x_mm, dtype=np.float64)
    if xa.shape != (3,) or not np.all(np.isfinite(xa)):
        raise ProbeCalibrationError(f"x_mm must be 3 finite numbers, got {x_mm!r}")
    p_R = np.concatenate([
        (px_to_image_mm(line_points_px(o, half_length_px), O_uv, sc[o.depth_mm]) @ Xa.T + xa)
        @ o.T_R_P[:3, :3].T + o.T_R_P[:3, 3] for o in obs])               # eq. 10
    c = p_R.mean(axis=0)
    beams = np.stack([o.T_R_P[:3, :3] @ Xa[:, 1] for o in obs])
    n, _ = plane_normal_svd(p_R - c, beams)
    return n, float(n @ c)


def solve_offset(observations: Sequence[LineObservation], scales: Mapping[float, Scales],
                 O_px: ArrayLike, X: ArrayLike, *,
                 half_length_px: float = DEFAULT_HALF_LENGTH_PX,
                 min_relative_sv: float = DEFAULT_MIN_RELATIVE_SV) -> OffsetResult:
    """n by SVD, then x by eq. 12 and d, for the given X (3x3), O (2,) px and scales.

    observations: ≥ 3 distinct poses; every observation (all depth settings) is used.
    Raises UnobservableError naming x_P_* when eq. 12 is rank deficient, or naming the plane
    normal when the lines are all parallel (the SVD's two smallest singular values tie).
    """
    obs = check_observations(observations, 3, "offset (eq. 10-12)")
    sc = check_scales(dict(scales), obs)
    O_uv = check_isocenter(O_px)
    Xa = check_X(X, "X")
    R = np.stack([o.T_R_P[:3, :3] for o in obs])
    t = np.stack([o.T_R_P[:3, 3] for o in obs])
    L = np.stack([R[i] @ Xa @ line_direction_mm(o.direction_px, sc[o.depth_mm])
                  for i, o in enumerate(obs)])
    beams = R @ Xa[:, 1]
    n, sv = plane_normal_svd(L, beams)
    if sv[1] < min_relative_sv * sv[0]:
        raise ProbeCalibrationError(
            f"plane normal: the lines L_i are all parallel (singular values {sv.tolist()}); "
            f"the normal of the plane is unobservable")
    # Two points per observation, in I (mm) and which observation they belong to.
    pts = np.concatenate([px_to_image_mm(line_points_px(o, half_length_px), O_uv,
                                         sc[o.depth_mm]) for o in obs])
    owner = np.repeat(np.arange(len(obs)), 2)
    pose_id = np.unique(np.stack([o.T_R_P.ravel() for o in obs]), axis=0,
                        return_inverse=True)[1].reshape(-1)[owner]
    pairs = np.array([(a, b) for a, b in combinations(range(len(pts)), 2)
                      if pose_id[a] != pose_id[b]], dtype=np.intp)
    i_, j_ = pairs[:, 0], pairs[:, 1]
    oi, oj = owner[i_], owner[j_]
    A = (n @ (R[oi] - R[oj]))                                          # eq. 12, left
    XI_i = np.einsum("nab,nb->na", R[oi] @ Xa, pts[i_])
    XI_j = np.einsum("nab,nb->na", R[oj] @ Xa, pts[j_])
    b = (XI_j - XI_i + t[oj] - t[oi]) @ n                              # eq. 12, right
    ob = require_observable(
        analyse_jacobian(A, OFFSET_NAMES, min_relative_sv,
                         column_scales=np.full(3, 2.0 * np.sqrt(len(A)))),
        "eq. 12 is rank deficient: the poses do not tilt the plane normal in the probe frame "
        "(translations parallel to the plane and rotations about its normal add nothing)")
    x, *_ = np.linalg.lstsq(A, b, rcond=None)
    p_R = np.einsum("nab,nb->na", R[owner] @ Xa, pts) + np.einsum("nab,b->na", R[owner], x) \
        + t[owner]                                                     # eq. 10
    h = p_R @ n
    d = float(np.mean(h))
    r = h - d
    return OffsetResult(n, d, x, float(np.sqrt(np.mean(r * r))), sv, ob.condition)
