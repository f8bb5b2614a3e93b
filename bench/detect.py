"""Bench of calib.lines.detect_line on simulated plane-rig frames; prints ONE JSON object.

Run: ``uv run python bench/detect.py [--frames N] [--seed S]``.

Frames: the plane rig in the water tank seen at seeded random poses (incidence 0-20°, random tilt
azimuth, plane at 20-85 % of the depth, depth settings 40/60/80/100 mm, gain -6..+12 dB),
default noise.  Errors against the simulator's truth line:

- offset_px: perpendicular distance from the true line's point at the frame's centre column
  (u = 359.5) to the detected line;
- angle_deg: angle between the true and detected directions (in px space).

RMS and max are over detected frames; medians and ``gross_failures`` (offset > 3 px or angle > 1°)
are reported too, because a detector that sometimes locks onto the wrong structure has its RMS
dominated by those frames.

Baseline, measured in the same run on the same frames: Gaussian blur, OpenCV Canny,
HoughLinesP, the strongest segment (length x mean brightness along it), then an ordinary
least-squares fit v = a + b·u of the Canny edge pixels within 3 px of it.  Timings are
single-threaded (cv2.setNumThreads(1)) wall-clock per frame, detection only.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from calib.lines import LineDetection, detect_line
from simulators.ultrasound import (
    PlaneRig,
    RenderTruth,
    UltrasoundSimulator,
    plane_tank_scene,
    probe_pose_for_plane,
)

CENTRE_U = 359.5


@dataclass(frozen=True)
class Line:
    point_px: tuple[float, float]
    direction_px: tuple[float, float]


def line_errors(det: Line | LineDetection, truth: RenderTruth) -> tuple[float, float]:
    """(offset_px, angle_deg) of a detected line against the frame's true line."""
    tl = truth.line
    if tl is None:
        raise ValueError("frame has no true line in view")
    pu, pv = tl.point_px
    du, dv = tl.direction_px
    t = (CENTRE_U - pu) / du if abs(du) > 1e-9 else 0.0
    qu, qv = pu + t * du, pv + t * dv
    eu, ev = det.direction_px
    n = np.array([-ev, eu]) / np.hypot(eu, ev)
    off = abs(float((np.array([qu, qv]) - np.asarray(det.point_px)) @ n))
    cosang = min(1.0, abs(eu * du + ev * dv) / np.hypot(eu, ev))
    return off, float(np.degrees(np.arccos(cosang)))


def baseline_line(image: NDArray[np.uint8]) -> Line | None:
    """Canny + HoughLinesP + least-squares fit of the edge pixels near the strongest line."""
    blur = cv2.GaussianBlur(image, (5, 5), 1.5)
    edges = cv2.Canny(blur, 40, 100)
    segs = cv2.HoughLinesP(edges, 1, np.pi / 360, threshold=60, minLineLength=60, maxLineGap=10)
    if segs is None or segs.size == 0:
        return None
    s = segs.reshape(-1, 4).astype(np.float64)
    lengths = np.hypot(s[:, 2] - s[:, 0], s[:, 3] - s[:, 1])
    # Strongest = largest length x mean brightness along the segment (so that the edges of the
    # black field of view, long but dark on one side, lose to the bright line).
    t = np.linspace(0.0, 1.0, 32)
    us = np.rint(s[:, 0:1] + t * (s[:, 2:3] - s[:, 0:1])).astype(int)
    vs = np.rint(s[:, 1:2] + t * (s[:, 3:4] - s[:, 1:2])).astype(int)
    score = lengths * blur[vs, us].mean(axis=1)
    x0, y0, x1, y1 = s[int(np.argmax(score))]
    d = np.array([x1 - x0, y1 - y0]) / np.hypot(x1 - x0, y1 - y0)
    n = np.array([-d[1], d[0]])
    ys, xs = np.nonzero(edges)
    pts = np.column_stack([xs, ys]).astype(np.float64)
    near = pts[np.abs((pts - (x0, y0)) @ n) < 3.0]
    if near.shape[0] < 10 or np.ptp(near[:, 0]) < 1.0:
        return None
    b, a = np.polyfit(near[:, 0], near[:, 1], 1)
    u = float(near[:, 0].mean())
    dd = np.array([1.0, b]) / np.hypot(1.0, b)
    return Line((u, a + b * u), (float(dd[0]), float(dd[1])))


def make_frames(n: int, seed: int) -> tuple[UltrasoundSimulator, list[tuple[NDArray[np.uint8],
                                                                              RenderTruth]]]:
    sim = UltrasoundSimulator(plane_tank_scene(), seed=seed)
    plane = sim.scene.phantoms[0]
    assert isinstance(plane, PlaneRig)
    rng = np.random.default_rng(seed)
    frames = []
    for _ in range(n):
        depth = float(rng.choice([40.0, 60.0, 80.0, 100.0]))
        T = probe_pose_for_plane(sim.probe, plane, depth * rng.uniform(0.2, 0.85),
                                 np.deg2rad(rng.uniform(0.0, 20.0)), rng.uniform(0, 2 * np.pi),
                                 lateral_mm=rng.uniform(-5.0, 5.0))
        frames.append(sim.render(T, depth_mm=depth, gain_db=float(rng.uniform(-6.0, 12.0))))
    return sim, frames


def _score(results: list[tuple[float, float] | None]) -> dict[str, float | int]:
    ok = [r for r in results if r is not None]
    off = np.array([r[0] for r in ok]) if ok else np.array([np.nan])
    ang = np.array([r[1] for r in ok]) if ok else np.array([np.nan])
    return {
        "detected": len(ok),
        "offset_rms_px": float(np.sqrt(np.mean(off**2))),
        "offset_max_px": float(np.max(off)),
        "angle_rms_deg": float(np.sqrt(np.mean(ang**2))),
        "angle_max_deg": float(np.max(ang)),
        "offset_median_px": float(np.median(off)),
        "angle_median_deg": float(np.median(ang)),
        "gross_failures": int(np.sum((off > 3.0) | (ang > 1.0))),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    sim, frames = make_frames(args.frames, args.seed)

    def run(fn: object) -> tuple[float, list[tuple[float, float] | None]]:
        dets = []
        t0 = time.perf_counter()
        for img, _ in frames:
            dets.append(fn(img))  # type: ignore[operator]
        dt = time.perf_counter() - t0
        res = [None if d is None else line_errors(d, tr)
               for d, (_, tr) in zip(dets, frames, strict=True)]
        return len(frames) / dt, res

    fps_ours, res_ours = run(detect_line)
    fps_base, res_base = run(baseline_line)
    T = frames[0][1].T_W_P
    n_sim = 60
    t0 = time.perf_counter()
    for _ in range(n_sim):
        sim.render(T, depth_mm=60.0)
    sim_fps = n_sim / (time.perf_counter() - t0)
    out = {
        "frames": len(frames),
        "image_shape": list(frames[0][0].shape),
        "threads": 1,
        "detect_line": {"fps": round(fps_ours, 1),
                        **{k: round(v, 4) for k, v in _score(res_ours).items()}},
        "baseline_canny_houghp_lsq": {"fps": round(fps_base, 1),
                                      **{k: round(v, 4) for k, v in _score(res_base).items()}},
        "simulator_plane_fps": round(sim_fps, 1),
        "goals": {"fps": 300, "offset_rms_px": 0.3, "angle_rms_deg": 0.1},
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
