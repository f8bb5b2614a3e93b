"""The ``validate`` job: Kim 2013's three validation experiments (IV-A..C, results V-A..C) run
on the simulated world through the same guidance jobs a user runs, with a report.

Wiring (what the ``validate`` command passes)::

    def validate(r: ValidateRequest) -> JobReply:
        if self.sim_world is None:
            raise NotFoundError("validate needs the simulated world (--sim): its ground "
                                "truth stands in for the imaged markers and the CT")
        gj = scan_jobs()
        slice_calibration(self.store, self.current_depth())   # refuse at once, not in a job
        gj.active_guide()                                     # a needle calibration is needed
        job = self.jobs.start("validate", lambda ctx: run_validation(
            ctx, gj, self.store, self.sim_world, r))
        return JobReply(job=job.status())

``run_validation(ctx, gj, store, world_truth, req, settings=None) -> dict``:

* ``ctx``: the job's :class:`~daemon.guidance.jobs.JobContext` (progress, cancel);
* ``gj``: :class:`~daemon.guidance.scan_job.GuidanceJobs` (its ``scan``, ``target`` and moves
  are what the experiments use, so they exercise what a user would);
* ``store``: the calibration store; the ACTIVE probe and needle calibrations are the ones
  validated, and the report names them (a needle calibration made with another probe
  calibration than the active one is flagged);
* ``world_truth``: the simulated probe world (:class:`SimTruth`: ``set_scene``,
  ``true_T_W_P``, ``T_W_R``, ``true_guide_g_P``/``true_guide_q_P``, ``true_inclusions_R``,
  ``scene_name``). Swapping the phantom is what a lab technician does between experiments;
  the true needle guide stands in for the implanted-and-imaged markers (b) and for the CT (c);
* ``req``: :class:`~protocol.messages.ValidateRequest` (``experiments``, ``report``: the
  report's name; its folder is :func:`report_dir`, under the service's storage);
* ``settings``: :class:`ValidationSettings` (scan steps, reference pose...), defaults chosen
  so the three experiments take about 2 minutes on the simulator.

The robot must be enabled and homed. All experiments start from the reference pose (default:
the joints when the job starts), and the job ends there with the original phantom back.

Experiments
-----------
(a) String grid (IV-A, V-A): the grid phantom is swapped in, a rotary scan (±60° about the probe
    axis) reconstructs it with the active probe calibration, the six strings are segmented and
    fitted (:func:`calib.validation.segment_lines`), and the 15 string-pair angles and 36
    intersection-pair distances are compared with the CAD grid; accuracy = mean of
    (measured − true), precision = sample std (ddof = 1).
(b) Reversed targeting (IV-B, V-B, Table I): at each of the 12 orientations ``(Ry, Rx, Rz)`` of
    Table I (insertion ``d`` of the reference pose) the marker position predicted by forward
    kinematics and the needle calibration, ``R_q = F(θ)·P_q`` (θ the measured joints), is
    compared with where the TRUE guide puts the needle point, ``R_p = T_R_P,true·P_q,true``
    (what imaging the implanted marker measures in the paper, without the marker's migration
    and segmentation error). Table of ``R_p − R_q`` (X, Y, Z, norm) with accuracy (column
    means) and precision (column sample std).
(c) Direct targeting (IV-C, V-C): the gelatin phantom is swapped in and rotary-scanned, its six
    inclusions segmented (:func:`calib.validation.segment_blobs`); each centroid is targeted
    with the needle point (``target`` job, ``mode="tip"``: inverse kinematics puts the fully
    inserted calibration needle's point on it) and the TRUE needle point at the reached joints
    is compared with the TRUE inclusion centre (the paper's CT measurement). Also reported: the
    segmentation error (centroid − truth) and the aiming error (tip − centroid).

Verdict: each experiment PASSes when its accuracy and precision are within the tolerances of
``[guidance.validation]`` (the paper's figures with a margin; direct targeting also needs the
inclusions segmented and every one of them reached) and FAILs otherwise, or when it did not
complete; the validation passes when every experiment asked for does (:func:`verdict`).

Report (:func:`report_dir`, each file written atomically; a rerun of the same name replaces
them):
``report.md`` (the verdict, tables, calibrations used), ``report.json`` (every number), PNG
plots drawn with OpenCV (``string_grid_angles.png``, ``string_grid_distances.png``,
``string_grid_mip.png``, ``reversed_targeting.png``, ``direct_targeting.png``,
``gelatin_mip.png``).

Units: mm and radians inside; degrees in the report where it says so.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from calib.gates import Check
from calib.reconstruct import Reconstructor, Volume
from calib.validation import (
    TABLE_I,
    TABLE_I_ORIENTATIONS_DEG,
    StringGridResult,
    TargetingTable,
    match_points,
    segment_blobs,
    segment_lines,
    string_grid_validation,
    targeting_table,
)
from config.models import ValidationTolerances
from daemon.guidance.jobs import JobContext
from daemon.guidance.scan_job import GuidanceJobs, slice_calibration
from daemon.guidance.store import CalibrationStore
from drivers.volume_io import read_volume
from protocol.errors import OutOfLimitsError, WrongStateError
from protocol.messages import ScanRequest, TargetRequest, ValidateRequest
from protocol.results import ScanResult, ValidationResult

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

PAPER = {
    "string_grid_angle_deg": (0.08, 0.46),
    "string_grid_distance_mm": (0.06, 0.40),
    "reversed_norm_mm": (2.356, 0.937),
    "direct_norm_mm": (1.55, 0.55),
}
"""Kim 2013 V-A..C (accuracy, precision), for the report's comparison columns."""


