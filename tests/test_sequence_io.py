"""PLUS sequence files: bit-exact round trips, a PLUS-written header, malformed files named by
field, atomic no-clobber writes, and recording from a grabber."""

from __future__ import annotations

import os
import tempfile
import zlib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from drivers.grabber import open_grabber
from drivers.sequence_io import (
    SequenceFormatError,
    SequenceWriter,
    format_float,
    read_sequence,
    write_sequence,
)

N, H, W = 5, 24, 32


def random_poses(rng: np.random.Generator, n: int) -> NDArray[np.float64]:
    T = np.zeros((n, 4, 4))
    T[:, :3, :] = rng.normal(scale=50.0, size=(n, 3, 4))
    T[:, 3, 3] = 1.0
    return T


def sample(seed: int = 0) -> tuple[NDArray[np.uint8], NDArray[np.float64],
                                   dict[str, NDArray[np.float64]]]:
    rng = np.random.default_rng(seed)
    images = rng.integers(0, 256, size=(N, H, W), dtype=np.uint8)
    # awkward doubles: long monotonic values, thirds, tiny and huge magnitudes
    ts = np.array([123456.78901234567, 123456.8 + 1 / 3, 1e-300, 2.0**60 + 2.0**8, 0.1])
    poses = random_poses(rng, N)
    poses[0, 0, 3] = -0.0
    poses[1, 1, 3] = 5e-324
    return images, ts, {"ProbeToReferenceTransform": poses,
                        "ImageToProbeTransform": random_poses(rng, N)}


def same_bits(a: NDArray[np.float64], b: NDArray[np.float64]) -> bool:
    return a.shape == b.shape and bool(np.all(a.view(np.uint64) == b.view(np.uint64)))


def no_temp_files(directory: Path) -> bool:
    return not [p for p in directory.iterdir() if p.name.startswith(".")]


@pytest.mark.parametrize("compress", [False, True])
@pytest.mark.parametrize("name", ["rec.igs.mha", "rec.mhd"])
def test_round_trip_is_bit_exact(tmp_path: Path, compress: bool, name: str) -> None:
    images, ts, transforms = sample()
    path = write_sequence(tmp_path / name, images, ts, transforms, compress=compress,
                          spacing=(0.2, 0.185, 1.0), extra_header={"Operator": "trusbot"})
    seq = read_sequence(path)
    assert seq.images.dtype == np.uint8 and seq.images.shape == (N, H, W)
    assert np.array_equal(seq.images, images)
    assert same_bits(seq.timestamps_s, ts)
    assert sorted(seq.transforms) == sorted(transforms)
    for k, v in transforms.items():
        assert same_bits(seq.transforms[k], v), k
        assert seq.transform_statuses[k] == ("OK",) * N
    assert seq.image_statuses == ("OK",) * N
    assert seq.spacing == (0.2, 0.185, 1.0)
    assert seq.image_orientation == "MF" and seq.image_type == "BRIGHTNESS"
    assert seq.header["Operator"] == "trusbot"
    assert seq.header["CompressedData"] == ("True" if compress else "False")
    if name.endswith(".mhd"):
        raw = tmp_path / ("rec.zraw" if compress else "rec.raw")
        assert seq.header["ElementDataFile"] == raw.name and raw.exists()
    assert no_temp_files(tmp_path)


def test_header_is_plus_shaped(tmp_path: Path) -> None:
    images, ts, transforms = sample()
    path = write_sequence(tmp_path / "a.igs.mha", images, ts, transforms, compress=True)
    data = path.read_bytes()
    end = data.index(b"ElementDataFile = LOCAL\n") + len(b"ElementDataFile = LOCAL\n")
    lines = data[:end].decode().splitlines()
    assert lines[0] == "ObjectType = Image" and lines[1] == "NDims = 3"
    assert lines[-1] == "ElementDataFile = LOCAL"
    fields = dict(line.split(" = ", 1) for line in lines)
    assert fields["DimSize"] == f"{W} {H} {N}"
    assert fields["ElementType"] == "MET_UCHAR"
    assert fields["Kinds"] == "domain domain list"
    assert int(fields["CompressedDataSize"]) == len(data) - end
    assert zlib.decompress(data[end:]) == images.tobytes()
    assert fields["Seq_Frame0000_ProbeToReferenceTransformStatus"] == "OK"
    assert fields["Seq_Frame0004_Timestamp"] == "0.1"
    assert fields["Seq_Frame0002_ImageStatus"] == "OK"
    last_row = fields["Seq_Frame0001_ImageToProbeTransform"].split()[-4:]
    assert last_row == ["0", "0", "0", "1"]


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(values=st.lists(st.floats(allow_nan=False, allow_infinity=False, width=64),
                       min_size=13, max_size=13),
       compress=st.booleans())
