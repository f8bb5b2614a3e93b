"""Image isocenter O from two depth settings (Kim et al. 2013, section II-C, eq. 3-4).

Assumptions: the depth setting scales the picture about the scale-invariant point O (the centre
of the transducer array, fig. 2) and does not move the image plane; the robot does not move
between the two frames of one orientation i.

Model: at orientation i the plane's line is imaged at depth 1 (scales ``S_1``) through ``p_i1``
and at depth 2 (``S_2``) through ``p_i2``. Both are the same line in the image frame (mm), so
their distances from O along the unit normal ``m_i`` of the line *in mm* are equal:

    ``m_iᵀ S_1 (p_i1 - O) = m_iᵀ S_2 (p_i2 - O)``                                     (eq. 3)

which stacked over i = 1..n (n ≥ 2 non-parallel lines) is

    ``[ m_iᵀ (S_1 - S_2) ] O = [ m_iᵀ (S_1 p_i1 - S_2 p_i2) ]``                        (eq. 4)

solved for ``O = (u_o, v_o)`` by least squares. The paper writes eq. 3 with the *pixel* normal
``l_i⊥``; for square pixels, or when ``S_1`` and ``S_2`` share their aspect ratio,
``m_iᵀ S_k = c·s_k l_i⊥ᵀ`` and the two forms coincide. With non-square pixels (PAL 59/54) the
literal ``S_k l_i⊥`` is not normal to the mm line and biases O, so the mm normal
``m_i ∝ (S_1 l_i1)⊥`` is used here (``S_2 l_i2`` gives the same direction up to detection noise;
the two are averaged).

Unknowns: O (2,) px. Inputs: pairs of observations (same pose, two depth settings).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from calib.probe.model import (
    FloatArray,
    LineObservation,
    ProbeCalibrationError,
    Scales,
    UnobservableError,
    check_scales,
    line_direction_mm,
    pose_groups,
)

__all__ = ["IsocenterResult", "depth_pairs", "isocenter_from_depths"]


@dataclass(frozen=True)
class IsocenterResult:
    """O (2,) px; residual_rms_mm: RMS of eq. 3 (mm); n_pairs used; condition of eq. 4's matrix."""

    O_px: FloatArray
    residual_rms_mm: float
    n_pairs: int
    condition: float


def depth_pairs(observations: Sequence[LineObservation]
                ) -> list[tuple[LineObservation, LineObservation]]:
    """Pairs (same T_R_P, two different depth settings) among ``observations``.

    For a pose seen at more than two depths, each depth is paired with the first one.
    """
    pairs = []
    for g in pose_groups(observations):
        first = observations[g[0]]
        for k in g[1:]:
            if observations[k].depth_mm != first.depth_mm:
                pairs.append((first, observations[k]))
    return pairs


def isocenter_from_depths(pairs: Sequence[tuple[LineObservation, LineObservation]],
                          scales: Mapping[float, Scales],
                          min_condition_inverse: float = 1e-3) -> IsocenterResult:
    """Solve eq. 4 for O.

    pairs: (obs at depth 1, obs at depth 2) of the same robot pose, n ≥ 2 pairs with
    non-parallel lines; scales: s_x, s_y mm/px per depth setting (mm key).
    Raises ProbeCalibrationError for fewer than 2 pairs, a pair taken at one depth or at two
    poses, or UnobservableError naming O_u/O_v when all lines are (nearly) parallel.
    """
    pairs = list(pairs)
    if len(pairs) < 2:
        raise ProbeCalibrationError(
            f"isocenter (eq. 4) needs at least 2 orientations seen at two depth settings, "
            f"got {len(pairs)}")
    flat = [o for pr in pairs for o in pr]
    sc = check_scales(dict(scales), flat)
    A = np.zeros((len(pairs), 2))
    b = np.zeros(len(pairs))
    for i, (o1, o2) in enumerate(pairs):
        if not np.array_equal(o1.T_R_P, o2.T_R_P):
            raise ProbeCalibrationError(f"isocenter pair {i}: the two frames have different poses")
        if o1.depth_mm == o2.depth_mm:
            raise ProbeCalibrationError(
                f"isocenter pair {i}: both frames at depth {o1.depth_mm!r} mm")
        S1, S2 = sc[o1.depth_mm].S, sc[o2.depth_mm].S
        l1 = line_direction_mm(o1.direction_px, sc[o1.depth_mm])[:2]
        l2 = line_direction_mm(o2.direction_px, sc[o2.depth_mm])[:2]
        ell = l1 + np.sign(l1 @ l2) * l2
        m = np.array([-ell[1], ell[0]]) / np.linalg.norm(ell)  # unit normal in mm
        A[i] = m @ (S1 - S2)                                             # eq. 4, left
        b[i] = m @ (S1 @ np.asarray(o1.point_px) - S2 @ np.asarray(o2.point_px))  # eq. 4, right
    sv = np.linalg.svd(A / np.linalg.norm(A, axis=0), compute_uv=False)
    if sv[-1] < min_condition_inverse * sv[0]:
        _, _, Vt = np.linalg.svd(A / np.linalg.norm(A, axis=0))
        v = Vt[-1] / np.max(np.abs(Vt[-1]))
        names = [n for n, w in zip(("O_u", "O_v"), v, strict=True) if abs(w) > 0.3]
        raise UnobservableError(names, [w for w in v if abs(w) > 0.3], sv[-1] / sv[0],
                                "the imaged lines are (nearly) parallel; eq. 4 needs lines "
                                "of different slopes")
    O_uv, *_ = np.linalg.lstsq(A, b, rcond=None)
    r = A @ O_uv - b
    return IsocenterResult(np.asarray(O_uv, dtype=np.float64), float(np.sqrt(np.mean(r * r))),
                           len(pairs), float(sv[0] / sv[-1]))
