"""A simulated CiA 402 servo drive that sits on a python-can bus where a real drive would be:
the CAN front end (CiA 301) of :class:`simulators.cia402.device.Cia402Device`.

Communication is a canopen ``LocalNode`` built from the drive's EDS: its SDO server (expedited
and segmented) reads and writes the device's object values; NMT commands, SYNC, PDOs,
heartbeats and EMCY are handled here so that the PDO mapping, COB-IDs and transmission types in
the object dictionary are honoured exactly as the master wrote them by SDO. Device control,
modes, limits, following error and the motor are the device's (:mod:`simulators.cia402.device`,
shared with the serial front end :mod:`simulators.serial_drive`).

Threads: frames are handled on reception by a python-can ``Notifier`` thread (one per drive, or
one per :class:`SimBus` for all the drives that share it: SDO, NMT, SYNC → TPDO, RPDO, master
heartbeat); time-driven work (the device's physics, heartbeat production, heartbeat consumer
supervision, event-driven TPDOs) is done by :meth:`SimDrive.tick`, called at a fixed rate by
one :class:`SimDriveRunner` thread for any number of drives. One lock per drive serialises both.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from collections.abc import Callable, Collection, Iterable, Mapping
from pathlib import Path
from typing import Any, Final

import can
import canopen
from canopen import objectdictionary as od_mod
from canopen.nmt import NmtSlave
from canopen.sdo import SdoAbortedError

from simulators.cia402.device import (
    ABORT_SUBINDEX,
    ABORT_VALUE_HIGH,
    ABORT_VALUE_INVALID,
    ABORT_VALUE_LOW,
    EDS_PATH,
    EMCY_FOLLOWING_ERROR,
    EMCY_HEARTBEAT,
    EMCY_PDO_LENGTH,
    LIVE_OBJECTS,
    MODE_CSP,
    MODE_HM,
    MODE_PP,
    SUPPORTED_MODES,
    Cia402Device,
    DeviceAbort,
    DeviceTruth,
)

logger = logging.getLogger(__name__)

__all__ = [
    "ABORT_SUBINDEX",
    "ABORT_VALUE_HIGH",
    "ABORT_VALUE_INVALID",
    "ABORT_VALUE_LOW",
    "EDS_PATH",
    "EMCY_FOLLOWING_ERROR",
    "EMCY_HEARTBEAT",
    "EMCY_PDO_LENGTH",
    "MODE_CSP",
    "MODE_HM",
    "MODE_PP",
    "SUPPORTED_MODES",
    "DriveTruth",
    "SimBus",
    "SimDrive",
    "SimDriveClosedError",
    "SimDriveError",
    "SimDriveRunner",
]

NMT_INITIALISING: Final = 0
NMT_STOPPED: Final = 4
NMT_OPERATIONAL: Final = 5
NMT_PRE_OPERATIONAL: Final = 127
_NMT_NAMES: Final = {0: "INITIALISING", 4: "STOPPED", 5: "OPERATIONAL", 127: "PRE-OPERATIONAL"}

# SDO abort codes of the communication objects (CiA 301 table 22).
ABORT_NOT_MAPPABLE: Final = 0x06040041
ABORT_PDO_LENGTH: Final = 0x06040042
ABORT_DEVICE_STATE: Final = 0x08000022

PDO_INVALID: Final = 1 << 31


class SimDriveError(Exception):
    """Root of the simulator's errors (misuse of the fault-injection / ground-truth API)."""


class SimDriveClosedError(SimDriveError):
    """The drive was used after close()."""


@dataclasses.dataclass(frozen=True)
class DriveTruth(DeviceTruth):
    """Ground truth of one simulated drive (what a test or the sim/ publisher may see): the
    device's (:class:`~simulators.cia402.device.DeviceTruth`, ``time_s`` on time.monotonic())
    and the bus side's."""

    node_id: int
    nmt_state: str
    emcy_sent: tuple[int, ...]  # every EMCY code put on the bus (0 = error reset)
    silent: bool
    internal_errors: int  # exceptions caught in frame handling or ticks (must stay 0)


@dataclasses.dataclass(frozen=True)
class _MapEntry:
    index: int
    subindex: int
    bits: int
    signed: bool


