"""Kinematics of a 6-DoF serial arm holding an instrument (Vitrani & Morel, section II).

Model
-----
Standard (distal) Denavit-Hartenberg parameters, one row per joint ``i = 1..6``:

    ``T_{i-1}_i(q_i) = Rz(θ_i) · Tz(d_i) · Tx(a_i) · Rx(α_i)``,   ``θ_i = q_i + θ_offset_i``

and ``T_0_6(q) = T_0_1 · T_1_2 · … · T_5_6`` (frame 0 = the robot base ``F_0`` of the paper,
frame 6 = the end effector ``F_6``; ``k_6``, the z axis of frame 6, is the last joint's axis).

Default model: the DH table of a Universal Robots UR5 (published by the vendor), a generic
6R arm with an ~850 mm reach, in mm: ``d = (89.159, 0, 0, 109.15, 94.65, 82.3)``,
``a = (0, -425, -392.25, 0, 0, 0)``, ``α = (π/2, 0, 0, π/2, -π/2, 0)``, no offsets; joint
limits ±360° except the elbow (joint 3) at ±180°.  The paper's Staubli TX40 differs in sizes
only; any arm is data (:class:`DHParams`).

Instrument (Vitrani II-B): a straight rod along ``k_6`` through ``O_6`` (``k_I = k_6``,
``I = O_6``); its tip lies ``tip_offset_mm`` along ``k_6`` from ``O_6``.

Jacobian: the geometric Jacobian ``J(q)`` (6x6) maps joint rates to ``[v; ω]`` of a point
carried by frame 6 (``O_6`` plus ``offset_mm · k_6``), both expressed in frame 0 (mm/rad, rad/rad).

Inverse kinematics: damped least squares (Levenberg-Marquardt on the pose error
``e = [p* - p; ½ Σ_j R_j × R*_j]``) from one or more starting configurations, joints projected onto
their limits at every step.  A target not reached within tolerance from any start raises
:class:`UnreachableError` quoting the remaining position and angle errors.

Frames and units: millimetres and radians; poses ``T_a_b`` map frame-b coordinates into frame a.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from calib.transforms import check_pose

__all__ = [
    "UR5_DH",
    "Arm6",
    "Arm6Error",
    "DHParams",
    "JointLimitError",
    "UnreachableError",
    "check_joints6",
]

FloatArray = NDArray[np.float64]

_TWO_PI = 2.0 * math.pi


class Arm6Error(ValueError):
    """Root of the 6-DoF arm's errors."""


class JointLimitError(Arm6Error):
    """Joint ``joint`` (1-based) = ``value`` rad lies outside ``[lower, upper]`` rad."""

    def __init__(self, joint: int, value: float, lower: float, upper: float) -> None:
        self.joint, self.value, self.lower, self.upper = joint, value, lower, upper
        super().__init__(
            f"joint {joint} = {math.degrees(value):.3f} deg is outside its limits "
            f"[{math.degrees(lower):.3f}, {math.degrees(upper):.3f}] deg"
        )


class UnreachableError(Arm6Error):
    """IK found no configuration within tolerance: best remaining errors are quoted."""

    def __init__(self, pos_err_mm: float, ang_err_rad: float, tol_mm: float, tol_rad: float,
                 starts: int) -> None:
        self.pos_err_mm, self.ang_err_rad = pos_err_mm, ang_err_rad
        super().__init__(
            f"pose unreachable by the 6-DoF arm within joint limits: best of {starts} start(s) "
            f"left {pos_err_mm:.4g} mm and {math.degrees(ang_err_rad):.4g} deg "
            f"(tolerances {tol_mm:g} mm, {math.degrees(tol_rad):.3g} deg)"
        )


