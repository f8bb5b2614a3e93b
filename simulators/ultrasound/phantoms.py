"""Phantoms of the papers, each with its pose in the world/tank frame W as ground truth.

Every phantom adds its echo to a render context: ``scatter`` (amplitude of diffuse scatterers,
fully speckled) and ``structure`` (amplitude of coherent reflectors, partly speckled).  Geometry
is evaluated exactly at the pixel centres, mapped to W by ``T_W_I`` and the per-depth scales:

    W_p(u, v, z) = T_W_I · ((u - O_u) s_x, (v - O_v) s_y, z)

over the elevation z of the beam slab (Gaussian beam profile of FWHM t(y), Kim 2013 III-A: the
imaged line gets wider and dimmer as the incidence angle grows; Vitrani: the thick beam makes the
instrument a blob).  Each phantom also reports what the image should show (``truth``).

Phantoms: the plane rig in a water tank (Kim III-A), the 3x3 string grid (six 0.36 mm strings in
two crossing layers, 20 mm spacing, Kim IV-A), a gelatin block with six inclusions and implanted
markers (Kim IV-B/C), the 25 mm stylet segment (Kim III-B), and the 3 mm instrument rod crossing a
fixed probe's plane (Vitrani IV-A).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import cv2
import numpy as np
from numpy.typing import NDArray

from calib.sound_speed import check_speed_of_sound, depth_scale
from simulators.ultrasound.probe import DepthSetting, ProbeModel, check_pose, make_pose


@dataclass(frozen=True)
class BeamModel:
    """Resolution of the imaging system (mm).

    sigma_lateral_mm / sigma_axial_mm: Gaussian PSF in the image plane along x_I / y_I.
    elevation_fwhm_mm(y) = focus_fwhm_mm + fwhm_growth_per_mm * |y - focus_depth_mm|: beam
    (slice) thickness t; a structure within about ±t/2 of the plane appears, blurred.
    reflector_speckle: fraction of a coherent reflector's echo modulated by speckle.

    The PSF is fitted to PLUS Toolkit's real TRUS recordings (simulators/ultrasound/realism.py,
    tests/test_sim_realism.py): a wire in water shows 1.9 x 1.6 mm (lateral x axial, above half
    height, saturated) on the N-wire recordings and the prostate phantom's speckle grain is
    1.6-2.2 mm x 1.1-2.8 mm; sigmas of 0.7 and 0.5 mm give 2.2 x 1.4 mm wires and a
    1.4 x 1.0 mm grain.  (The first simulator had 0.45 and 0.2 mm: a PSF twice as sharp as
    any of these probes, and plane echoes thinner than a real scanner shows.)
    """

    sigma_lateral_mm: float = 0.7
    sigma_axial_mm: float = 0.5
    focus_fwhm_mm: float = 2.5
    focus_depth_mm: float = 30.0
    fwhm_growth_per_mm: float = 0.05
    reflector_speckle: float = 0.5

    def sigma_elevation_mm(self, y_mm: NDArray[np.float64] | float) -> NDArray[np.float64]:
        """Gaussian sigma of the elevation beam profile at depth y (mm)."""
        y = np.asarray(y_mm, dtype=np.float64)
        fwhm = self.focus_fwhm_mm + self.fwhm_growth_per_mm * np.abs(y - self.focus_depth_mm)
        return fwhm / 2.3548200450309493


@dataclass
class RenderContext:
    """Per-frame state shared by the phantoms (arrays are H x W float32).

    x_mm, y_mm: true position of each column and row in I (mm): the row's displayed depth
    times depth_scale (c_medium / c_scanner); to_px maps a true position to where it is drawn.
    """

    probe: ProbeModel
    setting: DepthSetting
    beam: BeamModel
    T_W_I: NDArray[np.float64]
    x_mm: NDArray[np.float64]
    y_mm: NDArray[np.float64]
    scatter: NDArray[np.float32]
    structure: NDArray[np.float32]
    depth_scale: float = 1.0

    @property
    def T_I_W(self) -> NDArray[np.float64]:
        return np.asarray(np.linalg.inv(self.T_W_I), dtype=np.float64)

    def to_px(self, p_I: NDArray[np.float64]) -> NDArray[np.float64]:
        """Where a point at true position p_I (mm) is drawn: its depth over depth_scale."""
        p = np.array(p_I, dtype=np.float64)
        p[..., 1] /= self.depth_scale
        return self.probe.image_mm_to_px(p, self.setting.depth_mm)

    def in_view(self, uv: NDArray[np.float64]) -> bool:
        h, w = self.scatter.shape
        half = 0.5 * self.probe.array_length_mm
        x = (uv[0] - self.probe.isocenter_px[0]) * self.setting.sx_mm_per_px
        y = (uv[1] - self.probe.isocenter_px[1]) * self.setting.sy_mm_per_px
        return bool(0 <= uv[0] <= w - 1 and 0 <= uv[1] <= h - 1 and abs(x) <= half
                    and 0.0 <= y <= self.setting.depth_mm)


@dataclass(frozen=True)
class TrueLine:
    """Intersection of a plane with the image plane z_I = 0, in px.

    point_px: the line's point nearest the frame centre; direction_px: unit, u >= 0;
    incidence_rad: angle between the beam (y_I) and the plane normal.
    """

    name: str
    point_px: tuple[float, float]
    direction_px: tuple[float, float]
    incidence_rad: float
    in_view: bool


@dataclass(frozen=True)
class TrueBlob:
    """A compact object's cross-section with the image plane z_I = 0, in px.

    centre_px: where the object's axis (or centre) meets z_I = 0 (Vitrani's point M);
    semi_axes_px / angle_rad: the cross-section ellipse in mm divided by the scales
    (major axis first, angle from +u toward +v), approximate for non-square pixels.
    """

    name: str
    kind: str
    centre_px: tuple[float, float]
    semi_axes_mm: tuple[float, float]
    in_view: bool


@dataclass(frozen=True)
class TrueSegment:
    """A segment's part inside the beam slab, projected onto the image, px."""

    name: str
    p0_px: tuple[float, float]
    p1_px: tuple[float, float]
    in_view: bool


