"""Configuration of the services: one pydantic model, loaded from one explicit TOML file.

Nothing is merged from the environment or home directories. A wrong file fails at start with a
message that names the field (``joints.2.upper_deg: ...``). Angles are written in degrees in the
file (the ``_deg`` fields) and converted to radians here; nothing inside uses degrees.
"""

from __future__ import annotations

import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from drivers.eds import TRUSBOT_DRIVE_EDS
from protocol.zenoh_config import ZenohSettings

CAN_INTERFACES = (
    "socketcan",
    "virtual",
    "pcan",
    "kvaser",
    "slcan",
    "vector",
    "ixxat",
    "neovi",
    "nican",
    "serial",
    "canalystii",
    "gs_usb",
    "systec",
    "udp_multicast",
    "seeedstudio",
    "socketcand",
    "etas",
    "nixnet",
    "cantact",
    "usb2can",
    "robotell",
    "iscan",
)


class ConfigError(ValueError):
    """A configuration file that cannot be used; the message names the file and the field."""


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


class SystemSettings(Strict):
    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]+$")] = "sim"


class CanSettings(Strict):
    """The python-can bus: any interface python-can knows, its channel and bitrate."""

    interface: Literal[CAN_INTERFACES] = "virtual"  # type: ignore[valid-type]
    channel: str = "trusbot"
    bitrate: Annotated[int, Field(ge=10_000, le=1_000_000)] = 1_000_000
    master_node_id: Annotated[int, Field(ge=1, le=127)] = 127
    sdo_timeout_s: Annotated[float, Field(gt=0.0, le=10.0)] = 0.5


class DriveSettings(Strict):
    """Drive-side settings written at start and read back at enable (safety 3).

    Option codes are CiA 402's: 0x605A quick stop (2 = quick-stop ramp, then switch on disabled),
    0x605E fault reaction (2 = quick-stop ramp), 0x6007 abort connection (3 = quick stop).
    """

    configure_on_start: bool = True
    quick_stop_option: Annotated[int, Field(ge=-32768, le=32767)] = 2
    fault_reaction_option: Annotated[int, Field(ge=-32768, le=32767)] = 2
    abort_connection_option: Annotated[int, Field(ge=0, le=3)] = 3
    following_error_timeout_ms: Annotated[int, Field(ge=1, le=65535)] = 200
    heartbeat_ms: Annotated[int, Field(ge=10, le=5000)] = 100
    """Each drive's heartbeat producer time (0x1017); loss after 3 periods (safety 4)."""
    master_heartbeat_ms: Annotated[int, Field(ge=10, le=5000)] = 50
    """The master's heartbeat period, sent by the control loop."""
    master_timeout_ms: Annotated[int, Field(ge=20, le=65535)] = 500
    """The drives' consumer time for the master's heartbeat (0x1016); > master_heartbeat_ms."""
    enable_timeout_s: Annotated[float, Field(gt=0.0, le=10.0)] = 1.0

    @model_validator(mode="after")
    def _consumer_longer(self) -> DriveSettings:
        if self.master_timeout_ms < 2 * self.master_heartbeat_ms:
            raise ValueError(
                f"master_timeout_ms ({self.master_timeout_ms}) must be at least twice "
                f"master_heartbeat_ms ({self.master_heartbeat_ms})"
            )
        return self


U32 = Annotated[int, Field(ge=0, le=0xFFFF_FFFF)]


class DriveIdentitySettings(Strict):
    """What the joint's drive must say it is (CiA 301 0x1000 and the identity object 0x1018),
    checked at start-up and before every enable: a swapped node id or a replaced drive is
    refused before anything moves. Omitted fields are not checked."""

    vendor_id: U32
    product_code: U32
    revision: U32 | None = None
    serial_number: U32 | None = None
    device_type: U32 | None = None
    """0x1000 (CiA 402 servo: 0x00020192)."""


