"""Motor drives over a serial link: the EPOS4 USB/RS232 frame codec, a transport-agnostic
object-access interface and its EPOS4 backend.

Backends are chosen by name (:func:`open_object_access`) and imported only when chosen.

NB: this package is ``drivers.serial``; pyserial is the top-level ``serial`` (absolute imports
keep them apart).
"""

from __future__ import annotations

import importlib
from typing import Any, Final

from drivers.serial.codec import Frame, FrameDecoder, encode_frame
from drivers.serial.errors import (
    CrcError,
    FrameCodecError,
    FrameTooLongError,
    SerialAbortError,
    SerialDriveError,
    SerialInitError,
    SerialOperationError,
    SerialTimeoutError,
    StuffingError,
    TruncatedFrameError,
)
from drivers.serial.object_access import ObjectAccess

#: protocol name → (module, class) of an :class:`ObjectAccess` backend over a serial port.
BACKENDS: Final[dict[str, tuple[str, str]]] = {
    "epos4": ("drivers.serial.epos4", "Epos4Serial"),
}


def open_object_access(protocol: str, url: str, **kwargs: Any) -> ObjectAccess:
    """Open the backend registered as ``protocol`` on ``url`` (kwargs go to its constructor)."""
    try:
        module_name, class_name = BACKENDS[protocol]
    except KeyError:
        raise SerialInitError(
            f"unknown serial drive protocol {protocol!r}; known: {sorted(BACKENDS)}"
        ) from None
    cls = getattr(importlib.import_module(module_name), class_name)
    access = cls(url, **kwargs)
    if not isinstance(access, ObjectAccess):
        raise SerialInitError(f"backend {module_name}.{class_name} is not an ObjectAccess")
    return access


__all__ = [
    "BACKENDS",
    "CrcError",
    "Frame",
    "FrameCodecError",
    "FrameDecoder",
    "FrameTooLongError",
    "ObjectAccess",
    "SerialAbortError",
    "SerialDriveError",
    "SerialInitError",
    "SerialOperationError",
    "SerialTimeoutError",
    "StuffingError",
    "TruncatedFrameError",
    "encode_frame",
    "open_object_access",
]
