"""NRRD volumes (pynrrd) that 3D Slicer opens in the right place; atomic writes.

Geometry written (NRRD 0004, "space and orientation" fields)::

    space: left-posterior-superior
    space directions: (a0) (a1) (a2)      column a of T_LPS_R[:3,:3] · directions · diag(spacing)
    space origin: (o)                     T_LPS_R · origin_mm  (centre of voxel 0, mm)
    kinds: domain domain domain
    sizes: n_i n_j n_k                    data[i, j, k], i fastest in the file

How the robot frame R maps to Slicer
------------------------------------
R is the robot base frame, not an anatomical one: how the patient lies relative to the robot
is a property of the installation. NRRD's ``scanner-xyz`` would say exactly that, but Slicer
(through ITK's NrrdImageIO) does not know a scanner frame and silently reads such coordinates
as LPS anyway; so the honest choice is to say LPS explicitly and state the map. The fixed
transform ``T_LPS_R`` (4x4, rigid, default identity) maps R coordinates to the written LPS
coordinates; with the default **x_R → L, y_R → P, z_R → S**, so a point ``(x, y, z)`` of R is
shown by Slicer (which works in RAS) at ``RAS = (−x, −y, z)``. An installation that knows the
patient position passes its own ``T_LPS_R`` (e.g. from the lithotomy setup) and every volume,
target and needle exported with the same transform lines up in Slicer. ``T_LPS_R`` is stored in
the header (``trusbot_T_LPS_R``) and undone by :func:`read_volume`, which returns the volume
in R again.

Metadata: key/value pairs ``trusbot_<key>:=value`` (NRRD custom fields), always
``trusbot_frame:=R``, ``trusbot_calibration_id`` (the probe calibration used) and whatever the
volume's ``metadata`` holds. The weight array is not stored (NRRD holds one array).

Writes are atomic: a temporary file in the destination directory, fsync, then linked into
place (no-clobber unless ``overwrite=True``) and the directory fsynced (DESIGN.md: nothing is
ever overwritten in place).
"""

from __future__ import annotations

import base64
import os
import tempfile
import zlib
from collections.abc import Mapping
from pathlib import Path

import nrrd  # type: ignore[import-untyped]
import numpy as np
from numpy.typing import ArrayLike, NDArray

from calib.reconstruct import Volume
from calib.transforms import check_pose, invert_pose
from drivers.atomic import fsync_dir
from protocol.messages import VolumeReply

__all__ = ["read_volume", "volume_from_reply", "volume_reply", "write_volume"]

_PREFIX = "trusbot_"


def _fmt_matrix(T: NDArray[np.float64]) -> str:
    return " ".join(repr(float(v)) for v in T.reshape(-1))


def write_volume(path: str | os.PathLike[str], volume: Volume,
                 T_LPS_R: ArrayLike | None = None, overwrite: bool = False,
                 compress: bool = True, extra: Mapping[str, str] | None = None) -> Path:
    """Write ``volume`` (in R) as NRRD at ``path``; see the module docstring.

    T_LPS_R: rigid 4x4 R → LPS (default identity); compress: gzip encoding (else raw);
    extra: more ``trusbot_`` metadata. Returns the path. Raises FileExistsError when the file
    exists and ``overwrite`` is False.
    """
    final = Path(path)
    T = np.eye(4) if T_LPS_R is None else check_pose(T_LPS_R, "T_LPS_R")
    dirs = T[:3, :3] @ volume.directions * volume.spacing_mm[None, :]
    origin = T[:3, :3] @ volume.origin_mm + T[:3, 3]
    md = {"frame": "R", "calibration_id": "", **dict(volume.metadata), **dict(extra or {})}
    header: dict[str, object] = {
        "space": "left-posterior-superior",
        "space directions": dirs.T.copy(),  # pynrrd: one row per axis
        "space origin": origin,
        "kinds": ["domain", "domain", "domain"],
        "encoding": "gzip" if compress else "raw",
        f"{_PREFIX}T_LPS_R": _fmt_matrix(T),
    }
    for k, v in md.items():
        key = f"{_PREFIX}{k}"
        val = str(v)
        if "\n" in val or ":=" in key:
            raise ValueError(f"metadata {k!r} = {val!r} cannot go in an NRRD header line")
        header[key] = val
    custom = {k: "string" for k in header if k.startswith(_PREFIX)}
    final.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{final.name}.", suffix=".tmp", dir=final.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        nrrd.write(str(tmp), np.asarray(volume.data), header, custom_field_map=custom,
                   index_order="F")
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        if overwrite:
            os.replace(tmp, final)
        else:
            try:
                os.link(tmp, final)
            except FileExistsError:
                raise FileExistsError(
                    f"{final} exists; not overwriting (pass overwrite=True)") from None
            tmp.unlink()
        fsync_dir(final.parent)
    finally:
        if tmp.exists():
            tmp.unlink()
    return final