Feature = TrueLine | TrueBlob | TrueSegment


class Phantom(Protocol):
    @property
    def name(self) -> str: ...

    def render(self, ctx: RenderContext) -> None: ...

    def truth(self, ctx: RenderContext) -> list[Feature]: ...


def _t3(v: NDArray[np.float64] | tuple[float, ...]) -> tuple[float, float, float]:
    a = np.asarray(v, dtype=np.float64).reshape(3)
    return (float(a[0]), float(a[1]), float(a[2]))


def _unit(v: NDArray[np.float64] | tuple[float, ...]) -> NDArray[np.float64]:
    a = np.asarray(v, dtype=np.float64)
    n = float(np.linalg.norm(a))
    if not np.isfinite(n) or n == 0.0:
        raise ValueError(f"cannot normalise vector {a!r}")
    return a / n


def _separable(ctx: RenderContext, c: float, gx: float, gy: float) -> NDArray[np.float32]:
    """Field c + gx * x_mm[u] + gy * y_mm[v] on the pixel grid (an affine function of I_p)."""
    col = (gx * ctx.x_mm).astype(np.float32)
    row = (c + gy * ctx.y_mm).astype(np.float32)
    return row[:, None] + col[None, :]


@dataclass(frozen=True)
class PlaneRig:
    """A thin plane (roughened 0.53 mm plastic sheet) in the water tank (Kim III-A).

    point_W / normal_W: a point on the sheet and its normal (mm, unit); half_size_mm: the sheet
    is a square of side 2 * half_size_mm centred at point_W.  Reflection amplitude versus the
    incidence angle θ (beam to normal): specular_amp·exp(-(θ/specular_width)^2) + diffuse_amp·cos θ
    — bright at normal incidence, mostly gone by 20°, the paper's limit.
    """

    point_W: tuple[float, float, float] = (0.0, 0.0, 0.0)
    normal_W: tuple[float, float, float] = (0.0, 0.0, 1.0)
    half_size_mm: float = 100.0
    thickness_mm: float = 0.53
    specular_amp: float = 1.0
    specular_width_rad: float = float(np.deg2rad(9.0))
    diffuse_amp: float = 0.05
    reverberations: int = 2
    reverb_gain: float = 0.2
    name: str = "plane"

    def _geometry(self, ctx: RenderContext) -> tuple[NDArray[np.float64], float, float]:
        n = _unit(self.normal_W)
        R = ctx.T_W_I[:3, :3]
        n_I = R.T @ n
        d0 = float(n @ (ctx.T_W_I[:3, 3] - np.asarray(self.point_W)))
        cos_inc = min(abs(float(n_I[1])), 1.0)
        return n_I, d0, float(np.arccos(cos_inc))

    def amplitude(self, incidence_rad: float) -> float:
        return float(self.specular_amp * np.exp(-(incidence_rad / self.specular_width_rad) ** 2)
                     + self.diffuse_amp * np.cos(incidence_rad))

    def render(self, ctx: RenderContext) -> None:
        n_I, d0, inc = self._geometry(ctx)
        b = ctx.beam
        sig_el = b.sigma_elevation_mm(ctx.y_mm)
        var = ((n_I[0] * b.sigma_lateral_mm) ** 2 + (n_I[1] * b.sigma_axial_mm) ** 2
               + (n_I[2] * sig_el) ** 2 + self.thickness_mm**2 / 12.0)
        sig = np.sqrt(var)
        sig_ref = float(np.hypot(b.sigma_axial_mm, self.thickness_mm / np.sqrt(12.0)))
        peak = self.amplitude(inc) * np.sqrt(sig_ref / sig)  # wider and dimmer (Kim III-A)
        amp = 1.0
        for n_rev in range(1, self.reverberations + 2):
            # The n-th echo along a beam line (x fixed) is drawn at n times the sheet's depth,
            # as thick along the beam as the first (one pulse) and n times as tilted.
            d = _separable(ctx, n_rev * d0, n_rev * float(n_I[0]), float(n_I[1]))
            self._draw(ctx, d, var, sig, amp * peak)
            amp *= self.reverb_gain

    def _draw(self, ctx: RenderContext, d: NDArray[np.float32], var: NDArray[np.float64],
              sig: NDArray[np.float64], peak: NDArray[np.float64]) -> None:
        """Add exp(-d²/2σ²)·peak over the rows where the sheet's distance d can be < 5 σ."""
        dmin_row = np.abs(d).min(axis=1)
        rows = np.flatnonzero(dmin_row < 5.0 * sig)
        if rows.size == 0:
            return
        r0, r1 = int(rows[0]), int(rows[-1]) + 1
        dd = d[r0:r1]
        k = (-0.5 / var[r0:r1]).astype(np.float32)[:, None]
        e = np.asarray(cv2.exp(dd * dd * k), dtype=np.float32)
        e *= peak[r0:r1].astype(np.float32)[:, None]
        if self.half_size_mm < 1e4:
            # Finite sheet: in-plane coordinates of the pixel's point on the sheet.
            n = _unit(self.normal_W)
            t1 = _unit(np.cross(n, (1.0, 0.0, 0.0)) if abs(n[0]) < 0.9
                       else np.cross(n, (0.0, 1.0, 0.0)))
            t2 = np.cross(n, t1)
            R, o = ctx.T_W_I[:3, :3], ctx.T_W_I[:3, 3] - np.asarray(self.point_W)
            for t in (t1, t2):
                a = R.T @ t
                s = _separable(ctx, float(t @ o), float(a[0]), float(a[1]))[r0:r1]
                e[np.abs(s) > self.half_size_mm] = 0.0
        ctx.structure[r0:r1] += e

    def truth(self, ctx: RenderContext) -> list[Feature]:
        n_I, d0, inc = self._geometry(ctx)
        # True depth of a row: its displayed depth times depth_scale.
        sx, sy = ctx.setting.sx_mm_per_px, ctx.setting.sy_mm_per_px * ctx.depth_scale
        Ou, Ov = ctx.probe.isocenter_px
        # n_x sx (u - O_u) + n_y sy (v - O_v) + d0 = 0
        a, bb = n_I[0] * sx, n_I[1] * sy
        nrm = float(np.hypot(a, bb))
        if nrm < 1e-9:
            return [TrueLine(self.name, (np.nan, np.nan), (np.nan, np.nan), inc, False)]
        nu, nv = a / nrm, bb / nrm
        c = (d0 - a * Ou - bb * Ov) / nrm  # nu u + nv v + c = 0
        h, w = ctx.scatter.shape
        cu, cv = (w - 1) / 2.0, (h - 1) / 2.0
        s = nu * cu + nv * cv + c
        pu, pv = cu - s * nu, cv - s * nv
        du, dv = nv, -nu
        if du < 0 or (du == 0 and dv < 0):
            du, dv = -du, -dv
        # In view if some point of the line lies in the field of view.
        ts = np.linspace(-1000.0, 1000.0, 2001)
        vis = any(ctx.in_view(np.array([pu + t * du, pv + t * dv])) for t in ts[::10])
        return [TrueLine(self.name, (float(pu), float(pv)), (float(du), float(dv)), inc, vis)]


