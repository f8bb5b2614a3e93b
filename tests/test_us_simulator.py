"""Ultrasound simulator: geometry of the truth, determinism, image-formation effects, speed."""

from __future__ import annotations

import numpy as np
import pytest

from calib.lines import detect_line
from simulators.ultrasound import (
    PIXEL_ASPECT,
    BeamModel,
    PlaneRig,
    ProbeModel,
    Scene,
    Tube,
    UltrasoundSimulator,
    gelatin_scene,
    image_pose_for_plane,
    image_pose_for_point,
    plane_tank_scene,
    probe_pose_for_plane,
    rod_scene,
    string_grid_scene,
    stylet_scene,
)

PROBE = ProbeModel()
DEPTHS = (40.0, 60.0, 80.0, 100.0)
# Image frame looking straight down (-z_W) with x_I = x_W.
R_DOWN = np.column_stack([(1.0, 0.0, 0.0), (0.0, 0.0, -1.0), (0.0, 1.0, 0.0)])


@pytest.fixture(scope="module")
def plane_sim() -> UltrasoundSimulator:
    return UltrasoundSimulator(plane_tank_scene(), PROBE, seed=11)


def _plane(sim: UltrasoundSimulator) -> PlaneRig:
    ph = sim.scene.phantoms[0]
    assert isinstance(ph, PlaneRig)
    return ph


def test_probe_model_pixel_mapping_and_aspect() -> None:
    for d in DEPTHS:
        sx, sy = PROBE.scales(d)
        assert sx / sy == pytest.approx(PIXEL_ASPECT, rel=1e-12)  # 59/54, wider than tall
        uv = np.array([[0.0, 0.0], [719.0, 575.0], [123.4, 456.7]])
        p = PROBE.px_to_image_mm(uv, d)
        assert np.allclose(p[:, 2], 0.0)
        assert np.allclose(PROBE.image_mm_to_px(p, d), uv, atol=1e-9)
        assert np.allclose(PROBE.px_to_image_mm(np.array(PROBE.isocenter_px), d), 0.0)
        G = PROBE.G(d)
        q = G @ np.array([10.0, 20.0, 0.0, 1.0])
        assert np.allclose(q[:3], PROBE.T_P_I[:3, :3] @ (10 * sx, 20 * sy, 0) + PROBE.T_P_I[:3, 3])
    # Non-trivial mounting: image x axis within a few degrees of the probe axis z_P.
    ang = np.degrees(np.arccos(PROBE.T_P_I[2, 0]))
    assert 1.0 < ang < 5.0
    with pytest.raises(ValueError, match="55"):
        PROBE.setting(55.0)


def test_bad_inputs_are_refused(plane_sim: UltrasoundSimulator) -> None:
    T = probe_pose_for_plane(PROBE, _plane(plane_sim), 30.0, 0.0)
    with pytest.raises(ValueError, match="shape"):
        plane_sim.render(T[:3], depth_mm=60.0)
    bad = T.copy()
    bad[:3, :3] *= 2.0
    with pytest.raises(ValueError, match="rigid"):
        plane_sim.render(bad, depth_mm=60.0)
    with pytest.raises(ValueError, match="unknown depth"):
        plane_sim.render(T, depth_mm=70.0)


def test_frames_are_deterministic(plane_sim: UltrasoundSimulator) -> None:
    T = probe_pose_for_plane(PROBE, _plane(plane_sim), 30.0, np.deg2rad(7.0), 0.4)
    a, ta = plane_sim.render(T, depth_mm=60.0, gain_db=3.0)
    b, _ = plane_sim.render(T, depth_mm=60.0, gain_db=3.0)
    c, _ = UltrasoundSimulator(plane_tank_scene(), PROBE, seed=11).render(T, 60.0, 3.0)
    d, _ = UltrasoundSimulator(plane_tank_scene(), PROBE, seed=12).render(T, 60.0, 3.0)
    assert a.shape == (576, 720)
    assert a.dtype == np.uint8
    assert np.array_equal(a, b)
    assert np.array_equal(a, c)
    assert not np.array_equal(a, d)
    assert ta.line is not None
    assert ta.line.in_view


def test_outside_field_of_view_is_black_but_rulers(plane_sim: UltrasoundSimulator) -> None:
    T = probe_pose_for_plane(PROBE, _plane(plane_sim), 30.0, 0.0)
    for d in DEPTHS:
        img, tr = plane_sim.render(T, depth_mm=d)
        sx, sy = tr.sx_mm_per_px, tr.sy_mm_per_px
        x = (np.arange(720) - tr.isocenter_px[0]) * sx
        y = (np.arange(576) - tr.isocenter_px[1]) * sy
        outside = (np.abs(x)[None, :] > 27.5 + sx) | (y[:, None] > d + sy) | (y[:, None] < -sy)
        outside[:, 670:] = False  # depth ruler and focus marker
        outside[:30, :] = False  # lateral ruler
        outside[-22:, :] = False  # the scanner's title row
        outside[:, :12] = False  # its grey bar
        assert img[outside].max() == 0


