"""One request at a time against the real services, judged (tests/test_properties.py and
bench/robustness.py).

Every request must end in exactly one of:

* a **clear error**: one error reply whose code is not ``internal``, with a message, naming
  the field when the code is ``invalid_argument``/``out_of_limits`` — and then no motion (no
  drive got a new target), no job, and the robot's mode as it was (nothing latched);
* **acceptance** followed by a clean completion or a clean refusal: a valid reply; a motion it
  started ends done, held or stopped (never FAULT), a job it started ends done, cancelled, or
  failed for a reason only the run could find (not ``invalid_argument``/``out_of_limits``/
  ``internal``: those were checkable at the door).

:class:`Outcome` records which, and what went wrong; the robot is brought back to ENABLED,
homed and commanded by the prober before the next request (:meth:`RobotProbe.restore`).
"""

from __future__ import annotations

import json
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import zenoh
from hypothesis import strategies as st
from zenoh import ext as zext

from config.kinematics import robot_model_from_config
from protocol.codec import decode
from protocol.errors import TrusbotError
from protocol.keys import Keys
from protocol.messages import (
    REQUEST_MODELS,
    CommandReply,
    ErrorReply,
    JobRequest,
    JobsReply,
    JobState,
    RobotMode,
    RobotState,
)
from tests.robot_rig import rpdo_frames
from tests.schema_strategies import request_payloads

KEYS = Keys("sim")
ME = "ws1"
DOOR_CODES = ("invalid_argument", "out_of_limits")
MOTION_WAIT_S = 3.0
"""An accepted motion still running after this is stopped (a clean refusal)."""
JOB_WAIT_S = 2.0
"""An accepted job still running after this is cancelled (a clean refusal)."""


@dataclass
class Outcome:
    command: str
    accepted: bool = False
    code: str | None = None
    problems: list[str] = field(default_factory=list)
    """What broke the rules (empty: a clean outcome)."""
    internal: bool = False
    moved_after_error: bool = False
    job_failed_at_door_reason: bool = False

    @property
    def clear_error(self) -> bool:
        return not self.accepted and not self.problems


def _check_error(out: Outcome, raw: bytes) -> ErrorReply | None:
    try:
        err = decode(raw, ErrorReply)
    except TrusbotError:
        out.problems.append(f"unreadable error reply {raw[:120]!r}")
        return None
    out.code = err.code.value
    if err.code.value == "internal":
        out.internal = True
        out.problems.append(f"internal error: {err.message}")
    if not err.message:
        out.problems.append("error without a message")
    if err.code.value in DOOR_CODES and not (err.details.get("field") or err.details.get("fields")):
        out.problems.append(f"{err.code.value} names no field: {err.message}")
    return err