def _elevation_samples(sigma: float, n: int = 7) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    z = np.linspace(-2.0, 2.0, n) * sigma
    w = np.exp(-0.5 * (z / sigma) ** 2)
    return z, w / w.sum()


def _render_tube(ctx: RenderContext, p0_I: NDArray[np.float64], p1_I: NDArray[np.float64],
                 radius_mm: float, amplitude: float, target: str = "structure") -> bool:
    """Add a solid cylinder (axis p0→p1 in I, mm) seen through the thick beam.  True if seen."""
    k = p1_I - p0_I
    length = float(np.linalg.norm(k))
    k = k / length
    mid_y = float(np.clip(0.5 * (p0_I[1] + p1_I[1]), 0.0, ctx.setting.depth_mm))
    sig_el = float(ctx.beam.sigma_elevation_mm(mid_y))
    zs, ws = _elevation_samples(sig_el)
    zmax = 2.0 * sig_el + radius_mm
    # Clip the axis to the slab |z| <= zmax.
    t_lo, t_hi = 0.0, length
    if abs(k[2]) > 1e-12:
        ta, tb = sorted(((-zmax - p0_I[2]) / k[2], (zmax - p0_I[2]) / k[2]))
        t_lo, t_hi = max(t_lo, ta), min(t_hi, tb)
    elif abs(p0_I[2]) > zmax:
        return False
    if t_lo >= t_hi:
        return False
    a, b = p0_I + t_lo * k, p0_I + t_hi * k
    margin = radius_mm + 3.0 * max(ctx.beam.sigma_lateral_mm, ctx.beam.sigma_axial_mm) + 0.5
    sx, sy = ctx.setting.sx_mm_per_px, ctx.setting.sy_mm_per_px
    uv = ctx.to_px(np.stack([a, b]))
    h, w = ctx.scatter.shape
    u0 = int(np.floor(uv[:, 0].min() - margin / sx))
    u1 = int(np.ceil(uv[:, 0].max() + margin / sx)) + 1
    v0 = int(np.floor(uv[:, 1].min() - margin / sy))
    v1 = int(np.ceil(uv[:, 1].max() + margin / sy)) + 1
    u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, w), min(v1, h)
    if u0 >= u1 or v0 >= v1:
        return False
    X = ctx.x_mm[u0:u1][None, :] - p0_I[0]
    Y = ctx.y_mm[v0:v1][:, None] - p0_I[1]
    soft = 0.5 * min(sx, sy)
    acc = np.zeros((v1 - v0, u1 - u0))
    base = X * k[0] + Y * k[1]
    r2_xy = X * X + Y * Y
    for z, wz in zip(zs, ws, strict=True):
        Z = z - p0_I[2]
        t = np.clip(base + Z * k[2], 0.0, length)
        d2 = r2_xy + Z * Z - 2.0 * t * (base + Z * k[2]) + t * t
        d = np.sqrt(np.maximum(d2, 0.0))
        acc += wz * np.exp(-0.5 * (np.maximum(d - radius_mm, 0.0) / soft) ** 2)
    patch = cv2.GaussianBlur(acc.astype(np.float32), (0, 0),
                             sigmaX=ctx.beam.sigma_lateral_mm / sx,
                             sigmaY=ctx.beam.sigma_axial_mm / sy)
    getattr(ctx, target)[v0:v1, u0:u1] += amplitude * patch
    return True


