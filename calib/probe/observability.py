"""Observability of the calibration parameters from a Jacobian (beyond the paper).

Model: near the solution the residuals change as ``r(θ + Δ) ≈ r(θ) + J Δ``. A parameter
direction ``Δ`` with ``J Δ ≈ 0`` changes no residual: the pose set cannot determine it.
Columns carry different units (rad, mm, px, mm/px), so ``J`` is first column-normalised
(``J_s = J D⁻¹``, ``D = diag(|J_k|)``); its singular values ``σ_1 ≥ … ≥ σ_p`` give

* the verdict: every parameter is observable iff ``σ_p / σ_1 ≥ min_relative_sv``;
* the condition number ``κ = σ_1 / σ_p`` (the planner minimises it);
* the null-space direction ``v_p`` (last right singular vector of ``J_s``), mapped to names:
  the parameters with ``|v_p,k| ≥ share · max|v_p|`` are the unobservable ones; when several
  singular values are below the threshold, the weight of parameter k is the norm of its
  component in that whole null space (1: the parameter is entirely free).

Typical degeneracies of the plane rig (Kim II-D/E): rotations of the probe about the plane
normal leave the rotation of X about the normal (in I) undetermined; translations parallel to
the plane add nothing; a single depth setting makes O and x indistinguishable (eq. 3-4).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from calib.probe.model import FloatArray, ProbeCalibrationError, UnobservableError

__all__ = ["DEFAULT_MIN_RELATIVE_SV", "Observability", "analyse_jacobian",
           "require_observable"]

DEFAULT_MIN_RELATIVE_SV = 1e-3
"""σ_min/σ_max of the column-normalised Jacobian below which a direction is unobservable.

Exactly degenerate pose sets give 1e-8 or less on exact data and ~1e-4 with 0.1 px detection
noise (the symmetry is broken only by the noise); the planned pose sets give 1e-2 to 1e-1."""


@dataclass(frozen=True)
class Observability:
    """Singular-value analysis of a column-normalised Jacobian.

    names: parameter names (p,); singular_values: (p,) descending of ``J_s``;
    condition: σ_1/σ_p; observable: the verdict; null_direction: (p,) unit ``v_p``;
    weakest: the names carrying ``v_p`` (largest share first).
    """

    names: tuple[str, ...]
    singular_values: FloatArray
    condition: float
    observable: bool
    null_direction: FloatArray
    weakest: tuple[str, ...]

    @property
    def relative_singular_value(self) -> float:
        top = float(self.singular_values[0])
        return float(self.singular_values[-1]) / top if top > 0.0 else 0.0


def analyse_jacobian(J: ArrayLike, names: Sequence[str],
                     min_relative_sv: float = DEFAULT_MIN_RELATIVE_SV,
                     share: float = 0.3) -> Observability:
    """Analyse ``J`` (m, p) whose columns are the parameters ``names`` (p,)."""
    Ja = np.asarray(J, dtype=np.float64)
    names = tuple(names)
    if Ja.ndim != 2 or Ja.shape[1] != len(names):
        raise ProbeCalibrationError(
            f"Jacobian shape {Ja.shape} does not match {len(names)} parameter names")
    if not np.all(np.isfinite(Ja)):
        raise ProbeCalibrationError("Jacobian has non-finite entries")
    if Ja.shape[0] < Ja.shape[1]:
        raise ProbeCalibrationError(
            f"{Ja.shape[0]} residuals cannot determine {Ja.shape[1]} parameters {names}")
    norms = np.linalg.norm(Ja, axis=0)
    dead = norms <= 1e-12 * max(float(norms.max()), 1e-300)
    Js = Ja / np.where(dead, 1.0, norms)
    _, sv, Vt = np.linalg.svd(Js, full_matrices=False)
    if np.any(dead):
        v = dead.astype(np.float64)
        v /= np.linalg.norm(v)
        sv = sv.copy()
        sv[-1] = 0.0
    else:
        v = Vt[-1]
    v = v * np.sign(v[np.argmax(np.abs(v))])
    rel = float(sv[-1] / sv[0]) if sv[0] > 0 else 0.0
    null = sv < min_relative_sv * sv[0]
    if np.count_nonzero(null) > 1 and not np.any(dead):
        # Several free directions: the share of each parameter axis in the null space.
        w = np.linalg.norm(Vt[null], axis=0)
    else:
        w = np.abs(v)
    order = np.argsort(-w)
    weakest = tuple(names[k] for k in order if w[k] >= share * np.max(w))
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")
    return Observability(names, sv, cond, rel >= min_relative_sv, v, weakest)


def require_observable(obs: Observability, note: str = "") -> Observability:
    """Return ``obs`` if observable, else raise UnobservableError naming the parameters."""
    if not obs.observable:
        idx = [obs.names.index(n) for n in obs.weakest]
        raise UnobservableError(obs.weakest, [float(obs.null_direction[k]) for k in idx],
                                obs.relative_singular_value, note)
    return obs
