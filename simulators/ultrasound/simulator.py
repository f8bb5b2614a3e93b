"""B-mode image formation for a linear (sagittal) TRUS array on a 720x576 PAL frame.

Per frame, with T_W_I = T_W_P · T_P_I (the paper's F(θ) · G without the scale, eq. 1-2):

1. each phantom adds its echo amplitude at the pixel centres (see ``phantoms``): diffuse
   ``scatter`` and coherent ``structure``;
2. speckle: E = scatter · S_1 + structure · (1 - m + m · S_2), S_i unit-power Rayleigh amplitude
   fields (complex Gaussian noise low-passed by the PSF, so the grain has the PSF's size), plus
   electronic noise N;
3. gain and time-gain: E · 10^((gain_db + (tgc - attenuation) · y) / 20);
4. log compression to 8 bits over ``dynamic_range_db``; outside the field of view
   (|x_I| > L/2 or y_I outside [0, D]) the frame is black;
5. the scanner's overlays: depth and lateral rulers with ticks every 5 mm at the scanner's
   scales, a title row, a grey bar and a focus marker.

Depth: the scanner turns echo time into depth at 1540 m/s, so in a medium of speed c a point at
true depth y is drawn at y · 1540 / c (water at 20 °C: 4 % deeper).  ``RenderTruth`` gives
where things are drawn and ``depth_scale`` = c / 1540.

Speckle and noise fields are drawn once per (seed, depth setting) and cropped at an offset
derived from a hash of the pose, so a frame is a pure function of (seed, scene, pose, depth,
gain): same inputs, identical bytes.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from calib.scale import DEFAULT_LAYOUT, ScaleBarLayout
from simulators.ultrasound.phantoms import (
    Feature,
    RenderContext,
    Scene,
    TrueBlob,
    TrueLine,
    TrueSegment,
)
from simulators.ultrasound.probe import ProbeModel, check_pose

_PAD = 64
_BANK = 4


@dataclass(frozen=True)
class RenderTruth:
    """Ground truth of one rendered frame.

    T_W_I: image frame in W (mm); depth_mm, sx_mm_per_px, sy_mm_per_px, isocenter_px: the
    scales and O of eq. 2 the scanner draws with (its rulers'); depth_scale: true depth per
    displayed depth (c_medium / 1540 m/s: a row drawn at depth y shows what is at y ·
    depth_scale); lines / blobs / segments: what the phantoms look like in px.
    """

    T_W_P: NDArray[np.float64]
    T_W_I: NDArray[np.float64]
    depth_mm: float
    gain_db: float
    sx_mm_per_px: float
    sy_mm_per_px: float
    isocenter_px: tuple[float, float]
    lines: tuple[TrueLine, ...]
    blobs: tuple[TrueBlob, ...]
    segments: tuple[TrueSegment, ...]
    depth_scale: float = 1.0

    @property
    def sy_true_mm_per_px(self) -> float:
        """True mm per displayed px along the beam in this medium."""
        return self.sy_mm_per_px * self.depth_scale

    @property
    def line(self) -> TrueLine | None:
        """The first plane line in view, if any."""
        return next((ln for ln in self.lines if ln.in_view), None)

    @property
    def blob(self) -> TrueBlob | None:
        """The first blob of kind "rod" in view, if any."""
        return next((b for b in self.blobs if b.in_view and b.kind == "rod"), None)


class UltrasoundSimulator:
    """Seeded B-mode simulator: ``render(T_W_P, depth_mm, gain_db) -> (image, truth)``.

    scene: phantoms and medium in W; probe_model: the ground truth calibration; seed: speckle.
    dynamic_range_db / floor_db: log compression, an echo amplitude of 10^(floor/20) is black.
    noise_amp: electronic noise amplitude; tgc_db_per_mm: time-gain slope (dB per mm of depth);
    near_field_amp: clutter in the first millimetres (0 turns it off).
    scanner_overlay: draw a scanner's title row, grey bar and focus marker besides the rulers.
    """

    def __init__(self, scene: Scene, probe_model: ProbeModel | None = None, *, seed: int = 0,
                 dynamic_range_db: float = 50.0, floor_db: float = -46.0,
                 noise_amp: float = 0.001, tgc_db_per_mm: float | None = None,
                 near_field_amp: float = 0.0, layout: ScaleBarLayout = DEFAULT_LAYOUT,
                 scanner_overlay: bool = True) -> None:
        self.scene = scene
        self.probe = probe_model or ProbeModel()
        self.seed = int(seed)
        self.dynamic_range_db = float(dynamic_range_db)
        self.floor_db = float(floor_db)
        self.noise_amp = float(noise_amp)
        self.tgc_db_per_mm = (scene.attenuation_db_per_mm if tgc_db_per_mm is None
                              else float(tgc_db_per_mm))
        self.near_field_amp = float(near_field_amp)
        self.layout = layout
        self.scanner_overlay = bool(scanner_overlay)
        self._cache: dict[float, dict[str, object]] = {}

    # -- per depth setting, computed once ---------------------------------------------------
    def _depth_cache(self, depth_mm: float) -> dict[str, object]:
        key = float(depth_mm)
        if key in self._cache:
            return self._cache[key]
        p = self.probe
        s = p.setting(key)
        w, h = p.width_px, p.height_px
        x_mm = (np.arange(w) - p.isocenter_px[0]) * s.sx_mm_per_px
        y_mm = (np.arange(h) - p.isocenter_px[1]) * s.sy_mm_per_px
        fov = (np.abs(x_mm)[None, :] <= 0.5 * p.array_length_mm) & (
            (y_mm >= 0.0) & (y_mm <= s.depth_mm))[:, None]
        b = self.scene.beam
        rng = np.random.default_rng([self.seed, round(key * 1000)])
        sig_u = b.sigma_lateral_mm / s.sx_mm_per_px
        sig_v = b.sigma_axial_mm / s.sy_mm_per_px
        bank = []
        for _ in range(_BANK + 1):
            re = rng.standard_normal((h + _PAD, w + _PAD), dtype=np.float32)
            im = rng.standard_normal((h + _PAD, w + _PAD), dtype=np.float32)
            re_b = cv2.GaussianBlur(re, (0, 0), sigmaX=sig_u, sigmaY=sig_v)
            im_b = cv2.GaussianBlur(im, (0, 0), sigmaX=sig_u, sigmaY=sig_v)
            amp = np.asarray(cv2.magnitude(re_b, im_b), dtype=np.float32)
            amp /= np.float32(np.sqrt(np.mean(amp * amp)))
            bank.append(amp)
        noise = np.abs(rng.standard_normal((h + _PAD, w + _PAD), dtype=np.float32))
        overlay = self._draw_overlay(key)
        cache: dict[str, object] = {"x_mm": x_mm, "y_mm": y_mm, "fov": fov, "bank": bank,
                                    "noise": noise, "overlay": overlay,
                                    "black": ~fov}
        self._cache[key] = cache
        return cache

    def _draw_overlay(self, depth_mm: float) -> NDArray[np.uint8]:
        """Rulers with anti-aliased ticks at the true scales (Kim II-C, fig. 2)."""
        p, L = self.probe, self.layout
        s = p.setting(depth_mm)
        h, w = p.height_px, p.width_px
        ov = np.zeros((h, w), dtype=np.float64)
        half = 0.5 * L.tick_width_px

        def coverage(centre: float, n: int) -> NDArray[np.float64]:
            i = np.arange(n, dtype=np.float64)
            return np.clip(np.minimum(i + 0.5, centre + half) - np.maximum(i - 0.5, centre - half),
                           0.0, 1.0)

        n_depth = int(np.floor(s.depth_mm / L.tick_spacing_mm + 1e-9))
        for k in range(n_depth + 1):
            v = p.isocenter_px[1] + k * L.tick_spacing_mm / s.sy_mm_per_px
            length = L.major_tick_len_px if k % L.major_every == 0 else L.minor_tick_len_px
            u0 = L.depth_ruler_cols[0]
            ov[:, u0:u0 + length] = np.maximum(ov[:, u0:u0 + length], coverage(v, h)[:, None])
        half_l = 0.5 * p.array_length_mm
        n_lat = int(np.floor(half_l / L.tick_spacing_mm + 1e-9))
        for k in range(-n_lat, n_lat + 1):
            u = p.isocenter_px[0] + k * L.tick_spacing_mm / s.sx_mm_per_px
            length = L.major_tick_len_px if k % L.major_every == 0 else L.minor_tick_len_px
            v0 = L.lateral_ruler_rows[0]
            ov[v0:v0 + length, :] = np.maximum(ov[v0:v0 + length, :], coverage(u, w)[None, :])
        out = np.rint(255.0 * ov).astype(np.uint8)
        if self.scanner_overlay:
            self._draw_scanner_overlay(out, s.depth_mm)
        return out

    def _draw_scanner_overlay(self, out: NDArray[np.uint8], depth_mm: float) -> None:
        """What a scanner draws besides the rulers (modelled on PLUS's N-wire recordings: a
        title row, a vertical grey bar and a focus marker), outside the field of view."""
        h = out.shape[0]
        # Title row in the bottom margin: white anti-aliased strokes, 10 px high.
        title = f"TRUSBOT-SIM  7.5MHz  D {depth_mm / 10.0:.1f}cm  DR {self.dynamic_range_db:g}dB"
        cv2.putText(out, title, (12, h - 9), cv2.FONT_HERSHEY_SIMPLEX, 0.4, 255, 1,
                    cv2.LINE_AA)
        # Grey bar at the left edge: the display's gray map, 0 at the bottom, 255 at the top.
        v0, v1 = 60, min(h - 40, 260)
        ramp = np.linspace(255.0, 0.0, v1 - v0)[:, None]
        out[v0:v1, 2:10] = np.maximum(out[v0:v1, 2:10], np.rint(ramp).astype(np.uint8))
        # Focus marker: a small triangle left of the depth ruler at the beam's focal depth.
        p = self.probe
        s = p.setting(depth_mm)
        vf = p.isocenter_px[1] + self.scene.beam.focus_depth_mm / s.sy_mm_per_px
        u0 = self.layout.depth_ruler_cols[0] - 10
        if 0 <= vf < h and u0 > 8:
            tri = np.array([[u0, vf - 4], [u0 + 6, vf], [u0, vf + 4]], dtype=np.int32)
            cv2.fillPoly(out, [tri], 200, cv2.LINE_AA)

    # -- one frame ---------------------------------------------------------------------------
    def context(self, T_W_P: NDArray[np.float64], depth_mm: float) -> RenderContext:
        """Empty render context for a pose (exposed for tests and truth queries)."""
        T_W_P = check_pose(T_W_P, "T_W_P")
        c = self._depth_cache(depth_mm)
        h, w = self.probe.height_px, self.probe.width_px
        scatter = np.full((h, w), self.scene.medium_scatter, dtype=np.float32)
        k = self.scene.depth_scale
        y_true = c["y_mm"] if k == 1.0 else c["y_mm"] * k  # type: ignore[operator]
        return RenderContext(self.probe, self.probe.setting(depth_mm), self.scene.beam,
                             T_W_P @ self.probe.T_P_I, c["x_mm"], y_true,  # type: ignore[arg-type]
                             scatter, np.zeros((h, w), dtype=np.float32), k)

    def truth(self, T_W_P: NDArray[np.float64], depth_mm: float = 60.0,
              gain_db: float = 0.0) -> RenderTruth:
        """Ground truth for a pose without rendering the image."""
        ctx = self.context(T_W_P, depth_mm)
        return self._truth(ctx, np.asarray(T_W_P, dtype=np.float64), gain_db)

    def _truth(self, ctx: RenderContext, T_W_P: NDArray[np.float64], gain_db: float
               ) -> RenderTruth:
        feats: list[Feature] = []
        for ph in self.scene.phantoms:
            feats.extend(ph.truth(ctx))
        s = ctx.setting
        return RenderTruth(
            T_W_P.copy(), ctx.T_W_I.copy(), s.depth_mm, float(gain_db), s.sx_mm_per_px,
            s.sy_mm_per_px, self.probe.isocenter_px,
            tuple(f for f in feats if isinstance(f, TrueLine)),
            tuple(f for f in feats if isinstance(f, TrueBlob)),
            tuple(f for f in feats if isinstance(f, TrueSegment)), ctx.depth_scale)

    def _offsets(self, T_W_P: NDArray[np.float64], depth_mm: float, gain_db: float
                 ) -> tuple[int, ...]:
        hsh = hashlib.blake2b(np.ascontiguousarray(T_W_P).tobytes()
                              + np.array([depth_mm, gain_db, self.seed]).tobytes(),
                              digest_size=16).digest()
        vals = np.frombuffer(hsh, dtype=np.uint16)
        return tuple(int(x) for x in vals)

    def render(self, T_W_P: NDArray[np.float64], depth_mm: float = 60.0,
               gain_db: float = 0.0) -> tuple[NDArray[np.uint8], RenderTruth]:
        """Render the frame the probe at pose ``T_W_P`` (mm, W) sees.

        depth_mm: a depth setting of the probe model; gain_db: overall gain.
        Returns the (576, 720) uint8 image and its ground truth.
        """
        if not np.isfinite(gain_db):
            raise ValueError(f"gain_db must be finite, got {gain_db!r}")
        T_W_P = check_pose(T_W_P, "T_W_P")
        cache = self._depth_cache(depth_mm)
        ctx = self.context(T_W_P, depth_mm)
        for ph in self.scene.phantoms:
            ph.render(ctx)
        h, w = ctx.scatter.shape
        o = self._offsets(T_W_P, float(depth_mm), float(gain_db))
        bank: list[NDArray[np.float32]] = cache["bank"]  # type: ignore[assignment]
        noise: NDArray[np.float32] = cache["noise"]  # type: ignore[assignment]

        def crop(a: NDArray[np.float32], i: int) -> NDArray[np.float32]:
            dv, du = o[2 * i] % _PAD, o[2 * i + 1] % _PAD
            return a[dv:dv + h, du:du + w]

        s1 = crop(bank[o[6] % _BANK], 0)
        s2 = crop(bank[_BANK], 1)
        m = ctx.beam.reflector_speckle
        env = ctx.scatter * s1
        env += ctx.structure * ((1.0 - m) + m * s2)
        if self.near_field_amp > 0.0:
            nf = self.near_field_amp * np.exp(-np.clip(ctx.y_mm, 0.0, None) / 1.5)
            env += nf.astype(np.float32)[:, None] * crop(bank[(o[6] + 1) % _BANK], 2)
        env += np.float32(self.noise_amp) * crop(noise, 3)
        # Gain, time-gain compensation and attenuation, then log compression (dB → 8 bit).
        y = np.clip(ctx.y_mm, 0.0, None)
        row_db = gain_db + (self.tgc_db_per_mm - self.scene.attenuation_db_per_mm) * y
        k = 255.0 / self.dynamic_range_db
        offset = ((row_db - self.floor_db) * k).astype(np.float32)[:, None]
        np.maximum(env, np.float32(1e-6), out=env)
        lg = np.asarray(cv2.log(env), dtype=np.float32)
        lg *= np.float32(20.0 / np.log(10.0) * k)
        lg += offset
        img = cv2.convertScaleAbs(np.maximum(lg, 0.0))  # saturates at 255, rounds
        img[cache["black"]] = 0  # type: ignore[index]
        img = cv2.max(img, cache["overlay"])  # type: ignore[call-overload]
        return img, self._truth(ctx, T_W_P, gain_db)