def _axis_crossing(p0_I: NDArray[np.float64], p1_I: NDArray[np.float64]) -> NDArray[
        np.float64] | None:
    """Point where segment p0→p1 meets z_I = 0, or None."""
    dz = p1_I[2] - p0_I[2]
    if abs(dz) < 1e-12:
        return None
    t = -p0_I[2] / dz
    if not 0.0 <= t <= 1.0:
        return None
    return p0_I + t * (p1_I - p0_I)


@dataclass(frozen=True)
class Tube:
    """A straight solid cylinder: string, stylet, implant marker or instrument rod.

    p0_W, p1_W: axis end points (mm, W); radius_mm; amplitude: echo amplitude.
    kind: "string" | "marker" | "stylet" | "rod" (what the truth calls it).
    """

    p0_W: tuple[float, float, float]
    p1_W: tuple[float, float, float]
    radius_mm: float
    amplitude: float
    kind: str = "rod"
    name: str = "rod"

    def _ends_I(self, ctx: RenderContext) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        T = ctx.T_I_W
        p0 = T[:3, :3] @ np.asarray(self.p0_W) + T[:3, 3]
        p1 = T[:3, :3] @ np.asarray(self.p1_W) + T[:3, 3]
        return p0, p1

    def render(self, ctx: RenderContext) -> None:
        p0, p1 = self._ends_I(ctx)
        _render_tube(ctx, p0, p1, self.radius_mm, self.amplitude)

    def truth(self, ctx: RenderContext) -> list[Feature]:
        p0, p1 = self._ends_I(ctx)
        out: list[Feature] = []
        m = _axis_crossing(p0, p1)
        if m is not None:
            k = _unit(p1 - p0)
            cos_phi = abs(float(k[2]))
            semi = (self.radius_mm / max(cos_phi, 1e-9), self.radius_mm)
            uv = ctx.to_px(m)
            out.append(TrueBlob(self.name, self.kind, (float(uv[0]), float(uv[1])), semi,
                                ctx.in_view(uv)))
        if self.kind == "stylet":
            sig = float(ctx.beam.sigma_elevation_mm(0.5 * (p0[1] + p1[1])))
            zmax = 2.0 * sig
            k = p1 - p0
            t_lo, t_hi = 0.0, 1.0
            if abs(k[2]) > 1e-12:
                ta, tb = sorted(((-zmax - p0[2]) / k[2], (zmax - p0[2]) / k[2]))
                t_lo, t_hi = max(0.0, ta), min(1.0, tb)
            elif abs(p0[2]) > zmax:
                t_lo, t_hi = 1.0, 0.0
            if t_lo < t_hi:
                a, b = ctx.to_px(p0 + t_lo * k), ctx.to_px(p0 + t_hi * k)
                out.append(TrueSegment(self.name, (float(a[0]), float(a[1])),
                                       (float(b[0]), float(b[1])),
                                       ctx.in_view(a) or ctx.in_view(b)))
        return out


