"""Frame grabber on OpenCV's VideoCapture: V4L2 index or path, URL (RTSP, HTTP), video file.

Two modes:

- ``latest`` (default for devices and URLs): a grab thread reads continuously and keeps only
  the newest frame, so ``grab`` never returns a stale frame from the driver's queue; frames it
  overwrites before the consumer takes them count as dropped.
- ``sequential`` (default for video files): ``grab`` reads the next frame itself; nothing is
  dropped.

Timestamps: ``timestamp_s`` is taken on the host's monotonic clock right after
``VideoCapture.grab()`` returns (before decoding). OpenCV's V4L2 backend reports the driver's
buffer time stamp in ``CAP_PROP_POS_MSEC``, which on Linux is on the same monotonic clock; when
that value is within ``DEVICE_CLOCK_TOLERANCE_S`` of the host clock (and not ahead of it) it is
used instead, as the kernel's capture time is closer to the truth. For video files
``CAP_PROP_POS_MSEC`` is the media time, reported as ``device_time_s``.

A device that stops delivering (``read_failures_to_reconnect`` failed reads in a row) is
released and reopened with exponential backoff (``backoff_initial_s`` doubling to
``backoff_max_s``); ``stats.reconnects`` counts the successful reopenings and the frame counter
carries on. After ``max_reconnect_attempts`` failed attempts in a row (None: forever) the next
``grab`` raises GrabberInitError naming the device. A video file at its end ends the stream
(``on_eof="end"``), rewinds (``"loop"``), or is treated as a lost device (``"reconnect"``, for
a file that is being replaced, and for tests of the reconnect path).

Note: OpenCV's own read timeout bounds how quickly a vanished V4L2 device is noticed (a
blocked ``read`` is not interruptible); ``close()`` waits ``join_timeout_s`` for the thread.
"""

from __future__ import annotations

import logging
import os
import stat
import threading
import time
from typing import Literal

import cv2
import numpy as np

from drivers.grabber.base import FrameGrabber, RawFrame, now_s
from drivers.grabber.errors import (
    GrabberEndOfStream,
    GrabberError,
    GrabberInitError,
    GrabberOperationError,
)

log = logging.getLogger(__name__)

DEVICE_CLOCK_TOLERANCE_S = 2.0

Mode = Literal["auto", "latest", "sequential"]
OnEof = Literal["end", "loop", "reconnect"]

_API_NAMES = {"any": cv2.CAP_ANY, "v4l2": cv2.CAP_V4L2, "ffmpeg": cv2.CAP_FFMPEG}


def _is_regular_file(device: int | str) -> bool:
    if isinstance(device, int):
        return False
    try:
        return stat.S_ISREG(os.stat(device).st_mode)
    except OSError:
        return False