class SimTruth(Protocol):
    """What the validation reads from the simulated world (simulators.probe_world)."""

    scene_name: str
    T_W_R: FloatArray
    true_guide_g_P: FloatArray
    true_guide_q_P: FloatArray

    def set_scene(self, name: str) -> None: ...

    def true_T_W_P(self) -> FloatArray: ...

    def true_inclusions_R(self) -> list[FloatArray]: ...


@dataclass(frozen=True)
class ValidationSettings:
    """Knobs of the validation run.

    reference_q: joints (rad, rad, rad, mm) the experiments start from; None = the joints when
    the job starts. scan_half_range_deg / scan_step_deg / spacing_mm: the rotary scans of (a)
    and (c) (±60° in 2° steps at 1 mm voxels by default: ~60 frames each). grid_spacing_mm /
    grid_layer_gap_mm: the CAD string grid. n_inclusions: inclusions expected in (c).
    string_sigma_mm: smoothing before the strings are thresholded (one voxel: unsmoothed, a
    0.36 mm string in 1 mm voxels breaks into pieces that pass for separate strings).
    blob_k_sigma: detection threshold of the inclusions in noise σ of the smoothed volume
    (2: with the simulator's speckle fitted to real TRUS recordings, 1.5 lets speckle
    clusters of a few grains pass for inclusions; the test asks for 5 of the 6).
    speed_scale: of every move; reversed_speed_scale: of the moves between Table I's
    orientations (up to 40° per joint: slower keeps a loaded machine's scheduling stalls from
    growing into following-error faults).
    """

    reference_q: tuple[float, float, float, float] | None = None
    scan_half_range_deg: float = 60.0
    scan_step_deg: float = 2.0
    spacing_mm: float = 1.0
    grid_spacing_mm: float = 20.0
    grid_layer_gap_mm: float = 20.0
    n_inclusions: int = 6
    string_sigma_mm: float = 1.0
    speed_scale: float = 1.0
    reversed_speed_scale: float = 0.5
    blob_k_sigma: float = 2.0


class _Sub(JobContext):
    """A slice [lo, hi] of the parent job's progress, stages prefixed with the experiment."""

    def __init__(self, parent: JobContext, lo: float, hi: float, label: str) -> None:
        self.job = parent.job
        self._parent = parent
        self._lo, self._hi, self._label = lo, hi, label

    def progress(self, fraction: float, stage: str, message: str = "") -> None:
        f = self._lo + (self._hi - self._lo) * max(0.0, min(1.0, fraction))
        self._parent.progress(f, f"{self._label}: {stage}", message)


# --------------------------------------------------------------------------- the job
def report_dir(storage_dir: Path | str, name: str) -> Path:
    """``<storage_dir>/reports/<name>``: a request names its report, never a path (``name``
    is a validated chunk, ``protocol.messages.Name``)."""
    return Path(storage_dir).resolve() / "reports" / name


def run_validation(
    ctx: JobContext,
    gj: GuidanceJobs,
    store: CalibrationStore,
    world_truth: SimTruth,
    req: ValidateRequest,
    settings: ValidationSettings | None = None,
) -> ValidationResult:
    """Run the experiments of ``req.experiments`` and write the report (module docstring).
    Returns the job result: report files, calibrations used and the summary figures."""
    s = settings or ValidationSettings()
    t_start = time.monotonic()
    q_start = gj._require_ready("validate")
    q_ref = list(s.reference_q) if s.reference_q is not None else list(q_start)
    scene0 = world_truth.scene_name
    cal = _calibrations_used(gj, store)
    out_dir = report_dir(gj.config.guidance.storage_dir, req.report or ctx.job.id)
    out_dir.mkdir(parents=True, exist_ok=True)
    report: dict[str, Any] = {
        "format": "trusbot.validation-report.v1",
        "job_id": ctx.job.id,
        "wall_time": time.time(),
        "calibrations": cal,
        "settings": _settings_dict(s, q_ref),
        "experiments": {},
        "paper": {k: list(v) for k, v in PAPER.items()},
    }
    files: dict[str, str] = {}
    wanted = list(dict.fromkeys(req.experiments))
    span = 1.0 / max(len(wanted), 1)
    runners: dict[str, Callable[[JobContext], dict[str, Any]]] = {
        "string_grid": lambda c: _string_grid(c, gj, world_truth, q_ref, s, out_dir, files),
        "reversed": lambda c: _reversed(c, gj, world_truth, q_ref, s, out_dir, files),
        "direct": lambda c: _direct(c, gj, world_truth, q_ref, s, out_dir, files),
    }
    interrupted: BaseException | None = None
    try:
        for i, name in enumerate(wanted):
            sub = _Sub(ctx, 0.97 * i * span, 0.97 * (i + 1) * span, name)
            t0 = time.monotonic()
            try:
                res = runners[name](sub)
            except ValueError as exc:  # segmentation / maths: report it, go on
                log.warning("validation %s: %s", name, exc)
                res = {"ok": False, "error": str(exc)}
            res["duration_s"] = time.monotonic() - t0
            report["experiments"][name] = res
        ctx.progress(0.98, "return", "back to the start pose, original phantom")
        gj._move(ctx, list(q_start), s.speed_scale)
        world_truth.set_scene(scene0)
    except BaseException as exc:
        interrupted = exc
        report["interrupted"] = f"{type(exc).__name__}: {exc}"
        raise
    finally:
        report["duration_s"] = time.monotonic() - t_start
        report["verdict"] = verdict(report["experiments"], wanted, gj.config.guidance.validation)
        files["report.md"] = str(out_dir / "report.md")
        files["report.json"] = str(out_dir / "report.json")
        report["files"] = dict(files)
        _atomic_write(out_dir / "report.json", json.dumps(report, indent=1).encode())
        _atomic_write(out_dir / "report.md", markdown_report(report).encode())
        if interrupted is not None:
            log.warning("validation %s interrupted; partial report in %s", ctx.job.id, out_dir)
    return ValidationResult(
        report_dir=str(out_dir),
        files=files,
        calibrations=cal,
        summary=_summary(report),
        verdict=report["verdict"],
        duration_s=float(report["duration_s"]),
    )


