"""Transport-agnostic access to a drive's CANopen object dictionary (index, subindex → value).

The CiA 402 logic needs only "read object" and "write object" with a deadline; whether they
travel as CANopen SDOs or EPOS4 serial ReadObject/WriteObject frames is the backend's business.
Shape of python-can's ``BusABC``: the public methods validate, serialise callers and encode
values, then call the protected ``_read_internal`` / ``_write_internal`` each backend overrides;
``close()`` is safe twice; instances are context managers.

Values on the wire are little-endian, 1, 2 or 4 bytes; a read returns the unsigned value unless
``signed=True`` (INTEGER8/16/32 objects such as 0x6064 position actual value).
"""

from __future__ import annotations

import abc
import threading
from types import TracebackType
from typing import Final, Self

from drivers.serial.errors import SerialOperationError

#: Object sizes (bytes) an expedited read/write can carry.
SIZES: Final = (1, 2, 4)


def check_address(index: int, subindex: int) -> None:
    """Raise ValueError unless ``index`` is 0..0xFFFF and ``subindex`` 0..0xFF."""
    if not isinstance(index, int) or not 0 <= index <= 0xFFFF:
        raise ValueError(f"object index {index!r} is not in 0x0000..0xFFFF")
    if not isinstance(subindex, int) or not 0 <= subindex <= 0xFF:
        raise ValueError(f"subindex {subindex!r} is not in 0..255")


def encode_value(value: int, size: int) -> bytes:
    """``value`` as ``size`` little-endian bytes; negative values as two's complement.

    Accepts -2**(8·size-1) .. 2**(8·size)-1 (so both INTEGERn and UNSIGNEDn fit); raises
    ValueError otherwise.
    """
    if size not in SIZES:
        raise ValueError(f"object size {size!r} bytes is not one of {SIZES}")
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"object value {value!r} is not an int")
    bits = 8 * size
    if not -(1 << (bits - 1)) <= value < (1 << bits):
        raise ValueError(f"value {value} does not fit in {size} bytes")
    return (value & ((1 << bits) - 1)).to_bytes(size, "little")


def decode_value(raw: bytes, size: int, signed: bool) -> int:
    """The first ``size`` bytes of ``raw`` as a little-endian integer."""
    if size not in SIZES:
        raise ValueError(f"object size {size!r} bytes is not one of {SIZES}")
    if len(raw) < size:
        raise ValueError(f"{len(raw)} bytes cannot hold a {size}-byte value")
    return int.from_bytes(raw[:size], "little", signed=signed)


class ObjectAccess(abc.ABC):
    """Read and write one drive's objects. Thread-safe: one request at a time (a half-duplex
    link such as EPOS4 serial cannot overlap requests; the guide says "do not send any data
    before the receive frame or a timeout is present").

    :param node_id: the drive's node id (1..127).
    :param timeout_s: default deadline of one attempt (request sent → response decoded).
    :param retries: default number of further attempts after a timeout or a corrupted frame.
    """

    def __init__(self, node_id: int, *, timeout_s: float, retries: int) -> None:
        if not isinstance(node_id, int) or not 1 <= node_id <= 127:
            raise ValueError(f"node id {node_id!r} is not in 1..127")
        if not timeout_s > 0:
            raise ValueError(f"timeout {timeout_s!r} s must be > 0")
        if not isinstance(retries, int) or retries < 0:
            raise ValueError(f"retries {retries!r} must be an int >= 0")
        self.node_id = node_id
        self.timeout_s = float(timeout_s)
        self.retries = retries
        self._lock = threading.RLock()
        self._closed = False

    # ------------------------------------------------------------------ public API

    def read_object(
        self,
        index: int,
        subindex: int = 0,
        *,
        size: int = 4,
        signed: bool = False,
        timeout_s: float | None = None,
        retries: int | None = None,
    ) -> int:
        """Read an object of ``size`` bytes (1, 2, 4) and return it as an int.

        Raises :class:`SerialAbortError` with the drive's abort code if refused,
        :class:`SerialTimeoutError` if no valid response came within ``timeout_s`` on each of
        the ``1 + retries`` attempts, ValueError for arguments out of range.
        """
        check_address(index, subindex)
        if size not in SIZES:
            raise ValueError(f"object size {size!r} bytes is not one of {SIZES}")
        t, r = self._deadline(timeout_s, retries)
        with self._lock:
            self._check_open()
            raw = self._read_internal(index, subindex, t, r)
        return decode_value(raw, size, signed)

    def write_object(
        self,
        index: int,
        subindex: int,
        value: int,
        size: int,
        *,
        timeout_s: float | None = None,
        retries: int | None = None,
    ) -> None:
        """Write ``value`` as a ``size``-byte object; returns once the drive confirmed it.

        A retried write may reach the drive twice (its first confirmation lost): writing the
        same value again is harmless for level-type objects (controlword, targets, limits);
        pass ``retries=0`` for an object whose write is an event.
        """
        check_address(index, subindex)
        data = encode_value(value, size)
        t, r = self._deadline(timeout_s, retries)
        with self._lock:
            self._check_open()
            self._write_internal(index, subindex, data, t, r)

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Release the transport; waits for a request in progress; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        with self._lock:
            self._close_internal()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # ------------------------------------------------------------------ backend hooks

    @abc.abstractmethod
    def _read_internal(self, index: int, subindex: int, timeout_s: float, retries: int) -> bytes:
        """Return the object's raw bytes (at least 4, little-endian, zero-padded)."""

    @abc.abstractmethod
    def _write_internal(
        self, index: int, subindex: int, data: bytes, timeout_s: float, retries: int
    ) -> None:
        """Write ``data`` (1, 2 or 4 bytes, little-endian); return when confirmed."""

    @abc.abstractmethod
    def _close_internal(self) -> None:
        """Release the transport (called once, under the request lock)."""

    # ------------------------------------------------------------------ helpers

    def _deadline(self, timeout_s: float | None, retries: int | None) -> tuple[float, int]:
        t = self.timeout_s if timeout_s is None else float(timeout_s)
        r = self.retries if retries is None else retries
        if not t > 0:
            raise ValueError(f"timeout {timeout_s!r} s must be > 0")
        if not isinstance(r, int) or r < 0:
            raise ValueError(f"retries {retries!r} must be an int >= 0")
        return t, r

    def _check_open(self) -> None:
        if self._closed:
            raise SerialOperationError(
                f"{type(self).__name__} of node {self.node_id} is closed", self.node_id
            )
