"""Scripted scans: plan files (TOML) that the workstation client runs over zenoh.

A plan is a list of steps run in order: ``move``, ``scan``, ``calibrate_probe``,
``calibrate_needle``, ``target``, ``calibrate_handeye`` (fixed-probe systems), ``wait``,
``scene`` (simulator only) and ``interlock``. The
format is documented in ``docs/plan-format.md``; ``examples/scan-and-target.toml`` is one.

* :func:`load_plan` / :func:`parse_plan` validate a plan completely before anything moves
  (pydantic): every problem is reported with its step number (from 1, in file order), the
  step's kind and the field, e.g. ``step 3 (scan), field 'step': Input should be greater than
  0``, as a :class:`PlanError`.
* :func:`run_plan` first checks the plan against the robot it runs on (each ``move`` has one
  value per joint), then executes it: robot commands go to the robot service, guidance
  commands start jobs that are followed (``jobs``) to their end. On ANY error — a refusal, a
  failed or cancelled job, a timeout, Ctrl-C — the running job is cancelled and the robot is
  STOPPED (latched until ``clear_fault``), then a :class:`PlanStepError` naming the step is
  raised (Ctrl-C is re-raised as is, after the stop).

Units: degrees and millimetres in the plan file (as on the command line), radians and
millimetres on the wire.
"""

from __future__ import annotations

import logging
import time
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

import zenoh
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from protocol.client import RobotClient, call
from protocol.errors import (
    ServiceTimeoutError,
    TrusbotError,
    WrongStateError,
    error_for,
)
from protocol.keys import Keys
from protocol.messages import (
    CalibrateHandEyeRequest,
    CalibrateNeedleRequest,
    CalibrateProbeRequest,
    ClientId,
    JobReply,
    JobRequest,
    JobsReply,
    JobState,
    JobStatus,
    Request,
    RobotState,
    ScanRequest,
    SimSceneRequest,
    TargetRequest,
)

log = logging.getLogger(__name__)

FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
SpeedScale = Annotated[float, Field(gt=0.0, le=1.0, allow_inf_nan=False)]
ScanName = Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]{1,64}$")]


class _NoClient(BaseModel):
    """Steps that reuse a protocol request: the commanding client is the plan's, not a step's."""

    @model_validator(mode="before")
    @classmethod
    def _no_client(cls, data: Any) -> Any:
        if isinstance(data, Mapping) and "client" in data:
            raise ValueError("'client' is set once for the whole plan (top-level key 'client')")
        return data


class _Step(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)


class MoveStep(_Step):
    """Absolute joint move and wait until it ends: one value per joint, in the robot's joint
    order, degrees for rotary joints and mm for linear ones (the TRUS robot: ry, rx, rz in
    degrees, d in mm)."""

    do: Literal["move"]
    joints_deg_mm: Annotated[list[FiniteFloat], Field(min_length=1, max_length=16)]
    speed_scale: SpeedScale = 1.0
    timeout_s: Annotated[float, Field(gt=0.0, le=600.0, allow_inf_nan=False)] = 120.0

    def q(self, robot: RobotState) -> list[float]:
        """The joint vector on the wire (rad / mm) for ``robot``'s joints."""
        return [j.from_user(v) for v, j in zip(self.joints_deg_mm, robot.joints, strict=True)]


class ScanStep(_NoClient, ScanRequest):
    """A robotic 3-D scan (the ``scan`` guidance job); the fields of ScanRequest, with
    ``kind`` rotary (degrees about the probe axis) or linear (mm along the insertion axis)."""

    do: Literal["scan"]


class CalibrateProbeStep(_NoClient, CalibrateProbeRequest):
    """The probe calibration job (plane in the water tank); the fields of
    CalibrateProbeRequest."""

    do: Literal["calibrate_probe"]


class CalibrateNeedleStep(_NoClient, CalibrateNeedleRequest):
    """The needle-guide calibration job (implanted stylet); the fields of
    CalibrateNeedleRequest."""

    do: Literal["calibrate_needle"]


