"""A simulated maxon EPOS4 reached over its USB/RS232 protocol, on a pseudo-terminal.

:class:`SerialDriveSimulator` (the pty and its thread) answers ReadObject / WriteObject from a
:class:`SerialDriveModel` built on the shared EDS and the CiA 402 simulator's pure state
machine and motion modules.
"""

from __future__ import annotations

from simulators.serial_drive.model import (
    EDS_PATH,
    FAULT_INTERNAL,
    ModelAbort,
    SerialDriveModel,
    SerialDriveTruth,
)
from simulators.serial_drive.pty_server import SerialDriveSimulator, SerialSimError, SimLinkStats

__all__ = [
    "EDS_PATH",
    "FAULT_INTERNAL",
    "ModelAbort",
    "SerialDriveModel",
    "SerialDriveSimulator",
    "SerialDriveTruth",
    "SerialSimError",
    "SimLinkStats",
]
