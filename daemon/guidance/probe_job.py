"""The ``calibrate_probe`` job: plan robot poses, move through them, grab a frame at each (two
depth settings where the isocenter needs them), detect the plane's line, solve (paper II-C..E
then the joint refinement of ``calib.probe``), check the result against the probe's CAD and
the configured bounds (calib.gates.probe) and store it as the active calibration — or refuse
it, nothing stored (daemon.guidance.gates).

Also the offline path: an observation file (OBS.json, :class:`ProbeObservations`) solved the
same way (``trusbot calib probe OBS.json --out CAL.json``).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from calib.gates import ProbeBounds, probe_gates
from calib.kinematics import JointLimits, TrusKinematics
from calib.lines import LineMiss
from calib.probe import (
    LineObservation,
    ProbeCalibrationError,
    Scales,
    UnobservableError,
    calibrate_probe,
    plan_poses,
    scales_from_scale_bars,
)
from calib.probe.model import pose_groups
from calib.scale import detect_scale
from calib.sound_speed import SCANNER_SPEED_OF_SOUND_M_S, depth_scale
from config.models import ProbeCadSettings, ProbeProfileSettings, RobotConfig
from daemon.guidance.acquire import frame_at_rest, move_and_settle
from daemon.guidance.detection import LineDetector, line_detector, medium_speed_of_sound
from daemon.guidance.frames import FrameSource, PairedFrame
from daemon.guidance.gates import gate_record, probe_bounds, store_gated
from daemon.guidance.jobs import JobContext
from protocol.client import RobotClient
from protocol.errors import (
    InvalidArgumentError,
    OutOfLimitsError,
    WrongStateError,
)
from protocol.messages import CalibrateProbeRequest, RobotMode
from protocol.results import ProbeCalibrationResult

log = logging.getLogger(__name__)


def cad_T_P_I(cad: ProbeCadSettings) -> np.ndarray:
    x = np.asarray(cad.x_axis_in_P, dtype=np.float64)
    y = np.asarray(cad.y_axis_in_P, dtype=np.float64)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2] = x, y, np.cross(x, y)
    T[:3, 3] = cad.offset_mm
    return T


def nominal_scales(cad: ProbeCadSettings, depth_mm: float) -> Scales:
    sy = depth_mm * cad.nominal_sy_per_depth
    return Scales(sy * cad.pixel_aspect, sy)


# ------------------------------------------------------------------------ offline format
FloatList = list[Annotated[float, Field(allow_inf_nan=False)]]


class LineRecord(BaseModel):
    model_config = ConfigDict(extra="forbid")
    point_px: Annotated[FloatList, Field(min_length=2, max_length=2)]
    direction_px: Annotated[FloatList, Field(min_length=2, max_length=2)]


class ObservationRecord(BaseModel):
    """One frame of OBS.json: the robot pose (joints OR T_R_P), the detected line (or an image
    file to detect it in), and the depth setting."""

    model_config = ConfigDict(extra="forbid")
    joints: Annotated[FloatList, Field(min_length=4, max_length=4)] | None = None
    """(ry, rx, rz, d) in rad, rad, rad, mm."""
    T_R_P: (
        Annotated[
            list[Annotated[FloatList, Field(min_length=4, max_length=4)]],
            Field(min_length=4, max_length=4),
        ]
        | None
    ) = None
    line: LineRecord | None = None
    image: str | None = None
    """Path of an 8-bit image (relative to OBS.json) in which to detect the line."""
    depth_mm: Annotated[float, Field(gt=0.0, allow_inf_nan=False)]

    @model_validator(mode="after")
    def _one_each(self) -> ObservationRecord:
        if (self.joints is None) == (self.T_R_P is None):
            raise ValueError("give exactly one of joints or T_R_P")
        if (self.line is None) == (self.image is None):
            raise ValueError("give exactly one of line or image")
        return self


class ProbeObservations(BaseModel):
    """OBS.json: the input of an offline probe calibration (schema in docs/)."""

    model_config = ConfigDict(extra="forbid")
    format: Literal["trusbot.probe-observations.v1"] = "trusbot.probe-observations.v1"
    observations: Annotated[list[ObservationRecord], Field(min_length=6)]
    scales_mm_per_px: dict[str, Annotated[FloatList, Field(min_length=2, max_length=2)]] | None = (
        None
    )
    """Known scales per depth setting ("60": [sx, sy]); else read from the scale bars of the
    images, else the CAD's nominal scales."""
    isocenter_px: Annotated[FloatList, Field(min_length=2, max_length=2)] | None = None
    """Known isocenter; else solved from two depth settings (eq. 3-4), else CAD."""
    cad: ProbeCadSettings = ProbeCadSettings()
    """The probe's CAD: its axes give X_0 (eq. 9's start), the axes and ``offset_mm`` the
    T_P_I = [X_0 x_0] the joint refinement also starts from (calib.probe.pipeline) and the
    gates compare with; its isocenter is used with one depth setting."""
    flange_T: (
        Annotated[
            list[Annotated[FloatList, Field(min_length=4, max_length=4)]],
            Field(min_length=4, max_length=4),
        ]
        | None
    ) = None
    """T_flange of the kinematics used to turn joints into T_R_P (identity if absent)."""
    speed_of_sound_m_s: Annotated[float, Field(ge=1300.0, le=1700.0,
                                               allow_inf_nan=False)] | None = None
    """The medium the frames were taken in (m/s); the scales are the scanner's (1540 m/s) and
    the depth scale is corrected by c / 1540 (calib.sound_speed).  Absent: 1540 m/s, no
    correction (an older OBS.json, or a tissue-mimicking phantom)."""


