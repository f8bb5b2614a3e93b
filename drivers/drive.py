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
"""

from __future__ import annotations

import contextlib
import logging
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import canopen

from drivers.cia402 import (
    CW_NEW_SETPOINT,
    Controlword,
    Mode,
    State,
    StatusBit,
    bit,
    decode_state,
    next_command,
)
from drivers.errors import (
    DriverError,
    DriverInitError,
    DriverOperationError,
    DriverTimeoutError,
    LimitMismatchError,
)

log = logging.getLogger(__name__)

RPDO1 = 0x200
TPDO1 = 0x180
TPDO2 = 0x280
HEARTBEAT = 0x700
_RPDO1 = struct.Struct("<Hi")
_TPDO1 = struct.Struct("<Hib")
_TPDO2 = struct.Struct("<ii")


@dataclass(frozen=True)
class Feedback:
    """The drive's latest process data (TPDO1/TPDO2)."""

    statusword: int
    position_counts: int
    mode_display: int
    velocity_counts_s: int
    following_error_counts: int
    mono_time: float

    @property
    def state(self) -> State:
        return decode_state(self.statusword)


@dataclass(frozen=True)
class DriveLimits:
    """Drive-side values read back at enable and compared with the configuration (safety 3)."""

    software_limit_min: int  # 0x607D:1, counts
    software_limit_max: int  # 0x607D:2, counts
    max_profile_velocity: int  # 0x607F, counts/s
    following_error_window: int  # 0x6065, counts
    following_error_timeout_ms: int  # 0x6066
    quick_stop_deceleration: int  # 0x6085, counts/s^2
    quick_stop_option: int  # 0x605A
    fault_reaction_option: int  # 0x605E
    abort_connection_option: int  # 0x6007
    consumer_heartbeat: int  # 0x1016:1 = master id << 16 | time ms
    producer_heartbeat_ms: int  # 0x1017

    def mismatches(self, expected: DriveLimits) -> list[str]:
        out = []
        for name, obj in _LIMIT_OBJECTS.items():
            got, want = getattr(self, name), getattr(expected, name)
            if got != want:
                out.append(f"{name} ({obj}) is {got}, configured {want}")
        return out


_LIMIT_OBJECTS: dict[str, str] = {
    "software_limit_min": "0x607D:1",
    "software_limit_max": "0x607D:2",
    "max_profile_velocity": "0x607F",
    "following_error_window": "0x6065",
    "following_error_timeout_ms": "0x6066",
    "quick_stop_deceleration": "0x6085",
    "quick_stop_option": "0x605A",
    "fault_reaction_option": "0x605E",
    "abort_connection_option": "0x6007",
    "consumer_heartbeat": "0x1016:1",
    "producer_heartbeat_ms": "0x1017",
}

_LIMIT_ADDRESSES: dict[str, tuple[int, int | None]] = {
    "software_limit_min": (0x607D, 1),
    "software_limit_max": (0x607D, 2),
    "max_profile_velocity": (0x607F, None),
    "following_error_window": (0x6065, None),
    "following_error_timeout_ms": (0x6066, None),
    "quick_stop_deceleration": (0x6085, None),
    "quick_stop_option": (0x605A, None),
    "fault_reaction_option": (0x605E, None),
    "abort_connection_option": (0x6007, None),
    "consumer_heartbeat": (0x1016, 1),
    "producer_heartbeat_ms": (0x1017, None),
}


@dataclass(frozen=True)
class DriveSetup:
    """What ``configure`` writes besides the limits: profile and homing parameters."""

    limits: DriveLimits
    profile_acceleration: int  # 0x6083 / 0x6084, counts/s^2
    homing_method: int  # 0x6098
    home_offset: int  # 0x607C, counts
    homing_speed: int  # 0x6099:1 and :2, counts/s


EmcyHandler = Callable[["Cia402Drive", int, int], None]