class StateWatch:
    """Every ``robot/state`` sample must parse (counted while alive)."""

    def __init__(self, session: zenoh.Session) -> None:
        self.samples = 0
        self.bad: list[str] = []
        self._lock = threading.Lock()
        self._sub = zext.declare_advanced_subscriber(session, KEYS.robot_state, self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.samples += 1
            try:
                RobotState.model_validate_json(sample.payload.to_bytes())
            except ValueError as exc:
                self.bad.append(str(exc)[:200])

    def close(self) -> None:
        self._sub.undeclare()


def robot_overrides(config: Any) -> dict[str, st.SearchStrategy[Any]]:
    """Joint goals within the robot's limits (and poses from them), the prober's own name:
    so that a good share of the requests is valid and gets past the door."""
    kin = robot_model_from_config(config)
    joints = st.tuples(*(st.floats(j.lower, j.upper, allow_nan=False) for j in config.joints))
    return {
        "client": st.sampled_from(["anonymous", ME, ME, "someone-else"]),
        "for_client": st.sampled_from([None, None, ME, "guidance"]),
        "q": joints.map(list),
        "T_R_P": joints.map(lambda q: kin.fk(q).tolist()),
        "speed_scale": st.one_of(st.floats(0.2, 1.0), st.floats(1e-3, 1.0)),
    }


def robot_strategies(config: Any) -> dict[str, st.SearchStrategy[bytes]]:
    o = robot_overrides(config)
    return {name: request_payloads(model, o) for name, model in REQUEST_MODELS.items()}


class RobotProbe:
    """Requests to the robot service of a :class:`tests.service_rig.ServiceRig` (or a
    StackRig: ``session``, ``robot`` client, ``recorder``, ``controller``)."""

    def __init__(self, session: zenoh.Session, robot: Any, recorder: Any, controller: Any,
                 max_move_s: float) -> None:
        self.session = session
        self.robot = robot
        self.recorder = recorder
        self.ctrl = controller
        self.max_move_s = max_move_s

    def _raw(self, key: str, payload: bytes) -> list[zenoh.Reply]:
        return list(self.session.get(key, payload=payload, timeout=10.0))

    def held(self, t0: float) -> bool:
        """No drive got a new target since ``t0``."""
        time.sleep(0.05)  # a wrongly started motion sends its first step within a cycle
        self.recorder.flush()
        frames = self.recorder.since(t0)
        for ax in self.ctrl.axes:
            sent = {t for _, _, t in rpdo_frames(frames, ax.drive.node_id)}
            if not sent <= {ax.drive.target_counts}:
                return False
        return True

    def probe(self, name: str, payload: bytes) -> Outcome:
        out = Outcome(name)
        before = self.ctrl.mode
        t0 = time.monotonic()
        replies = self._raw(KEYS.robot_cmd(name, ME), payload)
        if len(replies) != 1:
            out.problems.append(f"{len(replies)} replies")
            return out
        r = replies[0]
        if r.err is not None:
            _check_error(out, r.err.payload.to_bytes())
            if not self.held(t0):
                out.moved_after_error = True
                out.problems.append("a drive got a new target after an error reply")
            if self.ctrl.mode is not before:
                out.problems.append(f"mode {before.value} -> {self.ctrl.mode.value} after an "
                                    "error reply")
            return out
        out.accepted = True
        assert r.ok is not None
        try:
            reply = decode(r.ok.payload.to_bytes(), CommandReply)
        except TrusbotError as exc:
            out.problems.append(f"invalid reply: {exc}")
            return out
        if reply.move_id is not None:
            self._follow(out, reply)
        if self.ctrl.mode is RobotMode.FAULT:
            out.problems.append("FAULT after an accepted request: "
                                + "; ".join(f.message for f in self.ctrl.state().faults))
        return out

    def _follow(self, out: Outcome, reply: CommandReply) -> None:
        d = reply.duration_s
        if d is None or not math.isfinite(d) or d > self.max_move_s:
            out.problems.append(f"accepted with duration {d}")
        deadline = time.monotonic() + MOTION_WAIT_S
        while True:
            st_ = self.robot.state()  # renews the motion watchdog, as a client would
            if st_.motion is None or st_.motion.move_id != reply.move_id:
                last = st_.last_motion or {}
                if last.get("move_id") == reply.move_id and last.get("result") not in (
                        "done", "held", "stopped"):
                    out.problems.append(f"motion ended {last}")
                return
            if time.monotonic() > deadline:
                self.robot.stop()  # a clean refusal: the prober does not wait any longer
                return
            time.sleep(0.05)

    def restore(self) -> None:
        """ENABLED, homed, no interlock, commanded by the prober, at rest."""
        c = self.robot
        st_ = c.state()
        if st_.commander not in (None, ME):
            c.take_control("prober: back in charge")
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            st_ = c.state()
            if st_.motion is not None:
                time.sleep(0.05)
                continue
            if st_.interlocks.needle_inserted:
                c.set_interlock(False)
            if st_.mode in (RobotMode.STOPPED, RobotMode.FAULT):
                c.clear_fault()
            elif st_.mode is RobotMode.DISABLED:
                c.enable()
            elif st_.mode is RobotMode.ENABLED and not st_.homed:
                r = c.home()
                c.wait_motion(r.move_id or 0, timeout_s=20.0)
            elif st_.mode is RobotMode.ENABLED:
                return
            else:
                time.sleep(0.05)
        raise AssertionError(f"robot not back to ENABLED and homed: {c.state().mode}")


# ---------------------------------------------------------------------------------------------
# the guidance service


def guidance_overrides(config: Any) -> dict[str, st.SearchStrategy[Any]]:
    rz = next(j for j in config.joints if j.name == "rz")
    d = next(j for j in config.joints if j.name == "d")
    small = st.floats(1.0, 10.0)
    return {
        "client": st.sampled_from(["anonymous", ME, ME]),
        "start": st.one_of(st.floats(math.degrees(rz.lower), math.degrees(rz.upper)),
                           st.floats(d.lower, d.upper)),
        "stop": st.one_of(st.floats(math.degrees(rz.lower), math.degrees(rz.upper)),
                          st.floats(d.lower, d.upper)),
        "step": st.one_of(small, st.floats(1e-3, 30.0)),
        "target_R_mm": st.tuples(st.floats(-80, 80), st.floats(-80, 80),
                                 st.floats(0, 150)).map(list),
        "depth_mm": st.sampled_from([None, 60.0, 80.0, 50.0]),
        "second_depth_mm": st.sampled_from([None, 60.0, 80.0, 40.0]),
        "job_id": st.sampled_from([None, "scan-00000000", "x"]),
    }


class GuidanceProbe:
    """Requests to the guidance service of a :class:`tests.stack_rig.StackRig`."""

    def __init__(self, rig: Any) -> None:
        self.rig = rig
        self.robot = RobotProbe(rig.session, rig.robot, _Recorder(rig), rig.robot_service
                                .controller, rig.config.loop.max_move_s)

    def _jobs(self) -> list[Any]:
        r = self.rig.session.get(KEYS.guidance_cmd("jobs", ME),
                                 payload=json.dumps({}).encode(), timeout=10.0)
        for reply in r:
            if reply.ok is not None:
                return decode(reply.ok.payload.to_bytes(), JobsReply).jobs
        raise AssertionError("jobs did not answer")

    def probe(self, name: str, payload: bytes) -> Outcome:
        out = Outcome(name)
        ctrl = self.robot.ctrl
        before_mode = ctrl.mode
        before_jobs = {j.progress.job_id for j in self._jobs()}
        last = ctrl.state().last_motion
        replies = list(self.rig.session.get(KEYS.guidance_cmd(name, ME), payload=payload,
                                            timeout=15.0))
        if len(replies) != 1:
            out.problems.append(f"{len(replies)} replies")
            return out
        r = replies[0]
        if r.err is not None:
            _check_error(out, r.err.payload.to_bytes())
            new = [j for j in self._jobs() if j.progress.job_id not in before_jobs]
            if new:
                out.problems.append(f"a job started although the reply is an error: {new}")
            st_ = ctrl.state()
            if st_.last_motion != last or st_.motion is not None:
                out.moved_after_error = True
                out.problems.append("the robot moved after an error reply")
            if ctrl.mode is not before_mode:
                out.problems.append(f"mode {before_mode.value} -> {ctrl.mode.value} after an "
                                    "error reply")
            return out
        out.accepted = True
        new = [j for j in self._jobs() if j.progress.job_id not in before_jobs]
        for job in new:
            self._follow(out, job.progress.job_id)
        return out

    def _follow(self, out: Outcome, job_id: str) -> None:
        deadline = time.monotonic() + JOB_WAIT_S
        cancelled = False
        while True:
            st_ = self._job(job_id)
            if st_.progress.state is not JobState.RUNNING:
                break
            if time.monotonic() > deadline:
                if cancelled:
                    out.problems.append(f"job {job_id} did not end after cancel")
                    return
                list(self.rig.session.get(KEYS.guidance_cmd("cancel", ME),
                                          payload=JobRequest(job_id=job_id).model_dump_json()
                                          .encode(), timeout=10.0))
                cancelled = True
                deadline = time.monotonic() + 15.0
            time.sleep(0.1)
        if st_.progress.state is JobState.FAILED and st_.error is not None:
            code = st_.error.code.value
            if code in DOOR_CODES or code == "internal":
                out.job_failed_at_door_reason = code in DOOR_CODES
                out.internal = code == "internal"
                out.problems.append(f"job {job_id} failed after acceptance: {code}: "
                                    f"{st_.error.message}")

    def _job(self, job_id: str) -> Any:
        for r in self.rig.session.get(KEYS.guidance_cmd("jobs", ME),
                                      payload=JobRequest(job_id=job_id).model_dump_json()
                                      .encode(), timeout=10.0):
            if r.ok is not None:
                return decode(r.ok.payload.to_bytes(), JobsReply).jobs[0]
        raise AssertionError("jobs did not answer")

    def restore(self) -> None:
        self.robot.restore()


class _Recorder:
    """The stack rig has no bus recorder: judge motion by the controller's own state."""

    def __init__(self, rig: Any) -> None:
        self.rig = rig

    def flush(self) -> None:
        return None

    def since(self, t0: float) -> list[Any]:
        return []