@dataclass(frozen=True)
class Sphere:
    """A spherical inclusion of given scatter amplitude inside a medium (Kim IV-C)."""

    centre_W: tuple[float, float, float]
    radius_mm: float
    scatter_amp: float
    name: str = "inclusion"

    def render(self, ctx: RenderContext) -> None:
        T = ctx.T_I_W
        c = T[:3, :3] @ np.asarray(self.centre_W) + T[:3, 3]
        sig_el = float(ctx.beam.sigma_elevation_mm(np.clip(c[1], 0.0, ctx.setting.depth_mm)))
        if abs(c[2]) > self.radius_mm + 2.0 * sig_el:
            return
        sx, sy = ctx.setting.sx_mm_per_px, ctx.setting.sy_mm_per_px
        uv = ctx.to_px(c)
        h, w = ctx.scatter.shape
        r = self.radius_mm + 1.0
        u0, u1 = max(int(uv[0] - r / sx), 0), min(int(uv[0] + r / sx) + 2, w)
        v0, v1 = max(int(uv[1] - r / sy), 0), min(int(uv[1] + r / sy) + 2, h)
        if u0 >= u1 or v0 >= v1:
            return
        X = ctx.x_mm[u0:u1][None, :] - c[0]
        Y = ctx.y_mm[v0:v1][:, None] - c[1]
        zs, ws = _elevation_samples(sig_el)
        soft = 0.5 * min(sx, sy)
        frac = np.zeros((v1 - v0, u1 - u0))
        for z, wz in zip(zs, ws, strict=True):
            d = np.sqrt(X * X + Y * Y + (z - c[2]) ** 2)
            frac += wz * np.clip(0.5 + (self.radius_mm - d) / (2.0 * soft), 0.0, 1.0)
        sub = ctx.scatter[v0:v1, u0:u1]
        sub[...] = (sub * (1.0 - frac) + self.scatter_amp * frac).astype(np.float32)

    def truth(self, ctx: RenderContext) -> list[Feature]:
        T = ctx.T_I_W
        c = T[:3, :3] @ np.asarray(self.centre_W) + T[:3, 3]
        if abs(c[2]) >= self.radius_mm:
            return []
        r = float(np.sqrt(self.radius_mm**2 - c[2] ** 2))
        uv = ctx.to_px(c)
        return [TrueBlob(self.name, "inclusion", (float(uv[0]), float(uv[1])), (r, r),
                         ctx.in_view(uv))]