class _JointBase(Strict):
    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9_]+$")]
    node_id: Annotated[int, Field(ge=1, le=127)]
    transport: Literal["can", "serial"] = "can"
    """How the drive is reached: a name of ``drivers.transports.TRANSPORTS``."""
    serial_port: str | None = None
    eds: Path = TRUSBOT_DRIVE_EDS
    identity: DriveIdentitySettings | None = None
    """The drive's expected identity (``[joints.identity]``); None: not checked."""
    """The drive's object dictionary (its vendor's EDS/DCF file); default: the simulated
    drive's, ``drivers/eds/trusbot_drive.eds``. A relative path is taken from the working
    directory."""
    counts_per_rev: Annotated[int, Field(gt=0, le=1 << 24)] = 4096
    """Encoder counts per motor revolution (after quadrature)."""
    gear_ratio: Annotated[float, Field(gt=0.0, le=10_000.0)] = 100.0
    """Motor revolutions per joint revolution (rotary) or per screw revolution (linear)."""
    homing_method: Literal[17, 18, 35, 37] = 37
    home_position: float = 0.0
    """Joint position assigned at the home reference (deg or mm)."""
    following_error_window: Annotated[float, Field(gt=0.0)] = 2.0
    """Drive following-error window 0x6065 in joint units (deg or mm)."""
    drive_limit_margin: Annotated[float, Field(ge=0.0)] = 2.0
    """Drive software limits 0x607D sit this far (deg or mm) outside the service's limits."""

    @model_validator(mode="after")
    def _limits_ordered(self) -> _JointBase:
        lo, hi = self.lower_display, self.upper_display
        if not lo < hi:
            raise ValueError(f"joint {self.name}: lower limit {lo} must be below upper limit {hi}")
        if not lo <= self.home_position <= hi:
            raise ValueError(
                f"joint {self.name}: home_position {self.home_position} outside [{lo}, {hi}]"
            )
        if self.transport == "serial" and not self.serial_port:
            raise ValueError(f"joint {self.name}: transport 'serial' needs serial_port")
        if not self.eds.is_file():
            raise ValueError(f"joint {self.name}: eds {str(self.eds)!r} is not a readable file "
                             "(the drive's EDS/DCF object dictionary)")
        return self

    # Display-unit accessors, overridden by the concrete kinds.
    @property
    def lower_display(self) -> float:
        raise NotImplementedError

    @property
    def upper_display(self) -> float:
        raise NotImplementedError

    @property
    def unit(self) -> str:
        raise NotImplementedError

    @property
    def counts_per_unit(self) -> float:
        """Encoder counts per joint unit (rad or mm)."""
        raise NotImplementedError

    @property
    def to_internal(self) -> float:
        """Factor from display unit (deg or mm) to internal unit (rad or mm)."""
        raise NotImplementedError

    @property
    def lower(self) -> float:
        return self.lower_display * self.to_internal

    @property
    def upper(self) -> float:
        return self.upper_display * self.to_internal

    @property
    def max_velocity(self) -> float:
        raise NotImplementedError

    @property
    def max_accel(self) -> float:
        raise NotImplementedError


class RotaryJoint(_JointBase):
    kind: Literal["rotary"] = "rotary"
    lower_deg: Annotated[float, Field(ge=-360.0, le=360.0)]
    upper_deg: Annotated[float, Field(ge=-360.0, le=360.0)]
    max_velocity_deg_s: Annotated[float, Field(gt=0.0, le=360.0)] = 30.0
    max_accel_deg_s2: Annotated[float, Field(gt=0.0, le=3600.0)] = 60.0

    @property
    def lower_display(self) -> float:
        return self.lower_deg

    @property
    def upper_display(self) -> float:
        return self.upper_deg

    @property
    def unit(self) -> str:
        return "rad"

    @property
    def to_internal(self) -> float:
        return math.pi / 180.0

    @property
    def counts_per_unit(self) -> float:
        return self.counts_per_rev * self.gear_ratio / (2.0 * math.pi)

    @property
    def max_velocity(self) -> float:
        return math.radians(self.max_velocity_deg_s)

    @property
    def max_accel(self) -> float:
        return math.radians(self.max_accel_deg_s2)


class LinearJoint(_JointBase):
    kind: Literal["linear"] = "linear"
    lead_mm: Annotated[float, Field(gt=0.0, le=100.0)] = 2.0
    """Screw lead: mm of travel per screw revolution."""
    lower_mm: Annotated[float, Field(ge=-1000.0, le=1000.0)]
    upper_mm: Annotated[float, Field(ge=-1000.0, le=1000.0)]
    max_velocity_mm_s: Annotated[float, Field(gt=0.0, le=500.0)] = 20.0
    max_accel_mm_s2: Annotated[float, Field(gt=0.0, le=5000.0)] = 50.0

    @property
    def lower_display(self) -> float:
        return self.lower_mm

    @property
    def upper_display(self) -> float:
        return self.upper_mm

    @property
    def unit(self) -> str:
        return "mm"

    @property
    def to_internal(self) -> float:
        return 1.0

    @property
    def counts_per_unit(self) -> float:
        return self.counts_per_rev * self.gear_ratio / self.lead_mm

    @property
    def max_velocity(self) -> float:
        return self.max_velocity_mm_s

    @property
    def max_accel(self) -> float:
        return self.max_accel_mm_s2


