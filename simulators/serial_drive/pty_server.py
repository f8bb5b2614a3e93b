"""A simulated EPOS4 on a pseudo-terminal: the driver opens :attr:`port_path` as its port.

One thread (``serial-drive-sim-<node>``) owns the pty master: it waits for bytes with
``select`` at most ``tick_s``, advances the :class:`SerialDriveModel` by the monotonic clock,
decodes requests with the same codec as the driver and answers each ReadObject (0x60) and
WriteObject (0x68) as EPOS4 does (EPOS4 Communication Guide 2.1): OpCode 0x00, error code,
data. A request whose CRC fails is answered with error 0x05040004 (guide 2.2.2: "as a
reaction to a bad OpCode or CRC value, the slave sends a frame containing the corresponding
error code"), an unknown OpCode with 0x05040001, a node id other than the drive's with
0x05040000 (a gateway with nobody behind that id).

Fault injection (seeded): drop or corrupt the next N responses, or each with a probability;
delay responses. ``line_rate_baud`` makes each answer arrive no earlier than the request and
the response would take on a real RS232 line (10 bits per byte); a pty has no baud rate.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import random
import select
import threading
import time
import tty
from pathlib import Path
from types import TracebackType
from typing import Self

from drivers.serial.codec import (
    OP_READ_OBJECT,
    OP_RESPONSE,
    OP_WRITE_OBJECT,
    Frame,
    FrameDecoder,
    encode_frame,
)
from drivers.serial.errors import (
    ABORT_COMMAND_UNKNOWN,
    ABORT_CRC,
    ABORT_SDO_TIMEOUT,
    ABORT_SERVICE_PARAMETER,
)
from simulators.cia402.statemachine import State402
from simulators.serial_drive.model import (
    EDS_PATH,
    FAULT_INTERNAL,
    ModelAbort,
    SerialDriveModel,
    SerialDriveTruth,
)


class SerialSimError(Exception):
    """Misuse of the simulator (used after close, bad fault-injection arguments)."""


@dataclasses.dataclass
class SimLinkStats:
    """What the simulator saw and did on the wire (cumulative)."""

    requests: int = 0  # well-formed request frames
    responses: int = 0  # response frames written
    dropped: int = 0  # responses withheld by fault injection
    corrupted: int = 0  # responses sent with a corrupted CRC
    crc_errors: int = 0  # requests rejected for their CRC (answered 0x05040004)
    other_rejects: int = 0  # stuffing / truncated / too long requests (not answered)


class SerialDriveSimulator:
    """A simulated EPOS4 behind a pty; starts its thread at construction.

    :param node_id: the drive's node id.
    :param seed: seeds the model's encoder noise and the random fault injection.
    :param tick_s: longest interval between two model steps.
    :param line_rate_baud: emulate the wire time of request + response at this baud rate.
    """

    def __init__(
        self,
        node_id: int = 1,
        *,
        seed: int = 0,
        eds: Path | str = EDS_PATH,
        encoder_noise_counts: float = 0.0,
        position_counts: float = 0.0,
        tick_s: float = 0.002,
        line_rate_baud: int | None = None,
    ) -> None:
        if not tick_s > 0:
            raise SerialSimError(f"tick {tick_s!r} s must be > 0")
        if line_rate_baud is not None and line_rate_baud <= 0:
            raise SerialSimError(f"baud rate {line_rate_baud!r} must be > 0")
        self.node_id = node_id
        self.tick_s = float(tick_s)
        self.line_rate_baud = line_rate_baud
        self.stats = SimLinkStats()
        self._lock = threading.Lock()
        self._model = SerialDriveModel(
            node_id,
            eds=eds,
            seed=seed,
            encoder_noise_counts=encoder_noise_counts,
            position_counts=position_counts,
            now_s=time.monotonic(),
        )
        self._rng = random.Random(seed + 0x5EED)
        self._decoder = FrameDecoder()
        self._drop_next = 0
        self._corrupt_next = 0
        self._drop_p = 0.0
        self._corrupt_p = 0.0
        self._delay_s = 0.0
        self._closed = False
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # 8-bit clean: no echo, no CR/LF mapping, no signals
        self.port_path = os.ttyname(self._slave)
        self._stop = threading.Event()
        self._thread = threading.Thread(
            target=self._run, name=f"serial-drive-sim-{node_id}", daemon=True
        )
        self._thread.start()

    # ------------------------------------------------------------------ lifecycle

    def close(self) -> None:
        """Stop the thread and close the pty; safe twice."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._thread.join(timeout=5.0)
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self._closed

    # ------------------------------------------------------------------ fault injection

    def drop_responses(self, count: int = 1) -> None:
        """Withhold the next ``count`` responses (0 cancels)."""
        self._check_count(count)
        with self._lock:
            self._drop_next = count

    def corrupt_responses(self, count: int = 1) -> None:
        """Send the next ``count`` responses with one CRC byte flipped (0 cancels)."""
        self._check_count(count)
        with self._lock:
            self._corrupt_next = count

    def set_fault_rates(self, *, drop: float = 0.0, corrupt: float = 0.0) -> None:
        """Drop / corrupt each response with these probabilities (seeded)."""
        for p in (drop, corrupt):
            if not 0.0 <= p <= 1.0:
                raise SerialSimError(f"probability {p!r} is not in [0, 1]")
        with self._lock:
            self._drop_p, self._corrupt_p = drop, corrupt

    def set_response_delay(self, delay_s: float) -> None:
        """Answer every request ``delay_s`` late (command processing time)."""
        if not delay_s >= 0:
            raise SerialSimError(f"delay {delay_s!r} s must be >= 0")
        with self._lock:
            self._delay_s = float(delay_s)

    def inject_fault(self, code: int = FAULT_INTERNAL) -> None:
        with self._lock:
            self._model.inject_fault(code)

    def clear_fault_cause(self) -> None:
        with self._lock:
            self._model.clear_fault_cause()

    def stall(self, stalled: bool = True) -> None:
        """Block (or free) the motor (the following error builds)."""
        with self._lock:
            self._model.stall(stalled)

    # ------------------------------------------------------------------ ground truth

    def truth(self) -> SerialDriveTruth:
        with self._lock:
            return self._model.truth()

    def value(self, index: int, subindex: int = 0) -> int | str:
        with self._lock:
            return self._model.value(index, subindex)

    @property
    def state(self) -> State402:
        return self.truth().state

    # ------------------------------------------------------------------ the thread

    @staticmethod
    def _check_count(count: int) -> None:
        if not isinstance(count, int) or count < 0:
            raise SerialSimError(f"count {count!r} must be an int >= 0")

    def _run(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self._master], [], [], self.tick_s)
            with self._lock:
                self._model.tick(time.monotonic())
            if not ready:
                continue
            try:
                chunk = os.read(self._master, 4096)
            except OSError:
                if self._stop.is_set():
                    return
                time.sleep(self.tick_s)  # EIO while no slave side is open
                continue
            self._handle(chunk)

    def _handle(self, chunk: bytes) -> None:
        stats = self._decoder.stats
        crc_before, rejected_before = stats.crc_errors, stats.rejected
        frames = self._decoder.feed(chunk)
        new_crc = stats.crc_errors - crc_before
        self.stats.crc_errors += new_crc
        self.stats.other_rejects += stats.rejected - rejected_before - new_crc
        for _ in range(new_crc):
            self._send(encode_frame(OP_RESPONSE, ABORT_CRC.to_bytes(4, "little")), len(chunk))
        for frame in frames:
            self.stats.requests += 1
            self._send(self._answer(frame), len(chunk))

    def _answer(self, frame: Frame) -> bytes:
        def reply(code: int, data: bytes = b"") -> bytes:
            return encode_frame(OP_RESPONSE, code.to_bytes(4, "little") + data)

        if frame.opcode == OP_READ_OBJECT:
            if frame.len_words != 2:
                return reply(ABORT_SERVICE_PARAMETER, bytes(4))
            node, index, sub = (
                frame.data[0],
                int.from_bytes(frame.data[1:3], "little"),
                frame.data[3],
            )
            if node != self.node_id:
                return reply(ABORT_SDO_TIMEOUT, bytes(4))
            try:
                with self._lock:
                    return reply(0, self._model.read(index, sub))
            except ModelAbort as abort:
                return reply(abort.code, bytes(4))
        if frame.opcode == OP_WRITE_OBJECT:
            if frame.len_words != 4:
                return reply(ABORT_SERVICE_PARAMETER)
            node, index, sub = (
                frame.data[0],
                int.from_bytes(frame.data[1:3], "little"),
                frame.data[3],
            )
            if node != self.node_id:
                return reply(ABORT_SDO_TIMEOUT)
            try:
                with self._lock:
                    self._model.write(index, sub, frame.data[4:8])
            except ModelAbort as abort:
                return reply(abort.code)
            return reply(0)
        return reply(ABORT_COMMAND_UNKNOWN)

    def _send(self, response: bytes, request_wire_bytes: int) -> None:
        with self._lock:
            drop = self._drop_next > 0 or self._rng.random() < self._drop_p
            if self._drop_next > 0:
                self._drop_next -= 1
            corrupt = not drop and (self._corrupt_next > 0 or self._rng.random() < self._corrupt_p)
            if corrupt and self._corrupt_next > 0:
                self._corrupt_next -= 1
            delay = self._delay_s
        if drop:
            self.stats.dropped += 1
            return
        if corrupt:
            self.stats.corrupted += 1
            response = _corrupt_crc(response)
        if self.line_rate_baud is not None:
            delay += (request_wire_bytes + len(response)) * 10.0 / self.line_rate_baud
        if delay > 0:
            self._stop.wait(delay)
        try:
            os.write(self._master, response)
        except OSError:
            return
        self.stats.responses += 1


def _address(frame: Frame) -> tuple[int, int, int]:
    """Node id, index, subindex of a ReadObject / WriteObject request."""
    return frame.data[0], int.from_bytes(frame.data[1:3], "little"), frame.data[3]


def _corrupt_crc(frame: bytes) -> bytes:
    """Flip one bit of the CRC's high byte (the last wire byte), keeping the stuffing valid."""
    out = bytearray(frame)
    last = out[-1]
    flipped = last ^ 0x01
    if last == 0x90:  # stuffed pair "90 90": replace both, 0x91 needs no stuffing
        out[-2:] = bytes((0x91,))
    elif flipped == 0x90:
        out[-1:] = bytes((0x90, 0x90))
    else:
        out[-1] = flipped
    return bytes(out)
