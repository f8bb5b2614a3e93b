"""Bench of calib.probe on the ultrasound simulator; prints ONE JSON object.

Run: ``uv run python bench/calib_probe.py [--trials N] [--poses N]``.

Per seeded trial: the plane tank, the robot base of tests/test_calib_probe.py, a pose plan
(n poses, 4 also at the 80 mm depth setting), frames rendered and lines detected
(calib.lines.detect_line), scales from the rendered scale bars. Then (a) the paper's sequential
method (II-C..E), (b) the joint robust refinement seeded by (a), (c) the same refinement with
the scales freed too (refused, and counted, when that leaves a parameter unobservable).
Errors against the simulator's truth: rotation (deg) and offset (mm) of
T_P_I, isocenter (px), scale (% of s_x at 60 mm), and the RMS error (mm) of mapping image
points over the whole 60 mm field of view (|x_I| ≤ 27.5, 0 ≤ y_I ≤ 60 mm) into P.
Times are wall-clock of the solve only (not rendering or detection), single process.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import Any

import numpy as np
from numpy.typing import NDArray

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from calib.kinematics import JointLimits, TrusKinematics
from calib.lines import detect_line
from calib.probe import (
    LineObservation,
    Scales,
    UnobservableError,
    calibrate_probe,
    calibrate_sequential,
    plan_poses,
    pose_from_Xx,
    refine_jointly,
    scales_from_scale_bars,
)
from calib.scale import detect_scale
from calib.transforms import pose_difference
from simulators.ultrasound import (
    ProbeModel,
    UltrasoundSimulator,
    make_pose,
    plane_tank_scene,
    rotation_xyz,
)

TRUTH = ProbeModel()
X0 = np.column_stack([(0.0, 0.0, 1.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)])
T_CAD = make_pose(X0, (10.0, 0.0, 30.0))
T_W_R = make_pose(np.column_stack([(0, 0, -1.0), (0, 1.0, 0), (1.0, 0, 0)])
                  @ rotation_xyz(*np.deg2rad([1.5, -2.0, 3.0])), (2.0, -3.0, 45.0))
_T_R_W = np.linalg.inv(T_W_R)
N_R = _T_R_W[:3, :3] @ np.array([0.0, 0.0, 1.0])
D_R = float(N_R @ _T_R_W[:3, 3])
NOMINAL = {D: Scales(s.sx_mm_per_px, s.sy_mm_per_px) for D, s in TRUTH.depths.items()}


def _grid_I(depth: float = 60.0) -> NDArray[np.float64]:
    x, y = np.meshgrid(np.linspace(-27.5, 27.5, 12), np.linspace(0.0, depth, 12))
    return np.stack([x.ravel(), y.ravel(), np.zeros(x.size), np.ones(x.size)], axis=1)


def errors(T_P_I: NDArray[np.float64], O_px: NDArray[np.float64], scales: dict[float, Scales]
           ) -> dict[str, float]:
    dt, da = pose_difference(T_P_I, TRUTH.T_P_I)
    s = scales[60.0]
    sx, sy = TRUTH.scales(60.0)
    # Map true image points: px (truth) → I (estimate) → P (estimate) vs the truth in P.
    g = _grid_I()
    uv = np.stack([g[:, 0] / sx + TRUTH.isocenter_px[0], g[:, 1] / sy + TRUTH.isocenter_px[1]],
                  axis=1)
    est_I = np.stack([(uv[:, 0] - O_px[0]) * s.sx_mm_per_px, (uv[:, 1] - O_px[1])
                      * s.sy_mm_per_px, np.zeros(len(uv)), np.ones(len(uv))], axis=1)
    diff = (T_P_I @ est_I.T - TRUTH.T_P_I @ g.T)[:3]
    return {"rotation_deg": float(np.degrees(da)), "offset_mm": dt,
            "isocenter_px": float(np.hypot(*(O_px - TRUTH.isocenter_px))),
            "scale_pct": 100.0 * abs(s.sx_mm_per_px / sx - 1.0),
            "image_rms_mm": float(np.sqrt(np.mean(np.sum(diff**2, axis=0))))}


def crb_image_rms(cal: Any) -> float:
    """The RMS (mm) over the image grid of the mapped points' error that the refinement's own
    covariance predicts: Σ = σ²(JᵀJ)⁻¹ (the Gauss-Newton Cramér-Rao bound at the solution for
    Gaussian residuals) propagated to P_p = X·exp(δ)·[s_x (u − O_u), s_y (v − O_v), 0] + x by
    central differences. Only rotation, offset and isocenter move image points; the plane
    parameters do not."""
    from scipy.spatial.transform import Rotation

    names = list(cal.parameter_names)
    cov = np.asarray(cal.covariance)
    T = np.asarray(cal.T_P_I)
    s = cal.scales[60.0]
    g = _grid_I()
    uv = np.stack([g[:, 0] / s.sx_mm_per_px + cal.O_px[0],
                   g[:, 1] / s.sy_mm_per_px + cal.O_px[1]], axis=1)

    def points(theta: dict[str, float]) -> NDArray[np.float64]:
        d = np.array([theta.get(f"rot_{a}_I", 0.0) for a in "xyz"])
        X = T[:3, :3] @ Rotation.from_rotvec(d).as_matrix()
        x = T[:3, 3] + np.array([theta.get(f"x_P_{a}", 0.0) for a in "xyz"])
        O_u = cal.O_px[0] + theta.get("O_u", 0.0)
        O_v = cal.O_px[1] + theta.get("O_v", 0.0)
        p_I = np.stack([(uv[:, 0] - O_u) * s.sx_mm_per_px, (uv[:, 1] - O_v) * s.sy_mm_per_px,
                        np.zeros(len(uv))], axis=1)
        return np.asarray(p_I @ X.T + x)

    movers = [n for n in names if n.startswith(("rot_", "x_P_", "O_"))]
    J = []
    for n in movers:
        h = 1e-6
        J.append((points({n: h}) - points({n: -h})) / (2 * h))
    Jm = np.stack(J, axis=-1)  # (points, 3, k)
    idx = [names.index(n) for n in movers]
    C = cov[np.ix_(idx, idx)]
    per_point = np.einsum("pak,kl,pal->p", Jm, C, Jm)  # trace of each point's covariance
    return float(np.sqrt(np.mean(per_point)))


def summary(rows: list[dict[str, float]]) -> dict[str, dict[str, float]]:
    out = {}
    for k in rows[0]:
        v = np.array([r[k] for r in rows])
        out[k] = {"rms": float(np.sqrt(np.mean(v**2))), "median": float(np.median(v)),
                  "max": float(v.max())}
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--poses", type=int, default=24)
    args = ap.parse_args()
    kin = TrusKinematics()
    lim = JointLimits.from_deg_mm((-25, 25), (-25, 25), (-30, 30), (0, 30))
    res: dict[str, list[dict[str, float]]] = {"sequential": [], "refined": [],
                                              "refined_free_scales": [], "naive_global": []}
    times: dict[str, list[float]] = {"sequential": [], "refined": [], "refined_free_scales": [],
                                     "naive_global": [], "plan": []}
    conds, sd_rot, sd_off, misses = [], [], [], 0
    crb: list[float] = []
    refused: dict[str, list[list[str]]] = {"refined": [], "refined_free_scales": []}
    for trial in range(args.trials):
        t0 = time.perf_counter()
        plan = plan_poses(kin, lim, T_CAD, (360.0, 45.0), NOMINAL, N_R, D_R,
                          n_poses=args.poses, seed=trial)
        times["plan"].append(time.perf_counter() - t0)
        conds.append(plan.predicted_condition)
        sim = UltrasoundSimulator(plane_tank_scene(), TRUTH, seed=1000 + trial)
        obs: list[LineObservation] = []
        scales: dict[float, Scales] = {}
        for T, depths in zip(plan.T_R_P, plan.depths_mm, strict=True):
            for D in depths:
                img, _ = sim.render(T_W_R @ T, depth_mm=D)
                det = detect_line(img)
                if det is None:
                    misses += 1
                    continue
                if D not in scales:
                    sd = detect_scale(img)
                    if sd is not None:
                        scales[D] = scales_from_scale_bars(sd)
                obs.append(LineObservation.from_detection(T, det, D))
        t0 = time.perf_counter()
        seq = calibrate_sequential(obs, scales, X0)
        times["sequential"].append(time.perf_counter() - t0)
        res["sequential"].append(errors(seq.T_P_I, seq.O_px, seq.scales))
        # (c) the naive global least-squares fit: all parameters at once from the CAD guess
        # (and the nominal plane), plain loss, no sequential seed, no outlier handling
        t0 = time.perf_counter()
        try:
            nv = refine_jointly(obs, X0, T_CAD[:3, 3], N_R, D_R, (360.0, 45.0), scales,
                                loss="linear", trim_outliers=False, max_stages=1)
            times["naive_global"].append(time.perf_counter() - t0)
            res["naive_global"].append(errors(pose_from_Xx(nv.X, nv.x_mm), nv.O_px, nv.scales))
        except UnobservableError as exc:
            refused.setdefault("naive_global", []).append(list(exc.parameters))
        for key, free in (("refined", False), ("refined_free_scales", True)):
            t0 = time.perf_counter()
            try:
                cal = calibrate_probe(obs, scales, X0, refine_scales=free)
            except UnobservableError as exc:
                refused[key].append(list(exc.parameters))
                continue
            times[key].append(time.perf_counter() - t0)
            res[key].append(errors(cal.T_P_I, cal.O_px, cal.scales))
            if not free:
                crb.append(crb_image_rms(cal))
                sd_rot.append(max(cal.std_devs[f"rot_{a}_I_deg"] for a in "xyz"))
                sd_off.append(float(np.sqrt(sum(cal.std_devs[f"x_P_{a}"] ** 2 for a in "xyz"))))
    out: dict[str, Any] = {
        "trials": args.trials, "poses": args.poses, "dual_depth_poses": 4,
        "detections_missed": misses,
        "refused_unobservable": refused,
        "errors": {k: summary(v) for k, v in res.items()},
        "refined_predicted": {"max_rot_std_deg_median": float(np.median(sd_rot)),
                              "offset_std_mm_median": float(np.median(sd_off))},
        "refined_image_rms_vs_crb": {
            "measured_rms_mm": float(np.sqrt(np.mean(
                [r["image_rms_mm"] ** 2 for r in res["refined"]]))),
            "crb_rms_mm": float(np.sqrt(np.mean(np.square(crb)))),
            "ratio": float(np.sqrt(np.mean([r["image_rms_mm"] ** 2 for r in res["refined"]]))
                           / np.sqrt(np.mean(np.square(crb)))),
            "goal_ratio": 1.2,
            "note": "CRB from the refinement's covariance (σ estimated from the residuals)",
        },
        "planner_condition_median": float(np.median(conds)),
        "solve_time_ms": {k: {"median": 1e3 * float(np.median(v)), "max": 1e3 * float(max(v))}
                          for k, v in times.items()},
        "note": "refined includes the sequential solve it starts from",
    }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