class CalibrateHandEyeStep(_NoClient, CalibrateHandEyeRequest):
    """The fixed-probe hand-eye calibration job (``arm6`` systems); the fields of
    CalibrateHandEyeRequest."""

    do: Literal["calibrate_handeye"]


class TargetStep(_Step):
    """Aim the needle guide at a point in R (``point_R_mm``) or at a voxel of a stored scan
    (``volume`` = the scan's name, e.g. one made earlier in the plan, ``voxel`` = i, j, k)."""

    do: Literal["target"]
    point_R_mm: Annotated[list[FiniteFloat], Field(min_length=3, max_length=3)] | None = None
    volume: ScanName | None = None
    voxel: Annotated[list[FiniteFloat], Field(min_length=3, max_length=3)] | None = None
    needle_length_mm: Annotated[float, Field(gt=0.0, le=500.0, allow_inf_nan=False)] | None = None
    mode: Literal["line", "tip"] = "line"
    move: bool = True
    speed_scale: SpeedScale = 1.0

    @model_validator(mode="after")
    def _one_target(self) -> TargetStep:
        if (self.point_R_mm is None) == (self.volume is None):
            raise ValueError("give exactly one of 'point_R_mm' or 'volume' (with 'voxel')")
        if (self.volume is None) != (self.voxel is None):
            raise ValueError("'volume' and 'voxel' go together")
        return self

    def to_request(self, client: str) -> TargetRequest:
        return TargetRequest(
            client=client,
            target_R_mm=self.point_R_mm,
            volume=self.volume,
            voxel=self.voxel,
            needle_length_mm=self.needle_length_mm,
            mode=self.mode,
            move=self.move,
            speed_scale=self.speed_scale,
        )


class WaitStep(_Step):
    do: Literal["wait"]
    seconds: Annotated[float, Field(ge=0.0, le=3600.0, allow_inf_nan=False)]


class SceneStep(_Step):
    """Simulator only: swap the phantom (plane, grid, gelatin, stylet), placed at the probe's
    current true pose."""

    do: Literal["scene"]
    scene: Literal["plane", "grid", "gelatin", "stylet"]


class InterlockStep(_Step):
    """Set or clear the needle-inserted interlock (while set, the robot refuses any motion
    that would move the needle guide)."""

    do: Literal["interlock"]
    needle_inserted: bool


Step = Annotated[
    MoveStep
    | ScanStep
    | CalibrateProbeStep
    | CalibrateNeedleStep
    | TargetStep
    | CalibrateHandEyeStep
    | WaitStep
    | SceneStep
    | InterlockStep,
    Field(discriminator="do"),
]
STEP_KINDS = (
    "move",
    "scan",
    "calibrate_probe",
    "calibrate_needle",
    "target",
    "calibrate_handeye",
    "wait",
    "scene",
    "interlock",
)