# --------------------------------------------------------------------------- verdict
def _experiment_checks(name: str, e: dict[str, Any], tol: ValidationTolerances) -> list[Check]:
    """The PASS criteria of one experiment's results ``e`` (Kim 2013 V-A..C with a margin)."""
    if name == "string_grid":
        if not e.get("ok"):
            return []
        a, d = e["angle_stats_deg"], e["distance_stats_mm"]
        pa, pd = PAPER["string_grid_angle_deg"], PAPER["string_grid_distance_mm"]
        return [
            Check("angle_accuracy_deg", "string-pair angle accuracy |mean|", abs(a["accuracy"]),
                  None, tol.grid_angle_accuracy_deg, "deg", f"paper {pa[0]}°"),
            Check("angle_precision_deg", "string-pair angle precision (std)", a["precision"],
                  None, tol.grid_angle_precision_deg, "deg", f"paper {pa[1]}°"),
            Check("distance_accuracy_mm", "intersection distance accuracy |mean|",
                  abs(d["accuracy"]), None, tol.grid_distance_accuracy_mm, "mm",
                  f"paper {pd[0]} mm"),
            Check("distance_precision_mm", "intersection distance precision (std)",
                  d["precision"], None, tol.grid_distance_precision_mm, "mm",
                  f"paper {pd[1]} mm"),
        ]
    if "table" not in e:
        return []
    t = e["table"]
    if name == "reversed":
        p = PAPER["reversed_norm_mm"]
        return [
            Check("accuracy_mm", "reversed targeting accuracy (mean |R_p − R_q|)",
                  t["accuracy"][3], None, tol.reversed_accuracy_mm, "mm", f"paper {p[0]} mm"),
            Check("precision_mm", "reversed targeting precision (std)", t["precision"][3], None,
                  tol.reversed_precision_mm, "mm", f"paper {p[1]} mm"),
        ]
    p = PAPER["direct_norm_mm"]
    return [
        Check("accuracy_mm", "direct targeting accuracy (mean error)", t["accuracy"][3], None,
              tol.direct_accuracy_mm, "mm", f"paper {p[0]} mm"),
        Check("precision_mm", "direct targeting precision (std)", t["precision"][3], None,
              tol.direct_precision_mm, "mm", f"paper {p[1]} mm"),
        Check("inclusions_segmented", "inclusions segmented", float(e["n_segmented"]),
              float(tol.direct_min_inclusions), None, "",
              f"of {e['n_inclusions_true']} in the phantom"),
        Check("inclusions_not_targeted", "segmented inclusions not targeted (unreachable)",
              float(e["n_segmented"] - e["n_targeted"]), None, 0.0, "",
              "every inclusion found must be reached"),
    ]


def verdict(experiments: dict[str, Any], wanted: Sequence[str],
            tol: ValidationTolerances) -> dict[str, Any]:
    """PASS/FAIL of each experiment asked for (``wanted``) against ``tol``: FAIL when one
    criterion is outside its tolerance, or when the experiment did not complete (its error is
    the reason); the whole validation passes when every experiment does."""
    out: dict[str, Any] = {}
    for name in wanted:
        e = experiments.get(name)
        if e is None:
            out[name] = {"verdict": "FAIL", "failures": ["not run (interrupted)"], "checks": []}
            continue
        checks = _experiment_checks(name, e, tol)
        failures = [c.line() for c in checks if not c.ok]
        if not checks:
            failures = [f"incomplete: {e.get('error', 'no result')}"]
        elif name == "direct" and not e.get("ok"):
            failures += [f"incomplete: {r['error']}" for r in e.get("targets", [])
                         if "error" in r][:3]
        out[name] = {"verdict": "FAIL" if failures else "PASS", "failures": failures,
                     "checks": [c.to_dict() for c in checks]}
    passed = bool(out) and all(v["verdict"] == "PASS" for v in out.values())
    return {"overall": "PASS" if passed else "FAIL", "experiments": out}


def _calibrations_used(gj: GuidanceJobs, store: CalibrationStore) -> dict[str, Any]:
    probe = store.load("probe")
    needle = store.load("needle")
    made_with = needle["result"].get("probe_calibration_id")
    return {
        "probe_id": probe["id"],
        "needle_id": needle["id"],
        "needle_made_with_probe_id": made_with,
        "consistent": made_with == probe["id"],
        "probe_residual_rms_mm": probe["result"].get("residual_rms_mm"),
        "needle_g_P": needle["result"].get("g_P"),
        "needle_q_P_mm": needle["result"].get("q_P_mm"),
        "depth_mm": gj.current_depth(),
    }


def _settings_dict(s: ValidationSettings, q_ref: Sequence[float]) -> dict[str, Any]:
    return {
        "reference_q_deg_mm": [
            math.degrees(q_ref[0]),
            math.degrees(q_ref[1]),
            math.degrees(q_ref[2]),
            float(q_ref[3]),
        ],
        "scan": f"rotary ±{s.scan_half_range_deg:g}° in {s.scan_step_deg:g}° steps, "
        f"{s.spacing_mm:g} mm voxels",
        "grid_spacing_mm": s.grid_spacing_mm,
        "grid_layer_gap_mm": s.grid_layer_gap_mm,
        "n_inclusions": s.n_inclusions,
    }


