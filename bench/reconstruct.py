"""Bench of calib.reconstruct; prints ONE JSON object.

Run: ``uv run python bench/reconstruct.py [--spacing MM ...] [--frames N]``.

A 121-frame rotary scan (rz −60..60°, 1° steps, about the probe axis) of the simulated gelatin
phantom, 720x576 frames at the 60 mm depth setting, true probe calibration. Frames are rendered
first (not timed); then for each spacing the same frames are reconstructed with ``nearest`` and
``trilinear`` splatting in the same run. Reported per case: frames/s of ``Reconstructor.add``
(wall clock, one process, includes first-touch page faults of the accumulators), seconds of
``volume()`` (weighted mean + hole filling), grid shape, voxel count, MB of the uint8 volume
and the fraction of voxels covered. Baseline: a straightforward per-frame numpy scatter
(``np.add.at`` over all masked pixels on the full linear index, weights recomputed per frame
from ``np.linalg.inv`` and a float64 (M, 4) matrix product), also frames/s.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import Any

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from calib.kinematics import TrusKinematics
from calib.reconstruct import Reconstructor, SliceCalibration, grid_for_sweep, sector_mask
from simulators.probe_world import SimProbeWorld


def _baseline(frames: list[np.ndarray], poses: list[np.ndarray], cal: SliceCalibration,
              grid: Any) -> float:
    assert cal.mask is not None
    vs, us = np.nonzero(cal.mask)
    G = cal.A_P_px()
    acc = np.zeros(grid.shape, dtype=np.float64)
    cnt = np.zeros(grid.shape, dtype=np.float64)
    t0 = time.perf_counter()
    for f, T in zip(frames, poses, strict=True):
        uv1 = np.column_stack([us, vs, np.ones_like(us)]).astype(np.float64)
        p_P = uv1 @ G.T
        p_R = np.column_stack([p_P, np.ones(len(p_P))]) @ T.T
        ijk = np.rint((np.linalg.inv(grid.T_R_ijk) @ p_R.T)[:3]).astype(int)
        ok = np.all((ijk >= 0) & (ijk < np.array(grid.shape)[:, None]), axis=0)
        idx = tuple(ijk[:, ok])
        np.add.at(acc, idx, f[vs, us][ok])
        np.add.at(cnt, idx, 1.0)
    return len(frames) / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--spacing", type=float, nargs="+", default=[0.5, 0.25])
    ap.add_argument("--frames", type=int, default=121)
    args = ap.parse_args()
    kin = TrusKinematics()
    world = SimProbeWorld(kin, scene="gelatin", seed=1)
    pm = world.probe
    sx, sy = pm.scales(world.depth_mm)
    mask = sector_mask((pm.height_px, pm.width_px), pm.isocenter_px, sx, sy,
                       0.5 * pm.array_length_mm, world.depth_mm)
    cal = SliceCalibration(pm.T_P_I, sx, sy, pm.isocenter_px, mask, "sim-truth")
    angles = np.linspace(-60.0, 60.0, args.frames)
    poses = [kin.fk([0.0, 0.0, float(np.deg2rad(a)), 0.0]) for a in angles]
    frames = [world.sim.render(world.T_W_R @ T, depth_mm=world.depth_mm)[0] for T in poses]
    out: dict[str, Any] = {
        "scan": {"kind": "rotary", "frames": len(frames), "from_deg": -60.0, "to_deg": 60.0,
                 "frame_px": [pm.width_px, pm.height_px], "depth_mm": world.depth_mm,
                 "sector_pixels": int(mask.sum())},
        "cases": [],
    }
    for sp in args.spacing:
        grid = grid_for_sweep(poses, cal, spacing_mm=sp)
        for method in ("nearest", "trilinear"):
            rec = Reconstructor(grid, cal, method)
            t0 = time.perf_counter()
            for f, T in zip(frames, poses, strict=True):
                rec.add(f, T)
            t_add = time.perf_counter() - t0
            t0 = time.perf_counter()
            vol = rec.volume()
            t_vol = time.perf_counter() - t0
            out["cases"].append({
                "spacing_mm": sp, "method": method,
                "frames_per_s": round(len(frames) / t_add, 1),
                "volume_s": round(t_vol, 3),
                "shape": list(grid.shape), "voxels": grid.n_voxels,
                "volume_MB_uint8": round(grid.n_voxels / 1e6, 1),
                "covered_fraction": round(float(vol.covered.mean()), 3),
                "covered_before_fill": round(float(rec.coverage().mean()), 3),
            })
            del rec, vol
        out["cases"].append({"spacing_mm": sp, "method": "baseline_numpy_scatter",
                             "frames_per_s": round(_baseline(frames[:20], poses[:20], cal, grid),
                                                   1)})
    print(json.dumps(out))


if __name__ == "__main__":
    main()
