"""Image orientation X by the linearised coplanarity of line triples (Kim et al. 2013, II-D).

Assumptions: scales and isocenter known (so line directions are in mm); the rig is one plane;
the CAD model gives an initial ``X_0`` within a few degrees of the truth.

Model: the line imaged at pose i, direction ``l_i`` (unit, in I, mm), has the direction

    ``L_i = R_i X l_i``  in R                                                         (eq. 5)

and any three such lines lie in the rig plane:

    ``f_ijk(X) = L_iᵀ (L_j × L_k) = 0``                                               (eq. 6)

With ``X = X_0 e^δ̂ ≈ X_0 (I + δ̂)`` (eq. 7) and ``M_i = R_i X_0``, each line moves by
``dL_i = M_i (δ × l_i) = -M_i l̂_i δ``, and the triple product (eq. 8) linearises to

    ``g_ijkᵀ δ = -f_ijk(X_0)``,
    ``g_ijkᵀ = -(L_j×L_k)ᵀ M_i l̂_i - (L_k×L_i)ᵀ M_j l̂_j - (L_i×L_j)ᵀ M_k l̂_k``        (eq. 9)

stacked over all C(n,3) triples and solved for δ by least squares; then ``X_0 ← X_0 e^δ̂``,
repeated until ``|δ|`` is below ``tol_rad``. This is eq. 9 written in R; the paper writes the
same rows in the frame of pose j (``Q_ji = X_0ᵀ R_jᵀ R_i X_0``, ``a_ji = Q_ji l_i``,
``b_ji = l̂_j Q_ji l_i``), which gives the same numbers since a triple product is invariant under
a common rotation. The update uses the exact exponential ``e^δ̂`` so X stays a rotation.

Unknowns: X (3x3 rotation, the rotation of T_P_I). The rotation of X about the plane normal
(seen in I) is unobservable when every pose differs from the others by a rotation about the
normal; the rank check names it. When every pose has the same rotation ``R_i`` (translations
only), ``f_ijk(X) = det(l_i, l_j, l_k) = 0`` for every X (the l_i lie in the image plane): the
columns of eq. 9 are rounding noise, whatever the detection noise, and all of X is free; the
excitation check (column norms against ``TRIPLE_BOUND``) names rot_x_I, rot_y_I and rot_z_I.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from itertools import combinations

import numpy as np
from numpy.typing import ArrayLike

from calib.probe.model import (
    FloatArray,
    LineObservation,
    ProbeCalibrationError,
    Scales,
    check_observations,
    check_scales,
    check_X,
    line_direction_mm,
    pose_groups,
    skew,
    so3_exp,
)
from calib.probe.observability import (
    DEFAULT_MIN_RELATIVE_SV,
    analyse_jacobian,
    require_observable,
)

__all__ = ["ROTATION_NAMES", "TRIPLE_BOUND", "OrientationResult", "coplanarity_system",
           "solve_orientation"]

ROTATION_NAMES = ("rot_x_I", "rot_y_I", "rot_z_I")
"""Components of δ (eq. 7): rotations of X about the image axes x_I, y_I, z_I (rad)."""

TRIPLE_BOUND = 3.0
"""Bound of ``|∂f_ijk/∂δ_c|`` (per rad) of one row of eq. 9: three terms, each a cross product
of unit lines times a unit line turned by a unit rotation. Its column norm at full excitation
is ``3 √T`` (T triples): the physical scale ``c`` of ``calib.probe.observability``."""


@dataclass(frozen=True)
class OrientationResult:
    """X (3, 3) rotation of T_P_I; iterations of eq. 9; last_step_rad = |δ| of the last one;
    residual_rms: RMS of the triple products ``f_ijk`` (dimensionless, unit vectors);
    n_triples used; condition of the column-normalised eq. 9 matrix."""

    X: FloatArray
    iterations: int
    last_step_rad: float
    residual_rms: float
    n_triples: int
    condition: float


def _lines(observations: Sequence[LineObservation], scales: Mapping[float, Scales]
           ) -> tuple[FloatArray, FloatArray]:
    """R_i (n, 3, 3) and l_i (n, 3) mm, one per distinct pose (first observation of each)."""
    groups = pose_groups(observations)
    R = np.stack([observations[g[0]].T_R_P[:3, :3] for g in groups])
    ell = np.stack([line_direction_mm(observations[g[0]].direction_px,
                                      scales[observations[g[0]].depth_mm]) for g in groups])
    return R, ell


def coplanarity_system(R: ArrayLike, ell: ArrayLike, X0: ArrayLike
                       ) -> tuple[FloatArray, FloatArray]:
    """The stacked eq. 9 ``G δ = -f``: rows ``g_ijkᵀ`` (T, 3) and ``f_ijk(X_0)`` (T,).

    R: (n, 3, 3) robot rotations R_i (of T_R_P); ell: (n, 3) unit line directions l_i in I;
    X0: (3, 3) current estimate of X.
    """
    Ra = np.asarray(R, dtype=np.float64)
    la = np.asarray(ell, dtype=np.float64)
    M = Ra @ np.asarray(X0, dtype=np.float64)           # M_i = R_i X_0
    L = np.einsum("nab,nb->na", M, la)                   # L_i (eq. 5)
    G = M @ skew(la)                                      # dL_i = -G_i δ
    idx = np.array(list(combinations(range(len(la)), 3)), dtype=np.intp)
    i, j, k = idx[:, 0], idx[:, 1], idx[:, 2]
    cjk, cki, cij = np.cross(L[j], L[k]), np.cross(L[k], L[i]), np.cross(L[i], L[j])
    f = np.einsum("ta,ta->t", L[i], cjk)                  # eq. 6
    g = -(np.einsum("ta,tab->tb", cjk, G[i]) + np.einsum("ta,tab->tb", cki, G[j])
          + np.einsum("ta,tab->tb", cij, G[k]))           # eq. 9, one row per triple
    return g, f


def solve_orientation(observations: Sequence[LineObservation], scales: Mapping[float, Scales],
                      X0: ArrayLike, *, tol_rad: float = 1e-10, max_iter: int = 50,
                      stall_rad: float = 1e-6,
                      min_relative_sv: float = DEFAULT_MIN_RELATIVE_SV) -> OrientationResult:
    """Iterate eq. 9 from the CAD guess ``X0`` (3x3) to convergence.

    observations: ≥ 3 distinct poses (one line per pose is used; a pose seen at several depth
    settings counts once); scales: per depth setting (mm key).
    Raises UnobservableError naming rot_*_I when the triples leave a rotation free, and
    ProbeCalibrationError if |δ| is still above tol_rad after max_iter iterations, unless it
    has stalled below ``stall_rad``: eq. 9 with noisy (or inconsistent) lines is a non-zero
    residual problem, where the Gauss-Newton step e^δ̂ shrinks only linearly and can hover at
    1e-8 rad; 1e-6 rad (6e-5°) is far below any orientation precision the data can give, and
    the result is judged by its residuals (and the quality gates) after the refinement.
    """
    obs = check_observations(observations, 3, "orientation (eq. 6-9)")
    sc = check_scales(dict(scales), obs)
    X = check_X(X0, "X0")
    R, ell = _lines(obs, sc)
    step = float("inf")
    cond = float("nan")
    for it in range(1, max_iter + 1):
        g, f = coplanarity_system(R, ell, X)
        if it == 1:
            ob = require_observable(
                analyse_jacobian(g, ROTATION_NAMES, min_relative_sv,
                                 column_scales=np.full(3, TRIPLE_BOUND * np.sqrt(len(g)))),
                "the line triples do not fix this rotation of X (eq. 9 is rank deficient): "
                "the poses differ only by rotations about the plane normal, or not in "
                "rotation at all (translations only)")
            cond = ob.condition
        delta, *_ = np.linalg.lstsq(g, -f, rcond=None)
        X = X @ so3_exp(delta)                               # X_0 ← X_0 e^δ̂ (eq. 7)
        step = float(np.linalg.norm(delta))
        if step < tol_rad:
            _, f = coplanarity_system(R, ell, X)
            return OrientationResult(X, it, step, float(np.sqrt(np.mean(f * f))), f.size, cond)
    if step < stall_rad:
        _, f = coplanarity_system(R, ell, X)
        return OrientationResult(X, max_iter, step, float(np.sqrt(np.mean(f * f))), f.size, cond)
    raise ProbeCalibrationError(
        f"orientation (eq. 9) did not converge: |δ| = {step:.3g} rad after {max_iter} "
        f"iterations (tol {tol_rad:g}); is X0 within a few degrees of the truth?")
