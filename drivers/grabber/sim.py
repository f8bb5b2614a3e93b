"""Simulated frame grabber: an injected render callable driven at a fixed frame rate.

Frame k of the source is due at ``t0 + k / fps`` (monotonic s, ``t0`` = ``start()``). ``grab``
waits for the next due frame when the consumer is fast; when it is slow, it renders only the
latest due frame and the skipped ones count as dropped (a real grabber feeding a slow consumer
loses them too). The render callable gets the frame's due time on the monotonic clock, so the
caller can render what the probe sees at the robot's true pose at that instant::

    def render(now: float) -> tuple[image, T_R_P | None, depth_mm | None]: ...

The image may be (H, W) or colour uint8; T_R_P a 4x4 pose in the robot base frame (mm).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from drivers.grabber.base import FrameGrabber, RawFrame, wall_for
from drivers.grabber.errors import GrabberOperationError

RenderFn = Callable[[float], tuple[NDArray[np.uint8], NDArray[np.float64] | None, float | None]]


class SimGrabber(FrameGrabber):
    """Frames from ``render(now)`` at ``fps`` frames per second (see the module docstring)."""

    def __init__(self, render: RenderFn, fps: float = 30.0, name: str = "sim") -> None:
        if not callable(render):
            raise TypeError(f"render must be callable, got {render!r}")
        if not (isinstance(fps, int | float) and math.isfinite(fps) and 0 < fps <= 10_000):
            raise ValueError(f"fps must be in (0, 10000], got {fps!r}")
        super().__init__(name)
        self._render = render
        self.fps = float(fps)
        self._t0 = 0.0
        self._next_k = 0

    def _start_internal(self) -> None:
        self._t0 = time.monotonic()
        self._next_k = 0

    def _due(self, k: int) -> float:
        return self._t0 + k / self.fps

    def _grab_internal(self, deadline: float) -> RawFrame | None:
        while True:
            now = time.monotonic()
            latest = math.floor((now - self._t0) * self.fps)
            if latest >= self._next_k:
                k = latest
                break
            due = self._due(self._next_k)
            if due > deadline:
                self._wait(deadline - now)
                return None
            if self._wait(due - now):
                return None
        t_k = self._due(k)
        try:
            image, T_R_P, depth_mm = self._render(t_k)
        except Exception as exc:
            raise GrabberOperationError(f"{self.source}: render({t_k:.6f}) failed: "
                                        f"{exc}") from exc
        self._next_k = k + 1
        return RawFrame(image=image, counter=k, timestamp_s=t_k, wall_time_s=wall_for(t_k),
                        T_R_P=T_R_P, depth_mm=depth_mm, device_time_s=t_k)

    def _close_internal(self) -> None:
        return None