def read_volume(path: str | os.PathLike[str]) -> Volume:
    """Read a NRRD volume back into R (undoing ``trusbot_T_LPS_R``; identity when absent).
    Accepts ``left-posterior-superior`` and ``right-anterior-superior`` spaces (RAS is flipped
    to LPS first). Metadata: the ``trusbot_`` fields without the prefix."""
    data, header = nrrd.read(str(path), index_order="F")
    if data.ndim != 3:
        raise ValueError(f"{path}: expected a 3-D volume, got {data.ndim} dimensions")
    space = header.get("space", "left-posterior-superior")
    dirs_rows = np.asarray(header.get("space directions"), dtype=np.float64)
    origin = np.asarray(header.get("space origin", np.zeros(3)), dtype=np.float64)
    if dirs_rows.shape != (3, 3) or not np.all(np.isfinite(dirs_rows)):
        raise ValueError(f"{path}: 'space directions' must be three 3-vectors, got {dirs_rows!r}")
    M = dirs_rows.T  # columns = axes
    if space == "right-anterior-superior":
        flip = np.diag([-1.0, -1.0, 1.0])
        M, origin = flip @ M, flip @ origin
    elif space != "left-posterior-superior":
        raise ValueError(f"{path}: space {space!r} not supported (LPS or RAS)")
    T = np.eye(4)
    tl = header.get(f"{_PREFIX}T_LPS_R")
    if tl is not None:
        T = check_pose(np.array([float(v) for v in str(tl).split()]).reshape(4, 4),
                       f"{path}: {_PREFIX}T_LPS_R")
    Ti = invert_pose(T)
    M_R = Ti[:3, :3] @ M
    origin_R = Ti[:3, :3] @ origin + Ti[:3, 3]
    spacing = np.linalg.norm(M_R, axis=0)
    directions = M_R / spacing[None, :]
    md = {k[len(_PREFIX):]: str(v) for k, v in header.items()
          if k.startswith(_PREFIX) and k != f"{_PREFIX}T_LPS_R"}
    return Volume(np.ascontiguousarray(data), spacing, origin_R, directions, None, md)


# --------------------------------------------------------------------------- over zenoh
def volume_reply(vol: Volume, name: str, max_bytes: int) -> VolumeReply:
    """``vol`` as the guidance service's ``volume`` reply (data zlib-compressed, base64).
    Raises ValueError when the encoded volume would exceed ``max_bytes``."""
    data = np.asarray(vol.data)
    if data.dtype not in (np.uint8, np.float32):
        raise ValueError(f"volume {name!r}: dtype {data.dtype} (uint8 or float32 only)")
    packed = base64.b64encode(zlib.compress(np.ascontiguousarray(data).tobytes(), 6)).decode()
    if len(packed) > max_bytes - 4096:
        raise ValueError(
            f"volume {name!r} is {len(packed) / 1e6:.1f} MB encoded, above the reply limit of "
            f"{max_bytes / 1e6:.1f} MB"
        )
    return VolumeReply(
        name=name,
        shape=[int(n) for n in data.shape],
        dtype="uint8" if data.dtype == np.uint8 else "float32",
        spacing_mm=[float(v) for v in vol.spacing_mm],
        origin_mm=[float(v) for v in vol.origin_mm],
        directions=[[float(v) for v in row] for row in np.asarray(vol.directions)],
        data_zlib_base64=packed,
        metadata={str(k): str(v) for k, v in vol.metadata.items()},
    )


def volume_from_reply(reply: VolumeReply) -> Volume:
    """The :class:`Volume` of a ``volume`` reply, with its metadata (weights are not sent).
    Raises ValueError when the data does not match the announced shape."""
    dtype = np.uint8 if reply.dtype == "uint8" else np.float32
    shape = tuple(reply.shape)
    raw = zlib.decompress(base64.b64decode(reply.data_zlib_base64, validate=True))
    expected = int(np.prod(shape)) * np.dtype(dtype).itemsize
    if len(raw) != expected:
        raise ValueError(f"volume {reply.name!r}: {len(raw)} bytes for shape {shape} "
                         f"({reply.dtype}): expected {expected}")
    return Volume(
        np.frombuffer(raw, dtype=dtype).reshape(shape).copy(),
        np.asarray(reply.spacing_mm, dtype=np.float64),
        np.asarray(reply.origin_mm, dtype=np.float64),
        np.asarray(reply.directions, dtype=np.float64),
        metadata=dict(reply.metadata),
    )
