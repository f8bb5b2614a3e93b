"""The guidance job runner's dead-man (daemon/guidance/jobs.py), without zenoh: the starter
going cancels its running job and stops the robot, except for a job that a later session of
the same name started after the token went (a disappearance handled late on a busy machine)."""

from __future__ import annotations

import threading
import time
from typing import Any

from daemon.guidance.jobs import JobContext, JobRunner
from protocol.messages import JobState


def _runner() -> tuple[JobRunner, list[str], threading.Event]:
    stops: list[str] = []
    release = threading.Event()
    return JobRunner(publish=lambda _j: None, stop_robot=stops.append), stops, release


def _until_cancelled_or(release: threading.Event) -> Any:
    def fn(ctx: JobContext) -> dict[str, Any]:
        while not release.wait(0.01):
            ctx.check_cancel()
        return {}

    return fn


def test_starter_gone_cancels_its_job_and_stops_the_robot() -> None:
    jobs, stops, release = _runner()
    job = jobs.start("scan", _until_cancelled_or(release), "ws1")
    assert jobs.starter_gone("ws2") is None  # someone else
    assert jobs.starter_gone("ws1", time.monotonic()) is job
    jobs.join()
    assert job.state is JobState.CANCELLED and stops == [f"cancel of job {job.id}"]


def test_a_job_started_after_the_token_went_goes_on() -> None:
    jobs, stops, release = _runner()
    gone_at = time.monotonic()
    job = jobs.start("scan", _until_cancelled_or(release), "ws1")
    assert jobs.starter_gone("ws1", gone_at) is None
    assert job.state is JobState.RUNNING and stops == []
    release.set()
    jobs.join()
    assert job.state is JobState.DONE


def test_a_silent_starter_has_its_job_cancelled_and_the_robot_stopped() -> None:
    """Safety 15 for jobs: the starter's beats stop (a frozen workstation, a cut link)."""
    jobs, stops, release = _runner()
    job = jobs.start("scan", _until_cancelled_or(release), "ws1")
    t0 = time.monotonic()
    jobs.starter_beat("ws1")
    jobs.starter_beat("viewer")
    assert jobs.check_beats(0.2, now=t0 + 0.1) is None  # within the timeout
    assert jobs.check_beats(0.2, now=t0 + 0.5) is job  # silent for longer
    jobs.join()
    assert job.state is JobState.CANCELLED and stops == [f"cancel of job {job.id}"]


def test_a_starter_that_never_beat_is_left_to_its_token() -> None:
    jobs, stops, release = _runner()
    job = jobs.start("scan", _until_cancelled_or(release), "ws1")
    jobs.starter_beat("viewer")  # another client's beats, long ago
    assert jobs.check_beats(0.2, now=time.monotonic() + 10.0) is None
    assert job.state is JobState.RUNNING and stops == []
    release.set()
    jobs.join()
    assert job.state is JobState.DONE


def test_a_starter_whose_beats_had_stopped_before_the_job_is_left_to_its_token() -> None:
    """A stale beat of the name (an earlier session: the previous CLI process of a user, or
    a CLI run in the same test process) does not cancel a job a later session without
    presence started."""
    jobs, stops, release = _runner()
    jobs.starter_beat("ws1")
    time.sleep(0.3)  # its beats ended longer than the timeout before the job
    job = jobs.start("scan", _until_cancelled_or(release), "ws1")
    assert jobs.check_beats(0.2) is None
    assert job.state is JobState.RUNNING and stops == []
    release.set()
    jobs.join()
    assert job.state is JobState.DONE
