"""Hand-eye self-calibration against the ultrasound simulator's truth (Vitrani & Morel IV).

Rig: a UR5-sized arm (calib.arm6) holds the 3 mm, 300 mm rod along k_6 (tip 300 mm from O_6);
the TRUS probe model is fixed with its image plane horizontal 120 mm above the base, normal
down, turned r_z ≈ 175° like the paper's.  Base frame 0 = simulator world W.  For each planned
pose the rod is rendered crossing the plane (speckle, beam thickness, PSF), the blob is found by
calib.blobs.detect_blob and the 8 parameters are identified from 20 poses; 5 more validate.

Truth: the simulator's pixel mapping u = x_I / s_x + O_u, v = y_I / s_y + O_v makes the
eq. 3 frame P the image frame I moved to pixel (0, 0): T_P_I = Tr(O_u s_x, O_v s_y, 0), so
T_P_0 = T_P_I · T_I_W and k = 1 / s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from numpy.typing import NDArray

from calib.arm6 import Arm6
from calib.blobs import detect_blob
from calib.handeye import (
    HandEyeParams,
    HandEyeResult,
    plan_poses,
    predict,
    solve_handeye,
    validate,
)
from calib.transforms import homogeneous, invert_pose, rot_x, rot_y, rot_z, trans
from simulators.ultrasound import ProbeModel, UltrasoundSimulator, rod_scene

PROBE = ProbeModel()
ARM = Arm6(tip_offset_mm=300.0)
Q_HOME = np.array([0.0, -1.6, 1.6, -1.6, -1.6, 0.0])
T_W_I = homogeneous(rot_z(math.radians(175)) @ rot_x(math.pi) @ rot_x(math.radians(2))
                    @ rot_y(math.radians(-3)), (420.0, -60.0, 120.0))
T_W_P = T_W_I @ invert_pose(PROBE.T_P_I)


def truth_params(depth_mm: float) -> HandEyeParams:
    sx, sy = PROBE.scales(depth_mm)
    Ou, Ov = PROBE.isocenter_px
    return HandEyeParams.from_pose(trans((Ou * sx, Ov * sy, 0.0)) @ invert_pose(T_W_I),
                                   1.0 / sx, 1.0 / sy)


def region(depth_mm: float) -> tuple[float, float, float, float]:
    """Inner 80 % of the lateral field, 15-85 % of the depth (px)."""
    sx, sy = PROBE.scales(depth_mm)
    Ou, Ov = PROBE.isocenter_px
    hw = 0.5 * PROBE.array_length_mm / sx
    return (Ou - 0.8 * hw, Ov + 0.15 * depth_mm / sy, Ou + 0.8 * hw, Ov + 0.85 * depth_mm / sy)


def observe(T_0_6: NDArray[np.float64], depth_mm: float, gain_db: float = 0.0, seed: int = 3
            ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Render each pose, detect the blob: (measured (n, 2), true M (n, 2), blob area (n,))."""
    sim = UltrasoundSimulator(rod_scene(), PROBE, seed=seed)
    meas, true, area = [], [], []
    for T in T_0_6:
        k = T[:3, 2]
        sim.scene = rod_scene(tuple(T[:3, 3] + ARM.tip_offset_mm * k), tuple(k), 300.0, 3.0)
        img, tr = sim.render(T_W_P, depth_mm=depth_mm, gain_db=gain_db)
        det = detect_blob(img)
        assert det is not None and tr.blob is not None
        meas.append(det.centroid_px)
        true.append(tr.blob.centre_px)
        area.append(det.area_px)
    return np.array(meas), np.array(true), np.array(area, dtype=np.float64)


def initial_guess(truth: HandEyeParams, rng: np.random.Generator) -> HandEyeParams:
    """Off by ±20 mm, ±10° (the issue) and ±10 % in scale."""
    d = np.concatenate([rng.choice([-1.0, 1.0], 3) * 20.0,
                        rng.choice([-1.0, 1.0], 3) * math.radians(10.0),
                        truth.vector()[6:] * 0.1 * rng.choice([-1.0, 1.0], 2)])
    return HandEyeParams.from_vector(truth.vector() + d)


@dataclass(frozen=True)
class Run:
    truth: HandEyeParams
    T: NDArray[np.float64]
    meas: NDArray[np.float64]
    true: NDArray[np.float64]
    area: NDArray[np.float64]
    res: HandEyeResult


