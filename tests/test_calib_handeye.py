"""calib.handeye on synthetic data (pure geometry, no images): the model of eq. 1-3, the analytic
Jacobian of eq. 9-14 against finite differences, Gauss-Newton / Levenberg-Marquardt known-answer
and noise-vs-covariance tests, observability refusals, the inverse model and the planner."""

from __future__ import annotations

import math

import numpy as np
import pytest

from calib.arm6 import Arm6
from calib.handeye import (
    PARAM_NAMES,
    HandEyeError,
    HandEyeParams,
    ParallelLineError,
    UnobservableError,
    intersect,
    jacobian,
    plan_poses,
    predict,
    reach,
    solve_handeye,
    validate,
)
from calib.transforms import homogeneous, invert_pose, rot_x, rot_y, rot_z, trans

ARM = Arm6(tip_offset_mm=300.0)
Q_HOME = np.array([0.0, -1.6, 1.6, -1.6, -1.6, 0.0])

# The rig of the simulator tests without images: a horizontal image plane (normal down) 120 mm
# above the base, seen like the paper's (r_z ≈ 175°); 60 mm depth scales of the TRUS model.
_SX, _SY, _OU, _OV = 0.12 * 59.0 / 54.0, 0.12, 361.37, 44.62
_T_W_I = homogeneous(rot_z(math.radians(175)) @ rot_x(math.pi) @ rot_x(math.radians(2))
                     @ rot_y(math.radians(-3)), (420.0, -60.0, 120.0))
TRUTH = HandEyeParams.from_pose(trans((_OU * _SX, _OV * _SY, 0.0)) @ invert_pose(_T_W_I),
                                1.0 / _SX, 1.0 / _SY)
_HW = 27.5 / _SX
REGION = (_OU - 0.8 * _HW, _OV + 9.0 / _SY, _OU + 0.8 * _HW, _OV + 51.0 / _SY)


@pytest.fixture(scope="module")
def poses() -> np.ndarray:
    return plan_poses(TRUTH, ARM, 25, REGION, q0=Q_HOME).T_0_6


def _perturbed(rng: np.random.Generator, mm: float = 20.0, deg: float = 10.0,
               scale: float = 0.1) -> HandEyeParams:
    """The issue's initial guesses: every position off by ±20 mm, every angle by ±10°,
    scales by ±10 %."""
    d = np.concatenate([rng.choice([-1.0, 1.0], 3) * mm,
                        rng.choice([-1.0, 1.0], 3) * math.radians(deg),
                        TRUTH.vector()[6:] * scale * rng.choice([-1.0, 1.0], 2)])
    return HandEyeParams.from_vector(TRUTH.vector() + d)


def _fd_jacobian(p: HandEyeParams, T: np.ndarray, **kw: object) -> np.ndarray:
    v = p.vector()
    J = np.zeros((2 * T.shape[0], 8))
    for i in range(8):
        h = 1e-6 * max(1.0, abs(v[i]))
        e = np.zeros(8)
        e[i] = h
        sp = predict(HandEyeParams.from_vector(v + e), T, **kw)  # type: ignore[arg-type]
        sm = predict(HandEyeParams.from_vector(v - e), T, **kw)  # type: ignore[arg-type]
        J[:, i] = ((sp - sm) / (2 * h)).ravel()
    return J


def test_model_matches_direct_line_plane_intersection(poses: np.ndarray) -> None:
    """Eq. 1-3 against an independent construction: transform the line into F_P and solve
    z = 0 by hand."""
    s = predict(TRUTH, poses)
    for T, uv in zip(poses, s, strict=True):
        T_P_6 = TRUTH.T_P_0 @ T
        o, k = T_P_6[:3, 3], T_P_6[:3, 2]
        M = o - o[2] / k[2] * k
        assert uv == pytest.approx((M[0] * TRUTH.kx_px_per_mm, M[1] * TRUTH.ky_px_per_mm),
                                   abs=1e-9)
    x = intersect(TRUTH, poses)
    assert np.all(x.d_PM[:, 2] == 0.0)
    assert predict(TRUTH, poses[0]).shape == (2,)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_jacobian_matches_central_differences(poses: np.ndarray, seed: int) -> None:
    """Eq. 9-14 (with the Euler-rate map E(r)) vs central differences of eq. 1-3.

    Steps h = 1e-6 relative; truncation O(h²) and rounding ~1e-16 · |s| / h ≈ 1e-7 px per unit
    of the parameter; the check is relative to the column's scale, 1e-6."""
    rng = np.random.default_rng(seed)
    # Away from r = 0 on purpose: the paper's Ω = ṙ would fail here.
    p = HandEyeParams.from_vector(TRUTH.vector() + np.concatenate(
        [rng.normal(0, 10, 3), rng.normal(0, 0.3, 3), rng.normal(0, 0.5, 2)]))
    J = jacobian(p, poses)
    Jn = _fd_jacobian(p, poses)
    scale = np.abs(Jn).max(axis=0)
    assert np.max(np.abs(J - Jn) / scale) < 1e-6


