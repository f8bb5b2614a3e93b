"""The detectors as the guidance service runs them: the probe profile of the configuration
(``[guidance.probe_profile]``) turned into the detectors' settings for the current depth.

Lengths of the profile are in mm; the detectors work in px.  The frame's approximate spacing is
the profile's ``spacing_mm_per_px`` when set, else the CAD's nominal scales at the depth setting
(the finer of s_x and s_y: a line's length is measured in its own direction, and the finer
scale never makes a real line too short).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from calib.lines import LineDetectorSettings, LineSearch, find_line
from calib.sound_speed import water_speed_of_sound
from config.models import CalibrationMediumSettings, ProbeCadSettings, ProbeProfileSettings


@dataclass(frozen=True)
class LineDetector:
    """find_line with a profile's settings and search box (callable on a frame)."""

    settings: LineDetectorSettings
    roi: tuple[int, int, int, int] | None

    def __call__(self, image: NDArray[np.uint8]) -> LineSearch:
        roi = self.roi
        if roi is not None:
            h, w = image.shape[:2]
            roi = (min(roi[0], w - 16), min(roi[1], h - 16), min(roi[2], w), min(roi[3], h))
        return find_line(image, roi=roi, settings=self.settings)


def spacing_for(profile: ProbeProfileSettings, cad: ProbeCadSettings, depth_mm: float) -> float:
    """The frames' approximate mm/px: the profile's, else the CAD's finer scale at depth_mm."""
    if profile.spacing_mm_per_px is not None:
        return float(profile.spacing_mm_per_px)
    sy = depth_mm * cad.nominal_sy_per_depth
    return float(min(sy, sy * cad.pixel_aspect))


def line_detector(profile: ProbeProfileSettings, cad: ProbeCadSettings,
                  depth_mm: float) -> LineDetector:
    """The plane-line detector for frames at ``depth_mm``."""
    s = spacing_for(profile, cad, depth_mm)
    settings = LineDetectorSettings.from_mm(
        s, min_length_mm=profile.min_line_length_mm,
        max_thickness_mm=profile.max_echo_thickness_mm,
        max_angle_deg=profile.max_line_angle_deg)
    return LineDetector(settings, profile.image_roi_px)


def medium_speed_of_sound(medium: CalibrationMediumSettings,
                          speed_of_sound_m_s: float | None = None,
                          water_temperature_c: float | None = None) -> float:
    """The calibration medium's speed of sound (m/s): a request's speed, else a request's water
    temperature, else the configuration's speed, else its water temperature."""
    if speed_of_sound_m_s is not None:
        return float(speed_of_sound_m_s)
    if water_temperature_c is not None:
        return water_speed_of_sound(water_temperature_c)
    if medium.speed_of_sound_m_s is not None:
        return float(medium.speed_of_sound_m_s)
    return water_speed_of_sound(medium.water_temperature_c)
