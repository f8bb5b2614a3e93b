"""Plausibility gates: a calibration result is checked against what is known before it is
stored, activated or used (issue 22).

Modules: :mod:`~calib.gates.check` (a check, a report), :mod:`~calib.gates.needle` (the
needle guide, Kim III-B), :mod:`~calib.gates.probe` (the probe, Kim II-C..E),
:mod:`~calib.gates.handeye` (the fixed probe, Vitrani & Morel), :mod:`~calib.gates.scene`
(is the phantom a job needs in view, judged from a frame), :mod:`~calib.gates.chain` (nothing
is targeted with a calibration it was not validated with).
"""

from calib.gates.chain import StoredCalibration, targeting_chain_problems
from calib.gates.check import Check, GateReport, flag
from calib.gates.handeye import HandEyeBounds, HandEyeFigures, handeye_gates
from calib.gates.needle import NeedleGuideBounds, needle_guide_gates, stylet_length_tolerance_mm
from calib.gates.probe import ProbeBounds, probe_gates
from calib.gates.scene import BrightSegment, StyletView, bright_segments, stylet_in_view

__all__ = [
    "BrightSegment",
    "Check",
    "GateReport",
    "HandEyeBounds",
    "HandEyeFigures",
    "NeedleGuideBounds",
    "ProbeBounds",
    "StoredCalibration",
    "StyletView",
    "bright_segments",
    "flag",
    "handeye_gates",
    "needle_guide_gates",
    "probe_gates",
    "stylet_in_view",
    "stylet_length_tolerance_mm",
    "targeting_chain_problems",
]