def check_joints6(q: ArrayLike, name: str = "q") -> FloatArray:
    """Return ``q`` as a new float64 (6,) array, or raise :class:`Arm6Error` quoting it."""
    try:
        qa = np.array(q, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise Arm6Error(f"{name}: joints must be 6 numbers (rad), got {q!r}") from exc
    if qa.shape != (6,):
        raise Arm6Error(f"{name}: joints must be 6 numbers (rad), got shape {qa.shape}: {qa!r}")
    if not np.all(np.isfinite(qa)):
        raise Arm6Error(f"{name}: joints must be finite, got {qa.tolist()}")
    return qa


def _t6(v: ArrayLike, name: str) -> tuple[float, ...]:
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.shape != (6,) or not np.all(np.isfinite(a)):
        raise Arm6Error(f"DHParams.{name}: need 6 finite values, got {v!r}")
    return tuple(float(x) for x in a)


@dataclass(frozen=True)
class DHParams:
    """Standard DH table (mm, rad) and joint limits (rad), each a 6-tuple, joint 1 first."""

    d_mm: tuple[float, ...]
    a_mm: tuple[float, ...]
    alpha_rad: tuple[float, ...]
    theta_offset_rad: tuple[float, ...] = (0.0,) * 6
    lower_rad: tuple[float, ...] = (-_TWO_PI,) * 6
    upper_rad: tuple[float, ...] = (_TWO_PI,) * 6
    name: str = "arm6"

    def __post_init__(self) -> None:
        for f in ("d_mm", "a_mm", "alpha_rad", "theta_offset_rad"):
            object.__setattr__(self, f, _t6(getattr(self, f), f))
        lo = tuple(float(x) for x in np.asarray(self.lower_rad, dtype=np.float64).reshape(-1))
        hi = tuple(float(x) for x in np.asarray(self.upper_rad, dtype=np.float64).reshape(-1))
        if len(lo) != 6 or len(hi) != 6:
            raise Arm6Error(f"DHParams: limits need 6 values each, got {lo!r}, {hi!r}")
        for i in range(6):
            if math.isnan(lo[i]) or math.isnan(hi[i]) or not lo[i] <= hi[i]:
                raise Arm6Error(f"DHParams: joint {i + 1} needs lower <= upper, "
                                f"got [{lo[i]!r}, {hi[i]!r}]")
        object.__setattr__(self, "lower_rad", lo)
        object.__setattr__(self, "upper_rad", hi)


UR5_DH = DHParams(
    d_mm=(89.159, 0.0, 0.0, 109.15, 94.65, 82.3),
    a_mm=(0.0, -425.0, -392.25, 0.0, 0.0, 0.0),
    alpha_rad=(math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0),
    lower_rad=(-_TWO_PI, -_TWO_PI, -math.pi, -_TWO_PI, -_TWO_PI, -_TWO_PI),
    upper_rad=(_TWO_PI, _TWO_PI, math.pi, _TWO_PI, _TWO_PI, _TWO_PI),
    name="UR5",
)
"""The default arm: UR5-sized 6R (vendor DH table), mm / rad."""


def _dh(theta: float, d: float, a: float, alpha: float) -> FloatArray:
    ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
    return np.array([[ct, -st * ca, st * sa, a * ct],
                     [st, ct * ca, -ct * sa, a * st],
                     [0.0, sa, ca, d],
                     [0.0, 0.0, 0.0, 1.0]])


def _rot_error(R: FloatArray, R_target: FloatArray) -> FloatArray:
    """Orientation error ½ Σ_j r_j × r*_j (frame 0), ≈ the rotation vector of R* Rᵀ when small."""
    return 0.5 * (np.cross(R[:, 0], R_target[:, 0]) + np.cross(R[:, 1], R_target[:, 1])
                  + np.cross(R[:, 2], R_target[:, 2]))


def _angle_between(R: FloatArray, R_target: FloatArray) -> float:
    """Angle (rad) of ``R*ᵀ R``: atan2(sin, cos), accurate near zero (|½Σ r_j × r*_j| = sin θ)."""
    c = (float(np.trace(R.T @ R_target)) - 1.0) / 2.0
    s = float(np.linalg.norm(_rot_error(R, R_target)))
    return math.atan2(s, c)


@dataclass(frozen=True)
class Arm6:
    """A 6-DoF arm (``dh``) carrying an instrument along ``k_6`` with its tip ``tip_offset_mm``
    from ``O_6``.  Pure: every method maps joints (6,) rad to poses / Jacobians."""

    dh: DHParams = field(default_factory=lambda: UR5_DH)
    tip_offset_mm: float = 0.0

    def __post_init__(self) -> None:
        if not math.isfinite(self.tip_offset_mm):
            raise Arm6Error(f"tip_offset_mm must be finite, got {self.tip_offset_mm!r}")

    # -- limits -------------------------------------------------------------------------------
    def within_limits(self, q: ArrayLike) -> bool:
        """Whether every joint of ``q`` (rad) is within its limits (inclusive)."""
        qa = check_joints6(q)
        return all(self.dh.lower_rad[i] <= qa[i] <= self.dh.upper_rad[i] for i in range(6))

    def check_limits(self, q: ArrayLike) -> None:
        """Raise :class:`JointLimitError` for the first joint of ``q`` outside its limits."""
        qa = check_joints6(q)
        for i in range(6):
            if not self.dh.lower_rad[i] <= qa[i] <= self.dh.upper_rad[i]:
                raise JointLimitError(i + 1, float(qa[i]), self.dh.lower_rad[i],
                                      self.dh.upper_rad[i])

    def _clip(self, q: FloatArray) -> FloatArray:
        return np.clip(q, self.dh.lower_rad, self.dh.upper_rad)

    # -- forward kinematics -------------------------------------------------------------------
    def frames(self, q: ArrayLike) -> list[FloatArray]:
        """``[T_0_0 = I, T_0_1, …, T_0_6]`` (7 poses, mm) at joints ``q`` (rad)."""
        qa = check_joints6(q)
        p = self.dh
        out = [np.eye(4)]
        for i in range(6):
            out.append(out[-1] @ _dh(qa[i] + p.theta_offset_rad[i], p.d_mm[i], p.a_mm[i],
                                     p.alpha_rad[i]))
        return out

    def fk(self, q: ArrayLike) -> FloatArray:
        """``T_0_6(q)``: pose of the end-effector frame 6 in the base frame 0 (mm)."""
        return self.frames(q)[-1]

    def tip(self, q: ArrayLike) -> FloatArray:
        """Instrument tip ``O_6 + tip_offset_mm · k_6`` in frame 0 (mm), shape (3,)."""
        T = self.fk(q)
        return np.asarray(T[:3, 3] + self.tip_offset_mm * T[:3, 2], dtype=np.float64)

    def jacobian(self, q: ArrayLike, offset_mm: float = 0.0) -> FloatArray:
        """Geometric Jacobian (6, 6): joint rates (rad/s) → ``[v (mm/s); ω (rad/s)]`` in frame 0
        of the point ``O_6 + offset_mm · k_6``.
        Column i: ``[z_{i-1} × (p - o_{i-1}); z_{i-1}]``."""
        Ts = self.frames(q)
        p = Ts[-1][:3, 3] + offset_mm * Ts[-1][:3, 2]
        J = np.empty((6, 6))
        for i in range(6):
            z, o = Ts[i][:3, 2], Ts[i][:3, 3]
            J[:3, i] = np.cross(z, p - o)
            J[3:, i] = z
        return J

    # -- inverse kinematics -------------------------------------------------------------------
    def ik(self, T_0_6_target: ArrayLike, q0: ArrayLike | Sequence[ArrayLike] | None = None, *,
           tol_mm: float = 1e-6, tol_rad: float = 1e-9, max_iter: int = 200,
           damping: float = 1e-2, n_random_starts: int = 8, seed: int = 0) -> FloatArray:
        """Joints ``q`` (rad, within limits) with ``fk(q) = T_0_6_target`` (4x4, mm).

        Damped least squares: ``Δq = Jᵀ (J Jᵀ + λ² W)⁻¹ e`` with λ adapted (halved on success,
        multiplied by 4 on failure), positions weighted in mm and angles in mm-equivalents
        (× 100 mm).  Starts from ``q0`` (one (6,) array or a sequence of them, default the zero
        configuration), then ``n_random_starts`` seeded random configurations.  Returns the first
        solution within ``tol_mm`` / ``tol_rad``; raises :class:`UnreachableError` otherwise.
        """
        T_t = check_pose(T_0_6_target, "T_0_6_target")
        p_t, R_t = T_t[:3, 3], T_t[:3, :3]
        if q0 is None:
            starts: list[FloatArray] = [np.zeros(6)]
        else:
            a = np.asarray(q0, dtype=np.float64)
            starts = [check_joints6(a)] if a.ndim == 1 else [check_joints6(x) for x in a]
        rng = np.random.default_rng(seed)
        lo, hi = np.asarray(self.dh.lower_rad), np.asarray(self.dh.upper_rad)
        for _ in range(n_random_starts):
            starts.append(rng.uniform(np.maximum(lo, -math.pi), np.minimum(hi, math.pi)))
        L = 100.0  # mm per rad: weight of the orientation error
        best = (math.inf, math.inf)
        for q_start in starts:
            q = self._clip(q_start.copy())
            lam = damping
            T = self.fk(q)
            e = np.concatenate([p_t - T[:3, 3], L * _rot_error(T[:3, :3], R_t)])
            cost = float(e @ e)
            for _ in range(max_iter):
                pos_err = float(np.linalg.norm(p_t - T[:3, 3]))
                ang_err = _angle_between(T[:3, :3], R_t)
                if pos_err <= tol_mm and ang_err <= tol_rad:
                    return q
                J = self.jacobian(q)
                J[3:] *= L
                A = J @ J.T + (lam**2) * np.eye(6)
                dq = J.T @ np.linalg.solve(A, e)
                q_new = self._clip(q + dq)
                T_new = self.fk(q_new)
                e_new = np.concatenate([p_t - T_new[:3, 3], L * _rot_error(T_new[:3, :3], R_t)])
                c_new = float(e_new @ e_new)
                if c_new < cost:
                    q, T, e, cost = q_new, T_new, e_new, c_new
                    lam = max(lam * 0.5, 1e-9)
                else:
                    lam *= 4.0
                    if lam > 1e6:
                        break
            pos_err = float(np.linalg.norm(p_t - T[:3, 3]))
            ang_err = _angle_between(T[:3, :3], R_t)
            if pos_err <= tol_mm and ang_err <= tol_rad:
                return q
            if pos_err + L * ang_err < best[0] + L * best[1]:
                best = (pos_err, ang_err)
        raise UnreachableError(best[0], best[1], tol_mm, tol_rad, len(starts))