@pytest.fixture(scope="module")
def run60() -> Run:
    truth = truth_params(60.0)
    plan = plan_poses(truth, ARM, 25, region(60.0), q0=Q_HOME)
    T = plan.T_0_6
    meas, true, area = observe(T, 60.0)
    res = solve_handeye(T[:20], meas[:20], initial_guess(truth, np.random.default_rng(0)),
                        validation=(T[20:], meas[20:]))
    return Run(truth, T, meas, true, area, res)


def test_truth_frames_consistent(run60: Run) -> None:
    """The model at the simulator's truth reproduces the simulator's own M to 1e-9 px: the
    frame conventions (P at pixel (0, 0), k = 1/s, T_P_0) agree."""
    assert predict(run60.truth, run60.T) == pytest.approx(run60.true, abs=1e-9)


def test_recovers_all_8_parameters(run60: Run) -> None:
    """20 fit + 5 validation poses, initial guess off by 20 mm / 10° / 10 %.

    Noise: detect_blob's centroid error is ~0.3 px RMS (tests/test_detect_blob.py); the fit's
    a-posteriori σ̂ and covariance carry it to the parameters.  Each error must be within 4 σ
    (a 4σ two-sided excursion of any of 8 Gaussian parameters has probability < 0.05 %) plus a
    model-error allowance: the blob centroid of an oblique rod seen by a thick beam is not
    exactly M (up to ~1 px on single frames), which is a bias, not noise — 0.5 mm, 0.05°,
    0.2 % of scale.  Absolute bounds well inside the paper's experiment (errors < 2 mm):
    position ≤ 3 mm, angles ≤ 0.5°, scales ≤ 0.5 %; fit and validation RMS ≤ 1 px (the paper's
    ~1 px mean)."""
    res, truth = run60.res, run60.truth
    assert res.converged
    e = res.params.vector() - truth.vector()
    std = np.array(res.std)
    allow = np.array([0.5] * 3 + [math.radians(0.05)] * 3 + list(0.002 * truth.vector()[6:]))
    assert np.all(np.abs(e) <= 4.0 * std + allow), (e, std)
    assert np.max(np.abs(e[:3])) < 3.0
    assert np.degrees(np.max(np.abs(e[3:6]))) < 0.5
    assert np.max(np.abs(e[6:] / truth.vector()[6:])) < 0.005
    assert res.residual_rms_px < 1.0
    assert res.validation is not None
    assert res.validation.rms_px < 1.0
    assert res.validation.max_norm_mm < 1.9  # paper: max 1.88 mm


def test_gain_changes_blob_size_not_centroid(run60: Run) -> None:
    """Paper IV-C-1: +20 dB gain makes the blob bigger but the calibration still predicts it:
    validation of the 0 dB calibration on 20 dB frames within 1 px RMS (same bound as above),
    blob area at least 20 % larger on average."""
    res, T, area0 = run60.res, run60.T, run60.area
    meas20, _, area20 = observe(T, 60.0, gain_db=20.0)
    err = validate(res.params, T, meas20)
    assert err.rms_px < 1.0
    assert float(np.mean(area20)) > 1.2 * float(np.mean(area0))


def test_depth_ratio_scales_kx_ky() -> None:
    """Paper IV-C-2: halving the depth (80 → 40 mm) doubles k_x and k_y (the paper found 2.03
    and 1.97).  The simulator's scales are exactly ∝ 1/D, so the ratio's error is the fits'
    scale error (≤ 0.5 % each, as above): within 1 %.  12 poses at 40 mm (smaller field, the
    paper used 9), 20 at 80 mm."""
    ks = {}
    for depth, n in ((80.0, 20), (40.0, 12)):
        truth = truth_params(depth)
        plan = plan_poses(truth, ARM, n, region(depth), q0=Q_HOME)
        meas, _, _ = observe(plan.T_0_6, depth)
        res = solve_handeye(plan.T_0_6, meas, initial_guess(truth, np.random.default_rng(1)))
        assert res.converged
        ks[depth] = res.params.vector()[6:]
    ratio = ks[40.0] / ks[80.0]
    assert ratio == pytest.approx((2.0, 2.0), rel=0.01)
