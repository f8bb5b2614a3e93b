"""The calibrations' quality gates at the guidance service's edge: bounds from the configuration,
the store-or-refuse decision, and the targeting chain (the checks themselves: calib.gates).

* A result that passes its gates is stored and made active, its gate report in the
  provenance (``provenance["gates"]``).
* A result that fails is refused: the job fails with ``out_of_limits``, one line per failed
  check (quantity, value, bound), and NOTHING is stored or activated — unless the request says
  ``accept_out_of_bounds``: then it is stored, NOT activated, its provenance saying who accepted
  it out of bounds. Activating it takes ``calibration use ... --accept-out-of-bounds``, and
  targeting refuses it even then.
* ``target`` and ``validate`` check the chain of the active calibrations first
  (:func:`require_targeting_chain`).
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Callable
from typing import Any

import numpy as np

from calib.gates import (
    GateReport,
    HandEyeBounds,
    NeedleGuideBounds,
    ProbeBounds,
    StoredCalibration,
    targeting_chain_problems,
)
from config.models import RobotConfig
from daemon.guidance.store import CalibrationStore
from protocol.errors import NotFoundError, OutOfLimitsError, WrongStateError

log = logging.getLogger(__name__)

__all__ = [
    "gate_record",
    "handeye_bounds",
    "needle_bounds",
    "probe_bounds",
    "require_activatable",
    "require_targeting_chain",
    "store_gated",
    "stored_calibration",
]

KIND_NAMES = {"probe": "probe calibration", "needle": "needle-guide calibration",
              "handeye": "hand-eye calibration"}


def needle_bounds(config: RobotConfig) -> NeedleGuideBounds:
    cad, g = config.guidance.needle_guide_cad, config.guidance.gates.needle
    return NeedleGuideBounds(
        stylet_length_mm=cad.stylet_length_mm, stylet_cut_tolerance_mm=g.stylet_cut_tolerance_mm,
        end_tolerance_voxels=g.end_tolerance_voxels, min_voxels_per_length=g.min_voxels_per_length,
        min_inlier_fraction=g.min_inlier_fraction, g_cad_P=cad.direction_in_P,
        cone_half_angle_deg=g.cone_half_angle_deg, q_cad_P_mm=cad.point_in_P_mm,
        cad_needle_length_mm=cad.needle_length_mm, q_radial_tolerance_mm=g.q_radial_tolerance_mm,
        q_axial_tolerance_mm=g.q_axial_tolerance_mm, max_residual_rms_mm=g.max_residual_rms_mm)


def probe_bounds(config: RobotConfig) -> ProbeBounds:
    return ProbeBounds(**config.guidance.gates.probe.model_dump())


def handeye_bounds(config: RobotConfig) -> HandEyeBounds:
    return HandEyeBounds(**config.guidance.gates.handeye.model_dump())


def gate_record(report: GateReport, accepted_by: str | None) -> dict[str, Any]:
    """``provenance["gates"]``: the report, and who accepted it out of bounds (if anyone)."""
    rec = report.to_dict()
    rec["accepted_out_of_bounds"] = accepted_by is not None and not report.passed
    if rec["accepted_out_of_bounds"]:
        rec["accepted_by"] = accepted_by
    return rec


def refusal_message(kind: str, report: GateReport) -> str:
    lines = report.failure_lines()
    return (f"{KIND_NAMES[kind]} refused, no calibration stored (the active one is unchanged): "
            f"{len(lines)} of {len(report.checks)} checks failed:\n  - " + "\n  - ".join(lines)
            + "\n(--accept-out-of-bounds stores it without activating it, for inspection)")


def store_gated(save: Callable[[dict[str, Any], dict[str, Any], bool], str], kind: str,
                result: dict[str, Any], provenance: dict[str, Any], report: GateReport,
                accept_out_of_bounds: bool, client: str) -> tuple[str, bool]:
    """Store ``result`` (``save(result, provenance, activate) -> id``) if it passed its gates
    (active) or if out-of-bounds results are accepted (stored, not active); else raise
    OutOfLimitsError listing the failures. Returns (id, active)."""
    if not report.passed and not accept_out_of_bounds:
        raise OutOfLimitsError(refusal_message(kind, report),
                               {"field": "calibration", "kind": kind,
                                "failed": [c.name for c in report.failures]})
    accepted_by = client if accept_out_of_bounds else None
    provenance = {**provenance, "gates": gate_record(report, accepted_by)}
    cal_id = save(result, provenance, report.passed)
    if not report.passed:
        log.warning("%s %s stored OUT OF BOUNDS (accepted by %s), not activated: %s",
                    KIND_NAMES[kind], cal_id, client, "; ".join(report.failure_lines()))
    return cal_id, report.passed


def stored_calibration(doc: dict[str, Any]) -> StoredCalibration:
    """What the chain check needs of a stored calibration document."""
    prov = doc.get("provenance") or {}
    made_with = doc.get("result", {}).get("probe_calibration_id")
    return StoredCalibration(str(doc["kind"]), str(doc["id"]), float(doc["created"]),
                             GateReport.passed_in(prov.get("gates")),
                             str(made_with) if made_with else None)


def require_activatable(store: CalibrationStore, kind: str, cal_id: str,
                        accept_out_of_bounds: bool) -> None:
    """``calibration use``: an out-of-bounds calibration is activated only when asked to."""
    doc = store.load(kind, cal_id)
    rec = (doc.get("provenance") or {}).get("gates") or {}
    if GateReport.passed_in(rec) is False:
        if not accept_out_of_bounds:
            raise WrongStateError(
                f"{KIND_NAMES[kind]} {cal_id} is out of bounds ("
                + "; ".join(rec.get("failures", [])) + "): it is activated only with "
                "--accept-out-of-bounds, and targeting refuses it even then",
                {"field": "id", "id": cal_id})
        log.warning("%s %s activated OUT OF BOUNDS on request", KIND_NAMES[kind], cal_id)


def require_targeting_chain(store: CalibrationStore, what: str) -> None:
    """Refuse ``what`` (target, validate) unless the active needle-guide calibration was made
    with the active probe calibration, both passed their gates, and no probe calibration is
    newer (calib.gates.chain)."""
    needle = stored_calibration(store.load("needle"))
    try:
        active_probe: StoredCalibration | None = stored_calibration(store.load("probe"))
    except NotFoundError:
        active_probe = None
    full = {c.id: c for c in (active_probe,) if c is not None}
    if needle.made_with_probe_id and needle.made_with_probe_id not in full:
        with contextlib.suppress(NotFoundError):
            full[needle.made_with_probe_id] = stored_calibration(
                store.load("probe", needle.made_with_probe_id))
    probes = [full.get(c["id"]) or StoredCalibration("probe", c["id"], float(c["created"]), None)
              for c in store.list("probe")]
    problems = targeting_chain_problems(needle, active_probe, probes)
    if problems:
        raise WrongStateError(f"{what} refused: " + "; ".join(problems),
                              {"needle_calibration_id": needle.id,
                               "probe_calibration_id": active_probe.id if active_probe else None,
                               "problems": len(problems)})


def voxel_size_mm(spacing_mm: Any) -> float:
    """The voxel size ``h`` of a scan's grid (the largest spacing)."""
    return float(np.max(np.asarray(spacing_mm, dtype=np.float64)))
