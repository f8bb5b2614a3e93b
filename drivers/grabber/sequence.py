"""Replay of a recorded PLUS sequence (``.igs.mha``/``.mhd``) as a frame grabber.

``realtime=True``: frame j is due at ``t0 + (ts_j - ts_0) / speed`` (``t0`` = ``start()``,
``ts`` the recorded timestamps); ``grab`` waits for the next due frame, and a slow consumer gets
the latest due one with the skipped frames counted as dropped, as from a live scanner.
``realtime=False``: every frame in order as fast as the consumer takes them, none dropped.
``loop=True`` starts over after the last frame (one lap lasts the recording's span plus its
median frame interval); otherwise ``grab`` raises GrabberEndOfStream after the last frame.

Frames whose ``ImageStatus`` is not OK, or that have no timestamp, are left out. ``T_R_P``
comes from the transform field ``pose_transform`` (default ``ProbeToReferenceTransform`` when
the file has it) for frames where its status is OK; ``depth_mm`` from the custom frame field
``DepthMm`` when present; ``device_time_s`` is the recorded timestamp.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np
from numpy.typing import NDArray

from drivers.grabber.base import FrameGrabber, RawFrame, wall_for
from drivers.grabber.errors import GrabberEndOfStream, GrabberInitError
from drivers.sequence_io import (
    DEFAULT_TRANSFORM,
    STATUS_OK,
    Sequence,
    SequenceFormatError,
    read_sequence,
)

_AUTO = "auto"


class SequenceGrabber(FrameGrabber):
    """Frames of a PLUS sequence file (or an in-memory :class:`Sequence`); see the module doc."""

    def __init__(self, path: str | os.PathLike[str] | Sequence, *, realtime: bool = True,
                 speed: float = 1.0, loop: bool = False, pose_transform: str | None = _AUTO,
                 name: str | None = None) -> None:
        if not (isinstance(speed, int | float) and math.isfinite(speed) and speed > 0):
            raise ValueError(f"speed must be a finite number > 0, got {speed!r}")
        label = path.path if isinstance(path, Sequence) else os.fspath(path)
        super().__init__(name or f"sequence:{label}")
        self._path = path
        self.realtime = bool(realtime)
        self.speed = float(speed)
        self.loop = bool(loop)
        self._pose_transform = pose_transform
        self._seq: Sequence | None = None
        self._valid: NDArray[np.intp] = np.zeros(0, dtype=np.intp)
        self._rel_s: NDArray[np.float64] = np.zeros(0)
        self._lap_s = 0.0
        self._poses: NDArray[np.float64] | None = None
        self._pose_ok: NDArray[np.bool_] | None = None
        self._depths: list[float | None] = []
        self._t0 = 0.0
        self._next = 0  # counter of the next frame (lap * n_valid + position)

    @property
    def sequence(self) -> Sequence | None:
        """The loaded sequence (after ``start()``)."""
        return self._seq

    def _start_internal(self) -> None:
        if isinstance(self._path, Sequence):
            seq = self._path
        else:
            try:
                seq = read_sequence(self._path)
            except FileNotFoundError:
                raise GrabberInitError(f"{self.source}: no such file "
                                       f"{os.fspath(self._path)!r}") from None
            except (SequenceFormatError, OSError) as exc:
                raise GrabberInitError(f"{self.source}: cannot read sequence: {exc}") from exc
        valid = np.array([i for i, s in enumerate(seq.image_statuses)
                          if s == STATUS_OK and np.isfinite(seq.timestamps_s[i])], dtype=np.intp)
        if valid.size == 0:
            raise GrabberInitError(f"{self.source}: no frame with ImageStatus OK and a "
                                   "timestamp")
        ts = seq.timestamps_s[valid]
        back = np.flatnonzero(np.diff(ts) < 0)
        if self.realtime and back.size:
            j = int(valid[back[0] + 1])
            raise GrabberInitError(f"{self.source}: Seq_Frame{j:04d}_Timestamp = "
                                   f"{float(ts[back[0] + 1])!r} goes back in time; real-time "
                                   "replay needs ordered timestamps (use realtime=False)")
        name = self._pose_transform
        if name == _AUTO:
            name = DEFAULT_TRANSFORM if DEFAULT_TRANSFORM in seq.transforms else None
        if name is not None:
            if name not in seq.transforms:
                raise GrabberInitError(f"{self.source}: no transform {name!r} in the file; it "
                                       f"has {sorted(seq.transforms) or 'none'}")
            self._poses = seq.transforms[name]
            self._pose_ok = seq.transform_ok(name)
        self._depths = []
        for fields in seq.frame_fields:
            try:
                self._depths.append(float(fields["DepthMm"]) if "DepthMm" in fields else None)
            except ValueError:
                raise GrabberInitError(f"{self.source}: DepthMm {fields['DepthMm']!r} is not a "
                                       f"number") from None
        self._seq = seq
        self._valid = valid
        self._rel_s = (ts - ts[0]) / self.speed
        period = float(np.median(np.diff(self._rel_s))) if valid.size > 1 else 0.0
        self._lap_s = float(self._rel_s[-1]) + max(period, 0.0)
        if self.realtime and self.loop and self._lap_s <= 0:
            raise GrabberInitError(f"{self.source}: all timestamps are equal; cannot loop in "
                                   "real time")
        self._t0 = time.monotonic()
        self._next = 0

    def _due(self, counter: int) -> float:
        n = self._valid.size
        lap, pos = divmod(counter, n)
        return self._t0 + lap * self._lap_s + float(self._rel_s[pos])

    def _latest_due(self, now: float) -> int:
        """The largest counter whose due time is <= now (may be < self._next)."""
        n = self._valid.size
        elapsed = now - self._t0
        lap = int(elapsed // self._lap_s) if self.loop and self._lap_s > 0 else 0
        pos = int(np.searchsorted(self._rel_s, elapsed - lap * self._lap_s, side="right")) - 1
        return lap * n + pos

    def _grab_internal(self, deadline: float) -> RawFrame | None:
        if self._seq is None:
            return None
        n = self._valid.size
        if not self.loop and self._next >= n:
            raise GrabberEndOfStream(f"{self.source}: end of sequence after {n} frames")
        if self.realtime:
            while True:
                now = time.monotonic()
                latest = self._latest_due(now)
                if not self.loop:
                    latest = min(latest, n - 1)
                if latest >= self._next:
                    counter = latest
                    break
                due = self._due(self._next)
                if due > deadline:
                    self._wait(deadline - now)
                    return None
                if self._wait(due - now):
                    return None
            t = self._due(counter)
        else:
            if self._is_closing:
                return None
            counter = self._next
            t = time.monotonic()
        self._next = counter + 1
        i = int(self._valid[counter % n])
        pose = None
        if self._poses is not None and self._pose_ok is not None and self._pose_ok[i]:
            pose = self._poses[i]
        return RawFrame(image=self._seq.images[i], counter=counter, timestamp_s=t,
                        wall_time_s=wall_for(t), T_R_P=pose, depth_mm=self._depths[i],
                        device_time_s=float(self._seq.timestamps_s[i]))

    def _close_internal(self) -> None:
        self._seq = None
