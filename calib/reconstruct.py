"""3-D reconstruction of robot-tracked 2-D ultrasound frames in the robot frame R (Kim 2013 III-B).

Model
-----
Once the probe is calibrated the frames are "localized in the robot space": a pixel
``(u, v)`` of the frame acquired at joints ``θ_i`` lies at

    ``R_p = F(θ_i) · P_I G · [u - O_u, v - O_v, 0, 1]ᵀ``                       (eq. 1-2, 10)

with ``F(θ_i) = T_R_P`` the forward kinematics and ``P_I G = [X x; 0 1] S`` the probe
calibration (``X, x`` = rotation/translation of ``T_P_I``, ``S = diag(s_x, s_y, 0, 1)`` mm/px,
``O`` the isocenter px). A robotic rotary scan (rotation ``rz`` about the probe axis, e.g.
−60..60° in 1° steps; paper IV-C) or a linear sweep along the insertion axis ``d`` yields
"image slice–position pairs" that are compounded here into a regular voxel grid.

Voxel grid (all in R, mm): voxel ``ijk`` (integer indices, voxel centres) sits at

    ``R_p = origin_mm + directions · (spacing_mm ⊙ ijk)``

``directions`` (3, 3) has the unit grid axes in R as columns (identity by default: an
axis-aligned grid). ``data[i, j, k]`` is the voxel ``ijk`` (shape ``(n_i, n_j, n_k)``) — the
index order of NRRD/ITK/3D Slicer (``i`` fastest in the file).

Compounding (pixel-based methods, as PLUS's ``vtkPlusPasteSliceIntoVolume``):

* ``nearest``: every pixel inside the image sector adds its grey level to the voxel nearest its
  centre, with weight 1;
* ``trilinear``: every pixel splats into the 8 voxels around it with the trilinear weights.

A voxel's value is the weighted mean of what it received (mean compounding). Voxels that got
nothing (the gaps between diverging rotary slices: at 1° steps and 60 mm depth the slices are
~1.2 mm apart) are filled by normalised convolution over their 3x3x3 neighbourhood, repeated
``hole_fill_iterations`` times (only empty voxels change; a voxel farther than that from any
data stays empty, weight 0).

The reconstructor is incremental: :meth:`Reconstructor.add` pastes one frame (a few ms), and
:meth:`Reconstructor.volume` can be called at any time (live preview) without disturbing the
accumulators, so a scan reconstructs while it runs and a cancelled scan still has a volume.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from calib.transforms import check_pose, check_rotation

__all__ = [
    "Method",
    "Reconstructor",
    "SliceCalibration",
    "Volume",
    "VolumeGrid",
    "grid_for_sweep",
    "reconstruct",
    "sector_mask",
]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
Method = Literal["nearest", "trilinear"]


def _vec3(v: ArrayLike, name: str, positive: bool = False) -> FloatArray:
    a = np.array(v, dtype=np.float64).reshape(-1)
    if a.shape == (1,):
        a = np.repeat(a, 3)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be 3 finite numbers, got {v!r}")
    if positive and not np.all(a > 0.0):
        raise ValueError(f"{name} must be > 0, got {a.tolist()}")
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class SliceCalibration:
    """The probe calibration ``P_I G = [X x; 0 1] S`` (eq. 2) as reconstruction needs it.

    T_P_I: (4, 4) pose of the image frame I (mm, origin at the isocenter O) in P (``X``, ``x``);
    sx_mm_per_px, sy_mm_per_px: ``s_x``, ``s_y`` of the depth setting in use (mm/px);
    O_px: isocenter ``O = (O_u, O_v)`` px; mask: (H, W) bool, True on the pixels that are image
    data (the sector; rulers and text excluded), None = every pixel;
    calibration_id: provenance, copied into the volume's metadata.
    """

    T_P_I: FloatArray
    sx_mm_per_px: float
    sy_mm_per_px: float
    O_px: tuple[float, float]
    mask: BoolArray | None = None
    calibration_id: str = ""

    def __post_init__(self) -> None:
        T = check_pose(self.T_P_I, "T_P_I")
        T.setflags(write=False)
        object.__setattr__(self, "T_P_I", T)
        for name in ("sx_mm_per_px", "sy_mm_per_px"):
            v = float(getattr(self, name))
            if not (np.isfinite(v) and v > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
            object.__setattr__(self, name, v)
        O_ = np.asarray(self.O_px, dtype=np.float64)
        if O_.shape != (2,) or not np.all(np.isfinite(O_)):
            raise ValueError(f"O_px must be 2 finite numbers, got {self.O_px!r}")
        object.__setattr__(self, "O_px", (float(O_[0]), float(O_[1])))
        if self.mask is not None:
            m = np.array(self.mask, dtype=bool)
            if m.ndim != 2 or not m.any():
                raise ValueError(f"mask must be a non-empty 2-D bool array, got shape {m.shape}")
            m.setflags(write=False)
            object.__setattr__(self, "mask", m)

    def A_P_px(self) -> FloatArray:
        """(3, 3) affine ``[u, v, 1] px → P mm``: ``X · [s_x (u - O_u), s_y (v - O_v), 0] + x``."""
        X, x = self.T_P_I[:3, :3], self.T_P_I[:3, 3]
        Ou, Ov = self.O_px
        S = np.array([[self.sx_mm_per_px, 0.0, -self.sx_mm_per_px * Ou],
                      [0.0, self.sy_mm_per_px, -self.sy_mm_per_px * Ov],
                      [0.0, 0.0, 1.0]])
        M = np.column_stack([X[:, 0], X[:, 1], x])
        return np.asarray(M @ S, dtype=np.float64)

    def px_to_P(self, uv_px: ArrayLike) -> FloatArray:
        """Pixels (..., 2) → points (..., 3) in P, mm."""
        uv = np.asarray(uv_px, dtype=np.float64)
        A = self.A_P_px()
        return np.asarray(uv @ A[:, :2].T + A[:, 2], dtype=np.float64)


def sector_mask(shape_px: tuple[int, int], O_px: tuple[float, float], sx_mm_per_px: float,
                sy_mm_per_px: float, lateral_half_mm: float, depth_mm: float) -> BoolArray:
    """(H, W) mask of a linear array's field of view: ``|x_I| ≤ lateral_half_mm`` and
    ``0 ≤ y_I ≤ depth_mm`` with ``x_I = s_x (u - O_u)``, ``y_I = s_y (v - O_v)`` (mm)."""
    h, w = shape_px
    x = (np.arange(w) - O_px[0]) * sx_mm_per_px
    y = (np.arange(h) - O_px[1]) * sy_mm_per_px
    return np.asarray((np.abs(x)[None, :] <= lateral_half_mm)
                      & ((y >= 0.0) & (y <= depth_mm))[:, None])


@dataclass(frozen=True, eq=False)
class VolumeGrid:
    """A regular voxel grid in R: ``R_p = origin_mm + directions · (spacing_mm ⊙ ijk)``.

    shape: (n_i, n_j, n_k); spacing_mm: (3,) mm; origin_mm: (3,) centre of voxel (0, 0, 0) in R,
    mm; directions: (3, 3) rotation, column a = unit direction of index axis a in R.
    """

    shape: tuple[int, int, int]
    spacing_mm: FloatArray
    origin_mm: FloatArray
    directions: FloatArray = field(default_factory=lambda: np.eye(3))

    def __post_init__(self) -> None:
        if len(self.shape) != 3 or any(int(n) < 1 for n in self.shape):
            raise ValueError(f"grid shape must be 3 positive ints, got {self.shape!r}")
        object.__setattr__(self, "shape", tuple(int(n) for n in self.shape))
        object.__setattr__(self, "spacing_mm", _vec3(self.spacing_mm, "spacing_mm", True))
        object.__setattr__(self, "origin_mm", _vec3(self.origin_mm, "origin_mm"))
        D = check_rotation(self.directions, "directions")
        D.setflags(write=False)
        object.__setattr__(self, "directions", D)

    @property
    def T_R_ijk(self) -> FloatArray:
        """(4, 4) affine voxel index → R mm (``directions · diag(spacing)``, ``origin``)."""
        T = np.eye(4)
        T[:3, :3] = self.directions * self.spacing_mm[None, :]
        T[:3, 3] = self.origin_mm
        return T

    def voxel_to_R(self, ijk: ArrayLike) -> FloatArray:
        """Voxel indices (..., 3) (fractional allowed) → points (..., 3) in R, mm."""
        a = np.asarray(ijk, dtype=np.float64)
        return np.asarray((a * self.spacing_mm) @ self.directions.T + self.origin_mm)

    def R_to_voxel(self, p_R: ArrayLike) -> FloatArray:
        """Points (..., 3) in R, mm → fractional voxel indices (..., 3)."""
        p = np.asarray(p_R, dtype=np.float64)
        return np.asarray(((p - self.origin_mm) @ self.directions) / self.spacing_mm)

    @property
    def n_voxels(self) -> int:
        return int(np.prod(self.shape))


@dataclass(frozen=True, eq=False)
class Volume:
    """A reconstructed volume in the robot frame R.

    data: (n_i, n_j, n_k) uint8 or float32, ``data[i, j, k]`` = voxel ``ijk``;
    spacing_mm (3,), origin_mm (3,) (centre of voxel 0 in R), directions (3, 3) (columns: index
    axes in R) — see :class:`VolumeGrid`; weight: (n_i, n_j, n_k) float32 compounding weight
    (0 = no data) or None; metadata: provenance (calibration id, method, frame count, ...).
    """

    data: NDArray[np.generic]
    spacing_mm: FloatArray
    origin_mm: FloatArray
    directions: FloatArray = field(default_factory=lambda: np.eye(3))
    weight: NDArray[np.float32] | None = None
    metadata: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        d = np.asarray(self.data)
        if d.ndim != 3:
            raise ValueError(f"volume data must be 3-D, got shape {d.shape}")
        grid = VolumeGrid(d.shape, self.spacing_mm, self.origin_mm, self.directions)  # checks
        object.__setattr__(self, "data", d)
        object.__setattr__(self, "spacing_mm", grid.spacing_mm)
        object.__setattr__(self, "origin_mm", grid.origin_mm)
        object.__setattr__(self, "directions", grid.directions)
        if self.weight is not None and np.shape(self.weight) != d.shape:
            raise ValueError(f"weight shape {np.shape(self.weight)} != data shape {d.shape}")
        object.__setattr__(self, "metadata", MappingProxyType(dict(self.metadata)))

    @property
    def grid(self) -> VolumeGrid:
        return VolumeGrid(self.data.shape, self.spacing_mm, self.origin_mm, self.directions)

    @property
    def shape(self) -> tuple[int, int, int]:
        s = self.data.shape
        return (int(s[0]), int(s[1]), int(s[2]))

    @property
    def covered(self) -> BoolArray:
        """Voxels holding data (weight > 0); all True when no weight is stored."""
        if self.weight is None:
            return np.ones(self.shape, dtype=bool)
        return np.asarray(self.weight > 0.0)

    def voxel_to_R(self, ijk: ArrayLike) -> FloatArray:
        """Voxel indices (..., 3) → points (..., 3) in R, mm."""
        return self.grid.voxel_to_R(ijk)

    def R_to_voxel(self, p_R: ArrayLike) -> FloatArray:
        """Points (..., 3) in R, mm → fractional voxel indices (..., 3)."""
        return self.grid.R_to_voxel(p_R)


def _frame_corners_px(calibration: SliceCalibration, shape_px: tuple[int, int]) -> FloatArray:
    if calibration.mask is not None:
        vs, us = np.nonzero(calibration.mask)
        u0, u1, v0, v1 = us.min(), us.max(), vs.min(), vs.max()
    else:
        u0, v0, u1, v1 = 0, 0, shape_px[1] - 1, shape_px[0] - 1
    return np.array([[u0, v0], [u1, v0], [u0, v1], [u1, v1]], dtype=np.float64)


def grid_for_sweep(poses_T_R_P: Sequence[ArrayLike] | ArrayLike, calibration: SliceCalibration,
                   shape_px: tuple[int, int] | None = None, spacing_mm: float = 0.5,
                   margin_mm: float = 1.0, directions: ArrayLike | None = None) -> VolumeGrid:
    """The voxel grid bounding every frame of a sweep (planned or acquired poses).

    poses_T_R_P: (n, 4, 4) ``F(θ_i)``; the corners of the image sector (``calibration.mask``'s
    bounding box, else the whole ``shape_px`` frame) are mapped to R for each pose and the grid
    covers their bounds plus ``margin_mm``. For a rotary scan sample the poses at least every
    few degrees (the arc between samples bulges by ``r (1 - cos(Δ/2))``, < 0.02 mm at 2° and
    r = 70 mm). ``directions``: grid axes in R (default identity).
    """
    T_all = np.asarray(poses_T_R_P, dtype=np.float64).reshape(-1, 4, 4)
    if T_all.shape[0] == 0:
        raise ValueError("grid_for_sweep needs at least one pose")
    if shape_px is None and calibration.mask is None:
        raise ValueError("grid_for_sweep needs shape_px when the calibration has no mask")
    shp = shape_px if shape_px is not None else calibration.mask.shape  # type: ignore[union-attr]
    D = np.eye(3) if directions is None else check_rotation(directions, "directions")
    sp = float(spacing_mm)
    if not (np.isfinite(sp) and sp > 0.0):
        raise ValueError(f"spacing_mm must be finite and > 0, got {spacing_mm!r}")
    corners_P = calibration.px_to_P(_frame_corners_px(calibration, (int(shp[0]), int(shp[1]))))
    pts = []
    for i, T in enumerate(T_all):
        Ti = check_pose(T, f"poses_T_R_P[{i}]")
        pts.append(corners_P @ Ti[:3, :3].T + Ti[:3, 3])
    local = np.concatenate(pts) @ D  # coordinates along the grid axes
    lo = local.min(axis=0) - margin_mm
    hi = local.max(axis=0) + margin_mm
    n = np.maximum(np.ceil((hi - lo) / sp).astype(int) + 1, 1)
    return VolumeGrid((int(n[0]), int(n[1]), int(n[2])), np.full(3, sp), D @ lo, D)


class Reconstructor:
    """Incremental pixel-based compounding into a :class:`VolumeGrid` (see module docstring).

    ``add(frame, T_R_P)`` pastes one (H, W) uint8 frame acquired at pose ``T_R_P = F(θ)``;
    ``volume()`` returns the current weighted-mean volume with holes filled. Accumulators are
    float32 (value·weight and weight), 8 bytes per voxel.
    """

    def __init__(self, grid: VolumeGrid, calibration: SliceCalibration,
                 method: Method = "nearest") -> None:
        if method not in ("nearest", "trilinear"):
            raise ValueError(f"method must be 'nearest' or 'trilinear', got {method!r}")
        self.grid = grid
        self.calibration = calibration
        self.method: Method = method
        self._sum = np.zeros(grid.n_voxels, dtype=np.float32)
        self._wsum = np.zeros(grid.n_voxels, dtype=np.float32)
        self._T_ijk_R = np.linalg.inv(grid.T_R_ijk)
        self._A_P_px = calibration.A_P_px()
        self._shape_px: tuple[int, int] | None = None
        self._pix: NDArray[np.intp] | None = None  # flat indices of the sector pixels
        self._uv1: NDArray[np.float32] | None = None  # (3, M) u, v, 1 of those pixels
        self.n_frames = 0
        self.n_pixels_inside = 0
        self.n_pixels_outside = 0

    def _pixels(self, shape_px: tuple[int, int]) -> tuple[NDArray[np.intp], NDArray[np.float32]]:
        if self._shape_px != shape_px:
            m = self.calibration.mask
            if m is not None and m.shape != shape_px:
                raise ValueError(f"frame shape {shape_px} != calibration mask shape {m.shape}")
            if m is None:
                m = np.ones(shape_px, dtype=bool)
            vs, us = np.nonzero(m)
            self._pix = np.ravel_multi_index((vs, us), shape_px)
            self._uv1 = np.stack([us, vs, np.ones_like(us)]).astype(np.float32)
            self._shape_px = shape_px
        if self._pix is None or self._uv1 is None:  # set just above
            raise RuntimeError("reconstruct: the pixel grid was not built")
        return self._pix, self._uv1

    def add(self, frame: ArrayLike, T_R_P: ArrayLike) -> int:
        """Paste one frame (H, W) acquired at ``T_R_P`` (4x4, mm). Returns the pixels that
        landed in the grid (pixels outside it are counted in ``n_pixels_outside``)."""
        img = np.asarray(frame)
        if img.ndim != 2:
            raise ValueError(f"frame must be 2-D (H, W), got shape {img.shape}")
        T = check_pose(T_R_P, "T_R_P")
        pix, uv1 = self._pixels((int(img.shape[0]), int(img.shape[1])))
        vals = img.reshape(-1)[pix].astype(np.float32)
        # ijk = T_ijk_R · F(θ) · G · [u, v, 1]  (continuous voxel coordinates)
        A = self._T_ijk_R[:3, :3] @ T[:3, :3] @ self._A_P_px
        A[:, 2] += self._T_ijk_R[:3, :3] @ T[:3, 3] + self._T_ijk_R[:3, 3]
        ijk = A.astype(np.float32) @ uv1
        if self.method == "nearest":
            inside = self._splat_nearest(ijk, vals)
        else:
            inside = self._splat_trilinear(ijk, vals)
        self.n_frames += 1
        self.n_pixels_inside += inside
        self.n_pixels_outside += int(vals.size) - inside
        return inside

    def _accumulate(self, lin: NDArray[np.intp], vals: NDArray[np.float32],
                    w: NDArray[np.float32] | None) -> None:
        # np.add.at (unbuffered, duplicates accumulate) touches only the M voxels hit; numpy >= 2
        # has a fast path for 1-D float32, ~1.5 ms per 2e5 pixels on one core.
        if w is None:
            np.add.at(self._wsum, lin, np.float32(1.0))
            np.add.at(self._sum, lin, vals)
        else:
            np.add.at(self._wsum, lin, w)
            np.add.at(self._sum, lin, vals * w)

    def _splat_nearest(self, ijk: NDArray[np.float32], vals: NDArray[np.float32]) -> int:
        n = self.grid.shape
        idx = np.rint(ijk).astype(np.intp)
        ok = ((idx[0] >= 0) & (idx[0] < n[0]) & (idx[1] >= 0) & (idx[1] < n[1])
              & (idx[2] >= 0) & (idx[2] < n[2]))
        idx = idx[:, ok]
        lin = (idx[0] * n[1] + idx[1]) * n[2] + idx[2]
        self._accumulate(lin, vals[ok], None)
        return int(lin.size)

    def _splat_trilinear(self, ijk: NDArray[np.float32], vals: NDArray[np.float32]) -> int:
        # Pixels whose 8 neighbours are all in the grid (the grid's margin makes that all of
        # a planned sweep); corner c = base + (di, dj, dk) has weight Π (f or 1 - f).
        n = self.grid.shape
        base = np.floor(ijk)
        b = base.astype(np.intp)
        ok = ((b[0] >= 0) & (b[0] < n[0] - 1) & (b[1] >= 0) & (b[1] < n[1] - 1)
              & (b[2] >= 0) & (b[2] < n[2] - 1))
        f = (ijk - base)[:, ok]
        b = b[:, ok]
        v = vals[ok]
        lin0 = (b[0] * n[1] + b[1]) * n[2] + b[2]
        g = 1.0 - f
        for di in (0, 1):
            wi = f[0] if di else g[0]
            for dj in (0, 1):
                wj = wi * (f[1] if dj else g[1])
                for dk in (0, 1):
                    w = wj * (f[2] if dk else g[2])
                    self._accumulate(lin0 + ((di * n[1] + dj) * n[2] + dk), v, w)
        return int(v.size)

    def coverage(self) -> BoolArray:
        """(n_i, n_j, n_k) voxels that received data so far (before hole filling)."""
        return np.asarray(self._wsum.reshape(self.grid.shape) > 0.0)

    def volume(self, hole_fill_iterations: int = 2, dtype: type[np.generic] = np.uint8,
               metadata: Mapping[str, str] | None = None) -> Volume:
        """The weighted-mean volume so far (uint8 rounded, or float32), holes filled.

        hole_fill_iterations: passes of 3x3x3 normalised convolution over empty voxels (0 = no
        filling). The returned ``weight`` is the compounding weight, with filled voxels given
        the (smaller) neighbourhood-mean weight so that ``covered`` includes them.
        """
        if dtype not in (np.uint8, np.float32):
            raise ValueError(f"dtype must be numpy.uint8 or numpy.float32, got {dtype!r}")
        shape = self.grid.shape
        s = self._sum.reshape(shape).copy()
        w = self._wsum.reshape(shape).copy()
        for _ in range(int(hole_fill_iterations)):
            empty = w <= 0.0
            if not empty.any():
                break
            ws = ndimage.uniform_filter(w, size=3, mode="constant")
            ss = ndimage.uniform_filter(s, size=3, mode="constant")
            fill = empty & (ws > 0.0)
            if not fill.any():
                break
            # normalised convolution: mean value of the neighbours, with their mean weight
            s[fill] = ss[fill]
            w[fill] = ws[fill]
        mean = np.zeros(shape, dtype=np.float32)
        np.divide(s, w, out=mean, where=w > 0.0)
        data: NDArray[np.generic] = (np.clip(np.rint(mean), 0, 255).astype(np.uint8)
                                     if dtype is np.uint8 else mean)
        md = {
            "calibration_id": self.calibration.calibration_id,
            "method": self.method,
            "frames": str(self.n_frames),
            "hole_fill_iterations": str(int(hole_fill_iterations)),
            "frame": "R",
        }
        if metadata:
            md.update(metadata)
        return Volume(data, self.grid.spacing_mm, self.grid.origin_mm, self.grid.directions,
                      w.astype(np.float32), md)


def reconstruct(frames: Sequence[ArrayLike], poses_T_R_P: Sequence[ArrayLike],
                calibration: SliceCalibration, spacing_mm: float = 0.5,
                method: Method = "nearest", hole_fill_iterations: int = 2,
                grid: VolumeGrid | None = None, dtype: type[np.generic] = np.uint8) -> Volume:
    """Reconstruct frames (n of (H, W) uint8) at poses (n of 4x4 ``T_R_P``) into a volume in R
    on the grid of their swept bounds (or ``grid``); see :class:`Reconstructor`."""
    if len(frames) != len(poses_T_R_P):
        raise ValueError(f"{len(frames)} frames but {len(poses_T_R_P)} poses")
    if len(frames) == 0:
        raise ValueError("reconstruct needs at least one frame")
    shp = np.asarray(frames[0]).shape
    g = grid or grid_for_sweep(poses_T_R_P, calibration, (int(shp[0]), int(shp[1])), spacing_mm)
    rec = Reconstructor(g, calibration, method)
    for f, T in zip(frames, poses_T_R_P, strict=True):
        rec.add(f, T)
    return rec.volume(hole_fill_iterations, dtype)
