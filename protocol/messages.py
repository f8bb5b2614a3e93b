"""Pydantic models of every request, reply, state and event on the wire.

Units are the service's internal ones: radians for the rotary joints (ry, rx, rz), millimetres
for the translation d and for poses. The CLI converts degrees at the edge.

Every model forbids extra fields and non-finite numbers, so a malformed request is refused
before it reaches the robot, with the offending field named.
"""

from __future__ import annotations

import math
from enum import StrEnum
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from protocol.errors import ErrorCode

ClientId = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")]
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]


class Message(BaseModel):
    """Base of every wire model: strict, closed, finite."""

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)


class Request(Message):
    """Base of every command request. ``client`` names the commanding client (audit, watchdog)."""

    client: ClientId = "anonymous"


class EmptyRequest(Request):
    """enable, disable, stop, clear_fault, state."""


class HomeRequest(Request):
    """Home all axes with the homing method of each joint's config."""

    watchdog_s: Annotated[float, Field(gt=0.0, le=60.0, allow_inf_nan=False)] = 30.0
    for_client: ClientId | None = None
    """Set by a delegate (the guidance service) to the client it moves the robot for: that
    client must command the robot, or becomes its commander while no one does."""


class MoveJointsRequest(Request):
    """Absolute joint-space move; ``q`` = (ry, rx, rz, d) in rad, rad, rad, mm."""

    q: Annotated[list[FiniteFloat], Field(min_length=1, max_length=16)]
    speed_scale: Annotated[float, Field(gt=0.0, le=1.0, allow_inf_nan=False)] = 1.0
    watchdog_s: Annotated[float, Field(gt=0.0, le=60.0, allow_inf_nan=False)] = 2.0
    for_client: ClientId | None = None
    """Set by a delegate (the guidance service) to the client it moves the robot for: that
    client must command the robot, or becomes its commander while no one does."""


class MovePoseRequest(Request):
    """Absolute move to a probe pose ``T_R_P`` (4x4, mm) solved by inverse kinematics."""

    T_R_P: Annotated[
        list[Annotated[list[FiniteFloat], Field(min_length=4, max_length=4)]],
        Field(min_length=4, max_length=4),
    ]
    speed_scale: Annotated[float, Field(gt=0.0, le=1.0, allow_inf_nan=False)] = 1.0
    watchdog_s: Annotated[float, Field(gt=0.0, le=60.0, allow_inf_nan=False)] = 2.0
    for_client: ClientId | None = None
    """Set by a delegate (the guidance service) to the client it moves the robot for: that
    client must command the robot, or becomes its commander while no one does."""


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
    result: dict[str, Any] | None = None
    error: ErrorReply | None = None


class JobReply(Message):
    job: JobStatus


class JobsReply(Message):
    jobs: list[JobStatus]


class JobRequest(Request):
    """``jobs`` (one job, or all when job_id is None) and ``cancel`` (the running job if None)."""

    job_id: Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]{1,64}$")] | None = None


class CalibrateProbeRequest(Request):
    n_poses: Annotated[int, Field(ge=8, le=200)] = 24
    depth_mm: Annotated[float, Field(gt=0.0, le=300.0, allow_inf_nan=False)] | None = None
    """Depth setting of the calibration; None: the scanner's current one."""
    second_depth_mm: Annotated[float, Field(gt=0.0, le=300.0, allow_inf_nan=False)] | None = 80.0
    """A second depth setting for the isocenter (eq. 3-4); None: use the CAD isocenter."""
    n_dual: Annotated[int, Field(ge=0, le=50)] = 4
    max_incidence_deg: Annotated[float, Field(gt=0.0, lt=60.0, allow_inf_nan=False)] = 20.0
    speed_scale: Annotated[float, Field(gt=0.0, le=1.0, allow_inf_nan=False)] = 1.0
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


