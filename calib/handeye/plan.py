"""Instrument poses for the hand-eye identification (Vitrani & Morel, III-A and IV-B).

The paper places the system "in n configurations" (20 for the fit, 5 for validation) without
saying how they were chosen.  What the model needs (see :mod:`calib.handeye.model`):

* crossings M spread over the image, so that ``k_x``, ``k_y`` (eq. 12: columns ``x_M``, ``y_M``)
  and the in-plane rotation ``r_z`` separate from the translation;
* varied instrument directions: with all lines parallel, translating the base along their
  common direction moves each line onto itself and ``J_p`` loses rank (the out-of-plane
  position becomes unobservable); tilts about different axes also separate ``r_x``, ``r_y``.

Plan: image points from a 2-D Halton sequence over ``region_px`` (low-discrepancy, so any
prefix of the plan is itself well spread); directions tilted from ``approach_P`` by angles
spread over ``[tilt_min, tilt_max]`` with golden-angle azimuths; spin about the instrument
varied.  Each candidate goes through :func:`calib.handeye.solve.reach` with the nominal
parameters (the robot's belief of where the probe is); unreachable candidates are skipped.
The plan's ``J_p`` at the nominal parameters must have full rank (else
:class:`~calib.handeye.errors.UnobservableError`), and its condition number is reported.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from calib.arm6 import Arm6, Arm6Error
from calib.handeye.errors import HandEyeError
from calib.handeye.model import HandEyeParams, jacobian
from calib.handeye.solve import check_observability, reach

__all__ = ["HandEyePlan", "PlannedPose", "halton", "plan_poses"]

FloatArray = NDArray[np.float64]

_GOLDEN = math.pi * (3.0 - math.sqrt(5.0))


def halton(n: int, base: int, skip: int = 0) -> FloatArray:
    """Radical-inverse (van der Corput) sequence in ``base``: n values in [0, 1)."""
    out = np.empty(n)
    for i in range(n):
        k, f, x = i + 1 + skip, 1.0, 0.0
        while k > 0:
            f /= base
            x += f * (k % base)
            k //= base
        out[i] = x
    return out


@dataclass(frozen=True)
class PlannedPose:
    """One configuration: joints q (6,) rad, ``T_0_6`` (4x4, mm), the intended crossing
    ``target_px`` (u, v) px and instrument direction ``axis_P`` (3,) in ``F_P`` (nominal)."""

    q: FloatArray
    T_0_6: FloatArray
    target_px: tuple[float, float]
    axis_P: tuple[float, float, float]


@dataclass(frozen=True)
class HandEyePlan:
    """Planned poses, the candidates skipped as unreachable, and the column-scaled condition
    number of ``J_p`` at the nominal parameters."""

    poses: tuple[PlannedPose, ...]
    skipped: int
    condition_number: float

    @property
    def T_0_6(self) -> FloatArray:
        """All poses stacked (n, 4, 4)."""
        return np.stack([p.T_0_6 for p in self.poses])


def _tilted(approach: FloatArray, tilt: float, azimuth: float) -> FloatArray:
    a = approach / np.linalg.norm(approach)
    ref = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(a, ref)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    return (math.cos(tilt) * a + math.sin(tilt) * (math.cos(azimuth) * e1
                                                     + math.sin(azimuth) * e2))


def plan_poses(nominal: HandEyeParams, arm: Arm6, n: int, region_px: tuple[float, float,
               float, float], *, approach_P: ArrayLike = (0.0, 0.0, 1.0),
               tilt_range_rad: tuple[float, float] = (math.radians(10.0), math.radians(35.0)),
               tip_beyond_mm: float = 20.0, spin_range_rad: float = math.radians(60.0),
               q0: ArrayLike | None = None, skip: int = 0, max_candidates: int | None = None
               ) -> HandEyePlan:
    """Plan ``n`` reachable poses crossing Π at well-spread points with varied directions.

    nominal: the parameters believed before calibration; arm: the robot (tip offset included);
    region_px: ``(u0, v0, u1, v1)`` px, the usable part of the image (inside the field of view,
    away from its edges); approach_P: the mean instrument direction in ``F_P`` (must cross Π);
    tilt_range_rad: tilt of each direction from it; tip_beyond_mm: the tip passes M by this
    much (the blob must not be the rod's end); spin_range_rad: spin about the instrument is
    drawn in ±this; q0: IK start for the first pose (later ones start from the previous
    solution); skip: offset into the low-discrepancy sequences (a second, disjoint plan, e.g.
    validation poses, uses ``skip = n`` of the first); max_candidates: give up after this many
    (default 5n) with :class:`HandEyeError`.
    """
    if n < 1:
        raise HandEyeError(f"n must be >= 1, got {n}")
    u0, v0, u1, v1 = (float(x) for x in region_px)
    if not (u1 > u0 and v1 > v0):
        raise HandEyeError(f"region_px must be (u0, v0, u1, v1) with u1 > u0, v1 > v0, got "
                           f"{region_px!r}")
    lo, hi = tilt_range_rad
    if not 0.0 <= lo <= hi < math.pi / 2:
        raise HandEyeError(f"tilt_range_rad must satisfy 0 <= lo <= hi < pi/2, got "
                           f"{tilt_range_rad!r}")
    approach = np.asarray(approach_P, dtype=np.float64).reshape(3)
    limit = max_candidates if max_candidates is not None else 5 * n
    cand = limit + skip
    hu, hv, ht, hs = (halton(cand, b)[skip:] for b in (2, 3, 5, 7))
    poses: list[PlannedPose] = []
    skipped = 0
    q_prev = None if q0 is None else np.asarray(q0, dtype=np.float64)
    for i in range(limit):
        if len(poses) == n:
            break
        target = (u0 + hu[i] * (u1 - u0), v0 + hv[i] * (v1 - v0))
        tilt = lo + ht[i] * (hi - lo)
        axis = _tilted(approach, tilt, (i + skip) * _GOLDEN)
        spin = (2.0 * hs[i] - 1.0) * spin_range_rad
        try:
            q = reach(nominal, arm, target, axis, tip_beyond_mm=tip_beyond_mm, spin_rad=spin,
                      q0=q_prev, seed=i + skip)
        except Arm6Error:
            skipped += 1
            continue
        q_prev = q
        poses.append(PlannedPose(q, arm.fk(q), (float(target[0]), float(target[1])),
                                 (float(axis[0]), float(axis[1]), float(axis[2]))))
    if len(poses) < n:
        raise HandEyeError(f"only {len(poses)} of {n} poses reachable after {limit} "
                           f"candidates ({skipped} unreachable); move the robot or the probe, "
                           f"or widen region_px / tilt_range_rad")
    T = np.stack([p.T_0_6 for p in poses])
    cond = math.inf
    if n >= 4:
        cond = check_observability(jacobian(nominal, T), detail="planned poses")
    return HandEyePlan(tuple(poses), skipped, cond)
