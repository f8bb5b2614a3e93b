"""The EPOS4 USB/RS232 frame codec: byte-exact against the guide's worked example, then
hypothesis properties (round trip, corruption rejected, resynchronisation, byte soup)."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.serial.codec import (
    DLE,
    MAX_LEN_WORDS,
    STX,
    Frame,
    FrameDecoder,
    calc_field_crc,
    crc16,
    encode_frame,
    frame_words,
)
from drivers.serial.errors import (
    CrcError,
    FrameCodecError,
    FrameTooLongError,
    StuffingError,
    TruncatedFrameError,
)

# EPOS4 Communication Guide 2.2.9: ReadObject "Home Position" 0x30B0:00 of node 1.
GUIDE_REQUEST = bytes.fromhex("90 02 60 02 01 B0 30 00 2E 62")
GUIDE_RESPONSE = bytes.fromhex("90 02 00 04 00 00 00 00 01 90 90 00 00 9A 5C")

SETTINGS = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])

opcodes = st.integers(0, 255)
# Payloads of whole words, biased towards 0x90 and 0x02.
special_bytes = st.sampled_from([0x90, 0x02, 0x00, 0xFF])
payload_bytes = st.lists(st.one_of(special_bytes, st.integers(0, 255)), max_size=2 * 40)
payloads = payload_bytes.map(lambda b: bytes(b[: len(b) // 2 * 2]))
frames = st.builds(Frame, opcodes, payloads)


def decode_all(stream: bytes, chunk: int | None = None) -> tuple[list[Frame], FrameDecoder]:
    dec = FrameDecoder()
    out: list[Frame] = []
    if chunk is None:
        out += dec.feed(stream)
    else:
        for i in range(0, len(stream), chunk):
            out += dec.feed(stream[i : i + chunk])
    return out, dec


def test_guide_example_byte_exact() -> None:
    assert encode_frame(0x60, bytes.fromhex("01 B0 30 00")) == GUIDE_REQUEST
    assert frame_words(0x60, bytes.fromhex("01 B0 30 00")) == [0x0260, 0xB001, 0x0030, 0x0000]
    assert calc_field_crc([0x0260, 0xB001, 0x0030, 0x0000]) == 0x622E
    # A receiver recomputing over the words including the received CRC gets 0 (guide step 12).
    assert calc_field_crc([0x0400, 0x0000, 0x0000, 0x9001, 0x0000, 0x5C9A]) == 0
    out, _ = decode_all(GUIDE_RESPONSE)
    assert out == [Frame(0x00, bytes.fromhex("00 00 00 00 01 90 00 00"))]
    assert int.from_bytes(out[0].data[4:], "little") == 36865  # guide: "36'865 inc"
    assert encode_frame(0x00, out[0].data) == GUIDE_RESPONSE


@SETTINGS
@given(opcodes, payloads)
def test_table_crc_equals_guide_algorithm(opcode: int, data: bytes) -> None:
    assert crc16(opcode, data) == calc_field_crc(frame_words(opcode, data))


@SETTINGS
@given(frames, st.integers(1, 7))
def test_round_trip(frame: Frame, chunk: int) -> None:
    wire = encode_frame(frame.opcode, frame.data)
    # Only the start is an unstuffed DLE STX; every other DLE is doubled.
    assert wire[:2] == bytes((DLE, STX))
    assert wire[2:].replace(b"\x90\x90", b"").count(b"\x90") == 0
    out, dec = decode_all(wire, chunk)
    assert out == [frame]
    assert dec.stats.rejected == 0 and not dec.in_frame


@SETTINGS
@given(st.integers(0, MAX_LEN_WORDS))
def test_round_trip_all_dle(words: int) -> None:
    data = b"\x90" * (2 * words)
    out, _ = decode_all(encode_frame(0x90, data))
    assert out == [Frame(0x90, data)]


@SETTINGS
@given(frames, st.data())
def test_corrupted_crc_rejected(frame: Frame, data: st.DataObject) -> None:
    raw = bytes((frame.opcode, frame.len_words)) + frame.data
    crc = crc16(frame.opcode, frame.data).to_bytes(2, "little")
    which = data.draw(st.integers(0, 1))
    flip = data.draw(st.integers(1, 255))
    bad = bytearray(crc)
    bad[which] ^= flip
    wire = bytes((DLE, STX)) + (raw + bytes(bad)).replace(b"\x90", b"\x90\x90")
    good = encode_frame(0x00, b"\x01\x02")
    out, dec = decode_all(wire + good)
    assert out == [Frame(0x00, b"\x01\x02")]
    assert dec.stats.crc_errors == 1
    assert isinstance(dec.errors[0], CrcError)


@SETTINGS
@given(frames, st.data())
def test_bad_stuffing_rejected_then_resync(frame: Frame, data: st.DataObject) -> None:
    wire = encode_frame(frame.opcode, frame.data)
    cut = data.draw(st.integers(2, len(wire) - 1))
    bad = data.draw(st.integers(0, 255).filter(lambda b: b not in (DLE, STX)))
    # Insert a lone DLE followed by a byte that is neither DLE nor STX, not inside a pair.
    if wire[:cut].count(b"\x90") % 2 == 0:  # start DLE + whole pairs is odd
        cut -= 1  # do not split a stuffed pair
    broken = wire[:cut] + bytes((DLE, bad)) + wire[cut:]
    good = encode_frame(0x00, b"\xaa\x90")
    out, dec = decode_all(broken + good)
    assert out[-1] == Frame(0x00, b"\xaa\x90")
    assert dec.stats.stuffing_errors >= 1
    assert any(isinstance(e, StuffingError) for e in dec.errors)


@SETTINGS
@given(frames, st.data())
def test_truncated_rejected_then_resync(frame: Frame, data: st.DataObject) -> None:
    wire = encode_frame(frame.opcode, frame.data)
    cut = data.draw(st.integers(3, len(wire) - 1))
    if wire[:cut].count(b"\x90") % 2 == 0:
        cut -= 1  # do not split a stuffed pair (that would be a stuffing error, tested above)
    good = encode_frame(0x00, b"\x90\x02")
    out, dec = decode_all(wire[:cut] + good)
    assert out == [Frame(0x00, b"\x90\x02")]
    assert dec.stats.truncated == 1
    assert isinstance(dec.errors[0], TruncatedFrameError)
    # A truncated frame at the end of the stream is reported by flush().
    dec2 = FrameDecoder()
    assert dec2.feed(wire[:cut]) == []
    assert dec2.in_frame
    dec2.flush()
    assert dec2.stats.truncated == 1 and not dec2.in_frame


@SETTINGS
@given(st.lists(st.tuples(st.binary(max_size=20), frames), min_size=1, max_size=6))
def test_garbage_between_frames(parts: list[tuple[bytes, Frame]]) -> None:
    """Garbage without DLE between frames never costs a frame."""
    stream = b""
    for garbage, frame in parts:
        stream += garbage.replace(b"\x90", b"") + encode_frame(frame.opcode, frame.data)
    out, dec = decode_all(stream, chunk=5)
    assert out == [f for _, f in parts]
    assert dec.stats.rejected == 0


@SETTINGS
@given(st.binary(max_size=60), frames)
def test_arbitrary_garbage_then_resync(garbage: bytes, frame: Frame) -> None:
    """After any garbage, of two copies of a frame at least the second is decoded."""
    wire = encode_frame(frame.opcode, frame.data)
    out, _ = decode_all(garbage + wire + wire)
    assert out[-1] == frame
    assert out.count(frame) >= 1


@SETTINGS
@given(st.lists(st.binary(max_size=64), max_size=8))
def test_byte_soup_never_raises(chunks: list[bytes]) -> None:
    dec = FrameDecoder()
    for c in chunks:
        for f in dec.feed(c):
            assert isinstance(f, Frame) and f.len_words <= MAX_LEN_WORDS
    dec.flush()
    assert all(isinstance(e, FrameCodecError) for e in dec.errors)


def test_length_guard() -> None:
    dec = FrameDecoder(max_len_words=4)
    big = encode_frame(0x00, bytes(10))  # 5 words
    good = encode_frame(0x00, bytes(8))
    assert dec.feed(big + good) == [Frame(0x00, bytes(8))]
    assert dec.stats.too_long == 1 and isinstance(dec.errors[0], FrameTooLongError)
    with pytest.raises(FrameTooLongError):
        encode_frame(0x00, bytes(2 * (MAX_LEN_WORDS + 1)))
    # Len 0xFF in a header is refused at once, not after waiting for 514 bytes.
    dec = FrameDecoder()
    assert dec.feed(bytes((DLE, STX, 0x00, 0xFF))) == []
    assert dec.stats.too_long == 1 and not dec.in_frame


def test_encode_rejects_bad_arguments() -> None:
    with pytest.raises(FrameCodecError):
        encode_frame(0x60, b"\x01")  # not whole words
    with pytest.raises(FrameCodecError):
        encode_frame(256, b"")
    with pytest.raises(FrameCodecError):
        FrameDecoder().feed("text")  # type: ignore[arg-type]