Joint = Annotated[RotaryJoint | LinearJoint, Field(discriminator="kind")]


class KinematicsSettings(Strict):
    """The robot model (DESIGN.md: the robot model is configuration).

    ``trus4`` (default): the TRUS robot, T_R_P(q) = Ry(ry)·Rx(rx)·Tz(d)·Rz(rz)·T_flange, four
    joints (ry, rx, rz, d). ``arm6``: a 6-DoF serial arm (DH table ``arm``) holding an
    instrument rod along its end-effector axis k_6 (Vitrani & Morel's fixed-probe system);
    the state's pose is then T_0_6, the end effector in the base frame.
    """

    model: Literal["trus4", "arm6"] = "trus4"
    flange_translation_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    flange_rotation_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Extrinsic x-y-z rotation angles of T_flange, degrees (trus4 only)."""
    arm: Literal["UR5"] = "UR5"
    """arm6: the DH table by name (calib.arm6; joint limits come from ``[[joints]]``)."""
    tip_offset_mm: Annotated[float, Field(ge=0.0, le=2000.0)] = 300.0
    """arm6: the instrument tip's distance from O_6 along k_6."""
    instrument_diameter_mm: Annotated[float, Field(gt=0.0, le=50.0)] = 3.0
    """arm6: the rod's diameter (the simulator renders it; the calibration does not use it)."""


class LoopSettings(Strict):
    rate_hz: Annotated[float, Field(ge=10.0, le=1000.0)] = 100.0
    state_publish_hz: Annotated[float, Field(gt=0.0, le=1000.0)] = 20.0
    position_tolerance: Annotated[float, Field(gt=0.0)] = 0.05
    """A move is done when every joint is within this of the goal (deg or mm)."""
    settle_timeout_s: Annotated[float, Field(gt=0.0, le=30.0)] = 2.0
    max_move_s: Annotated[float, Field(gt=0.0, le=3600.0)] = 600.0
    """A move planned to take longer than this is refused at the door (speed_scale too small
    for the distance): no one waits for it, and its duration says the request is a mistake."""


class AuditSettings(Strict):
    path: Path = Path("var/audit/robot.jsonl")


class SimSettings(Strict):
    """The embedded simulated drives (``--sim``)."""

    seed: int = 1
    encoder_noise_counts: Annotated[float, Field(ge=0.0, le=100.0)] = 0.0
    tick_hz: Annotated[float, Field(ge=50.0, le=2000.0)] = 500.0
    water_temperature_c: Annotated[float, Field(ge=0.0, le=60.0)] = 20.0
    """The simulated tank's water (the plane rig's scene): its speed of sound is the truth the
    probe calibration's ``[guidance.calibration_medium]`` must be told."""


class GrabberSettings(Strict):
    """The frame grabber of the guidance service (``drivers.grabber`` backends)."""

    backend: Literal["sim", "opencv", "sequence"] = "sim"
    device: str = "0"
    """OpenCV: V4L2 index or path, URL or video file; sequence: a PLUS .igs.mha file."""
    fps: Annotated[float, Field(gt=0.0, le=240.0)] = 30.0
    depth_mm: Annotated[float, Field(gt=0.0, le=300.0)] = 60.0
    """The scanner's depth setting (each has its own mm/px, scaling about the isocenter)."""
    gain_db: Annotated[float, Field(ge=-40.0, le=60.0)] = 0.0
    """The scanner's overall gain setting (the simulator renders with it)."""


