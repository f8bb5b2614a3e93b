"""The ``calibrate_handeye`` job: the fixed-probe hand-eye self-calibration (Vitrani & Morel) on
the robot, as ``calibrate_probe`` is for the TRUS probe.

Plan → move → grab at rest → detect → solve → validate → store → return:

1. plan ``n_fit + n_validation`` instrument poses that cross the image plane at well-spread
   points with varied directions (:func:`calib.handeye.plan_poses`), from the user's nominal
   probe pose (``[guidance.handeye]``) and the nominal scales (``[guidance.probe_cad]``) at
   the depth setting; the first ``n_fit`` fit, the last ``n_validation`` validate (the paper's
   20 + 5, fig. 6 and 7);
2. for each pose: move the arm through the robot service, wait until it rests, grab a frame
   paired with the MEASURED joints (``T_0_6 = FK(q_measured)``), find the rod's blob
   (:func:`calib.blobs.detect_blob`; poses without a blob are recorded as missed);
3. solve the 8 parameters of eq. 4 from the fit poses (Gauss-Newton / LM from the nominal
   p_init, :func:`daemon.handeye_files.solve_observations`, the same code as the offline
   ``trusbot calib handeye``), score the validation poses;
4. move back to the start pose, check the result (calib.gates.handeye: the paper's error
   figures, σ, the nominal pose and scales, poses used) and store the CAL.json content
   (parameters, σ, covariance, fit and validation errors) versioned and atomically as the
   active ``handeye`` calibration — or refuse it, nothing stored (daemon.guidance.gates); the
   provenance holds the OBS.json document, so the offline solve reproduces the result.

Cancel (``trusbot cancel`` / Ctrl-C) stops the robot first (the job runner), then the job.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from calib.arm6 import Arm6
from calib.blobs import detect_blob
from calib.gates import GateReport, HandEyeFigures, handeye_gates
from calib.handeye import PARAM_NAMES, HandEyeError, HandEyeParams, UnobservableError, plan_poses
from calib.transforms import invert_pose, rot_x, rot_y, rot_z, trans
from config.kinematics import arm6_from_config
from config.models import RobotConfig
from daemon.guidance.acquire import frame_at_rest, move_and_settle
from daemon.guidance.frames import FrameSource, PairedFrame
from daemon.guidance.gates import gate_record, handeye_bounds, store_gated
from daemon.guidance.jobs import Job, JobContext
from daemon.guidance.probe_job import nominal_scales
from daemon.handeye_files import (
    HandEyeCalibration,
    HandEyeObservations,
    InitialGuess,
    Instrument,
    Measurement,
    solve_observations,
)
from protocol.client import RobotClient
from protocol.errors import InvalidArgumentError, WrongStateError
from protocol.messages import CalibrateHandEyeRequest, RobotMode
from protocol.results import HandEyeCalibrationResult

__all__ = [
    "HandEyeCalibrationJob",
    "ScannerControl",
    "handeye_report",
    "nominal_T_R_I",
    "nominal_params",
    "region_px",
    "start_handeye_job",
]

log = logging.getLogger(__name__)


def nominal_T_R_I(config: RobotConfig) -> np.ndarray:
    """The user's nominal pose of the image frame I in R (``[guidance.handeye]``)."""
    h = config.guidance.handeye
    rx, ry, rz = (math.radians(a) for a in h.nominal_euler_xyz_deg)
    T = np.eye(4)
    T[:3, :3] = rot_x(rx) @ rot_y(ry) @ rot_z(rz)
    T[:3, 3] = h.nominal_position_mm
    return T


