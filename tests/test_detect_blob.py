"""calib.blobs.detect_blob: the instrument rod's centre of gravity G vs the true point M."""

from __future__ import annotations

import numpy as np
import pytest

from calib.blobs import detect_blob
from simulators.ultrasound import ProbeModel, UltrasoundSimulator, image_pose_for_point, rod_scene

PROBE = ProbeModel()


@pytest.mark.slow
def test_rod_centroid_many_poses() -> None:
    """Rod at 0-40° from the plane normal (elliptical cross-sections), depths 40-100 mm,
    gains -6..+12 dB.

    Tolerances, in mm because the speckle that moves G has a size in mm (1.4 x 1.0 mm grain,
    the PSF fitted to real TRUS recordings): 0.25 mm per frame, 0.12 mm RMS.  The blob is
    3-4 mm across; speckle inside it and at its rim moves G by a fraction of a grain (measured
    0.07 mm RMS, 0.21 mm max; 0.7 px RMS).  Vitrani report model residuals of ~1-2 px, so this
    error is below what the method needs."""
    rng = np.random.default_rng(7)
    errs = []
    for i in range(32):
        depth = (40.0, 60.0, 80.0, 100.0)[i % 4]
        tilt, az = np.deg2rad(rng.uniform(0, 40)), rng.uniform(0, 2 * np.pi)
        d = (np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt))
        sim = UltrasoundSimulator(rod_scene(tuple(30 * np.array(d)), d), PROBE, seed=i)
        T_W_I = image_pose_for_point((0.0, 0.0, 0.0),
                                     (rng.uniform(-15, 15), depth * rng.uniform(0.3, 0.8)),
                                     np.eye(3))
        img, tr = sim.render(T_W_I @ np.linalg.inv(PROBE.T_P_I), depth_mm=depth,
                             gain_db=float(rng.uniform(-6, 12)))
        assert tr.blob is not None
        det = detect_blob(img)
        assert det is not None, i
        sx, sy = PROBE.scales(depth)
        e = float(np.hypot((det.centroid_px[0] - tr.blob.centre_px[0]) * sx,
                           (det.centroid_px[1] - tr.blob.centre_px[1]) * sy))
        assert e < 0.25, (i, e)
        errs.append(e)
    assert np.sqrt(np.mean(np.square(errs))) < 0.12


def test_none_without_blob() -> None:
    rng = np.random.default_rng(1)
    sim = UltrasoundSimulator(rod_scene((0.0, 0.0, 30.0), (0.0, 0.0, 1.0)), PROBE, seed=1)
    # Rod far outside the plane: water, rulers only.
    T_W_I = image_pose_for_point((200.0, 0.0, 0.0), (0.0, 30.0), np.eye(3))
    water, tr = sim.render(T_W_I @ np.linalg.inv(PROBE.T_P_I), depth_mm=60.0)
    assert tr.blob is None
    for img in (np.zeros((576, 720), np.uint8), np.full((576, 720), 255, np.uint8),
                rng.integers(0, 256, (576, 720), dtype=np.uint8), water):
        assert detect_blob(img) is None


def test_input_validation() -> None:
    with pytest.raises(TypeError, match="uint16"):
        detect_blob(np.zeros((576, 720), np.uint16))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="sigma_px"):
        detect_blob(np.zeros((576, 720), np.uint8), sigma_px=0.0)
