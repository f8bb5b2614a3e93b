"""``trusbot detect FILE``: run the detectors on a recorded frame (PNG, or a PLUS sequence
``.igs.mha``/``.mhd`` as PLUS writes them) and draw what they found.

* ``--what line,blobs,fiducials`` (default ``line``); ``--frame N`` of a sequence, or
  ``--all`` for a summary over every frame (found, and why not, per detector);
* ``--phantom PLUS.xml``: a PLUS device set whose ``<PhantomDefinition>`` gives the N-wire
  geometry and whose ``<Segmentation>`` gives the approximate spacing (``--spacing`` overrides);
* ``--roi U0,V0,U1,V1``: search box (px, half-open), e.g. the scanner's image region;
* ``--out PNG``: the frame with the results drawn (client.annotate), written atomically.

Frames of a sequence are taken in PLUS's MF orientation (PLUS segments in MF), whatever the
file's ``UltrasoundImageOrientation``.

Exit codes: 0 every detector asked for found something (``--all``: in at least one frame);
1 a detector found nothing (its reason is printed); 2 bad arguments or unreadable files.
"""

from __future__ import annotations

import os
from collections import Counter
from pathlib import Path
from typing import Annotated

import cv2
import numpy as np
import typer
from numpy.typing import NDArray

from calib.blobs import find_blobs
from calib.echo_filters import DEFAULT_SPACING_MM_PER_PX
from calib.fiducials import FiducialDetection, MultiNPhantom, find_fiducials
from calib.lines import LineDetectorSettings, find_line
from client.annotate import annotate, fiducial_verdict, line_verdict
from client.printing import console, error
from drivers.atomic import fsync_dir
from drivers.plus_config import PlusConfigError, read_phantom_definition, read_segmentation_settings
from drivers.sequence_io import SequenceFormatError, read_sequence, reorient

DETECTORS = ("line", "blobs", "fiducials")


def _frames(path: Path) -> NDArray[np.uint8]:
    name = path.name.lower()
    if name.endswith((".mha", ".mhd")):
        seq = read_sequence(path)
        return np.ascontiguousarray(reorient(seq.images, seq.image_orientation, "MF"))
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise typer.BadParameter(f"{path}: not an image or PLUS sequence", param_hint="FILE")
    return np.asarray(img, dtype=np.uint8)[None]


def _roi(text: str | None) -> tuple[int, int, int, int] | None:
    if text is None:
        return None
    try:
        u0, v0, u1, v1 = (int(x) for x in text.split(","))
    except ValueError:
        raise typer.BadParameter(f"{text!r}: expected U0,V0,U1,V1 (integers, px)",
                                 param_hint="--roi") from None
    return (u0, v0, u1, v1)


def _write_png(path: Path, image: NDArray[np.uint8]) -> None:
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise OSError(f"cannot encode {path}")
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        f.write(buf.tobytes())
        f.flush()
        os.fsync(f.fileno())
    tmp.replace(path)
    fsync_dir(path.parent)


def detect_command(
    file: Annotated[Path, typer.Argument(help="PNG/JPEG frame or PLUS sequence (.mha/.mhd)")],
    what: Annotated[str, typer.Option("--what", help="Detectors: line,blobs,fiducials")] = "line",
    frame: Annotated[int, typer.Option("--frame", help="Frame of a sequence.")] = 0,
    all_frames: Annotated[bool, typer.Option("--all", help="Every frame: a summary.")] = False,
    phantom: Annotated[Path | None, typer.Option(
        "--phantom", help="PLUS device set XML (N-wire geometry, segmentation spacing).")] = None,
    spacing: Annotated[float | None, typer.Option(
        "--spacing", help="Approximate pixel size, mm/px.")] = None,
    roi: Annotated[str | None, typer.Option("--roi", help="Search box U0,V0,U1,V1 px.")] = None,
    out: Annotated[Path | None, typer.Option("--out", help="Annotated PNG to write.")] = None,
) -> None:
    """Run the detectors on a recorded frame and show what they found (and why not)."""
    wanted = [w.strip() for w in what.split(",") if w.strip()]
    bad = [w for w in wanted if w not in DETECTORS]
    if bad or not wanted:
        error(f"--what: {bad or what!r} not among {', '.join(DETECTORS)}")
        raise typer.Exit(2)
    box = _roi(roi)
    ph: MultiNPhantom | None = None
    s = spacing
    try:
        if phantom is not None:
            ph = read_phantom_definition(phantom)
            if s is None:
                s = read_segmentation_settings(phantom).approximate_spacing_mm_per_px
        frames = _frames(file)
    except (PlusConfigError, SequenceFormatError, OSError) as exc:
        error(f"{exc}")
        raise typer.Exit(2) from None
    if "fiducials" in wanted and ph is None:
        error("--what fiducials needs --phantom PLUS.xml (the wire geometry)")
        raise typer.Exit(2)
    s = DEFAULT_SPACING_MM_PER_PX if s is None else s
    settings = LineDetectorSettings.from_mm(s) if spacing is not None or phantom else None
    indices = range(len(frames)) if all_frames else [frame]
    if not all_frames and not 0 <= frame < len(frames):
        error(f"--frame {frame}: {file} has {len(frames)} frames")
        raise typer.Exit(2)
    tally: dict[str, Counter[str]] = {w: Counter() for w in wanted}
    found_any = {w: False for w in wanted}
    last = None
    for i in indices:
        img = frames[i]
        line = find_line(img, roi=box, settings=settings or LineDetectorSettings()) \
            if "line" in wanted else None
        blobs = find_blobs(img, spacing_mm_per_px=s, roi=box) if "blobs" in wanted else []
        fid = find_fiducials(img, ph, spacing_mm_per_px=s, roi=box) \
            if "fiducials" in wanted and ph is not None else None
        if line is not None:
            v = line_verdict(line)
            tally["line"][line.reason.value if line.reason else "found"] += 1
            found_any["line"] |= v.found
            if not all_frames:
                console.print(v.text)
        if "blobs" in wanted:
            tally["blobs"]["found" if blobs else "none"] += 1
            found_any["blobs"] |= bool(blobs)
            if not all_frames:
                console.print(f"{len(blobs)} compact echoes" + "".join(
                    f"\n  ({b.centroid_px[0]:.1f}, {b.centroid_px[1]:.1f}) px, intensity "
                    f"{b.intensity:.1f}" for b in blobs[:12]))
        if fid is not None:
            fv = fiducial_verdict(fid)
            tally["fiducials"]["found" if isinstance(fid, FiducialDetection)
                               else fid.reason] += 1
            found_any["fiducials"] |= fv.found
            if not all_frames:
                console.print(fv.text)
                if isinstance(fid, FiducialDetection):
                    for p in fid.points_px:
                        console.print(f"  ({p[0]:.2f}, {p[1]:.2f}) px")
        last = (img, line, blobs, fid)
    if all_frames:
        for w in wanted:
            parts = ", ".join(f"{k} {n}" for k, n in tally[w].most_common())
            console.print(f"{w}: {len(indices)} frames: {parts}")
    if out is not None and last is not None:
        img, line, blobs, fid = last
        try:
            _write_png(out, annotate(img, line=line, blobs=blobs, fiducials=fid))
        except OSError as exc:
            error(f"cannot write {out}: {exc}")
            raise typer.Exit(2) from None
        console.print(f"wrote {out}")
    if not all(found_any.values()):
        raise typer.Exit(1)
