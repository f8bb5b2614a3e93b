"""calib.probe on synthetic data (no images): known answers, degeneracies, validation, outliers,
covariance consistency (Kim et al. 2013, II-C..E, plus the joint refinement).

The rig: the simulator's plane (z_W = 0, normal +z_W) and a robot base whose x axis points
down at it (x_R ≈ -z_W, so at q = 0 the beam y_I ≈ x_P = x_R meets the plane head on), the
RCM 45 mm above it, the base tilted a few degrees so that nothing is axis-aligned. (The brief's
"RCM 150 mm above the plane" cannot be imaged: the beam is perpendicular to the probe axis,
which passes through the RCM, and the image starts ~11 mm off that axis, so the plane must lie
within ~11 + D mm of the RCM.) Truth: ``ProbeModel()`` (T_P_I off the CAD guess by ~3° and a
few tenths of mm, O = (361.37, 44.62) px, PAL scales).
"""

from __future__ import annotations

import functools
import json

import numpy as np
import pydantic
import pytest
from numpy.typing import NDArray

from calib.kinematics import JointLimits, TrusKinematics
from calib.probe import (
    LineObservation,
    PosePlan,
    ProbeCalibrationError,
    Scales,
    UnobservableError,
    calibrate_probe,
    calibrate_sequential,
    coplanarity_system,
    depth_pairs,
    isocenter_from_depths,
    plan_poses,
    pose_from_Xx,
    predict_line_px,
    refine_jointly,
    scales_from_known_lengths,
    solve_orientation,
)
from calib.probe.model import skew, so3_exp
from calib.probe.refine import PlaneModel
from calib.transforms import pose_difference
from simulators.ultrasound import ProbeModel, make_pose, rotation_xyz

FloatArray = NDArray[np.float64]

TRUTH = ProbeModel()
SCALES = {D: Scales(s.sx_mm_per_px, s.sy_mm_per_px) for D, s in TRUTH.depths.items()}
X0_CAD = np.column_stack([(0.0, 0.0, 1.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)])
T_CAD = make_pose(X0_CAD, (10.0, 0.0, 30.0))
O_NOMINAL = (360.0, 45.0)
T_W_R = make_pose(np.column_stack([(0, 0, -1.0), (0, 1.0, 0), (1.0, 0, 0)])
                  @ rotation_xyz(*np.deg2rad([1.5, -2.0, 3.0])), (2.0, -3.0, 45.0))
_T_R_W = np.linalg.inv(T_W_R)
N_R = _T_R_W[:3, :3] @ np.array([0.0, 0.0, 1.0])
D_R = float(N_R @ _T_R_W[:3, 3])
KIN = TrusKinematics()
LIMITS = JointLimits.from_deg_mm((-25, 25), (-25, 25), (-30, 30), (0, 30))


@functools.cache
def plan(seed: int = 1) -> PosePlan:
    """The planner's poses for this rig (2-3 s each: planned once per seed, read-only)."""
    pl = plan_poses(KIN, LIMITS, T_CAD, O_NOMINAL, SCALES, N_R, D_R, seed=seed)
    for a in (pl.q, pl.T_R_P, pl.incidence_rad):
        a.setflags(write=False)
    return pl


def exact_obs(T_R_P: FloatArray, depth: float, T_P_I: FloatArray = TRUTH.T_P_I
              ) -> LineObservation:
    line = predict_line_px(T_R_P, T_P_I, TRUTH.isocenter_px, SCALES[depth], N_R, D_R)
    assert line is not None
    p, ell = line
    return LineObservation(T_R_P, (p[0], p[1]), (ell[0], ell[1]), depth)


def planned_obs(seed: int = 1) -> list[LineObservation]:
    pl = plan(seed)
    return [exact_obs(T, D) for T, ds in zip(pl.T_R_P, pl.depths_mm, strict=True)
            for D in ds]


