"""A simulated CiA 402 servo drive that sits on a python-can bus where a real drive would be.

Communication (CiA 301) is a canopen ``LocalNode`` built from ``trusbot_drive.eds``: its SDO server
(expedited and segmented) reads and writes this drive's object values; NMT commands, SYNC, PDOs,
heartbeats and EMCY are handled here so that the PDO mapping, COB-IDs and transmission types in
the object dictionary are honoured exactly as the master wrote them by SDO.

Threads: frames are handled on reception by a python-can ``Notifier`` thread (one per drive, or
one per :class:`SimBus` for all the drives that share it: SDO, NMT, SYNC → TPDO, RPDO, master
heartbeat); time-driven work (physics,
heartbeat production, heartbeat consumer supervision, event-driven TPDOs) is done by
:meth:`SimDrive.tick`, called at a fixed rate by one :class:`SimDriveRunner` thread for any number
of drives. One lock per drive serialises both.

Physics (counts, counts/s, counts/s²; encoder frame = true position + encoder offset):

* the drive's trajectory generator produces the demand (0x6062) in the encoder frame: PP
  trapezoid, homing searches, CSP linear interpolation of the SYNC-latched targets, stop ramps;
* the motor follows the demand with :func:`motion.follow_step` (velocity limit 0x607F,
  acceleration limit 0x6083 in CSP, the largest profile/stop ramp acceleration otherwise);
* position actual 0x6064 = round(true + encoder offset + noise); homing changes the offset,
  ``drift()`` makes it drift; following error 0x60F4 = 0x6062 − 0x6064.
"""

from __future__ import annotations

import dataclasses
import enum
import logging
import math
import random
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any, Final

import can
import canopen
from canopen import objectdictionary as od_mod
from canopen.nmt import NmtSlave
from canopen.sdo import SdoAbortedError

from drivers.eds import TRUSBOT_DRIVE_EDS
from simulators.cia402 import motion
from simulators.cia402.statemachine import (
    CW_CHANGE_IMMEDIATELY,
    CW_FAULT_RESET,
    CW_HALT,
    CW_NEW_SET_POINT,
    CW_RELATIVE,
    POWERED_STATES,
    SW_INTERNAL_LIMIT,
    SW_OMS12,
    SW_OMS13,
    SW_REMOTE,
    SW_TARGET_REACHED,
    SW_VOLTAGE_ENABLED,
    SW_WARNING,
    Command,
    State402,
    decode_controlword,
    next_state,
)

logger = logging.getLogger(__name__)

#: The object dictionary shared by this simulator and the master (``RemoteNode``).
EDS_PATH: Final = TRUSBOT_DRIVE_EDS

MODE_PP: Final = 1
MODE_HM: Final = 6
MODE_CSP: Final = 8
SUPPORTED_MODES: Final = frozenset({MODE_PP, MODE_HM, MODE_CSP})

NMT_INITIALISING: Final = 0
NMT_STOPPED: Final = 4
NMT_OPERATIONAL: Final = 5
NMT_PRE_OPERATIONAL: Final = 127
_NMT_NAMES: Final = {0: "INITIALISING", 4: "STOPPED", 5: "OPERATIONAL", 127: "PRE-OPERATIONAL"}

EMCY_HEARTBEAT: Final = 0x8130  # life guard error or heartbeat error
EMCY_PDO_LENGTH: Final = 0x8210  # PDO not processed due to length error
EMCY_FOLLOWING_ERROR: Final = 0x8611

# SDO abort codes (CiA 301 table 22).
ABORT_SUBINDEX: Final = 0x06090011
ABORT_VALUE_INVALID: Final = 0x06090030
ABORT_VALUE_HIGH: Final = 0x06090031
ABORT_VALUE_LOW: Final = 0x06090032
ABORT_NOT_MAPPABLE: Final = 0x06040041
ABORT_PDO_LENGTH: Final = 0x06040042
ABORT_DEVICE_STATE: Final = 0x08000022

PDO_INVALID: Final = 1 << 31
_U32_OFF: Final = 0xFFFFFFFF  # 0x6065 / 0x6067 value that switches the window off
_KP_PER_S: Final = 250.0  # servo stiffness near the reference (time constant 4 ms)
_MAX_DT_S: Final = 0.2  # a late tick integrates at most this much time (the motor keeps moving
# while the simulating process is descheduled; follow_step stays stable through kp = 0.5/dt)
_SETTLE_S: Final = 0.1  # a stop ramp waits at most this long for the motor to settle


class SimDriveError(Exception):
    """Root of the simulator's errors (misuse of the fault-injection / ground-truth API)."""


