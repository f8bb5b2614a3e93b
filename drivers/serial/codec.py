"""Frame codec of the maxon EPOS4 USB/RS232 protocol ("EPOS4 Communication Guide", ch. 2.2).

Pure: bytes in, frames and rejections out; no I/O, no threads, no clocks.

Wire format of one frame::

    DLE STX | OpCode Len | Data[0] … Data[Len-1] | CRC
    0x90 0x02  u8    u8     Len words (2·Len bytes)  u16

* ``Len`` is the number of 16-bit data words, 0…143 (guide 2.2.2). Words, the CRC and every
  multi-byte field are little-endian (low byte first, guide 2.2.5).
* Byte stuffing (guide 2.2.4): every 0x90 from OpCode to the CRC's last byte is sent twice;
  the starting DLE STX is not stuffed, STX is never doubled. Inside a frame an unstuffed
  DLE STX therefore always means "a new frame starts here".
* CRC (guide 2.2.3, ``CalcFieldCRC``): CRC-CCITT, generator x¹⁶+x¹²+x⁵+1 (0x1021), register
  initialised to 0, computed over the word array ``[OpCode | Len<<8, Data words…, 0x0000]``
  with each word fed most significant bit first (the trailing zero word is the "CRC value of
  0" the guide asks for). That equals CRC-16/XMODEM over the bytes
  ``Len, OpCode, d1, d0, d3, d2, …`` (each little-endian word byte-swapped), which is what
  :func:`crc16` computes with a table. Checked against the guide's worked example (2.2.9):
  ReadObject 0x30B0:00 of node 1 is sent ``90 02 60 02 01 B0 30 00 2E 62`` (CRC 0x622E).

Decoder state machine (on the stuffed stream): HUNT for DLE STX → HEADER (OpCode, Len) →
BODY (2·Len data bytes + 2 CRC bytes). A DLE inside a frame must be followed by DLE (a
literal 0x90) or STX (the current frame is truncated, a new one begins); anything else is a
stuffing error and the decoder hunts again. Rejections are recorded, never raised.
"""

from __future__ import annotations

import collections
import dataclasses
import enum
from collections.abc import Iterable, Sequence
from typing import Final

from drivers.serial.errors import (
    CrcError,
    FrameCodecError,
    FrameTooLongError,
    StuffingError,
    TruncatedFrameError,
)

DLE: Final = 0x90
STX: Final = 0x02
#: Largest ``Len`` (data words) the guide allows (2.2.2, "[0…143]").
MAX_LEN_WORDS: Final = 143

OP_RESPONSE: Final = 0x00
OP_READ_OBJECT: Final = 0x60
OP_WRITE_OBJECT: Final = 0x68

_POLY: Final = 0x1021


def _make_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ _POLY) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


_TABLE: Final = _make_table()


def calc_field_crc(words: Sequence[int]) -> int:
    """The guide's ``CalcFieldCRC`` verbatim in logic: bitwise over 16-bit words, MSB first.

    ``words`` must already end with the zero CRC word. Slow; kept as the reference that
    :func:`crc16` is tested against.
    """
    crc = 0
    for word in words:
        if not 0 <= word <= 0xFFFF:
            raise FrameCodecError(f"CRC word {word!r} is not a 16-bit value")
        shifter = 0x8000
        for _ in range(16):
            carry = crc & 0x8000
            crc = (crc << 1) & 0xFFFF
            if word & shifter:
                crc |= 1
            if carry:
                crc ^= _POLY
            shifter >>= 1
    return crc


def crc16(opcode: int, data: bytes) -> int:
    """CRC of a frame's OpCode, Len and Data (table-driven, equal to :func:`calc_field_crc`)."""
    crc = 0
    for byte in _swapped(opcode, data):
        crc = ((crc << 8) & 0xFFFF) ^ _TABLE[((crc >> 8) ^ byte) & 0xFF]
    return crc


def _swapped(opcode: int, data: bytes) -> Iterable[int]:
    yield len(data) // 2
    yield opcode
    for i in range(0, len(data), 2):
        yield data[i + 1]
        yield data[i]


