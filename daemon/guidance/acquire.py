"""The two steps every guidance job repeats: move the robot and let it settle, then take a frame
grabbed after that with the robot at rest (the probe, scan, needle, validation and hand-eye jobs
all acquire this way)."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

from daemon.guidance.frames import FrameSource, PairedFrame
from daemon.guidance.jobs import JobContext
from protocol.client import RobotClient
from protocol.errors import FaultError, WrongStateError


def move_and_settle(
    ctx: JobContext, robot: RobotClient, q: Sequence[float], speed: float, settle_s: float
) -> float:
    """Move to ``q`` (cancel checked while moving), wait ``settle_s`` and return the monotonic
    time after which a frame shows the robot at rest. A move that ends other than ``done``
    raises FaultError."""
    r = robot.move_joints(list(q), speed_scale=speed, watchdog_s=5.0)

    def check(_st: object) -> None:
        ctx.check_cancel()

    st = robot.wait_motion(r.move_id, timeout_s=60.0, on_progress=check)
    if (st.last_motion or {}).get("result") != "done":
        raise FaultError(f"move {r.move_id} ended {st.last_motion}")
    time.sleep(settle_s)
    return time.monotonic()


def frame_at_rest(
    ctx: JobContext,
    frames: FrameSource,
    after: float,
    accept: Callable[[PairedFrame], bool],
    what: str,
    timeout_s: float = 3.0,
) -> PairedFrame:
    """The first frame grabbed after ``after`` that ``accept`` takes (robot at rest, its pose
    known, ...); WrongStateError("no frame with <what>") after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    t = after
    while True:
        ctx.check_cancel()
        f = frames.wait_after(t, timeout_s=2.0)
        if accept(f):
            return f
        if time.monotonic() > deadline:
            raise WrongStateError(f"no frame with {what}")
        t = f.frame.timestamp_s
