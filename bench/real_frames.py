"""The detectors on PLUS Toolkit's real recordings, and the simulator against them; prints ONE
JSON object.

Run: ``uv run python bench/real_frames.py [--data DIR]`` (default: the whole recordings in
``../shared/data/plus`` beside the checkout, else the test subset in ``tests/data/plus``).

Per recording: frames; frames where each detector found something; against PLUS's own
frame-by-frame segmentation where it exists (the N-wire rotation recording): the fraction of
PLUS's fiducials found within 1.5 px, the median distance, and our fiducials not within 1.5 px
of one of PLUS's ("extra"); false lines (any line in the N-wire frames, where there is no
plane; in the prostate frames, a line in the tissue's speckle rather than on the container's
bright wall); why there was no line (counts per reason); frames per second of each
detector on one core.  Speed is also given as a ratio to a reference operation timed in the
same run on the same frames (a Gaussian blur and a threshold of the frame), because these
machines are shared.

``simulator``: the realism figures of the default simulator next to the recordings'
(simulators/ultrasound/realism.py; the bands are in tests/test_sim_realism.py), and its frame
rate on the plane rig.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from calib.blobs import detect_blob, find_blobs  # noqa: E402
from calib.fiducials import FiducialDetection, find_fiducials  # noqa: E402
from calib.lines import find_line  # noqa: E402
from drivers.plus_config import (  # noqa: E402
    read_phantom_definition,
    read_segmentation_baseline,
    read_segmentation_settings,
)
from drivers.sequence_io import read_sequence, reorient  # noqa: E402
from simulators.ultrasound import (  # noqa: E402
    ProbeModel,
    UltrasoundSimulator,
    gelatin_scene,
    image_pose_for_point,
    plane_tank_scene,
    probe_pose_for_plane,
    string_grid_scene,
)
from simulators.ultrasound.realism import (  # noqa: E402
    background_level,
    echo_size_mm,
    median_along,
    speckle_contrast,
    speckle_grain_mm,
)

CONFIG = "PlusDeviceSet_iCal_CalibrationOnly_FrameGrabber.xml"
BASELINE = "USTC_FrameGrabber_ProbeRotationData_Segmentation_baseline.xml"
NWIRE = ("USTC_FrameGrabber_ProbeRotationData", "USTC_FrameGrabber_ProbeTranslationData",
         "USTC_FrameGrabber_TemplateTranslationData", "USTC_FrameGrabber_RandomStepperMotionData2")


def _find(data: Path, stem: str) -> Path | None:
    for ext in (".igs.mha", ".igs.mhd"):
        if (data / (stem + ext)).exists():
            return data / (stem + ext)
    return None


def _frames(path: Path) -> NDArray[np.uint8]:
    seq = read_sequence(path)
    return np.ascontiguousarray(reorient(seq.images, seq.image_orientation, "MF"))


def _fps(fn: Callable[[NDArray[np.uint8]], object], frames: NDArray[np.uint8],
         repeats: int = 3) -> float:
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        for img in frames:
            fn(img)
        best = min(best, time.perf_counter() - t)
    return len(frames) / best



def _reference(img: NDArray[np.uint8]) -> object:
    return cv2.threshold(cv2.GaussianBlur(img, (0, 0), 2.0), 128, 255, cv2.THRESH_BINARY)


def bench_recordings(data: Path) -> dict[str, Any]:
    out: dict[str, Any] = {}
    phantom = read_phantom_definition(data / CONFIG)
    spacing = read_segmentation_settings(data / CONFIG).approximate_spacing_mm_per_px
    base = read_segmentation_baseline(data / BASELINE)
    for stem in (*NWIRE, "Prostate10_video", "BoneUltrasound_L14"):
        path = _find(data, stem)
        if path is None:
            continue
        frames = _frames(path)
        rec: dict[str, Any] = {"frames": len(frames)}
        lines = [find_line(img) for img in frames]
        rec["line"] = {"found": sum(r.line is not None for r in lines),
                       "why_not": dict(Counter(r.reason.value for r in lines if r.reason))}
        if stem in NWIRE:
            rec["line"]["false_lines"] = rec["line"]["found"]  # no plane in these frames
        elif stem.startswith("Prostate"):
            # A line may be found on the container's bright wall, never in the speckle.
            rec["line"]["in_tissue_texture"] = sum(
                1 for img, r in zip(frames, lines, strict=True) if r.line is not None
                and median_along(img, *r.line.endpoints_px()) < np.percentile(img[img > 0], 90))
        ref_fps = _fps(_reference, frames)
        rec["fps"] = {"reference_blur_threshold": round(ref_fps, 1),
                      "find_line": round(_fps(find_line, frames), 1),
                      "detect_blob": round(_fps(detect_blob, frames), 1)}
        if stem in NWIRE:
            fids = [find_fiducials(img, phantom, spacing_mm_per_px=spacing) for img in frames]
            rec["fiducials"] = {"found": sum(isinstance(f, FiducialDetection) for f in fids),
                                "why_not": dict(Counter(f.reason for f in fids
                                                        if not isinstance(f, FiducialDetection)))}
            rec["fps"]["find_fiducials"] = round(_fps(
                lambda im: find_fiducials(im, phantom, spacing_mm_per_px=spacing), frames), 1)
            if stem == "USTC_FrameGrabber_ProbeRotationData":
                near: list[float] = []
                ours = extra = 0
                for i, ref in zip(base.frame_index, base.points_px, strict=True):
                    f = fids[int(i)]
                    if not isinstance(f, FiducialDetection):
                        near += [float("inf")] * len(ref)
                        continue
                    p = f.points_px
                    d = np.hypot(ref[:, None, 0] - p[None, :, 0], ref[:, None, 1] - p[None, :, 1])
                    near += d.min(axis=1).tolist()
                    ours += len(p)
                    extra += int(np.count_nonzero(d.min(axis=0) > 1.5))
                a = np.asarray(near)
                rec["fiducials"]["vs_plus_baseline"] = {
                    "plus_fiducials": int(a.size),
                    "within_1_5_px": round(float(np.mean(a < 1.5)), 4),
                    "median_px": round(float(np.median(a[np.isfinite(a)])), 3),
                    "ours": ours, "extra": extra,
                    "extra_fraction": round(extra / max(ours, 1), 4)}
        else:
            rec["fps"]["find_blobs"] = round(_fps(lambda im: find_blobs(im), frames), 1)
        for k, v in list(rec["fps"].items()):
            if k != "reference_blur_threshold":
                rec["fps"][f"{k}_vs_reference"] = round(v / ref_fps, 4)
        out[stem] = rec
    return out


def bench_simulator(data: Path) -> dict[str, Any]:
    probe = ProbeModel()
    real: dict[str, Any] = {}
    nw = _find(data, NWIRE[0])
    if nw is not None:
        frames = _frames(nw)[::5]
        sizes, bgs = [], []
        for img in frames:
            sizes += [echo_size_mm(img, b.centroid_px, (0.266593, 0.263840), 1.0, 12)
                      for b in find_blobs(img, spacing_mm_per_px=0.26)[:6]]
            bgs.append(background_level(img[40:340, 50:600]))
        s, bg = np.median(np.array(sizes), axis=0), np.median(np.array(bgs), axis=0)
        real.update(wire_lateral_mm=float(s[0]), wire_axial_mm=float(s[1]),
                    water_median=float(bg[0]), water_p95=float(bg[1]))
    pr = _find(data, "Prostate10_video")
    if pr is not None:
        seq = read_sequence(pr)
        g = [speckle_grain_mm(im[200:300, 380:460], (0.3, 0.3)) for im in seq.images]
        real.update(grain_lateral_mm=float(np.median([x.lateral_mm for x in g])),
                    grain_axial_mm=float(np.median([x.axial_mm for x in g])),
                    speckle_contrast=float(np.median([speckle_contrast(im[200:300, 380:460])
                                                      for im in seq.images])))
    sim: dict[str, Any] = {}
    grid = UltrasoundSimulator(string_grid_scene(), probe, seed=5)
    Rg = np.column_stack([(1.0, 0.0, 0.0), (0.0, 0.0, -1.0), (0.0, 1.0, 0.0)])
    T = image_pose_for_point((0.0, 0.0, 10.0), (0.0, 30.0), Rg) @ np.linalg.inv(probe.T_P_I)
    img, tr = grid.render(T, 60.0)
    sz = [echo_size_mm(img, b.centre_px, probe.scales(60.0), 0.0, 30) for b in tr.blobs
          if b.in_view]
    s = np.median(np.array(sz), axis=0)
    sim.update(wire_lateral_mm=float(s[0]), wire_axial_mm=float(s[1]))
    tank = UltrasoundSimulator(plane_tank_scene(), probe, seed=2)
    T = probe_pose_for_plane(probe, tank.scene.phantoms[0], 50.0, np.deg2rad(5.0), 0.0)
    img, tr = tank.render(T, 80.0)
    v = int(tr.line.point_px[1]) if tr.line else 300
    med, p95 = background_level(img[60:v - 40, 200:520])
    sim.update(water_median=med, water_p95=p95)
    gel = UltrasoundSimulator(gelatin_scene(), probe, seed=3)
    Tg = image_pose_for_point((0.0, 0.0, 30.0), (0.0, 30.0), np.eye(3)) @ np.linalg.inv(
        probe.T_P_I)
    img, _ = gel.render(Tg, 60.0)
    g1 = speckle_grain_mm(img[100:180, 300:420], probe.scales(60.0))
    sim.update(grain_lateral_mm=g1.lateral_mm, grain_axial_mm=g1.axial_mm,
               speckle_contrast=speckle_contrast(img[100:180, 300:420]))
    n = 30
    t = time.perf_counter()
    for k in range(n):
        tank.render(T, 60.0, gain_db=float(k % 3))
    fps = n / (time.perf_counter() - t)
    return {"real": {k: round(v, 3) for k, v in real.items()},
            "simulated": {k: round(float(v), 3) for k, v in sim.items()},
            "ratio_sim_over_real": {k: round(float(sim[k]) / v, 3) for k, v in real.items()
                                    if k in sim and v},
            "render_fps_plane_rig": round(fps, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    shared = ROOT.parent / "shared" / "data" / "plus"
    ap.add_argument("--data", type=Path,
                    default=shared if shared.exists() else ROOT / "tests" / "data" / "plus")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    data: Path = args.data
    if not (data / CONFIG).exists():
        # The shared copy has PLUS's configuration; the subset has it too.
        raise SystemExit(f"{data}: no {CONFIG}")
    out = {"data": str(data), "recordings": bench_recordings(data),
           "simulator": bench_simulator(data)}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
