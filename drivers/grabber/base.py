"""The frame-grabber interface: one abstract base, backends override ``_..._internal``.

The shape is python-can's ``BusABC``: the public :meth:`FrameGrabber.grab` does the common work
(state checks, the deadline, grey conversion, pose validation, sequence numbers and drop
accounting, statistics) and calls the protected :meth:`FrameGrabber._grab_internal` that each
backend overrides. ``close()`` is safe twice and from another thread (it wakes a blocked
``grab``); every grabber is a context manager (``with`` starts and closes it).

Drop accounting is the same for every backend: each raw frame carries the backend's frame
``counter``, which starts at 0 at ``start()`` and increases by one for every frame the source
produced; every counter value the consumer never received is a dropped frame (a frame the
simulator or a replay skipped because the consumer was slow, or a frame the OpenCV grab thread
overwrote before anyone took it).

Clocks: ``timestamp_s`` is the acquisition time on the host's monotonic clock
(``time.monotonic``, the clock the robot service timestamps joint states with), ``wall_time_s``
the same instant on the wall clock (``time.time``), ``device_time_s`` the source's own time for
the frame when it has one (media time of a video file, the recorded PLUS timestamp of a replayed
sequence).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass
from types import TracebackType

import numpy as np
from numpy.typing import NDArray

from drivers.grabber.errors import (
    GrabberClosedError,
    GrabberError,
    GrabberOperationError,
    GrabberTimeoutError,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class Frame:
    """One grabbed frame. Arrays are read-only.

    image: (H, W) uint8, grey (colour sources are converted, BGR order as OpenCV delivers).
    timestamp_s: acquisition time, host monotonic clock (s). wall_time_s: same instant, wall
    clock (s since the epoch). sequence: 0-based index among the frames this grabber delivered.
    dropped: frames the source produced and the consumer never received, since ``start()``.
    source: the grabber's name (backend and device). T_R_P: probe pose in the robot base frame
    (4x4 float64, mm) at acquisition, when the source knows it. depth_mm: the scanner's depth
    setting, when known. device_time_s: the source's own time stamp of the frame (s), if any.
    """

    image: NDArray[np.uint8]
    timestamp_s: float
    wall_time_s: float
    sequence: int
    dropped: int
    source: str
    T_R_P: NDArray[np.float64] | None = None
    depth_mm: float | None = None
    device_time_s: float | None = None


@dataclass(frozen=True)
class RawFrame:
    """What a backend's ``_grab_internal`` returns; the base turns it into a :class:`Frame`.

    counter: the backend's frame counter (0 at ``start()``, +1 per frame the source produced);
    image: uint8 (H, W), (H, W, 1), (H, W, 3) BGR or (H, W, 4) BGRA.
    """

    image: NDArray[np.uint8]
    counter: int
    timestamp_s: float
    wall_time_s: float
    T_R_P: NDArray[np.float64] | None = None
    depth_mm: float | None = None
    device_time_s: float | None = None


@dataclass(frozen=True)
class GrabberStats:
    """Counts since ``start()``: frames delivered, frames dropped, successful reconnects."""

    frames: int = 0
    dropped: int = 0
    reconnects: int = 0


def now_s() -> tuple[float, float]:
    """(monotonic, wall) time of the same instant, in seconds."""
    return time.monotonic(), time.time()


def wall_for(monotonic_s: float) -> float:
    """Wall-clock time of a past or future instant given on the monotonic clock."""
    mono, wall = now_s()
    return wall - (mono - monotonic_s)


def to_gray(image: NDArray[np.generic], source: str) -> NDArray[np.uint8]:
    """(H, W) uint8 from an (H, W), (H, W, 1), (H, W, 3) BGR or (H, W, 4) BGRA uint8 image."""
    a = np.asarray(image)
    if a.dtype != np.uint8:
        raise GrabberOperationError(f"{source}: frame has dtype {a.dtype}, expected uint8")
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    if a.ndim == 2:
        if a.shape[0] == 0 or a.shape[1] == 0:
            raise GrabberOperationError(f"{source}: empty frame of shape {a.shape}")
        return np.ascontiguousarray(a)
    if a.ndim == 3 and a.shape[2] in (3, 4):
        import cv2  # only colour sources need it

        code = cv2.COLOR_BGR2GRAY if a.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        return np.asarray(cv2.cvtColor(np.ascontiguousarray(a), code), dtype=np.uint8)
    raise GrabberOperationError(
        f"{source}: frame has shape {a.shape}, expected (H, W), (H, W, 1), (H, W, 3) or (H, W, 4)")


def check_pose(T: object, source: str) -> NDArray[np.float64]:
    """A finite 4x4 homogeneous float64 matrix (read-only copy), or a clear error."""
    a = np.array(T, dtype=np.float64)
    if a.shape != (4, 4):
        raise GrabberOperationError(f"{source}: T_R_P has shape {a.shape}, expected (4, 4)")
    if not np.all(np.isfinite(a)):
        raise GrabberOperationError(f"{source}: T_R_P has non-finite entries: {a.tolist()}")
    if not np.array_equal(a[3], [0.0, 0.0, 0.0, 1.0]):
        raise GrabberOperationError(f"{source}: T_R_P bottom row is {a[3].tolist()}, "
                                    "expected [0, 0, 0, 1]")
    a.flags.writeable = False
    return a


class FrameGrabber(ABC):
    """Abstract frame grabber. Subclasses implement ``_start_internal``, ``_grab_internal`` and
    ``_close_internal``; everything else is common.

    Backends wait with ``self._wait(seconds)`` (returns True when the grabber is closing) so
    ``close()`` from another thread unblocks them, and report a successful reconnect with
    ``self._count_reconnect()``.
    """

    def __init__(self, source: str) -> None:
        self._source = source
        self._lock = threading.Lock()
        self._closing = threading.Event()
        self._started = False
        self._closed = False
        self._frames = 0
        self._dropped = 0
        self._reconnects = 0
        self._next_counter = 0

    # -- public API ---------------------------------------------------------------------------

    @property
    def source(self) -> str:
        """The grabber's name: backend and device (``opencv:/dev/video0``, ``sim``, ...)."""
        return self._source

    @property
    def started(self) -> bool:
        return self._started and not self._closed

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def stats(self) -> GrabberStats:
        with self._lock:
            return GrabberStats(self._frames, self._dropped, self._reconnects)

    def start(self) -> None:
        """Open the device and start acquiring. Idempotent; a closed grabber cannot restart."""
        with self._lock:
            if self._closed:
                raise GrabberClosedError(f"{self._source}: grabber is closed")
            if self._started:
                return
            self._started = True
        try:
            self._start_internal()
        except BaseException:
            self.close()
            raise

    def grab(self, timeout_s: float = 1.0) -> Frame:
        """The next frame, waiting at most ``timeout_s`` seconds.

        Raises GrabberTimeoutError when no frame came in time, GrabberClosedError when the
        grabber is (or gets) closed, GrabberEndOfStream at the end of a file or sequence,
        GrabberInitError when a lost device could not be reopened.
        """
        if not (isinstance(timeout_s, int | float) and math.isfinite(timeout_s)
                and timeout_s >= 0):
            raise ValueError(f"timeout_s must be a finite number >= 0, got {timeout_s!r}")
        self._check_open()
        deadline = time.monotonic() + float(timeout_s)
        raw = self._grab_internal(deadline)
        if raw is None:
            self._check_open()
            raise GrabberTimeoutError(f"{self._source}: no frame within {timeout_s:g} s")
        return self._deliver(raw)

    def close(self) -> None:
        """Stop acquiring and release the device. Safe to call twice and from any thread."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            started = self._started
        self._closing.set()
        if started:
            try:
                self._close_internal()
            except Exception:
                log.exception("%s: error while closing", self._source)

    def __enter__(self) -> FrameGrabber:
        self.start()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self._closed else ("started" if self._started else "new")
        return f"<{type(self).__name__} {self._source} {state}>"

    # -- for backends -------------------------------------------------------------------------

    @abstractmethod
    def _start_internal(self) -> None:
        """Open the device; raise GrabberInitError naming it on failure."""

    @abstractmethod
    def _grab_internal(self, deadline: float) -> RawFrame | None:
        """The next raw frame, or None if ``deadline`` (monotonic s) passed or closing."""

    @abstractmethod
    def _close_internal(self) -> None:
        """Release the device and join any thread. Called once, after ``start()``."""

    def _wait(self, seconds: float) -> bool:
        """Sleep up to ``seconds``; True (at once) when the grabber is closing."""
        return self._closing.wait(max(0.0, seconds))

    @property
    def _is_closing(self) -> bool:
        return self._closing.is_set()

    def _count_reconnect(self) -> None:
        with self._lock:
            self._reconnects += 1

    # -- internals ----------------------------------------------------------------------------

    def _check_open(self) -> None:
        if self._closed:
            raise GrabberClosedError(f"{self._source}: grabber is closed")
        if not self._started:
            raise GrabberError(f"{self._source}: grabber not started (call start() or use with)")

    def _deliver(self, raw: RawFrame) -> Frame:
        image = to_gray(raw.image, self._source)
        image.flags.writeable = False
        pose = None if raw.T_R_P is None else check_pose(raw.T_R_P, self._source)
        depth = None if raw.depth_mm is None else float(raw.depth_mm)
        if depth is not None and not (math.isfinite(depth) and depth > 0):
            raise GrabberOperationError(f"{self._source}: depth_mm must be > 0, got {depth!r}")
        with self._lock:
            if raw.counter < self._next_counter:
                raise GrabberOperationError(
                    f"{self._source}: frame counter went back from {self._next_counter - 1} "
                    f"to {raw.counter} (backend bug)")
            self._dropped += raw.counter - self._next_counter
            self._next_counter = raw.counter + 1
            seq = self._frames
            self._frames += 1
            dropped = self._dropped
        return Frame(image=image, timestamp_s=float(raw.timestamp_s),
                     wall_time_s=float(raw.wall_time_s), sequence=seq, dropped=dropped,
                     source=self._source, T_R_P=pose, depth_mm=depth,
                     device_time_s=None if raw.device_time_s is None
                     else float(raw.device_time_s))