@dataclass(frozen=True)
class ScatterBox:
    """A block of scattering medium (gelatin), a box with pose T_W_B and half extents (mm)."""

    T_W_B: NDArray[np.float64] = field(default_factory=lambda: np.eye(4))
    half_extent_mm: tuple[float, float, float] = (40.0, 40.0, 40.0)
    scatter_amp: float = 0.05
    name: str = "gelatin"

    def render(self, ctx: RenderContext) -> None:
        T_B_I = np.linalg.inv(check_pose(self.T_W_B, "T_W_B")) @ ctx.T_W_I
        inside = np.ones(ctx.scatter.shape, dtype=bool)
        for i in range(3):
            f = _separable(ctx, float(T_B_I[i, 3]), float(T_B_I[i, 0]), float(T_B_I[i, 1]))
            inside &= np.abs(f) <= self.half_extent_mm[i]
        ctx.scatter[inside] = self.scatter_amp

    def truth(self, ctx: RenderContext) -> list[Feature]:
        return []


def string_grid(T_W_G: NDArray[np.float64] | None = None, spacing_mm: float = 20.0,
                layer_gap_mm: float = 20.0, diameter_mm: float = 0.36, length_mm: float = 80.0,
                amplitude: float = 2.0) -> list[Tube]:
    """The 3x3 string grid of Kim IV-A: three strings along x_G at y_G = -s, 0, s (z_G = 0)
    crossing three along y_G at x_G = -s, 0, s (z_G = layer_gap)."""
    T = np.eye(4) if T_W_G is None else check_pose(T_W_G, "T_W_G")
    h = 0.5 * length_mm
    out = []
    for i, off in enumerate((-spacing_mm, 0.0, spacing_mm)):
        for layer, (a, b) in enumerate((((-h, off, 0.0), (h, off, 0.0)),
                                        ((off, -h, layer_gap_mm), (off, h, layer_gap_mm)))):
            pa = T[:3, :3] @ np.asarray(a) + T[:3, 3]
            pb = T[:3, :3] @ np.asarray(b) + T[:3, 3]
            out.append(Tube(_t3(pa), _t3(pb), 0.5 * diameter_mm, amplitude, "string",
                            f"string_L{layer}_{i}"))
    return out


