"""How a joint's drive is reached, by name (the joint's ``transport`` setting), as python-can
names its interfaces in ``can.interfaces.BACKENDS``: each entry is a factory imported only when
a joint uses it, so a CAN-only robot never imports the serial stack and the other way round.

- ``can``: CiA 402 over CANopen (``drivers.drive.open_can_drive``, python-can + canopen);
- ``serial``: the same CiA 402 device over maxon's EPOS4 serial protocol
  (``drivers.serial_cia402.open_serial_drive``).

A factory is ``factory(joint: JointDrive, ctx: DriveContext) -> Drive``.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Final

from drivers.drive_api import Drive, DriveContext, JointDrive

TRANSPORTS: Final[dict[str, tuple[str, str]]] = {
    "can": ("drivers.drive", "open_can_drive"),
    "serial": ("drivers.serial_cia402", "open_serial_drive"),
}
"""transport name -> (module, factory), imported lazily."""

DriveFactory = Callable[[JointDrive, DriveContext], Drive]


def drive_factory(transport: str) -> DriveFactory:
    """The factory of ``transport``; a ValueError naming the known ones otherwise."""
    try:
        module, name = TRANSPORTS[transport]
    except KeyError:
        raise ValueError(
            f"unknown drive transport {transport!r}: choose among {', '.join(TRANSPORTS)}"
        ) from None
    factory: DriveFactory = getattr(importlib.import_module(module), name)
    return factory


def open_drive(transport: str, joint: JointDrive, ctx: DriveContext) -> Drive:
    """The drive of ``joint`` on ``transport``."""
    return drive_factory(transport)(joint, ctx)


__all__ = ["TRANSPORTS", "DriveFactory", "drive_factory", "open_drive"]
