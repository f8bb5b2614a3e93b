"""Seeded calibration cases for the quality gates, run offline (no robot, no network) through
the SAME steps as the guidance jobs: the simulated frames a job would grab, the same detectors,
solvers and gates (calib.gates with the bounds of the embedded configurations), and the same
refusals. Used by tests/test_gates.py (a few seeds) and bench/gates.py (many).

Each case is good (the right phantom, sound data: it must be accepted), a wrong scene (another
phantom, or none, in the tank) or a corrupted observation set (what a real system suffers: a
bent guide bracket, a wrongly cut stylet, a probe calibration that no longer holds, a homing
error, frames paired with the previous pose, a misread scale bar, a rig or probe that moved
half way): those must be refused. An :class:`Outcome` says whether it was refused, why (the
gates' failure lines or the job's error) and how far the result is from the simulator's truth.

Offline stand-ins for the job's moves: the simulator renders at the planned joints (the robot's
true pose) and the pose the job would pair with the frame is the forward kinematics of the
measured joints (the same, but for the corruptions that change it).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calib.blobs import detect_blob
from calib.gates import GateReport, needle_guide_gates, probe_gates, stylet_in_view
from calib.handeye import HandEyeError, UnobservableError, plan_poses
from calib.kinematics import JointLimits, TrusKinematics
from calib.lines import detect_line
from calib.needle import NeedleSegmentationError, calibrate_needle_guide
from calib.probe import (
    LineObservation,
    ProbeCalibrationError,
    Scales,
    calibrate_probe,
    scales_from_scale_bars,
)
from calib.probe import plan_poses as plan_probe_poses
from calib.probe.model import pose_groups
from calib.reconstruct import SliceCalibration, reconstruct, sector_mask
from calib.scale import detect_scale
from calib.transforms import invert_pose, pose_difference, rot_x, rot_y, trans
from config.kinematics import arm6_from_config
from config.models import RobotConfig, default_sim_config, parse_config
from daemon.guidance.gates import needle_bounds, probe_bounds, voxel_size_mm
from daemon.guidance.handeye_job import handeye_report, nominal_params, region_px
from daemon.guidance.probe_job import cad_T_P_I, nominal_scales
from daemon.handeye_files import (
    HandEyeObservations,
    InitialGuess,
    Instrument,
    Measurement,
    solve_observations,
)
from protocol.errors import TrusbotError
from simulators.fixed_probe_world import SimFixedProbeWorld, fixed_probe_world_from_config
from simulators.probe_world import SimProbeWorld
from simulators.ultrasound import PlaneRig, Scene, plane_tank_scene
from simulators.ultrasound.phantoms import ScatterBox, Tube
from simulators.ultrasound.probe import make_pose

FloatArray = NDArray[np.float64]

TRUS = default_sim_config()
ARM6_TOML = Path(__file__).resolve().parents[1] / "config" / "sim_arm6.toml"
ARM6 = parse_config(tomllib.loads(ARM6_TOML.read_text()), str(ARM6_TOML))


@dataclass
class Outcome:
    """One case: which calibration, its name, whether it is bad (must be refused), the
    verdict, the reasons (failure lines or the job's refusal) and errors vs the truth."""

    calibration: str
    case: str
    seed: int
    bad: bool
    refused: bool
    reasons: list[str] = field(default_factory=list)
    errors: dict[str, float] = field(default_factory=dict)
    report: GateReport | None = None


def _refusal(cal: str, case: str, seed: int, bad: bool, why: str) -> Outcome:
    return Outcome(cal, case, seed, bad, True, [why])


def _gated(cal: str, case: str, seed: int, bad: bool, report: GateReport,
           errors: dict[str, float]) -> Outcome:
    return Outcome(cal, case, seed, bad, not report.passed, report.failure_lines(), errors,
                   report)


# --------------------------------------------------------------------------- needle guide
NEEDLE_GOOD_POSES: tuple[tuple[float, float, float, float], ...] = (
    (0.0, 0.0, 0.0, 0.0), (5.0, -3.0, 10.0, 10.0), (-4.0, 4.0, -15.0, 20.0))
"""Insertion poses (ry, rx, rz deg, d mm) of the good needle cases."""

NEEDLE_WRONG_SCENES = ("plane", "gelatin", "grid", "water")
NEEDLE_CORRUPTIONS = ("bent_guide", "short_stylet", "probe_calibration_rotated",
                      "probe_calibration_offset", "stylet_moved_mid_scan")


def _q(deg_mm: tuple[float, float, float, float]) -> FloatArray:
    return np.array([math.radians(deg_mm[0]), math.radians(deg_mm[1]),
                     math.radians(deg_mm[2]), deg_mm[3]])


def _stylet_scene(w: SimProbeWorld, length_mm: float, shift_mm: FloatArray | None = None
                  ) -> Scene:
    """The stylet implanted through the TRUE guide at the probe's current true pose, of any
    length, optionally shifted (mm, in W)."""
    T_W_P = w.true_T_W_P()
    g_W = T_W_P[:3, :3] @ w.true_guide_g_P
    tip = (T_W_P @ np.append(w.true_guide_q_P, 1.0))[:3]
    if shift_mm is not None:
        tip = tip + shift_mm
    p0 = tip - length_mm * g_W
    t3: Callable[[FloatArray], tuple[float, float, float]] = lambda a: (  # noqa: E731
        float(a[0]), float(a[1]), float(a[2]))
    return Scene([ScatterBox(make_pose(np.eye(3), t3(p0)), (60.0, 60.0, 60.0), 0.05),
                  Tube(t3(p0), t3(tip), 0.42, 1.0, "stylet", "stylet")],
                 attenuation_db_per_mm=0.05)


def needle_case(case: str, seed: int, config: RobotConfig = TRUS) -> Outcome:
    """One needle-guide calibration (the calibrate_needle job offline): the start frame's
    stylet check, a rotary scan ±15° in 1° steps at 0.5 mm voxels, the fit, the gates."""
    kin = TrusKinematics()
    w = SimProbeWorld(kin, scene="plane", seed=seed)
    bad = case != "good"
    pose = NEEDLE_GOOD_POSES[seed % len(NEEDLE_GOOD_POSES)]
    q_ins = _q(pose)
    w.set_true_joints(q_ins)
    pm = w.probe
    T_P_I = pm.T_P_I.copy()
    if case == "bent_guide":  # the bracket bent 12° in the image plane
        a = math.atan2(0.25, 1.0) + math.radians(12.0)
        w.true_guide_g_P = np.array([math.sin(a), 0.0, math.cos(a)])
    if case in ("plane", "gelatin", "grid"):
        w.set_scene(case)
    elif case == "water":
        w.sim.scene = Scene([])
    elif case == "short_stylet":  # a 17 mm segment cut for a 25 mm method
        w.sim.scene = _stylet_scene(w, 17.0)
    else:
        w.set_scene("stylet")
    if case == "probe_calibration_rotated":  # the probe turned 10° in its holder since
        T_P_I = T_P_I @ make_pose(rot_x(math.radians(10.0)), (0.0, 0.0, 0.0))
    if case == "probe_calibration_offset":  # ... or slid 8 mm
        T_P_I = trans((8.0, 0.0, 0.0)) @ T_P_I
    D = w.depth_mm
    sx, sy = pm.scales(D)
    mask = sector_mask((pm.height_px, pm.width_px), pm.isocenter_px, sx, sy,
                       0.5 * pm.array_length_mm, D)
    cal = SliceCalibration(T_P_I, sx, sy, pm.isocenter_px, mask, "case")
    T_ins = kin.fk(q_ins)
    img0 = w.sim.render(w.T_W_R @ T_ins, depth_mm=D)[0]
    nc = config.guidance.needle_guide_cad
    view = stylet_in_view(img0, sx, sy, mask, nc.stylet_length_mm,
                          config.guidance.gates.needle.stylet_view_window)
    if not view.check.ok:
        return _refusal("needle", case, seed, bad, f"start frame: {view.seen}")
    steps = np.arange(-15.0, 15.5, 1.0)
    frames, poses = [], []
    for k, a in enumerate(steps):
        if case == "stylet_moved_mid_scan" and k == len(steps) // 2:
            # the gelatin pushed 3 mm along the needle half way (the probe pressed on it)
            T0 = w.T_W_R @ T_ins
            w.set_true_joints(q_ins)
            w.sim.scene = _stylet_scene(w, 25.0, 3.0 * (T0[:3, :3] @ w.true_guide_g_P))
        q = q_ins + np.array([0.0, 0.0, math.radians(float(a)), 0.0])
        T = kin.fk(q)
        frames.append(w.sim.render(w.T_W_R @ T, depth_mm=D)[0])
        poses.append(T)
    vol = reconstruct(frames, poses, cal, spacing_mm=0.5)
    try:
        guide, fit = calibrate_needle_guide(vol, T_ins)
    except NeedleSegmentationError as exc:
        return _refusal("needle", case, seed, bad, f"no stylet found in the scan: {exc}")
    report = GateReport.of("needle guide", [view.check]).merged(
        needle_guide_gates(fit, guide, voxel_size_mm(vol.spacing_mm), needle_bounds(config)))
    errors = {"angle_deg": math.degrees(math.acos(min(1.0, float(guide.g_P @ w.true_guide_g_P)))),
              "q_mm": float(np.linalg.norm(guide.q_P - w.true_guide_q_P))}
    return _gated("needle", case, seed, bad, report, errors)


# --------------------------------------------------------------------------- probe
PROBE_WRONG_SCENES = ("stylet", "gelatin", "grid", "water")
PROBE_CORRUPTIONS = ("homing_error", "pose_lag", "scale_misread", "rig_slipped",
                     "loose_coupling")


def _limits(config: RobotConfig) -> JointLimits:
    ws = config.guidance.calibration_workspace
    return JointLimits.from_deg_mm(ws.ry_deg, ws.rx_deg, ws.rz_deg, ws.d_mm)


def probe_case(case: str, seed: int, n_poses: int = 16, config: RobotConfig = TRUS) -> Outcome:
    """One probe calibration (the calibrate_probe job offline): scales from the scale bars, the
    plane prior from the start frame, the pose plan, a line per frame, the solve, the gates."""
    kin = TrusKinematics()
    w = SimProbeWorld(kin, scene="plane", seed=seed)
    bad = case != "good"
    if case in ("stylet", "gelatin", "grid"):
        w.set_scene(case)
    elif case == "water":
        w.sim.scene = Scene([])
    cad = config.guidance.probe_cad
    T_cad = cad_T_P_I(cad)
    depth, second = 60.0, 80.0

    def render(q: FloatArray, D: float) -> NDArray[np.uint8]:
        w.set_true_joints(q)
        return w.sim.render(w.T_W_R @ kin.fk(q), depth_mm=D)[0]

    scales: dict[float, Scales] = {}
    for D in (depth, second):
        sd = detect_scale(render(np.zeros(4), D))
        scales[D] = scales_from_scale_bars(sd) if sd is not None else nominal_scales(cad, D)
    if case == "scale_misread":  # the scale bars read 10 % long (a wrong depth preset)
        scales = {D: Scales(1.1 * s.sx_mm_per_px, 1.1 * s.sy_mm_per_px)
                  for D, s in scales.items()}
    det = detect_line(render(np.zeros(4), depth))
    if det is None:
        return _refusal("probe", case, seed, bad, "no plane line in view at the start pose")
    s = scales[depth]
    u, v = det.point_px
    p_I = np.array([(u - cad.isocenter_px[0]) * s.sx_mm_per_px,
                    (v - cad.isocenter_px[1]) * s.sy_mm_per_px, 0.0, 1.0])
    T_R_I = kin.fk(np.zeros(4)) @ T_cad
    n_R = -T_R_I[:3, 1]
    try:
        plan = plan_probe_poses(kin, _limits(config), T_cad, cad.isocenter_px, scales, n_R,
                                float(n_R @ (T_R_I @ p_I)[:3]), n_poses=n_poses,
                                depth_mm=depth, second_depth_mm=second, n_dual=4,
                                max_incidence_rad=math.radians(20.0), seed=seed)
    except ProbeCalibrationError as exc:
        return _refusal("probe", case, seed, bad, f"pose planning failed: {exc}")
    if case == "rig_slipped":
        plane: PlaneRig = w.sim.scene.phantoms[0]  # type: ignore[assignment]
        nrm = np.asarray(plane.normal_W, dtype=np.float64)
        t = np.cross(nrm, [0.0, 1.0, 0.0])
        t /= np.linalg.norm(t)
        moved = PlaneRig(point_W=tuple(np.asarray(plane.point_W) + 4.0 * nrm),
                         normal_W=tuple(nrm * math.cos(math.radians(3.0))
                                        + t * math.sin(math.radians(3.0))))
    obs: list[LineObservation] = []
    prev = np.zeros(4)
    rng = np.random.default_rng(seed)
    for i, (q, depths) in enumerate(zip(plan.q, plan.depths_mm, strict=True)):
        qq = np.asarray(q, dtype=np.float64)
        if case == "rig_slipped" and i == len(plan.q) // 2:
            w.sim.scene = plane_tank_scene(moved)
        slip = np.concatenate([rng.normal(0.0, math.radians(1.0), 2), [0.0, 0.0]])
        for Dk in depths:
            d = detect_line(render(qq, Dk))
            if d is None:
                continue
            q_meas = qq
            if case == "homing_error":  # rx homed 2° off: the measured joints lie
                q_meas = qq + np.array([0.0, math.radians(2.0), 0.0, 0.0])
            if case == "pose_lag":  # each frame paired with the previous pose's state
                q_meas = prev
            if case == "loose_coupling":  # ry, rx slip by ~1° at every pose (σ)
                q_meas = qq + slip
            obs.append(LineObservation.from_detection(kin.fk(q_meas), d, Dk))
        prev = qq
    g, seen = config.guidance.gates.probe, len(pose_groups(obs))
    if seen < 3 or seen < g.min_poses_kept or seen < g.min_kept_fraction * len(plan.q):
        return _refusal("probe", case, seed, bad,
                        f"only {seen} of {len(plan.q)} poses showed a line")
    try:
        cal = calibrate_probe(obs, scales, T_cad[:3, :3], None)
    except ProbeCalibrationError as exc:
        return _refusal("probe", case, seed, bad, f"calibration failed: {exc}")
    report = probe_gates(cal, obs, len(plan.q), T_cad, cad.isocenter_px,
                         {D: nominal_scales(cad, D) for D in scales}, probe_bounds(config))
    dt, dr = pose_difference(cal.T_P_I, w.probe.T_P_I)
    return _gated("probe", case, seed, bad, report,
                  {"offset_mm": dt, "rotation_deg": math.degrees(dr),
                   "isocenter_px": float(np.hypot(*(cal.O_px - w.probe.isocenter_px)))})


# --------------------------------------------------------------------------- hand-eye
HANDEYE_WRONG_SCENES = ("no_instrument",)
HANDEYE_CORRUPTIONS = ("probe_bumped", "homing_error", "false_blobs", "depth_mismatch")


def handeye_case(case: str, seed: int, config: RobotConfig = ARM6) -> Outcome:
    """One hand-eye calibration (the calibrate_handeye job offline): the plan from the nominal
    pose, a blob per frame, the solve from the nominal p_init, the gates."""
    h = config.guidance.handeye
    data = config.model_dump(mode="python")
    data["sim"]["seed"] = seed  # the speckle
    world: SimFixedProbeWorld = fixed_probe_world_from_config(RobotConfig.model_validate(data))
    arm = arm6_from_config(config)
    bad = case != "good"
    depth = float(config.guidance.grabber.depth_mm)
    if case == "depth_mismatch":  # the scanner left at 60 mm while the job assumes 80
        world.depth_mm = 60.0
    nominal = nominal_params(config, depth)
    q0 = np.array([j.home_position * j.to_internal for j in config.joints])
    try:
        plan = plan_poses(nominal, arm, h.n_fit + h.n_validation, region_px(config, depth),
                          approach_P=h.approach_in_I,
                          tilt_range_rad=(math.radians(h.tilt_deg[0]),
                                          math.radians(h.tilt_deg[1])),
                          tip_beyond_mm=h.tip_beyond_mm, spin_range_rad=math.radians(h.spin_deg),
                          q0=q0, skip=seed)
    except (UnobservableError, HandEyeError) as exc:
        return _refusal("handeye", case, seed, bad, f"pose planning failed: {exc}")
    rng = np.random.default_rng(seed)
    meas: list[Measurement] = []
    T_W_P0 = world.T_W_P.copy()
    for i, pose in enumerate(plan.poses):
        q = np.asarray(pose.q, dtype=np.float64)
        if case == "probe_bumped" and i == h.n_fit // 2:  # knocked 3 mm / 2° half way
            world.T_W_P = T_W_P0 @ make_pose(rot_y(math.radians(2.0)), (3.0, 0.0, 0.0))
        world.set_true_joints(q)
        if case == "no_instrument":  # the rod not mounted, or out of the water
            world.sim.scene = Scene([])
            img = world.sim.render(world.T_W_P, depth_mm=world.depth_mm,
                                   gain_db=world.gain_db)[0]
        else:
            img = world.render(0.0)[0]
        det = detect_blob(img)
        if det is None:
            continue
        c = [float(det.centroid_px[0]), float(det.centroid_px[1])]
        if case == "false_blobs" and rng.random() < 0.3:  # a bright speck taken for the rod
            c = [float(rng.uniform(100, 620)), float(rng.uniform(80, 500))]
        q_meas = q + (np.array([0.0, math.radians(2.0), 0, 0, 0, 0]) if case == "homing_error"
                      else 0.0)
        meas.append(Measurement(T_0_6=arm.fk(q_meas).tolist(), centroid_px=c,
                                validation=i >= h.n_fit))
    n_fit_ok = sum(not m.validation for m in meas)
    if n_fit_ok < 5:
        return _refusal("handeye", case, seed, bad,
                        f"only {n_fit_ok} of {h.n_fit} fit poses showed the instrument")
    doc = HandEyeObservations(
        measurements=meas,
        initial_guess=InitialGuess(position_mm=list(nominal.d_PO0_mm),
                                   euler_xyz_deg=[math.degrees(a) for a in nominal.r_xyz_rad],
                                   kx_px_per_mm=nominal.kx_px_per_mm,
                                   ky_px_per_mm=nominal.ky_px_per_mm),
        instrument=Instrument(tip_offset_mm=config.kinematics.tip_offset_mm),
        arm=config.kinematics.arm, sigma_px=None)
    try:
        cal: dict[str, Any] = solve_observations(doc)
    except TrusbotError as exc:
        return _refusal("handeye", case, seed, bad, f"solve failed: {exc.message}")
    report = handeye_report(config, cal, nominal, h.n_fit, h.n_validation)
    from daemon.handeye_files import HandEyeCalibration

    est = HandEyeCalibration.model_validate(cal).params()
    truth = world.truth_params(depth)
    T_e, T_t = invert_pose(est.T_P_0), invert_pose(truth.T_P_0)
    dt, dr = pose_difference(T_e, T_t)
    return _gated("handeye", case, seed, bad, report,
                  {"position_mm": dt, "rotation_deg": math.degrees(dr),
                   "scale_pct": 100.0 * abs(est.kx_px_per_mm / truth.kx_px_per_mm - 1.0)})


CASES: dict[str, tuple[Callable[[str, int], Outcome], tuple[str, ...], tuple[str, ...]]] = {
    "needle": (needle_case, NEEDLE_WRONG_SCENES, NEEDLE_CORRUPTIONS),
    "probe": (probe_case, PROBE_WRONG_SCENES, PROBE_CORRUPTIONS),
    "handeye": (handeye_case, HANDEYE_WRONG_SCENES, HANDEYE_CORRUPTIONS),
}
"""Per calibration: the case function, its wrong scenes and its corruptions."""
