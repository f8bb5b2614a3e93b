"""The guidance job runner's dead-man (daemon/guidance/jobs.py), without zenoh: the starter
going cancels its running job and stops the robot, except for a job that a later session of
the same name started after the token went (a disappearance handled late on a busy machine)."""

from __future__ import annotations

import threading
import time
from typing import Any

import pytest

from daemon.guidance.jobs import JobContext, JobRunner
from protocol.codec import decode, encode
from protocol.errors import InvalidArgumentError
from protocol.messages import JobState, JobStatus
from protocol.presence import Beats
from protocol.results import ScanResult

TIMEOUT_S = 0.2
TICK_S = 0.025


def _runner() -> tuple[JobRunner, list[str], threading.Event]:
    stops: list[str] = []
    release = threading.Event()
    beats = Beats(TIMEOUT_S, tick_s=TICK_S)
    return JobRunner(publish=lambda _j: None, stop_robot=stops.append, beats=beats), stops, release


def _tick_until(jobs: JobRunner, t0: float, t1: float) -> Any:
    """The watcher's ticks every TICK_S from t0 to t1 (synthetic times): the first job it
    cancelled, or None."""
    n = round((t1 - t0) / TICK_S)
    for i in range(n + 1):
        cancelled = jobs.check_beats(now=t0 + i * TICK_S)
        if cancelled is not None:
            return cancelled
    return None


def _scan_result() -> ScanResult:
    return ScanResult(path="/tmp/s.nrrd", name="s", outcome="complete", frames=1,
                      planned_frames=1, shape=[1, 1, 1], spacing_mm=[1.0] * 3,
                      origin_mm=[0.0] * 3, probe_calibration_id="p", coverage=1.0,
                      T_R_P_first=[[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0],
                                   [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]],
                      q_start=[0.0] * 4)


def _until_cancelled_or(release: threading.Event) -> Any:
    def fn(ctx: JobContext) -> ScanResult:
        while not release.wait(0.01):
            ctx.check_cancel()
        return _scan_result()

    return fn


def _ended(jobs: JobRunner, job_id: str) -> Any:
    deadline = time.monotonic() + 5.0
    while (st := jobs.get(job_id).status()).progress.state is JobState.RUNNING:
        assert time.monotonic() < deadline, "job still running"
        time.sleep(0.01)
    return st


def test_a_job_ends_with_its_typed_result_and_a_wrong_kind_is_an_internal_error() -> None:
    jobs, stops, release = _runner()
    release.set()
    st = _ended(jobs, jobs.start("scan", _until_cancelled_or(release), "ws1").id)
    assert st.progress.state is JobState.DONE
    assert isinstance(st.result, ScanResult) and st.result.frames == 1
    # the wire form names the kind, and reads back as the same model
    assert decode(encode(st), JobStatus).result == st.result
    # a job function that returns another kind's result is the service's own bug: FAILED,
    # internal, the robot stopped, no result kept
    st = _ended(jobs, jobs.start("target", _until_cancelled_or(release), "ws1").id)
    assert st.progress.state is JobState.FAILED and st.result is None
    assert st.error is not None and st.error.code.value == "internal"
    assert "returned a scan result" in st.error.message
    assert stops


def test_a_result_of_the_wrong_shape_is_refused_on_the_wire() -> None:
    jobs, _stops, release = _runner()
    release.set()
    st = _ended(jobs, jobs.start("scan", _until_cancelled_or(release), "ws1").id)
    wire = encode(st)
    with pytest.raises(InvalidArgumentError, match="frames"):
        decode(wire.replace(b'"frames":1', b'"frames":"1"'), JobStatus)
    with pytest.raises(InvalidArgumentError, match="kind"):
        decode(wire.replace(b'"kind":"scan","path"', b'"kind":"scanx","path"'), JobStatus)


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
    assert _tick_until(jobs, t0, t0 + TIMEOUT_S - TICK_S) is None  # within the timeout
    assert _tick_until(jobs, t0 + TIMEOUT_S, t0 + 0.5) is job  # silent for longer
    jobs.join()
    assert job.state is JobState.CANCELLED and stops == [f"cancel of job {job.id}"]


