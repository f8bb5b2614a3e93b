"""Held-out (validation) error of the probe calibration by cross-validation over robot poses.

Beyond the paper (Kim et al. 2013 report no validation on the calibration frames), as PLUS
reports a validation reprojection error on frames kept out of the fit
(``vtkPlusProbeCalibrationAlgo``) and the hand-eye calibration its error on held-out poses
(``calib.handeye.solve.validate``, Vitrani & Morel fig. 7).

Assumptions: the observations of one robot pose (one ``T_R_P``, one or two depth settings)
share that pose's errors (its kinematics, its moment of the rig), so a pose is held out whole;
the fit has converged (a fold's refit starts from the full solution and, the problem being
locally convex there, reaches the fold's own minimum).

Model: the n distinct poses are dealt into k folds (pose j, in observation order, into fold
``j mod k``; k = n is leave-one-pose-out). For each fold the joint refinement
(``calib.probe.refine``, the same loss, the same free parameters) is re-solved without the
fold's poses, giving ``θ_(-f) = (X, x, n, d, O, S)``; each held-out observation's two points
``p_i ± h l_i`` are then mapped into R by that calibration (eq. 2 and 10) and their signed
distance to that plane

    ``e = nᵀ (R_i (X I_p + x) + t_i) - d``                                          (mm)

is the held-out error: the quantity of the fit residual (``residual_rms_mm``), so the two
compare directly. With independent detection errors of σ mm per point the fit residual's
RMS is ≈ σ √(1 - p/m) and the held-out RMS ≈ σ √(1 + p/m) (m points, p parameters): the
held-out error is the honest estimate of how well the calibration predicts a new frame.

Units: mm. A fold whose refit fails (too few poses left, a parameter the remaining poses
leave unobservable) predicts nothing: its observations get NaN and the fold is listed.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from calib.probe.model import (
    DEFAULT_HALF_LENGTH_PX,
    FloatArray,
    LineObservation,
    ProbeCalibrationError,
    Scales,
    pose_groups,
)
from calib.probe.observability import DEFAULT_MIN_RELATIVE_SV
from calib.probe.refine import PlaneModel, refine_jointly

__all__ = ["DEFAULT_VALIDATION_FOLDS", "HeldOutErrors", "held_out_errors"]

DEFAULT_VALIDATION_FOLDS = 8
"""Folds of the default cross-validation (leave-one-pose-out below 8 poses). Each fold costs
one refinement (~20 ms for 24 poses), so 8 keeps a calibration's validation under 0.2 s; each
fold still trains on 7/8 of the poses (21 of 24), which makes the estimate only slightly
pessimistic."""


@dataclass(frozen=True)
class HeldOutErrors:
    """Errors of the calibration on poses kept out of its fit (module docstring), in mm.

    scheme: ``"leave-one-pose-out"`` or ``"k-fold"``; n_folds; n_poses;
    errors_mm: (n_obs, 2) signed point-to-plane distance of each observation's two points,
    observation order, NaN where its fold failed; per_observation_rms_mm: (n_obs,);
    mean_abs_mm, rms_mm, max_abs_mm: over every predicted point; n_points predicted;
    inlier_rms_mm: the RMS over the observations the full fit kept (not its outliers), NaN if
    none was predicted; failed_folds: (indices of the fold's observations, reason) per fold
    that could not be solved.
    """

    scheme: str
    n_folds: int
    n_poses: int
    errors_mm: FloatArray
    per_observation_rms_mm: FloatArray
    mean_abs_mm: float
    rms_mm: float
    max_abs_mm: float
    n_points: int
    inlier_rms_mm: float
    failed_folds: tuple[tuple[tuple[int, ...], str], ...]

    def to_dict(self) -> dict[str, object]:
        """JSON-native (lists, floats; NaN as None); units in the keys."""

        def num(v: float) -> float | None:
            return float(v) if np.isfinite(v) else None

        return {
            "scheme": self.scheme,
            "n_folds": self.n_folds,
            "n_poses": self.n_poses,
            "mean_abs_mm": num(self.mean_abs_mm),
            "rms_mm": num(self.rms_mm),
            "max_abs_mm": num(self.max_abs_mm),
            "inlier_rms_mm": num(self.inlier_rms_mm),
            "n_points": self.n_points,
            "per_observation_rms_mm": [num(v) for v in self.per_observation_rms_mm],
            "failed_folds": [{"observations": list(obs), "reason": why}
                             for obs, why in self.failed_folds],
        }


def held_out_errors(observations: Sequence[LineObservation], X: FloatArray, x_mm: FloatArray,
                    n_R: FloatArray, d_mm: float, O_px: FloatArray,
                    scales: Mapping[float, Scales], *, refine_isocenter: bool,
                    refine_scales: bool = False, loss: str = "soft_l1",
                    half_length_px: float = DEFAULT_HALF_LENGTH_PX,
                    min_relative_sv: float = DEFAULT_MIN_RELATIVE_SV,
                    folds: int | None = None,
                    outliers: Sequence[int] = ()) -> HeldOutErrors:
    """Cross-validate the calibration ``(X, x, n, d, O, S)`` fitted to ``observations``.

    X (3, 3), x_mm (3,), n_R (3,) unit, d_mm, O_px (2,), scales: the full fit (the folds'
    start); refine_isocenter / refine_scales / loss / half_length_px / min_relative_sv: as the
    full fit was solved; folds: k (2 ≤ k ≤ poses), or None for ``DEFAULT_VALIDATION_FOLDS``
    (all poses, i.e. leave-one-pose-out, when there are fewer); outliers: the observations the
    full fit rejected (only for ``inlier_rms_mm``). Raises ProbeCalibrationError for k out of
    range.
    """
    obs = tuple(observations)
    groups = pose_groups(obs)
    n_poses = len(groups)
    k = min(DEFAULT_VALIDATION_FOLDS, n_poses) if folds is None else int(folds)
    if not 2 <= k <= n_poses:
        raise ProbeCalibrationError(
            f"validation folds must be between 2 and the {n_poses} poses, got {folds!r}")
    err = np.full((len(obs), 2), np.nan)
    failed: list[tuple[tuple[int, ...], str]] = []
    for f in range(k):
        held = sorted(i for j, g in enumerate(groups) if j % k == f for i in g)
        held_set = set(held)
        train = [o for i, o in enumerate(obs) if i not in held_set]
        try:
            ref = refine_jointly(train, X, x_mm, n_R, d_mm, O_px, scales,
                                 refine_isocenter=refine_isocenter, refine_scales=refine_scales,
                                 loss=loss, half_length_px=half_length_px,
                                 min_relative_sv=min_relative_sv)
        except ProbeCalibrationError as exc:
            failed.append((tuple(held), str(exc)))
            continue
        held_obs = [obs[i] for i in held]
        pm = PlaneModel.build(held_obs, ref.X, ref.n_R, ref.O_px, ref.scales, False, False,
                              half_length_px)
        err[held] = pm.residuals(pm.seed(ref.x_mm, ref.d_mm)).reshape(-1, 2)
    with np.errstate(invalid="ignore"):
        per_obs = np.sqrt(np.mean(err * err, axis=1))
    pts = err[np.isfinite(err)]
    bad = set(int(i) for i in outliers)
    kept = np.array([i not in bad for i in range(len(obs))], dtype=bool)
    kept_pts = err[kept][np.isfinite(err[kept])]

    def rms(a: FloatArray) -> float:
        return float(np.sqrt(np.mean(a * a))) if a.size else float("nan")

    err.setflags(write=False)
    per_obs.setflags(write=False)
    return HeldOutErrors(
        "leave-one-pose-out" if k == n_poses else "k-fold", k, n_poses, err, per_obs,
        float(np.mean(np.abs(pts))) if pts.size else float("nan"), rms(pts),
        float(np.max(np.abs(pts))) if pts.size else float("nan"), int(pts.size),
        rms(kept_pts), tuple(failed))