def _rotary_scan(
    ctx: JobContext, gj: GuidanceJobs, q_ref: Sequence[float], s: ValidationSettings, name: str
) -> tuple[ScanResult, Volume]:
    """The rotary scan through the ``scan`` job, read back from its NRRD with the scanned
    region (``covered``) restored: NRRD keeps one array, not the compounding weight, and the
    segmentation statistics (background median, noise MAD) must not count the empty voxels
    outside the swept fan (they are 0, like speckle in a dark inclusion)."""
    rz = math.degrees(q_ref[2])
    req = ScanRequest(
        kind="rotary",
        start=rz - s.scan_half_range_deg,
        stop=rz + s.scan_half_range_deg,
        step=s.scan_step_deg,
        spacing_mm=s.spacing_mm,
        speed_scale=s.speed_scale,
    )
    scan = gj.scan(ctx, req, save_as=f"{ctx.job.id}-{name}")
    vol = read_volume(scan.path)
    return scan, with_coverage(vol, gj, req, list(q_ref))


def with_coverage(vol: Volume, gj: GuidanceJobs, req: ScanRequest, q0: list[float]) -> Volume:
    """``vol`` with its ``weight`` (1 scanned, 0 not) recomputed: the sweep of ``req`` from
    joints ``q0`` (the poses the scan job visits, by forward kinematics) pasted as constant
    frames into the volume's own grid with the active probe calibration's sector mask."""
    cal = slice_calibration(gj.store, gj.current_depth())
    rec = Reconstructor(vol.grid, cal, method="nearest")
    if cal.mask is None:
        raise WrongStateError("the active probe calibration has no sector mask")
    ones = np.full(cal.mask.shape, 1, np.uint8)
    for q in gj._sweep(q0, req.kind, req.start, req.stop, req.step):
        rec.add(ones, gj.kin.fk(np.asarray(q)))
    # one voxel more: the rim the scan job's hole filling reached (an inclusion near the fan's
    # edge is otherwise rejected as touching unscanned space)
    w = ndimage.binary_dilation(rec.volume().covered).astype(np.float32)
    return Volume(vol.data, vol.spacing_mm, vol.origin_mm, vol.directions, w, vol.metadata)


def _true_T_R_P(world: SimTruth, T_R_P_model: FloatArray, timeout_s: float = 3.0) -> FloatArray:
    """The probe's TRUE pose in R once the simulator's truth has caught up with the robot.

    The truth arrives over zenoh (``sim/robot/joints``) and can lag the robot's measured state
    on a loaded machine, so a pose read right after a move may be the previous one. Accepted
    when three reads 0.1 s apart agree (< 1 µm) AND it is within 5 mm of the model pose at
    the measured joints (a gross check only: consecutive Table I poses are > 10 mm apart, and
    the kinematic errors a simulator could model are far below 5 mm)."""
    T_R_W = np.linalg.inv(world.T_W_R)
    deadline = time.monotonic() + timeout_s
    prev: FloatArray | None = None
    stable = 0
    while True:
        T = np.asarray(T_R_W @ world.true_T_W_P())
        if prev is not None and float(np.abs(T - prev).max()) < 1e-3:
            stable += 1
        else:
            stable = 0
        near = float(np.linalg.norm(T[:3, 3] - T_R_P_model[:3, 3])) < 5.0
        if stable >= 2 and near:
            return T
        if time.monotonic() > deadline:
            raise WrongStateError(
                "the simulator's true pose did not settle near the measured "
                f"one within {timeout_s:g} s"
            )
        prev = T
        time.sleep(0.1)


def _true_tip_R(world: SimTruth, T_R_P_model: FloatArray) -> FloatArray:
    """``R_p``: the TRUE guide's needle point (calibration needle fully inserted) in R."""
    T = _true_T_R_P(world, T_R_P_model)
    return np.asarray(T[:3, :3] @ world.true_guide_q_P + T[:3, 3])


# --------------------------------------------------------------------------- (a) string grid
def _string_grid(
    ctx: JobContext,
    gj: GuidanceJobs,
    world: SimTruth,
    q_ref: Sequence[float],
    s: ValidationSettings,
    out: Path,
    files: dict[str, str],
) -> dict[str, Any]:
    ctx.progress(0.0, "setup", "to the reference pose, string grid in the tank")
    gj._move(ctx, list(q_ref), s.speed_scale)
    world.set_scene("grid")
    scan, vol = _rotary_scan(ctx, gj, q_ref, s, "grid")
    ctx.progress(0.97, "fit", "segmenting the six strings")
    lines = segment_lines(vol, 6, sigma_mm=s.string_sigma_mm)
    res = string_grid_validation(lines, s.grid_spacing_mm, s.grid_layer_gap_mm)
    if float(res.distances_mm.min()) < 0.5 * s.grid_spacing_mm:
        # one string found twice (broken in two components) and another missed
        raise ValueError(
            f"two intersections {res.distances_mm.min():.1f} mm apart: a string "
            "was segmented twice (lengths "
            + ", ".join(f"{ln.length_mm:.0f}" for ln in res.lines)
            + " mm)"
        )
    pair_labels = [f"{a}-{b}" for a, b in res.angle_pairs]
    dist_labels = [f"{a}-{b}" for a, b in res.distance_pairs]
    _write_png(
        out / "string_grid_angles.png",
        bar_chart(
            res.angles_deg - res.true_angles_deg,
            pair_labels,
            "String grid: angle error per string pair (measured - CAD)",
            "deg",
        ),
        files,
    )
    _write_png(
        out / "string_grid_distances.png",
        bar_chart(
            res.distances_mm - res.true_distances_mm,
            dist_labels,
            "String grid: distance error per intersection pair (measured - CAD)",
            "mm",
        ),
        files,
    )
    _write_png(out / "string_grid_mip.png", _grid_mip(vol, res), files)
    return {
        "ok": True,
        "scan": scan.path,
        "frames": scan.frames,
        "probe_calibration_id": scan.probe_calibration_id,
        "angle_stats_deg": _stats(res.angle_stats),
        "distance_stats_mm": _stats(res.distance_stats),
        "angles": [
            {"pair": p, "measured_deg": float(m), "true_deg": float(t)}
            for p, m, t in zip(pair_labels, res.angles_deg, res.true_angles_deg, strict=True)
        ],
        "distances": [
            {"pair": p, "measured_mm": float(m), "true_mm": float(t)}
            for p, m, t in zip(dist_labels, res.distances_mm, res.true_distances_mm, strict=True)
        ],
        "line_rms_mm": res.line_rms_mm.tolist(),
        "intersections_R_mm": res.intersections_mm.tolist(),
    }