def test_jacobian_general_instrument_line(poses: np.ndarray) -> None:
    """A line not through O_6 nor along k_6 (I ≠ O_6, k_I ≠ k_6): same check."""
    kw = {"axis_6": (0.1, -0.05, 1.0), "point_6": (3.0, -2.0, 15.0)}
    J = jacobian(TRUTH, poses, **kw)  # type: ignore[arg-type]
    Jn = _fd_jacobian(TRUTH, poses, **kw)
    assert np.max(np.abs(J - Jn) / np.abs(Jn).max(axis=0)) < 1e-6


def test_paper_omega_shortcut_is_wrong_away_from_zero(poses: np.ndarray) -> None:
    """The printed Ω = [ṙx ṙy ṙz]ᵀ is not the Euler-angle rate here: at r_x ≈ 178° the
    Euler-rate map E(r) sends ṙ_z to Ω_z ≈ -ṙ_z, so eq. 14 taken literally would give the
    r_z column the wrong sign; the implemented Jacobian matches finite differences."""
    J = jacobian(TRUTH, poses)
    Jn = _fd_jacobian(TRUTH, poses)
    assert np.allclose(J, Jn, rtol=1e-5, atol=1e-6 * np.abs(Jn).max())
    # ∂/∂r_z differs from ∂/∂Ω_z when R_x(r_x) flips the z axis: columns nearly opposite.
    from calib.handeye.model import euler_rate_matrix
    E = euler_rate_matrix(*TRUTH.r_xyz_rad[:2])
    assert abs(E[2, 2] - 1.0) > 1.5


def test_exact_data_recovers_truth_from_perturbed_guesses(poses: np.ndarray) -> None:
    """20 fit + 5 validation poses (paper IV-B), noise-free: truth to 1e-8 from initial guesses
    off by 20 mm, 10° and 10 % (the issue), for several sign patterns."""
    s = predict(TRUTH, poses)
    rng = np.random.default_rng(0)
    for _ in range(8):
        res = solve_handeye(poses[:20], s[:20], _perturbed(rng),
                            validation=(poses[20:], s[20:]))
        assert res.converged, res.stop_reason
        assert np.max(np.abs(res.params.vector() - TRUTH.vector())) < 1e-8
        assert res.residual_rms_px < 1e-8
        assert res.validation is not None
        assert res.validation.max_norm_px < 1e-8
        assert res.iterations < 30


def test_lm_damping_path(poses: np.ndarray) -> None:
    """From this start (seeded) the first plain Gauss-Newton steps do not reduce the error:
    the damped solver rejects them, raises λ, and still converges to the truth."""
    s = predict(TRUTH, poses[:20])
    p0 = HandEyeParams.from_vector(TRUTH.vector() + np.array(
        [50.0, 50.0, 50.0, *np.radians([45.0, 45.0, 45.0]), 0.0, 0.0]))
    res = solve_handeye(poses[:20], s, p0)
    assert res.rejected_steps > 0
    assert res.converged
    assert np.max(np.abs(res.params.vector() - TRUTH.vector())) < 1e-8
    # Undamped (the paper's algorithm as printed): a full step drives a scale negative or a
    # line parallel to Π, and plain Gauss-Newton has no way back.
    with pytest.raises(HandEyeError, match="undamped"):
        solve_handeye(poses[:20], s, p0, damping=False)