def nominal_params(config: RobotConfig, depth_mm: float) -> HandEyeParams:
    """p_init of eq. 4: ``T_P_0 = Tr(O_u s_x, O_v s_y, 0) · T_I_R`` (P: the image-plane point
    at pixel (0, 0)) and ``k = 1/s`` with the nominal (CAD) scales and isocenter."""
    cad = config.guidance.probe_cad
    s = nominal_scales(cad, depth_mm)
    Ou, Ov = cad.isocenter_px
    T_P_0 = trans((Ou * s.sx_mm_per_px, Ov * s.sy_mm_per_px, 0.0)) @ invert_pose(
        nominal_T_R_I(config))
    return HandEyeParams.from_pose(T_P_0, 1.0 / s.sx_mm_per_px, 1.0 / s.sy_mm_per_px)


def region_px(config: RobotConfig, depth_mm: float) -> tuple[float, float, float, float]:
    """``(u0, v0, u1, v1)`` px where the planner puts the crossings (nominal scales)."""
    h, cad = config.guidance.handeye, config.guidance.probe_cad
    s = nominal_scales(cad, depth_mm)
    Ou, Ov = cad.isocenter_px
    (l0, l1), (d0, d1) = h.region_lateral_mm, h.region_depth_fraction
    return (Ou + l0 / s.sx_mm_per_px, Ov + d0 * depth_mm / s.sy_mm_per_px,
            Ou + l1 / s.sx_mm_per_px, Ov + d1 * depth_mm / s.sy_mm_per_px)


class ScannerControl:
    """The scanner's depth and gain settings: driven on the simulator, read from the config
    (and only checked) on a real scanner, which the user sets by hand."""

    def __init__(self, config: RobotConfig, sim_world: Any = None) -> None:
        self._config = config
        self._world = sim_world

    def depth(self) -> float:
        if self._world is not None:
            return float(self._world.depth_mm)
        return float(self._config.guidance.grabber.depth_mm)

    def gain(self) -> float:
        if self._world is not None:
            return float(self._world.gain_db)
        return float(self._config.guidance.grabber.gain_db)

    def set(self, depth_mm: float | None, gain_db: float | None) -> tuple[float, float]:
        """Apply the requested settings (None: keep); returns (depth, gain) in use."""
        if self._world is not None:
            if depth_mm is not None:
                try:
                    self._world.probe.setting(depth_mm)
                except ValueError as exc:
                    raise InvalidArgumentError(str(exc), {"field": "depth_mm"}) from None
                self._world.depth_mm = float(depth_mm)
            if gain_db is not None:
                self._world.gain_db = float(gain_db)
        else:
            for name, want, have in (("depth_mm", depth_mm, self.depth()),
                                     ("gain_db", gain_db, self.gain())):
                if want is not None and want != have:
                    raise InvalidArgumentError(
                        f"{name}: this scanner's settings are set by hand ({have:g}); set it "
                        f"on the scanner and in [guidance.grabber]", {"field": name})
        return self.depth(), self.gain()


