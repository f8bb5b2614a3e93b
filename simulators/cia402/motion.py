"""Motion laws of the simulated drive: profile generator, stop ramps and the motor follower.

Pure functions of floats, no state: position in counts, velocity in counts/s, acceleration in
counts/s², time step ``dt_s`` in seconds. Integration is trapezoidal in velocity
(``x += (v_old + v_new) / 2 · dt``), so a profile respects its acceleration limit exactly and
its velocity limit to floating-point precision.

Model
-----
Demand (what the drive's trajectory generator asks for, object 0x6062) and motor (what the
encoder measures) are kept apart:

* ``profile_step`` — time-optimal trapezoid towards a fixed target (profile position, homing):
  accelerate with ``acc`` up to ``v_max``, brake with ``dec`` so as to stop on the target.
* ``stop_step`` / ``velocity_step`` — ramp the velocity to 0 (quick stop, halt, fault reaction) or
  to a set velocity (homing searches).
* ``follow_step`` — the servo: a second-order follower of a reference ``r`` with velocity feed
  forward ``v_r``: commanded velocity ``v_r + sign(e)·min(kp·|e|, v_brake)`` with ``e = r − x``,
  clipped to ``±v_max``, reached with acceleration at most ``a_max``. ``v_brake`` is the
  discrete-time braking speed (≈ ``sqrt(2·a_max·|e|)``), so a step in ``r`` does not overshoot;
  ``kp`` (1/s) sets the stiffness near the reference.
"""

from __future__ import annotations

import math

#: Below this distance (counts) a profile is considered on target.
EPS_COUNTS = 1e-6


def _clip(value: float, low: float, high: float) -> float:
    return low if value < low else high if value > high else value


def profile_step(
    pos: float, vel: float, target: float, v_max: float, acc: float, dec: float, dt_s: float
) -> tuple[float, float, bool]:
    """One step of a trapezoidal profile towards ``target``; returns (pos, vel, done).

    ``v_max``, ``acc`` and ``dec`` must be > 0. A start velocity away from the target or above
    ``v_max`` is first braked with ``dec``.
    """
    if v_max <= 0 or acc <= 0 or dec <= 0 or dt_s <= 0:
        raise ValueError(
            f"profile needs v_max, acc, dec, dt > 0, got {v_max}, {acc}, {dec}, {dt_s}"
        )
    dist = target - pos
    if abs(dist) <= EPS_COUNTS and abs(vel) <= dec * dt_s:
        return target, 0.0, True
    direction = 1.0 if dist > 0 else -1.0
    v_along = vel * direction  # > 0 when moving towards the target
    remaining = abs(dist)
    if v_along < 0:
        new_along = min(0.0, v_along + dec * dt_s)
    elif v_along * v_along / (2.0 * dec) >= remaining:
        # Braking: the deceleration that stops exactly on the target (≈ dec, never less).
        a_req = v_along * v_along / (2.0 * remaining)
        new_along = max(0.0, v_along - a_req * dt_s)
    elif v_along > v_max:
        new_along = max(v_max, v_along - dec * dt_s)
    else:
        new_along = min(v_max, v_along + acc * dt_s, math.sqrt(2.0 * dec * remaining))
        new_along = max(new_along, v_along - dec * dt_s)
    step = 0.5 * (v_along + new_along) * dt_s
    if step >= remaining or (remaining - step <= EPS_COUNTS and new_along <= dec * dt_s):
        return target, 0.0, True
    return pos + direction * step, direction * new_along, False


def stop_step(pos: float, vel: float, dec: float, dt_s: float) -> tuple[float, float, bool]:
    """Brake to standstill with ``dec``; returns (pos, vel, stopped)."""
    if dec <= 0:
        raise ValueError(f"deceleration must be > 0, got {dec}")
    if vel == 0.0:
        return pos, 0.0, True
    dv = min(abs(vel), dec * dt_s)
    new = vel - math.copysign(dv, vel)
    return pos + 0.5 * (vel + new) * dt_s, new, new == 0.0


def velocity_step(
    pos: float, vel: float, v_target: float, acc: float, dt_s: float
) -> tuple[float, float]:
    """Ramp the velocity towards ``v_target`` with ``acc``; returns (pos, vel)."""
    if acc <= 0:
        raise ValueError(f"acceleration must be > 0, got {acc}")
    new = vel + _clip(v_target - vel, -acc * dt_s, acc * dt_s)
    return pos + 0.5 * (vel + new) * dt_s, new


def follow_step(
    pos: float,
    vel: float,
    ref: float,
    ref_vel: float,
    v_max: float,
    a_max: float,
    kp_per_s: float,
    dt_s: float,
) -> tuple[float, float]:
    """One step of the velocity- and acceleration-limited servo following ``ref``.

    Returns the new (pos, vel). ``v_max`` and ``a_max`` must be > 0; ``kp_per_s·dt_s`` should be
    below 1 for a well-damped approach.
    """
    if v_max <= 0 or a_max <= 0:
        raise ValueError(f"follower needs v_max, a_max > 0, got {v_max}, {a_max}")
    err = ref - pos
    mag = abs(err)
    # Largest speed towards the reference from which braking with a_max still stops on it,
    # counting the distance covered during this step: v'² ≤ 2·a·(|e| − (v + v')/2·dt).
    half = 0.5 * a_max * dt_s
    v_towards = math.copysign(vel, err) if err else 0.0
    v_brake = math.sqrt(half * half + max(0.0, 2.0 * a_max * mag - 2.0 * half * v_towards)) - half
    v_cmd = ref_vel + math.copysign(min(kp_per_s * mag, v_brake), err)
    v_cmd = _clip(v_cmd, -v_max, v_max)
    new = vel + _clip(v_cmd - vel, -a_max * dt_s, a_max * dt_s)
    return pos + 0.5 * (vel + new) * dt_s, new