def test_noise_consistent_with_covariance(poses: np.ndarray) -> None:
    """σ = 0.5 px Gaussian centroid noise, 300 seeded runs.  With the true σ the Mahalanobis
    distance d² = eᵀΣ⁻¹e of the estimation error is χ²(8) to first order: mean 8, standard error
    of the mean √(16/300) = 0.23, so [7.2, 8.8] is ±3.5 standard errors.  Each parameter's
    empirical std must match √Σ_ii within 15 % (std of a 300-sample std ≈ 4 %)."""
    s0 = predict(TRUTH, poses[:20])
    rng = np.random.default_rng(42)
    errs, d2, sig_hat = [], [], []
    res = None
    for _ in range(300):
        s = s0 + rng.normal(0.0, 0.5, s0.shape)
        res = solve_handeye(poses[:20], s, TRUTH, sigma_px=0.5, e_max_px=0.0, dp_max=1e-9)
        e = res.params.vector() - TRUTH.vector()
        errs.append(e)
        d2.append(float(e @ np.linalg.solve(res.covariance, e)))
        a_post = solve_handeye(poses[:20], s, res.params, e_max_px=0.0, dp_max=1e-9)
        sig_hat.append(a_post.sigma_px)
    assert res is not None
    assert 7.2 < float(np.mean(d2)) < 8.8
    ratio = np.std(errs, axis=0) / np.array(res.std)
    assert np.all(np.abs(ratio - 1.0) < 0.15), dict(zip(PARAM_NAMES, ratio, strict=True))
    # The a-posteriori σ̂ (dof = 32) is unbiased for σ² : mean σ̂² within 5 % of 0.25.
    assert float(np.mean(np.square(sig_hat))) == pytest.approx(0.25, rel=0.05)


def test_unobservable_same_orientation_names_z(poses: np.ndarray) -> None:
    """All instruments perpendicular to Π (one orientation, pure translations): translating the
    base along the common direction k_P moves every line onto itself, so ᴾz_O0 is not
    observable.  Refused before iterating, naming it."""
    R = TRUTH.T_P_0[:3, :3].T  # k_6 ∥ k_P
    Ts = []
    for du, dv in [(-10, -10), (10, -10), (-10, 10), (10, 10), (0, 0), (5, -3)]:
        M = np.array([_OU * _SX + du, _OV * _SY + 30.0 + dv, 0.0])
        O6_P = M - 100.0 * np.array([0.0, 0.0, 1.0])
        Ts.append(invert_pose(TRUTH.T_P_0) @ homogeneous(TRUTH.R_P_0 @ R, O6_P))
    T = np.stack(Ts)
    with pytest.raises(UnobservableError, match="'z_O0'") as ei:
        solve_handeye(T, predict(TRUTH, T), TRUTH)
    assert ei.value.parameter == "z_O0"


def test_unobservable_scale_names_kx(poses: np.ndarray) -> None:
    """Every crossing on the column u = 0 (x_M = 0): eq. 12's k_x column is zero."""
    Ts = []
    rng = np.random.default_rng(1)
    for _ in range(8):
        M = np.array([0.0, rng.uniform(10, 50), 0.0])
        k = np.array([rng.uniform(-0.4, 0.4), rng.uniform(-0.4, 0.4), 1.0])
        k /= np.linalg.norm(k)
        z = k
        x = np.cross((0.0, 1.0, 0.0), z)
        x /= np.linalg.norm(x)
        T_P_6 = homogeneous(np.column_stack([x, np.cross(z, x), z]), M - 100.0 * k)
        Ts.append(invert_pose(TRUTH.T_P_0) @ T_P_6)
    T = np.stack(Ts)
    with pytest.raises(UnobservableError, match="'kx'"):
        solve_handeye(T, predict(TRUTH, T), TRUTH)


def test_too_few_poses(poses: np.ndarray) -> None:
    with pytest.raises(HandEyeError, match="at least 4 poses"):
        solve_handeye(poses[:3], predict(TRUTH, poses[:3]), TRUTH)


