"""calib.scale.detect_scale: s_x, s_y read from the rulers vs the probe model (Kim II-C)."""

from __future__ import annotations

import numpy as np
import pytest

from calib.scale import DEFAULT_LAYOUT, detect_scale
from simulators.ultrasound import (
    PIXEL_ASPECT,
    ProbeModel,
    UltrasoundSimulator,
    plane_tank_scene,
    probe_pose_for_plane,
)

PROBE = ProbeModel()


@pytest.mark.parametrize("depth", [40.0, 60.0, 80.0, 100.0])
def test_scales_every_depth(depth: float) -> None:
    """Relative error < 1e-4: the ticks are anti-aliased at sub-pixel positions and the fit
    spans the whole ruler (8-21 ticks), so only 8-bit quantisation of the tick edges is left
    (measured ~1e-6).  1e-4 of a 50 mm depth is 5 µm, negligible against the calibration."""
    sim = UltrasoundSimulator(plane_tank_scene(), PROBE, seed=2)
    T = probe_pose_for_plane(PROBE, sim.scene.phantoms[0], 0.5 * depth, 0.1)  # type: ignore[arg-type]
    for gain in (-6.0, 12.0):
        img, tr = sim.render(T, depth_mm=depth, gain_db=gain)
        s = detect_scale(img)
        assert s is not None
        assert s.sx_mm_per_px == pytest.approx(tr.sx_mm_per_px, rel=1e-4)
        assert s.sy_mm_per_px == pytest.approx(tr.sy_mm_per_px, rel=1e-4)
        assert s.sx_mm_per_px / s.sy_mm_per_px == pytest.approx(PIXEL_ASPECT, rel=2e-4)
        assert s.depth.n_ticks == int(depth / DEFAULT_LAYOUT.tick_spacing_mm) + 1
        assert s.depth.first_tick_px == pytest.approx(PROBE.isocenter_px[1], abs=0.05)


def test_none_without_rulers() -> None:
    rng = np.random.default_rng(0)
    assert detect_scale(np.zeros((576, 720), np.uint8)) is None
    assert detect_scale(np.full((576, 720), 255, np.uint8)) is None
    assert detect_scale(rng.integers(0, 256, (576, 720), dtype=np.uint8)) is None


def test_input_validation() -> None:
    with pytest.raises(ValueError, match="ruler bands"):
        detect_scale(np.zeros((100, 100), np.uint8))
    with pytest.raises(ValueError, match="2-D"):
        detect_scale(np.zeros((576,), np.uint8))
