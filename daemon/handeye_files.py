"""Offline fixed-probe hand-eye calibration files (Vitrani & Morel; :mod:`calib.handeye`).

* OBS.json, :class:`HandEyeObservations` (``"trusbot.handeye-observations.v1"``, schema in
  ``docs/handeye-observations.schema.json``): one record per robot configuration, the
  end-effector pose ``T_0_6`` (4x4, mm, base frame 0) and the measured blob centre
  ``centroid_px`` ``(u, v)`` (u right, v down, origin at the top-left pixel centre); records
  flagged ``"validation": true`` are held out of the fit and only scored (the paper's fig. 7).
  Optional: an initial guess of the 8 parameters (else a linear closed-form estimate, see
  :func:`linear_initial_guess`), the instrument line in frame 6, the arm's DH model name, the
  centroid noise σ.
* CAL.json, :class:`HandEyeCalibration` (``"trusbot.handeye-calibration.v1"``), written by
  :func:`solve_observations`: the 8 parameters of eq. 4 with units and standard deviations,
  their covariance, fit and validation errors (px and mm on Π), solver statistics, provenance.
* :func:`predict_pixel` / :func:`reach_joints`: the direct and inverse models (section V) from a
  CAL.json.

Every error is a :class:`protocol.errors.InvalidArgumentError` whose ``details`` name the field
(``"field"``) and, for an unobservable set, the parameter (``"parameter"``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from calib.arm6 import UR5_DH, Arm6, Arm6Error, DHParams
from calib.handeye import (
    PARAM_NAMES,
    PARAM_UNITS,
    HandEyeError,
    HandEyeParams,
    HandEyeResult,
    ParallelLineError,
    UnobservableError,
    ValidationErrors,
    predict,
    reach,
    solve_handeye,
)
from calib.transforms import check_pose, invert_pose
from protocol.errors import InvalidArgumentError

__all__ = [
    "ARMS",
    "CALIBRATION_FORMAT",
    "OBSERVATIONS_FORMAT",
    "HandEyeCalibration",
    "HandEyeObservations",
    "InitialGuess",
    "Instrument",
    "Measurement",
    "ReachResult",
    "export_schema",
    "linear_initial_guess",
    "load_calibration",
    "predict_pixel",
    "reach_joints",
    "render_schema",
    "solve_observations",
]

FloatArray = NDArray[np.float64]

OBSERVATIONS_FORMAT = "trusbot.handeye-observations.v1"
CALIBRATION_FORMAT = "trusbot.handeye-calibration.v1"

ARMS: dict[str, DHParams] = {"UR5": UR5_DH}
"""Arm DH models known by name (the ``arm`` field)."""

Finite = Annotated[float, Field(allow_inf_nan=False)]
Vec2 = Annotated[list[Finite], Field(min_length=2, max_length=2)]
Vec3 = Annotated[list[Finite], Field(min_length=3, max_length=3)]
Row4 = Annotated[list[Finite], Field(min_length=4, max_length=4)]
Mat4 = Annotated[list[Row4], Field(min_length=4, max_length=4)]
Positive = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]


def _rigid(T: list[list[float]]) -> list[list[float]]:
    try:
        check_pose(T, "not a rigid pose")
    except ValueError as exc:
        raise ValueError(str(exc)) from None
    return T


# ------------------------------------------------------------------------ OBS.json
class Measurement(BaseModel):
    """One configuration: end-effector pose and blob centre."""

    model_config = ConfigDict(extra="forbid")
    T_0_6: Mat4 = Field(description="End-effector pose in the robot base frame (4x4, mm), "
                                    "from the robot's forward kinematics.")
    centroid_px: Vec2 = Field(description="Measured blob centre (u, v) in pixels: u right, "
                                          "v down, (0, 0) the centre of the top-left pixel.")
    validation: bool = Field(
        default=False,
        description="Hold this measurement out of the fit; it is only scored (validation errors).")

    _check_T = field_validator("T_0_6")(_rigid)


class InitialGuess(BaseModel):
    """The 8 parameters of eq. 4 as a starting point (the paper: "not too far" from the truth)."""

    model_config = ConfigDict(extra="forbid")
    position_mm: Vec3 = Field(description="Robot base origin in the image-plane frame P (mm).")
    euler_xyz_deg: Vec3 = Field(description="XYZ Euler angles (deg) of the base axes in P: "
                                            "R = Rx(rx) Ry(ry) Rz(rz).")
    kx_px_per_mm: Positive
    ky_px_per_mm: Positive

    def params(self) -> HandEyeParams:
        r = tuple(math.radians(x) for x in self.euler_xyz_deg)
        p = self.position_mm
        return HandEyeParams((p[0], p[1], p[2]), (r[0], r[1], r[2]), self.kx_px_per_mm,
                             self.ky_px_per_mm)


class Instrument(BaseModel):
    """The instrument line D in frame 6 (default: the paper's rod along k_6 through O_6)."""

    model_config = ConfigDict(extra="forbid")
    axis_6: Vec3 = Field(default=[0.0, 0.0, 1.0], description="Direction of the line in frame 6.")
    point_6: Vec3 = Field(default=[0.0, 0.0, 0.0],
                          description="A point of the line in frame 6 (mm).")
    tip_offset_mm: Finite = Field(default=0.0,
                                  description="Tip distance from O_6 along k_6 (mm), for reach.")

    @field_validator("axis_6")
    @classmethod
    def _nonzero(cls, v: list[float]) -> list[float]:
        if not float(np.linalg.norm(v)) > 0.0:
            raise ValueError("the axis must be a non-zero vector")
        return v

    def is_default_line(self) -> bool:
        a = np.asarray(self.axis_6) / np.linalg.norm(self.axis_6)
        return bool(np.allclose(a, (0.0, 0.0, 1.0), atol=1e-12)
                    and np.allclose(self.point_6, 0.0, atol=1e-12))


class HandEyeObservations(BaseModel):
    """OBS.json: input of an offline fixed-probe hand-eye calibration."""

    model_config = ConfigDict(extra="forbid", title="HandEyeObservations")
    format: Literal["trusbot.handeye-observations.v1"] = "trusbot.handeye-observations.v1"
    measurements: Annotated[list[Measurement], Field(min_length=1)]
    initial_guess: InitialGuess | None = Field(
        None, description="Starting point; default a linear closed-form estimate from the "
                          "fit measurements (needs at least 5 with varied directions).")
    instrument: Instrument = Field(default_factory=Instrument)
    arm: str = Field("UR5", description=f"Arm DH model by name: one of {sorted(ARMS)}.")
    sigma_px: Positive | None = Field(
        None, description="Known centroid noise (px) for the covariance; default a-posteriori.")

    @field_validator("arm")
    @classmethod
    def _known_arm(cls, v: str) -> str:
        if v not in ARMS:
            raise ValueError(f"unknown arm {v!r}; known: {', '.join(sorted(ARMS))}")
        return v

    @model_validator(mode="after")
    def _enough(self) -> HandEyeObservations:
        n_fit = sum(not m.validation for m in self.measurements)
        if n_fit < 4:
            raise ValueError(f"need at least 4 measurements not flagged validation (2n >= 8 "
                             f"equations for the 8 parameters), got {n_fit}")
        return self


# ------------------------------------------------------------------------ CAL.json
class ParameterValue(BaseModel):
    model_config = ConfigDict(extra="forbid")
    value: Finite
    std: Finite | None = Field(description="Standard deviation (null: no degrees of freedom "
                                           "and no sigma_px given).")
    unit: str


class Covariance(BaseModel):
    model_config = ConfigDict(extra="forbid")
    parameters: list[str]
    units: list[str]
    matrix: list[list[Finite]]


class ErrorSummary(BaseModel):
    """Errors s_mes - s_rec on a set of measurements: per axis (x = u, y = v) and as norms."""

    model_config = ConfigDict(extra="forbid")
    n: int
    measurement_indices: list[int]
    rms_px: Finite
    mean_abs_px: Vec2
    max_abs_px: Vec2
    mean_abs_mm: Vec2
    max_abs_mm: Vec2
    mean_norm_px: Finite
    max_norm_px: Finite
    mean_norm_mm: Finite
    max_norm_mm: Finite
    residuals_px: list[Vec2]

    @classmethod
    def of(cls, e: ValidationErrors, indices: list[int]) -> ErrorSummary:
        return cls(n=len(indices), measurement_indices=indices, rms_px=e.rms_px,
                   mean_abs_px=list(e.mean_abs_px), max_abs_px=list(e.max_abs_px),
                   mean_abs_mm=list(e.mean_abs_mm), max_abs_mm=list(e.max_abs_mm),
                   mean_norm_px=e.mean_norm_px, max_norm_px=e.max_norm_px,
                   mean_norm_mm=e.mean_norm_mm, max_norm_mm=e.max_norm_mm,
                   residuals_px=[[float(a), float(b)] for a, b in e.residuals_px])


class HandEyeCalibration(BaseModel):
    """CAL.json: result of a fixed-probe hand-eye calibration."""

    model_config = ConfigDict(extra="forbid", title="HandEyeCalibration")
    format: Literal["trusbot.handeye-calibration.v1"] = "trusbot.handeye-calibration.v1"
    parameters: dict[str, ParameterValue] = Field(
        description="The 8 parameters of eq. 4: x_O0, y_O0, z_O0 (mm, base origin in P), "
                    "rx, ry, rz (rad, XYZ Euler angles), kx, ky (px/mm).")
    euler_xyz_deg: Vec3
    T_P_0: Mat4 = Field(description="Base pose in the image-plane frame (4x4, mm).")
    covariance: Covariance | None
    sigma_px: Finite | None
    sigma_source: Literal["given", "a-posteriori"]
    condition_number: Finite
    residual_rms_px: Finite
    fit: ErrorSummary
    validation: ErrorSummary | None
    iterations: int
    rejected_steps: int
    stop_reason: str
    converged: bool
    instrument: Instrument
    arm: str
    provenance: dict[str, Any]

    @model_validator(mode="after")
    def _names(self) -> HandEyeCalibration:
        if set(self.parameters) != set(PARAM_NAMES):
            raise ValueError(f"parameters must be exactly {list(PARAM_NAMES)}, got "
                             f"{sorted(self.parameters)}")
        if self.arm not in ARMS:
            raise ValueError(f"unknown arm {self.arm!r}; known: {', '.join(sorted(ARMS))}")
        return self

    def params(self) -> HandEyeParams:
        try:
            return HandEyeParams.from_vector([self.parameters[n].value for n in PARAM_NAMES])
        except HandEyeError as exc:
            raise InvalidArgumentError(f"parameters: {exc}", {"field": "parameters"}) from None


# ------------------------------------------------------------------------ solving
def linear_initial_guess(T_0_6: ArrayLike, s_px: ArrayLike, axis_6: ArrayLike = (0.0, 0.0, 1.0),
                         point_6: ArrayLike = (0.0, 0.0, 0.0)) -> HandEyeParams:
    """Closed-form estimate of the 8 parameters, exact for noise-free data.

    In the base frame, M_i = O_P + u_i·a + v_i·b with a = i_P / k_x, b = j_P / k_y (eq. 3
    inverted) lies on the instrument line (I_i, k_i): ``[k_i]× (O_P + u_i a + v_i b) =
    [k_i]× I_i``, linear in the 9 unknowns (O_P, a, b), two independent equations per
    measurement.  Then k_x = 1/|a|, k_y = 1/|b|, and R_0→P is the rotation nearest to
    [â, b̂, â × b̂].  Raises :class:`HandEyeError` when the system is rank deficient.
    """
    T = np.asarray(T_0_6, dtype=np.float64)
    s = np.asarray(s_px, dtype=np.float64)
    ax = np.asarray(axis_6, dtype=np.float64)
    ax = ax / np.linalg.norm(ax)
    pt = np.asarray(point_6, dtype=np.float64)
    n = T.shape[0]
    if n < 5:
        raise HandEyeError(f"the linear initial guess needs at least 5 measurements, got {n}")
    A = np.zeros((3 * n, 9))
    y = np.zeros(3 * n)
    for i in range(n):
        k = T[i, :3, :3] @ ax
        o = T[i, :3, :3] @ pt + T[i, :3, 3]
        K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
        A[3 * i:3 * i + 3] = np.hstack([K, s[i, 0] * K, s[i, 1] * K])
        y[3 * i:3 * i + 3] = K @ o
    D = np.linalg.norm(A, axis=0)
    D = np.where(D > 0.0, D, 1.0)
    x, _, rank, sv = np.linalg.lstsq(A / D, y, rcond=None)
    if rank < 9 or sv[-1] < 1e-10 * sv[0]:
        raise HandEyeError("the measurements do not determine a linear initial guess (rank "
                           f"{rank} < 9: crossings or directions not varied enough)")
    x = x / D
    O_P, a, b = x[:3], x[3:6], x[6:9]
    na, nb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    if na == 0.0 or nb == 0.0:
        raise HandEyeError("the linear initial guess gave a zero pixel axis")
    c = np.cross(a / na, b / nb)
    nc = max(float(np.linalg.norm(c)), 1e-300)
    U, _, Vt = np.linalg.svd(np.column_stack([a / na, b / nb, c / nc]))
    R = U @ np.diag([1.0, 1.0, float(np.linalg.det(U @ Vt))]) @ Vt
    T_0_P = np.eye(4)
    T_0_P[:3, :3] = R
    T_0_P[:3, 3] = O_P
    return HandEyeParams.from_pose(invert_pose(T_0_P), 1.0 / na, 1.0 / nb)


def _param_details(exc: UnobservableError) -> dict[str, Any]:
    return {"field": "measurements", "parameter": exc.parameter,
            "rel_singular_value": exc.rel_singular_value,
            "direction": dict(zip(PARAM_NAMES, exc.direction, strict=True))}


def _std_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _result_to_cal(doc: HandEyeObservations, res: HandEyeResult, fit_idx: list[int],
                   val_idx: list[int], p0: HandEyeParams, guess_source: str) -> dict[str, Any]:
    v = res.params.vector()
    finite_cov = bool(np.all(np.isfinite(res.covariance)))
    cal = HandEyeCalibration(
        parameters={name: ParameterValue(value=float(v[i]), std=_std_or_none(res.std[i]),
                                         unit=PARAM_UNITS[i])
                    for i, name in enumerate(PARAM_NAMES)},
        euler_xyz_deg=[math.degrees(x) for x in res.params.r_xyz_rad],
        T_P_0=res.params.T_P_0.tolist(),
        covariance=Covariance(parameters=list(PARAM_NAMES), units=list(PARAM_UNITS),
                              matrix=res.covariance.tolist()) if finite_cov else None,
        sigma_px=_std_or_none(res.sigma_px),
        sigma_source="given" if doc.sigma_px is not None else "a-posteriori",
        condition_number=res.condition_number,
        residual_rms_px=res.residual_rms_px,
        fit=ErrorSummary.of(res.fit, fit_idx),
        validation=None if res.validation is None else ErrorSummary.of(res.validation, val_idx),
        iterations=res.iterations,
        rejected_steps=res.rejected_steps,
        stop_reason=res.stop_reason,
        converged=res.converged,
        instrument=doc.instrument,
        arm=doc.arm,
        provenance={
            "source": "offline",
            "method": "Gauss-Newton with Levenberg-Marquardt damping (calib.handeye)",
            "n_measurements": len(doc.measurements),
            "n_fit": len(fit_idx),
            "n_validation": len(val_idx),
            "initial_guess_source": guess_source,
            "initial_guess": {"position_mm": list(p0.d_PO0_mm),
                              "euler_xyz_deg": [math.degrees(x) for x in p0.r_xyz_rad],
                              "kx_px_per_mm": p0.kx_px_per_mm,
                              "ky_px_per_mm": p0.ky_px_per_mm},
            "history_rms_px": list(res.history_rms_px),
        },
    )
    return cal.model_dump(mode="json")


def solve_observations(doc: HandEyeObservations) -> dict[str, Any]:
    """Solve an OBS.json document; returns the CAL.json content (:class:`HandEyeCalibration`).

    Raises :class:`InvalidArgumentError` with ``details["field"]`` (and ``"parameter"`` for an
    unobservable set, ``"measurement"`` for a line parallel to the image plane).
    """
    fit_idx = [i for i, m in enumerate(doc.measurements) if not m.validation]
    val_idx = [i for i, m in enumerate(doc.measurements) if m.validation]
    T_all = np.array([m.T_0_6 for m in doc.measurements], dtype=np.float64)
    s_all = np.array([m.centroid_px for m in doc.measurements], dtype=np.float64)
    inst = doc.instrument
    if doc.initial_guess is not None:
        p0, source = doc.initial_guess.params(), "given"
    else:
        try:
            p0 = linear_initial_guess(T_all[fit_idx], s_all[fit_idx], inst.axis_6, inst.point_6)
        except HandEyeError as exc:
            raise InvalidArgumentError(f"initial_guess: none given and {exc}; give one",
                                       {"field": "initial_guess"}) from None
        source = "linear"
    validation = (T_all[val_idx], s_all[val_idx]) if val_idx else None
    try:
        res = solve_handeye(T_all[fit_idx], s_all[fit_idx], p0, validation=validation,
                            axis_6=inst.axis_6, point_6=inst.point_6, sigma_px=doc.sigma_px)
    except UnobservableError as exc:
        raise InvalidArgumentError(
            f"measurements: the pose set leaves parameter {exc.parameter!r} unobservable "
            f"(vary the instrument's crossing points and directions): {exc}",
            _param_details(exc)) from None
    except ParallelLineError as exc:
        # Fit poses are checked at the initial guess, validation poses at the solution.
        fit_n = len(fit_idx)
        try:
            predict(p0, T_all[fit_idx], axis_6=inst.axis_6, point_6=inst.point_6)
            i = val_idx[exc.index] if exc.index < len(val_idx) else val_idx[-1]
        except ParallelLineError as e2:
            i = fit_idx[e2.index] if e2.index < fit_n else fit_idx[-1]
        raise InvalidArgumentError(
            f"measurements.{i}.T_0_6: the instrument line is parallel to the image plane "
            f"(|k6·kP| = {exc.sin_angle:.3g}); eq. 2 has no crossing point",
            {"field": f"measurements.{i}.T_0_6", "measurement": i}) from None
    except HandEyeError as exc:
        raise InvalidArgumentError(f"measurements: {exc}", {"field": "measurements"}) from None
    if not res.converged:
        raise InvalidArgumentError(
            f"the solver did not converge (stop reason {res.stop_reason!r} after "
            f"{res.iterations} steps, RMS {res.residual_rms_px:.4g} px): give a closer "
            f"initial_guess", {"field": "initial_guess", "stop_reason": res.stop_reason})
    return _result_to_cal(doc, res, fit_idx, val_idx, p0, source)


# ------------------------------------------------------------------------ using CAL.json
def load_calibration(data: dict[str, Any] | HandEyeCalibration) -> HandEyeCalibration:
    """Validate CAL.json content (pydantic ``ValidationError`` on a bad document)."""
    if isinstance(data, HandEyeCalibration):
        return data
    return HandEyeCalibration.model_validate(data)


def predict_pixel(cal: HandEyeCalibration, T_0_6: ArrayLike) -> tuple[float, float]:
    """Predicted blob centre (u, v) px (eq. 1-3) for the end-effector pose ``T_0_6`` (4x4, mm).

    InvalidArgumentError (field ``pose``) for a non-rigid pose or a line parallel to Π.
    """
    params = cal.params()
    try:
        T = check_pose(T_0_6, "T_0_6")
        s = predict(params, T, axis_6=cal.instrument.axis_6, point_6=cal.instrument.point_6)
    except ParallelLineError as exc:
        raise InvalidArgumentError(
            f"pose: the instrument line is parallel to the image plane (|k6·kP| = "
            f"{exc.sin_angle:.3g} < {exc.tol:g}); it never crosses it, no pixel to predict",
            {"field": "pose", "sin_angle": exc.sin_angle}) from None
    except (HandEyeError, ValueError) as exc:
        raise InvalidArgumentError(f"pose: {exc}", {"field": "pose"}) from None
    return float(s[0]), float(s[1])


def _polish(params: HandEyeParams, arm: Arm6, q: FloatArray, target_px: tuple[float, float],
            axis_P: ArrayLike, tip_beyond_mm: float) -> FloatArray:
    """Tighten :func:`calib.handeye.reach`'s IK (1e-6 mm, 1e-9 rad, i.e. up to ~1e-5 px) to
    1e-9 mm / 1e-12 rad from its solution: same line and tip, the spin left as reached."""
    k = np.asarray(axis_P, dtype=np.float64).reshape(3)
    k = k / np.linalg.norm(k)
    T_0_P = invert_pose(params.T_P_0)
    tip_P = params.px_to_plane_mm(np.asarray(target_px, dtype=np.float64)) + tip_beyond_mm * k
    z = T_0_P[:3, :3] @ k
    x = arm.fk(q)[:3, 0]
    x = x - (x @ z) * z
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = T_0_P[:3, :3] @ tip_P + T_0_P[:3, 3] - arm.tip_offset_mm * z
    try:
        return arm.ik(T, q, tol_mm=1e-9, tol_rad=1e-12, n_random_starts=0)
    except Arm6Error:
        return q


class ReachResult(BaseModel):
    """Joints (UR5 model) putting the instrument through the target pixel."""

    model_config = ConfigDict(extra="forbid")
    q_deg: list[float]
    T_0_6: list[list[float]]
    target_px: list[float]
    predicted_px: list[float]
    error_px: float
    tip_in_P_mm: list[float]


def reach_joints(cal: HandEyeCalibration, u: float, v: float, *, tip_beyond_mm: float = 0.0,
                 axis_P: ArrayLike = (0.0, 0.0, 1.0), spin_deg: float = 0.0,
                 q0_deg: ArrayLike | None = None, tip_offset_mm: float | None = None
                 ) -> ReachResult:
    """The inverse model (section V): joints of the CAL's arm putting the instrument's tip
    ``tip_beyond_mm`` past the image point (u, v) px along the direction ``axis_P`` (in F_P).

    InvalidArgumentError naming the field: ``axis`` parallel to Π, ``instrument`` not the
    paper's line (along k_6 through O_6), ``target`` unreachable.
    """
    params = cal.params()
    if not cal.instrument.is_default_line():
        raise InvalidArgumentError(
            "instrument: reach needs the instrument along k_6 through O_6 (the paper's rod); "
            f"this calibration has axis_6 {cal.instrument.axis_6}, point_6 "
            f"{cal.instrument.point_6}", {"field": "instrument"})
    tip = cal.instrument.tip_offset_mm if tip_offset_mm is None else tip_offset_mm
    if not all(math.isfinite(x) for x in (u, v, tip_beyond_mm, spin_deg, tip)):
        raise InvalidArgumentError("target: u, v, tip offsets and spin must be finite",
                                   {"field": "target"})
    arm = Arm6(ARMS[cal.arm], tip_offset_mm=tip)
    q0 = None if q0_deg is None else np.radians(np.asarray(q0_deg, dtype=np.float64))
    try:
        q = reach(params, arm, (u, v), axis_P, tip_beyond_mm=tip_beyond_mm,
                  spin_rad=math.radians(spin_deg), q0=q0)
    except ParallelLineError as exc:
        raise InvalidArgumentError(
            f"axis: the instrument direction {[float(x) for x in np.ravel(axis_P)]} is "
            f"parallel to the image plane (|k·kP| = {exc.sin_angle:.3g}); it would never cross "
            f"it", {"field": "axis", "sin_angle": exc.sin_angle}) from None
    except Arm6Error as exc:
        raise InvalidArgumentError(f"target: ({u}, {v}) px: {exc}", {"field": "target"}
                                   ) from None
    except HandEyeError as exc:
        raise InvalidArgumentError(f"axis: {exc}", {"field": "axis"}) from None
    q = _polish(params, arm, q, (u, v), axis_P, tip_beyond_mm)
    T = arm.fk(q)
    s = predict(params, T)
    tip_P = params.T_P_0 @ np.append(arm.tip(q), 1.0)
    return ReachResult(q_deg=[math.degrees(float(x)) for x in q], T_0_6=T.tolist(),
                       target_px=[u, v], predicted_px=[float(s[0]), float(s[1])],
                       error_px=float(np.hypot(s[0] - u, s[1] - v)),
                       tip_in_P_mm=[float(x) for x in tip_P[:3]])


# ------------------------------------------------------------------------ schema
def render_schema() -> str:
    """The JSON schema of OBS.json as docs/export_schemas.py renders it."""
    return json.dumps(HandEyeObservations.model_json_schema(), indent=1, sort_keys=True) + "\n"


def export_schema(path: Path | None = None) -> Path:
    """Write docs/handeye-observations.schema.json (or ``path``); returns the path."""
    out = path or Path(__file__).resolve().parents[1] / "docs" / "handeye-observations.schema.json"
    out.write_text(render_schema())
    return out


if __name__ == "__main__":
    print(f"wrote {export_schema()}")
