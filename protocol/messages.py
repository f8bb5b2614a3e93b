"""Pydantic models of every request, reply, state and event on the wire.

Units are the service's internal ones: radians for the rotary joints (ry, rx, rz), millimetres
for the translation d and for poses. The CLI converts degrees at the edge.

Every model forbids extra fields and non-finite numbers, so a malformed request is refused
before it reaches the robot, with the offending field named. Each request model also carries its
physical bounds (speeds, durations, watchdogs, scan ranges and steps, counts, depths, names):
the constants of ``protocol.limits`` in the field declarations, and the bounds that depend on
the robot's configuration in ``model_validator`` checks that read the service's
:class:`~protocol.limits.RequestLimits` from the validation context (DESIGN.md safety 16).
"""

from __future__ import annotations

import math
from enum import StrEnum
from typing import Annotated, Any, Literal

from pydantic import Field, ValidationInfo, model_validator

from protocol.base import Message
from protocol.errors import ErrorCode
from protocol.limits import (
    HOME_WATCHDOG_MIN_S,
    MAX_COORD_MM,
    MAX_SCAN_STEPS,
    MAX_VOXEL_INDEX,
    ROTATION_TOLERANCE,
    SCAN_STEP_MIN,
    SPEED_SCALE_MIN,
    WATCHDOG_LOOP_PERIODS,
    WATCHDOG_MAX_S,
    WATCHDOG_MIN_S,
    RequestLimits,
    door_error,
    limits_of,
)
from protocol.results import JobResult

ClientId = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")]
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
Name = Annotated[str, Field(pattern=r"^[A-Za-z0-9_-][A-Za-z0-9_.-]{0,63}$")]
"""A name a request gives to something the service stores (a scan, a report) or looks up (a
job, a calibration): one plain key chunk that cannot start with a dot, so it can never name a
path outside the service's own folder."""
SpeedScale = Annotated[float, Field(ge=SPEED_SCALE_MIN, le=1.0, allow_inf_nan=False)]
"""Fraction of each joint's velocity and acceleration limits a move may use."""
Watchdog = Annotated[float, Field(ge=WATCHDOG_MIN_S, le=WATCHDOG_MAX_S, allow_inf_nan=False)]
Coordinate = Annotated[float, Field(ge=-MAX_COORD_MM, le=MAX_COORD_MM, allow_inf_nan=False)]
DepthMm = Annotated[float, Field(ge=1.0, le=300.0, allow_inf_nan=False)]
"""A scanner depth setting (mm); the service checks it is one its scanner has."""


def _check_watchdog(value: float, lim: RequestLimits | None, field: str = "watchdog_s") -> None:
    if lim is not None and value < lim.watchdog_min_s:
        raise door_error(
            "out_of_limits",
            f"field '{field}': {value:g} s is shorter than {lim.watchdog_min_s:g} s "
            f"({WATCHDOG_LOOP_PERIODS} control-loop periods)",
            field=field, value=value, limit=lim.watchdog_min_s,
        )


class Request(Message):
    """Base of every command request. ``client`` names the commanding client (audit, watchdog)."""

    client: ClientId = "anonymous"


class EmptyRequest(Request):
    """enable, disable, stop, clear_fault, state."""


class HomeRequest(Request):
    """Home all axes with the homing method of each joint's config."""

    watchdog_s: Annotated[
        float, Field(ge=HOME_WATCHDOG_MIN_S, le=WATCHDOG_MAX_S, allow_inf_nan=False)
    ] = 30.0
    """Homing must end within this (else FAULT)."""
    for_client: ClientId | None = None
    """Set by a delegate (the guidance service) to the client it moves the robot for: that
    client must command the robot, or becomes its commander while no one does."""


