"""Kinematics of the 4-DoF TRUS probe robot (Kim et al. 2013; DESIGN.md "Conventions").

Model
-----
Joints ``q = (ry, rx, rz, d)`` in ``(rad, rad, rad, mm)``:

* ``ry`` rotation about the y axis of the robot base frame ``R``,
* ``rx`` rotation about the (once rotated) x axis,
* ``d``  translation of the probe along its own axis,
* ``rz`` rotation of the probe about its own axis.

The remote centre of motion (RCM) is the origin of ``R``; the two rotations ``ry``, ``rx`` pivot
the probe axis about it. The pose of the probe frame ``P`` in ``R`` is the product, in this order,

    ``T_R_P(q) = Ry(ry) · Rx(rx) · Tz(d) · Rz(rz) · T_flange``

with ``T_flange`` (a fixed 4x4, default identity, from configuration) mapping ``P`` into the
frame carried by the last joint. With ``T_flange = I`` the probe axis is the z axis of ``P``, it
passes through the RCM and the origin of ``P`` lies ``d`` mm from the RCM along it.

Frames and units: ``R`` robot base, ``P`` probe; millimetres and radians throughout (degrees only
appear in error messages, labelled as such). Poses are ``T_a_b`` float64 4x4 matrices mapping
``b`` coordinates into ``a``.

Reachable set: the three rotations reach every orientation, so for a given orientation of ``P``
the reachable positions of its origin are one line (``d`` free). A pose whose translation is off
that line by more than ``tol_mm`` raises :class:`UnreachablePoseError` quoting the distance.

Inverse kinematics: with ``M = T_R_P · T_flange⁻¹ = Ry·Rx·Tz(d)·Rz`` the rotation of ``M`` is
``Ry(ry)·Rx(rx)·Rz(rz)`` (a Y-X-Z Euler sequence) and its translation is ``d · a`` with
``a = M[:3, 2]`` the axis direction, so ``d = a · t``. The Euler decomposition has two branches,
``(ry, rx, rz)`` with ``|rx| ≤ π/2`` and ``(ry + π, π - rx, rz + π)``; each angle is also free up
to multiples of 2π. See :meth:`TrusKinematics.ik` for the choice.

Gimbal singularity: at ``rx = ±π/2`` (``|cos rx| < GIMBAL_EPS``) the axes of ``ry`` and ``rz``
coincide and only ``ry ∓ rz`` is determined. IK then keeps ``rz`` at ``q_ref[2]`` (or 0 without a
reference) and puts the whole remaining rotation into ``ry``: deterministic, and the probe does
not spin about its axis. The Jacobian loses rank there (columns of ``ry`` and ``rz`` parallel).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from calib.transforms import check_pose, invert_pose, rot_x, rot_y, rot_z

__all__ = [
    "GIMBAL_EPS",
    "JOINT_NAMES",
    "JointLimitError",
    "JointLimits",
    "TrusKinematics",
    "TrusKinematicsParams",
    "UnreachablePoseError",
    "check_joints",
]

FloatArray = NDArray[np.float64]

JOINT_NAMES: tuple[str, str, str, str] = ("ry", "rx", "rz", "d")
_ANGULAR = (True, True, True, False)
GIMBAL_EPS = 1e-9
"""IK treats ``|cos rx| < GIMBAL_EPS`` as the gimbal singularity ``rx = ±π/2``."""
_LIMIT_SLACK = 1e-9  # rad / mm: IK solutions this close outside a limit are clipped onto it
_TWO_PI = 2.0 * math.pi


def _fmt_joint(i: int, value: float) -> str:
    return f"{math.degrees(value):.3f} deg" if _ANGULAR[i] else f"{value:.3f} mm"


class UnreachablePoseError(ValueError):
    """The 4-DoF robot cannot reach the pose: its translation is off the reachable line."""

    def __init__(self, distance_mm: float, tol_mm: float) -> None:
        self.distance_mm = distance_mm
        self.tol_mm = tol_mm
        super().__init__(
            f"pose unreachable by the 4-DoF RCM robot: its position is {distance_mm:.6g} mm "
            f"from the reachable set (the line through the RCM along the probe axis for this "
            f"orientation); tolerance {tol_mm:g} mm"
        )


class JointLimitError(ValueError):
    """A joint value lies outside its limits. ``value``/``lower``/``upper`` are in rad or mm."""

    def __init__(
        self, joint: str, value: float, lower: float, upper: float, note: str = ""
    ) -> None:
        self.joint = joint
        self.value = value
        self.lower = lower
        self.upper = upper
        i = JOINT_NAMES.index(joint)
        side = (
            f"above upper limit {_fmt_joint(i, upper)}"
            if value > upper
            else (f"below lower limit {_fmt_joint(i, lower)}")
        )
        msg = (
            f"joint {joint!r} = {_fmt_joint(i, value)} is {side} "
            f"(limits [{_fmt_joint(i, lower)}, {_fmt_joint(i, upper)}])"
        )
        super().__init__(msg + (f"; {note}" if note else ""))


def check_joints(q: ArrayLike, name: str = "q") -> FloatArray:
    """Return ``q`` as a new float64 array of shape (4,), or raise ``ValueError`` quoting it."""
    try:
        qa = np.array(q, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: joints must be 4 numbers (ry, rx, rz, d), got {q!r}") from exc
    if qa.shape != (4,):
        raise ValueError(
            f"{name}: joints must be 4 numbers (ry, rx, rz, d), got shape {qa.shape}: {qa!r}"
        )
    if not np.all(np.isfinite(qa)):
        raise ValueError(f"{name}: joints must be finite, got {qa.tolist()}")
    return qa


@dataclass(frozen=True)
class JointLimits:
    """Per-joint box limits, ordered ``(ry, rx, rz, d)`` in rad / mm. ±inf means unlimited."""

    lower: tuple[float, float, float, float]
    upper: tuple[float, float, float, float]

    def __post_init__(self) -> None:
        lo = np.asarray(self.lower, dtype=np.float64)
        hi = np.asarray(self.upper, dtype=np.float64)
        if lo.shape != (4,) or hi.shape != (4,):
            raise ValueError(
                f"JointLimits: lower and upper need 4 values each, got {self.lower!r}, "
                f"{self.upper!r}"
            )
        for i, name in enumerate(JOINT_NAMES):
            if math.isnan(lo[i]) or math.isnan(hi[i]) or not lo[i] <= hi[i]:
                raise ValueError(
                    f"JointLimits: joint {name!r} needs lower <= upper, got [{lo[i]!r}, {hi[i]!r}]"
                )
        object.__setattr__(self, "lower", tuple(float(v) for v in lo))
        object.__setattr__(self, "upper", tuple(float(v) for v in hi))

    @classmethod
    def from_deg_mm(
        cls,
        ry_deg: tuple[float, float],
        rx_deg: tuple[float, float],
        rz_deg: tuple[float, float],
        d_mm: tuple[float, float],
    ) -> JointLimits:
        """Limits given as ``(lower, upper)`` pairs in degrees (angles) and mm (``d``)."""
        lo = (math.radians(ry_deg[0]), math.radians(rx_deg[0]), math.radians(rz_deg[0]), d_mm[0])
        hi = (math.radians(ry_deg[1]), math.radians(rx_deg[1]), math.radians(rz_deg[1]), d_mm[1])
        return cls(lower=lo, upper=hi)

    def contains(self, q: ArrayLike) -> bool:
        """Whether every joint of ``q`` lies within its limits (inclusive)."""
        qa = check_joints(q)
        return all(self.lower[i] <= qa[i] <= self.upper[i] for i in range(4))

    def check(self, q: ArrayLike) -> None:
        """Raise :class:`JointLimitError` for the first joint of ``q`` outside its limits."""
        qa = check_joints(q)
        for i, name in enumerate(JOINT_NAMES):
            if not self.lower[i] <= qa[i] <= self.upper[i]:
                raise JointLimitError(name, float(qa[i]), self.lower[i], self.upper[i])


def _identity4() -> FloatArray:
    return np.eye(4)


@dataclass(frozen=True, eq=False)
class TrusKinematicsParams:
    """Parameters of the TRUS robot model. ``T_flange``: 4x4 pose of ``P`` in the last joint's
    frame (the ``T_flange`` of ``T_R_P = Ry·Rx·Tz(d)·Rz·T_flange``), mm. Stored read-only."""

    T_flange: FloatArray = field(default_factory=_identity4)

    def __post_init__(self) -> None:
        T = check_pose(self.T_flange, "T_flange")
        T.setflags(write=False)
        object.__setattr__(self, "T_flange", T)


def _wrap(a: float) -> float:
    """Wrap an angle into (-π, π]."""
    w = math.remainder(a, _TWO_PI)
    return math.pi if w == -math.pi else w


class TrusKinematics:
    """Forward/inverse kinematics and Jacobian of the 4-DoF TRUS robot (see module docstring)."""

    def __init__(self, params: TrusKinematicsParams | None = None) -> None:
        self.params = params if params is not None else TrusKinematicsParams()
        self._T_flange = np.array(self.params.T_flange)
        self._T_flange_inv = invert_pose(self._T_flange)

    # ------------------------------------------------------------------ forward kinematics
    @staticmethod
    def _carriage(qa: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Rotation ``Ry·Rx·Rz`` and translation ``d·Ry·Rx·e_z`` of ``M = T_R_P · T_flange⁻¹``."""
        ry, rx, rz, d = (float(v) for v in qa)
        RyRx = rot_y(ry) @ rot_x(rx)
        return RyRx @ rot_z(rz), d * RyRx[:, 2]

    def fk(self, q: ArrayLike) -> FloatArray:
        """Pose ``T_R_P`` of the probe frame in the robot base frame for joints ``q``."""
        qa = check_joints(q)
        R, t = self._carriage(qa)
        M = np.eye(4)
        M[:3, :3] = R
        M[:3, 3] = t
        return M @ self._T_flange

    def probe_axis(self, q: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """The probe axis in ``R``: ``(origin of P [mm], unit z direction of P)``."""
        T = self.fk(q)
        z = T[:3, 2]
        return T[:3, 3].copy(), z / np.linalg.norm(z)

    def jacobian(self, q: ArrayLike) -> FloatArray:
        """Spatial (base-frame) geometric Jacobian, shape (6, 4), columns ``(ry, rx, rz, d)``.

        ``[v; ω] = J(q) · q̇`` where ``v`` is the linear velocity of the origin of ``P`` expressed
        in ``R`` (mm per rad for the angle columns, mm/mm for ``d``) and ``ω`` the angular
        velocity of ``P`` expressed in ``R`` (rad per rad; zero for ``d``). Every revolute axis
        passes through the RCM (origin of ``R``), so a revolute column is ``[ω_i × p; ω_i]``
        with ``p`` the origin of ``P``; the prismatic column is ``[a; 0]`` with ``a`` the axis.
        """
        qa = check_joints(q)
        ry, rx = float(qa[0]), float(qa[1])
        Ry = rot_y(ry)
        RyRx = Ry @ rot_x(rx)
        p = self.fk(qa)[:3, 3]
        w_ry = np.array([0.0, 1.0, 0.0])
        w_rx = Ry[:, 0]
        a = RyRx[:, 2]
        J = np.zeros((6, 4))
        for col, w in ((0, w_ry), (1, w_rx), (2, a)):
            J[:3, col] = np.cross(w, p)
            J[3:, col] = w
        J[:3, 3] = a
        return J

    # ------------------------------------------------------------------ inverse kinematics
    @staticmethod
    def _euler_branches(R: FloatArray, rz_hold: float) -> list[tuple[float, float, float]]:
        """Y-X-Z Euler angles of ``R = Ry(ry)·Rx(rx)·Rz(rz)``, principal values, branch with
        ``|rx| ≤ π/2`` first. At the gimbal singularity one solution, with ``rz = rz_hold``."""
        # R[:, 2] = (sin ry cos rx, -sin rx, cos ry cos rx); R[1, :2] = cos rx (sin rz, cos rz)
        srx = -float(R[1, 2])
        crx = math.hypot(float(R[0, 2]), float(R[2, 2]))
        if crx >= GIMBAL_EPS:
            rx = math.atan2(srx, crx)
            ry = math.atan2(float(R[0, 2]), float(R[2, 2]))
            rz = math.atan2(float(R[1, 0]), float(R[1, 1]))
            return [(ry, rx, rz), (_wrap(ry + math.pi), _wrap(math.pi - rx), _wrap(rz + math.pi))]
        # Gimbal: R = Ry(ry - s·rz)·Rx(s·π/2) with s = sign(sin rx); its first column is
        # Ry(φ)·e_x = (cos φ, 0, -sin φ), so φ = atan2(-R[2,0], R[0,0]) and ry = φ + s·rz.
        s = 1.0 if srx >= 0.0 else -1.0
        phi = math.atan2(-float(R[2, 0]), float(R[0, 0]))
        return [(_wrap(phi + s * rz_hold), s * math.pi / 2.0, rz_hold)]

    @staticmethod
    def _pick_angle(a: float, target: float, lo: float, hi: float) -> float | None:
        """``a + 2πk`` nearest to ``target`` within ``[lo, hi]`` (with slack), else None."""
        if not math.isfinite(lo) and not math.isfinite(hi):
            return a + _TWO_PI * round((target - a) / _TWO_PI)
        lo_s, hi_s = lo - _LIMIT_SLACK, hi + _LIMIT_SLACK
        k_lo = math.ceil((lo_s - a) / _TWO_PI) if math.isfinite(lo) else None
        k_hi = math.floor((hi_s - a) / _TWO_PI) if math.isfinite(hi) else None
        k_near = round((target - a) / _TWO_PI)
        if k_lo is not None and k_hi is not None and k_lo > k_hi:
            return None
        k = k_near
        if k_lo is not None:
            k = max(k, k_lo)
        if k_hi is not None:
            k = min(k, k_hi)
        # k is the feasible integer nearest to k_near; check a neighbour for a closer angle
        best: float | None = None
        for kk in (k - 1, k, k + 1):
            v = a + _TWO_PI * kk
            if lo_s <= v <= hi_s and (best is None or abs(v - target) < abs(best - target)):
                best = v
        if best is None:
            return None
        return min(max(best, lo), hi)

    def ik(
        self,
        T_R_P: ArrayLike,
        q_ref: ArrayLike | None = None,
        limits: JointLimits | None = None,
        tol_mm: float = 1e-3,
    ) -> FloatArray:
        """Joints ``q = (ry, rx, rz, d)`` with ``fk(q) ≈ T_R_P``.

        The translation of ``M = T_R_P · T_flange⁻¹`` is projected on the axis ``a = M[:3, 2]``
        (``d = a·t``); if it is more than ``tol_mm`` off that axis the pose is unreachable
        (:class:`UnreachablePoseError`, with the distance), otherwise the returned ``q`` is the
        reachable pose with the same orientation nearest to the request.

        Choice among solutions (two Euler branches, each angle modulo 2π):

        * with ``limits``: only solutions inside the limits; if none,
          :class:`JointLimitError` naming the joint (of the solution preferred by the rules
          below) that violates its limit;
        * with ``q_ref``: the solution nearest to ``q_ref`` (Euclidean in the angles, each angle
          unwrapped to the multiple of 2π nearest to its reference);
        * otherwise the principal solution ``|rx| ≤ π/2``, angles in (-π, π] (if limits forbid
          it, the other branch, and angles shifted by 2π nearest to 0).

        Ties are broken towards the ``|rx| ≤ π/2`` branch. Gimbal singularity: see the module
        docstring (``rz`` held at ``q_ref[2]``, or 0).
        """
        T = check_pose(T_R_P, "T_R_P")
        if not (math.isfinite(tol_mm) and tol_mm >= 0.0):
            raise ValueError(f"tol_mm must be finite and >= 0, got {tol_mm!r}")
        qr = check_joints(q_ref, "q_ref") if q_ref is not None else None

        M = T @ self._T_flange_inv
        R = M[:3, :3]
        t = M[:3, 3]
        a = R[:, 2] / np.linalg.norm(R[:, 2])
        d = float(a @ t)
        dist = float(np.linalg.norm(t - d * a))
        if dist > tol_mm:
            raise UnreachablePoseError(dist, tol_mm)

        if limits is not None:
            lo, hi = limits.lower[3], limits.upper[3]
            if not lo - _LIMIT_SLACK <= d <= hi + _LIMIT_SLACK:
                raise JointLimitError("d", d, lo, hi)
            d = min(max(d, lo), hi)

        rz_hold = float(qr[2]) if qr is not None else 0.0
        branches = self._euler_branches(R, rz_hold)
        targets = (0.0, 0.0, 0.0) if qr is None else (float(qr[0]), float(qr[1]), float(qr[2]))
        inf = math.inf
        box_lo = limits.lower[:3] if limits is not None else (-inf, -inf, -inf)
        box_hi = limits.upper[:3] if limits is not None else (inf, inf, inf)

        # Without q_ref and limits: the principal branch, unshifted.
        if qr is None and limits is None:
            ry, rx, rz = branches[0]
            return np.array([ry, rx, rz, d])

        best: tuple[float, float, float] | None = None
        best_cost = math.inf
        for bi, br in enumerate(branches):
            picked = self._pick_branch(br, targets, box_lo, box_hi)
            if isinstance(picked, int):
                continue
            # without q_ref: principal branch first (within a branch, shifts nearest to 0)
            cost = float(bi) if qr is None else sum((picked[j] - targets[j]) ** 2 for j in range(3))
            if best is None or cost < best_cost - 1e-12:
                best, best_cost = picked, cost
        if best is None:
            if limits is None:  # without limits every branch is feasible
                raise RuntimeError("no IK branch, and no joint limits to blame")
            raise self._limit_error(branches, targets, qr is not None, limits)
        return np.array([best[0], best[1], best[2], d])

    @classmethod
    def _pick_branch(
        cls,
        br: tuple[float, float, float],
        targets: tuple[float, float, float],
        lo: Sequence[float],
        hi: Sequence[float],
    ) -> tuple[float, float, float] | int:
        """The branch's angles shifted into the limits nearest to ``targets``, or the index of
        the first joint that cannot be brought within its limits."""
        out: list[float] = []
        for j in range(3):
            v = cls._pick_angle(br[j], targets[j], lo[j], hi[j])
            if v is None:
                return j
            out.append(v)
        return (out[0], out[1], out[2])

    @classmethod
    def _limit_error(
        cls,
        branches: Sequence[tuple[float, float, float]],
        targets: tuple[float, float, float],
        have_ref: bool,
        limits: JointLimits,
    ) -> JointLimitError:
        """The error for the solution preferred when limits are ignored (nearest to ``q_ref``,
        else the principal branch), naming its first joint that no 2π shift brings in limits."""

        def unwrapped(br: tuple[float, float, float]) -> tuple[float, float, float]:
            if not have_ref:
                return br
            return (
                br[0] + _TWO_PI * round((targets[0] - br[0]) / _TWO_PI),
                br[1] + _TWO_PI * round((targets[1] - br[1]) / _TWO_PI),
                br[2] + _TWO_PI * round((targets[2] - br[2]) / _TWO_PI),
            )

        sols = [unwrapped(br) for br in branches]
        if have_ref:
            sols.sort(key=lambda s: sum((s[j] - targets[j]) ** 2 for j in range(3)))
        sol = sols[0]
        j = cls._pick_branch(sol, targets, limits.lower[:3], limits.upper[:3])
        if not isinstance(j, int):
            raise RuntimeError("no feasible IK solution, yet the preferred one is feasible")
        return JointLimitError(
            JOINT_NAMES[j],
            float(sol[j]),
            limits.lower[j],
            limits.upper[j],
            note=f"no IK solution within the joint limits ({len(branches)} Euler branch(es), "
            "angles modulo 360 deg)",
        )
