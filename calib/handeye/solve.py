"""Identification of the 8 hand-eye parameters by Gauss-Newton (Vitrani & Morel, section III).

Data: n instrument poses ``T_0_6`` (n, 4, 4) mm from the robot's FK and the measured blob
centres ``s_mes`` (n, 2) px (u right, v down, origin at the top-left pixel centre).
Unknowns: ``p`` of eq. 4 (see :mod:`calib.handeye.model`).  Needs n ≥ 4 (2n ≥ 8 equations).

Algorithm (III-A, eq. 5-8): linearise ``δs = J_p δp`` (eq. 7) with the analytic ``J_p`` of
eq. 9-14, solve it in the least-squares sense ``δp = J_p⁺ (s_mes - s_rec)`` (eq. 8; the printed
pseudo-code has ``J_p⁺ ‖s_rec - s_mes‖``, a norm and a sign slip: a scalar cannot be mapped by
``J_p⁺`` and the sign would climb the error) and iterate::

    p = p_init
    do   s_rec = f(p);  δp = J_p⁺ (s_mes - s_rec);  p = p + δp
    while ‖s_rec - s_mes‖ > e_max  and  ‖δp‖ > δp_max

trusbot's stop rules are the paper's two, with ``e_max`` on the RMS residual in px (so it does
not depend on n) and ``δp_max`` on the Euclidean norm of the raw step (mixed units mm, rad,
px/mm, as printed), plus ``max_iter``.  Additions, each documented in the result:

* Levenberg-Marquardt damping: a step that does not reduce the squared error is rejected and
  retried with ``(J_pᵀJ_p + λ diag(J_pᵀJ_p)) δp = J_pᵀ(s_mes - s_rec)``, λ ×10 per rejection
  (from 1e-3), ÷3 per success (0 again below 1e-7, i.e. plain Gauss-Newton as in the paper);
* the linear solves use column-scaled ``J_p`` (``lstsq``), not ``(J_pᵀJ_p)⁻¹J_pᵀ`` literally;
* observability: before iterating and at the solution the column-scaled ``J_p`` must have full
  rank 8 (smallest/largest singular value ≥ ``observability_tol``), else
  :class:`UnobservableError` names the parameter (an all-zero column, else the largest
  component of the null-space direction);
* covariance ``Σ_p = σ² (J_pᵀJ_p)⁻¹`` at the solution, with σ the given pixel noise or the
  a-posteriori ``σ̂² = ‖s_mes - s_rec‖² / (2n - 8)``;
* validation on poses kept out of the fit (the paper's fig. 7), errors in px and in mm on Π
  (px / k), per axis like the paper (mean and max of |e_x|, |e_y|) and as vector norms.

Inverse (section V, conclusion): :func:`reach` returns joints that put the instrument tip at a
chosen image point with a chosen instrument direction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from calib.arm6 import Arm6
from calib.handeye.errors import HandEyeError, ParallelLineError, UnobservableError
from calib.handeye.model import (
    PARALLEL_TOL,
    PARAM_NAMES,
    HandEyeParams,
    _axis,
    _jacobian,
    _predict,
    check_poses,
    predict,
)
from calib.transforms import invert_pose

__all__ = [
    "OBSERVABILITY_TOL",
    "HandEyeResult",
    "ValidationErrors",
    "check_observability",
    "predict",
    "reach",
    "solve_handeye",
    "validate",
]

FloatArray = NDArray[np.float64]

OBSERVABILITY_TOL = 1e-7
"""Least smallest/largest singular value of the column-scaled ``J_p`` accepted as rank 8."""

_LAMBDA_MIN = 1e-7
_LAMBDA_START = 1e-3
_LAMBDA_UP = 10.0
_LAMBDA_DOWN = 3.0
_LAMBDA_MAX = 1e12


@dataclass(frozen=True)
class ValidationErrors:
    """Errors ``s_mes - s_rec`` of a calibration on a set of poses.

    residuals_px (n, 2) px; residuals_mm (n, 2) mm on Π (px / k); rms_px: RMS over the 2n
    components; mean_abs_px / max_abs_px / mean_abs_mm / max_abs_mm: per axis (x = u, y = v),
    as the paper reports them; mean_norm_mm / max_norm_mm / mean_norm_px / max_norm_px: of the
    2-D error vectors.
    """

    residuals_px: FloatArray
    residuals_mm: FloatArray
    rms_px: float
    mean_abs_px: tuple[float, float]
    max_abs_px: tuple[float, float]
    mean_abs_mm: tuple[float, float]
    max_abs_mm: tuple[float, float]
    mean_norm_px: float
    max_norm_px: float
    mean_norm_mm: float
    max_norm_mm: float


def _errors(params: HandEyeParams, r_px: FloatArray) -> ValidationErrors:
    r_mm = r_px / np.array([params.kx_px_per_mm, params.ky_px_per_mm])
    a_px, a_mm = np.abs(r_px), np.abs(r_mm)
    n_px, n_mm = np.linalg.norm(r_px, axis=1), np.linalg.norm(r_mm, axis=1)

    def pair(a: FloatArray) -> tuple[float, float]:
        return float(a[0]), float(a[1])

    r_px.setflags(write=False)
    r_mm.setflags(write=False)
    return ValidationErrors(r_px, r_mm, float(np.sqrt(np.mean(r_px**2))),
                            pair(a_px.mean(0)), pair(a_px.max(0)), pair(a_mm.mean(0)),
                            pair(a_mm.max(0)), float(n_px.mean()), float(n_px.max()),
                            float(n_mm.mean()), float(n_mm.max()))


def _check_meas(s: ArrayLike, n: int, name: str) -> FloatArray:
    a = np.array(s, dtype=np.float64)
    if a.shape != (n, 2):
        raise HandEyeError(f"{name}: expected shape ({n}, 2) px to match the poses, got "
                           f"{a.shape}")
    bad = np.flatnonzero(~np.all(np.isfinite(a), axis=1))
    if bad.size:
        raise HandEyeError(f"{name}[{int(bad[0])}] is not finite: {a[bad[0]].tolist()}")
    return a


def validate(params: HandEyeParams, T_0_6: ArrayLike, s_mes_px: ArrayLike, *,
             axis_6: ArrayLike = (0.0, 0.0, 1.0), point_6: ArrayLike = (0.0, 0.0, 0.0),
             parallel_tol: float = PARALLEL_TOL) -> ValidationErrors:
    """Errors of ``params`` on poses ``T_0_6`` (n, 4, 4) mm with measured centres (n, 2) px."""
    T = check_poses(T_0_6)
    s = _check_meas(s_mes_px, T.shape[0], "s_mes_px")
    a, pt = _axis(axis_6, point_6)
    return _errors(params, s - _predict(params.vector(), T, pt, a, parallel_tol))


def _scaled_svd(J: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    D = np.linalg.norm(J, axis=0)
    Ds = np.where(D > 0.0, D, 1.0)
    _, sv, Vt = np.linalg.svd(J / Ds, full_matrices=False)
    return D, sv, Vt


def check_observability(J_p: ArrayLike, tol: float = OBSERVABILITY_TOL, detail: str = ""
                        ) -> float:
    """Raise :class:`UnobservableError` naming a parameter if ``J_p`` (2n, 8) has rank < 8.

    Columns are scaled to unit norm first (units differ); a zero column names its parameter,
    otherwise the largest component of the right singular vector of the smallest singular
    value does.  Returns the scaled condition number (largest / smallest singular value).
    """
    J = np.asarray(J_p, dtype=np.float64)
    if J.ndim != 2 or J.shape[1] != 8:
        raise HandEyeError(f"J_p must have shape (2n, 8), got {J.shape}")
    D, sv, Vt = _scaled_svd(J)
    tiny = 1e-12 * max(float(D.max()), 1e-300)
    zero = np.flatnonzero(tiny >= D)
    if zero.size:
        i = int(zero[0])
        v = np.zeros(8)
        v[i] = 1.0
        raise UnobservableError(PARAM_NAMES[i], 0.0, tol, tuple(v.tolist()),
                                f"its column of J_p is zero{'; ' + detail if detail else ''}")
    if sv.size < 8:
        rel = 0.0
        v = Vt[-1]
    else:
        rel = float(sv[-1] / sv[0])
        v = Vt[-1]
    if rel < tol:
        i = int(np.argmax(np.abs(v)))
        raise UnobservableError(PARAM_NAMES[i], rel, tol, tuple(float(x) for x in v), detail)
    return float(sv[0] / sv[-1])


@dataclass(frozen=True)
class HandEyeResult:
    """Frozen result of :func:`solve_handeye`.

    params: the estimate ``p`` (eq. 4); residual_rms_px: RMS of ``s_mes - s_rec`` over the fit
    poses (px); fit: errors on the fit poses (the paper's fig. 6); validation: errors on the
    held-out poses (fig. 7), or None; covariance (8, 8) in eq. 4's units (mm, rad, px/mm) and
    std (8,) its square-rooted diagonal; sigma_px: the pixel noise σ used for it (given, or
    a-posteriori); condition_number: of the column-scaled ``J_p`` at the solution;
    iterations: Gauss-Newton steps accepted; rejected_steps: steps rejected (LM damping
    raised); final_lambda: the damping left; stop_reason: ``"e_max"``, ``"dp_max"``,
    ``"max_iter"`` or ``"stalled"`` (damping grew past 1e12); converged: stop_reason is one of
    the paper's two rules; history_rms_px: RMS before each accepted step and at the end.
    """

    params: HandEyeParams
    residual_rms_px: float
    fit: ValidationErrors
    validation: ValidationErrors | None
    covariance: FloatArray
    std: tuple[float, ...]
    sigma_px: float
    condition_number: float
    iterations: int
    rejected_steps: int
    final_lambda: float
    stop_reason: str
    converged: bool
    history_rms_px: tuple[float, ...]
    n_poses: int

    def std_by_name(self) -> dict[str, float]:
        """Standard deviations keyed by the names of eq. 4 (mm, rad, px/mm)."""
        return dict(zip(PARAM_NAMES, self.std, strict=True))


def solve_handeye(T_0_6: ArrayLike, s_mes_px: ArrayLike, p_init: HandEyeParams, *,
                  validation: tuple[ArrayLike, ArrayLike] | None = None,
                  axis_6: ArrayLike = (0.0, 0.0, 1.0), point_6: ArrayLike = (0.0, 0.0, 0.0),
                  e_max_px: float = 1e-10, dp_max: float = 1e-10, max_iter: int = 100,
                  damping: bool = True, sigma_px: float | None = None,
                  observability_tol: float = OBSERVABILITY_TOL,
                  parallel_tol: float = PARALLEL_TOL) -> HandEyeResult:
    """Identify ``p`` (eq. 4) from poses ``T_0_6`` (n, 4, 4) mm and centres ``s_mes_px`` (n, 2).

    p_init: the initial guess (the paper: "not too far from the real value"); validation:
    held-out ``(T_0_6, s_mes_px)``; axis_6 / point_6: the instrument line in ``F_6``
    (default ``k_6`` through ``O_6``); e_max_px: stop when the RMS residual ≤ this (px);
    dp_max: stop when ``‖δp‖`` ≤ this; damping: Levenberg-Marquardt on rejected steps (False:
    the paper's plain Gauss-Newton, every step accepted); sigma_px: known centroid noise for
    the covariance (default: a-posteriori); observability_tol: see :func:`check_observability`.

    Raises :class:`HandEyeError` for bad inputs or n < 4, :class:`UnobservableError` naming a
    parameter, :class:`ParallelLineError` if a pose's line is parallel to Π at ``p_init``.
    """
    T = check_poses(T_0_6)
    n = T.shape[0]
    s_mes = _check_meas(s_mes_px, n, "s_mes_px")
    if n < 4:
        raise HandEyeError(f"need at least 4 poses (2n >= 8 equations for the 8 parameters of "
                           f"eq. 4), got {n}")
    if max_iter < 1:
        raise HandEyeError(f"max_iter must be >= 1, got {max_iter}")
    if sigma_px is not None and not (math.isfinite(sigma_px) and sigma_px > 0):
        raise HandEyeError(f"sigma_px must be positive, got {sigma_px!r}")
    a, pt = _axis(axis_6, point_6)
    r_meas = s_mes.ravel()

    p = p_init.vector()
    J, s_rec = _jacobian(p, T, pt, a, parallel_tol)
    check_observability(J, observability_tol, "at the initial guess")
    r = r_meas - s_rec.ravel()
    cost = float(r @ r)
    lam = 0.0
    accepted = rejected = 0
    history = [math.sqrt(cost / r.size)]
    stop = "max_iter"
    while True:
        if math.sqrt(cost / r.size) <= e_max_px:
            stop = "e_max"
            break
        if accepted >= max_iter:
            break
        D = np.linalg.norm(J, axis=0)
        D = np.where(D > 0.0, D, 1.0)
        Js = J / D
        while True:
            if lam == 0.0:
                dps = np.linalg.lstsq(Js, r, rcond=None)[0]
            else:
                A = np.vstack([Js, math.sqrt(lam) * np.eye(8)])
                dps = np.linalg.lstsq(A, np.concatenate([r, np.zeros(8)]), rcond=None)[0]
            dp = dps / D
            p_new = p + dp
            step_ok = p_new[6] > 0.0 and p_new[7] > 0.0
            if step_ok:
                try:
                    r_new = r_meas - _predict(p_new, T, pt, a, parallel_tol).ravel()
                    cost_new = float(r_new @ r_new)
                except ParallelLineError:
                    step_ok = False
            if not damping:
                if not step_ok:
                    raise HandEyeError("Gauss-Newton step made a line parallel to the plane or "
                                       "a scale non-positive (undamped); enable damping")
                break
            if step_ok and cost_new < cost:
                break
            rejected += 1
            if float(np.linalg.norm(dp)) <= dp_max:
                break  # even the (damped) step is below δp_max: a minimum
            lam = max(_LAMBDA_UP * lam, _LAMBDA_START)
            if lam > _LAMBDA_MAX:
                break
        if lam > _LAMBDA_MAX:
            stop = "stalled"
            break
        accept = (not damping) or (step_ok and cost_new < cost)
        if accept:
            p = p_new
            accepted += 1
            if damping:
                lam = lam / _LAMBDA_DOWN if lam >= _LAMBDA_MIN * _LAMBDA_DOWN else 0.0
            J, s_rec = _jacobian(p, T, pt, a, parallel_tol)
            r = r_meas - s_rec.ravel()
            cost = float(r @ r)
            history.append(math.sqrt(cost / r.size))
        if float(np.linalg.norm(dp)) <= dp_max:
            stop = "dp_max"
            break

    params = HandEyeParams.from_vector(p)
    cond = check_observability(J, observability_tol, "at the solution")
    dof = r.size - 8
    if sigma_px is not None:
        sigma = float(sigma_px)
    else:
        sigma = math.sqrt(cost / dof) if dof > 0 else math.nan
    cov = sigma**2 * np.linalg.inv(J.T @ J)
    cov = 0.5 * (cov + cov.T)
    cov.setflags(write=False)
    std = tuple(float(x) for x in np.sqrt(np.clip(np.diag(cov), 0.0, None)))
    fit = _errors(params, r.reshape(n, 2).copy())
    val = None
    if validation is not None:
        val = validate(params, validation[0], validation[1], axis_6=a, point_6=pt,
                       parallel_tol=parallel_tol)
    return HandEyeResult(params, fit.rms_px, fit, val, cov, std, sigma, cond, accepted,
                         rejected, lam, stop, stop in ("e_max", "dp_max"), tuple(history), n)


def reach(params: HandEyeParams, arm: Arm6, target_px: ArrayLike, axis_P: ArrayLike, *,
          tip_beyond_mm: float = 0.0, spin_rad: float = 0.0,
          q0: ArrayLike | None = None, parallel_tol: float = PARALLEL_TOL, seed: int = 0
          ) -> FloatArray:
    """Joints (6,) rad that put the instrument through image point ``target_px`` (u, v) px.

    The inverse model of section V: ``ᴾd_PM = (u / k_x, v / k_y, 0)`` (eq. 3 inverted), the
    instrument direction ``ᴾk_6 = axis_P`` (3,) in ``F_P`` (normalised; must cross Π), and the
    tip ``tip_beyond_mm`` along ``k_6`` past M (0: the tip is at M).  The instrument is the
    paper's (along ``k_6`` through ``O_6``, tip ``arm.tip_offset_mm`` from ``O_6``); the free
    rotation about it is fixed by ``spin_rad`` about ``k_6`` from the base-x-derived reference.
    Raises :class:`ParallelLineError` for an axis in Π and ``calib.arm6.UnreachableError``.
    """
    s = np.asarray(target_px, dtype=np.float64).reshape(-1)
    k = np.asarray(axis_P, dtype=np.float64).reshape(-1)
    if s.shape != (2,) or not np.all(np.isfinite(s)):
        raise HandEyeError(f"target_px must be 2 finite numbers (u, v), got {target_px!r}")
    nk = float(np.linalg.norm(k))
    if k.shape != (3,) or not math.isfinite(nk) or nk == 0.0:
        raise HandEyeError(f"axis_P must be a non-zero 3-vector, got {axis_P!r}")
    k = k / nk
    if abs(k[2]) < parallel_tol:
        raise ParallelLineError(0, abs(float(k[2])), parallel_tol)
    M_P = params.px_to_plane_mm(s)
    tip_P = M_P + tip_beyond_mm * k
    T_0_P = invert_pose(params.T_P_0)
    tip_0 = T_0_P[:3, :3] @ tip_P + T_0_P[:3, 3]
    z = T_0_P[:3, :3] @ k
    ref = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(ref, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, sn = math.cos(spin_rad), math.sin(spin_rad)
    x, y = c * x + sn * y, -sn * x + c * y
    T_target = np.eye(4)
    T_target[:3, :3] = np.column_stack([x, y, z])
    T_target[:3, 3] = tip_0 - arm.tip_offset_mm * z
    return arm.ik(T_target, q0, seed=seed)
