"""Frames of the guidance service: a grab thread pairs each frame with the robot's measured
state and keeps the latest; a publisher sends them on ``guidance/frame`` decimated to a rate,
with congestion control DROP so a slow viewer can never stall the service (viewers subscribe
with a ring channel)."""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
import zenoh
from numpy.typing import NDArray

from drivers.grabber import Frame, FrameGrabber, GrabberError, GrabberTimeoutError
from protocol.messages import FrameInfo, RobotMode, RobotState

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class PairedFrame:
    frame: Frame
    info: FrameInfo

    @property
    def image(self) -> NDArray[np.uint8]:
        return self.frame.image


class FrameSource:
    """Owns the grabber's thread. ``latest()`` and ``wait_after(t)`` serve the jobs."""

    def __init__(
        self,
        grabber: FrameGrabber,
        robot_state: Callable[[], tuple[RobotState | None, float]],
        publisher: zenoh.Publisher | None = None,
        publish_hz: float = 15.0,
    ) -> None:
        self._grabber = grabber
        self._robot_state = robot_state
        self._pub = publisher
        self._publish_period = 1.0 / publish_hz
        self._last_pub = 0.0
        self._cond = threading.Condition()
        self._latest: PairedFrame | None = None
        self._stop = threading.Event()
        self.errors = 0
        self._thread = threading.Thread(target=self._run, name="grabber", daemon=True)

    def start(self) -> None:
        self._grabber.start()
        self._thread.start()

    def _pair(self, frame: Frame) -> PairedFrame:
        state, received = self._robot_state()
        T = joints = moving = age = None
        if state is not None:
            T = state.T_R_P
            joints = [j.position for j in state.joints]
            moving = state.mode in (RobotMode.MOVING, RobotMode.HOMING)
            age = frame.timestamp_s - received
        h, w = frame.image.shape[:2]
        info = FrameInfo(
            seq=frame.sequence,
            timestamp_s=frame.timestamp_s,
            wall_time_s=frame.wall_time_s,
            width=w,
            height=h,
            dropped=frame.dropped,
            depth_mm=frame.depth_mm,
            source=frame.source,
            T_R_P=T,
            joints=joints,
            robot_moving=moving,
            robot_age_s=age,
        )
        return PairedFrame(frame, info)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                frame = self._grabber.grab(timeout_s=0.5)
            except GrabberTimeoutError:
                continue
            except GrabberError as exc:
                if self._stop.is_set():
                    return
                self.errors += 1
                log.warning("grab failed: %s", exc)
                time.sleep(0.2)
                continue
            paired = self._pair(frame)
            with self._cond:
                self._latest = paired
                self._cond.notify_all()
            now = time.monotonic()
            if self._pub is not None and now - self._last_pub >= self._publish_period:
                self._last_pub = now
                try:
                    self._pub.put(
                        paired.image.tobytes(),
                        attachment=paired.info.model_dump_json().encode(),
                    )
                except Exception:
                    log.exception("frame publish failed")

    def latest(self) -> PairedFrame | None:
        with self._cond:
            return self._latest

    def wait_after(self, t_mono: float, timeout_s: float = 2.0) -> PairedFrame:
        """The first frame acquired after ``t_mono`` (e.g. once the robot has settled)."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._latest is None or self._latest.frame.timestamp_s <= t_mono:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise TimeoutError(f"no frame after t={t_mono:.3f} within {timeout_s} s")
                self._cond.wait(remaining)
            return self._latest

    def close(self) -> None:
        self._stop.set()
        self._grabber.close()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)


def png_bytes(image: NDArray[np.uint8]) -> bytes:
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise ValueError("PNG encoding failed")
    return bytes(buf.tobytes())


def frame_from_sample(sample: zenoh.Sample) -> tuple[NDArray[np.uint8], FrameInfo]:
    """Decode a ``guidance/frame`` sample (raw bytes + FrameInfo attachment)."""
    if sample.attachment is None:
        raise ValueError("frame sample without attachment")
    info = FrameInfo.model_validate(json.loads(sample.attachment.to_bytes()))
    image = np.frombuffer(sample.payload.to_bytes(), dtype=np.uint8)
    return image.reshape(info.height, info.width), info
