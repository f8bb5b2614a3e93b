"""Draw what the detectors found on a frame, so a user can see it (``trusbot frame --detect``,
``trusbot detect``).

Colours (BGR on the gray frame): the chosen line green with its fitted extent, the other line
candidates magenta with their verdict, compact echoes yellow circles, N-wire fiducials red
crosses joined per pattern; the verdict (or the reason there is none) is written at the top.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from calib.blobs import Blob
from calib.fiducials import FiducialDetection, FiducialMiss
from calib.lines import LineSearch

GREEN = (0, 220, 0)
MAGENTA = (220, 0, 220)
YELLOW = (0, 220, 220)
RED = (0, 0, 255)


@dataclass(frozen=True)
class Verdict:
    """One line of text about a detector's result."""

    detector: str
    text: str
    found: bool


def _pt(p: Sequence[float]) -> tuple[int, int]:
    return (round(float(p[0])), round(float(p[1])))


def _label(img: NDArray[np.uint8], text: str, org: tuple[int, int],
           colour: tuple[int, int, int]) -> None:
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, 1, cv2.LINE_AA)


def line_verdict(res: LineSearch) -> Verdict:
    if res.line is None:
        reason = res.reason.value if res.reason else "none"
        return Verdict("line", f"no line: {reason} ({res.message})", False)
    ln = res.line
    return Verdict("line", f"line at ({ln.point_px[0]:.1f}, {ln.point_px[1]:.1f}) px, "
                   f"{np.degrees(ln.angle_rad):.2f} deg, {ln.extent_px:.0f} px long, "
                   f"{ln.thickness_px:.0f} px thick, residual {ln.residual_rms_px:.2f} px", True)


def fiducial_verdict(res: FiducialDetection | FiducialMiss) -> Verdict:
    if isinstance(res, FiducialMiss):
        return Verdict("fiducials", f"no fiducials: {res.reason} ({res.message})", False)
    return Verdict("fiducials", f"{len(res.lines)} pattern lines, "
                   f"{len(res.points_px)} fiducials", True)


def annotate(image: NDArray[np.uint8], *, line: LineSearch | None = None,
             blobs: Sequence[Blob] = (),
             fiducials: FiducialDetection | FiducialMiss | None = None) -> NDArray[np.uint8]:
    """A BGR copy of the gray ``image`` with the detectors' results drawn on it."""
    out = np.asarray(cv2.cvtColor(image, cv2.COLOR_GRAY2BGR), dtype=np.uint8)
    texts: list[tuple[str, tuple[int, int, int]]] = []
    if line is not None:
        for c in line.candidates:
            if c.verdict == "chosen":
                continue
            cv2.line(out, _pt(c.start_px), _pt(c.end_px), MAGENTA, 1, cv2.LINE_AA)
            _label(out, c.verdict, _pt(c.end_px), MAGENTA)
        if line.line is not None:
            a, b = line.line.endpoints_px()
            cv2.line(out, _pt(a), _pt(b), GREEN, 2, cv2.LINE_AA)
        v = line_verdict(line)
        texts.append((v.text, GREEN if v.found else MAGENTA))
    for bl in blobs:
        r = max(3, round(0.5 * np.sqrt(bl.area_px)))
        cv2.circle(out, _pt(bl.centroid_px), r, YELLOW, 1, cv2.LINE_AA)
    if fiducials is not None:
        if isinstance(fiducials, FiducialDetection):
            for pl in fiducials.lines:
                pts = [_pt(p) for p in pl.points_px]
                cv2.line(out, pts[0], pts[-1], RED, 1, cv2.LINE_AA)
                for p in pts:
                    cv2.drawMarker(out, p, RED, cv2.MARKER_CROSS, 9, 1, cv2.LINE_AA)
        v = fiducial_verdict(fiducials)
        texts.append((v.text, RED if v.found else MAGENTA))
    for k, (text, colour) in enumerate(texts):
        _label(out, text, (6, 16 + 16 * k), colour)
    return out
