"""A simulated EPOS4 reached over serial: the EPOS4 protocol's front end of the CiA 402 device.

Pure (no I/O, no threads): the pty server calls :meth:`SerialDriveModel.read`,
:meth:`~SerialDriveModel.write` and :meth:`~SerialDriveModel.tick` with its clock.

* The drive is :class:`simulators.cia402.device.Cia402Device`, the same device the CAN
  simulator wraps: objects from the shared EDS (``drivers/eds/trusbot_drive.eds``), device
  control, modes, limits, following-error supervision, the error history and the motor.
* What this front end adds is what the EPOS4 serial protocol does differently from SDO:
  objects are read and written four bytes at a time (longer objects would need the segmented
  services, not simulated), and the abort codes are the protocol's (CiA 301 codes).
* Modes: profile position (1) and homing (6). Cyclic synchronous position (8) is refused
  (value range error): it needs SYNC, which a serial link lacks.

Units: counts, counts/s, counts/s², seconds.
"""

from __future__ import annotations

from pathlib import Path
from typing import Final

from canopen import objectdictionary as od_mod

from drivers.serial.errors import (
    ABORT_READ_ONLY,
    ABORT_SERVICE_PARAMETER,
    ABORT_VALUE_RANGE,
    ABORT_WRITE_ONLY,
)
from simulators.cia402.device import (
    EDS_PATH,
    FAULT_INTERNAL,
    MODE_HM,
    MODE_PP,
    Cia402Device,
    DeviceAbort,
    DeviceTruth,
)

__all__ = [
    "EDS_PATH",
    "FAULT_INTERNAL",
    "SUPPORTED_MODES",
    "ModelAbort",
    "SerialDriveModel",
    "SerialDriveTruth",
]

SUPPORTED_MODES: Final = frozenset({MODE_PP, MODE_HM})

#: A request the drive refuses; ``code`` is the abort code it answers.
ModelAbort = DeviceAbort
#: Ground truth of the simulated drive (for tests; nothing outside simulators/ reads it).
SerialDriveTruth = DeviceTruth


class SerialDriveModel:
    """One drive's objects and motion behind the EPOS4 serial protocol.

    :param node_id: the node id the drive answers to.
    :param eds: object dictionary file.
    :param seed: seed of the encoder noise.
    :param encoder_noise_counts: standard deviation of the noise on 0x6064 (0 = none).
    :param position_counts: true start position.
    :param now_s: clock value of construction (the first :meth:`tick` boots the drive).
    :raises ValueError: a parameter out of range (named in the message).
    """

    def __init__(
        self,
        node_id: int = 1,
        *,
        eds: Path | str = EDS_PATH,
        seed: int = 0,
        encoder_noise_counts: float = 0.0,
        position_counts: float = 0.0,
        now_s: float = 0.0,
    ) -> None:
        self.node_id = node_id
        self.device = Cia402Device(
            node_id, eds=eds, seed=seed, encoder_noise_counts=encoder_noise_counts,
            position_counts=position_counts, modes=SUPPORTED_MODES, now_s=now_s,
        )  # fmt: skip
        self._now = now_s

    def value(self, index: int, subindex: int = 0) -> int | str:
        """The current value of an object, live objects computed (no access check)."""
        self.device.var(index, subindex)
        return self.device.read(index, subindex)

    def read(self, index: int, subindex: int) -> bytes:
        """ReadObject: the object's bytes zero-padded to 4; raises :class:`ModelAbort`."""
        var = self.device.var(index, subindex)
        if var.access_type == "wo":
            raise ModelAbort(ABORT_WRITE_ONLY)
        raw = var.encode_raw(self.device.read(index, subindex))
        if len(raw) > 4:
            # Longer objects need InitiateSegmentedRead (0x81), not simulated.
            raise ModelAbort(ABORT_SERVICE_PARAMETER)
        return bytes(raw).ljust(4, b"\x00")

    def write(self, index: int, subindex: int, data: bytes) -> None:
        """WriteObject of 4 data bytes (the object's size taken from the low bytes)."""
        var = self.device.var(index, subindex)
        if var.access_type in ("ro", "const"):
            raise ModelAbort(ABORT_READ_ONLY)
        if var.data_type == od_mod.VISIBLE_STRING:
            raise ModelAbort(ABORT_SERVICE_PARAMETER)
        value = self.device.decode(index, subindex, bytes(data[: len(var) // 8]))
        if (index, subindex) == (0x6060, 0) and value not in SUPPORTED_MODES:
            raise ModelAbort(ABORT_VALUE_RANGE)
        self.device.write(index, subindex, value, self._now)

    def inject_fault(self, code: int = FAULT_INTERNAL) -> None:
        """A drive fault (0x603F = ``code``): fault reaction, then FAULT; its cause stays
        until :meth:`clear_fault_cause`, so a fault reset is refused meanwhile."""
        self.device.raise_error(code, fault=True, persistent=True)

    def clear_fault_cause(self) -> None:
        """The cause went away; a fault reset can now leave FAULT."""
        self.device.clear_fault_cause()

    def stall(self, stalled: bool = True) -> None:
        """Block (or free) the motor: it stops where it is, so the following error builds."""
        self.device.stall(stalled)

    def truth(self) -> SerialDriveTruth:
        return self.device.truth()

    def tick(self, now_s: float) -> None:
        """Advance the drive to ``now_s`` (its self test ends on the first call)."""
        self._now = now_s
        self.device.tick(now_s)