def _stats(st: Any) -> dict[str, float]:
    return {
        "accuracy": st.accuracy,
        "precision": st.precision,
        "mean_abs": st.mean_abs,
        "max_abs": st.max_abs,
        "n": st.n,
    }


# --------------------------------------------------------------------------- (b) reversed
def _reversed(
    ctx: JobContext,
    gj: GuidanceJobs,
    world: SimTruth,
    q_ref: Sequence[float],
    s: ValidationSettings,
    out: Path,
    files: dict[str, str],
) -> dict[str, Any]:
    guide, guide_id = gj.active_guide()
    n = len(TABLE_I_ORIENTATIONS_DEG)
    planned = np.zeros((n, 3))
    measured = np.zeros((n, 3))
    joints: list[list[float]] = [[] for _ in range(n)]
    labels = [f"{ry:g}, {rx:g}, {rz:g}" for ry, rx, rz in TABLE_I_ORIENTATIONS_DEG]
    for k, i in enumerate(_visit_order(q_ref)):
        ry, rx, rz = TABLE_I_ORIENTATIONS_DEG[i]
        ctx.progress(
            k / n, "orient", f"orientation {i + 1}/{n}: Ry {ry:g}, Rx {rx:g}, Rz {rz:g} deg"
        )
        q = [math.radians(ry), math.radians(rx), math.radians(rz), float(q_ref[3])]
        gj._move(ctx, q, s.reversed_speed_scale)
        q_meas = np.asarray([j.position for j in gj.robot.state().joints])
        T = gj.kin.fk(q_meas)
        planned[i] = T[:3, :3] @ guide.q_P + T[:3, 3]  # R_q = F(θ)·P_q
        measured[i] = _true_tip_R(world, T)  # R_p: where the marker really is
        joints[i] = q_meas.tolist()
    tab = targeting_table(np.asarray(measured), np.asarray(planned), labels)
    _write_png(
        out / "reversed_targeting.png",
        _table_chart(tab, "Reversed targeting: R_p - R_q per orientation (Ry, Rx, Rz deg)"),
        files,
    )
    return {
        "ok": True,
        "needle_calibration_id": guide_id,
        "table": _table_dict(tab),
        "paper_table": [list(r) for r in TABLE_I],
        "joints_measured": joints,
        "markdown": tab.markdown("Ry, Rx, Rz [deg]"),
    }


def _visit_order(q_ref: Sequence[float]) -> list[int]:
    """Table I's orientations in a short tour from the reference pose (greedy nearest
    neighbour in joint space, max-norm in degrees); the table keeps the paper's row order.
    Shorter moves, and no 60° rz swing between every two rows."""
    left = list(range(len(TABLE_I_ORIENTATIONS_DEG)))
    at = np.degrees(np.asarray(q_ref[:3], dtype=np.float64))
    order: list[int] = []
    while left:
        i = min(
            left, key=lambda j: float(np.abs(np.subtract(TABLE_I_ORIENTATIONS_DEG[j], at)).max())
        )
        order.append(i)
        left.remove(i)
        at = np.asarray(TABLE_I_ORIENTATIONS_DEG[i])
    return order


def _table_dict(tab: TargetingTable) -> dict[str, Any]:
    return {
        "columns": ["X_mm", "Y_mm", "Z_mm", "norm_mm"],
        "labels": list(tab.labels),
        "rows": tab.rows.tolist(),
        "accuracy": tab.accuracy.tolist(),
        "precision": tab.precision.tolist(),
    }


