"""Pure geometry of the workstation's views: the needle guide projected on the live image, the
orthogonal slices of a reconstructed volume and clicks on them (numpy only, no I/O).

Frames and symbols as in DESIGN.md: the probe calibration ``T_P_I`` with scales ``(s_x, s_y)``
mm/px and isocenter ``O`` px maps a pixel ``(u, v)`` to ``I`` as ``x_I = s_x (u − O_u)``,
``y_I = s_y (v − O_v)``, ``z_I = 0`` (the paper's ``G = [X x; 0 1] S``). The needle guide
``(P_g, P_q)`` is the line ``P_q + s·P_g`` in P, ``s`` mm from the calibration needle's fully
inserted point (``s = −ℓ`` at the hub stop).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

Axis = Literal["i", "j", "k"]
AXES: tuple[Axis, ...] = ("i", "j", "k")


def _scales_at(probe: dict[str, Any], depth_mm: float) -> tuple[float, float] | None:
    for key, value in probe.get("scales_mm_per_px", {}).items():
        if math.isclose(float(key), float(depth_mm), abs_tol=1e-6):
            return float(value[0]), float(value[1])
    return None


def guide_overlay(probe: dict[str, Any], needle: dict[str, Any], depth_mm: float,
                  step_mm: float = 2.0, beyond_mm: float = 20.0) -> dict[str, Any] | None:
    """The guide's line in the image at ``depth_mm``: points ``[u, v, s, z]`` (px, px, mm along
    the line, mm out of the image plane) from the hub stop (``s = −ℓ``) to ``beyond_mm`` past the
    full insertion point, and the depth mark ``ℓ + s`` the browser labels. None when the probe
    calibration has no scales for that depth."""
    scales = _scales_at(probe, depth_mm)
    if scales is None:
        return None
    sx, sy = scales
    T_P_I = np.asarray(probe["T_P_I"], dtype=np.float64)
    Ou, Ov = (float(x) for x in probe["isocenter_px"])
    g = np.asarray(needle["g_P"], dtype=np.float64)
    g = g / np.linalg.norm(g)
    q = np.asarray(needle["q_P_mm"], dtype=np.float64)
    length = float(needle.get("needle_length_mm", 200.0))
    s = np.arange(-length, beyond_mm + 1e-9, step_mm)
    p_P = q[None, :] + s[:, None] * g[None, :]
    R, t = T_P_I[:3, :3], T_P_I[:3, 3]
    p_I = (p_P - t[None, :]) @ R  # R^T (p - t) for each row
    u = Ou + p_I[:, 0] / sx
    v = Ov + p_I[:, 1] / sy
    pts = np.column_stack([u, v, s, p_I[:, 2]])
    return {"depth_mm": float(depth_mm), "needle_length_mm": length,
            "points": [[round(float(x), 3) for x in row] for row in pts]}


def calibration_summary(probe_doc: dict[str, Any] | None,
                        needle_doc: dict[str, Any] | None) -> dict[str, Any]:
    """What the calibration panel shows: ids, residuals and one-sigma uncertainties."""
    out: dict[str, Any] = {"probe": None, "needle": None, "guide": []}
    if probe_doc is not None:
        r = probe_doc["result"]
        out["probe"] = {
            "id": probe_doc["id"],
            "residual_rms_mm": r.get("residual_rms_mm"),
            "std_devs": r.get("std_devs", {}),
            "isocenter_px": r.get("isocenter_px"),
            "scales_mm_per_px": r.get("scales_mm_per_px", {}),
            "offset_mm": [row[3] for row in r["T_P_I"][:3]],
            "observable": (r.get("observability") or {}).get("observable"),
            "created": probe_doc.get("created"),
        }
    if needle_doc is not None:
        r = needle_doc["result"]
        cov = np.asarray(r.get("cov_q_P_mm2", np.zeros((3, 3))), dtype=np.float64)
        out["needle"] = {
            "id": needle_doc["id"],
            "g_P": r["g_P"],
            "q_P_mm": r["q_P_mm"],
            "q_std_mm": [math.sqrt(max(float(c), 0.0)) for c in np.diag(cov)],
            "g_angle_std_deg": math.degrees(float(r.get("g_angle_std_rad", 0.0))),
            "residual_rms_mm": r.get("residual_rms_mm"),
            "stylet_length_mm": r.get("stylet_length_mm"),
            "needle_length_mm": r.get("needle_length_mm"),
        }
    if probe_doc is not None and needle_doc is not None:
        for depth in probe_doc["result"].get("scales_mm_per_px", {}):
            ov = guide_overlay(probe_doc["result"], needle_doc["result"], float(depth))
            if ov is not None:
                out["guide"].append(ov)
    return out


@dataclass(frozen=True, eq=False)
class VolumeView:
    """A reconstructed volume's voxels (``data[i, j, k]``) and its grid in R.

    Slices are shown with rows going down the screen: slice ``k`` (fixed k) has columns i and
    rows j; slices ``j`` and ``i`` have columns i (resp. j) and rows k counted from the top,
    so that +z of R (towards S) points up.
    """

    name: str
    data: NDArray[Any]
    spacing_mm: tuple[float, float, float]
    origin_mm: tuple[float, float, float]
    directions: NDArray[np.float64]

    @property
    def shape(self) -> tuple[int, int, int]:
        s = self.data.shape
        return int(s[0]), int(s[1]), int(s[2])

    def centre(self) -> list[int]:
        return [n // 2 for n in self.shape]

    def clamp(self, index: list[int] | tuple[int, int, int]) -> list[int]:
        return [int(min(max(int(x), 0), n - 1)) for x, n in zip(index, self.shape, strict=True)]

    def slice(self, axis: Axis, index: list[int]) -> NDArray[np.uint8]:
        """The 2-D image of one orthogonal slice through ``index`` (uint8, rows x cols)."""
        i, j, k = self.clamp(index)
        d = self.data
        if axis == "k":
            img = d[:, :, k].T
        elif axis == "j":
            img = d[:, j, :].T[::-1, :]
        elif axis == "i":
            img = d[i, :, :].T[::-1, :]
        else:
            raise ValueError(f"axis must be i, j or k, got {axis!r}")
        return _to_uint8(np.ascontiguousarray(img))

    def click_to_voxel(self, axis: Axis, u: float, v: float, index: list[int]) -> list[int]:
        """The voxel under slice pixel ``(u, v)`` (column, row) of slice ``axis`` at ``index``."""
        ni, nj, nk = self.shape
        cur = self.clamp(index)
        col, row = round(float(u)), round(float(v))
        if axis == "k":
            out = [col, row, cur[2]]
        elif axis == "j":
            out = [col, cur[1], nk - 1 - row]
        elif axis == "i":
            out = [cur[0], col, nk - 1 - row]
        else:
            raise ValueError(f"axis must be i, j or k, got {axis!r}")
        if not all(0 <= x < n for x, n in zip(out, (ni, nj, nk), strict=True)):
            raise ValueError(f"pixel ({u:.1f}, {v:.1f}) of slice {axis} is outside the volume")
        return out

    def voxel_to_R(self, ijk: list[int] | list[float]) -> list[float]:
        p = (np.asarray(self.origin_mm) + self.directions @ (np.asarray(ijk, dtype=np.float64)
                                                              * np.asarray(self.spacing_mm)))
        return [float(x) for x in p]

    def slice_pixel(self, axis: Axis, ijk: list[int]) -> tuple[int, int]:
        """Where voxel ``ijk`` is drawn on slice ``axis`` (column, row): the inverse of
        :meth:`click_to_voxel` for the voxels of that slice."""
        nk = self.shape[2]
        i, j, k = ijk
        if axis == "k":
            return i, j
        if axis == "j":
            return i, nk - 1 - k
        return j, nk - 1 - k


def _to_uint8(img: NDArray[Any]) -> NDArray[np.uint8]:
    if img.dtype == np.uint8:
        return img
    a = img.astype(np.float64)
    hi = float(np.nanmax(a)) if a.size else 0.0
    if not math.isfinite(hi) or hi <= 0:
        return np.zeros(img.shape, dtype=np.uint8)
    return np.clip(a / hi * 255.0, 0, 255).astype(np.uint8)
