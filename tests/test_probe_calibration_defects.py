"""Defects of the probe calibration (issue 16, item 5), each against ground truth.

1. Observability: column-normalising the Jacobian before its SVD turned columns of rounding
   noise into unit columns, so a pose set that determines nothing (translations along the
   probe axis only) looked observable and eq. 9 then "did not converge". Now a column is
   compared with its parameter's physical scale first (``calib.probe.observability``).

The rig, the truth and the noise model are those of tests/test_calib_probe.py: ``noisy`` moves
each line by 0.06 px along its normal and turns it by 0.035° (RMS), the simulator detector's
measured noise.
"""

from __future__ import annotations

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
from calib.transforms import pose_difference
from tests.test_calib_probe import (
    KIN,
    SCALES,
    TRUST_O,
    TRUTH,
    X0_CAD,
    exact_obs,
    noisy,
    plan,
)

ROT = ("rot_x_I", "rot_y_I", "rot_z_I")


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


@pytest.mark.parametrize("seed", [0, 3, 5])
def test_the_planned_pose_sets_stay_observable_with_margin(seed: int) -> None:
    """The planner's pose sets and the calibration on them: observable, every parameter
    excited at over 100x the threshold (the least measured: 0.11 of its bound)."""
    pl = plan(seed)
    assert pl.observability.observable
    assert pl.observability.excitation is not None
    assert pl.observability.excitation.min() > 100 * DEFAULT_MIN_EXCITATION
    obs = [exact_obs(T, D) for T, ds in zip(pl.T_R_P, pl.depths_mm, strict=True) for D in ds]
    cal = calibrate_probe(noisy(obs, np.random.default_rng(seed)), SCALES, X0_CAD)
    assert cal.observability.observable and not cal.observability.unexcited
    dt, da = pose_difference(cal.T_P_I, TRUTH.T_P_I)
    assert dt < 0.4 and np.degrees(da) < 0.25