# --------------------------------------------------------------------------- (c) direct
def _direct(
    ctx: JobContext,
    gj: GuidanceJobs,
    world: SimTruth,
    q_ref: Sequence[float],
    s: ValidationSettings,
    out: Path,
    files: dict[str, str],
) -> dict[str, Any]:
    ctx.progress(0.0, "setup", "to the reference pose, gelatin phantom in front of the probe")
    gj._move(ctx, list(q_ref), s.speed_scale)
    world.set_scene("gelatin")
    truth = np.asarray(world.true_inclusions_R())
    scan, vol = _rotary_scan(ctx, gj, q_ref, s, "gelatin")
    ctx.progress(0.75, "segment", "segmenting the inclusions")
    blobs = segment_blobs(vol, s.n_inclusions, k_sigma=s.blob_k_sigma)
    if not blobs:
        raise ValueError("no inclusion segmented in the gelatin scan")
    found = np.asarray([b.centre_R_mm for b in blobs])
    idx, seg_err = match_points(found, truth)
    order = np.argsort(idx)  # target in the order of the phantom's inclusions
    rows: list[dict[str, Any]] = []
    tips, targets, trues, labels = [], [], [], []
    for n_done, k in enumerate(order):
        ctx.progress(
            0.8 + 0.2 * n_done / len(order),
            "target",
            f"inclusion {int(idx[k])} ({n_done + 1}/{len(order)})",
        )
        c = found[k]
        row: dict[str, Any] = {
            "inclusion": int(idx[k]),
            "target_R_mm": c.tolist(),
            "true_centre_R_mm": truth[idx[k]].tolist(),
            "segmentation_error_mm": float(seg_err[k]),
            "polarity": blobs[k].polarity,
            "volume_mm3": blobs[k].volume_mm3,
        }
        try:
            r = gj.target(
                ctx,
                TargetRequest(
                    target_R_mm=[float(v) for v in c],
                    mode="tip",
                    move=True,
                    speed_scale=s.speed_scale,
                ),
            )
        except OutOfLimitsError as exc:
            row["error"] = str(exc)
            rows.append(row)
            continue
        q_reached = np.asarray([j.position for j in gj.robot.state().joints])
        tip = _true_tip_R(world, gj.kin.fk(q_reached))
        row.update(
            {
                "q_reached": r.q_reached,
                "true_tip_R_mm": tip.tolist(),
                "error_mm": (tip - truth[idx[k]]).tolist(),
                "error_norm_mm": float(np.linalg.norm(tip - truth[idx[k]])),
                "aiming_error_mm": float(np.linalg.norm(tip - c)),
            }
        )
        rows.append(row)
        tips.append(tip)
        targets.append(c)
        trues.append(truth[idx[k]])
        labels.append(f"inclusion {int(idx[k])}")
    if not tips:
        raise ValueError(
            "no inclusion could be targeted: " + "; ".join(str(r.get("error")) for r in rows)
        )
    tab = targeting_table(np.asarray(tips), np.asarray(trues), labels)
    aim = targeting_table(np.asarray(tips), np.asarray(targets), labels)
    _write_png(
        out / "direct_targeting.png",
        _table_chart(tab, "Direct targeting: true needle point - true inclusion centre"),
        files,
    )
    _write_png(out / "gelatin_mip.png", _blob_mip(vol, truth, found, np.asarray(tips)), files)
    return {
        "ok": len(tips) == len(truth),
        "scan": scan.path,
        "frames": scan.frames,
        "probe_calibration_id": scan.probe_calibration_id,
        "n_inclusions_true": len(truth),
        "n_segmented": len(blobs),
        "n_targeted": len(tips),
        "segmentation_error_mm": {"mean": float(np.mean(seg_err)), "max": float(np.max(seg_err))},
        "aiming": _table_dict(aim),
        "table": _table_dict(tab),
        "targets": rows,
        "markdown": tab.markdown("inclusion"),
    }


# --------------------------------------------------------------------------- report
def _summary(report: dict[str, Any]) -> dict[str, Any]:
    ex = report["experiments"]
    out: dict[str, Any] = {}
    if ex.get("string_grid", {}).get("ok"):
        g = ex["string_grid"]
        out["string_grid"] = {
            "angle_accuracy_deg": g["angle_stats_deg"]["accuracy"],
            "angle_precision_deg": g["angle_stats_deg"]["precision"],
            "angle_max_abs_deg": g["angle_stats_deg"]["max_abs"],
            "distance_accuracy_mm": g["distance_stats_mm"]["accuracy"],
            "distance_precision_mm": g["distance_stats_mm"]["precision"],
            "distance_max_abs_mm": g["distance_stats_mm"]["max_abs"],
        }
    for k in ("reversed", "direct"):
        e = ex.get(k, {})
        if "table" in e:
            t = e["table"]
            out[k] = {
                "accuracy_mm": t["accuracy"][3],
                "precision_mm": t["precision"][3],
                "max_mm": max(r[3] for r in t["rows"]),
                "n": len(t["rows"]),
            }
            if k == "direct":  # how many of the phantom's inclusions were found and reached
                out[k]["n_inclusions"] = e.get("n_inclusions_true")
    for k, e in ex.items():  # what did not run; the verdict judges what did
        if "error" in e or (not e.get("ok") and k != "direct"):
            out.setdefault("failed", []).append(f"{k}: {e.get('error', 'incomplete')}")
    return out