@dataclasses.dataclass
class _Pdo:
    """One PDO as currently configured in the object dictionary."""

    number: int  # 0-based (RPDO1/TPDO1 = 0)
    cob_id: int
    trans_type: int
    entries: tuple[_MapEntry, ...]
    inhibit_s: float = 0.0
    event_s: float = 0.0
    last_data: bytes | None = None
    last_sent_s: float = -math.inf
    sync_count: int = 0

    @property
    def length_bytes(self) -> int:
        return (sum(e.bits for e in self.entries) + 7) // 8


class _SimNetwork(canopen.Network):
    """canopen network whose transmissions can be cut (fault injection)."""

    NOTIFIER_CYCLE = 0.05  # short receive timeout so close() returns quickly

    def __init__(self, bus: can.BusABC) -> None:
        super().__init__(bus)
        self.silent = False
        self.on_sent: Callable[[int, bytes], None] | None = None

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        if self.silent or self.bus is None:
            return
        super().send_message(can_id, data, remote)
        if self.on_sent is not None:
            self.on_sent(can_id, bytes(data))


class _FrameListener(canopen.network.MessageListener):
    """Hands every frame to the drive (instead of canopen's per-COB-ID subscribers)."""

    def __init__(self, network: canopen.Network, drive: SimDrive) -> None:
        super().__init__(network)
        self._drive = drive

    def on_message_received(self, msg: can.Message) -> None:
        self._drive._on_frame(msg)

    def stop(self) -> None:
        """Nothing to release."""


class _NmtSlave(NmtSlave):
    """NMT slave whose state this drive sets; heartbeats come from the drive's tick, not from
    python-can periodic-send threads."""

    def __init__(self, node_id: int, local_node: canopen.LocalNode, drive: SimDrive) -> None:
        super().__init__(node_id, local_node)
        self._drive = drive

    def on_command(self, can_id: int, data: bytes, timestamp: float) -> None:
        if len(data) >= 2 and data[1] in (self.id, 0):
            self._drive._on_nmt_command(data[0])

    def set_state(self, state: int) -> None:
        self._state = state

    @property
    def code(self) -> int:
        return int(self._state)

    def start_heartbeat(self, heartbeat_time_ms: int) -> None:
        self._heartbeat_time_ms = heartbeat_time_ms

    def stop_heartbeat(self) -> None:
        self._heartbeat_time_ms = 0

    def update_heartbeat(self) -> None:
        """Heartbeat frames are built from the state at send time."""


