"""Geometric model of a robot-held instrument seen by a fixed 2-D probe (Vitrani & Morel, II-B/C).

Assumptions (the paper's simplification, II-B): the probe images a plane Π (no beam thickness);
the centre of gravity G of the instrument's blob is the point M where the instrument's axis D
meets Π; the robot's geometric model (``T_0_6``) is exact; the probe is fixed w.r.t. the base.

Frames (all mm):

* ``F_0``: robot base; ``F_6``: end effector, ``T_0_6`` from the arm's FK;
* the instrument line D passes through ``I`` with direction ``k_I``, both fixed in ``F_6``;
  the paper's assembly has ``I = O_6`` and ``k_I = k_6`` (the defaults ``point_6 = 0``,
  ``axis_6 = (0, 0, 1)``);
* ``F_P``: the image plane's frame, ``k_P`` normal to Π, ``i_P`` along the pixel column index u
  (right) and ``j_P`` along the row index v (down).  Eq. 3 maps ``ᴾd_PM`` to pixels with no
  offset, so in trusbot ``P`` is the point of Π imaged at pixel (0, 0) (the centre of the
  top-left pixel); the paper's "origin of the ultrasound beam" is the special case of an image
  whose pixel origin sits there.

Unknowns, eq. 4: ``p = [ᴾx_O0, ᴾy_O0, ᴾz_O0, r_x, r_y, r_z, k_x, k_y]`` — the base origin in
``F_P`` (mm), XYZ Euler angles of the base in ``F_P`` (rad, ``R_P→0 = Rx(r_x)·Ry(r_y)·Rz(r_z)``,
i.e. ``T_P_0 = [R_P→0, ᴾd_PO0; 0 1]``), and the scales ``k_x, k_y`` (px/mm).

Model, eq. 1-3 (all vectors in ``F_P``; ``k_P = (0, 0, 1)``)::

    d_PO6 = d_PO0 + R_P→0 · ⁰d_O0O6                     (O6 generalised to the line's point I)
    k_6   = R_P→0 · R_0→6 · ⁶k_6
    l     = -k_Pᵀ d_PO6 / (k_Pᵀ k_6)                     (eq. 2, needs k_Pᵀ k_6 ≠ 0)
    d_PM  = d_PO6 + l · k_6                              (eq. 2)
    s     = [k_x 0 0; 0 k_y 0] · d_PM = (u, v) px        (eq. 3)

Jacobian, eq. 9-14, with the corrections noted below.  With ``Π_k = I₃ - k_6 k_Pᵀ / (k_Pᵀ k_6)``
(the oblique projection onto Π along D) and ``d_O0M = d_PM - d_PO0``::

    ∂d_PM/∂d_PO0 = Π_k                                   (eq. 14, first block)
    ∂d_PM/∂Ω     = -Π_k [d_O0M]×                         (eq. 14, second block)
    ∂s/∂(k_x, k_y) = diag(ᴾx_M, ᴾy_M)                    (eq. 12)
    J_pi = K [Π_k | -Π_k [d_O0M]× · E(r) | 0] + J_k      (eq. 10-11)

where Ω is the rotation rate of ``F_0`` in ``F_P`` and ``E(r) = [i, Rx(r_x) j, Rx(r_x) Ry(r_y) k]``
maps XYZ Euler-angle rates to Ω.  Notes on the printed equations: (a) the paper writes
``Ω = [ṙ_x ṙ_y ṙ_z]ᵀ``, true only near ``r = 0`` (its own estimate has ``r_z ≈ 175°``); the
``E(r)`` factor makes the Jacobian that of the Euler angles of eq. 4; (b) eq. 13's second term
should contain ``[k_6]×`` where it prints ``[d_O0O6]×``, and eq. 14's factor
``(1 - k_Pᵀd_PO6 / k_Pᵀk_6)`` is dimensionally inconsistent; expanding eq. 13 correctly gives
``-[d_O0O6]× - l[k_6]× + k_6 k_Pᵀ([d_O0O6]× + l[k_6]×)/(k_Pᵀk_6) = -Π_k [d_O0M]×`` used here.
The test suite checks this against central finite differences.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from calib.handeye.errors import HandEyeError, ParallelLineError
from calib.transforms import check_pose, rot_x, rot_y, rot_z

__all__ = [
    "PARALLEL_TOL",
    "PARAM_NAMES",
    "PARAM_UNITS",
    "HandEyeParams",
    "Intersection",
    "check_poses",
    "euler_rate_matrix",
    "euler_xyz",
    "intersect",
    "jacobian",
    "predict",
]

FloatArray = NDArray[np.float64]

PARAM_NAMES: tuple[str, ...] = ("x_O0", "y_O0", "z_O0", "rx", "ry", "rz", "kx", "ky")
"""Names of the 8 parameters of eq. 4, in the order of :meth:`HandEyeParams.vector`."""
PARAM_UNITS: tuple[str, ...] = ("mm", "mm", "mm", "rad", "rad", "rad", "px/mm", "px/mm")

PARALLEL_TOL = 1e-3
"""Default least ``|k_Pᵀ k_6|`` (sine of the line-to-plane angle, here 0.057°) for eq. 2."""

_K_P = np.array([0.0, 0.0, 1.0])


def euler_xyz(R: ArrayLike) -> tuple[float, float, float]:
    """XYZ Euler angles (rad) of ``R = Rx(rx)·Ry(ry)·Rz(rz)``, ``ry`` in [-π/2, π/2]."""
    Ra = np.asarray(R, dtype=np.float64)
    ry = math.asin(max(-1.0, min(1.0, float(Ra[0, 2]))))
    rx = math.atan2(-float(Ra[1, 2]), float(Ra[2, 2]))
    rz = math.atan2(-float(Ra[0, 1]), float(Ra[0, 0]))
    return rx, ry, rz


def euler_rate_matrix(rx: float, ry: float) -> FloatArray:
    """``E(r)`` (3x3): ``Ω = E(r) · ṙ`` for ``R = Rx(rx)·Ry(ry)·Rz(rz)``, Ω in the fixed frame.

    Columns: the x axis, ``Rx(rx)`` y axis, ``Rx(rx)·Ry(ry)`` z axis; singular at ``ry = ±π/2``.
    """
    Rx = rot_x(rx)
    RxRy = Rx @ rot_y(ry)
    return np.column_stack([np.array([1.0, 0.0, 0.0]), Rx[:, 1], RxRy[:, 2]])


@dataclass(frozen=True)
class HandEyeParams:
    """The 8 parameters ``p`` of eq. 4.

    d_PO0_mm: ``ᴾd_PO0`` (3,), base origin in ``F_P``, mm; r_xyz_rad: ``(r_x, r_y, r_z)`` XYZ Euler
    angles of ``R_P→0 = Rx·Ry·Rz``, rad; kx_px_per_mm / ky_px_per_mm: ``k_x``, ``k_y`` of eq. 3.
    """

    d_PO0_mm: tuple[float, float, float]
    r_xyz_rad: tuple[float, float, float]
    kx_px_per_mm: float
    ky_px_per_mm: float

    def __post_init__(self) -> None:
        v = np.array([*self.d_PO0_mm, *self.r_xyz_rad, self.kx_px_per_mm, self.ky_px_per_mm],
                     dtype=np.float64)
        if v.shape != (8,) or not np.all(np.isfinite(v)):
            raise HandEyeError(f"HandEyeParams: need 3 + 3 + 1 + 1 finite numbers, got "
                               f"{self.d_PO0_mm!r}, {self.r_xyz_rad!r}, {self.kx_px_per_mm!r}, "
                               f"{self.ky_px_per_mm!r}")
        if v[6] <= 0.0 or v[7] <= 0.0:
            raise HandEyeError(f"HandEyeParams: scales must be positive, got kx = {v[6]!r}, "
                               f"ky = {v[7]!r} px/mm")
        object.__setattr__(self, "d_PO0_mm", (float(v[0]), float(v[1]), float(v[2])))
        object.__setattr__(self, "r_xyz_rad", (float(v[3]), float(v[4]), float(v[5])))
        object.__setattr__(self, "kx_px_per_mm", float(v[6]))
        object.__setattr__(self, "ky_px_per_mm", float(v[7]))

    @classmethod
    def from_vector(cls, p: ArrayLike) -> HandEyeParams:
        """From ``p`` (8,) ordered as eq. 4 (mm, rad, px/mm)."""
        a = np.asarray(p, dtype=np.float64).reshape(-1)
        if a.shape != (8,):
            raise HandEyeError(f"parameter vector must have 8 entries (eq. 4), got {a.shape}")
        return cls((a[0], a[1], a[2]), (a[3], a[4], a[5]), a[6], a[7])

    @classmethod
    def from_pose(cls, T_P_0: ArrayLike, kx_px_per_mm: float, ky_px_per_mm: float
                  ) -> HandEyeParams:
        """From the base pose in the image-plane frame ``T_P_0`` (4x4, mm) and the scales."""
        T = check_pose(T_P_0, "T_P_0")
        t = T[:3, 3]
        return cls((t[0], t[1], t[2]), euler_xyz(T[:3, :3]), kx_px_per_mm, ky_px_per_mm)

    def vector(self) -> FloatArray:
        """``p`` (8,) as eq. 4."""
        return np.array([*self.d_PO0_mm, *self.r_xyz_rad, self.kx_px_per_mm, self.ky_px_per_mm])

    @property
    def R_P_0(self) -> FloatArray:
        """``R_P→0 = Rx(r_x)·Ry(r_y)·Rz(r_z)`` (3x3): base axes in ``F_P``."""
        rx, ry, rz = self.r_xyz_rad
        return rot_x(rx) @ rot_y(ry) @ rot_z(rz)

    @property
    def T_P_0(self) -> FloatArray:
        """``T_P_0`` (4x4, mm): maps base-frame coordinates into ``F_P``."""
        T = np.eye(4)
        T[:3, :3] = self.R_P_0
        T[:3, 3] = self.d_PO0_mm
        return T

    @property
    def K(self) -> FloatArray:
        """``K = [k_x 0 0; 0 k_y 0]`` (2x3) of eq. 3/10, px/mm."""
        return np.array([[self.kx_px_per_mm, 0.0, 0.0], [0.0, self.ky_px_per_mm, 0.0]])

    def px_to_plane_mm(self, s_px: ArrayLike) -> FloatArray:
        """Inverse of eq. 3 on Π: pixels (..., 2) → ``ᴾd_PM`` (..., 3) mm (z = 0)."""
        s = np.asarray(s_px, dtype=np.float64)
        out = np.zeros((*s.shape[:-1], 3))
        out[..., 0] = s[..., 0] / self.kx_px_per_mm
        out[..., 1] = s[..., 1] / self.ky_px_per_mm
        return out


def check_poses(T_0_6: ArrayLike, name: str = "T_0_6") -> FloatArray:
    """Return end-effector poses as a float64 (n, 4, 4) array (a single 4x4 becomes n = 1),
    each checked rigid; :class:`HandEyeError` quoting the index otherwise."""
    try:
        T = np.array(T_0_6, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise HandEyeError(f"{name}: not a numeric array of 4x4 poses") from exc
    if T.shape == (4, 4):
        T = T[None]
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise HandEyeError(f"{name}: expected shape (n, 4, 4), got {T.shape}")
    for i in range(T.shape[0]):
        try:
            check_pose(T[i], f"{name}[{i}]")
        except ValueError as exc:
            raise HandEyeError(str(exc)) from exc
    return T


def _line_in_base(T: FloatArray, point_6: FloatArray, axis_6: FloatArray
                  ) -> tuple[FloatArray, FloatArray]:
    """Instrument point I and direction k_I in F_0 for poses T (n, 4, 4)."""
    o = np.einsum("nij,j->ni", T[:, :3, :3], point_6) + T[:, :3, 3]
    k = np.einsum("nij,j->ni", T[:, :3, :3], axis_6)
    return o, k


def _axis(axis_6: ArrayLike, point_6: ArrayLike) -> tuple[FloatArray, FloatArray]:
    a = np.asarray(axis_6, dtype=np.float64).reshape(-1)
    p = np.asarray(point_6, dtype=np.float64).reshape(-1)
    n = float(np.linalg.norm(a))
    if a.shape != (3,) or p.shape != (3,) or not np.isfinite(n) or n == 0.0 \
            or not np.all(np.isfinite(p)):
        raise HandEyeError(f"instrument axis/point in F_6 must be finite 3-vectors with a "
                           f"non-zero axis, got axis {axis_6!r}, point {point_6!r}")
    return a / n, p


@dataclass(frozen=True)
class Intersection:
    """Eq. 2 for n poses: ``d_PM`` (n, 3) mm; ``l_mm`` (n,), the paper's l, mm along ``k_6``
    from I to M;
    ``k_6`` (n, 3) and ``d_PO6`` (n, 3) mm, all in ``F_P``."""

    d_PM: FloatArray
    l_mm: FloatArray
    k_6: FloatArray
    d_PO6: FloatArray


def _intersect(p: FloatArray, T: FloatArray, point_6: FloatArray, axis_6: FloatArray,
               parallel_tol: float) -> Intersection:
    R = rot_x(p[3]) @ rot_y(p[4]) @ rot_z(p[5])
    o0, k0 = _line_in_base(T, point_6, axis_6)
    d_PO6 = p[:3] + o0 @ R.T
    k6 = k0 @ R.T
    c = k6[:, 2]
    bad = np.flatnonzero(~(np.abs(c) >= parallel_tol))
    if bad.size:
        i = int(bad[0])
        raise ParallelLineError(i, float(abs(c[i])), parallel_tol)
    lam = -d_PO6[:, 2] / c
    d_PM = d_PO6 + lam[:, None] * k6
    d_PM[:, 2] = 0.0  # exactly on Π
    return Intersection(d_PM, lam, k6, d_PO6)


def intersect(params: HandEyeParams, T_0_6: ArrayLike, *, axis_6: ArrayLike = (0.0, 0.0, 1.0),
              point_6: ArrayLike = (0.0, 0.0, 0.0), parallel_tol: float = PARALLEL_TOL
              ) -> Intersection:
    """Point M where the instrument line meets Π (eq. 1-2) for poses ``T_0_6`` ((n,)4x4, mm).

    Raises :class:`ParallelLineError` (naming the pose) if ``|k_Pᵀ k_6| < parallel_tol``.
    """
    a, pt = _axis(axis_6, point_6)
    return _intersect(params.vector(), check_poses(T_0_6), pt, a, parallel_tol)


def _predict(p: FloatArray, T: FloatArray, point_6: FloatArray, axis_6: FloatArray,
             parallel_tol: float) -> FloatArray:
    x = _intersect(p, T, point_6, axis_6, parallel_tol)
    return x.d_PM[:, :2] * p[6:8]


def predict(params: HandEyeParams, T_0_6: ArrayLike, *, axis_6: ArrayLike = (0.0, 0.0, 1.0),
            point_6: ArrayLike = (0.0, 0.0, 0.0), parallel_tol: float = PARALLEL_TOL
            ) -> FloatArray:
    """Predicted blob centre ``s = (u, v)`` px (eq. 1-3): shape (2,) for one 4x4 pose, (n, 2)
    for (n, 4, 4).  Raises :class:`ParallelLineError` for a line parallel to Π."""
    single = np.asarray(T_0_6).shape == (4, 4)
    a, pt = _axis(axis_6, point_6)
    s = _predict(params.vector(), check_poses(T_0_6), pt, a, parallel_tol)
    return s[0] if single else s


def _skew_batch(v: FloatArray) -> FloatArray:
    n = v.shape[0]
    S = np.zeros((n, 3, 3))
    S[:, 0, 1], S[:, 0, 2] = -v[:, 2], v[:, 1]
    S[:, 1, 0], S[:, 1, 2] = v[:, 2], -v[:, 0]
    S[:, 2, 0], S[:, 2, 1] = -v[:, 1], v[:, 0]
    return S


def _jacobian(p: FloatArray, T: FloatArray, point_6: FloatArray, axis_6: FloatArray,
              parallel_tol: float) -> tuple[FloatArray, FloatArray]:
    """(J_p (2n, 8), s (n, 2)) at p — eq. 9-14 stacked as eq. 7."""
    x = _intersect(p, T, point_6, axis_6, parallel_tol)
    n = T.shape[0]
    k6 = x.k_6
    c = k6[:, 2]
    # Π_k = I - k6 kPᵀ / c  (n, 3, 3)
    Pk = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    Pk[:, :, 2] -= k6 / c[:, None]
    d_O0M = x.d_PM - p[:3]
    dM_dOmega = -np.einsum("nij,njk->nik", Pk, _skew_batch(d_O0M))
    E = euler_rate_matrix(float(p[3]), float(p[4]))
    dM_dr = dM_dOmega @ E
    kxy = p[6:8]
    J = np.zeros((n, 2, 8))
    J[:, :, 0:3] = kxy[None, :, None] * Pk[:, :2, :]
    J[:, :, 3:6] = kxy[None, :, None] * dM_dr[:, :2, :]
    J[:, 0, 6] = x.d_PM[:, 0]  # eq. 12
    J[:, 1, 7] = x.d_PM[:, 1]
    return J.reshape(2 * n, 8), x.d_PM[:, :2] * kxy


def jacobian(params: HandEyeParams, T_0_6: ArrayLike, *, axis_6: ArrayLike = (0.0, 0.0, 1.0),
             point_6: ArrayLike = (0.0, 0.0, 0.0), parallel_tol: float = PARALLEL_TOL
             ) -> FloatArray:
    """Analytic parameter Jacobian ``J_p`` (2n, 8) of eq. 7 (rows u_1, v_1, u_2, …; columns
    eq. 4, units px/mm, px/rad, mm) built from eq. 9-14 as described in the module docstring."""
    a, pt = _axis(axis_6, point_6)
    return _jacobian(params.vector(), check_poses(T_0_6), pt, a, parallel_tol)[0]
