"""maxon EPOS4 over USB/RS232: ReadObject / WriteObject on a pyserial port.

Commands (EPOS4 Communication Guide 2.1, all fields little-endian):

=============  ======  ===  ==============================================  ===================
command        OpCode  Len  request data                                    response (OpCode 0)
=============  ======  ===  ==============================================  ===================
ReadObject     0x60    2    node id u8, index u16, subindex u8              Len 4: error u32,
                                                                            4 data bytes
WriteObject    0x68    4    node id u8, index u16, subindex u8, 4 data      Len 2: error u32
=============  ======  ===  ==============================================  ===================

The port is opened with ``serial.serial_for_url`` so a device path, a pty slave path and
pyserial URLs (``loop://``, ``socket://``, ``rfc2217://``) all work.

One request is outstanding at a time (the guide: "do not send any data before the receive
frame or a timeout is present"). Responses carry no request identity, so after any attempt
that went wrong (timeout, corrupted frame, CRC error reported by the drive) the driver waits
until the line has been quiet for ``quiet_s`` and discards what came, before sending again,
so that a late answer to an earlier request is never taken for the answer to a later one.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from typing import Any, Final

import serial

from drivers.serial.codec import (
    OP_READ_OBJECT,
    OP_RESPONSE,
    OP_WRITE_OBJECT,
    Frame,
    FrameDecoder,
    encode_frame,
)
from drivers.serial.errors import (
    ABORT_CRC,
    SerialAbortError,
    SerialInitError,
    SerialOperationError,
    SerialTimeoutError,
    abort_name,
)
from drivers.serial.object_access import ObjectAccess

log = logging.getLogger(__name__)

#: Default baud rate of EPOS4 RS232 (the USB port ignores it).
DEFAULT_BAUD: Final = 115200
_READ_POLL_S: Final = 0.01  # pyserial read timeout: upper bound of one wait for bytes


@dataclasses.dataclass
class LinkStats:
    """Counters of one :class:`Epos4Serial` (cumulative)."""

    requests: int = 0  # read_object / write_object calls that reached the wire
    attempts: int = 0  # frames sent (requests + retries)
    timeouts: int = 0  # attempts that got no valid response in time
    corrupted: int = 0  # attempts whose response frame was rejected by the decoder
    drive_crc_errors: int = 0  # attempts the drive answered with "CRC error" (0x05040004)
    aborts: int = 0  # requests the drive refused with another error code
    foreign_frames: int = 0  # well-formed frames that were not the expected response
    discarded_bytes: int = 0  # bytes thrown away while waiting for a quiet line


class _RetryableError(Exception):
    """Internal: this attempt failed in a way worth another attempt."""

    def __init__(self, reason: str, timeout: bool) -> None:
        super().__init__(reason)
        self.timeout = timeout


def read_object_request(node_id: int, index: int, subindex: int) -> bytes:
    """Data field of a ReadObject request."""
    return bytes((node_id,)) + index.to_bytes(2, "little") + bytes((subindex,))


def write_object_request(node_id: int, index: int, subindex: int, data: bytes) -> bytes:
    """Data field of a WriteObject request (``data`` zero-padded to 4 bytes)."""
    if len(data) > 4:
        raise ValueError(f"WriteObject carries at most 4 data bytes, got {len(data)}")
    return read_object_request(node_id, index, subindex) + bytes(data).ljust(4, b"\x00")


class Epos4Serial(ObjectAccess):
    """One EPOS4 reached over a serial port.

    :param url: device path (``/dev/ttyACM0``, a pty slave) or pyserial URL (``loop://``).
    :param node_id: node id put in every request (the drive itself, or a CAN node behind it
        when the EPOS4 acts as a USB/RS232-to-CAN gateway, guide ch. 5).
    :param baudrate: RS232 baud rate (115200 is the EPOS4 default).
    :param timeout_s: deadline of one attempt, request written → response decoded.
    :param retries: further attempts after a timeout or a corrupted frame.
    :param quiet_s: silence that ends the discard phase before a retry.
    :param serial_kwargs: further ``serial_for_url`` arguments.
    """

    def __init__(
        self,
        url: str,
        *,
        node_id: int = 1,
        baudrate: int = DEFAULT_BAUD,
        timeout_s: float = 0.5,
        retries: int = 2,
        quiet_s: float = 0.02,
        serial_kwargs: dict[str, Any] | None = None,
    ) -> None:
        super().__init__(node_id, timeout_s=timeout_s, retries=retries)
        if not quiet_s >= 0:
            raise ValueError(f"quiet time {quiet_s!r} s must be >= 0")
        self.url = url
        self.quiet_s = float(quiet_s)
        self.stats = LinkStats()
        self.decoder = FrameDecoder()
        try:
            self._port = serial.serial_for_url(
                url,
                baudrate=baudrate,
                bytesize=serial.EIGHTBITS,
                parity=serial.PARITY_NONE,
                stopbits=serial.STOPBITS_ONE,
                timeout=min(_READ_POLL_S, self.timeout_s),
                write_timeout=self.timeout_s,
                **dict(serial_kwargs or {}),
            )
        except (serial.SerialException, OSError, ValueError) as exc:
            raise SerialInitError(f"cannot open EPOS4 port {url!r}: {exc}", node_id) from exc

    def __repr__(self) -> str:
        return f"Epos4Serial({self.url!r}, node_id={self.node_id})"

    # ------------------------------------------------------------------ ObjectAccess hooks

    def _read_internal(self, index: int, subindex: int, timeout_s: float, retries: int) -> bytes:
        payload = read_object_request(self.node_id, index, subindex)
        what = f"ReadObject 0x{index:04X}:{subindex:02X}"
        return self._transact(OP_READ_OBJECT, payload, 4, what, timeout_s, retries)

    def _write_internal(
        self, index: int, subindex: int, data: bytes, timeout_s: float, retries: int
    ) -> None:
        payload = write_object_request(self.node_id, index, subindex, data)
        what = f"WriteObject 0x{index:04X}:{subindex:02X} = {data.hex()}"
        self._transact(OP_WRITE_OBJECT, payload, 2, what, timeout_s, retries)

    def _close_internal(self) -> None:
        try:
            self._port.close()
        except (serial.SerialException, OSError) as exc:
            log.warning("%r: error closing the port: %s", self, exc)

    # ------------------------------------------------------------------ the exchange

    def _transact(
        self,
        opcode: int,
        payload: bytes,
        response_words: int,
        what: str,
        timeout_s: float,
        retries: int,
    ) -> bytes:
        """Send a request and return the response data after the error code."""
        request = encode_frame(opcode, payload)
        self.stats.requests += 1
        reasons: list[str] = []
        timed_out = True
        for attempt in range(retries + 1):
            if attempt:
                self._discard_until_quiet(timeout_s)
            try:
                data = self._attempt(request, response_words, what, timeout_s)
            except _RetryableError as retry:
                reasons.append(str(retry))
                timed_out = retry.timeout
                log.info("%r: %s attempt %d failed: %s", self, what, attempt + 1, retry)
                continue
            if attempt:
                # The answer to an earlier attempt may still be on its way.
                self._discard_until_quiet(timeout_s)
            return data
        message = f"node {self.node_id}: {what} failed {retries + 1} times: {'; '.join(reasons)}"
        if timed_out:
            raise SerialTimeoutError(message, self.node_id)
        raise SerialOperationError(message, self.node_id)

    def _attempt(self, request: bytes, response_words: int, what: str, timeout_s: float) -> bytes:
        port = self._port
        try:
            port.reset_input_buffer()
            self.decoder.reset()
            self.stats.attempts += 1
            port.write(request)
            port.flush()
        except serial.SerialTimeoutException as exc:
            raise _RetryableError(f"write timed out ({exc})", timeout=True) from exc
        except (serial.SerialException, OSError) as exc:
            raise SerialOperationError(f"{self!r}: write failed: {exc}", self.node_id) from exc
        deadline = time.monotonic() + timeout_s
        rejected = self.decoder.stats.rejected
        while True:
            try:
                chunk = port.read(max(1, port.in_waiting))
            except (serial.SerialException, OSError) as exc:
                raise SerialOperationError(f"{self!r}: read failed: {exc}", self.node_id) from exc
            for frame in self.decoder.feed(chunk):
                data = self._response(frame, response_words, what)
                if data is not None:
                    return data
            if self.decoder.stats.rejected != rejected:
                self.stats.corrupted += 1
                err = self.decoder.errors[-1] if self.decoder.errors else None
                raise _RetryableError(f"corrupted response ({err})", timeout=False)
            if time.monotonic() >= deadline:
                self.decoder.flush()
                self.stats.timeouts += 1
                raise _RetryableError(f"no response within {timeout_s:.3f} s", timeout=True)

    def _response(self, frame: Frame, response_words: int, what: str) -> bytes | None:
        """The data after the error code if ``frame`` answers the request; None to ignore it."""
        if frame.opcode != OP_RESPONSE or frame.len_words < 2:
            self._foreign(frame, what)  # e.g. our own request echoed by loop://
            return None
        code = int.from_bytes(frame.data[:4], "little")
        if code == 0 and frame.len_words != response_words:
            self._foreign(frame, what)  # a success of the wrong shape: not ours
            return None
        if code == ABORT_CRC:
            self.stats.drive_crc_errors += 1
            raise _RetryableError("the drive reported a CRC error in the request", timeout=False)
        if code:
            self.stats.aborts += 1
            raise SerialAbortError(
                f"node {self.node_id}: {what} refused: 0x{code:08X} {abort_name(code)}",
                self.node_id,
                code,
            )
        return frame.data[4:]

    def _foreign(self, frame: Frame, what: str) -> None:
        self.stats.foreign_frames += 1
        log.debug("%r: ignoring frame %r while waiting for %s", self, frame, what)

    def _discard_until_quiet(self, limit_s: float) -> None:
        """Read and drop bytes until none came for ``quiet_s`` (at most ``limit_s``)."""
        port = self._port
        end = time.monotonic() + limit_s
        last = time.monotonic()
        try:
            while True:
                now = time.monotonic()
                if now - last >= self.quiet_s or now >= end:
                    break
                chunk = port.read(max(1, port.in_waiting))
                if chunk:
                    self.stats.discarded_bytes += len(chunk)
                    last = time.monotonic()
        except (serial.SerialException, OSError) as exc:
            raise SerialOperationError(f"{self!r}: read failed: {exc}", self.node_id) from exc
        self.decoder.reset()