class SimBus:
    """One python-can bus and one receive thread shared by the simulated drives of one robot.

    Real drives each have their own transceiver; simulated ones on a per-drive python-can bus
    cost one receive thread per drive and, on the ``virtual`` interface, one deep copy of every
    frame per drive, although a drive only acts on a handful of COB-IDs. On a 2-core machine,
    with the master and the image guidance in the same process (the test rigs), that work
    starved the master's receive thread until drive heartbeats arrived seconds late. Drives
    given ``bus=`` share this one: a frame is received once and handed only to the drives whose
    receive COB-IDs (NMT, SYNC, SDO request, master heartbeat, RPDOs) it carries. The drives do
    not see each other's frames (a real drive ignores them too).

    ``close()`` (safe twice) stops receiving and releases the bus; close the drives first.
    """

    NOTIFIER_CYCLE = 0.05

    def __init__(
        self,
        *,
        interface: str = "virtual",
        channel: str = "trusbot-sim",
        bus_kwargs: Mapping[str, Any] | None = None,
    ) -> None:
        self.bus = can.Bus(interface=interface, channel=channel, **dict(bus_kwargs or {}))
        self._drives: tuple[SimDrive, ...] = ()
        self._lock = threading.Lock()
        self._closed = False
        self._notifier = can.Notifier(self.bus, [self._Receiver(self)], self.NOTIFIER_CYCLE)

    class _Receiver(can.Listener):
        def __init__(self, owner: SimBus) -> None:
            self._owner = owner

        def on_message_received(self, msg: can.Message) -> None:
            if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
                return
            cob = msg.arbitration_id
            for drive in self._owner._drives:
                if cob in drive._rx_cobs:
                    drive._on_frame(msg)

        def stop(self) -> None:
            """Nothing to release."""

    def attach(self, drive: SimDrive) -> None:
        with self._lock:
            if self._closed:
                raise SimDriveError("the shared simulated bus is closed")
            if any(d.node_id == drive.node_id for d in self._drives):
                raise SimDriveError(f"node id {drive.node_id} is already on this bus")
            self._drives = (*self._drives, drive)

    def detach(self, drive: SimDrive) -> None:
        with self._lock:
            self._drives = tuple(d for d in self._drives if d is not drive)

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._drives = ()
        self._notifier.stop(2.0)
        self.bus.shutdown()

    def __enter__(self) -> SimBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class SimDrive:
    """One simulated CiA 402 servo drive (modes PP, HM, CSP) on its own python-can bus, or on a
    :class:`SimBus` shared with the robot's other drives (``bus=``).

    The constructor opens the bus, starts receiving and sends the boot-up frame; the drive is
    then PRE-OPERATIONAL and in "Not ready to switch on" until its first :meth:`tick` (run it with
    a :class:`SimDriveRunner`). ``close()`` is safe twice; the drive is a context manager.

    :param node_id: CANopen node id 1..127.
    :param interface: python-can interface name ("virtual", "socketcan", ...).
    :param channel: python-can channel ("vcan0", or any name on "virtual").
    :param bus_kwargs: further python-can ``Bus`` arguments (bitrate, ...).
    :param bus: a shared :class:`SimBus` to sit on instead (``interface``, ``channel`` and
        ``bus_kwargs`` are then unused).
    :param eds: object dictionary file (default: the shared :data:`EDS_PATH`).
    :param seed: seed of the encoder noise.
    :param encoder_noise_counts: standard deviation of the encoder noise (counts), 0 = none.
    :param position_counts: true start position of the motor (counts).
    :param modes: the modes of operation the drive runs (default PP, HM and CSP).
    """

    def __init__(
        self,
        node_id: int,
        *,
        interface: str = "virtual",
        channel: str = "trusbot-sim",
        bus_kwargs: Mapping[str, Any] | None = None,
        eds: Path | str = EDS_PATH,
        seed: int = 0,
        encoder_noise_counts: float = 0.0,
        position_counts: float = 0.0,
        modes: Collection[int] = SUPPORTED_MODES,
        bus: SimBus | None = None,
    ) -> None:
        self.node_id = node_id
        self._lock = threading.RLock()
        self._closed = False
        try:
            self._device = Cia402Device(
                node_id, eds=eds, seed=seed, encoder_noise_counts=encoder_noise_counts,
                position_counts=position_counts, modes=modes, now_s=time.monotonic(),
                emcy=self._send_emcy,
            )  # fmt: skip
        except ValueError as exc:
            raise SimDriveError(str(exc)) from exc
        self._od = self._device.od
        self._vars = self._device.vars
        self._emcy_sent: list[int] = []
        self._internal_errors = 0
        self._deaf = False
        self._pdos_muted = False

        # Communication state.
        self._sync_cob = 0x80
        self._sync_last_s: float | None = None
        self._sync_period_s = 0.01
        self._rpdos: dict[int, _Pdo] = {}
        self._tpdos: list[_Pdo] = []
        self._rpdo_pending: dict[int, bytes] = {}
        self._hb_next_s = math.inf
        self._hb_master_cob: int | None = None
        self._hb_consumer_s = 0.0
        self._hb_last_s = 0.0
        self._hb_armed = False
        self._rx_cobs: frozenset[int] = frozenset()

        self._node = canopen.LocalNode(node_id, self._od)
        self._node._write_callbacks.clear()  # drop NmtSlave.on_write: 0x1017 is handled here
        self._nmt_slave = _NmtSlave(node_id, self._node, self)
        self._node.nmt = self._nmt_slave
        self._node.add_read_callback(self._sdo_read)
        self._node.add_write_callback(self._sdo_write)
        self._shared = bus
        own = bus is None
        can_bus = (
            can.Bus(interface=interface, channel=channel, **dict(bus_kwargs or {}))
            if bus is None
            else bus.bus
        )
        self._network = _SimNetwork(can_bus)
        self._network.on_sent = self._record_sent
        self._network.listeners = [_FrameListener(self._network, self)]
        self._network.add_node(self._node)
        try:
            with self._lock:
                if own:
                    self._network.connect()
                else:
                    if bus is None:
                        raise SimDriveError("a drive without its own network needs a bus")
                    bus.attach(self)
                self._apply_comm_params(time.monotonic())
                self._boot(time.monotonic())
        except BaseException:
            self._disconnect()
            raise

    # ------------------------------------------------------------------ lifecycle

    def close(self) -> None:
        """Stop receiving and release the bus; safe to call twice."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        # Outside the lock: the notifier thread may be waiting for it.
        self._disconnect()

    def _disconnect(self) -> None:
        if self._shared is None:
            self._network.disconnect()
        else:
            self._shared.detach(self)
            self._network.bus = None  # the shared bus is the SimBus's to release

    def __enter__(self) -> SimDrive:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def _check_open(self) -> None:
        if self._closed:
            raise SimDriveClosedError(f"drive {self.node_id} is closed")

    # ------------------------------------------------------------------ fault injection API

    def go_silent(self, silent: bool = True, *, deaf: bool = False) -> None:
        """Stop (or resume) transmitting any frame: no heartbeat, PDO, SDO, EMCY.

        With ``deaf=True`` received frames are ignored too (a pulled cable); by default the
        drive still acts on what it receives (a dead transmitter).
        """
        with self._lock:
            self._check_open()
            self._network.silent = bool(silent)
            self._deaf = bool(silent and deaf)

    def mute_pdos(self, muted: bool = True) -> None:
        """Stop (or resume) sending TPDOs at SYNC while the heartbeat, SDO and EMCY go on: a
        drive that no longer answers SYNC, or whose TPDO another tool disabled."""
        with self._lock:
            self._check_open()
            self._pdos_muted = bool(muted)

    def raise_emcy(self, code: int, fault: bool = True, *, persistent: bool = False) -> None:
        """Raise an error: EMCY ``code`` and, if ``fault``, the fault reaction and FAULT state.

        A ``persistent`` fault keeps its cause until :meth:`clear_fault_cause`, so a fault reset
        is refused meanwhile. ``fault=False`` sends the EMCY and sets the warning bit only.
        """
        if not 0 < code <= 0xFFFF:
            raise SimDriveError(f"EMCY code {code!r} must be in 0x0001..0xFFFF")
        with self._lock:
            self._check_open()
            self._device.raise_error(code, fault=fault, persistent=persistent)

    def clear_fault_cause(self, code: int | None = None) -> None:
        """Remove a persistent fault cause (all of them if ``code`` is None)."""
        with self._lock:
            self._device.clear_fault_cause(code)

    def stall(self, stalled: bool = True) -> None:
        """Block (or free) the motor: it stops where it is, so the following error builds."""
        with self._lock:
            self._check_open()
            self._device.stall(stalled)

    def drift(self, counts_per_s: float) -> None:
        """Make the encoder drift from the true position at this rate (0 stops it)."""
        with self._lock:
            self._check_open()
            try:
                self._device.drift(counts_per_s)
            except ValueError as exc:
                raise SimDriveError(str(exc)) from exc

    def set_limit_switch(self, pos_counts: float | None) -> None:
        """Place the homing limit switch at this true position (None removes it).

        Homing method 17 searches in the negative direction and the switch is active at and
        below ``pos_counts``; method 18 searches positive and it is active at and above.
        """
        with self._lock:
            self._check_open()
            try:
                self._device.set_limit_switch(pos_counts)
            except ValueError as exc:
                raise SimDriveError(str(exc)) from exc

    def set_od(self, index: int, subindex: int, value: int | str) -> None:
        """Set an object's value as if the drive's firmware did (no access or range checks).

        Side effects apply (a new 0x1017 re-arms the heartbeat, a new mapping is used, ...).
        Process values computed by the drive (0x6041, 0x6062, 0x6064, 0x606C, 0x60F4) cannot be
        set.
        """
        key = (index, subindex)
        with self._lock:
            self._check_open()
            if key not in self._vars:
                raise SimDriveError(f"0x{index:04X}:{subindex:02X} is not in the object dictionary")
            if index in LIVE_OBJECTS:
                raise SimDriveError(f"0x{index:04X} is computed by the drive; it cannot be set")
            var = self._vars[key]
            if var.data_type in od_mod.INTEGER_TYPES:
                if not isinstance(value, int):
                    raise SimDriveError(f"0x{index:04X}:{subindex:02X} needs an int, got {value!r}")
                try:
                    var.encode_raw(value)
                except (ValueError, OverflowError) as exc:
                    raise SimDriveError(
                        f"{value!r} does not fit 0x{index:04X}:{subindex:02X}"
                    ) from exc
            self._store(index, subindex, value, time.monotonic())

    def truth(self) -> DriveTruth:
        """Snapshot of the ground truth."""
        with self._lock:
            device: DeviceTruth = self._device.truth()
            return DriveTruth(
                node_id=self.node_id,
                nmt_state=_NMT_NAMES[self._nmt],
                emcy_sent=tuple(self._emcy_sent),
                silent=self._network.silent,
                internal_errors=self._internal_errors,
                **{f.name: getattr(device, f.name) for f in dataclasses.fields(device)},
            )

    def value(self, index: int, subindex: int = 0) -> int | str:
        """The drive's current value of an object (what an SDO upload would return)."""
        with self._lock:
            try:
                return self._device.read(index, subindex)
            except DeviceAbort as abort:
                raise SdoAbortedError(abort.code) from None

    # ------------------------------------------------------------------ object values

    def _int(self, index: int, subindex: int = 0) -> int:
        return self._device.read_int(index, subindex)

    def _sdo_read(self, index: int, subindex: int, od: od_mod.ODVariable) -> int | str:
        try:
            return self._device.read(index, subindex)
        except DeviceAbort as abort:
            raise SdoAbortedError(abort.code) from None

    def _sdo_write(self, index: int, subindex: int, od: od_mod.ODVariable, data: bytes) -> None:
        if (index, subindex) not in self._vars:
            raise SdoAbortedError(ABORT_SUBINDEX)
        try:
            value = self._device.decode(index, subindex, data)
        except DeviceAbort as abort:
            raise SdoAbortedError(abort.code) from None
        if 0x1400 <= index <= 0x1BFF:
            self._check_pdo_write(index, subindex, int(value))
        if (index, subindex) == (0x1005, 0) and int(value) & 0x7FFFF800:
            raise SdoAbortedError(ABORT_VALUE_INVALID)
        self._store(index, subindex, value, time.monotonic())

    def _store(self, index: int, subindex: int, value: int | str, now: float) -> None:
        """Store a value and run its side effects (the device's, then the bus side's)."""
        self._device.put(index, subindex, value)
        self._effect(index, subindex, now)

    def _effect(self, index: int, subindex: int, now: float) -> None:
        self._device.effect(index, subindex, now)
        if index == 0x1017:
            self._arm_heartbeat(now)
        elif 0x1000 <= index <= 0x1BFF and index != 0x1003:
            self._apply_comm_params(now)

    def _check_pdo_write(self, index: int, subindex: int, value: int) -> None:
        """Refuse PDO configuration writes that a CiA 301 device refuses."""
        if self._nmt == NMT_OPERATIONAL:
            raise SdoAbortedError(ABORT_DEVICE_STATE)
        is_comm = index < 0x1600 or 0x1800 <= index < 0x1A00
        is_rx = index < 0x1800
        comm_index = index if is_comm else index - 0x200
        cob_now = self._int(comm_index, 1)
        if is_comm:
            if subindex == 1:
                if value & 0x3FFFF800:
                    raise SdoAbortedError(ABORT_VALUE_INVALID)  # 11-bit ids only
                if (
                    not cob_now & PDO_INVALID
                    and not value & PDO_INVALID
                    and value & 0x7FF != cob_now & 0x7FF
                ):
                    raise SdoAbortedError(ABORT_VALUE_INVALID)  # change id only while invalid
            elif subindex == 2 and not (value <= 240 or value in (254, 255)):
                raise SdoAbortedError(ABORT_VALUE_INVALID)  # no RTR-only types here
            return
        if not cob_now & PDO_INVALID:
            raise SdoAbortedError(ABORT_DEVICE_STATE)  # mapping changes need the PDO invalid
        if subindex == 0:
            if value > 8:
                raise SdoAbortedError(ABORT_VALUE_HIGH)
            bits = 0
            for i in range(1, value + 1):
                entry = self._check_mapping_entry(self._int(index, i), is_rx)
                bits += entry.bits
            if bits > 64:
                raise SdoAbortedError(ABORT_PDO_LENGTH)
        else:
            if self._int(index, 0) != 0:
                raise SdoAbortedError(ABORT_DEVICE_STATE)  # entries only while sub0 = 0
            if value != 0:
                self._check_mapping_entry(value, is_rx)

    def _check_mapping_entry(self, entry: int, is_rx: bool) -> _MapEntry:
        index, subindex, bits = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
        if is_rx and 1 <= index <= 7 and subindex == 0 and bits in (8, 16, 32, 64):
            return _MapEntry(index, 0, bits, False)  # dummy entry
        var = self._vars.get((index, subindex))
        if (
            var is None
            or not var.pdo_mappable
            or len(var) != bits
            or (is_rx and not var.writable)
            or (not is_rx and not var.readable)
        ):
            raise SdoAbortedError(ABORT_NOT_MAPPABLE)
        return _MapEntry(index, subindex, bits, var.data_type in od_mod.SIGNED_TYPES)

    # ------------------------------------------------------------------ communication objects

    def _apply_comm_params(self, now: float) -> None:
        """Rebuild SYNC, EMCY, heartbeat consumer and PDO configuration from the values."""
        self._sync_cob = self._int(0x1005) & 0x7FF
        self._node.emcy.cob_id = self._int(0x1014) & 0x7FF
        consumer = self._int(0x1016, 1)
        master_id, time_ms = (consumer >> 16) & 0x7F, consumer & 0xFFFF
        new_cob = 0x700 + master_id if master_id and time_ms else None
        if new_cob != self._hb_master_cob or time_ms / 1000.0 != self._hb_consumer_s:
            self._hb_master_cob = new_cob
            self._hb_consumer_s = time_ms / 1000.0
            self._hb_armed = False  # armed again by the next master heartbeat
        self._rpdos = {}
        self._tpdos = []
        for number in range(512):
            for comm, mapping, is_rx in ((0x1400, 0x1600, True), (0x1800, 0x1A00, False)):
                if (comm + number, 1) not in self._vars:
                    continue
                pdo = self._build_pdo(number, comm + number, mapping + number, is_rx)
                if pdo is None:
                    continue
                if is_rx:
                    self._rpdos[pdo.cob_id] = pdo
                else:
                    self._tpdos.append(pdo)
        self._rpdo_pending = {n: d for n, d in self._rpdo_pending.items() if n in self._rpdos}
        # what _dispatch acts on, for a shared bus's receiver (read without the lock)
        self._rx_cobs = frozenset(
            {0, self._sync_cob, self._node.sdo.rx_cobid, *self._rpdos}
            | ({self._hb_master_cob} if self._hb_master_cob is not None else set())
        )

    def _build_pdo(self, number: int, comm: int, mapping: int, is_rx: bool) -> _Pdo | None:
        cob = self._int(comm, 1)
        if cob & PDO_INVALID:
            return None
        entries = []
        for i in range(1, self._int(mapping, 0) + 1):
            raw = self._int(mapping, i)
            try:
                entries.append(self._check_mapping_entry(raw, is_rx))
            except SdoAbortedError:
                logger.warning("node %d: ignoring invalid PDO mapping 0x%08X", self.node_id, raw)
        return _Pdo(
            number=number,
            cob_id=cob & 0x7FF,
            trans_type=self._int(comm, 2),
            entries=tuple(entries),
            inhibit_s=self._int(comm, 3) * 1e-4 if (comm, 3) in self._vars else 0.0,
            event_s=self._int(comm, 5) * 1e-3 if (comm, 5) in self._vars else 0.0,
        )

    def _encode_pdo(self, pdo: _Pdo) -> bytes:
        acc = 0
        offset = 0
        for e in pdo.entries:
            value = int(self._device.read(e.index, e.subindex))
            acc |= (value & ((1 << e.bits) - 1)) << offset
            offset += e.bits
        return acc.to_bytes(pdo.length_bytes, "little")

    def _apply_rpdo(self, pdo: _Pdo, data: bytes, now: float) -> None:
        acc = int.from_bytes(data[: pdo.length_bytes], "little")
        offset = 0
        touched: list[tuple[int, int]] = []
        for e in pdo.entries:
            raw = (acc >> offset) & ((1 << e.bits) - 1)
            offset += e.bits
            if e.index < 0x1000:
                continue  # dummy
            if e.signed and raw & (1 << (e.bits - 1)):
                raw -= 1 << e.bits
            self._device.put(e.index, e.subindex, raw)
            touched.append((e.index, e.subindex))
        # Side effects after all values are in: the mode first, the controlword last, so that
        # a new set-point sees the target position of the same PDO.
        for index, subindex in sorted(touched, key=lambda k: {0x6060: 0, 0x6040: 2}.get(k[0], 1)):
            self._effect(index, subindex, now)

    def _send(self, cob_id: int, data: bytes) -> None:
        self._network.send_message(cob_id, data)

    def _record_sent(self, cob_id: int, data: bytes) -> None:
        if cob_id == self._node.emcy.cob_id and len(data) == 8:
            self._emcy_sent.append(int.from_bytes(data[:2], "little"))

    def _send_emcy(self, code: int) -> None:
        """The device's errors as EMCY frames (in PRE-OPERATIONAL and OPERATIONAL only)."""
        if self._nmt in (NMT_PRE_OPERATIONAL, NMT_OPERATIONAL):
            self._node.emcy.send(code, self._int(0x1001))

    def _boot(self, now: float) -> None:
        """INITIALISING → boot-up frame → PRE-OPERATIONAL (CiA 301 NMT slave)."""
        self._nmt_slave.set_state(NMT_INITIALISING)
        self._send(0x700 + self.node_id, b"\x00")
        self._nmt_slave.set_state(NMT_PRE_OPERATIONAL)
        self._arm_heartbeat(now)

    @property
    def _nmt(self) -> int:
        return self._nmt_slave.code

    def _arm_heartbeat(self, now: float) -> None:
        period_ms = self._int(0x1017)
        self._hb_next_s = now + period_ms / 1000.0 if period_ms else math.inf

    def _on_nmt_command(self, command: int) -> None:
        now = time.monotonic()
        state = self._nmt
        if command == 1:
            if state != NMT_OPERATIONAL:
                self._nmt_slave.set_state(NMT_OPERATIONAL)
                self._rpdo_pending.clear()
                self._apply_comm_params(now)
        elif command == 2:
            self._nmt_slave.set_state(NMT_STOPPED)
        elif command == 128:
            self._nmt_slave.set_state(NMT_PRE_OPERATIONAL)
        elif command == 129:  # reset node: application and communication
            self._device.reset_values(communication_only=False)
            self._device.reset_application()
            self._apply_comm_params(now)
            self._boot(now)
        elif command == 130:  # reset communication
            self._device.reset_values(communication_only=True)
            self._apply_comm_params(now)
            self._boot(now)
        else:
            logger.debug("node %d: unknown NMT command %d ignored", self.node_id, command)

    # ------------------------------------------------------------------ frame reception

    def _on_frame(self, msg: can.Message) -> None:
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return
        cob = msg.arbitration_id
        data = bytes(msg.data)
        with self._lock:
            if self._closed or self._deaf:
                return
            now = time.monotonic()
            try:
                self._dispatch(cob, data, now)
            except Exception:
                self._internal_errors += 1
                logger.exception(
                    "node %d: error handling frame 0x%03X %s", self.node_id, cob, data.hex()
                )

    def _dispatch(self, cob: int, data: bytes, now: float) -> None:
        nmt = self._nmt
        if cob == 0:
            self._nmt_slave.on_command(cob, data, now)
        elif cob == self._sync_cob:
            if nmt == NMT_OPERATIONAL:
                self._on_sync(now)
        elif cob == self._node.sdo.rx_cobid:
            if nmt in (NMT_PRE_OPERATIONAL, NMT_OPERATIONAL) and len(data) == 8:
                self._node.sdo.on_request(cob, data, now)
        elif cob == self._hb_master_cob:
            if self._hb_consumer_s > 0:
                self._hb_last_s = now
                self._hb_armed = True
                self._device.clear_fault_cause(EMCY_HEARTBEAT)
        elif nmt == NMT_OPERATIONAL and cob in self._rpdos:
            pdo = self._rpdos[cob]
            if len(data) < pdo.length_bytes:
                self._device.raise_error(EMCY_PDO_LENGTH, fault=False)
            elif pdo.trans_type <= 240:
                self._rpdo_pending[cob] = data  # synchronous: applied at the next SYNC
            else:
                self._apply_rpdo(pdo, data, now)

    def _on_sync(self, now: float) -> None:
        if self._sync_last_s is not None:
            interval = now - self._sync_last_s
            if 0.0005 <= interval <= 0.2:
                self._sync_period_s = interval
        self._sync_last_s = now
        cycle_us = self._int(0x1006)
        if cycle_us:
            self._sync_period_s = cycle_us * 1e-6
        # Inputs are sampled at the SYNC (TPDOs first), then outputs received before it apply.
        for pdo in self._tpdos:
            if pdo.trans_type > 240 or self._pdos_muted:
                continue
            data = self._encode_pdo(pdo)
            if pdo.trans_type == 0:
                send = data != pdo.last_data
            else:
                pdo.sync_count += 1
                send = pdo.sync_count >= pdo.trans_type
                if send:
                    pdo.sync_count = 0
            if send:
                self._send(pdo.cob_id, data)
                pdo.last_data = data
                pdo.last_sent_s = now
        pending, self._rpdo_pending = self._rpdo_pending, {}
        for cob, data in pending.items():
            rpdo = self._rpdos.get(cob)
            if rpdo is not None:
                self._apply_rpdo(rpdo, data, now)
        self._device.sync(now, self._sync_period_s)

    # ------------------------------------------------------------------ time-driven work

    def tick(self, now: float | None = None) -> None:
        """Advance physics and timers to ``now`` (time.monotonic() by default)."""
        with self._lock:
            if self._closed:
                return
            if now is None:
                now = time.monotonic()
            try:
                self._tick(now)
            except Exception:
                self._internal_errors += 1
                logger.exception("node %d: error in tick", self.node_id)

    def _tick(self, now: float) -> None:
        self._device.tick(now)
        if self._nmt != NMT_INITIALISING and now >= self._hb_next_s:
            self._send(0x700 + self.node_id, bytes([self._nmt]))
            period = self._int(0x1017) / 1000.0
            self._hb_next_s += period
            if self._hb_next_s < now:
                self._hb_next_s = now + period
        if self._hb_armed and now - self._hb_last_s > self._hb_consumer_s:
            self._hb_armed = False
            self._device.abort_connection(now)
        if self._nmt == NMT_OPERATIONAL:
            for pdo in self._tpdos:
                if pdo.trans_type < 254:
                    continue
                if now - pdo.last_sent_s < pdo.inhibit_s:
                    continue
                data = self._encode_pdo(pdo)
                timer_due = pdo.event_s > 0 and now - pdo.last_sent_s >= pdo.event_s
                if data != pdo.last_data or timer_due:
                    self._send(pdo.cob_id, data)
                    pdo.last_data = data
                    pdo.last_sent_s = now


