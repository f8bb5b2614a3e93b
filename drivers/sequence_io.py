"""PLUS sequence files (``.igs.mha``, ``.seq.mha``, ``.mhd`` + ``.raw``/``.zraw``): read and write.

The format is MetaImage (MetaIO) with per-frame fields, as PLUS Toolkit writes it
(PlusLib ``src/PlusCommon/IO/vtkPlusMetaImageSequenceIO.cxx``; user manual page
"Sequence Metafile", ``FileSequenceMetafile.dox``) and as 3D Slicer's Sequences extension reads
it::

    ObjectType = Image                     first field
    NDims = 3
    AnatomicalOrientation = RAI
    BinaryData = True
    BinaryDataByteOrderMSB = False
    CenterOfRotation = 0 0 0
    CompressedData = False                 True: one zlib stream over all frames
    CompressedDataSize = 12345             only when compressed (bytes of the zlib stream)
    DimSize = W H N                        width, height, number of frames
    ElementNumberOfChannels = 1
    ElementSpacing = 1 1 1                 not used by PLUS (spacing is in ImageToProbe)
    ElementType = MET_UCHAR
    Kinds = domain domain list
    Offset = 0 0 0
    TransformMatrix = 1 0 0 0 1 0 0 0 1
    UltrasoundImageOrientation = MF
    UltrasoundImageType = BRIGHTNESS
    Seq_Frame0000_FrameNumber = 0
    Seq_Frame0000_ProbeToReferenceTransform = r00 r01 r02 t0 r10 ... 0 0 0 1   (16, row-major)
    Seq_Frame0000_ProbeToReferenceTransformStatus = OK                 (or INVALID)
    Seq_Frame0000_Timestamp = 12.345       seconds
    Seq_Frame0000_UnfilteredTimestamp = 12.345
    Seq_Frame0000_ImageStatus = OK
    ...
    ElementDataFile = LOCAL                last field; pixels follow (or a file name)

Pixels are stored x fastest, then y, then frame: exactly a C-order (N, H, W) uint8 array, row
0 first. The data are returned as stored (no reorientation); ``image_orientation`` says what
the rows and columns mean (``MF``: columns toward the probe's marked side, rows away from the
transducer).

Numbers are written with Python's ``repr`` (shortest string that reads back to the same
double), so timestamps and transforms survive a write/read round trip bit for bit. Writes are
atomic: temporary files in the destination directory, fsync, then a link into place that
refuses to replace an existing file unless ``overwrite=True`` (DESIGN.md: nothing is ever
overwritten in place).

Why not SimpleITK / ITK's MetaIO: PLUS and Slicer do not read these files through ITK either
(both parse the header themselves), MetaIO does not preserve the field order PLUS needs
(``ElementDataFile`` last, frame fields before it) nor give byte-level control of
``CompressedDataSize``, and a 60 MB dependency for a line-oriented header is not worth it.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import tempfile
import zlib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, TYPE_CHECKING, BinaryIO

import numpy as np
from numpy.typing import ArrayLike, NDArray

from drivers.atomic import fsync_dir
from drivers.errors import DriverError

if TYPE_CHECKING:
    from drivers.grabber.base import Frame, FrameGrabber

FRAME_PREFIX = "Seq_Frame"
DEFAULT_TRANSFORM = "ProbeToReferenceTransform"
STATUS_OK = "OK"
STATUS_INVALID = "INVALID"
_MAX_HEADER_LINE = 1 << 20
_TRANSFORM_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*Transform$")
_FRAME_FIELD = re.compile(r"^Seq_Frame(\d+)_(.+)$")
_IDENTITY16 = np.eye(4).reshape(16)


class SequenceFormatError(DriverError, ValueError):
    """A sequence file (or data to write) that is not valid; names the file and the field."""

    def __init__(self, path: str | os.PathLike[str], field_name: str, problem: str) -> None:
        super().__init__(f"{os.fspath(path)}: {field_name}: {problem}")
        self.path = os.fspath(path)
        self.field = field_name
        self.problem = problem


@dataclass(frozen=True, eq=False)
class Sequence:
    """A PLUS sequence in memory.

    images: (N, H, W) uint8 as stored. timestamps_s: (N,) float64, the frames' ``Timestamp``
    (s); NaN for a frame the header gives no field at all (a gap in the numbering).
    transforms: field name (``"ProbeToReferenceTransform"``) -> (N, 4, 4) float64; a frame
    without the field has NaNs and status ``INVALID``. transform_statuses: field name -> N
    statuses (``OK`` / ``INVALID``). image_statuses: N ``ImageStatus`` values (``OK`` when
    absent, as in PLUS). spacing: ``ElementSpacing``. header: every non-frame field, in file
    order, values as strings. frame_fields: every frame field per frame (name without the
    ``Seq_FrameNNNN_`` prefix -> string), including the parsed ones.
    """

    images: NDArray[np.uint8]
    timestamps_s: NDArray[np.float64]
    transforms: dict[str, NDArray[np.float64]]
    transform_statuses: dict[str, tuple[str, ...]]
    image_statuses: tuple[str, ...]
    spacing: tuple[float, ...]
    image_orientation: str
    image_type: str
    header: dict[str, str]
    frame_fields: tuple[dict[str, str], ...]
    path: str = ""

    def __len__(self) -> int:
        return int(self.images.shape[0])

    def transform_ok(self, name: str) -> NDArray[np.bool_]:
        """(N,) True where transform ``name`` has status OK."""
        return np.array([s == STATUS_OK for s in self.transform_statuses[name]], dtype=bool)


# -- number formatting ------------------------------------------------------------------------


def format_float(x: float) -> str:
    """Shortest text that reads back to exactly ``x``; integers without a decimal point."""
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"cannot write non-finite number {x!r}")
    if x.is_integer() and abs(x) < 2.0**53 and math.copysign(1.0, x) > 0:
        return str(int(x))
    return repr(x)


def _parse_floats(path: str | os.PathLike[str], name: str, value: str,
                  count: int | None = None, finite: bool = True) -> list[float]:
    try:
        numbers = [float(t) for t in value.split()]
    except ValueError:
        raise SequenceFormatError(path, name, f"not a list of numbers: {value!r}") from None
    if count is not None and len(numbers) != count:
        raise SequenceFormatError(path, name, f"expected {count} numbers, got "
                                  f"{len(numbers)}: {value!r}")
    if finite and not all(math.isfinite(v) for v in numbers):
        raise SequenceFormatError(path, name, f"non-finite number in {value!r}")
    return numbers


def _parse_ints(path: str | os.PathLike[str], name: str, value: str) -> list[int]:
    try:
        numbers = [int(t) for t in value.split()]
    except ValueError:
        raise SequenceFormatError(path, name, f"not a list of integers: {value!r}") from None
    if any(n < 0 for n in numbers):
        raise SequenceFormatError(path, name, f"negative size in {value!r}")
    return numbers


def _is_true(value: str) -> bool:
    return value.strip().lower() in ("true", "1", "yes")


# -- reading ----------------------------------------------------------------------------------


def _read_header(f: BinaryIO, path: str | os.PathLike[str]
                 ) -> tuple[dict[str, str], dict[int, dict[str, str]]]:
    header: dict[str, str] = {}
    frames: dict[int, dict[str, str]] = {}
    lineno = 0
    while True:
        raw = f.readline(_MAX_HEADER_LINE)
        lineno += 1
        if not raw:
            raise SequenceFormatError(path, "ElementDataFile",
                                      "missing (end of file reached in the header)")
        try:
            line = raw.decode("utf-8").strip()
        except UnicodeDecodeError:
            raise SequenceFormatError(path, f"header line {lineno}",
                                      "not text (binary data before ElementDataFile?)") from None
        if not line:
            continue
        if "=" not in line:
            raise SequenceFormatError(path, f"header line {lineno}",
                                      f"expected 'Name = Value', got {line[:80]!r}")
        name, value = (s.strip() for s in line.split("=", 1))
        if lineno == 1 and name != "ObjectType":
            raise SequenceFormatError(path, "ObjectType",
                                      f"must be the first field, found {name!r}")
        m = _FRAME_FIELD.match(name)
        if m:
            index, fname = int(m.group(1)), m.group(2)
            fields = frames.setdefault(index, {})
            if fname in fields and fields[fname] != value:
                raise SequenceFormatError(path, name, f"appears twice ({fields[fname]!r}, "
                                          f"then {value!r})")
            fields[fname] = value
            continue
        # The same field twice with the same value is harmless: PLUS's own Prostate10 file
        # has "Kinds = domain domain list" twice, and PLUS and Slicer read it.
        if name in header and header[name] != value:
            raise SequenceFormatError(path, name, f"appears twice ({header[name]!r}, then "
                                      f"{value!r})")
        header[name] = value
        if name == "ElementDataFile":
            return header, frames


def _pixel_bytes(f: BinaryIO, path: Path, header: dict[str, str], nbytes: int) -> bytes:
    data_file = header["ElementDataFile"]
    compressed = _is_true(header.get("CompressedData", "False"))
    if data_file.upper() == "LOCAL":
        source: BinaryIO = f
        close_source = False
    elif data_file.upper() in ("LIST",) or "%" in data_file:
        raise SequenceFormatError(path, "ElementDataFile",
                                  f"{data_file!r}: file lists and patterns are not supported")
    else:
        data_path = path.parent / data_file
        try:
            source = open(data_path, "rb")  # noqa: SIM115 - closed below
        except OSError as exc:
            raise SequenceFormatError(path, "ElementDataFile",
                                      f"cannot open pixel file {str(data_path)!r}: "
                                      f"{exc.strerror}") from None
        close_source = True
        if "HeaderSize" in header:
            skip = _parse_ints(path, "HeaderSize", header["HeaderSize"])
            if len(skip) != 1:
                raise SequenceFormatError(path, "HeaderSize", "expected one integer")
            source.seek(skip[0])
    try:
        if compressed:
            size: int | None = None
            if "CompressedDataSize" in header:
                sizes = _parse_ints(path, "CompressedDataSize", header["CompressedDataSize"])
                if len(sizes) != 1:
                    raise SequenceFormatError(path, "CompressedDataSize", "expected one integer")
                size = sizes[0]
            blob = source.read() if size is None else source.read(size)
            if size is not None and len(blob) != size:
                raise SequenceFormatError(path, "CompressedDataSize",
                                          f"says {size} bytes, the file has {len(blob)}")
            d = zlib.decompressobj(32 + zlib.MAX_WBITS)  # zlib or gzip header
            try:
                data = d.decompress(blob, nbytes + 1) if nbytes > 0 else b""
            except zlib.error as exc:
                raise SequenceFormatError(path, "CompressedData",
                                          f"pixel data does not decompress: {exc}") from None
            if len(data) != nbytes:
                raise SequenceFormatError(path, "ElementDataFile",
                                          f"decompressed pixel data has {len(data)} bytes, "
                                          f"DimSize needs {nbytes}")
            return data
        data = source.read(nbytes)
        rest = source.read(1)
        if len(data) != nbytes or rest:
            have = len(data) + len(rest) + (len(source.read()) if rest else 0)
            raise SequenceFormatError(path, "ElementDataFile",
                                      f"pixel data has {have} bytes, DimSize needs {nbytes}")
        return data
    finally:
        if close_source:
            source.close()


def _dimensions(path: Path, header: dict[str, str]) -> tuple[int, int, int]:
    """(W, H, N) from NDims, DimSize and Kinds."""
    for required in ("NDims", "DimSize"):
        if required not in header:
            raise SequenceFormatError(path, required, "missing")
    ndims = _parse_ints(path, "NDims", header["NDims"])
    if len(ndims) != 1 or ndims[0] not in (2, 3, 4):
        raise SequenceFormatError(path, "NDims", f"must be 2, 3 or 4, got {header['NDims']!r}")
    nd = ndims[0]
    dims = _parse_ints(path, "DimSize", header["DimSize"])
    if len(dims) != nd:
        raise SequenceFormatError(path, "DimSize", f"has {len(dims)} values, NDims is {nd}")
    if "Kinds" in header:
        kinds = header["Kinds"].split()
        if len(kinds) != nd:
            raise SequenceFormatError(path, "Kinds", f"has {len(kinds)} values, NDims is {nd}")
    else:
        kinds = ["domain"] * nd if nd == 2 else ["domain"] * (nd - 1) + ["list"]
    spatial = [d for d, k in zip(dims, kinds, strict=True) if k == "domain"]
    lists = [d for d, k in zip(dims, kinds, strict=True) if k in ("list", "time")]
    if len(lists) > 1 or len(spatial) + len(lists) != nd:
        raise SequenceFormatError(path, "Kinds", f"unsupported {header.get('Kinds')!r}")
    if len(spatial) == 3:
        if spatial[2] != 1:
            raise SequenceFormatError(path, "DimSize",
                                      f"3-D frames ({header['DimSize']}) are not supported")
        spatial = spatial[:2]
    if len(spatial) != 2:
        raise SequenceFormatError(path, "Kinds", f"need two spatial dimensions, "
                                  f"got {header.get('Kinds')!r}")
    n = lists[0] if lists else 1
    return spatial[0], spatial[1], n


def read_sequence(path: str | os.PathLike[str]) -> Sequence:
    """Read a PLUS sequence file (``.mha`` with LOCAL data, or ``.mhd`` + pixel file).

    Raises SequenceFormatError naming the file and field for anything malformed, and
    FileNotFoundError when the file is missing.
    """
    p = Path(path)
    with open(p, "rb") as f:
        header, frames = _read_header(f, p)
        if header.get("ObjectType") != "Image":
            raise SequenceFormatError(p, "ObjectType",
                                      f"must be 'Image', got {header.get('ObjectType')!r}")
        w, h, n = _dimensions(p, header)
        etype = header.get("ElementType")
        if etype is None:
            raise SequenceFormatError(p, "ElementType", "missing")
        if etype != "MET_UCHAR":
            raise SequenceFormatError(p, "ElementType",
                                      f"{etype!r} is not supported (only MET_UCHAR)")
        channels = header.get("ElementNumberOfChannels", "1").strip()
        if channels != "1":
            raise SequenceFormatError(p, "ElementNumberOfChannels",
                                      f"{channels!r} is not supported (only 1)")
        if "BinaryData" in header and not _is_true(header["BinaryData"]):
            raise SequenceFormatError(p, "BinaryData", "only binary pixel data is supported")
        data = _pixel_bytes(f, p, header, w * h * n)
    images = np.frombuffer(data, dtype=np.uint8).reshape(n, h, w)
    images.flags.writeable = False

    bad = sorted(i for i in frames if i >= n)
    if bad:
        raise SequenceFormatError(p, f"{FRAME_PREFIX}{bad[0]:04d}",
                                  f"frame index beyond DimSize ({n} frames)")
    frame_fields = tuple(dict(frames.get(i, {})) for i in range(n))

    timestamps = np.empty(n, dtype=np.float64)
    for i, fields in enumerate(frame_fields):
        fname = f"{FRAME_PREFIX}{i:04d}_Timestamp"
        if not fields:
            # A frame with no field at all (a gap in the numbering, as in PLUS's Prostate10
            # file, which jumps from Seq_Frame0001 to Seq_Frame0003): its pixels are there, its
            # time is not known.
            timestamps[i] = np.nan
            continue
        if "Timestamp" not in fields:
            raise SequenceFormatError(p, fname, "missing")
        timestamps[i] = _parse_floats(p, fname, fields["Timestamp"], 1)[0]
    timestamps.flags.writeable = False

    image_statuses = tuple(fields.get("ImageStatus", STATUS_OK) for fields in frame_fields)

    names = sorted({k for fields in frame_fields for k in fields if k.endswith("Transform")})
    transforms: dict[str, NDArray[np.float64]] = {}
    statuses: dict[str, tuple[str, ...]] = {}
    for name in names:
        mats = np.full((n, 4, 4), np.nan)
        st: list[str] = []
        for i, fields in enumerate(frame_fields):
            fname = f"{FRAME_PREFIX}{i:04d}_{name}"
            if name not in fields:
                st.append(STATUS_INVALID)
                continue
            status = fields.get(f"{name}Status", STATUS_OK)
            ok = status == STATUS_OK
            vals = np.array(_parse_floats(p, fname, fields[name], 16, finite=ok)).reshape(4, 4)
            if ok and not np.allclose(vals[3], (0.0, 0.0, 0.0, 1.0), rtol=0.0, atol=1e-9):
                raise SequenceFormatError(p, fname, f"bottom row is {vals[3].tolist()}, "
                                          "expected 0 0 0 1")
            mats[i] = vals
            st.append(status)
        mats.flags.writeable = False
        transforms[name] = mats
        statuses[name] = tuple(st)

    spacing: tuple[float, ...] = (1.0, 1.0, 1.0)
    if "ElementSpacing" in header:
        spacing = tuple(_parse_floats(p, "ElementSpacing", header["ElementSpacing"]))
    return Sequence(images=images, timestamps_s=timestamps, transforms=transforms,
                    transform_statuses=statuses, image_statuses=image_statuses,
                    spacing=spacing,
                    image_orientation=header.get("UltrasoundImageOrientation", "MF"),
                    image_type=header.get("UltrasoundImageType", "BRIGHTNESS"),
                    header=header, frame_fields=frame_fields, path=str(p))


ORIENTATIONS = ("MF", "MN", "UF", "UN")
"""PLUS's 2-D ultrasound image orientations: first letter, the columns run toward the probe's
Marked (M) or Unmarked (U) side; second, the rows run away from the transducer (Far, F) or
toward it (Near, N).  PLUS segments and calibrates in MF."""


def reorient(images: NDArray[np.uint8], source: str, target: str = "MF") -> NDArray[np.uint8]:
    """Frames (H, W) or (N, H, W) in orientation ``source`` as they would be in ``target``
    (a view: flipping rows and/or columns copies nothing)."""
    for name, o in (("source", source), ("target", target)):
        if o not in ORIENTATIONS:
            raise ValueError(f"{name} orientation {o!r} is not one of {ORIENTATIONS}")
    out = images
    if source[0] != target[0]:
        out = out[..., :, ::-1]
    if source[1] != target[1]:
        out = out[..., ::-1, :]
    return out


# -- writing ----------------------------------------------------------------------------------


def _check_value(path: str | os.PathLike[str], name: str, value: str) -> str:
    value = str(value)
    if "\n" in value or "\r" in value:
        raise SequenceFormatError(path, name, f"value must be one line, got {value!r}")
    return value.strip()


def _check_name(path: str | os.PathLike[str], name: str) -> str:
    if not re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", name):
        raise SequenceFormatError(path, name, "field names are letters, digits and _")
    return name


def _place(tmp: Path, final: Path, overwrite: bool) -> None:
    """Move a complete, fsynced temp file into place (no-clobber unless ``overwrite``)."""
    os.chmod(tmp, 0o644)  # mkstemp makes 0600; a recording is meant to be shared
    if overwrite:
        os.replace(tmp, final)
        return
    try:
        os.link(tmp, final)
    except FileExistsError:
        raise FileExistsError(f"{final} exists; not overwriting (pass overwrite=True)") from None
    os.unlink(tmp)


class SequenceWriter:
    """Records frames into a PLUS sequence file, written atomically at :meth:`close`.

    Pixels stream to a temporary file beside the destination while recording (memory stays
    bounded); the header is written at the end. ``path`` ends in ``.mha`` (pixels in the same
    file) or ``.mhd`` (pixels in ``<stem>.raw``, or ``.zraw`` when compressed).

    transform_name: the field a :class:`~drivers.grabber.Frame`'s ``T_R_P`` is recorded under
    (PLUS style ``<From>To<To>Transform``; None: do not record poses). A frame without a pose
    gets an identity matrix with status ``INVALID``. ``depth_mm`` goes to the custom frame
    field ``DepthMm`` (PLUS and Slicer keep unknown frame fields as they are).
    """

    def __init__(self, path: str | os.PathLike[str], *,
                 transform_name: str | None = DEFAULT_TRANSFORM, compress: bool = False,
                 spacing: Iterable[float] = (1.0, 1.0, 1.0), image_orientation: str = "MF",
                 image_type: str = "BRIGHTNESS", extra_header: Mapping[str, str] | None = None,
                 overwrite: bool = False) -> None:
        self.path = Path(path)
        suffix = self.path.suffix.lower()
        if suffix not in (".mha", ".mhd"):
            raise SequenceFormatError(self.path, "file name", "must end in .mha or .mhd")
        if transform_name is not None and not _TRANSFORM_NAME.match(transform_name):
            raise SequenceFormatError(self.path, str(transform_name),
                                      "transform names look like ProbeToReferenceTransform")
        if not overwrite and self.path.exists():
            raise FileExistsError(f"{self.path} exists; not overwriting (pass overwrite=True)")
        if not self.path.parent.is_dir():
            raise FileNotFoundError(f"directory {self.path.parent} does not exist")
        self.transform_name = transform_name
        self.compress = bool(compress)
        self.spacing = tuple(float(s) for s in spacing)
        if len(self.spacing) != 3 or not all(math.isfinite(s) and s > 0 for s in self.spacing):
            raise SequenceFormatError(self.path, "ElementSpacing",
                                      f"need 3 positive numbers, got {self.spacing!r}")
        self.image_orientation = _check_value(self.path, "UltrasoundImageOrientation",
                                              image_orientation)
        self.image_type = _check_value(self.path, "UltrasoundImageType", image_type)
        self.extra_header = {_check_name(self.path, k): _check_value(self.path, k, v)
                             for k, v in (extra_header or {}).items()}
        reserved = {"ObjectType", "NDims", "DimSize", "ElementType", "ElementDataFile",
                    "CompressedData", "CompressedDataSize", "Kinds", "BinaryData",
                    "ElementNumberOfChannels", "ElementSpacing", "UltrasoundImageOrientation",
                    "UltrasoundImageType", "HeaderSize"}
        clash = sorted(reserved & self.extra_header.keys())
        if clash:
            raise SequenceFormatError(self.path, clash[0], "is set by the writer")
        self.overwrite = overwrite
        self._shape: tuple[int, int] | None = None
        self._frames: list[list[tuple[str, str]]] = []
        self._pixels: IO[bytes] = tempfile.NamedTemporaryFile(  # noqa: SIM115 - kept open
            dir=self.path.parent, prefix=f".{self.path.name}.", suffix=".pixels", delete=False)
        self._zip = zlib.compressobj() if self.compress else None
        self._nbytes = 0
        self._closed = False
        self._header_tmp: Path | None = None

    def __len__(self) -> int:
        return len(self._frames)

    def add_image(self, image: ArrayLike, timestamp_s: float,
                  transforms: Mapping[str, ArrayLike | None] | None = None, *,
                  statuses: Mapping[str, str] | None = None, image_status: str = STATUS_OK,
                  fields: Mapping[str, str] | None = None) -> None:
        """Append one frame: (H, W) uint8 ``image``, ``timestamp_s`` (s), ``transforms``
        (field name -> 4x4, or None for an invalid transform), optional explicit statuses,
        and extra frame ``fields`` (name -> text)."""
        if self._closed:
            raise ValueError(f"{self.path}: writer is closed")
        index = len(self._frames)
        prefix = f"{FRAME_PREFIX}{index:04d}_"
        img = np.asarray(image)
        if img.dtype != np.uint8 or img.ndim != 2:
            raise SequenceFormatError(self.path, f"frame {index}",
                                      f"image must be (H, W) uint8, got {img.dtype} {img.shape}")
        if self._shape is None:
            self._shape = (int(img.shape[0]), int(img.shape[1]))
        elif img.shape != self._shape:
            raise SequenceFormatError(self.path, f"frame {index}",
                                      f"image shape {img.shape} differs from the first "
                                      f"frame's {self._shape}")
        ts = float(timestamp_s)
        if not math.isfinite(ts):
            raise SequenceFormatError(self.path, f"{prefix}Timestamp",
                                      f"must be finite, got {timestamp_s!r}")
        lines: list[tuple[str, str]] = []
        for name, value in (fields or {}).items():
            if name in ("Timestamp", "ImageStatus") or name.endswith(
                    ("Transform", "TransformStatus")):
                raise SequenceFormatError(self.path, prefix + name,
                                          "set through timestamp_s / transforms / image_status")
            lines.append((_check_name(self.path, prefix + name),
                          _check_value(self.path, prefix + name, value)))
        for name, matrix in (transforms or {}).items():
            if not _TRANSFORM_NAME.match(name):
                raise SequenceFormatError(self.path, prefix + name,
                                          "transform names look like ProbeToReferenceTransform")
            status = (statuses or {}).get(name)
            if matrix is None:
                values = _IDENTITY16
                status = status or STATUS_INVALID
            else:
                m = np.asarray(matrix, dtype=np.float64)
                if m.shape != (4, 4):
                    raise SequenceFormatError(self.path, prefix + name,
                                              f"expected a 4x4 matrix, got shape {m.shape}")
                if not np.all(np.isfinite(m)):
                    raise SequenceFormatError(self.path, prefix + name,
                                              f"non-finite entries: {m.tolist()}")
                values = m.reshape(16)
                status = status or STATUS_OK
            lines.append((prefix + name, " ".join(format_float(v) for v in values)))
            lines.append((f"{prefix}{name}Status", _check_value(self.path, name, status)))
        lines.append((f"{prefix}Timestamp", format_float(ts)))
        lines.append((f"{prefix}ImageStatus", _check_value(self.path, "ImageStatus",
                                                           image_status)))
        chunk = np.ascontiguousarray(img).tobytes()
        self._pixels.write(self._zip.compress(chunk) if self._zip is not None else chunk)
        self._frames.append(lines)

    def add(self, frame: Frame, transforms: Mapping[str, ArrayLike | None] | None = None
            ) -> None:
        """Append a grabbed frame: its image, ``timestamp_s``, ``T_R_P`` (under
        ``transform_name``), sequence number (``FrameNumber``) and depth (``DepthMm``)."""
        all_transforms: dict[str, ArrayLike | None] = {}
        if self.transform_name is not None:
            all_transforms[self.transform_name] = frame.T_R_P
        all_transforms.update(transforms or {})
        fields = {"FrameNumber": str(frame.sequence)}
        if frame.depth_mm is not None:
            fields["DepthMm"] = format_float(frame.depth_mm)
        self.add_image(frame.image, frame.timestamp_s, all_transforms, fields=fields)

    def record(self, grabber: FrameGrabber, n_frames: int, timeout_s: float = 1.0) -> int:
        """Grab and append ``n_frames`` frames from a started grabber; returns the count."""
        for _ in range(n_frames):
            self.add(grabber.grab(timeout_s))
        return n_frames

    def _header(self, data_file: str) -> str:
        h, w = self._shape if self._shape is not None else (0, 0)
        n = len(self._frames)
        out: list[tuple[str, str]] = [
            ("ObjectType", "Image"),
            ("NDims", "3"),
            ("AnatomicalOrientation", "RAI"),
            ("BinaryData", "True"),
            ("BinaryDataByteOrderMSB", "False"),
            ("CenterOfRotation", "0 0 0"),
            ("CompressedData", "True" if self.compress else "False"),
        ]
        if self.compress:
            out.append(("CompressedDataSize", str(self._nbytes)))
        out += [
            ("DimSize", f"{w} {h} {n}"),
            ("ElementNumberOfChannels", "1"),
            ("ElementSpacing", " ".join(format_float(s) for s in self.spacing)),
            ("ElementType", "MET_UCHAR"),
            ("Kinds", "domain domain list"),
            ("Offset", "0 0 0"),
            ("TransformMatrix", "1 0 0 0 1 0 0 0 1"),
            ("UltrasoundImageOrientation", self.image_orientation),
            ("UltrasoundImageType", self.image_type),
        ]
        out += list(self.extra_header.items())
        for lines in self._frames:
            out += lines
        out.append(("ElementDataFile", data_file))
        return "".join(f"{k} = {v}\n" for k, v in out)

    def close(self) -> Path | None:
        """Write the file (atomically) and return its path; None if no frame was added.
        Safe to call twice."""
        if self._closed:
            return self.path if self._frames else None
        self._closed = True
        pixels = Path(self._pixels.name)
        try:
            if self._zip is not None:
                self._pixels.write(self._zip.flush())
            self._pixels.flush()
            self._nbytes = self._pixels.tell()
            os.fsync(self._pixels.fileno())
            self._pixels.close()
            if not self._frames:
                return None
            if self.path.suffix.lower() == ".mhd":
                raw = self.path.with_suffix(".zraw" if self.compress else ".raw")
                if not self.overwrite and raw.exists():
                    raise FileExistsError(f"{raw} exists; not overwriting (pass overwrite=True)")
                self._write_header_file(self._header(raw.name), None)
                _place(pixels, raw, self.overwrite)
                self._place_header()
            else:
                self._write_header_file(self._header("LOCAL"), pixels)
                self._place_header()
            fsync_dir(self.path.parent)
            return self.path
        finally:
            if not self._pixels.closed:
                self._pixels.close()
            pixels.unlink(missing_ok=True)
            if self._header_tmp is not None:
                self._header_tmp.unlink(missing_ok=True)

    def discard(self) -> None:
        """Drop everything recorded; no file is written."""
        self._closed = True
        self._pixels.close()
        Path(self._pixels.name).unlink(missing_ok=True)

    def _write_header_file(self, header: str, pixels: Path | None) -> None:
        fd, name = tempfile.mkstemp(dir=self.path.parent, prefix=f".{self.path.name}.",
                                    suffix=".tmp")
        self._header_tmp = Path(name)
        with os.fdopen(fd, "wb") as out:
            out.write(header.encode("utf-8"))
            if pixels is not None:
                with open(pixels, "rb") as src:
                    shutil.copyfileobj(src, out, 1 << 20)
            out.flush()
            os.fsync(out.fileno())

    def _place_header(self) -> None:
        if self._header_tmp is None:
            raise RuntimeError("header not written")
        _place(self._header_tmp, self.path, self.overwrite)
        self._header_tmp = None

    def __enter__(self) -> SequenceWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        # What was recorded before an error is still valid data: keep it.
        self.close()


def write_sequence(path: str | os.PathLike[str], images: ArrayLike, timestamps_s: ArrayLike,
                   transforms: Mapping[str, ArrayLike] | None = None, *,
                   transform_statuses: Mapping[str, Iterable[str]] | None = None,
                   image_statuses: Iterable[str] | None = None,
                   frame_fields: Iterable[Mapping[str, str]] | None = None,
                   compress: bool = False, spacing: Iterable[float] = (1.0, 1.0, 1.0),
                   image_orientation: str = "MF", image_type: str = "BRIGHTNESS",
                   extra_header: Mapping[str, str] | None = None,
                   overwrite: bool = False) -> Path:
    """Write (N, H, W) uint8 ``images`` with (N,) ``timestamps_s`` and ``transforms`` (field
    name -> (N, 4, 4)) as a PLUS sequence file, atomically. Returns the path."""
    imgs = np.asarray(images)
    ts = np.asarray(timestamps_s, dtype=np.float64)
    if imgs.ndim != 3 or imgs.dtype != np.uint8:
        raise SequenceFormatError(path, "images",
                                  f"must be (N, H, W) uint8, got {imgs.dtype} {imgs.shape}")
    n = imgs.shape[0]
    if n == 0:
        raise SequenceFormatError(path, "images", "no frames")
    if ts.shape != (n,):
        raise SequenceFormatError(path, "timestamps_s", f"shape {ts.shape}, expected ({n},)")
    mats = {k: np.asarray(v, dtype=np.float64) for k, v in (transforms or {}).items()}
    for k, v in mats.items():
        if v.shape != (n, 4, 4):
            raise SequenceFormatError(path, k, f"shape {v.shape}, expected ({n}, 4, 4)")
    tstat = {k: list(v) for k, v in (transform_statuses or {}).items()}
    for k, sv in tstat.items():
        if k not in mats or len(sv) != n:
            raise SequenceFormatError(path, f"{k}Status", f"need {n} statuses for a given "
                                      "transform")
    istat = list(image_statuses) if image_statuses is not None else [STATUS_OK] * n
    ffields = list(frame_fields) if frame_fields is not None else [{}] * n
    if len(istat) != n or len(ffields) != n:
        raise SequenceFormatError(path, "image_statuses/frame_fields", f"need {n} entries")
    writer = SequenceWriter(path, transform_name=None, compress=compress, spacing=spacing,
                            image_orientation=image_orientation, image_type=image_type,
                            extra_header=extra_header, overwrite=overwrite)
    try:
        for i in range(n):
            writer.add_image(imgs[i], float(ts[i]), {k: v[i] for k, v in mats.items()},
                             statuses={k: v[i] for k, v in tstat.items()},
                             image_status=istat[i], fields=ffields[i])
    except BaseException:
        writer.discard()
        raise
    out = writer.close()
    if out is None:  # pragma: no cover - n > 0 above
        raise SequenceFormatError(path, "images", "no frames")
    return out
