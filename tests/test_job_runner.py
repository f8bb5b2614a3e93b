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