def test_depth_scales_about_isocenter_eq3_eq4(plane_sim: UltrasoundSimulator) -> None:
    """Kim eq. 3-4 run on detected lines recovers the simulator's isocenter O.

    Lines of one pose at two depth settings are parallel, and their px distances from O scale
    as 1/s.  Tolerance 1 px: detected lines are good to ~0.1-0.2 px on the 1-3 mm thick,
    speckle-modulated echoes the simulator draws since it was fitted to real recordings
    (measured 0.04-0.23 px on these poses; see test_detect_line), and with three well-spread
    orientations eq. 4 amplifies that by at most a few times (1 px at 40 mm depth is 0.08 mm)."""
    plane = _plane(plane_sim)
    rows, rhs = [], []
    for az, inc in ((0.0, 0.3), (np.pi, 0.3), (0.0, 0.0), (np.pi / 2, 0.25)):
        T = probe_pose_for_plane(PROBE, plane, 25.0, inc, az)
        dets = []
        for d in (40.0, 80.0):
            img, tr = plane_sim.render(T, depth_mm=d)
            det = detect_line(img)
            assert det is not None
            dets.append((det, tr.sy_mm_per_px))
        (d1, s1), (d2, s2) = dets
        n = np.array(d1.normal_px)
        (a1, b1), (a2, b2) = d1.direction_px, d2.direction_px
        assert abs(a1 * b2 - b1 * a2) < 2e-3  # parallel
        rows.append((s1 - s2) * n)
        rhs.append((s1 * np.array(d1.point_px) - s2 * np.array(d2.point_px)) @ n)
    iso, *_ = np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)
    assert np.allclose(iso, PROBE.isocenter_px, atol=1.0)


def test_plane_echo_dims_and_widens_with_incidence(plane_sim: UltrasoundSimulator) -> None:
    """Kim III-A: the imaged line gets wider and dimmer as the incidence angle grows; by the
    paper's 20° limit the specular reflection is mostly gone (amplitude < 10 % of normal).

    The width grows as the beam's elevation thickness is seen across the tilted sheet: the
    echo's sigma along the beam is sqrt((cos θ σ_axial)² + (sin θ σ_elevation)² + t²/12); the
    measured ratio of 20° to 0° must follow the beam model's within 10 %."""
    plane = _plane(plane_sim)
    assert plane.amplitude(np.deg2rad(20.0)) < 0.1 * plane.amplitude(0.0)
    peaks, widths = [], []
    for inc_deg in (0.0, 10.0, 20.0):
        # Out-of-plane tilt: the line stays level in the image.
        T = probe_pose_for_plane(PROBE, plane, 30.0, np.deg2rad(inc_deg), np.pi / 2)
        img, tr = plane_sim.render(T, depth_mm=60.0, gain_db=-6.0)
        v = round(tr.line.point_px[1])
        prof = img[v - 30:v + 31, 200:520].astype(float).mean(axis=1)
        bg = np.median(prof[:10])
        peaks.append(prof.max() - bg)
        # The display is log-compressed, so a Gaussian echo is a parabola there: its width is
        # 1/sqrt(-curvature) of the top of the profile, whatever the peak height.
        top = np.flatnonzero(prof > bg + 0.6 * (prof.max() - bg))
        a = np.polyfit(top.astype(float), prof[top], 2)[0]
        widths.append(1.0 / np.sqrt(-a))
        assert abs(tr.line.incidence_rad - np.deg2rad(inc_deg)) < 1e-9
    assert peaks[0] > peaks[1] > peaks[2]
    b = plane_sim.scene.beam
    y = 30.0  # the sheet's depth in these frames

    def sigma(th: float) -> float:
        return float(np.sqrt((np.cos(th) * b.sigma_axial_mm) ** 2
                             + (np.sin(th) * float(b.sigma_elevation_mm(y))) ** 2
                             + plane.thickness_mm ** 2 / 12.0))

    expected = sigma(np.deg2rad(20.0)) / sigma(0.0)
    assert expected > 1.1
    assert widths[2] / widths[0] == pytest.approx(expected, rel=0.1)


def test_beam_thickness_string_out_of_plane() -> None:
    """A string parallel to the image plane is seen within about ±t/2 and not at 2t."""
    T_W_I = image_pose_for_point((0.0, 0.0, 0.0), (0.0, 30.0), R_DOWN)
    T_W_P = T_W_I @ np.linalg.inv(PROBE.T_P_I)
    fwhm = BeamModel().focus_fwhm_mm  # at the 30 mm focus
    peak = []
    for z in (0.0, 0.5 * fwhm, 2.0 * fwhm):
        # z_I = y_W here, so offset the string along y_W; it runs along x_W (in-plane).
        sim = UltrasoundSimulator(Scene([Tube((-20.0, z, 0.0), (20.0, z, 0.0), 0.18, 0.8,
                                              "string", "s")]), PROBE, seed=3)
        img, _ = sim.render(T_W_P, depth_mm=60.0)
        v = round(PROBE.isocenter_px[1] + 30.0 / PROBE.scales(60.0)[1])
        peak.append(float(img[v - 3:v + 4, 300:420].astype(float).mean(axis=1).max()))
    assert peak[0] > peak[1] + 10
    assert peak[1] > peak[2] + 10
    assert peak[2] < 60  # gone into the water's noise floor


