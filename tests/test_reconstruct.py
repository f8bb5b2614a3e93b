"""Reconstruction in R against the ultrasound simulator's ground truth (seeded)."""

from __future__ import annotations

import numpy as np
import pytest

from calib.kinematics import TrusKinematics
from calib.reconstruct import (
    Reconstructor,
    SliceCalibration,
    VolumeGrid,
    grid_for_sweep,
    reconstruct,
    sector_mask,
)
from calib.transforms import hrot_z, trans
from calib.validation import match_points, segment_blobs
from simulators.probe_world import SimProbeWorld
from simulators.ultrasound import Sphere

SPACING_MM = 1.0


def _true_calibration(world: SimProbeWorld) -> SliceCalibration:
    pm = world.probe
    sx, sy = pm.scales(world.depth_mm)
    mask = sector_mask((pm.height_px, pm.width_px), pm.isocenter_px, sx, sy,
                       0.5 * pm.array_length_mm, world.depth_mm)
    return SliceCalibration(pm.T_P_I, sx, sy, pm.isocenter_px, mask, "sim-truth")


def test_grid_round_trip_and_rotated_directions() -> None:
    D = hrot_z(0.3)[:3, :3]
    g = VolumeGrid((4, 5, 6), np.array([0.5, 0.7, 1.1]), np.array([1.0, -2.0, 3.0]), D)
    ijk = np.array([[0.0, 0.0, 0.0], [3.0, 4.0, 5.0], [1.5, 2.25, 0.75]])
    np.testing.assert_allclose(g.R_to_voxel(g.voxel_to_R(ijk)), ijk, atol=1e-12)
    np.testing.assert_allclose(g.voxel_to_R([1, 0, 0]) - g.origin_mm, 0.5 * D[:, 0], atol=1e-12)


@pytest.mark.parametrize("method", ["nearest", "trilinear"])
def test_single_bright_pixel_lands_at_its_R_position(method: str) -> None:
    T_P_I = trans((3.0, -1.0, 2.0)) @ hrot_z(0.2)
    cal = SliceCalibration(T_P_I, 0.2, 0.25, (10.0, 5.0))
    frame = np.zeros((20, 30), dtype=np.uint8)
    frame[12, 17] = 200
    T_R_P = trans((5.0, 6.0, 7.0)) @ hrot_z(-0.7)
    grid = grid_for_sweep([T_R_P], cal, frame.shape, spacing_mm=0.5, margin_mm=2.0)
    rec = Reconstructor(grid, cal, method)
    assert rec.add(frame, T_R_P) == frame.size
    vol = rec.volume(hole_fill_iterations=0, dtype=np.float32)
    p_R = (T_R_P @ np.append(cal.px_to_P([17.0, 12.0]), 1.0))[:3]
    # intensity-weighted centroid of (value - 0) over voxels equals the point (trilinear) or
    # lies within half a voxel diagonal of it (nearest)
    d = vol.data.astype(np.float64) * (vol.data > 0) * vol.weight
    ijk = np.argwhere(d > 0)
    cen = vol.voxel_to_R((ijk * d[tuple(ijk.T)][:, None]).sum(0) / d[tuple(ijk.T)].sum())
    tol = 1e-4 if method == "trilinear" else 0.5 * np.sqrt(3) * 0.5
    assert np.linalg.norm(cen - p_R) <= tol


def test_gelatin_rotary_scan_inclusion_centres_in_R() -> None:
    """Rotary scan −60..60° (2° steps) with the TRUE calibration: the six inclusions are
    segmented and their centroids compared with the truth mapped to R (T_R_W = T_W_R⁻¹).

    Tolerance: median 0.5 mm, worst 2 mm.  The centroid averages hundreds of voxels, so
    quantisation (1 mm voxels) is far below it; the elevation blur (beam FWHM 2.5-3 mm) is
    symmetric and does not shift a centroid; what remains is the speckle-driven irregularity
    of the segmented shapes.  Since the simulator's PSF was fitted to real TRUS recordings its
    speckle grain is 1.4 x 1.0 mm (it was 0.9 x 0.4 mm): seen at 0.2-0.7 mm here, and 1.7 mm
    for the small (4.5 mm), faint (-6 dB) inclusion deepest in the scan, whose half-maximum
    contour a handful of grains decide.
    """
    kin = TrusKinematics()
    world = SimProbeWorld(kin, scene="gelatin", seed=3)
    cal = _true_calibration(world)
    qs = [np.array([0.0, 0.0, np.deg2rad(a), 0.0]) for a in range(-60, 61, 2)]
    poses = [kin.fk(q) for q in qs]
    frames = [world.sim.render(world.T_W_R @ T, depth_mm=world.depth_mm)[0] for T in poses]
    vol = reconstruct(frames, poses, cal, spacing_mm=SPACING_MM)
    assert vol.metadata["calibration_id"] == "sim-truth"
    T_R_W = np.linalg.inv(world.T_W_R)
    spheres = [ph for ph in world.sim.scene.phantoms if isinstance(ph, Sphere)]
    truth = np.array([T_R_W[:3, :3] @ np.array(s.centre_W) + T_R_W[:3, 3] for s in spheres])
    blobs = segment_blobs(vol, 6)
    assert len(blobs) == 6
    idx, dist = match_points([b.centre_R_mm for b in blobs], truth)
    assert sorted(idx.tolist()) == list(range(6))
    assert float(np.median(dist)) < 0.5 * SPACING_MM, dist
    assert float(dist.max()) < 2.0 * SPACING_MM, dist
    # polarity matches the inclusion's echogenicity relative to the gelatin (0.05)
    for b, i in zip(blobs, idx, strict=True):
        assert b.polarity == (1 if spheres[i].scatter_amp > 0.05 else -1)


def test_incremental_partial_volume_is_valid() -> None:
    kin = TrusKinematics()
    world = SimProbeWorld(kin, scene="gelatin", seed=4)
    cal = _true_calibration(world)
    qs = [np.array([0.0, 0.0, np.deg2rad(a), 0.0]) for a in range(-20, 21, 4)]
    poses = [kin.fk(q) for q in qs]
    rec = Reconstructor(grid_for_sweep(poses, cal, spacing_mm=2.0), cal, "nearest")
    for T in poses[:4]:  # cancelled after 4 frames
        rec.add(world.sim.render(world.T_W_R @ T, depth_mm=world.depth_mm)[0], T)
    part = rec.volume()
    assert rec.n_frames == 4 and part.data.dtype == np.uint8
    assert 0 < part.covered.mean() < 1
    for T in poses[4:]:
        rec.add(world.sim.render(world.T_W_R @ T, depth_mm=world.depth_mm)[0], T)
    full = rec.volume()
    assert full.covered.sum() > part.covered.sum()
    assert rec.n_pixels_outside == 0
