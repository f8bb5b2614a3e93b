"""calib.probe end to end on the ultrasound simulator (Kim et al. 2013, III-A and II-C..E).

The plane tank in W, the robot base T_W_R of tests/test_calib_probe.py (x_R pointing down at
the plane, RCM 45 mm above it), 24 planned poses (4 of them also at the 80 mm depth setting
for eq. 3-4), frames rendered at T_W_R · F(θ_i), lines found by calib.lines.detect_line,
scales read off the rendered scale bars by calib.scale.detect_scale.

Tolerances, derived from the noise: detect_line measures ~0.06 px offset and ~0.035° angle RMS
on these frames (bench/detect.py, and checked below). Propagated through the refinement's
covariance that is σ ≈ 0.02-0.04° per rotation axis, 0.03-0.1 mm per offset axis and
0.15-0.4 px for O (the std devs the result reports). The asserts are ~4σ of those: rotation
0.25°, offset 0.4 mm, O 1.5 px. The sequential method is ~2-4x worse (bench), so it gets
0.6° / 0.6 mm / 1.5 px. Scales from the rulers: the simulator draws ticks at the true scales
with anti-aliasing, so 1e-4 relative (far below the 0.2 % goal) is asserted.
"""

from __future__ import annotations

import numpy as np
import pytest

from calib.lines import detect_line
from calib.probe import LineObservation, Scales, calibrate_probe, scales_from_scale_bars
from calib.scale import detect_scale
from calib.transforms import pose_difference
from simulators.ultrasound import UltrasoundSimulator, plane_tank_scene
from tests.test_calib_probe import D_R, N_R, SCALES, T_W_R, TRUTH, X0_CAD, plan, predict_line_px


@pytest.fixture(scope="module", params=[11, 12])
def frames(request: pytest.FixtureRequest) -> tuple[list[LineObservation], dict[float, Scales],
                                                    list[float]]:
    seed = int(request.param)
    sim = UltrasoundSimulator(plane_tank_scene(), TRUTH, seed=seed)
    pl = plan(seed)
    obs: list[LineObservation] = []
    offs: list[float] = []
    scales: dict[float, Scales] = {}
    for T, depths in zip(pl.T_R_P, pl.depths_mm, strict=True):
        for D in depths:
            img, tr = sim.render(T_W_R @ T, depth_mm=D)
            det = detect_line(img)
            assert det is not None
            # The simulator's truth line is the one calib.probe predicts from the true model.
            line = predict_line_px(T, TRUTH.T_P_I, TRUTH.isocenter_px, SCALES[D], N_R, D_R)
            assert line is not None and tr.line is not None
            nrm = np.array([-line[1][1], line[1][0]])
            assert abs((np.asarray(tr.line.point_px) - line[0]) @ nrm) < 1e-6
            offs.append(float((np.asarray(det.point_px) - line[0]) @ nrm))
            if D not in scales:
                sd = detect_scale(img)
                assert sd is not None
                scales[D] = scales_from_scale_bars(sd)
            obs.append(LineObservation.from_detection(T, det, D))
    return obs, scales, offs


def test_detection_noise_is_as_assumed(frames: tuple[list[LineObservation],
                                                     dict[float, Scales], list[float]]) -> None:
    _, _, offs = frames
    assert np.sqrt(np.mean(np.square(offs))) < 0.15


def test_scales_from_rulers(frames: tuple[list[LineObservation], dict[float, Scales],
                                          list[float]]) -> None:
    _, scales, _ = frames
    for D, s in scales.items():
        assert s.sx_mm_per_px == pytest.approx(SCALES[D].sx_mm_per_px, rel=1e-4)
        assert s.sy_mm_per_px == pytest.approx(SCALES[D].sy_mm_per_px, rel=1e-4)


def test_whole_chain_recovers_the_truth(frames: tuple[list[LineObservation],
                                                      dict[float, Scales], list[float]]) -> None:
    obs, scales, _ = frames
    cal = calibrate_probe(obs, scales, X0_CAD)
    seq = cal.sequential
    s_dt, s_da = pose_difference(seq.T_P_I, TRUTH.T_P_I)
    dt, da = pose_difference(cal.T_P_I, TRUTH.T_P_I)
    assert np.degrees(s_da) < 0.6
    assert s_dt < 0.6
    assert np.max(np.abs(seq.O_px - TRUTH.isocenter_px)) < 1.5
    assert np.degrees(da) < 0.25
    assert dt < 0.4
    assert np.max(np.abs(cal.O_px - TRUTH.isocenter_px)) < 1.5
    assert cal.observability.observable
    # Residuals: 0.06 px ≈ 0.008 mm, plus the angle error at ±150 px: ~0.01 mm RMS.
    assert cal.residual_rms_mm < 0.05
    # Reported std devs are of the size the tolerances above were derived from.
    assert cal.std_devs["rot_x_I_deg"] < 0.08
    assert cal.std_devs["x_P_x"] < 0.2
    plane_err = np.degrees(np.arccos(min(1.0, float(cal.plane_n_R @ N_R))))
    assert plane_err < 0.05
    assert cal.plane_d_mm == pytest.approx(D_R, abs=0.3)
