"""One exception root for the drivers, with init / operation / timeout subclasses
(the shape of python-can's ``can/exceptions.py``)."""

from __future__ import annotations


class DriverError(Exception):
    """Root of every driver error. ``node_id`` and ``code`` name the device and its error code."""

    def __init__(self, message: str, node_id: int | None = None, code: int | None = None) -> None:
        super().__init__(message)
        self.node_id = node_id
        self.code = code


class DriverInitError(DriverError):
    """The device could not be opened or configured (bus, SDO configuration, PDO mapping)."""


class DriverOperationError(DriverError):
    """A request the device refused or did not confirm (state transition, mode change)."""


class DriverTimeoutError(DriverOperationError):
    """The device did not answer or confirm within the deadline."""


class LimitMismatchError(DriverOperationError):
    """A drive-side limit or fault reaction differs from the configured one (safety 3)."""
