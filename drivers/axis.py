"""An axis: one joint's units, gear ratio, limits and homed state over one drive.

Joint units are radians (rotary) or millimetres (linear); the drive works in encoder counts.
``counts = round((q - q_home_ref) * counts_per_unit)`` is kept simple on purpose: the homing
offset is written to the drive (0x607C) so counts are already referenced after homing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from drivers.drive_api import Drive


@dataclass
class Axis:
    name: str
    unit: str  # "rad" or "mm"
    counts_per_unit: float
    lower: float
    upper: float
    max_velocity: float
    max_accel: float
    display_factor: float  # internal -> display: degrees per rad, or 1 for mm
    drive: Drive
    homed: bool = False

    def to_counts(self, q: float) -> int:
        if not math.isfinite(q):
            raise ValueError(f"{self.name}: position {q!r} is not finite")
        return round(q * self.counts_per_unit)

    def from_counts(self, counts: int) -> float:
        return counts / self.counts_per_unit

    def display(self, q: float) -> str:
        """A joint value in the unit people read: degrees or mm."""
        return f"{q * self.display_factor:.3f} {'deg' if self.unit == 'rad' else 'mm'}"

    def check_limits(self, q: float) -> str | None:
        """None if ``q`` is within the software limits, else a message naming the limit."""
        if q < self.lower:
            return (
                f"joint {self.name} = {self.display(q)} is below its lower limit "
                f"{self.display(self.lower)}"
            )
        if q > self.upper:
            return (
                f"joint {self.name} = {self.display(q)} is above its upper limit "
                f"{self.display(self.upper)}"
            )
        return None

    def position(self) -> float | None:
        fb = self.drive.feedback
        return None if fb is None else self.from_counts(fb.position_counts)
