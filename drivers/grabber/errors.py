"""Frame-grabber errors, under the drivers' exception root (``drivers.errors``)."""

from __future__ import annotations

from drivers.errors import (
    DriverError,
    DriverInitError,
    DriverOperationError,
    DriverTimeoutError,
)


class GrabberError(DriverError):
    """Root of every frame-grabber error; the message names the device."""


class GrabberInitError(GrabberError, DriverInitError):
    """The device could not be opened (or reopened after it disappeared), or a bad backend."""


class GrabberOperationError(GrabberError, DriverOperationError):
    """A frame the grabber could not use (wrong dtype or shape, bad pose, render failure)."""


class GrabberTimeoutError(GrabberError, DriverTimeoutError):
    """No frame arrived within the timeout."""


class GrabberClosedError(GrabberError):
    """The grabber is closed (or was closed while a ``grab`` waited)."""


class GrabberEndOfStream(GrabberError):  # noqa: N818 - a condition, not a failure
    """A video file or recorded sequence has no more frames (and does not loop)."""
