"""Error codes of the wire contract and the exceptions that carry them.

Every reply is either the result model or an :class:`ErrorReply` sent with ``reply_err``. The
client turns an error reply back into the exception class registered for its code, so a caller
can ``except OutOfLimitsError`` and still read ``err.code``, ``err.details``.
"""

from __future__ import annotations

from enum import StrEnum
from typing import Any, ClassVar


class ErrorCode(StrEnum):
    """The protocol's error codes (DESIGN.md, wire contract)."""

    INVALID_ARGUMENT = "invalid_argument"
    OUT_OF_LIMITS = "out_of_limits"
    WRONG_STATE = "wrong_state"
    INTERLOCK = "interlock"
    FAULT = "fault"
    BUSY = "busy"
    NOT_FOUND = "not_found"
    TIMEOUT = "timeout"
    INTERNAL = "internal"
    NOT_PERMITTED = "not_permitted"
    NOT_RUNNING = "not_running"


class TrusbotError(Exception):
    """Root of every error that crosses the wire; carries the protocol's code."""

    code: ClassVar[ErrorCode] = ErrorCode.INTERNAL

    def __init__(self, message: str, details: dict[str, Any] | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.details: dict[str, Any] = dict(details or {})

    def __str__(self) -> str:
        return f"{self.code.value}: {self.message}"


class InvalidArgumentError(TrusbotError):
    code = ErrorCode.INVALID_ARGUMENT


class OutOfLimitsError(TrusbotError):
    code = ErrorCode.OUT_OF_LIMITS


class WrongStateError(TrusbotError):
    code = ErrorCode.WRONG_STATE


class InterlockError(TrusbotError):
    code = ErrorCode.INTERLOCK


class FaultError(TrusbotError):
    code = ErrorCode.FAULT


class BusyError(TrusbotError):
    code = ErrorCode.BUSY


class NotFoundError(TrusbotError):
    code = ErrorCode.NOT_FOUND


class ServiceTimeoutError(TrusbotError):
    """A deadline passed on the service side (named with a trailing _ to keep the builtin)."""

    code = ErrorCode.TIMEOUT


class InternalError(TrusbotError):
    code = ErrorCode.INTERNAL


class NotPermittedError(TrusbotError):
    code = ErrorCode.NOT_PERMITTED


class NotRunningError(TrusbotError):
    """No reply at all: the service is not running, or the ACL silently denied the query."""

    code = ErrorCode.NOT_RUNNING


_BY_CODE: dict[ErrorCode, type[TrusbotError]] = {
    cls.code: cls
    for cls in (
        InvalidArgumentError,
        OutOfLimitsError,
        WrongStateError,
        InterlockError,
        FaultError,
        BusyError,
        NotFoundError,
        ServiceTimeoutError,
        InternalError,
        NotPermittedError,
        NotRunningError,
    )
}


def error_for(code: ErrorCode, message: str, details: dict[str, Any] | None = None) -> TrusbotError:
    """Build the exception registered for ``code``."""
    return _BY_CODE[code](message, details)