class MoveJointsRequest(Request):
    """Absolute joint-space move; ``q`` = (ry, rx, rz, d) in rad, rad, rad, mm."""

    q: Annotated[list[FiniteFloat], Field(min_length=1, max_length=16)]
    speed_scale: SpeedScale = 1.0
    watchdog_s: Watchdog = 2.0
    for_client: ClientId | None = None
    """Set by a delegate (the guidance service) to the client it moves the robot for: that
    client must command the robot, or becomes its commander while no one does."""

    @model_validator(mode="after")
    def _door(self, info: ValidationInfo) -> MoveJointsRequest:
        lim = limits_of(info.context)
        if lim is not None:
            lim.check_q(list(self.q))
            _check_watchdog(self.watchdog_s, lim)
        return self


class MovePoseRequest(Request):
    """Absolute move to a probe pose ``T_R_P`` (4x4, mm) solved by inverse kinematics."""

    T_R_P: Annotated[
        list[Annotated[list[FiniteFloat], Field(min_length=4, max_length=4)]],
        Field(min_length=4, max_length=4),
    ]
    speed_scale: SpeedScale = 1.0
    watchdog_s: Watchdog = 2.0
    for_client: ClientId | None = None
    """Set by a delegate (the guidance service) to the client it moves the robot for: that
    client must command the robot, or becomes its commander while no one does."""

    @model_validator(mode="after")
    def _door(self, info: ValidationInfo) -> MovePoseRequest:
        T = self.T_R_P
        if any(abs(T[3][c] - (1.0 if c == 3 else 0.0)) > ROTATION_TOLERANCE for c in range(4)):
            raise door_error("invalid_argument",
                             f"field 'T_R_P': the last row must be [0, 0, 0, 1], got {T[3]}",
                             field="T_R_P.3")
        for r in range(3):
            if abs(T[r][3]) > MAX_COORD_MM:
                raise door_error(
                    "out_of_limits",
                    f"field 'T_R_P.{r}.3': translation {T[r][3]:g} mm exceeds "
                    f"±{MAX_COORD_MM:g} mm", field=f"T_R_P.{r}.3", limit=MAX_COORD_MM)
            for c in range(3):
                if abs(T[r][c]) > 1.0 + ROTATION_TOLERANCE:
                    raise door_error("invalid_argument", "field 'T_R_P': the rotation block is "
                                     f"not orthonormal (|R[{r}][{c}]| = {abs(T[r][c]):g} > 1)",
                                     field=f"T_R_P.{r}.{c}")
        for a in range(3):
            for b in range(3):
                dot = sum(T[k][a] * T[k][b] for k in range(3))
                if abs(dot - (1.0 if a == b else 0.0)) > ROTATION_TOLERANCE:
                    raise door_error(
                        "invalid_argument",
                        f"field 'T_R_P': the rotation block is not orthonormal (columns {a} "
                        f"and {b}: dot product {dot:.3g}; tolerance {ROTATION_TOLERANCE:g})",
                        field="T_R_P", limit=ROTATION_TOLERANCE)
        det = (T[0][0] * (T[1][1] * T[2][2] - T[1][2] * T[2][1])
               - T[0][1] * (T[1][0] * T[2][2] - T[1][2] * T[2][0])
               + T[0][2] * (T[1][0] * T[2][1] - T[1][1] * T[2][0]))
        if det < 0.0:
            raise door_error("invalid_argument",
                             "field 'T_R_P': the rotation block is a reflection (det < 0)",
                             field="T_R_P")
        _check_watchdog(self.watchdog_s, limits_of(info.context))
        return self


class SetInterlockRequest(Request):
    needle_inserted: bool


class TakeControlRequest(Request):
    """Take command of the robot from another client: explicit, with a reason for the log."""

    reason: str = Field(min_length=1, max_length=200)


class RobotMode(StrEnum):
    """The robot service's own state (not a drive's CiA 402 state)."""

    STARTING = "starting"  # drives not all read yet: enable refused (safety 12)
    DISABLED = "disabled"
    ENABLED = "enabled"  # powered, holding position
    HOMING = "homing"
    MOVING = "moving"
    STOPPED = "stopped"  # stop latched until clear_fault (safety 11)
    FAULT = "fault"  # latched until clear_fault (safety 7)


