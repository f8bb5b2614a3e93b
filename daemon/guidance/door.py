"""The guidance service's door: a job request is checked in full before a job id is returned
(DESIGN.md safety 16) — no other job running, the robot enabled and homed, the scanner's
settings, the calibrations it needs and the plan it implies (scan poses within the joints'
limits, step and voxel counts, targeting reachability). What is refused here has moved
nothing and latched nothing; a job that fails after acceptance fails for a reason only the
run itself could find (a frame without the line, a drive fault), and stops the robot.

The request models already refused what their fields and the robot's configuration alone rule
out (``protocol.limits``); what is left here needs the robot's current state, the stored
calibrations or the scanner.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from pydantic import ValidationError
from pydantic_core import PydanticCustomError

from calib.kinematics import JointLimits
from config.models import RobotConfig
from daemon.guidance.jobs import JobRunner
from daemon.guidance.scan_job import GuidanceJobs
from daemon.guidance.validate_job import TABLE_I_ORIENTATIONS_DEG, ValidationSettings
from daemon.robot.trajectory import JointTrajectory
from protocol.client import RobotClient
from protocol.codec import door_refusal
from protocol.errors import (
    BusyError,
    InvalidArgumentError,
    NotPermittedError,
    OutOfLimitsError,
    WrongStateError,
)
from protocol.limits import RequestLimits
from protocol.messages import (
    CalibrateNeedleRequest,
    RobotMode,
    RobotState,
    ScanRequest,
    TargetRequest,
    ValidateRequest,
)


def require_idle(jobs: JobRunner) -> None:
    """One job at a time (one robot): refused before anything else is looked at."""
    busy = jobs.running()
    if busy is not None:
        raise BusyError(f"job {busy.id} ({busy.kind}) is running; cancel it or wait",
                        {"job_id": busy.id})


def require_ready(robot: RobotClient, what: str, client: str,
                  ready: bool = True) -> RobotState:
    """The robot's state, refused when ``client`` may not start a job (someone else commands
    the robot) or, with ``ready``, when it is not enabled and homed as a moving job needs."""
    st = robot.state()
    if st.commander is not None and st.commander != client:
        raise NotPermittedError(
            f"cannot start {what}: the robot is commanded by {st.commander!r}; "
            "take_control first (it is logged)",
            {"commander": st.commander, "client": client},
        )
    if ready and (st.mode is not RobotMode.ENABLED or not st.homed):
        raise WrongStateError(
            f"{what} needs the robot enabled and homed (it is {st.mode.value}"
            f"{'' if st.homed else ', not homed'})",
            {"mode": st.mode.value, "homed": st.homed},
        )
    return st


def depth_settings(config: RobotConfig, sim_world: Any) -> tuple[float, ...]:
    """The scanner's depth settings (mm): the simulated probe's, or the one configured for a
    real scanner (set by hand on it)."""
    probe = getattr(sim_world, "probe", None)
    depths = getattr(probe, "depths", None)
    if depths:
        return tuple(sorted(float(d) for d in depths))
    return (float(config.guidance.grabber.depth_mm),)


def check_depth(field: str, depth_mm: float, settings: Sequence[float]) -> None:
    if float(depth_mm) not in settings:
        raise InvalidArgumentError(
            f"field '{field}': {depth_mm:g} mm is not a depth setting of this scanner "
            f"(it has {', '.join(f'{d:g}' for d in settings)} mm)",
            {"field": field, "value": depth_mm, "settings": list(settings)},
        )


def check_probe_depths(depth_mm: float | None, second_depth_mm: float | None,
                       current_mm: float, settings: Sequence[float], drivable: bool) -> None:
    """calibrate_probe's depths: each a setting of the scanner; on a scanner set by hand the
    first must be the current one (a second one is then skipped: the CAD isocenter)."""
    depth = current_mm if depth_mm is None else depth_mm
    check_depth("depth_mm", depth, settings)
    if not drivable and depth != current_mm:
        raise InvalidArgumentError(
            f"field 'depth_mm': this scanner's depth is set by hand ({current_mm:g} mm); set it "
            "on the scanner and in [guidance.grabber]", {"field": "depth_mm"})
    if second_depth_mm is not None and drivable:
        check_depth("second_depth_mm", second_depth_mm, settings)
        if second_depth_mm == depth:
            raise InvalidArgumentError(
                f"field 'second_depth_mm' must differ from the depth in use ({depth:g} mm)",
                {"field": "second_depth_mm"})


def check_scanner(depth_mm: float | None, gain_db: float | None, settings: Sequence[float],
                  config: RobotConfig, drivable: bool) -> None:
    """calibrate_handeye's scanner settings: a depth the scanner has; on a scanner set by
    hand, only its configured depth and gain."""
    if depth_mm is not None:
        check_depth("depth_mm", depth_mm, settings)
    if drivable:
        return
    g = config.guidance.grabber
    for name, want, have in (("depth_mm", depth_mm, g.depth_mm), ("gain_db", gain_db, g.gain_db)):
        if want is not None and want != have:
            raise InvalidArgumentError(
                f"field '{name}': this scanner's settings are set by hand ({have:g}); set it "
                "on the scanner and in [guidance.grabber]", {"field": name})


def _sweep_about(gj: GuidanceJobs, rz_deg: float, half_deg: float, step_deg: float,
                 spacing_mm: float, q0: list[float], limits: RequestLimits,
                 field: str, what: str) -> None:
    """A rotary sweep rz ± ``half_deg`` from ``q0``: within rz's limits, its volume bounded."""
    try:
        scan = ScanRequest.model_validate(
            {"kind": "rotary", "start": rz_deg - half_deg, "stop": rz_deg + half_deg,
             "step": step_deg, "spacing_mm": spacing_mm}, context={"limits": limits})
    except ValidationError as exc:
        err = door_refusal(ScanRequest, exc)
        raise type(err)(
            f"field '{field}': {what} (±{half_deg:g} deg about rz = {rz_deg:.2f} deg): "
            f"{err.message.removeprefix('invalid ScanRequest: ')}",
            {**err.details, "field": field, "fields": [field]},
        ) from None
    gj.plan_scan(scan, q0)


