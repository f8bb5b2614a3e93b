"""calib.lines.detect_line against the simulator's true line (Kim III-A pipeline)."""

from __future__ import annotations

import numpy as np
import pytest

from calib.lines import LineDetection, LineDetectorSettings, detect_line
from simulators.ultrasound import (
    PlaneRig,
    ProbeModel,
    RenderTruth,
    UltrasoundSimulator,
    image_pose_for_plane,
    plane_tank_scene,
    probe_pose_for_plane,
)

PROBE = ProbeModel()
CENTRE_U = 359.5


@pytest.fixture(scope="module")
def sim() -> UltrasoundSimulator:
    return UltrasoundSimulator(plane_tank_scene(), PROBE, seed=21)


def _plane(sim: UltrasoundSimulator) -> PlaneRig:
    ph = sim.scene.phantoms[0]
    assert isinstance(ph, PlaneRig)
    return ph


def errors(det: LineDetection, tr: RenderTruth) -> tuple[float, float]:
    """(offset px, angle deg): distance from the true line's point at the centre column to the
    detected line, and the angle between the directions."""
    tl = tr.line
    assert tl is not None
    (pu, pv), (du, dv) = tl.point_px, tl.direction_px
    t = (CENTRE_U - pu) / du
    off = abs(det.distance_px(pu + t * du, pv + t * dv))
    eu, ev = det.direction_px
    ang = float(np.degrees(np.arccos(min(1.0, abs(eu * du + ev * dv)))))
    return off, ang


def test_seeded_poses_gains_depths(sim: UltrasoundSimulator) -> None:
    """Incidence 0-20° (the paper's limit) in any tilt direction, depth 40-100 mm, gain -6..+12 dB.

    Tolerances: per frame 0.5 px and 0.3°; RMS 0.2 px and 0.1°.  The bench measures about
    0.04 px and 0.03° RMS, so these leave room for other seeds; 0.5 px per frame is still far
    below the ~1 px (0.1-0.2 mm) that would matter for eq. 3-4 and eq. 12."""
    plane = _plane(sim)
    rng = np.random.default_rng(2024)
    offs, angs = [], []
    for i in range(48):
        depth = (40.0, 60.0, 80.0, 100.0)[i % 4]
        inc = np.deg2rad(20.0) * (i % 6) / 5.0
        T = probe_pose_for_plane(PROBE, plane, depth * rng.uniform(0.2, 0.85), inc,
                                 rng.uniform(0, 2 * np.pi), lateral_mm=rng.uniform(-5, 5))
        img, tr = sim.render(T, depth_mm=depth, gain_db=float(rng.uniform(-6.0, 12.0)))
        det = detect_line(img)
        assert det is not None, f"missed frame {i}: depth {depth}, incidence {inc:.3f} rad"
        off, ang = errors(det, tr)
        assert off < 0.5, (i, off)
        assert ang < 0.3, (i, ang)
        assert np.hypot(*det.direction_px) == pytest.approx(1.0)
        assert det.direction_px[0] >= 0.0
        assert det.residual_rms_px < 1.5
        offs.append(off)
        angs.append(ang)
    assert np.sqrt(np.mean(np.square(offs))) < 0.2
    assert np.sqrt(np.mean(np.square(angs))) < 0.1


def test_steep_line_uses_rows() -> None:
    """A synthetic Gaussian ridge at 70° from +u (fit along rows): 0.05 px, 0.05°.

    By default lines steeper than 60° are not searched (a plane that steep sends no specular
    echo back to the array); max_angle_deg opens the search to them."""
    h, w = 576, 720
    ang = np.deg2rad(70.0)
    d = np.array([np.cos(ang), np.sin(ang)])
    n = np.array([-d[1], d[0]])
    p = np.array([350.3, 280.7])
    vv, uu = np.mgrid[0:h, 0:w]
    dist = (uu - p[0]) * n[0] + (vv - p[1]) * n[1]
    rng = np.random.default_rng(1)
    img = 20 + 180 * np.exp(-0.5 * (dist / 2.0) ** 2) + rng.normal(0, 4, (h, w))
    frame = np.clip(img, 0, 255).astype(np.uint8)
    assert detect_line(frame) is None
    det = detect_line(frame, settings=LineDetectorSettings(max_angle_deg=80.0))
    assert det is not None
    assert abs(det.distance_px(*p)) < 0.05
    assert np.degrees(np.arccos(abs(np.dot(det.direction_px, d)))) < 0.05


def test_none_without_a_line(sim: UltrasoundSimulator) -> None:
    rng = np.random.default_rng(3)
    h, w = 576, 720
    frames = {
        "blank": np.zeros((h, w), np.uint8),
        "saturated": np.full((h, w), 255, np.uint8),
        "uniform noise": rng.integers(0, 256, (h, w), dtype=np.uint8),
        "gaussian noise": np.clip(rng.normal(100, 30, (h, w)), 0, 255).astype(np.uint8),
    }
    T_W_I = image_pose_for_plane(_plane(sim), 150.0, 0.0)  # the plane is deeper than 100 mm
    for gain in (0.0, 12.0, 24.0):
        frames[f"water only, gain {gain}"] = sim.render(
            T_W_I @ np.linalg.inv(PROBE.T_P_I), depth_mm=100.0, gain_db=gain)[0]
    for name, img in frames.items():
        assert detect_line(img) is None, name


def test_roi_and_determinism(sim: UltrasoundSimulator) -> None:
    T = probe_pose_for_plane(PROBE, _plane(sim), 30.0, np.deg2rad(8.0), 0.3)
    img, tr = sim.render(T, depth_mm=60.0)
    a, b = detect_line(img), detect_line(img)
    assert a is not None
    assert a == b
    c = detect_line(img, roi=(100, 150, 620, 450))
    assert c is not None
    off, ang = errors(c, tr)
    assert off < 0.5
    assert ang < 0.3
    # A roi that misses the line finds nothing.
    v = int(tr.line.point_px[1]) if tr.line else 0
    assert detect_line(img, roi=(0, v + 60, 720, 576)) is None


def test_input_validation() -> None:
    with pytest.raises(TypeError, match="float64"):
        detect_line(np.zeros((576, 720)))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"\(576, 720, 3\)"):
        detect_line(np.zeros((576, 720, 3), np.uint8))
    with pytest.raises(ValueError, match=r"\(8, 720\)"):
        detect_line(np.zeros((8, 720), np.uint8))
    with pytest.raises(TypeError, match="list"):
        detect_line([[0]])  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="roi"):
        detect_line(np.zeros((576, 720), np.uint8), roi=(0, 0, 800, 100))
