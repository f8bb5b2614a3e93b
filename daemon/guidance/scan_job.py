"""Scans, needle-guide calibration and targeting: the guidance jobs of paper III-IV.

* ``scan``: the robot steps rz (rotary, about the probe axis) or d (linear, along the insertion
  axis); at each step a frame acquired at rest is pasted into a live reconstruction in R with
  the ACTIVE probe calibration; the volume is saved as NRRD (also what was acquired when the job
  is cancelled or fails mid-way), recording which calibration made it.
* ``calibrate_needle``: the frame at the start pose must show the implanted stylet (a bright
  straight echo ~ℓ_s long, calib.gates.scene), then a rotary scan of it, the stylet fitted in
  the volume, the guide (g, q) expressed in P, checked against the stylet and the bracket's CAD
  (calib.gates.needle) and stored with the probe calibration it used (III-B) — refused, nothing
  stored, when a check fails (daemon.guidance.gates).
* ``target``: only with a needle calibration made with the active probe calibration, both in
  bounds and no newer probe calibration (calib.gates.chain); the inverse kinematics that puts
  the guide's line through a target in R, then the move; the robot refuses it while the
  needle-inserted interlock is set.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from calib.gates import GateReport, StyletView, needle_guide_gates, stylet_in_view
from calib.kinematics import JointLimitError, JointLimits, TrusKinematics
from calib.needle import NeedleGuideCalibration, NeedleSegmentationError, calibrate_needle_guide
from calib.reconstruct import (
    Reconstructor,
    SliceCalibration,
    VolumeGrid,
    grid_for_sweep,
    sector_mask,
)
from calib.targeting import TargetingSolution, UnreachableTargetError, solve_targeting
from config.models import RobotConfig
from daemon.guidance.acquire import frame_at_rest, move_and_settle
from daemon.guidance.frames import FrameSource, PairedFrame
from daemon.guidance.gates import (
    gate_record,
    needle_bounds,
    require_targeting_chain,
    store_gated,
    voxel_size_mm,
)
from daemon.guidance.jobs import JobCancelledError, JobContext
from daemon.guidance.store import CalibrationStore
from drivers.volume_io import read_volume, write_volume
from protocol.client import RobotClient
from protocol.errors import (
    InvalidArgumentError,
    NotFoundError,
    OutOfLimitsError,
    TrusbotError,
    WrongStateError,
)
from protocol.limits import MAX_VOLUME_VOXELS
from protocol.messages import (
    CalibrateNeedleRequest,
    RobotMode,
    ScanRequest,
    TargetRequest,
)
from protocol.results import NeedleCalibrationResult, ScanResult, TargetResult

log = logging.getLogger(__name__)

ARRAY_HALF_LENGTH_MM = 27.5  # the simulated linear array is 55 mm long


def slice_calibration(store: CalibrationStore, depth_mm: float,
                      shape_px: tuple[int, int] = (576, 720)) -> SliceCalibration:
    """The active probe calibration at ``depth_mm`` as reconstruction needs it."""
    doc = store.load("probe")
    res = doc["result"]
    scales = res["scales_mm_per_px"]
    key = next((k for k in scales if float(k) == float(depth_mm)), None)
    if key is None:
        raise WrongStateError(
            f"the active probe calibration {doc['id']} has no scales for depth {depth_mm:g} mm "
            f"(it has {', '.join(scales)}); calibrate at this depth",
            {"calibration_id": doc["id"]})
    sx, sy = scales[key]
    O_px = (float(res["isocenter_px"][0]), float(res["isocenter_px"][1]))
    mask = sector_mask(shape_px, O_px, sx, sy, ARRAY_HALF_LENGTH_MM, depth_mm)
    return SliceCalibration(np.asarray(res["T_P_I"]), sx, sy, O_px, mask,
                            calibration_id=str(doc["id"]))


def scans_dir(config: RobotConfig) -> Path:
    """Where the scans' NRRD files are stored (``<storage_dir>/scans/<name>.nrrd``), absolute:
    a scan's result names its file on the guidance host whatever the client's working folder
    (a relative ``storage_dir`` is the service's working folder's)."""
    return Path(config.guidance.storage_dir).resolve() / "scans"


@dataclass(frozen=True)
class ScanPlan:
    """What a scan needs before its first move, all checked (:meth:`GuidanceJobs.plan_scan`)."""

    q0: list[float]
    cal: SliceCalibration
    steps: list[list[float]]
    grid: VolumeGrid


class GuidanceJobs:
    """Shared plumbing of the scan-based jobs."""

    def __init__(self, config: RobotConfig, robot: RobotClient, frames: FrameSource,
                 kinematics: TrusKinematics, store: CalibrationStore,
                 current_depth: Any) -> None:
        self.config = config
        self.robot = robot
        self.frames = frames
        self.kin = kinematics
        self.store = store
        self.current_depth = current_depth
        self.scans_dir = scans_dir(config)

    # ------------------------------------------------------------------ helpers
    def _require_ready(self, what: str) -> list[float]:
        st = self.robot.state()
        if st.mode is not RobotMode.ENABLED or not st.homed:
            raise WrongStateError(f"{what} needs the robot enabled and homed (it is "
                                  f"{st.mode.value}{'' if st.homed else ', not homed'})")
        return [j.position for j in st.joints]

    def _move(self, ctx: JobContext, q: list[float], speed: float) -> float:
        return move_and_settle(ctx, self.robot, q, speed, self.config.guidance.settle_s)

    def _frame_at_rest(self, ctx: JobContext, after: float) -> PairedFrame:
        return frame_at_rest(
            ctx, self.frames, after,
            lambda f: f.info.T_R_P is not None and f.info.robot_moving is False,
            "the robot at rest and its pose known",
        )

    def _joint_limits(self) -> JointLimits:
        lo = tuple(j.lower for j in self.config.joints)
        hi = tuple(j.upper for j in self.config.joints)
        return JointLimits(lower=lo, upper=hi)  # type: ignore[arg-type]

    def _sweep(self, q0: list[float], kind: str, start: float, stop: float,
               step: float) -> list[list[float]]:
        if kind == "rotary":
            joint, a, b, s = 2, math.radians(start), math.radians(stop), math.radians(step)
        else:
            joint, a, b, s = 3, start, stop, step
        n = math.floor(abs(b - a) / s + 1e-9) + 1
        if n > 2000:
            raise InvalidArgumentError(f"{n} scan steps exceed the limit of 2000",
                                       {"field": "step", "limit": 2000})
        sign = 1.0 if b >= a else -1.0
        values = [a + sign * i * s for i in range(n)]
        jc = self.config.joints[joint]
        for v in (values[0], values[-1]):
            if not jc.lower <= v <= jc.upper:
                unit = "deg" if kind == "rotary" else "mm"
                shown = math.degrees(v) if kind == "rotary" else v
                raise OutOfLimitsError(
                    f"scan reaches {jc.name} = {shown:.2f} {unit}, outside its limits "
                    f"[{jc.lower_display:g}, {jc.upper_display:g}] {unit}",
                    {"field": "start" if v == values[0] else "stop", "joint": jc.name})
        out = []
        for v in values:
            q = list(q0)
            q[joint] = v
            out.append(q)
        return out

    # ------------------------------------------------------------------ scan
    def plan_scan(self, req: ScanRequest, q0: list[float] | None = None) -> ScanPlan:
        """The scan's poses and grid from the robot's current joints (or ``q0``), refused
        before anything moves: robot not ready, no calibration at this depth, a pose outside
        the limits, too many steps or voxels, a name already taken."""
        q0 = self._require_ready("scan") if q0 is None else q0
        cal = slice_calibration(self.store, self.current_depth())
        steps = self._sweep(q0, req.kind, req.start, req.stop, req.step)
        grid = grid_for_sweep([self.kin.fk(np.asarray(q)) for q in steps], cal,
                              spacing_mm=req.spacing_mm)
        voxels = math.prod(grid.shape)
        if voxels > MAX_VOLUME_VOXELS:
            raise OutOfLimitsError(
                f"field 'spacing_mm': the scan's volume would have {voxels:.3g} voxels "
                f"({' x '.join(map(str, grid.shape))} at {req.spacing_mm:g} mm), more than "
                f"{MAX_VOLUME_VOXELS:.3g}: a coarser spacing or a shorter sweep",
                {"field": "spacing_mm", "voxels": voxels, "limit": MAX_VOLUME_VOXELS})
        if req.name is not None and (self.scans_dir / f"{req.name}.nrrd").exists():
            raise InvalidArgumentError(f"scan {req.name!r} exists; scans are never overwritten",
                                       {"field": "name"})
        return ScanPlan(list(q0), cal, steps, grid)

    def scan(self, ctx: JobContext, req: ScanRequest, *,
             save_as: str | None = None, plan: ScanPlan | None = None) -> ScanResult:
        p = plan if plan is not None else self.plan_scan(req)
        q0, cal, steps, grid = p.q0, p.cal, p.steps, p.grid
        recon = Reconstructor(grid, cal, method=req.method)
        name = save_as or req.name or ctx.job.id
        path = self.scans_dir / f"{name}.nrrd"
        if path.exists():
            raise InvalidArgumentError(f"scan {name!r} exists; scans are never overwritten",
                                       {"field": "name"})
        poses: list[list[list[float]]] = []
        outcome: Literal["complete", "cancelled", "failed"] = "complete"
        error: TrusbotError | JobCancelledError | None = None
        try:
            for i, q in enumerate(steps):
                ctx.progress(0.9 * i / len(steps), "acquire",
                             f"frame {i + 1}/{len(steps)}, {recon.n_frames} pasted")
                t = self._move(ctx, q, req.speed_scale)
                f = self._frame_at_rest(ctx, t)
                if f.info.T_R_P is None:
                    raise WrongStateError(f"frame {i + 1} has no robot pose paired with it")
                recon.add(f.image, np.asarray(f.info.T_R_P))
                poses.append(f.info.T_R_P)
        except (TrusbotError, JobCancelledError) as exc:
            outcome = "cancelled" if isinstance(exc, JobCancelledError) else "failed"
            error = exc
        if recon.n_frames == 0:
            if error is not None:
                raise error
            raise WrongStateError("no frame was acquired")
        ctx.job.stage = "save"
        vol = recon.volume(metadata={"calibration_id": cal.calibration_id})
        write_volume(path, vol, extra={"scan_kind": req.kind, "scan_outcome": outcome,
                                       "frames": str(recon.n_frames), "job_id": ctx.job.id})
        result = ScanResult(
            path=str(path), name=name, outcome=outcome, frames=int(recon.n_frames),
            planned_frames=len(steps), shape=[int(n) for n in vol.data.shape],
            spacing_mm=[float(v) for v in vol.spacing_mm],
            origin_mm=[float(v) for v in vol.origin_mm],
            probe_calibration_id=cal.calibration_id,
            coverage=float(recon.coverage().mean()),
            T_R_P_first=[[float(v) for v in row] for row in poses[0]],
            q_start=[float(v) for v in q0],
        )
        if error is not None:  # keep what was acquired, then report the interruption
            log.warning("scan %s %s after %d frames; saved %s", ctx.job.id, outcome,
                        recon.n_frames, path)
            ctx.job.result = result
            raise error
        self.last_volume = vol  # with its compounding weights (NRRD keeps no coverage)
        ctx.progress(0.95, "return", "back to the start pose")
        self._move(ctx, q0, req.speed_scale)
        return result

    last_volume: Any = None

    # ------------------------------------------------------------------ needle guide
    def stylet_view(self, image: np.ndarray) -> StyletView:
        """Does this frame show the implanted stylet (calib.gates.scene)? Measured with the
        active probe calibration's scales, inside its image sector."""
        cal = slice_calibration(self.store, self.current_depth(), image.shape[:2])
        cad, g = self.config.guidance.needle_guide_cad, self.config.guidance.gates.needle
        return stylet_in_view(image, cal.sx_mm_per_px, cal.sy_mm_per_px, cal.mask,
                              cad.stylet_length_mm, g.stylet_view_window)

    def calibrate_needle(self, ctx: JobContext, req: CalibrateNeedleRequest
                         ) -> NeedleCalibrationResult:
        q0 = self._require_ready("calibrate_needle")
        T_insert = self.kin.fk(np.asarray(q0))
        ctx.progress(0.0, "look", "is the implanted stylet in view?")
        view = self.stylet_view(self._frame_at_rest(ctx, time.monotonic()).image)
        if not view.check.ok and not req.accept_out_of_bounds:
            raise WrongStateError(
                "calibrate_needle needs the stylet implanted through the guide at this pose, "
                f"in view: the frame shows {view.seen} ({view.check.line()}). Implant it "
                "(on the simulator: `trusbot sim scene stylet`); nothing was moved or stored",
                {"field": "scene", "needs": "stylet", "seen_mm": view.check.value})
        rz = math.degrees(q0[2])
        scan_req = ScanRequest(kind="rotary", start=rz - req.sweep_deg, stop=rz + req.sweep_deg,
                               step=req.step_deg, spacing_mm=req.spacing_mm)
        scan = self.scan(ctx, scan_req, save_as=f"{ctx.job.id}-stylet")
        ctx.progress(0.96, "fit", "finding the stylet in the volume")
        # the in-memory volume: its weights mark the voxels the fan covered, which the
        # background statistics of the stylet threshold must be taken from
        vol = self.last_volume if self.last_volume is not None else read_volume(scan.path)
        try:
            guide, fit = calibrate_needle_guide(vol, T_insert, req.g_nominal_P,
                                                needle_length_mm=req.needle_length_mm)
        except NeedleSegmentationError as exc:
            raise WrongStateError(f"no stylet found in the scan: {exc}; is the stylet "
                                  "implanted and in view?", {"field": "scene"}) from None
        report = GateReport.of("needle guide", [view.check]).merged(needle_guide_gates(
            fit, guide, voxel_size_mm(vol.spacing_mm), needle_bounds(self.config)))
        result = guide.to_dict()
        result["probe_calibration_id"] = scan.probe_calibration_id
        result["stylet_voxels"] = fit.n_voxels
        result["stylet_inlier_fraction"] = fit.inlier_fraction
        provenance = {"source": "calibrate_needle job", "job_id": ctx.job.id,
                      "scan": scan.model_dump(mode="json"),
                      "T_R_P_insert": T_insert.tolist(), "request": req.model_dump()}
        cal_id, active = store_gated(
            lambda r, p, a: self.store.save("needle", r, p, activate=a), "needle", result,
            provenance, report, req.accept_out_of_bounds, req.client)
        return NeedleCalibrationResult(
            calibration_id=cal_id, calibration=result, provenance=provenance, scan=scan.path,
            active=active, gates=gate_record(report, None))

    # ------------------------------------------------------------------ targeting
    def active_guide(self) -> tuple[NeedleGuideCalibration, str]:
        doc = self.store.load("needle")
        r = doc["result"]
        guide = NeedleGuideCalibration(
            g_P=np.asarray(r["g_P"]), q_P=np.asarray(r["q_P_mm"]),
            needle_length_mm=float(r.get("needle_length_mm", 200.0)),
        )
        return guide, str(doc["id"])

    def target_point(self, req: TargetRequest) -> np.ndarray:
        if (req.target_R_mm is None) == (req.volume is None):
            raise InvalidArgumentError("give either target_R_mm or volume + voxel",
                                       {"field": "target_R_mm"})
        if req.target_R_mm is not None:
            return np.asarray(req.target_R_mm, dtype=np.float64)
        if req.voxel is None:
            raise InvalidArgumentError("field 'voxel' is required with 'volume'",
                                       {"field": "voxel"})
        path = self.scans_dir / f"{req.volume}.nrrd"
        if not path.exists():
            raise NotFoundError(f"no scan {req.volume!r}", {"field": "volume"})
        vol = read_volume(path)
        ijk = np.asarray(req.voxel, dtype=np.float64)
        shape = np.asarray(vol.data.shape[:3])
        if np.any(ijk < 0) or np.any(ijk > shape - 1):
            raise OutOfLimitsError(f"voxel {req.voxel} outside the volume of shape "
                                   f"{list(vol.data.shape)}", {"field": "voxel"})
        return np.asarray(vol.voxel_to_R(ijk), dtype=np.float64).reshape(3)

    def solve_target(self, req: TargetRequest, q0: list[float]
                     ) -> tuple[np.ndarray, TargetingSolution, str]:
        """The target's point in R, a targeting solution within the joints' limits from
        ``q0`` and the active guide's id; refused (naming the field) when there is none. The
        door and the job both ask this."""
        p = self.target_point(req)
        guide, guide_id = self.active_guide()
        try:
            sol = solve_targeting(p, guide, self.kin, q0, limits=self._joint_limits(),
                                  needle_length_mm=req.needle_length_mm, mode=req.mode)
        except UnreachableTargetError as exc:
            text = str(exc) if "unreachable" in str(exc) else f"target unreachable: {exc}"
            raise OutOfLimitsError(text,
                                   {"field": "target", "distance_mm": exc.distance_mm}) from None
        except JointLimitError as exc:
            raise OutOfLimitsError(f"target needs {exc}",
                                   {"field": "target", "joint": exc.joint}) from None
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            raise InvalidArgumentError(f"target: {exc}", {"field": "target"}) from None
        return p, sol, guide_id

    def target(self, ctx: JobContext, req: TargetRequest) -> TargetResult:
        require_targeting_chain(self.store, "target")
        st = self.robot.state()
        p, sol, guide_id = self.solve_target(req, [j.position for j in st.joints])
        result = TargetResult(
            target_R_mm=[float(v) for v in p], q=[float(v) for v in sol.q],
            q_deg_mm=[math.degrees(sol.q[0]), math.degrees(sol.q[1]),
                      math.degrees(sol.q[2]), float(sol.q[3])],
            distance_mm=float(sol.distance_mm),
            insertion_depth_mm=float(sol.insertion_depth_mm),
            needle_length_mm=float(sol.needle_length_mm), mode=sol.mode,
            needle_calibration_id=guide_id,
            probe_calibration_id=self.store.active_ids().get("probe"),
            moved=False,
        )
        if req.move:
            self._require_ready("target")
            ctx.progress(0.2, "move", "aiming the needle guide")
            self._move(ctx, sol.q.tolist(), req.speed_scale)
            result = result.model_copy(update={
                "moved": True, "q_reached": [j.position for j in self.robot.state().joints]})
        return result