def test_any_finite_double_survives(values: list[float], compress: bool) -> None:
    T = np.eye(4)
    T[:3, :] = np.array(values[:12]).reshape(3, 4)
    ts = np.array([values[12]])
    img = np.arange(12, dtype=np.uint8).reshape(1, 3, 4)
    with tempfile.TemporaryDirectory() as d:
        seq = read_sequence(write_sequence(Path(d) / "p.mha", img, ts,
                                           {"ProbeToReferenceTransform": T[None]},
                                           compress=compress))
    assert same_bits(seq.timestamps_s, ts)
    assert same_bits(seq.transforms["ProbeToReferenceTransform"][0], T)


def test_format_float() -> None:
    assert format_float(1.0) == "1" and format_float(0.0) == "0"
    assert format_float(-0.0) == "-0.0" and float(format_float(-0.0)) == 0.0
    assert format_float(0.1) == "0.1"
    for x in (1 / 3, 2.0**60, 1e-300, -123456.78901234567):
        assert float(format_float(x)) == x
    with pytest.raises(ValueError, match="non-finite"):
        format_float(float("nan"))


# A header as PLUS writes it (vtkPlusMetaImageSequenceIO: ObjectType and NDims first, the
# custom fields, per-frame fields with ImageStatus last, ElementDataFile = LOCAL last, and
# CompressedDataSize padded with spaces so it can be updated in place), 4x3 pixels, 3 frames.
PLUS_HEADER = """\
ObjectType = Image
NDims = 3
AnatomicalOrientation = RAI
BinaryData = True
BinaryDataByteOrderMSB = False
CenterOfRotation = 0 0 0
CompressedData = {compressed}
{size_line}DimSize = 4 3 3
ElementNumberOfChannels = 1
ElementSpacing = 1 1 1
ElementType = MET_UCHAR
Kinds = domain domain list
Offset = 0 0 0
TransformMatrix = 1 0 0 0 1 0 0 0 1
UltrasoundImageOrientation = MF
UltrasoundImageType = BRIGHTNESS
Seq_Frame0000_FrameNumber = 1
Seq_Frame0000_ProbeToReferenceTransform = -9.273654e-01 -1.198580e-01 -3.544398e-01 \
-3.082373e+02 1.606707e-02 9.336714e-01 -3.577702e-01 -1.905464e+02 -3.738119e-01 \
3.374785e-01 8.639288e-01 9.434536e+02 0 0 0 1
Seq_Frame0000_ProbeToReferenceTransformStatus = OK
Seq_Frame0000_ImageToProbeTransform = 3.467000e-01 1.316000e-01 0 1.091116e+02 \
-2.807000e-01 -6.200000e-02 0 1.549904e+02 1.460000e-01 3.940000e-02 0 5.965800e+00 0 0 0 1
Seq_Frame0000_ImageToProbeTransformStatus = OK
Seq_Frame0000_UnfilteredTimestamp = 0
Seq_Frame0000_Timestamp = 0
Seq_Frame0000_ImageStatus = OK
Seq_Frame0001_FrameNumber = 2
Seq_Frame0001_ProbeToReferenceTransform = 1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1
Seq_Frame0001_ProbeToReferenceTransformStatus = INVALID
Seq_Frame0001_UnfilteredTimestamp = 3.330000e-02
Seq_Frame0001_Timestamp = 3.330000e-02
Seq_Frame0001_ImageStatus = OK
Seq_Frame0002_FrameNumber = 3
Seq_Frame0002_ProbeToReferenceTransform = 1 0 0 10 0 1 0 20 0 0 1 30 0 0 0 1
Seq_Frame0002_ProbeToReferenceTransformStatus = OK
Seq_Frame0002_UnfilteredTimestamp = 1.079967e+01
Seq_Frame0002_Timestamp = 1.079967e+01
Seq_Frame0002_ImageStatus = INVALID
ElementDataFile = LOCAL
"""


