"""Three defects of the probe calibration (issue 16, item 5), each against ground truth.

1. Observability: column-normalising the Jacobian before its SVD turned columns of rounding
   noise into unit columns, so a pose set that determines nothing (translations along the
   probe axis only) looked observable and eq. 9 then "did not converge". Now a column is
   compared with its parameter's physical scale first (``calib.probe.observability``).
2. The CAD offset (``cad.offset_mm`` of OBS.json) was never used by the solve: now the CAD's
   ``T_P_I = [X_0 x_0]`` is the joint refinement's second start (``calib.probe.pipeline``).
3. No held-out error: now cross-validation over the poses (``calib.probe.heldout``) gives the
   error of the lines of poses kept out of the fit, in mm, in the result, CAL.json and the CLI.

The rig, the truth and the noise model are those of tests/test_calib_probe.py: ``noisy`` moves
each line by 0.06 px along its normal and turns it by 0.035° (RMS), the simulator detector's
measured noise.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from calib.probe import (
    LineObservation,
    UnobservableError,
    analyse_jacobian,
    calibrate_probe,
    coplanarity_system,
    require_observable,
)
from calib.probe.model import line_direction_mm, pose_groups, so3_exp
from calib.probe.observability import DEFAULT_MIN_EXCITATION, DEFAULT_MIN_RELATIVE_SV
from calib.probe.refine import PlaneModel
from calib.transforms import pose_difference
from config.models import ProbeCadSettings
from daemon.guidance.probe_job import (
    ProbeObservations,
    cad_T_P_I,
    observations_document,
    solve_observations,
)
from simulators.ultrasound import make_pose
from tests.test_calib_probe import (
    D_R,
    KIN,
    N_R,
    SCALES,
    T_CAD,
    TRUST_O,
    TRUTH,
    X0_CAD,
    exact_obs,
    noisy,
    plan,
    planned_obs,
)

ROT = ("rot_x_I", "rot_y_I", "rot_z_I")


def truth_residuals(obs: list[LineObservation]) -> np.ndarray:
    """(n_obs, 2) point-to-plane distances (mm) of the observations' two points under the TRUE
    calibration and plane: the detection noise itself, projected as the residuals are."""
    m = PlaneModel.build(obs, TRUTH.T_P_I[:3, :3], N_R, np.asarray(TRUTH.isocenter_px),
                         SCALES, False, False, 150.0)
    return m.residuals(m.seed(TRUTH.T_P_I[:3, 3], D_R)).reshape(-1, 2)


# -- 1. observability ----------------------------------------------------------------------
def _along_probe_axis(joint_noise_deg: float = 0.0) -> list[LineObservation]:
    """8 poses that differ only by the insertion d (translations along the probe axis), the
    line seen at 60 mm, 0.1° line-angle noise; optionally the rotations off by a little."""
    rng = np.random.default_rng(0)
    obs = []
    for k in range(8):
        q = np.deg2rad([8.0, -5.0, 6.0]) + np.deg2rad(rng.normal(0.0, joint_noise_deg, 3))
        obs.append(exact_obs(KIN.fk((*q, 5.0 + 3.0 * k)), 60.0))
    return noisy(obs, rng, off_px=0.06, ang_deg=0.1)


def test_translations_along_the_probe_axis_leave_X_free_in_truth() -> None:
    """The ground truth behind the next test: with one rotation R for every pose, each triple
    product of eq. 6 is det(l_i, l_j, l_k) = 0 for ANY X (the l_i lie in the image plane), so
    eq. 9 cannot determine X: the truth and X turned 30° fit the lines equally (exactly)."""
    obs = _along_probe_axis()
    groups = pose_groups(obs)
    R = np.stack([obs[g[0]].T_R_P[:3, :3] for g in groups])
    ell = np.stack([line_direction_mm(obs[g[0]].direction_px, SCALES[60.0]) for g in groups])
    for X in (TRUTH.T_P_I[:3, :3], TRUTH.T_P_I[:3, :3] @ so3_exp(np.deg2rad([30.0, -20.0, 10.0]))):
        g, f = coplanarity_system(R, ell, X)
        assert np.max(np.abs(f)) < 1e-15
        assert np.max(np.linalg.norm(g, axis=0)) < 1e-15 * np.sqrt(len(g))
        # ...while column normalisation (the old criterion) made that noise look well posed:
        sv = np.linalg.svd(g / np.linalg.norm(g, axis=0), compute_uv=False)
        assert sv[-1] / sv[0] > DEFAULT_MIN_RELATIVE_SV


@pytest.mark.parametrize("joint_noise_deg", [0.0, 0.05])
def test_translations_along_the_probe_axis_are_refused_naming_X(joint_noise_deg: float) -> None:
    """Refused as unobservable, naming every rotation of X (before: 'did not converge … is X0
    within a few degrees'); also when the joints scatter by 0.05° (the symmetry is broken only
    by that noise: the eq. 9 columns are ~1e-6 of their scale)."""
    with pytest.raises(UnobservableError) as ei:
        calibrate_probe(_along_probe_axis(joint_noise_deg), SCALES, X0_CAD, O_px=TRUST_O)
    assert set(ei.value.parameters) == set(ROT)
    assert "did not converge" not in str(ei.value)
    assert "does not excite rot_x_I" in str(ei.value)


def test_a_column_of_rounding_noise_is_named() -> None:
    """A Jacobian whose third column is rounding noise: flagged against its physical scale
    (or, columns of one unit, against σ_1), and named; the other columns stay excited."""
    rng = np.random.default_rng(1)
    J = rng.normal(size=(40, 4))
    J[:, 2] = 1e-17 * rng.normal(size=40)
    names = ("a", "b", "c", "d")
    for scales in (np.full(4, np.sqrt(40.0)), None):
        ob = analyse_jacobian(J, names, column_scales=scales)
        assert not ob.observable
        assert ob.unexcited == ("c",)
        assert ob.weakest[0] == "c"
        assert ob.excitation is not None and ob.excitation[2] < 1e-15
        assert np.all(np.delete(ob.excitation, 2) > 0.1)
        with pytest.raises(UnobservableError) as ei:
            require_observable(ob)
        assert ei.value.parameters == ("c",)
    # All four columns noise: only the physical scale can tell (σ_1 is noise too).
    ob = analyse_jacobian(1e-17 * J, names, column_scales=np.full(4, np.sqrt(40.0)))
    assert set(ob.unexcited) == set(names) and set(ob.weakest) == set(names)


@pytest.mark.parametrize(  # a plan takes 2-3 s: one seed in the quick tier, two more in slow
    "seed", [0, pytest.param(3, marks=pytest.mark.slow), pytest.param(5, marks=pytest.mark.slow)])
def test_the_planned_pose_sets_stay_observable_with_margin(seed: int) -> None:
    """The planner's pose sets and the calibration on them: observable, every parameter
    excited at over 100x the threshold (the least measured: 0.11 of its bound)."""
    pl = plan(seed)
    assert pl.observability.observable
    assert pl.observability.excitation is not None
    assert pl.observability.excitation.min() > 100 * DEFAULT_MIN_EXCITATION
    obs = [exact_obs(T, D) for T, ds in zip(pl.T_R_P, pl.depths_mm, strict=True) for D in ds]
    cal = calibrate_probe(noisy(obs, np.random.default_rng(seed)), SCALES, X0_CAD,
                          validation_folds=0)
    assert cal.observability.observable and not cal.observability.unexcited
    dt, da = pose_difference(cal.T_P_I, TRUTH.T_P_I)
    assert dt < 0.4 and np.degrees(da) < 0.25


# -- 2. the CAD offset as a start ----------------------------------------------------------
# Four of the 28 lines are a wrong echo 44 px off the rig's line and turned 13.6° (signs:
# angle, offset), on the noisy plan of seed 1 (found by a seeded search for a flipped seed).
_WRONG = {19: (1, -1), 24: (1, -1), 22: (-1, 1), 21: (1, 1)}


def _with_wrong_echoes() -> list[LineObservation]:
    obs = noisy(planned_obs(1), np.random.default_rng(1030))
    for k, (sa, so) in _WRONG.items():
        o = obs[k]
        th = np.deg2rad(13.608 * sa)
        off = 43.945 * so
        lu, lv = o.direction_px
        ell = (np.cos(th) * lu - np.sin(th) * lv, np.sin(th) * lu + np.cos(th) * lv)
        p = (o.point_px[0] - off * ell[1], o.point_px[1] + off * ell[0])
        obs[k] = LineObservation(o.T_R_P, p, ell, o.depth_mm)
    return obs


def test_the_cad_offset_start_recovers_what_the_sequential_start_flips() -> None:
    """The wrong echoes pull eq. 9 (plain least squares) ~100° off; refined from there the
    solution flips (~175°, median |r| 2 mm). Started also from the CAD's [X_0 x_0] it is the
    truth (0.07 mm, 0.05°; the clean fit's tolerance 0.3 mm / 0.15°) and the four echoes are
    the outliers."""
    obs = _with_wrong_echoes()
    seq_only = calibrate_probe(obs, SCALES, X0_CAD, validation_folds=0)
    dt, da = pose_difference(seq_only.T_P_I, TRUTH.T_P_I)
    assert dt > 20.0 and np.degrees(da) > 90.0  # what the defect left
    cal = calibrate_probe(obs, SCALES, X0_CAD, x0_mm=T_CAD[:3, 3], validation_folds=0)
    dt, da = pose_difference(cal.T_P_I, TRUTH.T_P_I)
    assert dt < 0.3 and np.degrees(da) < 0.15
    assert set(cal.outliers) == set(_WRONG)
    assert cal.start == "cad"
    seq, cad = cal.starts
    assert (seq.name, cad.name) == ("sequential", "cad")
    assert np.allclose(cad.T_P_I, T_CAD)  # the start the solver was given: the CAD's
    assert cad.median_abs_residual_mm < 0.02 < 1.0 < seq.median_abs_residual_mm


def test_a_clean_fit_keeps_the_sequential_start() -> None:
    """Both starts converge to one minimum on clean data: the sequential result is reported
    and the CAD's start does not move it."""
    obs = noisy(planned_obs(2), np.random.default_rng(2))
    a = calibrate_probe(obs, SCALES, X0_CAD, validation_folds=0)
    b = calibrate_probe(obs, SCALES, X0_CAD, x0_mm=T_CAD[:3, 3] + [1.5, -2.0, 3.0],
                        validation_folds=0)
    assert b.start == "sequential" and len(b.starts) == 2
    dt, da = pose_difference(a.T_P_I, b.T_P_I)
    assert dt < 1e-9 and da < 1e-11


def _obs_json(obs: list[LineObservation], offset_mm: tuple[float, float, float]
              ) -> ProbeObservations:
    cad = ProbeCadSettings(offset_mm=offset_mm)
    assert np.allclose(cad_T_P_I(cad)[:3, :3], X0_CAD)
    return ProbeObservations.model_validate(observations_document(obs, SCALES, cad, None))


@pytest.mark.slow
def test_obs_json_cad_offset_is_used_by_the_offline_solve() -> None:
    """OBS.json's cad.offset_mm is the refinement's start (recorded in CAL.json), and with it
    the offline solve of the echo-corrupted frames reaches the truth."""
    obs = _with_wrong_echoes()
    for offset in ((10.0, 0.0, 30.0), (11.0, -1.0, 33.0)):
        cal = solve_observations(_obs_json(obs, offset))
        starts = {s["name"]: s for s in cal["refinement_starts"]}
        assert starts["cad"]["offset_mm"] == pytest.approx(list(offset))
        assert cal["refinement_start"] == "cad"
        dt, da = pose_difference(np.asarray(cal["T_P_I"]), TRUTH.T_P_I)
        assert dt < 0.3 and np.degrees(da) < 0.15


# -- 3. held-out error -----------------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4, 5])
def test_held_out_error_is_the_noise_level(seed: int) -> None:
    """On simulated lines with known noise, σ = the RMS of the residuals at the TRUE parameters
    (~0.011 mm): the held-out RMS is within [0.9, 1.6] σ (theory for m = 56 points, p = 11
    parameters: ≈ σ √(1 + p/m) ≈ 1.1 σ, and ±11 % sampling scatter; measured 1.04-1.39 over 20
    seeds) and above the fit's residual RMS (≈ σ √(1 - p/m), measured 0.72-0.94 σ)."""
    obs = noisy(planned_obs(1 + seed % 3), np.random.default_rng(500 + seed))
    sigma = float(np.sqrt(np.mean(truth_residuals(obs) ** 2)))
    cal = calibrate_probe(obs, SCALES, X0_CAD)
    v = cal.validation
    assert v is not None
    assert v.scheme == "k-fold" and v.n_folds == 8 and v.n_poses == 24
    assert v.n_points == 2 * len(obs) and not v.failed_folds
    assert 0.9 * sigma <= v.rms_mm <= 1.6 * sigma, (v.rms_mm, sigma)
    assert cal.residual_rms_mm < v.rms_mm
    assert v.mean_abs_mm <= v.rms_mm <= v.max_abs_mm < 6.0 * sigma


def test_leave_one_pose_out() -> None:
    obs = noisy(planned_obs(1), np.random.default_rng(9))
    sigma = float(np.sqrt(np.mean(truth_residuals(obs) ** 2)))
    cal = calibrate_probe(obs, SCALES, X0_CAD, validation_folds=24)
    v = cal.validation
    assert v is not None and v.scheme == "leave-one-pose-out" and v.n_folds == 24
    assert 0.9 * sigma <= v.rms_mm <= 1.6 * sigma


def test_held_out_error_grows_when_one_pose_is_corrupted() -> None:
    """Pose 12's T_R_P off by 1° about x_P (a joint misread): under the truth its two points lie
    0.09 and 0.30 mm off the plane. The robust fit rejects it (the fit RMS does not move); the
    held-out error of that pose is its true error (within 0.01 mm + 5 %), the largest of all,
    and the held-out RMS / max grow ~3x / ~9x; the kept lines' RMS stays at the noise."""
    obs = noisy(planned_obs(1), np.random.default_rng(7))
    k = 12
    o = obs[k]
    T_bad = o.T_R_P @ make_pose(so3_exp(np.deg2rad(1.0) * np.array([1.0, 0.0, 0.0])),
                                (0.0, 0.0, 0.0))
    bad = list(obs)
    bad[k] = LineObservation(T_bad, o.point_px, o.direction_px, o.depth_mm)
    true_err = truth_residuals(bad)[k]
    assert 0.25 < np.max(np.abs(true_err)) < 0.35
    clean = calibrate_probe(obs, SCALES, X0_CAD)
    cal = calibrate_probe(bad, SCALES, X0_CAD)
    v0, v = clean.validation, cal.validation
    assert v0 is not None and v is not None
    assert cal.outliers == (k,)
    assert np.allclose(v.errors_mm[k], true_err, atol=0.01, rtol=0.05)
    assert int(np.argmax(v.per_observation_rms_mm)) == k
    assert v.rms_mm > 2.0 * v0.rms_mm
    assert v.max_abs_mm > 5.0 * v0.max_abs_mm
    assert v.inlier_rms_mm < 1.2 * v0.rms_mm
    assert cal.residual_rms_mm < 1.1 * clean.residual_rms_mm


def test_held_out_error_in_cal_json_and_the_cli(tmp_path: Path) -> None:
    """The job's / offline result dict carries it (mm, JSON-native) and `trusbot calib probe`
    prints it."""
    from typer.testing import CliRunner

    from client.cli import app

    obs = noisy(planned_obs(1), np.random.default_rng(3))
    doc = _obs_json(obs, (10.0, 0.0, 30.0))
    cal = solve_observations(doc)
    val = json.loads(json.dumps(cal, allow_nan=False))["validation"]
    assert val["scheme"] == "k-fold" and val["n_folds"] == 8
    assert 0.0 < val["mean_abs_mm"] <= val["rms_mm"] <= val["max_abs_mm"] < 0.1
    assert len(val["per_observation_rms_mm"]) == len(obs)
    path = tmp_path / "OBS.json"
    path.write_text(doc.model_dump_json())
    res = CliRunner().invoke(app, ["calib", "probe", str(path), "--out",
                                   str(tmp_path / "CAL.json")])
    assert res.exit_code == 0, res.output
    text = " ".join(res.output.split())
    assert "held-out error" in text and f"{val['rms_mm']:.4f} mm" in text, text
