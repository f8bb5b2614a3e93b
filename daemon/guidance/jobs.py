"""Long jobs of the guidance service (calibration, scan, validation): one at a time, since there
is one robot. ``start`` replies at once with the job; progress goes to
``guidance/job/<id>/progress``; ``cancel`` stops the job AND the robot (the stop is sent before
the job thread even notices)."""

from __future__ import annotations

import logging
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from protocol.errors import BusyError, InternalError, NotFoundError, TrusbotError
from protocol.messages import ErrorReply, JobProgress, JobState, JobStatus
from protocol.presence import Beats
from protocol.results import JobResult

log = logging.getLogger(__name__)


class JobCancelledError(Exception):
    """Raised inside a job at its next check after ``cancel``."""


@dataclass
class Job:
    id: str
    kind: str
    client: str = "anonymous"
    cancel: threading.Event = field(default_factory=threading.Event)
    state: JobState = JobState.RUNNING
    fraction: float = 0.0
    stage: str = "starting"
    message: str = ""
    result: JobResult | None = None
    error: ErrorReply | None = None
    thread: threading.Thread | None = None
    started: float = field(default_factory=time.monotonic)
    cancelled_by: str | None = None
    """Who cancelled it (a client, or the dead-man's reason); None while not cancelled."""

    def progress(self) -> JobProgress:
        return JobProgress(
            job_id=self.id,
            kind=self.kind,
            state=self.state,
            fraction=self.fraction,
            stage=self.stage,
            message=self.message,
            mono_time=time.monotonic(),
            wall_time=time.time(),
        )

    def status(self) -> JobStatus:
        return JobStatus(progress=self.progress(), result=self.result, error=self.error)


class JobContext:
    """What a job function sees: progress reporting and cancellation checks."""

    def __init__(self, job: Job, publish: Callable[[Job], None]) -> None:
        self.job = job
        self._publish = publish

    def progress(self, fraction: float, stage: str, message: str = "") -> None:
        self.check_cancel()
        self.job.fraction = max(0.0, min(1.0, fraction))
        self.job.stage = stage
        self.job.message = message
        self._publish(self.job)

    def check_cancel(self) -> None:
        if self.job.cancel.is_set():
            raise JobCancelledError(self.job.id)

    @property
    def cancelled(self) -> bool:
        return self.job.cancel.is_set()


JobFn = Callable[[JobContext], JobResult]


def _why(job: Job) -> str:
    return f"cancelled by {job.cancelled_by}" if job.cancelled_by else "cancelled"


