"""Object dictionaries (EDS/DCF files) of the drives trusbot knows.

``trusbot_drive.eds`` is the simulated drive's (simulators/cia402, simulators/serial_drive):
the default of every joint's ``eds`` setting. A real drive's vendor file (maxon EPOS4,
Faulhaber MC, ...) goes beside it or anywhere, named per joint in the robot configuration
(``[[joints]] eds = "path/to/vendor.eds"``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Final

EDS_DIR: Final = Path(__file__).resolve().parent
TRUSBOT_DRIVE_EDS: Final = EDS_DIR / "trusbot_drive.eds"
"""The simulated drive's object dictionary."""

__all__ = ["EDS_DIR", "TRUSBOT_DRIVE_EDS"]