class SimDriveClosedError(SimDriveError):
    """The drive was used after close()."""


class _Stop(enum.Enum):
    """Why the trajectory generator is ramping to standstill."""

    QUICK_STOP = "quick stop"
    FAULT_REACTION = "fault reaction"
    DISABLE = "disable operation / shutdown ramp"


class _Homing(enum.Enum):
    IDLE = "idle"
    SEARCH = "search switch"
    RELEASE = "search zero (leave switch)"
    STOP = "stop"
    DONE = "done"
    ERROR = "error"


@dataclasses.dataclass(frozen=True)
class DriveTruth:
    """Ground truth of one simulated drive (what a test or the sim/ publisher may see)."""

    node_id: int
    time_s: float  # time.monotonic() of the last tick: the instant this state describes
    position_counts: float  # true motor position, continuous
    velocity_counts_per_s: float  # true motor velocity
    encoder_counts: int  # what the drive reports as 0x6064
    demand_counts: float  # trajectory generator output (0x6062, encoder frame)
    following_error_counts: int  # 0x60F4
    state: State402
    statusword: int
    nmt_state: str
    mode: int  # 0x6061
    homed: bool
    fault_code: int  # 0x603F, 0 = no fault
    error_history: tuple[int, ...]  # 0x1003, newest first
    emcy_sent: tuple[int, ...]  # every EMCY code put on the bus (0 = error reset)
    fault_causes: tuple[int, ...]  # persistent causes that block a fault reset
    silent: bool
    stalled: bool
    drift_counts_per_s: float
    limit_switch_counts: float | None
    refused_commands: int  # controlwords the state machine ignored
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