class DriveState(Message):
    node_id: int
    cia402_state: str
    statusword: int
    mode_display: int
    following_error_counts: int
    heartbeat_age_s: float | None
    online: bool
    emcy_code: int | None = None


class JointState(Message):
    name: str
    unit: str  # "rad" or "mm"
    position: float
    velocity: float
    setpoint: float
    lower_limit: float
    upper_limit: float
    homed: bool
    drive: DriveState

    def from_user(self, value: float) -> float:
        """A value as people type it (degrees for a rotary joint, mm for a linear one) in this
        joint's unit on the wire (rad or mm)."""
        return math.radians(value) if self.unit == "rad" else float(value)


class FaultInfo(Message):
    source: str
    code: int | None
    message: str
    wall_time: float


class Interlocks(Message):
    needle_inserted: bool = False


class MotionProgress(Message):
    move_id: int
    kind: str  # "move" or "home"
    goal: list[float]
    fraction: float
    elapsed_s: float
    duration_s: float


class RobotState(Message):
    system: str
    seq: int
    mono_time: float
    wall_time: float
    mode: RobotMode
    homed: bool
    joints: list[JointState]
    interlocks: Interlocks
    faults: list[FaultInfo]
    motion: MotionProgress | None = None
    last_motion: dict[str, Any] | None = None
    """How the last move or homing ended: move_id, kind, result (done, held, stopped, fault)."""
    commander: str | None = None
    T_R_P: list[list[float]] | None = None
    loop_rate_hz: float
    loop_overruns: int


class CommandReply(Message):
    """Reply to a command that changes state: what was done and the state right after."""

    command: str
    message: str
    state: RobotState
    move_id: int | None = None
    duration_s: float | None = None


class MoveAccepted(CommandReply):
    """Reply to ``home``, ``move_joints`` and ``move_pose``: the motion was accepted and has
    started; ``move_id`` names it in the state's ``motion`` and ``last_motion``,
    ``duration_s`` is its planned duration (s)."""

    move_id: int
    duration_s: FiniteFloat


class Event(Message):
    """Published on ``robot/event`` and written to the audit log."""

    seq: int
    mono_time: float
    wall_time: float
    kind: str  # command, rejection, state, fault, emcy, ...
    message: str
    details: dict[str, Any] = Field(default_factory=dict)


class ErrorReply(Message):
    code: ErrorCode
    message: str
    details: dict[str, Any] = Field(default_factory=dict)


class FrameInfo(Message):
    """Metadata of a frame: the attachment of ``guidance/frame`` samples and of FrameReply.

    ``T_R_P`` and ``joints`` are the robot's MEASURED state closest before acquisition (None when
    no robot state was known); ``robot_age_s`` is how old that state was at acquisition.
    """

    seq: int
    timestamp_s: float
    wall_time_s: float
    width: int
    height: int
    dropped: int
    depth_mm: float | None
    source: str
    T_R_P: list[list[float]] | None = None
    joints: list[float] | None = None
    robot_moving: bool | None = None
    robot_age_s: float | None = None


class FrameReply(Message):
    info: FrameInfo
    png_base64: str


class JobState(StrEnum):
    RUNNING = "running"
    DONE = "done"
    FAILED = "failed"
    CANCELLED = "cancelled"


class JobProgress(Message):
    """Published on ``guidance/job/<id>/progress`` and returned by ``jobs``."""

    job_id: str
    kind: str
    state: JobState
    fraction: float
    stage: str
    message: str
    mono_time: float
    wall_time: float


class JobStatus(Message):
    progress: JobProgress
    result: JobResult | None = None
    """What the job made, typed by its kind (:mod:`protocol.results`); a failed or cancelled
    scan keeps the result of what it acquired."""
    error: ErrorReply | None = None


class JobReply(Message):
    job: JobStatus


class JobsReply(Message):
    jobs: list[JobStatus]
    instance: str | None = None
    """The answering guidance service's instance id: a launcher's readiness check verifies it
    is the instance it started, not a stale one on the same endpoint."""


