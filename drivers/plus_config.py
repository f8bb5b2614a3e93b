"""PLUS Toolkit's XML files, read as PLUS writes them: the device set configuration's
``<PhantomDefinition>`` and ``<Segmentation>`` elements, and a fiducial segmentation baseline
(``<TestResults>`` of PLUS's ``FCal``/``iCal`` regression tests).

Only what trusbot uses is read; everything else in the file is left alone.  Every malformed
value raises :class:`PlusConfigError` naming the file, the element and the attribute.
Coordinates are as PLUS has them: phantom wires in mm in the phantom frame; segmentation points
in px of the image in PLUS's MF orientation (PLUS reorients every frame to MF before it
segments: see :func:`drivers.sequence_io.reorient`).
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from calib.fiducials import MultiNPhantom, NWire, NWirePattern, PhantomDefinitionError
from drivers.errors import DriverError


class PlusConfigError(DriverError, ValueError):
    """A PLUS XML file that cannot be used; names the file, element and attribute."""


@dataclass(frozen=True)
class SegmentationSettings:
    """PLUS's ``<Segmentation>`` attributes that the fiducial detector takes (mm and degrees).

    clip_rectangle: (u0, v0, u1, v1) half-open px box from ClipRectangleOrigin/Size, in MF.
    """

    approximate_spacing_mm_per_px: float
    clip_rectangle: tuple[int, int, int, int] | None
    collinear_points_max_distance_mm: float
    max_angle_difference_deg: float
    max_theta_deg: float
    threshold_image_percent: float
    morphological_opening_bar_size_mm: float
    morphological_opening_circle_radius_mm: float


def _parse(path: str | os.PathLike[str]) -> ET.Element:
    try:
        return ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise PlusConfigError(f"{os.fspath(path)}: not well-formed XML: {exc}") from None


def _floats(path: str | os.PathLike[str], elem: ET.Element, attr: str, n: int | None = None
            ) -> list[float]:
    raw = elem.get(attr)
    where = f"{os.fspath(path)}: <{elem.tag}> {attr}"
    if raw is None:
        raise PlusConfigError(f"{where}: missing")
    try:
        vals = [float(x) for x in raw.split()]
    except ValueError:
        raise PlusConfigError(f"{where}: {raw!r} is not a list of numbers") from None
    if n is not None and len(vals) != n:
        raise PlusConfigError(f"{where}: expected {n} numbers, got {len(vals)}")
    if not all(np.isfinite(vals)):
        raise PlusConfigError(f"{where}: {raw!r} has a non-finite number")
    return vals


def read_phantom_definition(path: str | os.PathLike[str]) -> MultiNPhantom:
    """The ``<PhantomDefinition>`` of a PLUS device set: its N-wire patterns, wires in mm."""
    root = _parse(path)
    pd = root if root.tag == "PhantomDefinition" else root.find("PhantomDefinition")
    if pd is None:
        raise PlusConfigError(f"{os.fspath(path)}: no <PhantomDefinition>")
    desc = pd.find("Description")
    name = desc.get("Name", "") if desc is not None else ""
    geometry = pd.find("Geometry")
    if geometry is None:
        raise PlusConfigError(f"{os.fspath(path)}: <PhantomDefinition> has no <Geometry>")
    patterns = []
    for k, pat in enumerate(geometry.findall("Pattern")):
        if pat.get("Type") != "NWire":
            raise PlusConfigError(f"{os.fspath(path)}: <Pattern> {k + 1} Type "
                                  f"{pat.get('Type')!r} is not supported (only NWire)")
        wires: list[NWire] = []
        for wire in pat.findall("Wire"):
            front = _floats(path, wire, "EndPointFront", 3)
            back = _floats(path, wire, "EndPointBack", 3)
            wires.append(NWire(wire.get("Name", f"Wire{len(wires) + 1}"),
                               (front[0], front[1], front[2]), (back[0], back[1], back[2])))
        if len(wires) != 3:
            raise PlusConfigError(f"{os.fspath(path)}: <Pattern> {k + 1} has {len(wires)} "
                                  "wires, an N-wire pattern has 3")
        patterns.append(NWirePattern((wires[0], wires[1], wires[2])))
    try:
        return MultiNPhantom(name, tuple(patterns))
    except PhantomDefinitionError as exc:
        raise PlusConfigError(f"{os.fspath(path)}: <PhantomDefinition>: {exc}") from None


def read_segmentation_settings(path: str | os.PathLike[str]) -> SegmentationSettings:
    """The ``<Segmentation>`` element of a PLUS device set."""
    root = _parse(path)
    seg = root if root.tag == "Segmentation" else root.find("Segmentation")
    if seg is None:
        raise PlusConfigError(f"{os.fspath(path)}: no <Segmentation>")

    def one(attr: str) -> float:
        return _floats(path, seg, attr, 1)[0]

    clip = None
    if seg.get("ClipRectangleOrigin") is not None and seg.get("ClipRectangleSize") is not None:
        o = _floats(path, seg, "ClipRectangleOrigin", 2)
        sz = _floats(path, seg, "ClipRectangleSize", 2)
        clip = (int(o[0]), int(o[1]), int(o[0] + sz[0]), int(o[1] + sz[1]))
    return SegmentationSettings(
        approximate_spacing_mm_per_px=one("ApproximateSpacingMmPerPixel"),
        clip_rectangle=clip,
        collinear_points_max_distance_mm=one("CollinearPointsMaxDistanceFromLineMm"),
        max_angle_difference_deg=one("MaxAngleDifferenceDegrees"),
        max_theta_deg=max(abs(one("MinThetaDegrees")), abs(one("MaxThetaDegrees"))),
        threshold_image_percent=one("ThresholdImagePercent"),
        morphological_opening_bar_size_mm=one("MorphologicalOpeningBarSizeMm"),
        morphological_opening_circle_radius_mm=one("MorphologicalOpeningCircleRadiusMm"),
    )


@dataclass(frozen=True)
class SegmentationBaseline:
    """PLUS's frame-by-frame fiducial segmentation of a recording.

    frame_index: (N,) frame numbers in the sequence; success: (N,) PLUS found the pattern;
    points_px: per frame, (M, 2) px in MF (empty where it failed); file: the baseline's name
    of the sequence it was made from.
    """

    sequence_file: str
    frame_index: NDArray[np.int64]
    success: NDArray[np.bool_]
    points_px: tuple[NDArray[np.float64], ...]


def read_segmentation_baseline(path: str | os.PathLike[str]) -> SegmentationBaseline:
    """A PLUS ``<TestResults>`` file of ``<TestCase>`` elements (Input + Output)."""
    root = _parse(path)
    if root.tag != "TestResults":
        raise PlusConfigError(f"{os.fspath(path)}: root element is <{root.tag}>, "
                              "expected <TestResults>")
    files, idx, ok, pts = set(), [], [], []
    for case in root.findall("TestCase"):
        inp, out = case.find("Input"), case.find("Output")
        if inp is None or out is None:
            raise PlusConfigError(f"{os.fspath(path)}: <TestCase id={case.get('id')!r}> "
                                  "needs <Input> and <Output>")
        files.add(inp.get("ImageSeqFileName", ""))
        idx.append(int(_floats(path, inp, "ImageSeqFrameIndex", 1)[0]))
        success = out.get("SegmentationSuccess", "0").strip() == "1"
        ok.append(success)
        if success:
            p = np.array(_floats(path, out, "SegmentationPoints"), dtype=np.float64)
            if p.size % 2:
                raise PlusConfigError(f"{os.fspath(path)}: <TestCase id={case.get('id')!r}> "
                                      f"SegmentationPoints has an odd count ({p.size})")
            pts.append(p.reshape(-1, 2))
        else:
            pts.append(np.empty((0, 2)))
    if len(files) > 1:
        raise PlusConfigError(f"{os.fspath(path)}: test cases of several sequences {sorted(files)}")
    return SegmentationBaseline(next(iter(files), Path(path).name), np.array(idx, np.int64),
                                np.array(ok, bool), tuple(pts))