class Plan(BaseModel):
    """A plan file: ``name``, ``description``, ``client`` (the commanding client's id) and the
    ``[[steps]]``."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)
    name: str = "plan"
    description: str = ""
    client: ClientId = "plan"
    job_timeout_s: Annotated[float, Field(gt=0.0, le=86400.0, allow_inf_nan=False)] = 1800.0
    """Longest a guidance job may run before the plan cancels it and stops."""
    steps: Annotated[list[Step], Field(min_length=1, max_length=10000)]

    @model_validator(mode="after")
    def _scan_names(self) -> Plan:
        made: dict[str, int] = {}
        for i, st in enumerate(self.steps, start=1):
            if isinstance(st, ScanStep) and st.name is not None:
                if st.name in made:
                    raise _StepValueError(
                        i,
                        "scan",
                        "name",
                        f"scan {st.name!r} is already made by step "
                        f"{made[st.name]}; scans are never overwritten",
                    )
                made[st.name] = i
        for i, st in enumerate(self.steps, start=1):
            if isinstance(st, TargetStep) and st.volume in made and made[st.volume] > i:
                raise _StepValueError(
                    i,
                    "target",
                    "volume",
                    f"scan {st.volume!r} is made later, by step {made[st.volume]}",
                )
        return self


# --------------------------------------------------------------------------- errors
class _StepValueError(ValueError):
    def __init__(self, step: int, do: str, field_: str, message: str) -> None:
        super().__init__(message)
        self.step, self.do, self.field, self.message = step, do, field_, message


@dataclass(frozen=True)
class PlanProblem:
    """One validation problem: step number (from 1; None for a top-level key), the step's
    kind, the field (dotted path inside the step; None for the step as a whole), message."""

    step: int | None
    do: str | None
    field: str | None
    message: str

    def __str__(self) -> str:
        where = (
            f"step {self.step}" + (f" ({self.do})" if self.do else "")
            if self.step is not None
            else "plan"
        )
        return where + (f", field '{self.field}'" if self.field else "") + f": {self.message}"


class PlanError(ValueError):
    """A plan that does not validate; ``problems`` lists each one with its step and field."""

    def __init__(self, source: str, problems: list[PlanProblem]) -> None:
        self.source = source
        self.problems = problems
        super().__init__(f"{source}: " + "; ".join(str(p) for p in problems))


class PlanStepError(Exception):
    """A step failed while the plan ran (the robot has been stopped). ``step`` (from 1),
    ``do``, ``error`` (the cause, usually a :class:`TrusbotError` with its code) and
    ``results`` of the steps completed before it."""

    def __init__(self, step: int, do: str, error: BaseException, results: list[StepResult]) -> None:
        self.step, self.do, self.error, self.results = step, do, error, results
        super().__init__(f"step {step} ({do}) failed: {error}; the robot was stopped")


def _problems(data: Any, exc: ValidationError) -> list[PlanProblem]:
    steps = data.get("steps") if isinstance(data, Mapping) else None
    out = []
    for e in exc.errors():
        loc = list(e["loc"])
        msg = str(e["msg"]).removeprefix("Value error, ")
        ctx_err = (e.get("ctx") or {}).get("error")
        if isinstance(ctx_err, _StepValueError):
            out.append(PlanProblem(ctx_err.step, ctx_err.do, ctx_err.field, ctx_err.message))
            continue
        if len(loc) >= 2 and loc[0] == "steps" and isinstance(loc[1], int):
            i = loc[1]
            raw = steps[i] if isinstance(steps, list) and i < len(steps) else None
            do = raw.get("do") if isinstance(raw, Mapping) else None
            rest = loc[2:]
            if rest and isinstance(do, str) and rest[0] == do:
                rest = rest[1:]  # the discriminated union's tag
            if e["type"] in ("union_tag_not_found", "union_tag_invalid"):
                rest = ["do"]
                msg = (
                    f"'do' must be one of {', '.join(STEP_KINDS)}"
                    if do is not None
                    else f"missing 'do' (one of {', '.join(STEP_KINDS)})"
                )
            fld = ".".join(str(x) for x in rest) or None
            out.append(PlanProblem(i + 1, do if isinstance(do, str) else None, fld, msg))
        else:
            out.append(PlanProblem(None, None, ".".join(str(x) for x in loc) or None, msg))
    return out


def parse_plan(data: Mapping[str, Any], source: str = "<plan>") -> Plan:
    """Validate a plan given as the dict of a parsed TOML file; raises :class:`PlanError`."""
    try:
        return Plan.model_validate(dict(data))
    except ValidationError as exc:
        raise PlanError(source, _problems(data, exc)) from None


def load_plan(path: str | Path) -> Plan:
    """Read and validate a TOML plan file; raises :class:`PlanError` (TOML syntax errors
    included, with their line) or OSError."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise PlanError(str(p), [PlanProblem(None, None, None, f"TOML: {exc}")]) from None
    return parse_plan(data, str(p))


