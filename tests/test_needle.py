"""Needle-guide calibration (III-B) from a simulated stylet scan with known g, q."""

from __future__ import annotations

import numpy as np

from calib.kinematics import TrusKinematics
from calib.needle import NeedleGuideCalibration, calibrate_needle_guide, fit_line_pca
from calib.reconstruct import SliceCalibration, reconstruct, sector_mask
from simulators.probe_world import SimProbeWorld
from simulators.ultrasound import stylet_scene


def test_fit_line_pca_exact() -> None:
    t = np.linspace(-10, 10, 21)
    d = np.array([1.0, 2.0, -2.0]) / 3.0
    ln = fit_line_pca(np.array([1.0, 2.0, 3.0]) + t[:, None] * d)
    assert abs(abs(float(ln.direction @ d)) - 1.0) < 1e-12
    assert ln.rms_mm < 1e-12 and abs(ln.length_mm - 20.0) < 1e-9


def test_offset_lambda_for_other_needle_lengths() -> None:
    nc = NeedleGuideCalibration(np.array([0.0, 0.0, 2.0]), np.array([1.0, 2.0, 3.0]), 200.0)
    assert nc.offset_mm(180.0) == -20.0
    np.testing.assert_allclose(nc.tip_P(180.0), [1.0, 2.0, -17.0])


def test_stylet_scan_recovers_known_guide() -> None:
    """True guide (g, q) in P; the stylet is implanted at joints q_ins (its distal end at q);
    a rotary scan ±15° (1° steps) at 0.5 mm is reconstructed with the TRUE probe calibration.

    Tolerances: direction 1.5° (seen: ~0.6°, the wire's elevation blur of ~3 mm FWHM spans only
    a few slices), point 1.0 mm (seen ~0.35 mm, mostly along g: the end estimate from the
    half-amplitude crossing of a speckled profile), length 25 ± 1.5 mm.
    """
    kin = TrusKinematics()
    world = SimProbeWorld(kin, scene="gelatin", seed=5)
    pm = world.probe
    sx, sy = pm.scales(world.depth_mm)
    mask = sector_mask((pm.height_px, pm.width_px), pm.isocenter_px, sx, sy,
                       0.5 * pm.array_length_mm, world.depth_mm)
    cal = SliceCalibration(pm.T_P_I, sx, sy, pm.isocenter_px, mask, "sim-truth")
    g_P = np.array([0.12, 0.02, 1.0])
    g_P /= np.linalg.norm(g_P)
    q_P = np.array([40.0, 0.8, 36.0])
    q_ins = np.array([0.0, 0.0, 0.0, 5.0])
    T_ins = kin.fk(q_ins)
    T_W_P = world.T_W_R @ T_ins
    q_W = T_W_P[:3, :3] @ q_P + T_W_P[:3, 3]
    g_W = T_W_P[:3, :3] @ g_P
    world.sim.scene = stylet_scene(tuple(q_W - 25.0 * g_W), tuple(g_W))
    qs = [q_ins + np.array([0.0, 0.0, np.deg2rad(a), 0.0]) for a in np.arange(-15.0, 15.5, 1.0)]
    poses = [kin.fk(q) for q in qs]
    frames = [world.sim.render(world.T_W_R @ T, depth_mm=world.depth_mm)[0] for T in poses]
    vol = reconstruct(frames, poses, cal, spacing_mm=0.5)
    nc, fit = calibrate_needle_guide(vol, T_ins)
    angle_deg = np.degrees(np.arccos(min(1.0, float(nc.g_P @ g_P))))
    assert angle_deg < 1.5
    assert np.linalg.norm(nc.q_P - q_P) < 1.0
    assert abs(fit.length_mm - 25.0) < 1.5
    assert nc.probe_calibration_id == "sim-truth"
    assert np.all(np.linalg.eigvalsh(nc.cov_q_P) > 0.0)