class OpenCVGrabber(FrameGrabber):
    """Frames from ``cv2.VideoCapture(device)`` (see the module docstring).

    device: V4L2 index (int, or a string of digits), device path, URL or video file path.
    api: ``"any"``, ``"v4l2"``, ``"ffmpeg"`` or a ``cv2.CAP_*`` number. width/height/fps:
    requested capture format (devices; ignored by files). mode: ``"latest"``, ``"sequential"``
    or ``"auto"`` (sequential for regular files, latest otherwise).
    """

    def __init__(self, device: int | str, *, api: str | int = "any", mode: Mode = "auto",
                 on_eof: OnEof = "end", width: int | None = None, height: int | None = None,
                 fps: float | None = None, read_failures_to_reconnect: int = 3,
                 backoff_initial_s: float = 0.1, backoff_max_s: float = 5.0,
                 max_reconnect_attempts: int | None = None, join_timeout_s: float = 5.0,
                 name: str | None = None) -> None:
        if isinstance(device, str) and device.strip().isdigit():
            device = int(device.strip())
        if not isinstance(device, int | str) or isinstance(device, bool) or device == "":
            raise ValueError(f"device must be an index, path or URL, got {device!r}")
        if isinstance(api, str):
            if api.lower() not in _API_NAMES:
                raise ValueError(f"api must be one of {sorted(_API_NAMES)} or a cv2.CAP_* "
                                 f"number, got {api!r}")
            api = _API_NAMES[api.lower()]
        if mode not in ("auto", "latest", "sequential"):
            raise ValueError(f"mode must be auto, latest or sequential, got {mode!r}")
        if on_eof not in ("end", "loop", "reconnect"):
            raise ValueError(f"on_eof must be end, loop or reconnect, got {on_eof!r}")
        if read_failures_to_reconnect < 1:
            raise ValueError(f"read_failures_to_reconnect must be >= 1, "
                             f"got {read_failures_to_reconnect!r}")
        if not 0 < backoff_initial_s <= backoff_max_s:
            raise ValueError(f"need 0 < backoff_initial_s <= backoff_max_s, got "
                             f"{backoff_initial_s!r}, {backoff_max_s!r}")
        if max_reconnect_attempts is not None and max_reconnect_attempts < 1:
            raise ValueError(f"max_reconnect_attempts must be >= 1 or None, "
                             f"got {max_reconnect_attempts!r}")
        super().__init__(name or f"opencv:{device}")
        self.device = device
        self.api = int(api)
        self.is_file = _is_regular_file(device)
        self.mode: Literal["latest", "sequential"] = (
            ("sequential" if self.is_file else "latest") if mode == "auto" else mode)
        self.on_eof = on_eof
        self._props = [(cv2.CAP_PROP_FRAME_WIDTH, width), (cv2.CAP_PROP_FRAME_HEIGHT, height),
                       (cv2.CAP_PROP_FPS, fps)]
        self._failures_to_reconnect = read_failures_to_reconnect
        self._backoff_initial_s = backoff_initial_s
        self._backoff_max_s = backoff_max_s
        self._max_attempts = max_reconnect_attempts
        self._join_timeout_s = join_timeout_s

        self._cap: cv2.VideoCapture | None = None
        self._counter = 0
        self._failures = 0
        self._backoff_s = backoff_initial_s
        self._next_attempt = 0.0
        self._attempts = 0
        # latest mode: the newest frame, or the error that ended the thread
        self._cond = threading.Condition()
        self._slot: RawFrame | None = None
        self._error: GrabberError | None = None
        self._thread: threading.Thread | None = None

    # -- device -------------------------------------------------------------------------------

    def _open(self) -> cv2.VideoCapture | None:
        cap = cv2.VideoCapture(self.device, self.api)
        if not cap.isOpened():
            cap.release()
            return None
        for prop, value in self._props:
            if value is not None and not self.is_file and not cap.set(prop, float(value)):
                log.warning("%s: device refused property %d = %r", self.source, prop, value)
        return cap

    def _release(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    def _start_internal(self) -> None:
        cap = self._open()
        if cap is None:
            kind = "file" if self.is_file else "device"
            hint = ""
            if (isinstance(self.device, str) and "://" not in self.device
                    and not os.path.exists(self.device)):
                hint = " (no such file or device)"
            raise GrabberInitError(f"{self.source}: OpenCV cannot open {kind} "
                                   f"{self.device!r}{hint}")
        self._cap = cap
        log.info("%s: opened (%s backend, %s mode)", self.source, cap.getBackendName(),
                 self.mode)
        if self.mode == "latest":
            self._thread = threading.Thread(target=self._run, name=f"grabber-{self.source}",
                                            daemon=True)
            self._thread.start()

    def _schedule_reconnect(self, why: str) -> None:
        log.warning("%s: %s; reconnecting", self.source, why)
        self._release()
        self._failures = 0
        self._backoff_s = self._backoff_initial_s
        self._attempts = 0
        self._next_attempt = time.monotonic()

    def _read_next(self, deadline: float | None) -> RawFrame | None:
        """One frame, reopening the device as needed; None at the deadline or when closing."""
        while not self._is_closing:
            now = time.monotonic()
            if self._cap is None:
                if now < self._next_attempt:
                    if deadline is not None and now >= deadline:
                        return None
                    wake = self._next_attempt if deadline is None else min(
                        self._next_attempt, deadline)
                    if self._wait(wake - now):
                        return None
                    continue
                cap = self._open()
                if cap is not None:
                    self._cap = cap
                    self._count_reconnect()
                    log.info("%s: reconnected after %d failed attempt(s)", self.source,
                             self._attempts)
                    self._attempts = 0
                    continue
                self._attempts += 1
                if self._max_attempts is not None and self._attempts >= self._max_attempts:
                    raise GrabberInitError(f"{self.source}: device {self.device!r} is gone; "
                                           f"{self._attempts} reconnect attempts failed")
                self._next_attempt = time.monotonic() + self._backoff_s
                self._backoff_s = min(2.0 * self._backoff_s, self._backoff_max_s)
                if deadline is not None and time.monotonic() >= deadline:
                    return None
                continue
            if not self._cap.grab():
                self._on_read_failure()
                if deadline is not None and time.monotonic() >= deadline:
                    return None
                continue
            t_mono, t_wall = now_s()
            pos_s = self._cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0
            ok, image = self._cap.retrieve()
            if not ok or image is None:
                self._on_read_failure()
                continue
            self._failures = 0
            device_time: float | None = None
            if self.is_file:
                device_time = pos_s
            elif 0.0 < t_mono - pos_s < DEVICE_CLOCK_TOLERANCE_S:
                device_time = pos_s  # V4L2 buffer time on the monotonic clock
                t_wall -= t_mono - pos_s
                t_mono = pos_s
            counter = self._counter
            self._counter += 1
            return RawFrame(image=np.asarray(image, dtype=np.uint8), counter=counter,
                            timestamp_s=t_mono, wall_time_s=t_wall, device_time_s=device_time)
        return None

    def _on_read_failure(self) -> None:
        if self.is_file:
            if self.on_eof == "end":
                raise GrabberEndOfStream(f"{self.source}: end of video file after "
                                         f"{self._counter} frames")
            if self.on_eof == "loop":
                if (self._cap is None or self._counter == 0
                        or not self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)):
                    raise GrabberOperationError(f"{self.source}: cannot rewind the file")
                return
            self._schedule_reconnect("end of file")
            return
        self._failures += 1
        if self._failures >= self._failures_to_reconnect:
            self._schedule_reconnect(f"{self._failures} failed reads")
        else:
            self._wait(0.01)

    # -- latest mode: the grab thread ---------------------------------------------------------

    def _run(self) -> None:
        try:
            while not self._is_closing:
                raw = self._read_next(None)
                if raw is None:
                    break
                with self._cond:
                    self._slot = raw  # an unconsumed frame is overwritten: counted as dropped
                    self._cond.notify_all()
        except GrabberError as exc:
            with self._cond:
                self._error = exc
                self._cond.notify_all()
        except Exception as exc:
            log.exception("%s: grab thread failed", self.source)
            with self._cond:
                self._error = GrabberOperationError(f"{self.source}: grab thread failed: {exc}")
                self._error.__cause__ = exc
                self._cond.notify_all()
        finally:
            self._release()

    def _take_latest(self, deadline: float) -> RawFrame | None:
        with self._cond:
            while self._slot is None and self._error is None and not self._is_closing:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._cond.wait(remaining)
            if self._slot is not None:
                raw, self._slot = self._slot, None
                return raw
            if self._error is not None:
                raise self._error
            return None

    # -- FrameGrabber -------------------------------------------------------------------------

    def _grab_internal(self, deadline: float) -> RawFrame | None:
        if self.mode == "latest":
            return self._take_latest(deadline)
        return self._read_next(deadline)

    def _close_internal(self) -> None:
        with self._cond:
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(self._join_timeout_s)
            if self._thread.is_alive():
                log.error("%s: grab thread did not stop within %.1f s (blocked in OpenCV)",
                          self.source, self._join_timeout_s)
                return  # the thread releases the device when its read returns
        self._release()

    @property
    def capture(self) -> cv2.VideoCapture | None:
        """The underlying VideoCapture (None while reconnecting); for diagnostics only."""
        return self._cap
