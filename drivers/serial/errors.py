"""Exceptions of the serial drive drivers, rooted in :class:`drivers.errors.DriverError`.

One root for the package (:class:`SerialDriveError`), with init / operation / timeout
subclasses that are also the matching generic driver errors, so CiA 402 logic written against
``DriverOperationError`` / ``DriverTimeoutError`` catches serial failures unchanged. ``code`` is
the EPOS4 communication error code (= CiA 301 SDO abort code, EPOS4 Communication Guide ch. 6)
when the drive sent one, else None.
"""

from __future__ import annotations

from typing import Final

from drivers.errors import DriverError, DriverInitError, DriverOperationError, DriverTimeoutError

# EPOS4 communication error codes (EPOS4 Communication Guide table 6-20; CiA 301 abort codes).
NO_ABORT: Final = 0x00000000
ABORT_TOGGLE: Final = 0x05030000
ABORT_SDO_TIMEOUT: Final = 0x05040000
ABORT_COMMAND_UNKNOWN: Final = 0x05040001
ABORT_CRC: Final = 0x05040004
ABORT_ACCESS: Final = 0x06010000
ABORT_WRITE_ONLY: Final = 0x06010001
ABORT_READ_ONLY: Final = 0x06010002
ABORT_OBJECT_MISSING: Final = 0x06020000
ABORT_SERVICE_PARAMETER: Final = 0x06070010
ABORT_SUBINDEX_MISSING: Final = 0x06090011
ABORT_VALUE_RANGE: Final = 0x06090030
ABORT_VALUE_HIGH: Final = 0x06090031
ABORT_VALUE_LOW: Final = 0x06090032
ABORT_GENERAL: Final = 0x08000000
ABORT_DEVICE_STATE: Final = 0x08000022

ABORT_NAMES: Final[dict[int, str]] = {
    NO_ABORT: "no abort",
    ABORT_TOGGLE: "toggle bit not alternated",
    ABORT_SDO_TIMEOUT: "SDO protocol timed out",
    ABORT_COMMAND_UNKNOWN: "command specifier unknown",
    ABORT_CRC: "CRC check failed",
    ABORT_ACCESS: "unsupported access to an object",
    ABORT_WRITE_ONLY: "read command to a write only object",
    ABORT_READ_ONLY: "write command to a read only object",
    ABORT_OBJECT_MISSING: "object does not exist",
    ABORT_SERVICE_PARAMETER: "data type or length does not match",
    ABORT_SUBINDEX_MISSING: "subindex does not exist",
    ABORT_VALUE_RANGE: "value range of parameter exceeded",
    ABORT_VALUE_HIGH: "value of parameter written too high",
    ABORT_VALUE_LOW: "value of parameter written too low",
    ABORT_GENERAL: "general error",
    ABORT_DEVICE_STATE: "wrong device state",
}


def abort_name(code: int) -> str:
    """Human name of an EPOS4 communication error code (``0x........`` if unknown)."""
    return ABORT_NAMES.get(code, f"error 0x{code:08X}")


class SerialDriveError(DriverError):
    """Root of every error of ``drivers.serial``."""


class SerialInitError(SerialDriveError, DriverInitError):
    """The port could not be opened or configured."""


class SerialOperationError(SerialDriveError, DriverOperationError):
    """A request failed: the drive refused it (``code`` = its error code) or the link broke."""


class SerialAbortError(SerialOperationError):
    """The drive answered with a non-zero communication error code (``code``, never None)."""

    def __init__(self, message: str, node_id: int | None, code: int) -> None:
        super().__init__(message, node_id, code)
        self.code: int = code


class SerialTimeoutError(SerialOperationError, DriverTimeoutError):
    """No valid response within the deadline, after every retry."""


class FrameCodecError(SerialDriveError):
    """A frame could not be encoded, or a received one was rejected (see subclasses).

    The decoder never raises these for wire data; it records them (``FrameDecoder.errors``).
    ``offset`` is the position in the decoder's input stream (bytes fed so far) where the
    rejection was decided.
    """

    def __init__(self, message: str, offset: int | None = None) -> None:
        super().__init__(message)
        self.offset = offset


class CrcError(FrameCodecError):
    """A complete frame whose CRC does not check."""


class StuffingError(FrameCodecError):
    """A lone DLE (0x90) inside a frame followed by a byte other than DLE or STX."""


class TruncatedFrameError(FrameCodecError):
    """A frame cut short: a new DLE STX arrived, or the stream was flushed, before its end."""


class FrameTooLongError(FrameCodecError):
    """A header announcing more data words than the guard allows."""