class SimDriveRunner:
    """One thread that ticks any number of :class:`SimDrive` at a fixed rate.

    ``start()`` / ``stop()`` (safe twice), or use as a context manager (starts on enter).
    A tick that comes late integrates the elapsed time (at most 50 ms), so the simulated world
    keeps wall-clock time on a loaded machine.
    """

    def __init__(self, drives: Iterable[SimDrive] = (), rate_hz: float = 500.0) -> None:
        if not 1.0 <= rate_hz <= 5000.0:
            raise SimDriveError(f"tick rate {rate_hz!r} Hz is not in 1..5000")
        self.rate_hz = float(rate_hz)
        self._drives: list[SimDrive] = list(drives)
        self._drives_lock = threading.Lock()
        self._stop_event = threading.Event()
        self._thread: threading.Thread | None = None
        self.ticks = 0
        self.late_ticks = 0

    def add(self, drive: SimDrive) -> None:
        with self._drives_lock:
            self._drives.append(drive)

    def remove(self, drive: SimDrive) -> None:
        with self._drives_lock:
            self._drives.remove(drive)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> None:
        if self._thread is not None:
            raise SimDriveError("runner already started")
        self._stop_event.clear()
        self._thread = threading.Thread(target=self._run, name="sim-drive-runner", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop_event.set()
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.join(timeout=5.0)
            if thread.is_alive():
                raise SimDriveError("runner thread did not stop within 5 s")

    close = stop

    def __enter__(self) -> SimDriveRunner:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        deadline = time.monotonic()
        while not self._stop_event.is_set():
            now = time.monotonic()
            with self._drives_lock:
                drives = list(self._drives)
            for drive in drives:
                drive.tick(now)
            self.ticks += 1
            deadline += period
            delay = deadline - time.monotonic()
            if delay > 0:
                self._stop_event.wait(delay)
            elif delay < -5 * period:
                self.late_ticks += 1
                deadline = time.monotonic()