@pytest.mark.parametrize("compressed", [False, True])
@pytest.mark.parametrize("newline", ["\n", "\r\n"])
def test_plus_written_file_parses(tmp_path: Path, compressed: bool, newline: str) -> None:
    pixels = bytes(range(36))
    body = zlib.compress(pixels) if compressed else pixels
    size_line = f"CompressedDataSize = {len(body)}{' ' * 14}\n" if compressed else ""
    text = PLUS_HEADER.format(compressed=compressed, size_line=size_line)
    path = tmp_path / "plus.igs.mha"
    path.write_bytes(text.replace("\n", newline).encode() + body)

    seq = read_sequence(path)
    assert len(seq) == 3 and seq.images.shape == (3, 3, 4)
    assert seq.images[1, 0, 0] == 12 and seq.images[0, 2, 3] == 11  # x fastest, then y
    assert seq.timestamps_s.tolist() == [0.0, 0.0333, 10.79967]
    p2r = seq.transforms["ProbeToReferenceTransform"]
    assert p2r[0, 0, 3] == -308.2373 and p2r[2, :3, 3].tolist() == [10.0, 20.0, 30.0]
    assert seq.transform_statuses["ProbeToReferenceTransform"] == ("OK", "INVALID", "OK")
    assert seq.transform_ok("ProbeToReferenceTransform").tolist() == [True, False, True]
    i2p = seq.transforms["ImageToProbeTransform"]
    assert i2p[0, 1, 3] == 154.9904 and np.isnan(i2p[1]).all()  # absent in frames 1, 2
    assert seq.transform_statuses["ImageToProbeTransform"] == ("OK", "INVALID", "INVALID")
    assert seq.image_statuses == ("OK", "OK", "INVALID")
    assert seq.frame_fields[2]["FrameNumber"] == "3"
    assert seq.frame_fields[1]["UnfilteredTimestamp"] == "3.330000e-02"
    assert seq.header["AnatomicalOrientation"] == "RAI"


def test_tracking_only_file_parses(tmp_path: Path) -> None:
    """PLUS's tracker-only recordings: DimSize 0 0 N, no Kinds, no pixel data."""
    path = tmp_path / "tracking.mha"
    path.write_text("ObjectType = Image\nNDims = 3\nDimSize = 0 0 2\nElementType = MET_UCHAR\n"
                    "Seq_Frame0000_StylusToTrackerTransform = 1 0 0 1 0 1 0 2 0 0 1 3 0 0 0 1\n"
                    "Seq_Frame0000_Timestamp = 1.5\n"
                    "Seq_Frame0001_StylusToTrackerTransform = 1 0 0 4 0 1 0 5 0 0 1 6 0 0 0 1\n"
                    "Seq_Frame0001_Timestamp = 1.6\nElementDataFile = LOCAL\n")
    seq = read_sequence(path)
    assert seq.images.shape == (2, 0, 0)
    assert seq.transforms["StylusToTrackerTransform"][1, :3, 3].tolist() == [4.0, 5.0, 6.0]


def _valid_file(tmp_path: Path) -> Path:
    images, ts, transforms = sample()
    return write_sequence(tmp_path / "ok.mha", images, ts,
                          {"ProbeToReferenceTransform": transforms["ProbeToReferenceTransform"]})


def _edit(path: Path, old: bytes, new: bytes) -> Path:
    data = path.read_bytes()
    assert old in data, old
    out = path.with_name("bad.mha")
    out.write_bytes(data.replace(old, new, 1))
    return out


def _line(path: Path, field: str) -> bytes:
    data = path.read_bytes()
    start = data.index(field.encode() + b" = ")
    return data[start:data.index(b"\n", start)]


