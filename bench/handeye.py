"""Bench of the fixed-probe hand-eye calibration (calib.handeye) on simulated images; prints ONE
JSON object.

Run: ``uv run python bench/handeye.py [--runs N] [--seed S] [--depth D] [--online]``.

Per seeded run: the fixed TRUS probe model's image plane is placed horizontally ~120 mm above a
UR5-sized arm's base (random position ±20 mm, tilts ±5°, in-plane turn 175° ± 10°); the arm's
3 mm / 300 mm rod crosses it at 25 planned poses (calib.handeye.plan); each frame is rendered by
simulators.ultrasound (speckle, thick beam, PSF; seed per run) and the blob found by
calib.blobs.detect_blob.  The 8 parameters are identified from the first 20 poses, starting
off by ±20 mm, ±10°, ±10 % in scale; the last 5 validate (the paper's 20 + 5, IV-B).

Methods, on the same data and initial guess:

- ``gauss_newton``: calib.handeye.solve_handeye (analytic Jacobian eq. 9-14, LM damping on
  rejected steps, the paper's stop rules);
- ``scipy_lm``: the baseline, scipy.optimize.least_squares(method="lm", 2-point numeric
  Jacobian, x_scale="jac") of the same model (calib.handeye.predict), default tolerances.

With ``--online`` the report also has ``online_job``: the ``calibrate_handeye`` guidance job on
the whole simulated fixed-probe system in this process (config/sim_arm6.toml: six simulated
CiA 402 drives, the robot service's arm6 model, the guidance service and the fixed-probe world
of simulators/fixed_probe_world.py, whose probe is 3-4 mm / 2-2.5° off the nominal and whose
scales are 3 % off): per-parameter errors vs truth next to the job's σ, fit and validation
reprojection errors, the job's duration.

Errors vs the simulator's truth: position |Δᴾd_PO0| mm, orientation = angle of R_estᵀR_true
(deg), scales max |Δk/k| %; reprojection (measured − predicted, as the paper reports them) on
fit and validation poses, mean and max of the per-axis |e| in mm and of |e| in px.  Iterations:
accepted Gauss-Newton steps vs scipy's function evaluations (its Jacobian costs 8 more each).
Times are wall clock per solve.  ``paper`` quotes Vitrani & Morel's numbers for comparison.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from calib.arm6 import Arm6
from calib.blobs import detect_blob
from calib.handeye import HandEyeError, HandEyeParams, plan_poses, predict, solve_handeye, validate
from calib.transforms import homogeneous, invert_pose, rot_x, rot_y, rot_z, trans
from simulators.ultrasound import ProbeModel, UltrasoundSimulator, rod_scene

FloatArray = NDArray[np.float64]
Q_HOME = np.array([0.0, -1.6, 1.6, -1.6, -1.6, 0.0])


def _rig(rng: np.random.Generator, probe: ProbeModel, depth: float
         ) -> tuple[FloatArray, HandEyeParams, tuple[float, float, float, float]]:
    R = (rot_z(math.radians(175.0 + rng.uniform(-10, 10))) @ rot_x(math.pi)
         @ rot_x(math.radians(rng.uniform(-5, 5))) @ rot_y(math.radians(rng.uniform(-5, 5))))
    T_W_I = homogeneous(R, np.array([420.0, -60.0, 120.0]) + rng.uniform(-20, 20, 3))
    sx, sy = probe.scales(depth)
    Ou, Ov = probe.isocenter_px
    truth = HandEyeParams.from_pose(trans((Ou * sx, Ov * sy, 0.0)) @ invert_pose(T_W_I),
                                    1.0 / sx, 1.0 / sy)
    hw = 0.5 * probe.array_length_mm / sx
    region = (Ou - 0.8 * hw, Ov + 0.15 * depth / sy, Ou + 0.8 * hw, Ov + 0.85 * depth / sy)
    return T_W_I, truth, region


def _param_errors(est: HandEyeParams, truth: HandEyeParams) -> dict[str, float]:
    dR = est.R_P_0.T @ truth.R_P_0
    k_est, k_true = est.vector()[6:], truth.vector()[6:]
    return {
        "position_mm": float(np.linalg.norm(est.vector()[:3] - truth.vector()[:3])),
        "angle_deg": float(np.degrees(Rotation.from_matrix(dR).magnitude())),
        "scale_pct": float(100.0 * np.max(np.abs(k_est / k_true - 1.0))),
    }


def _reproj(params: HandEyeParams, T: FloatArray, s: FloatArray) -> dict[str, float]:
    e = validate(params, T, s)
    return {"mean_abs_mm": float(np.mean(e.mean_abs_mm)), "max_abs_mm": float(max(e.max_abs_mm)),
            "mean_px": e.mean_norm_px, "max_px": e.max_norm_px, "rms_px": e.rms_px}


def _one_run(seed: int, depth: float, arm: Arm6, probe: ProbeModel) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    T_W_I, truth, region = _rig(rng, probe, depth)
    plan = plan_poses(truth, arm, 25, region, q0=Q_HOME)
    T = plan.T_0_6
    sim = UltrasoundSimulator(rod_scene(), probe, seed=seed)
    T_W_P = T_W_I @ invert_pose(probe.T_P_I)
    meas, true = [], []
    for Ti in T:
        k = Ti[:3, 2]
        sim.scene = rod_scene(tuple(Ti[:3, 3] + arm.tip_offset_mm * k), tuple(k), 300.0, 3.0)
        img, tr = sim.render(T_W_P, depth_mm=depth)
        det = detect_blob(img)
        if det is None or tr.blob is None:
            raise HandEyeError(f"run {seed}: no blob detected")
        meas.append(det.centroid_px)
        true.append(tr.blob.centre_px)
    s = np.array(meas)
    centroid_err = np.linalg.norm(s - np.array(true), axis=1)
    d = np.concatenate([rng.choice([-1.0, 1.0], 3) * 20.0,
                        rng.choice([-1.0, 1.0], 3) * math.radians(10.0),
                        truth.vector()[6:] * 0.1 * rng.choice([-1.0, 1.0], 2)])
    p0 = HandEyeParams.from_vector(truth.vector() + d)
    fit, val = slice(0, 20), slice(20, 25)

    t0 = time.perf_counter()
    res = solve_handeye(T[fit], s[fit], p0)
    t_gn = time.perf_counter() - t0

    def fun(p: FloatArray) -> FloatArray:
        try:
            return (predict(HandEyeParams.from_vector(p), T[fit]) - s[fit]).ravel()
        except HandEyeError:
            return np.full(40, 1e6)

    t0 = time.perf_counter()
    ls = least_squares(fun, p0.vector(), method="lm", jac="2-point", x_scale="jac")
    t_ls = time.perf_counter() - t0
    p_ls = HandEyeParams.from_vector(ls.x)
    out: dict[str, Any] = {"centroid_rms_px": float(np.sqrt(np.mean(centroid_err**2)))}
    for name, est, iters, t, ok in (
            ("gauss_newton", res.params, res.iterations, t_gn, res.converged),
            ("scipy_lm", p_ls, int(ls.nfev), t_ls, bool(ls.success))):
        out[name] = {"errors": _param_errors(est, truth), "fit": _reproj(est, T[fit], s[fit]),
                     "validation": _reproj(est, T[val], s[val]), "iterations": iters,
                     "time_s": t, "converged": ok}
    out["gauss_newton"]["predicted_std"] = {
        "position_mm": float(np.linalg.norm(res.std[:3])),
        "angle_deg": float(np.degrees(np.linalg.norm(res.std[3:6]))),
        "scale_pct": float(100.0 * max(res.std[6] / truth.kx_px_per_mm,
                                       res.std[7] / truth.ky_px_per_mm))}
    out["gauss_newton"]["rejected_steps"] = res.rejected_steps
    return out


def _summ(runs: list[dict[str, Any]], path: tuple[str, ...]) -> dict[str, float]:
    vals = []
    for r in runs:
        v: Any = r
        for k in path:
            v = v[k]
        vals.append(float(v))
    a = np.array(vals)
    return {"mean": float(a.mean()), "max": float(a.max())}


def _online_job(seed: int) -> dict[str, Any]:
    """Run ``calibrate_handeye`` on the in-process simulated fixed-probe system (see above)."""
    import tempfile
    import tomllib
    from contextlib import ExitStack
    from pathlib import Path

    from client.stack import SimStack
    from config.models import RobotConfig, parse_config
    from daemon.handeye_files import HandEyeCalibration
    from protocol.client import RobotClient, call
    from protocol.keys import Keys
    from protocol.messages import (
        CalibrateHandEyeRequest,
        JobReply,
        JobRequest,
        JobsReply,
        JobState,
        RobotMode,
    )
    from protocol.results import HandEyeCalibrationResult
    from protocol.zenoh_config import ZenohSettings, open_session
    from simulators.fixed_probe_world import SimFixedProbeWorld
    from tests.ports import free_port as port

    toml = Path(__file__).resolve().parents[1] / "config" / "sim_arm6.toml"
    data = parse_config(tomllib.loads(toml.read_text()), str(toml)).model_dump(mode="python")
    tmp = Path(tempfile.mkdtemp(prefix="trusbot-bench-handeye-"))
    rp, gp = port(), port()
    data["can"]["channel"] = f"bench-handeye-{os.getpid()}"
    data["audit"]["path"] = tmp / "audit.jsonl"
    data["zenoh"]["listen"] = [f"tcp/127.0.0.1:{rp}"]
    # all in one process: heartbeats as in tests/arm6_rig.py (trusbot up runs guidance apart)
    data["drive"]["heartbeat_ms"], data["drive"]["master_timeout_ms"] = 1000, 4000
    data["guidance"]["zenoh"]["listen"] = [f"tcp/127.0.0.1:{gp}"]
    data["guidance"]["zenoh"]["connect"] = [f"tcp/127.0.0.1:{rp}"]
    data["guidance"]["storage_dir"] = tmp / "guidance"
    data["sim"]["seed"] = seed + 1
    cfg = RobotConfig.model_validate(data)
    keys, me = Keys(cfg.system.name), "bench"
    with ExitStack() as stack:
        sim = stack.enter_context(SimStack(cfg))
        world = sim.probe_world
        if not isinstance(world, SimFixedProbeWorld):
            raise RuntimeError("the arm6 configuration came up without the fixed probe")
        session = stack.enter_context(open_session(ZenohSettings(
            connect=list(cfg.zenoh.listen + cfg.guidance.zenoh.listen))))
        robot = RobotClient(session, client_id=me)
        deadline = time.monotonic() + 20.0
        while robot.state().mode is not RobotMode.DISABLED:
            if time.monotonic() > deadline:
                raise RuntimeError("the robot service did not come up")
            time.sleep(0.05)
        robot.enable()
        r = robot.home()
        robot.wait_motion(r.move_id, timeout_s=20.0)
        t0 = time.monotonic()
        job = call(session, keys.guidance_cmd("calibrate_handeye", me),
                   CalibrateHandEyeRequest(client=me, seed=seed), JobReply, 5.0).job
        job_id = job.progress.job_id
        while True:
            st = call(session, keys.guidance_cmd("jobs", me), JobRequest(job_id=job_id),
                      JobsReply, 5.0).jobs[0]
            if st.progress.state is not JobState.RUNNING:
                break
            time.sleep(0.2)
        duration = time.monotonic() - t0
        if st.progress.state is not JobState.DONE or not isinstance(
                st.result, HandEyeCalibrationResult):
            raise RuntimeError(f"calibrate_handeye {st.progress.state.value}: {st.error}")
        result = st.result
        truth = world.truth_params()
    cal = HandEyeCalibration.model_validate(result.calibration)
    est = cal.params()
    e = est.vector() - truth.vector()
    names = ("x_O0", "y_O0", "z_O0", "rx", "ry", "rz", "kx", "ky")
    per = {}
    for i, n in enumerate(names):
        std = cal.parameters[n].std
        if n in ("rx", "ry", "rz"):
            per[n + "_deg"] = {"error": math.degrees(float(e[i])),
                               "std": None if std is None else math.degrees(std)}
        else:
            per[n] = {"error": float(e[i]), "std": std}
    fit, val = cal.fit, cal.validation
    prov = result.provenance

    def summ(x: Any) -> dict[str, float]:
        return {"mean_abs_mm": float(np.mean(x.mean_abs_mm)), "max_abs_mm": max(x.max_abs_mm),
                "mean_norm_mm": x.mean_norm_mm, "max_norm_mm": x.max_norm_mm,
                "mean_px": x.mean_norm_px, "max_px": x.max_norm_px, "rms_px": x.rms_px}

    return {
        "poses": {"fit": fit.n, "validation": 0 if val is None else val.n,
                  "missed": len(prov["missed_poses"])},
        "errors": _param_errors(est, truth),
        "parameters": per,
        "fit": summ(fit),
        "validation": None if val is None else summ(val),
        "iterations": cal.iterations,
        "job_duration_s": duration,
        "depth_mm": prov["depth_mm"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--depth", type=float, default=60.0, help="depth setting, mm")
    ap.add_argument("--online", action="store_true",
                    help="also run the calibrate_handeye job on the simulated system (~40 s)")
    args = ap.parse_args()
    arm, probe = Arm6(tip_offset_mm=300.0), ProbeModel()
    runs = [_one_run(args.seed + i, args.depth, arm, probe) for i in range(args.runs)]
    report: dict[str, Any] = {
        "bench": "handeye", "runs": args.runs, "seed": args.seed, "depth_mm": args.depth,
        "poses": {"fit": 20, "validation": 5},
        "initial_guess_error": {"position_mm_each": 20.0, "angle_deg_each": 10.0,
                                "scale_pct": 10.0},
        "centroid_rms_px": _summ(runs, ("centroid_rms_px",)),
        "paper": {"fit_mean_mm": 0.6, "fit_max_mm": 1.88, "validation_max_mm": 1.50,
                  "note": "Vitrani & Morel IV-B, real images, 1.8 px/mm"},
    }
    for m in ("gauss_newton", "scipy_lm"):
        rep: dict[str, Any] = {}
        for k in ("position_mm", "angle_deg", "scale_pct"):
            rep[k] = _summ(runs, (m, "errors", k))
        for part in ("fit", "validation"):
            rep[part] = {k: _summ(runs, (m, part, k))
                         for k in ("mean_abs_mm", "max_abs_mm", "mean_px", "max_px")}
        rep["iterations"] = _summ(runs, (m, "iterations"))
        rep["time_ms"] = {k: 1e3 * v for k, v in _summ(runs, (m, "time_s")).items()}
        rep["converged_runs"] = sum(bool(r[m]["converged"]) for r in runs)
        report[m] = rep
    report["gauss_newton"]["rejected_steps"] = _summ(runs, ("gauss_newton", "rejected_steps"))
    report["gauss_newton"]["predicted_std"] = {
        k: _summ(runs, ("gauss_newton", "predicted_std", k))
        for k in ("position_mm", "angle_deg", "scale_pct")}
    if args.online:
        report["online_job"] = _online_job(args.seed)
    print(json.dumps(report))


if __name__ == "__main__":
    main()