class HandEyeCalibrationJob:
    def __init__(
        self,
        config: RobotConfig,
        robot: RobotClient,
        frames: FrameSource,
        scanner: ScannerControl,
        save: Callable[[dict[str, Any], dict[str, Any], bool], str],
    ) -> None:
        self.config = config
        self.robot = robot
        self.frames = frames
        self.scanner = scanner
        self.save = save
        self.arm: Arm6 = arm6_from_config(config)

    def _frame(self, ctx: JobContext, after: float, depth_mm: float) -> PairedFrame:
        """A frame acquired after ``after`` at ``depth_mm`` with the robot at rest and its
        joints known."""
        return frame_at_rest(
            ctx, self.frames, after,
            lambda f: (
                f.info.joints is not None
                and len(f.info.joints) == 6
                and f.info.robot_moving is False
                and (f.info.robot_age_s is None or f.info.robot_age_s < 0.5)
                and (f.info.depth_mm is None or f.info.depth_mm == depth_mm)
            ),
            "the robot at rest and its joints known",
        )

    def _move(self, ctx: JobContext, q: Sequence[float], speed: float) -> float:
        return move_and_settle(ctx, self.robot, q, speed, self.config.guidance.settle_s)

    def run(self, ctx: JobContext, req: CalibrateHandEyeRequest) -> HandEyeCalibrationResult:
        t0 = time.monotonic()
        st = self.robot.state()
        if st.mode is not RobotMode.ENABLED or not st.homed:
            raise WrongStateError(
                f"calibrate_handeye needs the robot enabled and homed (it is {st.mode.value}"
                f"{'' if st.homed else ', not homed'})"
            )
        q_start = np.array([j.position for j in st.joints], dtype=np.float64)
        h = self.config.guidance.handeye
        n_fit = req.n_fit if req.n_fit is not None else h.n_fit
        n_val = req.n_validation if req.n_validation is not None else h.n_validation
        depth, gain = self.scanner.set(req.depth_mm, req.gain_db)
        ctx.progress(0.01, "plan", f"planning {n_fit} + {n_val} poses at {depth:g} mm, "
                                   f"{gain:g} dB")
        nominal = nominal_params(self.config, depth)
        region = region_px(self.config, depth)
        try:
            plan = plan_poses(
                nominal, self.arm, n_fit + n_val, region,
                approach_P=h.approach_in_I,
                tilt_range_rad=(math.radians(h.tilt_deg[0]), math.radians(h.tilt_deg[1])),
                tip_beyond_mm=h.tip_beyond_mm, spin_range_rad=math.radians(h.spin_deg),
                q0=q_start, skip=req.seed)
        except UnobservableError as exc:
            raise InvalidArgumentError(f"no observable pose plan: {exc}",
                                       {"parameter": exc.parameter}) from None
        except HandEyeError as exc:
            raise InvalidArgumentError(f"pose planning failed: {exc}") from None
        n = len(plan.poses)
        measurements: list[Measurement] = []
        pose_index: list[int] = []
        areas: list[int] = []
        missed: list[int] = []
        for i, pose in enumerate(plan.poses):
            ctx.progress(0.03 + 0.87 * i / n, "acquire",
                         f"pose {i + 1}/{n} ({'fit' if i < n_fit else 'validation'})")
            t_rest = self._move(ctx, [float(x) for x in pose.q], req.speed_scale)
            f = self._frame(ctx, t_rest, depth)
            if f.info.joints is None:
                raise WrongStateError(f"pose {i + 1}: the frame has no joints paired with it")
            det = detect_blob(f.image)
            if det is None:
                missed.append(i)
                log.warning("pose %d: no instrument blob in the image", i)
                continue
            T_0_6 = self.arm.fk(np.asarray(f.info.joints, dtype=np.float64))
            measurements.append(Measurement(T_0_6=T_0_6.tolist(),
                                            centroid_px=[float(det.centroid_px[0]),
                                                         float(det.centroid_px[1])],
                                            validation=i >= n_fit))
            pose_index.append(i)
            areas.append(int(det.area_px))
        n_fit_ok = sum(not m.validation for m in measurements)
        if n_fit_ok < 5:
            raise InvalidArgumentError(
                f"only {n_fit_ok} of {n_fit} fit poses showed the instrument (missed {missed}): "
                f"check [guidance.handeye] nominal_position_mm / nominal_euler_xyz_deg",
                {"field": "guidance.handeye", "missed": missed})
        ctx.progress(0.91, "solve", f"{len(measurements)} blobs from {n} poses "
                                    f"({len(missed)} missed)")
        doc = HandEyeObservations(
            measurements=measurements,
            initial_guess=InitialGuess(
                position_mm=list(nominal.d_PO0_mm),
                euler_xyz_deg=[math.degrees(a) for a in nominal.r_xyz_rad],
                kx_px_per_mm=nominal.kx_px_per_mm, ky_px_per_mm=nominal.ky_px_per_mm),
            instrument=Instrument(tip_offset_mm=self.config.kinematics.tip_offset_mm),
            arm=self.config.kinematics.arm,
            sigma_px=None,  # a-posteriori σ̂ from the fit residuals
        )
        cal = solve_observations(doc)  # InvalidArgumentError names the field / the parameter
        ctx.progress(0.96, "return", "moving back to the start pose")
        self._move(ctx, [float(x) for x in q_start], req.speed_scale)
        obs_doc = doc.model_dump(mode="json")
        provenance: dict[str, Any] = {
            "source": "calibrate_handeye job",
            "job_id": ctx.job.id,
            "system": self.config.system.name,
            "grabber": self.config.guidance.grabber.backend,
            "request": req.model_dump(),
            "depth_mm": depth,
            "gain_db": gain,
            "n_planned": n,
            "n_fit_planned": n_fit,
            "n_validation_planned": n_val,
            "missed_poses": missed,
            "pose_index": pose_index,
            "planned_px": [list(p.target_px) for p in plan.poses],
            "blob_area_px": areas,
            "plan_condition": plan.condition_number,
            "duration_s": time.monotonic() - t0,
            "observations": obs_doc,  # OBS.json: `trusbot calib handeye` reproduces the result
        }
        cal["provenance"] = {**cal["provenance"], "source": "calibrate_handeye job",
                             "job_id": ctx.job.id}
        report = handeye_report(self.config, cal, nominal, n_fit, n_val)
        cal_id, active = store_gated(self.save, "handeye", cal, provenance, report,
                                     req.accept_out_of_bounds, req.client)
        ctx.progress(1.0, "done", f"stored handeye calibration {cal_id}"
                     + ("" if active else " (OUT OF BOUNDS, not active)"))
        return HandEyeCalibrationResult(calibration_id=cal_id, calibration=cal,
                                        provenance=provenance, active=active,
                                        gates=gate_record(report, None))