def noisy(obs: list[LineObservation], rng: np.random.Generator, off_px: float = 0.06,
          ang_deg: float = 0.035) -> list[LineObservation]:
    """Detection-like noise: the line shifted along its normal and turned about its point
    (the simulator's detector measures ~0.06 px and ~0.035° RMS, bench/detect.py)."""
    out = []
    for o in obs:
        th = rng.normal(0.0, np.deg2rad(ang_deg))
        c, s = np.cos(th), np.sin(th)
        lu, lv = o.direction_px
        ell = np.array([c * lu - s * lv, s * lu + c * lv])
        p = np.asarray(o.point_px) + rng.normal(0.0, off_px) * np.array([-ell[1], ell[0]])
        out.append(LineObservation(o.T_R_P, (p[0], p[1]), (ell[0], ell[1]), o.depth_mm))
    return out


def rot_err_deg(T_a: FloatArray, T_b: FloatArray) -> float:
    return float(np.degrees(pose_difference(T_a, T_b)[1]))


# -- known answers on exact data --------------------------------------------------------------
def test_exact_data_recovers_truth_sequential_and_refined() -> None:
    """Exact lines (no noise): every step is exact, so ~1e-9 is reached (1e-6 asserted)."""
    obs = planned_obs()
    cal = calibrate_probe(obs, SCALES, X0_CAD, refine_scales=True)
    for T in (cal.sequential.T_P_I, cal.T_P_I):
        dt, da = pose_difference(T, TRUTH.T_P_I)
        assert dt < 1e-6
        assert da < 1e-8
    assert np.allclose(cal.sequential.O_px, TRUTH.isocenter_px, atol=1e-6)
    assert np.allclose(cal.O_px, TRUTH.isocenter_px, atol=1e-6)
    assert np.allclose(cal.plane_n_R, N_R, atol=1e-9)
    assert cal.plane_d_mm == pytest.approx(D_R, abs=1e-6)
    for D in (60.0, 80.0):
        assert cal.scales[D].sx_mm_per_px == pytest.approx(SCALES[D].sx_mm_per_px, rel=1e-8)
        assert cal.scales[D].sy_mm_per_px == pytest.approx(SCALES[D].sy_mm_per_px, rel=1e-8)
    assert cal.residual_rms_mm < 1e-8
    assert cal.observability.observable
    assert cal.iterations["orientation"] >= 2


@pytest.mark.parametrize("off_deg", [3.0, 6.0, 10.0])
def test_orientation_iteration_converges_from_X0_degrees_off(off_deg: float) -> None:
    """Eq. 9 iterated from an X0 `off_deg` from the truth converges to it (exact data)."""
    obs = planned_obs()
    axis = np.array([0.3, -0.8, 0.5])
    X0 = TRUTH.T_P_I[:3, :3] @ so3_exp(np.deg2rad(off_deg) * axis / np.linalg.norm(axis))
    res = solve_orientation(obs, SCALES, X0)
    assert rot_err_deg(pose_from_Xx(res.X, np.zeros(3)),
                       pose_from_Xx(TRUTH.T_P_I[:3, :3], np.zeros(3))) < 1e-7
    assert res.last_step_rad < 1e-10
    assert 2 <= res.iterations <= 15


def test_eq9_rows_are_the_derivative_of_eq6() -> None:
    """g_ijkᵀ of eq. 9 equals the finite-difference derivative of the triple product (eq. 6)."""
    rng = np.random.default_rng(3)
    R = np.stack([so3_exp(rng.normal(0, 0.3, 3)) for _ in range(5)])
    ell = rng.normal(size=(5, 3))
    ell[:, 2] = 0.0
    ell /= np.linalg.norm(ell, axis=1)[:, None]
    X0 = so3_exp(rng.normal(0, 1, 3))
    g, f = coplanarity_system(R, ell, X0)
    h = 1e-7
    for c in range(3):
        e = np.zeros(3)
        e[c] = h
        _, fp = coplanarity_system(R, ell, X0 @ so3_exp(e))
        _, fm = coplanarity_system(R, ell, X0 @ so3_exp(-e))
        assert np.allclose((fp - fm) / (2 * h), g[:, c], atol=1e-7)
    assert f.shape == (10,)


