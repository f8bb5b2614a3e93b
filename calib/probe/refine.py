"""Joint nonlinear refinement of all probe-calibration parameters (beyond the paper's II-C..E).

Assumptions: a seed within a few degrees / millimetres (the sequential result of II-C..E);
detection errors independent between frames; a few frames may show a wrong line (outliers).

Model (eq. 2 and 10 with the rig plane ``{p : nᵀp = d}`` in R): for a point ``(u, v)`` px on
the line of observation i, taken at depth setting k,

    ``I_p = ((u - O_u) s_xk, (v - O_v) s_yk, 0)``                                    (eq. 2)
    ``r = nᵀ (R_i (X I_p + x) + t_i) - d``          point-to-plane distance, mm      (eq. 10-11)

Each observation contributes its two points ``p_i ± h l_i``. The parameters θ are

* ``rot_x_I, rot_y_I, rot_z_I`` — δ with ``X = X̂ e^δ̂`` (eq. 7; on SO(3), rad, in I),
* ``x_P_x, x_P_y, x_P_z`` — x mm (in P),
* ``plane_tilt_1, plane_tilt_2`` — ``n = (n̂ + a t_1 + b t_2)/|·|`` with t_1, t_2 ⟂ n̂ (rad),
* ``plane_d`` — d mm,
* ``O_u, O_v`` — O px (only with ≥ 2 depth settings, else O is fixed: it trades with x),
* ``sx@<D>mm, sy@<D>mm`` — scales per depth setting, mm/px (optional).

``θ`` minimises ``Σ ρ(r²)`` (scipy ``least_squares``, Trust Region Reflective, analytic Jacobian,
robust ``soft_l1`` loss with scale ``f_scale = 3 σ_MAD`` of the current residuals, re-solved
with the new scale until it settles within 5 %, at most ``max_stages`` times: a seed pulled
off by outliers starts with a wide loss that narrows as the inliers fit), then the observations
with a residual beyond ``3.5 σ_MAD`` are dropped and the rest re-solved in plain least squares.
Uncertainty: ``Cov(θ) = σ² (J_inᵀ J_in)⁻¹`` with ``J_in`` the
Jacobian rows of inliers (``|r| ≤ 3.5 σ_MAD``) and ``σ² = Σ r_in² / (m_in - p)``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares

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
    line_points_px,
    pose_groups,
    skew,
    so3_exp,
)
from calib.probe.observability import (
    DEFAULT_MIN_RELATIVE_SV,
    Observability,
    analyse_jacobian,
    require_observable,
)
from calib.probe.offset import OFFSET_NAMES
from calib.probe.orientation import ROTATION_NAMES

NDArrayInt = NDArray[np.intp]

__all__ = ["PlaneModel", "RefinementResult", "refine_jointly", "tangent_basis"]


def tangent_basis(n: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Two unit vectors t_1, t_2 with (t_1, t_2, n) right-handed orthonormal."""
    na = np.asarray(n, dtype=np.float64)
    ref = np.array([1.0, 0.0, 0.0]) if abs(na[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    t1 = np.cross(ref, na)
    t1 /= np.linalg.norm(t1)
    return t1, np.cross(na, t1)


def _right_jacobian(delta: FloatArray) -> FloatArray:
    """SO(3) right Jacobian J_r(δ): ``e^(δ+ε)̂ ≈ e^δ̂ e^(J_r ε)̂``."""
    th = float(np.linalg.norm(delta))
    K = skew(delta)
    if th < 1e-8:
        return np.eye(3) - 0.5 * K
    return (np.eye(3) - (1.0 - np.cos(th)) / th**2 * K
            + (th - np.sin(th)) / th**3 * (K @ K))


@dataclass(frozen=True)
class PlaneModel:
    """Fixed data and parameter layout of the point-to-plane model (see module docstring).

    R, t: (m, 3, 3), (m, 3) pose of each residual's frame; uv: (m, 2) px; depth_idx: (m,) index
    into ``depths``; owner: (m,) observation index; X_hat, n_hat: linearisation point;
    O_fixed, scales_fixed: used when not refined; names: parameter names (p,).
    """

    R: FloatArray
    t: FloatArray
    uv: FloatArray
    depth_idx: NDArrayInt
    owner: NDArrayInt
    depths: tuple[float, ...]
    X_hat: FloatArray
    n_hat: FloatArray
    O_fixed: FloatArray
    scales_fixed: FloatArray
    refine_isocenter: bool
    refine_scales: bool
    names: tuple[str, ...]

    @classmethod
    def build(cls, observations: Sequence[LineObservation], X_hat: FloatArray,
              n_hat: FloatArray, O_px: FloatArray, scales: Mapping[float, Scales],
              refine_isocenter: bool, refine_scales: bool, half_length_px: float,
              depths: Sequence[float] | None = None) -> PlaneModel:
        """depths: the depth settings whose scales are parameters (default: those observed)."""
        depths = tuple(sorted({o.depth_mm for o in observations} if depths is None
                              else {float(D) for D in depths}))
        pts = np.concatenate([line_points_px(o, half_length_px) for o in observations])
        owner = np.repeat(np.arange(len(observations)), 2)
        ks = [int(k) for k in owner]
        R = np.stack([observations[k].T_R_P[:3, :3] for k in ks])
        t = np.stack([observations[k].T_R_P[:3, 3] for k in ks])
        didx = np.array([depths.index(observations[k].depth_mm) for k in ks], dtype=np.intp)
        sfix = np.array([[scales[D].sx_mm_per_px, scales[D].sy_mm_per_px] for D in depths])
        names = [*ROTATION_NAMES, *OFFSET_NAMES, "plane_tilt_1", "plane_tilt_2", "plane_d"]
        if refine_isocenter:
            names += ["O_u", "O_v"]
        if refine_scales:
            for D in depths:
                names += [f"sx@{D:g}mm", f"sy@{D:g}mm"]
        return cls(R, t, pts, didx, owner, depths, X_hat, n_hat, O_px, sfix,
                   refine_isocenter, refine_scales, tuple(names))

    # -- parameter vector ↔ calibration --------------------------------------------------
    def seed(self, x_mm: FloatArray, d_mm: float) -> FloatArray:
        parts = [np.zeros(3), x_mm, np.zeros(2), [d_mm]]
        if self.refine_isocenter:
            parts.append(self.O_fixed)
        if self.refine_scales:
            parts.append(self.scales_fixed.ravel())
        return np.concatenate([np.asarray(p, dtype=np.float64) for p in parts])

    def unpack(self, th: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, float,
                                              FloatArray, FloatArray]:
        """θ → (X, x mm, n unit, d mm, O px, scales (n_depths, 2) mm/px)."""
        X = self.X_hat @ so3_exp(th[0:3])
        t1, t2 = tangent_basis(self.n_hat)
        m = self.n_hat + th[6] * t1 + th[7] * t2
        n = m / np.linalg.norm(m)
        k = 9
        O_uv = self.O_fixed
        if self.refine_isocenter:
            O_uv = th[k:k + 2]
            k += 2
        S = self.scales_fixed
        if self.refine_scales:
            S = th[k:k + 2 * len(self.depths)].reshape(-1, 2)
        return X, th[3:6], n, float(th[8]), O_uv, S

    def image_points(self, O_uv: FloatArray, S: FloatArray) -> FloatArray:
        """I_p (m, 3) mm of every residual's pixel (eq. 2)."""
        s = S[self.depth_idx]
        p = np.zeros((self.uv.shape[0], 3))
        p[:, :2] = (self.uv - O_uv) * s
        return p

    def residuals(self, th: FloatArray) -> FloatArray:
        """r (m,) mm: signed point-to-plane distances (eq. 10-11)."""
        X, x, n, d, O_uv, S = self.unpack(th)
        q = np.einsum("mab,mb->ma", self.R, self.image_points(O_uv, S) @ X.T + x) + self.t
        return np.asarray(q @ n - d)

    def jacobian(self, th: FloatArray) -> FloatArray:
        """∂r/∂θ (m, p), analytic."""
        X, x, n, _d, O_uv, S = self.unpack(th)
        pI = self.image_points(O_uv, S)
        q = np.einsum("mab,mb->ma", self.R, pI @ X.T + x) + self.t
        nR = np.einsum("a,mab->mb", n, self.R)                 # nᵀ R_i (m, 3)
        nRX = nR @ X                                            # nᵀ R_i X (m, 3)
        J = np.zeros((self.uv.shape[0], len(self.names)))
        # ∂(X̂ e^δ̂ p)/∂δ = -X p̂ J_r(δ)
        J[:, 0:3] = -np.einsum("ma,mab->mb", nRX, skew(pI)) @ _right_jacobian(th[0:3])
        J[:, 3:6] = nR
        t1, t2 = tangent_basis(self.n_hat)
        m = self.n_hat + th[6] * t1 + th[7] * t2
        P = (np.eye(3) - np.outer(n, n)) / np.linalg.norm(m)   # ∂n/∂m
        J[:, 6] = q @ (P @ t1)
        J[:, 7] = q @ (P @ t2)
        J[:, 8] = -1.0
        s = S[self.depth_idx]
        k = 9
        if self.refine_isocenter:
            J[:, k] = -nRX[:, 0] * s[:, 0]
            J[:, k + 1] = -nRX[:, 1] * s[:, 1]
            k += 2
        if self.refine_scales:
            du = self.uv - O_uv
            for c in range(len(self.depths)):
                sel = self.depth_idx == c
                J[sel, k + 2 * c] = nRX[sel, 0] * du[sel, 0]
                J[sel, k + 2 * c + 1] = nRX[sel, 1] * du[sel, 1]
        return J

    def column_scales(self, th: FloatArray) -> FloatArray:
        """``c`` (p,): the norm of each Jacobian column at full excitation (the physical scale
        of ``calib.probe.observability``), from the bound of every residual's derivative —
        ``|∂r/∂δ| ≤ |I_p|`` mm/rad, ``|∂r/∂x| ≤ 1``, ``|∂r/∂(a, b)| ≤ |q| / |m|`` mm/rad
        (q the point in R, m the unnormalised normal), ``|∂r/∂d| = 1``, ``|∂r/∂O| ≤ s``
        mm/px, ``|∂r/∂s| ≤ |u - O_u|``, ``|v - O_v|`` px; each bound is a direction cosine of 1
        in the formulas of :meth:`jacobian`."""
        X, x, _n, _d, O_uv, S = self.unpack(th)
        pI = self.image_points(O_uv, S)
        q = np.einsum("mab,mb->ma", self.R, pI @ X.T + x) + self.t
        t1, t2 = tangent_basis(self.n_hat)
        m_norm = float(np.linalg.norm(self.n_hat + th[6] * t1 + th[7] * t2))
        rows = float(np.sqrt(self.uv.shape[0]))
        c = np.empty(len(self.names))
        c[0:3] = np.linalg.norm(pI)
        c[3:6] = rows
        c[6:8] = np.linalg.norm(q) / m_norm
        c[8] = rows
        s = S[self.depth_idx]
        k = 9
        if self.refine_isocenter:
            c[k:k + 2] = np.linalg.norm(s, axis=0)
            k += 2
        if self.refine_scales:
            du = self.uv - O_uv
            for i in range(len(self.depths)):
                c[k + 2 * i:k + 2 * i + 2] = np.linalg.norm(du[self.depth_idx == i], axis=0)
        return c


@dataclass(frozen=True)
class RefinementResult:
    """Refined parameters and their uncertainty.

    X (3, 3), x_mm (3,), n_R (3,) unit, d_mm, O_px (2,), scales {depth mm: Scales};
    theta (p,) and names (p,): the final parameter vector (δ = 0 at X);
    residuals_mm (m,): point-to-plane distances, two per observation, observation order;
    inliers (m,) bool; sigma_mm: residual standard deviation of the inliers;
    covariance (p, p) in the units of ``names`` (rad, mm, px, mm/px);
    observability: the analysis at the solution; iterations: function evaluations (nfev)
    summed over the robust stages; f_scale_mm: the robust loss scale of the last solve.
    """

    X: FloatArray
    x_mm: FloatArray
    n_R: FloatArray
    d_mm: float
    O_px: FloatArray
    scales: dict[float, Scales]
    theta: FloatArray
    names: tuple[str, ...]
    residuals_mm: FloatArray
    inliers: NDArray[np.bool_]
    sigma_mm: float
    covariance: FloatArray
    observability: Observability
    iterations: int
    f_scale_mm: float


def _mad_sigma(r: FloatArray) -> float:
    return float(1.4826 * np.median(np.abs(r - np.median(r))))


def refine_jointly(observations: Sequence[LineObservation], X: ArrayLike, x_mm: ArrayLike,
                   n_R: ArrayLike, d_mm: float, O_px: ArrayLike,
                   scales: Mapping[float, Scales], *, refine_isocenter: bool | None = None,
                   refine_scales: bool = False, loss: str = "soft_l1",
                   half_length_px: float = DEFAULT_HALF_LENGTH_PX,
                   min_relative_sv: float = DEFAULT_MIN_RELATIVE_SV,
                   max_nfev: int = 200, max_stages: int = 8,
                   trim_outliers: bool = True) -> RefinementResult:
    """Refine (X, x, n, d, O, s) jointly from the seed given (the sequential result).

    X: (3, 3) seed rotation of T_P_I; x_mm (3,) seed offset; n_R (3,), d_mm: seed plane in R;
    O_px (2,); scales per depth setting. refine_scales: also refine s_x, s_y of every depth
    setting (default False: scale bars read them to ~1e-4 or better, while the plane data
    alone determine them to ~0.1 %, so freeing them costs accuracy). refine_isocenter:
    default True iff ≥ 2 depth settings are present (with one, O is fixed: it is
    indistinguishable from x). loss: a scipy least_squares loss ("linear", "soft_l1",
    "huber", "cauchy").
    trim_outliers: after the robust stages, drop the observations with a residual beyond
    3.5 σ_MAD and re-solve the rest in plain least squares (default True).
    Raises UnobservableError naming the parameters of the null-space direction when the
    Jacobian at the seed is (nearly) rank deficient; ProbeCalibrationError for bad inputs.
    """
    obs = check_observations(observations, 3, "joint refinement")
    sc = check_scales(dict(scales), obs)
    Xa = check_X(X, "X")
    x0 = np.asarray(x_mm, dtype=np.float64)
    n0 = np.asarray(n_R, dtype=np.float64)
    if x0.shape != (3,) or not np.all(np.isfinite(x0)):
        raise ProbeCalibrationError(f"x_mm must be 3 finite numbers, got {x_mm!r}")
    if n0.shape != (3,) or not np.all(np.isfinite(n0)) or abs(np.linalg.norm(n0) - 1) > 1e-6:
        raise ProbeCalibrationError(f"n_R must be a unit 3-vector, got {n_R!r}")
    if not np.isfinite(d_mm):
        raise ProbeCalibrationError(f"d_mm must be finite, got {d_mm!r}")
    O_uv = check_isocenter(O_px)
    n_depths = len({o.depth_mm for o in obs})
    if refine_isocenter is None:
        refine_isocenter = n_depths >= 2
    model = PlaneModel.build(obs, Xa, n0, O_uv, sc, refine_isocenter, refine_scales,
                             half_length_px)
    th = model.seed(x0, float(d_mm))
    note = ("translations parallel to the plane and rotations about its normal add nothing; "
            "with one depth setting O trades with x")
    require_observable(analyse_jacobian(model.jacobian(th), model.names, min_relative_sv,
                                        column_scales=model.column_scales(th)), note)
    r0 = model.residuals(th)
    f_scale = max(3.0 * _mad_sigma(r0), 1e-3)
    nfev = 0
    for _ in range(max_stages):
        sol = least_squares(model.residuals, th, jac=model.jacobian, loss=loss,
                            f_scale=f_scale, x_scale="jac", method="trf", xtol=1e-12,
                            ftol=1e-12, gtol=1e-12, max_nfev=max_nfev)
        nfev += int(sol.nfev)
        th = np.asarray(sol.x)
        new_scale = max(3.0 * _mad_sigma(model.residuals(th)), 1e-6)
        settled = abs(new_scale - f_scale) <= 0.05 * f_scale
        f_scale = new_scale
        if settled or loss == "linear":
            break
    if trim_outliers and loss != "linear":
        # Drop the observations with a residual beyond 3.5 σ and re-solve them in plain least
        # squares: the robust loss bounds an outlier's pull, this removes it.
        r = model.residuals(th)
        ok = np.abs(r - np.median(r)) <= 3.5 * _mad_sigma(r)
        bad_obs = np.logical_not(np.all(np.reshape(ok, (-1, 2)), axis=1))
        keep = [o for k, o in enumerate(obs) if not bool(bad_obs[k])]
        if np.any(bad_obs) and len(pose_groups(keep)) >= 3:
            trimmed = PlaneModel.build(keep, Xa, n0, O_uv, sc, refine_isocenter, refine_scales,
                                       half_length_px, model.depths)
            sol = least_squares(trimmed.residuals, th, jac=trimmed.jacobian, x_scale="jac",
                                method="trf", xtol=1e-12, ftol=1e-12, gtol=1e-12,
                                max_nfev=max_nfev)
            nfev += int(sol.nfev)
            th = np.asarray(sol.x)
    Xs, xs, ns, ds, Os, Ss = model.unpack(th)
    # Re-linearise at the solution so δ = 0 and the tilts are 0 (covariance in the tangent).
    final = PlaneModel.build(obs, Xs, ns, Os, {D: Scales(*Ss[c]) for c, D in
                                               enumerate(model.depths)},
                             refine_isocenter, refine_scales, half_length_px)
    th_f = final.seed(xs, ds)
    r = final.residuals(th_f)
    J = final.jacobian(th_f)
    sig = _mad_sigma(r)
    inl = np.abs(r - np.median(r)) <= max(3.5 * sig, 1e-9)
    inl = np.repeat(inl.reshape(-1, 2).all(axis=1), 2)  # an observation is in or out whole
    m_in, p = int(inl.sum()), J.shape[1]
    if m_in <= p:
        raise ProbeCalibrationError(
            f"joint refinement: {m_in} inlier residuals cannot determine {p} parameters")
    sigma2 = float(np.sum(r[inl] ** 2) / (m_in - p))
    Jin = J[inl]
    cov = np.asarray(sigma2 * np.linalg.pinv(Jin.T @ Jin), dtype=np.float64)
    ob = analyse_jacobian(J, final.names, min_relative_sv,
                          column_scales=final.column_scales(th_f))
    scales_out = {D: Scales(float(Ss[c, 0]), float(Ss[c, 1])) for c, D in
                  enumerate(model.depths)}
    for D, s in sc.items():
        scales_out.setdefault(D, s)
    return RefinementResult(Xs, np.asarray(xs, dtype=np.float64), ns, ds,
                            np.asarray(Os, dtype=np.float64), scales_out, th_f, final.names,
                            r, inl, float(np.sqrt(sigma2)), cov, ob, nfev, f_scale)