class CalibrateHandEyeRequest(Request):
    """Fixed-probe hand-eye calibration (Vitrani & Morel) of an ``arm6`` system; None: the
    config's ``[guidance.handeye]`` counts and the scanner's current settings."""

    n_fit: Annotated[int, Field(ge=5, le=200)] | None = None
    n_validation: Annotated[int, Field(ge=0, le=100)] | None = None
    depth_mm: Annotated[float, Field(gt=0.0, le=300.0, allow_inf_nan=False)] | None = None
    gain_db: Annotated[float, Field(ge=-40.0, le=60.0, allow_inf_nan=False)] | None = None
    speed_scale: Annotated[float, Field(gt=0.0, le=1.0, allow_inf_nan=False)] = 1.0
    seed: Annotated[int, Field(ge=0, le=10_000)] = 0
    """Offset into the planner's low-discrepancy sequences (another, disjoint pose set)."""
    accept_out_of_bounds: bool = False
    """Store a result that fails its plausibility gates anyway (NOT activated; recorded in its
    provenance). Default: such a result is refused and nothing is stored."""


class CalibrationRequest(Request):
    """``calibration``: list, show or activate stored calibrations."""

    action: Literal["list", "show", "use"] = "list"
    kind: Literal["probe", "needle", "handeye"] | None = None
    id: Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]{1,64}$")] | None = None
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

    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]{1,64}$")]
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
    start: FiniteFloat = -60.0
    stop: FiniteFloat = 60.0
    step: Annotated[float, Field(gt=0.0, le=30.0, allow_inf_nan=False)] = 1.0
    spacing_mm: Annotated[float, Field(ge=0.1, le=5.0, allow_inf_nan=False)] = 0.5
    method: Literal["nearest", "trilinear"] = "nearest"
    speed_scale: Annotated[float, Field(gt=0.0, le=1.0, allow_inf_nan=False)] = 1.0
    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]{1,64}$")] | None = None
    """File stem of the NRRD under the scans folder (default: the job id)."""


class CalibrateNeedleRequest(Request):
    """Scan the implanted stylet segment (rotary ± ``sweep_deg``) and fit the guide (III-B)."""

    sweep_deg: Annotated[float, Field(gt=0.0, le=60.0, allow_inf_nan=False)] = 15.0
    step_deg: Annotated[float, Field(gt=0.0, le=10.0, allow_inf_nan=False)] = 1.0
    spacing_mm: Annotated[float, Field(ge=0.1, le=2.0, allow_inf_nan=False)] = 0.5
    needle_length_mm: Annotated[float, Field(gt=0.0, le=500.0, allow_inf_nan=False)] = 200.0
    """Length of the needle the stylet segment stands for (for λ, the offset of others)."""
    g_nominal_P: Vec3 = Field(default_factory=lambda: [0.0, 0.0, 1.0])
    accept_out_of_bounds: bool = False
    """Store a result that fails its plausibility gates anyway (NOT activated; recorded in its
    provenance). Default: such a result is refused and nothing is stored."""


class TargetRequest(Request):
    """Aim the needle guide at a target: a point in R (mm) or a voxel of a stored scan."""

    target_R_mm: Vec3 | None = None
    volume: Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]{1,64}$")] | None = None
    voxel: Annotated[list[Annotated[float, Field(allow_inf_nan=False)]],
                     Field(min_length=3, max_length=3)] | None = None
    needle_length_mm: Annotated[float, Field(gt=0.0, le=500.0, allow_inf_nan=False)] | None = None
    mode: Literal["line", "tip"] = "line"
    move: bool = True
    speed_scale: Annotated[float, Field(gt=0.0, le=1.0, allow_inf_nan=False)] = 1.0


Experiment = Literal["string_grid", "reversed", "direct"]
ALL_EXPERIMENTS: tuple[Experiment, ...] = ("string_grid", "reversed", "direct")


class ValidateRequest(Request):
    experiments: list[Experiment] = Field(default_factory=lambda: list(ALL_EXPERIMENTS))
    report_dir: Annotated[str, Field(min_length=1, max_length=4096)] = "var/report"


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