class JobRunner:
    """Runs one job at a time on its own thread. ``authorize(client, kind)`` (if given) runs
    before a job starts and raises when ``client`` may not start it (e.g. it does not command
    the robot). ``beats`` (if given) judges the starters' liveness beats (``check_beats``)."""

    def __init__(
        self,
        publish: Callable[[Job], None],
        stop_robot: Callable[[str], None],
        authorize: Callable[[str, str], None] | None = None,
        beats: Beats | None = None,
    ) -> None:
        self._publish = publish
        self._stop_robot = stop_robot
        self._authorize = authorize
        self._lock = threading.Lock()
        self._jobs: dict[str, Job] = {}
        self._order: list[str] = []
        self.beats = beats  # the starters' beats; None: no dead-man on beats

    def running(self) -> Job | None:
        with self._lock:
            return next((j for j in self._jobs.values() if j.state is JobState.RUNNING), None)

    def starter_beat(self, client: str) -> None:
        """A liveness beat of ``client`` arrived (zenoh's thread: one dict store)."""
        if self.beats is not None:
            self.beats.beat(client)

    def check_beats(self, now: float | None = None) -> Job | None:
        """The dead-man for jobs (safety 15), one tick of it: the running job's starter was
        beating when the job started and has now been silent for the timeout
        (``Beats.silent_for``): cancel it (the robot stops first). A starter that never beat,
        or had stopped beating before the job started (a later session of that name without
        presence), is left to its liveliness token."""
        now = time.monotonic() if now is None else now
        if self.beats is None:
            return None
        self.beats.tick(now)
        job = self.running()
        if job is None:
            return None
        silent = self.beats.silent_for(job.client, job.started, now)
        if silent is None:
            return None
        log.warning(
            "job %s: its starter %s silent for %.0f ms (dead-man timeout %.0f ms); cancelling",
            job.id, job.client, silent * 1e3, self.beats.timeout_s * 1e3,
        )  # fmt: skip
        return self.starter_gone(job.client, now)

    def starter_gone(self, client: str, gone_at: float | None = None) -> Job | None:
        """The dead-man for jobs: the running job's starter vanished (at monotonic time
        ``gone_at``, default now): cancel it (the robot stops first). A job that ``client``
        started after ``gone_at`` came from a later session of that name: it goes on."""
        job = self.running()
        if job is None or job.client != client:
            return None
        if gone_at is not None and job.started > gone_at:
            return None
        log.warning("job %s: its starter %s vanished; cancelling", job.id, client)
        return self.cancel(job.id, by=f"dead-man ({client} gone or silent)")

    def start(self, kind: str, fn: JobFn, client: str = "anonymous") -> Job:
        if self._authorize is not None:
            self._authorize(client, kind)
        with self._lock:
            busy = next((j for j in self._jobs.values() if j.state is JobState.RUNNING), None)
            if busy is not None:
                raise BusyError(
                    f"job {busy.id} ({busy.kind}) is running; cancel it or wait",
                    {"job_id": busy.id},
                )
            job = Job(id=f"{kind}-{secrets.token_hex(4)}", kind=kind, client=client)
            self._jobs[job.id] = job
            self._order.append(job.id)
            if len(self._order) > 50:
                self._jobs.pop(self._order.pop(0), None)
        ctx = JobContext(job, self._publish)
        job.thread = threading.Thread(
            target=self._run, args=(job, ctx, fn), name=f"job-{job.id}", daemon=True
        )
        job.thread.start()
        return job

    def _run(self, job: Job, ctx: JobContext, fn: JobFn) -> None:
        self._publish(job)
        try:
            result = fn(ctx)
            if result.kind != job.kind:
                raise InternalError(f"job {job.id} returned a {result.kind} result")
            job.result = result
            job.state = JobState.DONE
            job.fraction, job.stage = 1.0, "done"
        except JobCancelledError:
            job.state, job.stage, job.message = JobState.CANCELLED, "cancelled", _why(job)
        except TrusbotError as err:
            if job.cancel.is_set():  # the robot refusing motion after a cancel's stop
                job.state, job.stage, job.message = JobState.CANCELLED, "cancelled", _why(job)
            else:
                job.state, job.message = JobState.FAILED, str(err)
                job.error = ErrorReply(
                    code=err.code,
                    message=err.message,
                    details={
                        k: repr(v) if not isinstance(v, str | int | float | bool | None) else v
                        for k, v in err.details.items()
                    },
                )
                self._safe_stop(f"job {job.id} failed")
        except Exception as exc:
            log.exception("job %s crashed", job.id)
            err2 = InternalError(f"{type(exc).__name__}: {exc}")
            job.state, job.message = JobState.FAILED, str(err2)
            job.error = ErrorReply(code=err2.code, message=err2.message)
            self._safe_stop(f"job {job.id} crashed")
        self._publish(job)

    def _safe_stop(self, why: str) -> None:
        try:
            self._stop_robot(why)
        except TrusbotError as exc:
            log.error("could not stop the robot after %s: %s", why, exc)

    def get(self, job_id: str) -> Job:
        with self._lock:
            job = self._jobs.get(job_id)
        if job is None:
            raise NotFoundError(f"no job {job_id!r}", {"job_id": job_id})
        return job

    def list(self) -> list[Job]:
        with self._lock:
            return [self._jobs[i] for i in self._order if i in self._jobs]

    def find(self, job_id: str | None) -> Job:
        """Job ``job_id``, or the running one when None; NotFoundError otherwise."""
        job = self.get(job_id) if job_id is not None else self.running()
        if job is None:
            raise NotFoundError("no job is running", {"job_id": job_id})
        return job

    def cancel(self, job_id: str | None, by: str | None = None) -> Job:
        """Cancel ``job_id`` (default: the running job) on behalf of ``by`` (a client, or why);
        the robot stops first. Who may cancel is the caller's check (the service's)."""
        job = self.find(job_id)
        if job.state is JobState.RUNNING:
            if job.cancelled_by is None:
                job.cancelled_by = by
            job.cancel.set()
            self._safe_stop(f"cancel of job {job.id}")
        return job

    def join(self, timeout_s: float = 5.0) -> None:
        for job in self.list():
            if job.thread is not None:
                job.thread.join(timeout=timeout_s)