# --------------------------------------------------------------------------- running
@dataclass(frozen=True)
class StepResult:
    """What a step did: number (from 1), kind, result (a job's result; the robot's reached
    joints for a move; ...), duration."""

    step: int
    do: str
    result: dict[str, Any] = field(default_factory=dict)
    duration_s: float = 0.0


ProgressFn = Callable[[int, str, str], None]
"""``on_progress(step, do, message)``: called at each step start and at each job poll."""


class _Runner:
    def __init__(
        self,
        session: zenoh.Session,
        plan: Plan,
        system: str,
        on_progress: ProgressFn | None,
        poll_s: float,
    ) -> None:
        self.session = session
        self.plan = plan
        self.keys = Keys(system)
        self.robot = RobotClient(session, system, client_id=plan.client)
        self.on_progress = on_progress or (lambda _i, _d, _m: None)
        self.poll_s = poll_s
        self.job_id: str | None = None
        self.robot_state: RobotState | None = None

    def preflight(self) -> None:
        """Check the plan against the robot it is about to move, before anything moves: every
        ``move`` has one value per joint."""
        st = self.robot_state = self.robot.state()
        names = [j.name for j in st.joints]
        for i, step in enumerate(self.plan.steps, start=1):
            if isinstance(step, MoveStep) and len(step.joints_deg_mm) != len(names):
                raise PlanError(
                    f"plan {self.plan.name!r}",
                    [
                        PlanProblem(
                            i,
                            "move",
                            "joints_deg_mm",
                            f"{len(step.joints_deg_mm)} values; robot {st.system!r} has "
                            f"{len(names)} joints ({', '.join(names)})",
                        )
                    ],
                )

    def _guidance(self, name: str, req: Request, model: type[Any]) -> Any:
        return call(self.session, self.keys.guidance_cmd(name, self.plan.client), req, model, 10.0)

    def _job(self, i: int, do: str, name: str, req: Request) -> dict[str, Any]:
        reply: JobReply = self._guidance(name, req, JobReply)
        job_id = reply.job.progress.job_id
        self.job_id = job_id
        deadline = time.monotonic() + self.plan.job_timeout_s
        st: JobStatus = reply.job
        while st.progress.state is JobState.RUNNING:
            if time.monotonic() > deadline:
                raise ServiceTimeoutError(
                    f"job {job_id} still running after {self.plan.job_timeout_s:g} s",
                    {"job_id": job_id},
                )
            time.sleep(self.poll_s)
            jobs: JobsReply = self._guidance(
                "jobs", JobRequest(client=self.plan.client, job_id=job_id), JobsReply
            )
            st = jobs.jobs[0]
            p = st.progress
            self.on_progress(i, do, f"{job_id} {p.fraction * 100:5.1f} % {p.stage}: {p.message}")
        self.job_id = None
        if st.progress.state is JobState.FAILED:
            if st.error is None:
                raise WrongStateError(f"job {job_id} failed without an error", {"job_id": job_id})
            raise error_for(
                st.error.code,
                f"job {job_id}: {st.error.message}",
                {**st.error.details, "job_id": job_id},
            )
        if st.progress.state is JobState.CANCELLED:
            raise WrongStateError(f"job {job_id} was cancelled", {"job_id": job_id})
        done = {} if st.result is None else st.result.model_dump(mode="json")
        return {**done, "job_id": job_id}

    def step(self, i: int, st: Any) -> dict[str, Any]:
        c = self.plan.client
        if isinstance(st, MoveStep):
            if self.robot_state is None:  # read by the preflight
                raise WrongStateError("plan: no robot state before a move (preflight skipped)")
            q = st.q(self.robot_state)
            r = self.robot.move_joints(q, speed_scale=st.speed_scale, watchdog_s=5.0)
            if r.move_id is None:
                raise WrongStateError(f"move_joints gave no move id: {r.message}")
            end = self.robot.wait_motion(r.move_id, timeout_s=st.timeout_s)
            result = (end.last_motion or {}).get("result", "done")
            if result != "done":
                raise WrongStateError(f"move {r.move_id} ended {result}", {"move_id": r.move_id})
            return {"move_id": r.move_id, "q_reached": [j.position for j in end.joints]}
        if isinstance(
            st, ScanStep | CalibrateProbeStep | CalibrateNeedleStep | CalibrateHandEyeStep
        ):
            data = st.model_dump(exclude={"do"})
            base: type[Request] = (
                ScanRequest
                if isinstance(st, ScanStep)
                else CalibrateProbeRequest
                if isinstance(st, CalibrateProbeStep)
                else CalibrateNeedleRequest
                if isinstance(st, CalibrateNeedleStep)
                else CalibrateHandEyeRequest
            )
            return self._job(i, st.do, st.do, base.model_validate({**data, "client": c}))
        if isinstance(st, TargetStep):
            return self._job(i, st.do, "target", st.to_request(c))
        if isinstance(st, WaitStep):
            end_t = time.monotonic() + st.seconds
            while (left := end_t - time.monotonic()) > 0:
                time.sleep(min(left, 0.5))
            return {"waited_s": st.seconds}
        if isinstance(st, SceneStep):
            self._guidance("sim_scene", SimSceneRequest(client=c, scene=st.scene), JobsReply)
            return {"scene": st.scene}
        if isinstance(st, InterlockStep):
            reply = self.robot.set_interlock(st.needle_inserted)
            return {"needle_inserted": reply.state.interlocks.needle_inserted}
        raise TypeError(f"unknown step {st!r}")  # pragma: no cover - the union is closed

    def stop_everything(self, why: str) -> None:
        """Cancel the running job (the service then stops the robot too) and stop the robot;
        best effort: failures are logged, never raised over the original error."""
        if self.job_id is not None:
            try:
                self._guidance(
                    "cancel", JobRequest(client=self.plan.client, job_id=self.job_id), JobReply
                )
            except TrusbotError as exc:
                log.error("could not cancel job %s: %s", self.job_id, exc)
        try:
            self.robot.stop()
            log.warning("robot stopped: %s", why)
        except TrusbotError as exc:
            log.error("could not stop the robot after %s: %s", why, exc)