class ProbeCadSettings(Strict):
    """The nominal (CAD) probe calibration: the starting point X0 of eq. 9 and the planner's
    model. Image axes are given in the probe frame P; the isocenter in pixels."""

    x_axis_in_P: tuple[float, float, float] = (0.0, 0.0, 1.0)
    """x_I (lateral, along the array) in P: the probe axis for a sagittal array."""
    y_axis_in_P: tuple[float, float, float] = (1.0, 0.0, 0.0)
    """y_I (depth, away from the transducer) in P."""
    offset_mm: tuple[float, float, float] = (10.0, 0.0, 30.0)
    """Position of the isocenter O in P."""
    isocenter_px: tuple[float, float] = (360.0, 45.0)
    nominal_sy_per_depth: Annotated[float, Field(gt=0.0)] = 1.0 / 500.0
    """Nominal mm/px in v per mm of depth setting (sy = depth · this); sx = sy · pixel_aspect."""
    pixel_aspect: Annotated[float, Field(gt=0.0)] = 59.0 / 54.0

    @model_validator(mode="after")
    def _axes(self) -> ProbeCadSettings:
        x, y = self.x_axis_in_P, self.y_axis_in_P
        nx = math.sqrt(sum(a * a for a in x))
        ny = math.sqrt(sum(a * a for a in y))
        dot = sum(a * b for a, b in zip(x, y, strict=True))
        if abs(nx - 1) > 1e-6 or abs(ny - 1) > 1e-6 or abs(dot) > 1e-6:
            raise ValueError(f"x_axis_in_P {x} and y_axis_in_P {y} must be orthonormal")
        return self


class ProbeProfileSettings(Strict):
    """What the detectors need to know of a real probe and scanner (README "Real probes").

    Everything else follows from the frame itself (its noise floor, the echo's width); these
    are the scanner's facts a frame does not tell.  Lengths in mm are turned into px with
    ``spacing_mm_per_px``, or with the CAD's nominal scales at the grabber's depth when unset.
    """

    spacing_mm_per_px: Annotated[float, Field(ge=0.01, le=2.0)] | None = None
    """Approximate pixel size (mm/px) of the frames as grabbed."""
    image_roi_px: tuple[int, int, int, int] | None = None
    """(u0, v0, u1, v1), half-open: where the scanner draws the picture (PLUS's clip
    rectangle); detectors search only there.  Default: the whole frame."""
    min_line_length_mm: Annotated[float, Field(gt=0.0, le=200.0)] = 15.0
    """The plane's line must be at least this long in the picture."""
    max_echo_thickness_mm: Annotated[float, Field(gt=0.0, le=30.0)] = 6.0
    """Thickest echo of a plane (beam thickness seen across a tilted plane, saturation)."""
    max_line_angle_deg: Annotated[float, Field(gt=0.0, le=90.0)] = 60.0
    """Steepest line searched, from the lateral axis (beyond it no specular echo returns)."""

    @model_validator(mode="after")
    def _roi(self) -> ProbeProfileSettings:
        if self.image_roi_px is not None:
            u0, v0, u1, v1 = self.image_roi_px
            if not (0 <= u0 < u1 and 0 <= v0 < v1 and min(u1 - u0, v1 - v0) >= 16):
                raise ValueError(f"image_roi_px {self.image_roi_px} must be (u0, v0, u1, v1) "
                                 "with u0 < u1, v0 < v1, at least 16 px a side")
        return self


class CalibrationMediumSettings(Strict):
    """The medium the probe is calibrated in (calib.sound_speed).  The scanner draws depth at
    1540 m/s; in water of 20 °C (1482 m/s) every depth is drawn 3.9 % too deep, and the
    calibration corrects for it when it knows the medium."""

    water_temperature_c: Annotated[float, Field(ge=0.0, le=60.0)] = 20.0
    """The tank's water temperature (°C), when ``speed_of_sound_m_s`` is not set."""
    speed_of_sound_m_s: Annotated[float, Field(ge=1300.0, le=1700.0)] | None = None
    """The medium's speed of sound, overriding the water temperature (e.g. 1540 for a
    tissue-mimicking phantom)."""


class CalibrationWorkspace(Strict):
    """Joint ranges (deg, deg, deg, mm) the probe calibration may use; within joint limits."""

    ry_deg: tuple[float, float] = (-20.0, 20.0)
    rx_deg: tuple[float, float] = (-20.0, 20.0)
    rz_deg: tuple[float, float] = (-30.0, 30.0)
    d_mm: tuple[float, float] = (0.0, 30.0)