def markdown_report(report: dict[str, Any]) -> str:
    """The report as Markdown (``report.md``)."""
    cal = report["calibrations"]
    st = report["settings"]
    L = [
        "# trusbot validation report (Kim 2013, sections IV-V, on the simulator)",
        "",
        f"Job `{report['job_id']}`, {time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime(report['wall_time']))}"  # noqa: E501
        f", {report.get('duration_s', 0.0):.0f} s.",
        "",
        "## Calibrations used",
        "",
        f"- probe calibration `{cal['probe_id']}` (residual RMS "
        f"{_fmt(cal.get('probe_residual_rms_mm'))} mm), depth setting {cal['depth_mm']:g} mm",
        f"- needle-guide calibration `{cal['needle_id']}`, made with probe calibration "
        f"`{cal['needle_made_with_probe_id']}`"
        + ("" if cal["consistent"] else " — **NOT the active probe calibration**"),
        f"- reference pose (Ry, Rx, Rz deg, d mm): "
        f"{', '.join(f'{v:.2f}' for v in st['reference_q_deg_mm'])}; scans: {st['scan']}",
        "",
    ]
    if "interrupted" in report:
        L += [f"**Interrupted: {report['interrupted']}** (what was done is below)", ""]
    v = report.get("verdict")
    if v is not None:
        L += [f"## Verdict: **{v['overall']}**", "", "| experiment | verdict | why |",
              "| --- | --- | --- |"]
        for name, e in v["experiments"].items():
            why = "; ".join(e["failures"]) or "every criterion within its tolerance"
            L.append(f"| {name} | **{e['verdict']}** | {why} |")
        L += ["", "Criteria (tolerance = the paper's figure with a margin, "
              "`[guidance.validation]`):", ""]
        for name, e in v["experiments"].items():
            L += [f"- {name}: {c['line']}" for c in e["checks"]]
        L.append("")
    ex = report["experiments"]
    g = ex.get("string_grid")
    if g is not None:
        L += ["## (a) Probe calibration accuracy: string grid (IV-A, V-A)", ""]
        if g.get("ok"):
            a, d = g["angle_stats_deg"], g["distance_stats_mm"]
            pa, pd = PAPER["string_grid_angle_deg"], PAPER["string_grid_distance_mm"]
            L += [
                f"Scan `{g['scan']}` ({g['frames']} frames). Six strings fitted (RMS "
                + ", ".join(f"{v:.2f}" for v in g["line_rms_mm"])
                + " mm).",
                "",
                "| measure | n | accuracy (mean) | precision (std) | max abs | paper |",
                "| --- | ---: | ---: | ---: | ---: | --- |",
                f"| string-pair angles [deg] | {a['n']} | {a['accuracy']:.3f} | "
                f"{a['precision']:.3f} | {a['max_abs']:.3f} | {pa[0]} / {pa[1]} |",
                f"| intersection distances [mm] | {d['n']} | {d['accuracy']:.3f} | "
                f"{d['precision']:.3f} | {d['max_abs']:.3f} | {pd[0]} / {pd[1]} |",
                "",
                "| string pair | measured [deg] | CAD [deg] |",
                "| --- | ---: | ---: |",
            ]
            L += [
                f"| {r['pair']} | {r['measured_deg']:.3f} | {r['true_deg']:.0f} |"
                for r in g["angles"]
            ]
            L += ["", "| intersection pair | measured [mm] | CAD [mm] |", "| --- | ---: | ---: |"]
            L += [
                f"| {r['pair']} | {r['measured_mm']:.3f} | {r['true_mm']:.3f} |"
                for r in g["distances"]
            ]
            L += [
                "",
                "![angles](string_grid_angles.png) ![distances](string_grid_distances.png)"
                " ![scan](string_grid_mip.png)",
                "",
            ]
        else:
            L += [f"Failed: {g.get('error')}", ""]
    r = ex.get("reversed")
    if r is not None:
        L += [
            "## (b) Reversed targeting at the 12 orientations of Table I (IV-B, V-B)",
            "",
            "`R_p` = needle point of the TRUE guide at the reached pose (stands for the imaged "
            "marker), `R_q` = forward kinematics with the needle calibration, `F(θ)·P_q`.",
            "",
        ]
        if "markdown" in r:
            p = PAPER["reversed_norm_mm"]
            L += [
                r["markdown"],
                "",
                f"Paper: accuracy {p[0]} mm, precision {p[1]} mm (norm).",
                "",
                "![reversed](reversed_targeting.png)",
                "",
            ]
        else:
            L += [f"Failed: {r.get('error')}", ""]
    d_ = ex.get("direct")
    if d_ is not None:
        L += ["## (c) Direct targeting of the six inclusions (IV-C, V-C)", ""]
        if "markdown" in d_:
            p = PAPER["direct_norm_mm"]
            aim = d_["aiming"]
            L += [
                f"Scan `{d_['scan']}`: {d_['n_segmented']} of {d_['n_inclusions_true']} "
                f"inclusions segmented (centroid error mean "
                f"{d_['segmentation_error_mm']['mean']:.2f} mm, max "
                f"{d_['segmentation_error_mm']['max']:.2f} mm), {d_['n_targeted']} targeted "
                "(mode tip).",
                "",
                "Error = TRUE needle point at the reached joints − TRUE inclusion centre "
                "(stands for the CT):",
                "",
                d_["markdown"],
                "",
                f"Aiming error alone (true point − segmented centroid): accuracy "
                f"{aim['accuracy'][3]:.3f} mm, precision {aim['precision'][3]:.3f} mm.",
                "",
                f"Paper: accuracy {p[0]} mm, precision {p[1]} mm.",
                "",
            ]
            for t in d_["targets"]:
                if "error" in t:
                    L.append(f"- inclusion {t['inclusion']}: not targeted: {t['error']}")
            L += ["", "![direct](direct_targeting.png) ![gelatin](gelatin_mip.png)", ""]
        else:
            L += [f"Failed: {d_.get('error')}", ""]
    return "\n".join(L) + "\n"


def _fmt(v: Any) -> str:
    return f"{v:.3f}" if isinstance(v, int | float) else "?"