def test_refinement_jacobian_matches_finite_differences() -> None:
    obs = noisy(planned_obs(), np.random.default_rng(0))
    X = TRUTH.T_P_I[:3, :3] @ so3_exp([0.01, -0.02, 0.015])
    m = PlaneModel.build(obs, X, N_R, np.asarray(TRUTH.isocenter_px), SCALES, True, True,
                         150.0)
    th = m.seed(TRUTH.T_P_I[:3, 3], D_R) + np.random.default_rng(1).normal(0, 1e-2, 15)
    J = m.jacobian(th)
    h = 1e-6
    for c in range(th.size):
        e = np.zeros(th.size)
        e[c] = h
        fd = (m.residuals(th + e) - m.residuals(th - e)) / (2 * h)
        assert np.allclose(fd, J[:, c], atol=1e-5 * max(1.0, float(np.abs(J[:, c]).max()))), \
            m.names[c]


def test_skew_is_cross_product() -> None:
    a, b = np.array([1.0, -2.0, 0.5]), np.array([0.3, 0.7, -1.1])
    assert np.allclose(skew(a) @ b, np.cross(a, b))


# -- isocenter and scales -------------------------------------------------------------------
def test_isocenter_eq4_exact_and_the_paper_literal_form_is_biased() -> None:
    """Eq. 4 with the mm normal is exact for PAL pixels; the literal ``S_k l⊥`` form is not."""
    obs = planned_obs()
    pairs = []
    for o1, o2 in depth_pairs(obs):
        # Detected points lie anywhere along the line: move the depth-2 point by 80 px.
        p2 = np.asarray(o2.point_px) + 80.0 * np.asarray(o2.direction_px)
        pairs.append((o1, LineObservation(o2.T_R_P, (p2[0], p2[1]), o2.direction_px,
                                          o2.depth_mm)))
    assert len(pairs) == 4
    res = isocenter_from_depths(pairs, SCALES)
    assert np.allclose(res.O_px, TRUTH.isocenter_px, atol=1e-9)
    # The paper's eq. 4 read literally: rows ((S1 - S2) l⊥)ᵀ, rhs (S1 p1 - S2 p2)ᵀ l⊥, px normal.
    A, b = [], []
    for o1, o2 in pairs:
        S1, S2 = SCALES[o1.depth_mm].S, SCALES[o2.depth_mm].S
        nrm = np.array([-o1.direction_px[1], o1.direction_px[0]])
        A.append((S1 - S2) @ nrm)
        b.append((S1 @ np.array(o1.point_px) - S2 @ np.array(o2.point_px)) @ nrm)
    O_lit = np.linalg.lstsq(np.array(A), np.array(b), rcond=None)[0]
    assert np.max(np.abs(O_lit - TRUTH.isocenter_px)) > 0.1  # biased by the 59/54 aspect


def test_isocenter_parallel_lines_name_the_coordinate() -> None:
    T0 = KIN.fk((0.0, 0.0, 0.0, 10.0))
    pairs = []
    for dd in (0.0, 5.0, 10.0):
        T = T0.copy()
        T[:3, 3] += dd * T0[:3, 2]
        pairs.append((exact_obs(T, 60.0), exact_obs(T, 80.0)))
    with pytest.raises(UnobservableError) as ei:
        isocenter_from_depths(pairs, SCALES)
    assert ei.value.parameters[0] in ("O_u", "O_v")
    assert "O_" in str(ei.value)


def test_scales_from_known_lengths() -> None:
    sx, sy = 0.131, 0.12
    rng = np.random.default_rng(0)
    a = rng.uniform(100, 500, (6, 2))
    ang = rng.uniform(0, np.pi, 6)
    D = rng.uniform(10, 40, 6)
    b = a + np.stack([D * np.cos(ang) / sx, D * np.sin(ang) / sy], axis=1)
    s = scales_from_known_lengths(a, b, D)
    assert s.sx_mm_per_px == pytest.approx(sx, rel=1e-10)
    assert s.sy_mm_per_px == pytest.approx(sy, rel=1e-10)
    with pytest.raises(ProbeCalibrationError, match="two directions"):
        scales_from_known_lengths(a, a + np.array([10.0, 0.0]), D)
    with pytest.raises(ProbeCalibrationError, match=r"\(6, 2\), \(6, 2\), \(5,\)"):
        scales_from_known_lengths(a, b, D[:5])
    with pytest.raises(ProbeCalibrationError, match="nan"):
        scales_from_known_lengths(a, b, np.r_[D[:5], np.nan])