def test_the_watchers_own_stall_is_not_the_starters_silence() -> None:
    """The guidance service itself stalled 0.5 s (its beats wait in its queue): the starter
    gets the whole timeout after the watcher ticks again, then its silence stops the job."""
    jobs, stops, release = _runner()
    job = jobs.start("scan", _until_cancelled_or(release), "ws1")
    t0 = time.monotonic()
    jobs.starter_beat("ws1")
    assert jobs.check_beats(now=t0) is None
    resumed = t0 + 0.5  # no tick for 0.5 s: a stall
    assert _tick_until(jobs, resumed, resumed + TIMEOUT_S - TICK_S) is None
    assert job.state is JobState.RUNNING and stops == []
    assert _tick_until(jobs, resumed + TIMEOUT_S, resumed + 0.5) is job  # still silent after it
    jobs.join()
    assert job.state is JobState.CANCELLED


def _assert_left_to_its_token(jobs: JobRunner, job: Any, stops: list[str],
                              release: threading.Event, t: float) -> None:
    """Half a second of the watcher's ticks from ``t`` cancels nothing; the job then ends
    DONE when released."""
    assert _tick_until(jobs, t, t + 0.5) is None
    assert job.state is JobState.RUNNING and stops == []
    release.set()
    jobs.join()
    assert job.state is JobState.DONE


def test_a_starter_that_never_beat_is_left_to_its_token() -> None:
    jobs, stops, release = _runner()
    job = jobs.start("scan", _until_cancelled_or(release), "ws1")
    jobs.starter_beat("viewer")  # another client's beats, long ago
    _assert_left_to_its_token(jobs, job, stops, release, time.monotonic() + 10.0)


def test_a_starter_whose_beats_had_stopped_before_the_job_is_left_to_its_token() -> None:
    """A stale beat of the name (an earlier session: the previous CLI process of a user, or
    a CLI run in the same test process) does not cancel a job a later session without
    presence started."""
    jobs, stops, release = _runner()
    jobs.starter_beat("ws1")
    time.sleep(TIMEOUT_S + 0.1)  # its beats ended longer than the timeout before the job
    job = jobs.start("scan", _until_cancelled_or(release), "ws1")
    _assert_left_to_its_token(jobs, job, stops, release, time.monotonic())


def test_beats_do_not_count_the_receivers_own_stalls_as_silence() -> None:
    """``Beats`` on its own: a client's silence is the time since its last beat less the time
    the receiver was stalled meanwhile (a tick more than ``stall_s`` late); a shorter
    lateness is not a stall."""
    b = Beats(0.2, tick_s=0.01, stall_s=0.05)
    b.beat("ws1", at=100.0)
    for i in range(11):
        b.tick(100.0 + 0.01 * i)  # listening up to 100.10
    b.tick(100.14)  # 40 ms after the last tick: within tick + stall, not a stall
    assert b.stalls == 0
    b.tick(100.9)  # 760 ms: a stall; deaf from 100.15, when this tick was due
    assert b.stalls == 1
    assert b.silent_for("ws1", since=100.0, now=100.9) is None  # 0.9 s, 0.15 s of it heard
    for i in range(1, 6):
        b.tick(100.9 + 0.01 * i)
    assert b.silent_for("ws1", since=100.0, now=100.94) is None  # 0.19 s listening
    assert b.silent_for("ws1", since=100.0, now=100.96) == pytest.approx(0.96)  # 0.21 s
    assert b.silent_for("viewer", since=100.0, now=100.96) is None  # never beat
    assert b.silent_for("ws1", since=100.5, now=100.96) is None  # silent before `since`
    b.forget("ws1", gone_at=100.0)
    assert b.last("ws1") is None
    b.beat("ws1", at=102.0)
    b.forget("ws1", gone_at=101.5)  # a later session of the name beat since: kept
    assert b.last("ws1") == 102.0


def test_a_receiver_always_late_still_judges_silence() -> None:
    """The stall rule cannot blind the judge: a receiver whose every tick is a stall (90 ms
    late at a 10 ms tick) still finds a silent client, once it has listened for the timeout
    (10 ms a tick): 0.2 s of listening by the 20th stall."""
    b = Beats(0.2, tick_s=0.01, stall_s=0.05)
    b.beat("ws1", at=0.0)
    b.tick(0.0)
    t = 0.0
    while b.silent_for("ws1", since=0.0, now=t) is None:
        t = round(t + 0.1, 9)
        b.tick(t)
        assert t < 3.0, "never judged"
    assert b.stalls == pytest.approx(t / 0.1)
    assert b.listening.silence(0.0, t) == pytest.approx(0.2, abs=0.011)
    assert 2.0 <= t <= 2.2  # the timeout plus the 90 % of the time it was deaf