class JobRequest(Request):
    """``jobs`` (one job, or all when job_id is None) and ``cancel`` (the running job if None)."""

    job_id: Name | None = None


class CalibrateProbeRequest(Request):
    n_poses: Annotated[int, Field(ge=8, le=200)] = 24
    depth_mm: DepthMm | None = None
    """Depth setting of the calibration; None: the scanner's current one."""
    second_depth_mm: DepthMm | None = 80.0
    """A second depth setting for the isocenter (eq. 3-4); None: use the CAD isocenter."""
    n_dual: Annotated[int, Field(ge=0, le=50)] = 4
    max_incidence_deg: Annotated[float, Field(ge=5.0, lt=60.0, allow_inf_nan=False)] = 20.0
    """Largest angle between the beam and the plane's normal; below 5° the calibration
    workspace holds too few poses to observe the calibration."""
    speed_scale: SpeedScale = 1.0
    seed: Annotated[int, Field(ge=0, le=2**31)] = 0
    speed_of_sound_m_s: Annotated[float, Field(ge=1300.0, le=1700.0,
                                               allow_inf_nan=False)] | None = None
    """The calibration medium's speed of sound (m/s); None: ``water_temperature_c``, else the
    configuration's ``[guidance.calibration_medium]``."""
    water_temperature_c: Annotated[float, Field(ge=0.0, le=60.0,
                                                allow_inf_nan=False)] | None = None
    """The tank's water temperature (°C), when no speed is given."""
    accept_out_of_bounds: bool = False
    """Store a result that fails its plausibility gates anyway (NOT activated; recorded in its
    provenance). Default: such a result is refused and nothing is stored."""

    @model_validator(mode="after")
    def _door(self) -> CalibrateProbeRequest:
        if self.depth_mm is not None and self.second_depth_mm == self.depth_mm:
            raise door_error("invalid_argument", "field 'second_depth_mm' must differ from "
                             f"depth_mm ({self.depth_mm:g} mm)", field="second_depth_mm")
        if self.n_dual > self.n_poses:
            raise door_error("invalid_argument", f"field 'n_dual': {self.n_dual} dual-depth "
                             f"poses exceed n_poses = {self.n_poses}", field="n_dual",
                             limit=self.n_poses)
        return self


class CalibrateHandEyeRequest(Request):
    """Fixed-probe hand-eye calibration (Vitrani & Morel) of an ``arm6`` system; None: the
    config's ``[guidance.handeye]`` counts and the scanner's current settings."""

    n_fit: Annotated[int, Field(ge=5, le=200)] | None = None
    n_validation: Annotated[int, Field(ge=0, le=100)] | None = None
    depth_mm: DepthMm | None = None
    gain_db: Annotated[float, Field(ge=-40.0, le=60.0, allow_inf_nan=False)] | None = None
    speed_scale: SpeedScale = 1.0
    seed: Annotated[int, Field(ge=0, le=10_000)] = 0
    """Offset into the planner's low-discrepancy sequences (another, disjoint pose set)."""
    accept_out_of_bounds: bool = False
    """Store a result that fails its plausibility gates anyway (NOT activated; recorded in its
    provenance). Default: such a result is refused and nothing is stored."""


class CalibrationRequest(Request):
    """``calibration``: list, show or activate stored calibrations."""

    action: Literal["list", "show", "use"] = "list"
    kind: Literal["probe", "needle", "handeye"] | None = None
    id: Name | None = None
    accept_out_of_bounds: bool = False
    """``use``: activate a calibration stored out of bounds (targeting refuses it anyway)."""


class CalibrationReply(Message):
    calibrations: list[dict[str, Any]] = Field(default_factory=list)
    calibration: dict[str, Any] | None = None
    active: dict[str, str] = Field(default_factory=dict)


Vec3 = Annotated[list[FiniteFloat], Field(min_length=3, max_length=3)]


