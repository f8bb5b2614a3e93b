"""Observability of the calibration parameters from a Jacobian (beyond the paper).

Model: near the solution the residuals change as ``r(θ + Δ) ≈ r(θ) + J Δ``. A parameter
direction ``Δ`` with ``J Δ ≈ 0`` changes no residual: the pose set cannot determine it. Two
tests, both needed:

1. Excitation of each parameter against its physical scale. Column k of ``J`` (unit: residual
   unit per unit of θ_k) is compared with ``c_k``, the norm the column would have if every
   residual were excited at its bound (e.g. ``|∂r/∂δ| ≤ |I_p|`` mm/rad for a rotation of X
   turning an image point ``I_p``, ``|∂r/∂x| ≤ 1`` for an offset, ``|∂f_ijk/∂δ| ≤ 3`` for
   the triple products of eq. 9; each caller states its ``c``). The excitation
   ``e_k = |J_k| / c_k`` lies in [0, 1]; a column with ``e_k < min_excitation`` is numerically
   zero (rounding noise, or noise that merely breaks a symmetry) and its parameter is
   unobservable. Without ``c`` the reference is ``σ_1(J)``, the largest singular value of the
   unscaled ``J``: meaningful only when every column has the same unit, and blind to a
   Jacobian that is noise throughout (then ``σ_1`` is noise too), so every solver here gives
   ``c``.
2. Independence of the excited columns. Columns carry different units (rad, mm, px, mm/px), so
   ``J`` is column-normalised (``J_s = J D⁻¹``, ``D = diag(|J_k|)``, the unexcited columns set
   to zero instead: normalising rounding noise to unit length would make it look like a full
   rank matrix); its singular values ``σ_1 ≥ … ≥ σ_p`` give

   * the verdict: every parameter is observable iff ``σ_p / σ_1 ≥ min_relative_sv`` (and no
     column is unexcited, which makes ``σ_p = 0``);
   * the condition number ``κ = σ_1 / σ_p`` (the planner minimises it);
   * the null-space direction ``v_p`` (last right singular vector of ``J_s``), mapped to
     names: the parameters with ``|v_p,k| ≥ share · max|v_p|`` are the unobservable ones; when
     several singular values are below the threshold, the weight of parameter k is the norm of
     its component in that whole null space (1: the parameter is entirely free, as an
     unexcited one is).

Typical degeneracies of the plane rig (Kim II-D/E): rotations of the probe about the plane
normal leave the rotation of X about the normal (in I) undetermined; translations parallel to
the plane add nothing; a single depth setting makes O and x indistinguishable (eq. 3-4); poses
that all share one rotation (translations only, e.g. along the probe axis) leave the whole of X
free in eq. 9 (every ``f_ijk`` is 0 for every X: the columns of eq. 9 are rounding noise).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from calib.probe.model import FloatArray, ProbeCalibrationError, UnobservableError

__all__ = ["DEFAULT_MIN_EXCITATION", "DEFAULT_MIN_RELATIVE_SV", "Observability",
           "analyse_jacobian", "require_observable"]

DEFAULT_MIN_RELATIVE_SV = 1e-3
"""σ_min/σ_max of the column-normalised Jacobian below which a direction is unobservable.

Exactly degenerate pose sets give 1e-8 or less on exact data and ~1e-4 with 0.1 px detection
noise (the symmetry is broken only by the noise); the planned pose sets give 1e-2 to 1e-1."""

DEFAULT_MIN_EXCITATION = 1e-4
"""Least excitation ``e_k = |J_k| / c_k`` of a parameter (module docstring, test 1).