def frame_words(opcode: int, data: bytes) -> list[int]:
    """The guide's DataArray for the CRC: header word, data words, zero CRC word."""
    words = [opcode | (len(data) // 2) << 8]
    words += [data[i] | data[i + 1] << 8 for i in range(0, len(data), 2)]
    words.append(0)
    return words


@dataclasses.dataclass(frozen=True)
class Frame:
    """One decoded frame: ``data`` is the unstuffed data field (2·Len bytes, no CRC)."""

    opcode: int
    data: bytes

    @property
    def len_words(self) -> int:
        return len(self.data) // 2


def _check(opcode: int, data: bytes, max_len_words: int) -> None:
    if not 0 <= opcode <= 0xFF:
        raise FrameCodecError(f"opcode {opcode!r} is not a byte")
    if len(data) % 2:
        raise FrameCodecError(f"data of {len(data)} bytes is not a whole number of words")
    if len(data) // 2 > max_len_words:
        raise FrameTooLongError(
            f"data of {len(data) // 2} words exceeds the limit of {max_len_words} words"
        )


def stuff(raw: bytes) -> bytes:
    """Double every DLE (guide 2.2.4)."""
    return raw.replace(b"\x90", b"\x90\x90")


def encode_frame(opcode: int, data: bytes, *, max_len_words: int = MAX_LEN_WORDS) -> bytes:
    """The stuffed wire bytes of one frame, starting with DLE STX.

    ``data`` must be an even number of bytes (pad with zero bytes as the guide's command
    tables do) and at most ``max_len_words`` words. Raises :class:`FrameCodecError`.
    """
    data = bytes(data)
    _check(opcode, data, max_len_words)
    crc = crc16(opcode, data)
    body = bytes((opcode, len(data) // 2)) + data + crc.to_bytes(2, "little")
    return bytes((DLE, STX)) + stuff(body)


class _State(enum.Enum):
    HUNT = "hunt"  # looking for DLE
    HUNT_DLE = "hunt, DLE seen"  # looking for STX
    FRAME = "in frame"
    FRAME_DLE = "in frame, DLE seen"  # next byte must be DLE or STX


@dataclasses.dataclass
class DecoderStats:
    """Counts of everything the decoder saw (cumulative since construction)."""

    frames: int = 0
    crc_errors: int = 0
    stuffing_errors: int = 0
    truncated: int = 0
    too_long: int = 0
    garbage_bytes: int = 0  # bytes outside any frame (hunting)

    @property
    def rejected(self) -> int:
        return self.crc_errors + self.stuffing_errors + self.truncated + self.too_long


class FrameDecoder:
    """Incremental decoder: :meth:`feed` any chunks of the byte stream, get whole frames.

    Never raises on wire data. Each rejection increments :attr:`stats` and is appended to
    :attr:`errors` (the last ``keep_errors``, oldest dropped). A frame is reported when its
    last CRC byte arrives; a partial frame is held until more bytes come, a new DLE STX cuts
    it (truncated), or :meth:`flush` is called (the transport's inter-frame timeout).

    Inherent limit of DLE stuffing: garbage ending in an odd run of 0x90 while a (false) frame
    is open makes the next real DLE STX look like a stuffed 0x90 and a data byte, so that one
    frame can be lost; the decoder is back in step by the next frame start.
    """

    def __init__(self, *, max_len_words: int = MAX_LEN_WORDS, keep_errors: int = 64) -> None:
        if not 0 <= max_len_words <= 255:
            raise FrameCodecError(f"max_len_words {max_len_words!r} is not in 0..255")
        self.max_len_words = max_len_words
        self.stats = DecoderStats()
        self.errors: collections.deque[FrameCodecError] = collections.deque(maxlen=keep_errors)
        self._state = _State.HUNT
        self._buf = bytearray()  # unstuffed OpCode, Len, Data, CRC of the open frame
        self._need = 0  # total unstuffed bytes of the open frame once Len is known, else 0
        self._offset = 0  # bytes fed so far

    @property
    def in_frame(self) -> bool:
        """True while a frame is open (its start seen, its end not yet)."""
        return self._state in (_State.FRAME, _State.FRAME_DLE)

    def reset(self) -> None:
        """Forget any open frame without counting it (the caller discarded the stream)."""
        self._state = _State.HUNT
        self._buf.clear()
        self._need = 0

    def flush(self) -> None:
        """End of stream / inter-frame timeout: an open frame is counted as truncated."""
        if self.in_frame:
            self._reject(
                TruncatedFrameError(
                    f"frame truncated after {len(self._buf)} bytes (stream flushed)", self._offset
                )
            )
        self.reset()

    def feed(self, chunk: bytes | bytearray | memoryview) -> list[Frame]:
        """Decode the next bytes of the stream; returns the frames completed by them."""
        if not isinstance(chunk, (bytes, bytearray, memoryview)):
            raise FrameCodecError(f"feed() takes bytes, got {type(chunk).__name__}")
        out: list[Frame] = []
        for byte in bytes(chunk):
            self._offset += 1
            frame = self._byte(byte)
            if frame is not None:
                out.append(frame)
        return out

    # ------------------------------------------------------------------ internals

    def _reject(self, err: FrameCodecError) -> None:
        if isinstance(err, CrcError):
            self.stats.crc_errors += 1
        elif isinstance(err, StuffingError):
            self.stats.stuffing_errors += 1
        elif isinstance(err, TruncatedFrameError):
            self.stats.truncated += 1
        elif isinstance(err, FrameTooLongError):
            self.stats.too_long += 1
        self.errors.append(err)

    def _start(self) -> None:
        self._state = _State.FRAME
        self._buf.clear()
        self._need = 0

    def _byte(self, byte: int) -> Frame | None:
        state = self._state
        if state is _State.HUNT:
            if byte == DLE:
                self._state = _State.HUNT_DLE
            else:
                self.stats.garbage_bytes += 1
            return None
        if state is _State.HUNT_DLE:
            if byte == STX:
                self._start()
            elif byte == DLE:
                # A run of DLEs outside a frame: the last one may start a frame.
                self.stats.garbage_bytes += 1
            else:
                self.stats.garbage_bytes += 2
                self._state = _State.HUNT
            return None
        if state is _State.FRAME_DLE:
            if byte == DLE:
                self._state = _State.FRAME
                return self._data(DLE)
            if byte == STX:
                self._reject(
                    TruncatedFrameError(
                        f"frame truncated after {len(self._buf)} bytes by a new DLE STX",
                        self._offset,
                    )
                )
                self._start()
                return None
            self._reject(
                StuffingError(
                    f"lone DLE followed by 0x{byte:02X} after {len(self._buf)} frame bytes",
                    self._offset,
                )
            )
            self.reset()
            self.stats.garbage_bytes += 1
            return None
        # _State.FRAME
        if byte == DLE:
            self._state = _State.FRAME_DLE
            return None
        return self._data(byte)

    def _data(self, byte: int) -> Frame | None:
        buf = self._buf
        buf.append(byte)
        if len(buf) == 2:
            len_words = buf[1]
            if len_words > self.max_len_words:
                self._reject(
                    FrameTooLongError(
                        f"header announces {len_words} words, limit {self.max_len_words}",
                        self._offset,
                    )
                )
                self.reset()
                return None
            self._need = 2 + 2 * len_words + 2
            return None
        if self._need and len(buf) == self._need:
            opcode = buf[0]
            data = bytes(buf[2:-2])
            got = buf[-2] | buf[-1] << 8
            want = crc16(opcode, data)
            self.reset()
            if got != want:
                self._reject(
                    CrcError(
                        f"CRC 0x{got:04X} of opcode 0x{opcode:02X} frame, expected 0x{want:04X}",
                        self._offset,
                    )
                )
                return None
            self.stats.frames += 1
            return Frame(opcode, data)
        return None