# ------------------------------------------------------------------------ the online job
class ProbeCalibrationJob:
    def __init__(
        self,
        config: RobotConfig,
        robot: RobotClient,
        frames: FrameSource,
        kinematics: TrusKinematics,
        set_depth: Callable[[float], bool],
        current_depth: Callable[[], float],
        save: Callable[[dict[str, Any], dict[str, Any], bool], str],
    ) -> None:
        self.config = config
        self.robot = robot
        self.frames = frames
        self.kin = kinematics
        self.set_depth = set_depth
        self.current_depth = current_depth
        self.save = save

    def _limits(self) -> JointLimits:
        ws = self.config.guidance.calibration_workspace
        lo = [
            math.radians(ws.ry_deg[0]),
            math.radians(ws.rx_deg[0]),
            math.radians(ws.rz_deg[0]),
            ws.d_mm[0],
        ]
        hi = [
            math.radians(ws.ry_deg[1]),
            math.radians(ws.rx_deg[1]),
            math.radians(ws.rz_deg[1]),
            ws.d_mm[1],
        ]
        for i, j in enumerate(self.config.joints):
            if lo[i] < j.lower or hi[i] > j.upper:
                raise OutOfLimitsError(
                    f"calibration workspace of joint {j.name} exceeds its limits",
                    {"field": "guidance.calibration_workspace", "joint": j.name},
                )
        return JointLimits(lower=tuple(lo), upper=tuple(hi))  # type: ignore[arg-type]

    def _frame(self, ctx: JobContext, after: float) -> PairedFrame:
        """A frame acquired after ``after`` with the robot at rest and its pose known."""
        return frame_at_rest(
            ctx, self.frames, after,
            lambda f: (
                f.info.T_R_P is not None
                and f.info.robot_moving is False
                and (f.info.robot_age_s is None or f.info.robot_age_s < 0.5)
            ),
            "the robot at rest and its pose known",
        )

    def _move(self, ctx: JobContext, q: Sequence[float], speed: float) -> float:
        return move_and_settle(ctx, self.robot, q, speed, self.config.guidance.settle_s)

    def _scales(self, ctx: JobContext, depth: float) -> Scales:
        f = self._frame(ctx, time.monotonic())
        det = detect_scale(f.image)
        if det is None:
            log.warning("no scale bars at depth %s mm: nominal CAD scales", depth)
            return nominal_scales(self.config.guidance.probe_cad, depth)
        return scales_from_scale_bars(det)

    def _detector(self, depth_mm: float) -> LineDetector:
        g = self.config.guidance
        return line_detector(g.probe_profile, g.probe_cad, depth_mm)

    def _prior_plane(
        self, ctx: JobContext, T_cad: np.ndarray, scales: Scales, O_px: tuple[float, float],
        depth_mm: float
    ) -> tuple[np.ndarray, float]:
        """The plane near the current pose from one frame and the CAD calibration: through
        the detected line, normal along the beam (the operator set the rig facing the probe)."""
        f = self._frame(ctx, time.monotonic())
        found = self._detector(depth_mm)(f.image)
        det = found.line
        if det is None:
            raise WrongStateError(
                "calibrate_probe needs the plane rig in view: no plane line in the frame at the "
                "start pose; place the plane rig under the probe, facing it (on the simulator: "
                "`trusbot sim scene plane`); nothing was moved or stored (the line detector: "
                f"{found.reason.value if found.reason else 'none'}: {found.message})",
                {"field": "scene", "needs": "plane"},
            )
        T_R_P = np.asarray(f.info.T_R_P)
        u, v = det.point_px
        p_I = np.array(
            [(u - O_px[0]) * scales.sx_mm_per_px, (v - O_px[1]) * scales.sy_mm_per_px, 0.0, 1.0]
        )
        T_R_I = T_R_P @ T_cad
        p_R = (T_R_I @ p_I)[:3]
        n = -T_R_I[:3, 1]  # against the beam: the plane faces the probe
        return n, float(n @ p_R)

    def run(self, ctx: JobContext, req: CalibrateProbeRequest) -> ProbeCalibrationResult:
        st = self.robot.state()
        if st.mode is not RobotMode.ENABLED or not st.homed:
            raise WrongStateError(
                f"calibrate_probe needs the robot enabled and homed (it is {st.mode.value}"
                f"{'' if st.homed else ', not homed'})"
            )
        q_start = [j.position for j in st.joints]
        cad = self.config.guidance.probe_cad
        T_cad = cad_T_P_I(cad)
        depth = req.depth_mm or self.current_depth()
        second = req.second_depth_mm
        if second is not None and second == depth:
            raise InvalidArgumentError(
                "second_depth_mm must differ from depth_mm", {"field": "second_depth_mm"}
            )
        ctx.progress(0.01, "scales", f"reading the scale bars at {depth:g} mm")
        self.set_depth(depth)
        scales = {float(depth): self._scales(ctx, depth)}
        if second is not None:
            if self.set_depth(second):
                scales[float(second)] = self._scales(ctx, second)
                self.set_depth(depth)
            else:
                log.warning("the scanner's depth cannot be changed here: CAD isocenter")
                second = None
        # The scanner's scales (its rulers, at 1540 m/s) and the true ones in the calibration's
        # medium (calib.sound_speed eq. 1): depth is drawn c0 / c too deep in water.
        speed = medium_speed_of_sound(self.config.guidance.calibration_medium,
                                      req.speed_of_sound_m_s, req.water_temperature_c)
        k_depth = depth_scale(speed)
        scanner_scales = scales
        scales = {D: in_medium(s, k_depth) for D, s in scanner_scales.items()}
        n_R, d = self._prior_plane(ctx, T_cad, scales[float(depth)], cad.isocenter_px, depth)
        ctx.progress(0.03, "plan", "planning poses")
        try:
            plan = plan_poses(
                self.kin,
                self._limits(),
                T_cad,
                cad.isocenter_px,
                scales,
                n_R,
                d,
                n_poses=req.n_poses,
                depth_mm=depth,
                second_depth_mm=second,
                n_dual=req.n_dual if second is not None else 0,
                max_incidence_rad=math.radians(req.max_incidence_deg),
                seed=req.seed,
            )
        # the plan depends on where the rig was measured (the prior plane), not on the request
        # alone: a runtime condition (the request itself was checked at the door)
        except UnobservableError as exc:
            raise WrongStateError(
                f"no observable pose plan: {exc}", {"parameters": list(exc.parameters)}
            ) from None
        except ProbeCalibrationError as exc:
            raise WrongStateError(f"pose planning failed: {exc}") from None
        obs: list[LineObservation] = []
        missed: list[int] = []
        why_missed: dict[str, int] = {}
        detectors = {D: self._detector(D) for D in scales}
        n = len(plan.q)
        for i, (q, depths) in enumerate(zip(plan.q, plan.depths_mm, strict=True)):
            ctx.progress(0.05 + 0.85 * i / n, "acquire", f"pose {i + 1}/{n}")
            t_rest = self._move(ctx, [float(x) for x in q], req.speed_scale)
            for D in depths:
                if depth != D:
                    self.set_depth(D)
                    t_rest = time.monotonic()
                f = self._frame(ctx, t_rest)
                found = detectors[D](f.image)
                det = found.line
                if det is None:
                    missed.append(i)
                    why = (found.reason or LineMiss.NO_CANDIDATE).value
                    why_missed[why] = why_missed.get(why, 0) + 1
                else:
                    obs.append(LineObservation.from_detection(np.asarray(f.info.T_R_P), det, D))
                if depth != D:
                    self.set_depth(depth)
                    t_rest = time.monotonic()
        ctx.progress(0.92, "solve", f"{len(obs)} lines from {n} poses ({len(missed)} missed)")
        seen = len(pose_groups(obs))
        g = self.config.guidance.gates.probe
        if seen < 3 or (not req.accept_out_of_bounds
                        and (seen < g.min_poses_kept or seen < g.min_kept_fraction * n)):
            self._move(ctx, q_start, req.speed_scale)
            raise WrongStateError(
                f"calibrate_probe: only {seen} of {n} planned poses showed a line (at least "
                f"{max(g.min_poses_kept, math.ceil(g.min_kept_fraction * n))} must): is the "
                "plane rig in the tank, facing the probe? (on the simulator: `trusbot sim "
                "scene plane`); no calibration stored",
                {"field": "scene", "needs": "plane", "poses_with_a_line": seen},
            )
        try:
            cal = calibrate_probe(
                obs, scales, T_cad[:3, :3], None if second is not None else cad.isocenter_px,
                x0_mm=T_cad[:3, 3],
            )
        except UnobservableError as exc:
            raise InvalidArgumentError(
                f"the acquired poses leave {', '.join(exc.parameters)} unobservable",
                {"parameters": list(exc.parameters)},
            ) from None
        except ProbeCalibrationError as exc:
            raise InvalidArgumentError(f"calibration failed: {exc}") from None
        ctx.progress(0.97, "return", "moving back to the start pose")
        self._move(ctx, q_start, req.speed_scale)
        result = with_scanner_scales(cal.to_dict(), speed)
        provenance = {
            "source": "calibrate_probe job",
            "job_id": ctx.job.id,
            "n_poses": n,
            "n_lines": len(obs),
            "missed_poses": missed,
            "missed_why": why_missed,
            "depths_mm": sorted(scales),
            "request": req.model_dump(),
            "system": self.config.system.name,
            "grabber": self.config.guidance.grabber.backend,
            "plan_condition": plan.predicted_condition,
        }
        obs_doc = observations_document(obs, scanner_scales, cad, O_known=None if second
                                        is not None else cad.isocenter_px, speed_m_s=speed)
        provenance["observations"] = obs_doc  # OBS.json: `trusbot calib probe` reproduces it
        report = probe_gates(cal, obs, n, T_cad, cad.isocenter_px,
                             {D: in_medium(nominal_scales(cad, D), k_depth) for D in scales},
                             probe_bounds(self.config))
        cal_id, active = store_gated(self.save, "probe", result, provenance, report,
                                     req.accept_out_of_bounds, req.client)
        return ProbeCalibrationResult(calibration_id=cal_id, calibration=result,
                                      provenance=provenance, active=active,
                                      gates=gate_record(report, None))