def run_plan(
    session: zenoh.Session,
    plan: Plan,
    system: str = "sim",
    *,
    on_progress: ProgressFn | None = None,
    poll_s: float = 0.5,
) -> list[StepResult]:
    """Run ``plan`` over ``session`` (connected to the robot and guidance services of
    ``system``); returns one :class:`StepResult` per step. On any error the running job is
    cancelled, the robot stopped and :class:`PlanStepError` raised naming the step. A plan
    that does not fit the robot (:meth:`_Runner.preflight`) raises :class:`PlanError` with
    nothing moved."""
    runner = _Runner(session, plan, system, on_progress, poll_s)
    runner.preflight()
    results: list[StepResult] = []
    for i, st in enumerate(plan.steps, start=1):
        runner.on_progress(i, st.do, "start")
        t0 = time.monotonic()
        try:
            res = runner.step(i, st)
        except Exception as exc:
            runner.stop_everything(f"plan {plan.name!r} step {i} ({st.do}) failed: {exc}")
            raise PlanStepError(i, st.do, exc, results) from exc
        except BaseException:  # Ctrl-C: stop, then let it through
            runner.stop_everything(f"plan {plan.name!r} interrupted at step {i} ({st.do})")
            raise
        results.append(StepResult(i, st.do, res, time.monotonic() - t0))
        log.info(
            "plan %s: step %d (%s) done in %.1f s", plan.name, i, st.do, results[-1].duration_s
        )
    return results


__all__ = [
    "CalibrateHandEyeStep",
    "CalibrateNeedleStep",
    "CalibrateProbeStep",
    "InterlockStep",
    "MoveStep",
    "Plan",
    "PlanError",
    "PlanProblem",
    "PlanStepError",
    "ScanStep",
    "SceneStep",
    "Step",
    "StepResult",
    "TargetStep",
    "WaitStep",
    "load_plan",
    "parse_plan",
    "run_plan",
]