class HandEyeSettings(Strict):
    """The fixed probe of an ``arm6`` system and its hand-eye calibration (Vitrani & Morel).

    The nominal pose of the image frame I (origin at the isocenter O, x_I lateral, y_I depth,
    z_I normal to the image plane) in the robot base frame R = F_0, as a user measures it
    with a ruler: it seeds the pose planner and the solver's p_init (eq. 4 with the nominal
    scales of ``probe_cad``). The solved parameters replace it.
    """

    nominal_position_mm: tuple[float, float, float] = (-480.0, -140.0, 160.0)
    """The isocenter O in R (mm)."""
    nominal_euler_xyz_deg: tuple[float, float, float] = (180.0, 0.0, -175.0)
    """R_R_I = Rx·Ry·Rz of these angles (deg)."""
    n_fit: Annotated[int, Field(ge=5, le=200)] = 20
    n_validation: Annotated[int, Field(ge=0, le=100)] = 5
    region_lateral_mm: tuple[float, float] = (-16.0, 16.0)
    """Planned crossings: lateral range about O (mm, nominal)."""
    region_depth_fraction: tuple[float, float] = (0.2, 0.8)
    """Planned crossings: depth range as fractions of the depth setting."""
    approach_in_I: tuple[float, float, float] = (0.0, 0.0, 1.0)
    """Mean instrument direction in I (must cross the image plane)."""
    tilt_deg: tuple[float, float] = (10.0, 35.0)
    """Tilt of each planned direction from the approach (deg)."""
    spin_deg: Annotated[float, Field(ge=0.0, le=180.0)] = 20.0
    """Spin about the instrument drawn in ±this (deg): varies the IK only (a line is
    invariant under it), so small spins mean short moves."""
    tip_beyond_mm: Annotated[float, Field(ge=0.0, le=200.0)] = 20.0
    """The tip passes the image plane by this much (the blob is the rod, not its end)."""

    @model_validator(mode="after")
    def _ranges(self) -> HandEyeSettings:
        lo, hi = self.region_lateral_mm
        d0, d1 = self.region_depth_fraction
        t0, t1 = self.tilt_deg
        if not lo < hi:
            raise ValueError(f"region_lateral_mm must be (lower, upper), got {(lo, hi)}")
        if not 0.0 <= d0 < d1 <= 1.0:
            raise ValueError(f"region_depth_fraction must be 0 <= lo < hi <= 1, got {(d0, d1)}")
        if not 0.0 <= t0 <= t1 < 90.0:
            raise ValueError(f"tilt_deg must be 0 <= lo <= hi < 90, got {(t0, t1)}")
        if abs(self.approach_in_I[2]) < 1e-3 * max(1e-300, math.hypot(*self.approach_in_I)):
            raise ValueError(f"approach_in_I {self.approach_in_I} lies in the image plane")
        return self


class NeedleGuideCadSettings(Strict):
    """The needle guide bracket's CAD and the calibration stylet (Kim 2013 III-B), in the probe
    frame P: what the needle-guide calibration is checked against (``[guidance.gates.needle]``)."""

    direction_in_P: tuple[float, float, float] = (0.25, 0.0, 1.0)
    """The guide direction g (any length): ~14° off the probe axis, in the image plane."""
    point_in_P_mm: tuple[float, float, float] = (35.0, 0.0, 45.0)
    """The point q of the fully inserted calibration needle (``needle_length_mm``)."""
    needle_length_mm: Annotated[float, Field(gt=0.0, le=500.0)] = 200.0
    """The calibration needle the CAD point is for (18 Ga × 200 mm trocar)."""
    stylet_length_mm: Annotated[float, Field(gt=0.0, le=200.0)] = 25.0
    """The implanted stylet segment's length ℓ_s (a known constant of the method)."""

    @model_validator(mode="after")
    def _direction(self) -> NeedleGuideCadSettings:
        if math.sqrt(sum(a * a for a in self.direction_in_P)) < 1e-6:
            raise ValueError(f"direction_in_P {self.direction_in_P} must be non-zero")
        return self