class VolumeRequest(Request):
    """``volume``: a stored scan's voxels, for a workstation that cannot read the guidance
    computer's disk."""

    name: Name
    """The scan's name (its NRRD's stem under the scans folder)."""


class VolumeReply(Message):
    """A volume in R: ``data[i, j, k]`` C-ordered, zlib-compressed, base64; the grid as in
    calib.reconstruct.VolumeGrid (origin = centre of voxel 0, directions' columns = the index
    axes in R)."""

    name: str
    shape: Annotated[list[Annotated[int, Field(ge=1)]], Field(min_length=3, max_length=3)]
    dtype: Literal["uint8", "float32"]
    spacing_mm: Vec3
    origin_mm: Vec3
    directions: Annotated[list[Vec3], Field(min_length=3, max_length=3)]
    data_zlib_base64: str
    metadata: dict[str, str] = Field(default_factory=dict)
    """The scan's provenance (the NRRD's ``trusbot_`` fields: probe calibration id, ...)."""



class ScanRequest(Request):
    """A robotic 3-D scan. Rotary: rz (about the probe axis) from ``start`` to ``stop`` by
    ``step`` degrees; linear: d (along the insertion axis) in mm. Other joints stay put."""

    kind: Literal["rotary", "linear"] = "rotary"
    start: Annotated[float, Field(ge=-1000.0, le=1000.0, allow_inf_nan=False)] = -60.0
    stop: Annotated[float, Field(ge=-1000.0, le=1000.0, allow_inf_nan=False)] = 60.0
    step: Annotated[float, Field(ge=SCAN_STEP_MIN, le=30.0, allow_inf_nan=False)] = 1.0
    spacing_mm: Annotated[float, Field(ge=0.1, le=5.0, allow_inf_nan=False)] = 0.5
    method: Literal["nearest", "trilinear"] = "nearest"
    speed_scale: SpeedScale = 1.0
    name: Name | None = None
    """File stem of the NRRD under the scans folder (default: the job id)."""

    @property
    def n_steps(self) -> int:
        """Poses the scan visits: ``start``, then every ``step`` towards ``stop``."""
        return math.floor(abs(self.stop - self.start) / self.step + 1e-9) + 1

    @model_validator(mode="after")
    def _door(self, info: ValidationInfo) -> ScanRequest:
        if self.n_steps > MAX_SCAN_STEPS:
            raise door_error(
                "out_of_limits",
                f"field 'step': {self.n_steps} scan steps from {self.start:g} to {self.stop:g} "
                f"by {self.step:g} exceed the limit of {MAX_SCAN_STEPS}",
                field="step", steps=self.n_steps, limit=MAX_SCAN_STEPS)
        lim = limits_of(info.context)
        joint = lim.scan_joints.get(self.kind) if lim is not None else None
        if lim is not None and joint is not None:
            j = lim.joints[joint]
            to_wire = math.radians if self.kind == "rotary" else float
            for name in ("start", "stop"):
                v = float(getattr(self, name))
                if not j.lower <= to_wire(v) <= j.upper:
                    raise door_error(
                        "out_of_limits",
                        f"field '{name}': the scan reaches {j.name} = {j.shown(to_wire(v))}, "
                        f"outside its limits {j.range_shown()}",
                        field=name, joint=j.name, value=v, lower=j.lower, upper=j.upper)
        return self


