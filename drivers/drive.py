"""A CiA 402 servo drive on a canopen network, driven by its own state-machine planner.

canopen's ``BaseNode402`` is not used: its mode, homing and fault-reset helpers swallow
failures and re-enable motors. Here every transition and mode change is confirmed by the drive
(statusword, 0x6061) within a deadline or raises (DESIGN.md safety 8); a fault reset is only
ever sent on request; heartbeat loss is measured here (canopen has no consumer for it).

Process data (written to the drive at ``configure`` by SDO, as for a real drive):

* RPDO1 ``0x200+id``, asynchronous: controlword (u16), target position 0x607A (i32, counts)
* TPDO1 ``0x180+id``, every SYNC: statusword (u16), position actual 0x6064 (i32), modes display (i8)
* TPDO2 ``0x280+id``, every SYNC: velocity actual 0x606C (i32), following error 0x60F4 (i32)

The master sends RPDO1 (setpoints), SYNC and its own heartbeat from the control loop.

The state-machine planner, mode changes, homing and the configuration sequences are
:class:`drivers.drive_api.Cia402DriveBase`'s, shared with the serial transport
(:mod:`drivers.serial_cia402`); this module adds SDO object access, PDOs, NMT and heartbeats.
"""

from __future__ import annotations

import contextlib
import logging
import struct
import time
from pathlib import Path

import canopen

from drivers.cia402 import decode_state
from drivers.drive_api import (
    NMT_OPERATIONAL,
    NMT_STATES,
    Cia402DriveBase,
    DriveContext,
    DriveLimits,
    DriveSetup,
    EmcyHandler,
    Feedback,
    JointDrive,
)
from drivers.errors import (
    DriverError,
    DriverInitError,
    DriverOperationError,
    DriverTimeoutError,
)

__all__ = ["Cia402Drive", "DriveLimits", "DriveSetup", "Feedback", "open_can_drive"]

log = logging.getLogger(__name__)

RPDO1 = 0x200
TPDO1 = 0x180
TPDO2 = 0x280
HEARTBEAT = 0x700
#: The process data the controller needs, as CiA 301 configures it: (communication object,
#: mapping object) -> (COB-ID base, transmission type, mapping entries index << 16 | sub << 8
#: | bits). Every other PDO of the drive's EDS is disabled.
PDO_LAYOUT: dict[tuple[int, int], tuple[int, int, tuple[int, ...]]] = {
    (0x1400, 0x1600): (RPDO1, 255, (0x60400010, 0x607A0020)),
    (0x1800, 0x1A00): (TPDO1, 1, (0x60410010, 0x60640020, 0x60610008)),
    (0x1801, 0x1A01): (TPDO2, 1, (0x606C0020, 0x60F40020)),
}
PDO_INVALID = 0x80000000  # COB-ID bit 31: the PDO does not exist (disabled)

_RPDO1 = struct.Struct("<Hi")
_TPDO1 = struct.Struct("<Hib")
_TPDO2 = struct.Struct("<ii")