class Cia402Drive:
    """One CiA 402 drive. Thread-safe: the control loop and command threads share it."""

    def __init__(
        self,
        network: canopen.Network,
        node_id: int,
        eds: Path,
        name: str = "",
        on_emcy: EmcyHandler | None = None,
    ) -> None:
        self.network = network
        self.node_id = node_id
        self.name = name or f"node{node_id}"
        self.node = canopen.RemoteNode(node_id, str(eds))
        network.add_node(self.node)
        self._lock = threading.Lock()
        self._on_emcy = on_emcy
        self._tpdo1: tuple[int, int, int, float] | None = None
        self._tpdo2: tuple[int, int] = (0, 0)
        self._last_heartbeat: float | None = None
        self._nmt_state: int | None = None
        self.last_emcy: int | None = None
        self.controlword = int(Controlword.DISABLE_VOLTAGE)
        self.target_counts = 0
        network.subscribe(TPDO1 + node_id, self._on_tpdo1)
        network.subscribe(TPDO2 + node_id, self._on_tpdo2)
        network.subscribe(HEARTBEAT + node_id, self._on_heartbeat)
        self.node.emcy.add_callback(self._emcy)

    # ----------------------------------------------------------------- receive side
    def _on_tpdo1(self, can_id: int, data: bytearray, timestamp: float) -> None:
        sw, pos, mode = _TPDO1.unpack_from(bytes(data))
        with self._lock:
            self._tpdo1 = (sw, pos, mode, time.monotonic())

    def _on_tpdo2(self, can_id: int, data: bytearray, timestamp: float) -> None:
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
        return Feedback(sw, pos, mode, vel, ferr, t)

    def heartbeat_age(self, now: float | None = None) -> float | None:
        """Seconds since the drive's last heartbeat, None if none was ever seen."""
        with self._lock:
            last = self._last_heartbeat
        return None if last is None else (now or time.monotonic()) - last

    @property
    def nmt_state(self) -> int | None:
        return self._nmt_state

    # ----------------------------------------------------------------- SDO helpers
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
    def read_snapshot(self) -> Feedback:
        """Read statusword, position and mode by SDO (used at start-up: safety 12)."""
        sw = self._sdo_read(0x6041)
        pos = self._sdo_read(0x6064)
        mode = self._sdo_read(0x6061)
        return Feedback(sw, pos, mode, 0, 0, time.monotonic())

    def configure(self, setup: DriveSetup, timeout_s: float = 2.0) -> None:
        """Write limits, fault reactions, heartbeat and PDO mapping in PRE-OPERATIONAL,
        then start the node. The drive stays disabled."""
        lim = setup.limits
        try:
            self.node.nmt.state = "PRE-OPERATIONAL"
            for name, (index, sub) in _LIMIT_ADDRESSES.items():
                self._sdo_write(index, sub, int(getattr(lim, name)))
            self._sdo_write(0x6081, None, lim.max_profile_velocity)
            self._sdo_write(0x6083, None, setup.profile_acceleration)
            self._sdo_write(0x6084, None, setup.profile_acceleration)
            self._sdo_write(0x6098, None, setup.homing_method)
            self._sdo_write(0x607C, None, setup.home_offset)
            self._sdo_write(0x6099, 1, setup.homing_speed)
            self._sdo_write(0x6099, 2, max(1, setup.homing_speed // 4))
            self._sdo_write(0x609A, None, setup.profile_acceleration)
            self._map_pdos()
            self.node.nmt.state = "OPERATIONAL"
        except DriverError:
            raise
        except (canopen.SdoCommunicationError, canopen.SdoAbortedError) as exc:
            raise DriverInitError(
                f"{self.name}: configuration failed: {exc}", self.node_id
            ) from exc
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

    def read_limits(self) -> DriveLimits:
        values = {
            name: self._sdo_read(index, sub) for name, (index, sub) in _LIMIT_ADDRESSES.items()
        }
        return DriveLimits(**values)

    def verify_limits(self, expected: DriveLimits) -> None:
        """Raise LimitMismatchError naming every object that differs (safety 3)."""
        bad = self.read_limits().mismatches(expected)
        if bad:
            raise LimitMismatchError(f"{self.name}: " + "; ".join(bad), self.node_id)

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

    def quick_stop(self) -> None:
        self.command(int(Controlword.QUICK_STOP))

    # ----------------------------------------------------------------- state machine
    def _wait(self, cond: Callable[[], bool], timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not cond():
            if time.monotonic() > deadline:
                raise DriverTimeoutError(
                    f"{self.name}: no confirmation of {what} within {timeout_s:g} s", self.node_id
                )
            time.sleep(0.002)

    def state(self) -> State:
        fb = self.feedback
        if fb is None:
            raise DriverOperationError(f"{self.name}: no process data received yet", self.node_id)
        return fb.state

    def transition_to(self, wanted: State, timeout_s: float = 1.0) -> None:
        """Drive the 402 state machine to ``wanted``; every step is confirmed or raises."""
        deadline = time.monotonic() + timeout_s
        for _ in range(6):
            current = self.state()
            cmd = next_command(current, wanted)  # raises TransitionRefusedError
            if cmd is None:
                return
            t0 = time.monotonic()
            self.command(int(cmd))
            remaining = deadline - time.monotonic()
            def changed(c: State = current, t: float = t0) -> bool:
                return self._fresh_state_after(t) not in (None, c)

            try:
                self._wait(
                    changed,
                    max(remaining, 0.0),
                    f"transition {current.value} -> {wanted.value}",
                )
            except DriverTimeoutError:
                raise DriverTimeoutError(
                    f"{self.name}: drive stayed in {self.state().value} after controlword "
                    f"0x{int(cmd):04X} (wanted {wanted.value})",
                    self.node_id,
                ) from None
        if self.state() != wanted:
            raise DriverOperationError(
                f"{self.name}: could not reach {wanted.value}, drive is in {self.state().value}",
                self.node_id,
            )

    def _fresh_state_after(self, t0: float) -> State | None:
        fb = self.feedback
        if fb is None or fb.mono_time < t0:
            return None
        return fb.state

    def fault_reset(self, timeout_s: float = 1.0) -> None:
        """Explicit fault reset (rising edge of controlword bit 7), confirmed or raises."""
        self.command(int(Controlword.DISABLE_VOLTAGE))
        time.sleep(0.005)
        self.command(int(Controlword.FAULT_RESET))
        t0 = time.monotonic()
        try:
            self._wait(
                lambda: (
                    self._fresh_state_after(t0)
                    not in (None, State.FAULT, State.FAULT_REACTION_ACTIVE)
                ),
                timeout_s,
                "fault reset",
            )
        finally:
            self.command(int(Controlword.DISABLE_VOLTAGE))

    def set_mode(self, mode: Mode | int, timeout_s: float = 0.5) -> None:
        """Write 0x6060 and wait until 0x6061 shows it (safety 8: unconfirmed is an error)."""
        self._sdo_write(0x6060, None, int(mode))
        deadline = time.monotonic() + timeout_s
        while True:
            shown = self._sdo_read(0x6061)
            if shown == int(mode):
                return
            if time.monotonic() > deadline:
                raise DriverTimeoutError(
                    f"{self.name}: mode {getattr(mode, 'name', mode)} ({int(mode)}) not confirmed, "
                    f"0x6061 shows {shown}",
                    self.node_id,
                )
            time.sleep(0.005)

    def start_homing(self) -> None:
        """In HOMING mode and OPERATION ENABLED: raise controlword bit 4 to start."""
        self.command(int(Controlword.ENABLE_OPERATION))
        time.sleep(0.005)
        self.command(int(Controlword.ENABLE_OPERATION) | CW_NEW_SETPOINT)

    def homing_status(self) -> tuple[bool, bool]:
        """(attained, error) from the statusword bits 12 and 13 (with target reached, bit 10)."""
        fb = self.feedback
        if fb is None:
            return (False, False)
        attained = bit(fb.statusword, StatusBit.OP_SPECIFIC_12) and bit(
            fb.statusword, StatusBit.TARGET_REACHED
        )
        return attained, bit(fb.statusword, StatusBit.OP_SPECIFIC_13)

    def detach(self) -> None:
        """Stop listening (the network itself is closed by its owner)."""
        for cob, cb in (
            (TPDO1, self._on_tpdo1),
            (TPDO2, self._on_tpdo2),
            (HEARTBEAT, self._on_heartbeat),
        ):
            with contextlib.suppress(KeyError, ValueError):
                self.network.unsubscribe(cob + self.node_id, cb)