@pytest.mark.parametrize(("field", "mutate", "message"), [
    ("DimSize", lambda p: _edit(p, _line(p, "DimSize") + b"\n", b""), "missing"),
    ("DimSize", lambda p: _edit(p, _line(p, "DimSize"), b"DimSize = 32 24"), "NDims is 3"),
    ("ObjectType", lambda p: _edit(p, b"ObjectType = Image", b"ObjectType = Mesh!"), "Image"),
    ("ElementType", lambda p: _edit(p, b"MET_UCHAR", b"MET_FLOAT"), "not supported"),
    ("NDims", lambda p: _edit(p, b"NDims = 3", b"NDims = x"), "integers"),
    ("ElementDataFile", lambda p: _trunc(p, 7), "pixel data has"),
    ("ElementDataFile", lambda p: _append(p, b"\0"), "pixel data has"),
    ("ElementDataFile", lambda p: _edit(p, b"ElementDataFile = LOCAL", b"ElementDataFile = x.raw"),
     "cannot open pixel file"),
    ("Seq_Frame0001_ProbeToReferenceTransform",
     lambda p: _drop_last_number(p, "Seq_Frame0001_ProbeToReferenceTransform"),
     "expected 16 numbers, got 15"),
    ("Seq_Frame0002_ProbeToReferenceTransform",
     lambda p: _replace_first_number(p, "Seq_Frame0002_ProbeToReferenceTransform", b"nan"),
     "non-finite"),
    ("Seq_Frame0003_ProbeToReferenceTransform",
     lambda p: _replace_first_number(p, "Seq_Frame0003_ProbeToReferenceTransform", b"abc"),
     "not a list of numbers"),
    ("Seq_Frame0004_Timestamp",
     lambda p: _edit(p, _line(p, "Seq_Frame0004_Timestamp") + b"\n", b""), "missing"),
    ("Seq_Frame0000_Timestamp",
     lambda p: _edit(p, _line(p, "Seq_Frame0000_Timestamp"), b"Seq_Frame0000_Timestamp = inf"),
     "non-finite"),
    ("Seq_Frame0007", lambda p: _edit(p, b"ElementDataFile", b"Seq_Frame0007_Timestamp = 1\n"
                                      b"ElementDataFile"), "beyond DimSize"),
    ("Seq_Frame0001_Timestamp",
     lambda p: _edit(p, b"ElementDataFile", b"Seq_Frame0001_Timestamp = 1\nElementDataFile"),
     "appears twice"),
    ("header line", lambda p: _edit(p, b"Offset = 0 0 0", b"Offset 0 0 0"), "Name = Value"),
])
def test_malformed_files_name_the_field(tmp_path: Path, field: str, mutate: object,
                                        message: str) -> None:
    bad = mutate(_valid_file(tmp_path))  # type: ignore[operator]
    with pytest.raises(SequenceFormatError, match=message) as info:
        read_sequence(bad)
    assert info.value.field.startswith(field), str(info.value)
    assert str(bad) in str(info.value) and field in str(info.value)


def _trunc(p: Path, n: int) -> Path:
    out = p.with_name("bad.mha")
    out.write_bytes(p.read_bytes()[:-n])
    return out


def _append(p: Path, extra: bytes) -> Path:
    out = p.with_name("bad.mha")
    out.write_bytes(p.read_bytes() + extra)
    return out


def _drop_last_number(p: Path, field: str) -> Path:
    line = _line(p, field)
    return _edit(p, line, line.rsplit(b" ", 1)[0])


def _replace_first_number(p: Path, field: str, token: bytes) -> Path:
    line = _line(p, field)
    head, values = line.split(b" = ")
    rest = values.split(b" ", 1)[1]
    return _edit(p, line, head + b" = " + token + b" " + rest)


def test_bad_compressed_data_and_sizes(tmp_path: Path) -> None:
    images, ts, _ = sample()
    path = write_sequence(tmp_path / "c.mha", images, ts, compress=True)
    size = _line(path, "CompressedDataSize")
    with pytest.raises(SequenceFormatError, match="CompressedDataSize"):
        read_sequence(_edit(path, size, b"CompressedDataSize = 999999999"))
    data = path.read_bytes()
    end = data.index(b"LOCAL\n") + 6
    corrupt = tmp_path / "corrupt.mha"
    corrupt.write_bytes(data[:end] + bytes(len(data) - end))
    with pytest.raises(SequenceFormatError, match="CompressedData"):
        read_sequence(corrupt)


def test_not_homogeneous_transform_is_rejected(tmp_path: Path) -> None:
    path = _valid_file(tmp_path)
    line = _line(path, "Seq_Frame0000_ProbeToReferenceTransform")
    bad = _edit(path, line, line[:-1] + b"2")
    with pytest.raises(SequenceFormatError, match="bottom row") as info:
        read_sequence(bad)
    assert info.value.field == "Seq_Frame0000_ProbeToReferenceTransform"


def test_writes_are_atomic_and_never_clobber(tmp_path: Path) -> None:
    images, ts, _ = sample()
    path = write_sequence(tmp_path / "x.mha", images, ts)
    before = path.read_bytes()
    with pytest.raises(FileExistsError):
        write_sequence(path, images[::-1], ts)
    assert path.read_bytes() == before
    write_sequence(path, images[::-1], ts, overwrite=True)
    assert np.array_equal(read_sequence(path).images, images[::-1])
    # a failure half-way leaves neither a file nor a temporary behind
    bad_poses = np.zeros((N, 4, 4))
    bad_poses[3, 0, 0] = np.nan
    with pytest.raises(SequenceFormatError, match="Seq_Frame0003_ProbeToReferenceTransform"):
        write_sequence(tmp_path / "y.mha", images, ts, {"ProbeToReferenceTransform": bad_poses})
    assert not (tmp_path / "y.mha").exists()
    assert no_temp_files(tmp_path)