def _atomic_write(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def _write_png(path: Path, img: NDArray[np.uint8], files: dict[str, str]) -> None:
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise WrongStateError(f"could not encode {path.name}")
    _atomic_write(path, buf.tobytes())
    files[path.name] = str(path)


# --------------------------------------------------------------------------- plots (OpenCV)
_FONT = cv2.FONT_HERSHEY_SIMPLEX
_COLOURS = ((200, 90, 30), (40, 140, 40), (30, 30, 200), (40, 40, 40))  # BGR


def bar_chart(
    values: Sequence[float] | FloatArray,
    labels: Sequence[str],
    title: str,
    unit: str,
    series: Sequence[str] | None = None,
    width: int = 1000,
    height: int = 420,
) -> NDArray[np.uint8]:
    """A bar chart (BGR image) of ``values``: (n,) one series, or (n, m) m series side by side
    (named in ``series``), a zero line, a labelled y axis in ``unit``, ``labels`` under the
    groups (thinned when crowded)."""
    v = np.asarray(values, dtype=np.float64)
    if v.ndim == 1:
        v = v[:, None]
    n, m = v.shape
    img = np.full((height, width, 3), 255, np.uint8)
    x0, x1, y0, y1 = 70, width - 15, 40, height - 75
    lim = float(np.max(np.abs(v))) if v.size else 1.0
    lim = lim * 1.15 if lim > 0 else 1.0
    lo = -lim if float(np.min(v)) < 0 else 0.0

    def ypx(val: float) -> int:
        return round(y1 - (val - lo) / (lim - lo) * (y1 - y0))

    cv2.putText(img, title, (x0, 25), _FONT, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    for k in range(5):
        val = lo + (lim - lo) * k / 4
        y = ypx(val)
        cv2.line(img, (x0, y), (x1, y), (225, 225, 225), 1)
        cv2.putText(img, f"{val:.2f}", (5, y + 4), _FONT, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, unit, (5, y0 - 12), _FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.line(img, (x0, ypx(0.0)), (x1, ypx(0.0)), (0, 0, 0), 1)
    cv2.line(img, (x0, y0), (x0, y1), (0, 0, 0), 1)
    gw = (x1 - x0) / max(n, 1)
    bw = max(1, int(0.8 * gw / m))
    step = max(1, math.ceil(n * 45 / (x1 - x0)))
    for i in range(n):
        gx = x0 + i * gw + 0.1 * gw
        for j in range(m):
            xa = int(gx + j * bw)
            ya, yb = sorted((ypx(0.0), ypx(float(v[i, j]))))
            cv2.rectangle(
                img, (xa, ya), (xa + bw - 1, max(yb, ya + 1)), _COLOURS[j % len(_COLOURS)], -1
            )
        if i % step == 0:
            cv2.putText(
                img,
                labels[i],
                (int(gx), y1 + 15 + 12 * ((i // step) % 2)),
                _FONT,
                0.33,
                (0, 0, 0),
                1,
                cv2.LINE_AA,
            )
    for j, name in enumerate(series or ()):
        xa = x1 - 90 * (len(series or ()) - j)
        cv2.rectangle(img, (xa, height - 22), (xa + 12, height - 10), _COLOURS[j % 4], -1)
        cv2.putText(img, name, (xa + 16, height - 11), _FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    return img


def _table_chart(tab: TargetingTable, title: str) -> NDArray[np.uint8]:
    labels = [f"{i + 1}" for i in range(len(tab.labels))]
    img = bar_chart(tab.rows, labels, title, "mm", series=("X", "Y", "Z", "norm"))
    txt = (
        f"accuracy (mean) X {tab.accuracy[0]:.2f} Y {tab.accuracy[1]:.2f} "
        f"Z {tab.accuracy[2]:.2f} norm {tab.accuracy[3]:.2f} mm; precision (std) norm "
        f"{tab.precision[3]:.2f} mm"
    )
    cv2.putText(img, txt, (70, img.shape[0] - 30), _FONT, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    return img


def _mip(vol: Volume, axis: int) -> tuple[NDArray[np.uint8], int, int, float]:
    """Maximum-intensity projection along index ``axis``, scaled up to ~600 px: (BGR image,
    the two remaining index axes (rows, cols), pixels per voxel)."""
    data = np.asarray(vol.data, dtype=np.float32)
    p = data.max(axis=axis)
    rest = [a for a in range(3) if a != axis]
    scale = max(1.0, 600.0 / max(p.shape))
    img = cv2.resize(
        np.clip(p, 0, 255).astype(np.uint8),
        None,
        fx=scale,
        fy=scale,
        interpolation=cv2.INTER_NEAREST,
    )
    return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR), rest[0], rest[1], scale


def _grid_mip(vol: Volume, res: StringGridResult) -> NDArray[np.uint8]:
    """MIP across the grid's layers with the six fitted strings (green) and the nine
    intersections (red) drawn over it."""
    normal = np.cross(res.lines[0].direction, res.lines[3].direction)
    axis = int(np.argmax(np.abs(vol.directions.T @ normal)))
    img, ra, ca, sc = _mip(vol, axis)

    def px(p: FloatArray) -> tuple[int, int]:
        ijk = vol.R_to_voxel(p)
        return round(ijk[ca] * sc), round(ijk[ra] * sc)

    for ln in res.lines:
        h = 0.5 * ln.length_mm
        cv2.line(
            img,
            px(ln.point - h * ln.direction),
            px(ln.point + h * ln.direction),
            (0, 200, 0),
            1,
            cv2.LINE_AA,
        )
    for p in res.intersections_mm:
        cv2.circle(img, px(p), 4, (0, 0, 255), 1, cv2.LINE_AA)
    cv2.putText(
        img,
        "string grid MIP: fitted strings, intersections",
        (5, 15),
        _FONT,
        0.45,
        (0, 255, 255),
        1,
        cv2.LINE_AA,
    )
    return img


def _blob_mip(
    vol: Volume, truth: FloatArray, found: FloatArray, tips: FloatArray
) -> NDArray[np.uint8]:
    """MIP of the gelatin scan: true centres (green +), segmented centroids (blue o), true
    needle points (red x)."""
    span = truth.max(axis=0) - truth.min(axis=0)
    axis = int(np.argmin(np.abs(vol.directions.T @ span)))
    data = np.asarray(vol.data, dtype=np.float32)
    p = data.mean(axis=axis)  # mean: the inclusions show as brighter/darker than gelatin
    p = cv2.normalize(p, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    rest = [a for a in range(3) if a != axis]
    sc = max(1.0, 600.0 / max(p.shape))
    img = cv2.cvtColor(
        cv2.resize(p, None, fx=sc, fy=sc, interpolation=cv2.INTER_NEAREST), cv2.COLOR_GRAY2BGR
    )

    def px(q: FloatArray) -> tuple[int, int]:
        ijk = vol.R_to_voxel(q)
        return round(ijk[rest[1]] * sc), round(ijk[rest[0]] * sc)

    for q in truth:
        cv2.drawMarker(img, px(q), (0, 200, 0), cv2.MARKER_CROSS, 14, 1)
    for q in found:
        cv2.circle(img, px(q), 6, (255, 120, 0), 1, cv2.LINE_AA)
    for q in tips:
        cv2.drawMarker(img, px(q), (0, 0, 255), cv2.MARKER_TILTED_CROSS, 10, 1)
    cv2.putText(
        img,
        "gelatin: truth +, segmented o, needle point x",
        (5, 15),
        _FONT,
        0.45,
        (0, 255, 255),
        1,
        cv2.LINE_AA,
    )
    return img


__all__ = [
    "PAPER",
    "SimTruth",
    "ValidationSettings",
    "bar_chart",
    "markdown_report",
    "run_validation",
    "verdict",
]