def in_medium(scanner: Scales, k_depth: float) -> Scales:
    """Scales the scanner draws (at 1540 m/s) as they are in a medium of depth scale
    ``k_depth`` = c / c0 (calib.sound_speed): the fit's and the gates' scales."""
    return Scales(scanner.sx_mm_per_px, scanner.sy_mm_per_px * k_depth)


def with_scanner_scales(result: dict[str, Any], speed_m_s: float) -> dict[str, Any]:
    """A CAL.json solved in a medium of ``speed_m_s`` with the scales as the scanner draws them
    (at 1540 m/s: what the calibration is used with, in tissue) and the medium recorded:
    ``sound_speed`` = {calibration_medium_m_s, depth_scale (c / c0), scales_for_m_s}.  The
    geometry (T_P_I, O) is the medium's true one and does not depend on c."""
    k = depth_scale(speed_m_s)
    out = dict(result)
    out["scales_mm_per_px"] = {D: [sx, sy / k] for D, (sx, sy) in
                               result["scales_mm_per_px"].items()}
    out["sound_speed"] = {"calibration_medium_m_s": float(speed_m_s), "depth_scale": k,
                          "scales_for_m_s": SCANNER_SPEED_OF_SOUND_M_S}
    return out


def observations_document(obs: Sequence[LineObservation], scales: dict[float, Scales],
                          cad: ProbeCadSettings,
                          O_known: tuple[float, float] | None,
                          speed_m_s: float | None = None) -> dict[str, Any]:
    """The OBS.json of an online calibration (the measured T_R_P and the detected lines, the
    scanner's scales and the medium's speed of sound), so the offline solver reproduces the
    stored result exactly."""
    doc = ProbeObservations(
        observations=[ObservationRecord(
            T_R_P=np.asarray(o.T_R_P).tolist(),
            line=LineRecord(point_px=list(map(float, o.point_px)),
                            direction_px=list(map(float, o.direction_px))),
            depth_mm=float(o.depth_mm)) for o in obs],
        scales_mm_per_px={f"{D:g}": [s.sx_mm_per_px, s.sy_mm_per_px] for D, s in scales.items()},
        isocenter_px=None if O_known is None else [float(O_known[0]), float(O_known[1])],
        cad=cad,
        speed_of_sound_m_s=speed_m_s,
    )
    return doc.model_dump(mode="json")