def test_parallel_line_raises_naming_pose(poses: np.ndarray) -> None:
    """A line lying in a plane parallel to Π: eq. 2's denominator k_Pᵀk_6 = 0."""
    T_P_6 = homogeneous(rot_y(math.pi / 2), (10.0, 20.0, -5.0))  # k_6 = x_P
    T = np.stack([poses[0], invert_pose(TRUTH.T_P_0) @ T_P_6])
    with pytest.raises(ParallelLineError, match="pose 1") as ei:
        predict(TRUTH, T)
    assert ei.value.index == 1
    assert ei.value.sin_angle < 1e-12
    # Within the tolerance (0.01° from the plane, below the default 0.057°) too.
    T_P_6 = homogeneous(rot_y(math.pi / 2 - math.radians(0.01)), (10.0, 20.0, -5.0))
    with pytest.raises(ParallelLineError):
        predict(TRUTH, invert_pose(TRUTH.T_P_0) @ T_P_6)


def test_reach_puts_tip_at_image_point() -> None:
    """The inverse model (section V): predict(reach(target)) = target, the tip lies on Π.

    Tolerance 1e-5 px / 1e-5 mm: the IK stops at 1e-6 mm and 1e-9 rad (× ~400 mm of lever from
    O_6 to M), i.e. ≤ 1.4e-6 mm, ≤ 1.2e-5 px at 8.3 px/mm."""
    for target in [(300.0, 200.0), (420.0, 380.0), (250.0, 120.0)]:
        axis = np.array([0.2, -0.1, 1.0])
        q = reach(TRUTH, ARM, target, axis, q0=Q_HOME)
        T = ARM.fk(q)
        assert predict(TRUTH, T) == pytest.approx(target, abs=2e-5)
        tip_P = TRUTH.T_P_0[:3, :3] @ ARM.tip(q) + TRUTH.T_P_0[:3, 3]
        assert abs(tip_P[2]) < 1e-5
        k_P = TRUTH.T_P_0[:3, :3] @ T[:3, 2]
        assert k_P == pytest.approx(axis / np.linalg.norm(axis), abs=1e-9)
    with pytest.raises(ParallelLineError):
        reach(TRUTH, ARM, (300.0, 200.0), (1.0, 0.0, 0.0))


def test_plan_spreads_points_and_directions(poses: np.ndarray) -> None:
    plan = plan_poses(TRUTH, ARM, 25, REGION, q0=Q_HOME)
    s = predict(TRUTH, plan.T_0_6)
    assert s == pytest.approx(np.array([p.target_px for p in plan.poses]), abs=2e-5)  # IK tol
    u0, v0, u1, v1 = REGION
    assert np.all((s[:, 0] >= u0) & (s[:, 0] <= u1) & (s[:, 1] >= v0) & (s[:, 1] <= v1))
    # Spread: every quadrant of the region holds at least 3 of the 25 points.
    cu, cv = 0.5 * (u0 + u1), 0.5 * (v0 + v1)
    for su in (-1, 1):
        for sv in (-1, 1):
            assert np.sum((su * (s[:, 0] - cu) > 0) & (sv * (s[:, 1] - cv) > 0)) >= 3
    k = np.array([p.axis_P for p in plan.poses])
    tilt = np.degrees(np.arccos(k[:, 2]))
    assert tilt.min() >= 10.0 - 1e-9
    assert tilt.max() <= 35.0 + 1e-9
    assert tilt.max() - tilt.min() > 15.0
    assert np.isfinite(plan.condition_number)
    # A disjoint validation plan (skip = 25) gives new points.
    val = plan_poses(TRUTH, ARM, 5, REGION, q0=Q_HOME, skip=25)
    assert min(np.hypot(*(np.array(a.target_px) - np.array(b.target_px)))
               for a in val.poses for b in plan.poses) > 1.0


def test_input_validation(poses: np.ndarray) -> None:
    s = predict(TRUTH, poses)
    with pytest.raises(HandEyeError, match=r"\(20, 2\)"):
        solve_handeye(poses[:20], s[:19], TRUTH)
    bad = s[:20].copy()
    bad[4, 1] = math.nan
    with pytest.raises(HandEyeError, match=r"s_mes_px\[4\]"):
        solve_handeye(poses[:20], bad, TRUTH)
    T = poses[:20].copy()
    T[2, 0, 0] = 3.0
    with pytest.raises(HandEyeError, match=r"T_0_6\[2\]"):
        solve_handeye(T, s[:20], TRUTH)
    with pytest.raises(HandEyeError, match="positive"):
        HandEyeParams((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), -1.0, 1.0)
    with pytest.raises(HandEyeError, match="shape"):
        validate(TRUTH, poses[:5], s[:4])