def test_writer_validates_input(tmp_path: Path) -> None:
    with pytest.raises(SequenceFormatError, match="must end in"):
        SequenceWriter(tmp_path / "x.png")
    with pytest.raises(SequenceFormatError, match="ProbeToReferenceTransform"):
        SequenceWriter(tmp_path / "x.mha", transform_name="probe pose")
    with SequenceWriter(tmp_path / "x.mha") as w:
        w.add_image(np.zeros((4, 5), np.uint8), 0.0)
        with pytest.raises(SequenceFormatError, match="differs from the first"):
            w.add_image(np.zeros((5, 4), np.uint8), 1.0)
        with pytest.raises(SequenceFormatError, match=r"\(H, W\) uint8"):
            w.add_image(np.zeros((4, 5), np.float32), 1.0)
        with pytest.raises(SequenceFormatError, match="4x4"):
            w.add_image(np.zeros((4, 5), np.uint8), 1.0, {"ProbeToReferenceTransform": np.eye(3)})
    assert len(read_sequence(tmp_path / "x.mha")) == 1
    empty = SequenceWriter(tmp_path / "empty.mha")
    assert empty.close() is None and empty.close() is None
    assert not (tmp_path / "empty.mha").exists() and no_temp_files(tmp_path)


def test_record_from_a_grabber(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)

    def render(now: float) -> tuple[NDArray[np.uint8], NDArray[np.float64] | None, float]:
        T = np.eye(4)
        T[:3, 3] = rng.normal(size=3) * 10 + now
        pose = None if rng.random() < 0.3 else T
        return rng.integers(0, 256, (H, W), dtype=np.uint8), pose, 60.0

    frames = []
    path = tmp_path / "rec.igs.mha"
    with open_grabber("sim", render=render, fps=200.0) as g, \
            SequenceWriter(path, compress=True) as w:
        for _ in range(6):
            f = g.grab(timeout_s=1.0)
            frames.append(f)
            w.add(f)
    seq = read_sequence(path)
    assert np.array_equal(seq.images, np.stack([f.image for f in frames]))
    assert seq.timestamps_s.tolist() == [f.timestamp_s for f in frames]
    poses = seq.transforms["ProbeToReferenceTransform"]
    for i, f in enumerate(frames):
        if f.T_R_P is None:
            assert seq.transform_statuses["ProbeToReferenceTransform"][i] == "INVALID"
        else:
            assert same_bits(poses[i], f.T_R_P)
        assert seq.frame_fields[i]["FrameNumber"] == str(f.sequence)
        assert seq.frame_fields[i]["DepthMm"] == "60"
    assert oct(os.stat(path).st_mode)[-3:] == "644"


def test_quirks_of_plus_own_files_are_read(tmp_path: Path) -> None:
    """PLUS's Prostate10 video header repeats ``Kinds`` with the same value and numbers its
    frames 0000, 0001, 0003, ...: PLUS and Slicer read it, so must we."""
    ok = _valid_file(tmp_path)
    kinds = _line(ok, "Kinds")
    twice = _edit(ok, kinds, kinds + b"\n" + kinds)
    seq = read_sequence(twice)
    assert seq.header["Kinds"] == kinds.split(b" = ")[1].decode()
    # A different value for a repeated field stays an error, naming both values.
    clash = _edit(ok, kinds, kinds + b"\nKinds = domain domain domain")
    with pytest.raises(SequenceFormatError, match="appears twice") as info:
        read_sequence(clash)
    assert info.value.field == "Kinds" and "domain domain domain" in str(info.value)
    # A frame with no field at all: its pixels are read, its time is unknown (NaN).
    data = ok.read_bytes()
    lines = [ln for ln in data.split(b"\n") if not ln.startswith(b"Seq_Frame0002_")]
    gap = tmp_path / "gap.mha"
    gap.write_bytes(b"\n".join(lines))
    seq2 = read_sequence(gap)
    assert np.isnan(seq2.timestamps_s[2]) and np.all(np.isfinite(np.delete(seq2.timestamps_s, 2)))
    np.testing.assert_array_equal(seq2.images, read_sequence(ok).images)
    assert seq2.transform_statuses["ProbeToReferenceTransform"][2] == "INVALID"