def check_needle(gj: GuidanceJobs, req: CalibrateNeedleRequest, q0: list[float],
                 limits: RequestLimits) -> None:
    """The stylet sweep (rz ± sweep_deg about the current rz) within rz's limits, and its
    volume within bounds."""
    _sweep_about(gj, math.degrees(q0[2]), req.sweep_deg, req.step_deg, req.spacing_mm, q0,
                 limits, "sweep_deg", "the stylet sweep")


def check_validation(gj: GuidanceJobs, req: ValidateRequest, q0: list[float],
                     limits: RequestLimits) -> None:
    """The poses the experiments visit from the reference pose (the current joints): the
    string grid's and the gelatin's rotary scans, Table I's orientations."""
    s = ValidationSettings()
    q_ref = list(s.reference_q) if s.reference_q is not None else list(q0)
    for name in dict.fromkeys(req.experiments):
        if name in ("string_grid", "direct"):
            _sweep_about(gj, math.degrees(q_ref[2]), s.scan_half_range_deg, s.scan_step_deg,
                         s.spacing_mm, q_ref, limits, "experiments",
                         f"the {name} experiment's scan")
        elif name == "reversed":
            for ry, rx, rz in TABLE_I_ORIENTATIONS_DEG:
                q = [math.radians(ry), math.radians(rx), math.radians(rz), float(q_ref[3])]
                try:
                    limits.check_q(q)
                except PydanticCustomError as exc:
                    raise OutOfLimitsError(
                        f"field 'experiments': the reversed experiment's orientation "
                        f"({ry:g}, {rx:g}, {rz:g}) deg: {exc.message()}",
                        {"field": "experiments"}) from None


def move_duration_s(config: RobotConfig, q_from: Sequence[float], q_to: Sequence[float],
                    speed_scale: float) -> float:
    """The planned duration of the robot's move ``q_from`` → ``q_to`` at ``speed_scale``
    (the trajectory the robot service will plan, daemon/robot/trajectory.py)."""
    v = np.array([j.max_velocity for j in config.joints]) * speed_scale
    a = np.array([j.max_accel for j in config.joints]) * speed_scale
    return float(JointTrajectory(np.asarray(q_from, dtype=np.float64),
                                 np.asarray(q_to, dtype=np.float64), v, a).duration_s)


def check_moves(config: RobotConfig, moves: Sequence[tuple[Sequence[float], Sequence[float]]],
                speed_scale: float, what: str) -> None:
    """Each move within the robot's longest accepted move (``[loop] max_move_s``) at the
    request's ``speed_scale``: otherwise the robot would refuse it in the middle of the job."""
    limit = config.loop.max_move_s
    worst = max((move_duration_s(config, a, b, speed_scale) for a, b in moves), default=0.0)
    if worst > limit:
        need = math.ceil(1020.0 * speed_scale * worst / limit) / 1000.0
        hint = f"; speed_scale >= {need:g} fits" if need <= 1.0 else ""
        raise OutOfLimitsError(
            f"field 'speed_scale': at {speed_scale:g} {what} takes up to {worst:.3g} s, longer "
            f"than the {limit:g} s the robot accepts (loop.max_move_s){hint}",
            {"field": "speed_scale", "value": speed_scale, "duration_s": worst,
             "limit_s": limit})


def scan_moves(q0: Sequence[float], steps: Sequence[Sequence[float]]
               ) -> list[tuple[Sequence[float], Sequence[float]]]:
    """The distinct moves of a scan: to its first pose, one step, back to the start."""
    moves = [(q0, steps[0]), (steps[-1], q0)]
    if len(steps) > 1:
        moves.append((steps[0], steps[1]))
    return moves


def box_corners(limits: JointLimits) -> tuple[list[float], list[float]]:
    """The two opposite corners of a joint box (a move between them is the box's longest)."""
    return list(limits.lower), list(limits.upper)


def check_target(gj: GuidanceJobs, req: TargetRequest, q0: list[float]) -> None:
    """The target's point (a voxel inside its scan), the active guide, and a targeting
    solution within the joints' limits from the current joints."""
    _p, sol, _guide_id = gj.solve_target(req, q0)
    if req.move:
        check_moves(gj.config, [(q0, sol.q.tolist())], req.speed_scale, "the aiming move")