def _error_register(code: int) -> int:
    """Error register 0x1001 bits for an active error code (CiA 301 7.5.2.2)."""
    reg = 0x01  # generic error
    group = code >> 12
    if group == 0x2:
        reg |= 0x02  # current
    elif group == 0x3:
        reg |= 0x04  # voltage
    elif group == 0x4:
        reg |= 0x08  # temperature
    elif code & 0xFF00 in (0x8100, 0x8200):
        reg |= 0x10  # communication
    elif group == 0x8:
        reg |= 0x20  # device profile specific
    elif code & 0xFF00 == 0xFF00:
        reg |= 0x80  # manufacturer specific
    return reg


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
        bus: SimBus | None = None,
    ) -> None:
        if not 1 <= node_id <= 127:
            raise SimDriveError(f"node id {node_id!r} is not in 1..127")
        if encoder_noise_counts < 0 or not math.isfinite(encoder_noise_counts):
            raise SimDriveError(f"encoder noise {encoder_noise_counts!r} counts must be >= 0")
        self.node_id = node_id
        self._lock = threading.RLock()
        self._closed = False
        self._rng = random.Random(seed)
        self._noise = float(encoder_noise_counts)

        self._od = canopen.import_od(str(eds), node_id)
        self._vars: dict[tuple[int, int], od_mod.ODVariable] = {}
        for obj in self._od.values():
            if isinstance(obj, od_mod.ODVariable):
                self._vars[(obj.index, 0)] = obj
            else:
                for var in obj.subindices.values():
                    self._vars[(var.index, var.subindex)] = var
        self._values: dict[tuple[int, int], int | str] = {}
        self._live: dict[tuple[int, int], Callable[[], int]] = {
            (0x6041, 0): self._statusword,
            (0x6062, 0): lambda: round(self._demand),
            (0x6064, 0): lambda: self._pos_actual,
            (0x606C, 0): lambda: self._vel_actual,
            (0x60F4, 0): lambda: self._following_error,
        }
        self._reset_values(communication_only=False)

        # Motion and device state.
        self._true_pos = float(position_counts)
        self._true_vel = 0.0
        self._enc_offset = 0.0
        self._drift = 0.0
        self._stalled = False
        self._limit_switch: float | None = None
        self._pos_actual = round(self._true_pos)
        self._vel_actual = 0
        self._following_error = 0
        self._homed = False
        self._emcy_sent: list[int] = []
        self._fault_causes: set[int] = set()
        self._refused = 0
        self._internal_errors = 0
        self._deaf = False
        self._pdos_muted = False
        self._reset_application_state()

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
        self._last_tick_s = time.monotonic()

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
            if fault:
                if persistent:
                    self._fault_causes.add(code)
                self._fault(code)
            else:
                self._warn(code)

    def clear_fault_cause(self, code: int | None = None) -> None:
        """Remove a persistent fault cause (all of them if ``code`` is None)."""
        with self._lock:
            if code is None:
                self._fault_causes.clear()
            else:
                self._fault_causes.discard(code)

    def stall(self, stalled: bool = True) -> None:
        """Block (or free) the motor: it stops where it is, so the following error builds."""
        with self._lock:
            self._check_open()
            self._stalled = bool(stalled)

    def drift(self, counts_per_s: float) -> None:
        """Make the encoder drift from the true position at this rate (0 stops it)."""
        if not math.isfinite(counts_per_s):
            raise SimDriveError(f"drift {counts_per_s!r} counts/s is not finite")
        with self._lock:
            self._check_open()
            self._drift = float(counts_per_s)

    def set_limit_switch(self, pos_counts: float | None) -> None:
        """Place the homing limit switch at this true position (None removes it).

        Homing method 17 searches in the negative direction and the switch is active at and
        below ``pos_counts``; method 18 searches positive and it is active at and above.
        """
        if pos_counts is not None and not math.isfinite(pos_counts):
            raise SimDriveError(f"limit switch position {pos_counts!r} is not finite")
        with self._lock:
            self._check_open()
            self._limit_switch = None if pos_counts is None else float(pos_counts)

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
            if key in self._live:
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
            return DriveTruth(
                node_id=self.node_id,
                time_s=self._last_tick_s,
                position_counts=self._true_pos,
                velocity_counts_per_s=self._true_vel,
                encoder_counts=self._pos_actual,
                demand_counts=self._demand,
                following_error_counts=self._following_error,
                state=self._state,
                statusword=self._statusword(),
                nmt_state=_NMT_NAMES[self._nmt],
                mode=int(self._values[(0x6061, 0)]),
                homed=self._homed,
                fault_code=int(self._values[(0x603F, 0)]),
                error_history=tuple(
                    self._int(0x1003, i) for i in range(1, self._int(0x1003, 0) + 1)
                ),
                emcy_sent=tuple(self._emcy_sent),
                fault_causes=tuple(sorted(self._fault_causes)),
                silent=self._network.silent,
                stalled=self._stalled,
                drift_counts_per_s=self._drift,
                limit_switch_counts=self._limit_switch,
                refused_commands=self._refused,
                internal_errors=self._internal_errors,
            )

    def value(self, index: int, subindex: int = 0) -> int | str:
        """The drive's current value of an object (what an SDO upload would return)."""
        with self._lock:
            return self._read_value(index, subindex)

    # ------------------------------------------------------------------ object values

    def _reset_values(self, *, communication_only: bool) -> None:
        for key, var in self._vars.items():
            if communication_only and not 0x1000 <= key[0] <= 0x1FFF:
                continue
            default = var.value if var.value is not None else var.default
            if isinstance(default, (int, str)):
                self._values[key] = default
            else:
                self._values[key] = "" if var.data_type == od_mod.VISIBLE_STRING else 0

    def _read_value(self, index: int, subindex: int) -> int | str:
        key = (index, subindex)
        live = self._live.get(key)
        if live is not None:
            return live()
        try:
            return self._values[key]
        except KeyError:
            raise SdoAbortedError(ABORT_SUBINDEX) from None

    def _int(self, index: int, subindex: int = 0) -> int:
        return int(self._values[(index, subindex)])

    def _sdo_read(self, index: int, subindex: int, od: od_mod.ODVariable) -> int | str:
        return self._read_value(index, subindex)

    def _sdo_write(self, index: int, subindex: int, od: od_mod.ODVariable, data: bytes) -> None:
        key = (index, subindex)
        if key not in self._vars:
            raise SdoAbortedError(ABORT_SUBINDEX)
        var = self._vars[key]
        value = var.decode_raw(bytes(data))
        if not isinstance(value, (int, str)):
            raise SdoAbortedError(ABORT_VALUE_INVALID)
        if isinstance(value, int):
            if var.min is not None and value < var.min:
                raise SdoAbortedError(ABORT_VALUE_LOW)
            if var.max is not None and value > var.max:
                raise SdoAbortedError(ABORT_VALUE_HIGH)
        if 0x1400 <= index <= 0x1BFF:
            self._check_pdo_write(index, subindex, int(value))
        if key == (0x1003, 0) and value != 0:
            raise SdoAbortedError(ABORT_VALUE_INVALID)
        if key == (0x1005, 0) and int(value) & 0x7FFFF800:
            raise SdoAbortedError(ABORT_VALUE_INVALID)
        self._store(index, subindex, value, time.monotonic())

    def _store(self, index: int, subindex: int, value: int | str, now: float) -> None:
        """Store a value and run its side effects."""
        self._values[(index, subindex)] = value
        self._effect(index, subindex, now)

    def _effect(self, index: int, subindex: int, now: float) -> None:
        if index == 0x6040:
            self._on_controlword(self._int(0x6040), now)
        elif index == 0x6060:
            self._on_mode(self._int(0x6060), now)
        elif index == 0x1003 and subindex == 0:
            for i in range(1, 9):
                if (0x1003, i) in self._values:
                    self._values[(0x1003, i)] = 0
            self._values[(0x1003, 0)] = 0
        elif index == 0x1017:
            self._arm_heartbeat(now)
        elif 0x1000 <= index <= 0x1BFF:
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
            value = int(self._read_value(e.index, e.subindex))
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
            self._values[(e.index, e.subindex)] = raw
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
            self._reset_values(communication_only=False)
            self._reset_application_state()
            self._apply_comm_params(now)
            self._boot(now)
        elif command == 130:  # reset communication
            self._reset_values(communication_only=True)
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
                self._fault_causes.discard(EMCY_HEARTBEAT)
        elif nmt == NMT_OPERATIONAL and cob in self._rpdos:
            pdo = self._rpdos[cob]
            if len(data) < pdo.length_bytes:
                self._warn(EMCY_PDO_LENGTH)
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
        if self._mode == MODE_CSP and self._csp_active():
            self._csp_latch(now)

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
        dt = min(max(now - self._last_tick_s, 0.0), _MAX_DT_S)
        self._last_tick_s = now
        if self._state is State402.NOT_READY_TO_SWITCH_ON:
            self._enter(State402.SWITCH_ON_DISABLED, 1, now)  # self test passed
        if dt > 0:
            self._physics(now, dt)
        if self._nmt != NMT_INITIALISING and now >= self._hb_next_s:
            self._send(0x700 + self.node_id, bytes([self._nmt]))
            period = self._int(0x1017) / 1000.0
            self._hb_next_s += period
            if self._hb_next_s < now:
                self._hb_next_s = now + period
        if self._hb_armed and now - self._hb_last_s > self._hb_consumer_s:
            self._hb_armed = False
            self._on_heartbeat_lost(now)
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

    def _on_heartbeat_lost(self, now: float) -> None:
        """Abort connection reaction of 0x6007 (CiA 402-2)."""
        option = self._int(0x6007)
        logger.warning(
            "node %d: master heartbeat lost, abort connection option %d", self.node_id, option
        )
        if option == 1:
            self._fault_causes.add(EMCY_HEARTBEAT)  # gone when the master heartbeat is back
            self._fault(EMCY_HEARTBEAT)
            return
        self._warn(EMCY_HEARTBEAT)
        if option == 2:
            self._command(Command.DISABLE_VOLTAGE, now)
        elif option == 3:
            self._command(Command.QUICK_STOP, now)

    # ------------------------------------------------------------------ errors

    def _push_error(self, code: int) -> None:
        count = self._int(0x1003, 0)
        history = [self._int(0x1003, i) for i in range(1, count + 1)]
        history = [code, *history][:8]
        for i, c in enumerate(history, start=1):
            self._values[(0x1003, i)] = c
        self._values[(0x1003, 0)] = len(history)

    def _fault(self, code: int) -> None:
        self._values[(0x603F, 0)] = code
        self._values[(0x1001, 0)] = self._int(0x1001) | _error_register(code)
        self._push_error(code)
        self._send_emcy(code)
        if self._state not in (State402.FAULT_REACTION_ACTIVE, State402.FAULT):
            self._enter(State402.FAULT_REACTION_ACTIVE, 13, time.monotonic())

    def _warn(self, code: int) -> None:
        self._warning = True
        self._values[(0x1001, 0)] = self._int(0x1001) | _error_register(code)
        self._push_error(code)
        self._send_emcy(code)

    def _clear_errors(self) -> None:
        had_error = self._int(0x1001) != 0
        self._warning = False
        self._values[(0x603F, 0)] = 0
        self._values[(0x1001, 0)] = 0
        if had_error:
            self._send_emcy(0x0000)  # error reset

    # ------------------------------------------------------------------ CiA 402 state machine

    def _reset_application_state(self) -> None:
        self._state = State402.NOT_READY_TO_SWITCH_ON
        self._warning = False
        self._cw_prev = 0
        self._internal_limit = False
        self._fe_since: float | None = None
        self._fe_active = False
        self._in_window_since: float | None = None
        self._target_reached = False
        self._demand = self._true_pos + self._enc_offset
        self._demand_vel = 0.0
        self._stop: _Stop | None = None
        self._stop_decel = 0.0
        self._stop_since: float | None = None
        self._pending: tuple[State402, int] | None = None
        self._pp_target: float | None = None
        self._pp_buffer: float | None = None
        self._pp_done = True
        self._pp_ack = False
        self._hm = _Homing.IDLE
        self._hm_dir = 0.0
        self._hm_attained = False
        self._hm_error = False
        self._homed = False
        self._fault_causes = set()
        self._csp_from = self._demand
        self._csp_to = self._demand
        self._csp_t0 = -math.inf

    @property
    def _mode(self) -> int:
        return self._int(0x6061)

    def _statusword(self) -> int:
        state = self._state
        sw = state.statusword_bits | SW_REMOTE
        if state is not State402.NOT_READY_TO_SWITCH_ON:
            sw |= SW_VOLTAGE_ENABLED
        if self._warning:
            sw |= SW_WARNING
        if self._internal_limit:
            sw |= SW_INTERNAL_LIMIT
        mode = self._mode
        enabled = state is State402.OPERATION_ENABLED
        if state is State402.QUICK_STOP_ACTIVE:
            if self._stop is None:
                sw |= SW_TARGET_REACHED  # quick stop finished, holding
        elif enabled and self._target_reached:
            sw |= SW_TARGET_REACHED
        if mode == MODE_PP:
            if self._pp_ack:
                sw |= SW_OMS12
            if self._fe_active:
                sw |= SW_OMS13
        elif mode == MODE_HM:
            if self._hm_attained:
                sw |= SW_OMS12
            if self._hm_error:
                sw |= SW_OMS13
        elif mode == MODE_CSP:
            if self._csp_active():
                sw |= SW_OMS12  # target position used as input to the position loop
            if self._fe_active:
                sw |= SW_OMS13
        return sw

    def _on_controlword(self, cw: int, now: float) -> None:
        prev, self._cw_prev = self._cw_prev, cw
        command = decode_controlword(cw)
        if command is Command.FAULT_RESET:
            if not prev & CW_FAULT_RESET:  # only the rising edge acts
                if self._state is State402.FAULT:
                    if self._fault_causes:
                        self._refused += 1
                        logger.info(
                            "node %d: fault reset refused, cause 0x%04X still present",
                            self.node_id,
                            min(self._fault_causes),
                        )
                    else:
                        self._command(command, now)
                elif self._warning and self._state is not State402.FAULT_REACTION_ACTIVE:
                    self._clear_errors()
        else:
            self._command(command, now)
        rising, falling = cw & ~prev, prev & ~cw
        if self._state is not State402.OPERATION_ENABLED or self._pending is not None:
            if falling & CW_NEW_SET_POINT:
                self._pp_ack = False
            return
        mode = self._mode
        if mode == MODE_PP:
            if rising & CW_NEW_SET_POINT:
                self._pp_new_setpoint(cw)
            elif falling & CW_NEW_SET_POINT:
                self._pp_ack = False
        elif mode == MODE_HM:
            if rising & CW_NEW_SET_POINT and not cw & CW_HALT:
                self._hm_start(now)
            elif falling & CW_NEW_SET_POINT and self._hm in _HOMING_MOVING:
                self._hm = _Homing.IDLE  # homing interrupted
        if rising & CW_HALT and mode == MODE_HM and self._hm in _HOMING_MOVING:
            self._hm = _Homing.IDLE

    def _command(self, command: Command, now: float) -> None:
        """Apply a device control command; a command the state does not accept is ignored."""
        state = self._state
        target = next_state(state, command)
        if target is not None and target[1] == 16 and self._int(0x605A) not in (5, 6, 7, 8):
            target = None  # 16 only with quick stop option 5..8
        if target is None:
            self._refused += 1
            logger.debug("node %d: %s refused in %s", self.node_id, command.value, state.name)
            return
        new_state, number = target
        if number == 0:
            if self._pending is not None and command is Command.ENABLE_OPERATION:
                self._pending = None  # enable again during a disable ramp: keep running
                self._stop = None
            return
        if number in (5, 8) and self._stop is None:
            option = self._int(0x605C if number == 5 else 0x605B)
            if option == 1:  # slow down with 0x6084, then disable (CiA 402-2 0x605B/0x605C)
                self._pending = (new_state, number)
                self._start_stop(_Stop.DISABLE, float(self._int(0x6084)), now)
                return
        self._enter(new_state, number, now)

    def _enter(self, new_state: State402, number: int, now: float) -> None:
        old = self._state
        logger.debug(
            "node %d: transition %d %s → %s", self.node_id, number, old.name, new_state.name
        )
        self._state = new_state
        self._pending = None
        if new_state is State402.OPERATION_ENABLED:
            self._stop = None
            self._bumpless(now)
            self._in_window_since = None
        elif new_state is State402.QUICK_STOP_ACTIVE:
            option = self._int(0x605A)
            if option == 0:
                self._enter(State402.SWITCH_ON_DISABLED, 12, now)
                return
            decel = self._int(0x6084) if option in (1, 5) else self._int(0x6085)
            self._start_stop(_Stop.QUICK_STOP, float(decel), now)
        elif new_state is State402.FAULT_REACTION_ACTIVE:
            option = self._int(0x605E)
            if old not in POWERED_STATES or option == 0:
                self._power_off()
                self._enter(State402.FAULT, 14, now)
                return
            decel = self._int(0x6084) if option == 1 else self._int(0x6085)
            self._start_stop(_Stop.FAULT_REACTION, float(decel), now)
        elif new_state is State402.SWITCH_ON_DISABLED and number == 15:
            self._clear_errors()
            self._power_off()
        else:
            self._power_off()

    def _power_off(self) -> None:
        """Power stage off: the motor coasts; mode state that needs power is dropped."""
        self._stop = None
        self._pending = None
        self._pp_target = None
        self._pp_buffer = None
        self._pp_done = True
        if self._hm in _HOMING_MOVING:
            self._hm = _Homing.IDLE
        self._fe_since = None
        self._fe_active = False
        self._target_reached = False

    def _bumpless(self, now: float) -> None:
        """Start the trajectory generator where the motor is (enable, mode change)."""
        meas = self._true_pos + self._enc_offset
        self._demand = meas
        self._demand_vel = self._true_vel + self._drift
        self._pp_target = None
        self._pp_buffer = None
        self._pp_done = True
        self._csp_from = self._csp_to = meas
        self._csp_t0 = -math.inf
        self._fe_since = None

    def _start_stop(self, reason: _Stop, decel: float, now: float) -> None:
        self._stop = reason
        self._stop_decel = max(decel, 1.0)
        self._stop_since = None
        self._demand = self._true_pos + self._enc_offset
        self._demand_vel = 0.0 if self._stalled else self._true_vel + self._drift
        if self._hm in _HOMING_MOVING:
            self._hm = _Homing.IDLE

    def _stop_finished(self, now: float) -> None:
        reason, self._stop = self._stop, None
        if reason is _Stop.QUICK_STOP:
            if self._int(0x605A) in (1, 2, 3, 4):
                self._enter(State402.SWITCH_ON_DISABLED, 12, now)
            else:
                self._demand_vel = 0.0  # stay in quick stop active, holding position
        elif reason is _Stop.FAULT_REACTION:
            self._enter(State402.FAULT, 14, now)
        elif reason is _Stop.DISABLE and self._pending is not None:
            self._enter(*self._pending, now)

    def _on_mode(self, requested: int, now: float) -> None:
        if requested not in SUPPORTED_MODES:
            logger.info(
                "node %d: mode %d not supported, display stays %d",
                self.node_id,
                requested,
                self._mode,
            )
            return
        if requested == self._mode:
            return
        self._values[(0x6061, 0)] = requested
        self._pp_ack = False
        if self._hm in _HOMING_MOVING:
            self._hm = _Homing.IDLE
        self._hm_error = False
        if self._state in POWERED_STATES and self._stop is None:
            self._bumpless(now)

    # ------------------------------------------------------------------ trajectory generators

    def _soft_limit(self, target: float) -> tuple[float, bool]:
        low, high = self._int(0x607D, 1), self._int(0x607D, 2)
        if low < high:
            if target < low:
                return float(low), True
            if target > high:
                return float(high), True
        return target, False

    def _v_max(self) -> float:
        return float(max(self._int(0x607F), 1))

    def _pp_new_setpoint(self, cw: int) -> None:
        raw = self._int(0x607A)
        if cw & CW_RELATIVE:
            base = self._pp_target if self._pp_target is not None else round(self._demand)
            target = float(base + raw)
        else:
            target = float(raw)
        target, limited = self._soft_limit(target)
        self._internal_limit = limited
        if self._pp_target is None or self._pp_done or cw & CW_CHANGE_IMMEDIATELY:
            self._pp_target = target
            self._pp_buffer = None
            self._pp_done = False
        elif self._pp_buffer is None:
            self._pp_buffer = target
        else:
            return  # buffer full: no acknowledge
        self._pp_ack = True
        self._in_window_since = None
        self._target_reached = False

    def _hm_start(self, now: float) -> None:
        method = self._int(0x6098)
        self._hm_attained = False
        self._hm_error = False
        self._homed = False
        self._target_reached = False
        if method in (35, 37):  # current position is the home position
            self._set_position(float(self._int(0x607C)))
            self._hm = _Homing.DONE
            self._hm_attained = True
            self._homed = True
        elif method in (17, 18) and self._limit_switch is not None:
            self._hm_dir = -1.0 if method == 17 else 1.0
            self._hm = _Homing.RELEASE if self._switch_active() else _Homing.SEARCH
        else:
            logger.info(
                "node %d: homing method %d impossible (switch %s)",
                self.node_id,
                method,
                self._limit_switch,
            )
            self._hm = _Homing.ERROR
            self._hm_error = True

    def _switch_active(self) -> bool:
        if self._limit_switch is None:
            return False
        if self._hm_dir < 0:
            return self._true_pos <= self._limit_switch
        return self._true_pos >= self._limit_switch

    def _set_position(self, new_counts: float) -> None:
        """Redefine the current encoder-frame position (homing); demand moves with it."""
        delta = new_counts - (self._true_pos + self._enc_offset)
        self._enc_offset += delta
        self._demand += delta
        self._csp_from += delta
        self._csp_to += delta

    def _csp_active(self) -> bool:
        return (
            self._state is State402.OPERATION_ENABLED
            and self._pending is None
            and self._stop is None
            and not self._cw_prev & CW_HALT
        )

    def _csp_latch(self, now: float) -> None:
        target, limited = self._soft_limit(float(self._int(0x607A)))
        self._internal_limit = limited
        ref, _ = self._csp_reference(now)
        self._csp_from = ref
        self._csp_to = target
        self._csp_t0 = now

    def _csp_reference(self, now: float) -> tuple[float, float]:
        """Linear interpolation from the reference at the last SYNC to its target over one
        SYNC period (a one-period delay, as drives interpolate)."""
        period = self._sync_period_s
        frac = (now - self._csp_t0) / period
        if frac >= 1.0:
            return self._csp_to, 0.0
        frac = max(frac, 0.0)
        step = self._csp_to - self._csp_from
        return self._csp_from + step * frac, step / period

    def _generate(self, now: float, dt: float) -> None:
        """Advance the demand (encoder frame) by one tick in a powered state."""
        if self._stop is not None:
            self._demand, self._demand_vel, stopped = motion.stop_step(
                self._demand, self._demand_vel, self._stop_decel, dt
            )
            if stopped:
                if self._stop_since is None:
                    self._stop_since = now
                settled = (
                    abs(self._demand - self._true_pos - self._enc_offset) < 0.5
                    and abs(self._true_vel) < 5.0
                )
                if settled or self._stalled or now - self._stop_since > _SETTLE_S:
                    self._stop_finished(now)
            return
        if self._state is not State402.OPERATION_ENABLED:
            self._demand_vel = 0.0  # quick stop active (option 5..8): hold
            return
        mode = self._mode
        if self._cw_prev & CW_HALT:
            option = self._int(0x605D)
            decel = self._int(0x6084) if option == 1 else self._int(0x6085)
            self._demand, self._demand_vel, _ = motion.stop_step(
                self._demand, self._demand_vel, float(max(decel, 1)), dt
            )
            self._target_reached = self._demand_vel == 0.0  # "velocity 0" while halted
            return
        if mode == MODE_PP:
            self._pp_step(now, dt)
        elif mode == MODE_HM:
            self._hm_step(now, dt)
        elif mode == MODE_CSP:
            self._demand, self._demand_vel = self._csp_reference(now)
            self._target_reached = abs(self._csp_to - self._pos_actual) <= self._window()
        else:
            self._demand, self._demand_vel, _ = motion.stop_step(
                self._demand, self._demand_vel, float(max(self._int(0x6084), 1)), dt
            )

    def _window(self) -> float:
        window = self._int(0x6067)
        return math.inf if window == _U32_OFF else float(window)

    def _pp_step(self, now: float, dt: float) -> None:
        if self._pp_target is None:
            self._demand, self._demand_vel, _ = motion.stop_step(
                self._demand, self._demand_vel, float(max(self._int(0x6084), 1)), dt
            )
            self._target_reached = self._demand_vel == 0.0
            return
        if not self._pp_done:
            v = float(max(min(self._int(0x6081), self._int(0x607F)), 1))
            acc = float(max(self._int(0x6083), 1))
            dec = float(max(self._int(0x6084), 1))
            self._demand, self._demand_vel, self._pp_done = motion.profile_step(
                self._demand, self._demand_vel, self._pp_target, v, acc, dec, dt
            )
        if self._pp_done and self._pp_buffer is not None:
            self._pp_target, self._pp_buffer = self._pp_buffer, None
            self._pp_done = False
            self._in_window_since = None
            self._target_reached = False
            return
        in_window = self._pp_done and abs(self._pp_target - self._pos_actual) <= self._window()
        if not in_window:
            self._in_window_since = None
            self._target_reached = False
        else:
            if self._in_window_since is None:
                self._in_window_since = now
            if now - self._in_window_since >= self._int(0x6068) / 1000.0:
                self._target_reached = True

    def _hm_step(self, now: float, dt: float) -> None:
        v_max = self._v_max()
        acc = float(max(self._int(0x609A), 1))
        phase = self._hm
        if phase is _Homing.SEARCH:
            speed = min(float(self._int(0x6099, 1)), v_max)
            self._demand, self._demand_vel = motion.velocity_step(
                self._demand, self._demand_vel, self._hm_dir * speed, acc, dt
            )
            if self._switch_active():
                self._hm = _Homing.RELEASE
        elif phase is _Homing.RELEASE:
            speed = min(float(self._int(0x6099, 2)), v_max)
            self._demand, self._demand_vel = motion.velocity_step(
                self._demand, self._demand_vel, -self._hm_dir * speed, acc, dt
            )
            if not self._switch_active():
                # Zero found at the switch edge: encoder-frame position of the edge := home offset.
                edge = (self._limit_switch or 0.0) + self._enc_offset
                self._set_position(self._true_pos + self._enc_offset + self._int(0x607C) - edge)
                self._hm = _Homing.STOP
        else:
            self._demand, self._demand_vel, stopped = motion.stop_step(
                self._demand, self._demand_vel, acc, dt
            )
            if phase is _Homing.STOP and stopped:
                self._hm = _Homing.DONE
                self._hm_attained = True
                self._homed = True
        self._target_reached = self._hm not in _HOMING_MOVING and self._demand_vel == 0.0

    # ------------------------------------------------------------------ physics

    def _physics(self, now: float, dt: float) -> None:
        """Motor follows the demand of the previous tick, then the generator advances it; both
        are then at time ``now`` (no one-tick skew in the following error)."""
        self._enc_offset += self._drift * dt
        powered = self._state in POWERED_STATES
        if self._stalled:
            self._true_vel = 0.0
        elif powered:
            meas = self._true_pos + self._enc_offset
            if self._mode == MODE_CSP and self._stop is None:
                a_max = float(max(self._int(0x6083), 1))
            else:  # the servo is stiffer than the ramps it follows
                a_max = 2.0 * max(
                    self._int(0x6083), self._int(0x6084), self._int(0x6085), self._int(0x609A), 1
                )
            new_meas, new_vel = motion.follow_step(
                meas,
                self._true_vel + self._drift,
                self._demand,
                self._demand_vel,
                self._v_max(),
                a_max,
                min(_KP_PER_S, 0.5 / dt),
                dt,
            )
            self._true_pos += new_meas - meas - self._drift * dt
            self._true_vel = new_vel - self._drift
        else:
            self._true_pos, self._true_vel, _ = motion.stop_step(
                self._true_pos, self._true_vel, float(max(self._int(0x6084), 1)), dt
            )
        noise = self._rng.gauss(0.0, self._noise) if self._noise > 0 else 0.0
        self._pos_actual = round(self._true_pos + self._enc_offset + noise)
        self._vel_actual = round(self._true_vel + self._drift)
        if powered:
            self._generate(now, dt)
            powered = self._state in POWERED_STATES  # a finished ramp may switch power off
        if not powered:
            self._demand = self._true_pos + self._enc_offset
            self._demand_vel = self._true_vel + self._drift
        self._following_error = round(self._demand) - self._pos_actual
        self._supervise_following_error(now, powered)

    def _supervise_following_error(self, now: float, powered: bool) -> None:
        window = self._int(0x6065)
        if not powered or window == _U32_OFF or abs(self._following_error) <= window:
            self._fe_since = None
            self._fe_active = False
            return
        if self._fe_since is None:
            self._fe_since = now
        if now - self._fe_since > self._int(0x6066) / 1000.0:
            self._fe_active = True
            if self._state is not State402.FAULT_REACTION_ACTIVE:
                logger.info(
                    "node %d: following error %d > %d counts",
                    self.node_id,
                    self._following_error,
                    window,
                )
                self._fault(EMCY_FOLLOWING_ERROR)


_HOMING_MOVING: Final = frozenset({_Homing.SEARCH, _Homing.RELEASE, _Homing.STOP})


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