class NeedleGateSettings(Strict):
    """Bounds of the needle-guide calibration (calib.gates.needle): a result outside them is
    refused, or stored without being activated with ``--accept-out-of-bounds``."""

    stylet_cut_tolerance_mm: Annotated[float, Field(ge=0.0, le=10.0)] = 0.5
    """How far the cut stylet may be from ``stylet_length_mm``."""
    end_tolerance_voxels: Annotated[float, Field(ge=0.0, le=20.0)] = 2.0
    """Each end of the fitted segment within this many voxels of the scan: the length window is
    ℓ_s ± (cut + 2 × this × voxel size), ± 2.5 mm at 0.5 mm voxels."""
    min_voxels_per_length: Annotated[float, Field(ge=0.0, le=100.0)] = 2.0
    """The stylet's bright component has at least this × ℓ_s / voxel size voxels."""
    min_inlier_fraction: Annotated[float, Field(ge=0.0, le=1.0)] = 0.7
    """Fraction of the bright component's voxels on one straight line (RANSAC inliers)."""
    cone_half_angle_deg: Annotated[float, Field(gt=0.0, le=90.0)] = 5.0
    """g within this angle of the CAD direction."""
    q_radial_tolerance_mm: Annotated[float, Field(gt=0.0, le=100.0)] = 3.0
    """q within this distance of the CAD guide line."""
    q_axial_tolerance_mm: Annotated[float, Field(gt=0.0, le=100.0)] = 5.0
    """q within this distance, along the guide, of the CAD point (moved by the needle length)."""
    max_residual_rms_mm: Annotated[float, Field(gt=0.0, le=10.0)] = 0.3
    """RMS distance of the stylet's voxels to the fitted axis."""
    stylet_view_window: tuple[float, float] = (0.5, 1.5)
    """The frame at the start pose must show a bright straight echo this long (× ℓ_s)."""

    @model_validator(mode="after")
    def _window(self) -> NeedleGateSettings:
        lo, hi = self.stylet_view_window
        if not 0.0 < lo < 1.0 < hi:
            raise ValueError(f"stylet_view_window must be (lo, hi) with 0 < lo < 1 < hi, got "
                             f"{(lo, hi)}")
        return self


class ProbeGateSettings(Strict):
    """Bounds of the probe calibration (calib.gates.probe), against ``[guidance.probe_cad]``."""

    max_residual_rms_mm: Annotated[float, Field(gt=0.0, le=10.0)] = 0.3
    max_rotation_std_deg: Annotated[float, Field(gt=0.0, le=10.0)] = 0.4
    max_offset_std_mm: Annotated[float, Field(gt=0.0, le=10.0)] = 0.75
    max_isocenter_std_px: Annotated[float, Field(gt=0.0, le=100.0)] = 4.5
    max_rotation_from_cad_deg: Annotated[float, Field(gt=0.0, le=180.0)] = 8.0
    max_offset_from_cad_mm: Annotated[float, Field(gt=0.0, le=200.0)] = 5.0
    max_isocenter_from_cad_px: Annotated[float, Field(gt=0.0, le=500.0)] = 15.0
    max_scale_deviation: Annotated[float, Field(gt=0.0, le=1.0)] = 0.05
    """Each s_x, s_y within this fraction of the nominal scale of its depth setting."""
    min_poses_kept: Annotated[int, Field(ge=3, le=200)] = 8
    """Distinct robot poses left after missed detections and outlier rejection."""
    min_kept_fraction: Annotated[float, Field(ge=0.0, le=1.0)] = 0.75
    min_relative_sv: Annotated[float, Field(gt=0.0, lt=1.0)] = 1e-3
    """σ_min/σ_max of the column-scaled Jacobian: every refined parameter observable."""


class HandEyeGateSettings(Strict):
    """Bounds of the hand-eye calibration (calib.gates.handeye), against
    ``[guidance.handeye]``'s nominal pose and the scanner's nominal scales."""

    max_residual_rms_px: Annotated[float, Field(gt=0.0, le=100.0)] = 2.0
    max_fit_error_mm: Annotated[float, Field(gt=0.0, le=100.0)] = 2.5
    max_validation_rms_px: Annotated[float, Field(gt=0.0, le=100.0)] = 2.0
    max_validation_error_mm: Annotated[float, Field(gt=0.0, le=100.0)] = 2.5
    max_position_std_mm: Annotated[float, Field(gt=0.0, le=100.0)] = 3.0
    """σ of ᴾd_PO0, the robot base's origin ~0.5 m away: an angle's σ times that lever."""
    max_angle_std_deg: Annotated[float, Field(gt=0.0, le=90.0)] = 0.5
    max_scale_std_fraction: Annotated[float, Field(gt=0.0, le=1.0)] = 0.01
    max_position_from_nominal_mm: Annotated[float, Field(gt=0.0, le=1000.0)] = 20.0
    max_rotation_from_nominal_deg: Annotated[float, Field(gt=0.0, le=180.0)] = 10.0
    max_scale_deviation: Annotated[float, Field(gt=0.0, le=1.0)] = 0.10
    min_fit_poses: Annotated[int, Field(ge=4, le=200)] = 6
    """Fit poses with a blob: 12 equations for the 8 parameters (the paper's third experiment
    had 9 poses)."""
    min_fit_fraction: Annotated[float, Field(ge=0.0, le=1.0)] = 0.75
    min_validation_poses: Annotated[int, Field(ge=0, le=100)] = 3
    max_condition_number: Annotated[float, Field(gt=1.0)] = 1e4


