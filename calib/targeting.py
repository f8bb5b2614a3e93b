"""Needle targeting with the 4-DoF TRUS robot (Kim 2013 IV-B/C): joints that put the guide line
through a target in R, the insertion depth, and the needle-inserted interlock predicate.

Model
-----
With the guide calibration ``(P_g, P_q)`` (:mod:`calib.needle`) and the forward kinematics
``F(θ) = T_R_P(θ)`` (:class:`calib.kinematics.TrusKinematics`), the guide line in R is

    ``x(s; θ) = F(θ)·(P_q + s·P_g)``,  ``s`` mm along ``g`` from the calibration needle's point.

Two targeting modes:

* ``"line"``: the line passes through the target ``R_t`` (2 equations, 4 joints: a 2-parameter
  family of solutions); the needle is then inserted to the depth that puts its tip at ``R_t``.
* ``"tip"``: the fully inserted needle point ``q' = q + λ g`` (``λ = ℓ − ℓ_cal``) lands on
  ``R_t`` (3 equations: a 1-parameter family) — how the paper's direct targeting places the
  needle point by inverse kinematics.

Choice among the family (documented criterion): the solution nearest to the current joints
``θ_0`` in the weighted norm ``Σ_angles (ρ Δθ_i)² + Δd²`` with ``ρ = angle_weight_mm_per_rad``
(default 50 mm/rad, roughly the RCM-to-prostate distance, so that 1 rad weighs like 50 mm of
probe travel). It is found by sequential quadratic programming on the constraint ``c(θ) = 0``
(linearise, minimum-weighted-norm step toward θ_0, repeat), then polished by Newton steps to
``|c| < 1e-9`` mm. If the nearest solution violates a joint limit, the problem is re-solved with
the limits as bounds (SLSQP); if there is still none, :class:`calib.kinematics.JointLimitError`
names the joint of the unconstrained solution that is out of limits. If no joints put the line
through the target (the SQP does not converge to ``c = 0``), the smallest achievable distance
is found by bounded least squares and :class:`UnreachableTargetError` quotes it in mm.

Insertion depth (``"line"`` mode): with the target at ``s*`` along the line, a needle of length
``ℓ`` fully inserted reaches ``s = λ``; it must stop ``λ − s*`` mm short of full insertion, i.e.
its depth mark at the guide's hub stop reads ``insertion_depth_mm = ℓ − (λ − s*)``. A target
beyond the fully inserted point (``s* > λ``) is refused as out of the needle's reach.

Units: mm and radians; frames R and P.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares, minimize

from calib.kinematics import (
    JOINT_NAMES,
    JointLimitError,
    JointLimits,
    TrusKinematics,
    check_joints,
)
from calib.needle import NeedleGuideCalibration
from calib.transforms import pose_difference

__all__ = [
    "TargetingMode",
    "TargetingSolution",
    "UnreachableTargetError",
    "guide_line_R",
    "moves_guide",
    "solve_targeting",
]

FloatArray = NDArray[np.float64]
TargetingMode = Literal["line", "tip"]
_ANGULAR = np.array([True, True, True, False])


class UnreachableTargetError(ValueError):
    """No joints put the guide line (or needle point) through the target."""

    def __init__(self, distance_mm: float, tol_mm: float, what: str = "needle line") -> None:
        self.distance_mm = distance_mm
        self.tol_mm = tol_mm
        super().__init__(
            f"target unreachable: the {what} passes no closer than {distance_mm:.3f} mm to it "
            f"(tolerance {tol_mm:g} mm)")


@dataclass(frozen=True, eq=False)
class TargetingSolution:
    """Joints that aim the needle at ``target_R_mm``.

    q: (4,) joints (ry, rx, rz, d) rad/mm; T_R_P: (4, 4) pose at q; line_point_R, line_dir_R:
    the guide line in R (point = calibration needle's point ``R_q``, unit ``R_g``);
    distance_mm: perpendicular distance of the target from the line (or from the tip in
    ``"tip"`` mode), < 1e-6 mm; s_target_mm: the target's position along the line from ``R_q``;
    insertion_depth_mm: depth mark at the hub stop for the needle in use (see module docstring);
    retract_from_full_mm: ``λ − s*`` how far short of full insertion the needle stops;
    needle_length_mm: ℓ; motion_cost: weighted joint distance from the start (mm); mode.
    """

    q: FloatArray
    T_R_P: FloatArray
    target_R_mm: FloatArray
    line_point_R: FloatArray
    line_dir_R: FloatArray
    distance_mm: float
    s_target_mm: float
    insertion_depth_mm: float
    retract_from_full_mm: float
    needle_length_mm: float
    motion_cost: float
    mode: TargetingMode


def guide_line_R(kin: TrusKinematics, guide: NeedleGuideCalibration, q: ArrayLike
                 ) -> tuple[FloatArray, FloatArray]:
    """``(R_q, R_g)``: the guide line in R at joints q."""
    return guide.line_R(kin.fk(q))


def _point_jacobian(kin: TrusKinematics, q: FloatArray, x_P: FloatArray) -> tuple[FloatArray,
                                                                                  FloatArray]:
    """Point ``x_R = F(q)·x_P`` and its Jacobian (3, 4): ``ẋ = v + ω × (x − o_P)``."""
    T = kin.fk(q)
    x = T[:3, :3] @ x_P + T[:3, 3]
    J6 = kin.jacobian(q)
    r = x - T[:3, 3]
    Jx = J6[:3] + np.cross(J6[3:].T, r).T  # column j: v_j + ω_j × r
    return x, np.asarray(Jx)


def _perp_basis(g: FloatArray) -> FloatArray:
    a = np.array([1.0, 0.0, 0.0]) if abs(g[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(g, a)
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(g, e1)])


class _Problem:
    def __init__(self, kin: TrusKinematics, guide: NeedleGuideCalibration, target: FloatArray,
                 mode: TargetingMode, tip_P: FloatArray) -> None:
        self.kin, self.guide, self.t, self.mode, self.tip_P = kin, guide, target, mode, tip_P

    def residual(self, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        """c(q) and its Jacobian. "tip": c = x_tip − t (3). "line": c = Eᵀ(t − x(s)) (2) with E
        ⊥ g and x(s) the line point nearest the target; dc = −Eᵀ ẋ(s) (exact at c = 0)."""
        if self.mode == "tip":
            x, J = _point_jacobian(self.kin, q, self.tip_P)
            return x - self.t, J
        T = self.kin.fk(q)
        qR = T[:3, :3] @ self.guide.q_P + T[:3, 3]
        gR = T[:3, :3] @ self.guide.g_P
        s = float(gR @ (self.t - qR))
        x, J = _point_jacobian(self.kin, q, self.guide.q_P + s * self.guide.g_P)
        E = _perp_basis(gR)
        return E @ (self.t - x), -E @ J

    def distance(self, q: FloatArray) -> float:
        return float(np.linalg.norm(self.residual(q)[0]))


def _weights(rho: float) -> FloatArray:
    return np.where(_ANGULAR, rho, 1.0)


def _sqp(prob: _Problem, q0: FloatArray, W: FloatArray, iters: int = 60
         ) -> tuple[FloatArray, bool]:
    """min ||W (q − q0)||² s.t. c(q) = 0 by linearised steps, then Newton polish."""
    q = q0.copy()
    for _ in range(iters):
        c, J = prob.residual(q)
        Jy = J / W[None, :]
        dy0 = W * (q0 - q)
        dy = dy0 - np.linalg.pinv(Jy, rcond=1e-10) @ (c + Jy @ dy0)
        # limit the step (rad-equivalent 0.5 rad, 50 mm) for robustness far from a solution
        nrm = float(np.linalg.norm(dy))
        if nrm > 25.0:
            dy *= 25.0 / nrm
        q = q + dy / W
        if nrm < 1e-10:
            break
    for _ in range(20):  # pure minimum-norm Newton on c
        c, J = prob.residual(q)
        if float(np.linalg.norm(c)) < 1e-10:
            break
        Jy = J / W[None, :]
        q = q - (np.linalg.pinv(Jy, rcond=1e-12) @ c) / W
    return q, prob.distance(q) < 1e-9


def _limit_violation(q: FloatArray, limits: JointLimits) -> JointLimitError | None:
    for i, name in enumerate(JOINT_NAMES):
        if not limits.lower[i] - 1e-9 <= q[i] <= limits.upper[i] + 1e-9:
            return JointLimitError(name, float(q[i]), limits.lower[i], limits.upper[i],
                                   note="needed to put the needle line through the target")
    return None


def _bounded(prob: _Problem, q0: FloatArray, start: FloatArray, W: FloatArray,
             limits: JointLimits) -> FloatArray | None:
    lo = np.array(limits.lower)
    hi = np.array(limits.upper)
    x0 = np.clip(start, lo, hi)
    res = minimize(lambda q: float(np.sum((W * (q - q0)) ** 2)), x0, method="SLSQP",
                   jac=lambda q: 2.0 * W * W * (q - q0),
                   bounds=list(zip(lo, hi, strict=True)),
                   constraints=[{"type": "eq", "fun": lambda q: prob.residual(q)[0],
                                 "jac": lambda q: prob.residual(q)[1]}],
                   options={"maxiter": 200, "ftol": 1e-14})
    q = np.clip(np.asarray(res.x, dtype=np.float64), lo, hi)
    # polish with Newton steps on the joints not at a bound
    for _ in range(20):
        c, J = prob.residual(q)
        if float(np.linalg.norm(c)) < 1e-10:
            break
        free = (q > lo + 1e-9) & (q < hi - 1e-9)
        if not free.any():
            break
        Jf = J[:, free] / W[None, free]
        step = np.zeros(4)
        step[free] = (np.linalg.pinv(Jf, rcond=1e-12) @ c) / W[free]
        q = np.clip(q - step, lo, hi)
    return q if prob.distance(q) < 1e-9 else None


def solve_targeting(target_R_mm: ArrayLike, guide: NeedleGuideCalibration,
                    kin: TrusKinematics, q_current: ArrayLike,
                    limits: JointLimits | None = None, needle_length_mm: float | None = None,
                    mode: TargetingMode = "line", angle_weight_mm_per_rad: float = 50.0,
                    tol_mm: float = 1e-6) -> TargetingSolution:
    """Joints that aim the needle at a target in R (see module docstring).

    target_R_mm: (3,) mm in R; guide: ``(P_g, P_q)``; q_current: (4,) start joints;
    limits: joint limits (None: unlimited); needle_length_mm: ℓ of the needle in use (default
    the calibration needle); mode: "line" or "tip". Raises :class:`UnreachableTargetError`
    (distance in mm, also for a target beyond the needle's reach) or
    :class:`calib.kinematics.JointLimitError` (naming the joint).
    """
    t = np.asarray(target_R_mm, dtype=np.float64).reshape(-1)
    if t.shape != (3,) or not np.all(np.isfinite(t)):
        raise ValueError(f"target_R_mm must be 3 finite numbers (mm), got {target_R_mm!r}")
    q0 = check_joints(q_current, "q_current")
    ell = guide.needle_length_mm if needle_length_mm is None else float(needle_length_mm)
    lam = guide.offset_mm(ell)
    prob = _Problem(kin, guide, t, mode, guide.tip_P(ell))
    W = _weights(float(angle_weight_mm_per_rad))
    q, ok = _sqp(prob, q0, W)
    if not ok:
        # smallest achievable distance, from the start and the SQP end point
        lo = np.array(limits.lower) if limits is not None else -np.inf
        hi = np.array(limits.upper) if limits is not None else np.inf
        best = math.inf
        for s in (q0, q):
            x0 = np.clip(s, lo, hi) if limits is not None else s
            if limits is not None:
                x0 = np.clip(x0, np.array(limits.lower) + 1e-9, np.array(limits.upper) - 1e-9)
            r = least_squares(lambda x: prob.residual(x)[0], x0,
                              jac=lambda x: prob.residual(x)[1], bounds=(lo, hi))
            best = min(best, float(np.linalg.norm(r.fun)))
        raise UnreachableTargetError(best, tol_mm,
                                     "needle point" if mode == "tip" else "needle line")
    if limits is not None:
        err = _limit_violation(q, limits)
        if err is not None:
            qb = _bounded(prob, q0, q, W, limits)
            if qb is None:
                raise err
            q = qb
    # wrap angles to the multiple of 2π nearest the start (same pose)
    for i in range(3):
        k = round((q0[i] - q[i]) / (2.0 * math.pi))
        qi = q[i] + 2.0 * math.pi * k
        if limits is None or limits.lower[i] <= qi <= limits.upper[i]:
            q[i] = qi
    dist = prob.distance(q)
    if dist > tol_mm:
        raise UnreachableTargetError(dist, tol_mm)
    T = kin.fk(q)
    qR, gR = guide.line_R(T)
    s_t = float(gR @ (t - qR))
    retract = lam - s_t
    if mode == "line" and retract < -tol_mm:
        raise UnreachableTargetError(
            -retract, tol_mm, f"point of the fully inserted {ell:g} mm needle (too short)")
    return TargetingSolution(q, T, t, qR, gR, dist, s_t, ell - retract, retract, ell,
                             float(np.linalg.norm(W * (q - q0))), mode)


def moves_guide(kin: TrusKinematics, q_from: ArrayLike, q_to: ArrayLike,
                tol_mm: float = 1e-3, tol_rad: float = 1e-5,
                guide: NeedleGuideCalibration | None = None) -> bool:
    """Whether moving from ``q_from`` to ``q_to`` moves the needle guide (interlock, DESIGN.md
    safety behaviour 10). The guide is rigid on the probe, so it moves iff the probe pose
    changes; every joint of this robot moves the probe (``rz`` spins it about its axis, which
    swings an off-axis guide), so this is ``pose_difference(F(q_from), F(q_to))`` above
    ``tol_mm`` / ``tol_rad``. With ``guide`` given, only the guide line's motion counts: the
    displacement of ``R_q`` and the rotation of ``R_g`` (a spin about the guide's own axis
    through q would not move it; with the 4-DoF kinematics that only happens for no motion)."""
    qa, qb = check_joints(q_from, "q_from"), check_joints(q_to, "q_to")
    Ta, Tb = kin.fk(qa), kin.fk(qb)
    if guide is None:
        dt, ang = pose_difference(Ta, Tb)
        return dt > tol_mm or ang > tol_rad
    qa_R, ga_R = guide.line_R(Ta)
    qb_R, gb_R = guide.line_R(Tb)
    ang = math.acos(max(-1.0, min(1.0, float(ga_R @ gb_R))))
    return float(np.linalg.norm(qa_R - qb_R)) > tol_mm or ang > tol_rad