# -- degenerate pose sets -------------------------------------------------------------------
def _about_normal_set() -> list[LineObservation]:
    """Poses that differ only by rotations about the plane normal and translations parallel
    to the plane (two depth settings, so O is not the problem)."""
    T0 = KIN.fk((np.deg2rad(8.0), 0.0, np.deg2rad(6.0), 15.0))
    t1 = np.cross(N_R, [0.0, 0.0, 1.0])
    t1 /= np.linalg.norm(t1)
    obs = []
    for k, th in enumerate(np.deg2rad([-20.0, -12.0, -5.0, 3.0, 11.0, 19.0])):
        T = make_pose(so3_exp(th * N_R), (0.0, 0.0, 0.0)) @ T0
        T[:3, 3] += (k - 2.5) * 2.0 * t1
        obs += [exact_obs(T, 60.0), exact_obs(T, 80.0)]
    return obs


def test_rotations_about_the_plane_normal_are_refused_naming_the_rotation() -> None:
    """Such poses all show the same image line, so eq. 4 refuses first (naming O); with O
    known, eq. 9 leaves rotations of X free; and the joint refinement's check names the
    rotation about the normal, which in I is ≈ -y_I: rot_y_I."""
    obs = _about_normal_set()
    with pytest.raises(UnobservableError) as ei0:
        calibrate_probe(obs, SCALES, X0_CAD)
    assert ei0.value.parameters[0] in ("O_u", "O_v")
    with pytest.raises(UnobservableError) as ei:
        calibrate_probe(obs, SCALES, X0_CAD, O_px=TRUST_O)
    assert any(p.startswith("rot_") for p in ei.value.parameters)
    with pytest.raises(UnobservableError) as ei2:
        refine_jointly(noisy(obs, np.random.default_rng(0)), TRUTH.T_P_I[:3, :3],
                       TRUTH.T_P_I[:3, 3], N_R, D_R, TRUST_O, SCALES, refine_isocenter=False)
    assert "rot_y_I" in ei2.value.parameters
    assert "rot_y_I" in str(ei2.value)


TRUST_O = np.asarray(TRUTH.isocenter_px)


def test_pure_translations_parallel_to_the_plane_are_refused() -> None:
    T0 = KIN.fk((np.deg2rad(8.0), np.deg2rad(-5.0), np.deg2rad(6.0), 15.0))
    t1 = np.cross(N_R, [0.0, 0.0, 1.0])
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(N_R, t1)
    obs = []
    for k in range(6):
        T = T0.copy()
        T[:3, 3] += 3.0 * k * t1 + 2.0 * (k % 2) * t2
        obs.append(exact_obs(T, 60.0))
    with pytest.raises(UnobservableError, match="rot_"):
        calibrate_probe(obs, SCALES, X0_CAD, O_px=TRUST_O)
    with pytest.raises(UnobservableError) as ei:
        refine_jointly(obs, TRUTH.T_P_I[:3, :3], TRUTH.T_P_I[:3, 3], N_R, D_R, TRUST_O, SCALES)
    assert set(ei.value.parameters) & {"x_P_x", "x_P_y", "x_P_z", "plane_d", "rot_x_I",
                                        "rot_y_I", "rot_z_I", "plane_tilt_1", "plane_tilt_2"}


def test_one_depth_setting_with_free_isocenter_names_it() -> None:
    """With a single depth setting O trades exactly with x (eq. 2): refused, naming O."""
    obs = [o for o in planned_obs() if o.depth_mm == 60.0]
    with pytest.raises(UnobservableError) as ei:
        refine_jointly(obs, TRUTH.T_P_I[:3, :3], TRUTH.T_P_I[:3, 3], N_R, D_R, TRUST_O, SCALES,
                       refine_isocenter=True)
    assert {"O_u", "O_v"} & set(ei.value.parameters)
    # With O fixed (the default for one depth) it is fine.
    res = refine_jointly(obs, TRUTH.T_P_I[:3, :3], TRUTH.T_P_I[:3, 3], N_R, D_R, TRUST_O,
                         SCALES)
    assert res.observability.observable
    assert "O_u" not in res.names