def handeye_report(config: RobotConfig, cal: dict[str, Any], nominal: HandEyeParams,
                   n_fit_planned: int, n_validation_planned: int) -> GateReport:
    """The gates (calib.gates.handeye) of a CAL.json content ``cal`` solved from the poses of a
    plan of ``n_fit_planned`` + ``n_validation_planned``, against the ``nominal`` parameters."""
    model = HandEyeCalibration.model_validate(cal)
    sd = [model.parameters[n].std for n in PARAM_NAMES]
    std = [float("nan") if x is None else float(x) for x in sd]
    v = model.validation
    figures = HandEyeFigures(
        residual_rms_px=model.residual_rms_px, fit_max_norm_mm=model.fit.max_norm_mm,
        validation_rms_px=None if v is None else v.rms_px,
        validation_max_norm_mm=None if v is None else v.max_norm_mm,
        n_fit=model.fit.n, n_fit_planned=n_fit_planned, n_validation=0 if v is None else v.n,
        n_validation_planned=n_validation_planned, converged=model.converged,
        condition_number=model.condition_number)
    return handeye_gates(model.params(), std, nominal, figures, handeye_bounds(config))


def start_handeye_job(svc: Any, req: CalibrateHandEyeRequest) -> Job:
    """Start the job on a GuidanceService ``svc`` (refusing at once what cannot run)."""
    config: RobotConfig = svc.config
    if config.kinematics.model != "arm6":
        raise WrongStateError(
            "calibrate_handeye needs a fixed-probe system: [kinematics] model = 'arm6' "
            f"(this one is {config.kinematics.model!r}; the TRUS probe has calibrate_probe)",
            {"model": config.kinematics.model})
    job = HandEyeCalibrationJob(
        config, svc.robot_client().acting_for(req.client), svc.frame_source(),
        ScannerControl(config, svc.sim_world),
        lambda result, prov, active: str(svc.store.save("handeye", result, prov,
                                                        activate=active)))
    started: Job = svc.jobs.start("calibrate_handeye", lambda ctx: job.run(ctx, req),
                                  req.client)
    return started