class GateSettings(Strict):
    """Plausibility gates checked before a calibration is stored (README "Quality gates")."""

    needle: NeedleGateSettings = NeedleGateSettings()
    probe: ProbeGateSettings = ProbeGateSettings()
    handeye: HandEyeGateSettings = HandEyeGateSettings()


class ValidationTolerances(Strict):
    """PASS/FAIL of ``trusbot validate``: Kim 2013's figures (V-A..C) with a margin. Accuracy
    is the mean error (its absolute value for the string grid), precision the sample std."""

    grid_angle_accuracy_deg: Annotated[float, Field(gt=0.0)] = 0.5
    """Paper 0.08°."""
    grid_angle_precision_deg: Annotated[float, Field(gt=0.0)] = 0.7
    """Paper 0.46°."""
    grid_distance_accuracy_mm: Annotated[float, Field(gt=0.0)] = 0.5
    """Paper 0.06 mm."""
    grid_distance_precision_mm: Annotated[float, Field(gt=0.0)] = 0.6
    """Paper 0.40 mm."""
    reversed_accuracy_mm: Annotated[float, Field(gt=0.0)] = 3.0
    """Paper 2.36 mm (its marker migration along Z included)."""
    reversed_precision_mm: Annotated[float, Field(gt=0.0)] = 1.4
    """Paper 0.94 mm."""
    direct_accuracy_mm: Annotated[float, Field(gt=0.0)] = 2.5
    """Paper 1.55 mm."""
    direct_precision_mm: Annotated[float, Field(gt=0.0)] = 1.0
    """Paper 0.55 mm."""
    direct_min_inclusions: Annotated[int, Field(ge=1, le=100)] = 5
    """Inclusions segmented and ALL of them targeted (the phantom has six)."""


class GuidanceSettings(Strict):
    zenoh: ZenohSettings = ZenohSettings(
        listen=["tcp/127.0.0.1:7448"], connect=["tcp/127.0.0.1:7447"]
    )
    grabber: GrabberSettings = GrabberSettings()
    frame_publish_hz: Annotated[float, Field(gt=0.0, le=120.0)] = 15.0
    storage_dir: Path = Path("var/guidance")
    sim_scene: Literal["plane", "grid", "gelatin", "stylet"] = "plane"
    """With --sim: the phantom in the simulated tank at start."""
    probe_cad: ProbeCadSettings = ProbeCadSettings()
    calibration_workspace: CalibrationWorkspace = CalibrationWorkspace()
    settle_s: Annotated[float, Field(ge=0.0, le=5.0)] = 0.15
    """Wait after a move before a frame counts (vibration, the state's publish period)."""
    handeye: HandEyeSettings = HandEyeSettings()
    """arm6 systems: the fixed probe and its hand-eye calibration."""
    probe_profile: ProbeProfileSettings = ProbeProfileSettings()
    """The probe and scanner as the detectors need them."""
    calibration_medium: CalibrationMediumSettings = CalibrationMediumSettings()
    """Where the probe calibration happens (its speed of sound)."""
    needle_guide_cad: NeedleGuideCadSettings = NeedleGuideCadSettings()
    """TRUS systems: the needle guide bracket's CAD and the calibration stylet."""
    gates: GateSettings = GateSettings()
    """The calibrations' plausibility bounds."""
    validation: ValidationTolerances = ValidationTolerances()
    """PASS/FAIL tolerances of ``trusbot validate``."""


