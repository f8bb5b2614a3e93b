"""What each guidance job returns: one model per job kind, keyed on ``kind``.

``JobStatus.result`` (``protocol.messages``) is a :data:`JobResult`: a client reads a field by
name and mypy checks it, and a renamed field fails where it is read, not at run time in a demo.
The documents a job stores (a calibration, its provenance, its gate record, a validation
report's figures) are files with their own formats (``trusbot.*.v1``, docs/calibration.md); a
result carries them as they are stored, as JSON objects.

Units as everywhere on the wire: radians for ry, rx, rz; millimetres for d and poses;
``q_deg_mm`` is the same joints in degrees and mm, for people.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import Field

from protocol.base import Message

Matrix4 = list[list[float]]


class CalibrationStored(Message):
    """A calibration job's result: what it stored and whether it became the active one."""

    calibration_id: str
    calibration: dict[str, Any]
    """The stored calibration document (the ``result`` of CAL.json)."""
    provenance: dict[str, Any]
    """How it was made (poses, observations, request), as stored beside it."""
    active: bool
    """False when it failed its gates and was stored only because the request accepted that."""
    gates: dict[str, Any]
    """The plausibility gates' record: each check, its value and bounds, and the verdict."""


class ProbeCalibrationResult(CalibrationStored):
    kind: Literal["calibrate_probe"] = "calibrate_probe"


class HandEyeCalibrationResult(CalibrationStored):
    kind: Literal["calibrate_handeye"] = "calibrate_handeye"


class NeedleCalibrationResult(CalibrationStored):
    kind: Literal["calibrate_needle"] = "calibrate_needle"
    scan: str
    """Path of the stylet scan the guide was fitted in."""


class ScanResult(Message):
    """A robotic 3-D scan, as saved (also the partial result of an interrupted scan)."""

    kind: Literal["scan"] = "scan"
    path: str
    """The NRRD volume's path on the guidance host."""
    name: str
    outcome: Literal["complete", "cancelled", "failed"]
    frames: int
    planned_frames: int
    shape: list[int]
    spacing_mm: list[float]
    origin_mm: list[float]
    probe_calibration_id: str
    coverage: float
    """Fraction of the volume's voxels that at least one frame reached."""
    T_R_P_first: Matrix4
    """The probe's pose in R at the first frame."""
    q_start: list[float]


class TargetResult(Message):
    """A targeting solution, and where the robot went when the request asked it to move."""

    kind: Literal["target"] = "target"
    target_R_mm: list[float]
    q: list[float]
    q_deg_mm: list[float]
    distance_mm: float
    """Distance from the target to the needle line at the solution."""
    insertion_depth_mm: float
    needle_length_mm: float
    mode: str
    needle_calibration_id: str
    probe_calibration_id: str | None
    moved: bool
    q_reached: list[float] | None = None
    """The joints read back after the move (only when ``moved``)."""


class ValidationResult(Message):
    """The paper's validation experiments: the report's files and the verdict."""

    kind: Literal["validate"] = "validate"
    report_dir: str
    files: dict[str, str]
    calibrations: dict[str, Any]
    """The active calibrations validated (ids, and whether the needle's was made with the
    active probe calibration)."""
    summary: dict[str, Any]
    verdict: dict[str, Any]
    """``overall`` PASS or FAIL, and per experiment its verdict, failures and checks."""
    duration_s: float


JobResult = Annotated[
    ProbeCalibrationResult
    | HandEyeCalibrationResult
    | NeedleCalibrationResult
    | ScanResult
    | TargetResult
    | ValidationResult,
    Field(discriminator="kind"),
]
"""Any job's result; ``kind`` is the job's kind (``JobProgress.kind``)."""
