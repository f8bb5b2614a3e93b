"""Joint-space straight-line trajectories with one shared time scaling (pure; no threads, no I/O).

A move from ``q_start`` to ``q_goal`` follows the straight segment
``q(s) = q_start + s · (q_goal - q_start)``, ``s ∈ [0, 1]``, with a single path parameter ``s(t)``
for all joints, so every joint starts, cruises and stops at the same instants. ``s(t)`` is a
trapezoidal profile (triangular when the cruise speed is never reached) with the largest path
speed and acceleration that respect every joint's limit:

    ``ṡ_max = min_i v_max[i] / |Δq_i|``,   ``s̈_max = min_i a_max[i] / |Δq_i|``  (over Δq_i ≠ 0)

so ``|q̇_i| = |Δq_i| ṡ ≤ v_max[i]`` and ``|q̈_i| = |Δq_i| |s̈| ≤ a_max[i]``.

:meth:`JointTrajectory.stopping` gives the stop/hold motion from any instant: it decelerates
along the same segment at ``s̈_max`` (the largest deceleration the limits allow on this path)
and holds where it comes to rest. Since the nominal profile itself brakes at ``s̈_max``, the
stop point never passes ``q_goal``.

Units are those of the joints (rad, mm) and seconds; ``v_max``/``a_max`` per joint, per second.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["JointTrajectory", "max_step_ok"]

FloatArray = NDArray[np.float64]

_EPS = float(np.finfo(np.float64).eps)


def _vector(x: ArrayLike, name: str, n: int | None = None) -> FloatArray:
    try:
        a = np.array(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected a 1-D array of numbers, got {x!r}") from exc
    if a.ndim != 1 or a.size == 0:
        raise ValueError(f"{name}: expected a non-empty 1-D array, got shape {a.shape}")
    if n is not None and a.size != n:
        raise ValueError(f"{name}: expected {n} values (one per joint), got {a.size}")
    bad = np.flatnonzero(~np.isfinite(a))
    if bad.size:
        i = int(bad[0])
        raise ValueError(f"{name}[{i}] must be finite, got {a[i]!r}")
    return a


def _limits(x: ArrayLike, name: str, n: int) -> FloatArray:
    try:
        a = np.array(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected {n} positive finite numbers, got {x!r}") from exc
    if a.shape != (n,):
        raise ValueError(f"{name}: expected {n} values (one per joint), got shape {a.shape}")
    for i in range(n):
        if not (math.isfinite(a[i]) and a[i] > 0.0):
            raise ValueError(f"{name}[{i}] (joint {i}) must be positive and finite, got {a[i]!r}")
    return a


class JointTrajectory:
    """Straight line in joint space with a shared trapezoidal time scaling ``s(t)``.

    ``JointTrajectory(q_start, q_goal, v_max, a_max)``; all four are length-n arrays, limits
    positive and finite (a ``ValueError`` names the offending joint index). ``sample(t)`` gives
    ``(q, q̇)`` at ``t`` seconds after the start; for ``t ≥ duration_s`` exactly ``q_goal`` and
    zero velocity. A zero-length move has ``duration_s == 0``.

    The profile has three phases: accelerate at ``+A`` from ``ṡ0`` to ``V`` for ``t1``, cruise at
    ``V`` for ``t2``, brake at ``-A`` to rest at ``s_end`` for ``t3 = V / A``. The braking phase is
    evaluated backwards from its end, ``s = s_end - A (T - t)² / 2``, so the end is exact.
    """

    __slots__ = (
        "_A",
        "_V",
        "_a_max",
        "_delta",
        "_path_goal",
        "_path_start",
        "_s0",
        "_s_end",
        "_sd0",
        "_t1",
        "_t2",
        "_total",
        "_v_max",
    )

    def __init__(
        self,
        q_start: ArrayLike,
        q_goal: ArrayLike,
        v_max: ArrayLike,
        a_max: ArrayLike,
    ) -> None:
        q0 = _vector(q_start, "q_start")
        q1 = _vector(q_goal, "q_goal", q0.size)
        v = _limits(v_max, "v_max", q0.size)
        a = _limits(a_max, "a_max", q0.size)
        self._path_start = q0
        self._path_goal = q1
        self._delta = q1 - q0
        self._v_max = v
        self._a_max = a
        moving = self._delta != 0.0
        absd = np.abs(self._delta[moving])
        with np.errstate(divide="ignore", over="ignore"):
            V = float(np.min(v[moving] / absd)) if absd.size else math.inf
            A = float(np.min(a[moving] / absd)) if absd.size else math.inf
        self._s0 = 0.0
        self._sd0 = 0.0
        if not (math.isfinite(V) and math.isfinite(A)):
            # zero-length (or sub-denormal) move: done at once
            self._V, self._A = 0.0, math.inf
            self._t1 = self._t2 = self._total = 0.0
            self._s_end = 1.0
            return
        if V * V / A >= 1.0:  # triangular: the cruise speed is never reached
            t1 = math.sqrt(1.0 / A)
            V = A * t1
            t2 = 0.0
        else:
            t1 = V / A
            t2 = (1.0 - V * t1) / V  # s covered by accel + brake is V²/A = V·t1
        self._V, self._A = V, A
        self._t1, self._t2 = t1, t2
        self._total = t1 + t2 + V / A
        self._s_end = 1.0

    # ------------------------------------------------------------------ properties
    @property
    def duration_s(self) -> float:
        """Time until the motion is at rest at :attr:`q_goal` (s)."""
        return self._total

    @property
    def q_start(self) -> FloatArray:
        """Joint position at ``t = 0``."""
        return self._q_at(self._s0)

    @property
    def q_goal(self) -> FloatArray:
        """Where the motion comes to rest (for a stopping trajectory, the stop point)."""
        return self._q_at(self._s_end)

    @property
    def path_start(self) -> FloatArray:
        """Start of the straight segment this motion runs along."""
        return self._path_start.copy()

    @property
    def path_goal(self) -> FloatArray:
        """End of the straight segment this motion runs along."""
        return self._path_goal.copy()

    @property
    def v_max(self) -> FloatArray:
        return self._v_max.copy()

    @property
    def a_max(self) -> FloatArray:
        return self._a_max.copy()

    @property
    def s_end(self) -> float:
        """Path parameter where the motion comes to rest (1 for a full move)."""
        return self._s_end

    # ------------------------------------------------------------------ evaluation
    def _q_at(self, s: float) -> FloatArray:
        if s >= 1.0:
            return self._path_goal.copy()
        if s <= 0.0:
            return self._path_start.copy()
        return self._path_start + s * self._delta

    def _s_sd(self, t: float) -> tuple[float, float]:
        if t >= self._total:
            return self._s_end, 0.0
        A, V = self._A, self._V
        if t < self._t1:
            s = self._s0 + self._sd0 * t + 0.5 * A * t * t
            sd = self._sd0 + A * t
        elif t < self._t1 + self._t2:
            s1 = self._s0 + self._sd0 * self._t1 + 0.5 * A * self._t1 * self._t1
            s = s1 + V * (t - self._t1)
            sd = V
        else:
            tau = self._total - t
            s = self._s_end - 0.5 * A * tau * tau
            sd = A * tau
        return min(max(s, 0.0), self._s_end), max(sd, 0.0)

    @staticmethod
    def _check_t(t: float) -> float:
        tf = float(t)
        if not math.isfinite(tf) or tf < 0.0:
            raise ValueError(f"trajectory time must be finite and >= 0 s, got {t!r}")
        return tf

    def sample(self, t: float) -> tuple[FloatArray, FloatArray]:
        """``(q, q̇)`` at ``t`` s after the start (``t ≥ 0``); at rest on :attr:`q_goal` once
        ``t ≥ duration_s``."""
        s, sd = self._s_sd(self._check_t(t))
        if s >= self._s_end and sd == 0.0:
            return self.q_goal, np.zeros_like(self._delta)
        return self._q_at(s), self._delta * sd

    def stopping(self, t: float) -> JointTrajectory:
        """The stop/hold motion from the state at ``t``: same segment, braking at the largest
        path deceleration the limits allow, at rest from then on. Its time 0 is ``t`` here."""
        s, sd = self._s_sd(self._check_t(t))
        new = object.__new__(JointTrajectory)
        new._path_start = self._path_start
        new._path_goal = self._path_goal
        new._delta = self._delta
        new._v_max = self._v_max
        new._a_max = self._a_max
        new._A = self._A
        new._t1 = 0.0
        new._t2 = 0.0
        if sd == 0.0 or not math.isfinite(self._A):
            new._V = 0.0
            new._total = 0.0
            new._s0 = new._s_end = s
            new._sd0 = 0.0
            return new
        new._V = sd
        new._sd0 = sd
        new._s0 = s
        new._total = sd / self._A
        # the nominal profile brakes at A too, so this never passes the parent's end
        s_stop = min(s + sd * sd / (2.0 * self._A), self._s_end)
        if self._s_end - s_stop <= 8.0 * _EPS:  # braking already: stop at the parent's end
            s_stop = self._s_end
        new._s_end = s_stop
        return new

    def __repr__(self) -> str:
        return (
            f"JointTrajectory(q_start={self.q_start.tolist()}, q_goal={self.q_goal.tolist()}, "
            f"duration_s={self._total:.6g})"
        )


def max_step_ok(
    q_prev: ArrayLike,
    q_next: ArrayLike,
    qd_prev: ArrayLike,
    qd_next: ArrayLike,
    dt: float,
    v_max: ArrayLike,
    a_max: ArrayLike,
    tol: float = 1e-9,
) -> bool:
    """Whether one setpoint step of ``dt`` s respects per-joint velocity and acceleration limits.

    Checked per joint, each limit relaxed by the relative margin ``tol`` plus a few ulps of the
    operands (floating-point rounding, never a real overshoot):

    * ``|q̇_prev|, |q̇_next| ≤ v_max``;
    * ``|q_next - q_prev| / dt ≤ v_max`` (mean velocity over the step);
    * ``|q̇_next - q̇_prev| / dt ≤ a_max`` (mean acceleration over the step);
    * ``|q_next - q_prev - dt (q̇_prev + q̇_next) / 2| ≤ a_max dt² / 4``: the positions are
      consistent with the velocities (the largest gap between the trapezoid rule and the true
      integral of a velocity whose slope is bounded by ``a_max``), so a position jump cannot
      hide behind smooth velocities.
    """
    qp, qn = np.asarray(q_prev, np.float64), np.asarray(q_next, np.float64)
    vp, vn = np.asarray(qd_prev, np.float64), np.asarray(qd_next, np.float64)
    vmax, amax = np.asarray(v_max, np.float64), np.asarray(a_max, np.float64)
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be positive and finite, got {dt!r}")
    arrays = (qp, qn, vp, vn, vmax, amax)
    if len({a.shape for a in arrays}) != 1:
        raise ValueError(f"shape mismatch: {[a.shape for a in arrays]}")
    if not all(np.all(np.isfinite(a)) for a in arrays):
        return False
    k = 1.0 + tol
    slack_q = 16.0 * _EPS * np.maximum(np.maximum(np.abs(qp), np.abs(qn)), 1.0)
    slack_v = 16.0 * _EPS * np.maximum(np.maximum(np.abs(vp), np.abs(vn)), 1.0)
    dq = qn - qp
    ok = (
        np.all(np.abs(vp) <= vmax * k + slack_v)
        and np.all(np.abs(vn) <= vmax * k + slack_v)
        and np.all(np.abs(dq) <= vmax * dt * k + slack_q)
        and np.all(np.abs(vn - vp) <= amax * dt * k + slack_v)
        and np.all(
            np.abs(dq - 0.5 * dt * (vp + vn)) <= 0.25 * amax * dt * dt * k + slack_q + dt * slack_v
        )
    )
    return bool(ok)