def test_rod_cross_section_ellipse_when_oblique() -> None:
    T_W_P = image_pose_for_point((0.0, 0.0, 0.0), (0.0, 30.0), R_DOWN) @ np.linalg.inv(
        PROBE.T_P_I)
    # z_I = y_W: the rod along y_W crosses the plane at right angles.
    areas = []
    for tilt in (0.0, np.deg2rad(50.0)):
        d = (np.sin(tilt), np.cos(tilt), 0.0)
        sim = UltrasoundSimulator(rod_scene(tuple(30 * np.array(d)), d), PROBE, seed=4)
        img, tr = sim.render(T_W_P, depth_mm=60.0)
        b = tr.blob
        assert b is not None
        assert b.semi_axes_mm[0] == pytest.approx(1.5 / np.cos(tilt))
        areas.append(int(np.count_nonzero(img > 150)))
    # Geometrically the section grows by 1/cos 50° = 1.56 along its major axis; the displayed
    # echo adds the PSF (sigma 0.7 x 0.5 mm, fitted to real probes) and the beam's thickness
    # to both axes, so the bright area grows less: (2.33 + 1) / (1.5 + 1) = 1.33 at most.
    assert 1.1 * areas[0] < areas[1] < 1.56 * areas[0]


def test_other_phantoms_render_with_truth() -> None:
    T_W_P = image_pose_for_point((0.0, 0.0, 0.0), (0.0, 40.0), R_DOWN) @ np.linalg.inv(
        PROBE.T_P_I)
    img, tr = UltrasoundSimulator(gelatin_scene(), PROBE, seed=5).render(T_W_P, 80.0)
    kinds = {b.kind for b in tr.blobs}
    assert "inclusion" in kinds
    assert float(np.median(img[100:500, 250:450])) > 40  # gelatin scatters, water would not
    # String grid seen across its strings: bright dots where the truth says.
    Rg = np.column_stack([(1.0, 0.0, 0.0), (0.0, 0.0, -1.0), (0.0, 1.0, 0.0)])
    T = image_pose_for_point((0.0, 0.0, 10.0), (0.0, 30.0), Rg) @ np.linalg.inv(PROBE.T_P_I)
    img, tr = UltrasoundSimulator(string_grid_scene(), PROBE, seed=5).render(T, 60.0)
    seen = [b for b in tr.blobs if b.in_view]
    assert len(seen) >= 3
    for b in seen:
        u, v = (round(c) for c in b.centre_px)
        assert img[v - 2:v + 3, u - 2:u + 3].max() > 120
    # Stylet lying in the plane: a bright segment between its true end points.
    img, tr = UltrasoundSimulator(stylet_scene(), PROBE, seed=5).render(T_W_P, 60.0)
    (seg,) = tr.segments
    mid = np.rint(0.5 * (np.array(seg.p0_px) + np.array(seg.p1_px))).astype(int)
    assert img[mid[1] - 2:mid[1] + 3, mid[0]].max() > 180


def test_no_plane_in_view_truth(plane_sim: UltrasoundSimulator) -> None:
    T_W_I = image_pose_for_plane(_plane(plane_sim), 150.0, 0.0)  # plane beyond 100 mm
    _, tr = plane_sim.render(T_W_I @ np.linalg.inv(PROBE.T_P_I), depth_mm=100.0)
    assert tr.line is None


def test_speed_of_sound_stretches_depth() -> None:
    """In water at 20 °C (1482 m/s) the scanner, converting time at 1540 m/s, draws a plane at
    true depth y at y · 1540 / 1482: 3.9 % deeper.  The truth says where it is drawn, the rulers
    keep the scanner's scale, and the detected line agrees with the truth."""
    from calib.sound_speed import water_speed_of_sound

    c = water_speed_of_sound(20.0)
    depths = {}
    for speed in (1540.0, c):
        scene = plane_tank_scene()
        scene.speed_of_sound_m_s = speed
        sim = UltrasoundSimulator(scene, PROBE, seed=4)
        T = probe_pose_for_plane(PROBE, _plane(sim), 30.0, 0.0, 0.0)
        img, tr = sim.render(T, depth_mm=60.0)
        det = detect_line(img)
        assert det is not None and tr.line is not None
        assert abs(det.distance_px(*tr.line.point_px)) < 0.5
        depths[speed] = (tr.line.point_px[1] - PROBE.isocenter_px[1]) * tr.sy_mm_per_px
        assert tr.depth_scale == pytest.approx(speed / 1540.0)
        assert tr.sy_true_mm_per_px == pytest.approx(tr.sy_mm_per_px * speed / 1540.0)
    assert depths[1540.0] == pytest.approx(30.0, abs=0.05)
    assert depths[c] / depths[1540.0] == pytest.approx(1540.0 / c, rel=1e-4)
    with pytest.raises(ValueError, match="speed_of_sound_m_s"):
        plane_tank_scene().__class__(speed_of_sound_m_s=340.0)