class CalibrateNeedleRequest(Request):
    """Scan the implanted stylet segment (rotary ± ``sweep_deg``) and fit the guide (III-B)."""

    sweep_deg: Annotated[float, Field(ge=0.1, le=60.0, allow_inf_nan=False)] = 15.0
    step_deg: Annotated[float, Field(ge=SCAN_STEP_MIN, le=10.0, allow_inf_nan=False)] = 1.0
    spacing_mm: Annotated[float, Field(ge=0.1, le=2.0, allow_inf_nan=False)] = 0.5
    needle_length_mm: Annotated[float, Field(ge=1.0, le=500.0, allow_inf_nan=False)] = 200.0
    """Length of the needle the stylet segment stands for (for λ, the offset of others)."""
    g_nominal_P: Annotated[
        list[Annotated[float, Field(ge=-1.0, le=1.0, allow_inf_nan=False)]],
        Field(min_length=3, max_length=3),
    ] = Field(default_factory=lambda: [0.0, 0.0, 1.0])
    """The guide's nominal direction in P (normalised; each component in [-1, 1])."""
    accept_out_of_bounds: bool = False
    """Store a result that fails its plausibility gates anyway (NOT activated; recorded in its
    provenance). Default: such a result is refused and nothing is stored."""

    @property
    def n_steps(self) -> int:
        return math.floor(2.0 * self.sweep_deg / self.step_deg + 1e-9) + 1

    @model_validator(mode="after")
    def _door(self) -> CalibrateNeedleRequest:
        if self.n_steps > MAX_SCAN_STEPS:
            raise door_error(
                "out_of_limits",
                f"field 'step_deg': {self.n_steps} steps over ±{self.sweep_deg:g} deg exceed "
                f"the limit of {MAX_SCAN_STEPS}", field="step_deg", steps=self.n_steps,
                limit=MAX_SCAN_STEPS)
        norm = math.sqrt(sum(x * x for x in self.g_nominal_P))
        if norm < 0.1:
            raise door_error("invalid_argument", f"field 'g_nominal_P': {self.g_nominal_P} is "
                             "not a direction (norm below 0.1)", field="g_nominal_P", limit=0.1)
        return self


class TargetRequest(Request):
    """Aim the needle guide at a target: a point in R (mm) or a voxel of a stored scan."""

    target_R_mm: Annotated[list[Coordinate], Field(min_length=3, max_length=3)] | None = None
    volume: Name | None = None
    voxel: Annotated[
        list[Annotated[float, Field(ge=0.0, le=MAX_VOXEL_INDEX, allow_inf_nan=False)]],
        Field(min_length=3, max_length=3),
    ] | None = None
    needle_length_mm: Annotated[float, Field(ge=1.0, le=500.0, allow_inf_nan=False)] | None = None
    mode: Literal["line", "tip"] = "line"
    move: bool = True
    speed_scale: SpeedScale = 1.0

    @model_validator(mode="after")
    def _door(self) -> TargetRequest:
        if (self.target_R_mm is None) == (self.volume is None):
            raise door_error("invalid_argument", "give either target_R_mm or volume + voxel",
                             field="target_R_mm")
        if self.volume is not None and self.voxel is None:
            raise door_error("invalid_argument", "field 'voxel' is required with 'volume'",
                             field="voxel")
        if self.voxel is not None and self.volume is None:
            raise door_error("invalid_argument", "field 'voxel' needs 'volume' (the scan it "
                             "indexes)", field="volume")
        return self


Experiment = Literal["string_grid", "reversed", "direct"]
ALL_EXPERIMENTS: tuple[Experiment, ...] = ("string_grid", "reversed", "direct")


class ValidateRequest(Request):
    experiments: Annotated[list[Experiment], Field(min_length=1, max_length=3)] = Field(
        default_factory=lambda: list(ALL_EXPERIMENTS))
    report: Name | None = None
    """The report's name: its files go to ``<storage_dir>/reports/<report>/`` on the guidance
    computer (default: the job id). A request names its output, never a path."""


class SimSceneRequest(Request):
    """Simulator only: swap the phantom in the tank (what a lab technician does)."""

    scene: Literal["plane", "grid", "gelatin", "stylet"]


REQUEST_MODELS: dict[str, type[Request]] = {
    "take_control": TakeControlRequest,
    "enable": EmptyRequest,
    "disable": EmptyRequest,
    "home": HomeRequest,
    "move_joints": MoveJointsRequest,
    "move_pose": MovePoseRequest,
    "stop": EmptyRequest,
    "clear_fault": EmptyRequest,
    "set_interlock": SetInterlockRequest,
    "state": EmptyRequest,
}