class AccessSettings(Strict):
    """Who may command the robot (docs/security.md: the commander and its takeover)."""

    delegates: list[Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]+$")]] = ["guidance"]
    """Clients that command the robot on behalf of its commander (the guidance service during
    a job, which checks that the job's starter is the commander); never become commander."""
    deadman_timeout_ms: Annotated[int, Field(ge=100, le=5000)] = 200
    """The motion dead-man (DESIGN safety 15): a client that has declared its presence sends a
    liveness beat every 50 ms (``protocol.presence.BEAT_PERIOD_S``); when none arrived from the
    client that commands the running motion (or started the running job) for this long, the
    motion quick-stops and latches STOPPED (the job is cancelled), and nothing resumes when the
    client comes back. The trade-off: shorter stops a frozen or cut-off client sooner (at
    sim.toml's top speeds, 30-45 deg/s and 20 mm/s, 200 ms is 6-9 degrees and 4 mm; before
    this, a frozen client kept the robot moving for the zenoh lease, 1.9 s); longer tolerates
    more network delay and client stalls (a GIL-bound client, a link losing beats) before a
    false stop. At least 2 beat periods."""


class SupervisionSettings(Strict):
    """What ``trusbot up`` does when one of its child processes (guidance, workstation) dies:
    it always stops the robot and logs the exit status; then it ends with a non-zero code, or,
    with ``restart``, starts the child again (the robot stays STOPPED until cleared)."""

    restart: bool = False
    max_restarts: Annotated[int, Field(ge=0, le=100)] = 3
    """More deaths than this and ``up`` ends anyway."""


class WorkstationSettings(Strict):
    config_file: Path | None = None
    """The zenoh config file (an operator's, from ``trusbot security init``) of the
    workstation and the demo that ``trusbot up`` starts; None: plain loopback sessions to the
    services' endpoints (the simulation). With a file, its endpoints are used."""


class RobotConfig(Strict):
    system: SystemSettings = SystemSettings()
    access: AccessSettings = AccessSettings()
    zenoh: ZenohSettings = ZenohSettings(listen=["tcp/127.0.0.1:7447"])
    can: CanSettings = CanSettings()
    drive: DriveSettings = DriveSettings()
    loop: LoopSettings = LoopSettings()
    kinematics: KinematicsSettings = KinematicsSettings()
    audit: AuditSettings = AuditSettings()
    sim: SimSettings = SimSettings()
    guidance: GuidanceSettings = GuidanceSettings()
    supervision: SupervisionSettings = SupervisionSettings()
    workstation: WorkstationSettings = WorkstationSettings()
    joints: Annotated[list[Joint], Field(min_length=1, max_length=16)]

    @model_validator(mode="after")
    def _unique(self) -> RobotConfig:
        names = [j.name for j in self.joints]
        ids = [j.node_id for j in self.joints]
        if len(set(names)) != len(names):
            raise ValueError(f"joint names must be unique, got {names}")
        if len(set(ids)) != len(ids):
            raise ValueError(f"joint node_id values must be unique, got {ids}")
        if self.can.master_node_id in ids:
            raise ValueError(
                f"can.master_node_id {self.can.master_node_id} is also a joint's node_id"
            )
        if self.workstation.config_file is not None and not self.workstation.config_file.is_file():
            raise ValueError(f"workstation.config_file {str(self.workstation.config_file)!r} "
                             "is not a readable file")
        if self.kinematics.model == "trus4" and names != ["ry", "rx", "rz", "d"]:
            raise ValueError(
                f"kinematics model 'trus4' needs joints named ry, rx, rz, d in order, got {names}"
            )
        if self.kinematics.model == "arm6" and (
            len(self.joints) != 6 or any(j.kind != "rotary" for j in self.joints)
        ):
            raise ValueError(
                f"kinematics model 'arm6' needs 6 rotary joints (joint 1 first), got "
                f"{[(j.name, j.kind) for j in self.joints]}"
            )
        return self


def _format(err: ValidationError) -> str:
    lines = []
    for e in err.errors(include_url=False):
        loc = ".".join(str(x) for x in e["loc"])
        lines.append(f"  {loc or '<root>'}: {e['msg']} (got {e.get('input')!r:.80})")
    return "\n".join(lines)


def parse_config(data: dict[str, object], source: str = "<config>") -> RobotConfig:
    try:
        return RobotConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(f"invalid configuration {source}:\n{_format(err)}") from None


def load_config(path: Path) -> RobotConfig:
    """Load and validate one TOML file; errors name the file and the field."""
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"cannot read configuration {path}: {exc.strerror}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"invalid TOML in {path}: {exc}") from None
    return parse_config(data, str(path))


def default_sim_text() -> str:
    return resources.files("config").joinpath("sim.toml").read_text()


def default_sim_config() -> RobotConfig:
    """The embedded configuration of ``--sim``."""
    return parse_config(tomllib.loads(default_sim_text()), "<embedded sim.toml>")