def solve_observations(doc: ProbeObservations, base_dir: Any = None) -> dict[str, Any]:
    """Offline probe calibration of an OBS.json document; returns the CAL.json content."""
    from pathlib import Path

    import cv2

    from calib.kinematics import TrusKinematicsParams

    base = Path(base_dir) if base_dir is not None else Path(".")
    T_flange = np.eye(4) if doc.flange_T is None else np.asarray(doc.flange_T, dtype=np.float64)
    kin = TrusKinematics(TrusKinematicsParams(T_flange=T_flange))
    obs: list[LineObservation] = []
    scales: dict[float, Scales] = {}
    if doc.scales_mm_per_px:
        for k, (sx, sy) in doc.scales_mm_per_px.items():
            scales[float(k)] = Scales(sx, sy)
    skipped: list[int] = []
    poses: set[bytes] = set()
    for i, rec in enumerate(doc.observations):
        T = kin.fk(np.asarray(rec.joints)) if rec.joints is not None else np.asarray(rec.T_R_P)
        poses.add(np.ascontiguousarray(T, dtype=np.float64).tobytes())
        if rec.line is not None:
            (pu, pv), (du, dv) = rec.line.point_px, rec.line.direction_px
            obs.append(LineObservation(T, (pu, pv), (du, dv), rec.depth_mm))
            continue
        path = base / str(rec.image)
        loaded = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if loaded is None:
            raise InvalidArgumentError(
                f"observations.{i}.image: cannot read {path}", {"field": f"observations.{i}.image"}
            )
        image = np.asarray(loaded, dtype=np.uint8)
        if rec.depth_mm not in scales:
            sd = detect_scale(image)
            if sd is not None:
                scales[rec.depth_mm] = scales_from_scale_bars(sd)
        found = line_detector(ProbeProfileSettings(), doc.cad, rec.depth_mm)(image)
        if found.line is None:
            skipped.append(i)
            continue
        obs.append(LineObservation.from_detection(T, found.line, rec.depth_mm))
    for o in obs:
        if o.depth_mm not in scales:
            scales[o.depth_mm] = nominal_scales(doc.cad, o.depth_mm)
    speed = (SCANNER_SPEED_OF_SOUND_M_S if doc.speed_of_sound_m_s is None
             else float(doc.speed_of_sound_m_s))
    k_depth = depth_scale(speed)
    scales = {D: in_medium(s, k_depth) for D, s in scales.items()}
    two_depths = len({o.depth_mm for o in obs}) > 1
    O_px = (
        doc.isocenter_px
        if doc.isocenter_px is not None
        else (None if two_depths else list(doc.cad.isocenter_px))
    )
    T_cad = cad_T_P_I(doc.cad)
    try:
        # the CAD's T_P_I = [X_0 x_0]: X_0 starts eq. 9, and the whole of it (cad.offset_mm
        # too) is the joint refinement's second start (calib.probe.pipeline)
        cal = calibrate_probe(obs, scales, T_cad[:3, :3], O_px, x0_mm=T_cad[:3, 3])
    except UnobservableError as exc:
        raise InvalidArgumentError(
            f"the observations leave {', '.join(exc.parameters)} unobservable",
            {"parameters": list(exc.parameters)},
        ) from None
    except ProbeCalibrationError as exc:
        raise InvalidArgumentError(f"calibration failed: {exc}") from None
    # the default bounds (an OBS.json carries its CAD, not a site's configuration)
    report = probe_gates(cal, obs, len(poses), T_cad, doc.cad.isocenter_px,
                         {D: in_medium(nominal_scales(doc.cad, D), k_depth) for D in scales},
                         ProbeBounds())
    return {
        "format": "trusbot.probe-calibration.v1",
        **with_scanner_scales(cal.to_dict(), speed),
        "gates": report.to_dict(),
        "provenance": {
            "source": "offline",
            "n_observations": len(doc.observations),
            "n_lines": len(obs),
            "skipped": skipped,
        },
    }
