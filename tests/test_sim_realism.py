"""The simulator against real frames: what the detectors depend on must look alike.

Reference: PLUS Toolkit's recordings in tests/data/plus (a TRUS probe in a water tank imaging an
N-wire phantom, 640x480 at PLUS's calibrated 0.2666 x 0.2638 mm/px; a prostate phantom,
640x480 at 0.3 mm/px).  Simulated: trusbot's default probe model, beam and scenes.  Each
figure is compared in physical units (mm, gray levels of an 8-bit display) and the test fails
when the simulator drifts outside the band stated, so a change that makes the simulator's
frames easier (or harder) than a scanner's is seen.

Bands: the two real probes are not our probe, so the figures cannot agree exactly; each band
is wide enough for the spread between real frames and narrow enough that the simulator's
first PSF (half these widths, a speckle grain of 0.9 x 0.4 mm) and its speckled water (median
14 gray levels) fall outside it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from calib.blobs import find_blobs
from drivers.sequence_io import read_sequence, reorient
from simulators.ultrasound import (
    ProbeModel,
    UltrasoundSimulator,
    gelatin_scene,
    image_pose_for_point,
    plane_tank_scene,
    probe_pose_for_plane,
    string_grid_scene,
)
from simulators.ultrasound.realism import (
    background_level,
    echo_size_mm,
    speckle_contrast,
    speckle_grain_mm,
)

DATA = Path(__file__).parent / "data" / "plus"
NWIRE_SPACING = (0.266593, 0.263840)  # PLUS's spacing calibration of these recordings
PROSTATE_SPACING = (0.3, 0.3)  # the recording's ElementSpacing
PROBE = ProbeModel()


def _nwire_frames() -> NDArray[np.uint8]:
    seq = read_sequence(DATA / "USTC_FrameGrabber_ProbeRotationData.igs.mha")
    return np.ascontiguousarray(reorient(seq.images, seq.image_orientation))


@pytest.fixture(scope="module")
def real() -> dict[str, float]:
    frames = _nwire_frames()
    sizes = []
    backgrounds = []
    for img in frames[::5]:
        blobs = find_blobs(img, spacing_mm_per_px=0.26)[:6]
        sizes += [echo_size_mm(img, b.centroid_px, NWIRE_SPACING, 1.0, 12) for b in blobs]
        backgrounds.append(background_level(img[40:340, 50:600]))
    seq = read_sequence(DATA / "Prostate10_video.igs.mha")
    grains = [speckle_grain_mm(im[200:300, 380:460], PROSTATE_SPACING) for im in seq.images]
    contrasts = [speckle_contrast(im[200:300, 380:460]) for im in seq.images]
    s = np.median(np.array(sizes), axis=0)
    bg = np.median(np.array(backgrounds), axis=0)
    return {"wire_lateral_mm": float(s[0]), "wire_axial_mm": float(s[1]),
            "water_median": float(bg[0]), "water_p95": float(bg[1]),
            "grain_lateral_mm": float(np.median([g.lateral_mm for g in grains])),
            "grain_axial_mm": float(np.median([g.axial_mm for g in grains])),
            "speckle_contrast": float(np.median(contrasts))}


def test_real_reference_figures(real: dict[str, float]) -> None:
    """What the recordings show (the figures the simulator was fitted to)."""
    assert 1.5 < real["wire_lateral_mm"] < 2.5 and 1.2 < real["wire_axial_mm"] < 2.0, real
    assert real["water_median"] <= 2 and real["water_p95"] <= 10, real
    assert 1.2 < real["grain_lateral_mm"] < 2.6 and 0.9 < real["grain_axial_mm"] < 3.0, real
    assert 0.18 < real["speckle_contrast"] < 0.4, real


def test_wire_echo_size(real: dict[str, float]) -> None:
    """A 0.36 mm string in water (the string grid) against the N-wire phantom's wires: the
    system's point spread function as displayed, saturation included.  Band: 0.6-1.6 times
    the real widths (measured 1.3 and 1.1)."""
    sim = UltrasoundSimulator(string_grid_scene(), PROBE, seed=5)
    Rg = np.column_stack([(1.0, 0.0, 0.0), (0.0, 0.0, -1.0), (0.0, 1.0, 0.0)])
    sizes = []
    for depth, y in ((60.0, 30.0), (80.0, 45.0)):
        T = image_pose_for_point((0.0, 0.0, 10.0), (0.0, y), Rg) @ np.linalg.inv(PROBE.T_P_I)
        img, tr = sim.render(T, depth)
        sx, sy = PROBE.scales(depth)
        sizes += [echo_size_mm(img, b.centre_px, (sx, sy), 0.0, 30) for b in tr.blobs
                  if b.in_view]
    lat, ax = np.median(np.array(sizes), axis=0)
    assert 0.6 <= lat / real["wire_lateral_mm"] <= 1.6, (lat, real)
    assert 0.6 <= ax / real["wire_axial_mm"] <= 1.6, (ax, real)


def test_water_is_black(real: dict[str, float]) -> None:
    """Water is anechoic: the scanner leaves it at its floor (median within 3 gray levels of
    the real, 95th percentile no more than 5 above it), away from the plane and its copies."""
    sim = UltrasoundSimulator(plane_tank_scene(), PROBE, seed=2)
    plane = sim.scene.phantoms[0]
    T = probe_pose_for_plane(PROBE, plane, 50.0, np.deg2rad(5.0), 0.0)
    img, tr = sim.render(T, 80.0)
    assert tr.line is not None
    v = int(tr.line.point_px[1])
    med, p95 = background_level(img[60:v - 40, 200:520])
    assert abs(med - real["water_median"]) <= 3, (med, real)
    assert p95 <= real["water_p95"] + 5, (p95, real)


def test_tissue_speckle(real: dict[str, float]) -> None:
    """Gelatin against the prostate phantom's gland: lateral grain (autocorrelation FWHM)
    within 0.5-2 times the real, axial grain within 0.35-2 times, speckle contrast within 35 %.

    The axial band is wider because the two real scanners disagree: the N-wire recording's
    wires (1.6 mm above half height, saturated) imply an axial PSF sigma of about 0.5 mm,
    which gives a 1.0 mm grain, while the prostate recording's grain is 2.3 mm along the beam
    (an older, lower-frequency or smoothed display).  The simulator follows the wires (its
    axial grain 1.0 mm); its first PSF (0.4 mm) fails even this band."""
    sim = UltrasoundSimulator(gelatin_scene(), PROBE, seed=3)
    T = image_pose_for_point((0.0, 0.0, 30.0), (0.0, 30.0), np.eye(3))
    grains, contrasts = [], []
    for k in range(3):
        img, _ = sim.render(T @ np.linalg.inv(PROBE.T_P_I), 60.0, gain_db=float(k))
        region = img[100:180, 300:420]
        grains.append(speckle_grain_mm(region, PROBE.scales(60.0)))
        contrasts.append(speckle_contrast(region))
    lat = float(np.median([g.lateral_mm for g in grains]))
    ax = float(np.median([g.axial_mm for g in grains]))
    assert 0.5 <= lat / real["grain_lateral_mm"] <= 2.0, (lat, real)
    assert 0.35 <= ax / real["grain_axial_mm"] <= 2.0, (ax, real)
    c = float(np.median(contrasts))
    assert abs(c / real["speckle_contrast"] - 1.0) <= 0.35, (c, real)
