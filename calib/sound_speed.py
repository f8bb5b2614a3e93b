"""Speed of sound and the depth scale of a B-mode image (Kim et al. 2013 calibrate in a water
tank; the scanner assumes soft tissue).

A scanner turns the echo's round-trip time t into depth with an assumed speed c0 = 1540 m/s
(soft tissue): y_drawn = c0 t / 2.  In a medium of speed c the echo from true depth y arrives at
t = 2 y / c, so it is drawn at y · c0 / c: every depth in the picture is stretched by c0 / c.
The scanner's depth scale (its ruler's mm per px, ``s_y`` of eq. 2) is therefore right only in a
medium of c0; in the medium, true depth per px is

    s_y,true = s_y · c / c0                                                          (1)

Water at room temperature carries sound at about 1480 m/s, so a calibration in a water tank that
takes the scanner's scale at its word puts every depth about 4 % too deep.  Lateral positions of
a linear array do not depend on c (they are element positions), so only s_y changes.

Water: Marczak (1997), "Water as a standard in the measurements of speed of sound in liquids",
J. Acoust. Soc. Am. 102(5), 2776-2779: a fifth-order polynomial in temperature, 0-95 °C,
within 0.02 m/s of the reference data.
"""

from __future__ import annotations

import math

SCANNER_SPEED_OF_SOUND_M_S = 1540.0
"""c0: what B-mode scanners assume (soft tissue)."""

_MARCZAK = (1.402385e3, 5.038813, -5.799136e-2, 3.287156e-4, -1.398845e-6, 2.787860e-9)


def water_speed_of_sound(temperature_c: float) -> float:
    """Speed of sound in pure water (m/s) at ``temperature_c`` °C, 0-95 °C (Marczak 1997)."""
    t = float(temperature_c)
    if not math.isfinite(t) or not 0.0 <= t <= 95.0:
        raise ValueError(f"temperature_c must be in [0, 95] °C for water, got {temperature_c!r}")
    return float(sum(a * t**k for k, a in enumerate(_MARCZAK)))


def check_speed_of_sound(speed_m_s: float, name: str = "speed_of_sound_m_s") -> float:
    """Return the speed as a float if it is one of water or soft tissue (1300-1700 m/s)."""
    c = float(speed_m_s)
    if not math.isfinite(c) or not 1300.0 <= c <= 1700.0:
        raise ValueError(f"{name} must be in [1300, 1700] m/s (water and soft tissue), got "
                         f"{speed_m_s!r}")
    return c


def depth_scale(speed_m_s: float, scanner_speed_m_s: float = SCANNER_SPEED_OF_SOUND_M_S
                ) -> float:
    """c / c0 of eq. 1: true depth per drawn depth in a medium of ``speed_m_s``."""
    return check_speed_of_sound(speed_m_s) / check_speed_of_sound(scanner_speed_m_s,
                                                                  "scanner_speed_m_s")