class Cia402Drive(Cia402DriveBase):
    """One CiA 402 drive on CANopen. Thread-safe: the control loop and command threads share it.

    :param sdo_timeout_s: SDO response timeout (canopen's ``RESPONSE_TIMEOUT``), None to keep
        canopen's default.
    """

    def __init__(
        self,
        network: canopen.Network,
        node_id: int,
        eds: Path,
        name: str = "",
        on_emcy: EmcyHandler | None = None,
        sdo_timeout_s: float | None = None,
    ) -> None:
        super().__init__(node_id, name, on_emcy)
        self.network = network
        self.node = canopen.RemoteNode(node_id, str(eds))
        if sdo_timeout_s is not None:
            self.node.sdo.RESPONSE_TIMEOUT = sdo_timeout_s
        network.add_node(self.node)
        self._tpdo1: tuple[int, int, int, float] | None = None
        self._impossible_sw: int | None = None
        self._tpdo2: tuple[int, int] = (0, 0)
        self._last_heartbeat: float | None = None
        self._nmt_state: int | None = None
        network.subscribe(TPDO1 + node_id, self._on_tpdo1)
        network.subscribe(TPDO2 + node_id, self._on_tpdo2)
        network.subscribe(HEARTBEAT + node_id, self._on_heartbeat)
        self.node.emcy.add_callback(self._emcy)

    # ----------------------------------------------------------------- receive side
    def _check_length(self, pdo: str, data: bytearray, size: int) -> None:
        """A process-data frame of another length than this master mapped matches no mapping:
        a protocol error (safety 14), never read as far as it goes (a longer frame's first
        bytes would pass for a valid statusword and a position)."""
        if len(data) != size:
            raise DriverOperationError(
                f"{self.name}: {pdo} of {len(data)} bytes, mapped {size}", self.node_id
            )

    def _on_tpdo1(self, can_id: int, data: bytearray, timestamp: float) -> None:
        self._check_length("TPDO1", data, _TPDO1.size)
        sw, pos, mode = _TPDO1.unpack_from(bytes(data))
        try:
            decode_state(sw)
            impossible = False
        except ValueError:
            impossible = True
        now = time.monotonic()
        with self._lock:
            self._tpdo1 = (sw, pos, mode, now)
            if impossible and self._impossible_sw is None:
                # latched: the next TPDO must not hide from the control loop that this drive
                # (or the bus) talked nonsense (safety 14); only an explicit clear forgets it
                self._impossible_sw = sw

    def _on_tpdo2(self, can_id: int, data: bytearray, timestamp: float) -> None:
        self._check_length("TPDO2", data, _TPDO2.size)
        vel, ferr = _TPDO2.unpack_from(bytes(data))
        with self._lock:
            self._tpdo2 = (vel, ferr)

    def _on_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) != 1:
            raise DriverOperationError(
                f"{self.name}: heartbeat of {len(data)} bytes, expected 1", self.node_id
            )
        with self._lock:
            self._last_heartbeat = time.monotonic()
            self._nmt_state = data[0] & 0x7F

    def _emcy(self, entry: canopen.emcy.EmcyError) -> None:
        self.last_emcy = int(entry.code)
        log.warning("%s EMCY 0x%04X register 0x%02X", self.name, entry.code, entry.register)
        if self._on_emcy is not None:
            self._on_emcy(self, int(entry.code), int(entry.register))

    @property
    def feedback(self) -> Feedback | None:
        with self._lock:
            if self._tpdo1 is None:
                return None
            sw, pos, mode, t = self._tpdo1
            vel, ferr = self._tpdo2
            if self._impossible_sw is not None:
                sw = self._impossible_sw
        return Feedback(sw, pos, mode, vel, ferr, t)

    def clear_latched(self) -> None:
        with self._lock:
            self._impossible_sw = None

    def heartbeat_age(self, now: float | None = None) -> float | None:
        """Seconds since the drive's last heartbeat, None if none was ever seen."""
        with self._lock:
            last = self._last_heartbeat
        return None if last is None else (now or time.monotonic()) - last

    @property
    def nmt_state(self) -> int | None:
        return self._nmt_state

    def nmt_problem(self) -> str | None:
        """The node's NMT state from its last heartbeat when it is not OPERATIONAL: a
        pre-operational or stopped node ignores the controller's RPDOs and sends no TPDO, and a
        boot-up says it restarted with its configuration lost (CiA 301). None while OPERATIONAL
        or before any heartbeat (the silence supervision covers that)."""
        with self._lock:
            st = self._nmt_state
        if st is None or st == NMT_OPERATIONAL:
            return None
        what = NMT_STATES.get(st, f"0x{st:02X}")
        return f"NMT state {what}, not operational: it no longer takes the controller's PDOs"

    # ----------------------------------------------------------------- object access
    def _read_object(self, index: int, sub: int | None = None) -> int:
        return self._sdo_read(index, sub)

    def _write_object(self, index: int, sub: int | None, value: int) -> None:
        self._sdo_write(index, sub, value)

    def _sdo_read(self, index: int, sub: int | None = None) -> int:
        try:
            var = self.node.sdo[index] if sub is None else self.node.sdo[index][sub]
            return int(var.raw)
        except canopen.SdoAbortedError as exc:
            raise DriverOperationError(
                f"{self.name}: SDO read 0x{index:04X}:{sub or 0} aborted: {exc}",
                self.node_id,
                exc.code,
            ) from exc
        except canopen.SdoCommunicationError as exc:
            raise DriverTimeoutError(
                f"{self.name}: SDO read 0x{index:04X}:{sub or 0} failed: {exc}", self.node_id
            ) from exc

    def _sdo_write(self, index: int, sub: int | None, value: int) -> None:
        try:
            var = self.node.sdo[index] if sub is None else self.node.sdo[index][sub]
            var.raw = value
        except canopen.SdoAbortedError as exc:
            raise DriverOperationError(
                f"{self.name}: SDO write 0x{index:04X}:{sub or 0} = {value} aborted: {exc}",
                self.node_id,
                exc.code,
            ) from exc
        except canopen.SdoCommunicationError as exc:
            raise DriverTimeoutError(
                f"{self.name}: SDO write 0x{index:04X}:{sub or 0} failed: {exc}", self.node_id
            ) from exc

    # ----------------------------------------------------------------- configuration
    def write_configuration(self, setup: DriveSetup) -> None:
        """Write limits, fault reactions, heartbeat and PDO mapping in PRE-OPERATIONAL, read
        the PDOs back, then start the node. The drive stays disabled."""
        try:
            self.node.nmt.state = "PRE-OPERATIONAL"
            self._write_setup(setup)
            self._map_pdos()
            wrong = self.pdo_differences()  # a drive may take a mapping and keep its own
            if wrong:
                raise DriverInitError(
                    f"{self.name}: PDO configuration read back differs: " + "; ".join(wrong),
                    self.node_id,
                )
            self.node.nmt.state = "OPERATIONAL"
        except DriverError:
            raise
        except (canopen.SdoCommunicationError, canopen.SdoAbortedError) as exc:
            raise DriverInitError(
                f"{self.name}: configuration failed: {exc}", self.node_id
            ) from exc

    def wait_configured(self, timeout_s: float = 2.0) -> None:
        """Wait for a heartbeat that says OPERATIONAL (the node started with its mapping)."""
        self._wait(
            lambda: self.heartbeat_age() is not None and self._nmt_state == 0x05,
            timeout_s,
            "heartbeat in OPERATIONAL after configure",
        )

    def _map_pdos(self) -> None:
        nid = self.node_id
        rpdo = self.node.rpdo
        tpdo = self.node.tpdo
        rpdo.read(from_od=True)
        tpdo.read(from_od=True)
        for maps in (rpdo, tpdo):
            for m in (maps.map or {}).values():
                m.enabled = False
        r1 = rpdo[1]
        r1.clear()
        r1.add_variable(0x6040)
        r1.add_variable(0x607A)
        r1.cob_id = RPDO1 + nid
        r1.trans_type = 255
        r1.enabled = True
        t1 = tpdo[1]
        t1.clear()
        t1.add_variable(0x6041)
        t1.add_variable(0x6064)
        t1.add_variable(0x6061)
        t1.cob_id = TPDO1 + nid
        t1.trans_type = 1
        t1.enabled = True
        t2 = tpdo[2]
        t2.clear()
        t2.add_variable(0x606C)
        t2.add_variable(0x60F4)
        t2.cob_id = TPDO2 + nid
        t2.trans_type = 1
        t2.enabled = True
        rpdo.save()
        tpdo.save()

    def pdo_differences(self) -> list[str]:
        """The PDO configuration read back by SDO (0x1400-0x15FF/0x1600-, 0x1800-/0x1A00-, as
        far as the drive's EDS has them) against :data:`PDO_LAYOUT`: one line per object
        that differs, with both values."""
        out: list[str] = []
        for maps in (self.node.rpdo, self.node.tpdo):
            for m in (maps.map or {}).values():
                comm, mapping = m.com_record.od.index, m.map_array.od.index
                cob = self._read_object(comm, 1)
                want = PDO_LAYOUT.get((comm, mapping))
                if want is None:
                    if not cob & PDO_INVALID:
                        out.append(f"0x{comm:04X}:1 COB-ID is 0x{cob:08X}: enabled, but the "
                                   f"controller uses no such PDO")
                    continue
                base, trans, entries = want
                if cob & PDO_INVALID or cob & 0x7FF != base + self.node_id:
                    out.append(f"0x{comm:04X}:1 COB-ID is 0x{cob:08X}, the controller needs "
                               f"0x{base + self.node_id:03X} enabled")
                got_trans = self._read_object(comm, 2)
                if got_trans != trans:
                    out.append(f"0x{comm:04X}:2 transmission type is {got_trans}, the "
                               f"controller needs {trans}")
                n = self._read_object(mapping, 0)
                got = tuple(self._read_object(mapping, k) for k in range(1, n + 1))
                if got != entries:
                    out.append(f"0x{mapping:04X} maps {_entries(got)}, the controller needs "
                               f"{_entries(entries)}")
        return out

    # ----------------------------------------------------------------- process data out
    def send_rpdo(self) -> None:
        """Send the current controlword and target (the loop calls this every cycle)."""
        with self._lock:
            data = _RPDO1.pack(self.controlword & 0xFFFF, self.target_counts)
        self.network.send_message(RPDO1 + self.node_id, data)

    def command(self, controlword: int, target_counts: int | None = None) -> None:
        """Set the controlword (and optionally target) and send RPDO1 at once."""
        with self._lock:
            self.controlword = controlword
            if target_counts is not None:
                self.target_counts = target_counts
        self.send_rpdo()

    def detach(self) -> None:
        """Stop listening (the network itself is closed by its owner)."""
        for cob, cb in (
            (TPDO1, self._on_tpdo1),
            (TPDO2, self._on_tpdo2),
            (HEARTBEAT, self._on_heartbeat),
        ):
            with contextlib.suppress(KeyError, ValueError):
                self.network.unsubscribe(cob + self.node_id, cb)


def open_can_drive(joint: JointDrive, ctx: DriveContext) -> Cia402Drive:
    """The ``can`` transport (``drivers.transports``): the joint's drive on ``ctx.network``."""
    return Cia402Drive(ctx.network, joint.node_id, joint.eds, joint.name, on_emcy=ctx.on_emcy,
                       sdo_timeout_s=ctx.request_timeout_s)


def _entries(entries: tuple[int, ...]) -> str:
    return "[" + ", ".join(
        f"0x{e >> 16:04X}:{(e >> 8) & 0xFF} {e & 0xFF} bits" for e in entries) + "]"