@dataclass
class Scene:
    """What the probe looks at: a background medium and phantoms, all posed in W.

    medium_scatter: scatter amplitude of the background: water is anechoic, its scatter 66 dB
    below a specular reflector, under the display's floor (PLUS's N-wire recordings show water
    at the scanner's floor level, 95 % of it within 4 gray levels of it);
    attenuation_db_per_mm: two-way attenuation (dB per mm of depth);
    speed_of_sound_m_s: of the medium.  The scanner converts echo time to depth at
    ``calib.sound_speed.SCANNER_SPEED_OF_SOUND_M_S``: a point at true depth y is drawn at y ·
    c_scanner / c.
    """

    phantoms: list[Phantom] = field(default_factory=list)
    medium_scatter: float = 0.0005
    attenuation_db_per_mm: float = 0.0
    beam: BeamModel = field(default_factory=BeamModel)
    speed_of_sound_m_s: float = 1540.0

    def __post_init__(self) -> None:
        check_speed_of_sound(self.speed_of_sound_m_s)

    @property
    def depth_scale(self) -> float:
        """True depth per displayed depth: c_medium / c_scanner (calib.sound_speed eq. 1)."""
        return depth_scale(self.speed_of_sound_m_s)


def plane_tank_scene(plane: PlaneRig | None = None) -> Scene:
    """The plane rig in a water tank (probe calibration, Kim III-A)."""
    return Scene([plane or PlaneRig()])


def string_grid_scene(T_W_G: NDArray[np.float64] | None = None) -> Scene:
    """The 3x3 string grid in water (validation, Kim IV-A)."""
    return Scene(list(string_grid(T_W_G)))


def gelatin_scene(T_W_B: NDArray[np.float64] | None = None) -> Scene:
    """Gelatin block with six inclusions of distinct echogenicity and implanted markers."""
    T = np.eye(4) if T_W_B is None else check_pose(T_W_B, "T_W_B")

    def w(p: tuple[float, float, float]) -> tuple[float, float, float]:
        q = T[:3, :3] @ np.asarray(p) + T[:3, 3]
        return (float(q[0]), float(q[1]), float(q[2]))

    phantoms: list[Phantom] = [ScatterBox(T, (45.0, 45.0, 45.0), 0.05)]
    amps = (0.012, 0.025, 0.09, 0.15, 0.02, 0.2)
    for i, amp in enumerate(amps):
        ang = i * np.pi / 3.0
        c = (18.0 * np.cos(ang), 18.0 * np.sin(ang), 10.0 * (i % 2) - 5.0)
        phantoms.append(Sphere(w(c), 4.0 + 0.5 * i, amp, f"inclusion_{i}"))
    for j in range(4):
        u = -12.0 + 8.0 * j
        phantoms.append(Tube(w((u, 0.0, -2.5)), w((u, 0.0, 2.5)), 0.36, 1.0, "marker",
                             f"marker_{j}"))
    return Scene(phantoms, attenuation_db_per_mm=0.05)


def stylet_scene(p0_W: tuple[float, float, float] = (-12.5, 0.0, 0.0),
                 direction_W: tuple[float, float, float] = (1.0, 0.0, 0.0),
                 in_gelatin: bool = True) -> Scene:
    """A 25 mm stylet segment implanted through the needle guide (Kim III-B)."""
    d = _unit(direction_W)
    p1 = _t3(np.asarray(p0_W) + 25.0 * d)
    phantoms: list[Phantom] = []
    if in_gelatin:
        phantoms.append(ScatterBox(make_pose(np.eye(3), p0_W), (60.0, 60.0, 60.0), 0.05))
    # A steel stylet: the strongest reflector in the gelatin (saturates on a real scanner).
    phantoms.append(Tube(_t3(p0_W), p1, 0.42, 2.0, "stylet", "stylet"))
    return Scene(phantoms, attenuation_db_per_mm=0.05 if in_gelatin else 0.0)


def rod_scene(tip_W: tuple[float, float, float] = (0.0, 0.0, 0.0),
              direction_W: tuple[float, float, float] = (0.0, 0.0, 1.0),
              length_mm: float = 300.0, diameter_mm: float = 3.0) -> Scene:
    """The 3 mm instrument rod held by a 6-DoF robot across a fixed probe's plane (Vitrani).

    tip_W: the rod's tip; the rod runs from the tip along -direction_W (toward its holder)."""
    d = _unit(direction_W)
    p1 = _t3(np.asarray(tip_W) - length_mm * d)
    return Scene([Tube(_t3(tip_W), p1, 0.5 * diameter_mm, 0.5, "rod", "rod")])
