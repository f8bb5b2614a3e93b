"""Pose planner for the plane-rig calibration (beyond the paper; Kim III-A used n = 24 poses).

Assumptions: nominal values of the calibration (CAD ``T_P_I``, scales, O) and of the rig plane
in R (n, d) are known to within a few degrees / millimetres — enough to predict where the line
will be and how the residuals depend on the parameters.

Model: for a candidate joint set q (``T_R_P = F(θ)``, eq. 1) the plane cuts the image plane in
the line ``{I_p : n_Iᵀ I_p = c}`` with ``n_I = Xᵀ R_qᵀ n`` and ``c = d - nᵀ(R_q x + t_q)``, in px
``n_x s_x (u - O_u) + n_y s_y (v - O_v) = c`` (:func:`predict_line_px`). A candidate is usable
when

* the incidence ``acos|n_I,y|`` (beam ``y_I`` to the plane normal) is at most
  ``max_incidence_rad`` (the paper's 20°: beyond it the specular reflection fades), and
* the line crosses the field of view (|x_I| ≤ L/2 - margin, margin ≤ y_I ≤ D - margin) over at
  least ``min_length_mm``, at every depth setting it will be imaged at.

From seeded random candidates within the joint limits the planner picks n greedily, each time
the candidate that most increases ``log det(J_sᵀ J_s + εI)`` (D-optimal design) of the
column-normalised Jacobian of the point-to-plane model (``calib.probe.refine``) at the nominal
parameters. The first ``n_dual`` poses are imaged at both depth settings (eq. 3-4 needs them).
It returns the joint sets with the predicted condition number and observability verdict.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from calib.kinematics import JointLimits, TrusKinematics
from calib.probe.model import (
    FloatArray,
    LineObservation,
    ProbeCalibrationError,
    Scales,
    check_isocenter,
)
from calib.probe.observability import (
    DEFAULT_MIN_RELATIVE_SV,
    Observability,
    analyse_jacobian,
    require_observable,
)
from calib.probe.refine import PlaneModel
from calib.transforms import check_pose

__all__ = ["PosePlan", "incidence_rad", "plan_poses", "predict_line_px", "visible_length_mm"]


def incidence_rad(T_R_P: ArrayLike, T_P_I: ArrayLike, n_R: ArrayLike) -> float:
    """Angle (rad) between the beam ``y_I`` and the plane normal ``n`` (R) at pose T_R_P."""
    R = np.asarray(T_R_P)[:3, :3] @ np.asarray(T_P_I)[:3, :3]
    return float(np.arccos(min(1.0, abs(float(np.asarray(n_R) @ R[:, 1])))))


def _plane_in_image(T_R_P: FloatArray, T_P_I: FloatArray, n_R: FloatArray, d_mm: float
                    ) -> tuple[FloatArray, float]:
    T_R_I = T_R_P @ T_P_I
    n_I = T_R_I[:3, :3].T @ n_R
    c = d_mm - float(n_R @ T_R_I[:3, 3])
    return n_I, c


def predict_line_px(T_R_P: ArrayLike, T_P_I: ArrayLike, O_px: ArrayLike, scales: Scales,
                    n_R: ArrayLike, d_mm: float) -> tuple[FloatArray, FloatArray] | None:
    """The line where the plane ``nᵀp = d`` (R) cuts the image, in px: (point (2,), unit
    direction (2,) with l_u ≥ 0), the point nearest to O; None if the planes are parallel."""
    n_I, c = _plane_in_image(np.asarray(T_R_P, dtype=np.float64),
                             np.asarray(T_P_I, dtype=np.float64),
                             np.asarray(n_R, dtype=np.float64), float(d_mm))
    a = np.array([n_I[0] * scales.sx_mm_per_px, n_I[1] * scales.sy_mm_per_px])  # px normal
    na = float(np.linalg.norm(a))
    if na < 1e-9:
        return None
    O_uv = np.asarray(O_px, dtype=np.float64)
    p = O_uv + a * (c / na**2)
    ell = np.array([-a[1], a[0]]) / na
    if ell[0] < 0 or (ell[0] == 0 and ell[1] < 0):
        ell = -ell
    return p, ell


def visible_length_mm(T_R_P: ArrayLike, T_P_I: ArrayLike, n_R: ArrayLike, d_mm: float,
                      depth_mm: float, array_length_mm: float, margin_mm: float) -> float:
    """Length (mm) of the plane's line inside the field of view
    ``|x_I| ≤ L/2 - margin, margin ≤ y_I ≤ D - margin`` (0 if it misses it)."""
    n_I, c = _plane_in_image(np.asarray(T_R_P, dtype=np.float64),
                             np.asarray(T_P_I, dtype=np.float64),
                             np.asarray(n_R, dtype=np.float64), float(d_mm))
    a = n_I[:2]
    na = float(np.linalg.norm(a))
    if na < 1e-9:
        return 0.0
    p0 = a * (c / na**2)
    e = np.array([-a[1], a[0]]) / na
    lo, hi = -np.inf, np.inf
    box = ((-0.5 * array_length_mm + margin_mm, 0.5 * array_length_mm - margin_mm),
           (margin_mm, depth_mm - margin_mm))
    for k in range(2):
        b0, b1 = box[k]
        if abs(e[k]) < 1e-12:
            if not b0 <= p0[k] <= b1:
                return 0.0
            continue
        s0, s1 = sorted(((b0 - p0[k]) / e[k], (b1 - p0[k]) / e[k]))
        lo, hi = max(lo, s0), min(hi, s1)
    return float(max(0.0, hi - lo))


@dataclass(frozen=True)
class PosePlan:
    """Planned poses: q (n, 4) joints (ry, rx, rz, d) rad/mm; T_R_P (n, 4, 4);
    incidence_rad (n,); depths_mm: per pose the depth settings to image it at;
    predicted_condition: κ of the column-normalised Jacobian of the whole plan;
    observability: its analysis (names, singular values, verdict)."""

    q: FloatArray
    T_R_P: FloatArray
    incidence_rad: FloatArray
    depths_mm: tuple[tuple[float, ...], ...]
    predicted_condition: float
    observability: Observability


def plan_poses(kinematics: TrusKinematics, limits: JointLimits, T_P_I: ArrayLike,
               O_px: ArrayLike, scales: Mapping[float, Scales], n_R: ArrayLike, d_mm: float, *,
               n_poses: int = 24, depth_mm: float = 60.0, second_depth_mm: float | None = 80.0,
               n_dual: int = 4, max_incidence_rad: float = float(np.deg2rad(20.0)),
               array_length_mm: float = 55.0, margin_mm: float = 3.0,
               min_length_mm: float = 25.0, refine_scales: bool = False,
               n_candidates: int = 1500, seed: int = 0,
               min_relative_sv: float = DEFAULT_MIN_RELATIVE_SV) -> PosePlan:
    """Choose ``n_poses`` joint sets within ``limits`` that keep the incidence ≤
    ``max_incidence_rad`` and the line in view, and make every parameter observable.

    T_P_I: (4, 4) nominal (CAD) calibration; O_px (2,), scales: nominal per depth setting;
    n_R (3,) unit, d_mm: nominal plane in R. The first ``n_dual`` poses are also imaged at
    ``second_depth_mm`` (None: one depth, O not refined). Raises ProbeCalibrationError quoting
    the numbers when too few candidates are usable, UnobservableError naming the parameter
    when even the best plan leaves one free.
    """
    T_PI = check_pose(T_P_I, "T_P_I")
    O_uv = check_isocenter(O_px)
    n = np.asarray(n_R, dtype=np.float64)
    if n.shape != (3,) or abs(float(np.linalg.norm(n)) - 1.0) > 1e-6:
        raise ProbeCalibrationError(f"n_R must be a unit 3-vector, got {n_R!r}")
    if n_poses < 6:
        raise ProbeCalibrationError(f"n_poses must be at least 6, got {n_poses}")
    if not 0.0 < max_incidence_rad < np.pi / 2:
        raise ProbeCalibrationError(f"max_incidence_rad must be in (0, π/2), got "
                                    f"{max_incidence_rad!r}")
    depths = (depth_mm,) if second_depth_mm is None else (depth_mm, second_depth_mm)
    for D in depths:
        if float(D) not in scales:
            raise ProbeCalibrationError(f"no nominal scales for depth {D!r} mm; known: "
                                        f"{sorted(scales)}")
    n_dual = 0 if second_depth_mm is None else min(n_dual, n_poses)
    rng = np.random.default_rng(seed)
    lo = np.where(np.isfinite(limits.lower), limits.lower, -np.pi)
    hi = np.where(np.isfinite(limits.upper), limits.upper, np.pi)
    qs = rng.uniform(lo, hi, size=(n_candidates, 4))
    Ts, inc, dual_ok, cand = [], [], [], []
    min_depth = min(depths)
    for q in qs:
        T = kinematics.fk(q)
        a = incidence_rad(T, T_PI, n)
        if a > max_incidence_rad:
            continue
        if visible_length_mm(T, T_PI, n, d_mm, depth_mm, array_length_mm,
                             margin_mm) < min_length_mm:
            continue
        cand.append(q)
        Ts.append(T)
        inc.append(a)
        dual_ok.append(visible_length_mm(T, T_PI, n, d_mm, min_depth, array_length_mm,
                                         margin_mm) >= min_length_mm)
    if len(cand) < n_poses:
        raise ProbeCalibrationError(
            f"only {len(cand)} of {n_candidates} random joint sets keep the incidence ≤ "
            f"{np.degrees(max_incidence_rad):.1f} deg and the line in view; need {n_poses} "
            f"(widen the limits or move the rig)")

    def rows(T: FloatArray, dual: bool) -> list[LineObservation]:
        out = []
        for D in (depths if dual else (depth_mm,)):
            line = predict_line_px(T, T_PI, O_uv, scales[float(D)], n, d_mm)
            if line is None:  # visible lines are never parallel to the image
                raise ProbeCalibrationError(
                    f"planner: the plane's line at depth {float(D):g} mm is not in the image")
            out.append(LineObservation(T, (float(line[0][0]), float(line[0][1])),
                                       (float(line[1][0]), float(line[1][1])), float(D)))
        return out

    scal = {float(D): scales[float(D)] for D in depths}

    def model(obs: list[LineObservation]) -> tuple[PlaneModel, FloatArray]:
        m = PlaneModel.build(obs, T_PI[:3, :3], n, O_uv, scal, second_depth_mm is not None,
                             refine_scales, 150.0, depths)
        return m, m.seed(T_PI[:3, 3], d_mm)

    def jac(obs: list[LineObservation]) -> tuple[FloatArray, tuple[str, ...]]:
        m, th = model(obs)
        return m.jacobian(th), m.names

    # Column scales from all candidates (so rad, mm, px, mm/px weigh alike).
    all_obs = [o for k, T in enumerate(Ts) for o in rows(T, dual_ok[k])]
    J_all, names = jac(all_obs)
    col = np.linalg.norm(J_all, axis=0) / np.sqrt(len(all_obs))
    col[col == 0.0] = 1.0
    J_single = [jac(rows(T, False))[0] / col for T in Ts]
    J_dual = [jac(rows(T, True))[0] / col if dual_ok[k] else None for k, T in enumerate(Ts)]
    p = len(names)
    H = 1e-6 * np.eye(p)
    chosen: list[int] = []
    for step in range(n_poses):
        dual = step < n_dual
        idx = [k for k in range(len(Ts)) if k not in chosen and (not dual or dual_ok[k])]
        if not idx:
            raise ProbeCalibrationError("no usable candidate left for the dual-depth poses")
        stack = np.stack([H + (J_dual[k] if dual else J_single[k]).T  # type: ignore[union-attr]
                          @ (J_dual[k] if dual else J_single[k]) for k in idx])
        _, logdet = np.linalg.slogdet(stack)
        best = idx[int(np.argmax(logdet))]
        Jb = J_dual[best] if dual else J_single[best]
        if Jb is None:
            raise ProbeCalibrationError("planner: the chosen candidate has no Jacobian")
        H = H + Jb.T @ Jb
        chosen.append(best)
    obs = [o for s, k in enumerate(chosen) for o in rows(Ts[k], s < n_dual)]
    m_plan, th_plan = model(obs)
    ob = require_observable(analyse_jacobian(m_plan.jacobian(th_plan), m_plan.names,
                                             min_relative_sv,
                                             column_scales=m_plan.column_scales(th_plan)),
                            "the planned poses do not excite this parameter")
    return PosePlan(np.stack([cand[k] for k in chosen]), np.stack([Ts[k] for k in chosen]),
                    np.array([inc[k] for k in chosen]),
                    tuple(depths if s < n_dual else (depth_mm,) for s in range(n_poses)),
                    ob.condition, ob)