# -- input validation -----------------------------------------------------------------------
def test_validation_quotes_the_bad_value() -> None:
    T = KIN.fk((0.0, 0.0, 0.0, 10.0))
    with pytest.raises(ProbeCalibrationError, match="nan"):
        LineObservation(T, (float("nan"), 3.0), (1.0, 0.0), 60.0)
    with pytest.raises(ProbeCalibrationError, match=r"unit vector.*\(1\.0, 0\.5\)"):
        LineObservation(T, (1.0, 3.0), (1.0, 0.5), 60.0)
    with pytest.raises(ProbeCalibrationError, match="-5"):
        LineObservation(T, (1.0, 3.0), (1.0, 0.0), -5.0)
    with pytest.raises(ValueError, match="non-finite"):
        LineObservation(np.full((4, 4), np.nan), (1.0, 3.0), (1.0, 0.0), 60.0)
    obs = planned_obs()
    with pytest.raises(ProbeCalibrationError, match="at least 3 distinct robot poses, got 2"):
        calibrate_probe(obs[:3], SCALES, X0_CAD)  # 2 dual-depth poses = 3 observations
    with pytest.raises(ProbeCalibrationError, match=r"no scales for depth setting 80\.0"):
        calibrate_probe(obs, {60.0: SCALES[60.0]}, X0_CAD)
    with pytest.raises(ProbeCalibrationError, match="not orthonormal"):
        calibrate_probe(obs, SCALES, 2.0 * X0_CAD)
    with pytest.raises(ProbeCalibrationError, match="at least 2 orientations"):
        calibrate_probe([o for o in obs if o.depth_mm == 60.0], SCALES, X0_CAD)
    with pytest.raises(ProbeCalibrationError, match="isocenter O must be 2 finite"):
        calibrate_probe(obs, SCALES, X0_CAD, O_px=(1.0, np.inf))
    with pytest.raises(ProbeCalibrationError, match=r"mm/px.*-0\.1|-0\.1"):
        Scales(-0.1, 0.1)


# -- noise, outliers, covariance ------------------------------------------------------------
def test_outliers_are_downweighted_by_the_robust_loss() -> None:
    """Three wrong lines of 28 (20 px off and turned 4°, e.g. a reverberation): the sequential
    (plain least squares) result is pulled ~12° off; soft_l1 with the narrowing scale and the
    3.5σ trim recovers the clean answer and flags them. Tolerances: clean refined errors at this
    noise are ~0.05° / 0.1 mm RMS (bench), so 0.15° / 0.3 mm is 3σ."""
    rng = np.random.default_rng(7)
    obs = noisy(planned_obs(), rng)
    bad = [9, 15, 22]
    for k in bad:
        o = obs[k]
        th = np.deg2rad(4.0)
        lu, lv = o.direction_px
        ell = (np.cos(th) * lu - np.sin(th) * lv, np.sin(th) * lu + np.cos(th) * lv)
        p = (o.point_px[0] - 20.0 * ell[1], o.point_px[1] + 20.0 * ell[0])
        obs[k] = LineObservation(o.T_R_P, p, ell, o.depth_mm)
    cal = calibrate_probe(obs, SCALES, X0_CAD)
    _, seq_da = pose_difference(cal.sequential.T_P_I, TRUTH.T_P_I)
    dt, da = pose_difference(cal.T_P_I, TRUTH.T_P_I)
    assert set(bad) <= set(cal.outliers)
    assert np.degrees(da) < 0.15
    assert dt < 0.3
    assert np.degrees(seq_da) > 2.0 * np.degrees(da)
    lin = calibrate_probe(obs, SCALES, X0_CAD, loss="linear")
    assert pose_difference(lin.T_P_I, TRUTH.T_P_I)[1] > 2.0 * da


