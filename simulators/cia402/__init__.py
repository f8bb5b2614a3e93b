"""Simulated CiA 402 servo drives on a python-can bus (CiA 301 communication, CiA 402 modes PP,
HM, CSP), sharing one EDS file with the master.

    >>> with SimDrive(3, interface="virtual", channel="bus0") as drive, SimDriveRunner([drive]):
    ...     ...  # a master on channel "bus0" now sees node 3 exactly as a real drive

See :mod:`simulators.cia402.drive` for the model and :func:`run_drives` for a process of its own.
"""

from simulators.cia402.drive import (
    EDS_PATH,
    EMCY_FOLLOWING_ERROR,
    EMCY_HEARTBEAT,
    DriveTruth,
    SimBus,
    SimDrive,
    SimDriveClosedError,
    SimDriveError,
    SimDriveRunner,
)
from simulators.cia402.runner import run_drive, run_drives
from simulators.cia402.statemachine import Command, State402

__all__ = [
    "EDS_PATH",
    "EMCY_FOLLOWING_ERROR",
    "EMCY_HEARTBEAT",
    "Command",
    "DriveTruth",
    "SimBus",
    "SimDrive",
    "SimDriveClosedError",
    "SimDriveError",
    "SimDriveRunner",
    "State402",
    "run_drive",
    "run_drives",
]