A column of rounding noise gives 1e-16 or less; the planned pose sets of the tests give at
least 0.009 (rot_z_I of eq. 9, with its bound of 3 per triple), 0.013 (x_P_x of eq. 12) and
0.11 (every parameter of the joint refinement). A parameter excited at 1e-4 of its bound
would have a σ some 1e4 times that of a fully excited one (degrees for X at 0.1 px detection
noise)."""


@dataclass(frozen=True)
class Observability:
    """Singular-value analysis of a column-normalised Jacobian.

    names: parameter names (p,); singular_values: (p,) descending of ``J_s``;
    condition: σ_1/σ_p; observable: the verdict; null_direction: (p,) unit ``v_p``;
    weakest: the names carrying ``v_p`` (largest share first);
    excitation: (p,) ``e_k = |J_k| / c_k`` (dimensionless, ≤ 1 with the callers' bounds);
    unexcited: the names with ``e_k < min_excitation`` (numerically zero columns);
    null_shares: (p,) each parameter's share of the null space (the norm of its component
    in it: 1 = entirely free) when it has several dimensions, else ``|v_p|``.
    """

    names: tuple[str, ...]
    singular_values: FloatArray
    condition: float
    observable: bool
    null_direction: FloatArray
    weakest: tuple[str, ...]
    excitation: FloatArray | None = None
    unexcited: tuple[str, ...] = ()
    null_shares: FloatArray | None = None

    @property
    def relative_singular_value(self) -> float:
        top = float(self.singular_values[0])
        return float(self.singular_values[-1]) / top if top > 0.0 else 0.0


def analyse_jacobian(J: ArrayLike, names: Sequence[str],
                     min_relative_sv: float = DEFAULT_MIN_RELATIVE_SV,
                     share: float = 0.3, *, column_scales: ArrayLike | None = None,
                     min_excitation: float = DEFAULT_MIN_EXCITATION) -> Observability:
    """Analyse ``J`` (m, p) whose columns are the parameters ``names`` (p,).

    column_scales: ``c`` (p,), each column's norm at full excitation, in the column's unit
    (residual unit per parameter unit; module docstring, test 1); None: ``σ_1`` of the
    unscaled ``J`` for every column (only for columns of one unit). min_excitation: the
    least accepted ``e_k = |J_k| / c_k``.
    """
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
    if column_scales is None:
        ref = np.full(len(names), float(np.linalg.norm(Ja, 2)))
    else:
        ref = np.array(column_scales, dtype=np.float64).reshape(-1)
        if ref.shape != (len(names),) or not np.all(np.isfinite(ref)) or np.any(ref < 0.0):
            raise ProbeCalibrationError(
                f"column_scales must be {len(names)} finite numbers >= 0, got "
                f"{np.asarray(column_scales).tolist()!r}")
    excitation = np.divide(norms, ref, out=np.zeros_like(norms), where=ref > 0.0)
    dead = ~(excitation >= min_excitation) | (norms == 0.0)
    Js = np.where(dead, 0.0, Ja / np.where(dead, 1.0, norms))
    _, sv, Vt = np.linalg.svd(Js, full_matrices=False)
    v = Vt[-1] * np.sign(Vt[-1][np.argmax(np.abs(Vt[-1]))])
    rel = float(sv[-1] / sv[0]) if sv[0] > 0 else 0.0
    null = sv < min_relative_sv * sv[0] if sv[0] > 0 else np.ones(sv.shape, dtype=bool)
    several = np.count_nonzero(null) > 1
    # Several free directions: the share of each parameter axis in the null space.
    w = np.linalg.norm(Vt[null], axis=0) if several else np.abs(v)
    order = np.argsort(-w, kind="stable")
    weakest = tuple(names[k] for k in order if w[k] >= share * np.max(w))
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")
    unexcited = tuple(names[k] for k in range(len(names)) if dead[k])
    return Observability(names, sv, cond, rel >= min_relative_sv and not unexcited, v, weakest,
                         excitation, unexcited, w if several else None)


def require_observable(obs: Observability, note: str = "") -> Observability:
    """Return ``obs`` if observable, else raise UnobservableError naming the parameters."""
    if not obs.observable:
        idx = [obs.names.index(n) for n in obs.weakest]
        if obs.unexcited:
            e = obs.excitation
            zero = ", ".join(n if e is None else f"{n} (excitation {e[obs.names.index(n)]:.1e})"
                             for n in obs.unexcited)
            note = (f"the pose set does not excite {zero}: its Jacobian column is numerically "
                    f"zero against the parameter's physical scale" + (f"; {note}" if note
                                                                      else ""))
        weights = obs.null_direction if obs.null_shares is None else obs.null_shares
        raise UnobservableError(obs.weakest, [float(weights[k]) for k in idx],
                                obs.relative_singular_value, note)
    return obs