@pytest.mark.slow  # 200 refinements (8-11 s)
def test_covariance_matches_monte_carlo_spread() -> None:
    """Over 40 seeds of detection-like noise, the empirical spread of every parameter is within
    a factor 2 of the predicted σ (σ²(JᵀJ)⁻¹ with σ² from the residuals). With 40 samples the
    sample σ itself scatters by ±11 % (1σ), so 2x is a loose but meaningful bound."""
    clean = planned_obs()
    thetas, sig_pred = [], []
    for seed in range(40):
        obs = noisy(clean, np.random.default_rng(100 + seed))
        cal = calibrate_probe(obs, SCALES, X0_CAD)
        dR = TRUTH.T_P_I[:3, :3].T @ cal.T_P_I[:3, :3]  # ≈ e^δ̂, δ in I as the covariance
        rv = np.array([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1]]) / 2
        thetas.append(np.r_[rv, cal.T_P_I[:3, 3], cal.O_px])
        sd = np.sqrt(np.diag(cal.covariance))
        names = cal.parameter_names
        sig_pred.append(np.r_[sd[:6], sd[names.index("O_u")], sd[names.index("O_v")]])
    emp = np.std(np.array(thetas), axis=0, ddof=1)
    pred = np.sqrt(np.mean(np.square(sig_pred), axis=0))
    ratio = emp / pred
    assert np.all(ratio > 0.5), ratio
    assert np.all(ratio < 2.0), ratio


def test_to_dict_is_json_and_pydantic_serialisable() -> None:
    cal = calibrate_probe(noisy(planned_obs(), np.random.default_rng(0)), SCALES, X0_CAD)
    d = cal.to_dict()
    text = json.dumps(d)
    back = pydantic.TypeAdapter(dict[str, object]).validate_json(text)
    assert np.allclose(np.array(back["T_P_I"]), cal.T_P_I)
    assert set(d["std_devs"]) >= {"rot_x_I_deg", "x_P_x", "O_u"}
    assert d["observability"]["observable"] is True
    assert len(d["per_observation_rms_mm"]) == 28


# -- planner --------------------------------------------------------------------------------
def test_planner_respects_limits_and_incidence_and_excites_everything() -> None:
    pl = plan(seed=5)
    assert pl.q.shape == (24, 4)
    for q in pl.q:
        assert LIMITS.contains(q)
    assert np.all(pl.incidence_rad <= np.deg2rad(20.0) + 1e-12)
    assert sum(len(d) == 2 for d in pl.depths_mm) == 4
    assert pl.observability.observable
    assert 1.0 < pl.predicted_condition < 1e3
    for q, T in zip(pl.q, pl.T_R_P, strict=True):
        assert np.allclose(T, KIN.fk(q))
    # The dual-depth lines are dissimilar (eq. 4 needs non-parallel lines).
    obs = [exact_obs(T, 60.0) for T in pl.T_R_P[:4]]
    angles = np.degrees([np.arctan2(o.direction_px[1], o.direction_px[0]) for o in obs])
    assert np.ptp(angles) > 10.0


@pytest.mark.slow
def test_planner_refuses_a_translation_only_robot() -> None:
    """With every rotation locked only d moves (parallel to the plane): refused, named."""
    lim = JointLimits.from_deg_mm((5, 5), (3, 3), (4, 4), (0, 30))
    with pytest.raises(UnobservableError) as ei:
        plan_poses(KIN, lim, T_CAD, O_NOMINAL, SCALES, N_R, D_R, seed=0)
    assert ei.value.parameters


def test_planner_refuses_when_the_plane_is_out_of_reach() -> None:
    with pytest.raises(ProbeCalibrationError, match="incidence"):
        plan_poses(KIN, LIMITS, T_CAD, O_NOMINAL, SCALES, N_R, D_R - 200.0, seed=0)


def test_sequential_alone_is_consistent_with_pipeline() -> None:
    obs = noisy(planned_obs(), np.random.default_rng(4))
    seq = calibrate_sequential(obs, SCALES, X0_CAD)
    cal = calibrate_probe(obs, SCALES, X0_CAD)
    assert np.allclose(seq.T_P_I, cal.sequential.T_P_I)
    assert rot_err_deg(seq.T_P_I, TRUTH.T_P_I) < 0.5
